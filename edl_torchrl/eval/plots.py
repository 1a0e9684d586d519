"""Figures of skills, explored states, reward landscapes, VQ-VAE codes and learning curves.

Every function draws on a given ``ax`` or on a new :class:`matplotlib.figure.Figure` (no pyplot state, no
``plt.show()``; works with the Agg backend and in notebooks) and returns the Figure or Axes. Save with
:func:`save_figure`. Conventions follow the paper's figures (``docs/reference.md`` §9): maze walls in
black, one ``tab10`` colour per skill (``tab20`` beyond 10 skills, ``viridis`` beyond 20), skill
trajectories with alpha 0.2 and linewidth 2, the start as a black dot of markersize 8, hidden axes, and
limits equal to ``maze.bounds``.
"""
from __future__ import annotations

import os
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Callable

import matplotlib
import numpy as np
import torch
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection
from matplotlib.patches import Circle
from matplotlib.colors import to_rgba_array
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator
from torch import Tensor

__all__ = [
    "skill_colors",
    "plot_maze",
    "plot_skills",
    "plot_skill_panels",
    "plot_states",
    "plot_reward_landscapes",
    "plot_curves",
    "plot_skill_epochs",
    "plot_centroids",
    "plot_partition",
    "save_figure",
]


def _numpy(x) -> np.ndarray:
    if isinstance(x, Tensor):
        return x.detach().float().cpu().numpy()
    return np.asarray(x, dtype=float)


def _new_axes(ax: Axes | None, size: tuple[float, float] = (4.0, 4.0)) -> Axes:
    if ax is not None:
        return ax
    return Figure(figsize=size).add_subplot(1, 1, 1)


def skill_colors(num_skills: int) -> np.ndarray:
    """RGBA colours ``[K, 4]`` as in the paper: ``tab10`` for K <= 10, ``tab20`` for K <= 20, else ``viridis``."""
    if num_skills < 1:
        raise ValueError(f"num_skills must be >= 1, got {num_skills}")
    if num_skills <= 20:
        name = "tab10" if num_skills <= 10 else "tab20"
        return to_rgba_array(matplotlib.colormaps[name].colors[:num_skills])
    return matplotlib.colormaps["viridis"](np.linspace(0.0, 1.0, num_skills))


def plot_maze(maze, ax: Axes | None = None, fill_cells: bool = True) -> Axes:
    """Draws the maze (``maze.plot``: walls, and a light fill of the free cells unless ``fill_cells=False``),
    sets the limits to ``maze.bounds``, equal aspect, and hides the axes."""
    ax = _new_axes(ax)
    if fill_cells:
        maze.plot(ax)
    else:
        maze.plot(ax, cell_color=None)
    xmin, xmax, ymin, ymax = (float(b) for b in maze.bounds)
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(ymin, ymax)
    ax.set_aspect("equal")
    ax.set_axis_off()
    return ax


def _resolve_start(positions: np.ndarray, start) -> np.ndarray | None:
    if start is False:
        return None
    if start is not None:
        return _numpy(start).reshape(-1, 2)
    firsts = positions[..., 0, :].reshape(-1, 2)
    if np.allclose(firsts, firsts[0], atol=1e-6):
        return firsts[:1]
    return None


def plot_skills(
    maze,
    positions: Tensor,
    ax: Axes | None = None,
    start: Tensor | Sequence[float] | bool | None = None,
    *,
    colors: np.ndarray | Sequence | None = None,
    skill_ids: Sequence[int] | None = None,
    num_colors: int | None = None,
    legend: bool = False,
    alpha: float = 0.2,
    linewidth: float = 2.0,
    title: str | None = None,
) -> Axes:
    """The paper's skill plot: every rollout of every skill as a line over the maze.

    Args:
        maze: the maze (walls and bounds).
        positions: ``[K, R, T+1, 2]`` trajectories (e.g. ``SkillRollouts.positions``).
        ax: axes to draw on (default: a new figure, reachable as ``ax.figure``).
        start: the start marker (black dot, markersize 8). ``None``: the rollouts' common first state when
            they all share one, else no marker; ``False``: no marker; or a point ``[2]`` / points ``[N, 2]``.
        colors: ``[K, 3 or 4]`` per-skill colours (default :func:`skill_colors`), e.g. blended colours for
            interpolated skills.
        skill_ids: the code id of each of the K groups (e.g. ``SkillRollouts.skill_ids``): group k gets colour
            ``skill_colors(num_colors)[skill_ids[k]]``, so every figure of a run colours a code alike, also
            when some codes are not rolled out (dead codes).
        num_colors: the palette size with ``skill_ids`` (default: max id + 1; pass the codebook size).
        legend: label each group "skill <id>".
        alpha, linewidth: line style (paper: 0.2 and 2).
        title: optional axes title.
    """
    pos = _numpy(positions)
    if pos.ndim != 4 or pos.shape[-1] != 2:
        raise ValueError(f"positions must have shape [K, R, T+1, 2], got {pos.shape}")
    num_skills, num_rollouts = pos.shape[:2]
    ids = list(range(num_skills)) if skill_ids is None else [int(k) for k in skill_ids]
    if len(ids) != num_skills:
        raise ValueError(f"skill_ids must name each of the {num_skills} skills, got {len(ids)}")
    if colors is None:
        palette = skill_colors(num_colors or max(ids) + 1)[ids] if skill_ids is not None else skill_colors(num_skills)
    else:
        palette = np.asarray(colors, dtype=float)
    if len(palette) != num_skills:
        raise ValueError(f"colors must have one row per skill ({num_skills}), got {len(palette)}")
    ax = plot_maze(maze, ax)
    segments = pos.reshape(num_skills * num_rollouts, pos.shape[2], 2)
    line_colors = np.repeat(palette, num_rollouts, axis=0)
    ax.add_collection(LineCollection(segments, colors=line_colors, alpha=alpha, linewidths=linewidth))
    if legend:
        for k, color in zip(ids, palette):
            ax.plot([], [], color=color, linewidth=linewidth, label=f"skill {k}")
        ax.legend(loc="center left", bbox_to_anchor=(1.02, 0.5), fontsize=7, frameon=False)
    start_points = _resolve_start(pos, start)
    if start_points is not None:
        ax.plot(start_points[:, 0], start_points[:, 1], "o", color="black", markersize=8, zorder=5)
    if title:
        ax.set_title(title)
    return ax


def plot_skill_panels(
    maze,
    panels: Mapping[str, Tensor],
    start: Tensor | Sequence[float] | bool | None = None,
    panel_size: float = 4.0,
) -> Figure:
    """One :func:`plot_skills` panel per entry of ``panels`` (title -> ``[K, R, T+1, 2]``), side by side.

    This is Figure 1's layout (forward MI, reverse MI, EDL on the bottleneck maze).
    """
    if not panels:
        raise ValueError("panels must hold at least one title -> positions entry")
    xmin, xmax, ymin, ymax = (float(b) for b in maze.bounds)
    height = panel_size * (ymax - ymin) / (xmax - xmin)
    fig = Figure(figsize=(panel_size * len(panels), height + 0.4))
    axes = fig.subplots(1, len(panels), squeeze=False)[0]
    for ax, (title, positions) in zip(axes, panels.items()):
        plot_skills(maze, positions, ax=ax, start=start, title=title)
    return fig


def plot_states(
    maze,
    states: Tensor,
    ax: Axes | None = None,
    *,
    color: str | Sequence[float] = "tab:blue",
    alpha: float = 0.3,
    s: float = 2.0,
    title: str | None = None,
) -> Axes:
    """Scatter of visited states ``[..., 2]`` in one colour over the maze (random-policy states, SMM buffer)."""
    pts = _numpy(states).reshape(-1, 2)
    ax = plot_maze(maze, ax)
    ax.scatter(pts[:, 0], pts[:, 1], color=color, alpha=alpha, s=s, linewidths=0, rasterized=len(pts) > 5000)
    if title:
        ax.set_title(title)
    return ax


def plot_task_episodes(
    maze,
    paths: Tensor,
    reached: Tensor,
    goal: Sequence[float],
    radius: float,
    ax: Axes | None = None,
    *,
    max_episodes: int = 40,
    title: str | None = None,
) -> Axes:
    """Episodes ``[E, L, 2]`` (NaN after an episode's end) over the maze and the goal region: those that
    reached it in green, the others in grey (at most ``max_episodes``)."""
    ax = plot_maze(maze, ax)
    ax.add_patch(Circle(tuple(float(g) for g in goal), radius, color="tab:red", alpha=0.25, zorder=1))
    pts, hit = _numpy(paths)[:max_episodes], _numpy(reached)[:max_episodes].astype(bool)
    for episode, success in zip(pts, hit):
        ax.plot(episode[:, 0], episode[:, 1], color="tab:green" if success else "0.55",
                alpha=0.8 if success else 0.35, linewidth=0.8, zorder=2 if success else 1.5)
    ax.plot(pts[:, 0, 0], pts[:, 0, 1], "k.", markersize=4, zorder=3)
    if title:
        ax.set_title(title)
    return ax


def _free_space_grid(maze, points_per_unit: int) -> tuple[np.ndarray, Tensor, tuple]:
    """A regular grid of pixel centres over ``maze.bounds``: (inside mask [ny, nx], points [ny*nx, 2], bounds)."""
    xmin, xmax, ymin, ymax = (float(b) for b in maze.bounds)
    nx = max(int(round((xmax - xmin) * points_per_unit)), 2)
    ny = max(int(round((ymax - ymin) * points_per_unit)), 2)
    # cell-centred pixels so that imshow's extent matches the bounds exactly
    xs = xmin + (np.arange(nx) + 0.5) * (xmax - xmin) / nx
    ys = ymin + (np.arange(ny) + 0.5) * (ymax - ymin) / ny
    gx, gy = np.meshgrid(xs, ys)  # [ny, nx]
    grid = torch.as_tensor(np.stack([gx.ravel(), gy.ravel()], axis=-1), dtype=torch.float32)
    cells = maze.cells
    if isinstance(cells, Tensor):
        grid = grid.to(cells.device)
    inside = (maze.cell_index(grid) >= 0).cpu().numpy().reshape(ny, nx)
    return inside, grid, (xmin, xmax, ymin, ymax)


def plot_reward_landscapes(
    maze,
    reward_fn: Callable[[Tensor, int], Tensor],
    num_skills: int,
    *,
    skill_ids: Sequence[int] | None = None,
    vmin: float | None = -20.0,
    vmax: float | None = 0.0,
    cmap: str = "bwr",
    ncols: int = 5,
    points_per_unit: int = 20,
    positions: Tensor | None = None,
    mark_max: bool = False,
    panel_size: float = 2.5,
) -> Figure:
    """A grid of per-skill reward maps over the maze's free space with one shared colourbar.

    Args:
        maze: the maze.
        reward_fn: ``reward_fn(states [M, 2], skill_id) -> [M]`` (or ``[M, 1]``), evaluated under no_grad
            on a regular grid; points outside the free cells are masked.
        num_skills: K (panels for ``range(K)`` unless ``skill_ids`` is given).
        skill_ids: the skills to draw.
        vmin, vmax: colour limits (default -20..0 as the reference notebook's EDL landscape, Appendix Fig. 10);
            ``None`` uses the data range.
        cmap: colour map (default ``"bwr"``).
        ncols: panels per row.
        points_per_unit: grid resolution (points per maze unit).
        positions: optional ``[len(panels), R, T+1, 2]`` rollouts drawn in gray on each skill's panel, in
            the order of the panels (``skill_ids`` when given; Appendix Fig. 8).
        mark_max: mark each panel's maximum with a yellow star (Appendix Fig. 8).
        panel_size: inches per panel.
    """
    ids = list(range(num_skills)) if skill_ids is None else [int(k) for k in skill_ids]
    if not ids:
        raise ValueError("no skills to draw")
    inside, grid, (xmin, xmax, ymin, ymax) = _free_space_grid(maze, points_per_unit)
    free = torch.as_tensor(inside.ravel(), device=grid.device)
    maps = []
    with torch.no_grad():
        for k in ids:
            values = torch.as_tensor(reward_fn(grid[free], k)).reshape(-1).float().cpu().numpy()
            full = np.full(inside.size, np.nan)
            full[inside.ravel()] = values
            maps.append(full.reshape(inside.shape))
    ncols = min(ncols, len(ids))
    nrows = -(-len(ids) // ncols)
    aspect = (ymax - ymin) / (xmax - xmin)
    fig = Figure(figsize=(panel_size * ncols, panel_size * aspect * nrows + 0.8))
    axes = fig.subplots(nrows, ncols, squeeze=False)
    pos = _numpy(positions) if positions is not None else None
    image = None
    for i, ax in enumerate(axes.ravel()):
        if i >= len(ids):
            ax.set_axis_off()
            continue
        image = ax.imshow(maps[i], origin="lower", extent=(xmin, xmax, ymin, ymax), cmap=cmap,
                          vmin=vmin, vmax=vmax, interpolation="nearest")
        plot_maze(maze, ax, fill_cells=False)
        if pos is not None:
            segments = pos[i]
            ax.add_collection(LineCollection(segments, colors="gray", alpha=0.3, linewidths=1))
            ax.plot(segments[0, 0, 0], segments[0, 0, 1], "o", color="black", markersize=5, zorder=5)
        if mark_max and np.isfinite(maps[i]).any():
            row, col = np.unravel_index(np.nanargmax(maps[i]), maps[i].shape)
            gx = xmin + (col + 0.5) * (xmax - xmin) / maps[i].shape[1]
            gy = ymin + (row + 0.5) * (ymax - ymin) / maps[i].shape[0]
            ax.plot(gx, gy, "*", color="yellow", markersize=12, markeredgecolor="black", zorder=6)
        ax.set_title(f"skill {ids[i]}", fontsize=9)
    fig.colorbar(image, ax=axes.ravel().tolist(), orientation="horizontal", fraction=0.05, pad=0.04)
    return fig


def plot_curves(
    per_epoch: Mapping[str, Sequence[float | None]],
    keys: Sequence[str] | None = None,
    *,
    x_key: str | None = None,
    ncols: int = 3,
    panel_size: tuple[float, float] = (3.2, 2.4),
) -> Figure:
    """Learning curves, one small panel per key of ``per_epoch`` (e.g. ``metrics.json["per_epoch"]``).

    Args:
        per_epoch: name -> list of per-epoch values (``None`` entries are gaps).
        keys: which names to draw (default: every numeric list except ``x_key``).
        x_key: the x values (e.g. ``"env_steps"``); default epochs 1, 2, ...
        ncols: panels per row.
    """
    def numeric(values) -> bool:
        return isinstance(values, Sequence) and not isinstance(values, str) and all(
            v is None or isinstance(v, (int, float)) for v in values)

    if keys is None:
        keys = [k for k, v in per_epoch.items() if k != x_key and numeric(v) and len(v) > 0]
    missing = [k for k in keys if k not in per_epoch]
    if missing:
        raise KeyError(f"no curves named {missing}; available: {sorted(per_epoch)}")
    if not keys:
        raise ValueError("no numeric curves to plot")
    ncols = min(ncols, len(keys))
    nrows = -(-len(keys) // ncols)
    fig = Figure(figsize=(panel_size[0] * ncols, panel_size[1] * nrows), layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False)
    for i, ax in enumerate(axes.ravel()):
        if i >= len(keys):
            ax.set_axis_off()
            continue
        y = np.array([np.nan if v is None else v for v in per_epoch[keys[i]]], dtype=float)
        x = np.array(per_epoch[x_key], dtype=float)[: len(y)] if x_key else np.arange(1, len(y) + 1)
        ax.plot(x, y, marker="." if len(y) < 60 else None)
        ax.set_title(keys[i], fontsize=9)
        ax.set_xlabel(x_key or "epoch", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    return fig


def plot_skill_epochs(
    panels: Mapping[str, Sequence[Sequence[float] | None]],
    *,
    skill_ids: Sequence[int] | None = None,
    vmin: float = 0.0,
    vmax: float = 1.0,
    cmap: str = "viridis",
    panel_size: tuple[float, float] = (4.2, 2.6),
) -> Figure:
    """Skills x epochs heat maps, one panel per name: ``panels[name][epoch][k]`` (e.g. the per-epoch
    lists ``metrics.json["per_epoch"]["skill_outside_share"]``); ``None`` epochs are blank columns.

    Shows at a glance which skills learn, when, and whether they forget. ``skill_ids`` labels the rows
    (default 0..K-1).
    """
    if not panels:
        raise ValueError("no panels to plot")
    fig = Figure(figsize=(panel_size[0] * len(panels), panel_size[1]), layout="constrained")
    axes = fig.subplots(1, len(panels), squeeze=False)[0]
    for ax, (name, rows) in zip(axes, panels.items()):
        width = max((len(r) for r in rows if r is not None), default=0)
        if width == 0:
            raise ValueError(f"panel {name!r} has no per-skill values")
        grid = np.full((width, len(rows)), np.nan)
        for epoch, row in enumerate(rows):
            if row is not None:
                grid[: len(row), epoch] = np.asarray(row, dtype=float)
        image = ax.imshow(grid, aspect="auto", origin="lower", vmin=vmin, vmax=vmax, cmap=cmap, interpolation="nearest",
                          extent=(0.5, len(rows) + 0.5, -0.5, width - 0.5))
        labels = list(skill_ids) if skill_ids is not None else list(range(width))
        ax.set_yticks(range(width), [str(k) for k in labels[:width]], fontsize=7)
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_xlabel("epoch", fontsize=8)
        ax.set_ylabel("skill", fontsize=8)
        ax.set_title(name, fontsize=9)
        ax.tick_params(labelsize=7)
        fig.colorbar(image, ax=ax, shrink=0.9)
    return fig


def plot_centroids(
    maze,
    centroids: Tensor,
    ax: Axes | None = None,
    *,
    legend: bool = True,
    markersize: float = 8.0,
    dead_codes: Sequence[int] = (),
) -> Axes:
    """The VQ-VAE skill centroids ``[K, 2]`` as coloured dots over the maze, labelled "Code #k"; codes no
    training state uses (``dead_codes``) are drawn hollow and labelled "(dead)"."""
    pts = _numpy(centroids)
    if pts.ndim != 2 or pts.shape[-1] != 2:
        raise ValueError(f"centroids must have shape [K, 2], got {pts.shape}")
    ax = plot_maze(maze, ax)
    palette = skill_colors(len(pts))
    dead = {int(k) for k in dead_codes}
    for k, (x, y) in enumerate(pts):
        ax.plot(x, y, "o", color=palette[k], markersize=markersize, markeredgecolor="black", zorder=5,
                markerfacecolor="none" if k in dead else palette[k],
                label=f"Code #{k}" + (" (dead)" if k in dead else ""))
    if legend:
        ax.legend(loc="center left", bbox_to_anchor=(1.02, 0.5), fontsize=7, frameon=False)
    return ax


def plot_partition(
    maze,
    assign_fn: Callable[[Tensor], Tensor],
    num_codes: int,
    *,
    states: Tensor | None = None,
    num_states: int = 50_000,
    generator: torch.Generator | None = None,
    centroids: Tensor | None = None,
    ax: Axes | None = None,
    s: float = 1.0,
    alpha: float = 0.5,
) -> Axes:
    """States coloured by their assigned code: the partition of the maze induced by a VQ-VAE (or q(z|s)).

    Args:
        maze: the maze.
        assign_fn: ``states [M, 2] -> codes [M]`` long (e.g. the nearest-code index), run under no_grad.
        num_codes: K (fixes the colours, consistent with :func:`plot_centroids` and :func:`plot_skills`).
        states: the states to colour (default: ``num_states`` oracle states ``maze.sample_uniform``).
        generator: for the default oracle states.
        centroids: optional ``[K, 2]`` drawn on top as black-edged dots.
    """
    if states is None:
        states = maze.sample_uniform(num_states, generator=generator)
    with torch.no_grad():
        codes = torch.as_tensor(assign_fn(states)).reshape(-1).long().cpu().numpy()
    pts = _numpy(states).reshape(-1, 2)
    if len(codes) != len(pts):
        raise ValueError(f"assign_fn returned {len(codes)} codes for {len(pts)} states")
    if len(codes) and (codes.min() < 0 or codes.max() >= num_codes):
        raise ValueError(f"assign_fn returned codes outside [0, {num_codes})")
    ax = plot_maze(maze, ax)
    ax.scatter(pts[:, 0], pts[:, 1], c=skill_colors(num_codes)[codes], s=s, alpha=alpha, linewidths=0,
               rasterized=True)
    if centroids is not None:
        c = _numpy(centroids)
        ax.scatter(c[:, 0], c[:, 1], c=skill_colors(num_codes)[: len(c)], s=60, edgecolors="black", zorder=5)
    return ax


def save_figure(fig: Figure | Axes, path: str | os.PathLike, dpi: int = 120) -> Path:
    """Saves a figure (or the figure of an Axes) with a tight bounding box, then closes it."""
    if isinstance(fig, Axes):
        fig = fig.figure
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi, bbox_inches="tight")
    if "matplotlib.pyplot" in sys.modules:  # release figures the caller created through pyplot
        sys.modules["matplotlib.pyplot"].close(fig)
    return path
