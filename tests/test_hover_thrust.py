"""The hover-thrust check on take-off, the bare cascade's drag feed-forward and the stated
tracking bound (simulated time).

Found flying a real PX4 SITL: a bare vehicle configured with its mass but the default thrust
curve passed every pre-flight row, held 0.246 m below the reference and was reported
"mission COMPLETED"; and the bare cascade had no drag term, so with SIH's 1 N s/m a 0.5 m
circle lagged by 16 degrees (0.13 m rms). ``[flight] thrust_scale`` gives the flight code a
wrong thrust model on purpose (0.7: its model says the motors make 70 % of what they do)."""

from __future__ import annotations

import dataclasses as dc
import math
import re

import numpy as np
import pytest

from app.core.errors import ConfigurationError
from app.core.flight_config import FlightConfig
from app.core.hover_thrust import HoverThrustEstimator, HoverThrustParams
from app.core.params import G_M_S2, ThrustModelParams
from app.core.phases import Phase, PhaseInputs, PhaseMachine, PhaseParams
from app.core.thrust_model import thrust_force_n
from app.core.tracking_bound import TrackingBound
from sim.scenarios.loader import load_scenario, scenario_from_dict
from sim.scenarios.montecarlo import judge
from sim.scenarios.runner import flight_config_for, run_scenario

M = 1.442
MODEL = ThrustModelParams(thrust_max_n=33.2, curve_factor=0.3)
FIGURES = re.compile(r"measured hover thrust ([0-9.]+) N at u = ([0-9.]+), configured model gives ([0-9.]+) N "
                     r"\(([+-][0-9]+) %")


def _synthetic(est: HoverThrustEstimator, k_true, t0: float, T: float, rng, dt=0.004, noise=0.1, c=0.0):
    """Feed ``est`` a hovering vehicle whose thrust is ``k_true(t)`` times the model's, tilted a
    little, moving up and down, with white acceleration noise [m/s^2]."""
    t = t0
    while t < t0 + T:
        u = 0.5 + 0.05 * math.sin(2.0 * t)
        tilt = 0.1 * math.sin(0.7 * t)
        q = (math.cos(tilt / 2), math.sin(tilt / 2), 0.0, 0.0)
        vz = 0.2 * math.cos(1.3 * t)
        k = k_true(t) if callable(k_true) else k_true
        az = (k * thrust_force_n(u, MODEL) * math.cos(tilt) - c * vz) / M - G_M_S2
        est.update(t, u, q, 1.0, vz, az + noise * rng.standard_normal(), True)
        t += dt
    return t


# ------------------------------------------------------------------------------ the estimator
@pytest.mark.parametrize("k_true", [0.8, 1.0, 1.25])
def test_estimator_converges_to_the_force_ratio_on_synthetic_data(k_true):
    """Defining property: M (a_z + g) + c V_z = k F(u) cos(tilt); k within 0.5 % and 3 std."""
    est = HoverThrustEstimator(M, G_M_S2, MODEL, drag_n_s_m=0.3)
    est.set_ground_height(0.1)
    rng = np.random.default_rng(1)
    _synthetic(est, k_true, 0.0, 0.5, rng, c=0.3)
    assert not est.converged  # less than min_time_s (1 s) of samples
    _synthetic(est, k_true, 0.5, 2.5, rng, c=0.3)
    assert est.converged and est.std <= 0.01
    assert abs(est.k - k_true) < 0.005 and abs(est.k - k_true) < 3.0 * est.std, (est.k, est.std)
    # the stated variance is not optimistic for correlated samples (tau_c = 0.1 s) either
    assert est.std > 0.001
    f = est.hover_figures()
    assert f["hover_thrust_n"] == pytest.approx(est.k * M * G_M_S2, rel=1e-9)
    assert f["model_hover_thrust_n"] == pytest.approx(M * G_M_S2, rel=1e-9)
    assert thrust_force_n(f["hover_thrust_norm"], MODEL) * est.k == pytest.approx(M * G_M_S2, rel=1e-6)
    assert (est.check(0.15) is None) == (abs(k_true - 1.0) <= 0.15)


def test_estimator_rejects_the_ground_low_thrust_and_tilt_and_tracks_a_slow_change():
    est = HoverThrustEstimator(M, G_M_S2, MODEL, params=HoverThrustParams(tracking_tau_s=2.0))
    est.set_ground_height(0.1)
    level = (1.0, 0.0, 0.0, 0.0)
    assert not est.update(0.0, 0.5, level, 0.12, 0.0, 0.0, True)    # 2 cm above where it stood
    assert not est.update(0.01, 0.5, level, 1.0, 0.0, 0.0, False)   # not airborne (landed)
    assert not est.update(0.02, 0.05, level, 1.0, 0.0, 0.0, True)   # low thrust
    tilt = math.radians(40.0)
    assert not est.update(0.03, 0.5, (math.cos(tilt / 2), math.sin(tilt / 2), 0.0, 0.0), 1.0, 0.0, 0.0, True)
    assert not est.update(0.04, 0.5, level, 1.0, 0.0, 5.0, True)     # |a_z| beyond 3 m/s^2
    assert not est.update(0.05, math.nan, level, 1.0, 0.0, 0.0, True)
    assert est.accepted == 0 and est.rejected == 6 and est.k == 1.0
    rng = np.random.default_rng(2)
    t = _synthetic(est, 1.2, 1.0, 3.0, rng)
    assert est.converged and abs(est.k - 1.2) < 0.005
    est.start_tracking()  # the battery sags: k falls by 10 %, followed with the forgetting (tau 2 s)
    _synthetic(est, 1.08, t, 12.0, rng)
    assert abs(est.k - 1.08) < 0.01, est.k


# ------------------------------------------------------------------------------ configuration
def test_thrust_scale_and_bounds_are_validated_naming_the_key(tmp_path):
    sc = load_scenario("sim/scenarios/examples/hover-bare.toml", {"flight": {"thrust_scale": 0.8}})
    assert flight_config_for(sc).thrust_model.thrust_max_n == pytest.approx(0.8 * 4 * 8.3)
    for bad in (0.0, -1.0, "0.8", 20.0):
        with pytest.raises(ValueError, match=r"hover-bare.toml: flight.thrust_scale must be"):
            load_scenario("sim/scenarios/examples/hover-bare.toml", {"flight": {"thrust_scale": bad}})
    with pytest.raises(ValueError, match=r"flight.max_tracking_error_m must be > 0"):
        load_scenario("sim/scenarios/examples/hover-bare.toml", {"flight": {"max_tracking_error_m": 0.0}})
    sc = load_scenario("sim/scenarios/examples/hover-bare.toml",
                       {"flight": {"max_tracking_error_m": 0.05, "hover_thrust_tolerance_frac": 0.1}})
    cfg = flight_config_for(sc)
    assert cfg.max_tracking_error_m == 0.05 and cfg.hover_thrust_tolerance_frac == 0.1
    assert FlightConfig().max_tracking_error_m == 0.1 and FlightConfig().hover_thrust_tolerance_frac == 0.4
    with pytest.raises(ConfigurationError, match="FlightConfig.hover_thrust_tolerance_frac"):
        FlightConfig(hover_thrust_tolerance_frac=0.0)
    with pytest.raises(ConfigurationError, match="FlightConfig.hover_thrust_check must be true or false"):
        FlightConfig(hover_thrust_check=1)


def test_tracking_bound_needs_the_error_held_for_the_persist_time():
    b = TrackingBound(0.1, 1.0)
    for i in range(100):  # 0.12 m for 0.99 s, then back within
        assert b.update(i * 0.01, 0.12) is None
    assert b.update(1.0, 0.05) is None and not b.violated
    assert b.max_error_m == pytest.approx(0.12)
    texts = [b.update(2.0 + i * 0.01, 0.2 if i != 50 else math.nan) for i in range(101)]
    assert [t for t in texts if t] == [b.text] and texts[100] == b.text  # declared once, after 1 s
    assert b.violation_start_s == pytest.approx(2.0)
    assert "0.100 m bound for 1 s from t = 2.00 s" in b.text and "0.200 m" in b.text


def test_phase_machine_lands_on_a_refused_hover_thrust_check_in_takeoff():
    pm = PhaseMachine(PhaseParams())
    pm.phase, pm.since_s = Phase.TAKEOFF, 0.0
    d = pm.step(PhaseInputs(now_s=1.0, armed=True, landed=False, segment_done=True, hover_thrust_refusal="k off"))
    assert d.phase == Phase.FAILSAFE_LAND and d.entered
    assert pm.failsafe.startswith("hover-thrust check failed: k off") and "load stays on the floor" in pm.failsafe


# ------------------------------------------------------------------------------ a bare vehicle
def _bare_hover(scale: float):
    return load_scenario("sim/scenarios/examples/hover-bare.toml", {"flight": {"thrust_scale": scale}})


def test_bare_hover_with_a_30_percent_wrong_thrust_curve_is_refused_before_the_mission():
    r = run_scenario(_bare_hover(0.7), record=True)
    s = r.summary
    phases = [p["phase"] for p in s["phases"]]
    assert phases == ["preflight", "takeoff", "failsafe_land", "done"], s["phases"]
    assert not s["completed"] and Phase.TRACK.value not in phases
    assert s["failsafe"].startswith("hover-thrust check failed: measured hover thrust")
    assert "check [flight] vehicle_mass_kg and the thrust curve" in s["failsafe"]
    m = FIGURES.search(s["failsafe"])
    assert m, s["failsafe"]
    measured, model, pct = float(m.group(1)), float(m.group(3)), int(m.group(4))
    assert model == pytest.approx(M * G_M_S2, abs=0.05)     # the configured model at its hover throttle
    assert measured / model == pytest.approx(1 / 0.7, rel=0.03)  # what the vehicle makes there
    assert abs(pct - 43) <= 3
    h = s["hover_thrust"]
    assert h["checked"] and h["refusal"] and h["thrust_scale"] == pytest.approx(1 / 0.7, rel=0.03)
    assert s["identification"]["text"].startswith("no load: nothing to identify; refused: measured hover thrust")
    # it never left the take-off's height: refused at the top of the climb, then landed
    assert np.nanmax(r.log["vehicle"][:, 2]) < 1.1


def test_bare_hover_10_percent_off_flies_the_measured_thrust_within_2_cm():
    r = run_scenario(_bare_hover(0.9), record=True, keep_commands=True)
    s = r.summary
    assert s["completed"] and s["failsafe"] is None and s["bounds_violation"] is None, s["phases"]
    h = s["hover_thrust"]
    assert h["checked"] and h["refusal"] is None
    assert s["thrust_scale"] == pytest.approx(1 / 0.9, rel=0.01), s["thrust_scale"]
    track = r.log["phase"] == "track"
    err = np.linalg.norm(r.log["vehicle"][track] - r.log["vehicle_ref"][track], axis=1)
    assert err.max() < 0.02, err.max()
    # logged every step; the take-off waited for the check, which is in its reason
    tel = [c.telemetry for c in r.commands if c.phase == Phase.TRACK]
    assert all(t["thrust_scale"] == pytest.approx(1 / 0.9, rel=0.01) and not t["bounds_violation"] for t in tel)
    assert all(math.isfinite(t["hover_thrust_n"]) for t in tel)
    takeoff_done = next(p for p in s["phases"] if p["phase"] == "track")
    assert "measured hover thrust" in takeoff_done["reason"] and "within 40 %, flying it" in takeoff_done["reason"]
    assert "flying it" in s["identification"]["text"]


def test_check_off_flies_the_wrong_model_as_before():
    sc = _bare_hover(0.7)
    cfg = dc.replace(flight_config_for(sc), hover_thrust_check=False)
    s = run_scenario(sc, flight_config=cfg).summary
    assert s["thrust_scale"] == 1.0 and "not checked (off)" in s["identification"]["text"]
    assert [p["phase"] for p in s["phases"]] == ["preflight", "takeoff", "track", "land", "done"]


# ------------------------------------------------------------------------------ a slung load
@pytest.mark.parametrize("mass_factor", [1.3, 0.7])
def test_slung_takeoff_with_a_30_percent_mass_error_never_lifts_the_load(mass_factor):
    # a 15 % tolerance stated (the default, 40 %, lets a vehicle 15 % heavy on a thrust curve
    # 15 % weak fly)
    sc = load_scenario("bench", {"flight": {"vehicle_mass_kg": M * mass_factor, "hover_thrust_tolerance_frac": 0.15}})
    r = run_scenario(sc, record=True)
    s = r.summary
    phases = [p["phase"] for p in s["phases"]]
    assert phases == ["preflight", "takeoff", "failsafe_land", "done"], s["phases"]
    assert not s["completed"] and s["failsafe"].startswith("hover-thrust check failed")
    assert "load stays on the floor" in s["failsafe"]
    assert "check [flight] vehicle_mass_kg and the thrust curve" in s["failsafe"]
    if mass_factor > 1:  # it flew, measured and refused: both figures
        m = FIGURES.search(s["failsafe"])
        assert m and abs(int(m.group(4)) - 30) <= 4, s["failsafe"]
    else:  # 30 % less thrust than it needs: it never left the floor
        assert "hover thrust not measured" in s["failsafe"] and "rose only" in s["failsafe"]
    # the load never left the floor, the cable never went taut
    assert not any(e["body"] in ("load", "cable") for e in s["events"]), s["events"]
    assert np.max(r.log["load"][:, 2]) < 0.005
    assert s["identification"]["flown"] is False


@pytest.mark.parametrize("thrust_scale, flies", [(1.3, True), (1.5, False)])
def test_a_vehicle_the_model_overrates_within_the_tolerance_leaves_the_floor_and_flies(thrust_scale, flies):
    # 20 % heavier than configured on a thrust curve the configuration believes 30 % / 50 %
    # stronger: k = 1 / (1.2 x 1.3) = 0.64, within the 40 % tolerance (the take-off winds the
    # cascade's integral far enough to lift it: takeoff_spool_limit_m_s2); k = 0.56 is beyond it
    sc = load_scenario("bench", {"vehicle": {"mass_kg": 1.2 * M}, "flight": {"thrust_scale": thrust_scale}})
    r = run_scenario(sc, record=True)
    s = r.summary
    k = 1.0 / (1.2 * thrust_scale)
    if flies:
        assert s["completed"] and s["failsafe"] is None, s["phases"]
        h = s["identification"]["hover_thrust"]
        assert h["checked"] and h["refusal"] is None and h["thrust_scale_flown"] == pytest.approx(k, rel=0.02)
        assert s["rms_err_m"] < 0.01, s["rms_err_m"]
        return
    assert [p["phase"] for p in s["phases"]] == ["preflight", "takeoff", "failsafe_land", "done"], s["phases"]
    why = s["failsafe"]
    # what was measured, not the estimator's prior: the vehicle stayed near the floor at the
    # most force the climb sent, which bounds k (here 0.55 against the true 0.56)
    assert "k = 1.000" not in why and "0 samples" not in why, why
    m = re.search(r"with up to ([0-9.]+) times the force the configured model gives for its weight sent: it makes "
                  r"about ([0-9.]+) of what the model says or less \(k <= ([0-9.]+), beyond the 40 % tolerance\)", why)
    assert m, why
    assert float(m.group(3)) == pytest.approx(k, abs=0.02) and float(m.group(3)) < 0.6
    assert np.max(r.log["load"][:, 2]) < 0.005  # the load never left the floor


def test_slung_liftoff_with_the_model_10_percent_off_flies_the_measured_value():
    sc = load_scenario("liftoff", {"flight": {"thrust_scale": 0.9}})
    s = run_scenario(sc).summary
    assert s["completed"], s["failsafe"]
    h = s["identification"]["hover_thrust"]
    assert h["checked"] and h["refusal"] is None
    # b = 0.1 N of the plant is in k too (k F = F_true + b at the vehicle's hover)
    assert s["thrust_scale"] == pytest.approx((1 / 0.9) * (1 + 0.1 / (M * G_M_S2)), rel=0.01)
    assert abs(s["bhat_final_n"] - s["b_effective_n"]) < 0.05, (s["bhat_final_n"], s["b_effective_n"])
    assert s["rms_err_m"] < 0.02


# ------------------------------------------------------------------------------ drag and the bound
def _sih_circle(configured_drag: float) -> dict:
    """A bare vehicle with SIH's drag (1 N s/m) on one lap of a 0.5 m circle in 12 s."""
    return {"scenario": {"initial": "landed"}, "load": {"enabled": False},
            "vehicle": {"mass_kg": 1.0, "linear_drag_n_s_m": 1.0},
            "rotors": {"thrust_max_n": 5.0, "thrust_curve_fac": 0.0, "tau_up_s": 0.05, "tau_down_s": 0.05},
            "flight": {"vehicle_mass_kg": 1.0, "vehicle_drag_n_s_m": configured_drag},
            "mission": {"start": "floor", "reference": {"kind": "circle", "center_m": [0.0, 0.0, 1.0], "radius_m": 0.5,
                                                        "rev_per_s": 1.0 / 12.0, "duration_s": 12.0}}}


def test_bare_circle_with_sih_drag_tracks_within_3_cm_with_the_drag_term_and_not_without():
    with_ff = run_scenario(scenario_from_dict(_sih_circle(1.0), name="sih-drag")).summary
    assert with_ff["completed"] and with_ff["bounds_violation"] is None
    assert with_ff["rms_err_m"] < 0.03, with_ff["rms_err_m"]
    without = run_scenario(scenario_from_dict(_sih_circle(0.0), name="sih-nodrag")).summary
    assert without["rms_err_m"] > 0.08, without["rms_err_m"]
    # ... and that flight left the stated bound (0.1 m for 1 s): it is not completed
    assert without["final_phase"] == "done" and without["failsafe"] is None
    assert not without["completed"] and without["bounds_violation"].startswith("tracking error above the 0.100 m")
    assert without["tracking_error_max_m"] > 0.1
    assert judge(without, 0.5, 10.0)[1] == "bounds"


def test_slung_takeoff_of_a_vehicle_the_model_overrates_by_25_percent_leaves_the_floor_promptly():
    """The vehicle 25 % heavier than configured (inside the check's 40 % tolerance): the
    take-off's spool-up ramps the vertical integral while it sits on the floor, so it leaves the
    floor within 2 s of the climb's start (at the position error's pace it took 7 s and the
    hover-thrust check ran out of time), and the horizontal integral held meanwhile does not
    throw it past the point above the load when it comes free."""
    sc = load_scenario("bench", {"flight": {"vehicle_mass_kg": M / 1.25}})
    r = run_scenario(sc, record=True)
    s = r.summary
    assert s["completed"], s["failsafe"]
    t_takeoff = next(p["t_s"] for p in s["phases"] if p["phase"] == "takeoff")
    t_off = next(e["t_s"] for e in s["events"] if e["kind"] == "liftoff" and e["body"] == "vehicle")
    assert t_off - t_takeoff < 2.0, (t_takeoff, t_off)
    V, ph = r.log["vehicle"], np.asarray(r.log["phase"])
    assert np.max(V[ph == "takeoff", 0]) < sc.load_start_m[0] + 0.05  # the point above the load
    assert s["identification"]["hover_thrust"]["checked"]


def test_an_integral_wound_past_its_limit_is_kept_integrated_back_and_cut_once_the_thrust_is_measured():
    from app.core.vehicle_control import (VehicleGains, VehiclePositionController, integral_within_limit,
                                          takeoff_spool_limit_m_s2)
    g = VehicleGains()
    ctrl = VehiclePositionController(M, 0.0, g)
    lim = g.integral_limit_m_s2 / g.ki_z
    # the spool-up's reach: 1.1 g (1/(1 - 0.4) - 1) = 7.19 m/s^2 at the 40 % tolerance, never below the limit
    assert takeoff_spool_limit_m_s2(g, 0.4) == pytest.approx(1.1 * G_M_S2 * (1 / 0.6 - 1))
    assert takeoff_spool_limit_m_s2(g, 0.1) == g.integral_limit_m_s2
    ctrl.integral = np.array([0.0, 0.0, 2.0 * lim])
    ctrl.step(0.004, (0, 0, 1.0), (0, 0, 0), (0, 0, 1.5))  # asked up: held, not grown, not cut
    assert ctrl.integral[2] == 2.0 * lim
    ctrl.step(0.004, (0, 0, 1.0), (0, 0, 0.5), (0, 0, 1.0))  # rising past the setpoint: integrated back
    assert 1.9 * lim < ctrl.integral[2] < 2.0 * lim
    cut = integral_within_limit(ctrl)
    assert cut[2] == lim and cut[0] == ctrl.integral[0]
    ctrl.integral = np.array([0.1, 0.0, 0.5 * lim])
    assert integral_within_limit(ctrl) is ctrl.integral  # within the limit: untouched
