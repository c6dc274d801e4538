"""``slung faults [--json FILE] [--only NAME[,NAME]] [--list]``: the fault campaign on the bench.

Each fault flies the bench mission once on a fresh bench and is judged from the outside; the
faults, their expected outcomes and the verdicts are :mod:`app.benchmarks.fault_campaign`.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from app.benchmarks.fault_campaign import BY_NAME, FAULTS, SWAMPED_MISS_PCT, FaultCase, format_table, run_fault
from app.plumbing.measurement import start as start_measurement
from app.plumbing.measurement import write_measurement
from app.plumbing.options import UsageError
from sim.bench.rig import REPO


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", metavar="FILE", help="write every fault's result to FILE")
    parser.add_argument("--only", metavar="NAME[,NAME]", help="run these faults only (comma list; --list names them)")
    parser.add_argument("--list", action="store_true", help="print the faults with their expected outcomes and exit")
    parser.add_argument("--mission", default="bench", help="scenario flown (default bench)")
    parser.add_argument("--log-dir", default=str(REPO / "flight_logs"), metavar="DIR",
                        help="parent of the campaign's folder (default: the repository's flight_logs)")


def select(only: str | None) -> list[FaultCase]:
    """The faults ``--only`` names (all without it); UsageError naming an unknown one."""
    if not only:
        return list(FAULTS)
    names = [n.strip() for n in only.split(",") if n.strip()]
    bad = [n for n in names if n not in BY_NAME]
    if bad or not names:
        raise UsageError(f"--only {only!r}: unknown fault {', '.join(bad) or '(none given)'} (slung faults --list)")
    return [BY_NAME[n] for n in names]


def run(args: argparse.Namespace) -> int:
    cases = select(args.only)
    if args.list:
        for c in cases:
            print(f"{c.name:22s} {c.what}\n{'':22s}   expected: {c.expect_text}")
        return 0
    from sim.scenarios.loader import load_scenario

    try:
        load_scenario(args.mission)
    except ValueError as e:
        raise UsageError(str(e)) from None
    top = Path(args.log_dir) / f"faults-{time.strftime('%Y%m%d-%H%M%S')}"
    started = start_measurement()
    results = []
    for i, c in enumerate(cases):
        print(f"slung faults: [{i + 1}/{len(cases)}] {c.name}: {c.what}", flush=True)
        r = run_fault(c, top / c.name, args.mission)
        if not r["passed"] and (r.get("sim_deadline_miss_pct") or 0.0) > SWAMPED_MISS_PCT:
            print(f"slung faults:   failed with the simulator missing {r['sim_deadline_miss_pct']:.1f} % of its "
                  f"deadlines (> {SWAMPED_MISS_PCT} %: the machine is swamped); once more", flush=True)
            first = r
            r = run_fault(c, top / f"{c.name}.retry", args.mission)
            r["first_attempt"] = {k: first[k] for k in ("outcome", "reason", "problems", "sim_deadline_miss_pct")}
        results.append(r)
        print(f"slung faults:   {'PASS' if r['passed'] else 'FAIL'} {r['outcome']}, max err "
              f"{format(r['max_err_m'], '.3f') if isinstance(r['max_err_m'], (int, float)) else '-'} m; {r['reason'] or 'no failsafe'}"
              + ("" if r["passed"] else f"; problems: {'; '.join(r['problems'])}"), flush=True)
        if args.json:
            write_measurement(args.json, {"mission": args.mission, "faults": results}, "faults", started)
    print(format_table(results))
    n = sum(r["passed"] for r in results)
    print(f"slung faults: {n}/{len(results)} passed; logs in {top}")
    return 0 if n == len(results) else 1
