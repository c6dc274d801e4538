"""What the flight computer is told: the flight tuning constants (:data:`FLIGHT_GAINS`,
:data:`FLIGHT_ESTIMATOR`, :data:`FLIGHT_MODEL_JERK_PSD`), the :class:`Controller` choice and the
:class:`FlightConfig` (the nominal model, the limits, the beyond-paper add-ons' gains), with the
estimator's derived prior bound :func:`derived_b_max_n`. A bad value raises
:class:`app.core.errors.ConfigurationError` naming the field."""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

from app.core.attitude_prediction import RATE_LAG_S
from app.core.envelope import DEFAULT_MARGIN
from app.core.errors import ConfigurationError
from app.core.drag_estimator import DragEstimatorParams
from app.core.force_estimator import WIND_BOUND_M_S, ForceEstimatorParams, derived_d_max_n
from app.core.health import HealthBounds
from app.core.path_adaptation import PathAdaptationParams
from app.core.hover_thrust import HOVER_THRUST_TOLERANCE_FRAC
from app.core.identification import MASS_ID_ACCURACY_FRAC
from app.core.params import (AttitudeGains, BacksteppingGains, EstimatorParams, SystemParams,
                             ThrustModelParams, VehicleLimits)
from app.core.state_estimator import EstimatorConfig
from app.core.validation import check_number
from app.core.vehicle_control import VehicleGains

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
#: The stated tracking bound of a flight [m]: the tracked point's error (the load's, or a bare
#: vehicle's own, from the flight code's estimate against its reference) above it during TRACK
#: for :data:`TRACKING_ERROR_PERSIST_S` is a bounds violation, and the flight is not completed
#: (``FlightComputer.bounds_violation``).
MAX_TRACKING_ERROR_M = 0.1
#: How far the vehicle's true mass and its thrust curve may be from the configured ones when it
#: was not weighed by the take-off's hover-thrust check (a hanging start) [fraction of M, of the
#: hover thrust]: the estimator's bound covers them (FlightConfig.vehicle_mass_tolerance_frac,
#: thrust_curve_tolerance_frac).
VEHICLE_MASS_TOLERANCE_FRAC = 0.15
#: The adaptive feed-forward along the path, by default (FlightConfig.path_adaptation_rate_1_s) [1/s]
PATH_ADAPTATION_RATE_1_S = 0.2
#: The horizontal force estimate's gains as measured (docs/disturbances.md): off by default
#: until its real-time behaviour is established (FlightConfig(**FORCE_ESTIMATE_GAINS) flies it)
FORCE_ESTIMATE_GAINS = {"force_estimate_gain": 0.3, "force_estimate_rate_1_s": 50.0}
TRACKING_ERROR_PERSIST_S = 1.0


class Controller(str, Enum):
    """The controllers a mission can be flown with (:attr:`FlightConfig.controller`). A ``str``
    enum: each member equals its text (``Controller.SLUNG == "slung"``), so TOML, the command
    line, JSON and logs keep the same words."""

    SLUNG = "slung"        # the paper's slung-load law (app.core.controller)
    BASELINE = "baseline"  # the load-unaware PX4 cascade (app.core.vehicle_control)
    SHAPED = "shaped"      # that cascade on the ZV-shaped load reference (app.core.shaper)

    def __str__(self) -> str:
        return self.value

    @property
    def is_cascade(self) -> bool:
        """True for the vehicle-only cascades (no slung-load law, no law scales)."""
        return self is not Controller.SLUNG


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
    reference acceleration (:func:`app.core.flight_addons.drag_compensated`); a bare
    vehicle's cascade adds ``c_V (V + tau a_ref)`` (:mod:`app.core.bare_flight`).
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
    ``b_max = g (dM + load_mass_uncertainty_frac m) + b_dist`` [N],
    with ``b_dist = thrust_disturbance_bound_n`` (None: ``estimator_params.b_max_n``, 0.25 N)
    the stated bound of the thrust disturbance and m the mass flown (identified or
    configured). ``dM = vehicle_mass_uncertainty_kg``; None (default): 0 once the take-off's
    hover-thrust check has weighed the vehicle (its thrust ratio k carries the vehicle's mass
    error, and the thrust model flown is scaled by it), else ``vehicle_mass_tolerance_frac``
    (0.15) of the configured M, plus ``thrust_curve_tolerance_frac`` (0.15) of the hover
    thrust for the thrust curve's error: a hanging start cannot weigh the vehicle apart from
    its load, and a vehicle 15 % heavier than configured makes b_hat carry 2.1 N, a thrust
    curve 15 % off another 2.3 N. ``load_mass_uncertainty_frac`` is what remains unknown of the load mass; None
    (default): the identification's accuracy
    (:data:`app.core.identification.MASS_ID_ACCURACY_FRAC`, 0.1) when the mass was measured
    (floor start), else ``load_mass_tolerance_frac`` (0.4): a mass flown unmeasured (hanging
    start, identification off) is only known to be within what the configuration is trusted
    to. A b_hat past b_max means the errors exceed what was stated: it is
    flagged in the telemetry (``b_saturated``) and as an event, and held for
    ``saturation_persist_s`` (2 s) it is a failed check (HOLD, then land).

    Horizontal force estimate (beyond the paper, :mod:`app.core.force_estimator`,
    docs/disturbances.md), off by default (both gains 0: the flight is the one without it; the
    values measured, :data:`FORCE_ESTIMATE_GAINS`, bias b_hat on paper-circle past its 10 %
    target on the mocap attitude the observer needs in real time): ``force_estimate_gain`` (k_d, the
    Lyapunov-gradient term, 0.3), ``force_estimate_rate_1_s`` (gamma, the rate at which d_hat
    follows the force observer, 50 1/s),
    ``force_observer_rate_1_s`` (the observer's triple pole, 12 1/s: faster follows gusts
    closer, and passes more mocap position noise), and the box ``d_max = c_V
    wind_bound_m_s + horizontal_force_bound_n`` (3 m/s, 0.1 N) per horizontal axis.

    attitude_rate_lag_s: how late the autopilot's rate loop follows a body-rate setpoint [s]
    (its response, motors included): the mocap attitude, ``vehicle_age_s`` old at the tick, is
    turned by the rates commanded over that age, this much earlier
    (:mod:`app.core.attitude_prediction`; 0.02 s fits the bench's PX4 rate loop; identify the
    vehicle's own from a rate step before flight; ``[flight] attitude_rate_lag_s``); a floor start
    measures it on take-off and flies the measured value instead.
    identify_inner_loop: on take-off (floor start, cable slack) excite the rate loop with small
    body-rate doublets and fit its lag and delay (:mod:`app.core.inner_loop_takeoff`); the
    slung-load law then flies the attitude gain, law time scale and prediction lag fitted to it
    (:func:`app.core.inner_loop_id.fit_inner_loop_law`), or the load is not lifted when no safe
    fit exists. A hanging start with ``identify_inner_loop_hanging`` (off by default; ``[flight]
    identify_inner_loop_hanging``, which the campaign over vehicles flies) flies the same doublets
    in its SETTLE hold with the load hanging, the hand-over waits for the fit, and no safe fit
    lands (the load set down first); with it off the configured values are flown.
    Hover-thrust check on take-off (:mod:`app.core.hover_thrust`, ``hover_thrust_check``, on by
    default): while the cable is slack (TAKEOFF of a floor start; a bare vehicle: TAKEOFF, or
    from the start when it starts hovering) the flight code measures the ratio k of the force
    the vehicle makes to the configured thrust model's, ``M (a_z + g) + c_V V_z = k F(u) cos(tilt)``.
    The take-off does not go on (no lift-off, no tracking) until it has converged (samples over
    1 s, std(k) <= 1 %); beyond ``hover_thrust_tolerance_frac`` (0.4: a vehicle 15 % heavy on a thrust curve 15 % weak is k = 0.85/1.15 = 0.74) of 1, or not converged
    ``hover_thrust_timeout_s`` (10 s) after the take-off's climb, the flight lands
    (FAILSAFE_LAND; a slung flight never lifts the load) with both figures in the reason; within
    it the thrust model flown is the configured one scaled by k (``thrust_max_n * k``; the
    configured ``thrust_model`` stays in ``FlightComputer.configured``). A bare vehicle keeps
    measuring k with a forgetting time constant ``hover_thrust_tracking_tau_s`` (30 s; the
    battery sags) and flies the latest value. A slung hanging start cannot measure it (the load
    is on the cable): the configured model is flown and b_hat removes the error.
    max_tracking_error_m, tracking_error_persist_s: the flight's stated tracking bound
    (:data:`MAX_TRACKING_ERROR_M`): the tracked point's estimated error above it during TRACK
    for that long is recorded as a bounds violation (``bounds_violation``); such a flight is
    not completed.
    watchdog: the flight's stated health bounds and the watchdog that acts on them
    (:class:`app.core.health.HealthBounds`: the load's swing from its equilibrium direction,
    10 deg for 0.5 s; the load error's rms over 2 s, 0.1 m; a sustained oscillation of the
    commanded roll/pitch rates or of the cable angle; in a slung-load phase a trip is HOLD,
    then land ``hold_s`` later; ``enabled = False`` records without acting). A flight that left
    any of them, even for one step, is not completed (``bounds_violation``).
    has_load: False for a bare vehicle (no load on the cable: tuning, hover checks): the
    vehicle itself is the tracked point, flown by the vehicle-only PX4-like cascade
    (:mod:`app.core.bare_flight`, made by :func:`app.core.flight.make_flight_computer`);
    ``system``'s load mass and cable length, the law's gains, the estimator of b, the
    identification and the load and cable failsafes are not used.
    """

    system: SystemParams = SystemParams()
    gains: BacksteppingGains = FLIGHT_GAINS
    estimator_params: EstimatorParams = FLIGHT_ESTIMATOR
    limits: VehicleLimits = VehicleLimits()
    thrust_model: ThrustModelParams = ThrustModelParams()
    attitude_gains: AttitudeGains = AttitudeGains()
    estimator: EstimatorConfig | None = None
    vehicle_gains: VehicleGains = VehicleGains()
    controller: Controller = Controller.SLUNG
    switch_blend_s: float = 0.3
    drag_ff_vehicle_n_s_m: float = 0.0
    drag_ff_load_n_s_m: float = 0.0
    swing_damping_1_s: float = 2.5
    load_integral_1_s: float = 0.0
    load_integral_max_m: float = 1.0
    load_force_integral_n_m_s: float = 1.5
    load_force_integral_max_n: float = 1.0
    force_estimate_gain: float = 0.0
    force_estimate_rate_1_s: float = 0.0
    force_observer_rate_1_s: float = 12.0
    drag_estimate: bool = True
    drag_estimate_max_n_s_m: float = 1.5
    drag_estimate_min_speed_m_s: float = 0.05
    path_adaptation_rate_1_s: float = PATH_ADAPTATION_RATE_1_S
    wind_bound_m_s: float = WIND_BOUND_M_S
    horizontal_force_bound_n: float = 0.1
    identify_load: bool = True
    cable_tolerance_frac: float = 0.25
    load_mass_tolerance_frac: float = 0.4
    load_mass_uncertainty_frac: float | None = None
    vehicle_mass_uncertainty_kg: float | None = None
    vehicle_mass_tolerance_frac: float = VEHICLE_MASS_TOLERANCE_FRAC
    thrust_curve_tolerance_frac: float = VEHICLE_MASS_TOLERANCE_FRAC
    thrust_disturbance_bound_n: float | None = None
    saturation_persist_s: float = 2.0
    law_scale_fit: bool = True
    law_scale_margin: float = DEFAULT_MARGIN
    has_load: bool = True
    attitude_rate_lag_s: float = RATE_LAG_S
    hover_thrust_check: bool = True
    identify_inner_loop: bool = True
    identify_inner_loop_hanging: bool = False
    hover_thrust_tolerance_frac: float = HOVER_THRUST_TOLERANCE_FRAC
    hover_thrust_timeout_s: float = 10.0
    hover_thrust_tracking_tau_s: float = 30.0
    max_tracking_error_m: float = MAX_TRACKING_ERROR_M
    tracking_error_persist_s: float = TRACKING_ERROR_PERSIST_S
    watchdog: HealthBounds = HealthBounds()

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "controller", Controller(self.controller))
        except ValueError:
            raise ConfigurationError(f"FlightConfig.controller must be one of {', '.join(c.value for c in Controller)}, "
                                     f"got {self.controller!r}") from None
        if not isinstance(self.watchdog, HealthBounds):
            raise ConfigurationError(f"FlightConfig.watchdog must be a HealthBounds, got {self.watchdog!r}")
        for k in ("has_load", "hover_thrust_check", "identify_inner_loop", "identify_inner_loop_hanging",
                  "drag_estimate"):
            if not isinstance(getattr(self, k), bool):
                raise ConfigurationError(f"FlightConfig.{k} must be true or false, got {getattr(self, k)!r}")
        try:
            self._check_numbers()
        except ValueError as exc:
            raise ConfigurationError(str(exc)) from None

    def _check_numbers(self) -> None:
        check_number("FlightConfig.law_scale_margin", self.law_scale_margin, lo=0.0, hi=0.5, lo_open=False)
        check_number("FlightConfig.switch_blend_s", self.switch_blend_s, lo=0.0)
        check_number("FlightConfig.attitude_rate_lag_s", self.attitude_rate_lag_s, lo=0.0, hi=0.2, lo_open=False)
        check_number("FlightConfig.hover_thrust_tolerance_frac", self.hover_thrust_tolerance_frac, lo=0.0, hi=1.0)
        for k in ("hover_thrust_timeout_s", "hover_thrust_tracking_tau_s", "max_tracking_error_m"):
            check_number(f"FlightConfig.{k}", getattr(self, k), lo=0.0)
        check_number("FlightConfig.tracking_error_persist_s", self.tracking_error_persist_s, lo=0.0, lo_open=False)
        check_number("FlightConfig.force_observer_rate_1_s", self.force_observer_rate_1_s, lo=0.0)
        check_number("FlightConfig.drag_estimate_min_speed_m_s", self.drag_estimate_min_speed_m_s, lo=0.0)
        check_number("FlightConfig.drag_estimate_max_n_s_m", self.drag_estimate_max_n_s_m, lo=0.0)
        check_number("FlightConfig.path_adaptation_rate_1_s", self.path_adaptation_rate_1_s, lo=0.0, hi=5.0,
                     lo_open=False)
        if self.drag_estimate and self.drag_ff_vehicle_n_s_m > self.drag_estimate_max_n_s_m:
            raise ValueError(f"FlightConfig.drag_ff_vehicle_n_s_m = {self.drag_ff_vehicle_n_s_m:g} N s/m is above "
                             f"drag_estimate_max_n_s_m = {self.drag_estimate_max_n_s_m:g} N s/m, the largest the "
                             f"in-flight drag estimate may reach: raise the bound or lower the drag")
        for k in ("drag_ff_vehicle_n_s_m", "drag_ff_load_n_s_m", "swing_damping_1_s", "load_integral_1_s",
                  "load_integral_max_m", "load_force_integral_n_m_s", "load_force_integral_max_n",
                  "vehicle_mass_tolerance_frac", "thrust_curve_tolerance_frac", "force_estimate_gain", "force_estimate_rate_1_s", "wind_bound_m_s",
                  "horizontal_force_bound_n"):
            check_number(f"FlightConfig.{k}", getattr(self, k), lo=0.0, lo_open=False)
        for k in ("cable_tolerance_frac", "load_mass_tolerance_frac", "saturation_persist_s"):
            check_number(f"FlightConfig.{k}", getattr(self, k), lo=0.0)
        if self.vehicle_mass_uncertainty_kg is not None:
            check_number("FlightConfig.vehicle_mass_uncertainty_kg", self.vehicle_mass_uncertainty_kg, lo=0.0,
                         lo_open=False)
        if self.load_mass_uncertainty_frac is not None:
            check_number("FlightConfig.load_mass_uncertainty_frac", self.load_mass_uncertainty_frac, lo=0.0,
                         lo_open=False)
        if self.thrust_disturbance_bound_n is not None:
            check_number("FlightConfig.thrust_disturbance_bound_n", self.thrust_disturbance_bound_n, lo=0.0)


def derived_b_max_n(config: FlightConfig, load_mass_kg: float | None = None, measured: bool = False,
                    vehicle_weighed: bool = False) -> float:
    """The projection's prior bound b_max [N] from the stated uncertainties (FlightConfig):
    ``g (dM + frac m) + b_dist``, m the load mass flown (default: the configured one),
    ``measured``: m was identified from the thrust (it picks the default ``frac``);
    ``vehicle_weighed``: the take-off's hover-thrust check measured the vehicle's thrust ratio
    k, which carries its mass and thrust-curve errors (it picks the default ``dM``: 0, else
    ``vehicle_mass_tolerance_frac M``, and then also adds the thrust curve's error at hover,
    ``thrust_curve_tolerance_frac (M + m) g``)."""
    s = config.system
    dM = config.vehicle_mass_uncertainty_kg
    curve_n = 0.0
    if dM is None:
        dM = 0.0 if vehicle_weighed else config.vehicle_mass_tolerance_frac * s.vehicle_mass_kg
        if not vehicle_weighed:
            m_flown = s.load_mass_kg if load_mass_kg is None else load_mass_kg
            curve_n = config.thrust_curve_tolerance_frac * (s.vehicle_mass_kg + m_flown) * s.gravity_m_s2
    m = s.load_mass_kg if load_mass_kg is None else load_mass_kg
    frac = config.load_mass_uncertainty_frac
    if frac is None:
        frac = MASS_ID_ACCURACY_FRAC if measured else config.load_mass_tolerance_frac
    b_dist = config.estimator_params.b_max_n if config.thrust_disturbance_bound_n is None \
        else config.thrust_disturbance_bound_n
    return s.gravity_m_s2 * (dM + frac * m) + b_dist + curve_n


def drag_estimator_params(config: FlightConfig) -> DragEstimatorParams:
    """The in-flight drag estimate's rate and box (:mod:`app.core.drag_estimator`)."""
    return DragEstimatorParams(enabled=config.drag_estimate, min_speed_m_s=config.drag_estimate_min_speed_m_s,
                               max_n_s_m=config.drag_estimate_max_n_s_m)


def path_adaptation_params(config: FlightConfig) -> PathAdaptationParams:
    """The adaptive feed-forward along the path (:mod:`app.core.path_adaptation`): rate
    ``path_adaptation_rate_1_s``; its clamps: the drag coefficient's residual the in-flight
    estimate may leave (a third of ``drag_estimate_max_n_s_m``) and the mass-like error of the
    stated tolerances, ``(vehicle_mass_tolerance_frac + thrust_curve_tolerance_frac) (M+m)``."""
    s = config.system
    return PathAdaptationParams(
        rate_1_s=config.path_adaptation_rate_1_s, alpha_max_n_s_m=config.drag_estimate_max_n_s_m / 3.0,
        beta_max_kg=(config.vehicle_mass_tolerance_frac + config.thrust_curve_tolerance_frac)
        * (s.vehicle_mass_kg + s.load_mass_kg))


def force_estimate_flown(config: FlightConfig) -> bool:
    """The horizontal force estimate is flown: on (:attr:`ForceEstimatorParams.enabled`) and flown
    by the slung-load law (the comparison cascades do not fly it)."""
    return config.controller is Controller.SLUNG and force_estimator_params(config).enabled


def force_estimator_params(config: FlightConfig) -> ForceEstimatorParams:
    """The horizontal force estimate's gains and box (:mod:`app.core.force_estimator`): gain
    ``force_estimate_gain``, half-width ``d_max = c_V w_max + F_extra`` from the stated wind
    bound ``wind_bound_m_s``, the vehicle's drag ``drag_ff_vehicle_n_s_m`` and the stated other
    horizontal force ``horizontal_force_bound_n``."""
    d_max = derived_d_max_n(config.drag_ff_vehicle_n_s_m, config.wind_bound_m_s, config.horizontal_force_bound_n)
    return ForceEstimatorParams(k_d=config.force_estimate_gain, gamma_1_s=config.force_estimate_rate_1_s,
                                observer_rate_1_s=config.force_observer_rate_1_s, d_max_n=d_max)
