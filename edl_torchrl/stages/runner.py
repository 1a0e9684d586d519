"""Running a pipeline's stages in a run directory: each stage once, resumed, never mixed with another run.

``StageRunner(path, settings, inputs=...)`` checks ``path`` before writing anything, then records ``settings``
(the recipe's identity: every flag that decides its results) and ``inputs`` (what it reads from elsewhere, by
content hash and kind) in ``config.json`` and holds ``run.lock`` (pid and host) until :meth:`close`. Refused,
each in one line naming what differs:

* a directory that is neither empty, missing, nor a run (a sweep trial's log and done-marker do not count);
* a run of other settings (``force_new=True`` clears it first) or whose inputs changed since it started;
* a run another live process holds (a lock of a dead process on this host is taken over).

Settings that never change a result (:data:`NOT_RESULT_SETTINGS`) are not compared; a budget in
:data:`BUDGETS` raised beyond the recorded one extends the run instead (its stages that train and evaluate run
again, from the last checkpoint). ``runner.stage(name, compute, load)`` runs ``compute()`` and marks the stage
done in ``stages.json``, or, when it finished before, returns ``load()``.
"""
from __future__ import annotations

import json
import os
import shutil
import socket
import sys
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, TypeVar

from edl_torchrl.utils.run import RefusedError, RunDir, to_jsonable

__all__ = ["ADDED_SETTINGS", "BUDGETS", "LOCK_FILE", "NOT_RESULT_SETTINGS", "PRELUDE_FILES", "RunLockedError", "RunMismatchError",
           "StageRunner", "lock_holder"]

T = TypeVar("T")

#: Setting names that never change a result (progress bars): left out of what is recorded and compared.
NOT_RESULT_SETTINGS = ("progress",)
#: (config, field) of a setting added after runs were recorded without it -> the value under which a run
#: behaves as those did (an older run resumed with the setting at that value is the same run).
ADDED_SETTINGS: dict[tuple[str, str], Any] = {("EDLOptions", "discover"): "vqvae",
                                              # older runs refused the goals that would move
                                              ("EDLOptions", "max_goal_shift"): 0.5,
                                              # read only by --distance temporal, which older runs could not use
                                              ("EDLOptions", "temporal_updates"): 16000,
                                              ("EDLOptions", "grow_skills"): 0}
#: (config, field) of a budget whose increase extends a finished run -> the stages that then run again.
BUDGETS: dict[tuple[str, str], tuple[str, ...]] = {("LearnConfig", "epochs"): ("learn", "evaluate"),
                                                   ("MetraConfig", "epochs"): ("learn", "evaluate")}
LOCK_FILE = "run.lock"
#: Files a directory may hold before its first run: a sweep trial's log, done-marker and time record
#: (``edl_torchrl.studies.sweep`` writes them around the recipe), and a lock left by a process that died.
PRELUDE_FILES = ("trial.log", "trial_done.json", "trial_time.json", LOCK_FILE)


class RunMismatchError(RefusedError):
    """A run directory that holds a run of other settings or inputs, or that is not a run directory."""


class RunLockedError(RefusedError):
    """A run directory that another live process is running in."""


def _without_non_result(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _without_non_result(v) for k, v in value.items() if k not in NOT_RESULT_SETTINGS}
    return value


def _differences(old: Any, new: Any, prefix: tuple[str, ...] = ()) -> list[tuple[tuple[str, ...], Any, Any]]:
    """(key path, old, new) of every leaf that differs. A key absent from ``old`` (a setting added since that
    run) does not, when ``new`` holds None (off) or its :data:`ADDED_SETTINGS` value."""
    if isinstance(old, dict) and isinstance(new, dict):
        return [d for key in sorted(set(old) | set(new), key=str)
                if not (key not in old and _as_before((*prefix, key), new[key]))
                for d in _differences(old.get(key), new.get(key), (*prefix, key))]
    return [] if old == new else [(prefix, old, new)]


def _as_before(key: tuple[str, ...], value: Any) -> bool:
    return value is None or (key[-2:] in ADDED_SETTINGS and ADDED_SETTINGS[key[-2:]] == value)


def _describe(changes) -> str:
    return "; ".join(f"{'.'.join(key)} {old!r} -> {new!r}" for key, old, new in changes)


class StageRunner:
    """Stages of one run in ``path`` (see the module docstring); a context manager that releases the lock."""

    def __init__(self, path: str | Path, settings: Mapping[str, Any], *, inputs: Mapping[str, Mapping] | None = None,
                 force_new: bool = False, extendable: bool = True) -> None:
        path = Path(path)
        settings = _without_non_result(to_jsonable(dict(settings)))
        inputs = to_jsonable(dict(inputs or {}))
        config = self._recorded(path)
        recorded = _without_non_result(config.get("run")) if config is not None else None
        changes = _differences(recorded, settings) if recorded is not None else []
        extended = [c for c in changes if extendable and self._extends(*c)]
        mismatch = [c for c in changes if c not in extended]
        if mismatch and not force_new:
            raise RunMismatchError(f"{path} holds a run of other settings ({_describe(mismatch)}): pass --force-new to "
                                   "start over there, or choose another --out")
        if not mismatch and config is not None:
            _check_inputs(path, config.get("inputs") or {}, inputs)
        self.lock = _acquire_lock(path)
        if mismatch:  # force_new: the old run goes, the lock stays
            for child in path.iterdir():
                if child != self.lock:
                    shutil.rmtree(child) if child.is_dir() and not child.is_symlink() else child.unlink()
        self.run = RunDir(path)
        if extended:
            self.run.reopen_stages(*{s for key, _, _ in extended for s in BUDGETS[key]})
            print(f"{path}: extending the run ({_describe(extended)}), from its last checkpoint", file=sys.stderr)
        config = self.run.read_config()
        self.run.save_config({**config, "run": settings, "inputs": {**(config.get("inputs") or {}), **inputs}})
        self.settings = settings

    @staticmethod
    def _extends(key: tuple[str, ...], old: Any, new: Any) -> bool:
        """Whether the change is a budget raised (``BUDGETS``): the run continues rather than differs."""
        return key in BUDGETS and isinstance(old, int) and isinstance(new, int) and new > old

    @staticmethod
    def _recorded(path: Path) -> dict | None:
        """The directory's ``config.json`` (None: a new run); refuses a file, a corrupt record or a directory
        holding something other than a run."""
        if not path.exists():
            return None
        if not path.is_dir():
            raise RunMismatchError(f"{path} is a file, not a run directory: choose another --out")
        file = path / RunDir.CONFIG
        if not file.exists():
            others = sorted(p.name for p in path.iterdir() if p.name not in PRELUDE_FILES)
            if others:
                shown = ", ".join(others[:3]) + (", ..." if len(others) > 3 else "")
                raise RunMismatchError(f"{path} is not empty ({shown}) and holds no run ({RunDir.CONFIG}): choose an "
                                       "empty or new --out")
            return None
        try:
            config = json.loads(file.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as err:
            raise RunMismatchError(f"{file} is not valid JSON ({err}); delete {path} to start over, or choose "
                                   "another --out") from None
        if not isinstance(config, dict) or not isinstance(config.get("run"), dict):
            raise RunMismatchError(f"{file} records no run of a recipe: choose another --out")
        return config

    @property
    def finished(self) -> bool:
        """Whether the run evaluated before (its ``evaluate`` stage is done): nothing is left to do."""
        return self.run.stage_done("evaluate")

    def finished_evaluation(self) -> dict:
        """The evaluation a finished run recorded, said in one line on stderr (nothing is run or rewritten)."""
        evaluation = self.run.read_metrics().get("evaluation", {})
        print(f"{self.run.path}: finished before; nothing to do (its evaluation is in {RunDir.METRICS}; a larger "
              "--epochs extends it)", file=sys.stderr)
        return evaluation

    def stage(self, name: str, compute: Callable[[], T], load: Callable[[], T] | None = None, **info: Any) -> T:
        """``load()`` if stage ``name`` finished before (and ``load`` is given), else ``compute()``, marked done."""
        if load is not None and self.run.stage_done(name):
            return load()
        result = compute()
        self.run.mark_stage_done(name, **info)
        return result

    def close(self) -> None:
        """Releases the run's lock (a runner never closed keeps it until its process ends)."""
        if self.lock is not None and _lock_holder(self.lock) == _me():
            self.lock.unlink(missing_ok=True)
        self.lock = None

    def __enter__(self) -> "StageRunner":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _check_inputs(path: Path, recorded: Mapping[str, Mapping], inputs: Mapping[str, Mapping]) -> None:
    """Refuses an input that differs from what the run recorded when it started (one a record lacks is added)."""
    for name, record in inputs.items():
        old = recorded.get(name)
        if old is None or dict(old) == dict(record):
            continue
        changed = "; ".join(f"{key} {old.get(key)!r} -> {record.get(key)!r}" for key in sorted(set(old) | set(record))
                            if old.get(key) != record.get(key))
        raise RunMismatchError(f"{record.get('path', name)} is not the {name} the run in {path} started from "
                               f"({changed}): restore it, or choose another --out (--force-new starts over)")


def _me() -> dict[str, Any]:
    return {"pid": os.getpid(), "host": socket.gethostname()}


def _lock_holder(file: Path) -> dict | None:
    try:
        holder = json.loads(file.read_text())
    except (OSError, json.JSONDecodeError, UnicodeDecodeError):
        return None
    return holder if isinstance(holder, dict) else None


def _alive(holder: dict) -> bool:
    """Whether the process of a lock runs: this process is not another holder, and on another host it is
    presumed alive (its pid cannot be checked from here)."""
    if holder.get("host") != socket.gethostname():
        return True
    pid = holder.get("pid")
    if not isinstance(pid, int) or pid == os.getpid():
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def lock_holder(path: str | os.PathLike) -> dict | None:
    """The pid and host of the live process holding run directory ``path``'s lock; None when no process holds
    it or its holder has died. An unreadable lock (being written) counts as held, as :func:`_acquire_lock` has it."""
    file = Path(path) / LOCK_FILE
    if not file.exists():
        return None
    holder = _lock_holder(file)
    if holder is None:
        return {"pid": None, "host": None}
    return holder if _alive(holder) else None


def _acquire_lock(path: Path) -> Path:
    """Creates ``path/run.lock`` (pid and host) atomically; takes over a lock of a dead process on this host."""
    path.mkdir(parents=True, exist_ok=True)
    file = path / LOCK_FILE
    for _ in range(3):
        try:
            fd = os.open(file, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            holder = _lock_holder(file)  # None: unreadable (being written, or damaged): held, to be safe
            if holder is None or _alive(holder):
                who = f"pid {holder.get('pid')} on {holder.get('host')}" if holder else "another process"
                raise RunLockedError(f"{path} is in use by {who} ({file}): wait for it to end, or choose another "
                                     f"--out (if that process is gone, delete {file})") from None
            file.unlink(missing_ok=True)  # stale: its process died
            continue
        with os.fdopen(fd, "w") as f:
            json.dump(_me(), f)
        return file
    raise RunLockedError(f"{path}: could not take its lock {file}; another process keeps taking it")
