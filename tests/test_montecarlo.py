"""Monte Carlo runner and the simulate / montecarlo commands."""

import json
import math

import numpy as np
import pytest
from helpers import run_cli

from sim.scenarios.montecarlo import draw, judge, reference_value, resolve_ranges, run_montecarlo
from sim.scenarios.loader import MC_DEFAULT_RANGES, load_scenario, parse_range, parse_range_flag

SHORT_HOVER = """
[scenario]
initial = "hanging"
load_start_m = [0.0, 0.0, 1.5]
[disturbance]
thrust_bias_n = 0.1
[mission]
start = "hanging"
[mission.reference]
kind = "hold"
position_m = [0.0, 0.0, 1.5]
duration_s = 4.0
"""


@pytest.fixture()
def short_hover(tmp_path):
    p = tmp_path / "short-hover.toml"
    p.write_text(SHORT_HOVER)
    return str(p)


OFF_NOMINAL = SHORT_HOVER + """
[flight]
load_mass_kg = 0.15
cable_length_m = 0.55
[montecarlo]
runs = 3
seed = 4
max_rms_m = 0.5
max_swing_deg = 30.0
[montecarlo.ranges]
load.mass_kg = "x0.9:0.95"
load.cable_length_m = "x0.97:1.0"
disturbance.thrust_bias_n = "-0.05:0.05"
mocap.latency_s = "0.001:0.002"
"""


@pytest.fixture()
def off_nominal(tmp_path):
    p = tmp_path / "off-nominal.toml"
    p.write_text(OFF_NOMINAL)
    return str(p)


def test_default_ranges_are_relative_to_what_the_flight_code_believes():
    sc = load_scenario("hover")
    rs = resolve_ranges(sc)
    assert [(r.key, r.text) for r in rs] == sorted((k, v) for k, v in MC_DEFAULT_RANGES)
    a = [draw(sc, np.random.default_rng(i), rs)[1] for i in range(30)]
    b = [draw(sc, np.random.default_rng(i), rs)[1] for i in range(30)]
    assert a == b  # reproducible by seed
    f = sc.flight
    for d in a:
        assert 0.7 * f.load_mass_kg <= d["load.mass_kg"] <= 1.3 * f.load_mass_kg
        assert 0.8 * f.cable_length_m <= d["load.cable_length_m"] <= 1.2 * f.cable_length_m
        assert 0.0 <= d["disturbance.thrust_bias_n"] <= 0.25
    assert len({d["load.mass_kg"] for d in a}) == 30
    # the draws spread over the ranges (uniform: 30 draws leave no half empty)
    m = np.array([d["load.mass_kg"] for d in a]) / f.load_mass_kg
    assert m.min() < 0.85 and m.max() > 1.15


def test_table_ranges_are_factors_and_offsets_of_the_flight_configuration(off_nominal):
    sc = load_scenario(off_nominal)
    assert sc.montecarlo.runs == 3 and sc.montecarlo.max_rms_m == 0.5
    assert reference_value(sc, "load.mass_kg") == (0.15, "flight.load_mass_kg")
    assert reference_value(sc, "disturbance.thrust_bias_n")[0] == 0.0  # not the plant's 0.1
    assert reference_value(sc, "mocap.latency_s")[0] == sc.sim.mocap.latency_s
    rs = resolve_ranges(sc)
    for i in range(10):
        sc2, d = draw(sc, np.random.default_rng(i), rs)
        assert 0.135 <= d["load.mass_kg"] <= 0.1425  # 0.15 x [0.9, 0.95], not the plant's 0.144
        assert 0.5335 <= d["load.cable_length_m"] <= 0.55
        assert -0.05 <= d["disturbance.thrust_bias_n"] <= 0.05
        assert sc.sim.mocap.latency_s + 0.001 <= d["mocap.latency_s"] <= sc.sim.mocap.latency_s + 0.002
        # the true plant has the drawn values; the flight code keeps its configuration
        assert sc2.sim.load.mass_kg == d["load.mass_kg"] and sc2.sim.load.cable_length_m == d["load.cable_length_m"]
        assert sc2.sim.disturbance.thrust_bias_n == d["disturbance.thrust_bias_n"]
        assert sc2.sim.mocap.latency_s == d["mocap.latency_s"]
        assert sc2.flight == sc.flight and sc2.sim.vehicle == sc.sim.vehicle
    # flags replace the table key by key
    rs2 = resolve_ranges(sc, [parse_range_flag("load.mass_kg=x1.0:1.0")])
    assert {r.key: r.text for r in rs2}["load.mass_kg"] == "x1:1"
    assert {r.key for r in rs2} == {r.key for r in rs}
    assert draw(sc, np.random.default_rng(0), rs2)[1]["load.mass_kg"] == 0.15


def test_range_syntax_and_bad_ranges_are_refused_by_name(off_nominal):
    r = parse_range("load.mass_kg", "x0.7:1.3")
    assert (r.lo, r.hi, r.factor) == (0.7, 1.3, True)
    r = parse_range("disturbance.thrust_bias_n", "-0.1:0.25")
    assert (r.lo, r.hi, r.factor) == (-0.1, 0.25, False)
    for key, text, needle in (("load.mas_kg", "x1:2", "unknown quantity 'load.mas_kg'"),
                              ("load.mass_kg", "x1.3:0.7", "LO <= HI"),
                              ("load.mass_kg", "0.7-1.3", "is not"),
                              ("load.mass_kg", 0.7, "must be a string"),
                              ("load.mass_kg", "x-1:1", "factors must be >= 0")):
        with pytest.raises(ValueError, match=needle):
            parse_range(key, text)
    with pytest.raises(ValueError, match="KEY=xLO:HI"):
        parse_range_flag("load.mass_kg:x1:2")
    sc = load_scenario(off_nominal)
    with pytest.raises(ValueError, match="draws only 0"):
        resolve_ranges(sc, [parse_range_flag("disturbance.thrust_bias_n=x0.5:2")])
    # an end of a range that makes an impossible plant fails before any run
    with pytest.raises(ValueError, match="upper ends.*load.mass_kg"):
        resolve_ranges(sc, [parse_range_flag("load.mass_kg=x1:20")])
    with pytest.raises(ValueError, match="lower ends"):
        resolve_ranges(sc, [parse_range_flag("load.cable_length_m=-1:0")])


def test_montecarlo_table_is_validated_by_field(tmp_path):
    for extra, needle in (('[montecarlo]\nrun = 3\n', "run"),
                          ('[montecarlo]\nruns = 0\n', "montecarlo.runs"),
                          ('[montecarlo]\nmax_rms_m = -1\n', "montecarlo.max_rms_m"),
                          ('[montecarlo.ranges]\n"load.mass_kg" = "x2"\n', "montecarlo.ranges.load.mass_kg")):
        p = tmp_path / "bad.toml"
        p.write_text(SHORT_HOVER + extra)
        with pytest.raises(ValueError, match=needle):
            load_scenario(str(p))


def _summary(**kw):
    s = {"completed": True, "failsafe": None, "crash": False, "rms_err_m": 0.01, "max_swing_deg": 2.0,
         "final_phase": "hover", "end": "mission complete",
         "phases": [{"phase": p} for p in ("preflight", "settle", "handover", "track", "hover")]}
    s.update(kw)
    return s


def test_success_needs_completion_and_the_error_and_swing_bounds():
    assert judge(_summary(), 0.02, 10.0) == (True, None, None)
    ok, cls, why = judge(_summary(rms_err_m=0.021), 0.02, 10.0)
    assert (ok, cls) == (False, "rms") and "0.0210 m > 0.02 m" in why
    ok, cls, why = judge(_summary(max_swing_deg=12.0), 0.02, 10.0)
    assert (ok, cls) == (False, "swing") and "12.00 deg > 10 deg" in why
    assert judge(_summary(rms_err_m=math.nan), 0.02, 10.0)[1] == "rms"
    # a failsafe before the law flies is a refusal before hand-over, with its reason and phase
    why = "cable slack: |P - p| 0.38 m < d - 0.03 m"
    refused = _summary(completed=False, failsafe=why, final_phase="land",
                       phases=[{"phase": "preflight", "reason": "start"}, {"phase": "takeoff", "reason": "ok"},
                               {"phase": "liftoff", "reason": "up"}, {"phase": "settle", "reason": "taut"},
                               {"phase": "hold", "reason": why}, {"phase": "land", "reason": "held"}])
    ok, cls, why = judge(refused, 0.02, 10.0)
    assert (ok, cls) == (False, "refused before hand-over")
    assert why.startswith("cable slack: |P - p| 0.38 m") and "(in settle)" in why
    after = _summary(completed=False, failsafe="geofence", final_phase="failsafe_land")
    assert judge(after, 0.02, 10.0)[:2] == (False, "failsafe")
    # the health watchdog's hold-then-land is its own class; a bound left without it is "bounds"
    wd = _summary(completed=False, failsafe="watchdog: load swing 12.0 deg > 10 deg bound for 0.5 s: hold 3 s, then land",
                  final_phase="done")
    assert judge(wd, 0.02, 10.0) == (False, "watchdog", wd["failsafe"])
    short = _summary(completed=False, bounds_violation="load swing 11.0 deg > 10 deg bound", final_phase="done")
    assert judge(short, 0.02, 10.0) == (False, "bounds", "load swing 11.0 deg > 10 deg bound")
    assert judge(_summary(completed=False, crash=True), 0.02, 10.0)[1] == "crash"
    assert judge(_summary(completed=False), 0.02, 10.0)[1] == "incomplete"
    # completed, within the bounds, but the load touched the floor between lift-off and set-down
    ok, cls, why = judge(_summary(load_touchdowns_before_setdown=3), 0.02, 10.0)
    assert (ok, cls) == (False, "floor contact") and "3 times" in why
    assert judge(_summary(load_touchdowns_before_setdown=0), 0.02, 10.0) == (True, None, None)


def test_failures_are_listed_with_their_reason_and_drawn_values(off_nominal):
    # a bound no run can meet: every run fails on rms, each listed with what was drawn
    s = run_montecarlo(off_nominal, duration_s=14.0, progress=False, max_rms_m=1e-6)
    assert s["runs"] == 3 and s["seed"] == 4  # from [montecarlo]
    assert s["success_means"] == {"completed": True, "max_rms_m": 1e-6, "max_swing_deg": 30.0}
    assert s["completed_rate"] == 1.0 and s["success_rate"] == 0.0
    assert s["failures"] == {"rms": 3}
    assert [f["run"] for f in s["failure_list"]] == [0, 1, 2]
    for f, r in zip(s["failure_list"], s["per_run"], strict=True):
        assert f["class"] == "rms" and f"{r['rms_err_m']:.4f} m > 1e-06 m" in f["reason"]
        assert set(f["drawn"]) == {"load.mass_kg", "load.cable_length_m", "disturbance.thrust_bias_n",
                                   "mocap.latency_s"}
        assert f["drawn"] == r["drawn"]
        assert 0.135 <= f["drawn"]["load.mass_kg"] <= 0.1425
    by_key = {r["key"]: r for r in s["ranges"]}
    assert by_key["load.mass_kg"]["reference"] == 0.15 and by_key["load.mass_kg"]["min"] == pytest.approx(0.135)
    # the same campaign with the table's bounds: every run succeeds
    s2 = run_montecarlo(off_nominal, duration_s=14.0, progress=False)
    assert s2["success_rate"] == 1.0, s2["failure_list"]
    assert [r["drawn"] for r in s2["per_run"]] == [r["drawn"] for r in s["per_run"]]


def test_montecarlo_runs_and_summarises(short_hover, capsys):
    # mass and b only: with the cable drawn +-20 % the phase machine refuses (it needs d to ~3 cm)
    s = run_montecarlo(short_hover, runs=2, seed=5, duration_s=14.0, max_rms_m=0.1,
                       ranges=[parse_range_flag("load.mass_kg=x0.9:1.1"),
                               parse_range_flag("disturbance.thrust_bias_n=0:0.2")])
    err = capsys.readouterr().err
    assert "2/2" in err and "[" in err  # the progress bar
    assert s["runs"] == 2 and len(s["per_run"]) == 2
    assert s["success_rate"] == 1.0, s["failure_list"]
    assert s["rms_err_m"]["p50"] < 0.1  # 4 s of tracking after the hand-over: still converging
    assert s["per_run"][0]["drawn"] != s["per_run"][1]["drawn"]


def test_montecarlo_worker_processes_give_the_serial_runs(short_hover):
    # each run depends on its seed only, so the pool path must reproduce the serial one
    serial = run_montecarlo(short_hover, runs=2, seed=7, duration_s=6.0, progress=False)
    pooled = run_montecarlo(short_hover, runs=2, seed=7, jobs=2, duration_s=6.0, progress=False)
    assert [r["run"] for r in pooled["per_run"]] == [0, 1]
    for a, b in zip(serial["per_run"], pooled["per_run"], strict=True):
        assert a["drawn"] == b["drawn"]
        assert a["rms_err_m"] == b["rms_err_m"] and a["bhat_final_n"] == b["bhat_final_n"]


def test_montecarlo_rejects_bad_input():
    with pytest.raises(ValueError, match="runs"):
        run_montecarlo("hover", runs=0)
    with pytest.raises(ValueError, match="unknown scenario"):
        run_montecarlo("no-such", runs=1)
    with pytest.raises(ValueError, match="max-rms-m"):
        run_montecarlo("hover", runs=1, max_rms_m=0.0)


def _cli(*args, timeout=120):
    return run_cli(*args, timeout_s=timeout)


def test_simulate_command_writes_the_summary(short_hover, tmp_path):
    out = tmp_path / "s.json"
    r = _cli("simulate", short_hover, "--json", str(out), "--duration", "14")
    assert r.returncode == 0, r.stderr
    s = json.loads(out.read_text())
    for k in ("completed", "phases", "rms_err_m", "max_err_m", "max_swing_deg", "slack_events", "bhat_final_n",
              "min_tension_n", "failsafe"):
        assert k in s
    assert s["completed"] is True and s["failsafe"] is None
    assert [p["phase"] for p in s["phases"]][:2] == ["preflight", "settle"]
    assert "completed True" in r.stdout


def test_commands_refuse_bad_input_by_name():
    r = _cli("simulate", "no-such-scenario")
    assert r.returncode == 2 and "no-such-scenario" in r.stderr
    r = _cli("montecarlo", "no-such-scenario", "--runs", "1")
    assert r.returncode == 2 and "no-such-scenario" in r.stderr
    for bad, needle in (("load.mass_kg=x1.3:0.7", "LO <= HI"), ("cable=x1:2", "unknown quantity 'cable'"),
                        ("load.mass_kg", "KEY=xLO:HI")):
        r = _cli("montecarlo", "hover", "--runs", "1", "--range", bad)
        assert r.returncode == 2 and needle in r.stderr and "Traceback" not in r.stderr, r.stderr
        assert len(r.stderr.strip().splitlines()) == 1
    r = _cli("simulate", "--list")
    assert r.returncode == 0 and "paper-circle" in r.stdout and "liftoff" in r.stdout


def test_simulate_both_controllers_on_the_same_scenario(short_hover, tmp_path):
    out = tmp_path / "cmp.json"
    r = _cli("simulate", short_hover, "--controller", "both", "--json", str(out), "--duration", "14")
    assert r.returncode == 0, r.stderr
    d = json.loads(out.read_text())
    (name,) = d
    assert set(d[name]) == {"slung", "baseline"}
    assert d[name]["slung"]["controller"] == "slung" and d[name]["baseline"]["controller"] == "baseline"
    assert d[name]["slung"]["bhat_final_n"] is not None and d[name]["baseline"]["bhat_final_n"] is None
    # the table has one row per controller, with the figures of the JSON
    rows = [ln.split() for ln in r.stdout.splitlines() if ln.startswith(name)]
    assert [row[1] for row in rows] == ["slung", "baseline"]
    assert float(rows[0][3]) == pytest.approx(d[name]["slung"]["rms_err_m"], rel=1e-3)


def test_montecarlo_flies_each_controller_of_simulate(short_hover, tmp_path):
    # the three controllers of `slung simulate --controller`, each flown in every run
    out = tmp_path / "shaped.json"
    r = _cli("montecarlo", short_hover, "--runs", "1", "--seed", "3", "--controller", "shaped", "--duration", "14",
             "--max-rms-m", "0.1", "--no-progress", "--json", str(out), timeout=900)  # a loaded machine
    assert r.returncode in (0, 1) and "Traceback" not in r.stderr, r.stderr
    s = json.loads(out.read_text())
    assert s["controller"] == "shaped" and [p["controller"] for p in s["per_run"]] == ["shaped"]
    assert s["per_run"][0]["completed"], s["failure_list"]
    assert s["per_run"][0]["bhat_final_n"] is None  # no b_hat: the slung-load law did not fly
    r = _cli("montecarlo", short_hover, "--runs", "1", "--controller", "nope")
    assert r.returncode == 2 and "shaped" in r.stderr
    with pytest.raises(ValueError, match="controller must be one of slung, baseline, shaped"):
        run_montecarlo(short_hover, runs=1, controller="both")
