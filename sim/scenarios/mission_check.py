"""Everything checked before a mission flies: ``slung check MISSION.toml`` prints it, and
``slung fly`` refuses a mission before arming with the same lines (:func:`mission_problems`).

A mission file is the scenario format (:mod:`sim.scenarios.loader`): the same file flies in
``slung simulate``, ``slung bench`` and ``slung fly``. The checks:

* every field (names the bad field, its value and the reason; parsing stops at the first);
* the geofence: the load reference and the vehicle's equilibrium above it inside it with a
  0.1 m margin, the set-down point, the aside / slack geometry
  (:func:`app.core.mission.check_mission_geometry`);
* the whole reference's feasibility: vertical acceleration, cable rate, thrust range, tilt
  and the law's bound on top of the reference (:func:`app.core.feasibility.check_feasibility`,
  through :func:`app.core.flight.preflight_checks`);
* the flight time (an estimate of the whole plan: take-off, lift-off, settle, hand-over,
  tracking, set-down, release, aside, landing) against the battery (``[battery]``).

It also reports the reference's peaks: speed, acceleration, tilt of the thrust direction r*
and cable tension ``m |g e3 + p*''|`` along the equilibrium (the paper's Definition 1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from app.core.flight_config import FlightConfig, force_estimate_flown
from app.core.flight_planning import PhasePlanner
from app.core.health import WATCHDOG_OFF
from app.core.bare_flight import bare_system
from app.core.errors import SlungError
from app.core.flight import PREFLIGHT_DT_S, preflight_report
from app.core.mission import Start, rest_to_rest
from app.core.reference_grid import peaks
from sim.scenarios.loader import Initial, Scenario

#: sampling step of the reference peaks [s]
PEAK_DT_S = 0.02


@dataclass
class MissionCheck:
    """What :func:`check_mission` found. ``problems`` empty: the mission may fly."""

    label: str
    problems: list[str]
    peaks: dict
    geofence: str
    plan_time_s: float
    endurance_s: float
    lines: list[str] = field(default_factory=list)
    #: the law's length and time scales chosen by preflight (:meth:`app.core.envelope.LawScale.as_dict`;
    #: None for the vehicle-only controllers)
    law_scale: dict | None = None

    @property
    def ok(self) -> bool:
        return not self.problems


def _hover_n(config: FlightConfig) -> float:
    """The thrust [N] that holds the system (the vehicle alone without a load)."""
    s = config.system
    return s.hover_thrust_n if config.has_load else s.vehicle_mass_kg * s.gravity_m_s2


def plan_time_s(scenario: Scenario, config: FlightConfig) -> float:
    """Estimated duration of the whole flight plan [s] (the legs the flight code plans, at the
    profile's speeds; the phase machine's waits add a little)."""
    m, prof, d = scenario.mission, scenario.mission.profile, config.system.cable_length_m
    amax = prof.max_acc_m_s2
    t = 0.0
    if not config.has_load:  # a bare vehicle: take-off, the mission, landing
        if m.start == Start.FLOOR:
            P0 = np.array([*scenario.vehicle_start_m, m.floor_z_m])
            r0 = np.asarray(m.reference.sample(0.0).pos_m, float)
            up = np.array([P0[0], P0[1], r0[2]])
            t += rest_to_rest(P0, up, prof.takeoff_speed_m_s, amax).duration_s
            t += rest_to_rest(up, r0, prof.takeoff_speed_m_s, amax).duration_s + 0.5
        t += m.track_duration_s
        if m.land_after:
            end = np.asarray(m.reference.sample(m.track_duration_s).pos_m, float)
            t += rest_to_rest(end, [end[0], end[1], m.floor_z_m], prof.land_speed_m_s, amax).duration_s
        return t
    if m.start == Start.FLOOR:
        P0 = np.array([*scenario.vehicle_start_m, m.floor_z_m])
        p0 = np.array([scenario.load_start_m[0], scenario.load_start_m[1], m.floor_z_m])
        # the flight code's own take-off and lift-off climb (through the cable tolerance; the
        # climb ends once the load is up, so its whole length bounds the time from above)
        tol = config.cable_tolerance_frac
        plan = PhasePlanner(m)
        ref, t_up = plan.takeoff(0.0, P0, p0, d * (1.0 - tol))
        _, t_lift = plan.liftoff(0.0, ref.sample(t_up).pos_m, d * (1.0 - tol), d * (1.0 + tol))
        t += t_up + t_lift
    t += prof.settle_s + prof.handover_blend_s + m.track_duration_s
    if m.land_after:
        end = np.asarray(m.reference.sample(m.track_duration_s).pos_m, float)
        A = np.array([m.setdown_xy_m[0], m.setdown_xy_m[1], m.floor_z_m + prof.setdown_hover_m])
        t += max(6.0, 2.5 * float(np.linalg.norm(end - A)) / prof.max_speed_m_s) + 1.0
        t += rest_to_rest(A, A - [0, 0, prof.setdown_hover_m - prof.setdown_low_m], prof.lower_speed_m_s, amax).duration_s + 1.0
        drop = prof.setdown_low_m + prof.slack_margin_m + 0.1
        t += rest_to_rest([0, 0, 0], [0, 0, drop], prof.lower_speed_m_s, amax).duration_s + 1.0
        t += rest_to_rest([0, 0, 0], [prof.aside_m, 0, 0], prof.takeoff_speed_m_s, amax).duration_s
        t += rest_to_rest([0, 0, 0], [0, 0, prof.aside_height_m + 0.05], prof.land_speed_m_s, amax).duration_s
    return t


def reference_peaks(scenario: Scenario, config: FlightConfig, dt_s: float = PEAK_DT_S) -> dict:
    """Peak speed [m/s], acceleration [m/s^2], tilt of r* [deg], tension [N] and thrust [N]
    of the tracking reference along its equilibrium, and when they occur [s]."""
    m, s = scenario.mission, config.system if config.has_load else bare_system(config)
    # every dt_s, or once for a constant reference (a hold): its sample is the same throughout;
    # on arrays, bit for bit the per-sample walk (app.core.reference_grid.peaks)
    ts = [0.0] if getattr(m.reference, "constant", False) else np.arange(0.0, m.track_duration_s + 1e-9, dt_s)
    return peaks(m.reference, ts, s)


#: reference kind -> the speed keys of [mission.reference] and how each scales with a speed
#: factor f (1: as written): speeds as f, accelerations as f^2, periods as 1/f
SPEED_KEYS = {"circle": (("rev_per_s", 1),), "figure8": (("period_s", -1),),
              "waypoints": (("max_speed_m_s", 1), ("leg_speeds_m_s", 1), ("max_acc_m_s2", 2))}


#: the slowest speed factor the advice tries, and its bisection's steps (on log f: the factor
#: found is within 20 ** (1 / 2 ** 9) - 1 = 0.6 % of the boundary)
ADVICE_SLOWEST = 0.05
ADVICE_STEPS = 9


def speed_advice(scenario: Scenario, config: FlightConfig) -> str | None:
    """For a reference too fast for this load and vehicle (its feasibility fails): the written
    speed keys of ``[mission.reference]`` at the fastest that flies it, as "lower
    mission.reference.rev_per_s from 0.5 to <= 0.21"; None when the kind has no speed, the
    mission has legs, or no slower speed flies it.

    The fastest is found by bisection on the logarithm of a speed factor f in [0.05, 1]
    (:data:`ADVICE_STEPS` steps: within 0.6 % of the boundary), each step the pre-flight's own
    check of the mission with its speed keys scaled. A reference f times slower lasts 1/f times
    longer, so each step walks it every ``PREFLIGHT_DT_S / f``: the same samples per revolution
    or leg as the check of the mission as written (a waypoint plan's short legs resolved alike,
    :func:`app.core.reference.sample_times`), and the same cost (an hour-long
    plan of 10,000 waypoints scaled to 0.05 would otherwise be walked 20 times over). The
    factor given is 2 % inside the boundary found."""
    src = scenario.source if isinstance(scenario.source, dict) else {}
    ref = (src.get("mission") or {}).get("reference")
    if not isinstance(ref, dict) or ref.get("kind") not in SPEED_KEYS:
        return None
    keys = [(k, e) for k, e in SPEED_KEYS[ref["kind"]] if k in ref]
    if not keys:
        return None
    from app.core.mission import mission_from_dict

    def scaled(f: float) -> dict:
        r = dict(ref)
        for k, e in keys:
            v = r[k]
            fac = f ** e
            r[k] = [x * fac for x in v] if isinstance(v, list) else v * fac
        return r

    def flies(f: float) -> bool:
        m = dict(src["mission"])
        m["reference"] = scaled(f)
        try:
            mission = mission_from_dict(m, name=scenario.mission.name)
        except ValueError:
            return False
        reasons = preflight_report(mission, config, dt_s=PREFLIGHT_DT_S / f)[0]
        return not any(r.startswith("reference infeasible") for r in reasons)

    lo, hi = ADVICE_SLOWEST, 1.0
    if not flies(lo):
        return None
    for _ in range(ADVICE_STEPS):
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if flies(mid) else (lo, mid)
    lo *= 0.98  # a little inside the boundary, and the figures rounded towards it below
    new = scaled(lo)
    parts = []
    for k, e in keys:
        old_v, new_v = ref[k], new[k]
        word = "raise" if e < 0 else "lower"
        bound = ">=" if e < 0 else "<="
        def r3(x: float, e: float = e) -> str:  # 3 significant digits, rounded towards the slower side
            if x == 0:
                return "0"
            q = 10.0 ** (math.floor(math.log10(abs(x))) - 2)
            return f"{(math.ceil(x / q) if e < 0 else math.floor(x / q)) * q:.3g}"

        shown = (f"[{', '.join(f'{x:.3g}' for x in old_v)}] to {bound} [{', '.join(r3(x) for x in new_v)}]"
                 if isinstance(old_v, list) else f"{old_v:g} to {bound} {r3(new_v)}")
        parts.append(f"{word} mission.reference.{k} from {shown}")
    return (f"too fast for this load and vehicle: {' and '.join(parts)} (the fastest that flies it: "
            f"{lo:.2f}x the speed written)")


def mission_problems(scenario: Scenario, config: FlightConfig, _pre=None) -> list[str]:
    """Why the mission must not fly (empty: it may): geometry and geofence, the reference's
    feasibility with the law's bound (its scales fitted to the mission), and the flight time
    against the battery. ``slung check`` and ``slung fly`` print these same lines."""
    pre = _pre if _pre is not None else preflight_report(scenario.mission, config)
    problems = list(pre[0])
    if any(p.startswith("reference infeasible") for p in problems):
        advice = speed_advice(scenario, config)
        if advice is not None:
            problems.append(advice)
    t_plan = plan_time_s(scenario, config)
    thrust = max(_hover_n(config), reference_peaks(scenario, config)["thrust_mean_n"])
    endurance = scenario.battery.endurance_s(thrust)
    if t_plan > endurance:
        b = scenario.battery
        problems.append(f"flight time {t_plan:.0f} s exceeds the battery's {endurance:.0f} s "
                        f"({b.capacity_mah:g} mAh from {b.start_pct:g} % to the {b.reserve_pct:g} % reserve "
                        f"at {b.amps_per_newton * thrust:.1f} A)")
    return problems


def check_mission(scenario: Scenario, config: FlightConfig, label: str = "") -> MissionCheck:
    """All the checks and the report lines of ``slung check``."""
    m = scenario.mission
    pre = preflight_report(scenario.mission, config)
    problems = mission_problems(scenario, config, pre)
    from sim.scenarios.loader import flight_refusals_of_plant_tables

    if scenario.source:  # a plant value written where the flight code would fly a default belief
        problems = list(flight_refusals_of_plant_tables(scenario, label or scenario.name)) + list(problems)
    fit = pre[1]
    peaks = reference_peaks(scenario, config)
    t_plan = plan_time_s(scenario, config)
    thrust = max(_hover_n(config), peaks["thrust_mean_n"])
    endurance = scenario.battery.endurance_s(thrust)
    gf = m.geofence
    fence = (f"x {gf.min_m[0]:+.2f}..{gf.max_m[0]:+.2f}, y {gf.min_m[1]:+.2f}..{gf.max_m[1]:+.2f}, "
             f"z {gf.min_m[2]:+.2f}..{gf.max_m[2]:+.2f} m")
    from app.core.flight import with_mission_limits

    s, L = config.system, with_mission_limits(m, config).limits if config.has_load else config.limits
    g = fit.gains if fit is not None and fit.ok else config.gains
    if not config.has_load:
        lines = [f"mission {label or scenario.name}: no load (a bare vehicle), start {m.start}, reference "
                 f"{m.reference_kind}, tracking {m.track_duration_s:.1f} s"
                 + (", then landing" if m.land_after else ", hover at the end"),
                 f"vehicle {s.vehicle_mass_kg:g} kg, no load; thrust {L.thrust_min_n:g}..{L.thrust_max_n:g} N, "
                 f"tilt <= {math.degrees(L.tilt_max_rad):.1f} deg",
                 "controller: the vehicle-only PX4 cascade, the vehicle tracks the reference (no slung-load law, "
                 "no b_hat, no identification, no cable or load failsafes)",
                 f"geofence: {fence}",
                 _peaks_line(peaks, with_tension=False), _time_line(t_plan, endurance, scenario.battery)]
        lines += _verdict_lines(problems)
        return MissionCheck(label or scenario.name, problems, peaks, fence, t_plan, endurance, lines, None)
    lines = [f"mission {label or scenario.name}: start {m.start}, reference {m.reference_kind}, "
             f"tracking {m.track_duration_s:.1f} s" + (f", set-down at ({m.setdown_xy_m[0]:+.2f}, {m.setdown_xy_m[1]:+.2f}) m"
                                                       if m.land_after else ", no set-down (hover at the end)"),
             f"vehicle {s.vehicle_mass_kg:g} kg, load {s.load_mass_kg:g} kg, cable {s.cable_length_m:g} m; thrust "
             f"{L.thrust_min_n:g}..{L.thrust_max_n:g} N, tilt <= {math.degrees(L.tilt_max_rad):.1f} deg; law tau "
             f"{g.di_time_s:g} s, L {g.di_length_m:g} m (bound {g.u_bound_m_s2:.2f} m/s^2 per axis), k_b "
             f"{config.estimator_params.k_b:g}" + ("; horizontal force estimate on" if force_estimate_flown(config) else ""),
             *([] if config.watchdog.enabled else [f"health watchdog {WATCHDOG_OFF}"]),
             *([f"controller {config.controller}: " + fit.describe()] if fit is not None else
               [f"controller {config.controller}: the load-unaware PX4 cascade (no law scales)"]),
             f"geofence: {fence}",
             _peaks_line(peaks, with_tension=True), _time_line(t_plan, endurance, scenario.battery)]
    lines += _verdict_lines(problems)
    return MissionCheck(label or scenario.name, problems, peaks, fence, t_plan, endurance, lines,
                        None if fit is None else fit.as_dict())


class MissionFieldErrors(SlungError, ValueError):
    """Bad fields of a mission file: ``errors`` holds one line per bad field."""

    def __init__(self, errors: list[str]):
        super().__init__("\n".join(errors))
        self.errors = errors


_HOLD = {"kind": "hold", "position_m": [0.0, 0.0, 1.5], "duration_s": 1.0}


def field_errors(data: dict) -> list[str]:
    """Every bad field of a parsed mission file, one message each: each table (and each part
    of ``[mission]``) is validated on its own with valid stand-ins for the others, so one
    error does not hide the next (within one table, parsing stops at its first bad field)."""
    from sim.scenarios.loader import scenario_from_dict

    if not isinstance(data.get("mission"), dict):
        try:
            scenario_from_dict(data)
        except ValueError as e:
            return [str(e)]
        return []
    mission = data["mission"]
    start = Start(mission["start"]) if mission.get("start") in tuple(Start) else Start.FLOOR
    initial = Initial.HANGING if start == Start.HANGING else Initial.LANDED
    base_mission = {"start": start, "reference": _HOLD}
    probes = []
    for table, value in data.items():
        if table == "mission":
            continue
        scen = {"initial": initial} if table != "scenario" else value
        probes.append({table: value, "scenario": scen, "mission": base_mission})
    ref = mission.get("reference")
    rest = {k: v for k, v in mission.items() if k != "legs"}  # (the legs are probed on their own)
    probes.append({"scenario": {"initial": initial}, "mission": {**rest, "reference": _HOLD}})
    if ref is not None:
        probes.append({"scenario": {"initial": initial}, "mission": {**base_mission, "reference": ref}})
    if "legs" in mission:
        legs_only = {k: v for k, v in base_mission.items() if k != "reference"}
        probes.append({"scenario": {"initial": initial}, "mission": {**legs_only, "legs": mission["legs"]}})
    errors: list[str] = []
    for probe in probes:
        try:
            scenario_from_dict(probe)
        except ValueError as e:
            if str(e) not in errors:
                errors.append(str(e))
    if not errors:  # an error that only the whole file shows (a mismatch between tables)
        try:
            scenario_from_dict(data)
        except ValueError as e:
            errors.append(str(e))
    return errors


def check_mission_file(path: str | Path, controller: str = "slung", lab=None) -> MissionCheck:
    """Load and check a mission file (over the lab file ``lab``, an
    :class:`app.plumbing.labfile.Lab`, when given). Raises ValueError for a file that cannot be
    read, and :class:`MissionFieldErrors` (one line per bad field, each naming the file, the
    field, its value and the reason) for bad fields."""
    from app.plumbing.labfile import Lab, merge_under, source_of
    from sim.scenarios.loader import read_toml, scenario_from_dict, scenario_path
    from sim.scenarios.runner import flight_config_for

    lb = lab if lab is not None else Lab()
    p = scenario_path(path)  # a missing file, a folder: one line naming it
    own = read_toml(p)  # ... not text, not TOML: its error names the file
    try:
        sc = scenario_from_dict(merge_under(lb, own), name=p.stem)
    except ValueError as first:
        errs = field_errors(own) or [str(first)]
        raise MissionFieldErrors([f"{p.name}: {e}" for e in errs]) from None
    mc = check_mission(sc, flight_config_for(sc, controller), Path(path).name)
    figs = [("vehicle mass", "flight.vehicle_mass_kg")]
    if sc.sim.load.enabled:
        figs += [("load mass", "flight.load_mass_kg"), ("cable", "flight.cable_length_m")]
    figs += [("thrust curve", "rotors.thrust_max_n"), ("QTM latency", "mocap.latency_s"),
             ("geofence", "mission.geofence.min_m")]
    where = ", ".join(f"{name} {source_of(key, lb, own)}" for name, key in figs)
    lab_line = f"lab file: {lb.path}" if lb.path is not None else "lab file: none"
    mc.lines[1:1] = [f"{lab_line}; figures from: {where}"]
    return mc


def _peaks_line(peaks: dict, with_tension: bool) -> str:
    """The reference's peaks as ``slung check`` prints them (the tension for a slung load)."""
    ten = (f"tension {peaks['tension_n']:.3f} N (t = {peaks['tension_n_at_s']:.2f} s), " if with_tension else "")
    return (f"reference peaks: speed {peaks['speed_m_s']:.3f} m/s (t = {peaks['speed_m_s_at_s']:.2f} s), "
            f"acceleration {peaks['acc_m_s2']:.3f} m/s^2 (t = {peaks['acc_m_s2_at_s']:.2f} s), "
            f"tilt {peaks['tilt_deg']:.2f} deg (t = {peaks['tilt_deg_at_s']:.2f} s), " + ten
            + f"thrust {peaks['thrust_n']:.2f} N")


def _time_line(t_plan: float, endurance: float, battery) -> str:
    return (f"flight time: about {t_plan:.0f} s planned, battery allows {endurance:.0f} s "
            f"({battery.start_pct:g} % -> {battery.reserve_pct:g} % reserve)")


def _verdict_lines(problems) -> list[str]:
    return [f"refused: {p}" for p in problems] + ["OK: the mission may fly" if not problems
                                                  else f"REFUSED: {len(problems)} problem(s)"]
