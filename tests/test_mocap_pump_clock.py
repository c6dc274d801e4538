"""The bench's QTM capture clock stays a real-time clock when the physics loses time.

On an injected clock: physics ticks of 4 ms feed the pump (frames every 5 ms, 6.5 ms latency),
then the physics stalls 200 ms for good (the machine swamped: simulated time loses it). A real
QTM goes on counting frames in real time, so the frames after the stall must come with frame
numbers and capture times advanced by the lost whole periods (a gap the app counts as lost
frames) and keep the latency ``sent - capture`` they had before; with the capture clock on
simulated time they would read 200 ms older and the app would drop them as stale.
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np
import pytest

from sim.bench.mocap_pump import MocapPump
from sim.physics.mocap_model import MocapModel
from sim.physics.params import MocapParams, SimParams
from sim.physics.simulator import InitialCondition, Simulator


def _run(stall_s: float):
    clock_s = [0.0]
    sent = []
    tick_s, lat, T = 0.004, 0.0065, 0.005
    mp = MocapParams(rate_hz=1.0 / T, latency_s=lat, latency_jitter_s=0.0)
    p = dc.replace(SimParams.default(), mocap=mp)
    sim = Simulator(p, InitialCondition.hovering(p))
    now = lambda: clock_s[0]

    def wait(timeout_s):
        clock_s[0] += timeout_s
        return False

    pump = MocapPump(MocapModel(mp), lambda f: sent.append((now(), f)), horizon_s=tick_s, resync_s=3 * tick_s,
                     clock=now, wait=wait)
    pump.feed(sim.state)
    for k in range(1, 201):  # 0.8 s simulated; the stall before tick 100 is never made up
        sim.step(4)
        clock_s[0] = k * tick_s + (stall_s if k >= 100 else 0.0)
        pump.feed(sim.state)
        pump._q.put(None)
        pump._run()
    return pump, sent, T, lat


def test_a_lost_stretch_of_simulated_time_is_a_gap_of_frames_not_older_frames():
    pump, sent, T, lat = _run(0.2)
    n = np.array([f.frame_number for _, f in sent])
    c = np.array([f.capture_time_us for _, f in sent]) * 1e-6
    r = np.array([t for t, _ in sent])
    assert np.all(np.diff(n) >= 1)                                     # numbers only increase
    assert np.allclose(np.diff(c), np.diff(n) * T, atol=2e-6)          # capture in line with numbers
    gap = np.diff(n).max() - 1
    assert pump.resyncs == 1 and pump.shift_frames == round(0.2 / T) and gap >= pump.shift_frames - 1
    d = r - c                                                           # receive minus capture
    before, after = d[: len(d) // 3], d[-len(d) // 3:]
    # the frames after the stall keep the latency of those before (within one frame period),
    # where simulated-time stamps would make them 0.2 s older
    assert abs(np.median(after) - np.median(before)) <= T
    assert np.ptp(before) < 1e-6


def test_without_a_stall_the_stamps_are_the_simulated_capture_times():
    pump, sent, T, _ = _run(0.0)
    n = np.array([f.frame_number for _, f in sent])
    assert pump.shift_frames == 0 and np.all(np.diff(n) == 1)
    c = np.array([f.capture_time_us for _, f in sent])
    assert np.all(c == np.round((n - n[0]) * T * 1e6) + c[0])


@pytest.mark.realtime
def test_on_the_qtm_servers_loop_every_frame_is_sent_in_order_never_early_with_few_wake_ups_by_the_physics():
    """Loop mode (``MocapPump(loop=...)``, what ``slung sim --mocap qtm`` runs): the frames go out
    on a timer of the QTM server's event loop (its select() loop) at their available times, in
    order; with a horizon covering the modelled latency the timer is re-armed from the queue
    after each send when the next frame is already captured, so the physics thread wakes the
    loop only for the others: 6.5 ms latency, 5 ms frames and 4 ms ticks give a frame captured
    in time for 1.5 ms of each 4 ms tick, about 40 % of the frames need the physics' wake-up
    (on the pump's own thread every frame took three). On a loaded machine the physics ticks run
    late and more frames find the queue empty (61 % seen in CI beside the parallel suite), so the
    bound is that fewer than 85 % need a wake-up: a regression to one per frame still fails."""
    import asyncio
    import time

    from sim.bench.qtm.server import QtmServer

    tick_s, lat, T = 0.004, 0.0065, 0.005
    mp = MocapParams(rate_hz=1.0 / T, latency_s=lat, latency_jitter_s=0.0005)
    p = dc.replace(SimParams.default(), mocap=mp)
    sim = Simulator(p, InitialCondition.hovering(p))
    server = QtmServer(["vehicle"], port=0, capture_rate_hz=1.0 / T).start_in_thread()
    try:
        loop = server.thread_loop
        assert loop is not None
        sent = []

        def sink(f):
            assert asyncio.get_running_loop() is loop  # sent on the server's loop thread
            sent.append((time.monotonic(), f))

        pump = MocapPump(MocapModel(mp), sink, horizon_s=tick_s + lat + mp.latency_jitter_s,
                         resync_s=3 * tick_s, loop=loop, record_times=True).start()
        assert not pump._thread.is_alive()  # no thread of its own
        t0 = time.monotonic()
        for k in range(100):  # 0.4 s of physics ticks on the wall clock
            if k:
                sim.step(4)
            rem = t0 + k * tick_s - time.monotonic()
            if rem > 0:
                time.sleep(rem)
            pump.feed(sim.state)
        time.sleep(0.05)
        pump.stop()
        assert pump.errors == 0 and len(sent) >= 70
        n = [f.frame_number for _, f in sent]
        assert n == sorted(n) and len(set(n)) == len(n)
        # never before its available time on the pump's map (capture + latency + jitter)
        for t_sent, f in sent:
            avail = pump.wall_time_of(f.capture_time_us * 1e-6 + lat)
            assert t_sent >= avail - 1e-6, (t_sent, avail)
        assert 1 <= pump.pokes <= 0.85 * len(sent), (pump.pokes, len(sent))
        assert [r[0] for r in pump.times] == n
    finally:
        server.stop_thread()
