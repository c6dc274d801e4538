"""Per-phase motion planning of the flight computer: the reference each phase flies, planned
from the current state when the phase is entered (:meth:`app.core.flight.FlightComputer.step`).

Vehicle-only phases get a *vehicle* position reference, the slung-load phases a *load*
position reference; every leg is a rest-to-rest move (:func:`app.core.mission.rest_to_rest`)
at the mission profile's speeds and acceleration, so each phase starts and ends at rest and
the switch between references never steps the setpoint. Each planner returns the reference
and the time its segment ends (``segment_end_s``, when the phase machine may move on).
"""

from __future__ import annotations

import math

import numpy as np

from app.core.mission import BlendRef, MissionSpec, ShiftedRef, rest_to_rest
from app.core.reference import HoldReference, RefSample
from app.core.validation import all_finite

E3 = np.array([0.0, 0.0, 1.0])
#: the failsafe brake's stop must end this far inside the geofence [m] (else: a hold where it is)
BRAKE_FENCE_MARGIN_M = 0.1
#: how long the lift-off climb takes to blend into its hold once the load is lifted [s]
LIFTOFF_STOP_S = 1.0


class Piecewise:
    """Reference made of (start time, reference) pieces; the last started piece applies."""

    def __init__(self, pieces):
        self.pieces = list(pieces)

    def sample(self, t_s: float) -> RefSample:
        ref = self.pieces[0][1]
        for t0, r in self.pieces:
            if t_s >= t0:
                ref = r
        return ref.sample(t_s)


class BrakeReference:
    """A stop from ``P0`` [m] moving at ``V0`` [m/s]: a constant deceleration ``a`` along
    ``-V0/|V0|`` for ``T = |V0| / a`` [s] (times from the reference's own zero), then at rest at
    ``P0 + |V0| T / 2 V0/|V0|``. A constant acceleration held for a whole number of periods of a
    pendulum leaves it with no swing of its own: with ``T`` a whole number of the cable's
    periods the vehicle stops without throwing the load, where a hold at ``P0`` stops it as
    fast as its position loop can and the load swings on at the speed it had (0.26 m/s on a
    0.5 m cable: about 7 degrees, more with a soft inner loop)."""

    def __init__(self, P0, V0, T_s: float):
        self.P0 = np.array(P0, dtype=float)
        self.V0 = np.array(V0, dtype=float)
        self.T_s = float(T_s)
        self.acc = -self.V0 / self.T_s
        self.end_m = self.P0 + 0.5 * self.T_s * self.V0
        self._rest = RefSample.at_rest(self.end_m)
        self._zero = np.zeros(3)
        for v in (self.acc, self._zero):  # handed out in every sample: read only
            v.setflags(write=False)

    def sample(self, t_s: float) -> RefSample:
        t = max(float(t_s), 0.0)
        if t >= self.T_s:
            return self._rest
        return RefSample(self.P0 + self.V0 * t + 0.5 * self.acc * t * t, self.V0 + self.acc * t, self.acc,
                         self._zero, self._zero)


class PhasePlanner:
    """The references of one mission's phases (positions [m] world z up, times [s] on the
    flight computer's clock)."""

    def __init__(self, mission: MissionSpec):
        self.mission = mission
        self.profile = mission.profile

    # -- vehicle-only phases ---------------------------------------------------------------
    def takeoff(self, now_s: float, P: np.ndarray, p: np.ndarray, cable_min_m: float):
        """Up to below a taut cable: the vehicle ``d_min - slack_margin`` above the load, with
        ``d_min`` [m] the shortest the cable may be (the configured length less its tolerance),
        so that no cable within the tolerance goes taut (and drags the load) during the move."""
        prof = self.profile
        target = np.array([p[0], p[1], p[2] + cable_min_m - prof.slack_margin_m])
        leg = rest_to_rest(P, target, prof.takeoff_speed_m_s, prof.max_acc_m_s2)
        return ShiftedRef(leg, now_s), now_s + leg.duration_s

    def liftoff(self, now_s: float, start, cable_min_m: float, cable_max_m: float) -> tuple:
        """One slow climb from the take-off's end (``cable_min_m - slack_margin`` above the load)
        through every cable length the tolerance allows: up to where a cable of ``cable_max_m``
        [m] holds the load ``liftoff_height_m`` and 5 cm above the floor, then 2 s more before
        the segment ends (when the phase machine gives up: the load did not lift off). The climb
        does not stop when the cable goes taut: the phase machine ends it as soon as the load is
        measured lifted (:meth:`liftoff_stop`), so the load never hangs at the floor on a
        cable longer than configured, nor is lifted higher than it needs on a shorter one."""
        prof = self.profile
        climb = (cable_max_m - cable_min_m) + prof.slack_margin_m + prof.liftoff_height_m + 0.05
        leg = rest_to_rest(start, np.asarray(start) + climb * E3, prof.liftoff_speed_m_s, prof.max_acc_m_s2)
        return ShiftedRef(leg, now_s), now_s + leg.duration_s + 2.0

    def liftoff_stop(self, now_s: float, climb_ref, P: np.ndarray, p: np.ndarray):
        """The end of the lift-off climb once the load is measured lifted: blended (C^4, over
        ``LIFTOFF_STOP_S``) from the climb into a hold where the load, on the cable as measured
        (taut: the vehicle and the load rise together), is 5 cm above ``liftoff_height_m``: the
        vehicle [m] ``liftoff_height_m + 0.05`` minus the load's measured height above the
        floor higher than it is now (never lower), at the climb's horizontal position."""
        m, prof = self.mission, self.profile
        rise = max(0.0, m.floor_z_m + prof.liftoff_height_m + 0.05 - float(p[2]))
        xy = climb_ref.sample(now_s).pos_m
        target = np.array([xy[0], xy[1], float(P[2]) + rise])
        return BlendRef(climb_ref, HoldReference(target), now_s, LIFTOFF_STOP_S)

    def release(self, now_s: float, P: np.ndarray, p: np.ndarray):
        """Down until the cable is slack: from wherever the load really is (the soft law may
        hold it a few cm above its reference when the mass is off), plus the slack margin."""
        m, prof = self.mission, self.profile
        drop = max(prof.setdown_low_m, float(p[2]) - m.floor_z_m) + prof.slack_margin_m + 0.1
        leg = rest_to_rest(P, P - drop * E3, prof.lower_speed_m_s, prof.max_acc_m_s2)
        return ShiftedRef(leg, now_s), now_s + leg.duration_s + 1.0

    def aside_target(self, P: np.ndarray, p: np.ndarray) -> np.ndarray:
        """Where the vehicle goes beside the set-down load [m, world]: ``aside_m`` from the
        load, horizontally away from it along the vehicle's offset (x if the vehicle is within
        5 cm of straight above), at ``aside_height_m`` above the floor."""
        m, prof = self.mission, self.profile
        h = P[:2] - p[:2]
        u = h / np.linalg.norm(h) if np.linalg.norm(h) > 0.05 else np.array([1.0, 0.0])
        return np.array([p[0] + prof.aside_m * u[0], p[1] + prof.aside_m * u[1], m.floor_z_m + prof.aside_height_m])

    def aside(self, now_s: float, P: np.ndarray, p: np.ndarray):
        prof = self.profile
        leg = rest_to_rest(P, self.aside_target(P, p), prof.takeoff_speed_m_s, prof.max_acc_m_s2)
        return ShiftedRef(leg, now_s), now_s + leg.duration_s

    def brake(self, now_s: float, P: np.ndarray, V: np.ndarray, period_s: float):
        """The hold a failsafe flies from a moving vehicle at ``P`` [m], ``V`` [m/s]: a
        :class:`BrakeReference` of the horizontal velocity over the fewest whole periods
        ``period_s`` of the cable pendulum that keep it within ``max_acc``, at ``P``'s height (a vertical motion is
        stopped where it is, as a hold at ``P`` does: a descent carried on could meet the floor
        or the load); a hold at ``P`` when the vehicle is (nearly) at rest horizontally, its
        velocity is not known, or the stop would end outside the geofence or within
        :data:`BRAKE_FENCE_MARGIN_M` of it (the hold at ``P`` then stops it short)."""
        prof, m = self.profile, self.mission
        speed = math.hypot(float(V[0]), float(V[1])) if all_finite(V) else math.nan
        if not (all_finite(P) and speed > 0.02):
            return HoldReference(P)
        Vh = np.array([float(V[0]), float(V[1]), 0.0])
        # a whole number of periods: a constant acceleration held for k periods leaves the
        # pendulum no swing of its own (for a time between two, up to 2 a / g rad)
        T = float(period_s) * max(1, math.ceil(speed / prof.max_acc_m_s2 / float(period_s) - 1e-9))
        ref = BrakeReference(P, Vh, T)
        gf = m.geofence
        if gf is not None and not gf.contains(ref.end_m, BRAKE_FENCE_MARGIN_M):
            return HoldReference(P)
        return ShiftedRef(ref, now_s)

    def descent(self, now_s: float, P: np.ndarray):
        """Vertical descent from P [m] to 5 cm below the floor (landed ends it); None without a
        pose (the command is then open-loop and the descent is planned once it is tracked)."""
        if not all_finite(P):
            return None
        prof = self.profile
        target = np.array([P[0], P[1], self.mission.floor_z_m - 0.05])
        return ShiftedRef(rest_to_rest(P, target, prof.land_speed_m_s, prof.max_acc_m_s2), now_s)

    def aside_then_land(self, now_s: float, P: np.ndarray, p: np.ndarray) -> Piecewise:
        """Beside the set-down load (:meth:`aside_target`), then straight down."""
        m, prof = self.mission, self.profile
        target = self.aside_target(P, p)
        leg1 = rest_to_rest(P, target, prof.takeoff_speed_m_s, prof.max_acc_m_s2)
        t1 = now_s + leg1.duration_s
        leg2 = rest_to_rest(target, np.array([target[0], target[1], m.floor_z_m - 0.05]), prof.land_speed_m_s,
                            prof.max_acc_m_s2)
        return Piecewise([(now_s, ShiftedRef(leg1, now_s)), (t1, ShiftedRef(leg2, t1))])

    # -- slung-load phases -----------------------------------------------------------------
    def handover(self, now_s: float, p: np.ndarray):
        """(load reference, tracking start [s]): the load held where it is at rest, blended
        into the mission's reference (started at the end of the hand-over blend) over at least
        ``blend_in_s`` and 2.5 |distance| / v_max."""
        m, prof = self.mission, self.profile
        t_m0 = now_s + prof.handover_blend_s
        mission_ref = ShiftedRef(m.reference, t_m0)
        dist = float(np.linalg.norm(mission_ref.sample(t_m0).pos_m - p))
        T = max(prof.blend_in_s, 2.5 * dist / prof.max_speed_m_s)
        return BlendRef(HoldReference(p), mission_ref, t_m0, T), t_m0

    @staticmethod
    def hover(now_s: float, load_ref):
        """Blend (4 s) from the current load reference to holding where it is now."""
        last = load_ref.sample(now_s)
        return BlendRef(load_ref, HoldReference(last.pos_m), now_s, 4.0)

    def setdown(self, now_s: float, load_ref):
        """To ``setdown_hover_m`` above the set-down point, then lowered to ``setdown_low_m``."""
        m, prof = self.mission, self.profile
        A = np.array([m.setdown_xy_m[0], m.setdown_xy_m[1], m.floor_z_m + prof.setdown_hover_m])
        low = A.copy()
        low[2] = m.floor_z_m + prof.setdown_low_m
        cur = load_ref.sample(now_s)
        dist = float(np.linalg.norm(cur.pos_m - A))
        T_out = max(6.0, 2.5 * dist / prof.max_speed_m_s + 2.0 * float(np.linalg.norm(cur.vel_m_s)) / prof.max_acc_m_s2)
        t2 = now_s + T_out + 1.0
        lower = rest_to_rest(A, low, prof.lower_speed_m_s, prof.max_acc_m_s2)
        ref = Piecewise([(now_s, BlendRef(load_ref, HoldReference(A), now_s, T_out)), (t2, ShiftedRef(lower, t2))])
        return ref, t2 + lower.duration_s + 1.0
