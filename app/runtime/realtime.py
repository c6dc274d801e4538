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

:attr:`RealtimeLoop.last_tick_ns` is the supervisor's view of the loop: the end of the last
completed tick on ``time.monotonic_ns()``. ``tick_hook`` (tests only) runs inside every tick.
"""

from __future__ import annotations

import logging
import threading
from array import array
import time
from typing import Callable

import numpy as np

from app.core.validation import check_number
from app.plumbing.deadline import DeadlineSchedule
from app.plumbing.stats import percentiles
from app.runtime.loop import FlightLoop

LOG = logging.getLogger("app.runtime.realtime")


class RealtimeLoop:
    """Runs :meth:`FlightLoop.tick` at ``rate_hz`` on its own thread (module docstring).

    ``mocap`` needs ``drain()`` (:class:`app.runtime.mocap_in.MocapIn`); ``recorder`` gets the
    mocap notes and, once a second, the ``loop`` and ``mocap_clock`` telemetry."""

    def __init__(self, flight_loop: FlightLoop, mocap, rate_hz: float = 250.0, *, recorder=None,
                 tick_hook: Callable[[int], None] | None = None, spin_ns: int = 200_000,
                 clock: Callable[[], int] = time.monotonic_ns, mocap_stats: Callable[[], object] | None = None):
        check_number("rate_hz", rate_hz, lo=100.0, hi=500.0, lo_open=False)
        self.flight_loop = flight_loop
        self.mocap = mocap
        self.rate_hz = float(rate_hz)
        self.period_ns = int(round(1e9 / rate_hz))
        self.recorder = recorder
        self.tick_hook = tick_hook
        self._spin_ns = spin_ns
        self._clock = clock
        self._mocap_stats = mocap_stats
        self.schedule: DeadlineSchedule | None = None
        self.abort = False            # the flight computer's abort input (operator, supervisor)
        self.last_tick_ns: int | None = None
        # 8 bytes a tick (a list of ints costs 36): 2 kB/s at 250 Hz, capped at 1e6 ticks
        self.tick_start_ns: array = array("q")
        self.error: BaseException | None = None
        self.offset_s: float | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="control-loop", daemon=True)
        self._next_log_ns = 0

    def start(self) -> "RealtimeLoop":
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout_s)

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def _run(self) -> None:
        self.schedule = sch = DeadlineSchedule(self.period_ns, spin_ns=self._spin_ns, clock=self._clock)
        try:
            while not self._stop.is_set():
                sch.wait()
                now = self._clock()
                if len(self.tick_start_ns) < 1_000_000:
                    self.tick_start_ns.append(now)
                self._tick(now)
                sch.done()
                self.last_tick_ns = self._clock()
        except BaseException as exc:  # noqa: BLE001 - the supervisor sees it and fails safe
            self.error = exc
            LOG.exception("control loop died")

    def _tick(self, now: int) -> None:
        d = self.mocap.drain()
        est = self.flight_loop.computer.estimator
        if d.offset_s is not None and (d.offset_s != self.offset_s or d.clock_restarted):
            # a change the estimator tells apart: a better estimate of the same clock, or a
            # new capture clock (QTM restarted), whose frame numbering it restarts itself
            est.set_capture_clock_offset(d.offset_s)
            self.offset_s = d.offset_s
        rec = self.recorder
        if rec is not None:
            for t, kind, text in d.notes:
                rec.event(t, kind, text, "warning" if kind == "mocap_clock_jump" else "info")
        if self.tick_hook is not None:
            self.tick_hook(now)
        self.flight_loop.tick(now, d.frames, self.abort)
        if rec is not None and now >= self._next_log_ns:
            self._next_log_ns = now + 1_000_000_000
            st = self.schedule.stats
            rec.telemetry(now, "loop", {"ticks": st.ticks, "overruns": st.misses, "resyncs": st.resyncs,
                                        "max_late_ms": st.max_late_ns * 1e-6, "rate_hz": self.rate_hz})
            if self.offset_s is not None:
                data = {"capture_clock_offset_s": self.offset_s}
                if self._mocap_stats is not None:
                    data.update({k: v for k, v in self._mocap_stats().__dict__.items() if isinstance(v, int)})
                rec.telemetry(now, "mocap_clock", data)

    def figures(self) -> dict:
        """Tick timing: ticks, overruns, work p50/p99 [us], period jitter p99 [ms] (at exit)."""
        sch = self.schedule
        if sch is None:
            return {"ticks": 0, "overruns": 0}
        work = np.asarray(sch.work_ns, dtype=float) * 1e-3
        starts = np.asarray(self.tick_start_ns, dtype=np.int64)
        ran = self.flight_loop.counters.ticks
        # the schedule books the periods skipped at a re-anchoring as ticks (and misses) too
        out = {"ticks": ran, "skipped_ticks": max(sch.stats.ticks - ran, 0), "overruns": sch.stats.misses,
               "resyncs": sch.stats.resyncs, "rate_hz": self.rate_hz}
        if work.size:
            w = percentiles(work, (50, 99))
            out.update(tick_work_p50_us=w["p50"], tick_work_p99_us=w["p99"], tick_work_max_us=float(work.max()))
        if starts.size > 2:
            per = np.diff(starts) * 1e-6
            jit = np.abs(per - self.period_ns * 1e-6)
            out.update(period_jitter_p99_ms=percentiles(jit, (99,))["p99"], period_max_ms=float(per.max()))
            late = np.asarray(sch.late_ns, dtype=float) * 1e-6
            out.update(wake_late_p99_ms=percentiles(late, (99,))["p99"])
        return out
