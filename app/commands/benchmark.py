"""``slung benchmark TARGET``: speed targets measured and printed, never asserted in tests.

Each target module exposes ``add_arguments(parser)`` and ``run(args) -> int`` and prints its
figures; ``--json FILE`` writes them.
"""

from __future__ import annotations

import argparse
import importlib

from app.commands.common import check_output_options

#: target -> (module, one-line help)
TARGETS: dict[str, tuple[str, str]] = {
    "controller": ("app.benchmarks.controller", "one full control step (law, estimator, input map, attitude layer)"),
    "sim": ("sim.benchmark", "simulated seconds per wall second; --batch N for vectorized vehicle steps"),
    "mocap": ("mocap_bridge.benchmark", "QTM server -> qtm-rt -> bridge -> zenoh latency and delivery"),
    "loop": ("sim.bench_loop", "MAVSDK body-rate setpoint stream into `slung sim`: rate, jitter, misses"),
    "bench": ("app.benchmarks.bench", "the whole bench flying (sim, bridge, app): mocap-to-setpoint latency, "
                                      "loop jitter, overruns, sim deadline misses, CPU per process"),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    # A positional + REMAINDER (not subparsers): a subparser's REMAINDER refuses a first
    # argument that looks like an option, so `slung benchmark mocap --json F` failed.
    parser.add_argument("target", choices=list(TARGETS), metavar="TARGET",
                        help="; ".join(f"{name}: {text}" for name, (_, text) in TARGETS.items()))
    # Options are parsed by the target itself (`slung benchmark TARGET --help`).
    parser.add_argument("rest", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)


def run(args: argparse.Namespace) -> int:
    module = importlib.import_module(TARGETS[args.target][0])
    parser = argparse.ArgumentParser(prog=f"slung benchmark {args.target}", description=TARGETS[args.target][1])
    module.add_arguments(parser)
    target_args = parser.parse_args(args.rest)
    check_output_options(target_args)  # before the measurement, not after it
    return int(module.run(target_args) or 0)
