"""Skill models of the mutual-information baselines (docs/reference.md §4.1, §4.2).

* :class:`SkillDiscriminator` q(z | s'): MLP 2 -> 128 -> 128 -> K logits on the next state (reverse MI);
* :class:`GaussianSkillModel` q(s' | z): MLP one-hot(z) -> 128 -> 128 -> 2 gives the mean mu(z) of a fixed-variance
  Gaussian, ``log q(s'|z) = -||s' - mu(z)||^2`` (variance 1/2, constants dropped), as the reference (forward MI).
  It is not conditioned on s (the reference's choice, unlike DADS's q(s'|s, z)).

Both accept ``normalize_inputs`` (default off, as the square/bottleneck reference configs; the tree-maze
configs turn it on): the reference's running normaliser (§3.2) on the discriminator's input, or on the skill
model's *output* space (targets are normalised, means denormalised, statistics updated by the loss).
"""
from __future__ import annotations

from typing import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from edl_torchrl.modules.specs import record_spec
from edl_torchrl.modules.actors import ConcatMLP, RunningNormalizer

__all__ = ["SkillDiscriminator", "GaussianSkillModel"]


class SkillDiscriminator(nn.Module):
    """q_phi(z | s): logits over K skills from a state (reverse MI's discriminator, §4.1).

    Args:
        num_skills: K.
        state_dim: input width (2 for the mazes).
        hidden: hidden widths (reference: (128, 128); SMM's discriminator uses (128, 128, 128)).
        normalize_inputs: prepend the reference's running normaliser (§3.2), updated in training mode.
    """

    def __init__(
        self,
        num_skills: int,
        state_dim: int = 2,
        hidden: Sequence[int] = (128, 128),
        *,
        normalize_inputs: bool = False,
        device: torch.device | str | None = None,
    ) -> None:
        super().__init__()
        if num_skills < 2:
            raise ValueError(f"a skill discriminator needs num_skills >= 2, got {num_skills}")
        record_spec(self, "SkillDiscriminator", num_skills=num_skills, state_dim=state_dim, hidden=tuple(hidden),
                    normalize_inputs=normalize_inputs)
        self.num_skills, self.state_dim = int(num_skills), int(state_dim)
        self.net = ConcatMLP(state_dim, num_skills, hidden, normalize_inputs=normalize_inputs, device=device)

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        """Logits ``[*B, K]``."""
        return self.net(state)

    def log_posterior(self, state: torch.Tensor) -> torch.Tensor:
        """log q(. | s) ``[*B, K]``."""
        return F.log_softmax(self.net(state), dim=-1)

    def log_prob(self, state: torch.Tensor, skill_id: torch.Tensor) -> torch.Tensor:
        """log q(z | s) ``[*B]`` for indices ``skill_id`` ``[*B]``."""
        return self.log_posterior(state).gather(-1, skill_id.long().unsqueeze(-1)).squeeze(-1)


class GaussianSkillModel(nn.Module):
    """q_phi(s' | z) with mean mu_phi(one-hot z) and ``log q = -||s' - mu||^2`` (forward MI, §4.2).

    Args:
        num_skills: K (the input is one-hot(z)).
        state_dim: output width (2).
        hidden: hidden widths (reference (128, 128)).
        normalize_inputs: the reference's ``normalize_inputs=true`` behaviour: the MLP predicts normalised
            states, denormalised with a running normaliser over s' whose statistics the loss updates
            (:meth:`update_normalizer`).
    """

    def __init__(
        self,
        num_skills: int,
        state_dim: int = 2,
        hidden: Sequence[int] = (128, 128),
        *,
        normalize_inputs: bool = False,
        device: torch.device | str | None = None,
    ) -> None:
        super().__init__()
        if num_skills < 2:
            raise ValueError(f"a skill model needs num_skills >= 2, got {num_skills}")
        record_spec(self, "GaussianSkillModel", num_skills=num_skills, state_dim=state_dim, hidden=tuple(hidden),
                    normalize_inputs=normalize_inputs)
        self.num_skills, self.state_dim = int(num_skills), int(state_dim)
        self.net = ConcatMLP(num_skills, state_dim, hidden, device=device)
        self.output_normalizer = RunningNormalizer(state_dim, device=device) if normalize_inputs else None

    def _one_hot(self, skill_id: torch.Tensor) -> torch.Tensor:
        return F.one_hot(skill_id.long(), self.num_skills).to(self.net.mlp[0].weight.dtype)

    def forward_normalized(self, skill_id: torch.Tensor) -> torch.Tensor:
        """The MLP's raw prediction (normalised units when ``normalize_inputs``) ``[*B, state_dim]``."""
        return self.net(self._one_hot(skill_id))

    def forward(self, skill_id: torch.Tensor) -> torch.Tensor:
        """mu(z) in state units ``[*B, state_dim]`` for indices ``skill_id`` ``[*B]``."""
        mean = self.forward_normalized(skill_id)
        if self.output_normalizer is not None:
            mean = self.output_normalizer.denormalize(mean)
        return mean

    def means(self) -> torch.Tensor:
        """mu(z_k) for every skill ``[K, state_dim]`` (the method's "goal states", Appendix Fig. 7)."""
        device = self.net.mlp[0].weight.device
        return self(torch.arange(self.num_skills, device=device))

    def log_prob_all(self, next_state: torch.Tensor) -> torch.Tensor:
        """log q(s' | z_k) for every k ``[*B, K]`` (up to a constant)."""
        mu = self.means()
        return -(next_state.unsqueeze(-2) - mu).pow(2).sum(-1)

    def log_prob(self, next_state: torch.Tensor, skill_id: torch.Tensor) -> torch.Tensor:
        """log q(s' | z) ``[*B]`` (up to a constant)."""
        return -(next_state - self(skill_id)).pow(2).sum(-1)

    @torch.no_grad()
    def update_normalizer(self, next_state: torch.Tensor) -> None:
        if self.output_normalizer is not None:
            self.output_normalizer.update(next_state)
