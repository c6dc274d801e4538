"""PX4-like commander of the bench vehicle: arming, pre-arm checks, modes, failsafes, land
detector. Pure logic on simulated time: no I/O, no clock, no threads (the endpoint serializes
access with a lock).

What it reproduces (PX4 v1.14-1.17, see docs/bench.md "The bench vehicle: `slung sim`"):

* modes OFFBOARD, Hold (AUTO.LOITER), Takeoff (AUTO.TAKEOFF), Land (AUTO.LAND), and Position
  (POSCTL) as a safety pilot's switch with the sticks centred (it holds); other main modes are
  refused with a reason (the bench vehicle has no mission);
* arm/disarm (400) only with param1 exactly 1 or 0: any other value (NaN, 5, 0.5) is denied
  with a STATUSTEXT reason, as PX4 does;
* arming refused with a STATUSTEXT reason when pre-arm checks fail (no fused vision
  estimate, low battery, vehicle tilted, OFFBOARD without setpoints), forced arming
  (param2 = 21196) skips them; disarm refused in the air unless forced (kill);
* OFFBOARD available while setpoints keep arriving: the last one is younger than COM_OF_LOSS_T
  (PX4's ``OffboardChecks``: no minimum stream age, so a 1 s pre-stream is plenty);
  SET_ATTITUDE_TARGET applied only in OFFBOARD, with PX4's type_mask rules;
* offboard loss: no setpoint for COM_OF_LOSS_T -> the COM_OBL_RC_ACT action, announced; the
  failsafe clears (back to OFFBOARD) when the setpoint stream returns, as PX4 does; after a
  failsafe ends in a disarm the reported mode is the requested one again (OFFBOARD), as PX4;
* Land descends at PX4's speed profile: MPC_Z_V_AUTO_DN above MPC_LAND_ALT1, MPC_LAND_SPEED
  below MPC_LAND_ALT2, linear in between (height above home, the arming position);
* position loss (no fused vision for VISION_TIMEOUT_S) in Hold or Takeoff -> Land, announced;
* land detector (ground contact + low thrust + low speed for 0.5 s), "Landing detected",
  auto-disarm COM_DISARM_LAND after landing and COM_DISARM_PRFLT after arming without a
  takeoff.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from app.core.frames import quat_to_rotmat
from sim.px4 import params as P
from sim.px4 import events as E
from sim.px4.ekf2_fusion import Ekf2Fusion, PoseFrame
from sim.px4.params import ParamStore
from app.plumbing.frozen import fast_constructor
from sim.px4.position_control import (
    NedState,
    PositionController,
    PosSetpoint,
    attitude_rates,
    yaw_of_quat_ned,
)

#: PX4's magic param2 of arm/disarm (400) and flight termination that forces the command.
FORCE_MAGIC = 21196

#: Modes that need EKF2's local position (``mode_requirements.cpp``; Hold a global one too).
#: Land needs only a relaxed one and falls back to Descend without: the bench's Land is that.
_NEEDS_LOCAL_POSITION = frozenset({"HOLD", "TAKEOFF", "POSCTL"})
#: Land detector: ground contact, thrust low and speed low for this long [s].
LAND_DETECT_S = 0.5
LAND_DETECT_MAX_SPEED_M_S = 0.5
#: Pre-arm: maximum tilt [deg] for arming.
ARM_MAX_TILT_DEG = 30.0
#: Land mode after ground contact ramps the thrust from its value to MPC_THR_MIN in [s].
LAND_THRUST_RAMP_S = 1.0
#: Takeoff ends (-> Hold) within this vertical distance of the target [m].
TAKEOFF_DONE_TOL_M = 0.1


def _uses_body_rates(type_mask: int) -> bool:
    """PX4 flies a SET_ATTITUDE_TARGET's body rates when neither roll nor pitch rate is ignored
    (the yaw rate alone may be); otherwise its attitude, unless that is ignored too."""
    return not type_mask & (mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                            | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE)


class MainMode(IntEnum):
    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7


class AutoSubMode(IntEnum):
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6


class NavState(IntEnum):
    """The navigation states the emulator flies."""

    HOLD = 1
    TAKEOFF = 2
    LAND = 3
    OFFBOARD = 4
    POSCTL = 5  # Position mode with the pilot's sticks centred: holds where it was entered


#: the navigation states of :data:`_NEEDS_LOCAL_POSITION` (asked every physics tick)
_NAV_NEEDS_LOCAL_POSITION = frozenset(n for n in NavState if n.name in _NEEDS_LOCAL_POSITION)

NAV_NAMES = {NavState.HOLD: "Hold", NavState.TAKEOFF: "Takeoff", NavState.LAND: "Land", NavState.OFFBOARD: "Offboard",
             NavState.POSCTL: "Position"}
_NAV_CUSTOM = {
    NavState.POSCTL: (MainMode.POSCTL, 0),
    NavState.HOLD: (MainMode.AUTO, AutoSubMode.LOITER),
    NavState.TAKEOFF: (MainMode.AUTO, AutoSubMode.TAKEOFF),
    NavState.LAND: (MainMode.AUTO, AutoSubMode.LAND),
    NavState.OFFBOARD: (MainMode.OFFBOARD, 0),
}


@dataclass(frozen=True, slots=True)
class VehicleView:
    """What the commander needs of the vehicle each physics tick (PX4 frames: NED / FRD).

    ``t_s`` is simulated time [s]; ``on_ground`` the simulator's ground-contact flag;
    ``battery_v`` the battery terminal voltage [V]."""

    t_s: float
    pos_ned_m: np.ndarray
    vel_ned_m_s: np.ndarray
    quat_ned_frd_wxyz: np.ndarray
    rate_frd_rad_s: np.ndarray
    on_ground: bool
    battery_v: float


@dataclass(frozen=True, slots=True)
class ActuatorCommand:
    """What goes to the simulator: armed flag, body rates FRD [rad/s], thrust 0..1."""

    armed: bool
    rate_frd_rad_s: np.ndarray
    thrust_norm: float


_make_actuator_command = fast_constructor(ActuatorCommand)


@dataclass(frozen=True, slots=True)
class CommandResult:
    result: int
    text: str | None = None


@dataclass(frozen=True, slots=True)
class AttitudeTarget:
    """One SET_ATTITUDE_TARGET as received (body rates FRD [rad/s], q FRD->NED, thrust 0..1)."""

    t_s: float
    type_mask: int
    q_ned_frd_wxyz: tuple[float, float, float, float]
    rate_frd_rad_s: tuple[float, float, float]
    thrust_norm: float


@dataclass
class _Stats:
    setpoints_received: int = 0
    setpoints_applied: int = 0
    setpoints_rejected: int = 0
    offboard_losses: int = 0


class Commander:
    """The state machine. Call :meth:`step` every physics tick; the ``handle_*`` / ``on_*``
    methods from the MAVLink side (under the same lock)."""

    def __init__(self, params: ParamStore):
        self.params = params
        self.pos_ctl = PositionController(params)
        self.nav = NavState.HOLD
        self.armed = False
        self.failsafe_active = False
        self._intent = NavState.HOLD  # the mode the user asked for (failsafe returns to it)
        self._nav_after_disarm = NavState.HOLD  # the last asked mode that does not prevent arming
        self.t_s = 0.0
        self._view: VehicleView | None = None
        self._texts: list[tuple[int, str]] = []
        self.stats = _Stats()
        # setpoint stream
        self._sp: AttitudeTarget | None = None
        self._sp_last_s = -math.inf
        # what EKF2 fuses (vision, magnetometer) and knows; a global origin the lab may set
        self.ekf = Ekf2Fusion(params)
        self.global_origin_set = False
        # arming / land detector
        self._armed_at_s = -math.inf
        self._took_off = False
        self.landed = True
        self._landed_candidate_since = math.inf
        self._landed_at_s = -math.inf
        self._ground_contact_since = math.inf
        self._last_thrust = 0.0
        self._land_ramp_from = 0.0
        # position-mode setpoint (NED) and targets
        self._hold_pos = np.full(3, math.nan)
        self._hold_yaw = 0.0
        self._takeoff_z_ned = math.nan
        self._home_z_ned = 0.0
        self._land_vz_sp = 0.0  # Land's descent setpoint, ramped at MPC_ACC_DOWN_MAX [m/s]
        self.applied_target: AttitudeTarget | None = None  # last OFFBOARD setpoint applied
        #: what ATTITUDE_TARGET echoes: the OFFBOARD setpoint, or the position controller's
        #: attitude / rate / thrust setpoint in Hold, Takeoff and Land (type_mask 0)
        self.echo_target: AttitudeTarget | None = None
        self.last_command = ActuatorCommand(False, np.zeros(3), 0.0)

    # ------------------------------------------------------------------ outputs
    def pop_status_texts(self) -> list[tuple[int, str]]:
        out, self._texts = self._texts, []
        return out

    def say(self, severity: int, text: str) -> None:
        self._texts.append((severity, text[:50]))

    @property
    def base_mode(self) -> int:
        b = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            b |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        if self.nav == NavState.OFFBOARD:
            b |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        else:
            b |= (mavlink.MAV_MODE_FLAG_AUTO_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
                  | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED)
        return b

    @property
    def custom_mode(self) -> int:
        main, sub = _NAV_CUSTOM[self.nav]
        return (int(sub) << 24) | (int(main) << 16)

    @property
    def landed_state(self) -> int:
        if self.landed:
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if self.nav == NavState.TAKEOFF:
            return mavlink.MAV_LANDED_STATE_TAKEOFF
        if self.nav == NavState.LAND:
            return mavlink.MAV_LANDED_STATE_LANDING
        return mavlink.MAV_LANDED_STATE_IN_AIR

    def vision_ok(self) -> bool:
        """EKF2 has a local position (it fuses the vision position)."""
        return self.ekf.state(self.t_s).local_position

    def global_position_ok(self) -> bool:
        """EKF2 has a global position: a local one and a global origin (the bench has no GNSS)."""
        return self.global_origin_set and self.vision_ok()

    def mode_available(self, nav: NavState) -> str | None:
        """None when PX4 could run ``nav`` now, else its reason (``mode_requirements.cpp``)."""
        if nav == NavState.HOLD and not self.global_position_ok():
            return "Switching to Hold is currently not available"
        if nav in _NAV_NEEDS_LOCAL_POSITION and not self.vision_ok():
            return f"Switching to {NAV_NAMES[nav]} is currently not available"
        return None

    def offboard_available(self) -> bool:
        """PX4: the last offboard setpoint is younger than COM_OF_LOSS_T."""
        return self.t_s - self._sp_last_s < self.params.get("COM_OF_LOSS_T")

    def prearm_ok(self) -> bool:
        """``not prearm_failures()``, without building the reasons (the bench vehicle asks on
        every physics tick for the SYS_STATUS health bit)."""
        if not self.ekf.state(self.t_s).yaw_align or self.mode_available(self.nav) is not None:  # ekf.prearm_failures
            return False
        v = self._view
        if v is not None:
            if not self.params.battery_remaining(v.battery_v) >= self.params.get("BAT_LOW_THR"):
                return False
            # R[2, 2] of quat_to_rotmat, the same float expression: the NED z of body z (down)
            _, x, y, _ = v.quat_ned_frd_wxyz.tolist() if type(v.quat_ned_frd_wxyz) is np.ndarray \
                else (float(c) for c in v.quat_ned_frd_wxyz)
            if math.degrees(math.acos(max(-1.0, min(1.0, 1 - 2 * (x * x + y * y))))) > ARM_MAX_TILT_DEG:
                return False
        return not (self.nav == NavState.OFFBOARD and not self.offboard_available())

    def prearm_failures(self) -> list[str]:
        """Reasons arming would be refused now (empty when the checks pass)."""
        reasons = list(self.ekf.prearm_failures(self.t_s))
        why = self.mode_available(self.nav)
        if why is not None:
            reasons.append(f"Arming denied: {NAV_NAMES[self.nav]} needs a "
                           + ("global" if self.nav == NavState.HOLD else "local") + " position")
        v = self._view
        if v is not None:
            rem = self.params.battery_remaining(v.battery_v)
            if not rem >= self.params.get("BAT_LOW_THR"):
                reasons.append(f"Preflight Fail: low battery {v.battery_v:.2f} V")
            z_body_down = quat_to_rotmat(v.quat_ned_frd_wxyz)[:, 2]  # body z (down) in NED
            tilt = math.degrees(math.acos(max(-1.0, min(1.0, z_body_down[2]))))
            if tilt > ARM_MAX_TILT_DEG:
                reasons.append(f"Preflight Fail: vehicle tilted {tilt:.0f} deg")
        if self.nav == NavState.OFFBOARD and not self.offboard_available():
            reasons.append("Arming denied: no offboard setpoints")
        return reasons

    def arming_checks(self) -> list[E.ArmingCheck]:
        """The failing checks as PX4's health and arming-check report lists them (for every
        mode group, not only the current one; :mod:`sim.px4.events`): the same conditions
        as :meth:`prearm_failures`."""
        out = []
        if self.ekf.prearm_failures(self.t_s):
            # estimatorCheck.cpp: the groups that need an attitude (not Manual, not Acro)
            out.append(E.ArmingCheck("check_estimator_heading_not_stable",
                                     E.ALL_MODES & ~E.modes("manual", "acro"), "local_position_estimate"))
        if not self.vision_ok():
            out.append(E.ArmingCheck("check_modes_local_pos", E.modes("posctl", "loiter", "takeoff", "mission", "rtl"),
                                     "local_position_estimate"))
        if not self.global_position_ok():
            out.append(E.ArmingCheck("check_modes_global_pos", E.modes("loiter", "mission", "rtl"),
                                     "global_position_estimate"))
        if not self.offboard_available():
            out.append(E.ArmingCheck("check_modes_offboard_signal", E.modes("offboard"), "system"))
        v = self._view
        if v is not None:
            if not self.params.battery_remaining(v.battery_v) >= self.params.get("BAT_LOW_THR"):
                out.append(E.ArmingCheck("check_battery_low", E.ALL_MODES, "battery", E.LOG_CRITICAL))
            _, x, y, _ = (float(c) for c in v.quat_ned_frd_wxyz)
            if math.degrees(math.acos(max(-1.0, min(1.0, 1 - 2 * (x * x + y * y))))) > ARM_MAX_TILT_DEG:
                out.append(E.ArmingCheck("check_failure_detector_roll", E.ALL_MODES, "system"))
        return out

    # ------------------------------------------------------------------ inputs
    def on_vision(self, t_s: float, frame: PoseFrame = PoseFrame.NED) -> None:
        """A vision message that EKF2 routes to itself arrived at simulated time ``t_s``, with
        pose frame ``frame`` (:func:`sim.px4.ekf2_fusion.classify_odometry`)."""
        self.ekf.on_vision(t_s, frame)

    def set_global_origin(self) -> None:
        """SET_GPS_GLOBAL_ORIGIN: with a local position EKF2 then has a global one (Hold works)."""
        self.global_origin_set = True

    def on_attitude_target(self, sp: AttitudeTarget) -> None:
        """A SET_ATTITUDE_TARGET arrived (always recorded; applied only in OFFBOARD)."""
        self.stats.setpoints_received += 1
        self._sp_last_s = sp.t_s
        use_rates = _uses_body_rates(sp.type_mask)
        use_att = not (sp.type_mask & mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE)
        if not (use_rates or use_att):
            self.stats.setpoints_rejected += 1
            return
        # A non-finite value in a field that is used would reach the rate loop: reject the
        # setpoint (the previous one stays; the stream still counts as alive, as on PX4).
        isf = math.isfinite
        if use_rates:
            r = sp.rate_frd_rad_s
            ok = isf(r[0]) and isf(r[1]) and (bool(sp.type_mask & mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)
                                              or isf(r[2]))
            q_norm = 1.0
        else:
            w, x, y, z = sp.q_ned_frd_wxyz
            ok = isf(w) and isf(x) and isf(y) and isf(z)
            q_norm = math.sqrt(w * w + x * x + y * y + z * z) if use_att else 1.0
        if not sp.type_mask & mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE:
            ok = ok and isf(sp.thrust_norm)
        if not ok or not q_norm > 0.5:
            self.stats.setpoints_rejected += 1
            if self.stats.setpoints_rejected == 1 or self.stats.setpoints_rejected % 1000 == 0:
                self.say(mavlink.MAV_SEVERITY_WARNING,
                         f"Setpoint rejected: non-finite or bad q ({self.stats.setpoints_rejected})")
            return
        if use_att and not use_rates:
            q = np.asarray(sp.q_ned_frd_wxyz, dtype=float) / q_norm
            sp = AttitudeTarget(sp.t_s, sp.type_mask, tuple(float(c) for c in q), sp.rate_frd_rad_s, sp.thrust_norm)
        self._sp = sp
        if self.failsafe_active and self._intent == NavState.OFFBOARD and self.offboard_available():
            self.failsafe_active = False
            self._set_nav(NavState.OFFBOARD)
            self.say(mavlink.MAV_SEVERITY_INFO, "Offboard setpoints regained: Offboard")
        if self.nav == NavState.OFFBOARD:
            # PX4 publishes an OFFBOARD setpoint on receipt, armed or not, whoever sent it
            # (mavlink_receiver.cpp): ATTITUDE_TARGET echoes it
            self.echo_target = sp

    def handle_command(self, t_s: float, command: int, p: tuple[float, ...]) -> CommandResult:
        """Answer one COMMAND_LONG of the commander's set (ids above); others UNSUPPORTED."""
        self.t_s = max(self.t_s, t_s)
        p = tuple(p) + (math.nan,) * (7 - len(p))
        if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            # param1 is 1 (arm) or 0 (disarm), nothing else: PX4 refuses any other value
            # ("Unsupported ARM_DISARM param") rather than reading 5 or NaN as a wish to arm.
            if p[0] not in (0.0, 1.0):
                text = f"Unsupported ARM_DISARM param: {p[0]:.3f}"
                self.say(mavlink.MAV_SEVERITY_CRITICAL, text)
                return CommandResult(mavlink.MAV_RESULT_DENIED, text)
            force = int(round(p[1])) == FORCE_MAGIC if math.isfinite(p[1]) else False
            return self.arm(force) if p[0] == 1.0 else self.disarm(force, "Disarmed by external command")
        if command == mavlink.MAV_CMD_DO_SET_MODE:
            return self._set_mode_cmd(p)
        if command == mavlink.MAV_CMD_NAV_LAND:
            return self._request_nav(NavState.LAND)
        if command == mavlink.MAV_CMD_NAV_TAKEOFF:
            return self._takeoff_cmd(p[6])
        if command == mavlink.MAV_CMD_DO_FLIGHTTERMINATION:
            if p[0] >= 0.5:
                self.say(mavlink.MAV_SEVERITY_CRITICAL, "Flight termination active")
                self._do_disarm("Disarmed by flight termination")
            return CommandResult(mavlink.MAV_RESULT_ACCEPTED)
        return CommandResult(mavlink.MAV_RESULT_UNSUPPORTED)

    # ------------------------------------------------------------------ actions
    def arm(self, force: bool = False) -> CommandResult:
        if self.armed:
            return CommandResult(mavlink.MAV_RESULT_ACCEPTED)
        if not force:
            reasons = self.prearm_failures()
            if reasons:
                for r in reasons:
                    self.say(mavlink.MAV_SEVERITY_CRITICAL, r)
                return CommandResult(mavlink.MAV_RESULT_DENIED, reasons[0])
        self.armed = True
        self._armed_at_s = self.t_s
        # PX4 sets home at arming; Land's speed profile uses the height above it.
        self._home_z_ned = float(self._view.pos_ned_m[2]) if self._view is not None else 0.0
        self._took_off = not self.landed  # armed in the air: flying already
        self.pos_ctl.reset()
        self.say(mavlink.MAV_SEVERITY_INFO, "Armed by external command" + (" (forced)" if force else ""))
        return CommandResult(mavlink.MAV_RESULT_ACCEPTED)

    def disarm(self, force: bool, why: str) -> CommandResult:
        if not self.armed:
            return CommandResult(mavlink.MAV_RESULT_ACCEPTED)
        if not force and not self.landed:
            self.say(mavlink.MAV_SEVERITY_CRITICAL, "Disarming denied: not landed")
            return CommandResult(mavlink.MAV_RESULT_DENIED, "Disarming denied: not landed")
        self._do_disarm(why + (" (kill)" if force and not self.landed else ""))
        return CommandResult(mavlink.MAV_RESULT_ACCEPTED)

    def _do_disarm(self, why: str) -> None:
        if self.armed:
            self.armed = False
            self.say(mavlink.MAV_SEVERITY_INFO, why)
        # PX4 (UserModeIntention::onDisarm): a disarm ends any failsafe, and the mode becomes
        # the last one the user asked for that does not prevent arming: not Land, not Takeoff.
        # After an app's flight that landed in Land (or a failsafe landing): OFFBOARD again,
        # where PX4 is not armable until setpoints stream.
        self.failsafe_active = False
        self._intent = self._nav_after_disarm
        self._set_nav(self._nav_after_disarm)

    def _set_mode_cmd(self, p) -> CommandResult:
        base = int(p[0]) if math.isfinite(p[0]) else 0
        if not base & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            self.say(mavlink.MAV_SEVERITY_WARNING, "Set mode denied: custom mode flag not set")
            return CommandResult(mavlink.MAV_RESULT_UNSUPPORTED, "custom mode flag not set")
        main = int(p[1]) if math.isfinite(p[1]) else 0
        sub = int(p[2]) if math.isfinite(p[2]) else 0
        if main == MainMode.OFFBOARD:
            return self._request_nav(NavState.OFFBOARD)
        if main == MainMode.POSCTL:
            return self._request_nav(NavState.POSCTL)
        if main == MainMode.AUTO and sub == AutoSubMode.LOITER:
            return self._request_nav(NavState.HOLD)
        if main == MainMode.AUTO and sub == AutoSubMode.LAND:
            return self._request_nav(NavState.LAND)
        if main == MainMode.AUTO and sub == AutoSubMode.TAKEOFF:
            return self._takeoff_cmd(math.nan)
        name = MainMode(main).name if main in MainMode._value2member_map_ else str(main)
        text = f"Mode {name}/{sub} not available on the bench vehicle"
        self.say(mavlink.MAV_SEVERITY_CRITICAL, text)
        return CommandResult(mavlink.MAV_RESULT_DENIED, text)

    def _request_nav(self, nav: NavState) -> CommandResult:
        # PX4 always allows a mode change while disarmed (UserModeIntention::change); arming then
        # checks the mode (arming in Hold without a global position is refused)
        why = self.mode_available(nav) if nav != self.nav and self.armed else None
        if why is not None:
            self.say(mavlink.MAV_SEVERITY_CRITICAL, why)
            return CommandResult(mavlink.MAV_RESULT_TEMPORARILY_REJECTED, why)
        if nav == NavState.OFFBOARD and not self.offboard_available():
            text = "Switching to Offboard denied: no setpoint stream"
            self.say(mavlink.MAV_SEVERITY_CRITICAL, text)
            return CommandResult(mavlink.MAV_RESULT_DENIED, text)
        self._intent = nav
        if nav in (NavState.HOLD, NavState.OFFBOARD, NavState.POSCTL):
            self._nav_after_disarm = nav
        self.failsafe_active = False
        self._set_nav(nav)
        return CommandResult(mavlink.MAV_RESULT_ACCEPTED)

    def _takeoff_cmd(self, alt_amsl_m: float) -> CommandResult:
        if not self.armed:
            text = "Takeoff denied: disarmed"
            self.say(mavlink.MAV_SEVERITY_CRITICAL, text)
            return CommandResult(mavlink.MAV_RESULT_DENIED, text)
        why = self.mode_available(NavState.TAKEOFF)
        if why is not None:
            self.say(mavlink.MAV_SEVERITY_CRITICAL, why)
            return CommandResult(mavlink.MAV_RESULT_TEMPORARILY_REJECTED, why)
        v = self._view
        z0 = float(v.pos_ned_m[2]) if v is not None else 0.0
        # Home is at 0 m AMSL on the bench: a finite param7 is an altitude above the origin.
        alt = alt_amsl_m if math.isfinite(alt_amsl_m) else -z0 + self.params.get("MIS_TAKEOFF_ALT")
        self._takeoff_z_ned = -alt
        self._intent = NavState.TAKEOFF
        self.failsafe_active = False
        self._set_nav(NavState.TAKEOFF)
        return CommandResult(mavlink.MAV_RESULT_ACCEPTED)

    def _set_nav(self, nav: NavState) -> None:
        if nav == self.nav:
            return
        old = self.nav
        self.nav = nav
        v = self._view
        if v is not None and nav in (NavState.HOLD, NavState.LAND, NavState.TAKEOFF, NavState.POSCTL):
            self._hold_pos = np.array(v.pos_ned_m, dtype=float)
            self._hold_yaw = yaw_of_quat_ned(v.quat_ned_frd_wxyz)
            if old == NavState.OFFBOARD:
                # Bumpless entry: PX4 seeds the thrust integrator with the current thrust.
                self.pos_ctl.reset()
        self._land_ramp_from = self._last_thrust
        self._ground_contact_since = math.inf
        if v is not None:
            self._land_vz_sp = float(v.vel_ned_m_s[2])  # the descent setpoint starts at the velocity
        self.say(mavlink.MAV_SEVERITY_INFO, f"Mode: {NAV_NAMES[nav]}")

    # ------------------------------------------------------------------ the tick
    def step(self, dt_s: float, view: VehicleView) -> ActuatorCommand:
        """Advance to ``view.t_s``: failsafes, land detector, auto-disarm, then the command."""
        self._view = view
        self.t_s = view.t_s
        t = view.t_s
        # Offboard loss (PX4 checks it only while flying OFFBOARD armed).
        if self.armed and self.nav == NavState.OFFBOARD and t - self._sp_last_s > self.params.get("COM_OF_LOSS_T"):
            self._offboard_lost(t - self._sp_last_s)

        # The land detector judges the thrust of the previous tick (PX4 runs it on the last
        # published actuator setpoint), before this tick's control uses its verdict.
        self._land_detector(view, self.last_command)
        # Position lost (no fused vision) in a mode that needs it: PX4's failsafe lands. Its
        # Land would then descend without holding x/y; here x/y still comes from the truth.
        if self.armed and not self.landed and self.nav in (NavState.HOLD, NavState.TAKEOFF, NavState.POSCTL) \
                and not self.vision_ok():
            self.say(mavlink.MAV_SEVERITY_CRITICAL, "Failsafe: no position estimate, Land")
            self.failsafe_active = True
            self._set_nav(NavState.LAND)
        cmd = self._control(dt_s, view)  # disarmed: (False, 0, 0)
        self._last_thrust = cmd.thrust_norm
        self.last_command = cmd
        return cmd

    def _offboard_lost(self, age_s: float) -> None:
        self.stats.offboard_losses += 1
        act = int(self.params.get("COM_OBL_RC_ACT"))
        names = {P.OBL_ACT_LAND: "Land", P.OBL_ACT_HOLD: "Hold", P.OBL_ACT_TERMINATE: "Terminate", P.OBL_ACT_DISARM: "Disarm"}
        self.say(mavlink.MAV_SEVERITY_CRITICAL,
                 f"Offboard lost ({age_s:.1f}s): failsafe {names.get(act, 'Land' if act in (2, 3) else 'Hold')}")
        self.failsafe_active = True
        self._intent = NavState.OFFBOARD
        if act in (P.OBL_ACT_TERMINATE, P.OBL_ACT_DISARM):
            self._do_disarm("Disarmed by offboard-loss failsafe")
        elif act in (P.OBL_ACT_LAND, P.OBL_ACT_MANUAL, P.OBL_ACT_RTL):
            # Manual needs RC and RTL a home return the bench does not fly: both land here.
            self._set_nav(NavState.LAND)
        elif self.mode_available(NavState.HOLD) is None:  # Position, Altitude, Hold
            self._set_nav(NavState.HOLD)
        else:
            # PX4's failsafe falls back to the next action it can run: without a global
            # position (a lab without GNSS or a global origin) Hold cannot, Land can.
            self.say(mavlink.MAV_SEVERITY_CRITICAL, "Hold not available (no global position): Land")
            self._set_nav(NavState.LAND)

    def _ned_state(self, v: VehicleView) -> NedState:
        return NedState(v.pos_ned_m, v.vel_ned_m_s, v.quat_ned_frd_wxyz, v.rate_frd_rad_s)

    def _control(self, dt_s: float, v: VehicleView) -> ActuatorCommand:
        if not self.armed:
            return ActuatorCommand(False, np.zeros(3), 0.0)
        thr_min = self.params.get("MPC_THR_MIN")
        if self.nav == NavState.OFFBOARD:
            sp = self._sp
            if sp is None:
                return ActuatorCommand(True, np.zeros(3), thr_min)
            if _uses_body_rates(sp.type_mask):
                rate = np.array(sp.rate_frd_rad_s, dtype=float)
                if sp.type_mask & mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE:
                    rate[2] = 0.0
            else:
                rate = attitude_rates(v.quat_ned_frd_wxyz, np.array(sp.q_ned_frd_wxyz), self.params)
            thrust = self._last_thrust if sp.type_mask & mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE else sp.thrust_norm
            self.stats.setpoints_applied += 1 if self.applied_target is not sp else 0
            self.applied_target = sp
            self.echo_target = sp
            return _make_actuator_command(True, rate, float(min(max(thrust, 0.0), 1.0)))

        if self.landed and self.nav != NavState.TAKEOFF:
            # Hold or Land on the ground: idle, as PX4 does until auto-disarm.
            return ActuatorCommand(True, np.zeros(3), thr_min)

        ned = self._ned_state(v)
        if self.nav == NavState.TAKEOFF:
            sp = PosSetpoint(
                np.array([self._hold_pos[0], self._hold_pos[1], self._takeoff_z_ned]),
                np.zeros(3),
                self._hold_yaw,
                vel_limit_up_m_s=self.params.get("MPC_TKO_SPEED"),
            )
            out = self._pos_update(dt_s, ned, sp)
            if abs(v.pos_ned_m[2] - self._takeoff_z_ned) < TAKEOFF_DONE_TOL_M:
                self.say(mavlink.MAV_SEVERITY_INFO, "Takeoff complete")
                self._intent = NavState.HOLD
                self._set_nav(NavState.HOLD)
                self._hold_pos = np.array([self._hold_pos[0], self._hold_pos[1], self._takeoff_z_ned])
            return ActuatorCommand(True, out.rate_frd_rad_s, out.thrust_norm)
        if self.nav == NavState.LAND:
            if v.on_ground:
                if self._ground_contact_since == math.inf:
                    self._ground_contact_since = v.t_s
                    self._land_ramp_from = self._last_thrust
                frac = min(1.0, (v.t_s - self._ground_contact_since) / LAND_THRUST_RAMP_S)
                thrust = self._land_ramp_from + (thr_min - self._land_ramp_from) * frac
                return ActuatorCommand(True, np.zeros(3), float(thrust))
            # PX4's trajectory generator limits the setpoint's acceleration (MPC_ACC_DOWN_MAX)
            # and feeds that acceleration forward
            target = self.land_speed_m_s(self._home_z_ned - float(v.pos_ned_m[2]))
            dv = self.params.get("MPC_ACC_DOWN_MAX") * dt_s
            prev = self._land_vz_sp
            self._land_vz_sp = min(max(target, prev - dv), prev + dv)
            sp = PosSetpoint(
                np.array([self._hold_pos[0], self._hold_pos[1], math.nan]),
                np.array([0.0, 0.0, self._land_vz_sp]),
                self._hold_yaw,
                vel_limit_dn_m_s=self.params.get("MPC_Z_V_AUTO_DN"),
                acc_ff_ned_m_s2=np.array([0.0, 0.0, (self._land_vz_sp - prev) / dt_s if dt_s > 0.0 else 0.0]),
            )
            out = self._pos_update(dt_s, ned, sp)
            return ActuatorCommand(True, out.rate_frd_rad_s, out.thrust_norm)
        # HOLD (or Position with the sticks centred) in the air
        if not np.all(np.isfinite(self._hold_pos)):
            self._hold_pos = np.array(v.pos_ned_m, dtype=float)
            self._hold_yaw = yaw_of_quat_ned(v.quat_ned_frd_wxyz)
        sp = PosSetpoint(self._hold_pos, np.zeros(3), self._hold_yaw)
        out = self._pos_update(dt_s, ned, sp)
        return ActuatorCommand(True, out.rate_frd_rad_s, out.thrust_norm)

    def land_speed_m_s(self, height_m: float) -> float:
        """Land's descent speed [m/s] at ``height_m`` above home (PX4 ``math::gradual``):
        MPC_LAND_SPEED at or below MPC_LAND_ALT2, MPC_Z_V_AUTO_DN at or above MPC_LAND_ALT1
        (PX4 raises ALT1 to ALT2 when set below it), linear in between."""
        p = self.params
        slow, fast = p.get("MPC_LAND_SPEED"), p.get("MPC_Z_V_AUTO_DN")
        alt2 = p.get("MPC_LAND_ALT2")
        alt1 = max(p.get("MPC_LAND_ALT1"), alt2)
        if not height_m > alt2:
            return slow
        if height_m >= alt1:
            return fast
        return slow + (fast - slow) * (height_m - alt2) / (alt1 - alt2)

    def _pos_update(self, dt_s: float, ned: NedState, sp: PosSetpoint):
        out = self.pos_ctl.update(dt_s, ned, sp)
        q = out.q_sp_ned_frd_wxyz
        self.echo_target = AttitudeTarget(self.t_s, 0, tuple(float(c) for c in q),
                                          tuple(float(c) for c in out.rate_frd_rad_s), out.thrust_norm)
        return out

    def start_land_detector(self, on_ground: bool) -> None:
        """Start the land detector in the state of the vehicle it is attached to (a commander
        taking over a vehicle already in the air, as in a hanging start, is not 'landed')."""
        self.landed = bool(on_ground)
        self._landed_candidate_since = math.inf

    def _land_detector(self, v: VehicleView, cmd: ActuatorCommand) -> None:
        t = v.t_s
        if not v.on_ground:
            self._landed_candidate_since = math.inf
            if self.landed:
                self.landed = False
                if self.armed:
                    self._took_off = True
            return
        if self.landed:
            if self.armed and self._took_off and self.params.get("COM_DISARM_LAND") > 0.0:
                if t - self._landed_at_s >= self.params.get("COM_DISARM_LAND"):
                    self._do_disarm("Disarmed by landing")
            elif self.armed and not self._took_off:
                lim = self.params.get("COM_DISARM_PRFLT")
                if lim > 0.0 and t - self._armed_at_s >= lim:
                    self._do_disarm("Disarmed by auto preflight disarming")
            return
        hover = self.params.get("MPC_THR_HOVER")
        thr_min = self.params.get("MPC_THR_MIN")
        low_thrust = (not cmd.armed) or cmd.thrust_norm <= thr_min + 0.3 * (hover - thr_min)
        slow = float(np.linalg.norm(v.vel_ned_m_s)) < LAND_DETECT_MAX_SPEED_M_S
        if low_thrust and slow:
            if self._landed_candidate_since == math.inf:
                self._landed_candidate_since = t
            if t - self._landed_candidate_since >= LAND_DETECT_S:
                self.landed = True
                self._landed_at_s = t
                self._landed_candidate_since = math.inf
                self.say(mavlink.MAV_SEVERITY_INFO, "Landing detected")
        else:
            self._landed_candidate_since = math.inf

