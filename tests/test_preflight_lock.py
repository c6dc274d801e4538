"""One app per vehicle (app.plumbing.vehicle_lock): the lock's name, who excludes whom, the
refusal naming the holder, and no stale lock after the holder is killed."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from app.plumbing.vehicle_lock import VehicleBusy, VehicleLock, link_key, lock_paths, read_holder

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def lock_folder(tmp_path, monkeypatch):
    d = tmp_path / "locks"
    monkeypatch.setenv("SLUNG_LOCK_DIR", str(d))
    return d


def test_one_link_however_it_is_written():
    assert link_key("udpin://0.0.0.0:24540") == link_key("udpin://:24540") == link_key("udpin://127.0.0.1:24540") \
        == link_key("udp://:24540") == "udpin-24540"
    assert link_key("udpout://localhost:24580") == link_key("udpout://127.0.0.1:24580") == "udpout-127.0.0.1-24580"
    assert link_key("udpin://0.0.0.0:24541") != link_key("udpin://0.0.0.0:24540")
    assert link_key("tcpout://192.168.1.5:5760") == "tcpout-192.168.1.5-5760"
    # a serial device at any baud rate, through a symlink or not, is the same link
    assert link_key("serial:///dev/ttyUSB0:921600") == link_key("serial:///dev/ttyUSB0:57600")
    assert "/" not in link_key("serial:///dev/ttyUSB0:921600")


def test_serial_symlinks_name_the_device(tmp_path):
    dev = tmp_path / "ttyACM0"
    dev.write_text("")
    alias = tmp_path / "by-id-px4"
    alias.symlink_to(dev)
    assert link_key(f"serial://{alias}:921600") == link_key(f"serial://{dev}")


def test_a_second_lock_of_the_same_vehicle_is_refused_naming_the_holder(lock_folder):
    first = VehicleLock("udpin://0.0.0.0:14999").acquire()
    try:
        with pytest.raises(VehicleBusy) as e:
            VehicleLock("udpin://:14999").acquire()
        text = str(e.value)
        assert f"pid {os.getpid()}" in text and "already in use on this computer" in text
        assert "sent the vehicle nothing" in text and "kill -INT" in text
        assert e.value.holders[0].pid == os.getpid()
        # another link is another vehicle
        with VehicleLock("udpin://:15000"):
            pass
    finally:
        first.release()
    # released: the next app takes it
    VehicleLock("udpin://:14999").acquire().release()


def test_system_ids_on_one_link(lock_folder):
    url = "udpout://10.0.0.2:24550"
    a = VehicleLock(url, 1).acquire()
    b = VehicleLock(url, 2).acquire()  # another vehicle behind the same router: beside it
    try:
        with pytest.raises(VehicleBusy) as e:
            VehicleLock(url, 1).acquire()
        assert "system id 1" in str(e.value) and f"pid {os.getpid()}" in str(e.value)
        # "whichever autopilot answers first" on this link excludes (and is excluded by) both
        with pytest.raises(VehicleBusy) as e:
            VehicleLock(url, None).acquire()
        assert len(e.value.holders) == 2 and all(h.pid == os.getpid() for h in e.value.holders)
    finally:
        a.release()
        b.release()
    c = VehicleLock(url, None).acquire()
    try:
        with pytest.raises(VehicleBusy):
            VehicleLock(url, 3).acquire()
    finally:
        c.release()


def test_the_holder_is_written_into_the_lock_file(lock_folder):
    lock = VehicleLock("udpin://:14999", 7).acquire()
    try:
        link, sysf = lock_paths("udpin://:14999", 7)
        assert sysf == lock.path and sysf.name == "mavlink-udpin-14999-sys7.lock" and link.parent == lock_folder
        h = read_holder(sysf)
        assert h.pid == os.getpid() and h.since
    finally:
        lock.release()


def test_a_killed_holder_leaves_no_stale_lock(lock_folder):
    """The lock goes with its process: SIGKILL (no clean-up runs) frees it at once."""
    code = ("import sys, time; from app.plumbing.vehicle_lock import VehicleLock; "
            "VehicleLock('udpin://:14998').acquire(); print('held', flush=True); time.sleep(60)")
    child = subprocess.Popen([sys.executable, "-c", code], cwd=REPO, stdout=subprocess.PIPE, text=True,
                             env={**os.environ, "PYTHONPATH": str(REPO)})
    try:
        assert child.stdout.readline().strip() == "held"
        with pytest.raises(VehicleBusy) as e:
            VehicleLock("udpin://:14998").acquire()
        assert e.value.holders[0].pid == child.pid
        child.send_signal(signal.SIGKILL)
        child.wait(10)
        t_end = time.monotonic() + 5.0
        while True:
            try:
                VehicleLock("udpin://:14998").acquire().release()
                break
            except VehicleBusy:
                assert time.monotonic() < t_end, "the killed holder's lock stayed"
                time.sleep(0.05)
        assert (lock_folder / "mavlink-udpin-14998.lock").exists()  # the file stays; only the lock went
    finally:
        if child.poll() is None:
            child.kill()
            child.wait(10)
