"""PX4-like rate loop: tracks body-rate steps, FRD sign conventions, anti-windup, mixer limits."""

from __future__ import annotations

import numpy as np
import pytest

from sim.params import SimParams
from sim.rate_loop import mix
from sim.simulator import InitialCondition, Simulator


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
        sim.run_for(0.4)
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
    one_step = p.rate_loop.i[0] * 2.0 * p.dt_s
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
