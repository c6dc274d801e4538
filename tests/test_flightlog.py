"""The MCAP flight log: every channel written by the real loop body reads back and validates
against its schema; a stalled disk never blocks the caller (counted, not timed); a truncated
file reads up to its last complete record; file names; metadata."""

from __future__ import annotations

from itertools import pairwise
import datetime as dt
import io
import json
import math
import re
import threading

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from app.core.flight_config import FlightConfig
from app.core.flight import Command, FlightComputer, VehicleStatus
from app.core.mission import mission_from_dict
from slung_wire.mocap_types import BodySample, MocapFrame
from app.core.phases import Action, Phase
from app.flightlog import FlightRecorder, as_data, flight_metadata, log_path, read_log
from app.flightlog import schemas as S
from app.core.loop import FlightLoop, ReceivedFrame

RATE_HZ = 250
PERIOD_NS = 1_000_000_000 // RATE_HZ
NAN4 = (math.nan,) * 4


class _Link:
    """A vehicle in hover (armed, in the air) that accepts every setpoint."""

    def __init__(self):
        self.actions = []

    def status(self):
        return VehicleStatus(armed=True, landed=False, attitude_quat_wxyz=(1.0, 0.0, 0.0, 0.0))

    def send_setpoint(self, t_ns, rate, thrust):
        pass

    def request_action(self, t_ns, action):
        self.actions.append(action)


def _frames(k: int, fn0: int, t_ns: int, load_tracked: bool = True):
    """Two frames per tick (500 Hz mocap) of a vehicle hovering with the load hanging below."""
    out = []
    for j in range(2):
        fn = fn0 + j
        cap_us = (t_ns - PERIOD_NS + j * PERIOD_NS // 2) // 1000
        load = (BodySample("load", (0.001 * math.sin(0.01 * k), 0.0, 1.0), NAN4, 0.7, True) if load_tracked
                else BodySample("load"))
        out.append(ReceivedFrame(MocapFrame(fn, cap_us, 1_700_000_000_000_000_000 + t_ns,
                                            (BodySample("vehicle", (0.0, 0.0, 1.5), (1.0, 0.0, 0.0, 0.0), 0.5, True),
                                             load)), t_ns - 1000 * (1 - j)))
    return out


def _fly(rec, n_ticks: int):
    """Run the real loop body (FlightComputer, hanging start, hold) for n_ticks into ``rec``;
    returns the commands and the frames per tick."""
    mission = mission_from_dict({"start": "hanging",
                                 "reference": {"kind": "hold", "position_m": [0.0, 0.0, 1.0], "duration_s": 1.0}})
    loop = FlightLoop(FlightComputer(mission, FlightConfig()), _Link(), rec)
    cmds, frames_per_tick = [], []
    fn = 1
    for k in range(n_ticks):
        t_ns = 10_000_000_000 + k * PERIOD_NS
        fr = _frames(k, fn, t_ns, load_tracked=(k % 97 != 50))
        fn += len(fr)
        cmds.append(loop.tick(t_ns, fr))
        frames_per_tick.append(fr)
        if k % 50 == 0:
            rec.telemetry(t_ns, "vehicle", {"armed": True, "landed": False, "flight_mode": "OFFBOARD",
                                            "landed_state": "IN_AIR", "attitude_quat_wxyz_enu_flu": [1.0, 0, 0, 0],
                                            "attitude_quat_wxyz_ned_frd": np.array([0.0, 0.7071, 0.7071, 0.0])})
            rec.telemetry(t_ns, "battery", {"voltage_v": 15.9, "current_a": 12.5, "remaining_pct": 80.0})
            rec.telemetry(t_ns, "loop", {"ticks": k, "overruns": 0, "resyncs": 0, "max_late_ms": 0.4, "rate_hz": 250.0})
            rec.telemetry(t_ns, "mocap_clock", {"capture_clock_offset_s": 0.0012, "accepted": 2 * k})
            rec.telemetry(t_ns, "status_text", {"severity": "info", "text": "Armed by external command"})
            rec.telemetry(t_ns, "link", {"setpoints_sent": k, "setpoint_rate_hz": 250.0, "heartbeat_age_s": 0.4,
                                         "connected": True})
            rec.telemetry(t_ns, "mocap", {"frames_accepted": 2 * k, "rate_hz": 500.0, "age_ms": 1.1,
                                          "clock_offset_ns": 1_234_567, "clock_jumps": 0})
            rec.telemetry(t_ns, "Status Texts!", {"count": 1, "note_s": math.inf})
    rec.telemetry(t_ns, "loop_summary", {"ticks": n_ticks, "work_us": {"p50": 350.0, "p99": 1200.0}, "phases": ["a"]})
    rec.event(t_ns, "failsafe", "mocap lost for 0.5 s: land", "error")
    rec.event(t_ns, "status_text", "Landing detected", "warn")
    rec.event(t_ns, "operator", "Ctrl-C: set down and land", "loud")
    return cmds, frames_per_tick, mission


def _validator(schema: dict):
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema)


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    path = tmp_path_factory.mktemp("log") / "flight.mcap"
    config = FlightConfig()
    meta = flight_metadata(config, None, mission_source={"start": "hanging"}, extra={"note_for_test": 1})
    with FlightRecorder(path, meta, start_ns=9_000_000_000) as rec:
        cmds, frames, mission = _fly(rec, 900)  # 3.6 s: preflight, settle, hand-over, track, hover
        rec.add_metadata("autopilot", {"version": "v1.17.0", "vendor": "bench"}, t_ns=12_000_000_000)
    assert rec.stats()["dropped"] == 0 and rec.stats()["write_errors"] == 0, rec.stats()
    return path, read_log(path), cmds, frames, meta, config


def test_every_channel_present_and_every_message_valid(flown):
    path, log, *_ = flown
    assert not log.truncated and log.note == ""
    telemetry = {S.telemetry_topic(k) for k in ("vehicle", "battery", "loop", "link", "mocap", "mocap_clock",
                                                  "status_text", "loop_summary", "Status Texts!")}
    assert set(log.topics) == set(S.CHANNELS) | telemetry
    assert "/telemetry/status_texts" in log.topics
    for topic in log.topics:
        ch = log[topic]
        assert len(ch) > 0, topic
        # the schema stored in the file is the Foxglove-readable copy of the one the table defines
        spec = S.CHANNELS.get(topic) or S.telemetry_channel(topic[len(S.TELEMETRY_PREFIX):])
        assert ch.schema == S.foxglove_readable(spec.schema) and ch.schema_name == spec.schema_name
        v = _validator(spec.schema)  # the messages, against the canonical one
        for rec in ch.records:
            v.validate(rec)
    for topic, name in ((S.TOPIC_TF, "foxglove.FrameTransform"), (S.TOPIC_SCENE, "foxglove.SceneUpdate"),
                        (S.TOPIC_PATH_REFERENCE, "foxglove.PosesInFrame"), (S.TOPIC_PATH_LOAD, "foxglove.PosesInFrame"),
                        (S.TOPIC_LOG, "foxglove.Log")):
        assert log[topic].schema_name == name
    assert log["/telemetry/battery"].schema_name == "slung.BatteryTelemetry"
    assert log["/telemetry/status_texts"].schema_name == "slung.Telemetry"


def test_mcap_library_reads_the_file_with_its_summary(flown):
    path, log, *_ = flown
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        n = sum(1 for _ in reader.iter_messages())
        assert summary.statistics.message_count == n == log.message_count
        topics = {c.topic for c in summary.channels.values()}
        assert topics == set(log.topics)
        encodings = {(summary.schemas[c.schema_id].encoding, c.message_encoding) for c in summary.channels.values()}
        assert encodings == {("jsonschema", "json")}


def test_every_chunk_has_the_message_indexes_an_indexed_reader_needs(flown):
    """The Foxglove app and Lichtblick read an indexed MCAP through each chunk index's message
    index offsets (@mcap/core McapIndexedReader / ChunkCursor) and refuse a chunk index without
    them ("Encountered a chunk index without message indexes"), showing nothing of the log.
    Every chunk's message indexes are there, and each points at its messages."""
    import struct

    from mcap.data_stream import ReadDataStream
    from mcap.opcode import Opcode
    from mcap.records import Chunk, Message, MessageIndex
    from mcap.stream_reader import breakup_chunk, get_chunk_data_stream

    def records_at(buf: bytes, start: int, end: int):
        """(opcode, body) of every record in buf[start:end], which must hold whole records."""
        out = []
        while start < end:
            op, length = buf[start], int.from_bytes(buf[start + 1:start + 9], "little")
            out.append((op, buf[start + 9:start + 9 + length]))
            start += 9 + length
        assert start == end
        return out

    def read(cls, body: bytes):
        return cls.read(ReadDataStream(io.BytesIO(body)))

    path, log, *_ = flown
    data = path.read_bytes()
    summary = make_reader(io.BytesIO(data)).get_summary()
    assert len(summary.chunk_indexes) > 3
    n_indexed = 0
    for ci in summary.chunk_indexes:
        assert ci.message_index_offsets and ci.message_index_length > 0, ci
        ((op, body),) = records_at(data, ci.chunk_start_offset, ci.chunk_start_offset + ci.chunk_length)
        assert op == Opcode.CHUNK
        chunk = read(Chunk, body)
        msgs = [r for r in breakup_chunk(chunk) if isinstance(r, Message)]
        stream, size = get_chunk_data_stream(chunk)
        records = stream.read(size)  # the chunk's records, which the index offsets point into
        assert {m.channel_id for m in msgs} == set(ci.message_index_offsets)
        # the message indexes follow the chunk, one record per channel in it
        after = ci.chunk_start_offset + ci.chunk_length
        region = records_at(data, after, after + ci.message_index_length)
        assert {op for op, _ in region} == {Opcode.MESSAGE_INDEX}
        indexes = {mi.channel_id: mi for mi in (read(MessageIndex, body) for _, body in region)}
        assert set(indexes) == set(ci.message_index_offsets) and len(indexes) == len(region)
        for cid, off in ci.message_index_offsets.items():
            mi = indexes[cid]
            ((op, body),) = records_at(data, off, off + 9 + 6 + 16 * len(mi.records))
            assert op == Opcode.MESSAGE_INDEX and read(MessageIndex, body) == mi  # the offset is that record
            own = [m for m in msgs if m.channel_id == cid]
            assert [t for t, _ in mi.records] == [m.log_time for m in own]
            for (log_time, at), m in zip(mi.records, own, strict=True):
                op, length = records[at], int.from_bytes(records[at + 1:at + 9], "little")
                (m_cid, _seq, m_log) = struct.unpack_from("<HIQ", records, at + 9)
                assert (op, m_cid, m_log, length) == (int(Opcode.MESSAGE), cid, log_time, 22 + len(m.data))
            n_indexed += len(mi.records)
    assert n_indexed == summary.statistics.message_count == log.message_count


def test_ticks_setpoints_and_frames_round_trip_exactly(flown):
    _, log, cmds, frames, *_ = flown
    n = len(cmds)
    t = 10_000_000_000 + np.arange(n, dtype=np.int64) * PERIOD_NS
    sp = log["/setpoint"]
    assert len(sp) == n
    np.testing.assert_array_equal(sp.t_ns, t)
    np.testing.assert_array_equal(sp.field("t_ns"), t)
    rate = sp.field("rate_sp_frd_rad_s")
    assert rate.shape == (n, 3)
    np.testing.assert_array_equal(rate, np.array([c.rate_sp_frd_rad_s for c in cmds]))   # exact: JSON repr floats
    np.testing.assert_array_equal(sp.field("thrust_norm"), [c.thrust_norm for c in cmds])
    assert list(sp.field("action")) == [c.action.value for c in cmds]
    last_fn = [fr[-1].frame.frame_number for fr in frames]
    np.testing.assert_array_equal(sp.field("mocap_frame_number"), last_fn)
    np.testing.assert_array_equal(sp.field("frames_in_tick"), [len(fr) for fr in frames])

    tick = log["/tick"]
    assert [r["frame_numbers"] for r in tick.records] == [[f.frame.frame_number for f in fr] for fr in frames]
    assert all(r["armed"] and not r["landed"] and r["attitude_quat_wxyz"] == [1.0, 0.0, 0.0, 0.0] for r in tick.records)

    mf = log["/mocap/frames"]
    flat = [f for fr in frames for f in fr]
    assert len(mf) == len(flat)
    np.testing.assert_array_equal(mf.t_ns, [f.recv_ns for f in flat])     # log time = receive time
    np.testing.assert_array_equal(mf.field("capture_time_us"), [f.frame.capture_time_us for f in flat])
    np.testing.assert_array_equal(mf.field("bridge_rx_time_ns"), [f.frame.bridge_rx_time_ns for f in flat])
    # untracked load: NaN position -> null in the file -> NaN again; tracked flag kept
    lost = [r for r in mf.records if not r["bodies"][1]["tracked"]]
    assert len(lost) == 2 * sum(1 for k in range(len(cmds)) if k % 97 == 50)
    assert all(r["bodies"][1]["pos_world_m"] == [None, None, None] for r in lost)
    ok = mf.records[0]["bodies"]
    assert ok[0]["role"] == "vehicle" and ok[0]["pos_world_m"] == [0.0, 0.0, 1.5] and ok[0]["residual_mm"] == 0.5
    assert ok[1]["quat_wxyz"] == [None] * 4


def test_controller_estimate_reference_and_phases(flown):
    _, log, cmds, *_ = flown
    ctl = log["/controller"]
    assert len(ctl) == len(cmds)
    for rec, c in zip(ctl.records, cmds, strict=True):
        assert rec["phase"] == c.phase.value and rec["reason"] == c.reason
        bh = c.telemetry["b_hat_n"]
        assert rec["b_hat_n"] == (bh if math.isfinite(bh) else None)
    tension = ctl.field("tension_cmd_n")
    assert np.isnan(tension[0]) and np.isfinite(tension[-1])  # NaN before the slung-load law runs
    # phase transitions as the commands saw them
    seq = [cmds[0].phase.value] + [b.phase.value for a, b in pairwise(cmds) if a.phase != b.phase]
    ph = log["/phase"]
    assert [r["phase"] for r in ph.records] == seq
    assert {"settle", "handover", "track", "hover"} <= set(seq)
    assert [r["previous"] for r in ph.records] == [None] + seq[:-1]
    # reference only in the slung-load phases, with the error estimate - reference
    ref = log["/reference"]
    slung = sum(1 for c in cmds if c.telemetry.get("load_ref_m") is not None)
    assert len(ref) == slung > 0
    est = log["/estimate"]
    idx = np.searchsorted(est.t_ns, ref.t_ns)
    np.testing.assert_allclose(ref.field("load_err_m"), est.field("load_pos_m")[idx] - ref.field("load_ref_m"),
                               rtol=0, atol=1e-15)
    cd = est.field("cable_dist_m")
    assert np.nanmax(np.abs(cd[-100:] - 0.5)) < 1e-3
    assert est.field("vehicle_ok").dtype == bool


def test_events_log_and_telemetry(flown):
    _, log, *_ = flown
    ev = log.events
    kinds = [(e["kind"], e["severity"]) for e in ev]
    assert ("failsafe", "error") in kinds and ("status_text", "warning") in kinds  # "warn" normalised
    assert ("operator", "info") in kinds and any(e["text"].startswith("[loud] ") for e in ev)
    assert sum(1 for e in ev if e["kind"] == "phase") == len(log["/phase"])
    levels = {r["message"]: r["level"] for r in log["/log"].records}
    assert levels["mocap lost for 0.5 s: land"] == 4 and levels["Landing detected"] == 3
    bat = log["/telemetry/battery"]
    np.testing.assert_array_equal(bat.field("voltage_v"), 15.9)
    assert log["/telemetry/vehicle"].records[0]["attitude_quat_wxyz_ned_frd"] == [0.0, 0.7071, 0.7071, 0.0]
    assert log["/telemetry/loop_summary"].records[0]["work_us"] == {"p50": 350.0, "p99": 1200.0}
    assert log["/telemetry/status_texts"].records[0]["note_s"] is None        # inf -> null
    stats = log["/flightlog/stats"].records[-1]
    assert stats["dropped"] == 0 and stats["written"] > 0


def test_metadata_round_trip(flown):
    _, log, _, _, meta, config = flown
    assert log.metadata["slung"] == json.loads(json.dumps(meta))
    assert log.metadata["slung"]["config"] == as_data(config)
    assert log.metadata["slung"]["config"]["gains"]["k_th"] == config.gains.k_th
    assert log.metadata["autopilot"] == {"version": "v1.17.0", "vendor": "bench"}
    v = log.metadata["slung"]["versions"]
    assert v["slung"] and v["mavsdk"] and v["python"]
    clk = log.metadata["slung"]["clock"]
    assert clk["log_time"] == "utc" and clk["flight_clock"] == "monotonic"
    names = [r["name"] for r in log["/metadata"].records]
    assert names == ["slung", "autopilot"]
    assert log["/metadata"].t_ns.tolist() == [9_000_000_000, 12_000_000_000]  # the flight clock back


def test_mcap_log_times_are_utc_and_the_messages_keep_the_flight_clock(flown):
    """What Foxglove and every MCAP tool read: log and publish times on the UNIX epoch (the day
    of the flight, not 1970), the flight clock in the messages' t_ns."""
    import time as _time

    from mcap.reader import make_reader

    path, log = flown[0], flown[1]
    off = log.log_minus_flight_ns
    assert off == log.metadata["slung"]["clock"]["log_minus_flight_ns"]
    with open(path, "rb") as fh:
        msgs = [(ch.topic, m.log_time, m.publish_time, json.loads(m.data)) for _, ch, m in make_reader(fh).iter_messages()]
    assert msgs
    # this log's flight clock starts at 9 s (a test clock): its UTC times are the wall clock's
    # at that monotonic time; a flight's t_ns is time.monotonic_ns(), so its log times are today
    mono_now, now = _time.monotonic_ns(), _time.time_ns()
    for topic, lt, pt, rec in msgs:
        assert lt == pt and abs(lt - (now - mono_now) - (lt - off)) < 10**9, (topic, lt)
        assert lt > 1_700_000_000 * 10**9, (topic, lt)  # not January 1970
        if isinstance(rec.get("t_ns"), int) and topic in ("/setpoint", "/phase", "/events", "/metadata"):
            assert lt - off == rec["t_ns"], topic
    assert log["/setpoint"].t_ns.tolist() == [r["t_ns"] for r in log["/setpoint"].records]


def test_viz_channels_are_decimated_and_z_up(flown):
    _, log, cmds, *_ = flown
    tf = log["/tf"]
    dt_ns = np.diff(tf.t_ns)
    assert dt_ns.min() >= 20_000_000 and len(tf) >= len(cmds) // 6   # 50 Hz of the 250 Hz ticks
    r = tf.records[-1]
    assert (r["parent_frame_id"], r["child_frame_id"]) == ("world", "vehicle")
    est = log["/estimate"]
    e = est.records[int(np.searchsorted(est.t_ns, tf.t_ns[-1]))]
    assert [r["translation"][k] for k in "xyz"] == e["vehicle_pos_meas_m"]       # what the tick flew on
    assert [r["rotation"][k] for k in "wxyz"] == e["vehicle_quat_wxyz"] == [1.0, 0.0, 0.0, 0.0]
    assert r["translation"]["z"] == pytest.approx(1.5, abs=1e-4)
    ents = {e["id"]: e for e in log["/scene"].records[-1]["entities"]}
    assert set(ents) == {"vehicle", "load", "cable", "load_reference"}
    cable = ents["cable"]["lines"][0]["points"]
    assert cable[0]["z"] - cable[1]["z"] == pytest.approx(0.5, abs=1e-3)      # vehicle above the load: z up
    paths = log["/path/reference"].records[-1]["poses"]
    assert 1 < len(paths) <= 300
    refs = {tuple(r["load_ref_m"]) for r in log["/reference"].records}
    assert all((p["position"]["x"], p["position"]["y"], p["position"]["z"]) in refs for p in paths)


def _stalling_stream():
    """A BytesIO whose writes block, once ``stall`` is set, until ``release`` is set."""
    class Stalling(io.BytesIO):
        def __init__(self):
            super().__init__()
            self.stall, self.release, self.stuck = threading.Event(), threading.Event(), threading.Event()

        def write(self, b):
            if self.stall.is_set() and not self.release.is_set():
                self.stuck.set()
                self.release.wait(60)
            return super().write(b)
    return Stalling()


def _cmd(k: int) -> Command:
    return Command(np.array([0.01 * k, 0.0, -0.02]), 0.5, Action.NONE, Phase.TRACK, "tracking",
                   {"t_s": k * 0.004, "phase": "track", "b_hat_n": 0.2, "load_ref_m": np.array([0.0, 0.0, 1.0])})


def test_scene_colours_stand_out_on_the_apps_light_and_dark_backgrounds(flown):
    """Every /scene marker (vehicle, load, cable, reference) differs from the 3D panel's
    backgrounds, Lichtblick's light #f4f4f5 and dark #15151a (theme palette, background.default),
    by a contrast ratio of at least 1.5 (WCAG's): a near-white cable (ratio 1.1 on the light one)
    could not be seen."""

    def luminance(r, g, b):
        lin = [c / 12.92 if c <= 0.04045 else ((c + 0.055) / 1.055) ** 2.4 for c in (r, g, b)]
        return 0.2126 * lin[0] + 0.7152 * lin[1] + 0.0722 * lin[2]

    def contrast(a, b):
        hi, lo = max(a, b), min(a, b)
        return (hi + 0.05) / (lo + 0.05)

    backdrops = [luminance(*(int(h[i:i + 2], 16) / 255 for i in (1, 3, 5))) for h in ("#f4f4f5", "#15151a")]
    _path, log, *_ = flown
    seen = {}
    for rec in log[S.TOPIC_SCENE].records:
        for ent in rec["entities"]:
            for kind in ("cubes", "spheres", "lines"):
                for prim in ent[kind]:
                    c = prim["color"]
                    seen[ent["id"]] = luminance(c["r"], c["g"], c["b"])
    assert set(seen) == {"vehicle", "load", "cable", "load_reference"}, seen
    for ent_id, lum in seen.items():
        assert all(contrast(lum, bg) >= 1.5 for bg in backdrops), (ent_id, [contrast(lum, bg) for bg in backdrops])


def test_stalled_disk_never_blocks_the_caller_and_drops_are_counted():
    stream = _stalling_stream()
    rec = FlightRecorder(stream, {"what": "stall test"}, queue_size=400, reserve=50, chunk_max_age_s=0.05,
                         poll_s=0.005, start_ns=0)
    status = VehicleStatus(armed=True, landed=False)
    try:
        for k in range(10):
            rec.tick(k * PERIOD_NS, _frames(k, 2 * k + 1, k * PERIOD_NS), status, _cmd(k), None, k * PERIOD_NS)
        stream.stall.set()
        assert stream.stuck.wait(30), "the writer thread never wrote (it flushes every 0.05 s)"
        # the writer thread is now blocked inside write(); the caller goes on
        depth0 = rec.stats()["queue_depth"]
        n_calls = 5000
        done = []

        def caller():
            for k in range(10, 10 + n_calls):
                rec.tick(k * PERIOD_NS, (), status, _cmd(k), None, k * PERIOD_NS)
                done.append(k)
            rec.event(n_calls * PERIOD_NS, "failsafe", "still recorded: events have a reserve", "error")
            rec.telemetry(n_calls * PERIOD_NS, "battery", {"voltage_v": 15.0})

        th = threading.Thread(target=caller)
        th.start()
        th.join(60)
        assert not th.is_alive() and len(done) == n_calls
        assert not stream.release.is_set() and stream.stuck.is_set()   # every call returned during the stall
        s = rec.stats()
        tick_room = 400 - 50 - depth0
        assert s["dropped"] == n_calls - tick_room
        assert s["queue_depth"] == 400 - 50 + 2                        # full of ticks + the event and telemetry
        assert s["enqueued"] == 10 + tick_room + 2
    finally:
        stream.release.set()
        rec.close(timeout_s=60)
    path_bytes = stream.getvalue()
    s = rec.stats()
    assert s["queue_depth"] == 0 and s["write_errors"] == 0
    log = _read_bytes(path_bytes)
    assert not log.truncated
    assert len(log["/tick"]) == 10 + 400 - 50 - depth0
    assert log["/flightlog/stats"].records[-1]["dropped"] == n_calls - (400 - 50 - depth0)
    assert [e["kind"] for e in log.events] == ["failsafe"]
    # a closed recorder drops and counts, never raises
    rec.tick(0, (), status, _cmd(0), None, 0)
    rec.event(0, "x", "y")
    assert rec.stats()["dropped"] == s["dropped"] + 2


_TMP_COUNTER = iter(range(10**9))


def _read_bytes(data: bytes):
    import tempfile
    import os
    fd, name = tempfile.mkstemp(suffix=f"_{next(_TMP_COUNTER)}.mcap")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        return read_log(name)
    finally:
        os.unlink(name)


def _recorded_ticks(n: int, what: str) -> bytes:
    """The bytes of a log of ``n`` ticks in 4 KiB chunks."""
    buf = io.BytesIO()
    status = VehicleStatus(armed=True, landed=False)
    with FlightRecorder(buf, {"what": what}, chunk_size_bytes=4096, start_ns=0) as rec:
        for k in range(n):
            rec.tick(k * PERIOD_NS, _frames(k, 2 * k + 1, k * PERIOD_NS), status, _cmd(k), None, k * PERIOD_NS)
    return buf.getvalue()


def test_truncated_file_reads_up_to_the_last_complete_record():
    full = _recorded_ticks(600, "cut test")
    whole = _read_bytes(full)
    assert not whole.truncated and len(whole["/tick"]) == 600
    prev = -1
    for cut in np.linspace(len(full) * 0.05, len(full) - 1, 25).astype(int):
        log = _read_bytes(full[:cut])
        assert log.truncated
        assert f"{cut} bytes on disk" in log.note and f"ends at byte {log.complete_bytes}" in log.note
        n = len(log["/tick"]) if "/tick" in log else 0
        assert n >= prev                                    # more bytes, never fewer messages
        prev = n
        if n:  # what was read is an exact prefix of the full log
            np.testing.assert_array_equal(log["/tick"].t_ns, whole["/tick"].t_ns[:n])
            assert log.end_ns <= whole.end_ns
    assert prev > 500                                       # a cut near the end loses one 4 KiB chunk at most
    with pytest.raises(ValueError, match="not an MCAP file"):
        _read_bytes(b"hello world, not a log")


def test_log_path_names_and_never_overwrites(tmp_path):
    now = dt.datetime(2026, 12, 16, 7, 30, 0, tzinfo=dt.UTC)
    p = log_path("bench", tmp_path / "flight_logs", now=now)
    assert p == tmp_path / "flight_logs" / "2026-12-16T07-30-00Z_bench.mcap"
    p.write_bytes(b"")
    p2 = log_path("bench", tmp_path / "flight_logs", now=now)
    assert p2.name == "2026-12-16T07-30-00Z_bench_2.mcap"
    assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d-\d\d-\d\dZ_fly\.mcap", log_path("fly", tmp_path).name)
    with pytest.raises(ValueError, match="log kind"):
        log_path("../etc", tmp_path)
    with pytest.raises(FileExistsError, match=re.escape(str(p))):   # never overwritten, and named
        FlightRecorder(p, {})


def test_bad_settings_name_the_field(tmp_path):
    with pytest.raises(ValueError, match="chunk_max_age_s"):
        FlightRecorder(tmp_path / "a.mcap", {}, chunk_max_age_s=2.0)
    with pytest.raises(ValueError, match="reserve"):
        FlightRecorder(tmp_path / "b.mcap", {}, queue_size=10, reserve=10)
    with pytest.raises(TypeError, match="metadata"):
        FlightRecorder(tmp_path / "c.mcap", [1, 2])


def test_schemas_reject_what_they_document_otherwise():
    """The schemas are not vacuous: a documented field of the wrong type, a missing required
    field or an unknown field of a closed schema fails validation."""
    sp = {"t_ns": 1, "sent_ns": 1, "rate_sp_frd_rad_s": [0.0, 0.0, 0.0], "thrust_norm": 0.5, "action": "none",
          "mocap_frame_number": 3, "mocap_capture_time_us": 4, "frames_in_tick": 1}
    v = _validator(S.SETPOINT)
    v.validate(sp)
    for bad in ({**sp, "thrust_norm": 1.5}, {**sp, "t_ns": 1.5}, {k: x for k, x in sp.items() if k != "sent_ns"},
                {**sp, "rate_sp_frd_rad_s": [0.0, 0.0]}, {**sp, "thrust": 0.5}):
        assert not v.is_valid(bad), bad
    bat = _validator(S.telemetry_schema("battery"))
    assert bat.is_valid({"t_ns": 1, "voltage_v": 15.0, "cells_v": [3.9, 3.9]})
    assert not bat.is_valid({"t_ns": 1, "voltage_v": "high"}) and not bat.is_valid({"voltage_v": 15.0})
    tf = _validator(S.FOXGLOVE_FRAME_TRANSFORM)
    assert not tf.is_valid({"timestamp": {"sec": 0, "nsec": 2_000_000_000}, "parent_frame_id": "world",
                            "child_frame_id": "vehicle", "translation": {"x": 0, "y": 0, "z": 0},
                            "rotation": {"x": 0, "y": 0, "z": 0, "w": 1}})


def test_tick_inputs_replay_the_flight_exactly(flown):
    """The log holds everything the loop body consumed: the recorded frames and statuses, fed
    to a fresh flight computer at the recorded tick times, give the recorded setpoints bit for bit."""
    _, log, cmds, frames, *_ = flown
    inputs = log.tick_inputs()
    assert len(inputs) == len(cmds)
    for got, want in zip(inputs[:60], frames[:60], strict=True):
        assert [f.frame.frame_number for f in got.frames] == [f.frame.frame_number for f in want]
        for g, w in zip(got.frames, want, strict=True):
            assert g.recv_ns == w.recv_ns and g.frame.capture_time_us == w.frame.capture_time_us
            for gb, wb in zip(g.frame.bodies, w.frame.bodies, strict=True):
                assert gb.role == wb.role and gb.tracked == wb.tracked
                np.testing.assert_array_equal(gb.pos_world_m + gb.quat_wxyz, wb.pos_world_m + wb.quat_wxyz)

    class Replayed(_Link):
        st = None

        def status(self):
            return self.st

    mission = mission_from_dict({"start": "hanging",
                                 "reference": {"kind": "hold", "position_m": [0.0, 0.0, 1.0], "duration_s": 1.0}})
    link = Replayed()
    loop = FlightLoop(FlightComputer(mission, FlightConfig()), link)
    out = []
    for ti in inputs:
        link.st = ti.status
        out.append(loop.tick(ti.t_ns, ti.frames))
    sp = log["/setpoint"]
    np.testing.assert_array_equal(np.array([c.rate_sp_frd_rad_s for c in out]), sp.field("rate_sp_frd_rad_s"))
    np.testing.assert_array_equal([c.thrust_norm for c in out], sp.field("thrust_norm"))
    assert [c.phase.value for c in out] == [c.phase.value for c in cmds]


def test_wait_mode_loses_nothing_when_the_caller_outruns_the_writer():
    buf = io.BytesIO()
    status = VehicleStatus(armed=True, landed=False)
    with FlightRecorder(buf, {}, queue_size=40, reserve=5, when_full="wait", start_ns=0) as rec:
        for k in range(1500):
            rec.tick(k * PERIOD_NS, _frames(k, 2 * k + 1, k * PERIOD_NS), status, _cmd(k), None, k * PERIOD_NS)
            if k % 100 == 0:
                rec.event(k * PERIOD_NS, "test", f"event {k}")
    s = rec.stats()
    assert s["dropped"] == 0 and s["queue_depth_max"] >= 35                 # it was full, and waited
    log = _read_bytes(buf.getvalue())
    np.testing.assert_array_equal(log["/tick"].t_ns, np.arange(1500) * PERIOD_NS)
    assert len(log.events) == 15
    with pytest.raises(ValueError, match="when_full"):
        FlightRecorder(io.BytesIO(), {}, when_full="block")


def test_selected_topics_and_streamed_records_match_the_full_read(tmp_path):
    """read_log(topics=..., on_record=...): only the chosen channels are decoded, handed over in
    file order instead of kept, with the same counts, times and truncation as a full read."""
    full = _recorded_ticks(300, "stream test")
    for data in (full, full[:len(full) * 2 // 3]):
        p = tmp_path / "x.mcap"
        p.write_bytes(data)
        whole = read_log(p)
        only = read_log(p, topics={"/tick"})
        assert set(only.channels) == {"/tick"} and only.channels["/tick"].records == whole["/tick"].records
        got = []
        streamed = read_log(p, topics={"/tick", "/setpoint"}, on_record=lambda t, ns, r, got=got: got.append((t, ns, r)))
        assert not streamed.channels
        for topic in ("/tick", "/setpoint"):
            mine = [(ns, r) for t, ns, r in got if t == topic]
            assert [r for _, r in mine] == whole[topic].records
            assert [ns for ns, _ in mine] == list(whole[topic].t_ns)
        for log in (only, streamed):
            assert (log.message_count, log.start_ns, log.end_ns, log.truncated) == \
                (whole.message_count, whole.start_ns, whole.end_ns, whole.truncated)
    (tmp_path / "empty.mcap").write_bytes(b"")
    with pytest.raises(ValueError, match="not an MCAP file"):
        read_log(tmp_path / "empty.mcap")
