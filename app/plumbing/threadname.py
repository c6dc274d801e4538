"""The operating system's name of the calling thread (Linux: ``/proc/PID/task/TID/comm``).

Python's thread names live in the interpreter only; naming the OS thread too lets a tool
outside the process attribute CPU time to it (``slung benchmark bench`` reads every thread's
CPU time with psutil and its name from ``comm``; ``top -H`` and ``py-spy`` show it too).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys
import threading

_PR_SET_NAME = 15
_libc = None


def name_os_thread(name: str | None = None) -> bool:
    """Give the calling thread ``name`` (default: its Python name), cut to the 15 bytes Linux
    keeps. True when set; False where the OS has no such call (nothing else happens)."""
    global _libc
    if not sys.platform.startswith("linux"):
        return False
    text = (name if name is not None else threading.current_thread().name).encode("ascii", "replace")[:15]
    try:
        if _libc is None:
            _libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        return _libc.prctl(_PR_SET_NAME, ctypes.c_char_p(text), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False
