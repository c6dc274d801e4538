"""Typed errors of the flight code, for the callers that must react to them.

:class:`ConfigurationError` (a ``ValueError``, so a caller catching bad input as
``ValueError`` keeps working): a flight configuration that cannot be flown
(:class:`app.core.flight_config.FlightConfig` rejects it when it is made).

A refused mission is not an exception: preflight returns its reasons
(:func:`app.core.flight.preflight_report`), the flight computer ends in ``Phase.REFUSED`` with
them, and the runtime reports a ``FlightOutcome`` with exit code 2, so a refusal is logged and
shown like every other end of a flight.
"""

from __future__ import annotations


class ConfigurationError(ValueError):
    """A flight configuration value that cannot be flown; the message names the field."""
