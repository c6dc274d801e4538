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

Switching without setpoint jumps:

* vehicle-only -> slung-load (HANDOVER): both controllers run and their thrust vectors
  ``F = U r`` [N, world] are blended, ``F = (1 - a) F_vehicle + a F_slung`` with
  ``a = smoothstep(t / handover_blend_s)``; the slung-load reference starts *at the current
  load position at rest* and blends into the mission (:class:`app.core.mission.BlendRef`);
  b_hat starts from the vehicle controller's vertical integral (``b_hat0 = -M k_i I_z``: the
  thrust error it had learned), so the thrust does not step.
* any other switch of controller (failsafe HOLD, hand-back for the release): the last sent
  thrust vector is frozen and blended into the new controller's over ``switch_blend_s``; the
  vehicle controller's integral is pre-loaded with ``-b_hat / M``.

Baseline (``FlightConfig.controller = "baseline"``): in the slung-load phases the load-unaware
PX4 cascade (PX4's default gains and limits, its hover thrust learned with the load hanging:
force (M + m)(a_sp + g e3)) flies the vehicle at ``p*(t) + d e3`` (the load reference shifted
up by the cable) and ignores the swing: what a user would fly without this project.
Shaped (``"shaped"``): the same cascade on the ZV-shaped load reference (pendulum frequency
sqrt(g/d)) with the cable feed-forward ``p_s + d n*`` (:mod:`app.core.shaper`): what a careful
user could build without this project.

The slung-load law flies with the length and time scales preflight fitted to the mission
(:func:`preflight_report`, :mod:`app.core.envelope`): ``FlightComputer.law_scale``.

Beyond the paper (each one a :class:`FlightConfig` field, 0 turns it off; the law itself is
:mod:`app.core.controller`, unchanged):

* drag feed-forward (``drag_ff_*``): the paper's model has no drag, and its bounded law is
  soft, so 0.06 N of drag at 0.6 m/s costs ~0.17 m of error on the paper's circle;
* a horizontal integral force on the vehicle, driven by the load error
  (``load_force_integral_*``), for steady horizontal forces (wind), which b_hat (a
  thrust-magnitude error) cannot remove (the older reference-shift integral,
  ``load_integral_*``, is kept but off by default);
* swing damping in the vehicle-only phases (``swing_damping_1_s``), so a hanging start or a
  HOLD does not keep a swinging load;
* the estimator is told the accelerations the sent thrust implies
  (:func:`app.core.state_estimator.model_accelerations`): mocap noise in the cable rate w
  otherwise biases b_hat through the ``v_om e_w . tau`` term of its update (b_hat 0.27 N
  instead of 0.2 N and 2.5 cm of height error on the paper's circle at 0.2 mm noise).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from app.core.attitude import attitude_setpoint
from app.core.controller import ControllerFault, FlightController
from app.core.envelope import DEFAULT_MARGIN, LawScale, fit_law_scale
from app.core.feasibility import check_feasibility
from app.core.frames import quat_to_rotmat
from app.core.identification import MASS_ID_ACCURACY_FRAC, IdentificationResult, LoadIdentifier
from app.core.mission import BlendRef, MissionSpec, ShiftedRef, check_mission_geometry, rest_to_rest
from app.core.mocap_types import MocapFrame
from app.core.params import (AttitudeGains, BacksteppingGains, EstimatorParams, SystemParams,
                             ThrustModelParams, VehicleLimits)
from app.core.phases import (SLUNG_PHASES, Action, Phase, PhaseInputs, PhaseMachine, PhaseParams)
from app.core.reference import HoldReference, RefSample
from app.core.state_estimator import EstimatorConfig, StateEstimate, StateEstimator, model_accelerations
from app.core.thrust_model import thrust_force_n
from app.core.thrust_model import thrust_norm as force_to_thrust_norm
from app.core.shaper import CableFeedForwardRef, ShapedRef, pendulum_frequency_rad_s, zv_impulses
from app.core.vehicle_control import (PX4_BASELINE_GAINS, PX4_TILTMAX_AIR_RAD, VehicleGains,
                                      VehiclePositionController)
from app.core.validation import all_finite, check_number

E3 = np.array([0.0, 0.0, 1.0])

#: Flight tuning of the slung-load law (beyond the paper, whose gains stay the default of
#: BacksteppingGains for the paper reproduction). Law (18) time-scaled by tau = 0.35 s: small-error
#: natural frequency 0.65/tau = 1.9 rad/s (paper: 0.65), same damping 0.73; length scale
#: L = 0.27 m keeps the law's own bound |u| <= 1.380 L/tau^2 = 3.04 m/s^2 per axis inside the
#: vehicle's limits at hover (worst corner: tilt 32.4 deg < 35, thrust 21.5 N < 30; see
#: app.core.feasibility, condition "law_tilt"). A stiffer outer law needs a faster cable loop:
#: k_th = 2, k_om = 3 [1/s] (paper 1, 1), and v_om = 5 (paper 50) so that the cable-direction
#: term (v_th/v_om)(n x nd) of tau is 10x stiffer; with the paper's inner gains the cable loop
#: (~1 rad/s) was slower than the outer law and a steady force on the vehicle (wind) moved the
#: load by metres per newton. All gains only enter the exact Lyapunov design (dV/dt = -W holds
#: for any positive gains and scales), so the taut-cable guarantee V(0) < v_th is unchanged.
#: Stiffer still (tau = 0.3 s) does not fit: the bound (L = 0.2 m) tilts past 35 deg on the
#: paper circle and the mission is refused; softer (tau = 0.5 s) doubles the Monte Carlo error.
#: These are the largest L and shortest tau a flight uses: preflight shrinks L (then lengthens
#: tau) to fit each mission with a 10 % margin on tilt and thrust (app.core.envelope).
FLIGHT_GAINS = BacksteppingGains(v_th=50.0, k_th=2.0, v_om=5.0, k_om=3.0, k_di=1.0,
                                 di_length_m=0.27, di_time_s=0.35)
#: Estimator for flight: k_b = 10 (paper 5) so b_hat settles within the hold phases (hover rms
#: window 10 s); the projection bounds are the paper's.
FLIGHT_ESTIMATOR = EstimatorParams(k_b=10.0)
#: Jerk density [m^2/s^5] of the mocap filters while they are given the model accelerations
#: (EstimatorConfig.model_jerk_psd, whose own default is 0.02): smoother v and w, so less
#: noise-driven bias of b_hat under FLIGHT_GAINS (paper-circle, b = 0.2 N: b_hat 0.217 N at 0.0003,
#: 0.225 N at 0.001, 0.263 N at 0.02; the bias vanishes without position noise).
FLIGHT_MODEL_JERK_PSD = 0.0003
#: The controllers a mission can be flown with (FlightConfig.controller).
CONTROLLERS = ("slung", "baseline", "shaped")


@dataclass(frozen=True)
class VehicleStatus:
    """What the autopilot reports: armed, landed (PX4's land detector), and its attitude
    estimate ``(w, x, y, z)`` body FLU -> world (None: use the mocap attitude)."""

    armed: bool
    landed: bool
    attitude_quat_wxyz: tuple | None = None


@dataclass(frozen=True)
class Command:
    """One step's output. ``rate_sp_frd_rad_s`` body FRD [rad/s], ``thrust_norm`` in [0, 1]."""

    rate_sp_frd_rad_s: np.ndarray
    thrust_norm: float
    action: Action
    phase: Phase
    reason: str
    telemetry: dict = field(default_factory=dict)


@dataclass(frozen=True)
class FlightConfig:
    """Everything the flight computer knows about the system (the *nominal* model: the real
    vehicle differs, which is what b_hat and the integrators absorb).

    controller: ``"slung"`` (the paper's law), ``"baseline"`` (the load-unaware PX4 cascade,
    :data:`app.core.vehicle_control.PX4_BASELINE_GAINS`) or ``"shaped"`` (that cascade on the
    ZV-shaped load reference with the cable feed-forward p* + d n*, :mod:`app.core.shaper`).
    law_scale_fit, law_scale_margin: preflight fits the law's length and time scales to the
    mission so that the feasibility check passes with the limits tightened by the margin
    (:func:`app.core.envelope.fit_law_scale`; the configured ``gains`` give the largest L and
    the shortest tau); False flies the configured scales (refused when they do not fit).
    switch_blend_s: blend window of non-hand-over controller switches [s].
    drag_ff_vehicle_n_s_m, drag_ff_load_n_s_m: identified linear drag coefficients [N s/m]
    of vehicle and load: the slung-load command adds ``c_V V`` (world) to ``U r`` (the
    vehicle's drag acts where the thrust does) and the load's drag enters the law's
    reference acceleration (:meth:`FlightComputer._drag_compensated`).
    load_integral_1_s, load_integral_max_m: slow horizontal integral action on the load
    error (beyond the paper): the law's reference is shifted by ``s = -k_I int(e_xy) dt``
    (``s' = -k_I e_xy`` is added to the reference velocity; higher derivatives of the slow
    shift are neglected), clamped to ``load_integral_max_m``. The paper's b_hat removes a
    thrust *magnitude* error only; a constant horizontal force (wind: 0.1 N at 1 m/s) leaves
    the soft bounded law ~0.9 m downwind without it (0.01 m with it, steady 1 m/s wind).
    Vertical errors are left to b_hat.
    Frozen while the law's thrust or tilt saturates; reset at each hand-over. 0 disables it
    (the default: with the stiffer, time-scaled law the shift's rate term, fed into the
    reference velocity, made a slowly growing horizontal oscillation in steady wind, and the
    steady cable/thrust misalignment it leaves biased b_hat; the force integral below replaces it).
    load_force_integral_n_m_s, load_force_integral_max_n: horizontal integral force on the
    vehicle (beyond the paper): ``F_I' = -k_F e_xy`` [N/s] with e the load error, added to the
    law's thrust vector ``U r`` like the drag feed-forward and clamped to
    ``load_force_integral_max_n`` [N] per axis. A steady horizontal force on the vehicle (wind)
    is then carried by F_I, so the law sees the drag-free plant it was designed for: its
    equilibrium (n = nd, e_w = 0, tau = 0) is restored and the estimator, whose disturbance
    model is a thrust *magnitude* error, is no longer biased by the wind (with the
    reference shift, b_hat read -0.2 N instead of 0.2 N in the gust scenario and the load sat 7
    cm high). Closed loop with the law's small-error stiffness (natural frequency
    w = 0.65/tau, damping 0.73): s^3 + 1.46 w s^2 + w^2 s + k_F/(M+m) is stable for
    k_F/(M+m) < 1.46 w^3 if the cable loop were instantaneous; it is not, and with the
    paper's cable gains (k_th = k_om = 1) 0.4 N/(m s) already diverged. The default 1.5 N/(m s)
    goes with FLIGHT_GAINS (measured stable there; 0.1 N/(m s) is safe with the paper's gains).
    Frozen while the law's thrust or tilt saturates and during the hand-over blend, reset at
    each hand-over. 0 disables it.
    swing_damping_1_s: gain of the vehicle-only cascade's swing damping [1/s] while the load
    hangs on a taut cable (:meth:`VehiclePositionController.step`); never in the baseline's
    tracking (the baseline is the plain cascade).
    The paper's model has no drag and its bounded law is soft (about 0.2 m/s^2 per metre
    of error), so an uncompensated 0.06 N of drag at 0.6 m/s costs ~0.17 m of tracking error;
    with the feed-forward the law sees the drag-free plant it was designed for. Wind is not
    known, so the ground velocity stands in for the air-relative one.

    Identification on lift-off (:mod:`app.core.identification`): ``identify_load`` (on by
    default) measures the cable length (taut mocap distance) and the load mass (added thrust)
    during LIFTOFF and SETTLE; the hand-over is refused (land at once) when they differ
    from ``system`` by more than ``cable_tolerance_frac`` (0.25) or ``load_mass_tolerance_frac``
    (0.4), and otherwise the slung-load law, the estimator and the phase thresholds fly the
    identified values from the hand-over on. A hanging start measures the length only.

    Bound of the disturbance estimator: the projection's prior bound is derived, not guessed,
    ``b_max = g (vehicle_mass_uncertainty_kg + load_mass_uncertainty_frac m) + b_dist`` [N],
    with ``b_dist = thrust_disturbance_bound_n`` (None: ``estimator_params.b_max_n``, 0.25 N)
    the stated bound of the thrust disturbance and m the mass flown (identified or
    configured). ``load_mass_uncertainty_frac`` is what remains unknown of the load mass; None
    (default): the identification's accuracy
    (:data:`app.core.identification.MASS_ID_ACCURACY_FRAC`, 0.1) when the mass was measured
    (floor start), else ``load_mass_tolerance_frac`` (0.4): a mass flown unmeasured (hanging
    start, identification off) is only known to be within what the configuration is trusted
    to. A b_hat past b_max means the errors exceed what was stated: it is
    flagged in the telemetry (``b_saturated``) and as an event, and held for
    ``saturation_persist_s`` (2 s) it is a failed check (HOLD, then land).
    """

    system: SystemParams = SystemParams()
    gains: BacksteppingGains = FLIGHT_GAINS
    estimator_params: EstimatorParams = FLIGHT_ESTIMATOR
    limits: VehicleLimits = VehicleLimits()
    thrust_model: ThrustModelParams = ThrustModelParams()
    attitude_gains: AttitudeGains = AttitudeGains()
    estimator: EstimatorConfig | None = None
    vehicle_gains: VehicleGains = VehicleGains()
    controller: str = "slung"
    switch_blend_s: float = 0.3
    drag_ff_vehicle_n_s_m: float = 0.0
    drag_ff_load_n_s_m: float = 0.0
    swing_damping_1_s: float = 2.5
    load_integral_1_s: float = 0.0
    load_integral_max_m: float = 1.0
    load_force_integral_n_m_s: float = 1.5
    load_force_integral_max_n: float = 1.0
    identify_load: bool = True
    cable_tolerance_frac: float = 0.25
    load_mass_tolerance_frac: float = 0.4
    load_mass_uncertainty_frac: float | None = None
    vehicle_mass_uncertainty_kg: float = 0.0
    thrust_disturbance_bound_n: float | None = None
    saturation_persist_s: float = 2.0
    law_scale_fit: bool = True
    law_scale_margin: float = DEFAULT_MARGIN

    def __post_init__(self) -> None:
        if self.controller not in CONTROLLERS:
            raise ValueError(f"FlightConfig.controller must be one of {', '.join(CONTROLLERS)}, got {self.controller!r}")
        check_number("FlightConfig.law_scale_margin", self.law_scale_margin, lo=0.0, hi=0.5, lo_open=False)
        check_number("FlightConfig.switch_blend_s", self.switch_blend_s, lo=0.0)
        for k in ("drag_ff_vehicle_n_s_m", "drag_ff_load_n_s_m", "swing_damping_1_s", "load_integral_1_s",
                  "load_integral_max_m", "load_force_integral_n_m_s", "load_force_integral_max_n",
                  "vehicle_mass_uncertainty_kg"):
            check_number(f"FlightConfig.{k}", getattr(self, k), lo=0.0, lo_open=False)
        for k in ("cable_tolerance_frac", "load_mass_tolerance_frac", "saturation_persist_s"):
            check_number(f"FlightConfig.{k}", getattr(self, k), lo=0.0)
        if self.load_mass_uncertainty_frac is not None:
            check_number("FlightConfig.load_mass_uncertainty_frac", self.load_mass_uncertainty_frac, lo=0.0,
                         lo_open=False)
        if self.thrust_disturbance_bound_n is not None:
            check_number("FlightConfig.thrust_disturbance_bound_n", self.thrust_disturbance_bound_n, lo=0.0)


def derived_b_max_n(config: FlightConfig, load_mass_kg: float | None = None, measured: bool = False) -> float:
    """The projection's prior bound b_max [N] from the stated uncertainties (FlightConfig):
    ``g (dM + frac m) + b_dist``, m the load mass flown (default: the configured one),
    ``measured``: m was identified from the thrust (it picks the default ``frac``)."""
    s = config.system
    m = s.load_mass_kg if load_mass_kg is None else load_mass_kg
    frac = config.load_mass_uncertainty_frac
    if frac is None:
        frac = MASS_ID_ACCURACY_FRAC if measured else config.load_mass_tolerance_frac
    b_dist = config.estimator_params.b_max_n if config.thrust_disturbance_bound_n is None \
        else config.thrust_disturbance_bound_n
    return s.gravity_m_s2 * (config.vehicle_mass_uncertainty_kg + frac * m) + b_dist


def _norm3(v) -> float:
    """|v| of a 3-vector (scalar arithmetic: numpy's overhead dominates on 3 elements)."""
    x, y, z = float(v[0]), float(v[1]), float(v[2])
    return math.sqrt(x * x + y * y + z * z)


def _smooth(x: float) -> float:
    """C^1 smoothstep 3x^2 - 2x^3 on [0, 1] (blend weight)."""
    x = min(max(x, 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)


class _Piecewise:
    """Reference made of (start time, reference) pieces; the last started piece applies."""

    def __init__(self, pieces):
        self.pieces = list(pieces)

    def sample(self, t_s: float) -> RefSample:
        ref = self.pieces[0][1]
        for t0, r in self.pieces:
            if t_s >= t0:
                ref = r
        return ref.sample(t_s)


def preflight_report(mission: MissionSpec, config: FlightConfig) -> tuple[list[str], LawScale | None]:
    """(reasons the mission must not start, the law's scales) for ``config``: geometry,
    geofence and the feasibility check along the reference (controller.md Sec. 6); for the
    slung-load law the scales are fitted to the mission (:func:`app.core.envelope.fit_law_scale`,
    ``FlightConfig.law_scale_fit``) and the check includes the law's bound. The scales are None
    for the vehicle-only controllers."""
    reasons = check_mission_geometry(mission, config.system.cable_length_m)
    if config.controller != "slung":
        rep = check_feasibility(mission.reference, config.system, config.limits,
                                t_end_s=mission.track_duration_s, dt_s=0.02)
        return reasons + [f"reference infeasible: {f.message}" for f in rep.failures], None
    if config.law_scale_fit:
        fit = fit_law_scale(mission.reference, config.system, config.limits, config.gains,
                            t_end_s=mission.track_duration_s, dt_s=0.02, margin=config.law_scale_margin)
    else:
        g = config.gains
        rep = check_feasibility(mission.reference, config.system, config.limits,
                                t_end_s=mission.track_duration_s, dt_s=0.02, gains=g)
        fit = LawScale(rep.ok, g, g.di_length_m, g.di_time_s, g.u_bound_m_s2, float("nan"), 0.0, False,
                       tuple(f.message for f in rep.failures), rep)
    return reasons + [f"reference infeasible: {r}" for r in fit.reasons], fit


def preflight_checks(mission: MissionSpec, config: FlightConfig) -> list[str]:
    """Reasons the mission must not start (empty when it may): :func:`preflight_report`."""
    return preflight_report(mission, config)[0]


class FlightComputer:
    """See the module docstring. One instance flies one mission."""

    def __init__(self, mission: MissionSpec, config: FlightConfig | None = None):
        self.mission = mission
        self.config = c = config or FlightConfig()
        s = c.system
        est_cfg = c.estimator or EstimatorConfig(cable_length_m=s.cable_length_m, load_mass_kg=s.load_mass_kg,
                                                 model_jerk_psd=FLIGHT_MODEL_JERK_PSD)
        self.estimator = StateEstimator(est_cfg)
        prof = mission.profile
        self.machine = PhaseMachine(PhaseParams(
            cable_length_m=s.cable_length_m, load_weight_n=s.load_mass_kg * s.gravity_m_s2,
            total_weight_n=s.hover_thrust_n, floor_z_m=mission.floor_z_m, start=mission.start,
            land_after=mission.land_after, liftoff_height_m=prof.liftoff_height_m, settle_s=prof.settle_s,
            handover_blend_s=prof.handover_blend_s, slack_margin_m=prof.slack_margin_m,
            saturation_persist_s=c.saturation_persist_s))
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
        self._liftoff_extended = False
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
        self._shaper = zv_impulses(pendulum_frequency_rad_s(s.cable_length_m, s.gravity_m_s2))
        self._shaped_src = None       # the load reference the shaped vehicle reference was built on
        self._shaped_ref = None
        self.last_now_s: float | None = None
        self.yaw_sp_rad: float | None = None
        self.vehicle_ref = None       # reference of the vehicle position (vehicle-only phases)
        self.load_ref = None          # reference of the load position (slung-load phases)
        self.segment_end_s = math.inf
        self.track_start_s = math.nan
        self.switch_t0_s = math.nan   # start of a frozen-force blend
        self.switch_force_n: np.ndarray | None = None
        self.load_int_m_s = np.zeros(3)  # integral of the horizontal load error [m s]
        self.load_force_int_n = np.zeros(3)  # horizontal integral force on the vehicle [N, world]
        self._fs_aside_planned = False
        self.last_force_n: np.ndarray | None = None
        self.last_estimate: StateEstimate | None = None  # what the last step flew on (for logs)
        #: every estimator event of the flight, ``(time_s, text)`` (also in each step's telemetry)
        self.estimator_events: list = []
        self._nonfinite_setpoint = False
        self._segment_target: tuple = (None, math.nan, None)  # (reference, end time, its end point)

    # ------------------------------------------------------------------------------------
    def step(self, now_s: float, frames: list[MocapFrame] | tuple = (), status: VehicleStatus | None = None,
             abort: bool = False) -> Command:
        status = status or VehicleStatus(armed=False, landed=True)
        estimator = self.estimator
        for f in frames:
            estimator.add_frame(f, now_s)
        est = self.last_estimate = estimator.estimate(now_s)
        dt = 0.0 if self.last_now_s is None else max(0.0, now_s - self.last_now_s)
        self.last_now_s = now_s
        q = est.vehicle_quat_wxyz
        if status.attitude_quat_wxyz is not None:
            qa = np.asarray(status.attitude_quat_wxyz, float)
            if qa.shape == (4,) and all_finite(qa) and float(qa @ qa) > 0.25:
                q = qa  # the autopilot's estimate; a non-finite one falls back to the mocap attitude
        if self.yaw_sp_rad is None and est.vehicle_ok:
            R = quat_to_rotmat(q)
            self.yaw_sp_rad = math.atan2(R[1, 0], R[0, 0])
        yaw = self.yaw_sp_rad or 0.0

        airborne = status.armed and not status.landed
        ph = self.machine.phase
        if ph == Phase.FAILSAFE_LAND:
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
        self._set_model_input(status, est, q, float(thrust_norm))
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
            "estimator": estimator.stats.as_dict(), "estimator_events": events,
            "b_max_n": self.slung.estimator_params.b_max_n, "b_saturated": self._b_saturated,
            "cable_length_id_m": self._cable_length_id_m,
            "load_mass_id_kg": self.identification.load_mass_kg if self.identification is not None else math.nan,
            "law_length_m": self.gains.di_length_m, "law_time_s": self.gains.di_time_s,
        }
        return Command(np.asarray(rate, float), float(thrust_norm), dec.action, dec.phase, dec.reason, tel)

    # ------------------------------------------------------------------------------------
    def _save_integrators(self) -> tuple:
        """Everything one command advances: b_hat and the law's r history, the vehicle
        cascade's integral and velocity memory, the load integrals, the switch blend, the
        vehicle reference made on demand and the last force."""
        sl, ve, tr = self.slung, self.vehicle, self.tracker
        return (sl.b_hat_n, sl._have_prev, sl._r_prev, sl._rdot, ve.integral, ve._prev_vel, self.load_int_m_s,
                self.load_force_int_n, self.switch_t0_s, self.switch_force_n, self.vehicle_ref, self.last_force_n,
                tr.integral, tr._prev_vel)

    def _restore_integrators(self, saved: tuple) -> None:
        sl, ve, tr = self.slung, self.vehicle, self.tracker
        (sl.b_hat_n, sl._have_prev, sl._r_prev, sl._rdot, ve.integral, ve._prev_vel, self.load_int_m_s,
         self.load_force_int_n, self.switch_t0_s, self.switch_force_n, self.vehicle_ref, self.last_force_n,
         tr.integral, tr._prev_vel) = saved

    def _command_safe(self, ph, now_s, dt, est, q, yaw, airborne) -> dict:
        """:meth:`_command`, with any arithmetic or input error turned into a non-finite
        command (replaced by the level hold fallback, and a numerical-failure failsafe)."""
        try:
            return self._command(ph, now_s, dt, est, q, yaw, airborne)
        except (ValueError, ArithmeticError) as exc:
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
        if not airborne and self.machine.phase in (Phase.PREFLIGHT, Phase.DONE, Phase.REFUSED):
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
        if est.vehicle_ok and not gf.contains(est.vehicle_pos_meas_m):
            breach = f"vehicle at {np.round(est.vehicle_pos_meas_m, 3).tolist()} outside {gf.min_m}..{gf.max_m}"
        elif est.load_ok and not gf.contains(est.load_pos_m):
            breach = f"load at {np.round(est.load_pos_m, 3).tolist()} outside {gf.min_m}..{gf.max_m}"
        pre = self.preflight_failures
        if breach is not None and self.machine.phase == Phase.PREFLIGHT:
            pre = pre + (f"geofence: {breach}",)
        return PhaseInputs(
            now_s=now_s, armed=status.armed, landed=status.landed,
            vehicle_ok=est.vehicle_ok, vehicle_age_s=est.vehicle_age_s,
            load_ok=est.load_ok, load_age_s=est.load_age_s,
            vehicle_pos_m=tuple(est.vehicle_pos_meas_m), load_pos_m=tuple(est.load_pos_m),
            load_speed_m_s=_norm3(est.load_vel_m_s) if est.load_ok else math.inf,
            cable_dist_m=est.cable_dist_m, preflight_failures=pre,
            segment_done=now_s >= self.segment_end_s and self._segment_extra_ok(est, now_s),
            tension_cmd_n=out.get("tension_cmd_n", math.nan), ux_norm_n=out.get("ux_norm_n", math.nan),
            numeric_ok=out.get("numeric_ok", True), setpoint_violation=out.get("violation"),
            abort=abort, geofence_breach=breach,
            cable_length_est_m=self._cable_length_id_m, handover_refusal=self._handover_refusal(),
            estimator_saturation=self._saturation_text(),
        )

    # -- identification and estimator saturation ---------------------------------------------
    def identification_summary(self) -> dict:
        """For the operator and the summaries: ``text`` (one line), the identification's fields
        (:meth:`IdentificationResult.as_dict`; the result so far when the hand-over was refused
        or has not happened), ``flown`` (True once the law flies the identified values),
        ``b_max_n`` (the projection's prior bound now) and ``saturated`` (b_hat past it now)."""
        res = self.identification or self.identifier.result()
        out = {"flown": self.identification is not None, "b_max_n": self.slung.estimator_params.b_max_n,
               "saturated": self._b_saturated}
        if not self.config.identify_load:
            return {**out, "text": "identification off: flying the configured cable length and load mass"}
        if res is None:
            return {**out, "text": "cable and load not identified (the load never hung in SETTLE)"}
        text = res.describe() if res.refusal is None else res.refusal
        return {**res.as_dict(), **out, "text": text}

    def _handover_refusal(self) -> str | None:

        """Why the identification forbids the hand-over (only asked in SETTLE)."""
        if self.machine.phase != Phase.SETTLE or not self.config.identify_load:
            return None
        res = self.identifier.result()
        return None if res is None else res.refusal

    def _saturation_text(self) -> str | None:
        """Text when b_hat is past its prior bound b_max (slung-load phases, the slung law)."""
        sat = self.machine.phase in SLUNG_PHASES and self.config.controller == "slung" \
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
        if ph not in (Phase.TAKEOFF, Phase.LIFTOFF, Phase.SETTLE):
            return ev
        w, x, y, z = (float(v) for v in q)
        Fz = thrust_force_n(thrust_norm, self.config.thrust_model) * (1.0 - 2.0 * (x * x + y * y))
        floor = self.mission.floor_z_m
        lz = float(est.load_pos_m[2]) - floor
        if ph == Phase.SETTLE:
            if lz > 0.03:
                self.identifier.add_after(est.cable_dist_m, Fz, float(est.vehicle_acc_m_s2[2]), float(est.load_acc_m_s2[2]))
                self._cable_length_id_m = self.identifier.cable_length_estimate_m()
        else:
            self.identifier.add_before(now_s, float(est.vehicle_pos_meas_m[2]), lz < 0.01, est.cable_dist_m, Fz,
                                       float(est.vehicle_acc_m_s2[2]))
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
                                                                 measured=res.mass_source == "thrust"))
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
        self.identification = res
        self._pending_events.append((now_s, res.describe() + f"; b_max {ep.b_max_n:.3f} N: flying these"))

    def _segment_extra_ok(self, est: StateEstimate, now_s: float = math.nan) -> bool:
        if self.machine.phase == Phase.LIFTOFF and not self._liftoff_extended and self.vehicle_ref is not None \
                and math.isfinite(now_s):
            # the cable may be longer than configured (by up to its tolerance): climb on once
            self._liftoff_extended = True
            prof = self.mission.profile
            start = np.asarray(self.vehicle_ref.sample(now_s).pos_m, float)
            climb = self.configured.cable_tolerance_frac * self.configured.system.cable_length_m + 0.02
            leg = rest_to_rest(start, start + climb * E3, prof.liftoff_speed_m_s, prof.max_acc_m_s2)
            self.vehicle_ref = ShiftedRef(leg, now_s)
            self.segment_end_s = now_s + leg.duration_s + 2.0
            return False
        if self.machine.phase in (Phase.TAKEOFF, Phase.ASIDE) and self.vehicle_ref is not None:
            ref, t_end, target = self._segment_target
            if ref is not self.vehicle_ref or t_end != self.segment_end_s:  # the end point, sampled once
                target = self.vehicle_ref.sample(self.segment_end_s).pos_m
                self._segment_target = (self.vehicle_ref, self.segment_end_s, target)
            return _norm3(est.vehicle_pos_meas_m - target) < 0.08
        return True

    # ------------------------------------------------------------------------------------
    def _enter(self, phase: Phase, prev: Phase, now_s: float, est: StateEstimate, airborne: bool = False) -> None:
        """Plan the new phase's motion from the current state."""
        m, prof, s = self.mission, self.mission.profile, self.config.system
        d = s.cable_length_m
        P = est.vehicle_pos_meas_m.copy()
        p = est.load_pos_m.copy()
        vmax, amax = prof.max_speed_m_s, prof.max_acc_m_s2
        was_slung = prev in SLUNG_PHASES
        self.segment_end_s = math.inf
        if phase == Phase.TAKEOFF:
            self.vehicle.reset()
            target = np.array([p[0], p[1], p[2] + d - prof.slack_margin_m])
            leg = rest_to_rest(P, target, prof.takeoff_speed_m_s, amax)
            self.vehicle_ref = ShiftedRef(leg, now_s)
            self.segment_end_s = now_s + leg.duration_s
        elif phase == Phase.LIFTOFF:
            start = self.vehicle_ref.sample(now_s).pos_m if self.vehicle_ref is not None else P
            climb = prof.slack_margin_m + prof.liftoff_height_m + 0.05
            leg = rest_to_rest(start, np.asarray(start) + climb * E3, prof.liftoff_speed_m_s, amax)
            self.vehicle_ref = ShiftedRef(leg, now_s)
            self.segment_end_s = now_s + leg.duration_s + 2.0
        elif phase == Phase.SETTLE:
            if prev == Phase.PREFLIGHT:  # hanging start: hold where we are
                if self.vehicle_ref is None:  # not yet held in PREFLIGHT: start the hold here
                    self.vehicle.reset()
                    self.vehicle_ref = HoldReference(P)
                    self._freeze_switch(now_s)  # from the level hold thrust of PREFLIGHT
            # from LIFTOFF the climb segment continues to its (rest) end
        elif phase == Phase.HANDOVER:
            self.tracker.reset()
            self._apply_identification(now_s)
            s = self.config.system
            hold_vehicle = self.vehicle_ref.sample(now_s).pos_m if self.vehicle_ref is not None else P
            self.vehicle_ref = HoldReference(hold_vehicle)
            b0 = -s.vehicle_mass_kg * float(self.vehicle.g.ki_z * self.vehicle.integral[2])
            bound = self.config.estimator_params.bound_n
            self.slung.reset(b_hat_n=min(max(b0, -bound), bound))
            self.load_int_m_s = np.zeros(3)
            self.load_force_int_n = np.zeros(3)
            t_m0 = now_s + prof.handover_blend_s
            self.track_start_s = t_m0
            mission_ref = ShiftedRef(m.reference, t_m0)
            dist = float(np.linalg.norm(mission_ref.sample(t_m0).pos_m - p))
            T = max(prof.blend_in_s, 2.5 * dist / vmax)
            self.load_ref = BlendRef(HoldReference(p), mission_ref, t_m0, T)
        elif phase == Phase.TRACK:
            self.segment_end_s = self.track_start_s + m.track_duration_s
        elif phase == Phase.HOVER:
            last = self.load_ref.sample(now_s)
            self.load_ref = BlendRef(self.load_ref, HoldReference(last.pos_m), now_s, 4.0)
        elif phase == Phase.SETDOWN:
            A = np.array([m.setdown_xy_m[0], m.setdown_xy_m[1], m.floor_z_m + prof.setdown_hover_m])
            low = A.copy()
            low[2] = m.floor_z_m + prof.setdown_low_m
            cur = self.load_ref.sample(now_s)
            dist = float(np.linalg.norm(cur.pos_m - A))
            T_out = max(6.0, 2.5 * dist / vmax + 2.0 * float(np.linalg.norm(cur.vel_m_s)) / amax)
            t2 = now_s + T_out + 1.0
            lower = rest_to_rest(A, low, prof.lower_speed_m_s, amax)
            self.load_ref = _Piecewise([(now_s, BlendRef(self.load_ref, HoldReference(A), now_s, T_out)),
                                        (t2, ShiftedRef(lower, t2))])
            self.segment_end_s = t2 + lower.duration_s + 1.0
        elif phase == Phase.RELEASE:
            self._hand_back(now_s)
            # down until the cable is slack: from wherever the load really is (the soft law may
            # hold it a few cm above its reference when the mass is off), plus the slack margin
            drop = max(prof.setdown_low_m, float(p[2]) - m.floor_z_m) + prof.slack_margin_m + 0.1
            leg = rest_to_rest(P, P - drop * E3, prof.lower_speed_m_s, amax)
            self.vehicle_ref = ShiftedRef(leg, now_s)
            self.segment_end_s = now_s + leg.duration_s + 1.0
        elif phase == Phase.ASIDE:
            target = self._aside_target(P, p)
            leg = rest_to_rest(P, target, prof.takeoff_speed_m_s, amax)
            self.vehicle_ref = ShiftedRef(leg, now_s)
            self.segment_end_s = now_s + leg.duration_s
        elif phase in (Phase.LAND, Phase.FAILSAFE_LAND):
            if was_slung or prev == Phase.HANDOVER:
                self._hand_back(now_s)
            elif phase == Phase.FAILSAFE_LAND:
                self._freeze_switch(now_s)
            self._plan_descent(now_s, P)
        elif phase == Phase.HOLD:
            if was_slung:
                self._hand_back(now_s)
            self.vehicle_ref = HoldReference(P)

    def _set_model_input(self, status: VehicleStatus, est: StateEstimate, q, thrust_norm: float) -> None:
        """Give the estimator the accelerations the sent command implies until the next step
        (:func:`app.core.state_estimator.model_accelerations`): thrust from the thrust model
        plus b_hat along the *current* body z axis (so the attitude loop's lag is in it), and
        the external force the horizontal integral has learned (-F_I)."""
        c, s = self.config, self.config.system
        if status.landed or not status.armed or not (est.vehicle_ok and est.load_ok):
            self.estimator.set_model_acceleration(None, None)
            return
        U = thrust_force_n(thrust_norm, c.thrust_model) + self.slung.b_hat_n
        # the horizontal integral force is the flight code's estimate of the steady external
        # force on the vehicle (wind): F_I ~ -F_ext once settled, so the model carries -F_I
        w, x, y, z = (float(c) for c in q)  # body z axis in world: quat_to_rotmat(q)[:, 2]
        F = U * np.array((2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y))) - self.load_force_int_n
        floor = self.mission.floor_z_m
        on_floor = float(est.load_pos_m[2]) < floor + 0.01
        # the measured cable length once known (SETTLE on); before, a load off the floor on a
        # cable no shorter than the tolerance allows is taken as hanging
        d_id = self._cable_length_id_m
        if math.isfinite(d_id):
            d, taut = d_id, est.cable_dist_m > d_id - 0.01 and not on_floor
        else:
            d_min = self.configured.system.cable_length_m * (1.0 - self.configured.cable_tolerance_frac)
            d = s.cable_length_m
            taut = est.cable_dist_m > min(d, d_min) - 0.01 and float(est.load_pos_m[2]) > floor + 0.03 \
                if est.cable_dist_m < d - 0.01 else not on_floor
        aV, al = model_accelerations(F, s.vehicle_mass_kg, s.load_mass_kg, d, est.cable_dir,
                                     est.cable_rate_rad_s, est.vehicle_vel_meas_m_s, est.load_vel_m_s, taut, on_floor,
                                     c.drag_ff_vehicle_n_s_m, c.drag_ff_load_n_s_m, s.gravity_m_s2)
        if all_finite(aV) and all_finite(al):
            self.estimator.set_model_acceleration(aV, al)
        else:
            self.estimator.set_model_acceleration(None, None)

    def _plan_descent(self, now_s: float, P: np.ndarray) -> None:
        """Vertical descent from P [m] to below the floor (landed ends it); none without a
        pose (the command is then open-loop and the descent is planned once it is tracked)."""
        if not all_finite(P):
            self.vehicle_ref = None
            return
        prof = self.mission.profile
        target = np.array([P[0], P[1], self.mission.floor_z_m - 0.05])
        self.vehicle_ref = ShiftedRef(rest_to_rest(P, target, prof.land_speed_m_s, prof.max_acc_m_s2), now_s)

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
        target = self._aside_target(P, p)
        leg1 = rest_to_rest(P, target, prof.takeoff_speed_m_s, prof.max_acc_m_s2)
        t1 = now_s + leg1.duration_s
        leg2 = rest_to_rest(target, np.array([target[0], target[1], m.floor_z_m - 0.05]), prof.land_speed_m_s,
                            prof.max_acc_m_s2)
        self.vehicle_ref = _Piecewise([(now_s, ShiftedRef(leg1, now_s)), (t1, ShiftedRef(leg2, t1))])
        self._fs_aside_planned = True

    def _aside_target(self, P: np.ndarray, p: np.ndarray) -> np.ndarray:
        """Where the vehicle goes beside the set-down load [m, world]: ``aside_m`` from the
        load, horizontally away from it along the vehicle's offset (x if the vehicle is within
        5 cm of straight above), at ``aside_height_m`` above the floor."""
        m, prof = self.mission, self.mission.profile
        h = P[:2] - p[:2]
        u = h / np.linalg.norm(h) if np.linalg.norm(h) > 0.05 else np.array([1.0, 0.0])
        return np.array([p[0] + prof.aside_m * u[0], p[1] + prof.aside_m * u[1], m.floor_z_m + prof.aside_height_m])

    def _freeze_switch(self, now_s: float) -> None:
        if self.last_force_n is not None and all_finite(self.last_force_n):
            self.switch_t0_s, self.switch_force_n = now_s, self.last_force_n.copy()

    def _hand_back(self, now_s: float) -> None:
        """Slung-load -> vehicle-only: pre-load the integral with b_hat, blend from the last force."""
        M = self.config.system.vehicle_mass_kg
        ki_z = self.vehicle.g.ki_z
        integ = np.zeros(3)
        if ki_z > 0 and self.config.controller == "slung":
            integ[2] = -self.slung.b_hat_n / (M * ki_z)
        elif self.config.controller in ("baseline", "shaped"):
            # the tracker's integral acts on (M + m)(a + g); the vehicle cascade's on M (a + g)
            s = self.config.system
            integ = self.tracker.integral * ((M + s.load_mass_kg) / M)
        self.vehicle.reset(integ)
        self._freeze_switch(now_s)

    # ------------------------------------------------------------------------------------
    def _taut_fraction(self, est: StateEstimate) -> float:
        """Share of the load weight on the cable: the smaller of the geometric estimate (0
        below |P - p| = d - 5 cm, 1 at d) and the height estimate (0 with the load on the
        floor, 1 from 3 cm above it), so a load that touches down stops being carried at once
        (otherwise the vehicle, suddenly m g lighter, jumps and lifts it again)."""
        if not (math.isfinite(est.cable_dist_m) and est.load_ok):
            return 1.0
        # the identified length once measured; before, the shortest the tolerance allows (a
        # load off the floor hangs on a taut cable: the height estimate decides there)
        d = self._cable_length_id_m if math.isfinite(self._cable_length_id_m) else \
            self.configured.system.cable_length_m * (1.0 - self.configured.cable_tolerance_frac)
        f_geom = (est.cable_dist_m - (d - 0.05)) / 0.05

        f_height = (float(est.load_pos_m[2]) - self.mission.floor_z_m) / 0.03
        return min(max(min(f_geom, f_height), 0.0), 1.0)

    def _vehicle_force(self, now_s, dt, est: StateEstimate, ref=None, ref_offset=None, taut=None, damp=True):
        ref = ref if ref is not None else self.vehicle_ref
        if ref is None:
            ref = HoldReference(est.vehicle_pos_meas_m)
            self.vehicle_ref = ref
        r = ref.sample(now_s)
        pos = np.asarray(r.pos_m) + (ref_offset if ref_offset is not None else 0.0)
        f = self._taut_fraction(est) if taut is None else taut
        rel = est.load_vel_m_s - est.vehicle_vel_meas_m_s if (damp and est.load_ok and f >= 1.0) else None
        return self.vehicle.step(dt, est.vehicle_pos_meas_m, est.vehicle_vel_meas_m_s, pos, r.vel_m_s, r.acc_m_s2,
                                 f, acc_m_s2=est.vehicle_acc_m_s2, swing_rel_vel_m_s=rel,
                                 swing_damping_1_s=self.config.swing_damping_1_s)

    def _tracker_force(self, now_s, dt, est: StateEstimate):
        """The baseline's / shaped comparison's command in the slung-load phases: the PX4
        cascade (:data:`PX4_BASELINE_GAINS`, hover thrust with the load) flying the vehicle at
        ``p* + d e3`` (baseline) or at ``p_s + d n*(p_s'')`` with p_s the ZV-shaped load
        reference (shaped, :mod:`app.core.shaper`)."""
        s = self.config.system
        if self.config.controller == "shaped":
            if self._shaped_src is not self.load_ref:
                self._shaped_src = self.load_ref
                self._shaped_ref = CableFeedForwardRef(ShapedRef(self.load_ref, self._shaper), s.cable_length_m,
                                                       s.gravity_m_s2)
            r = self._shaped_ref.sample(now_s)
            pos = r.pos_m
        else:
            r = self.load_ref.sample(now_s)
            pos = np.asarray(r.pos_m) + s.cable_length_m * E3
        return self.tracker.step(dt, est.vehicle_pos_meas_m, est.vehicle_vel_meas_m_s, pos, r.vel_m_s, r.acc_m_s2,
                                 1.0, acc_m_s2=est.vehicle_acc_m_s2, hover_with_load=True)

    def _integral_shifted(self, ref: RefSample, est: StateEstimate, dt: float, ph: Phase) -> RefSample:
        """Reference shifted by the slow horizontal integral (see FlightConfig)."""
        c = self.config
        self._int_prev = self.load_int_m_s.copy()
        if c.load_integral_1_s <= 0.0:
            return ref
        e = np.asarray(est.load_pos_m) - np.asarray(ref.pos_m)
        e[2] = 0.0
        if ph != Phase.HANDOVER and all_finite(e):
            lim = c.load_integral_max_m / c.load_integral_1_s
            self.load_int_m_s = np.clip(self.load_int_m_s + e * dt, -lim, lim)
        shift = -c.load_integral_1_s * self.load_int_m_s
        shift_rate = -c.load_integral_1_s * e if ph != Phase.HANDOVER else np.zeros(3)
        return RefSample(np.asarray(ref.pos_m) + shift, np.asarray(ref.vel_m_s) + shift_rate, ref.acc_m_s2,
                         ref.jerk_m_s3, ref.snap_m_s4)

    def _force_integral_step(self, ref: RefSample, est: StateEstimate, dt: float, ph: Phase) -> None:
        """Advance the horizontal integral force F_I [N, world] (see FlightConfig); the caller
        restores ``_fint_prev`` when the law saturates (anti-windup)."""
        c = self.config
        self._fint_prev = self.load_force_int_n  # never modified in place: replaced below
        k = c.load_force_integral_n_m_s
        if k <= 0.0 or ph == Phase.HANDOVER:
            return
        p, r = est.load_pos_m, ref.pos_m
        e0, e1 = float(p[0]) - float(r[0]), float(p[1]) - float(r[1])
        if math.isfinite(e0) and math.isfinite(e1):
            lim = c.load_force_integral_max_n
            f0, f1, f2 = (float(x) for x in self.load_force_int_n)
            self.load_force_int_n = np.array((min(max(f0 - k * e0 * dt, -lim), lim),
                                              min(max(f1 - k * e1 * dt, -lim), lim), min(max(f2, -lim), lim)))

    def _drag_compensated(self, ref: RefSample) -> RefSample:
        """The law's reference with the load's drag folded into its acceleration:
        ``g(t) = g e3 + p*'' + (c_l/m) p*'`` (and its derivatives), so that at the equilibrium
        the cable supplies ``m (g e3 + p*'') + c_l p*'`` and the load follows p* despite the
        drag (which the law, with its soft gains, would otherwise leave as an error ~ F/(0.2 m)).
        The input map then asks ``(M+m)(c_l/m) p*'`` more thrust, of which only ``c_l p*'`` is
        needed: the caller subtracts ``M (c_l/m) p*'`` from the thrust vector."""
        k = self.config.drag_ff_load_n_s_m / self.config.system.load_mass_kg
        if k == 0.0:
            return ref
        return RefSample(ref.pos_m, ref.vel_m_s, np.asarray(ref.acc_m_s2) + k * np.asarray(ref.vel_m_s),
                         np.asarray(ref.jerk_m_s3) + k * np.asarray(ref.acc_m_s2),
                         np.asarray(ref.snap_m_s4) + k * np.asarray(ref.jerk_m_s3))

    def _attitude(self, F: np.ndarray, q, yaw, rdot=None):
        """Attitude layer on a thrust vector F [N, world]. ``rdot``: feed-forward rate of the
        thrust direction [1/s]; none for the vehicle-only cascade (like PX4's, whose attitude
        loop has no such feed-forward: differencing a noisy direction would only add noise)."""
        U = _norm3(F)
        c = self.config
        return attitude_setpoint(U, F / U, yaw, q, c.attitude_gains, c.limits, c.thrust_model,
                                 np.zeros(3) if rdot is None else rdot)

    def _command(self, ph: Phase, now_s, dt, est: StateEstimate, q, yaw, airborne: bool = False) -> dict:
        c = self.config
        out: dict = {"numeric_ok": True}
        if ph in (Phase.PREFLIGHT, Phase.DONE, Phase.REFUSED):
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
            # no pose: the autopilot is asked to land (Action.LAND); until it takes over,
            # level attitude at 90 % of the nominal hover thrust (a slow open-loop descent)
            F = 0.9 * c.system.hover_thrust_n * E3
            att = self._attitude(F, q, yaw, rdot=np.zeros(3))
            return {**out, "rate": att.rate_sp_frd_rad_s, "thrust_norm": att.thrust_norm, "source": "open-loop",
                    "thrust_n": float(F[2])}
        slung_phase = ph in SLUNG_PHASES
        F_slung = None
        if slung_phase:
            ref = self.load_ref.sample(now_s)
            out["load_ref"] = ref
            if c.controller == "slung":
                try:
                    ref_law = self._integral_shifted(self._drag_compensated(ref), est, dt, ph)
                    self._force_integral_step(ref, est, dt, ph)
                    fo = self.slung.step(dt, est.load_pos_m, est.load_vel_m_s, est.vehicle_pos_m, est.vehicle_vel_m_s,
                                         q, ref_law, yaw)
                    if fo.thrust_limited or fo.tilt_limited:  # anti-windup: undo this step's integration
                        self.load_int_m_s = self._int_prev
                        self.load_force_int_n = self._fint_prev
                    F_slung = fo.thrust_sent_n * fo.thrust_dir_sent_world
                    # vehicle drag where the thrust acts; the load-drag term of the law's
                    # reference is taken back out of the vehicle's share (see _drag_compensated)
                    k_l = c.drag_ff_load_n_s_m / c.system.load_mass_kg
                    drag_ff = c.drag_ff_vehicle_n_s_m * est.vehicle_vel_m_s - c.system.vehicle_mass_kg * k_l * np.asarray(ref.vel_m_s)
                    F_slung = F_slung + drag_ff + self.load_force_int_n
                    drag_ff = drag_ff + self.load_force_int_n   # anything added to U r: attitude recomputed below
                    out["tension_cmd_n"] = c.system.load_mass_kg * fo.control.tension_input
                    out["ux_norm_n"] = fo.control.ux_norm_n
                    if fo.thrust_limited or fo.tilt_limited:
                        what = " and ".join(w for w, f in (("thrust", fo.thrust_limited), ("tilt", fo.tilt_limited)) if f)
                        out["violation"] = (f"{what} limited (law asks U = {fo.control.thrust_n:.2f} N; "
                                            f"sent tilt {math.degrees(fo.tilt_rad):.1f} deg)")
                    if ph != Phase.HANDOVER:
                        self.last_force_n = F_slung
                        if not drag_ff.any():
                            return {**out, "rate": fo.rate_sp_frd_rad_s, "thrust_norm": fo.thrust_norm, "source": "slung",
                                    "thrust_n": fo.thrust_sent_n, "alpha": 1.0}
                        att = self._attitude(F_slung, q, yaw, self.slung.thrust_dir_rate_world_1_s)
                        return {**out, "rate": att.rate_sp_frd_rad_s, "thrust_norm": att.thrust_norm, "source": "slung",
                                "thrust_n": _norm3(F_slung), "alpha": 1.0}
                except ControllerFault as exc:
                    out["numeric_ok"] = False
                    out["fault"] = str(exc)
                    F_slung = None
            else:  # baseline / shaped: the PX4 cascade with the load in its hover thrust
                vc = self._tracker_force(now_s, dt, est)
                F_slung = vc.force_world_n
                out["ux_norm_n"] = vc.thrust_n
                if ph != Phase.HANDOVER:
                    att = self._attitude(F_slung, q, yaw)
                    self.last_force_n = F_slung
                    return {**out, "rate": att.rate_sp_frd_rad_s, "thrust_norm": att.thrust_norm, "source": c.controller,
                            "thrust_n": vc.thrust_n, "alpha": 1.0}
        if ph == Phase.HANDOVER:
            t0 = self.machine.since_s if self.machine.since_s is not None else now_s
            alpha = _smooth((now_s - t0) / self.mission.profile.handover_blend_s)
            vc = self._vehicle_force(now_s, dt, est, taut=1.0)
            F_v = vc.force_world_n
            if F_slung is None:  # fault: keep the vehicle-only command; the machine fails safe
                F, alpha = F_v, 0.0
            else:
                F = (1.0 - alpha) * F_v + alpha * F_slung
            rdot = alpha * self.slung.thrust_dir_rate_world_1_s if F_slung is not None else None
            att = self._attitude(F, q, yaw, rdot)
            self.last_force_n = F
            return {**out, "rate": att.rate_sp_frd_rad_s, "thrust_norm": att.thrust_norm, "source": "blend",
                    "thrust_n": _norm3(F), "alpha": alpha}
        # vehicle-only phases (and a slung phase whose law just failed)
        vc = self._vehicle_force(now_s, dt, est)
        F = vc.force_world_n
        if math.isfinite(self.switch_t0_s) and self.switch_force_n is not None:
            a = _smooth((now_s - self.switch_t0_s) / c.switch_blend_s)
            F = (1.0 - a) * self.switch_force_n + a * F
            if a >= 1.0:
                self.switch_t0_s, self.switch_force_n = math.nan, None
        if not all_finite(F):
            out["numeric_ok"] = False
            F = self._hold_force_n(est)
        att = self._attitude(F, q, yaw)
        self.last_force_n = F
        return {**out, "rate": att.rate_sp_frd_rad_s, "thrust_norm": att.thrust_norm, "source": "vehicle",
                "thrust_n": _norm3(F)}
