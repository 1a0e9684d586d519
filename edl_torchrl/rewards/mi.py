"""Mutual-information skill rewards (docs/reference.md §4.1, §4.2; Appendix A / §10).

Both are reward modules in the DESIGN.md sense: ``forward(td) -> Tensor[*B, 1]`` on transition tensordicts
(reading ``"skill_id"`` and ``("next", "observation")``), used through
:class:`~edl_torchrl.transforms.IntrinsicReward` on collected batches, replay-buffer samples or in the env.

* :class:`ReverseMIReward` (DIAYN-like): ``r = log q(z | s') - log p(z)``.
* :class:`ForwardMIReward` (DADS-like, the reference's state-only variant):
  ``r = log q(s' | z) - log sum_i p(z_i) q(s' | z_i)``; with a uniform prior this is
  ``log q(s'|z) - logsumexp_i log q(s'|z_i) + log K``. Computed with ``logsumexp``: the reference exponentiates
  directly and underflows to ±inf far from the skill means (§11.14).

Each exposes its trained model (``.model``) and a factory of its ``LossModule`` (``.make_loss()``), so the
learn stage can train the model alongside the policy.
"""
from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from torch import nn


__all__ = ["ReverseMIReward", "ForwardMIReward", "log_prior"]


def log_prior(num_skills: int, prior=None, device=None) -> torch.Tensor:
    """log p(z) ``[K]`` from ``None`` (uniform), a probability vector, or an object with ``.probs`` (SkillPrior)."""
    if prior is None:
        return torch.full((num_skills,), -math.log(num_skills), device=device)
    probs = prior.probs if hasattr(prior, "probs") else prior
    probs = torch.as_tensor(probs, dtype=torch.float32, device=device).flatten()
    if probs.numel() != num_skills:
        raise ValueError(f"prior must have num_skills={num_skills} entries, got {probs.numel()}")
    if (probs < 0).any() or probs.sum() <= 0:
        raise ValueError("prior probabilities must be non-negative and not all zero")
    return (probs / probs.sum()).log()


class ReverseMIReward(nn.Module):
    """``log q(z | s') - log p(z)`` with a skill discriminator q(z | s') (reverse MI, §4.1).

    Args:
        discriminator: a :class:`SkillDiscriminator` (or any module mapping states to ``[*B, K]`` logits).
        num_skills: K.
        prior: p(z): ``None`` = uniform (then ``-log p(z) = log K``), probabilities ``[K]``, or a SkillPrior.
        state_key, skill_id_key: entries read from the transition.
    """

    def __init__(
        self,
        discriminator: nn.Module,
        num_skills: int,
        prior=None,
        *,
        state_key=("next", "observation"),
        skill_id_key: str = "skill_id",
    ) -> None:
        super().__init__()
        self.discriminator = discriminator
        self.num_skills = int(num_skills)
        self.state_key, self.skill_id_key = state_key, skill_id_key
        self.register_buffer("log_p_z", log_prior(self.num_skills, prior))

    @property
    def model(self) -> nn.Module:
        return self.discriminator

    def make_loss(self, **kwargs):
        """The discriminator's cross-entropy ``LossModule`` (reads the same keys)."""
        from edl_torchrl.objectives.mi import DiscriminatorLoss

        return DiscriminatorLoss(self.discriminator, state_key=self.state_key, skill_id_key=self.skill_id_key, **kwargs)

    def reward_from(self, log_q_z: torch.Tensor, skill_id: torch.Tensor) -> torch.Tensor:
        """The formula on precomputed log q(. | s') ``[*B, K]`` -> ``[*B, 1]`` (used by the Appendix-A checks)."""
        log_q = log_q_z.gather(-1, skill_id.long().unsqueeze(-1))
        return log_q - self.log_p_z.to(log_q.device)[skill_id.long()].unsqueeze(-1)

    def forward(self, td: TensorDictBase) -> torch.Tensor:
        logits = self.discriminator(td.get(self.state_key))
        return self.reward_from(torch.log_softmax(logits, dim=-1), td.get(self.skill_id_key))


class ForwardMIReward(nn.Module):
    """``log q(s' | z) - log sum_i p(z_i) q(s' | z_i)`` with a skill model q(s' | z) (forward MI, §4.2).

    Args:
        skill_model: a :class:`GaussianSkillModel` (any module with ``log_prob_all(next_state) -> [*B, K]``).
        num_skills: K.
        prior: p(z) weighting the mixture (``None`` = uniform, giving ``... + log K``).
    """

    def __init__(
        self,
        skill_model: nn.Module,
        num_skills: int,
        prior=None,
        *,
        state_key=("next", "observation"),
        skill_id_key: str = "skill_id",
    ) -> None:
        super().__init__()
        if not hasattr(skill_model, "log_prob_all"):
            raise TypeError("skill_model must define log_prob_all(next_state) -> [*B, K] (e.g. GaussianSkillModel)")
        self.skill_model = skill_model
        self.num_skills = int(num_skills)
        self.state_key, self.skill_id_key = state_key, skill_id_key
        self.register_buffer("log_p_z", log_prior(self.num_skills, prior))

    @property
    def model(self) -> nn.Module:
        return self.skill_model

    def make_loss(self, **kwargs):
        """The skill model's squared-error ``LossModule`` (reads the same keys)."""
        from edl_torchrl.objectives.mi import SkillModelLoss

        return SkillModelLoss(self.skill_model, state_key=self.state_key, skill_id_key=self.skill_id_key, **kwargs)

    def reward_from(self, log_q_s: torch.Tensor, skill_id: torch.Tensor) -> torch.Tensor:
        """The formula on precomputed log q(s' | z_i) ``[*B, K]`` -> ``[*B, 1]``."""
        log_q = log_q_s.gather(-1, skill_id.long().unsqueeze(-1))
        log_mixture = torch.logsumexp(log_q_s + self.log_p_z.to(log_q_s.device), dim=-1, keepdim=True)
        return log_q - log_mixture

    def forward(self, td: TensorDictBase) -> torch.Tensor:
        log_q_s = self.skill_model.log_prob_all(td.get(self.state_key))
        return self.reward_from(log_q_s, td.get(self.skill_id_key))
