"""The physics step refines the integration only: the rate loop runs on its own clock.

With the rate loop at PX4's 400 Hz whatever the physics step, halving the step converges the
trajectory at the integrator's (RK4) order: each halving shrinks the difference about 16 times
(13 at 1 ms -> 0.5 ms -> 0.25 ms, still approaching the asymptote; 16.0 one halving later).
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np
import pytest

from sim.physics.params import SimParams
from sim.physics.simulator import InitialCondition, Simulator

# a large roll, pitch and yaw doublet, then free swinging (10 s in all)
BIG_DOUBLET = [((1.5, 0.0, 0.0), 0.25), ((-1.5, 0.0, 0.0), 0.25), ((0.0, 1.5, 0.0), 0.25), ((0.0, -1.5, 0.0), 0.25),
               ((0.0, 0.0, 2.0), 0.5), ((0.0, 0.0, -2.0), 0.5), ((0.0, 0.0, 0.0), 8.0)]
HOVER = [((0.0, 0.0, 0.0), 10.0)]


def _trajectory_end(dt_s: float, seq, drag: bool = True, rate_hz: float | None = None):
    p = SimParams.default()
    p = dc.replace(p, dt_s=dt_s)
    if rate_hz is not None:
        p = dc.replace(p, rate_loop=dc.replace(p.rate_loop, rate_hz=rate_hz))
    if not drag:
        p = dc.replace(p, vehicle=dc.replace(p.vehicle, linear_drag_n_s_m=0.0),
                       load=dc.replace(p.load, linear_drag_n_s_m=0.0))
    sim = Simulator(p, InitialCondition.hovering(p, pos_m=(0.0, 0.0, 30.0), swing_rad=0.3))
    thr = p.hover_thrust_norm()
    for rate_sp, duration in seq:
        sim.set_rate_setpoint(rate_sp, thr)
        sim.run_for(duration)
    s = sim.state
    return np.concatenate([s.vehicle_pos_m, s.load_pos_m]), s.t_s, sim.events


def test_halving_the_step_moves_a_swinging_hover_by_far_less_than_a_micrometre():
    dt = SimParams.default().dt_s
    a, ta, _ = _trajectory_end(dt, HOVER)
    b, tb, _ = _trajectory_end(dt / 2, HOVER)
    assert ta == pytest.approx(10.0, abs=1e-9) and tb == pytest.approx(10.0, abs=1e-9)
    assert np.max(np.abs(a - b)) < 1e-6


def test_refining_the_step_converges_a_large_doublet_at_fourth_order():
    """1 ms, 0.5 ms, 0.25 ms with the rate loop at 400 Hz, no drag: the differences between
    successive halvings shrink by 2^4 = 16 for RK4; measured 12.8 (the pre-asymptotic range;
    16.0 at the next halving), asserted in [10, 20]. Before, with the rate loop at the
    physics step, they shrank by 2 (2.9 mm, then 1.4 mm)."""
    dt = SimParams.default().dt_s
    ends = [_trajectory_end(dt / 2**k, BIG_DOUBLET, drag=False) for k in range(3)]
    for _, t, events in ends:
        assert t == pytest.approx(10.0, abs=1e-9)
        assert events == []  # taut all along: no event located to the step's accuracy
    d1 = np.max(np.abs(ends[0][0] - ends[1][0]))
    d2 = np.max(np.abs(ends[1][0] - ends[2][0]))
    assert d1 < 1e-6  # 1 ms -> 0.5 ms moves the 10 s trajectory by 0.06 um
    assert 10.0 < d1 / d2 < 20.0
    # the doublet did move the vehicle: the comparison is not between resting states
    c, _, _ = _trajectory_end(dt, HOVER, drag=False)
    assert np.max(np.abs(ends[0][0] - c)) > 0.05


def test_the_rate_loop_ticks_on_its_own_clock_and_holds_its_output():
    """The motor commands change only at the rate loop's ticks (k / 400 s), whatever the
    physics step: with 0.5 ms steps every fifth step, with 1 ms steps at the step inside which
    a tick falls (every 2.5 ms)."""
    for dt in (0.0005, 0.001):
        p = dc.replace(SimParams.default(), dt_s=dt)
        sim = Simulator(p, InitialCondition.hovering(p, pos_m=(0.0, 0.0, 30.0), swing_rad=0.3))
        sim.set_rate_setpoint((0.8, -0.5, 0.3), p.hover_thrust_norm())
        changed_at = []
        prev = sim.state.motor_cmd.copy()
        for _ in range(200):
            t_start = sim.t_s
            sim.step()
            cmd = sim.state.motor_cmd
            if np.any(cmd != prev):
                changed_at.append(t_start)
            prev = cmd.copy()
        period = 1.0 / p.rate_loop.rate_hz
        ticks = np.arange(0.0, 200 * dt, period)
        # a step [t, t + dt) contains a tick
        expected = [t for t in np.arange(200) * dt if np.any((ticks >= t - 1e-9) & (ticks < t + dt - 1e-9))]
        assert len(changed_at) >= 40  # (0.1 s or 0.2 s at 400 Hz)
        np.testing.assert_allclose(changed_at, expected[:len(changed_at)], atol=1e-9)
        assert len(changed_at) == len(expected)
