"""The paper's figures, one command each: ``run_figure("fig3", seeds=[0, 1, 2])`` trains what the figure needs as
Ray Tune sweeps of the recipes (resumable: finished runs are kept), then writes ``<out>/<figure>.png`` and
``<out>/<figure>.json`` (the numbers shown, with CIs over seeds)."""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from edl_torchrl.paper.plans import DEFAULTS, FIGURES, figure_runs, run_dir

if TYPE_CHECKING:
    from edl_torchrl.studies import ClusterOptions

__all__ = ["DEFAULTS", "FIGURES", "run_figure", "run_dir"]


def run_figure(figure: str, *, seeds: Sequence[int] | None = None, epochs: int | None = None, out: str | Path = "runs/paper",
               address: str | None = None, recipe_flags: dict[str, list[str]] | None = None,
               cluster: ClusterOptions | None = None) -> dict:
    """Train (or resume) ``figure``'s runs, then draw it; returns the figure's numbers. ``seeds``: the seeds to
    run (default: 0..n-1 for the figure's n; the panels show the first). ``recipe_flags``
    (recipe -> flags) adds flags to every run of that recipe (e.g. smaller budgets); ``cluster`` (or just
    ``address``) says where the runs go."""
    from edl_torchrl.eval import save_figure
    from edl_torchrl.paper.figures import BUILDERS
    from edl_torchrl.studies import run_sweeps
    from edl_torchrl.utils import write_json_atomic

    if figure not in DEFAULTS:
        raise ValueError(f"unknown figure {figure!r}; choose one of {', '.join(FIGURES)}")
    default_seeds, default_epochs, what = DEFAULTS[figure]
    seeds = list(range(default_seeds)) if seeds is None else [int(s) for s in seeds]
    epochs, out = epochs or default_epochs, Path(out)
    if not seeds or len(set(seeds)) != len(seeds) or min(seeds) < 0:
        raise ValueError(f"--seeds must be distinct non-negative seeds, got {seeds}")
    if epochs < 1 and default_epochs:
        raise ValueError(f"--epochs must be >= 1, got {epochs}")
    plans = figure_runs(figure, out, epochs)
    for phase in sorted({p.phase for p in plans}):
        sweeps = [(p.spec(tuple(seeds), (recipe_flags or {}).get(p.recipe, ())), out / "runs" / p.maze / p.name)
                  for p in plans if p.phase == phase]
        run_sweeps(sweeps, address=address, name=f"{figure} (phase {phase + 1})", cluster=cluster)
    fig, numbers = BUILDERS[figure](out, seeds)
    numbers = {"figure": figure, "shows": what, "seeds": seeds, "epochs": epochs or None, **numbers,
               "runs": sorted({str(run_dir(out, p.maze, p.name, 0).parent.parent) for p in plans})}
    save_figure(fig, out / f"{figure}.png")
    write_json_atomic(out / f"{figure}.json", numbers, strict=False)
    return numbers
