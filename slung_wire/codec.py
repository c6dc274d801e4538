"""The mocap payload: one zenoh sample per mocap frame, every configured body inside.

Shared by the bridge (encode), the app (decode) and the simulator (encode). No zenoh import
here: the codec is bytes in, bytes out.

Schema version 1, little-endian, fixed size per body
-----------------------------------------------------
Header, 32 bytes (``struct`` format ``<4sHHQqq``)::

    offset size type    field
    0      4    bytes   magic b"SLMF"
    4      2    uint16  schema version (= SCHEMA_VERSION = 1)
    6      2    uint16  body count N (0 .. MAX_BODIES)
    8      8    uint64  frame_number (QTM's frame counter)
    16     8    int64   capture_time_us (QTM's capture timestamp [us], QTM's clock)
    24     8    int64   bridge_rx_time_ns (bridge's wall clock time.time_ns() at receive
                        [ns], 0 when unknown)

then N bodies of 88 bytes each (``struct`` format ``<16s8dB7x``), in configuration order::

    offset size type       field
    0      16   bytes      role, ASCII, NUL-padded (1..15 characters, at least one NUL)
    16     24   3 float64  pos_world_m (x, y, z) project world, z up [m]
    40     32   4 float64  quat_wxyz, scalar first, body FLU -> world
    72     8    float64    residual_mm (QTM fit residual [mm], NaN when unknown)
    80     1    uint8      flags: bit 0 = tracked; other bits must be 0
    81     7    -          zero padding

Total size ``32 + 88 N`` bytes. Float64 keeps QTM's float32 values exact after the mm -> m
scaling's rounding, so subscribers see the bridge's numbers bit for bit.

Invariants (checked by both :func:`encode_frame` and :func:`decode_frame`):

* tracked body: finite position; quaternion either all finite with unit norm (|q| within
  1e-6 of 1) or all NaN (a labelled 3D marker has no orientation);
* untracked body: position and quaternion all NaN;
* residual: NaN or finite and >= 0; roles unique within a frame.

The zenoh encoding declared with the payload is :data:`ENCODING`; a subscriber should reject
samples that declare another one.

Who published a frame is not in the payload: the project's frame publisher puts each sample
with zenoh's source info (its publisher id and a per-publisher sequence number,
:mod:`slung_wire.sources`), beside the payload, so schema v1 is unchanged and a payload
recorded in a flight log is the bridge's, bit for bit.
"""

from __future__ import annotations

import math
import numbers
import operator
import struct

from slung_wire.errors import ReasonedError
from slung_wire.mocap_types import BodySample, MocapFrame

#: Payload schema version (bump on any layout change).
SCHEMA_VERSION = 1
#: Zenoh encoding string declared by publishers: octet stream with a schema suffix.
ENCODING = f"application/octet-stream;slung.mocap.frame.v{SCHEMA_VERSION}"
#: First 4 bytes of every payload.
MAGIC = b"SLMF"
#: Largest number of bodies in one frame.
MAX_BODIES = 64
#: Longest role name [ASCII characters].
MAX_ROLE_LEN = 15

_HEADER = struct.Struct("<4sHHQqq")
_BODY = struct.Struct("<16s8dB7x")
HEADER_SIZE = _HEADER.size  # 32
BODY_SIZE = _BODY.size  # 88
_FLAG_TRACKED = 0x01
_QUAT_NORM_TOL = 1e-6
_U64_MAX = 2**64 - 1
_I64_MIN, _I64_MAX = -(2**63), 2**63 - 1


class CodecError(ReasonedError, ValueError):
    """A payload (or a frame to encode) that breaks the schema; the message says what."""


def payload_size(n_bodies: int) -> int:
    """Size [bytes] of the payload of a frame with ``n_bodies`` bodies."""
    return HEADER_SIZE + BODY_SIZE * n_bodies


def _check_body(i: int, role: str, pos, quat, residual: float, tracked: bool) -> None:
    """``pos`` a 3-tuple and ``quat`` a 4-tuple of floats (per frame and body, on the bridge's
    and the app's mocap path: plain float tests, no generators)."""
    isnan, isfinite = math.isnan, math.isfinite
    # NaN marks "no value"; an infinity is never valid (it is neither a value nor "none")
    if tracked:
        if not (isfinite(pos[0]) and isfinite(pos[1]) and isfinite(pos[2])):
            raise CodecError(f"body {i} ({role!r}): tracked but pos_world_m is not finite: {tuple(pos)}")
        w, x, y, z = quat
        if not (isnan(w) and isnan(x) and isnan(y) and isnan(z)):
            if not (isfinite(w) and isfinite(x) and isfinite(y) and isfinite(z)):
                raise CodecError(f"body {i} ({role!r}): quat_wxyz partly NaN or infinite (must be all finite or all "
                                 f"NaN): {tuple(quat)}")
            n = math.sqrt(w * w + x * x + y * y + z * z)
            if abs(n - 1.0) > _QUAT_NORM_TOL:
                raise CodecError(f"body {i} ({role!r}): quat_wxyz not unit norm (|q| = {n!r})")
    else:
        if not (isnan(pos[0]) and isnan(pos[1]) and isnan(pos[2])
                and isnan(quat[0]) and isnan(quat[1]) and isnan(quat[2]) and isnan(quat[3])):
            raise CodecError(f"body {i} ({role!r}): not tracked but pose is not all NaN: {tuple(pos)} {tuple(quat)}")
    if not (isnan(residual) or (isfinite(residual) and residual >= 0.0)):
        raise CodecError(f"body {i} ({role!r}): residual_mm must be NaN or finite >= 0, got {residual!r}")


def _int_field(name: str, v, lo: int, hi: int) -> int:
    """An integer header field (Python or numpy integer, not bool) inside [lo, hi]."""
    if isinstance(v, bool):
        raise CodecError(f"{name} must be an integer, got {v!r}")
    try:
        i = operator.index(v)
    except TypeError:
        raise CodecError(f"{name} must be an integer, got {v!r}") from None
    if not lo <= i <= hi:
        raise CodecError(f"{name} out of range {lo}..{hi}: {i}")
    return i


def _real_tuple(i: int, role: str, name: str, seq, n: int) -> tuple[float, ...]:
    """``n`` real numbers (NaN allowed) as floats; anything else is a CodecError naming ``name``."""
    if type(seq) is tuple and len(seq) == n:
        for v in seq:
            if type(v) is not float:
                break
        else:
            return seq  # the usual case (the bridge's and the simulator's frames): already n floats
    where = f"body {i} ({role!r})"
    try:
        items = tuple(seq)
    except TypeError:
        raise CodecError(f"{where}: {name} must be {n} numbers, got {seq!r}") from None
    if len(items) != n:
        raise CodecError(f"{where}: {name} has {len(items)} elements (pos_world_m needs 3 and quat_wxyz 4)")
    if not all(isinstance(v, numbers.Real) and not isinstance(v, bool) for v in items):
        raise CodecError(f"{where}: {name} must be {n} numbers, got {seq!r}")
    return tuple(float(v) for v in items)


def encode_frame(frame: MocapFrame) -> bytes:
    """Pack a :class:`MocapFrame` into schema-v1 bytes; raises :class:`CodecError` if invalid."""
    bodies = frame.bodies
    n = len(bodies)
    if n > MAX_BODIES:
        raise CodecError(f"bodies: {n} bodies exceed MAX_BODIES = {MAX_BODIES}")
    frame_number = _int_field("frame_number", frame.frame_number, 0, _U64_MAX)
    capture_us = _int_field("capture_time_us", frame.capture_time_us, _I64_MIN, _I64_MAX)
    rx_ns = _int_field("bridge_rx_time_ns", frame.bridge_rx_time_ns, _I64_MIN, _I64_MAX)
    out = bytearray(payload_size(n))
    _HEADER.pack_into(out, 0, MAGIC, SCHEMA_VERSION, n, frame_number, capture_us, rx_ns)
    seen = set()
    for i, b in enumerate(bodies):
        role = b.role
        try:
            role_b = role.encode("ascii")
        except (UnicodeEncodeError, AttributeError):
            raise CodecError(f"body {i}: role must be an ASCII string, got {role!r}") from None
        if not (1 <= len(role_b) <= MAX_ROLE_LEN) or b"\0" in role_b:
            raise CodecError(f"body {i}: role must be 1..{MAX_ROLE_LEN} ASCII characters without NUL, got {role!r}")
        if role in seen:
            raise CodecError(f"body {i}: role {role!r} appears twice in one frame")
        seen.add(role)
        pos = _real_tuple(i, role, "pos_world_m", b.pos_world_m, 3)
        quat = _real_tuple(i, role, "quat_wxyz", b.quat_wxyz, 4)
        residual = b.residual_mm
        if type(residual) is not float:
            if not isinstance(residual, numbers.Real) or isinstance(residual, bool):
                raise CodecError(f"body {i} ({role!r}): residual_mm must be a number (NaN when unknown), got {residual!r}")
            residual = float(residual)
        if b.tracked not in (True, False):
            raise CodecError(f"body {i} ({role!r}): tracked must be True or False, got {b.tracked!r}")
        _check_body(i, role, pos, quat, residual, bool(b.tracked))
        _BODY.pack_into(out, HEADER_SIZE + i * BODY_SIZE, role_b, *pos, *quat, residual,
                        _FLAG_TRACKED if b.tracked else 0)
    return bytes(out)


_PADDING = b"\0" * 7
#: role fields seen (16 bytes) -> their checked role: a stream has a few roles, parsed once each
_ROLES: dict[bytes, str] = {}


def _role_of_field(i: int, role_b: bytes) -> str:
    """The role of a 16-byte role field, checked (CodecError naming the defect); remembered."""
    name, nul, rest = role_b.partition(b"\0")
    if not nul or rest.strip(b"\0") or not name:
        raise CodecError(f"body {i}: role field is not a NUL-padded non-empty string: {role_b!r}")
    try:
        role = name.decode("ascii")
    except UnicodeDecodeError:
        raise CodecError(f"body {i}: role is not ASCII: {name!r}") from None
    if len(_ROLES) < 256:
        _ROLES[bytes(role_b)] = role
    return role


def decode_frame(payload: bytes | bytearray | memoryview) -> MocapFrame:
    """Unpack schema-v1 bytes into a :class:`MocapFrame`; raises :class:`CodecError` naming the defect."""
    data = bytes(payload)
    if len(data) < HEADER_SIZE:
        raise CodecError(f"payload too short: {len(data)} bytes < header {HEADER_SIZE}")
    magic, version, n, frame_number, capture_us, rx_ns = _HEADER.unpack_from(data, 0)
    if magic != MAGIC:
        raise CodecError(f"bad magic {magic!r}, expected {MAGIC!r}")
    if version != SCHEMA_VERSION:
        raise CodecError(f"unsupported schema version {version}, this codec reads {SCHEMA_VERSION}")
    if n > MAX_BODIES:
        raise CodecError(f"body count {n} exceeds MAX_BODIES = {MAX_BODIES}")
    if len(data) != payload_size(n):
        raise CodecError(f"payload size {len(data)} bytes does not match {n} bodies ({payload_size(n)} bytes)")
    bodies = []
    seen = set()
    for i in range(n):
        off = HEADER_SIZE + i * BODY_SIZE
        role_b, px, py, pz, qw, qx, qy, qz, residual, flags = _BODY.unpack_from(data, off)
        if data[off + BODY_SIZE - 7 : off + BODY_SIZE] != _PADDING:
            raise CodecError(f"body {i}: padding bytes are not zero")
        role = _ROLES.get(role_b)
        if role is None:
            role = _role_of_field(i, role_b)
        if role in seen:
            raise CodecError(f"body {i}: role {role!r} appears twice in one frame")
        seen.add(role)
        if flags & ~_FLAG_TRACKED:
            raise CodecError(f"body {i} ({role!r}): unknown flag bits 0x{flags:02x}")
        tracked = bool(flags & _FLAG_TRACKED)
        pos, quat = (px, py, pz), (qw, qx, qy, qz)
        _check_body(i, role, pos, quat, residual, tracked)
        bodies.append(BodySample(role=role, pos_world_m=pos, quat_wxyz=quat, residual_mm=residual, tracked=tracked))
    return MocapFrame(frame_number=frame_number, capture_time_us=capture_us, bridge_rx_time_ns=rx_ns, bodies=tuple(bodies))
