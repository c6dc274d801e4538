"""app.core.attitude_prediction: the mocap attitude turned by the commanded body rates over
its age (exact rotations, FRD -> FLU, the rate loop's lag, the held setpoints' overlaps)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.core.attitude_prediction import CommandedRates
from app.core.frames import quat_mul


def _axis_angle(axis, angle):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.r_[math.cos(angle / 2), math.sin(angle / 2) * a]


def test_constant_roll_rate_turns_by_rate_times_age_after_the_lag():
    cr = CommandedRates(rate_lag_s=0.02)
    for k in range(30):  # 250 Hz, 0.5 rad/s about body x (FRD x = FLU x)
        cr.record(k * 0.004, (0.5, 0.0, 0.0))
    now = 29 * 0.004
    q = cr.predict((1.0, 0.0, 0.0, 0.0), now - 0.010, now)
    np.testing.assert_allclose(q, _axis_angle((1, 0, 0), 0.5 * 0.010), atol=1e-12)


def test_frd_pitch_and_yaw_rates_are_flu_minus_y_and_minus_z_and_compose_on_the_body_side():
    q0 = _axis_angle((0, 0, 1), math.radians(90.0))  # yawed 90 deg in ENU
    cr = CommandedRates(rate_lag_s=0.0)
    cr.record(0.0, (0.0, 0.4, -0.2))  # FRD pitch +0.4, yaw -0.2 -> FLU (0, -0.4, +0.2)
    q = cr.predict(q0, 0.0, 0.05)
    w_flu = np.array([0.0, -0.4, 0.2])
    ang = np.linalg.norm(w_flu) * 0.05
    expected = quat_mul(q0, _axis_angle(w_flu, ang))
    np.testing.assert_allclose(q, expected, atol=1e-12)


def test_only_the_overlap_of_each_held_setpoint_with_the_shifted_window_counts():
    cr = CommandedRates(rate_lag_s=0.004)
    cr.record(0.000, (1.0, 0.0, 0.0))
    cr.record(0.004, (2.0, 0.0, 0.0))
    cr.record(0.008, (-3.0, 0.0, 0.0))
    # window [0.002, 0.012] - lag 0.004 = [-0.002, 0.008]: 1 rad/s for 0.004 s, 2 rad/s for 0.004 s
    q = cr.predict((1.0, 0.0, 0.0, 0.0), 0.002, 0.012)
    np.testing.assert_allclose(q, _axis_angle((1, 0, 0), 0.004 + 0.008), atol=1e-12)
    # the last setpoint is held up to the window's end
    q = cr.predict((1.0, 0.0, 0.0, 0.0), 0.012, 0.020)
    np.testing.assert_allclose(q, _axis_angle((1, 0, 0), -3.0 * 0.008), atol=1e-12)


def test_nothing_recorded_empty_window_or_bad_input_leave_the_attitude_as_given():
    q0 = (0.9, 0.1, -0.2, 0.3)
    cr = CommandedRates()
    assert cr.predict(q0, 0.0, 0.01) == q0
    cr.record(0.0, (1.0, 1.0, 1.0))
    assert cr.predict(q0, 0.01, 0.01) == q0
    cr.record(0.004, (math.nan, 0.0, 0.0))  # not kept: the first setpoint stays held
    # window [0, 0.03] - 0.02 s of lag: (1, 1, 1) FRD held over [0, 0.01]
    w_flu = np.array([1.0, -1.0, -1.0])
    expected = quat_mul(np.asarray(q0), _axis_angle(w_flu, np.linalg.norm(w_flu) * 0.01))
    np.testing.assert_allclose(cr.predict(q0, 0.0, 0.03), expected, atol=1e-12)
    with pytest.raises(ValueError, match="rate_lag_s"):
        CommandedRates(rate_lag_s=-0.01)


def test_a_clock_that_goes_back_starts_the_history_again():
    cr = CommandedRates(rate_lag_s=0.0)
    cr.record(1.0, (5.0, 0.0, 0.0))
    cr.record(0.0, (1.0, 0.0, 0.0))
    q = cr.predict((1.0, 0.0, 0.0, 0.0), 0.0, 0.01)
    np.testing.assert_allclose(q, _axis_angle((1, 0, 0), 0.01), atol=1e-12)


def test_attitude_to_fly_prefers_a_usable_autopilot_estimate_then_the_predicted_mocap_one():
    from app.core.attitude_prediction import attitude_to_fly

    rates = CommandedRates(rate_lag_s=0.0)
    rates.record(0.0, (1.0, 0.0, 0.0))  # 1 rad/s roll
    mocap = np.array([1.0, 0.0, 0.0, 0.0])
    ap = (0.0, 1.0, 0.0, 0.0)
    assert attitude_to_fly(rates, 0.01, mocap, True, 0.01, ap) == ap
    # unusable autopilot estimates: NaN, too short, not numbers -> the mocap one, predicted
    for bad in ((math.nan, 0.0, 0.0, 1.0), (0.1, 0.0, 0.0, 0.0), (1.0, 0.0, 0.0), ("a", 0, 0, 0)):
        q = attitude_to_fly(rates, 0.01, mocap, True, 0.01, bad)
        assert 2.0 * math.atan2(q[1], q[0]) == pytest.approx(0.01, rel=1e-9), bad
    # not tracked, or too old to predict: the mocap quaternion as it is
    assert attitude_to_fly(rates, 0.01, mocap, False, 0.01) is mocap
    assert attitude_to_fly(rates, 0.2, mocap, True, 0.2) is mocap


def test_through_a_pose_gap_the_autopilots_attitude_telemetry_is_flown_turned_by_the_commanded_rates():
    """The mocap attitude older than MAX_PREDICTION_AGE_S (a pose gap ridden through): PX4's
    attitude telemetry, turned by the body rates commanded since its time; a fresh mocap
    attitude is flown as before (the telemetry ignored); a telemetry older than the limit is
    not flown."""
    from app.core.attitude_prediction import MAX_PREDICTION_AGE_S, CommandedRates, attitude_to_fly

    rates = CommandedRates(rate_lag_s=0.02)
    rates.record(0.0, (1.0, 0.0, 0.0))  # 1 rad/s roll (FRD x = FLU x)
    stale = (math.cos(0.2), 0.0, math.sin(0.2), 0.0)  # the last mocap attitude, 0.4 rad of pitch
    tel = (1.0, 0.0, 0.0, 0.0)
    q = attitude_to_fly(rates, 0.3, stale, True, 0.25, None, tel, 0.25)
    # 0.05 s at 1 rad/s from the telemetry's time: 0.05 rad about +x
    np.testing.assert_allclose(q, (math.cos(0.025), math.sin(0.025), 0.0, 0.0), atol=1e-12)
    # fresh mocap: predicted from the mocap quaternion, the telemetry not used
    q = attitude_to_fly(rates, 0.3, stale, True, 0.05, None, tel, 0.25)
    assert abs(q[2] - math.cos(0.025) * math.sin(0.2)) < 1e-9 and abs(q[1]) > 0.02
    # telemetry older than the limit, or none: the stale mocap quaternion as it is
    assert attitude_to_fly(rates, 0.3, stale, True, 0.25, None, tel, 0.3 - MAX_PREDICTION_AGE_S - 0.01) == stale
    assert attitude_to_fly(rates, 0.3, stale, True, 0.25) == stale
    # the autopilot's estimate (the simulated-time link gives it) still comes first
    assert attitude_to_fly(rates, 0.3, stale, True, 0.25, stale, tel, 0.25) == stale
