"""``slung benchmark closedloop``: the whole closed loop in simulated time, measured and printed.

What a Monte Carlo campaign runs, once per seed: :func:`sim.scenarios.runner.run_scenario`
(the mocap model, :meth:`app.core.flight.FlightComputer.step` at the control rate through
:class:`app.runtime.loop.FlightLoop`, the emulated PX4 of :mod:`sim.px4`, the numba physics,
the runner's per-step recording and its summary). Per scenario (default ``hover``, ``bench``,
``liftoff``, ``paper-circle``; seed 0) it prints the simulated seconds, the wall seconds, the
process CPU seconds, and the real-time factors ``realtime_factor_wall`` (simulated / wall)
and ``realtime_factor_cpu`` (simulated / CPU time of this process: what one core gives when
others share the machine), against :data:`TARGET_REALTIME_FACTOR` per core. The verdict
(``ok`` / ``BELOW TARGET``) is the CPU factor's; the wall factor is printed beside it. The
pooled factors (all scenarios' simulated time over their summed wall / CPU time) and what
they mean for a campaign (1000 runs of 60 s on this machine's cores) close the report.

Before the timed runs every scenario is flown once for ``--warmup-s`` simulated seconds
(imports, numba kernels from the cache, first-call set-up), untimed. ``--repeat N`` times each
scenario N times and reports its fastest run (wall and CPU separately). ``--duration S``
limits each run to S simulated seconds (the tests use it; the default flies each mission to
its end, as a campaign does). ``--json FILE`` writes the figures. Speed is measured here,
never asserted in tests.
"""

from __future__ import annotations

import argparse
import math
import os
import time

from app.benchmarks.tick import loadavg
from app.plumbing.measurement import start as start_measurement
from app.plumbing.measurement import write_measurement
from app.plumbing.options import UsageError, check_option

DEFAULT_SCENARIOS = ("hover", "bench", "liftoff", "paper-circle")
#: Simulated seconds per CPU second one core must give (issue 23). At 60x, 1000 runs of a
#: minute take 1000 * 60 s / (60 * 2 cores) = 500 s on two cores, well inside the campaign's
#: 20 minutes (which alone would need 25x per core) with room for a shared machine.
TARGET_REALTIME_FACTOR = 60.0
#: The campaign the closing line projects: runs of this many simulated seconds.
CAMPAIGN_RUNS = 1000
CAMPAIGN_RUN_S = 60.0
MAX_REPEAT = 20
MAX_DURATION_S = 600.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", action="append", default=None, metavar="NAME",
                        help="built-in scenario to fly (repeatable; default hover, bench, liftoff, paper-circle)")
    parser.add_argument("--repeat", type=int, default=1, metavar="N",
                        help="timed runs per scenario; its fastest is reported (default 1)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="simulated seconds per run at most (default: the whole mission)")
    parser.add_argument("--warmup-s", type=float, default=5.0, metavar="S",
                        help="simulated seconds of the untimed warm-up run of each scenario (default 5)")
    parser.add_argument("--seed", type=int, default=0, help="seed of every run (default 0)")
    parser.add_argument("--json", metavar="FILE", default=None, help="write the figures as JSON")


def _verdict(value: float, target: float) -> str:
    return "ok" if value >= target else "BELOW TARGET"


def _timed_run(scenario, seed: int, duration_s: float | None) -> dict:
    from sim.scenarios.runner import run_scenario

    w0, c0 = time.perf_counter(), time.process_time()
    res = run_scenario(scenario, seed=seed, duration_s=duration_s)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    return {"simulated_s": float(res.summary["sim_time_s"]), "wall_s": wall, "cpu_s": cpu,
            "completed": bool(res.summary["completed"]), "end": res.summary["end"]}


def run(args: argparse.Namespace) -> int:
    started = start_measurement()
    from sim.scenarios.loader import builtin_names, load_scenario
    from sim.scenarios.runner import run_scenario

    names = args.scenario or list(DEFAULT_SCENARIOS)
    for n in names:
        if n not in builtin_names():
            raise UsageError(f"--scenario {n!r} is not a built-in scenario (built-ins: {', '.join(builtin_names())})")
    if not 1 <= args.repeat <= MAX_REPEAT:
        raise UsageError(f"--repeat must be an integer in [1, {MAX_REPEAT}], got {args.repeat}")
    if args.duration is not None:
        check_option("--duration", args.duration, lo=0.0, hi=MAX_DURATION_S)
    check_option("--warmup-s", args.warmup_s, lo=0.0, hi=MAX_DURATION_S, lo_open=False)

    scenarios = {n: load_scenario(n) for n in names}
    t0 = time.perf_counter()
    for sc in scenarios.values():  # untimed: imports, numba kernels, first-call set-up
        if args.warmup_s > 0.0:
            run_scenario(sc, seed=args.seed, duration_s=args.warmup_s)
    warmup = time.perf_counter() - t0

    fig: dict = {"target": "closedloop", "target_realtime_factor": TARGET_REALTIME_FACTOR, "seed": args.seed,
                 "repeat": args.repeat, "duration_limit_s": args.duration, "warmup_s": warmup,
                 "cpu_count": os.cpu_count(), "scenarios": {}}
    tot_sim = tot_wall = tot_cpu = 0.0
    print(f"closed loop in simulated time (run_scenario, seed {args.seed}; best of {args.repeat}); "
          f"target >= {TARGET_REALTIME_FACTOR:g}x per core, judged on the CPU factor")
    for n, sc in scenarios.items():
        runs = [_timed_run(sc, args.seed, args.duration) for _ in range(args.repeat)]
        sim_s = runs[0]["simulated_s"]
        wall = min(r["wall_s"] for r in runs)
        cpu = min(r["cpu_s"] for r in runs)
        rtf_wall = sim_s / wall if wall > 0 else math.inf
        rtf_cpu = sim_s / cpu if cpu > 0 else math.inf
        fig["scenarios"][n] = {
            "simulated_s": sim_s, "wall_s": wall, "cpu_s": cpu,
            "realtime_factor_wall": rtf_wall, "realtime_factor_cpu": rtf_cpu,
            "target_realtime_factor": TARGET_REALTIME_FACTOR, "ok": rtf_cpu >= TARGET_REALTIME_FACTOR,
            "completed": runs[0]["completed"], "end": runs[0]["end"],
        }
        tot_sim += sim_s
        tot_wall += wall
        tot_cpu += cpu
        print(f"  {n:14s} {sim_s:7.2f} s simulated in {wall:6.3f} s wall, {cpu:6.3f} s CPU -> "
              f"{rtf_wall:6.1f}x wall, {rtf_cpu:6.1f}x CPU  (target >= {TARGET_REALTIME_FACTOR:g}x  "
              f"{_verdict(rtf_cpu, TARGET_REALTIME_FACTOR)}; flight {runs[0]['end']})")
    pooled_wall = tot_sim / tot_wall if tot_wall > 0 else math.inf
    pooled_cpu = tot_sim / tot_cpu if tot_cpu > 0 else math.inf
    cores = os.cpu_count() or 1
    campaign_min = CAMPAIGN_RUNS * CAMPAIGN_RUN_S / (pooled_cpu * cores) / 60.0
    fig.update({"simulated_s": tot_sim, "wall_s": tot_wall, "cpu_s": tot_cpu,
                "realtime_factor_wall": pooled_wall, "realtime_factor_cpu": pooled_cpu,
                "ok": pooled_cpu >= TARGET_REALTIME_FACTOR and all(s["ok"] for s in fig["scenarios"].values()),
                "campaign_runs": CAMPAIGN_RUNS, "campaign_run_s": CAMPAIGN_RUN_S,
                "campaign_minutes_at_cpu_factor": campaign_min, "loadavg": loadavg()})
    print(f"  pooled         {tot_sim:7.2f} s simulated in {tot_wall:6.3f} s wall, {tot_cpu:6.3f} s CPU -> "
          f"{pooled_wall:6.1f}x wall, {pooled_cpu:6.1f}x CPU  (target >= {TARGET_REALTIME_FACTOR:g}x  "
          f"{_verdict(pooled_cpu, TARGET_REALTIME_FACTOR)})")
    print(f"  {CAMPAIGN_RUNS} runs of {CAMPAIGN_RUN_S:g} s on {cores} cores at the pooled CPU factor: "
          f"{campaign_min:.1f} min; load average {fig['loadavg']}")
    write_measurement(args.json, fig, "benchmark closedloop", started)
    return 0
