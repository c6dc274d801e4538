"""Closed-loop runner: fly a scenario in simulated time through exactly the flight code path.

    mocap model (noise, latency, dropouts) -> FlightLoop.tick (FlightComputer.step: estimator
    -> phases -> controller -> attitude layer -> thrust model) -> SimTimeLink -> the PX4-like
    commander of ``slung sim`` -> the simulator's rate loop and hybrid physics

The loop body is :class:`app.core.loop.FlightLoop`, the same code the real-time runtime
ticks; only its clock (simulated, integer ns) and its vehicle link differ:
:class:`sim.scenarios.sim_link.SimTimeLink` speaks to :class:`sim.px4.bench_vehicle.BenchVehicle` as
MAVSDK speaks to PX4 (SET_ATTITUDE_TARGET body rates, COMMAND_LONG actions, OFFBOARD entered by
the shared :class:`app.core.offboard.OffboardSequencer` after a > 1 s setpoint stream, the
mocap pose forwarded as vision). So the autopilot side behaves like ``slung sim``: OFFBOARD
rules, arming checks, offboard-loss failsafe, its land mode and land detector (LAND asked by
the flight code is flown by the autopilot; "landed" and the disarm come from its land
detector). A hanging start is a vehicle armed and holding (AUTO.LOITER) when the app takes over.

The flight loop and the autopilot tick at ``Scenario.control_rate_hz`` (250 Hz, as ``slung
sim``); the physics steps at ``SimParams.dt_s`` (1 kHz) inside each tick; the mocap model
samples the truth at its capture instants (between two physics states) and delivers each frame
``latency`` later. No network, no wall clock.

:func:`run_scenario` returns a :class:`RunResult`: the JSON summary (``completed``, ``phases``,
``rms_err_m``, ``max_err_m``, ``max_swing_deg``, ``slack_events``, ``load_touchdowns_before_setdown``
(the load back on the floor after it first left it, before the end of its set-down), ``bhat_final_n``,
``min_tension_n``, ``failsafe``, ``autopilot`` (commands, answers, status texts) and more, see
:func:`summarize`) and, when asked, the per-control-step log arrays. ``completed`` needs the
mission's end (DONE, or the hover of a mission that does not land) without a failsafe *and*
within the flight's stated tracking bound (``bounds_violation`` None: the flight computer's
record, :mod:`app.core.tracking_bound`); ``thrust_scale`` and ``hover_thrust`` are the
hover-thrust check's (:mod:`app.core.hover_thrust`).

Speed: ``slung benchmark closedloop`` (:mod:`app.benchmarks.closedloop`) measures simulated
seconds per CPU and wall second of :func:`run_scenario`. The per-step record is one tuple
(:func:`_record`: the simulator's state vector, the estimate's floats, the command's values),
made into the log's arrays once at the end (:func:`_log_arrays`).
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from app.core.bare_flight import BARE_CONTROLLER
from app.core.flight_config import FORCE_ESTIMATE_GAINS, FlightConfig
from app.core.flight import Command, FlightComputer, make_flight_computer
from app.core.mission import Start
from slung_wire.mocap_types import MocapFrame
from app.core.params import G_M_S2, SystemParams, ThrustModelParams
from app.core.phases import TERMINAL, Action, Phase
from app.core.state_estimator import EstimatorConfig, estimate_floats
from app.core.thrust_model import from_hover_throttle
from app.core.loop import FlightLoop, ReceivedFrame, Recorder
from sim.physics.mocap_model import MocapModel, mocap_roles
from sim.px4.bench_vehicle import BenchVehicle
from sim.px4.params import ParamStore
from sim.scenarios.loader import MAX_FLIGHT_DURATION_S, MAX_SIM_DURATION_S, Initial, Scenario, ThrustModelKind
from sim.physics.simulator import InitialCondition, Simulator
from sim.physics.state import N_STATE, state_columns, state_vector
from sim.scenarios.sim_link import ACTION_COMMANDS, SimTimeLink, flight_mode_name


def check_flyable(scenario: Scenario) -> None:
    """ValueError when the flight code cannot fly ``scenario`` in simulated time. Every
    loadable scenario can be flown: a bare vehicle (``load.enabled = false``) by the
    vehicle-only flight computer (:mod:`app.core.bare_flight`), within the simulated-time limit
    :data:`sim.scenarios.loader.MAX_SIM_DURATION_S` (the runner keeps per-step records; a
    real-time flight may last up to :data:`sim.scenarios.loader.MAX_FLIGHT_DURATION_S`)."""
    if scenario.mission is None:
        raise ValueError(f"{scenario.name}: no mission to fly")
    track_s = scenario.mission.track_duration_s
    if track_s > MAX_SIM_DURATION_S:
        raise ValueError(f"{scenario.name}: the mission's tracking phase lasts {track_s:g} s, more than the longest "
                         f"run in simulated time ({MAX_SIM_DURATION_S:g} s: the runner keeps per-step records; "
                         f"fly it in real time, slung bench, up to {MAX_FLIGHT_DURATION_S:g} s)")
    check_sim_duration(scenario.duration_s, f"{scenario.name}: scenario.duration_s")


def check_sim_duration(duration_s: float | None, what: str = "duration_s") -> None:
    """ValueError naming ``what`` when a simulated run's time limit exceeds
    :data:`sim.scenarios.loader.MAX_SIM_DURATION_S`."""
    if duration_s is not None and duration_s > MAX_SIM_DURATION_S:
        raise ValueError(f"{what} = {duration_s:g} s is more than the longest run in simulated time "
                         f"({MAX_SIM_DURATION_S:g} s: the runner keeps per-step records)")


def flight_config_for(scenario: Scenario, controller: str = "slung") -> FlightConfig:
    """The flight code's configuration: its nominal model, not the plant's truth.

    Thrust model ``identified``: the motors' curve as measured on a thrust stand (the
    simulator's rotor curve, four rotors), without the disturbance b, which the estimator
    must find. ``hover_linear``: PX4's default linear curve through the hover throttle with
    the load hanging (measured with b present, so b is partly calibrated away). Either is
    multiplied by ``[flight] thrust_scale`` (1 unless a test gives the flight code a wrong curve).
    """
    fm = scenario.flight
    sysp = SystemParams(fm.vehicle_mass_kg, fm.load_mass_kg, fm.cable_length_m, G_M_S2)
    sp = scenario.sim
    if fm.thrust_model is ThrustModelKind.IDENTIFIED:
        tm = ThrustModelParams(thrust_max_n=4.0 * sp.rotors.thrust_max_n, curve_factor=sp.rotors.thrust_curve_fac)
    else:
        hover_n = sysp.hover_thrust_n if sp.load.enabled else fm.vehicle_mass_kg * G_M_S2
        tm = from_hover_throttle(sp.hover_thrust_norm(with_load=True), hover_n, 0.0)
    if fm.thrust_scale != 1.0:  # a wrong thrust curve on purpose ([flight] thrust_scale)
        tm = ThrustModelParams(thrust_max_n=tm.thrust_max_n * fm.thrust_scale, curve_factor=tm.curve_factor)
    est = EstimatorConfig(cable_length_m=fm.cable_length_m, load_mass_kg=fm.load_mass_kg,
                          vehicle_sigma_m=max(sp.mocap.pos_noise_m, 1e-4), load_sigma_m=max(sp.mocap.pos_noise_m, 1e-4),
                          vehicle_jerk_psd=fm.estimator_jerk_psd, load_jerk_psd=fm.estimator_jerk_psd,
                          model_jerk_psd=fm.estimator_model_jerk_psd,
                          vehicle_ride_through_s=fm.vehicle_ride_through_s, load_ride_through_s=fm.load_ride_through_s)
    return FlightConfig(system=sysp, gains=fm.gains, estimator_params=fm.estimator_params, limits=fm.limits,
                        thrust_model=tm, estimator=est, controller=controller,
                        drag_ff_vehicle_n_s_m=fm.vehicle_drag_n_s_m, drag_ff_load_n_s_m=fm.load_drag_n_s_m,
                        has_load=sp.load.enabled, identify_load=sp.load.enabled,
                        attitude_rate_lag_s=fm.attitude_rate_lag_s,
                        hover_thrust_tolerance_frac=fm.hover_thrust_tolerance_frac,
                        max_tracking_error_m=fm.max_tracking_error_m,
                        tracking_error_persist_s=fm.tracking_error_persist_s, watchdog=fm.watchdog,
                        identify_inner_loop=fm.identify_inner_loop,
                        identify_inner_loop_hanging=fm.identify_inner_loop_hanging,
                        drag_estimate=fm.estimate_drag, drag_estimate_max_n_s_m=fm.vehicle_drag_max_n_s_m,
                        path_adaptation_rate_1_s=fm.path_adaptation_rate_1_s,
                        **(FORCE_ESTIMATE_GAINS if fm.force_estimate else {}))


def initial_condition(scenario: Scenario) -> InitialCondition:
    p = scenario.sim
    d = p.load.cable_length_m
    if scenario.initial == Initial.HANGING and not p.load.enabled:  # a bare vehicle hovering where it is told
        return InitialCondition.hovering(p, pos_m=tuple(float(v) for v in scenario.vehicle_start_m))
    if scenario.initial == Initial.HANGING:
        ls = np.asarray(scenario.load_start_m, float)
        sw = math.radians(abs(scenario.initial_swing_deg))
        az = 0.0 if scenario.initial_swing_deg >= 0 else math.pi
        pos = ls + d * np.array([math.sin(sw) * math.cos(az), math.sin(sw) * math.sin(az), math.cos(sw)])
        return InitialCondition.hovering(p, pos_m=tuple(pos), swing_rad=sw, swing_azimuth_rad=az)
    vx, vy = scenario.vehicle_start_m
    lx, ly = scenario.load_start_m[0], scenario.load_start_m[1]
    return InitialCondition.landed(p, vehicle_xy_m=(vx, vy), load_offset_m=(lx - vx, ly - vy))


class EndReason(StrEnum):
    """Why a simulated run ended (the text is what the JSON ``end`` and the log say)."""

    TIME_LIMIT = "time limit"
    DONE = Phase.DONE.value  # the mission ended in a terminal phase: done ...
    REFUSED = Phase.REFUSED.value  # ... or refused
    HOVER_AFTER_MISSION = "hover after the mission"
    CRASH = "crash"


@dataclass
class RunResult:
    summary: dict
    log: dict = field(default_factory=dict)
    commands: list = field(default_factory=list)


def _bench_vehicle(scenario: Scenario, sim: Simulator, steps_per_tick: int) -> BenchVehicle:
    """The PX4-like vehicle of ``slung sim`` around ``sim``, with the parameters a lab sets:
    the hover thrust PX4's hover-thrust estimator converges to (as ``slung sim`` starts it).
    A hanging start is a vehicle armed and holding (AUTO.LOITER, with the lab's global origin
    set) with the load on its cable, as the operator leaves it when the app takes over."""
    sp = scenario.sim
    hover = min(max(round(sp.hover_thrust_norm(with_load=True), 3), 0.1), 0.8)
    vehicle = BenchVehicle(sim, ParamStore({"MPC_THR_HOVER": hover}), steps_per_tick=steps_per_tick)
    if scenario.initial == Initial.HANGING:
        # Held by PX4's Hold, which needs a global position: this lab has set a global origin
        # (SET_GPS_GLOBAL_ORIGIN); without one PX4 would refuse Hold (sim.px4.ekf2_fusion).
        vehicle.set_global_origin()
        vehicle.on_vision()
        res = vehicle.command(*ACTION_COMMANDS[Action.ARM][1:])
        if res.result != mavlink.MAV_RESULT_ACCEPTED:
            raise RuntimeError(f"hanging start: the bench vehicle refused to arm: {res.text}")
        vehicle.pop_status_texts()
        vehicle.refresh()  # the first tick's status shows the vehicle armed, as it is
    return vehicle


def run_scenario(scenario: Scenario, controller: str = "slung", seed: int = 0, *, duration_s: float | None = None,
                 record: bool = False, abort_at_s: float | None = None, keep_commands: bool = False,
                 flight_config: FlightConfig | None = None, recorder: Recorder | None = None,
                 mocap_glitch: Callable[[float, MocapFrame], MocapFrame | None] | None = None,
                 tick_inputs: list | None = None, pilot_at_s: float | None = None) -> RunResult:
    """Fly ``scenario`` to its end (DONE, REFUSED, the hover after a hanging mission, a crash,
    or the time limit) and summarise. ``record`` keeps per-step arrays in ``RunResult.log``;
    ``keep_commands`` keeps every :class:`Command`; ``abort_at_s`` simulates the operator's
    abort at that time; ``recorder`` (an :class:`app.core.loop.Recorder`, e.g. the flight
    log) gets what the flight loop and the link report, on the simulated clock in ns (a
    recorder writing from its own thread should wait when full, not drop: simulated time runs
    faster than the disk may, and has no deadline to keep). ``mocap_glitch(t_s, frame)``,
    called on every frame as it is delivered, returns the frame the flight code receives
    instead (None: the frame is lost): bad motion-capture data of the kind a lab produces (a
    restarted QTM, a swapped marker, a glitched timestamp). ``tick_inputs``, if given, receives
    every step's inputs ``(now_s, frames, status, abort)`` (to replay the flight code alone,
    e.g. to time it). ``pilot_at_s``: at that time a safety pilot switches the bench vehicle to
    Position mode (a takeover: the flight code must stop commanding)."""
    wall0 = time.perf_counter()
    sp = scenario.sim
    check_flyable(scenario)
    check_sim_duration(duration_s)
    sim = Simulator(sp, initial=initial_condition(scenario), seed=seed)
    mocap = MocapModel(sp.mocap, seed=seed, roles=mocap_roles(sp))
    cfg = flight_config or flight_config_for(scenario, controller)
    fc = make_flight_computer(scenario.mission, cfg)
    dt = sp.dt_s
    n_ctrl = max(1, int(round(1.0 / (scenario.control_rate_hz * dt))))
    tick_ns = int(round(n_ctrl * dt * 1e9))
    tick_s = n_ctrl * dt
    vehicle = _bench_vehicle(scenario, sim, n_ctrl)
    link = SimTimeLink(vehicle, recorder)
    loop = FlightLoop(fc, link, recorder)
    limit = duration_s or scenario.duration_s or _default_duration(scenario)
    n_ticks = int(math.ceil(limit / tick_s - 1e-9))
    abort_ns = None if abort_at_s is None else int(round(abort_at_s * 1e9))
    rows: list[tuple] = []  # one tuple per control step (_record)
    cmds: list[Command] = []
    end_reason = EndReason.TIME_LIMIT
    stop_at = None
    crashed = _CrashWatch()
    for k in range(n_ticks):
        t_ns = k * tick_ns
        t = t_ns * 1e-9
        s = sim.state
        # the model samples the truth at its capture instants (between the last two physics
        # states) and hands over each frame once its latency has passed
        frames = [ReceivedFrame(f, int(round(avail_s * 1e9))) for avail_s, f in mocap.poll(s)]
        if mocap_glitch is not None:
            frames = [ReceivedFrame(g, r.recv_ns) for r in frames
                      if (g := mocap_glitch(r.recv_ns * 1e-9, r.frame)) is not None]
        link.forward_vision(frames)
        abort = abort_ns is not None and t_ns >= abort_ns
        if pilot_at_s is not None and t >= pilot_at_s:
            vehicle.command(mavlink.MAV_CMD_DO_SET_MODE, (1.0, 3.0, 0.0))  # POSCTL, as a pilot's switch
            pilot_at_s = None
        if tick_inputs is not None:
            tick_inputs.append((t, tuple(r.frame for r in frames), link.status(), abort))
        cmd = loop.tick(t_ns, frames, abort=abort, cause="grid")  # simulated time: a fixed grid
        if keep_commands:
            cmds.append(cmd)
        _record(rows, t, s, cmd, fc)
        if stop_at is None:
            if cmd.phase in TERMINAL:
                stop_at, end_reason = t + 0.5, EndReason(cmd.phase.value)
            elif cmd.phase == Phase.HOVER and not scenario.mission.land_after:
                stop_at, end_reason = t + 1.0, EndReason.HOVER_AFTER_MISSION
            elif crashed(sim.events):
                stop_at, end_reason = t, EndReason.CRASH
        if stop_at is not None and t >= stop_at - 1e-12:
            break
        vehicle.tick(tick_s)  # the commander flies what it was sent, then the physics
    if recorder is not None:
        recorder.event(int(round(sim.t_s * 1e9)), "run", f"simulation ended: {end_reason.value}")
    wall = time.perf_counter() - wall0
    log = _log_arrays(rows, fc.config.system.cable_length_m)
    summary = summarize(scenario, fc, sim, log, controller, seed, end_reason)
    summary["autopilot"] = _autopilot_summary(link, vehicle)
    summary["wall_time_s"] = wall
    summary["sim_time_s"] = sim.t_s
    summary["realtime_factor"] = sim.t_s / wall if wall > 0 else math.inf
    return RunResult(summary, log if record else {}, cmds)


def _autopilot_summary(link: SimTimeLink, vehicle: BenchVehicle) -> dict:
    """What the autopilot side did: commands and their answers, status texts, final state."""
    offboard = [c.t_ns * 1e-9 for c in link.commands if c.name == "offboard" and c.accepted]
    snap = vehicle.snapshot
    return {
        "offboard_at_s": offboard[0] if offboard else None,
        "commands": [{"t_s": c.t_ns * 1e-9, "command": c.name, "accepted": c.accepted, "text": c.text}
                     for c in link.commands[:100]],
        "status_texts": [{"t_s": t * 1e-9, "text": text} for t, _, text in link.status_texts[:100]],
        "armed": bool(snap.armed),
        "landed": snap.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND,
        "flight_mode": flight_mode_name(snap.custom_mode),
    }


def _default_duration(s: Scenario) -> float:
    return s.mission.track_duration_s + (90.0 if s.mission.start == Start.FLOOR else 30.0)


_ROW_KEYS = ("t", "phase", "load", "load_ref", "vehicle_ref", "vehicle", "vehicle_vel", "load_est", "load_vel", "load_vel_est",
             "vehicle_est", "n_est", "w_est", "tension", "bhat", "thrust_norm", "rate_sp", "rotor_sum", "ref_acc",
             "controller")
_NAN3 = np.full(3, np.nan)


class _CrashWatch:
    """``any(e.kind == "crash" for e in events)`` of the simulator's growing event list,
    looking only at the events added since the last call (asked every control step)."""

    def __init__(self):
        self._seen = 0
        self._crashed = False

    def __call__(self, events) -> bool:
        n = len(events)
        if n < self._seen:  # the list was emptied: look again at all of it
            self._seen, self._crashed = 0, False
        if n > self._seen:
            self._crashed = self._crashed or any(e.kind == "crash" for e in events[self._seen:])
            self._seen = n
        return self._crashed


def _record(rows: list, t, s, cmd: Command, fc: FlightComputer) -> None:
    """One control step's truth (the simulator's state vector) and flight-code values, as one
    tuple (the arrays and the derived truth: :func:`_log_arrays`)."""
    tel = cmd.telemetry
    # the estimate this step's command was computed from: the vehicle position measured
    # (0:3), the load position and velocity (9:15), the cable direction and rate (24:30)
    ef = estimate_floats(fc.last_estimate)
    rows.append((t, cmd.phase.value, state_vector(s), ef[0:3] + ef[9:15] + ef[24:30], tel.get("load_ref_m"),
                 tel.get("vehicle_ref_m"), tel.get("load_ref_acc_m_s2"), tel.get("b_hat_n", math.nan), cmd.thrust_norm,
                 cmd.rate_sp_frd_rad_s, tel.get("controller", "")))


def _log_arrays(rows: list, cable_length_m: float) -> dict:
    """The per-step arrays (keys :data:`_ROW_KEYS`), with the true cable direction ``n_true`` =
    (P - p)/|P - p| and cable rate ``w_true`` = n x (V - v)/d computed for all steps at once."""
    (t, phase, vectors, est, load_ref, vehicle_ref, ref_acc, bhat, thrust_norm, rate_sp, controller) = \
        zip(*rows, strict=True) if rows else ((),) * 11

    def vec(v) -> np.ndarray:
        return np.asarray(v, dtype=float)

    def opt3(v) -> np.ndarray:
        return vec([_NAN3 if x is None else x for x in v])

    # 15 floats a step (numpy's conversion of a list of tuples is slow: read them as one run)
    E = np.fromiter(itertools.chain.from_iterable(est), dtype=float, count=15 * len(rows)).reshape(len(rows), 15)
    S = state_columns(np.array(vectors) if rows else np.zeros((0, N_STATE)))  # the simulator's state vectors
    rotor = S["rotor_thrust_n"]
    log = {
        "t": vec(t), "phase": np.asarray(phase),
        "load": S["load_pos_m"], "load_ref": opt3(load_ref), "vehicle_ref": opt3(vehicle_ref),
        "vehicle": S["vehicle_pos_m"], "vehicle_vel": S["vehicle_vel_m_s"],
        "load_est": E[:, 3:6].copy(), "load_vel": S["load_vel_m_s"],
        "load_vel_est": E[:, 6:9].copy(), "vehicle_est": E[:, 0:3].copy(), "n_est": E[:, 9:12].copy(),
        "w_est": E[:, 12:15].copy(), "tension": S["cable_tension_n"], "bhat": vec(bhat),
        "thrust_norm": vec(thrust_norm), "rate_sp": vec(rate_sp),
        # float(np.sum(rotor_thrust_n)) per step: numpy sums 4 doubles in order
        "rotor_sum": ((rotor[:, 0] + rotor[:, 1]) + rotor[:, 2]) + rotor[:, 3],
        "ref_acc": opt3(ref_acc), "controller": np.asarray(controller),
    }
    assert tuple(log) == _ROW_KEYS
    if len(log["t"]) == 0:
        for k in ("load", "load_vel", "vehicle", "vehicle_vel"):
            log[k] = np.zeros((0, 3))
    rel = log["vehicle"] - log["load"]
    n_true = rel / np.maximum(np.linalg.norm(rel, axis=1, keepdims=True), 1e-9)
    log["n_true"] = n_true
    log["w_true"] = np.cross(n_true, log["vehicle_vel"] - log["load_vel"]) / cable_length_m
    return log


def _b_effective_n(scenario: Scenario, sim: Simulator, bare: bool, k: float) -> float:
    """What b_hat should converge to [N]: ``(M + m)_cfg g - k s ((M + m)_true g - b)``, k the
    factor flown on the thrust model, s ``[flight] thrust_scale`` (both 1: b plus the weight
    the nominal masses miss); the model taken as the rotors' curve times s."""
    k = k * scenario.flight.thrust_scale
    cfg = scenario.flight.vehicle_mass_kg + (0.0 if bare else scenario.flight.load_mass_kg)
    true = scenario.sim.vehicle.mass_kg + scenario.sim.load_mass_kg
    b = sim.thrust_disturbance_n()
    return float(G_M_S2 * cfg - k * (G_M_S2 * true - b))


def _events_between(events, t0, t1, kind):
    return sum(1 for e in events if e.kind == kind and e.body == "cable" and t0 <= e.t_s < t1)


def summarize(scenario: Scenario, fc: FlightComputer, sim: Simulator, log: dict, controller: str, seed: int,
              end_reason: EndReason) -> dict:
    """The JSON summary of one run (see the module docstring)."""
    tr = fc.machine.transitions
    phases = [{"phase": Phase.PREFLIGHT.value, "t_s": 0.0, "reason": "start"}] + [
        {"phase": x.to_phase.value, "t_s": x.time_s, "reason": x.reason} for x in tr]
    t = log["t"]
    ph = log["phase"]
    track = ph == Phase.TRACK.value
    t_track = t[track]
    rms_window = scenario.rms_window_s
    bare = not scenario.sim.load.enabled
    # the tracked point: the load, or the vehicle itself for a bare vehicle
    point, point_ref = (log["vehicle"], log["vehicle_ref"]) if bare else (log["load"], log["load_ref"])
    err = np.linalg.norm(point - point_ref, axis=1) if len(t) else np.zeros(0)
    if track.any() and bare:
        w = track.copy()
        if rms_window is not None:
            w &= t >= t_track[-1] - rms_window
        rms = float(np.sqrt(np.mean(err[w] ** 2)))
        max_err = float(np.max(err[track]))
        max_swing = min_tension = math.nan
    elif track.any():
        w = track.copy()
        if rms_window is not None:
            w &= t >= t_track[-1] - rms_window
        rms = float(np.sqrt(np.mean(err[w] ** 2)))
        max_err = float(np.max(err[track]))
        # swing: angle of the true cable from its equilibrium direction (g e3 + p*'')/|.|
        acc = log["ref_acc"][track]
        geq = acc + np.array([0.0, 0.0, G_M_S2])
        neq = geq / np.linalg.norm(geq, axis=1, keepdims=True)
        cosang = np.clip(np.sum(neq * log["n_true"][track], axis=1), -1.0, 1.0)
        max_swing = float(np.degrees(np.max(np.arccos(cosang))))
        min_tension = float(np.min(log["tension"][track]))
    else:
        rms = max_err = max_swing = min_tension = math.nan
    times = {x.to_phase: x.time_s for x in reversed(tr)}
    events = sim.events
    t_track0 = times.get(Phase.TRACK, math.inf)
    t_track1 = min([x.time_s for x in tr if x.from_phase == Phase.TRACK] + [sim.t_s])
    slack_track = _events_between(events, t_track0, t_track1, "slack")
    t_lift = times.get(Phase.SETTLE, math.inf) if scenario.mission.start == Start.FLOOR else math.inf
    t_set = min([x.time_s for x in tr if x.from_phase == Phase.SETDOWN] + [sim.t_s])
    slack_lift = _events_between(events, t_lift, t_set, "slack") if math.isfinite(t_lift) else None
    # the load back on the floor before its set-down (the simulator's own contact events): from
    # its first leaving the floor (a floor start) or from the start (hanging) to SETDOWN's end
    if bare:
        floor_contacts = None
    else:
        t_off = next((e.t_s for e in events if e.kind == "liftoff" and e.body == "load"), math.inf) \
            if scenario.mission.start == Start.FLOOR else 0.0
        floor_contacts = sum(1 for e in events if e.kind == "touchdown" and e.body == "load" and t_off <= e.t_s < t_set)
    final = fc.machine.phase
    # a flight that left its stated tracking bound is not completed, whatever its end
    violation = getattr(fc, "bounds_violation", None)
    if scenario.mission.land_after:
        completed = final == Phase.DONE and fc.machine.failsafe is None and violation is None
    else:
        completed = final == Phase.HOVER and fc.machine.failsafe is None and violation is None
    # estimator error against simulator truth while the load is in the air (cable taut)
    air = np.isin(ph, [p.value for p in (Phase.SETTLE, Phase.HANDOVER, Phase.TRACK, Phase.HOVER, Phase.SETDOWN)])
    est_stats = None
    if air.any() and bare:
        est_stats = {"vehicle_pos_rms_m": float(np.sqrt(np.mean(np.sum((log["vehicle_est"][air]
                                                                        - log["vehicle"][air]) ** 2, axis=1))))}
    elif air.any():
        ang = np.degrees(np.arccos(np.clip(np.sum(log["n_true"][air] * log["n_est"][air], axis=1), -1, 1)))
        est_stats = {
            "load_pos_rms_m": float(np.sqrt(np.mean(np.sum((log["load_est"][air] - log["load"][air]) ** 2, axis=1)))),
            "load_vel_rms_m_s": float(np.sqrt(np.mean(np.sum((log["load_vel_est"][air] - log["load_vel"][air]) ** 2, axis=1)))),
            "vehicle_pos_rms_m": float(np.sqrt(np.mean(np.sum((log["vehicle_est"][air] - log["vehicle"][air]) ** 2, axis=1)))),
            "cable_dir_rms_deg": float(np.sqrt(np.mean(ang ** 2))),
            "cable_rate_rms_rad_s": float(np.sqrt(np.mean(np.sum((log["w_est"][air] - log["w_true"][air]) ** 2, axis=1)))),
        }
    return {
        "scenario": scenario.name,
        "controller": BARE_CONTROLLER if bare else controller,
        "seed": seed,
        "completed": bool(completed),
        "end": end_reason.value,
        "final_phase": final.value,
        "phases": phases,
        "rms_err_m": rms,
        "rms_window_s": rms_window,
        "max_err_m": max_err,
        "max_swing_deg": max_swing,
        "slack_events": slack_track,
        "slack_events_liftoff_to_setdown": slack_lift,
        "load_touchdowns_before_setdown": floor_contacts,
        "bhat_final_n": float(fc.slung.b_hat_n) if controller == "slung" and not bare else None,
        # the vehicle drag the law flew at the end (the in-flight estimate, or the configured value)
        "drag_v_final_n_s_m": float(fc.drag_v_n_s_m) if hasattr(fc, "drag_v_n_s_m") else None,
        "drag_vz_final_n_s_m": float(fc.drag_vz_n_s_m) if hasattr(fc, "drag_vz_n_s_m") else None,
        # the adaptive feed-forward along the path at the end: (alpha [N s/m], beta [kg])
        "path_ff_final": list(fc.path_state) if hasattr(fc, "path_state") else None,
        "has_load": not bare,
        "ignored_load_samples": getattr(fc, "ignored_load_samples", 0),
        "b_true_n": float(sim.thrust_disturbance_n()),
        # what b_hat should converge to: b plus the weight the nominal masses miss, with the
        # thrust model flown scaled by the hover-thrust check's k (_b_effective_n)
        "b_effective_n": _b_effective_n(scenario, sim, bare, float(getattr(fc, "thrust_scale", 1.0))),
        "thrust_scale": float(getattr(fc, "thrust_scale", 1.0)),
        "hover_thrust": fc.hover_thrust_summary() if hasattr(fc, "hover_thrust_summary") else None,
        "bounds_violation": violation,
        # each health bound next to the flight code's measured figure (app.core.health); None: bare vehicle
        "bounds": fc.health.figures() if getattr(fc, "health", None) is not None else None,
        "tracking_error_max_m": float(getattr(fc, "tracking_error_max_m", math.nan)),
        "max_tracking_error_bound_m": float(fc.config.max_tracking_error_m),
        "min_tension_n": min_tension,
        # the law's length and time scales flown (fitted by preflight); None for the cascades
        "law_length_m": fc.gains.di_length_m if fc.law_scale is not None else None,
        "law_time_s": fc.gains.di_time_s if fc.law_scale is not None else None,
        "law_scale": None if fc.law_scale is None else {**fc.law_scale.as_dict(), "text": fc.law_scale.describe()},
        "failsafe": fc.machine.failsafe,
        "identification": fc.identification_summary(),
        "inner_loop": fc.inner_loop_summary() if hasattr(fc, "inner_loop_summary") else None,
        "preflight_failures": list(fc.preflight_failures),
        "crash": any(e.kind == "crash" for e in events),
        "estimator_counters": fc.estimator.stats.as_dict(),
        "estimator_events": [{"t_s": t_ev, "text": txt} for t_ev, txt in fc.estimator_events[:100]],
        "estimator": est_stats,
        "events": [{"t_s": e.t_s, "kind": e.kind, "body": e.body} for e in events[:200]],
    }
