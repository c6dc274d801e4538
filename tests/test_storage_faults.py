"""Storage faults never lie: a flight log whose disk fails in flight (full, read-only, an I/O
error) never stops the flight or the caller, says at once what failed, ends (where the disk
allows) with the recorder's record of what was lost, and everything downstream tells the truth:
the end-of-flight summary comes from the flight's own figures, ``slung review`` reports what the
log lacks, ``slung bench`` turns an unwritable run folder into lines, not tracebacks. Also: the
review survives ragged logs (a flapping vehicle, vectors of the wrong length, missing samples).

A full disk is a stream whose writes take what fits and then raise ENOSPC (as ``write(2)`` on a
full file system does), and, when the test runs as root and may mount, a real tmpfs of a few
hundred KiB (skipped with the reason otherwise). The bench's flight on a full tmpfs:
``tests/test_storage_faults_bench.py``."""

from __future__ import annotations

import dataclasses
import errno
import io
import json
import math
import os
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from app.commands import fly
from app.core.flight import Command, FlightComputer, VehicleStatus, make_flight_computer
from app.core.flight_config import FlightConfig
from app.core.mission import mission_from_dict
from slung_wire.mocap_types import BodySample, MocapFrame
from app.core.phases import Action, Phase
from app.flightlog import FlightRecorder, flight_metadata, log_path, read_log
from app.flightlog import review as R
from app.flightlog.writer import RESERVE_BYTES, storage_kind
from app.flightlog.summary import log_summary
from app.core.loop import FlightLoop, ReceivedFrame

REPO = Path(__file__).resolve().parents[1]
PERIOD_NS = 4_000_000
NAN4 = (math.nan,) * 4
HOLD = {"start": "hanging", "reference": {"kind": "hold", "position_m": [0.0, 0.0, 1.0], "duration_s": 1.0}}


# ------------------------------------------------------------------------------ disks and flights
class _Disk(io.BytesIO):
    """A disk that fills during the ``fill_at``-th big write (a chunk of the log, >= 5 kB): it
    takes ``take`` bytes of it (a short write), then raises ``OSError(err)`` for anything
    beyond that (``cap`` bytes from the start: a disk of that size). Bytes freed by a truncation
    can be written again, bytes written can be overwritten. ``cuttable=False``: a stream that
    cannot truncate or seek."""

    def __init__(self, fill_at: int = 3, take: int = 8_400, err: int = errno.ENOSPC, cuttable: bool = True,
                 cap: int | None = None):
        super().__init__()
        self.fill_at, self.take, self.err, self.cuttable, self.cap = fill_at, take, err, cuttable, cap
        self.big = 0

    def write(self, b):
        b = bytes(b)
        if self.cap is None:
            self.big += len(b) >= 5_000
            if self.big < self.fill_at:
                return super().write(b)
            self.cap = self.tell() + self.take
        room = self.cap - self.tell()
        if room <= 0 and b:
            raise OSError(self.err, os.strerror(self.err))
        return super().write(b[:room])

    def truncate(self, size=None):
        if not self.cuttable:
            raise io.UnsupportedOperation("truncate")
        return super().truncate(size)

    def seek(self, pos, whence=0):
        if not self.cuttable and (pos, whence) != (0, 0):
            raise io.UnsupportedOperation("seek")
        return super().seek(pos, whence)


class _Link:
    def __init__(self, armed=True, landed=False):
        self.armed, self.landed = armed, landed

    def status(self):
        return VehicleStatus(armed=self.armed, landed=self.landed, attitude_quat_wxyz=(1.0, 0.0, 0.0, 0.0))

    def send_setpoint(self, *a):
        pass

    def request_action(self, *a):
        pass


def _frames(k: int, t_ns: int):
    """Two frames per tick: a vehicle hovering with the load hanging 0.5 m below."""
    out = []
    for j in range(2):
        cap_us = (t_ns - PERIOD_NS + j * PERIOD_NS // 2) // 1000
        out.append(ReceivedFrame(MocapFrame(2 * k + j + 1, cap_us, 0, (
            BodySample("vehicle", (0.0, 0.0, 1.5), (1.0, 0.0, 0.0, 0.0), 0.5, True),
            BodySample("load", (0.001 * math.sin(0.01 * k), 0.0, 1.0), NAN4, 0.7, True))), t_ns - 1000 * (1 - j)))
    return out


def _fly(rec, n_ticks: int = 900, after_tick=None) -> None:
    """The real loop body (FlightComputer, hanging start, a 1 s hold: settle, hand-over, track,
    hover) for ``n_ticks`` into ``rec``."""
    loop = FlightLoop(FlightComputer(mission_from_dict(HOLD), FlightConfig()), _Link(), rec)
    for k in range(n_ticks):
        t = 10_000_000_000 + k * PERIOD_NS
        loop.tick(t, _frames(k, t))
        if k % 50 == 0:
            rec.telemetry(t, "battery", {"voltage_v": 15.9, "remaining_pct": 80.0})
        if after_tick is not None:
            after_tick(k)


def _recorder(stream, **kw) -> FlightRecorder:
    kw.setdefault("chunk_size_bytes", 64 * 1024)  # chunks of about 9 kB on disk (zstd), one per 0.5 s
    return FlightRecorder(stream, flight_metadata(FlightConfig(), None), start_ns=9_000_000_000, when_full="wait", **kw)


def _as_file(tmp_path: Path, data: bytes, name: str = "log.mcap") -> Path:
    p = tmp_path / name
    p.write_bytes(data)
    return p


@pytest.fixture(scope="module")
def healthy(tmp_path_factory):
    """The same flight on a disk with room: its bytes and the recorder."""
    buf = io.BytesIO()
    rec = _recorder(buf)
    _fly(rec)
    rec.close()
    p = tmp_path_factory.mktemp("healthy") / "healthy.mcap"
    p.write_bytes(buf.getvalue())
    return p, rec


@pytest.fixture(scope="module")
def disk_full(tmp_path_factory):
    """The flight on a disk that fills during its third chunk, about 0.5 s into the flight:
    (path of the file, recorder, disk)."""
    disk = _Disk()
    rec = _recorder(disk)
    _fly(rec)
    rec.close()
    p = tmp_path_factory.mktemp("full") / "full.mcap"
    p.write_bytes(disk.getvalue())
    return p, rec, disk


# ------------------------------------------------------------------------------ the writer
def test_a_full_disk_stops_the_file_not_the_flight_and_the_log_ends_with_what_was_lost(disk_full, healthy):
    path, rec, disk = disk_full
    s = rec.stats()
    assert rec.finished and len(disk.getvalue()) <= disk.cap
    pb = rec.storage_problem()
    assert pb["kind"] == "disk full" and pb["errno"] == errno.ENOSPC and "No space left on device" in pb["error"]
    assert 0.0 < pb["after_s"] < 2.0                          # it failed early in the flight
    assert s["write_errors"] == 1 and s["lost"] > 0 and s["dropped"] == 0
    # the file reads back, with the mcap package's own reader too, and holds exactly what the
    # recorder says reached the disk: a prefix of the flight
    log = read_log(path)
    assert log.truncated and log.loss is not None and log.loss["state"] == "closed"
    assert log.message_count == s["on_disk"] == log.loss["messages_on_disk"]
    assert log.loss["messages_lost"] == s["lost"] and log.loss["kind"] == "disk full"
    with open(path, "rb") as f:
        assert sum(1 for _ in make_reader(f).iter_messages()) == s["on_disk"]
    whole = read_log(healthy[0])
    n = len(log["/tick"])
    assert 0 < n < len(whole["/tick"]) and np.array_equal(log["/tick"].t_ns, whole["/tick"].t_ns[:n])
    # nothing is lost in the count: what is on disk and what was lost is what the healthy flight wrote
    # (give or take the recorder's own once-a-second reports)
    assert abs(s["on_disk"] + s["lost"] - healthy[1].stats()["written"]) <= 10
    # the note says what happened, never "a crash or kill?"
    assert log.note.startswith(f"log incomplete: disk full after {pb['after_s']:.1f} s of flight"), log.note
    assert "crash" not in log.note and "the flight went on to 3.6 s (its last phase: hover)" in log.note
    assert rec.log_note().startswith("log incomplete: disk full after") and "messages lost" in rec.log_note()
    assert "the log says so at its end" in rec.log_note()


class _RoomForTheChunkOnly(io.BytesIO):
    """A disk that fills right after the ``fill_at``-th big write (a chunk record, >= 5 kB): the
    chunk goes in whole, the message indexes written after it do not. Bytes freed by a
    truncation can be written again."""

    def __init__(self, fill_at: int = 3):
        super().__init__()
        self.fill_at, self.big, self.cap = fill_at, 0, None

    def write(self, b):
        b = bytes(b)
        if self.cap is not None and b and self.tell() + len(b) > self.cap:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        n = super().write(b)
        if len(b) >= 5_000:
            self.big += 1
            if self.big == self.fill_at:
                self.cap = self.tell()
        return n


def test_a_disk_that_fills_between_a_chunk_and_its_indexes_holds_what_the_record_says(tmp_path):
    """The stock MCAP writer writes a chunk and then its message indexes, and forgets the chunk's
    messages only after both: a disk full in between left the chunk in the file while the
    record counted its messages as lost (1952 messages read back, 1848 said to be on disk). The
    chunk is cut off with its indexes: the file holds exactly what the record says."""
    disk = _RoomForTheChunkOnly()
    rec = _recorder(disk)
    _fly(rec)
    rec.close()
    assert disk.cap is not None and rec.storage_problem()["kind"] == "disk full"
    path = _as_file(tmp_path, disk.getvalue())
    log = read_log(path)
    s = rec.stats()
    assert log.loss is not None and log.loss["state"] == "closed"
    assert log.message_count == s["on_disk"] == log.loss["messages_on_disk"] > 0
    with open(path, "rb") as f:
        assert sum(1 for _ in make_reader(f).iter_messages()) == s["on_disk"]


def test_the_flights_own_figures_are_those_of_the_whole_flight_whatever_the_disk(disk_full, healthy):
    full, ok = disk_full[1].flight_figures(), healthy[1].flight_figures()
    assert full == ok                                          # every tick, on disk or not
    assert [p["phase"] for p in ok["phases"]] == ["preflight", "settle", "handover", "track", "hover"]
    assert ok["duration_s"] == pytest.approx(899 * PERIOD_NS * 1e-9) and ok["recorded_ticks"] == 900
    # on a healthy log they are what the log itself says (what slung fly printed before, read back)
    back = log_summary(healthy[0])
    for k in ("rms_err_m", "max_err_m", "min_tension_n", "bhat_final_n"):
        assert ok[k] == back[k], k
    assert ok.get("drag_v_final_n_s_m") == back.get("drag_v_final_n_s_m")  # (one accumulator for both)
    assert "drag_vz_final_n_s_m" in ok and ok["drag_vz_final_n_s_m"] == back["drag_vz_final_n_s_m"]
    assert [(p["phase"], p["reason"]) for p in ok["phases"]] == [(p["phase"], p["reason"]) for p in back["phases"]]
    assert [p["t_s"] for p in ok["phases"]] == pytest.approx([p["t_s"] for p in back["phases"]], abs=1e-12)
    # and the recorder's record at the end of the cut log carries them
    assert read_log(disk_full[0]).loss["flight"]["duration_s"] == pytest.approx(ok["duration_s"])


def test_the_caller_never_waits_on_a_failed_disk():
    """Real-time mode (drop): after the failure the writer keeps taking the queue, so nothing
    is dropped even when the caller runs flat out."""
    disk = _Disk(fill_at=1)
    rec = FlightRecorder(disk, {"what": "drop mode"}, chunk_size_bytes=64 * 1024, start_ns=0)
    status = VehicleStatus(armed=True, landed=False)
    cmd = Command(np.zeros(3), 0.5, Action.NONE, Phase.TRACK, "tracking",
                  {"b_hat_n": 0.1, "load_ref_m": np.array([0.0, 0.0, 1.0]), "tension_est_n": 1.4})
    for k in range(3000):
        rec.tick(k * PERIOD_NS, _frames(k, k * PERIOD_NS), status, cmd, None, k * PERIOD_NS)
        if k % 500 == 0:
            threading.Event().wait(0.05)  # room for the writer thread
    rec.close(timeout_s=60)
    s = rec.stats()
    assert rec.storage_problem() is not None and s["queue_depth"] == 0
    assert rec.flight_figures()["recorded_ticks"] + s["dropped"] == 3000
    assert rec.flight_figures()["bhat_final_n"] == 0.1


def test_a_kill_after_the_failure_leaves_the_first_record(tmp_path):
    """The record written at the failure itself: a log cut there (the app killed before close)
    still says what failed, and that how the flight went on is not known."""
    disk = _Disk()
    rec = _recorder(disk)
    _fly(rec, 600)
    log = None
    for _ in range(200):  # the writer thread meets the full disk, and records it, on its own time
        if rec.storage_problem() is not None:
            log = read_log(_as_file(tmp_path, disk.getvalue()))
            if log.loss is not None:
                break
        threading.Event().wait(0.05)
    rec.close()
    assert log.loss is not None and log.loss["state"] == "stopped" and log.truncated
    assert log.note.startswith("log incomplete: disk full after") and "at least" in log.note
    assert "how the flight went on is not known" in log.note
    text = R.format_summary(R.summarize(log))
    assert "what the log lacks" in text and "how the flight went on is not known" in text


def test_a_disk_that_cannot_be_cut_back_leaves_no_record_and_review_says_it_cannot_know_more(tmp_path):
    """A stream that cannot truncate: a record cut short stays at the end, nothing may follow it;
    the log says it stops early without a record, and that what came after is not known."""
    disk = _Disk(cuttable=False)
    rec = _recorder(disk)
    _fly(rec)
    rec.close()
    assert rec.storage_problem()["kind"] == "disk full"
    assert "the disk took not even the record of it" in rec.log_note()
    p = _as_file(tmp_path, disk.getvalue())
    log = read_log(p)
    assert log.truncated and log.loss is None
    assert log.note.startswith("truncated log (it stops early and the recorder left no record of why")
    assert "what came after is not known" in log.note and "crash or kill?" not in log.note
    s = R.summarize(log)
    text = R.format_summary(s)
    assert "holds no record of why, so what came after is not known" in text
    assert "recorder" not in s or s["recorder"]["last_report_s"] is not None
    r = subprocess.run([sys.executable, "-m", "app.cli", "review", str(p)], capture_output=True, text=True,
                       timeout=120, cwd=REPO)
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    assert "NOTE: truncated log (it stops early" in r.stdout


@pytest.mark.parametrize("err, kind", [(errno.EROFS, "log folder read-only"), (errno.EIO, "disk I/O error"),
                                       (errno.EDQUOT, "disk quota exceeded")])
def test_read_only_and_io_errors_are_named(tmp_path, err, kind):
    disk = _Disk(fill_at=2, err=err)
    rec = _recorder(disk)
    _fly(rec, 400)
    rec.close()
    assert rec.storage_problem()["kind"] == kind == storage_kind(OSError(err, ""))
    assert rec.log_note().startswith(f"log incomplete: {kind} after")
    log = read_log(_as_file(tmp_path, disk.getvalue()))
    assert log.loss["kind"] == kind and log.note.startswith(f"log incomplete: {kind}")


def test_a_disk_that_takes_nothing_refuses_the_log():
    with pytest.raises(OSError) as e:
        _recorder(_Disk(cap=0))
    assert e.value.errno == errno.ENOSPC
    with pytest.raises(OSError):
        _recorder(_Disk(cap=100))  # room for the header, not for the configuration


# ------------------------------------------------------------------------------ a real full disk
@pytest.fixture
def tmpfs(tmp_path):
    """A fresh tmpfs (root only; skipped with the reason when mounting is not permitted);
    ``tmpfs(size)`` mounts it and returns its folder; unmounted at teardown."""
    mounted = []

    def mount(size: str) -> Path:
        d = tmp_path / f"tmpfs{len(mounted)}"
        d.mkdir()
        if os.geteuid() != 0:
            pytest.skip("a real full disk needs a tmpfs: mount needs root")
        r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(d)], capture_output=True,
                           text=True, timeout=30)
        if r.returncode != 0:
            pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip() or r.returncode}")
        mounted.append(d)
        return d

    yield mount
    for d in mounted:
        if subprocess.run(["umount", str(d)], capture_output=True, timeout=30).returncode != 0:
            subprocess.run(["umount", "-l", str(d)], capture_output=True, timeout=30)


def test_a_real_full_disk_ends_the_log_with_its_record_in_the_room_kept(tmpfs):
    d = tmpfs("256k")
    p = log_path("fly", d)
    rec = _recorder(p)
    assert len(os.listdir(d)) == 1                              # the reserve is a file without a name
    _fly(rec, 1500)
    rec.close()
    pb = rec.storage_problem()
    assert pb is not None and pb["kind"] == "disk full" and pb["errno"] == errno.ENOSPC
    assert os.listdir(d) == [p.name]                            # nothing left behind
    log = read_log(p)
    assert log.loss is not None and log.loss["state"] == "closed"
    assert log.message_count == rec.stats()["on_disk"] and log.loss["messages_lost"] == rec.stats()["lost"] > 0
    assert log.loss["flight"]["duration_s"] == pytest.approx(1499 * PERIOD_NS * 1e-9)
    assert log.duration_s < log.loss["flight"]["duration_s"]
    text = R.format_summary(R.summarize(log))
    assert "what the log lacks (the recorder's record): disk full after" in text
    assert "lost after the disk failed" in text and "0 write errors" not in text


def test_a_disk_without_room_for_the_reserve_refuses_the_log_and_leaves_no_file(tmpfs):
    d = tmpfs("256k")
    filler = d / "filler"
    with open(filler, "wb", buffering=0) as f:
        try:
            while f.write(b"\0" * 4096):
                pass
        except OSError:
            pass
    os.truncate(filler, os.path.getsize(filler) - RESERVE_BYTES // 2)
    with pytest.raises(OSError) as e:
        _recorder(log_path("fly", d))
    assert e.value.errno == errno.ENOSPC
    assert os.listdir(d) == ["filler"]


# ------------------------------------------------------------------------------ slung fly's summary
def test_the_fly_summary_comes_from_the_flight_not_from_the_disk(disk_full, healthy):
    from app.runtime.app import FlightOutcome

    out = FlightOutcome(True, 0, "hover", "mission completed", (), {"run_s": 3.596, "overruns": 0})
    s = fly.flight_summary(out, disk_full[1])
    text = fly.format_summary(s)
    assert text.startswith("mission COMPLETED")
    assert "  flight time: 3.6 s" in text and "  b_hat final: " in text and "  tracking rms error: " in text
    assert "track" in text and "hover" in text                  # the phases after the disk filled
    assert "  note: log incomplete: disk full after" in text and "messages lost" in text
    assert s["log_problem"]["kind"] == "disk full" and s["recorder"]["lost"] > 0 and "crash" not in text
    named = fly.format_summary({**s, "log_path": "x.mcap"})
    assert named.endswith("flight log: x.mcap (INCOMPLETE: see the note above)")
    ok = fly.flight_summary(out, healthy[1])
    assert "log_note" not in ok and "log_problem" not in ok
    assert {k: ok[k] for k in ("rms_err_m", "max_err_m", "bhat_final_n")} == \
        {k: s[k] for k in ("rms_err_m", "max_err_m", "bhat_final_n")}


def test_the_status_line_says_the_log_stopped():
    line = {"t_s": 1.0, "phase": "track", "load_err_m": 0.01, "link": "armed OFFBOARD IN_AIR"}
    assert " LOG " not in fly.format_status(line)
    assert fly.format_status({**line, "log": "STOPPED: disk full"}).endswith("LOG STOPPED: disk full")


def test_the_app_tells_the_operator_once_and_flies_on():
    from app.runtime.app import FlightApp

    class Rec:
        path = Path("/logs/x.mcap")
        problem = None

        def storage_problem(self):
            return self.problem

    told_lines, rec = [], Rec()
    app = FlightApp(mission_from_dict(HOLD), FlightConfig(), recorder=rec, on_reason=told_lines.append)
    told = set()
    app._tell_log_problem(told, 5_000_000_000)
    assert told_lines == []
    rec.problem = {"kind": "disk full", "error": "No space left on device (errno 28, ENOSPC)", "errno": 28,
                   "t_ns": 9_600_000_000, "after_s": 4.0}
    for _ in range(3):
        app._tell_log_problem(told, 5_000_000_000)
    assert len(told_lines) == 1
    assert told_lines[0].startswith("FLIGHT LOG STOPPED: disk full at t = 4.6 s (No space left on device")
    assert "/logs" in told_lines[0] and "the flight goes on" in told_lines[0]


# ------------------------------------------------------------------------------ review of ragged logs
def _flapping_bare_log(path: Path, n_ticks: int) -> None:
    """A bare vehicle on the floor whose mocap tracking flaps every three frames: it never gets
    a reference, so ``vehicle_ref_m`` is null in every tick."""
    cfg = dataclasses.replace(FlightConfig(), has_load=False)
    mission = mission_from_dict({"start": "floor",
                                 "reference": {"kind": "hold", "position_m": [0.0, 0.0, 1.0], "duration_s": 2.0}})
    with FlightRecorder(path, flight_metadata(cfg, mission), start_ns=0) as rec:
        loop = FlightLoop(make_flight_computer(mission, cfg), _Link(armed=False, landed=True), rec)
        for k in range(n_ticks):
            t = 1_000_000_000 + k * PERIOD_NS
            up = (k // 3) % 2 == 0
            f = MocapFrame(k + 1, t // 1000, 0, (BodySample("vehicle", (0.0, 0.0, 0.1) if up else (math.nan,) * 3,
                                                            (1.0, 0.0, 0.0, 0.0) if up else NAN4, 0.5, up),))
            loop.tick(t, [ReceivedFrame(f, t)])


def _ragged_log(path: Path) -> int:
    """Ticks whose messages lack fields or hold the wrong thing (vectors of two, null, strings),
    mocap frames with a body missing, estimates only every other tick; returns the number of
    ticks with a good vehicle reference in TRACK."""
    cfg = dataclasses.replace(FlightConfig(), has_load=False)
    status = VehicleStatus(armed=True, landed=False, attitude_quat_wxyz=(1.0, 0.0, 0.0, 0.0))
    est_src = FlightComputer(mission_from_dict(HOLD), FlightConfig())
    est_src.step(0.0, [f.frame for f in _frames(0, PERIOD_NS)], status, False)
    est = est_src.last_estimate
    good = 0
    with FlightRecorder(path, flight_metadata(cfg, None), start_ns=0) as rec:
        for k in range(301):
            t = 1_000_000_000 + k * PERIOD_NS
            phase = Phase.TAKEOFF if k < 100 else Phase.TRACK
            ref = ([0.0, 0.0, 1.0] if k % 5 else [0.0, 1.0]) if k % 7 else None
            good += phase == Phase.TRACK and ref is not None and len(ref) == 3
            tel = {"b_hat_n": "n/a" if k % 11 == 0 else 0.1, "thrust_n": [1.0, 2.0] if k % 13 == 0 else 14.0,
                   "tension_est_n": None, "vehicle_ref_m": ref}
            if k % 3:
                tel["vehicle_pos_est_m"] = [0.0, 0.01, 1.0] if k % 4 else [0.0, None, 1.0]
            bodies = (BodySample("vehicle", (0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0), 0.5, True),) + (
                (BodySample("load", (0.0, 0.0, 0.5), NAN4, math.nan, bool(k % 2)),) if k % 3 else ())
            frames = [ReceivedFrame(MocapFrame(k + 1, t // 1000, 0, bodies), t)]
            cmd = Command(np.zeros(3), 0.5, Action.NONE, phase, "ragged", tel)
            rec.tick(t, frames, status, cmd, est if k % 2 else None, t)
            if k % 40 == 0:
                rec.telemetry(t, "battery", {"voltage_v": None if k % 80 else 15.0, "remaining_pct": "?"})
                rec.telemetry(t, "loop", {"max_late_ms": None if k % 80 else [1, 2], "overruns": 0})
                rec.telemetry(t, "mocap_clock", {"capture_clock_offset_s": "x"})
    return good


@pytest.mark.parametrize("which", ["flapping", "ragged"])
def test_review_survives_a_flapping_vehicle_and_ragged_channels(tmp_path, which):
    p = tmp_path / f"{which}.mcap"
    if which == "flapping":
        _flapping_bare_log(p, 100)  # 100 ticks: not a multiple of 3 (the vehicle_ref_m shape error)
        good = 0
    else:
        good = _ragged_log(p)
    log = read_log(p)
    assert not log.truncated
    d = R.figure_data(log)
    s = R.summarize(log)
    text = R.format_summary(s)
    assert text.startswith(f"flight log {which}.mcap")
    # one value per message in every series of a channel: the arrays line up with their times
    for group in ("estimate", "controller", "setpoint", "reference", "mocap"):
        g = d.get(group)
        for k, v in (g or {}).items():
            if isinstance(v, np.ndarray) and k != "t_s":
                assert v.shape[0] == g["t_s"].shape[0], (group, k)
    for body in d["mocap"]["bodies"].values():
        assert body["tracked"].shape == body["residual_mm"].shape == d["mocap"]["t_s"].shape
    if which == "flapping":
        assert "vehicle_reference" not in d and s["vehicle_tracking"] == []
        assert "(no vehicle reference in the log)" in text
    else:
        row = next(t for t in s["vehicle_tracking"] if t["phase"] == "track")
        # rows with a good reference and a position that is a whole 3-vector
        assert 0 < row["samples"] <= good
        assert d["mocap"]["bodies"]["load"]["tracked"].mean() < d["mocap"]["bodies"]["vehicle"]["tracked"].mean()
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "app.cli", "review", str(p), "--out", str(out), "--json",
                        str(tmp_path / "r.json"), "--csv", str(tmp_path / "csv")], capture_output=True, text=True,
                       timeout=240, cwd=REPO)
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    assert (out / "report.html").is_file() and sorted(x.name for x in out.glob("*.png")) == \
        sorted(f"{n}.png" for n in R.FIGURES)
    json.loads((tmp_path / "r.json").read_text())


def test_review_of_a_disk_full_log_reports_what_was_lost(disk_full):
    path = disk_full[0]
    s = R.summarize(read_log(path))
    assert s["loss"]["kind"] == "disk full" and s["recorder"]["lost"] == disk_full[1].stats()["lost"]
    assert [p["phase"] for p in s["loss"]["phases_after_log"]] == ["handover", "track", "hover"]
    text = R.format_summary(s)
    assert "what the log lacks (the recorder's record): disk full after" in text
    assert "the flight lasted 3.6 s (first tick to last)" in text
    assert f"{disk_full[1].stats()['lost']} lost after the disk failed" in text and "0 write errors" not in text
    r = subprocess.run([sys.executable, "-m", "app.cli", "review", str(path)], capture_output=True, text=True,
                       timeout=120, cwd=REPO)
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    assert "NOTE: log incomplete: disk full after" in r.stdout


# ------------------------------------------------------------------------------ slung bench
class _FakeBench:
    def __init__(self, run_dir: Path):
        self.run_dir = run_dir
        self.stats_path = run_dir / "sim_stats.json"
        self.children = []

    def flight_logs(self):
        return sorted(self.run_dir.glob("*.mcap"))


@pytest.mark.parametrize("content, why", [(None, "sim_stats.json was not written"), ("", "sim_stats.json is empty"),
                                          ('{"physics": {"deadline_misses": 3', "sim_stats.json is not complete JSON"),
                                          ("[1, 2]", "sim_stats.json holds no figures")])
def test_bench_says_in_one_line_when_the_simulators_figures_are_missing_or_cut(tmp_path, content, why):
    from app.commands.bench import _summary_lines

    b = _FakeBench(tmp_path)
    if content is not None:
        b.stats_path.write_text(content)
    lines = _summary_lines(b)
    assert lines[0].startswith(f"bench: the simulator's figures are not available: {why}"), lines
    assert lines[-1].startswith("bench: STORAGE: ") and why in lines[-1]
    b.stats_path.write_text(json.dumps({"sim_time_s": 50.0, "physics": {"deadline_misses": 0, "deadline_miss_pct": 0.0},
                                        "setpoints": {"count": "many"}}))
    lines = _summary_lines(b)
    assert lines[0].startswith("bench: simulator 50.0 s, deadline misses 0")
    assert not lines[-1].startswith("bench: STORAGE")


def test_bench_names_a_flight_log_that_stops_early(tmp_path, disk_full, healthy):
    from app.commands.bench import _summary_lines

    b = _FakeBench(tmp_path)
    b.stats_path.write_text("{}")
    (tmp_path / "a_fly.mcap").write_bytes(healthy[0].read_bytes())
    (tmp_path / "b_fly.mcap").write_bytes(disk_full[0].read_bytes())
    lines = _summary_lines(b)
    after = disk_full[1].storage_problem()["after_s"]
    assert f"bench: flight log {tmp_path / 'a_fly.mcap'}" in lines
    assert f"bench: flight log {tmp_path / 'b_fly.mcap'} (INCOMPLETE: disk full after {after:.1f} s of flight)" in lines
    assert lines[-1].startswith(f"bench: STORAGE: the flight log stops early (disk full after {after:.1f} s of flight, "
                                f"{disk_full[1].stats()['lost']} messages lost)")
    assert lines[-1].endswith("the mission's outcome above is the app's own")


def test_bench_output_copy_on_a_full_disk_stops_and_the_output_is_still_read(tmp_path):
    """A process's ``sim.log`` on a full disk (``/dev/full``: every write fails with ENOSPC):
    the rig's reader stops copying (``copy_error``, no traceback) and reads the output to the
    end (no full pipe blocks the process); the bench names it in one line."""
    from app.commands.bench import _copy_failures
    from sim.bench.rig import Child

    if not os.path.exists("/dev/full"):
        pytest.skip("no /dev/full on this system")
    proc = subprocess.Popen([sys.executable, "-c", "import sys\nfor i in range(20000): print(i)\n"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    child = Child("sim", proc, log_path=Path("/dev/full"))
    bench = _FakeBench(tmp_path)
    bench.children.append(child)
    child.start_reader()
    assert proc.wait(60) == 0
    child._reader.join(30.0)
    assert not child._reader.is_alive()
    assert child.copy_error is not None and child.copy_error.errno == errno.ENOSPC
    assert _copy_failures(bench) == ["full stops early (disk full)"]
    assert child.lines[-1] == "19999" and len(child.lines) == 20000
