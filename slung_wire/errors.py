"""The shape every error of the project has: a message and a typed reason.

:class:`ReasonedError` is what the flight code's base (``app.core.errors.SlungError``) and the
bridge's (``mocap_bridge.errors.BridgeError``) both are; they stay two bases because the bridge
runs on the QTM PC without ``app``, and this package is the one both import.
"""

from __future__ import annotations

from enum import Enum


class ReasonedError(Exception):
    """An error with ``reason``: an Enum member naming the cause where a caller tells causes
    apart (a subclass's ``Reason``), else None; ``str()`` is the message."""

    reason: Enum | None = None

    def __init__(self, *args: object, reason: Enum | None = None) -> None:
        super().__init__(*args)
        if reason is not None:
            self.reason = reason
