"""Small helpers shared by subcommands: JSON summaries and percentiles."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from app.plumbing.net import free_local_port  # noqa: F401 - re-exported for the commands and tests

from app.plumbing.stats import percentiles  # noqa: F401 - the commands' import path


def _clean(obj):
    """JSON-safe copy: numpy scalars to Python, non-finite floats to None."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        f = float(obj)
        return f if math.isfinite(f) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def write_json(path: str | Path | None, summary: dict) -> None:
    """Write ``summary`` as indented JSON to ``path`` (no-op when path is None)."""
    if path is None:
        return
    p = Path(path)
    if p.parent != Path(""):
        p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(_clean(summary), indent=2, sort_keys=True) + "\n")
