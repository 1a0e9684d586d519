"""Networks: distributions, policy/critic builders, skill discriminators."""
from edl_torchrl.modules.activations import MaskFreeReLU, mask_free_relu
from edl_torchrl.modules.actors import (
    ConcatMLP,
    RunningNormalizer,
    make_beta_actor,
    make_categorical_actor,
    make_value_critic,
)
from edl_torchrl.modules.discriminators import GaussianSkillModel, SkillDiscriminator
from edl_torchrl.modules.distributions import BetaConcentrations, ScaledBeta
from edl_torchrl.modules.vqvae import VQVAE, DatasetNormalizer, VQVAEOutput
from edl_torchrl.modules.sac import GaussianHead, SkillMixtureMLP, make_mixture_actor, make_q_critic, make_state_value
from edl_torchrl.modules.specs import build_from_spec, build_spec, record_spec, register_builder
from edl_torchrl.modules.vae import VAEDensity
from edl_torchrl.modules.representation import StateRepresentation

register_builder("make_beta_actor", make_beta_actor)
register_builder("make_value_critic", make_value_critic)
register_builder("make_categorical_actor", make_categorical_actor)
register_builder("SkillDiscriminator", SkillDiscriminator)
register_builder("GaussianSkillModel", GaussianSkillModel)

__all__ = [
    "MaskFreeReLU",
    "mask_free_relu",
    "BetaConcentrations",
    "ConcatMLP",
    "GaussianSkillModel",
    "RunningNormalizer",
    "ScaledBeta",
    "SkillDiscriminator",
    "make_beta_actor",
    "make_categorical_actor",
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
    "StateRepresentation",
    "build_from_spec",
    "build_spec",
    "record_spec",
    "register_builder",
]
