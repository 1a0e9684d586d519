"""Build specs: how a network was built, stored with its weights so a loader rebuilds it exactly.

The builders (``make_beta_actor``, ``make_value_critic``) and the reward models (``SkillDiscriminator``,
``GaussianSkillModel``) attach ``module.build_spec = {"builder": name, "kwargs": {...}}``;
:class:`~edl_torchrl.stages.LearnResult` saves it and ``build_from_spec`` calls the builder again.
"""
from __future__ import annotations

from collections.abc import Callable
from typing import Any

from torch import nn

__all__ = ["build_from_spec", "build_spec", "record_spec", "register_builder"]

_BUILDERS: dict[str, Callable[..., nn.Module]] = {}


def register_builder(name: str, builder: Callable[..., nn.Module]) -> None:
    """Make ``builder`` rebuildable by name (user networks can register theirs too)."""
    _BUILDERS[name] = builder


def record_spec(module: nn.Module, builder: str, **kwargs: Any) -> nn.Module:
    """Attach ``{"builder": builder, "kwargs": kwargs}`` (tuples stored as lists) to ``module``; returns it."""
    module.build_spec = {"builder": builder,
                         "kwargs": {k: list(v) if isinstance(v, tuple) else v for k, v in kwargs.items()}}
    return module


def build_spec(module: nn.Module | None) -> dict | None:
    return getattr(module, "build_spec", None) if module is not None else None


def build_from_spec(spec: dict | None, name: str = "module", source: Any = "the file", device=None) -> nn.Module:
    """Rebuild a module from its spec; a clear error when the spec or its builder is unknown."""
    if not spec:
        raise ValueError(f"{source} stores no build spec for its {name}: build the {name} yourself and pass it in")
    builder = _BUILDERS.get(spec.get("builder"))
    if builder is None:
        raise ValueError(f"{source}: the {name} was built by {spec.get('builder')!r}, which is not registered "
                         f"(edl_torchrl.modules.register_builder); known: {sorted(_BUILDERS)}")
    kwargs = dict(spec.get("kwargs", {}))
    if device is not None:
        kwargs["device"] = device
    return builder(**kwargs)
