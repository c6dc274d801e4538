"""A real PX4 SITL's SIH ground truth -> mocap frames on zenoh, in exactly the bridge's format.

With PX4's SIH simulator (``PX4_SIMULATOR=sihsim``), PX4's posix start-up
(``ROMFS/px4fmu_common/init.d-posix/px4-rc.mavlink``) opens a MAVLink instance from UDP
``19450 + i`` to ``127.0.0.1:19410 + i`` (``i`` the PX4 instance) streaming
HIL_STATE_QUATERNION at 25 Hz. This module listens there, turns each message into a
:class:`~slung_wire.mocap_types.MocapFrame` with one ``vehicle`` body and publishes it on
``<prefix>/mocap/frame`` with the bridge's publisher and codec (:mod:`mocap_bridge.publisher`,
:mod:`slung_wire.codec`): ``slung fly`` cannot tell it from ``slung bridge``, so the
application runs unchanged against a real PX4 (the vehicle only: SIH has no load).

What the message holds (PX4 ``src/modules/mavlink/streams/HIL_STATE_QUATERNION.hpp``, filled
from the ``vehicle_*_groundtruth`` topics SIH publishes every physics step, 250 Hz):

* ``attitude_quaternion`` ``(w, x, y, z)``: body FRD -> NED (SIH's ``_q``);
* ``lat``, ``lon`` [1e-7 deg], ``alt`` [mm]: the centre of mass, WGS-84 / AMSL (SIH's
  ``_lla``). SIH's fake ground (``sih.cpp`` ``equations_of_motion``) pushes back only while the
  centre of mass is below ``SIH_LOC_H0`` *and* the net force points down: in a landing, with the
  rotors still carrying most of the weight, the vehicle sinks through it (seen: 9 cm below its
  start after PX4's Land). A lab's floor does not give way, so the published height is held at
  the floor (z >= 0: :class:`TruthConverter` ``floor_z_m``), as a mocap would see the vehicle
  standing on it;
* ``vx vy vz`` [cm/s] NED, ``xacc yacc zacc``; ``time_usec`` is left 0 by PX4 (there is no
  capture time in the message: frames are stamped on arrival, below).

Conversion (:class:`TruthConverter`): position relative to a fixed origin (``origin``, or the
first valid sample: SIH's vehicle starts on the ground, so the floor is at z = 0), north/east
by PX4's own map projection (``MapProjection::project``, azimuthal equidistant on a sphere of
6371 km, what SIH projects its local position with), then into the project's world frame
(``x = east, y = north, z = up``, :mod:`app.core.frames`); attitude FRD->NED -> FLU->ENU by
:func:`app.core.frames.quat_ned_frd_to_enu_flu`. Resolution: 1e-7 deg is 1.11 cm north and
``1.11 cos(lat)`` cm east (0.75 cm at SIH's default 47.4 deg N), 1 mm up: a mocap whose
position noise is that quantisation (about 3.2 / 2.2 / 0.3 mm rms per axis).

Stamps, as QTM's and the bridge's (:class:`CaptureGrid`): a mocap frame number counts capture
periods and the capture time advances with it (``capture = first + (n - 1) T``); the app's state
estimator learns that period and rejects a frame whose capture time does not fit its number
(``out_of_line``). SIH's truth has no time stamp (PX4 leaves ``time_usec`` 0) and arrives as PX4's
MAVLink thread sends it, on SIH's 4 ms lockstep grid with jitter (gaps of 8-16 ms, bursts), so
receive times with consecutive numbers would not fit: the first attempt did exactly that and the
estimator dropped half the frames and lost the pose mid-flight. Instead every sample gets the
slot of a fixed grid of ``period_us`` (default 4000 us, SIH's step: ``1e6 / min(IMU_GYRO_RATEMAX,
IMU_INTEG_RATE)``) from the first sample on, on ``time.monotonic_ns``'s clock (the app's flight
clock, so its capture-clock offset reads as the latency from here on): the latest slot at its
receive time, or the slots just before it for the older samples of a burst read at once, never a
slot already used, at most one period ahead of its receive time (a sample that would need more is
dropped and counted as ``crowded``). Slots without a sample are frame-number gaps, which the app
counts as lost frames; ``bridge_rx_time_ns`` is the receive time on ``time.time_ns``
(CLOCK_REALTIME). What the stamps cannot see: SIH's step -> PX4's MAVLink send (one lockstep
step, 4 ms, at most, plus the stream's scheduling).

Rate: 25 Hz is too slow for mocap (the app wants >= 50 frames/s). The publisher asks PX4 for
``rate_hz`` itself: MAV_CMD_SET_MESSAGE_INTERVAL (511) for HIL_STATE_QUATERNION (115) on that
same link, sent from the listening socket (PX4 answers, and then streams, to the address
packets come from). The request is repeated each status period until PX4 acknowledges it
ACCEPTED and the measured rate reaches :data:`MIN_RATE_HZ`. The same can be done from PX4's
shell (``px4-mavlink --instance i stream -r 250 -s HIL_STATE_QUATERNION -u 19450+i``).
Measured on PX4 main after v1.17.0-beta1 (SITL, lockstep: PX4's clock advances in SIH's 4 ms
steps, and the MAVLink thread wakes on that grid): 200 Hz asked gives 124 Hz (a 5 ms interval
is met every other step), 250 Hz gives about 228 Hz, 300 or 1000 Hz about 221 Hz; the longest
gap is 8-12 ms. Hence the default, 250 Hz.

Process entry (what the rig starts)::

    python -m sim.bench.sih_truth --listen-port 19413 --zenoh-listen tcp/127.0.0.1:PORT --prefix slung

Status about once a second on stdout: ``[sih-truth] waiting ...`` until frames arrive at
:data:`MIN_RATE_HZ` or more, then ``[sih-truth] streaming ...`` (rate, gaps, the request's
answer, the origin). SIGTERM / SIGINT stop it.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink: MAVLink 2 extension fields

import argparse
import math
import select
import signal
import socket
import sys
import threading
import time
from dataclasses import dataclass, field
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink

from app.core.frames import quat_ned_frd_to_enu_flu
from slung_wire.mocap_types import ROLE_VEHICLE, BodySample, MocapFrame

#: PX4's posix start-up: the SIH display link sends from 19450 + i to 19410 + i (instance i).
SIH_PX4_PORT_BASE = 19450
SIH_LISTEN_PORT_BASE = 19410
#: MAVLink message id of HIL_STATE_QUATERNION.
HIL_STATE_QUATERNION_ID = mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION  # 115
#: What the app's pre-flight check wants (``mocap: N frames/s ... (need >= 50)``).
MIN_RATE_HZ = 50.0
DEFAULT_RATE_HZ = 250.0
#: The capture grid's period [us]: SIH's lockstep step at PX4's defaults (IMU_INTEG_RATE 250 Hz).
DEFAULT_PERIOD_US = 4000
#: PX4's CONSTANTS_RADIUS_OF_EARTH [m] (its map projection's sphere).
EARTH_RADIUS_M = 6371000.0
#: MAVLink identity of this component (a companion-side tool, never an autopilot).
SOURCE_SYSTEM, SOURCE_COMPONENT = 255, mavlink.MAV_COMP_ID_USER1

_V1_MARKER, _V2_MARKER = 0xFE, 0xFD
_V1_OVERHEAD, _V2_OVERHEAD, _SIG_LEN = 8, 12, 13
_WANTED = {HIL_STATE_QUATERNION_ID, mavlink.MAVLINK_MSG_ID_COMMAND_ACK}


def sih_ports(instance: int) -> tuple[int, int]:
    """(PX4's local port, the port it sends to) of the SIH link of PX4 instance ``instance``."""
    return SIH_PX4_PORT_BASE + instance, SIH_LISTEN_PORT_BASE + instance


# ------------------------------------------------------------------------------ conversion
@dataclass(frozen=True)
class GeoOrigin:
    """The world frame's origin: WGS-84 latitude / longitude [deg], altitude AMSL [m]."""

    lat_deg: float
    lon_deg: float
    alt_m: float

    def __post_init__(self):
        if not (math.isfinite(self.lat_deg) and -90.0 < self.lat_deg < 90.0):
            raise ValueError(f"origin latitude must be within (-90, 90) deg, got {self.lat_deg!r}")
        if not (math.isfinite(self.lon_deg) and -180.0 <= self.lon_deg <= 180.0):
            raise ValueError(f"origin longitude must be within -180..180 deg, got {self.lon_deg!r}")
        if not math.isfinite(self.alt_m):
            raise ValueError(f"origin altitude must be finite, got {self.alt_m!r}")

    @classmethod
    def parse(cls, text: str) -> GeoOrigin:
        """``"LAT,LON,ALT"`` [deg, deg, m]; ValueError naming the text otherwise."""
        parts = [p.strip() for p in str(text).split(",")]
        try:
            if len(parts) != 3:
                raise ValueError
            lat, lon, alt = (float(p) for p in parts)
        except ValueError:
            raise ValueError(f"origin {text!r}: expected LAT,LON,ALT (deg, deg, m)") from None
        return cls(lat, lon, alt)


def project_north_east(lat_deg: float, lon_deg: float, origin: GeoOrigin) -> tuple[float, float]:
    """(north, east) [m] of a point from ``origin``: PX4's ``MapProjection::project``
    (azimuthal equidistant, sphere of :data:`EARTH_RADIUS_M`), in double precision."""
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    lat0, lon0 = math.radians(origin.lat_deg), math.radians(origin.lon_deg)
    sin_lat, cos_lat = math.sin(lat), math.cos(lat)
    sin0, cos0 = math.sin(lat0), math.cos(lat0)
    cos_d_lon = math.cos(lon - lon0)
    arg = max(-1.0, min(1.0, sin0 * sin_lat + cos0 * cos_lat * cos_d_lon))
    c = math.acos(arg)
    k = c / math.sin(c) if c != 0.0 else 1.0
    north = k * (cos0 * sin_lat - sin0 * cos_lat * cos_d_lon) * EARTH_RADIUS_M
    east = k * cos_lat * math.sin(lon - lon0) * EARTH_RADIUS_M
    return north, east


def truth_position_world(lat_e7: int, lon_e7: int, alt_mm: int, origin: GeoOrigin) -> tuple[float, float, float]:
    """HIL_STATE_QUATERNION's position -> the project's world frame (x east, y north, z up) [m]."""
    north, east = project_north_east(lat_e7 / 1e7, lon_e7 / 1e7, origin)
    return east, north, alt_mm / 1000.0 - origin.alt_m


def truth_quat_world(q_ned_frd_wxyz) -> tuple[float, float, float, float]:
    """HIL_STATE_QUATERNION's attitude (w, x, y, z; FRD -> NED) -> FLU -> ENU (w, x, y, z), unit norm."""
    q = quat_ned_frd_to_enu_flu(q_ned_frd_wxyz)
    return float(q[0]), float(q[1]), float(q[2]), float(q[3])


def sample_is_valid(lat_e7: int, lon_e7: int, q_wxyz) -> bool:
    """False for what PX4 sends before SIH has published its truth (zeroed topics: lat = lon =
    0 or a zero quaternion) and for a non-finite or far-from-unit quaternion."""
    if lat_e7 == 0 and lon_e7 == 0:
        return False
    if not all(math.isfinite(c) for c in q_wxyz):
        return False
    n = math.sqrt(sum(c * c for c in q_wxyz))
    return abs(n - 1.0) < 1e-3


#: samples in a row, and the largest height change [m] between two of them, of a vehicle at
#: rest (the truth stream runs at 200-250 Hz: about half a second)
REST_SAMPLES = 100
REST_STEP_M = 0.0005
#: at rest no higher than this [m] above SIH's ground is standing on it (a vehicle holds its
#: hover far higher)
GROUND_BAND_M = 0.05


class TruthConverter:
    """HIL_STATE_QUATERNION fields -> the vehicle's :class:`BodySample` in the world frame
    (module docstring). ``origin`` None: the first valid sample's position (the vehicle on the
    ground, so the floor is z = 0). ``floor_z_m``: the published height is held at or above it
    (None: not held); ``floored`` counts the samples held.

    A vehicle that came to rest below SIH's ground (sunk through it in a landing: seen 0.20 m
    below it after PX4's Land) stands on the lab's floor: once it has been at rest there for
    :data:`REST_SAMPLES` samples, its height there is the floor (``sunk_m``, the depth of SIH's
    vehicle below its ground that the published heights leave out; ``refloored`` counts the
    times it changed). Without it the next take-off rises the sunk depth unseen (held at the
    floor), then appears climbing fast."""

    def __init__(self, origin: GeoOrigin | None = None, role: str = ROLE_VEHICLE, floor_z_m: float | None = 0.0):
        self.origin = origin
        self.role = role
        self.invalid = 0
        self.floor_z_m = floor_z_m
        self.floored = 0
        self.sunk_m = 0.0
        self.refloored = 0
        self._rest = 0
        self._last_z: float | None = None

    def _follow_floor(self, z: float) -> None:
        """Track the raw height ``z``: at rest below SIH's ground for long enough, that is the floor."""
        last, self._last_z = self._last_z, z
        self._rest = self._rest + 1 if last is not None and abs(z - last) <= REST_STEP_M else 0
        if self._rest >= REST_SAMPLES and z <= GROUND_BAND_M:  # at rest on the ground, not hovering
            sunk = min(0.0, z)  # at rest on SIH's ground itself: no depth left out
            if abs(sunk - self.sunk_m) > REST_STEP_M:
                self.sunk_m = sunk
                self.refloored += 1

    def body(self, lat_e7: int, lon_e7: int, alt_mm: int, q_ned_frd_wxyz) -> BodySample | None:
        """The body sample, or None for a sample that is not (yet) a truth (counted in ``invalid``)."""
        q = tuple(float(c) for c in q_ned_frd_wxyz)
        if not sample_is_valid(lat_e7, lon_e7, q):
            self.invalid += 1
            return None
        if self.origin is None:
            self.origin = GeoOrigin(lat_e7 / 1e7, lon_e7 / 1e7, alt_mm / 1000.0)
        pos = truth_position_world(lat_e7, lon_e7, alt_mm, self.origin)
        if self.floor_z_m is not None:
            self._follow_floor(pos[2])
            pos = (pos[0], pos[1], pos[2] - self.sunk_m)
        if self.floor_z_m is not None and pos[2] < self.floor_z_m:
            pos = (pos[0], pos[1], self.floor_z_m)
            self.floored += 1
        return BodySample(role=self.role, pos_world_m=pos, quat_wxyz=truth_quat_world(q), residual_mm=math.nan,
                          tracked=True)

    def body_of(self, msg) -> BodySample | None:
        """:meth:`body` of a pymavlink HIL_STATE_QUATERNION message."""
        return self.body(msg.lat, msg.lon, msg.alt, msg.attitude_quaternion)


class CaptureGrid:
    """QTM-like stamps for samples that arrive irregularly (module docstring): slot ``k`` of
    ``period_us`` from the first sample on is frame number ``k + 1`` captured at ``t0 + k
    period``. :meth:`stamps` gives, for ``n`` samples in hand at ``rx_us`` (oldest first), each
    one's ``(frame_number, capture_time_us)`` or None (dropped: ``crowded``)."""

    def __init__(self, period_us: int = 4000):
        if isinstance(period_us, bool) or not isinstance(period_us, int) or not 500 <= period_us <= 100_000:
            raise ValueError(f"period_us must be an integer within 500..100000, got {period_us!r}")
        self.period_us = period_us
        self.t0_us: int | None = None
        self.last_k = -1
        self.crowded = 0

    def stamps(self, rx_us: int, n: int = 1) -> list[tuple[int, int] | None]:
        P = self.period_us
        if self.t0_us is None:
            self.t0_us = int(rx_us) - (n - 1) * P
        K = (int(rx_us) - self.t0_us) // P  # the latest slot begun by the receive time
        out: list[tuple[int, int] | None] = []
        for j in range(n):
            k = max(K - (n - 1 - j), self.last_k + 1)
            capture = self.t0_us + k * P
            if capture > rx_us + P:
                self.crowded += 1
                out.append(None)
                continue
            self.last_k = k
            out.append((k + 1, capture))
        return out


# ------------------------------------------------------------------------------ MAVLink
def wanted_messages(data: bytes, decoder: mavlink.MAVLink, wanted=_WANTED) -> list:
    """The valid messages of ids in ``wanted`` in one datagram (PX4 packs several per datagram).

    Framing starts at the datagram's first byte; a frame of another id is skipped by its
    header's length without decoding (the link also carries HIL_ACTUATOR_CONTROLS at 200 Hz);
    a wanted one is decoded with its CRC checked, and on failure the scan moves on by a byte."""
    out = []
    n, i = len(data), 0
    while i < n:
        b = data[i]
        if b == _V2_MARKER and i + 10 <= n:
            size = _V2_OVERHEAD + data[i + 1] + (_SIG_LEN if data[i + 2] & 0x01 else 0)
            msgid = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
        elif b == _V1_MARKER and i + 6 <= n:
            size = _V1_OVERHEAD + data[i + 1]
            msgid = data[i + 5]
        else:
            i += 1
            continue
        if i + size > n:
            i += 1
            continue
        if msgid not in wanted:
            i += size
            continue
        try:
            msg = decoder.decode(bytearray(data[i:i + size]))
        except mavlink.MAVError:
            msg = None
        if msg is not None and msg.get_msgId() == msgid:
            out.append(msg)
            i += size
        else:
            i += 1
    return out


def set_message_interval_command(rate_hz: float, decoder: mavlink.MAVLink,
                                 message_id: int = HIL_STATE_QUATERNION_ID) -> bytes:
    """COMMAND_LONG MAV_CMD_SET_MESSAGE_INTERVAL for ``message_id`` at ``rate_hz``, to every
    system/component (PX4 accepts target 0/0), packed."""
    interval_us = 1e6 / float(rate_hz)
    msg = mavlink.MAVLink_command_long_message(0, 0, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                               float(message_id), interval_us, 0, 0, 0, 0, 0)
    return msg.pack(decoder)


_ACK_NAMES = {v: k.removeprefix("MAV_RESULT_") for k, v in vars(mavlink).items()
              if k.startswith("MAV_RESULT_") and isinstance(v, int) and k != "MAV_RESULT_ENUM_END"}


# ------------------------------------------------------------------------------ the publisher
@dataclass
class TruthStats:
    """Counters since start; ``window_*`` since the last status."""

    datagrams: int = 0
    messages: int = 0
    published: int = 0
    invalid: int = 0
    crowded: int = 0              # samples with no free slot within a period of their receive time
    publish_errors: int = 0
    requests_sent: int = 0
    ack: str = ""                 # PX4's answer to the rate request (ACCEPTED, ...), "" before one
    window_frames: int = 0
    window_max_gap_ns: int = 0
    last_error: str = ""
    rates: list[float] = field(default_factory=list)  # each status window's rate [Hz]


class SihTruthPublisher:
    """Listens for PX4 SIH's HIL_STATE_QUATERNION on ``listen_port`` and hands a
    :class:`MocapFrame` per message to ``sink`` (a zenoh put of the encoded frame in the
    process; anything in tests). Asks PX4 (``px4_host:px4_port``) for ``rate_hz``.

    :meth:`run` blocks until :meth:`stop`; ``on_status(line, streaming)`` gets each status."""

    def __init__(self, listen_port: int, sink: Callable[[MocapFrame], None], *, px4_port: int | None = None,
                 px4_host: str = "127.0.0.1", bind_host: str = "127.0.0.1", rate_hz: float = DEFAULT_RATE_HZ,
                 origin: GeoOrigin | None = None, period_us: int = DEFAULT_PERIOD_US, status_period_s: float = 1.0,
                 on_status: Callable[[str, bool], None] | None = None):
        if not (math.isfinite(rate_hz) and 1.0 <= rate_hz <= 1000.0):
            raise ValueError(f"rate_hz must be within 1..1000, got {rate_hz!r}")
        if not (math.isfinite(status_period_s) and status_period_s > 0.0):
            raise ValueError(f"status_period_s must be > 0, got {status_period_s!r}")
        self.listen_port = int(listen_port)
        self.px4_addr = (px4_host, int(px4_port) if px4_port is not None
                         else self.listen_port - SIH_LISTEN_PORT_BASE + SIH_PX4_PORT_BASE)
        self.rate_hz = float(rate_hz)
        self.status_period_s = float(status_period_s)
        self.converter = TruthConverter(origin)
        self.grid = CaptureGrid(period_us)
        self.stats = TruthStats()
        self._sink = sink
        self._on_status = on_status
        self._decoder = mavlink.MAVLink(None, srcSystem=SOURCE_SYSTEM, srcComponent=SOURCE_COMPONENT)
        self._stop = threading.Event()
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind((bind_host, self.listen_port))  # OSError (in use) at construction: the caller says so
        # non-blocking, waited on with select: a timeout socket would make recv(MSG_DONTWAIT) wait for
        # the next datagram (CPython retries EAGAIN until the timeout), turning the drain into bursts
        self._sock.setblocking(False)
        self.streaming = False

    def stop(self) -> None:
        self._stop.set()

    def close(self) -> None:
        self._sock.close()

    def _request_rate(self) -> None:
        try:
            self._sock.sendto(set_message_interval_command(self.rate_hz, self._decoder), self.px4_addr)
            self.stats.requests_sent += 1
        except OSError as e:  # PX4 not up yet (ECONNREFUSED from an earlier send): try again later
            self.stats.last_error = f"rate request: {e}"

    def _drain(self, first: bytes) -> list[bytes]:
        """``first`` and every datagram already waiting behind it (a burst is stamped at once)."""
        out = [first]
        while len(out) < 64:
            try:
                out.append(self._sock.recv(65535))
            except OSError:  # BlockingIOError: nothing more waiting (or an error the next wait reports)
                break
        return out

    def _handle(self, datagrams: list[bytes], rx_mono_ns: int, rx_ns: int, last_rx: list) -> None:
        s = self.stats
        bodies = []
        for data in datagrams:
            s.datagrams += 1
            for msg in wanted_messages(data, self._decoder):
                s.messages += 1
                if msg.get_msgId() == mavlink.MAVLINK_MSG_ID_COMMAND_ACK:
                    if msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
                        s.ack = _ACK_NAMES.get(msg.result, str(msg.result))
                    continue
                b = self.converter.body_of(msg)
                if b is None:
                    s.invalid = self.converter.invalid
                else:
                    bodies.append(b)
        if not bodies:
            return
        for b, st in zip(bodies, self.grid.stamps(rx_mono_ns // 1000, len(bodies)), strict=True):
            if st is None:
                s.crowded = self.grid.crowded
                continue
            frame = MocapFrame(frame_number=st[0], capture_time_us=st[1], bridge_rx_time_ns=rx_ns, bodies=(b,))
            try:
                self._sink(frame)
            except Exception as e:  # noqa: BLE001 - a failed put must not stop the stream
                s.publish_errors += 1
                s.last_error = f"publish failed: {e}"
                continue
            s.published += 1
            s.window_frames += 1
        if last_rx[0]:
            s.window_max_gap_ns = max(s.window_max_gap_ns, rx_mono_ns - last_rx[0])
        last_rx[0] = rx_mono_ns

    def status_line(self, rate: float) -> str:
        s, o = self.stats, self.converter.origin
        state = "streaming" if self.streaming else "waiting"
        origin = f"origin {o.lat_deg:.7f},{o.lon_deg:.7f},{o.alt_m:.3f}" if o else "origin: first sample"
        ack = s.ack or ("no answer yet" if s.requests_sent else "not sent")
        line = (f"[sih-truth] {state} {rate:.1f} Hz (frames {s.published}, last {self.grid.last_k + 1}, invalid "
                f"{s.invalid}, crowded {s.crowded}, max gap "
                f"{s.window_max_gap_ns / 1e6:.1f} ms); rate request {self.rate_hz:g} Hz: {ack} "
                f"({s.requests_sent} sent); {origin}")
        if self.converter.refloored:
            line += (f"; the vehicle rests {-self.converter.sunk_m:.3f} m below SIH's ground (sunk through it): "
                     "published on the floor")
        if s.last_error:
            line += f"; last error: {s.last_error}"
        return line

    def run(self) -> None:
        """Receive, convert and publish until :meth:`stop`; status each ``status_period_s``."""
        period_ns = int(self.status_period_s * 1e9)
        t_status = time.monotonic_ns() + period_ns
        last_rx = [0]
        self._request_rate()
        while not self._stop.is_set():
            data = None
            try:
                ready, _, _ = select.select([self._sock], [], [], 0.1)
                if ready:
                    data = self._sock.recv(65535)
            except BlockingIOError:
                pass
            except OSError as e:  # e.g. ECONNREFUSED reported for an earlier send: keep listening
                self.stats.last_error = f"receive: {e}"
            if data:
                batch = self._drain(data)
                now = time.monotonic_ns()
                self._handle(batch, now, time.time_ns(), last_rx)
            else:
                now = time.monotonic_ns()
            if now >= t_status:
                dt = (now - t_status + period_ns) / 1e9
                t_status = now + period_ns
                s = self.stats
                rate = s.window_frames / dt if dt > 0 else 0.0
                s.rates.append(rate)
                self.streaming = rate >= MIN_RATE_HZ
                if s.ack != "ACCEPTED" or rate < min(MIN_RATE_HZ, 0.8 * self.rate_hz):
                    self._request_rate()
                line = self.status_line(rate)
                s.window_frames = 0
                s.window_max_gap_ns = 0
                if self._on_status is not None:
                    self._on_status(line, self.streaming)


# ------------------------------------------------------------------------------ process
def zenoh_sink(session, prefix: str) -> tuple[Callable[[MocapFrame], None], object]:
    """(sink, publisher): the bridge's frame publisher on ``prefix`` and a sink that puts the
    bridge's encoding of each frame on it."""
    from slung_wire import codec
    from mocap_bridge.publisher import declare_frame_publisher

    pub = declare_frame_publisher(session, prefix)
    encode = codec.encode_frame

    def sink(frame: MocapFrame) -> None:
        pub.put(encode(frame))

    return sink, pub


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m sim.bench.sih_truth",
                                description="PX4 SIH's ground truth (HIL_STATE_QUATERNION) -> mocap frames on zenoh, "
                                            "in the bridge's format (the vehicle body only)")
    p.add_argument("--listen-port", type=int, required=True, metavar="PORT",
                   help=f"UDP port PX4's SIH link sends to ({SIH_LISTEN_PORT_BASE} + PX4 instance)")
    p.add_argument("--px4-port", type=int, default=None, metavar="PORT",
                   help=f"PX4's own port of that link, where the rate request goes (default: {SIH_PX4_PORT_BASE} + "
                        "the same instance, i.e. listen port + 40)")
    p.add_argument("--bind", default="127.0.0.1", metavar="HOST", help="address to listen on (default %(default)s)")
    p.add_argument("--px4-host", default="127.0.0.1", metavar="HOST", help="PX4's address (default %(default)s)")
    p.add_argument("--rate", type=float, default=DEFAULT_RATE_HZ, metavar="HZ",
                   help="HIL_STATE_QUATERNION rate asked of PX4 (default %(default)g: every SIH step; 200 gives 124 Hz)")
    p.add_argument("--period-us", type=int, default=DEFAULT_PERIOD_US, metavar="US",
                   help="capture grid period [us] (default %(default)s: SIH's step, 1e6 / min(IMU_GYRO_RATEMAX, "
                        "IMU_INTEG_RATE))")
    p.add_argument("--origin", default=None, metavar="LAT,LON,ALT",
                   help="world origin (deg, deg, m AMSL; default: the first sample, the vehicle on the ground)")
    p.add_argument("--prefix", default=None, help="zenoh key prefix (default slung)")
    p.add_argument("--zenoh-listen", action="append", default=[], metavar="ENDPOINT",
                   help="zenoh endpoint to listen on, as the bridge does (repeatable; default tcp/127.0.0.1:7447 "
                        "unless --zenoh-connect or --zenoh-config)")
    p.add_argument("--zenoh-connect", action="append", default=[], metavar="ENDPOINT",
                   help="zenoh endpoint to connect to (repeatable)")
    p.add_argument("--zenoh-config", default=None, metavar="FILE", help="zenoh JSON5 configuration file")
    p.add_argument("--status-period", type=float, default=1.0, metavar="S", help="status line period [s] (default 1)")
    return p


def main(argv: list[str] | None = None) -> int:
    from slung_wire import keys
    from mocap_bridge.zenoh_config import DEFAULT_ENDPOINT, ZenohOpenError, ZenohSettings, open_session

    args = build_parser().parse_args(argv)
    prog = "sih-truth"
    try:
        origin = GeoOrigin.parse(args.origin) if args.origin else None
        prefix = keys.validate_prefix(args.prefix or keys.DEFAULT_PREFIX)
        listen = tuple(args.zenoh_listen)
        if not listen and not args.zenoh_connect and not args.zenoh_config:
            listen = (DEFAULT_ENDPOINT,)
        settings = ZenohSettings(listen=listen, connect=tuple(args.zenoh_connect), config_file=args.zenoh_config)
        for name, port in (("--listen-port", args.listen_port), ("--px4-port", args.px4_port)):
            if port is not None and not 1 <= port <= 65535:
                raise ValueError(f"{name} {port}: must be within 1..65535")
    except ValueError as e:
        print(f"{prog}: {e}", file=sys.stderr)
        return 2
    try:
        session = open_session(settings)
    except ZenohOpenError as e:
        print(f"{prog}: {e}", file=sys.stderr)
        return 1

    def on_status(line: str, streaming: bool) -> None:
        print(line, flush=True)

    try:
        sink, pub = zenoh_sink(session, prefix)
        try:
            pubr = SihTruthPublisher(args.listen_port, sink, px4_port=args.px4_port, px4_host=args.px4_host,
                                     bind_host=args.bind, rate_hz=args.rate, origin=origin, period_us=args.period_us,
                                     status_period_s=args.status_period, on_status=on_status)
        except OSError as e:
            print(f"{prog}: cannot listen on UDP {args.bind}:{args.listen_port}: {e}", file=sys.stderr)
            return 1
        except ValueError as e:
            print(f"{prog}: {e}", file=sys.stderr)
            return 2

        def on_signal(signum, frame):
            pubr.stop()

        signal.signal(signal.SIGTERM, on_signal)
        signal.signal(signal.SIGINT, on_signal)
        print(f"[sih-truth] listening on UDP {args.bind}:{pubr.listen_port} for PX4 {pubr.px4_addr[0]}:"
              f"{pubr.px4_addr[1]}; frames on {keys.frame_key(prefix)} ({settings.describe()})", flush=True)
        try:
            pubr.run()
        finally:
            pubr.close()
            s = pubr.stats
            print(f"[sih-truth] stopped: {s.published} frames published in {pubr.grid.last_k + 1} capture slots, "
                  f"{s.invalid} invalid samples, {s.crowded} crowded out, {s.publish_errors} publish errors", flush=True)
        try:
            pub.undeclare()
        except Exception:  # noqa: BLE001 - gone with the session
            pass
    finally:
        session.close()
    return 0


if __name__ == "__main__":  # pragma: no cover - the process entry
    sys.exit(main())
