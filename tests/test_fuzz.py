"""Bad input, fuzzed: random, truncated and hostile input to the mocap codec, the scenario
loader, the bench vehicle's MAVLink endpoint (real UDP on 127.0.0.1) and the QTM-protocol
server (real TCP on 127.0.0.1) gives a clear error or is counted and dropped: never another
exception, a hang, a dead thread or a non-finite value reaching the simulator.

The default suite runs a short profile (``SLUNG_FUZZ_EXAMPLES`` examples per property,
default 40). A longer run on demand::

    SLUNG_FUZZ_MINUTES=10 pytest -m fuzz tests/test_fuzz.py

spends that many minutes in total, shared between the properties, each repeated with fresh
random seeds until its share is used up.
"""

from __future__ import annotations

import argparse
import math
import os
import socket
import struct
import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

from app.plumbing.net import free_local_port
from slung_wire.mocap_types import BodySample, MocapFrame
from slung_wire.codec import (BODY_SIZE, HEADER_SIZE, MAGIC, SCHEMA_VERSION, CodecError,
                                decode_frame, encode_frame)
from app.commands import sim as sim_cli
from sim.px4.mavlink_endpoint import parse_datagram
from sim.bench.qtm.server import QtmServer
from sim.scenarios.loader import SCENARIO_DIR, builtin_names, load_scenario

pytestmark = pytest.mark.realtime


def _env_number(name: str, default: float) -> float:
    raw = os.environ.get(name, "")
    if not raw:
        return default
    try:
        v = float(raw)
    except ValueError:
        raise pytest.UsageError(f"{name}={raw!r} is not a number") from None
    if not (math.isfinite(v) and v >= 0):
        raise pytest.UsageError(f"{name}={raw!r} must be a finite number >= 0")
    return v


FUZZ_MINUTES = _env_number("SLUNG_FUZZ_MINUTES", 0.0)
EXAMPLES = int(_env_number("SLUNG_FUZZ_EXAMPLES", 40))
QUICK = settings(max_examples=EXAMPLES, deadline=None, database=None,
                 suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture,
                                        HealthCheck.data_too_large, HealthCheck.filter_too_much])

# floats a hostile sender would pick: NaN, infinities, float32 extremes, subnormals, zero signs
HOSTILE_F = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=32),
                      st.sampled_from([math.nan, math.inf, -math.inf, 3.4e38, -3.4e38, 1e-45, -0.0, 0.0, 1.0, 0.5]))
HOSTILE_F64 = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                        st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, 5e-324, -0.0]))


# ============================================================================ mocap codec
roles = st.text(alphabet=st.characters(min_codepoint=33, max_codepoint=126), min_size=1, max_size=15)


@st.composite
def valid_frames(draw):
    names = draw(st.lists(roles, min_size=0, max_size=5, unique=True))
    bodies = []
    for r in names:
        if draw(st.booleans()):
            pos = tuple(draw(st.floats(-1e6, 1e6)) for _ in range(3))
            q = [draw(st.floats(-1, 1)) for _ in range(4)]
            n = math.sqrt(sum(c * c for c in q))
            quat = tuple(c / n for c in q) if n > 0.1 else (math.nan,) * 4
            bodies.append(BodySample(r, pos, quat, draw(st.one_of(st.just(math.nan), st.floats(0, 1e3))), True))
        else:
            bodies.append(BodySample(r))
    return MocapFrame(frame_number=draw(st.integers(0, 2**64 - 1)), capture_time_us=draw(st.integers(-2**63, 2**63 - 1)),
                      bridge_rx_time_ns=draw(st.integers(-2**63, 2**63 - 1)), bodies=tuple(bodies))


def _decode_or_codec_error(data: bytes):
    """decode_frame accepts (and then the payload is exactly what encode_frame makes of the
    frame) or raises CodecError with a message; nothing else."""
    try:
        frame = decode_frame(data)
    except CodecError as e:
        assert str(e), "a CodecError must say what is wrong"
        return None
    assert encode_frame(frame) == bytes(data)
    for b in frame.bodies:
        if b.tracked:
            assert all(math.isfinite(v) for v in b.pos_world_m)
        else:
            assert all(math.isnan(v) for v in b.pos_world_m + b.quat_wxyz)
    return frame


@QUICK
@given(data=st.one_of(st.binary(max_size=600),
                      st.builds(lambda n, rest: struct.pack("<4sHH", MAGIC, SCHEMA_VERSION, n) + rest,
                                st.integers(0, 70), st.binary(max_size=400))))
def prop_codec_random_bytes(data):
    _decode_or_codec_error(data)


@QUICK
@given(frame=valid_frames(), how=st.sampled_from(["truncate", "extend", "flip", "float"]),
       at=st.integers(0, 10_000), byte=st.integers(0, 255), value=HOSTILE_F64)
def prop_codec_damaged_payload(frame, how, at, byte, value):
    good = encode_frame(frame)
    data = bytearray(good)
    if how == "truncate":
        data = data[:at % (len(data) + 1)]
    elif how == "extend":
        data += bytes([byte]) * (1 + at % 100)
    elif how == "flip":
        data[at % len(data)] ^= (byte or 1)
    elif frame.bodies:  # a hostile float in one body field, the rest intact
        i = at % len(frame.bodies)
        k = (at // 7) % 8
        struct.pack_into("<d", data, HEADER_SIZE + i * BODY_SIZE + 16 + 8 * k, value)
    out = _decode_or_codec_error(bytes(data))
    if how == "truncate" and len(data) < len(good):
        assert out is None


@QUICK
@given(frame_number=st.one_of(st.integers(-2**70, 2**70), st.floats(allow_nan=True), st.booleans(), st.none(), st.text(max_size=3)),
       capture=st.one_of(st.integers(-2**70, 2**70), st.floats(allow_nan=True), st.none()),
       role=st.one_of(roles, st.text(max_size=20), st.integers(), st.none(), st.binary(max_size=4)),
       pos=st.one_of(st.tuples(HOSTILE_F64, HOSTILE_F64, HOSTILE_F64), st.lists(HOSTILE_F64, max_size=5),
                     st.just(("a", "b", "c")), st.none()),
       quat=st.one_of(st.tuples(HOSTILE_F64, HOSTILE_F64, HOSTILE_F64, HOSTILE_F64), st.just((1.0, 0.0, 0.0, 0.0)),
                      st.lists(HOSTILE_F64, max_size=5)),
       residual=st.one_of(HOSTILE_F64, st.text(max_size=2), st.none()),
       tracked=st.one_of(st.booleans(), st.integers(-2, 2), st.none()))
def prop_codec_encode_hostile_frame(frame_number, capture, role, pos, quat, residual, tracked):
    body = BodySample(role, pos, quat, residual, tracked)
    frame = MocapFrame(frame_number=frame_number, capture_time_us=capture, bridge_rx_time_ns=0, bodies=(body,))
    try:
        data = encode_frame(frame)
    except CodecError as e:
        assert str(e)
        return
    back = decode_frame(data)  # what encode accepts, decode accepts
    assert back.frame_number == frame_number and back.bodies[0].role == role


def test_codec_random_bytes():
    prop_codec_random_bytes()


def test_codec_damaged_payload():
    prop_codec_damaged_payload()


def test_codec_encode_hostile_frame():
    prop_codec_encode_hostile_frame()


@pytest.mark.parametrize("kw, needle", [
    (dict(frame_number=1.5), "frame_number"),
    (dict(frame_number=True), "frame_number"),
    (dict(frame_number=None), "frame_number"),
    (dict(capture_time_us=2.0), "capture_time_us"),
])
def test_codec_encode_refuses_non_integer_header_fields(kw, needle):
    # found by fuzzing: a float frame number passed the range check and reached struct.pack
    args = dict(frame_number=1, capture_time_us=0, bridge_rx_time_ns=0, bodies=())
    args.update(kw)
    with pytest.raises(CodecError, match=needle):
        encode_frame(MocapFrame(**args))


@pytest.mark.parametrize("body, needle", [
    (BodySample("load", ("a", 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), 0.0, True), "pos_world_m"),
    (BodySample("load", None, (1.0, 0.0, 0.0, 0.0), 0.0, True), "pos_world_m"),
    (BodySample("load", (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), "x", True), "residual_mm"),
    (BodySample("load", (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), None, True), "residual_mm"),
    (BodySample("load", (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), 0.0, 2), "tracked"),
])
def test_codec_encode_names_the_bad_body_field(body, needle):
    # found by fuzzing: these raised TypeError / a bare float() ValueError, or packed 2 as tracked
    with pytest.raises(CodecError, match=needle):
        encode_frame(MocapFrame(frame_number=1, capture_time_us=0, bridge_rx_time_ns=0, bodies=(body,)))


@pytest.mark.parametrize("pos, quat, tracked", [
    ((math.inf, math.nan, math.nan), (math.nan,) * 4, False),
    ((math.nan,) * 3, (math.nan, -math.inf, math.nan, math.nan), False),
    ((0.0, 0.0, 1.0), (math.inf,) * 4, True),
    ((0.0, 0.0, 1.0), (math.inf, math.nan, math.nan, math.nan), True),
])
def test_codec_refuses_infinite_pose_parts(pos, quat, tracked):
    # found by fuzzing: an infinity passed the "not finite = NaN" test (untracked with inf, or a
    # tracked body with an infinite quaternion read as "no orientation"), both ways
    body = BodySample("load", pos, quat, math.nan, tracked)
    frame = MocapFrame(frame_number=1, capture_time_us=0, bridge_rx_time_ns=0, bodies=(body,))
    with pytest.raises(CodecError, match="load"):
        encode_frame(frame)
    good = encode_frame(MocapFrame(frame_number=1, capture_time_us=0, bridge_rx_time_ns=0, bodies=(BodySample("load"),)))
    raw = bytearray(good)
    struct.pack_into("<7dB", raw, HEADER_SIZE + 16, *pos, *quat, 1 if tracked else 0)
    with pytest.raises(CodecError, match="load"):
        decode_frame(bytes(raw))


# ============================================================================ scenario loader
def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v == math.inf else "-inf" if v == -math.inf else repr(v))
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f'"{k}" = {_toml_value(x)}' for k, x in v.items()) + "}"
    raise TypeError(type(v))


def _toml(d: dict, prefix: str = "") -> str:
    scal = [f'"{k}" = {_toml_value(v)}' for k, v in d.items() if not isinstance(v, dict)]
    out = ([f"[{prefix}]"] if prefix and scal else []) + scal
    for k, v in d.items():
        if isinstance(v, dict):
            out.append(_toml(v, f"{prefix}.{k}" if prefix else k))
    return "\n".join(out)


def _leaves(d: dict, path=()):
    for k, v in d.items():
        if isinstance(v, dict):
            yield from _leaves(v, path + (k,))
        else:
            yield path + (k,)


import tomllib

_BUILTIN = {n: tomllib.loads((SCENARIO_DIR / f"{n}.toml").read_text()) for n in builtin_names()}
HOSTILE_VALUE = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True), st.integers(-2**63, 2**63 - 1), st.booleans(),
    st.text(max_size=8), st.lists(st.floats(allow_nan=True), max_size=5), st.just([]), st.just({"x": 1}),
    st.sampled_from([0, -1, 0.0, -0.0, 1e308, -1e308, 1e-308, 1e9, "hanging", "landed", "hold", "circle"]))


@QUICK
@given(name=st.sampled_from(sorted(_BUILTIN)), picks=st.lists(st.tuples(st.integers(0, 10_000), HOSTILE_VALUE),
                                                              min_size=1, max_size=3),
       extra=st.one_of(st.none(), st.tuples(st.text(alphabet="abcxyz_", min_size=1, max_size=6), HOSTILE_VALUE)))
def prop_scenario_hostile_values(tmp_dir, name, picks, extra):
    import copy

    data = copy.deepcopy(_BUILTIN[name])
    leaves = list(_leaves(data))
    for k, v in picks:
        path = leaves[k % len(leaves)]
        node = data
        for p in path[:-1]:
            node = node[p]
        node[path[-1]] = v
    if extra is not None:  # an unknown key in some table
        node = data[list(data)[extra[0].__len__() % len(data)]]
        if isinstance(node, dict):
            node[extra[0]] = extra[1]
    f = tmp_dir / "fuzzed.toml"
    f.write_text(_toml(data))
    _load_or_clear_error(f)


@QUICK
@given(text=st.one_of(st.text(max_size=300), st.binary(max_size=300).map(lambda b: b.decode("latin-1"))),
       raw=st.one_of(st.none(), st.binary(max_size=200)))
def prop_scenario_random_text(tmp_dir, text, raw):
    f = tmp_dir / "random.toml"
    if raw is not None:
        f.write_bytes(raw)
    else:
        f.write_text(text, encoding="utf-8")
    _load_or_clear_error(f)


def _load_or_clear_error(f):
    try:
        sc = load_scenario(f)
    except ValueError as e:
        msg = str(e)
        assert msg and "\n" not in msg.strip() or "not valid TOML" in msg, msg
        assert f.name in msg or str(f) in msg, f"the error must name the file: {msg}"
        return
    # accepted: every number the plant and the mission run on is finite
    assert sc.sim.load.mass_kg > 0 and math.isfinite(sc.sim.load.mass_kg)
    assert math.isfinite(sc.sim.load.cable_length_m) and sc.sim.load.cable_length_m > 0


@pytest.mark.parametrize("kind", ["[]", "[1, 2]", "{ a = 1 }", "3", "true"])
def test_scenario_reference_kind_of_the_wrong_type_is_a_clear_error(tmp_path, kind):
    # found by fuzzing: a list as [mission.reference] kind raised TypeError (unhashable)
    text = (SCENARIO_DIR / "hover.toml").read_text()
    f = tmp_path / "bad-kind.toml"
    import re

    f.write_text(re.sub(r'(?m)^kind\s*=.*$', f"kind = {kind}", text, count=1))
    with pytest.raises(ValueError, match=r"bad-kind.toml: .*kind must be one of"):
        load_scenario(f)


@pytest.fixture()
def tmp_dir(tmp_path):
    return tmp_path


def test_scenario_hostile_values(tmp_dir):
    prop_scenario_hostile_values(tmp_dir)


def test_scenario_random_text(tmp_dir):
    prop_scenario_random_text(tmp_dir)


# ============================================================================ bench MAVLink
GCS_SYSID, GCS_COMPID = 245, 190
_COMMANDS = [400, 176, 21, 22, 185, 511, 512, 520, 0, 65535]
u8, u16, u32 = st.integers(0, 255), st.integers(0, 65535), st.integers(0, 2**32 - 1)
i32, i64 = st.integers(-2**31, 2**31 - 1), st.integers(-2**63, 2**63 - 1)
tgt = st.sampled_from([0, 1, 2, 255])
param_id = st.one_of(st.sampled_from([b"COM_OF_LOSS_T", b"COM_OBL_RC_ACT", b"MPC_THR_HOVER", b"MIS_TAKEOFF_ALT",
                                      b"MPC_LAND_SPEED", b"COM_DISARM_PRFLT", b"NOPE"]), st.binary(max_size=16))

MESSAGES = st.one_of(
    st.builds(mavlink.MAVLink_set_attitude_target_message, u32, tgt, tgt, u8,
              st.lists(HOSTILE_F, min_size=4, max_size=4), HOSTILE_F, HOSTILE_F, HOSTILE_F, HOSTILE_F),
    st.builds(mavlink.MAVLink_command_long_message, tgt, tgt, st.one_of(st.sampled_from(_COMMANDS), u16), u8,
              HOSTILE_F, HOSTILE_F, HOSTILE_F, HOSTILE_F, HOSTILE_F, HOSTILE_F, HOSTILE_F),
    st.builds(mavlink.MAVLink_command_int_message, tgt, tgt, u8, st.one_of(st.sampled_from(_COMMANDS), u16), u8, u8,
              HOSTILE_F, HOSTILE_F, HOSTILE_F, HOSTILE_F, i32, i32, HOSTILE_F),
    st.builds(mavlink.MAVLink_param_set_message, tgt, tgt, param_id, HOSTILE_F, u8),
    st.builds(mavlink.MAVLink_param_request_read_message, tgt, tgt, param_id, st.integers(-32768, 32767)),
    st.builds(mavlink.MAVLink_param_request_list_message, tgt, tgt),
    st.builds(mavlink.MAVLink_timesync_message, i64, i64),
    st.builds(mavlink.MAVLink_vision_position_estimate_message, st.integers(0, 2**64 - 1), HOSTILE_F, HOSTILE_F,
              HOSTILE_F, HOSTILE_F, HOSTILE_F, HOSTILE_F),
    st.builds(mavlink.MAVLink_heartbeat_message, u8, u8, u8, u32, u8, u8),
)


@st.composite
def hostile_datagrams(draw):
    mav = mavlink.MAVLink(None, srcSystem=draw(st.sampled_from([GCS_SYSID, 1, 0, 255])),
                          srcComponent=draw(st.sampled_from([GCS_COMPID, 1, 0])))
    msgs = draw(st.lists(MESSAGES, min_size=1, max_size=4))
    data = b"".join(m.pack(mav, force_mavlink1=draw(st.booleans()) and m.get_msgId() < 256) for m in msgs)
    how = draw(st.sampled_from(["valid", "valid", "truncate", "garbage", "random", "flip"]))
    if how == "truncate":
        data = data[:draw(st.integers(0, len(data)))]
    elif how == "garbage":
        data = draw(st.binary(max_size=20)) + data + draw(st.binary(max_size=20))
    elif how == "random":
        data = draw(st.binary(min_size=1, max_size=300))
    elif how == "flip":
        b = bytearray(data)
        b[draw(st.integers(0, len(b) - 1))] ^= draw(st.integers(1, 255))
        data = bytes(b)
    return data or b"\x00"


@pytest.fixture(scope="module")
def bench():
    parser = argparse.ArgumentParser()
    sim_cli.add_arguments(parser)
    args = parser.parse_args(["--mocap", "none", "--mavlink-bind", "127.0.0.1:0",
                              "--mavlink-port", str(free_local_port(socket.SOCK_DGRAM))])
    rt = sim_cli.build(args, log=lambda *a, **k: None)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind(("127.0.0.1", 0))
        sock.settimeout(0.2)
        yield rt, sock
    finally:
        sock.close()
        rt.stop()


def _alive_and_finite(rt) -> None:
    assert rt.physics.alive and rt.physics.error is None, f"the physics thread died: {rt.physics.error!r}"
    assert rt.endpoint._thread is not None and rt.endpoint._thread.is_alive(), "the MAVLink thread died"
    s = rt.vehicle.sim.state
    t0 = rt.vehicle.snapshot.t_s
    t_end = time.monotonic() + 10.0
    while rt.vehicle.snapshot.t_s <= t0 and time.monotonic() < t_end:
        time.sleep(0.005)
    assert rt.vehicle.snapshot.t_s > t0, "simulated time stopped"
    assert rt.physics.alive
    sp = rt.vehicle.commander.applied_target
    if sp is not None:  # the offboard setpoint the rate loop flies: finite in every field it uses
        m = sp.type_mask
        if not m & 0x03:  # body rates flown (as PX4: roll and pitch not ignored; yaw unless ignored)
            assert all(math.isfinite(v) for v in sp.rate_frd_rad_s[:2] + (() if m & 0x04 else sp.rate_frd_rad_s[2:])), sp
        else:
            assert all(math.isfinite(v) for v in sp.q_ned_frd_wxyz), sp
        assert m & 0x40 or math.isfinite(sp.thrust_norm), sp
    snap = rt.vehicle.snapshot
    assert all(math.isfinite(v) for v in snap.pos_ned_m) and all(math.isfinite(v) for v in snap.rate_frd_rad_s), s


def _send_and_settle(rt, sock, datagrams) -> None:
    ep = rt.endpoint
    before = ep.rx.datagrams
    addr = ep.local_address
    for d in datagrams:
        sock.sendto(d, addr)
    t_end = time.monotonic() + 10.0
    while ep.rx.datagrams < before + len(datagrams) and time.monotonic() < t_end:
        time.sleep(0.002)
    assert ep.rx.datagrams >= before + len(datagrams), "datagrams were not all read"


def _timesync_answered(rt) -> bool:
    """A fresh socket (not a telemetry peer yet, so the answer is not buried under streams
    the fuzzing may have sped up) gets the TIMESYNC answer."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        sock.settimeout(0.2)
        return _timesync_on(rt, sock)


def _timesync_on(rt, sock) -> bool:
    mav = mavlink.MAVLink(None, srcSystem=GCS_SYSID, srcComponent=GCS_COMPID)
    tag = time.monotonic_ns()
    sock.sendto(mavlink.MAVLink_timesync_message(0, tag).pack(mav), rt.endpoint.local_address)
    dec = mavlink.MAVLink(None)
    t_end = time.monotonic() + 10.0
    while time.monotonic() < t_end:
        try:
            data = sock.recv(65535)
        except (TimeoutError, BlockingIOError):
            continue
        for m in parse_datagram(data, dec)[0]:
            if m.get_type() == "TIMESYNC" and m.ts1 == tag:
                return True
    return False


@QUICK
@given(datagrams=st.lists(hostile_datagrams(), min_size=1, max_size=5))
def prop_mavlink_hostile(bench, datagrams):
    rt, sock = bench
    bad0 = rt.endpoint.rx.bad_bytes
    _send_and_settle(rt, sock, datagrams)
    assert rt.endpoint.rx.bad_bytes >= bad0
    _alive_and_finite(rt)


def test_mavlink_hostile_datagrams(bench):
    rt, sock = bench
    rx0 = dict(vars(rt.endpoint.rx))
    prop_mavlink_hostile(bench)
    rx = vars(rt.endpoint.rx)
    # both paths were exercised: valid hostile messages reached the handler, garbage was counted
    assert rx["messages"] > rx0["messages"] and rx["bad_bytes"] > rx0["bad_bytes"], (rx0, rx)
    assert rt.vehicle.commander.stats.setpoints_received > 0
    assert _timesync_answered(rt), "the endpoint stopped answering after the fuzzing"


@pytest.mark.parametrize("p0", [math.nan, math.inf, -math.inf, 3.4e38, -1.0, 1e10])
def test_mavlink_message_interval_and_request_with_hostile_id_are_denied(bench, p0):
    # found by fuzzing: int(NaN) / int(inf) raised inside the handler, so no COMMAND_ACK came back
    rt, _ = bench
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # a fresh one: only the answers arrive
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.2)
    try:
        _acks_deny(rt, sock, p0)
    finally:
        sock.close()
    _alive_and_finite(rt)


def _acks_deny(rt, sock, p0):
    mav = mavlink.MAVLink(None, srcSystem=GCS_SYSID, srcComponent=GCS_COMPID)
    dec = mavlink.MAVLink(None)
    for cmd in (511, 512):
        sock.sendto(mavlink.MAVLink_command_long_message(1, 1, cmd, 0, p0, 1000.0, 0, 0, 0, 0, 0).pack(mav),
                    rt.endpoint.local_address)
        ack = None
        t_end = time.monotonic() + 10.0
        while ack is None and time.monotonic() < t_end:
            try:
                data = sock.recv(65535)
            except (TimeoutError, BlockingIOError):
                continue
            for m in parse_datagram(data, dec)[0]:
                if m.get_type() == "COMMAND_ACK" and m.command == cmd:
                    ack = m
        assert ack is not None, f"no COMMAND_ACK for command {cmd} with param1 {p0}"
        assert ack.result in (mavlink.MAV_RESULT_DENIED, mavlink.MAV_RESULT_UNSUPPORTED)


# ============================================================================ QTM server
_QTM_WORDS = ["Version", "Version 1.25", "Version 9.99", "Version x", "QTMVersion", "ByteOrder", "GetState",
              "TakeControl", "ReleaseControl", "GetParameters", "GetParameters All", "GetParameters 6D 3D General",
              "StreamFrames", "StreamFrames AllFrames 6D", "StreamFrames Frequency:0 6D", "StreamFrames Frequency:-5 3D",
              "StreamFrames FrequencyDivisor:0 6DRes", "StreamFrames Stop", "GetCurrentFrame 6D", "GetCurrentFrame",
              "StreamFrames AllFrames 6D 6D 6D", "Nope", ""]


@st.composite
def qtm_packets(draw):
    kind = draw(st.sampled_from(["cmd", "cmd", "hostile_cmd", "type", "size", "random", "truncated"]))
    if kind in ("cmd", "hostile_cmd"):
        text = draw(st.sampled_from(_QTM_WORDS))
        if kind == "hostile_cmd":
            text += " " + draw(st.text(max_size=40))
        body = text.encode("utf-8", "surrogatepass") + b"\0"
        return struct.pack("<II", 8 + len(body), 1) + body
    if kind == "type":
        body = draw(st.binary(max_size=40))
        return struct.pack("<II", 8 + len(body), draw(st.integers(0, 2**32 - 1))) + body
    if kind == "size":
        return struct.pack("<II", draw(st.sampled_from([0, 1, 7, 2**20 + 1, 2**32 - 1])), 1) + draw(st.binary(max_size=20))
    if kind == "truncated":
        pkt = struct.pack("<II", 8 + 20, 1) + b"GetState\0"
        return pkt[:draw(st.integers(1, len(pkt)))]
    return draw(st.binary(min_size=1, max_size=200))


@pytest.fixture(scope="module")
def qtm():
    srv = QtmServer(["vehicle", "load"], host="127.0.0.1", port=0).start_in_thread()
    try:
        srv.submit_frame(frame_number=1, capture_time_us=0, body_pos_world_m=[[0, 0, 1], [0, 0, 0.5]],
                         body_quat_wxyz=[[1, 0, 0, 0], [1, 0, 0, 0]])
        yield srv
    finally:
        srv.stop_thread()


def _read_packets(sock, until_s: float) -> list[tuple[int, bytes]]:
    """Packets until the peer closes or ``until_s`` passes; every one must be well framed."""
    buf = b""
    t_end = time.monotonic() + until_s
    while time.monotonic() < t_end:
        try:
            chunk = sock.recv(65536)
        except TimeoutError:
            continue
        except ConnectionResetError:
            break
        if not chunk:
            break
        buf += chunk
    out = []
    while len(buf) >= 8:
        size, ptype = struct.unpack_from("<II", buf)
        assert 8 <= size <= 1 << 20, f"server sent a malformed header (size {size})"
        if len(buf) < size:
            break
        out.append((ptype, buf[8:size]))
        buf = buf[size:]
    return out


def _qtm_answers(srv) -> bool:
    with socket.create_connection(("127.0.0.1", srv.port), timeout=5.0) as s:
        s.settimeout(0.2)
        body = b"QTMVersion\0"
        s.sendall(struct.pack("<II", 8 + len(body), 1) + body)
        t_end = time.monotonic() + 10.0
        buf = b""
        while time.monotonic() < t_end and b"QTM Version" not in buf:
            try:
                buf += s.recv(4096)
            except TimeoutError:
                continue
        return b"QTM Version" in buf


@QUICK
@given(packets=st.lists(qtm_packets(), min_size=1, max_size=6), split=st.integers(1, 7))
def prop_qtm_hostile(qtm, packets, split):
    data = b"".join(packets)
    with socket.create_connection(("127.0.0.1", qtm.port), timeout=5.0) as s:
        s.settimeout(0.05)
        for i in range(0, len(data), max(1, len(data) // split)):  # arbitrary TCP segmentation
            try:
                s.sendall(data[i:i + max(1, len(data) // split)])
            except (BrokenPipeError, ConnectionResetError):
                break
        try:
            s.shutdown(socket.SHUT_WR)
        except OSError:
            pass
        got = _read_packets(s, 0.3)
    for ptype, body in got:
        assert ptype in (0, 1, 2, 3, 4, 6), ptype
        if ptype == 0:
            assert body.rstrip(b"\0"), "an error packet must say what is wrong"
    assert qtm.running


def test_qtm_server_hostile_packets(qtm):
    prop_qtm_hostile(qtm)
    assert _qtm_answers(qtm), "the QTM server stopped answering after the fuzzing"
    # every fuzzing connection is gone from the server (no client state left behind)
    t_end = time.monotonic() + 10.0
    while qtm.stats.clients_connected > 0 and time.monotonic() < t_end:
        time.sleep(0.02)
    assert qtm.stats.clients_connected == 0


# ============================================================================ the long run
_LONG = [
    ("codec_random_bytes", lambda r: prop_codec_random_bytes()),
    ("codec_damaged_payload", lambda r: prop_codec_damaged_payload()),
    ("codec_encode_hostile_frame", lambda r: prop_codec_encode_hostile_frame()),
    ("scenario_hostile_values", lambda r: prop_scenario_hostile_values(r.getfixturevalue("tmp_dir"))),
    ("scenario_random_text", lambda r: prop_scenario_random_text(r.getfixturevalue("tmp_dir"))),
    ("mavlink_hostile", lambda r: prop_mavlink_hostile(r.getfixturevalue("bench"))),
    ("qtm_hostile", lambda r: prop_qtm_hostile(r.getfixturevalue("qtm"))),
]


@pytest.mark.fuzz
@pytest.mark.timeout(int(FUZZ_MINUTES * 60 * 1.5) + 300)
@pytest.mark.parametrize("name, run", _LONG, ids=[n for n, _ in _LONG])
def test_fuzz_long(request, name, run):
    if FUZZ_MINUTES <= 0:
        pytest.skip("the long fuzzing run: SLUNG_FUZZ_MINUTES=N pytest -m fuzz tests/test_fuzz.py")
    share_s = FUZZ_MINUTES * 60.0 / len(_LONG)
    t_end = time.monotonic() + share_s
    rounds = 0
    while time.monotonic() < t_end:
        run(request)  # a fresh random seed each round
        rounds += 1
    assert rounds >= 1
