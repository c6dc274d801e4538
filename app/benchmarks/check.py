"""``slung benchmark check``: wall time of ``slung check`` on a long waypoint mission.

The mission is made here (``--waypoints N`` points on a 0.5 m circle at 1.2 m, rest-to-rest
legs, default 10 000: a plan of about 45 min) or given (``--mission FILE``); the check is
:func:`sim.scenarios.mission_check.check_mission_file`, all of it (parsing, the field checks,
geometry and geofence, the law scales fitted to the mission, the reference's feasibility and
peaks, the battery). Prints the wall time of each of ``--repeat`` runs, their median and the
check's verdict; ``--json FILE`` writes them. Timed here, never in a test
(``tests/test_check_speed.py`` checks that the fast path computes what the sample-by-sample one does).
"""

from __future__ import annotations

import argparse
import math
import statistics
import tempfile
import time
from pathlib import Path

from app.plumbing.measurement import start as start_measurement
from app.plumbing.measurement import write_measurement
from app.plumbing.options import UsageError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--waypoints", type=int, default=10000, metavar="N",
                        help="points of the generated mission (default 10000)")
    parser.add_argument("--mission", default=None, metavar="FILE", help="check this mission file instead")
    parser.add_argument("--controller", default="slung", choices=("slung", "baseline", "shaped"))
    parser.add_argument("--repeat", type=int, default=3, metavar="K", help="timed runs (default 3)")
    parser.add_argument("--json", default=None, metavar="FILE", help="write the figures to FILE")


def waypoint_mission(n: int) -> str:
    """A hanging-start mission through ``n`` waypoints 7.9 mm apart on a 0.5 m circle."""
    pts = [[round(0.5 * math.cos(2 * math.pi * i / 400), 5), round(0.5 * math.sin(2 * math.pi * i / 400), 5), 1.2]
           for i in range(n)]
    return (f'[scenario]\ndescription = "{n} waypoints (slung benchmark check)"\ninitial = "hanging"\n'
            f"load_start_m = {pts[0]}\n[mission]\nstart = \"hanging\"\n[mission.geofence]\n"
            "min_m = [-2.0, -2.0, -0.2]\nmax_m = [2.0, 2.0, 2.5]\n[mission.reference]\nkind = \"waypoints\"\n"
            f"points_m = {pts}\nmax_speed_m_s = 0.4\nmax_acc_m_s2 = 1.0\nstop_s = 0.0\n")


def run(args: argparse.Namespace) -> int:
    started = start_measurement()
    from sim.scenarios.mission_check import check_mission_file

    if args.repeat < 1:
        raise UsageError(f"--repeat {args.repeat}: must be >= 1")
    if args.mission is None and not 2 <= args.waypoints <= 200_000:
        raise UsageError(f"--waypoints {args.waypoints}: must be within 2..200000")
    with tempfile.TemporaryDirectory(prefix="slung-bench-check-") as tmp:
        path = Path(args.mission) if args.mission else Path(tmp) / f"waypoints-{args.waypoints}.toml"
        if args.mission is None:
            path.write_text(waypoint_mission(args.waypoints))
        walls = []
        mc = None
        for k in range(args.repeat):
            t0 = time.perf_counter()
            mc = check_mission_file(path, args.controller)
            walls.append(time.perf_counter() - t0)
            print(f"run {k + 1}: {walls[-1]:.3f} s", flush=True)
    label = args.mission or f"{args.waypoints} waypoints"
    med = statistics.median(walls)
    print(f"slung check {label} ({args.controller}): median {med:.3f} s over {len(walls)} run(s), "
          f"flight plan about {mc.plan_time_s:.0f} s; verdict {'OK' if mc.ok else f'REFUSED ({len(mc.problems)} problems)'}")
    write_measurement(args.json, {"mission": str(label), "controller": args.controller, "wall_s": walls,
                                  "median_s": med, "ok": mc.ok, "problems": mc.problems,
                                  "plan_time_s": mc.plan_time_s}, "benchmark check", started)
    return 0
