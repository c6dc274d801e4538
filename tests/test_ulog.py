"""The small ULog reader (app.flightlog.ulog) on ULog files written here byte by byte, and
``slung review`` showing PX4's ULog beside the flight log."""

from __future__ import annotations

import json
import shutil
import struct
from pathlib import Path

import pytest
from fake_px4 import write_ulog

from app.flightlog.ulog import ULogError, find_ulogs, read_ulog, summary_lines

DATA = Path(__file__).parent / "data"


def _msg(kind: str, payload: bytes) -> bytes:
    return struct.pack("<HB", len(payload), ord(kind)) + payload


def _ulog(start_us: int = 1_000_000) -> bytes:
    out = b"ULog\x01\x12\x35" + bytes([1]) + struct.pack("<Q", start_us)
    out += _msg("B", bytes(8) + bytes(8) + struct.pack("<3Q", 0, 0, 0))
    for key, val in ((b"char[7] sys_name", b"PX4_SIM"), (b"char[3] ver_hw", b"SIT")):
        out += _msg("I", bytes([len(key)]) + key + val)
    key = b"int32_t time_ref_utc"
    out += _msg("I", bytes([len(key)]) + key + struct.pack("<i", 7))
    out += _msg("F", b"vec:float a;float b")
    out += _msg("F", b"vehicle_local_position:uint64_t timestamp;float x;float y;float z;vec[2] v;"
                     b"uint8_t[3] flags;bool ok;uint8_t[4] _padding0")
    out += _msg("A", struct.pack("<BH", 0, 3) + b"vehicle_local_position")
    out += _msg("A", struct.pack("<BH", 1, 4) + b"vehicle_local_position")
    for k in range(5):
        t = start_us + 100_000 * (k + 1)
        body = struct.pack("<HQfff4f3B?", 3, t, 0.1 * k, -0.2, -1.0 - 0.1 * k, 1, 2, 3, 4, 1, 2, 3, True) + bytes(4)
        out += _msg("D", body)
    # PX4's logger leaves the trailing padding out of the data message
    out += _msg("D", struct.pack("<HQfff4f3B?", 4, start_us + 50, 9, 9, 9, 0, 0, 0, 0, 0, 0, 0, False))
    out += _msg("L", struct.pack("<BQ", ord("4"), start_us + 200_000) + b"Preflight Fail: ekf2 missing data")
    out += _msg("C", struct.pack("<BHQ", ord("6"), 0, start_us + 300_000) + b"Armed by external command")
    out += _msg("O", struct.pack("<H", 12))
    return out


def test_reads_info_topics_nested_fields_messages_and_dropouts(tmp_path):
    p = tmp_path / "a.ulg"
    p.write_bytes(_ulog())
    u = read_ulog(p)
    assert u.version == 1 and u.start_us == 1_000_000
    assert u.info == {"sys_name": "PX4_SIM", "ver_hw": "SIT", "time_ref_utc": 7}
    assert u.topic_counts == {"vehicle_local_position": 6}
    s = u.series("vehicle_local_position")
    assert s["timestamp"] == [1_000_000 + 100_000 * (k + 1) for k in range(5)]
    assert s["x"] == pytest.approx([0.1 * k for k in range(5)], abs=1e-6)
    assert s["v[0].a"] == [1.0] * 5 and s["v[1].b"] == [4.0] * 5 and s["flags"] == [[1, 2, 3]] * 5
    assert s["ok"] == [True] * 5 and "_padding0" not in s
    assert u.series("vehicle_local_position", 1)["x"] == [9.0]  # its trailing padding left out
    assert [(m.level, m.text) for m in u.messages] == [("WARNING", "Preflight Fail: ekf2 missing data"),
                                                        ("INFO", "Armed by external command")]
    assert [m.text for m in u.warnings()] == ["Preflight Fail: ekf2 missing data"]
    assert (u.dropouts, u.dropout_ms) == (1, 12)
    assert u.duration_s == pytest.approx(0.5) and not u.truncated
    text = "\n".join(summary_lines(u))
    assert "PX4_SIM SIT" in text and "WARNING at    0.20 s: Preflight Fail" in text
    assert "6 data messages in 1 topics" in text and "height +1.00..+1.40 m" in text


def test_a_file_cut_short_is_read_to_its_last_whole_message(tmp_path):
    raw = _ulog()
    p = tmp_path / "cut.ulg"
    p.write_bytes(raw[:-3])  # inside the last (dropout) message
    u = read_ulog(p)
    assert u.truncated and u.dropouts == 0 and len(u.messages) == 2
    assert "ends early (truncated)" in summary_lines(u)[0]


def test_not_a_ulog_is_refused_by_name(tmp_path):
    p = tmp_path / "x.ulg"
    p.write_bytes(b"not a ulog at all")
    with pytest.raises(ULogError, match="not a ULog"):
        read_ulog(p)


def test_the_stand_in_px4s_ulog_reads(tmp_path):
    p = tmp_path / "f.ulg"
    write_ulog(p, 4_000_000, -9.81)
    u = read_ulog(p, topics=("sensor_test",))
    assert u.info["sys_name"] == "FakePX4" and u.series("sensor_test")["z"] == [pytest.approx(-9.81)]
    assert u.messages[0].text == "fake px4 stopped" and u.duration_s == pytest.approx(4.0)


def test_review_names_and_reads_the_ulog_beside_the_flight_log(tmp_path):
    """A run folder as ``slung bench --autopilot px4`` leaves it: the MCAP log, PX4's working
    folder px4/ with its ULog under log/. ``slung review`` shows the ULog after the review."""
    from helpers import run_cli

    run = tmp_path / "bench-hil-x"
    (run / "px4" / "log" / "2026-12-24").mkdir(parents=True)
    shutil.copy(DATA / "review_bench.mcap", run / "flight_fly.mcap")
    (run / "px4" / "log" / "2026-12-24" / "10_00_00.ulg").write_bytes(_ulog())
    assert find_ulogs(run / "flight_fly.mcap") == [run / "px4" / "log" / "2026-12-24" / "10_00_00.ulg"]
    out = tmp_path / "r.json"
    r = run_cli("review", str(run / "flight_fly.mcap"), "--json", str(out), timeout_s=240)
    assert r.returncode == 0, r.stderr
    assert f"PX4 ULog {run / 'px4' / 'log' / '2026-12-24' / '10_00_00.ulg'} (PX4_SIM SIT)" in r.stdout
    assert "PX4 WARNING at    0.20 s: Preflight Fail: ekf2 missing data" in r.stdout
    j = json.loads(out.read_text())["px4_ulogs"][0]
    assert j["duration_s"] == pytest.approx(0.5) and j["estimate_track"]["z_world_m"][0] == pytest.approx(1.0)
    assert j["estimate_track"]["x_world_m"][0] == pytest.approx(-0.2)  # world x is NED y (east)


def test_tracks_compared_on_the_logs_time_axis_aligned_on_arming_then_fitted():
    """PX4's track (its own clock) against the flight log's: shifted so the arming times meet,
    then the shift fitted within the search window; a 0.3 m offset in x shows as 0.3 m."""
    import numpy as np

    from app.flightlog.ulog import compare_tracks

    t = np.arange(0.0, 20.0, 0.01)
    circle = np.column_stack([np.cos(t), np.sin(t), np.full_like(t, 1.0)])
    px4_t = t + 100.0                     # PX4's clock: 100 s ahead
    log_t = t[::2]
    log_xyz = circle[::2]
    # the log's armed event 0.4 s after PX4's (the telemetry's delay)
    same = compare_tracks(px4_t, circle, 105.0, log_t, log_xyz, 5.4, search_s=1.0)
    assert same["arming_offset_s"] == pytest.approx(-99.6)
    assert same["offset_s"] == pytest.approx(-100.0, abs=0.006) and same["rms_m"] < 0.005
    unfit = compare_tracks(px4_t, circle, 105.0, log_t, log_xyz, 5.4)
    assert unfit["offset_s"] == pytest.approx(-99.6) and unfit["rms_m"] > 0.3  # 0.4 rad of the circle off
    moved = compare_tracks(px4_t, circle + [0.3, 0.0, 0.0], 105.0, log_t, log_xyz, 5.4, search_s=1.0,
                           window_s=(2.0, 18.0))
    assert moved["max_m"] == pytest.approx(0.3, abs=0.02) and moved["samples"] == pytest.approx(800, abs=2)
    assert compare_tracks(px4_t, circle, 105.0, log_t + 1000.0, log_xyz, 5.4) is None  # no overlap


def _ulog_of_track(ts_s, xyz_world, armed_s: tuple[float, float], clock_ahead_s: float) -> bytes:
    """A ULog whose vehicle_local_position is the world track ``xyz_world`` at ``ts_s`` (NED of
    the vision frame, PX4's clock ``clock_ahead_s`` ahead) and whose vehicle_status is armed
    over ``armed_s`` (the log's times)."""
    out = b"ULog\x01\x12\x35" + bytes([1]) + struct.pack("<Q", 0)
    out += _msg("B", bytes(8) + bytes(8) + struct.pack("<3Q", 0, 0, 0))
    out += _msg("F", b"vehicle_local_position:uint64_t timestamp;float x;float y;float z")
    out += _msg("F", b"vehicle_status:uint64_t timestamp;uint8_t arming_state;uint8_t[7] _padding0")
    out += _msg("A", struct.pack("<BH", 0, 1) + b"vehicle_local_position")
    out += _msg("A", struct.pack("<BH", 0, 2) + b"vehicle_status")
    def us(t: float) -> int:  # the log time on PX4's clock [us]
        return int(round((t + clock_ahead_s) * 1e6))

    for t, (x, y, z) in zip(ts_s, xyz_world, strict=True):
        out += _msg("D", struct.pack("<HQfff", 1, us(t), y, x, -z))  # world ENU -> NED
    for t in (armed_s[0] - 1.0, *[armed_s[0] + 0.5 * k for k in range(int((armed_s[1] - armed_s[0]) / 0.5) + 1)]):
        out += _msg("D", struct.pack("<HQB", 2, us(t), 2 if t >= armed_s[0] else 1) + bytes(7))
    return out


def test_review_draws_px4s_estimate_against_the_mocap_track(tmp_path, capsys):
    """PX4's estimate equal to the flight log's mocap track on a clock 100 s ahead, armed 0.6 s
    before the log's 'armed' event: the review fits the shift back (rms ~ 0) and draws both
    tracks in px4_estimate.png, listed in the report."""
    from app.cli import main
    from app.commands.review import _flight_log_vehicle_track
    from app.flightlog import read_log

    log = DATA / "review_bench.mcap"
    arm, lt, lp = _flight_log_vehicle_track(read_log(log))
    run = tmp_path / "bench-hil-x"
    (run / "px4" / "log").mkdir(parents=True)
    shutil.copy(log, run / "flight_fly.mcap")
    keep = [(t, p) for t, p in zip(lt, lp, strict=True) if all(v == v for v in p)][::4]
    (run / "px4" / "log" / "f.ulg").write_bytes(
        _ulog_of_track([t for t, _ in keep], [p for _, p in keep], (arm - 0.6, keep[-1][0]), 100.0))
    out = tmp_path / "fig"
    assert main(["review", str(run / "flight_fly.mcap"), "--out", str(out)]) == 0
    stdout = capsys.readouterr().out
    line = next(ln for ln in stdout.splitlines() if "PX4's estimate vs the flight log's mocap vehicle track" in ln)
    rms = float(line.split("rms ")[1].split(" m")[0])
    assert rms < 0.002, line
    png = out / "px4_estimate.png"
    assert png.stat().st_size > 10_000
    assert "<h3>px4_estimate</h3>" in (out / "report.html").read_text()  # embedded in the report
