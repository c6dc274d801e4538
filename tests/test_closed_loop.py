"""Closed loop on the simulator through the flight code path: the whole floor-to-floor
mission, the paper's circle targets, the estimator against simulator truth, the baseline."""

import math

import numpy as np
import pytest

from sim.scenarios.runner import run_scenario
from sim.scenarios.loader import load_scenario


@pytest.fixture(scope="module")
def liftoff():
    sc = load_scenario("liftoff")
    return sc, run_scenario(sc, record=True)


def test_liftoff_mission_completes_floor_to_floor(liftoff):
    sc, res = liftoff
    s = res.summary
    assert s["completed"] and s["failsafe"] is None and not s["crash"], s["phases"]
    order = [p["phase"] for p in s["phases"]]
    assert order == ["preflight", "takeoff", "liftoff", "settle", "handover", "track", "setdown", "release", "aside",
                     "land", "done"]
    assert all(p["reason"] for p in s["phases"])


def test_liftoff_has_no_slack_event_between_liftoff_and_setdown(liftoff):
    _, res = liftoff
    assert res.summary["slack_events_liftoff_to_setdown"] == 0
    assert res.summary["slack_events"] == 0
    assert res.summary["min_tension_n"] > 0.5 * 0.144 * 9.81


def test_liftoff_ends_with_the_load_set_down_and_the_vehicle_landed_beside_it(liftoff):
    sc, res = liftoff
    L = res.log
    load_end, veh_end = L["load"][-1], L["vehicle"][-1]
    sd = np.array(sc.mission.setdown_xy_m)
    assert abs(load_end[2]) < 1e-6  # on the floor
    assert np.linalg.norm(load_end[:2] - sd) < 0.05
    assert abs(veh_end[2] - sc.sim.vehicle.leg_height_m) < 1e-6  # standing on its legs
    assert np.linalg.norm(veh_end - load_end) < sc.sim.load.cable_length_m  # cable slack: load not dragged
    kinds = [(e["kind"], e["body"]) for e in res.summary["events"]]
    assert ("crash", "vehicle") not in kinds
    # the load touched the floor once (set-down) after its lift-off
    assert kinds.count(("touchdown", "load")) == 1


def test_liftoff_tracking_and_estimator_against_truth(liftoff):
    _, res = liftoff
    s = res.summary
    assert s["rms_err_m"] < 0.05 and s["max_err_m"] < 0.1
    e = s["estimator"]
    assert e["load_pos_rms_m"] < 1e-3 and e["vehicle_pos_rms_m"] < 1e-3
    assert e["cable_dir_rms_deg"] < 0.1 and e["cable_rate_rms_rad_s"] < 0.02


@pytest.mark.slow
def test_paper_circle_targets():
    """Target of the issue: rms <= 0.02 m over the last 30 s, b_hat within 10 % of b = 0.2 N,
    at the default mocap noise (0.2 mm) and latency (6.5 ms + jitter)."""
    sc = load_scenario("paper-circle")
    assert sc.sim.disturbance.thrust_bias_n == 0.2 and sc.rms_window_s == 30.0
    s = run_scenario(sc).summary
    assert s["completed"], s["phases"]
    assert s["rms_err_m"] <= 0.02, s["rms_err_m"]
    assert abs(s["bhat_final_n"] - 0.2) <= 0.02, s["bhat_final_n"]
    assert s["slack_events"] == 0
    e = s["estimator"]
    assert e["load_pos_rms_m"] < 1e-3 and e["cable_dir_rms_deg"] < 0.1, e


def test_baseline_flies_the_same_mission_without_b_hat():
    sc = load_scenario("paper-circle", {"mission": {"reference": {"duration_s": 12.0}}})
    s = run_scenario(sc, "baseline").summary
    assert s["controller"] == "baseline" and s["bhat_final_n"] is None
    assert math.isfinite(s["rms_err_m"])
    # it flies the mission to its end, but the load-unaware cascade swings the load out of the
    # stated tracking bound (0.1 m held 1 s; max 0.145 m): that flight is not completed
    assert s["failsafe"] is None and s["end"] == "hover after the mission", s["phases"]
    assert s["tracking_error_max_m"] > 0.1 and s["bounds_violation"].startswith("tracking error above the 0.100 m")
    assert not s["completed"]


@pytest.mark.slow
def test_gust_slung_law_at_least_as_good_as_the_baseline():
    """Flight tuning (time-scaled law + horizontal integral force): in 1 m/s wind with 0.5 m/s
    gusts the slung-load law must hold the load at least as well as the vehicle-only cascade
    (with the paper's unscaled gains it was 15x worse), with b_hat near b = 0.2 N (the wind is
    a horizontal force: it must not be read as a thrust error) and the cable taut."""
    sc = load_scenario("gust")
    s = run_scenario(sc).summary
    b = run_scenario(sc, "baseline").summary
    assert s["completed"] and b["completed"], (s["phases"], b["phases"])
    assert s["rms_err_m"] <= b["rms_err_m"], (s["rms_err_m"], b["rms_err_m"])
    assert abs(s["bhat_final_n"] - 0.2) <= 0.05, s["bhat_final_n"]
    assert s["slack_events"] == 0 and s["min_tension_n"] > 0.5 * 0.144 * 9.81
