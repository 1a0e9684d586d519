"""Every private upstream symbol the library uses, in one place.

Each one is used only where a measured gain needs it (the SMM update compiled into one graph, see
``benchmarks/README.md``), each is looked up behind a check that it exists, so a torch without it still runs
(eagerly, or in more graphs), and ``tests/test_compat.py`` fails loudly, naming the symbol and its user, when
an upgrade of the pinned versions removes one.
"""
from __future__ import annotations

import contextlib
import importlib
from collections.abc import Iterator
from typing import Any

import torch

__all__ = ["PRIVATE_SYMBOLS", "TESTED_VERSIONS", "bound_size", "capture_scalar_outputs", "inductor_options",
           "missing_symbols"]

#: The versions these symbols were checked against (``constraints.txt``).
TESTED_VERSIONS = {"torch": "2.13.0", "torchrl": "0.14.1"}
#: symbol -> where the library uses it and why.
PRIVATE_SYMBOLS = {
    "torch._check": "modules/sac.py: bounds the per-skill routing's data-dependent width, so the compiled SMM "
                    "update is one graph",
    "torch._dynamo.config.capture_scalar_outputs": "stages/smm.py: captures that width as a size inside the graph",
    "torch._inductor.config.fallback_random": "stages/smm.py: the compiled SMM loss draws eager's random numbers",
    "torch._inductor.config.cpp_wrapper": "stages/smm.py: the compiled SMM loss's host code is generated C++",
}


def _lookup(path: str) -> Any:
    """The object at dotted ``path`` under ``torch`` (importing ``torch._inductor.config`` if needed), or None."""
    parts = path.split(".")
    if parts[:3] == ["torch", "_inductor", "config"]:
        try:
            importlib.import_module("torch._inductor.config")  # a private module, imported only here
        except ImportError:
            return None
    value: Any = torch
    for part in parts[1:]:
        value = getattr(value, part, None)
        if value is None:
            return None
    return value


def missing_symbols() -> list[str]:
    """The :data:`PRIVATE_SYMBOLS` this torch lacks."""
    return [path for path in PRIVATE_SYMBOLS if _lookup(path) is None]


def bound_size(condition: bool) -> None:
    """``torch._check(condition)``: a size bound the compiler may rely on (eager: raises when it is false)."""
    check = _lookup("torch._check")
    if check is not None:
        check(condition)
    elif not condition:
        raise RuntimeError("size bound violated")


@contextlib.contextmanager
def capture_scalar_outputs() -> Iterator[bool]:
    """Within the block, dynamo captures ``int(tensor)`` reads as data-dependent sizes instead of splitting the
    graph there; yields whether this torch can (without it, the block runs as it is)."""
    config = _lookup("torch._dynamo.config")
    if config is None or not hasattr(config, "capture_scalar_outputs"):
        yield False
        return
    with config.patch(capture_scalar_outputs=True):
        yield True


def inductor_options(**options: Any) -> dict[str, Any]:
    """Those of ``options`` that this torch's Inductor config knows (the others are dropped, not an error)."""
    config = _lookup("torch._inductor.config")
    return {name: value for name, value in options.items() if config is not None and hasattr(config, name)}
