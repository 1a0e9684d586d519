"""The state-distance contract and its plain Euclidean form."""
from __future__ import annotations

from typing import Protocol, runtime_checkable

import torch
from torch import Tensor, nn

__all__ = ["EuclideanDistance", "StateDistance"]


@runtime_checkable
class StateDistance(Protocol):
    """A distance between states that rewards and Sibling Rivalry use in place of ``||a - b||``.

    ``pairwise(a, b)``: states ``[*B, D]`` and ``[*B, D]`` -> ``[*B]``.
    ``to_goal(states, goal_id)``: states ``[*B, D]`` and goal indices ``[*B]`` (long) -> ``[*B]``, the distance
    to the goals the distance was built for (EDL: the skill centroids ``c_z``).
    ``to_all_goals(states)``: ``[*B, D]`` -> ``[*B, K]``, the distance to every goal.
    """

    def pairwise(self, a: Tensor, b: Tensor) -> Tensor: ...

    def to_goal(self, states: Tensor, goal_id: Tensor) -> Tensor: ...

    def to_all_goals(self, states: Tensor) -> Tensor: ...


class EuclideanDistance(nn.Module):
    """``||a - b||``; ``to_goal`` against a fixed goal table ``[K, D]`` (EDL's centroids)."""

    def __init__(self, goals: Tensor):
        super().__init__()
        goals = torch.as_tensor(goals, dtype=torch.float32).detach()
        if goals.ndim != 2:
            raise ValueError(f"goals must have shape [K, D], got {tuple(goals.shape)}")
        self.register_buffer("goals", goals.clone())

    def pairwise(self, a: Tensor, b: Tensor) -> Tensor:
        return (a - b).norm(dim=-1)

    def to_goal(self, states: Tensor, goal_id: Tensor) -> Tensor:
        return (states - self.goals[goal_id.long()]).norm(dim=-1)

    def to_all_goals(self, states: Tensor) -> Tensor:
        return (states.unsqueeze(-2) - self.goals).norm(dim=-1)
