"""The bench flown with its run folder on a disk that fills in flight (a 1 MiB tmpfs; needs root
to mount it, skipped with the reason otherwise): the flight goes on to the mission's own end and
exit code, the operator is told at once, nothing prints a traceback, the summary is the whole
flight's (its flight time, not the log's), and ``slung review`` of the cut log says what it lacks.

The bare example with a 2 s hold (about 15 s of flight; the log fills 2-4 s into it), so that
the test stays under a minute. The writer's disk-full paths one by one:
``tests/test_storage_faults.py``."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import psutil
import pytest

from app.flightlog import read_log

pytestmark = [pytest.mark.realtime, pytest.mark.timeout(240), pytest.mark.extended]  # the campaign's log_disk_full

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "sim" / "scenarios" / "examples" / "hover-bare.toml"


@pytest.fixture
def full_disk(tmp_path):
    """A 1 MiB tmpfs, unmounted at the end."""
    d = tmp_path / "disk"
    d.mkdir()
    if os.geteuid() != 0:
        pytest.skip("a disk that fills needs a tmpfs: mount needs root")
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(d)], capture_output=True, text=True,
                       timeout=30)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip() or r.returncode}")
    try:
        yield d
    finally:
        if subprocess.run(["umount", str(d)], capture_output=True, timeout=30).returncode != 0:
            subprocess.run(["umount", "-l", str(d)], capture_output=True, timeout=30)


def test_bench_on_a_disk_that_fills_flies_on_and_tells_the_truth(tmp_path, full_disk, cli_process):
    text = EXAMPLE.read_text()
    assert text.count("duration_s = 8.0") == 1
    mission = tmp_path / EXAMPLE.name
    mission.write_text(text.replace("duration_s = 8.0", "duration_s = 2.0"))
    p = cli_process("bench", str(mission), "--log-dir", str(full_disk), log_name="bench.txt")
    rc = p.wait(180)
    out = p.text()
    assert "Traceback" not in out, out[-6000:]
    # the exit code is the mission's own outcome, whatever the disk did
    m = re.search(r"^mission (COMPLETED|NOT completed)", out, re.M)
    assert m, out[-4000:]
    if m.group(1) != "COMPLETED":
        miss = re.findall(r"deadline misses \d+ \(([\d.]+) %\)", out)
        if miss and float(miss[-1]) > 2.0:
            pytest.skip(f"the flight did not complete on a swamped machine (the simulator missed {miss[-1]} % of "
                        "its deadlines)")
    assert rc == (0 if m.group(1) == "COMPLETED" else 1), (rc, out[-4000:])
    # the operator was told in flight, on the console and in the status line
    told = re.search(r"slung fly: FLIGHT LOG STOPPED: disk full at t = ([\d.]+) s \(No space left on device", out)
    assert told, out[-6000:]
    assert "the flight goes on unrecorded" in out and "LOG STOPPED: disk full" in out
    assert out.index(told.group(0)) < out.index(m.group(0))    # before the end, not in the summary
    # the summary is the flight's own: its flight time, not the log's; a truthful note
    flight_s = float(re.search(r"^  flight time: ([\d.]+) s", out, re.M).group(1))
    logs = list(full_disk.glob("bench-*/*.mcap"))
    assert len(logs) == 1
    log = read_log(logs[0])
    ticks = log["/tick"].t_ns
    on_disk_s = (int(ticks[-1]) - int(ticks[0])) * 1e-9 if len(ticks) else 0.0
    assert flight_s > on_disk_s + 5.0, (flight_s, on_disk_s)
    assert re.search(r"^  note: log incomplete: disk full after [\d.]+ s, \d+ messages lost", out, re.M), out[-3000:]
    assert "crash or kill" not in out and f"flight log: {logs[0]} (INCOMPLETE: see the note above)" in out
    for ph in ("takeoff", "track", "land", "done"):             # every phase, those after the disk filled too
        assert re.search(rf"\d+\.\d+ s  {ph}\b", out), ph
    assert f"bench: flight log {logs[0]} (INCOMPLETE: disk full after" in out
    assert out.rstrip().splitlines()[-1].startswith("bench: STORAGE: the flight log stops early (disk full after")
    # the log ends with the recorder's record: review says what the log lacks
    assert log.loss is not None and log.loss["kind"] == "disk full"
    assert log.loss["flight"]["duration_s"] == pytest.approx(flight_s, abs=0.2)
    r = subprocess.run([sys.executable, "-m", "app.cli", "review", str(logs[0])], capture_output=True, text=True,
                       timeout=120, cwd=REPO)
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    assert "NOTE: log incomplete: disk full after" in r.stdout and "what the log lacks" in r.stdout
    assert "lost after the disk failed" in r.stdout and " 0 write errors" not in r.stdout
    # and no process is left
    pids = [int(x) for x in re.findall(r"(?:sim|bridge) pid (\d+)", out)]
    assert len(pids) == 2

    def alive(pid):
        try:
            return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
        except psutil.NoSuchProcess:
            return False

    assert not [pid for pid in pids if alive(pid)], "processes left behind"
