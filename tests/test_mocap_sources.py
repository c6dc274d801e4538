"""Mocap sources: the frames' publisher identity (zenoh source info, set by the project's frame
publisher), and the intake's detection of a second publisher on the prefix (two ids, a
sequence going back, interleaved unidentified streams) without taking a QTM restart, a
reordered or repeated frame, or a restarted bridge for one."""

from __future__ import annotations

import itertools
import math
import time

import pytest
from helpers import wait_until
import zenoh

from slung_wire.mocap_types import BodySample, MocapFrame
from app.runtime.mocap_in import FrameGate, MocapIn, MocapInConfig, SourceTracker, Verdict
from slung_wire import codec, sources
from slung_wire.keys import frame_key
from mocap_bridge.publisher import FramePublisher, declare_frame_publisher, have_source_info

MS = 1_000_000
ENC = codec.ENCODING
A = "0123456789abcdef0123456789abcdef/6"
B = "fedcba9876543210fedcba9876543210/6"


def frame(k: int, capture_us: int, x: float = 0.0) -> MocapFrame:
    return MocapFrame(frame_number=k, capture_time_us=capture_us, bodies=(
        BodySample("vehicle", (x, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0), 0.1, True),
        BodySample("load", (x, 0.0, 0.5), residual_mm=0.2, tracked=True)))


class _Session:
    """What MocapIn needs of a zenoh session, for the tests without a network."""

    def declare_subscriber(self, key, callback):
        class _Sub:
            def undeclare(self):
                pass
        return _Sub()


def intake(**kw) -> MocapIn:
    return MocapIn(_Session(), MocapInConfig(prefix=kw.pop("prefix", "lab"), **kw))


def feed(mi: MocapIn, ks, *, t0_ns=10_000 * MS, lat_ms=7, period_ms=5, source=None, sn0=0, x=0.0, cap0_us=0):
    """Frames k at capture ``cap0_us + k * period`` arriving ``lat_ms`` later, from ``source``
    (an id; sequence numbers from ``sn0``); the verdicts."""
    out = []
    for i, k in enumerate(ks):
        src = None if source is None else (source, sn0 + i)
        out.append(mi.handle(mi.key, codec.encode_frame(frame(k, cap0_us + k * period_ms * 1000, x)), ENC,
                             t0_ns + (k * period_ms + lat_ms) * MS, src))
    return out


# ---------------------------------------------------------------------------- identity helpers
def test_sequence_steps_on_the_u32_circle():
    assert sources.sn_step(5, 6) == 1
    assert sources.sn_step(5, 9) == 4
    assert sources.sn_step(5, 5) == 0
    assert sources.sn_step(5, 3) == -2
    assert sources.sn_step(2**32 - 1, 0) == 1          # wraps forward
    assert sources.sn_step(0, 2**32 - 1) == -1         # and back
    assert sources.format_id("ab", 7) == "ab/7"


def test_frame_publisher_without_source_info_api_puts_plainly():
    put = []

    class _Pub:
        id = None

        def put(self, payload, **kw):
            put.append((payload, kw))

    fp = FramePublisher(_Pub())
    fp.put(b"x")
    assert fp.source_id is None and put == [(b"x", {})]


def test_codec_round_trip_with_identity_over_zenoh(zenoh_pair):
    """The bridge's publisher puts each frame with its own id and a sequence from 0; the
    subscriber reads the same frame back, bit for bit, with that id and sequence."""
    if not have_source_info():
        pytest.skip("this zenoh has no source info")
    pub_s, sub_s = zenoh_pair
    key = frame_key("srcrt")
    got = []
    sub = sub_s.declare_subscriber(key, lambda s: got.append((s.payload.to_bytes(), sources.sample_source(s),
                                                               str(s.encoding))))
    pub = declare_frame_publisher(pub_s, "srcrt")
    try:
        assert pub.source_id is not None and pub.source_id.endswith(f"/{pub._pub.id.eid}")
        t_end = time.monotonic() + 10
        while not got and time.monotonic() < t_end:  # the route
            pub.put(codec.encode_frame(frame(0, 0)))
            time.sleep(0.02)
        assert got
        got.clear()
        sn0 = pub.sn
        frames = [frame(k, k * 5000, 0.001 * k) for k in range(1, 21)]
        for f in frames:
            pub.put(codec.encode_frame(f))
        wait_until(lambda: len([g for g in got if g[1][1] >= sn0]) >= 20, 5, 0.01)
        got = [g for g in got if g[1][1] >= sn0]  # not a route probe still on its way
        assert [p for p, _, _ in got] == [codec.encode_frame(f) for f in frames]   # bit for bit
        assert [codec.decode_frame(p).frame_number for p, _, _ in got] == list(range(1, 21))
        assert [s for _, s, _ in got] == [(pub.source_id, sn0 + i) for i in range(20)]
        assert {e for _, _, e in got} == {str(zenoh.Encoding(ENC))}
    finally:
        pub.undeclare()
        sub.undeclare()


# ---------------------------------------------------------------------------- one source
def test_one_publisher_is_one_source():
    mi = intake()
    assert all(v is Verdict.ACCEPT for v in feed(mi, range(1, 101), source=A))
    s = mi.stats()
    assert mi.conflict is None and (s.sources, s.other_source, s.sequence_back) == (1, 0, 0)
    assert mi.sources_summary().startswith(f"one: publisher {A} (taken, 100 frames at 200 Hz, newest frame 100")
    kinds = [k for _, k, _ in mi.drain().notes]
    assert kinds[:2] == ["mocap_source", "mocap_clock"]


def test_qtm_restart_with_one_publisher_is_not_two_sources():
    """QTM starts a new measurement: frame numbers from 0, the capture clock from 0; the
    bridge's publisher and its sequence go on. The clock-jump handling takes the new stream."""
    mi = intake(offset_jump_s=0.25, jump_confirm_s=0.1)
    feed(mi, range(1000, 1200), source=A)
    t_restart = 10_000 * MS + (1200 * 5 + 7) * MS + 2000 * MS  # 2 s without frames
    vs = feed(mi, range(0, 60), t0_ns=t_restart, source=A, sn0=200)
    assert Verdict.JUMP in vs and vs[-1] is Verdict.ACCEPT
    assert mi.conflict is None
    s = mi.stats()
    assert (s.offset_jumps, s.sources, s.other_source, s.sequence_back) == (1, 1, 0, 0)


def test_frames_reordered_or_repeated_by_qtm_are_not_two_sources():
    """QTM's frames swapped in pairs or sent twice reach the bridge, which publishes each with
    the next sequence number: the gate drops them, nothing says two sources."""
    for source in (A, None):
        mi = intake()
        feed(mi, range(1, 50), source=source)
        ks = [50, 52, 51, 54, 53, 55, 55, 56, 56, 57]
        vs = feed(mi, ks, source=source, sn0=49)
        assert Verdict.OUT_OF_ORDER in vs and Verdict.DUPLICATE in vs
        assert mi.conflict is None, (source, mi.conflict)


def test_sequence_gaps_are_counted_not_a_second_source():
    mi = intake()
    feed(mi, range(1, 10), source=A)
    mi.handle(mi.key, codec.encode_frame(frame(10, 50_000)), ENC, 10_000 * MS + 57 * MS, (A, 15))
    assert mi.conflict is None and mi.stats().sequence_gaps == 6


def test_a_restarted_bridge_is_taken_after_the_first_fell_silent():
    """A bridge restarted (a new zenoh session: a new id) after the old one stopped for longer
    than source_overlap_s: the frames are taken from the new one, with a note, no conflict."""
    mi = intake(source_overlap_s=0.5)
    feed(mi, range(1, 100), source=A)
    vs = feed(mi, range(300, 400), source=B)   # 1 s later, same QTM clock
    assert vs[-1] is Verdict.ACCEPT and mi.conflict is None
    notes = [t for _, k, t in mi.drain().notes if k == "mocap_source"]
    assert any("changed" in t and A in t and B in t for t in notes), notes


# ---------------------------------------------------------------------------- two sources
def test_two_publisher_ids_are_two_sources_named_with_what_each_sends():
    """A second publisher (another bridge, the vehicle 1 m off) between the frames of the one
    taken: its frames are refused, the first's still taken, the conflict names both ids and
    both poses, once."""
    mi = intake(prefix="lab/quad1")
    feed(mi, range(1, 100), source=A)
    # B interleaves: same frame numbers and capture times (a second bridge on the same QTM), vehicle 1 m off
    vs = []
    for i, k in enumerate(range(100, 120)):
        vs += feed(mi, [k], source=A, sn0=99 + i)
        vs.append(mi.handle(mi.key, codec.encode_frame(frame(k, k * 5000, x=1.0)), ENC,
                            10_000 * MS + (k * 5 + 8) * MS, (B, i)))
    assert vs[0::2] == [Verdict.ACCEPT] * 20 and vs[1::2] == [None] * 20
    c = mi.conflict
    assert c is not None and c.startswith("two mocap sources on lab/quad1: ")
    assert f"publisher {A} (taken" in c and f"publisher {B} (refused" in c
    assert "vehicle at (0.000, 0.000, 1.000) m" in c and "vehicle at (1.000, 0.000, 1.000) m" in c
    assert "vehicles 1.000 m apart" in c
    s = mi.stats()
    assert (s.sources, s.other_source, s.accepted) == (2, 20, 119)
    assert s.last_error == c
    notes = [t for _, k, t in mi.drain().notes if k == "mocap_sources"]
    assert notes == [c]
    summary = mi.sources_summary()
    assert summary.startswith("2 publishers: ") and A in summary and B in summary and "refused, 20 frames" in summary


def test_after_a_conflict_the_other_publisher_is_never_taken():
    mi = intake(source_overlap_s=0.5)
    feed(mi, range(1, 100), source=A)
    feed(mi, range(100, 101), source=B, x=1.0)
    assert mi.conflict is not None
    # A stops; B goes on for 2 s: still refused (it may be the rogue)
    vs = feed(mi, range(101, 500), source=B, sn0=1, x=1.0)
    assert set(vs) == {None} and mi.stats().other_source == 400


def test_an_unidentified_publisher_beside_an_identified_one_is_two_sources():
    mi = intake()
    feed(mi, range(1, 50), source=A)
    assert feed(mi, [50], source=None, x=1.0) == [None]
    assert mi.conflict is not None and "an unidentified publisher (no zenoh source info) (refused" in mi.conflict


def test_a_replay_with_the_taken_id_and_an_old_sequence_is_detected():
    """A replay of the bridge's recorded samples (its id, their old sequence numbers) with
    fresh stamps: the sequence goes back; those frames are dropped, the live ones taken."""
    mi = intake()
    feed(mi, range(1, 401), source=A)                   # sn 0..399
    live = feed(mi, range(401, 411), source=A, sn0=400)
    # the replay: frames 201.. recorded 1 s ago, restamped to now, with their sequence 200..
    t_now = 10_000 * MS + (411 * 5 + 7) * MS
    v = mi.handle(mi.key, codec.encode_frame(frame(201, 411 * 5000)), ENC, t_now, (A, 200))
    assert live == [Verdict.ACCEPT] * 10 and v is None
    c = mi.conflict
    assert c.startswith("two mocap sources on lab: ") and f"publisher {A} sent sequence number 200 after 409" in c
    assert "went back" in c and "replay" in c
    assert feed(mi, range(412, 420), source=A, sn0=410) == [Verdict.ACCEPT] * 8
    assert mi.stats().sequence_back == 1


def test_a_repeated_sequence_number_is_detected():
    mi = intake()
    feed(mi, range(1, 20), source=A)
    assert mi.handle(mi.key, codec.encode_frame(frame(20, 100_000, 1.0)), ENC, 10_000 * MS + 107 * MS, (A, 18)) is None
    assert "repeated" in mi.conflict


def test_unidentified_streams_interleaving_fresh_frames_are_two_sources():
    """No source info at all (a zenoh without it): a replay of 1 s of recorded frames with
    fresh stamps interleaves frame numbers 200 behind, on the same capture clock."""
    mi = intake(interleave_frames=3, interleave_count=3)
    feed(mi, range(1, 400))
    t = 10_000 * MS + (400 * 5 + 7) * MS
    for j in range(3):
        assert mi.conflict is None
        k = 400 + j
        mi.handle(mi.key, codec.encode_frame(frame(k, k * 5000)), ENC, t + j * 5 * MS)
        v = mi.handle(mi.key, codec.encode_frame(frame(200 + j, k * 5000, x=0.3)), ENC, t + j * 5 * MS + MS)
        assert v is Verdict.OUT_OF_ORDER
    c = mi.conflict
    assert c is not None and c.startswith("two mocap sources on lab: an unidentified publisher")
    assert "frame 202" in c and "capture stamp on the same clock" in c


def test_unidentified_same_frame_numbers_with_another_pose_are_two_sources():
    mi = intake(interleave_count=3)
    feed(mi, range(1, 100))
    for k in range(100, 103):
        feed(mi, [k])
        assert feed(mi, [k], lat_ms=8, x=1.0) == [Verdict.DUPLICATE]
    assert mi.conflict is not None and "vehicles 1.000 m apart" in mi.conflict


def test_unidentified_repeats_of_stale_frames_are_not_two_sources():
    """A frame dropped as stale, then its repeat (QTM's duplicate): nothing to compare it with,
    however far the vehicle moved since the last frame taken."""
    mi = intake(stale_s=0.05, interleave_count=3)
    feed(mi, range(1, 100))
    for k in range(100, 106):
        late = 10_000 * MS + (k * 5 + 7 + 80) * MS         # 80 ms late: stale
        assert mi.handle(mi.key, codec.encode_frame(frame(k, k * 5000, 0.01 * k)), ENC, late) is Verdict.STALE
        assert mi.handle(mi.key, codec.encode_frame(frame(k, k * 5000, 0.01 * k)), ENC, late) is Verdict.DUPLICATE
    assert mi.conflict is None


def test_tracker_alone_and_config_checks():
    t = SourceTracker(MocapInConfig(prefix="p"))
    assert t.summary() == "none heard"
    assert t.offer((A, 0), frame(1, 0), 0) is None
    assert t.offer((B, 0), frame(1, 0, 1.0), MS) == "other_source"
    assert t.conflict.startswith("two mocap sources on p: ")
    for bad in ({"source_overlap_s": 0.0}, {"interleave_frames": 0}, {"interleave_count": True},
                {"source_overlap_s": math.nan}):
        with pytest.raises(ValueError):
            MocapInConfig(**bad)
    # the gate itself is unchanged by the tracker
    assert FrameGate().offer(frame(1, 0), 7 * MS) is Verdict.ACCEPT


def test_a_flood_of_ids_is_bounded():
    mi = intake()
    feed(mi, range(1, 10), source=A)
    for i in range(100):
        k = 10 + i
        t = 10_000 * MS + (k * 5 + 7) * MS
        mi.handle(mi.key, codec.encode_frame(frame(k, k * 5000)), ENC, t, (f"{i:032x}/1", 0))
    assert len(mi.sources.sources) <= 17 and mi.conflict is not None


# ---------------------------------------------------------------------------- real zenoh
_prefixes = itertools.count()


def test_two_publishers_reach_the_intake_as_two_sources(zenoh_pair):
    """Two project publishers on one prefix through real zenoh: the intake names both ids."""
    if not have_source_info():
        pytest.skip("this zenoh has no source info")
    pub_s, sub_s = zenoh_pair
    prefix = f"two{next(_prefixes)}"
    mi = MocapIn(sub_s, MocapInConfig(prefix=prefix))
    first = declare_frame_publisher(pub_s, prefix)
    try:
        t_end = time.monotonic() + 10
        k = 0
        while mi.stats().accepted < 20 and time.monotonic() < t_end:
            k += 1
            first.put(codec.encode_frame(frame(k, time.monotonic_ns() // 1000)))
            time.sleep(0.005)
        assert mi.stats().accepted >= 20 and mi.conflict is None
        second = declare_frame_publisher(pub_s, prefix)  # another publisher entity: another id
        for _ in range(20):
            k += 1
            now_us = time.monotonic_ns() // 1000
            first.put(codec.encode_frame(frame(k, now_us)))
            second.put(codec.encode_frame(frame(k, now_us, x=1.0)))
            time.sleep(0.005)
        wait_until(lambda: mi.conflict is not None, 5, 0.01)
        c = mi.conflict
        assert c is not None and c.startswith(f"two mocap sources on {prefix}: ")
        assert first.source_id in c and second.source_id in c and first.source_id != second.source_id
        second.undeclare()
    finally:
        first.undeclare()
        mi.close()
