"""The bench QTM RT server against the real, unmodified qtm-rt client on loopback."""

import asyncio
import math
import threading

import numpy as np
import pytest
import qtm_rt
from qtm_rt.packet import QRTComponentType

from app.core.frames import quat_to_rotmat
from mocap_bridge.qtm_parameters import parse_parameters
from sim.bench.qtm.server import QtmServer

pytestmark = [pytest.mark.realtime, pytest.mark.timeout(60)]

BODIES = ["quad", "spare"]
MARKERS = ["load", "tip"]


def _frame_values(k):
    """Deterministic poses for frame k: body 'spare' lost on odd frames, marker 'tip' always lost."""
    th = 0.1 * k
    pos = np.array([[0.1 * k, -0.2, 1.5], [2.0, 1.0, 0.3] if k % 2 == 0 else [math.nan] * 3])
    quat = np.array([[math.cos(th / 2), 0.0, math.sin(th / 2), 0.0], [1.0, 0.0, 0.0, 0.0]])
    res = np.array([0.25 + 0.01 * k, 0.75])
    mpos = np.array([[0.1 * k, -0.2, 1.0], [math.nan] * 3])
    mres = np.array([0.5, 0.0])
    return pos, quat, res, mpos, mres


def _submit(srv, k):
    pos, quat, res, mpos, mres = _frame_values(k)
    srv.submit_frame(frame_number=k, capture_time_us=1000 + 3333 * k, body_pos_world_m=pos, body_quat_wxyz=quat,
                     body_residual_mm=res, marker_pos_world_m=mpos, marker_residual_mm=mres)


async def _feed(srv, frames, period=0.002):
    for k in frames:
        _submit(srv, k)
        await asyncio.sleep(period)


@pytest.fixture
async def server():
    srv = QtmServer(BODIES, MARKERS, port=0, capture_rate_hz=300.0)
    await srv.start()
    try:
        yield srv
    finally:
        await srv.stop()


async def _connect(srv, **kw):
    conn = await qtm_rt.connect("127.0.0.1", srv.port, timeout=2, **kw)
    assert conn is not None
    return conn


async def _stream(conn, srv, frames, components, rate="allframes"):
    got = []
    before = srv.streaming_clients
    request = asyncio.create_task(conn.stream_frames(frames=rate, components=components, on_packet=got.append))
    await _until(lambda: srv.streaming_clients > before)  # the server took the request: frames from now on
    await _feed(srv, frames)
    assert await request == b"Ok"
    await asyncio.sleep(0.05)
    await conn.stream_frames_stop()
    await _until(lambda: srv.streaming_clients == before)
    return got


async def _until(cond, timeout=5.0):
    async def poll():
        while not cond():
            await asyncio.sleep(0.001)
    await asyncio.wait_for(poll(), timeout)


async def test_version_and_parameters(server):
    conn = await _connect(server, version="1.25")
    assert (await conn.qtm_version()).startswith(b"QTM Version")
    assert await conn.byte_order() == b"Byte order is little endian"
    p = parse_parameters(await conn.get_parameters(["general", "6d", "3d"]))
    assert p.bodies_6d == tuple(BODIES) and p.labels_3d == tuple(MARKERS)
    assert p.frequency_hz == 300.0 and p.axis_upwards == "+Z"
    six_only = await conn.get_parameters(["6d"])
    assert six_only.startswith(b"<QTM_Parameters_Ver_1.25><The_6D>") and b"The_3D" not in six_only
    conn.disconnect()
    assert await qtm_rt.connect("127.0.0.1", server.port, version="1.7", timeout=2) is None  # refused version
    old = await _connect(server, version="1.18")
    assert (await old.get_parameters(["6d"])).startswith(b"<QTM_Parameters_Ver_1.18>")
    old.disconnect()


async def test_6dres_and_3dres_values_rotations_residuals_nan(server):
    conn = await _connect(server)
    got = await _stream(conn, server, range(10), ["6dres", "3dres"])
    assert [p.framenumber for p in got] == list(range(10))
    for p in got:
        k = p.framenumber
        assert p.timestamp == 1000 + 3333 * k
        pos, quat, res, mpos, mres = _frame_values(k)
        info, bodies = p.get_6d_residual()
        assert info.body_count == 2 and len(bodies) == 2
        (xyz, rot, r) = bodies[0]
        np.testing.assert_allclose([xyz.x, xyz.y, xyz.z], pos[0] * 1000.0, rtol=1e-6, atol=1e-4)
        # Column-major on the wire: element (i, j) at index 3 j + i.
        R = quat_to_rotmat(quat[0])
        np.testing.assert_allclose(np.array(rot.matrix).reshape(3, 3, order="F"), R, atol=1e-6)
        assert r.residual == pytest.approx(res[0], abs=1e-6)
        (xyz1, rot1, r1) = bodies[1]
        if k % 2:
            assert all(math.isnan(v) for v in (xyz1.x, xyz1.y, xyz1.z, *rot1.matrix, r1.residual))
        else:
            np.testing.assert_allclose([xyz1.x, xyz1.y, xyz1.z], pos[1] * 1000.0, rtol=1e-6)
            assert r1.residual == pytest.approx(0.75)
        info3, markers = p.get_3d_markers_residual()
        assert info3.marker_count == 2
        np.testing.assert_allclose([markers[0].x, markers[0].y, markers[0].z], mpos[0] * 1000.0, rtol=1e-6, atol=1e-4)
        assert markers[0].residual == pytest.approx(0.5)
        assert all(math.isnan(v) for v in markers[1])
    conn.disconnect()


async def test_plain_6d_and_3d_components(server):
    conn = await _connect(server)
    got = await _stream(conn, server, range(3), ["6d", "3d"])
    assert got and set(got[0].components) == {QRTComponentType.Component6d, QRTComponentType.Component3d}
    info, bodies = got[0].get_6d()
    assert info.body_count == 2 and len(bodies[0]) == 2  # position, rotation; no residual
    info3, markers = got[0].get_3d_markers()
    assert info3.marker_count == 2 and len(markers[0]) == 3
    conn.disconnect()


async def test_frequency_decimation_and_stop(server):
    conn = await _connect(server)
    got = await _stream(conn, server, range(30), ["6d"], rate="frequency:100")  # 300 Hz / 100 Hz = every 3rd
    assert [p.framenumber for p in got] == list(range(0, 30, 3))
    got2 = await _stream(conn, server, range(30, 40), ["6d"], rate="frequencydivisor:5")
    assert [p.framenumber for p in got2] == [30, 35]
    # After "streamframes stop" nothing more arrives.
    late = []
    conn._protocol.on_packet = late.append  # would catch any stray data packet
    await _feed(server, range(40, 45))
    await asyncio.sleep(0.05)
    assert late == []
    conn.disconnect()


async def test_multiple_clients_and_one_disconnecting(server):
    a, b = await _connect(server), await _connect(server)
    got_a, got_b = [], []
    feeder = asyncio.create_task(_feed(server, range(20)))
    await asyncio.sleep(0)
    await a.stream_frames(components=["6d"], on_packet=got_a.append)
    await b.stream_frames(components=["3dres"], on_packet=got_b.append)
    await asyncio.sleep(0.01)
    a.disconnect()
    await feeder
    await asyncio.sleep(0.05)
    assert got_b and [p.framenumber for p in got_b] == list(range(got_b[0].framenumber, 20))
    assert got_a and got_a[-1].framenumber < 19
    assert server.stats.clients_connected == 1
    b.disconnect()


async def test_errors_for_unknown_commands_components_and_rates(server):
    conn = await _connect(server)
    with pytest.raises(qtm_rt.QRTCommandException, match="not supported"):
        await asyncio.wait_for(conn._protocol.send_command("calibratethis now"), 2)
    with pytest.raises(qtm_rt.QRTCommandException, match="not served"):
        await conn.stream_frames(components=["analog"], on_packet=lambda p: None)
    with pytest.raises(qtm_rt.QRTCommandException, match="bad frame rate"):
        await conn.stream_frames(frames="frequency:0", components=["6d"], on_packet=lambda p: None)
    with pytest.raises(qtm_rt.QRTCommandException, match="UDP"):
        await conn.stream_frames(frames="udp:1234", components=["6d"], on_packet=lambda p: None)
    # The connection survives errors.
    assert parse_parameters(await conn.get_parameters(["6d"])).bodies_6d == tuple(BODIES)
    conn.disconnect()


async def test_idle_server_answers_stream_with_no_more_data_and_current_frame(server):
    conn = await _connect(server)
    got = []
    # No frame submitted yet: QTM answers NoMoreData, which resolves qtm-rt's stream request.
    assert await conn.stream_frames(components=["6d"], on_packet=got.append) == b"Ok"
    await conn.stream_frames_stop()
    await asyncio.sleep(0.05)  # let "streamframes stop" land before the frame (else it is streamed)
    _submit(server, 4)
    pkt = await conn.get_current_frame(["6dres"])
    assert pkt.framenumber == 4 and pkt.get_6d_residual()[0].body_count == 2
    conn.disconnect()


async def test_bad_submissions_are_refused(server):
    with pytest.raises(ValueError, match="body_pos_world_m"):
        server.submit_frame(frame_number=1, capture_time_us=0, body_pos_world_m=[[0, 0, 0]],
                            body_quat_wxyz=[[1, 0, 0, 0]] * 2, marker_pos_world_m=[[0, 0, 0]] * 2)
    with pytest.raises(ValueError, match="frame_number"):
        server.submit_frame(frame_number=-1, capture_time_us=0, body_pos_world_m=[[0, 0, 0]] * 2,
                            body_quat_wxyz=[[1, 0, 0, 0]] * 2, marker_pos_world_m=[[0, 0, 0]] * 2)
    with pytest.raises(ValueError, match="bodies"):
        QtmServer(["a", "a"])
    with pytest.raises(ValueError, match="port"):
        QtmServer(["a"], port=70000)


def test_thread_mode_lifecycle_start_stop_and_a_failed_start():
    """start_in_thread runs the server on its own select() loop in a named thread; stop_thread
    stops it and joins; a start that cannot listen raises its error and leaves no thread."""
    srv = QtmServer(["quad"], port=0).start_in_thread()
    try:
        th, loop = srv.thread, srv.thread_loop
        assert th.is_alive() and th.name == "qtm-server" and loop.is_running() and srv.running
        with pytest.raises(RuntimeError, match="already running"):
            srv.start_in_thread()
        taken = QtmServer(["quad"], port=srv.port)
        with pytest.raises(OSError, match="cannot listen"):
            taken.start_in_thread()
        assert taken.thread is None and taken.thread_loop is None and not taken.running
        assert threading.active_count() >= 2 and "qtm-server" in [t.name for t in threading.enumerate()]
    finally:
        srv.stop_thread()
    assert not th.is_alive() and srv.thread is None and srv.thread_loop is None and not srv.running
    srv.stop_thread()  # idempotent
    assert [t for t in threading.enumerate() if t.name == "qtm-server"] == []


def test_thread_mode_submit_from_another_thread():
    """A non-asyncio simulator runs the server in its own thread and submits from its loop."""
    with QtmServer(["quad"], port=0) as srv:
        got = []

        async def client():
            conn = await _connect(srv)
            stop = threading.Event()

            def sim_thread():
                k = 0
                while not stop.is_set():
                    srv.submit_frame(frame_number=k, capture_time_us=k, body_pos_world_m=[[0, 0, 1]],
                                     body_quat_wxyz=[[1, 0, 0, 0]])
                    k += 1
                    stop.wait(0.002)

            th = threading.Thread(target=sim_thread)
            th.start()
            try:
                await conn.stream_frames(components=["6d"], on_packet=got.append)
                await asyncio.sleep(0.1)
            finally:
                stop.set()
                th.join()
                conn.disconnect()

        asyncio.run(client())
        nums = [p.framenumber for p in got]
        assert len(nums) > 5 and nums == list(range(nums[0], nums[0] + len(nums)))
    assert not srv.running


# ---------------------------------------------------------------------------- QTM parity
def _rot_xyz(a1, a2, a3):
    """Rx(a1) Ry(a2) Rz(a3), angles in degrees (QTM's default Euler definition)."""
    a1, a2, a3 = np.radians([a1, a2, a3])
    c1, s1, c2, s2, c3, s3 = np.cos(a1), np.sin(a1), np.cos(a2), np.sin(a2), np.cos(a3), np.sin(a3)
    rx = np.array([[1, 0, 0], [0, c1, -s1], [0, s1, c1]])
    ry = np.array([[c2, 0, s2], [0, 1, 0], [-s2, 0, c2]])
    rz = np.array([[c3, -s3, 0], [s3, c3, 0], [0, 0, 1]])
    return rx @ ry @ rz


async def test_6deuler_6deulerres_and_3dnolabels_components(server):
    """6DEuler angles recompose to the 6D rotation matrix of the same frame (1e-4 rad); lost
    bodies are NaN; 3DNoLabels lists only the markers seen, each with its id."""
    conn = await _connect(server)
    got = await _stream(conn, server, range(8), ["6d", "6deuler", "6deulerres", "3dnolabels", "3dnolabelsres"])
    assert [p.framenumber for p in got] == list(range(8))
    for p in got:
        k = p.framenumber
        pos, quat, res, mpos, mres = _frame_values(k)
        _, bodies6 = p.get_6d()
        info, eul = p.get_6d_euler()
        _, eulr = p.get_6d_euler_residual()
        assert info.body_count == 2
        (xyz, ang), (_, ang_r, r) = eul[0], eulr[0]
        np.testing.assert_allclose([xyz.x, xyz.y, xyz.z], pos[0] * 1000.0, rtol=1e-6, atol=1e-4)
        R6 = np.array(bodies6[0][1].matrix).reshape(3, 3, order="F")
        np.testing.assert_allclose(_rot_xyz(ang.a1, ang.a2, ang.a3), R6, atol=1e-4)
        assert -90.0 <= ang.a2 <= 90.0
        assert (ang_r.a1, ang_r.a2, ang_r.a3) == (ang.a1, ang.a2, ang.a3) and r.residual == pytest.approx(res[0], abs=1e-6)
        if k % 2:
            assert all(math.isnan(v) for v in (*eul[1][0], *eul[1][1], eulr[1][2].residual))
        info3, nolabel = p.get_3d_markers_no_label()
        assert info3.marker_count == 1 and len(nolabel) == 1  # 'tip' is never seen
        m = nolabel[0]
        assert m.id == 1
        np.testing.assert_allclose([m.x, m.y, m.z], mpos[0] * 1000.0, rtol=1e-6, atol=1e-4)
        _, nolabel_r = p.get_3d_markers_no_label_residual()
        assert nolabel_r[0].id == 1 and nolabel_r[0].residual == pytest.approx(0.5)
    conn.disconnect()


async def test_6d_parameters_have_marker_points_and_the_euler_definition():
    import xml.etree.ElementTree as ET

    pts = {"quad": [(100.0, 0.0, 10.0), (0.0, 120.0, 10.0), (-100.0, 0.0, 10.0), (0.0, -80.0, 30.0)]}
    async with QtmServer(BODIES, MARKERS, port=0, body_points_mm=pts) as srv:
        conn = await _connect(srv)
        root = ET.fromstring(await conn.get_parameters(["6d"]))
        six = root.find("The_6D")
        bodies = six.findall("Body")
        assert [b.findtext("Name") for b in bodies] == BODIES and six.findtext("Bodies") == "2"
        quad = [(float(p.get("X")), float(p.get("Y")), float(p.get("Z"))) for p in bodies[0].find("Points")]
        assert quad == pts["quad"]
        assert [p.get("Name") for p in bodies[0].find("Points")] == [f"quad - {i}" for i in range(1, 5)]
        assert len(bodies[1].find("Points")) >= 3  # the default layout
        assert bodies[0].find("Data_orientation").get("R11") == "1.000000"
        e = six.find("Euler")
        assert (e.findtext("First"), e.findtext("Second"), e.findtext("Third")) == ("X", "Y", "Z")
        conn.disconnect()
    with pytest.raises(ValueError, match="body_points_mm"):
        QtmServer(["quad"], body_points_mm={"quad": [(0, 0, 0)]})
    with pytest.raises(ValueError, match="body_points_mm"):
        QtmServer(["quad"], body_points_mm={"nobody": [(0, 0, 0)] * 3})


async def test_take_control_checks_the_password_and_one_master():
    async with QtmServer(BODIES, MARKERS, port=0, password="gandalf") as srv:
        a, b = await _connect(srv), await _connect(srv)
        with pytest.raises(qtm_rt.QRTCommandException, match="password"):
            await a.take_control("frodo")
        with pytest.raises(qtm_rt.QRTCommandException, match="password"):
            await a.take_control("")
        with pytest.raises(qtm_rt.QRTCommandException, match="master"):
            await a.start()  # control is needed
        assert await a.take_control("gandalf") == b"You are now master"
        with pytest.raises(qtm_rt.QRTCommandException, match="already master"):
            await b.take_control("gandalf")
        await a.release_control()
        assert await b.take_control("gandalf") == b"You are now master"
        a.disconnect()
        b.disconnect()
    async with QtmServer(BODIES, port=0) as srv:  # no password configured: any is accepted
        c = await _connect(srv)
        assert await c.take_control("anything") == b"You are now master"
        c.disconnect()


async def test_qtm_rt_measurement_pattern_new_start_stop_close_with_restarting_frames(server):
    """The qtm-rt example pattern: take control, get state, new if not connected; start
    restarts the frame numbers (1) and the capture clock (0 us) as QTM does; stop ends the
    stream; close, then new, opens a fresh live preview numbered from 1 again."""
    events = []
    conn = await qtm_rt.connect("127.0.0.1", server.port, timeout=2, on_event=events.append)
    assert conn is not None
    feeder = asyncio.create_task(_feed(server, range(100, 100000), period=0.003))
    try:
        await asyncio.sleep(0.05)
        assert await conn.take_control("") == b"You are now master"
        assert await conn.get_state() == qtm_rt.QRTEvent.EventConnected  # live preview, not capturing
        assert await conn.new() == b"Already connected"
        got = []
        await conn.stream_frames(components=["6d"], on_packet=got.append)
        await _until(lambda: len(got) >= 3)
        assert got[0].framenumber >= 100  # the preview keeps the running numbers
        n0 = len(got)
        assert await conn.start() == b"Starting measurement"
        await conn.await_event(qtm_rt.QRTEvent.EventCaptureStarted, timeout=2)
        assert await conn.get_state() == qtm_rt.QRTEvent.EventCaptureStarted
        await _until(lambda: any(p.framenumber == 3 for p in got[n0:]))
        meas = [p for p in got[n0:] if p.framenumber < 50]
        first = next(i for i, p in enumerate(meas) if p.framenumber == 1)
        run = meas[first:]
        assert [p.framenumber for p in run] == list(range(1, len(run) + 1))
        assert run[0].timestamp == 0
        np.testing.assert_array_equal(np.diff([p.timestamp for p in run]), 3333)  # the capture clock
        assert await conn.stop() == b"Stopping measurement"
        await conn.await_event(qtm_rt.QRTEvent.EventCaptureStopped, timeout=2)
        await asyncio.sleep(0.05)
        n_stopped = len(got)
        await asyncio.sleep(0.1)
        assert len(got) == n_stopped  # nothing streams after stop
        assert await conn.close() == b"Closing file"
        await conn.await_event(qtm_rt.QRTEvent.EventConnectionClosed, timeout=2)
        assert await conn.get_state() == qtm_rt.QRTEvent.EventConnectionClosed
        assert await conn.close() == b"No connection to close"
        assert await conn.new() == b"Creating new connection"
        await conn.await_event(qtm_rt.QRTEvent.EventConnected, timeout=2)
        await _until(lambda: len(got) > n_stopped + 2)
        assert got[n_stopped].framenumber == 1 and got[n_stopped].timestamp == 0
        assert qtm_rt.QRTEvent.EventCaptureStarted in events  # every change is also pushed
        with pytest.raises(qtm_rt.QRTCommandException):
            await conn.stop()  # no measurement running
    finally:
        feeder.cancel()
        conn.disconnect()
