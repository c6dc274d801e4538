"""``slung replay LOG.mcap [--set flight.k_b=20 ...]``: would the same code do the same again?

Re-runs the recorded mocap frames and vehicle status of every tick through a fresh flight
computer built from the log's recorded configuration, at the recorded tick times, and prints
the largest difference from the recorded setpoints per channel (value, time, phase), the first
tick over the tolerance and where the phase sequences diverge (:mod:`app.flightlog.replay`).
The replay is open loop: the recorded vehicle motion is fed back whatever the replayed
setpoints are, so after a change (``--set``) the differences show the change's first effect,
not the flight it would have flown. Exit code 0 when identical within the tolerance, 1 when
different, 2 on bad input.
"""

from __future__ import annotations

import argparse
import sys

from app.plumbing.jsonsafe import write_json


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", metavar="LOG.mcap", help="flight log to replay")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="change the configuration, e.g. flight.k_b=20, flight.gains.di_time_s=0.4, "
                             "mission.profile.settle_s=1 (repeatable)")
    parser.add_argument("--tolerance", type=float, default=None, help="largest difference counted as equal")
    parser.add_argument("--json", default=None, metavar="FILE", help="write the report as JSON")


def run(args) -> int:
    from app.flightlog import LogReadError, read_log
    from app.flightlog.replay import REPLAY_TOLERANCE, ConfigError, format_replay, parse_set, replay

    try:
        log = read_log(args.log)
        overrides = parse_set(args.set)
        tol = REPLAY_TOLERANCE if args.tolerance is None else args.tolerance
        if not tol >= 0:
            raise ConfigError(f"--tolerance must be >= 0, got {args.tolerance}")
        res = replay(log, overrides, tolerance=tol)
    except (LogReadError, ConfigError) as e:
        print(f"slung replay: {e}", file=sys.stderr)
        return 2
    print(format_replay(res))
    write_json(args.json, res.as_dict())
    return 0 if res.identical else 1
