"""Scenarios for the closed-loop runner: a built-in name or a TOML file, validated.

A scenario file has these tables (every one optional except ``[mission]``):

* ``[scenario]``: ``description``; ``initial`` = ``"hanging"`` (hover, load hanging at rest
  under the vehicle) or ``"landed"`` (vehicle on its legs, load on the floor);
  ``load_start_m`` (hanging: the load position; landed: the load's floor position [m]);
  ``vehicle_start_m`` (landed: the vehicle's floor position [x, y] [m]); ``initial_swing_deg``
  (hanging: initial cable angle from vertical, about +y [deg]); ``duration_s`` (simulated
  time limit, default: the mission's plan + 60 s); ``control_rate_hz`` (250); ``rms_window_s``
  (rms error over the last N s of tracking; default: the whole tracking phase).
* ``[vehicle] [rotors] [rate_loop] [load] [ground] [disturbance] [wind] [mocap]`` and
  ``dt_s``: the simulator's parameters (:meth:`sim.params.SimParams.from_dict`), i.e. the
  *true* plant.
* ``[flight]``: what the flight code is told (its nominal model): ``vehicle_mass_kg``,
  ``load_mass_kg``, ``cable_length_m`` (default: the nominal paper values 1.442 / 0.144 / 0.5,
  *not* the true plant's), ``thrust_model`` = ``"identified"`` (the motors' curve measured on a
  thrust stand, without the disturbance b: the default) or ``"hover_linear"`` (a linear curve
  through the hover throttle with the load, PX4's THR_MDL_FAC = 0 default);
  ``vehicle_drag_n_s_m`` / ``load_drag_n_s_m`` (identified linear drag for the feed-forward,
  default 0.1 / 0.005, the simulator's defaults; 0 turns it off); ``estimator_jerk_psd``
  (the mocap filters' white-jerk density q [m^2/s^5], default 1); ``estimator_model_jerk_psd``
  (the density used while the flight code gives the filters its model accelerations, default
  0.0003: smoother velocities, hence a smaller noise-driven bias of b_hat under the stiffer
  flight tuning of the law; 0.02, the estimator's own default, left b_hat 0.26 N for b = 0.2 N
  on paper-circle).
* ``[mission]``: :func:`app.core.mission.mission_from_dict`.

Checked at load, before a run: the plant's load must be liftable
(:func:`sim.params.check_liftable`), the start above the floor with the cable fitting, the run
(``duration_s``, the mission's tracking phase) at most :data:`MAX_DURATION_S`.

Errors name the file and the field (``paper-circle.toml: mission.reference.radius_m must be
> 0.0, got -1``).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from app.core.mission import MissionSpec, check_table_keys, mission_from_dict
from app.core.validation import check_toml_number
from sim.params import MIN_LOAD_MASS_KG, SimParams, check_liftable

SCENARIO_DIR = Path(__file__).with_name("scenarios")

#: Longest simulated run [s]: 15 min, one battery of the bench vehicle (the default battery
#: sags from 12.6 V to 10.5 V in that time). The runner keeps per-step records, so a longer
#: run only fills memory.
MAX_DURATION_S = 900.0

_SIM_SECTIONS = {"vehicle", "rotors", "rate_loop", "load", "ground", "disturbance", "wind", "mocap", "dt_s"}
_TOP = _SIM_SECTIONS | {"scenario", "flight", "mission"}
_SCEN_KEYS = {"description", "initial", "load_start_m", "vehicle_start_m", "initial_swing_deg", "duration_s",
              "control_rate_hz", "rms_window_s"}
_FLIGHT_KEYS = {"vehicle_mass_kg", "load_mass_kg", "cable_length_m", "thrust_model", "vehicle_drag_n_s_m",
                "load_drag_n_s_m", "estimator_jerk_psd", "estimator_model_jerk_psd"}


@dataclass(frozen=True)
class FlightModel:
    """The flight code's nominal model (it does not know the plant exactly)."""

    vehicle_mass_kg: float = 1.442
    load_mass_kg: float = 0.144
    cable_length_m: float = 0.5
    thrust_model: str = "identified"
    vehicle_drag_n_s_m: float = 0.1
    load_drag_n_s_m: float = 0.005
    estimator_jerk_psd: float = 1.0
    estimator_model_jerk_psd: float = 0.0003


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    sim: SimParams
    mission: MissionSpec
    flight: FlightModel
    initial: str = "hanging"
    load_start_m: tuple = (0.0, 0.0, 1.5)
    vehicle_start_m: tuple = (0.0, 0.0)
    initial_swing_deg: float = 0.0
    duration_s: float | None = None
    control_rate_hz: float = 250.0
    rms_window_s: float | None = None
    source: dict = field(default_factory=dict, repr=False, compare=False)


def builtin_names() -> list[str]:
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def load_scenario(name_or_path: str | Path, overrides: dict | None = None) -> Scenario:
    """A built-in scenario by name (``paper-circle``) or a TOML file by path."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        if p.is_dir():
            raise ValueError(f"scenario file {str(p)!r} is a directory, not a .toml file")
        if not p.exists():
            raise ValueError(f"scenario file {str(p)!r} does not exist")
        label = p.name
    else:
        p = SCENARIO_DIR / f"{name_or_path}.toml"
        if not p.is_file():
            raise ValueError(f"unknown scenario {str(name_or_path)!r}: built-ins are {', '.join(builtin_names())} "
                             "(or give a path to a .toml file)")
        label = p.name
    try:
        text = p.read_bytes().decode("utf-8")
    except UnicodeDecodeError as e:
        raise ValueError(f"scenario file {str(p)!r} is not a text (UTF-8) TOML file: byte 0x{e.object[e.start]:02x} "
                         f"at offset {e.start}") from None
    except OSError as e:
        raise ValueError(f"scenario file {str(p)!r} cannot be read: {e.strerror or e}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{label}: not valid TOML: {e}") from None
    if overrides:
        data = _merge(data, overrides)
    try:
        return scenario_from_dict(data, name=p.stem)
    except ValueError as e:
        raise ValueError(f"{label}: {e}") from None


def _merge(a: dict, b: dict) -> dict:
    out = dict(a)
    for k, v in b.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _num(d, k, path, default, lo=None, lo_open=True):
    """``d[k]`` checked (finite, above ``lo``), or ``default`` when absent."""
    return default if k not in d else check_toml_number(f"{path}.{k}", d[k], lo=lo, lo_open=lo_open)


def _vec(d, k, path, n, default):
    if k not in d:
        return default
    v = d[k]
    if not isinstance(v, list) or len(v) != n:
        raise ValueError(f"{path}.{k} must be a list of {n} numbers, got {v!r}")
    return tuple(check_toml_number(f"{path}.{k}[{i}]", x) for i, x in enumerate(v))


def scenario_from_dict(data: dict, name: str = "scenario") -> Scenario:
    """Validate a parsed scenario; ValueError names the bad field."""
    unknown = sorted(set(data) - _TOP)
    if unknown:
        raise ValueError(f"unknown table(s) {', '.join(unknown)} (allowed: {', '.join(sorted(_TOP))})")
    sim = SimParams.from_dict({k: v for k, v in data.items() if k in _SIM_SECTIONS})
    check_liftable(sim)
    sc = data.get("scenario", {})
    check_table_keys(sc, _SCEN_KEYS, "scenario")
    initial = sc.get("initial", "hanging")
    if initial not in ("hanging", "landed"):
        raise ValueError(f"scenario.initial must be 'hanging' or 'landed', got {initial!r}")
    fl = data.get("flight", {})
    check_table_keys(fl, _FLIGHT_KEYS, "flight")
    tm = fl.get("thrust_model", "identified")
    if tm not in ("identified", "hover_linear"):
        raise ValueError(f"flight.thrust_model must be 'identified' or 'hover_linear', got {tm!r}")
    flight = FlightModel(_num(fl, "vehicle_mass_kg", "flight", 1.442, 0.0), _num(fl, "load_mass_kg", "flight", 0.144, MIN_LOAD_MASS_KG, lo_open=False),
                         _num(fl, "cable_length_m", "flight", 0.5, 0.0), tm,
                         _num(fl, "vehicle_drag_n_s_m", "flight", 0.1, 0.0, lo_open=False),
                         _num(fl, "load_drag_n_s_m", "flight", 0.005, 0.0, lo_open=False),
                         _num(fl, "estimator_jerk_psd", "flight", 1.0, 0.0),
                         _num(fl, "estimator_model_jerk_psd", "flight", 0.0003, 0.0))
    if "mission" not in data:
        raise ValueError("mission table is required")
    mission = mission_from_dict(data["mission"], name=name)
    if (initial == "hanging") != (mission.start == "hanging"):
        raise ValueError(f"scenario.initial = {initial!r} does not match mission.start = {mission.start!r}")
    swing = _num(sc, "initial_swing_deg", "scenario", 0.0)
    if not -60.0 < swing < 60.0:
        raise ValueError(f"scenario.initial_swing_deg must be within (-60, 60), got {swing}")
    if mission.track_duration_s > MAX_DURATION_S:
        raise ValueError(f"the mission's tracking phase lasts {mission.track_duration_s:g} s, more than the longest "
                         f"simulated run ({MAX_DURATION_S:g} s, one battery)")
    dur = _num(sc, "duration_s", "scenario", None, 0.0)
    if dur is not None and dur > MAX_DURATION_S:
        raise ValueError(f"scenario.duration_s must be <= {MAX_DURATION_S:g} s (15 min, one battery), got {dur:g}")
    rate = _num(sc, "control_rate_hz", "scenario", 250.0, 0.0)
    if rate > 1.0 / sim.dt_s + 1e-9:
        raise ValueError(f"scenario.control_rate_hz = {rate} exceeds the physics rate 1/dt_s = {1.0 / sim.dt_s:g} Hz")
    rms_w = _num(sc, "rms_window_s", "scenario", None, 0.0)
    load_start = _vec(sc, "load_start_m", "scenario", 3, (0.0, 0.0, 1.5 if initial == "hanging" else 0.0))
    vehicle_start = _vec(sc, "vehicle_start_m", "scenario", 2, (0.0, 0.0))
    _check_start(sim, initial, load_start, vehicle_start, swing)
    return Scenario(
        name=name, description=str(sc.get("description", name)), sim=sim, mission=mission, flight=flight,
        initial=initial, load_start_m=load_start, vehicle_start_m=vehicle_start, initial_swing_deg=swing,
        duration_s=dur, control_rate_hz=rate, rms_window_s=rms_w, source=data,
    )


def _check_start(sim: SimParams, initial: str, load_m, vehicle_xy_m, swing_deg: float) -> None:
    """The start pose is above the floor (world z up, floor z = 0) and the cable fits: a
    hanging load at or above the floor with the vehicle ``d cos(swing)`` above it no lower
    than its legs; a landed load on the floor within the cable's reach of the landed vehicle."""
    d = sim.load.cable_length_m
    legs = sim.vehicle.leg_height_m
    if initial == "hanging":
        if load_m[2] < 0.0:
            raise ValueError(f"scenario.load_start_m z = {load_m[2]:g} m is below the floor (z = 0)")
        vehicle_z = load_m[2] + d * math.cos(math.radians(swing_deg))
        if vehicle_z < legs:
            raise ValueError(f"scenario.load_start_m z = {load_m[2]:g} m puts the vehicle at z = {vehicle_z:.3f} m, "
                             f"below its leg height {legs:g} m above the floor")
        return
    if load_m[2] != 0.0:
        raise ValueError(f"scenario.load_start_m z must be 0 for a landed start (the load rests on the floor), "
                         f"got {load_m[2]:g}")
    reach = math.sqrt(max(d * d - legs * legs, 0.0))
    off = math.hypot(load_m[0] - vehicle_xy_m[0], load_m[1] - vehicle_xy_m[1])
    if off >= reach:
        raise ValueError(f"scenario.load_start_m is {off:.3f} m from the landed vehicle: the load must lie within "
                         f"{reach:.3f} m (cable {d:g} m, legs {legs:g} m) for a slack cable")
