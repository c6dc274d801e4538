"""Which vision messages the bench vehicle's EKF2 fuses, and what it then knows: PX4's rules,
so that the bench refuses what a real PX4 refuses. Pure: no I/O, no clock.

From PX4's source (main after v1.17.0-beta1; see :mod:`app.core.px4_lab` for the lab profile):

* ``mavlink_receiver.cpp``: VISION_POSITION_ESTIMATE -> pose frame NED. ODOMETRY: frame
  LOCAL_NED / LOCAL_ENU -> NED, LOCAL_FRD / LOCAL_FLU -> FRD, any other frame (MOCAP_NED, ...)
  -> no position; estimator UNKNOWN, NAIVE, VISION, VIO -> ``vehicle_visual_odometry`` (EKF2),
  MOCAP -> ``vehicle_mocap_odometry`` (not read by EKF2), others dropped.
* ``ev_control.cpp`` / ``ev_pos_control.cpp`` / ``ev_height_control.cpp``: EKF2_EV_CTRL bit 0
  fuses the horizontal position, bit 1 the height, bit 3 the yaw; fusion stops when no sample
  came for a while (here :data:`VISION_TIMEOUT_S`).
* ``ev_yaw_control.cpp``: vision yaw in a NED frame resets the heading and sets ``yaw_align``;
  in a FRD frame it is fused but ``yaw_align`` is set *false*. A magnetometer (SYS_HAS_MAG 1
  and EKF2_MAG_TYPE not 5) aligns the heading too; indoors it reads the building's field, so
  the bench gives that heading an error (:attr:`Ekf2Fusion.mag_heading_error_rad`).
* Arming (``estimatorCheck.cpp``): no heading alignment -> "Preflight Fail: heading estimate
  not stable". OFFBOARD with body rates needs only the attitude (``mode_requirements.cpp``),
  so a PX4 that ignores vision still arms in OFFBOARD: the app's pre-flight must notice.
* Hold needs a global position, which a lab without GNSS or a set global origin never has.

The bench vehicle has no GNSS receiver (a lab is indoors) and has a magnetometer. EKF2_HGT_REF,
EKF2_MAG_TYPE, SYS_HAS_MAG, SYS_HAS_GPS and EKF2_EV_DELAY need a reboot on PX4: the model
reads them once, when it is made (the bench vehicle's boot), and the rest at every call.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

from pymavlink.dialects.v20 import common as mavlink

from app.core.px4_lab import (
    EST_ATTITUDE,
    EST_POS_HORIZ_REL,
    EST_POS_VERT_ABS,
    EST_PRED_POS_HORIZ_REL,
    EST_VELOCITY_HORIZ,
    EST_VELOCITY_VERT,
    EV_CTRL_POS_H,
    EV_CTRL_POS_V,
    EV_CTRL_YAW,
)

#: EKF2 stops fusing external vision after this long without a sample [s].
VISION_TIMEOUT_S = 0.5

#: Estimator types whose ODOMETRY PX4 publishes as ``vehicle_visual_odometry`` (EKF2's input).
_TO_EKF2 = (mavlink.MAV_ESTIMATOR_TYPE_UNKNOWN, mavlink.MAV_ESTIMATOR_TYPE_NAIVE, mavlink.MAV_ESTIMATOR_TYPE_VISION,
            mavlink.MAV_ESTIMATOR_TYPE_VIO)

HEADING_NOT_STABLE = "Preflight Fail: heading estimate not stable"


class PoseFrame(IntEnum):
    """The pose frame EKF2 gets from a vision message (``vehicle_odometry.pose_frame``)."""

    NONE = 0  # not fused: no position in the message's frame, or not routed to EKF2
    NED = 1
    FRD = 2


def classify_odometry(frame_id: int, estimator_type: int, position_finite: bool) -> tuple[PoseFrame, str]:
    """What EKF2 makes of one ODOMETRY message, and (when nothing) why, in a status text."""
    if estimator_type == mavlink.MAV_ESTIMATOR_TYPE_MOCAP:
        return PoseFrame.NONE, "ODOMETRY est MOCAP: not fused by EKF2"
    if estimator_type not in _TO_EKF2:
        return PoseFrame.NONE, f"ODOMETRY est {estimator_type}: dropped"
    if not position_finite:
        return PoseFrame.NONE, "ODOMETRY without position: not fused"
    if frame_id in (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_ENU):
        return PoseFrame.NED, ""
    if frame_id in (mavlink.MAV_FRAME_LOCAL_FRD, mavlink.MAV_FRAME_LOCAL_FLU):
        return PoseFrame.FRD, ""
    return PoseFrame.NONE, f"ODOMETRY frame {frame_id}: position not fused"


@dataclass(frozen=True, slots=True)
class Ekf2State:
    """What EKF2 knows at one instant (the flags of ``estimator_status`` that matter here)."""

    tilt_align: bool
    yaw_align: bool
    heading_source: str  # "vision", "magnetometer" or "none"
    ev_pos: bool
    ev_hgt: bool
    ev_yaw: bool
    local_position: bool
    global_position: bool

    @property
    def solution_flags(self) -> int:
        """MAVLink ESTIMATOR_STATUS.flags as ``Ekf::get_ekf_soln_status`` fills them (a barometer
        is always there: the vertical estimate is aided)."""
        f = EST_ATTITUDE if self.tilt_align else 0
        f |= EST_VELOCITY_VERT | EST_POS_VERT_ABS
        if self.local_position:
            f |= EST_VELOCITY_HORIZ | EST_POS_HORIZ_REL | EST_PRED_POS_HORIZ_REL
        return f


class Ekf2Fusion:
    """See the module docstring. ``params`` is the vehicle's :class:`sim.px4.params.ParamStore`."""

    #: Heading error of a magnetometer indoors [rad] (the building's steel; a modelling choice).
    mag_heading_error_rad = math.radians(12.0)

    def __init__(self, params):
        self.params = params
        self.boot = {k: params.get(k) for k in ("EKF2_HGT_REF", "EKF2_MAG_TYPE", "SYS_HAS_MAG", "SYS_HAS_GPS",
                                                "EKF2_EV_DELAY")}
        self._last_s = -math.inf
        self._frame = PoseFrame.NONE
        self._states: dict[tuple, Ekf2State] = {}

    def on_vision(self, t_s: float, frame: PoseFrame) -> None:
        """A vision message that EKF2 routes to itself, with pose frame ``frame`` (NONE: ignored)."""
        if frame != PoseFrame.NONE:
            self._last_s = t_s
            self._frame = frame

    @property
    def mag_used(self) -> bool:
        return self.boot["SYS_HAS_MAG"] != 0 and int(self.boot["EKF2_MAG_TYPE"]) != 5

    def state(self, t_s: float) -> Ekf2State:
        ev_ctrl = int(self.params.get("EKF2_EV_CTRL"))
        fresh = t_s - self._last_s <= VISION_TIMEOUT_S
        # the state depends on (EKF2_EV_CTRL, fresh, pose frame) only (the boot values are
        # fixed): asked several times per physics tick, it is made once per combination
        key = (ev_ctrl, fresh, self._frame)
        st = self._states.get(key)
        if st is None:
            st = self._states[key] = self._make_state(ev_ctrl, fresh)
        return st

    def _make_state(self, ev_ctrl: int, fresh: bool) -> Ekf2State:
        ev_pos = fresh and bool(ev_ctrl & EV_CTRL_POS_H)
        ev_hgt = fresh and bool(ev_ctrl & EV_CTRL_POS_V)
        ev_yaw = fresh and bool(ev_ctrl & EV_CTRL_YAW)
        if ev_yaw and self._frame == PoseFrame.NED:
            yaw_align, source = True, "vision"
        elif ev_yaw and self._frame == PoseFrame.FRD:
            yaw_align, source = False, "none"  # ev_yaw_control.cpp: yaw_align = false in FRD
        elif self.mag_used:
            yaw_align, source = True, "magnetometer"
        else:
            yaw_align, source = False, "none"
        return Ekf2State(tilt_align=True, yaw_align=yaw_align, heading_source=source, ev_pos=ev_pos, ev_hgt=ev_hgt,
                         ev_yaw=ev_yaw, local_position=ev_pos, global_position=False)

    def prearm_failures(self, t_s: float) -> list[str]:
        """PX4's arming-check texts for the estimator (empty: no estimator objection)."""
        st = self.state(t_s)
        return [] if st.yaw_align else [HEADING_NOT_STABLE]
