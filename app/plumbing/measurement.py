"""The metadata every measurement's JSON carries (``--json FILE`` of ``slung benchmark``,
``slung faults``, ``slung montecarlo``, ``slung soak``): what was measured (``kind``), when
(``date``, UTC ISO 8601, at the start; ``finished`` at the end), on which code (``commit``,
:func:`app.plumbing.version.git_commit`) and on which machine (``machine``: cores, CPU model,
load averages at the start and at the end). A figure measured on a shared machine means little
without the load beside it, so the load is part of the record, not a comment.

``docs/measurements/`` is generated from such records (``python -m
app.benchmarks.measurement_pages``)."""

from __future__ import annotations

import datetime as _dt
import os
import platform
from pathlib import Path

from app.plumbing.jsonsafe import write_json
from app.plumbing.version import git_commit

#: the fields :func:`stamp` adds (a record without them is not a measurement record)
META_FIELDS = ("kind", "date", "commit", "machine")


def utc_now_iso() -> str:
    """Now in UTC, ISO 8601 to the second: ``2026-12-24T17:13:44Z``."""
    return _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


def load_average() -> list[float] | None:
    """The 1, 5 and 15 minute load averages; None where the platform has none."""
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except (AttributeError, OSError):
        return None


def cpu_model(cpuinfo: Path = Path("/proc/cpuinfo")) -> str:
    """The CPU's model name (Linux's ``/proc/cpuinfo``; elsewhere what :mod:`platform` says)."""
    try:
        for line in cpuinfo.read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def machine(load_start: list[float] | None = None) -> dict:
    """The machine's cores, CPU model, Python, and its load averages now (``load_average``)
    and, when given, at the measurement's start (``load_average_start``)."""
    out = {"cores": os.cpu_count(), "cpu_model": cpu_model(), "python": platform.python_version(),
           "load_average": load_average()}
    if load_start is not None:
        out["load_average_start"] = load_start
    return out


def start() -> dict:
    """What :func:`stamp` needs from the measurement's start: the time and the load."""
    return {"date": utc_now_iso(), "load_average_start": load_average()}


def stamp(figures: dict, kind: str, started: dict | None = None) -> dict:
    """``figures`` with the metadata of :data:`META_FIELDS` (and ``finished``) added; a key
    of the figures with one of those names is refused rather than overwritten."""
    clash = sorted(set(figures) & {*META_FIELDS, "finished"})
    if clash:
        raise ValueError(f"measurement figures already hold the metadata key(s) {clash}: rename them")
    started = started or start()
    return {**figures, "kind": kind, "date": started["date"], "finished": utc_now_iso(),
            "commit": git_commit(), "machine": machine(started.get("load_average_start"))}


def write_measurement(path: str | Path | None, figures: dict, kind: str, started: dict | None = None) -> None:
    """Write ``figures`` stamped (:func:`stamp`) as JSON to ``path`` (no-op when None)."""
    if path is None:
        return
    write_json(path, stamp(figures, kind, started))
