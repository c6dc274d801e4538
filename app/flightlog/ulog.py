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

from app.core.errors import SlungError

MAGIC = b"ULog\x01\x12\x35"

_TYPES = {"int8_t": "b", "uint8_t": "B", "int16_t": "h", "uint16_t": "H", "int32_t": "i", "uint32_t": "I",
          "int64_t": "q", "uint64_t": "Q", "float": "f", "double": "d", "bool": "?", "char": "c"}
LEVELS = {"0": "EMERGENCY", "1": "ALERT", "2": "CRITICAL", "3": "ERROR", "4": "WARNING", "5": "NOTICE", "6": "INFO",
          "7": "DEBUG"}


class ULogError(SlungError, ValueError):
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


def armed_window_us(log: ULog) -> tuple[int, int] | None:
    """(first, last) timestamp [us] of ``vehicle_status`` with ``arming_state`` 2 (armed), or
    None when the ULog has no armed sample (``vehicle_status`` must have been read)."""
    vs = log.series("vehicle_status")
    armed = [t for t, a in zip(vs.get("timestamp", []), vs.get("arming_state", []), strict=False) if a == 2]
    return (armed[0], armed[-1]) if armed else None


def estimate_track_world(log: ULog) -> tuple[list[float], list[tuple[float, float, float]]] | None:
    """PX4's estimate (``vehicle_local_position``, NED of the vision frame) as (timestamps [s],
    world ENU positions [m]: x = east = NED y, y = north = NED x, z = -NED z), or None."""
    lp = log.series("vehicle_local_position")
    if not (lp.get("x") and lp.get("y") and lp.get("z")):
        return None
    return [t * 1e-6 for t in lp["timestamp"]], [(y, x, -z) for x, y, z in zip(lp["x"], lp["y"], lp["z"], strict=False)]


def compare_tracks(px4_t_s, px4_xyz, px4_arm_s: float, log_t_s, log_xyz, log_arm_s: float,
                   window_s: tuple[float, float] | None = None, search_s: float = 0.0,
                   step_s: float = 0.01) -> dict | None:
    """PX4's track against the flight log's, on the flight log's time axis, at the log's
    samples inside ``window_s`` (default: all). The two clocks share no epoch: PX4's times are
    first shifted so that its arming falls on the log's (the log's 'armed' event comes when the
    app saw it, up to about a second later); with ``search_s`` > 0 the shift is then fitted
    (least squares, ``step_s`` grid) within +- ``search_s`` of that. PX4's positions are
    interpolated at the log's times. {"samples", "rms_m", "max_m", "offset_s" (the shift used),
    "arming_offset_s"} or None when they do not overlap."""
    import numpy as np

    pt0 = np.asarray(px4_t_s, dtype=float)
    pp = np.asarray(px4_xyz, dtype=float)
    lt = np.asarray(log_t_s, dtype=float)
    lp = np.asarray(log_xyz, dtype=float)
    if len(pt0) < 2 or len(lt) == 0 or pp.shape[-1:] != (3,) or lp.shape[-1:] != (3,):
        return None
    ok = np.all(np.isfinite(lp), axis=1)
    if window_s is not None:
        ok &= (lt >= window_s[0]) & (lt <= window_s[1])
    arm_off = log_arm_s - px4_arm_s

    def fit(off: float):
        pt = pt0 + off
        keep = ok & (lt >= pt[0]) & (lt <= pt[-1])
        if not keep.any():
            return None
        at = lt[keep]
        est = np.column_stack([np.interp(at, pt, pp[:, k]) for k in range(3)])
        d = np.linalg.norm(est - lp[keep], axis=1)
        return {"samples": int(keep.sum()), "rms_m": float(np.sqrt(np.mean(d ** 2))), "max_m": float(d.max()),
                "offset_s": float(off), "arming_offset_s": float(arm_off)}

    best = fit(arm_off)
    if search_s > 0.0:
        for off in arm_off + np.arange(-search_s, search_s + step_s / 2, step_s):
            r = fit(float(off))
            if r is not None and (best is None or r["rms_m"] < best["rms_m"]):
                best = r
    return best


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
