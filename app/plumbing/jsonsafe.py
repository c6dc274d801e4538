"""JSON-safe copies of result data (summaries, review figures): numpy scalars and arrays to
Python, non-finite floats to None (JSON has no NaN), keys to strings; and the JSON report
writer of every command and benchmark (``--json FILE``)."""

from __future__ import annotations

import json
import math
from pathlib import Path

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


def number_or(x, default: float = math.nan) -> float:
    """A value read from JSON as a float when it is a number (``bool`` is not), else
    ``default``: null (a non-finite float written by :func:`json_safe`), a missing field
    (``None`` from ``.get``), or anything else."""
    return float(x) if isinstance(x, (int, float)) and not isinstance(x, bool) else default


def write_json(path: str | Path | None, summary: dict) -> None:
    """Write ``summary`` as indented JSON to ``path`` (no-op when path is None)."""
    if path is None:
        return
    p = Path(path)
    if p.parent != Path(""):
        p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(json_safe(summary), indent=2, sort_keys=True) + "\n")
