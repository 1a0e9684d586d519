"""Run directories, JSON artifacts, loggers and seeding.

A run directory holds everything one run produces: ``config.json``, ``metrics.json`` (final values and
per-epoch lists), ``stages.json`` (which pipeline stages finished, for resume), checkpoints, figures and
the TorchRL logger's files. Every JSON write is atomic (temporary file + ``os.replace``), so an
interrupted run never leaves a half-written file behind.
"""
from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import random
import tempfile
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

__all__ = ["CorruptFileError", "Interrupted", "LOGGER_BACKENDS", "RefusedError", "RunDir", "make_logger", "log_scalars", "read_json", "seed_everything", "seeded",
           "to_jsonable", "write_json_atomic"]

LOGGER_BACKENDS = ("csv", "tensorboard", "wandb", "mlflow", "none")


def to_jsonable(value: Any, strict: bool = True) -> Any:
    """Converts tensors, numpy values, dataclasses, paths and devices into JSON-serialisable values.

    Non-finite floats become ``None`` (JSON has no NaN/inf). Other objects raise ``TypeError`` when
    ``strict``, else become a string (classes and functions by their qualified name, e.g. a loss class
    stored in a config).
    """
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return to_jsonable({f.name: getattr(value, f.name) for f in dataclasses.fields(value)}, strict)
    if isinstance(value, Mapping):
        return {str(k): to_jsonable(v, strict) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v, strict) for v in value]
    if isinstance(value, torch.Tensor):
        return to_jsonable(value.detach().cpu().tolist())
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist())
    if isinstance(value, np.generic):
        return to_jsonable(value.item())
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if value is None or isinstance(value, (bool, int, str)):
        return value
    if isinstance(value, (Path, torch.device, torch.dtype)):
        return str(value)
    if not strict:
        if hasattr(value, "__qualname__"):
            return f"{getattr(value, '__module__', '')}.{value.__qualname__}".lstrip(".")
        return repr(value)
    raise TypeError(f"cannot store a value of type {type(value).__name__} in JSON: {value!r}")


def write_json_atomic(path: str | os.PathLike, data: Any, strict: bool = True) -> Path:
    """Writes ``data`` as JSON to ``path`` through a temporary file in the same folder and ``os.replace``
    (``strict``: see :func:`to_jsonable`)."""
    def write(tmp: str) -> None:
        with open(tmp, "w") as f:
            json.dump(to_jsonable(data, strict), f, indent=2)
            f.write("\n")

    return replace_atomically(path, write)


def replace_atomically(path: str | os.PathLike, write) -> Path:
    """Calls ``write(tmp_path)`` on a temporary file beside ``path``, then ``os.replace``s it onto ``path``:
    readers see the old file or the new one, never a partial write (the temporary file is removed on error)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


class RefusedError(ValueError):
    """Bad input refused before any work (a setting, an input file or run, a run directory): the message is one
    line naming what is wrong and how to go on, which the recipes print alone, without a traceback."""


class CorruptFileError(RefusedError):
    """A run file that cannot be read; the message names it and says how to recover."""


class Interrupted(KeyboardInterrupt):
    """Ctrl-C inside a stage, saying where it stopped (``str(err)``: e.g. "at epoch 7/50"), so that the recipe
    can tell the user in one line; a ``KeyboardInterrupt`` for everything that catches those."""


def read_json(path: Path) -> dict:
    """The JSON object in ``path`` (``{}`` when missing); a corrupt file raises ``CorruptFileError`` naming it."""
    if not path.exists():
        return {}
    try:
        with open(path) as f:
            data = json.load(f)
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise CorruptFileError(f"{path} is not valid JSON ({err}); delete it (or its run directory) to start over, "
                               "or use another --out") from None
    if not isinstance(data, dict):
        raise CorruptFileError(f"{path} should hold a JSON object; delete it to start over, or use another --out")
    return data


def _merge(into: dict, new: Mapping) -> dict:
    """Recursive dict merge: nested dicts merge key by key, everything else is replaced."""
    for key, value in new.items():
        if isinstance(value, Mapping) and isinstance(into.get(key), dict):
            _merge(into[key], value)
        else:
            into[key] = to_jsonable(value)
    return into


class RunDir:
    """A run's output directory (created on construction).

    Args:
        path: the directory; parents are created as needed.

    Example:
        >>> run = RunDir("runs/reverse_mi_square_s0")
        >>> run.save_config(cfg)
        >>> run.append_epoch_metrics({"cell_coverage": 0.31, "eval_return": 110.2})
        >>> run.update_metrics({"final": {"cell_coverage": 0.31}})
        >>> run.mark_stage_done("learn", epochs=50); run.stage_done("learn")
        True
    """

    CONFIG = "config.json"
    METRICS = "metrics.json"
    STAGES = "stages.json"

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.path.mkdir(parents=True, exist_ok=True)

    def __truediv__(self, name: str | os.PathLike) -> Path:
        return self.path / name

    def __fspath__(self) -> str:
        return os.fspath(self.path)

    def __repr__(self) -> str:
        return f"RunDir({str(self.path)!r})"

    def subdir(self, name: str) -> Path:
        """Returns ``path / name``, created if missing (e.g. ``"checkpoints"``, ``"figures"``)."""
        sub = self.path / name
        sub.mkdir(parents=True, exist_ok=True)
        return sub

    # config ------------------------------------------------------------------------------------------
    def save_config(self, config: Any) -> Path:
        """Writes a dataclass or a mapping to ``config.json`` (values JSON cannot hold, e.g. a loss class,
        are stored by name)."""
        if not (isinstance(config, Mapping) or (dataclasses.is_dataclass(config) and not isinstance(config, type))):
            raise TypeError(f"save_config expects a dataclass instance or a mapping, got {type(config).__name__}")
        return write_json_atomic(self.path / self.CONFIG, config, strict=False)

    def read_config(self) -> dict:
        """The stored config as a dict (``{}`` when none was saved)."""
        return read_json(self.path / self.CONFIG)

    # metrics -----------------------------------------------------------------------------------------
    def read_metrics(self) -> dict:
        """The content of ``metrics.json`` (``{}`` when missing)."""
        return read_json(self.path / self.METRICS)

    def update_metrics(self, metrics: Mapping[str, Any]) -> dict:
        """Merges ``metrics`` into ``metrics.json`` (nested dicts merge, other values are replaced)."""
        merged = _merge(self.read_metrics(), metrics)
        write_json_atomic(self.path / self.METRICS, merged)
        return merged

    def append_epoch_metrics(self, metrics: Mapping[str, Any], key: str = "per_epoch") -> dict:
        """Appends one value per name to the lists under ``metrics.json[key]`` (per-epoch curves)."""
        current = self.read_metrics()
        per_epoch = current.setdefault(key, {})
        for name, value in metrics.items():
            per_epoch.setdefault(name, []).append(to_jsonable(value))
        write_json_atomic(self.path / self.METRICS, current)
        return current

    # stages (resume) ---------------------------------------------------------------------------------
    def mark_stage_done(self, name: str, **info: Any) -> None:
        """Records that stage ``name`` finished (with optional info, e.g. the artifact path)."""
        stages = read_json(self.path / self.STAGES)
        stages[name] = {"done": True, "finished_at": time.strftime("%Y-%m-%dT%H:%M:%S"), **to_jsonable(info)}
        write_json_atomic(self.path / self.STAGES, stages)

    def stage_done(self, name: str) -> bool:
        """Whether stage ``name`` was marked done in this directory."""
        return bool(read_json(self.path / self.STAGES).get(name, {}).get("done", False))

    def reopen_stages(self, *names: str) -> None:
        """Marks stages ``names`` as not done (they run again, e.g. after a budget was extended)."""
        stages = read_json(self.path / self.STAGES)
        if any(name in stages for name in names):
            write_json_atomic(self.path / self.STAGES, {k: v for k, v in stages.items() if k not in names})

    def stage_info(self, name: str) -> dict | None:
        """The info stored by :meth:`mark_stage_done`, or ``None`` when the stage is not done."""
        return read_json(self.path / self.STAGES).get(name)


def make_logger(run_dir: RunDir | str | os.PathLike, backend: str = "csv", name: str = "logs", **kwargs: Any):
    """A TorchRL logger writing into ``run_dir/name``.

    Args:
        run_dir: the run directory (``RunDir`` or a path).
        backend: ``"csv"`` (default, no dependency), ``"tensorboard"`` (needs the ``tensorboard`` package),
            ``"wandb"``, ``"mlflow"``, or ``"none"`` (returns ``None``).
        name: the experiment name, i.e. the sub-folder of ``run_dir``; the CSV backend writes
            ``run_dir/name/scalars/<tag>.csv`` with rows ``step,value`` (tags ``train/x`` become sub-folders).
        **kwargs: passed to :func:`torchrl.record.loggers.get_logger`.

    Convention: tags ``train/...``, ``eval/...``, ``time/...``, with collected env steps as the step
    (see :func:`log_scalars`). The CSV logger appends, so a resumed run continues the same files.
    """
    from torchrl.record.loggers import get_logger

    if backend not in LOGGER_BACKENDS:
        raise ValueError(f"unknown logger backend {backend!r}; choose one of {', '.join(LOGGER_BACKENDS)}")
    if backend == "none":
        return None
    log_dir = os.fspath(run_dir)
    Path(log_dir).mkdir(parents=True, exist_ok=True)
    try:
        return get_logger(backend, logger_name=log_dir, experiment_name=name, **kwargs)
    except ImportError as err:
        raise ImportError(
            f"logger backend {backend!r} needs a package that is not installed ({err}); "
            f"install it or use backend='csv' (no dependency)"
        ) from err


def log_scalars(logger, scalars: Mapping[str, Any], step: int, prefix: str = "") -> None:
    """Logs every finite scalar of ``scalars`` as ``prefix + name`` at ``step``; a ``None`` logger is a no-op.

    Tensors with one element and Python numbers are logged; lists, ``None`` and non-finite values are skipped.
    """
    if logger is None:
        return
    for name, value in scalars.items():
        if isinstance(value, torch.Tensor):
            if value.numel() != 1:
                continue
            value = value.item()
        if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
            continue
        value = float(value)
        if math.isfinite(value):
            logger.log_scalar(prefix + name, value, step=step)


@contextlib.contextmanager
def denormals_flushed(enabled: bool = True):
    """Run a block with the CPU's denormal floats treated as zero (``torch.set_flush_denormal``), then off again.

    Why: a parameter whose gradient stays exactly zero (a dead ReLU unit, say) has an Adam first moment that
    decays by beta1 per step into the denormal range (below ~1e-38 in float32), where x86 CPUs compute tens
    of times slower; after a few thousand updates a sizeable share of the optimiser state is denormal and
    every step pays for it. Flushing changes only values that small. It acts on the calling thread (the
    library trains on one CPU thread) and leaves CUDA alone; afterwards flushing is off, torch's default.
    ``enabled=False`` runs the block unchanged.
    """
    if not enabled:
        yield
        return
    torch.set_flush_denormal(True)
    try:
        yield
    finally:
        torch.set_flush_denormal(False)


@contextlib.contextmanager
def seeded(seed: int, device: str | torch.device = "cpu"):
    """Run a block with torch's global RNG seeded by ``seed`` (e.g. network initialisation), restoring the
    caller's RNG state afterwards: library code seeds what it needs without touching the global state."""
    device = torch.device(device)
    with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
        torch.manual_seed(seed)
        yield


def seed_everything(seed: int, device: str | torch.device = "cpu") -> torch.Generator:
    """Seeds Python's, numpy's and torch's global RNGs (CUDA included) and returns a fresh generator.

    The returned ``torch.Generator`` (on ``device``, seeded with ``seed``) is what components that take an
    explicit ``generator=`` should receive, so that their randomness does not depend on global RNG use.
    """
    if not isinstance(seed, int) or isinstance(seed, bool):
        raise TypeError(f"seed must be an int, got {type(seed).__name__}")
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)
    return torch.Generator(device=device).manual_seed(seed)
