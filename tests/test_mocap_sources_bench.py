"""A second mocap source on the bench, through real processes: ``slung sim --mocap qtm`` and
``slung bridge`` as the bench starts them (:class:`sim.bench.rig.Bench`), a rogue publisher
(``python -m sim.bench.rogue_mocap``: the live frames again with the vehicle 1 m off, its own
zenoh id) on the bridge's endpoint and prefix, then ``slung fly``: the app refuses before
arming (exit code 2), naming both publishers' ids and what each sends; the vehicle is never
armed; every process is stopped, on failure too."""

from __future__ import annotations

import re
import socket
import subprocess
import time

import pytest
from helpers import alive, wait_until

from app.plumbing.net import free_local_port
from sim.bench.rig import Bench, spawn

pytestmark = [pytest.mark.realtime, pytest.mark.timeout(150), pytest.mark.extended]  # the campaign's second_mocap_source_preflight

#: the whole flow's bound [s] (bench up, rogue up, the app's pre-flight and refusal)
BUDGET_S = 60.0
_ID = r"([0-9a-f]{1,32}/\d+)"   # a zenoh id prints without its leading zeros


def _left(t_end: float, floor_s: float = 1.0) -> float:
    return max(floor_s, t_end - time.monotonic())


def test_the_app_refuses_before_arming_naming_two_mocap_sources(tmp_path):
    t_end = time.monotonic() + BUDGET_S
    bench = Bench("bench", tmp_path / "run", app_mavlink_port=free_local_port(socket.SOCK_DGRAM),
                  ready_timeout_s=40.0)
    try:
        bench.start()
        bridge_id = bench.bridge.wait_for(r"as source " + _ID, 5).group(1)
        rogue = spawn("rogue", ["--connect", bench.addr.zenoh_endpoint, "--prefix", bench.addr.prefix,
                                "--mode", "offset", "--offset", "1,0,0"],
                      module="sim.bench.rogue_mocap", log_path=bench.run_dir / "rogue.log")
        bench.children.append(rogue)
        rogue_id = rogue.wait_for(r"as source " + _ID, _left(t_end)).group(1)
        rogue.wait_for(r"\[rogue\] publishing", _left(t_end))
        app = bench.start_app(["--status-period", "0.25"])
        try:
            rc = app.proc.wait(_left(t_end, 5.0))
        except subprocess.TimeoutExpired:  # say what the app was doing
            raise AssertionError(f"the app did not end within the budget:\n{app.tail(30)}") from None
        app._reader.join(5.0)
        out = "\n".join(app.lines)
        assert rc == 2, out[-3000:]
        m = re.search(r"refused before arming: (two mocap sources on slung: .*)", out)
        assert m, out[-3000:]
        reason = m.group(1)
        assert f"publisher {bridge_id} (taken" in reason and f"publisher {rogue_id} (refused" in reason, reason
        assert "vehicles 1.000 m apart" in reason, reason
        assert re.search(r"mocap\s+sources\s.*2 publishers", out), out[-3000:]     # the pre-flight's row
        assert not any(re.search(r"\bARMED\b", line) for line in bench.sim.lines), bench.sim.tail(20)
        assert rogue.proc.poll() is None, rogue.tail()    # the rogue was publishing all along
    finally:
        pids = [c.pid for c in bench.children]
        bench.stop()
        wait_until(lambda: not (alive(pids)), 10.0, 0.1)
        assert alive(pids) == [], "processes left behind"
