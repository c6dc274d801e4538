"""PX4's events protocol and its health and arming-check report, for the bench vehicle.

PX4 says why it will not arm through events (MAVLink EVENT, 410), often with no STATUSTEXT:
each time its checks' results change (and when asked with MAV_CMD_RUN_PREARM_CHECKS) it
sends an *arming-check summary* (per navigation-mode group: can it arm, can it run; per
health component: error, warning), one event per failing check (the mode groups it affects,
the health component, a message), then a *health summary*
(``commander/HealthAndArmingChecks/Common.cpp`` ``Report::report``). A ground station makes
sense of the IDs with PX4's event definitions, which it downloads over MAVLink FTP after
asking for COMPONENT_METADATA (:mod:`sim.px4.mavlink_ftp`).

This module holds what the bench vehicle needs of it:

* :func:`event_definitions` / :func:`general_metadata`: the JSON files it serves (libevents'
  format: the ``px4`` namespace, component 1, PX4's own event IDs, messages and enums for the
  checks the bench vehicle makes, and the navigation-mode groups of the custom modes it
  reports);
* :class:`ArmingCheck`: one failing check (the commander lists them,
  :meth:`sim.px4.commander.Commander.arming_checks`);
* :class:`EventSender`: sequence numbers, the re-send buffer (REQUEST_EVENT is answered from
  it, or with RESPONSE_EVENT_ERROR), CURRENT_EVENT_SEQUENCE every 3 s
  (``mavlink_events.cpp``), and :meth:`EventSender.report` for the three-part report.
"""

from __future__ import annotations

import json
import struct
import zlib
from collections import OrderedDict
from dataclasses import dataclass

from sim.px4 import mavlink_extra as mx

COMPONENT = 1  # the autopilot's component id = the px4 namespace's component

#: navigation-mode groups (PX4's ``navigation_mode_group_t``: bit = vehicle_status nav_state)
#: and the custom modes (main << 16 | sub << 24) that belong to each
MODE_GROUPS: dict[str, tuple[int, int, str]] = {
    # name: (bit, custom_mode, description)
    "manual": (0, 1 << 16, "Fully manual mode (w/o any controller support)"),
    "altctl": (1, 2 << 16, "Altitude mode"),
    "posctl": (2, 3 << 16, "Position mode"),
    "mission": (3, (4 << 16) | (4 << 24), "Mission mode"),
    "loiter": (4, (4 << 16) | (3 << 24), "Loiter"),
    "rtl": (5, (4 << 16) | (5 << 24), "RTL"),
    "acro": (10, 5 << 16, "Acro"),
    "offboard": (14, 6 << 16, "Offboard"),
    "stab": (15, 7 << 16, "Stabilized"),
    "takeoff": (17, (4 << 16) | (2 << 24), "Takeoff"),
    "land": (18, (4 << 16) | (6 << 24), "Land"),
}


def modes(*names: str) -> int:
    """The navigation_mode_group_t bits of the named groups."""
    return sum(1 << MODE_GROUPS[n][0] for n in names)


ALL_MODES = modes(*MODE_GROUPS)
#: modes PX4 cannot be armed in (``mode_req_prevent_arming``)
PREVENT_ARMING = modes("rtl", "land")

#: PX4's health components (``health_component_t``): name -> (bit, label)
HEALTH: dict[str, tuple[int, str]] = {
    "none": (0, "None"), "absolute_pressure": (1, "Absolute pressure"), "gps": (3, "GPS"),
    "vision_position": (5, "Vision position estimate"), "remote_control": (7, "Remote Control (RC or Joystick)"),
    "motors_escs": (8, "Motors/ESCs"), "battery": (11, "Battery"), "communication_links": (12, "Communication links"),
    "rate_controller": (13, "Rate controller"), "attitude_controller": (14, "Attitude controller"),
    "position_controller": (15, "Position controller"), "attitude_estimate": (16, "Attitude estimate"),
    "local_position_estimate": (17, "Local position estimate"), "system": (20, "System"),
    "global_position_estimate": (24, "Global position estimate"), "magnetometer": (27, "Magnetometer"),
    "accel": (28, "Accelerometer"), "gyro": (29, "Gyroscope"),
}

#: the arming-check events the bench vehicle sends: PX4's name -> (PX4's sub-ID, message)
CHECK_EVENTS: dict[str, tuple[int, str]] = {
    "check_estimator_heading_not_stable": (16642797, "Heading estimate not stable"),
    "check_modes_local_pos": (13835193, "Navigation error: No valid position estimate"),
    "check_modes_global_pos": (10011251, "Navigation error: No valid global position estimate"),
    "check_modes_offboard_signal": (3087815, "No offboard signal"),
    "check_battery_low": (5049764, "Low battery"),
    "check_failure_detector_roll": (8538897, "Attitude failure detected"),
}
ARMING_SUMMARY = ("commander_arming_check_summary", 11047904)
HEALTH_SUMMARY = ("commander_health_summary", 1914663)

LOG_CRITICAL, LOG_ERROR, LOG_PROTOCOL = 2, 3, 8


@dataclass(frozen=True)
class ArmingCheck:
    """One failing check: PX4's event name, the mode groups it keeps from arming, the health
    component it concerns, its log level (external = internal, as PX4 sends)."""

    event: str
    modes: int
    health: str
    log_level: int = LOG_ERROR

    @property
    def message(self) -> str:
        return CHECK_EVENTS[self.event][1]


def _bitfield(name: str, type_: str, entries: dict[int, tuple[str, str]]) -> dict:
    return {"type": type_, "description": name, "is_bitfield": True,
            "entries": {str(v): {"name": n, "description": d} for v, (n, d) in sorted(entries.items())}}


def event_definitions() -> dict:
    """The events metadata (libevents JSON, version 2) the bench vehicle serves."""
    check_args = [{"name": "modes", "type": "navigation_mode_group_t"},
                  {"name": "health_component_index", "type": "uint8_t"}]
    checks = {str(sub): {"name": name, "message": msg, "arguments": check_args}
              for name, (sub, msg) in CHECK_EVENTS.items()}
    checks[str(ARMING_SUMMARY[1])] = {
        "name": ARMING_SUMMARY[0], "type": "summary", "message": "Arming check summary event",
        "arguments": [{"name": "chunk_idx", "type": "uint8_t"}, {"name": "error", "type": "px4::health_component_t"},
                      {"name": "warning", "type": "px4::health_component_t"},
                      {"name": "can_arm", "type": "px4::navigation_mode_group_t"},
                      {"name": "can_run", "type": "px4::navigation_mode_group_t"}]}
    health = {str(HEALTH_SUMMARY[1]): {
        "name": HEALTH_SUMMARY[0], "type": "summary", "message": "Health report summary event",
        "arguments": [{"name": "chunk_idx", "type": "uint8_t"}, {"name": "is_present", "type": "px4::health_component_t"},
                      {"name": "error", "type": "px4::health_component_t"},
                      {"name": "warning", "type": "px4::health_component_t"}]}}
    return {
        "version": 2,
        "components": {str(COMPONENT): {
            "namespace": "px4",
            "enums": {
                "health_component_t": _bitfield("health_component_t", "uint32_t",
                                                {1 << b: (n, lbl) for n, (b, lbl) in HEALTH.items()}),
                "navigation_mode_group_t": _bitfield("navigation_mode_group_t", "uint32_t",
                                                     {1 << b: (n, d) for n, (b, _cm, d) in MODE_GROUPS.items()}),
            },
            "event_groups": {"arming_check": {"events": checks}, "health": {"events": health}},
            "navigation_mode_groups": {"groups": {str(b): [cm] for b, cm, _d in MODE_GROUPS.values()}},
            "supported_protocols": ["health_and_arming_check"],
        }},
    }


EVENTS_PATH = "etc/extras/all_events.json"
GENERAL_PATH = "etc/extras/component_general.json"


def metadata_files() -> dict[str, bytes]:
    """The files the bench vehicle serves over MAVLink FTP: the general metadata (which names
    the events file and its CRC) and the events definitions."""
    events = json.dumps(event_definitions(), sort_keys=True).encode()
    general = {"version": 1, "metadataTypes": [
        {"type": 4, "uri": f"mftp://{EVENTS_PATH}", "fileCrc": zlib.crc32(events)}]}  # 4: COMP_METADATA_TYPE_EVENTS
    return {GENERAL_PATH: json.dumps(general, sort_keys=True).encode(), EVENTS_PATH: events}


def component_metadata_message(time_boot_ms: int, files: dict[str, bytes]):
    """COMPONENT_METADATA: where the general metadata file is and its CRC."""
    return mx.ComponentMetadata(time_boot_ms & 0xFFFFFFFF, zlib.crc32(files[GENERAL_PATH]), f"mftp://{GENERAL_PATH}")


def _event_id(sub_id: int) -> int:
    return (COMPONENT << 24) | sub_id


def _health_bits(names) -> int:
    out = 0
    for n in names:
        out |= 1 << HEALTH[n][0]
    return out


class EventSender:
    """Sequence, buffer and messages of the events protocol (call from one thread)."""

    BUFFER = 64
    CURRENT_SEQUENCE_INTERVAL_S = 3.0

    def __init__(self):
        self.sequence = 0xFFFF  # the next event gets 0
        self._buffer: OrderedDict[int, object] = OrderedDict()
        self._last_current_s = -1e9
        self.last_report: tuple | None = None

    def _next(self, time_ms: int, sub_id: int, log_levels: int, args: bytes):
        self.sequence = (self.sequence + 1) & 0xFFFF
        msg = mx.Event(0, 0, _event_id(sub_id), time_ms & 0xFFFFFFFF, self.sequence, log_levels,
                       list(args) + [0] * (40 - len(args)))
        self._buffer[self.sequence] = msg
        while len(self._buffer) > self.BUFFER:
            self._buffer.popitem(last=False)
        return msg

    def report(self, time_ms: int, checks: list[ArmingCheck], present: tuple[str, ...]) -> list:
        """The three-part health and arming-check report for ``checks`` (the failing ones):
        EVENT messages to send, in order."""
        fail = 0
        err = 0
        for c in checks:
            if c.log_level <= LOG_ERROR:
                fail |= c.modes
                err |= _health_bits([c.health])
        can_run = ALL_MODES & ~fail
        can_arm = can_run & ~PREVENT_ARMING
        lv = (LOG_PROTOCOL << 4) | LOG_PROTOCOL
        out = [self._next(time_ms, ARMING_SUMMARY[1], lv, struct.pack("<BIIII", 0, err, 0, can_arm, can_run))]
        for c in checks:
            out.append(self._next(time_ms, CHECK_EVENTS[c.event][0], (c.log_level << 4) | c.log_level,
                                  struct.pack("<IB", c.modes & 0xFFFFFFFF, HEALTH[c.health][0])))
        out.append(self._next(time_ms, HEALTH_SUMMARY[1], lv,
                              struct.pack("<BIII", 0, _health_bits(present) | err, 0, 0)))
        self.last_report = (tuple(checks), present)
        return out

    def current_sequence(self, now_s: float, force: bool = False):
        """CURRENT_EVENT_SEQUENCE when due (every 3 s) or forced, else None."""
        if not force and now_s - self._last_current_s < self.CURRENT_SEQUENCE_INTERVAL_S:
            return None
        self._last_current_s = now_s
        flags = mx.MAV_EVENT_CURRENT_SEQUENCE_FLAGS_RESET if not self._buffer else 0
        return mx.CurrentEventSequence(self.sequence, flags)

    def on_request(self, first: int, last: int, sysid: int, compid: int) -> list:
        """REQUEST_EVENT: the buffered events first..last, or an error for the first missing one."""
        out = []
        seq = first & 0xFFFF
        end = (last + 1) & 0xFFFF
        for _ in range(self.BUFFER + 1):
            if seq == end:
                break
            msg = self._buffer.get(seq)
            if msg is None:
                oldest = next(iter(self._buffer), (self.sequence + 1) & 0xFFFF)
                out.append(mx.ResponseEventError(sysid, compid, seq, oldest, mx.MAV_EVENT_ERROR_REASON_UNAVAILABLE))
                break
            out.append(msg)
            seq = (seq + 1) & 0xFFFF
        return out
