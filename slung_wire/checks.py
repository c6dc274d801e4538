"""Input checks shared by the bridge and the app (and re-exported by ``app.core.validation``):
a bad value is refused with a ValueError that names it."""

from __future__ import annotations

import math


def check_number(name: str, value, *, lo: float | None = None, hi: float | None = None,
                 lo_open: bool = True, hi_open: bool = False) -> None:
    """Raise ValueError naming ``name`` if ``value`` is not a finite number in its range.

    ``lo``/``hi`` bound the value; ``lo_open`` (default) makes the lower bound strict
    (``value > lo``), ``hi_open`` the upper one.
    """
    if isinstance(value, bool):
        raise ValueError(f"{name} must be a number, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if lo is not None and (v <= lo if lo_open else v < lo):
        raise ValueError(f"{name} must be {'>' if lo_open else '>='} {lo}, got {value!r}")
    if hi is not None and (v >= hi if hi_open else v > hi):
        raise ValueError(f"{name} must be {'<' if hi_open else '<='} {hi}, got {value!r}")


def all_finite(values) -> bool:
    """True when every number of a short sequence (a 3-vector, a quaternion) is finite:
    the per-tick check, far cheaper than ``np.all(np.isfinite(...))`` on tiny arrays."""
    isf = math.isfinite
    cls = type(values)
    if cls is not tuple and cls is not list and hasattr(values, "tolist"):
        values = values.tolist()  # a numpy array: iterating its Python floats is several times faster
    for x in values:
        if not isf(x):
            return False
    return True


def parse_host_port(text: str, option: str, *, default_port: int | None = None,
                    min_port: int = 0) -> tuple[str, int]:
    """``HOST:PORT`` (or ``HOST`` alone when ``default_port`` is given) -> ``(host, port)``.

    ``min_port`` is 0 where the OS may pick the port (a bind address) and 1 where a peer is
    addressed. ValueError naming ``option`` and the text otherwise; an IPv6 host keeps its
    colons (the port is after the last one)."""
    host, colon, port = text.rpartition(":")
    form = "HOST[:PORT]" if default_port is not None else "HOST:PORT"
    if not colon:
        if default_port is None or not text:
            raise ValueError(f"{option} {text!r}: expected {form}")
        return text, default_port
    if not host:
        raise ValueError(f"{option} {text!r}: expected {form}")
    if not port.isdigit():
        raise ValueError(f"{option} {text!r}: expected {form}, the port an integer")
    p = int(port)
    if not min_port <= p <= 65535:
        raise ValueError(f"{option} {text!r}: port outside {min_port}..65535")
    return host, p
