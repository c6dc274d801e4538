"""Monte Carlo runner and the simulate / montecarlo commands."""

import json
import subprocess
import sys

import numpy as np
import pytest

from sim.montecarlo import RANGES, draw, run_montecarlo
from sim.scenarios import load_scenario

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


def test_draws_stay_in_their_ranges_and_are_reproducible():
    sc = load_scenario("hover")
    a = [draw(sc, np.random.default_rng(i))[1] for i in range(20)]
    b = [draw(sc, np.random.default_rng(i))[1] for i in range(20)]
    assert a == b
    for d in a:
        for k, (lo, hi) in RANGES.items():
            assert lo <= d[k] <= hi, (k, d[k])
    assert len({d["load_mass_kg"] for d in a}) == 20
    sc2, d = draw(sc, np.random.default_rng(3))
    assert sc2.sim.load.mass_kg == d["load_mass_kg"] and sc2.sim.load.cable_length_m == d["cable_length_m"]
    assert sc2.flight == sc.flight  # the flight code keeps its nominal model


def test_montecarlo_runs_and_summarises(short_hover, capsys):
    s = run_montecarlo(short_hover, runs=2, seed=5, duration_s=14.0)
    err = capsys.readouterr().err
    assert "2/2" in err and "[" in err  # the progress bar
    assert s["runs"] == 2 and len(s["per_run"]) == 2
    assert s["success_rate"] == 1.0, s["failures"]
    assert s["rms_err_m"]["p50"] < 0.5  # 4 s of tracking in up to 1 m/s of wind: the soft law is still converging
    assert s["per_run"][0]["drawn"] != s["per_run"][1]["drawn"]


def test_montecarlo_worker_processes_give_the_serial_runs(short_hover):
    # each run depends on its seed only, so the pool path must reproduce the serial one
    serial = run_montecarlo(short_hover, runs=2, seed=7, duration_s=6.0, progress=False)
    pooled = run_montecarlo(short_hover, runs=2, seed=7, jobs=2, duration_s=6.0, progress=False)
    assert [r["run"] for r in pooled["per_run"]] == [0, 1]
    for a, b in zip(serial["per_run"], pooled["per_run"]):
        assert a["drawn"] == b["drawn"]
        assert a["rms_err_m"] == b["rms_err_m"] and a["bhat_final_n"] == b["bhat_final_n"]


def test_montecarlo_rejects_bad_input():
    with pytest.raises(ValueError, match="runs"):
        run_montecarlo("hover", runs=0)
    with pytest.raises(ValueError, match="unknown scenario"):
        run_montecarlo("no-such", runs=1)


def _cli(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "app.cli", *args], capture_output=True, text=True, timeout=timeout)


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
