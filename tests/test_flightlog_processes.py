"""The flight log across processes and sockets: a recorder killed with SIGKILL leaves a file that
reads back up to less than 1 s before the kill; the live view streams the log's messages to a
WebSocket client on 127.0.0.1 as the Foxglove app receives them."""

from __future__ import annotations

import json
import os
import signal
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from mcap.records import Message
from mcap.stream_reader import StreamReader

from app.core.flight import Command, VehicleStatus
from slung_wire.mocap_types import BodySample, MocapFrame
from app.core.phases import Action, Phase
from app.flightlog import FlightRecorder, LiveView, read_log
from app.flightlog import schemas as S
from app.core.loop import ReceivedFrame

pytestmark = pytest.mark.realtime

REPO = Path(__file__).resolve().parents[1]

# A recorder at 250 Hz on a monotonic deadline schedule; prints "<ticks> <t_ns>" twice a second.
CHILD = r"""
import math, sys, time
import numpy as np
from app.core.flight import Command, VehicleStatus
from slung_wire.mocap_types import BodySample, MocapFrame
from app.core.phases import Action, Phase
from app.flightlog import FlightRecorder, flight_metadata
from app.core.loop import ReceivedFrame

rec = FlightRecorder(sys.argv[1], flight_metadata(None, None, extra={"what": "kill -9 test"}))
status = VehicleStatus(armed=True, landed=False, attitude_quat_wxyz=(1.0, 0.0, 0.0, 0.0))
period = 4_000_000
nxt = time.monotonic_ns()
k = 0
while True:
    now = time.monotonic_ns()
    if now < nxt:
        time.sleep((nxt - now) * 1e-9)
        continue
    k += 1
    frame = MocapFrame(k, now // 1000, 0, (BodySample("vehicle", (0.0, 0.0, 1.5), (1.0, 0.0, 0.0, 0.0), 0.4, True),
                                           BodySample("load", (0.0, 0.0, 1.0), (math.nan,) * 4, 0.6, True)))
    cmd = Command(np.array([0.0, 0.01, 0.0]), 0.5, Action.NONE, Phase.TRACK, "tracking",
                  {"t_s": now * 1e-9, "phase": "track", "b_hat_n": 0.2, "load_ref_m": np.array([0.0, 0.0, 1.0])})
    rec.tick(now, [ReceivedFrame(frame, now)], status, cmd, None, now)
    if k % 125 == 0:
        print(k, now, flush=True)
    nxt += period
"""


@pytest.fixture
def child_procs():
    procs = []
    yield procs
    for p in procs:
        if p.poll() is None:
            p.kill()
        p.wait(timeout=30)


def test_sigkill_mid_write_leaves_a_log_readable_to_within_1s(tmp_path, child_procs):
    path = tmp_path / "killed.mcap"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(path)], cwd=REPO, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    child_procs.append(proc)
    deadline = time.monotonic() + 120
    ticks = 0
    while ticks < 1000 and time.monotonic() < deadline:  # 4 s of recording
        line = proc.stdout.readline()
        if not line:
            pytest.fail(f"recorder process ended early: {proc.stderr.read()[-2000:]}")
        ticks = int(line.split()[0])
    assert ticks >= 1000, "the recorder process did not get to 4 s of recording in 120 s"
    t_kill_ns = time.monotonic_ns()
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL

    log = read_log(path)
    assert log.truncated and "truncated log" in log.note and f"{path.stat().st_size} bytes on disk" in log.note
    tick = log["/tick"]
    last_ns = int(tick.t_ns[-1])
    print(f"SIGKILL: last tick on disk {(t_kill_ns - last_ns) * 1e-9:.3f} s before the kill")
    assert t_kill_ns - last_ns < 1_000_000_000, f"lost {(t_kill_ns - last_ns) * 1e-9:.3f} s before the kill"
    numbers = [r["frame_numbers"][0] for r in tick.records]
    assert numbers == list(range(1, len(numbers) + 1))            # nothing missing before the end
    assert len(numbers) >= 1000 - 250
    assert log.metadata["slung"]["what"] == "kill -9 test"
    for topic in ("/setpoint", "/controller", "/mocap/frames"):
        v = jsonschema.Draft202012Validator(S.spec_for_topic(topic).schema)
        for r in log[topic].records:
            v.validate(r)

    # the mcap package's own stream reader reads the same messages, up to the last complete chunk
    n = 0
    with open(path, "rb") as f:
        try:
            for rec in StreamReader(f, validate_crcs=True).records:
                n += isinstance(rec, Message)
        except Exception:  # noqa: BLE001 - the partial record after the last complete chunk
            pass
    assert n == log.message_count


def test_a_program_that_never_closes_its_recorder_still_finishes_the_file(tmp_path, child_procs):
    path = tmp_path / "unclosed.mcap"
    code = ("import sys\n"
            "from app.flightlog import FlightRecorder\n"
            "rec = FlightRecorder(sys.argv[1], {'what': 'unclosed'}, start_ns=0)\n"
            "for k in range(500):\n"
            "    rec.event(k * 1000, 'test', f'event {k}')\n")
    proc = subprocess.Popen([sys.executable, "-c", code, str(path)], cwd=REPO,
                            env={**os.environ, "PYTHONPATH": str(REPO)}, stderr=subprocess.PIPE, text=True)
    child_procs.append(proc)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    log = read_log(path)
    assert not log.truncated, log.note
    assert [e["text"] for e in log.events] == [f"event {k}" for k in range(500)]


def _recv_json(ws, op: str, timeout_s: float):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        msg = ws.recv(timeout=max(0.05, end - time.monotonic()))
        if isinstance(msg, str):
            d = json.loads(msg)
            if d.get("op") == op:
                return d
    raise AssertionError(f"no {op!r} message from the live view within {timeout_s} s")


def test_live_view_streams_the_logged_messages_on_loopback(tmp_path):
    from websockets.sync.client import connect

    stop = threading.Event()
    sent_t: list[int] = []
    status = VehicleStatus(armed=True, landed=False)
    with LiveView(port=0) as live:
        assert live.host == "127.0.0.1" and live.port > 0 and live.url == f"ws://127.0.0.1:{live.port}"
        rec = FlightRecorder(tmp_path / "live.mcap", {"what": "live test"}, live=live, poll_s=0.005)

        def feed():
            k = 0
            while not stop.is_set():
                t = time.monotonic_ns()
                frame = MocapFrame(k + 1, t // 1000, 0, (BodySample("vehicle", (0.0, 0.0, 1.5), (1.0, 0.0, 0.0, 0.0),
                                                                    0.4, True),))
                cmd = Command(np.array([0.0, 0.0, 0.1]), 0.45, Action.NONE, Phase.HOVER, "hold", {"b_hat_n": 0.1})
                rec.tick(t, [ReceivedFrame(frame, t)], status, cmd, None, t)
                sent_t.append(t)
                k += 1
                time.sleep(0.005)

        th = threading.Thread(target=feed, daemon=True)
        th.start()
        try:
            with connect(live.url, subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"], open_timeout=20) as ws:
                _recv_json(ws, "serverInfo", 20)
                cid = None
                end = time.monotonic() + 20
                while cid is None and time.monotonic() < end:
                    adv = _recv_json(ws, "advertise", 20)
                    for ch in adv["channels"]:
                        if ch["topic"] == S.TOPIC_SETPOINT:
                            assert ch["schemaName"] == "slung.Setpoint" and ch["encoding"] == "json"
                            assert ch["schemaEncoding"] == "jsonschema"
                            assert json.loads(ch["schema"]) == S.foxglove_readable(S.SETPOINT)  # the copy Foxglove parses
                            cid = ch["id"]
                assert cid is not None, "the live view never advertised /setpoint"
                ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": cid}]}))
                got = None
                end = time.monotonic() + 20
                while got is None and time.monotonic() < end:
                    msg = ws.recv(timeout=max(0.05, end - time.monotonic()))
                    if isinstance(msg, bytes) and msg[0] == 0x01:
                        sub_id, log_time = struct.unpack_from("<IQ", msg, 1)
                        assert sub_id == 7
                        got = (log_time, json.loads(msg[13:]))
                assert got is not None, "no message data from the live view within 20 s"
        finally:
            stop.set()
            th.join(10)
            rec.close()
    log_time, payload = got
    jsonschema.Draft202012Validator(S.SETPOINT).validate(payload)
    assert payload["t_ns"] == log_time and log_time in set(sent_t)      # the same message as the file's
    assert payload["thrust_norm"] == 0.45 and payload["rate_sp_frd_rad_s"] == [0.0, 0.0, 0.1]
    from_file = {r["t_ns"]: r for r in read_log(tmp_path / "live.mcap")["/setpoint"].records}
    assert from_file[log_time] == payload


def test_live_view_rejects_a_bad_port():
    with pytest.raises(ValueError, match="port"):
        LiveView(port=70000)
