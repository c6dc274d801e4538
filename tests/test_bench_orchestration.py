"""`slung bench`'s process orchestration without the app: the simulator and the bridge come up
on free ports of 127.0.0.1 and stream both bodies onto zenoh; every process is stopped on every
way out (normal stop, a start failure, a child that ignores SIGTERM); bad input exits 2."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest
from helpers import alive, wait_until

from sim.bench.rig import Bench, BenchError, Child, spawn
from slung_wire import keys
from mocap_bridge.subscriber import MocapSubscriber
from mocap_bridge.zenoh_config import ZenohSettings, open_session

REPO = Path(__file__).resolve().parents[1]
pytestmark = [pytest.mark.realtime, pytest.mark.timeout(150)]


def _gone(pids, timeout_s=5.0) -> list[int]:
    """The pids still alive (zombies count as gone) after up to ``timeout_s``."""
    wait_until(lambda: not alive(pids), timeout_s, 0.1)
    return alive(pids)


def test_bench_brings_up_sim_and_bridge_streams_both_bodies_and_stops_everything(tmp_path):
    bench = Bench("bench", tmp_path / "run")
    pids = []
    try:
        bench.start()
        pids = [c.pid for c in bench.children]
        assert [c.name for c in bench.children] == ["sim", "bridge"]
        assert bench.addr.qtm_port > 0 and bench.addr.zenoh_endpoint.startswith("tcp/127.0.0.1:")
        session = open_session(ZenohSettings(connect=(bench.addr.zenoh_endpoint,)))
        got = []
        sub = MocapSubscriber(session, keys.frame_key(bench.addr.prefix), ring_capacity=4096,
                              on_frame=lambda f, t: got.append(f))
        try:
            wait_until(lambda: len(got) >= 200, 30.0, 0.05)
        finally:
            sub.close()
            session.close()
        assert len(got) >= 200, f"{len(got)} frames; bridge:\n{bench.bridge.tail()}"
        nums = [f.frame_number for f in got]
        assert nums == sorted(nums)
        last = got[-1]
        veh, load = last.body("vehicle"), last.body("load")
        assert veh.tracked and load.tracked
        # the bench scenario: vehicle landed at (0, 0), load on the floor 0.3 m away
        assert abs(veh.pos_world_m[0]) < 0.01 and abs(veh.pos_world_m[1]) < 0.01
        assert abs(load.pos_world_m[0] - 0.3) < 0.01 and abs(load.pos_world_m[2]) < 0.01
    finally:
        bench.stop()
    assert _gone(pids) == []
    assert bench.sim.proc.returncode == 0, bench.sim.tail()  # SIGTERM: a clean stop that writes its figures
    assert bench.stats_path.is_file()
    assert (tmp_path / "run" / "sim.log").read_text().count("slung sim: running") == 1
    assert "[bridge] streaming" in (tmp_path / "run" / "bridge.log").read_text()


def test_a_start_failure_names_the_process_and_leaves_nothing_behind(tmp_path):
    bench = Bench("bench", tmp_path / "run", sim_args=["--tick-hz", "7"])
    with pytest.raises(BenchError) as e:
        with bench:
            pass
    assert "sim exited with code 2" in str(e.value) and "--tick-hz" in str(e.value)
    assert _gone([c.pid for c in bench.children]) == []


def test_a_child_that_ignores_sigterm_is_killed_within_the_bound(tmp_path):
    code = "import signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); print('up', flush=True); time.sleep(60)"
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, start_new_session=True)
    child = Child("stubborn", proc)
    child.start_reader()
    child.wait_for("up", 30)
    t0 = time.monotonic()
    rc = child.stop(timeout_s=0.5, kill_timeout_s=5.0)
    assert rc == -signal.SIGKILL and time.monotonic() - t0 < 5.0
    assert _gone([proc.pid]) == []


def test_spawned_children_get_their_own_process_group(tmp_path):
    child = spawn("sleeper", ["--help"])
    try:
        assert psutil.Process(child.pid).pid == child.pid
        import os

        try:
            assert os.getpgid(child.pid) == child.pid != os.getpgid(0)
        except ProcessLookupError:
            pass  # it already printed its help and exited
    finally:
        child.stop()


def test_bench_command_refuses_an_unknown_mission_with_exit_2():
    out = subprocess.run([sys.executable, "-m", "app.cli", "bench", "no-such-mission"], cwd=REPO,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert "no-such-mission" in out.stderr and "Traceback" not in out.stderr
