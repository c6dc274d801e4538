"""The ``slung`` command. Thin: it parses arguments, then calls library functions.

Each subcommand lives in its own module exposing ``add_arguments(parser)`` and
``run(args) -> int``; a module is imported (by :func:`command_module`, plain import statements)
only when its subcommand runs, so the CLI starts fast and a heavy dependency of one subcommand
never slows another.

Bad input is one line on stderr and exit code 2, never a traceback: output paths
(``--json``, ``--out``, ``--stats-json``) are checked here before any command runs, and a
command's own argument checks raise :class:`app.plumbing.options.UsageError`, printed here.
"""

from __future__ import annotations

import argparse
import sys

#: subcommand -> one-line help (the module is :func:`command_module`)
SUBCOMMANDS: dict[str, str] = {
    "paper": "reproduce the paper's Sec. VII simulation (Fig. 2)",
    "simulate": "fly a scenario in simulated time through the flight code",
    "montecarlo": "Monte Carlo robustness runs of a scenario",
    "fly": "fly a mission: pre-flight report, confirmation, the flight, its log",
    "bench": "the whole application against the bench: slung sim + slung bridge + slung fly",
    "faults": "the fault campaign on the bench: each fault injected, its outcome checked",
    "soak": "endurance: a long bench hover measured for memory growth, loop timing drift, log rate",
    "sim": "run the simulator in real time with PX4-like MAVLink and mocap endpoints",
    "bridge": "stream Qualisys (QTM) 6D data onto zenoh",
    "benchmark": "measure speed targets and print the figures",
    "review": "review a flight log: tables, figures, HTML report, CSV",
    "replay": "re-run a flight log's inputs through the flight code and compare",
    "check": "validate a mission file before flight (fields, geofence, feasibility, battery)",
    "doctor": "is this computer ready to fly: software, clock, real time, log space, PX4, zenoh, QTM",
}


def command_module(name: str):
    """The module of subcommand ``name``, imported now (``KeyError`` for an unknown name)."""
    if name == "paper":
        from app.commands import paper as module
        return module
    if name == "simulate":
        from app.commands import simulate as module
        return module
    if name == "montecarlo":
        from app.commands import montecarlo as module
        return module
    if name == "fly":
        from app.commands import fly as module
        return module
    if name == "bench":
        from app.commands import bench as module
        return module
    if name == "faults":
        from app.commands import faults as module
        return module
    if name == "soak":
        from app.commands import soak as module
        return module
    if name == "sim":
        from app.commands import sim as module
        return module
    if name == "bridge":
        from mocap_bridge import cli as module
        return module
    if name == "benchmark":
        from app.commands import benchmark as module
        return module
    if name == "review":
        from app.commands import review as module
        return module
    if name == "replay":
        from app.commands import replay as module
        return module
    if name == "check":
        from app.commands import check as module
        return module
    if name == "doctor":
        from app.commands import doctor as module
        return module
    raise KeyError(name)


def _top_help() -> str:
    width = max(len(k) for k in SUBCOMMANDS)
    lines = ["usage: slung COMMAND [options]", "", "commands:"]
    lines += [f"  {name:<{width}}  {text}" for name, text in SUBCOMMANDS.items()]
    lines += ["", "'slung COMMAND --help' describes a command's options; 'slung --version' prints the version "
              "and commit."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_top_help())
        return 0 if argv else 2
    if argv[0] in ("--version", "-V"):
        from app.plumbing.version import version_line

        print(version_line())
        return 0
    name, rest = argv[0], argv[1:]
    if name not in SUBCOMMANDS:
        print(f"slung: unknown command {name!r}\n\n{_top_help()}", file=sys.stderr)
        return 2
    text = SUBCOMMANDS[name]
    module = command_module(name)
    parser = argparse.ArgumentParser(prog=f"slung {name}", description=text)
    module.add_arguments(parser)
    args = parser.parse_args(rest)
    from app.plumbing.options import UsageError, check_output_options

    try:
        # Output paths first: a typo there must not cost the whole run it would have saved.
        check_output_options(args)
        return int(module.run(args) or 0)
    except UsageError as e:
        print(f"slung {name}: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
