"""The flight computer of a bare vehicle (no load: ``FlightConfig.has_load = False``).

Same interface as :class:`app.core.flight.FlightComputer` (``step(now_s, frames, status,
abort) -> Command``, ``machine.phase / transitions / failsafe``, ``preflight_failures``,
``estimator``, ``last_estimate``, ``estimator_events``, ``identification_summary()``), so the
real-time app, the simulated-time runner, replay and the benchmarks fly it unchanged; make one
with :func:`app.core.flight.make_flight_computer`.

There is no load: the slung-load law, the disturbance estimator b_hat, the load identification
and the cable-slack / tension / load-lost failsafes do not apply. The vehicle is the tracked
point and flies the vehicle-only PX4-like cascade of the baseline
(:data:`app.core.vehicle_control.PX4_BASELINE_GAINS`, hover force ``M (a_sp + g e3)``).

Phases (start ``"floor"``)::

    PREFLIGHT -> TAKEOFF -> TRACK -> (HOVER) -> LAND -> DONE

* PREFLIGHT: the vehicle tracked and converged, the mission feasible; after
  ``preflight_ok_s`` ARM, armed -> TAKEOFF; failures for ``preflight_timeout_s`` -> REFUSED.
  A ``"hanging"`` start (the vehicle armed and hovering) goes straight to TRACK.
* TAKEOFF: straight up to the height of the reference's first point, then over to it. Done
  when that leg has ended *and* the hover-thrust check is decided (below).
* TRACK: the mission's reference, blended in from where the vehicle is (``blend_in_s``).
  At its end LAND if the mission lands, otherwise HOVER (hold the last reference point).
* LAND: down at the profile's land speed; below ``land_handoff_height_m`` the autopilot lands
  (action LAND); landed -> DONE (DISARM).

Hover-thrust check (:mod:`app.core.hover_thrust`, ``FlightConfig.hover_thrust_check``): from
the first samples 8 cm above where the vehicle stood, the ratio k of the force the vehicle makes
to the configured thrust model's is measured (``M (a_z + g) + c_V V_z = k F(u) cos(tilt)``).
Once it has converged (samples over 1 s, std(k) <= 1 %) it is compared with the model: beyond
``hover_thrust_tolerance_frac`` (0.4) -> FAILSAFE_LAND with both figures in the reason; not converged
``hover_thrust_timeout_s`` after the take-off leg's end -> FAILSAFE_LAND; within it the model
flown is the configured one scaled by k (``thrust_scale``), and k keeps being measured
(forgetting time constant ``hover_thrust_tracking_tau_s``, the battery sags) and flown, the
cascade's vertical integral shifted at each change so the thrust sent does not step. Before
the decision the running estimate is flown as soon as it is usable (0.2 s of samples, std
<= 5 %), so a gross error does not make the climb overshoot; a refused flight lands on it. A
hovering start is checked the same way during TRACK.

Drag feed-forward: ``FlightConfig.drag_ff_vehicle_n_s_m`` (``[flight] vehicle_drag_n_s_m``)
adds ``c_V (V + tau a_ref)`` to the cascade's force (V the vehicle's estimated velocity, a_ref
the reference's acceleration, world), as the slung-load command adds ``c_V V`` (:mod:`app.core.flight`):
the cascade then sees the drag-free plant. ``tau = 1 / k_R + attitude_rate_lag_s`` (0.19 s) is
how much later the force commanded now is produced (the cascade's attitude layer has no
thrust-direction feed-forward), so the drag cancelled is that of the velocity then: on a
circle the drag force turns with the velocity, and without the lead its lag pushed the vehicle
outwards (0.5 m circle in 12 s, SIH's 1 N s/m: 37 mm rms with c_V V, 20 mm with the lead, 127 mm
without the term).

Tracking bound (:mod:`app.core.tracking_bound`): the vehicle's error during TRACK above
``FlightConfig.max_tracking_error_m`` for ``tracking_error_persist_s`` is a bounds violation
(:attr:`BareFlightComputer.bounds_violation`); the flight is then not completed.

Failsafes (every air phase): operator abort -> FAILSAFE_LAND; vehicle pose lost -> FAILSAFE_LAND
with action LAND; numerical failure -> FAILSAFE_LAND with action LAND; geofence breach ->
FAILSAFE_LAND; setpoint out of limits (tilt or thrust) for ``setpoint_persist_s`` -> HOLD;
``hold_timeout_s`` in HOLD -> FAILSAFE_LAND. A load body that appears in the mocap frames is
ignored and counted (``ignored_load_samples``; one event on the first).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from app.core.attitude import attitude_setpoint
from app.core.feasibility import check_feasibility
from app.core.flight import PREFLIGHT_DT_S, Command, StepFront, VehicleStatus
from app.core.flight_config import FlightConfig
from app.core.flight_planning import PhasePlanner
from app.core.hover_thrust import HoverThrustEstimator, HoverThrustParams
from app.core.mission import BlendRef, MissionSpec, ShiftedRef, Start, rest_to_rest
from slung_wire.mocap_types import ROLE_LOAD, MocapFrame
from app.core.params import SystemParams
from app.core.phases import Act, Action, Ph, Phase, PhaseParams, Transition
from app.core.reference import HoldReference, Reference, WaypointReference
from app.core.reference_grid import sample_grid
from app.core.state_estimator import EstF, StateEstimate, estimate_floats
from app.core.tracking_bound import TrackingBound
from app.core.validation import all_finite
from app.core.vehicle_control import (PX4_BASELINE_GAINS, PX4_TILTMAX_AIR_RAD, VehiclePositionController,
                                      integral_within_limit, takeoff_spool_limit_m_s2, takeoff_spool_up)

# the slots of the estimate floats (EstF) read every tick, as plain ints
_E_PV, _E_VV, _E_AV = int(EstF.VEHICLE_POS_MEAS_M), int(EstF.VEHICLE_VEL_MEAS_M_S), int(EstF.VEHICLE_ACC_M_S2)

E3 = np.array([0.0, 0.0, 1.0])
#: the controller a bare vehicle flies, whatever FlightConfig.controller says: the vehicle-only
#: PX4 cascade of this module (the slung-load law and the shaper need a load)
BARE_CONTROLLER = "bare-cascade"

_AIR = frozenset({Phase.TAKEOFF, Phase.TRACK, Phase.HOVER, Phase.LAND, Phase.HOLD, Phase.FAILSAFE_LAND})


def bare_system(config: FlightConfig) -> SystemParams:
    """The system of a bare vehicle for the checks that take one: the vehicle alone (a
    vanishing load mass, which no check of the vehicle alone reads)."""
    return replace(config.system, load_mass_kg=1e-9)


def bare_preflight_checks(mission: MissionSpec, config: FlightConfig, dt_s: float = PREFLIGHT_DT_S) -> list[str]:
    """Reasons a bare-vehicle mission must not start: the reference outside the geofence or
    within 0.1 m of the floor (every ``2.5 dt_s`` [s]: 0.05 s at the default step), or
    infeasible for the vehicle alone (thrust and tilt along the reference every ``dt_s``, mass M)."""
    reasons: list[str] = []
    gf = mission.geofence
    T = mission.track_duration_s
    n = max(2, int(math.ceil(T / (2.5 * dt_s))) + 1)
    ts = np.linspace(0.0, T, n)
    pos = sample_grid(mission.reference, ts).pos
    lo, hi = np.asarray(gf.min_m, dtype=float), np.asarray(gf.max_m, dtype=float)
    outside = ~np.all((pos >= lo) & (pos <= hi), axis=1)
    low = pos[:, 2] < mission.floor_z_m + 0.1
    bad = np.flatnonzero(outside | low)
    if bad.size:
        k = int(bad[0])
        t, p = float(ts[k]), pos[k]
        if outside[k]:
            reasons.append(f"reference at t = {t:.2f} s, {np.round(p, 3).tolist()}, outside the geofence "
                           f"{gf.min_m}..{gf.max_m}")
        else:
            reasons.append(f"reference at t = {t:.2f} s is {float(p[2]) - mission.floor_z_m:.3f} m above the floor "
                           f"(at least 0.1 m)")
    rep = check_feasibility(mission.reference, bare_system(config), config.limits, t_end_s=T, dt_s=dt_s)
    return reasons + [f"reference infeasible: {f.message}" for f in rep.failures]


class _BareMachine:
    """The phase record of a bare flight: ``phase``, ``transitions``, ``failsafe``."""

    def __init__(self, start: str):
        self.phase = Phase.PREFLIGHT
        self.transitions: list[Transition] = []
        self.failsafe: str | None = None
        self.start = start


class BareFlightComputer(StepFront):
    """See the module docstring. One instance flies one mission."""

    def __init__(self, mission: MissionSpec, config: FlightConfig):
        self.mission = mission
        self.config = self.configured = c = config
        s = c.system
        self._init_front(c)
        self.pp = PhaseParams(floor_z_m=mission.floor_z_m, start=mission.start, land_after=mission.land_after)
        self.machine = _BareMachine(mission.start)
        self.preflight_failures = tuple(bare_preflight_checks(mission, c))
        self.law_scale = None
        self.gains = c.gains
        self.identification = None
        self.slung = None
        self.vehicle = VehiclePositionController(
            s.vehicle_mass_kg, 0.0, PX4_BASELINE_GAINS,
            tilt_max_rad=min(PX4_TILTMAX_AIR_RAD, c.limits.tilt_max_rad, math.radians(mission.max_tilt_deg)),
            thrust_min_n=c.limits.thrust_min_n, thrust_max_n=c.limits.thrust_max_n)
        self.planner = PhasePlanner(mission)
        self.ref: Reference | None = None
        self.segment_end_s = math.inf
        #: load samples seen in the mocap frames and ignored (no load is configured)
        self.ignored_load_samples = 0
        self._phase_t0 = 0.0
        self._ok_since: float | None = None
        self._preflight_t0: float | None = None
        self._fail_since: float | None = None
        self._limit_since: float | None = None
        self._pending: list = []
        #: the hover-thrust measurement (None: the check is off)
        self.hover = HoverThrustEstimator(
            s.vehicle_mass_kg, s.gravity_m_s2, c.thrust_model, c.drag_ff_vehicle_n_s_m,
            HoverThrustParams(tracking_tau_s=c.hover_thrust_tracking_tau_s)) if c.hover_thrust_check else None
        #: the factor flown on the configured thrust model (1 until the check has passed)
        self.thrust_scale = 1.0
        #: the check's outcome for the operator (None: not decided)
        self.hover_thrust_result: str | None = None
        #: how far the take-off may wind the vertical integral on the floor [m/s^2] (with the
        #: check: far enough for the heaviest vehicle it accepts; None: the cascade's limit)
        self._spool_limit_m_s2 = None if self.hover is None else \
            takeoff_spool_limit_m_s2(self.vehicle.g, c.hover_thrust_tolerance_frac)
        self._hover_decided = False
        self._hover_refusal: str | None = None
        self._hover_deadline_s = math.inf
        self._takeoff_ground_z_m = math.nan  # TAKEOFF: the height it left the floor from, NaN once off it [m]
        self._hover_warned = False
        self._u_sent = 0.0  # the normalized thrust sent last step (in force now)
        self._last_fz_n = s.vehicle_mass_kg * s.gravity_m_s2
        self.tracking_bound = TrackingBound(c.max_tracking_error_m, c.tracking_error_persist_s)
        #: how much later the force commanded now is produced [s]: the attitude layer's time
        #: constant (1 / k_R, no thrust-direction feed-forward in the cascade) and the rate loop's lag
        self._drag_lead_s = 1.0 / c.attitude_gains.k_roll_pitch_1_s + c.attitude_rate_lag_s

    # ------------------------------------------------------------------------------------
    def hover_thrust_summary(self) -> dict:
        """The hover-thrust check: ``checked`` (decided), ``text``, ``thrust_scale`` (flown)
        and the measurement's figures (:meth:`HoverThrustEstimator.hover_figures`)."""
        if self.hover is None:
            return {"checked": False, "thrust_scale_flown": self.thrust_scale, "text": "hover thrust not checked (off)"}
        text = self.hover_thrust_result or ("hover thrust not measured yet" if self.hover.accepted == 0 else
                                            "hover thrust not decided: " + self.hover.describe())
        return {**self.hover.hover_figures(), "checked": self._hover_decided, "refusal": self._hover_refusal,
                "thrust_scale_flown": self.thrust_scale, "text": text}

    def identification_summary(self) -> dict:
        h = self.hover_thrust_summary()
        return {"identified": False, "text": "no load: nothing to identify; " + h["text"], "hover_thrust": h}

    def _drop_load(self, f: MocapFrame) -> MocapFrame:
        if not any(b.role == ROLE_LOAD for b in f.bodies):
            return f
        if any(b.role == ROLE_LOAD and b.tracked for b in f.bodies):
            if self.ignored_load_samples == 0:
                self._pending.append((f.capture_time_us * 1e-6, "a load body is tracked but no load is configured: "
                                                                 "ignored (counted in ignored_load_samples)"))
            self.ignored_load_samples += 1
        return replace(f, bodies=tuple(b for b in f.bodies if b.role != ROLE_LOAD))

    _frame_filter = _drop_load  # StepFront: the estimator sees no load body

    def _go(self, now_s: float, to: Phase, reason: str, est: StateEstimate, failsafe: bool = False) -> None:
        m = self.machine
        m.transitions.append(Transition(now_s, m.phase, to, reason))
        if failsafe and m.failsafe is None:
            m.failsafe = reason
        m.phase = to
        self._phase_t0 = now_s
        self._limit_since = None
        P = est.vehicle_pos_meas_m.copy()
        plan, prof = self.planner, self.mission.profile
        if to == Ph.TAKEOFF:
            p0 = np.asarray(self.mission.reference.sample(0.0).pos_m, float)
            up = np.array([P[0], P[1], p0[2]])
            leg = WaypointReference([P, up, p0], prof.takeoff_speed_m_s, prof.max_acc_m_s2) \
                if float(np.linalg.norm(up[:2] - p0[:2])) > 1e-3 else rest_to_rest(P, p0, prof.takeoff_speed_m_s,
                                                                                   prof.max_acc_m_s2)
            self.ref, self.segment_end_s = ShiftedRef(leg, now_s), now_s + leg.duration_s + 0.5
            self._hover_deadline_s = self.segment_end_s + self.config.hover_thrust_timeout_s
            self._takeoff_ground_z_m = float(P[2])  # until it has left the floor (takeoff_spool_up)
        elif to == Ph.TRACK:
            if not self._hover_decided and not math.isfinite(self._hover_deadline_s):  # a hovering start
                self._hover_deadline_s = now_s + self.config.hover_thrust_timeout_s
            t_m0 = now_s
            mref = ShiftedRef(self.mission.reference, t_m0)
            dist = float(np.linalg.norm(mref.sample(t_m0).pos_m - P))
            T = max(prof.blend_in_s, 2.5 * dist / prof.max_speed_m_s)
            self.ref = BlendRef(HoldReference(P), mref, t_m0, T)
            self.segment_end_s = t_m0 + self.mission.track_duration_s
        elif to == Ph.HOVER:
            self.ref, self.segment_end_s = plan.hover(now_s, self.ref), math.inf
        elif to in (Ph.LAND, Ph.FAILSAFE_LAND):
            d = plan.descent(now_s, P)
            self.ref, self.segment_end_s = d, math.inf
        elif to in (Ph.HOLD, Ph.PILOT):  # PILOT: a hold computed (and logged), never sent
            self.ref, self.segment_end_s = HoldReference(P), math.inf

    # ------------------------------------------------------------------------------------
    def step(self, now_s: float, frames: list[MocapFrame] | tuple = (), status: VehicleStatus | None = None,
             abort: bool = False) -> Command:
        status, est, dt, q, yaw = self._front(now_s, frames, status)
        airborne = status.armed and not status.landed
        self._hover_sample(now_s, est, airborne)
        action = self._transitions(now_s, est, status, abort, airborne)
        out = self._command(now_s, dt, est, q, yaw, airborne)
        if not out["numeric_ok"] and self.machine.phase in _AIR and self.machine.phase != Ph.FAILSAFE_LAND:
            self._go(now_s, Ph.FAILSAFE_LAND, f"numerical failure: {out.get('fault', 'non-finite setpoint')}",
                     est, failsafe=True)
            action = Act.LAND
        if not (all_finite(out["rate"]) and math.isfinite(out["thrust_norm"])):
            out = self._level(q, yaw, self.config.system.vehicle_mass_kg * self.config.system.gravity_m_s2, airborne)
        if self.machine.phase == Ph.FAILSAFE_LAND and not est.vehicle_ok:
            action = Act.LAND
        self._limits(now_s, out, est)
        self.commanded_rates.record(now_s, out["rate"])
        self._u_sent = float(out["thrust_norm"])
        F = out.get("force_n")
        if F is not None:
            self._last_fz_n = float(F[2])
        ref = out.get("ref")
        if self.machine.phase == Ph.TRACK and ref is not None and est.vehicle_ok:
            ef = estimate_floats(est)
            rp = ref.pos_m
            why = self.tracking_bound.update(now_s, math.sqrt((ef[_E_PV] - rp[0]) ** 2 + (ef[_E_PV + 1] - rp[1]) ** 2
                                                              + (ef[_E_PV + 2] - rp[2]) ** 2))
            if why is not None:
                self._pending.append((now_s, "warning: tracking bound left: " + why))
        events = list(self.estimator.drain_events()) if self.estimator.events else []
        if self._pending:
            events += self._pending
            self._pending = []
        if events:
            self.estimator_events.extend(events)
        m = self.machine
        reason = m.transitions[-1].reason if m.transitions else ""
        hv = self.hover
        tel = {
            "t_s": now_s, "phase": m.phase.value, "b_hat_n": math.nan,
            "load_pos_est_m": np.full(3, math.nan), "vehicle_pos_est_m": est.vehicle_pos_meas_m,
            "cable_dist_m": math.nan, "tension_est_n": math.nan,
            "load_ref_m": None, "load_ref_acc_m_s2": None,
            "vehicle_ref_m": None if ref is None else ref.pos_m,
            "thrust_n": out.get("thrust_n", 0.0), "tension_cmd_n": math.nan, "ux_norm_n": math.nan,
            "alpha": math.nan, "controller": out.get("source", "none"),
            "vehicle_integral_m_s": self.vehicle.integral, "force_integral_n": np.zeros(3),
            "estimator": self.estimator.stats.as_dict(), "estimator_events": tuple(events),
            "b_max_n": math.nan, "b_saturated": False, "cable_length_id_m": math.nan, "load_mass_id_kg": math.nan,
            "law_length_m": math.nan, "law_time_s": math.nan, "ignored_load_samples": self.ignored_load_samples,
            "thrust_scale": self.thrust_scale, "thrust_scale_est": math.nan if hv is None else hv.k,
            "thrust_scale_std": math.nan if hv is None else hv.std,
            "hover_thrust_n": math.nan if hv is None else hv.k * self.config.system.vehicle_mass_kg
            * self.config.system.gravity_m_s2,
            "bounds_violation": self.tracking_bound.violated,
        }
        return Command(np.asarray(out["rate"], float), float(out["thrust_norm"]), action, m.phase, reason, tel)

    # ------------------------------------------------------------------------------------
    def _transitions(self, now_s, est: StateEstimate, status: VehicleStatus, abort: bool, airborne: bool) -> Action:
        m, pp, mis = self.machine, self.pp, self.mission
        ph = m.phase
        if ph in (Ph.DONE, Ph.REFUSED):
            return Act.NONE
        if status.piloted is not None or ph == Ph.PILOT:
            # a takeover (app.core.phases): nothing checked, nothing asked, until the disarm
            if ph == Ph.PILOT:
                if not status.armed:
                    self._go(now_s, Ph.DONE, "disarmed while the pilot flew (the app did not command)", est)
            elif ph == Ph.PREFLIGHT and not status.armed:
                self._go(now_s, Ph.REFUSED, f"taken over before take-off: {status.piloted}", est, failsafe=True)
            else:
                self._go(now_s, Ph.PILOT, f"taken over: {status.piloted}", est, failsafe=True)
            return Act.NONE
        if ph == Ph.PREFLIGHT:
            fails = list(self.preflight_failures)
            if not est.vehicle_ok:
                fails.append("vehicle not tracked")
            if self._preflight_t0 is None:
                self._preflight_t0 = now_s
            if mis.start == Start.FLOOR and not status.armed and now_s - self._preflight_t0 >= pp.preflight_max_s:
                why = ("; ".join(fails) + " (on and off)") if fails else "the autopilot did not arm"
                self._go(now_s, Ph.REFUSED, f"not armed {pp.preflight_max_s:g} s after the pre-flight began: {why}", est)
                return Act.NONE
            if status.armed and airborne and mis.start == Start.HANGING and not fails:
                self._go(now_s, Ph.TRACK, "armed in the air: tracking (no load)", est)
                return Act.NONE
            if status.armed and mis.start == Start.FLOOR and not fails and self._ok_since is not None:
                self._go(now_s, Ph.TAKEOFF, "armed: taking off (no load)", est)
                return Act.NONE
            if fails:
                self._ok_since = None
                self._fail_since = now_s if self._fail_since is None else self._fail_since
                if now_s - self._fail_since >= pp.preflight_timeout_s:
                    if airborne:
                        self._go(now_s, Ph.FAILSAFE_LAND, "mission cannot start: " + "; ".join(fails), est,
                                 failsafe=True)
                        return Act.LAND if not est.vehicle_ok else Act.NONE
                    self._go(now_s, Ph.REFUSED, "preflight failed: " + "; ".join(fails), est)
                return Act.NONE
            self._fail_since = None
            self._ok_since = now_s if self._ok_since is None else self._ok_since
            if mis.start == Start.FLOOR and not status.armed and now_s - self._ok_since >= pp.preflight_ok_s:
                return Act.ARM
            return Act.NONE
        # air phases: failsafes first
        if abort and ph != Ph.FAILSAFE_LAND:
            self._go(now_s, Ph.FAILSAFE_LAND, abort if isinstance(abort, str) else "operator abort", est,
                     failsafe=True)
            return Act.NONE
        if not est.vehicle_ok:
            if ph != Ph.FAILSAFE_LAND:
                self._go(now_s, Ph.FAILSAFE_LAND, f"vehicle pose lost or stale (last sample {est.vehicle_age_s:.3f} s "
                                                     f"ago): autopilot lands", est, failsafe=True)
            return Act.LAND
        if ph != Ph.FAILSAFE_LAND and not mis.geofence.contains(est.vehicle_pos_meas_m):
            gf = mis.geofence
            self._go(now_s, Ph.FAILSAFE_LAND, f"geofence: vehicle at {np.round(est.vehicle_pos_meas_m, 3).tolist()} "
                                                 f"outside {gf.min_m}..{gf.max_m}", est, failsafe=True)
            return Act.NONE
        if ph not in (Ph.HOLD, Ph.FAILSAFE_LAND, Ph.LAND) and self._limit_since is not None \
                and now_s - self._limit_since >= pp.setpoint_persist_s:
            self._go(now_s, Ph.HOLD, "setpoint out of limits (tilt or thrust)", est, failsafe=True)
            return Act.NONE
        if ph == Ph.HOLD and now_s - self._phase_t0 >= pp.hold_timeout_s:
            self._go(now_s, Ph.FAILSAFE_LAND, f"hold timeout ({pp.hold_timeout_s:g} s)", est, failsafe=True)
            return Act.NONE
        if self.hover is not None and not self._hover_decided and ph in (Ph.TAKEOFF, Ph.TRACK, Ph.HOVER):
            refusal = self._hover_decide(now_s)
            if refusal is not None:
                self._go(now_s, Ph.FAILSAFE_LAND, f"hover-thrust check failed: {refusal}: land", est, failsafe=True)
                return Act.NONE
        if ph == Ph.TAKEOFF and now_s >= self.segment_end_s and (self.hover is None or self._hover_decided):
            self._go(now_s, Ph.TRACK, "take-off done" if self.hover is None else
                     f"take-off done ({self.hover_thrust_result})", est)
        elif ph == Ph.TRACK and now_s >= self.segment_end_s:
            if mis.land_after:
                self._go(now_s, Ph.LAND, "mission done: landing", est)
            else:
                self._go(now_s, Ph.HOVER, "mission done: hovering", est)
        if m.phase in (Ph.LAND, Ph.FAILSAFE_LAND):
            if status.armed and status.landed and now_s - self._phase_t0 > 0.5:
                self._go(now_s, Ph.DONE, "landed", est, failsafe=False)
                return Act.DISARM
            if not status.armed and now_s - self._phase_t0 > 0.5:
                self._go(now_s, Ph.DONE, "disarmed", est)
                return Act.NONE
            if float(est.vehicle_pos_meas_m[2]) - mis.floor_z_m < pp.land_handoff_height_m:
                return Act.LAND
        return Act.NONE

    # -- hover thrust ------------------------------------------------------------------------
    def _hover_sample(self, now_s: float, est: StateEstimate, airborne: bool) -> None:
        """Feed the hover-thrust estimator (module docstring); fly its value once checked."""
        hv, ph = self.hover, self.machine.phase
        if hv is None or not est.vehicle_ok:
            return
        ef = estimate_floats(est)
        if ph == Ph.PREFLIGHT:
            # standing on the floor (a floor start), or hovering: the floor is the ground
            hv.set_ground_height(ef[_E_PV + 2] if self.mission.start == Start.FLOOR and not airborne else self.mission.floor_z_m)
            if not airborne:
                return
        if ph not in (Ph.TAKEOFF, Ph.TRACK, Ph.HOVER, Ph.HOLD, Ph.PREFLIGHT):
            return
        if self._hover_decided and self._hover_refusal is not None:
            return
        if not hv.update(now_s, self._u_sent, est.vehicle_quat_wxyz, ef[_E_PV + 2], ef[_E_VV + 2], ef[_E_AV + 2], airborne):
            return
        if not self._hover_decided:
            if hv.usable:
                if abs(hv.k / self.thrust_scale - 1.0) > 0.005:
                    self._fly_scale(hv.k, bumpless=False)  # the climb's transient flown on the running estimate
                # the measured thrust flown: no integral past its limit (takeoff_spool_up)
                self.vehicle.integral = integral_within_limit(self.vehicle)
            return
        if abs(hv.k / self.thrust_scale - 1.0) > 0.002:
            self._fly_scale(hv.k, bumpless=True)
            tol = self.config.hover_thrust_tolerance_frac
            if not self._hover_warned and abs(hv.k - 1.0) > tol:
                self._hover_warned = True
                self._pending.append((now_s, f"warning: the hover thrust has drifted beyond the {100 * tol:.0f} % "
                                             f"tolerance in flight: {hv.describe()} (flying it)"))

    def _hover_decide(self, now_s: float) -> str | None:
        """Decide the check when it can be: None (within tolerance, or not yet) or why not."""
        hv, tol = self.hover, self.config.hover_thrust_tolerance_frac
        if hv is None:  # (called with a check to run)
            return None
        if hv.converged:
            self._hover_decided = True
            why = hv.check(tol)
            if why is not None:
                return self._hover_refuse(why)
            self._fly_scale(hv.k, bumpless=False)
            hv.start_tracking()
            self.hover_thrust_result = hv.describe() + f": within {100 * tol:.0f} %, flying it"
            self._pending.append((now_s, "hover thrust checked: " + self.hover_thrust_result))
            return None
        if now_s > self._hover_deadline_s:
            self._hover_decided = True
            return self._hover_refuse(hv.not_measured(self.config.hover_thrust_timeout_s, " of the take-off climb's end"
                                                      if self.mission.start == Start.FLOOR else " of the start of tracking",
                                                      self.config.hover_thrust_tolerance_frac))
        return None

    def _fly_scale(self, k: float, bumpless: bool) -> None:
        """Fly the configured thrust model scaled by k (clamped to [0.5, 2]). ``bumpless``: the
        vertical integral is shifted so that the thrust sent does not step (F_z scales by the
        ratio of the new and old factors: right once the integral has settled, as in the slow
        tracking); otherwise the new factor acts at once (the take-off's transient, before the
        integral has learned the error)."""
        c, s = self.configured, self.config.system
        k = min(max(k, 0.5), 2.0)
        r = k / self.thrust_scale
        ki_z = self.vehicle.g.ki_z
        if bumpless and ki_z > 0:
            integ = self.vehicle.integral.copy()
            integ[2] += (r - 1.0) * self._last_fz_n / (s.vehicle_mass_kg * ki_z)
            self.vehicle.integral = integ
        self.thrust_scale = k
        self.config = replace(self.config, thrust_model=replace(c.thrust_model, thrust_max_n=c.thrust_model.thrust_max_n * k))

    def _level(self, q, yaw, F_up_n: float, airborne: bool) -> dict:
        if not airborne:
            return {"numeric_ok": True, "rate": np.zeros(3), "thrust_norm": 0.0, "source": "idle", "thrust_n": 0.0}
        att = self._attitude(F_up_n * E3, q, yaw)
        return {"numeric_ok": True, "rate": att.rate_sp_frd_rad_s, "thrust_norm": att.thrust_norm,
                "source": "level-hold", "thrust_n": F_up_n}

    def _attitude(self, F: np.ndarray, q, yaw):
        U = float(np.linalg.norm(F))
        c = self.config
        return attitude_setpoint(U, F / U, yaw, q, c.attitude_gains, c.limits, c.thrust_model, np.zeros(3))

    def _command(self, now_s, dt, est: StateEstimate, q, yaw, airborne: bool) -> dict:
        ph = self.machine.phase
        s = self.config.system
        if ph in (Ph.PREFLIGHT, Ph.DONE, Ph.REFUSED) or self.ref is None or not est.vehicle_ok:
            if not airborne:
                return {"numeric_ok": True, "rate": np.zeros(3), "thrust_norm": 0.0, "source": "idle", "thrust_n": 0.0}
            if ph in (Ph.PREFLIGHT,) and est.vehicle_ok:
                self.ref = self.ref or HoldReference(est.vehicle_pos_meas_m.copy())
            else:
                # no pose (the autopilot is asked to land): level at 90 % of the hover thrust
                return self._level(q, yaw, (0.9 if not est.vehicle_ok else 1.0) * s.vehicle_mass_kg * s.gravity_m_s2,
                                   airborne)
        try:
            r = self.ref.sample(now_s)
            ef = estimate_floats(est)
            i0 = self.vehicle.integral
            vc = self.vehicle.step(dt, ef[_E_PV:_E_PV + 3], ef[_E_VV:_E_VV + 3], r.pos_m, r.vel_m_s, r.acc_m_s2,
                                   taut_fraction=0.0, acc_m_s2=ef[_E_AV:_E_AV + 3])
            if ph == Ph.TAKEOFF:
                self.vehicle.integral, self._takeoff_ground_z_m = takeoff_spool_up(
                    self.vehicle, i0, self._takeoff_ground_z_m, ef[_E_PV + 2], vc, dt, self._spool_limit_m_s2)
            F = vc.force_world_n
            cV = self.config.drag_ff_vehicle_n_s_m
            if cV > 0.0:  # the drag feed-forward c_V (V + tau a_ref) (module docstring)
                F = F + cV * (np.array(ef[_E_VV:_E_VV + 3]) + self._drag_lead_s * np.asarray(r.acc_m_s2))
            U = float(np.linalg.norm(F))
            att = self._attitude(F, q, yaw)
            return {"numeric_ok": True, "rate": att.rate_sp_frd_rad_s, "thrust_norm": att.thrust_norm,
                    "source": "cascade", "thrust_n": U, "ref": r, "saturated": vc.saturated, "force_n": F,
                    "tilt_rad": math.acos(max(-1.0, min(1.0, float(F[2]) / U))) if U > 0 else math.pi}
        except (ValueError, ArithmeticError) as exc:
            return {"numeric_ok": False, "fault": str(exc), "rate": np.full(3, math.nan), "thrust_norm": math.nan,
                    "source": "fault", "thrust_n": math.nan}

    def _limits(self, now_s: float, out: dict, est: StateEstimate) -> None:
        """Setpoint out of limits (tilt past the vehicle's, thrust outside its range)."""
        c = self.config
        tilt = out.get("tilt_rad", 0.0)
        U = out.get("thrust_n", 0.0)
        bad = self.machine.phase in _AIR and (tilt > c.limits.tilt_max_rad + 1e-9 or
                                              (math.isfinite(U) and U > c.limits.thrust_max_n + 1e-9))
        if bad:
            self._limit_since = now_s if self._limit_since is None else self._limit_since
        else:
            self._limit_since = None
