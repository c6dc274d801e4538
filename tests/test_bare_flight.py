"""A bare vehicle (``[load] enabled = false``) through the flight code and every command:
the vehicle-only flight computer (app.core.bare_flight), ``slung simulate`` / ``check`` /
``review`` / ``replay`` / ``montecarlo`` in simulated time, the bridge without a load body, and
one short ``slung bench`` on the real-time bench."""

from __future__ import annotations

import dataclasses as dc
import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from app.core.bare_flight import BARE_CONTROLLER, BareFlightComputer
from app.core.errors import ConfigurationError
from app.core.flight import FlightComputer, make_flight_computer
from app.core.flight_config import FlightConfig
from slung_wire.mocap_types import ROLE_LOAD, ROLE_VEHICLE, BodySample
from app.core.phases import Action, Phase
from mocap_bridge.config import BodySpec, BridgeConfig, BridgeConfigError
from mocap_bridge.frame_mapping import KIND_6D, KIND_ABSENT, resolve_bodies
from mocap_bridge.qtm_parameters import QtmParameters
from sim.scenarios.loader import load_scenario, parse_range, scenario_from_dict
from sim.scenarios.mission_check import check_mission
from sim.scenarios.montecarlo import judge, resolve_ranges
from sim.scenarios.runner import flight_config_for, initial_condition, run_scenario

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "sim" / "scenarios" / "examples" / "hover-bare.toml"
BARE_PHASES = ["preflight", "takeoff", "track", "land", "done"]


def _bare(reference: dict, start: str = "floor", **mission) -> dict:
    data = {"scenario": {"initial": "landed" if start == "floor" else "hanging"}, "load": {"enabled": False},
            "mission": {"start": start, "reference": reference, **mission}}
    if start == "hanging":
        data["scenario"]["vehicle_start_m"] = [0.0, 0.0, 1.0]  # hovering there (no load to place)
    return data


SHORT_HOLD = {"kind": "hold", "position_m": [0.2, -0.1, 0.6], "duration_s": 2.0}


def _cable_events(summary: dict) -> list:
    return [e for e in summary["events"] if e["body"] != "vehicle"]


# ------------------------------------------------------------------------ flight config / core
def test_bare_config_makes_the_vehicle_only_flight_computer():
    sc = scenario_from_dict(_bare(SHORT_HOLD), name="bare")
    cfg = flight_config_for(sc)
    assert cfg.has_load is False and cfg.identify_load is False
    fc = make_flight_computer(sc.mission, cfg)
    assert isinstance(fc, BareFlightComputer) and fc.preflight_failures == ()
    assert fc.identification_summary()["identified"] is False
    # a loaded configuration still makes the slung-load computer
    assert isinstance(make_flight_computer(sc.mission, dc.replace(cfg, has_load=True)), FlightComputer)
    with pytest.raises(ConfigurationError, match="has_load is false.*make_flight_computer"):
        FlightComputer(sc.mission, cfg)
    with pytest.raises(ConfigurationError, match="has_load must be true or false"):
        FlightConfig(has_load="no")


def test_bare_preflight_refuses_a_reference_outside_the_geofence_and_never_arms():
    ref = {"kind": "hold", "position_m": [0.0, 0.0, 3.3], "duration_s": 2.0}
    sc = scenario_from_dict(_bare(ref), name="bare-fence")
    chk = check_mission(sc, flight_config_for(sc))
    assert not chk.ok and any("outside the geofence" in p for p in chk.problems), chk.problems
    assert "no load" in chk.lines[0]
    r = run_scenario(sc, duration_s=8.0)
    s = r.summary
    assert s["final_phase"] == "refused" and not s["completed"]
    assert "outside the geofence" in s["phases"][-1]["reason"]
    assert not any(c["command"] == "arm" for c in s["autopilot"]["commands"])


def test_bare_hold_mission_flies_floor_to_floor_with_vehicle_events_only():
    sc = scenario_from_dict(_bare(SHORT_HOLD), name="bare-hold")
    r = run_scenario(sc, record=True)
    s = r.summary
    assert s["completed"] and s["end"] == "done" and s["failsafe"] is None, s["phases"]
    assert [p["phase"] for p in s["phases"]] == BARE_PHASES
    assert s["has_load"] is False and s["bhat_final_n"] is None and s["ignored_load_samples"] == 0
    assert s["controller"] == BARE_CONTROLLER  # what flew, not the (load) controller asked for
    # the vehicle is the tracked point: it holds the reference to a few millimetres
    assert s["rms_err_m"] < 0.01 and s["max_err_m"] < 0.02
    track = r.log["phase"] == "track"
    # the reference is blended in from where the take-off left the vehicle, towards the hold point
    dist = np.linalg.norm(r.log["vehicle_ref"][track] - SHORT_HOLD["position_m"], axis=1)
    assert dist.max() < 0.03 and np.all(np.diff(dist) <= 1e-12) and dist[-1] < 0.6 * dist[0]  # half-way through the 4 s blend
    # no cable or load in the plant: only the vehicle's own lift-off and touchdown
    assert not _cable_events(s) and s["events"][0]["kind"] == "liftoff"
    assert s["autopilot"]["armed"] is False and s["autopilot"]["landed"] is True


def test_bare_hovering_start_is_the_vehicle_start_and_refuses_a_load_position():
    sc = scenario_from_dict(_bare(SHORT_HOLD, start="hanging"), name="bare-hover")
    ic = initial_condition(sc)
    assert ic.vehicle_pos_m == (0.0, 0.0, 1.0) and not ic.vehicle_on_ground and ic.armed
    sc = scenario_from_dict({**_bare(SHORT_HOLD, start="hanging"), "scenario": {"initial": "hanging"}}, name="d")
    assert initial_condition(sc).vehicle_pos_m == (0.0, 0.0, 1.5)  # the stated default
    bad = _bare(SHORT_HOLD, start="hanging")
    bad["scenario"]["load_start_m"] = [0.0, 0.0, 0.5]
    with pytest.raises(ValueError, match=r"scenario.load_start_m: a bare vehicle .*scenario.vehicle_start_m = \[x, y, z\]"):
        scenario_from_dict(bad)
    low = _bare(SHORT_HOLD, start="hanging")
    low["scenario"]["vehicle_start_m"] = [0.0, 0.0, 0.01]
    with pytest.raises(ValueError, match="vehicle_start_m z = 0.01 m is below the vehicle's leg height"):
        scenario_from_dict(low)
    two = _bare(SHORT_HOLD, start="hanging")
    two["scenario"]["vehicle_start_m"] = [0.0, 0.0]
    with pytest.raises(ValueError, match="vehicle_start_m"):
        scenario_from_dict(two)


def test_bare_circle_from_a_hover_ends_in_hover_and_tracks_the_circle():
    circle = {"kind": "circle", "center_m": [0.0, 0.0, 1.0], "radius_m": 0.4, "rev_per_s": 1.0 / 6.0,
              "duration_s": 6.0}
    sc = scenario_from_dict(_bare(circle, start="hanging"), name="bare-circle")
    r = run_scenario(sc, record=True)
    s = r.summary
    assert s["completed"] and s["end"] == "hover after the mission", s["phases"]
    assert [p["phase"] for p in s["phases"]] == ["preflight", "track", "hover"]
    # the PX4 cascade lags a moving reference (no slung-load law): within 10 cm on a 0.4 m circle
    assert s["max_err_m"] < 0.10, s["max_err_m"]
    track = r.log["phase"] == "track"
    radius = np.linalg.norm(r.log["vehicle"][track][-300:, :2], axis=1)
    # (0.447 m at most without the drag feed-forward, 0.462 m with it: the plant's 0.1 N s/m
    # no longer damps the cascade's response; its errors are no larger)
    assert np.all(np.abs(radius - 0.4) < 0.07), (radius.min(), radius.max())


def test_bare_waypoints_from_the_floor_pass_every_point_and_land():
    pts = [[0.0, 0.0, 0.7], [0.6, 0.0, 0.7], [0.6, 0.5, 0.9]]
    wp = {"kind": "waypoints", "points_m": pts, "max_speed_m_s": 0.5, "max_acc_m_s2": 0.5, "stop_s": 0.5}
    sc = scenario_from_dict(_bare(wp), name="bare-waypoints")
    r = run_scenario(sc, record=True)
    s = r.summary
    assert s["completed"] and [p["phase"] for p in s["phases"]] == BARE_PHASES, s["phases"]
    assert s["max_err_m"] < 0.08, s["max_err_m"]  # the PX4 cascade lags a 0.5 m/s leg by about 5 cm
    track = r.log["phase"] == "track"
    P = r.log["vehicle"][track]
    for q in pts:
        assert np.min(np.linalg.norm(P - q, axis=1)) < 0.03, q
    assert not _cable_events(s) and s["autopilot"]["armed"] is False


def test_a_load_body_in_the_frames_is_ignored_counted_and_changes_nothing():
    sc = scenario_from_dict(_bare(SHORT_HOLD), name="bare-extra")
    plain = run_scenario(sc, keep_commands=True, duration_s=6.0)

    def add_load(t_s, frame):
        ld = BodySample(ROLE_LOAD, (0.3, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), 0.5, True)
        return dc.replace(frame, bodies=frame.bodies + (ld,))

    extra = run_scenario(sc, keep_commands=True, duration_s=6.0, mocap_glitch=add_load)
    n = extra.summary["ignored_load_samples"]
    assert n > 500 and plain.summary["ignored_load_samples"] == 0
    notes = [e for e in extra.summary["estimator_events"] if "no load is configured" in e["text"]]
    assert len(notes) == 1
    a = np.array([c.rate_sp_frd_rad_s for c in plain.commands])
    b = np.array([c.rate_sp_frd_rad_s for c in extra.commands])
    assert a.shape == b.shape and np.array_equal(a, b)
    assert [c.thrust_norm for c in plain.commands] == [c.thrust_norm for c in extra.commands]


def test_vehicle_failsafes_stay_abort_and_pose_loss():
    hold = {"kind": "hold", "position_m": [0.0, 0.0, 1.0], "duration_s": 6.0}
    sc = scenario_from_dict(_bare(hold, start="hanging", land_after=True), name="bare-fs")
    r = run_scenario(sc, abort_at_s=1.0, duration_s=20.0)
    s = r.summary
    assert s["failsafe"] == "operator abort" and s["final_phase"] == "done" and not s["completed"]
    assert s["autopilot"]["armed"] is False and not s["crash"]

    def lose_vehicle(t_s, frame):
        if 1.0 <= t_s < 2.0:
            return dc.replace(frame, bodies=tuple(BodySample(b.role) for b in frame.bodies))
        return frame

    r = run_scenario(sc, duration_s=20.0, keep_commands=True, mocap_glitch=lose_vehicle)
    s = r.summary
    assert s["failsafe"].startswith("vehicle pose lost"), s["failsafe"]
    lost = [c for c in r.commands if c.phase == Phase.FAILSAFE_LAND]
    assert lost and lost[0].action == Action.LAND
    assert s["autopilot"]["armed"] is False and not s["crash"]


def test_montecarlo_of_a_bare_vehicle_varies_no_load_and_judges_no_swing():
    sc = load_scenario(EXAMPLE)
    keys = [r.key for r in resolve_ranges(sc)]
    assert keys and not any(k.startswith("load.") for k in keys)
    with pytest.raises(ValueError, match="range load.mass_kg: the scenario flies a bare vehicle"):
        resolve_ranges(sc, [parse_range("load.mass_kg", "x0.7:1.3", "--range")])
    ok = {"completed": True, "rms_err_m": 0.001, "max_swing_deg": math.nan, "has_load": False, "phases": []}
    assert judge(ok, 0.02, 10.0) == (True, None, None)
    assert judge({**ok, "has_load": True}, 0.02, 10.0)[1] == "swing"


def test_bridge_publishes_an_absent_load_body_untracked_but_requires_the_vehicle():
    params = QtmParameters(("vehicle",), (), 100.0, "+Z")
    cfg = BridgeConfig(qtm_host="127.0.0.1", bodies=(BodySpec(ROLE_VEHICLE, "vehicle"), BodySpec(ROLE_LOAD, "ball")))
    got = resolve_bodies(cfg, params)
    assert [(r.role, r.kind) for r in got] == [(ROLE_VEHICLE, KIND_6D), (ROLE_LOAD, KIND_ABSENT)]
    with pytest.raises(BridgeConfigError, match="vehicle=quad"):
        resolve_bodies(BridgeConfig(qtm_host="127.0.0.1", bodies=(BodySpec(ROLE_VEHICLE, "quad"),)), params)


# ------------------------------------------------------------------------ the commands
def _fly_plan(*argv):
    import argparse

    from app.commands import fly

    p = argparse.ArgumentParser(prog="slung fly")
    fly.add_arguments(p)
    return fly, fly.build_plan(p.parse_args(list(argv)))


def test_fly_preflight_report_says_no_load_for_a_mission_file_and_a_config():
    fly, plan = _fly_plan("mission", str(EXAMPLE))
    assert plan.flight_config.has_load is False
    rows = fly.mission_checks(plan)
    assert fly.report_passes(rows)
    load = [r for r in rows if r.item == "load"]
    assert len(load) == 1 and load[0].value.startswith("no load (a bare vehicle)")
    assert [r.note for r in rows if r.group == "feasibility"][0].endswith("(M 1.442 kg, no load)")
    # a flag-built mission with a bare --config flies bare too; an infeasible one is refused
    _, plan = _fly_plan("circle", "--center", "0,0,1", "--radius", "0.4", "--period", "8", "--config", str(EXAMPLE))
    assert plan.flight_config.has_load is False and fly.report_passes(fly.mission_checks(plan))
    _, plan = _fly_plan("hover", "--at", "1.95,0,1", "--duration", "3", "--config", str(EXAMPLE),
                        "--start", "floor")
    assert plan.flight_config.has_load is False
    _, bad = _fly_plan("hover", "--at", "0,0,2.9", "--duration", "3", "--config", str(EXAMPLE))
    rows = fly.mission_checks(bad)
    assert not fly.report_passes(rows) and any("outside the geofence" in r.note for r in rows if r.ok is False)


def _cli(*args, cwd=REPO, timeout=400) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "app.cli", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout)


def test_check_simulate_review_replay_of_the_bare_example(tmp_path):
    chk = _cli("check", str(EXAMPLE))
    assert chk.returncode == 0, chk.stderr
    assert "no load (a bare vehicle)" in chk.stdout and "OK: the mission may fly" in chk.stdout
    assert "tension" not in chk.stdout and "set-down at" not in chk.stdout
    log, js = tmp_path / "bare.mcap", tmp_path / "bare.json"
    sim = _cli("simulate", str(EXAMPLE), "--log", str(log), "--json", str(js))
    assert sim.returncode == 0, sim.stdout + sim.stderr
    s = json.loads(js.read_text())
    assert s["completed"] and [p["phase"] for p in s["phases"]] == BARE_PHASES
    assert "no load (a bare vehicle): vehicle tracking rms error" in sim.stdout
    assert f"controller {BARE_CONTROLLER} (a bare vehicle flies the vehicle-only PX4 cascade" in sim.stdout
    # every load controller asked for: the one bare cascade flies once, under its own name
    js_all = tmp_path / "all.json"
    every = _cli("simulate", str(EXAMPLE), "--controller", "all", "--json", str(js_all))
    assert every.returncode == 0, every.stdout + every.stderr
    assert list(json.loads(js_all.read_text())["hover-bare"]) == [BARE_CONTROLLER]
    rev = _cli("review", str(log))
    assert rev.returncode == 0, rev.stderr
    assert "no load (a bare vehicle)" in rev.stdout and "load tracking error" not in rev.stdout
    assert "vehicle tracking error |P_hat - P*| per phase" in rev.stdout
    _check_vehicle_tracking(log, rev.stdout)
    from app.flightlog import read_log
    assert read_log(log).metadata["slung"]["simulation"]["controller"] == BARE_CONTROLLER
    rep = _cli("replay", str(log))
    assert rep.returncode == 0, rep.stdout + rep.stderr
    assert "IDENTICAL" in rep.stdout and "phases: the same sequence at the same ticks" in rep.stdout


def _check_vehicle_tracking(log_path: Path, review_text: str) -> None:
    """The review's vehicle tracking table against the raw /controller records of the log:
    per phase, the rms and max of |vehicle_pos_est_m - vehicle_ref_m| over the ticks that
    carry a reference."""
    from app.flightlog import read_log
    from app.flightlog.review import summarize

    recs = read_log(log_path)["/controller"].records
    per: dict[str, list[float]] = {}
    for r in recs:
        if r.get("vehicle_ref_m") is not None:
            e = np.asarray(r["vehicle_pos_est_m"], float) - np.asarray(r["vehicle_ref_m"], float)
            per.setdefault(r["phase"], []).append(float(np.linalg.norm(e)))
    assert "track" in per and len(per["track"]) > 100, sorted(per)
    rows = {t["phase"]: t for t in summarize(read_log(log_path))["vehicle_tracking"]}
    for phase, errs in per.items():
        e = np.asarray(errs)
        assert rows[phase]["samples"] == e.size, phase
        assert rows[phase]["rms_m"] == pytest.approx(float(np.sqrt(np.mean(e * e))), abs=1e-9), phase  # the summary keeps 9 decimals
        assert rows[phase]["max_m"] == pytest.approx(float(e.max()), abs=1e-9), phase
    assert rows["track"]["rms_m"] < 0.05  # the hover-bare example tracks to millimetres in simulated time
    line = next(ln for ln in review_text.splitlines() if ln.startswith("track "))
    assert f"{rows['track']['rms_m']:.4g}" in line, line


@pytest.mark.timeout(300)
@pytest.mark.extended  # the real-PX4 tier flies the bare vehicle; simulated-time tests here fly this example
def test_bench_flies_the_bare_example_in_real_time(tmp_path, cli_process):
    # the example as shipped but for its hold, 2 s instead of 8 (what is checked needs no more);
    # `slung bench MISSION` to its end: the command's output, its processes gone, its run folder
    import psutil

    text = EXAMPLE.read_text()
    assert text.count("duration_s = 8.0") == 1
    mission = tmp_path / EXAMPLE.name
    mission.write_text(text.replace("duration_s = 8.0", "duration_s = 2.0"))
    p = cli_process("bench", str(mission), "--log-dir", str(tmp_path), log_name="bench.txt")
    rc = p.wait(240)
    text = p.text()
    if rc != 0:
        m = re.search(r"deadline misses \d+ \(([\d.]+) %\)", text)
        if m and float(m.group(1)) > 2.0:
            pytest.skip(f"the bare bench flight did not complete (exit {rc}) on a swamped machine: the simulator "
                        f"missed {m.group(1)} % of its deadlines")
    assert rc == 0, text[-4000:]
    assert "mission COMPLETED" in text
    assert re.search(r"tracking time\s+2\.0 s", text) and re.search(r"feasibility\s+mission\s+feasible", text)
    assert re.search(r"load\s+no load \(a bare vehicle\)", text) and re.search(r"mocap load\s+no load configured", text)
    for ph in ("takeoff", "track", "land", "done"):
        assert re.search(rf"\d+\.\d+ s  {ph}\b", text), ph
    assert "liftoff" not in text and "setdown" not in text
    # the simulator and the bridge it started are gone
    pids = [int(x) for x in re.findall(r"(?:sim|bridge) pid (\d+)", text)]
    assert len(pids) == 2, text

    def alive(pid):
        try:
            return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
        except psutil.NoSuchProcess:
            return False

    assert not [pid for pid in pids if alive(pid)], "processes left behind"
    logs = list(tmp_path.glob("bench-*/*.mcap"))
    assert len(logs) == 1 and f"flight log {logs[0]}" in text
    assert len(list(tmp_path.glob("bench-*/sim_stats.json"))) == 1


def test_a_vehicle_tracked_on_and_off_before_arming_is_refused_in_bounded_time():
    """Checks that come and go never time out on their own (each failure is short): the whole
    pre-flight of a floor start is bounded (PhaseParams.preflight_max_s) and refused with why."""
    from app.core.flight import VehicleStatus
    from slung_wire.mocap_types import MocapFrame

    sc = load_scenario(str(EXAMPLE))
    comp = make_flight_computer(sc.mission, flight_config_for(sc))
    limit = comp.pp.preflight_max_s
    status = VehicleStatus(armed=False, landed=True)
    t, k, cmd = 0.0, 0, None
    while t < limit + 2.0:
        tracked = int(t / 0.5) % 2 == 0  # half a second tracked, half a second lost
        body = BodySample("vehicle", (0.0, 0.0, 0.1), (1.0, 0.0, 0.0, 0.0), 0.5, True) if tracked else BodySample("vehicle")
        cmd = comp.step(t, [MocapFrame(k, int(t * 1e6), 0, (body,))], status)
        t, k = t + 0.01, k + 1
    assert cmd.phase.value == "refused", comp.machine.transitions
    why = comp.machine.transitions[-1].reason
    assert f"not armed {limit:g} s after the pre-flight began" in why, why


@pytest.mark.parametrize("key,value", [("load_mass_kg", 0.2), ("cable_length_m", 0.6), ("load_drag_n_s_m", 0.01),
                                       ("gains", {"k_th": 2.0}), ("estimator", {"k_b": 3.0}),
                                       ("force_estimate", True)])
def test_a_flight_field_the_bare_cascade_does_not_use_is_refused_by_name(key, value):
    data = _bare(SHORT_HOLD)
    data["flight"] = {key: value}
    with pytest.raises(ValueError, match=rf"flight\.{key} does not apply to a bare vehicle"):
        scenario_from_dict(data)
    # the fields it does use are taken
    data["flight"] = {"vehicle_mass_kg": 1.5, "vehicle_drag_n_s_m": 0.3, "attitude_rate_lag_s": 0.03}
    assert scenario_from_dict(data).flight.vehicle_drag_n_s_m == 0.3
