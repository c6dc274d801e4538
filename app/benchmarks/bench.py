"""``slung benchmark bench``: the whole bench running (simulator, bridge, app), measured.

Runs the bench mission (:mod:`sim.bench.rig`: ``slung sim --mocap qtm``, ``slung bridge`` and
``slung fly`` as three processes on 127.0.0.1) with the simulator recording the send time and
capture instant of every mocap frame (``--stats-mocap-times``) and the receive time of every
setpoint (``--stats-setpoint-times``), all on CLOCK_MONOTONIC, which the three processes share.
The app's flight log gives each setpoint's send time and the newest mocap frame it used.

Figures (printed; ``--json FILE`` writes them):

* ``mocap_to_setpoint_p50_ms`` / ``_p99_ms``: per mocap frame, from its sending by the
  simulator's QTM server (the capture plus the modelled mocap latency, which is not the
  software's) to the arrival at the simulator of the first setpoint computed with it: QTM
  protocol -> bridge -> zenoh -> app -> the next control tick -> MAVSDK -> MAVLink. Target
  p99 <= 3 ms. ``mocap_to_setpoint_total_p50_ms`` / ``_p99_ms``: the same from the capture
  instant (modelled latency included).
* ``period_jitter_p99_ms``: on a fixed grid (``slung fly --fixed-tick``) the 99th percentile
  of |setpoint send period - 1/rate| on the app's side; with the tick on the frame (the
  default) the 99th percentile of each tick's start behind its due time (the frame's arrival
  or the fixed-rate deadline), the app's own figure (target <= 1 ms either way).
  ``setpoint_gap_p99_ms`` / ``_max_ms``: the gaps between setpoints sent (<= 1/rate plus
  wake-up lateness). ``overruns``: the app's loop ticks that missed their deadline (0).
* ``deadline_miss_pct``: the simulator's physics ticks that missed theirs (<= 0.1 %), over its
  whole run; ``deadline_miss_pct_in_flight`` the same from the app's first setpoint to its
  last (:func:`flight_window_misses`). ``overruns_t_s_late_ms_work_ms``: per overrun (the
  first 100), its time since the app's first tick, how late the tick started, how long it
  worked.
* ``cpu_pct``: CPU share of each process (sim, bridge, app) over the flight [% of one core],
  from its CPU time (``cpu_s``), which the machine's load distorts less than the latencies;
  ``cpu_threads_pct``: the same per thread of each process, by the thread's OS name (physics,
  mavlink-endpoint, mocap-pump, qtm-server; control-loop, flightlog-writ, mavsdk-sender, ...);
  ``load_avg_1min_start`` / ``load_avg_1min`` the load average before and after.

A setpoint is matched to its arrival as the first SET_ATTITUDE_TARGET the simulator received
at or after its send time (MAVSDK's own 20 Hz re-sends of the last setpoint can only make a
match early, never late, so the figures are not inflated by the matching).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from app.plumbing.measurement import start as start_measurement
from app.plumbing.measurement import write_measurement
from app.plumbing.rtsched import rt_throttle, thread_policy
from app.plumbing.stats import percentile

TARGETS = {"mocap_to_setpoint_p99_ms": 3.0, "period_jitter_p99_ms": 1.0, "overruns": 0, "deadline_miss_pct": 0.1}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("mission", nargs="?", default="bench", help="built-in scenario or TOML file (default bench)")
    parser.add_argument("--json", metavar="FILE", help="write the figures as JSON")
    parser.add_argument("--log-dir", default=None, metavar="DIR",
                        help="parent of the run's folder (default: the repository's flight_logs)")
    parser.add_argument("--fly-arg", action="append", default=[], metavar="ARG", help="extra `slung fly` argument")
    parser.add_argument("--sim-arg", action="append", default=[], metavar="ARG", help="extra `slung sim` argument")
    parser.add_argument("--rt-priority", type=int, default=0, metavar="N",
                        help="SCHED_FIFO priority N (1..99) for the mocap -> setpoint path of the three processes "
                             "(`slung bench --rt-priority`; default 0: normal priority); the JSON's `scheduling` "
                             "records what each process got")


class CpuMeter:
    """CPU time of processes, and of each of their threads, sampled while they run (psutil),
    for their share of the window. A thread is named by its OS name (``comm``: the project's
    threads name themselves, :func:`app.plumbing.threadname.name_os_thread`; the main thread
    carries the program's name); threads of one name are summed."""

    def __init__(self):
        import psutil

        self._psutil = psutil
        self.procs: dict[str, object] = {}
        self.first: dict[str, tuple[float, float]] = {}
        self.last: dict[str, tuple[float, float]] = {}
        #: (process, thread id) -> (first sample (t, cpu), last sample (t, cpu))
        self._threads: dict[tuple[str, int], list] = {}
        self._names: dict[tuple[str, int], str] = {}

    def add(self, name: str, pid: int) -> None:
        try:
            self.procs[name] = self._psutil.Process(pid)
        except self._psutil.NoSuchProcess:
            pass

    def sample(self) -> None:
        now = time.monotonic()
        for name, p in self.procs.items():
            try:
                t = p.cpu_times()
                threads = p.threads()
            except (self._psutil.NoSuchProcess, self._psutil.ZombieProcess, self._psutil.AccessDenied):
                continue
            cpu = t.user + t.system
            self.first.setdefault(name, (now, cpu))
            self.last[name] = (now, cpu)
            for th in threads:
                key = (name, th.id)
                c = th.user_time + th.system_time
                rec = self._threads.get(key)
                if rec is None:
                    self._threads[key] = [(now, c), (now, c)]
                    self._names[key] = self._thread_name(p.pid, th.id)
                else:
                    rec[1] = (now, c)
                    if now - rec[0][0] < 2.0:  # a thread names itself when it starts: read again
                        self._names[key] = self._thread_name(p.pid, th.id)

    @staticmethod
    def _thread_name(pid: int, tid: int) -> str:
        try:
            with open(f"/proc/{pid}/task/{tid}/comm") as f:
                return f.read().strip() or str(tid)
        except OSError:
            return str(tid)

    def cpu_s(self) -> dict[str, float]:
        """CPU time [s] each process used between its first and last sample."""
        return {name: self.last[name][1] - self.first[name][1] if name in self.first else math.nan
                for name in self.procs}

    def shares_pct(self) -> dict[str, float]:
        out = {}
        for name in self.procs:
            if name in self.first and self.last[name][0] > self.first[name][0]:
                (t0, c0), (t1, c1) = self.first[name], self.last[name]
                out[name] = 100.0 * (c1 - c0) / (t1 - t0)
            else:
                out[name] = math.nan
        return out

    def thread_shares_pct(self) -> dict[str, dict[str, float]]:
        """Per process, the CPU share of each thread name over the process's window [% of one
        core], largest first (a thread's CPU time from its first to its last sample)."""
        out: dict[str, dict[str, float]] = {}
        for name in self.procs:
            if not (name in self.first and self.last[name][0] > self.first[name][0]):
                continue
            span = self.last[name][0] - self.first[name][0]
            acc: dict[str, float] = {}
            for (proc, tid), ((_, c0), (_, c1)) in self._threads.items():
                if proc == name:
                    n = self._names[(proc, tid)]
                    acc[n] = acc.get(n, 0.0) + 100.0 * (c1 - c0) / span
            out[name] = dict(sorted(acc.items(), key=lambda kv: -kv[1]))
        return out


def latency_figures(sent_ns, frame_numbers, frames_in_tick, rx_ns, tx_frame, tx_sent_ns, tx_capture_ns,
                    app_recv: dict | None = None) -> dict:
    """The mocap -> setpoint figures from the app's setpoints (send time, newest frame used,
    frames consumed by the tick) and the simulator's records (setpoint arrivals; per frame
    sent: number, send time, capture instant), all in CLOCK_MONOTONIC ns. ``app_recv``
    (frame number -> the app's receive time) splits the path into mocap in (sim -> bridge ->
    zenoh -> app), in the app (receipt -> setpoint handed to MAVSDK) and MAVLink out."""
    sent = np.asarray(sent_ns, dtype=np.int64)
    fn = np.asarray(frame_numbers, dtype=float)
    fresh = np.asarray(frames_in_tick, dtype=float) > 0
    rx = np.sort(np.asarray(rx_ns, dtype=np.int64))
    tx_index = {int(f): i for i, f in enumerate(tx_frame)}
    tx_sent = np.asarray(tx_sent_ns, dtype=np.int64)
    tx_cap = np.asarray(tx_capture_ns, dtype=np.int64)
    lat, tot, part_in, part_app, part_out = [], [], [], [], []
    seen: set[int] = set()
    unmatched = 0
    for s, f, new in zip(sent, fn, fresh, strict=False):
        if not new or not math.isfinite(f) or int(f) in seen:
            continue
        seen.add(int(f))
        i = tx_index.get(int(f))
        k = int(np.searchsorted(rx, s, side="left"))
        if i is None or k >= rx.size or rx[k] - s > 50_000_000:
            unmatched += 1
            continue
        lat.append((rx[k] - tx_sent[i]) * 1e-6)
        tot.append((rx[k] - tx_cap[i]) * 1e-6)
        r = app_recv.get(int(f)) if app_recv else None
        if r is not None:
            part_in.append((r - tx_sent[i]) * 1e-6)
            part_app.append((s - r) * 1e-6)
            part_out.append((rx[k] - s) * 1e-6)
    lat_a, tot_a = np.asarray(lat), np.asarray(tot)

    return {"mocap_to_setpoint_p50_ms": percentile(lat_a, 50), "mocap_to_setpoint_p99_ms": percentile(lat_a, 99),
            "mocap_to_setpoint_max_ms": float(lat_a.max()) if lat_a.size else math.nan,
            "mocap_to_setpoint_total_p50_ms": percentile(tot_a, 50), "mocap_to_setpoint_total_p99_ms": percentile(tot_a, 99),
            "frames_matched": int(lat_a.size), "frames_unmatched": unmatched,
            **{f"{name}_{q}_ms": percentile(np.asarray(v), int(q[1:])) for name, v in
               (("mocap_in", part_in), ("in_app", part_app), ("mavlink_out", part_out)) for q in ("p50", "p99")}}


def flight_window_misses(physics: dict, sent_ns) -> dict:
    """The simulator's deadline misses while the app flew (from its first setpoint sent to its
    last), from the physics thread's miss times (``misses_at_ns``, CLOCK_MONOTONIC): the whole
    run's ``deadline_miss_pct`` also counts the simulator's own start and the bridge's and the
    app's start-up (imports, MAVSDK, the pre-flight checks) on the same two cores."""
    at = physics.get("misses_at_ns")
    sent = np.asarray(sent_ns, dtype=np.int64)
    if at is None or sent.size < 2:
        return {"deadline_misses_in_flight": None, "deadline_miss_pct_in_flight": math.nan}
    t0, t1 = int(sent.min()), int(sent.max())
    n = sum(int(k) for t, k in at if t0 <= t <= t1)
    ticks = (t1 - t0) / (float(physics.get("period_ms", 4.0)) * 1e6)
    return {"deadline_misses_in_flight": n, "deadline_miss_pct_in_flight": 100.0 * n / ticks if ticks > 0 else math.nan}


def jitter_p99_ms(sent_ns, rate_hz: float) -> float:
    d = np.diff(np.asarray(sent_ns, dtype=np.int64)) * 1e-6
    if d.size < 2:
        return math.nan
    return float(np.percentile(np.abs(d - 1000.0 / rate_hz), 99))


def run(args: argparse.Namespace) -> int:
    started = start_measurement()
    from app.flightlog import read_log
    from sim.bench.rig import REPO, Bench, BenchError
    from sim.scenarios.loader import load_scenario

    try:
        load_scenario(args.mission)
    except ValueError as e:
        print(f"slung benchmark bench: {e}", file=sys.stderr)
        return 2
    if not 0 <= args.rt_priority <= 99:
        print(f"slung benchmark bench: --rt-priority {args.rt_priority}: must be within 0..99 (0: off)", file=sys.stderr)
        return 2
    parent = Path(args.log_dir) if args.log_dir else REPO / "flight_logs"
    run_dir = parent / f"benchmark-bench-{time.strftime('%Y%m%d-%H%M%S')}"
    bench = Bench(args.mission, run_dir, sim_args=["--stats-setpoint-times", "--stats-mocap-times", *args.sim_arg],
                  rt_priority=args.rt_priority)
    bridge_policy = "?"
    summary_path = run_dir / "fly_summary.json"
    cpu = CpuMeter()
    load0 = os.getloadavg()[0]
    wall0 = time.monotonic()
    try:
        with bench:
            app = bench.start_app(["--json", str(summary_path), "--status-period", "0", *args.fly_arg])
            for name, child in (("sim", bench.sim), ("bridge", bench.bridge), ("app", app)):
                cpu.add(name, child.pid)
            bridge_policy = thread_policy(bench.bridge.pid)
            while app.proc.poll() is None:
                cpu.sample()
                time.sleep(0.25)
            app_rc = app.proc.returncode
    except BenchError as e:
        print(f"slung benchmark bench: {e}", file=sys.stderr)
        return 1
    wall_s = time.monotonic() - wall0
    if not bench.stats_path.is_file():
        print(f"slung benchmark bench: the simulator wrote no figures:\n{bench.sim.tail()}", file=sys.stderr)
        return 1
    stats = json.loads(bench.stats_path.read_text())
    logs = bench.flight_logs()
    if not logs:
        print(f"slung benchmark bench: the app wrote no flight log (exit {app_rc}):\n{app.tail()}", file=sys.stderr)
        return 1
    log = read_log(logs[-1])
    sp = log["/setpoint"]
    rate_hz = 250.0
    fly_summary = json.loads(summary_path.read_text()) if summary_path.is_file() else {}
    meta = log.metadata.get("slung", {})
    rate_hz = float(meta.get("rate_hz", rate_hz)) if isinstance(meta, dict) else rate_hz
    tx = stats.get("mocap_tx", {})
    mf = log["/mocap/frames"]
    app_recv = {int(n): int(t) for n, t in zip(mf.field("frame_number"), mf.field("recv_ns"), strict=True)}
    fig = latency_figures(sp.field("sent_ns"), sp.field("mocap_frame_number"), sp.field("frames_in_tick"),
                          stats.get("setpoint_rx_ns", []), tx.get("frame_number", []), tx.get("sent_ns", []),
                          tx.get("capture_ns", []), app_recv)
    on_frame = bool(fly_summary.get("tick_on_frame", False))
    fig["tick_on_frame"] = on_frame
    fig["period_jitter_p99_ms"] = (float(fly_summary.get("period_jitter_p99_ms", math.nan)) if on_frame
                                   else jitter_p99_ms(sp.field("sent_ns"), rate_hz))
    gaps = np.diff(np.asarray(sp.field("sent_ns"), dtype=np.int64)) * 1e-6
    fig["setpoint_gap_p99_ms"] = percentile(gaps, 99)
    fig["setpoint_gap_max_ms"] = float(gaps.max()) if gaps.size else math.nan
    fig["ticks"], fig["frame_ticks"] = fly_summary.get("ticks"), fly_summary.get("frame_ticks")
    loop = log["/telemetry/loop"] if "/telemetry/loop" in log.channels else None
    overruns = fly_summary.get("overruns")
    if overruns is None and loop is not None and len(loop):
        overruns = int(np.nanmax(loop.field("overruns")))
    fig["overruns"] = overruns
    fig["deadline_miss_pct"] = stats["physics"]["deadline_miss_pct"]
    fig.update(flight_window_misses(stats["physics"], sp.field("sent_ns")))
    fig["overruns_t_s_late_ms_work_ms"] = fly_summary.get("overruns_t_s_late_ms_work_ms")
    fig["cpu_pct"] = cpu.shares_pct()
    fig["cpu_s"] = cpu.cpu_s()
    fig["cpu_threads_pct"] = cpu.thread_shares_pct()
    fig["scheduling"] = {"rt_priority_requested": args.rt_priority, "sim": stats.get("rt_priority", "off"),
                         "bridge": bridge_policy, "app": fly_summary.get("rt_priority", "?"),
                         "kernel_rt_throttle": rt_throttle(),
                         "mocap_pump": stats.get("mocap", {}).get("pump", "?")}
    fig.update({"setpoints_logged": len(sp), "setpoints_received_by_sim": len(stats.get("setpoint_rx_ns", [])),
                "mocap_frames_sent_by_sim": len(tx.get("frame_number", [])), "mission_completed": app_rc == 0,
                "app_exit_code": app_rc, "rate_hz": rate_hz, "wall_s": wall_s, "cpu_count": os.cpu_count(),
                "load_avg_1min_start": load0,
                "load_avg_1min": os.getloadavg()[0], "flight_log": str(logs[-1]), "log_truncated": log.truncated})
    print(f"slung benchmark bench: mission {args.mission} on the whole bench (sim, bridge, app), "
          f"{wall_s:.0f} s, app exit {app_rc}")
    for key, target in TARGETS.items():
        v = fig[key]
        ok = v is not None and not (isinstance(v, float) and math.isnan(v)) and v <= target
        print(f"  {key:30s} {'-' if v is None else f'{v:.3f}' if isinstance(v, float) else v:>10}   target <= {target:g}  "
              f"{'ok' if ok else 'MISSED'}")
    print(f"  simulator misses while the app flew: {fig['deadline_misses_in_flight']} "
          f"({fig['deadline_miss_pct_in_flight']:.3f} %); overruns [t s, late ms, work ms]: "
          f"{(fig['overruns_t_s_late_ms_work_ms'] or [])[:12]}")
    print(f"  mocap_to_setpoint_p50_ms       {fig['mocap_to_setpoint_p50_ms']:10.3f}   (max {fig['mocap_to_setpoint_max_ms']:.3f}; "
          f"{fig['frames_matched']} frames matched, {fig['frames_unmatched']} not)")
    print(f"  split p50 / p99 [ms]: mocap in (sim -> bridge -> zenoh -> app) {fig['mocap_in_p50_ms']:.3f} / "
          f"{fig['mocap_in_p99_ms']:.3f}, in the app (receipt -> setpoint) {fig['in_app_p50_ms']:.3f} / "
          f"{fig['in_app_p99_ms']:.3f}, MAVLink out {fig['mavlink_out_p50_ms']:.3f} / {fig['mavlink_out_p99_ms']:.3f}")
    print(f"  with the modelled mocap latency: p50 {fig['mocap_to_setpoint_total_p50_ms']:.3f} ms, "
          f"p99 {fig['mocap_to_setpoint_total_p99_ms']:.3f} ms")
    print(f"  ticks {fig['ticks']} ({fig['frame_ticks'] or 0} on a frame, tick on frame {on_frame}); setpoint gap "
          f"p99 {fig['setpoint_gap_p99_ms']:.3f} ms, max {fig['setpoint_gap_max_ms']:.3f} ms")
    print("  cpu share [% of one core]: " + ", ".join(f"{k} {v:.1f}" for k, v in fig["cpu_pct"].items())
          + " (cpu time " + ", ".join(f"{k} {v:.1f} s" for k, v in fig["cpu_s"].items()) + ")"
          + f"; load average {load0:.2f} at start, {fig['load_avg_1min']:.2f} at end on {fig['cpu_count']} CPUs")
    for proc, threads in fig["cpu_threads_pct"].items():
        shown = [f"{n} {v:.1f}" for n, v in threads.items() if v >= 0.3]
        print(f"    {proc} threads [% of one core]: " + ", ".join(shown))
    sch = fig["scheduling"]
    print(f"  scheduling: rt priority {args.rt_priority or 'off'}; sim {sch['sim']}; bridge {sch['bridge']}; "
          f"app {sch['app']}; kernel throttle {sch['kernel_rt_throttle']}; mocap pump {sch['mocap_pump']}")
    print(f"  flight log {fig['flight_log']}")
    write_measurement(args.json, fig, "benchmark bench", started)
    return 0
