"""Fit the slung-load law's length and time scales to the mission (preflight).

The bounded law (18) is scaled by a length L and a time tau (:mod:`app.core.double_integrator`):
``u = (L/tau^2) ubar(p/L, v tau/L)`` with ``dV/dt = -W`` exactly for every L, tau > 0, and
|u| <= B = 1.380 L/tau^2 per axis. The feasibility check (:mod:`app.core.feasibility`,
conditions law_thrust_max, law_thrust_min, law_tilt) asks that the reference *plus* the whole
box |u_i| <= B stays inside the vehicle's thrust and tilt limits. Those three conditions
depend on the scales only through B, and each is monotone in B (the box grows with B), so
the set of admissible B along a reference is an interval [0, B_max]:

* the configured scales (L0, tau0) are kept when their bound B0 <= B_max (the tuned,
  stiffest law);
* otherwise the time scale (the small-error stiffness 0.65/tau) is kept and the length
  shrunk to L = B_max tau0^2 / 1.380, down to ``length_min_m``;
* below that, L = ``length_min_m`` and the time scale grows, tau = sqrt(1.380 L / B_max),
  up to ``time_max_s``;
* beyond both, no scaling in the stated range flies the mission: refused, with the reason.

"Pass" means the whole feasibility check with the limits tightened by ``margin``
(thrust_max (1 - margin), thrust_min (1 + margin), tilt_max (1 - margin)); the conditions that
do not depend on the law (Definition 1, the equilibrium's thrust and tilt) must pass at those
tightened limits too, or no scaling can help and the reason says so. The chosen scales are
confirmed by :func:`app.core.feasibility.check_feasibility` itself.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from app.core.double_integrator import u_bound_m_s2
from app.core.feasibility import FeasibilityReport, check_feasibility
from app.core.params import BacksteppingGains, SystemParams, VehicleLimits
from app.core.reference import sample_times
from app.core.reference_grid import sample_grid
from app.core.validation import check_number

#: Default margin on tilt and thrust limits of the fit (fraction of each limit).
DEFAULT_MARGIN = 0.10
#: Smallest length scale the fit may choose [m] (below it the law's linear region, |e| < ~L,
#: is smaller than the mocap-to-vehicle errors it must absorb).
LENGTH_MIN_M = 0.05
#: Largest time scale the fit may choose [s] (small-error natural frequency 0.65/tau >= 0.65 rad/s:
#: the paper's law).
TIME_MAX_S = 1.0


@dataclass(frozen=True)
class LawScale:
    """Outcome of :func:`fit_law_scale`. ``ok``: ``gains`` (the configured ones with the chosen
    ``di_length_m``/``di_time_s``) pass the feasibility check at the tightened limits.
    ``b_max_m_s2``: the largest admissible law bound along the reference (inf when the law
    conditions never bind); ``changed``: the scales differ from the configured ones;
    ``reasons``: why it is refused (empty when ok); ``report``: the confirming check."""

    ok: bool
    gains: BacksteppingGains
    length_m: float
    time_s: float
    bound_m_s2: float
    b_max_m_s2: float
    margin: float
    changed: bool
    reasons: tuple[str, ...]
    report: FeasibilityReport | None

    def describe(self) -> str:
        """One line for the operator (preflight report, ``slung check``, summaries)."""
        how = "fitted to the mission" if self.changed else "as configured"
        head = (f"law scales L {self.length_m:.4g} m, tau {self.time_s:.4g} s ({how}; bound "
                f"{self.bound_m_s2:.3g} m/s^2 per axis, admissible <= {self.b_max_m_s2:.3g} m/s^2 at "
                f"{self.margin * 100:g} % margin on tilt and thrust)")
        return head if self.ok else head + ": REFUSED"

    def as_dict(self) -> dict:
        return {"ok": self.ok, "di_length_m": self.length_m, "di_time_s": self.time_s, "bound_m_s2": self.bound_m_s2,
                "b_max_m_s2": self.b_max_m_s2, "margin": self.margin, "changed": self.changed,
                "reasons": list(self.reasons)}


def tightened_limits(limits: VehicleLimits, margin: float) -> VehicleLimits:
    """``limits`` with ``margin`` taken off each side: thrust_max (1-m), thrust_min (1+m), tilt (1-m)."""
    check_number("margin", margin, lo=0.0, hi=0.5, lo_open=False)
    lo, hi = limits.thrust_min_n * (1.0 + margin), limits.thrust_max_n * (1.0 - margin)
    if not hi > lo:
        raise ValueError(f"margin {margin:g}: the tightened thrust range {lo:g}..{hi:g} N is empty")
    return replace(limits, thrust_min_n=lo, thrust_max_n=hi, tilt_max_rad=limits.tilt_max_rad * (1.0 - margin))


def _g_vectors(reference, t_end_s: float, dt_s: float, gravity_m_s2: float) -> np.ndarray:
    ts = sample_times(reference, t_end_s, dt_s)
    acc = np.array(sample_grid(reference, ts).acc)  # (a copy: the grid is shared)
    acc[:, 2] += gravity_m_s2
    return acc


def law_box_ok(g_vecs: np.ndarray, bound_m_s2: float, total_mass_kg: float, limits: VehicleLimits) -> bool:
    """Conditions law_thrust_max, law_thrust_min and law_tilt of :mod:`app.core.feasibility`
    at every row of ``g_vecs`` (g e3 + p*'', [m/s^2]) for the box |u_i| <= ``bound_m_s2``
    (vectorized :func:`app.core.feasibility.law_box_extremes`)."""
    B = float(bound_m_s2)
    a = np.abs(g_vecs) + B
    hi = total_mass_kg * np.sqrt(np.sum(a * a, axis=1))
    near = g_vecs - np.clip(g_vecs, -B, B)
    lo = total_mass_kg * np.sqrt(np.sum(near * near, axis=1))
    tilt = np.arctan2(np.hypot(a[:, 0], a[:, 1]), g_vecs[:, 2] - B)
    return bool(np.all(hi <= limits.thrust_max_n) and np.all(lo >= limits.thrust_min_n)
                and np.all(tilt <= limits.tilt_max_rad))


def _admissible_bound(G: np.ndarray, B0: float, mt: float, tight: VehicleLimits) -> float:
    """The largest B with :func:`law_box_ok` (bisection to 1e-9 relative; inf when even
    1000 B0 passes, 0 when B = 0 already fails)."""
    if not law_box_ok(G, 0.0, mt, tight):
        return 0.0
    lo_b, hi_b = 0.0, B0
    while law_box_ok(G, hi_b, mt, tight):
        lo_b, hi_b = hi_b, 2.0 * hi_b
        if hi_b > 1000.0 * B0:
            return math.inf
    while hi_b - lo_b > 1e-9 * hi_b:
        mid = 0.5 * (lo_b + hi_b)
        lo_b, hi_b = (mid, hi_b) if law_box_ok(G, mid, mt, tight) else (lo_b, mid)
    return lo_b


def fit_law_scale(reference, system: SystemParams, limits: VehicleLimits, gains: BacksteppingGains,
                  t_end_s: float, dt_s: float = 0.02, margin: float = DEFAULT_MARGIN,
                  length_min_m: float = LENGTH_MIN_M, time_max_s: float = TIME_MAX_S) -> LawScale:
    """Choose (L, tau) for ``reference`` on [0, t_end_s] (module docstring). The configured
    ``gains`` give the largest length L0 and the shortest time tau0 the fit may use."""
    check_number("length_min_m", length_min_m, lo=0.0)
    check_number("time_max_s", time_max_s, lo=0.0)
    tight = tightened_limits(limits, margin)
    L0, tau0 = gains.di_length_m, gains.di_time_s
    unit = u_bound_m_s2(1.0, 1.0, gains.k_di)
    B0 = gains.u_bound_m_s2
    base = check_feasibility(reference, system, tight, t_end_s=t_end_s, dt_s=dt_s)
    rng = (f"L {min(length_min_m, L0):g}..{L0:g} m, tau {tau0:g}..{max(time_max_s, tau0):g} s")
    if not base.ok:
        why = tuple(f"{f.message} [limits with {margin * 100:g} % margin; no law scale can fly it]"
                    for f in base.failures)
        return LawScale(False, gains, L0, tau0, B0, 0.0, margin, False, why, base)
    G = _g_vectors(reference, t_end_s, dt_s, system.gravity_m_s2)
    mt = system.total_mass_kg
    b_max = _admissible_bound(G, B0, mt, tight)
    if b_max >= B0:
        L, tau = L0, tau0
    else:
        L, tau = 0.999 * b_max * tau0 * tau0 / unit, tau0   # 0.1 % inside the admissible bound
        if L < length_min_m:
            L = min(length_min_m, L0)
            t_hi = max(time_max_s, tau0)
            tau = math.sqrt(unit * L / (0.999 * b_max)) if b_max > 0.0 else math.inf
            if not tau <= t_hi and b_max == 0.0:  # the reference alone breaks the law's conditions
                small = replace(gains, di_length_m=float(L), di_time_s=float(t_hi))
                rep = check_feasibility(reference, system, tight, t_end_s=t_end_s, dt_s=dt_s, gains=small)
                why = tuple(f"law scales L {L:.4g} m, tau {t_hi:.4g} s (the smallest bound in {rng}): {f.message} "
                            f"[limits with {margin * 100:g} % margin; no law scale can fly it]" for f in rep.failures)
                return LawScale(False, small, L, t_hi, small.u_bound_m_s2, 0.0, margin, True, why, rep)
            if not tau <= t_hi:
                msg = (f"no law scale in {rng} passes with {margin * 100:g} % margin on tilt and thrust: the law's "
                       f"bound 1.380 L/tau^2 must stay <= {b_max:.4g} m/s^2 along this reference, and the smallest "
                       f"in range is {unit * L / t_hi ** 2:.4g} m/s^2 (slow the mission down)")
                return LawScale(False, gains, L, t_hi, unit * L / t_hi ** 2, b_max, margin, True, (msg,), base)
    fitted = replace(gains, di_length_m=float(L), di_time_s=float(tau))
    rep = check_feasibility(reference, system, tight, t_end_s=t_end_s, dt_s=dt_s, gains=fitted)
    reasons = tuple(f"law scales L {L:.4g} m, tau {tau:.4g} s: {f.message}" for f in rep.failures)
    return LawScale(rep.ok, fitted, float(L), float(tau), fitted.u_bound_m_s2, b_max, margin,
                    (L, tau) != (L0, tau0), reasons, rep)
