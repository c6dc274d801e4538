"""Mocap in: the bridge's zenoh frames -> every frame since the last tick, in order, checked.

A zenoh subscriber on ``<prefix>/mocap/frame`` (:mod:`slung_wire.keys`) decodes each sample
with :mod:`slung_wire.codec` in zenoh's callback thread, stamps its receive time on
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

Sources (:class:`SourceTracker`). Every project publisher puts its frames with zenoh's source
info, its publisher id and a per-publisher sequence (:mod:`slung_wire.sources`); a frame
without one comes from an "unidentified" publisher. The intake takes frames from one publisher
at a time, the first it heard (or the one that followed it after it had been silent for
``source_overlap_s``: a restarted bridge); frames from any other are dropped
(``other_source``). Beyond that, these are not one stream, and the intake says so once, latched,
in :attr:`MocapIn.conflict` ("two mocap sources on PREFIX: ..." naming both and what each sends),
an error in the log and a ``mocap_sources`` note:

* another publisher's frame while the one taken has sent within ``source_overlap_s`` (a second
  bridge, a replay tool, a publisher with the vehicle elsewhere); from then on the frames stay
  the first publisher's, whatever becomes of it;
* the publisher taken repeats or goes back in its sequence (``sequence_back``, dropped): a second
  publisher using its id, or a replay of its recorded samples (a publisher's sequence only grows;
  a restarted bridge is a new id);
* unidentified publishers only: ``interleave_count`` frames within ``source_overlap_s`` more than
  ``interleave_frames`` frame numbers behind the newest while their capture stamps are on the
  same clock (not a QTM restart: that steps the clock), or with the newest frame's number and
  another pose: two streams interleaving (a replay of recorded frames with fresh stamps).

A QTM restart is not a second source: the bridge's publisher and sequence go on, the frame
numbers and the capture clock restart and the clock-jump handling above rides through it; the
frames of one publisher swapped or repeated by QTM are the gate's (``out_of_order``,
``duplicate``), not a second source. The app refuses to arm with a conflict and, in flight, its
supervisor lands naming it (:mod:`app.runtime.app`); the frames of the publisher taken keep
flowing meanwhile, the other's never reach the estimator or the autopilot.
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

from slung_wire.mocap_types import ROLE_VEHICLE, MocapFrame
from app.core.validation import check_number
from app.plumbing.deadline import WakeSignal
from app.plumbing.rtsched import request_fifo
from app.core.loop import ReceivedFrame
from slung_wire import codec
from slung_wire.keys import DEFAULT_PREFIX, frame_key
from slung_wire.sources import sample_source, sn_step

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
    #: another publisher heard within this of the taken one's last frame is a second source; the
    #: taken one silent for longer, the other is taken instead (a restarted bridge)
    source_overlap_s: float = 0.5
    #: unidentified publishers: frames more than this many frame numbers behind the newest, with
    #: stamps on the same clock, are another stream's (QTM swapping a pair is 1 behind) ...
    interleave_frames: int = 3
    #: ... when this many arrive within ``source_overlap_s``
    interleave_count: int = 3

    def __post_init__(self) -> None:
        frame_key(self.prefix)  # validates the prefix, naming it
        check_number("MocapInConfig.nominal_latency_s", self.nominal_latency_s, lo=0.0, lo_open=False)
        for k in ("offset_window_s", "offset_jump_s", "jump_confirm_s", "stale_s", "source_overlap_s"):
            check_number(f"MocapInConfig.{k}", getattr(self, k), lo=0.0)
        for k in ("interleave_frames", "interleave_count"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"MocapInConfig.{k} must be an int >= 1, got {v!r}")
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
    other_source: int = 0      # frames of a publisher other than the one taken (SourceTracker)
    sequence_back: int = 0     # the taken publisher's sequence repeated or went back
    sequence_gaps: int = 0     # sequence numbers skipped by the taken publisher (lost on zenoh)
    sources: int = 0           # publishers heard (an unidentified one counts once)
    last_error: str = ""

    def dropped(self) -> int:
        return (self.wrong_key + self.wrong_encoding + self.wrong_schema + self.malformed + self.duplicate
                + self.out_of_order + self.stale + self.clock_suspect + self.other_source + self.sequence_back)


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
        min_delta = self.clock.min_delta_ns()
        assert min_delta is not None  # a sample was just added
        age = delta - min_delta + self.clock.nominal_latency_ns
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


UNIDENTIFIED = "an unidentified publisher (no zenoh source info)"
#: publishers remembered; more are refused together as one (a flood of ids must not grow memory)
MAX_SOURCES = 16
_OVERFLOW = "(more publishers)"


def _pose_text(frame: MocapFrame | None) -> str:
    """``frame N, vehicle at (x, y, z) m``: what a publisher sends, for the operator."""
    if frame is None:
        return "no frame"
    v = frame.body(ROLE_VEHICLE)
    if v is None:
        return f"frame {frame.frame_number}, no vehicle body"
    if not v.tracked:
        return f"frame {frame.frame_number}, vehicle not tracked"
    x, y, z = v.pos_world_m
    return f"frame {frame.frame_number}, vehicle at ({x:.3f}, {y:.3f}, {z:.3f}) m"


def _vehicle_distance(a: MocapFrame | None, b: MocapFrame | None) -> float:
    va = a.body(ROLE_VEHICLE) if a is not None else None
    vb = b.body(ROLE_VEHICLE) if b is not None else None
    if va is None or vb is None or not (va.tracked and vb.tracked):
        return math.nan
    return math.dist(va.pos_world_m, vb.pos_world_m)


@dataclass
class MocapSource:
    """One publisher heard on the frame key (``id`` None: unidentified)."""

    id: str | None
    first_ns: int
    last_ns: int
    frames: int = 0
    refused: int = 0
    last_sn: int | None = None
    frame: MocapFrame | None = None   # its newest frame

    @property
    def label(self) -> str:
        return UNIDENTIFIED if self.id is None else f"publisher {self.id}"

    def describe(self, role: str = "") -> str:
        """``publisher ID (role, N frames at ~R Hz, newest frame K, vehicle at (x, y, z) m)``."""
        span_s = (self.last_ns - self.first_ns) * 1e-9
        rate = f" at {(self.frames - 1) / span_s:.0f} Hz" if self.frames > 1 and span_s >= 0.2 else ""
        return (f"{self.label} ({role + ', ' if role else ''}{self.frames} frame{'s' if self.frames != 1 else ''}"
                f"{rate}, newest {_pose_text(self.frame)})")


class SourceTracker:
    """Which publisher the intake takes frames from, and when two are on the key (module
    docstring, "Sources"). Pure logic on (source, frame, recv_ns): no zenoh, no clock."""

    def __init__(self, config: MocapInConfig | None = None):
        self.config = c = config or MocapInConfig()
        self._overlap_ns = int(round(c.source_overlap_s * 1e9))
        self.sources: dict[str | None, MocapSource] = {}
        self.current: MocapSource | None = None
        #: the first "two mocap sources on PREFIX: ..." reason (latched), None while one source
        self.conflict: str | None = None
        self.conflict_ns: int | None = None
        #: ``(recv_ns, kind, text)`` for the recorder, taken by the caller
        self.notes: list[tuple[int, str, str]] = []
        self.sequence_gaps = 0
        self._hints: deque[int] = deque()

    def _flag(self, recv_ns: int, detail: str) -> None:
        if self.conflict is not None:
            return
        self.conflict = f"two mocap sources on {self.config.prefix}: {detail}"
        self.conflict_ns = recv_ns
        self.notes.append((recv_ns, "mocap_sources", self.conflict))
        LOG.error(self.conflict)

    def offer(self, source: tuple[str, int] | None, frame: MocapFrame, recv_ns: int) -> str | None:
        """Judge one decoded frame's publisher: None to pass it on to the gate, or the name of
        the drop counter (``other_source``, ``sequence_back``)."""
        sid, sn = (None, None) if source is None else source
        src = self.sources.get(sid)
        if src is None:
            if len(self.sources) >= MAX_SOURCES:
                sid = _OVERFLOW
                src = self.sources.get(sid)
            if src is None:
                src = self.sources[sid] = MocapSource(sid, recv_ns, recv_ns)
        src.frames += 1
        cur = self.current
        if cur is None:
            self.current = cur = src
            self.notes.append((recv_ns, "mocap_source", f"mocap frames taken from {src.label}"))
        elif src is not cur:
            silent_ns = recv_ns - cur.last_ns
            # after a conflict the frames stay the first publisher's: the other may be the rogue
            if silent_ns <= self._overlap_ns or sid == _OVERFLOW or self.conflict is not None:
                src.last_ns, src.frame = recv_ns, frame
                src.refused += 1
                d = _vehicle_distance(cur.frame, frame)
                self._flag(recv_ns, f"{cur.describe('taken')} and {src.describe('refused')}"
                           + (f": vehicles {d:.3f} m apart" if math.isfinite(d) else ""))
                return "other_source"
            self.notes.append((recv_ns, "mocap_source", f"mocap source changed: {cur.label} silent for "
                               f"{silent_ns * 1e-9:.3f} s, frames now taken from {src.label}"))
            LOG.warning("mocap source changed: %s silent for %.3f s, frames now taken from %s",
                        cur.label, silent_ns * 1e-9, src.label)
            self.current = cur = src
        if sn is not None:
            last = src.last_sn
            if last is not None:
                step = sn_step(last, sn)
                if step <= 0:
                    src.refused += 1
                    before = src.frame
                    src.last_ns = recv_ns
                    d = _vehicle_distance(before, frame)
                    self._flag(recv_ns, f"{src.label} sent sequence number {sn} after {last} "
                               f"({'repeated' if step == 0 else 'went back'}): a second publisher with its id, or a "
                               f"replay of its samples; the sequence in use sends {_pose_text(before)}, the other "
                               f"{_pose_text(frame)}" + (f": vehicles {d:.3f} m apart" if math.isfinite(d) else ""))
                    return "sequence_back"
                self.sequence_gaps += step - 1
            src.last_sn = sn
        src.last_ns, src.frame = recv_ns, frame
        return None

    def interleaved(self, frame: MocapFrame, newest: MocapFrame | None, behind: int, recv_ns: int) -> None:
        """An unidentified publisher's frame the gate dropped with its stamp on the flight
        clock: ``behind`` frame numbers behind the newest accepted one (0: the same number).
        Counted when it cannot be the same stream (module docstring); flags after
        ``interleave_count`` within ``source_overlap_s``."""
        c = self.config
        if behind == 0:
            if newest is None or newest.frame_number != frame.frame_number:
                return  # the repeat of a frame dropped as stale: nothing to compare it with
            d = _vehicle_distance(frame, newest)
            if not (math.isfinite(d) and d > 1e-3):
                return  # a repeated frame (QTM or the network sent it twice): the same stream
        elif behind <= c.interleave_frames:
            return
        h = self._hints
        h.append(recv_ns)
        while h and recv_ns - h[0] > self._overlap_ns:
            h.popleft()
        if len(h) >= c.interleave_count:
            d = _vehicle_distance(frame, newest)
            self._flag(recv_ns, f"{UNIDENTIFIED} interleaves another stream: {_pose_text(frame)} arrived after "
                       f"{_pose_text(newest)} with its capture stamp on the same clock ({len(h)} such frames in "
                       f"{c.source_overlap_s:g} s; not a QTM restart, which steps the clock)"
                       + (f": vehicles {d:.3f} m apart" if math.isfinite(d) else "")
                       + "; a second publisher, or a replay of recorded frames with fresh stamps")

    def summary(self) -> str:
        """Every publisher heard, the one taken first."""
        cur = self.current
        if cur is None:
            return "none heard"
        others = [s for s in self.sources.values() if s is not cur]
        parts = [cur.describe("taken")] + [s.describe("refused") for s in others]
        return (f"{len(self.sources)} publishers: " if others else "one: ") + "; ".join(parts)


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
        self.sources = SourceTracker(c)
        self._clock = clock
        self._encoding = str(zenoh.Encoding(codec.ENCODING))
        self._lock = threading.Lock()
        self._pending: list[ReceivedFrame] = []
        self._notes: list[tuple[int, str, str]] = []
        self._restarted = False
        self._last_log = 0.0
        self.last_accept_ns: int | None = None
        self.last_frame: MocapFrame | None = None
        #: "two mocap sources on PREFIX: ..." once a second publisher (or a replay) was seen on
        #: the key (latched; :class:`SourceTracker`), None until then. One reference: read
        #: without the lock by the app (pre-flight, the flight's watch)
        self.conflict: str | None = None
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
            self.handle(str(sample.key_expr), sample.payload.to_bytes(), str(sample.encoding), recv_ns,
                        sample_source(sample))
        except Exception:  # a bug here must not kill zenoh's thread silently
            LOG.exception("mocap sample handling failed")

    def handle(self, key: str, payload: bytes, encoding: str, recv_ns: int,
               source: tuple[str, int] | None = None) -> Verdict | None:
        """One sample (what the zenoh callback does; public for tests without a network);
        ``source`` its publisher's ``(id, sequence number)`` (:func:`slung_wire.sources.sample_source`),
        None when it carries none. None is returned for a sample dropped before the gate."""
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
            tracker = self.sources
            n_sources = len(tracker.sources)
            refused = tracker.offer(source, frame, recv_ns)
            if len(tracker.sources) != n_sources:
                s.sources = len(tracker.sources)
            if refused is not None:
                setattr(s, refused, getattr(s, refused) + 1)
            else:
                last_n = self.gate.last_frame_number
                v = self.gate.offer(frame, recv_ns)
                if source is None and last_n is not None and v in (Verdict.OUT_OF_ORDER, Verdict.DUPLICATE):
                    tracker.interleaved(frame, self.last_frame, last_n - frame.frame_number, recv_ns)
                s.sequence_gaps = tracker.sequence_gaps
            if tracker.notes:
                self._notes.extend(tracker.notes)
                tracker.notes.clear()
                if tracker.conflict is not None:
                    self.conflict = tracker.conflict
                    s.last_error = tracker.conflict
            if refused is not None:
                return None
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
                assert off is not None  # the gate accepted a frame: its clock has a sample
                self.last_capture_flight_ns = capture_flight_ns = frame.capture_time_us * 1000 + off
        if accepted and self._on_accept is not None:
            self._on_accept(frame, capture_flight_ns)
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

    def sources_summary(self) -> str:
        """The publishers heard on the key (the pre-flight's row), the one taken first."""
        with self._lock:
            return self.sources.summary()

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
        except Exception as e:  # noqa: BLE001 - session already closed: nothing left to undeclare
            LOG.debug("mocap subscriber undeclare: %s", e)
