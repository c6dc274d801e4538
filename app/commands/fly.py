"""``slung fly``: fly a mission with the vehicle, from the load on the floor back to the floor
(or from a hanging start).

    slung fly hover --at X,Y,Z --duration S
    slung fly circle --center X,Y,Z --radius R --period S --laps N
    slung fly waypoints FILE.toml
    slung fly mission NAME|FILE.toml

Missions are the ``[mission]`` table of the scenario format (:mod:`sim.scenarios.loader`,
:func:`app.core.mission.mission_from_dict`): ``hover`` and ``circle`` build its
``reference`` from the flags, ``waypoints`` and ``mission`` read a file of that format (for
``waypoints`` its reference must be of kind ``waypoints``). ``--config FILE`` (same format)
gives the rest: the flight code's nominal model (``[flight]``; ``[vehicle]``/``[rotors]`` for
the identified thrust curve), the mission's start, set-down point, geofence and profile.

Sequence: connect (MAVLink, zenoh) -> pre-flight report (mocap rate and tracking of both
bodies, link and armability, battery, PX4 parameters, geofence, feasibility of the whole
mission) -> explicit confirmation (``--yes`` skips it; without a terminal on stdin the flight
is refused unless ``--yes``) -> the mission with a live status line -> the log's path and a
summary.

Exit codes: 0 mission completed, 1 not completed (a failsafe, a lost link), 2 bad input or
refused before arming.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from collections.abc import Sequence

from app.core.errors import SlungError
from app.core.mission import Start
from app.plumbing.jsonsafe import write_json

EXIT_COMPLETED = 0
EXIT_NOT_COMPLETED = 1
EXIT_REFUSED = 2

DEFAULT_MAVLINK_URL = "udpin://0.0.0.0:14540"
RATE_RANGE_HZ = (100.0, 500.0)
#: the longest the end of a flight waits for the flight log's writer to finish the file [s]
RECORDER_CLOSE_S = 30.0


class BadInput(SlungError, ValueError):
    """A bad argument or file: one line naming it, exit code 2."""


class _OneLineParser(argparse.ArgumentParser):
    """argparse errors as one line naming the bad argument (exit 2), no usage dump."""

    def error(self, message: str):  # argparse's hook
        self.exit(EXIT_REFUSED, f"{self.prog}: {message}\n")


def _one_line_errors(parser: argparse.ArgumentParser) -> None:
    def error(message: str):
        parser.exit(EXIT_REFUSED, f"{parser.prog}: {message}\n")

    parser.error = error  # the parser is built by app.cli; only its error hook changes


# ------------------------------------------------------------------------------ arguments
def add_common_arguments(parser: argparse.ArgumentParser) -> None:
    """Addresses, rate, configuration, confirmation, live view and log options."""
    from mocap_bridge import zenoh_config
    from slung_wire import keys

    a = parser.add_argument_group("addresses")
    a.add_argument("--mavlink", default=DEFAULT_MAVLINK_URL, metavar="URL",
                   help=f"MAVSDK connection URL of the autopilot (default {DEFAULT_MAVLINK_URL}; "
                        "a serial link: serial:///dev/ttyUSB0:921600)")
    a.add_argument("--autopilot-sysid", type=int, default=None, metavar="ID",
                   help="fly only the autopilot with this MAVLink system id (default: the first one seen; "
                        "another system on the link is reported, never commanded)")
    a.add_argument("--prefix", default=keys.DEFAULT_PREFIX,
                   help="zenoh key prefix of the bridge's frames (default %(default)s)")
    zenoh_config.add_arguments(parser)
    f = parser.add_argument_group("flight")
    f.add_argument("--lab", metavar="FILE", default=None,
                   help="the lab file (default ./slung.toml, else ~/.config/slung/slung.toml): the vehicle, load, "
                        "QTM latency, addresses, PX4 profile, geofence and log folder the flight code believes")
    f.add_argument("--no-lab", action="store_true", help="read no lab file")
    f.add_argument("--config", metavar="NAME|FILE",
                   help="scenario-format TOML (or built-in name): [flight] nominal model, [vehicle]/[rotors], "
                        "[mission] start, set-down, geofence and profile")
    f.add_argument("--rate", type=float, default=250.0, metavar="HZ",
                   help=f"control loop rate [Hz] (default 250, {RATE_RANGE_HZ[0]:g}..{RATE_RANGE_HZ[1]:g})")
    f.add_argument("--rt-priority", type=int, default=0, metavar="N",
                   help="run the threads on the mocap -> setpoint path (control loop, mocap intake, MAVSDK sender) "
                        "SCHED_FIFO at priority N (1..99; needs CAP_SYS_NICE; a refusal is shown and the flight "
                        "goes on at normal priority; default 0: off)")
    f.add_argument("--fixed-tick", action="store_true",
                   help="tick on the fixed-rate grid only (default: also on each mocap frame, the rate as fallback)")
    f.add_argument("--start", choices=tuple(Start), default=None,
                   help="floor: vehicle landed, load on the floor (default); hanging: in hover with the load hanging")
    f.add_argument("--setdown", metavar="X,Y", default=None,
                   help="where the load is put down, world x,y [m] (default: the config's, else 0,0)")
    f.add_argument("--set-px4-params", action="store_true",
                   help="set PX4's EKF2 parameters of the vision-only lab profile where they differ (shown before "
                        "and after; those PX4 applies after a reboot refuse this run: reboot and fly again)")
    f.add_argument("--yes", action="store_true", help="arm without asking (the pre-flight report is still printed)")
    o = parser.add_argument_group("output")
    o.add_argument("--log-dir", default="flight_logs", metavar="DIR", help="where the MCAP flight log goes (default %(default)s)")
    o.add_argument("--log-keep-gb", type=float, default=None, metavar="GB",
                   help="before the flight, remove the oldest logs of --log-dir until its logs add up to at most GB "
                        "(default: never remove any)")
    o.add_argument("--live", action="store_true", help="stream the log's channels to the Foxglove app (WebSocket)")
    o.add_argument("--live-host", default="127.0.0.1", help="Foxglove live view bind address (default %(default)s)")
    o.add_argument("--live-port", type=int, default=8765, help="Foxglove live view port (default %(default)s)")
    # End-to-end tests only: SIGUSR1 blocks one control tick for S seconds (an app loop stall,
    # which MAVSDK's 20 Hz re-sends hide from the vehicle); not for flight.
    o.add_argument("--test-stall-on-sigusr1", type=float, default=None, metavar="S", help=argparse.SUPPRESS)
    o.add_argument("--json", metavar="FILE", help="write the flight summary (outcome, figures, log path) as JSON")
    o.add_argument("--status-period", type=float, default=0.5, metavar="S",
                   help="live status line period [s] (default %(default)s; 0: off)")
    o.add_argument("--connect-timeout", type=float, default=20.0, metavar="S",
                   help="how long the pre-flight waits for the autopilot and for mocap [s] (default %(default)s)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    _one_line_errors(parser)
    sub = parser.add_subparsers(dest="mission_kind", metavar="MISSION", parser_class=_OneLineParser)
    sub.required = True
    h = sub.add_parser("hover", help="lift the load, hold it at a point, set it down and land")
    h.add_argument("--at", required=True, metavar="X,Y,Z", help="load hold point, world frame, z up [m]")
    h.add_argument("--duration", required=True, type=float, metavar="S", help="hold time [s]")
    c = sub.add_parser("circle", help="carry the load around a horizontal circle")
    c.add_argument("--center", required=True, metavar="X,Y,Z", help="circle centre, world frame, z up [m]")
    c.add_argument("--radius", required=True, type=float, metavar="R", help="radius [m]")
    c.add_argument("--period", required=True, type=float, metavar="S", help="time of one lap [s]")
    c.add_argument("--laps", type=float, default=1.0, metavar="N", help="number of laps (default 1)")
    c.add_argument("--clockwise", action="store_true", help="clockwise seen from above (default counter-clockwise)")
    w = sub.add_parser("waypoints", help="carry the load through the waypoints of a mission file")
    w.add_argument("file", metavar="FILE.toml", help="mission file ([mission] with reference kind = \"waypoints\")")
    m = sub.add_parser("mission", help="fly the [mission] of a scenario-format file or built-in scenario as it stands")
    m.add_argument("file", metavar="NAME|FILE.toml", help="built-in scenario name or TOML file")
    for p in (h, c, w, m):
        add_common_arguments(p)


# ------------------------------------------------------------------------------ mission
def parse_vector(text: str, n: int, what: str) -> tuple[float, ...]:
    """``"1,2,3"`` -> (1.0, 2.0, 3.0); BadInput naming ``what`` otherwise."""
    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) != n:
        raise BadInput(f"{what} {text!r}: expected {n} comma-separated numbers")
    try:
        v = tuple(float(p) for p in parts)
    except ValueError:
        raise BadInput(f"{what} {text!r}: expected {n} comma-separated numbers") from None
    if not all(math.isfinite(x) for x in v):
        raise BadInput(f"{what} {text!r}: every number must be finite")
    return v


def _positive(value: float, what: str) -> float:
    if not (math.isfinite(value) and value > 0.0):
        raise BadInput(f"{what} {value!r}: must be a finite number > 0")
    return float(value)


def _read_toml(name_or_path: str, what: str) -> tuple[dict, str]:
    """(parsed table, label) of a TOML file or a built-in scenario name."""
    from sim.scenarios.loader import read_toml, scenario_path

    try:
        p = scenario_path(name_or_path)
        return read_toml(p), p.name
    except ValueError as e:
        raise BadInput(f"{what}: {e}") from None


@dataclass(frozen=True)
class FlyPlan:
    """Everything ``slung fly`` flies with, validated: the scenario (plant tables, nominal
    model, mission), the flight computer's configuration, the loop rate and the addresses."""

    scenario: object          # sim.scenarios.loader.Scenario
    flight_config: object     # app.core.flight.FlightConfig
    rate_hz: float
    mavlink_url: str
    zenoh: object             # mocap_bridge.zenoh_config.ZenohSettings
    prefix: str
    label: str                # where the mission came from, for the report
    lab: object = None        # app.plumbing.labfile.Lab: the lab file read (its path None: none)

    @property
    def mission(self):
        return self.scenario.mission


def mission_reference(args: argparse.Namespace) -> dict | None:
    """The ``[mission.reference]`` table the flags describe (None: it comes from a file)."""
    kind = args.mission_kind
    if kind == "hover":
        return {"kind": "hold", "position_m": list(parse_vector(args.at, 3, "--at")),
                "duration_s": _positive(args.duration, "--duration")}
    if kind == "circle":
        period = _positive(args.period, "--period")
        laps = _positive(args.laps, "--laps")
        return {"kind": "circle", "center_m": list(parse_vector(args.center, 3, "--center")),
                "radius_m": _positive(args.radius, "--radius"), "rev_per_s": 1.0 / period,
                "duration_s": laps * period}
    return None


def build_plan(args: argparse.Namespace) -> FlyPlan:
    """Parse and validate everything before any connection is made (BadInput names the bad
    argument or field)."""
    import dataclasses

    from app.core.mission_tables import FILE_KINDS, mission_tables, with_start
    from app.plumbing.labfile import find_lab, merge_under, read_lab
    from mocap_bridge import zenoh_config
    from slung_wire import keys
    from sim.scenarios.runner import flight_config_for
    from sim.scenarios.loader import scenario_from_dict

    # the lab file: what the flight code believes about this lab's real system (flags win)
    try:
        lab = read_lab(find_lab(getattr(args, "lab", None), getattr(args, "no_lab", False)))
    except ValueError as e:
        raise BadInput(str(e)) from None
    for name, v in lab.options.items():
        if name == "log_dir" and getattr(args, "log_dir", "flight_logs") == "flight_logs":
            args.log_dir = v
        elif name == "set_px4_params" and not getattr(args, "set_px4_params", False):
            args.set_px4_params = bool(v)
        elif name in ("zenoh_config", "autopilot_sysid", "log_keep_gb") and getattr(args, name, None) is None:
            setattr(args, name, v)

    if not (math.isfinite(args.rate) and RATE_RANGE_HZ[0] <= args.rate <= RATE_RANGE_HZ[1]):
        raise BadInput(f"--rate {args.rate:g}: must be within {RATE_RANGE_HZ[0]:g}..{RATE_RANGE_HZ[1]:g} Hz")
    if not (math.isfinite(args.status_period) and args.status_period >= 0.0):
        raise BadInput(f"--status-period {args.status_period!r}: must be >= 0")
    keep = getattr(args, "log_keep_gb", None)
    if keep is not None and not (math.isfinite(keep) and keep > 0.0):
        raise BadInput(f"--log-keep-gb {keep!r}: must be a size > 0 [GB]")
    ct = getattr(args, "connect_timeout", 20.0)
    if not (math.isfinite(ct) and 1.0 <= ct <= 300.0):
        raise BadInput(f"--connect-timeout {ct!r}: must be within 1..300 s")
    rtp = getattr(args, "rt_priority", 0)
    if not 0 <= rtp <= 99:
        raise BadInput(f"--rt-priority {rtp}: must be within 0..99 (0: off)")
    stall = getattr(args, "test_stall_on_sigusr1", None)
    if stall is not None and not (math.isfinite(stall) and 0.0 < stall <= 30.0):
        raise BadInput(f"--test-stall-on-sigusr1 {stall!r}: must be within (0, 30] s")
    if not 0 < args.live_port < 65536:
        raise BadInput(f"--live-port {args.live_port}: must be within 1..65535")
    sysid = getattr(args, "autopilot_sysid", None)
    if sysid is not None and not 1 <= sysid <= 255:
        raise BadInput(f"--autopilot-sysid {sysid}: must be a MAVLink system id within 1..255")
    if not args.mavlink or "://" not in args.mavlink:
        raise BadInput(f"--mavlink {args.mavlink!r}: expected a MAVSDK URL such as {DEFAULT_MAVLINK_URL}")
    try:
        zset = zenoh_config.settings_from_args(args, default_role="connect")
    except ValueError as e:
        raise BadInput(f"zenoh: {e}") from None

    config = _read_toml(args.config, "--config") if args.config else None
    mission_file = _read_toml(args.file, args.mission_kind) if args.mission_kind in FILE_KINDS else None
    try:
        data, label = mission_tables(args.mission_kind, config=config, mission_file=mission_file,
                                     reference=None if mission_file is not None else mission_reference(args))
        data = merge_under(lab, data)
        setdown = None if args.setdown is None else list(parse_vector(args.setdown, 2, "--setdown"))
        data = with_start(data, label, start=args.start, setdown_xy_m=setdown)
    except ValueError as e:
        raise BadInput(str(e)) from None
    name = Path(label).stem if label.endswith(".toml") else label
    try:
        scenario = scenario_from_dict(data, name=name)
        cfg = flight_config_for(scenario)
    except ValueError as e:
        raise BadInput(f"{label}: {e}") from None
    from sim.scenarios.loader import flight_refusals_of_plant_tables

    wrong = flight_refusals_of_plant_tables(scenario, label)
    band = cfg.watchdog.band_problem(float(args.rate), f"--rate {float(args.rate):g} Hz ", "lower the edge or raise --rate")
    if band is not None:
        wrong.append(f"{label}: {band}")
    if wrong:
        raise BadInput("; ".join(wrong))
    # the mission file's [link] addresses, unless a flag gave one
    link = scenario.link
    mavlink_url = link.mavlink_url if (link.mavlink_url and args.mavlink == DEFAULT_MAVLINK_URL) else args.mavlink
    prefix = link.prefix if (link.prefix and args.prefix == keys.DEFAULT_PREFIX) else args.prefix
    if link.zenoh_connect and not (args.connect or args.listen or args.zenoh_config):
        zset = dataclasses.replace(zset, connect=(link.zenoh_connect,))
    return FlyPlan(scenario=scenario, flight_config=cfg, rate_hz=float(args.rate), mavlink_url=mavlink_url,
                   zenoh=zset, prefix=prefix, label=label, lab=lab)


# ------------------------------------------------------------------------------ pre-flight report
@dataclass(frozen=True)
class Check:
    """One row of the pre-flight report. ``ok``: True pass, False fail (blocks arming),
    None information only."""

    group: str
    item: str
    value: str
    ok: bool | None = None
    note: str = ""


def mission_checks(plan: FlyPlan) -> list[Check]:
    """The mission's own rows: what it is, the geofence, and the feasibility of the whole
    mission (:func:`app.core.flight.preflight_checks`)."""
    from app.core.flight_config import force_estimate_flown
    from app.core.health import WATCHDOG_OFF
    from sim.scenarios.mission_check import mission_problems

    m = plan.mission
    bare = not plan.flight_config.has_load
    lab = plan.lab
    rows = [Check("mission", "source", plan.label),
            Check("mission", "lab file", str(lab.path) if lab is not None and lab.path is not None else
                  "none (./slung.toml, ~/.config/slung/slung.toml or --lab FILE: the lab's vehicle, load, QTM, "
                  "addresses)"),
            Check("mission", "load", "no load (a bare vehicle): the vehicle tracks the reference; no slung-load law, "
                  "identification, cable or load failsafes" if bare else
                  f"{plan.flight_config.system.load_mass_kg:g} kg on {plan.flight_config.system.cable_length_m:g} m"),
            *([Check("mission", "force estimate", "on: the horizontal force on vehicle and load (wind, a draught) is "
                     "estimated and removed ([flight] force_estimate)")]
              if force_estimate_flown(plan.flight_config) else []),
            *([] if bare or plan.flight_config.watchdog.enabled else [Check("mission", "health watchdog", WATCHDOG_OFF)]),
            Check("mission", "start", m.start),
            Check("mission", "reference", _describe_reference(m)),
            Check("mission", "tracking time", f"{m.track_duration_s:.1f} s"),
            Check("mission", "set-down", ("none (no load): lands below the end of the reference" if bare else
                                          f"({m.setdown_xy_m[0]:+.2f}, {m.setdown_xy_m[1]:+.2f}) m")
                  if m.land_after else "none (hover at the end)")]
    gf = m.geofence
    rows.append(Check("geofence", "box", f"x {gf.min_m[0]:+.2f}..{gf.max_m[0]:+.2f}, y {gf.min_m[1]:+.2f}..{gf.max_m[1]:+.2f}, "
                      f"z {gf.min_m[2]:+.2f}..{gf.max_m[2]:+.2f} m"))
    from app.core.flight import preflight_report

    pre = preflight_report(m, plan.flight_config)
    if pre[1] is not None:  # the slung-load law: the length and time scales preflight chose
        rows.append(Check("controller", "law scales", f"L {pre[1].length_m:.4g} m, tau {pre[1].time_s:.4g} s",
                          pre[1].ok or None, pre[1].describe()))
    failures = mission_problems(plan.scenario, plan.flight_config, pre)  # the lines `slung check` prints
    if failures:
        rows += [Check("feasibility", "mission", "refused", False, r) for r in failures]
    else:
        s = plan.flight_config.system
        rows.append(Check("feasibility", "mission", "feasible", True,
                          f"reference, geofence, thrust and tilt over {m.track_duration_s:.1f} s "
                          f"(M {s.vehicle_mass_kg:g} kg, no load)" if bare else
                          f"reference, geofence, tension, thrust and tilt over {m.track_duration_s:.1f} s "
                          f"(M {s.vehicle_mass_kg:g} kg, m {s.load_mass_kg:g} kg, d {s.cable_length_m:g} m)"))
    return rows


def _describe_reference(m) -> str:
    r = m.reference
    kind = m.reference_kind
    if kind == "hold":
        p = r.sample(0.0).pos_m
        return f"hold at ({p[0]:+.2f}, {p[1]:+.2f}, {p[2]:+.2f}) m"
    if kind == "circle":
        c = r.center_m
        return (f"circle r {r.radius_m:.2f} m around ({c[0]:+.2f}, {c[1]:+.2f}, {c[2]:+.2f}) m, "
                f"{r.period_s:.1f} s per lap, {m.track_duration_s / r.period_s:.3g} lap(s)")
    if kind == "waypoints":
        n = len(getattr(r, "points_m", getattr(r, "points", [])))
        return f"waypoints ({n} points)" if n else "waypoints"
    if kind == "legs":
        return f"{len(r.legs)} legs over {r.duration_s:.1f} s"
    return kind


def format_table(rows: Sequence[Check]) -> str:
    """The report as an aligned text table: group, item, value, status, note."""
    mark = {True: "ok", False: "FAIL", None: ""}
    cols = [("check", [r.group for r in rows]), ("item", [r.item for r in rows]),
            ("value", [r.value for r in rows]), ("status", [mark[r.ok] for r in rows]), ("note", [r.note for r in rows])]
    widths = [max(len(h), *(len(v) for v in vals)) if vals else len(h) for h, vals in cols]
    widths[-1] = 0  # the note runs to the end of the line
    def line(cells):
        return "  ".join(c.ljust(w) for c, w in zip(cells, widths, strict=False)).rstrip()
    out = [line([h for h, _ in cols]), line(["-" * w if w else "----" for w in widths])]
    prev = None
    for r in rows:
        out.append(line([r.group if r.group != prev else "", r.item, r.value, mark[r.ok], r.note]))
        prev = r.group
    return "\n".join(out)


def report_passes(rows: Sequence[Check]) -> bool:
    return not any(r.ok is False for r in rows)


def confirm(prompt: str, *, yes: bool, stdin=None, stdout=None) -> tuple[bool, str]:
    """(go, why). ``--yes`` goes; otherwise stdin must be a terminal and the operator types
    ``yes``. No terminal (a pipe, /dev/null, CI) refuses: nothing arms by accident."""
    stdin = sys.stdin if stdin is None else stdin
    stdout = sys.stdout if stdout is None else stdout
    if yes:
        return True, "--yes"
    if stdin is None or stdin.closed or not stdin.isatty():
        return False, "no terminal on stdin to confirm arming: run with --yes to arm without asking"
    stdout.write(f"{prompt} [type 'yes' to arm, anything else refuses]: ")
    stdout.flush()
    answer = stdin.readline()
    if answer.strip().lower() == "yes":
        return True, "operator confirmed"
    return False, f"operator answered {answer.strip()!r}: not armed"


# ------------------------------------------------------------------------------ status line
def format_status(s: dict) -> str:
    """One live status line from the runtime's status dict (missing fields shown as '-'):
    phase and the time in it (in tracking: of the mission's tracking time), load error [m], tension [N], b_hat [N], setpoint rate [Hz], mocap rate [Hz] and
    age [ms], link."""
    def f(key, fmt):
        v = s.get(key)
        if v is None or (isinstance(v, float) and not math.isfinite(v)):
            return "-"
        return fmt.format(v)
    ps, ts = s.get("phase_s"), s.get("track_s")
    prog = ""
    if isinstance(ps, (int, float)) and math.isfinite(ps):
        prog = (f" {ps:5.1f}/{ts:.1f}s" if s.get("phase") == "track" and isinstance(ts, (int, float))
                and math.isfinite(ts) else f" {ps:5.1f}s")
    return (f"t={f('t_s', '{:7.2f}')}s {f('phase', '{:<13s}')}{prog} err={f('load_err_m', '{:.3f}')}m "
            f"T={f('tension_n', '{:.2f}')}N b_hat={f('b_hat_n', '{:+.3f}')}N sp={f('setpoint_rate_hz', '{:.0f}')}Hz "
            f"mocap={f('mocap_rate_hz', '{:.0f}')}Hz age={f('mocap_age_ms', '{:.1f}')}ms link={f('link', '{}')}"
            + (f" LOG {s['log']}" if s.get("log") else ""))


def flight_summary(outcome, recorder) -> dict:
    """The end-of-flight summary from the flight's own figures, never from what reached the
    disk: the outcome, the loop's figures, and what the recorder kept in memory of every tick
    it took (phases with reasons, tracking error, tension, b_hat; ``FlightRecorder.flight_figures``);
    ``log_note`` says in one line what the log lacks (a failed disk, lost messages) when it
    lacks anything."""
    summary = {"completed": outcome.completed, "failsafe": None if outcome.completed else outcome.reason,
               "final_phase": outcome.final_phase, **outcome.figures,
               "log_path": None if recorder.path is None else str(recorder.path)}
    figures = recorder.flight_figures() if hasattr(recorder, "flight_figures") else {}
    summary.update(figures)
    run_s = outcome.figures.get("run_s")
    if isinstance(run_s, (int, float)) and math.isfinite(run_s):
        summary["duration_s"] = float(run_s)  # the loop's own first tick to last
    note = recorder.log_note() if hasattr(recorder, "log_note") else ""
    if note:
        summary["log_note"] = note
    problem = recorder.storage_problem() if hasattr(recorder, "storage_problem") else None
    if problem is not None:
        summary["log_problem"] = problem
    summary["recorder"] = recorder.stats()
    return summary


def format_summary(summary: dict) -> str:
    """The end of flight: outcome, phases with reasons, failsafe, tracking and the log's path."""
    lines = [f"mission {'COMPLETED' if summary.get('completed') else 'NOT completed'}"
             + (f": {summary['failsafe']}" if summary.get("failsafe") else "")]
    for ph in summary.get("phases", []):
        lines.append(f"  {ph.get('t_s', float('nan')):8.2f} s  {ph.get('phase', '?'):<13s} {ph.get('reason', '')}")
    for key, label, fmt in (("rms_err_m", "tracking rms error", "{:.4f} m"), ("max_err_m", "max error", "{:.4f} m"),
                            ("min_tension_n", "min tension", "{:.3f} N"), ("bhat_final_n", "b_hat final", "{:+.3f} N"),
                            ("drag_v_final_n_s_m", "vehicle drag flown at the end (estimated in flight)", "{:.3f} N s/m"),
                            ("drag_vz_final_n_s_m", "vertical drag flown at the end", "{:.3f} N s/m"),
                            ("overruns", "loop overruns", "{}"), ("duration_s", "flight time", "{:.1f} s")):
        v = summary.get(key)
        if v is not None and not (isinstance(v, float) and not math.isfinite(v)):
            lines.append(f"  {label}: {fmt.format(v)}")
    te, tb = summary.get("tracking_error_max_m"), summary.get("max_tracking_error_bound_m")
    if isinstance(te, (int, float)) and math.isfinite(te) and isinstance(tb, (int, float)):
        lines.append(f"  bounds: tracking error max {te:.3f} m in track (bound {tb:g} m held "
                     f"{summary.get('tracking_error_persist_s', 1.0):g} s)")
    if summary.get("bounds"):
        from app.core.health import format_bounds
        lines += ["  " + x for x in format_bounds(summary["bounds"])]
    if summary.get("identification"):
        lines.append(f"  identification: {summary['identification']}")
    if summary.get("inner_loop"):
        lines.append(f"  inner loop: {summary['inner_loop']}")
    if summary.get("log_note"):
        lines.append(f"  note: {summary['log_note']}")
    if summary.get("log_path"):
        lines.append(f"flight log: {summary['log_path']}"
                     + (" (INCOMPLETE: see the note above)" if summary.get("log_note") else ""))
    return "\n".join(lines)


# ------------------------------------------------------------------------------ run
def live_checks(report) -> list[Check]:
    """The runtime's pre-flight rows (mocap, link, armability, battery, PX4 parameters) as
    report rows: ``(item, value, ok)``; an item ``group: name`` keeps its group."""
    rows = []
    for item, value, ok in report.rows:
        group, sep, name = str(item).partition(":")
        rows.append(Check(group.strip() if sep else "vehicle", name.strip() if sep else str(item), str(value), bool(ok)))
    return rows


class _StatusPrinter:
    """Prints the runtime's StatusLine at most every ``period_s``: on a terminal one line
    rewritten in place, otherwise one line each time."""

    def __init__(self, period_s: float, stream=None):
        self.period_s = period_s
        self.stream = stream or sys.stdout
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self._last = -math.inf
        self._t0 = None
        self.dirty = False

    def __call__(self, st) -> None:
        import time

        now = time.monotonic()
        if self.period_s <= 0 or now - self._last < self.period_s:
            return
        self._last = now
        d = dict(st) if isinstance(st, dict) else _fields(st)
        if isinstance(d.get("t_s"), (int, float)):   # the flight clock -> time since the first line
            self._t0 = d["t_s"] if self._t0 is None else self._t0
            d["t_s"] = d["t_s"] - self._t0
        text = format_status(d)
        if self.tty:
            self.stream.write("\r" + text + "\x1b[K")
            self.dirty = True
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def end_line(self) -> None:
        if self.dirty:
            self.stream.write("\n")
            self.stream.flush()
            self.dirty = False


def _fields(obj) -> dict:
    from dataclasses import fields

    return {f.name: getattr(obj, f.name) for f in fields(obj)}


def open_recorder(plan: FlyPlan, args: argparse.Namespace):
    """The MCAP flight log of this flight in ``--log-dir`` (and the Foxglove live view with
    ``--live``), with the full configuration: flight model, mission and its source table."""
    from app.flightlog import FlightRecorder, LiveView, flight_metadata, log_path

    live = None
    if args.live:
        live = LiveView(host=args.live_host, port=args.live_port)
        print(f"slung fly: Foxglove live view on {live.url} (open it in the Foxglove app)", flush=True)
    keep = getattr(args, "log_keep_gb", None)
    if keep is not None:
        from app.flightlog.retention import prune

        for p, size in prune(args.log_dir, keep * 1e9):
            print(f"slung fly: removed the old log {p.name} ({size / 1e6:.0f} MB): --log-keep-gb {keep:g}", flush=True)
    meta = flight_metadata(plan.flight_config, plan.mission, mission_source=plan.scenario.source,
                           extra={"mission_label": plan.label, "rate_hz": plan.rate_hz, "mavlink_url": plan.mavlink_url,
                                  "zenoh": plan.zenoh.describe(), "prefix": plan.prefix})
    try:
        return FlightRecorder(log_path("fly", args.log_dir), meta, live=live)
    except BaseException:
        if live is not None:
            live.close()
        raise


#: the same console line again within this long [s] of its last showing is only counted
CONSOLE_QUIET_S = 10.0


def _counted(lines) -> list[tuple[str, int]]:
    """Each distinct line once, in the order first seen, with how often it came."""
    out: dict[str, int] = {}
    for ln in lines:
        out[ln] = out.get(ln, 0) + 1
    return list(out.items())


class _Console:
    """The operator's lines of ``slung fly`` on stderr, ``slung fly: <text>``: the runtime's
    reasons (``on_reason``) and, once :meth:`capture_warnings` is called, the warnings its modules
    log (the ``app`` loggers, which otherwise print bare through Python's last-resort handler).
    An identical line within :data:`CONSOLE_QUIET_S` of its last showing is counted, not printed
    (:class:`app.plumbing.console.QuietRepeats`); :meth:`close` prints the counts still owed and
    removes the handler. The flight log keeps every event: the runtime records before it tells."""

    def __init__(self, status, quiet_s: float = CONSOLE_QUIET_S, stream=None):
        from app.plumbing.console import QuietRepeats

        self.status = status
        self.stream = stream
        self.quiet = QuietRepeats(self._print, quiet_s)
        self._handler = None

    def _print(self, line: str) -> None:
        self.status.end_line()
        print(f"slung fly: {line}", file=self.stream or sys.stderr, flush=True)

    def __call__(self, text: str) -> None:
        self.quiet(text)

    def capture_warnings(self) -> None:
        import logging

        console = self

        class _Handler(logging.Handler):
            def emit(self, record: logging.LogRecord) -> None:
                try:
                    msg = record.getMessage()
                    if record.exc_info and record.exc_info[1] is not None:
                        msg += f": {record.exc_info[1]!r}"
                    console(msg)
                except Exception:  # noqa: BLE001 - logging's own contract: never raise from emit
                    self.handleError(record)

        if self._handler is None:
            self._handler = _Handler(logging.WARNING)
            logging.getLogger("app").addHandler(self._handler)

    def close(self) -> None:
        import logging

        if self._handler is not None:
            logging.getLogger("app").removeHandler(self._handler)
            self._handler = None
        self.quiet.flush()


class _KillInput:
    """The emergency kill from the terminal while flying: ``kill`` asks the runtime for a
    one-time code, and only typing that code (within the runtime's confirmation time) stops
    the motors. Anything else typed is ignored with a note."""

    def __init__(self, app, status):
        self.app, self.status = app, status
        self.code: str | None = None

    def on_line(self) -> None:
        line = sys.stdin.readline().strip()
        self.status.end_line()
        if not line:
            return
        if self.code is not None:
            code, self.code = self.code, None
            if line == code and self.app.confirm_kill(line):
                print("slung fly: EMERGENCY KILL confirmed: motors stopped", file=sys.stderr, flush=True)
            else:
                print("slung fly: kill NOT confirmed (wrong or expired code); flying on", file=sys.stderr, flush=True)
        elif line.lower() == "kill":
            self.code = self.app.request_kill()
            print(f"slung fly: EMERGENCY KILL stops the motors and the vehicle FALLS. To confirm type {self.code} "
                  "and Enter (anything else cancels)", file=sys.stderr, flush=True)
        else:
            print(f"slung fly: {line!r} ignored (Ctrl-C: land; 'kill': emergency motor kill)", file=sys.stderr, flush=True)


def _stall_hook(stall_s: float):
    """(tick_hook, arm): ``arm()`` (from SIGUSR1) makes the next tick block ``stall_s``."""
    import threading
    import time

    pending = threading.Event()

    def hook(_now_ns: int) -> None:
        if pending.is_set():
            pending.clear()
            time.sleep(stall_s)

    return hook, pending.set


async def fly_async(plan: FlyPlan, args: argparse.Namespace, rows: list[Check], *, runtime=None) -> int:
    """Connect, report, confirm, fly; the exit code. ``runtime``: a RuntimeConfig (tests)."""
    import asyncio
    import signal
    from dataclasses import replace

    from app.runtime.app import FlightApp, RuntimeConfig

    loop = asyncio.get_running_loop()
    # the capture system's stated processing latency (the config's [mocap] latency_s: QTM's,
    # about 6 ms in labs) is part of every frame's age that the capture clock offset cannot
    # see; without it the estimator and the attitude prediction take the frames as that much
    # fresher than they are
    runtime = replace(runtime or RuntimeConfig(rate_hz=plan.rate_hz),
                      mocap_nominal_latency_s=float(plan.scenario.sim.mocap.latency_s)) \
        if runtime is None or runtime.mocap_nominal_latency_s == 0.0 else runtime
    if getattr(args, "fixed_tick", False):
        runtime = replace(runtime, tick_on_frame=False)
    if getattr(args, "rt_priority", 0):
        runtime = replace(runtime, rt_priority=args.rt_priority)
    if getattr(args, "set_px4_params", False):
        runtime = replace(runtime, set_px4_params=True)
    if getattr(args, "autopilot_sysid", None) is not None:
        runtime = replace(runtime, autopilot_sysid=args.autopilot_sysid)
    if getattr(args, "connect_timeout", None) is not None:
        runtime = replace(runtime, connect_timeout_s=float(args.connect_timeout))
    stall = getattr(args, "test_stall_on_sigusr1", None)
    if stall is not None:
        hook, arm_stall = _stall_hook(stall)
        runtime = replace(runtime or RuntimeConfig(rate_hz=plan.rate_hz), tick_hook=hook)
        loop.add_signal_handler(signal.SIGUSR1, arm_stall)

    status = _StatusPrinter(args.status_period)
    # the operator's lines (the runtime's reasons and warnings): a repeated line once, with its count
    on_reason = _Console(status)
    try:
        recorder = open_recorder(plan, args)
    except OSError as e:
        # before anything is sent to the vehicle: a flight without its log is not flown
        print(f"slung fly: cannot write the flight log in {args.log_dir!r}: {e.strerror or e} "
              f"(choose a writable folder with --log-dir); nothing was sent to the vehicle", file=sys.stderr)
        return EXIT_REFUSED
    on_reason.capture_warnings()
    outcome = None
    armed_phase = False
    main = asyncio.current_task()
    interrupted = {"before_arming": False}

    def on_sigint_before_arming():
        interrupted["before_arming"] = True
        main.cancel()

    def on_sigterm():
        # the process is being stopped (bench teardown, service manager): stop as on link loss
        main.cancel()

    loop.add_signal_handler(signal.SIGINT, on_sigint_before_arming)
    loop.add_signal_handler(signal.SIGTERM, on_sigterm)
    try:
        async with FlightApp(plan.mission, plan.flight_config, mavlink_url=plan.mavlink_url, zenoh=plan.zenoh,
                             prefix=plan.prefix, rate_hz=plan.rate_hz, recorder=recorder, on_status=status,
                             on_reason=on_reason, runtime=runtime) as app:
            print(f"slung fly: connecting to the autopilot ({plan.mavlink_url}) and mocap "
                  f"({plan.zenoh.describe()}, prefix {plan.prefix})", flush=True)
            countdown = asyncio.create_task(_countdown(app))
            try:
                report = await app.prepare()
            finally:
                countdown.cancel()
            all_rows = rows + live_checks(report)
            print(format_table(all_rows), flush=True)
            if not report.ok:
                for r in report.reasons:
                    print(f"slung fly: refused before arming: {r}", file=sys.stderr)
                app.refused(report, "refused before arming: " + "; ".join(report.reasons))
                return EXIT_REFUSED
            go, why = await loop.run_in_executor(None, lambda: confirm(
                f"Fly {plan.label} ({plan.mission.reference_kind}, start {plan.mission.start})?", yes=args.yes))
            if not go:
                print(f"slung fly: refused before arming: {why}", file=sys.stderr)
                app.refused(report, f"refused before arming: {why}")
                return EXIT_REFUSED

            def on_sigint_flying():
                status.end_line()
                print(f"slung fly: Ctrl-C: {app.interrupt()}", file=sys.stderr, flush=True)

            loop.remove_signal_handler(signal.SIGINT)
            loop.add_signal_handler(signal.SIGINT, on_sigint_flying)
            armed_phase = True
            kill_input = _KillInput(app, status) if sys.stdin is not None and sys.stdin.isatty() else None
            once = "set the load down and land" if plan.flight_config.has_load else "land"
            print(f"slung fly: arming ({why}); Ctrl-C once: {once}, twice: LAND now"
                  + ("; type 'kill' + Enter for the emergency motor kill" if kill_input else ""), flush=True)
            if kill_input:
                loop.add_reader(sys.stdin.fileno(), kill_input.on_line)
            try:
                outcome = await app.fly()
            finally:
                if kill_input:
                    loop.remove_reader(sys.stdin.fileno())
    except asyncio.CancelledError:
        status.end_line()
        if interrupted["before_arming"] and not armed_phase:
            print("slung fly: interrupted before arming: not armed", file=sys.stderr)
            recorder.event(time.monotonic_ns(), "preflight", "interrupted before arming (Ctrl-C): not armed", "error")
            return EXIT_REFUSED
        text = "stopped by SIGTERM" + ("" if armed_phase else " before arming: not armed")
        print(f"slung fly: {text}", file=sys.stderr)
        recorder.event(time.monotonic_ns(), "app" if armed_phase else "preflight", text, "error")
        return EXIT_NOT_COMPLETED
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGUSR1):
            loop.remove_signal_handler(sig)
        on_reason.close()  # the counts of the lines repeated since they were last shown
        status.end_line()
        # a disk that does not answer must not hold the end of the flight: the file stays as it is
        recorder.close(timeout_s=RECORDER_CLOSE_S)
    summary = flight_summary(outcome, recorder)
    summary["failsafes"] = list(outcome.failsafes)
    summary["exit_code"] = outcome.exit_code
    print(format_summary(summary), flush=True)
    for f, n in _counted(outcome.failsafes):
        print(f"  failsafe: {f}" + (f" ({n} times)" if n > 1 else ""))
    if args.json:
        try:
            write_json(args.json, summary)
        except OSError as e:  # the summary is on the console; the exit code stays the mission's
            print(f"slung fly: cannot write --json {args.json}: {e.strerror or e}", file=sys.stderr)
    return outcome.exit_code


#: How often [s] ``slung fly`` says what the pre-flight still waits for.
COUNTDOWN_PERIOD_S = 3.0


async def _countdown(app) -> None:
    """While the pre-flight waits (for the autopilot, for mocap), say every
    :data:`COUNTDOWN_PERIOD_S` what it waits for and how long it still waits."""
    import asyncio

    shown = None
    next_s = 0.0
    while True:
        w = app.waiting
        now = time.monotonic()
        if w is not None and (w[0] != shown or now >= next_s):
            left = w[1] - now
            if left > 0.5:
                print(f"slung fly: waiting for {w[0]}: {left:.0f} s left", file=sys.stderr, flush=True)
            shown, next_s = w[0], now + COUNTDOWN_PERIOD_S
        await asyncio.sleep(0.25)


def run(args: argparse.Namespace) -> int:

    try:
        plan = build_plan(args)
    except BadInput as e:
        print(f"slung fly: {e}", file=sys.stderr)
        return EXIT_REFUSED
    rows = mission_checks(plan)
    if not report_passes(rows):
        print(format_table(rows))
        print("slung fly: refused before arming: the mission is not feasible (see FAIL above)", file=sys.stderr)
        return EXIT_REFUSED
    return _run_bounded(fly_async(plan, args, rows))


def _run_bounded(coro, exit_wait_s: float = 5.0) -> int:
    """``asyncio.run`` whose exit is bounded: MAVSDK runs its calls in the loop's default thread
    pool, and a call stuck on a lost link (``action.land`` waits out its own timeouts) would
    keep the process alive after the flight, the log closed and the summary printed. The pool
    is ours; when its threads have not finished ``exit_wait_s`` after the flight the process
    exits with the flight's code."""
    import asyncio
    import os
    import threading
    import time
    from concurrent.futures import ThreadPoolExecutor

    prefix = "slung-fly-pool"
    pool = ThreadPoolExecutor(thread_name_prefix=prefix)
    loop = asyncio.new_event_loop()
    loop.set_default_executor(pool)
    try:
        rc = loop.run_until_complete(coro)
    finally:
        pool.shutdown(wait=False, cancel_futures=True)
        loop.close()
    deadline = time.monotonic() + exit_wait_s
    while True:
        busy = [t for t in threading.enumerate() if t.name.startswith(prefix) and t.is_alive()]
        if not busy:
            return rc
        if time.monotonic() > deadline:
            break
        time.sleep(0.05)
    print(f"slung fly: {len(busy)} autopilot call(s) still pending {exit_wait_s:g} s after the flight: exiting",
          file=sys.stderr)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(rc)
