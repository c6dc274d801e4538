"""PX4-like rate loop: tracks body-rate steps, FRD sign conventions, anti-windup, mixer limits."""

from __future__ import annotations

import dataclasses as dc

import numpy as np
import pytest

from sim.physics.params import SimParams
from sim.physics.rate_loop import mix
from sim.physics.simulator import InitialCondition, Simulator


@pytest.mark.parametrize("axis, step", [(0, 0.5), (1, 0.5), (2, 0.5), (0, -0.5), (1, -0.5), (2, -0.5)])
def test_rate_step_is_tracked_in_frd(axis, step):
    p = SimParams.default()
    sim = Simulator(p, InitialCondition.hovering(p, pos_m=(0, 0, 20.0)))
    sp = np.zeros(3)
    sp[axis] = step
    sim.set_rate_setpoint(sp, p.hover_thrust_norm())
    rise = {0: 0.15, 1: 0.2, 2: 0.9}[axis]  # yaw authority is small (rotor drag torque)
    sim.run_for(rise)
    frd = sim.state.vehicle_rate_frd_rad_s
    assert abs(frd[axis] - step) < 0.15 * abs(step)
    # yaw: PX4's small yaw I gain (0.1) leaves a slowly decaying overshoot (14 % at 1.8 s)
    settle = 6.0 if axis == 2 else 1.5
    sim.run_for(settle - rise)
    s = sim.state
    frd = s.vehicle_rate_frd_rad_s
    tol = 0.02 if axis == 2 else 0.03
    assert frd[axis] == pytest.approx(step, rel=tol)
    others = [k for k in range(3) if k != axis]
    assert np.max(np.abs(frd[others])) < 0.02 * abs(step)
    # FRD -> FLU: roll unchanged, pitch and yaw flip sign
    flu_sign = (1.0, -1.0, -1.0)[axis]
    assert s.vehicle_rate_flu_rad_s[axis] == pytest.approx(flu_sign * step, rel=tol)


def test_positive_frd_rates_turn_the_vehicle_the_px4_way():
    """Roll + is right side down, pitch + nose up, yaw + clockwise seen from above."""
    p = SimParams.default()
    for axis in range(3):
        sim = Simulator(p, InitialCondition.hovering(p, pos_m=(0, 0, 20.0)))
        sp = np.zeros(3)
        sp[axis] = 0.5
        sim.set_rate_setpoint(sp, p.hover_thrust_norm())
        sim.run_for(0.4 if axis < 2 else 0.6)  # yaw: slower through MC_YAW_TQ_CUTOFF's low-pass
        R = sim.state.vehicle_rotmat  # FLU -> world
        if axis == 0:
            assert R[2, 1] > 0.05  # right side down: body left (+y FLU) points up
        elif axis == 1:
            assert R[2, 0] > 0.05  # nose (body +x) points up
        else:
            assert R[1, 0] < -0.05  # nose turns from +x towards -y (clockwise from above)


def test_steady_yaw_rate_is_held_with_bounded_integrators():
    """A steady yaw rate couples roll and pitch through the inertia (omega x J omega); the
    rate loop holds the yaw rate and its integrators stay within their limits."""
    p = SimParams.default()
    sim = Simulator(p, InitialCondition.hovering(p, pos_m=(0, 0, 20.0)))
    # a yaw rate makes roll/pitch coupling through the inertia; the integrators must stay bounded
    sim.set_rate_setpoint((0.0, 0.0, 1.0), p.hover_thrust_norm())
    sim.run_for(6.0)  # the yaw overshoot of PX4's small yaw I gain decays over seconds
    s = sim.state
    assert np.all(np.abs(s.rate_integral_frd) <= np.array(p.rate_loop.int_lim) + 1e-12)
    assert s.vehicle_rate_frd_rad_s[2] == pytest.approx(1.0, rel=0.02)


def test_anti_windup_freezes_the_integrator_when_the_mixer_saturates():
    """At zero collective thrust the mixer cannot make roll torque (airmode off): the roll
    integrator must not wind up towards the demanded direction."""
    p = SimParams.default()
    sim = Simulator(p, InitialCondition.hovering(p, pos_m=(0, 0, 50.0)))
    sim.set_rate_setpoint((2.0, 0.0, 0.0), 0.0)
    sim.run_for(0.5)
    s = sim.state
    # one update before the first saturation flag (PX4 uses the previous mix's flags too),
    # then frozen; unfrozen it would reach the 0.3 limit (I e t = 0.2 * 2 * 0.5 = 0.2 + ...)
    one_step = p.rate_loop.i[0] * 2.0 / p.rate_loop.rate_hz  # one tick of the rate loop
    assert abs(s.rate_integral_frd[0]) <= one_step * (1 + 1e-9)
    assert np.allclose(s.motor_cmd, 0.0)


def test_mixer_respects_limits_and_flags_saturation():
    out = np.zeros(4)
    sat = np.zeros(6)
    mix(0.0, 0.0, 0.0, 0.5, out, sat)
    np.testing.assert_allclose(out, 0.5)
    assert not sat.any()
    mix(3.0, 0.0, 0.0, 0.5, out, sat)  # far too much roll: scaled, flagged positive roll
    assert np.all(out >= 0) and np.all(out <= 1)
    assert out[1] == pytest.approx(1.0) and out[0] == pytest.approx(0.0)
    assert sat[0] == 1.0 and sat[3] == 0.0
    mix(0.0, 0.0, -2.0, 0.9, out, sat)  # yaw gets only the headroom
    assert np.all(out <= 1.0 + 1e-15) and sat[5] == 1.0
    mix(0.2, 0.1, 0.0, 0.98, out, sat)  # near full thrust: thrust reduced, roll/pitch kept
    rp = np.array([-0.2 * 0.70710678 + 0.1 * 0.70710678, 0.2 * 0.70710678 - 0.1 * 0.70710678,
                   0.2 * 0.70710678 + 0.1 * 0.70710678, -0.2 * 0.70710678 - 0.1 * 0.70710678])
    np.testing.assert_allclose(out - out.mean(), rp - rp.mean(), atol=1e-7)
    assert out.max() == pytest.approx(1.0)


# ---- PX4's gyro filters and gyro noise, on the rate loop's own clock ------------------------
def _ticks(p: SimParams, w_frd_of_k, n: int):
    """Run the rate-loop kernel ``n`` ticks on a true body rate (FRD, a function of the tick
    index); returns the filtered gyro and the filtered angular acceleration, (n, 3) each."""
    from sim.physics.packing import pack_params
    from sim.physics.rate_loop import rate_control
    from sim.physics.state import N_STATE, SU_ARMED, SX_GYRO, SX_RACC

    prm = pack_params(p, seed=7)
    x = np.zeros(N_STATE)
    u = np.zeros(5)
    u[SU_ARMED] = 1.0
    tbuf, sat = np.zeros(4), np.zeros(6)
    gyro, acc = np.zeros((n, 3)), np.zeros((n, 3))
    for k in range(n):
        w = np.asarray(w_frd_of_k(k), float)
        rate_control(x, np.array([w[0], -w[1], -w[2]]), u, prm, tbuf, sat)  # FLU in
        gyro[k] = x[SX_GYRO:SX_GYRO + 3]
        acc[k] = x[SX_RACC:SX_RACC + 3]
    return gyro, acc


def _amplitude(sig, omega, t):
    a = np.column_stack([np.sin(omega * t), np.cos(omega * t), np.ones_like(t)])
    c, *_ = np.linalg.lstsq(a, sig, rcond=None)
    return float(np.hypot(c[0], c[1]))


def test_gyro_and_dgyro_filters_are_px4_butterworths_at_their_cutoffs():
    """PX4's LowPassFilter2p (second-order Butterworth, bilinear with prewarping) at the
    rate-loop clock: DC gain 1, gain 1/sqrt(2) at IMU_GYRO_CUTOFF (40 Hz) for the gyro and
    at IMU_DGYRO_CUTOFF (30 Hz) for the finite-difference angular acceleration."""
    p = SimParams.default()
    rl = p.rate_loop
    fs = rl.rate_hz
    T = 1.0 / fs
    n = 4000
    t = np.arange(n) * T
    late = slice(n // 2, n)
    # DC: a constant rate passes exactly (the filter starts at its first sample, as PX4's reset)
    gyro, acc = _ticks(p, lambda k: (0.3, -0.2, 0.1), 50)
    np.testing.assert_allclose(gyro, np.tile((0.3, -0.2, 0.1), (50, 1)), rtol=1e-12)
    np.testing.assert_allclose(acc, 0.0, atol=1e-12)
    for axis in range(3):
        w = 2 * np.pi * rl.gyro_cutoff_hz
        sp = np.zeros(3)

        def rate(k, w=w, axis=axis, sp=sp):
            sp[:] = 0.0
            sp[axis] = 0.1 * np.sin(w * k * T)
            return sp.copy()

        gyro, _ = _ticks(p, rate, n)
        assert _amplitude(gyro[late, axis], w, t[late]) == pytest.approx(0.1 / np.sqrt(2), rel=2e-3)
        wd = 2 * np.pi * rl.dgyro_cutoff_hz

        def rate_d(k, wd=wd, axis=axis, sp=sp):
            sp[:] = 0.0
            sp[axis] = 0.1 * np.sin(wd * k * T)
            return sp.copy()

        _, acc = _ticks(p, rate_d, n)
        # the finite difference of a sampled sine has amplitude (2 / T) sin(w T / 2) A
        fd = 0.1 * 2.0 / T * np.sin(wd * T / 2)
        assert _amplitude(acc[late, axis], wd, t[late]) == pytest.approx(fd / np.sqrt(2), rel=2e-3)
    # a cutoff of 0 disables the gyro filter (pass-through, as PX4)
    p0 = dc.replace(p, rate_loop=dc.replace(rl, gyro_cutoff_hz=0.0))
    gyro, _ = _ticks(p0, lambda k: (np.sin(k), 0.0, 0.0), 20)
    np.testing.assert_allclose(gyro[:, 0], np.sin(np.arange(20)), rtol=1e-15)


def test_gyro_noise_is_white_with_the_configured_deviation_and_seeded():
    sigma = 0.01
    p = SimParams.default()
    p = dc.replace(p, rate_loop=dc.replace(p.rate_loop, gyro_noise_rad_s=sigma, gyro_cutoff_hz=0.0))
    gyro, _ = _ticks(p, lambda k: (0.0, 0.0, 0.0), 4000)
    z = gyro.ravel() / sigma
    assert abs(np.mean(z)) < 4.0 / np.sqrt(z.size)
    assert np.std(z) == pytest.approx(1.0, rel=0.03)
    for axis in range(3):
        g = gyro[:, axis]
        assert abs(np.corrcoef(g[:-1], g[1:])[0, 1]) < 0.06  # white from tick to tick
    assert abs(np.corrcoef(gyro[:, 0], gyro[:, 1])[0, 1]) < 0.06  # independent axes
    # the simulator's seed sets the sequence: same seed, same run; another seed, another run
    runs = []
    for seed in (3, 3, 4):
        sim = Simulator(p, InitialCondition.hovering(p, pos_m=(0, 0, 20.0)), seed=seed)
        sim.run_for(0.5)
        runs.append(sim.flat_state)
    np.testing.assert_array_equal(runs[0], runs[1])
    assert np.max(np.abs(runs[0] - runs[2])) > 0.0
    # the noise moves the vehicle only a little (the loop rejects it): under 1 deg in 0.5 s
    s = Simulator(p, InitialCondition.hovering(p, pos_m=(0, 0, 20.0)), seed=3)
    s.run_for(0.5)
    assert abs(s.state.vehicle_rotmat[2, 2] - 1.0) < 1.5e-4
