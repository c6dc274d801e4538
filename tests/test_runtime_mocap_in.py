"""Mocap in: the frame gate's contracts, the capture clock offset, and the real zenoh path."""

from __future__ import annotations

import itertools
import time

import pytest
from helpers import wait_until
import zenoh

from slung_wire.mocap_types import BodySample, MocapFrame
from app.runtime.mocap_in import CaptureClockOffset, FrameGate, MocapIn, MocapInConfig, Verdict

from slung_wire import codec
from slung_wire.keys import frame_key

pytestmark = [pytest.mark.realtime, pytest.mark.timeout(60)]
MS = 1_000_000


def frame(k: int, capture_us: int) -> MocapFrame:
    return MocapFrame(frame_number=k, capture_time_us=capture_us, bodies=(
        BodySample("vehicle", (0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0), 0.1, True),
        BodySample("load", (0.0, 0.0, 0.5), residual_mm=0.2, tracked=True)))


# ---------------------------------------------------------------------------- clock offset
def test_offset_is_window_minimum_less_nominal_latency():
    c = CaptureClockOffset(window_s=1.0, nominal_latency_s=0.006)
    deltas = [9, 7, 12, 8, 15]  # ms of recv - capture, one sample per 100 ms
    for i, d in enumerate(deltas):
        c.add(i * 100 * MS, d * MS)
    assert c.min_delta_ns() == 7 * MS
    assert c.offset_ns() == 1 * MS
    # after the 7 ms sample leaves the 1 s window the minimum follows the newer samples
    for i in range(5, 13):
        c.add(i * 100 * MS, 10 * MS)
    # window [0.2, 1.2] s: samples 12 (0.2 s), 8 (0.3 s), 15 (0.4 s), then 10s
    assert c.min_delta_ns() == 8 * MS


def test_offset_matches_brute_force_sliding_minimum():
    import random

    rng = random.Random(3)
    c = CaptureClockOffset(window_s=0.5, nominal_latency_s=0.0)
    hist = []
    t = 0
    for _ in range(2000):
        t += rng.randint(1, 10) * MS
        d = rng.randint(0, 20) * MS
        hist.append((t, d))
        c.add(t, d)
        want = min(dd for tt, dd in hist if tt >= t - 500 * MS)
        assert c.min_delta_ns() == want


# ---------------------------------------------------------------------------- gate
def stream(gate, ks, t0_ns=10_000 * MS, lat_ms=7, period_ms=5):
    """Offer frames k at capture k*period, arriving lat_ms later; return the verdicts."""
    return [gate.offer(frame(k, k * period_ms * 1000), t0_ns + (k * period_ms + lat_ms) * MS) for k in ks]


def test_gate_drops_duplicates_and_out_of_order_and_counts_gaps():
    g = FrameGate()
    v = stream(g, [1, 2, 2, 4, 3, 5])
    assert v == [Verdict.ACCEPT, Verdict.ACCEPT, Verdict.DUPLICATE, Verdict.ACCEPT, Verdict.OUT_OF_ORDER, Verdict.ACCEPT]
    s = g.stats
    assert (s.accepted, s.duplicate, s.out_of_order, s.gaps) == (4, 1, 1, 1)
    assert g.offset_s() == pytest.approx(10.007, abs=1e-9)


def test_gate_drops_stale_frames():
    g = FrameGate(MocapInConfig(stale_s=0.05, offset_jump_s=0.25))
    stream(g, range(1, 50))
    # frame 50 arrives 80 ms late: older than stale_s, younger than a clock jump
    assert g.offer(frame(50, 250_000), 10_000 * MS + (250 + 7 + 80) * MS) == Verdict.STALE
    assert g.offer(frame(51, 255_000), 10_000 * MS + (255 + 7) * MS) == Verdict.ACCEPT
    assert g.stats.stale == 1


def test_gate_burst_after_network_stall_is_not_a_clock_jump():
    g = FrameGate(MocapInConfig(stale_s=0.1, offset_jump_s=0.25, jump_confirm_s=0.1))
    stream(g, range(1, 100))
    off = g.offset_s()
    # 400 ms stall: frames 100..180 all arrive at one instant
    t_burst = 10_000 * MS + (180 * 5 + 7) * MS
    verdicts = [g.offer(frame(k, k * 5000), t_burst) for k in range(100, 181)]
    assert Verdict.JUMP not in verdicts
    assert g.stats.offset_jumps == 0
    assert verdicts[-1] == Verdict.ACCEPT
    assert g.offset_s() == pytest.approx(off, abs=1e-9)


def test_gate_clock_restart_is_confirmed_then_re_estimated():
    cfg = MocapInConfig(offset_jump_s=0.25, jump_confirm_s=0.1)
    g = FrameGate(cfg)
    stream(g, range(1000, 1200))
    t_restart = 10_000 * MS + (1200 * 5 + 7) * MS + 2000 * MS  # 2 s outage, then QTM counts from 0
    vs = []
    for k in range(0, 60):
        vs.append(g.offer(frame(k, k * 5000), t_restart + (k * 5 + 7) * MS))
    # suspects for jump_confirm_s (0.1 s = 20 frames), then one JUMP, then accepted again
    n_sus = vs.index(Verdict.JUMP)
    assert all(v == Verdict.CLOCK_SUSPECT for v in vs[:n_sus])
    assert 20 <= n_sus <= 21
    assert all(v == Verdict.ACCEPT for v in vs[n_sus + 1:])
    assert g.stats.offset_jumps == 1
    assert g.offset_s() == pytest.approx(t_restart * 1e-9 + 0.007, abs=1e-9)


# ---------------------------------------------------------------------------- real zenoh
_prefixes = itertools.count()




def test_zenoh_every_frame_in_order_and_wrong_inputs_counted(zenoh_pair):
    pub_s, sub_s = zenoh_pair
    prefix = f"t{next(_prefixes)}"
    mi = MocapIn(sub_s, MocapInConfig(prefix=prefix))
    try:
        enc = zenoh.Encoding(codec.ENCODING)
        pub = pub_s.declare_publisher(frame_key(prefix), encoding=enc)
        # wait for the route
        t_end = time.monotonic() + 10
        k = 0
        while mi.stats().accepted == 0 and time.monotonic() < t_end:
            k += 1
            pub.put(codec.encode_frame(frame(k, int(time.monotonic_ns() // 1000))))
            time.sleep(0.02)
        assert mi.stats().accepted > 0
        mi.drain()
        before = mi.stats().received
        first = k + 1
        n = 200
        for j in range(first, first + n):
            pub.put(codec.encode_frame(frame(j, int(time.monotonic_ns() // 1000))))
        # duplicates, a wrong schema version, a wrong encoding, garbage
        pub.put(codec.encode_frame(frame(first + n - 1, int(time.monotonic_ns() // 1000))))
        bad_v = bytearray(codec.encode_frame(frame(first + n, 0)))
        bad_v[4] = 2
        pub.put(bytes(bad_v))
        pub_s.put(frame_key(prefix), codec.encode_frame(frame(first + n + 1, 0)), encoding=zenoh.Encoding("text/plain"))
        pub.put(b"SLMF\x01\x00garbage")
        assert wait_until(lambda: mi.stats().received >= before + n + 4, 10.0, 0.005), mi.stats()
        got = []
        d = mi.drain()
        got.extend(r.frame.frame_number for r in d.frames)
        assert got == list(range(first, first + n))
        recv = [r.recv_ns for r in d.frames]
        assert recv == sorted(recv)
        assert all(abs(r - time.monotonic_ns()) < 10_000 * MS for r in recv)
        s = mi.stats()
        assert (s.duplicate, s.wrong_schema, s.wrong_encoding, s.malformed) == (1, 1, 1, 1)
        # capture times were stamped on the monotonic clock itself: offset = min latency, a few ms
        assert 0.0 <= d.offset_s < 0.05
        assert any(kind == "mocap_clock" for _, kind, _ in d.notes) or mi.gate.offset_s() is not None
        assert mi.age_s(time.monotonic_ns()) < 5.0
        pub.undeclare()
    finally:
        mi.close()


def test_other_prefix_is_not_delivered(zenoh_pair):
    pub_s, sub_s = zenoh_pair
    mi = MocapIn(sub_s, MocapInConfig(prefix=f"t{next(_prefixes)}"))
    try:
        other = frame_key(f"t{next(_prefixes)}")
        for j in range(20):
            pub_s.put(other, codec.encode_frame(frame(j + 1, 0)), encoding=zenoh.Encoding(codec.ENCODING))
        time.sleep(0.3)
        assert mi.stats().received == 0 and mi.drain().frames == ()
        # a sample on another key handed to the handler (a wildcard route) is refused and counted
        assert mi.handle(other, codec.encode_frame(frame(1, 0)), codec.ENCODING, 1) is None
        assert mi.stats().wrong_key == 1
    finally:
        mi.close()


# ---------------------------------------------------------------------------- after a loop gap
def test_after_a_process_stall_the_tick_waits_for_the_queued_fresh_frames(zenoh_pair):
    """The app stopped 200 ms (SIGSTOP): at SIGCONT the loop thread wakes before zenoh's thread
    has handled the 40 frames queued meanwhile. The newest accepted frame is then 200 ms old
    (the vehicle timeout, 0.1 s, would land). The resume wait polls while the queued frames
    arrive (here: handed to the gate on the wait's first sleep, at the resume time): the older
    half is stale and dropped, the newest is accepted and a few ms old, and the tick runs at
    once on it. With no frame coming, the wait ends after its bound and the frame stays old."""
    from app.runtime.realtime import await_fresh_mocap

    _, sub_s = zenoh_pair
    mi = MocapIn(sub_s, MocapInConfig(prefix=f"t{next(_prefixes)}"))
    try:
        enc = str(zenoh.Encoding(codec.ENCODING))
        lat_ns = 2 * MS
        t0 = 10_000 * MS  # flight clock [ns]; capture clock = flight clock - 3 s
        cap_us = lambda t_ns: (t_ns - 3_000 * MS) // 1000
        k = 0
        for i in range(100):  # 0.5 s of frames at 200 Hz before the stall
            k += 1
            assert mi.handle(mi.key, codec.encode_frame(frame(k, cap_us(t0 + i * 5 * MS))), enc,
                             t0 + i * 5 * MS + lat_ns) is Verdict.ACCEPT
        t_stop = t0 + 99 * 5 * MS + lat_ns
        t_resume = t_stop + 200 * MS
        assert mi.newest_age_s(t_resume) == pytest.approx(0.2, abs=1e-3)
        queued = [(k + j, cap_us(t_stop - lat_ns + j * 5 * MS)) for j in range(1, 41)]
        clock = {"now": t_resume}
        verdicts = []

        def sleep(dt_s):  # zenoh's thread runs while the loop thread sleeps
            if not verdicts:
                verdicts.extend(mi.handle(mi.key, codec.encode_frame(frame(n, c)), enc, clock["now"]) for n, c in queued)
            clock["now"] += int(dt_s * 1e9)

        t = await_fresh_mocap(t_resume, mi.newest_age_s, lambda: clock["now"], sleep, fresh_s=0.05, max_wait_s=0.03)
        assert t - t_resume <= 1 * MS  # one poll: the frames were there
        assert verdicts.count(Verdict.STALE) >= 15 and verdicts[-1] is Verdict.ACCEPT, verdicts
        assert mi.newest_age_s(t) < 0.01
        d = mi.drain()
        assert d.frames[-1].frame.frame_number == queued[-1][0]

        # no fresh frame comes: bounded wait, and the newest frame is still reported as old
        t_late = t + 300 * MS
        clock["now"] = t_late
        sleeps = []

        def idle(dt_s):
            sleeps.append(dt_s)
            clock["now"] += int(dt_s * 1e9)

        t2 = await_fresh_mocap(t_late, mi.newest_age_s, lambda: clock["now"], idle, fresh_s=0.05, max_wait_s=0.03)
        assert 30 * MS <= t2 - t_late <= 31 * MS and len(sleeps) >= 50
        assert mi.newest_age_s(t2) > 0.3
    finally:
        mi.close()


def test_realtime_loop_resume_wait_only_after_a_gap_and_bounded():
    """RealtimeLoop._resume: no wait when the newest frame is fresh or no age source is given;
    after a gap with old mocap it waits at most resume_wait_max_s and logs the resume."""
    from app.runtime.realtime import RealtimeLoop

    class _Loop:
        computer = None

    events = []

    class _Rec:
        def event(self, t, kind, text, severity="info"):
            events.append((t, kind, text))

    clock = {"now": 0}

    def sleep(dt_s):
        clock["now"] += int(dt_s * 1e9)

    age = {"s": 0.2}
    rl = RealtimeLoop(_Loop(), None, 250.0, recorder=_Rec(), clock=lambda: clock["now"],
                      mocap_age_s=lambda now: age["s"] + (now - start) * 1e-9, sleep=sleep)
    start = clock["now"] = 5_000 * MS
    t = rl._resume(start, 200 * MS)
    assert 30 * MS <= t - start <= 31 * MS  # never fresh: bounded by resume_wait_max_s
    assert rl.resumes == 1 and 30.0 <= rl.resume_wait_max_ms <= 31.0 and events and events[0][1] == "loop_resume" and "200 ms gap" in events[0][2]
    age["s"] = 0.004
    start = clock["now"] = 6_000 * MS
    assert rl._resume(start, 200 * MS) == start  # fresh: the tick runs at once
    # mocap already late before the gap (200 ms old after a 100 ms gap): no wait
    age["s"] = 0.2
    start = clock["now"] = 7_000 * MS
    assert rl._resume(start, 100 * MS) == start and rl.resumes == 1
    # gap + wait never past resume_budget_s (0.23 s): a 220 ms gap waits at most 10 ms
    age["s"] = 0.22
    start = clock["now"] = 8_000 * MS
    t = rl._resume(start, 220 * MS)
    assert 10 * MS <= t - start <= 11 * MS and rl.resumes == 2
    assert rl._resume(start, 240 * MS) == start
    rl2 = RealtimeLoop(_Loop(), None, 250.0, clock=lambda: clock["now"], sleep=sleep)
    assert rl2._resume(start, 200 * MS) == start and rl2.resumes == 0
    with pytest.raises(ValueError, match="resume_wait_max_s"):
        RealtimeLoop(_Loop(), None, 250.0, resume_wait_max_s=-1.0)
