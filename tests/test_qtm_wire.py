"""The bench QTM server's wire format and command grammar, without a socket.

Round trip through the official ``qtm-rt`` packet parser (the client the bridge runs), packet
framing at every split point, and the refusals of the command grammar.
"""

import math
import struct

import numpy as np
import pytest
from qtm_rt.packet import QRTPacket

from app.core.frames import quat_to_rotmat
from mocap_bridge.qtm_frames import qtm_pose_to_world, qtm_position_mm_to_world_m
from sim.bench.qtm import commands as C
from sim.bench.qtm.wire import (
    HEADER, MAX_PACKET, PT_COMMAND, PT_DATA, MalformedPacket, euler_xyz_deg, iter_packets, pack_frame, text_packet,
)

F32 = 2e-7  # float32 relative resolution


def _random_quat(rng):
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


def _parsed(pf, names):
    pkt = pf.data_packet(tuple(names))
    size, ptype = HEADER.unpack_from(pkt, 0)
    assert (size, ptype) == (len(pkt), PT_DATA)
    return QRTPacket(pkt[HEADER.size:])


def test_frame_round_trips_through_the_qtm_rt_parser():
    rng = np.random.default_rng(7)
    pos = rng.uniform(-3, 3, size=(2, 3))
    quat = np.array([_random_quat(rng) for _ in range(2)])
    mpos = np.array([[0.4, -1.2, 0.9], [math.nan] * 3, [2.0, 0.1, 0.05]])
    pf = pack_frame(2, 3, frame_number=4_000_000_000, capture_time_us=-123_456_789_012, body_pos_world_m=pos,
                    body_quat_wxyz=quat, body_residual_mm=[0.25, 1.5], marker_pos_world_m=mpos,
                    marker_residual_mm=[0.1, 0.2, 0.3])
    p = _parsed(pf, ["6dres", "3dres", "3dnolabelsres", "6deuler"])
    assert (p.framenumber, p.timestamp) == (4_000_000_000, -123_456_789_012)

    info, bodies = p.get_6d_residual()
    assert info.body_count == 2
    for i, (xyz, rot, res) in enumerate(bodies):
        got_pos, got_q, tracked = qtm_pose_to_world(xyz, rot.matrix)
        assert tracked
        np.testing.assert_allclose(got_pos, pos[i], atol=1e-6)
        assert abs(abs(float(np.dot(got_q, quat[i]))) - 1.0) < 1e-6  # same rotation (q and -q alike)
        assert res.residual == pytest.approx([0.25, 1.5][i], rel=F32)

    info, markers = p.get_3d_markers_residual()
    assert info.marker_count == 3
    for i, m in enumerate(markers):
        got = qtm_position_mm_to_world_m((m.x, m.y, m.z))
        if i == 1:
            assert all(math.isnan(v) for v in got) and math.isnan(m.residual)
        else:
            np.testing.assert_allclose(got, mpos[i], atol=1e-6)
    info, unlabelled = p.get_3d_markers_no_label_residual()
    assert [m.id for m in unlabelled] == [1, 3]  # only the markers seen, id = index + 1

    _, eulers = p.get_6d_euler()
    for i, (_xyz, ang) in enumerate(eulers):
        a1, a2, a3 = (math.radians(v) for v in (ang.a1, ang.a2, ang.a3))
        rx = np.array([[1, 0, 0], [0, math.cos(a1), -math.sin(a1)], [0, math.sin(a1), math.cos(a1)]])
        ry = np.array([[math.cos(a2), 0, math.sin(a2)], [0, 1, 0], [-math.sin(a2), 0, math.cos(a2)]])
        rz = np.array([[math.cos(a3), -math.sin(a3), 0], [math.sin(a3), math.cos(a3), 0], [0, 0, 1]])
        # QTM's axes are the project world's (z up): R = Rx(a1) Ry(a2) Rz(a3) is the body's attitude.
        np.testing.assert_allclose(rx @ ry @ rz, quat_to_rotmat(tuple(quat[i])), atol=1e-5)


def test_lost_body_is_nan_with_nan_residual():
    pf = pack_frame(1, 0, frame_number=1, capture_time_us=0, body_pos_world_m=[[math.nan] * 3],
                    body_quat_wxyz=[[math.nan] * 4], body_residual_mm=[0.5])
    (xyz, rot, res), = _parsed(pf, ["6dres"]).get_6d_residual()[1]
    assert all(math.isnan(v) for v in (*xyz, *rot.matrix, res.residual))


@pytest.mark.parametrize("bad, what", [
    (dict(frame_number=2**32), "frame_number"), (dict(frame_number=-1), "frame_number"),
    (dict(capture_time_us=1.5), "capture_time_us"), (dict(body_pos_world_m=[[0, 0, 0]] * 2), "body_pos_world_m"),
    (dict(body_residual_mm=[0.1, 0.2]), "body_residual_mm"),
])
def test_pack_frame_refuses_bad_input_naming_it(bad, what):
    args = dict(frame_number=1, capture_time_us=0, body_pos_world_m=[[0, 0, 1]], body_quat_wxyz=[[1, 0, 0, 0]])
    args.update(bad)
    with pytest.raises(ValueError, match=what):
        pack_frame(1, 0, **args)


def test_euler_gimbal_lock_still_reproduces_the_rotation():
    for q in ((math.cos(math.pi / 4), 0.0, math.sin(math.pi / 4), 0.0), (math.cos(math.pi / 4), 0.0, -math.sin(math.pi / 4), 0.0)):
        R = quat_to_rotmat(q)
        a1, a2, a3 = (math.radians(v) for v in euler_xyz_deg(R))
        assert abs(a2) == pytest.approx(math.pi / 2, abs=1e-9) and a3 == 0.0
        rx = np.array([[1, 0, 0], [0, math.cos(a1), -math.sin(a1)], [0, math.sin(a1), math.cos(a1)]])
        ry = np.array([[math.cos(a2), 0, math.sin(a2)], [0, 1, 0], [-math.sin(a2), 0, math.cos(a2)]])
        np.testing.assert_allclose(rx @ ry, R, atol=1e-9)


def test_iter_packets_reassembles_a_stream_split_anywhere():
    stream = b"".join(text_packet(PT_COMMAND, t) for t in ("version 1.25", "getstate", "x" * 300))
    want = [(PT_COMMAND, t.encode() + b"\0") for t in ("version 1.25", "getstate", "x" * 300)]
    for cut in range(len(stream) + 1):
        buf, got = bytearray(), []
        for chunk in (stream[:cut], stream[cut:]):
            buf += chunk
            got += list(iter_packets(buf))
        assert got == want and not buf, cut


@pytest.mark.parametrize("size", [0, HEADER.size - 1, MAX_PACKET + 1])
def test_iter_packets_refuses_an_impossible_header_after_the_good_ones(size):
    good = text_packet(PT_COMMAND, "getstate")
    buf = bytearray(good + struct.pack("<II", size, PT_COMMAND) + b"tail")
    it = iter_packets(buf)
    assert next(it) == (PT_COMMAND, b"getstate\0")
    with pytest.raises(MalformedPacket, match=f"size {size}"):
        next(it)


def test_versions_served_are_exactly_1_8_to_1_25():
    assert [m for m in range(0, 40) if C.version_ok(f"1.{m}")] == list(range(8, 26))
    for bad in ("2.10", "1", "1.", "1.x", "1.10.1", "", "01.10"):
        assert not C.version_ok(bad), bad


def test_components_any_case_deduplicated_in_order_and_unknown_refused():
    assert C.parse_components(["6DRes", "3d", "6dres", "3DNoLabels"]) == ("6dres", "3d", "3dnolabels")
    with pytest.raises(C.CommandRefused, match="no components"):
        C.parse_components([])
    with pytest.raises(C.CommandRefused, match="'Analog' not served"):
        C.parse_components(["6d", "Analog"])


@pytest.mark.parametrize("args, capture_hz, divisor", [
    (["allframes", "6d"], 300.0, 1), (["frequency:100", "6d"], 300.0, 3), (["Frequency:7", "6d"], 300.0, 43),
    (["frequency:1000", "6d"], 300.0, 1), (["frequencydivisor:4", "6d"], 300.0, 4),
])
def test_streamframes_divisor(args, capture_hz, divisor):
    assert C.parse_streamframes(args, capture_hz) == C.StreamRequest(("6d",), divisor)


@pytest.mark.parametrize("args, why", [
    ([], "needs a frame rate"), (["frequency:0", "6d"], "bad frame rate"), (["frequency:nan", "6d"], "bad frame rate"),
    (["frequency:-5", "6d"], "bad frame rate"), (["frequencydivisor:1.5", "6d"], "bad frame rate"),
    (["udp:1234", "6d"], "UDP"), (["everyframe", "6d"], "bad frame rate"), (["allframes"], "no components"),
])
def test_streamframes_refusals(args, why):
    with pytest.raises(C.CommandRefused, match=why):
        C.parse_streamframes(args, 300.0)


def test_streamframes_stop_is_no_request():
    assert C.parse_streamframes(["STOP"], 300.0) is None


def test_parameter_groups():
    assert C.parse_parameter_groups([]) == {"all"}
    assert C.parse_parameter_groups(["General", "6D"]) == {"general", "6d"}
    with pytest.raises(C.CommandRefused, match="'bogus'"):
        C.parse_parameter_groups(["6d", "bogus"])


def test_measurement_state_machine():
    states = (C.ST_PREVIEW, C.ST_CAPTURING, C.ST_STOPPED, C.ST_CLOSED)
    legal = {}
    for st in states:
        for cmd in C.MEASUREMENT_COMMANDS:
            try:
                legal[st, cmd] = C.measurement_transition(st, cmd)
            except C.CommandRefused:
                pass
    # the only ways through a measurement: preview -start-> capturing -stop-> stopped -close-> closed -new-> preview
    moves = {(st, cmd): t.state for (st, cmd), t in legal.items() if t.state not in (None, st)}
    assert moves == {(C.ST_PREVIEW, "start"): C.ST_CAPTURING, (C.ST_CAPTURING, "stop"): C.ST_STOPPED,
                     (C.ST_STOPPED, "close"): C.ST_CLOSED, (C.ST_PREVIEW, "close"): C.ST_CLOSED,
                     (C.ST_CAPTURING, "close"): C.ST_CLOSED, (C.ST_CLOSED, "new"): C.ST_PREVIEW}
    # frame numbers and clock restart exactly when a connection or a measurement begins
    assert {k for k, t in legal.items() if t.restart} == {(C.ST_PREVIEW, "start"), (C.ST_CLOSED, "new")}
    # asking for the state one is in is answered, not refused
    assert legal[C.ST_PREVIEW, "new"].reply == "Already connected" and legal[C.ST_PREVIEW, "new"].state is None
    assert legal[C.ST_CLOSED, "close"].state is None
    for st in (C.ST_CAPTURING, C.ST_STOPPED):
        with pytest.raises(C.CommandRefused, match="Close the measurement first"):
            C.measurement_transition(st, "new")
    with pytest.raises(C.CommandRefused, match="No measurement is running"):
        C.measurement_transition(C.ST_STOPPED, "stop")
    assert set(C.STATE_EVENT) == set(states) and len(set(C.STATE_EVENT.values())) == len(states)
