"""The flight's stated tracking bound (pure): a flight computer must say when it left it.

During TRACK the tracked point's error (the load's estimate against the load reference, or a
bare vehicle's own position against its reference) is compared with the bound
(``FlightConfig.max_tracking_error_m``, default 0.1 m); above it continuously for
``FlightConfig.tracking_error_persist_s`` (1 s) is a *bounds violation*: recorded once, with
the time it started and the largest error of the tracking so far, and a flight with one is not
completed (the simulated-time runner's summary and the real-time app read
``FlightComputer.bounds_violation``). The record does not change what is flown: the failsafes
stay those of the phase machine.
"""

from __future__ import annotations

import math


class TrackingBound:
    """Error above ``bound_m`` for ``persist_s`` during tracking = a violation (module docstring)."""

    def __init__(self, bound_m: float, persist_s: float):
        self.bound_m, self.persist_s = float(bound_m), float(persist_s)
        #: the largest tracking error seen during TRACK [m] (NaN before any)
        self.max_error_m = math.nan
        self.samples = 0
        self._above_since: float | None = None
        self._above_max = 0.0
        self.violation_start_s: float | None = None  # when the violating excursion began
        self.violation_max_m = math.nan  # its error when declared

    @property
    def violated(self) -> bool:
        return self.violation_start_s is not None

    def update(self, now_s: float, error_m: float) -> str | None:
        """One tracking step's error [m] (a non-finite error counts as above the bound). Returns
        the violation's text on the step it is declared, else None."""
        e = float(error_m)
        if math.isfinite(e):
            self.max_error_m = e if not self.max_error_m >= e else self.max_error_m
        self.samples += 1
        above = not (e <= self.bound_m)
        if not above:
            self._above_since = None
            return None
        if self._above_since is None:
            self._above_since, self._above_max = now_s, 0.0
        if math.isfinite(e):
            self._above_max = max(self._above_max, e)
        if self.violation_start_s is None and now_s - self._above_since >= self.persist_s - 1e-9:
            self.violation_start_s = self._above_since
            self.violation_max_m = self._above_max
            return self.text
        return None

    @property
    def text(self) -> str | None:
        """The violation for the operator (None: within the bound so far)."""
        if self.violation_start_s is None:
            return None
        return (f"tracking error above the {self.bound_m:.3f} m bound for {self.persist_s:g} s from t = "
                f"{self.violation_start_s:.2f} s (largest error in tracking {self.max_error_m:.3f} m)")
