"""``slung check MISSION.toml``: validate a mission before it flies (:mod:`sim.scenarios.mission_check`).

MISSION is a mission file (the scenario format of :mod:`sim.scenarios.loader`) or a built-in name.
Prints the mission, the geofence, the reference's peak speed, acceleration, tilt and tension,
the planned flight time against the battery, and every reason to refuse it, one per line
(``refused: ...``, the lines ``slung fly`` prints when it refuses before arming). Each bad field is
one line naming the field, its value and the reason (every table is checked, so one bad field
does not hide a bad field of another table). Exit code 0 ok, 2 refused or bad input.
"""

from __future__ import annotations

import argparse
import sys

from app.core.flight_config import Controller
from app.plumbing.jsonsafe import write_json


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("mission", metavar="MISSION.toml", help="mission file (scenario format) or built-in name")
    parser.add_argument("--controller", choices=tuple(c.value for c in Controller), default=Controller.SLUNG.value,
                        help="the controller the mission will be flown with (default slung)")
    parser.add_argument("--json", default=None, metavar="FILE", help="write the check as JSON")
    parser.add_argument("--lab", metavar="FILE", default=None,
                        help="the lab file (default ./slung.toml, else ~/.config/slung/slung.toml), as slung fly reads it")
    parser.add_argument("--no-lab", action="store_true", help="read no lab file")


def run(args) -> int:
    from sim.scenarios.mission_check import MissionFieldErrors, check_mission_file

    from app.plumbing.labfile import find_lab, read_lab

    try:
        lab = read_lab(find_lab(args.lab, args.no_lab))
        mc = check_mission_file(args.mission, args.controller, lab)
    except MissionFieldErrors as e:
        for line in e.errors:
            print(f"slung check: {line}", file=sys.stderr)
        return 2
    except ValueError as e:
        print(f"slung check: {e}", file=sys.stderr)
        return 2
    print("\n".join(mc.lines))
    write_json(args.json, {"mission": mc.label, "ok": mc.ok, "problems": mc.problems, "peaks": mc.peaks,
                           "geofence": mc.geofence, "plan_time_s": mc.plan_time_s, "endurance_s": mc.endurance_s,
                           "law_scale": mc.law_scale})
    return 0 if mc.ok else 2
