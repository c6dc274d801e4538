"""The bench's rogue mocap publisher (:mod:`sim.bench.rogue_mocap`) against a stand-in bridge
on real zenoh: each way it publishes (the vehicle 1 m off; 1 s of recorded frames replayed
with fresh stamps, with its own id, the bridge's copied, or none) reaches the app's intake as
a second source, named, while the bridge's frames go on being taken."""

from __future__ import annotations

import itertools
import socket
import threading
import time

import pytest
from helpers import wait_until

from slung_wire.mocap_types import BodySample, MocapFrame
from app.plumbing.net import free_local_port
from app.runtime.mocap_in import MocapIn, MocapInConfig
from slung_wire import codec
from mocap_bridge.publisher import declare_frame_publisher, have_source_info
from mocap_bridge.zenoh_config import ZenohSettings, open_session
from sim.bench.rogue_mocap import RogueMocap, main as rogue_main, restamped, shifted

pytestmark = [pytest.mark.realtime, pytest.mark.timeout(90), pytest.mark.extended]  # the campaign's second_mocap_source_*
_prefixes = itertools.count()


class _Bridge:
    """A stand-in for the bridge: a listening zenoh session publishing 200 Hz frames through
    the project's frame publisher, frame numbers and capture times in step."""

    def __init__(self, prefix: str):
        self.endpoint = f"tcp/127.0.0.1:{free_local_port(socket.SOCK_STREAM)}"
        self.session = open_session(ZenohSettings(listen=(self.endpoint,)))
        self.pub = declare_frame_publisher(self.session, prefix)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        k = 0
        t0 = time.monotonic_ns()
        while not self._stop.is_set():
            k += 1
            cap_us = (t0 // 1000) + k * 5000
            f = MocapFrame(k, cap_us, time.time_ns(), (
                BodySample("vehicle", (0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0), 0.1, True),
                BodySample("load", (0.0, 0.0, 0.5), residual_mm=0.2, tracked=True)))
            self.pub.put(codec.encode_frame(f))
            delay = (t0 + k * 5_000_000 - time.monotonic_ns()) * 1e-9
            if delay > 0:
                self._stop.wait(delay)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.pub.undeclare()
        self.session.close()


@pytest.fixture
def bench_zenoh():
    """A stand-in bridge and the app's intake connected to it (as ``slung fly --connect``)."""
    prefix = f"rogue{next(_prefixes)}"
    br = _Bridge(prefix)
    app_s = open_session(ZenohSettings(connect=(br.endpoint,)))
    mi = MocapIn(app_s, MocapInConfig(prefix=prefix))
    try:
        assert wait_until(lambda: mi.stats().accepted >= 100, 10.0) and mi.conflict is None
        yield br, mi, prefix
    finally:
        mi.close()
        app_s.close()
        br.close()


def test_frame_helpers():
    f = MocapFrame(7, 1000, 0, (BodySample("vehicle", (1.0, 2.0, 3.0), (1.0, 0.0, 0.0, 0.0), 0.1, True),
                                 BodySample("load")))
    g = shifted(f, (1.0, 0.0, -0.5), 3)
    assert g.frame_number == 10 and g.capture_time_us == 1000 and g.body("vehicle").pos_world_m == (2.0, 2.0, 2.5)
    assert g.body("load") == f.body("load") and g.bridge_rx_time_ns > 0
    h = restamped(f, 99_000)
    assert (h.frame_number, h.capture_time_us, h.bodies) == (7, 99_000, f.bodies)
    with pytest.raises(ValueError):
        RogueMocap("tcp/127.0.0.1:1", mode="nope")
    with pytest.raises(ValueError):
        RogueMocap("tcp/127.0.0.1:1", identity="nope")
    with pytest.raises(ValueError):
        RogueMocap("tcp/127.0.0.1:1", mode="replay", capture_s=0.0)
    assert rogue_main(["--connect", "not an endpoint"]) == 2


def test_rogue_with_the_vehicle_1m_off_is_named_as_a_second_source(bench_zenoh):
    br, mi, prefix = bench_zenoh
    rogue = RogueMocap(br.endpoint, prefix, "offset", offset_m=(1.0, 0.0, 0.0), duration_s=3.0, echo=lambda _: None)
    try:
        rogue.start()
        assert wait_until(lambda: mi.conflict is not None, 10.0, 0.01), (rogue.figures(), mi.stats())
        c = mi.conflict
        assert c.startswith(f"two mocap sources on {prefix}: ")
        assert f"publisher {br.pub.source_id} (taken" in c and f"publisher {rogue.source_id} (refused" in c
        assert "vehicles 1.000 m apart" in c and "vehicle at (1.000, 0.000, 1.000) m" in c
        # the bridge's frames are still taken, the rogue's never
        n = mi.stats().accepted
        assert wait_until(lambda: mi.stats().accepted > n + 50, 10.0, 0.01)
        assert all(r.frame.body("vehicle").pos_world_m[0] == 0.0 for r in mi.drain().frames)
        assert mi.stats().other_source > 0
    finally:
        rogue.stop()
    assert rogue.published > 0 and rogue.error is None, rogue.figures()


@pytest.mark.parametrize("identity, words", [
    ("copy", "sent sequence number"),                                  # the bridge's id, its old sequence
    ("own", "(refused"),                                               # a replay tool's own id
    ("none", "an unidentified publisher (no zenoh source info) (refused"),
])
def test_rogue_replaying_1s_with_fresh_stamps_is_named_as_a_second_source(bench_zenoh, identity, words):
    if identity == "copy" and not have_source_info():
        pytest.skip("this zenoh has no source info")
    br, mi, prefix = bench_zenoh
    rogue = RogueMocap(br.endpoint, prefix, "replay", capture_s=1.0, identity=identity, echo=lambda _: None)
    try:
        rogue.start()
        assert rogue.wait(15.0), rogue.figures()      # recorded 1 s, replayed it once
        assert rogue.error is None and rogue.published >= 100, rogue.figures()
        assert wait_until(lambda: mi.conflict is not None, 2.0, 0.01), (rogue.figures(), mi.stats())
        c = mi.conflict
        assert c.startswith(f"two mocap sources on {prefix}: ") and words in c, c
        assert br.pub.source_id in c
        s = mi.stats()
        # the replayed frames were fresh: not one was dropped as stale or a clock jump, none taken
        assert s.offset_jumps == 0 and s.other_source + s.sequence_back >= 100, s
    finally:
        rogue.stop()
