"""Potential-based shaping of a goal-reaching reward with a (wall-aware) distance to the skill's goal.

``r' = r + weight * (d(s, c_z) - gamma * d(s', c_z))``: the potential ``Phi(s) = -d(s, c_z)`` (Ng et al., 1999),
so the optimal policies of ``r`` are kept while every step towards the goal, measured around the walls by an
:class:`~edl_torchrl.distances.ExploredGraphDistance`, pays at once. With ``gamma = 1`` (Sibling Rivalry's) an
episode's shaping sums to ``d(s_0, c_z) - d(s_T, c_z)``.
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor, nn

__all__ = ["PotentialShaping"]


class PotentialShaping(nn.Module):
    """Adds ``weight * (d(s, c_z) - gamma * d(s', c_z))`` to ``base``'s reward (see the module docstring).

    Args:
        base: the reward to shape (its ``goal`` / ``distance`` methods stay available: Sibling Rivalry and the
            completion test read them).
        state_distance: a :class:`~edl_torchrl.distances.StateDistance` whose ``to_goal`` goals are the skills'.
        weight: the shaping scale.
        gamma: the discount the learner uses (Sibling Rivalry: 1).
    """

    def __init__(self, base: nn.Module, state_distance: nn.Module, weight: float = 1.0, gamma: float = 1.0, *,
                 skill_id_key: NestedKey = "skill_id", observation_key: NestedKey = "observation",
                 next_observation_key: NestedKey = ("next", "observation")):
        super().__init__()
        if weight <= 0:
            raise ValueError(f"the shaping weight must be positive, got {weight}")
        self.base, self.state_distance = base, state_distance
        self.weight, self.gamma = float(weight), float(gamma)
        self.skill_id_key, self.observation_key, self.next_observation_key = (skill_id_key, observation_key,
                                                                              next_observation_key)

    def goal(self, td: TensorDictBase) -> Tensor:
        return self.base.goal(td)

    def distance(self, td: TensorDictBase) -> Tensor:
        return self.base.distance(td)

    @property
    def num_skills(self) -> int:
        return self.base.num_skills

    def potential_difference(self, td: TensorDictBase) -> Tensor:
        """``d(s, c_z) - gamma * d(s', c_z)`` ``[*B, 1]``.

        On a batch of whole episodes (``[..., T]`` whose step t+1 starts where step t ended, as the Learn
        stage's batches), each state's distance is computed once: T + 1 queries per episode instead of 2T.
        """
        skill = td.get(self.skill_id_key)
        obs, next_obs = td.get(self.observation_key), td.get(self.next_observation_key)
        if _chained(obs, next_obs, skill):
            states = torch.cat([obs[..., :1, :], next_obs], dim=-2)
            distances = self.state_distance.to_goal(states, torch.cat([skill[..., :1], skill], dim=-1))
            before, after = distances[..., :-1], distances[..., 1:]
        else:
            before = self.state_distance.to_goal(obs, skill)
            after = self.state_distance.to_goal(next_obs, skill)
        return (before - self.gamma * after).unsqueeze(-1)

    def forward(self, td: TensorDictBase) -> Tensor:
        return self.base(td) + self.weight * self.potential_difference(td)

    def extra_repr(self) -> str:
        return f"weight={self.weight}, gamma={self.gamma}"


def _chained(obs: Tensor, next_obs: Tensor, skill: Tensor) -> bool:
    """True when ``obs`` ``[..., T, D]`` are episodes along their second-last dim: every step after the first
    starts at the previous step's next state, with the same skill."""
    if obs.ndim < 3 or obs.shape[-2] < 2 or skill.shape != obs.shape[:-1]:
        return False
    return bool(torch.equal(obs[..., 1:, :], next_obs[..., :-1, :]) and torch.equal(skill[..., 1:], skill[..., :-1]))
