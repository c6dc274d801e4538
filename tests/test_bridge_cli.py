"""`slung bridge` as the user runs it: its own process, real QTM server, real zenoh subscriber."""

import math
import os
import socket
import time

import pytest
from helpers import run_cli

from app.plumbing.net import free_local_port

from slung_wire import keys
from mocap_bridge.cli import parse_qtm_address
from mocap_bridge.subscriber import MocapSubscriber
from mocap_bridge.zenoh_config import ZenohSettings, open_session
from sim.bench.qtm.server import QtmServer

pytestmark = [pytest.mark.realtime, pytest.mark.timeout(90)]
ENV = dict(os.environ, PYTHONUNBUFFERED="1")


def _bridge(*args):
    """``slung bridge ARGS`` to its end (30 s at most)."""
    return run_cli("bridge", *args, timeout_s=30, env=ENV)


def test_parse_qtm_address():
    assert parse_qtm_address("10.0.0.5") == ("10.0.0.5", 22223)
    assert parse_qtm_address("qtm.lab:4545") == ("qtm.lab", 4545)
    for bad in ("host:", "host:0", "host:x", ":22223"):
        with pytest.raises(ValueError, match="--qtm"):
            parse_qtm_address(bad)


def test_bad_flags_and_missing_body_exit_2_with_a_clear_message():
    p = _bridge("--qtm", "127.0.0.1:1", "--body", "vehicle")
    err = p.stderr
    assert p.returncode == 2 and "ROLE=NAME" in err
    with QtmServer(["quad"], ["ball"], port=0) as srv:
        # the vehicle's body is required (a configured load QTM does not serve is published
        # untracked, for a bare vehicle; the app's pre-flight refuses a slung flight without it)
        p = _bridge("--qtm", f"127.0.0.1:{srv.port}", "--body", "vehicle=drone", "--body", "load=ball",
                    "--listen", f"tcp/127.0.0.1:{free_local_port()}", "--quiet")
        err = p.stderr
    assert p.returncode == 2
    assert "vehicle=drone" in err and "'quad'" in err and "'ball'" in err
    # the zenoh endpoint already taken (a second bridge): one clear line, no traceback
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen(1)
        ep = f"tcp/127.0.0.1:{busy.getsockname()[1]}"
        p = _bridge("--qtm", "127.0.0.1:1", "--body", "vehicle=quad", "--listen", ep, "--quiet")
        err = p.stderr
    assert p.returncode == 2 and "Traceback" not in err
    assert ep in err and "could not open" in err and "--listen" in err


def test_bridge_process_streams_to_a_subscriber_and_stops_on_sigint(cli_process):
    ep = f"tcp/127.0.0.1:{free_local_port()}"
    with QtmServer(["quad"], ["ball"], port=0) as srv:
        p = cli_process("bridge", "--qtm", f"127.0.0.1:{srv.port}", "--body", "vehicle=quad", "--body", "load=ball",
                        "--listen", ep, "--prefix", "cli", "--status-period", "0.3", env=ENV)
        session = open_session(ZenohSettings(connect=(ep,)))
        got = []
        sub = MocapSubscriber(session, keys.frame_key("cli"), ring_capacity=1024, on_frame=lambda f, t: got.append(f))
        try:
            k = 0
            deadline = time.monotonic() + 30
            while len(got) < 100 and time.monotonic() < deadline and p.proc.poll() is None:
                srv.submit_frame(frame_number=k, capture_time_us=k * 3333, body_pos_world_m=[[0.0, 0.0, 1.0]],
                                 body_quat_wxyz=[[1, 0, 0, 0]],
                                 marker_pos_world_m=[[0.0, 0.0, 0.5] if k % 2 else [math.nan] * 3])
                k += 1
                time.sleep(0.003)
            time.sleep(0.4)  # at least one status line
        finally:
            p.interrupt()
            try:
                rc = p.wait(15)
            finally:
                sub.close()
                session.close()
    err = p.text()   # stdout and stderr
    assert rc == 0, err
    assert len(got) >= 100
    nums = [f.frame_number for f in got]
    assert nums == sorted(nums) and len(set(nums)) == len(nums)
    assert {f.body("load").tracked for f in got} == {True, False}  # untracked load published, not dropped
    assert "[bridge] streaming" in err and "rate=" in err and "vehicle=100%" in err
    assert "[bridge] stopped" in err


def test_benchmark_command_runs_the_whole_chain(tmp_path):
    """Functional check of `slung benchmark mocap` (figures are printed, never asserted)."""
    import json

    out = tmp_path / "mocap.json"
    p = run_cli("benchmark", "mocap", "--duration", "1", "--warmup", "0.2", "--json", str(out), timeout_s=60, env=ENV)
    assert p.returncode == 0, p.stderr
    fig = json.loads(out.read_text())
    assert fig["frames_sent"] == 300  # 1 s at 300 Hz, every frame written to the bridge's socket
    assert 0 < fig["frames_received"] <= fig["frames_sent"]
    assert fig["latency_median_ms"] > 0 and fig["latency_p99_ms"] >= fig["latency_median_ms"]
    assert "added latency" in p.stdout
