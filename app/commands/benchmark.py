"""``slung benchmark TARGET``: speed targets measured and printed, never asserted in tests.

Each target module exposes ``add_arguments(parser)`` and ``run(args) -> int`` and prints its
figures; ``--json FILE`` writes them.
"""

from __future__ import annotations

import argparse
import importlib

#: target -> (module, one-line help)
TARGETS: dict[str, tuple[str, str]] = {
    "controller": ("app.benchmarks.controller", "one full control step (law, estimator, input map, attitude layer)"),
    "sim": ("sim.benchmark", "simulated seconds per wall second; --batch N for vectorized vehicle steps"),
    "mocap": ("mocap_bridge.benchmark", "QTM server -> qtm-rt -> bridge -> zenoh latency and delivery"),
    "loop": ("sim.bench_loop", "MAVSDK body-rate setpoint stream into `slung sim`: rate, jitter, misses"),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="target", required=True, metavar="TARGET")
    for name, (module_name, text) in TARGETS.items():
        p = sub.add_parser(name, help=text, description=text)
        p.set_defaults(_module=module_name)
        # Options are added lazily below; unknown ones are parsed by the target itself.
        p.add_argument("rest", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)


def run(args: argparse.Namespace) -> int:
    module = importlib.import_module(args._module)
    parser = argparse.ArgumentParser(prog=f"slung benchmark {args.target}", description=TARGETS[args.target][1])
    module.add_arguments(parser)
    return int(module.run(parser.parse_args(args.rest)) or 0)
