"""The optional real-PX4 tier (marker ``px4_sitl``) on the slung-load physics: a real PX4 SITL
flies the project's vehicle, cable and load through PX4's simulator MAVLink interface
(``slung sim --autopilot px4``, :class:`sim.bench.rig.Px4HilBench`), with the QTM server, the
bridge and ``slung fly`` as on the emulated bench.

Skipped unless ``SLUNG_PX4_SITL`` names the ``px4`` binary of the user's own PX4 SITL build::

    SLUNG_PX4_SITL=/path/to/bin/px4 pytest -m px4_sitl tests/test_px4_hil_sitl.py

Also ``realtime``. The flights: the default bench mission floor to floor with the slung-load
law (its load error in the tracking phase, PX4's console free of sensor timeouts and EKF
resets, PX4's ULog kept beside the MCAP log); the same flight's lift-off, hand-over and set-down
in the order and for the reasons the emulated bench shows; offboard loss (a UDP relay between
PX4 and the app cuts what the app sends) ending in PX4's own failsafe landing. Each test stops
every process it started, also on failure.
"""

from __future__ import annotations

import json
import os
import re
import socket
import subprocess

import pytest
from helpers import px4_sitl_marks, started_benches

from app.plumbing.net import free_local_port
from sim.bench.relays import UdpRelay
from sim.bench.rig import BenchError, Px4HilBench

PX4 = os.environ.get("SLUNG_PX4_SITL", "")
pytestmark = px4_sitl_marks(PX4)
#: the bench mission from the floor to the floor: ~35 s of flight, PX4's start-up before it
FLIGHT_TIMEOUT_S = 240.0
#: the phases of the bench mission, in order (the emulated bench's, tests/data/review_bench.summary.txt)
BENCH_PHASES = ["preflight", "takeoff", "liftoff", "settle", "handover", "track", "setdown", "release", "aside",
                "land", "done"]


def _diagnosis(bench: Px4HilBench) -> str:
    parts = []
    if bench.app is not None:
        parts.append("app:\n" + bench.app.tail(40))
    if bench.sim is not None:
        parts.append("sim:\n" + bench.sim.tail(8))
    if bench.px4_console.is_file():
        lines = bench.px4_console.read_text(errors="replace").splitlines()
        warn = [ln for ln in lines if re.search(r"WARN|ERROR|Preflight|Fail|fail|denied|reject|timeout", ln)]
        parts.append("px4 (warnings and errors):\n" + "\n".join(f"  px4| {ln}" for ln in warn[-30:]))
        parts.append("px4 (last lines):\n" + "\n".join(f"  px4| {ln}" for ln in lines[-15:]))
    return "\n".join(parts)


@pytest.fixture
def hil_bench(tmp_path):
    def new(mission: str = "bench", name: str = "run", **kw) -> Px4HilBench:
        return Px4HilBench(PX4, mission, tmp_path / name, **kw)

    def px4_pids(b: Px4HilBench) -> list[int]:  # PX4, started by the simulator, named in its output
        return [int(m.group(1)) for c in b.children for m in [re.search(r"PX4 \S+ pid (\d+)", "\n".join(c.lines))]
                if m]

    yield from started_benches(new, "the PX4 HIL bench", _diagnosis, px4_pids)


def _summary(log_path) -> dict:
    from app.flightlog import read_log
    from app.flightlog.review import summarize

    return summarize(read_log(log_path))


def _load_error(s: dict) -> dict[str, dict]:
    return {row["phase"]: row for row in s["tracking"]}


def _fly(bench: Px4HilBench, *extra, timeout_s: float = FLIGHT_TIMEOUT_S) -> tuple[int, dict | None]:
    out = bench.run_dir / "summary.json"
    app = bench.start_app(["--json", str(out), "--status-period", "1", *extra])
    try:
        rc = app.proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        app.stop()
        pytest.fail(f"the flight did not end within {timeout_s:g} s\n{_diagnosis(bench)}")
    app.stop()
    return rc, (json.loads(out.read_text()) if out.is_file() else None)


def _resets_while_armed(ulog_path) -> dict[str, int]:
    """EKF2's resets (vehicle_local_position's reset counters) between arming and disarming,
    from PX4's own ULog (vehicle_status.arming_state 2: armed)."""
    from app.flightlog.ulog import read_ulog

    u = read_ulog(ulog_path, topics=("vehicle_status", "vehicle_local_position"))
    vs, lp = u.series("vehicle_status"), u.series("vehicle_local_position")
    armed = [t for t, a in zip(vs["timestamp"], vs["arming_state"], strict=True) if a == 2]
    assert armed, "PX4's log shows no armed state"
    t0, t1 = armed[0], armed[-1]
    out = {}
    for k in ("xy_reset_counter", "z_reset_counter", "vxy_reset_counter", "vz_reset_counter", "heading_reset_counter"):
        vals = [v for t, v in zip(lp["timestamp"], lp[k], strict=True) if t0 <= t <= t1]
        out[k] = (vals[-1] - vals[0]) % 256 if vals else 0
    return out


def _hil_figures(bench: Px4HilBench) -> dict:
    bench.sim.stop()  # the simulator writes its figures (and stops PX4) on SIGTERM
    return json.loads(bench.stats_path.read_text())


@pytest.mark.timeout(480)
def test_bench_mission_floor_to_floor_with_the_slung_load_law(hil_bench):
    """The default bench mission with real PX4 in the loop: completed, the load within 2 cm rms
    of its reference in the tracking phase, the phases of the emulated bench in its order,
    lockstep without sensor timeouts or EKF resets, PX4's ULog in the run folder."""
    bench = hil_bench()
    rc, s = _fly(bench)
    assert s is not None and rc == 0 and s["completed"], _diagnosis(bench)
    rev = _summary(s["log_path"])
    track = _load_error(rev)["track"]
    phases = [p["phase"] for p in rev["phases"]]
    fig = _hil_figures(bench)
    h, px = fig["hil"], fig["px4"]
    print(f"\n[px4_sitl] HIL bench: load error in track rms {track['rms_m']:.4f} m, max {track['max_m']:.4f} m; "
          f"lockstep steps {h['steps']}, late {h['late_steps']}, resyncs {h['resyncs']}, behind max "
          f"{h['behind_max_s'] * 1e3:.1f} ms, real-time ratio {h['realtime_ratio']:.3f}; PX4 warnings "
          f"{len(px['warnings'])}: {px['warnings'][:5]}")
    assert phases == BENCH_PHASES, phases
    assert track["rms_m"] < 0.02, track
    assert h["px4_lockstep"] is True and h["error"] is None
    assert px["lockstep_trouble"] == [], px["lockstep_trouble"]
    assert bench.ulogs(), f"no ULog under {bench.rootfs / 'log'}"
    assert len(bench.flight_logs()) == 1
    resets = _resets_while_armed(bench.ulogs()[-1])
    assert not any(resets.values()), resets


@pytest.mark.timeout(480)
def test_liftoff_handover_and_setdown_happen_for_the_emulated_benchs_reasons(hil_bench):
    """Lift-off with the cable slack then taut, the hand-over once the load settled, the set-down
    to the floor and the vehicle aside, for the reasons the emulated bench gives."""
    bench = hil_bench()
    rc, s = _fly(bench)
    assert s is not None, _diagnosis(bench)
    reasons = {p["phase"]: p["reason"] for p in _summary(s["log_path"])["phases"]}
    assert "climb with the cable slack" in reasons["takeoff"], reasons
    assert "lifted off" in reasons["settle"] and "taut cable" in reasons["settle"], reasons
    assert "hand over to the slung-load controller" in reasons["handover"], reasons
    assert "set the load down" in reasons["setdown"], reasons
    assert "load on the floor" in reasons["aside"] and "landed" in reasons["done"], reasons
    assert rc == 0, _diagnosis(bench)


@pytest.mark.timeout(480)
def test_offboard_loss_ends_in_px4s_own_failsafe_landing(hil_bench):
    """In the air, the relay between PX4 and the app stops what the app sends (setpoints and
    vision): PX4's own failsafe takes over and lands the vehicle, which disarms on the floor."""
    relays = []

    def relay(px4_port):
        r = UdpRelay(app_port, vehicle_port=px4_port)
        relays.append(r)
        return r

    app_port = free_local_port(socket.SOCK_DGRAM)
    bench = hil_bench(app_mavlink_port=app_port, relay_factory=relay)
    app = bench.start_app(["--status-period", "0.5"])
    try:
        app.wait_for(r"s (liftoff|settle|handover|track)\s.*OFFBOARD IN_AIR", 120)
    except BenchError:
        pytest.fail("the flight never got airborne\n" + _diagnosis(bench))
    mark = len(bench.sim.lines)
    relays[0].cut_up.set()
    try:
        bench.sim.wait_for(r"PX4 disarmed .*pos_enu=\([^)]*,[+-]0\.[0-2]\d\)", 90, since=mark)
    except BenchError:
        pytest.fail("PX4 did not land and disarm after the offboard loss\n" + _diagnosis(bench))
    console = bench.px4_console.read_text(errors="replace")
    assert re.search(r"[Ff]ailsafe|[Ll]and", console), console[-3000:]
    try:
        rc = app.proc.wait(60)
    except subprocess.TimeoutExpired:
        pytest.fail("the app did not end after PX4's failsafe\n" + _diagnosis(bench))
    assert rc == 1, app.tail(30)
