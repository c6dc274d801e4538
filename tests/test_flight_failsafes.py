"""Failsafes of the flight computer: in closed loop on the simulator and with synthetic
mocap frames; rejecting an infeasible mission before take-off."""

import tomllib

import numpy as np

import app.core.controller as controller_mod
from app.core.flight import FlightComputer, VehicleStatus
from app.core.mission import mission_from_dict
from slung_wire.mocap_types import BodySample, MocapFrame
from app.core.phases import Action, Phase
from sim.scenarios.runner import run_scenario
from sim.scenarios.loader import SCENARIO_DIR, load_scenario, scenario_from_dict

SHORT_CIRCLE = {"mission": {"reference": {"duration_s": 20.0}}}


def test_infeasible_mission_is_refused_before_takeoff_with_the_reason():
    # 0.6 rev/s on a 1 m circle needs ~55 deg of tilt: over the 35 deg limit
    data = tomllib.loads((SCENARIO_DIR / "liftoff.toml").read_text())
    data["mission"]["reference"] = {"kind": "circle", "center_m": [0.0, 0.0, 1.0], "radius_m": 1.0, "rev_per_s": 0.6,
                                    "duration_s": 10.0}
    sc = scenario_from_dict(data, "liftoff-fast-circle")
    res = run_scenario(sc, duration_s=8.0, keep_commands=True)
    s = res.summary
    assert s["final_phase"] == "refused" and not s["completed"]
    assert any("tilt" in f for f in s["preflight_failures"]), s["preflight_failures"]
    assert "tilt" in s["failsafe"]
    assert all(c.action != Action.ARM for c in res.commands)
    assert all(c.thrust_norm == 0.0 for c in res.commands)
    assert not any(e["body"] == "vehicle" and e["kind"] == "liftoff" for e in s["events"])


def test_geofence_too_small_for_the_mission_is_refused():
    sc = load_scenario("liftoff", {"mission": {"geofence": {"min_m": [-0.5, -0.5, -0.2], "max_m": [0.5, 0.5, 3.0]}}})
    s = run_scenario(sc, duration_s=6.0).summary
    assert s["final_phase"] == "refused" and "geofence" in s["failsafe"]


def test_operator_abort_lands_and_disarms_beside_the_load():
    sc = load_scenario("paper-circle", SHORT_CIRCLE)
    res = run_scenario(sc, duration_s=30.0, abort_at_s=4.0, record=True)
    s = res.summary
    names = [p["phase"] for p in s["phases"]]
    assert "failsafe_land" in names and names[-1] == "done", names
    assert s["failsafe"] == "operator abort"
    assert not s["completed"] and not s["crash"]
    # the simulator saw the load put on the floor once, and not by a set-down
    assert s["load_touchdowns_before_setdown"] == 1
    # the load went down first, then the vehicle stepped aside: it does not land on the load
    veh, load = res.log["vehicle"][-1], res.log["load"][-1]
    assert abs(load[2]) < 1e-6 and abs(veh[2] - sc.sim.vehicle.leg_height_m) < 1e-6
    assert np.linalg.norm(veh[:2] - load[:2]) > 0.2


def test_load_occlusion_in_tracking_holds_with_the_reason():
    sc = load_scenario("paper-circle", {**SHORT_CIRCLE, "mocap": {"occlusions": [{"role": "load", "t_start_s": 4.0,
                                                                                   "t_end_s": 6.0}]}})
    s = run_scenario(sc, duration_s=7.0).summary
    hold = [p for p in s["phases"] if p["phase"] == "hold"]
    assert hold and "load lost" in hold[0]["reason"], s["phases"]
    # predicted (the bounded time, then the model's ride-through) first: the hold comes after
    # the load's ride-through limit (1.5 s)
    assert 3.995 + 1.5 <= hold[0]["t_s"] <= 5.7  # last capture 3.995 s
    assert not s["crash"]


def test_vehicle_occlusion_asks_the_autopilot_to_land():
    sc = load_scenario("paper-circle", {**SHORT_CIRCLE, "mocap": {"occlusions": [{"role": "vehicle", "t_start_s": 4.0,
                                                                                   "t_end_s": 30.0}]}})
    res = run_scenario(sc, duration_s=5.0, keep_commands=True)
    fl = [c for c in res.commands if c.phase == Phase.FAILSAFE_LAND]
    assert fl and all(c.action == Action.LAND for c in fl)
    assert "vehicle pose lost" in res.summary["failsafe"]
    assert 3.995 + 0.5 <= fl[0].telemetry["t_s"] <= 4.6  # last capture 3.995 s, ride-through 0.5 s (+ delay)


def test_numerical_failure_of_the_law_holds(monkeypatch):
    calls = {"n": 0}
    orig = controller_mod.FlightController.step_floats_addons  # the form the flight computer calls

    def failing(self, *a, **k):
        calls["n"] += 1
        if calls["n"] > 300:  # ~1.2 s into the slung-load phases
            raise controller_mod.ControllerFault("control law undefined: |U_x| = 0.0 N: the thrust direction r is undefined")
        return orig(self, *a, **k)

    monkeypatch.setattr(controller_mod.FlightController, "step_floats_addons", failing)
    sc = load_scenario("paper-circle", SHORT_CIRCLE)
    res = run_scenario(sc, duration_s=6.0, keep_commands=True)
    hold = [p for p in res.summary["phases"] if p["phase"] == "hold"]
    assert hold and "numerical failure" in hold[0]["reason"]
    assert all(np.all(np.isfinite(c.rate_sp_frd_rad_s)) and np.isfinite(c.thrust_norm) for c in res.commands)
    assert not res.summary["crash"]


# ---- synthetic frames: no simulator ----------------------------------------------------------

def _frame(k, t, P, p):
    return MocapFrame(k, int(round(t * 1e6)), 0, (BodySample("vehicle", tuple(P), (1.0, 0.0, 0.0, 0.0), tracked=True),
                                                  BodySample("load", tuple(p), tracked=True)))


def _hanging_fc():
    m = mission_from_dict({"start": "hanging", "reference": {"kind": "hold", "position_m": [0.0, 0.0, 1.5], "duration_s": 10.0}})
    return FlightComputer(m)


def test_geofence_breach_in_flight_lands():
    fc = _hanging_fc()
    st = VehicleStatus(armed=True, landed=False)
    k, t = 0, 0.0
    for _ in range(50):  # 0.25 s of a hovering vehicle: settle
        fc.step(t, [_frame(k, t, (0, 0, 2.0), (0, 0, 1.5))], st)
        k, t = k + 1, t + 0.005
    assert fc.machine.phase == Phase.SETTLE
    # the mocap now sees the vehicle fly out of the 3 m box at 1.5 m/s (a jump there would be
    # rejected by the innovation gate as a bad frame)
    x = 0.0
    while x < 3.3:
        x += 1.5 * 0.005
        cmd = fc.step(t, [_frame(k, t, (x, 0, 2.0), (x, 0, 1.5))], st)
        k, t = k + 1, t + 0.005
    assert cmd.phase == Phase.FAILSAFE_LAND and "geofence breach" in fc.machine.failsafe
    assert cmd.telemetry["estimator"]["rejected_by_gate"] == 0


def test_stale_vehicle_pose_is_detected_after_the_timeout():
    """No vehicle sample: within the 0.1 s timeout the filter's prediction, then the model's
    (ride-through, shown in the telemetry) up to 0.5 s, then autopilot land with the age."""
    fc = _hanging_fc()
    st = VehicleStatus(armed=True, landed=False)
    t = 0.0
    for k in range(50):
        z = 1e-4 * k  # a vehicle in the air never repeats its pose to the bit (a frozen stream does)
        fc.step(t, [_frame(k, t, (0, 0, 2.0 + z), (0, 0, 1.5 + z))], st)
        t += 0.005
    last = t - 0.005
    cmd = fc.step(last + 0.09, [], st)
    assert cmd.phase == Phase.SETTLE  # within the 0.1 s timeout: predicted
    assert cmd.telemetry["vehicle_predicted_s"] == 0.0
    cmd = fc.step(last + 0.11, [], st)
    assert cmd.phase == Phase.SETTLE  # on the model: ridden through
    assert abs(cmd.telemetry["vehicle_predicted_s"] - 0.11) < 1e-9
    cmd = fc.step(last + 0.5, [], st)
    assert cmd.phase == Phase.SETTLE
    # the limit, 0.5 s, plus the stream's delay: the frames' latency (none here) and 3 periods
    assert abs(fc.estimator.ride_limit_s("vehicle") - 0.515) < 1e-6
    cmd = fc.step(last + 0.52, [], st)
    assert cmd.phase == Phase.FAILSAFE_LAND and cmd.action == Action.LAND
    assert "0.520" in cmd.reason
    assert any("beyond the ride-through limit" in txt for _, txt in fc.estimator_events), fc.estimator_events
