"""The QTM RT text commands a client may send: their grammar and the measurement state machine.

Pure functions, no I/O: each returns what the command asks for or raises
:class:`CommandRefused` whose text is the Error packet QTM would answer (the connection stays).

Measurement states (a QTM with its live preview running is "connected" in QTM's words):
``getstate`` answers the Event of the state (:data:`STATE_EVENT`), EventConnected in live
preview before a measurement is started, EventCaptureStarted while capturing,
EventCaptureStopped after ``stop``, EventConnectionClosed after ``close``. ``new`` and
``start`` restart the frame numbers and the capture clock (:attr:`Transition.restart`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from app.core.errors import SlungError
from sim.bench.qtm.wire import (
    COMPONENT_TYPES, EVENT_CAPTURE_STARTED, EVENT_CAPTURE_STOPPED, EVENT_CONNECTED, EVENT_CONNECTION_CLOSED,
)

#: Newest protocol version served (and the one reported by default).
PROTOCOL_VERSION = "1.25"
_MIN_MINOR, _MAX_MINOR = 8, 25

#: Measurement states and the Event each reports.
ST_PREVIEW, ST_CAPTURING, ST_STOPPED, ST_CLOSED = "preview", "capturing", "stopped", "closed"
STATE_EVENT = {ST_PREVIEW: EVENT_CONNECTED, ST_CAPTURING: EVENT_CAPTURE_STARTED, ST_STOPPED: EVENT_CAPTURE_STOPPED,
               ST_CLOSED: EVENT_CONNECTION_CLOSED}
#: The commands that change the measurement state (they need control).
MEASUREMENT_COMMANDS = ("new", "start", "stop", "close")
#: Parameter groups ``getparameters`` accepts (only general, 3d and 6d have content here).
PARAMETER_GROUPS = frozenset({"all", "general", "3d", "6d", "analog", "force", "gazevector", "eyetracker", "image",
                              "skeleton", "skeleton:global", "calibration"})


class CommandRefused(SlungError, ValueError):
    """A command the server does not accept; the text is the Error packet's text."""


def version_ok(v: str) -> bool:
    """Whether ``v`` is a protocol version served (1.8 .. 1.25)."""
    major, dot, minor = v.partition(".")
    return dot == "." and major == "1" and minor.isdigit() and _MIN_MINOR <= int(minor) <= _MAX_MINOR


def parse_components(names: list[str]) -> tuple[str, ...]:
    """Component names (any case) -> lower-case names in first-seen order, duplicates dropped."""
    if not names:
        raise CommandRefused("Parse error: no components requested")
    out = []
    for n in names:
        key = n.lower()
        if key not in COMPONENT_TYPES:
            raise CommandRefused(f"Parse error: component {n!r} not served (this server serves 6D 6DRes 6DEuler "
                                 "6DEulerRes 3D 3DRes 3DNoLabels 3DNoLabelsRes)")
        if key not in out:
            out.append(key)
    return tuple(out)


@dataclass(frozen=True)
class StreamRequest:
    """A ``streamframes`` request: every ``divisor``-th frame number, these components."""

    components: tuple[str, ...]
    divisor: int


def parse_streamframes(args: list[str], capture_rate_hz: float) -> StreamRequest | None:
    """``streamframes`` arguments -> :class:`StreamRequest`, or None for ``streamframes stop``.

    ``allframes``: divisor 1; ``frequency:N``: ``max(1, round(capture_rate_hz / N))``;
    ``frequencydivisor:N``: N. UDP streaming is refused (TCP only)."""
    if not args:
        raise CommandRefused("Parse error: streamframes needs a frame rate and components")
    mode = args[0].lower()
    if mode == "stop":
        return None
    if mode == "allframes":
        divisor = 1
    elif mode.startswith("frequency:") or mode.startswith("frequencydivisor:"):
        kind, _, value = mode.partition(":")
        try:
            n = float(value) if kind == "frequency" else int(value)
        except ValueError:
            n = 0
        if not (math.isfinite(n) and n > 0):
            raise CommandRefused(f"Parse error: bad frame rate {args[0]!r}")
        divisor = max(1, round(capture_rate_hz / n)) if kind == "frequency" else int(n)
    elif mode.startswith("udp"):
        raise CommandRefused("Parse error: UDP streaming not supported by this server, use TCP")
    else:
        raise CommandRefused(f"Parse error: bad frame rate {args[0]!r}")
    return StreamRequest(parse_components(args[1:]), divisor)


def parse_parameter_groups(args: list[str]) -> frozenset[str]:
    """``getparameters`` arguments -> the lower-case groups asked for (none: ``all``)."""
    want = [a.lower() for a in args] or ["all"]
    bad = [a for a in want if a not in PARAMETER_GROUPS]
    if bad:
        raise CommandRefused(f"Parse error: unknown parameter {bad[0]!r}")
    return frozenset(want)


@dataclass(frozen=True)
class Transition:
    """The outcome of a measurement command: the Command reply, the state to enter (None:
    unchanged) and whether frame numbers and clock restart at the next frame."""

    reply: str
    state: str | None = None
    restart: bool = False


def measurement_transition(state: str, cmd: str) -> Transition:
    """What ``cmd`` (one of :data:`MEASUREMENT_COMMANDS`) does in measurement ``state``."""
    if cmd == "new":
        if state == ST_PREVIEW:
            return Transition("Already connected")
        if state != ST_CLOSED:
            raise CommandRefused("Close the measurement first (stop and close)" if state == ST_CAPTURING
                                 else "Close the measurement first (close)")
        return Transition("Creating new connection", ST_PREVIEW, restart=True)
    if cmd == "start":
        if state != ST_PREVIEW:
            raise CommandRefused("Measurement is already running" if state == ST_CAPTURING
                                 else "No connection: send new first")
        return Transition("Starting measurement", ST_CAPTURING, restart=True)
    if cmd == "stop":
        if state != ST_CAPTURING:
            raise CommandRefused("No measurement is running")
        return Transition("Stopping measurement", ST_STOPPED)
    if cmd == "close":
        if state == ST_CLOSED:
            return Transition("No connection to close")
        return Transition("Closing connection" if state == ST_PREVIEW else "Closing file", ST_CLOSED)
    raise ValueError(f"cmd: not a measurement command: {cmd!r}")
