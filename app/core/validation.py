"""Checks shared by the validated parameter dataclasses: a bad value is refused with the
field's name, so a typo in a mission or scenario file says where it is."""

from __future__ import annotations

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
