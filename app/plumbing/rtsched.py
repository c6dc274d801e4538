"""Real-time scheduling of the calling thread (Linux ``SCHED_FIFO``), asked for, never required.

``request_fifo(N)`` (1..99) makes the calling thread ``SCHED_FIFO`` at priority ``N``: the
kernel then runs it before every normal (``SCHED_OTHER``) thread as soon as it wakes, so a
loop that sleeps most of its period wakes on time however busy the machine is. It needs
``CAP_SYS_NICE`` (root, or ``RLIMIT_RTPRIO``); a refusal is returned as text, and the thread
goes on at normal priority (the caller reports it: the simulator's physics thread, the flight
app's control loop).

A ``SCHED_FIFO`` thread that never blocks would take its CPU from every normal thread. Linux
throttles real-time threads to ``/proc/sys/kernel/sched_rt_runtime_us`` per
``sched_rt_period_us`` (950 ms per 1 s by default: 5 % is left to the rest), which
:func:`rt_throttle` reads. The project's real-time threads sleep between ticks (the control
loop's schedule blocks on its wake signal, the physics thread sleeps without spinning).
"""

from __future__ import annotations

import os


def request_fifo(priority: int, tid: int = 0) -> str:
    """Make thread ``tid`` (Linux thread id, ``threading.Thread.native_id``; 0: the calling
    thread) SCHED_FIFO at ``priority`` (0: leave it; 1..99). Returns what became of it:
    ``"off"``, ``"SCHED_FIFO N"`` or ``"refused (reason)"``."""
    if isinstance(priority, bool) or not isinstance(priority, int) or not 0 <= priority <= 99:
        raise ValueError(f"rt priority must be an int in 0..99, got {priority!r}")
    if priority == 0:
        return "off"
    try:
        os.sched_setscheduler(int(tid), os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as exc:
        return f"refused ({exc})"
    return f"SCHED_FIFO {priority}"


def process_fifo(priority: int) -> None:
    """For ``subprocess.Popen(preexec_fn=...)``: the child process (and every thread it starts,
    which inherit the policy) SCHED_FIFO at ``priority``; a refusal leaves it at normal priority."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError):
        pass


def thread_policy(tid: int = 0) -> str:
    """The scheduling of thread ``tid`` (0: the caller) as text, e.g. ``"SCHED_FIFO 50"``."""
    try:
        pol = os.sched_getscheduler(tid)
        prio = os.sched_getparam(tid).sched_priority
    except (OSError, AttributeError) as exc:
        return f"unknown ({exc})"
    names = {os.SCHED_OTHER: "SCHED_OTHER", os.SCHED_FIFO: "SCHED_FIFO", os.SCHED_RR: "SCHED_RR"}
    return f"{names.get(pol, str(pol))} {prio}" if pol in (os.SCHED_FIFO, os.SCHED_RR) else names.get(pol, str(pol))


def rt_throttle() -> str:
    """The kernel's real-time throttling, e.g. ``"950000/1000000 us"`` (``"-1/..."``: none)."""
    try:
        with open("/proc/sys/kernel/sched_rt_runtime_us") as f:
            run = f.read().strip()
        with open("/proc/sys/kernel/sched_rt_period_us") as f:
            per = f.read().strip()
    except OSError:
        return "unknown"
    return f"{run}/{per} us"
