"""Thrust disturbance b(t), battery model, wind and drag."""

from __future__ import annotations

import dataclasses as dc
import math

import numpy as np
import pytest

from sim.physics.packing import gust_components
from sim.physics.params import SimParams, WindParams
from sim.physics.simulator import InitialCondition, Simulator


def test_thrust_bias_and_drift_accelerate_the_hovering_pair():
    """Hover thrust computed without b: the pair accelerates at b(t) / (M + m) along z."""
    p = SimParams.default()
    p = dc.replace(p, vehicle=dc.replace(p.vehicle, linear_drag_n_s_m=0.0), load=dc.replace(p.load, linear_drag_n_s_m=0.0))
    nominal = InitialCondition.hovering(p, pos_m=(0, 0, 50.0))  # rotors at the b = 0 hover
    pb = dc.replace(p, disturbance=dc.replace(p.disturbance, thrust_bias_n=0.2, drift_n_per_s=-0.01, drift_max_n=0.05))
    sim = Simulator(pb, nominal)
    M = p.total_mass_kg
    sim.run_for(2.0)
    s = sim.state
    b = 0.2 - 0.01 * 2.0
    assert s.thrust_disturbance_n == pytest.approx(b, abs=1e-12)
    # v_z(t) = int_0^t b(tau) / (M + m) dtau (no drag here)
    vz = (0.2 * 2.0 - 0.01 * 2.0**2 / 2) / M
    assert s.vehicle_vel_m_s[2] == pytest.approx(vz, rel=1e-9)
    assert s.load_vel_m_s[2] == pytest.approx(vz, rel=1e-9)
    sim.run_for(8.0)
    assert sim.state.thrust_disturbance_n == pytest.approx(0.2 - 0.05, abs=1e-12)  # drift capped


def test_battery_voltage_sags_with_time_and_load():
    p = SimParams.default()
    d = p.disturbance
    sim = Simulator(p, InitialCondition.hovering(p, pos_m=(0, 0, 20.0)))
    v0 = sim.state.battery_voltage_v
    total = float(np.sum(sim.state.rotor_thrust_n))
    assert v0 == pytest.approx(d.battery_full_v - d.battery_internal_ohm * d.battery_amps_per_newton * total)
    sim.run_for(10.0)
    assert sim.state.battery_voltage_v == pytest.approx(v0 - 10.0 * d.battery_sag_v_per_s, abs=1e-6)


def test_constant_wind_drags_vehicle_and_load():
    """At rest in a steady wind w, the first-step horizontal acceleration of the pair is
    (c_v + c_l) w / (M + m); in the long run the pair drifts with the wind."""
    p = SimParams.default()
    w = np.array([2.0, -1.0, 0.0])
    pw = dc.replace(p, wind=WindParams(mean_m_s=tuple(w)))
    sim = Simulator(pw, InitialCondition.hovering(pw, pos_m=(0, 0, 50.0)))
    sim.step(1)
    cv, cl = p.vehicle.linear_drag_n_s_m, p.load.linear_drag_n_s_m
    a_cm = (p.vehicle.mass_kg * sim.state.vehicle_acc_m_s2 + p.load.mass_kg * (sim.state.load_vel_m_s / p.dt_s))
    np.testing.assert_allclose(a_cm[:2] / p.total_mass_kg, (cv + cl) * w[:2] / p.total_mass_kg, rtol=1e-3)
    sim.run_for(200.0)
    s = sim.state
    np.testing.assert_allclose(s.vehicle_vel_m_s[:2], w[:2], atol=0.02)
    np.testing.assert_allclose(s.load_vel_m_s[:2], w[:2], atol=0.02)


def test_gusts_have_the_configured_rms_and_depend_on_the_seed():
    wind = WindParams(mean_m_s=(3.0, 0.0, 0.0), gust_sigma_m_s=0.8, gust_length_scale_m=5.0)
    w, a, ph = gust_components(wind, seed=1)
    t = np.arange(0.0, 3000.0, 0.05)
    series = np.sum(a[0][:, None] * np.sin(w[0][:, None] * t + ph[0][:, None]), axis=0)
    assert np.std(series) == pytest.approx(0.8, rel=0.05)
    assert math.sqrt(np.sum(a[0] ** 2) / 2) == pytest.approx(0.8, rel=1e-12)
    # Dryden-like: more energy at low frequency than at high
    assert a[0][0] > a[0][-1]
    _, _, ph2 = gust_components(wind, seed=2)
    assert not np.allclose(ph, ph2)
    # in the simulator: the same seed gives the same run, another seed another run
    p = dc.replace(SimParams.default(), wind=wind)
    runs = []
    for seed in (1, 1, 2):
        sim = Simulator(p, InitialCondition.hovering(p, pos_m=(0, 0, 50.0)), seed=seed)
        sim.run_for(3.0)
        runs.append(sim.state.vehicle_pos_m)
    np.testing.assert_array_equal(runs[0], runs[1])
    assert np.max(np.abs(runs[0] - runs[2])) > 1e-4
