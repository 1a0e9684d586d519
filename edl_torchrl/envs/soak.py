"""A physics soak: many random steps through ``Maze.move``, counting every way an agent could
leave the maze.

Use it on your own mazes (``Maze.from_ascii``) before training on them, and to compare the two
corner rules. Each step moves every agent by a uniform random action in [-0.95, 0.95]^2, and every
``diagonal_every``-th step by a full diagonal push sign(u) * 0.95 (actions that drive agents into
corners, where the collision rule is most delicate). An *escape* is a step that starts in the free
cells and ends outside them; a *wall crossing* is a step whose straight segment passes through a
unit wall. Escaped agents are put back at start states so the soak keeps sampling the maze.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field

import torch

from .maze import DOWN, LEFT, RIGHT, UP, Maze

__all__ = ["SoakReport", "soak_move"]


@dataclass
class SoakReport:
    """What a soak found: counts over ``steps`` single-agent steps, and up to 8 escaping or
    wall-crossing steps (start position, displacement, result) to reproduce them with ``Maze.move``."""

    maze: str
    corner_rule: str
    dtype: str
    steps: int
    escapes: int
    wall_crossings: int
    examples: list = field(default_factory=list)

    def per_million(self, count: int) -> float:
        return count * 1e6 / max(self.steps, 1)

    def to_dict(self) -> dict:
        return asdict(self)


def soak_move(
    maze: Maze,
    steps: int,
    num_envs: int = 8192,
    seed: int = 0,
    diagonal_every: int = 7,
    dtype: torch.dtype = torch.float32,
) -> SoakReport:
    """Run ``ceil(steps / num_envs)`` batched steps of ``num_envs`` agents and count escapes and
    wall crossings (see the module docstring). Deterministic given ``seed``."""
    if steps < 1 or num_envs < 1 or diagonal_every < 1:
        raise ValueError(f"steps, num_envs and diagonal_every must be >= 1, got {steps}, {num_envs}, "
                         f"{diagonal_every}")
    if dtype not in (torch.float32, torch.float64):
        raise ValueError(f"dtype must be torch.float32 or torch.float64, got {dtype}")
    g = torch.Generator(device=maze.device).manual_seed(seed)
    pos = maze.sample_start(num_envs, generator=g).to(dtype)
    report = SoakReport(maze.name, maze.corner_rule, str(dtype).replace("torch.", ""), 0, 0, 0)
    for step in range(-(-steps // num_envs)):
        delta = (torch.rand(num_envs, 2, generator=g, device=maze.device, dtype=dtype) * 2 - 1) * 0.95
        if step % diagonal_every == diagonal_every - 1:
            delta = torch.sign(delta) * 0.95
        new = maze.move(pos, delta, generator=g)
        escaped = maze.cell_index(new) < 0
        crossed = crosses_wall(maze, pos, new)
        report.escapes += int(escaped.sum())
        report.wall_crossings += int(crossed.sum())
        for i in (escaped | crossed).nonzero().squeeze(1).tolist()[: 8 - len(report.examples)]:
            report.examples.append((pos[i].tolist(), delta[i].tolist(), new[i].tolist()))
        if bool(escaped.any()):
            new[escaped] = maze.sample_start(int(escaped.sum()), generator=g).to(dtype)
        pos = new
        report.steps += num_envs
    return report


def crosses_wall(maze: Maze, start: torch.Tensor, end: torch.Tensor) -> torch.Tensor:
    """Whether each straight segment start -> end ([N, 2] each) passes through a unit wall, [N] bool.

    A step's true path bends where it slides along a wall, but it stays on the near side of that
    wall, as does its chord; so a chord through a wall means the step went through one. Computed
    in float64 (exact enough for float32 inputs); a chord through a grid corner point counts only
    if walls lie on both sides of that point (a wall's end point can be grazed)."""
    start, end = start.double(), end.double()
    crossed = torch.zeros(start.shape[0], dtype=torch.bool, device=start.device)
    for axis, (neg_side, pos_side) in enumerate([(LEFT, RIGHT), (DOWN, UP)]):
        other = 1 - axis
        cell = torch.round(start[:, axis])
        step = torch.round(end[:, axis]) - cell
        moved = step != 0
        boundary = cell + 0.5 * step
        t = (boundary - start[:, axis]) / torch.where(moved, end[:, axis] - start[:, axis], 1.0)
        at = start[:, other] + t * (end[:, other] - start[:, other])
        side = torch.where(step > 0, pos_side, neg_side)
        blocked = moved
        # the cell beside the crossing point: round(at), or both cells when at is a corner point
        for other_cell in (torch.floor(at + 0.5), torch.ceil(at + 0.5) - 1.0):  # round half up / down
            before = torch.empty_like(start)
            before[:, axis], before[:, other] = cell, other_cell
            blocked = blocked & maze.wall_between(before, side)
        crossed |= blocked
    return crossed
