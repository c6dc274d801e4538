"""The vision-only lab profile and what the bench vehicle's EKF2 makes of the vision it gets:
PX4's rules (mavlink_receiver.cpp, ev_yaw_control.cpp, mode_requirements.cpp), checked on the
pure model, the commander, and the app's pure checks (app.core.px4_lab)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from app.core import px4_lab
from app.core.frames import quat_enu_flu_to_ned_frd, rotmat_from_euler_zyx, rotmat_to_quat
from sim.px4 import commander as C
from sim.px4 import params as P
from sim.px4.ekf2_fusion import HEADING_NOT_STABLE, Ekf2Fusion, PoseFrame, classify_odometry


def view(t, q=(1.0, 0.0, 0.0, 0.0)):
    return C.VehicleView(t_s=t, pos_ned_m=np.array([0.0, 0.0, -0.1]), vel_ned_m_s=np.zeros(3),
                         quat_ned_frd_wxyz=np.asarray(q, dtype=float), rate_frd_rad_s=np.zeros(3), on_ground=True,
                         battery_v=12.4)


def stream_setpoints(cmd, t0, t1, hz=50.0):
    t = t0
    while t <= t1 + 1e-9:
        cmd.on_attitude_target(C.AttitudeTarget(t, 0, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0))
        t += 1.0 / hz


def to_offboard(cmd, t):
    stream_setpoints(cmd, t - 0.5, t)
    return cmd.handle_command(t, mavlink.MAV_CMD_DO_SET_MODE, (1.0, float(C.MainMode.OFFBOARD), 0.0))


# ---------------------------------------------------------------------------- routing (mavlink_receiver.cpp)
@pytest.mark.parametrize("frame,est,expect", [
    (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_ESTIMATOR_TYPE_VISION, PoseFrame.NED),
    (mavlink.MAV_FRAME_LOCAL_ENU, mavlink.MAV_ESTIMATOR_TYPE_VISION, PoseFrame.NED),
    (mavlink.MAV_FRAME_LOCAL_FRD, mavlink.MAV_ESTIMATOR_TYPE_VISION, PoseFrame.FRD),
    (mavlink.MAV_FRAME_LOCAL_FLU, mavlink.MAV_ESTIMATOR_TYPE_VIO, PoseFrame.FRD),
    (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_ESTIMATOR_TYPE_MOCAP, PoseFrame.NONE),  # vehicle_mocap_odometry
    (14, mavlink.MAV_ESTIMATOR_TYPE_VISION, PoseFrame.NONE),  # MAV_FRAME_MOCAP_NED: no position
    (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_ESTIMATOR_TYPE_GPS, PoseFrame.NONE),
])
def test_odometry_is_routed_as_px4_does(frame, est, expect):
    got, why = classify_odometry(frame, est, True)
    assert got == expect
    assert (why == "") == (expect != PoseFrame.NONE)


# ---------------------------------------------------------------------------- the EKF2 model
def test_stock_profile_ignores_vision_and_takes_a_magnetometer_heading():
    ekf = Ekf2Fusion(P.ParamStore(profile="stock"))
    ekf.on_vision(0.0, PoseFrame.NED)
    st = ekf.state(0.1)
    assert not st.ev_pos and not st.local_position  # EKF2_EV_CTRL 0
    assert st.yaw_align and st.heading_source == "magnetometer"
    assert not st.solution_flags & px4_lab.EST_POS_HORIZ_REL
    assert ekf.prearm_failures(0.1) == []  # OFFBOARD with body rates needs the attitude only


def test_lab_profile_aligns_the_heading_only_from_a_ned_pose():
    ned = Ekf2Fusion(P.ParamStore())
    ned.on_vision(0.0, PoseFrame.NED)
    st = ned.state(0.1)
    assert st.yaw_align and st.heading_source == "vision" and st.local_position and st.ev_hgt
    assert px4_lab.EkfSolution(st.solution_flags).ok_for_lab
    frd = Ekf2Fusion(P.ParamStore())
    frd.on_vision(0.0, PoseFrame.FRD)
    st = frd.state(0.1)
    assert st.local_position and st.ev_yaw and not st.yaw_align  # ev_yaw_control.cpp
    assert frd.prearm_failures(0.1) == [HEADING_NOT_STABLE]


def test_vision_fusion_stops_after_the_timeout():
    ekf = Ekf2Fusion(P.ParamStore())
    ekf.on_vision(0.0, PoseFrame.NED)
    assert ekf.state(0.49).local_position
    assert not ekf.state(0.51).local_position and ekf.prearm_failures(0.51) == [HEADING_NOT_STABLE]


def test_reboot_parameters_apply_at_the_next_boot_only():
    store = P.ParamStore(profile="stock")
    ekf = Ekf2Fusion(store)
    store.set("EKF2_MAG_TYPE", 5)
    store.set("SYS_HAS_MAG", 0)
    assert ekf.mag_used  # not rebooted yet
    assert not Ekf2Fusion(store).mag_used
    store.set("EKF2_EV_CTRL", 15)  # not reboot-required: at once
    ekf.on_vision(0.0, PoseFrame.NED)
    assert ekf.state(0.1).local_position


# ---------------------------------------------------------------------------- the commander
def test_hold_is_not_available_without_a_global_position_offboard_arms():
    cmd = C.Commander(P.ParamStore())
    cmd.on_vision(0.0)
    cmd.step(0.004, view(0.0))
    r = cmd.arm()  # in Hold, the boot mode
    assert r.result == mavlink.MAV_RESULT_DENIED and "global position" in r.text
    cmd.pop_status_texts()
    hold = (1.0, float(C.MainMode.AUTO), float(C.AutoSubMode.LOITER))
    assert to_offboard(cmd, 0.4).result == mavlink.MAV_RESULT_ACCEPTED
    cmd.on_vision(0.4)
    assert cmd.arm().result == mavlink.MAV_RESULT_ACCEPTED  # in OFFBOARD: attitude and setpoints suffice
    # armed, Hold cannot run (disarmed PX4 accepts any mode: UserModeIntention::change)
    r = cmd.handle_command(0.4, mavlink.MAV_CMD_DO_SET_MODE, hold)
    assert r.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED and r.text == "Switching to Hold is currently not available"
    assert cmd.nav == C.NavState.OFFBOARD
    cmd.set_global_origin()
    assert cmd.handle_command(0.4, mavlink.MAV_CMD_DO_SET_MODE, hold).result == mavlink.MAV_RESULT_ACCEPTED


def test_offboard_loss_with_hold_selected_lands_without_a_global_position():
    cmd = C.Commander(P.ParamStore({"COM_OBL_RC_ACT": P.OBL_ACT_HOLD}))
    cmd.on_vision(0.0)
    cmd.step(0.004, view(0.0))
    assert to_offboard(cmd, 0.5).result == mavlink.MAV_RESULT_ACCEPTED
    assert cmd.arm().result == mavlink.MAV_RESULT_ACCEPTED
    cmd.on_vision(1.6)
    cmd.step(0.004, view(1.6))  # last setpoint at 0.5 s: lost after COM_OF_LOSS_T = 1 s
    assert cmd.nav == C.NavState.LAND
    assert any("Hold not available" in t for _, t in cmd.pop_status_texts())


def test_a_stock_px4_arms_in_offboard_without_using_the_vision():
    """What makes the app's own checks necessary: PX4 arms, but it has no position."""
    cmd = C.Commander(P.ParamStore(profile="stock"))
    cmd.on_vision(0.0)
    cmd.step(0.004, view(0.0))
    assert to_offboard(cmd, 0.5).result == mavlink.MAV_RESULT_ACCEPTED
    assert cmd.arm().result == mavlink.MAV_RESULT_ACCEPTED
    assert not cmd.vision_ok()


def test_after_a_landing_and_disarm_px4_is_in_offboard_again_and_needs_the_stream():
    """UserModeIntention: Land prevents arming, so after the disarm the mode is the last asked
    one that does not: the app's OFFBOARD (the second flight of a lab's day starts there)."""
    cmd = C.Commander(P.ParamStore())
    cmd.on_vision(0.0)
    cmd.step(0.004, view(0.0))
    assert to_offboard(cmd, 0.5).result == mavlink.MAV_RESULT_ACCEPTED
    assert cmd.arm().result == mavlink.MAV_RESULT_ACCEPTED
    land = (1.0, float(C.MainMode.AUTO), float(C.AutoSubMode.LAND))
    assert cmd.handle_command(0.5, mavlink.MAV_CMD_DO_SET_MODE, land).result == mavlink.MAV_RESULT_ACCEPTED
    assert cmd.disarm(False, "Disarmed by landing").result == mavlink.MAV_RESULT_ACCEPTED
    assert cmd.nav == C.NavState.OFFBOARD
    cmd.on_vision(3.0)
    cmd.step(0.004, view(3.0))
    assert "Arming denied: no offboard setpoints" in cmd.prearm_failures()


def test_not_armable_in_offboard_once_the_setpoints_stop():
    cmd = C.Commander(P.ParamStore())
    cmd.on_vision(0.0)
    cmd.step(0.004, view(0.0))
    assert to_offboard(cmd, 0.5).result == mavlink.MAV_RESULT_ACCEPTED
    cmd.on_vision(2.0)
    cmd.step(0.004, view(2.0))
    assert not cmd.prearm_ok() and "Arming denied: no offboard setpoints" in cmd.prearm_failures()
    stream_setpoints(cmd, 2.0, 2.1)
    assert cmd.prearm_ok()


# ---------------------------------------------------------------------------- the app's checks
def test_profile_check_names_each_misfit_and_accepts_the_lab_profile():
    stock = {s.name: s.default for s in P.PARAM_SPECS}
    bad = {c.name for c in px4_lab.check_profile(stock, 8.0) if not c.ok}
    assert bad == {"EKF2_EV_CTRL", "EKF2_HGT_REF", "EKF2_GPS_CTRL", "EKF2_MAG_TYPE", "SYS_HAS_MAG", "SYS_HAS_GPS"}
    lab = P.ParamStore().snapshot()
    assert all(c.ok for c in px4_lab.check_profile(lab, 8.0))
    # yaw missing from EV_CTRL: named with what to set
    c = {c.name: c for c in px4_lab.check_profile({**lab, "EKF2_EV_CTRL": 7}, 8.0)}["EKF2_EV_CTRL"]
    assert not c.ok and "want 15" in c.text
    # EV_DELAY beyond the measured latency double counts it
    c = {c.name: c for c in px4_lab.check_profile({**lab, "EKF2_EV_DELAY": 40.0}, 8.0)}["EKF2_EV_DELAY"]
    assert not c.ok and c.reboot
    missing = {c.name: c for c in px4_lab.check_profile({}, 8.0)}
    assert not missing["EKF2_EV_CTRL"].ok and "not readable" in missing["EKF2_EV_CTRL"].text


def _mocap_pose(yaw_enu_deg=30.0, roll_deg=0.0):
    q_world = rotmat_to_quat(rotmat_from_euler_zyx(math.radians(roll_deg), 0.0, math.radians(yaw_enu_deg)))
    return np.array([0.4, -0.2, 0.1]), q_world


def test_pose_agreement_passes_for_the_same_pose_in_ned():
    p, q = _mocap_pose()
    ag = px4_lab.pose_agreement([-0.2, 0.4, -0.1], quat_enu_flu_to_ned_frd(q), p, q)
    assert ag.ok and ag.pos_err_m < 1e-12 and abs(ag.yaw_err_deg) < 1e-9 and ag.tilt_err_deg < 1e-6
    assert ag.problems() == []


def test_pose_agreement_catches_a_y_up_qtm_and_swapped_axes_and_a_heading_off():
    p, q = _mocap_pose()
    q_ned = quat_enu_flu_to_ned_frd(q)
    # QTM y up: the mocap attitude is turned 90 degrees about x while PX4's IMU knows gravity
    py, qy = _mocap_pose(roll_deg=90.0)
    ag = px4_lab.pose_agreement([-0.2, 0.4, -0.1], q_ned, p, qy)
    assert not ag.ok and ag.tilt_err_deg == pytest.approx(90.0, abs=1e-6) and "z up" in ag.problems()[0]
    # x and y swapped (position sent as ENU without the frame change)
    ag = px4_lab.pose_agreement([0.4, -0.2, -0.1], q_ned, p, q)
    assert not ag.ok and ag.pos_err_m == pytest.approx(math.hypot(0.6, 0.6)) and "position" in ag.problems()[0]
    # a magnetometer heading 12 degrees off
    _, q12 = _mocap_pose(yaw_enu_deg=30.0 - 12.0)
    ag = px4_lab.pose_agreement([-0.2, 0.4, -0.1], quat_enu_flu_to_ned_frd(q12), p, q)
    assert not ag.ok and ag.yaw_err_deg == pytest.approx(12.0, abs=1e-6) and "heading" in ag.problems()[0]
    assert px4_lab.pose_agreement([math.nan] * 3, q_ned, p, q).pos_err_m == math.inf


def test_vision_euler_angles_rebuild_the_quaternion_px4_uses():
    """VISION_POSITION_ESTIMATE carries Z-Y-X angles; PX4 rebuilds q = Eulerf(roll, pitch, yaw)."""
    rng = np.random.default_rng(4)
    for _ in range(50):
        r, pch, y = rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), rng.uniform(-math.pi, math.pi)
        R = rotmat_from_euler_zyx(r, pch, y)
        got = px4_lab.euler_zyx_of_quat(rotmat_to_quat(R))
        assert np.allclose(rotmat_from_euler_zyx(*got), R, atol=1e-12)


def test_a_pilot_can_switch_to_position_or_land_in_flight_and_position_holds():
    cmd = C.Commander(P.ParamStore())
    cmd.on_vision(0.0)
    cmd.step(0.004, view(0.0))
    assert to_offboard(cmd, 0.5).result == mavlink.MAV_RESULT_ACCEPTED
    assert cmd.arm().result == mavlink.MAV_RESULT_ACCEPTED
    posctl = (1.0, float(C.MainMode.POSCTL), 0.0)
    r = cmd.handle_command(0.5, mavlink.MAV_CMD_DO_SET_MODE, posctl)
    assert r.result == mavlink.MAV_RESULT_ACCEPTED and cmd.nav == C.NavState.POSCTL
    assert cmd.custom_mode == int(C.MainMode.POSCTL) << 16
    cmd.on_vision(0.8)
    cmd.step(0.004, view(0.8))
    cmd.on_vision(1.2)
    r = cmd.handle_command(1.2, mavlink.MAV_CMD_DO_SET_MODE, (1.0, float(C.MainMode.AUTO), float(C.AutoSubMode.LAND)))
    assert r.result == mavlink.MAV_RESULT_ACCEPTED and cmd.nav == C.NavState.LAND


def test_a_few_centimetres_off_may_settle_a_wrong_set_up_may_not():
    PA = px4_lab.PoseAgreement
    assert px4_lab.may_settle(PA(0.09, 0.2, 0.5))        # EKF2 rejecting the vision for a while
    assert not px4_lab.may_settle(PA(0.02, 0.2, 0.5))    # agrees already: nothing to wait for
    assert not px4_lab.may_settle(PA(0.62, 0.1, 0.3))    # PX4 on another origin (a GNSS one)
    assert not px4_lab.may_settle(PA(0.05, 0.1, 89.9))   # QTM y up
    assert not px4_lab.may_settle(PA(0.03, 12.0, 0.3))   # heading from a magnetometer
