"""Helpers shared by the test files (``from helpers import ...``: pytest puts tests/ on the
import path, as it does for ``from conftest import``)."""

from __future__ import annotations

import psutil


def alive(pids) -> list[int]:
    """The processes of ``pids`` still running (a zombie counts as gone)."""
    out = []
    for pid in pids:
        try:
            if psutil.Process(pid).status() != psutil.STATUS_ZOMBIE:
                out.append(pid)
        except psutil.NoSuchProcess:
            pass
    return out
