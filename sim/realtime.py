"""Real-time execution of the simulator: a monotonic deadline schedule and the physics thread.

Tick ``k`` is due at ``t0 + k * period`` on ``time.monotonic_ns()`` (``next += period``; never
``sleep(period)``, which accumulates every overrun). A tick *misses* its deadline when its
work ends after the next tick's due time (the loop has fallen a full period behind). When
the loop falls more than ``max_catchup`` periods behind (a suspended process, a debugger),
the schedule is re-anchored at now instead of racing through the backlog, and the skipped
ticks are counted as misses.

The physics thread only steps the simulator and the commander; MAVLink and mocap I/O run on
their own threads and read immutable snapshots (:mod:`sim.px4.bench_vehicle`), so they never
hold the physics up for longer than a short lock.
"""

from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from app.commands.common import percentiles

#: Sleep until this close [ns] to a deadline, then spin: Linux wakes a sleeper 50-100 us late.
_SPIN_NS = 200_000


@dataclass
class DeadlineStats:
    """Counts and lateness figures of a :class:`DeadlineSchedule`."""

    ticks: int = 0
    misses: int = 0
    resyncs: int = 0
    max_late_ns: int = 0
    first_miss_ticks: list = field(default_factory=list)  # indices of the first 100 misses

    @property
    def miss_pct(self) -> float:
        return 100.0 * self.misses / self.ticks if self.ticks else 0.0


class DeadlineSchedule:
    """Monotonic deadline schedule of period ``period_ns``.

    ``wait()`` blocks until the next tick is due and returns its index; ``done()`` is called
    after the tick's work and books a miss when the work ended past the following deadline.
    ``clock`` and ``sleep`` are injectable for tests (defaults: ``time.monotonic_ns`` and
    ``time.sleep``).
    """

    def __init__(self, period_ns: int, max_catchup: int = 10, clock: Callable[[], int] = time.monotonic_ns,
                 sleep: Callable[[float], None] = time.sleep, spin_ns: int = _SPIN_NS):
        if period_ns <= 0:
            raise ValueError(f"period_ns must be > 0, got {period_ns}")
        if max_catchup < 1:
            raise ValueError(f"max_catchup must be >= 1, got {max_catchup}")
        self.period_ns = int(period_ns)
        self.max_catchup = int(max_catchup)
        self._clock = clock
        self._sleep = sleep
        self._spin_ns = int(spin_ns)
        self.t0_ns = clock()
        self.k = 0
        self.stats = DeadlineStats()
        self.late_ns: list[int] = []  # wake-up lateness of each tick (bounded below)
        self.work_ns: list[int] = []  # wake-up -> done() of each tick (bounded below)
        self._woke_ns = 0
        self._late_cap = 1_000_000

    def due_ns(self, k: int | None = None) -> int:
        return self.t0_ns + (self.k if k is None else k) * self.period_ns

    def wait(self) -> int:
        due = self.due_ns()
        while True:
            now = self._clock()
            rem = due - now
            if rem <= 0:
                break
            if rem > self._spin_ns:
                self._sleep((rem - self._spin_ns) * 1e-9)
        late = now - due
        self._woke_ns = now
        if len(self.late_ns) < self._late_cap:
            self.late_ns.append(late)
        if late > self.stats.max_late_ns:
            self.stats.max_late_ns = late
        return self.k

    def done(self) -> None:
        """Book the tick just worked; advance to the next deadline."""
        self.stats.ticks += 1
        now = self._clock()
        if len(self.work_ns) < self._late_cap:
            self.work_ns.append(now - self._woke_ns)
        self.k += 1
        behind = now - self.due_ns()  # > 0: the next tick is already late
        if behind > 0:
            self.stats.misses += 1
            if len(self.stats.first_miss_ticks) < 100:
                self.stats.first_miss_ticks.append(self.k - 1)
        if behind > self.max_catchup * self.period_ns:
            skipped = behind // self.period_ns
            self.stats.misses += int(skipped)
            self.stats.ticks += int(skipped)
            self.stats.resyncs += 1
            self.t0_ns = now - self.k * self.period_ns  # re-anchor: next tick due now

    def late_percentiles_ms(self) -> dict[str, float]:
        """Wake-up lateness [ms]: ``p50``, ``p99``, ``max`` (NaN before the first tick)."""
        return _ms_figures(self.late_ns, with_max=True)


class PhysicsThread:
    """Runs ``tick(dt_sim_s)`` on a deadline schedule of ``dt_sim_s / speed`` wall seconds.

    ``speed`` is simulated seconds per wall second (1.0: real time). Exceptions in ``tick``
    stop the loop and are kept in :attr:`error` (the caller reports them and fails safe).
    """

    def __init__(self, tick: Callable[[float], object], dt_sim_s: float, speed: float = 1.0, name: str = "physics",
                 rt_priority: int = 0):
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
        #: what became of the rt_priority request ("off", "SCHED_FIFO N", or the OS's refusal)
        self.rt_status = "off"
        self.schedule: DeadlineSchedule | None = None
        self._stop = threading.Event()
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self) -> "PhysicsThread":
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
        if self.rt_priority > 0:
            # Opt-in: the OS runs this thread before normal processes when it wakes (it sleeps
            # most of each period). Needs CAP_SYS_NICE; refused -> reported, normal priority.
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.rt_priority))
                self.rt_status = f"SCHED_FIFO {self.rt_priority}"
            except (OSError, AttributeError) as exc:
                self.rt_status = f"refused ({exc})"
        self.schedule = DeadlineSchedule(self.period_ns)
        sch = self.schedule
        try:
            while not self._stop.is_set():
                sch.wait()
                self._tick(self.dt_sim_s)
                sch.done()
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
        return {"ticks": st.ticks, "deadline_misses": st.misses, "deadline_miss_pct": st.miss_pct}

    def figures(self) -> dict[str, float]:
        """Every figure, percentiles included (costly after a long run: call at exit)."""
        sch = self.schedule
        if sch is None:
            return {"ticks": 0, "deadline_misses": 0, "deadline_miss_pct": 0.0}
        late = sch.late_percentiles_ms()
        work = _ms_figures(sch.work_ns)
        return {
            "ticks": sch.stats.ticks,
            "deadline_misses": sch.stats.misses,
            "deadline_miss_pct": sch.stats.miss_pct,
            "resyncs": sch.stats.resyncs,
            "wake_late_p50_ms": late["p50"],
            "wake_late_p99_ms": late["p99"],
            "wake_late_max_ms": late["max"],
            "period_ms": self.period_ns * 1e-6,
            "rt_priority": self.rt_status,
            "first_miss_ticks": list(sch.stats.first_miss_ticks),
            "tick_work_p50_ms": work["p50"],
            "tick_work_p99_ms": work["p99"],
        }


def _ms_figures(samples_ns, with_max: bool = False) -> dict[str, float]:
    """``p50`` / ``p99`` (and ``max``) [ms] of durations in ns; NaN when there are none."""
    a = np.asarray(samples_ns, dtype=float) * 1e-6
    if a.size == 0:
        return dict.fromkeys(("p50", "p99", "max") if with_max else ("p50", "p99"), float("nan"))
    fig = percentiles(a, (50, 99))
    if with_max:
        fig["max"] = float(a.max())
    return fig
