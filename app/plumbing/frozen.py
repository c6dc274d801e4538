"""A faster constructor for the frozen, slotted dataclasses made on every simulated tick.

A frozen dataclass's ``__init__`` sets each field with ``object.__setattr__(self, name,
value)``, which looks the name up again on every call: about 0.25 us a field, 6 us for the
24 fields of :class:`sim.physics.state.SimState`, made 250 times per simulated second.
:func:`fast_constructor` makes a function that builds the same object (same class, same field
values, still frozen) by calling each slot's own setter, bound once: about half the cost.

It takes every field by keyword or in field order, with no defaults and no ``__post_init__``
(refused: a class that checks its fields needs its own ``__init__``).
"""

from __future__ import annotations

import dataclasses
import keyword


def fast_constructor(cls):
    """``make(**fields) -> cls`` for a frozen ``@dataclass(slots=True)`` without ``__post_init__``
    (ValueError for any other class)."""
    params = getattr(cls, "__dataclass_params__", None)
    if params is None or not params.frozen or "__slots__" not in cls.__dict__:
        raise ValueError(f"fast_constructor: {cls.__name__} is not a frozen dataclass with slots")
    if hasattr(cls, "__post_init__"):
        raise ValueError(f"fast_constructor: {cls.__name__} has a __post_init__ (its checks would be skipped)")
    names = [f.name for f in dataclasses.fields(cls)]
    if any(keyword.iskeyword(n) or not n.isidentifier() for n in names):
        raise ValueError(f"fast_constructor: {cls.__name__} has a field name that is not an identifier")
    env = {"_new": object.__new__, "_cls": cls}
    body = ["    o = _new(_cls)"]
    for i, n in enumerate(names):
        env[f"_set{i}"] = cls.__dict__[n].__set__  # the slot's member descriptor
        body.append(f"    _set{i}(o, {n})")
    src = f"def make_{cls.__name__}({', '.join(names)}):\n" + "\n".join(body) + "\n    return o\n"
    exec(src, env)  # made here from the class's own field names
    make = env[f"make_{cls.__name__}"]
    make.__doc__ = f"A {cls.__name__} (app.plumbing.frozen.fast_constructor): every field by keyword or in order."
    return make
