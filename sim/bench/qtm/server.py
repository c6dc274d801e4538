"""The QTM RT protocol server (asyncio TCP), on the caller's event loop or on its own thread.

What it serves (the grammar is :mod:`sim.bench.qtm.commands`, the bytes :mod:`sim.bench.qtm.wire`):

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
  points, and the Euler angle definition (:data:`~sim.bench.qtm.parameters_xml.EULER_AXES`);
  ``<AxisUpwards>`` is the server's :attr:`QtmServer.axis_upwards` (``+Z``, the project's
  world, unless the server is set up as a y-up QTM: :mod:`sim.bench.qtm.axes`);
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
rotation matrices by :mod:`mocap_bridge.qtm_frames` (the one place of that conversion); a
server set up y up first turns them into that QTM's world (:mod:`sim.bench.qtm.axes`).
NaN marks a lost body or marker (QTM sends NaN for every float of it).
"""

from __future__ import annotations

import asyncio
import logging
import math
import selectors
import threading
import time
from dataclasses import dataclass, field
from collections.abc import Callable, Sequence

import numpy as np

from app.core.validation import check_number
from app.plumbing.threadname import name_os_thread
from sim.bench.qtm.commands import (
    MEASUREMENT_COMMANDS, PROTOCOL_VERSION, ST_CAPTURING, ST_CLOSED, ST_PREVIEW, ST_STOPPED, STATE_EVENT,
    CommandRefused, measurement_transition, parse_components, parse_parameter_groups, parse_streamframes, version_ok,
)
from sim.bench.qtm.axes import check_axis, position_to_axes, quat_to_axes
from sim.bench.qtm.parameters_xml import parameters_xml
from sim.bench.qtm.wire import (
    PT_COMMAND, PT_ERROR, PT_NO_MORE_DATA, PT_XML, MalformedPacket, PackedFrame, command_text, event_packet,
    iter_packets, pack_frame, packet, text_packet,
)

LOG = logging.getLogger("sim.bench.qtm.server")

#: QTM's default little-endian RT port.
DEFAULT_PORT = 22223
#: Bytes queued in a client's socket before its frames are dropped.
MAX_CLIENT_BUFFER = 256 * 1024
#: Without a submitted frame for this long [s], a new stream starts with NoMoreData.
IDLE_AFTER_S = 1.0
#: Delay [s] between a state command's reply and its Event (QTM needs a moment to switch; a
#: client awaiting the Event after the reply must not miss it).
EVENT_DELAY_S = 0.05
#: Marker layout of a body when none is given: a quad-X arm cross plus one top marker [mm],
#: in the body frame (x forward, y left, z up).
DEFAULT_BODY_POINTS_MM = ((120.0, 0.0, 20.0), (0.0, 150.0, 20.0), (-120.0, 0.0, 20.0), (0.0, -100.0, 20.0), (30.0, 30.0, 70.0))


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
    def __init__(self, server: QtmServer):
        self._server = server
        self._client: _Client | None = None

    def connection_made(self, transport):
        peer = transport.get_extra_info("peername")
        self._client = _Client(transport=transport, peer=str(peer))
        self._server._clients.add(self._client)
        self._server.stats.clients_connected += 1
        self._server.stats.clients_total += 1
        LOG.info("client %s connected", peer)
        transport.write(text_packet(PT_COMMAND, "QTM RT Interface connected"))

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
        try:
            for ptype, body in iter_packets(c.buf):
                if ptype == PT_COMMAND:
                    self._server._on_command(c, command_text(body))
                else:
                    self._server._send_error(c, f"Packet type {ptype} not supported by this server")
        except MalformedPacket as e:
            self._server._send_error(c, str(e))
            c.transport.close()
            c.buf.clear()


class ServerThread:
    """An asyncio server (``await server.start()`` / ``await server.stop()``) run on its own
    event loop in a daemon thread, for callers without an event loop.

    The loop waits in ``select()`` (microsecond timeouts), not epoll, whose timeouts are
    rounded up to the next millisecond: timers on this loop (the mocap pump's frame times,
    :class:`sim.bench.mocap_pump.MocapPump` with ``loop``) fire on time. A server here has a
    handful of sockets, far below select's descriptor limit. :meth:`start` returns once the
    server listens, or raises what its start raised."""

    def __init__(self, server, name: str):
        self.server = server
        self.name = name
        self.loop: asyncio.AbstractEventLoop | None = None
        self.thread: threading.Thread | None = None

    def start(self) -> ServerThread:
        if self.thread is not None:
            raise RuntimeError(f"{self.name}: already running")
        ready = threading.Event()
        failure: list[BaseException] = []
        loop = asyncio.SelectorEventLoop(selectors.SelectSelector())

        def main():
            name_os_thread()
            asyncio.set_event_loop(loop)
            try:
                loop.run_until_complete(self.server.start())
            except BaseException as e:  # noqa: BLE001 - handed to the caller below
                failure.append(e)
                ready.set()
                loop.close()
                return
            ready.set()
            try:
                loop.run_forever()
            finally:
                loop.run_until_complete(self.server.stop())
                loop.close()

        th = threading.Thread(target=main, name=self.name, daemon=True)
        th.start()
        ready.wait()
        if failure:
            th.join(5.0)
            raise failure[0]
        self.loop, self.thread = loop, th
        return self

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop the loop (the server stops on it) and join the thread (idempotent)."""
        th, self.thread = self.thread, None
        if th is None:
            return
        self.loop.call_soon_threadsafe(self.loop.stop)
        th.join(timeout_s)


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
    axis_upwards : str
        The up axis of the QTM's calibrated world, ``+Z`` (the project's world; default) or
        ``+Y`` (a QTM calibrated y up: :mod:`sim.bench.qtm.axes`); also settable while
        running (:attr:`axis_upwards`).
    """

    def __init__(self, bodies: Sequence[str], markers: Sequence[str] = (), *, host: str = "127.0.0.1",
                 port: int = DEFAULT_PORT, capture_rate_hz: float = 300.0,
                 on_sent: Callable[[int], None] | None = None, password: str | None = None,
                 body_points_mm: dict | None = None, axis_upwards: str = "+Z"):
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
        self._axis_upwards = check_axis(axis_upwards)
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
        self._runner: ServerThread | None = None  # start_in_thread's
        self._latest: PackedFrame | None = None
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
    def axis_upwards(self) -> str:
        """The up axis of this QTM's world (``<AxisUpwards>``), ``+Z`` or ``+Y``."""
        return self._axis_upwards

    @axis_upwards.setter
    def axis_upwards(self, axis: str) -> None:
        # a plain attribute swap, read per frame and per getparameters: any thread may set it;
        # from the next submitted frame on the positions and attitudes are that QTM's
        self._axis_upwards = check_axis(axis)

    @property
    def running(self) -> bool:
        return self._server is not None

    @property
    def streaming_clients(self) -> int:
        """Number of clients currently streaming frames."""
        return sum(1 for c in list(self._clients) if c.streaming)

    async def start(self) -> QtmServer:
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

    def start_in_thread(self) -> QtmServer:
        """Run the server on its own event loop in a daemon thread (for non-asyncio callers):
        :class:`ServerThread` owns that thread and its loop; :attr:`thread_loop` is the loop."""
        if self._runner is not None:
            raise RuntimeError("QtmServer already running in a thread")
        self._runner = ServerThread(self, name="qtm-server").start()
        return self

    @property
    def thread_loop(self) -> asyncio.AbstractEventLoop | None:
        """The event loop of :meth:`start_in_thread` (None when not running in a thread)."""
        return self._runner.loop if self._runner is not None else None

    @property
    def thread(self) -> threading.Thread | None:
        """The thread of :meth:`start_in_thread` (None when not running in a thread)."""
        return self._runner.thread if self._runner is not None else None

    def stop_thread(self, timeout_s: float = 5.0) -> None:
        """Stop a server started with :meth:`start_in_thread` (idempotent)."""
        runner, self._runner = self._runner, None
        if runner is not None:
            runner.stop(timeout_s)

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
        axis = self._axis_upwards
        if axis != "+Z":
            # the same frame in the world of a QTM calibrated with another axis up
            body_pos_world_m = None if body_pos_world_m is None else [position_to_axes(axis, p) for p in body_pos_world_m]
            body_quat_wxyz = None if body_quat_wxyz is None else [quat_to_axes(axis, q) for q in body_quat_wxyz]
            marker_pos_world_m = (None if marker_pos_world_m is None else
                                  [position_to_axes(axis, p) for p in marker_pos_world_m])
        packed = pack_frame(len(self.bodies), len(self.markers), frame_number=frame_number,
                            capture_time_us=capture_time_us, body_pos_world_m=body_pos_world_m,
                            body_quat_wxyz=body_quat_wxyz, body_residual_mm=body_residual_mm,
                            marker_pos_world_m=marker_pos_world_m, marker_residual_mm=marker_residual_mm)
        self._submit_packed(packed)

    def _submit_packed(self, packed: PackedFrame) -> None:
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

    def _broadcast(self, packed: PackedFrame) -> None:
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
        self._send(c, text_packet(PT_ERROR, text))

    def _on_command(self, c: _Client, text: str) -> None:
        try:
            self._command(c, text)
        except CommandRefused as e:
            self._send_error(c, str(e))

    def _command(self, c: _Client, text: str) -> None:
        words = text.split()
        if not words:
            raise CommandRefused("Parse error: empty command")
        cmd, args = words[0].lower(), words[1:]
        if cmd == "version":
            if not args:
                self._send(c, text_packet(PT_COMMAND, f"Version is {c.version}"))
            elif version_ok(args[0]):
                c.version = args[0]
                self._send(c, text_packet(PT_COMMAND, f"Version set to {args[0]}"))
            else:
                raise CommandRefused("Version NOT supported")
        elif cmd == "qtmversion":
            self._send(c, text_packet(PT_COMMAND, "QTM Version is 2024.2 (slung bench server)"))
        elif cmd == "byteorder":
            self._send(c, text_packet(PT_COMMAND, "Byte order is little endian"))
        elif cmd == "getstate":
            self._send(c, event_packet(STATE_EVENT[self.state]))
        elif cmd == "takecontrol":
            given = args[0] if args else None
            if self._master is not None and self._master is not c:
                raise CommandRefused("Another client is already master")
            if self.password is not None and given != self.password:
                raise CommandRefused("Wrong or missing password")
            self._master = c
            self._send(c, text_packet(PT_COMMAND, "You are now master"))
        elif cmd == "releasecontrol":
            if self._master is c:
                self._master = None
            self._send(c, text_packet(PT_COMMAND, "You are now a regular client"))
        elif cmd in MEASUREMENT_COMMANDS:
            if self._master is not c:
                raise CommandRefused("You must be master to issue this command")
            tr = measurement_transition(self.state, cmd)
            self._send(c, text_packet(PT_COMMAND, tr.reply))
            if tr.state is not None:
                self._set_state(tr.state, restart=tr.restart)
        elif cmd == "getparameters":
            groups = parse_parameter_groups(args)
            self._send(c, text_packet(PT_XML, parameters_xml(
                groups, version=c.version, capture_rate_hz=self.capture_rate_hz, bodies=self.bodies,
                markers=self.markers, body_points_mm=self.body_points_mm, axis_upwards=self._axis_upwards)))
        elif cmd == "streamframes":
            req = parse_streamframes(args, self.capture_rate_hz)
            if req is None:
                c.streaming = False  # QTM sends no reply to "streamframes stop"
                return
            c.components, c.divisor, c.streaming = req.components, req.divisor, True
            if not self._measuring():
                # QTM answers a stream request with NoMoreData while no measurement is running.
                self._send(c, packet(PT_NO_MORE_DATA, b""))
        elif cmd == "getcurrentframe":
            comps = parse_components(args)
            if self._latest is None or not self._measuring():
                self._send(c, packet(PT_NO_MORE_DATA, b""))
            else:
                self._send(c, self._latest.data_packet(comps))
        else:
            raise CommandRefused(f"Parse error: command {words[0]!r} not supported by this server")

    def _set_state(self, state: str, restart: bool = False) -> None:
        """Enter ``state``; frame numbers and clock restart at the next frame if ``restart``;
        the state's Event goes to every client shortly after the command's reply."""
        self.state = state
        if restart:
            self._restart_pending = True
        if state in (ST_CLOSED, ST_STOPPED):
            self._latest = None
        pkt = event_packet(STATE_EVENT[state])

        def announce():
            for cl in list(self._clients):
                self._send(cl, pkt)

        self._loop.call_later(EVENT_DELAY_S, announce)

    def _measuring(self) -> bool:
        return self.state in (ST_PREVIEW, ST_CAPTURING) and time.monotonic() - self._latest_mono < IDLE_AFTER_S
