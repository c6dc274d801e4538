"""Zenoh key expressions of the mocap stream, all under a configurable prefix.

=================================  ==========================================================
key                                payload
=================================  ==========================================================
``<prefix>/mocap/frame``           one sample per QTM frame, every configured body inside
                                   (:mod:`slung_wire.codec`, encoding ``codec.ENCODING``)
``<prefix>/mocap/status``          the bridge's status about once per second, UTF-8 JSON
                                   (encoding ``application/json``): state, rate, drops,
                                   latency, per-body tracking, malformed count
=================================  ==========================================================

The default prefix is ``slung``; use one prefix per vehicle when several fly in one lab.
"""

from __future__ import annotations

DEFAULT_PREFIX = "slung"
_FORBIDDEN = set("*$?#")


def validate_prefix(prefix: str) -> str:
    """Return ``prefix`` if it is a valid key-expression prefix, else raise ValueError naming it.

    A prefix is one or more non-empty ``/``-separated chunks without ``* $ ? #`` and without
    a leading or trailing ``/``.
    """
    if not isinstance(prefix, str) or not prefix:
        raise ValueError("prefix: must be a non-empty string")
    bad = _FORBIDDEN.intersection(prefix)
    if bad:
        raise ValueError(f"prefix {prefix!r}: characters {''.join(sorted(bad))!r} are not allowed in zenoh keys")
    if any(not chunk for chunk in prefix.split("/")):
        raise ValueError(f"prefix {prefix!r}: empty chunk (leading, trailing or double '/')")
    if any(c.isspace() for c in prefix):
        raise ValueError(f"prefix {prefix!r}: whitespace is not allowed")
    return prefix


def frame_key(prefix: str = DEFAULT_PREFIX) -> str:
    """Key of the per-frame mocap samples: ``<prefix>/mocap/frame``."""
    return f"{validate_prefix(prefix)}/mocap/frame"


def status_key(prefix: str = DEFAULT_PREFIX) -> str:
    """Key of the bridge status samples: ``<prefix>/mocap/status``."""
    return f"{validate_prefix(prefix)}/mocap/status"
