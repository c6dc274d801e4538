"""The vehicle link in simulated time: the flight loop talks to the PX4-like commander of
``slung sim`` (:class:`sim.px4.bench_vehicle.BenchVehicle`) the way the real app talks to PX4
through MAVSDK, without a socket and on the simulated clock.

What crosses the link is what would cross MAVLink:

* each setpoint is a SET_ATTITUDE_TARGET with body rates (type_mask 128: attitude ignored,
  body rates FRD [rad/s] and thrust 0..1 used), exactly what MAVSDK's
  ``offboard.set_attitude_rate`` sends;
* actions are COMMAND_LONGs: ARM -> 400 p1 = 1, DISARM -> 400 p1 = 0, LAND -> 21 (the
  commander's land mode flies the descent, its land detector ends it), HOLD -> 176 set mode
  AUTO.LOITER; the answer (accepted / denied with the reason) and every STATUSTEXT go to the
  recorder as events;
* OFFBOARD is entered by the shared :class:`app.core.offboard.OffboardSequencer` (setpoints
  streamed for more than 1 s, then 176 main mode OFFBOARD; an ARM asked before that is held
  back), as the MAVSDK link does with ``offboard.start()``;
* the vehicle's mocap pose is forwarded as the vision estimate PX4 fuses (the commander
  refuses to arm without it), as the real app forwards mocap through ``mocap.set_odometry``;
* the status (armed, landed from the commander's land detector, attitude) is read from the
  vehicle's telemetry snapshot, as MAVSDK reports it from HEARTBEAT, EXTENDED_SYS_STATE and
  ATTITUDE_QUATERNION.

Every call returns at once; the caller ticks the vehicle (:meth:`BenchVehicle.tick`) between
two flight-loop ticks, as the bench's physics thread does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from collections.abc import Sequence

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from app.core.flight import VehicleStatus
from slung_wire.mocap_types import ROLE_VEHICLE
from app.core.phases import Action
from app.core.loop import ReceivedFrame, Recorder
from app.core.offboard import OffboardSequencer
from sim.px4.bench_vehicle import BenchVehicle
from sim.px4.commander import AutoSubMode, MainMode

#: SET_ATTITUDE_TARGET type_mask of a body-rate + thrust setpoint (MAVSDK set_attitude_rate).
TYPE_MASK_BODY_RATES = mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
_Q_UNUSED = (1.0, 0.0, 0.0, 0.0)
_SEVERITY = {0: "error", 1: "error", 2: "error", 3: "error", 4: "warning", 5: "info", 6: "info", 7: "debug"}
_SEVERITY_NAME = {0: "emergency", 1: "alert", 2: "critical", 3: "error", 4: "warning", 5: "notice", 6: "info", 7: "debug"}
#: PX4 custom mode (main, sub) -> the flight mode name MAVSDK reports
_MODE_NAMES = {(MainMode.OFFBOARD, 0): "OFFBOARD", (MainMode.AUTO, AutoSubMode.LOITER): "HOLD",
               (MainMode.AUTO, AutoSubMode.LAND): "LAND", (MainMode.AUTO, AutoSubMode.TAKEOFF): "TAKEOFF",
               (MainMode.POSCTL, 0): "POSCTL"}
_LANDED_NAMES = {0: "UNKNOWN", 1: "ON_GROUND", 2: "IN_AIR", 3: "TAKING_OFF", 4: "LANDING"}
#: vehicle telemetry into the log every this many ticks (10 Hz at 250 Hz, as the MAVSDK link)
VEHICLE_TELEMETRY_EVERY = 25
BATTERY_TELEMETRY_EVERY = 250


def _params(*p: float) -> tuple[float, ...]:
    return tuple(float(x) for x in p) + (0.0,) * (7 - len(p))


#: Action -> (name, command id, params): the COMMAND_LONGs MAVSDK's action plugin sends.
ACTION_COMMANDS = {
    Action.ARM: ("arm", mavlink.MAV_CMD_COMPONENT_ARM_DISARM, _params(1.0)),
    Action.DISARM: ("disarm", mavlink.MAV_CMD_COMPONENT_ARM_DISARM, _params(0.0)),
    Action.LAND: ("land", mavlink.MAV_CMD_NAV_LAND, _params(math.nan, math.nan, math.nan, math.nan, math.nan, math.nan, math.nan)),
    Action.HOLD: ("hold", mavlink.MAV_CMD_DO_SET_MODE,
                  _params(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MainMode.AUTO, AutoSubMode.LOITER)),
}
OFFBOARD_COMMAND = ("offboard", mavlink.MAV_CMD_DO_SET_MODE,
                    _params(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MainMode.OFFBOARD))


@dataclass(frozen=True, slots=True)
class CommandRecord:
    """One command sent over the link and the autopilot's answer."""

    t_ns: int
    name: str
    accepted: bool
    text: str | None


def main_mode(custom_mode: int) -> int:
    """PX4 main mode of a HEARTBEAT custom_mode ((sub << 24) | (main << 16))."""
    return (int(custom_mode) >> 16) & 0xFF


def flight_mode_name(custom_mode: int) -> str:
    """The flight mode name MAVSDK reports for a PX4 custom_mode."""
    return _MODE_NAMES.get((main_mode(custom_mode), (int(custom_mode) >> 24) & 0xFF), "UNKNOWN")


class SimTimeLink:
    """:class:`app.core.loop.VehicleLink` onto a :class:`BenchVehicle` (module docstring)."""

    def __init__(self, vehicle: BenchVehicle, recorder: Recorder | None = None,
                 sequencer: OffboardSequencer | None = None):
        self.vehicle = vehicle
        self.recorder = recorder
        self.sequencer = sequencer or OffboardSequencer()
        self.commands: list[CommandRecord] = []
        self.status_texts: list[tuple[int, int, str]] = []  # (t_ns, MAVLink severity, text)
        self.setpoints_sent = 0
        self.vision_forwarded = 0
        self._snap = None
        self._status: VehicleStatus | None = None
        self._seen: tuple | None = None  # (armed, mode, landed state) last reported to the recorder
        self._n_status = 0

    # ------------------------------------------------------------------ VehicleLink
    def status(self) -> VehicleStatus:
        snap = self.vehicle.snapshot
        if snap is not self._snap:  # one conversion per vehicle tick
            self._snap = snap
            # PX4's attitude estimate is accurate to a fraction of a degree: the truth stands in
            # for it, taken in the app's frames (z-up world, FLU) from the simulator state the
            # snapshot's NED / FRD quaternion was converted from (one conversion fewer per tick)
            q = snap.sim_state.vehicle_quat_wxyz
            self._status = VehicleStatus(armed=bool(snap.armed), landed=snap.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND,
                                         attitude_quat_wxyz=(float(q[0]), float(q[1]), float(q[2]), float(q[3])),
                                         piloted=self.sequencer.taken_over)
            if self.recorder is not None:
                self._report(snap)
        return self._status

    def _report(self, snap) -> None:
        """Telemetry and state-change events into the log, as the MAVSDK link writes them."""
        rec, t_ns = self.recorder, int(round(snap.t_s * 1e9))
        mode, landed = flight_mode_name(snap.custom_mode), _LANDED_NAMES.get(snap.landed_state, "UNKNOWN")
        seen = (bool(snap.armed), mode, landed)
        if seen != self._seen:
            old = self._seen or (None, None, None)
            if seen[0] != old[0]:
                rec.event(t_ns, "armed", "armed" if seen[0] else "disarmed")
            if mode != old[1]:
                rec.event(t_ns, "mode", mode if old[1] is None else f"{old[1]} -> {mode}")
            if landed != old[2]:
                rec.event(t_ns, "landed_state", landed)
            self._seen = seen
        n = self._n_status
        self._n_status += 1
        if n % VEHICLE_TELEMETRY_EVERY == 0:
            st = self._status
            rec.telemetry(t_ns, "vehicle", {
                "armed": st.armed, "landed": st.landed, "flight_mode": mode, "landed_state": landed,
                "in_air": landed != "ON_GROUND", "attitude_quat_wxyz_enu_flu": list(st.attitude_quat_wxyz),
                "attitude_quat_wxyz_ned_frd": [float(x) for x in snap.quat_ned_frd_wxyz],
                "angular_velocity_frd_rad_s": [float(x) for x in snap.rate_frd_rad_s],
                "position_ned_m": [float(x) for x in snap.pos_ned_m], "velocity_ned_m_s": [float(x) for x in snap.vel_ned_m_s]})
        if n % BATTERY_TELEMETRY_EVERY == 0:
            rem = self.vehicle.params.battery_remaining(snap.battery_v)
            rec.telemetry(t_ns, "battery", {"voltage_v": float(snap.battery_v),
                                            "remaining_frac": float(rem) if math.isfinite(rem) else None})

    def send_setpoint(self, t_ns: int, rate_sp_frd_rad_s: np.ndarray, thrust_norm: float) -> None:
        seq = self.sequencer
        seq.on_setpoint(t_ns)
        snap = self.vehicle.snapshot
        orders = seq.poll(t_ns, main_mode(snap.custom_mode) == MainMode.OFFBOARD, flight_mode_name(snap.custom_mode),
                          bool(snap.armed), snap.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND)
        if seq.taken_over is not None:  # a pilot or PX4 has the vehicle: no setpoint, no command
            self._drain(t_ns)
            return
        r = rate_sp_frd_rad_s
        self.vehicle.on_attitude_target(TYPE_MASK_BODY_RATES, _Q_UNUSED, (float(r[0]), float(r[1]), float(r[2])),
                                        float(thrust_norm))
        self.setpoints_sent += 1
        if orders.request_offboard:
            ok, text = self._send(t_ns, *OFFBOARD_COMMAND)
            seq.on_offboard_result(t_ns, ok, text)
        if orders.arm:
            self._send(t_ns, *ACTION_COMMANDS[Action.ARM])
        self._drain(t_ns)

    def request_action(self, t_ns: int, action: Action) -> None:
        spec = ACTION_COMMANDS.get(action)
        if spec is None or self.sequencer.taken_over is not None:
            return
        if action == Action.ARM:
            if not self.sequencer.request_arm(t_ns):
                self._drain(t_ns)
                return
        else:
            self.sequencer.release(t_ns, f"{spec[0]} asked")
        self._send(t_ns, *spec)
        self._drain(t_ns)

    # ------------------------------------------------------------------ vision
    def forward_vision(self, frames: Sequence[ReceivedFrame]) -> None:
        """Forward the vehicle's pose of each received frame as PX4's vision estimate (only a
        tracked, finite pose: PX4 drops vision it cannot fuse)."""
        for r in frames:
            b = r.frame.body(ROLE_VEHICLE)
            if b is not None and b.tracked and all(math.isfinite(x) for x in b.pos_world_m):
                self.vehicle.on_vision()
                self.vision_forwarded += 1

    # ------------------------------------------------------------------ helpers
    def in_offboard(self) -> bool:
        return main_mode(self.vehicle.snapshot.custom_mode) == MainMode.OFFBOARD

    def _send(self, t_ns: int, name: str, command_id: int, p: tuple[float, ...]) -> tuple[bool, str | None]:
        res = self.vehicle.command(command_id, p)
        ok = res.result == mavlink.MAV_RESULT_ACCEPTED
        self.commands.append(CommandRecord(t_ns, name, ok, res.text))
        if self.recorder is not None:
            if ok:
                self.recorder.event(t_ns, "action", f"{name} accepted")
            else:
                self.recorder.event(t_ns, "refused", f"{name} refused (MAV_RESULT {res.result}): {res.text or 'no reason'}",
                                    "error")
        return ok, res.text

    def _drain(self, t_ns: int) -> None:
        # (asked every tick: nothing to pop is the rule)
        texts = self.vehicle.pop_status_texts() if self.vehicle.has_status_texts() else ()
        events = self.sequencer.pop_events()
        if not texts and not events:
            return
        self.status_texts.extend((t_ns, sev, text) for sev, text in texts)
        rec = self.recorder
        if rec is not None:
            for e in events:
                rec.event(e.t_ns, e.kind, e.text, e.severity)
            for sev, text in texts:
                rec.telemetry(t_ns, "status_text", {"severity": _SEVERITY_NAME.get(sev, "info"), "text": text})
                rec.event(t_ns, "status_text", text, _SEVERITY.get(sev, "info"))
