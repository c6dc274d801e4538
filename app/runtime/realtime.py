"""The fixed-rate control loop: its own thread on a monotonic deadline schedule.

Each tick (``rate_hz``, 250 Hz by default, 100-500 Hz)::

    frames = mocap.drain()            every frame accepted since the last tick, in order
    (capture clock offset -> estimator, notes -> recorder)
    FlightLoop.tick(now, frames)      FlightComputer.step -> link.send_setpoint (mailbox)
                                       -> actions (handed to asyncio) -> recorder (queued)

The tick runs on a thread of its own, not on the asyncio loop: telemetry, action results and
the supervisor run there and must not delay a tick, and a tick must not wait for them. Every
call a tick makes returns at once (the link's mailboxes, the recorder's queue), so a tick never
waits on the network or the disk. The schedule is :class:`app.plumbing.deadline.DeadlineSchedule`
(``t0 + k * period``, overruns counted as misses, re-anchored after a long stall).

Tick on the frame (``wake``: :attr:`app.runtime.mocap_in.MocapIn.wake`, the app's default): the
QTM frames and the fixed-rate grid are not aligned (200 Hz frames on a 250 Hz grid), so on a
fixed grid a frame waits 0-4 ms for the next tick. A woken schedule starts the tick when a frame
is accepted instead (at most one tick per ``min_gap_ns``, an eighth of the period by default), and at
the fixed-rate deadline ``previous tick's due time + period`` when no frame came: without
mocap the loop still ticks at ``rate_hz`` (the estimator's timeouts and the phase machine's
failsafes run), and a stalled loop still stops ticking (the supervisor's ``last_tick_ns``).
With frames slower than the rate the loop ticks at both (200 Hz frames, 250 Hz: a frame tick
and a deadline tick each 5 ms); every gap between ticks stays <= period (plus wake-up lateness).
The period jitter figure is then the lateness of each tick's start behind its due time (the
frame's arrival or the deadline), which on a fixed grid is the same thing.

After a loop gap (the process stopped or starved for longer than ``resume_gap_s``) the first
tick would see only the frames zenoh's thread had handled before the loop thread woke: the
newest one from before the gap, as old as the gap, and the estimator's vehicle timeout (0.1 s)
would land a vehicle whose fresh frames are a few milliseconds away (the frames queued during
the gap arrive at once, the older ones dropped as stale). So after such a gap, when the newest
accepted frame is older than ``resume_fresh_s`` but was fresh when the gap began (older than
that, mocap itself stalled: no wait), the tick first waits (polling, at most
``resume_wait_max_s``, and gap + wait at most ``resume_budget_s``, inside the supervisor's
stall bound) for a fresh frame
(:func:`await_fresh_mocap`). It never makes up freshness: if none comes, the tick runs on what
there is and the estimator declares the pose lost on its own timeout, as before.

:attr:`RealtimeLoop.last_tick_ns` is the supervisor's view of the loop: the end of the last
completed tick on ``time.monotonic_ns()``. ``tick_hook`` (tests only) runs inside every tick.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import numpy as np

from app.core.validation import check_number
from app.plumbing.deadline import DeadlineSchedule, WakeSignal
from app.plumbing.gc_watch import GcPauses
from app.plumbing.rtsched import request_fifo
from app.plumbing.stats import Int64Ring, percentiles
from app.plumbing.threadname import name_os_thread
from app.core.loop import FlightLoop

LOG = logging.getLogger("app.runtime.realtime")


def await_fresh_mocap(start_ns: int, age_s: Callable[[int], float], clock: Callable[[], int],
                      sleep: Callable[[float], None], fresh_s: float, max_wait_s: float,
                      poll_s: float = 0.0005) -> int:
    """Wait until ``age_s(now) <= fresh_s`` or ``max_wait_s`` after ``start_ns``; returns the
    time [ns, ``clock``] it stopped waiting (the tick's time). ``age_s`` is the newest accepted
    mocap frame's capture age (:meth:`app.runtime.mocap_in.MocapIn.newest_age_s`)."""
    deadline = start_ns + int(round(max_wait_s * 1e9))
    now = start_ns
    while age_s(now) > fresh_s and now < deadline:
        sleep(poll_s)  # releases the GIL: zenoh's thread handles the queued samples meanwhile
        now = clock()
    return now


class RealtimeLoop:
    """Runs :meth:`FlightLoop.tick` at ``rate_hz`` on its own thread (module docstring).

    ``mocap`` needs ``drain()`` (:class:`app.runtime.mocap_in.MocapIn`); ``recorder`` gets the
    mocap notes and, once a second, the ``loop`` and ``mocap_clock`` telemetry."""

    def __init__(self, flight_loop: FlightLoop, mocap, rate_hz: float = 250.0, *, recorder=None,
                 tick_hook: Callable[[int], None] | None = None, spin_ns: int = 200_000,
                 clock: Callable[[], int] = time.monotonic_ns, mocap_stats: Callable[[], object] | None = None,
                 mocap_age_s: Callable[[int], float] | None = None, resume_gap_s: float = 0.05,
                 resume_fresh_s: float = 0.05, resume_wait_max_s: float = 0.03, resume_budget_s: float = 0.23,
                 sleep: Callable[[float], None] = time.sleep, wake: WakeSignal | None = None,
                 min_gap_ns: int | None = None, gc_pauses: GcPauses | None = None, rt_priority: int = 0):
        check_number("rate_hz", rate_hz, lo=100.0, hi=500.0, lo_open=False)
        for k, v in (("resume_gap_s", resume_gap_s), ("resume_fresh_s", resume_fresh_s),
                     ("resume_wait_max_s", resume_wait_max_s), ("resume_budget_s", resume_budget_s)):
            check_number(f"RealtimeLoop.{k}", v, lo=0.0)
        #: the module docstring's resume wait (None: no wait, e.g. a replayed mocap source)
        self._mocap_age_s = mocap_age_s
        self._resume_gap_ns = int(round(resume_gap_s * 1e9))
        self.resume_fresh_s = float(resume_fresh_s)
        self.resume_wait_max_s = float(resume_wait_max_s)
        self.resume_budget_s = float(resume_budget_s)
        self._sleep = sleep
        self.resumes = 0              # gaps after which the tick waited for fresh mocap
        self.resume_wait_max_ms = 0.0
        self.flight_loop = flight_loop
        self.mocap = mocap
        self.rate_hz = float(rate_hz)
        self.period_ns = int(round(1e9 / rate_hz))
        self.recorder = recorder
        self.tick_hook = tick_hook
        self._spin_ns = spin_ns
        self._clock = clock
        self._mocap_stats = mocap_stats
        self._wake = wake
        self._min_gap_ns = min_gap_ns
        #: the process's garbage-collection timer: its figures go into the ``loop`` telemetry and
        #: each pause >= its ``note_ms`` becomes a ``gc_pause`` event (once a second, on this thread)
        self.gc_pauses = gc_pauses
        self._gc_noted = 0
        #: SCHED_FIFO priority the loop thread asks for when it starts (0: normal priority) and
        #: what became of it (:func:`app.plumbing.rtsched.request_fifo`: a refusal is reported
        #: here and the loop runs at normal priority)
        if isinstance(rt_priority, bool) or not isinstance(rt_priority, int) or not 0 <= rt_priority <= 99:
            raise ValueError(f"RealtimeLoop.rt_priority must be an int in 0..99, got {rt_priority!r}")
        self.rt_priority = rt_priority
        self.rt_status = "off"
        self._rt_ready = threading.Event()
        self.schedule: DeadlineSchedule | None = None
        self.abort: bool | str = False  # the flight computer's abort input: True (operator) or a reason
        self.last_tick_ns: int | None = None
        # the newest 2**20 tick starts (70 min at 250 Hz), in a buffer allocated here: a long
        # flight's memory does not grow with its ticks
        self.tick_start_ns = Int64Ring()
        self.error: BaseException | None = None
        self.offset_s: float | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="control-loop", daemon=True)
        self._next_log_ns = 0

    def start(self) -> RealtimeLoop:
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout_s)

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def wait_started(self, timeout_s: float = 1.0) -> bool:
        """True once the loop thread has set its scheduling (:attr:`rt_status` is final)."""
        return self._rt_ready.wait(timeout_s)

    def _run(self) -> None:
        name_os_thread()
        self.rt_status = request_fifo(self.rt_priority)
        self._rt_ready.set()
        self.schedule = sch = DeadlineSchedule(self.period_ns, spin_ns=self._spin_ns, clock=self._clock,
                                               sleep=self._sleep, wake=self._wake, min_gap_ns=self._min_gap_ns)
        try:
            prev = None
            while not self._stop.is_set():
                sch.wait()
                now = self._clock()
                if prev is not None and now - prev > self._resume_gap_ns:
                    now = self._resume(now, now - prev)
                prev = now
                self.tick_start_ns.append(now)
                self._tick(now)
                sch.done()
                self.last_tick_ns = self._clock()
        except BaseException as exc:  # the supervisor sees it and fails safe
            self.error = exc
            LOG.exception("control loop died")

    def _resume(self, now: int, gap_ns: int) -> int:
        age = self._mocap_age_s
        if age is None:
            return now
        age0, gap_s = age(now), gap_ns * 1e-9
        # only when the frames were fresh up to the gap (they are queued behind it); mocap
        # already late before the gap is not waited for (the bridge or the network stalled)
        if age0 <= self.resume_fresh_s or age0 > gap_s + self.resume_fresh_s:
            return now
        # and never past the supervisor's stall bound: gap + wait <= resume_budget_s
        max_wait_s = min(self.resume_wait_max_s, self.resume_budget_s - gap_s)
        if max_wait_s <= 0.0:
            return now
        t = await_fresh_mocap(now, age, self._clock, self._sleep, self.resume_fresh_s, max_wait_s)
        self.resumes += 1
        waited_ms = (t - now) * 1e-6
        self.resume_wait_max_ms = max(self.resume_wait_max_ms, waited_ms)
        msg = (f"loop resumed after a {gap_ns * 1e-6:.0f} ms gap with mocap {age0 * 1e3:.0f} ms old: waited "
               f"{waited_ms:.1f} ms, newest frame now {age(t) * 1e3:.0f} ms old")
        LOG.warning(msg)
        if self.recorder is not None:
            self.recorder.event(t, "loop_resume", msg, "warning")
        return t

    def _tick(self, now: int) -> None:
        d = self.mocap.drain()
        new_offset_s = None
        if d.offset_s is not None and (d.offset_s != self.offset_s or d.clock_restarted):
            # a change the estimator tells apart: a better estimate of the same clock, or a
            # new capture clock (QTM restarted), whose frame numbering it restarts itself;
            # the loop applies it before the step and records it with the tick (/tick)
            new_offset_s = d.offset_s
            self.offset_s = d.offset_s
        rec = self.recorder
        if rec is not None:
            for t, kind, text in d.notes:
                rec.event(t, kind, text, "warning" if kind == "mocap_clock_jump" else "info")
        if self.tick_hook is not None:
            self.tick_hook(now)
        sch = self.schedule
        # what started this tick, into /tick: a frame or the fallback deadline (woken), or the grid
        cause = ("frame" if sch.woke_on_signal else "deadline") if sch is not None and sch.woken else "grid"
        self.flight_loop.tick(now, d.frames, self.abort, capture_clock_offset_s=new_offset_s, cause=cause)
        if rec is not None and sch is not None and now >= self._next_log_ns:
            self._next_log_ns = now + 1_000_000_000
            st = sch.stats
            data = {"ticks": st.ticks, "overruns": st.misses, "resyncs": st.resyncs,
                    "max_late_ms": st.max_late_ns * 1e-6, "rate_hz": self.rate_hz}
            gcp = self.gc_pauses
            if gcp is not None:
                data.update(gcp.figures())
                new = gcp.long_total - self._gc_noted
                if new > 0:
                    for t_ns, gen, ms in list(gcp.long)[-min(new, len(gcp.long)):]:
                        rec.event(t_ns, "gc_pause", f"garbage collection (generation {gen}) stopped every "
                                  f"thread for {ms:.1f} ms", "warning")
                    self._gc_noted = gcp.long_total
            rec.telemetry(now, "loop", data)
            if self.offset_s is not None:
                data = {"capture_clock_offset_s": self.offset_s}
                if self._mocap_stats is not None:
                    data.update({k: v for k, v in self._mocap_stats().__dict__.items() if isinstance(v, int)})
                rec.telemetry(now, "mocap_clock", data)

    def figures(self) -> dict:
        """Tick timing: ticks, overruns, work p50/p99 [us], period jitter p99 [ms], ``run_s`` the
        time from the first tick to the last [s] (at exit)."""
        sch = self.schedule
        if sch is None:
            return {"ticks": 0, "overruns": 0, "rt_priority": self.rt_status}
        work = np.asarray(sch.work_ns, dtype=float) * 1e-3
        starts = np.asarray(self.tick_start_ns, dtype=np.int64)
        ran = self.flight_loop.counters.ticks
        # the schedule books the periods skipped at a re-anchoring as ticks (and misses) too
        out = {"ticks": ran, "skipped_ticks": max(sch.stats.ticks - ran, 0), "overruns": sch.stats.misses,
               "resyncs": sch.stats.resyncs, "rate_hz": self.rate_hz, "resumes": self.resumes,
               "resume_wait_max_ms": self.resume_wait_max_ms, "tick_on_frame": sch.woken,
               "frame_ticks": sch.stats.woken, "rt_priority": self.rt_status}
        # the first overruns (at most 100): when, and whether the tick woke late or worked long
        # (one entry per tick in each ring, in order, while none has wrapped)
        at = []
        rings = (self.tick_start_ns, sch.late_ns, sch.work_ns)
        if all(r.total <= r.capacity for r in rings) and starts.size:
            late_a = np.asarray(sch.late_ns)
            work_a = np.asarray(sch.work_ns)
            for k in sch.stats.first_miss_ticks:
                if 0 <= k < min(starts.size, late_a.size, work_a.size):
                    at.append([round(float(starts[k] - starts[0]) * 1e-9, 4), round(float(late_a[k]) * 1e-6, 3),
                               round(float(work_a[k]) * 1e-6, 3)])
        out["overruns_t_s_late_ms_work_ms"] = at  # since the first tick; its late start; its work
        if work.size:
            w = percentiles(work, (50, 99))
            out.update(tick_work_p50_us=w["p50"], tick_work_p99_us=w["p99"], tick_work_max_us=float(work.max()))
        if starts.size > 2:
            per = np.diff(starts) * 1e-6
            late = np.asarray(sch.late_ns, dtype=float) * 1e-6
            # fixed grid: |period - 1/rate|; woken: each start behind its due time (docstring)
            jit = late if sch.woken else np.abs(per - self.period_ns * 1e-6)
            out.update(period_jitter_p99_ms=percentiles(jit, (99,))["p99"], period_max_ms=float(per.max()),
                       period_p99_ms=percentiles(per, (99,))["p99"])
            out.update(wake_late_p99_ms=percentiles(late, (99,))["p99"], run_s=float(starts[-1] - starts[0]) * 1e-9)
        return out
