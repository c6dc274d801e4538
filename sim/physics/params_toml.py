"""Reading the simulator's parameter dataclasses from a parsed file (TOML table, JSON dict).

Values are taken as written: a quoted ``"0.2"`` or ``"300"`` where a number or a list is
expected is refused, never converted; an unknown key is refused naming the key and listing the
known ones (:func:`from_dict`). The dataclasses themselves are :mod:`sim.physics.params`.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import typing
from dataclasses import fields

from app.core.validation import check_toml_number


def to_plain(o):
    """``o`` with every tuple turned into a list and every enum member into its value (a
    JSON/TOML-friendly nested dict)."""
    if isinstance(o, enum.Enum):
        return o.value
    if isinstance(o, dict):
        return {k: to_plain(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [to_plain(v) for v in o]
    return o


def _number(value, path: str):
    """A number as written in the file: an int or float itself, never a quoted string or a
    boolean (:func:`check_toml_number`, as in the mission tables). Non-finite values pass on
    to the field's own check (``crash_speed_m_s`` may be infinite; NaN is refused there)."""
    if isinstance(value, float) and not math.isfinite(value):
        return value
    return check_toml_number(path, value)


def _typed(hint, value, path: str):
    """``value`` of a field annotated ``hint``, type-checked without conversion from strings;
    ValueError naming ``path`` and what was expected."""
    origin = typing.get_origin(hint)
    if hint is float:
        expected = "a number"
    elif hint is int:
        expected = "an integer"
    elif hint is bool:
        expected = "true or false"
    elif origin is tuple and typing.get_args(hint)[-1] is Ellipsis:
        expected = "a list"
    elif origin is tuple:
        expected = f"a list of {len(typing.get_args(hint))} numbers"
    else:
        return value
    try:
        if hint is float:
            return _number(value, path)
        if hint is int:
            if isinstance(value, bool) or not isinstance(value, (int, float)) or int(value) != value:
                raise ValueError
            return int(value)
        if hint is bool:
            if not isinstance(value, bool):
                raise ValueError
            return value
        if not isinstance(value, (list, tuple)):
            raise ValueError
        if expected == "a list":
            return tuple(value)
        return tuple(_number(x, f"{path}[{i}]") for i, x in enumerate(value))
    except (TypeError, ValueError, OverflowError):
        hint_s = ""
        if isinstance(value, str):
            hint_s = ", not a string" + (": write it without quotes" if hint in (float, int) else "")
        raise ValueError(f"parameter {path!r} has a bad value {value!r} (expected {expected}{hint_s})") from None


def from_dict(cls, d, prefix: str = "", base=None):
    """An instance of the frozen dataclass ``cls`` from the (nested) dict ``d`` of a parsed file,
    starting from ``base`` when given (the keys ``d`` holds replace its values). A field whose
    annotation is itself a dataclass is read as a nested table. Values are type-checked, never
    converted from strings; an unknown key or a bad value raises ValueError naming its
    dotted path (``prefix`` first)."""
    if not isinstance(d, dict):
        raise ValueError(f"{prefix or cls.__name__} must be a table/dict, got {type(d).__name__}")
    known = {f.name: f for f in fields(cls)}
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for key, value in d.items():
        path = f"{prefix}.{key}" if prefix else key
        if key not in known:
            raise ValueError(f"unknown parameter {path!r} (known in {cls.__name__}: {', '.join(sorted(known))})")
        sub = hints[key] if dataclasses.is_dataclass(hints[key]) else None
        if sub is not None:
            kwargs[key] = from_dict(sub, value, path, base=getattr(base, key) if base is not None else None)
            continue
        kwargs[key] = _typed(hints[key], value, path)
    try:
        if base is not None:
            return dataclasses.replace(base, **kwargs)
        return cls(**kwargs)
    except ValueError as e:
        raise ValueError(f"{prefix + ': ' if prefix else ''}{e}") from None
