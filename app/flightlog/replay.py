"""Deterministic replay of a flight log: the recorded mocap frames and vehicle status
(:meth:`FlightLog.tick_inputs`) through a fresh :class:`~app.core.flight.FlightComputer` built
from the log's own configuration, at the recorded tick times, through the same loop body
(:class:`app.core.loop.FlightLoop`), compared with the recorded setpoints.

    log = read_log("flight_logs/2026-12-16T07-30-00Z_bench.mcap")
    res = replay(log)                                     # same version, same configuration
    res.max_abs_diff() <= REPLAY_TOLERANCE                # True: the flight code is deterministic
    res = replay(log, {"flight.k_b": 20})                 # try a tuning change on recorded data
    print(format_replay(res))

The configuration comes from the metadata record ``slung`` (:func:`app.flightlog.flight_metadata`):
``config`` (the ``FlightConfig`` as data) -> :func:`flight_config_from_metadata`, and the mission
from ``mission_source["mission"]`` (the TOML table it was parsed from) ->
:func:`mission_from_metadata`.

Overrides (``--set``): ``flight.<field>`` for a field of ``FlightConfig`` (``flight.controller``,
``flight.swing_damping_1_s``), ``flight.<table>.<field>`` for a nested one
(``flight.gains.di_time_s``, ``flight.estimator_params.k_b``) or ``flight.<field>`` when that
name is unique among the nested tables (``flight.k_b``, ``flight.di_time_s``);
``mission.<path>`` sets a field of the mission's TOML table (``mission.profile.settle_s``).

The replay is open loop: the recorded vehicle motion is fed back whatever the replayed setpoints
are, so after a change the differences show where and how far the commands first diverge.

Each ``/tick`` record carries the abort input the tick stepped with and the capture clock offset
the runtime applied before its step (``abort``, ``capture_clock_offset_s``): the replay feeds
both back, so a real-time log replays exactly by construction (an operator's abort included).
Logs written before these were recorded: the abort is taken as never given, and in a real-time
log the offset (:class:`app.runtime.mocap_in.CaptureClockOffset`) is rebuilt from the recorded
frames; frames the runtime dropped as stale also entered its estimate but are not in the log, so
after a mocap stall such a replay can differ.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass, field, fields, is_dataclass

import numpy as np

from app.core.errors import ConfigurationError
from app.core.flight_config import FlightConfig
from app.core.flight import Command, VehicleStatus, make_flight_computer
from app.core.mission import MissionSpec, mission_from_dict
from app.core.phases import Action
from app.flightlog.reader import FlightLog
from app.core.loop import FlightLoop

#: A replay of a log by the same version with the same configuration differs from the recorded
#: setpoints by at most this [rad/s for rates, 1 for thrust]: the computation is the same
#: sequence of IEEE operations on the same inputs (JSON round-trips doubles exactly), so the
#: difference measured is 0; the tolerance only allows a different libm or CPU.
REPLAY_TOLERANCE = 1e-9


#: The log's metadata does not give a configuration, or an override is bad (the message names
#: it): the project's one configuration error, under the name replay's callers catch.
ConfigError = ConfigurationError


def _from_data(cls, data, path: str):
    """Rebuild dataclass ``cls`` from :func:`app.flightlog.as_data` output."""
    if not isinstance(data, dict):
        raise ConfigError(f"{path} must be a table, got {data!r}")
    hints = typing.get_type_hints(cls)
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ConfigError(f"{path}: unknown field(s) {', '.join(unknown)} (this version of {cls.__name__} has: "
                          f"{', '.join(sorted(known))})")
    kw = {}
    for f in fields(cls):
        if f.name not in data:
            continue
        kw[f.name] = _value(hints[f.name], data[f.name], f"{path}.{f.name}")
    try:
        return cls(**kw)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{path}: {exc}") from None


def _value(tp, v, path: str):
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if v is None and type(None) in args:
            return None
        for a in args:
            if a is not type(None):
                return _value(a, v, path)
    if is_dataclass(tp):
        return _from_data(tp, v, path)
    if isinstance(v, str) and v in ("nan", "inf", "-inf") and tp is float:
        return float(v)
    if tp is float and isinstance(v, (int, float)) and not isinstance(v, bool):
        return float(v)
    if (origin is tuple or tp is tuple) and isinstance(v, list):
        return tuple(v)
    return v


def flight_config_from_metadata(metadata: dict) -> FlightConfig:
    """The ``FlightConfig`` a log was flown with, from its ``slung`` metadata record (or the
    whole ``FlightLog.metadata``). Raises :class:`ConfigError` naming what is missing or bad."""
    meta = metadata.get("slung", metadata)
    cfg = meta.get("config")
    if not isinstance(cfg, dict):
        raise ConfigError("the log's metadata has no flight configuration ('slung' record, field 'config')")
    return _from_data(FlightConfig, cfg, "config")


def mission_from_metadata(metadata: dict) -> MissionSpec:
    """The ``MissionSpec`` of a log, parsed again from the mission table it was flown from
    (``mission_source["mission"]``, the scenario/mission TOML's ``[mission]``)."""
    meta = metadata.get("slung", metadata)
    src = meta.get("mission_source")
    table = src.get("mission") if isinstance(src, dict) else None
    if not isinstance(table, dict):
        raise ConfigError("the log's metadata has no mission table ('slung' record, field mission_source.mission)")
    name = (meta.get("mission") or {}).get("name", "mission") if isinstance(meta.get("mission"), dict) else "mission"
    try:
        return mission_from_dict(table, name=name)
    except ValueError as exc:
        raise ConfigError(f"the log's mission table: {exc}") from None


# --------------------------------------------------------------------------------------------
# overrides


def parse_set(items: list[str]) -> dict:
    """``["flight.k_b=20", ...]`` -> ``{"flight.k_b": 20.0}`` (numbers, true/false, else text)."""
    out = {}
    for it in items:
        key, sep, raw = it.partition("=")
        key = key.strip()
        if not sep or not key or not raw.strip():
            raise ConfigError(f"--set {it!r}: expected KEY=VALUE, e.g. flight.k_b=20")
        raw = raw.strip()
        if raw.lower() in ("true", "false"):
            val: object = raw.lower() == "true"
        else:
            try:
                val = int(raw) if raw.lstrip("+-").isdigit() else float(raw)
            except ValueError:
                val = raw
        out[key] = val
    return out


def _nested_paths(cls, prefix=()) -> dict[str, list[tuple]]:
    """Leaf field name -> the paths (tuples of field names) where it occurs below ``cls``."""
    out: dict[str, list[tuple]] = {}
    hints = typing.get_type_hints(cls)
    for f in fields(cls):
        tp = hints[f.name]
        inner = [a for a in typing.get_args(tp) if is_dataclass(a)] or ([tp] if is_dataclass(tp) else [])
        if inner:
            for k, v in _nested_paths(inner[0], prefix + (f.name,)).items():
                out.setdefault(k, []).extend(v)
        else:
            out.setdefault(f.name, []).append(prefix + (f.name,))
    return out


def _replace_path(obj, path: tuple, value, default_cls=None):
    name = path[0]
    if len(path) == 1:
        cur = getattr(obj, name)
        if isinstance(cur, bool) and not isinstance(value, bool):
            raise ConfigError(f"flight.{name} must be true or false, got {value!r}")
        if isinstance(cur, float) and not isinstance(cur, bool):
            if not isinstance(value, (int, float)) or isinstance(value, bool):
                raise ConfigError(f"flight.{name} must be a number, got {value!r}")
            value = float(value)
        return dataclasses.replace(obj, **{name: value})
    child = getattr(obj, name)
    if child is None:  # e.g. FlightConfig.estimator: None means the default built from the system
        tp = [a for a in typing.get_args(typing.get_type_hints(type(obj))[name]) if is_dataclass(a)][0]
        child = tp()
    return dataclasses.replace(obj, **{name: _replace_path(child, path[1:], value)})


def apply_overrides(config: FlightConfig, mission_table: dict, overrides: dict) -> tuple[FlightConfig, dict]:
    """``(config, mission table)`` with the ``--set`` overrides applied (module docstring)."""
    table = _deepcopy(mission_table)
    leaves = _nested_paths(FlightConfig)
    for key, value in overrides.items():
        parts = key.split(".")
        if parts[0] == "mission" and len(parts) >= 2:
            d = table
            for p in parts[1:-1]:
                d = d.setdefault(p, {})
                if not isinstance(d, dict):
                    raise ConfigError(f"--set {key}: {p} is not a table")
            d[parts[-1]] = value
            continue
        if parts[0] != "flight" or len(parts) < 2:
            raise ConfigError(f"--set {key}: keys start with 'flight.' or 'mission.' (e.g. flight.k_b=20)")
        rest = tuple(parts[1:])
        if len(rest) == 1 and rest[0] not in {f.name for f in fields(FlightConfig)}:
            cands = leaves.get(rest[0], [])
            if not cands:
                raise ConfigError(f"--set {key}: FlightConfig has no field {rest[0]!r}")
            if len(cands) > 1:
                raise ConfigError(f"--set {key}: {rest[0]!r} is ambiguous, say which: "
                                  + ", ".join("flight." + ".".join(c) for c in cands))
            rest = cands[0]
        elif rest not in [p for ps in leaves.values() for p in ps]:
            raise ConfigError(f"--set {key}: FlightConfig has no field {'.'.join(rest)!r}")
        try:
            config = _replace_path(config, rest, value)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"--set {key}={value!r}: {exc}") from None
    return config, table


def _deepcopy(d):
    if isinstance(d, dict):
        return {k: _deepcopy(v) for k, v in d.items()}
    if isinstance(d, list):
        return [_deepcopy(v) for v in d]
    return d


# --------------------------------------------------------------------------------------------
# replay


class _ReplayLink:
    """The vehicle link of a replay: the recorded status, setpoints and actions collected."""

    def __init__(self):
        self.status_now = VehicleStatus(armed=False, landed=True)
        self.actions: list[tuple[int, Action]] = []

    def status(self) -> VehicleStatus:
        return self.status_now

    def send_setpoint(self, t_ns, rate_sp_frd_rad_s, thrust_norm) -> None:
        pass

    def request_action(self, t_ns, action) -> None:
        self.actions.append((t_ns, action))


@dataclass
class ChannelDiff:
    """Largest difference of one setpoint channel: value, where (tick index, time [s] from the
    first tick, phase recorded there) and the first tick whose difference exceeds the tolerance."""

    name: str
    unit: str
    max_abs: float
    at_index: int
    at_t_s: float
    at_phase: str
    recorded: float
    replayed: float
    first_over_t_s: float | None


@dataclass
class ReplayResult:
    path: str
    ticks: int
    tolerance: float
    overrides: dict
    channels: list[ChannelDiff]
    phases_recorded: list[tuple[float, str]]
    phases_replayed: list[tuple[float, str]]
    first_phase_divergence_t_s: float | None
    action_mismatches: int
    notes: list[str] = field(default_factory=list)
    t_s: np.ndarray | None = None
    recorded: dict | None = None
    replayed: dict | None = None

    def max_abs_diff(self) -> float:
        return max((c.max_abs for c in self.channels), default=0.0)

    @property
    def identical(self) -> bool:
        return (self.max_abs_diff() <= self.tolerance and self.first_phase_divergence_t_s is None
                and self.action_mismatches == 0)

    def as_dict(self) -> dict:
        return {"path": self.path, "ticks": self.ticks, "tolerance": self.tolerance, "overrides": self.overrides,
                "identical": self.identical, "max_abs_diff": self.max_abs_diff(),
                "channels": [dataclasses.asdict(c) for c in self.channels],
                "phases_recorded": self.phases_recorded, "phases_replayed": self.phases_replayed,
                "first_phase_divergence_t_s": self.first_phase_divergence_t_s,
                "action_mismatches": self.action_mismatches, "notes": self.notes}


def replay(log: FlightLog, overrides: dict | None = None, tolerance: float = REPLAY_TOLERANCE) -> ReplayResult:
    """Replay ``log`` (module docstring). Raises :class:`ConfigError` when the log has no
    usable configuration or an override is bad."""
    overrides = dict(overrides or {})
    config = flight_config_from_metadata(log.metadata)
    meta = log.metadata.get("slung", {})
    table = (meta.get("mission_source") or {}).get("mission")
    mission = mission_from_metadata(log.metadata)
    if overrides:
        config, table = apply_overrides(config, table, overrides)
        try:
            mission = mission_from_dict(table, name=mission.name)
        except ValueError as exc:
            raise ConfigError(f"--set: {exc}") from None
    inputs = log.tick_inputs()
    notes = []
    if log.truncated:
        notes.append(log.note)
    if not inputs:
        raise ConfigError(f"{log.path} has no recorded ticks (/tick) to replay")
    realtime = (meta.get("clock") or {}).get("log_time") == "monotonic"
    recorded_inputs = all(ti.has_inputs for ti in inputs)
    clock = None
    if realtime and not recorded_inputs:
        # the runtime's capture clock offset (app.runtime.mocap_in), rebuilt from the frames
        clock = _capture_clock(meta)
        notes.append("real-time log: the capture clock offset is rebuilt from the recorded frames (the runtime's "
                     "windowed minimum of receive - capture time); frames the runtime dropped as stale are not in "
                     "the log, and could have moved it")
    computer = make_flight_computer(mission, config)
    link = _ReplayLink()
    loop = FlightLoop(computer, link)
    sp = log["/setpoint"]
    rec_rate = sp.field("rate_sp_frd_rad_s")
    rec_thr = sp.field("thrust_norm").astype(float)
    rec_t = sp.t_ns
    tick_phase = [r["phase"] for r in log["/tick"].records]
    tick_action = [r["action"] for r in log["/tick"].records]
    n = min(len(inputs), len(rec_t))
    rates = np.full((n, 3), math.nan)
    thr = np.full(n, math.nan)
    phases, actions = [], []
    cur_off = None
    for i in range(n):
        ti = inputs[i]
        if clock is not None:
            for rf in ti.frames:
                clock.add(rf.recv_ns, rf.recv_ns - rf.frame.capture_time_us * 1000)
            o = clock.offset_ns()
            off = None if o is None else o * 1e-9
            if off is not None and off != cur_off:
                computer.estimator.set_capture_clock_offset(off)
                cur_off = off
        link.status_now = ti.status
        if recorded_inputs:
            cmd: Command = loop.tick(ti.t_ns, ti.frames, ti.abort, capture_clock_offset_s=ti.capture_clock_offset_s)
        else:
            cmd = loop.tick(ti.t_ns, ti.frames)
        rates[i] = cmd.rate_sp_frd_rad_s
        thr[i] = cmd.thrust_norm
        phases.append(cmd.phase.value)
        actions.append(cmd.action.value)
    t0 = int(rec_t[0])
    t_s = (rec_t[:n] - t0) * 1e-9
    chans = []
    for name, unit, a, b in (("roll_rate_sp_frd", "rad/s", rec_rate[:n, 0], rates[:, 0]),
                             ("pitch_rate_sp_frd", "rad/s", rec_rate[:n, 1], rates[:, 1]),
                             ("yaw_rate_sp_frd", "rad/s", rec_rate[:n, 2], rates[:, 2]),
                             ("thrust_norm", "1", rec_thr[:n], thr)):
        d = np.abs(a - b)
        d = np.where(np.isnan(a) & np.isnan(b), 0.0, d)
        d = np.where(np.isnan(d), math.inf, d)
        j = int(np.argmax(d)) if n else 0
        over = np.nonzero(d > tolerance)[0]
        chans.append(ChannelDiff(name, unit, float(d[j]), j, float(t_s[j]), tick_phase[j], float(a[j]), float(b[j]),
                                 float(t_s[over[0]]) if over.size else None))
    div = [i for i in range(n) if phases[i] != tick_phase[i]]

    def transitions(ph):
        out, last = [], None
        for i, p in enumerate(ph):
            if p != last:
                out.append((round(float(t_s[i]), 6), p))
                last = p
        return out

    if len(inputs) != len(rec_t):
        notes.append(f"{len(inputs)} ticks but {len(rec_t)} setpoints recorded: compared the first {n}")
    return ReplayResult(
        path=log.path, ticks=n, tolerance=tolerance, overrides=overrides, channels=chans,
        phases_recorded=transitions(tick_phase[:n]), phases_replayed=transitions(phases),
        first_phase_divergence_t_s=float(t_s[div[0]]) if div else None,
        action_mismatches=sum(1 for i in range(n) if actions[i] != tick_action[i]), notes=notes,
        t_s=t_s, recorded={"rate_sp_frd_rad_s": rec_rate[:n], "thrust_norm": rec_thr[:n]},
        replayed={"rate_sp_frd_rad_s": rates, "thrust_norm": thr})


def _capture_clock(meta: dict):
    """The runtime's capture clock offset estimator with the log's settings (defaults when the
    log does not record them)."""
    from app.runtime.mocap_in import CaptureClockOffset, MocapInConfig

    rt = meta.get("runtime") if isinstance(meta.get("runtime"), dict) else {}
    mc = rt.get("mocap") if isinstance(rt.get("mocap"), dict) else {}
    c = MocapInConfig()
    return CaptureClockOffset(float(mc.get("offset_window_s", c.offset_window_s)),
                              float(mc.get("nominal_latency_s", c.nominal_latency_s)))


def format_replay(res: ReplayResult) -> str:
    """The terminal report of a replay."""
    lines = [f"replay of {res.path}: {res.ticks} ticks"
             + (f", overrides {', '.join(f'{k}={v}' for k, v in res.overrides.items())}" if res.overrides else
                ", the log's own configuration")]
    head = ["channel", "max |diff|", "unit", "at t [s]", "phase there", "recorded", "replayed", "first > tol at t [s]"]
    rows = [[c.name, f"{c.max_abs:.3g}", c.unit, f"{c.at_t_s:.3f}", c.at_phase, f"{c.recorded:.6g}",
             f"{c.replayed:.6g}", "-" if c.first_over_t_s is None else f"{c.first_over_t_s:.3f}"] for c in res.channels]
    lines += table(head, rows)
    if res.first_phase_divergence_t_s is None:
        lines.append("phases: the same sequence at the same ticks")
    else:
        lines.append(f"phases diverge at t = {res.first_phase_divergence_t_s:.3f} s")
        lines.append("  recorded: " + ", ".join(f"{p} @ {t:.2f} s" for t, p in res.phases_recorded))
        lines.append("  replayed: " + ", ".join(f"{p} @ {t:.2f} s" for t, p in res.phases_replayed))
    lines.append(f"actions differing: {res.action_mismatches} ticks")
    for n in res.notes:
        lines.append(f"note: {n}")
    verdict = ("IDENTICAL" if res.identical else "DIFFERENT")
    lines.append(f"{verdict}: largest difference {res.max_abs_diff():.3g} (tolerance {res.tolerance:g})")
    return "\n".join(lines)


def table(head: list[str], rows: list[list[str]]) -> list[str]:
    """Left-aligned text table lines (header, rule, rows)."""
    widths = [max(len(str(r[i])) for r in rows + [head]) for i in range(len(head))]
    out = ["  ".join(str(x).ljust(w) for x, w in zip(head, widths, strict=False)).rstrip(),
           "  ".join("-" * w for w in widths)]
    out += ["  ".join(str(x).ljust(w) for x, w in zip(r, widths, strict=False)).rstrip() for r in rows]
    return out
