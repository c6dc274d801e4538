"""``slung benchmark loop``: the real MAVSDK streams body-rate setpoints into ``slung sim``.

The benchmark starts ``slung sim`` as a separate process (``--mocap none``, free ports),
connects the real MAVSDK to it, forwards a vision estimate at 30 Hz (so the vehicle arms,
as with mocap), arms, starts OFFBOARD and streams ``set_attitude_rate`` at ``--rate`` Hz
from its own thread on a monotonic deadline schedule, for ``--duration`` seconds. Then it
stops the sim (SIGINT), which writes its figures: receive times of every SET_ATTITUDE_TARGET
(CLOCK_MONOTONIC, shared by the processes) and its deadline misses.

Printed and written (``--json FILE``), measured on the vehicle side over the streaming window:

* ``setpoint_rate_hz``: (received - 1) / span of receive times (target 250 +/- 2);
* ``jitter_p99_ms``: 99th percentile of |receive period - mean period| (target <= 2 ms);
* ``deadline_miss_pct``: the sim's physics ticks that missed their deadline (target <= 0.1 %).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from app.plumbing.measurement import start as start_measurement
from app.plumbing.measurement import write_measurement

from app.plumbing.net import free_local_port

TARGETS = {"setpoint_rate_hz": (248.0, 252.0), "jitter_p99_ms": (0.0, 2.0), "deadline_miss_pct": (0.0, 0.1)}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--rate", type=float, default=250.0, help="setpoint rate [Hz] (default 250)")
    parser.add_argument("--duration", type=float, default=10.0, help="streaming time [s] (default 10)")
    parser.add_argument("--json", metavar="FILE", help="write the figures as JSON")
    parser.add_argument("--sim-arg", action="append", default=[], metavar="ARG",
                        help="extra argument passed to `slung sim` (repeatable), e.g. --sim-arg=--tick-hz=500")


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that was free a moment ago."""
    return free_local_port(socket.SOCK_DGRAM)


def start_sim(port: int, stats_path: str, extra: list[str], timeout_s: float = 60.0) -> tuple[subprocess.Popen, list[str]]:
    """Start ``slung sim`` sending to ``port``; return once it prints that it runs."""
    cmd = [sys.executable, "-m", "app.cli", "sim", "--mocap", "none", "--mavlink-port", str(port),
           "--mavlink-bind", "127.0.0.1:0", "--stats-json", stats_path, "--stats-setpoint-times",
           "--px4-param", "COM_DISARM_PRFLT=-1", *extra]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1,
                            cwd=str(Path(__file__).resolve().parents[2]))
    lines: list[str] = []
    deadline = time.monotonic() + timeout_s
    ready = threading.Event()

    def reader():
        for line in proc.stdout:
            lines.append(line.rstrip())
            if "running" in line:
                ready.set()
        ready.set()

    threading.Thread(target=reader, daemon=True).start()
    while not ready.wait(0.1):
        if time.monotonic() > deadline:
            proc.kill()
            raise RuntimeError("slung sim did not start in time:\n" + "\n".join(lines))
    if proc.poll() is not None:
        raise RuntimeError(f"slung sim exited with {proc.returncode}:\n" + "\n".join(lines))
    return proc, lines


def stop_sim(proc: subprocess.Popen, timeout_s: float = 10.0) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5.0)
    return proc.returncode


def _stream(offboard_sync, rate_hz: float, duration_s: float, sent_ns: list[int], errors: list[str]) -> None:
    """Send set_attitude_rate on a deadline schedule (own thread, off the asyncio loop)."""
    from mavsdk.plugins.offboard import AttitudeRate

    from app.plumbing.deadline import DeadlineSchedule

    sch = DeadlineSchedule(int(round(1e9 / rate_hz)))
    n = int(round(rate_hz * duration_s))
    for _ in range(n):
        sch.wait()
        # Stamped before the call: the vehicle may receive it before the call returns.
        sent_ns.append(time.monotonic_ns())
        try:
            offboard_sync.set_attitude_rate(AttitudeRate(0.0, 0.0, 0.0, 0.0))
        except Exception as exc:  # noqa: BLE001 - recorded and go on: the figures show the gap
            errors.append(repr(exc))
        sch.done()


async def _session(port: int, rate_hz: float, duration_s: float) -> dict:
    from mavsdk import ComponentType
    from mavsdk.asyncio import Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.mocap import MocapAsync
    from mavsdk.asyncio.plugins.offboard import OffboardAsync
    from mavsdk.plugins.mocap import AngleBody, Covariance, PositionBody, VisionPositionEstimate
    from mavsdk.plugins.offboard import AttitudeRate

    from mavsdk import LogLevel, log_subscribe

    # MAVSDK's own debug/info lines (system discovered, mode changes...) would bury the figures:
    # show its warnings and errors only.
    log_subscribe(lambda level, msg, file, line: level < LogLevel.WARN)
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    out: dict = {"notes": []}
    async with Mavsdk(cfg) as ms:
        await ms.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await ms.first_autopilot(timeout_s=15.0)
        if system is None:
            raise RuntimeError("no autopilot seen within 15 s")
        action, offboard, mocap = ActionAsync(system), OffboardAsync(system), MocapAsync(system)
        stop_vision = asyncio.Event()

        async def vision():
            # what the app sends: VISION_POSITION_ESTIMATE, NED (EKF2 takes its heading from it)
            vpe = VisionPositionEstimate(position_body=PositionBody(0.0, 0.0, -0.1), angle_body=AngleBody(0.0, 0.0, 0.0),
                                         pose_covariance=Covariance([math.nan]))
            while not stop_vision.is_set():
                try:
                    await mocap.set_vision_position_estimate(vpe)
                except Exception as exc:  # noqa: BLE001 - noted: the setpoint figures stand without vision
                    out["notes"].append(f"set_vision_position_estimate: {exc}")
                    return
                await asyncio.sleep(1 / 30)

        vtask = asyncio.create_task(vision())
        await asyncio.sleep(0.5)
        await offboard.set_attitude_rate(AttitudeRate(0.0, 0.0, 0.0, 0.0))
        await asyncio.sleep(1.2)  # the vehicle wants a setpoint stream before OFFBOARD
        try:
            await offboard.start()  # disarmed: PX4 arms in OFFBOARD (Hold needs a global position)
            await asyncio.sleep(0.3)
            await action.arm()
            out["offboard"] = True
        except Exception as exc:  # noqa: BLE001 - noted: the setpoints are measured disarmed too
            out["offboard"] = False
            out["notes"].append(f"arm/offboard: {exc} (setpoints are still measured)")
        sent_ns: list[int] = []
        errors: list[str] = []
        loop = asyncio.get_running_loop()
        await loop.run_in_executor(None, _stream, offboard._plugin, rate_hz, duration_s, sent_ns, errors)
        out["sent_ns"] = sent_ns
        out["send_errors"] = errors[:5]
        out["send_error_count"] = len(errors)
        stop_vision.set()
        await vtask
        try:
            await action.kill()
        except Exception:  # noqa: BLE001 - a benchmark's teardown: the figures are taken already
            pass
    return out


def run(args: argparse.Namespace) -> int:
    started = start_measurement()
    from sim.px4.mavlink_endpoint import setpoint_stream_figures

    if not (math.isfinite(args.rate) and 1.0 <= args.rate <= 2000.0):
        print(f"slung benchmark loop: --rate {args.rate} outside [1, 2000] Hz", file=sys.stderr)
        return 2
    if not (math.isfinite(args.duration) and args.duration >= 1.0):
        print(f"slung benchmark loop: --duration {args.duration} must be >= 1 s", file=sys.stderr)
        return 2
    port = free_udp_port()
    with tempfile.TemporaryDirectory() as tmp:
        stats_path = os.path.join(tmp, "sim_stats.json")
        proc, lines = start_sim(port, stats_path, args.sim_arg)
        try:
            session = asyncio.run(_session(port, args.rate, args.duration))
        finally:
            rc = stop_sim(proc)
        if not os.path.exists(stats_path):
            print(f"slung benchmark loop: the sim wrote no stats (exit {rc}):\n" + "\n".join(lines), file=sys.stderr)
            return 1
        stats = json.loads(Path(stats_path).read_text())
    sent = np.asarray(session["sent_ns"], dtype=np.int64)
    rx = np.asarray(stats.get("setpoint_rx_ns", []), dtype=np.int64)
    # The streaming window: from the first to the last send (+ 20 ms for the last one in flight).
    # MAVSDK's own 20 Hz re-sends before and after the stream fall outside it.
    win = rx[(rx >= sent[0]) & (rx <= sent[-1] + 20_000_000)] if sent.size else rx[:0]
    vfig = setpoint_stream_figures(win)
    sfig = setpoint_stream_figures(sent)
    ph = stats["physics"]
    fig = {
        "setpoint_rate_hz": vfig["setpoint_rate_hz"],
        "jitter_p99_ms": vfig["jitter_p99_ms"],
        "deadline_miss_pct": ph["deadline_miss_pct"],
        "setpoints_sent": int(sent.size),
        "setpoints_received_in_window": vfig["count"],
        "setpoint_period_max_ms": vfig["period_max_ms"],
        "sender_rate_hz": sfig["setpoint_rate_hz"],
        "sender_jitter_p99_ms": sfig["jitter_p99_ms"],
        "sim_ticks": ph["ticks"],
        "sim_deadline_misses": ph["deadline_misses"],
        "sim_wake_late_p99_ms": ph.get("wake_late_p99_ms"),
        "sim_tick_hz": 1000.0 / ph["period_ms"] if ph.get("period_ms") else None,
        "offboard_engaged": session.get("offboard"),
        "send_errors": session["send_error_count"],
        "rate_requested_hz": args.rate,
        "duration_s": args.duration,
        "cpu_count": os.cpu_count(),
        "load_avg_1min": os.getloadavg()[0],
        "notes": session["notes"],
    }
    print(f"slung benchmark loop: MAVSDK set_attitude_rate at {args.rate:g} Hz for {args.duration:g} s into `slung sim`")
    for k, (lo, hi) in TARGETS.items():
        v = fig[k]
        ok = v is not None and lo <= v <= hi
        print(f"  {k:20s} {v:10.3f}   target [{lo:g}, {hi:g}]  {'ok' if ok else 'MISSED'}")
    print(f"  sent {fig['setpoints_sent']}, received in window {fig['setpoints_received_in_window']}, "
          f"max period {fig['setpoint_period_max_ms']:.2f} ms; sender {fig['sender_rate_hz']:.2f} Hz, "
          f"sender jitter p99 {fig['sender_jitter_p99_ms']:.3f} ms")
    print(f"  sim ticks {fig['sim_ticks']} ({fig['sim_tick_hz']:.0f} Hz), misses {fig['sim_deadline_misses']}, "
          f"wake-up late p99 {fig['sim_wake_late_p99_ms']:.3f} ms; offboard engaged: {fig['offboard_engaged']}; "
          f"load average {fig['load_avg_1min']:.2f} on {fig['cpu_count']} CPUs")
    for n in fig["notes"]:
        print(f"  note: {n}")
    write_measurement(args.json, fig, "benchmark loop", started)
    return 0
