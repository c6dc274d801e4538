"""Codec of the mocap payload: golden bytes, round trips, and every malformed input rejected."""

import math
import struct

import numpy as np
import pytest
from helpers import random_unit_quaternions

from slung_wire.mocap_types import BodySample, MocapFrame
from slung_wire import codec
from slung_wire.codec import CodecError, decode_frame, encode_frame

NAN = math.nan

# Hand-written from the layout in the module docstring (not produced by the encoder):
# frame 7, capture 123456 us, rx 1_000_000_000 ns; "vehicle" tracked at (1.0, 0.5, -2.0),
# identity quaternion, residual 0.5 mm; "load" not tracked (all NaN).
F64_1, F64_HALF, F64_M2, F64_0, F64_NAN = ("000000000000f03f", "000000000000e03f", "00000000000000c0",
                                            "0000000000000000", "000000000000f87f")
GOLDEN_HEX = (
    "534c4d46" "0100" "0200"                     # magic, version 1, 2 bodies
    "0700000000000000"                           # frame_number 7
    "40e2010000000000"                           # capture_time_us 123456
    "00ca9a3b00000000"                           # bridge_rx_time_ns 1e9
    + "76656869636c65" + "00" * 9                # "vehicle" NUL-padded to 16
    + F64_1 + F64_HALF + F64_M2                  # position
    + F64_1 + F64_0 + F64_0 + F64_0              # quaternion w x y z
    + F64_HALF                                   # residual
    + "01" + "00" * 7                            # tracked, padding
    + "6c6f6164" + "00" * 12                     # "load"
    + F64_NAN * 8                                # NaN pose and residual
    + "00" + "00" * 7                            # not tracked
)
GOLDEN = bytes.fromhex(GOLDEN_HEX)
GOLDEN_FRAME = MocapFrame(
    frame_number=7, capture_time_us=123456, bridge_rx_time_ns=1_000_000_000,
    bodies=(BodySample("vehicle", (1.0, 0.5, -2.0), (1.0, 0.0, 0.0, 0.0), 0.5, True), BodySample("load")))


def _same(a: MocapFrame, b: MocapFrame) -> bool:
    """Bitwise equality of two frames (NaN == NaN)."""
    if (a.frame_number, a.capture_time_us, a.bridge_rx_time_ns, len(a.bodies)) != \
            (b.frame_number, b.capture_time_us, b.bridge_rx_time_ns, len(b.bodies)):
        return False
    for x, y in zip(a.bodies, b.bodies, strict=True):
        fx = np.array([*x.pos_world_m, *x.quat_wxyz, x.residual_mm])
        fy = np.array([*y.pos_world_m, *y.quat_wxyz, y.residual_mm])
        if x.role != y.role or x.tracked != y.tracked or fx.tobytes() != fy.tobytes():
            return False
    return True


def test_golden_bytes_encode_and_decode():
    assert len(GOLDEN) == codec.payload_size(2) == 32 + 2 * 88
    assert encode_frame(GOLDEN_FRAME) == GOLDEN
    assert _same(decode_frame(GOLDEN), GOLDEN_FRAME)


def test_encoding_string_declares_schema_version():
    assert codec.ENCODING.startswith("application/octet-stream;")
    assert codec.ENCODING.endswith(f"v{codec.SCHEMA_VERSION}")


def _random_frame(rng, n):
    bodies = []
    for i in range(n):
        kind = rng.integers(3)
        if kind == 0:  # tracked 6D body
            q = random_unit_quaternions(rng, 1)[0]
            bodies.append(BodySample(f"b{i}", tuple(rng.normal(size=3) * 5), tuple(q), float(rng.uniform(0, 3)), True))
        elif kind == 1:  # tracked 3D marker: no orientation
            bodies.append(BodySample(f"m{i}", tuple(rng.normal(size=3)), (NAN,) * 4, NAN, True))
        else:
            bodies.append(BodySample(f"lost{i}"))
    return MocapFrame(int(rng.integers(0, 2**63)), int(rng.integers(-2**40, 2**40)), int(rng.integers(0, 2**62)),
                      tuple(bodies))


def test_round_trip_random_frames_bit_exact():
    rng = np.random.default_rng(5)
    for n in (0, 1, 2, 5, codec.MAX_BODIES):
        for _ in range(20):
            f = _random_frame(rng, n)
            data = encode_frame(f)
            assert len(data) == codec.payload_size(n)
            assert _same(decode_frame(data), f)
            assert _same(decode_frame(bytearray(data)), f) and _same(decode_frame(memoryview(data)), f)


def _patched(offset, fmt, *values):
    data = bytearray(GOLDEN)
    struct.pack_into(fmt, data, offset, *values)
    return bytes(data)


BODY0 = codec.HEADER_SIZE
BODY1 = codec.HEADER_SIZE + codec.BODY_SIZE


@pytest.mark.parametrize("payload, words", [
    (b"", "too short"),
    (GOLDEN[:31], "too short"),
    (b"XXXX" + GOLDEN[4:], "magic"),
    (_patched(4, "<H", 2), "schema version 2"),
    (_patched(6, "<H", 3), "does not match 3 bodies"),
    (_patched(6, "<H", 65), "MAX_BODIES"),
    (GOLDEN[:-1], "does not match"),
    (GOLDEN + b"\0", "does not match"),
    (_patched(BODY0 + 80, "<B", 3), "unknown flag"),
    (_patched(BODY1 + 80, "<B", 1), "tracked but pos_world_m is not finite"),
    (_patched(BODY0 + 16, "<d", NAN), "tracked but pos_world_m is not finite"),
    (_patched(BODY0 + 48, "<d", NAN), "partly NaN"),
    (_patched(BODY0 + 40, "<d", 0.9), "not unit norm"),
    (_patched(BODY1 + 16, "<d", 1.0), "not tracked but pose is not all NaN"),
    (_patched(BODY0 + 72, "<d", -1.0), "residual_mm"),
    (_patched(BODY0 + 81, "<B", 1), "padding"),
    (_patched(BODY0, "<16s", b"vehicle\0x"), "role field"),
    (_patched(BODY0, "<16s", b"x" * 16), "role field"),
    (_patched(BODY0, "<16s", b""), "role field"),
    (_patched(BODY0, "<16s", b"\xff\xfe"), "not ASCII"),
    (_patched(BODY1, "<16s", b"vehicle"), "appears twice"),
])
def test_malformed_payloads_rejected_with_named_defect(payload, words):
    with pytest.raises(CodecError, match=words):
        decode_frame(payload)


def test_random_corruption_only_ever_raises_codec_error():
    rng = np.random.default_rng(11)
    outcomes = {"rejected": 0, "accepted": 0}
    for _ in range(3000):
        data = bytearray(GOLDEN)
        for _ in range(rng.integers(1, 4)):
            data[rng.integers(len(data))] = int(rng.integers(256))
        cut = rng.integers(0, len(data) + 1) if rng.random() < 0.2 else len(data)
        try:
            decode_frame(bytes(data[:cut]))
            outcomes["accepted"] += 1
        except CodecError:
            outcomes["rejected"] += 1
    assert outcomes["rejected"] > 1000  # most corruptions are caught, none crash differently


@pytest.mark.parametrize("body, words", [
    (BodySample("x" * 16, (0, 0, 0), (1, 0, 0, 0), 0.0, True), "1..15"),
    (BodySample("", (0, 0, 0), (1, 0, 0, 0), 0.0, True), "1..15"),
    (BodySample("vé", (0, 0, 0), (1, 0, 0, 0), 0.0, True), "ASCII"),
    (BodySample("v", (NAN, 0, 0), (1, 0, 0, 0), 0.0, True), "not finite"),
    (BodySample("v", (0, 0, 0), (2, 0, 0, 0), 0.0, True), "unit norm"),
    (BodySample("v", (0, 0, 0), (1, 0, 0, 0), 0.0, False), "not tracked"),
    (BodySample("v", (0, 0), (1, 0, 0, 0), 0.0, True), "3 and quat_wxyz 4"),
    (BodySample("v", (0, 0, 0), (1, 0, 0, 0), math.inf, True), "residual_mm"),
])
def test_encode_rejects_invalid_bodies(body, words):
    with pytest.raises(CodecError, match=words):
        encode_frame(MocapFrame(1, 0, 0, (body,)))


def test_encode_rejects_bad_header_fields_and_duplicates():
    b = BodySample("v", (0, 0, 0), (1, 0, 0, 0), 0.0, True)
    with pytest.raises(CodecError, match="frame_number"):
        encode_frame(MocapFrame(-1, 0, 0, (b,)))
    with pytest.raises(CodecError, match="capture_time_us"):
        encode_frame(MocapFrame(1, 2**63, 0, (b,)))
    with pytest.raises(CodecError, match="appears twice"):
        encode_frame(MocapFrame(1, 0, 0, (b, b)))
    with pytest.raises(CodecError, match="MAX_BODIES"):
        encode_frame(MocapFrame(1, 0, 0, tuple(BodySample(f"r{i}") for i in range(codec.MAX_BODIES + 1))))


def test_codec_error_is_value_error_and_codec_imports_no_zenoh():
    import subprocess
    import sys

    assert issubclass(CodecError, ValueError)
    out = subprocess.run([sys.executable, "-c", "import sys, slung_wire.codec; print('zenoh' in sys.modules)"],
                         capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
