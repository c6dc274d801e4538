"""Sample statistics shared by the commands, benchmarks, the simulator and the runtime."""

from __future__ import annotations

import math
from array import array

import numpy as np


def percentiles(samples, qs=(50, 99)) -> dict[str, float]:
    """``{"p50": ..., "p99": ...}`` of a sample array."""
    a = np.asarray(samples, dtype=float)
    return {f"p{q:g}": float(np.percentile(a, q)) for q in qs}


def percentile(samples, q: float) -> float:
    """The ``q``-th percentile of the finite samples; NaN when there are none."""
    a = np.asarray(samples, dtype=float)
    a = a[np.isfinite(a)]
    return float(np.percentile(a, q)) if a.size else math.nan


def ms_figures(samples_ns, with_max: bool = False) -> dict[str, float]:
    """``p50`` / ``p99`` (and ``max``) [ms] of durations in ns; NaN when there are none."""
    a = np.asarray(samples_ns, dtype=float) * 1e-6
    if a.size == 0:
        return dict.fromkeys(("p50", "p99", "max") if with_max else ("p50", "p99"), float("nan"))
    fig = percentiles(a, (50, 99))
    if with_max:
        fig["max"] = float(a.max())
    return fig


#: Default capacity of an :class:`Int64Ring`: 2**20 samples, 8 MB; 70 min of a 250 Hz loop.
RING_CAPACITY = 1 << 20


class Int64Ring:
    """The newest ``capacity`` int64 samples of a per-tick series (times, durations [ns]), in a
    buffer allocated and written once at construction: appending never allocates, so a long
    run's memory stays what it was after the first tick (a Python list of ints grows by 36
    bytes a sample). ``len()``, iteration and ``numpy.asarray()`` give the kept samples, oldest
    first; :attr:`total` counts every sample appended."""

    __slots__ = ("_a", "_i", "total", "capacity")

    def __init__(self, capacity: int = RING_CAPACITY):
        if isinstance(capacity, bool) or not isinstance(capacity, int) or capacity < 1:
            raise ValueError(f"Int64Ring capacity must be an integer >= 1, got {capacity!r}")
        self.capacity = capacity
        # the repetition writes every page now: the resident memory does not grow later; an
        # array's item assignment costs a third of a numpy scalar's on the tick's path
        self._a = array("q", [0]) * capacity
        self._i = 0
        self.total = 0

    def append(self, v: int) -> None:
        i = self._i
        self._a[i] = v
        i += 1
        self._i = 0 if i == self.capacity else i
        self.total += 1

    def __len__(self) -> int:
        return min(self.total, self.capacity)

    def values(self) -> np.ndarray:
        """A copy of the kept samples, oldest first."""
        a = np.frombuffer(self._a, dtype=np.int64)
        if self.total <= self.capacity:
            return a[: self.total].copy()
        return np.concatenate((a[self._i:], a[: self._i]))

    def __array__(self, dtype=None, copy=None):
        v = self.values()
        return v if dtype is None else v.astype(dtype)

    def __iter__(self):
        return iter(self.values().tolist())
