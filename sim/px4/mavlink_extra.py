"""MAVLink messages of common.xml that the installed pymavlink dialect does not carry.

PX4 and MAVSDK speak the component-metadata and events protocols with COMPONENT_METADATA
(397), EVENT (410), CURRENT_EVENT_SEQUENCE (411), REQUEST_EVENT (412) and RESPONSE_EVENT_ERROR
(413). The pymavlink ``common`` dialect here predates them, so the bench vehicle defines them
from their field lists (MAVLink's wire order: fields sorted by type size, largest first) and
registers them in that dialect's decoder map (:func:`register`), so that ``decode`` checks
their CRCs as it does any other message's. Each message's CRC_EXTRA is computed from its
definition as MAVLink's generator computes it (``tests/test_px4_events.py`` checks the values
against the ones the MAVLink C headers give).
"""

from __future__ import annotations

import struct

from pymavlink.dialects.v20 import common as mavlink
from pymavlink.generator.mavcrc import x25crc

_SIZES = {"uint8_t": 1, "int8_t": 1, "char": 1, "uint16_t": 2, "int16_t": 2, "uint32_t": 4, "int32_t": 4,
          "float": 4, "uint64_t": 8, "int64_t": 8, "double": 8}
_FMT = {"uint8_t": "B", "int8_t": "b", "char": "s", "uint16_t": "H", "int16_t": "h", "uint32_t": "I",
        "int32_t": "i", "float": "f", "uint64_t": "Q", "int64_t": "q", "double": "d"}

MAV_EVENT_CURRENT_SEQUENCE_FLAGS_RESET = 1
MAV_EVENT_ERROR_REASON_UNAVAILABLE = 0


def _split(t: str) -> tuple[str, int]:
    if "[" in t:
        base, n = t[:-1].split("[")
        return base, int(n)
    return t, 0


def crc_extra(name: str, fields: list[tuple[str, str]]) -> int:
    """MAVLink's CRC_EXTRA of a message: x25 over its name and its fields in wire order."""
    crc = x25crc((name + " ").encode())
    for ftype, fname in _wire_order(fields):
        base, n = _split(ftype)
        crc.accumulate_str(base + " ")
        crc.accumulate_str(fname + " ")
        if n:
            crc.accumulate([n])
    return (crc.crc & 0xFF) ^ (crc.crc >> 8)


def _wire_order(fields):
    return sorted(fields, key=lambda f: -_SIZES[_split(f[0])[0]])  # stable: equal sizes keep their order


def _make(msg_id: int, name: str, fields: list[tuple[str, str]]):
    wire = _wire_order(fields)
    fmt = "<" + "".join((f"{n}s" if base == "char" else f"{n}{_FMT[base]}") if n else _FMT[base]
                        for base, n in (_split(t) for t, _ in wire))
    names = [f for _, f in fields]
    wire_names = [f for _, f in wire]
    unpacker = struct.Struct(fmt)

    class Msg(mavlink.MAVLink_message):
        id = msg_id
        msgname = name
        fieldnames = names
        ordered_fieldnames = wire_names
        fieldtypes = [_split(t)[0] for t, _ in fields]
        fielddisplays_by_name: dict = {}
        fieldenums_by_name: dict = {}
        fieldunits_by_name: dict = {}
        native_format = bytearray(fmt.encode())
        orders = [wire_names.index(f) for f in names]
        lengths = [max(1, _split(t)[1]) if _split(t)[0] != "char" else 1 for t, _ in wire]
        array_lengths = [_split(t)[1] for t, _ in wire]
        crc_extra = globals()["crc_extra"](name, fields)
        instance_field = None
        instance_offset = -1

        def __init__(self, *args):
            mavlink.MAVLink_message.__init__(self, msg_id, name)
            self._fieldnames = names
            self._instance_field = None
            self._instance_offset = -1
            for f, v in zip(names, args, strict=False):
                setattr(self, f, v)

        def pack(self, mav, force_mavlink1: bool = False) -> bytes:
            flat = []
            for (t, f) in wire:
                base, n = _split(t)
                v = getattr(self, f)
                if n and base != "char":
                    flat.extend(list(v)[:n] + [0] * (n - len(v)))
                elif base == "char":
                    flat.append(v.encode() if isinstance(v, str) else bytes(v))
                else:
                    flat.append(v)
            return self._pack(mav, self.crc_extra, unpacker.pack(*flat), force_mavlink1=force_mavlink1)

    Msg.unpacker = unpacker
    Msg.__name__ = Msg.__qualname__ = f"MAVLink_{name.lower()}_message"
    return Msg


COMPONENT_METADATA = 397
EVENT = 410
CURRENT_EVENT_SEQUENCE = 411
REQUEST_EVENT = 412
RESPONSE_EVENT_ERROR = 413

ComponentMetadata = _make(COMPONENT_METADATA, "COMPONENT_METADATA",
                          [("uint32_t", "time_boot_ms"), ("uint32_t", "file_crc"), ("char[100]", "uri")])
Event = _make(EVENT, "EVENT", [("uint8_t", "destination_component"), ("uint8_t", "destination_system"),
                               ("uint32_t", "id"), ("uint32_t", "event_time_boot_ms"), ("uint16_t", "sequence"),
                               ("uint8_t", "log_levels"), ("uint8_t[40]", "arguments")])
CurrentEventSequence = _make(CURRENT_EVENT_SEQUENCE, "CURRENT_EVENT_SEQUENCE",
                             [("uint16_t", "sequence"), ("uint8_t", "flags")])
RequestEvent = _make(REQUEST_EVENT, "REQUEST_EVENT", [("uint8_t", "target_system"), ("uint8_t", "target_component"),
                                                      ("uint16_t", "first_sequence"), ("uint16_t", "last_sequence")])
ResponseEventError = _make(RESPONSE_EVENT_ERROR, "RESPONSE_EVENT_ERROR",
                           [("uint8_t", "target_system"), ("uint8_t", "target_component"), ("uint16_t", "sequence"),
                            ("uint16_t", "sequence_oldest_available"), ("uint8_t", "reason")])

ALL = (ComponentMetadata, Event, CurrentEventSequence, RequestEvent, ResponseEventError)


def register() -> None:
    """Add the messages to the dialect's decoder map (idempotent; ids the dialect already
    knows are left alone)."""
    for m in ALL:
        mavlink.mavlink_map.setdefault(m.id, m)


register()
