"""``slung soak --minutes N [--json FILE]``: a long hover on the bench, measured for endurance.

The mission, the samplers, the figures and their bounds are :mod:`app.benchmarks.soak`.
Exit code 0 when every check passes, 1 otherwise (or when the mission did not complete).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from app.benchmarks.soak import MINUTES_MAX, MINUTES_MIN, report_lines, run_soak
from app.plumbing.measurement import start as start_measurement
from app.plumbing.measurement import write_measurement
from app.plumbing.options import UsageError
from sim.bench.rig import REPO


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--minutes", type=float, default=1.0,
                        help=f"how long the load is held ({MINUTES_MIN:g} .. {MINUTES_MAX:g}, default 1)")
    parser.add_argument("--sample-s", type=float, default=2.0, help="RSS sampling period [s] (default 2)")
    parser.add_argument("--json", metavar="FILE", help="write the figures to FILE")
    parser.add_argument("--log-dir", default=str(REPO / "flight_logs"), metavar="DIR",
                        help="parent of the run's folder (default: the repository's flight_logs)")


def run(args: argparse.Namespace) -> int:
    if not (MINUTES_MIN <= args.minutes <= MINUTES_MAX):
        raise UsageError(f"--minutes {args.minutes}: must be in [{MINUTES_MIN:g}, {MINUTES_MAX:g}] "
                         "(the longest real-time flight is 1 h)")
    if not (0.2 <= args.sample_s <= 60.0):
        raise UsageError(f"--sample-s {args.sample_s}: must be in [0.2, 60]")
    started = start_measurement()
    res = run_soak(args.minutes, args.sample_s, Path(args.log_dir))
    for line in report_lines(res):
        print(line)
    if args.json:
        write_measurement(args.json, res, "soak", started)
    return 0 if res["passed"] else 1
