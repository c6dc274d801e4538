"""The adaptive feed-forward along the path (app.core.path_adaptation): the update's signs,
rate, clamps and dead zone on a synthetic circle, its configuration keys, and the paper circle
flown on a vehicle whose drag, mass and motors differ from the configuration."""

from __future__ import annotations

import dataclasses
import math

import pytest

from app.core.path_adaptation import (PathAdaptationParams, law_stiffness_n_m, path_adaptation_step,
                                      path_feedforward_n)

P = PathAdaptationParams(rate_1_s=0.2)
K = law_stiffness_n_m(1.6, 0.35)


def _circle(t: float, radius=1.0, omega=0.63):
    c, s = math.cos(omega * t), math.sin(omega * t)
    return (-radius * omega * s, radius * omega * c, 0.0), (-radius * omega ** 2 * c, -radius * omega ** 2 * s, 0.0)


def _fly(residual_drag: float, residual_mass: float, seconds: float, p=P, k_true=K):
    """(alpha, beta) after ``seconds`` on a circle, the feed-forward fed back quasi-statically:
    the force left over, ``-c_res V* - m_res A*`` plus F_a, holds the error ``e = dF / K``."""
    st, dt = (0.0, 0.0), 0.004
    for i in range(int(seconds / dt)):
        v, a = _circle(i * dt)
        fa = path_feedforward_n(st, v, a)
        e = tuple((-residual_drag * v[j] - residual_mass * a[j] + fa[j]) / k_true for j in range(3))
        st = path_adaptation_step(st, dt, e, v, a, K, p)
    return st


def test_a_drag_left_over_makes_alpha_positive_and_a_lighter_vehicle_makes_beta_negative():
    """Behind along the path (drag not removed): alpha grows and pushes along V*; a vehicle
    lighter than configured (the law's force too large: the load runs inwards, along A*) gives
    beta < 0, a force against A*."""
    a, b = _fly(0.3, 0.0, 40.0)
    assert a == pytest.approx(0.3, rel=0.05) and abs(b) < 0.02
    a, b = _fly(0.0, -0.2, 40.0)  # the configuration's mass 0.2 kg above the vehicle's
    assert b == pytest.approx(-0.2, rel=0.05) and abs(a) < 0.02
    a, b = _fly(-0.1, 0.15, 40.0)
    assert a == pytest.approx(-0.1, rel=0.05) and b == pytest.approx(0.15, rel=0.05)


def test_the_rate_is_gamma_on_a_fast_path_and_holds_with_the_stiffness_misjudged():
    """After 1/gamma = 5 s about 1 - 1/e of the residual is learnt (the normalization's floor
    v0 slows it a little at 0.63 m/s); a stiffness misjudged by 2x changes only the rate."""
    a5, _ = _fly(0.3, 0.0, 5.0)
    assert 0.45 < a5 / 0.3 < 0.7
    a_soft, _ = _fly(0.3, 0.0, 60.0, k_true=2.0 * K)
    a_stiff, _ = _fly(0.3, 0.0, 60.0, k_true=0.5 * K)
    assert a_soft == pytest.approx(0.3, rel=0.05) and a_stiff == pytest.approx(0.3, rel=0.05)


def test_clamps_at_rest_off_and_non_finite():
    p = PathAdaptationParams(rate_1_s=0.2, alpha_max_n_s_m=0.1, beta_max_kg=0.05)
    a, b = _fly(0.5, -0.5, 60.0, p=p)
    assert a == pytest.approx(0.1) and b == pytest.approx(-0.05)
    st = (0.1, 0.05)
    # a reference at rest (a hover) learns nothing and adds no force
    assert path_adaptation_step(st, 0.004, (0.05, 0.02, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), K, P) == st
    assert path_feedforward_n(st, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)) == (0.0, 0.0, 0.0)
    v, acc = _circle(1.0)
    assert path_adaptation_step(st, 0.004, (0.05, 0.0, 0.0), v, acc, K, PathAdaptationParams()) == st  # off
    assert path_adaptation_step(st, 0.004, (math.nan, 0.0, 0.0), v, acc, K, P) == st
    assert path_feedforward_n((math.inf, 0.0), v, acc) == (0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="rate_1_s"):
        PathAdaptationParams(rate_1_s=-1.0)


def test_the_scenario_and_lab_file_keys_reach_the_flight_code():
    from app.core.errors import ConfigurationError
    from app.core.flight_config import FlightConfig, path_adaptation_params
    from sim.scenarios.loader import scenario_from_dict
    from sim.scenarios.runner import flight_config_for

    base = {"mission": {"reference": {"kind": "hold", "position_m": [0, 0, 1.5], "duration_s": 5.0}}}
    cfg = flight_config_for(scenario_from_dict(base))
    pp = path_adaptation_params(cfg)
    assert pp.rate_1_s == pytest.approx(0.2) and pp.alpha_max_n_s_m == pytest.approx(0.5)
    s = cfg.system
    assert pp.beta_max_kg == pytest.approx(0.3 * (s.vehicle_mass_kg + s.load_mass_kg))
    cfg = flight_config_for(scenario_from_dict({**base, "flight": {"path_adaptation_rate_1_s": 0.0}}))
    assert not path_adaptation_params(cfg).enabled
    with pytest.raises(ValueError, match="path_adaptation_rate_1_s"):
        scenario_from_dict({**base, "flight": {"path_adaptation_rate_1_s": -0.1}})
    with pytest.raises(ConfigurationError, match="path_adaptation_rate_1_s"):
        FlightConfig(path_adaptation_rate_1_s=50.0)


def test_the_paper_circle_on_a_draggy_light_vehicle_tracks_within_a_centimetre():
    """The paper circle on a vehicle of 0.92 N s/m drag (configured 0.1, learnt in flight),
    14 % lighter than configured, a thrust curve 11 % strong and motors 2.3x slow (draw 9 of the
    vehicle campaign): with the feed-forward within 1 cm rms over the last 30 s, both
    coefficients in the summary; without it, beyond the campaign's 2 cm bound (or a landing)."""
    import numpy as np

    from sim.scenarios.loader import load_scenario
    from sim.scenarios.montecarlo import draw
    from sim.scenarios.runner import flight_config_for, run_scenario
    from sim.scenarios.vehicle_campaign import vehicle_ranges

    sc, drawn = draw(load_scenario("paper-circle"), np.random.default_rng(9), vehicle_ranges())
    assert drawn["vehicle.linear_drag_n_s_m"] > 0.9 and drawn["vehicle.mass_kg"] < 0.9 * sc.flight.vehicle_mass_kg
    cfg = flight_config_for(sc)
    res = run_scenario(sc, flight_config=cfg, seed=9)
    s = res.summary
    assert s["completed"], s.get("failsafe")
    assert s["rms_err_m"] <= 0.01, s["rms_err_m"]
    # what it learnt is the sum of every such force (drag residual, mass, thrust curve, the slow
    # motors' lag), inside the clamps
    from app.core.flight_config import path_adaptation_params

    pp = path_adaptation_params(cfg)
    alpha, beta = s["path_ff_final"]
    assert 0.05 < abs(alpha) < pp.alpha_max_n_s_m and 0.05 < abs(beta) < pp.beta_max_kg, s["path_ff_final"]
    off = run_scenario(sc, flight_config=dataclasses.replace(cfg, path_adaptation_rate_1_s=0.0), seed=9).summary
    assert not off["completed"] or off["rms_err_m"] > 0.02, off


def test_a_leg_that_speeds_up_or_slows_down_teaches_little():
    """On a straight leg's start (A* along V*) the error is the law's own transient: the update
    is scaled by 1 / (1 + (a_t / a_t0)^2), so at a_t = 1 m/s^2 about 1 % of a turn's."""
    v, a_turn = (0.6, 0.0, 0.0), (0.0, 0.4, 0.0)
    e = (-0.01, -0.01, 0.0)
    turn = path_adaptation_step((0.0, 0.0), 0.004, e, v, a_turn, K, P)
    leg = path_adaptation_step((0.0, 0.0), 0.004, e, v, (1.0, 0.0, 0.0), K, P)
    assert turn[0] > 0.0 and turn[1] > 0.0
    assert 0.0 < leg[0] < 0.02 * turn[0]
