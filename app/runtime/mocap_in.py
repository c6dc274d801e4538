"""Mocap in: the bridge's zenoh frames -> every frame since the last tick, in order, checked.

A zenoh subscriber on ``<prefix>/mocap/frame`` (:mod:`mocap_bridge.keys`) decodes each sample
with :mod:`mocap_bridge.codec` in zenoh's callback thread, stamps its receive time on
``time.monotonic_ns()`` (the flight clock) and passes it through a :class:`FrameGate`;
accepted frames wait in a list that the control loop takes whole at each tick
(:meth:`MocapIn.drain`), so the loop sees *every* frame that arrived since its last tick, in
arrival order (the bridge's own subscriber keeps only the latest on its asyncio path).
:attr:`MocapIn.wake` is set while accepted frames wait, so the loop can tick on a frame's
arrival (:class:`app.plumbing.deadline.WakeSignal`).

What is dropped, and counted (:class:`MocapInStats`):

* a sample on another key than the configured one (``wrong_key``), with another encoding
  (``wrong_encoding``), another schema version (``wrong_schema``) or a payload the codec
  refuses (``malformed``);
* a frame whose number is the last accepted one (``duplicate``) or lower (``out_of_order``);
* a frame older than ``stale_s`` when it arrives (``stale``), measured on the flight clock
  through the capture clock offset below;
* frames that disagree with the clock offset by more than ``offset_jump_s`` while a jump is
  not yet confirmed (``clock_suspect``).

Capture clock -> flight clock (:class:`CaptureClockOffset`). QTM stamps frames on its own
clock [us]; the state estimator needs them on the flight clock. Each accepted frame gives a
sample ``r_k - c_k`` (receive time minus capture time [s]) = offset + latency_k with latency_k
>= the true transport latency; the running minimum over ``offset_window_s`` is the sample with
the least queueing (over 0.5 s by default: short enough that a step of the capture clock
below the jump threshold, or a drift, is followed within half a second), so

    offset_s = min_{k in window} (r_k - c_k) - nominal_latency_s,
    t_flight = t_capture + offset_s            (StateEstimator.set_capture_clock_offset)

where ``nominal_latency_s`` is the known part of the latency the minimum cannot see (QTM's
processing, about 6 ms in labs; 0 leaves it to the estimator's prediction to make up). The
minimum follows a slow clock drift as old samples leave the window. A QTM restart (or any
clock step) moves ``r - c`` by far more than ``offset_jump_s``: such frames are dropped until
they have agreed with each other for ``jump_confirm_s`` of receive time (a network stall
delivers a burst of late frames at one instant, which never spans that long), then the window
restarts from the new samples, the frame-number sequence restarts, the jump is counted
(``offset_jumps``) and logged as an event.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import struct
import threading
import time
from collections import deque
from dataclasses import dataclass
from enum import Enum

from app.core.mocap_types import MocapFrame
from app.core.validation import check_number
from app.plumbing.deadline import WakeSignal
from app.plumbing.rtsched import request_fifo
from app.runtime.loop import ReceivedFrame
from mocap_bridge import codec
from mocap_bridge.keys import DEFAULT_PREFIX, frame_key

LOG = logging.getLogger("app.runtime.mocap_in")


@dataclass(frozen=True)
class MocapInConfig:
    """Settings of :class:`MocapIn` / :class:`FrameGate` (see the module docstring) [s]."""

    prefix: str = DEFAULT_PREFIX
    nominal_latency_s: float = 0.0
    offset_window_s: float = 0.5
    offset_jump_s: float = 0.25
    # below the estimator's vehicle_timeout_s (0.1 s): the candidates are dropped meanwhile
    jump_confirm_s: float = 0.05
    stale_s: float = 0.1
    max_pending: int = 1000

    def __post_init__(self) -> None:
        frame_key(self.prefix)  # validates the prefix, naming it
        check_number("MocapInConfig.nominal_latency_s", self.nominal_latency_s, lo=0.0, lo_open=False)
        for k in ("offset_window_s", "offset_jump_s", "jump_confirm_s", "stale_s"):
            check_number(f"MocapInConfig.{k}", getattr(self, k), lo=0.0)
        if self.stale_s >= self.offset_jump_s:
            raise ValueError(f"MocapInConfig.stale_s ({self.stale_s}) must be < offset_jump_s ({self.offset_jump_s}): "
                             "a frame late by more than offset_jump_s is a clock-jump candidate")
        if not (isinstance(self.max_pending, int) and self.max_pending >= 1):
            raise ValueError(f"MocapInConfig.max_pending must be an int >= 1, got {self.max_pending!r}")


@dataclass
class MocapInStats:
    """Counters since start (every sample lands in exactly one of ``accepted`` and the drops)."""

    received: int = 0
    accepted: int = 0
    wrong_key: int = 0
    wrong_encoding: int = 0
    wrong_schema: int = 0
    malformed: int = 0
    duplicate: int = 0
    out_of_order: int = 0
    stale: int = 0
    clock_suspect: int = 0
    overflow: int = 0          # accepted but dropped because the loop did not drain (stalled)
    gaps: int = 0              # frame numbers skipped between accepted frames (lost upstream)
    offset_jumps: int = 0
    last_error: str = ""

    def dropped(self) -> int:
        return (self.wrong_key + self.wrong_encoding + self.wrong_schema + self.malformed + self.duplicate
                + self.out_of_order + self.stale + self.clock_suspect)


class Verdict(str, Enum):
    ACCEPT = "accept"
    DUPLICATE = "duplicate"
    OUT_OF_ORDER = "out_of_order"
    STALE = "stale"
    CLOCK_SUSPECT = "clock_suspect"
    JUMP = "jump"            # accepted, and the offset was re-estimated from the new clock


class CaptureClockOffset:
    """Running minimum of ``recv - capture`` over a receive-time window (module docstring).

    ``add`` is O(1) amortised: a monotone deque keeps the candidates for the minimum."""

    def __init__(self, window_s: float, nominal_latency_s: float):
        self.window_ns = int(round(window_s * 1e9))
        self.nominal_latency_ns = int(round(nominal_latency_s * 1e9))
        self._q: deque[tuple[int, int]] = deque()  # (recv_ns, recv_ns - capture_ns), increasing 2nd

    def reset(self) -> None:
        self._q.clear()

    @property
    def ready(self) -> bool:
        return bool(self._q)

    def min_delta_ns(self) -> int | None:
        """The window's minimum of ``recv - capture`` [ns] (None before the first sample)."""
        return self._q[0][1] if self._q else None

    def offset_ns(self) -> int | None:
        m = self.min_delta_ns()
        return None if m is None else m - self.nominal_latency_ns

    def add(self, recv_ns: int, delta_ns: int) -> None:
        q = self._q
        while q and q[-1][1] >= delta_ns:
            q.pop()
        q.append((recv_ns, delta_ns))
        limit = recv_ns - self.window_ns
        while len(q) > 1 and q[0][0] < limit:
            q.popleft()


class FrameGate:
    """The checks of the module docstring, pure logic on (frame, recv_ns): no zenoh, no clock."""

    def __init__(self, config: MocapInConfig | None = None):
        self.config = c = config or MocapInConfig()
        self.clock = CaptureClockOffset(c.offset_window_s, c.nominal_latency_s)
        self._jump_ns = int(round(c.offset_jump_s * 1e9))
        self._confirm_ns = int(round(c.jump_confirm_s * 1e9))
        self._stale_ns = int(round(c.stale_s * 1e9))
        self.last_frame_number: int | None = None
        self._suspects: list[tuple[int, int]] = []  # (recv_ns, delta_ns) of the current streak
        self.stats = MocapInStats()

    def offset_s(self) -> float | None:
        o = self.clock.offset_ns()
        return None if o is None else o * 1e-9

    def offer(self, frame: MocapFrame, recv_ns: int) -> Verdict:
        """Judge one decoded frame; counts it. ACCEPT / JUMP frames go to the loop."""
        s = self.stats
        delta = recv_ns - frame.capture_time_us * 1000
        ref = self.clock.min_delta_ns()
        if ref is not None and abs(delta - ref) > self._jump_ns:
            return self._suspect(frame, recv_ns, delta)
        self._suspects.clear()
        last = self.last_frame_number
        if last is not None and frame.frame_number <= last:
            if frame.frame_number == last:
                s.duplicate += 1
                return Verdict.DUPLICATE
            s.out_of_order += 1
            return Verdict.OUT_OF_ORDER
        self.clock.add(recv_ns, delta)
        # age on arrival = recv - (capture + offset) = delta - min + nominal latency
        age = delta - self.clock.min_delta_ns() + self.clock.nominal_latency_ns
        if age > self._stale_ns:
            s.stale += 1
            # the frame number still advances: an older frame later is out of order
            self.last_frame_number = frame.frame_number
            return Verdict.STALE
        if last is not None and frame.frame_number > last + 1:
            s.gaps += frame.frame_number - last - 1
        self.last_frame_number = frame.frame_number
        s.accepted += 1
        return Verdict.ACCEPT

    def _suspect(self, frame: MocapFrame, recv_ns: int, delta: int) -> Verdict:
        sus = self._suspects
        if sus and abs(delta - min(d for _, d in sus)) > self._jump_ns:
            sus.clear()  # not even consistent with the streak: start a new one
        sus.append((recv_ns, delta))
        if recv_ns - sus[0][0] < self._confirm_ns:
            self.stats.clock_suspect += 1
            return Verdict.CLOCK_SUSPECT
        # Confirmed: the capture clock stepped. Restart the window and the frame numbering
        # from the streak's samples (all newer than anything accepted on the old clock).
        self.clock.reset()
        for r, d in sus:
            self.clock.add(r, d)
        sus.clear()
        self.last_frame_number = frame.frame_number
        self.stats.offset_jumps += 1
        self.stats.accepted += 1
        return Verdict.JUMP


@dataclass(frozen=True)
class Drained:
    """What :meth:`MocapIn.drain` hands the loop: the frames, the offset to use, and notes
    (``(recv_ns, kind, text)``: clock jumps, first offset) for the recorder."""

    frames: tuple[ReceivedFrame, ...]
    offset_s: float | None
    clock_restarted: bool
    notes: tuple[tuple[int, str, str], ...]


_VERSION_AT = struct.Struct("<4sH")


class MocapIn:
    """The zenoh subscriber (module docstring). ``session`` is owned by the caller."""

    def __init__(self, session, config: MocapInConfig | None = None, *, clock=time.monotonic_ns,
                 on_accept=None):
        import zenoh

        self.config = c = config or MocapInConfig()
        self.key = frame_key(c.prefix)
        self.gate = FrameGate(c)
        self._clock = clock
        self._encoding = str(zenoh.Encoding(codec.ENCODING))
        self._lock = threading.Lock()
        self._pending: list[ReceivedFrame] = []
        self._notes: list[tuple[int, str, str]] = []
        self._restarted = False
        self._last_log = 0.0
        self.last_accept_ns: int | None = None
        self.last_frame: MocapFrame | None = None
        #: capture time of the newest accepted frame on the flight clock [ns] (one int: read
        #: without the lock by the loop's resume wait, :func:`app.runtime.realtime.await_fresh_mocap`)
        self.last_capture_flight_ns: int | None = None
        #: ``on_accept(frame, capture_flight_ns)`` in zenoh's thread for every accepted frame,
        #: outside the lock (the vision forwarding to the autopilot: independent of the loop)
        self._on_accept = on_accept
        #: set (with the first waiting frame's receive time) while accepted frames wait for
        #: :meth:`drain`: what wakes the control loop on a frame's arrival (RealtimeLoop ``wake``)
        self.wake = WakeSignal()
        #: SCHED_FIFO priority for the threads that deliver the samples (0: leave them), asked
        #: by each such thread on its next sample (:meth:`set_rt_priority`), and the outcome
        self._rt_priority = 0
        self._rt_threads: set[int] = set()
        self.rt_status = "off"
        self._sub = session.declare_subscriber(self.key, self._on_sample)

    # ------------------------------------------------------------------ zenoh thread
    def _on_sample(self, sample) -> None:
        recv_ns = self._clock()
        if self._rt_priority and threading.get_native_id() not in self._rt_threads:
            self._rt_threads.add(threading.get_native_id())
            self.rt_status = request_fifo(self._rt_priority)
        try:
            self.handle(str(sample.key_expr), sample.payload.to_bytes(), str(sample.encoding), recv_ns)
        except Exception:  # noqa: BLE001 - a bug here must not kill zenoh's thread silently
            LOG.exception("mocap sample handling failed")

    def handle(self, key: str, payload: bytes, encoding: str, recv_ns: int) -> Verdict | None:
        """One sample (what the zenoh callback does; public for tests without a network)."""
        with self._lock:
            s = self.gate.stats
            s.received += 1
            if key != self.key:
                s.wrong_key += 1
                self._complain(f"mocap sample on {key!r}, expected {self.key!r}")
                return None
            if len(payload) >= _VERSION_AT.size:
                magic, version = _VERSION_AT.unpack_from(payload, 0)
                if magic == codec.MAGIC and version != codec.SCHEMA_VERSION:
                    s.wrong_schema += 1
                    self._complain(f"mocap schema version {version}, this app reads {codec.SCHEMA_VERSION}")
                    return None
            if encoding != self._encoding:
                s.wrong_encoding += 1
                self._complain(f"mocap sample encoding {encoding!r}, expected {codec.ENCODING!r}")
                return None
            try:
                frame = codec.decode_frame(payload)
            except codec.CodecError as e:
                s.malformed += 1
                self._complain(f"malformed mocap payload: {e}")
                return None
            v = self.gate.offer(frame, recv_ns)
            accepted = v in (Verdict.ACCEPT, Verdict.JUMP)
            if accepted:
                if v is Verdict.JUMP:
                    self._restarted = True
                    self._pending.clear()  # frames on the old clock must not follow the new ones
                    self._notes.append((recv_ns, "mocap_clock_jump",
                                        f"capture clock stepped (QTM restarted?): offset now "
                                        f"{self.gate.offset_s():.6f} s, frame numbers restart at {frame.frame_number}"))
                elif self.last_accept_ns is None:
                    self._notes.append((recv_ns, "mocap_clock",
                                        f"first mocap frame {frame.frame_number}: capture clock offset "
                                        f"{self.gate.offset_s():.6f} s"))
                if len(self._pending) >= self.config.max_pending:
                    self._pending.pop(0)
                    s.overflow += 1
                self._pending.append(ReceivedFrame(frame, recv_ns))
                self.wake.set(recv_ns)
                self.last_accept_ns = recv_ns
                self.last_frame = frame
                off = self.gate.clock.offset_ns()
                self.last_capture_flight_ns = frame.capture_time_us * 1000 + off
        if accepted and self._on_accept is not None:
            self._on_accept(frame, frame.capture_time_us * 1000 + off)
        return v

    def _complain(self, msg: str) -> None:
        self.gate.stats.last_error = msg
        now = time.monotonic()
        if now - self._last_log > 1.0:
            self._last_log = now
            LOG.warning(msg)

    def set_rt_priority(self, priority: int) -> None:
        """Zenoh's thread(s) delivering the samples become SCHED_FIFO at ``priority`` (1..99),
        each on its next sample; :attr:`rt_status` tells what became of the newest request."""
        if isinstance(priority, bool) or not isinstance(priority, int) or not 0 <= priority <= 99:
            raise ValueError(f"MocapIn rt priority must be an int in 0..99, got {priority!r}")
        self._rt_threads = set()
        self._rt_priority = priority

    # ------------------------------------------------------------------ loop side
    def drain(self) -> Drained:
        """Every frame accepted since the last call, in arrival order (O(1) under the lock)."""
        with self._lock:
            frames, self._pending = self._pending, []
            notes, self._notes = self._notes, []
            restarted, self._restarted = self._restarted, False
            off = self.gate.clock.offset_ns()
            self.wake.clear()
        return Drained(tuple(frames), None if off is None else off * 1e-9, restarted, tuple(notes))

    def stats(self) -> MocapInStats:
        with self._lock:
            return dataclasses.replace(self.gate.stats)

    def age_s(self, now_ns: int) -> float:
        """Time since the last accepted frame arrived [s] (inf before the first)."""
        last = self.last_accept_ns
        return math.inf if last is None else (now_ns - last) * 1e-9

    def newest_age_s(self, now_ns: int) -> float:
        """Age of the newest accepted frame's capture on the flight clock [s] (inf before the
        first): what the estimator's vehicle timeout measures once that frame is fused."""
        c = self.last_capture_flight_ns
        return math.inf if c is None else (now_ns - c) * 1e-9

    def close(self) -> None:
        try:
            self._sub.undeclare()
        except Exception:  # noqa: BLE001 - session already closed
            pass
