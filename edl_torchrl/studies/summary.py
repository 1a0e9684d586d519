"""Aggregating a sweep: every metric per setting as mean +- 95 % bootstrap CI over seeds.

``summarize_sweep(dir)`` reads each trial's ``metrics.json`` and writes

* ``summary.md``: per setting, every final scalar (the recipe's ``evaluation``, else its last epoch, and
  ``run_minutes``, the trial's wall time from ``trial_done.json``) and every per-epoch scalar at the
  requested ``epochs`` as ``mean [low, high] (n)``; then each setting's difference from the first setting
  with a bootstrap CI of the difference, marked where the CI excludes 0 (the difference is outside the seed
  noise); for settings that share seeds with their baseline, the same differences paired by seed (against the first setting of the same grid point when
  several sweeps are summarised, e.g. ``compiled: maze=tree`` against ``eager: maze=tree``); then, for
  per-skill per-epoch lists (``skill_outside_share``, ...), the mean over seeds per skill (meaningful when skill ids mean the
  same goal in every seed, e.g. fixed centroids);
* ``summary.csv``: one row per (setting, metric) with n, mean, CI and the per-seed values;
* ``curves.png``: per-epoch curves, mean line and CI band per setting;
* ``skills.png``: for per-skill lists, skills x epochs heat maps of the mean over seeds, one per setting.

``summarize_sweeps(dirs, out)`` puts several sweeps side by side in one summary.

The CI is the percentile bootstrap of the mean over seeds (10k resamples, seeded): with few seeds it
is narrower than a t interval, and n is always shown next to it.
"""
from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .sweep import SweepError, SweepSpec, plan_trials, read_spec, trial_seconds

__all__ = ["SettingResults", "bootstrap_ci", "bootstrap_difference", "load_sweep", "summarize_sweep",
           "summarize_sweeps"]

#: Per-epoch keys never drawn or tabulated (bookkeeping, not results).
SKIPPED = ("epoch", "wall_time", "epoch_time", "train_time", "env_steps", "simulated_env_steps", "num_skills",
           "rollouts_per_skill", "num_steps", "mi_log_k", "states_epoch", "num_states", "learn_s_per_epoch",
           "maze_steps")
#: The final scalar holding a trial's wall time (minutes, from ``trial_done.json``): what a run costs, to set
#: beside another arm's. It depends on what else the machine ran at the time.
RUN_MINUTES = "run_minutes"
#: Curves drawn first when present (the rest follow up to ``max_curves``).
PREFERRED_CURVES = ("task_success", "cell_coverage", "skills_outside_by_mean", "skills_reaching_goal", "eval_return", "entropy",
                    "final_spread", "sr_success", "disc_accuracy", "model_loss", "state_entropy")


def bootstrap_ci(values: Sequence[float], level: float = 0.95, resamples: int = 10_000,
                 seed: int = 0) -> tuple[float, float, float]:
    """(mean, low, high): the percentile bootstrap CI of the mean of ``values`` (NaNs dropped)."""
    x = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if x.size == 0:
        return math.nan, math.nan, math.nan
    if x.size == 1:
        return float(x[0]), float(x[0]), float(x[0])
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, x.size, size=(resamples, x.size))].mean(axis=1)
    tail = (1.0 - level) / 2.0
    return float(x.mean()), float(np.quantile(means, tail)), float(np.quantile(means, 1.0 - tail))


def bootstrap_difference(a: Sequence[float], b: Sequence[float], level: float = 0.95, resamples: int = 10_000,
                         seed: int = 0) -> tuple[float, float, float]:
    """(mean(b) - mean(a), low, high), resampling the seeds of each group independently."""
    x = np.asarray([v for v in a if v is not None and math.isfinite(v)], dtype=float)
    y = np.asarray([v for v in b if v is not None and math.isfinite(v)], dtype=float)
    if x.size == 0 or y.size == 0:
        return math.nan, math.nan, math.nan
    rng = np.random.default_rng(seed)
    diffs = (y[rng.integers(0, y.size, size=(resamples, y.size))].mean(axis=1)
             - x[rng.integers(0, x.size, size=(resamples, x.size))].mean(axis=1))
    tail = (1.0 - level) / 2.0
    return float(y.mean() - x.mean()), float(np.quantile(diffs, tail)), float(np.quantile(diffs, 1.0 - tail))


@dataclass
class SettingResults:
    """The finished trials of one setting: per seed, final scalars and per-epoch curves."""

    label: str
    seeds: list[int] = field(default_factory=list)
    finals: list[dict[str, float]] = field(default_factory=list)
    curves: list[dict[str, list]] = field(default_factory=list)
    point: str = ""  # the grid point ("maze=tree"), the same in every sweep of a multi-sweep summary

    def __post_init__(self) -> None:
        self.point = self.point or self.label

    def seed_values(self, key: str, epoch: int | None = None) -> dict[int, float]:
        """``{seed: value}``: the final scalar ``key`` (``epoch=None``; NaN where a seed lacks it), or its
        per-epoch value at ``epoch`` (1-based) for every seed that reached it."""
        out = {}
        for seed, final, curve in zip(self.seeds, self.finals, self.curves):
            if epoch is None:
                out[seed] = final.get(key, math.nan)
                continue
            values = curve.get(key) or []
            if len(values) >= epoch and isinstance(values[epoch - 1], (int, float)):
                out[seed] = float(values[epoch - 1])
        return out

    def window_values(self, key: str, first: int, last: int, reduce: str) -> dict[int, float]:
        """``{seed: value}``: the ``"min"`` or ``"mean"`` of the per-epoch scalar ``key`` over epochs ``first`` to
        ``last`` (1-based, inclusive), for every seed that reached ``last``. The minimum over late epochs says
        whether a result held (skills that learn and then forget), where one epoch's value cannot."""
        out = {}
        for seed, curve in zip(self.seeds, self.curves):
            values = (curve.get(key) or [])[first - 1:last]
            if len(values) == last - first + 1 and all(isinstance(v, (int, float)) for v in values):
                out[seed] = float(min(values) if reduce == "min" else sum(values) / len(values))
        return out

    def final_values(self, key: str) -> list[float]:
        return list(self.seed_values(key).values())

    def epoch_values(self, key: str, epoch: int) -> list[float]:
        """The per-epoch scalar ``key`` at ``epoch`` (1-based) of every seed that reached it."""
        return list(self.seed_values(key, epoch).values())

    def pool(self, other: "SettingResults") -> None:
        """Add ``other``'s seeds (the same setting run in another sweep); the seeds must differ."""
        shared = sorted(set(self.seeds) & set(other.seeds))
        if shared:
            raise SweepError(f"{self.label!r}: seed(s) {shared} are in two of the sweeps pooled under this label")
        self.seeds += other.seeds
        self.finals += other.finals
        self.curves += other.curves


def _scalars(row: dict) -> dict[str, float]:
    return {k: float(v) for k, v in row.items() if isinstance(v, (int, float)) and not isinstance(v, bool)
            and not k.startswith("time_") and k not in SKIPPED}


def load_sweep(directory: str | os.PathLike) -> tuple[SweepSpec, list[SettingResults], list[str]]:
    """The sweep's spec, its settings' finished results, and the labels of unfinished trials."""
    directory = Path(directory)
    spec = read_spec(directory)
    settings: dict[tuple, SettingResults] = {}
    missing = []
    for trial in plan_trials(spec, directory):
        label = " ".join(f"{f.lstrip('-')}={v}" for f, v in trial.setting) or "default"
        results = settings.setdefault(trial.setting, SettingResults(label))
        try:
            metrics = json.loads((trial.run_dir / "metrics.json").read_text())
        except (OSError, json.JSONDecodeError):
            metrics = None
        if not trial.finished or metrics is None:
            missing.append(trial.label)
            continue
        per_epoch = metrics.get("per_epoch", {})
        final = _scalars(metrics.get("evaluation") or metrics.get("final") or {})
        seconds = trial_seconds(trial.run_dir)
        if seconds is not None:
            final[RUN_MINUTES] = seconds / 60
        results.seeds.append(trial.seed)
        results.finals.append(final)
        results.curves.append({k: v for k, v in per_epoch.items() if isinstance(v, list)})
    return spec, list(settings.values()), missing


def _fmt(mean: float, low: float, high: float, n: int) -> str:
    if math.isnan(mean):
        return "—"
    return f"{mean:.3g} [{low:.3g}, {high:.3g}] ({n})"


def _metric_rows(settings: list[SettingResults], epochs: Sequence[int],
                 window: tuple[int, int] | None = None) -> list[tuple[str, list[dict[int, float]]]]:
    """(metric name, per-setting ``{seed: value}``) for final scalars, per-epoch scalars at ``epochs`` and their
    minimum and mean over the epochs of ``window``."""
    finals = sorted({k for s in settings for f in s.finals for k in f})
    rows = [(k, [s.seed_values(k) for s in settings]) for k in finals]
    curve_keys = sorted({k for s in settings for c in s.curves for k, v in c.items()
                         if k not in SKIPPED and not k.startswith("time_") and v and isinstance(v[0], (int, float))})
    for epoch in epochs:
        rows += [(f"{k} @ epoch {epoch}", [s.seed_values(k, epoch) for s in settings]) for k in curve_keys]
    if window is not None:
        first, last = window
        for reduce in ("min", "mean"):
            rows += [(f"{k} {reduce} over epochs {first}–{last}",
                      [s.window_values(k, first, last, reduce) for s in settings]) for k in curve_keys]
    return [(name, values) for name, values in rows if any(v for v in values)]


def _per_skill_rows(settings: list[SettingResults], epochs: Sequence[int]) -> list[str]:
    lines = []
    keys = sorted({k for s in settings for c in s.curves for k, v in c.items()
                   if v and isinstance(v[0], list) and v[0] and isinstance(v[0][0], (int, float, bool))})
    for key in keys:
        for epoch in epochs:
            for s in settings:
                rows = [c[key][epoch - 1] for c in s.curves if len(c.get(key) or []) >= epoch]
                if not rows or len({len(r) for r in rows}) != 1:
                    continue
                means = np.asarray(rows, dtype=float).mean(axis=0)
                cells = " ".join(f"{m:.2f}" for m in means)
                lines.append(f"| {key} | {epoch} | {s.label} | {len(rows)} | {cells} |")
    return lines


def summarize_sweep(directory: str | os.PathLike, epochs: Sequence[int] = (), max_curves: int = 9,
                    curves: Sequence[str] | None = None, window: tuple[int, int] | None = None) -> Path:
    """Write ``summary.md``, ``summary.csv``, ``curves.png`` and (with per-skill curves) ``skills.png`` into
    the sweep ``directory``; returns the path of ``summary.md``. ``epochs`` adds per-epoch metrics at those
    epochs (1-based); ``window = (first, last)`` each per-epoch metric's minimum and mean over those epochs."""
    return summarize_sweeps([directory], directory, epochs=epochs, max_curves=max_curves, curves=curves, window=window)


def summarize_sweeps(directories: Sequence[str | os.PathLike], out: str | os.PathLike, epochs: Sequence[int] = (),
                     max_curves: int = 9, curves: Sequence[str] | None = None,
                     labels: Sequence[str] | None = None, window: tuple[int, int] | None = None) -> Path:
    """One summary of several sweeps side by side (e.g. the same recipe on two layouts), written into ``out``;
    each setting is labelled ``<label>: <setting>`` (labels default to the directories' names). Sweeps given
    the same label are pooled: a setting they share gets the seeds of both (which must differ)."""
    directories = [Path(d) for d in directories]
    if window is not None and not 1 <= window[0] <= window[1]:
        raise SweepError(f"a window is FIRST LAST with 1 <= FIRST <= LAST, got {window[0]} {window[1]}")
    if labels is not None and len(labels) != len(directories):
        raise SweepError(f"{len(labels)} labels for {len(directories)} sweep directories")
    by_label: dict[str, SettingResults] = {}
    missing, heading = [], []
    for i, directory in enumerate(directories):
        spec, found, left = load_sweep(directory)
        prefix = "" if len(directories) == 1 else f"{labels[i] if labels else directory.name}: "
        for s in found:
            s.point, s.label = s.label, prefix + s.label
            if s.label in by_label:
                by_label[s.label].pool(s)
            else:
                by_label[s.label] = s
        missing += [prefix + m for m in left]
        heading.append(f"`{directory}`: {spec.recipe}, seeds {list(spec.seeds)}, trailing flags "
                       f"`{' '.join(spec.extra) or '(none)'}`")
    settings = list(by_label.values())
    if not any(s.seeds for s in settings):
        raise SweepError(f"no finished trial in {', '.join(map(str, directories))} yet")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    lines, table = _summary_lines(settings, epochs, heading, missing, window)
    (out / "summary.md").write_text("\n".join(lines) + "\n")
    with open(out / "summary.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["setting", "metric", "n", "mean", "ci_low", "ci_high", "values"])
        writer.writerows(table)
    _plot_curves(settings, out / "curves.png", max_curves, curves)
    _plot_skills(settings, out / "skills.png")
    return out / "summary.md"


def _summary_lines(settings: list[SettingResults], epochs: Sequence[int], heading: list[str],
                   missing: list[str], window: tuple[int, int] | None = None) -> tuple[list[str], list[tuple]]:
    """The markdown lines of a summary and its CSV rows."""
    rows = _metric_rows(settings, epochs, window)
    title = "Sweep summary" if len(heading) == 1 else f"Summary of {len(heading)} sweeps"
    lines = [f"# {title}", "", *[f"- {h}" for h in heading], "",
             "Cells: mean over seeds [95 % bootstrap CI] (n seeds).", ""]
    if missing:
        lines += [f"Not finished (left out): {', '.join(missing)}.", ""]
    lines += ["| metric | " + " | ".join(s.label for s in settings) + " |", "|---|" + "---|" * len(settings)]
    table = []
    for name, by_seed in rows:
        values = [list(d.values()) for d in by_seed]
        cells = [bootstrap_ci(v) + (len([x for x in v if math.isfinite(x)]),) for v in values]
        lines.append(f"| {name} | " + " | ".join(_fmt(*c) for c in cells) + " |")
        table += [(s.label, name, c[3], c[0], c[1], c[2], ";".join(f"{x:.6g}" for x in v))
                  for s, c, v in zip(settings, cells, values)]
    if len(settings) > 1:
        lines += ["", f"Difference from `{settings[0].label}` (mean difference [95 % CI]; ** = CI excludes 0):", "",
                  "| metric | " + " | ".join(s.label for s in settings[1:]) + " |", "|---|" + "---|" * (len(settings) - 1)]
        for name, by_seed in rows:
            cells = [_fmt_difference(*bootstrap_difference(list(by_seed[0].values()), list(d.values())))
                     for d in by_seed[1:]]
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        lines += _paired_lines(settings, rows)
    lines += _per_seed_lines(settings, window)
    skill_lines = _per_skill_rows(settings, epochs)
    if skill_lines:
        lines += ["", "Per skill, mean over seeds (skill order as in the recipe's lists):", "",
                  "| metric | epoch | setting | n | per skill |", "|---|---|---|---|---|", *skill_lines]
    return lines, table


def _per_seed_row(curve: dict[str, list], window: tuple[int, int] | None, run_minutes: float | None = None
                  ) -> list[str] | None:
    """One seed's row: its live skills, the first epoch all of them reached their goals, how many reach at
    its last epoch, and (with ``window``) in how many epochs of it fewer reached and the fewest; its coverage
    at the last epoch and its lowest in the window; the trial's wall time. None when the recipe records no
    per-skill goal success."""
    reaching, per_skill, coverage = (curve.get(k) or [] for k in ("skills_reaching_goal", "skill_goal_success",
                                                                   "cell_coverage"))
    if not reaching or len(per_skill) != len(reaching) or not isinstance(per_skill[-1], list):
        return None
    live = len(per_skill[-1])  # the evaluator lists the skills it evaluates: the dead codes are left out
    first = next((epoch for epoch, n in enumerate(reaching, 1) if n == live), None)
    row = [str(live), str(first) if first else "never", f"{reaching[-1]:g}/{live}"]
    if window is not None:
        held = reaching[window[0] - 1:window[1]]
        row.append(f"{sum(1 for n in held if n < live)} ({min(held):g})" if len(held) == window[1] - window[0] + 1
                   else "—")
    if coverage:
        row.append(f"{coverage[-1]:.3f}" + (f" ({min(coverage[window[0] - 1:window[1]]):.3f})"
                                            if window is not None and len(coverage) >= window[1] else ""))
    else:
        row.append("—")
    row.append(f"{run_minutes:.0f}" if run_minutes is not None else "—")
    return row


def _per_seed_lines(settings: list[SettingResults], window: tuple[int, int] | None) -> list[str]:
    """A table of every seed of every setting (:func:`_per_seed_row`), for recipes that evaluate goals."""
    rows = [(s.label, seed, _per_seed_row(curve, window, final.get(RUN_MINUTES)))
            for s in settings for seed, curve, final in zip(s.seeds, s.curves, s.finals)]
    rows = [r for r in rows if r[2] is not None]
    if not rows:
        return []
    span = f"epochs {window[0]}–{window[1]}" if window else ""
    head = ["setting", "seed", "live skills", "all first reach at epoch", "at the last epoch"]
    head += [f"{span} short of all (fewest)"] if window else []
    head += [f"cell coverage at the last epoch{f' (lowest in {span})' if window else ''}", "run time (min)"]
    return ["", "Per seed (of its live skills; a skill reaches when most of its rollouts end at its goal):", "",
            "| " + " | ".join(head) + " |", "|" + "---|" * len(head),
            *[f"| {label} | {seed} | " + " | ".join(row) + " |" for label, seed, row in rows]]


def _fmt_difference(d: float, low: float, high: float, n: int | None = None) -> str:
    if math.isnan(d):
        return "—"
    mark = " **" if low > 0 or high < 0 else ""
    return f"{d:+.3g} [{low:+.3g}, {high:+.3g}]{f' ({n})' if n is not None else ''}{mark}"


def _paired_baselines(settings: list[SettingResults]) -> list[tuple[int, int]]:
    """``(setting, baseline)`` index pairs for the paired table, only pairs sharing at least 2 seeds.

    When every setting is its own grid point (one sweep), each is paired with the first setting. Otherwise
    each setting is paired with the first setting of its grid point (``compiled: maze=tree`` against
    ``eager: maze=tree``), and a grid point found in one sweep only gets no pair.
    """
    first_at: dict[str, int] = {}
    for i, s in enumerate(settings):
        first_at.setdefault(s.point, i)
    one_per_point = len(first_at) == len(settings)
    pairs = []
    for i, s in enumerate(settings[1:], start=1):
        base = 0 if one_per_point else first_at[s.point]
        if base != i and len(set(settings[base].seeds) & set(s.seeds)) >= 2:
            pairs.append((i, base))
    return pairs


def _paired_lines(settings: list[SettingResults], rows: list[tuple[str, list[dict[int, float]]]]) -> list[str]:
    """Differences seed by seed from a baseline (see ``_paired_baselines``), for settings sharing seeds with it.

    Runs of the same seed share their start (initialisation, first episodes), so per-seed differences have
    less noise than the unpaired difference of means; the CI is the bootstrap over the shared seeds.
    """
    pairs = _paired_baselines(settings)
    if not pairs:
        return []
    lines = ["", "Paired by seed, difference from the first setting of the same grid point, else from "
             f"`{settings[0].label}` (mean of the per-seed differences [95 % CI] (shared seeds); "
             "** = CI excludes 0):", "",
             "| metric | " + " | ".join(f"{settings[i].label} − {settings[b].label}" for i, b in pairs) + " |",
             "|---|" + "---|" * len(pairs)]
    for name, by_seed in rows:
        cells = []
        for i, b in pairs:
            diffs = [value - by_seed[b][seed] for seed, value in by_seed[i].items()
                     if seed in by_seed[b] and math.isfinite(value) and math.isfinite(by_seed[b][seed])]
            cells.append(_fmt_difference(*bootstrap_ci(diffs), len(diffs)) if len(diffs) >= 2 else "—")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return lines


#: The per-skill per-epoch list drawn in ``skills.png``, first present wins.
SKILL_PANEL_KEYS = ("skill_mean_final_outside", "skill_outside_share", "skill_goal_success")


def _skill_means(setting: SettingResults, key: str) -> list[list[float] | None]:
    """Per epoch, the mean over seeds of a per-skill list (None where the seeds disagree on its length)."""
    length = max((len(c.get(key) or []) for c in setting.curves), default=0)
    means = []
    for epoch in range(length):
        rows = [c[key][epoch] for c in setting.curves if len(c.get(key) or []) > epoch and c[key][epoch] is not None]
        same = rows and len({len(r) for r in rows}) == 1
        means.append(np.asarray(rows, dtype=float).mean(axis=0).tolist() if same else None)
    return means


def _plot_skills(settings: list[SettingResults], path: Path) -> None:
    """Skills x epochs heat maps, one panel per setting: the seeds' mean of the first per-skill key present
    (e.g. the share of seeds whose skill k ends outside the start room)."""
    from edl_torchrl.eval.plots import plot_skill_epochs

    present = {k for s in settings for c in s.curves for k in c}
    key = next((k for k in SKILL_PANEL_KEYS if k in present), None)
    if key is None:
        return
    panels = {f"{s.label}\n{key} (mean of {len(s.seeds)} seeds)": _skill_means(s, key) for s in settings if s.seeds}
    panels = {name: rows for name, rows in panels.items() if any(r for r in rows)}
    if panels:
        plot_skill_epochs(panels).savefig(path, dpi=110)


def _plot_curves(settings: list[SettingResults], path: Path, max_curves: int, keys: Sequence[str] | None) -> None:
    from matplotlib.figure import Figure

    available = {k for s in settings for c in s.curves for k, v in c.items()
                 if k not in SKIPPED and not k.startswith("time_") and v and isinstance(v[0], (int, float))}
    if keys is None:
        keys = [k for k in PREFERRED_CURVES if k in available]
        keys += sorted(available - set(keys))
        keys = keys[:max_curves]
    else:
        unknown = [k for k in keys if k not in available]
        if unknown:
            raise SweepError(f"no per-epoch curves named {unknown}; available: {sorted(available)}")
    if not keys:
        return
    ncols = min(3, len(keys))
    nrows = -(-len(keys) // ncols)
    fig = Figure(figsize=(4.0 * ncols, 2.8 * nrows), layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
    for ax, key in zip(axes, keys):
        for s in settings:
            length = max((len(c.get(key) or []) for c in s.curves), default=0)
            stats = np.array([bootstrap_ci(s.epoch_values(key, e)) for e in range(1, length + 1)])
            if not len(stats):
                continue
            epochs = np.arange(1, length + 1)
            line, = ax.plot(epochs, stats[:, 0], label=s.label, marker="o" if length < 12 else None, markersize=3)
            ax.fill_between(epochs, stats[:, 1], stats[:, 2], color=line.get_color(), alpha=0.2)
        ax.set_title(key, fontsize=9)
        ax.set_xlabel("epoch", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    for ax in axes[len(keys):]:
        ax.set_axis_off()
    axes[0].legend(fontsize=7)
    fig.savefig(path, dpi=110)
