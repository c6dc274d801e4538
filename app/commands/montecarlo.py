"""``slung montecarlo SCENARIO``: robustness of the flight code over random plants.

The ranges come from the scenario's ``[montecarlo.ranges]`` or ``--range KEY=xLO:HI`` (a
factor of what ``[flight]`` believes) / ``--range KEY=LO:HI`` (an offset from it), flags
replacing the table key by key (see :mod:`sim.scenarios.montecarlo`); the flight code keeps its
configuration. A run succeeds when it completes within ``--max-rms-m`` and
``--max-swing-deg``. Prints the success rate, error percentiles and each failure with its
reason and drawn values, writes them with ``--json FILE``; a progress bar runs on stderr.
``--cluster tcp://HOST:PORT`` runs them on an existing Dask distributed scheduler and its
workers instead of local processes. Exit code 0 when every run succeeded.

``--vehicles SCENARIO...``: the campaign over vehicles (:mod:`sim.scenarios.vehicle_campaign`):
the vehicle drawn as labs' vehicles differ, the same draws flown by each of ``--controllers``,
each run's outcome success / safe refusal / failure / unsafe, and the verdict per scenario
(exit code 0 when every scenario meets it).
"""

from __future__ import annotations

import argparse
import sys

from app.core.flight_config import Controller
from app.plumbing.measurement import start as start_measurement
from app.plumbing.measurement import write_measurement
from app.plumbing.options import UsageError, check_option


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", nargs="+", help="built-in scenario name or path to a .toml file (several with "
                        "--vehicles)")
    parser.add_argument("--runs", type=int, default=None, help="number of random runs (default: [montecarlo] runs, else 20)")
    parser.add_argument("--json", default=None, metavar="FILE", help="write the summary (with every run) to FILE")
    parser.add_argument("--seed", type=int, default=None, help="base seed; run i uses seed + i (default: [montecarlo] seed, else 0)")
    parser.add_argument("--controller", choices=[c.value for c in Controller], default=None,
                        help="slung: the paper's law (default); baseline: the load-unaware PX4 cascade; shaped: that "
                             "cascade with a ZV input shaper and the cable feed-forward (not with --vehicles: "
                             "--controllers)")
    parser.add_argument("--jobs", type=int, default=1, help="worker processes (default 1)")
    parser.add_argument("--duration", type=float, default=None, help="simulated time limit per run [s]")
    parser.add_argument("--range", action="append", default=[], metavar="KEY=RANGE", dest="ranges",
                        help="draw KEY uniformly: xLO:HI times what [flight] believes, LO:HI added to it, or =LO:HI "
                             "the values themselves (e.g. load.mass_kg=x0.7:1.3, disturbance.thrust_bias_n=0:0.25, "
                             "mocap.latency_s==0.005:0.03); repeatable")
    parser.add_argument("--max-rms-m", type=float, default=None,
                        help="success needs the rms load error <= this [m] (default: [montecarlo], else 0.02)")
    parser.add_argument("--max-swing-deg", type=float, default=None,
                        help="success needs the max swing <= this [deg] (default: [montecarlo], else 10)")
    parser.add_argument("--cluster", default=None, metavar="ADDRESS",
                        help="run on the Dask scheduler at ADDRESS (e.g. tcp://10.0.0.5:8786) instead of local processes")
    parser.add_argument("--cluster-timeout", type=float, default=None, metavar="S",
                        help="how long to wait for the --cluster scheduler and its first worker [s] (default 10)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--vehicles", action="store_true",
                        help="the campaign over vehicles: draw the vehicle as labs differ (rate-loop gains, motor "
                             "time constants, mocap latency and rate, mass, thrust curve, drag, gyro noise, a load "
                             "occlusion) and fly the same draws with every --controllers; see "
                             "sim.scenarios.vehicle_campaign")
    parser.add_argument("--controllers", default=None, metavar="LIST",
                        help="with --vehicles: the controllers flown on the same draws (default slung,baseline,shaped)")


def _fmt_drawn(d) -> str:
    if not d:
        return "-"
    return ", ".join(f"{k} {v:.4g}" for k, v in d.items())


def run(args) -> int:
    started = start_measurement()
    from sim.scenarios.montecarlo import run_montecarlo
    from sim.scenarios.loader import parse_range_flag

    if args.cluster_timeout is not None:
        try:
            check_option("--cluster-timeout", args.cluster_timeout, lo=0.0)
        except UsageError as e:
            print(f"slung montecarlo: {e}", file=sys.stderr)
            return 2
    if args.vehicles:
        if args.controller is not None:
            print(f"slung montecarlo: --controller {args.controller} is not flown by --vehicles, which flies every "
                  f"controller of --controllers on the same draws: use --controllers {args.controller}", file=sys.stderr)
            return 2
        return _run_vehicles(args, started)
    if args.controllers is not None:
        print(f"slung montecarlo: --controllers {args.controllers} is for the campaign over vehicles (--vehicles); "
              "one campaign flies one --controller", file=sys.stderr)
        return 2
    args.controller = args.controller or Controller.SLUNG.value
    if len(args.scenario) != 1:
        print(f"slung montecarlo: one scenario at a time ({len(args.scenario)} given); several only with --vehicles",
              file=sys.stderr)
        return 2
    try:
        ranges = [parse_range_flag(t) for t in args.ranges]
        s = run_montecarlo(args.scenario[0], args.runs, args.controller, args.seed, args.jobs, args.duration,
                           progress=not args.no_progress, cluster=args.cluster, cluster_timeout_s=args.cluster_timeout, ranges=ranges,
                           max_rms_m=args.max_rms_m, max_swing_deg=args.max_swing_deg)
    except ValueError as e:
        print(f"slung montecarlo: {e}", file=sys.stderr)
        return 2
    sm = s["success_means"]
    print(f"scenario {s['scenario']}, controller {s['controller']}, {s['runs']} runs: success rate {s['success_rate']:.0%} "
          f"(completed, rms <= {sm['max_rms_m']:g} m, swing <= {sm['max_swing_deg']:g} deg); "
          f"completed {s['completed_rate']:.0%}")
    print("  ranges: " + ", ".join(f"{r['key']} {r['range']} of {r['reference']:g} ({r['reference_from']}) = "
                                   f"{r['min']:.4g}..{r['max']:.4g}" for r in s["ranges"]))
    for k in ("rms_err_m", "max_err_m", "max_swing_deg", "bhat_abs_err_n"):
        v = s[k]
        if v:
            print(f"  {k:16s} " + "  ".join(f"{q} {x:.4g}" for q, x in v.items()) + "  (completed runs)")
    if s["failures"]:
        print("  failures: " + "; ".join(f"{k} x{n}" for k, n in s["failures"].items()))
        for f in s["failure_list"]:
            print(f"    run {f['run']}: {f['class']}: {f['reason']} [{_fmt_drawn(f['drawn'])}]")
    print(f"  wall time {s['wall_time_s']:.1f} s")
    write_measurement(args.json, s, "montecarlo", started)
    return 0 if s["success_rate"] == 1.0 else 1


def _run_vehicles(args, started: dict) -> int:
    from sim.scenarios.loader import parse_range_flag
    from sim.scenarios.vehicle_campaign import report_lines, run_vehicle_campaign

    try:
        ranges = [parse_range_flag(t) for t in args.ranges]
        text = "slung,baseline,shaped" if args.controllers is None else args.controllers
        controllers = tuple(c.strip() for c in text.split(",") if c.strip())
        s = run_vehicle_campaign(args.scenario, args.runs if args.runs is not None else 100, controllers,
                                 args.seed if args.seed is not None else 0, args.jobs, args.duration, ranges,
                                 progress=not args.no_progress, cluster=args.cluster, max_rms_m=args.max_rms_m,
                                 max_swing_deg=args.max_swing_deg, cluster_timeout_s=args.cluster_timeout)
    except ValueError as e:
        print(f"slung montecarlo: {e}", file=sys.stderr)
        return 2
    for line in report_lines(s):
        print(line)
    write_measurement(args.json, s, "montecarlo vehicles", started)
    return 0 if s["ok"] else 1
