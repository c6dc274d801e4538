"""Read a flight log back: ``read_log(path) -> FlightLog``.

A complete file and a truncated one (the recorder was killed) read the same way: the bytes up to
the end of the last complete MCAP record go through the ``mcap`` package's stream reader (chunk
CRCs checked); whatever follows (the chunk being written at the crash) is reported in
``FlightLog.note`` with the byte offset and the last log time read.

    log = read_log("flight_logs/2026-12-16T07-30-00Z_bench.mcap")
    sp = log["/setpoint"]                        # ChannelData
    sp.t_ns                                      # int64 log times [ns, flight clock]
    log.log_minus_flight_ns                      # + that: the file's UTC log times (UNIX epoch ns)
    sp.field("rate_sp_frd_rad_s")                # (N, 3) float, null -> NaN
    sp.field("mocap_frame_number")               # (N,) float (null -> NaN) or int64 when never null
    log.metadata["slung"]["config"]              # the configuration as written
    log.truncated, log.note
    log.loss                                     # the recorder's record of a failed disk (None: none)
    for t in log.tick_inputs(): ...              # what each tick consumed, for replay

A log whose disk failed during the flight ends with the recorder's :data:`LOSS_RECORD` (what
failed, when, the messages on disk and lost, the flight's own figures): it reads as
``truncated`` (it stops before the flight's end) with a note built from that record; a file
that stops without any such record says so, and that what came after is unknown.
"""

from __future__ import annotations

import io
import json
import math
import os
import shutil
import struct
from dataclasses import dataclass, field
from pathlib import Path
from collections.abc import Callable

import numpy as np
import orjson
from mcap.exceptions import EndOfFile, McapError
from mcap.records import Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import CRCValidationError, StreamReader

from app.core.errors import SlungError
from app.core.flight import VehicleStatus
from slung_wire.mocap_types import BodySample, MocapFrame
from app.flightlog.schemas import LOSS_RECORD, LOSS_REGION_BYTES, log_offset_ns
from app.core.loop import ReceivedFrame
from app.plumbing.jsonsafe import number_or

_MAGIC = b"\x89MCAP0\r\n"
_OP_FOOTER = 0x02


class LogReadError(SlungError, ValueError):
    """The file is not a readable flight log (names the file and why)."""


@dataclass
class ChannelData:
    """One channel's messages in file order (the writer's order)."""

    topic: str
    schema_name: str
    schema: dict
    records: list[dict] = field(default_factory=list)
    log_time_list: list[int] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.records)

    @property
    def t_ns(self) -> np.ndarray:
        """MCAP log times [ns, flight clock], int64."""
        return np.asarray(self.log_time_list, dtype=np.int64)

    def fields(self) -> list[str]:
        names: dict[str, None] = {}
        for r in self.records:
            names.update(dict.fromkeys(r))
        return list(names)

    def field(self, name: str) -> np.ndarray:
        """Field ``name`` of every message as an array: numbers (null -> NaN) as float (int64 when
        all are integers), arrays of numbers as (N, k) float, booleans as bool, anything else as
        an object array. A message without the field counts as null."""
        vals = [r.get(name) for r in self.records]
        if not self.records:
            return np.zeros(0)
        if all(isinstance(v, bool) for v in vals):
            return np.asarray(vals, dtype=bool)
        if all(isinstance(v, int) and not isinstance(v, bool) for v in vals):
            return np.asarray(vals, dtype=np.int64)
        if all(v is None or (isinstance(v, (int, float)) and not isinstance(v, bool)) for v in vals):
            return np.asarray([math.nan if v is None else float(v) for v in vals], dtype=float)
        lists = [v for v in vals if isinstance(v, list)]
        if lists and all(v is None or isinstance(v, list) for v in vals):
            k = len(lists[0])
            if all(len(v) == k for v in lists) and all(x is None or isinstance(x, (int, float)) for v in lists for x in v):
                out = np.full((len(vals), k), math.nan)
                for i, v in enumerate(vals):
                    if v is not None:
                        out[i] = [math.nan if x is None else x for x in v]
                return out
        arr = np.empty(len(vals), dtype=object)
        arr[:] = vals
        return arr


def _tuple(v, n: int) -> tuple:
    return (math.nan,) * n if v is None else tuple(number_or(x) for x in v)


def frame_from_record(r: dict) -> ReceivedFrame:
    """A ``/mocap/frames`` record as the :class:`ReceivedFrame` the loop consumed (null -> NaN)."""
    bodies = tuple(BodySample(b["role"], _tuple(b["pos_world_m"], 3), _tuple(b["quat_wxyz"], 4), number_or(b["residual_mm"]),
                              bool(b["tracked"])) for b in r["bodies"])
    return ReceivedFrame(MocapFrame(int(r["frame_number"]), int(r["capture_time_us"]), int(r["bridge_rx_time_ns"]),
                                    bodies), int(r["recv_ns"]))


@dataclass(frozen=True)
class TickInput:
    """What one recorded tick consumed: its time [ns, flight clock], the frames (in order) and
    the vehicle status it read; ``abort`` the abort input it stepped with and
    ``capture_clock_offset_s`` the capture clock offset [s] applied before its step (None: none;
    ``has_inputs``: false for a log written before both were recorded)."""

    t_ns: int
    frames: tuple
    status: VehicleStatus
    abort: bool = False
    capture_clock_offset_s: float | None = None
    has_inputs: bool = False


@dataclass
class FlightLog:
    """A flight log read back (:func:`read_log`)."""

    path: str
    channels: dict[str, ChannelData]
    metadata: dict[str, dict]
    truncated: bool
    note: str
    size_bytes: int
    complete_bytes: int
    start_ns: int | None
    end_ns: int | None
    message_count: int
    #: the recorder's record of a failed disk (:data:`LOSS_RECORD`: ``state`` "stopped" at the
    #: failure or "closed" with the final counts, ``kind``, ``error``, ``after_s``,
    #: ``messages_on_disk``, ``messages_lost``, ``calls_dropped``, ``flight`` the flight's own
    #: figures), None when the log has none
    loss: dict | None = None
    #: the file's MCAP log times minus the flight clock [ns]: UTC log times (UNIX epoch) of
    #: :func:`app.flightlog.writer.flight_metadata`; 0 for a log whose log times are the flight clock
    log_minus_flight_ns: int = 0

    def __getitem__(self, topic: str) -> ChannelData:
        try:
            return self.channels[topic]
        except KeyError:
            raise KeyError(f"{self.path} has no channel {topic!r} (it has: {', '.join(sorted(self.channels))})") from None

    def __contains__(self, topic: str) -> bool:
        return topic in self.channels

    def get(self, topic: str) -> ChannelData | None:
        return self.channels.get(topic)

    @property
    def topics(self) -> list[str]:
        return sorted(self.channels)

    @property
    def events(self) -> list[dict]:
        ch = self.channels.get("/events")
        return list(ch.records) if ch else []

    def tick_inputs(self) -> list[TickInput]:
        """The loop body's inputs of every recorded tick (``/tick`` with its ``/mocap/frames``),
        in order: feed them to a ``FlightLoop`` to replay the flight."""
        frames = {}
        mf = self.channels.get("/mocap/frames")
        for r in (mf.records if mf else ()):
            frames[(r["tick_ns"], r["frame_number"])] = r
        out = []
        tk = self.channels.get("/tick")
        for r in (tk.records if tk else ()):
            t = r["t_ns"]
            fr = tuple(frame_from_record(frames[(t, n)]) for n in r["frame_numbers"] if (t, n) in frames)
            att = r["attitude_quat_wxyz"]
            off = r.get("capture_clock_offset_s")
            tq, tt = r.get("telemetry_quat_wxyz"), r.get("telemetry_t_s")
            out.append(TickInput(t, fr, VehicleStatus(armed=bool(r["armed"]), landed=bool(r["landed"]),
                                                      attitude_quat_wxyz=None if att is None else _tuple(att, 4),
                                                      telemetry_quat_wxyz=None if tq is None else _tuple(tq, 4),
                                                      telemetry_t_s=math.nan if tt is None else float(tt)),
                                 abort=bool(r.get("abort", False)), capture_clock_offset_s=None if off is None else float(off),
                                 has_inputs="abort" in r))
        return out

    @property
    def duration_s(self) -> float:
        if self.start_ns is None or self.end_ns is None:
            return 0.0
        return (self.end_ns - self.start_ns) * 1e-9


def _complete_prefix(fh, n: int) -> tuple[int, bool]:
    """(end of the last complete record, footer seen) by walking the record framing (opcode u8,
    length u64 little-endian, body) of the open file ``fh`` of ``n`` bytes: 9 bytes read a record."""
    pos = len(_MAGIC)
    end = pos
    while pos + 9 <= n:
        fh.seek(pos)
        head = fh.read(9)
        if len(head) < 9:
            break
        op, length = struct.unpack("<BQ", head)
        nxt = pos + 9 + length
        if nxt > n:
            break
        pos = end = nxt
        if op == _OP_FOOTER:  # complete only with the closing magic
            fh.seek(end)
            if fh.read(len(_MAGIC)) == _MAGIC:
                return end + len(_MAGIC), True
            return end, False
    return end, False


class _Prefix(io.RawIOBase):
    """The first ``end`` bytes of an open file as a stream (read, not mapped: the pages read
    stay the page cache's, not this process's resident memory)."""

    def __init__(self, fh, end: int):
        self._fh, self._end, self._pos = fh, end, 0
        fh.seek(0)

    def readable(self) -> bool:
        return True

    def readinto(self, b) -> int:
        n = min(len(b), self._end - self._pos)
        if n <= 0:
            return 0
        got = self._fh.readinto(memoryview(b)[:n])
        self._pos += got or 0
        return got or 0


def read_log(path: str | Path, topics=None,
             on_record: Callable[[str, int, dict], None] | None = None) -> FlightLog:
    """Read a flight log (complete or truncated by a crash); see the module docstring.

    ``topics`` (a set of channel topics) decodes only those channels' messages (the others are
    still counted and timed); ``on_record(topic, log_time_ns, record)`` receives each decoded
    message instead of keeping it in ``FlightLog.channels``, so a long flight's log is read
    in constant memory (the file is read in 1 MB pieces, never whole)."""
    p = Path(path)
    try:
        fh = open(p, "rb")
    except OSError as exc:
        raise LogReadError(f"cannot read flight log {p}: {exc.strerror or exc}") from None
    with fh:
        try:
            size = os.fstat(fh.fileno()).st_size
            magic = fh.read(len(_MAGIC))
        except OSError as exc:
            raise LogReadError(f"cannot read flight log {p}: {exc.strerror or exc}") from None
        return _read(p, fh, size, magic, topics, on_record)


def _read(p: Path, fh, size: int, magic: bytes, topics, on_record) -> FlightLog:
    if magic != _MAGIC:
        raise LogReadError(f"{p} is not an MCAP file (bad or missing magic bytes)")
    end, footer = _complete_prefix(fh, size)
    schemas: dict[int, Schema] = {}
    chans: dict[int, Channel] = {}
    out: dict[str, ChannelData] = {}
    meta: dict[str, dict] = {}
    count = 0
    t_min = t_max = None
    off = 0  # log time minus flight clock (the "slung" metadata record, written first)
    problem = ""
    reader = StreamReader(io.BufferedReader(_Prefix(fh, end), 1 << 20), validate_crcs=True)
    try:
        for rec in reader.records:
            if isinstance(rec, Message):
                ch = chans.get(rec.channel_id)
                if ch is None:
                    continue
                count += 1
                t_log = rec.log_time - off
                t_min = t_log if t_min is None else min(t_min, t_log)
                t_max = t_log if t_max is None else max(t_max, t_log)
                if topics is not None and ch.topic not in topics:
                    continue
                if on_record is not None:
                    on_record(ch.topic, t_log, orjson.loads(rec.data))
                    continue
                cd = out.get(ch.topic)
                if cd is None:
                    sch = schemas.get(ch.schema_id)
                    cd = out[ch.topic] = ChannelData(ch.topic, sch.name if sch else "",
                                                     json.loads(sch.data) if sch and sch.data else {})
                cd.records.append(orjson.loads(rec.data))
                cd.log_time_list.append(t_log)
            elif isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                chans[rec.id] = rec
            elif isinstance(rec, Metadata):
                text = rec.metadata.get("json")
                meta[rec.name] = json.loads(text) if text is not None else dict(rec.metadata)
                if rec.name == "slung" and count == 0:
                    off = log_offset_ns(meta[rec.name])
            elif isinstance(rec, Footer):
                break
    except EndOfFile:
        pass  # no footer: the end of the complete prefix
    except (CRCValidationError, McapError, ValueError, struct.error) as exc:
        problem = f"; reading stopped at a damaged record ({exc})"
    for name, cd in out.items():  # the /metadata channel holds the same records; fill gaps
        if name == "/metadata":
            for r in cd.records:
                meta.setdefault(r.get("name", ""), r.get("data", {}))
    loss = meta.get(LOSS_RECORD)
    if isinstance(loss, dict):
        loss = meta[LOSS_RECORD] = {k: v for k, v in loss.items() if k != "pad"}  # the record's fixed size
    else:
        loss = None
    truncated = not footer or bool(problem) or loss is not None
    note = ""
    if truncated:
        span = "no messages" if t_max is None else (
            f"the last message read is at log time {t_max} ns, {(t_max - t_min) * 1e-9:.3f} s after the first")
        where = (f"{size} bytes on disk, the last complete record ends at byte {end}, {size - end} bytes after it "
                 f"unreadable; {span}{problem}")
        if loss is not None:
            note = f"{loss_note(loss)} ({where})"
        else:
            note = (f"truncated log (it stops early and the recorder left no record of why: the process was killed "
                    f"or crashed, or the disk took nothing more; what came after is not known): {where}"
                    f"{_disk_hint(p)}")
    return FlightLog(path=str(p), channels=out, metadata=meta, truncated=truncated, note=note,
                     size_bytes=size, complete_bytes=end, start_ns=t_min, end_ns=t_max, message_count=count,
                     loss=loss, log_minus_flight_ns=off)


_OP_METADATA = 0x0C


def tail_loss_record(path: str | Path) -> dict | None:
    """The recorder's record of a failed disk when it ends the file at ``path`` (read from the
    file's last :data:`LOSS_REGION_BYTES` only, without reading the log), else None (a complete
    log, or one that stops without such a record, or a file that cannot be read)."""
    def u32(b: bytes, i: int) -> tuple[int, int]:
        return struct.unpack_from("<I", b, i)[0], i + 4

    try:
        with open(path, "rb") as fh:
            size = os.fstat(fh.fileno()).st_size
            if size < len(_MAGIC) + LOSS_REGION_BYTES:
                return None
            fh.seek(size - LOSS_REGION_BYTES)
            b = fh.read(LOSS_REGION_BYTES)
        op, length = struct.unpack_from("<BQ", b, 0)
        if op != _OP_METADATA or 9 + length > len(b):
            return None
        n, i = u32(b, 9)
        if b[i:i + n].decode() != LOSS_RECORD:
            return None
        i += n
        _, i = u32(b, i)  # the map's length in bytes
        kn, i = u32(b, i)
        key = b[i:i + kn].decode()
        i += kn
        vn, i = u32(b, i)
        if key != "json":
            return None
        rec = json.loads(b[i:i + vn].decode())
    except (OSError, ValueError, UnicodeDecodeError, struct.error):
        return None
    return {k: v for k, v in rec.items() if k != "pad"} if isinstance(rec, dict) else None


def _disk_hint(p: Path) -> str:
    """A note when the disk holding the log is (nearly) full now: it may have been then."""
    try:
        free = shutil.disk_usage(p.parent).free
    except OSError:
        return ""
    return (f"; the disk holding it has {free} bytes free now: it may have been full when the log stopped"
            if free < 64 * 1024 else "")


def loss_note(loss: dict) -> str:
    """One line from the recorder's :data:`LOSS_RECORD`: what failed, when, what was lost."""
    kind, err = loss.get("kind") or "write error", loss.get("error") or "unknown error"
    after = loss.get("after_s")
    at = (f"after {float(after):.1f} s of flight" if isinstance(after, (int, float))
          else "before the flight's first tick")
    lost, on_disk = loss.get("messages_lost"), loss.get("messages_on_disk")
    text = f"log incomplete: {kind} {at} ({err}): the recorder stopped writing there"
    if loss.get("state") == "closed":
        text += f"; {lost} messages lost, {on_disk} on disk"
        fl = loss.get("flight") or {}
        if isinstance(fl.get("duration_s"), (int, float)):
            text += f"; the flight went on to {float(fl['duration_s']):.1f} s"
            ph = [x.get("phase") for x in fl.get("phases") or () if isinstance(x, dict)]
            if ph:
                text += f" (its last phase: {ph[-1]})"
    else:
        text += (f"; at least {lost} messages lost; the recorder's final count is not in the log (it was "
                 "killed, or the disk had no room left even for that): how the flight went on is not known")
    dropped = loss.get("calls_dropped")
    if dropped:
        text += f"; {dropped} recorder calls dropped (queue full)"
    return text
