"""A monotonic deadline schedule for fixed-rate loops (the simulator's physics thread, the
flight application's control loop).

Tick ``k`` is due at ``t0 + k * period`` on ``time.monotonic_ns()`` (``next += period``; never
``sleep(period)``, which accumulates every overrun). A tick *misses* its deadline when its
work ends after the next tick's due time (the loop has fallen a full period behind). When
the loop falls more than ``max_catchup`` periods behind (a suspended process, a debugger),
the schedule is re-anchored at now instead of racing through the backlog, and the skipped
ticks are counted as misses.

*Woken* (``wake`` given: a :class:`WakeSignal`, set by an input when data arrives): the tick is
due at the earlier of the data's arrival (``WakeSignal.stamp_ns``, at least ``min_gap_ns`` after
the previous tick's due time) and the fixed-rate deadline ``previous due + period``. A loop fed
by a sensor runs at the sensor's arrival instead of waiting up to a period for the next grid
point, and still at ``period`` at least when the data stops (the fallback deadline). A tick
misses when its work ends past its fallback deadline ``due + period``. The wait blocks on the
signal (no spinning): the fallback deadline is met to the OS's timer wake-up (tens of us).
The fallback deadline keeps a minimum rate, it is not a grid: after a miss the next one is a
period after the late tick's start (at once when its work overran), so one stall of the
thread is one miss and one late start, not a burst of catch-up ticks without new data, each
counted again (a fixed-rate schedule, unwoken, does catch up: the simulator's physics must).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from collections.abc import Callable

from app.plumbing.stats import RING_CAPACITY, Int64Ring, ms_figures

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
    woken: int = 0   # ticks started by the wake signal (woken schedule), the rest by the deadline

    @property
    def miss_pct(self) -> float:
        return 100.0 * self.misses / self.ticks if self.ticks else 0.0


class WakeSignal:
    """Data arrived for a woken :class:`DeadlineSchedule`: ``set(t_ns)`` by the producer (the
    first arrival since the last ``clear`` keeps its time in :attr:`stamp_ns`), ``clear()`` by
    the consumer when it takes the data. Call both under the producer's own lock, so that the
    signal is set exactly while data is waiting."""

    __slots__ = ("_ev", "stamp_ns")

    def __init__(self):
        self._ev = threading.Event()
        self.stamp_ns: int | None = None

    def set(self, t_ns: int) -> None:
        if self.stamp_ns is None:
            self.stamp_ns = int(t_ns)
            self._ev.set()

    def clear(self) -> None:
        if self.stamp_ns is not None:
            self.stamp_ns = None
            self._ev.clear()

    def is_set(self) -> bool:
        return self.stamp_ns is not None

    def wait(self, timeout_s: float) -> bool:
        """True when set (at once if already), False after ``timeout_s``."""
        return self._ev.wait(timeout_s)


class DeadlineSchedule:
    """Monotonic deadline schedule of period ``period_ns``.

    ``wait()`` blocks until the next tick is due and returns its index; ``done()`` is called
    after the tick's work and books a miss when the work ended past the following deadline.
    ``clock`` and ``sleep`` are injectable for tests (defaults: ``time.monotonic_ns`` and
    ``time.sleep``). ``wake`` makes it a woken schedule (module docstring); ``min_gap_ns``
    (default an eighth of the period) bounds its rate when data floods in. :attr:`late_ns` and
    :attr:`work_ns` keep the newest ``record_capacity`` ticks (:class:`app.plumbing.stats.Int64Ring`,
    allocated at construction).
    """

    def __init__(self, period_ns: int, max_catchup: int = 10, clock: Callable[[], int] = time.monotonic_ns,
                 sleep: Callable[[float], None] = time.sleep, spin_ns: int = _SPIN_NS,
                 wake: WakeSignal | None = None, min_gap_ns: int | None = None, record_capacity: int = RING_CAPACITY):
        if period_ns <= 0:
            raise ValueError(f"period_ns must be > 0, got {period_ns}")
        if max_catchup < 1:
            raise ValueError(f"max_catchup must be >= 1, got {max_catchup}")
        self.period_ns = int(period_ns)
        self.max_catchup = int(max_catchup)
        self._clock = clock
        self._sleep = sleep
        self._spin_ns = int(spin_ns)
        self.k = 0
        self.stats = DeadlineStats()
        # wake-up lateness and wake-up -> done() of the newest ``record_capacity`` ticks (8 MB
        # each by default, allocated here: a long run's memory does not grow with its ticks)
        self.late_ns = Int64Ring(record_capacity)
        self.work_ns = Int64Ring(record_capacity)
        # the first tick is due now, after the set-up: writing the two rings takes 5-15 ms,
        # which would otherwise make every loop's first tick late (and a miss) by that much
        self.t0_ns = clock()
        self._woke_ns = 0
        self._wake = wake
        self.min_gap_ns = self.period_ns // 8 if min_gap_ns is None else int(min_gap_ns)
        if not 0 <= self.min_gap_ns <= self.period_ns:
            raise ValueError(f"min_gap_ns must be in [0, period_ns], got {min_gap_ns}")
        self._next_ns = self.t0_ns      # woken: the fallback deadline of the next tick
        self._earliest_ns = self.t0_ns  # woken: the earliest start of the next tick
        self._due_ns = self.t0_ns       # woken: the due time of the tick being worked
        self.woke_on_signal = False     # woken: whether the current tick was started by the signal

    @property
    def woken(self) -> bool:
        return self._wake is not None

    def due_ns(self, k: int | None = None) -> int:
        if self._wake is not None and k is None:
            return self._next_ns
        return self.t0_ns + (self.k if k is None else k) * self.period_ns

    def wait(self) -> int:
        if self._wake is not None:
            return self._wait_woken()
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
        self.late_ns.append(late)
        if late > self.stats.max_late_ns:
            self.stats.max_late_ns = late
        return self.k

    def _wait_woken(self) -> int:
        wake, deadline = self._wake, self._next_ns
        signal = False
        while True:
            now = self._clock()
            rem = deadline - now
            if rem <= 0:
                break
            if wake.wait(rem * 1e-9):
                stamp = wake.stamp_ns
                if stamp is None:  # taken meanwhile (a stray set/clear): keep waiting
                    continue
                now = self._clock()
                if now < self._earliest_ns:  # flood guard: at most one tick per min_gap_ns
                    self._sleep((self._earliest_ns - now) * 1e-9)
                    now = self._clock()
                signal = True
                break
        if signal:
            due = min(max(stamp, self._earliest_ns), deadline)
            self.stats.woken += 1
        else:
            due = deadline
        self.woke_on_signal = signal
        self._due_ns = due
        late = max(now - due, 0)
        self._woke_ns = now
        self.late_ns.append(late)
        if late > self.stats.max_late_ns:
            self.stats.max_late_ns = late
        return self.k

    def done(self) -> None:
        """Book the tick just worked; advance to the next deadline."""
        self.stats.ticks += 1
        now = self._clock()
        self.work_ns.append(now - self._woke_ns)
        if self._wake is not None:
            self._done_woken(now)
            return
        self.k += 1
        if self._count_late(now - self.due_ns()):  # > 0: the next tick is already late
            self.t0_ns = now - self.k * self.period_ns  # re-anchor: next tick due now

    def _count_late(self, behind: int) -> bool:
        """Count a tick that ends ``behind`` ns past the next deadline (> 0: a miss); True when
        it is more than ``max_catchup`` periods behind: the skipped ticks are counted as missed
        and the caller re-anchors the schedule on now."""
        if behind > 0:
            self.stats.misses += 1
            if len(self.stats.first_miss_ticks) < 100:
                self.stats.first_miss_ticks.append(self.k - 1)
        if behind <= self.max_catchup * self.period_ns:
            return False
        skipped = behind // self.period_ns
        self.stats.misses += int(skipped)
        self.stats.ticks += int(skipped)
        self.stats.resyncs += 1
        return True

    def _done_woken(self, now: int) -> None:
        self.k += 1
        nxt = self._due_ns + self.period_ns
        if self._count_late(now - nxt):  # > 0: the fallback deadline passed during the work
            nxt = now  # re-anchor: next tick due now
        elif now > nxt:
            # A miss: the fallback deadline is not a grid to catch up on (module docstring).
            # The next one is a period after this tick's start, so a tick that woke late is
            # followed by the next in a period, not by back-to-back ticks for the deadlines
            # it slept through (each without new data, each booked as another miss); a tick
            # whose work overran is still followed at once.
            nxt = max(nxt, self._woke_ns + self.period_ns)
        self._next_ns = nxt
        self._earliest_ns = self._due_ns + self.min_gap_ns

    def late_percentiles_ms(self) -> dict[str, float]:
        """Wake-up lateness [ms]: ``p50``, ``p99``, ``max`` (NaN before the first tick)."""
        return ms_figures(self.late_ns, with_max=True)
