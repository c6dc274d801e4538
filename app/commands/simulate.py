"""``slung simulate SCENARIO``: fly a scenario in simulated time through the flight code.

SCENARIO is a built-in name (``slung simulate --list``) or a TOML file (format in
:mod:`sim.scenarios.loader`). The run goes mocap model -> estimator -> phases -> controller ->
attitude layer -> thrust model -> the simulator's rate loop and physics, with no network
(:mod:`sim.scenarios.runner`). Prints a short summary; ``--json FILE`` writes the full one; ``--log FILE.mcap`` writes the
flight log (the channels of ``slung fly``'s log, :mod:`app.flightlog`, on the simulated clock).
Exit code 0 when the mission completed, 1 when it did not (failsafe, crash, time limit),
2 on bad input.

``--controller`` picks the controller: ``slung`` (the paper's law, its length and time scales
fitted to the mission by preflight), ``baseline`` (the load-unaware PX4 cascade), ``shaped``
(that cascade with a ZV input shaper on the pendulum frequency and the cable feed-forward
p* + d n*), ``both`` (slung and baseline, side by side) or ``all`` (the three side by side); SCENARIO ``all`` flies every built-in. The JSON is then
``{scenario: {controller: summary}}``.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from app.plumbing.jsonsafe import write_json


#: --controller value -> the controllers flown

from app.core.flight_config import Controller
from app.plumbing.options import check_option


#: --controller value -> the controllers flown
CONTROLLER_CHOICES = {**{c.value: (c.value,) for c in Controller}, "both": (Controller.SLUNG.value, Controller.BASELINE.value),
                      "all": tuple(c.value for c in Controller)}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", nargs="?", help="built-in scenario name, path to a .toml file, or 'all'")
    parser.add_argument("--json", default=None, metavar="FILE", help="write the JSON summary to FILE")
    parser.add_argument("--seed", type=int, default=0, help="seed of gusts and mocap noise (default 0)")
    parser.add_argument("--controller", choices=tuple(CONTROLLER_CHOICES), default="slung",
                        help="slung: the paper's law (default); baseline: the load-unaware PX4 cascade; shaped: that "
                             "cascade with a ZV input shaper and the cable feed-forward; both: slung and baseline; "
                             "all: the three side by side")
    parser.add_argument("--duration", type=float, default=None, help="simulated time limit [s] (default: the scenario's)")
    parser.add_argument("--abort-at", type=float, default=None, metavar="T", help="operator abort at simulated time T [s]")
    parser.add_argument("--list", action="store_true", help="list the built-in scenarios and exit")
    parser.add_argument("--log", default=None, metavar="FILE.mcap",
                        help="write the MCAP flight log of the run (one scenario, one controller) to FILE.mcap")


def _fmt(v, unit="", nd=4):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    return f"{v:.{nd}g}{unit}"


def run(args) -> int:
    from sim.scenarios.loader import builtin_names, load_scenario

    if args.list:
        for n in builtin_names():
            print(f"{n:14s} {load_scenario(n).description}")
        return 0
    if not args.scenario:
        print("slung simulate: give a SCENARIO (built-ins: " + ", ".join(builtin_names()) + ")", file=sys.stderr)
        return 2
    if not 0 <= args.seed < 2 ** 32:
        print(f"slung simulate: --seed must be a whole number in [0, 2^32), got {args.seed}", file=sys.stderr)
        return 2
    names = builtin_names() if args.scenario == "all" else [args.scenario]
    from sim.scenarios.runner import check_flyable, check_sim_duration

    try:
        if args.duration is not None:
            check_option("--duration", args.duration, lo=0.0)
            check_sim_duration(args.duration, "--duration")
        if args.abort_at is not None:
            check_option("--abort-at", args.abort_at, lo=0.0, lo_open=False)
        scenarios = [load_scenario(n) for n in names]
        for sc in scenarios:
            check_flyable(sc)
        if args.log is not None and (len(scenarios) != 1 or len(CONTROLLER_CHOICES[args.controller]) != 1):
            raise ValueError("--log writes the log of one run: give one SCENARIO and --controller slung, baseline "
                             "or shaped")
        if args.log is not None and Path(args.log).exists():
            raise ValueError(f"--log {args.log}: the file exists (a flight log is never overwritten)")
    except ValueError as e:
        print(f"slung simulate: {e}", file=sys.stderr)
        return 2
    if len(scenarios) == 1 and len(CONTROLLER_CHOICES[args.controller]) == 1:
        return _run_one(scenarios[0], args)
    return _compare(scenarios, args)


def _fly(sc, controller: str, args) -> dict:
    from sim.scenarios.runner import run_scenario

    if getattr(args, "log", None) is None:
        return run_scenario(sc, controller, seed=args.seed, duration_s=args.duration, abort_at_s=args.abort_at).summary
    return _fly_logged(sc, controller, args)


def _fly_logged(sc, controller: str, args) -> dict:
    """One run with its MCAP flight log: the configuration the flight code flew with, the
    scenario's source tables, and every tick, event and telemetry message on the simulated clock."""
    from app.core.bare_flight import BARE_CONTROLLER
    from app.flightlog import FlightRecorder, flight_metadata
    from sim.scenarios.runner import flight_config_for, run_scenario

    cfg = flight_config_for(sc, controller)
    meta = flight_metadata(cfg, sc.mission, mission_source=sc.source, clock="simulated",
                           extra={"simulation": {"scenario": sc.name,
                                                 "controller": controller if sc.sim.load.enabled else BARE_CONTROLLER,
                                                 "seed": args.seed,
                                                 "control_rate_hz": sc.control_rate_hz, "abort_at_s": args.abort_at}})
    path = Path(args.log)
    if path.parent != Path(""):
        path.parent.mkdir(parents=True, exist_ok=True)
    # no control deadline in simulated time: the writer runs flat out and the run waits for it
    with FlightRecorder(path, meta, start_ns=0, yield_s=0.0, when_full="wait") as rec:
        s = run_scenario(sc, controller, seed=args.seed, duration_s=args.duration, abort_at_s=args.abort_at,
                         flight_config=cfg, recorder=rec).summary
        rec.add_metadata("simulation_summary", {k: s[k] for k in (
            "scenario", "controller", "seed", "completed", "end", "final_phase", "failsafe", "rms_err_m", "max_err_m",
            "bhat_final_n", "b_true_n", "min_tension_n", "sim_time_s")}, int(round(s["sim_time_s"] * 1e9)))
    st = rec.stats()
    s["log_path"] = str(path)
    s["log_stats"] = st
    if st["dropped"] or st["write_errors"]:
        print(f"slung simulate: flight log {path}: {st['dropped']} calls dropped, {st['write_errors']} write errors "
              f"({st['first_error']})", file=sys.stderr)
    return s


_COLUMNS = (("completed", "done", "{}"), ("rms_err_m", "rms [m]", "{:.4g}"), ("max_err_m", "max [m]", "{:.4g}"),
            ("max_swing_deg", "swing [deg]", "{:.3g}"), ("slack_events", "slack", "{}"),
            ("bhat_final_n", "b_hat [N]", "{:.4g}"), ("b_true_n", "b [N]", "{:.4g}"),
            ("min_tension_n", "T_min [N]", "{:.4g}"), ("law_length_m", "L [m]", "{:.3g}"),
            ("law_time_s", "tau [s]", "{:.3g}"), ("failsafe", "failsafe", "{}"))


def _cell(summary: dict, key: str, fmt: str) -> str:
    v = summary.get(key)
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return fmt.format(v)


def _compare(scenarios, args) -> int:
    """Fly each scenario with each controller asked for and print one table."""
    controllers = CONTROLLER_CHOICES[args.controller]
    out: dict[str, dict[str, dict]] = {}
    rows = []
    for sc in scenarios:
        # a bare vehicle has one controller (the vehicle-only cascade): flown once, under its own name
        for c in controllers if sc.sim.load.enabled else controllers[:1]:
            s = _fly(sc, c, args)
            out.setdefault(sc.name, {})[s["controller"]] = s
            rows.append([sc.name, s["controller"]] + [_cell(s, k, f) for k, _, f in _COLUMNS])
            print(f"  flew {sc.name} with {s['controller']}: completed {s['completed']}", file=sys.stderr)
    head = ["scenario", "controller"] + [h for _, h, _ in _COLUMNS]
    widths = [max(len(r[i]) for r in rows + [head]) for i in range(len(head))]
    print(f"seed {args.seed}; rms error over the tracking phase (or the scenario's rms window)")
    for r in [head] + rows:
        print("  ".join(x.ljust(w) for x, w in zip(r, widths, strict=False)).rstrip())
    write_json(args.json, out)
    return 0 if all(s["completed"] for by_c in out.values() for s in by_c.values()) else 1


def _run_one(sc, args) -> int:
    s = _fly(sc, args.controller, args)
    bare = "" if s.get("has_load", True) else " (a bare vehicle flies the vehicle-only PX4 cascade: --controller does not apply)"
    print(f"scenario {s['scenario']} ({sc.description}), controller {s['controller']}{bare}, seed {s['seed']}")
    if sc.source:
        from sim.scenarios.loader import plant_belief_differences

        for d in plant_belief_differences(sc):
            src = lambda v: "written" if v else "the default"  # one line's wording
            print(f"  the plant differs from the belief: {d['plant']} {d['plant_value']:g} {d['unit']} "
                  f"({src(d['plant_set'])}), the flight code flies {d['belief']} {d['belief_value']:g} {d['unit']} "
                  f"({src(d['belief_set'])})")
    for p in s["phases"]:
        print(f"  {p['t_s']:7.2f} s  {p['phase']:<13s} {p['reason']}")
    if s.get("law_scale"):
        print(s["law_scale"]["text"])
    if s["preflight_failures"]:
        print("mission refused: " + "; ".join(s["preflight_failures"]))
    print(f"completed {s['completed']}  end: {s['end']}  failsafe: {s['failsafe'] or 'none'}")
    if s.get("bounds_violation") and not s["completed"]:
        print(f"bounds left: {s['bounds_violation']}")
    if math.isfinite(s.get("tracking_error_max_m", math.nan)):
        print(f"bounds: tracking error max {s['tracking_error_max_m']:.3f} m in track "
              f"(bound {s['max_tracking_error_bound_m']:g} m held {sc.flight.tracking_error_persist_s:g} s)")
    if s.get("bounds"):
        from app.core.health import format_bounds
        print("\n".join(format_bounds(s["bounds"])))
    if s.get("identification"):
        print(f"identification: {s['identification']['text']}")
    if s.get("inner_loop"):
        print(f"inner loop: {s['inner_loop']['text']}")
    bad = {k: v for k, v in s["estimator_counters"].items() if v and k not in ("frames", "vehicle_missing", "load_missing")}
    if bad:
        print("mocap frames rejected: " + ", ".join(f"{k} {v}" for k, v in bad.items())
              + f" (of {s['estimator_counters']['frames']} fused)")
    w = f" over the last {s['rms_window_s']:g} s" if s.get("rms_window_s") else ""
    if not s.get("has_load", True):
        print(f"no load (a bare vehicle): vehicle tracking rms error {_fmt(s['rms_err_m'], ' m')}{w}, "
              f"max {_fmt(s['max_err_m'], ' m')}"
              + (f"; {s['ignored_load_samples']} load samples ignored" if s.get("ignored_load_samples") else ""))
        if s.get("estimator"):
            print(f"estimator vs truth (in the air): P {s['estimator']['vehicle_pos_rms_m'] * 1e3:.2f} mm rms")
        print(f"simulated {s['sim_time_s']:.1f} s in {s['wall_time_s']:.1f} s wall ({s['realtime_factor']:.1f}x real time)")
        if s.get("log_path"):
            print(f"flight log: {s['log_path']}")
        write_json(args.json, s)
        return 0 if s["completed"] else 1
    print(f"tracking (the simulator's truth): rms error {_fmt(s['rms_err_m'], ' m')}{w}, max {_fmt(s['max_err_m'], ' m')}, "
          f"max swing {_fmt(s['max_swing_deg'], ' deg')} from the equilibrium direction, min tension "
          f"{_fmt(s['min_tension_n'], ' N')}")
    print(f"slack events: tracking {s['slack_events']}, lift-off to set-down {s['slack_events_liftoff_to_setdown']}")
    print(f"b_hat {_fmt(s['bhat_final_n'], ' N')} (true b {_fmt(s['b_true_n'], ' N')})")
    if s.get("estimator"):
        e = s["estimator"]
        print(f"estimator vs truth (load in the air): p {e['load_pos_rms_m'] * 1e3:.2f} mm, v {e['load_vel_rms_m_s'] * 1e3:.1f} mm/s, "
              f"P {e['vehicle_pos_rms_m'] * 1e3:.2f} mm, n {e['cable_dir_rms_deg']:.3f} deg, w {e['cable_rate_rms_rad_s']:.4f} rad/s rms")
    print(f"simulated {s['sim_time_s']:.1f} s in {s['wall_time_s']:.1f} s wall ({s['realtime_factor']:.1f}x real time)")
    if s.get("log_path"):
        print(f"flight log: {s['log_path']}")
    write_json(args.json, s)
    return 0 if s["completed"] else 1
