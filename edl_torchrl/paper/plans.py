"""What each paper figure trains: its runs as sweeps of the recipes, in phases (a phase may read an earlier
phase's runs, e.g. EDL on SMM states), under ``<out>/runs/<maze>/<name>/<setting>/seed_<s>``.

Every figure has a default budget that regenerates it in under about 30 minutes on a 2-core CPU machine;
``--epochs 50 --seeds 3`` gives the paper's budget (see :data:`DEFAULTS`).
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

from edl_torchrl.studies import SEED_PLACEHOLDER, SweepSpec

__all__ = ["DEFAULTS", "FIGURES", "RunPlan", "figure_runs", "run_dir"]

#: figure -> (default seeds, default Learn epochs, what it shows)
DEFAULTS: dict[str, tuple[int, int, str]] = {
    "fig1": (1, 50, "bottleneck: forward MI, reverse MI, EDL (oracle) and the whole-maze variant side by side"),
    "fig2": (1, 25, "square maze: reverse MI, forward MI, EDL (oracle), EDL (SMM)"),
    "fig3": (3, 10, "corridor from the centre and from the left end: start dependence of each method's skills"),
    "fig4": (1, 25, "tree maze: baselines, EDL on oracle / SMM states, EDL with a prior over the left half"),
    "fig6": (1, 0, "Appendix A: rewards of known vs novel states under perfect density estimation (exact)"),
    "fig7": (1, 50, "bottleneck: forward MI's goal states argmax_s q(s|z) vs EDL's centroids"),
    "fig8": (1, 50, "bottleneck: forward-MI reward landscape per skill, rollouts in grey, argmax starred"),
    "fig9": (1, 50, "bottleneck: reverse-MI posterior q(z|s) per skill, rollouts in grey, argmax starred"),
    "fig10": (1, 50, "bottleneck: EDL reward per skill, -||s - c_k||^2 around its centroid, rollouts in grey"),
    "fig11": (1, 50, "bottleneck: EDL skill interpolation, w e_i + (1 - w) e_j"),
}
FIGURES = tuple(DEFAULTS)
#: The tree maze's prior over behaviours in Figure 4: its left half (and the trunk the agent starts in).
TREE_PRIOR = "-7,0.5,-7,1"


@dataclasses.dataclass(frozen=True)
class RunPlan:
    """One sweep of a figure: ``name`` under ``maze``, its recipe and flags, and its phase."""

    maze: str
    name: str
    recipe: str
    flags: tuple[str, ...]
    phase: int = 0

    def spec(self, seeds: tuple[int, ...], extra=()) -> SweepSpec:
        return SweepSpec(recipe=self.recipe, seeds=seeds, extra=(*self.flags, *extra))


def run_dir(out: Path, maze: str, name: str, seed: int) -> Path:
    """Where seed ``seed`` of run ``name`` on ``maze`` lives."""
    return Path(out) / "runs" / maze / name / "default" / f"seed_{seed}"


def _learn(recipe: str, maze: str, name: str, epochs: int, *extra: str, phase: int = 0) -> RunPlan:
    return RunPlan(maze, name, recipe, ("--maze", maze, "--epochs", str(epochs), *extra), phase)


def figure_runs(figure: str, out: Path, epochs: int) -> list[RunPlan]:
    """The runs ``figure`` needs (Learn stages at ``epochs``; SMM at the reference's own budget)."""
    def smm_dir(maze: str) -> str:  # each seed's EDL reads the SMM run of its own seed
        return f"{Path(out) / 'runs' / maze / 'smm' / 'default'}/seed_{SEED_PLACEHOLDER}"

    if figure == "fig2":
        return [_learn("reverse_mi", "square", "reverse_mi", epochs), _learn("forward_mi", "square", "forward_mi", epochs),
                _learn("edl", "square", "edl_oracle", epochs), RunPlan("square", "smm", "smm", ("--maze", "square")),
                _learn("edl", "square", "edl_smm", epochs, "--explore", "smm", "--smm-buffer", smm_dir("square"), phase=1)]
    if figure == "fig3":
        return [_learn(recipe, maze, recipe if recipe != "edl" else "edl_oracle", epochs)
                for maze in ("corridor", "corridor_left") for recipe in ("reverse_mi", "forward_mi", "edl")]
    if figure == "fig4":
        return [_learn("reverse_mi", "tree", "reverse_mi", epochs), _learn("forward_mi", "tree", "forward_mi", epochs),
                _learn("edl", "tree", "edl_oracle", epochs),
                _learn("edl", "tree", "edl_prior_left", epochs, f"--prior-region={TREE_PRIOR}"),
                RunPlan("tree", "smm", "smm", ("--maze", "tree", "--epochs", "5")),  # EDL reads its epoch-5 buffer
                _learn("edl", "tree", "edl_smm", epochs, "--explore", "smm", "--smm-buffer", smm_dir("tree"), phase=1)]
    bottleneck = {"fig1": ("forward_mi", "reverse_mi", "edl", "edl_whole_maze"), "fig7": ("forward_mi", "edl"), "fig8": ("forward_mi",),
                  "fig9": ("reverse_mi",), "fig10": ("edl",), "fig11": ("edl",)}
    if figure in bottleneck:
        return [_learn(recipe, "bottleneck", recipe if recipe != "edl" else "edl_oracle", epochs)
                for recipe in bottleneck[figure]]  # run names: the recipe's, "edl_oracle" for plain EDL
    if figure == "fig6":
        return []
    raise ValueError(f"unknown figure {figure!r}; choose one of {', '.join(FIGURES)}")
