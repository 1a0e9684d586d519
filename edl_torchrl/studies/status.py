"""Where a sweep stands, read from its run directories alone: which trials are finished, running, stopped or
not started, each running trial's stage and epoch, and about how long is left.

It reads files only (``sweep.json``, each trial's ``trial_done.json``, ``run.lock``, ``stages.json``,
``config.json`` and ``metrics.json``), so it works while the sweep runs, after it was stopped, and on a copy
fetched from a cluster's storage. ``python recipes/sweep.py status DIR`` prints it.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import NoReturn

from edl_torchrl.stages.runner import lock_holder
from edl_torchrl.studies.sweep import (DONE_FILE, SHOWN_METRICS, SPEC_FILE, SweepError, SweepSpec, final_scalars,
                                       minutes, plan_trials, read_json_quietly, trial_seconds)

__all__ = ["SweepStatus", "TrialStatus", "render_status", "sweep_directories", "sweep_status", "trial_status"]

#: How many of the last epochs the time per epoch is averaged over.
RECENT_EPOCHS = 5


@dataclasses.dataclass(frozen=True)
class TrialStatus:
    """One trial's state: ``finished``, ``running`` (a live process holds its lock), ``stopped`` (started, no
    live process: rerun the sweep's command to resume it) or ``not started``."""

    label: str
    state: str
    stage: str = ""
    epochs_done: int = 0
    epochs: int | None = None
    seconds_per_epoch: float | None = None
    seconds: float | None = None
    shown: tuple[tuple[str, float], ...] = ()

    @property
    def seconds_left(self) -> float | None:
        """The unfinished epochs at the recent time per epoch (None before the first epoch or without a budget)."""
        if self.state == "finished":
            return 0.0
        if self.seconds_per_epoch is None or self.epochs is None:
            return None
        return max(0, self.epochs - self.epochs_done) * self.seconds_per_epoch

    def line(self, width: int = 24) -> str:
        """One line: label (padded to ``width``), state, then time and metrics, or epoch and time left."""
        parts = [f"{self.label:<{width}}", f"{self.state:<11}"]
        if self.state == "finished":
            parts.append(minutes(self.seconds) if self.seconds is not None else "")
            parts.append(", ".join(f"{k} {v:.3g}" for k, v in self.shown))
        elif self.state != "not started":
            budget = f"/{self.epochs}" if self.epochs is not None else ""
            parts.append(f"epoch {self.epochs_done}{budget}" if self.epochs_done else self.stage)
            if self.seconds_per_epoch is not None:
                parts.append(f"{self.seconds_per_epoch:.1f} s/epoch")
            if self.seconds_left is not None:
                parts.append(f"{minutes(self.seconds_left)} left")
        return "  ".join(p for p in parts if p).rstrip()


def trial_status(run_dir: str | Path, label: str | None = None) -> TrialStatus:
    """The state of the trial whose run directory is ``run_dir`` (missing or partial files are read as far as
    they go: a trial is never refused for how far it got)."""
    run_dir = Path(run_dir)
    label = label or run_dir.name
    if (run_dir / DONE_FILE).exists():
        scalars = final_scalars(run_dir)
        return TrialStatus(label, "finished", seconds=trial_seconds(run_dir),
                           shown=tuple((k, scalars[k]) for k in SHOWN_METRICS if k in scalars))
    if not (run_dir / "config.json").exists():
        state = "running" if lock_holder(run_dir) else "not started"
        return TrialStatus(label, state, stage="starting")
    per_epoch = read_json_quietly(run_dir / "metrics.json").get("per_epoch") or {}
    times = [t for t in per_epoch.get("epoch_time", []) if isinstance(t, (int, float))]
    recent = times[-RECENT_EPOCHS:]
    return TrialStatus(label, "running" if lock_holder(run_dir) else "stopped", stage=_stage(run_dir, bool(times)),
                       epochs_done=len(per_epoch.get("epoch", [])),
                       epochs=_epoch_budget(read_json_quietly(run_dir / "config.json")),
                       seconds_per_epoch=sum(recent) / len(recent) if recent else None)


def _stage(run_dir: Path, learning: bool) -> str:
    """``learn`` once an epoch is recorded, else the stages done so far (``after discover``)."""
    if learning:
        return "learn"
    stages = read_json_quietly(run_dir / "stages.json")
    done = [name for name, info in stages.items() if isinstance(info, dict) and info.get("done")]
    return f"after {done[-1]}" if done else "starting"


def _epoch_budget(config: dict) -> int | None:
    """The training stage's ``epochs`` from ``config.json`` (its ``learn``, ``metra``, ``smm``... section)."""
    for name, section in config.items():
        if name not in ("run", "inputs") and isinstance(section, dict) and isinstance(section.get("epochs"), int):
            return section["epochs"]
    return None


@dataclasses.dataclass(frozen=True)
class SweepStatus:
    """Every planned trial of one sweep directory, and the time left at the concurrency it is running with."""

    directory: Path
    recipe: str
    trials: tuple[TrialStatus, ...]

    def count(self, state: str) -> int:
        return sum(t.state == state for t in self.trials)

    @property
    def seconds_left(self) -> float | None:
        """About how long until every trial is done: the running and stopped trials' remaining epochs (a stopped
        trial resumes where it stopped; one before its first epoch counts as a whole trial), the trials not
        started at the mean duration of the finished ones (before any has finished: the started ones' epochs at
        their time per epoch), as many at a time as are running now. None when nothing gives a duration yet."""
        started = [t for t in self.trials if t.state in ("running", "stopped")]
        running = [t for t in started if t.state == "running"]
        finished = [t.seconds for t in self.trials if t.state == "finished" and t.seconds]
        durations = finished or [t.epochs * t.seconds_per_epoch for t in started if t.seconds_left is not None]
        each = sum(durations) / len(durations) if durations else None
        left = [each if t.seconds_left is None else t.seconds_left for t in started]  # before its first epoch
        left += [each] * sum(t.state == "not started" for t in self.trials)
        if None in left:
            return None
        return sum(left) / max(1, len(running))

    def header(self) -> str:
        """One line: the directory, its recipe, how many trials are in each state and the time left."""
        counts = ", ".join(f"{self.count(s)} {s}" for s in ("finished", "running", "stopped", "not started")
                           if self.count(s))
        left = self.seconds_left
        if self.count("finished") == len(self.trials):
            tail = ""
        elif left is None:
            tail = "; time left unknown until a trial has run an epoch"
        elif not self.count("running"):
            tail = f"; stopped: rerun its sweep command to resume (about {minutes(left)} of trials left)"
        else:
            tail = f"; about {minutes(left)} left at {self.count('running')} at a time"
        n = len(self.trials)
        return f"{self.directory} ({self.recipe}, {n} trial{'' if n == 1 else 's'}): {counts}{tail}"

    def render(self) -> str:
        """The header, then one line per trial."""
        width = max(len(t.label) for t in self.trials)
        return "\n".join([self.header(), *(f"  {t.line(width)}" for t in self.trials)])


def sweep_status(directory: str | Path) -> SweepStatus:
    """The status of the sweep in ``directory`` (refused when it holds no ``sweep.json``)."""
    directory = Path(directory)
    spec_file = directory / SPEC_FILE
    if not spec_file.exists():
        raise SweepError(f"{directory} is not a sweep directory (no {SPEC_FILE}); give the --out of a sweep")
    spec = SweepSpec.from_json(read_json_quietly(spec_file) or _refuse(spec_file))
    trials = plan_trials(spec, directory)
    return SweepStatus(directory, spec.recipe,
                       tuple(trial_status(t.run_dir, str(t.run_dir.relative_to(directory))) for t in trials))


def _refuse(path: Path) -> NoReturn:
    raise SweepError(f"{path} cannot be read: is the directory a copy in progress?")


def sweep_directories(path: str | Path) -> list[Path]:
    """``path`` itself when it holds a sweep, else every sweep directory below it (a results tree such as
    ``runs/``); refused when there is none."""
    path = Path(path)
    if (path / SPEC_FILE).exists():
        return [path]
    found = sorted(p.parent for p in path.rglob(SPEC_FILE) if "_ray" not in p.relative_to(path).parts)
    if not found:
        raise SweepError(f"{path} is not a sweep directory (no {SPEC_FILE}) and holds none; give the --out of a sweep")
    return found


def render_status(paths: Sequence[str | Path], brief: bool = False) -> str:
    """The status of each sweep directory in or below ``paths``, one block each (``brief``: one line each)."""
    statuses = [sweep_status(d) for p in paths for d in sweep_directories(p)]
    return ("\n" if brief else "\n\n").join(s.header() if brief else s.render() for s in statuses)
