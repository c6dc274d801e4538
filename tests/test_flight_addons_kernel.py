"""The flight computer's one-call slung-load command (app.core.controller.flight_addons_kernel,
FlightController.step_floats_addons) equals the functions it stands for, called one after the
other as the flight computer called them: drag_compensated_floats, force_integral_step,
FlightController.step_floats, the anti-windup, drag_feedforward_floats and attitude_setpoint on
U r + drag_ff + F_I."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.core.attitude import attitude_setpoint
from app.core.controller import FlightController
from app.core.flight_addons import drag_compensated_floats, drag_feedforward_floats, force_integral_step
from app.core.params import SystemParams, VehicleLimits
from app.core.reference import CircleReference

S = SystemParams()
CIRCLE = CircleReference((0.0, 0.0, 1.0), 1.0, 10.0)
TOL = 1e-12


def _state(rng, ref, scale):
    p = np.asarray(ref.pos_m) + rng.normal(scale=scale, size=3)
    v = np.asarray(ref.vel_m_s) + rng.normal(scale=scale, size=3)
    n = rng.normal(scale=0.3 * scale, size=3) + (0.0, 0.0, 1.0)
    n /= np.linalg.norm(n)
    w = rng.normal(scale=scale, size=3)
    w -= np.dot(w, n) * n
    P, V = p + S.cable_length_m * n, v + S.cable_length_m * np.cross(w, n)
    return tuple(np.concatenate([p, v, P, V]).tolist())


def _separate(fc, dt, state12, ref15, q, yaw, c_v, mk, rpv, integrate, k_i, i_max, fint, share=0.0, c_vz=None):
    """The pieces as the flight computer called them before they were one kernel call."""
    fi = force_integral_step(np.array(fint), state12[0:3], rpv[0:3], dt, k_i, i_max) if integrate else np.array(fint)
    fo = fc.step_floats(dt, state12, ref15, q, yaw)
    if fo.thrust_limited or fo.tilt_limited:
        fi = np.array(fint)
    d = drag_feedforward_floats(c_v, state12[9:12], 1.0, mk, rpv[3:6], share, c_vz)
    i = fi.tolist()
    U_s, r = fo.thrust_sent_n, fc._r_prev
    F = [(U_s * r[k] + d[k]) + i[k] for k in range(3)]
    U = math.sqrt(F[0] * F[0] + F[1] * F[1] + F[2] * F[2])
    att = attitude_setpoint(U, (F[0] / U, F[1] / U, F[2] / U), yaw, q, fc.attitude_gains, fc.limits,
                            fc.thrust_model, fc._rdot)
    return fo, F, [d[k] + i[k] for k in range(3)], U, att, i


@pytest.mark.parametrize("jit", [True, False])
@pytest.mark.parametrize("scale,limits,saturates", [(0.05, VehicleLimits(), False), (0.6, VehicleLimits(), False),
                                                    (0.3, VehicleLimits(tilt_max_rad=0.15), True),
                                                    (0.3, VehicleLimits(thrust_max_n=15.0), True)])
def test_one_call_equals_the_pieces_one_after_the_other(jit, scale, limits, saturates):
    rng = np.random.default_rng(11)
    a, b = FlightController(S, limits=limits, jit=jit), FlightController(S, limits=limits, jit=jit)
    fint = (0.02, -0.01, 0.0)
    saturated = 0
    for k in range(60):
        t = 0.004 * k
        ref = CIRCLE.sample(t)
        ref15 = drag_compensated_floats(ref, 0.3)
        rpv = ref.floats()[0:6]
        state12 = _state(rng, ref, scale)
        q = tuple((np.array([1.0, 0.0, 0.0, 0.0]) + rng.normal(scale=0.1, size=4)).tolist())
        yaw = float(rng.uniform(-math.pi, math.pi))
        integrate = k % 5 != 0
        share = (0.0, 0.4, 1.0)[k % 3]  # the drag feed-forward's reference share
        c_vz = (None, 0.7)[(k // 3) % 2]  # the vertical coefficient: the same one, or learnt apart
        fo1, F1, ff1, U1, att1, i1 = _separate(a, 0.004, state12, ref15, q, yaw, 0.05, 0.4, rpv, integrate, 0.8,
                                               0.3, fint, share, c_vz)
        # the load-drag compensation in the kernel (odd steps) or done before (even steps)
        if k % 2:
            fo2, ad = b.step_floats_addons(0.004, state12, ref.floats(), q, yaw, 0.05, 0.4, rpv, integrate, 0.8, 0.3,
                                           fint, 0.3, share, c_vz)
        else:
            fo2, ad = b.step_floats_addons(0.004, state12, ref15, q, yaw, 0.05, 0.4, rpv, integrate, 0.8, 0.3, fint,
                                           drag_ref_share=share, drag_vertical_n_s_m=c_vz)
        np.testing.assert_allclose(fo2.control.raw, fo1.control.raw, rtol=0, atol=TOL)
        assert b.b_hat_n == pytest.approx(a.b_hat_n, abs=TOL)
        np.testing.assert_allclose(ad[0:3], F1, rtol=0, atol=TOL)
        np.testing.assert_allclose(ad[3:6], ff1, rtol=0, atol=TOL)
        assert ad[6] == pytest.approx(U1, abs=TOL) and ad[7] == 1.0 and ad[18] == 1.0
        np.testing.assert_allclose(ad[8:11], att1.rate_sp_frd_rad_s, rtol=0, atol=TOL)
        np.testing.assert_allclose(ad[11:14], (att1.thrust_norm, att1.attitude_error_rad, att1.tilt_rad),
                                   rtol=0, atol=TOL)
        np.testing.assert_allclose(ad[14:17], i1, rtol=0, atol=TOL)
        limited = fo1.thrust_limited or fo1.tilt_limited
        saturated += limited
        assert ad[17] == (1.0 if integrate and not limited else 0.0)
        fint = tuple(i1)
    if saturates:
        assert 0 < saturated < 60  # both branches of the anti-windup were exercised


def test_a_non_finite_state_is_reported_not_flown():
    fc = FlightController(S)
    ref = CIRCLE.sample(0.0)
    state12 = (math.nan,) + (0.0,) * 7 + (1.5,) + (0.0,) * 3
    with pytest.raises(Exception) as exc:
        fc.step_floats_addons(0.004, state12, ref.floats(), (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, ref.floats()[0:6],
                              True, 0.8, 0.3, (0.0, 0.0, 0.0))
    assert "non-finite input" in str(exc.value)
    assert fc.b_hat_n == 0.0 and fc._have_prev == 0.0  # state untouched
