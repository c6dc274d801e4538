"""Helpers shared by the test files (``from helpers import ...``: pytest puts tests/ on the
import path, as it does for ``from conftest import``)."""

from __future__ import annotations

import psutil

#: The smallest mission the README allows: a hold, every other table left to its defaults.
SMALLEST_MISSION = """
[mission.reference]
kind = "hold"
position_m = [0.0, 0.0, 1.0]
duration_s = 5.0
"""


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
