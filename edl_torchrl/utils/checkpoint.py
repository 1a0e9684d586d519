"""Atomic checkpoints of state_dicts, generator states and counters (plain ``torch.save``).

``save_checkpoint(path, policy=actor, optim=opt, generator=gen, epoch=3)`` stores, per name, the
``state_dict()`` of objects that have one (modules, optimizers, TorchRL losses, transformed envs), the
state of ``torch.Generator`` objects, and any other value (ints, floats, tensors, dicts) as it is.
``load_checkpoint(path, policy=actor2, optim=opt2, generator=gen2)`` restores the named targets in place
and returns every stored entry. The file is written to a temporary name in the same folder and moved
into place with ``os.replace``, so a crash while saving keeps the previous checkpoint intact.

Plain ``torch.save`` is used rather than ``torchrl.checkpoint.Checkpoint`` because these checkpoints only
hold state_dicts and counters: one file, no adapters, loadable with ``torch.load``.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch

from edl_torchrl.utils.run import CorruptFileError, replace_atomically

__all__ = ["CHECKPOINT_FILE", "CorruptFileError", "save_checkpoint", "load_checkpoint", "read_torch_file"]

#: The file name of every stage's resume checkpoint, inside the stage's own directory.
CHECKPOINT_FILE = "checkpoint.pt"
_FORMAT = "edl_torchrl.checkpoint/1"


def read_torch_file(path: str | os.PathLike, *, what: str, map_location=None, weights_only: bool = True,
                    recover: str | None = None) -> Any:
    """``torch.load(path)`` with errors that name the file, what it should hold and how to recover."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no {what} at {path}")
    try:
        return torch.load(path, map_location=map_location, weights_only=weights_only)
    except Exception as err:  # truncated, corrupt, or not a torch file: say which and what to do
        hint = recover or f"delete {path} to redo what wrote it, or run into a new --out"
        raise CorruptFileError(f"{path} cannot be read as {what} ({type(err).__name__}: "
                               f"{str(err).splitlines()[0][:200]}); {hint}") from None
_GLOBAL_RNG = "__global_torch_rng__"


def _capture(value: Any) -> tuple[str, Any]:
    if isinstance(value, torch.Generator):
        return "generator", value.get_state()
    if hasattr(value, "state_dict") and callable(value.state_dict):
        return "state_dict", value.state_dict()
    return "value", value


def save_checkpoint(path: str | os.PathLike, *, global_rng: bool = True, **state: Any) -> Path:
    """Saves ``state`` atomically to ``path`` (one file).

    Args:
        path: the checkpoint file; parent folders are created.
        global_rng: also store torch's global CPU (and CUDA) RNG states, restored by
            ``load_checkpoint(..., restore_global_rng=True)``.
        **state: name -> module / optimizer / anything with ``state_dict()`` / ``torch.Generator`` / plain value.
    """
    if not state:
        raise ValueError("save_checkpoint needs at least one named entry, e.g. policy=actor, epoch=3")
    if _GLOBAL_RNG in state:
        raise ValueError(f"{_GLOBAL_RNG!r} is a reserved name")
    entries = {name: _capture(value) for name, value in state.items()}
    payload: dict[str, Any] = {"format": _FORMAT, "entries": entries}
    if global_rng:
        rng = {"cpu": torch.get_rng_state()}
        if torch.cuda.is_available() and torch.cuda.is_initialized():
            rng["cuda"] = torch.cuda.get_rng_state_all()
        payload[_GLOBAL_RNG] = rng
    return replace_atomically(path, lambda tmp: torch.save(payload, tmp))


def load_checkpoint(
    path: str | os.PathLike,
    *,
    map_location: str | torch.device | None = "cpu",
    restore_global_rng: bool = False,
    weights_only: bool = True,
    strict: bool = True,
    **targets: Any,
) -> dict[str, Any]:
    """Loads a checkpoint written by :func:`save_checkpoint`, restoring ``targets`` in place.

    Args:
        path: the checkpoint file.
        map_location: passed to ``torch.load`` (default ``"cpu"``; modules' ``load_state_dict`` then copies
            onto their own device).
        restore_global_rng: restore torch's global RNG states saved with the checkpoint.
        weights_only: passed to ``torch.load``; set ``False`` only for checkpoints you trust that hold
            arbitrary Python objects.
        strict: passed to modules' ``load_state_dict``.
        **targets: name -> object to restore (``load_state_dict`` or ``torch.Generator.set_state``).

    Returns:
        name -> stored entry: the state_dict, generator state or plain value, for every saved name.

    Raises:
        KeyError: a target name is not in the checkpoint (the message lists the stored names).
    """
    recover = f"delete {path} to restart this stage from scratch, or run into a new --out"
    payload = read_torch_file(path, what="a checkpoint", map_location=map_location, weights_only=weights_only,
                              recover=recover)
    if not isinstance(payload, dict) or payload.get("format") != _FORMAT:
        raise CorruptFileError(f"{path} is not a checkpoint written by edl_torchrl.utils.save_checkpoint; {recover}")
    entries = payload["entries"]
    missing = [name for name in targets if name not in entries]
    if missing:
        raise CorruptFileError(f"checkpoint {path} has no entries {missing} (stored: {sorted(entries)}): it was "
                               f"written by another kind of run; {recover}")
    for name, target in targets.items():
        kind, stored = entries[name]
        if isinstance(target, torch.Generator):
            if kind != "generator":
                raise TypeError(f"entry {name!r} holds a {kind}, not a generator state")
            target.set_state(stored.cpu())
        elif hasattr(target, "load_state_dict"):
            if kind != "state_dict":
                raise TypeError(f"entry {name!r} holds a {kind}, not a state_dict")
            if isinstance(target, torch.nn.Module):
                target.load_state_dict(stored, strict=strict)
            else:
                target.load_state_dict(stored)
        else:
            raise TypeError(
                f"cannot restore {name!r} into a {type(target).__name__}: targets need load_state_dict() "
                f"or must be torch.Generator objects (read plain values from the returned dict)"
            )
    if restore_global_rng and _GLOBAL_RNG in payload:
        rng = payload[_GLOBAL_RNG]
        torch.set_rng_state(rng["cpu"].cpu())
        if "cuda" in rng and torch.cuda.is_available():
            torch.cuda.set_rng_state_all([s.cpu() for s in rng["cuda"]])
    return {name: stored for name, (kind, stored) in entries.items()}
