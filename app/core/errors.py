"""The project's own errors: one base, :class:`SlungError`, with typed reasons.

Every error the project raises on purpose derives from :class:`SlungError`, and also from the
builtin it always was (``ValueError``, ``RuntimeError``), so a caller catching bad input as
``ValueError`` keeps working and one catching the project's errors can say ``except SlungError``.
Each carries ``reason``: an :class:`enum.Enum` member where callers tell causes apart (a link
refused because the address is in use is not one refused for a wrong system id), else None. The
message stays the text the command line prints; the reason is for code, never parsed from text.

* :class:`ConfigurationError` (a ``ValueError``): a flight configuration that cannot be flown
  (:class:`app.core.flight_config.FlightConfig` rejects it when it is made), or a replay's
  configuration that cannot be read (``app.flightlog.replay.ConfigError`` is this class).

The mocap bridge cannot import ``app`` (it runs on the QTM PC without the flight code), so its
errors derive from their own base, ``mocap_bridge.config.BridgeError``.

A refused mission is not an exception: preflight returns its reasons
(:func:`app.core.flight.preflight_report`), the flight computer ends in ``Phase.REFUSED`` with
them, and the runtime reports a ``FlightOutcome`` with exit code 2, so a refusal is logged and
shown like every other end of a flight.
"""

from __future__ import annotations


from slung_wire.errors import ReasonedError


class SlungError(ReasonedError):
    """The base of the project's errors (:class:`slung_wire.errors.ReasonedError`: ``reason``, an
    Enum member naming the cause where a caller tells causes apart, else None; ``str()`` is the
    message)."""


class ConfigurationError(SlungError, ValueError):
    """A flight configuration value that cannot be flown; the message names the field."""
