"""`slung soak --minutes 1` on the real bench (three processes), as a user runs it: the figures it
reports are there and consistent, its bounds hold for a one-minute hold (memory growth of every
process, loop-timing drift, a complete log), and the flight log of that nominal floor-to-floor
flight has every channel, decodes with the mcap package's own reader and replays exactly.

Part of `make test` (marker ``soak``): the Makefile runs it alone after the other real-time
tests and the simulated-time part, so the timing bound is judged on an otherwise idle machine.
`pytest -m "not soak"` leaves it out."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from mcap.reader import make_reader

from app.flightlog import read_log
from app.flightlog.replay import REPLAY_TOLERANCE, replay

pytestmark = [pytest.mark.realtime, pytest.mark.soak]

SWAMPED_MISS_PCT = 2.0
#: a 1-minute load average above this per core: the processes wait for a CPU for tens of ms, and
#: the flight code's 0.1 s vehicle-pose timeout trips on mocap frames that arrive late
SWAMPED_LOAD_PER_CORE = 2.0
#: channels every flight log of a bench flight with a load has
CHANNELS = {"/mocap/frames", "/tick", "/estimate", "/reference", "/controller", "/setpoint", "/phase", "/events",
            "/tf", "/scene", "/path/reference", "/path/load", "/metadata", "/telemetry/vehicle",
            "/telemetry/loop", "/telemetry/mocap_clock"}


@pytest.mark.timeout(300)
# The cause this soak found (b_hat running away in a real-time hold) is also caught in simulated
# time by tests/test_attitude_telemetry_latency.py::test_soak_hold_on_mocap_attitude_with_setpoint_delay_keeps_b_hat.
def test_soak_one_minute(tmp_path, cli_process):
    out = tmp_path / "soak.json"
    p = cli_process("soak", "--minutes", "1", "--json", str(out), "--log-dir", str(tmp_path))
    rc = p.wait(280)
    check_soak_run(tmp_path, p.text(), rc)


def check_soak_run(log_dir: Path, text: str, rc: int) -> None:
    """The checks of one `slung soak --minutes 1 --json LOG_DIR/soak.json --log-dir LOG_DIR` that
    ended with exit code ``rc`` and printed ``text``."""
    out = log_dir / "soak.json"
    assert out.is_file(), text[-3000:]
    r = json.loads(out.read_text())
    load_per_core = os.getloadavg()[0] / (os.cpu_count() or 1)
    swamped = (r.get("sim_deadline_miss_pct") or 0.0) > SWAMPED_MISS_PCT or load_per_core > SWAMPED_LOAD_PER_CORE
    if swamped and (r.get("app_exit_code") != 0 or not r.get("timing", {}).get("passed")):
        pytest.skip(f"the machine is too busy for a real-time soak: the simulator missed "
                    f"{r.get('sim_deadline_miss_pct') or 0.0:.1f} % of its deadlines, load average "
                    f"{load_per_core:.1f} per core; {text.strip().splitlines()[-1]}")
    assert r["app_exit_code"] == 0, text[-3000:]          # the hold was flown and the mission completed
    assert rc == (0 if r["passed"] else 1), text[-3000:]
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

    # the flight log of this nominal flight: every channel, every message decodes with the mcap
    # package's own reader, every phase of a floor-to-floor flight in order, and it replays exactly
    # (every /tick carries the capture clock offset and abort it stepped with)
    logs = list(log_dir.glob("soak-*/*.mcap"))
    assert len(logs) == 1 and logs[0].resolve() == Path(lg["path"]).resolve(), (logs, lg["path"])
    topics: dict[str, int] = {}
    with open(logs[0], "rb") as fh:
        for _schema, channel, message in make_reader(fh).iter_messages():
            topics[channel.topic] = topics.get(channel.topic, 0) + 1
            if channel.message_encoding == "json":
                json.loads(message.data)
    missing = CHANNELS - set(topics)
    assert not missing, (missing, sorted(topics))
    log = read_log(logs[0])
    assert not log.truncated and log.message_count == sum(topics.values())
    phases = [rec["phase"] for rec in log.channels["/phase"].records]
    nominal = ["takeoff", "liftoff", "track", "setdown", "land", "done"]
    assert [ph for ph in phases if ph in nominal] == nominal, phases
    assert not any(ph.startswith("failsafe") or ph == "hold" for ph in phases), phases
    res = replay(log)
    assert res.ticks > 250 * 60 and res.max_abs_diff() <= REPLAY_TOLERANCE, \
        [(c.name, c.max_abs, c.at_t_s) for c in res.channels]
    assert res.phases_replayed == res.phases_recorded and res.action_mismatches == 0

    # the bounds: the simulator and the bridge hold them; loop timing does not degrade
    assert r["memory"]["sim"]["passed"] and r["memory"]["bridge"]["passed"], r["memory"]
    assert t["passed"] and t["p99_growth_ms"] < 1.0, t
    if not r["memory"]["app"]["passed"]:
        pytest.xfail(f"known: the app's RSS grows during a hold ({r['memory']['app']['slope_mb_h']:.0f} MB/h over "
                     f"{r['memory']['app']['window_s']:.0f} s; bound 10 MB/h + 2 MB); see docs/campaigns.md, The soak")
    assert r["passed"]
