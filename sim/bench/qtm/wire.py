"""The QTM RT wire format (little-endian): packet framing, component types, one frame packed.

A packet is ``size:u32 type:u32 body`` with ``size`` counting the 8-byte header. A Data
packet body is ``capture_time_us:i64 frame_number:u32 n_components:u32`` followed by the
components, each framed like a packet (``size type``, the type a component type) and
starting with ``count:u32 drop:u16 out_of_sync:u16``. Floats are float32; NaN marks a lost
body or marker (QTM sends NaN for every float of it).

6D components carry the position [mm] and the column-major rotation matrix; 6DEuler carries
QTM's default Euler angles [deg] (:func:`euler_xyz_deg`); 3DNoLabels carries only the
markers that are seen, each with its id (index + 1). The conversion from project-world
metres and quaternions is :mod:`mocap_bridge.qtm_frames` (the one place of it).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Iterator

import numpy as np

from mocap_bridge.qtm_frames import world_m_to_qtm_position_mm, world_pose_to_qtm

#: Largest packet accepted from a client [bytes].
MAX_PACKET = 1 << 20

# Packet types (QTM RT protocol).
PT_ERROR, PT_COMMAND, PT_XML, PT_DATA, PT_NO_MORE_DATA, PT_EVENT = 0, 1, 2, 3, 4, 6
# Component types.
CT_3D, CT_3D_NO_LABELS, CT_6D, CT_6D_EULER, CT_3D_RES, CT_3D_NO_LABELS_RES, CT_6D_RES, CT_6D_EULER_RES = 1, 2, 5, 6, 9, 10, 11, 12
#: Component names as the ``streamframes`` command spells them (lower case) -> component type.
COMPONENT_TYPES = {"3d": CT_3D, "3dres": CT_3D_RES, "3dnolabels": CT_3D_NO_LABELS, "3dnolabelsres": CT_3D_NO_LABELS_RES,
                   "6d": CT_6D, "6dres": CT_6D_RES, "6deuler": CT_6D_EULER, "6deulerres": CT_6D_EULER_RES}
# Event codes (the one byte of an Event packet).
EVENT_CONNECTED, EVENT_CONNECTION_CLOSED, EVENT_CAPTURE_STARTED, EVENT_CAPTURE_STOPPED = 1, 2, 3, 4

HEADER = struct.Struct("<II")
_DATA_HDR = struct.Struct("<qII")
_COMP_INFO = struct.Struct("<Ihh")
_BODY6 = struct.Struct("<3f9f")
_BODY6R = struct.Struct("<3f9ff")
_MARK3 = struct.Struct("<3f")
_MARK3R = struct.Struct("<4f")
_MARK3NL = struct.Struct("<3fI")
_MARK3NLR = struct.Struct("<3fIf")
_BODY6E = struct.Struct("<3f3f")
_BODY6ER = struct.Struct("<3f3ff")


class MalformedPacket(ValueError):
    """A packet header that no QTM peer sends (size below the header or above :data:`MAX_PACKET`)."""


def packet(ptype: int, body: bytes) -> bytes:
    """One packet: header (size including itself, type) + body."""
    return HEADER.pack(HEADER.size + len(body), ptype) + body


def text_packet(ptype: int, text: str) -> bytes:
    """A text packet (Command, Error, XML): UTF-8 with a terminating NUL."""
    return packet(ptype, text.encode() + b"\0")


def event_packet(event: int) -> bytes:
    return packet(PT_EVENT, bytes([event]))


def iter_packets(buf: bytearray) -> Iterator[tuple[int, bytes]]:
    """Take complete packets off the front of ``buf``, one at a time -> (type, body); an
    incomplete tail stays in ``buf``. Raises :class:`MalformedPacket` on reaching an
    impossible header (the packets before it have been yielded; ``buf`` keeps the rest)."""
    while len(buf) >= HEADER.size:
        size, ptype = HEADER.unpack_from(buf, 0)
        if size < HEADER.size or size > MAX_PACKET:
            raise MalformedPacket(f"Malformed packet header (size {size})")
        if len(buf) < size:
            return
        body = bytes(buf[HEADER.size:size])
        del buf[:size]
        yield ptype, body


def command_text(body: bytes) -> str:
    """The text of a Command packet's body (up to its NUL, stripped)."""
    return body.split(b"\0", 1)[0].decode("utf-8", "replace").strip()


@dataclass(frozen=True)
class PackedFrame:
    """One frame, each component already packed (component header included)."""

    frame_number: int
    capture_time_us: int
    components: dict[str, bytes]

    def data_packet(self, names: tuple[str, ...]) -> bytes:
        comps = [self.components[n] for n in names]
        body = _DATA_HDR.pack(self.capture_time_us, self.frame_number, len(comps)) + b"".join(comps)
        return packet(PT_DATA, body)

    def renumbered(self, frame_number: int, capture_time_us: int) -> "PackedFrame":
        return PackedFrame(frame_number, capture_time_us, self.components)


def pack_frame(n_bodies: int, n_markers: int, *, frame_number, capture_time_us, body_pos_world_m=None,
               body_quat_wxyz=None, body_residual_mm=None, marker_pos_world_m=None,
               marker_residual_mm=None) -> PackedFrame:
    """Validate and pack one frame of ``n_bodies`` 6D bodies and ``n_markers`` labelled markers
    into every component (no I/O). Arguments as :meth:`sim.bench.qtm.server.QtmServer.submit_frame`."""
    nb, nm = n_bodies, n_markers
    if not (isinstance(frame_number, (int, np.integer)) and 0 <= frame_number < 2**32):
        raise ValueError(f"frame_number: must be an int in 0..2^32-1, got {frame_number!r}")
    if not (isinstance(capture_time_us, (int, np.integer)) and -(2**63) <= capture_time_us < 2**63):
        raise ValueError(f"capture_time_us: must be an int64, got {capture_time_us!r}")
    pos = _rows(body_pos_world_m, nb, 3, "body_pos_world_m")
    quat = _rows(body_quat_wxyz, nb, 4, "body_quat_wxyz")
    res = _vec(body_residual_mm, nb, "body_residual_mm", 0.0)
    mpos = _rows(marker_pos_world_m, nm, 3, "marker_pos_world_m")
    mres = _vec(marker_residual_mm, nm, "marker_residual_mm", 0.0)

    b6, b6r, b6e, b6er = [], [], [], []
    for i in range(nb):  # one conversion per body for all four 6D components
        xyz, rot = world_pose_to_qtm(pos[i], quat[i])
        r = float(res[i]) if math.isfinite(xyz[0]) else math.nan
        b6.append(_BODY6.pack(*xyz, *rot))
        b6r.append(_BODY6R.pack(*xyz, *rot, r))
        ang = euler_xyz_deg(np.asarray(rot, dtype=float).reshape(3, 3, order="F"))
        b6e.append(_BODY6E.pack(*xyz, *ang))
        b6er.append(_BODY6ER.pack(*xyz, *ang, r))
    m3, m3r, m3nl, m3nlr = [], [], [], []
    for i in range(nm):
        xyz = world_m_to_qtm_position_mm(mpos[i])
        r = float(mres[i]) if math.isfinite(xyz[0]) else math.nan
        m3.append(_MARK3.pack(*xyz))
        m3r.append(_MARK3R.pack(*xyz, r))
        if math.isfinite(xyz[0]):  # QTM sends only the unidentified markers it sees
            m3nl.append(_MARK3NL.pack(*xyz, i + 1))
            m3nlr.append(_MARK3NLR.pack(*xyz, i + 1, r))

    def comp(ctype: int, count: int, items: list[bytes]) -> bytes:
        # A component has the packet header layout: size (header included), type.
        return packet(ctype, _COMP_INFO.pack(count, 0, 0) + b"".join(items))

    comps = {"6d": comp(CT_6D, nb, b6), "6dres": comp(CT_6D_RES, nb, b6r),
             "6deuler": comp(CT_6D_EULER, nb, b6e), "6deulerres": comp(CT_6D_EULER_RES, nb, b6er),
             "3d": comp(CT_3D, nm, m3), "3dres": comp(CT_3D_RES, nm, m3r),
             "3dnolabels": comp(CT_3D_NO_LABELS, len(m3nl), m3nl),
             "3dnolabelsres": comp(CT_3D_NO_LABELS_RES, len(m3nlr), m3nlr)}
    return PackedFrame(int(frame_number), int(capture_time_us), comps)


def euler_xyz_deg(R: np.ndarray) -> tuple[float, float, float]:
    """QTM's default Euler angles [deg] of a rotation matrix: ``R = Rx(a1) Ry(a2) Rz(a3)``
    (X, then the rotated Y, then the rotated Z), ``a2`` in [-90, 90]; NaN in -> NaN out."""
    if not np.all(np.isfinite(R)):
        return (math.nan, math.nan, math.nan)
    s2 = min(1.0, max(-1.0, float(R[0, 2])))
    a2 = math.asin(s2)
    if abs(s2) < 1.0 - 1e-12:
        a1 = math.atan2(-float(R[1, 2]), float(R[2, 2]))
        a3 = math.atan2(-float(R[0, 1]), float(R[0, 0]))
    else:  # gimbal lock: a1 and a3 rotate about the same axis; put it all in a1
        a1 = math.atan2(float(R[2, 1]), float(R[1, 1]))
        a3 = 0.0
    return (math.degrees(a1), math.degrees(a2), math.degrees(a3))


def _rows(a, n: int, width: int, name: str) -> np.ndarray:
    if a is None:
        if n:
            raise ValueError(f"{name}: required for {n} entries")
        return np.zeros((0, width))
    arr = np.asarray(a, dtype=float)
    if arr.shape != (n, width):
        raise ValueError(f"{name}: expected shape ({n}, {width}), got {arr.shape}")
    return arr


def _vec(a, n: int, name: str, default: float) -> np.ndarray:
    if a is None:
        return np.full(n, default)
    arr = np.asarray(a, dtype=float)
    if arr.shape != (n,):
        raise ValueError(f"{name}: expected shape ({n},), got {arr.shape}")
    return arr
