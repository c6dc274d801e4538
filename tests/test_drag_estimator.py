"""The in-flight drag estimate (app.core.drag_estimator): the update's sign, rate, box and
dead zone on synthetic observer forces, its configuration, and a closed-loop flight of a
vehicle with several times the configured drag."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from app.core.drag_estimator import (DragEstimatorParams, drag_filter_init, drag_filter_step, drag_flown,
                                     vertical_extra_n, vertical_filter_init, vertical_filter_step)
from app.core.errors import ConfigurationError
from app.core.flight_config import FlightConfig

P = DragEstimatorParams(enabled=True)


def _fly(c_true: float, c0: float, seconds: float, p=P, wind=(0.0, 0.0), speed=0.6, omega=0.6, noise=0.0, seed=0,
         straight=False):
    """(c flown, filter state) after ``seconds`` of a circle (or a straight line) at ``speed``,
    the coefficient flown fed back as in flight: the observer sees -(c - c_flown) V + w."""
    rng = np.random.default_rng(seed)
    st, dt = drag_filter_init(c0, p), 0.004
    c = c0
    for k in range(int(seconds / dt)):
        th = 0.0 if straight else omega * k * dt
        v = (-speed * math.sin(th), speed * math.cos(th), 0.0)
        f = (-(c_true - c) * v[0] + wind[0] + noise * rng.standard_normal(),
             -(c_true - c) * v[1] + wind[1] + noise * rng.standard_normal(), 0.0)
        st = drag_filter_step(st, dt, f, v, c, p)
        c = drag_flown(st, p)
    return c, st


def test_more_drag_than_configured_raises_the_estimate_and_less_lowers_it():
    # the sign: an unexplained force against the velocity is drag the model lacks
    assert _fly(0.8, 0.1, 0.5)[0] > 0.2
    assert _fly(0.05, 0.5, 0.5)[0] < 0.4


def test_the_estimate_converges_within_seconds_whatever_the_speed():
    for speed in (0.3, 0.6, 1.5):
        c, _ = _fly(0.8, 0.1, 5.0, speed=speed)
        assert c == pytest.approx(0.8, abs=0.02), speed


def test_no_update_in_a_hover_or_on_non_finite_input():
    st = drag_filter_init(0.1, P)
    assert drag_filter_step(st, 0.004, (0.5, 0.5, 0.0), (0.03, 0.03, 0.0), 0.1, P)[0] == st[0]  # 0.04 m/s
    assert drag_filter_step(st, 0.004, (math.nan, 0.0, 0.0), (0.6, 0.0, 0.0), 0.1, P) == st
    assert drag_filter_step(st, 0.004, (0.1, 0.0, 0.0), (math.inf, 0.0, 0.0), 0.1, P) == st
    # a long hover: the uncertainty grows back to (never past) its initial value
    for _ in range(100000):
        st = drag_filter_step(st, 0.004, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.1, P)
    assert st[1][0][0] == pytest.approx(P.sigma_drag_n_s_m ** 2)


def test_the_coefficient_flown_stays_in_its_box():
    assert _fly(5.0, 0.1, 30.0)[0] == pytest.approx(P.max_n_s_m)
    assert _fly(-1.0, 0.1, 30.0)[0] == 0.0  # a force along the velocity (a push) never makes drag negative


def test_a_steady_wind_is_told_apart_from_drag_on_a_circle():
    c, st = _fly(0.6, 0.1, 40.0, wind=(0.15, -0.1), noise=0.05)
    assert c == pytest.approx(0.6, abs=0.03)
    assert st[0][1] == pytest.approx(0.15, abs=0.03) and st[0][2] == pytest.approx(-0.1, abs=0.03)
    # and it does not swing with the lap: the last 10 s stay within a few hundredths
    cs = [_fly(0.6, 0.1, t, wind=(0.15, -0.1))[0] for t in (30.0, 32.5, 35.0, 37.5, 40.0)]
    assert max(cs) - min(cs) < 0.02, cs


def test_on_a_straight_leg_drag_and_wind_are_not_separable_and_the_estimate_stays_bounded():
    c, st = _fly(0.6, 0.1, 20.0, wind=(0.0, 0.1), straight=True)  # along +y at 0.6 m/s, wind along the leg
    (c_est, _, w_y), cov = st
    # what it sees, -c V + w along the leg, is fitted; how it splits is not known ...
    assert -c_est * 0.6 + w_y == pytest.approx(-0.6 * 0.6 + 0.1, abs=0.01)
    assert abs(c - 0.6) > 0.1
    # ... and the filter says so: c's variance stays far above the circle's after as long
    _, circle = _fly(0.6, 0.1, 20.0, wind=(0.0, 0.1))
    assert cov[0][0] > 100 * circle[1][0][0]


def test_configuration_is_checked_with_the_key_named():
    with pytest.raises(ConfigurationError, match="drag_estimate"):
        FlightConfig(drag_estimate="yes")
    with pytest.raises(ConfigurationError, match="drag_estimate_max_n_s_m"):
        FlightConfig(drag_ff_vehicle_n_s_m=2.0, drag_estimate_max_n_s_m=1.5)
    with pytest.raises(ValueError, match="DragEstimatorParams.sigma_force_n"):
        DragEstimatorParams(sigma_force_n=math.nan)


@pytest.mark.slow
def test_a_vehicle_with_eight_times_the_configured_drag_flies_the_paper_circle_within_bounds():
    """The paper circle (0.63 m/s) on a vehicle of 0.8 N s/m drag configured as the bench's
    0.1 N s/m: with the estimate the law learns the drag and tracks within the 2 cm bound;
    without it the drag costs several cm. The estimate is logged on every tick."""
    from sim.scenarios.loader import load_scenario
    from sim.scenarios.runner import flight_config_for, run_scenario

    sc = load_scenario("paper-circle")
    sc = dataclasses.replace(sc, sim=dataclasses.replace(
        sc.sim, vehicle=dataclasses.replace(sc.sim.vehicle, linear_drag_n_s_m=0.8)))
    cfg = flight_config_for(sc)
    assert cfg.drag_ff_vehicle_n_s_m == pytest.approx(0.1) and cfg.drag_estimate
    res = run_scenario(sc, flight_config=cfg)
    s = res.summary
    assert s["completed"], s.get("failsafe")
    assert s["rms_err_m"] <= 0.02, s["rms_err_m"]
    assert s["drag_v_final_n_s_m"] == pytest.approx(0.8, rel=0.15)
    off = run_scenario(sc, flight_config=dataclasses.replace(cfg, drag_estimate=False)).summary
    assert not off["completed"] or off["rms_err_m"] > 2 * s["rms_err_m"], off


def test_the_scenario_and_lab_file_keys_reach_the_flight_code():
    from sim.scenarios.loader import scenario_from_dict
    from sim.scenarios.runner import flight_config_for

    base = {"mission": {"reference": {"kind": "hold", "position_m": [0, 0, 1.5], "duration_s": 5.0}}}
    cfg = flight_config_for(scenario_from_dict(base))
    assert cfg.drag_estimate is True and cfg.drag_estimate_max_n_s_m == pytest.approx(1.5)
    sc = scenario_from_dict({**base, "flight": {"estimate_drag": False, "vehicle_drag_max_n_s_m": 0.8}})
    cfg = flight_config_for(sc)
    assert cfg.drag_estimate is False and cfg.drag_estimate_max_n_s_m == pytest.approx(0.8)
    with pytest.raises(ValueError, match="vehicle_drag_max_n_s_m"):
        scenario_from_dict({**base, "flight": {"vehicle_drag_n_s_m": 0.9, "vehicle_drag_max_n_s_m": 0.5}})


def _climbs(c_true: float, c_flown: float, w_z: float, seconds: float, p=P):
    """The vertical filter after ``seconds`` of climbs and descents at 0.4 m/s with holds between
    (4 s each leg): the observer sees -(c_true - c_flown) V_z + w_z."""
    st, dt = vertical_filter_init(c_flown, p), 0.004
    for k in range(int(seconds / dt)):
        leg = int(k * dt / 4.0) % 4  # climb, hold, descend, hold
        vz = (0.4, 0.0, -0.4, 0.0)[leg]
        st = vertical_filter_step(st, dt, -(c_true - c_flown) * vz + w_z, vz, c_flown, p)
    return st


def test_the_vertical_filter_learns_the_climbs_drag_beside_a_thrust_error():
    # the sign: a force against the climb rate is drag; a steady force is the bias w_z
    (cz, wz), _ = _climbs(0.8, 0.1, 0.3, 32.0)
    assert cz == pytest.approx(0.8, abs=0.03) and wz == pytest.approx(0.3, abs=0.03)
    (cz, wz), _ = _climbs(0.05, 0.5, -0.2, 32.0)
    assert cz == pytest.approx(0.05, abs=0.03) and wz == pytest.approx(-0.2, abs=0.03)
    # whatever the horizontal coefficient flown beside it
    assert _climbs(0.8, 0.6, 0.0, 32.0)[0][0] == pytest.approx(0.8, abs=0.03)
    st = vertical_filter_init(0.1, P)
    assert vertical_filter_step(st, 0.004, math.nan, 0.4, 0.1, P) == st
    assert vertical_filter_step(st, 0.004, 0.1, math.inf, 0.1, P) == st
    assert vertical_filter_step(st, 0.0, 0.1, 0.4, 0.1, P) == st


def test_the_vertical_share_flown_is_the_clamped_coefficient_beyond_the_horizontal():
    st = ((0.7, 0.2), ((0.0, 0.0), (0.0, 0.0)))
    assert vertical_extra_n(st, P, 0.3, 0.5) == pytest.approx((0.7 - 0.3) * 0.5)
    assert vertical_extra_n(((9.0, 0.0), st[1]), P, 0.3, 0.5) == pytest.approx((P.max_n_s_m - 0.3) * 0.5)
    assert vertical_extra_n(((-1.0, 0.0), st[1]), P, 0.3, -0.5) == pytest.approx((0.0 - 0.3) * -0.5)


@pytest.mark.slow
def test_a_vehicle_with_drag_climbs_with_the_load_on_its_reference(monkeypatch):
    """liftoff on a vehicle of 0.9 N s/m, configured 0.1: the vertical coefficient learnt in the
    climb (1.2 cm at worst, 0.8 cm rms); without its share the load lags the climb and
    overshoots the stop (2.6 cm, 1.4 cm rms)."""
    import app.core.flight as flight
    from sim.scenarios.loader import load_scenario
    from sim.scenarios.montecarlo import apply_values
    from sim.scenarios.runner import run_scenario

    sc = apply_values(load_scenario("liftoff"), {"vehicle.linear_drag_n_s_m": 0.9})
    s = run_scenario(sc).summary
    assert s["completed"], s.get("failsafe")
    assert s["drag_vz_final_n_s_m"] > 0.5, s["drag_vz_final_n_s_m"]
    assert s["max_err_m"] < 0.016 and s["rms_err_m"] < 0.011, (s["max_err_m"], s["rms_err_m"])
    # the one coefficient: the vertical component flies the horizontal estimate
    monkeypatch.setattr(flight.FlightComputer, "drag_vz_n_s_m", property(lambda fc: fc.drag_v_n_s_m))
    monkeypatch.setattr(flight, "vertical_extra_n", lambda *a: 0.0)
    off = run_scenario(sc).summary
    assert off["max_err_m"] > 1.5 * s["max_err_m"] and off["rms_err_m"] > 1.4 * s["rms_err_m"], off


def _step_reference(state, dt_s, f_obs_n, vel_m_s, c_flown, p):
    """The filter's step in its general matrix form (P h, s, k, theta, P over the three
    entries), the form the flight code's written-out step must match to the bit."""
    th, Pc = state
    vx, vy, fx, fy = float(vel_m_s[0]), float(vel_m_s[1]), float(f_obs_n[0]), float(f_obs_n[1])
    if not (dt_s > 0.0 and all(math.isfinite(x) for x in (vx, vy, fx, fy))):
        return state
    q = (p.walk_drag_n_s_m ** 2 * dt_s, p.walk_wind_n ** 2 * dt_s, p.walk_wind_n ** 2 * dt_s)
    caps = (p.sigma_drag_n_s_m ** 2, p.sigma_wind_n ** 2, p.sigma_wind_n ** 2)
    Pm = [list(r) for r in Pc]
    for i in range(3):
        Pm[i][i] = min(Pm[i][i] + q[i], caps[i])
    t = list(th)
    if vx * vx + vy * vy >= p.min_speed_m_s * p.min_speed_m_s:
        for h, z in (((-vx, 1.0, 0.0), fx - c_flown * vx), ((-vy, 0.0, 1.0), fy - c_flown * vy)):
            ph = [Pm[i][0] * h[0] + Pm[i][1] * h[1] + Pm[i][2] * h[2] for i in range(3)]
            s = h[0] * ph[0] + h[1] * ph[1] + h[2] * ph[2] + p.sigma_force_n ** 2
            k = [ph[i] / s for i in range(3)]
            innov = z - (h[0] * t[0] + h[1] * t[1] + h[2] * t[2])
            t = [t[i] + k[i] * innov for i in range(3)]
            Pm = [[Pm[i][j] - k[i] * ph[j] for j in range(3)] for i in range(3)]
    return tuple(t), tuple(tuple(r) for r in Pm)


def test_the_written_out_step_is_the_matrix_form_to_the_bit():
    rng = np.random.default_rng(7)
    for trial in range(40):
        st = drag_filter_init(float(rng.uniform(0.0, 1.0)), P)
        ref = st
        for _ in range(200):
            v = tuple(float(x) for x in rng.normal(0.0, 0.8, 3)) if trial % 4 else (0.01, -0.02, 0.0)
            f = tuple(float(x) for x in rng.normal(0.0, 0.3, 3))
            c = float(rng.uniform(0.0, 1.0))
            st = drag_filter_step(st, 0.004, f, v, c, P)
            ref = _step_reference(ref, 0.004, f, v, c, P)
            assert st == ref
            assert all(type(x) is float for x in st[0]) and all(type(x) is float for r in st[1] for x in r)
