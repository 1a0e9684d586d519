"""Networks: distributions, policy/critic builders, skill discriminators."""
from edl_torchrl.modules.actors import (
    ConcatMLP,
    RunningNormalizer,
    TensorModule,
    TensorValueOperator,
    make_beta_actor,
    make_value_critic,
)
from edl_torchrl.modules.discriminators import GaussianSkillModel, SkillDiscriminator
from edl_torchrl.modules.distributions import BetaConcentrations, ScaledBeta
from edl_torchrl.modules.vqvae import VQVAE, DatasetNormalizer, VQVAEOutput
from edl_torchrl.modules.sac import GaussianHead, SkillMixtureMLP, make_mixture_actor, make_q_critic, make_state_value
from edl_torchrl.modules.vae import VAEDensity

__all__ = [
    "BetaConcentrations",
    "ConcatMLP",
    "GaussianSkillModel",
    "RunningNormalizer",
    "ScaledBeta",
    "SkillDiscriminator",
    "TensorModule",
    "TensorValueOperator",
    "make_beta_actor",
    "make_value_critic",
    "VQVAE",
    "DatasetNormalizer",
    "VQVAEOutput",
    "SkillMixtureMLP",
    "GaussianHead",
    "make_mixture_actor",
    "make_q_critic",
    "make_state_value",
    "VAEDensity",
]
