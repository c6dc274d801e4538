"""Reference trajectories for the load, C^4, with derivatives up to the 4th.

World frame z up, metres and seconds. Every reference has ``.sample(t_s) -> RefSample`` and
``.duration_s`` (``math.inf`` for periodic or hold references).

* :class:`HoldReference` -- hold at a point.
* :class:`CircleReference` -- horizontal circle (centre, radius, period, phase, direction):
  p*(t) = c + R (cos(wt + phi), s sin(wt + phi), 0), w = 2 pi / period, s = +1 (CCW) or -1.
  The paper's Sec. VII reference is ``CircleReference((0, 0, 0), 1.0, 10.0)``.
* :class:`WaypointReference` -- rest-to-rest legs between points; each leg follows the 9th-order
  polynomial s(tau) = 126 tau^5 - 420 tau^6 + 540 tau^7 - 315 tau^8 + 70 tau^9 (s(0)=0, s(1)=1,
  1st to 4th derivatives zero at both ends), so the trajectory is C^4 at every joint. A leg of
  length L lasts max(s'_max L / v_max, sqrt(s''_max L / a_max)), s'_max = 630/256,
  s''_max = max|s''| ~ 5.7689: it meets both the speed and the acceleration limit exactly.
  ``stop_s`` is a dwell at rest after every leg. Before t = 0 it holds the first point,
  after the end the last one.
"""

from __future__ import annotations

from itertools import pairwise
import bisect
import math
from enum import IntEnum
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from app.core.validation import check_number, check_vector
from app.core.lazy_fields import vector_field

_ZERO3 = np.zeros(3)
_ZERO3.setflags(write=False)


@dataclass(frozen=True, init=False)
class RefSample:
    """Desired load position and its 1st-4th time derivatives, world frame z up, (3,) arrays
    (also as 15 floats: :meth:`floats`)."""

    pos_m: np.ndarray
    vel_m_s: np.ndarray
    acc_m_s2: np.ndarray
    jerk_m_s3: np.ndarray
    snap_m_s4: np.ndarray

    def __init__(self, pos_m, vel_m_s, acc_m_s2, jerk_m_s3, snap_m_s4):
        # the frozen dataclass's generated __init__ sets each field through object.__setattr__,
        # several times slower; one is made every control step
        d = self.__dict__
        d["pos_m"], d["vel_m_s"], d["acc_m_s2"], d["jerk_m_s3"], d["snap_m_s4"] = (
            pos_m, vel_m_s, acc_m_s2, jerk_m_s3, snap_m_s4)

    @staticmethod
    def at_rest(point_m) -> RefSample:
        """A sample at rest at ``point_m`` [m]."""
        return RefSample(_vec3(point_m, "point_m"), _ZERO3, _ZERO3, _ZERO3, _ZERO3)

    @staticmethod
    def from_floats(f15: tuple) -> RefSample:
        """The sample of the 15 Python floats ``f15`` (position, velocity, acceleration, jerk,
        snap, 3 each): each field is made as an array when first read, and :meth:`floats`
        gives ``f15`` itself (a control step reads the floats and only two of the arrays)."""
        s = object.__new__(RefSample)
        s.__dict__["_floats"] = f15
        return s

    def floats(self) -> tuple:
        """The 15 components as Python floats: position [m], velocity [m/s], acceleration
        [m/s^2], jerk [m/s^3], snap [m/s^4]."""
        f = self.__dict__.get("_floats")
        if f is not None:
            return f
        out: list = []
        for v in (self.pos_m, self.vel_m_s, self.acc_m_s2, self.jerk_m_s3, self.snap_m_s4):
            if type(v) is np.ndarray and v.dtype.char == "d" and v.shape == (3,):
                out.extend(v.tolist())
            else:
                if len(v) != 3:
                    raise ValueError(f"reference sample components must have 3 elements, got {len(v)}")
                out.extend((float(v[0]), float(v[1]), float(v[2])))
        return tuple(out)

    def __getattr__(self, name: str):
        # only for names not in the instance's __dict__: a 3-vector field made when first read
        return vector_field(self, name, _REF_FIELDS)


class RefF(IntEnum):
    """Start of each 3-vector in :meth:`RefSample.floats`, named as the field it holds."""

    POS_M = 0       # [m]
    VEL_M_S = 3     # [m/s]
    ACC_M_S2 = 6    # [m/s^2]
    JERK_M_S3 = 9   # [m/s^3]
    SNAP_M_S4 = 12  # [m/s^4]


#: the fields of :class:`RefSample` and where each starts in :meth:`RefSample.floats`
_REF_FIELDS = {k.name.lower(): int(k) for k in RefF}


def _vec3(v, name: str) -> np.ndarray:
    """A read-only copy of the 3-vector ``v`` (:func:`app.core.validation.check_vector`)."""
    a = np.array(check_vector(name, v, 3))
    a.setflags(write=False)
    return a


#: the fewest samples a check takes on one waypoint leg: a leg shorter than this many steps
#: gets this many of its own (its snap, which the tilt and the cable rate need, peaks sharply:
#: walked every 20 ms, the 18 ms leg between two waypoints 10 um apart fell between samples and
#: its 180-deg tilt went unseen; on 16 samples a leg the snap's peak is within 2 %)
LEG_SAMPLES = 16


def sample_times(reference, t_end_s: float, dt_s: float) -> list[float]:
    """The times [s] a check along ``reference`` on [0, t_end_s] samples: every ``dt_s`` and
    ``t_end_s``, or the start alone for a reference that declares itself ``constant`` (its
    sample is the same at every time, so one sample is the whole check: an hour-long hold is
    checked as fast as a second-long one). A reference with legs (``leg_times_s``, a
    waypoint plan) is sampled also :data:`LEG_SAMPLES` + 1 times evenly over each leg shorter
    than :data:`LEG_SAMPLES` steps (scaling the plan's speeds by f and ``dt_s`` by 1 / f
    samples the same points of each leg)."""
    if getattr(reference, "constant", False):
        return [0.0]
    n = int(math.floor(t_end_s / dt_s + 1e-9)) + 1
    ts = [i * dt_s for i in range(n)]
    if ts[-1] < t_end_s:
        ts.append(t_end_s)
    legs = getattr(reference, "leg_times_s", None)
    if legs:
        short = [(t0, d) for t0, d in legs if 0.0 < d < LEG_SAMPLES * dt_s and t0 < t_end_s]
        if short:
            k = np.arange(LEG_SAMPLES + 1) / LEG_SAMPLES
            extra = (np.array([t0 for t0, _ in short])[:, None] + np.array([d for _, d in short])[:, None] * k).ravel()
            extra = extra[extra <= t_end_s]
            ts = np.unique(np.concatenate([np.asarray(ts), extra])).tolist()
    return ts


class Reference(Protocol):
    """What the flight law tracks: a sample at flight time ``t_s`` [s]."""

    def sample(self, t_s: float) -> RefSample: ...


class HoldReference:
    """Hold the load at ``point_m`` [m] (world frame)."""

    duration_s = math.inf
    constant = True  # the same sample at every time (:func:`sample_times`)

    def __init__(self, point_m):
        self.point_m = _vec3(point_m, "point_m")
        self._sample = RefSample.at_rest(self.point_m)

    def sample(self, t_s: float) -> RefSample:
        return self._sample


class CircleReference:
    """Horizontal circle: centre ``center_m`` [m], radius ``radius_m`` [m], period ``period_s`` [s],
    initial phase ``phase_rad`` [rad] (angle from +x), counter-clockwise unless ``clockwise``."""

    duration_s = math.inf

    def __init__(self, center_m, radius_m: float, period_s: float, phase_rad: float = 0.0,
                 clockwise: bool = False):
        self.center_m = _vec3(center_m, "center_m")
        check_number("radius_m", radius_m, lo=0.0)
        check_number("period_s", period_s, lo=0.0)
        check_number("phase_rad", phase_rad)
        self.radius_m = float(radius_m)
        self.period_s = float(period_s)
        self.phase_rad = float(phase_rad)
        self.clockwise = bool(clockwise)
        self.omega_rad_s = 2.0 * math.pi / self.period_s

    def sample(self, t_s: float) -> RefSample:
        w = self.omega_rad_s
        sgn = -1.0 if self.clockwise else 1.0
        th = w * float(t_s) + self.phase_rad
        c, s = math.cos(th), sgn * math.sin(th)
        R = self.radius_m
        c0 = self.center_m.tolist()  # floats (indexing the array costs more)
        # with s = sgn sin(th): (c, s)' = w (-sgn s, sgn c); each derivative applies it once more.
        Rw, Rw2, Rw3, Rw4 = R * w, R * w * w, R * w ** 3, R * w ** 4
        return RefSample.from_floats((
            c0[0] + R * c, c0[1] + R * s, c0[2],
            -sgn * Rw * s, sgn * Rw * c, 0.0,
            -Rw2 * c, -Rw2 * s, 0.0,
            sgn * Rw3 * s, -sgn * Rw3 * c, 0.0,
            Rw4 * c, Rw4 * s, 0.0,
        ))


# 9th-order rest-to-rest polynomial, coefficients highest power first (numpy.polyval order).
_S_POLY = [np.array([70.0, -315.0, 540.0, -420.0, 126.0, 0.0, 0.0, 0.0, 0.0, 0.0])]
for _k in range(4):
    _S_POLY.append(np.polyder(_S_POLY[-1]))
_TAU = np.linspace(0.0, 1.0, 20001)
S1_MAX = float(np.max(np.abs(np.polyval(_S_POLY[1], _TAU))))  # 630/256
S2_MAX = float(np.max(np.abs(np.polyval(_S_POLY[2], _TAU))))
del _TAU, _k
_S_COEFFS = tuple(tuple(float(c) for c in poly) for poly in _S_POLY)


def smoothstep9(tau: float) -> tuple:
    """(s, ds, d2s, d3s, d4s) of the rest-to-rest polynomial with respect to tau, clamped
    outside [0, 1] (1st-4th derivatives vanish at both ends)."""
    if tau <= 0.0:
        return (0.0, 0.0, 0.0, 0.0, 0.0)
    if tau >= 1.0:
        return (1.0, 0.0, 0.0, 0.0, 0.0)
    out = []
    for coeffs in _S_COEFFS:  # Horner's rule in numpy.polyval's order, on floats
        y = 0.0
        for c in coeffs:
            y = y * tau + c
        out.append(y)
    return tuple(out)


class WaypointReference:
    """Rest-to-rest C^4 legs through ``points_m`` ((N, 3) [m], N >= 1), each timed from
    ``max_speed_m_s`` and ``max_acc_m_s2``, with a dwell of ``stop_s`` [s] after every leg.
    ``leg_speeds_m_s`` (optional, N - 1 values): the speed limit of each leg instead of
    ``max_speed_m_s``."""

    def __init__(self, points_m, max_speed_m_s: float, max_acc_m_s2: float, stop_s: float = 0.0,
                 leg_speeds_m_s=None):
        pts = np.asarray(points_m, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] < 1:
            raise ValueError(f"points_m must have shape (N, 3) with N >= 1, got {pts.shape}")
        if not np.all(np.isfinite(pts)):
            raise ValueError("points_m must be finite")
        check_number("max_speed_m_s", max_speed_m_s, lo=0.0)
        check_number("max_acc_m_s2", max_acc_m_s2, lo=0.0)
        check_number("stop_s", stop_s, lo=0.0, lo_open=False)
        self.points_m = pts.copy()
        self.max_speed_m_s = float(max_speed_m_s)
        self.max_acc_m_s2 = float(max_acc_m_s2)
        self.stop_s = float(stop_s)
        if leg_speeds_m_s is None:
            speeds = [self.max_speed_m_s] * (len(pts) - 1)
        else:
            speeds = [float(v) for v in leg_speeds_m_s]
            if len(speeds) != len(pts) - 1:
                raise ValueError(f"leg_speeds_m_s needs one speed per leg ({len(pts) - 1}), got {len(speeds)}")
            for i, v in enumerate(speeds):
                check_number(f"leg_speeds_m_s[{i}]", v, lo=0.0)
        self.leg_speeds_m_s = speeds
        self._legs = []  # (t_start, duration, p0, delta)
        t = 0.0
        for (a, b), v in zip(pairwise(pts), speeds, strict=True):
            delta = b - a
            L = float(np.linalg.norm(delta))
            if L == 0.0:
                dur = 0.0
            else:
                dur = max(S1_MAX * L / v, math.sqrt(S2_MAX * L / self.max_acc_m_s2))
            self._legs.append((t, dur, a.copy(), delta))
            t += dur + self.stop_s
        self._starts = [leg[0] for leg in self._legs]
        self.duration_s = t
        self._first = RefSample.at_rest(pts[0])
        self._last = RefSample.at_rest(pts[-1])

    @property
    def leg_times_s(self) -> list[tuple[float, float]]:
        """(start, duration) [s] of every leg."""
        return [(t0, dur) for t0, dur, _, _ in self._legs]

    def sample(self, t_s: float) -> RefSample:
        t = float(t_s)
        if not self._legs or t <= 0.0:
            return self._first
        i = bisect.bisect_right(self._starts, t) - 1
        t0, dur, p0, delta = self._legs[i]
        tau_t = t - t0
        if tau_t >= dur:  # dwelling after leg i
            return RefSample.at_rest(p0 + delta) if i < len(self._legs) - 1 else self._last
        tau = tau_t / dur
        s0, s1, s2, s3, s4 = smoothstep9(tau)
        # per component, as numpy's p0 + (s / dur^k) delta would compute it (3-vectors: its
        # per-call overhead would dominate)
        d0, d1, d2, d3, d4 = s0, s1 / dur, s2 / dur ** 2, s3 / dur ** 3, s4 / dur ** 4
        a0, a1, a2 = p0.tolist()
        e0, e1, e2 = delta.tolist()
        return RefSample.from_floats((a0 + d0 * e0, a1 + d0 * e1, a2 + d0 * e2, d1 * e0, d1 * e1, d1 * e2,
                                      d2 * e0, d2 * e1, d2 * e2, d3 * e0, d3 * e1, d3 * e2,
                                      d4 * e0, d4 * e1, d4 * e2))
