"""Per-phase motion planning (app.core.flight_planning.PhasePlanner): every leg starts where
the vehicle (or the load reference) is, at rest, ends at rest where the phase needs it, stays
within the profile's speed, and its segment ends no earlier than the leg."""

from __future__ import annotations

import numpy as np
import pytest

from app.core.flight_planning import LIFTOFF_STOP_S, Piecewise, PhasePlanner
from app.core.mission import mission_from_dict
from app.core.reference import HoldReference

MISSION = mission_from_dict({"reference": {"kind": "circle", "center_m": [0.0, 0.0, 1.2], "radius_m": 0.5,
                                           "rev_per_s": 0.1, "duration_s": 20.0}, "setdown_xy_m": [0.4, -0.3]})
PLAN = PhasePlanner(MISSION)
PROF = MISSION.profile
D = 0.5


def _check_leg(ref, t0, t_end, start, end, speed, tol=1e-9):
    s0, s1 = ref.sample(t0), ref.sample(t_end)
    np.testing.assert_allclose(s0.pos_m, start, atol=tol)
    np.testing.assert_allclose(s1.pos_m, end, atol=1e-6)
    for s in (s0, s1):
        assert np.linalg.norm(s.vel_m_s) < 1e-6 and np.linalg.norm(s.acc_m_s2) < 1e-6, "a leg starts and ends at rest"
    ts = np.linspace(t0, t_end, 400)
    vmax = max(float(np.linalg.norm(ref.sample(t).vel_m_s)) for t in ts)
    assert vmax <= speed * (1 + 1e-6), f"leg speed {vmax:.4f} > profile {speed}"


TOL = 0.25
D_MIN, D_MAX = D * (1 - TOL), D * (1 + TOL)


def test_takeoff_goes_to_a_slack_cable_above_the_load():
    P, p = np.array([0.3, 0.1, 0.0]), np.array([0.0, 0.0, 0.0])
    ref, end = PLAN.takeoff(7.0, P, p, D_MIN)
    target = np.array([0.0, 0.0, D_MIN - PROF.slack_margin_m])
    _check_leg(ref, 7.0, end, P, target, PROF.takeoff_speed_m_s)
    ts = np.linspace(7.0, end, 200)
    far = max(float(np.linalg.norm(ref.sample(t).pos_m - p)) for t in ts)
    assert far < D_MIN, "the shortest cable the tolerance allows must still be slack during the take-off"


def test_liftoff_climbs_through_the_cable_tolerance_and_leaves_time_to_give_up():
    floor = MISSION.floor_z_m
    start = np.array([0.0, 0.0, floor + D_MIN - PROF.slack_margin_m])  # where the take-off ends
    ref, end = PLAN.liftoff(2.0, start, D_MIN, D_MAX)
    leg_end = end - 2.0
    top = start + [0, 0, (D_MAX - D_MIN) + PROF.slack_margin_m + PROF.liftoff_height_m + 0.05]
    _check_leg(ref, 2.0, leg_end, start, top, PROF.liftoff_speed_m_s)
    # at the top, the longest cable the tolerance allows holds the load 5 cm above the lift-off height
    assert top[2] - D_MAX - floor == pytest.approx(PROF.liftoff_height_m + 0.05, abs=1e-12)
    # it climbs all the way: no pause before the top (the old climb stopped 5 cm above a taut
    # configured cable and waited)
    ts = np.linspace(2.0 + 0.05 * (leg_end - 2.0), leg_end - 0.05 * (leg_end - 2.0), 200)
    assert min(float(ref.sample(t).vel_m_s[2]) for t in ts) > 0.0


@pytest.mark.parametrize("load_z", [0.101, 0.13, 0.2])
def test_liftoff_stop_blends_the_climb_into_a_hold_with_the_load_5cm_higher(load_z):
    floor = MISSION.floor_z_m
    start = np.array([0.1, -0.2, floor + D_MIN - PROF.slack_margin_m])
    climb, _ = PLAN.liftoff(2.0, start, D_MIN, D_MAX)
    now = 4.0
    P = np.array([0.1, -0.2, floor + load_z + 0.55])  # as measured: the cable taut, 0.55 m
    p = np.array([0.1, -0.2, floor + load_z])
    ref = PLAN.liftoff_stop(now, climb, P, p)
    a, b = ref.sample(now), climb.sample(now)
    for f in ("pos_m", "vel_m_s", "acc_m_s2", "jerk_m_s3", "snap_m_s4"):
        np.testing.assert_allclose(getattr(a, f), getattr(b, f), atol=1e-12)  # no step at the switch
    held = ref.sample(now + LIFTOFF_STOP_S)
    rise = max(0.0, PROF.liftoff_height_m + 0.05 - load_z)
    np.testing.assert_allclose(held.pos_m, [0.1, -0.2, P[2] + rise], atol=1e-12)
    assert np.linalg.norm(held.vel_m_s) < 1e-12 and ref.sample(now + 10.0).pos_m[2] == pytest.approx(P[2] + rise)


def test_release_lowers_the_vehicle_until_the_cable_is_slack():
    p = np.array([0.4, -0.3, MISSION.floor_z_m + 0.06])  # the load held a little above its reference
    P = p + [0.0, 0.0, D]
    ref, end = PLAN.release(3.0, P, p)
    bottom = ref.sample(end).pos_m
    assert bottom[2] <= MISSION.floor_z_m + D - PROF.slack_margin_m, "the load sits on the floor: cable slack"
    assert bottom[2] < P[2] and np.allclose(bottom[:2], P[:2])


@pytest.mark.parametrize("offset", [np.array([0.2, 0.1]), np.array([0.0, 0.0])])
def test_aside_target_is_away_from_the_load_at_the_aside_height(offset):
    p = np.array([0.4, -0.3, MISSION.floor_z_m])
    P = np.array([p[0] + offset[0], p[1] + offset[1], 0.6])
    t = PLAN.aside_target(P, p)
    assert np.linalg.norm(t[:2] - p[:2]) == pytest.approx(PROF.aside_m, rel=1e-12)
    assert t[2] == pytest.approx(MISSION.floor_z_m + PROF.aside_height_m)
    if np.linalg.norm(offset) > 0.05:  # along the vehicle's offset, away from the load
        assert float((t[:2] - p[:2]) @ offset) > 0


def test_descent_ends_below_the_floor_and_needs_a_pose():
    P = np.array([0.1, 0.2, 0.8])
    ref = PLAN.descent(4.0, P)
    s = ref.sample(100.0)
    assert s.pos_m[2] < MISSION.floor_z_m and np.allclose(s.pos_m[:2], P[:2])
    assert PLAN.descent(4.0, np.array([np.nan, 0.0, 1.0])) is None


def test_aside_then_land_lands_beside_the_load():
    P, p = np.array([0.4, -0.3, 0.8]), np.array([0.4, -0.3, MISSION.floor_z_m])
    ref = PLAN.aside_then_land(0.0, P, p)
    end = ref.sample(100.0).pos_m
    assert np.linalg.norm(end[:2] - p[:2]) == pytest.approx(PROF.aside_m) and end[2] < MISSION.floor_z_m
    np.testing.assert_allclose(ref.sample(0.0).pos_m, P, atol=1e-12)


def test_handover_starts_the_load_at_rest_and_joins_the_mission():
    p = np.array([0.1, 0.0, 0.6])
    ref, t_track = PLAN.handover(10.0, p)
    assert t_track == pytest.approx(10.0 + PROF.handover_blend_s)
    s0 = ref.sample(10.0)
    np.testing.assert_allclose(s0.pos_m, p, atol=1e-12)
    assert np.linalg.norm(s0.vel_m_s) < 1e-12
    T = max(PROF.blend_in_s, 2.5 * float(np.linalg.norm(MISSION.reference.sample(0.0).pos_m - p)) / PROF.max_speed_m_s)
    t = t_track + T + 1.0
    np.testing.assert_allclose(ref.sample(t).pos_m, MISSION.reference.sample(t - t_track).pos_m, atol=1e-9)


def test_hover_holds_where_the_reference_was():
    ref, _ = PLAN.handover(0.0, np.array([0.1, 0.0, 0.6]))
    here = ref.sample(20.0).pos_m
    h = PLAN.hover(20.0, ref)
    np.testing.assert_allclose(h.sample(20.0).pos_m, here, atol=1e-12)
    np.testing.assert_allclose(h.sample(30.0).pos_m, here, atol=1e-9)
    assert np.linalg.norm(h.sample(30.0).vel_m_s) < 1e-9


def test_setdown_lowers_the_load_over_the_setdown_point():
    start = HoldReference((0.0, 0.0, 1.2))
    ref, end = PLAN.setdown(5.0, start)
    s = ref.sample(end)
    np.testing.assert_allclose(s.pos_m, [*MISSION.setdown_xy_m, MISSION.floor_z_m + PROF.setdown_low_m], atol=1e-6)
    assert np.linalg.norm(s.vel_m_s) < 1e-6
    np.testing.assert_allclose(ref.sample(5.0).pos_m, (0.0, 0.0, 1.2), atol=1e-12)


def test_piecewise_switches_at_each_start_time():
    a, b = HoldReference((0.0, 0.0, 1.0)), HoldReference((1.0, 0.0, 1.0))
    pw = Piecewise([(0.0, a), (2.0, b)])
    assert pw.sample(1.999).pos_m[0] == 0.0 and pw.sample(2.0).pos_m[0] == 1.0
    assert pw.sample(-1.0).pos_m[0] == 0.0, "before the first start the first piece applies"


def test_brake_stops_a_moving_vehicle_in_a_straight_line_over_the_pendulum_period():
    """The failsafe hold of a moving vehicle: a constant deceleration held for the cable
    pendulum's period (or longer when the profile's acceleration allows no faster stop), the
    position and velocity continuous, at rest at the end."""
    from app.core.flight_planning import BrakeReference
    from app.core.mission import ShiftedRef

    pl = PLAN
    P, V = np.array([0.2, -0.1, 1.2]), np.array([0.6, 0.8, 0.0])  # 1 m/s
    period = 1.42
    ref = pl.brake(10.0, P, V, period)
    assert isinstance(ref, ShiftedRef) and isinstance(ref.ref, BrakeReference)
    T = max(period, 1.0 / PROF.max_acc_m_s2)
    s0 = ref.sample(10.0)
    np.testing.assert_allclose(s0.pos_m, P, atol=1e-12)
    np.testing.assert_allclose(s0.vel_m_s, V, atol=1e-12)
    np.testing.assert_allclose(s0.acc_m_s2, -V / T, atol=1e-12)  # against the motion, not with it
    end = ref.sample(10.0 + T + 1e-9)
    np.testing.assert_allclose(end.pos_m, P + 0.5 * T * V, atol=1e-9)
    assert np.linalg.norm(end.vel_m_s) == 0.0 and np.linalg.norm(end.acc_m_s2) == 0.0
    # the velocity falls linearly along V's own line, the position is its integral
    for tau in np.linspace(0.0, T, 9):
        s = ref.sample(10.0 + tau)
        np.testing.assert_allclose(s.vel_m_s, V * (1.0 - tau / T), atol=1e-12)
        np.testing.assert_allclose(s.pos_m, P + V * tau - 0.5 * V / T * tau * tau, atol=1e-12)
    # a vertical motion is not carried on (a descent could meet the floor): held at P's height
    down = pl.brake(10.0, P, V + np.array([0.0, 0.0, -0.4]), period).ref
    np.testing.assert_array_equal(down.V0, V)
    np.testing.assert_allclose(down.end_m, P + 0.5 * T * V, atol=1e-12)
    assert all(down.sample(t).pos_m[2] == P[2] for t in np.linspace(0.0, T + 1.0, 7))
    assert isinstance(pl.brake(0.0, P, np.array([0.0, 0.0, -0.5]), period), HoldReference)
    # a stop faster than the profile's acceleration allows is stretched to whole periods
    fast = pl.brake(0.0, P, V, 0.3).ref
    assert fast.T_s == pytest.approx(0.3 * 5) and fast.T_s >= 1.0 / PROF.max_acc_m_s2  # 1.25 s -> 5 periods


def test_brake_holds_where_it_is_at_rest_without_a_velocity_or_at_the_geofence():
    pl = PLAN
    P = np.array([0.0, 0.0, 1.0])
    for V in (np.zeros(3), np.array([0.01, 0.0, 0.0]), np.array([np.nan, 0.0, 0.0])):
        ref = pl.brake(0.0, P, V, 1.42)
        assert isinstance(ref, HoldReference) and np.array_equal(ref.point_m, P)
    # a stop that would end past the geofence: hold at P (stopped short, inside it)
    hi = MISSION.geofence.max_m
    P_edge = np.array([hi[0] - 0.8, 0.0, 1.0])  # the stop (0.71 m) would end 9 cm from the fence
    ref = pl.brake(0.0, P_edge, np.array([1.0, 0.0, 0.0]), 1.42)
    assert isinstance(ref, HoldReference) and np.array_equal(ref.point_m, P_edge)
