"""Typed errors of the flight code, for the callers that must react to them (both are
``ValueError``\\ s, so a caller catching bad input as ``ValueError`` keeps working):

* :class:`ConfigurationError` - a flight configuration that cannot be flown
  (:class:`app.core.flight_config.FlightConfig` rejects it when it is made);
* :class:`MissionRefused` - preflight refuses the mission (geometry, geofence, feasibility:
  :func:`app.core.flight.require_preflight`); ``reasons`` holds every reason, one line each.
"""

from __future__ import annotations


class ConfigurationError(ValueError):
    """A flight configuration value that cannot be flown; the message names the field."""


class MissionRefused(ValueError):
    """Preflight refused the mission; ``reasons`` are the one-line reasons."""

    def __init__(self, reasons):
        self.reasons = tuple(reasons)
        super().__init__("mission refused: " + "; ".join(self.reasons))
