"""Mission phases and failsafes: a pure state machine with a reason for every transition.

Nominal sequence (mission ``start = "floor"``)::

    PREFLIGHT -> TAKEOFF -> LIFTOFF -> SETTLE -> HANDOVER -> TRACK -> SETDOWN -> RELEASE
              -> ASIDE -> LAND -> DONE

* PREFLIGHT: vehicle and load tracked and converged, the mission feasible (the flight code
  passes the list of failures). After ``preflight_ok_s`` of passing checks the machine asks
  to ARM; once armed -> TAKEOFF. Failures that last ``preflight_timeout_s`` -> REFUSED (the
  vehicle never arms; the reason names every failed check). A vehicle that is armed and in
  the air is never refused into zero thrust: the flight code holds it during PREFLIGHT, and a
  mission that cannot start goes to FAILSAFE_LAND instead (the reason names the checks).
* TAKEOFF (vehicle-only control, cable slack): move to the point above the load at
  ``d_min - slack_margin`` (``d_min`` the shortest cable the tolerance allows); done when
  that segment is finished (the flight code holds ``segment_done`` back until its hover-thrust
  check is decided, :mod:`app.core.hover_thrust`). A failed hover-thrust check
  (``inputs.hover_thrust_refusal``) -> FAILSAFE_LAND at once: the load is never lifted; so
  does a failed inner-loop identification (``inputs.inner_loop_refusal``,
  :mod:`app.core.inner_loop_takeoff`: no safe fit of the law to the vehicle's rate loop).
* LIFTOFF (vehicle-only): one slow climb through every cable length the tolerance allows;
  the cable goes taut and the load leaves the floor. Done when the load is *measured*
  (``inputs.load_measured``: not predicted through a mocap gap) ``liftoff_height_m`` above
  the floor on a cable measured taut (``|P - p|`` at least the shortest length the tolerance allows, ``d (1 - cable_tolerance_frac) - taut_tol_m``): the
  configured length, which may be wrong by that tolerance, decides nothing else. The flight
  code then ends the climb (blended into a hold with the load 5 cm higher). If the climb
  segment ends first: failsafe land ("load did not lift off").
* SETTLE (vehicle-only hold): ``settle_s`` with the load speed below ``settle_speed_m_s``;
  after ``settle_max_s`` on a taut cable the hand-over happens anyway (the vehicle-only
  cascade does not damp the swing, the slung-load law does). Either way only with the load
  measured (not predicted through a gap: its stillness is then measured too)
  ``liftoff_height_m`` above the floor (the hand-over starts the horizontal motion):
  a load not clear of it by ``settle_max_s`` is a failsafe land. Meanwhile the flight code
  identifies the cable length and the load mass (:mod:`app.core.identification`); if they
  are out of tolerance (``inputs.handover_refusal``) when the load is settled (or overdue)
  the hand-over is refused at once: FAILSAFE_LAND (the reason has the identified values; no
  HOLD first: the identification is decided, waiting for the hold timeout would change nothing).
* HANDOVER: vehicle-only and slung-load commands blended over ``handover_blend_s``.
* TRACK (slung-load controller): the mission reference, blended in from the load position.
  When it ends: SETDOWN if the mission lands, otherwise HOVER (hold the last reference).
* SETDOWN (slung-load): to the set-down point and down to ``setdown_low_m`` above the floor.
* RELEASE (vehicle-only): descend until the cable is slack (load on the floor).
* ASIDE (vehicle-only): move to the landing point beside the load (cable stays slack).
* LAND (vehicle-only): descend until landed -> DONE (action DISARM). Below
  ``land_handoff_height_m`` above the floor the touchdown is the autopilot's (action LAND):
  PX4 reports "landed" (and so lets the app disarm) only from its land detector, which needs
  its own land mode or idle thrust; an offboard descent onto the floor never gets there.

Mission ``start = "hanging"``: PREFLIGHT sees the vehicle armed and flying with the load
hanging and goes straight to SETTLE.

Failsafes (checked every step in the phases named; first match wins, in this order):

============================ ============================================= =====================
trigger                      threshold                                     action
============================ ============================================= =====================
operator abort               ``inputs.abort``                              FAILSAFE_LAND
vehicle pose lost / stale    estimator: no vehicle sample for              FAILSAFE_LAND with
                             ``EstimatorConfig.vehicle_timeout_s``          action LAND (the
                             (0.1 s), or not converged; in the air on      autopilot lands)
                             the model: its ride-through limit
                             (``vehicle_ride_through_s``, 0.5 s + the
                             stream's delay)
numerical failure            NaN/inf in a command, or ``|U_x|`` <          HOLD (slung phases),
                             ``ux_min_frac`` (M+m) g (0.2): the thrust     FAILSAFE_LAND with
                             direction r = U_x/|U_x| is undefined          action LAND (others)
geofence breach              vehicle or load outside the mission box       FAILSAFE_LAND
load lost                    no load sample for ``load_timeout_s``         HOLD (slung phases),
                             (0.15 s; predicted until then), in the air    FAILSAFE_LAND (lift-off)
                             on the model ``load_ride_through_s`` (1.5 s)
cable slack / tension low    |P - p| < d - ``slack_tol_m`` (0.03 m), or    HOLD
(slung-load phases)          commanded tension m T < ``tension_min_frac``
                             m g (0.25), for ``slack_persist_s`` (0.1 s);
                             d the identified length
                             (``inputs.cable_length_est_m``)
estimator saturated          ``inputs.estimator_saturation`` (b_hat past   HOLD
(slung-load phases)          b_max) for ``saturation_persist_s`` (2 s)
setpoint out of limits       tilt > max tilt or thrust outside limits      HOLD
                             for ``setpoint_persist_s`` (0.3 s)
health watchdog              ``inputs.health`` (:mod:`app.core.health`):    HOLD, then
(slung-load phases)          load swing from its equilibrium direction     FAILSAFE_LAND
                             > 10 deg for 0.5 s; load error rms over 2 s   ``watchdog_hold_s``
                             > 0.1 m; a sustained oscillation (3 cycles    (3 s) later
                             in 0.5-5 Hz) of the commanded roll/pitch
                             rates (> 30 deg/s) or the cable angle
                             (> 3 deg)
watchdog hold over           ``watchdog_hold_s`` (3 s) in a HOLD the       FAILSAFE_LAND
                             watchdog asked for
hold timeout                 ``hold_timeout_s`` (10 s) in HOLD              FAILSAFE_LAND
============================ ============================================= =====================

HOLD is a vehicle-only position hold at the vehicle's position when it triggered (the load
weight feed-forward kept), the safe state when the slung-load law cannot be trusted.
A watchdog trip (the flight left its stated health bounds) is HOLD, then land: the hold
(``watchdog_hold_s``, 3 s, about two pendulum periods of a 0.5 m cable) lets the vehicle-only
cascade's swing damping calm the load before the descent, and the flight then lands
(FAILSAFE_LAND) whatever the watchdog sees; the mission is not resumed. Both reasons name
the bound and the figure (``watchdog: load swing 21.3 deg > 10 deg bound for 0.5 s: hold 3 s,
then land``).
FAILSAFE_LAND is a vehicle-only controlled descent at the current horizontal position;
without a vehicle pose the flight code asks the autopilot to land (action LAND), and so it
does below ``land_handoff_height_m``, as in LAND.
A takeover (``inputs.piloted``: the autopilot left the app's control without being asked: a
safety pilot's switch, a ground station, PX4's own failsafe) comes before everything: in the
air -> PILOT, a phase in which the machine checks nothing and asks nothing (the flight code's
commands are not sent; the person or the autopilot flying decides), until the disarm -> DONE;
before arming -> REFUSED. The takeover is the flight's failsafe reason.

Every transition is recorded as :class:`Transition` (time, from, to, reason); the first
failsafe reason is kept in ``failsafe``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

from app.core.mission import Start
from app.core.params import G_M_S2
from app.core.validation import check_number


class Phase(str, Enum):
    PREFLIGHT = "preflight"
    TAKEOFF = "takeoff"
    LIFTOFF = "liftoff"
    SETTLE = "settle"
    HANDOVER = "handover"
    TRACK = "track"
    HOVER = "hover"
    SETDOWN = "setdown"
    RELEASE = "release"
    ASIDE = "aside"
    LAND = "land"
    DONE = "done"
    HOLD = "hold"
    FAILSAFE_LAND = "failsafe_land"
    REFUSED = "refused"
    PILOT = "pilot"


class Action(str, Enum):
    """What the flight app asks of the autopilot besides the rate setpoint."""

    NONE = "none"
    ARM = "arm"
    LAND = "land"
    DISARM = "disarm"
    HOLD = "hold"


class Ph:
    """The members of :class:`Phase` as plain class attributes (``Ph.TRACK is Phase.TRACK``),
    for the per-tick code: on Python 3.11 a member looked up on its enum class costs about
    three times a plain class attribute."""

    PREFLIGHT = Phase.PREFLIGHT
    TAKEOFF = Phase.TAKEOFF
    LIFTOFF = Phase.LIFTOFF
    SETTLE = Phase.SETTLE
    HANDOVER = Phase.HANDOVER
    TRACK = Phase.TRACK
    HOVER = Phase.HOVER
    SETDOWN = Phase.SETDOWN
    RELEASE = Phase.RELEASE
    ASIDE = Phase.ASIDE
    LAND = Phase.LAND
    DONE = Phase.DONE
    HOLD = Phase.HOLD
    FAILSAFE_LAND = Phase.FAILSAFE_LAND
    REFUSED = Phase.REFUSED
    PILOT = Phase.PILOT


class Act:
    """The members of :class:`Action` as plain class attributes (as :class:`Ph`)."""

    NONE = Action.NONE
    ARM = Action.ARM
    LAND = Action.LAND
    DISARM = Action.DISARM
    HOLD = Action.HOLD


#: Phases flown by the slung-load controller (load feedback, cable assumed taut).
SLUNG_PHASES = frozenset({Phase.HANDOVER, Phase.TRACK, Phase.HOVER, Phase.SETDOWN})
#: Phases flown by the vehicle-only position controller.
VEHICLE_PHASES = frozenset({Phase.TAKEOFF, Phase.LIFTOFF, Phase.SETTLE, Phase.RELEASE, Phase.ASIDE,
                            Phase.LAND, Phase.HOLD, Phase.FAILSAFE_LAND})
#: Failsafes flown by the vehicle-only cascade after the slung-load phases, the load possibly
#: still hanging (its swing there is recorded apart: app.core.health.HealthMonitor.update_after).
AFTER_SLUNG_FAILSAFES = frozenset({Phase.HOLD, Phase.FAILSAFE_LAND})
#: Phases in which the vehicle is (or may be) in the air.
AIR_PHASES = SLUNG_PHASES | VEHICLE_PHASES
TERMINAL = frozenset({Phase.DONE, Phase.REFUSED})


@dataclass(frozen=True)
class PhaseParams:
    """Thresholds of transitions and failsafes (see the module table). Units in the names."""

    cable_length_m: float = 0.5
    load_weight_n: float = 0.144 * G_M_S2
    total_weight_n: float = (1.442 + 0.144) * G_M_S2
    floor_z_m: float = 0.0
    start: Start = Start.FLOOR
    land_after: bool = True
    liftoff_height_m: float = 0.1
    taut_tol_m: float = 0.02
    #: the cable may be this fraction shorter or longer than ``cable_length_m`` (lift-off)
    cable_tolerance_frac: float = 0.25
    settle_s: float = 2.0
    settle_speed_m_s: float = 0.1
    settle_max_s: float = 6.0
    handover_blend_s: float = 0.5
    slack_margin_m: float = 0.1
    preflight_ok_s: float = 0.5
    preflight_timeout_s: float = 5.0
    #: a floor start that is not armed this long after the pre-flight began is refused, however
    #: its checks came and went (a vehicle tracked on and off would otherwise wait for ever)
    preflight_max_s: float = 30.0
    slack_tol_m: float = 0.03
    slack_persist_s: float = 0.1
    tension_min_frac: float = 0.25
    ux_min_frac: float = 0.2
    setpoint_persist_s: float = 0.3
    hold_timeout_s: float = 10.0
    #: in LAND / FAILSAFE_LAND the autopilot lands the vehicle from below this height of its
    #: mocap position above the floor [m] (above its standing height: legs, marker offset)
    land_handoff_height_m: float = 0.2
    #: a b_hat held past b_max this long [s] is a failed check (HOLD, then land)
    saturation_persist_s: float = 2.0
    #: a HOLD the health watchdog asked for lasts this long [s], then FAILSAFE_LAND
    watchdog_hold_s: float = 3.0

    def __post_init__(self) -> None:
        for k in self.__dataclass_fields__:
            if k not in ("start", "land_after"):
                check_number(f"PhaseParams.{k}", getattr(self, k), lo=None if k == "floor_z_m" else 0.0)
        if not isinstance(self.start, str) or self.start not in tuple(Start):
            raise ValueError(f"PhaseParams.start must be 'floor' or 'hanging', got {self.start!r}")
        if not self.tension_min_frac < 1.0:
            raise ValueError("PhaseParams.tension_min_frac must be < 1")


@dataclass(frozen=True, init=False)
class PhaseInputs:
    """What the phase machine sees at one step (the flight code fills it every step).

    now_s: flight time [s]; armed / landed: autopilot status; vehicle_ok / load_ok: estimator
    freshness flags (ages [s] for the reasons); vehicle_pos_m, load_pos_m, load_vel_m_s: the
    estimate [m, m/s, world]; cable_dist_m: measured |P - p| [m]; preflight_failures: reasons
    the mission cannot start; segment_done: the phase's planned motion has finished;
    tension_cmd_n: physical tension m T commanded by the slung-load law [N] (NaN when not
    running); ux_norm_n: |U_x| [N] (NaN when not running); numeric_ok: every command finite;
    setpoint_violation: why the raw command broke a limit, or None; abort: True for the
    operator's abort, or the reason text of another (the app's supervisor);
    inside_geofence: None when inside, else the reason; cable_length_est_m: the identified
    cable length [m] (NaN: the configured one is used); handover_refusal: why the
    identification forbids the hand-over, or None; estimator_saturation: the text when b_hat
    is past its prior bound b_max this step, or None; hover_thrust_refusal: why the hover-thrust
    check on take-off forbids going on (:mod:`app.core.hover_thrust`), or None; inner_loop_refusal:
    why the inner-loop identification on take-off forbids lifting the load
    (:mod:`app.core.inner_loop_takeoff`), or None; handover_hold: why the hand-over must wait in
    SETTLE (a hanging start's inner-loop identification under way), or None; piloted: why
    the app no longer commands the vehicle (a takeover, module docstring), or None; health: the
    health watchdog's trip (:mod:`app.core.health`: the bound left and its figure), or None;
    load_measured: the load's estimate rests on a measurement (False while it is predicted
    through a mocap gap, :meth:`app.core.state_estimator.StateEstimator.predicted_s`).
    """

    now_s: float
    armed: bool = False
    landed: bool = True
    vehicle_ok: bool = True
    vehicle_age_s: float = 0.0
    load_ok: bool = True
    load_age_s: float = 0.0
    vehicle_pos_m: tuple = (0.0, 0.0, 0.0)
    load_pos_m: tuple = (0.0, 0.0, 0.0)
    load_speed_m_s: float = 0.0
    cable_dist_m: float = math.nan
    preflight_failures: tuple[str, ...] = ()
    segment_done: bool = False
    tension_cmd_n: float = math.nan
    ux_norm_n: float = math.nan
    numeric_ok: bool = True
    setpoint_violation: str | None = None
    abort: bool | str = False
    geofence_breach: str | None = None
    cable_length_est_m: float = math.nan
    handover_refusal: str | None = None
    estimator_saturation: str | None = None
    hover_thrust_refusal: str | None = None
    piloted: str | None = None
    health: str | None = None
    inner_loop_refusal: str | None = None
    handover_hold: str | None = None
    load_measured: bool = True

    def __init__(self, now_s, armed=False, landed=True, vehicle_ok=True, vehicle_age_s=0.0, load_ok=True,
                 load_age_s=0.0, vehicle_pos_m=(0.0, 0.0, 0.0), load_pos_m=(0.0, 0.0, 0.0), load_speed_m_s=0.0,
                 cable_dist_m=math.nan, preflight_failures=(), segment_done=False, tension_cmd_n=math.nan,
                 ux_norm_n=math.nan, numeric_ok=True, setpoint_violation=None, abort=False, geofence_breach=None,
                 cable_length_est_m=math.nan, handover_refusal=None, estimator_saturation=None,
                 hover_thrust_refusal=None, piloted=None, health=None, inner_loop_refusal=None, handover_hold=None,
                 load_measured=True):
        # the frozen dataclass's generated __init__ sets each field through object.__setattr__,
        # several times slower; one is made every control step (the defaults are the fields')
        d = self.__dict__
        d["now_s"], d["armed"], d["landed"], d["vehicle_ok"], d["vehicle_age_s"] = (now_s, armed, landed, vehicle_ok,
                                                                                   vehicle_age_s)
        d["load_ok"], d["load_age_s"], d["vehicle_pos_m"], d["load_pos_m"] = load_ok, load_age_s, vehicle_pos_m, load_pos_m
        d["load_speed_m_s"], d["cable_dist_m"], d["preflight_failures"] = load_speed_m_s, cable_dist_m, preflight_failures
        d["segment_done"], d["tension_cmd_n"], d["ux_norm_n"], d["numeric_ok"] = (segment_done, tension_cmd_n, ux_norm_n,
                                                                                  numeric_ok)
        d["setpoint_violation"], d["abort"], d["geofence_breach"] = setpoint_violation, abort, geofence_breach
        d["cable_length_est_m"], d["handover_refusal"], d["estimator_saturation"] = (cable_length_est_m, handover_refusal,
                                                                                     estimator_saturation)
        d["hover_thrust_refusal"] = hover_thrust_refusal
        d["piloted"] = piloted
        d["health"] = health
        d["inner_loop_refusal"] = inner_loop_refusal
        d["load_measured"] = load_measured
        d["handover_hold"] = handover_hold


@dataclass(frozen=True)
class Transition:
    time_s: float
    from_phase: Phase
    to_phase: Phase
    reason: str


@dataclass(frozen=True, init=False)
class PhaseDecision:
    phase: Phase
    action: Action
    reason: str
    entered: bool  # True on the step the phase was entered

    def __init__(self, phase, action, reason, entered):
        # as PhaseInputs: one is made every control step
        d = self.__dict__
        d["phase"], d["action"], d["reason"], d["entered"] = phase, action, reason, entered


class PhaseMachine:
    """The mission phase state machine (module docstring: transitions and failsafes)."""

    def __init__(self, params: PhaseParams | None = None):
        self.p = params or PhaseParams()
        self.phase = Ph.PREFLIGHT
        self.since_s: float | None = None
        self.reason = "start"
        self.failsafe: str | None = None
        self.transitions: list[Transition] = []
        self._timers: dict[str, float] = {}
        self._pending_action = Act.NONE

    # -- helpers ----------------------------------------------------------------------------
    def _go(self, now_s: float, to: Phase, reason: str, failsafe: bool = False, action: Action = Act.NONE) -> None:
        self.transitions.append(Transition(now_s, self.phase, to, reason))
        self.phase, self.since_s, self.reason = to, now_s, reason
        self._timers.clear()
        if failsafe and self.failsafe is None:
            self.failsafe = reason
        self._pending_action = action

    def _persist(self, key: str, cond: bool, now_s: float, hold_s: float) -> bool:
        """True once ``cond`` has held continuously for ``hold_s``."""
        if not cond:
            self._timers.pop(key, None)
            return False
        t0 = self._timers.setdefault(key, now_s)
        return now_s - t0 >= hold_s - 1e-12

    def time_in_phase(self, now_s: float) -> float:
        return 0.0 if self.since_s is None else now_s - self.since_s

    # -- the step ---------------------------------------------------------------------------
    def step(self, x: PhaseInputs) -> PhaseDecision:
        now = x.now_s
        if self.since_s is None:
            self.since_s = now
        before = len(self.transitions)
        self._pending_action = Act.NONE
        ph = self.phase
        if x.piloted is not None or ph == Ph.PILOT:
            self._piloted(x)
        elif ph in AIR_PHASES:
            self._failsafes(x)
        if len(self.transitions) == before and ph != Ph.PILOT and self.phase != Ph.PILOT:
            self._nominal(x)
        entered = len(self.transitions) > before
        action = self._pending_action
        if self.phase == Ph.PREFLIGHT and self._timers.get("arm_request") is not None and not x.armed:
            action = Act.ARM
        if self.phase == Ph.DONE and x.armed or self.phase == Ph.REFUSED and x.armed and x.landed:
            action = Act.DISARM
        if self.phase == Ph.FAILSAFE_LAND and not x.vehicle_ok:
            action = Act.LAND
        elif self.phase in (Ph.LAND, Ph.FAILSAFE_LAND) and x.armed and not x.landed \
                and x.vehicle_pos_m[2] - self.p.floor_z_m < self.p.land_handoff_height_m:
            action = Act.LAND
        if x.piloted is not None:
            action = Act.NONE  # nothing is asked of a vehicle someone else flies
        return PhaseDecision(self.phase, action, self.reason, entered)

    def _piloted(self, x: PhaseInputs) -> None:
        """A takeover (module docstring): PILOT in the air, REFUSED before arming; PILOT ends
        at the disarm."""
        now, ph = x.now_s, self.phase
        if ph == Ph.PILOT:
            if not x.armed:
                self._go(now, Ph.DONE, "disarmed while the pilot flew (the app did not command)")
        elif ph in TERMINAL:
            return
        elif ph == Ph.PREFLIGHT and not x.armed:
            self._go(now, Ph.REFUSED, f"taken over before take-off: {x.piloted}", True)
        else:
            self._go(now, Ph.PILOT, f"taken over: {x.piloted}", True)

    def _failsafes(self, x: PhaseInputs) -> None:
        p, now, ph = self.p, x.now_s, self.phase
        slung = ph in SLUNG_PHASES
        if x.abort and ph not in (Ph.FAILSAFE_LAND,):
            self._go(now, Ph.FAILSAFE_LAND, x.abort if isinstance(x.abort, str) else "operator abort", True)
            return
        if not x.vehicle_ok and ph != Ph.FAILSAFE_LAND:
            self._go(now, Ph.FAILSAFE_LAND,
                     f"vehicle pose lost or stale (last sample {x.vehicle_age_s:.3f} s ago): autopilot land", True, Act.LAND)
            return
        if ph == Ph.FAILSAFE_LAND:
            return
        if not x.numeric_ok or (slung and math.isfinite(x.ux_norm_n) and x.ux_norm_n < p.ux_min_frac * p.total_weight_n) \
                or (slung and not math.isfinite(x.ux_norm_n)):
            why = "non-finite command" if not x.numeric_ok or not math.isfinite(x.ux_norm_n) else \
                f"|U_x| = {x.ux_norm_n:.3f} N < {p.ux_min_frac * p.total_weight_n:.3f} N (thrust direction undefined)"
            if slung:
                self._go(now, Ph.HOLD, f"numerical failure: {why}", True)
            else:
                self._go(now, Ph.FAILSAFE_LAND, f"numerical failure: {why}", True, Act.LAND)
            return
        if x.geofence_breach is not None:
            self._go(now, Ph.FAILSAFE_LAND, f"geofence breach: {x.geofence_breach}", True)
            return
        if not x.load_ok and ph in frozenset({Ph.LIFTOFF, Ph.SETTLE}) | SLUNG_PHASES:
            why = f"load lost (last sample {x.load_age_s:.3f} s ago)"
            if slung:
                self._go(now, Ph.HOLD, why, True)
            else:
                self._go(now, Ph.FAILSAFE_LAND, why + " before the hand-over", True)
            return
        if slung:
            d = x.cable_length_est_m if math.isfinite(x.cable_length_est_m) else p.cable_length_m
            slack = math.isfinite(x.cable_dist_m) and x.cable_dist_m < d - p.slack_tol_m
            low = math.isfinite(x.tension_cmd_n) and x.tension_cmd_n < p.tension_min_frac * p.load_weight_n
            if self._persist("slack", slack or low, now, p.slack_persist_s):
                why = (f"cable slack: |P - p| = {x.cable_dist_m:.3f} m < d - {p.slack_tol_m} m" if slack else
                       f"tension too low: commanded {x.tension_cmd_n:.3f} N < {p.tension_min_frac} m g")
                self._go(now, Ph.HOLD, why, True)
                return
            if self._persist("saturation", x.estimator_saturation is not None, now, p.saturation_persist_s):
                self._go(now, Ph.HOLD, f"estimator saturated for {p.saturation_persist_s} s: {x.estimator_saturation}",
                         True)
                return
            if self._persist("setpoint", x.setpoint_violation is not None, now, p.setpoint_persist_s):
                self._go(now, Ph.HOLD, f"setpoint out of limits for {p.setpoint_persist_s} s: {x.setpoint_violation}", True)
                return
            if x.health is not None:
                self._go(now, Ph.HOLD, f"watchdog: {x.health}: hold {p.watchdog_hold_s:g} s, then land", True)
                self._timers["watchdog_hold"] = now
                return
        if ph == Ph.HOLD and "watchdog_hold" in self._timers \
                and now - self._timers["watchdog_hold"] >= p.watchdog_hold_s - 1e-12:
            self._go(now, Ph.FAILSAFE_LAND, f"watchdog: held {p.watchdog_hold_s:g} s after leaving the health bounds: "
                     "land", True)
            return
        if ph == Ph.HOLD and self.time_in_phase(now) >= p.hold_timeout_s:
            self._go(now, Ph.FAILSAFE_LAND, f"hold timeout ({p.hold_timeout_s} s)", True)

    def _nominal(self, x: PhaseInputs) -> None:
        p, now, ph = self.p, x.now_s, self.phase
        t_in = self.time_in_phase(now)
        if ph == Ph.PREFLIGHT:
            if x.abort:
                self._go(now, Ph.REFUSED, "operator abort before take-off", True)
                return
            fails = list(x.preflight_failures)
            if not x.vehicle_ok:
                fails.append("vehicle not tracked")
            if not x.load_ok:
                fails.append("load not tracked")
            airborne = x.armed and not x.landed
            if p.start == Start.HANGING:
                if fails:
                    if t_in >= p.preflight_timeout_s:
                        why = "pre-flight checks failed: " + "; ".join(fails)
                        if airborne:  # held so far; never dropped: land
                            self._go(now, Ph.FAILSAFE_LAND, f"mission refused in the air ({why}): land", True)
                        else:
                            self._go(now, Ph.REFUSED, why, True)
                    return
                if airborne:
                    self._go(now, Ph.SETTLE, "in the air with the load hanging: hold, then hand over")
                elif t_in >= p.preflight_timeout_s:
                    self._go(now, Ph.REFUSED, "mission starts hanging but the vehicle is not armed and flying", True)
                return
            if airborne:
                self._go(now, Ph.FAILSAFE_LAND,
                         "mission refused in the air (it starts on the floor but the vehicle is already flying): land", True)
                return
            if not x.armed and t_in >= p.preflight_max_s:
                why = ("; ".join(fails) + " (on and off)") if fails else "the autopilot did not arm"
                self._go(now, Ph.REFUSED, f"not armed {p.preflight_max_s:g} s after the pre-flight began: {why}", True)
                return
            if fails:
                self._timers.pop("arm_request", None)
                self._timers.pop("ok", None)
                if t_in >= p.preflight_timeout_s:
                    self._go(now, Ph.REFUSED, "pre-flight checks failed: " + "; ".join(fails), True)
                return
            if self._persist("ok", True, now, p.preflight_ok_s):
                self._timers.setdefault("arm_request", now)
                if x.armed:
                    self._go(now, Ph.TAKEOFF, "pre-flight checks passed and armed: climb with the cable slack")
            return
        if ph == Ph.TAKEOFF:
            if x.hover_thrust_refusal is not None:
                self._go(now, Ph.FAILSAFE_LAND, f"hover-thrust check failed: {x.hover_thrust_refusal}: land (the load "
                         "stays on the floor)", True)
            elif x.inner_loop_refusal is not None:
                self._go(now, Ph.FAILSAFE_LAND, f"inner-loop identification: {x.inner_loop_refusal} (the load stays "
                         "on the floor)", True)
            elif x.segment_done:
                self._go(now, Ph.LIFTOFF, "above the load with the cable slack: climb slowly to lift it")
            return
        if ph == Ph.LIFTOFF:
            # measured, not predicted through a gap: a prediction of the load on a cable of the
            # configured length would lift it off at the configured length's height
            lifted = x.load_ok and x.load_measured and x.load_pos_m[2] > p.floor_z_m + p.liftoff_height_m
            d_min = p.cable_length_m * (1.0 - p.cable_tolerance_frac)
            hanging = math.isfinite(x.cable_dist_m) and x.cable_dist_m >= d_min - p.taut_tol_m
            if lifted and hanging:
                self._go(now, Ph.SETTLE, f"load {x.load_pos_m[2] - p.floor_z_m:.3f} m above the floor on a taut cable "
                         f"(|P - p| = {x.cable_dist_m:.3f} m): lifted off")
            elif x.segment_done:
                self._go(now, Ph.FAILSAFE_LAND, "load did not lift off by the end of the climb" if x.load_measured else
                         "load not measured by the end of the climb (its marker hidden: predicted, not seen): "
                         "no lift-off on a prediction", True)
            return
        if ph == Ph.SETTLE:
            d = x.cable_length_est_m if math.isfinite(x.cable_length_est_m) else p.cable_length_m
            clear = x.load_ok and x.load_pos_m[2] > p.floor_z_m + p.liftoff_height_m
            settled = self._persist("still", x.load_measured and x.load_speed_m_s < p.settle_speed_m_s, now, 0.5) \
                and t_in >= p.settle_s and clear
            overdue = t_in >= p.settle_max_s and clear and x.load_measured and math.isfinite(x.cable_dist_m) \
                and x.cable_dist_m > d - p.taut_tol_m
            if x.handover_hold is not None and (settled or overdue):
                pass  # e.g. a hanging start's inner loop being identified: the hold goes on until it is decided
            elif (settled or overdue) and x.handover_refusal is not None:
                # decided: holding longer changes nothing (the identification is over), so land now
                self._go(now, Ph.FAILSAFE_LAND, f"hand-over refused: {x.handover_refusal}: land", True)
            elif settled:
                self._go(now, Ph.HANDOVER, f"load settled (speed {x.load_speed_m_s:.3f} m/s): hand over to the slung-load controller")
            elif overdue:
                self._go(now, Ph.HANDOVER, f"load still swinging (speed {x.load_speed_m_s:.3f} m/s) after {p.settle_max_s} s "
                         "on a taut cable: hand over, the slung-load controller damps the swing")
            elif t_in >= p.settle_max_s and x.load_ok and not clear:
                self._go(now, Phase.FAILSAFE_LAND, f"load {x.load_pos_m[2] - p.floor_z_m:.3f} m above the floor after "
                         f"{p.settle_max_s} s of settling, not clear of it ({p.liftoff_height_m} m): no hand-over, land",
                         True)
            return
        if ph == Ph.HANDOVER:
            if t_in >= p.handover_blend_s:
                self._go(now, Ph.TRACK, "hand-over blend complete: tracking the mission reference")
            return
        if ph == Ph.TRACK:
            if x.segment_done:
                if p.land_after:
                    self._go(now, Ph.SETDOWN, "mission reference finished: set the load down")
                else:
                    self._go(now, Ph.HOVER, "mission reference finished: holding the last reference")
            return
        if ph == Ph.SETDOWN:
            if x.segment_done:
                self._go(now, Ph.RELEASE, "load just above the floor: vehicle-only descent to release the tension")
            return
        if ph == Ph.RELEASE:
            d = x.cable_length_est_m if math.isfinite(x.cable_length_est_m) else p.cable_length_m
            if math.isfinite(x.cable_dist_m) and x.cable_dist_m < d - p.slack_margin_m:
                self._go(now, Ph.ASIDE, f"cable slack (|P - p| = {x.cable_dist_m:.3f} m): load on the floor")
            elif x.segment_done:
                self._go(now, Ph.FAILSAFE_LAND, "cable still taut at the end of the release descent", True)
            return
        if ph == Ph.ASIDE:
            if x.segment_done:
                self._go(now, Ph.LAND, "beside the load: land")
            return
        if ph in (Ph.LAND, Ph.FAILSAFE_LAND):
            if x.landed:
                self._go(now, Ph.DONE, "landed: disarm" if ph == Ph.LAND else f"landed after failsafe ({self.failsafe}): disarm")
            return
