"""Flight tuning of the slung-load law: the public r-rate feed-forward, the flight defaults
(time-scaled law inside the vehicle's limits), and validation of the new settings."""

import math

import numpy as np
import pytest

from app.core.controller import FlightController
from app.core.feasibility import law_box_extremes
from app.core.flight_config import FLIGHT_GAINS, FlightConfig
from app.core.params import AttitudeGains, BacksteppingGains, SystemParams, VehicleLimits
from app.core.reference import CircleReference
from sim.scenarios.runner import flight_config_for
from sim.scenarios.loader import load_scenario

SYS = SystemParams()


def _state_on(ref, t, tilt=0.05):
    s = ref.sample(t)
    n = np.array([math.sin(tilt), 0.0, math.cos(tilt)])
    return s, s.pos_m, s.vel_m_s, s.pos_m + SYS.cable_length_m * n, s.vel_m_s


def test_thrust_dir_rate_is_the_filtered_difference_of_the_sent_r():
    tau_f, dt = 0.02, 0.004
    fc = FlightController(gains=FLIGHT_GAINS, attitude_gains=AttitudeGains(rdot_filter_tau_s=tau_f), jit=False)
    np.testing.assert_array_equal(fc.thrust_dir_rate_world_1_s, np.zeros(3))
    ref = CircleReference((0.0, 0.0, 1.5), 1.0, 10.0)
    q = (1.0, 0.0, 0.0, 0.0)
    s, p, v, P, V = _state_on(ref, 1.0)
    o1 = fc.step(dt, p, v, P, V, q, s, 0.0)
    np.testing.assert_array_equal(fc.thrust_dir_rate_world_1_s, np.zeros(3))  # no previous r yet
    s, p, v, P, V = _state_on(ref, 1.0 + dt, tilt=0.06)
    o2 = fc.step(dt, p, v, P, V, q, s, 0.0)
    a = dt / (tau_f + dt)
    expect = a * (o2.thrust_dir_sent_world - o1.thrust_dir_sent_world) / dt
    np.testing.assert_allclose(fc.thrust_dir_rate_world_1_s, expect, rtol=1e-12, atol=1e-15)
    assert np.linalg.norm(expect) > 1e-3            # the cable moved: r moved
    got = fc.thrust_dir_rate_world_1_s
    got[:] = 99.0                                    # a copy: the controller's state is untouched
    np.testing.assert_allclose(fc.thrust_dir_rate_world_1_s, expect, rtol=1e-12)
    fc.reset()
    np.testing.assert_array_equal(fc.thrust_dir_rate_world_1_s, np.zeros(3))


def test_flight_defaults_are_the_scaled_law_inside_the_vehicle_limits():
    cfg = FlightConfig()
    assert cfg.gains == FLIGHT_GAINS and cfg.gains != BacksteppingGains()
    lim = VehicleLimits()
    B = cfg.gains.u_bound_m_s2
    hi, lo, tilt = law_box_extremes([0.0, 0.0, SYS.gravity_m_s2], B)
    # at hover, the law's whole bound fits in the thrust range and under the tilt limit
    assert SYS.total_mass_kg * hi < lim.thrust_max_n and SYS.total_mass_kg * lo > lim.thrust_min_n
    assert tilt < lim.tilt_max_rad
    # the scenarios fly these defaults; the paper reproduction keeps the paper's gains
    sc = load_scenario("paper-circle")
    assert flight_config_for(sc).gains == FLIGHT_GAINS
    assert flight_config_for(sc).estimator.model_jerk_psd == sc.flight.estimator_model_jerk_psd


@pytest.mark.parametrize("field", ["load_force_integral_n_m_s", "load_force_integral_max_n"])
def test_bad_force_integral_settings_are_named(field):
    with pytest.raises(ValueError, match=field):
        FlightConfig(**{field: -1.0})


def test_bad_model_jerk_density_in_a_scenario_is_named():
    with pytest.raises(ValueError, match="estimator_model_jerk_psd"):
        load_scenario("hover", {"flight": {"estimator_model_jerk_psd": -1.0}})
