"""PX4-like MAVLink endpoint of the bench vehicle (pymavlink over UDP, one I/O thread).

Like PX4 SITL it binds a local UDP port and *sends* to the offboard computer's port
(default 127.0.0.1:14540, where MAVSDK listens with ``udpin://``); replies go wherever
packets come from. Sysid 1 / compid 1, MAVLink 2.

What it speaks (PX4 v1.14-1.17 behaviour, docs/bench.md "The bench vehicle: `slung sim`"):

* HEARTBEAT 1 Hz (type quadrotor, autopilot PX4, base_mode / custom_mode of the commander,
  system_status standby / active), AUTOPILOT_VERSION on request;
* COMMAND_LONG / COMMAND_INT answered with COMMAND_ACK of the same id: the commander's
  commands (arm/disarm/kill 400, set mode 176, land 21, takeoff 22, terminate 185), plus
  511 SET_MESSAGE_INTERVAL, 512 REQUEST_MESSAGE, 520 REQUEST_AUTOPILOT_CAPABILITIES; others
  UNSUPPORTED. A refusal comes with a STATUSTEXT giving the reason;
* SET_ATTITUDE_TARGET -> the commander (applied in OFFBOARD only);
* ODOMETRY / VISION_POSITION_ESTIMATE -> the EKF2 model (:mod:`sim.px4.ekf2_fusion`: PX4's
  routing and frames, EKF2_EV_CTRL, heading alignment only from a NED pose); a message EKF2
  would not fuse is announced once; SET_GPS_GLOBAL_ORIGIN gives EKF2 a global position;
* the parameter protocol (PARAM_REQUEST_LIST / _READ / PARAM_SET -> PARAM_VALUE, INT32
  bytewise as PX4);
* telemetry at PX4-like rates: ATTITUDE_QUATERNION, ATTITUDE, LOCAL_POSITION_NED, ODOMETRY,
  EXTENDED_SYS_STATE, SYS_STATUS (pre-arm health bit), BATTERY_STATUS, ATTITUDE_TARGET,
  ESTIMATOR_STATUS (1 Hz, PX4's solution flags), STATUSTEXT; TIMESYNC answered;
* the events protocol with PX4's health and arming-check report (:mod:`sim.px4.events`):
  COMPONENT_METADATA on request, the event definitions over MAVLink FTP
  (:mod:`sim.px4.mavlink_ftp`), the report on each change of the checks and on
  MAV_CMD_RUN_PREARM_CHECKS, REQUEST_EVENT answered, CURRENT_EVENT_SEQUENCE every 3 s.

Receive path: each UDP datagram is parsed on its own (:func:`parse_datagram`, no parser state
carried from one datagram to the next), so a stray or truncated datagram costs nothing but
its own bytes; bytes that are not part of a valid message (bad prefix, bad CRC, truncated,
unknown message id) are counted (:class:`RxStats`). Telemetry goes to the configured targets
and to *peers*: source addresses that sent a valid message from another system than the
vehicle itself (a GCS, MAVSDK, an offboard computer), at most ``max_peers`` of them, each
dropped after ``peer_timeout_s`` of silence. Garbage never makes its sender a destination.

The telemetry is the vehicle's snapshot estimate: a model of EKF2 fusing vision by default
(``slung sim --telemetry ekf``, :mod:`sim.px4.ekf_model`), or the simulator's truth.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink: MAVLink 2 extension fields

import math
import select
import socket
import threading
import time
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from app.core.frames import quat_to_rotmat
from app.core.validation import all_finite
from app.plumbing.stats import Int64Ring
from app.plumbing.threadname import name_os_thread
from sim.px4 import events as EV
from sim.px4 import mavlink_extra as MX
from sim.px4 import params as P
from sim.px4.bench_vehicle import BenchVehicle, VehicleSnapshot
from sim.px4.ekf2_fusion import PoseFrame, classify_odometry
from sim.px4.mavlink_ftp import FtpServer

SYSID = 1
COMPID = 1

#: Default telemetry streams: message id -> rate [Hz]. PX4's MAVLINK_MODE_ONBOARD defaults
#: (``mavlink_main.cpp`` ``configure_streams_to_default``; the SITL offboard link on 14540 is
#: an onboard link), which PX4 v1.17 SITL showed through MAVSDK: ATTITUDE ~100 Hz,
#: ATTITUDE_QUATERNION ~50 Hz (angular velocity, carried by both, ~150 Hz), position ~30 Hz,
#: ATTITUDE_TARGET ~10 Hz.
DEFAULT_STREAM_HZ: dict[int, float] = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: 100.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
    mavlink.MAVLINK_MSG_ID_ODOMETRY: 30.0,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 5.0,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET: 10.0,
    mavlink.MAVLINK_MSG_ID_ESTIMATOR_STATUS: 1.0,
}

#: Peers (senders of valid MAVLink) that get telemetry besides the configured targets.
DEFAULT_MAX_PEERS = 8
#: A peer that sent nothing valid for this long [s] gets no more telemetry.
DEFAULT_PEER_TIMEOUT_S = 5.0

#: HEARTBEAT custom_mode of OFFBOARD (PX4 main mode 6 in bits 16-23).
_OFFBOARD_CUSTOM_MODE = 6 << 16

#: MAV_FRAME_MOCAP_NED (not in pymavlink's common.xml here).
MAV_FRAME_MOCAP_NED = 14

_CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | mavlink.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)
#: Reported as PX4 v1.15.0 release (major << 24 | minor << 16 | patch << 8 | type 255).
_FLIGHT_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 255

_SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
)


@dataclass(frozen=True, slots=True)
class EndpointConfig:
    """Where the endpoint listens and sends.

    ``bind_host``/``bind_port``: local UDP address (port 0: any free port; PX4 SITL uses
    14580). ``targets``: (host, port) pairs telemetry is always sent to (MAVSDK's udpin port,
    a GCS).

    ``max_peers``: how many other senders of valid MAVLink (GCS, offboard computers) get
    telemetry besides the targets; a new peer beyond it is refused (counted) until one
    expires. ``peer_timeout_s``: a peer silent this long [s] is dropped (MAVSDK and every GCS
    send a HEARTBEAT at 1 Hz, so 5 s is five missed heartbeats).
    """

    bind_host: str = "127.0.0.1"
    bind_port: int = 0
    targets: tuple[tuple[str, int], ...] = (("127.0.0.1", 14540),)
    max_peers: int = DEFAULT_MAX_PEERS
    peer_timeout_s: float = DEFAULT_PEER_TIMEOUT_S
    #: accept messages only from these MAVLink system ids (empty: any); others are counted in
    #: ``RxStats.refused_sysid`` and dropped unread (no command, no setpoint, no telemetry)
    allowed_sysids: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        if not all(isinstance(s, int) and 1 <= s <= 255 for s in self.allowed_sysids):
            raise ValueError(f"EndpointConfig.allowed_sysids {self.allowed_sysids!r}: system ids are 1..255")
        if isinstance(self.max_peers, bool) or not isinstance(self.max_peers, int) or not 0 <= self.max_peers <= 64:
            raise ValueError(f"EndpointConfig.max_peers {self.max_peers!r} outside 0..64")
        if not (isinstance(self.peer_timeout_s, (int, float)) and math.isfinite(self.peer_timeout_s)
                and self.peer_timeout_s > 0.0):
            raise ValueError(f"EndpointConfig.peer_timeout_s must be a finite number > 0, got {self.peer_timeout_s!r}")
        if not (0 <= self.bind_port <= 65535):
            raise ValueError(f"EndpointConfig.bind_port {self.bind_port} outside 0..65535")
        if not self.targets:
            raise ValueError("EndpointConfig.targets must name at least one (host, port)")
        for h, p in self.targets:
            if not (0 < int(p) <= 65535):
                raise ValueError(f"EndpointConfig.targets port {p} of {h} outside 1..65535")


_V1_MARKER = 0xFE
_V2_MARKER = 0xFD
_V1_OVERHEAD = 6 + 2  # header + CRC
_V2_OVERHEAD = 10 + 2
_SIGNATURE_LEN = 13
_IFLAG_SIGNED = 0x01


def parse_datagram(data: bytes, decoder: mavlink.MAVLink) -> tuple[list, int]:
    """The valid MAVLink messages in one datagram, and the number of bytes that belong to none.

    Framing starts afresh at the datagram's first byte (nothing is carried over from earlier
    datagrams). At each offset a MAVLink 1/2 start marker opens a candidate frame whose length
    the header gives; it is accepted when it lies inside the datagram and ``decoder.decode``
    checks its length and CRC; otherwise the scan moves on by one byte, so garbage in front of
    a valid message does not swallow it. Messages of an id the dialect does not know cannot
    have their CRC checked and are counted as bad bytes. ``decoder`` is only used for its
    stateless :meth:`decode` (no signing key set).
    """
    msgs = []
    good = 0
    n = len(data)
    i = 0
    while i < n:
        b = data[i]
        if b == _V2_MARKER and i + 3 <= n:
            flags = data[i + 2]
            size = _V2_OVERHEAD + data[i + 1] + (_SIGNATURE_LEN if flags & _IFLAG_SIGNED else 0)
            ok_flags = not flags & ~_IFLAG_SIGNED
        elif b == _V1_MARKER and i + 2 <= n:
            size = _V1_OVERHEAD + data[i + 1]
            ok_flags = True
        else:
            i += 1
            continue
        if ok_flags and i + size <= n:
            try:
                msg = decoder.decode(bytearray(data[i:i + size]))
            except mavlink.MAVError:
                msg = None
            if msg is not None and msg.get_msgId() != mavlink.MAVLINK_MSG_ID_UNKNOWN:
                msgs.append(msg)
                good += size
                i += size
                continue
        i += 1
    return msgs, n - good


@dataclass
class RxStats:
    """Receive counters: datagrams, valid messages, bytes in no valid message and the
    datagrams that had any, peers refused because ``max_peers`` were active, peers expired,
    messages dropped because their system id is not in ``allowed_sysids``."""

    datagrams: int = 0
    messages: int = 0
    bad_bytes: int = 0
    bad_datagrams: int = 0
    peers_refused: int = 0
    peers_expired: int = 0
    refused_sysid: int = 0


class SetpointRxLog:
    """Receive times (CLOCK_MONOTONIC [ns]) of SET_ATTITUDE_TARGET, for rate / jitter figures:
    the newest ``maxlen`` (26 min at 250 Hz), in a buffer allocated here (3.2 MB; a deque of
    ints grew by 40 bytes a setpoint until full)."""

    def __init__(self, maxlen: int = 400_000):
        self._t = Int64Ring(maxlen)

    def add(self, t_ns: int) -> None:
        self._t.append(t_ns)

    def times_ns(self) -> np.ndarray:
        return self._t.values()


def setpoint_stream_figures(times_ns: np.ndarray) -> dict[str, float]:
    """``setpoint_rate_hz`` (count-1 over the span), ``jitter_p99_ms`` (99th percentile of
    |period - mean period|), ``period_mean_ms``, ``period_max_ms``, ``count``."""
    t = np.sort(np.asarray(times_ns, dtype=np.int64))
    if t.size < 3:
        return {"count": int(t.size), "setpoint_rate_hz": math.nan, "jitter_p99_ms": math.nan, "period_mean_ms": math.nan, "period_max_ms": math.nan}
    d = np.diff(t) * 1e-6
    mean = float(d.mean())
    return {
        "count": int(t.size),
        "setpoint_rate_hz": 1000.0 / mean,
        "jitter_p99_ms": float(np.percentile(np.abs(d - mean), 99)),
        "period_mean_ms": mean,
        "period_max_ms": float(d.max()),
    }


class MavlinkEndpoint:
    """The UDP endpoint. :meth:`start` spawns the I/O thread, :meth:`stop` joins it and
    closes the socket (idempotent)."""

    def __init__(self, vehicle: BenchVehicle, config: EndpointConfig = EndpointConfig()):
        self.vehicle = vehicle
        self.config = config
        self.mav = mavlink.MAVLink(None, srcSystem=SYSID, srcComponent=COMPID)  # packs what is sent
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        try:
            self.sock.bind((config.bind_host, config.bind_port))
        except OSError as e:
            self.sock.close()
            # The bare errno says nothing about which socket: name it and the usual cause.
            raise OSError(e.errno, f"MAVLink endpoint cannot bind udp {config.bind_host}:{config.bind_port}: "
                                   f"{e.strerror} (another slung sim or PX4 SITL running? choose --mavlink-bind)") from e
        self.sock.setblocking(False)
        self.targets = [(h, int(p)) for h, p in config.targets]
        #: peer address -> time.monotonic() of its last valid message (insertion-ordered)
        self._peers: dict[tuple[str, int], float] = {}
        self._decoder = mavlink.MAVLink(None)  # stateless decode() of single frames only
        self.rx = RxStats()
        self.stream_hz = dict(DEFAULT_STREAM_HZ)
        self._next_due: dict[int, float] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.setpoint_log = SetpointRxLog()
        self.tx_count = 0
        self.tx_errors = 0
        self._odom_warned = False
        self._last_hb = None
        self._echo_sent = None  # the setpoint the last ATTITUDE_TARGET echoed
        self._has_texts = getattr(vehicle, "has_status_texts", None)
        # events protocol (a vehicle without arming_checks() has none)
        self._arming_checks = getattr(vehicle, "arming_checks", None)
        self._meta_files = EV.metadata_files()
        self.ftp = FtpServer(self._meta_files)
        self.events = EV.EventSender()
        self._t0 = time.monotonic()
        self._checks_next_s = 0.0
        self._report_last_s = -1e9
        self._report_forced = False

    @property
    def local_address(self) -> tuple[str, int]:
        return self.sock.getsockname()

    # ---------------------------------------------------------------- lifecycle
    def start(self) -> MavlinkEndpoint:
        self._thread = threading.Thread(target=self._run, name="mavlink-endpoint", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        try:
            self.sock.close()
        except OSError:
            pass

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    # ---------------------------------------------------------------- I/O loop
    def _run(self) -> None:
        name_os_thread()
        now = time.monotonic()
        for mid in self.stream_hz:
            self._next_due[mid] = now
        while not self._stop.is_set():
            now = time.monotonic()
            self._send_due(now)
            self._flush_texts()
            if self._arming_checks is not None:
                self._events_poll(now)
            wait = min(self._next_due.values(), default=now + 0.05) - time.monotonic()
            try:
                r, _, _ = select.select([self.sock], [], [], min(max(wait, 0.0), 0.01))
            except (OSError, ValueError):
                break
            if r:
                self._drain()

    def _drain(self) -> None:
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
            except BlockingIOError:
                return
            except OSError:
                return
            rx_ns = time.monotonic_ns()
            msgs, bad = parse_datagram(data, self._decoder)
            rx = self.rx
            allowed = self.config.allowed_sysids
            if allowed and msgs:
                kept = [m for m in msgs if m.get_srcSystem() in allowed]
                rx.refused_sysid += len(msgs) - len(kept)
                msgs = kept
            rx.datagrams += 1
            rx.messages += len(msgs)
            if bad:
                rx.bad_bytes += bad
                rx.bad_datagrams += 1
            if any(_from_peer(m) for m in msgs):
                self._heard_from(addr, rx_ns * 1e-9)
            for msg in msgs:
                try:
                    self._handle(msg, addr, rx_ns)
                except Exception as exc:  # noqa: BLE001 - a malformed message must not kill the link; told as a status text
                    self.vehicle.say(mavlink.MAV_SEVERITY_WARNING, f"MAVLink {msg.get_type()} dropped: {exc}"[:50])

    @property
    def rx_count(self) -> int:
        """Valid MAVLink messages received."""
        return self.rx.messages

    def _heard_from(self, addr, now_s: float) -> None:
        """A valid message from another system came from ``addr``: (re)admit it as a peer."""
        peers = self._peers
        if addr in peers or addr in self.targets:
            if addr in peers:
                peers[addr] = now_s
            return
        self._expire_peers(now_s)
        if len(peers) >= self.config.max_peers:
            self.rx.peers_refused += 1
            return
        peers[addr] = now_s

    def _expire_peers(self, now_s: float) -> None:
        limit = now_s - self.config.peer_timeout_s
        for a in [a for a, t in self._peers.items() if t < limit]:
            del self._peers[a]
            self.rx.peers_expired += 1

    @property
    def peers(self) -> list[tuple[str, int]]:
        """Addresses that get telemetry besides the targets (a snapshot, any thread)."""
        return list(self._peers)

    def rx_figures(self) -> dict:
        """The receive counters and the active peers (for the status line and --stats-json)."""
        return {**vars(self.rx), "rx": self.rx.messages, "peers": len(self._peers)}

    def _send(self, msg, addr=None) -> None:
        buf = msg.pack(self.mav)
        dests = [addr] if addr is not None else self._destinations()
        for d in dests:
            try:
                self.sock.sendto(buf, d)
                self.tx_count += 1
            except OSError:
                self.tx_errors += 1

    def _destinations(self):
        if self._peers:
            self._expire_peers(time.monotonic())  # on the I/O thread, the only one that mutates
            return self.targets + list(self._peers)
        return self.targets

    def _flush_texts(self) -> None:
        has = self._has_texts
        if has is not None and not has():
            return  # the usual case on every pass of the I/O loop: no lock taken
        for sev, text in self.vehicle.pop_status_texts():
            self._send(mavlink.MAVLink_statustext_message(sev, text.encode("ascii", "replace")[:50], 0, 0))

    # ---------------------------------------------------------------- events
    #: the checks are looked at this often [s]; a changed result is reported at most this often
    CHECKS_PERIOD_S = 0.25
    REPORT_MIN_INTERVAL_S = 0.5

    def _time_boot_ms(self) -> int:
        return int((time.monotonic() - self._t0) * 1000.0)

    def _events_poll(self, now: float) -> None:
        cur = self.events.current_sequence(now)
        if cur is not None:
            self._send(cur)
        if now < self._checks_next_s and not self._report_forced:
            return
        self._checks_next_s = now + self.CHECKS_PERIOD_S
        checks, present = self._arming_checks()
        changed = self.events.last_report != (tuple(checks), present)
        if self._report_forced or (changed and now - self._report_last_s >= self.REPORT_MIN_INTERVAL_S):
            self._report_forced = False
            self._report_last_s = now
            for m in self.events.report(self._time_boot_ms(), checks, present):
                self._send(m)

    # ---------------------------------------------------------------- telemetry
    def _send_due(self, now: float) -> None:
        snap = self.vehicle.snapshot
        # An extra HEARTBEAT as soon as armed state or mode changes, so that MAVSDK (which
        # learns both only from HEARTBEAT) does not lag the vehicle by up to a second.
        hb = (snap.base_mode, snap.custom_mode, snap.armed)
        if hb != self._last_hb:
            self._last_hb = hb
            self._send(self._telemetry(mavlink.MAVLINK_MSG_ID_HEARTBEAT, snap))
        next_due = self._next_due
        for mid, due in next_due.items():  # replaces values of existing keys only: no copy needed
            if now < due:
                continue
            hz = self.stream_hz.get(mid, 0.0)
            if hz <= 0.0:
                continue
            if mid == mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET and snap.applied_target is self._echo_sent:
                msg = None  # PX4 sends it only for a setpoint published since (streams/ATTITUDE_TARGET.hpp)
            else:
                msg = self._telemetry(mid, snap)
                if msg is not None and mid == mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET:
                    self._echo_sent = snap.applied_target
            if msg is not None:
                self._send(msg)
            nxt = due + 1.0 / hz
            next_due[mid] = nxt if nxt > now else now + 1.0 / hz

    def _telemetry(self, mid: int, s: VehicleSnapshot):
        t_ms = int(s.t_s * 1000.0) & 0xFFFFFFFF
        t_us = int(s.t_s * 1e6)
        if mid == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            status = mavlink.MAV_STATE_ACTIVE if s.armed else mavlink.MAV_STATE_STANDBY
            return mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, s.base_mode, s.custom_mode, status, 3
            )
        q = _floats(s.quat_ned_frd_wxyz)
        r = _floats(s.rate_frd_rad_s)
        if mid == mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            return mavlink.MAVLink_attitude_quaternion_message(t_ms, q[0], q[1], q[2], q[3], r[0], r[1], r[2], [0.0] * 4)
        if mid == mavlink.MAVLINK_MSG_ID_ATTITUDE:
            roll, pitch, yaw = s.euler_rad
            return mavlink.MAVLink_attitude_message(t_ms, roll, pitch, yaw, r[0], r[1], r[2])
        p = _floats(s.pos_ned_m)
        v = _floats(s.vel_ned_m_s)
        if mid == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            return mavlink.MAVLink_local_position_ned_message(t_ms, p[0], p[1], p[2], v[0], v[1], v[2])
        if mid == mavlink.MAVLINK_MSG_ID_ODOMETRY:
            # PX4 sends the velocity in the child frame (body FRD).
            vb = quat_to_rotmat(s.quat_ned_frd_wxyz).T @ np.asarray(v)
            nan21 = [math.nan] + [0.0] * 20
            return mavlink.MAVLink_odometry_message(
                t_us, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD, p[0], p[1], p[2], q,
                float(vb[0]), float(vb[1]), float(vb[2]), r[0], r[1], r[2], nan21, nan21, 0,
                mavlink.MAV_ESTIMATOR_TYPE_VISION, 100,
            )
        if mid == mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            return mavlink.MAVLink_extended_sys_state_message(mavlink.MAV_VTOL_STATE_UNDEFINED, s.landed_state)
        if mid == mavlink.MAVLINK_MSG_ID_SYS_STATUS:
            present = _SENSORS | mavlink.MAV_SYS_STATUS_PREARM_CHECK
            health = _SENSORS | (mavlink.MAV_SYS_STATUS_PREARM_CHECK if s.prearm_ok else 0)
            mv = _mv(s.battery_v)
            return mavlink.MAVLink_sys_status_message(present, present, health, 0, mv, -1, self._remaining(s.battery_v), 0, 0, 0, 0, 0, 0, 0, 0, 0)
        if mid == mavlink.MAVLINK_MSG_ID_BATTERY_STATUS:
            n = min(10, int(self.vehicle.params.get("BAT1_N_CELLS")))
            cell = _mv(s.battery_v / n) if math.isfinite(s.battery_v) else 65535
            volts = [cell] * n + [65535] * (10 - n)
            return mavlink.MAVLink_battery_status_message(
                0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 32767, volts[:10], -1, -1, -1,
                self._remaining(s.battery_v), 0, 0, [0, 0, 0, 0], 0, 0,
            )
        if mid == mavlink.MAVLINK_MSG_ID_ESTIMATOR_STATUS:
            return mavlink.MAVLink_estimator_status_message(t_us, s.ekf.solution_flags, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                                                            0.01, 0.01)
        if mid == mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET:
            a = s.applied_target
            # armed: the controllers' setpoints; disarmed in OFFBOARD: the offboard setpoints
            # received (PX4 publishes them in OFFBOARD armed or not)
            if a is None or not (s.armed or s.custom_mode == _OFFBOARD_CUSTOM_MODE):
                return None
            return mavlink.MAVLink_attitude_target_message(
                t_ms, a.type_mask, list(a.q_ned_frd_wxyz), a.rate_frd_rad_s[0], a.rate_frd_rad_s[1], a.rate_frd_rad_s[2], a.thrust_norm
            )
        return None

    def _remaining(self, volts: float) -> int:
        """Battery remaining [%] (-1 unknown), PX4's voltage-based estimate (BAT1_* params)."""
        r = self.vehicle.params.battery_remaining(volts)
        return int(round(r * 100)) if math.isfinite(r) else -1

    # ---------------------------------------------------------------- inbound
    def _for_us(self, msg) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, SYSID) and tc in (0, COMPID)

    def _handle(self, msg, addr, rx_ns: int) -> None:
        mid = msg.get_msgId()
        if mid == mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET:
            if not self._for_us(msg):
                return
            self.setpoint_log.add(rx_ns)
            self.vehicle.on_attitude_target(
                msg.type_mask, msg.q, (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate), msg.thrust
            )
        elif mid in (mavlink.MAVLINK_MSG_ID_COMMAND_LONG, mavlink.MAVLINK_MSG_ID_COMMAND_INT):
            if not self._for_us(msg):
                return
            if mid == mavlink.MAVLINK_MSG_ID_COMMAND_LONG:
                p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
            else:
                p = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
            result = self._command(msg.command, p, addr)
            self._send(mavlink.MAVLink_command_ack_message(msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()), addr)
            self._flush_texts()
        elif mid == mavlink.MAVLINK_MSG_ID_SET_MODE:
            # the legacy mode message ground stations still send: the same as MAV_CMD_DO_SET_MODE
            # (PX4 answers it with no ACK of its own; the mode shows in the next HEARTBEAT)
            if msg.target_system in (0, SYSID):
                cm = int(msg.custom_mode)
                self.vehicle.command(mavlink.MAV_CMD_DO_SET_MODE,
                                     (float(msg.base_mode), float((cm >> 16) & 0xFF), float((cm >> 24) & 0xFF)))
                self._flush_texts()
        elif mid == mavlink.MAVLINK_MSG_ID_ODOMETRY:
            frame, why = classify_odometry(msg.frame_id, msg.estimator_type, all_finite((msg.x, msg.y, msg.z)))
            if frame != PoseFrame.NONE:
                self.vehicle.on_vision(frame)
            elif not self._odom_warned:
                # PX4 says nothing; the bench says it once, as a hint for whoever reads its log
                self._odom_warned = True
                self.vehicle.say(mavlink.MAV_SEVERITY_WARNING, why)
        elif mid == mavlink.MAVLINK_MSG_ID_VISION_POSITION_ESTIMATE:
            if all_finite((msg.x, msg.y, msg.z)):
                self.vehicle.on_vision(PoseFrame.NED)
        elif mid == mavlink.MAVLINK_MSG_ID_SET_GPS_GLOBAL_ORIGIN:
            if getattr(msg, "target_system", 0) in (0, SYSID):
                self.vehicle.set_global_origin()
        elif mid == mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST:
            if self._for_us(msg):
                for i, _s in enumerate(P.PARAM_SPECS):
                    self._send_param(i, addr)
        elif mid == mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ:
            if self._for_us(msg):
                idx = self._param_index(msg.param_id, msg.param_index)
                if idx is not None:
                    self._send_param(idx, addr)
        elif mid == mavlink.MAVLINK_MSG_ID_PARAM_SET:
            if self._for_us(msg):
                self._param_set(msg, addr)
        elif mid == mavlink.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL:
            if msg.target_system in (0, SYSID) and msg.target_component in (0, COMPID):
                for r in self.ftp.handle(msg.payload):
                    self._send(mavlink.MAVLink_file_transfer_protocol_message(
                        0, msg.get_srcSystem(), msg.get_srcComponent(), r.encode()), addr)
        elif mid == MX.REQUEST_EVENT:
            if self._for_us(msg):
                for m in self.events.on_request(msg.first_sequence, msg.last_sequence, msg.get_srcSystem(),
                                                msg.get_srcComponent()):
                    self._send(m, addr)
        elif mid == mavlink.MAVLINK_MSG_ID_TIMESYNC:
            if msg.tc1 == 0:
                # (this dialect's TIMESYNC has no target fields: tc1, ts1 only)
                self._send(mavlink.MAVLink_timesync_message(time.monotonic_ns(), msg.ts1), addr)

    def _command(self, command: int, p, addr) -> int:
        if command in (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_CMD_REQUEST_MESSAGE) and not (
                math.isfinite(p[0]) and 0 <= p[0] < 2**24):
            return mavlink.MAV_RESULT_DENIED  # a message id is a 24-bit integer: NaN, inf, -1 name none
        if command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            mid = int(p[0])
            if mid not in DEFAULT_STREAM_HZ:
                return mavlink.MAV_RESULT_UNSUPPORTED
            us = p[1]
            if us == -1:
                self.stream_hz[mid] = 0.0
            elif us == 0:
                self.stream_hz[mid] = DEFAULT_STREAM_HZ[mid]
            elif us > 0:
                self.stream_hz[mid] = min(1e6 / us, 250.0)
            else:
                return mavlink.MAV_RESULT_DENIED
            self._next_due[mid] = time.monotonic()
            return mavlink.MAV_RESULT_ACCEPTED
        if command == mavlink.MAV_CMD_REQUEST_MESSAGE:
            mid = int(p[0])
            if mid == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
                self._send(self._autopilot_version(), addr)
                return mavlink.MAV_RESULT_ACCEPTED
            if mid == MX.COMPONENT_METADATA and self._arming_checks is not None:
                self._send(EV.component_metadata_message(self._time_boot_ms(), self._meta_files), addr)
                return mavlink.MAV_RESULT_ACCEPTED
            msg = self._telemetry(mid, self.vehicle.snapshot) if mid in DEFAULT_STREAM_HZ else None
            if msg is None:
                return mavlink.MAV_RESULT_UNSUPPORTED
            self._send(msg, addr)
            return mavlink.MAV_RESULT_ACCEPTED
        if command == mavlink.MAV_CMD_RUN_PREARM_CHECKS and self._arming_checks is not None:
            self._report_forced = True  # Commander.cpp: the checks re-run and reported, always accepted
            return mavlink.MAV_RESULT_ACCEPTED
        if command == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._send(self._autopilot_version(), addr)
            return mavlink.MAV_RESULT_ACCEPTED
        return self.vehicle.command(command, p).result

    def _autopilot_version(self):
        return mavlink.MAVLink_autopilot_version_message(
            _CAPABILITIES, _FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0x534C554E47, [0] * 18
        )

    # ---------------------------------------------------------------- parameters
    def _param_index(self, param_id, index: int) -> int | None:
        if index is not None and index >= 0:
            return index if index < len(P.PARAM_SPECS) else None
        name = param_id.decode("ascii", "ignore") if isinstance(param_id, bytes) else str(param_id)
        name = name.rstrip("\x00")
        for i, s in enumerate(P.PARAM_SPECS):
            if s.name == name:
                return i
        return None

    def _send_param(self, idx: int, addr) -> None:
        s = P.PARAM_SPECS[idx]
        value = self.vehicle.params.get(s.name)
        self._send(
            mavlink.MAVLink_param_value_message(s.name.encode("ascii"), P.encode_value(s, value), s.mav_type, len(P.PARAM_SPECS), idx),
            addr,
        )

    def _param_set(self, msg, addr) -> None:
        idx = self._param_index(msg.param_id, -1)
        if idx is None:
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode("ascii", "ignore")
            self.vehicle.say(mavlink.MAV_SEVERITY_WARNING, f"Parameter {name.rstrip(chr(0))} unknown")
            return
        s = P.PARAM_SPECS[idx]
        try:
            self.vehicle.params.set(s.name, P.decode_value(s, msg.param_value, msg.param_type))
        except ValueError as exc:
            self.vehicle.say(mavlink.MAV_SEVERITY_WARNING, str(exc)[:50])
        # PX4 answers with the (possibly unchanged) current value.
        self._send_param(idx, addr)

    # ---------------------------------------------------------------- stats
    def setpoint_figures(self) -> dict[str, float]:
        return setpoint_stream_figures(self.setpoint_log.times_ns())


def _from_peer(msg) -> bool:
    """A message from a system that may receive telemetry: not the vehicle's own identity
    (an echo or another autopilot claiming sysid 1 / compid 1) and not the invalid source 0."""
    sysid, compid = msg.get_srcSystem(), msg.get_srcComponent()
    return sysid != 0 and (sysid, compid) != (SYSID, COMPID)


def _floats(a) -> list[float]:
    """A short vector as a list of Python floats (``tolist`` of an array: one call, not one per element)."""
    return a.tolist() if type(a) is np.ndarray and a.dtype == np.float64 else [float(x) for x in a]


def _mv(volts: float) -> int:
    if not math.isfinite(volts):
        return 65535
    return int(min(max(volts * 1000.0, 0.0), 65534.0))
