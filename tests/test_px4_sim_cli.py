"""``slung sim`` as a process (start, listen lines, clean stop on SIGINT/SIGTERM, stats, bad
input), its mocap paths with the real consumers (qtm-rt client; a zenoh subscriber decoding
with the bridge's codec), and the deadline schedule's contract on an injected clock."""

from __future__ import annotations

from itertools import pairwise
import asyncio
import json
import math
import os
import re
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import CliProcess, wait_until

from app.plumbing.net import free_local_port

from app.plumbing.deadline import DeadlineSchedule

REPO = Path(__file__).resolve().parents[1]
pytestmark = [pytest.mark.realtime, pytest.mark.timeout(60)]


class SimProcess(CliProcess):
    """``slung sim ARGS`` as a :class:`helpers.CliProcess` (its own process group, its output
    in a temporary file); :meth:`stop` stops it with a signal and kills the group in any case."""

    def __init__(self, *args: str):
        fd, path = tempfile.mkstemp(prefix="slung-sim-", suffix=".txt")
        os.close(fd)
        self._final: str | None = None
        super().__init__("sim", *args, log_path=Path(path))

    @property
    def lines(self) -> list[str]:
        return (self.text() if self._final is None else self._final).splitlines()

    def wait_ready(self, timeout_s: float = 30.0) -> None:
        assert self.wait_for(r"running", timeout_s), f"slung sim did not start: {self.lines}"

    def find(self, pattern: str) -> re.Match:
        for line in self.lines:
            m = re.search(pattern, line)
            if m:
                return m
        raise AssertionError(f"{pattern!r} not in {self.lines}")

    def stop(self, sig=signal.SIGINT, timeout_s: float = 10.0) -> int:
        try:
            if self.proc.poll() is None:
                self.proc.send_signal(sig)
                try:
                    self.proc.wait(timeout_s)
                except subprocess.TimeoutExpired:
                    raise AssertionError(f"slung sim ignored {sig!r}: {self.lines}") from None
            return self.proc.returncode
        finally:
            super().stop()
            if self._final is None:
                self._final = self.text()
                self.log_path.unlink(missing_ok=True)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_sim_prints_addresses_stops_cleanly_and_writes_stats(tmp_path, sig):
    port = free_local_port(socket.SOCK_DGRAM)
    stats = tmp_path / "stats.json"
    p = SimProcess("--mocap", "none", "--mavlink-port", str(port), "--mavlink-bind", "127.0.0.1:0",
                   "--stats-json", str(stats))
    try:
        p.wait_ready()
        m = p.find(r"MAVLink udp 127\.0\.0\.1:(\d+) -> 127\.0\.0\.1:(\d+)")
        assert int(m.group(2)) == port
        # It really sends HEARTBEATs to the offboard port, from the port it printed.
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", port))
        s.settimeout(3.0)
        data, addr = s.recvfrom(2048)
        s.close()
        assert addr[1] == int(m.group(1))
        assert data[0] == 0xFD  # MAVLink 2
        time.sleep(0.5)
    finally:
        rc = p.stop(sig)
    assert rc == 0, p.lines
    fig = json.loads(stats.read_text())
    assert fig["physics"]["ticks"] > 100
    assert fig["physics"]["period_ms"] == pytest.approx(4.0)
    assert fig["sim_time_s"] > 0.4
    assert any("stopped at t" in line for line in p.lines)


def test_sim_speed_scales_simulated_time_and_duration_stops_it(tmp_path):
    stats = tmp_path / "stats.json"
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "app.cli", "sim", "--mocap", "none", "--speed", "2", "--duration", "1.5",
                        "--mavlink-port", str(free_local_port(socket.SOCK_DGRAM)), "--mavlink-bind", "127.0.0.1:0", "--stats-json", str(stats)],
                       cwd=str(REPO), capture_output=True, text=True, timeout=30)
    assert r.returncode == 0, r.stdout + r.stderr
    assert time.monotonic() - t0 < 20.0
    fig = json.loads(stats.read_text())
    # Speed 2: each 4 ms tick of simulated time is scheduled every 2 ms of wall time.
    assert fig["physics"]["period_ms"] == pytest.approx(2.0)
    assert fig["sim_time_s"] == pytest.approx(fig["physics"]["ticks"] * 0.004, abs=1e-6)
    # 1.5 wall seconds at speed 2 is 3 s of simulated time; a busy machine may only lose ticks
    # (counted as misses, and as skipped_ticks at a re-anchoring), never add them.
    assert 1.5 < fig["sim_time_s"] <= 3.0 + 0.02
    assert fig["physics"]["ticks"] + fig["physics"]["skipped_ticks"] <= 751


def test_physics_thread_duration_ends_it_by_itself_without_extra_ticks():
    """The --duration end is the physics thread's own: no tick due after its start plus the
    duration runs, however late the caller looks; a stall there (a busy tick) loses ticks."""
    from sim.bench.realtime import PhysicsThread

    ticks = []

    def tick(dt):
        ticks.append(time.monotonic_ns())
        if len(ticks) == 20:
            time.sleep(0.03)  # a 30 ms stall: its ticks are lost, not added at the end

    ph = PhysicsThread(tick, 0.004, speed=2.0, duration_s=0.3).start()
    wait_until(lambda: not (ph.alive), 10.0, 0.01)
    assert not ph.alive and ph.ended and ph.error is None
    t0 = ph.schedule.t0_ns
    # 0.3 s at 2 ms a tick: at most 150 ticks, every one started before the end
    assert 100 <= len(ticks) <= 150 and ticks[-1] - t0 < 0.3e9 + 5e6
    assert ph.schedule.stats.misses > 0  # the stall was booked
    # 15 periods behind re-anchors the schedule, which books the periods it skipped as ticks;
    # the figures count the ticks run (each advanced the simulated clock) and those skipped apart
    fig = ph.figures()
    assert fig["ticks"] == len(ticks) == ph.counts()["ticks"]
    assert fig["resyncs"] >= 1 and fig["skipped_ticks"] >= 10
    assert fig["ticks"] + fig["skipped_ticks"] == ph.schedule.stats.ticks
    with pytest.raises(ValueError, match="duration_s"):
        PhysicsThread(tick, 0.004, duration_s=-1.0)


def test_sim_rejects_bad_options_with_a_reason():
    r = subprocess.run([sys.executable, "-m", "app.cli", "sim", "--param", "load.mass_kg=-1", "--mocap", "none"],
                       cwd=str(REPO), capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and "mass_kg" in r.stderr
    r = subprocess.run([sys.executable, "-m", "app.cli", "sim", "--px4-param", "COM_OF_LOSS_T=-3", "--mocap", "none"],
                       cwd=str(REPO), capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and "COM_OF_LOSS_T" in r.stderr
    r = subprocess.run([sys.executable, "-m", "app.cli", "sim", "--tick-hz", "333", "--mocap", "none"],
                       cwd=str(REPO), capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and "tick" in r.stderr


def test_status_line_and_stats_show_bad_bytes_and_peers(tmp_path):
    """Datagrams into the `slung sim` process: 3 stray bytes (one datagram), then a GCS
    HEARTBEAT. The status line counts them (bad bytes, bad datagrams, one peer) and so does
    --stats-json; the GCS gets telemetry, the stray sender none."""
    import os

    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink.dialects.v20 import common as mavlink

    stats = tmp_path / "stats.json"
    p = SimProcess("--mocap", "none", "--mavlink-port", str(free_local_port(socket.SOCK_DGRAM)), "--mavlink-bind", "127.0.0.1:0",
                   "--status-period", "0.2", "--stats-json", str(stats))
    stray, gcs = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
    try:
        p.wait_ready()
        vehicle = ("127.0.0.1", int(p.find(r"MAVLink udp 127\.0\.0\.1:(\d+)").group(1)))
        stray.bind(("127.0.0.1", 0))
        gcs.bind(("127.0.0.1", 0))
        stray.sendto(b"\xfd\x10\x00", vehicle)
        time.sleep(0.1)
        mav = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
        gcs.sendto(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(mav), vehicle)
        gcs.settimeout(5.0)
        assert gcs.recv(65535)[0] == 0xFD  # telemetry to the peer
        t_end = time.monotonic() + 10.0
        want = "bad 3 B in 1 datagrams, peers 1"
        while not any(want in line for line in p.lines) and time.monotonic() < t_end:
            time.sleep(0.05)
        assert any(want in line for line in p.lines), p.lines[-3:]
        stray.setblocking(False)
        with pytest.raises(BlockingIOError):
            stray.recv(65535)
    finally:
        stray.close()
        gcs.close()
        assert p.stop() == 0, p.lines
    fig = json.loads(stats.read_text())["mavlink"]
    assert fig["bad_bytes"] == 3 and fig["bad_datagrams"] == 1 and fig["peers"] == 1
    assert fig["datagrams"] == fig["messages"] + 1 >= 2


def test_a_port_in_use_is_named_in_the_error(capsys):
    """Two benches on one machine: the error names the socket that could not be opened and
    the option that moves it, not a bare errno."""
    import argparse

    from app.commands import sim as sim_cli

    def run(*argv):
        parser = argparse.ArgumentParser()
        sim_cli.add_arguments(parser)
        return sim_cli.run(parser.parse_args(["--quiet", "--duration", "0.2", *argv]))

    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    udp.bind(("127.0.0.1", 0))
    tcp = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    tcp.bind(("127.0.0.1", 0))
    tcp.listen(1)
    try:
        busy_udp, busy_tcp = udp.getsockname()[1], tcp.getsockname()[1]
        assert run("--mocap", "none", "--mavlink-bind", f"127.0.0.1:{busy_udp}") == 2
        err = capsys.readouterr().err
        assert f"udp 127.0.0.1:{busy_udp}" in err and "--mavlink-bind" in err
        assert run("--mocap", "qtm", "--mavlink-bind", "127.0.0.1:0", "--qtm-port", str(busy_tcp)) == 2
        err = capsys.readouterr().err
        assert f"tcp 127.0.0.1:{busy_tcp}" in err and "--qtm-port" in err
    finally:
        udp.close()
        tcp.close()


def test_status_line_reads_counters_only_and_names_units():
    """The periodic status line must not walk the per-tick lists (up to 1e6 entries after an
    hour; converting them holds the GIL and stalls the physics thread): it must work with
    them gone. It states units and the miss share."""
    import argparse

    from app.commands import sim as sim_cli

    parser = argparse.ArgumentParser()
    sim_cli.add_arguments(parser)
    rt = sim_cli.build(parser.parse_args(["--mocap", "none", "--mavlink-bind", "127.0.0.1:0",
                                          "--mavlink-port", str(free_local_port(socket.SOCK_DGRAM))]), log=lambda *a, **k: None)
    try:
        time.sleep(0.2)
    finally:
        rt.stop()
    sch = rt.physics.schedule
    sch.stats.misses = 3
    sch.late_ns = sch.work_ns = None  # figures() would fail now; the status line must not care
    line = sim_cli._status_line(rt)
    pct = 100.0 * 3 / sch.stats.ticks
    assert f"deadline misses 3 ({pct:.2f} %)" in line
    assert "pos_ned=(" in line and ") m " in line and "cable slack, load on floor" in line and "vision=NO" in line
    ran = rt.physics.ran
    assert rt.physics.counts() == {"ticks": ran, "skipped_ticks": sch.stats.ticks - ran, "deadline_misses": 3,
                                   "deadline_miss_pct": pytest.approx(pct)}


def test_scenario_param_overrides_and_seed_reach_the_simulated_plant(capsys):
    """--scenario sets vehicle/load/disturbance/wind, --param overrides one value, --seed seeds
    the gusts (and the mocap noise); PX4's hover thrust starts at the plant's true one."""
    import argparse

    import numpy as np

    from app.commands import sim as sim_cli
    from sim.physics.packing import pack_params

    parser = argparse.ArgumentParser()
    sim_cli.add_arguments(parser)
    rt = sim_cli.build(parser.parse_args(["--mocap", "none", "--mavlink-bind", "127.0.0.1:0", "--mavlink-port",
                                          str(free_local_port(socket.SOCK_DGRAM)), "--scenario", "gust", "--param", "load.mass_kg=0.2",
                                          "--seed", "5"]), log=lambda *a, **k: None)
    rt.stop()
    sim = rt.vehicle.sim
    p = sim.params
    assert p.load.mass_kg == 0.2
    assert tuple(p.wind.mean_m_s) == (1.0, 0.0, 0.0) and p.wind.gust_sigma_m_s == 0.5
    assert p.disturbance.thrust_bias_n == 0.2
    assert sim.seed == 5
    np.testing.assert_array_equal(sim._prm, pack_params(p, 5))
    assert not np.array_equal(pack_params(p, 5), pack_params(p, 0))  # the seed does reach the gusts
    assert rt.vehicle.params.get("MPC_THR_HOVER") == pytest.approx(p.hover_thrust_norm(with_load=True), abs=1e-3)
    assert sim.state.vehicle_on_ground  # the vehicle starts landed, whatever the scenario's start
    # a scenario that does not exist: exit 2 with its name
    assert sim_cli.run(parser.parse_args(["--quiet", "--mocap", "none", "--mavlink-bind", "127.0.0.1:0",
                                          "--scenario", "no-such-scenario"])) == 2
    assert "no-such-scenario" in capsys.readouterr().err
    # a PX4 parameter the bench does not know, or a value that is not a number: named, no repr quotes
    assert sim_cli.run(parser.parse_args(["--quiet", "--mocap", "none", "--px4-param", "NO_SUCH_P=1"])) == 2
    err = capsys.readouterr().err
    assert "unknown parameter 'NO_SUCH_P'" in err and not err.startswith('slung sim: "')
    assert sim_cli.run(parser.parse_args(["--quiet", "--mocap", "none", "--px4-param", "COM_OF_LOSS_T=abc"])) == 2
    err = capsys.readouterr().err
    assert "COM_OF_LOSS_T" in err and "number" in err


def test_qtm_mocap_path_serves_the_simulated_vehicle_to_qtm_rt():
    import qtm_rt

    p = SimProcess("--mocap", "qtm", "--qtm-port", "0", "--mavlink-port", str(free_local_port(socket.SOCK_DGRAM)), "--mavlink-bind", "127.0.0.1:0",
                   "--start-xy", "1.5,-0.5", "--param", "mocap.pos_noise_m=0", "--qtm-password", "lab42")
    try:
        p.wait_ready()
        qport = int(p.find(r"QTM RT server tcp 127\.0\.0\.1:(\d+)").group(1))

        async def grab():
            conn = await qtm_rt.connect("127.0.0.1", port=qport, version="1.25", timeout=5)
            assert conn is not None
            with pytest.raises(qtm_rt.QRTCommandException, match="password"):
                await conn.take_control("wrong")
            assert await conn.take_control("lab42") == b"You are now master"
            assert await conn.get_state() == qtm_rt.QRTEvent.EventConnected  # live preview
            got = []
            await conn.stream_frames(frames="allframes", components=["6d", "3d"], on_packet=got.append)
            t_end = time.monotonic() + 5.0
            while len(got) < 100 and time.monotonic() < t_end:
                await asyncio.sleep(0.05)
            await conn.stream_frames_stop()
            conn.disconnect()
            return got

        got = asyncio.run(grab())
    finally:
        assert p.stop() == 0, p.lines
    assert len(got) >= 100
    _, bodies = got[-1].get_6d()
    pos_mm = bodies[0][0]
    # The vehicle stands at (1.5, -0.5) world z-up, on 0.1 m legs: QTM reports millimetres.
    assert (pos_mm.x, pos_mm.y, pos_mm.z) == pytest.approx((1500.0, -500.0, 100.0), abs=1.0)
    nums = [pk.framenumber for pk in got]
    assert all(b > a for a, b in pairwise(nums))


def test_qtm_path_serves_a_6d_load_and_scripted_occlusions_as_nan():
    """With mocap.load_is_marker false the load is a second 6D body in QTM's parameters; a
    scripted occlusion of the load reaches the qtm-rt client as NaN, the vehicle stays
    tracked."""
    import argparse
    import math

    from app.commands import sim as sim_cli

    from helpers import qtm_stream

    parser = argparse.ArgumentParser()
    sim_cli.add_arguments(parser)
    rt = sim_cli.build(parser.parse_args([
        "--mocap", "qtm", "--qtm-port", "0", "--mavlink-bind", "127.0.0.1:0", "--mavlink-port", str(free_local_port(socket.SOCK_DGRAM)),
        "--start-xy", "1.5,-0.5", "--param", "mocap.load_is_marker=false",
        "--param", 'mocap.occlusions=[{"role": "load", "t_start_s": 0.0, "t_end_s": 1000.0}]']), log=lambda *a, **k: None)


    try:
        params, got = asyncio.run(qtm_stream(rt.qtm.port, "6dres", timeout_s=5.0))
    finally:
        rt.stop()
    assert params.bodies_6d == ("vehicle", "load") and params.labels_3d == ()
    assert len(got) >= 20
    for pk in got:
        _, bodies = pk.get_6d_residual()
        (vpos, _, vres), (lpos, lrot, lres) = bodies
        assert (vpos.x, vpos.y) == pytest.approx((1500.0, -500.0), abs=5.0) and math.isfinite(vres.residual)
        assert all(math.isnan(c) for c in (lpos.x, lpos.y, lpos.z, *lrot.matrix, lres.residual))


def test_zenoh_mocap_path_publishes_codec_frames():
    import zenoh

    from slung_wire import codec, keys

    zport = free_local_port(socket.SOCK_STREAM)
    p = SimProcess("--mocap", "zenoh", "--listen", f"tcp/127.0.0.1:{zport}", "--prefix", "benchtest",
                   "--mavlink-port", str(free_local_port(socket.SOCK_DGRAM)), "--mavlink-bind", "127.0.0.1:0", "--start-xy=-1,2")
    frames = []
    try:
        p.wait_ready()
        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{zport}"]))
        conf.insert_json5("listen/endpoints", "[]")
        with zenoh.open(conf) as session:
            qos = []

            def on_sample(s):
                qos.append((str(s.encoding), s.congestion_control, s.priority, s.express))
                frames.append(codec.decode_frame(s.payload.to_bytes()))

            sub = session.declare_subscriber(keys.frame_key("benchtest"), on_sample)
            wait_until(lambda: len(frames) >= 50, 8.0, 0.05)
            sub.undeclare()
    finally:
        assert p.stop() == 0, p.lines
    assert len(frames) >= 50, p.lines
    f = frames[-1]
    veh = f.body("vehicle")
    assert veh.tracked and veh.pos_world_m == pytest.approx((-1.0, 2.0, 0.1), abs=0.005)
    assert f.body("load") is not None
    assert all(b.frame_number > a.frame_number for a, b in pairwise(frames))
    # the same real-time QoS and declared encoding as the bridge's frames
    assert qos and all(q == (codec.ENCODING, zenoh.CongestionControl.DROP, zenoh.Priority.REAL_TIME, True) for q in qos)


def test_mocap_pump_sends_each_frame_at_its_available_time_not_at_the_tick():
    """On an injected clock: physics ticks of 4 ms (simulated) feed the pump, frames are due
    every 5 ms with 6.5 ms latency. Each frame must reach the sink at wall0 + (capture +
    latency) / speed (not at the end of the tick that computed it); a tick that ran late
    does not delay later frames; a stall re-anchors the map."""
    import dataclasses as dc

    from sim.bench.mocap_pump import MocapPump
    from sim.physics.mocap_model import MocapModel
    from sim.physics.params import MocapParams, SimParams
    from sim.physics.simulator import InitialCondition, Simulator

    clock = FakeClock()
    sent = []
    speed, tick_s, lat = 2.0, 0.004, 0.0065
    mp = MocapParams(rate_hz=200.0, latency_s=lat, latency_jitter_s=0.0)
    p = dc.replace(SimParams.default(), mocap=mp)
    sim = Simulator(p, InitialCondition.hovering(p))
    now = lambda: clock() * 1e-9

    def wait(timeout_s):
        clock.t += int(round(timeout_s * 1e9))
        return False

    pump = MocapPump(MocapModel(mp), lambda f: sent.append((now(), f)), speed=speed, horizon_s=tick_s,
                     resync_s=3 * tick_s / speed, clock=now, wait=wait)
    wall0 = now()
    pump.feed(sim.state)  # t = 0: anchors the map
    late_k, late_s = 40, 0.004  # one tick 4 ms (wall) late: below the 6 ms resync threshold
    for k in range(1, 101):  # 0.4 s simulated
        sim.step(4)
        clock.t = int(round((wall0 + k * tick_s / speed + (late_s if k == late_k else 0.0)) * 1e9))
        pump.feed(sim.state)
        pump._q.put(None)
        pump._run()  # drain what is queued, sleeping on the fake clock until each is due
    late_feed = wall0 + late_k * tick_s / speed + late_s
    assert len(sent) >= 75 and pump.resyncs == 0
    late = []
    for t_sent, f in sent:
        due = wall0 + (f.capture_time_us * 1e-6 + lat) / speed
        if abs(t_sent - due) > 1e-6:
            late.append(f)
            assert t_sent == pytest.approx(late_feed, abs=1e-6)  # sent as soon as it was in hand
    # only frames due inside the late tick's delay are late; the map was not shifted by it
    assert 1 <= len(late) <= 2
    on_time = [t for t, f in sent if f not in late]
    assert np.allclose(np.diff(on_time[:30]), 0.005 / speed, atol=1e-6)  # QTM's steady period
    # a 100 ms stall: re-anchored
    sim.step(4)
    clock.t += int(0.1e9)
    pump.feed(sim.state)
    assert pump.resyncs == 1


# ---------------------------------------------------------------------------- deadline schedule
class FakeClock:
    """Monotonic ns clock that advances only when slept on or worked on."""

    def __init__(self):
        self.t = 1_000_000_000

    def __call__(self) -> int:
        return self.t

    def sleep(self, s: float) -> None:
        self.t += int(s * 1e9) + 1


def test_deadline_schedule_does_not_drift_and_counts_misses():
    clk = FakeClock()
    sch = DeadlineSchedule(4_000_000, clock=clk, sleep=clk.sleep, spin_ns=0)
    t0 = sch.t0_ns
    work = [1_000_000] * 50 + [4_500_000] + [1_000_000] * 49  # one tick overruns its period
    wakes = []
    for w in work:
        sch.wait()
        wakes.append(clk.t)
        clk.t += w
        sch.done()
    assert sch.stats.ticks == 100
    assert sch.stats.misses == 1 and sch.stats.first_miss_ticks == [50]
    # next += period: tick k wakes at t0 + k * period (or later only right after the overrun).
    for k, t in enumerate(wakes):
        if k != 51:
            assert t - (t0 + k * 4_000_000) in (0, 1), k
    assert wakes[51] - (t0 + 51 * 4_000_000) in (500_000, 500_001)


def test_deadline_schedule_resyncs_after_a_long_stall():
    clk = FakeClock()
    sch = DeadlineSchedule(4_000_000, max_catchup=5, clock=clk, sleep=clk.sleep, spin_ns=0)
    sch.wait()
    clk.t += 100_000_000  # a 100 ms stall (25 periods)
    sch.done()
    assert sch.stats.resyncs == 1
    assert sch.stats.misses >= 24
    assert math.isclose(sch.stats.miss_pct, 100.0 * sch.stats.misses / sch.stats.ticks)
    before = clk.t
    sch.wait()
    assert clk.t == before  # re-anchored: the next tick is due now, no burst of catch-up ticks
    clk.t += 1_000_000
    sch.done()
    sch.wait()
    assert clk.t - before in (4_000_000, 4_000_001)


def test_deadline_schedule_validates_its_period():
    with pytest.raises(ValueError, match="period_ns"):
        DeadlineSchedule(0)
    with pytest.raises(ValueError, match="max_catchup"):
        DeadlineSchedule(1000, max_catchup=0)


def test_benchmark_loop_runs_end_to_end_and_writes_its_figures(tmp_path):
    """The command works (figures are measured by `slung benchmark loop`, not asserted here)."""
    out = tmp_path / "loop.json"
    r = subprocess.run([sys.executable, "-m", "app.cli", "benchmark", "loop", "--duration", "1", "--json", str(out)],
                       cwd=str(REPO), capture_output=True, text=True, timeout=50)
    assert r.returncode == 0, r.stdout + r.stderr
    fig = json.loads(out.read_text())
    for k in ("setpoint_rate_hz", "jitter_p99_ms", "deadline_miss_pct"):
        assert k in r.stdout and fig[k] is not None and math.isfinite(fig[k]), (k, fig)
    assert fig["offboard_engaged"] is True, fig["notes"]
    # Every setpoint sent reached the vehicle (loopback UDP loses none; MAVSDK's own 20 Hz
    # re-send may add one if the sender stalled for 50 ms on a loaded machine).
    assert fig["setpoints_received_in_window"] >= fig["setpoints_sent"] > 200
