"""Discover by k-means: a second discovery model beside the VQ-VAE, through the same :class:`SkillLayout`.

K cluster centres of the explored states (k-means++ start, then Lloyd's iterations, vectorised over states;
a private generator), each snapped onto the explored state nearest it within its cluster, so that every goal
lies where exploration went (a centre of a non-convex cluster can fall inside a wall). The skill vectors
are fixed random codes, as :class:`~edl_torchrl.stages.discovery.FixedCentroids` draws them.

    python recipes/edl.py --discover kmeans --maze bottleneck
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from edl_torchrl.stages.discovery import RANDOM_CODE_STD, DiscoverConfig, GoalTableLayout, as_states
from edl_torchrl.stages.layouts import DiscoveryMethod

__all__ = ["KMEANS_METHOD", "KMeansLayout", "discover_kmeans", "kmeans", "load_kmeans"]

ARTIFACT_NAME = "kmeans.pt"
FORMAT = "edl_torchrl.kmeans/1"
#: Lloyd's iterations at most (they stop earlier once no state changes cluster).
MAX_ITERATIONS = 100


def kmeans(points: Tensor, k: int, generator: torch.Generator,
           iterations: int = MAX_ITERATIONS) -> tuple[Tensor, Tensor, int]:
    """Centres ``[k, D]`` and assignments ``[N]`` of ``points [N, D]``, and the iterations run. The k-means++
    start draws each centre with probability proportional to the squared distance to the nearest chosen one."""
    n = points.shape[0]
    if not 0 < k <= n:
        raise ValueError(f"k-means needs 0 < k <= the number of states, got k={k} for {n} states")
    first = torch.randint(n, (1,), generator=generator, device=generator.device).to(points.device)
    centres = points[first]
    nearest = (points - centres[0]).pow(2).sum(-1)
    for _ in range(k - 1):  # k-means++: one draw per centre
        pick = torch.multinomial(nearest.clamp_min(1e-12).to(generator.device), 1, generator=generator)
        centres = torch.cat([centres, points[pick.to(points.device)]])
        nearest = torch.minimum(nearest, (points - centres[-1]).pow(2).sum(-1))
    assignment = torch.cdist(points, centres).argmin(-1)
    for iteration in range(1, iterations + 1):
        counts = torch.bincount(assignment, minlength=k).to(points.dtype)
        sums = torch.zeros_like(centres).index_add_(0, assignment, points)
        centres = torch.where(counts.unsqueeze(-1) > 0, sums / counts.clamp_min(1).unsqueeze(-1), centres)
        new = torch.cdist(points, centres).argmin(-1)
        if torch.equal(new, assignment):
            return centres, assignment, iteration
        assignment = new
    return centres, assignment, iterations


@dataclass
class KMeansLayout(GoalTableLayout):
    """K goals from k-means over the explored states: a :class:`~edl_torchrl.stages.layouts.SkillLayout`."""

    goals: Tensor
    skill_vectors: Tensor
    code_usage: list[int]
    seed: int
    iterations: int
    inertia: float

    def summary(self) -> dict[str, Any]:
        return {"method": "kmeans", "centroids": self.goals.cpu().tolist(), "code_usage": list(self.code_usage),
                "dead_codes": self.dead_codes, "iterations": self.iterations, "inertia": self.inertia,
                "seed": self.seed}

    def save(self, path: str | os.PathLike) -> Path:
        """``kmeans.pt`` in folder ``path`` (atomic)."""
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        payload = {"format": FORMAT, "goals": self.goals.cpu(), "skill_vectors": self.skill_vectors.cpu(),
                   "code_usage": list(self.code_usage), "seed": self.seed, "iterations": self.iterations,
                   "inertia": self.inertia}
        tmp = path / f".{ARTIFACT_NAME}.tmp"
        torch.save(payload, tmp)
        os.replace(tmp, path / ARTIFACT_NAME)
        return path / ARTIFACT_NAME


def load_kmeans(path: str | os.PathLike, device: torch.device | str = "cpu") -> KMeansLayout:
    """The layout :meth:`KMeansLayout.save` wrote in folder ``path``."""
    from edl_torchrl.utils.checkpoint import read_torch_file

    path = Path(path)
    payload = read_torch_file(path / ARTIFACT_NAME, what="a k-means layout (kmeans.pt)", map_location=device,
                              recover=f"delete {path} to refit it")
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise ValueError(f"{path / ARTIFACT_NAME} is not a k-means layout (written by KMeansLayout.save)")
    return KMeansLayout(goals=payload["goals"], skill_vectors=payload["skill_vectors"],
                        code_usage=list(payload["code_usage"]), seed=int(payload["seed"]),
                        iterations=int(payload["iterations"]), inertia=float(payload["inertia"]))


def discover_kmeans(states: Any, config: DiscoverConfig | None = None, run_dir: str | os.PathLike | None = None,
                    device: torch.device | str = "cpu", seed: int = 0, maze=None,
                    progress: bool = True) -> KMeansLayout:
    """Fit ``config.codebook_size`` clusters on ``states`` (any explore output) with ``config.code_size``-wide
    random skill vectors; saved in (and, fitted there before with the same seed, loaded from) ``run_dir``."""
    config = config or DiscoverConfig()
    if run_dir is not None and (Path(run_dir) / ARTIFACT_NAME).exists():
        layout = load_kmeans(run_dir, device)
        if layout.seed != int(seed) or layout.num_codes != config.codebook_size:
            raise ValueError(f"{run_dir} holds a k-means layout of another seed or size; delete it to refit")
        return layout
    data = as_states(states).to(device, torch.float32)
    generator = torch.Generator(device=data.device).manual_seed(int(seed))
    centres, assignment, iterations = kmeans(data, config.codebook_size, generator)
    member_gap = torch.cdist(centres, data).masked_fill(assignment.unsqueeze(0) != torch.arange(
        config.codebook_size, device=data.device).unsqueeze(1), float("inf"))
    goals = data[member_gap.argmin(-1)]  # each goal: the explored state of its cluster nearest its centre
    usage = torch.bincount(assignment, minlength=config.codebook_size)
    inertia = float((data - centres[assignment]).pow(2).sum(-1).mean())
    vectors = torch.randn(config.codebook_size, config.code_size, generator=generator, device=data.device)
    layout = KMeansLayout(goals=goals, skill_vectors=vectors * RANDOM_CODE_STD, code_usage=usage.tolist(),
                          seed=int(seed), iterations=iterations, inertia=inertia)
    if run_dir is not None:
        layout.save(run_dir)
        if maze is not None:
            from edl_torchrl.eval.plots import plot_centroids, save_figure

            save_figure(plot_centroids(maze, goals.cpu(), dead_codes=layout.dead_codes), Path(run_dir) / "centroids.png")
    return layout


#: k-means as a discovery method (``--discover kmeans``).
KMEANS_METHOD = DiscoveryMethod(fit=discover_kmeans, load=load_kmeans, help="k-means over the explored states, each "
                                "goal the explored state nearest its cluster centre, random skill vectors")
