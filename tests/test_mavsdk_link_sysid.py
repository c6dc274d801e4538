"""The app's MAVLink link binds to one autopilot: the bench vehicle (system id 1) over real MAVSDK.

A second system on the link (another vehicle, a spoofer: here a pymavlink HEARTBEAT sender
with system id 2 on the app's UDP port) is reported as an error event and never commanded;
an autopilot with another system id than the one the app is told to fly is refused.
"""

from __future__ import annotations

import argparse
import asyncio
import socket
import threading

import pytest
from pymavlink.dialects.v20 import common as mavlink

from app.commands import sim as sim_cli
from app.plumbing.net import free_local_port
from app.runtime.mavsdk_link import LinkRefusal, LinkRefused, MavsdkLink

pytestmark = pytest.mark.timeout(90)


class _Events:
    """The link's recorder: keeps the events (the link only queues to it)."""

    def __init__(self):
        self.events: list[tuple[str, str, str]] = []

    def event(self, t_ns, kind, text, severity="info"):
        self.events.append((kind, text, severity))

    def telemetry(self, t_ns, kind, data):
        pass


def _bench(app_port: int):
    parser = argparse.ArgumentParser()
    sim_cli.add_arguments(parser)
    args = parser.parse_args(["--mocap", "none", "--mavlink-bind", "127.0.0.1:0", "--mavlink-port", str(app_port)])
    return sim_cli.build(args, log=lambda *a, **k: None)


class _ForeignHeartbeat:
    """HEARTBEATs of a quadrotor autopilot with system id ``sysid`` to 127.0.0.1:``port`` at 5 Hz."""

    def __init__(self, port: int, sysid: int):
        self._stop = threading.Event()
        self._port = port
        self._mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        msg = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0,
                                                mavlink.MAV_STATE_STANDBY, 3)
        while not self._stop.wait(0.2):
            self._sock.sendto(msg.pack(self._mav), ("127.0.0.1", self._port))

    def close(self):
        self._stop.set()
        self._thread.join(2.0)
        self._sock.close()


async def _eventually(cond, timeout_s: float) -> bool:
    t_end = asyncio.get_running_loop().time() + timeout_s
    while asyncio.get_running_loop().time() < t_end:
        if cond():
            return True
        await asyncio.sleep(0.05)
    return bool(cond())


@pytest.mark.realtime  # the bench runtime and mavsdk_server, waiting on MAVSDK's discovery
async def test_binds_to_the_first_autopilot_and_reports_a_second_system():
    port = free_local_port(socket.SOCK_DGRAM)
    rt = _bench(port)
    rec = _Events()
    link = MavsdkLink(f"udpin://127.0.0.1:{port}", recorder=rec)
    foreign = None
    try:
        await link.connect(20.0)
        assert link.autopilot_sysid == 1            # the bench vehicle's (PX4's default MAV_SYS_ID)
        assert link.foreign_systems == set()
        foreign = _ForeignHeartbeat(port, 2)
        assert await _eventually(lambda: 2 in link.foreign_systems, 15.0), rec.events
        errs = [e for e in rec.events if e[0] == "link" and e[2] == "error" and "id 2" in e[1]]
        assert len(errs) == 1 and "system id 1" in errs[0][1], rec.events
        # still bound to the vehicle: its telemetry keeps coming from system 1 only
        assert link.autopilot_sysid == 1 and await link.system.get_system_id() == 1
    finally:
        if foreign is not None:
            foreign.close()
        await link.close()
        rt.stop()


@pytest.mark.realtime
async def test_an_autopilot_with_another_system_id_is_refused():
    port = free_local_port(socket.SOCK_DGRAM)
    rt = _bench(port)
    link = MavsdkLink(f"udpin://127.0.0.1:{port}", autopilot_sysid=7)
    try:
        with pytest.raises(LinkRefused, match=r"system id 1, this app flies only system id 7") as refused:
            await link.connect(20.0)
        assert refused.value.reason is LinkRefusal.WRONG_SYSTEM_ID
    finally:
        await link.close()
        rt.stop()


@pytest.mark.parametrize("bad", [0, 256, True, 1.0])
def test_autopilot_sysid_out_of_range_is_refused(bad):
    with pytest.raises(ValueError, match="autopilot_sysid"):
        MavsdkLink("udpin://127.0.0.1:14540", autopilot_sysid=bad)


def test_fly_refuses_a_bad_autopilot_sysid_with_exit_2():
    import subprocess
    import sys

    from sim.bench.rig import REPO

    r = subprocess.run([sys.executable, "-m", "app.cli", "fly", "hover", "--autopilot-sysid", "0", "--at", "0,0,1",
                        "--duration", "1"], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stdout + r.stderr
    assert "--autopilot-sysid 0" in r.stderr and "Traceback" not in r.stderr


def test_runtime_config_checks_the_autopilot_sysid():
    from app.runtime.app import RuntimeConfig

    assert RuntimeConfig(autopilot_sysid=3).autopilot_sysid == 3
    with pytest.raises(ValueError, match="autopilot_sysid"):
        RuntimeConfig(autopilot_sysid=300)
