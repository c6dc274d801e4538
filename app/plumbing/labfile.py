"""The lab file: what the flight code believes about a lab's real system, apart from missions
and from the simulated plant.

Found as ``--lab FILE``, else ``./slung.toml``, else ``~/.config/slung/slung.toml`` (``--no-lab``:
none). ``slung fly`` and ``slung check`` read it; a mission file (and ``--config``) overrides it
key by key, flags override both. Its tables::

    [vehicle]   mass_kg, drag_n_s_m, thrust_model ("identified" | "hover_linear"),
                rotor_thrust_max_n, thrust_curve_fac (the thrust stand's curve: one rotor at full
                throttle [N], PX4's THR_MDL_FAC), attitude_rate_lag_s (where the inner loop is
                not identified on take-off), force_estimate (true: fly the horizontal force
                estimate, for a lab with a draught)
    [load]      enabled (false: a bare vehicle), mass_kg, cable_length_m, drag_n_s_m
    [qtm]       latency_s (QTM's stated processing latency [s])
    [link]      mavlink_url, zenoh_connect, zenoh_config (a zenoh JSON5 file), prefix, autopilot_sysid
    [px4]       set_params (true: slung fly sets the vision-only lab profile)
    [geofence]  min_m, max_m (the lab's box; a mission's own [mission.geofence] wins)
    [logs]      dir, keep_gb (the log folder and its budget, slung fly --log-keep-gb)

A table or key it does not know is an error that names where it belongs (a mission table goes
in the mission file, a plant table in a scenario for ``slung simulate``). :func:`read_lab`
returns the scenario-format tables it stands for (``[flight]``, ``[rotors]``, ``[load]``,
``[mocap]``, ``[link]``, the mission's geofence), the command options, and for each figure
where it came from.
"""

from __future__ import annotations

import math
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from app.core.attitude_prediction import MAX_RATE_LAG_S
from app.core.params import MAX_MOCAP_LATENCY_S

LAB_NAME = "slung.toml"

#: table -> key -> (scenario table, scenario key) or ("option", option name)
MAP: dict[str, dict[str, tuple[str, str]]] = {
    "vehicle": {"mass_kg": ("flight", "vehicle_mass_kg"), "drag_n_s_m": ("flight", "vehicle_drag_n_s_m"),
                "drag_max_n_s_m": ("flight", "vehicle_drag_max_n_s_m"), "estimate_drag": ("flight", "estimate_drag"),
                "thrust_model": ("flight", "thrust_model"), "rotor_thrust_max_n": ("rotors", "thrust_max_n"),
                "thrust_curve_fac": ("rotors", "thrust_curve_fac"),
                "attitude_rate_lag_s": ("flight", "attitude_rate_lag_s"),
                "force_estimate": ("flight", "force_estimate")},
    "load": {"enabled": ("load", "enabled"), "mass_kg": ("flight", "load_mass_kg"),
             "cable_length_m": ("flight", "cable_length_m"), "drag_n_s_m": ("flight", "load_drag_n_s_m")},
    "qtm": {"latency_s": ("mocap", "latency_s")},
    "link": {"mavlink_url": ("link", "mavlink_url"), "zenoh_connect": ("link", "zenoh_connect"),
             "prefix": ("link", "prefix"), "zenoh_config": ("option", "zenoh_config"),
             "autopilot_sysid": ("option", "autopilot_sysid")},
    "px4": {"set_params": ("option", "set_px4_params")},
    "geofence": {"min_m": ("geofence", "min_m"), "max_m": ("geofence", "max_m")},
    "logs": {"dir": ("option", "log_dir"), "keep_gb": ("option", "log_keep_gb")},
}
#: where a table of another file format belongs, for the error that names it
ELSEWHERE = {"mission": "the mission file", "scenario": "a scenario file (slung simulate)",
             "flight": "the scenario format; in the lab file the vehicle is [vehicle] and the load [load]",
             "rotors": "a scenario file (the simulated plant); the thrust curve here is [vehicle] rotor_thrust_max_n "
                       "and thrust_curve_fac",
             "disturbance": "a scenario file (the simulated plant)", "wind": "a scenario file (the simulated plant)",
             "mocap": "a scenario file (the simulated plant); QTM's latency here is [qtm] latency_s",
             "ground": "a scenario file (the simulated plant)", "rate_loop": "a scenario file (the simulated plant)",
             "montecarlo": "a scenario file (slung montecarlo)", "battery": "the mission file"}


@dataclass(frozen=True)
class Lab:
    """A lab file read: ``path`` (None: no lab file), the scenario-format ``tables`` it stands
    for, the command ``options`` it sets, and ``sources``: scenario key (``flight.vehicle_mass_kg``)
    -> the lab file's key (``[vehicle] mass_kg``)."""

    path: Path | None = None
    tables: dict = field(default_factory=dict)
    options: dict = field(default_factory=dict)
    sources: dict = field(default_factory=dict)


def find_lab(explicit: str | None = None, no_lab: bool = False, cwd: Path | None = None,
             home: Path | None = None) -> Path | None:
    """The lab file to read: ``explicit`` (must exist), else ``cwd/slung.toml``, else
    ``home/.config/slung/slung.toml``; None when there is none or ``no_lab``."""
    if no_lab:
        return None
    if explicit:
        p = Path(explicit)
        if not p.is_file():
            raise ValueError(f"--lab {explicit!r}: no such file")
        return p
    for p in (Path(cwd or Path.cwd()) / LAB_NAME,
              Path(home or Path(os.path.expanduser("~"))) / ".config" / "slung" / LAB_NAME):
        if p.is_file():
            return p
    return None


#: what each lab-file key must be, as its error says it (``[vehicle] mass_kg must be a number >= 0``);
#: a key not named here is a number >= 0. The scenario key it stands for then applies its own
#: bounds (docs/reference/configuration.md lists both).
RULES = {"thrust_model": '"identified" or "hover_linear"', "enabled": "true or false", "set_params": "true or false",
         "estimate_drag": "true or false", "force_estimate": "true or false",
         "mavlink_url": "a non-empty string", "zenoh_connect": "a non-empty string",
         "zenoh_config": "a non-empty string", "prefix": "a non-empty string", "dir": "a non-empty string",
         "autopilot_sysid": "a MAVLink system id 1..255", "min_m": "[x, y, z] in metres",
         "max_m": "[x, y, z] in metres"}
NUMBER_RULE = "a number >= 0"
#: (table, key) -> (lower bound, lower bound excluded, upper bound, the rule as the error says it):
#: the figures a lab gets wrong by a unit (grams for kilograms, centimetres for metres,
#: milliseconds for seconds), checked here whether or not a mission file overrides them
RANGED = {
    ("vehicle", "mass_kg"): (0.0, True, 30.0, "a mass in kilograms, > 0 and at most 30 (an IRIS+ is 1.442, not 1442 g)"),
    ("vehicle", "attitude_rate_lag_s"): (0.0, False, MAX_RATE_LAG_S,
                                         f"a delay in seconds, 0 to {MAX_RATE_LAG_S:g} (20 ms is 0.02)"),
    ("load", "mass_kg"): (0.0, True, 10.0, "a mass in kilograms, > 0 and at most 10 (0.144, not 144 g)"),
    ("load", "cable_length_m"): (0.0, True, 5.0, "a length in metres, > 0 and at most 5 (0.5, not 50 cm)"),
    ("qtm", "latency_s"): (0.0, False, MAX_MOCAP_LATENCY_S,
                           f"a delay in seconds, 0 to {MAX_MOCAP_LATENCY_S:g} (QTM's 6.5 ms is 0.0065)"),
}


def rule_of(key: str, table: str | None = None) -> str:
    """What lab-file key ``key`` (of ``[table]``) must be (:data:`RANGED`, :data:`RULES`)."""
    r = RANGED.get((table, key)) if table is not None else None
    return r[3] if r is not None else RULES.get(key, NUMBER_RULE)


def _check_value(where: str, key: str, v, table: str | None = None):
    rng = RANGED.get((table, key)) if table is not None else None
    if rng is not None:
        lo, lo_open, hi, rule = rng
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                or not (v > lo if lo_open else v >= lo) or v > hi:
            raise ValueError(f"{where} must be {rule}, got {v!r}")
        return v
    rule = rule_of(key)
    if key in ("thrust_model",):
        ok = v in ("identified", "hover_linear")
    elif rule == "true or false":
        ok = isinstance(v, bool)
    elif rule == "a non-empty string":
        ok = isinstance(v, str) and bool(v)
    elif key == "autopilot_sysid":
        ok = not isinstance(v, bool) and isinstance(v, int) and 1 <= v <= 255
    elif key in ("min_m", "max_m"):
        ok = (isinstance(v, list) and len(v) == 3 and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                          and math.isfinite(x) for x in v))
    else:
        ok = not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v) and v >= 0
    if not ok:
        raise ValueError(f"{where} must be {rule}, got {v!r}")
    return v


def read_lab(path: Path | None) -> Lab:
    """The lab file at ``path`` (None: an empty :class:`Lab`); ValueError naming the file, the
    table and the key, and where a misplaced table belongs."""
    if path is None:
        return Lab()
    p = Path(path)
    try:
        data = tomllib.loads(p.read_bytes().decode("utf-8"))
    except UnicodeDecodeError:
        raise ValueError(f"lab file {str(p)!r} is not a text (UTF-8) TOML file") from None
    except OSError as e:
        raise ValueError(f"lab file {str(p)!r} cannot be read: {e.strerror or e}") from None
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{p.name}: not valid TOML: {e}") from None
    tables: dict = {}
    options: dict = {}
    sources: dict = {}
    for table, body in data.items():
        if table not in MAP:
            where = ELSEWHERE.get(table)
            raise ValueError(f"{p.name}: [{table}] does not belong in the lab file" + (f": it goes in {where}" if where
                             else f" (its tables: {', '.join(f'[{t}]' for t in MAP)})"))
        if not isinstance(body, dict):
            raise ValueError(f"{p.name}: {table} must be a table [{table}]")
        for key, v in body.items():
            if key not in MAP[table]:
                raise ValueError(f"{p.name}: [{table}] {key} is not a lab setting (the keys of [{table}]: "
                                 f"{', '.join(MAP[table])})")
            _check_value(f"{p.name}: [{table}] {key}", key, v, table)
            dest, name = MAP[table][key]
            if dest == "option":
                options[name] = v
                continue
            if dest == "geofence":
                tables.setdefault("mission", {}).setdefault("geofence", {})[name] = v
                sources[f"mission.geofence.{name}"] = f"[{table}] {key}"
                continue
            tables.setdefault(dest, {})[name] = v
            sources[f"{dest}.{name}"] = f"[{table}] {key}"
    gf = tables.get("mission", {}).get("geofence")
    if gf is not None and set(gf) != {"min_m", "max_m"}:
        raise ValueError(f"{p.name}: [geofence] needs both min_m and max_m")
    return Lab(p, tables, options, sources)


#: the lab's figures of the load and its flying (scenario ``[flight]`` keys) that a bare-vehicle
#: mission has no use for: left out of it, where the same keys in the mission file are refused
LOAD_ONLY_FLIGHT_KEYS = ("load_mass_kg", "cable_length_m", "load_drag_n_s_m", "force_estimate")


def merge_under(lab: Lab, data: dict) -> dict:
    """``data`` (a mission or scenario file's tables) over the lab's tables, key by key; the lab's
    geofence only when the mission has none. For a bare-vehicle mission (``[load] enabled =
    false``) the lab's load figures and force estimate (:data:`LOAD_ONLY_FLIGHT_KEYS`) are left
    out: the lab file holds the lab's load for every mission that carries it."""
    out = {k: (dict(v) if isinstance(v, dict) else v) for k, v in lab.tables.items() if k != "mission"}
    for k, v in data.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = {**out[k], **v}
        else:
            out[k] = v
    load, own = out.get("load"), data.get("flight") if isinstance(data.get("flight"), dict) else {}
    if isinstance(load, dict) and load.get("enabled") is False and isinstance(out.get("flight"), dict):
        out["flight"] = {k: v for k, v in out["flight"].items() if k not in LOAD_ONLY_FLIGHT_KEYS or k in own}
    gf = lab.tables.get("mission", {}).get("geofence")
    if gf is not None and isinstance(out.get("mission"), dict) and "geofence" not in out["mission"]:
        out["mission"] = {**out["mission"], "geofence": dict(gf)}
    return out


def source_of(key: str, lab: Lab, data: dict) -> str:
    """Where the figure of scenario key ``key`` (``flight.vehicle_mass_kg``) came from: the
    mission file, the lab file (its key), or the default."""
    node = data
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            node = None
            break
        node = node[part]
    if node is not None:
        return "mission file"
    if key in lab.sources:
        return f"lab file {lab.sources[key]}"
    return "default"
