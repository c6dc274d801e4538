"""A reference sampled on a grid of times at once, and the checks along it as array operations.

The mission checks (``slung check``, and ``slung fly`` before it connects) walk the whole
tracking reference every 20 ms: an hour-long plan is 180 000 samples, and each sample's
equilibrium (the paper's Definition 1, :func:`app.core.feasibility.equilibrium`) done on
3-vectors costs some 100 us of numpy call overhead, several times over. Here the same
arithmetic runs on (N, 3) arrays, **bit for bit**: every operation is the one the per-sample
code does, in the same order (``np.cross`` row-wise is the same products and differences;
``np.vecdot`` is the dot product ``np.linalg.norm`` and ``@`` use; ``** k`` of a Python float,
``math.acos``, ``math.hypot``, ``math.atan2`` and ``math.degrees`` are applied element by element
as Python floats, as the per-sample code does), so every value, every worst case and the time
it is reported at are those of the per-sample checks (``tests/test_check_speed.py`` compares
them on random references and on every mission shipped).

* :func:`sample_grid` -- the five derivatives at every time: a waypoint plan
  (:class:`app.core.reference.WaypointReference`) in arrays, any other reference sample by
  sample; kept per reference and grid (the checks sample the same grid several times).
* :func:`equilibrium_grid` -- :func:`app.core.feasibility.equilibrium` on every row.
* :func:`feasibility_worst` -- the per-condition worst (value, time) of
  :func:`app.core.feasibility.check_feasibility`.
* :func:`peaks` -- the reference's peaks of :func:`sim.scenarios.mission_check.reference_peaks`.

Pure: no I/O, no clock.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass

import numpy as np

from app.core.reference import WaypointReference, _S_COEFFS


@dataclass(frozen=True, eq=False)
class RefGrid:
    """A reference at the times ``t_s`` (N,): position, velocity, acceleration, jerk, snap
    (each (N, 3), world frame z up, as :class:`app.core.reference.RefSample`)."""

    t_s: np.ndarray
    pos: np.ndarray
    vel: np.ndarray
    acc: np.ndarray
    jerk: np.ndarray
    snap: np.ndarray


#: grids already sampled: reference -> {grid key: RefGrid} (dropped with the reference)
_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_CACHE_PER_REF = 8


def sample_grid(reference, times) -> RefGrid:
    """``reference`` sampled at every time of ``times`` (the values ``reference.sample(t)``
    gives, bit for bit). Kept for the reference's lifetime (the last few grids)."""
    ts = np.ascontiguousarray(np.asarray(times, dtype=float).reshape(-1))
    key = (ts.size, ts.tobytes())
    try:
        per = _CACHE.setdefault(reference, {})
    except TypeError:  # not weakly referenceable: no cache
        per = None
    if per is not None and key in per:
        return per[key]
    if type(reference) is WaypointReference:
        f = _waypoints(reference, ts)
    else:
        f = np.array([reference.sample(float(t)).floats() for t in ts], dtype=float).reshape(-1, 15)
    grid = RefGrid(ts, *(np.ascontiguousarray(f[:, k:k + 3]) for k in (0, 3, 6, 9, 12)))
    for a in (grid.t_s, grid.pos, grid.vel, grid.acc, grid.jerk, grid.snap):
        a.setflags(write=False)
    if per is not None:
        if len(per) >= _CACHE_PER_REF:
            per.pop(next(iter(per)))
        per[key] = grid
    return grid


def forget() -> None:
    """Drop every kept grid (an hour of reference on a 20 ms grid is some 20 MB: a flight that
    keeps its mission's reference does not keep the checks' grids too)."""
    _CACHE.clear()


def _waypoints(ref: WaypointReference, ts: np.ndarray) -> np.ndarray:
    """:meth:`WaypointReference.sample` at every time of ``ts`` as (N, 15): the same leg
    (``bisect_right`` on the legs' starts), the same dwell and end rules, the same
    smoothstep polynomial (Horner's rule in the same order) and the same scaling per leg."""
    pts = ref.points_m
    n = ts.size
    out = np.zeros((n, 15))
    legs = ref.leg_times_s
    if not legs:
        out[:, 0:3] = pts[0]
        return out
    starts = np.array([t0 for t0, _ in legs], dtype=float)
    durs = [d for _, d in legs]
    p0 = pts[:-1]
    delta = pts[1:] - pts[:-1]  # the legs' (b - a), as the constructor computes them
    first = ts <= 0.0
    i = np.searchsorted(starts, ts, side="right") - 1
    i = np.where(first, 0, np.maximum(i, 0))
    dur = np.array(durs, dtype=float)[i]
    tau_t = ts - starts[i]
    dwell = ~first & (tau_t >= dur)
    move = ~first & ~dwell
    # the start: at rest at the first point
    out[first, 0:3] = pts[0]
    # dwelling after leg i: at rest at p0 + delta, or at the last point after the last leg
    last = len(legs) - 1
    dw_last = dwell & (i == last)
    dw_mid = dwell & (i != last)
    out[dw_mid, 0:3] = p0[i[dw_mid]] + delta[i[dw_mid]]
    out[dw_last, 0:3] = pts[-1]
    if np.any(move):
        im = i[move]
        d = dur[move]
        tau = tau_t[move] / d
        s = _smoothstep9(tau)
        # s_k / dur ** k with dur ** k a Python float power per leg, as in sample()
        powk = [np.array([x ** k for x in durs], dtype=float)[im] for k in (2, 3, 4)]
        dk = (s[0], s[1] / d, s[2] / powk[0], s[3] / powk[1], s[4] / powk[2])
        a, e = p0[im], delta[im]
        out[move, 0:3] = a + dk[0][:, None] * e
        for k in range(1, 5):
            out[move, 3 * k:3 * k + 3] = dk[k][:, None] * e
    return out


def _smoothstep9(tau: np.ndarray) -> list[np.ndarray]:
    """:func:`app.core.reference.smoothstep9` on an array: Horner's rule per coefficient in the
    same order, (0, ...) at tau <= 0 and (1, 0, ...) at tau >= 1."""
    out = []
    for coeffs in _S_COEFFS:
        y = np.zeros_like(tau)
        for c in coeffs:
            y = y * tau + c
        out.append(y)
    lo, hi = tau <= 0.0, tau >= 1.0
    for k in range(5):
        out[k] = np.where(lo, 0.0, np.where(hi, 1.0 if k == 0 else 0.0, out[k]))
    return out


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot products, each the one ``a[i] @ b[i]`` (and ``np.linalg.norm``) computes."""
    return np.vecdot(a, b)


def _norm(a: np.ndarray) -> np.ndarray:
    return np.sqrt(_dot(a, a))


def _pow(x: np.ndarray, k: int) -> np.ndarray:
    """``x[i] ** k`` as a Python float power (C ``pow``), element by element."""
    return np.array([v ** k for v in x.tolist()], dtype=float)


@dataclass(frozen=True)
class EquilibriumGrid:
    """:class:`app.core.feasibility.Equilibrium`'s scalars on every row."""

    tension_input: np.ndarray   # T* = |g| [m/s^2]
    thrust_n: np.ndarray        # |U_x*| [N]
    tilt_rad: np.ndarray        # angle of r* from vertical
    cable_rate_ratio: np.ndarray


def equilibrium_grid(acc: np.ndarray, jerk: np.ndarray, snap: np.ndarray, system) -> EquilibriumGrid:
    """:func:`app.core.feasibility.equilibrium` on every row of the reference's acceleration,
    jerk and snap (N, 3). A row whose ``|g|`` is 0 raises ZeroDivisionError, as the per-sample
    function does."""
    M, m, d = system.vehicle_mass_kg, system.load_mass_kg, system.cable_length_m
    with np.errstate(all="ignore"):
        g = acc + np.array([0.0, 0.0, system.gravity_m_s2])
        j, s = jerk, snap
        gn = _norm(g)
        if np.any(gn == 0.0):
            raise ZeroDivisionError("float division by zero")
        gc = gn[:, None]
        n = g / gc
        w = np.cross(n, j) / gc
        gn_dot = _dot(n, j)
        n_dot = (j - gn_dot[:, None] * n) / gc
        w_dot = np.cross(n_dot, j) / gc + np.cross(n, s) / gc - np.cross(n, j) * gn_dot[:, None] / _pow(gn, 2)[:, None]
        tau = -np.cross(n, w_dot)
        ux = n * ((M + m) * gn - M * d * _dot(w, w))[:, None] + M * d * (tau - n * _dot(n, tau)[:, None])
        un = _norm(ux)
        r2 = (ux[:, 2] / un).tolist()
        tilt = np.array([math.acos(max(-1.0, min(1.0, z))) if u > 0.0 else math.nan
                         for z, u in zip(r2, un.tolist(), strict=True)], dtype=float)
        ratio = M * d * np.sum(np.cross(g, j) ** 2, axis=1) / ((M + m) * _pow(gn, 5))
    return EquilibriumGrid(gn, un, tilt, ratio)


#: equilibria already computed: grid -> {system: EquilibriumGrid} (dropped with the grid)
_EQ_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def grid_equilibrium(grid: RefGrid, system) -> EquilibriumGrid:
    """:func:`equilibrium_grid` of every row of ``grid``, kept with the grid (the checks ask for
    the same one twice)."""
    per = _EQ_CACHE.setdefault(grid, {})
    try:
        return per[system]
    except (KeyError, TypeError):
        eq = equilibrium_grid(grid.acc, grid.jerk, grid.snap, system)
        try:
            per[system] = eq
        except TypeError:  # an unhashable system: not kept
            pass
        return eq


def _worst(values: np.ndarray, ts: list, high: bool):
    """[value, t] the per-sample ``track`` ends with over ``values`` in order: the first NaN
    once one comes, else the first sample of the maximum (``high``) or minimum; None: empty."""
    if values.size == 0:
        return None
    nan = np.isnan(values)
    if nan.any():
        k = int(np.argmax(nan))
        return [math.nan, ts[k]]
    k = int(np.argmax(values) if high else np.argmin(values))
    return [float(values[k]), ts[k]]


def feasibility_worst(reference, ts: list, system, limits=None, gains=None) -> dict:
    """The per-condition worst ``[value, t]`` of :func:`app.core.feasibility.check_feasibility`
    over the times ``ts`` (a list of floats), by the same rules: every sample for
    bounded_derivatives; the finite ones for vertical_acceleration; those with g + e3.p*'' > 0
    for the equilibrium's conditions and the law's box."""
    grid = sample_grid(reference, ts)
    grav = system.gravity_m_s2
    worst: dict = {}
    finite = np.all(np.isfinite(grid.acc), axis=1) & np.all(np.isfinite(grid.jerk), axis=1) \
        & np.all(np.isfinite(grid.snap), axis=1)

    def put(name, vals, idx, high):
        w = _worst(vals, [ts[k] for k in idx] if len(idx) < len(ts) else ts, high)
        if w is not None:
            worst[name] = w

    all_idx = range(len(ts))
    put("bounded_derivatives", np.where(finite, 0.0, math.inf), all_idx, True)
    fi = np.flatnonzero(finite)
    vert = grav + grid.acc[fi, 2]
    put("vertical_acceleration", vert, fi.tolist() if fi.size < len(ts) else all_idx, False)
    ok = fi[vert > 0.0]
    if ok.size == 0:
        return worst
    idx = ok.tolist() if ok.size < len(ts) else all_idx
    eq = equilibrium_grid(grid.acc[ok], grid.jerk[ok], grid.snap[ok], system) if ok.size < len(ts) \
        else grid_equilibrium(grid, system)
    put("cable_rate", eq.cable_rate_ratio, idx, True)
    if limits is not None:
        put("thrust_min", eq.thrust_n, idx, False)
        put("thrust_max", eq.thrust_n, idx, True)
        put("tilt", np.where(np.isfinite(eq.tilt_rad), eq.tilt_rad, math.pi), idx, True)
        if gains is not None:
            gv = grid.acc[ok] + np.array([0.0, 0.0, grav])
            B = float(gains.u_bound_m_s2)
            with np.errstate(all="ignore"):
                far = gv + B * np.where(gv >= 0.0, 1.0, -1.0)
                near = gv - np.clip(gv, -B, B)
                hi, lo = _norm(far), _norm(near)
            tl = np.array([math.atan2(math.hypot(abs(x) + B, abs(y) + B), z - B)
                           for x, y, z in gv.tolist()], dtype=float)
            mt = system.total_mass_kg
            put("law_thrust_max", mt * hi, idx, True)
            put("law_thrust_min", mt * lo, idx, False)
            put("law_tilt", tl, idx, True)
    return worst


def peaks(reference, ts, system) -> dict:
    """The peaks of :func:`sim.scenarios.mission_check.reference_peaks` at the times ``ts``:
    per quantity the first sample of its largest value (NaN never, ``(-inf, 0.0)`` when no sample
    has a value above -inf), and the mean thrust summed sample by sample."""
    tl = [float(t) for t in ts]
    grid = sample_grid(reference, tl)
    eq = grid_equilibrium(grid, system)
    with np.errstate(all="ignore"):
        vals = {"speed_m_s": _norm(grid.vel), "acc_m_s2": _norm(grid.acc),
                "tilt_deg": np.array([math.degrees(x) for x in eq.tilt_rad.tolist()], dtype=float),
                "tension_n": system.load_mass_kg * eq.tension_input, "thrust_n": eq.thrust_n}
    out, at = {}, {}
    for k, v in vals.items():
        valid = v > -math.inf
        if not valid.any():
            out[k], at[k] = -math.inf, 0.0
            continue
        i = int(np.argmax(np.where(valid, v, -math.inf)))
        out[k], at[k] = float(v[i]), tl[i]
    res = dict(out)
    res.update({f"{k}_at_s": t for k, t in at.items()})
    thrust_sum = float(np.cumsum(eq.thrust_n)[-1]) if eq.thrust_n.size else 0.0
    res["thrust_mean_n"] = thrust_sum / max(len(tl), 1)
    return res
