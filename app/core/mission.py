"""Mission specification: the load reference (hold / waypoints / circle / figure8), the
set-down point, the flight profile of the phases around tracking, limits and the geofence.

Parsed from a plain dict (a TOML table: ``sim/scenarios/*.toml`` ``[mission]``) by
:func:`mission_from_dict`; every bad or unknown value raises ``ValueError`` naming the field
by its dotted path (``mission.reference.radius_m must be > 0, got -1``).

References are C^4 (the controller needs p* up to its 4th derivative, the paper's Sec. IV),
objects with ``sample(t_s) -> RefSample``. Hold, circle and waypoints are the controller
package's (:mod:`app.core.reference`); this module adds

* :class:`Figure8Ref` - ``c + (a_x sin(w t), a_y sin(2 w t), 0)`` (a Lissajous 1:2 figure);
* :class:`BlendRef` - ``A(t) + s((t - t0)/T) (B(t) - A(t))`` with the 9th-order smoothstep s
  (1st-4th derivatives zero at both ends): a C^4 hand-over from one reference to another
  (derivatives by Leibniz's rule), used to start tracking from the current load position and
  to leave the mission for the set-down point without a jump;
* :class:`ShiftedRef` - a reference started at a given flight time;
* :class:`LegsRef` - a mission made of legs (``[[mission.legs]]``), each one of the reference
  kinds for its ``duration_s``, one after the other: leg i + 1 starts at the end of leg i and
  takes over from it through a :class:`BlendRef` of ``blend_s`` [s] (C^4); ``blend_s = 0`` (the
  default) joins two legs that meet at rest at the same point (a hold or a waypoint plan's end
  and the next leg's start), and is refused where they would not.

The tracking phase lasts ``MissionSpec.track_duration_s`` (mission time 0 = end of the
hand-over).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum
from typing import Any, cast

import numpy as np

from app.core.params import G_M_S2
from app.core.reference import CircleReference, HoldReference, RefSample, Reference, WaypointReference, smoothstep9
from app.core.validation import KeySpec, check_number, check_toml_number, table_vector


def _sample(d0, d1, d2, d3, d4) -> RefSample:
    return RefSample(np.asarray(d0, dtype=float), np.asarray(d1, dtype=float), np.asarray(d2, dtype=float),
                     np.asarray(d3, dtype=float), np.asarray(d4, dtype=float))


def _derivs(s: RefSample) -> list[np.ndarray]:
    return [np.asarray(s.pos_m, float), np.asarray(s.vel_m_s, float), np.asarray(s.acc_m_s2, float),
            np.asarray(s.jerk_m_s3, float), np.asarray(s.snap_m_s4, float)]


class Figure8Ref:
    """``c + (a_x sin(w t), a_y sin(2 w t), 0)`` [m], ``w = 2 pi / period_s``: C-infinity."""

    duration_s = math.inf

    def __init__(self, center_m, half_width_m: float, half_height_m: float, period_s: float):
        self.center_m = np.asarray(center_m, float)
        self.half_width_m, self.half_height_m = float(half_width_m), float(half_height_m)
        self.period_s = float(period_s)

    def sample(self, t_s: float) -> RefSample:
        w = 2.0 * math.pi / self.period_s
        ax, ay = self.half_width_m, self.half_height_m
        out = []
        for k in range(5):
            # k-th derivative of sin(c t) is c^k sin(c t + k pi/2)
            x = ax * w**k * math.sin(w * t_s + k * math.pi / 2)
            y = ay * (2 * w) ** k * math.sin(2 * w * t_s + k * math.pi / 2)
            out.append(np.array([x, y, 0.0]))
        out[0] = out[0] + self.center_m
        return _sample(*out)


def rest_to_rest(a_m, b_m, max_speed_m_s: float, max_acc_m_s2: float) -> WaypointReference:
    """One C^4 rest-to-rest leg from a to b [m] within the speed / acceleration limits."""
    return WaypointReference(np.array([a_m, b_m], dtype=float), max_speed_m_s, max_acc_m_s2, 0.0)


class BlendRef:
    """``A(t) + s((t - t0_s)/T_s) (B(t) - A(t))``: C^4 from A (before t0) to B (after t0+T).

    Derivatives by Leibniz's rule, ``d^k/dt^k [s D] = sum_j C(k,j) s^(j) D^(k-j)`` with
    ``D = B - A`` and ``s^(j)`` scaled by ``T^-j``.
    """

    def __init__(self, a, b, t0_s: float, blend_s: float):
        check_number("BlendRef.blend_s", blend_s, lo=0.0)
        self.a, self.b = a, b
        self.t0_s, self.blend_s = float(t0_s), float(blend_s)

    def sample(self, t_s: float) -> RefSample:
        if t_s <= self.t0_s:
            return self.a.sample(t_s)
        if t_s >= self.t0_s + self.blend_s:
            return self.b.sample(t_s)
        # on Python floats, per component in the order of the vector form (numpy's per-call
        # overhead would dominate on the 3-vectors): derivative k of A + s D is
        # A_k + sum_j C(k, j) s^(j) D_(k-j), summed over j = 0..k in that order
        A = self.a.sample(t_s).floats()
        B = self.b.sample(t_s).floats()
        T = self.blend_s
        s = smoothstep9((t_s - self.t0_s) / T)
        sj = [s[j] / T**j for j in range(5)]
        # the factors C(k, j) s^(j) of derivative k (e_j: those with C(k, j) = 1)
        (_, b11), (_, b21, _), (_, b31, b32, _), (_, b41, b42, b43, _) = _COMB[1:]
        e0, e2, e3, e4 = 1.0 * sj[0], 1.0 * sj[2], 1.0 * sj[3], 1.0 * sj[4]
        k11, k21, k31, k32, k41, k42, k43 = b11 * sj[1], b21 * sj[1], b31 * sj[1], b32 * sj[2], b41 * sj[1], b42 * sj[2], b43 * sj[3]
        out = [0.0] * 15
        for i in range(3):  # x, y, z
            a0, a1, a2, a3, a4 = A[i], A[3 + i], A[6 + i], A[9 + i], A[12 + i]
            d0, d1, d2, d3, d4 = B[i] - a0, B[3 + i] - a1, B[6 + i] - a2, B[9 + i] - a3, B[12 + i] - a4
            out[i] = a0 + e0 * d0
            out[3 + i] = a1 + e0 * d1 + k11 * d0
            out[6 + i] = a2 + e0 * d2 + k21 * d1 + e2 * d0
            out[9 + i] = a3 + e0 * d3 + k31 * d2 + k32 * d1 + e3 * d0
            out[12 + i] = a4 + e0 * d4 + k41 * d3 + k42 * d2 + k43 * d1 + e4 * d0
        return RefSample.from_floats(tuple(out))


#: binomial coefficients C(k, j) as floats, k, j <= 4 (Leibniz's rule of :class:`BlendRef`)
_COMB = tuple(tuple(float(math.comb(k, j)) for j in range(k + 1)) for k in range(5))


class ShiftedRef:
    """``R(t - t0_s)``: reference R started at flight time ``t0_s``."""

    def __init__(self, ref, t0_s: float):
        self.ref, self.t0_s = ref, float(t0_s)

    def sample(self, t_s: float) -> RefSample:
        return self.ref.sample(t_s - self.t0_s)


class _Switch:
    """``A`` before ``t0_s``, ``B`` from it on."""

    def __init__(self, a, b, t0_s: float):
        self.a, self.b, self.t0_s = a, b, float(t0_s)

    def sample(self, t_s: float) -> RefSample:
        return self.a.sample(t_s) if t_s < self.t0_s else self.b.sample(t_s)


class LegsRef:
    """Legs ``(reference, duration_s, blend_s)`` flown one after the other (module docstring).

    Leg i runs on its own time from its start ``T_i = sum of the earlier durations``; over
    ``[T_i, T_i + blend_s_i]`` the reference blends from leg i - 1 (continued) into leg i.
    After the last leg: the last leg continued."""

    def __init__(self, legs):
        if not legs:
            raise ValueError("LegsRef needs at least one leg")
        self.legs = [(ref, float(dur), float(blend)) for ref, dur, blend in legs]
        self.starts_s = []
        t = 0.0
        joined: Reference | None = None
        for ref, dur, blend in self.legs:
            self.starts_s.append(t)
            leg = ShiftedRef(ref, t)
            if joined is None:
                joined = leg
            elif blend > 0.0:
                joined = BlendRef(joined, leg, t, blend)
            else:  # the legs meet at rest at the same point (checked by legs_from_list)
                joined = _Switch(joined, leg, t)
            t += dur
        self.duration_s = t
        assert joined is not None  # legs is not empty (checked above)
        self._ref: Reference = joined

    def sample(self, t_s: float) -> RefSample:
        return self._ref.sample(t_s)


#: a joint with blend_s = 0 must match to this [m, m/s, ...] in position and 1st-4th derivatives
LEG_JOINT_TOL = 1e-9


# --------------------------------------------------------------------------------------------
# The specification


@dataclass(frozen=True)
class Geofence:
    """Axis-aligned box [m, world] that vehicle and load must stay in."""

    min_m: tuple[float, float, float] = (-3.0, -3.0, -0.2)
    max_m: tuple[float, float, float] = (3.0, 3.0, 3.0)

    def contains(self, pos_m, margin_m: float = 0.0) -> bool:
        lo, hi, m = self.min_m, self.max_m, margin_m
        x, y, z = float(pos_m[0]), float(pos_m[1]), float(pos_m[2])
        return (lo[0] + m <= x <= hi[0] - m) and (lo[1] + m <= y <= hi[1] - m) and (lo[2] + m <= z <= hi[2] - m)


@dataclass(frozen=True)
class FlightProfile:
    """Speeds and heights of the phases around tracking (all world frame, z up).

    takeoff_speed_m_s : climb / approach speed with the cable slack [m/s]
    liftoff_speed_m_s : climb speed while the cable goes taut and the load leaves the floor [m/s]
    slack_margin_m : vehicle-to-load distance kept below ``d - slack_margin_m`` before lift-off [m]
    liftoff_height_m : load height above the floor that counts as lifted off [m]
    settle_s : hold time after lift-off before the hand-over (swing settles) [s]
    handover_blend_s : vehicle-only -> slung-load command blend window [s]
    blend_in_s : minimum duration of the reference blend from the load's position into the mission [s]
    setdown_hover_m : load height above the floor before lowering [m]
    setdown_low_m : load height above the floor where the slung-load controller hands back [m]
    lower_speed_m_s : load lowering / vehicle descent speed at set-down [m/s]
    aside_m : horizontal offset of the landing point from the set-down load [m]
    aside_height_m : vehicle height above the floor while moving aside [m]
    land_speed_m_s : final descent speed [m/s]
    max_speed_m_s, max_acc_m_s2 : limits of the transfer segments the flight code plans [m/s, m/s^2]
    """

    takeoff_speed_m_s: float = 0.4
    liftoff_speed_m_s: float = 0.15
    slack_margin_m: float = 0.1
    liftoff_height_m: float = 0.1
    settle_s: float = 2.0
    handover_blend_s: float = 0.5
    blend_in_s: float = 4.0
    setdown_hover_m: float = 0.3
    setdown_low_m: float = 0.04
    lower_speed_m_s: float = 0.1
    aside_m: float = 0.3
    aside_height_m: float = 0.25
    land_speed_m_s: float = 0.3
    max_speed_m_s: float = 0.6
    max_acc_m_s2: float = 0.8


@dataclass(frozen=True)
class MissionSpec:
    """A mission: how it starts, the load reference, the set-down point, limits, geofence.

    start : ``"floor"`` (vehicle landed, load on the floor) or ``"hanging"`` (in hover with
        the load hanging: tracking starts after the hand-over; no set-down or landing unless
        ``land_after`` is true).
    reference : the load reference of the tracking phase (mission time 0 = start of tracking).
    track_duration_s : how long the tracking phase lasts [s].
    setdown_xy_m : where the load is put down [m, world].
    floor_z_m : floor height [m].
    land_after : fly set-down and landing after tracking (default: true when start = floor).
    max_tilt_deg : setpoint limit on the thrust direction's tilt from vertical [deg].
    """

    name: str
    start: Start
    reference: Any
    track_duration_s: float
    reference_kind: RefKind
    setdown_xy_m: tuple[float, float]
    floor_z_m: float
    land_after: bool
    geofence: Geofence
    profile: FlightProfile
    max_tilt_deg: float = 35.0


# --------------------------------------------------------------------------------------------
# Parsing


K = KeySpec
#: ``[mission]``: the keys of a mission table, what they are, unit, default, bounds (the parser
#: reads through them; docs/reference/configuration.md is generated from them)
MISSION_KEYS: dict[str, KeySpec] = {
    "start": K("floor: the vehicle landed and the load on the floor; hanging: in hover with the load hanging "
               "(tracking starts after the hand-over)", kind="choice", choices=("floor", "hanging"), default="floor"),
    "reference": K("the load reference of the tracking phase (exactly one of reference or legs)", kind="table",
                   default_text="[mission.reference]"),
    "legs": K("a mission of legs flown one after the other (exactly one of reference or legs)", kind="list",
              default_text="[[mission.legs]]"),
    "setdown_xy_m": K("where the load is put down [x, y]", "m", [0.0, 0.0], kind="vector2"),
    "floor_z_m": K("the floor's height", "m", 0.0),
    "land_after": K("fly set-down and landing after tracking", kind="bool", default_text="true when start = floor"),
    "geofence": K("the box vehicle and load must stay in", kind="table", default_text="[mission.geofence]"),
    "profile": K("speeds and heights of the phases around tracking", kind="table", default_text="[mission.profile]"),
    "max_tilt_deg": K("setpoint limit on the thrust direction's tilt from vertical", "deg", 35.0, lo=0.0, hi=80.0,
                      hi_open=True),
}
_REQUIRED = "required"
#: ``[mission.reference]`` (and each ``[[mission.legs]]``): every key of any kind; which kind
#: takes which is :data:`_REF_KEYS`
REFERENCE_KEYS: dict[str, KeySpec] = {
    "kind": K("the reference's kind", kind="choice", choices=("hold", "circle", "figure8", "waypoints"),
              default_text=_REQUIRED),
    "position_m": K("hold: the load's position", "m", kind="vector3", default_text=_REQUIRED),
    "center_m": K("circle, figure8: the centre", "m", kind="vector3", default_text=_REQUIRED),
    "radius_m": K("circle: the radius", "m", lo=0.0, default_text=_REQUIRED),
    "rev_per_s": K("circle: revolutions per second", "rev/s", lo=0.0, default_text=_REQUIRED),
    "phase_rad": K("circle: the start angle", "rad", 0.0),
    "half_width_m": K("figure8: half its width (x)", "m", lo=0.0, default_text=_REQUIRED),
    "half_height_m": K("figure8: half its height (y)", "m", lo=0.0, default_text=_REQUIRED),
    "period_s": K("figure8: the period of one figure", "s", lo=0.0, default_text=_REQUIRED),
    "points_m": K("waypoints: at least 2 [x, y, z] points, flown rest to rest", "m", kind="list",
                  default_text=_REQUIRED),
    "max_speed_m_s": K("waypoints: the legs' top speed", "m/s", 0.5, lo=0.0),
    "leg_speeds_m_s": K("waypoints: one top speed per leg (instead of max_speed_m_s)", "m/s", kind="list",
                        default_text="max_speed_m_s", limits="one per leg, each > 0"),
    "max_acc_m_s2": K("waypoints: the legs' top acceleration", "m/s^2", 0.5, lo=0.0),
    "stop_s": K("waypoints: the stop at each point", "s", 2.0, lo=0.0, lo_open=False),
    "duration_s": K("how long the tracking phase (or the leg) lasts", "s", lo=0.0,
                    default_text="required; waypoints: the plan's length", limits="waypoints: at least the plan"),
    "blend_s": K("[[mission.legs]] only: the blend from the previous leg into this one (0: the legs must meet at "
                 "rest at the same point)", "s", 0.0, lo=0.0, lo_open=False,
                 limits="0 for the first leg; at most the leg's duration_s"),
}
#: ``[mission.geofence]``
GEOFENCE_KEYS: dict[str, KeySpec] = {
    "min_m": K("the box's low corner [x, y, z]", "m", list(Geofence.min_m), kind="vector3", limits="< max_m per axis"),
    "max_m": K("the box's high corner [x, y, z]", "m", list(Geofence.max_m), kind="vector3"),
}
_PROFILE_TEXT = {
    "takeoff_speed_m_s": ("climb / approach speed with the cable slack", "m/s"),
    "liftoff_speed_m_s": ("climb speed while the cable goes taut and the load leaves the floor", "m/s"),
    "slack_margin_m": ("vehicle-to-load distance kept below d - slack_margin_m before lift-off", "m"),
    "liftoff_height_m": ("load height above the floor that counts as lifted off", "m"),
    "settle_s": ("hold time after lift-off before the hand-over (the swing settles)", "s"),
    "handover_blend_s": ("vehicle-only -> slung-load command blend window", "s"),
    "blend_in_s": ("least duration of the reference blend from the load's position into the mission", "s"),
    "setdown_hover_m": ("load height above the floor before lowering", "m"),
    "setdown_low_m": ("load height above the floor where the slung-load controller hands back", "m"),
    "lower_speed_m_s": ("load lowering / vehicle descent speed at set-down", "m/s"),
    "aside_m": ("horizontal offset of the landing point from the set-down load", "m"),
    "aside_height_m": ("vehicle height above the floor while moving aside", "m"),
    "land_speed_m_s": ("final descent speed", "m/s"),
    "max_speed_m_s": ("speed limit of the transfer segments the flight code plans", "m/s"),
    "max_acc_m_s2": ("acceleration limit of the transfer segments", "m/s^2"),
}
#: ``[mission.profile]`` (:class:`FlightProfile`): every field > 0, ``aside_m`` >= 0
PROFILE_KEYS: dict[str, KeySpec] = {
    k: K(t, u, FlightProfile.__dataclass_fields__[k].default, lo=0.0, lo_open=k != "aside_m")
    for k, (t, u) in _PROFILE_TEXT.items()}
del K


def _read_key(d: dict, key: str, path: str, spec: KeySpec) -> float:
    """``d[key]`` read through its spec; absent: the spec's default, or "is required"."""
    if key not in d and spec.default is None:
        raise ValueError(f"{path}.{key} is required")
    return float(spec.read(d, key, path))


def check_table_keys(d: dict, allowed: set[str], path: str) -> None:
    """Refuse a non-table or unknown keys, naming the table path and the allowed keys."""
    if not isinstance(d, dict):
        raise ValueError(f"{path} must be a table, got {type(d).__name__}")
    extra = sorted(set(d) - allowed)
    if extra:
        raise ValueError(f"{path}: unknown field(s) {', '.join(extra)} (allowed: {', '.join(sorted(allowed))})")


class Start(StrEnum):
    """How a mission starts (``mission.start``); each is the string written in the file and the log."""

    FLOOR = "floor"      # the vehicle landed, the load on the floor
    HANGING = "hanging"  # in hover with the load hanging


class RefKind(StrEnum):
    """The kind of a mission's reference (``reference.kind``, and ``MissionSpec.reference_kind``)."""

    HOLD = "hold"
    CIRCLE = "circle"
    FIGURE8 = "figure8"
    WAYPOINTS = "waypoints"
    LEGS = "legs"  # a mission's list of legs (``mission.legs``), each of the kinds above; no table kind


_REF_KEYS = {
    "hold": {"kind", "position_m", "duration_s"},
    "circle": {"kind", "center_m", "radius_m", "rev_per_s", "phase_rad", "duration_s"},
    "figure8": {"kind", "center_m", "half_width_m", "half_height_m", "period_s", "duration_s"},
    "waypoints": {"kind", "points_m", "max_speed_m_s", "leg_speeds_m_s", "max_acc_m_s2", "stop_s", "duration_s"},
}


def reference_from_dict(d: dict, path: str = "mission.reference") -> tuple[Any, float]:
    """(reference, tracking duration [s]) from its table; fields per kind in :data:`_REF_KEYS`.

    hold: position_m, duration_s. circle: center_m, radius_m, rev_per_s, phase_rad, duration_s.
    figure8: center_m, half_width_m, half_height_m, period_s, duration_s. waypoints: points_m,
    max_speed_m_s (0.5), leg_speeds_m_s (optional: one speed limit per leg instead of
    max_speed_m_s), max_acc_m_s2 (0.5), stop_s (2), duration_s (default: the plan's).
    """
    if not isinstance(d, dict):
        raise ValueError(f"{path} must be a table")
    kind = d.get("kind")
    if not isinstance(kind, str) or kind not in _REF_KEYS:  # (a list or table is no kind, and unhashable)
        raise ValueError(f"{path}.kind must be one of {', '.join(sorted(_REF_KEYS))}, got {kind!r}")
    check_table_keys(d, _REF_KEYS[kind], path)
    kind = RefKind(kind)
    if kind == RefKind.HOLD:
        return HoldReference(table_vector(d, "position_m", path)), _read_key(d, "duration_s", path, REFERENCE_KEYS["duration_s"])
    if kind == RefKind.CIRCLE:
        rev = _read_key(d, "rev_per_s", path, REFERENCE_KEYS["rev_per_s"])
        ref: Reference = CircleReference(table_vector(d, "center_m", path), _read_key(d, "radius_m", path, REFERENCE_KEYS["radius_m"]),
                                         1.0 / rev, _read_key(d, "phase_rad", path, REFERENCE_KEYS["phase_rad"]))
        return ref, _read_key(d, "duration_s", path, REFERENCE_KEYS["duration_s"])
    if kind == RefKind.FIGURE8:
        ref = Figure8Ref(table_vector(d, "center_m", path), _read_key(d, "half_width_m", path, REFERENCE_KEYS["half_width_m"]),
                         _read_key(d, "half_height_m", path, REFERENCE_KEYS["half_height_m"]), _read_key(d, "period_s", path, REFERENCE_KEYS["period_s"]))
        return ref, _read_key(d, "duration_s", path, REFERENCE_KEYS["duration_s"])
    pts = d.get("points_m")
    if not isinstance(pts, list) or len(pts) < 2:
        raise ValueError(f"{path}.points_m must be a list of at least 2 [x, y, z] points")
    for i, p in enumerate(pts):
        table_vector({"p": p}, "p", f"{path}.points_m[{i}]")
    legs = None
    if "leg_speeds_m_s" in d:
        v = d["leg_speeds_m_s"]
        if not isinstance(v, list) or len(v) != len(pts) - 1:
            raise ValueError(f"{path}.leg_speeds_m_s must be a list of {len(pts) - 1} speeds (one per leg), got {v!r}")
        legs = [check_toml_number(f"{path}.leg_speeds_m_s[{i}]", x, lo=0.0) for i, x in enumerate(v)]
    ref = WaypointReference(
        np.asarray(pts, float),
        _read_key(d, "max_speed_m_s", path, REFERENCE_KEYS["max_speed_m_s"]),
        _read_key(d, "max_acc_m_s2", path, REFERENCE_KEYS["max_acc_m_s2"]),
        _read_key(d, "stop_s", path, REFERENCE_KEYS["stop_s"]),
        leg_speeds_m_s=legs,
    )
    dur = ref.duration_s
    if "duration_s" in d:
        dur = _read_key(d, "duration_s", path, REFERENCE_KEYS["duration_s"])
        if dur < ref.duration_s:
            raise ValueError(f"{path}.duration_s = {dur} is shorter than the waypoint plan ({ref.duration_s:.2f} s)")
    return ref, dur


def legs_from_list(legs, path: str = "mission.legs") -> tuple[LegsRef, float]:
    """(reference, tracking duration [s]) of ``[[mission.legs]]``: each leg a reference table
    (:func:`reference_from_dict`, its ``duration_s`` required except for waypoints) plus
    ``blend_s`` [s] (>= 0, at most the leg's duration; 0 by default, which needs the leg to
    start where and as the previous one ends: at rest at the same point)."""
    if not isinstance(legs, list) or not legs:
        raise ValueError(f"{path} must be a non-empty list of leg tables ([[{path}]])")
    out: list[tuple[Reference, float, float]] = []
    for i, leg in enumerate(legs):
        lp = f"{path}[{i}]"
        if not isinstance(leg, dict):
            raise ValueError(f"{lp} must be a table, got {type(leg).__name__}")
        body = {k: v for k, v in leg.items() if k != "blend_s"}
        ref, dur = reference_from_dict(body, lp)
        blend = _read_key(leg, "blend_s", lp, REFERENCE_KEYS["blend_s"])
        if i == 0 and blend != 0.0:
            raise ValueError(f"{lp}.blend_s must be 0 for the first leg (tracking starts from the hand-over), got {blend:g}")
        if blend > dur:
            raise ValueError(f"{lp}.blend_s = {blend:g} must be at most the leg's duration_s = {dur:g}")
        if i > 0 and blend == 0.0:
            prev_ref, prev_dur, _ = out[-1]
            a, b = _derivs(prev_ref.sample(prev_dur)), _derivs(ref.sample(0.0))
            names = ("position", "velocity", "acceleration", "jerk", "snap")
            for k in range(5):
                gap = float(np.max(np.abs(a[k] - b[k])))
                if gap > LEG_JOINT_TOL:
                    raise ValueError(
                        f"{lp} starts with a {names[k]} {np.round(b[k], 4).tolist()} but {path}[{i - 1}] ends with "
                        f"{np.round(a[k], 4).tolist()}: set {lp}.blend_s > 0 to blend into it")
        out.append((ref, dur, blend))
    ref = LegsRef(out)
    return ref, ref.duration_s


def mission_from_dict(d: dict, name: str = "mission", path: str = "mission") -> MissionSpec:
    """Parse and validate a mission table. Raises ValueError naming the bad field."""
    check_table_keys(d, set(MISSION_KEYS), path)
    start = d.get("start", Start.FLOOR)
    if not isinstance(start, str) or start not in tuple(Start):
        raise ValueError(f"{path}.start must be 'floor' or 'hanging', got {start!r}")
    start = Start(start)
    if ("reference" in d) == ("legs" in d):
        raise ValueError(f"{path} needs exactly one of {path}.reference (one reference) or {path}.legs "
                         f"(a list of legs), got {'both' if 'reference' in d else 'neither'}")
    if "legs" in d:
        ref, duration = legs_from_list(d["legs"], f"{path}.legs")
        kind = RefKind.LEGS
    else:
        ref, duration = reference_from_dict(d["reference"], f"{path}.reference")
        kind = RefKind(d["reference"]["kind"])
    gf_d = d.get("geofence", {})
    check_table_keys(gf_d, set(GEOFENCE_KEYS), f"{path}.geofence")
    # table_vector returns n (here 3) floats or raises
    gf = Geofence(cast("tuple[float, float, float]", table_vector(gf_d, "min_m", f"{path}.geofence", default=Geofence.min_m)),
                  cast("tuple[float, float, float]", table_vector(gf_d, "max_m", f"{path}.geofence", default=Geofence.max_m)))
    for i in range(3):
        if not gf.min_m[i] < gf.max_m[i]:
            raise ValueError(f"{path}.geofence.min_m[{i}] = {gf.min_m[i]:g} must be < max_m[{i}] = {gf.max_m[i]:g}")
    pr_d = d.get("profile", {})
    check_table_keys(pr_d, set(PROFILE_KEYS), f"{path}.profile")
    prof = FlightProfile(**{k: _read_key(pr_d, k, f"{path}.profile", spec) for k, spec in PROFILE_KEYS.items()})
    land_after = d.get("land_after", start == Start.FLOOR)
    if not isinstance(land_after, bool):
        raise ValueError(f"{path}.land_after must be true or false, got {land_after!r}")
    tilt = _read_key(d, "max_tilt_deg", path, MISSION_KEYS["max_tilt_deg"])
    floor = _read_key(d, "floor_z_m", path, MISSION_KEYS["floor_z_m"])
    setdown = cast("tuple[float, float]", table_vector(d, "setdown_xy_m", path, n=2, default=(0.0, 0.0)))
    spec = MissionSpec(
        name=name,
        start=start,
        reference=ref,
        track_duration_s=duration,
        reference_kind=kind,
        setdown_xy_m=setdown,
        floor_z_m=floor,
        land_after=land_after,
        geofence=gf,
        profile=prof,
        max_tilt_deg=tilt,
    )
    return spec


def _inside(fence: Geofence, pos: np.ndarray, margin_m: float) -> np.ndarray:
    """:meth:`Geofence.contains` on every row of ``pos`` (N, 3) (a NaN coordinate is outside)."""
    lo, hi, m = fence.min_m, fence.max_m, margin_m
    out = np.ones(pos.shape[0], dtype=bool)
    for i in range(3):
        out &= (lo[i] + m <= pos[:, i]) & (pos[:, i] <= hi[i] - m)
    return out


def check_mission_geometry(spec: MissionSpec, cable_length_m: float, dt_s: float = 0.05) -> list[str]:
    """Reasons the mission cannot be flown inside its geofence / above its floor (empty = ok).

    Checks the load reference and the vehicle's equilibrium position above it
    (``p* + d n*``, ``n* = (g e3 + p*'')/|g e3 + p*''|``, the paper's Definition 1) at ``dt_s``.
    """
    from app.core.reference_grid import sample_grid

    reasons: list[str] = []
    prof = spec.profile
    g = np.array([0.0, 0.0, G_M_S2])
    T = float(spec.track_duration_s)
    # every dt_s, all at once (app.core.reference_grid): the first time one of the three
    # conditions breaks, in the order a sample-by-sample walk looks at them
    ts = np.arange(0.0, T + 1e-9, dt_s)
    grid = sample_grid(spec.reference, ts.tolist())
    p_all = grid.pos
    with np.errstate(all="ignore"):
        gv = g + grid.acc
        P_all = p_all + cable_length_m * gv / np.sqrt(np.vecdot(gv, gv))[:, None]
    bad_p = ~_inside(spec.geofence, p_all, 0.1)
    bad_P = ~_inside(spec.geofence, P_all, 0.1)
    low = p_all[:, 2] < spec.floor_z_m + prof.liftoff_height_m
    first = np.flatnonzero(bad_p | bad_P | low)
    if first.size:
        k = int(first[0])
        t, p, P = ts[k], p_all[k], P_all[k]
        if bad_p[k]:
            reasons.append(f"load reference leaves the geofence (0.1 m margin) at t = {t:.2f} s: {np.round(p, 3).tolist()}")
        elif bad_P[k]:
            reasons.append(f"vehicle equilibrium leaves the geofence (0.1 m margin) at t = {t:.2f} s: {np.round(P, 3).tolist()}")
        else:
            reasons.append(f"load reference below lift-off height ({prof.liftoff_height_m} m above the floor) at t = {t:.2f} s")
    sd = np.array([spec.setdown_xy_m[0], spec.setdown_xy_m[1], spec.floor_z_m])
    if not spec.geofence.contains(sd + np.array([0, 0, cable_length_m]), 0.1):
        reasons.append("set-down point (with the vehicle above it) is outside the geofence")
    aside_dist = math.hypot(prof.aside_m, prof.aside_height_m)
    if aside_dist >= cable_length_m - 0.05:
        reasons.append(
            f"profile.aside_m/aside_height_m put the vehicle {aside_dist:.2f} m from the set-down load: "
            f"must be < d - 0.05 = {cable_length_m - 0.05:.2f} m or the cable would drag the load"
        )
    if prof.slack_margin_m >= cable_length_m:
        reasons.append("profile.slack_margin_m must be smaller than the cable length")
    return reasons
