"""A long hover on the bench, measured for endurance (``slung soak``, :mod:`app.commands.soak`).

The bench (``slung sim``, ``slung bridge``, ``slung fly`` as separate processes) flies a mission
that lifts the load off the floor, holds it at 1 m for N minutes (:data:`MINUTES_MIN` ..
:data:`MINUTES_MAX`: the longest real-time flight, 1 h), sets it down and lands. The scenario
declares the bench's simulated supply honestly: no voltage sag, and a ``[battery]`` whose
capacity covers the hold with the reserve (:func:`scenario_text`, the reason written in the
file), so the pre-flight endurance check runs and passes. Meanwhile every process's resident
memory (psutil RSS) and the load average are sampled every ``--sample-s`` seconds; afterwards
the flight log gives the loop's timing, the hold's end (the memory window stops there, before
the app reads its log back for the summary) and its own size.

Reported and checked (the bounds are :data:`RSS_SLOPE_MB_H`, :data:`RSS_ALLOWANCE_MB`,
:data:`P99_GROWTH_MS`):

* memory: per process, the least-squares slope of RSS over the hold after a warm-up (the first
  :data:`WARMUP_FRAC` of it, at least 10 s) [MB/h], and the growth over that window [MB];
  passes while the growth is below ``RSS_SLOPE_MB_H`` x the window + ``RSS_ALLOWANCE_MB``
  (allocator arenas come in MB steps: a 1-minute run cannot tell 10 MB/h from one arena);
* loop timing: per window of a minute (of ``duration / 4`` below 4 minutes), the gaps between
  ticks [ms] (p50, p99, max; the loop ticks on each mocap frame and at its rate without one, so
  a gap is at most a period plus the wake-up lateness) and the late ticks (a gap over 1.5
  periods); passes while the least-squares trend of the windows' gap p99 over the hold adds
  less than ``P99_GROWTH_MS``;
* the log: size [MB], write rate [MB/h, kB/s], complete and readable.

``passed`` when every check passes and the mission completed.
"""

from __future__ import annotations

from array import array
import json
import math
import os
import subprocess
import threading
import time
from pathlib import Path

from sim.bench.rig import Bench, BenchError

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

# A bench endurance run on a simulated supply, not a flight on a battery: the simulated
# vehicle's voltage does not sag (battery_sag_v_per_s = 0 above), and the pre-flight check holds
# the flight against this capacity: {capacity_mah:g} mAh covers the {minutes:g} min hold plus
# {margin_s:g} s of lift-off, set-down and landing at {thrust_factor:g} x the hover thrust
# ({hover_n:.2f} N) with the {reserve_pct:g} % reserve kept.
[battery]
capacity_mah = {capacity_mah:g}
amps_per_newton = {amps_per_newton:g}
start_pct = 100.0
reserve_pct = {reserve_pct:g}

[mission]
start = "floor"
setdown_xy_m = [0.3, 0.0]

[mission.reference]
kind = "hold"
position_m = [0.3, 0.0, 1.0]
duration_s = {seconds:g}
"""


#: ``--minutes`` range: the longest is the longest real-time flight
#: (:data:`sim.scenarios.loader.MAX_FLIGHT_DURATION_S`, 1 h)
MINUTES_MIN, MINUTES_MAX = 0.5, 60.0
#: the simulated supply's capacity covers the hold plus this long [s] at this factor of the
#: nominal hover thrust (the reference's mean thrust in a hold is the hover thrust)
SUPPLY_MARGIN_S = 600.0
SUPPLY_THRUST_FACTOR = 1.2


def scenario_text(minutes: float) -> str:
    """The soak's scenario file: the hold, and the simulated supply as its ``[battery]``."""
    from app.core.params import G_M_S2
    from sim.scenarios.loader import Battery, FlightModel

    fm, bat = FlightModel(), Battery()
    hover_n = (fm.vehicle_mass_kg + fm.load_mass_kg) * G_M_S2
    amps = bat.amps_per_newton * SUPPLY_THRUST_FACTOR * hover_n
    need_mah = amps * (minutes * 60.0 + SUPPLY_MARGIN_S) / 3.6 / ((100.0 - bat.reserve_pct) / 100.0)
    capacity = 100.0 * math.ceil(need_mah / 100.0)
    return SCENARIO.format(minutes=minutes, seconds=minutes * 60.0, capacity_mah=capacity, margin_s=SUPPLY_MARGIN_S,
                           thrust_factor=SUPPLY_THRUST_FACTOR, hover_n=hover_n, reserve_pct=bat.reserve_pct,
                           amps_per_newton=bat.amps_per_newton)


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
        self.load_avg: list[tuple[float, float]] = []  # (t, the 1-minute load average)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="rss-sampler", daemon=True)

    def start(self) -> RssSampler:
        self._thread.start()
        return self

    def _run(self) -> None:
        import psutil

        while not self._stop.is_set():
            now = time.monotonic()
            self.load_avg.append((now, os.getloadavg()[0]))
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
               window_s=ts[-1] - ts[0], passed=bool(growth < bound),
               # the window's samples [s after the hold's start, MB]: a step (an allocator arena)
               # and a steady slope (a leak) read differently
               trace=[[round(t - t0, 1), round(r, 3)] for t, r in win])
    return out


def timing_figures(tick_t_ns, hold_t0_ns: int, hold_t1_ns: int, period_s: float) -> dict:
    """The gaps between ticks per window over the hold (p50, p99, max [ms]), the late ticks
    (a gap over 1.5 periods) and the trend of the gap p99
    (``tick_t_ns``: the log time of every ``/tick`` [ns])."""
    import numpy as np

    t = np.asarray(tick_t_ns, dtype=np.int64)
    sel = (t >= hold_t0_ns) & (t <= hold_t1_ns)
    t = t[sel]
    span_s = (hold_t1_ns - hold_t0_ns) * 1e-9
    win_s = 60.0 if span_s >= 240.0 else span_s / 4.0
    windows = []
    if t.size > 10:
        dt = np.diff(t) * 1e-9
        gap_ms = dt * 1e3
        mid = t[1:]
        k = 0
        w0 = hold_t0_ns
        while w0 < hold_t1_ns - 0.5 * win_s * 1e9:
            w1 = w0 + int(win_s * 1e9)
            m = (mid >= w0) & (mid < w1)
            if m.sum() > 10:
                late = int(np.sum(dt[m] > 1.5 * period_s))
                windows.append({"t_s": (w0 - hold_t0_ns) * 1e-9, "ticks": int(m.sum()),
                                "gap_p50_ms": float(np.percentile(gap_ms[m], 50)),
                                "gap_p99_ms": float(np.percentile(gap_ms[m], 99)),
                                "gap_max_ms": float(gap_ms[m].max()),
                                "late_ticks": late, "late_ticks_per_min": late / (win_s / 60.0)})
            w0 = w1
            k += 1
    out = {"window_s": win_s, "windows": windows}
    if len(windows) >= 2:
        slope = _slope([w["t_s"] for w in windows], [w["gap_p99_ms"] for w in windows])
        out["p99_trend_ms_per_min"] = slope * 60.0
        out["p99_growth_ms"] = slope * span_s
        out["passed"] = bool(slope * span_s < P99_GROWTH_MS)
    else:
        out["passed"] = False
        out["note"] = "too few ticks in the hold"
    return out


def run_soak(minutes: float, sample_s: float, log_dir: Path) -> dict:
    """Fly the soak on a fresh bench in a new folder under ``log_dir`` and measure it (module
    docstring); the figures, with ``passed``. ``minutes`` within :data:`MINUTES_MIN` ..
    :data:`MINUTES_MAX`, ``sample_s`` within 0.2 .. 60 s (the command line checks them)."""
    from app.flightlog import read_log

    run_dir = (Path(log_dir) / f"soak-{time.strftime('%Y%m%d-%H%M%S')}").resolve()
    run_dir.mkdir(parents=True, exist_ok=True)
    scen = run_dir / "soak.toml"
    scen.write_text(scenario_text(minutes))
    bench = Bench(str(scen), run_dir)
    res: dict = {"minutes": minutes, "bounds": {"rss_slope_mb_h": RSS_SLOPE_MB_H, "rss_allowance_mb": RSS_ALLOWANCE_MB,
                                              "p99_growth_ms": P99_GROWTH_MS, "warmup_frac": WARMUP_FRAC}}
    rc = None
    sampler = None
    t_hold0 = t_hold1 = None
    try:
        print(f"slung soak: {minutes:g} min hold on the bench in {run_dir}", flush=True)
        bench.start()
        app = bench.start_app(["--status-period", "5"])
        sampler = RssSampler({"sim": bench.sim.pid, "bridge": bench.bridge.pid, "app": app.pid}, sample_s).start()
        app.wait_for(HOLD, 120)
        t_hold0 = time.monotonic()
        rc = app.proc.wait(minutes * 60.0 + 180.0)
        t_hold1 = min(time.monotonic(), t_hold0 + minutes * 60.0)
    except BenchError as e:
        res["error"] = str(e).splitlines()[0]
    except subprocess.TimeoutExpired:
        res["error"] = f"the app did not end within {minutes * 60.0 + 180.0:.0f} s of the hold's start"
    finally:
        if sampler is not None:
            sampler.stop()
        bench.stop()
    if t_hold0 is not None and t_hold1 is None:
        t_hold1 = min(time.monotonic(), t_hold0 + minutes * 60.0)
    res["app_exit_code"] = rc
    try:
        st = json.loads(bench.stats_path.read_text())
        res["sim_deadline_miss_pct"] = st.get("physics", {}).get("deadline_miss_pct")
    except (OSError, ValueError):
        res["sim_deadline_miss_pct"] = None
    passed = rc == 0
    logs = bench.flight_logs()
    log = None
    if logs and t_hold0 is not None:
        # one pass in constant memory (a 30-minute log is about 0.9 GB): the tick times, the
        # phases and the loop's rate
        tick_t = array("q")
        phases: list[tuple[int, str]] = []
        loop_rate = [250.0]

        def on_record(topic: str, t_ns: int, r: dict) -> None:
            if topic == "/tick":
                tick_t.append(t_ns)
            elif topic == "/phase":
                phases.append((t_ns, r.get("phase")))
            elif r.get("rate_hz") is not None:
                loop_rate[0] = float(r["rate_hz"])

        log = read_log(logs[0], topics={"/tick", "/phase", "/telemetry/loop"}, on_record=on_record)
        # the tracking phase on the log's clock (the app's CLOCK_MONOTONIC, this process's
        # time.monotonic): the memory window ends with the hold, before the app reads its log
        # back for the summary, and when a failsafe cut it short
        t_tr = [int(t) for t, ph in phases if ph == "track"]
        t_end = [int(t) for t, ph in phases if ph != "track" and t_tr and int(t) > t_tr[0]]
        if t_tr and t_end:
            t_hold1 = min(t_hold1, t_end[0] * 1e-9)
    if sampler is not None and t_hold0 is not None:
        res["memory"] = {n: memory_figures(s, t_hold0, t_hold1) for n, s in sampler.samples.items()}
        passed &= all(m["passed"] for m in res["memory"].values())
        la = [v for t, v in sampler.load_avg if t_hold0 <= t <= t_hold1]
        if la:
            res["load_avg_1min"] = {"mean": sum(la) / len(la), "max": max(la), "cores": os.cpu_count()}
    if log is not None:
        size_mb = logs[0].stat().st_size / 1e6
        dur_s = log.duration_s
        res["log"] = {"path": str(logs[0]), "size_mb": size_mb, "duration_s": dur_s,
                      "write_rate_mb_h": size_mb / dur_s * 3600.0, "write_rate_kb_s": size_mb * 1e3 / dur_s,
                      "complete": not log.truncated}
        passed &= not log.truncated
        if t_tr:
            h0 = t_tr[0]
            h1 = t_end[0] if t_end else int(tick_t[-1])
            res["timing"] = timing_figures(tick_t, h0, h1, 1.0 / loop_rate[0])
            passed &= res["timing"]["passed"]
        else:
            passed = False
            res["timing"] = {"passed": False, "note": "no tracking phase in the log"}
    else:
        passed = False
    res["passed"] = bool(passed)
    return res


def report_lines(res: dict) -> list[str]:
    """The figures of :func:`run_soak` as the lines ``slung soak`` prints."""
    lines = []
    passed, rc = res["passed"], res["app_exit_code"]
    for n, m in res.get("memory", {}).items():
        if "slope_mb_h" in m:
            lines.append(f"slung soak: {n:6s} RSS {m['rss_start_mb']:.1f} -> {m['rss_end_mb']:.1f} MB, after warm-up slope "
                         f"{m['slope_mb_h']:+.2f} MB/h, growth {m['growth_mb']:+.2f} MB (bound {m['bound_mb']:.2f}) "
                         f"{'ok' if m['passed'] else 'FAIL'}")
        else:
            lines.append(f"slung soak: {n:6s} {m.get('note')}")
    tm = res.get("timing", {})
    for w in tm.get("windows", []):
        lines.append(f"slung soak: loop at +{w['t_s']:6.1f} s: tick gap p50 {w['gap_p50_ms']:.3f} ms, p99 "
                     f"{w['gap_p99_ms']:.3f} ms, max {w['gap_max_ms']:.1f} ms, late ticks {w['late_ticks_per_min']:.1f}/min")
    if "p99_growth_ms" in tm:
        lines.append(f"slung soak: tick gap p99 trend {tm['p99_trend_ms_per_min']:+.3f} ms/min, growth over the hold "
                     f"{tm['p99_growth_ms']:+.3f} ms (bound {P99_GROWTH_MS} ms) {'ok' if tm['passed'] else 'FAIL'}")
    lg = res.get("log")
    if lg:
        lines.append(f"slung soak: log {lg['size_mb']:.1f} MB over {lg['duration_s']:.0f} s: {lg['write_rate_mb_h']:.0f} MB/h "
                     f"({lg['write_rate_kb_s']:.0f} kB/s), {'complete' if lg['complete'] else 'INCOMPLETE'}")
    if "load_avg_1min" in res:
        la = res["load_avg_1min"]
        lines.append(f"slung soak: load average over the hold {la['mean']:.2f} (max {la['max']:.2f}) on {la['cores']} cores")
    lines.append(f"slung soak: {'PASS' if passed else 'FAIL'} (app exit {rc}; the simulator missed "
                 f"{res['sim_deadline_miss_pct'] if res['sim_deadline_miss_pct'] is not None else float('nan'):.2f} % "
                 "of its deadlines)")
    return lines
