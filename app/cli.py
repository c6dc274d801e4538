"""The ``slung`` command. Thin: it parses arguments, then calls library functions.

Each subcommand lives in its own module exposing ``add_arguments(parser)`` and
``run(args) -> int``; modules are imported only when their subcommand runs, so the CLI starts
fast and a heavy dependency of one subcommand never slows another.

Bad input is one line on stderr and exit code 2, never a traceback: output paths
(``--json``, ``--out``, ``--stats-json``) are checked here before any command runs, and a
command's own argument checks raise :class:`app.commands.common.UsageError`, printed here.
"""

from __future__ import annotations

import argparse
import importlib
import sys

#: subcommand -> (module, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "paper": ("app.commands.paper", "reproduce the paper's Sec. VII simulation (Fig. 2)"),
    "simulate": ("app.commands.simulate", "fly a scenario in simulated time through the flight code"),
    "montecarlo": ("app.commands.montecarlo", "Monte Carlo robustness runs of a scenario"),
    "fly": ("app.commands.fly", "fly a mission: pre-flight report, confirmation, the flight, its log"),
    "bench": ("app.commands.bench", "the whole application against the bench: slung sim + slung bridge + slung fly"),
    "faults": ("app.commands.faults", "the fault campaign on the bench: each fault injected, its outcome checked"),
    "soak": ("app.commands.soak", "endurance: a long bench hover measured for memory growth, loop timing drift, log rate"),
    "sim": ("sim.cli", "run the simulator in real time with PX4-like MAVLink and mocap endpoints"),
    "bridge": ("mocap_bridge.cli", "stream Qualisys (QTM) 6D data onto zenoh"),
    "benchmark": ("app.commands.benchmark", "measure speed targets and print the figures"),
    "review": ("app.commands.review", "review a flight log: tables, figures, HTML report, CSV"),
    "replay": ("app.commands.replay", "re-run a flight log's inputs through the flight code and compare"),
    "check": ("app.commands.check", "validate a mission file before flight (fields, geofence, feasibility, battery)"),
}


def _top_help() -> str:
    width = max(len(k) for k in SUBCOMMANDS)
    lines = ["usage: slung COMMAND [options]", "", "commands:"]
    lines += [f"  {name:<{width}}  {text}" for name, (_, text) in SUBCOMMANDS.items()]
    lines += ["", "'slung COMMAND --help' describes a command's options."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_top_help())
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in SUBCOMMANDS:
        print(f"slung: unknown command {name!r}\n\n{_top_help()}", file=sys.stderr)
        return 2
    module_name, text = SUBCOMMANDS[name]
    module = importlib.import_module(module_name)
    parser = argparse.ArgumentParser(prog=f"slung {name}", description=text)
    module.add_arguments(parser)
    args = parser.parse_args(rest)
    from app.commands.common import UsageError, check_output_options

    try:
        # Output paths first: a typo there must not cost the whole run it would have saved.
        check_output_options(args)
        return int(module.run(args) or 0)
    except UsageError as e:
        print(f"slung {name}: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
