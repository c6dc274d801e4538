"""Preflight fits the law's length and time scales to the mission (app.core.envelope): the
chosen scales pass the feasibility check with the stated margin, the configured (tuned) scales
are kept when they fit, the bound is the largest that fits, and a mission no scaling can fly
is refused with the reason."""

import math

import pytest

from app.core.envelope import LENGTH_MIN_M, TIME_MAX_S, fit_law_scale, law_box_ok, tightened_limits
from app.core.feasibility import check_feasibility
from app.core.flight_config import FLIGHT_GAINS, FlightConfig
from app.core.flight import preflight_report
from app.core.params import BacksteppingGains, SystemParams, VehicleLimits
from app.core.reference import CircleReference, HoldReference, WaypointReference
from sim.scenarios.loader import load_scenario

SYS = SystemParams()
LIM = VehicleLimits()


def _circle(rev_per_s):
    return CircleReference((0.0, 0.0, 1.5), 1.0, 1.0 / rev_per_s)


def test_twice_speed_circle_is_refused_as_configured_and_flies_fitted():
    ref = _circle(0.2)
    fixed = check_feasibility(ref, SYS, LIM, t_end_s=5.0, dt_s=0.02, gains=FLIGHT_GAINS)
    assert "law_tilt" in {f.condition for f in fixed.failures}
    fit = fit_law_scale(ref, SYS, LIM, FLIGHT_GAINS, t_end_s=5.0, margin=0.1)
    assert fit.ok and fit.changed and not fit.reasons
    # the time scale (stiffness) is kept, the length shrunk
    assert fit.time_s == FLIGHT_GAINS.di_time_s
    assert LENGTH_MIN_M <= fit.length_m < FLIGHT_GAINS.di_length_m
    # passes the whole check at the tightened limits: tilt <= 0.9 tilt_max, thrust <= 0.9 max
    tight = tightened_limits(LIM, 0.1)
    assert tight.tilt_max_rad == pytest.approx(0.9 * LIM.tilt_max_rad)
    rep = check_feasibility(ref, SYS, tight, t_end_s=5.0, dt_s=0.02, gains=fit.gains)
    assert rep.ok, rep.message
    assert rep.margins["law_tilt"][0] <= 0.9 * LIM.tilt_max_rad
    # and it is the largest such bound: 2 % more breaks the tightened tilt limit
    worse = BacksteppingGains(**{**fit.gains.__dict__, "di_length_m": fit.length_m * 1.02})
    assert not check_feasibility(ref, SYS, tight, t_end_s=5.0, dt_s=0.02, gains=worse).ok


def test_configured_scales_are_kept_when_they_fit_with_margin():
    soft = BacksteppingGains(v_th=50.0, k_th=2.0, v_om=5.0, k_om=3.0, di_length_m=0.15, di_time_s=0.35)
    fit = fit_law_scale(HoldReference((0.0, 0.0, 1.5)), SYS, LIM, soft, t_end_s=5.0, margin=0.1)
    assert fit.ok and not fit.changed
    assert (fit.length_m, fit.time_s) == (0.15, 0.35)
    assert fit.gains == soft
    assert fit.b_max_m_s2 > soft.u_bound_m_s2


def test_vectorized_box_check_agrees_with_the_feasibility_check():
    ref = WaypointReference([(-2.0, 0.0, 1.5), (2.0, 0.0, 1.5)], 2.0, 1.5)
    import numpy as np
    ts = np.arange(0.0, ref.duration_s, 0.02)
    G = np.array([np.asarray(ref.sample(t).acc_m_s2) for t in ts]) + np.array([0.0, 0.0, SYS.gravity_m_s2])
    for L in (0.1, 0.2, 0.25, 0.3):
        g = BacksteppingGains(di_length_m=L, di_time_s=0.35)
        rep = check_feasibility(ref, SYS, LIM, t_end_s=float(ts[-1]), dt_s=0.02, gains=g)
        law_ok = not {f.condition for f in rep.failures} & {"law_tilt", "law_thrust_max", "law_thrust_min"}
        assert law_box_ok(G, g.u_bound_m_s2, SYS.total_mass_kg, LIM) == law_ok, L


def test_time_scale_grows_when_the_length_reaches_its_minimum():
    # a tight tilt limit: the bound must be tiny, so L stops at its minimum and tau grows
    lim = VehicleLimits(tilt_max_rad=math.radians(13.0))
    fit = fit_law_scale(_circle(0.2), SYS, lim, FLIGHT_GAINS, t_end_s=5.0, margin=0.1)
    assert fit.ok, fit.reasons
    assert fit.length_m == LENGTH_MIN_M
    assert FLIGHT_GAINS.di_time_s < fit.time_s <= TIME_MAX_S
    assert check_feasibility(_circle(0.2), SYS, tightened_limits(lim, 0.1), t_end_s=5.0, dt_s=0.02,
                             gains=fit.gains).ok


def test_impossible_missions_are_refused_with_the_reason():
    # the reference alone tilts past the (tightened) limit: no scaling helps
    fit = fit_law_scale(_circle(0.5), SYS, LIM, FLIGHT_GAINS, t_end_s=2.0, margin=0.1)
    assert not fit.ok
    assert any(r.startswith("tilt fails") and "no law scale can fly it" in r for r in fit.reasons), fit.reasons
    # the reference fits, but no bound in the stated range leaves room for the law
    lim = VehicleLimits(tilt_max_rad=math.radians(10.4))
    fit = fit_law_scale(_circle(0.2), SYS, lim, FLIGHT_GAINS, t_end_s=5.0, margin=0.1)
    assert not fit.ok
    assert len(fit.reasons) == 1 and fit.reasons[0].startswith("no law scale in L 0.05..0.27 m, tau 0.35..1 s passes")
    assert "slow the mission down" in fit.reasons[0]


def test_preflight_fits_the_fast_builtins_and_fixed_scales_refuse_them():
    for name in ("circle-fast", "waypoint-fast"):
        sc = load_scenario(name)
        reasons, fit = preflight_report(sc.mission, FlightConfig())
        assert reasons == [] and fit.ok and fit.changed, (name, reasons)
        reasons, _ = preflight_report(sc.mission, FlightConfig(law_scale_fit=False))
        assert any("law_tilt fails" in r for r in reasons), (name, reasons)
    # the vehicle-only controllers have no law scales
    assert preflight_report(load_scenario("hover").mission, FlightConfig(controller="baseline"))[1] is None


def test_slung_check_prints_the_chosen_scales(capsys, tmp_path):
    import json

    from app.cli import main

    out_json = tmp_path / "c.json"
    assert main(["check", "circle-fast", "--json", str(out_json)]) == 0
    out = capsys.readouterr().out
    line = next(ln for ln in out.splitlines() if ln.startswith("controller slung: law scales"))
    fit = fit_law_scale(_circle(0.2), SYS, LIM, FLIGHT_GAINS, t_end_s=30.0)
    assert f"L {fit.length_m:.4g} m, tau 0.35 s (fitted to the mission" in line
    js = json.loads(out_json.read_text())["law_scale"]
    assert js["ok"] and js["changed"] and js["di_length_m"] == pytest.approx(fit.length_m, rel=1e-9)
    assert main(["check", "circle-fast", "--controller", "baseline"]) == 0
    assert "no law scales" in capsys.readouterr().out
