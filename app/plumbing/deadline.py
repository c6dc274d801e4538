"""A monotonic deadline schedule for fixed-rate loops (the simulator's physics thread, the
flight application's control loop).

Tick ``k`` is due at ``t0 + k * period`` on ``time.monotonic_ns()`` (``next += period``; never
``sleep(period)``, which accumulates every overrun). A tick *misses* its deadline when its
work ends after the next tick's due time (the loop has fallen a full period behind). When
the loop falls more than ``max_catchup`` periods behind (a suspended process, a debugger),
the schedule is re-anchored at now instead of racing through the backlog, and the skipped
ticks are counted as misses.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

from app.plumbing.stats import ms_figures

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
        return ms_figures(self.late_ns, with_max=True)
