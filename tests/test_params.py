"""Parameter dataclasses: paper defaults, and a bad value refused with the field's name."""

import math

import pytest

from app.core.params import (AttitudeGains, BacksteppingGains, EstimatorParams, SystemParams,
                             ThrustModelParams, VehicleLimits)


def test_paper_defaults():
    s = SystemParams()
    assert (s.vehicle_mass_kg, s.load_mass_kg, s.cable_length_m, s.gravity_m_s2) == (1.442, 0.144, 0.5, 9.81)
    assert s.hover_thrust_n == pytest.approx(1.586 * 9.81)
    g = BacksteppingGains()
    assert (g.v_th, g.k_th, g.v_om, g.k_om, g.k_di) == (50, 1, 50, 1, 1)
    assert (g.di_length_m, g.di_time_s) == (1.0, 1.0)   # the paper's law, unscaled
    assert g.u_bound_m_s2 == 1.380
    e = EstimatorParams()
    assert (e.k_b, e.b_max_n, e.eps_n, e.delta, e.n) == (5, 0.25, 0.3, 0.01, 1)
    assert e.bound_n == pytest.approx(0.55)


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
    with pytest.raises(Exception):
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
