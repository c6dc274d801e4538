"""Waiting for a line of a child process's output (the bench's processes, PX4's console)."""

from __future__ import annotations

import re
import threading
import time
from collections.abc import Callable


def first_match(cond: threading.Condition, lines: list[str], pattern: str, timeout_s: float, since: int = 0,
                ended: Callable[[], bool] = lambda: False) -> tuple[re.Match | None, str]:
    """(the first line of ``lines[since:]`` matching ``pattern``, "") as ``lines`` grows (its
    reader appends under ``cond`` and notifies it), or (None, "ended") once ``ended()`` is true
    with no match, or (None, "timeout") after ``timeout_s``."""
    rx = re.compile(pattern)
    deadline = time.monotonic() + timeout_s
    seen = since
    with cond:
        while True:
            for line in lines[seen:]:
                m = rx.search(line)
                if m:
                    return m, ""
            seen = len(lines)
            if ended():
                return None, "ended"
            left = deadline - time.monotonic()
            if left <= 0:
                return None, "timeout"
            cond.wait(min(left, 0.2))
