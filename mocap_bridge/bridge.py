"""The Qualisys bridge: QTM (RT protocol, official ``qtm-rt`` client) -> zenoh.

One zenoh sample per QTM frame on ``<prefix>/mocap/frame`` (:mod:`mocap_bridge.keys`), every
configured body inside (:mod:`mocap_bridge.codec`), so the app sees the vehicle and the load
from the same frame. Status about once a second on the terminal and on
``<prefix>/mocap/status`` (JSON).

Behaviour
---------
* Connect with the ``qtm-rt`` client's protocol (what ``qtm_rt.connect`` does, bounded by
  ``connect_timeout_s``: the client itself waits forever for the version reply), read
  ``getparameters general 6d 3d``, map each configured
  role to a 6D body name or, failing that, a labelled 3D marker (6D wins if a name is both).
* A configured name absent from QTM's parameters: :class:`BridgeConfigError` on the first
  connection (the bridge exits with a clear message); after a reconnect the bridge keeps
  retrying with backoff (QTM may still be loading its project) and says so.
* Stream ``6dres`` / ``3dres`` at ``allframes`` or ``frequency:N``. Each packet becomes one
  :class:`~app.core.mocap_types.MocapFrame`; untracked bodies (QTM NaN) are published with
  ``tracked = False``, never dropped. A packet that cannot be read (missing component, wrong
  body count, truncated data, bad rotation) is counted as malformed and logged, never
  fatal.
* Frame-number gaps are counted as drops (step 1 for ``allframes``, ``round(F / N)`` for
  ``frequency:N`` with F QTM's capture frequency, or the first step seen when QTM does not
  report F); a backwards jump (QTM restarted its
  measurement) is counted as a reset, not a drop. Counting restarts after a reconnect.
* QTM answers the ``version`` command with an error ("Version NOT supported"): that is
  no network trouble, so :class:`QtmVersionRefused` (a :class:`BridgeConfigError`) stops the
  bridge with QTM's reason instead of retrying as if QTM were unreachable. (``qtm_rt.connect``
  returns None for this and for a refused TCP connection alike.)
* QTM unreachable, gone, or silent for ``stall_timeout_s``: reconnect with exponential
  backoff (``backoff_initial_s`` doubling up to ``backoff_max_s``, reset by a good stream).
* Publisher QoS: congestion control DROP, priority REAL_TIME, express, declared encoding
  :data:`mocap_bridge.codec.ENCODING`.

Latency figures in the status are the bridge's own processing time (packet received by the
client -> zenoh ``put`` returned); QTM's capture time is on QTM's clock, so end-to-end
latency is measured by ``slung benchmark mocap`` on one clock instead. ``max gap`` is the
longest time between two packets in the status period (stutter of QTM or the network: at
200 Hz a healthy stream shows about 5-7 ms).
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import re
import struct
import sys
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from typing import Callable, TextIO

import qtm_rt
from qtm_rt.protocol import QTMProtocol

from app.core.mocap_types import BodySample, MocapFrame
from app.core.validation import check_number
from mocap_bridge import codec, keys
from mocap_bridge.qtm_frames import qtm_pose_to_world, qtm_position_mm_to_world_m

LOG = logging.getLogger("mocap_bridge")

KIND_6D = "6d"
KIND_3D = "3d"


def declare_frame_publisher(session, prefix: str = keys.DEFAULT_PREFIX):
    """The frame publisher with the real-time QoS: ``<prefix>/mocap/frame``, encoding
    :data:`codec.ENCODING`, congestion control DROP (a stale pose is worthless, never block),
    priority REAL_TIME, express (no batching). ``slung sim`` uses it to publish frames
    directly; put ``codec.encode_frame(frame)`` on it."""
    import zenoh

    return session.declare_publisher(
        keys.frame_key(prefix), encoding=zenoh.Encoding(codec.ENCODING),
        congestion_control=zenoh.CongestionControl.DROP, priority=zenoh.Priority.REAL_TIME, express=True)


class BridgeConfigError(ValueError):
    """The bridge's configuration does not match what QTM serves (fatal at start)."""


class QtmVersionRefused(BridgeConfigError):
    """QTM refused the RT protocol version asked for (``--protocol-version``)."""


@dataclass(frozen=True)
class BodySpec:
    """One configured body: the role the app knows it by, and its name in QTM."""

    role: str
    qtm_name: str

    def __post_init__(self):
        if not self.role or len(self.role.encode("utf-8")) > codec.MAX_ROLE_LEN or not self.role.isascii():
            raise ValueError(f"role: must be 1..{codec.MAX_ROLE_LEN} ASCII characters, got {self.role!r}")
        if not self.qtm_name:
            raise ValueError(f"qtm_name: empty name for role {self.role!r}")


def parse_body_spec(text: str) -> BodySpec:
    """``"ROLE=NAME"`` -> :class:`BodySpec` (ValueError naming the problem)."""
    role, eq, name = text.partition("=")
    if not eq or not role.strip() or not name.strip():
        raise ValueError(f"--body {text!r}: expected ROLE=NAME, e.g. vehicle=quad1")
    return BodySpec(role.strip(), name.strip())


@dataclass(frozen=True)
class BridgeConfig:
    """Validated bridge settings (times in seconds, rate in Hz)."""

    qtm_host: str
    bodies: tuple[BodySpec, ...]
    qtm_port: int = 22223
    prefix: str = keys.DEFAULT_PREFIX
    rate_hz: float | None = None  # None: every frame ("allframes")
    protocol_version: str = "1.25"
    connect_timeout_s: float = 3.0
    command_timeout_s: float = 3.0
    backoff_initial_s: float = 0.2
    backoff_max_s: float = 5.0
    stall_timeout_s: float = 3.0
    status_period_s: float = 1.0

    def __post_init__(self):
        if not self.qtm_host:
            raise ValueError("qtm_host: empty")
        if not (isinstance(self.qtm_port, int) and 0 < self.qtm_port < 65536):
            raise ValueError(f"qtm_port: must be 1..65535, got {self.qtm_port!r}")
        if not self.bodies:
            raise ValueError("bodies: configure at least one --body ROLE=NAME")
        roles = [b.role for b in self.bodies]
        if len(set(roles)) != len(roles):
            raise ValueError(f"bodies: duplicate roles in {roles}")
        names = [b.qtm_name for b in self.bodies]
        if len(set(names)) != len(names):
            raise ValueError(f"bodies: one QTM name mapped to two roles in {names}")
        if len(self.bodies) > codec.MAX_BODIES:
            raise ValueError(f"bodies: at most {codec.MAX_BODIES}")
        keys.validate_prefix(self.prefix)
        if not re.fullmatch(r"[0-9]+\.[0-9]+", str(self.protocol_version)):
            raise ValueError(f"protocol_version: expected MAJOR.MINOR such as 1.25, got {self.protocol_version!r}")
        if self.rate_hz is not None:
            check_number("rate_hz", self.rate_hz, lo=0.0)
        for name in ("connect_timeout_s", "command_timeout_s", "backoff_initial_s", "backoff_max_s",
                     "stall_timeout_s", "status_period_s"):
            check_number(name, getattr(self, name), lo=0.0)
        if self.backoff_max_s < self.backoff_initial_s:
            raise ValueError("backoff_max_s: must be >= backoff_initial_s")

    @property
    def frames_arg(self) -> str:
        return "allframes" if self.rate_hz is None else f"frequency:{self.rate_hz:g}"


@dataclass(frozen=True)
class QtmParameters:
    """What the bridge needs from QTM's XML parameters."""

    bodies_6d: tuple[str, ...]
    labels_3d: tuple[str, ...]
    frequency_hz: float | None
    axis_upwards: str | None


def parse_parameters(xml_text: bytes | str) -> QtmParameters:
    """Parse ``getparameters general 6d 3d`` XML (ValueError when it is not QTM XML)."""
    if isinstance(xml_text, bytes):
        xml_text = xml_text.decode("utf-8", "replace")
    try:
        root = ET.fromstring(xml_text)
    except ET.ParseError as e:
        raise ValueError(f"QTM parameters are not valid XML: {e}") from None
    bodies = tuple((b.findtext("Name") or "").strip() for b in root.findall("The_6D/Body"))
    labels = tuple((lab.findtext("Name") or "").strip() for lab in root.findall("The_3D/Label"))
    freq_text = root.findtext("General/Frequency")
    try:
        freq = float(freq_text) if freq_text else None
    except ValueError:
        freq = None
    axis = root.findtext("The_3D/AxisUpwards")
    return QtmParameters(bodies, labels, freq if freq and freq > 0 else None, axis.strip() if axis else None)


@dataclass(frozen=True)
class ResolvedBody:
    role: str
    kind: str  # KIND_6D or KIND_3D
    index: int  # position in QTM's 6D body list or 3D label list


def resolve_bodies(cfg: BridgeConfig, params: QtmParameters) -> tuple[ResolvedBody, ...]:
    """Map every configured name to a 6D body or a labelled marker; BridgeConfigError if absent."""
    out, missing = [], []
    for spec in cfg.bodies:
        if spec.qtm_name in params.bodies_6d:
            out.append(ResolvedBody(spec.role, KIND_6D, params.bodies_6d.index(spec.qtm_name)))
        elif spec.qtm_name in params.labels_3d:
            out.append(ResolvedBody(spec.role, KIND_3D, params.labels_3d.index(spec.qtm_name)))
        else:
            missing.append(f"{spec.role}={spec.qtm_name}")
    if missing:
        raise BridgeConfigError(
            f"not in QTM's parameters: {', '.join(missing)}; QTM serves 6D bodies {list(params.bodies_6d)} "
            f"and labelled 3D markers {list(params.labels_3d)}")
    return tuple(out)


class FrameMapper:
    """QTM data packet -> :class:`MocapFrame` for one set of resolved bodies."""

    def __init__(self, resolved: tuple[ResolvedBody, ...], params: QtmParameters):
        self.resolved = resolved
        self.n6 = len(params.bodies_6d)
        self.n3 = len(params.labels_3d)
        self.needs_6d = any(r.kind == KIND_6D for r in resolved)
        self.needs_3d = any(r.kind == KIND_3D for r in resolved)

    @property
    def components(self) -> list[str]:
        return (["6dres"] if self.needs_6d else []) + (["3dres"] if self.needs_3d else [])

    def to_frame(self, packet, rx_time_ns: int) -> MocapFrame:
        """Raises ValueError (or struct.error) when the packet does not hold what QTM promised."""
        six = three = None
        if self.needs_6d:
            got = packet.get_6d_residual()
            if got is None:
                raise ValueError("packet has no 6DRes component")
            info, six = got
            if info.body_count != self.n6 or len(six) != self.n6:
                raise ValueError(f"6DRes has {info.body_count} bodies, QTM's parameters list {self.n6}")
        if self.needs_3d:
            got = packet.get_3d_markers_residual()
            if got is None:
                raise ValueError("packet has no 3DRes component")
            info, three = got
            if info.marker_count != self.n3 or len(three) != self.n3:
                raise ValueError(f"3DRes has {info.marker_count} markers, QTM's parameters list {self.n3} labels")
        bodies = []
        for r in self.resolved:
            if r.kind == KIND_6D:
                pos_mm, rot, res = six[r.index]
                pos, quat, tracked = qtm_pose_to_world(pos_mm, rot.matrix)
                residual = float(res.residual)
            else:
                m = three[r.index]
                pos = qtm_position_mm_to_world_m((m.x, m.y, m.z))
                quat = (math.nan,) * 4
                tracked = math.isfinite(pos[0])
                residual = float(m.residual)
            if not math.isfinite(residual) or residual < 0.0:
                residual = math.nan
            bodies.append(BodySample(role=r.role, pos_world_m=pos, quat_wxyz=quat, residual_mm=residual, tracked=tracked))
        return MocapFrame(frame_number=int(packet.framenumber), capture_time_us=int(packet.timestamp),
                          bridge_rx_time_ns=rx_time_ns, bodies=tuple(bodies))


@dataclass
class BridgeStats:
    """Counters since start (plain ints/floats, read by the status line and tests)."""

    state: str = "starting"
    detail: str = ""
    connects: int = 0
    reconnects: int = 0
    packets: int = 0
    published: int = 0
    malformed: int = 0
    drops: int = 0
    resets: int = 0
    publish_errors: int = 0
    last_frame_number: int | None = None
    last_error: str = ""
    tracked_counts: dict[str, int] = field(default_factory=dict)
    seen_counts: dict[str, int] = field(default_factory=dict)


class _Window:
    """Figures over one status period."""

    def __init__(self):
        self.t0 = time.monotonic()
        self.frames = 0
        self.drops = 0
        self.proc_ns: list[int] = []
        self.tracked: dict[str, int] = {}
        self.rx_gap_max_ns = 0  # longest time between two packets in this window


class Bridge:
    """Runs the QTM -> zenoh bridge on the current asyncio loop.

    Parameters
    ----------
    cfg : BridgeConfig
    session : zenoh.Session
        An open session (the caller owns and closes it).
    status_stream : text stream or None
        Where the status line goes (default stderr); None silences it.
    on_status : callable(dict) or None
        Receives each status dict (tests, app integration).
    """

    def __init__(self, cfg: BridgeConfig, session, *, status_stream: TextIO | None = sys.stderr,
                 on_status: Callable[[dict], None] | None = None):
        import zenoh

        self.cfg = cfg
        self.stats = BridgeStats()
        self._status_stream = status_stream
        self._on_status = on_status
        self._pub = declare_frame_publisher(session, cfg.prefix)
        self._status_pub = session.declare_publisher(
            keys.status_key(cfg.prefix), encoding=zenoh.Encoding("application/json"),
            congestion_control=zenoh.CongestionControl.DROP)
        self._mapper: FrameMapper | None = None
        self._step: int | None = 1
        self._window = _Window()
        self._last_packet_mono = 0.0
        self._last_packet_ns = 0  # perf_counter_ns of the last packet of this connection (0: none yet)
        self._lost: asyncio.Event | None = None
        self._malformed_logged = 0.0

    # ------------------------------------------------------------------ status
    def _set_state(self, state: str, detail: str = "") -> None:
        self.stats.state, self.stats.detail = state, detail
        if state != "streaming":
            LOG.info("%s %s", state, detail)

    def status(self) -> dict:
        """Current status and the figures of the window since the last call."""
        w, self._window = self._window, _Window()
        dt = max(1e-9, time.monotonic() - w.t0)
        proc = sorted(w.proc_ns)

        def pct(q):
            return proc[min(len(proc) - 1, int(q * len(proc)))] / 1e6 if proc else math.nan

        s = self.stats
        return {
            "state": s.state, "detail": s.detail, "qtm": f"{self.cfg.qtm_host}:{self.cfg.qtm_port}",
            "rate_hz": w.frames / dt, "frames": s.published, "drops": s.drops, "window_drops": w.drops,
            "malformed": s.malformed, "resets": s.resets, "reconnects": s.reconnects,
            "publish_errors": s.publish_errors, "last_frame_number": s.last_frame_number,
            "proc_latency_p50_ms": pct(0.5), "proc_latency_max_ms": proc[-1] / 1e6 if proc else math.nan,
            "rx_gap_max_ms": w.rx_gap_max_ns / 1e6 if w.rx_gap_max_ns else math.nan,
            "tracked_fraction": {b.role: (w.tracked.get(b.role, 0) / w.frames if w.frames else math.nan)
                                 for b in self.cfg.bodies},
            "last_error": s.last_error,
        }

    @staticmethod
    def format_status(st: dict) -> str:
        track = " ".join(f"{role}={'--' if math.isnan(f) else f'{100 * f:.0f}%'}" for role, f in st["tracked_fraction"].items())
        p50, pmax = st["proc_latency_p50_ms"], st["proc_latency_max_ms"]
        # QTM stamps frames on its own clock: the bridge can only time its own part (packet in ->
        # zenoh put returned); the whole chain's latency is `slung benchmark mocap`'s figure.
        lat = "--" if math.isnan(p50) else f"{p50:.2f}/{pmax:.2f} ms"
        gap = st.get("rx_gap_max_ms", math.nan)
        gap_s = "--" if math.isnan(gap) else f"{gap:.1f} ms"
        line = (f"[bridge] {st['state']:<9} qtm={st['qtm']} rate={st['rate_hz']:6.1f}Hz frames={st['frames']} "
                f"drops={st['drops']} malformed={st['malformed']} reconnects={st['reconnects']} "
                f"bridge latency p50/max={lat} max gap={gap_s} tracked: {track}")
        if st["detail"]:
            line += f" | {st['detail']}"
        return line

    def _emit_status(self) -> None:
        st = self.status()
        if self._status_stream is not None:
            print(self.format_status(st), file=self._status_stream, flush=True)
        try:
            self._status_pub.put(json.dumps(_json_safe(st)))
        except Exception as e:  # noqa: BLE001 - status is best effort, frames matter
            LOG.debug("status put failed: %s", e)
        if self._on_status is not None:
            self._on_status(st)

    async def _status_loop(self) -> None:
        period = self.cfg.status_period_s
        next_t = time.monotonic() + period
        while True:
            await asyncio.sleep(max(0.0, next_t - time.monotonic()))
            next_t += period
            if self.stats.state == "streaming":
                silent = time.monotonic() - self._last_packet_mono
                if silent > self.cfg.stall_timeout_s and self._lost is not None:
                    self.stats.last_error = f"no frames for {silent:.1f} s"
                    self._set_state("stalled", f"no frames for {silent:.1f} s: reconnecting")
                    self._lost.set()
            self._emit_status()

    # ------------------------------------------------------------------ packets
    def _on_packet(self, packet) -> None:
        rx_ns = time.time_ns()
        t0 = time.perf_counter_ns()
        if self._last_packet_ns:
            # arrival gaps: on QTM's clock-free side, the operator's view of stutter (network, QTM)
            self._window.rx_gap_max_ns = max(self._window.rx_gap_max_ns, t0 - self._last_packet_ns)
        self._last_packet_ns = t0
        self._last_packet_mono = time.monotonic()
        s = self.stats
        s.packets += 1
        try:
            frame = self._mapper.to_frame(packet, rx_ns)
            payload = codec.encode_frame(frame)
        except (ValueError, struct.error, IndexError, KeyError, TypeError) as e:
            s.malformed += 1
            s.last_error = f"malformed packet: {e}"
            now = time.monotonic()
            if now - self._malformed_logged > 1.0:  # rate-limited: a bad stream must not flood the log
                self._malformed_logged = now
                LOG.warning("malformed QTM packet #%d (total %d): %s", s.packets, s.malformed, e)
            return
        fn = frame.frame_number
        last = s.last_frame_number
        if last is not None:
            delta = fn - last
            if delta <= 0:
                s.resets += 1
            else:
                if self._step is None:
                    self._step = delta
                missed = max(0, round(delta / self._step) - 1)
                s.drops += missed
                self._window.drops += missed
        s.last_frame_number = fn
        try:
            self._pub.put(payload)
        except Exception as e:  # noqa: BLE001 - zenoh errors must not kill the stream
            s.publish_errors += 1
            s.last_error = f"zenoh put failed: {e}"
            return
        s.published += 1
        w = self._window
        w.frames += 1
        w.proc_ns.append(time.perf_counter_ns() - t0)
        for b in frame.bodies:
            s.seen_counts[b.role] = s.seen_counts.get(b.role, 0) + 1
            if b.tracked:
                s.tracked_counts[b.role] = s.tracked_counts.get(b.role, 0) + 1
                w.tracked[b.role] = w.tracked.get(b.role, 0) + 1

    # ------------------------------------------------------------------ main loop
    async def _connect(self):
        """A connection with the protocol version set, or None when QTM is not reachable
        (refused, timed out). QtmVersionRefused when QTM answers the version with an error."""
        cfg = self.cfg
        loop = asyncio.get_running_loop()
        protocol = None

        async def open_and_set_version():
            nonlocal protocol
            _, protocol = await loop.create_connection(
                lambda: QTMProtocol(loop=loop, on_disconnect=self._on_disconnect), cfg.qtm_host, cfg.qtm_port)
            await protocol.set_version(cfg.protocol_version)
            return qtm_rt.QRTConnection(protocol, timeout=cfg.command_timeout_s)

        try:
            return await asyncio.wait_for(open_and_set_version(), cfg.connect_timeout_s)
        except qtm_rt.QRTCommandException as e:
            _close(protocol)
            reply = e.value.decode("utf-8", "replace") if isinstance(e.value, bytes) else str(e.value)
            raise QtmVersionRefused(
                f"QTM at {cfg.qtm_host}:{cfg.qtm_port} refused RT protocol version {cfg.protocol_version}: "
                f"{reply.rstrip(chr(0)).strip() or 'error'} (choose another --protocol-version)") from None
        except (asyncio.TimeoutError, OSError) as e:
            _close(protocol)
            LOG.info("connect failed: %r", e)
            return None

    def _on_disconnect(self, exc) -> None:
        if self._lost is not None:
            self._lost.set()

    async def _stream_once(self, first: bool) -> bool:
        """One connection's life. Returns True if frames flowed (resets the backoff)."""
        cfg = self.cfg
        self._lost = asyncio.Event()
        self._set_state("connecting", f"to QTM at {cfg.qtm_host}:{cfg.qtm_port}")
        conn = await self._connect()
        if conn is None:
            self.stats.last_error = f"QTM not reachable at {cfg.qtm_host}:{cfg.qtm_port}"
            return False
        try:
            try:
                xml = await conn.get_parameters(["general", "6d", "3d"])
                params = parse_parameters(xml)
            except (qtm_rt.QRTCommandException, asyncio.TimeoutError, ValueError) as e:
                self.stats.last_error = f"reading QTM parameters failed: {e}"
                return False
            if params.axis_upwards not in (None, "+Z"):
                LOG.warning("QTM's AxisUpwards is %s, the project expects +Z: positions will be wrong",
                            params.axis_upwards)
            try:
                resolved = resolve_bodies(cfg, params)
            except BridgeConfigError as e:
                if first:
                    raise
                self.stats.last_error = str(e)
                return False
            self._mapper = FrameMapper(resolved, params)
            # Expected frame-number step: 1 for every frame; round(F / N) at frequency:N. When QTM
            # does not report F, the first step seen is taken as the expected one.
            self._step = 1
            if cfg.rate_hz is not None:
                self._step = max(1, round(params.frequency_hz / cfg.rate_hz)) if params.frequency_hz else None
            self.stats.last_frame_number = None
            self._last_packet_ns = 0  # a reconnect is not an arrival gap
            self.stats.connects += 1
            if self.stats.connects > 1:
                self.stats.reconnects += 1
            self._last_packet_mono = time.monotonic()
            try:
                await conn.stream_frames(frames=cfg.frames_arg, components=self._mapper.components,
                                         on_packet=self._on_packet)
            except (qtm_rt.QRTCommandException, asyncio.TimeoutError) as e:
                self.stats.last_error = f"streamframes refused: {e}"
                return False
            what = ", ".join(f"{r.role}={r.kind.upper()}#{r.index}" for r in resolved)
            self.stats.last_error = ""  # streaming again: an old error no longer describes the link
            self._set_state("streaming", ("reconnected, " if self.stats.reconnects else "") + what)
            before = self.stats.published
            await self._lost.wait()
            if self.stats.state == "streaming":
                self.stats.last_error = "QTM connection lost"
            return self.stats.published > before
        finally:
            self._lost = None
            if conn.has_transport():
                conn.disconnect()

    async def run(self, stop: asyncio.Event | None = None) -> None:
        """Bridge until ``stop`` is set (forever if None). Raises BridgeConfigError at start."""
        stop = stop or asyncio.Event()
        status_task = asyncio.create_task(self._status_loop())
        backoff = self.cfg.backoff_initial_s
        first = True
        try:
            while not stop.is_set():
                life = asyncio.create_task(self._stream_once(first))
                stopper = asyncio.create_task(stop.wait())
                done, _ = await asyncio.wait({life, stopper}, return_when=asyncio.FIRST_COMPLETED)
                if life not in done:
                    life.cancel()
                    await asyncio.gather(life, return_exceptions=True)
                    break
                stopper.cancel()
                flowed = life.result()  # re-raises BridgeConfigError
                if self.stats.connects:
                    first = False
                if flowed:
                    backoff = self.cfg.backoff_initial_s
                self._set_state("backoff", f"{self.stats.last_error}; retry in {backoff:.1f} s")
                self._emit_status()
                try:
                    await asyncio.wait_for(stop.wait(), backoff)
                except asyncio.TimeoutError:
                    pass
                backoff = min(self.cfg.backoff_max_s, backoff * 2.0)
        finally:
            status_task.cancel()
            await asyncio.gather(status_task, return_exceptions=True)
            self._set_state("stopped")
            self._emit_status()

    def close(self) -> None:
        """Undeclare the publishers (the session stays the caller's)."""
        for p in (self._pub, self._status_pub):
            try:
                p.undeclare()
            except Exception:  # noqa: BLE001 - already gone with the session
                pass


def _close(protocol) -> None:
    if protocol is not None and protocol.transport is not None:
        protocol.transport.close()


def _json_safe(obj):
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    return obj
