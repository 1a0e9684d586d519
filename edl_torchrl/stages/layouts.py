"""The skill-layout contract between Discover and Learn, and the registry of discovery methods.

A *skill layout* is what a Discover stage hands to Learn: K goals (EDL's centroids), the K skill vectors the
policy is conditioned on, which skills are in use, and what the goal rewards read. The VQ-VAE
(:class:`~edl_torchrl.stages.discovery.DiscoverArtifact`), a fixed table of goals
(:class:`~edl_torchrl.stages.discovery.FixedCentroids`), goals moved onto explored states
(:class:`~edl_torchrl.stages.discovery.MovedGoals`) and k-means (:class:`~edl_torchrl.stages.kmeans.KMeansLayout`)
all implement :class:`SkillLayout`.

A new discovery model is one file with a layout class and a :class:`DiscoveryMethod` (its ``fit`` and
``load``), plus one line in :data:`DISCOVERY_METHODS`. The recipes' ``--discover`` flag, its help and ``load_skills`` all read the registry.
"""
from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable

import torch
from torch import Tensor, nn

__all__ = ["DISCOVERY_METHODS", "DiscoveryMethod", "SkillLayout", "discovery_method"]


@runtime_checkable
class SkillLayout(Protocol):
    """K skills' goals and vectors, as the Learn stage, the evaluation and the figures read them."""

    @property
    def num_codes(self) -> int:
        """K, the number of skills."""

    @property
    def code_size(self) -> int:
        """Width of a skill vector."""

    @property
    def code_usage(self) -> list[int]:
        """Explored states per skill (0: a dead skill, never sampled when only the skills in use train)."""

    @property
    def used_codes(self) -> list[int]:
        """Skills with at least one explored state."""

    @property
    def dead_codes(self) -> list[int]:
        """Skills with none."""

    @property
    def reward_model(self) -> Tensor | nn.Module:
        """What EDL's goal rewards read: a ``[K, state_dim]`` goal table, or a model that has ``centroids()``."""

    def centroids(self) -> Tensor:
        """The goals ``[K, state_dim]``."""

    def codebook(self) -> Tensor:
        """The skill vectors ``[K, code_size]`` the policy is conditioned on."""

    def skill_probs(self, only_used: bool = True) -> Tensor:
        """The prior p(z) over the K skills."""

    def skill_prior(self, seed: int | None = None, only_used: bool = True,
                    device: torch.device | str | None = None) -> Any:
        """The :class:`~edl_torchrl.transforms.SkillPrior` transform that samples a skill per episode."""

    def summary(self) -> dict[str, Any]:
        """A JSON-friendly record for ``metrics.json``."""


@dataclasses.dataclass(frozen=True)
class DiscoveryMethod:
    """A discovery model as the recipes run it.

    ``fit(states, config, *, run_dir, device, seed, maze, progress)`` fits (or, finished in ``run_dir``, loads)
    a layout from the explored states with :class:`~edl_torchrl.stages.discovery.DiscoverConfig`'s
    ``codebook_size`` skills; ``load(run_dir, device)`` reads what ``fit`` saved there."""

    fit: Callable[..., SkillLayout]
    load: Callable[[str | os.PathLike, torch.device | str], SkillLayout]
    help: str


#: Discovery methods by ``--discover`` name: "module:attribute" of each method's :class:`DiscoveryMethod`
#: (imported on first use, so that reading the names stays cheap).
DISCOVERY_METHODS: dict[str, str] = {
    "vqvae": "edl_torchrl.stages.discovery:VQVAE_METHOD",
    "kmeans": "edl_torchrl.stages.kmeans:KMEANS_METHOD",
}


def discovery_method(name: str) -> DiscoveryMethod:
    """The registered method ``name`` (a ``ValueError`` naming the known ones otherwise)."""
    import importlib

    if name not in DISCOVERY_METHODS:
        raise ValueError(f"unknown discovery method {name!r}; known: {', '.join(DISCOVERY_METHODS)}")
    module, attribute = DISCOVERY_METHODS[name].split(":")
    return getattr(importlib.import_module(module), attribute)
