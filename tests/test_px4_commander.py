"""Commander, parameters and position control of the bench vehicle, on their own (no sockets).

The MAVLink behaviour against the real MAVSDK is in ``test_px4_mavsdk.py``; here the logic's
contracts: encodings, refusals with reasons, offboard rules, failsafe, land detector, and the
position controller's sign conventions.
"""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from app.core.frames import quat_to_rotmat, rotmat_from_euler_zyx, rotmat_to_quat
from sim.px4 import commander as C
from sim.px4.ekf2_fusion import VISION_TIMEOUT_S
from sim.px4 import params as P
from sim.px4.position_control import NedState, PositionController, PosSetpoint, attitude_from_thrust_dir, attitude_rates


def view(t, z_ned=-0.1, on_ground=True, vel=(0.0, 0.0, 0.0), q=(1.0, 0.0, 0.0, 0.0), batt=12.4):
    return C.VehicleView(t, np.array([0.0, 0.0, z_ned]), np.array(vel, float), np.array(q, float), np.zeros(3), on_ground, batt)


def target(t, mask=128, rates=(0.1, -0.2, 0.3), thrust=0.6):
    return C.AttitudeTarget(t, mask, (1.0, 0.0, 0.0, 0.0), rates, thrust)


def stream(cmd: C.Commander, t0: float, t1: float, hz: float = 50.0, **kw):
    t = t0
    while t <= t1 + 1e-9:
        cmd.on_attitude_target(target(t, **kw))
        t += 1.0 / hz


def commander(store: P.ParamStore | None = None) -> C.Commander:
    """A commander of a lab that has set a global origin (PX4's Hold, the boot mode here, needs
    a global position: tests/test_px4_ekf2_lab.py covers a lab without one)."""
    cmd = C.Commander(store if store is not None else P.ParamStore())
    cmd.set_global_origin()
    return cmd


def armed_commander(store: P.ParamStore | None = None) -> C.Commander:
    """A commander with a vision estimate at t = 0, one step on the ground, then armed."""
    cmd = commander(store)
    cmd.on_vision(0.0)
    cmd.step(0.004, view(0.0))
    assert cmd.arm().result == mavlink.MAV_RESULT_ACCEPTED
    return cmd


def enter_offboard(cmd: C.Commander, **kw) -> None:
    """Stream setpoints at 50 Hz over t = 0 .. 1.2 s, then switch to OFFBOARD."""
    stream(cmd, 0.0, 1.2, **kw)
    assert cmd.handle_command(1.2, mavlink.MAV_CMD_DO_SET_MODE, (1.0, 6.0)).result == mavlink.MAV_RESULT_ACCEPTED


# ---------------------------------------------------------------------------- parameters
def test_param_int_encoding_is_bytewise_like_px4():
    s = P.spec("COM_OBL_RC_ACT")
    wire = P.encode_value(s, 5)
    assert struct.pack("<f", wire) == struct.pack("<i", 5)
    assert P.decode_value(s, wire, mavlink.MAV_PARAM_TYPE_INT32) == 5.0
    with pytest.raises(ValueError, match="COM_OBL_RC_ACT"):
        P.decode_value(s, wire, mavlink.MAV_PARAM_TYPE_REAL32)


def test_param_store_validates_and_names_the_field():
    store = P.ParamStore()
    assert store.get("COM_OF_LOSS_T") == 1.0
    assert store.get("COM_OBL_RC_ACT") == P.OBL_ACT_LAND
    with pytest.raises(ValueError, match="COM_OF_LOSS_T"):
        store.set("COM_OF_LOSS_T", -1.0)
    with pytest.raises(ValueError, match="COM_OBL_RC_ACT"):
        store.set("COM_OBL_RC_ACT", 4.5)
    with pytest.raises(KeyError, match="NOPE"):
        store.get("NOPE")
    assert store.set("COM_OF_LOSS_T", 0.5) == 0.5 and store.get("COM_OF_LOSS_T") == 0.5


def test_battery_remaining_is_linear_per_cell():
    store = P.ParamStore()
    assert store.battery_remaining(3 * 3.5) == pytest.approx(0.0)
    assert store.battery_remaining(3 * 4.05) == pytest.approx(1.0)
    assert store.battery_remaining(3 * (3.5 + 0.55 / 2)) == pytest.approx(0.5)


# ---------------------------------------------------------------------------- modes and arming
def test_mode_encoding_matches_px4():
    cmd = commander()
    assert cmd.nav == C.NavState.HOLD
    assert cmd.custom_mode == (3 << 24) | (4 << 16)
    assert cmd.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not cmd.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED


def test_arming_refused_without_vision_with_reason_and_allowed_with_it():
    cmd = commander()
    cmd.step(0.004, view(0.0))
    r = cmd.arm()
    texts = [t for _, t in cmd.pop_status_texts()]
    # no vision: no heading (the vision-only lab profile has no magnetometer), no position for Hold
    assert r.result == mavlink.MAV_RESULT_DENIED and r.text == "Preflight Fail: heading estimate not stable"
    assert "Arming denied: Hold needs a global position" in texts
    assert not cmd.armed
    cmd.on_vision(0.01)
    cmd.step(0.004, view(0.02))
    assert cmd.arm().result == mavlink.MAV_RESULT_ACCEPTED and cmd.armed
    assert cmd.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED


def test_arming_refused_on_low_battery_and_when_tilted_force_arm_skips_checks():
    cmd = commander()
    cmd.on_vision(0.0)
    cmd.step(0.004, view(0.0, batt=3 * 3.55))
    assert "battery" in cmd.arm().text
    tilted = rotmat_to_quat(rotmat_from_euler_zyx(math.radians(40), 0.0, 0.0))
    cmd.step(0.004, view(0.01, q=tilted))
    assert "tilted" in cmd.arm().text
    r = cmd.handle_command(0.02, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1.0, C.FORCE_MAGIC))
    assert r.result == mavlink.MAV_RESULT_ACCEPTED and cmd.armed


def test_offboard_available_while_the_last_setpoint_is_younger_than_com_of_loss_t():
    """PX4's OffboardChecks: available iff a setpoint arrived less than COM_OF_LOSS_T ago; no
    minimum stream age (a 1.0 s pre-stream, or even one setpoint, is enough)."""
    store = P.ParamStore()
    loss_t = store.get("COM_OF_LOSS_T")
    cmd = commander(store)
    cmd.on_vision(0.0)
    cmd.step(0.004, view(0.0))
    set_offboard = (1.0, float(C.MainMode.OFFBOARD), 0.0)
    set_hold = (1.0, float(C.MainMode.AUTO), float(C.AutoSubMode.LOITER))
    assert cmd.handle_command(0.0, mavlink.MAV_CMD_DO_SET_MODE, set_offboard).result == mavlink.MAV_RESULT_DENIED
    assert any("no setpoint stream" in t for _, t in cmd.pop_status_texts())
    cmd.on_attitude_target(target(0.0))
    cmd.on_vision(loss_t - 0.02)
    cmd.step(0.004, view(loss_t - 0.01))
    assert cmd.offboard_available()
    assert cmd.handle_command(loss_t - 0.01, mavlink.MAV_CMD_DO_SET_MODE, set_offboard).result == mavlink.MAV_RESULT_ACCEPTED
    assert cmd.nav == C.NavState.OFFBOARD and cmd.custom_mode == 6 << 16
    assert cmd.handle_command(loss_t - 0.01, mavlink.MAV_CMD_DO_SET_MODE, set_hold).result == mavlink.MAV_RESULT_ACCEPTED
    cmd.step(0.004, view(loss_t + 0.01))  # the setpoint is now older than COM_OF_LOSS_T
    assert not cmd.offboard_available()
    assert cmd.handle_command(loss_t + 0.01, mavlink.MAV_CMD_DO_SET_MODE, set_offboard).result == mavlink.MAV_RESULT_DENIED
    assert cmd.nav == C.NavState.HOLD
    # A 1.0 s pre-stream at 100 Hz, as measured on PX4 v1.17 SITL: accepted at its end.
    stream(cmd, 2.0, 3.0, hz=100.0)
    cmd.step(0.004, view(3.0))
    assert cmd.handle_command(3.0, mavlink.MAV_CMD_DO_SET_MODE, set_offboard).result == mavlink.MAV_RESULT_ACCEPTED


def test_after_an_offboard_loss_landing_and_disarm_the_mode_is_offboard_again():
    """PX4 v1.17: the failsafe ends with the disarm and the requested mode (OFFBOARD) shows."""
    store = P.ParamStore({"COM_DISARM_LAND": 0.5})
    cmd = armed_commander(store)
    enter_offboard(cmd)
    cmd.step(0.004, view(1.25, z_ned=-1.0, on_ground=False))
    cmd.step(0.004, view(2.3, z_ned=-1.0, on_ground=False))
    assert cmd.nav == C.NavState.LAND and cmd.failsafe_active
    t = 2.4
    while t < 8.0 and cmd.armed:
        cmd.step(0.01, view(t, z_ned=-0.1, on_ground=True))
        t += 0.01
    assert not cmd.armed and not cmd.failsafe_active
    assert cmd.nav == C.NavState.OFFBOARD and cmd.custom_mode == 6 << 16
    assert not cmd.offboard_available()  # no setpoints: re-arming in OFFBOARD is refused
    cmd.on_vision(t)
    r = cmd.arm()
    assert r.result == mavlink.MAV_RESULT_DENIED and "no offboard setpoints" in r.text


def test_land_descent_speed_profile_is_px4s():
    """PX4 FlightTaskAuto: math::gradual(height, ALT2, ALT1, MPC_LAND_SPEED, MPC_Z_V_AUTO_DN)."""
    store = P.ParamStore()
    assert store.get("MPC_LAND_SPEED") == 0.7 and store.get("MPC_Z_V_AUTO_DN") == 1.5
    assert store.get("MPC_LAND_ALT1") == 10.0 and store.get("MPC_LAND_ALT2") == 5.0
    cmd = commander(store)
    for h, v in ((0.0, 0.7), (1.0, 0.7), (5.0, 0.7), (7.5, 1.1), (10.0, 1.5), (30.0, 1.5)):
        assert cmd.land_speed_m_s(h) == pytest.approx(v, abs=1e-12), h
    # ALT1 below ALT2: PX4 raises ALT1 to ALT2 (a step at ALT2)
    store.set("MPC_LAND_ALT1", 2.0)
    assert cmd.land_speed_m_s(4.99) == pytest.approx(0.7) and cmd.land_speed_m_s(5.01) == pytest.approx(1.5)


def test_setpoint_applied_only_in_offboard_with_type_mask_rules():
    cmd = armed_commander()
    stream(cmd, 0.0, 1.2, rates=(0.1, -0.2, 0.3), thrust=0.3)
    out = cmd.step(0.004, view(1.2))
    assert out.thrust_norm == pytest.approx(P.ParamStore().get("MPC_THR_MIN"))  # Hold on ground: idle
    assert cmd.handle_command(1.2, mavlink.MAV_CMD_DO_SET_MODE, (1.0, 6.0)).result == mavlink.MAV_RESULT_ACCEPTED
    out = cmd.step(0.004, view(1.21))
    np.testing.assert_allclose(out.rate_frd_rad_s, [0.1, -0.2, 0.3])
    assert out.thrust_norm == pytest.approx(0.3)
    cmd.on_attitude_target(target(1.22, mask=128 | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE, rates=(0.4, 0.5, 0.6), thrust=0.35))
    out = cmd.step(0.004, view(1.23))
    np.testing.assert_allclose(out.rate_frd_rad_s, [0.4, 0.5, 0.0])
    # Roll-rate ignored and attitude ignored: nothing usable, PX4 keeps the previous setpoint.
    cmd.on_attitude_target(target(1.24, mask=128 | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE, rates=(9.0, 9.0, 9.0)))
    out = cmd.step(0.004, view(1.25))
    np.testing.assert_allclose(out.rate_frd_rad_s, [0.4, 0.5, 0.0])
    assert cmd.stats.setpoints_rejected == 1


def test_offboard_loss_lands_then_regains_when_setpoints_return():
    store = P.ParamStore()
    cmd = armed_commander(store)
    enter_offboard(cmd)
    cmd.pop_status_texts()
    cmd.step(0.004, view(1.25, z_ned=-2.0, on_ground=False))
    loss_t = store.get("COM_OF_LOSS_T")
    cmd.step(0.004, view(1.2 + loss_t - 0.01, z_ned=-2.0, on_ground=False))
    assert cmd.nav == C.NavState.OFFBOARD
    cmd.step(0.004, view(1.2 + loss_t + 0.01, z_ned=-2.0, on_ground=False))
    assert cmd.nav == C.NavState.LAND and cmd.failsafe_active
    assert any("Offboard lost" in t and "Land" in t for _, t in cmd.pop_status_texts())
    stream(cmd, 2.3, 3.4)
    assert cmd.nav == C.NavState.OFFBOARD and not cmd.failsafe_active


def test_offboard_loss_hold_when_selected():
    store = P.ParamStore({"COM_OBL_RC_ACT": P.OBL_ACT_HOLD})
    cmd = armed_commander(store)
    enter_offboard(cmd)
    cmd.step(0.004, view(1.3, z_ned=-2.0, on_ground=False))
    cmd.on_vision(2.29)
    out = cmd.step(0.004, view(2.3, z_ned=-2.0, on_ground=False))
    assert cmd.nav == C.NavState.HOLD and cmd.custom_mode == (3 << 24) | (4 << 16)
    assert cmd.armed and cmd.failsafe_active
    assert any("Offboard lost" in t and "failsafe Hold" in t for _, t in cmd.pop_status_texts())
    # ATTITUDE_TARGET now echoes the position controller's setpoint (attitude + rates + thrust).
    e = cmd.echo_target
    assert e.type_mask == 0 and e.thrust_norm == pytest.approx(out.thrust_norm)
    np.testing.assert_allclose(e.rate_frd_rad_s, out.rate_frd_rad_s)
    assert abs(math.sqrt(sum(c * c for c in e.q_ned_frd_wxyz)) - 1.0) < 1e-9


def test_disarm_in_air_refused_kill_accepted():
    cmd = armed_commander()
    cmd.step(0.004, view(0.1, z_ned=-1.0, on_ground=False))
    assert not cmd.landed
    r = cmd.handle_command(0.1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (0.0, 0.0))
    assert r.result == mavlink.MAV_RESULT_DENIED and "not landed" in r.text and cmd.armed
    r = cmd.handle_command(0.1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (0.0, C.FORCE_MAGIC))
    assert r.result == mavlink.MAV_RESULT_ACCEPTED and not cmd.armed
    out = cmd.step(0.004, view(0.11, z_ned=-1.0, on_ground=False))
    assert not out.armed and out.thrust_norm == 0.0


def test_preflight_auto_disarm_after_com_disarm_prflt():
    store = P.ParamStore({"COM_DISARM_PRFLT": 3.0})
    cmd = armed_commander(store)
    cmd.step(0.004, view(2.9))
    assert cmd.armed
    cmd.step(0.004, view(3.01))
    assert not cmd.armed
    assert any("preflight" in t for _, t in cmd.pop_status_texts())
    # Once it has taken off, the preflight timer no longer applies: airborne past the limit,
    # and back on the ground (COM_DISARM_LAND off) it stays armed.
    store = P.ParamStore({"COM_DISARM_PRFLT": 3.0, "COM_DISARM_LAND": -1.0})
    cmd = armed_commander(store)
    cmd.step(0.004, view(1.0, z_ned=-1.0, on_ground=False))
    cmd.step(0.004, view(4.0, z_ned=-1.0, on_ground=False))
    t = 4.0
    while t < 8.0:
        cmd.step(0.01, view(t, z_ned=-0.1, on_ground=True))
        t += 0.01
    assert cmd.landed and cmd.armed
    assert not any("preflight" in t for _, t in cmd.pop_status_texts())


def test_land_detector_and_disarm_by_landing():
    store = P.ParamStore({"COM_DISARM_LAND": 1.0})
    cmd = armed_commander(store)
    cmd.step(0.004, view(0.1, z_ned=-1.0, on_ground=False))
    assert cmd.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR
    cmd.handle_command(0.1, mavlink.MAV_CMD_NAV_LAND, ())
    assert cmd.landed_state == mavlink.MAV_LANDED_STATE_LANDING
    t = 0.2
    while t < 5.0 and cmd.armed:
        cmd.step(0.01, view(t, z_ned=-0.1, on_ground=True))
        t += 0.01
    texts = [x for _, x in cmd.pop_status_texts()]
    assert "Landing detected" in texts and "Disarmed by landing" in texts
    # ramp (1 s) + detector (0.5 s) + COM_DISARM_LAND (1 s), after ground contact at 0.2 s
    assert t == pytest.approx(0.2 + C.LAND_THRUST_RAMP_S + C.LAND_DETECT_S + 1.0, abs=0.4)


# ---------------------------------------------------------------------------- position control
def test_thrust_direction_to_attitude_keeps_yaw_and_body_z():
    for yaw in (0.0, 0.7, -2.5):
        z = np.array([0.2, -0.1, 1.0])
        z /= np.linalg.norm(z)
        R = quat_to_rotmat(attitude_from_thrust_dir(z, yaw))
        np.testing.assert_allclose(R[:, 2], z, atol=1e-12)
        # x axis projected on the horizontal plane points along the yaw.
        assert math.atan2(R[1, 0], R[0, 0]) == pytest.approx(yaw, abs=1e-9)


def test_attitude_rates_sign_each_axis():
    store = P.ParamStore()
    for axis in range(3):
        ang = [0.0, 0.0, 0.0]
        ang[axis] = 0.1
        q_sp = rotmat_to_quat(rotmat_from_euler_zyx(*ang))
        rate = attitude_rates(np.array([1.0, 0, 0, 0]), q_sp, store)
        assert rate[axis] > 0.0
        assert np.all(np.abs(np.delete(rate, axis)) < 1e-9)


def test_position_controller_pushes_towards_the_setpoint():
    store = P.ParamStore()
    pc = PositionController(store)
    st = NedState(np.zeros(3), np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3))
    hover = store.get("MPC_THR_HOVER")
    # Setpoint 1 m north: pitch down (nose down, negative pitch rate in FRD) to accelerate north.
    out = pc.update(0.004, st, PosSetpoint(np.array([1.0, 0.0, 0.0]), np.zeros(3), 0.0))
    assert out.rate_frd_rad_s[1] < 0.0 and abs(out.rate_frd_rad_s[0]) < 1e-9
    # Setpoint 1 m east: roll right (positive roll rate FRD).
    out = pc.update(0.004, st, PosSetpoint(np.array([0.0, 1.0, 0.0]), np.zeros(3), 0.0))
    assert out.rate_frd_rad_s[0] > 0.0
    # Setpoint 1 m up (NED z = -1): more than hover thrust; down: less.
    pc.reset()
    assert pc.update(0.004, st, PosSetpoint(np.array([0.0, 0.0, -1.0]), np.zeros(3), 0.0)).thrust_norm > hover
    pc.reset()
    assert pc.update(0.004, st, PosSetpoint(np.array([0.0, 0.0, 1.0]), np.zeros(3), 0.0)).thrust_norm < hover


def test_vision_loss_in_hold_lands_but_not_in_offboard_body_rates():
    cmd = armed_commander()
    cmd.on_vision(0.1)
    cmd.step(0.004, view(0.1, z_ned=-1.0, on_ground=False))
    cmd.step(0.004, view(0.104, z_ned=-1.0, on_ground=False))
    assert cmd.nav == C.NavState.HOLD
    cmd.step(0.004, view(0.1 + VISION_TIMEOUT_S + 0.01, z_ned=-1.0, on_ground=False))
    assert cmd.nav == C.NavState.LAND
    assert any("no position estimate" in t for _, t in cmd.pop_status_texts())
    # OFFBOARD with body rates needs no position: vision loss changes nothing there.
    cmd2 = armed_commander()
    stream(cmd2, 0.0, 3.0)
    cmd2.handle_command(1.2, mavlink.MAV_CMD_DO_SET_MODE, (1.0, 6.0))
    cmd2.step(0.004, view(2.9, z_ned=-1.0, on_ground=False))
    cmd2.step(0.004, view(3.0, z_ned=-1.0, on_ground=False))
    assert cmd2.nav == C.NavState.OFFBOARD


def test_offboard_attitude_setpoint_turns_into_rates_towards_it():
    cmd = armed_commander()
    mask_rates_ignored = mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
    q_sp = rotmat_to_quat(rotmat_from_euler_zyx(0.2, -0.1, 0.0))
    t = 0.0
    while t <= 1.2:
        cmd.on_attitude_target(C.AttitudeTarget(t, mask_rates_ignored, tuple(q_sp), (9.0, 9.0, 9.0), 0.5))
        t += 0.02
    assert cmd.handle_command(1.2, mavlink.MAV_CMD_DO_SET_MODE, (1.0, 6.0)).result == mavlink.MAV_RESULT_ACCEPTED
    out = cmd.step(0.004, view(1.21))
    assert out.rate_frd_rad_s[0] > 0.5 and out.rate_frd_rad_s[1] < -0.2  # roll right, pitch down
    assert out.thrust_norm == pytest.approx(0.5)


def test_non_finite_setpoints_and_commands_are_rejected_not_flown():
    cmd = commander()
    cmd.on_vision(0.0)
    cmd.step(0.004, view(0.0))
    assert cmd.handle_command(0.0, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (math.nan, 0.0)).result == mavlink.MAV_RESULT_DENIED
    cmd.arm()
    enter_offboard(cmd, rates=(0.1, 0.0, 0.0), thrust=0.4)
    cmd.on_attitude_target(target(1.21, rates=(math.nan, 0.0, 0.0), thrust=0.9))
    cmd.on_attitude_target(target(1.22, rates=(0.0, 0.0, 0.0), thrust=math.inf))
    out = cmd.step(0.004, view(1.23))
    np.testing.assert_allclose(out.rate_frd_rad_s, [0.1, 0.0, 0.0])
    assert out.thrust_norm == pytest.approx(0.4)
    assert cmd.stats.setpoints_rejected == 2
    assert any("rejected" in t for _, t in cmd.pop_status_texts())
    # A NaN yaw rate is fine when the yaw rate is ignored.
    cmd.on_attitude_target(target(1.24, mask=128 | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE, rates=(0.2, 0.0, math.nan), thrust=0.5))
    out = cmd.step(0.004, view(1.25))
    np.testing.assert_allclose(out.rate_frd_rad_s, [0.2, 0.0, 0.0])


@pytest.mark.parametrize("param1", [math.nan, math.inf, 5.0, 0.5, 2.0, -1.0, 1.0000001])
def test_arm_disarm_with_param1_other_than_0_or_1_is_denied_with_a_reason(param1):
    """PX4 arms only for param1 = 1 and disarms only for 0; anything else (NaN, 5, 0.5) is
    'Unsupported ARM_DISARM param', denied and announced, the vehicle's state unchanged."""
    cmd = commander()
    cmd.on_vision(0.0)
    cmd.step(0.004, view(0.0))
    assert not cmd.prearm_failures()  # param1 = 1 would arm now
    res = cmd.handle_command(0.0, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (param1, 0.0))
    assert res.result == mavlink.MAV_RESULT_DENIED and not cmd.armed
    texts = [t for sev, t in cmd.pop_status_texts() if sev <= mavlink.MAV_SEVERITY_CRITICAL]
    assert texts == [res.text] and res.text.startswith("Unsupported ARM_DISARM param")
    assert len(res.text) <= 50  # fits one STATUSTEXT
    assert cmd.handle_command(0.0, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1.0, 0.0)).result == mavlink.MAV_RESULT_ACCEPTED
    assert cmd.armed
    # ... and armed, the same values do not disarm either (nor does the force magic help)
    res = cmd.handle_command(0.0, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (param1, float(C.FORCE_MAGIC)))
    assert res.result == mavlink.MAV_RESULT_DENIED and cmd.armed
    assert cmd.handle_command(0.0, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (0.0, 0.0)).result == mavlink.MAV_RESULT_ACCEPTED
    assert not cmd.armed


# ---------------------------------------------------------------------------- EKF2 model
def test_ekf_model_lags_by_its_delay_and_scatters_by_its_sigmas():
    """Fed a truth moving at 1 m/s north, the model's position is the truth ``delay_s`` ago
    plus a zero-mean error of standard deviation ``pos_sigma_m`` (60 s at 250 Hz: about 240
    correlation times, so the sample std is within +/- 20 %); attitude error ~ its sigmas."""
    from app.core.frames import quat_angle_between
    from sim.px4.ekf_model import EkfModelParams, VisionEkfModel

    prm = EkfModelParams(delay_s=0.02, pos_sigma_m=0.002, vel_sigma_m_s=0.02)
    model = VisionEkfModel(prm, seed=3)
    dt = 0.004
    err, verr, aerr = [], [], []
    q = np.array([1.0, 0.0, 0.0, 0.0])
    for k in range(15000):
        t = k * dt
        truth = C.VehicleView(t, np.array([1.0 * t, 0.0, -1.0]), np.array([1.0, 0.0, 0.0]), q, np.zeros(3), False, 12.0)
        est = model.update(truth)
        assert est.t_s == t and est.on_ground is False and est.battery_v == 12.0
        if t > prm.delay_s:
            err.append(est.pos_ned_m - np.array([1.0 * (t - prm.delay_s), 0.0, -1.0]))
            verr.append(est.vel_ned_m_s - truth.vel_ned_m_s)
            aerr.append(quat_angle_between(est.quat_ned_frd_wxyz, q))
    err, verr = np.array(err), np.array(verr)
    assert np.all(np.abs(err.mean(axis=0)) < 0.3 * prm.pos_sigma_m)
    np.testing.assert_allclose(err.std(axis=0), prm.pos_sigma_m, rtol=0.2)
    np.testing.assert_allclose(verr.std(axis=0), prm.vel_sigma_m_s, rtol=0.2)
    # angle of a 3-axis Gaussian rotation vector: rms = sqrt(2 tilt^2 + yaw^2)
    rms = math.sqrt(float(np.mean(np.square(aerr))))
    assert rms == pytest.approx(math.sqrt(2 * prm.tilt_sigma_rad**2 + prm.yaw_sigma_rad**2), rel=0.3)
    # no error, no delay: the truth itself
    exact = VisionEkfModel(EkfModelParams(delay_s=0.0, pos_sigma_m=0.0, vel_sigma_m_s=0.0, tilt_sigma_rad=0.0,
                                          yaw_sigma_rad=0.0))
    for k in range(5):
        truth = C.VehicleView(k * dt, np.array([k * 0.1, 2.0, -1.0]), np.array([0.5, 0.0, 0.0]), q, np.zeros(3), False, 12.0)
        est = exact.update(truth)
        np.testing.assert_array_equal(est.pos_ned_m, truth.pos_ned_m)
        np.testing.assert_array_equal(est.vel_ned_m_s, truth.vel_ned_m_s)
    with pytest.raises(ValueError, match="delay_s"):
        EkfModelParams(delay_s=-0.1)
    with pytest.raises(ValueError, match="tau_pos_s"):
        EkfModelParams(tau_pos_s=0.0)
