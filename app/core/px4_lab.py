"""What a motion-capture lab's PX4 must be set to, and how the app checks PX4 against mocap.

Pure: no I/O, no clock. The runtime reads PX4's parameters and telemetry and hands them here;
the bench vehicle (``sim/px4``) uses the same table for its vision-only lab profile.

Facts from PX4's source (main after v1.17.0-beta1):

* EKF2 fuses external vision only from ``vehicle_visual_odometry``: MAVLink
  VISION_POSITION_ESTIMATE (pose frame NED) or ODOMETRY with estimator type VISION / VIO /
  NAIVE / UNKNOWN (``mavlink_receiver.cpp``). ODOMETRY with estimator MOCAP goes to
  ``vehicle_mocap_odometry``, which EKF2 does not read.
* Only a vision pose in a NED frame gives EKF2 an absolute heading: with a FRD frame
  ``ev_yaw_control.cpp`` keeps ``yaw_align`` false, and without a magnetometer or GNSS the
  arming check then fails ("Preflight Fail: heading estimate not stable").
* EKF2_EV_CTRL bits: 0 horizontal position, 1 vertical position, 2 velocity, 3 yaw
  (default 0: vision ignored). EKF2_HGT_REF 3 = vision (default 1 GPS). EKF2_GPS_CTRL
  (default 7) and EKF2_MAG_TYPE (default 0 automatic; 5 = none). EKF2_HGT_REF, EKF2_MAG_TYPE
  and EKF2_EV_DELAY take effect only after a reboot of the autopilot.
* Without a global position (no GNSS, no global origin) Hold, Mission and RTL cannot run
  (``mode_requirements.cpp``: AUTO_LOITER needs a global position); Land needs only a local
  position, OFFBOARD with body rates only the attitude and the setpoint stream.

The lab's world frame is the project's: x east, y north, z up (ENU). PX4's local frame is NED
with the same origin: x_ned = y_world, y_ned = x_world, z_ned = -z_world
(:mod:`app.core.frames`). QTM must therefore be set up z up with its y axis towards the
lab's "north" (any fixed direction: PX4 has no magnetometer or GNSS to disagree with it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from app.core.frames import (
    enu_to_ned,
    euler_zyx_from_rotmat,
    quat_enu_flu_to_ned_frd,
    quat_to_rotmat,
    wrap_pi,
    yaw_of_quat,
)


class OffboardLossAction(IntEnum):
    """PX4's COM_OBL_RC_ACT: what the vehicle does when the offboard setpoints stop. A
    mocap-only vehicle flies only with LAND or HOLD (:data:`MOCAP_SAFE_OFFBOARD_LOSS`)."""

    POSITION = 0
    ALTITUDE = 1
    MANUAL = 2
    RTL = 3
    LAND = 4
    HOLD = 5
    TERMINATE = 6
    DISARM = 7


#: The offboard-loss actions a mocap-only vehicle can fly (PX4's default POSITION needs a
#: position estimate that such a vehicle loses with mocap).
MOCAP_SAFE_OFFBOARD_LOSS = (OffboardLossAction.LAND, OffboardLossAction.HOLD)


#: EKF2_EV_CTRL bits the app needs: horizontal position, vertical position and yaw.
EV_CTRL_POS_H = 1
EV_CTRL_POS_V = 2
EV_CTRL_VEL = 4
EV_CTRL_YAW = 8
EV_CTRL_NEEDED = EV_CTRL_POS_H | EV_CTRL_POS_V | EV_CTRL_YAW

#: Agreement of PX4's estimate with the mocap pose that the pre-flight demands.
POS_AGREE_M = 0.05
YAW_AGREE_DEG = 3.0
#: PX4's roll and pitch come from its IMU (gravity): mocap tilt must match it this closely.
TILT_AGREE_DEG = 3.0
#: A position disagreement up to this [m], with heading and tilt within their limits, is given
#: POSE_SETTLE_S [s] to go away before it refuses: EKF2 rejects vision that disagrees with its
#: own estimate by more than its innovation gate (EKF2_EVP_GATE 5 sigma, sigma at least 1 cm)
#: and resets to it after 1 s of rejections (ev_pos_control.cpp); a real PX4 SIH was seen 6-10
#: cm off for several seconds after a landing, then within 3 cm. A wrong axis, frame, origin or
#: body is far more than this, and refused at once.
POSE_SETTLE_MAX_POS_M = 0.25
POSE_SETTLE_S = 8.0

#: A real magnetometer indoors reads the building's steel; GNSS does not reach the lab.
_MAG_TYPE_NAMES = {0: "automatic", 1: "magnetic heading", 5: "none", 6: "init only"}
_HGT_REF_NAMES = {0: "barometer", 1: "GPS", 2: "range sensor", 3: "vision"}


@dataclass(frozen=True, slots=True)
class ParamRule:
    """One PX4 parameter of the lab profile: the value the app sets on request (``want``),
    whether it is an INT32 parameter, whether PX4 needs a reboot to apply it, and why."""

    name: str
    is_int: bool
    want: float
    reboot: bool
    why: str

    def fits(self, value: float, mocap_latency_ms: float = math.nan) -> bool:
        """Does ``value`` fit a vision-only lab?"""
        if not isinstance(value, (int, float)) or not math.isfinite(value):
            return False
        if self.name == "EKF2_EV_CTRL":
            return (int(value) & EV_CTRL_NEEDED) == EV_CTRL_NEEDED
        if self.name == "EKF2_EV_DELAY":
            # the app sends each pose with its capture time, which PX4 maps through its
            # timesync: what is left to declare is at most the measured end-to-end latency
            lim = (mocap_latency_ms if math.isfinite(mocap_latency_ms) else 0.0) + EV_DELAY_SLACK_MS
            return 0.0 <= value <= lim
        return float(value) == float(self.want)

    def show(self, value: float) -> str:
        """``value`` as an operator reads it (enum names, bits, units)."""
        if not isinstance(value, (int, float)) or not math.isfinite(value):
            return str(value)
        v = int(value) if self.is_int else float(value)
        if self.name == "EKF2_EV_CTRL" and isinstance(v, int):  # an integer parameter (PARAM_RULES)
            bits = [n for b, n in ((EV_CTRL_POS_H, "hpos"), (EV_CTRL_POS_V, "vpos"), (EV_CTRL_VEL, "vel"),
                                   (EV_CTRL_YAW, "yaw")) if v & b]
            return f"{v} ({'+'.join(bits) if bits else 'vision off'})"
        if self.name == "EKF2_HGT_REF" and isinstance(v, int):
            return f"{v} ({_HGT_REF_NAMES.get(v, '?')})"
        if self.name == "EKF2_MAG_TYPE" and isinstance(v, int):
            return f"{v} ({_MAG_TYPE_NAMES.get(v, '?')})"
        if self.name == "EKF2_EV_DELAY":
            return f"{v:g} ms"
        if self.name.startswith("SYS_HAS_"):
            return f"{v} ({'yes' if v else 'no'})"
        return f"{v:g}"


#: Slack on EKF2_EV_DELAY above the measured mocap latency [ms].
EV_DELAY_SLACK_MS = 5.0

#: The vision-only profile (no GNSS, no magnetometer: EKF2 on mocap alone).
LAB_PROFILE: tuple[ParamRule, ...] = (
    ParamRule("EKF2_EV_CTRL", True, 15, False,
              "EKF2 must fuse the vision position (bits 0, 1) and yaw (bit 3); PX4's default 0 ignores vision"),
    ParamRule("EKF2_HGT_REF", True, 3, True, "height from vision: the barometer drifts indoors and there is no GPS"),
    ParamRule("EKF2_GPS_CTRL", True, 0, False, "no GNSS indoors"),
    ParamRule("EKF2_MAG_TYPE", True, 5, True,
              "no magnetometer: the lab's steel bends the field, heading comes from the mocap pose (NED)"),
    ParamRule("SYS_HAS_MAG", True, 0, True, "no magnetometer expected (else 'compass missing' or mag checks)"),
    ParamRule("SYS_HAS_GPS", True, 0, True, "no GNSS expected (else GNSS checks)"),
    ParamRule("EKF2_EV_DELAY", False, 0.0, True,
              "each pose carries its capture time: the delay left is at most the measured mocap latency"),
)

_RULES = {r.name: r for r in LAB_PROFILE}


def rule(name: str) -> ParamRule:
    return _RULES[name]


@dataclass(frozen=True, slots=True)
class ParamCheck:
    """The verdict on one parameter: what PX4 has, what the lab needs, and what to do."""

    name: str
    have: float
    ok: bool
    text: str
    reboot: bool


def check_profile(values: dict[str, float], mocap_latency_ms: float = math.nan) -> list[ParamCheck]:
    """Each :data:`LAB_PROFILE` rule against PX4's ``values`` (a missing name: not readable)."""
    out = []
    for r in LAB_PROFILE:
        have = values.get(r.name, math.nan)
        if not isinstance(have, (int, float)) or not math.isfinite(have):
            out.append(ParamCheck(r.name, math.nan, False, "not readable on this autopilot", r.reboot))
            continue
        ok = r.fits(have, mocap_latency_ms)
        if ok:
            text = r.show(have)
            if r.name == "EKF2_EV_DELAY" and math.isfinite(mocap_latency_ms):
                text += f" (measured capture -> app latency {mocap_latency_ms:.1f} ms)"
        elif r.name == "EKF2_EV_DELAY":
            text = (f"{r.show(have)}, more than the measured mocap latency "
                    f"{mocap_latency_ms:.1f} ms + {EV_DELAY_SLACK_MS:g} ms: {r.why}")
        else:
            text = f"{r.show(have)}, want {r.show(r.want)}: {r.why}"
        out.append(ParamCheck(r.name, float(have), ok, text, r.reboot))
    return out


# ---------------------------------------------------------------------------- EKF2 status
#: MAVLink ESTIMATOR_STATUS.flags (ESTIMATOR_STATUS_FLAGS), as PX4 fills them
#: (``Ekf::get_ekf_soln_status``): attitude = tilt aligned, POS_HORIZ_REL = local horizontal
#: position valid, POS_VERT_ABS = vertical aiding active, POS_HORIZ_ABS = global position.
EST_ATTITUDE = 1
EST_VELOCITY_HORIZ = 2
EST_VELOCITY_VERT = 4
EST_POS_HORIZ_REL = 8
EST_POS_HORIZ_ABS = 16
EST_POS_VERT_ABS = 32
EST_CONST_POS_MODE = 128
EST_PRED_POS_HORIZ_REL = 256


@dataclass(frozen=True, slots=True)
class EkfSolution:
    """What EKF2 says of its own solution (decoded ESTIMATOR_STATUS.flags)."""

    flags: int

    @property
    def attitude(self) -> bool:
        return bool(self.flags & EST_ATTITUDE)

    @property
    def local_position(self) -> bool:
        return bool(self.flags & EST_POS_HORIZ_REL)

    @property
    def vertical(self) -> bool:
        return bool(self.flags & EST_POS_VERT_ABS)

    @property
    def global_position(self) -> bool:
        return bool(self.flags & EST_POS_HORIZ_ABS)

    @property
    def ok_for_lab(self) -> bool:
        return self.attitude and self.local_position and self.vertical

    def describe(self) -> str:
        def yn(b):
            return "yes" if b else "NO"
        return (f"attitude {yn(self.attitude)}, local position {yn(self.local_position)}, height "
                f"{yn(self.vertical)}, global position {'yes' if self.global_position else 'no'} "
                f"(flags 0x{self.flags:04x})")


# ---------------------------------------------------------------------------- agreement
@dataclass(frozen=True, slots=True)
class PoseAgreement:
    """PX4's estimate against the mocap pose, both in NED: position difference [m], heading
    difference [deg] (wrapped), tilt difference [deg] (angle between the body z axes)."""

    pos_err_m: float
    yaw_err_deg: float
    tilt_err_deg: float

    @property
    def ok(self) -> bool:
        return (self.pos_err_m <= POS_AGREE_M and abs(self.yaw_err_deg) <= YAW_AGREE_DEG
                and self.tilt_err_deg <= TILT_AGREE_DEG)

    def problems(self) -> list[str]:
        out = []
        if not self.tilt_err_deg <= TILT_AGREE_DEG:
            out.append(f"mocap tilt differs from PX4's IMU by {self.tilt_err_deg:.1f} deg (at most "
                       f"{TILT_AGREE_DEG:g}): QTM's axes are not z up, or the vehicle body is defined tilted")
        if not abs(self.yaw_err_deg) <= YAW_AGREE_DEG:
            out.append(f"PX4's heading differs from the mocap heading by {self.yaw_err_deg:+.1f} deg (at most "
                       f"{YAW_AGREE_DEG:g}): EKF2 does not take its heading from the vision pose (EKF2_EV_CTRL yaw "
                       "bit, EKF2_MAG_TYPE 5) or the vehicle body's x axis is not its front")
        if not self.pos_err_m <= POS_AGREE_M:
            out.append(f"PX4's position is {self.pos_err_m:.3f} m from the mocap position (at most "
                       f"{POS_AGREE_M:g} m): EKF2 does not fuse the vision position, or another source feeds it")
        return out


def may_settle(ag: PoseAgreement) -> bool:
    """A disagreement EKF2 may still remove by itself (see :data:`POSE_SETTLE_MAX_POS_M`)."""
    return (not ag.ok and ag.pos_err_m <= POSE_SETTLE_MAX_POS_M and abs(ag.yaw_err_deg) <= YAW_AGREE_DEG
            and ag.tilt_err_deg <= TILT_AGREE_DEG)


def pose_agreement(px4_pos_ned_m, px4_q_ned_frd_wxyz, mocap_pos_world_m, mocap_q_world_flu_wxyz) -> PoseAgreement:
    """Compare PX4's local position and attitude (NED / FRD) with the mocap pose (world z up,
    FLU), after the frame change of the module docstring. Non-finite input -> inf errors."""
    p_px4 = np.asarray(px4_pos_ned_m, dtype=float)
    q_px4 = np.asarray(px4_q_ned_frd_wxyz, dtype=float)
    p_mc = np.asarray(mocap_pos_world_m, dtype=float)
    q_mc_w = np.asarray(mocap_q_world_flu_wxyz, dtype=float)
    if not (np.all(np.isfinite(p_px4)) and np.all(np.isfinite(p_mc))):
        pos_err = math.inf
    else:
        pos_err = float(np.linalg.norm(p_px4 - enu_to_ned(p_mc)))
    if not (np.all(np.isfinite(q_px4)) and np.all(np.isfinite(q_mc_w))) or not np.linalg.norm(q_px4) > 0.5:
        return PoseAgreement(pos_err, math.inf, math.inf)
    q_mc = quat_enu_flu_to_ned_frd(q_mc_w)
    yaw_err = math.degrees(wrap_pi(yaw_of_quat(q_px4) - yaw_of_quat(q_mc)))
    z_px4 = quat_to_rotmat(q_px4)[:, 2]
    z_mc = quat_to_rotmat(q_mc)[:, 2]
    tilt_err = math.degrees(math.acos(max(-1.0, min(1.0, float(z_px4 @ z_mc)))))
    return PoseAgreement(pos_err, yaw_err, tilt_err)


def euler_zyx_of_quat(q_wxyz) -> tuple[float, float, float]:
    """(roll, pitch, yaw) [rad] of a FRD -> NED quaternion: the Z-Y-X angles from which PX4
    rebuilds the quaternion of a VISION_POSITION_ESTIMATE (``matrix::Eulerf``)."""
    return euler_zyx_from_rotmat(quat_to_rotmat(q_wxyz))
