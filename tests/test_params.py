"""Parameter dataclasses: paper defaults, and a bad value refused with the field's name."""

import dataclasses
import math

import pytest

from app.core.params import (AttitudeGains, BacksteppingGains, EstimatorParams, SystemParams,
                             ThrustModelParams, VehicleLimits)


def test_derived_quantities_follow_their_definitions():
    """hover thrust (M + m) g, the projection bound b_max + eps, and the bound of the scaled
    law (18) growing as L / tau^2, for values away from the defaults."""
    from app.core.double_integrator import u_bound_m_s2

    s = SystemParams(vehicle_mass_kg=2.0, load_mass_kg=0.3, cable_length_m=0.7, gravity_m_s2=9.8)
    assert s.total_mass_kg == pytest.approx(2.3, rel=1e-15)
    assert s.hover_thrust_n == pytest.approx(2.3 * 9.8, rel=1e-15)
    e = EstimatorParams(b_max_n=0.4, eps_n=0.1)
    assert e.bound_n == pytest.approx(0.5, rel=1e-15)
    g1 = BacksteppingGains()
    assert g1.u_bound_m_s2 == u_bound_m_s2(g1.di_length_m, g1.di_time_s, g1.k_di)
    g2 = BacksteppingGains(di_length_m=2.0 * g1.di_length_m, di_time_s=0.5 * g1.di_time_s)
    assert g2.u_bound_m_s2 == pytest.approx(8.0 * g1.u_bound_m_s2, rel=1e-14)


def test_default_system_is_the_simulated_vehicle_and_load():
    """The controller's model (M, m, d, g) and the simulator's default vehicle are one system,
    so a change of either default shows here."""
    from sim.physics.params import SimParams

    s, p = SystemParams(), SimParams.default()
    assert (s.vehicle_mass_kg, s.load_mass_kg, s.cable_length_m) == (p.vehicle.mass_kg, p.load.mass_kg,
                                                                      p.load.cable_length_m)
    assert s.gravity_m_s2 == p.g_m_s2
    # the simulator's hover command produces the controller's hover thrust (no bias by default)
    assert p.disturbance.thrust_bias_n == 0.0
    assert p.collective_thrust_n(p.hover_thrust_norm()) == pytest.approx(s.hover_thrust_n, rel=1e-12)


@pytest.mark.parametrize("cls, field, value", [
    (SystemParams, "vehicle_mass_kg", 0.0),
    (SystemParams, "load_mass_kg", -0.1),
    (SystemParams, "cable_length_m", math.nan),
    (SystemParams, "gravity_m_s2", "x"),
    (BacksteppingGains, "v_th", 0.0),
    (BacksteppingGains, "k_om", -1.0),
    (BacksteppingGains, "k_di", math.inf),
    (BacksteppingGains, "di_length_m", 0.0),
    (BacksteppingGains, "di_time_s", -0.4),
    (BacksteppingGains, "di_time_s", math.nan),
    (EstimatorParams, "k_b", -1.0),
    (EstimatorParams, "b_max_n", 0.0),
    (EstimatorParams, "eps_n", -0.3),
    (EstimatorParams, "delta", 0.0),
    (EstimatorParams, "n", 0),
    (EstimatorParams, "n", 1.5),
    (VehicleLimits, "thrust_min_n", -1.0),
    (VehicleLimits, "tilt_max_rad", 2.0),
    (VehicleLimits, "rate_max_rad_s", 0.0),
    (ThrustModelParams, "thrust_max_n", 0.0),
    (ThrustModelParams, "curve_factor", 1.5),
    (AttitudeGains, "k_roll_pitch_1_s", 0.0),
    (AttitudeGains, "rdot_filter_tau_s", -0.01),
])
def test_bad_value_names_the_field(cls, field, value):
    with pytest.raises(ValueError, match=field):
        cls(**{field: value})


def test_thrust_range_must_be_ordered():
    with pytest.raises(ValueError, match="thrust_max_n"):
        VehicleLimits(thrust_min_n=20.0, thrust_max_n=10.0)


def test_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError, match="load_mass_kg"):
        SystemParams().load_mass_kg = 1.0


def test_check_number_names_the_field_and_its_range():
    from app.core.validation import check_number

    check_number("x", 1.0, lo=0.0)
    check_number("x", 0.0, lo=0.0, lo_open=False)
    for value, kwargs, text in ((0.0, {"lo": 0.0}, "x must be > 0.0"), (float("nan"), {}, "x must be finite"),
                                ("abc", {}, "x must be a number"), (True, {}, "x must be a number"),
                                (2.0, {"hi": 1.0}, "x must be <= 1.0"), (1.0, {"hi": 1.0, "hi_open": True}, "x must be < 1.0")):
        with pytest.raises(ValueError, match=text):
            check_number("x", value, **kwargs)


def test_check_toml_number_refuses_quoted_numbers_and_returns_a_float():
    from app.core.validation import check_toml_number

    v = check_toml_number("mission.x", 2, lo=0.0)
    assert v == 2.0 and type(v) is float
    for value, kwargs, text in (("1.5", {}, "mission.x must be a number, got '1.5'"),
                                (True, {}, "mission.x must be a number"),
                                (float("inf"), {}, "mission.x must be finite"),
                                (-1, {"lo": 0.0, "lo_open": False}, "mission.x must be >= 0.0, got -1")):
        with pytest.raises(ValueError, match=text):
            check_toml_number("mission.x", value, **kwargs)


def test_vehicle_gains_name_a_bad_gain():
    from app.core.vehicle_control import VehicleGains

    VehicleGains(ki_z=0.0)  # an integral gain may be off
    for kwargs, text in (({"kp_z": 0.0}, "VehicleGains.kp_z must be > 0.0"),
                         ({"ki_xy": -1.0}, "VehicleGains.ki_xy must be >= 0.0"),
                         ({"max_vel_z_m_s": float("nan")}, "VehicleGains.max_vel_z_m_s must be finite")):
        with pytest.raises(ValueError, match=text):
            VehicleGains(**kwargs)
