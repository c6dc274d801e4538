"""Feasibility of a load reference (seed Definition 1, corrected) and of the vehicle's limits.

the paper's Definition 1. Along the equilibrium of the closed loop, with g(t) = g e3 + p*'':

    n*  = g/|g|,   w* = n* x p*'''/|g|,   T* = |g|,   tau* = -n* x w*'
    U_x* = n* ((M+m)|g| - M d |w*|^2) + M d Pi(n*) tau*,   r* = U_x*/|U_x*|

and p* is feasible when
  (i)   p*'', p*''', p*'''' are bounded (checked: finite on the grid);
  (ii)  inf_t (g + e3 . p*'') > 0           -> condition "vertical_acceleration";
  (iii) sup_t M d |g x p*'''|^2 / ((M+m) |g|^5) < 1   -> condition "cable_rate" (keeps n* . U_x* > 0);
plus, for a real vehicle,
  (iv)  |U_x*(t)| in [thrust_min_n, thrust_max_n]   -> "thrust_min" / "thrust_max";
  (v)   angle of r*(t) from vertical <= tilt_max_rad -> "tilt";
and, when the law's gains are given, the room the bounded law (18) may use on top of the
reference: each axis of u is bounded by B = 1.380 L/tau^2 (the time/length-scaled law,
:attr:`app.core.params.BacksteppingGains.u_bound_m_s2`), so at the cable's quasi-static
equilibrium n = nd the thrust is (M+m)|g(t) + u| with u in the box [-B, B]^3:
  (vi)  max over the box of (M+m)|g + u| <= thrust_max_n   -> "law_thrust_max";
  (vii) min over the box of (M+m)|g + u| >= thrust_min_n   -> "law_thrust_min";
  (viii) max over the box of the tilt of g + u <= tilt_max_rad -> "law_tilt"
(worst corners; conservative: the three terms of u do not peak together). A scaling whose
bound breaks (viii) would have the flight kernel's tilt limit clip the law, which then loses
its guarantee; the check says so before flight.
The check samples the reference every ``dt_s`` on [0, t_end_s] and reports, per condition, the
worst sample: its time, value and limit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from app.core.params import SystemParams, VehicleLimits
from app.core.reference import sample_times
from app.core.reference_grid import feasibility_worst
from app.core.validation import check_number


class Equilibrium(NamedTuple):
    """Equilibrium x*(t), u*(t) of the paper's Definition 1 at one time (world frame z up)."""

    n_star: np.ndarray          # cable direction
    w_star_rad_s: np.ndarray    # cable angular velocity
    w_star_dot_rad_s2: np.ndarray
    tension_input: float        # T* = |g| [m/s^2]
    tau_star: np.ndarray        # [rad/s^2]
    ux_n: np.ndarray            # U_x* [N]
    thrust_n: float             # |U_x*| [N] (thrust with b = b_hat)
    thrust_dir_world: np.ndarray  # r*
    tilt_rad: float             # angle of r* from vertical
    cable_rate_ratio: float     # M d |g x p*'''|^2 / ((M+m)|g|^5), must stay < 1


def equilibrium(ref_sample, system: SystemParams) -> Equilibrium:
    """x*, u* and U_x* at one reference sample (the paper's Definition 1)."""
    M, m, d = system.vehicle_mass_kg, system.load_mass_kg, system.cable_length_m
    g = np.asarray(ref_sample.acc_m_s2, dtype=float) + np.array([0.0, 0.0, system.gravity_m_s2])
    j = np.asarray(ref_sample.jerk_m_s3, dtype=float)
    s = np.asarray(ref_sample.snap_m_s4, dtype=float)
    gn = float(np.linalg.norm(g))
    n = g / gn
    w = np.cross(n, j) / gn
    gn_dot = float(n @ j)
    n_dot = (j - gn_dot * n) / gn
    w_dot = np.cross(n_dot, j) / gn + np.cross(n, s) / gn - np.cross(n, j) * gn_dot / gn ** 2
    tau = -np.cross(n, w_dot)
    ux = n * ((M + m) * gn - M * d * float(w @ w)) + M * d * (tau - n * float(n @ tau))
    un = float(np.linalg.norm(ux))
    r = ux / un if un > 0.0 else np.full(3, math.nan)
    tilt = math.acos(max(-1.0, min(1.0, float(r[2])))) if un > 0.0 else math.nan
    ratio = M * d * float(np.sum(np.cross(g, j) ** 2)) / ((M + m) * gn ** 5)
    return Equilibrium(n, w, w_dot, gn, tau, ux, un, r, tilt, ratio)


@dataclass(frozen=True)
class FeasibilityFailure:
    """One violated condition: its name, the worst time [s], the value there and the limit."""

    condition: str
    t_s: float
    value: float
    limit: float
    message: str


@dataclass(frozen=True)
class FeasibilityReport:
    """``ok`` is True when no condition fails; ``failures`` lists each failing condition once
    (at its worst time); ``margins`` maps every condition to its worst (value, limit, t_s)."""

    ok: bool
    failures: list[FeasibilityFailure] = field(default_factory=list)
    margins: dict[str, tuple[float, float, float]] = field(default_factory=dict)

    @property
    def message(self) -> str:
        if self.ok:
            return "reference feasible: " + "; ".join(
                f"{k} worst {v:.4g} (limit {lim:.4g}) at t={t:.2f} s" for k, (v, lim, t) in self.margins.items())
        return "reference NOT feasible: " + "; ".join(f.message for f in self.failures)

    def __str__(self) -> str:
        return self.message


def law_box_extremes(g_vec, bound_m_s2: float) -> tuple[float, float, float]:
    """(max |g + u|, min |g + u|, max tilt of g + u [rad]) over the box |u_i| <= bound, for
    g = g e3 + p*'' [m/s^2] (the extremes are at the box's corners or, for the minimum, at
    the point of the box nearest to -g)."""
    g = np.asarray(g_vec, dtype=float)
    B = float(bound_m_s2)
    far = g + B * np.where(g >= 0.0, 1.0, -1.0)
    near = g - np.clip(g, -B, B)
    h = math.hypot(abs(g[0]) + B, abs(g[1]) + B)
    vz = g[2] - B
    tilt = math.atan2(h, vz)
    return float(np.linalg.norm(far)), float(np.linalg.norm(near)), tilt


def check_feasibility(reference, system: SystemParams, limits: VehicleLimits | None = None,
                      t_end_s: float | None = None, dt_s: float = 0.01, gains=None) -> FeasibilityReport:
    """Check Definition 1 (corrected) and the vehicle limits along ``reference`` on [0, t_end_s].

    ``gains`` (:class:`app.core.params.BacksteppingGains`, with ``limits``) adds the law-bound
    conditions (vi)-(viii) of the module docstring.

    ``t_end_s`` defaults to the reference's duration, or one period/20 s when that is infinite.
    """
    if t_end_s is None:
        dur = getattr(reference, "duration_s", math.inf)
        t_end_s = dur if math.isfinite(dur) else float(getattr(reference, "period_s", 20.0))
    check_number("t_end_s", t_end_s, lo=0.0, lo_open=False)
    check_number("dt_s", dt_s, lo=0.0)
    ts = sample_times(reference, t_end_s, dt_s)
    # worst (value, t) per condition, the first sample of each worst (a NaN once one comes):
    # the per-sample walk of Definition 1 on arrays, bit for bit (app.core.reference_grid)
    worst = feasibility_worst(reference, ts, system, limits, gains)

    # name: (limit, passes(value, limit), text); Definition 1 holds with strict inequalities
    rules = {
        "bounded_derivatives": (0.0, lambda v, lim: v <= lim, "2nd-4th derivatives of p* must be finite (Def. 1 i)"),
        "vertical_acceleration": (0.0, lambda v, lim: v > lim,
                                  "g + e3.p*'' must stay > 0 [m/s^2] (Def. 1 ii: the load would have to fall faster than g)"),
        "cable_rate": (1.0, lambda v, lim: v < lim,
                       "the reference's jerk turns the cable faster than the thrust can follow: "
                       "M d |g x jerk|^2 / ((M+m)|g|^5) must stay < 1 (Def. 1 iii, eq. 16: |U_x*| would vanish)"),
    }
    if limits is not None:
        rules["thrust_min"] = (limits.thrust_min_n, lambda v, lim: v >= lim,
                               "equilibrium thrust |U_x*| [N] under the vehicle's minimum")
        rules["thrust_max"] = (limits.thrust_max_n, lambda v, lim: v <= lim,
                               "equilibrium thrust |U_x*| [N] over the vehicle's maximum")
        rules["tilt"] = (limits.tilt_max_rad, lambda v, lim: v <= lim,
                         "tilt of r* from vertical over the vehicle's limit")
        if gains is not None:
            rules["law_thrust_max"] = (limits.thrust_max_n, lambda v, lim: v <= lim,
                                       "thrust (M+m)|g + u| [N] with u at the law's bound 1.380 L/tau^2 "
                                       "over the vehicle's maximum (smaller di_length_m or larger di_time_s)")
            rules["law_thrust_min"] = (limits.thrust_min_n, lambda v, lim: v >= lim,
                                       "thrust (M+m)|g + u| [N] with u at the law's bound under the vehicle's minimum")
            rules["law_tilt"] = (limits.tilt_max_rad, lambda v, lim: v <= lim,
                                 "tilt of g + u with u at the law's bound 1.380 L/tau^2 over the vehicle's "
                                 "limit (smaller di_length_m or larger di_time_s)")
    failures = []
    margins = {}
    for name, (limit, passes, text) in rules.items():
        if name not in worst:
            continue
        value, t = worst[name]
        margins[name] = (value, limit, t)
        if math.isnan(value) or not passes(value, limit):
            shown = (f"{math.degrees(value):.2f} deg, at most {math.degrees(limit):.2f} deg" if name in ("tilt", "law_tilt")
                     else f"value {value:.6g}, limit {limit:.6g}")
            failures.append(FeasibilityFailure(
                name, t, value, limit, f"{name} fails at t={t:.3f} s: {shown} ({text})"))
    return FeasibilityReport(ok=not failures, failures=failures, margins=margins)
