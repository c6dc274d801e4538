"""Scheduled disturbances (``[[disturbance.schedule]]``): steps, ramps and pulses of b, the
mean wind and the gust rms, applied by the plant at their stated simulated times."""

from __future__ import annotations

import dataclasses as dc
import math

import numpy as np
import pytest

from sim.physics.dynamics import thrust_disturbance, wind_component
from sim.physics.packing import pack_params
from sim.physics.params import ScheduledChange, SimParams
from sim.physics.simulator import InitialCondition, Simulator

SCHEDULE_TOML = """
[scenario]
initial = "hanging"
load_start_m = [0.0, 0.0, 1.5]
[disturbance]
thrust_bias_n = 0.1
[[disturbance.schedule]]
t_s = 30.0
kind = "step"
thrust_bias_n = 0.15
[[disturbance.schedule]]
t_s = 10.0
kind = "ramp"
duration_s = 5.0
wind_mean_m_s = [1.0, 0.5, 0.0]
[[disturbance.schedule]]
t_s = 20.0
kind = "pulse"
duration_s = 2.0
gust_sigma_m_s = 0.4
[mission]
start = "hanging"
[mission.reference]
kind = "hold"
position_m = [0.0, 0.0, 1.5]
duration_s = 40.0
"""


def _no_drag(p: SimParams) -> SimParams:
    return dc.replace(p, vehicle=dc.replace(p.vehicle, linear_drag_n_s_m=0.0),
                      load=dc.replace(p.load, linear_drag_n_s_m=0.0))


def _with(p: SimParams, *entries) -> SimParams:
    return dc.replace(p, disturbance=dc.replace(p.disturbance, schedule=tuple(entries)))


def _closed_form_b(t, b0, entries):
    """b(t) written out for the entries below: a step, a ramp and a pulse."""
    b = b0
    for e in entries:
        if e.kind == "step":
            b += e.thrust_bias_n * (t >= e.t_s)
        elif e.kind == "ramp":
            b += e.thrust_bias_n * min(1.0, max(0.0, (t - e.t_s) / e.duration_s))
        else:
            b += e.thrust_bias_n * (e.t_s <= t < e.t_s + e.duration_s)
    return b


ENTRIES = (ScheduledChange(t_s=1.0, kind="step", thrust_bias_n=0.2),
           ScheduledChange(t_s=2.0, kind="ramp", duration_s=4.0, thrust_bias_n=-0.4),
           ScheduledChange(t_s=3.0, kind="pulse", duration_s=0.5, thrust_bias_n=0.3))


def test_thrust_bias_seen_by_the_plant_follows_the_closed_form():
    p = _with(dc.replace(SimParams.default(), disturbance=dc.replace(SimParams.default().disturbance,
                                                                      thrust_bias_n=0.05)), *ENTRIES)
    prm = pack_params(p)
    for t in (0.0, 0.999, 1.0, 1.5, 2.0, 2.5, 3.0, 3.25, 3.4999, 3.5, 4.0, 6.0, 7.5, 100.0):
        want = _closed_form_b(t, 0.05, ENTRIES)
        assert p.disturbance.thrust_disturbance_n(t) == pytest.approx(want, abs=1e-12), t
        # the kernel's b at time t, segment starting at t
        assert thrust_disturbance(t, prm, t) == pytest.approx(want, abs=1e-12), t
    # the named state reports the same b as the simulation runs
    sim = Simulator(p, InitialCondition.hovering(p, pos_m=(0, 0, 30.0)))
    for t_stop in (0.5, 1.0, 2.5, 3.2, 3.6, 6.5):
        sim.run_for(t_stop - sim.t_s)
        assert sim.state.thrust_disturbance_n == pytest.approx(_closed_form_b(sim.t_s, 0.05, ENTRIES), abs=1e-9)


@pytest.mark.parametrize("t_edge_s, frac", [(0.5, 1.0), (0.5004, 0.6), (0.50075, 0.25)])
def test_a_step_of_b_accelerates_the_hovering_pair_by_db_over_total_mass(t_edge_s, frac):
    """Right after a step of b, before anything reacts (thrust held, level, no drag), the pair
    accelerates at db / (M + m); a step inside a physics step acts for the part after it."""
    p = _no_drag(SimParams.default())
    ic = InitialCondition.hovering(p, pos_m=(0, 0, 20.0))  # an exact equilibrium at b = 0
    db = 0.3
    sim = Simulator(_with(p, ScheduledChange(t_s=t_edge_s, kind="step", thrust_bias_n=db)), ic)
    sim.run_for(0.5)
    assert sim.t_s == pytest.approx(0.5, abs=1e-12)
    assert abs(sim.state.vehicle_vel_m_s[2]) < 1e-12  # nothing before the step
    sim.step(1)  # [0.500, 0.501]: the mean acceleration over the step
    a = sim.state.vehicle_acc_m_s2
    assert a[2] == pytest.approx(frac * db / p.total_mass_kg, rel=1e-6)
    assert abs(a[0]) < 1e-12 and abs(a[1]) < 1e-12
    sim.step(1)
    assert sim.state.vehicle_acc_m_s2[2] == pytest.approx(db / p.total_mass_kg, rel=1e-6)
    assert sim.state.load_vel_m_s[2] == pytest.approx(sim.state.vehicle_vel_m_s[2], rel=1e-9)  # together


def test_ramp_and_pulse_of_b_give_the_integrated_velocity():
    """No drag, thrust held: v_z(t) = int b / (M + m) dt: a ramp of db over T gives
    db (t - t0 - T / 2) / (M + m) once complete; a pulse db dur / (M + m) once over."""
    p = _no_drag(SimParams.default())
    ic = InitialCondition.hovering(p, pos_m=(0, 0, 50.0))
    M = p.total_mass_kg
    sim = Simulator(_with(p, ScheduledChange(t_s=0.2003, kind="ramp", duration_s=0.7, thrust_bias_n=0.4)), ic)
    sim.run_for(1.5)
    assert sim.state.vehicle_vel_m_s[2] == pytest.approx(0.4 * (1.5 - 0.2003 - 0.35) / M, rel=1e-7)
    sim = Simulator(_with(p, ScheduledChange(t_s=0.3337, kind="pulse", duration_s=0.2501, thrust_bias_n=-0.5)), ic)
    sim.run_for(1.0)
    assert sim.state.vehicle_vel_m_s[2] == pytest.approx(-0.5 * 0.2501 / M, rel=1e-9)
    assert sim.state.thrust_disturbance_n == 0.0


def test_wind_steps_and_gusts_turn_on_at_their_times():
    base = SimParams.default()
    w_step = ScheduledChange(t_s=0.3, kind="step", wind_mean_m_s=(2.0, -1.0, 0.0))
    gust_on = ScheduledChange(t_s=10.0, kind="pulse", duration_s=5000.0, gust_sigma_m_s=0.6)
    p = _with(base, w_step, gust_on)
    prm = pack_params(p, seed=3)
    for t in (0.0, 0.2999):
        assert [wind_component(t, prm, k, t) for k in range(3)] == [0.0, 0.0, 0.0]
    assert [wind_component(5.0, prm, k, 5.0) for k in range(3)] == [2.0, -1.0, 0.0]  # no gusts yet
    ts = np.arange(10.0, 5000.0, 0.05)
    series = np.array([wind_component(t, prm, 0, t) for t in ts]) - 2.0
    assert np.std(series) == pytest.approx(0.6, rel=0.05)
    assert wind_component(5010.0, prm, 0, 5010.0) == 2.0  # gusts off again
    # on top of configured gusts, a scheduled +100 % doubles the gust part exactly
    g = dc.replace(base, wind=dc.replace(base.wind, mean_m_s=(1.0, 0.0, 0.0), gust_sigma_m_s=0.3))
    prm0 = pack_params(g, seed=5)
    prm2 = pack_params(_with(g, ScheduledChange(t_s=1.0, kind="step", gust_sigma_m_s=0.3)), seed=5)
    for t in (0.5, 2.0, 7.3):
        g0 = wind_component(t, prm0, 1, t)
        g2 = wind_component(t, prm2, 1, t)
        assert g2 == pytest.approx(g0 * (2.0 if t >= 1.0 else 1.0), rel=1e-12)
    # the plant feels the wind step: the first step after it drags the pair at (c_v + c_l) w / (M + m)
    sim = Simulator(_with(base, w_step), InitialCondition.hovering(base, pos_m=(0, 0, 50.0)))
    sim.run_for(0.3)
    assert np.all(sim.state.vehicle_vel_m_s[:2] == 0.0) and abs(sim.state.vehicle_vel_m_s[2]) < 1e-12
    sim.step(1)
    s = sim.state
    a_cm = base.vehicle.mass_kg * s.vehicle_acc_m_s2 + base.load.mass_kg * s.load_vel_m_s / base.dt_s
    c = base.vehicle.linear_drag_n_s_m + base.load.linear_drag_n_s_m
    np.testing.assert_allclose(a_cm[:2] / base.total_mass_kg, c * np.array([2.0, -1.0]) / base.total_mass_kg,
                               rtol=1e-3)


def test_no_schedule_leaves_the_run_unchanged_bit_for_bit():
    base = dc.replace(SimParams.default(), wind=dc.replace(SimParams.default().wind, mean_m_s=(0.5, 0.0, 0.0),
                                                          gust_sigma_m_s=0.3))
    late = _with(base, ScheduledChange(t_s=100.0, kind="step", thrust_bias_n=0.1, gust_sigma_m_s=0.2))
    ic = InitialCondition.hovering(base, pos_m=(0, 0, 20.0), swing_rad=0.1)
    a = Simulator(base, ic, seed=2)
    b = Simulator(late, ic, seed=2)
    a.run_for(1.0)
    b.run_for(1.0)
    np.testing.assert_array_equal(a.flat_state, b.flat_state)


def test_schedule_in_the_scenario_format(tmp_path):
    from sim.bench.runtime import sim_params_from_args
    from sim.scenarios.loader import load_scenario

    f = tmp_path / "sched.toml"
    f.write_text(SCHEDULE_TOML)
    sc = load_scenario(str(f))
    sch = sc.sim.disturbance.schedule
    assert [(e.kind, e.t_s, e.duration_s) for e in sch] == [("step", 30.0, 0.0), ("ramp", 10.0, 5.0),
                                                            ("pulse", 20.0, 2.0)]
    d = sc.sim.disturbance
    assert d.thrust_disturbance_n(29.9) == pytest.approx(0.1) and d.thrust_disturbance_n(30.0) == pytest.approx(0.25)
    assert d.wind_mean_m_s(sc.sim.wind.mean_m_s, 12.5) == pytest.approx((0.5, 0.25, 0.0))
    assert d.gust_sigma_m_s(0.0, 21.0) == pytest.approx(0.4) and d.gust_sigma_m_s(0.0, 22.0) == 0.0
    # the real-time bench (`slung sim --scenario`) takes the same plant, schedule included
    assert sim_params_from_args(str(f), []).disturbance.schedule == sch
    # round trip through the plain dict
    assert SimParams.from_dict(sc.sim.to_dict()) == sc.sim


@pytest.mark.parametrize("entry, needle", [
    ('t_s = 1.0\nkind = "jump"\nthrust_bias_n = 0.1', "kind must be one of step, ramp, pulse"),
    ('t_s = 1.0\nkind = "ramp"\nthrust_bias_n = 0.1', "duration_s must be > 0"),
    ('t_s = 1.0\nkind = "step"\nduration_s = 2.0\nthrust_bias_n = 0.1', "duration_s must be 0"),
    ('t_s = -1.0\nthrust_bias_n = 0.1', "t_s must be >= 0"),
    ('t_s = 1.0\nthrust_bias_n = "0.1"', "disturbance.schedule[3].thrust_bias_n"),
    ('t_s = 1.0\nbias = 0.1', "unknown parameter 'disturbance.schedule[3].bias'"),
    ('t_s = 1.0\nkind = "step"', "changes nothing"),
    ('t_s = 1.0\ngust_sigma_m_s = -0.2', "gust rms to -0.2 m/s"),
    ('t_s = 1.0\nwind_mean_m_s = [1.0, 0.0]', "wind_mean_m_s"),
])
def test_bad_schedule_entries_are_refused_by_name(tmp_path, entry, needle):
    from sim.scenarios.loader import load_scenario

    f = tmp_path / "bad.toml"
    f.write_text(SCHEDULE_TOML.replace("[mission]\n", f"[[disturbance.schedule]]\n{entry}\n[mission]\n", 1))
    with pytest.raises(ValueError, match=re_escape(needle)):
        load_scenario(str(f))


def re_escape(s: str) -> str:
    import re

    return re.escape(s)


def test_too_many_entries_are_refused():
    from sim.physics.params import MAX_SCHEDULE

    with pytest.raises(ValueError, match=f"at most {MAX_SCHEDULE}"):
        SimParams.from_dict({"disturbance": {"schedule": [{"t_s": float(i), "thrust_bias_n": 0.01}
                                                          for i in range(MAX_SCHEDULE + 1)]}})
    assert math.isfinite(pack_params(SimParams.from_dict(
        {"disturbance": {"schedule": [{"t_s": float(i), "thrust_bias_n": 0.01} for i in range(MAX_SCHEDULE)]}}))[-1])
