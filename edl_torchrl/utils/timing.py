"""A per-section wall-clock timer for the stages' seconds-per-epoch breakdowns.

Unlike ``torchrl._utils.timeit`` its totals belong to one instance, not to a global registry, so two
runs in one process do not mix.
"""
from __future__ import annotations

import time
from collections import defaultdict
from contextlib import contextmanager
from typing import Iterator

import torch

__all__ = ["SectionTimer"]


class SectionTimer:
    """Accumulates wall-clock seconds (and call counts) per named section.

    Args:
        sync_cuda: run ``torch.cuda.synchronize`` at each section's start and end, so that asynchronous GPU
            work is charged to the right section (a host sync per section: for profiling, not for runs).

    Example:
        >>> timer = SectionTimer()
        >>> with timer("collect"):
        ...     batch = next(iterator)
        >>> timer.todict(prefix="time/")   # {'time/collect': 0.12}
    """

    def __init__(self, sync_cuda: bool = False):
        self._sync = bool(sync_cuda) and torch.cuda.is_available()
        self.totals: dict[str, float] = defaultdict(float)
        self.counts: dict[str, int] = defaultdict(int)

    @contextmanager
    def __call__(self, name: str) -> Iterator[None]:
        if self._sync:
            torch.cuda.synchronize()
        start = time.perf_counter()
        try:
            yield
        finally:
            if self._sync:
                torch.cuda.synchronize()
            self.totals[name] += time.perf_counter() - start
            self.counts[name] += 1

    def add(self, name: str, seconds: float) -> None:
        """Adds ``seconds`` to section ``name`` (for time measured elsewhere)."""
        self.totals[name] += seconds
        self.counts[name] += 1

    @property
    def total(self) -> float:
        """Sum over all sections (sections should not nest, or this double counts)."""
        return sum(self.totals.values())

    def todict(self, prefix: str = "") -> dict[str, float]:
        """Seconds per section, keys prefixed (e.g. ``"time/"``)."""
        return {prefix + name: seconds for name, seconds in self.totals.items()}

    def reset(self) -> dict[str, float]:
        """Returns the totals and starts over (e.g. once per epoch)."""
        out = dict(self.totals)
        self.totals.clear()
        self.counts.clear()
        return out

    def summary(self) -> str:
        """``'collect 1.20s (40%) | update 1.80s (60%)'``."""
        total = self.total or 1.0
        return " | ".join(f"{k} {v:.2f}s ({100 * v / total:.0f}%)" for k, v in self.totals.items())


class UpdateStats:
    """Sums of per-update statistics (tensors, kept on their device) and their means at the epoch's end.

    ``add(stats, updates=1)`` adds each value (detached) and counts ``updates`` (0 for a step whose statistics
    belong to the next counted update); ``pop()`` returns ``{name: sum / updates}`` plus ``"updates"`` and
    starts over: one host sync per epoch, none per update.
    """

    def __init__(self) -> None:
        self.sums: dict[str, torch.Tensor] = {}
        self.updates = 0

    def add(self, stats: dict[str, torch.Tensor], updates: int = 1) -> None:
        for name, value in stats.items():
            value = value.detach()
            self.sums[name] = self.sums[name] + value if name in self.sums else value
        self.updates += updates

    def pop(self) -> dict[str, float]:
        count = max(self.updates, 1)
        means: dict[str, float] = {name: float(value) / count for name, value in self.sums.items()}
        means["updates"] = self.updates
        self.sums, self.updates = {}, 0
        return means
