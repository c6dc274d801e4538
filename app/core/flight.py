"""The flight computer: ONE pure object that the real-time app and the simulated-time runner
both call, so the simulator flies exactly the flight code path.

    FlightComputer.step(now_s, frames, status, abort=False) -> Command

``frames`` are the mocap frames that arrived since the last step (any number, possibly none),
``status`` the autopilot's :class:`VehicleStatus`; the :class:`Command` holds the body-rate
(FRD) and normalized-thrust setpoints, an :class:`~app.core.phases.Action` for the autopilot
(arm / land / disarm), the phase, the reason of its last transition and a telemetry dict for
the logs. No clock is read here and nothing is sent: ``now_s`` is the caller's clock, on the
same time base as the mocap capture times (``EstimatorConfig.capture_clock_offset_s``).

Inside one step: mocap frames -> :class:`~app.core.state_estimator.StateEstimator`
(predicted to now) -> the command of the current phase (vehicle-only cascade
:mod:`app.core.vehicle_control`, or the slung-load :class:`~app.core.controller.FlightController`,
or a blend of both) -> :class:`~app.core.phases.PhaseMachine` (transitions, failsafes) -> on
a transition the new phase's motion is planned from the current state and its command
computed at once -> attitude layer (:func:`app.core.attitude.attitude_setpoint`) with the
thrust model.

Each job has its own module, composed here:

* :mod:`app.core.flight_config` - the tuning constants, the :class:`~app.core.flight_config.Controller`
  choice and :class:`~app.core.flight_config.FlightConfig`;
* :mod:`app.core.flight_planning` - the motion each phase flies, planned on entering it;
* :mod:`app.core.flight_blending` - which controller flies, and the blends that keep a switch
  (the hand-over, a failsafe HOLD, the hand-back) free of setpoint jumps;
* :mod:`app.core.flight_addons` - beyond the paper: drag feed-forward, the horizontal
  integral force (and the older reference-shift integral); swing damping is in the cascade;
* :mod:`app.core.flight_model_input` - the accelerations the sent command implies, given to
  the estimator;
* :mod:`app.core.hover_thrust` - the hover-thrust check on take-off (cable slack: the force
  the vehicle makes against the configured thrust model's; refused beyond
  ``FlightConfig.hover_thrust_tolerance_frac`` before the load is lifted, flown within it);
* :mod:`app.core.inner_loop_takeoff` - the inner-loop identification on take-off (cable slack:
  body-rate doublets, the rate loop's lag and delay fitted, the attitude gain, the law's time
  scale and the attitude prediction's lag fitted to it; no safe fit: the load is not lifted);
* :mod:`app.core.tracking_bound` - the stated tracking bound (``bounds_violation``);
* :mod:`app.core.health` - the health watchdog: swing, load error, oscillation (a trip is a
  failsafe HOLD, then land; every bound left is in ``bounds_violation``);
* here: the step itself, preflight (:func:`preflight_report`), the
  load identification on lift-off and the estimator-saturation check.

Baseline (``FlightConfig.controller = "baseline"``): in the slung-load phases the load-unaware
PX4 cascade (PX4's default gains and limits, its hover thrust learned with the load hanging:
force (M + m)(a_sp + g e3)) flies the vehicle at ``p*(t) + d e3`` (the load reference shifted
up by the cable) and ignores the swing: what a user would fly without this project.
Shaped (``"shaped"``): the same cascade on the ZV-shaped load reference (pendulum frequency
sqrt(g/d)) with the cable feed-forward ``p_s + d n*`` (:mod:`app.core.shaper`): what a careful
user could build without this project.

The slung-load law flies with the length and time scales preflight fitted to the mission
(:func:`preflight_report`, :mod:`app.core.envelope`): ``FlightComputer.law_scale``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from app.core.attitude import attitude_setpoint
from app.core.attitude_prediction import MAX_RATE_LAG_S, CommandedRates, attitude_to_fly
from app.core.controller import AddOut, ControllerFault, FlightController, ref_floats
from app.core.envelope import LawScale, fit_law_scale
from app.core.errors import ConfigurationError
from app.core.feasibility import check_feasibility
from app.core.frames import yaw_of_quat
from app.core.identification import IdentificationResult, LoadIdentifier
from app.core.flight_addons import drag_compensated, drag_reference_share, force_integral_step, integral_shifted
from app.core.flight_blending import (CascadeTarget, SwitchBlend, blend, hand_back_integral, handover_b_hat0,
                                      handover_b_hat_measured, integral_rebased, smoothstep)
from app.core.flight_model_input import model_input
from app.core.flight_planning import PhasePlanner
from app.core.hover_thrust import HoverThrustEstimator
from app.core.inner_loop_takeoff import InnerLoopTakeoff
from app.core.mission import MissionSpec, Start, check_mission_geometry
from slung_wire.mocap_types import MocapFrame
from app.core.flight_config import (FLIGHT_MODEL_JERK_PSD, Controller, FlightConfig, derived_b_max_n,
                                    force_estimator_params, drag_estimator_params,
                                    path_adaptation_params)
from app.core.drag_estimator import (drag_filter_init, drag_filter_step, drag_flown, vertical_extra_n,
                                     vertical_filter_init, vertical_filter_step)
from app.core.force_estimator import ForceEstimate
from app.core.path_adaptation import PATH_LEAD_PER_TAU, law_stiffness_n_m, path_adaptation_step, path_feedforward_n
from app.core.phases import AFTER_SLUNG_FAILSAFES, SLUNG_PHASES, Action, Ph, Phase, PhaseInputs, PhaseMachine, PhaseParams
from app.core.reference import HoldReference, RefF, RefSample, Reference
from app.core.shaper import pendulum_frequency_rad_s
from app.core.state_estimator import EstF, EstimatorConfig, StateEstimate, StateEstimator, estimate_floats
from app.core.thrust_model import thrust_force_n
from app.core.thrust_tracking import ThrustTracker
from app.core.thrust_model import thrust_norm as force_to_thrust_norm
from app.core.tracking_bound import TrackingBound
from app.core.health import HealthMonitor
from app.core.vehicle_control import (PX4_BASELINE_GAINS, PX4_TILTMAX_AIR_RAD, VehiclePositionController,
                                      integral_within_limit, takeoff_spool_limit_m_s2, takeoff_spool_up)
from app.core.validation import all_finite, floats3

# the slots of the estimate (EstF), reference (RefF) and add-on (AddOut) tuples read every
# tick, as plain ints (an enum member's lookup costs more)
_E_PV, _E_VV, _E_AV = int(EstF.VEHICLE_POS_MEAS_M), int(EstF.VEHICLE_VEL_MEAS_M_S), int(EstF.VEHICLE_ACC_M_S2)
_E_P, _E_V, _E_A = int(EstF.LOAD_POS_M), int(EstF.LOAD_VEL_M_S), int(EstF.LOAD_ACC_M_S2)
_E_PT, _E_N = int(EstF.VEHICLE_POS_M), int(EstF.CABLE_DIR)
_R_P, _R_V, _R_A = int(RefF.POS_M), int(RefF.VEL_M_S), int(RefF.ACC_M_S2)
_A_F, _A_ADDED, _A_F_NORM, _A_ATT_OK = int(AddOut.FORCE_N), int(AddOut.ADDED_N), int(AddOut.FORCE_NORM_N), int(AddOut.ATTITUDE_OK)
_A_RATE, _A_THRUST_NORM = int(AddOut.RATE_SP), int(AddOut.THRUST_NORM)
_A_FI, _A_INTEGRATED = int(AddOut.FORCE_INTEGRAL_N), int(AddOut.INTEGRATED)

E3 = np.array([0.0, 0.0, 1.0])
#: the phases in which the thrust model's k is tracked (the load hangs; not the hand-over's blend)
_K_TRACKED_PHASES = frozenset({Ph.TRACK, Ph.HOVER, Ph.SETDOWN})


@dataclass(frozen=True)
class VehicleStatus:
    """What the autopilot reports: armed, landed (PX4's land detector), and its attitude
    estimate ``(w, x, y, z)`` body FLU -> world (None: use the mocap attitude)."""

    armed: bool
    landed: bool
    attitude_quat_wxyz: tuple | None = None
    #: why the app no longer commands the vehicle (a takeover: the autopilot left OFFBOARD
    #: without being asked), None while it does
    piloted: str | None = None
    #: the autopilot's attitude telemetry (body FLU -> world) and when it was received [s,
    #: flight clock, less the link's nominal latency]: flown only through a mocap pose gap
    #: (:func:`app.core.attitude_prediction.attitude_to_fly`), the real-time link's PX4 attitude
    telemetry_quat_wxyz: tuple | None = None
    telemetry_t_s: float = math.nan


@dataclass(frozen=True, init=False)
class Command:
    """One step's output. ``rate_sp_frd_rad_s`` body FRD [rad/s], ``thrust_norm`` in [0, 1]."""

    rate_sp_frd_rad_s: np.ndarray
    thrust_norm: float
    action: Action
    phase: Phase
    reason: str
    telemetry: dict = field(default_factory=dict)

    def __init__(self, rate_sp_frd_rad_s, thrust_norm, action, phase, reason, telemetry=None):
        # the frozen dataclass's generated __init__ sets each field through object.__setattr__,
        # several times slower; one is made every control step
        d = self.__dict__
        d["rate_sp_frd_rad_s"], d["thrust_norm"], d["action"], d["phase"], d["reason"] = (
            rate_sp_frd_rad_s, thrust_norm, action, phase, reason)
        d["telemetry"] = {} if telemetry is None else telemetry


def _norm3(v) -> float:
    """|v| of a 3-vector (scalar arithmetic: numpy's overhead dominates on 3 elements)."""
    if type(v) is np.ndarray:
        v = v.tolist()
    x, y, z = float(v[0]), float(v[1]), float(v[2])
    return math.sqrt(x * x + y * y + z * z)


_ZERO3 = (0.0, 0.0, 0.0)
#: phases in which the force estimate d_hat is held (still removed, not updated): the hand-over
#: blend, and the set-down, where the load nears and meets the floor (the floor's force is not
#: the wind's; on the real-time bench, updated there, it ended two lift-off flights in HOLD)
_FORCE_HELD = frozenset((Ph.HANDOVER, Ph.SETDOWN))
#: SETTLE samples with the load hanging that give b_hat at the hand-over (fewer: the cascade's integral)
_HANDOVER_B_SAMPLES = 50
#: the phases commanded idle on the ground (zero thrust unless airborne)
_GROUND_PHASES = frozenset({Phase.PREFLIGHT, Phase.DONE, Phase.REFUSED})


def with_mission_limits(mission: MissionSpec, config: FlightConfig) -> FlightConfig:
    """``config`` with the mission's own limits applied: its ``max_tilt_deg`` bounds the tilt of
    every controller that flies it (the slung-load law's attitude layer and setpoint check, and
    the feasibility of its reference), not only the vehicle-only cascade."""
    tilt = min(config.limits.tilt_max_rad, math.radians(mission.max_tilt_deg))
    if tilt == config.limits.tilt_max_rad:
        return config
    return replace(config, limits=replace(config.limits, tilt_max_rad=tilt))


#: the time step [s] of the pre-flight's walk along the reference (finer on a waypoint plan's
#: short legs: :func:`app.core.reference.sample_times`)
PREFLIGHT_DT_S = 0.02


def preflight_report(mission: MissionSpec, config: FlightConfig,
                     dt_s: float = PREFLIGHT_DT_S) -> tuple[list[str], LawScale | None]:
    """(reasons the mission must not start, the law's scales) for ``config``: geometry,
    geofence and the feasibility check along the reference (the paper's Definition 1) every
    ``dt_s``; for the slung-load law the scales are fitted to the mission
    (:func:`app.core.envelope.fit_law_scale`, ``FlightConfig.law_scale_fit``) and the check
    includes the law's bound. The scales are None for the vehicle-only controllers."""
    if not config.has_load:
        from app.core.bare_flight import bare_preflight_checks
        return bare_preflight_checks(mission, config, dt_s), None
    config = with_mission_limits(mission, config)
    reasons = check_mission_geometry(mission, config.system.cable_length_m)
    if config.controller.is_cascade:
        rep = check_feasibility(mission.reference, config.system, config.limits,
                                t_end_s=mission.track_duration_s, dt_s=dt_s)
        return reasons + [f"reference infeasible: {f.message}" for f in rep.failures], None
    if config.law_scale_fit:
        fit = fit_law_scale(mission.reference, config.system, config.limits, config.gains,
                            t_end_s=mission.track_duration_s, dt_s=dt_s, margin=config.law_scale_margin)
    else:
        g = config.gains
        rep = check_feasibility(mission.reference, config.system, config.limits,
                                t_end_s=mission.track_duration_s, dt_s=dt_s, gains=g)
        fit = LawScale(rep.ok, g, g.di_length_m, g.di_time_s, g.u_bound_m_s2, float("nan"), 0.0, False,
                       tuple(f.message for f in rep.failures), rep)
    return reasons + [f"reference infeasible: {r}" for r in fit.reasons], fit


def preflight_checks(mission: MissionSpec, config: FlightConfig) -> list[str]:
    """Reasons the mission must not start (empty when it may): :func:`preflight_report`."""
    return preflight_report(mission, config)[0]


def make_flight_computer(mission: MissionSpec, config: FlightConfig | None = None):
    """The flight computer of ``config``: :class:`FlightComputer` with a load, the bare
    vehicle's :class:`app.core.bare_flight.BareFlightComputer` (same interface) without one
    (``FlightConfig.has_load = False``)."""
    if config is not None and not config.has_load:
        from app.core.bare_flight import BareFlightComputer
        return BareFlightComputer(mission, config)
    return FlightComputer(mission, config)


class StepFront:
    """What both flight computers (:class:`FlightComputer`, and the bare vehicle's
    :class:`app.core.bare_flight.BareFlightComputer`) do first in a step: the tick's mocap
    frames into the estimator, the estimate, the tick's dt, the attitude to fly and the
    heading held. A subclass may set ``_frame_filter`` (frame -> frame) for what reaches the
    estimator."""

    #: applied to each frame before the estimator (None: every frame as received)
    _frame_filter: Callable[[MocapFrame], MocapFrame] | None = None
    #: the tracked point's stated bound (made by each computer)
    tracking_bound: TrackingBound
    #: the hover-thrust check's outcome for the operator, and its refusal (None: not decided)
    hover_thrust_result: str | None
    _hover_refusal: str | None

    # the tracked point's stated bound (``self.tracking_bound``, made by each computer)
    @property
    def bounds_violation(self) -> str | None:
        """Why the flight left its stated bounds (None: it did not): the tracked point's (the
        load's, or a bare vehicle's) estimated error during TRACK above ``max_tracking_error_m``
        for ``tracking_error_persist_s``, and every health bound left
        (:attr:`app.core.health.HealthMonitor.violation`, a flight with a load)."""
        t = self.tracking_bound.text
        h = getattr(self, "health", None)
        hv = None if h is None else h.violation
        return t if hv is None else hv if t is None else f"{t}; {hv}"

    @property
    def tracking_error_max_m(self) -> float:
        """The largest estimated tracking error during TRACK [m] (NaN before TRACK)."""
        return self.tracking_bound.max_error_m

    def _hover_refuse(self, why: str) -> str:
        """Record the hover-thrust check's refusal ``why`` (the flight computer then lands)."""
        self._hover_refusal = why
        self.hover_thrust_result = "refused: " + why
        return why

    def _init_front(self, config: FlightConfig) -> None:
        s = config.system
        est_cfg = config.estimator or EstimatorConfig(cable_length_m=s.cable_length_m, load_mass_kg=s.load_mass_kg,
                                                      model_jerk_psd=FLIGHT_MODEL_JERK_PSD)
        self.estimator = StateEstimator(est_cfg)
        self.last_now_s: float | None = None
        #: the body rates sent, to predict the mocap attitude to the tick (attitude_prediction)
        self.commanded_rates = CommandedRates(rate_lag_s=config.attitude_rate_lag_s)
        self.yaw_sp_rad: float | None = None
        self.last_estimate: StateEstimate | None = None  # what the last step flew on (for logs)
        #: every estimator event of the flight, ``(time_s, text)`` (also in each step's telemetry)
        self.estimator_events: list = []

    def _front(self, now_s: float, frames, status: VehicleStatus | None):
        """``(status, estimate, dt_s, attitude quaternion to fly, yaw setpoint)`` of this tick."""
        status = status or VehicleStatus(armed=False, landed=True)
        estimator = self.estimator
        flt = self._frame_filter
        if flt is None:
            for f in frames:
                estimator.add_frame(f, now_s)
        else:
            for f in frames:
                estimator.add_frame(flt(f), now_s)
        est = self.last_estimate = estimator.estimate(now_s)
        dt = 0.0 if self.last_now_s is None else max(0.0, now_s - self.last_now_s)
        self.last_now_s = now_s
        # the autopilot's estimate, else the mocap attitude predicted over its age
        q = attitude_to_fly(self.commanded_rates, now_s, est.vehicle_quat_wxyz, est.vehicle_ok, est.vehicle_age_s,
                            status.attitude_quat_wxyz, status.telemetry_quat_wxyz, status.telemetry_t_s)
        if self.yaw_sp_rad is None and est.vehicle_ok:
            self.yaw_sp_rad = yaw_of_quat(q)  # hold the heading the vehicle starts with
        return status, est, dt, q, self.yaw_sp_rad or 0.0


class FlightComputer(StepFront):
    """See the module docstring. One instance flies one mission (with a load; a bare vehicle:
    :func:`make_flight_computer`)."""

    def __init__(self, mission: MissionSpec, config: FlightConfig | None = None):
        self.mission = mission
        self.config = c = with_mission_limits(mission, config or FlightConfig())
        if not c.has_load:
            raise ConfigurationError("FlightConfig.has_load is false (a bare vehicle): make the flight computer "
                                     "with app.core.flight.make_flight_computer")
        s = c.system
        self._init_front(c)
        prof = mission.profile
        self.machine = PhaseMachine(PhaseParams(
            cable_length_m=s.cable_length_m, load_weight_n=s.load_mass_kg * s.gravity_m_s2,
            total_weight_n=s.hover_thrust_n, floor_z_m=mission.floor_z_m, start=mission.start,
            land_after=mission.land_after, liftoff_height_m=prof.liftoff_height_m, settle_s=prof.settle_s,
            handover_blend_s=prof.handover_blend_s, slack_margin_m=prof.slack_margin_m,
            cable_tolerance_frac=c.cable_tolerance_frac, saturation_persist_s=c.saturation_persist_s,
            watchdog_hold_s=c.watchdog.hold_s))
        pre, self.law_scale = preflight_report(mission, c)
        #: the law's gains flown: the configured ones with the fitted length and time scales
        self.gains = self.law_scale.gains if self.law_scale is not None and self.law_scale.ok else c.gains
        #: the configuration as given (``config`` flies the identified values after the hand-over)
        self.configured = c
        self.config = c = replace(c, estimator_params=replace(c.estimator_params, b_max_n=derived_b_max_n(c)))
        self.slung = FlightController(s, self.gains, c.estimator_params, c.limits, c.thrust_model, c.attitude_gains)
        self.identifier = LoadIdentifier(s.cable_length_m, s.load_mass_kg, s.vehicle_mass_kg, s.gravity_m_s2,
                                         c.cable_tolerance_frac, c.load_mass_tolerance_frac)
        #: the identification flown from the hand-over on (None before, or when off)
        self.identification: IdentificationResult | None = None
        self._cable_length_id_m = math.nan  # identified length the phase machine uses [m]
        self._b_saturated = False
        self._b_sat_reported = False
        self._pending_events: list = []  # (time_s, text) made in _enter, reported with the step's events
        self.vehicle = VehiclePositionController(s.vehicle_mass_kg, s.load_mass_kg, c.vehicle_gains,
                                                 tilt_max_rad=min(c.limits.tilt_max_rad, math.radians(mission.max_tilt_deg)),
                                                 thrust_min_n=c.limits.thrust_min_n, thrust_max_n=c.limits.thrust_max_n)
        self.preflight_failures = tuple(pre)
        #: the load-unaware PX4 cascade of ``baseline`` and ``shaped`` in the slung-load phases
        #: (PX4 defaults, hover thrust learned with the load hanging)
        self.tracker = VehiclePositionController(
            s.vehicle_mass_kg, s.load_mass_kg, PX4_BASELINE_GAINS,
            tilt_max_rad=min(PX4_TILTMAX_AIR_RAD, c.limits.tilt_max_rad, math.radians(mission.max_tilt_deg)),
            thrust_min_n=c.limits.thrust_min_n, thrust_max_n=c.limits.thrust_max_n)
        #: the vehicle target of ``baseline`` / ``shaped`` in the slung-load phases
        self.cascade_target = CascadeTarget(c.controller, s.cable_length_m, s.gravity_m_s2)
        self.planner = PhasePlanner(mission)
        self.vehicle_ref: Reference | None = None  # reference of the vehicle position (vehicle-only phases)
        self.load_ref: Reference | None = None     # reference of the load position (slung-load phases)
        self.segment_end_s = math.inf
        self.track_start_s = math.nan
        self.switch = SwitchBlend(c.switch_blend_s)  # frozen-force blend of a controller switch
        self.load_int_m_s = np.zeros(3)  # integral of the horizontal load error [m s]
        self.load_force_int_n = np.zeros(3)  # horizontal integral force on the vehicle [N, world]
        #: the in-flight drag estimate (:mod:`app.core.drag_estimator`): its parameters and the
        #: vehicle drag coefficient the law flies [N s/m] (the configured one until it moves)
        self.drag_params = drag_estimator_params(c)
        self.drag_filter = drag_filter_init(float(c.drag_ff_vehicle_n_s_m), self.drag_params)
        #: the vertical drag filter ((c_z [N s/m], w_z [N]), covariance) and the vertical force the
        #: command's c_z adds to the drag feed-forward beyond c_hat V [N] (for the model input)
        self.vdrag_filter = vertical_filter_init(float(c.drag_ff_vehicle_n_s_m), self.drag_params)
        self.vdrag_ff_n = 0.0
        self.force_hat = ForceEstimate(force_estimator_params(c), observe=self.drag_params.enabled)  # d_hat, f_obs
        #: the adaptive feed-forward along the path (app.core.path_adaptation): its parameters,
        #: (alpha [N s/m], beta [kg]) and the force F_a it adds this step [N, world]
        self.path_params = path_adaptation_params(c)
        #: the reference velocity's share in the drag feed-forward (app.core.flight_addons.
        #: drag_reference_share), from the attitude loop's lag flown
        self._drag_ref_share = drag_reference_share(1.0 / c.attitude_gains.k_roll_pitch_1_s + c.attitude_rate_lag_s)
        self.path_state = (0.0, 0.0)
        self.path_ff_n = _ZERO3
        self._fs_aside_planned = False
        self.last_force_n: np.ndarray | None = None
        self._nonfinite_setpoint = False
        self._segment_target: tuple = (None, math.nan, None)  # (reference, end time, its end point)
        #: the hover-thrust measurement on take-off (None: off, or a hanging start: the load is
        #: on the cable from the start, so the vehicle's own thrust cannot be measured)
        self.hover = HoverThrustEstimator(s.vehicle_mass_kg, s.gravity_m_s2, c.thrust_model, c.drag_ff_vehicle_n_s_m) \
            if c.hover_thrust_check and mission.start == Start.FLOOR else None
        #: the factor flown on the configured thrust model (1 until the check has passed)
        self.thrust_scale = 1.0
        #: the check's outcome for the operator (None: not decided)
        self.hover_thrust_result: str | None = None
        self._hover_decided = False
        self._hover_refusal: str | None = None
        self._hover_deadline_s = math.inf
        self._inner_deadline_s = math.inf  # the take-off's inner-loop identification gives up after it
        #: the vehicle's height on entering TAKEOFF until it has left the floor, then NaN [m]
        self._takeoff_ground_z_m = math.nan
        self._u_sent = 0.0  # the normalized thrust sent last step (in force now)
        #: how far the take-off may wind the vertical integral on the floor [m/s^2]: with the
        #: hover-thrust check, far enough to lift the heaviest vehicle it accepts (None: the limit)
        self._spool_limit_m_s2 = takeoff_spool_limit_m_s2(self.vehicle.g, c.hover_thrust_tolerance_frac) \
            if self.hover is not None else None
        self.thrust_tracker = ThrustTracker()  # k tracked in the slung phases (the battery sags)
        self.tracking_bound = TrackingBound(c.max_tracking_error_m, c.tracking_error_persist_s)
        #: the health watchdog (app.core.health), fed in the slung-load phases
        self.health = HealthMonitor(c.watchdog)
        self._watchdog_acts = c.watchdog.enabled and (c.controller is Controller.SLUNG or c.watchdog.act_on_cascades)
        #: the inner-loop identification on take-off (None: off, or a hanging start, which keeps
        #: the configured attitude gain, law time scale and ``attitude_rate_lag_s``)
        self.inner = InnerLoopTakeoff(c.attitude_gains.k_roll_pitch_1_s, self.gains.di_time_s,
                                      k_om_1_s=self.gains.k_om, excursion_bound=mission.start == Start.FLOOR) \
            if c.identify_inner_loop and (mission.start == Start.FLOOR or c.identify_inner_loop_hanging) else None
        #: the phase the identification flies in: TAKEOFF (floor start), SETTLE (hanging start)
        self._inner_phase = Ph.TAKEOFF if mission.start == Start.FLOOR else Ph.SETTLE
        self._inner_refusal: str | None = None
        #: the identification's result acted on (flown or refused); it may be decided inside a
        #: step (an attitude beyond the excursion bound) and is acted on at the next one
        self._inner_handled = False

    # ------------------------------------------------------------------------------------
    def step(self, now_s: float, frames: list[MocapFrame] | tuple = (), status: VehicleStatus | None = None,
             abort: bool | str = False) -> Command:
        status, est, dt, q, yaw = self._front(now_s, frames, status)
        estimator = self.estimator
        airborne = status.armed and not status.landed
        ph = self.machine.phase
        if self.hover is not None and not self._hover_decided:
            self._hover_step(now_s, ph, est, airborne)
        if self.inner is not None and not self._inner_handled and ph == self._inner_phase:
            self._inner_step(now_s, est)
        if ph == Ph.FAILSAFE_LAND:
            self._failsafe_land_aside(now_s, est)
        # The old phase's command gives the phase machine its inputs (tension, |U_x|, limits);
        # on a transition the integrators (b_hat, the force integral, the vehicle integral)
        # are put back as they were before it, so that only the command sent (the new
        # phase's) advances them: each integrator steps exactly once per tick.
        saved = self._save_integrators()
        out = self._command_safe(ph, now_s, dt, est, q, yaw, airborne)
        if self._nonfinite_setpoint:  # the last tick's setpoint had to be replaced
            out["numeric_ok"] = False
        inputs = self._phase_inputs(now_s, status, est, out, abort)
        dec = self.machine.step(inputs)
        if dec.entered:
            self._restore_integrators(saved)
            self._enter(dec.phase, ph, now_s, est, airborne)
            out = self._command_safe(dec.phase, now_s, dt, est, q, yaw, airborne)
        rate, thrust_norm = out["rate"], out["thrust_norm"]
        self._nonfinite_setpoint = not (all_finite(rate) and math.isfinite(thrust_norm))
        if self._nonfinite_setpoint:
            # last line of defence: never send a non-finite setpoint (the phase machine
            # switches to a failsafe on the next step): level at the hold thrust
            rate, thrust_norm = self._fallback_setpoint(est, q, yaw, airborne)
            out["source"] = "fallback"
        elif self.inner is not None and dec.phase == self._inner_phase and self.inner.started and not self.inner.decided:
            rate = np.asarray(rate, float) + self.inner.excitation_frd(now_s)  # the identification's doublets
            self.inner.add(now_s, rate, now_s - est.vehicle_age_s, est.vehicle_quat_wxyz, est.vehicle_ok)
        self.commanded_rates.record(now_s, rate)
        self._u_sent = float(thrust_norm)
        self._set_model_input(status, est, q, float(thrust_norm))
        if dec.phase in _K_TRACKED_PHASES and self.config.controller is Controller.SLUNG:
            self._track_thrust(now_s)
        lref = out.get("load_ref")
        if dec.phase in SLUNG_PHASES and lref is not None and est.load_ok:
            ef, rp = estimate_floats(est), lref.pos_m
            err = math.sqrt((ef[_E_P] - rp[0]) ** 2 + (ef[_E_P + 1] - rp[1]) ** 2 + (ef[_E_P + 2] - rp[2]) ** 2)
            if dec.phase == Ph.TRACK:
                why = self.tracking_bound.update(now_s, err)
                if why is not None:
                    self._pending_events.append((now_s, "warning: tracking bound left: " + why))
            hm = self.health
            hm.update(now_s, ef[_E_N:_E_N + 3], lref.acc_m_s2, err, rate)
        else:
            self.health.swing_deg = self.health.load_error_rms_m = math.nan  # not watched this step
            if dec.phase in AFTER_SLUNG_FAILSAFES and self.health.samples and est.load_ok \
                    and self._taut_fraction(est) >= 0.5:  # (|P - p| within 2.5 cm of d, 1.5 cm up)
                # a failsafe after the slung-load phases, the load hanging: what it swings
                self.health.update_after(now_s, estimate_floats(est)[_E_N:_E_N + 3])
        events = estimator.drain_events() if estimator.events else ()
        extra = self._identify_step(dec.phase, now_s, est, q, float(thrust_norm), airborne)
        if extra:
            events = list(events) + extra
        if events:
            self.estimator_events.extend(events)
        tel = {
            "t_s": now_s, "phase": dec.phase.value, "b_hat_n": self.slung.b_hat_n,
            "load_pos_est_m": est.load_pos_m, "vehicle_pos_est_m": est.vehicle_pos_meas_m,
            "cable_dist_m": est.cable_dist_m, "tension_est_n": est.tension_est_n,
            "load_ref_m": None if out.get("load_ref") is None else out["load_ref"].pos_m,
            "load_ref_acc_m_s2": None if out.get("load_ref") is None else out["load_ref"].acc_m_s2,
            "thrust_n": out.get("thrust_n", 0.0), "tension_cmd_n": out.get("tension_cmd_n", math.nan),
            "ux_norm_n": out.get("ux_norm_n", math.nan), "alpha": out.get("alpha", math.nan),
            "controller": out.get("source", "none"),
            "vehicle_integral_m_s": self.vehicle.integral, "force_integral_n": self.load_force_int_n,
            "force_hat_n": self.force_hat.d_hat_n, "drag_v_n_s_m": self.drag_v_n_s_m,
            "drag_vz_n_s_m": self.drag_vz_n_s_m,
            "path_ff_alpha_n_s_m": self.path_state[0], "path_ff_beta_kg": self.path_state[1],
            "estimator": estimator.stats.as_dict(), "estimator_events": events,
            "b_max_n": self.slung.estimator_params.b_max_n, "b_saturated": self._b_saturated,
            "cable_length_id_m": self._cable_length_id_m,
            "load_mass_id_kg": self.identification.load_mass_kg if self.identification is not None else math.nan,
            "law_length_m": self.gains.di_length_m, "law_time_s": self.gains.di_time_s,
            "law_k_th_1_s": self.gains.k_th, "law_k_om_1_s": self.gains.k_om,
            "thrust_scale": self.thrust_scale, "thrust_scale_est": math.nan if self.hover is None else self.hover.k,
            "thrust_scale_std": math.nan if self.hover is None else self.hover.std,
            # the force the vehicle makes where the configured model gives its weight M g [N]
            "hover_thrust_n": math.nan if self.hover is None else self.hover.k * self.hover.M * self.hover.g,
            "bounds_violation": self.tracking_bound.violated,
            "swing_deg": self.health.swing_deg, "load_err_rms_m": self.health.load_error_rms_m,
            "health_bounds_left": bool(self.health.left),
            "health_events": tuple(self.health.drain_events()) if self.health.events else (),
            "attitude_k_rp_1_s": self.config.attitude_gains.k_roll_pitch_1_s,
            "rate_lag_s": self.commanded_rates.rate_lag_s,
            # how long each body has been predicted on the model through a mocap gap [s] (0: measured)
            "vehicle_predicted_s": estimator.predicted_s("vehicle", now_s),
            "load_predicted_s": estimator.predicted_s("load", now_s),
        }
        return Command(np.asarray(rate, float), float(thrust_norm), dec.action, dec.phase, dec.reason, tel)

    # -- hover thrust and the tracking bound -----------------------------------------------------
    def hover_thrust_summary(self) -> dict:
        """The hover-thrust check: ``checked`` (decided), ``text``, ``thrust_scale_flown`` and
        the measurement's figures (:meth:`HoverThrustEstimator.hover_figures`)."""
        if self.hover is None:
            why = "off" if not self.configured.hover_thrust_check else "hanging start: the load hangs on the cable"
            return {"checked": False, "thrust_scale_flown": self.thrust_scale, "text": f"hover thrust not checked ({why})"}
        text = self.hover_thrust_result or ("hover thrust not measured yet" if self.hover.accepted == 0 else
                                            "hover thrust not decided: " + self.hover.describe())
        return {**self.hover.hover_figures(), "checked": self._hover_decided, "refusal": self._hover_refusal,
                "thrust_scale_flown": self.thrust_scale, "text": text}

    def _hover_step(self, now_s: float, ph: Phase, est: StateEstimate, airborne: bool) -> None:
        """Before lift-off: feed the hover-thrust estimator with the cable slack (TAKEOFF) and
        decide the check once it can be (:mod:`app.core.hover_thrust`)."""
        hv = self.hover
        if hv is None or not est.vehicle_ok:  # (step() calls this with a check to run)
            return
        ef = estimate_floats(est)
        if ph == Ph.PREFLIGHT:
            if not airborne:
                hv.set_ground_height(ef[_E_PV + 2])
            return
        if ph != Ph.TAKEOFF:
            return
        # slack: the load tracked and on the floor, the cable shorter than the shortest the
        # tolerance allows less 1 cm (it carries nothing)
        d_min = self._cable_range_m()[0]
        slack = est.load_ok and math.isfinite(est.cable_dist_m) and est.cable_dist_m < d_min - 0.01 \
            and ef[_E_P + 2] < self.mission.floor_z_m + 0.03
        if slack and hv.update(now_s, self._u_sent, est.vehicle_quat_wxyz, ef[_E_PV + 2], ef[_E_VV + 2], ef[_E_AV + 2], airborne) \
                and hv.usable:
            if abs(hv.k / self.thrust_scale - 1.0) > 0.005:
                self._fly_scale(hv.k, final=False)  # the climb's transient flown on the running estimate
            # the measured thrust flown: no integral past its limit (takeoff_spool_up)
            self.vehicle.integral = integral_within_limit(self.vehicle)
        tol = self.configured.hover_thrust_tolerance_frac
        if hv.converged:
            self._hover_decided = True
            why = hv.check(tol)
            if why is not None:
                self._hover_refuse(why)
                return
            self._fly_scale(hv.k, final=True)
            # the inner loop's identification then has its own time from here: a vehicle the
            # model overrated sat on the floor while its integral wound up, and reaches the
            # take-off hover only once the measured thrust is flown
            self._inner_deadline_s = max(self._inner_deadline_s, now_s + self.configured.hover_thrust_timeout_s)
            self.hover_thrust_result = hv.describe() + f": within {100 * tol:.0f} %, flying it"
            self._pending_events.append((now_s, "hover thrust checked: " + self.hover_thrust_result))
        elif now_s > self._hover_deadline_s:
            self._hover_decided = True
            self._hover_refuse(hv.not_measured(self.configured.hover_thrust_timeout_s, " of the take-off climb's end",
                                               self.configured.hover_thrust_tolerance_frac))

    def _inner_step(self, now_s: float, est: StateEstimate) -> None:
        """TAKEOFF (a hanging start with ``identify_inner_loop_hanging``: SETTLE): start the
        inner-loop excitation at the climb's hover point (the hold), fit once it is over, and fly
        or refuse the result (:mod:`app.core.inner_loop_takeoff`)."""
        il = self.inner
        if il is None:  # (step() calls this with an identification to run)
            return
        if self._inner_phase == Ph.SETTLE:  # a hanging start: in its hold, the load hanging and tracked
            since = self.machine.since_s if self.machine.since_s is not None else now_s
            # 2.5 s in: the autopilot follows the setpoints only once the link's offboard switch
            # (a 1.2 s setpoint stream, then the mode change) is done
            ready = now_s >= since + 2.5 and est.vehicle_ok and est.load_ok
            late = now_s > since + self.configured.hover_thrust_timeout_s
        else:
            ready = now_s >= self.segment_end_s and est.vehicle_ok and self._segment_extra_ok(est, now_s)
            late = now_s > self._inner_deadline_s
        if not il.started:
            if ready:
                il.start(now_s)
                self._pending_events.append((now_s, f"inner loop: identifying (body-rate doublets +-{il.A:g} rad/s, "
                                                    f"{il.pulse_s:g} s pulses, roll then pitch, "
                                                    + ("cable slack)" if self._inner_phase == Ph.TAKEOFF
                                                       else "load hanging)")))
                return
            if late:
                il.give_up(f"not identified: the {'take-off hover' if self._inner_phase == Ph.TAKEOFF else 'hold'} "
                           f"was not reached within {self.configured.hover_thrust_timeout_s:g} s: not lifting the load")
            else:
                return
        elif not il.step(now_s):
            return
        res = il.result
        assert res is not None  # given up, or step() returned True: the result is made
        self._inner_handled = True
        slung = self.config.controller is Controller.SLUNG
        if res.refusal is not None:
            if slung:  # (a hanging start's load is already lifted: the law is not flown, it lands)
                self._inner_refusal = res.refusal if self._inner_phase == Ph.TAKEOFF else \
                    res.refusal.replace("not lifting the load", "not handing over to the law")
            self._pending_events.append((now_s, "warning: " + res.describe() if slung else res.describe()
                                         + " (not flown: the cascade flies PX4's attitude gain)"))
            return
        law = res.law
        assert law is not None  # no refusal: a law was fitted
        if slung:  # the attitude gain, the law's time scale and the prediction's lag measured
            # the integral force's gain slowed with the law: the loop's shape kept on the longer
            # time scale (F_I ~ K_I int e, the law's stiffness ~ 1/tau^2: K_I ~ 1/tau^3);
            # unscaled, its fixed 1.5 N/(m s) made the law on a soft, slow vehicle whirl at
            # 2.3 rad/s until the watchdog landed (campaign paper-circle run 52)
            fi = self.config.load_force_integral_n_m_s * min(1.0, (self.gains.di_time_s / law.time_s) ** 3)
            c = self.config = replace(self.config, attitude_gains=replace(self.config.attitude_gains,
                                                                            k_roll_pitch_1_s=law.k_rp_1_s),
                                      load_force_integral_n_m_s=fi)
            self.gains = replace(self.gains, di_time_s=law.time_s, k_th=self.gains.k_th * law.cable_scale,
                                 k_om=self.gains.k_om * law.cable_scale)
            self.slung = FlightController(c.system, self.gains, c.estimator_params, c.limits, c.thrust_model,
                                          c.attitude_gains, b_hat0_n=self.slung.b_hat_n)
            self.commanded_rates.rate_lag_s = min(max(law.rate_lag_s, 0.0), MAX_RATE_LAG_S)
            self._drag_ref_share = drag_reference_share(1.0 / law.k_rp_1_s + law.rate_lag_s)
        self._pending_events.append((now_s, res.describe() + (": flying it" if slung else
                                                              " (not flown: the cascade flies PX4's attitude gain)")))

    def inner_loop_summary(self) -> dict:
        """The inner-loop identification for the operator and the summaries: ``text``, ``flown``
        and the result's figures (:meth:`InnerLoopResult.as_dict`)."""
        c = self.config
        flown = {"attitude_k_rp_1_s": c.attitude_gains.k_roll_pitch_1_s, "law_time_s": self.gains.di_time_s,
                 "law_k_th_1_s": self.gains.k_th, "law_k_om_1_s": self.gains.k_om,
                 "rate_lag_s": self.commanded_rates.rate_lag_s, "drag_ff_reference_share": self._drag_ref_share,
                 "load_force_integral_n_m_s": c.load_force_integral_n_m_s}
        if self.inner is None:
            why = "off" if not self.configured.identify_inner_loop else \
                "hanging start: no take-off hover to excite it in ([flight] identify_inner_loop_hanging is off)"
            return {**flown, "identified": False, "text": f"inner loop not identified ({why}): flying the configured "
                    f"attitude gain {c.attitude_gains.k_roll_pitch_1_s:g} 1/s and attitude_rate_lag_s "
                    f"{c.attitude_rate_lag_s:g} s"}
        if self.inner.result is None:
            return {**flown, "identified": False, "text": "inner loop not identified yet"}
        return {**flown, **self.inner.result.as_dict(), "identified": True, "text": self.inner.result.describe()}

    def _track_thrust(self, now_s: float) -> None:
        """Move the slow part of b_hat into the thrust model's k (:mod:`app.core.thrust_tracking`),
        once the take-off check has measured k and passed: the value measured is tracked. A
        hanging start has no measured k, and its b_hat keeps the whole thrust error (the
        paper's estimate of b)."""
        tt = self.thrust_tracker
        if not tt.started:
            if self.hover is not None and self._hover_decided and self._hover_refusal is None:
                tt.start(now_s, self.thrust_scale)
            return
        sl = self.slung
        r = tt.update(now_s, sl.b_hat_n, sl.estimator_params.b_max_n, self.thrust_scale,
                      self.config.system.hover_thrust_n)
        if r is None:
            return
        delta, k = r
        sl.b_hat_n -= delta
        tm = replace(self.configured.thrust_model, thrust_max_n=self.configured.thrust_model.thrust_max_n * k)
        self.thrust_scale = k
        self.config = replace(self.config, thrust_model=tm)
        sl.set_thrust_model(tm)
        told = tt.tell(k)
        if told is not None:
            self._pending_events.append((now_s, told))

    def _fly_scale(self, k: float, final: bool) -> None:
        """Fly the configured thrust model scaled by k (clamped to [0.5, 2]): the attitude
        layer, the estimator's model input, the identification and, once ``final`` (the check
        passed), the slung-load law. The new factor acts at once, correcting the climb's
        transient; only what the vehicle cascade's integral has already learnt of the same error
        is taken out of it (a vehicle that sat on the floor while its integral wound up: flying
        k on top of that integral would count the error twice and jump, :func:`integral_rebased`);
        the identification's samples before lift-off restart (they were weighed with the old
        model)."""
        c, s = self.config, self.config.system
        k = min(max(k, 0.5), 2.0)
        lf = self.last_force_n
        if lf is not None and self.vehicle.g.ki_z > 0.0 and self.thrust_scale > 0.0:
            self.vehicle.integral = integral_rebased(self.vehicle.integral, float(lf[2]), self.thrust_scale, k,
                                                     s.vehicle_mass_kg, self.vehicle.g.ki_z)
        tm = replace(self.configured.thrust_model, thrust_max_n=self.configured.thrust_model.thrust_max_n * k)
        self.thrust_scale = k
        self.config = c = replace(c, thrust_model=tm)
        if final:
            self.slung = FlightController(s, self.gains, c.estimator_params, c.limits, tm, c.attitude_gains,
                                          b_hat0_n=self.slung.b_hat_n)
        self.identifier.clear_before()
        self.identifier.thrust_scale = k

    # ------------------------------------------------------------------------------------
    @property
    def drag_v_n_s_m(self) -> float:
        """The vehicle's linear drag coefficient the law flies [N s/m]: the in-flight estimate
        (:mod:`app.core.drag_estimator`), or the configured one with the estimate off."""
        return self._drag_flown(self.drag_filter)

    @property
    def drag_vz_n_s_m(self) -> float:
        """The same of the vertical component [N s/m]: the vertical filter's estimate."""
        return self._drag_flown(self.vdrag_filter)

    def _drag_flown(self, state: tuple) -> float:
        if self.drag_params.enabled:
            return drag_flown(state, self.drag_params)
        return float(self.config.drag_ff_vehicle_n_s_m)

    def _save_integrators(self) -> tuple:
        """Everything one command advances: b_hat and the law's r history, the vehicle
        cascade's integral and velocity memory, the load integrals, the switch blend, the
        vehicle reference made on demand and the last force."""
        sl, ve, tr = self.slung, self.vehicle, self.tracker
        return (sl.b_hat_n, sl._have_prev, sl._r_prev, sl._rdot, ve.integral, ve._prev_vel, self.load_int_m_s,
                self.load_force_int_n, self.switch.state, self.vehicle_ref, self.last_force_n,
                tr.integral, tr._prev_vel, self.force_hat.state, self.drag_filter, self.path_state, self.vdrag_filter)

    def _restore_integrators(self, saved: tuple) -> None:
        sl, ve, tr = self.slung, self.vehicle, self.tracker
        (sl.b_hat_n, sl._have_prev, sl._r_prev, sl._rdot, ve.integral, ve._prev_vel, self.load_int_m_s,
         self.load_force_int_n, switch_state, self.vehicle_ref, self.last_force_n,
         tr.integral, tr._prev_vel, self.force_hat.state, self.drag_filter, self.path_state, self.vdrag_filter) = saved
        self.switch.state = switch_state

    def _command_safe(self, ph, now_s, dt, est, q, yaw, airborne) -> dict:
        """:meth:`_command`, with any arithmetic or input error turned into a non-finite
        command (replaced by the level hold fallback, and a numerical-failure failsafe)."""
        try:
            return self._command(ph, now_s, dt, est, q, yaw, airborne)
        except (ValueError, ArithmeticError) as exc:
            self.path_ff_n, self.vdrag_ff_n = _ZERO3, 0.0  # the fallback flies neither
            return {"numeric_ok": False, "fault": str(exc), "rate": np.full(3, math.nan), "thrust_norm": math.nan,
                    "source": "fault", "thrust_n": math.nan}

    def _hold_force_n(self, est: StateEstimate) -> np.ndarray:
        """Level hold thrust [N, world]: the vehicle's weight plus the share of the load's
        the cable carries (all of it when the load is not tracked)."""
        s = self.config.system
        return (s.vehicle_mass_kg + self._taut_fraction(est) * s.load_mass_kg) * s.gravity_m_s2 * E3

    def _fallback_setpoint(self, est: StateEstimate, q, yaw: float, airborne: bool):
        """(rate [rad/s, FRD], thrust_norm) replacing a non-finite setpoint: level at the
        nominal hold thrust through the thrust model (0 only on the ground, disarmed or landed)."""
        if not airborne and self.machine.phase in (Ph.PREFLIGHT, Ph.DONE, Ph.REFUSED):
            return np.zeros(3), 0.0
        F = self._hold_force_n(est)
        U = float(F[2])
        u = force_to_thrust_norm(U, self.config.thrust_model)
        try:
            att = self._attitude(F, q, yaw, rdot=np.zeros(3))
            rate = att.rate_sp_frd_rad_s
            if all_finite(rate) and math.isfinite(att.thrust_norm):
                return np.asarray(rate, float), float(att.thrust_norm)
        except (ValueError, ZeroDivisionError, ArithmeticError):
            pass
        return np.zeros(3), u

    def _phase_inputs(self, now_s, status, est: StateEstimate, out, abort) -> PhaseInputs:
        gf = self.mission.geofence
        breach = None
        f = estimate_floats(est)
        P, p = f[_E_PV:_E_PV + 3], f[_E_P:_E_P + 3]
        if est.vehicle_ok and not gf.contains(P):
            breach = f"vehicle at {np.round(est.vehicle_pos_meas_m, 3).tolist()} outside {gf.min_m}..{gf.max_m}"
        elif est.load_ok and not gf.contains(p):
            breach = f"load at {np.round(est.load_pos_m, 3).tolist()} outside {gf.min_m}..{gf.max_m}"
        pre = self.preflight_failures
        if breach is not None and self.machine.phase == Ph.PREFLIGHT:
            pre = pre + (f"geofence: {breach}",)
        return PhaseInputs(
            now_s=now_s, armed=status.armed, landed=status.landed,
            vehicle_ok=est.vehicle_ok, vehicle_age_s=est.vehicle_age_s,
            load_ok=est.load_ok, load_age_s=est.load_age_s,
            vehicle_pos_m=P, load_pos_m=p,
            load_speed_m_s=math.sqrt(f[_E_V] * f[_E_V] + f[_E_V + 1] * f[_E_V + 1] + f[_E_V + 2] * f[_E_V + 2]) if est.load_ok else math.inf,
            cable_dist_m=est.cable_dist_m, preflight_failures=pre,
            segment_done=now_s >= self.segment_end_s and self._segment_extra_ok(est, now_s)
            and (self.machine.phase != Ph.TAKEOFF or self.hover is None or self._hover_decided)
            and (self.machine.phase != Ph.TAKEOFF or self.inner is None or self._inner_handled),
            tension_cmd_n=out.get("tension_cmd_n", math.nan), ux_norm_n=out.get("ux_norm_n", math.nan),
            numeric_ok=out.get("numeric_ok", True), setpoint_violation=out.get("violation"),
            abort=abort, geofence_breach=breach,
            cable_length_est_m=self._cable_length_id_m, handover_refusal=self._handover_refusal(),
            estimator_saturation=self._saturation_text(),
            hover_thrust_refusal=self._hover_refusal if self.machine.phase == Ph.TAKEOFF else None,
            piloted=status.piloted,
            health=self.health.trip if self._watchdog_acts else None,
            inner_loop_refusal=self._inner_refusal if self.machine.phase == Ph.TAKEOFF else None,
            handover_hold="inner loop being identified" if self.machine.phase == Ph.SETTLE and self.inner is not None
            and self._inner_phase == Ph.SETTLE and not self._inner_handled else None,
            load_measured=self.estimator.predicted_s("load", now_s) == 0.0,
        )

    # -- identification and estimator saturation ---------------------------------------------
    def identification_summary(self) -> dict:
        """For the operator and the summaries: ``text`` (one line), the identification's fields
        (:meth:`IdentificationResult.as_dict`; the result so far when the hand-over was refused
        or has not happened), ``flown`` (True once the law flies the identified values),
        ``b_max_n`` (the projection's prior bound now) and ``saturated`` (b_hat past it now)."""
        res = self.identification or self.identifier.result()
        hv = self.hover_thrust_summary()
        il = self.inner_loop_summary()
        out = {"flown": self.identification is not None, "b_max_n": self.slung.estimator_params.b_max_n,
               "saturated": self._b_saturated, "hover_thrust": hv, "inner_loop": il}
        if not self.config.identify_load:
            return {**out, "text": "identification off: flying the configured cable length and load mass; " + hv["text"]}
        if res is None:
            return {**out, "text": "cable and load not identified (the load never hung in SETTLE); " + hv["text"]}
        text = res.describe() if res.refusal is None else res.refusal
        return {**res.as_dict(), **out, "text": text + "; " + hv["text"]}

    def _handover_refusal(self) -> str | None:

        """Why the identification forbids the hand-over (only asked in SETTLE)."""
        if self.machine.phase == Ph.SETTLE and self._inner_phase == Ph.SETTLE and self._inner_refusal is not None:
            return self._inner_refusal  # a hanging start's inner loop: no safe fit
        if self.machine.phase != Ph.SETTLE or not self.config.identify_load:
            return None
        res = self.identifier.result()
        return None if res is None else res.refusal

    def _saturation_text(self) -> str | None:
        """Text when b_hat is past its prior bound b_max (slung-load phases, the slung law)."""
        sat = self.machine.phase in SLUNG_PHASES and self.config.controller is Controller.SLUNG \
            and abs(self.slung.b_hat_n) > self.slung.estimator_params.b_max_n
        self._b_saturated = sat
        if not sat:
            return None
        return (f"b_hat = {self.slung.b_hat_n:+.3f} N past b_max = {self.slung.estimator_params.b_max_n:.3f} N "
                "(thrust disturbance or mass error beyond the stated uncertainty)")

    def _identify_step(self, ph: Phase, now_s: float, est: StateEstimate, q, thrust_norm: float,
                       airborne: bool) -> list:
        """Feed the identifier (TAKEOFF / LIFTOFF: before lift-off, SETTLE: load hanging) with
        the vertical force sent [N] and the accelerations; the events of this step."""
        ev = self._pending_events
        self._pending_events = []
        if self._b_saturated != self._b_sat_reported:
            self._b_sat_reported = self._b_saturated
            ev.append((now_s, "warning: estimator saturated: " + (self._saturation_text() or "") if self._b_saturated
                       else f"estimator back within its bound: b_hat = {self.slung.b_hat_n:+.3f} N"
                       if self.machine.phase in SLUNG_PHASES else
                       f"estimator saturation no longer checked: the slung-load law is off ({self.machine.phase.value})"))
        if not (self.config.identify_load and airborne and est.vehicle_ok and est.load_ok and math.isfinite(thrust_norm)):
            return ev
        if ph not in (Ph.TAKEOFF, Ph.LIFTOFF, Ph.SETTLE):
            return ev
        q = q.tolist() if type(q) is np.ndarray else q
        x, y = float(q[1]), float(q[2])
        Fz = thrust_force_n(thrust_norm, self.config.thrust_model) * (1.0 - 2.0 * (x * x + y * y))
        floor = self.mission.floor_z_m
        ef = estimate_floats(est)
        lz = ef[_E_P + 2] - floor  # the load's height above the floor [m]
        if ph == Ph.SETTLE:
            if lz > 0.03:
                self.identifier.add_after(est.cable_dist_m, Fz, ef[_E_AV + 2], ef[_E_A + 2], now_s)  # vertical accelerations
                self._cable_length_id_m = self.identifier.cable_length_estimate_m()
                if math.isfinite(self._cable_length_id_m):  # a load predicted over a gap stays on it
                    self.estimator.cable_hold_m = self._cable_length_id_m
        else:
            self.identifier.add_before(now_s, ef[_E_PV + 2], lz < 0.01, est.cable_dist_m, Fz, ef[_E_AV + 2])
        return ev

    def _apply_identification(self, now_s: float) -> None:
        """At the hand-over: fly the identified cable length and load mass (law, estimator,
        phase thresholds, the vehicle cascade's feed-forward with its integral shifted so its
        force does not step)."""
        if not self.config.identify_load:
            return
        res = self.identifier.result()
        if res is None:
            self._pending_events.append((now_s, "warning: cable and load not identified (no samples with the load "
                                                "hanging): flying the configured values"))
            return
        c, s = self.config, self.config.system
        sysp = replace(s, load_mass_kg=res.load_mass_kg, cable_length_m=res.cable_length_m)
        ep = replace(c.estimator_params, b_max_n=derived_b_max_n(self.configured, res.load_mass_kg,
                                                                 measured=res.mass_source == "thrust",
                                                                 vehicle_weighed=self.hover_thrust_result is not None))
        self.config = c = replace(c, system=sysp, estimator_params=ep)
        self.slung = FlightController(sysp, self.gains, ep, c.limits, c.thrust_model, c.attitude_gains,
                                      b_hat0_n=self.slung.b_hat_n)
        self.estimator.config = replace(self.estimator.config, cable_length_m=res.cable_length_m,
                                        load_mass_kg=res.load_mass_kg)
        dm = res.load_mass_kg - self.vehicle.m
        ki_z = self.vehicle.g.ki_z
        if ki_z > 0:
            integ = self.vehicle.integral.copy()
            integ[2] -= dm * s.gravity_m_s2 / (s.vehicle_mass_kg * ki_z)
            self.vehicle.integral = integ
        self.vehicle.m = res.load_mass_kg
        self.machine.p = replace(self.machine.p, cable_length_m=res.cable_length_m,
                                 load_weight_n=res.load_mass_kg * s.gravity_m_s2, total_weight_n=sysp.hover_thrust_n)
        self._cable_length_id_m = res.cable_length_m
        self.estimator.cable_hold_m = res.cable_length_m
        self.identification = res
        self._pending_events.append((now_s, res.describe() + f"; b_max {ep.b_max_n:.3f} N: flying these"))

    def _cable_range_m(self) -> tuple[float, float]:
        """The shortest and longest cable [m] the configured length and its tolerance allow."""
        d, tol = self.configured.system.cable_length_m, self.configured.cable_tolerance_frac
        return d * (1.0 - tol), d * (1.0 + tol)

    def _segment_extra_ok(self, est: StateEstimate, now_s: float = math.nan) -> bool:
        if self.machine.phase in (Ph.TAKEOFF, Ph.ASIDE) and self.vehicle_ref is not None:
            ref, t_end, target = self._segment_target
            if ref is not self.vehicle_ref or t_end != self.segment_end_s:  # the end point, sampled once
                target = self.vehicle_ref.sample(self.segment_end_s).pos_m
                self._segment_target = (self.vehicle_ref, self.segment_end_s, target)
            return _norm3(est.vehicle_pos_meas_m - target) < 0.08
        return True

    # ------------------------------------------------------------------------------------
    def _enter(self, phase: Phase, prev: Phase, now_s: float, est: StateEstimate, airborne: bool = False) -> None:
        """Enter ``phase``: reset or hand over the controllers it needs and plan its motion
        from the current state (:class:`app.core.flight_planning.PhasePlanner`)."""
        plan = self.planner
        P = est.vehicle_pos_meas_m.copy()
        p = est.load_pos_m.copy()
        was_slung = prev in SLUNG_PHASES
        self.segment_end_s = math.inf
        if phase == Ph.TAKEOFF:
            self.vehicle.reset()
            self._takeoff_ground_z_m = math.nan if airborne else float(P[2])  # on the floor: takeoff_spool_up
            self.vehicle_ref, self.segment_end_s = plan.takeoff(now_s, P, p, self._cable_range_m()[0])
            self._hover_deadline_s = self.segment_end_s + self.configured.hover_thrust_timeout_s
            self._inner_deadline_s = self._hover_deadline_s
        elif phase == Ph.LIFTOFF:
            start = self.vehicle_ref.sample(now_s).pos_m if self.vehicle_ref is not None else P
            self.vehicle_ref, self.segment_end_s = plan.liftoff(now_s, start, *self._cable_range_m())
        elif phase == Ph.SETTLE:
            if prev == Ph.PREFLIGHT:  # hanging start: hold where we are
                if self.vehicle_ref is None:  # not yet held in PREFLIGHT: start the hold here
                    self.vehicle.reset()
                    self.vehicle_ref = HoldReference(P)
                    self._freeze_switch(now_s)  # from the level hold thrust of PREFLIGHT
            elif prev == Ph.LIFTOFF and self.vehicle_ref is not None:  # lifted: end the climb
                self.vehicle_ref = plan.liftoff_stop(now_s, self.vehicle_ref, P, p)
        elif phase == Ph.HANDOVER:
            self.tracker.reset()
            self._apply_identification(now_s)
            s = self.config.system
            hold_vehicle = self.vehicle_ref.sample(now_s).pos_m if self.vehicle_ref is not None else P
            self.vehicle_ref = HoldReference(hold_vehicle)
            bound = self.config.estimator_params.bound_n
            w, n_w = self.identifier.recent_weight_n()
            if n_w >= _HANDOVER_B_SAMPLES and math.isfinite(w):  # b measured at the end of SETTLE
                b0 = handover_b_hat_measured(s.vehicle_mass_kg + s.load_mass_kg, s.gravity_m_s2, w, bound)
            else:
                b0 = handover_b_hat0(s.vehicle_mass_kg, self.vehicle.g.ki_z, self.vehicle.integral[2], bound)
            self.slung.reset(b_hat_n=b0)
            self.load_int_m_s = np.zeros(3)
            self.load_force_int_n = np.zeros(3)
            self.force_hat.reset()
            self.path_state = (0.0, 0.0)
            self.load_ref, self.track_start_s = plan.handover(now_s, p)
        elif phase == Ph.TRACK:
            self.segment_end_s = self.track_start_s + self.mission.track_duration_s
        elif phase == Ph.HOVER:
            self.load_ref = plan.hover(now_s, self.load_ref)
        elif phase == Ph.SETDOWN:
            self.load_ref, self.segment_end_s = plan.setdown(now_s, self.load_ref)
        elif phase == Ph.RELEASE:
            self._hand_back(now_s)
            self.vehicle_ref, self.segment_end_s = plan.release(now_s, P, p)
        elif phase == Ph.ASIDE:
            self.vehicle_ref, self.segment_end_s = plan.aside(now_s, P, p)
        elif phase in (Ph.LAND, Ph.FAILSAFE_LAND):
            if was_slung or prev == Ph.HANDOVER:
                self._hand_back(now_s)
            elif phase == Ph.FAILSAFE_LAND:
                self._freeze_switch(now_s)
            self._plan_descent(now_s, P)
        elif phase == Ph.PILOT:  # a hold at the vehicle's position is computed (and logged), never sent
            if was_slung:
                self._hand_back(now_s)
            self.vehicle_ref = HoldReference(P)
        elif phase == Ph.HOLD:
            if was_slung:
                self._hand_back(now_s)
            # brought to rest horizontally over whole periods of the cable pendulum, not thrown
            # (flight_planning.BrakeReference): a hold at P would stop it at once
            d = self._cable_length_id_m if math.isfinite(self._cable_length_id_m) else \
                self.configured.system.cable_length_m
            period = 2.0 * math.pi / pendulum_frequency_rad_s(d, self.config.system.gravity_m_s2)
            self.vehicle_ref = plan.brake(now_s, P, est.vehicle_vel_meas_m_s, period)

    def _set_model_input(self, status: VehicleStatus, est: StateEstimate, q, thrust_norm: float) -> None:
        """Give the estimator the accelerations the sent command implies until the next step
        (:mod:`app.core.flight_model_input`)."""
        c, s = self.config, self.config.system
        if status.landed or not status.armed or not (est.vehicle_ok and est.load_ok) \
                or (self.hover is not None and not self._hover_decided):
            # (while the hover thrust is measured, the filters' acceleration must be the
            # measured one, not pulled towards the model being checked)
            self.estimator.set_model_acceleration(None, None)
            return
        d_min = self.configured.system.cable_length_m * (1.0 - self.configured.cable_tolerance_frac)
        acc = model_input(est, thrust_norm, q, self.slung.b_hat_n, self._added_force_n()[2], s, c.thrust_model,
                          self.mission.floor_z_m, self._cable_length_id_m, d_min, self.drag_v_n_s_m,
                          c.drag_ff_load_n_s_m)
        self.estimator.set_model_acceleration(*(acc if acc is not None else (None, None)))

    def _plan_descent(self, now_s: float, P: np.ndarray) -> None:
        self.vehicle_ref = self.planner.descent(now_s, P)

    def _failsafe_land_aside(self, now_s: float, est: StateEstimate) -> None:
        """During FAILSAFE_LAND with the load hanging, the vertical descent puts the load on
        the floor first; once the cable is slack, step aside (as in the nominal ASIDE phase)
        before the last part of the descent, so the vehicle does not land on the load."""
        if self.vehicle_ref is None and est.vehicle_ok:
            self._plan_descent(now_s, est.vehicle_pos_meas_m.copy())
        if self._fs_aside_planned or not (est.vehicle_ok and est.load_ok):
            return
        m, prof, d = self.mission, self.mission.profile, self.config.system.cable_length_m
        on_floor = float(est.load_pos_m[2]) < m.floor_z_m + 0.03
        if not (on_floor and est.cable_dist_m < d - prof.slack_margin_m):
            return
        P, p = est.vehicle_pos_meas_m.copy(), est.load_pos_m.copy()
        if P[2] - m.floor_z_m < prof.aside_height_m:
            return  # already low: just land
        self.vehicle_ref = self.planner.aside_then_land(now_s, P, p)
        self._fs_aside_planned = True

    def _freeze_switch(self, now_s: float) -> None:
        self.switch.freeze(now_s, self.last_force_n)

    def _hand_back(self, now_s: float) -> None:
        """Slung-load -> vehicle-only: pre-load the integral with b_hat, blend from the last force."""
        s = self.config.system
        self.vehicle.reset(hand_back_integral(self.config.controller, self.slung.b_hat_n, s.vehicle_mass_kg,
                                              s.load_mass_kg, self.vehicle.g.ki_z, self.tracker.integral))
        self._freeze_switch(now_s)

    # ------------------------------------------------------------------------------------
    def _taut_fraction(self, est: StateEstimate) -> float:
        """Share of the load weight on the cable: the smaller of the geometric estimate (0
        below |P - p| = d - 5 cm, 1 at d) and the height estimate (0 with the load on the
        floor, 1 from 3 cm above it), so a load that touches down stops being carried at once
        (otherwise the vehicle, suddenly m g lighter, jumps and lifts it again). In LIFTOFF the
        height estimate reaches 1 from 1 cm: a load that has left the floor hangs on the cable
        with its whole weight, and a vehicle that takes it on only over 3 cm sags back and lets
        the load touch the floor again."""
        if not (math.isfinite(est.cable_dist_m) and est.load_ok):
            return 1.0
        # the identified length once measured; before, the shortest the tolerance allows (a
        # load off the floor hangs on a taut cable: the height estimate decides there)
        d = self._cable_length_id_m if math.isfinite(self._cable_length_id_m) else \
            self.configured.system.cable_length_m * (1.0 - self.configured.cable_tolerance_frac)
        f_geom = (est.cable_dist_m - (d - 0.05)) / 0.05

        ramp_m = 0.01 if self.machine.phase == Ph.LIFTOFF else 0.03
        f_height = (estimate_floats(est)[_E_P + 2] - self.mission.floor_z_m) / ramp_m
        return min(max(min(f_geom, f_height), 0.0), 1.0)

    def _vehicle_force(self, now_s, dt, est: StateEstimate, ref=None, ref_offset=None, taut=None, damp=True):
        ref = ref if ref is not None else self.vehicle_ref
        if ref is None:
            ref = HoldReference(est.vehicle_pos_meas_m)
            self.vehicle_ref = ref
        r = ref.sample(now_s)
        rf, ef = r.floats(), estimate_floats(est)
        # on floats, as the array forms computed them (p* + 0, v - V)
        pos = (rf[_R_P] + 0.0, rf[_R_P + 1] + 0.0, rf[_R_P + 2] + 0.0) if ref_offset is None else np.asarray(r.pos_m) + ref_offset
        f = self._taut_fraction(est) if taut is None else taut
        rel = (ef[_E_V] - ef[_E_VV], ef[_E_V + 1] - ef[_E_VV + 1], ef[_E_V + 2] - ef[_E_VV + 2]) if (damp and est.load_ok and f >= 1.0) else None
        return self.vehicle.step(dt, ef[_E_PV:_E_PV + 3], ef[_E_VV:_E_VV + 3], pos, rf[_R_V:_R_V + 3], rf[_R_A:_R_A + 3], f,
                                 acc_m_s2=ef[_E_AV:_E_AV + 3],
                                 swing_rel_vel_m_s=rel, swing_damping_1_s=self.config.swing_damping_1_s)

    def _tracker_force(self, now_s, dt, est: StateEstimate):
        """The baseline's / shaped comparison's command in the slung-load phases: the PX4
        cascade (:data:`PX4_BASELINE_GAINS`, hover thrust with the load) flying the vehicle at
        the :class:`~app.core.flight_blending.CascadeTarget` of the load reference."""
        s = self.config.system
        pos, r = self.cascade_target.sample(self.load_ref, now_s, s.cable_length_m, s.gravity_m_s2)
        return self.tracker.step(dt, est.vehicle_pos_meas_m, est.vehicle_vel_meas_m_s, pos, r.vel_m_s, r.acc_m_s2,
                                 1.0, acc_m_s2=est.vehicle_acc_m_s2, hover_with_load=True)

    def _law_reference(self, ref: RefSample, est: StateEstimate, dt: float, ph: Phase) -> tuple:
        """The slung-load law's reference with the add-ons (:mod:`app.core.flight_addons`):
        ``(15 floats, k)``, the floats as :func:`app.core.controller.ref_floats` lays them out,
        to be compensated for the load drag with ``k`` [1/s] in the law's kernel
        (:meth:`app.core.controller.FlightController.step_floats_addons`; k = 0: already
        done). With the older reference-shift integral (off by default) the reference is
        compensated here and shifted by it. The integrals before this step are kept in
        ``_int_prev`` / ``_fint_prev`` for the anti-windup (the caller restores them when the
        law saturates); the integral force F_I is stepped in the law's kernel."""
        c = self.config
        k_l = c.drag_ff_load_n_s_m / c.system.load_mass_kg
        self._fint_prev = self.load_force_int_n
        if c.load_integral_1_s > 0.0:  # the older reference-shift integral (off by default)
            self._int_prev = self.load_int_m_s.copy()
            ref_law, self.load_int_m_s = integral_shifted(drag_compensated(ref, k_l), est.load_pos_m,
                                                          self.load_int_m_s, dt, c.load_integral_1_s,
                                                          c.load_integral_max_m, ph != Ph.HANDOVER)
            return ref_floats(ref_law), 0.0
        # integral_shifted leaves the reference and the (never modified) integral as they are
        self._int_prev = self.load_int_m_s
        return ref.floats(), k_l

    def _added_force_n(self, ref15: tuple = ()) -> tuple:
        """``(ref15', added force for the law's kernel, for the model input)`` [N, world]: the
        integral force F_I and the force estimate's compensation
        (:meth:`app.core.force_estimator.ForceEstimate.law_inputs`)."""
        c = self.config
        r, kern, model = self.force_hat.law_inputs(ref15, self.load_force_int_n, self.slung.system, self.drag_v_n_s_m,
                                                   c.drag_ff_load_n_s_m)
        fa = self.path_ff_n
        if fa[0] != 0.0 or fa[1] != 0.0:  # F_a rides on F_I (in the force sent and the model's input)
            kern = (float(kern[0]) + fa[0], float(kern[1]) + fa[1], float(kern[2]))
            model = (float(model[0]) + fa[0], float(model[1]) + fa[1], float(model[2]))
        fz = self.vdrag_ff_n
        if fz != 0.0:  # the vertical drag's share beyond c_hat V, in the model's input (the law's
            # kernel flies it in its drag feed-forward: drag_vertical_n_s_m)
            model = (float(model[0]), float(model[1]), float(model[2]) + fz)
        return r, kern, model

    def _attitude(self, F: np.ndarray | tuple, q, yaw, rdot=None):
        """Attitude layer on a thrust vector F [N, world]. ``rdot``: feed-forward rate of the
        thrust direction [1/s]; none for the vehicle-only cascade (like PX4's, whose attitude
        loop has no such feed-forward: differencing a noisy direction would only add noise)."""
        f0, f1, f2 = F.tolist() if type(F) is np.ndarray else (float(F[0]), float(F[1]), float(F[2]))
        U = math.sqrt(f0 * f0 + f1 * f1 + f2 * f2)
        c = self.config
        return attitude_setpoint(U, (f0 / U, f1 / U, f2 / U), yaw, q, c.attitude_gains, c.limits, c.thrust_model,
                                 _ZERO3 if rdot is None else rdot)

    def _command(self, ph: Phase, now_s, dt, est: StateEstimate, q, yaw, airborne: bool = False) -> dict:
        c = self.config
        # the feed-forwards this command adds (the path's F_a, the vertical drag's share), set
        # by the slung-load law below; every other command flies neither
        self.path_ff_n, self.vdrag_ff_n = _ZERO3, 0.0
        out: dict = {"numeric_ok": True}
        if ph in _GROUND_PHASES:
            if not airborne:
                self.last_force_n = None
                return {**out, "rate": np.zeros(3), "thrust_norm": 0.0, "source": "idle", "thrust_n": 0.0}
            # armed in the air (a hanging start before its checks pass, or a mission that
            # cannot start): never zero thrust; a vehicle-only hold with the load's weight,
            # level at the hold thrust until the pose is tracked
            if not est.vehicle_ok:
                F = self._hold_force_n(est)
                att = self._attitude(F, q, yaw, rdot=np.zeros(3))
                self.last_force_n = F
                return {**out, "rate": att.rate_sp_frd_rad_s, "thrust_norm": att.thrust_norm, "source": "level-hold",
                        "thrust_n": float(F[2])}
        elif not est.vehicle_ok:
            # no pose: the autopilot is asked to land (Act.LAND); until it takes over,
            # level attitude at 90 % of the nominal hover thrust (a slow open-loop descent)
            F = 0.9 * c.system.hover_thrust_n * E3
            att = self._attitude(F, q, yaw, rdot=np.zeros(3))
            return {**out, "rate": att.rate_sp_frd_rad_s, "thrust_norm": att.thrust_norm, "source": "open-loop",
                    "thrust_n": float(F[2])}
        slung_phase = ph in SLUNG_PHASES
        F_slung = None
        if slung_phase:
            assert self.load_ref is not None  # planned on entering the slung-load phases
            ref = self.load_ref.sample(now_s)
            out["load_ref"] = ref
            if c.controller is Controller.SLUNG:
                try:
                    rf = ref.floats()
                    if self.path_params.enabled:
                        self.path_ff_n = path_feedforward_n(self.path_state, rf[_R_V:_R_V + 3], rf[_R_A:_R_A + 3])
                    ef = estimate_floats(est)
                    c_hat, c_z = self.drag_v_n_s_m, self.drag_vz_n_s_m
                    if self.drag_params.enabled:  # the vertical drag's share beyond c_hat V, on the
                        # kernel's velocity (the taut-cable V's and the reference's): the model's input
                        sh = self._drag_ref_share
                        self.vdrag_ff_n = vertical_extra_n(self.vdrag_filter, self.drag_params, c_hat,
                                                           (1.0 - sh) * ef[_E_PT + 5] + sh * rf[_R_V + 2])
                    ref15, k_ref = self._law_reference(ref, est, dt, ph)
                    state12 = ef[_E_P:_E_P + 6] + ef[_E_PT:_E_PT + 6]  # p, v, and the taut-cable P, V
                    # the law, and in the same kernel its add-ons: the load-drag compensation of
                    # its reference (unless _law_reference made it), the integral force F_I's step
                    # (undone when the law saturates: anti-windup), the vehicle drag where the
                    # thrust acts, the load-drag term of the law's reference taken back out of
                    # the vehicle's share (flight_addons), and the attitude layer on
                    # U r + drag_ff + F_I
                    # (U r + drag_ff + F_I - d_hat: the force estimate's compensation rides on F_I's)
                    k_l = c.drag_ff_load_n_s_m / c.system.load_mass_kg
                    ref15, added, _ = self._added_force_n(ref15)
                    fo, ad = self.slung.step_floats_addons(
                        dt, state12, ref15, q, yaw, c_hat,
                        float(c.system.vehicle_mass_kg * k_l), rf[_R_P:_R_V + 3],
                        c.load_force_integral_n_m_s > 0.0 and ph != Ph.HANDOVER, float(c.load_force_integral_n_m_s),
                        float(c.load_force_integral_max_n), floats3(added), k_ref, self._drag_ref_share, c_z)
                    if ad[_A_INTEGRATED] == 1.0:  # F_I stepped (not when the law saturates: anti-windup)
                        self.load_force_int_n = np.array((ad[_A_FI] - added[0] + self.load_force_int_n[0],
                                                          ad[_A_FI + 1] - added[1] + self.load_force_int_n[1],
                                                          ad[_A_FI + 2] - added[2] + self.load_force_int_n[2]))
                    if self.force_hat.observing:
                        # the observer flies on the mocap attitude, of the positions' time base: the
                        # autopilot's (the attitude layer's, when it gives one) arrives late over the
                        # link, and a late thrust direction reads the command's own change as a
                        # force (a loop: on the real-time bench b_hat saturated in the set-down)
                        lf = self.last_force_n
                        self.force_hat.step(dt, fo.control, self.slung.system, self.slung.gains.v_om,
                                            fo.thrust_limited or fo.tilt_limited or ph in _FORCE_HELD, ef,
                                            est.vehicle_quat_wxyz,
                                            (_norm3(lf) if lf is not None else fo.thrust_sent_n) + self.slung.b_hat_n,
                                            c_hat, c.drag_ff_load_n_s_m)
                        if self.drag_params.enabled and ph == Ph.TRACK and not (fo.thrust_limited or fo.tilt_limited):
                            # the drag the observer still sees, learnt where the vehicle moves (the
                            # vertical coefficient apart: app.core.drag_estimator)
                            self.drag_filter = drag_filter_step(self.drag_filter, dt, self.force_hat.y_f_n, ef[_E_VV:_E_VV + 3],
                                                                c_hat, self.drag_params)
                            self.vdrag_filter = vertical_filter_step(self.vdrag_filter, dt, self.force_hat.y_f_n[2],
                                                                     ef[_E_VV + 2], c_hat, self.drag_params)
                    if self.path_params.enabled and ph == Ph.TRACK and est.load_ok \
                            and not (fo.thrust_limited or fo.tilt_limited):
                        tau = self.gains.di_time_s
                        lead = PATH_LEAD_PER_TAU * tau  # s = e + lead v_e (path_adaptation's phase lead)
                        pl, vl = ef[_E_P:_E_P + 3], ef[_E_V:_E_V + 3]
                        s_err = tuple(pl[i] - rf[_R_P + i] + lead * (vl[i] - rf[_R_V + i]) for i in range(3))
                        self.path_state = path_adaptation_step(
                            self.path_state, dt, s_err, rf[_R_V:_R_V + 3], rf[_R_A:_R_A + 3],
                            law_stiffness_n_m(c.system.vehicle_mass_kg + c.system.load_mass_kg, tau), self.path_params)
                    if fo.thrust_limited or fo.tilt_limited:  # anti-windup: undo this step's integration
                        self.load_int_m_s = self._int_prev
                    F_f = ad[_A_F:_A_F + 3]  # U r + drag_ff + F_I [N]
                    F_slung = np.array(F_f)
                    out["tension_cmd_n"] = c.system.load_mass_kg * fo.control.tension_input
                    out["ux_norm_n"] = fo.control.ux_norm_n
                    if fo.thrust_limited or fo.tilt_limited:
                        what = " and ".join(w for w, f in (("thrust", fo.thrust_limited), ("tilt", fo.tilt_limited)) if f)
                        out["violation"] = (f"{what} limited (law asks U = {fo.control.thrust_n:.2f} N; "
                                            f"sent tilt {math.degrees(fo.tilt_rad):.1f} deg)")
                    if ph != Ph.HANDOVER:
                        self.last_force_n = F_slung
                        if not (ad[_A_ADDED] != 0.0 or ad[_A_ADDED + 1] != 0.0 or ad[_A_ADDED + 2] != 0.0):  # drag_ff + F_I = 0
                            return {**out, "rate": fo.rate_sp_frd_rad_s, "thrust_norm": fo.thrust_norm, "source": "slung",
                                    "thrust_n": fo.thrust_sent_n, "alpha": 1.0}
                        if ad[_A_ATT_OK] == 1.0:  # the kernel's attitude layer on F_f (its filtered r rate)
                            return {**out, "rate": np.array(ad[_A_RATE:_A_RATE + 3]), "thrust_norm": ad[_A_THRUST_NORM], "source": "slung",
                                    "thrust_n": ad[_A_F_NORM], "alpha": 1.0}
                        # F_f not finite or zero: the attitude layer raises (a fault)
                        att = self._attitude(F_f, q, yaw, self.slung._rdot)
                        return {**out, "rate": att.rate_sp_frd_rad_s, "thrust_norm": att.thrust_norm, "source": "slung",
                                "thrust_n": _norm3(F_f), "alpha": 1.0}
                except ControllerFault as exc:
                    out["numeric_ok"] = False
                    out["fault"] = str(exc)
                    F_slung = None
                    self.path_ff_n, self.vdrag_ff_n = _ZERO3, 0.0  # not flown: not in the model's input
                    if c.load_force_integral_n_m_s > 0.0 and ph != Ph.HANDOVER:
                        # the law failed: F_I still takes this step's integration (no anti-windup)
                        self.load_force_int_n = force_integral_step(
                            self._fint_prev, estimate_floats(est)[_E_P:_E_P + 3], ref.floats()[_R_P:_R_P + 3], dt,
                            c.load_force_integral_n_m_s, c.load_force_integral_max_n)
            else:  # baseline / shaped: the PX4 cascade with the load in its hover thrust
                vc = self._tracker_force(now_s, dt, est)
                F_slung = vc.force_world_n
                out["ux_norm_n"] = vc.thrust_n
                if ph != Ph.HANDOVER:
                    att = self._attitude(F_slung, q, yaw)
                    self.last_force_n = F_slung
                    return {**out, "rate": att.rate_sp_frd_rad_s, "thrust_norm": att.thrust_norm, "source": c.controller.value,
                            "thrust_n": vc.thrust_n, "alpha": 1.0}
        if ph == Ph.HANDOVER:
            t0 = self.machine.since_s if self.machine.since_s is not None else now_s
            alpha = smoothstep((now_s - t0) / self.mission.profile.handover_blend_s)
            vc = self._vehicle_force(now_s, dt, est, taut=1.0)
            F_v = vc.force_world_n
            if F_slung is None:  # fault: keep the vehicle-only command; the machine fails safe
                F, alpha = F_v, 0.0
            else:
                F = blend(F_v, F_slung, alpha)
            rdot = alpha * self.slung.thrust_dir_rate_world_1_s if F_slung is not None else None
            att = self._attitude(F, q, yaw, rdot)
            self.last_force_n = F
            return {**out, "rate": att.rate_sp_frd_rad_s, "thrust_norm": att.thrust_norm, "source": "blend",
                    "thrust_n": _norm3(F), "alpha": alpha}
        # vehicle-only phases (and a slung phase whose law just failed)
        i0 = self.vehicle.integral
        vc = self._vehicle_force(now_s, dt, est)
        if ph == Ph.TAKEOFF:
            self.vehicle.integral, self._takeoff_ground_z_m = takeoff_spool_up(
                self.vehicle, i0, self._takeoff_ground_z_m, estimate_floats(est)[_E_PV + 2], vc, dt,
                self._spool_limit_m_s2)
        F = vc.force_world_n
        F = self.switch.apply(now_s, F)
        if not all_finite(F):
            out["numeric_ok"] = False
            F = self._hold_force_n(est)
        att = self._attitude(F, q, yaw)
        self.last_force_n = F
        return {**out, "rate": att.rate_sp_frd_rad_s, "thrust_norm": att.thrust_norm, "source": "vehicle",
                "thrust_n": _norm3(F)}
