"""Batch stepping is the same physics as the single simulator (same kernel), vehicle by vehicle."""

from __future__ import annotations

import dataclasses as dc
from collections import Counter

import numpy as np
import pytest

from sim.physics.batch import BatchSimulator
from sim.physics.params import ScheduledChange, SimParams
from sim.physics.simulator import InitialCondition, Simulator


def _varied(n):
    base = SimParams.default()
    out = []
    for i in range(n):
        p = dc.replace(
            base,
            load=dc.replace(base.load, mass_kg=0.1 + 0.02 * i, restitution=0.1 * (i % 3)),
            # scheduled changes inside and on physics-step boundaries, some of them, none on others
            disturbance=dc.replace(base.disturbance, thrust_bias_n=0.05 * i, schedule=() if i % 2 == 0 else (
                ScheduledChange(t_s=0.5004 + 0.1 * i, kind="step", thrust_bias_n=0.2),
                ScheduledChange(t_s=0.3, kind="ramp", duration_s=0.77, wind_mean_m_s=(0.5, -0.2, 0.0)),
                ScheduledChange(t_s=1.2, kind="pulse", duration_s=0.3333, gust_sigma_m_s=0.4, thrust_bias_n=-0.1))),
            wind=dc.replace(base.wind, mean_m_s=(0.3 * i, 0.0, 0.0), gust_sigma_m_s=0.2 * (i % 2)),
            # seeded gyro noise and different rate-loop clocks (a tick inside a step or not)
            rate_loop=dc.replace(base.rate_loop, gyro_noise_rad_s=0.005 * (i % 2), rate_hz=(400.0, 1000.0, 250.0)[i % 3]),
        )
        out.append(p)
    return out


def test_batch_matches_single_runs_bit_for_bit():
    params = _varied(6)
    inits = []
    for i, p in enumerate(params):
        if i % 3 == 0:
            inits.append(InitialCondition.landed(p, load_offset_m=(0.1 * i, 0.0)))
        else:
            inits.append(InitialCondition.hovering(p, pos_m=(i, 0.0, 2.0), swing_rad=0.1 * i))
    seeds = [10 + i for i in range(6)]
    batch = BatchSimulator(params, initial=inits, seeds=seeds)
    singles = [Simulator(p, ic, seed=s) for p, ic, s in zip(params, inits, seeds, strict=True)]
    rng = np.random.default_rng(1)
    batch.set_armed(True)
    for s in singles:
        s.set_armed(True)
    for _ in range(8):
        rates = rng.normal(scale=0.3, size=(6, 3))
        thr = np.array([p.hover_thrust_norm() for p in params]) + rng.uniform(-0.05, 0.1, size=6)
        batch.set_rate_setpoints(rates, thr)
        for i, s in enumerate(singles):
            s.set_rate_setpoint(rates[i], thr[i])
            s.step(250)
        batch.step(250)
    for i, s in enumerate(singles):
        np.testing.assert_array_equal(batch.X[i], s.flat_state)
        bs = batch.state(i)
        np.testing.assert_array_equal(bs.load_pos_m, s.state.load_pos_m)
        assert bs.battery_voltage_v == s.state.battery_voltage_v
        counts = Counter((e.kind, e.body) for e in s.events)
        for (kind, body), c in counts.items():
            assert batch.event_count(kind, body)[i] == c
    # the runs differ from one another (the comparison is not trivial)
    assert len({tuple(np.round(batch.vehicle_pos_m[i], 6)) for i in range(6)}) == 6
    assert batch.event_counts.sum() > 0


def test_batch_input_validation():
    p = SimParams.default()
    with pytest.raises(ValueError, match="n must be"):
        BatchSimulator(p)
    with pytest.raises(ValueError, match="initial"):
        BatchSimulator(p, n=3, initial=[InitialCondition.landed(p)] * 2)
    b = BatchSimulator(p, n=2)
    with pytest.raises(ValueError, match="non-finite"):
        b.set_rate_setpoints((np.nan, 0, 0), 0.5)
    with pytest.raises(ValueError, match="unknown event"):
        b.event_count("explode", "cable")


def test_a_non_finite_state_raises_instead_of_running_on():
    from sim.physics.simulator import Simulator
    from sim.physics.state import SX_V

    p = SimParams.default()
    sim = Simulator(p, InitialCondition.hovering(p))
    sim._x[SX_V] = np.nan  # corrupt the kernel state (no public way: the API refuses NaN inputs)
    with pytest.raises(FloatingPointError, match="non-finite"):
        sim.step()
    b = BatchSimulator(p, n=3, initial=InitialCondition.hovering(p))
    b.X[1, SX_V] = np.inf
    with pytest.raises(FloatingPointError, match=r"\[1\]"):
        b.step()
    with pytest.raises(ValueError, match="non-finite"):
        sim.set_rate_setpoint((0.0, np.nan, 0.0), 0.5)
