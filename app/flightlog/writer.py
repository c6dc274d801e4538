"""The flight recorder: :class:`app.core.loop.Recorder` onto an MCAP file, off the control loop.

How the runtime uses it::

    from app.flightlog import FlightRecorder, LiveView, flight_metadata, log_path

    meta = flight_metadata(config, mission, runtime=runtime_config, mission_source=toml_dict)
    live = LiveView(host="127.0.0.1", port=8765) if args.live else None   # Foxglove app: ws://127.0.0.1:8765
    with FlightRecorder(log_path("bench"), meta, live=live) as rec:       # flight_logs/2026-12-16T07-30-00Z_bench.mcap
        loop = FlightLoop(computer, link, recorder=rec)                   # rec.tick(...) every tick
        rec.add_metadata("autopilot", {"version": "v1.17.0", ...})       # once the link knows it
        rec.event(now_ns, "failsafe", "mocap lost for 0.5 s: land", "error")
        rec.telemetry(now_ns, "battery", {"voltage_v": 15.8, "remaining_pct": 82.0})
        ...
    if live: live.close()
    print(rec.path, rec.stats())

* Every ``tick`` / ``event`` / ``telemetry`` / ``add_metadata`` call appends one tuple to a
  bounded deque and returns (a few microseconds; nothing is serialised or copied on the
  caller's side except ``tuple(frames)``). Pass objects that are not mutated afterwards
  (``FlightLoop``'s commands, estimates and frames are fresh every tick). Calls are safe from any
  thread; times are integer nanoseconds on the flight clock.
* When the queue is full the call is dropped and counted (``stats()["dropped"]``, and the
  ``/flightlog/stats`` channel); ticks are dropped first: the last ``reserve`` places are kept for
  events, telemetry and metadata. Nothing blocks the caller, whatever the disk does.
* A writer thread serialises (JSON), writes MCAP (zstd chunks: about 0.6 GB an hour of flight,
  45 % less than LZ4 for 15 % more of the writer thread's CPU) and closes a chunk at least every
  ``chunk_max_age_s`` (default 0.5 s) or ``chunk_size_bytes``, so a ``kill -9`` loses less than a
  second and the file reads back up to its last complete chunk (:func:`app.flightlog.read_log`).
  It sleeps ``yield_s`` between queued items so the control loop can take the GIL quickly (it
  holds it for one tick's serialisation at a time, about 0.1 ms).
* ``close()`` drains the queue, writes the summary and closes the file; idempotent; the context
  manager calls it, and so does interpreter exit for a recorder still open.
* A disk that fails (full, read-only, an I/O error) never stops the flight: at the first failed
  write the file is cut back to its last complete record and nothing more goes to it (a record
  cut short is never followed by another), the messages are counted as lost, the live view
  goes on and is told. The recorder keeps :data:`RESERVE_BYTES` of the disk (an unlinked file)
  from the start (a disk without that much room refuses the log) and gives them back when the
  failure leaves no room for the MCAP metadata record :data:`LOSS_RECORD` (what failed and when,
  the messages on disk and lost; :data:`LOSS_REGION_BYTES`, padded) that it then writes after
  the last complete record. At close it overwrites that record in place with the final counts
  and the flight's own figures (:meth:`FlightRecorder.flight_figures`), and closes the file as a
  valid MCAP file (no summary section): the close needs no more room than the failure had.
  ``storage_problem()`` says what failed (the app tells the operator at once),
  ``log_note()`` says in one line what the log lacks, and ``flight_figures()`` gives the
  flight's figures from every tick taken, whatever reached the disk.
* Costs measured here at 250 Hz with ticks of the real loop body (``slung benchmark
  recorder``): ``tick()`` 2.6 us median on the caller's side; the writer thread about
  90 us of CPU per tick on an idle core (2-6 % of a core), ~1750 messages/s, ~170 KiB/s on disk
  (zstd chunks; LZ4's were ~310 KiB/s).
  The writer holds the GIL for one tick's messages at a time, and for about 0.5 ms when it closes
  a chunk; a loop that cannot wait that long for the GIL can lower ``sys.setswitchinterval``.

Channels and their schemas: :mod:`app.flightlog.schemas`.
"""

from __future__ import annotations

import atexit
import collections
import datetime as _dt
import enum
import errno as _errno
import json
import math
import os
import platform
import re
import sys
import threading
import time
import weakref
from dataclasses import fields, is_dataclass
from pathlib import Path
from typing import IO, Any
from collections.abc import Sequence

import numpy as np
import orjson
from mcap.data_stream import RecordBuilder
from mcap.records import DataEnd, Footer, Metadata
from mcap.writer import MCAP0_MAGIC, CompressionType, IndexType

from app.core.phases import SLUNG_PHASES
from app.core.validation import all_finite
from app.plumbing.threadname import name_os_thread
from app.plumbing.version import versions
from app.flightlog import schemas as S
from app.flightlog.schemas import log_offset_ns
from app.flightlog.fast_mcap import FastWriter
from app.flightlog.summary import FlightFigures

DEFAULT_LOG_DIR = "flight_logs"
_KIND_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]*$")

# queue item tags
_TICK, _EVENT, _TELEMETRY, _METADATA = 0, 1, 2, 3

_SEVERITY_ALIASES = {"warn": "warning", "err": "error", "critical": "fatal", "information": "info"}

#: room on the log's disk kept from the start and released when the disk fails, for the record
#: of why the log stops (:data:`LOSS_RECORD`, about 2-4 kB) and the file's closing records [bytes]
RESERVE_BYTES = 64 * 1024
#: name of the MCAP metadata record in which the recorder says why its log stops early
LOSS_RECORD = S.LOSS_RECORD
#: the size of that record in the file [bytes]: written at the failure, overwritten in place
#: with the final counts at close (so the close needs no more room than the failure had)
LOSS_REGION_BYTES = S.LOSS_REGION_BYTES
_SLUNG_PHASE_NAMES = frozenset(p.value for p in SLUNG_PHASES)


# --------------------------------------------------------------------------------------------
# file names and metadata

def log_path(kind: str, directory: str | os.PathLike = DEFAULT_LOG_DIR, now: _dt.datetime | None = None) -> Path:
    """A new log file name ``DIR/2026-12-16T07-30-00Z_<kind>.mcap`` (UTC; ``_2``, ``_3``, ... appended
    when the name exists). Creates ``directory``. ``kind``: letters, digits, ``_`` or ``-``."""
    if not isinstance(kind, str) or not _KIND_RE.match(kind):
        raise ValueError(f"log kind must be letters, digits, '_' or '-', got {kind!r}")
    now = now or _dt.datetime.now(_dt.UTC)
    stamp = now.astimezone(_dt.UTC).strftime("%Y-%m-%dT%H-%M-%SZ")
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    p = d / f"{stamp}_{kind}.mcap"
    n = 2
    while p.exists():
        p = d / f"{stamp}_{kind}_{n}.mcap"
        n += 1
    return p


def as_data(obj: Any, _depth: int = 0) -> Any:
    """Configuration objects as JSON data: dataclasses as dicts of their fields, other objects as
    ``{"class": name, <public attributes>}``, enums by value, numpy to lists; non-finite floats as
    the strings ``"nan"``, ``"inf"``, ``"-inf"`` (exact, unlike JSON's null)."""
    if _depth > 24:
        return repr(obj)
    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, enum.Enum):
        return as_data(obj.value, _depth + 1)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        f = float(obj)
        return f if math.isfinite(f) else ("nan" if f != f else ("inf" if f > 0 else "-inf"))
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.ndarray):
        return as_data(obj.tolist(), _depth + 1)
    if isinstance(obj, dict):
        return {str(k): as_data(v, _depth + 1) for k, v in obj.items()}
    if isinstance(obj, (list, tuple, set, frozenset)):
        return [as_data(v, _depth + 1) for v in obj]
    if isinstance(obj, (Path, os.PathLike)):
        return str(obj)
    if is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: as_data(getattr(obj, f.name), _depth + 1) for f in fields(obj)}
    if callable(obj) and not hasattr(obj, "__dict__"):
        return repr(obj)
    attrs = getattr(obj, "__dict__", None)
    if attrs is None or callable(obj):
        return repr(obj)
    return {"class": type(obj).__name__,
            **{k: as_data(v, _depth + 1) for k, v in attrs.items() if not k.startswith("_")}}




def flight_metadata(config: Any = None, mission: Any = None, *, runtime: Any = None, mission_source: Any = None,
                    autopilot_version: str | None = None, clock: str = "monotonic", extra: dict | None = None) -> dict:
    """The metadata record of a flight log: the full configuration (``FlightConfig``, the
    ``MissionSpec``, the runtime settings, and the mission's source data such as its TOML table)
    as data (:func:`as_data`), the versions (:func:`versions`), the clock of the log times
    and the command line.

    Clocks: the messages carry the flight clock (``t_ns`` fields: ``"monotonic"``,
    ``time.monotonic_ns()``, or ``"simulated"``, the simulated clock from 0); the MCAP log and
    publish times are UTC (UNIX epoch ns), the flight clock plus ``log_minus_flight_ns``, so
    Foxglove shows the real date and a log lines up with the autopilot's own (PX4's ULog). A
    simulated run is placed at the time it was made. :func:`app.flightlog.reader.read_log`
    gives the flight clock back."""
    if clock not in ("monotonic", "simulated"):
        raise ValueError(f"clock must be 'monotonic' or 'simulated', got {clock!r}")
    wall = time.time_ns()
    off = wall - time.monotonic_ns() if clock == "monotonic" else wall
    clk: dict = {"flight_clock": clock, "log_time": "utc", "log_minus_flight_ns": off}
    if clock == "monotonic":
        clk["wall_minus_flight_ns"] = off
    return {
        "versions": versions(autopilot_version),
        "config": as_data(config), "mission": as_data(mission), "runtime": as_data(runtime),
        "mission_source": as_data(mission_source), "clock": clk,
        "created_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "argv": list(sys.argv), "host": platform.node(), **as_data(extra or {}),
    }


# --------------------------------------------------------------------------------------------
# JSON (writer thread): orjson writes numpy arrays and scalars, enums and dataclasses itself, and
# every non-finite float as null; it is ~20x faster than the json module on float-heavy messages.

_ORJSON_OPTS = orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_NON_STR_KEYS


def _default(obj):
    """What orjson does not write itself: non-contiguous or odd-dtype arrays, reference samples."""
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if hasattr(obj, "pos_m"):  # a reference sample
        return obj.pos_m
    return str(obj)


def _dumps(msg) -> bytes:
    return orjson.dumps(msg, default=_default, option=_ORJSON_OPTS)


def _time(t_ns: int) -> dict:
    s, ns = divmod(int(t_ns), 1_000_000_000)
    return {"sec": max(s, 0), "nsec": ns if s >= 0 else 0}


def _xyz(v) -> dict:
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def _quat_xyzw(q_wxyz) -> dict:
    return {"x": float(q_wxyz[1]), "y": float(q_wxyz[2]), "z": float(q_wxyz[3]), "w": float(q_wxyz[0])}


_IDENTITY = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
_ORIGIN = {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": _IDENTITY}
_FOREVER = {"sec": 0, "nsec": 0}


def _entity(t: dict, frame_id: str, id_: str, *, spheres=(), cubes=(), lines=(), frame_locked=False) -> dict:
    return {"timestamp": t, "frame_id": frame_id, "id": id_, "lifetime": _FOREVER, "frame_locked": frame_locked,
            "metadata": [], "arrows": [], "cubes": list(cubes), "spheres": list(spheres), "cylinders": [],
            "lines": list(lines), "triangles": [], "texts": [], "models": []}


#: the cable's colour in the 3D view (/scene): magenta, seen on the app's light and dark
#: backgrounds alike (a near-white cable vanished on the light theme's grey)
CABLE_RGB = (0.85, 0.2, 0.65)


def _color(r, g, b, a=1.0) -> dict:
    return {"r": r, "g": g, "b": b, "a": a}


# --------------------------------------------------------------------------------------------
# storage: the file's bytes, the reserve, what a failure means

def storage_kind(exc: BaseException | None) -> str:
    """What a failed write means, for the operator: ``"disk full"``, ``"disk quota exceeded"``,
    ``"log folder read-only"``, ``"disk I/O error"``, ``"log file not writable"`` or ``"write error"``."""
    no = getattr(exc, "errno", None)
    return {_errno.ENOSPC: "disk full", _errno.EDQUOT: "disk quota exceeded", _errno.EROFS: "log folder read-only",
            _errno.EIO: "disk I/O error", _errno.EACCES: "log file not writable",
            _errno.EPERM: "log file not writable"}.get(no, "write error")


def _error_text(exc: BaseException) -> str:
    if isinstance(exc, OSError) and exc.strerror:
        name = _errno.errorcode.get(exc.errno, "") if exc.errno else ""
        return f"{exc.strerror} (errno {exc.errno}{', ' + name if name else ''})" if exc.errno else exc.strerror
    return f"{type(exc).__name__}: {exc}"


class _Stopped(OSError):
    """A write after the stream failed: nothing more goes to it."""


class _Sink:
    """The log's byte stream as the MCAP writer sees it. Every write is whole (a short write is
    continued) and counted; the end of the last whole write is a record boundary (the MCAP writer
    hands over whole records), ``good_end``. The first failed write is kept (``error``) and stops
    the stream: later writes raise :class:`_Stopped` and never reach it, so a record cut by a full
    disk is followed by nothing but what :meth:`append` writes after cutting it off."""

    def __init__(self, stream):
        self.stream = stream
        try:
            self.pos = int(stream.tell())
        except (AttributeError, OSError, ValueError, TypeError):
            self.pos = 0
        self.good_end = self.pos
        self.error: BaseException | None = None
        self._unsure = False  # a buffered stream's flush failed: where its bytes end is unknown

    def _write(self, data) -> int:
        mv = memoryview(data)
        total, done = mv.nbytes, 0
        try:
            while done < total:
                k = self.stream.write(mv[done:])
                if k is None:  # a stream that does not say: it took everything
                    done = total
                elif k <= 0:
                    raise OSError(_errno.EIO, "the stream took no bytes")
                else:
                    done += int(k)
        except Exception as exc:
            self.pos += done
            if self.error is None:
                self.error = exc
            raise
        self.pos += total
        self.good_end = self.pos
        return total

    def write(self, data) -> int:
        if self.error is not None:
            raise _Stopped(_errno.EIO, "the flight log's stream failed earlier")
        return self._write(data)

    def tell(self) -> int:
        return self.pos

    def flush(self) -> None:
        if self.error is not None:
            raise _Stopped(_errno.EIO, "the flight log's stream failed earlier")
        f = getattr(self.stream, "flush", None)
        if f is None:
            return
        try:
            f()
        except Exception as exc:
            self.error, self._unsure = exc, True
            raise

    def _cut_back(self) -> bool:
        """Drop the bytes of a write cut short (truncate to ``good_end``): True when the stream
        now ends at a record boundary."""
        if self._unsure:
            return False
        if self.pos == self.good_end:
            return True
        try:
            self.stream.truncate(self.good_end)
            self.stream.seek(self.good_end)
        except Exception:  # noqa: BLE001 - a stream that cannot: nothing may follow the cut record
            return False
        self.pos = self.good_end
        return True

    def append(self, data: bytes) -> int | None:
        """After a failure: cut a record cut short off and write ``data`` (whole records); the
        offset it starts at when all of it is in the stream, else None."""
        if not self._cut_back():
            return None
        at = self.pos
        try:
            self._write(data)
        except Exception:  # noqa: BLE001 - no room even now
            return None
        return at

    def overwrite(self, at: int, data: bytes) -> bool:
        """Write ``data`` over the bytes from ``at`` (written before: no more room needed) and
        leave the stream at the end of it; True when all of it was written."""
        if self._unsure or at + len(data) != self.pos:
            return False
        try:
            self.stream.seek(at)
            self.pos = at
            self._write(data)
        except Exception:  # noqa: BLE001 - cut it off then: a torn record must not stay
            self.good_end = at
            self._cut_back()
            return False
        return True


class _Reserve:
    """``nbytes`` of the disk of ``directory`` kept by an unlinked file (nothing is left behind,
    even by a ``kill -9``) until :meth:`release`. OSError when the disk has not that much room."""

    def __init__(self, directory: Path, nbytes: int):
        self.fd: int | None = None
        try:
            fd = os.open(directory, os.O_TMPFILE | os.O_RDWR, 0o600)  # Linux: a file with no name
        except (AttributeError, OSError):
            import tempfile

            fd, name = tempfile.mkstemp(prefix=".slung-log-reserve-", dir=directory)
            os.unlink(name)
        try:
            allocated = False
            fallocate = getattr(os, "posix_fallocate", None)
            if fallocate is not None:
                try:
                    fallocate(fd, 0, nbytes)
                    allocated = True
                except OSError as exc:
                    if exc.errno in (_errno.ENOSPC, _errno.EDQUOT):
                        raise
            if not allocated:  # a file system (or a system) without fallocate: write it
                block = bytes(min(nbytes, 1 << 16))
                left = nbytes
                while left > 0:
                    left -= os.write(fd, block[:left])
        except BaseException:
            os.close(fd)
            raise
        self.fd = fd

    def release(self) -> bool:
        """Give the room back (True when there was some to give)."""
        fd, self.fd = self.fd, None
        if fd is None:
            return False
        try:
            os.close(fd)
        except OSError:
            pass
        return True


def _loss_record_bytes(record: dict, final: bool, size: int = LOSS_REGION_BYTES) -> bytes | None:
    """The :data:`LOSS_RECORD` metadata record (and, ``final``, the data end, a footer without a
    summary section and the closing magic) as exactly ``size`` bytes (a ``pad`` field of
    spaces), so that the final record overwrites the one written at the failure in place and
    needs no more room on the disk. The flight's phases are shortened to fit; None when even
    the counts do not."""
    tail = b""
    if final:
        b = RecordBuilder()
        DataEnd(data_section_crc=0).write(b)
        Footer(summary_start=0, summary_offset_start=0, summary_crc=0).write(b)
        tail = b.end() + MCAP0_MAGIC

    def record_bytes(rec: dict, pad: int) -> bytes:
        b = RecordBuilder()
        text = json.dumps(as_data({**rec, "pad": " " * pad}), separators=(",", ":"), allow_nan=False)
        Metadata(name=LOSS_RECORD, metadata={"json": text}).write(b)
        return b.end()

    rec = dict(record)
    fl = rec.get("flight")
    for shorten in range(3):
        if shorten == 1 and isinstance(fl, dict):  # the phases without their reasons
            rec["flight"] = fl = {**fl, "phases": [{k: p[k] for k in ("t_s", "phase")} for p in fl.get("phases", ())]}
        elif shorten == 2 and isinstance(fl, dict):  # the last ones only
            rec["flight"] = fl = {**fl, "phases": list(fl.get("phases", ()))[-8:]}
        n = len(record_bytes(rec, 0)) + len(tail)
        if n <= size:
            data = record_bytes(rec, size - n) + tail
            return data if len(data) == size else None
    return None


# --------------------------------------------------------------------------------------------
# live view

class LiveView:
    """The Foxglove app's live connection: a foxglove-sdk WebSocket server (``ws://host:port``),
    bound to 127.0.0.1 unless told otherwise. A :class:`FlightRecorder` given this view sends it
    every message it writes to the file. ``port=0`` picks a free port (see :attr:`port`)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 8765, name: str = "slung"):
        import foxglove  # the live view is optional: the file does not need the SDK

        if not isinstance(port, int) or not 0 <= port <= 65535:
            raise ValueError(f"LiveView port must be an integer 0..65535, got {port!r}")
        self._fg = foxglove
        self.context = foxglove.Context()
        self.host = host
        self._server = foxglove.start_server(name=name, host=host, port=port, context=self.context)
        self.port: int = self._server.port
        self._channels: dict[str, Any] = {}
        self._closed = False

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def _channel(self, spec: S.ChannelSpec):
        ch = self._channels.get(spec.topic)
        if ch is None:
            schema = self._fg.Schema(name=spec.schema_name, encoding="jsonschema", data=spec.schema_bytes())
            ch = self._fg.Channel(spec.topic, schema=schema, message_encoding="json", context=self.context)
            self._channels[spec.topic] = ch
        return ch

    def _log(self, spec: S.ChannelSpec, data: bytes, log_time_ns: int) -> None:
        if not self._closed:
            self._channel(spec).log(data, log_time=max(int(log_time_ns), 0))

    def close(self) -> None:
        """Stop the server (idempotent)."""
        if not self._closed:
            self._closed = True
            self._server.stop()

    def __enter__(self) -> LiveView:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# --------------------------------------------------------------------------------------------
# the recorder

#: recorders not closed yet: closed at interpreter exit, so a program that forgets close() (or
#: leaves through an exception) still gets a complete file (the writer thread is a daemon)
_OPEN: weakref.WeakSet[FlightRecorder] = weakref.WeakSet()


@atexit.register
def _close_open_recorders() -> None:
    for rec in list(_OPEN):
        rec.close(timeout_s=10.0)

class FlightRecorder:
    """:class:`app.core.loop.Recorder` writing an MCAP flight log (module docstring).

    Parameters
    ----------
    path : str, Path or binary stream
        The new log file (never overwritten: an existing file is an error), or a writable
        binary stream (tests: ``io.BytesIO``; not closed by the recorder).
    metadata : dict
        The configuration and versions (:func:`flight_metadata`), written first as the MCAP
        metadata record ``"slung"`` and on ``/metadata``.
    live : LiveView, optional
        Also stream every message to the Foxglove app.
    queue_size : int
        Queued calls at most (default 4096, 16 s of ticks at 250 Hz); ``reserve`` of them only
        for events, telemetry and metadata.
    chunk_max_age_s, chunk_size_bytes : float, int
        A chunk is closed (and the file flushed to the OS) when it is this old or this big.
    viz_rate_hz : float
        Rate of the 3D view's ``/tf`` and ``/scene`` messages (decimated from the ticks).
    path_rate_hz, path_sample_hz, path_history_s : float
        ``/path/*`` messages per second, the spacing of their poses, and how far back they reach.
    poll_s, yield_s : float
        Writer thread: sleep when idle, and pause between two queued items (GIL hand-over).
    when_full : ``"drop"`` or ``"wait"``
        ``"drop"`` (real time): a call that finds the queue full is dropped and counted.
        ``"wait"`` (simulated time, offline tools): the call waits for room instead, so a run
        faster than the disk loses nothing. Never use ``"wait"`` on the control loop.
    start_ns : int, optional
        Flight-clock time of the opening metadata message [ns] (default ``time.monotonic_ns()``;
        the simulated-time runner passes its start time).
    """

    def __init__(self, path: str | os.PathLike | IO[bytes], metadata: dict, *, live: LiveView | None = None,
                 queue_size: int = 4096, reserve: int = 256, chunk_max_age_s: float = 0.5,
                 chunk_size_bytes: int = 512 * 1024, viz_rate_hz: float = 50.0, path_rate_hz: float = 2.0,
                 path_sample_hz: float = 10.0, path_history_s: float = 30.0, poll_s: float = 0.02,
                 yield_s: float = 5e-5, start_ns: int | None = None, when_full: str = "drop"):
        if not isinstance(metadata, dict):
            raise TypeError(f"FlightRecorder metadata must be a dict, got {type(metadata).__name__}")
        if not (isinstance(queue_size, int) and isinstance(reserve, int) and 0 <= reserve < queue_size):
            raise ValueError(f"FlightRecorder needs integers 0 <= reserve < queue_size, got {reserve!r}, {queue_size!r}")
        for name, val in (("chunk_max_age_s", chunk_max_age_s), ("viz_rate_hz", viz_rate_hz),
                          ("path_rate_hz", path_rate_hz), ("path_sample_hz", path_sample_hz),
                          ("path_history_s", path_history_s), ("poll_s", poll_s)):
            if not (isinstance(val, (int, float)) and math.isfinite(val) and val > 0):
                raise ValueError(f"FlightRecorder.{name} must be finite and > 0, got {val!r}")
        if chunk_max_age_s > 1.0:
            raise ValueError(f"FlightRecorder.chunk_max_age_s must be <= 1 s (a crash loses one chunk), got {chunk_max_age_s!r}")
        if when_full not in ("drop", "wait"):
            raise ValueError(f"FlightRecorder.when_full must be 'drop' or 'wait', got {when_full!r}")
        self._wait = when_full == "wait"
        self._meta = as_data(metadata)
        #: MCAP log time minus flight clock [ns] (flight_metadata's clock: UTC log times)
        self._log_offset_ns = log_offset_ns(self._meta)
        json.dumps(self._meta, allow_nan=False)  # fails here, not in the writer thread
        self._reserve: _Reserve | None = None
        if isinstance(path, (str, os.PathLike)):
            self.path: Path | None = Path(path)
            # the room for the record of a failed disk first: a disk without it refuses the log here
            self._reserve = _Reserve(self.path.parent, RESERVE_BYTES)
            try:
                # unbuffered: the MCAP writer hands over whole records (a chunk is one write), so
                # what the disk took is known to the byte when it fails
                self._stream = open(self.path, "xb", buffering=0)  # never overwrite a log
            except BaseException:
                self._reserve.release()
                raise
            self._own_stream = True
        else:
            self.path, self._stream, self._own_stream = None, path, False
        self._sink = _Sink(self._stream)
        #: the stream's offset where the chunk being built will start (the end of the last chunk
        #: written with its message indexes): a failed write of those indexes cuts back to here
        self._chunk_start = 0
        self._pending_of = None  # the writer's pending_messages (set once it has started)
        # storage: the first failed write (None: none), messages on disk then, lost since, and
        # whether the loss record is in the file (at the failure: "stopped"; at close: "closed")
        self._failure: dict | None = None
        self._on_disk: int | None = None
        self._lost = 0
        self._loss_written: str | None = None
        self._loss_at: int | None = None  # where that record starts in the file
        self.live = live
        # Every index, per-chunk message indexes included: the Foxglove app (and Lichtblick)
        # reads an indexed MCAP through them and refuses a chunk index without them ("chunk
        # index without message indexes", @mcap/core ChunkCursor), showing nothing of the log.
        # The writer keeps every chunk's index in memory for the summary written at close;
        # FastWriter keeps each as its record's bytes (about 0.2 kB a chunk with 11 channels,
        # about 4 chunks/s in a hold: 3 MB/h; the stock writer's objects took 1.2 kB).
        self._writer = FastWriter(self._sink, chunk_size=int(chunk_size_bytes), compression=CompressionType.ZSTD,
                                  index_types=IndexType.ALL)
        try:
            self._writer.start(profile="", library="slung flightlog")
        except BaseException:
            self._release_file()
            raise
        self._chunk_start = self._sink.good_end
        self._pending_of = getattr(self._writer, "pending_messages", None)
        self._chunk_max_age_s = float(chunk_max_age_s)
        self._viz_period_ns = int(1e9 / viz_rate_hz)
        self._path_period_ns = int(1e9 / path_rate_hz)
        self._path_sample_ns = int(1e9 / path_sample_hz)
        self._poll_s, self._yield_s = float(poll_s), float(yield_s)
        n_path = max(2, int(round(path_history_s * path_sample_hz)))
        self._path_ref: collections.deque = collections.deque(maxlen=n_path)
        self._path_load: collections.deque = collections.deque(maxlen=n_path)

        # caller side
        self._q: collections.deque = collections.deque()
        self._limit = queue_size
        self._tick_limit = queue_size - reserve
        self._closed = False
        self._enqueued = 0
        self._dropped = 0
        self._dropped_closed = 0  # of those, calls made after close()
        # writer side
        self._channel_ids: dict[str, int] = {}
        self._schema_ids: dict[tuple[str, bytes], int] = {}
        self._seq: dict[str, int] = {}
        self._specs: dict[str, S.ChannelSpec] = dict(S.CHANNELS)
        self._written = 0
        self._write_errors = 0
        self._first_error: str | None = None
        self._chunks = 0
        self._depth_max = 0
        self._cpu_s = 0.0
        self._last_t_ns = time.monotonic_ns() if start_ns is None else int(start_ns)
        self._written_at_flush = 0
        self._last_phase: str | None = None
        self._last_frame: tuple[int, int] | None = None
        self._last_viz_ns: int | None = None
        self._last_path_ns: int | None = None
        self._last_path_sample_ns: int | None = None
        self._finished = False
        # the flight's own figures, from every tick taken from the queue (flight_figures)
        self._fig: dict = {"first_ns": None, "last_ns": None, "ticks": 0}
        self._figs = FlightFigures()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._write_metadata(None, "slung", self._meta)
        if self._failure is not None:
            # the disk took not even the configuration: no log (a flight without one is not flown)
            err = self._sink.error
            self._release_file()
            if isinstance(err, OSError):
                raise err
            raise OSError(_errno.EIO, _error_text(err), str(self.path or "stream"))
        self._thread = threading.Thread(target=self._run, name="flightlog-writer", daemon=True)
        self._thread.start()
        _OPEN.add(self)

    # ---------------------------------------------------------------- caller side (Recorder)
    def tick(self, t_ns: int, frames: Sequence, status, command, estimate, sent_ns: int, abort: bool = False,
             capture_clock_offset_s: float | None = None, cause: str | None = None) -> None:
        q = self._q
        if self._closed or len(q) >= self._tick_limit:
            if not (self._wait and self._room(self._tick_limit)):
                self._dropped += 1
                if self._closed:
                    self._dropped_closed += 1
                return
        q.append((_TICK, t_ns, tuple(frames), status, command, estimate, sent_ns, abort, capture_clock_offset_s,
                  cause))
        self._enqueued += 1

    def event(self, t_ns: int, kind: str, text: str, severity: str = "info") -> None:
        self._put((_EVENT, t_ns, kind, text, severity))

    def telemetry(self, t_ns: int, kind: str, data: dict) -> None:
        self._put((_TELEMETRY, t_ns, kind, data))

    def add_metadata(self, name: str, data: dict, t_ns: int | None = None) -> None:
        """Another metadata record (e.g. the autopilot's version once connected); ``data`` as
        :func:`as_data` makes it. Queued like the other calls."""
        self._put((_METADATA, t_ns, str(name), data))

    def _put(self, item) -> None:
        if self._closed or len(self._q) >= self._limit:
            if not (self._wait and self._room(self._limit)):
                self._dropped += 1
                if self._closed:
                    self._dropped_closed += 1
                return
        self._q.append(item)
        self._enqueued += 1

    def _room(self, limit: int) -> bool:
        """``when_full="wait"``: wait until the queue is below ``limit`` (False: closed or the
        writer thread is gone)."""
        while len(self._q) >= limit:
            if self._closed or not self._thread.is_alive():
                return False
            time.sleep(self._poll_s / 4)
        return not self._closed

    def stats(self) -> dict:
        """Counters: enqueued, dropped (queue full or after close), written messages (handed to
        the MCAP writer), write errors (and the first one's text), queue depth now and at most,
        chunks, writer CPU [s]; after a failed disk ``on_disk`` (messages in the file) and ``lost``
        (messages made but not in the file), else None and 0."""
        return {"enqueued": self._enqueued, "dropped": self._dropped, "written": self._written,
                "write_errors": self._write_errors, "first_error": self._first_error, "queue_depth": len(self._q),
                "queue_depth_max": self._depth_max, "chunks": self._chunks, "writer_cpu_s": self._cpu_s,
                "on_disk": self._on_disk, "lost": self._lost}

    def storage_problem(self) -> dict | None:
        """The log's disk failure (None: none so far): ``kind`` (:func:`storage_kind`), ``error``
        (the OS's words), ``errno``, ``t_ns`` (flight clock: the last tick the writer had taken)
        and ``after_s`` (since the first tick; None before it). Safe from any thread."""
        f = self._failure
        return None if f is None else dict(f)

    @property
    def finished(self) -> bool:
        """The writer thread has closed the file (False while flying, or when close() gave up
        waiting for a disk that does not answer)."""
        return self._finished

    def log_note(self) -> str:
        """What the log lacks, in one line ("" when it holds everything it was given): a failed
        disk (what, when, the messages lost), calls dropped on a full queue, other write errors,
        a writer that had not finished."""
        parts = []
        f = self._failure
        if f is not None:
            at = f"after {f['after_s']:.1f} s" if f.get("after_s") is not None else "before the first tick"
            parts.append(f"log incomplete: {f['kind']} {at}, {self._lost} messages lost ({f['error']}); "
                         + ("the log says so at its end" if self._loss_written else
                            "the disk took not even the record of it"))
        drops = self._dropped - self._dropped_closed
        if drops:
            parts.append(f"{drops} recorder calls dropped (queue full)")
        if f is None and self._write_errors:
            parts.append(f"{self._write_errors} write errors (first: {self._first_error})")
        if self._closed and not self._finished:
            parts.append("the log's writer had not finished when the flight ended (a disk that does not answer?): "
                         "the file may end early")
        return "; ".join(parts)

    def flight_figures(self) -> dict:
        """The flight's own figures from every tick the recorder took (kept in memory, whatever
        reached the disk): ``phases`` (``t_s`` since the first tick, ``phase``, ``reason``),
        ``duration_s`` (first tick to last), ``rms_err_m`` and ``max_err_m`` (the load's tracking
        error in TRACK), ``min_tension_n`` (the estimated tension in the slung-load phases),
        ``bhat_final_n``, ``drag_v_final_n_s_m`` and ``drag_vz_final_n_s_m`` (the vehicle drag
        flown at the end, horizontal and vertical: the in-flight estimates), ``recorded_ticks``;
        keys without data are left out."""
        f = self._fig
        out = self._figs.figures()
        if f["first_ns"] is not None:
            out["duration_s"] = (f["last_ns"] - f["first_ns"]) * 1e-9
        out["recorded_ticks"] = f["ticks"]
        return out

    def close(self, timeout_s: float | None = None) -> None:
        """Drain the queue, write the summary, close the file (idempotent). ``timeout_s``: give
        up waiting for a stuck writer after this long (the file then stays as it is on disk)."""
        self._closed = True
        self._stop.set()
        _OPEN.discard(self)
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout_s)

    def __enter__(self) -> FlightRecorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---------------------------------------------------------------- writer thread
    def _run(self) -> None:
        name_os_thread()
        cpu0 = time.thread_time()
        last_flush = last_stats = time.monotonic()
        q = self._q
        try:
            while True:
                stopping = self._stop.is_set()
                depth = len(q)
                if depth > self._depth_max:
                    self._depth_max = depth
                while q:
                    self._process(q.popleft())
                    if q and self._yield_s:
                        time.sleep(self._yield_s)
                now = time.monotonic()
                if now - last_stats >= 1.0:
                    self._cpu_s = time.thread_time() - cpu0
                    self._write_stats()
                    last_stats = now
                if now - last_flush >= self._chunk_max_age_s:
                    self._flush()
                    last_flush = now
                if stopping and not q:
                    break
                self._stop.wait(self._poll_s)
        finally:
            self._cpu_s = time.thread_time() - cpu0
            self._finish()

    def _finish(self) -> None:
        with self._lock:
            if self._finished:
                return
            try:
                self._write_stats()
                if self._failure is None:
                    self._writer.finish()
                    self._sink.flush()
            except Exception as exc:  # noqa: BLE001 - the file is as far as it got
                self._error(exc)
            try:
                if self._failure is not None:
                    self._seal(final=True)
            finally:
                self._release_file(unlink=False)
                self._finished = True

    def _release_file(self, unlink: bool = True) -> None:
        """Close our own file (``unlink``: and remove it: the recorder could not start) and give
        the reserve back."""
        if self._own_stream:
            try:
                self._stream.close()
            except OSError as exc:
                if self._failure is None and self._sink.error is None:
                    self._error(exc)
            if unlink and self.path is not None:
                try:
                    self.path.unlink()
                except OSError:
                    pass
        if self._reserve is not None:
            self._reserve.release()

    def _flush(self) -> None:
        if self._failure is not None:
            return
        try:
            self._writer.flush()
            if self._pending_of is not None and self._pending_of() == 0:
                self._chunk_start = self._sink.good_end
            if self._written != self._written_at_flush:
                self._chunks += 1
                self._written_at_flush = self._written
        except Exception as exc:  # noqa: BLE001 - recorded by _error: the file stops, the flight goes on
            self._error(exc)

    def _error(self, exc: BaseException) -> None:
        self._write_errors += 1
        if self._first_error is None:
            self._first_error = f"{type(exc).__name__}: {exc}"
        if self._failure is None and self._sink.error is not None:
            self._stop_file()

    # ---------------------------------------------------------------- a failed disk
    def _stop_file(self) -> None:
        """The first failed write: nothing more goes to the file; what failed is recorded (in
        memory, on the live view and, in the room the reserve kept, at the end of the file)."""
        exc = self._sink.error
        first = self._fig["first_ns"]
        t = self._last_t_ns
        pending = self._writer.pending_messages() if hasattr(self._writer, "pending_messages") else 0
        if pending > 0 and self._sink.good_end > self._chunk_start:
            # the chunk record went in but its message indexes did not (the stock writer writes
            # them in two writes and resets its chunk only after both): cut the chunk off too,
            # so the file holds exactly the messages counted as on disk
            self._sink.good_end = self._chunk_start
        self._on_disk = max(self._written - pending, 0)
        self._lost += self._written - self._on_disk
        self._failure = {"kind": storage_kind(exc), "error": _error_text(exc), "errno": getattr(exc, "errno", None),
                         "t_ns": t, "after_s": None if first is None else max(t - first, 0) * 1e-9}
        self._seal(final=False)
        # the live view cannot read the file: it is told (the file's copy of this is lost)
        self._event(t, "flightlog", f"flight log stopped: {self.log_note()}", "error")

    def _loss_record(self, final: bool) -> dict:
        f = self._failure or {}
        fig = self._fig
        rec = {"state": "closed" if final else "stopped", **f,
               "messages_on_disk": self._on_disk, "messages_lost": self._lost,
               "calls_dropped": self._dropped - self._dropped_closed, "write_errors": self._write_errors,
               "first_tick_ns": fig["first_ns"], "last_tick_ns": fig["last_ns"]}
        if final:
            rec["flight"] = self.flight_figures()
        return rec

    def _seal(self, final: bool) -> None:
        """Write the loss record after the last complete record (at the failure), or over it
        (``final``: with the final counts, and close the file as a valid MCAP file); when the disk
        has no room, release the reserve and try again."""
        data = _loss_record_bytes(self._loss_record(final), final)
        if data is None:
            return
        if final and self._loss_at is not None and self._sink.overwrite(self._loss_at, data):
            self._loss_written = "closed"
            return
        if final and self._loss_at is not None:
            self._loss_at, self._loss_written = None, None  # the failure's record is gone: append
        for _ in range(2):
            at = self._sink.append(data)
            if at is not None:
                self._loss_at = at
                self._loss_written = "closed" if final else "stopped"
                return
            if self._reserve is None or not self._reserve.release():
                return

    def _process(self, item) -> None:
        try:
            tag = item[0]
            if tag == _TICK:
                self._tick(*item[1:])
            elif tag == _EVENT:
                self._event(*item[1:])
            elif tag == _TELEMETRY:
                self._telemetry(*item[1:])
            else:
                self._write_metadata(*item[1:])
        except Exception as exc:  # noqa: BLE001 - one bad item must not stop the log
            self._error(exc)

    def _emit(self, spec: S.ChannelSpec, log_time_ns: int, msg: dict) -> None:
        if self._failure is not None and self.live is None:
            self._lost += 1  # nowhere to go: not even serialised
            return
        data = _dumps(msg)
        t = max(int(log_time_ns), 0)
        if self._failure is None:
            topic = spec.topic
            cid = self._channel_ids.get(topic)
            if cid is None:
                key = (spec.schema_name, spec.schema_bytes())
                sid = self._schema_ids.get(key)
                if sid is None:
                    sid = self._schema_ids[key] = self._writer.register_schema(key[0], "jsonschema", key[1])
                cid = self._channel_ids[topic] = self._writer.register_channel(topic, "json", sid)
                self._seq[topic] = 0
            seq = self._seq[topic] = self._seq[topic] + 1
            self._written += 1  # handed over (in the file once its chunk is written)
            try:
                self._writer.add_message(cid, t + self._log_offset_ns, data, t + self._log_offset_ns, seq)
                if self._pending_of is not None and self._pending_of() <= 1:  # a chunk boundary just passed
                    self._chunk_start = self._sink.good_end
            except Exception as exc:
                if self._sink.error is None:
                    raise
                self._error(exc)  # the disk failed: the file stops here, the flight's messages go on
        else:
            self._lost += 1
        if self.live is not None:
            self.live._log(spec, data, t + self._log_offset_ns)

    # ---------------------------------------------------------------- messages
    def _figures(self, t_ns: int, phase: str, cmd, tel: dict, ref, est) -> None:
        """One tick into the flight's own figures (:meth:`flight_figures`), before anything is written."""
        f = self._fig
        if f["first_ns"] is None:
            f["first_ns"] = t_ns
        f["last_ns"] = t_ns
        f["ticks"] += 1
        figs = self._figs
        if phase != self._last_phase:
            figs.phase(t_ns, phase, str(cmd.reason))
        figs.controller(phase in _SLUNG_PHASE_NAMES, tel.get("tension_est_n"), tel.get("b_hat_n"),
                        tel.get("drag_v_n_s_m"), tel.get("drag_vz_n_s_m"))
        if phase == "track" and ref is not None and ref.shape == (3,) and est is not None:
            p = est.load_pos_m
            try:
                e = math.sqrt((float(p[0]) - ref[0]) ** 2 + (float(p[1]) - ref[1]) ** 2 + (float(p[2]) - ref[2]) ** 2)
            except (TypeError, IndexError, ValueError):
                return
            figs.track_error(e)

    def _tick(self, t_ns, frames, status, cmd, est, sent_ns, abort=False, offset_s=None, cause=None) -> None:
        t_ns = int(t_ns)
        self._last_t_ns = t_ns
        tel = cmd.telemetry or {}
        phase = cmd.phase.value if hasattr(cmd.phase, "value") else str(cmd.phase)
        ref = tel.get("load_ref_m")
        ref = None if ref is None else np.asarray(ref, float)
        self._figures(t_ns, phase, cmd, tel, ref, est)
        C = self._specs
        numbers = []
        for rf in frames:
            f = rf.frame
            numbers.append(int(f.frame_number))
            self._emit(C[S.TOPIC_MOCAP], rf.recv_ns, {
                "frame_number": int(f.frame_number), "capture_time_us": int(f.capture_time_us),
                "recv_ns": int(rf.recv_ns), "bridge_rx_time_ns": int(f.bridge_rx_time_ns), "tick_ns": t_ns,
                "bodies": [{"role": b.role, "pos_world_m": b.pos_world_m, "quat_wxyz": b.quat_wxyz,
                            "residual_mm": b.residual_mm, "tracked": bool(b.tracked)} for b in f.bodies]})
            if self._last_frame is None or f.frame_number > self._last_frame[0]:
                self._last_frame = (int(f.frame_number), int(f.capture_time_us))
        action = cmd.action.value if hasattr(cmd.action, "value") else str(cmd.action)
        att = status.attitude_quat_wxyz
        self._emit(C[S.TOPIC_TICK], t_ns, {
            "t_ns": t_ns, "sent_ns": int(sent_ns), "frame_numbers": numbers, "armed": bool(status.armed),
            "landed": bool(status.landed), "attitude_quat_wxyz": att,
            "phase": phase, "action": action, "abort": bool(abort),
            "capture_clock_offset_s": None if offset_s is None else float(offset_s),
            "telemetry_quat_wxyz": status.telemetry_quat_wxyz,
            "telemetry_t_s": status.telemetry_t_s if math.isfinite(status.telemetry_t_s) else None,
            "cause": cause if cause in S.TICK_CAUSES else None})
        lf = self._last_frame
        self._emit(C[S.TOPIC_SETPOINT], t_ns, {
            "t_ns": t_ns, "sent_ns": int(sent_ns), "rate_sp_frd_rad_s": cmd.rate_sp_frd_rad_s,
            "thrust_norm": float(cmd.thrust_norm), "action": action,
            "mocap_frame_number": None if lf is None else lf[0], "mocap_capture_time_us": None if lf is None else lf[1],
            "frames_in_tick": len(numbers)})
        ctl = {**tel, "t_ns": t_ns, "phase": phase, "reason": str(cmd.reason)}
        self._emit(C[S.TOPIC_CONTROLLER], t_ns, ctl)
        if est is not None:
            self._emit(C[S.TOPIC_ESTIMATE], t_ns, {
                "t_ns": t_ns, "load_pos_m": est.load_pos_m, "load_vel_m_s": est.load_vel_m_s,
                "load_acc_m_s2": est.load_acc_m_s2, "vehicle_pos_m": est.vehicle_pos_m,
                "vehicle_vel_m_s": est.vehicle_vel_m_s, "vehicle_pos_meas_m": est.vehicle_pos_meas_m,
                "vehicle_vel_meas_m_s": est.vehicle_vel_meas_m_s, "vehicle_acc_m_s2": est.vehicle_acc_m_s2,
                "cable_dir": est.cable_dir, "cable_rate_rad_s": est.cable_rate_rad_s,
                "cable_dist_m": est.cable_dist_m, "tension_est_n": est.tension_est_n,
                "vehicle_quat_wxyz": est.vehicle_quat_wxyz, "vehicle_age_s": est.vehicle_age_s,
                "load_age_s": est.load_age_s, "vehicle_ok": bool(est.vehicle_ok), "load_ok": bool(est.load_ok)})
        if ref is not None and ref.shape == (3,):
            acc = tel.get("load_ref_acc_m_s2")
            err = (np.asarray(est.load_pos_m, float) - ref) if est is not None else np.full(3, math.nan)
            self._emit(C[S.TOPIC_REFERENCE], t_ns, {
                "t_ns": t_ns, "phase": phase, "load_ref_m": ref, "load_ref_acc_m_s2": acc,
                "load_err_m": err})
        if phase != self._last_phase:
            self._emit(C[S.TOPIC_PHASE], t_ns, {"t_ns": t_ns, "phase": phase, "previous": self._last_phase,
                                                 "reason": str(cmd.reason)})
            self._last_phase = phase
        if est is not None:
            self._viz(t_ns, est, ref)

    def _viz(self, t_ns: int, est, ref) -> None:
        C = self._specs
        P, p, q = est.vehicle_pos_meas_m, est.load_pos_m, est.vehicle_quat_wxyz
        v_ok = P is not None and len(P) >= 3 and all_finite(P[:3]) and q is not None and all_finite(q)
        l_ok = p is not None and len(p) >= 3 and all_finite(p[:3])
        if self._last_path_sample_ns is None or t_ns - self._last_path_sample_ns >= self._path_sample_ns:
            self._last_path_sample_ns = t_ns
            if l_ok:
                self._path_load.append(_xyz(p))
            if ref is not None and len(ref) >= 3 and all_finite(ref[:3]):
                self._path_ref.append(_xyz(ref))
        if self._last_viz_ns is None or t_ns - self._last_viz_ns >= self._viz_period_ns:
            self._last_viz_ns = t_ns
            ts = _time(t_ns + self._log_offset_ns)  # the log time (UTC), as Foxglove shows it
            if v_ok:
                self._emit(C[S.TOPIC_TF], t_ns, {"timestamp": ts, "parent_frame_id": "world", "child_frame_id": "vehicle",
                                                  "translation": _xyz(P), "rotation": _quat_xyzw(q)})
            ents = []
            if v_ok:
                ents.append(_entity(ts, "vehicle", "vehicle", frame_locked=True, cubes=[
                    {"pose": _ORIGIN, "size": {"x": 0.35, "y": 0.35, "z": 0.08}, "color": _color(0.2, 0.4, 0.9, 0.8)}]))
            if l_ok:
                ents.append(_entity(ts, "world", "load", spheres=[
                    {"pose": {"position": _xyz(p), "orientation": _IDENTITY}, "size": {"x": 0.08, "y": 0.08, "z": 0.08},
                     "color": _color(1.0, 0.55, 0.0)}]))
            if v_ok and l_ok:
                ents.append(_entity(ts, "world", "cable", lines=[
                    {"type": 0, "pose": _ORIGIN, "thickness": 0.015, "scale_invariant": False,
                     "points": [_xyz(P), _xyz(p)], "color": _color(*CABLE_RGB), "colors": [], "indices": []}]))
            if ref is not None and len(ref) >= 3 and all_finite(ref[:3]):
                ents.append(_entity(ts, "world", "load_reference", spheres=[
                    {"pose": {"position": _xyz(ref), "orientation": _IDENTITY}, "size": {"x": 0.05, "y": 0.05, "z": 0.05},
                     "color": _color(0.1, 0.9, 0.3, 0.6)}]))
            if ents:
                self._emit(C[S.TOPIC_SCENE], t_ns, {"deletions": [], "entities": ents})
        if self._last_path_ns is None or t_ns - self._last_path_ns >= self._path_period_ns:
            self._last_path_ns = t_ns
            ts = _time(t_ns + self._log_offset_ns)
            for topic, pts in ((S.TOPIC_PATH_LOAD, self._path_load), (S.TOPIC_PATH_REFERENCE, self._path_ref)):
                if pts:
                    self._emit(C[topic], t_ns, {"timestamp": ts, "frame_id": "world",
                                                "poses": [{"position": x, "orientation": _IDENTITY} for x in pts]})

    def _event(self, t_ns, kind, text, severity) -> None:
        t_ns = int(t_ns)
        sev = _SEVERITY_ALIASES.get(str(severity).lower(), str(severity).lower())
        text = str(text)
        if sev not in S.SEVERITIES:
            text, sev = f"[{severity}] {text}", "info"
        C = self._specs
        self._emit(C[S.TOPIC_EVENTS], t_ns, {"t_ns": t_ns, "kind": str(kind), "text": text, "severity": sev})
        self._emit(C[S.TOPIC_LOG], t_ns, {"timestamp": _time(t_ns + self._log_offset_ns), "level": S.LOG_LEVEL[sev], "message": text,
                                          "name": f"slung/{kind}", "file": "", "line": 0})

    def _telemetry(self, t_ns, kind, data) -> None:
        t_ns = int(t_ns)
        topic = S.telemetry_topic(kind)
        spec = self._specs.get(topic)
        if spec is None:
            spec = self._specs[topic] = S.telemetry_channel(kind)
        msg = {**data, "t_ns": t_ns}
        self._emit(spec, t_ns, msg)

    def _write_metadata(self, t_ns, name, data) -> None:
        t = self._last_t_ns if t_ns is None else int(t_ns)
        d = as_data(data)
        text = json.dumps(d, separators=(",", ":"), allow_nan=False)
        if self._failure is None:
            try:
                self._writer.add_metadata(name, {"json": text})
            except Exception as exc:
                if self._sink.error is None:
                    raise
                self._error(exc)
        self._emit(self._specs[S.TOPIC_METADATA], t, {"t_ns": t, "name": name, "data": d})

    def _write_stats(self) -> None:
        s = self.stats()
        self._emit(self._specs[S.TOPIC_STATS], self._last_t_ns, {
            "t_ns": self._last_t_ns, **{k: s[k] for k in ("enqueued", "dropped", "written", "write_errors",
                                                          "queue_depth", "queue_depth_max", "chunks")},
            "writer_cpu_s": float(s["writer_cpu_s"])})
