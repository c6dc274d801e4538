"""Parameters: validation names the field, dict overrides, thrust-model helpers."""

from __future__ import annotations

import dataclasses as dc
import math
import re

import pytest

from sim.physics.params import LoadParams, MocapParams, Occlusion, RotorParams, SimParams, VehicleParams
from sim.physics.simulator import InitialCondition


def test_default_hover_thrust_is_realistic_and_the_step_fast_enough():
    """(The default vehicle and load are the controller's system: tests/test_params.py.)"""
    p = SimParams.default()
    assert 1.0 / p.dt_s >= 250.0
    # hover of the bare vehicle near PX4 SIH's 0.49-0.5, with the load a little higher
    assert 0.45 < p.hover_thrust_norm(with_load=False) < 0.55
    assert p.hover_thrust_norm(with_load=False) < p.hover_thrust_norm() < 0.6


@pytest.mark.parametrize("make, field", [
    (lambda: VehicleParams(mass_kg=-1.0), "VehicleParams.mass_kg"),
    (lambda: VehicleParams(inertia_kg_m2=(0.01, 0.01, 0.5)), "VehicleParams.inertia_kg_m2"),
    (lambda: RotorParams(thrust_curve_fac=1.5), "RotorParams.thrust_curve_fac"),
    (lambda: RotorParams(tau_up_s=0.0), "RotorParams.tau_up_s"),
    (lambda: LoadParams(restitution=-0.1), "LoadParams.restitution"),
    (lambda: LoadParams(cable_length_m=math.nan), "LoadParams.cable_length_m"),
    (lambda: SimParams(dt_s=0.01), "SimParams.dt_s"),
    # a mocap latency typed in milliseconds; an occlusion of a body that is not there (a misspelt role)
    (lambda: MocapParams(latency_s=6.5), "MocapParams.latency_s is a delay in seconds, at most 0.2 s"),
    (lambda: MocapParams(latency_jitter_s=0.5), "MocapParams.latency_jitter_s"),
    (lambda: Occlusion("Load", 1.0, 2.0), "Occlusion.role must be one of 'vehicle', 'load'"),
    (lambda: MocapParams(occlusions=[{"role": "cable", "t_start_s": 1.0, "t_end_s": 2.0}]), "Occlusion.role"),
])
def test_bad_values_raise_naming_the_field(make, field):
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        make()


def test_from_dict_overrides_nested_values_and_names_unknown_keys():
    p = SimParams.from_dict({"dt_s": 0.002, "load": {"mass_kg": 0.2},
                             "wind": {"mean_m_s": [1, 0, 0]},
                             "mocap": {"occlusions": [{"role": "load", "t_start_s": 1, "t_end_s": 2}]}})
    assert p.dt_s == 0.002 and p.load.mass_kg == 0.2 and p.load.cable_length_m == 0.5
    assert p.wind.mean_m_s == (1.0, 0.0, 0.0)
    assert p.mocap.occlusions[0].role == "load"
    with pytest.raises(ValueError, match=r"'load\.mas_kg'"):
        SimParams.from_dict({"load": {"mas_kg": 0.2}})
    with pytest.raises(ValueError, match=r"'rotor'"):
        SimParams.from_dict({"rotor": {}})
    with pytest.raises(ValueError, match=r"load.*mass_kg"):
        SimParams.from_dict({"load": {"mass_kg": -3}})
    with pytest.raises(ValueError, match=r"'load\.mass_kg' has a bad value"):
        SimParams.from_dict({"load": {"mass_kg": "heavy"}})
    base = dc.replace(SimParams.default(), dt_s=0.0005)
    assert SimParams.from_dict({"load": {"mass_kg": 0.3}}, base=base).dt_s == 0.0005


def test_to_dict_round_trips():
    p = SimParams.from_dict({"load": {"restitution": 0.3}, "mocap": {"occlusions": [("vehicle", 0.5, 0.7)]}})
    assert SimParams.from_dict(p.to_dict()) == p


def test_thrust_model_helpers_invert_each_other():
    for px4_fac in (0.0, 0.3, 0.8):
        p = dc.replace(SimParams.default(), rate_loop=dc.replace(SimParams.default().rate_loop, thr_mdl_fac=px4_fac),
                       rotors=dc.replace(SimParams.default().rotors, idle_u=0.05))
        for f in (3.0, 10.0, 15.56, 30.0):
            assert p.collective_thrust_n(p.thrust_norm_for(f)) == pytest.approx(f, rel=1e-12)
    with pytest.raises(ValueError, match="total_thrust_n"):
        SimParams.default().thrust_norm_for(100.0)
    # PX4's THR_MDL_FAC equal to the true curve makes normalized thrust linear in force
    p = SimParams.default()
    p = dc.replace(p, rate_loop=dc.replace(p.rate_loop, thr_mdl_fac=p.rotors.thrust_curve_fac))
    assert p.collective_thrust_n(0.5) == pytest.approx(0.5 * p.collective_thrust_n(1.0), rel=1e-12)


def test_initial_condition_helpers_validate():
    p = SimParams.default()
    with pytest.raises(ValueError, match="load_offset_m"):
        InitialCondition.landed(p, load_offset_m=(0.6, 0.0))
    with pytest.raises(ValueError, match="pos_m"):
        InitialCondition.hovering(p, pos_m=(0, 0, 0.3))
    with pytest.raises(ValueError, match="exceeds the cable length"):
        InitialCondition(vehicle_pos_m=(0, 0, 2.0), load_pos_m=(0, 0, 1.0)).pack(p)


@pytest.mark.parametrize("table, bad", [
    ({"load": {"mass_kg": "0.2"}}, "load.mass_kg"),
    ({"wind": {"mean_m_s": "300"}}, "wind.mean_m_s"),
    ({"wind": {"mean_m_s": [1, "0", 0]}}, "wind.mean_m_s"),
    ({"mocap": {"first_frame_number": "3"}}, "mocap.first_frame_number"),
    ({"mocap": {"load_is_marker": "true"}}, "mocap.load_is_marker"),
    ({"dt_s": "0.001"}, "dt_s"),
    ({"mocap": {"occlusions": [{"role": "load", "t_start_s": "1", "t_end_s": 2}]}}, "t_start_s"),
])
def test_from_dict_refuses_strings_for_numbers_naming_the_field(table, bad):
    """A quoted number in a simulator table is refused, as in the mission tables: "300" was
    read as the 3-vector (3, 0, 0) and "0.2" as 0.2 kg."""
    with pytest.raises(ValueError, match=re.escape(bad)) as err:
        SimParams.from_dict(table)
    assert "has a bad value" in str(err.value)


def test_from_dict_takes_numbers_as_written():
    p = SimParams.from_dict({"load": {"mass_kg": 1}, "wind": {"mean_m_s": [1, 0.5, 0]},
                             "vehicle": {"crash_speed_m_s": math.inf}, "mocap": {"first_frame_number": 7}})
    assert p.load.mass_kg == 1.0 and isinstance(p.load.mass_kg, float)
    assert p.wind.mean_m_s == (1.0, 0.5, 0.0) and p.vehicle.crash_speed_m_s == math.inf
    assert p.mocap.first_frame_number == 7


def test_load_mass_bounds_are_physical():
    """Lower: 1 g (MIN_LOAD_MASS_KG). Upper: the load the vehicle hovers with at PX4's highest
    hover thrust MPC_THR_HOVER = 0.8, b included; the drag term must stay RK4-stable."""
    from sim.physics.params import MAX_HOVER_THRUST_NORM, MIN_LOAD_MASS_KG, check_liftable, max_load_mass_kg

    with pytest.raises(ValueError, match=r"LoadParams\.mass_kg must be >= 0\.001"):
        LoadParams(mass_kg=1e-300)
    LoadParams(mass_kg=MIN_LOAD_MASS_KG)
    for b in (0.0, 0.5):
        p = SimParams.from_dict({"disturbance": {"thrust_bias_n": b}})
        m_max = max_load_mass_kg(p)
        at_max = dc.replace(p, load=dc.replace(p.load, mass_kg=m_max))
        assert at_max.hover_thrust_norm(with_load=True) == pytest.approx(MAX_HOVER_THRUST_NORM, abs=1e-9)
        check_liftable(dc.replace(p, load=dc.replace(p.load, mass_kg=0.999 * m_max)))
        with pytest.raises(ValueError, match=r"load\.mass_kg = .* must be < "):
            check_liftable(dc.replace(p, load=dc.replace(p.load, mass_kg=1.001 * m_max)))
    with pytest.raises(ValueError, match=r"load\.linear_drag_n_s_m too large for load\.mass_kg"):
        SimParams.from_dict({"load": {"mass_kg": 0.001, "linear_drag_n_s_m": 3.0}})
