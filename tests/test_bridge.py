"""The bridge end to end on loopback: bench QTM server -> real qtm-rt -> bridge -> real zenoh -> subscriber."""

import asyncio
import itertools
import math
import re
import struct

import numpy as np
import pytest

from app.plumbing.net import free_local_port
import zenoh

from app.core.frames import quat_angle_between
from slung_wire import codec, keys
from mocap_bridge.bridge import Bridge
from mocap_bridge.config import BodySpec, BridgeConfig, BridgeConfigError
from mocap_bridge.stats import format_status
from mocap_bridge.subscriber import MocapSubscriber
from sim.bench.qtm.server import QtmServer

pytestmark = [pytest.mark.realtime, pytest.mark.timeout(60)]

_prefixes = itertools.count()


def _cfg(port, bodies=(("vehicle", "quad"), ("load", "ball")), **kw):
    base = dict(qtm_host="127.0.0.1", qtm_port=port, bodies=tuple(BodySpec(r, n) for r, n in bodies),
                prefix=f"test{next(_prefixes)}", backoff_initial_s=0.05, backoff_max_s=0.2,
                status_period_s=0.2, connect_timeout_s=2.0, stall_timeout_s=2.0)
    base.update(kw)
    return BridgeConfig(**base)


def expected(k):
    """Frame k: vehicle moves with k, load (a 3D marker) hangs 0.5 m below; some frames lost."""
    th = 0.01 * k
    veh = (0.001 * k, -0.5 + 0.002 * k, 1.5)
    quat = (math.cos(th / 2), 0.0, 0.0, math.sin(th / 2))
    load = (veh[0], veh[1], 1.0)
    return veh, quat, load, k % 7 != 3, k % 11 != 5


def submit(srv, k):
    veh, quat, load, veh_ok, load_ok = expected(k)
    nan3 = [math.nan] * 3
    srv.submit_frame(frame_number=k, capture_time_us=10_000 + 3333 * k,
                     body_pos_world_m=[veh if veh_ok else nan3, [3.0, 3.0, 0.0]],
                     body_quat_wxyz=[quat, [1.0, 0.0, 0.0, 0.0]], body_residual_mm=[0.3, 0.1],
                     marker_pos_world_m=[load if load_ok else nan3], marker_residual_mm=[0.2])


class Rig:
    """Server + in-process bridge task + subscriber, for one test."""

    def __init__(self, zenoh_pair, server=True, **cfg_kw):
        self.pub_session, self.sub_session = zenoh_pair
        self.port = free_local_port()
        self.srv = QtmServer(["quad", "other"], ["ball"], port=self.port) if server else None
        self.cfg = _cfg(self.port, **cfg_kw)
        self.frames = []
        self.statuses = []
        self.stop = asyncio.Event()

    async def __aenter__(self):
        if self.srv is not None:
            await self.srv.start()
        self.sub = MocapSubscriber(self.sub_session, keys.frame_key(self.cfg.prefix), ring_capacity=4096,
                                   on_frame=lambda f, t: self.frames.append(f), loop=asyncio.get_running_loop())
        self.bridge = Bridge(self.cfg, self.pub_session, status_stream=None, on_status=self.statuses.append)
        self.task = asyncio.create_task(self.bridge.run(self.stop))
        return self

    async def __aexit__(self, *exc):
        self.stop.set()
        await asyncio.wait_for(asyncio.gather(self.task, return_exceptions=True), 5)
        self.bridge.close()
        self.sub.close()
        if self.srv is not None:
            await self.srv.stop()

    async def prime(self, start=1_000_000):
        """Stream uncounted frames until one comes out of zenoh (bridge up, sessions linked)."""
        k = start
        async def go():
            nonlocal k
            while self.sub.latest is None or self.sub.latest.frame_number < start:
                submit(self.srv, k)
                k += 1
                await asyncio.sleep(0.005)
        await asyncio.wait_for(go(), 15)
        await asyncio.sleep(0.05)
        self.frames.clear()

    async def feed(self, numbers, period=0.001):
        for k in numbers:
            submit(self.srv, k)
            await asyncio.sleep(period)

    async def wait_for(self, cond, timeout=10.0):
        async def poll():
            while not cond():
                await asyncio.sleep(0.005)
        await asyncio.wait_for(poll(), timeout)


async def test_values_atomicity_order_and_tracking(zenoh_pair):
    async with Rig(zenoh_pair) as rig:
        await rig.prime()
        n = 300
        await rig.feed(range(n))
        await rig.wait_for(lambda: rig.frames and rig.frames[-1].frame_number == n - 1)
        got = [f for f in rig.frames if f.frame_number < n]
        # Loopback, no congestion: every frame arrives, in order, each exactly once.
        assert [f.frame_number for f in got] == list(range(n))
        assert rig.sub.stats.malformed == 0 and rig.sub.stats.wrong_encoding == 0
        for f in got:
            k = f.frame_number
            veh, quat, load, veh_ok, load_ok = expected(k)
            assert f.capture_time_us == 10_000 + 3333 * k
            assert f.bridge_rx_time_ns > 0
            # Atomic: both roles, from the same QTM frame (values of the same k).
            assert [b.role for b in f.bodies] == ["vehicle", "load"]
            v, ld = f.body("vehicle"), f.body("load")
            assert v.tracked == veh_ok and ld.tracked == load_ok
            if veh_ok:
                # float32 millimetres on the QTM wire: 1e-6 m is far above its rounding.
                np.testing.assert_allclose(v.pos_world_m, veh, atol=1e-6, rtol=0)
                assert quat_angle_between(v.quat_wxyz, quat) < 1e-6
                assert v.residual_mm == pytest.approx(0.3, abs=1e-6)
            else:  # published as not tracked, never dropped
                assert all(math.isnan(c) for c in (*v.pos_world_m, *v.quat_wxyz, v.residual_mm))
            if load_ok:
                np.testing.assert_allclose(ld.pos_world_m, load, atol=1e-6, rtol=0)
                assert all(math.isnan(c) for c in ld.quat_wxyz)  # a marker has no orientation
                assert ld.residual_mm == pytest.approx(0.2, abs=1e-6)
            else:
                assert all(math.isnan(c) for c in ld.pos_world_m)
        assert rig.bridge.stats.drops == 0 and rig.bridge.stats.malformed == 0
        # The asyncio hand-off delivers the newest frame.
        latest = await rig.sub.next_frame(timeout=2)
        assert latest.frame_number == n - 1
        await rig.wait_for(lambda: any(s["frames"] > 0 for s in rig.statuses))
        line = format_status(rig.statuses[-1])
        assert "rate=" in line and "drops=0" in line and "vehicle=" in line and "load=" in line
        assert re.search(r"bridge latency p50/max=\d+\.\d\d/\d+\.\d\d ms", line), line
        # 1 frame in 7 has the vehicle lost, 1 in 11 the load: the per-body tracking says so
        assert rig.bridge.stats.tracked_counts["vehicle"] < rig.bridge.stats.seen_counts["vehicle"]


async def test_frame_gaps_are_counted_as_drops(zenoh_pair):
    async with Rig(zenoh_pair) as rig:
        await rig.prime()
        d0 = rig.bridge.stats.drops
        numbers = [*range(0, 50), *range(55, 100), *range(101, 120)]  # 5 + 1 frames missing
        await rig.feed(numbers)
        await rig.wait_for(lambda: rig.frames and rig.frames[-1].frame_number == 119)
        assert rig.bridge.stats.drops - d0 == 6
        assert [f.frame_number for f in rig.frames] == numbers
        assert rig.sub.stats.gaps >= 6
        # a pause in the stream (no frame lost) shows as the arrival gap of its status period
        n0 = len(rig.statuses)
        await rig.feed(range(120, 130))
        await asyncio.sleep(0.5)
        await rig.feed(range(130, 140))
        await rig.wait_for(lambda: rig.frames[-1].frame_number == 139)
        await rig.wait_for(lambda: len(rig.statuses) > n0 + 3)
        gaps = [st["rx_gap_max_ms"] for st in rig.statuses[n0:] if not math.isnan(st["rx_gap_max_ms"])]
        assert max(gaps) > 400.0 and rig.bridge.stats.drops - d0 == 6
        assert "max gap=" in format_status(rig.statuses[-1])


async def test_decimated_stream_counts_drops_in_decimated_steps(zenoh_pair):
    async with Rig(zenoh_pair, rate_hz=100.0) as rig:  # the server captures at 300 Hz
        await rig.prime(start=3_000_000)
        d0 = rig.bridge.stats.drops
        await rig.feed([*range(0, 60), *range(66, 90)])  # frames 60, 63 never captured
        await rig.wait_for(lambda: rig.frames and rig.frames[-1].frame_number == 87)
        assert [f.frame_number for f in rig.frames] == [*range(0, 60, 3), *range(66, 90, 3)]
        assert rig.bridge.stats.drops - d0 == 2


def _bad_6dres_packet(frame_number, n_bodies_claimed, n_bodies_sent):
    body = struct.pack("<3f9ff", 1.0, 2.0, 3.0, 1, 0, 0, 0, 1, 0, 0, 0, 1, 0.1) * n_bodies_sent
    comp_body = struct.pack("<Ihh", n_bodies_claimed, 0, 0) + body
    comp = struct.pack("<II", 8 + len(comp_body), 11) + comp_body
    data = struct.pack("<qII", 0, frame_number, 1) + comp
    return struct.pack("<II", 8 + len(data), 3) + data


async def test_malformed_qtm_packets_are_counted_and_stream_goes_on(zenoh_pair):
    async with Rig(zenoh_pair) as rig:
        await rig.prime()
        m0, r0 = rig.bridge.stats.malformed, rig.bridge.stats.reconnects
        rig.srv.inject_raw(_bad_6dres_packet(5, 1, 1))   # one body where QTM's parameters list two; no 3DRes
        rig.srv.inject_raw(_bad_6dres_packet(6, 2, 1))   # claims two bodies, carries one (truncated)
        await rig.feed(range(10, 20))
        await rig.wait_for(lambda: rig.frames and rig.frames[-1].frame_number == 19)
        assert rig.bridge.stats.malformed - m0 == 2
        assert rig.bridge.stats.reconnects == r0  # no crash, no reconnect
        assert [f.frame_number for f in rig.frames] == list(range(10, 20))
        assert "malformed" in rig.bridge.stats.last_error


async def test_malformed_and_foreign_zenoh_payloads_are_counted_by_the_subscriber(zenoh_pair):
    pub_s, sub_s = zenoh_pair
    key = keys.frame_key(f"foreign{next(_prefixes)}")
    sub = MocapSubscriber(sub_s, key, ring_capacity=16)
    try:
        good = codec.encode_frame(codec.decode_frame(codec.encode_frame(
            codec.MocapFrame(1, 0, 0, (codec.BodySample("vehicle", (0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0), 0.0, True),)))))
        p = pub_s.declare_publisher(key, encoding=zenoh.Encoding(codec.ENCODING))
        await asyncio.sleep(0.3)  # subscription propagates to the publishing session
        p.put(b"SLMF garbage")
        p.put(good[:-3])
        pub_s.put(key, good, encoding=zenoh.Encoding("application/json"))
        p.put(good)
        deadline = asyncio.get_running_loop().time() + 5
        while sub.stats.received < 4 and asyncio.get_running_loop().time() < deadline:
            await asyncio.sleep(0.01)
        assert sub.stats.received == 4
        assert sub.stats.malformed == 2 and sub.stats.wrong_encoding == 1 and sub.stats.decoded == 1
        assert sub.latest is not None and sub.latest.frame_number == 1
        p.undeclare()
    finally:
        sub.close()


async def test_body_missing_from_qtm_is_a_clear_error_at_start(zenoh_pair):
    port = free_local_port()
    srv = QtmServer(["quad"], ["ball"], port=port)
    await srv.start()
    try:
        bridge = Bridge(_cfg(port, bodies=(("vehicle", "quadx"), ("load", "ball"))), zenoh_pair[0], status_stream=None)
        with pytest.raises(BridgeConfigError, match=r"vehicle=quadx.*\['quad'\].*\['ball'\]"):
            await asyncio.wait_for(bridge.run(), 10)
        bridge.close()
    finally:
        await srv.stop()


async def test_a_load_body_missing_from_qtm_is_published_untracked(zenoh_pair):
    """A bare vehicle flies without a load: the configured load body QTM does not serve is in
    every frame, untracked (the flight app decides whether it needs it)."""
    async with Rig(zenoh_pair, bodies=(("vehicle", "quad"), ("load", "bucket"))) as rig:
        await rig.prime()
        await rig.feed(range(0, 20))
        await rig.wait_for(lambda: rig.frames and rig.frames[-1].frame_number == 19)
        for f in rig.frames:
            assert [b.role for b in f.bodies] == ["vehicle", "load"]
            veh, _, _, veh_ok, _ = expected(f.frame_number)
            assert f.body("vehicle").tracked == veh_ok and not f.body("load").tracked
            if veh_ok:
                assert f.body("vehicle").pos_world_m == pytest.approx(veh, abs=1e-6)
            assert all(math.isnan(x) for x in f.body("load").pos_world_m)
        assert sum(f.body("vehicle").tracked for f in rig.frames) >= 10


async def test_qtm_restart_mid_stream_reconnects_with_backoff(zenoh_pair):
    async with Rig(zenoh_pair) as rig:
        await rig.prime()
        await rig.feed(range(0, 50))
        await rig.wait_for(lambda: rig.frames and rig.frames[-1].frame_number == 49)
        await rig.srv.stop()  # QTM goes away
        await rig.wait_for(lambda: rig.bridge.stats.state in ("backoff", "connecting"))
        await asyncio.sleep(0.3)  # a few failed attempts while it is down
        assert rig.bridge.stats.state in ("backoff", "connecting")
        assert any(s["state"] == "backoff" and ("lost" in s["detail"] or "not reachable" in s["detail"])
                   for s in rig.statuses)
        rig.srv = QtmServer(["quad", "other"], ["ball"], port=rig.port)  # QTM back, same port
        await rig.srv.start()
        await rig.wait_for(lambda: rig.bridge.stats.state == "streaming", timeout=10)
        assert rig.bridge.stats.reconnects == 1
        assert "reconnected" in rig.bridge.stats.detail
        assert rig.bridge.stats.last_error == ""  # streaming again: the outage's error is cleared
        rig.frames.clear()
        await rig.feed(range(0, 30))  # a restarted QTM counts from 0 again
        await rig.wait_for(lambda: rig.frames and rig.frames[-1].frame_number == 29)
        assert [f.frame_number for f in rig.frames] == list(range(0, 30))


async def test_unreachable_qtm_at_start_retries_until_it_appears(zenoh_pair):
    async with Rig(zenoh_pair, server=False) as rig:
        await rig.wait_for(lambda: any(s["state"] == "backoff" for s in rig.statuses))
        assert "not reachable" in rig.bridge.stats.last_error
        # What the operator reads while QTM is away: why, when the next try is, no "nan" figures.
        line = format_status(next(s for s in rig.statuses if s["state"] == "backoff"))
        assert f"QTM not reachable at 127.0.0.1:{rig.port}" in line and "retry in" in line
        assert "nan" not in line and "bridge latency p50/max=--" in line and "vehicle=--" in line
        rig.srv = QtmServer(["quad", "other"], ["ball"], port=rig.port)
        await rig.srv.start()
        await rig.prime()
        assert rig.bridge.stats.connects == 1 and rig.bridge.stats.reconnects == 0


async def test_silent_qtm_connection_is_dropped_and_reopened(zenoh_pair):
    async with Rig(zenoh_pair, stall_timeout_s=0.4) as rig:
        await rig.prime()
        await rig.wait_for(lambda: rig.bridge.stats.reconnects >= 1, timeout=10)  # no frames: stall
        assert any(s["state"] == "stalled" for s in rig.statuses) or "no frames" in rig.bridge.stats.last_error


def test_bridge_config_validation():
    with pytest.raises(ValueError, match="bodies"):
        BridgeConfig(qtm_host="h", bodies=())
    with pytest.raises(ValueError, match="duplicate roles"):
        BridgeConfig(qtm_host="h", bodies=(BodySpec("a", "x"), BodySpec("a", "y")))
    with pytest.raises(ValueError, match="rate_hz"):
        BridgeConfig(qtm_host="h", bodies=(BodySpec("a", "x"),), rate_hz=0.0)
    with pytest.raises(ValueError, match="prefix"):
        BridgeConfig(qtm_host="h", bodies=(BodySpec("a", "x"),), prefix="a/*")
    with pytest.raises(ValueError, match="role"):
        BodySpec("a" * 16, "x")


async def test_status_is_published_on_zenoh_as_json(zenoh_pair):
    import json

    async with Rig(zenoh_pair) as rig:
        status_sub = rig.sub_session.declare_subscriber(keys.status_key(rig.cfg.prefix), zenoh.handlers.RingChannel(8))
        try:
            await rig.prime()
            await rig.feed(range(100))
            await asyncio.sleep(0.5)  # > 2 status periods
            samples = []
            while (s := status_sub.try_recv()) is not None:
                samples.append(s)
            assert samples and str(samples[-1].encoding) == "application/json"
            st = json.loads(samples[-1].payload.to_bytes())
            assert st["state"] == "streaming" and st["frames"] >= 100 and st["drops"] == 0
            assert set(st["tracked_fraction"]) == {"vehicle", "load"}
            # frames travel with the real-time QoS and the declared, versioned encoding
            frame_sub = rig.sub_session.declare_subscriber(keys.frame_key(rig.cfg.prefix), zenoh.handlers.RingChannel(64))
            try:
                await asyncio.sleep(0.1)
                await rig.feed(range(100, 120))
                await asyncio.sleep(0.2)
                got = []
                while (s := frame_sub.try_recv()) is not None:
                    got.append(s)
                assert got
                for s in got:
                    assert str(s.encoding) == codec.ENCODING
                    assert s.congestion_control == zenoh.CongestionControl.DROP
                    assert s.priority == zenoh.Priority.REAL_TIME and s.express
            finally:
                frame_sub.undeclare()
        finally:
            status_sub.undeclare()
