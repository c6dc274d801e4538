"""Tracking the thrust model in the slung-load phases (pure, no I/O, no clock): the battery sags.

On the take-off climb the flight code measures k, the force the vehicle makes over what the
configured thrust model says (:mod:`app.core.hover_thrust`), and flies the model scaled by it.
With the load hanging that measurement cannot go on (the cable's pull is in the vertical
balance), and as the battery sags the real k falls: the law's estimator takes the loss up as
a thrust disturbance, b_hat < 0 (the law sends U = |U_x| - b_hat, and the vehicle makes
(k_true / k_flown) U). A sag larger than the estimator's prior bound b_max would then end the
flight as "estimator saturated" although nothing but the battery changed.

So, after a floor start whose take-off check measured k and passed (a hanging start has no
measured k: its b_hat keeps the whole thrust error, the paper's estimate of b), the slow part
of b_hat is moved into k: every update, over the time ``dt`` since the last,

    delta = clip(b_hat dt / tau,  +- rate_max T0 dt)
    b_hat <- b_hat - delta,    k <- k (1 + delta / T0)

T0 the configured total weight (the thrust in a hover). The thrust sent is unchanged by the
move (to first order in delta / U): U grows by delta, and the force-to-thrust map is divided
by a k larger by the same fraction. b_hat then settles near rate * tau for a sag at ``rate``
[N/s] instead of growing without end.

What is *not* moved, so that the estimator-saturation check keeps its meaning:

* a disturbance that drives b_hat near its bound: nothing is moved while |b_hat| is above
  ``gate_frac`` b_max (a thrust step beyond b_max saturates the estimator as before; only a
  drift that the estimator keeps well inside its bound is a sag);
* a fast change: at most ``rate_max_frac_s`` of T0 per second (1 %/s; a flight battery sags
  by some percent over a flight, i.e. hundredths of a percent per second);
* a large one: k stays within ``span_frac`` of the value the take-off check flew (the check's
  own tolerance): beyond it the model is wrong, not sagging, and b_hat takes the rest.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class ThrustTrackingParams:
    tau_s: float = 2.0
    rate_max_frac_s: float = 0.01
    gate_frac: float = 0.8
    span_frac: float = 0.15
    min_interval_s: float = 0.1
    #: the operator is told each time k has moved this much since last told
    tell_frac: float = 0.02


class ThrustTracker:
    """``update(now_s, b_hat_n, b_max_n, k, T0_n) -> None | (delta_n, k_new)`` (module docstring);
    :meth:`start` sets the take-off value k0 and the time the tracking starts."""

    def __init__(self, p: ThrustTrackingParams = ThrustTrackingParams()):
        self.p = p
        self.k0 = math.nan
        self._last_s = math.nan
        self.k_told = math.nan
        self.moved_n = 0.0  # b_hat moved into k in all [N]

    def start(self, now_s: float, k0: float) -> None:
        self.k0 = self.k_told = float(k0)
        self._last_s = float(now_s)

    @property
    def started(self) -> bool:
        return math.isfinite(self._last_s)

    def update(self, now_s: float, b_hat_n: float, b_max_n: float, k: float, T0_n: float):
        if not self.started:
            return None
        dt = now_s - self._last_s
        if not dt >= self.p.min_interval_s:
            return None
        self._last_s = now_s
        dt = min(dt, 1.0)  # a gap in the steps moves no more than a second's worth
        if not (math.isfinite(b_hat_n) and math.isfinite(k) and T0_n > 0.0) or abs(b_hat_n) > self.p.gate_frac * b_max_n:
            return None
        lim = self.p.rate_max_frac_s * T0_n * dt
        delta = max(-lim, min(lim, b_hat_n * dt / self.p.tau_s))
        lo, hi = self.k0 * (1.0 - self.p.span_frac), self.k0 * (1.0 + self.p.span_frac)
        k_new = max(lo, min(hi, k * (1.0 + delta / T0_n)))
        delta = (k_new / k - 1.0) * T0_n  # what the span allowed
        if delta == 0.0:
            return None
        self.moved_n += delta
        return delta, k_new

    def tell(self, k: float) -> str | None:
        """A line for the operator when k moved ``tell_frac`` since the last one."""
        if not (self.started and abs(k / self.k_told - 1.0) >= self.p.tell_frac):
            return None
        before, self.k_told = self.k_told, k
        return (f"thrust model tracked in flight: k {before:.3f} -> {k:.3f} "
                f"({100 * (k / self.k0 - 1):+.1f} % since take-off; the battery sags)")
