"""End to end through real processes on 127.0.0.1: `slung sim --mocap qtm`, `slung bridge` and
`slung fly` (real MAVSDK, real zenoh, the real qtm-rt client), each fault injected from outside
the app as it happens in a lab:

* (a nominal flight to its end: the bare example through `slung bench`, tests/test_bare_flight.py;
  a slung-load flight with every channel in its log, read back with the mcap reader and replayed
  identically: the one-minute soak's, tests/test_soak.py);
* offboard loss on the vehicle side (a UDP relay between vehicle and app drops the app's
  packets): PX4's failsafe lands the vehicle, the app ends not completed;
* (mocap loss, the bridge killed, and vehicle link loss both ways, with the vehicle landing on
  its own failsafe: tests/test_runtime_flight.py, against the same simulator and bridge processes);
* (an app loop stall, a tick blocked while MAVSDK's re-sends hide it from the vehicle, caught
  by the app's supervisor, which lands: tests/test_runtime_flight.py, which also times the
  detection and checks every event of the landing);
* Ctrl-C (to `slung bench`, passed to the app): controlled set-down and landing, every process
  stopped;
* `kill -9` of the app mid-flight: the log reads back up to < 1 s before the kill.

Every test starts its own bench (a fresh vehicle on the floor) and stops every process it
started; each checks that none is left.
"""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import time

import numpy as np
import pytest
from helpers import alive
from mcap.records import Message
from mcap.stream_reader import StreamReader

from app.plumbing.net import free_local_port
from app.flightlog import read_log
from sim.bench.rig import Bench, BenchError
from sim.bench.relays import UdpRelay

pytestmark = [pytest.mark.realtime, pytest.mark.timeout(240)]

#: an app status line with the vehicle flying the mission in the air (the earliest point a
#: fault can be injected; kept early so each test is short)
AIRBORNE = r"s (takeoff|liftoff|settle|handover|track)\s.*link=armed OFFBOARD IN_AIR"


def _assert_none_left(pids, timeout_s=10.0):
    deadline = time.monotonic() + timeout_s
    while alive(pids) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert alive(pids) == [], "processes left behind"


def _events(log) -> list[str]:
    ev = log.channels.get("/events")
    return [f"{r.get('kind')}: {r.get('text')}" for r in ev.records] if ev else []


#: a simulator missing more of its physics deadlines than this [%] is not running in real time:
#: the machine is swamped (other jobs), and a real-time flight on it proves nothing either way
SWAMPED_MISS_PCT = 2.0


def _miss_pct(lines) -> float:
    """The simulator's deadline-miss share [%] from its newest status line (0 if none yet)."""
    for line in reversed(lines):
        m = re.search(r"deadline misses \d+ \(([\d.]+) %\)", line)
        if m:
            return float(m.group(1))
    return 0.0


def _skip_if_swamped(lines, what: str) -> None:
    pct = _miss_pct(lines)
    if pct > SWAMPED_MISS_PCT:
        pytest.skip(f"{what}, and the machine is too busy for a real-time bench: the simulator missed "
                    f"{pct:.1f} % of its deadlines (> {SWAMPED_MISS_PCT} %)")


def _airborne(bench: Bench, app) -> int:
    """Wait until the app flies the mission in the air; the simulator's line count then."""
    try:
        app.wait_for(AIRBORNE, 90)
    except BenchError:
        _skip_if_swamped(bench.sim.lines, "the flight ended before the fault could be injected")
        raise
    return len(bench.sim.lines)


def _sim_mark(bench: Bench) -> int:
    return len(bench.sim.lines)


def _sim_final(bench: Bench, pattern: str, timeout_s: float, since: int) -> None:
    """Wait for a simulator status line from ``since`` on to match ``pattern`` (the vehicle's
    own state: "ARMED Land", "disarmed")."""
    bench.sim.wait_for(pattern, timeout_s, since=since)


@pytest.fixture
def bench_factory(tmp_path):
    """Start a bench (optionally behind a relay); stops everything and checks nothing is left."""
    made: list[tuple[Bench, UdpRelay | None]] = []

    def make(relay: bool = False, sim_args=()):
        r = None
        sim_port = None
        app_port = free_local_port(socket.SOCK_DGRAM)
        if relay:
            r = UdpRelay(app_port)
            sim_port = r.port
        b = Bench("bench", tmp_path / f"run{len(made)}", sim_mavlink_port=sim_port, app_mavlink_port=app_port,
                  sim_args=list(sim_args))
        made.append((b, r))
        b.start()
        return b, r

    yield make
    pids = []
    for b, r in made:
        pids += [c.pid for c in b.children]
        b.stop()
        if r is not None:
            r.close()
    _assert_none_left(pids)


def _fly(bench: Bench, *extra) -> subprocess.Popen:
    return bench.start_app(["--status-period", "0.25", *extra])


def _wait_exit(child, timeout_s: float) -> int:
    try:
        return child.proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        raise AssertionError(f"the app did not end within {timeout_s} s:\n{child.tail(30)}") from None


def _log(bench: Bench):
    logs = bench.flight_logs()
    assert len(logs) == 1, logs
    return read_log(logs[0])


# ---------------------------------------------------------------------------------------------
@pytest.mark.extended  # the campaign's mavlink_cut
def test_offboard_loss_on_the_vehicle_side_lands(bench_factory):
    bench, relay = bench_factory(relay=True)
    app = _fly(bench)
    mark = _airborne(bench, app)
    relay.cut_up.set()          # the vehicle stops hearing the app; the app still hears it
    _sim_final(bench, r"ARMED\s+Land", 15, mark)    # PX4's offboard-loss failsafe (COM_OBL_RC_ACT = 4)
    _sim_final(bench, r"disarmed", 40, mark)        # ... lands and disarms ("Disarmed by landing")
    rc = _wait_exit(app, 30)
    assert rc == 1, app.tail(30)
    text = "\n".join(_events(_log(bench))).lower()
    assert "offboard" in text or "land" in text, text


def test_ctrl_c_to_the_bench_sets_down_lands_and_stops_everything(tmp_path, cli_process):
    # Ctrl-C needs a flight in the air. A flight that ended before it in the pose-lost failsafe
    # (the bench's mocap stalled past the 0.1 s timeout on the shared machine: not what this
    # test is about; the failsafe itself is tested elsewhere) is flown once more, and says so.
    runs, earlier = tmp_path / "runs", ""
    for attempt in (1, 2):
        log_dir = runs / f"attempt-{attempt}"
        p = cli_process("bench", "--log-dir", str(log_dir), log_name=f"out-{attempt}.txt")
        if p.wait_for(AIRBORNE, 90):
            break
        _skip_if_swamped(p.text().splitlines(), "the flight ended before Ctrl-C")
        if attempt == 1 and "vehicle pose lost or stale" in p.text():
            assert p.wait(90) == 1, p.text()[-3000:]   # the failsafe flight lands and the bench stops
            earlier = p.text()
            print(f"first flight ended before Ctrl-C in the pose-lost failsafe: {earlier[-600:]}")
            continue
        break
    assert re.search(AIRBORNE, p.text()), p.text()[-3000:]
    p.interrupt()      # the bench only: the others are in their own groups
    rc = p.wait(90)
    text = p.text()
    pids = [int(x) for x in re.findall(r"(?:sim|bridge) pid (\d+)", earlier + text)]
    _assert_none_left(pids)
    assert rc == 1, text[-3000:]
    assert "controlled set-down" in text
    logs = list(log_dir.glob("bench-*/*.mcap"))
    assert len(logs) == 1
    log = read_log(logs[0])
    ev = "\n".join(_events(log)).lower()
    assert "ctrl-c" in ev or "operator" in ev or "abort" in ev, ev
    phases = [r["phase"] for r in log.channels["/phase"].records]
    assert phases[-1] == "done", phases      # landed and disarmed, not left hovering
    stats = json.loads(next(log_dir.glob("bench-*/sim_stats.json")).read_text())
    assert stats["commander"], stats
    # the shipped Foxglove layout has data on every panel of a bench flight's log
    from app.flightlog.foxglove_layout import plotted_fields

    # the law's channels (/reference, and /controller's tension, b_hat, thrust) are of the
    # slung-load phases: a flight stopped before them has the others
    slung = bool({"settle", "handover", "track"} & set(phases))
    for topic, field, _ in plotted_fields():
        if topic in ("/reference", "/controller") and not slung:
            continue
        assert topic in log and any(r.get(field) is not None for r in log[topic].records), (topic, field)
    link = log["/telemetry/link"].field("setpoint_rate_hz")
    assert 150.0 < float(np.median(link[1:])) < 400.0, link  # the 250 Hz stream, per second


@pytest.mark.extended  # the campaign's app_killed
def test_kill_9_of_the_app_leaves_a_log_readable_to_within_a_second(bench_factory):
    bench, _ = bench_factory()
    app = _fly(bench)
    mark = _airborne(bench, app)
    time.sleep(1.5)
    kill_ns = time.monotonic_ns()
    os.killpg(app.pid, signal.SIGKILL)
    app.proc.wait(10)
    log = _log(bench)
    assert log.end_ns is not None and kill_ns - log.end_ns < 1_000_000_000, (kill_ns - (log.end_ns or 0)) / 1e9
    assert "/setpoint" in log.channels and len(log.channels["/setpoint"]) > 100
    # what is on disk up to the last complete chunk reads with the mcap package too
    n, last_ns = 0, 0
    with open(bench.flight_logs()[0], "rb") as fh:
        try:
            for rec in StreamReader(fh).records:
                if isinstance(rec, Message):
                    n, last_ns = n + 1, max(last_ns, rec.log_time)
        except Exception:  # noqa: BLE001 - the chunk open at the kill is cut; everything before it read
            pass
    assert n > 100 and kill_ns - last_ns < 1_000_000_000
    # and the vehicle, without setpoints, lands on its own failsafe
    _sim_final(bench, r"disarmed", 40, mark)
