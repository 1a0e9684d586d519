"""METRA's intrinsic reward ``(phi(s') - phi(s))^T z``: move along the skill's direction in phi's space.

With phi under METRA's constraint (one env step moves phi by at most one unit), the return of a skill is the
distance travelled along z, so skills are rewarded for going far, in temporal distance, each its own way.
Discrete skills (one-hot z over K) use METRA's centred code ``(onehot(z) - 1/K) K / (K - 1)``, so each
skill's direction is its own axis minus the mean of all: the K directions sum to zero.
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torch import nn

from edl_torchrl.modules.representation import StateRepresentation

__all__ = ["MetraReward", "skill_directions"]


def skill_directions(skill: torch.Tensor, discrete: bool) -> torch.Tensor:
    """The direction in phi's space a skill vector rewards: METRA's centred one-hot for discrete skills
    (``[*B, K]``, K >= 2), else the vector itself (continuous skills are unit vectors already)."""
    if not discrete:
        return skill
    k = skill.shape[-1]
    if k < 2:
        raise ValueError(f"discrete skills need K >= 2, got one-hot width {k}")
    return (skill - 1.0 / k) * (k / (k - 1))


class MetraReward(nn.Module):
    """``reward(td) = (phi(s') - phi(s)) . direction(z)`` ``[*B, 1]``, reading ``"observation"``,
    ``("next", "observation")`` and ``"skill"`` (for :class:`~edl_torchrl.transforms.IntrinsicReward`).

    Args:
        phi: the representation (:class:`~edl_torchrl.modules.StateRepresentation`) whose width equals the
            skill vector's.
        discrete: skills are one-hot (centred, :func:`skill_directions`) rather than unit vectors.
    """

    def __init__(self, phi: StateRepresentation, discrete: bool) -> None:
        super().__init__()
        self.phi, self.discrete = phi, bool(discrete)

    def phi_steps(self, td: TensorDictBase) -> torch.Tensor:
        """``phi(s') - phi(s)`` ``[*B, dim]`` (one forward pass over both states)."""
        states = torch.stack([td.get("observation"), td.get(("next", "observation"))])
        phi = self.phi(states)
        return phi[1] - phi[0]

    def directions(self, td: TensorDictBase) -> torch.Tensor:
        skill = td.get("skill")
        if skill.shape[-1] != self.phi.dim:
            raise ValueError(f"the skill vector has width {skill.shape[-1]} but phi has {self.phi.dim}: METRA "
                             "needs phi as wide as the skill")
        return skill_directions(skill.to(torch.float32), self.discrete)

    def forward(self, td: TensorDictBase) -> torch.Tensor:
        return (self.phi_steps(td) * self.directions(td)).sum(-1, keepdim=True)
