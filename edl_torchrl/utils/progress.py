"""A dependency-free progress line and a per-section wall-clock timer.

``Progress`` prints ``desc  done/total unit (pct) | rate unit/s | elapsed | ETA | extras`` to stderr,
rewriting one line on a terminal and printing plain lines (less often) when stderr is a file.
``SectionTimer`` accumulates seconds per named section (``with timer("collect"): ...``) for the
s/epoch breakdowns; unlike ``torchrl._utils.timeit`` its totals belong to one instance, not to a global
registry, so two runs in one process do not mix.
"""
from __future__ import annotations

import os
import sys
import time
from collections import defaultdict
from contextlib import contextmanager
from typing import IO, Any, Iterator

import torch

__all__ = ["Progress", "SectionTimer", "format_duration"]


def format_duration(seconds: float) -> str:
    """``75.3 -> '1:15'``, ``3725 -> '1:02:05'``; ``'?'`` for unknown."""
    if seconds is None or seconds != seconds or seconds == float("inf"):
        return "?"
    seconds = int(round(seconds))
    hours, rest = divmod(seconds, 3600)
    minutes, secs = divmod(rest, 60)
    return f"{hours}:{minutes:02d}:{secs:02d}" if hours else f"{minutes}:{secs:02d}"


def _format_count(value: float) -> str:
    for threshold, suffix in ((1e9, "G"), (1e6, "M"), (1e3, "k")):
        if abs(value) >= threshold:
            return f"{value / threshold:.1f}{suffix}"
    return f"{value:.0f}" if float(value).is_integer() else f"{value:.1f}"


class Progress:
    """A tiny progress line (no tqdm).

    Args:
        total: the number of units to do (e.g. env steps of the run).
        unit: what is counted, shown after counts and in the rate (default ``"steps"``).
        desc: a prefix, e.g. the stage name.
        initial: units already done (when resuming); the rate counts only units done in this process.
        disable: print nothing. Also disabled when the environment variable ``EDL_NO_PROGRESS=1``.
        min_interval: seconds between redraws (default 0.25 on a terminal, 10 otherwise).
        stream: where to print (default ``sys.stderr``).

    Example:
        >>> with Progress(total=125_000, desc="learn") as bar:
        ...     for batch in collector:
        ...         bar.update(batch.numel(), ret=f"{ret:.1f}")
    """

    def __init__(
        self,
        total: int | None,
        unit: str = "steps",
        desc: str = "",
        *,
        initial: int = 0,
        disable: bool = False,
        min_interval: float | None = None,
        stream: IO[str] | None = None,
    ):
        if total is not None and total < 0:
            raise ValueError(f"total must be >= 0 or None, got {total}")
        self.total = total
        self.unit = unit
        self.desc = desc
        self.n = initial
        self._initial = initial
        self.stream = stream if stream is not None else sys.stderr
        self.disable = disable or os.environ.get("EDL_NO_PROGRESS", "0") not in ("", "0")
        self._tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.min_interval = min_interval if min_interval is not None else (0.25 if self._tty else 10.0)
        self.extras: dict[str, Any] = {}
        self._start = time.perf_counter()
        self._last_draw = -float("inf")
        self._last_len = 0
        self._closed = False

    @property
    def elapsed(self) -> float:
        """Seconds since construction."""
        return time.perf_counter() - self._start

    @property
    def rate(self) -> float:
        """Units per second done by this process."""
        elapsed = self.elapsed
        return (self.n - self._initial) / elapsed if elapsed > 0 else 0.0

    def update(self, n: int = 1, **extras: Any) -> None:
        """Adds ``n`` done units; ``extras`` (e.g. ``ret=...``) are shown at the end of the line."""
        self.n += n
        self.extras.update(extras)
        now = time.perf_counter()
        if now - self._last_draw >= self.min_interval:
            self._draw()
            self._last_draw = now

    def set_extras(self, **extras: Any) -> None:
        """Replaces the values shown at the end of the line (drawn at the next update)."""
        self.extras.update(extras)

    def line(self) -> str:
        """The current progress text."""
        parts = [self.desc] if self.desc else []
        if self.total:
            pct = 100.0 * self.n / self.total
            parts.append(f"{_format_count(self.n)}/{_format_count(self.total)} {self.unit} ({pct:.0f}%)")
        else:
            parts.append(f"{_format_count(self.n)} {self.unit}")
        rate = self.rate
        fields = [f"{_format_count(rate)} {self.unit}/s", f"{format_duration(self.elapsed)} elapsed"]
        if self.total and rate > 0:
            fields.append(f"ETA {format_duration(max(self.total - self.n, 0) / rate)}")
        fields += [f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in self.extras.items()]
        return "  ".join(parts) + " | " + " | ".join(fields)

    def _draw(self, final: bool = False) -> None:
        if self.disable:
            return
        text = self.line()
        if self._tty:
            pad = " " * max(self._last_len - len(text), 0)
            self.stream.write("\r" + text + pad + ("\n" if final else ""))
            self._last_len = len(text)
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def close(self) -> None:
        """Draws the final line (once)."""
        if not self._closed:
            self._draw(final=True)
            self._closed = True

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


class SectionTimer:
    """Accumulates wall-clock seconds (and call counts) per named section.

    Args:
        device: when a CUDA device is given, ``torch.cuda.synchronize`` runs at each section's start and
            end so that asynchronous GPU work is charged to the right section.

    Example:
        >>> timer = SectionTimer()
        >>> with timer("collect"):
        ...     batch = next(iterator)
        >>> timer.todict(prefix="time/")   # {'time/collect': 0.12}
    """

    def __init__(self, device: str | torch.device | None = None):
        self._sync = device is not None and torch.device(device).type == "cuda"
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
