"""Closed-loop runner: fly a scenario in simulated time through exactly the flight code path.

    mocap model (noise, latency, dropouts) -> FlightComputer.step (estimator -> phases ->
    controller -> attitude layer -> thrust model) -> Simulator.set_rate_setpoint -> the
    simulator's rate loop and hybrid physics

The flight computer runs at ``Scenario.control_rate_hz`` (250 Hz) on the simulated clock; the
physics steps at ``SimParams.dt_s`` (1 kHz); the mocap model samples the true state at every
capture instant and delivers each frame ``latency`` later. No network, no wall clock.
The autopilot's status comes from the simulator: ``armed``, ``landed`` (the vehicle standing
on its legs) and the attitude (PX4's attitude estimate is accurate to a fraction of a degree,
so the true attitude stands in for it). Actions: ARM / DISARM arm and disarm the simulator;
LAND (ask the autopilot to land) has no autopilot mode here, so the flight code's own
fallback setpoint is flown, as it would be flown until PX4 takes over.

:func:`run_scenario` returns a :class:`RunResult`: the JSON summary (``completed``, ``phases``,
``rms_err_m``, ``max_err_m``, ``max_swing_deg``, ``slack_events``, ``bhat_final_n``,
``min_tension_n``, ``failsafe`` and more, see :func:`summarize`) and, when asked, the
per-control-step log arrays.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from app.core.flight import Command, FlightComputer, FlightConfig, VehicleStatus
from app.core.mocap_types import MocapFrame
from app.core.params import SystemParams, ThrustModelParams
from app.core.phases import TERMINAL, Action, Phase
from app.core.state_estimator import EstimatorConfig
from app.core.thrust_model import from_hover_throttle
from sim.params import G_M_S2 as G
from sim.scenarios import Scenario
from sim.simulator import InitialCondition, Simulator


def flight_config_for(scenario: Scenario, controller: str = "slung") -> FlightConfig:
    """The flight code's configuration: its nominal model, not the plant's truth.

    Thrust model ``identified``: the motors' curve as measured on a thrust stand (the
    simulator's rotor curve, four rotors), without the disturbance b, which the estimator
    must find. ``hover_linear``: PX4's default linear curve through the hover throttle with
    the load hanging (measured with b present, so b is partly calibrated away).
    """
    fm = scenario.flight
    sysp = SystemParams(fm.vehicle_mass_kg, fm.load_mass_kg, fm.cable_length_m, G)
    sp = scenario.sim
    if fm.thrust_model == "identified":
        tm = ThrustModelParams(thrust_max_n=4.0 * sp.rotors.thrust_max_n, curve_factor=sp.rotors.thrust_curve_fac)
    else:
        tm = from_hover_throttle(sp.hover_thrust_norm(with_load=True), sysp.hover_thrust_n, 0.0)
    est = EstimatorConfig(cable_length_m=fm.cable_length_m, load_mass_kg=fm.load_mass_kg,
                          vehicle_sigma_m=max(sp.mocap.pos_noise_m, 1e-4), load_sigma_m=max(sp.mocap.pos_noise_m, 1e-4),
                          vehicle_jerk_psd=fm.estimator_jerk_psd, load_jerk_psd=fm.estimator_jerk_psd,
                          model_jerk_psd=fm.estimator_model_jerk_psd)
    return FlightConfig(system=sysp, thrust_model=tm, estimator=est, controller=controller,
                        drag_ff_vehicle_n_s_m=fm.vehicle_drag_n_s_m, drag_ff_load_n_s_m=fm.load_drag_n_s_m)


def initial_condition(scenario: Scenario) -> InitialCondition:
    p = scenario.sim
    d = p.load.cable_length_m
    if scenario.initial == "hanging":
        ls = np.asarray(scenario.load_start_m, float)
        sw = math.radians(abs(scenario.initial_swing_deg))
        az = 0.0 if scenario.initial_swing_deg >= 0 else math.pi
        pos = ls + d * np.array([math.sin(sw) * math.cos(az), math.sin(sw) * math.sin(az), math.cos(sw)])
        return InitialCondition.hovering(p, pos_m=tuple(pos), swing_rad=sw, swing_azimuth_rad=az)
    vx, vy = scenario.vehicle_start_m
    lx, ly = scenario.load_start_m[0], scenario.load_start_m[1]
    return InitialCondition.landed(p, vehicle_xy_m=(vx, vy), load_offset_m=(lx - vx, ly - vy))


class _ExactMocap:
    """Stand-in when sim.mocap_model is missing: exact frames at the capture rate, no latency."""

    def __init__(self, rate_hz: float):
        from app.core.mocap_types import BodySample, MocapFrame

        self._B, self._F = BodySample, MocapFrame
        self.period = 1.0 / rate_hz
        self.next_t = 0.0
        self.n = 0

    def poll(self, s):
        t_s = s.t_s
        out = []
        if t_s + 1e-12 >= self.next_t:
            self.n += 1
            self.next_t += self.period
            out.append((t_s, self._F(self.n, int(round(t_s * 1e6)), 0, (
                self._B("vehicle", tuple(map(float, s.vehicle_pos_m)), tuple(map(float, s.vehicle_quat_wxyz)), 0.5, True),
                self._B("load", tuple(map(float, s.load_pos_m)), (math.nan,) * 4, 0.5, True)))))
        return out


def _mocap(scenario: Scenario, seed: int):
    try:
        from sim.mocap_model import MocapModel
    except ImportError:
        return _ExactMocap(scenario.sim.mocap.rate_hz), False
    return MocapModel(scenario.sim.mocap, seed=seed), True


@dataclass
class RunResult:
    summary: dict
    log: dict = field(default_factory=dict)
    commands: list = field(default_factory=list)


def run_scenario(scenario: Scenario, controller: str = "slung", seed: int = 0, *, duration_s: float | None = None,
                 record: bool = False, abort_at_s: float | None = None, keep_commands: bool = False,
                 flight_config: FlightConfig | None = None,
                 mocap_glitch: Callable[[float, MocapFrame], MocapFrame | None] | None = None,
                 tick_inputs: list | None = None) -> RunResult:
    """Fly ``scenario`` to its end (DONE, REFUSED, the hover after a hanging mission, a crash,
    or the time limit) and summarise. ``record`` keeps per-step arrays in ``RunResult.log``;
    ``keep_commands`` keeps every :class:`Command`; ``abort_at_s`` simulates the operator's
    abort at that time. ``mocap_glitch(t_s, frame)``, called on every frame as it is
    delivered, returns the frame the flight code receives instead (None: the frame is lost):
    bad motion-capture data of the kind a lab produces (a restarted QTM, a swapped marker, a
    glitched timestamp). ``tick_inputs``, if given, receives every step's inputs
    ``(now_s, frames, status, abort)`` (to replay the flight code alone, e.g. to time it)."""
    wall0 = time.perf_counter()
    sp = scenario.sim
    sim = Simulator(sp, initial=initial_condition(scenario), seed=seed)
    mocap, real_mocap = _mocap(scenario, seed)
    cfg = flight_config or flight_config_for(scenario, controller)
    fc = FlightComputer(scenario.mission, cfg)
    dt = sp.dt_s
    n_ctrl = max(1, int(round(1.0 / (scenario.control_rate_hz * dt))))
    n_cap = max(1, int(round(1.0 / (sp.mocap.rate_hz * dt))))
    limit = duration_s or scenario.duration_s or _default_duration(scenario)
    n_total = int(math.ceil(limit / dt))
    pending: list = []
    rows: dict[str, list] = {k: [] for k in ("t", "phase", "load", "load_ref", "vehicle", "load_est", "load_vel",
                                             "load_vel_est", "vehicle_est", "n_true", "n_est", "w_true", "w_est",
                                             "tension", "bhat", "thrust_norm", "rate_sp", "rotor_sum", "ref_acc", "controller")}
    cmds: list[Command] = []
    end_reason = "time limit"
    k = 0
    stop_at = None
    last_cmd: Command | None = None
    while k < n_total:
        if k % n_cap == 0 or k % n_ctrl == 0:
            # the model samples the truth at capture instants and releases each frame once its
            # latency has passed
            got = [f for _, f in mocap.poll(sim.state)]
            if mocap_glitch is not None:
                got = [g for g in (mocap_glitch(sim.t_s, f) for f in got) if g is not None]
            pending.extend(got)
        if k % n_ctrl == 0:
            s = sim.state
            t = sim.t_s
            status = VehicleStatus(armed=sim.armed, landed=bool(s.vehicle_on_ground),
                                   attitude_quat_wxyz=tuple(map(float, s.vehicle_quat_wxyz)))
            abort = abort_at_s is not None and t >= abort_at_s
            if tick_inputs is not None:
                tick_inputs.append((t, tuple(pending), status, abort))
            cmd = fc.step(t, pending, status, abort=abort)
            pending = []
            last_cmd = cmd
            if cmd.action == Action.ARM:
                sim.set_armed(True)
            elif cmd.action == Action.DISARM:
                sim.set_armed(False)
            sim.set_rate_setpoint(cmd.rate_sp_frd_rad_s, cmd.thrust_norm if sim.armed else 0.0)
            if keep_commands:
                cmds.append(cmd)
            _record(rows, t, s, cmd, fc)
            if stop_at is None:
                if cmd.phase in TERMINAL:
                    stop_at, end_reason = t + 0.5, cmd.phase.value
                elif cmd.phase == Phase.HOVER and not scenario.mission.land_after:
                    stop_at, end_reason = t + 1.0, "hover after the mission"
                elif any(e.kind == "crash" for e in sim.events):
                    stop_at, end_reason = t, "crash"
            if stop_at is not None and t >= stop_at:
                break
        # advance to the next capture or control instant
        nxt = min(n_cap - k % n_cap, n_ctrl - k % n_ctrl, n_total - k)
        sim.step(nxt)
        k += nxt
    wall = time.perf_counter() - wall0
    log = {k2: np.asarray(v) for k2, v in rows.items()}
    summary = summarize(scenario, fc, sim, log, controller, seed, end_reason)
    summary["mocap_model"] = "sim.mocap_model" if real_mocap else "exact (sim.mocap_model missing)"
    summary["wall_time_s"] = wall
    summary["sim_time_s"] = sim.t_s
    summary["realtime_factor"] = sim.t_s / wall if wall > 0 else math.inf
    return RunResult(summary, log if record else {}, cmds)


def _default_duration(s: Scenario) -> float:
    return s.mission.track_duration_s + (90.0 if s.mission.start == "floor" else 30.0)


def _record(rows, t, s, cmd: Command, fc: FlightComputer) -> None:
    tel = cmd.telemetry
    est = fc.last_estimate  # the estimate this step's command was computed from
    rel = np.asarray(s.vehicle_pos_m) - np.asarray(s.load_pos_m)
    n_true = rel / max(np.linalg.norm(rel), 1e-9)
    dv = np.asarray(s.vehicle_vel_m_s) - np.asarray(s.load_vel_m_s)
    w_true = np.cross(n_true, dv) / fc.config.system.cable_length_m
    ref = tel.get("load_ref_m")
    rows["t"].append(t)
    rows["phase"].append(cmd.phase.value)
    rows["load"].append(np.asarray(s.load_pos_m))
    rows["load_vel"].append(np.asarray(s.load_vel_m_s))
    rows["vehicle"].append(np.asarray(s.vehicle_pos_m))
    rows["load_ref"].append(np.full(3, np.nan) if ref is None else np.asarray(ref))
    rows["ref_acc"].append(np.full(3, np.nan) if tel.get("load_ref_acc_m_s2") is None else tel["load_ref_acc_m_s2"])
    rows["load_est"].append(est.load_pos_m)
    rows["load_vel_est"].append(est.load_vel_m_s)
    rows["vehicle_est"].append(est.vehicle_pos_meas_m)
    rows["n_true"].append(n_true)
    rows["n_est"].append(est.cable_dir)
    rows["w_true"].append(w_true)
    rows["w_est"].append(est.cable_rate_rad_s)
    rows["tension"].append(float(s.cable_tension_n))
    rows["bhat"].append(float(tel.get("b_hat_n", math.nan)))
    rows["thrust_norm"].append(cmd.thrust_norm)
    rows["rate_sp"].append(np.asarray(cmd.rate_sp_frd_rad_s, float))
    rows["rotor_sum"].append(float(np.sum(s.rotor_thrust_n)))
    rows["controller"].append(tel.get("controller", ""))


def _events_between(events, t0, t1, kind):
    return sum(1 for e in events if e.kind == kind and e.body == "cable" and t0 <= e.t_s < t1)


def summarize(scenario: Scenario, fc: FlightComputer, sim: Simulator, log: dict, controller: str, seed: int,
              end_reason: str) -> dict:
    """The JSON summary of one run (see the module docstring)."""
    tr = fc.machine.transitions
    phases = [{"phase": Phase.PREFLIGHT.value, "t_s": 0.0, "reason": "start"}] + [
        {"phase": x.to_phase.value, "t_s": x.time_s, "reason": x.reason} for x in tr]
    t = log["t"]
    ph = log["phase"]
    track = ph == Phase.TRACK.value
    t_track = t[track]
    rms_window = scenario.rms_window_s
    err = np.linalg.norm(log["load"] - log["load_ref"], axis=1) if len(t) else np.zeros(0)
    if track.any():
        w = track.copy()
        if rms_window is not None:
            w &= t >= t_track[-1] - rms_window
        rms = float(np.sqrt(np.mean(err[w] ** 2)))
        max_err = float(np.max(err[track]))
        # swing: angle of the true cable from its equilibrium direction (g e3 + p*'')/|.|
        acc = log["ref_acc"][track]
        geq = acc + np.array([0.0, 0.0, G])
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
    t_lift = times.get(Phase.SETTLE, math.inf) if scenario.mission.start == "floor" else math.inf
    t_set = min([x.time_s for x in tr if x.from_phase == Phase.SETDOWN] + [sim.t_s])
    slack_lift = _events_between(events, t_lift, t_set, "slack") if math.isfinite(t_lift) else None
    final = fc.machine.phase
    if scenario.mission.land_after:
        completed = final == Phase.DONE and fc.machine.failsafe is None
    else:
        completed = final == Phase.HOVER and fc.machine.failsafe is None
    # estimator error against simulator truth while the load is in the air (cable taut)
    air = np.isin(ph, [p.value for p in (Phase.SETTLE, Phase.HANDOVER, Phase.TRACK, Phase.HOVER, Phase.SETDOWN)])
    est_stats = None
    if air.any():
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
        "controller": controller,
        "seed": seed,
        "completed": bool(completed),
        "end": end_reason,
        "final_phase": final.value,
        "phases": phases,
        "rms_err_m": rms,
        "rms_window_s": rms_window,
        "max_err_m": max_err,
        "max_swing_deg": max_swing,
        "slack_events": slack_track,
        "slack_events_liftoff_to_setdown": slack_lift,
        "bhat_final_n": float(fc.slung.b_hat_n) if controller == "slung" else None,
        "b_true_n": float(sim.thrust_disturbance_n()),
        # what b_hat should converge to: b plus the weight the nominal masses miss
        "b_effective_n": float(sim.thrust_disturbance_n() + G * (
            scenario.flight.vehicle_mass_kg + scenario.flight.load_mass_kg
            - scenario.sim.vehicle.mass_kg - scenario.sim.load.mass_kg)),
        "min_tension_n": min_tension,
        "failsafe": fc.machine.failsafe,
        "preflight_failures": list(fc.preflight_failures),
        "crash": any(e.kind == "crash" for e in events),
        "estimator_counters": fc.estimator.stats.as_dict(),
        "estimator_events": [{"t_s": t_ev, "text": txt} for t_ev, txt in fc.estimator_events[:100]],
        "estimator": est_stats,
        "events": [{"t_s": e.t_s, "kind": e.kind, "body": e.body} for e in events[:200]],
    }
