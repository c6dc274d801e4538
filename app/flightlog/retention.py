"""Log retention: keep a log folder within a size budget by removing its oldest flight logs.

``slung fly --log-keep-gb G`` calls :func:`prune` before it opens the new log: while the
``*.mcap`` files directly in the folder add up to more than G GB, the oldest (by modification
time) goes, and each removal is reported. Nothing else is touched (other files, sub-folders,
the log about to be written); without the option nothing is ever removed.
"""

from __future__ import annotations

import math
from pathlib import Path


def prune(folder: str | Path, keep_bytes: float) -> list[tuple[Path, int]]:
    """Remove the oldest ``*.mcap`` logs of ``folder`` until the rest add up to at most
    ``keep_bytes``; returns the removed (path, size). A file that cannot be removed stops the
    pruning (OSError propagates: the caller says so)."""
    if not (isinstance(keep_bytes, (int, float)) and math.isfinite(keep_bytes) and keep_bytes >= 0):
        raise ValueError(f"log retention: the budget must be a size >= 0, got {keep_bytes!r}")
    d = Path(folder)
    if not d.is_dir():
        return []
    logs = []
    for p in d.glob("*.mcap"):
        try:
            st = p.stat()
        except OSError:
            continue
        if p.is_file():
            logs.append((st.st_mtime, p.name, p, st.st_size))
    logs.sort()
    total = sum(x[3] for x in logs)
    removed = []
    for _, _, p, size in logs:
        if total <= keep_bytes:
            break
        p.unlink()
        removed.append((p, size))
        total -= size
    return removed
