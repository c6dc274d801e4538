"""The interpreter's garbage collections, timed: every thread stops while one runs.

A full (generation 2) collection walks every tracked object of the process. After the imports
of a flight (numba, MAVSDK's gRPC, zenoh, numpy) that is tens of milliseconds on this machine,
and it happens whenever enough objects have survived younger collections, so a control loop
that holds no lock still stops for it. :func:`freeze_startup_objects` collects once and moves
everything that exists (modules, compiled kernels, the mission's plan) to the permanent
generation, which later collections skip; what a flight allocates afterwards is young and
cheap to collect.

:class:`GcPauses` times every collection through ``gc.callbacks`` (start and stop of each, on
whatever thread triggered it) and keeps the count, the total and the longest per generation,
and the last :data:`KEEP` pauses of at least ``note_ms`` with their times, so a loop gap can be
told apart from a collection in the flight log.
"""

from __future__ import annotations

import gc
import time
from collections import deque
from collections.abc import Callable

KEEP = 64


def freeze_startup_objects() -> int:
    """Collect once, then move every surviving object to the permanent generation (``gc.freeze``);
    returns how many objects were frozen."""
    gc.collect()
    gc.freeze()
    return gc.get_freeze_count()


class GcPauses:
    """Times garbage collections while installed (module docstring). ``clock`` in ns."""

    def __init__(self, note_ms: float = 5.0, clock: Callable[[], int] = time.monotonic_ns):
        self.note_ns = int(round(note_ms * 1e6))
        self._clock = clock
        self.count = [0, 0, 0]
        self.total_ns = [0, 0, 0]
        self.max_ns = [0, 0, 0]
        #: (end time [ns, ``clock``], generation, pause [ms]) of the last pauses >= ``note_ms``
        self.long: deque = deque(maxlen=KEEP)
        self.long_total = 0
        self._t0 = None
        self._installed = False

    def _callback(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._t0 = self._clock()
            return
        if self._t0 is None:
            return
        now = self._clock()
        dt = now - self._t0
        self._t0 = None
        g = min(max(int(info.get("generation", 0)), 0), 2)
        self.count[g] += 1
        self.total_ns[g] += dt
        if dt > self.max_ns[g]:
            self.max_ns[g] = dt
        if dt >= self.note_ns:
            self.long_total += 1
            self.long.append((now, g, dt * 1e-6))

    def install(self) -> GcPauses:
        if not self._installed:
            gc.callbacks.append(self._callback)
            self._installed = True
        return self

    def remove(self) -> None:
        if self._installed:
            try:
                gc.callbacks.remove(self._callback)
            except ValueError:
                pass
            self._installed = False

    def figures(self) -> dict:
        """Counts [-], totals and maxima [ms] per generation and the number of long pauses."""
        out = {f"gc_gen{g}_collections": self.count[g] for g in range(3)}
        out.update({f"gc_gen{g}_max_ms": self.max_ns[g] * 1e-6 for g in range(3)})
        out["gc_total_ms"] = sum(self.total_ns) * 1e-6
        out["gc_long_pauses"] = self.long_total
        return out
