"""Running a pipeline's stages in a run directory: each stage once, resumed, never mixed with another run.

``StageRunner(path, settings)`` records ``settings`` (the recipe's identity: every flag that decides its
results) in ``config.json``; a directory that holds a run of other settings is refused with one line
naming the differing fields (``force_new=True`` clears it first). ``runner.stage(name, compute, load)``
runs ``compute()`` and marks the stage done in ``stages.json``, or, when it finished before, returns
``load()``.
"""
from __future__ import annotations

import json
import shutil
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, TypeVar

from edl_torchrl.utils.run import RunDir, to_jsonable

__all__ = ["RunMismatchError", "StageRunner"]

T = TypeVar("T")


class RunMismatchError(ValueError):
    """A run directory holds a run of other settings."""


def _differences(old: Any, new: Any, prefix: str = "") -> list[str]:
    if isinstance(old, dict) and isinstance(new, dict):
        return [d for key in sorted(set(old) | set(new), key=str)
                for d in _differences(old.get(key), new.get(key), f"{prefix}{key}.")]
    return [] if old == new else [f"{prefix.rstrip('.')} {old!r} -> {new!r}"]


class StageRunner:
    """Stages of one run in ``path`` (see the module docstring)."""

    def __init__(self, path: str | Path, settings: Mapping[str, Any], *, force_new: bool = False) -> None:
        path = Path(path)
        settings = to_jsonable(dict(settings))
        recorded = self._recorded(path)
        # a setting absent from an older record and None now (a field added since, off) is the same run
        changes = "; ".join(_differences(recorded, settings)) if recorded is not None else ""
        if changes:
            if not force_new:
                raise RunMismatchError(f"{path} holds a run of other settings ({changes}): pass --force-new to "
                                       "start over there, or choose another --out")
            shutil.rmtree(path)
        self.run = RunDir(path)
        self.run.save_config({**self.run.read_config(), "run": settings})
        self.settings = settings

    @staticmethod
    def _recorded(path: Path) -> dict | None:
        file = path / RunDir.CONFIG
        if not file.exists():
            if path.exists() and path.is_dir() and (path / RunDir.STAGES).exists():
                raise RunMismatchError(f"{path} holds stages but no {RunDir.CONFIG}: delete it or choose another --out")
            return None
        try:
            return json.loads(file.read_text()).get("run")
        except (json.JSONDecodeError, UnicodeDecodeError) as err:
            raise RunMismatchError(f"{file} is not valid JSON ({err}); delete {path} to start over, or choose "
                                   "another --out") from None

    def stage(self, name: str, compute: Callable[[], T], load: Callable[[], T] | None = None, **info: Any) -> T:
        """``load()`` if stage ``name`` finished before (and ``load`` is given), else ``compute()``, marked done."""
        if load is not None and self.run.stage_done(name):
            return load()
        result = compute()
        self.run.mark_stage_done(name, **info)
        return result
