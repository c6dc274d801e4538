"""Pre-flight checks of the mocap pose on its own: level, at rest, z up (pure: no I/O, no clock).

What the pre-flight already compares is mocap against PX4 (:func:`app.core.px4_lab.pose_agreement`:
position, heading and tilt within a few cm / degrees of PX4's own estimate). That does not
see a vehicle that is tilted or moving *and* seen so by PX4 (a vehicle on a tilted stand, on
someone's hand, being pushed), nor a mocap set-up whose vertical is wrong when PX4's estimate
follows the mocap (EKF2 fuses the vision pose). These checks look at the mocap pose alone:

* **level** (a floor start): the vehicle's body z axis within :data:`LEVEL_MAX_DEG` of the
  world's z axis. A body up axis along another world axis names the set-up error (QTM
  calibrated y up, or x up; a body defined upside down).
* **at rest** (a floor start): the vehicle's, and the load's, mocap velocity over the last
  :data:`REST_WINDOW_S` below :data:`REST_MAX_M_S` (a straight-line fit of the positions: the
  mocap noise averages out, a vehicle carried or pushed does not).
* **z up**: the bodies where the mission's start puts them. Floor start: both on the floor
  (between :data:`FLOOR_BELOW_TOL_M` below it and :data:`VEHICLE_ON_FLOOR_MAX_M` /
  :data:`LOAD_ON_FLOOR_MAX_M` above it), the load no farther from the vehicle than the
  configured cable allows. Hanging start: the vehicle above the floor, the load below the
  vehicle at about the configured cable length.

Each check is a :class:`PoseRow`: the pre-flight table's item, the value shown, ok, and when
not ok the reason, which says what to fix.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from app.core.frames import quat_to_rotmat
from app.core.mission import Start

#: Largest tilt [deg] of a vehicle standing on the floor before a floor start. A quadrotor on
#: its landing gear on a lab floor stands within 1-2 deg of level; 5 deg leaves room for an
#: uneven floor and a QTM body defined a little off the airframe's axes, and stays far below
#: what a wrong axis shows (90 deg for y up, 180 deg upside down). A vehicle tilted more is on
#: something (a stand, a cable, a hand): its first thrust at arming pushes it sideways.
LEVEL_MAX_DEG = 5.0
#: Largest mocap speed [m/s] of a body "at rest" before a floor start. A straight-line fit over
#: the last second of QTM positions (noise ~0.1-1 mm) is still within a few mm/s; a vehicle
#: being carried, pushed or set down, or a load still rolling, moves at 5 cm/s or more.
REST_MAX_M_S = 0.05
#: The window [s] of the at-rest fit, and the fewest distinct frames it needs.
REST_WINDOW_S = 1.0
REST_MIN_FRAMES = 5
#: A body up axis within this [deg] of a world axis other than +z names that axis as the
#: set-up's vertical (y up, x up, down).
AXIS_MATCH_DEG = 20.0
#: How far below the floor height [m] a body may seem (QTM's floor calibration, an uneven floor).
FLOOR_BELOW_TOL_M = 0.05
#: Highest body origin of a vehicle standing on the floor [m above the floor]: landing gear of
#: lab quadrotors puts it 0.05-0.3 m up; higher, it is not on the floor (or the floor height is wrong).
VEHICLE_ON_FLOOR_MAX_M = 0.5
#: Highest load position on the floor [m above the floor] (a marker on a small load).
LOAD_ON_FLOOR_MAX_M = 0.15
#: Largest angle [deg] of the cable (vehicle -> load) from the downward vertical in a hanging start.
HANGING_MAX_CABLE_ANGLE_DEG = 45.0


@dataclass(frozen=True, slots=True)
class PoseRow:
    """One row of the pre-flight table: ``item``, ``value`` shown, ``ok``, and (not ok) ``reason``."""

    item: str
    value: str
    ok: bool
    reason: str = ""


def body_up_world(q_wxyz) -> np.ndarray:
    """The body's z axis (FLU up) in the world frame, for a quaternion body FLU -> world."""
    return quat_to_rotmat(np.asarray(q_wxyz, dtype=float))[:, 2]


def tilt_deg(q_wxyz) -> float:
    """Angle [deg] between the body's z axis and the world's z axis (NaN for a non-finite quaternion)."""
    q = np.asarray(q_wxyz, dtype=float)
    if not (q.shape == (4,) and np.all(np.isfinite(q)) and np.linalg.norm(q) > 0.5):
        return math.nan
    z = body_up_world(q / np.linalg.norm(q))
    return math.degrees(math.acos(max(-1.0, min(1.0, float(z[2])))))


def axes_problem(q_wxyz) -> str | None:
    """What the body's up axis says of the mocap set-up, when it is along another world axis
    than +z: ``"y-up set-up detected"`` etc. (None: up is near +z, or nothing to tell)."""
    q = np.asarray(q_wxyz, dtype=float)
    if not (q.shape == (4,) and np.all(np.isfinite(q)) and np.linalg.norm(q) > 0.5):
        return None
    z = body_up_world(q / np.linalg.norm(q))
    c = math.cos(math.radians(AXIS_MATCH_DEG))
    if z[2] <= -c:
        return "the vehicle's up axis points down: QTM calibrated z down, or the body defined upside down"
    for i, name in ((1, "y"), (0, "x")):
        if abs(z[i]) >= c:
            return f"QTM axes: z must be up; {name}-up set-up detected (the vehicle's up axis is the world's {'+' if z[i] > 0 else '-'}{name})"
    return None


def level_row(q_wxyz) -> PoseRow:
    """The vehicle's mocap attitude level within :data:`LEVEL_MAX_DEG` (a floor start)."""
    t = tilt_deg(q_wxyz)
    if not math.isfinite(t):
        return PoseRow("mocap: level", "no attitude (the vehicle body has no orientation)", False,
                       "the vehicle's mocap body gives no orientation: define it as a 6DOF rigid body in QTM")
    value = f"tilt {t:.1f} deg (at most {LEVEL_MAX_DEG:g})"
    if t <= LEVEL_MAX_DEG:
        return PoseRow("mocap: level", value, True)
    ax = axes_problem(q_wxyz)
    if ax is not None:
        return PoseRow("mocap: level", f"{value}: {ax}", False,
                       f"{ax}: calibrate QTM z up and define the vehicle body FLU (x forward, z up)")
    return PoseRow("mocap: level", value, False,
                   f"the vehicle stands {t:.1f} deg off level (at most {LEVEL_MAX_DEG:g}): put it level on the floor, "
                   "free of stands and cables, or correct the QTM body's axes (FLU, z up)")


def up_axis_row(q_wxyz) -> PoseRow:
    """The vehicle's up axis near the world's z (a hanging start: in hover, not level to
    :data:`LEVEL_MAX_DEG`, but never along another world axis)."""
    t = tilt_deg(q_wxyz)
    if not math.isfinite(t):
        return PoseRow("mocap: z up", "no attitude (the vehicle body has no orientation)", False,
                       "the vehicle's mocap body gives no orientation: define it as a 6DOF rigid body in QTM")
    ax = axes_problem(q_wxyz)
    value = f"vehicle tilt {t:.1f} deg from the world's z"
    if ax is None:
        return PoseRow("mocap: z up", value, True)
    return PoseRow("mocap: z up", f"{value}: {ax}", False,
                   f"{ax}: calibrate QTM z up and define the vehicle body FLU (x forward, z up)")


def speed_fit_m_s(samples) -> tuple[float, float, int]:
    """(speed [m/s], span [s], frames) of a straight-line fit of ``samples`` ``(t_s, (x, y, z))``
    over the last :data:`REST_WINDOW_S`; NaN speed with fewer than :data:`REST_MIN_FRAMES`
    distinct finite frames."""
    pts = {}
    for t, p in samples:
        if math.isfinite(t) and all(math.isfinite(float(c)) for c in p):
            pts[float(t)] = np.asarray(p, dtype=float)
    if not pts:
        return math.nan, 0.0, 0
    t_end = max(pts)
    ts = np.array(sorted(t for t in pts if t >= t_end - REST_WINDOW_S))
    if ts.size < REST_MIN_FRAMES or ts[-1] - ts[0] <= 0.0:
        return math.nan, float(ts[-1] - ts[0]) if ts.size else 0.0, int(ts.size)
    P = np.array([pts[t] for t in ts])
    tc = ts - ts.mean()
    v = (tc @ (P - P.mean(axis=0))) / float(tc @ tc)
    return float(np.linalg.norm(v)), float(ts[-1] - ts[0]), int(ts.size)


def rest_row(role: str, samples) -> PoseRow:
    """The body ``role`` at rest: mocap speed below :data:`REST_MAX_M_S` over the last second."""
    v, span, n = speed_fit_m_s(samples)
    item = f"mocap: {role} at rest"
    if not math.isfinite(v):
        return PoseRow(item, f"not measured ({n} frames over {span:.2f} s)", False,
                       f"the {role}'s mocap velocity could not be measured ({n} tracked frames over {span:.2f} s, need "
                       f"{REST_MIN_FRAMES} over up to {REST_WINDOW_S:g} s): check that QTM tracks it")
    value = f"{100.0 * v:.1f} cm/s over {span:.2f} s (at most {100.0 * REST_MAX_M_S:g})"
    if v < REST_MAX_M_S:
        return PoseRow(item, value, True)
    return PoseRow(item, value, False,
                   f"the {role} moves at {100.0 * v:.1f} cm/s (at most {100.0 * REST_MAX_M_S:g} cm/s before a floor start): "
                   "let it come to rest (nobody holding or pushing it, the load not rolling or swinging)")


def _fmt(p) -> str:
    return "(" + ", ".join(f"{float(c):+.3f}" for c in p) + ") m"


def placement_rows(start: str, floor_z_m: float, cable_length_m: float | None, cable_tolerance_frac: float,
                   vehicle_pos, load_pos=None) -> list[PoseRow]:
    """Where the bodies are for the mission's ``start`` ("floor" / "hanging"): z up and consistent
    with the configured cable (``cable_length_m`` None: a bare vehicle, no load). A position of
    None or NaN is not judged here (the tracking rows say so)."""
    rows: list[PoseRow] = []
    P = None if vehicle_pos is None else np.asarray(vehicle_pos, dtype=float)
    p = None if load_pos is None else np.asarray(load_pos, dtype=float)
    P = P if P is not None and np.all(np.isfinite(P)) else None
    p = p if p is not None and np.all(np.isfinite(p)) else None
    fz = float(floor_z_m)
    axes_hint = " (QTM must be calibrated z up, metres, with the floor at the mission's floor_z_m)"
    if start == Start.FLOOR:
        if P is not None:
            h = float(P[2]) - fz
            ok = -FLOOR_BELOW_TOL_M <= h <= VEHICLE_ON_FLOOR_MAX_M
            rows.append(PoseRow("mocap: vehicle on the floor", f"z {P[2]:+.3f} m, {h:+.3f} m above the floor", ok,
                                "" if ok else
                                (f"the vehicle is {-h:.3f} m below the floor (z {P[2]:+.3f} m, floor {fz:+.3f} m): z is not up"
                                 if h < 0 else
                                 f"the vehicle is {h:.3f} m above the floor (at most {VEHICLE_ON_FLOOR_MAX_M:g} m standing on "
                                 "it): a floor start needs it landed on the floor") + axes_hint))
        if cable_length_m is not None and p is not None:
            h = float(p[2]) - fz
            ok = -FLOOR_BELOW_TOL_M <= h <= LOAD_ON_FLOOR_MAX_M
            rows.append(PoseRow("mocap: load on the floor", f"z {p[2]:+.3f} m, {h:+.3f} m above the floor", ok,
                                "" if ok else
                                (f"the load is {-h:.3f} m below the floor (z {p[2]:+.3f} m, floor {fz:+.3f} m): z is not up"
                                 if h < 0 else
                                 f"the load is {h:.3f} m above the floor (at most {LOAD_ON_FLOOR_MAX_M:g} m): a floor start "
                                 "needs it on the floor (or say start = \"hanging\")") + axes_hint))
            if P is not None:
                dist = float(np.linalg.norm(P - p))
                lim = cable_length_m * (1.0 + cable_tolerance_frac)
                ok = dist <= lim
                rows.append(PoseRow("mocap: cable", f"load {dist:.3f} m from the vehicle, cable {cable_length_m:g} m", ok,
                                    "" if ok else
                                    f"the load is {dist:.3f} m from the vehicle, more than the configured cable allows "
                                    f"({cable_length_m:g} m + {100 * cable_tolerance_frac:g} %): put the load within the "
                                    "cable's reach, or correct [flight] cable_length_m, or the bodies' QTM names"))
        return rows
    # hanging: in hover with the load below
    if P is not None:
        h = float(P[2]) - fz
        # in the air; with a load, high enough to hold it hanging off the floor on the cable
        need = 0.0 if cable_length_m is None else cable_length_m * (1.0 - cable_tolerance_frac)
        ok = h > need
        rows.append(PoseRow("mocap: vehicle above the floor", f"z {P[2]:+.3f} m, {h:+.3f} m above the floor", ok,
                            "" if ok else
                            (f"the vehicle is {h:+.3f} m above the floor: a hanging start needs it hovering"
                             + ("" if cable_length_m is None else
                                f" with the load hanging off the floor on the {cable_length_m:g} m cable")
                             + " (or say start = \"floor\")" + axes_hint)))
    if cable_length_m is not None and p is not None and P is not None:
        r = P - p
        dist = float(np.linalg.norm(r))
        angle = math.degrees(math.acos(max(-1.0, min(1.0, float(r[2]) / dist)))) if dist > 0 else math.nan
        lo, hi = cable_length_m * (1.0 - cable_tolerance_frac), cable_length_m * (1.0 + cable_tolerance_frac)
        below = math.isfinite(angle) and angle <= HANGING_MAX_CABLE_ANGLE_DEG
        ok = below and lo <= dist <= hi
        why = ""
        if not below:
            why = (f"the load is not below the vehicle (the cable {angle:.0f} deg from the vertical, at most "
                   f"{HANGING_MAX_CABLE_ANGLE_DEG:g}): z is not up, or the bodies' QTM names are swapped")
        elif not ok:
            why = (f"the load hangs {dist:.3f} m below the vehicle, the configured cable is {cable_length_m:g} m "
                   f"(+-{100 * cable_tolerance_frac:g} %): correct [flight] cable_length_m")
        rows.append(PoseRow("mocap: load below the vehicle",
                            f"{dist:.3f} m, {angle:.0f} deg from the vertical, cable {cable_length_m:g} m", ok, why))
    return rows
