"""Checks shared by the validated parameter dataclasses: a bad value is refused with the
field's name, so a typo in a mission or scenario file says where it is."""

from __future__ import annotations

import math
from dataclasses import dataclass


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


def check_toml_number(name: str, value, **bounds) -> float:
    """:func:`check_number` for a value parsed from a file (TOML table, dict), returned as a
    float: it must be a number itself, so a quoted ``"1.5"`` is refused rather than converted."""
    if not isinstance(value, (int, float)):
        raise ValueError(f"{name} must be a number, got {value!r}")
    check_number(name, value, **bounds)
    return float(value)


def check_vector(name: str, value, n: int) -> tuple[float, ...]:
    """``value`` (any sequence of ``n`` finite numbers: tuple, list, array) as a tuple of
    floats; ValueError naming ``name`` otherwise."""
    try:
        t = tuple(float(x) for x in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a sequence of {n} numbers, got {value!r}") from None
    if len(t) != n:
        raise ValueError(f"{name} must have {n} entries, got {value!r}")
    if not all_finite(t):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return t


def check_toml_vector(name: str, value, n: int) -> tuple[float, ...]:
    """:func:`check_vector` for a value parsed from a file: a list of ``n`` numbers as written
    (each through :func:`check_toml_number`, so ``"1.5"`` is refused), as a tuple of floats."""
    if not isinstance(value, (list, tuple)) or len(value) != n:
        raise ValueError(f"{name} must be a list of {n} numbers, got {value!r}")
    return tuple(check_toml_number(f"{name}[{i}]", x) for i, x in enumerate(value))


def table_vector(d: dict, key: str, path: str, n: int = 3, default=None) -> tuple[float, ...]:
    """``d[key]`` of a parsed table as :func:`check_toml_vector` (named ``path.key``); when the
    key is absent, ``default`` as floats, or ValueError "``path.key`` is required" without one."""
    if key not in d:
        if default is None:
            raise ValueError(f"{path}.{key} is required")
        return tuple(float(x) for x in default)
    return check_toml_vector(f"{path}.{key}", d[key], n)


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


@dataclass(frozen=True)
class KeySpec:
    """One key of a file format (a scenario, mission or lab file): what it is, its unit, its
    default and its bounds. The parsers read their numbers through :meth:`read`, so the bounds
    they enforce are the ones stated here, and the configuration reference
    (``docs/reference/configuration.md``) is generated from the same tables.

    ``kind``: ``number``, ``integer``, ``bool``, ``string``, ``choice`` (one of ``choices``),
    ``vector2`` / ``vector3`` (a list of numbers [x, y(, z)]), ``list`` or ``table``.
    ``default``: the value when the key is absent (None: none, or what ``default_text`` says).
    ``lo`` / ``hi``: bounds of a number, strict where ``lo_open`` / ``hi_open``; ``limits``:
    any further condition, in words (checked by the parser's own code).
    """

    text: str
    unit: str = ""
    default: object = None
    kind: str = "number"
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = True
    hi_open: bool = False
    choices: tuple = ()
    default_text: str = ""
    limits: str = ""

    def read(self, d: dict, key: str, path: str):
        """``d[key]`` as a float checked against the bounds (ValueError naming ``path.key``),
        or :attr:`default` when ``d`` has no ``key``."""
        if key not in d:
            return self.default
        name = f"{path}.{key}"
        v = check_toml_number(name, d[key])
        lo_bad = self.lo is not None and (v <= self.lo if self.lo_open else v < self.lo)
        hi_bad = self.hi is not None and (v >= self.hi if self.hi_open else v > self.hi)
        if lo_bad or hi_bad:
            b = self.bounds_text()
            raise ValueError(f"{name} must be {'within ' + b if self.lo is not None and self.hi is not None else b}, "
                             f"got {d[key]:g}")
        return v

    def bounds_text(self) -> str:
        """The bounds as a reader writes them: ``> 0``, ``[0.1, 1]``, ``(0, 10]``; ``""``: none."""
        def g(x: float) -> str:
            return f"{x:g}"
        if self.lo is not None and self.hi is not None:
            return f"{'(' if self.lo_open else '['}{g(self.lo)}, {g(self.hi)}{')' if self.hi_open else ']'}"
        if self.lo is not None:
            return f"{'>' if self.lo_open else '>='} {g(self.lo)}"
        if self.hi is not None:
            return f"{'<' if self.hi_open else '<='} {g(self.hi)}"
        return ""
