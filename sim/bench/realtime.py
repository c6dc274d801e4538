"""Real-time execution of the simulator: the physics thread on a monotonic deadline schedule
(:class:`app.plumbing.deadline.DeadlineSchedule`, shared with the flight application's loop).

The physics thread only steps the simulator and the commander; MAVLink and mocap I/O run on
their own threads and read immutable snapshots (:mod:`sim.px4.bench_vehicle`), so they never
hold the physics up for longer than a short lock.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable

from app.plumbing.deadline import DeadlineSchedule
from app.plumbing.rtsched import request_fifo
from app.plumbing.stats import ms_figures
from app.plumbing.threadname import name_os_thread


class PhysicsThread:
    """Runs ``tick(dt_sim_s)`` on a deadline schedule of ``dt_sim_s / speed`` wall seconds.

    ``speed`` is simulated seconds per wall second (1.0: real time). Exceptions in ``tick``
    stop the loop and are kept in :attr:`error` (the caller reports them and fails safe).
    """

    def __init__(self, tick: Callable[[float], object], dt_sim_s: float, speed: float = 1.0, name: str = "physics",
                 rt_priority: int = 0, spin_ns: int = 0, duration_s: float = 0.0):
        if not dt_sim_s > 0.0:
            raise ValueError(f"dt_sim_s must be > 0, got {dt_sim_s}")
        if not speed > 0.0:
            raise ValueError(f"speed must be > 0, got {speed}")
        self._tick = tick
        self.dt_sim_s = float(dt_sim_s)
        self.speed = float(speed)
        self.period_ns = int(round(dt_sim_s / speed * 1e9))
        if not 0 <= rt_priority <= 99:
            raise ValueError(f"rt_priority must be in 0..99, got {rt_priority}")
        self.rt_priority = int(rt_priority)
        #: spin this close to a deadline instead of sleeping [ns]. 0 (sleep only): the physics
        #: needs no sub-0.1 ms wake-up, and a spinning Python thread burns a core's CPU and
        #: holds the GIL from the MAVLink and mocap threads meanwhile
        self.spin_ns = int(spin_ns)
        if not (math.isfinite(duration_s) and duration_s >= 0.0):
            raise ValueError(f"duration_s must be finite and >= 0, got {duration_s}")
        #: > 0: the loop ends by itself before the first tick due ``duration_s`` wall seconds
        #: after its start (a stalled machine loses ticks in that time, never adds any)
        self.duration_s = float(duration_s)
        #: True once the loop ended because its duration was over (not stopped, no error)
        self.ended = False
        #: what became of the rt_priority request ("off", "SCHED_FIFO N", or the OS's refusal)
        self.rt_status = "off"
        #: (time.monotonic_ns() at the end of the tick, misses booked by it) for each tick that
        #: booked deadline misses (a re-anchoring books the skipped ticks too), the first 10 000:
        #: when they came, on the clock the other bench processes share
        self.misses_at_ns: list[tuple[int, int]] = []
        self.schedule: DeadlineSchedule | None = None
        #: ticks worked (the schedule's own count books the periods a re-anchoring skipped too)
        self.ran = 0
        self._stop = threading.Event()
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self) -> PhysicsThread:
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=timeout_s)

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def _run(self) -> None:
        name_os_thread()
        # Opt-in: the OS runs this thread before normal processes when it wakes (it sleeps
        # most of each period). Needs CAP_SYS_NICE; refused -> reported, normal priority.
        self.rt_status = request_fifo(self.rt_priority)
        self.schedule = DeadlineSchedule(self.period_ns, spin_ns=self.spin_ns)
        sch = self.schedule
        st = sch.stats
        seen = 0
        end_ns = sch.t0_ns + int(round(self.duration_s * 1e9)) if self.duration_s > 0 else None
        try:
            while not self._stop.is_set():
                if end_ns is not None and sch.due_ns() >= end_ns:
                    self.ended = True
                    break
                sch.wait()
                self._tick(self.dt_sim_s)
                self.ran += 1
                sch.done()
                if st.misses != seen and len(self.misses_at_ns) < 10_000:
                    self.misses_at_ns.append((time.monotonic_ns(), st.misses - seen))
                    seen = st.misses
        except BaseException as exc:  # noqa: BLE001 - reported by the owner
            self.error = exc

    def counts(self) -> dict[str, float]:
        """Tick and miss counters only: O(1), for a periodic status line. (:meth:`figures`
        converts the per-tick lists, up to a million entries, while holding the GIL, which
        would stall this very thread for tens of ms after a long run.)"""
        sch = self.schedule
        if sch is None:
            return {"ticks": 0, "deadline_misses": 0, "deadline_miss_pct": 0.0}
        st = sch.stats
        return {"ticks": self.ran, "skipped_ticks": max(st.ticks - self.ran, 0), "deadline_misses": st.misses,
                "deadline_miss_pct": st.miss_pct}

    def figures(self) -> dict[str, float]:
        """Every figure, percentiles included (costly after a long run: call at exit)."""
        sch = self.schedule
        if sch is None:
            return {"ticks": 0, "deadline_misses": 0, "deadline_miss_pct": 0.0}
        late = sch.late_percentiles_ms()
        work = ms_figures(sch.work_ns)
        return {
            "ticks": self.ran,
            "skipped_ticks": max(sch.stats.ticks - self.ran, 0),
            "deadline_misses": sch.stats.misses,
            "deadline_miss_pct": sch.stats.miss_pct,
            "resyncs": sch.stats.resyncs,
            "wake_late_p50_ms": late["p50"],
            "wake_late_p99_ms": late["p99"],
            "wake_late_max_ms": late["max"],
            "period_ms": self.period_ns * 1e-6,
            "rt_priority": self.rt_status,
            "first_miss_ticks": list(sch.stats.first_miss_ticks),
            "misses_at_ns": [list(m) for m in self.misses_at_ns],
            "tick_work_p50_ms": work["p50"],
            "tick_work_p99_ms": work["p99"],
        }

