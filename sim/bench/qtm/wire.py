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
from collections.abc import Iterator

import numpy as np

from app.core.errors import SlungError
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


class MalformedPacket(SlungError, ValueError):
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


class PackedFrame:
    """One frame in QTM units, its components packed (component header included) when first
    asked for and kept: a client streaming ``6dres 3dres`` costs only those two, whichever
    of the eight components the frame could give. Read by the server's loop thread only
    after it was made (the cache needs no lock)."""

    __slots__ = ("frame_number", "capture_time_us", "_bodies", "_markers", "_packed")

    def __init__(self, frame_number: int, capture_time_us: int, bodies: tuple, markers: tuple,
                 _packed: dict | None = None):
        self.frame_number = frame_number
        self.capture_time_us = capture_time_us
        self._bodies = bodies  # per 6D body: (xyz_mm, rot9_colmajor, residual_mm)
        self._markers = markers  # per labelled marker: (xyz_mm, residual_mm)
        self._packed: dict[str, bytes] = {} if _packed is None else _packed

    def component(self, name: str) -> bytes:
        """The packed component ``name`` (a key of :data:`COMPONENT_TYPES`); KeyError for others."""
        c = self._packed.get(name)
        if c is None:
            c = self._packed[name] = _pack_component(name, self._bodies, self._markers)
        return c

    @property
    def components(self) -> dict[str, bytes]:
        """Every component, packed."""
        return {n: self.component(n) for n in COMPONENT_TYPES}

    def data_packet(self, names: tuple[str, ...]) -> bytes:
        comps = [self.component(n) for n in names]
        body = _DATA_HDR.pack(self.capture_time_us, self.frame_number, len(comps)) + b"".join(comps)
        return packet(PT_DATA, body)

    def renumbered(self, frame_number: int, capture_time_us: int) -> PackedFrame:
        # the components do not carry the frame number or time: the renumbered frame shares them
        return PackedFrame(frame_number, capture_time_us, self._bodies, self._markers, self._packed)


def pack_frame(n_bodies: int, n_markers: int, *, frame_number, capture_time_us, body_pos_world_m=None,
               body_quat_wxyz=None, body_residual_mm=None, marker_pos_world_m=None,
               marker_residual_mm=None) -> PackedFrame:
    """Validate one frame of ``n_bodies`` 6D bodies and ``n_markers`` labelled markers and
    convert it to QTM units (no I/O); its components are packed on demand
    (:meth:`PackedFrame.component`). Arguments as :meth:`sim.bench.qtm.server.QtmServer.submit_frame`."""
    nb, nm = n_bodies, n_markers
    if not (isinstance(frame_number, (int, np.integer)) and 0 <= frame_number < 2**32):
        raise ValueError(f"frame_number: must be an int in 0..2^32-1, got {frame_number!r}")
    if not (isinstance(capture_time_us, (int, np.integer)) and -(2**63) <= capture_time_us < 2**63):
        raise ValueError(f"capture_time_us: must be an int64, got {capture_time_us!r}")
    # validated as arrays, then plain floats (the per-body conversion is scalar code)
    pos = _rows(body_pos_world_m, nb, 3, "body_pos_world_m").tolist()
    quat = _rows(body_quat_wxyz, nb, 4, "body_quat_wxyz").tolist()
    res = _vec(body_residual_mm, nb, "body_residual_mm", 0.0).tolist()
    mpos = _rows(marker_pos_world_m, nm, 3, "marker_pos_world_m").tolist()
    mres = _vec(marker_residual_mm, nm, "marker_residual_mm", 0.0).tolist()
    bodies = []
    for i in range(nb):  # one conversion per body for all four 6D components
        xyz, rot = world_pose_to_qtm(pos[i], quat[i])
        bodies.append((xyz, rot, res[i] if math.isfinite(xyz[0]) else math.nan))
    markers = []
    for i in range(nm):
        xyz = world_m_to_qtm_position_mm(mpos[i])
        markers.append((xyz, mres[i] if math.isfinite(xyz[0]) else math.nan))
    return PackedFrame(int(frame_number), int(capture_time_us), tuple(bodies), tuple(markers))


def _pack_component(name: str, bodies: tuple, markers: tuple) -> bytes:
    """One component of a frame (QTM units) with its header: size (header included), type,
    then count, drop, out-of-sync."""
    ctype = COMPONENT_TYPES[name]
    if ctype in (CT_6D, CT_6D_RES):
        items = ([_BODY6.pack(*xyz, *rot) for xyz, rot, _ in bodies] if ctype == CT_6D
                 else [_BODY6R.pack(*xyz, *rot, r) for xyz, rot, r in bodies])
        count = len(bodies)
    elif ctype in (CT_6D_EULER, CT_6D_EULER_RES):
        angs = [euler_xyz_deg(np.asarray(rot, dtype=float).reshape(3, 3, order="F")) for _, rot, _ in bodies]
        items = ([_BODY6E.pack(*b[0], *a) for b, a in zip(bodies, angs, strict=True)] if ctype == CT_6D_EULER
                 else [_BODY6ER.pack(*b[0], *a, b[2]) for b, a in zip(bodies, angs, strict=True)])
        count = len(bodies)
    elif ctype in (CT_3D, CT_3D_RES):
        items = ([_MARK3.pack(*xyz) for xyz, _ in markers] if ctype == CT_3D
                 else [_MARK3R.pack(*xyz, r) for xyz, r in markers])
        count = len(markers)
    else:  # QTM sends only the unidentified markers it sees, each with its id (index + 1)
        seen = [(i, xyz, r) for i, (xyz, r) in enumerate(markers) if math.isfinite(xyz[0])]
        items = ([_MARK3NL.pack(*xyz, i + 1) for i, xyz, _ in seen] if ctype == CT_3D_NO_LABELS
                 else [_MARK3NLR.pack(*xyz, i + 1, r) for i, xyz, r in seen])
        count = len(seen)
    return packet(ctype, _COMP_INFO.pack(count, 0, 0) + b"".join(items))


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
