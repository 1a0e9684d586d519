"""Skill-evaluation metrics: pure, vectorised tensor functions.

* :func:`cell_coverage` - fraction of the maze's unit cells entered by any state (the coverage claim).
* :func:`final_state_spread` - per skill, how concentrated the final states of its rollouts are.
* :func:`mutual_information_estimate` - a lower bound on I(S; Z) from a classifier q(z|s) fit on states.
* :func:`state_entropy` / :func:`max_state_entropy` - entropy of a histogram over the maze's free space
  (e.g. of an SMM replay buffer).
* :func:`skills_outside` - which skills end outside a region (e.g. the bottleneck maze's start room).

``maze`` is any object with ``cells`` ([C, 2] cell centres) and ``cell_index(pos) -> [N] long`` (index into
``cells``, -1 outside the free space), i.e. :class:`edl_torchrl.envs.Maze`.
"""
from __future__ import annotations

import math
from typing import Callable

import torch
from torch import Tensor, nn

__all__ = [
    "visited_cells",
    "cell_coverage",
    "final_state_spread",
    "skills_outside",
    "goal_success",
    "mutual_information_estimate",
    "state_entropy",
    "max_state_entropy",
]


def _as_points(positions: Tensor, name: str = "positions") -> Tensor:
    if not isinstance(positions, Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(positions).__name__}")
    if positions.ndim < 1 or positions.shape[-1] != 2:
        raise ValueError(f"{name} must have shape [..., 2], got {tuple(positions.shape)}")
    return positions.reshape(-1, 2)


def visited_cells(positions: Tensor, maze) -> Tensor:
    """Visit counts per maze cell, ``[C]`` long, of all states in ``positions`` ([..., 2]).

    States outside the free space (``cell_index == -1``) are ignored.
    """
    points = _as_points(positions)
    num_cells = len(maze.cells)
    index = maze.cell_index(points)
    index = index[index >= 0]
    return torch.bincount(index, minlength=num_cells)


def cell_coverage(positions: Tensor, maze) -> float:
    """Fraction of ``maze.cells`` entered by at least one of the states ``positions`` ([..., 2]).

    For skill rollouts pass all positions ``[K, R, T+1, 2]``: a cell counts once any skill's rollout
    enters it at any step.
    """
    return float((visited_cells(positions, maze) > 0).float().mean())


def final_state_spread(positions: Tensor) -> Tensor:
    """Per skill, the mean Euclidean distance of the R final states to their mean.

    Args:
        positions: ``[K, R, T+1, 2]`` trajectories (K skills, R rollouts each).

    Returns:
        ``[K]``: ``mean_r || s_T^(k,r) - mean_r' s_T^(k,r') ||_2``. Zero when every rollout of a skill ends
        in the same place; small values mean a skill reliably reaches one region.
    """
    if positions.ndim != 4 or positions.shape[-1] != 2:
        raise ValueError(f"positions must have shape [K, R, T+1, 2], got {tuple(positions.shape)}")
    final = positions[:, :, -1, :]
    centre = final.mean(dim=1, keepdim=True)
    return (final - centre).norm(dim=-1).mean(dim=1)


def outside_share(positions: Tensor, inside: Callable[[Tensor], Tensor]) -> Tensor:
    """Per skill, the fraction of its R rollouts whose final state lies outside a region, ``[K]``.

    Args:
        positions: ``[K, R, T+1, 2]`` trajectories.
        inside: maps states ``[N, 2]`` to ``[N]`` bool, True inside the region (e.g. ``Maze.in_start_room``).
    """
    if positions.ndim != 4 or positions.shape[-1] != 2:
        raise ValueError(f"positions must have shape [K, R, T+1, 2], got {tuple(positions.shape)}")
    num_skills, num_rollouts = positions.shape[:2]
    final = positions[:, :, -1, :].reshape(-1, 2)
    outside = ~inside(final).reshape(num_skills, num_rollouts).bool()
    return outside.float().mean(dim=1)


def skills_outside(positions: Tensor, inside: Callable[[Tensor], Tensor], majority: float = 0.5) -> Tensor:
    """Which skills end outside a region on most rollouts, ``[K]`` bool: more than ``majority`` of
    their final states lie outside (see :func:`outside_share`)."""
    return outside_share(positions, inside) > majority


def mean_final_outside(positions: Tensor, inside: Callable[[Tensor], Tensor]) -> Tensor:
    """Which skills' *mean* final state lies outside a region, ``[K]`` bool (how the original code's
    measured anchors count a skill as having left the start room)."""
    if positions.ndim != 4 or positions.shape[-1] != 2:
        raise ValueError(f"positions must have shape [K, R, T+1, 2], got {tuple(positions.shape)}")
    return ~inside(positions[:, :, -1, :].mean(dim=1)).bool()


def goal_success(positions: Tensor, goals: Tensor, radius: float) -> Tensor:
    """Per skill, the fraction of rollouts whose final state lies within ``radius`` of the skill's goal.

    Args:
        positions: ``[K, R, T+1, 2]`` trajectories.
        goals: ``[K, 2]`` one goal per skill (EDL: the centroids ``c_z`` of the skills rolled out).
        radius: success radius (EDL: 0.15, the reference's ``1[d <= 0.15]``).

    Returns:
        ``[K]`` in [0, 1]. Unlike cell coverage, it rises when a skill converges on its goal.
    """
    if positions.ndim != 4 or positions.shape[-1] != 2:
        raise ValueError(f"positions must have shape [K, R, T+1, 2], got {tuple(positions.shape)}")
    if goals.shape != (positions.shape[0], 2):
        raise ValueError(f"goals must have shape [K={positions.shape[0]}, 2], got {tuple(goals.shape)}")
    distance = (positions[:, :, -1, :] - goals.to(positions).unsqueeze(1)).norm(dim=-1)
    return (distance <= radius).float().mean(dim=1)


def _init_mlp(layers: nn.Sequential, generator: torch.Generator) -> None:
    """PyTorch's default Linear init, drawn from ``generator`` (leaves the global RNG untouched)."""
    for layer in layers:
        if isinstance(layer, nn.Linear):
            nn.init.kaiming_uniform_(layer.weight, a=math.sqrt(5), generator=generator)
            bound = 1.0 / math.sqrt(layer.in_features)
            nn.init.uniform_(layer.bias, -bound, bound, generator=generator)


def mutual_information_estimate(
    states: Tensor,
    skill_ids: Tensor,
    num_skills: int,
    *,
    hidden: int = 64,
    steps: int = 200,
    lr: float = 1e-2,
    train_fraction: float = 0.5,
    max_train: int = 4096,
    seed: int = 0,
    device: str | torch.device | None = None,
) -> dict[str, float]:
    """Estimates I(S; Z) in nats with a classifier q(z|s) fit on (state, skill) pairs.

    A fresh MLP ``2 -> hidden -> hidden -> K`` (ReLU) is trained by full-batch Adam on a random train split
    (states standardised with the train split's statistics), then evaluated on the held-out split:
    ``I(S; Z) >= H(Z) - CE``, the Barber-Agakov bound, with H(Z) the empirical skill entropy of the held-out
    split and CE the held-out cross-entropy of q. The result is clamped to ``[0, log K]``. Everything random
    (split, init) comes from a generator seeded with ``seed``, so the estimate is deterministic on CPU.

    Args:
        states: ``[M, 2]`` states (e.g. every position of the rollouts, skills flattened).
        skill_ids: ``[M]`` long, the skill of each state.
        num_skills: K.
        hidden, steps, lr: classifier size and optimisation budget (the defaults fit 20k states in
            about half a second on one CPU thread).
        train_fraction: share of the pairs used for fitting, capped at ``max_train`` pairs (more barely
            changes the estimate on 2-D states but costs linear time); the rest is held out.
        seed: seeds the split and the initialisation.
        device: where to fit (default: the device of ``states``).

    Returns:
        ``{"mi": ..., "log_k": log K, "mi_fraction": mi / log K, "accuracy": held-out accuracy of argmax q,
        "cross_entropy": held-out CE, "skill_entropy": H(Z)}``, all floats.
    """
    _check_mi_inputs(states, skill_ids, num_skills, train_fraction)
    device = torch.device(device) if device is not None else states.device
    generator = torch.Generator().manual_seed(seed)
    num_pairs = states.shape[0]
    order = torch.randperm(num_pairs, generator=generator).to(device)
    num_train = min(max(int(round(train_fraction * num_pairs)), 1), num_pairs - 1, max_train)
    train_idx, test_idx = order[:num_train], order[num_train:]
    states, skill_ids = states.to(device=device, dtype=torch.float32), skill_ids.long().to(device)
    mean = states[train_idx].mean(dim=0)
    std = states[train_idx].std(dim=0).clamp_min(1e-3) if num_train > 1 else torch.ones_like(mean)
    classifier = _fit_classifier((states[train_idx] - mean) / std, skill_ids[train_idx], num_skills, hidden, steps, lr,
                                 generator, device)
    x_test, y_test = (states[test_idx] - mean) / std, skill_ids[test_idx]
    with torch.no_grad():
        logits = classifier(x_test)
        cross_entropy = float(nn.functional.cross_entropy(logits, y_test))
        accuracy = float((logits.argmax(dim=-1) == y_test).float().mean())
        freq = torch.bincount(y_test, minlength=num_skills).float() / y_test.numel()
        skill_entropy = float(-(freq * freq.clamp_min(1e-12).log()).sum())
    log_k = math.log(num_skills)
    mi = min(max(skill_entropy - cross_entropy, 0.0), log_k)
    return {"mi": mi, "log_k": log_k, "mi_fraction": mi / log_k, "accuracy": accuracy, "cross_entropy": cross_entropy,
            "skill_entropy": skill_entropy}


def _check_mi_inputs(states: Tensor, skill_ids: Tensor, num_skills: int, train_fraction: float) -> None:
    if states.ndim != 2 or states.shape[-1] != 2:
        raise ValueError(f"states must have shape [M, 2], got {tuple(states.shape)}")
    if skill_ids.shape != states.shape[:1]:
        raise ValueError(f"skill_ids must have shape [{states.shape[0]}], got {tuple(skill_ids.shape)}")
    if num_skills < 2:
        raise ValueError(f"num_skills must be >= 2, got {num_skills}")
    if not 0.0 < train_fraction < 1.0:
        raise ValueError(f"train_fraction must be in (0, 1), got {train_fraction}")
    if states.shape[0] < 4:
        raise ValueError(f"need at least 4 (state, skill) pairs, got {states.shape[0]}")
    if skill_ids.min() < 0 or skill_ids.max() >= num_skills:
        raise ValueError(f"skill_ids must lie in [0, {num_skills}), got range [{int(skill_ids.min())}, "
                         f"{int(skill_ids.max())}]")


def _fit_classifier(x: Tensor, y: Tensor, num_skills: int, hidden: int, steps: int, lr: float,
                    generator: torch.Generator, device) -> nn.Module:
    """A ``2 -> hidden -> hidden -> K`` ReLU MLP fit by full-batch Adam (seeded init)."""
    classifier = nn.Sequential(nn.Linear(2, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                               nn.Linear(hidden, num_skills))
    _init_mlp(classifier, generator)
    classifier = classifier.to(device)
    optimizer = torch.optim.Adam(classifier.parameters(), lr=lr)
    with torch.enable_grad():
        for _ in range(steps):
            loss = nn.functional.cross_entropy(classifier(x), y)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
    return classifier


def _histogram_bins(states: Tensor, maze, bins_per_cell: int) -> Tensor:
    """Bin index of each state on a ``bins_per_cell x bins_per_cell`` grid inside each cell (-1 outside)."""
    centres = torch.as_tensor(maze.cells, dtype=torch.float32)
    points = _as_points(states, "states").to(device=centres.device, dtype=torch.float32)
    cell = maze.cell_index(points)
    inside = cell >= 0
    offset = points - centres[cell.clamp_min(0)] + 0.5  # in [0, 1] within the cell
    sub = (offset * bins_per_cell).floor().long().clamp(0, bins_per_cell - 1)
    index = cell * bins_per_cell**2 + sub[:, 0] * bins_per_cell + sub[:, 1]
    return torch.where(inside, index, torch.full_like(index, -1))


def state_entropy(states: Tensor, maze, bins_per_cell: int = 4) -> float:
    """Entropy (nats) of the histogram of ``states`` ([..., 2]) over the maze's free space.

    Each unit cell is split into ``bins_per_cell x bins_per_cell`` equal bins, so every bin has the same
    area and a uniform state distribution reaches :func:`max_state_entropy`. States outside the free
    space are ignored.
    """
    if bins_per_cell < 1:
        raise ValueError(f"bins_per_cell must be >= 1, got {bins_per_cell}")
    index = _histogram_bins(states, maze, bins_per_cell)
    index = index[index >= 0]
    if index.numel() == 0:
        return 0.0
    counts = torch.bincount(index, minlength=len(maze.cells) * bins_per_cell**2).float()
    probs = counts[counts > 0] / index.numel()
    return float(-(probs * probs.log()).sum())


def max_state_entropy(maze, bins_per_cell: int = 4) -> float:
    """The entropy of the uniform distribution over :func:`state_entropy`'s bins: ``log(C * bins^2)``."""
    return math.log(len(maze.cells) * bins_per_cell**2)
