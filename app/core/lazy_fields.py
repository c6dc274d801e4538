"""3-vector fields made from a flat float tuple when first read.

A record on the tick's hot path (a reference sample, a state estimate) keeps its numbers as
one float tuple ``_floats`` and makes each numpy 3-vector field only when something reads
it: its ``__getattr__`` (called only for names not in the instance's ``__dict__``) returns
:func:`vector_field`."""

from __future__ import annotations

import numpy as np


def vector_field(obj, name: str, offsets: dict[str, int]) -> np.ndarray:
    """``obj.name`` as ``np.array(obj._floats[i:i + 3])`` with ``i = offsets[name]``, kept in
    ``obj.__dict__`` (the next read is a plain attribute); AttributeError for any other name
    or an object without ``_floats``."""
    i = offsets.get(name)
    f = obj.__dict__.get("_floats") if i is not None else None
    if i is None or f is None:
        raise AttributeError(f"{type(obj).__name__!r} object has no attribute {name!r}")
    a = obj.__dict__[name] = np.array(f[i:i + 3])
    return a
