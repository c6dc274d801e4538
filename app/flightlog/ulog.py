"""PX4's own flight log (ULog, ``.ulg``): a small reader of what ``slung review`` shows beside the
MCAP flight log, with no dependency.

ULog is PX4's logger format (PX4 ``src/modules/logger``; the format is PX4's "ULog File Format"
page): a 16-byte header (the magic ``ULog\\x01\\x12\\x35``, a version byte, the start time [us]),
then messages of ``uint16 size, uint8 type, payload``. This reader takes the ones a review needs:

* ``F`` format definitions (``name:type field;type field;...``, nested types and arrays) and
  ``A`` subscriptions (``multi_id, msg_id, name``), so ``D`` data messages of chosen topics are
  decoded into per-field series (``timestamp`` first, as PX4 writes every topic);
* ``I`` information (``sys_name``, ``ver_sw``, ``time_ref_utc``, ...);
* ``L`` / ``C`` logged strings: PX4's console messages with their level (``0``..``7``, syslog's:
  3 error, 4 warning, 6 info) and time;
* ``O`` dropouts (the logger lost data: their count and total duration).

Anything else (parameters, sync, appended data) is skipped; a file that ends early (PX4 was
killed) is read up to its last whole message, and ``truncated`` says so. Not a full ULog
implementation: a lab that wants one uses pyulog (PyPI) on the same file.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path

MAGIC = b"ULog\x01\x12\x35"

_TYPES = {"int8_t": "b", "uint8_t": "B", "int16_t": "h", "uint16_t": "H", "int32_t": "i", "uint32_t": "I",
          "int64_t": "q", "uint64_t": "Q", "float": "f", "double": "d", "bool": "?", "char": "c"}
LEVELS = {"0": "EMERGENCY", "1": "ALERT", "2": "CRITICAL", "3": "ERROR", "4": "WARNING", "5": "NOTICE", "6": "INFO",
          "7": "DEBUG"}


class ULogError(ValueError):
    """The file is not a ULog (the message says why)."""


@dataclass
class LoggedMessage:
    level: str       # EMERGENCY .. DEBUG
    timestamp_us: int
    text: str


@dataclass
class ULog:
    path: Path
    version: int
    start_us: int
    info: dict = field(default_factory=dict)
    messages: list[LoggedMessage] = field(default_factory=list)
    #: topic name -> number of data messages (every instance)
    topic_counts: dict = field(default_factory=dict)
    #: (topic, multi_id) -> {field: list of values} for the topics asked for
    data: dict = field(default_factory=dict)
    dropouts: int = 0
    dropout_ms: int = 0
    last_timestamp_us: int = 0
    truncated: bool = False

    @property
    def duration_s(self) -> float:
        return max(0.0, (self.last_timestamp_us - self.start_us) * 1e-6) if self.last_timestamp_us else 0.0

    def series(self, topic: str, multi_id: int = 0) -> dict[str, list]:
        return self.data.get((topic, multi_id), {})

    def warnings(self) -> list[LoggedMessage]:
        """The logged messages of level WARNING and above."""
        return [m for m in self.messages if m.level in ("EMERGENCY", "ALERT", "CRITICAL", "ERROR", "WARNING")]


def _layout(name: str, formats: dict[str, list[tuple[str, str]]], prefix: str = "", depth: int = 0):
    """(struct format, [(field name or None for padding, count)]) of message ``name``."""
    if depth > 8:
        raise ULogError(f"format {name!r}: nested too deep")
    fmt = ""
    fields: list[tuple[str | None, int]] = []
    for ftype, fname in formats[name]:
        n = 1
        if "[" in ftype:
            ftype, _, rest = ftype.partition("[")
            n = int(rest.rstrip("]"))
        if ftype in _TYPES:
            code = _TYPES[ftype]
            if fname.startswith("_padding"):
                fmt += f"{n}x"
                continue
            if code == "c":
                fmt += f"{n}s"
                fields.append((prefix + fname, -1))
            else:
                fmt += code * n
                fields.append((prefix + fname, n))
        elif ftype in formats:
            for k in range(n):
                sub_fmt, sub_fields = _layout(ftype, formats, f"{prefix}{fname}{f'[{k}]' if n > 1 else ''}.", depth + 1)
                fmt += sub_fmt
                fields += sub_fields
        else:
            raise ULogError(f"format {name!r}: unknown type {ftype!r}")
    return fmt, fields


def read_ulog(path, topics=("vehicle_local_position",)) -> ULog:
    """Read ``path``; the data of ``topics`` (all instances) as series. ULogError when the file
    is not a ULog, OSError when it cannot be read."""
    p = Path(path)
    raw = p.read_bytes()
    if len(raw) < 16 or raw[:7] != MAGIC:
        raise ULogError(f"{p}: not a ULog file (no ULog header)")
    log = ULog(path=p, version=raw[7], start_us=struct.unpack_from("<Q", raw, 8)[0])
    formats: dict[str, list[tuple[str, str]]] = {}
    subs: dict[int, tuple[str, int]] = {}
    decoders: dict[int, tuple[struct.Struct, list, dict]] = {}
    want = set(topics)
    pos = 16
    n = len(raw)
    while pos + 3 <= n:
        size, kind = struct.unpack_from("<HB", raw, pos)
        body_at = pos + 3
        if body_at + size > n:
            log.truncated = True
            break
        body = raw[body_at:body_at + size]
        pos = body_at + size
        k = chr(kind)
        if k == "F":
            text = body.decode("utf-8", "replace")
            name, _, rest = text.partition(":")
            formats[name] = [tuple(f.strip().split(" ", 1)) for f in rest.split(";") if f.strip()]
        elif k == "A" and size >= 3:
            multi_id, msg_id = struct.unpack_from("<BH", body, 0)
            subs[msg_id] = (body[3:].decode("utf-8", "replace"), multi_id)
        elif k == "D" and size >= 2:
            msg_id = struct.unpack_from("<H", body, 0)[0]
            topic, multi_id = subs.get(msg_id, ("?", 0))
            log.topic_counts[topic] = log.topic_counts.get(topic, 0) + 1
            if size >= 10:
                ts = struct.unpack_from("<Q", body, 2)[0]
                if ts > log.last_timestamp_us:
                    log.last_timestamp_us = ts
            if topic in want and topic in formats:
                dec = decoders.get(msg_id)
                if dec is None:
                    fmt, fields = _layout(topic, formats)
                    st = struct.Struct("<" + fmt)
                    # PX4's logger leaves out a message's trailing padding (its last _padding field)
                    last = formats[topic][-1] if formats[topic] else ("", "")
                    pad = 0
                    if last[1].startswith("_padding"):
                        pad = int(last[0].partition("[")[2].rstrip("]") or 1)
                    dec = (st, fields, log.data.setdefault((topic, multi_id), {}), st.size - pad)
                    decoders[msg_id] = dec
                st, fields, out, min_size = dec
                payload = body[2:]
                if len(payload) < min_size:
                    continue
                if len(payload) < st.size:
                    payload = payload + bytes(st.size - len(payload))
                vals = st.unpack_from(payload, 0)
                i = 0
                for fname, cnt in fields:
                    if cnt == -1:
                        v = vals[i].split(b"\0", 1)[0].decode("utf-8", "replace")
                        i += 1
                    elif cnt == 1:
                        v = vals[i]
                        i += 1
                    else:
                        v = list(vals[i:i + cnt])
                        i += cnt
                    out.setdefault(fname, []).append(v)
        elif k == "I" and size >= 1:
            klen = body[0]
            key = body[1:1 + klen].decode("utf-8", "replace")
            ftype, _, name = key.partition(" ")
            value = body[1 + klen:]
            if ftype.startswith("char"):
                log.info[name] = value.split(b"\0", 1)[0].decode("utf-8", "replace")
            elif ftype in _TYPES and len(value) == struct.calcsize("<" + _TYPES[ftype]):
                log.info[name] = struct.unpack("<" + _TYPES[ftype], value)[0]
        elif k in ("L", "C"):
            off = 1 if k == "L" else 3
            if size >= off + 8:
                level = LEVELS.get(chr(body[0]), str(body[0]))
                ts = struct.unpack_from("<Q", body, off)[0]
                log.messages.append(LoggedMessage(level, ts, body[off + 8:].decode("utf-8", "replace").rstrip("\0")))
        elif k == "O" and size >= 2:
            log.dropouts += 1
            log.dropout_ms += struct.unpack_from("<H", body, 0)[0]
    if pos < n and not log.truncated:
        log.truncated = True
    return log


def find_ulogs(near) -> list[Path]:
    """PX4's ULogs that belong with a flight log's run folder: ``px4/log/**/*.ulg`` beside it
    (where ``slung bench --autopilot px4`` and ``px4-sih`` keep PX4's working folder), oldest
    first."""
    folder = Path(near)
    folder = folder.parent if folder.is_file() or folder.suffix == ".mcap" else folder
    return sorted(folder.glob("px4/log/**/*.ulg"))


def summary_lines(log: ULog, max_messages: int = 12) -> list[str]:
    """What a review prints of one ULog: the file, PX4's build, length, dropouts, its warnings,
    and the estimate's track (vehicle_local_position, NED) when logged."""
    who = " ".join(str(log.info[k]) for k in ("sys_name", "ver_hw", "ver_sw") if k in log.info)
    out = [f"PX4 ULog {log.path} ({who or 'no system info'}): {log.duration_s:.1f} s, "
           f"{sum(log.topic_counts.values())} data messages in {len(log.topic_counts)} topics, "
           f"{len(log.messages)} logged messages, dropouts {log.dropouts} ({log.dropout_ms} ms)"
           + (", ends early (truncated)" if log.truncated else "")]
    warn = log.warnings()
    for m in warn[:max_messages]:
        out.append(f"  PX4 {m.level} at {(m.timestamp_us - log.start_us) * 1e-6:7.2f} s: {m.text}")
    if len(warn) > max_messages:
        out.append(f"  ... and {len(warn) - max_messages} more warnings")
    lp = log.series("vehicle_local_position")
    if lp.get("x") and lp.get("z"):
        x, y, z = lp["x"], lp.get("y", []), lp["z"]
        out.append(f"  PX4's estimate (vehicle_local_position, NED): {len(z)} samples, x {min(x):+.2f}..{max(x):+.2f} m, "
                   f"y {min(y):+.2f}..{max(y):+.2f} m, height {-max(z):+.2f}..{-min(z):+.2f} m")
    return out
