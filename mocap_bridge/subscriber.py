"""A small reusable zenoh subscriber of mocap frames (used by the app, ``slung sim`` and tests).

Samples arrive in a zenoh :class:`~zenoh.handlers.RingChannel` (latest wins: a slow consumer
reads the newest frames, and never blocks zenoh's threads), are pulled by one reader thread,
decoded with :mod:`slung_wire.codec`, and handed

* to ``on_frame(frame, recv_ns)`` in the reader thread (every decoded frame, in order), and/or
* to an asyncio loop through ``loop.call_soon_threadsafe``: ``on_frame_async(frame)`` runs on
  the loop for the newest frame (coalesced: a burst becomes one call with the latest frame),
  and :meth:`MocapSubscriber.next_frame` awaits a frame newer than the last one it returned.

Malformed payloads and samples with another encoding are counted and logged (rate-limited),
never raised. Frame-number gaps are counted (``gaps``) so loss on the zenoh side is visible.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from dataclasses import dataclass
from collections.abc import Callable

from slung_wire.mocap_types import MocapFrame
from slung_wire import codec

LOG = logging.getLogger("mocap_bridge.subscriber")


@dataclass
class SubscriberStats:
    """Counters since start."""

    received: int = 0
    decoded: int = 0
    malformed: int = 0
    wrong_encoding: int = 0
    wrong_key: int = 0
    gaps: int = 0
    backwards: int = 0
    last_error: str = ""


class MocapSubscriber:
    """Subscribe to ``key`` on ``session`` and decode mocap frames.

    Parameters
    ----------
    session : zenoh.Session
        Open session (owned by the caller).
    key : str
        Usually :func:`slung_wire.keys.frame_key` of the bridge's prefix.
    ring_capacity : int
        RingChannel capacity (1 = latest only; larger keeps a short backlog, e.g. for tests
        and benchmarks that must see every frame).
    on_frame : callable(MocapFrame, int) or None
        Called in the reader thread with each frame and its receive time
        ``time.perf_counter_ns()``; keep it short.
    loop : asyncio loop or None
        Loop to hand frames to (needed for :meth:`next_frame` and ``on_frame_async``).
    on_frame_async : callable(MocapFrame) or None
        Called on ``loop`` with the newest frame.
    check_encoding : bool
        Reject samples whose declared encoding is not :data:`codec.ENCODING` (default True).
    """

    def __init__(self, session, key: str, *, ring_capacity: int = 1,
                 on_frame: Callable[[MocapFrame, int], None] | None = None,
                 loop: asyncio.AbstractEventLoop | None = None,
                 on_frame_async: Callable[[MocapFrame], None] | None = None, check_encoding: bool = True):
        import zenoh

        if not isinstance(key, str) or not key or any(w in key for w in ("*", "$", "?", "#")):
            raise ValueError(f"key: must be one concrete key (e.g. slung/mocap/frame), not a pattern: {key!r}")
        if not (isinstance(ring_capacity, int) and ring_capacity >= 1):
            raise ValueError(f"ring_capacity: must be an int >= 1, got {ring_capacity!r}")
        if on_frame_async is not None and loop is None:
            raise ValueError("loop: on_frame_async needs the asyncio loop to run on")
        self.key = key
        self.stats = SubscriberStats()
        self._on_frame = on_frame
        self._loop = loop
        self._on_frame_async = on_frame_async
        self._check_encoding = check_encoding
        self._encoding = zenoh.Encoding(codec.ENCODING)
        self._lock = threading.Lock()
        self._latest: MocapFrame | None = None
        self._pending: MocapFrame | None = None
        self._scheduled = False
        self._loop_latest: MocapFrame | None = None
        self._loop_event: asyncio.Event | None = None
        self._last_returned: int | None = None
        self._last_log = 0.0
        self._closed = False
        self._sub = session.declare_subscriber(key, zenoh.handlers.RingChannel(ring_capacity))
        # recv() on the handler (not the subscriber) so close() can undeclare from another
        # thread: the blocked recv then raises and the reader ends.
        self._handler = self._sub.handler
        self._thread = threading.Thread(target=self._reader, name=f"mocap-sub:{key}", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ reader thread
    def _reader(self) -> None:
        while True:
            try:
                sample = self._handler.recv()
            except Exception as e:  # noqa: BLE001 - channel closed: subscriber undeclared, the reader ends
                LOG.debug("mocap reader ends: %s", e)
                return
            recv_ns = time.perf_counter_ns()
            if str(sample.key_expr) != self.key:  # only the configured key, never a neighbour
                self.stats.received += 1
                self.stats.wrong_key += 1
                self._complain(f"sample on {sample.key_expr}, expected {self.key}")
                continue
            self._handle(sample.payload.to_bytes(), sample.encoding, recv_ns)

    def _complain(self, msg: str) -> None:
        self.stats.last_error = msg
        now = time.monotonic()
        if now - self._last_log > 1.0:
            self._last_log = now
            LOG.warning("%s (malformed %d, wrong encoding %d)", msg, self.stats.malformed, self.stats.wrong_encoding)

    def _handle(self, payload: bytes, encoding, recv_ns: int) -> None:
        s = self.stats
        s.received += 1
        if self._check_encoding and encoding != self._encoding:
            s.wrong_encoding += 1
            self._complain(f"sample on {self.key} has encoding {encoding}, expected {codec.ENCODING}")
            return
        try:
            frame = codec.decode_frame(payload)
        except codec.CodecError as e:
            s.malformed += 1
            self._complain(f"malformed mocap payload on {self.key}: {e}")
            return
        s.decoded += 1
        prev = self._latest
        if prev is not None:
            d = frame.frame_number - prev.frame_number
            if d > 1:
                s.gaps += d - 1
            elif d <= 0:
                s.backwards += 1
        with self._lock:
            self._latest = frame
        if self._on_frame is not None:
            try:
                self._on_frame(frame, recv_ns)
            except Exception:  # a consumer bug must not stop the reader
                LOG.exception("on_frame callback failed")
        if self._loop is not None:
            with self._lock:
                self._pending = frame
                schedule = not self._scheduled
                self._scheduled = True
            if schedule:
                try:
                    self._loop.call_soon_threadsafe(self._deliver)
                except RuntimeError:  # loop closed
                    pass

    # ------------------------------------------------------------------ loop side
    def _deliver(self) -> None:
        with self._lock:
            frame, self._pending, self._scheduled = self._pending, None, False
        if frame is None:
            return
        self._loop_latest = frame
        if self._loop_event is not None:
            self._loop_event.set()
        if self._on_frame_async is not None:
            self._on_frame_async(frame)

    async def next_frame(self, timeout: float | None = None) -> MocapFrame:
        """The newest frame newer than the one this method returned last (asyncio side).

        Raises asyncio.TimeoutError after ``timeout`` seconds without one.
        """
        if self._loop is None:
            raise RuntimeError("next_frame: construct the subscriber with loop=")
        if self._loop_event is None:
            self._loop_event = asyncio.Event()
        event = self._loop_event

        async def wait():
            while True:
                f = self._loop_latest
                if f is not None and (self._last_returned is None or f.frame_number != self._last_returned):
                    self._last_returned = f.frame_number
                    return f
                event.clear()
                await event.wait()

        return await asyncio.wait_for(wait(), timeout)

    # ------------------------------------------------------------------ common
    @property
    def latest(self) -> MocapFrame | None:
        """The newest decoded frame (any thread)."""
        with self._lock:
            return self._latest

    def close(self, timeout_s: float = 2.0) -> None:
        """Undeclare and join the reader thread (idempotent)."""
        if self._closed:
            return
        self._closed = True
        try:
            self._sub.undeclare()
        except Exception as e:  # noqa: BLE001 - session already closed: nothing left to undeclare
            LOG.debug("mocap subscriber undeclare: %s", e)
        self._thread.join(timeout_s)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
