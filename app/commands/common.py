"""Small helpers shared by subcommands: JSON summaries and percentiles."""

from __future__ import annotations

import json
import math
import socket
from pathlib import Path

import numpy as np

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


def free_local_port(kind: int = socket.SOCK_STREAM) -> int:
    """A port on 127.0.0.1 that was free a moment ago (``socket.SOCK_STREAM`` TCP or
    ``socket.SOCK_DGRAM`` UDP), for benchmarks and tests that start their own servers."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
