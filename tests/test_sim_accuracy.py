"""The default physics step is accurate: halving it moves a 10 s trajectory by < 1 mm."""

from __future__ import annotations

import dataclasses as dc

import numpy as np
import pytest

from sim.params import SimParams
from sim.simulator import InitialCondition, Simulator


def _trajectory_end(dt_s: float, maneuver: bool) -> tuple[np.ndarray, float]:
    p = dc.replace(SimParams.default(), dt_s=dt_s)
    sim = Simulator(p, InitialCondition.hovering(p, pos_m=(0.0, 0.0, 3.0), swing_rad=0.3))
    thr = p.hover_thrust_norm()
    seq = [((0.3, 0.0, 0.0), 0.5), ((-0.3, 0.0, 0.0), 0.5), ((0.0, 0.0, 0.0), 9.0)] if maneuver else [((0, 0, 0), 10.0)]
    for rate_sp, duration in seq:
        sim.set_rate_setpoint(rate_sp, thr)
        sim.run_for(duration)
    s = sim.state
    return np.concatenate([s.vehicle_pos_m, s.load_pos_m]), s.t_s


def test_halving_the_step_moves_a_swinging_hover_by_far_less_than_a_millimetre():
    dt = SimParams.default().dt_s
    a, ta = _trajectory_end(dt, maneuver=False)
    b, tb = _trajectory_end(dt / 2, maneuver=False)
    assert ta == pytest.approx(10.0, abs=1e-9) and tb == pytest.approx(10.0, abs=1e-9)
    # pure integration error of the hybrid RK4 (the rate loop holds zero rates exactly)
    assert np.max(np.abs(a - b)) < 1e-6


def test_halving_the_step_moves_a_rate_doublet_trajectory_by_less_than_a_millimetre():
    """A roll-rate doublet, then 9 s of swinging: the rate loop runs at the physics rate, so
    this difference also contains the controller's sampling, not only integration error."""
    dt = SimParams.default().dt_s
    a, _ = _trajectory_end(dt, maneuver=True)
    b, _ = _trajectory_end(dt / 2, maneuver=True)
    moved = np.max(np.abs(a - b))
    assert moved < 1e-3
    # and the trajectory did move: the comparison is not between two resting states
    c, _ = _trajectory_end(dt, maneuver=False)
    assert np.max(np.abs(a - c)) > 0.05
