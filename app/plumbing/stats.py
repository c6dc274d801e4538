"""Sample statistics shared by the commands, benchmarks, the simulator and the runtime."""

from __future__ import annotations

import numpy as np


def percentiles(samples, qs=(50, 99)) -> dict[str, float]:
    """``{"p50": ..., "p99": ...}`` of a sample array."""
    a = np.asarray(samples, dtype=float)
    return {f"p{q:g}": float(np.percentile(a, q)) for q in qs}


def ms_figures(samples_ns, with_max: bool = False) -> dict[str, float]:
    """``p50`` / ``p99`` (and ``max``) [ms] of durations in ns; NaN when there are none."""
    a = np.asarray(samples_ns, dtype=float) * 1e-6
    if a.size == 0:
        return dict.fromkeys(("p50", "p99", "max") if with_max else ("p50", "p99"), float("nan"))
    fig = percentiles(a, (50, 99))
    if with_max:
        fig["max"] = float(a.max())
    return fig
