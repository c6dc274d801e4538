"""The phase state machine with synthetic inputs: every transition and failsafe trigger."""

import math

import numpy as np
import pytest

from app.core.phases import Action, Phase, PhaseInputs, PhaseMachine, PhaseParams

D = 0.5
FLOOR = 0.0


def fly(machine, **kw):
    return machine.step(PhaseInputs(**kw))


def machine_in(phase: Phase, **params) -> PhaseMachine:
    m = PhaseMachine(PhaseParams(**params))
    m.phase, m.since_s = phase, 0.0
    return m


AIR = dict(armed=True, landed=False, cable_dist_m=D, load_pos_m=(0, 0, 1.0), vehicle_pos_m=(0, 0, 1.5))


def test_preflight_arms_after_checks_then_takes_off():
    m = PhaseMachine(PhaseParams(preflight_ok_s=0.5))
    d = fly(m, now_s=0.0)
    assert d.phase == Phase.PREFLIGHT and d.action == Action.NONE
    d = fly(m, now_s=0.6)
    assert d.phase == Phase.PREFLIGHT and d.action == Action.ARM
    d = fly(m, now_s=0.7, armed=True)
    assert d.phase == Phase.TAKEOFF and d.entered
    assert m.transitions[-1].reason.startswith("pre-flight checks passed")


def test_infeasible_mission_is_refused_before_takeoff_with_reason():
    m = PhaseMachine(PhaseParams(preflight_timeout_s=1.0))
    for t in (0.0, 0.5, 0.9):
        d = fly(m, now_s=t, preflight_failures=("thrust 31 N above thrust_max_n at t = 3.1 s",))
        assert d.phase == Phase.PREFLIGHT and d.action == Action.NONE  # never asks to arm
    d = fly(m, now_s=1.0, preflight_failures=("thrust 31 N above thrust_max_n at t = 3.1 s",))
    assert d.phase == Phase.REFUSED
    assert "thrust 31 N" in m.failsafe and "pre-flight" in m.failsafe


def test_a_floor_start_the_autopilot_never_arms_is_refused_in_bounded_time():
    m = PhaseMachine(PhaseParams(preflight_ok_s=0.5, preflight_max_s=30.0))
    t = 0.0
    while t < 29.9:
        d = fly(m, now_s=t)  # checks pass, ARM asked, the vehicle never arms
        assert d.phase == Phase.PREFLIGHT
        t += 0.1
    d = fly(m, now_s=30.0)
    assert d.phase == Phase.REFUSED and "the autopilot did not arm" in m.failsafe


def test_untracked_load_blocks_arming():
    m = PhaseMachine(PhaseParams(preflight_timeout_s=1.0))
    assert fly(m, now_s=0.0, load_ok=False).action == Action.NONE
    assert fly(m, now_s=0.8, load_ok=False).action == Action.NONE
    fly(m, now_s=1.1, load_ok=False)
    assert m.phase == Phase.REFUSED and "load not tracked" in m.failsafe


def test_hanging_start_goes_to_settle():
    m = PhaseMachine(PhaseParams(start="hanging"))
    d = fly(m, now_s=0.0, **AIR)
    assert d.phase == Phase.SETTLE


def test_nominal_chain_takeoff_to_done():
    m = machine_in(Phase.TAKEOFF, liftoff_height_m=0.1, settle_s=1.0, handover_blend_s=0.5)
    t = 0.0
    assert fly(m, now_s=t, armed=True, landed=False, segment_done=False, cable_dist_m=0.3).phase == Phase.TAKEOFF
    assert fly(m, now_s=1, armed=True, landed=False, segment_done=True, cable_dist_m=0.4).phase == Phase.LIFTOFF
    # taut but the load still on the floor: stay
    assert fly(m, now_s=2, armed=True, landed=False, cable_dist_m=D, load_pos_m=(0, 0, 0.05)).phase == Phase.LIFTOFF
    assert fly(m, now_s=3, armed=True, landed=False, cable_dist_m=D, load_pos_m=(0, 0, 0.11)).phase == Phase.SETTLE
    # swinging load: no hand-over even after settle_s
    assert fly(m, now_s=4.5, **AIR, load_speed_m_s=0.3).phase == Phase.SETTLE
    fly(m, now_s=4.6, **AIR, load_speed_m_s=0.01)
    assert fly(m, now_s=5.2, **AIR, load_speed_m_s=0.01).phase == Phase.HANDOVER
    assert fly(m, now_s=5.5, **AIR, ux_norm_n=15.0, tension_cmd_n=1.4).phase == Phase.HANDOVER
    assert fly(m, now_s=5.8, **AIR, ux_norm_n=15.0, tension_cmd_n=1.4).phase == Phase.TRACK
    assert fly(m, now_s=9, **AIR, ux_norm_n=15.0, tension_cmd_n=1.4, segment_done=True).phase == Phase.SETDOWN
    assert fly(m, now_s=12, **AIR, ux_norm_n=15.0, tension_cmd_n=1.4, segment_done=True).phase == Phase.RELEASE
    # still taut: stay in release
    assert fly(m, now_s=13, **AIR).phase == Phase.RELEASE
    d = fly(m, now_s=14, armed=True, landed=False, cable_dist_m=0.35)
    assert d.phase == Phase.ASIDE
    assert fly(m, now_s=15, armed=True, landed=False, segment_done=True, cable_dist_m=0.3).phase == Phase.LAND
    assert fly(m, now_s=16, armed=True, landed=False, cable_dist_m=0.3).phase == Phase.LAND
    d = fly(m, now_s=17, armed=True, landed=True, cable_dist_m=0.3)
    assert d.phase == Phase.DONE and d.action == Action.DISARM
    assert m.failsafe is None
    names = [tr.to_phase for tr in m.transitions]
    assert names == [Phase.LIFTOFF, Phase.SETTLE, Phase.HANDOVER, Phase.TRACK, Phase.SETDOWN, Phase.RELEASE,
                     Phase.ASIDE, Phase.LAND, Phase.DONE]
    assert all(tr.reason for tr in m.transitions)


def test_track_without_landing_ends_in_hover():
    m = machine_in(Phase.TRACK, land_after=False)
    assert fly(m, now_s=1, **AIR, ux_norm_n=15.0, tension_cmd_n=1.4, segment_done=True).phase == Phase.HOVER


def test_liftoff_fails_safe_if_load_never_lifts():
    m = machine_in(Phase.LIFTOFF)
    d = fly(m, now_s=5, armed=True, landed=False, cable_dist_m=D, load_pos_m=(0, 0, 0.0), segment_done=True)
    assert d.phase == Phase.FAILSAFE_LAND and "did not lift off" in m.failsafe


def test_release_fails_safe_if_cable_stays_taut():
    m = machine_in(Phase.RELEASE)
    assert fly(m, now_s=5, **AIR, segment_done=True).phase == Phase.FAILSAFE_LAND


@pytest.mark.parametrize("phase", [Phase.TAKEOFF, Phase.TRACK, Phase.HOLD, Phase.LAND])
def test_vehicle_pose_lost_asks_autopilot_to_land(phase):
    m = machine_in(phase)
    d = fly(m, now_s=1, **{**AIR, "ux_norm_n": 15.0}, vehicle_ok=False, vehicle_age_s=0.2)
    assert d.phase == Phase.FAILSAFE_LAND and d.action == Action.LAND
    assert "vehicle pose lost" in m.failsafe and "0.200" in m.failsafe
    # the land request is repeated while the pose is missing, then the landing ends it
    assert fly(m, now_s=2, **AIR, vehicle_ok=False).action == Action.LAND
    d = fly(m, now_s=3, armed=True, landed=True, vehicle_ok=False)
    assert d.phase == Phase.DONE and d.action == Action.DISARM


def test_operator_abort_lands():
    m = machine_in(Phase.TRACK)
    d = fly(m, now_s=1, **AIR, ux_norm_n=15.0, tension_cmd_n=1.4, abort=True)
    assert d.phase == Phase.FAILSAFE_LAND and m.failsafe == "operator abort"


def test_abort_on_the_ground_refuses():
    m = PhaseMachine()
    assert fly(m, now_s=0, abort=True).phase == Phase.REFUSED


def test_load_lost_in_track_holds_then_lands_after_timeout():
    m = machine_in(Phase.TRACK, hold_timeout_s=5.0)
    d = fly(m, now_s=1, **AIR, ux_norm_n=15.0, tension_cmd_n=1.4, load_ok=False, load_age_s=0.2)
    assert d.phase == Phase.HOLD and "load lost" in m.failsafe
    assert fly(m, now_s=5.9, **AIR).phase == Phase.HOLD
    d = fly(m, now_s=6.0, **AIR)
    assert d.phase == Phase.FAILSAFE_LAND and "hold timeout" in m.reason
    assert "load lost" in m.failsafe  # the first cause is kept


def test_load_lost_before_handover_lands():
    m = machine_in(Phase.SETTLE)
    assert fly(m, now_s=1, **AIR, load_ok=False).phase == Phase.FAILSAFE_LAND


def test_slack_cable_must_persist_before_hold():
    m = machine_in(Phase.TRACK, slack_tol_m=0.03, slack_persist_s=0.1)
    slack = {**AIR, "cable_dist_m": D - 0.05, "ux_norm_n": 15.0, "tension_cmd_n": 1.4}
    assert fly(m, now_s=1.00, **slack).phase == Phase.TRACK
    assert fly(m, now_s=1.05, **slack).phase == Phase.TRACK
    # a single taut sample resets the timer
    assert fly(m, now_s=1.06, **{**slack, "cable_dist_m": D}).phase == Phase.TRACK
    assert fly(m, now_s=1.10, **slack).phase == Phase.TRACK
    assert fly(m, now_s=1.21, **slack).phase == Phase.HOLD
    assert "cable slack" in m.failsafe


def test_low_commanded_tension_holds():
    m = machine_in(Phase.TRACK, tension_min_frac=0.25, slack_persist_s=0.1)
    low = {**AIR, "ux_norm_n": 15.0, "tension_cmd_n": 0.2 * 0.144 * 9.81}
    fly(m, now_s=1.0, **low)
    assert fly(m, now_s=1.1, **low).phase == Phase.HOLD and "tension too low" in m.failsafe


def test_geofence_breach_lands():
    m = machine_in(Phase.TRACK)
    d = fly(m, now_s=1, **AIR, ux_norm_n=15.0, tension_cmd_n=1.4, geofence_breach="vehicle x = 3.2 m > 3.0 m")
    assert d.phase == Phase.FAILSAFE_LAND and "geofence" in m.failsafe and "3.2" in m.failsafe


def test_setpoint_out_of_limits_must_persist():
    m = machine_in(Phase.TRACK, setpoint_persist_s=0.3)
    bad = {**AIR, "ux_norm_n": 15.0, "tension_cmd_n": 1.4, "setpoint_violation": "tilt 41 deg > 35 deg"}
    assert fly(m, now_s=1.0, **bad).phase == Phase.TRACK
    assert fly(m, now_s=1.2, **bad).phase == Phase.TRACK
    assert fly(m, now_s=1.3, **bad).phase == Phase.HOLD and "tilt 41" in m.failsafe


@pytest.mark.parametrize("ux, ok", [(0.5, True), (math.nan, True), (15.0, False)])
def test_numerical_failure_in_slung_phase_holds(ux, ok):
    m = machine_in(Phase.TRACK)
    d = fly(m, now_s=1, **AIR, ux_norm_n=ux, tension_cmd_n=1.4, numeric_ok=ok)
    assert d.phase == Phase.HOLD and "numerical failure" in m.failsafe


def test_numerical_failure_in_vehicle_phase_lands_by_autopilot():
    m = machine_in(Phase.TAKEOFF)
    d = fly(m, now_s=1, armed=True, landed=False, numeric_ok=False)
    assert d.phase == Phase.FAILSAFE_LAND and d.action == Action.LAND


def test_bad_params_name_the_field():
    with pytest.raises(ValueError, match="slack_tol_m"):
        PhaseParams(slack_tol_m=-1.0)
    with pytest.raises(ValueError, match="start"):
        PhaseParams(start="roof")


@pytest.mark.parametrize("phase", [Phase.LAND, Phase.FAILSAFE_LAND])
def test_the_touchdown_is_handed_to_the_autopilot_below_the_handoff_height(phase):
    # PX4 reports "landed" only from its land detector (its land mode, or idle thrust): the
    # flight code's own descent asks for the autopilot's land mode for the last part
    m = machine_in(phase, floor_z_m=0.2, land_handoff_height_m=0.2)
    for z, want in ((1.0, Action.NONE), (0.41, Action.NONE), (0.39, Action.LAND), (0.3, Action.LAND)):
        d = fly(m, now_s=1, armed=True, landed=False, cable_dist_m=0.3, vehicle_pos_m=(0, 0, z))
        assert d.phase == phase and d.action == want, (z, d)
    d = fly(m, now_s=2, armed=True, landed=True, cable_dist_m=0.3, vehicle_pos_m=(0, 0, 0.3))
    assert d.phase == Phase.DONE and d.action == Action.DISARM
    # not once disarmed, and not in the other vehicle-only phases at the same height
    assert fly(machine_in(phase), now_s=1, armed=False, landed=False, vehicle_pos_m=(0, 0, 0.1)).action == Action.NONE
    assert fly(machine_in(Phase.ASIDE), now_s=1, armed=True, landed=False, cable_dist_m=0.3,
               vehicle_pos_m=(0, 0, 0.1)).action == Action.NONE


def test_refused_hand_over_lands_as_soon_as_the_load_has_settled():
    # the identification is decided when the load has settled: land then, not after a hold
    why = "identification out of tolerance: cable length 0.650 m ... (identified cable 0.650 m, load mass 0.144 kg)"
    m = machine_in(Phase.SETTLE, settle_s=2.0, settle_max_s=6.0, hold_timeout_s=10.0)
    for t in np.arange(0.0, 2.0, 0.1):  # still settling: no decision yet
        assert fly(m, now_s=float(t), **AIR, load_speed_m_s=0.01, handover_refusal=why).phase == Phase.SETTLE
    d = fly(m, now_s=2.0, **AIR, load_speed_m_s=0.01, handover_refusal=why)
    assert d.phase == Phase.FAILSAFE_LAND and d.entered
    assert m.failsafe.startswith("hand-over refused: " + why)
    assert [tr.to_phase for tr in m.transitions] == [Phase.FAILSAFE_LAND]  # no HOLD on the way
    # a load that keeps swinging: decided (and refused) when overdue, on a taut cable
    m = machine_in(Phase.SETTLE, settle_s=2.0, settle_max_s=6.0)
    assert fly(m, now_s=5.9, **AIR, load_speed_m_s=0.5, handover_refusal=why).phase == Phase.SETTLE
    assert fly(m, now_s=6.0, **AIR, load_speed_m_s=0.5, handover_refusal=why).phase == Phase.FAILSAFE_LAND


def test_liftoff_needs_the_cable_measured_taut_within_its_tolerance():
    # the load up, but the vehicle closer to it than the shortest cable the tolerance allows:
    # not carried by the cable (held, or a bad measurement): no lift-off
    m = machine_in(Phase.LIFTOFF, cable_length_m=D, cable_tolerance_frac=0.25, taut_tol_m=0.02)
    up = dict(armed=True, landed=False, load_pos_m=(0, 0, 0.15))
    assert fly(m, now_s=1, **up, cable_dist_m=D * 0.75 - 0.03).phase == Phase.LIFTOFF
    assert fly(m, now_s=2, **up, cable_dist_m=math.nan).phase == Phase.LIFTOFF
    # a cable 20 % shorter or longer than configured, measured taut: lifted off
    for dist in (0.8 * D, 1.2 * D):
        m = machine_in(Phase.LIFTOFF, cable_length_m=D, cable_tolerance_frac=0.25)
        d = fly(m, now_s=1, **up, cable_dist_m=dist)
        assert d.phase == Phase.SETTLE and f"{dist:.3f} m" in m.reason


def test_no_liftoff_and_no_handover_on_a_load_predicted_through_a_gap():
    """A load hidden while it is lifted is predicted on the model (the configured cable): that
    prediction neither lifts it off nor settles it; the measurement, once back, does."""
    m = machine_in(Phase.LIFTOFF, cable_length_m=D, cable_tolerance_frac=0.25)
    up = dict(armed=True, landed=False, load_pos_m=(0, 0, 0.15), cable_dist_m=D)
    for t in np.arange(0.0, 1.4, 0.1):
        assert fly(m, now_s=float(t), **up, load_measured=False).phase == Phase.LIFTOFF
    assert fly(m, now_s=1.4, **up).phase == Phase.SETTLE
    # still hidden when the climb ends: the failsafe says why
    m = machine_in(Phase.LIFTOFF, cable_length_m=D, cable_tolerance_frac=0.25)
    d = fly(m, now_s=5.0, **up, load_measured=False, segment_done=True)
    assert d.phase == Phase.FAILSAFE_LAND and "load not measured by the end of the climb" in m.reason
    m = machine_in(Phase.SETTLE, settle_s=2.0, settle_max_s=20.0, liftoff_height_m=0.1)
    still = {**AIR, "load_speed_m_s": 0.001}
    for t in np.arange(0.0, 4.0, 0.1):  # still, clear, taut, past settle_s: but predicted
        assert fly(m, now_s=float(t), **still, load_measured=False).phase == Phase.SETTLE
    assert fly(m, now_s=4.0, **still).phase == Phase.SETTLE  # measured still from here: 0.5 s of it
    assert fly(m, now_s=4.6, **still).phase == Phase.HANDOVER
    # overdue (past settle_max_s on a taut cable): the hand-over waits for a measurement too
    m = machine_in(Phase.SETTLE, settle_s=2.0, settle_max_s=6.0, liftoff_height_m=0.1)
    swinging = {**AIR, "load_speed_m_s": 0.3}
    for t in np.arange(0.0, 8.0, 0.1):
        assert fly(m, now_s=float(t), **swinging, load_measured=False).phase == Phase.SETTLE
    assert fly(m, now_s=8.0, **swinging).phase == Phase.HANDOVER


def test_no_handover_before_the_load_is_measured_clear_of_the_floor():
    m = machine_in(Phase.SETTLE, settle_s=2.0, settle_max_s=6.0, liftoff_height_m=0.1)
    low = {**AIR, "load_pos_m": (0, 0, 0.06), "load_speed_m_s": 0.01}
    for t in np.arange(0.0, 5.95, 0.1):
        assert fly(m, now_s=float(t), **low).phase == Phase.SETTLE  # still and taut, but low
    d = fly(m, now_s=6.0, **low)
    assert d.phase == Phase.FAILSAFE_LAND and "not clear" in m.failsafe and "0.060 m" in m.failsafe
    # the same load 0.1 m up hands over once settled
    m = machine_in(Phase.SETTLE, settle_s=2.0, settle_max_s=6.0, liftoff_height_m=0.1)
    for t in np.arange(0.0, 2.05, 0.1):
        d = fly(m, now_s=float(t), **{**low, "load_pos_m": (0, 0, 0.12)})
    assert d.phase == Phase.HANDOVER
