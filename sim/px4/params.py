"""The PX4 parameters the bench vehicle honours, readable and settable over MAVLink.

Only parameters that change the emulator's behaviour are listed; names, units and defaults
follow PX4 v1.14-1.17 (``src/modules/commander/commander_params.c``,
``src/modules/mc_pos_control/multicopter_*_params.c``, ``mc_att_control_params.c``, ``mc_rate_control_params.c``), except
where the docstring of :data:`PARAM_SPECS` says the bench default differs (a lab without RC:
offboard loss lands).

Values travel over the MAVLink parameter protocol the way PX4 sends them: a FLOAT parameter
as an IEEE-754 float, an INT32 parameter *bytewise* (its 4 bytes reinterpreted as the float
field), which is what MAVSDK expects from a PX4 autopilot.
"""

from __future__ import annotations

import math
import struct
import threading
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from app.core.px4_lab import LAB_PROFILE as LAB_PROFILE_RULES
from app.core.px4_lab import OffboardLossAction
from app.core.validation import check_number


@dataclass(frozen=True, slots=True)
class ParamSpec:
    """One parameter: name (<= 16 chars), type, default, inclusive bounds, unit, meaning."""

    name: str
    is_int: bool
    default: float
    min_value: float
    max_value: float
    unit: str
    text: str

    def __post_init__(self) -> None:
        if not (0 < len(self.name) <= 16):
            raise ValueError(f"ParamSpec.name {self.name!r} must have 1..16 characters")
        if not (self.min_value <= self.default <= self.max_value):
            raise ValueError(f"ParamSpec.default of {self.name} outside [{self.min_value}, {self.max_value}]")

    @property
    def mav_type(self) -> int:
        return mavlink.MAV_PARAM_TYPE_INT32 if self.is_int else mavlink.MAV_PARAM_TYPE_REAL32


def _f(name, default, lo, hi, unit, text):
    return ParamSpec(name, False, float(default), float(lo), float(hi), unit, text)


def _i(name, default, lo, hi, unit, text):
    return ParamSpec(name, True, float(default), float(lo), float(hi), unit, text)


#: Offboard-loss actions (PX4 COM_OBL_RC_ACT values: app.core.px4_lab.OffboardLossAction).
OBL_ACT_POSITION = OffboardLossAction.POSITION
OBL_ACT_ALTITUDE = OffboardLossAction.ALTITUDE
OBL_ACT_MANUAL = OffboardLossAction.MANUAL
OBL_ACT_RTL = OffboardLossAction.RTL
OBL_ACT_LAND = OffboardLossAction.LAND
OBL_ACT_HOLD = OffboardLossAction.HOLD
OBL_ACT_TERMINATE = OffboardLossAction.TERMINATE
OBL_ACT_DISARM = OffboardLossAction.DISARM

#: Every parameter the emulator knows, in the order PARAM_REQUEST_LIST reports them.
#: Bench defaults that differ from PX4's: COM_OBL_RC_ACT = 4 (Land; PX4's default 0 needs RC
#: or a position mode a lab without RC does not fly), MPC_XY_VEL_MAX = 2 m/s (indoor lab).
PARAM_SPECS: tuple[ParamSpec, ...] = (
    _f("COM_OF_LOSS_T", 1.0, 0.0, 60.0, "s", "offboard setpoint timeout before the failsafe"),
    _i("COM_OBL_RC_ACT", OBL_ACT_LAND, 0, 7, "", "offboard-loss action: 0 Position, 1 Altitude, 2 Manual, 3 RTL, 4 Land, 5 Hold, 6 Terminate, 7 Disarm"),
    _f("COM_DISARM_PRFLT", 10.0, -1.0, 20.0, "s", "auto-disarm when armed and not taken off (<= 0 disables)"),
    _f("COM_DISARM_LAND", 2.0, -1.0, 20.0, "s", "auto-disarm after landing detected (<= 0 disables)"),
    _i("BAT1_N_CELLS", 3, 1, 16, "", "battery cells in series"),
    _f("BAT1_V_EMPTY", 3.5, 2.5, 4.5, "V", "cell voltage at 0 % remaining"),
    _f("BAT1_V_CHARGED", 4.05, 3.0, 5.0, "V", "cell voltage at 100 % remaining"),
    _f("BAT_LOW_THR", 0.15, 0.0, 0.5, "", "remaining fraction below which arming is refused"),
    _f("MIS_TAKEOFF_ALT", 1.0, 0.0, 100.0, "m", "takeoff altitude above home"),
    _f("MPC_TKO_SPEED", 1.0, 0.1, 5.0, "m/s", "takeoff climb speed"),
    _f("MPC_LAND_SPEED", 0.7, 0.1, 3.0, "m/s", "landing descent speed below MPC_LAND_ALT2"),
    _f("MPC_LAND_ALT1", 10.0, 0.0, 122.0, "m", "above this height Land descends at MPC_Z_V_AUTO_DN"),
    _f("MPC_LAND_ALT2", 5.0, 0.0, 122.0, "m", "below this height Land descends at MPC_LAND_SPEED"),
    _f("MPC_Z_V_AUTO_DN", 1.5, 0.5, 4.0, "m/s", "descent speed of the auto modes (Land above MPC_LAND_ALT1)"),
    _f("MPC_ACC_DOWN_MAX", 3.0, 2.0, 15.0, "m/s^2", "vertical acceleration limit of the auto modes' descent setpoint"),
    _f("MPC_THR_HOVER", 0.5, 0.1, 0.8, "", "hover thrust (normalized)"),
    _f("MPC_THR_MIN", 0.05, 0.0, 0.5, "", "minimum collective thrust in position modes"),
    _f("MPC_THR_MAX", 1.0, 0.0, 1.0, "", "maximum collective thrust in position modes"),
    _f("MPC_XY_P", 0.95, 0.0, 2.0, "1/s", "horizontal position gain"),
    _f("MPC_Z_P", 1.0, 0.0, 2.0, "1/s", "vertical position gain"),
    _f("MPC_XY_VEL_P_ACC", 1.8, 1.2, 5.0, "1/s", "horizontal velocity P gain"),
    _f("MPC_XY_VEL_I_ACC", 0.4, 0.0, 60.0, "1/s^2", "horizontal velocity I gain"),
    _f("MPC_XY_VEL_D_ACC", 0.2, 0.1, 2.0, "", "horizontal velocity D gain"),
    _f("MPC_Z_VEL_P_ACC", 4.0, 2.0, 15.0, "1/s", "vertical velocity P gain"),
    _f("MPC_Z_VEL_I_ACC", 2.0, 0.2, 3.0, "1/s^2", "vertical velocity I gain"),
    _f("MPC_Z_VEL_D_ACC", 0.0, 0.0, 2.0, "", "vertical velocity D gain"),
    _f("MPC_XY_VEL_MAX", 2.0, 0.0, 20.0, "m/s", "horizontal velocity limit"),
    _f("MPC_Z_VEL_MAX_UP", 3.0, 0.5, 8.0, "m/s", "climb velocity limit"),
    _f("MPC_Z_VEL_MAX_DN", 1.5, 0.5, 4.0, "m/s", "descent velocity limit"),
    _f("MPC_TILTMAX_AIR", 45.0, 20.0, 89.0, "deg", "tilt limit in position modes"),
    _f("MC_ROLL_P", 6.5, 0.0, 12.0, "1/s", "roll attitude gain"),
    _f("MC_PITCH_P", 6.5, 0.0, 12.0, "1/s", "pitch attitude gain"),
    _f("MC_YAW_P", 2.8, 0.0, 5.0, "1/s", "yaw attitude gain"),
    _f("MC_ROLLRATE_MAX", 220.0, 0.0, 1800.0, "deg/s", "roll rate limit of the attitude controller"),
    _f("MC_PITCHRATE_MAX", 220.0, 0.0, 1800.0, "deg/s", "pitch rate limit of the attitude controller"),
    _f("MC_YAWRATE_MAX", 200.0, 0.0, 1800.0, "deg/s", "yaw rate limit of the attitude controller"),
    _f("MC_YAW_TQ_CUTOFF", 2.0, 0.0, 10.0, "Hz", "yaw torque low-pass cutoff of the rate controller (0 disables)"),
    # EKF2 and the sensors it expects: PX4's stock defaults (params_external_vision.yaml,
    # params_gnss.yaml, params_magnetometer.yaml, module.yaml, system_params.c). The bench
    # vehicle boots with LAB_PROFILE over them unless told otherwise (`slung sim --px4-profile`).
    _i("EKF2_EV_CTRL", 0, 0, 15, "", "external vision aiding bits: 0 hpos, 1 vpos, 2 vel, 3 yaw"),
    _i("EKF2_HGT_REF", 1, 0, 3, "", "height reference: 0 baro, 1 GPS, 2 range, 3 vision (reboot)"),
    _i("EKF2_GPS_CTRL", 7, 0, 15, "", "GNSS aiding bits: 0 lon/lat, 1 alt, 2 vel, 3 heading"),
    _i("EKF2_MAG_TYPE", 0, 0, 6, "", "magnetometer fusion: 0 auto, 1 heading, 5 none, 6 init (reboot)"),
    _i("SYS_HAS_MAG", 1, 0, 4, "", "magnetometers expected (reboot)"),
    _i("SYS_HAS_GPS", 1, 0, 1, "", "GNSS receiver expected (reboot)"),
    _f("EKF2_EV_DELAY", 0.0, 0.0, 300.0, "ms", "vision delay relative to the IMU (reboot)"),
)

#: The vision-only motion-capture lab profile (:data:`app.core.px4_lab.LAB_PROFILE`'s values):
#: the bench vehicle's default, so that the bench flies what a lab configures.
LAB_PROFILE: dict[str, float] = {r.name: float(r.want) for r in LAB_PROFILE_RULES}
#: Names of the profiles ``slung sim --px4-profile`` accepts.
PROFILES: dict[str, dict[str, float]] = {"vision-only": LAB_PROFILE, "stock": {}}

_BY_NAME = {s.name: s for s in PARAM_SPECS}


def spec(name: str) -> ParamSpec:
    """The spec of ``name``; KeyError naming it when unknown."""
    try:
        return _BY_NAME[name]
    except KeyError:
        raise KeyError(f"unknown parameter {name!r}") from None


def encode_value(s: ParamSpec, value: float) -> float:
    """The float carried in PARAM_VALUE.param_value for ``value`` (INT32 bytewise, as PX4)."""
    if s.is_int:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def decode_value(s: ParamSpec, wire_value: float, wire_type: int) -> float:
    """Value of a PARAM_SET for ``s``; ValueError when the type does not match the parameter."""
    if wire_type != s.mav_type:
        raise ValueError(f"parameter {s.name}: type {wire_type} sent, {s.mav_type} expected")
    if s.is_int:
        return float(struct.unpack("<i", struct.pack("<f", wire_value))[0])
    return float(wire_value)


class ParamStore:
    """Thread-safe current values of :data:`PARAM_SPECS` (read by the physics thread, written
    by the MAVLink thread)."""

    def __init__(self, overrides: dict[str, float] | None = None, profile: str = "vision-only"):
        """PX4's defaults, then the named profile (:data:`PROFILES`: ``"vision-only"`` the
        motion-capture lab's, ``"stock"`` none), then ``overrides``."""
        if profile not in PROFILES:
            raise ValueError(f"PX4 parameter profile {profile!r} unknown: one of {', '.join(PROFILES)}")
        self._lock = threading.Lock()
        self._values = {s.name: s.default for s in PARAM_SPECS}
        self.profile = profile
        for k, v in {**PROFILES[profile], **(overrides or {})}.items():
            self.set(k, v)

    def get(self, name: str) -> float:
        # No lock for a read: the dict always holds every name (set() only replaces a value)
        # and one item read is atomic; the physics thread reads tens of values per tick.
        try:
            return self._values[name]
        except KeyError:
            spec(name)  # KeyError naming the unknown parameter
            raise

    def set(self, name: str, value: float) -> float:
        """Set ``name``; ValueError naming it when not a finite number within the spec's inclusive
        bounds, or not integral for an INT32 parameter."""
        s = spec(name)
        check_number(name, value, lo=s.min_value, hi=s.max_value, lo_open=False)
        v = float(value)
        if s.is_int and v != int(v):
            raise ValueError(f"{name} must be an integer, got {value!r}")
        with self._lock:
            self._values[name] = v
        return v

    def battery_remaining(self, volts: float) -> float:
        """Remaining fraction 0..1 from the terminal voltage, linear per cell between
        BAT1_V_EMPTY and BAT1_V_CHARGED (PX4's voltage-based estimate); NaN if unknown."""
        if not math.isfinite(volts):
            return math.nan
        cell = volts / self.get("BAT1_N_CELLS")
        lo, hi = self.get("BAT1_V_EMPTY"), self.get("BAT1_V_CHARGED")
        return min(1.0, max(0.0, (cell - lo) / (hi - lo))) if hi > lo else math.nan

    def snapshot(self) -> dict[str, float]:
        with self._lock:
            return dict(self._values)

    @staticmethod
    def names() -> list[str]:
        return [s.name for s in PARAM_SPECS]
