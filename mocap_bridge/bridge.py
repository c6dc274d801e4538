"""The Qualisys bridge: QTM (RT protocol, official ``qtm-rt`` client) -> zenoh.

This file is the connection's life and the reconnect loop; the configuration is
:mod:`mocap_bridge.config`, QTM's parameters :mod:`mocap_bridge.qtm_parameters`, the mapping
of packets to frames :mod:`mocap_bridge.frame_mapping`, the counters and status line
:mod:`mocap_bridge.stats`, the zenoh publishers :mod:`mocap_bridge.publisher`.

One zenoh sample per QTM frame on ``<prefix>/mocap/frame`` (:mod:`slung_wire.keys`), every
configured body inside (:mod:`slung_wire.codec`), so the app sees the vehicle and the load
from the same frame. Status about once a second on the terminal and on
``<prefix>/mocap/status`` (JSON).

Behaviour
---------
* Connect with the ``qtm-rt`` client's protocol (what ``qtm_rt.connect`` does, bounded by
  ``connect_timeout_s``: the client itself waits forever for the version reply), read
  ``getparameters general 6d 3d``, map each configured
  role to a 6D body name or, failing that, a labelled 3D marker (6D wins if a name is both).
* A configured name absent from QTM's parameters (other than the load's, which is then
  published untracked with a warning: a bare vehicle flies without it): :class:`BridgeConfigError` on the first
  connection (the bridge exits with a clear message); after a reconnect the bridge keeps
  retrying with backoff (QTM may still be loading its project) and says so.
* Stream ``6dres`` / ``3dres`` at ``allframes`` or ``frequency:N``. Each packet becomes one
  :class:`~slung_wire.mocap_types.MocapFrame`; untracked bodies (QTM NaN) are published with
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
  :data:`slung_wire.codec.ENCODING`; each sample carries the bridge's zenoh source info (its
  publisher id, :attr:`Bridge.source_id`, and a sequence number one more per sample, kept
  across QTM reconnects: :mod:`slung_wire.sources`), so the app tells this bridge from any
  other publisher on the prefix. The id is in the status (``source``).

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
import struct
import sys
import time
from typing import TextIO
from collections.abc import Callable

import qtm_rt
from qtm_rt.protocol import QTMProtocol

from slung_wire import codec
from mocap_bridge.config import BridgeConfig, BridgeConfigError, QtmVersionRefused
from mocap_bridge.frame_mapping import KIND_ABSENT, FrameMapper, resolve_bodies
from mocap_bridge.publisher import declare_frame_publisher, declare_status_publisher
from mocap_bridge.qtm_parameters import parse_parameters
from mocap_bridge.stats import BridgeStats, StatusWindow, format_status, frame_gap, json_safe, status_dict

LOG = logging.getLogger("mocap_bridge")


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
        self.cfg = cfg
        self.stats = BridgeStats()
        self._status_stream = status_stream
        self._on_status = on_status
        self._pub = declare_frame_publisher(session, cfg.prefix)
        #: this bridge's identity on zenoh (``<session id>/<entity id>``; None without source info)
        self.source_id: str | None = self._pub.source_id
        self._status_pub = declare_status_publisher(session, cfg.prefix)
        self._mapper: FrameMapper | None = None
        self._step: int | None = 1
        self._window = StatusWindow()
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
        w, self._window = self._window, StatusWindow()
        st = status_dict(self.cfg, self.stats, w)
        st["source"] = self.source_id
        return st

    def _emit_status(self) -> None:
        st = self.status()
        if self._status_stream is not None:
            print(format_status(st), file=self._status_stream, flush=True)
        try:
            self._status_pub.put(json.dumps(json_safe(st)))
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
        mapper = self._mapper
        if mapper is None:  # never: the stream starts once _connect has made the mapper
            raise RuntimeError("QTM packet before the body mapping was made")
        try:
            frame = mapper.to_frame(packet, rx_ns)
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
        gap = frame_gap(s.last_frame_number, fn, self._step)
        self._step = gap.step
        s.resets += gap.reset
        s.drops += gap.missed
        self._window.drops += gap.missed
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
        except (TimeoutError, OSError) as e:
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
            except (TimeoutError, qtm_rt.QRTCommandException, ValueError) as e:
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
            for r in resolved:
                if r.kind == KIND_ABSENT:
                    LOG.warning("the %s body is not in QTM's parameters: published untracked (a bare vehicle "
                                "flies without it)", r.role)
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
            except (TimeoutError, qtm_rt.QRTCommandException) as e:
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
                except TimeoutError:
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
            except Exception as e:  # noqa: BLE001 - already gone with the session: nothing to undeclare
                LOG.debug("publisher undeclare: %s", e)


def _close(protocol) -> None:
    if protocol is not None and protocol.transport is not None:
        protocol.transport.close()
