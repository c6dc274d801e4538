"""JSON-safe copies of result data (summaries, review figures): numpy scalars and arrays to
Python, non-finite floats to None (JSON has no NaN), keys to strings."""

from __future__ import annotations

import math

import numpy as np


def json_safe(obj, digits: int | None = None):
    """A copy of ``obj`` that ``json.dumps`` writes as standard JSON. ``digits``: round floats
    to that many decimals (stable text for golden files); None keeps them exact."""
    if isinstance(obj, dict):
        return {str(k): json_safe(v, digits) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v, digits) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist(), digits)
    if isinstance(obj, (float, np.floating)):
        f = float(obj)
        if not math.isfinite(f):
            return None
        return f if digits is None else round(f, digits)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj
