"""A sweep's results without the bulk of its run directories: what ``summarize`` and ``status`` read, small
enough to keep beside a results table.

A run directory holds checkpoints, buffers, figures and logs, megabytes per trial. A table's numbers need only
each finished trial's ``metrics.json`` (its per-epoch curves and final evaluation), ``config.json`` (every
setting it ran with) and ``trial_done.json``. :func:`archive_sweep` copies those, with floats rounded to a
stated number of significant digits, into a directory laid out as the sweep itself, so
``recipes/sweep.py summarize ARCHIVE`` remakes the table after the runs are gone, and seeds run later, in
another sweep directory of the same recipe, grid and flags, are archived into the same place and pooled.
``python recipes/sweep.py archive DIR --out ARCHIVE`` runs it.
"""
from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Any

from edl_torchrl.studies.sweep import DONE_FILE, SPEC_FILE, SweepError, SweepSpec, plan_trials, read_spec

__all__ = ["ARCHIVE_NOTE", "ARCHIVED_FILES", "ArchiveReport", "archive_sweep", "round_floats"]

#: What an archive keeps of each finished trial's run directory.
ARCHIVED_FILES = (DONE_FILE, "config.json", "metrics.json")
#: The archive's own record: where each trial came from and how its numbers were rounded.
ARCHIVE_NOTE = "archive.json"


@dataclasses.dataclass(frozen=True)
class ArchiveReport:
    """What :func:`archive_sweep` did: the archive, the trials it added, those left out as unfinished, and
    those already there."""

    out: Path
    added: tuple[str, ...]
    unfinished: tuple[str, ...]
    already: tuple[str, ...]

    def summary(self) -> str:
        parts = [f"{len(self.added)} trial{'' if len(self.added) == 1 else 's'} archived into {self.out}"]
        if self.already:
            parts.append(f"{len(self.already)} already there (kept)")
        if self.unfinished:
            parts.append(f"{len(self.unfinished)} unfinished left out ({', '.join(self.unfinished)})")
        return "; ".join(parts)


def round_floats(value: Any, digits: int) -> Any:
    """``value`` (parsed JSON) with every float rounded to ``digits`` significant digits; ints, strings,
    booleans and non-finite floats unchanged."""
    if isinstance(value, float) and math.isfinite(value) and value != 0.0:
        return round(value, digits - 1 - math.floor(math.log10(abs(value))))
    if isinstance(value, dict):
        return {k: round_floats(v, digits) for k, v in value.items()}
    if isinstance(value, list):
        return [round_floats(v, digits) for v in value]
    return value


def _archive_spec(spec: SweepSpec, out: Path) -> tuple[SweepSpec | None, dict]:
    """The spec and note already in ``out`` (None, {} for a new archive); refuses another sweep's archive, and a
    directory that is not an archive."""
    if not out.exists() or (out.is_dir() and not any(out.iterdir())):
        return None, {}
    if not (out / ARCHIVE_NOTE).exists():
        raise SweepError(f"{out} exists and is not a sweep archive (no {ARCHIVE_NOTE}); use another --out")
    stored = read_spec(out)
    if stored.identity() != spec.identity():
        raise SweepError(f"{out} archives another sweep ({stored.identity()}), not {spec.identity()}; use another "
                         "--out")
    try:
        note = json.loads((out / ARCHIVE_NOTE).read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise SweepError(f"{out / ARCHIVE_NOTE} cannot be read ({err}); is the archive a copy in progress?") from None
    return stored, note


def archive_sweep(directory: str | Path, out: str | Path, digits: int = 5) -> ArchiveReport:
    """Copy the finished trials of the sweep in ``directory`` into the archive ``out`` (see the module
    docstring). Trials already in ``out`` are kept as they are, so a seed is never archived twice; a trial that
    has not finished is left out and named. Refused before anything is written: a directory that holds no
    sweep, an ``out`` that holds another sweep's archive or anything else, ``digits`` below 3."""
    directory, out = Path(directory), Path(out)
    if digits < 3:
        raise SweepError(f"digits must be at least 3 (tables print 2 decimals), got {digits}")
    spec = read_spec(directory)
    stored, note = _archive_spec(spec, out)
    kept = {t.label: t for t in plan_trials(stored, out)} if stored is not None else {}
    added, unfinished, already, seeds = [], [], [], list(stored.seeds if stored is not None else ())
    for trial in plan_trials(spec, directory):
        if trial.label in kept and kept[trial.label].finished:
            already.append(trial.label)
        elif not trial.finished:
            unfinished.append(trial.label)
        else:
            relative = trial.run_dir.relative_to(directory)
            _copy_trial(trial.run_dir, out / relative, digits)
            note.setdefault("trials", {})[str(relative)] = {
                "source": str(directory.resolve() / relative),
                "archived": time.strftime("%Y-%m-%d %H:%M:%S"), "digits": digits}
            added.append(trial.label)
            seeds.append(trial.seed)
    if added:
        merged = dataclasses.replace(spec, seeds=tuple(sorted(dict.fromkeys(seeds))))
        (out / SPEC_FILE).write_text(json.dumps(merged.to_json(), indent=1))
        (out / ARCHIVE_NOTE).write_text(json.dumps(note, indent=1, sort_keys=True))
    return ArchiveReport(out, tuple(added), tuple(unfinished), tuple(already))


def _copy_trial(run_dir: Path, target: Path, digits: int) -> None:
    target.mkdir(parents=True, exist_ok=True)
    for name in ARCHIVED_FILES:
        if (run_dir / name).exists():
            data = round_floats(json.loads((run_dir / name).read_text()), digits)
            (target / name).write_text(json.dumps(data, separators=(",", ":")))
