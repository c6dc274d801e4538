"""A vehicle with no load (``[load] enabled = false``): the simulator, the batch simulator, the
mocap model and ``slung sim``'s QTM-protocol server serve the vehicle alone."""

from __future__ import annotations

import asyncio
import dataclasses as dc
import math

import numpy as np
import pytest

from app.plumbing.net import free_local_port
from slung_wire.mocap_types import ROLE_VEHICLE
from sim.physics.batch import BatchSimulator
from sim.physics.mocap_model import MocapModel, mocap_roles
from sim.physics.params import SimParams
from sim.physics.simulator import InitialCondition, Simulator

BARE = {"load": {"enabled": False}}


def test_a_bare_vehicle_is_configured_with_load_enabled_false():
    p = SimParams.from_dict(BARE)
    assert not p.load.enabled and p.load_mass_kg == 0.0
    assert p.total_mass_kg == p.vehicle.mass_kg
    assert p.hover_thrust_norm() == p.hover_thrust_norm(with_load=False)
    assert SimParams.from_dict(p.to_dict()) == p
    # a zero load mass is refused, pointing at the switch
    with pytest.raises(ValueError, match=r"mass_kg must be > 0 \(a vehicle without a load: load.enabled = false\)"):
        SimParams.from_dict({"load": {"mass_kg": 0.0}})
    with pytest.raises(ValueError, match=r"'load\.enabled' has a bad value"):
        SimParams.from_dict({"load": {"enabled": "no"}})


def test_bare_vehicle_hovers_in_exact_equilibrium_and_the_state_has_no_load():
    p = SimParams.from_dict(BARE)
    M, g = p.vehicle.mass_kg, p.g_m_s2
    sim = Simulator(p, InitialCondition.hovering(p, pos_m=(0.5, -1.0, 1.2), yaw_rad=0.4))
    s0 = sim.state
    assert not s0.has_load and not s0.cable_taut and not s0.load_on_ground
    assert np.all(np.isnan(s0.load_pos_m)) and math.isnan(s0.cable_length_m) and s0.cable_tension_n == 0.0
    # the rotors carry the vehicle's weight alone
    assert float(np.sum(s0.rotor_thrust_n)) == pytest.approx(M * g, rel=1e-9)
    sim.run_for(10.0)
    s = sim.state
    np.testing.assert_allclose(s.vehicle_pos_m, s0.vehicle_pos_m, atol=1e-9)
    np.testing.assert_allclose(s.vehicle_vel_m_s, 0.0, atol=1e-10)
    assert sim.events == []
    # climbing 0.05 above hover: a = (T - M g) / M with no cable pulling
    thr = p.hover_thrust_norm() + 0.05
    sim.set_rate_setpoint((0.0, 0.0, 0.0), thr)
    sim.run_for(1.0)  # rotor lag settles (12.5 ms)
    v1 = sim.state.vehicle_vel_m_s[2]
    sim.run_for(1.0)
    a = (sim.state.vehicle_vel_m_s[2] - v1) / 1.0
    drag = p.vehicle.linear_drag_n_s_m
    v_mid = 0.5 * (v1 + sim.state.vehicle_vel_m_s[2])
    assert a == pytest.approx((p.collective_thrust_n(thr) - M * g - drag * v_mid) / M, rel=2e-3)
    assert sim.events == []


def test_bare_vehicle_takes_off_and_lands_with_vehicle_events_only():
    p = SimParams.from_dict(BARE)
    sim = Simulator(p, InitialCondition.landed(p, vehicle_xy_m=(1.0, 2.0)))
    sim.set_armed(True)
    sim.set_rate_setpoint((0.0, 0.0, 0.0), p.hover_thrust_norm() + 0.05)
    sim.run_for(1.5)
    assert not sim.state.vehicle_on_ground
    for _ in range(20000):
        s = sim.state
        if s.vehicle_on_ground:
            break
        sim.set_rate_setpoint((0, 0, 0), p.hover_thrust_norm() + 0.1 * (-0.3 - s.vehicle_vel_m_s[2]))
        sim.step(4)
    assert [(e.kind, e.body) for e in sim.events] == [("liftoff", "vehicle"), ("touchdown", "vehicle")]
    assert sim.events[1].value == pytest.approx(0.3, abs=0.05)


def test_batch_with_bare_and_loaded_vehicles_matches_single_runs():
    base = SimParams.default()
    params = [base, SimParams.from_dict(BARE), SimParams.from_dict(BARE, base=dc.replace(base, dt_s=0.0005))]
    inits = [InitialCondition.hovering(q, pos_m=(0.0, 0.0, 2.0), swing_rad=0.2) for q in params]
    batch = BatchSimulator(params, initial=inits)
    singles = [Simulator(q, ic, seed=i) for i, (q, ic) in enumerate(zip(params, inits, strict=True))]
    rates = np.array([[0.2, -0.1, 0.3], [0.3, 0.2, -0.2], [-0.2, 0.1, 0.1]])
    thr = np.array([q.hover_thrust_norm() + 0.02 for q in params])
    batch.set_rate_setpoints(rates, thr)
    for i, s in enumerate(singles):
        s.set_rate_setpoint(rates[i], thr[i])
        s.step(500)
    batch.step(500)
    for i, s in enumerate(singles):
        np.testing.assert_array_equal(batch.X[i], s.flat_state)
        assert batch.state(i).has_load == params[i].load.enabled


def test_mocap_model_of_a_bare_vehicle_has_the_vehicle_body_only():
    p = SimParams.from_dict(BARE)
    sim = Simulator(p, InitialCondition.hovering(p, pos_m=(0.0, 0.0, 1.0)))
    model = MocapModel(p.mocap, seed=1, roles=mocap_roles(p))
    frames = []
    for _ in range(100):
        sim.step()
        frames += [f for _, f in model.poll(sim.state)]
    assert len(frames) >= 15
    for f in frames:
        assert [b.role for b in f.bodies] == [ROLE_VEHICLE] and f.bodies[0].tracked
        assert f.bodies[0].pos_world_m[2] == pytest.approx(1.0, abs=0.002)
    # asking for a load body of a vehicle that has none is a clear error
    with pytest.raises(ValueError, match="roles include the load but the simulated vehicle has none"):
        MocapModel(p.mocap).poll(sim.state)


@pytest.mark.realtime     # `slung sim` and its QTM server in real time (the others are simulated time)
def test_slung_sim_serves_a_bare_vehicle_over_the_qtm_protocol():
    """``slung sim --param load.enabled=false --mocap qtm``: QTM's parameters list the vehicle
    as the only 6D body and no 3D labels; the real qtm-rt client streams its pose."""
    import argparse

    from app.commands import sim as sim_cli

    from helpers import qtm_stream

    parser = argparse.ArgumentParser()
    sim_cli.add_arguments(parser)
    lines: list[str] = []
    rt = sim_cli.build(parser.parse_args([
        "--mocap", "qtm", "--qtm-port", "0", "--mavlink-bind", "127.0.0.1:0", "--mavlink-port", str(free_local_port()),
        "--start-xy", "1.5,-0.5", "--param", "load.enabled=false", "--param", "mocap.pos_noise_m=0"]), log=lines.append)


    try:
        params, got = asyncio.run(qtm_stream(rt.qtm.port, "6d", timeout_s=10.0))
        state = rt.vehicle.snapshot.sim_state
    finally:
        rt.stop()
    assert params.bodies_6d == ("vehicle",) and params.labels_3d == ()
    assert len(got) >= 20
    _, bodies = got[-1].get_6d()
    assert len(bodies) == 1
    pos = bodies[0][0]
    assert (pos.x, pos.y, pos.z) == pytest.approx((1500.0, -500.0, 100.0), abs=1.0)
    assert not state.has_load
    banner = " ".join(lines)
    assert "no load" in banner and "--body load" not in banner
