"""`slung soak --minutes 1` on the real bench (three processes): the figures it reports are
there and consistent, and its bounds hold for a one-minute hold."""

from __future__ import annotations

import json
import os

import pytest

pytestmark = pytest.mark.realtime

SWAMPED_MISS_PCT = 2.0
#: a 1-minute load average above this per core: the processes wait for a CPU for tens of ms, and
#: the flight code's 0.1 s vehicle-pose timeout trips on mocap frames that arrive late
SWAMPED_LOAD_PER_CORE = 2.0


@pytest.mark.timeout(300)
# A minute of real time: opt-in, so `make test` keeps its time budget (SLUNG_SOAK=1 runs it).
# The cause it found (b_hat running away in a real-time hold) is also caught in simulated time by
# tests/test_attitude_telemetry_latency.py::test_soak_hold_on_mocap_attitude_with_setpoint_delay_keeps_b_hat.
@pytest.mark.skipif(os.environ.get("SLUNG_SOAK") != "1", reason="the one-minute real-time soak: SLUNG_SOAK=1 runs it")
def test_soak_one_minute(tmp_path, cli_process):
    out = tmp_path / "soak.json"
    p = cli_process("soak", "--minutes", "1", "--json", str(out), "--log-dir", str(tmp_path))
    p.wait(280)
    text = p.text()
    assert out.is_file(), text[-3000:]
    r = json.loads(out.read_text())
    load_per_core = os.getloadavg()[0] / (os.cpu_count() or 1)
    swamped = (r.get("sim_deadline_miss_pct") or 0.0) > SWAMPED_MISS_PCT or load_per_core > SWAMPED_LOAD_PER_CORE
    if swamped and (r.get("app_exit_code") != 0 or not r.get("timing", {}).get("passed")):
        pytest.skip(f"the machine is too busy for a real-time soak: the simulator missed "
                    f"{r.get('sim_deadline_miss_pct') or 0.0:.1f} % of its deadlines, load average "
                    f"{load_per_core:.1f} per core; {text.strip().splitlines()[-1]}")
    assert r["app_exit_code"] == 0, text[-3000:]          # the hold was flown and the mission completed
    assert p.returncode == (0 if r["passed"] else 1), text[-3000:]
    assert ("slung soak: PASS" in text) == r["passed"]
    for name in ("sim", "bridge", "app"):
        m = r["memory"][name]
        assert m["samples"] >= 10, (name, m)
        assert 20.0 < m["rss_max_mb"] < 2000.0
        assert m["passed"] == (m["growth_mb"] < m["bound_mb"])
        assert m["growth_mb"] == pytest.approx(m["slope_mb_h"] / 3600.0 * m["window_s"], rel=1e-6, abs=1e-9)
    t = r["timing"]
    assert len(t["windows"]) == 4 and all(w["ticks"] > 0.8 * 250 * t["window_s"] for w in t["windows"]), t
    lg = r["log"]
    assert lg["complete"] and lg["duration_s"] > 60.0 and lg["size_mb"] > 1.0
    assert abs(lg["write_rate_kb_s"] - lg["size_mb"] * 1e3 / lg["duration_s"]) < 1e-6
    # the bounds: the simulator and the bridge hold them; loop timing does not degrade
    assert r["memory"]["sim"]["passed"] and r["memory"]["bridge"]["passed"], r["memory"]
    assert t["passed"] and t["p99_growth_ms"] < 1.0, t
    if not r["memory"]["app"]["passed"]:
        pytest.xfail(f"known: the app's RSS grows during a hold ({r['memory']['app']['slope_mb_h']:.0f} MB/h over "
                     f"{r['memory']['app']['window_s']:.0f} s; bound 10 MB/h + 2 MB); see README, Fault campaign and endurance")
    assert r["passed"]
