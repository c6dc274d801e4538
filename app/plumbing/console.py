"""The operator's console lines without the repeats: :class:`QuietRepeats`.

A failsafe, a heartbeat that flaps, a source of warnings that fires every tick would otherwise
print the same line again and again, burying the lines that matter. Each distinct line is printed
the first time; the same line again within ``quiet_s`` of its last printing is only counted; when
it comes again after that it is printed with the count of the repeats it stood for, and
:meth:`QuietRepeats.flush` (at the end of the flight) prints every line still owed a count. Only
the console is quieted: the flight log keeps every event (the callers record before they print).

    quiet = QuietRepeats(lambda s: print("slung fly: " + s, file=sys.stderr), quiet_s=10.0)
    quiet("autopilot heartbeat lost")     # printed
    quiet("autopilot heartbeat lost")     # counted
    ...
    quiet.flush()                         # "autopilot heartbeat lost (repeated 1 more time)"
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable


def _times(n: int) -> str:
    return f"{n} time" if n == 1 else f"{n} times"


class QuietRepeats:
    """Print each distinct line once per ``quiet_s`` [s], with the count of what it stood for
    (module docstring). ``write`` prints one line; ``clock`` (seconds, monotonic) is injectable for
    tests; at most ``max_lines`` distinct lines are remembered (the oldest printed forgotten first,
    its pending count printed then). Thread-safe: the runtime's threads and the asyncio loop share it."""

    def __init__(self, write: Callable[[str], None], quiet_s: float = 10.0,
                 clock: Callable[[], float] = time.monotonic, max_lines: int = 512):
        if not quiet_s >= 0.0:
            raise ValueError(f"QuietRepeats.quiet_s must be >= 0 s, got {quiet_s!r}")
        self._write = write
        self.quiet_s = float(quiet_s)
        self._clock = clock
        self._max = int(max_lines)
        self._seen: dict[str, list] = {}  # text -> [last printed at, repeats since]
        self._lock = threading.Lock()
        self.printed = 0
        self.suppressed = 0

    def __call__(self, text: str) -> None:
        text = str(text)
        with self._lock:
            now = self._clock()
            st = self._seen.get(text)
            if st is not None and now - st[0] < self.quiet_s:
                st[1] += 1
                self.suppressed += 1
                return
            line = text
            if st is not None and st[1]:
                line = f"{text} (repeated {_times(st[1])} in the {now - st[0]:.0f} s since it was last shown)"
            self._seen.pop(text, None)
            self._seen[text] = [now, 0]  # newest last: the oldest printed is the first forgotten
            out = [line]
            while len(self._seen) > self._max:
                old, (_, n) = next(iter(self._seen.items()))
                del self._seen[old]
                if n:
                    out.append(f"{old} (repeated {_times(n)} more)")
            self.printed += len(out)
        for ln in out:
            self._write(ln)

    def flush(self) -> None:
        """Print the count of every line repeated since it was last shown (and forget it)."""
        with self._lock:
            out = [f"{t} (repeated {_times(st[1])} more)" for t, st in self._seen.items() if st[1]]
            for st in self._seen.values():
                st[1] = 0
            self.printed += len(out)
        for ln in out:
            self._write(ln)
