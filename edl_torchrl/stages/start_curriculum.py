"""A reverse start-state curriculum along each skill's path (Go-Explore's and UPSIDE's idea, for EDL+SR).

A share of the training sibling pairs start from an explored state on their skill's shortest path from the
start to its centroid instead of the start cell. Early on these starts lie near the centroid; their frontier
moves back along the path until, after ``ramp`` of the training batches, any point of the path may be chosen.
Evaluation always starts from the start cell, so what is measured is what the skill does from there.

Paths come from an :class:`~edl_torchrl.distances.ExploredGraphDistance`: a node lies on skill k's path when
``d(start, n) + d(n, c_k) <= d(start, c_k) + slack``. Nothing reads the maze's walls.
"""
from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["PathStartCurriculum"]


class PathStartCurriculum:
    """Start states along each skill's path, with a frontier that moves back from the goal to the start.

    Args:
        distance: the graph distance whose goals are the skills' centroids (its nodes are the candidate starts).
        start: ``[2]`` the start the paths begin at (the start cell's centre).
        total_batches: training batches of the run (epochs x updates per epoch): the clock of the frontier.
        share: the share of pairs that start on their path (the rest use the usual start rule).
        ramp: the share of training over which the frontier moves from the goal back to the start.
        slack: how much longer than the shortest path a path through a node may be.
    """

    def __init__(self, distance, start: Tensor, total_batches: int, *, share: float = 0.5, ramp: float = 0.5,
                 slack: float = 1.0):
        if not 0.0 < share <= 1.0:
            raise ValueError(f"share must lie in (0, 1], got {share}")
        if not 0.0 < ramp <= 1.0:
            raise ValueError(f"ramp must lie in (0, 1], got {ramp}")
        if total_batches < 1:
            raise ValueError(f"total_batches must be positive, got {total_batches}")
        nodes, goal_table = distance.nodes, distance.goal_table  # [M, 2], [K, M]
        from_start = distance.pairwise(start.to(nodes).reshape(1, 2).expand_as(nodes), nodes)  # [M]
        path_length = distance.to_goal(start.to(nodes).reshape(1, 2).expand(goal_table.shape[0], 2),
                                       torch.arange(goal_table.shape[0], device=nodes.device))  # [K]
        self.on_path = from_start.unsqueeze(0) + goal_table <= path_length.unsqueeze(1) + slack  # [K, M]
        self.to_goal, self.path_length, self.nodes = goal_table, path_length, nodes
        self.total_batches, self.share, self.ramp = int(total_batches), float(share), float(ramp)
        self.batches = 0

    @property
    def progress(self) -> float:
        """How far back the frontier has moved: 0 at the goal, 1 at the start."""
        return min(1.0, self.batches / (self.ramp * self.total_batches))

    def frontier(self, skill_ids: Tensor) -> Tensor:
        """``[n]`` the largest distance to the goal a curriculum start of each skill may have now."""
        return self.progress * self.path_length[skill_ids]

    def starts(self, skill_ids: Tensor, default: Tensor, generator: torch.Generator) -> Tensor:
        """``default [n, 2]`` starts, a ``share`` of them replaced by nodes on their skill's path inside the
        frontier (uniformly among those; the node nearest the goal when none is inside yet)."""
        skill_ids = skill_ids.to(self.nodes.device).long()
        eligible = self.on_path[skill_ids] & (self.to_goal[skill_ids] <= self.frontier(skill_ids).unsqueeze(1))
        nearest = torch.where(self.on_path[skill_ids], self.to_goal[skill_ids], torch.inf).argmin(dim=1)
        eligible[torch.arange(len(skill_ids), device=eligible.device), nearest] |= ~eligible.any(dim=1)
        weights = eligible.float()
        pick = torch.multinomial(weights, 1, generator=generator).squeeze(1)
        use = torch.rand(len(skill_ids), generator=generator, device=generator.device) < self.share
        return torch.where(use.to(default.device).unsqueeze(1), self.nodes[pick].to(default), default)

    def step(self) -> None:
        """One training batch was collected."""
        self.batches += 1

    def state_dict(self) -> dict:
        return {"batches": self.batches}

    def load_state_dict(self, state: dict) -> None:
        self.batches = int(state["batches"])
