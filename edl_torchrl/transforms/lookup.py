"""Finding this library's transforms inside an env's (possibly nested) transform stack."""
from __future__ import annotations

from typing import TypeVar

from torchrl.envs import Compose, EnvBase, TransformedEnv
from torchrl.envs.transforms import Transform

__all__ = ["find_transforms", "find_skill_prior"]

T = TypeVar("T", bound=Transform)


def find_transforms(source: EnvBase | Transform | None, kind: type[T]) -> list[T]:
    """Every transform of type ``kind`` in ``source`` (a ``TransformedEnv``, a ``Compose`` or a transform),
    in application order; ``[]`` for a plain env or ``None``."""
    if isinstance(source, TransformedEnv):
        source = source.transform
    if isinstance(source, kind):
        return [source]
    if isinstance(source, Compose):
        return [found for t in source.transforms for found in find_transforms(t, kind)]
    return []


def find_skill_prior(source: EnvBase | Transform, who: str = "this") -> "SkillPrior":  # noqa: F821
    """The (first) :class:`~edl_torchrl.transforms.SkillPrior` of ``source``; a ``ValueError`` naming
    ``who`` needs it when there is none."""
    from edl_torchrl.transforms.skill_prior import SkillPrior

    priors = find_transforms(source, SkillPrior)
    if not priors:
        raise ValueError(f"{who} needs a TransformedEnv with a SkillPrior transform (it forces or reads skills)")
    return priors[0]
