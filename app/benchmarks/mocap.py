"""``slung benchmark mocap``: added latency and delivery of QTM server -> qtm-rt -> bridge -> zenoh.

Set-up, as a user runs it: the bench QTM server (:mod:`sim.bench.qtm`) and a zenoh
subscriber (:mod:`mocap_bridge.subscriber`) in this process, the bridge as its own process
(``python -m app.cli bridge``), all on loopback. A generator thread submits frames at the
capture rate on :class:`~app.plumbing.deadline.DeadlineSchedule` (a generator overrun is a
tick the schedule books as missed; two bodies: a 6D vehicle and a 3D-marker load).

Latency is measured on one clock (``time.perf_counter_ns`` of this process): from the moment
the server has written frame N to the bridge's socket to the moment the subscriber's reader
thread got frame N from zenoh. It is the latency the bridge chain *adds* on top of QTM's own
(capture to send). Delivered share = frames received / frames sent in the measured window.
"""

from __future__ import annotations

import argparse
import math
import os
import socket
import subprocess
import sys
import time

import numpy as np

from app.plumbing.deadline import DeadlineSchedule
from app.plumbing.measurement import start as start_measurement
from app.plumbing.measurement import write_measurement
from app.plumbing.net import free_local_port
from app.plumbing.stats import percentiles


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    return free_local_port(socket.SOCK_STREAM)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--rate", type=float, default=300.0, help="capture rate [Hz] (default %(default)s)")
    parser.add_argument("--duration", type=float, default=30.0, help="measured window [s] (default %(default)s)")
    parser.add_argument("--warmup", type=float, default=1.0, help="frames streamed before measuring [s]")
    parser.add_argument("--json", metavar="FILE", help="write the figures as JSON")


def run(args: argparse.Namespace) -> int:
    started = start_measurement()
    from mocap_bridge import keys, zenoh_config
    from mocap_bridge.subscriber import MocapSubscriber
    from sim.bench.qtm.server import QtmServer

    if not (args.rate > 0 and args.duration > 0 and args.warmup >= 0):
        print("slung benchmark mocap: error: --rate and --duration must be > 0, --warmup >= 0", file=sys.stderr)
        return 2
    n_total = int(round((args.warmup + args.duration) * args.rate))
    n_warm = int(round(args.warmup * args.rate))
    sent_ns = np.zeros(n_total, dtype=np.int64)
    recv_ns = np.zeros(n_total, dtype=np.int64)

    def on_sent(fn: int) -> None:
        if fn < n_total:
            sent_ns[fn] = time.perf_counter_ns()

    def on_frame(frame, t_ns: int) -> None:
        fn = frame.frame_number
        if fn < n_total and recv_ns[fn] == 0:
            recv_ns[fn] = t_ns

    srv = QtmServer(["quad"], ["load"], port=0, capture_rate_hz=args.rate, on_sent=on_sent).start_in_thread()
    zport = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{zport}"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    bridge = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "bridge", "--qtm", f"127.0.0.1:{srv.port}", "--body", "vehicle=quad",
         "--body", "load=load", "--listen", endpoint, "--quiet", "--prefix", "bench"],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    session = sub = None
    overruns = 0
    try:
        session = zenoh_config.open_session(zenoh_config.ZenohSettings(connect=(endpoint,)))
        sub = MocapSubscriber(session, keys.frame_key("bench"), ring_capacity=4096, on_frame=on_frame)
        # Wait for the whole chain (bridge connected to QTM, zenoh sessions linked) with
        # frames that are not counted (numbers above n_total).
        probe = 1 << 30
        deadline = time.monotonic() + 20.0
        while sub.latest is None:
            if bridge.poll() is not None or time.monotonic() > deadline:
                err = bridge.stderr.read() if bridge.poll() is not None else ""
                print(f"slung benchmark mocap: error: the chain did not deliver a frame (bridge rc={bridge.poll()})\n{err}",
                      file=sys.stderr)
                return 1
            srv.submit_frame(frame_number=probe, capture_time_us=0, body_pos_world_m=[[0, 0, 1]],
                             body_quat_wxyz=[[1, 0, 0, 0]], marker_pos_world_m=[[0, 0, 0.5]])
            probe += 1
            time.sleep(0.02)
        time.sleep(0.2)

        period_ns = int(round(1e9 / args.rate))
        schedule = DeadlineSchedule(period_ns)
        for _ in range(n_total):
            k = schedule.wait()
            th = 2 * math.pi * 0.5 * k / args.rate
            srv.submit_frame(
                frame_number=k, capture_time_us=k * period_ns // 1000,
                body_pos_world_m=[[math.cos(th), math.sin(th), 1.5]],
                body_quat_wxyz=[[math.cos(th / 2), 0.0, 0.0, math.sin(th / 2)]],
                marker_pos_world_m=[[math.cos(th), math.sin(th), 1.0]])
            schedule.done()
        overruns = schedule.stats.misses
        time.sleep(0.5)  # let the last frames arrive
    finally:
        if sub is not None:
            sub.close()
        if session is not None:
            session.close()
        if bridge.poll() is None:
            bridge.terminate()
            try:
                bridge.wait(5)
            except subprocess.TimeoutExpired:
                bridge.kill()
                bridge.wait()
        srv.stop_thread()

    win = slice(n_warm, n_total)
    s, r = sent_ns[win], recv_ns[win]
    sent_mask = s > 0
    got_mask = sent_mask & (r > 0)
    lat_ms = (r[got_mask] - s[got_mask]) / 1e6
    n_sent, n_got = int(sent_mask.sum()), int(got_mask.sum())
    pct = percentiles(lat_ms, (50, 99, 99.9)) if n_got else {"p50": math.nan, "p99": math.nan, "p99.9": math.nan}
    summary = {
        "rate_hz": args.rate, "duration_s": args.duration, "frames_sent": n_sent, "frames_received": n_got,
        "delivered_fraction": n_got / n_sent if n_sent else math.nan,
        "latency_median_ms": pct["p50"], "latency_p99_ms": pct["p99"], "latency_p999_ms": pct["p99.9"],
        "latency_max_ms": float(lat_ms.max()) if n_got else math.nan,
        "generator_overruns": overruns, "server_dropped_slow_client": srv.stats.frames_dropped_slow_client,
        "setup": "server+subscriber in this process, bridge as a separate process, loopback TCP",
        "target": {"latency_p99_ms": 2.0, "delivered_fraction": 0.999},
    }
    print(f"mocap chain at {args.rate:g} Hz for {args.duration:g} s ({summary['setup']}):")
    print(f"  delivered          {n_got}/{n_sent} = {100 * summary['delivered_fraction']:.3f} %  (target >= 99.9 %)")
    print(f"  added latency      median {pct['p50']:.3f} ms  p99 {pct['p99']:.3f} ms  p99.9 {pct['p99.9']:.3f} ms  "
          f"max {summary['latency_max_ms']:.3f} ms  (target p99 <= 2 ms)")
    print(f"  generator overruns {overruns}; frames the server dropped for a slow client: "
          f"{summary['server_dropped_slow_client']}")
    write_measurement(args.json, summary, "benchmark mocap", started)
    return 0
