"""The downstream study: for each task, flat PPO and a meta-controller over each set of trained skills, on
several seeds, as Ray Tune sweeps of ``recipes/downstream.py``; then success vs maze steps with 95 % CIs.

``skills`` names each set of skills by a label and a run-directory pattern in which ``{seed}`` stands for the
seed (seed s of the study drives the skills of seed s), e.g. ``{"edl": "runs/edl/seed_{seed}"}``. Every run
directory is checked (exists, finished, same maze as the task) before any trial starts.
"""
from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

from edl_torchrl.studies import SEED_PLACEHOLDER, ClusterOptions, SweepSpec, bootstrap_ci, load_sweep, run_sweeps

__all__ = ["FLAT", "check_study_skills", "plot_downstream_study", "run_downstream_study", "study_numbers",
           "study_sweeps"]

#: The label of the no-skills baseline.
FLAT = "flat"


def study_sweeps(out: str | Path, tasks: Sequence[str], skills: Mapping[str, str], seeds: Sequence[int],
                 extra: Sequence[str] = ()) -> dict[tuple[str, str], tuple[SweepSpec, Path]]:
    """``(task, label) -> (sweep, its directory out/<task>/<label>)`` for flat PPO and every skills label."""
    sweeps = {}
    for task in tasks:
        controllers = {FLAT: ("--flat",), **{label: ("--skills", pattern) for label, pattern in skills.items()}}
        for label, flags in controllers.items():
            spec = SweepSpec(recipe="downstream", seeds=tuple(seeds), extra=("--task", task, *flags, *extra))
            sweeps[(task, label)] = (spec, Path(out) / task / label)
    return sweeps


def check_study_skills(tasks: Sequence[str], skills: Mapping[str, str], seeds: Sequence[int]) -> None:
    """Every skills run of every seed exists, has finished and is on each task's maze (one clear error)."""
    from edl_torchrl.pipelines.downstream import check_downstream_inputs
    from edl_torchrl.options import DownstreamOptions

    for label, pattern in skills.items():
        if label == FLAT:
            raise ValueError(f"'{FLAT}' names the flat PPO baseline; give the skills another label")
        if SEED_PLACEHOLDER not in pattern and len(seeds) > 1:
            raise ValueError(f"skills {label}={pattern}: the pattern has no {SEED_PLACEHOLDER}, so every seed would "
                             "drive the same skills; put {seed} where the seed goes")
        for task in tasks:
            for seed in seeds:
                path = pattern.replace(SEED_PLACEHOLDER, str(seed))
                try:
                    check_downstream_inputs(DownstreamOptions(task=task, skills=path))
                except (ValueError, FileNotFoundError) as err:
                    raise ValueError(f"skills {label} (seed {seed}): {err}") from None


def run_downstream_study(out: str | Path, tasks: Sequence[str], skills: Mapping[str, str], seeds: Sequence[int],
                         extra: Sequence[str] = (), address: str | None = None, cpus_per_trial: float = 1.0,
                         cluster: ClusterOptions | None = None) -> dict:
    """Check, run (or resume) every sweep as one Ray Tune run, then write ``out/downstream.json``,
    ``out/downstream.md`` and ``out/downstream.png``; returns the numbers. ``cpus_per_trial`` as
    :func:`~edl_torchrl.studies.run_sweeps` (2 on a 2-core machine: one trial at a time); ``cluster`` (or just
    ``address``) where they run."""
    check_study_skills(tasks, skills, seeds)
    sweeps = study_sweeps(out, tasks, skills, seeds, extra)
    run_sweeps(list(sweeps.values()), address=address, cpus_per_trial=cpus_per_trial, name="downstream",
               cluster=cluster)
    numbers = study_numbers(sweeps)
    out = Path(out)
    (out / "downstream.json").write_text(json.dumps(numbers, indent=1))
    (out / "downstream.md").write_text(study_table(numbers))
    from edl_torchrl.eval import save_figure

    save_figure(plot_downstream_study(numbers), out / "downstream.png")
    return numbers


def _ci(values: Sequence[float]) -> dict:
    values = [v for v in values if v is not None and math.isfinite(v)]
    mean, low, high = bootstrap_ci(values)
    return {"mean": mean, "low": low, "high": high, "n": len(values)}


def study_numbers(sweeps: Mapping[tuple[str, str], tuple[SweepSpec, Path]]) -> dict:
    """Per task and controller: final and best success, random-choice success, the best fixed sequence's
    success, and the per-epoch success curve against maze steps, each as mean and 95 % bootstrap CI over seeds."""
    numbers: dict = {}
    for (task, label), (_, directory) in sweeps.items():
        _, settings, missing = load_sweep(directory)
        results = settings[0]
        epochs = min((len(c.get("task_success") or []) for c in results.curves), default=0)
        curve = []
        for epoch in range(1, epochs + 1):
            steps = results.epoch_values("maze_steps", epoch)
            curve.append({"maze_steps": steps[0] if steps else None,
                          **_ci(results.epoch_values("task_success", epoch))})
        numbers.setdefault(task, {})[label] = {
            "final": _ci(results.final_values("task_success")), "best": _ci(results.final_values("best_task_success")),
            "random": _ci(results.final_values("random_success")),
            "best_sequence_success": _ci(results.final_values("best_sequence_success")),
            "seeds": results.seeds, "missing": missing,
            "curve": curve}
    return numbers


def _cell(stat: dict) -> str:
    if not stat["n"] or math.isnan(stat["mean"]):
        return "—"
    return f"{stat['mean']:.2f} [{stat['low']:.2f}, {stat['high']:.2f}] ({stat['n']})"


def study_table(numbers: dict) -> str:
    """A markdown table: per task and controller, final success, best epoch's, random choice's, and the best
    fixed sequence of skills'."""
    lines = ["| task | controller | success, last epoch | success, best epoch | random choice | best fixed sequence |",
             "|---|---|---|---|---|---|"]
    for task, controllers in numbers.items():
        for label, row in controllers.items():
            cells = (row["final"], row["best"], row["random"], row["best_sequence_success"])
            lines.append(f"| {task} | {label} | " + " | ".join(_cell(c) for c in cells) + " |")
    return "\n".join(lines) + ("\n\nCells: mean over seeds [95 % bootstrap CI] (n seeds). Best fixed sequence: the "
                               "held-out success of the open-loop sequence of skills a screen of all sequences "
                               "picks (a lower bound on the best one's; meta-controllers only).\n")


def plot_downstream_study(numbers: dict):
    """One panel per task: success rate vs maze steps per controller (mean and 95 % CI band over seeds)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(4.2 * len(numbers), 3.2))
    axes = fig.subplots(1, len(numbers), squeeze=False)[0]
    for ax, (task, controllers) in zip(axes, numbers.items()):
        for label, row in controllers.items():
            points = [p for p in row["curve"] if p["maze_steps"] is not None and p["n"]]
            if not points:
                continue
            x = [p["maze_steps"] for p in points]
            line, = ax.plot(x, [p["mean"] for p in points], label=f"{label} (n={points[-1]['n']})")
            ax.fill_between(x, [p["low"] for p in points], [p["high"] for p in points], color=line.get_color(),
                            alpha=0.2, linewidth=0)
        ax.set_title(task)
        ax.set_xlabel("maze steps")
        ax.set_ylim(-0.02, 1.02)
    axes[0].set_ylabel("success rate")
    axes[-1].legend(fontsize=8, loc="best")
    fig.tight_layout()
    return fig
