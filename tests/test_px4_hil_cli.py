"""``slung sim --autopilot px4`` and ``slung bench --autopilot px4`` without a PX4: a stand-in
PX4 binary (:mod:`fake_px4`: PX4's side of the simulator MAVLink link, its console lines, a
small ULog) in a fake build folder, so CI covers the command's wiring: PX4 started with the
bench airframe in a fresh working folder on a free instance, the physics driven by its motor
outputs in lockstep, the QTM server fed from the same physics, the figures, PX4's ULog found,
and every process gone at the end. The flights with a real PX4 are in ``test_px4_hil_sitl.py``.
"""

from __future__ import annotations

import asyncio
import json
import os
import re
import signal

import pytest
from fake_px4 import make_fake_build, write_ulog
from helpers import alive, qtm_stream, run_cli, wait_until

from sim.bench.hil_runtime import choose_hil_instance

pytestmark = [pytest.mark.realtime, pytest.mark.timeout(180)]


@pytest.fixture
def fake_px4(tmp_path):
    return make_fake_build(tmp_path / "build")


def _env(**kw) -> dict:
    return dict(os.environ, **{k: str(v) for k, v in kw.items()})


def test_px4_flies_the_physics_and_the_qtm_server_sees_it(tmp_path, fake_px4, cli_process):
    """The stand-in PX4 arms at 0.5 s and runs every motor at 0.7: the vehicle (with its load)
    climbs off the floor, and the QTM server's frames show the climb; PX4 got the bench
    airframe; the figures show the lockstep; stopping the simulator stops PX4, whose ULog is
    in its working folder."""
    inst = choose_hil_instance()
    px4_dir = tmp_path / "run" / "px4"
    stats = tmp_path / "stats.json"
    sim = cli_process("sim", "--autopilot", "px4", "--px4", str(fake_px4), "--px4-instance", str(inst),
                      "--px4-dir", str(px4_dir), "--qtm-port", "0", "--stats-json", str(stats),
                      "--status-period", "1", "--px4-param", "COM_RC_IN_MODE=4",
                      env=_env(FAKE_PX4_MOTOR=0.7, FAKE_PX4_ARM_AT_S=0.5))
    m = sim.wait_for(r"QTM RT server tcp [\d.]+:(\d+)", 60)
    assert m, sim.text()
    assert sim.wait_for(r"slung sim: running", 60), sim.text()
    pid = int(re.search(r"pid (\d+), instance", sim.text()).group(1))
    assert f"instance {inst} (MAVLink system id {inst + 1})" in sim.text()
    assert f"udpin://127.0.0.1:{14540 + inst}" in sim.text()
    assert wait_until(lambda: "PX4 ARMED" in sim.text(), 30), sim.text()

    _, packets = asyncio.run(qtm_stream(int(m.group(1)), "6d", n=200, timeout_s=10))
    z = [p.get_6d()[1][0][0].z for p in packets if p.get_6d()[1]]
    assert len(z) >= 100 and z[-1] - z[0] > 200.0, z[:3] + z[-3:]  # mm: climbing

    sim.proc.send_signal(signal.SIGTERM)
    assert sim.wait(30) == 0, sim.text()
    assert not alive([pid]), "PX4 left running"
    fig = json.loads(stats.read_text())
    h = fig["hil"]
    assert h["px4_lockstep"] is True and h["px4_heartbeat"] and h["state_interval_us"] == 5000
    assert h["steps"] > 500 and h["actuator_msgs"] >= h["steps"] - h["free_run_steps"]
    assert 0.5 < h["realtime_ratio"] < 1.05  # paced: never faster than the wall clock
    assert fig["mocap"]["frames_sent"] > 100 and fig["mocap"]["errors"] == 0
    assert fig["px4"]["instance"] == inst and fig["px4"]["exit_code"] == 0
    assert fig["px4"]["ulogs"] == [str(px4_dir / "log" / "2026-01-01" / "00_00_00.ulg")]
    seen = json.loads((px4_dir / "fake_px4.json").read_text())
    env = seen["env"]
    assert env["PX4_SYS_AUTOSTART"] == "10016"
    assert env["PX4_PARAM_CA_ROTOR0_PX"] == "0.13" and env["PX4_PARAM_THR_MDL_FAC"] == "0"
    assert env["PX4_PARAM_EKF2_EV_CTRL"] == "15" and env["PX4_PARAM_COM_RC_IN_MODE"] == "4"
    assert seen["argv"][:2] == ["-i", str(inst)] and str(px4_dir) in seen["argv"]
    assert (tmp_path / "run" / "px4.log").read_text().count("Simulator connected on TCP port") == 1


def test_bad_input_is_refused_before_anything_starts(tmp_path, fake_px4):
    full = tmp_path / "full"
    full.mkdir()
    (full / "parameters.bson").write_bytes(b"x")
    cases = [
        (["--autopilot", "px4"], "needs --px4 PATH"),
        (["--autopilot", "px4", "--px4", str(tmp_path / "nope")], "no such file"),
        (["--autopilot", "px4", "--px4", str(fake_px4), "--px4-dir", str(full)], "not empty"),
        (["--autopilot", "px4", "--px4", str(fake_px4), "--fault-port", "0"], "--fault-port"),
        (["--autopilot", "px4", "--px4", str(fake_px4), "--px4-instance", "12"], "0..9"),
        (["--autopilot", "px4", "--px4", str(fake_px4), "--px4-param", "EKF2_EV_CTRL=x"], "not a number"),
        (["--px4", str(fake_px4)], "apply to --autopilot px4 only"),
    ]
    env = {k: v for k, v in os.environ.items() if k != "SLUNG_PX4_SITL"}
    for argv, why in cases:
        r = run_cli("sim", *argv, "--qtm-port", "0", timeout_s=60, env=env)
        assert r.returncode == 2 and why in r.stderr, (argv, r.stderr)


def test_a_px4_that_exits_at_start_is_reported_with_its_console(tmp_path):
    build = tmp_path / "build"
    px4 = make_fake_build(build)
    px4.write_text("#!/bin/sh\necho 'ERROR [init] Unknown model none_iris'\nexit 1\n")
    r = run_cli("sim", "--autopilot", "px4", "--px4", str(px4), "--px4-dir", str(tmp_path / "px4"),
                "--qtm-port", "0", "--px4-ready-timeout", "20", timeout_s=90)
    assert r.returncode == 1, r.stderr
    assert "PX4 " in r.stderr and "Unknown model none_iris" in r.stderr, r.stderr


def test_the_bench_rig_starts_px4_on_the_physics_and_stops_every_process(tmp_path, fake_px4, monkeypatch):
    """``slung bench --autopilot px4``'s rig: the simulator (starting PX4 in RUN/px4), the
    bridge streaming its QTM frames; the app's command line names PX4's link and system id;
    stopping the rig stops them all and leaves PX4's console and ULog in the run folder."""
    from sim.bench.rig import Px4HilBench

    monkeypatch.setenv("FAKE_PX4_MOTOR", "0")
    bench = Px4HilBench(str(fake_px4), "bench", tmp_path / "run", params={"COM_RC_IN_MODE": "4"})
    pids = []
    try:
        bench.start()
        pids = [c.pid for c in bench.children]
        m = re.search(r"pid (\d+), instance", "\n".join(bench.sim.lines))
        pids.append(int(m.group(1)))
        i = bench.ports.instance
        argv = bench.fly_argv()
        assert argv[argv.index("--mavlink") + 1] == f"udpin://127.0.0.1:{14540 + i}"
        assert argv[argv.index("--autopilot-sysid") + 1] == str(i + 1)
        sim_argv = bench.sim_argv()
        assert "--mavlink-port" not in sim_argv and sim_argv[sim_argv.index("--px4-dir") + 1] == str(bench.rootfs)
        assert any("[bridge] streaming" in ln for ln in bench.bridge.lines)
    finally:
        bench.stop()
    assert pids and not alive(pids), "processes left behind"
    assert bench.px4_console.is_file() and "Simulator connected" in bench.px4_console.read_text()
    assert [p.name for p in bench.ulogs()] == ["00_00_00.ulg"]
    st = json.loads(bench.stats_path.read_text())
    assert st["hil"]["px4_lockstep"] is True and st["px4"]["instance"] == bench.ports.instance


def test_slung_bench_px4_refuses_bad_input_before_starting(tmp_path, fake_px4):
    env = {k: v for k, v in os.environ.items() if k != "SLUNG_PX4_SITL"}
    r = run_cli("bench", "--autopilot", "px4", "--log-dir", str(tmp_path), timeout_s=60, env=env)
    assert r.returncode == 2 and "needs --px4 PATH" in r.stderr, r.stderr
    r = run_cli("bench", "--autopilot", "px4", "--px4", str(fake_px4), "--px4-param", "BAD", "--log-dir",
                str(tmp_path), timeout_s=60, env=env)
    assert r.returncode == 2 and "NAME=VALUE" in r.stderr, r.stderr
    assert not list(tmp_path.glob("bench-hil-*")), "a run folder was made for a refused run"


def test_fake_ulog_is_a_ulog(tmp_path):
    """The stand-in's ULog starts with ULog's magic (the reader's tests use it)."""
    p = tmp_path / "x.ulg"
    write_ulog(p, 123, -9.8)
    assert p.read_bytes()[:7] == b"ULog\x01\x12\x35"
