"""EDL rewards from a frozen VQ-VAE (docs/reference.md §4.4-§4.6, §11.1).

Every reward is an ``nn.Module`` whose ``forward(td) -> Tensor[*B, 1]`` reads a transition tensordict: the
skill index ``"skill_id"`` ``[*B]`` and the next state ``("next", "observation")`` ``[*B, 2]`` (plus
``"antigoal"`` and the last-step flag for Sibling Rivalry). The goal of skill z is its VQ-VAE centroid
``c_z = decode(e_z)``, stored as a frozen buffer, so the rewards never change during Learn.

* :class:`EDLDenseReward`: ``1[d <= 0.15] - d`` with ``d = ||s' - c_z||`` (L2, not squared): the reference
  code's ``shaped_type="dense"`` (EDL without SR, §4.5). This is what the released results optimise.
* :class:`EDLLogLikelihoodReward`: ``-||s' - c_z||^2``: the paper's ``log q(s'|z)`` up to a constant.
* :class:`EDLSiblingRivalryReward`: ``1[d <= 0.15] + 1[last step] * min(0, ||s_T - ag|| - ||s_T - g||)``:
  the reference's EDL+SR ``shaped_type="terminal"`` with the rectified anti-goal term (§4.6).
* :class:`EDLPosteriorReward`: the reverse form ``q(z|s')`` with the VQ-VAE's one-hot nearest-code posterior
  (paper Appendix B; eq. 27).
"""
from __future__ import annotations

import math
from typing import Literal

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor, nn

from edl_torchrl.envs.point_maze import SUCCESS_RADIUS
from edl_torchrl.modules.vqvae import VQVAE

__all__ = [
    "EDLGoalReward",
    "EDLDenseReward",
    "EDLLogLikelihoodReward",
    "EDLSiblingRivalryReward",
    "EDLPosteriorReward",
    "SUCCESS_RADIUS",
    "centroid_log_likelihood",
    "goal_table",
]


def centroid_log_likelihood(states: Tensor, goals: Tensor) -> Tensor:
    """``-||s - c||^2`` of states ``[..., 2]`` to goals ``[..., 2]`` (broadcast) -> ``[...]``: the paper's
    ``log q(s|z)`` up to a constant; the reward of :class:`EDLLogLikelihoodReward` and of its reward maps."""
    return -(states - goals).pow(2).sum(-1)


def goal_table(centroids: Tensor | VQVAE) -> Tensor:
    """The goals ``[K, state_dim]`` of a goal table or of a VQ-VAE (its decoded codes), as a detached copy."""
    if isinstance(centroids, VQVAE):
        centroids = centroids.centroids()
    centroids = torch.as_tensor(centroids, dtype=torch.float32).detach()
    if centroids.ndim != 2:
        raise ValueError(f"centroids must have shape [K, state_dim], got {tuple(centroids.shape)}")
    return centroids.clone()


class EDLGoalReward(nn.Module):
    """Base class: a goal-reaching reward whose goal for skill z is the frozen centroid ``c_z``.

    Args:
        centroids: ``[K, state_dim]`` goals, or a :class:`VQVAE` (its centroids are copied once).
        skill_id_key: the skill index entry (``[*B]`` long).
        next_observation_key: the next-state entry.
    """

    def __init__(
        self,
        centroids: Tensor | VQVAE,
        *,
        skill_id_key: NestedKey = "skill_id",
        next_observation_key: NestedKey = ("next", "observation"),
    ):
        super().__init__()
        self.register_buffer("centroids", goal_table(centroids))
        self.skill_id_key = skill_id_key
        self.next_observation_key = next_observation_key

    @property
    def num_skills(self) -> int:
        return self.centroids.shape[0]

    def goal(self, td: TensorDictBase) -> Tensor:
        """c_z for every transition [*B, state_dim]."""
        skill_id = td.get(self.skill_id_key)
        if skill_id.dtype.is_floating_point:
            raise TypeError(f"{self.skill_id_key!r} must hold integer skill indices, got {skill_id.dtype}")
        return self.centroids[skill_id.long()]

    def next_state(self, td: TensorDictBase) -> Tensor:
        return td.get(self.next_observation_key)

    def distance(self, td: TensorDictBase) -> Tensor:
        """||s' - c_z|| [*B, 1]."""
        return (self.next_state(td) - self.goal(td)).norm(dim=-1, keepdim=True)

    def extra_repr(self) -> str:
        return f"num_skills={self.num_skills}"


class EDLDenseReward(EDLGoalReward):
    """``r = 1[d <= success_radius] - d``, ``d = ||s' - c_z||``: the reference's default EDL reward (§4.5).

    The success bonus is paid on every step inside the radius (episodes do not end on success).
    """

    def __init__(self, centroids: Tensor | VQVAE, success_radius: float = SUCCESS_RADIUS, **keys):
        super().__init__(centroids, **keys)
        self.success_radius = float(success_radius)

    def forward(self, td: TensorDictBase) -> Tensor:
        d = self.distance(td)
        return (d <= self.success_radius).to(d.dtype) - d


class EDLLogLikelihoodReward(EDLGoalReward):
    """``r = -||s' - c_z||^2``: the paper's ``log q(s'|z)`` (Gaussian decoder, constants dropped; §11.1)."""

    def forward(self, td: TensorDictBase) -> Tensor:
        return centroid_log_likelihood(self.next_state(td), self.goal(td)).unsqueeze(-1)


class EDLSiblingRivalryReward(EDLGoalReward):
    """Sibling Rivalry's terminal reward with an anti-goal (reference ``shaped_type="terminal"``, §4.6).

    ``r_t = 1[||s_{t+1} - g|| <= 0.15] + 1[t = T-1] * min(0, ||s_T - ag|| - ||s_T - g||)``

    with ``g = c_z`` and ``ag`` the sibling's achieved state (``"antigoal"``, written by
    :class:`~edl_torchrl.stages.SiblingRivalry`). The anti-goal term is paid only on the last transition,
    marked by ``last_step_key`` (default ``("next", "done")``: every episode is exactly T steps long), and is
    clipped at 0 from above when ``rectify`` (the reference's ``rect=True``).

    ``state_distance`` (a :class:`~edl_torchrl.distances.StateDistance` built for these centroids, e.g. an
    :class:`~edl_torchrl.distances.ExploredGraphDistance`) replaces the two Euclidean distances of the terminal
    term with wall-aware ones; the success bonus keeps the Euclidean radius. None (default): the original.
    """

    def __init__(
        self,
        centroids: Tensor | VQVAE,
        success_radius: float = SUCCESS_RADIUS,
        *,
        antigoal_key: NestedKey = "antigoal",
        last_step_key: NestedKey = ("next", "done"),
        rectify: bool = True,
        state_distance: nn.Module | None = None,
        **keys,
    ):
        super().__init__(centroids, **keys)
        self.success_radius = float(success_radius)
        self.antigoal_key = antigoal_key
        self.last_step_key = last_step_key
        self.rectify = bool(rectify)
        self.state_distance = state_distance

    def forward(self, td: TensorDictBase) -> Tensor:
        next_state, goal = self.next_state(td), self.goal(td)
        d_goal = (next_state - goal).norm(dim=-1, keepdim=True)
        last = td.get(self.last_step_key).reshape(d_goal.shape).to(d_goal.dtype)
        if self.state_distance is None:
            d_antigoal = (next_state - td.get(self.antigoal_key)).norm(dim=-1, keepdim=True)
            shaped = self.terminal_term(d_goal, d_antigoal)
        else:  # wall-aware distances, computed on the last steps only (the term is zero elsewhere)
            rows = last.squeeze(-1) > 0
            final, skill = next_state[rows], td.get(self.skill_id_key)[rows]
            shaped = torch.zeros_like(d_goal)
            shaped[rows] = self.terminal_term(self.state_distance.to_goal(final, skill).unsqueeze(-1),
                                              self.state_distance.pairwise(final, td.get(self.antigoal_key)[rows])
                                              .unsqueeze(-1))
        return (d_goal <= self.success_radius).to(d_goal.dtype) + last * shaped

    def terminal_term(self, d_goal: Tensor, d_antigoal: Tensor) -> Tensor:
        """``d(s_T, ag) - d(s_T, g)``, clipped at 0 from above when ``rectify``."""
        shaped = d_antigoal - d_goal
        return shaped.clamp(max=0.0) if self.rectify else shaped


class EDLPosteriorReward(nn.Module):
    """Reverse-form reward from the VQ-VAE posterior ``q(z|s')``, one-hot at the nearest code (Appendix B).

    ``form="probability"`` (default): ``r = q(z|s') = 1[nearest code of s' == z]``, bounded in {0, 1}.
    ``form="log"``: ``r = log q(z|s') - log p(z)`` with a uniform p(z) (the DIAYN-style reverse MI reward),
    where the -inf of a one-hot posterior is floored at ``log_floor`` so the return stays finite.
    """

    def __init__(
        self,
        vqvae: VQVAE,
        form: Literal["probability", "log"] = "probability",
        log_floor: float = -10.0,
        *,
        skill_id_key: NestedKey = "skill_id",
        next_observation_key: NestedKey = ("next", "observation"),
    ):
        super().__init__()
        if form not in ("probability", "log"):
            raise ValueError(f"form must be 'probability' or 'log', got {form!r}")
        if not isinstance(vqvae, VQVAE):
            raise TypeError(f"EDLPosteriorReward needs the VQVAE itself (its encoder), got {type(vqvae).__name__}")
        self.vqvae = vqvae.requires_grad_(False)
        self.form = form
        self.log_floor = float(log_floor)
        self.skill_id_key = skill_id_key
        self.next_observation_key = next_observation_key

    @property
    def num_skills(self) -> int:
        return self.vqvae.codebook_size

    @torch.no_grad()
    def forward(self, td: TensorDictBase) -> Tensor:
        next_state = td.get(self.next_observation_key)
        same = (self.vqvae.assign(next_state) == td.get(self.skill_id_key)).unsqueeze(-1).to(next_state.dtype)
        if self.form == "probability":
            return same
        return torch.where(same > 0, 0.0, self.log_floor) + math.log(self.num_skills)
