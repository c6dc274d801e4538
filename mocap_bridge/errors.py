"""The bridge's own errors: one base, :class:`BridgeError`, with typed reasons.

The bridge runs on the QTM PC without the flight application and must not import ``app``
(``app/__init__.py`` handles the numba cache there), so its base is not ``app.core.errors.
SlungError`` but this one, of the same shape (:class:`slung_wire.errors.ReasonedError`): ``reason`` is an :class:`enum.Enum` member where a
caller tells causes apart, and each error also derives from the builtin it always was
(``ValueError`` for a configuration QTM does not serve, ``OSError`` for a zenoh session that
cannot open), so callers catching those keep working.
"""

from __future__ import annotations

from enum import Enum

from slung_wire.errors import ReasonedError


class BridgeError(ReasonedError):
    """The base of the bridge's errors (module docstring): ``reason`` and the message as
    :class:`slung_wire.errors.ReasonedError`; ``str()`` is the message printed."""


class BridgeConfigReason(Enum):
    """Why :class:`mocap_bridge.config.BridgeConfigError` was raised (its ``reason``)."""

    BODY_NOT_IN_QTM = "body not in QTM"  # a configured body QTM's parameters do not have
    PROTOCOL_VERSION_REFUSED = "protocol version refused"  # QTM refused --protocol-version
