"""Attitude layer and thrust model: the commanded FRD rates, fed back through the rigid-body
kinematics, bring the attitude to R_d(r, yaw); the thrust model inverts PX4's curve."""

import math

import numpy as np
import pytest

from app.core import frames as F
from app.core.attitude import attitude_setpoint
from app.core.params import AttitudeGains, ThrustModelParams, VehicleLimits
from app.core.thrust_model import from_hover_throttle, thrust_force_n, thrust_norm

GAINS = AttitudeGains(k_roll_pitch_1_s=6.0, k_yaw_1_s=4.0)
LIM = VehicleLimits(rate_max_rad_s=10.0)
TM = ThrustModelParams(thrust_max_n=32.0, curve_factor=0.3)


def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def _integrate_q(q, w_flu, dt):
    """q' = q (x) (0, w)/2 for body rates w (FLU), exact for constant w over dt."""
    a = np.linalg.norm(w_flu) * dt
    if a == 0:
        return q
    axis = w_flu / np.linalg.norm(w_flu)
    dq = np.concatenate([[math.cos(a / 2)], math.sin(a / 2) * axis])
    return F.quat_normalize(F.quat_mul(q, dq))


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_rates_drive_attitude_to_desired(seed):
    rng = np.random.default_rng(seed)
    r = _unit([rng.normal(scale=0.3), rng.normal(scale=0.3), 1.0])
    yaw = rng.uniform(-math.pi, math.pi)
    q = F.rotmat_to_quat(F.rotmat_from_euler_zyx(rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6),
                                                  rng.uniform(-math.pi, math.pi)))
    dt = 0.002
    for _ in range(2000):
        sp = attitude_setpoint(15.0, r, yaw, q, GAINS, LIM, TM)
        q = _integrate_q(q, F.frd_to_flu(sp.rate_sp_frd_rad_s), dt)
    R = F.quat_to_rotmat(q)
    np.testing.assert_allclose(R[:, 2], r, atol=1e-6)            # thrust axis along r
    c = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    assert _unit(np.cross(R[:, 2], c)) @ R[:, 1] > 0.99999         # heading
    assert sp.attitude_error_rad < 1e-5
    assert sp.tilt_rad == pytest.approx(math.acos(r[2]), abs=1e-12)


def test_sign_of_the_rate_command_in_frd():
    """Vehicle rolled right (about FLU +x) of a level desired attitude: the command is to roll
    back, i.e. a negative FLU x rate, which is a negative FRD x rate too; a nose-down pitch error
    (FLU +y) needs a positive FLU y rate, i.e. negative FRD y."""
    th = 0.05
    q_roll = F.rotmat_to_quat(F.rotmat_from_euler_zyx(th, 0.0, 0.0))
    sp = attitude_setpoint(15.0, [0, 0, 1], 0.0, q_roll, GAINS, LIM, TM)
    assert sp.rate_sp_frd_rad_s[0] == pytest.approx(-6.0 * math.sin(th), rel=1e-9)
    assert abs(sp.rate_sp_frd_rad_s[1]) < 1e-12 and abs(sp.rate_sp_frd_rad_s[2]) < 1e-12
    q_pitch = F.rotmat_to_quat(F.rotmat_from_euler_zyx(0.0, th, 0.0))
    sp = attitude_setpoint(15.0, [0, 0, 1], 0.0, q_pitch, GAINS, LIM, TM)
    # FLU command -k sin(th) about +y  ->  FRD y = +k sin(th)
    assert sp.rate_sp_frd_rad_s[1] == pytest.approx(6.0 * math.sin(th), rel=1e-9)


def test_feed_forward_tracks_a_turning_thrust_axis():
    """r turns about world x at 1 rad/s; starting aligned, the FF term keeps the tracking error
    tiny, whereas without it the error is the proportional-loop lag (rate / k)."""
    wr = 1.0

    def r_at(t):
        return np.array([0.0, -math.sin(0.3 * math.sin(wr * t)), math.cos(0.3 * math.sin(wr * t))])

    def run(use_ff):
        q = F.rotmat_to_quat(np.column_stack([[1, 0, 0], np.cross(r_at(0), [1, 0, 0]), r_at(0)]))
        dt, worst = 0.001, 0.0
        for k in range(3000):
            t = k * dt
            h = 1e-6
            rdot = (r_at(t + h) - r_at(t - h)) / (2 * h) if use_ff else np.zeros(3)
            sp = attitude_setpoint(15.0, r_at(t), 0.0, q, GAINS, LIM, TM, rdot_world_1_s=rdot)
            worst = max(worst, sp.attitude_error_rad)
            q = _integrate_q(q, F.frd_to_flu(sp.rate_sp_frd_rad_s), dt)
        return worst

    with_ff, without = run(True), run(False)
    assert with_ff < 2e-3
    assert without > 10 * with_ff


def test_rate_limit_and_thrust_normalization():
    q = F.rotmat_to_quat(F.rotmat_from_euler_zyx(1.2, 0.0, 0.0))
    sp = attitude_setpoint(15.0, [0, 0, 1], 0.0, q, GAINS, VehicleLimits(rate_max_rad_s=2.0), TM)
    assert np.abs(sp.rate_sp_frd_rad_s).max() <= 2.0 + 1e-12
    assert thrust_force_n(sp.thrust_norm, TM) == pytest.approx(15.0, rel=1e-12)


def test_thrust_model_round_trip_and_hover_calibration():
    for fac in (0.0, 0.3, 1.0):
        tm = ThrustModelParams(thrust_max_n=30.0, curve_factor=fac)
        for u in np.linspace(0.0, 1.0, 11):
            assert thrust_norm(thrust_force_n(u, tm), tm) == pytest.approx(u, abs=1e-12)
        assert thrust_norm(-1.0, tm) == 0.0 and thrust_norm(99.0, tm) == 1.0
    tm = from_hover_throttle(0.49, 15.56, curve_factor=0.3)
    assert thrust_norm(15.56, tm) == pytest.approx(0.49, abs=1e-12)
    with pytest.raises(ValueError, match="hover_throttle"):
        from_hover_throttle(1.2, 15.0)


def test_bad_attitude_input_is_refused():
    with pytest.raises(ValueError, match="non-finite"):
        attitude_setpoint(15.0, [0, 0, math.nan], 0.0, [1, 0, 0, 0], GAINS, LIM, TM)
    with pytest.raises(ValueError, match="zero"):
        attitude_setpoint(15.0, [0, 0, 1], 0.0, [0, 0, 0, 0], GAINS, LIM, TM)


def test_compiled_attitude_layer_equals_the_python_source():
    """attitude_setpoint runs the numba-compiled kernel; the same source run as Python gives
    the same rates, thrust, error angle and tilt at random attitudes, directions and rates
    (including the degenerate r along the yaw heading, which takes the body y axis)."""
    from app.core.attitude import attitude_kernel

    rng = np.random.default_rng(7)
    cases = [((1.0, 0.0, 0.0), 0.0)] + [(tuple(rng.normal(size=3)), float(rng.uniform(-math.pi, math.pi)))
                                        for _ in range(300)]
    for r, yaw in cases:
        q = rng.normal(size=4)
        rd = rng.normal(size=3)
        U = float(rng.uniform(0.0, 40.0))
        sp = attitude_setpoint(U, r, yaw, q, GAINS, LIM, TM, rdot_world_1_s=rd)
        py = attitude_kernel(U, *r, yaw, *q.tolist(), *rd.tolist(), 0.0, GAINS.k_roll_pitch_1_s, GAINS.k_yaw_1_s,
                             LIM.rate_max_rad_s, TM.thrust_max_n, TM.curve_factor)
        assert np.allclose(sp.rate_sp_frd_rad_s, py[0:3], rtol=0, atol=1e-12)
        assert abs(sp.thrust_norm - py[3]) <= 1e-12
        assert abs(sp.attitude_error_rad - py[4]) <= 1e-9 and abs(sp.tilt_rad - py[5]) <= 1e-9
