"""``slung soak --minutes N [--json FILE]``: a long hover on the bench, measured for endurance.

The bench (``slung sim``, ``slung bridge``, ``slung fly`` as separate processes) flies a mission
that lifts the load off the floor, holds it at 1 m for N minutes, sets it down and lands.
Meanwhile every process's resident memory (psutil RSS) is sampled every ``--sample-s``
seconds; afterwards the flight log gives the loop's timing and its own size.

Reported and checked (the bounds are :data:`RSS_SLOPE_MB_H`, :data:`RSS_ALLOWANCE_MB`,
:data:`P99_GROWTH_MS`):

* memory: per process, the least-squares slope of RSS over the hold after a warm-up (the first
  :data:`WARMUP_FRAC` of it, at least 10 s) [MB/h], and the growth over that window [MB];
  passes while the growth is below ``RSS_SLOPE_MB_H`` x the window + ``RSS_ALLOWANCE_MB``
  (allocator arenas come in MB steps: a 1-minute run cannot tell 10 MB/h from one arena);
* loop timing: per window of a minute (of ``duration / 4`` below 4 minutes), the p99 of the
  tick interval's deviation from the period [ms] and the overruns; passes while the
  least-squares trend of the windows' p99 over the hold adds less than ``P99_GROWTH_MS``;
* the log: size [MB], write rate [MB/h, kB/s], complete and readable.

Exit code 0 when every check passes, 1 otherwise (or when the mission did not complete).
"""

from __future__ import annotations

import argparse
import json
import threading
import time
from pathlib import Path

from app.plumbing.options import UsageError
from sim.bench.rig import REPO, Bench, BenchError

RSS_SLOPE_MB_H = 10.0
RSS_ALLOWANCE_MB = 2.0
P99_GROWTH_MS = 1.0
WARMUP_FRAC = 0.2
HOLD = r"s track\s.*link=armed OFFBOARD IN_AIR"

SCENARIO = """# slung soak: lift the load, hold it at 1 m for {minutes:g} min, set it down, land.
[scenario]
description = "soak: hold the load at 1 m for {minutes:g} min"
initial = "landed"
vehicle_start_m = [0.0, 0.0]
load_start_m = [0.3, 0.0, 0.0]

[disturbance]
thrust_bias_n = 0.1
battery_sag_v_per_s = 0.0

[mission]
start = "floor"
setdown_xy_m = [0.3, 0.0]

[mission.reference]
kind = "hold"
position_m = [0.3, 0.0, 1.0]
duration_s = {seconds:g}
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--minutes", type=float, default=1.0, help="how long the load is held (0.5 .. 14, default 1)")
    parser.add_argument("--sample-s", type=float, default=2.0, help="RSS sampling period [s] (default 2)")
    parser.add_argument("--json", metavar="FILE", help="write the figures to FILE")
    parser.add_argument("--log-dir", default=str(REPO / "flight_logs"), metavar="DIR",
                        help="parent of the run's folder (default: the repository's flight_logs)")


def _slope(t, y) -> float:
    import numpy as np

    t = np.asarray(t, float)
    y = np.asarray(y, float)
    if t.size < 3 or np.ptp(t) <= 0:
        return 0.0
    return float(np.polyfit(t, y, 1)[0])


class RssSampler:
    """RSS of the named processes every ``period_s`` on its own thread."""

    def __init__(self, pids: dict[str, int], period_s: float):
        import psutil

        self.procs = {n: psutil.Process(p) for n, p in pids.items()}
        self.period_s = period_s
        self.samples: dict[str, list[tuple[float, float]]] = {n: [] for n in pids}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="rss-sampler", daemon=True)

    def start(self) -> "RssSampler":
        self._thread.start()
        return self

    def _run(self) -> None:
        import psutil

        while not self._stop.is_set():
            now = time.monotonic()
            for n, p in self.procs.items():
                try:
                    self.samples[n].append((now, p.memory_info().rss / 1e6))
                except psutil.Error:
                    pass
            self._stop.wait(self.period_s)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)


def memory_figures(samples: list[tuple[float, float]], t0: float, t1: float) -> dict:
    """RSS figures of one process over the hold [t0, t1] (monotonic s) after the warm-up."""
    warm = t0 + max(10.0, WARMUP_FRAC * (t1 - t0))
    win = [(t, r) for t, r in samples if warm <= t <= t1]
    out = {"rss_start_mb": samples[0][1] if samples else None, "rss_end_mb": samples[-1][1] if samples else None,
           "samples": len(win)}
    if len(win) < 3:
        out.update(passed=False, note="too few samples after warm-up")
        return out
    ts, rs = [t for t, _ in win], [r for _, r in win]
    slope_mb_s = _slope(ts, rs)
    span_h = (ts[-1] - ts[0]) / 3600.0
    growth = slope_mb_s * (ts[-1] - ts[0])
    bound = RSS_SLOPE_MB_H * span_h + RSS_ALLOWANCE_MB
    out.update(slope_mb_h=slope_mb_s * 3600.0, growth_mb=growth, bound_mb=bound, rss_max_mb=max(rs),
               window_s=ts[-1] - ts[0], passed=bool(growth < bound))
    return out


def timing_figures(log, hold_t0_ns: int, hold_t1_ns: int, period_s: float) -> dict:
    """Tick-interval jitter p99 and overruns per window over the hold, and the p99 trend."""
    import numpy as np

    tick = log.channels["/tick"]
    t = np.asarray(tick.t_ns, dtype=np.int64)
    sel = (t >= hold_t0_ns) & (t <= hold_t1_ns)
    t = t[sel]
    span_s = (hold_t1_ns - hold_t0_ns) * 1e-9
    win_s = 60.0 if span_s >= 240.0 else span_s / 4.0
    windows = []
    if t.size > 10:
        dt = np.diff(t) * 1e-9
        dev_ms = np.abs(dt - period_s) * 1e3
        mid = t[1:]
        k = 0
        w0 = hold_t0_ns
        while w0 < hold_t1_ns - 0.5 * win_s * 1e9:
            w1 = w0 + int(win_s * 1e9)
            m = (mid >= w0) & (mid < w1)
            if m.sum() > 10:
                windows.append({"t_s": (w0 - hold_t0_ns) * 1e-9, "ticks": int(m.sum()),
                                "jitter_p99_ms": float(np.percentile(dev_ms[m], 99)),
                                "jitter_p50_ms": float(np.percentile(dev_ms[m], 50)),
                                "overruns": int(np.sum(dt[m] > 2 * period_s)),
                                "overruns_per_min": float(np.sum(dt[m] > 2 * period_s) / (win_s / 60.0))})
            w0 = w1
            k += 1
    out = {"window_s": win_s, "windows": windows}
    if len(windows) >= 2:
        slope = _slope([w["t_s"] for w in windows], [w["jitter_p99_ms"] for w in windows])
        out["p99_trend_ms_per_min"] = slope * 60.0
        out["p99_growth_ms"] = slope * span_s
        out["passed"] = bool(slope * span_s < P99_GROWTH_MS)
    else:
        out["passed"] = False
        out["note"] = "too few ticks in the hold"
    return out


def run(args: argparse.Namespace) -> int:
    if not (0.5 <= args.minutes <= 14.0):
        raise UsageError(f"--minutes {args.minutes}: must be in [0.5, 14] (one mission, one battery)")
    if not (0.2 <= args.sample_s <= 60.0):
        raise UsageError(f"--sample-s {args.sample_s}: must be in [0.2, 60]")
    from app.flightlog import read_log

    run_dir = (Path(args.log_dir) / f"soak-{time.strftime('%Y%m%d-%H%M%S')}").resolve()
    run_dir.mkdir(parents=True, exist_ok=True)
    scen = run_dir / "soak.toml"
    scen.write_text(SCENARIO.format(minutes=args.minutes, seconds=args.minutes * 60.0))
    bench = Bench(str(scen), run_dir)
    res: dict = {"minutes": args.minutes, "bounds": {"rss_slope_mb_h": RSS_SLOPE_MB_H, "rss_allowance_mb": RSS_ALLOWANCE_MB,
                                                   "p99_growth_ms": P99_GROWTH_MS, "warmup_frac": WARMUP_FRAC}}
    rc = None
    sampler = None
    t_hold0 = t_hold1 = None
    try:
        print(f"slung soak: {args.minutes:g} min hold on the bench in {run_dir}", flush=True)
        bench.start()
        app = bench.start_app(["--status-period", "5"])
        sampler = RssSampler({"sim": bench.sim.pid, "bridge": bench.bridge.pid, "app": app.pid}, args.sample_s).start()
        app.wait_for(HOLD, 120)
        t_hold0 = time.monotonic()
        rc = app.proc.wait(args.minutes * 60.0 + 180.0)
        t_hold1 = min(time.monotonic(), t_hold0 + args.minutes * 60.0)
    except BenchError as e:
        res["error"] = str(e).splitlines()[0]
    finally:
        if sampler is not None:
            sampler.stop()
        bench.stop()
    res["app_exit_code"] = rc
    try:
        st = json.loads(bench.stats_path.read_text())
        res["sim_deadline_miss_pct"] = st.get("physics", {}).get("deadline_miss_pct")
    except (OSError, ValueError):
        res["sim_deadline_miss_pct"] = None
    passed = rc == 0
    if sampler is not None and t_hold0 is not None:
        res["memory"] = {n: memory_figures(s, t_hold0, t_hold1) for n, s in sampler.samples.items()}
        passed &= all(m["passed"] for m in res["memory"].values())
    logs = bench.flight_logs()
    if logs and t_hold0 is not None:
        log = read_log(logs[0])
        size_mb = logs[0].stat().st_size / 1e6
        dur_s = log.duration_s
        res["log"] = {"path": str(logs[0]), "size_mb": size_mb, "duration_s": dur_s,
                      "write_rate_mb_h": size_mb / dur_s * 3600.0, "write_rate_kb_s": size_mb * 1e3 / dur_s,
                      "complete": not log.truncated}
        passed &= not log.truncated
        # the hold on the log's clock (the app's monotonic clock, as this process's)
        ph = log.channels["/phase"]
        t_tr = [int(t) for t, r in zip(ph.t_ns, ph.records) if r.get("phase") == "track"]
        t_end = [int(t) for t, r in zip(ph.t_ns, ph.records) if r.get("phase") != "track" and t_tr and int(t) > t_tr[0]]
        if t_tr:
            h0 = t_tr[0]
            h1 = t_end[0] if t_end else int(log.channels["/tick"].t_ns[-1])
            rate = float(log.channels["/telemetry/loop"].records[-1].get("rate_hz", 250.0))
            res["timing"] = timing_figures(log, h0, h1, 1.0 / rate)
            passed &= res["timing"]["passed"]
        else:
            passed = False
            res["timing"] = {"passed": False, "note": "no tracking phase in the log"}
    else:
        passed = False
    res["passed"] = bool(passed)
    for n, m in res.get("memory", {}).items():
        if "slope_mb_h" in m:
            print(f"slung soak: {n:6s} RSS {m['rss_start_mb']:.1f} -> {m['rss_end_mb']:.1f} MB, after warm-up slope "
                  f"{m['slope_mb_h']:+.2f} MB/h, growth {m['growth_mb']:+.2f} MB (bound {m['bound_mb']:.2f}) "
                  f"{'ok' if m['passed'] else 'FAIL'}")
        else:
            print(f"slung soak: {n:6s} {m.get('note')}")
    tm = res.get("timing", {})
    for w in tm.get("windows", []):
        print(f"slung soak: loop at +{w['t_s']:6.1f} s: jitter p50 {w['jitter_p50_ms']:.3f} ms, p99 "
              f"{w['jitter_p99_ms']:.3f} ms, overruns {w['overruns_per_min']:.1f}/min")
    if "p99_growth_ms" in tm:
        print(f"slung soak: p99 jitter trend {tm['p99_trend_ms_per_min']:+.3f} ms/min, growth over the hold "
              f"{tm['p99_growth_ms']:+.3f} ms (bound {P99_GROWTH_MS} ms) {'ok' if tm['passed'] else 'FAIL'}")
    lg = res.get("log")
    if lg:
        print(f"slung soak: log {lg['size_mb']:.1f} MB over {lg['duration_s']:.0f} s: {lg['write_rate_mb_h']:.0f} MB/h "
              f"({lg['write_rate_kb_s']:.0f} kB/s), {'complete' if lg['complete'] else 'INCOMPLETE'}")
    print(f"slung soak: {'PASS' if passed else 'FAIL'} (app exit {rc}; the simulator missed "
          f"{res['sim_deadline_miss_pct'] if res['sim_deadline_miss_pct'] is not None else float('nan'):.2f} % "
          "of its deadlines)")
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1))
    return 0 if passed else 1
