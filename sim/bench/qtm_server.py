"""A Qualisys Track Manager (QTM) real-time protocol server for the bench (asyncio TCP).

It speaks enough of the QTM RT protocol (little-endian port, protocol 1.8 .. 1.25) that the
unmodified ``qtm-rt`` client and :mod:`mocap_bridge` work against it exactly as against a
real QTM:

* on connect: Command packet ``"QTM RT Interface connected"``;
* ``version X`` -> ``"Version set to X"`` (Error ``"Version NOT supported"`` outside 1.8-1.25),
  ``version`` -> ``"Version is X"``; ``qtmversion``; ``byteorder``;
* the measurement state of a QTM with its live preview running (a "connection" in QTM's
  words): ``getstate`` answers the Event of the state, EventConnected in live preview
  before a measurement is started, EventCaptureStarted while capturing, EventCaptureStopped
  after ``stop``, EventConnectionClosed after ``close``; every change is also sent to every
  client as an Event. ``new`` ("Creating new connection" / "Already connected"), ``start``
  ("Starting measurement"), ``stop`` ("Stopping measurement"), ``close`` ("Closing
  connection" / "Closing file" / "No connection to close") need control; ``new`` and
  ``start`` restart the frame numbers (at 1) and the capture clock (at 0 us) from the next
  frame; no frames stream while the connection is closed or the measurement stopped;
* ``takecontrol [PASSWORD]`` -> "You are now master", checked against the configured
  password (none configured: any is accepted, as QTM without a password); one master at a
  time; ``releasecontrol``;
* ``getparameters general|3d|6d|all ...`` -> one XML packet
  ``<QTM_Parameters_Ver_X><General>..<The_3D>..<The_6D>..`` (bodies and labels indexed by
  order, which is the order of the data in every frame); each 6D body with its marker
  points, and the Euler angle definition (:data:`EULER_AXES`);
* ``streamframes allframes|frequency:N|frequencydivisor:N COMPONENTS`` with components
  ``6d 6dres 6deuler 6deulerres 3d 3dres 3dnolabels 3dnolabelsres``; no text reply, Data
  packets start (or NoMoreData while no frame has been submitted for :data:`IDLE_AFTER_S`,
  as QTM does when not measuring). 6DEuler angles [deg] follow QTM's default definition,
  rotations about X, then the rotated Y, then the rotated Z (``R = Rx(a1) Ry(a2) Rz(a3)``);
  3DNoLabels carries the labelled markers that are seen, each with its id (index + 1), as
  the unidentified markers of a QTM without the labels would be;
  ``frequency:N`` keeps frames whose number is a multiple of ``round(capture_rate / N)``;
  ``streamframes stop`` (no reply); ``getcurrentframe COMPONENTS``;
* anything else -> an Error packet naming what was not understood (the connection stays);
  a packet whose header is impossible (size < 8 or > 1 MiB) closes the connection;
* many clients at once; a client whose socket buffer backs up beyond
  :data:`MAX_CLIENT_BUFFER` bytes loses frames (counted) instead of stalling the others.

Frames come from any thread through :meth:`QtmServer.submit_frame`: project-world positions
[m] and quaternions (w, x, y, z) per body, converted to QTM millimetres and column-major
rotation matrices by :mod:`mocap_bridge.qtm_frames` (the one place of that conversion).
NaN marks a lost body or marker (QTM sends NaN for every float of it).
"""

from __future__ import annotations

import asyncio
import logging
import math
import struct
import threading
import time
from dataclasses import dataclass, field
from typing import Callable, Sequence
from xml.sax.saxutils import escape

import numpy as np

from app.core.validation import check_number
from mocap_bridge.qtm_frames import world_m_to_qtm_position_mm, world_pose_to_qtm

LOG = logging.getLogger("sim.bench.qtm_server")

#: QTM's default little-endian RT port.
DEFAULT_PORT = 22223
#: Newest protocol version served (and the one reported by default).
PROTOCOL_VERSION = "1.25"
_MIN_MINOR, _MAX_MINOR = 8, 25
#: Bytes queued in a client's socket before its frames are dropped.
MAX_CLIENT_BUFFER = 256 * 1024
#: Largest packet accepted from a client [bytes].
MAX_PACKET = 1 << 20
#: Without a submitted frame for this long [s], a new stream starts with NoMoreData.
IDLE_AFTER_S = 1.0

# Packet types (QTM RT protocol).
PT_ERROR, PT_COMMAND, PT_XML, PT_DATA, PT_NO_MORE_DATA, PT_EVENT = 0, 1, 2, 3, 4, 6
# Component types.
CT_3D, CT_3D_NO_LABELS, CT_6D, CT_6D_EULER, CT_3D_RES, CT_3D_NO_LABELS_RES, CT_6D_RES, CT_6D_EULER_RES = 1, 2, 5, 6, 9, 10, 11, 12
_COMPONENT_TYPES = {"3d": CT_3D, "3dres": CT_3D_RES, "3dnolabels": CT_3D_NO_LABELS, "3dnolabelsres": CT_3D_NO_LABELS_RES,
                    "6d": CT_6D, "6dres": CT_6D_RES, "6deuler": CT_6D_EULER, "6deulerres": CT_6D_EULER_RES}
_EVENT_CONNECTED, _EVENT_CONNECTION_CLOSED, _EVENT_CAPTURE_STARTED, _EVENT_CAPTURE_STOPPED = 1, 2, 3, 4
#: Measurement states (see the module docstring) and the Event each reports.
ST_PREVIEW, ST_CAPTURING, ST_STOPPED, ST_CLOSED = "preview", "capturing", "stopped", "closed"
_STATE_EVENT = {ST_PREVIEW: _EVENT_CONNECTED, ST_CAPTURING: _EVENT_CAPTURE_STARTED, ST_STOPPED: _EVENT_CAPTURE_STOPPED,
                ST_CLOSED: _EVENT_CONNECTION_CLOSED}
#: QTM's default Euler definition: rotations about X, rotated Y, rotated Z (degrees).
EULER_AXES = ("X", "Y", "Z")
#: Delay [s] between a state command's reply and its Event (QTM needs a moment to switch; a
#: client awaiting the Event after the reply must not miss it).
EVENT_DELAY_S = 0.05
#: Marker layout of a body when none is given: a quad-X arm cross plus one top marker [mm],
#: in the body frame (x forward, y left, z up).
DEFAULT_BODY_POINTS_MM = ((120.0, 0.0, 20.0), (0.0, 150.0, 20.0), (-120.0, 0.0, 20.0), (0.0, -100.0, 20.0), (30.0, 30.0, 70.0))

_HDR = struct.Struct("<II")
_DATA_HDR = struct.Struct("<qII")
_COMP_INFO = struct.Struct("<Ihh")
_BODY6 = struct.Struct("<3f9f")
_BODY6R = struct.Struct("<3f9ff")
_MARK3 = struct.Struct("<3f")
_MARK3R = struct.Struct("<4f")
_MARK3NL = struct.Struct("<3fI")
_MARK3NLR = struct.Struct("<3fIf")
_BODY6E = struct.Struct("<3f3f")
_BODY6ER = struct.Struct("<3f3ff")


def _packet(ptype: int, body: bytes) -> bytes:
    return _HDR.pack(_HDR.size + len(body), ptype) + body


def _text_packet(ptype: int, text: str) -> bytes:
    return _packet(ptype, text.encode() + b"\0")


@dataclass(frozen=True)
class _PackedFrame:
    """One frame, each component already packed (component header included)."""

    frame_number: int
    capture_time_us: int
    components: dict[str, bytes]

    def data_packet(self, names: tuple[str, ...]) -> bytes:
        comps = [self.components[n] for n in names]
        body = _DATA_HDR.pack(self.capture_time_us, self.frame_number, len(comps)) + b"".join(comps)
        return _packet(PT_DATA, body)

    def renumbered(self, frame_number: int, capture_time_us: int) -> "_PackedFrame":
        return _PackedFrame(frame_number, capture_time_us, self.components)


@dataclass
class ServerStats:
    """Counters of a running server (read from any thread; values are plain ints)."""

    frames_submitted: int = 0
    frames_sent: int = 0  # frame x client deliveries
    frames_dropped_slow_client: int = 0
    clients_connected: int = 0
    clients_total: int = 0
    errors_sent: int = 0


@dataclass(eq=False)  # identity hash: clients live in a set
class _Client:
    transport: asyncio.Transport
    peer: str
    streaming: bool = False
    components: tuple[str, ...] = ()
    divisor: int = 1
    buf: bytearray = field(default_factory=bytearray)
    version: str = PROTOCOL_VERSION


class _ClientProtocol(asyncio.Protocol):
    def __init__(self, server: "QtmServer"):
        self._server = server
        self._client: _Client | None = None

    def connection_made(self, transport):
        peer = transport.get_extra_info("peername")
        self._client = _Client(transport=transport, peer=str(peer))
        self._server._clients.add(self._client)
        self._server.stats.clients_connected += 1
        self._server.stats.clients_total += 1
        LOG.info("client %s connected", peer)
        transport.write(_text_packet(PT_COMMAND, "QTM RT Interface connected"))

    def connection_lost(self, exc):
        if self._client is not None:
            if self._server._master is self._client:
                self._server._master = None
            self._server._clients.discard(self._client)
            self._server.stats.clients_connected -= 1
            LOG.info("client %s disconnected", self._client.peer)
            self._client = None

    def data_received(self, data):
        c = self._client
        if c is None:
            return
        c.buf += data
        while len(c.buf) >= _HDR.size:
            size, ptype = _HDR.unpack_from(c.buf, 0)
            if size < _HDR.size or size > MAX_PACKET:
                self._server._send_error(c, f"Malformed packet header (size {size})")
                c.transport.close()
                c.buf.clear()
                return
            if len(c.buf) < size:
                break
            body = bytes(c.buf[_HDR.size:size])
            del c.buf[:size]
            if ptype == PT_COMMAND:
                text = body.split(b"\0", 1)[0].decode("utf-8", "replace").strip()
                self._server._on_command(c, text)
            else:
                self._server._send_error(c, f"Packet type {ptype} not supported by this server")


class QtmServer:
    """QTM RT protocol server serving rigid bodies (6D) and labelled markers (3D).

    Parameters
    ----------
    bodies : sequence of str
        QTM rigid-body names, in QTM's order (the order of bodies in every frame).
    markers : sequence of str
        Labelled 3D marker names, in order (may be empty).
    host : str
        Address to bind (default loopback).
    port : int
        TCP port; 0 picks a free one (read :attr:`port` after start).
    capture_rate_hz : float
        The simulated camera frequency [Hz], reported in ``<General><Frequency>`` and used for
        ``frequency:N`` decimation.
    on_sent : callable(frame_number) or None
        Called on the server's loop right after a frame was written to the clients that get
        it (used by the latency benchmark to stamp send times).
    password : str or None
        The password ``takecontrol`` must give (None: QTM without a password, any accepted).
    body_points_mm : dict name -> sequence of (x, y, z) or None
        Marker points of each 6D body in its own frame [mm], reported in the 6D parameters
        (default :data:`DEFAULT_BODY_POINTS_MM`).
    """

    def __init__(self, bodies: Sequence[str], markers: Sequence[str] = (), *, host: str = "127.0.0.1",
                 port: int = DEFAULT_PORT, capture_rate_hz: float = 300.0,
                 on_sent: Callable[[int], None] | None = None, password: str | None = None,
                 body_points_mm: dict | None = None):
        bodies, markers = tuple(bodies), tuple(markers)
        for what, names in (("bodies", bodies), ("markers", markers)):
            for n in names:
                if not isinstance(n, str) or not n.strip() or "\0" in n:
                    raise ValueError(f"{what}: names must be non-empty strings, got {n!r}")
            if len(set(names)) != len(names):
                raise ValueError(f"{what}: duplicate names in {names}")
        if not bodies and not markers:
            raise ValueError("bodies: serve at least one body or marker")
        if not (isinstance(port, int) and 0 <= port <= 65535):
            raise ValueError(f"port: must be 0..65535, got {port!r}")
        check_number("capture_rate_hz", capture_rate_hz, lo=0.0)
        if password is not None and (not isinstance(password, str) or any(c.isspace() for c in password) or "\0" in password):
            raise ValueError(f"password: must be a string without spaces, got {password!r}")
        points = {}
        for name in bodies:
            pts = np.asarray((body_points_mm or {}).get(name, DEFAULT_BODY_POINTS_MM), dtype=float)
            if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 3 or not np.all(np.isfinite(pts)):
                raise ValueError(f"body_points_mm[{name!r}]: expected at least 3 finite (x, y, z) points")
            points[name] = pts
        unknown = set(body_points_mm or {}) - set(bodies)
        if unknown:
            raise ValueError(f"body_points_mm: no body named {sorted(unknown)[0]!r}")
        self.password = password
        self.body_points_mm = points
        self.state = ST_PREVIEW
        self._master: _Client | None = None
        self._epoch: tuple[int, int] | None = None  # (frame number, capture time) of frame 1
        self._restart_pending = False
        self.bodies = bodies
        self.markers = markers
        self.host = host
        self._requested_port = port
        self.capture_rate_hz = float(capture_rate_hz)
        self.on_sent = on_sent
        self.stats = ServerStats()
        self._clients: set[_Client] = set()
        self._server: asyncio.base_events.Server | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._latest: _PackedFrame | None = None
        self._latest_mono = -math.inf
        self._port: int | None = None

    # ------------------------------------------------------------------ lifecycle
    @property
    def port(self) -> int:
        """The bound TCP port (valid after start)."""
        if self._port is None:
            raise RuntimeError("port: the server is not started")
        return self._port

    @property
    def running(self) -> bool:
        return self._server is not None

    @property
    def streaming_clients(self) -> int:
        """Number of clients currently streaming frames."""
        return sum(1 for c in list(self._clients) if c.streaming)

    async def start(self) -> "QtmServer":
        """Bind and accept clients on the running event loop."""
        if self._server is not None:
            raise RuntimeError("QtmServer already started")
        self._loop = asyncio.get_running_loop()
        try:
            self._server = await self._loop.create_server(lambda: _ClientProtocol(self), self.host,
                                                          self._requested_port, reuse_address=True)
        except OSError as e:
            raise OSError(e.errno, f"QTM RT server cannot listen on tcp {self.host}:{self._requested_port}: "
                                   f"{e.strerror} (another slung sim or QTM running? choose --qtm-port)") from e
        self._port = self._server.sockets[0].getsockname()[1]
        LOG.info("QTM RT server on %s:%d serving bodies %s markers %s", self.host, self._port,
                 self.bodies, self.markers)
        return self

    async def stop(self) -> None:
        """Stop accepting, drop every client (as a QTM shutting down would). Idempotent."""
        srv, self._server = self._server, None
        if srv is None:
            return
        srv.close()
        for c in list(self._clients):
            c.transport.abort()
        self._clients.clear()
        await srv.wait_closed()
        self._loop = None

    async def __aenter__(self):
        return await self.start()

    async def __aexit__(self, *exc):
        await self.stop()

    def start_in_thread(self) -> "QtmServer":
        """Run the server on its own event loop in a daemon thread (for non-asyncio callers)."""
        if self._thread is not None:
            raise RuntimeError("QtmServer already running in a thread")
        ready = threading.Event()
        failure: list[BaseException] = []
        loop = asyncio.new_event_loop()

        def main():
            asyncio.set_event_loop(loop)
            try:
                loop.run_until_complete(self.start())
            except BaseException as e:  # noqa: BLE001 - handed to the caller below
                failure.append(e)
                ready.set()
                loop.close()
                return
            ready.set()
            try:
                loop.run_forever()
            finally:
                loop.run_until_complete(self.stop())
                loop.close()

        self._thread = threading.Thread(target=main, name="qtm-server", daemon=True)
        self._thread.start()
        ready.wait()
        if failure:
            self._thread = None
            raise failure[0]
        self._thread_loop = loop
        return self

    def stop_thread(self, timeout_s: float = 5.0) -> None:
        """Stop a server started with :meth:`start_in_thread` (idempotent)."""
        th, self._thread = self._thread, None
        if th is None:
            return
        self._thread_loop.call_soon_threadsafe(self._thread_loop.stop)
        th.join(timeout_s)

    def __enter__(self):
        return self.start_in_thread()

    def __exit__(self, *exc):
        self.stop_thread()

    # ------------------------------------------------------------------ frames
    def submit_frame(self, *, frame_number: int, capture_time_us: int, body_pos_world_m=None,
                     body_quat_wxyz=None, body_residual_mm=None, marker_pos_world_m=None,
                     marker_residual_mm=None) -> None:
        """Queue the next frame for every streaming client. Thread-safe, never blocks.

        Parameters
        ----------
        frame_number : int
            QTM frame counter (uint32).
        capture_time_us : int
            Capture timestamp [us] on the simulated QTM clock.
        body_pos_world_m : array (n_bodies, 3)
            Positions, project world z up [m]; a row with NaN = body lost.
        body_quat_wxyz : array (n_bodies, 4)
            Orientations body FLU -> world, (w, x, y, z); NaN = lost.
        body_residual_mm : array (n_bodies,) or None
            Fit residuals [mm] (NaN for lost bodies automatically; default 0 for tracked).
        marker_pos_world_m : array (n_markers, 3) or None
            Labelled marker positions [m]; NaN = occluded.
        marker_residual_mm : array (n_markers,) or None
        """
        packed = self.pack_frame(frame_number=frame_number, capture_time_us=capture_time_us,
                                 body_pos_world_m=body_pos_world_m, body_quat_wxyz=body_quat_wxyz,
                                 body_residual_mm=body_residual_mm, marker_pos_world_m=marker_pos_world_m,
                                 marker_residual_mm=marker_residual_mm)
        self._submit_packed(packed)

    def pack_frame(self, *, frame_number, capture_time_us, body_pos_world_m=None, body_quat_wxyz=None,
                   body_residual_mm=None, marker_pos_world_m=None, marker_residual_mm=None) -> _PackedFrame:
        """Validate and pack one frame (no I/O); :meth:`submit_frame` = this + broadcast."""
        nb, nm = len(self.bodies), len(self.markers)
        if not (isinstance(frame_number, (int, np.integer)) and 0 <= frame_number < 2**32):
            raise ValueError(f"frame_number: must be an int in 0..2^32-1, got {frame_number!r}")
        if not (isinstance(capture_time_us, (int, np.integer)) and -(2**63) <= capture_time_us < 2**63):
            raise ValueError(f"capture_time_us: must be an int64, got {capture_time_us!r}")
        pos = _rows(body_pos_world_m, nb, 3, "body_pos_world_m")
        quat = _rows(body_quat_wxyz, nb, 4, "body_quat_wxyz")
        res = _vec(body_residual_mm, nb, "body_residual_mm", 0.0)
        mpos = _rows(marker_pos_world_m, nm, 3, "marker_pos_world_m")
        mres = _vec(marker_residual_mm, nm, "marker_residual_mm", 0.0)

        b6, b6r = [], []
        for i in range(nb):
            xyz, rot = world_pose_to_qtm(pos[i], quat[i])
            r = float(res[i]) if math.isfinite(xyz[0]) else math.nan
            b6.append(_BODY6.pack(*xyz, *rot))
            b6r.append(_BODY6R.pack(*xyz, *rot, r))
        b6e, b6er = [], []
        for i in range(nb):
            xyz, rot = world_pose_to_qtm(pos[i], quat[i])
            r = float(res[i]) if math.isfinite(xyz[0]) else math.nan
            ang = euler_xyz_deg(np.asarray(rot, dtype=float).reshape(3, 3, order="F"))
            b6e.append(_BODY6E.pack(*xyz, *ang))
            b6er.append(_BODY6ER.pack(*xyz, *ang, r))
        m3, m3r, m3nl, m3nlr = [], [], [], []
        for i in range(nm):
            xyz = world_m_to_qtm_position_mm(mpos[i])
            r = float(mres[i]) if math.isfinite(xyz[0]) else math.nan
            m3.append(_MARK3.pack(*xyz))
            m3r.append(_MARK3R.pack(*xyz, r))
            if math.isfinite(xyz[0]):  # QTM sends only the unidentified markers it sees
                m3nl.append(_MARK3NL.pack(*xyz, i + 1))
                m3nlr.append(_MARK3NLR.pack(*xyz, i + 1, r))

        def comp(ctype: int, count: int, items: list[bytes]) -> bytes:
            # A component has the packet header layout: size (header included), type.
            return _packet(ctype, _COMP_INFO.pack(count, 0, 0) + b"".join(items))

        comps = {"6d": comp(CT_6D, nb, b6), "6dres": comp(CT_6D_RES, nb, b6r),
                 "6deuler": comp(CT_6D_EULER, nb, b6e), "6deulerres": comp(CT_6D_EULER_RES, nb, b6er),
                 "3d": comp(CT_3D, nm, m3), "3dres": comp(CT_3D_RES, nm, m3r),
                 "3dnolabels": comp(CT_3D_NO_LABELS, len(m3nl), m3nl),
                 "3dnolabelsres": comp(CT_3D_NO_LABELS_RES, len(m3nlr), m3nlr)}
        return _PackedFrame(int(frame_number), int(capture_time_us), comps)

    def _submit_packed(self, packed: _PackedFrame) -> None:
        loop = self._loop
        if loop is None:
            raise RuntimeError("submit_frame: the server is not started")
        self.stats.frames_submitted += 1
        try:
            running = asyncio.get_running_loop()
        except RuntimeError:
            running = None
        if running is loop:
            self._broadcast(packed)
        else:
            try:
                loop.call_soon_threadsafe(self._broadcast, packed)
            except RuntimeError:  # loop closed between the check and the call: server stopping
                pass

    def inject_raw(self, data: bytes) -> None:
        """Write raw bytes to every streaming client (tests of malformed input). Loop thread only."""
        for c in list(self._clients):
            if c.streaming:
                c.transport.write(data)

    def _broadcast(self, packed: _PackedFrame) -> None:
        self._latest_mono = time.monotonic()
        if self.state in (ST_CLOSED, ST_STOPPED):
            return  # no connection / measurement over: QTM streams nothing
        if self._restart_pending:
            self._epoch = (packed.frame_number, packed.capture_time_us)
            self._restart_pending = False
        if self._epoch is not None:
            f0, t0 = self._epoch
            packed = packed.renumbered((packed.frame_number - f0 + 1) & 0xFFFFFFFF, packed.capture_time_us - t0)
        self._latest = packed
        cache: dict[tuple[str, ...], bytes] = {}
        sent = False
        for c in list(self._clients):
            if not c.streaming or packed.frame_number % c.divisor:
                continue
            if c.transport.is_closing():
                continue
            if c.transport.get_write_buffer_size() > MAX_CLIENT_BUFFER:
                self.stats.frames_dropped_slow_client += 1
                continue
            pkt = cache.get(c.components)
            if pkt is None:
                pkt = cache[c.components] = packed.data_packet(c.components)
            c.transport.write(pkt)
            self.stats.frames_sent += 1
            sent = True
        if sent and self.on_sent is not None:
            self.on_sent(packed.frame_number)

    # ------------------------------------------------------------------ commands
    def _send(self, c: _Client, pkt: bytes) -> None:
        if not c.transport.is_closing():
            c.transport.write(pkt)

    def _send_error(self, c: _Client, text: str) -> None:
        self.stats.errors_sent += 1
        LOG.info("error to %s: %s", c.peer, text)
        self._send(c, _text_packet(PT_ERROR, text))

    def _on_command(self, c: _Client, text: str) -> None:
        words = text.split()
        if not words:
            self._send_error(c, "Parse error: empty command")
            return
        cmd, args = words[0].lower(), words[1:]
        if cmd == "version":
            if not args:
                self._send(c, _text_packet(PT_COMMAND, f"Version is {c.version}"))
            elif _version_ok(args[0]):
                c.version = args[0]
                self._send(c, _text_packet(PT_COMMAND, f"Version set to {args[0]}"))
            else:
                self._send_error(c, "Version NOT supported")
        elif cmd == "qtmversion":
            self._send(c, _text_packet(PT_COMMAND, "QTM Version is 2024.2 (slung bench server)"))
        elif cmd == "byteorder":
            self._send(c, _text_packet(PT_COMMAND, "Byte order is little endian"))
        elif cmd == "getstate":
            self._send(c, _packet(PT_EVENT, bytes([_STATE_EVENT[self.state]])))
        elif cmd == "takecontrol":
            given = args[0] if args else None
            if self._master is not None and self._master is not c:
                self._send_error(c, "Another client is already master")
            elif self.password is not None and given != self.password:
                self._send_error(c, "Wrong or missing password")
            else:
                self._master = c
                self._send(c, _text_packet(PT_COMMAND, "You are now master"))
        elif cmd == "releasecontrol":
            if self._master is c:
                self._master = None
            self._send(c, _text_packet(PT_COMMAND, "You are now a regular client"))
        elif cmd in ("new", "start", "stop", "close"):
            self._measurement_command(c, cmd)
        elif cmd == "getparameters":
            self._get_parameters(c, args)
        elif cmd == "streamframes":
            self._stream_frames(c, args)
        elif cmd == "getcurrentframe":
            comps = self._parse_components(c, args)
            if comps is None:
                return
            if self._latest is None or not self._measuring():
                self._send(c, _packet(PT_NO_MORE_DATA, b""))
            else:
                self._send(c, self._latest.data_packet(comps))
        else:
            self._send_error(c, f"Parse error: command {words[0]!r} not supported by this server")

    def _measurement_command(self, c: _Client, cmd: str) -> None:
        if self._master is not c:
            self._send_error(c, "You must be master to issue this command")
            return
        st = self.state
        if cmd == "new":
            if st == ST_PREVIEW:
                self._send(c, _text_packet(PT_COMMAND, "Already connected"))
                return
            if st != ST_CLOSED:
                self._send_error(c, "Close the measurement first (stop and close)" if st == ST_CAPTURING
                                 else "Close the measurement first (close)")
                return
            self._send(c, _text_packet(PT_COMMAND, "Creating new connection"))
            self._set_state(ST_PREVIEW, restart=True)
        elif cmd == "start":
            if st != ST_PREVIEW:
                self._send_error(c, "Measurement is already running" if st == ST_CAPTURING else "No connection: send new first")
                return
            self._send(c, _text_packet(PT_COMMAND, "Starting measurement"))
            self._set_state(ST_CAPTURING, restart=True)
        elif cmd == "stop":
            if st != ST_CAPTURING:
                self._send_error(c, "No measurement is running")
                return
            self._send(c, _text_packet(PT_COMMAND, "Stopping measurement"))
            self._set_state(ST_STOPPED)
        else:  # close
            if st == ST_CLOSED:
                self._send(c, _text_packet(PT_COMMAND, "No connection to close"))
                return
            self._send(c, _text_packet(PT_COMMAND, "Closing connection" if st == ST_PREVIEW else "Closing file"))
            self._set_state(ST_CLOSED)

    def _set_state(self, state: str, restart: bool = False) -> None:
        """Enter ``state``; frame numbers and clock restart at the next frame if ``restart``;
        the state's Event goes to every client shortly after the command's reply."""
        self.state = state
        if restart:
            self._restart_pending = True
        if state in (ST_CLOSED, ST_STOPPED):
            self._latest = None
        pkt = _packet(PT_EVENT, bytes([_STATE_EVENT[state]]))

        def announce():
            for cl in list(self._clients):
                self._send(cl, pkt)

        self._loop.call_later(EVENT_DELAY_S, announce)

    def _measuring(self) -> bool:
        return self.state in (ST_PREVIEW, ST_CAPTURING) and time.monotonic() - self._latest_mono < IDLE_AFTER_S

    def _parse_components(self, c: _Client, names: list[str]) -> tuple[str, ...] | None:
        if not names:
            self._send_error(c, "Parse error: no components requested")
            return None
        out = []
        for n in names:
            key = n.lower()
            if key not in _COMPONENT_TYPES:
                self._send_error(c, f"Parse error: component {n!r} not served (this server serves 6D 6DRes 6DEuler "
                                    "6DEulerRes 3D 3DRes 3DNoLabels 3DNoLabelsRes)")
                return None
            if key not in out:
                out.append(key)
        return tuple(out)

    def _stream_frames(self, c: _Client, args: list[str]) -> None:
        if not args:
            self._send_error(c, "Parse error: streamframes needs a frame rate and components")
            return
        mode = args[0].lower()
        if mode == "stop":
            c.streaming = False  # QTM sends no reply to "streamframes stop"
            return
        if mode == "allframes":
            divisor = 1
        elif mode.startswith("frequency:") or mode.startswith("frequencydivisor:"):
            kind, _, value = mode.partition(":")
            try:
                n = float(value) if kind == "frequency" else int(value)
            except ValueError:
                n = 0
            if not (math.isfinite(n) and n > 0):
                self._send_error(c, f"Parse error: bad frame rate {args[0]!r}")
                return
            divisor = max(1, round(self.capture_rate_hz / n)) if kind == "frequency" else int(n)
        elif mode.startswith("udp"):
            self._send_error(c, "Parse error: UDP streaming not supported by this server, use TCP")
            return
        else:
            self._send_error(c, f"Parse error: bad frame rate {args[0]!r}")
            return
        comps = self._parse_components(c, args[1:])
        if comps is None:
            return
        c.components, c.divisor, c.streaming = comps, divisor, True
        if not self._measuring():
            # QTM answers a stream request with NoMoreData while no measurement is running.
            self._send(c, _packet(PT_NO_MORE_DATA, b""))

    def _get_parameters(self, c: _Client, args: list[str]) -> None:
        want = [a.lower() for a in args] or ["all"]
        known = {"all", "general", "3d", "6d", "analog", "force", "gazevector", "eyetracker", "image",
                 "skeleton", "skeleton:global", "calibration"}
        bad = [a for a in want if a not in known]
        if bad:
            self._send_error(c, f"Parse error: unknown parameter {bad[0]!r}")
            return
        every = "all" in want
        parts = [f"<QTM_Parameters_Ver_{c.version}>"]
        if every or "general" in want:
            parts.append(f"<General><Frequency>{self.capture_rate_hz:g}</Frequency>"
                         f"<Capture_Time>0</Capture_Time><Start_On_External_Trigger>false</Start_On_External_Trigger>"
                         f"</General>")
        if every or "3d" in want:
            parts.append("<The_3D><AxisUpwards>+Z</AxisUpwards><CalibrationTime>2026-01-01 00:00:00</CalibrationTime>"
                         f"<Labels>{len(self.markers)}</Labels>")
            for i, name in enumerate(self.markers):
                parts.append(f"<Label><Name>{escape(name)}</Name><RGBColor>{(i * 0x3F5F7F) & 0xFFFFFF}</RGBColor>"
                             "<Trajectory_Type>Measured</Trajectory_Type></Label>")
            parts.append("</The_3D>")
        if every or "6d" in want:
            parts.append(f"<The_6D><Bodies>{len(self.bodies)}</Bodies>")
            for name in self.bodies:
                n = escape(name)
                pts = "".join(f'<Point X="{x:.6f}" Y="{y:.6f}" Z="{z:.6f}" Virtual="0" PhysicalId="0" '
                              f'Name="{n} - {k + 1}"/>' for k, (x, y, z) in enumerate(self.body_points_mm[name]))
                parts.append(f"<Body><Name>{n}</Name><Enabled>true</Enabled>"
                             '<Color R="255" G="0" B="0"/><MaximumResidual>10.000000</MaximumResidual>'
                             "<MinimumMarkersInBody>3</MinimumMarkersInBody><BoneLengthTolerance>10.000000</BoneLengthTolerance>"
                             '<Filter Preset="No filter"/>'
                             f"<Points>{pts}</Points>"
                             '<Data_origin X="0.000000" Y="0.000000" Z="0.000000" Relative_body="0">0</Data_origin>'
                             '<Data_orientation R11="1.000000" R12="0.000000" R13="0.000000" R21="0.000000" '
                             'R22="1.000000" R23="0.000000" R31="0.000000" R32="0.000000" R33="1.000000" '
                             'Relative_body="0">0</Data_orientation></Body>')
            a1, a2, a3 = EULER_AXES
            parts.append(f"<Euler><First>{a1}</First><Second>{a2}</Second><Third>{a3}</Third></Euler>")
            parts.append("</The_6D>")
        parts.append(f"</QTM_Parameters_Ver_{c.version}>")
        self._send(c, _text_packet(PT_XML, "".join(parts)))


def euler_xyz_deg(R: np.ndarray) -> tuple[float, float, float]:
    """QTM's default Euler angles [deg] of a rotation matrix: ``R = Rx(a1) Ry(a2) Rz(a3)``
    (X, then the rotated Y, then the rotated Z), ``a2`` in [-90, 90]; NaN in -> NaN out."""
    if not np.all(np.isfinite(R)):
        return (math.nan, math.nan, math.nan)
    s2 = min(1.0, max(-1.0, float(R[0, 2])))
    a2 = math.asin(s2)
    if abs(s2) < 1.0 - 1e-12:
        a1 = math.atan2(-float(R[1, 2]), float(R[2, 2]))
        a3 = math.atan2(-float(R[0, 1]), float(R[0, 0]))
    else:  # gimbal lock: a1 and a3 rotate about the same axis; put it all in a1
        a1 = math.atan2(float(R[2, 1]), float(R[1, 1]))
        a3 = 0.0
    return (math.degrees(a1), math.degrees(a2), math.degrees(a3))


def _version_ok(v: str) -> bool:
    major, dot, minor = v.partition(".")
    return dot == "." and major == "1" and minor.isdigit() and _MIN_MINOR <= int(minor) <= _MAX_MINOR


def _rows(a, n: int, width: int, name: str) -> np.ndarray:
    if a is None:
        if n:
            raise ValueError(f"{name}: required for {n} entries")
        return np.zeros((0, width))
    arr = np.asarray(a, dtype=float)
    if arr.shape != (n, width):
        raise ValueError(f"{name}: expected shape ({n}, {width}), got {arr.shape}")
    return arr


def _vec(a, n: int, name: str, default: float) -> np.ndarray:
    if a is None:
        return np.full(n, default)
    arr = np.asarray(a, dtype=float)
    if arr.shape != (n,):
        raise ValueError(f"{name}: expected shape ({n},), got {arr.shape}")
    return arr


def _demo(argv: list[str] | None = None) -> int:
    """``python -m sim.bench.qtm_server``: serve a demo stream (a body circling, a marker 0.5 m below).

    For bring-up of the bridge without the simulator: the body flies a 1 m circle at 1.5 m
    height at 0.2 Hz, the marker hangs 0.5 m below it and is occluded 0.1 s every 2 s.
    """
    import argparse

    p = argparse.ArgumentParser(prog="python -m sim.bench.qtm_server", description=_demo.__doc__.splitlines()[0])
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=DEFAULT_PORT)
    p.add_argument("--body", default="quad", help="6D body name (default %(default)s)")
    p.add_argument("--marker", default="load", help="labelled 3D marker name (default %(default)s)")
    p.add_argument("--rate", type=float, default=300.0, help="capture rate [Hz]")
    p.add_argument("--password", default=None, help="password takecontrol must give (default: none)")
    a = p.parse_args(argv)
    srv = QtmServer([a.body], [a.marker], host=a.host, port=a.port, capture_rate_hz=a.rate,
                    password=a.password).start_in_thread()
    print(f"QTM RT demo server on {a.host}:{srv.port}: body {a.body!r}, marker {a.marker!r}, {a.rate:g} Hz", flush=True)
    period = 1.0 / a.rate
    t0 = time.monotonic()
    k = 0
    try:
        while True:
            # Deadline schedule on the monotonic clock: no drift from sleep overshoot.
            time.sleep(max(0.0, t0 + k * period - time.monotonic()))
            t = k * period
            th = 2 * math.pi * 0.2 * t
            pos = (math.cos(th), math.sin(th), 1.5)
            yaw = th + math.pi / 2
            marker = (pos[0], pos[1], 1.0) if (t % 2.0) > 0.1 else (math.nan,) * 3
            srv.submit_frame(frame_number=k, capture_time_us=int(t * 1e6), body_pos_world_m=[pos],
                             body_quat_wxyz=[(math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))],
                             body_residual_mm=[0.4], marker_pos_world_m=[marker], marker_residual_mm=[0.3])
            k += 1
    except KeyboardInterrupt:
        return 0
    finally:
        srv.stop_thread()


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(_demo())
