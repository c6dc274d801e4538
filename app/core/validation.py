"""Checks shared by the validated parameter dataclasses: a bad value is refused with the
field's name, so a typo in a mission or scenario file says where it is."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from slung_wire.checks import all_finite, check_number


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


#: :func:`table_number`'s default when a key has none: the key is required
REQUIRED = object()


def table_number(d: dict, key: str, path: str, default=REQUIRED, lo: float | None = None, lo_open: bool = True,
                 hi: float | None = None):
    """``d[key]`` of a parsed table as :func:`check_toml_number` (named ``path.key``, within
    ``lo``/``hi``); when the key is absent, ``default`` as given (None: an optional value), or
    ValueError "``path.key`` is required" when there is no default."""
    if key not in d:
        if default is REQUIRED:
            raise ValueError(f"{path}.{key} is required")
        return default
    return check_toml_number(f"{path}.{key}", d[key], lo=lo, lo_open=lo_open, hi=hi)


def floats3(v, name: str | None = None) -> tuple:
    """The three components of a 3-vector (array, tuple or list) as Python floats, cheaply: a
    tuple of floats as it is, a float array through ``tolist`` (numpy scalars would make the
    arithmetic after it several times slower). A vector of another length is refused with a
    ValueError (naming ``name`` when given)."""
    cls = type(v)
    if cls is tuple and len(v) == 3 and type(v[0]) is float and type(v[1]) is float and type(v[2]) is float:
        return v
    if cls is np.ndarray:
        if v.dtype.char == "d" and v.shape == (3,):  # its components are floats already
            return tuple(v.tolist())
        v = v.tolist()
    if len(v) != 3:
        raise ValueError(f"{name} must have 3 components, got {len(v)}" if name is not None
                         else f"expected a 3-vector, got {len(v)} components")
    return float(v[0]), float(v[1]), float(v[2])
