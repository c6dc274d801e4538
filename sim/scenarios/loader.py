"""Scenarios for the closed-loop runner: a built-in name or a TOML file, validated.

A scenario file has these tables (every one optional except ``[mission]``); each key with
what it is, its unit, default and bounds is in the key tables below (:data:`SCENARIO_KEYS`,
:data:`FLIGHT_KEYS`, :data:`GAIN_KEYS`, :data:`ESTIMATOR_KEYS`, :data:`LIMIT_KEYS`,
:data:`WATCHDOG_KEYS`, :data:`BATTERY_KEYS`, :data:`LINK_KEYS`, :data:`MONTECARLO_KEYS`),
which the parser reads through, and in ``docs/reference/configuration.md``, generated from them:

* ``[scenario]``: the simulated start (``initial`` = ``"hanging"``: hover, the load hanging at
  rest under the vehicle; ``"landed"``: the vehicle on its legs, the load on the floor) and run.
* ``[vehicle] [rotors] [rate_loop] [load] [ground] [disturbance] [wind] [mocap]`` and
  ``dt_s``: the simulator's parameters (:meth:`sim.physics.params.SimParams.from_dict`), i.e. the
  *true* plant; ``[[disturbance.schedule]]`` entries (steps, ramps, pulses of b, the mean wind
  and the gust rms at stated times) belong to it (:class:`sim.physics.params.ScheduledChange`).
* ``[flight]``: what the flight code is told (its nominal model, *not* the true plant's: the
  defaults are the paper's 1.442 / 0.144 / 0.5), its tuning and the flight's stated bounds;
  sub-tables ``[flight.gains]`` (:class:`app.core.params.BacksteppingGains`, default
  ``app.core.flight_config.FLIGHT_GAINS``), ``[flight.estimator]``
  (:class:`app.core.params.EstimatorParams`, default ``FLIGHT_ESTIMATOR``), ``[flight.limits]``
  (:class:`app.core.params.VehicleLimits`) and ``[flight.watchdog]`` (the health bounds and the
  watchdog that acts on them, :class:`app.core.health.HealthBounds`).
* ``[battery]``: what ``slung check`` holds the flight time against.
* ``[link]``: the addresses ``slung fly`` / ``slung bench`` use unless flags say otherwise.
* ``[mission]``: :func:`app.core.mission.mission_from_dict` (its key tables: :data:`app.core.mission.MISSION_KEYS` ...).
* ``[montecarlo]``: what ``slung montecarlo`` asks (:class:`MonteCarloSpec`), its
  ``[montecarlo.ranges]`` each ``KEY = "xLO:HI"`` (a factor of what ``[flight]`` believes),
  ``"LO:HI"`` (an offset) or ``"=LO:HI"`` (the values), see :mod:`sim.scenarios.montecarlo`.

Checked at load, before a run: the plant's load must be liftable
(:func:`sim.physics.params.check_liftable`), the start above the floor with the cable fitting, the run
(``duration_s``, the mission's tracking phase) at most :data:`MAX_FLIGHT_DURATION_S` (a
real-time flight, ``slung fly`` / ``slung bench``); a run in simulated time (``slung simulate``,
the runner, Monte Carlo) at most :data:`MAX_SIM_DURATION_S`
(:func:`sim.scenarios.runner.check_flyable`).

Errors name the file and the field (``paper-circle.toml: mission.reference.radius_m must be
> 0, got -1``). Every key with its unit, default and bounds is in the key tables below
(:data:`SCENARIO_KEYS`, :data:`FLIGHT_KEYS` ..., read by the parser itself) and in
``docs/reference/configuration.md``, generated from them (``python -m app.docs_reference``).
"""

from __future__ import annotations

import enum
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from app.core.flight_config import FLIGHT_ESTIMATOR, FLIGHT_GAINS, MAX_TRACKING_ERROR_M, TRACKING_ERROR_PERSIST_S
from app.core import health
from app.core.health import HealthBounds
from app.core.hover_thrust import HOVER_THRUST_TOLERANCE_FRAC
from app.core.mission import MissionSpec, Start, check_table_keys, mission_from_dict
from app.core.params import BacksteppingGains, EstimatorParams, VehicleLimits
from app.core.validation import KeySpec, table_vector
from app.core.attitude_prediction import MAX_RATE_LAG_S, RATE_LAG_S
from sim.physics.params import MIN_LOAD_MASS_KG, SimParams, check_liftable

SCENARIO_DIR = Path(__file__).parent

#: Longest run in simulated time [s]: 15 min. The simulated-time runner keeps per-step records
#: (about 20 arrays a tick), so a longer run only fills memory; checked by
#: :func:`sim.scenarios.runner.check_flyable` (``slung simulate``, the runner, Monte Carlo).
MAX_SIM_DURATION_S = 900.0
#: Longest real-time flight [s] (``slung fly``, ``slung bench``, ``slung soak``): 1 h. The app
#: keeps nothing per tick beyond fixed buffers (its timing records hold the newest 2**20 ticks,
#: 70 min at 250 Hz); whether the battery lasts is the pre-flight check's (``[battery]``).
MAX_FLIGHT_DURATION_S = 3600.0

_SIM_SECTIONS = {"vehicle", "rotors", "rate_loop", "load", "ground", "disturbance", "wind", "mocap", "dt_s"}
_TOP = _SIM_SECTIONS | {"scenario", "flight", "mission", "battery", "link", "montecarlo"}

#: Monte Carlo success bounds unless ``[montecarlo]`` or the flags say otherwise: the rms load
#: error of the goal (2 cm) and a swing from the cable's equilibrium direction of 10 deg (the
#: slung-load law keeps it near 1 deg on the built-in missions).
MC_MAX_RMS_M = 0.02
MC_MAX_SWING_DEG = 10.0

class ThrustModelKind(enum.StrEnum):
    """How the flight code's thrust model is calibrated (``[flight] thrust_model``; the enum's
    values are the text of the TOML file and of the JSON reports)."""

    #: the motors' curve measured on a thrust stand (without the disturbance b)
    IDENTIFIED = "identified"
    #: PX4's default linear curve (THR_MDL_FAC = 0) through the measured hover throttle
    HOVER_LINEAR = "hover_linear"


# The tables of the file format: each key, what it is, its unit, default and bounds
# (app.core.validation.KeySpec). The parser below reads through them, and the configuration
# reference (docs/reference/configuration.md, app/docs_reference.py) is generated from them.
K = KeySpec
#: ``[scenario]``: the simulated start and run (slung simulate, the bench)
SCENARIO_KEYS: dict[str, KeySpec] = {
    "description": K("one line shown in reports", kind="string", default_text="the scenario's name"),
    "initial": K("the simulated start: the load hanging at rest under the hovering vehicle, or the vehicle "
                 "on its legs and the load on the floor", kind="choice", choices=("hanging", "landed"),
                 default_text='as mission.start: "hanging" for a hanging start, else "landed"'),
    "load_start_m": K("hanging: the load's position; landed: its position on the floor (z = 0)", "m",
                      kind="vector3", default_text="[0, 0, 1.5] hanging, [0, 0, 0] landed",
                      limits="above the floor, the cable fitting (landed: within the cable's reach of the vehicle)"),
    "vehicle_start_m": K("landed: the vehicle's floor position [x, y]; a bare vehicle's hovering start: its "
                         "position [x, y, z]", "m", kind="vector2", default_text="[0, 0]; bare hovering [0, 0, 1.5]",
                         limits="a bare vehicle's z at least its leg height"),
    "initial_swing_deg": K("hanging: the cable's initial angle from vertical, about +y", "deg", 0.0, lo=-60.0,
                           hi=60.0, hi_open=True),
    "duration_s": K("simulated time limit", "s", None, lo=0.0, hi=MAX_FLIGHT_DURATION_S,
                    default_text="the mission's plan + 60 s"),
    "control_rate_hz": K("the flight code's control rate", "Hz", 250.0, lo=0.0, limits="at most the physics rate 1/dt_s"),
    "rms_window_s": K("the rms tracking error is taken over the last this many seconds of tracking", "s", None,
                      lo=0.0, default_text="the whole tracking phase"),
}
#: ``[flight]``: what the flight code is told (its nominal model, tuning and stated bounds)
FLIGHT_KEYS: dict[str, KeySpec] = {
    "vehicle_mass_kg": K("the vehicle's mass (the nominal paper value, not the simulated plant's)", "kg", 1.442,
                         lo=0.0),
    "load_mass_kg": K("the load's mass", "kg", 0.144, lo=MIN_LOAD_MASS_KG, lo_open=False),
    "cable_length_m": K("the cable's length, attachment point to load", "m", 0.5, lo=0.0),
    "thrust_model": K("how the thrust model is calibrated: the motors' curve measured on a thrust stand "
                      "(without the disturbance b), or a linear curve through the hover throttle with the load "
                      "(PX4's THR_MDL_FAC = 0)", kind="choice", choices=tuple(k.value for k in ThrustModelKind),
                      default=ThrustModelKind.IDENTIFIED.value),
    "vehicle_drag_n_s_m": K("identified linear drag of the vehicle, for the feed-forward (0: off)", "N s/m", 0.1,
                            lo=0.0, lo_open=False),
    "estimate_drag": K("learn the vehicle's drag coefficient in flight, starting from vehicle_drag_n_s_m, and fly "
                       "the learnt one (false: vehicle_drag_n_s_m is flown as it is)", kind="bool", default=True),
    "vehicle_drag_max_n_s_m": K("the largest drag coefficient the vehicle may have: the in-flight estimate stays "
                                "below it", "N s/m", 1.5, lo=0.0, limits="at least vehicle_drag_n_s_m"),
    "force_estimate": K("fly the horizontal force estimate (wind and pushes on the vehicle beyond the paper's b: "
                        "docs/disturbances.md), for flights in wind or a draught; off by default (on the mocap "
                        "attitude it adds a few mm of noise to windless flights)", kind="bool", default=False),
    "path_adaptation_rate_1_s": K("rate of the adaptive feed-forward along the path (forces that scale with the "
                                  "reference's speed or acceleration: the drag left over, a mass or thrust curve "
                                  "off, the inner loop's lag; 0: off)", "1/s", 0.2, lo=0.0, lo_open=False, hi=5.0),
    "load_drag_n_s_m": K("identified linear drag of the load, for the feed-forward (0: off)", "N s/m", 0.005,
                         lo=0.0, lo_open=False),
    "estimator_jerk_psd": K("the mocap filters' white-jerk density q", "m^2/s^5", 1.0, lo=0.0),
    "estimator_model_jerk_psd": K("the density used while the flight code gives the filters its model "
                                  "accelerations: smoother velocities, hence a smaller noise-driven bias of b_hat "
                                  "under the flight tuning of the law (0.02, the estimator's own default, left "
                                  "b_hat 0.26 N for b = 0.2 N on paper-circle)", "m^2/s^5", 0.0003, lo=0.0),
    "attitude_rate_lag_s": K("how late the autopilot's rate loop follows a body-rate setpoint, used to predict the "
                             "mocap attitude to the tick (the default is the bench's); a floor start with "
                             "identify_inner_loop measures the vehicle's own on take-off and flies that, a hanging "
                             "start flies this one", "s", RATE_LAG_S, lo=0.0, lo_open=False, hi=MAX_RATE_LAG_S),
    "thrust_scale": K("factor on the flight code's thrust model (0.8: it believes its motors make 80 % of what they "
                      "do; a wrong curve the hover-thrust check must catch)", "-", 1.0, lo=0.0, hi=10.0),
    "hover_thrust_tolerance_frac": K("how far the hover thrust measured on the climb may be from the model's "
                                     "before the flight is refused", "fraction", HOVER_THRUST_TOLERANCE_FRAC,
                                     lo=0.0, hi=1.0),
    "max_tracking_error_m": K("the stated tracking bound: an error above it for tracking_error_persist_s is a "
                              "bounds violation (the flight is not completed)", "m", MAX_TRACKING_ERROR_M, lo=0.0),
    "tracking_error_persist_s": K("how long the tracking error may stay above max_tracking_error_m", "s",
                                  TRACKING_ERROR_PERSIST_S, lo=0.0, lo_open=False),
    "identify_inner_loop": K("a floor start measures the rate loop on take-off and fits the law to it (false: the "
                             "configured attitude gain and attitude_rate_lag_s are flown as they are)", kind="bool",
                             default=True),
    "identify_inner_loop_hanging": K("a hanging start measures the rate loop in its SETTLE hold, with the load "
                                     "hanging, and hands over only once the law is fitted to it (false: it flies the "
                                     "configured attitude gain and attitude_rate_lag_s; the campaign over vehicles "
                                     "flies true)", kind="bool", default=False),
    "vehicle_ride_through_s": K("how long a mocap gap of the vehicle is flown through on the model before its "
                                "lost-pose failsafe (the lower end, the timeout, turns it off)", "s", 0.5, lo=0.1,
                                lo_open=False, hi=1.0),
    "load_ride_through_s": K("how long a mocap gap of the load is flown through on the model before its lost-pose "
                             "failsafe (the lower end, the timeout, turns it off)", "s", 1.5, lo=0.15, lo_open=False,
                             hi=3.0),
    "gains": K("the slung-load law's gains", kind="table", default_text="[flight.gains]"),
    "estimator": K("the b_hat estimator", kind="table", default_text="[flight.estimator]"),
    "limits": K("the vehicle's limits", kind="table", default_text="[flight.limits]"),
    "watchdog": K("the flight's health bounds and the watchdog that acts on them", kind="table",
                  default_text="[flight.watchdog]"),
}
_WD = HealthBounds()
#: ``[flight.watchdog]`` (app.core.health.HealthBounds, which checks the same bounds)
WATCHDOG_KEYS: dict[str, KeySpec] = {
    "enabled": K("act on a tripped bound (false: the bounds are only recorded)", kind="bool", default=_WD.enabled),
    "max_swing_deg": K("the load's swing from the cable's equilibrium direction that trips", "deg",
                       _WD.max_swing_deg, lo=0.0, hi=90.0),
    "swing_persist_s": K("for this long", "s", _WD.swing_persist_s, lo=0.0, lo_open=False, hi=health.MAX_PERSIST_S),
    "max_load_error_rms_m": K("the rms load error that trips", "m", _WD.max_load_error_rms_m, lo=0.0,
                              hi=health.MAX_LOAD_ERROR_RMS_M),
    "load_error_window_s": K("over this window (judged once half of it is filled)", "s", _WD.load_error_window_s, lo=0.0,
                             hi=health.MAX_WINDOW_S),
    "oscillation_band_hz": K("[low, high] band of a sustained oscillation", "Hz", list(_WD.oscillation_band_hz),
                             kind="vector2", limits="0 < low < high"),
    "rate_oscillation_deg_s": K("amplitude of a body-rate oscillation that trips", "deg/s",
                                _WD.rate_oscillation_deg_s, lo=0.0, hi=health.MAX_RATE_OSCILLATION_DEG_S),
    "cable_oscillation_deg": K("amplitude of a cable-angle oscillation that trips", "deg", _WD.cable_oscillation_deg,
                               lo=0.0, hi=90.0),
    "oscillation_cycles": K("cycles an oscillation must last", "cycles", _WD.oscillation_cycles, kind="integer",
                            lo=1, lo_open=False, hi=20),
    "hold_s": K("HOLD this long after a trip, then land", "s", _WD.hold_s, lo=0.0, hi=60.0),
    "act_on_cascades": K("act also when a comparison cascade (baseline, shaped) flies the slung-load phases (false: "
                         "their bounds are only recorded)", kind="bool", default=_WD.act_on_cascades),
}
_GAIN_TEXT = {"v_th": ("weight of the cable-direction term in V", "-"),
              "k_th": ("convergence gain of the cable direction", "1/s"),
              "v_om": ("weight of the angular-velocity term in V", "-"),
              "k_om": ("convergence gain of the cable's angular velocity", "1/s"),
              "k_di": ("gain k of the double-integrator law (18)", "-"),
              "di_length_m": ("length scale L of law (18)", "m"), "di_time_s": ("time scale tau of law (18)", "s")}
#: ``[flight.gains]`` (app.core.params.BacksteppingGains; default app.core.flight_config.FLIGHT_GAINS)
GAIN_KEYS: dict[str, KeySpec] = {k: K(t, u, getattr(FLIGHT_GAINS, k), lo=0.0) for k, (t, u) in _GAIN_TEXT.items()}
_EST_TEXT = {"k_b": ("adaptation gain", "N^2/(V s)"), "b_max_n": ("prior bound on |b|", "N"),
             "eps_n": ("projection margin: |b_hat| <= b_max_n + eps_n", "N"),
             "delta": ("smoothing constant of the projection", "-")}
#: ``[flight.estimator]`` (app.core.params.EstimatorParams; default FLIGHT_ESTIMATOR)
ESTIMATOR_KEYS: dict[str, KeySpec] = {k: K(t, u, getattr(FLIGHT_ESTIMATOR, k), lo=0.0)
                                      for k, (t, u) in _EST_TEXT.items()}
_LIM = VehicleLimits()
#: ``[flight.limits]`` (app.core.params.VehicleLimits)
LIMIT_KEYS: dict[str, KeySpec] = {
    "thrust_min_n": K("least total thrust the vehicle is commanded", "N", _LIM.thrust_min_n, lo=0.0, lo_open=False),
    "thrust_max_n": K("most total thrust", "N", _LIM.thrust_max_n, lo=0.0, limits="> thrust_min_n"),
    "tilt_max_deg": K("tilt of the thrust axis from vertical", "deg", round(math.degrees(_LIM.tilt_max_rad), 9),
                      lo=0.0, hi=90.0, hi_open=True),
    "rate_max_deg_s": K("body-rate magnitude per axis", "deg/s", round(math.degrees(_LIM.rate_max_rad_s), 9), lo=0.0),
}
#: ``[battery]``: what slung check holds the flight time against
BATTERY_KEYS: dict[str, KeySpec] = {
    "capacity_mah": K("the battery's capacity", "mAh", 5100.0, lo=0.0),
    "amps_per_newton": K("current drawn per newton of thrust", "A/N", 0.75, lo=0.0),
    "start_pct": K("the charge at take-off", "%", 100.0, lo=0.0, lo_open=False, hi=100.0, limits="> reserve_pct"),
    "reserve_pct": K("never planned below", "%", 30.0, lo=0.0, lo_open=False, hi=100.0),
}
#: ``[link]``: the addresses slung fly / slung bench use unless flags say otherwise
LINK_KEYS: dict[str, KeySpec] = {
    "mavlink_url": K("MAVSDK URL of the autopilot, e.g. udpin://0.0.0.0:14540 or serial:///dev/ttyUSB0:921600",
                     kind="string", default_text="the command's --mavlink", limits="contains ://"),
    "zenoh_connect": K("the bridge's zenoh endpoint, e.g. tcp/192.168.1.10:7447", kind="string",
                       default_text="the command's --zenoh-connect", limits="contains /"),
    "prefix": K("zenoh key prefix of the mocap frames", kind="string", default_text="the command's --prefix (slung)"),
}
#: ``[montecarlo]``: what slung montecarlo asks (MonteCarloSpec); flags win
MONTECARLO_KEYS: dict[str, KeySpec] = {
    "runs": K("number of runs", "", None, kind="integer", lo=1, lo_open=False, default_text="slung montecarlo --runs"),
    "seed": K("random seed", "", None, kind="integer", lo=0, lo_open=False, default_text="slung montecarlo --seed"),
    "max_rms_m": K("success bound on the rms load error", "m", MC_MAX_RMS_M, lo=0.0),
    "max_swing_deg": K("success bound on the swing from the cable's equilibrium direction", "deg", MC_MAX_SWING_DEG,
                       lo=0.0),
    "ranges": K('each KEY = "xLO:HI" (a factor of what [flight] believes), "LO:HI" (an offset) or "=LO:HI" (the '
                "values); KEY a plant scalar (load.mass_kg ...) or one of MC_SPECIAL_KEYS", kind="table",
                default_text="MC_DEFAULT_RANGES"),
}
del K

_SCEN_KEYS = set(SCENARIO_KEYS)
_FLIGHT_KEYS = set(FLIGHT_KEYS)
#: [flight] keys of the slung-load flight alone: a bare vehicle's flight code (the vehicle-only
#: cascade) has no load, no cable, no slung-load law and no b_hat estimator to use them
_LOAD_ONLY_FLIGHT_KEYS = ("load_mass_kg", "cable_length_m", "load_drag_n_s_m", "gains", "estimator", "watchdog",
                         "force_estimate")
_WATCHDOG_KEYS = set(WATCHDOG_KEYS)
_GAIN_KEYS = set(GAIN_KEYS)
_EST_KEYS = set(ESTIMATOR_KEYS)
_LIMIT_KEYS = set(LIMIT_KEYS)
_BATTERY_KEYS = set(BATTERY_KEYS)
_LINK_KEYS = set(LINK_KEYS)
_MC_KEYS = set(MONTECARLO_KEYS)

#: Quantities a Monte Carlo range may draw besides every scalar of the plant's tables
#: (``load.mass_kg`` ...): the mean wind's horizontal speed (its heading is drawn uniformly)
#: and the initial swing of a hanging start.
MC_SPECIAL_KEYS = {"wind.speed_m_s", "scenario.initial_swing_deg", "rate_loop.gain_scale", "rotors.tau_scale",
                   "rotors.thrust_curve_scale", "mocap.load_occlusion_s", "flight.thrust_scale"}
#: the special keys that scale a part of the vehicle: a factor of 0 leaves none of it
_POSITIVE_SCALES = {"rate_loop.gain_scale": "rate loop's gains (no attitude control)",
                    "rotors.tau_scale": "motors' lag", "rotors.thrust_curve_scale": "motors' thrust"}
#: The campaign over vehicles (``slung montecarlo --vehicles``): how labs' vehicles and set-ups
#: differ from the one the flight code is configured for. Rate-loop gains (P, I, D, FF of every
#: axis) x0.5-1.5 (another airframe's tune), motor time constants x0.5-2.5, mocap latency
#: 5-30 ms and rate 100-300 Hz, vehicle mass and the motors' thrust curve +-15 % against the
#: configuration, vehicle drag 0.05-1.0 N s/m, gyro noise up to 0.01 rad/s, and one occlusion
#: of the load of up to 0.5 s during the tracking.
MC_VEHICLE_RANGES = (("mocap.latency_s", "=0.005:0.030"), ("mocap.load_occlusion_s", "0:0.5"),
                     ("mocap.rate_hz", "=100:300"), ("rate_loop.gain_scale", "x0.5:1.5"),
                     ("rate_loop.gyro_noise_rad_s", "=0:0.01"), ("rotors.tau_scale", "x0.5:2.5"),
                     ("rotors.thrust_curve_scale", "x0.85:1.15"), ("vehicle.linear_drag_n_s_m", "=0.05:1.0"),
                     ("vehicle.mass_kg", "x0.85:1.15"))
#: The ranges of a campaign with neither ``[montecarlo.ranges]`` nor ``--range``: the goal's
#: robustness ranges, relative to ``[flight]`` (b relative to the flight code's b = 0).
MC_DEFAULT_RANGES = (("load.mass_kg", "x0.7:1.3"), ("load.cable_length_m", "x0.8:1.2"),
                     ("disturbance.thrust_bias_n", "0:0.25"))


class Initial(enum.StrEnum):
    """How the simulated vehicle and load start (``[scenario] initial``; the values are the text
    of the TOML file and of the reports)."""

    #: in hover, the load hanging at rest under the vehicle
    HANGING = "hanging"
    #: the vehicle on its legs, the load on the floor
    LANDED = "landed"


@dataclass(frozen=True)
class FlightModel:
    """The flight code's nominal model (it does not know the plant exactly)."""

    vehicle_mass_kg: float = 1.442
    load_mass_kg: float = 0.144
    cable_length_m: float = 0.5
    thrust_model: ThrustModelKind = ThrustModelKind.IDENTIFIED
    vehicle_drag_n_s_m: float = 0.1
    load_drag_n_s_m: float = 0.005
    estimator_jerk_psd: float = 1.0
    estimator_model_jerk_psd: float = 0.0003
    gains: BacksteppingGains = FLIGHT_GAINS
    estimator_params: EstimatorParams = FLIGHT_ESTIMATOR
    limits: VehicleLimits = VehicleLimits()
    attitude_rate_lag_s: float = RATE_LAG_S
    #: factor on the flight code's thrust model (1: as calibrated; a test's wrong thrust curve)
    thrust_scale: float = 1.0
    hover_thrust_tolerance_frac: float = HOVER_THRUST_TOLERANCE_FRAC
    max_tracking_error_m: float = MAX_TRACKING_ERROR_M
    tracking_error_persist_s: float = TRACKING_ERROR_PERSIST_S
    watchdog: HealthBounds = HealthBounds()
    #: identify the rate loop on take-off (app.core.inner_loop_takeoff); false: fly the
    #: configured attitude gain and ``attitude_rate_lag_s`` as they are
    identify_inner_loop: bool = True
    #: and in a hanging start's SETTLE, with the load hanging (FlightConfig.identify_inner_loop_hanging)
    identify_inner_loop_hanging: bool = False
    #: mocap gaps flown through on the model (EstimatorConfig.*_ride_through_s) [s]
    vehicle_ride_through_s: float = 0.5
    load_ride_through_s: float = 1.5
    #: learn the vehicle's drag in flight (app.core.drag_estimator), within [0, vehicle_drag_max_n_s_m]
    estimate_drag: bool = True
    vehicle_drag_max_n_s_m: float = 1.5
    #: the adaptive feed-forward along the path (app.core.path_adaptation) [1/s]; 0: off
    path_adaptation_rate_1_s: float = 0.2
    #: fly the horizontal force estimate (app.core.force_estimator) with FORCE_ESTIMATE_GAINS
    force_estimate: bool = False


@dataclass(frozen=True)
class Battery:
    """What the flight time is checked against (``slung check``): usable charge
    ``capacity_mah * (start_pct - reserve_pct) / 100`` at ``amps_per_newton`` A per N of thrust."""

    capacity_mah: float = 5100.0
    amps_per_newton: float = 0.75
    start_pct: float = 100.0
    reserve_pct: float = 30.0

    def endurance_s(self, thrust_n: float) -> float:
        """Flight time [s] at a steady thrust [N] from ``start_pct`` down to ``reserve_pct``."""
        amps = self.amps_per_newton * thrust_n
        return self.capacity_mah * 1e-3 * (self.start_pct - self.reserve_pct) / 100.0 / amps * 3600.0


@dataclass(frozen=True)
class Link:
    """Addresses of the flight (``None``: the command's default or its flag)."""

    mavlink_url: str | None = None
    zenoh_connect: str | None = None
    prefix: str | None = None


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    sim: SimParams
    mission: MissionSpec
    flight: FlightModel
    initial: Initial = Initial.HANGING
    load_start_m: tuple = (0.0, 0.0, 1.5)
    #: (x, y) on the floor; a bare vehicle's hovering start: (x, y, z)
    vehicle_start_m: tuple = (0.0, 0.0)
    initial_swing_deg: float = 0.0
    duration_s: float | None = None
    control_rate_hz: float = 250.0
    rms_window_s: float | None = None
    battery: Battery = Battery()
    link: Link = Link()
    montecarlo: MonteCarloSpec | None = None
    source: dict = field(default_factory=dict, repr=False, compare=False)


def builtin_names() -> list[str]:
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


#: (plant table, plant key, [flight] key, unit): the same physical quantity as the simulated plant
#: has it and as the flight code believes it
PLANT_BELIEF_PAIRS = (("vehicle", "mass_kg", "vehicle_mass_kg", "kg"), ("load", "mass_kg", "load_mass_kg", "kg"),
                      ("load", "cable_length_m", "cable_length_m", "m"),
                      ("vehicle", "linear_drag_n_s_m", "vehicle_drag_n_s_m", "N s/m"),
                      ("load", "linear_drag_n_s_m", "load_drag_n_s_m", "N s/m"))


def plant_belief_differences(data: dict | Scenario) -> list[dict]:
    """Where a scenario's simulated plant and the flight code's belief (``[flight]``) of the
    same quantity differ: each ``{plant, belief, plant_value, belief_value, unit, plant_set,
    belief_set}`` (``*_set``: written in the file, else the default). ``data``: a loaded
    :class:`Scenario` (its ``source`` tells what was written) or the tables, parsed here."""
    sc = scenario_from_dict(data) if not isinstance(data, Scenario) else data
    raw = data if isinstance(data, dict) else sc.source
    out = []
    for table, key, fkey, unit in PLANT_BELIEF_PAIRS:
        pv = float(getattr(getattr(sc.sim, table), key))
        bv = float(getattr(sc.flight, fkey))
        if pv != bv:
            out.append({"plant": f"[{table}] {key}", "belief": f"[flight] {fkey}", "plant_value": pv,
                        "belief_value": bv, "unit": unit,
                        "plant_set": isinstance(raw.get(table), dict) and key in raw[table],
                        "belief_set": isinstance(raw.get("flight"), dict) and fkey in raw["flight"]})
    return out


def flight_refusals_of_plant_tables(data: dict | Scenario, label: str) -> list[str]:
    """For a file flown (``slung fly``) or checked for flight (``slung check``): a plant value
    written in the file while the flight code would fly a *default* belief of the same
    quantity: the value was surely meant for the flight. One line each, saying what to set."""
    out = []
    for d in plant_belief_differences(data):
        if d["plant_set"] and not d["belief_set"]:
            out.append(f"{label}: {d['plant']} = {d['plant_value']:g} is the simulated plant's (slung simulate, "
                       f"slung bench), not what the flight code believes: it would fly the default {d['belief']} = "
                       f"{d['belief_value']:g} {d['unit']}. For this vehicle set {d['belief']} = {d['plant_value']:g} "
                       f"(for a simulated plant that differs from the belief on purpose, set both)")
    return out


def scenario_path(name_or_path: str | Path) -> Path:
    """The file of a built-in scenario name (``paper-circle``) or of a path; ValueError naming
    what is wrong. A built-in name wins over a folder of the same name in the working folder
    (``slung fly --log-dir bench`` makes one): a folder is never a scenario file."""
    p = Path(name_or_path)
    builtin = SCENARIO_DIR / f"{name_or_path}.toml"
    bare = "/" not in str(name_or_path) and p.suffix != ".toml"
    if bare and builtin.is_file() and (not p.exists() or p.is_dir()):
        return builtin
    if p.suffix == ".toml" or p.exists():
        if p.is_dir():
            raise ValueError(f"scenario file {str(p)!r} is a folder, not a .toml file")
        if not p.exists():
            raise ValueError(f"scenario file {str(p)!r} does not exist")
        return p
    raise ValueError(f"unknown scenario {str(name_or_path)!r}: built-ins are {', '.join(builtin_names())} "
                     "(or give a path to a .toml file)")


def read_toml(p: Path) -> dict:
    """The table of TOML file ``p``; ValueError naming the file and what is wrong (not text,
    not readable, not TOML)."""
    try:
        text = p.read_bytes().decode("utf-8")
    except UnicodeDecodeError as e:
        raise ValueError(f"scenario file {str(p)!r} is not a text (UTF-8) TOML file: byte 0x{e.object[e.start]:02x} "
                         f"at offset {e.start}") from None
    except OSError as e:
        raise ValueError(f"scenario file {str(p)!r} cannot be read: {e.strerror or e}") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{p.name}: not valid TOML: {e}") from None


def load_scenario(name_or_path: str | Path, overrides: dict | None = None) -> Scenario:
    """A built-in scenario by name (``paper-circle``) or a TOML file by path."""
    p = scenario_path(name_or_path)
    label = p.name
    data = read_toml(p)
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


def _bool(d: dict, key: str, where: str, default: bool) -> bool:
    v = d.get(key, default)
    if not isinstance(v, bool):
        raise ValueError(f"{where}.{key} must be true or false, got {v!r}")
    return v


def _watchdog(d) -> HealthBounds:
    """``[flight.watchdog]`` (:class:`app.core.health.HealthBounds`); ValueError names the field."""
    check_table_keys(d, _WATCHDOG_KEYS, "flight.watchdog")
    kw: dict = {}
    for k, v in d.items():
        name = f"flight.watchdog.{k}"
        if k in ("enabled", "act_on_cascades"):
            if not isinstance(v, bool):
                raise ValueError(f"{name} must be true or false, got {v!r}")
            kw[k] = v
        elif k == "oscillation_cycles":
            if isinstance(v, bool) or not isinstance(v, int):
                raise ValueError(f"{name} must be a whole number of cycles, got {v!r}")
            kw[k] = v
        elif k == "oscillation_band_hz":
            kw[k] = table_vector(d, k, "flight.watchdog", 2)
        else:
            kw[k] = WATCHDOG_KEYS[k].read(d, k, "flight.watchdog")
    try:
        return HealthBounds(**kw)
    except ValueError as e:  # HealthBounds names FlightConfig.watchdog.KEY: the file's name is flight.watchdog.KEY
        raise ValueError(str(e).replace("FlightConfig.watchdog.", "flight.watchdog.")) from None


def scenario_from_dict(data: dict, name: str = "scenario") -> Scenario:
    """Validate a parsed scenario; ValueError names the bad field."""
    unknown = sorted(set(data) - _TOP)
    lab_only = [t for t in unknown if t in ("qtm", "px4", "geofence", "logs")]
    if lab_only:
        raise ValueError(f"[{lab_only[0]}] belongs in the lab file (slung.toml: app.plumbing.labfile), not in a "
                         f"mission or scenario file" + (" (a mission's own box is [mission.geofence])"
                                                        if lab_only[0] == "geofence" else ""))
    if unknown:
        raise ValueError(f"unknown table(s) {', '.join(unknown)} (allowed: {', '.join(sorted(_TOP))})")
    sim = SimParams.from_dict({k: v for k, v in data.items() if k in _SIM_SECTIONS})
    check_liftable(sim)
    sc = data.get("scenario", {})
    check_table_keys(sc, _SCEN_KEYS, "scenario")
    initial = sc.get("initial")
    if initial is not None and (not isinstance(initial, str) or initial not in tuple(Initial)):
        raise ValueError(f"scenario.initial must be 'hanging' or 'landed', got {initial!r}")
    initial = None if initial is None else Initial(initial)
    fl = data.get("flight", {})
    check_table_keys(fl, _FLIGHT_KEYS, "flight")
    if not sim.load.enabled:
        unused = [k for k in _LOAD_ONLY_FLIGHT_KEYS if k in fl]
        if unused:
            raise ValueError(f"flight.{unused[0]} does not apply to a bare vehicle ([load] enabled = false): the "
                             "vehicle-only cascade has no load, cable, slung-load law or b_hat; remove "
                             + ", ".join(f"flight.{k}" for k in unused))
    tm = fl.get("thrust_model", ThrustModelKind.IDENTIFIED.value)
    if not isinstance(tm, str) or tm not in ThrustModelKind._value2member_map_:
        raise ValueError(f"flight.thrust_model must be one of {', '.join(repr(k.value) for k in ThrustModelKind)}, "
                         f"got {tm!r}")
    tm = ThrustModelKind(tm)
    f = {k: FLIGHT_KEYS[k].read(fl, k, "flight") for k, spec in FLIGHT_KEYS.items() if spec.kind == "number"}
    flight = FlightModel(f["vehicle_mass_kg"], f["load_mass_kg"], f["cable_length_m"], tm, f["vehicle_drag_n_s_m"],
                         f["load_drag_n_s_m"], f["estimator_jerk_psd"], f["estimator_model_jerk_psd"],
                         *_flight_tables(fl),
                         attitude_rate_lag_s=f["attitude_rate_lag_s"], thrust_scale=f["thrust_scale"],
                         hover_thrust_tolerance_frac=f["hover_thrust_tolerance_frac"],
                         max_tracking_error_m=f["max_tracking_error_m"],
                         tracking_error_persist_s=f["tracking_error_persist_s"],
                         watchdog=_watchdog(fl.get("watchdog", {})),
                         identify_inner_loop=_bool(fl, "identify_inner_loop", "flight", True),
                         identify_inner_loop_hanging=_bool(fl, "identify_inner_loop_hanging", "flight", False),
                         vehicle_ride_through_s=f["vehicle_ride_through_s"],
                         load_ride_through_s=f["load_ride_through_s"],
                         estimate_drag=_bool(fl, "estimate_drag", "flight", True),
                         vehicle_drag_max_n_s_m=f["vehicle_drag_max_n_s_m"],
                         path_adaptation_rate_1_s=f["path_adaptation_rate_1_s"],
                         force_estimate=_bool(fl, "force_estimate", "flight", False))
    if flight.estimate_drag and flight.vehicle_drag_n_s_m > flight.vehicle_drag_max_n_s_m:
        raise ValueError(f"flight.vehicle_drag_n_s_m = {flight.vehicle_drag_n_s_m:g} N s/m is above "
                         f"flight.vehicle_drag_max_n_s_m = {flight.vehicle_drag_max_n_s_m:g} N s/m, the largest the "
                         "in-flight drag estimate may reach: raise vehicle_drag_max_n_s_m or set estimate_drag = false")
    battery = _battery(data.get("battery", {}))
    link = _link(data.get("link", {}))
    if "mission" not in data:
        raise ValueError("mission table is required")
    mission = mission_from_dict(data["mission"], name=name)
    if initial is None:  # the simulated start follows the mission's
        initial = Initial.HANGING if mission.start == Start.HANGING else Initial.LANDED
    elif (initial == Initial.HANGING) != (mission.start == Start.HANGING):
        fix = ('[scenario] initial = "landed" (the vehicle on the floor) or [mission] start = "hanging"'
               if initial == Initial.HANGING else '[scenario] initial = "hanging" or [mission] start = "floor"')
        raise ValueError(f"scenario.initial = {str(initial)!r} does not match mission.start = {str(mission.start)!r}: "
                         f"set {fix}, or leave scenario.initial out (it follows mission.start)")
    swing = SCENARIO_KEYS["initial_swing_deg"].read(sc, "initial_swing_deg", "scenario")
    if mission.track_duration_s > MAX_FLIGHT_DURATION_S:
        raise ValueError(f"the mission's tracking phase lasts {mission.track_duration_s:g} s, more than the longest "
                         f"flight ({MAX_FLIGHT_DURATION_S:g} s, 1 h)")
    dur = sc.get("duration_s")
    if isinstance(dur, (int, float)) and not isinstance(dur, bool) and dur > MAX_FLIGHT_DURATION_S:
        raise ValueError(f"scenario.duration_s must be <= {MAX_FLIGHT_DURATION_S:g} s (1 h, the longest flight), "
                         f"got {dur:g}")
    dur = SCENARIO_KEYS["duration_s"].read(sc, "duration_s", "scenario")
    rate = SCENARIO_KEYS["control_rate_hz"].read(sc, "control_rate_hz", "scenario")
    if rate > 1.0 / sim.dt_s + 1e-9:
        raise ValueError(f"scenario.control_rate_hz = {rate} exceeds the physics rate 1/dt_s = {1.0 / sim.dt_s:g} Hz")
    band = flight.watchdog.band_problem(rate, f"[scenario] control_rate_hz = {rate:g} Hz " if "control_rate_hz" in sc
                                        else f"{rate:g} Hz (the default [scenario] control_rate_hz) ",
                                        "lower the edge (default 5 Hz) or raise [scenario] control_rate_hz")
    if band is not None:
        raise ValueError(band)
    rms_w = SCENARIO_KEYS["rms_window_s"].read(sc, "rms_window_s", "scenario")
    if not sim.load.enabled and initial == Initial.HANGING:
        load_start, vehicle_start = _bare_hover_start(sim, sc)
    else:
        load_start = table_vector(sc, "load_start_m", "scenario", 3, (0.0, 0.0, 1.5 if initial == Initial.HANGING else 0.0))
        vehicle_start = table_vector(sc, "vehicle_start_m", "scenario", 2, (0.0, 0.0))
        _check_start(sim, initial, load_start, vehicle_start, swing)
    mc = montecarlo_from_dict(data["montecarlo"]) if "montecarlo" in data else None
    return Scenario(
        name=name, description=str(sc.get("description", name)), sim=sim, mission=mission, flight=flight,
        initial=initial, load_start_m=load_start, vehicle_start_m=vehicle_start, initial_swing_deg=swing,
        duration_s=dur, control_rate_hz=rate, rms_window_s=rms_w, battery=battery, link=link, montecarlo=mc,
        source=data,
    )


@dataclass(frozen=True)
class MonteCarloRange:
    """One drawn quantity: ``key`` (``load.mass_kg``) uniform in ``[lo, hi]`` times the
    reference value (``factor``) or added to it (an offset); the reference is what the flight
    code believes (:func:`sim.scenarios.montecarlo.reference_value`)."""

    key: str
    lo: float
    hi: float
    factor: bool
    #: drawn as is (``"=LO:HI"``), whatever the reference
    absolute: bool = False

    @property
    def text(self) -> str:
        return f"{'x' if self.factor else '=' if self.absolute else ''}{self.lo:g}:{self.hi:g}"


@dataclass(frozen=True)
class MonteCarloSpec:
    """``[montecarlo]``: ``runs``, ``seed``, the success bounds ``max_rms_m`` /
    ``max_swing_deg`` and ``[montecarlo.ranges]`` (each ``KEY = "xLO:HI"`` or ``"LO:HI"``);
    ``None`` where the table does not say."""

    runs: int | None = None
    seed: int | None = None
    max_rms_m: float | None = None
    max_swing_deg: float | None = None
    ranges: tuple = ()


def _range_keys() -> set[str]:
    keys = set(MC_SPECIAL_KEYS)
    for sec, sub in SimParams().__dict__.items():
        if hasattr(sub, "__dataclass_fields__"):
            keys |= {f"{sec}.{k}" for k, v in sub.__dict__.items() if isinstance(v, float) and not isinstance(v, bool)}
    return keys


def parse_range(key: str, text, where: str = "range") -> MonteCarloRange:
    """``("load.mass_kg", "x0.7:1.3")`` -> a factor range; ``"0:0.25"`` -> an offset range;
    ``"=0.005:0.03"`` -> the values themselves. ValueError naming ``where`` and what is wrong."""
    known = _range_keys()
    if key not in known:
        raise ValueError(f"{where}: unknown quantity {key!r} (a plant scalar such as load.mass_kg, "
                         f"load.cable_length_m, vehicle.mass_kg, disturbance.thrust_bias_n, wind.gust_sigma_m_s, "
                         f"or {', '.join(sorted(MC_SPECIAL_KEYS))})")
    forms = "\"xLO:HI\" (factors), \"LO:HI\" (offsets) or \"=LO:HI\" (the values)"
    if not isinstance(text, str):
        raise ValueError(f"{where}: {key} must be a string {forms}, got {text!r}")
    t = text.strip()
    factor, absolute = t.startswith("x"), t.startswith("=")
    parts = (t[1:] if factor or absolute else t).split(":")
    try:
        if len(parts) != 2:
            raise ValueError
        lo, hi = float(parts[0]), float(parts[1])
    except ValueError:
        raise ValueError(f"{where}: {key} = {text!r} is not {forms}") from None
    if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi:
        raise ValueError(f"{where}: {key} = {text!r} needs finite LO <= HI")
    if factor and lo < 0.0:
        raise ValueError(f"{where}: {key} = {text!r}: factors must be >= 0")
    if key in _POSITIVE_SCALES and not lo > 0.0:
        raise ValueError(f"{where}: {key} = {text!r}: a factor of 0 removes the {_POSITIVE_SCALES[key]}: "
                         f"its factors must be > 0 (the campaign over vehicles draws {dict(MC_VEHICLE_RANGES)[key]})")
    return MonteCarloRange(key, lo, hi, factor, absolute)


def parse_range_flag(text: str) -> MonteCarloRange:
    """``--range load.mass_kg=x0.7:1.3``."""
    if not isinstance(text, str) or "=" not in text:
        raise ValueError(f"--range {text!r} is not KEY=xLO:HI or KEY=LO:HI (e.g. load.mass_kg=x0.7:1.3)")
    key, val = text.split("=", 1)
    return parse_range(key.strip(), val, "--range")


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        key = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict):
            out.update(_flatten(v, key))
        else:
            out[key] = v
    return out


def montecarlo_from_dict(d: dict) -> MonteCarloSpec:
    """``[montecarlo]`` validated (ValueError naming the field)."""
    if not isinstance(d, dict):
        raise ValueError("montecarlo must be a table")
    check_table_keys(d, _MC_KEYS, "montecarlo")
    runs = seed = None
    for k in ("runs", "seed"):
        if k in d:
            v = d[k]
            if isinstance(v, bool) or not isinstance(v, int) or v < (1 if k == "runs" else 0):
                raise ValueError(f"montecarlo.{k} must be an integer >= {1 if k == 'runs' else 0}, got {v!r}")
            if k == "runs":
                runs = v
            else:
                seed = v
    # (absent: None, the command's flags or MC_MAX_RMS_M / MC_MAX_SWING_DEG decide)
    rms = MONTECARLO_KEYS["max_rms_m"].read(d, "max_rms_m", "montecarlo") if "max_rms_m" in d else None
    swing = MONTECARLO_KEYS["max_swing_deg"].read(d, "max_swing_deg", "montecarlo") if "max_swing_deg" in d else None
    rt = d.get("ranges", {})
    if not isinstance(rt, dict):
        raise ValueError("montecarlo.ranges must be a table of KEY = \"xLO:HI\" / \"LO:HI\"")
    ranges = tuple(parse_range(k, v, f"montecarlo.ranges.{k}") for k, v in sorted(_flatten(rt).items()))
    return MonteCarloSpec(runs, seed, rms, swing, ranges)


def _bare_hover_start(sim: SimParams, sc: dict) -> tuple[tuple, tuple]:
    """``(load_start_m, vehicle_start_m)`` of a bare vehicle's hovering (``hanging``) start: the
    vehicle's own position [x, y, z] from ``vehicle_start_m``; there is no load to place."""
    if "load_start_m" in sc:
        raise ValueError("scenario.load_start_m: a bare vehicle (load.enabled = false) has no load; its hovering "
                         "start is scenario.vehicle_start_m = [x, y, z] [m]")
    if "initial_swing_deg" in sc:
        raise ValueError("scenario.initial_swing_deg: a bare vehicle (load.enabled = false) has no cable to swing")
    vehicle = table_vector(sc, "vehicle_start_m", "scenario", 3, (0.0, 0.0, 1.5))
    legs = sim.vehicle.leg_height_m
    if vehicle[2] < legs:
        raise ValueError(f"scenario.vehicle_start_m z = {vehicle[2]:g} m is below the vehicle's leg height {legs:g} m "
                         f"above the floor (a hovering start)")
    return (vehicle[0], vehicle[1], 0.0), vehicle


def _check_start(sim: SimParams, initial: str, load_m, vehicle_xy_m, swing_deg: float) -> None:
    """The start pose is above the floor (world z up, floor z = 0) and the cable fits: a
    hanging load at or above the floor with the vehicle ``d cos(swing)`` above it no lower
    than its legs; a landed load on the floor within the cable's reach of the landed vehicle."""
    d = sim.load.cable_length_m
    legs = sim.vehicle.leg_height_m
    if initial == Initial.HANGING:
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


def _built(cls, path, **kw):
    try:
        return cls(**kw)
    except ValueError as e:  # the dataclass's own check: name the table
        raise ValueError(f"{path}: {e}") from None


def _spec_values(d, specs: dict, path: str) -> dict:
    """The numbers of table ``d`` (keys checked against ``specs``), each read through its spec."""
    check_table_keys(d, set(specs), path)
    return {k: specs[k].read(d, k, path) for k in d}


def _flight_tables(fl: dict) -> tuple:
    """(gains, estimator params, limits) from ``[flight.gains]``, ``[flight.estimator]``, ``[flight.limits]``."""
    g = _spec_values(fl.get("gains", {}), GAIN_KEYS, "flight.gains")
    gains = _built(BacksteppingGains, "flight.gains", **{**FLIGHT_GAINS.__dict__, **g})
    e = _spec_values(fl.get("estimator", {}), ESTIMATOR_KEYS, "flight.estimator")
    est = _built(EstimatorParams, "flight.estimator", **{**FLIGHT_ESTIMATOR.__dict__, **e})
    lim = _spec_values(fl.get("limits", {}), LIMIT_KEYS, "flight.limits")
    base = VehicleLimits()
    limits = _built(VehicleLimits, "flight.limits", thrust_min_n=lim.get("thrust_min_n", base.thrust_min_n),
                    thrust_max_n=lim.get("thrust_max_n", base.thrust_max_n),
                    tilt_max_rad=math.radians(lim["tilt_max_deg"]) if "tilt_max_deg" in lim else base.tilt_max_rad,
                    rate_max_rad_s=math.radians(lim["rate_max_deg_s"]) if "rate_max_deg_s" in lim else base.rate_max_rad_s)
    return gains, est, limits


def _battery(d: dict) -> Battery:
    bat = Battery(**_spec_values(d, BATTERY_KEYS, "battery"))
    if not bat.start_pct > bat.reserve_pct:
        raise ValueError(f"battery.start_pct ({bat.start_pct:g} %) must be above battery.reserve_pct ({bat.reserve_pct:g} %)")
    return bat


def _link(d: dict) -> Link:
    check_table_keys(d, _LINK_KEYS, "link")
    for k, v in d.items():
        if not isinstance(v, str) or not v:
            raise ValueError(f"link.{k} must be a non-empty string, got {v!r}")
    if "mavlink_url" in d and "://" not in d["mavlink_url"]:
        raise ValueError(f"link.mavlink_url must be a MAVSDK URL such as udpin://0.0.0.0:14540, got {d['mavlink_url']!r}")
    if "zenoh_connect" in d and "/" not in d["zenoh_connect"]:
        raise ValueError(f"link.zenoh_connect must be a zenoh endpoint such as tcp/127.0.0.1:7447, got {d['zenoh_connect']!r}")
    return Link(**d)
