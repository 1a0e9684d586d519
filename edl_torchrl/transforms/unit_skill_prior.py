"""UnitSkillPrior: continuous skills, z uniform on the unit sphere of R^D (METRA's continuous skills).

Training rows draw a fresh unit vector at every reset (``"skill_id"`` -1: no index). A fixed table of K
evaluation directions is the prior's embedding, so a forced ``"start_skill_id"`` k >= 0 (what
:func:`~edl_torchrl.eval.rollout_skills` sets) gives direction k and continuous skills are evaluated,
plotted and summarised as K skills, exactly as one-hot ones. In 2-D the K directions are evenly spaced
angles ``2 pi k / K``; in more dimensions a seeded draw of K unit vectors.
"""
from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded, Composite

from edl_torchrl.transforms.skill_prior import SkillPrior

__all__ = ["UnitSkillPrior", "evaluation_directions"]


def evaluation_directions(num_directions: int, dim: int, seed: int = 0) -> torch.Tensor:
    """``[K, D]`` unit vectors: evenly spaced angles in 2-D, else K seeded Gaussian draws, normalised."""
    if num_directions < 1 or dim < 1:
        raise ValueError(f"need num_directions >= 1 and dim >= 1, got {num_directions} and {dim}")
    if dim == 2:
        angles = torch.arange(num_directions, dtype=torch.float32) * (2 * math.pi / num_directions)
        return torch.stack([angles.cos(), angles.sin()], -1)
    if dim == 1:
        return torch.tensor([[1.0], [-1.0]]).repeat(math.ceil(num_directions / 2), 1)[:num_directions]
    draws = torch.randn(num_directions, dim, generator=torch.Generator().manual_seed(seed))
    return draws / draws.norm(dim=-1, keepdim=True)


class UnitSkillPrior(SkillPrior):
    """Skills z ~ Uniform(unit sphere of R^``dim``) for training; ``num_directions`` fixed ones for evaluation.

    Args:
        dim: D, the skill width.
        num_directions: K, the evaluation directions (forced skill ids 0..K-1).
        seed: seed of the private generator (as :class:`SkillPrior`).
        device: where the buffers live.
    """

    def __init__(self, dim: int, num_directions: int = 10, *, seed: int | None = None,
                 device: torch.device | str | None = None, **keys) -> None:
        super().__init__(num_directions, embedding=evaluation_directions(num_directions, dim), seed=seed,
                         device=device, **keys)

    def sample_unit(self, n: int) -> torch.Tensor:
        """``n`` unit vectors ``[n, D]`` from the private generator (on the embedding's device)."""
        draws = torch.randn(n, self.skill_dim, generator=self.generator)
        return (draws / draws.norm(dim=-1, keepdim=True).clamp_min(1e-12)).to(self.embedding.device)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        forced = tensordict.get(self.start_skill_id_key, None) if tensordict is not None else None
        tensordict_reset = super()._reset(tensordict, tensordict_reset)
        shape = tensordict_reset.batch_size
        drawn = self.sample_unit(shape.numel()).view(*shape, self.skill_dim).to(tensordict_reset.device)
        free = torch.ones(shape, dtype=torch.bool, device=drawn.device)
        if forced is not None:
            free = forced.to(drawn.device).reshape(shape) < 0
        skill = torch.where(free.unsqueeze(-1), drawn, tensordict_reset.get(self.skill_key))
        tensordict_reset.set(self.skill_key, skill)
        tensordict_reset.set(self.skill_id_key, torch.where(free, -1, tensordict_reset.get(self.skill_id_key)))
        return tensordict_reset

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Outside an env: ``"skill"`` from a given ``"skill_id"`` (the evaluation directions), else drawn."""
        if self.skill_id_key in tensordict.keys():
            return super().forward(tensordict)
        n = tensordict.batch_size.numel()
        tensordict.set(self.skill_key, self.sample_unit(n).view(*tensordict.batch_size, self.skill_dim))
        tensordict.set(self.skill_id_key, torch.full(tensordict.batch_size, -1, dtype=torch.long,
                                                     device=tensordict.device))
        return tensordict

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        shape, device = observation_spec.shape, observation_spec.device
        observation_spec[self.skill_id_key] = Bounded(-1, self.num_skills - 1, shape=shape, dtype=torch.long,
                                                      device=device)
        observation_spec[self.skill_key] = Bounded(-1.0, 1.0, shape=(*shape, self.skill_dim), dtype=torch.float32,
                                                   device=device)
        return observation_spec

    def __repr__(self) -> str:
        return f"{self.__class__.__name__}(dim={self.skill_dim}, evaluation directions={self.num_skills})"
