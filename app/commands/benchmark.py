"""``slung benchmark TARGET``: speed targets measured and printed, never asserted in tests.

Each target module exposes ``add_arguments(parser)`` and ``run(args) -> int`` and prints its
figures; ``--json FILE`` writes them.
"""

from __future__ import annotations

import argparse

from app.plumbing.options import check_output_options

#: target -> one-line help (the module is :func:`target_module`)
TARGETS: dict[str, str] = {
    "controller": "one full control step (law, estimator, input map, attitude layer)",
    "tick": "FlightComputer.step over recorded paper-circle and liftoff runs: median, p99",
    "sim": "simulated seconds per wall second; --batch N for vectorized vehicle steps",
    "mocap": "QTM server -> qtm-rt -> bridge -> zenoh latency and delivery",
    "loop": "MAVSDK body-rate setpoint stream into `slung sim`: rate, jitter, misses",
    "bench": ("the whole bench flying (sim, bridge, app): mocap-to-setpoint latency, "
              "loop jitter, overruns, sim deadline misses, CPU per process"),
    "check": "slung check on a long waypoint mission (default 10000 points): wall time",
    "closedloop": ("run_scenario on hover, bench, liftoff, paper-circle: simulated s per wall and per CPU s "
                   "(target >= 60x per core)"),
    "recorder": "the flight recorder at the control rate: tick() cost, writer CPU, data rate, loop lateness",
}


def target_module(name: str):
    """The module of benchmark target ``name`` (:mod:`app.benchmarks`), imported now."""
    if name == "controller":
        from app.benchmarks import controller as module
        return module
    if name == "tick":
        from app.benchmarks import tick as module
        return module
    if name == "sim":
        from app.benchmarks import sim as module
        return module
    if name == "mocap":
        from app.benchmarks import mocap as module
        return module
    if name == "loop":
        from app.benchmarks import loop as module
        return module
    if name == "bench":
        from app.benchmarks import bench as module
        return module
    if name == "check":
        from app.benchmarks import check as module
        return module
    if name == "closedloop":
        from app.benchmarks import closedloop as module
        return module
    if name == "recorder":
        from app.benchmarks import recorder as module
        return module
    raise KeyError(name)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    # A positional + REMAINDER (not subparsers): a subparser's REMAINDER refuses a first
    # argument that looks like an option, so `slung benchmark mocap --json F` failed.
    parser.add_argument("target", choices=list(TARGETS), metavar="TARGET",
                        help="; ".join(f"{name}: {text}" for name, text in TARGETS.items()))
    # Options are parsed by the target itself (`slung benchmark TARGET --help`).
    parser.add_argument("rest", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)


def run(args: argparse.Namespace) -> int:
    module = target_module(args.target)
    parser = argparse.ArgumentParser(prog=f"slung benchmark {args.target}", description=TARGETS[args.target])
    module.add_arguments(parser)
    target_args = parser.parse_args(args.rest)
    check_output_options(target_args)  # before the measurement, not after it
    return int(module.run(target_args) or 0)
