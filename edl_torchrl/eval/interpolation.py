"""Skill interpolation (the paper's Appendix E / Figure 11): roll out a trained EDL policy on blends of
its skill vectors, ``w * e_i + (1 - w) * e_j``.

EDL's policy is conditioned on the VQ-VAE codebook vector of its skill, so any point of the codebook's
span is an input it can be given; blending two skills' vectors gives behaviour "between" them.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from matplotlib.figure import Figure
from torch import nn

from .plots import plot_skills, skill_colors
from .rollouts import SkillRollouts, rollout_skills

__all__ = ["interpolate_skills", "plot_interpolation_grid"]


def interpolate_skills(actor: nn.Module, env, codebook: torch.Tensor, pairs: Sequence[tuple[int, int]], *,
                       weight: float = 0.5, rollouts_per_skill: int = 20, start_state="center",
                       seed: int = 0) -> SkillRollouts:
    """Rollouts of ``actor`` on the blended skill vectors ``weight * e_i + (1 - weight) * e_j`` of each pair
    ``(i, j)`` of codebook rows (``codebook`` ``[K, D]``; ``env`` a template env with the run's skill prior,
    e.g. ``edl_torchrl.pipelines.trained.load_skills(run).env``). Group g of the result is pair g."""
    if not 0.0 <= weight <= 1.0:
        raise ValueError(f"weight must lie in [0, 1], got {weight}")
    if not pairs:
        raise ValueError("pairs is empty")
    codebook = torch.as_tensor(codebook, dtype=torch.float32)
    index = torch.as_tensor(pairs, dtype=torch.long)
    if index.ndim != 2 or index.shape[1] != 2 or index.min() < 0 or index.max() >= codebook.shape[0]:
        raise ValueError(f"pairs must be (i, j) codebook rows in [0, {codebook.shape[0]}), got {list(pairs)}")
    blends = weight * codebook[index[:, 0]] + (1.0 - weight) * codebook[index[:, 1]]
    return rollout_skills(actor, env, rollouts_per_skill=rollouts_per_skill, skill_ids=index[:, 0],
                          skill_vectors=blends, start_state=start_state, seed=seed, keep_data=False)


def plot_interpolation_grid(maze, actor: nn.Module, env, codebook: torch.Tensor, skills: Sequence[int], *,
                            num_colors: int, weight: float = 0.5, rollouts_per_skill: int = 20, seed: int = 0,
                            panel_size: float = 2.4) -> tuple[Figure, SkillRollouts]:
    """Figure 11's grid for the skills ``skills`` (n of them): panel (r, c) rolls out the blend of skills
    ``skills[r]`` and ``skills[c]`` (the diagonal is the skill itself), its trajectories in the blend of the
    two skills' colours (code-id colours, as every figure of a run)."""
    skills = [int(k) for k in skills]
    pairs = [(a, b) for a in skills for b in skills]
    rollouts = interpolate_skills(actor, env, codebook, pairs, weight=weight, rollouts_per_skill=rollouts_per_skill,
                                  seed=seed)
    palette = skill_colors(num_colors)
    n = len(skills)
    fig = Figure(figsize=(panel_size * n, panel_size * n), layout="constrained")
    axes = fig.subplots(n, n, squeeze=False)
    for g, (a, b) in enumerate(pairs):
        ax = axes[g // n, g % n]
        color = np.clip(weight * palette[a] + (1.0 - weight) * palette[b], 0.0, 1.0)
        title = f"skill {a}" if a == b else f"{weight:g} e{a} + {1 - weight:g} e{b}"
        plot_skills(maze, rollouts.positions[g:g + 1], ax=ax, colors=[color], title=title)
        ax.title.set_fontsize(8)
    return fig, rollouts
