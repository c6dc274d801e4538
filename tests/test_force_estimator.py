"""The horizontal force estimate (app.core.force_estimator, docs/disturbances.md): its
regressor against finite differences of V along the taut-cable flow (a sign error or a
missing term fails), the projection's bound and Lyapunov property, convergence to a constant
horizontal force in closed loop, and vehicles heavier / lighter than configured."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from app.core.controller import SlungLoadController
from app.core.errors import ConfigurationError
from app.core.estimator import cai_projection
from app.core.flight_config import (FLIGHT_GAINS, FORCE_ESTIMATE_GAINS, FlightConfig, derived_b_max_n,
                                    force_estimator_params)
from app.core.force_estimator import (ForceEstimatorParams, derived_d_max_n, force_estimate_step, force_regressor,
                                      n_dot_dv_from_phi)
from app.core.params import G_M_S2, SystemParams
from app.core.reference import HoldReference
from sim.scenarios.loader import load_scenario
from sim.scenarios.montecarlo import apply_values
from sim.scenarios.runner import flight_config_for, run_scenario

S = SystemParams()
M, m, d, g = S.vehicle_mass_kg, S.load_mass_kg, S.cable_length_m, S.gravity_m_s2


def _rhs(z, F_vehicle):
    """Taut-cable model (the paper's eqs. (1)-(3)) with a total force F_vehicle on the vehicle."""
    p, v, P, V = z[0:3], z[3:6], z[6:9], z[9:12]
    n = (P - p) / np.linalg.norm(P - p)
    Tb = m / (M + m) * (n @ F_vehicle + M * np.sum((V - v) ** 2) / d)
    return np.concatenate([v, Tb / m * n - [0, 0, g], V, F_vehicle / M - Tb / M * n - [0, 0, g]])


def _random_state(rng):
    p = np.array([0.0, 0.0, 1.0]) + rng.normal(0, 0.1, 3)
    v = rng.normal(0, 0.2, 3)
    n = np.array([0.0, 0.0, 1.0]) + rng.normal(0, 0.15, 3)
    n /= np.linalg.norm(n)
    P = p + d * n
    V = v + rng.normal(0, 0.3, 3)
    V -= n * ((V - v) @ n)  # taut: no relative velocity along the cable
    return np.concatenate([p, v, P, V])


@pytest.mark.parametrize("gains", [FLIGHT_GAINS, None])
def test_regressor_is_the_rate_of_v_a_force_on_the_vehicle_causes(gains):
    ctl = SlungLoadController(S, gains, jit=False) if gains is not None else SlungLoadController(S, jit=False)
    v_om = ctl.gains.v_om
    ref = HoldReference(np.array([0.0, 0.0, 1.0])).sample(0.0)
    rng = np.random.default_rng(7)
    for _ in range(10):
        z = _random_state(rng)
        o = ctl.step(z[0:3], z[3:6], z[6:9], z[9:12], ref, 0.0)
        f = rng.normal(0, 1.0, 3)
        U, r = o.thrust_n, o.thrust_dir_world
        dz = _rhs(z, U * r + f) - _rhs(z, U * r)

        def V_at(zz):
            return ctl.step(zz[0:3], zz[3:6], zz[6:9], zz[9:12], ref, 0.0).lyapunov_v

        h = 1e-6
        fd = (V_at(z + h * dz) - V_at(z - h * dz)) / (2 * h)
        ndv = n_dot_dv_from_phi(o.phi_dv, o.ux_norm_n, o.n_dot_ux_n, o.e_w, o.tau, M, m, v_om)
        y = np.array(force_regressor(o.n, o.e_w, ndv, M, m, d, v_om))
        assert y @ f == pytest.approx(fd, rel=1e-5, abs=1e-7)
        # the paper's scalar regressor is its component along r
        assert y @ r == pytest.approx(o.phi_dv, rel=1e-9, abs=1e-12)
        # a sign error in either term would not match
        assert not np.isclose(-(y @ f), fd, rtol=1e-3)


def test_projection_holds_the_box_and_never_helps_the_error_grow():
    p = ForceEstimatorParams(k_d=1.0, gamma_1_s=50.0, d_max_n=0.4, eps_n=0.1)
    rng = np.random.default_rng(3)
    dh = (0.0, 0.0, 0.0)
    for _ in range(20000):
        y = tuple(rng.normal(0, 50.0, 3))
        yf = tuple(rng.normal(0, 5.0, 3))
        dh = force_estimate_step(dh, 0.004, y, yf, p)
        assert abs(dh[0]) <= p.bound_n + 1e-12 and abs(dh[1]) <= p.bound_n + 1e-12 and dh[2] == 0.0
    # a force beyond the box (the observer reads 2 N): d_hat settles between d_max and the bound
    dh = (0.0, 0.0, 0.0)
    hist = []
    for _ in range(5000):
        dh = force_estimate_step(dh, 0.004, (0.0, 0.0, 0.0), (2.0, -2.0, 0.0), p)
        hist.append(dh)
    late = np.array(hist[-1000:])
    assert np.all((late[:, 0] > p.d_max_n) & (late[:, 0] <= p.bound_n)), late[:, 0].min()
    assert np.all((late[:, 1] < -p.d_max_n) & (late[:, 1] >= -p.bound_n)), late[:, 1].max()
    # Lyapunov property of the Cai projection: -(f - d_hat) (Proj(mu) - mu) <= 0 for |f| <= d_max
    for _ in range(5000):
        f = rng.uniform(-p.d_max_n, p.d_max_n)
        bh = rng.uniform(-p.bound_n, p.bound_n)
        mu = rng.normal(0, 10.0)
        assert -(f - bh) * (cai_projection(mu, bh, p.d_max_n, p.eps_n, p.delta, p.n) - mu) <= 1e-12


def test_box_from_the_stated_bounds():
    cfg = FlightConfig(drag_ff_vehicle_n_s_m=0.1, wind_bound_m_s=3.0, horizontal_force_bound_n=0.1)
    assert force_estimator_params(cfg).d_max_n == pytest.approx(derived_d_max_n(0.1, 3.0, 0.1)) == pytest.approx(0.4)
    assert force_estimator_params(FlightConfig(drag_ff_vehicle_n_s_m=0.2, wind_bound_m_s=5.0)).d_max_n == \
        pytest.approx(1.1)


@pytest.mark.parametrize("field", ["force_estimate_gain", "force_estimate_rate_1_s", "force_observer_rate_1_s",
                                   "wind_bound_m_s", "horizontal_force_bound_n", "vehicle_mass_tolerance_frac",
                                   "thrust_curve_tolerance_frac"])
def test_bad_settings_are_named(field):
    with pytest.raises(ConfigurationError, match=field):
        FlightConfig(**{field: float("nan")})
    with pytest.raises(ConfigurationError, match=field):
        FlightConfig(**{field: -1.0})


def _steady_wind_hold(force_on: bool):
    sc = load_scenario("hover", {"wind": {"mean_m_s": [0.8, -0.6, 0.0]}, "scenario": {"initial_swing_deg": 0.0}})
    cfg = flight_config_for(sc)
    if not force_on:
        cfg = dataclasses.replace(cfg, force_estimate_gain=0.0, force_estimate_rate_1_s=0.0,
                                  load_force_integral_n_m_s=0.0)
    else:
        cfg = dataclasses.replace(cfg, load_force_integral_n_m_s=0.0, **FORCE_ESTIMATE_GAINS)  # the estimate alone
    res = run_scenario(sc, flight_config=cfg, keep_commands=True, record=True)
    return sc, res


def test_estimate_converges_to_a_constant_horizontal_force_in_closed_loop():
    sc, res = _steady_wind_hold(True)
    assert res.summary["completed"], res.summary["failsafe"]
    tel = [c.telemetry for c in res.commands if c.telemetry["phase"] == "track"]
    t = np.array([x["t_s"] for x in tel])
    dh = np.array([x["force_hat_n"] for x in tel])
    late = t > t[-1] - 5.0
    # the wind force on vehicle and load: (c_V + c_l) w (the ground-velocity drag is modelled)
    c_sum = sc.sim.vehicle.linear_drag_n_s_m + sc.sim.load.linear_drag_n_s_m
    f_true = c_sum * np.array([0.8, -0.6])
    assert np.allclose(dh[late, 0:2].mean(axis=0), f_true, atol=0.1 * np.linalg.norm(f_true)), dh[late].mean(axis=0)
    # and the load holds its reference (a wrong sign of the compensation would push it away)
    L = res.log
    w = (L["phase"] == "track") & (L["t"] > L["t"][-1] - 5.0)
    e = (L["load"] - L["load_ref"])[w]
    assert np.abs(e[:, 0:2].mean(axis=0)).max() < 0.003, e.mean(axis=0)
    # without any horizontal estimate or integral the soft law leaves it well downwind
    _, res0 = _steady_wind_hold(False)
    L0 = res0.log
    w0 = (L0["phase"] == "track") & (L0["t"] > L0["t"][-1] - 5.0)
    e0 = (L0["load"] - L0["load_ref"])[w0]
    assert np.linalg.norm(e0[:, 0:2].mean(axis=0)) > 5 * np.linalg.norm(e[:, 0:2].mean(axis=0))


def test_the_force_estimate_key_reaches_the_flight_code():
    from sim.scenarios.loader import scenario_from_dict

    base = {"mission": {"reference": {"kind": "hold", "position_m": [0, 0, 1.5], "duration_s": 5.0}}}
    off = flight_config_for(scenario_from_dict(base))
    assert off.force_estimate_gain == off.force_estimate_rate_1_s == 0.0  # off by default
    on = flight_config_for(scenario_from_dict({**base, "flight": {"force_estimate": True}}))
    assert {k: getattr(on, k) for k in FORCE_ESTIMATE_GAINS} == FORCE_ESTIMATE_GAINS
    with pytest.raises(ValueError, match="force_estimate"):
        scenario_from_dict({**base, "flight": {"force_estimate": "yes"}})


def test_gust_is_three_times_better_than_the_shaped_baseline():
    """As shipped: the gust scenario's [flight] force_estimate = true flies the estimate."""
    sc = load_scenario("gust")
    assert sc.flight.force_estimate
    cfg = flight_config_for(sc)
    assert (cfg.force_estimate_gain, cfg.force_estimate_rate_1_s) == \
        (FORCE_ESTIMATE_GAINS["force_estimate_gain"], FORCE_ESTIMATE_GAINS["force_estimate_rate_1_s"])
    slung = run_scenario(sc, "slung").summary
    shaped = run_scenario(sc, "shaped").summary
    assert slung["completed"] and shaped["completed"]
    assert slung["rms_err_m"] * 3.0 <= shaped["rms_err_m"], (slung["rms_err_m"], shaped["rms_err_m"])


def _scaled_vehicle(name, **factors):
    sc = load_scenario(name)
    vals = {}
    for key, f in factors.items():
        sec, field = key.split("__")
        vals[f"{sec}.{field}"] = getattr(getattr(sc.sim, sec), field) * f
    return apply_values(sc, vals)


@pytest.mark.parametrize("name", ["liftoff", "paper-circle"])
@pytest.mark.parametrize("mass", [1.15, 0.9])
def test_heavier_and_lighter_vehicles_complete(name, mass):
    sc = _scaled_vehicle(name, vehicle__mass_kg=mass)
    cfg = dataclasses.replace(flight_config_for(sc), **FORCE_ESTIMATE_GAINS)
    s = run_scenario(sc, duration_s=40.0 if name == "paper-circle" else None, flight_config=cfg).summary
    if name == "paper-circle":  # 40 s of the 60 s circle: the flight is not over, but nothing failed
        assert s["failsafe"] is None and s["bounds_violation"] is None, s["failsafe"]
        assert s["max_err_m"] < 0.1
    else:
        assert s["completed"], s["failsafe"]
        assert s["rms_err_m"] <= 0.02 and s["max_swing_deg"] <= 10.0


def test_vehicle_mass_bound_follows_whether_the_vehicle_was_weighed():
    cfg = FlightConfig()
    dm = 0.15 * cfg.system.vehicle_mass_kg
    assert derived_b_max_n(cfg, vehicle_weighed=True, measured=True) == \
        pytest.approx(G_M_S2 * 0.1 * 0.144 + 0.25, abs=1e-12)
    curve = 0.15 * (cfg.system.vehicle_mass_kg + 0.144) * G_M_S2  # the thrust curve's 15 % at hover
    assert derived_b_max_n(cfg) == pytest.approx(G_M_S2 * (dm + 0.4 * 0.144) + 0.25 + curve, abs=1e-12)
    stated = dataclasses.replace(cfg, vehicle_mass_uncertainty_kg=0.05)
    assert derived_b_max_n(stated, vehicle_weighed=True) == derived_b_max_n(stated) == \
        pytest.approx(G_M_S2 * (0.05 + 0.4 * 0.144) + 0.25, abs=1e-12)


def test_monte_carlo_draws_the_flight_codes_thrust_curve_not_the_plants():
    from sim.scenarios.loader import parse_range
    from sim.scenarios.montecarlo import draw, reference_value, resolve_ranges

    sc = load_scenario("liftoff")
    assert reference_value(sc, "flight.thrust_scale") == (1.0, "flight.thrust_scale")
    rs = resolve_ranges(sc, [("flight.thrust_scale", "x0.85:1.15"), ("vehicle.mass_kg", "x0.85:1.15")])
    sc_i, vals = draw(sc, np.random.default_rng(4), list(rs))
    assert 0.85 <= vals["flight.thrust_scale"] <= 1.15
    assert sc_i.flight.thrust_scale == vals["flight.thrust_scale"] and sc_i.sim.rotors == sc.sim.rotors
    cfg = flight_config_for(sc_i)
    assert cfg.thrust_model.thrust_max_n == pytest.approx(flight_config_for(sc).thrust_model.thrust_max_n
                                                          * vals["flight.thrust_scale"])
    with pytest.raises(ValueError, match="flight.thrust_scale"):
        apply_values(sc, {"flight.thrust_scale": 0.0})
    assert parse_range("flight.thrust_scale", "x0.85:1.15").factor


def test_a_long_step_does_not_make_the_estimate_oscillate():
    # a stalled loop (0.1 s between two steps): gamma dt = 5, one Euler step would overshoot
    p = ForceEstimatorParams(k_d=0.3, gamma_1_s=50.0, d_max_n=0.4)
    dh = force_estimate_step((0.0, 0.0, 0.0), 0.1, (0.0, 0.0, 0.0), (0.2, -0.1, 0.0), p)
    assert 0.0 < dh[0] <= 0.2 + 1e-9 and -0.1 - 1e-9 <= dh[1] < 0.0
    assert dh[0] == pytest.approx(0.2, rel=0.05) and dh[1] == pytest.approx(-0.1, rel=0.05)
