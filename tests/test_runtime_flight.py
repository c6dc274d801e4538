"""The real-time flight application against the real bench, end to end on 127.0.0.1.

``slung sim`` runs as its own process (real physics thread, the PX4-like MAVLink endpoint,
mocap on zenoh directly or through a QTM server and a real ``slung bridge`` process); this
test process is the app: :class:`app.runtime.app.FlightApp` with the real MAVSDK and a real
zenoh session. Each test flies the ``liftoff`` scenario (floor to floor) or part of it and
checks the documented outcome and its reason in the recorder.
"""

from __future__ import annotations

import asyncio
import os
import signal
import socket
import subprocess
import re
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import pytest
from helpers import CliProcess

from app.plumbing.net import free_local_port
from app.core.phases import Phase
from app.flightlog import FlightRecorder, flight_metadata, read_log
from app.runtime.app import FlightApp, RuntimeConfig
from mocap_bridge.zenoh_config import ZenohSettings
from sim.scenarios.runner import flight_config_for
from sim.scenarios.loader import load_scenario

pytestmark = [pytest.mark.realtime, pytest.mark.timeout(240)]
SCENARIO = "liftoff"


class ListRecorder:
    """The Recorder protocol into lists (thread-safe appends), and on into the real MCAP
    flight log (``log``), so the tests can check both what the app said and what the log kept."""

    def __init__(self, log: FlightRecorder | None = None):
        self.log = log
        self.events: list[tuple[int, str, str, str]] = []
        self.telemetry_rows: list[tuple[int, str, dict]] = []
        self.ticks = 0
        self.frames = 0

    def tick(self, t_ns, frames, status, command, estimate, sent_ns, **_):
        self.ticks += 1
        self.frames += len(frames)
        if self.log is not None:
            self.log.tick(t_ns, frames, status, command, estimate, sent_ns)

    def event(self, t_ns, kind, text, severity="info"):
        self.events.append((t_ns, kind, text, severity))
        if self.log is not None:
            self.log.event(t_ns, kind, text, severity)

    def telemetry(self, t_ns, kind, data):
        self.telemetry_rows.append((t_ns, kind, data))
        if self.log is not None:
            self.log.telemetry(t_ns, kind, data)

    def find(self, kind: str, needle: str = "") -> list[tuple[int, str, str, str]]:
        return [e for e in self.events if e[1] == kind and needle in e[2]]

    def dump(self) -> str:
        return ("\n".join(f"{(t * 1e-9):.3f} {k}: {x} [{s}]" for t, k, x, s in self.events[-60:])
                + "\nbench: " + "\n".join(self.bench_lines()))

    bench_lines = staticmethod(lambda: [])


class Proc(CliProcess):
    """A ``python -m app.cli ...`` child (a :class:`helpers.CliProcess`: its own process group,
    its output in a temporary file); :meth:`stop` signals it, then kills the group in any case."""

    def __init__(self, *args: str, ready: str):
        fd, path = tempfile.mkstemp(prefix="slung-", suffix=".txt")
        os.close(fd)
        self._ready = re.escape(ready)
        self._final: str | None = None
        super().__init__(*args, log_path=Path(path))

    @property
    def lines(self) -> list[str]:
        return (self.text() if self._final is None else self._final).splitlines()

    def wait_ready(self, timeout_s: float = 60.0) -> None:
        assert self.wait_for(self._ready, timeout_s) and self.proc.poll() is None, f"did not start: {self.lines[-20:]}"

    def stop(self, sig=signal.SIGINT) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                pass
        super().stop()
        if self._final is None:
            self._final = self.text()
            self.log_path.unlink(missing_ok=True)


class Bench:
    def __init__(self, mocap: str, status_period_s: float = 0.0):
        self.mav_port = free_local_port(socket.SOCK_DGRAM)
        self.zenoh_port = free_local_port()
        self.prefix = f"rt{os.getpid()}"
        self.procs: list[Proc] = []
        try:
            self._start(mocap, status_period_s)
        except BaseException:
            self.stop()     # a bench that did not come up leaves nothing running
            raise

    def _start(self, mocap: str, status_period_s: float) -> None:
        common = ["sim", "--scenario", SCENARIO, "--mavlink-port", str(self.mav_port), "--mavlink-bind", "127.0.0.1:0",
                  "--status-period", str(status_period_s)]
        if mocap == "zenoh":
            self.sim = Proc(*common, "--mocap", "zenoh", "--listen", f"tcp/127.0.0.1:{self.zenoh_port}",
                            "--prefix", self.prefix, ready="running")
            self.procs.append(self.sim)
            self.sim.wait_ready()
            self.bridge = None
        else:
            qtm_port = free_local_port()
            self.sim = Proc(*common, "--mocap", "qtm", "--qtm-port", str(qtm_port), ready="running")
            self.procs.append(self.sim)
            self.sim.wait_ready()
            self.bridge = Proc("bridge", "--qtm", f"127.0.0.1:{qtm_port}", "--body", "vehicle=vehicle",
                               "--body", "load=load", "--listen", f"tcp/127.0.0.1:{self.zenoh_port}",
                               "--prefix", self.prefix, "--status-period", "0.5", ready="[bridge] streaming")
            self.procs.append(self.bridge)
            self.bridge.wait_ready()    # its first status line with frames streaming

    def stop(self):
        for p in reversed(self.procs):
            p.stop()


@pytest.fixture
def bench_zenoh():
    b = Bench("zenoh")
    try:
        yield b
    finally:
        b.stop()


@pytest.fixture
def bench_status():
    """The bench with the vehicle's status line every 0.2 s (its mode, as the vehicle has it)."""
    b = Bench("zenoh", status_period_s=0.2)
    try:
        yield b
    finally:
        b.stop()


@pytest.fixture
def bench_bridge():
    b = Bench("qtm")
    try:
        yield b
    finally:
        b.stop()


def fly(bench: Bench, log_path: Path, during=None, on_status=None, **runtime_kw):
    """Prepare and fly the scenario's mission; ``during(app)`` runs as a task while flying.
    The recorder writes the real MCAP log to ``log_path`` (closed before this returns)."""
    sc = load_scenario(SCENARIO)
    runtime_kw.setdefault("max_flight_s", 90.0)
    config = flight_config_for(sc)
    # The bench shares 2 cores with other jobs: a frame can arrive 0.1-0.2 s late when the
    # machine is busy (the simulator's mocap thread misses its time). Pose timeouts of 0.3 s
    # keep a nominal flight from ending in a pose-lost failsafe there; what is checked is
    # unchanged. (When the machine is swamped the simulator process itself stalls for ~0.5 s:
    # its frames then arrive with consecutive numbers but 0.5 s late; no flight survives that.)
    config = replace(config, estimator=replace(config.estimator, vehicle_timeout_s=0.3, load_timeout_s=0.35))
    runtime = RuntimeConfig(**runtime_kw)
    rec = ListRecorder(FlightRecorder(log_path, flight_metadata(config, sc.mission, runtime=runtime)))
    rec.bench_lines = lambda: [ln for p in bench.procs for ln in p.lines[-4:]]

    async def main():
        app = FlightApp(sc.mission, config, mavlink_url=f"udpin://127.0.0.1:{bench.mav_port}",
                        zenoh=ZenohSettings(connect=(f"tcp/127.0.0.1:{bench.zenoh_port}",)), prefix=bench.prefix,
                        recorder=rec, runtime=runtime, on_status=on_status)
        async with app:
            report = await app.prepare()
            assert report.ok, report.table()
            t = asyncio.create_task(during(app)) if during is not None else None
            out = await app.fly()
            if t is not None:
                t.cancel()
            return app, report, out

    try:
        app, report, out = asyncio.run(main())
    finally:
        rec.log.close()
    return app, report, out, rec


def logged_events(path: Path, kind: str, needle: str) -> list[dict]:
    """Events of the MCAP log as read back: ``kind`` with ``needle`` in the text."""
    return [e for e in read_log(path).events if e["kind"] == kind and needle in e["text"]]


def phase_of(app) -> Phase | None:
    lp = app.loop
    cmd = lp.flight_loop.last_command if lp is not None else None
    return cmd.phase if cmd is not None else None


async def wait_phase(app, phase: Phase, timeout_s: float = 60.0) -> None:
    t_end = time.monotonic() + timeout_s
    while phase_of(app) != phase:
        assert time.monotonic() < t_end, f"phase {phase.value} not reached (now {phase_of(app)})"
        await asyncio.sleep(0.02)


# ---------------------------------------------------------------------------- nominal
def test_liftoff_mission_flies_floor_to_floor(bench_zenoh, tmp_path):
    lines = []
    app, report, out, rec = fly(bench_zenoh, tmp_path / "flight.mcap", on_status=lines.append)
    names = [r[0] for r in report.rows]
    for item in ("link", "mocap", "mocap vehicle", "mocap load", "armable", "COM_OF_LOSS_T", "COM_OBL_RC_ACT", "mission"):
        assert item in names, report.table()
    assert out.exit_code == 0 and out.completed, f"{out.reason}\n{rec.dump()}"
    assert out.final_phase == "done"
    # the documented sequence: armed, OFFBOARD, every nominal phase, disarmed, in this order
    # (OFFBOARD first, disarmed, after the setpoint stream: the pre-flight streams idle
    # setpoints and puts PX4 in OFFBOARD, so its arming checks are OFFBOARD's; the ARM held
    # back until the vehicle reports OFFBOARD)
    # in time order: the link records its actions as they go out, the flight loop its phase
    # change after the step that made it (a disarm action can be recorded before the phase
    # "done" that asked for it, with the later time)
    order = sorted((e for e in rec.events if e[1] in ("action", "phase", "armed", "offboard", "mode")),
                   key=lambda e: e[0])
    texts = [e[2] for e in order]

    def idx(needle):
        return next(i for i, t in enumerate(texts) if needle in t)

    assert idx("idle setpoint stream started") < idx("OFFBOARD before arming") < idx("autopilot in offboard"), texts
    seq = [idx("autopilot in offboard"), idx("armed ("), idx("takeoff:"), idx("liftoff:"), idx("track:"), idx("setdown:"),
           idx("land:"), idx("done:"), idx("disarmed")]
    assert seq == sorted(seq), texts
    f = out.figures
    # every tick handed its setpoint to the link: each one was sent or superseded by a newer
    # one before the sender got to it (never queued), and the send rate follows the loop rate
    assert f["ticks"] > 0 and f["ticks"] - 2 <= f["setpoints_sent"] + f["superseded"] <= f["ticks"], f
    # at the loop's rate at least; with the tick on the frame at most a deadline tick and a
    # frame tick per frame (250 Hz + 200 Hz)
    assert 0.8 * 250.0 <= f["setpoint_rate_hz"] <= 1.05 * (250.0 + 200.0), f
    assert f["tick_on_frame"] and f["frame_ticks"] >= 0.5 * f["mocap_accepted"], f
    # vision forwarded at >= 50 Hz over the flight
    assert f["vision_sent"] >= 0.8 * 50.0 * f["run_s"], f
    # the loop saw every accepted frame once
    assert rec.frames <= f["mocap_accepted"] and rec.frames >= 0.95 * f["mocap_accepted"], (rec.frames, f)
    assert any(k == "mocap_clock" for _, k, _ in rec.telemetry_rows)
    assert any(k == "loop" for _, k, _ in rec.telemetry_rows)
    # the live status line: about status_hz (5 Hz) over the flight, and while tracking it shows
    # the mocap (200 Hz) and setpoint (250 Hz) rates and a fresh mocap frame
    assert len(lines) >= 0.8 * 5.0 * f["run_s"]
    track = [ln for ln in lines if ln.phase == "track"]
    assert track
    assert sorted(ln.mocap_rate_hz for ln in track)[len(track) // 2] == pytest.approx(200.0, rel=0.15)
    assert 0.85 * 250.0 <= sorted(ln.setpoint_rate_hz for ln in track)[len(track) // 2] <= 1.15 * (250.0 + 200.0)
    assert sorted(ln.mocap_age_ms for ln in track)[len(track) // 2] < 50.0
    assert all("armed OFFBOARD" in ln.link for ln in track)
    assert all(ln.load_err_m < 0.2 and ln.tension_n > 0.0 for ln in track)
    log = read_log(tmp_path / "flight.mcap")
    assert [e["text"] for e in log.events if e["kind"] == "phase"][-1].startswith("done:")
    print("figures:", {k: (round(v, 3) if isinstance(v, float) else v) for k, v in f.items()})


# ---------------------------------------------------------------------------- supervision
def test_loop_stall_makes_the_supervisor_land(bench_zenoh, tmp_path):
    stall = {"t_ns": None}
    app_ref = {}

    def hook(now_ns):
        app = app_ref.get("app")
        if stall["t_ns"] is None and app is not None and phase_of(app) == Phase.SETTLE:
            stall["t_ns"] = time.monotonic_ns()
            time.sleep(1.5)  # the app's own loop stalls; MAVSDK keeps re-sending the setpoint

    async def during(app):
        app_ref["app"] = app

    app, report, out, rec = fly(bench_zenoh, tmp_path / "f.mcap", during=during, tick_hook=hook, stall_s=0.25)
    assert stall["t_ns"] is not None, rec.dump()
    assert out.exit_code == 1 and not out.completed
    assert "control loop stalled" in out.reason, out.reason
    sup = rec.find("supervisor", "control loop stalled")
    assert sup, rec.dump()
    # detected within the stall time plus a few supervisor periods (loaded machine: 0.3 s); the
    # supervisor counts from the stalled tick's start, a little before the hook that stalls it
    assert 0.245 <= (sup[0][0] - stall["t_ns"]) * 1e-9 <= 0.25 + 0.3, (sup[0][0] - stall["t_ns"]) * 1e-9
    assert rec.find("action", "LAND (supervisor: control loop stalled"), rec.dump()
    assert rec.find("mode", "-> LAND"), rec.dump()
    assert rec.find("armed", "disarmed"), rec.dump()
    assert app.link.status().landed
    assert logged_events(tmp_path / "f.mcap", "supervisor", "control loop stalled")


@pytest.mark.extended  # the campaign's bridge_killed
def test_mocap_loss_lands(bench_bridge, tmp_path):
    killed = {"t_ns": None}

    async def during(app):
        await wait_phase(app, Phase.SETTLE)
        killed["t_ns"] = time.monotonic_ns()
        bench_bridge.bridge.proc.kill()  # the bridge dies: no more mocap

    app, report, out, rec = fly(bench_bridge, tmp_path / "f.mcap", during=during)
    assert killed["t_ns"] is not None
    assert out.exit_code == 1, out.reason
    # the supervisor's mocap loss (no frame for 0.5 s) and the flight computer's pose-lost
    # failsafe (the vehicle pose flown on the model for its 0.5 s ride-through, plus the
    # stream's delay) come together: whichever is first names the failsafe land
    assert rec.find("phase", "failsafe_land: vehicle pose lost") \
        or rec.find("phase", "failsafe_land: supervisor: mocap lost"), rec.dump()
    assert rec.find("action", "LAND ("), rec.dump()
    assert rec.find("supervisor", "mocap lost"), rec.dump()
    assert rec.find("mode", "-> LAND"), rec.dump()
    assert rec.find("armed", "disarmed"), rec.dump()
    assert logged_events(tmp_path / "f.mcap", "phase", "failsafe_land: vehicle pose lost") \
        or logged_events(tmp_path / "f.mcap", "phase", "failsafe_land: supervisor: mocap lost")


def test_ctrl_c_once_sets_down_and_lands_twice_lands_at_once(bench_zenoh, tmp_path):
    async def during(app):
        await wait_phase(app, Phase.SETTLE)
        app.interrupt()
        await asyncio.sleep(1.0)
        app.interrupt()

    app, report, out, rec = fly(bench_zenoh, tmp_path / "f.mcap", during=during)
    assert out.exit_code == 1
    assert rec.find("supervisor", "operator interrupt: controlled set-down"), rec.dump()
    assert rec.find("phase", "failsafe_land: operator abort"), rec.dump()
    assert rec.find("action", "LAND (supervisor: operator interrupt (second)"), rec.dump()
    assert rec.find("mode", "-> LAND"), rec.dump()
    assert rec.find("armed", "disarmed"), rec.dump()


def test_kill_needs_the_confirmation_code(bench_zenoh, tmp_path):
    res = {}

    async def during(app):
        await wait_phase(app, Phase.LIFTOFF)
        code = app.request_kill()
        res["wrong"] = app.confirm_kill("not-" + code)
        res["right"] = app.confirm_kill(code)

    app, report, out, rec = fly(bench_zenoh, tmp_path / "f.mcap", during=during)
    assert res == {"wrong": False, "right": True}
    assert rec.find("supervisor", "NOT confirmed"), rec.dump()
    assert rec.find("action", "KILL"), rec.dump()
    assert out.exit_code == 1
    assert rec.find("armed", "disarmed"), rec.dump()


@pytest.mark.extended  # the campaign's mavlink_cut
def test_offboard_link_loss_leaves_it_to_the_vehicles_failsafe(bench_status, tmp_path):
    cut = {}

    async def during(app):
        await wait_phase(app, Phase.SETTLE)
        link = app.link
        cut["lines_before"] = len(bench_status.sim.lines)
        # the MAVLink link goes: no setpoint, no heartbeat either way
        await link.mavsdk.remove_connection(link.connection_handle)
        cut["done"] = True

    app, report, out, rec = fly(bench_status, tmp_path / "f.mcap", during=during)
    assert cut.get("done"), rec.dump()
    time.sleep(0.5)
    modes = [ln for ln in bench_status.sim.lines[cut["lines_before"]:] if ln.startswith("t=")]
    # what the vehicle did on its own (COM_OF_LOSS_T 0.5 s, set by the app -> COM_OBL_RC_ACT Land): Offboard ->
    # Land while armed, then disarmed by landing, all while the app could not reach it
    land = next((i for i, ln in enumerate(modes) if "ARMED" in ln and "Land" in ln), None)
    assert land is not None, modes[-10:]
    assert any("disarmed" in ln for ln in modes[land:]), modes[-10:]
    assert out.exit_code == 1 and not out.completed
    assert "autopilot link lost" in out.reason, out.reason
    assert rec.find("supervisor", "autopilot heartbeat lost"), rec.dump()
    assert logged_events(tmp_path / "f.mcap", "supervisor", "autopilot heartbeat lost")
