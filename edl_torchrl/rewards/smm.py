"""SMMReward: State Marginal Matching's intrinsic reward with a uniform target (docs/reference.md §4.3).

``r = nu_D * [log q_D(z | s') + log K] + nu_rho * novelty(s', z)``

* ``q_D(z | s')``: a skill discriminator (:class:`~edl_torchrl.modules.SkillDiscriminator`, 2 → 128×3 → K);
  ``log q_D + log K`` is ``log q_D(z|s') − log p(z)`` for the uniform mixture prior.
* ``novelty``: Σ_dims (x − x̂)² of a :class:`~edl_torchrl.modules.vae.VAEDensity` over x = [s', one_hot(z)],
  a stand-in for −log q(s'|z); the uniform target's log p*(s) is a constant and dropped.
* Reference weights: ``nu_D`` = 1, ``nu_rho`` = 0.05 (square maze) or 1 (tree maze).

It is a DESIGN.md reward module (``forward(td) -> [*B, 1]``); use it through
:class:`~edl_torchrl.transforms.IntrinsicReward` on replay-buffer samples (recomputed with the current models)
or on collected data (frozen at collection, the reference's behaviour, §11.9).
"""
from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from torch import nn

from edl_torchrl.modules.vae import VAEDensity

__all__ = ["SMMReward"]


class SMMReward(nn.Module):
    """``nu_D * [log q_D(z|s') + log K] + nu_rho * novelty(s', z)`` on transition tensordicts.

    Args:
        discriminator: module mapping states ``[*B, 2]`` to skill logits ``[*B, K]``.
        density: the :class:`VAEDensity` over ``[s', skill]``.
        num_skills: K.
        nu_discriminator: ν_D (reference ``im_params.nu`` = 1).
        nu_density: ν_ρ (reference ``density_params.nu``: 0.05 square, 1 tree).
        state_key, skill_id_key, skill_key: entries read from the transition.
    """

    def __init__(self, discriminator: nn.Module, density: VAEDensity, num_skills: int, *,
                 nu_discriminator: float = 1.0, nu_density: float = 0.05,
                 state_key=("next", "observation"), skill_id_key: str = "skill_id", skill_key: str = "skill") -> None:
        super().__init__()
        if num_skills < 2:
            raise ValueError(f"SMMReward needs num_skills >= 2, got {num_skills}")
        self.discriminator, self.density = discriminator, density
        self.num_skills = int(num_skills)
        self.nu_discriminator, self.nu_density = float(nu_discriminator), float(nu_density)
        self.state_key, self.skill_id_key, self.skill_key = state_key, skill_id_key, skill_key

    def terms(self, td: TensorDictBase) -> dict[str, torch.Tensor]:
        """The two reward terms ``[*B]``: ``discriminator`` (log q_D(z|s') + log K) and ``novelty``."""
        state = td.get(self.state_key)
        skill_id = td.get(self.skill_id_key).long()
        log_q = torch.log_softmax(self.discriminator(state), -1).gather(-1, skill_id.unsqueeze(-1)).squeeze(-1)
        novelty = self.density.novelty(VAEDensity.make_input(state, td.get(self.skill_key)))
        return {"discriminator": log_q + math.log(self.num_skills), "novelty": novelty}

    def forward(self, td: TensorDictBase) -> torch.Tensor:
        terms = self.terms(td)
        reward = self.nu_discriminator * terms["discriminator"] + self.nu_density * terms["novelty"]
        return reward.unsqueeze(-1)
