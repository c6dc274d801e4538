"""``slung montecarlo SCENARIO --runs N``: robustness of the flight code over random plants.

Random load mass, vehicle mass, cable length, thrust disturbance b, wind, mocap noise and
latency and initial swing within the ranges of :mod:`sim.montecarlo` (the flight code keeps
its nominal model). Prints the success rate and error percentiles, writes them with
``--json FILE``; a progress bar runs on stderr. ``--cluster tcp://HOST:PORT`` runs them on an
existing Dask distributed scheduler and its workers instead of local processes. Exit code 0 when every run completed.
"""

from __future__ import annotations

import argparse
import sys

from app.commands.common import write_json


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", help="built-in scenario name or path to a .toml file")
    parser.add_argument("--runs", type=int, default=20, help="number of random runs (default 20)")
    parser.add_argument("--json", default=None, metavar="FILE", help="write the summary (with every run) to FILE")
    parser.add_argument("--seed", type=int, default=0, help="base seed; run i uses seed + i (default 0)")
    parser.add_argument("--controller", choices=("slung", "baseline"), default="slung")
    parser.add_argument("--jobs", type=int, default=1, help="worker processes (default 1)")
    parser.add_argument("--duration", type=float, default=None, help="simulated time limit per run [s]")
    parser.add_argument("--cluster", default=None, metavar="ADDRESS",
                        help="run on the Dask scheduler at ADDRESS (e.g. tcp://10.0.0.5:8786) instead of local processes")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args) -> int:
    from sim.montecarlo import RANGES, run_montecarlo

    try:
        s = run_montecarlo(args.scenario, args.runs, args.controller, args.seed, args.jobs, args.duration,
                           progress=not args.no_progress, cluster=args.cluster)
    except ValueError as e:
        print(f"slung montecarlo: {e}", file=sys.stderr)
        return 2
    print(f"scenario {s['scenario']}, controller {s['controller']}, {s['runs']} runs: success rate {s['success_rate']:.0%}")
    for k in ("rms_err_m", "max_err_m", "max_swing_deg", "bhat_abs_err_n"):
        v = s[k]
        if v:
            print(f"  {k:16s} " + "  ".join(f"{q} {x:.4g}" for q, x in v.items()))
    if s["failures"]:
        print("  failures: " + "; ".join(f"{k} x{n}" for k, n in s["failures"].items()))
    print("  ranges: " + ", ".join(f"{k} {lo:g}..{hi:g}" for k, (lo, hi) in RANGES.items()))
    print(f"  wall time {s['wall_time_s']:.1f} s")
    write_json(args.json, s)
    return 0 if s["success_rate"] == 1.0 else 1
