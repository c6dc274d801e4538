"""The comparison controllers: the ZV input shaper (app.core.shaper), the cable feed-forward
p* + d n*, and the load-unaware PX4 cascade's hover thrust with the load
(app.core.vehicle_control)."""

import math

import numpy as np
import pytest
from helpers import central_difference

from app.core.feasibility import equilibrium
from app.core.params import SystemParams
from app.core.reference import CircleReference, RefSample, WaypointReference
from app.core.shaper import CableFeedForwardRef, ShapedRef, pendulum_frequency_rad_s, zv_impulses
from app.core.vehicle_control import PX4_BASELINE_GAINS, VehicleGains, VehiclePositionController

G = 9.81


class _Step:
    """Position step of 1 m in x at t = 0 (derivatives 0)."""

    def sample(self, t):
        z = np.zeros(3)
        return RefSample(np.array([1.0 if t >= 0.0 else 0.0, 0.0, 0.0]), z, z, z, z)


def _residual_amplitude(u_of_t, w, t_end, dt=1e-3):
    """Swing amplitude after the input of the linear pendulum x'' = -w^2 (x - u(t)), from rest
    at 0 (semi-implicit Euler; amplitude of x - u from the energy at the end)."""
    x = v = 0.0
    n = int(t_end / dt)
    for i in range(n):
        t = i * dt
        v += -w * w * (x - u_of_t(t)) * dt
        x += v * dt
    e = x - u_of_t(n * dt)
    return math.hypot(e, v / w)


@pytest.mark.parametrize("d_m", [0.5, 0.3])
def test_zv_impulses_sum_to_one_and_cancel_the_pendulum_residual(d_m):
    w = pendulum_frequency_rad_s(d_m, G)
    assert w == pytest.approx(math.sqrt(G / d_m))
    (a1, a2), (t1, t2) = zv_impulses(w)
    assert a1 + a2 == pytest.approx(1.0, abs=1e-15)
    assert (a1, a2, t1) == (0.5, 0.5, 0.0) and t2 == pytest.approx(math.pi / w)
    step = _Step()
    causal = ShapedRef(step, ((a1, a2), (t1, t2)), advance_s=0.0)
    T = 6.0 * 2 * math.pi / w
    bare = _residual_amplitude(lambda t: float(step.sample(t).pos_m[0]), w, T)
    shaped = _residual_amplitude(lambda t: float(causal.sample(t).pos_m[0]), w, T)
    assert bare == pytest.approx(1.0, rel=0.01)          # an unshaped step swings by the step
    assert shaped < 0.05 * bare, (shaped, bare)
    # off the design frequency (+30 %) the shaper is no longer exact: it can fail
    off = _residual_amplitude(lambda t: float(causal.sample(t).pos_m[0]), 1.3 * w, T)
    assert off > 0.3 * bare


def test_damped_zv_impulses_sum_to_one():
    (a1, a2), (_, t2) = zv_impulses(4.0, 0.1)
    K = math.exp(-0.1 * math.pi / math.sqrt(1 - 0.01))
    assert a1 + a2 == pytest.approx(1.0, abs=1e-15)
    assert a2 / a1 == pytest.approx(K, rel=1e-12)
    assert t2 == pytest.approx(math.pi / (4.0 * math.sqrt(0.99)))


def test_centred_shaper_keeps_a_ramp_in_phase_and_a_circle_shrinks_by_the_cosine():
    w = pendulum_frequency_rad_s(0.5, G)
    imp = zv_impulses(w)
    ref = CircleReference((0.0, 0.0, 1.5), 1.0, 10.0)
    s = ShapedRef(ref, imp)
    assert s.advance_s == pytest.approx(0.5 * math.pi / w)
    om = 2 * math.pi / 10.0
    for t in (0.0, 1.3, 7.7):
        r, p = s.sample(t), ref.sample(t)
        # 0.5 (p(t + h) + p(t - h)) = centre + cos(om h) (p(t) - centre), same for derivatives
        c = math.cos(om * s.advance_s)
        np.testing.assert_allclose(r.pos_m - [0, 0, 1.5], c * (p.pos_m - [0, 0, 1.5]), atol=1e-12)
        np.testing.assert_allclose(r.acc_m_s2, c * p.acc_m_s2, atol=1e-12)


def test_cable_feedforward_is_the_equilibrium_and_its_derivatives_match():
    sysp = SystemParams()
    ref = WaypointReference([(0.0, 0.0, 1.5), (1.0, 0.5, 1.5)], 1.0, 1.0)
    ff = CableFeedForwardRef(ref, sysp.cable_length_m, sysp.gravity_m_s2)
    h = 1e-4
    for t in (0.3, 0.9, 1.6):
        s = ff.sample(t)
        n = equilibrium(ref.sample(t), sysp).n_star
        np.testing.assert_allclose(s.pos_m, ref.sample(t).pos_m + sysp.cable_length_m * n, atol=1e-12)
        fd_v = central_difference(lambda x: ff.sample(x).pos_m, t, h)
        fd_a = central_difference(lambda x: ff.sample(x).vel_m_s, t, h)
        np.testing.assert_allclose(s.vel_m_s, fd_v, atol=1e-5)
        np.testing.assert_allclose(s.acc_m_s2, fd_a, atol=1e-4)


def test_baseline_hover_thrust_carries_the_load_at_zero_integral():
    M, m = 1.442, 0.144
    P = np.array([0.0, 0.0, 2.0])
    ctl = VehiclePositionController(M, m, PX4_BASELINE_GAINS)
    cmd = ctl.step(0.01, P, np.zeros(3), P, acc_m_s2=np.zeros(3), hover_with_load=True)
    np.testing.assert_allclose(ctl.integral, 0.0)
    np.testing.assert_allclose(cmd.force_world_n, [0.0, 0.0, (M + m) * G], rtol=1e-12)
    # an acceleration demand is scaled by M + m (PX4: thrust = hover thrust * (a + g)/g)
    ref_acc = np.array([1.0, 0.0, 0.0])
    cmd = ctl.step(0.01, P, np.zeros(3), P, ref_acc_m_s2=ref_acc, acc_m_s2=np.zeros(3), hover_with_load=True)
    assert cmd.force_world_n[0] == pytest.approx((M + m) * 1.0, rel=1e-12)
    # the load-unaware default (vehicle mass only) asks M a: 10 % less
    old = VehiclePositionController(M, m).step(0.01, P, np.zeros(3), P, ref_acc_m_s2=ref_acc, acc_m_s2=np.zeros(3))
    assert old.force_world_n[0] == pytest.approx(M * 1.0, rel=1e-12)


def test_px4_default_limits():
    g = PX4_BASELINE_GAINS
    assert (g.kp_xy, g.kv_xy, g.ki_xy, g.kd_xy, g.kp_z, g.kv_z, g.ki_z, g.kd_z) == (0.95, 1.8, 0.4, 0.2, 1.0, 4.0, 2.0, 0.0)
    assert (g.max_vel_xy_m_s, g.max_vel_z_up_m_s, g.max_vel_z_m_s) == (12.0, 3.0, 1.5)
    ctl = VehiclePositionController(1.442, 0.144, g, tilt_max_rad=math.radians(45.0))
    far = np.array([100.0, 0.0, 100.0])
    cmd = ctl.step(0.01, np.zeros(3), np.zeros(3), far, acc_m_s2=np.zeros(3), hover_with_load=True)
    assert cmd.vel_sp_m_s[0] == pytest.approx(12.0) and cmd.vel_sp_m_s[2] == pytest.approx(3.0)
    cmd = ctl.step(0.01, np.zeros(3), np.zeros(3), -far, acc_m_s2=np.zeros(3), hover_with_load=True)
    assert cmd.vel_sp_m_s[2] == pytest.approx(-1.5)
    with pytest.raises(ValueError, match="max_vel_z_up_m_s"):
        VehicleGains(max_vel_z_up_m_s=0.0)
