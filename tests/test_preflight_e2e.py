"""One app per vehicle and no other offboard source, through real processes (`slung sim`,
`slung bridge`, `slung fly` with the real MAVSDK, and a second offboard sender,
:mod:`sim.px4.offboard_sender`, from its own port and MAVLink system id):

* another program streaming setpoints with the vehicle in OFFBOARD: `slung fly` refuses
  (exit 2) before sending any setpoint or command, naming the other system when the link
  sees it; a program streaming into a vehicle in Hold shows once the app's idle stream has
  the vehicle in OFFBOARD: refused on PX4's echoes, nothing armed;
* once that program stops, flights work again (a vehicle left in OFFBOARD by the app, without
  a stream, is not another source);
* a second `slung fly` for the vehicle a first one flies is refused at once by the vehicle's
  lock, naming the first app's pid, and the first flight completes."""

from __future__ import annotations

import json
import re
import socket
import subprocess
import time

import psutil
import pytest

from app.plumbing.net import free_local_port
from sim.bench.rig import Bench, spawn

pytestmark = [pytest.mark.realtime, pytest.mark.timeout(150)]

HOP = """
[scenario]
description = "bare hop"
initial = "landed"
vehicle_start_m = [0.0, 0.0]
[load]
enabled = false
[flight]
vehicle_mass_kg = 1.442
thrust_model = "identified"
[mission]
start = "floor"
[mission.geofence]
min_m = [-2.0, -2.0, -0.2]
max_m = [2.0, 2.0, 2.0]
[mission.reference]
kind = "hold"
position_m = [0.0, 0.0, 0.5]
duration_s = HOLD_S
"""
#: the second sender: a MAVLink system the bench vehicle takes messages from (besides the app's 245)
OTHER_SYSID, OTHER_COMPID = 77, 191


@pytest.fixture
def bench_with_sender(tmp_path, monkeypatch):
    """A bench (hop mission) whose vehicle also listens to system id 77; every process and the
    sender are stopped on every way out."""
    monkeypatch.setenv("SLUNG_LOCK_DIR", str(tmp_path / "locks"))  # the app processes inherit it
    made, senders = [], []

    def make(hold_s: float = 1.0):
        mission = tmp_path / f"hop-{hold_s:g}.toml"
        mission.write_text(HOP.replace("HOLD_S", f"{hold_s:.1f}"))
        b = Bench(str(mission), tmp_path / f"run{len(made)}", app_mavlink_port=free_local_port(socket.SOCK_DGRAM),
                  sim_args=["--mavlink-allow-sysid", "245", "--mavlink-allow-sysid", str(OTHER_SYSID),
                            "--stats-setpoint-times"])
        made.append(b)
        b.start()
        return b

    def sender(bench: Bench, **kw):
        from sim.px4.offboard_sender import OffboardSender

        s = OffboardSender(sim_address(bench), sysid=OTHER_SYSID, compid=OTHER_COMPID, **kw).start()
        senders.append(s)
        return s

    yield make, sender
    for s in senders:
        s.stop()
    pids = []
    for b in made:
        pids += [c.pid for c in b.children]
        b.stop()
    deadline = time.monotonic() + 10.0
    while any(psutil.pid_exists(p) and psutil.Process(p).status() != psutil.STATUS_ZOMBIE for p in pids) \
            and time.monotonic() < deadline:
        time.sleep(0.1)


def sim_address(bench: Bench) -> tuple[str, int]:
    m = next(re.search(r"MAVLink udp ([\d.]+):(\d+)", ln) for ln in bench.sim.lines if "MAVLink udp" in ln)
    return m.group(1), int(m.group(2))


def run_app(bench: Bench, *extra, timeout_s: float = 60.0) -> tuple[int, str, float]:
    t0 = time.monotonic()
    child = bench.start_app(["--status-period", "0", *extra])
    try:
        rc = child.proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        raise AssertionError(f"the app did not end within {timeout_s} s:\n{child.tail(40)}") from None
    wall = time.monotonic() - t0
    if child._reader is not None:
        child._reader.join(5.0)
    return rc, "\n".join(child.lines), wall


@pytest.mark.extended  # (make test's 10 minutes; `slung faults --only other_offboard_source,second_app` flies it too)
def test_a_foreign_offboard_stream_is_refused_and_a_second_app_is_locked_out(bench_with_sender):
    make, sender = bench_with_sender
    bench = make(hold_s=6.0)
    app_port = bench.addr.mavlink_port
    # another program streams body rates and has put the vehicle in OFFBOARD; a PX4 forwarding
    # heartbeats shows its system on the app's link (the reason names it)
    other = sender(bench, rates_rad_s=(0.3, 0.0, 0.0), set_offboard=True,
                   forward_heartbeat_to=("127.0.0.1", app_port))
    time.sleep(2.0)
    rc, out, _ = run_app(bench)
    assert rc == 2, out
    assert "another program is streaming offboard setpoints to the vehicle: PX4 is in OFFBOARD (disarmed)" in out, out
    assert f"system id {OTHER_SYSID} component {OTHER_COMPID}" in out
    # nothing sent: no idle stream, no OFFBOARD request, no parameter set, nothing armed
    assert "px4: mode" not in out and "OFFBOARD (was" not in out and "COM_OF_LOSS_T" not in out, out
    assert "arming (--yes)" not in out
    other.stop()
    sent_by_other, t_other_stopped = other.sent, time.monotonic_ns()
    time.sleep(1.0)  # PX4's offboard signal times out (COM_OF_LOSS_T): the vehicle stays in OFFBOARD

    # the vehicle is free again: a first app flies (6 s hold), a second for the same vehicle
    # is refused by the lock at once, naming the first app
    first = bench.start_app(["--status-period", "0.25"])
    first.wait_for(r"link=armed OFFBOARD IN_AIR", 60)
    t0 = time.monotonic()
    second = spawn("second", bench.fly_argv(["--status-period", "0"]))
    bench.children.append(second)
    rc2 = second.proc.wait(30)
    wall = time.monotonic() - t0
    second._reader.join(5.0)
    out2 = "\n".join(second.lines)
    assert rc2 == 2, out2
    assert "is already in use on this computer" in out2 and f"pid {first.pid}" in out2, out2
    assert "sent the vehicle nothing" in out2 and "kill -INT" in out2
    assert "MAVLink system id" not in out2  # refused before it opened the link (no link row)
    assert wall < 20.0, f"the second app took {wall:.1f} s to refuse"
    assert first.proc.wait(90) == 0, first.tail(30)
    assert "mission COMPLETED" in "\n".join(first.lines)
    # the refused app sent no setpoint: every SET_ATTITUDE_TARGET the vehicle had received when
    # the other program stopped came from that program
    bench.stop()
    rx = json.loads(bench.stats_path.read_text())["setpoint_rx_ns"]
    before = sum(1 for t in rx if t <= t_other_stopped)
    assert 0 < before <= sent_by_other, (before, sent_by_other)


@pytest.mark.extended  # (make test's 10 minutes; `slung faults --only other_offboard_into_hold` flies it too)
def test_a_stream_into_a_vehicle_in_hold_is_refused_on_the_echoes_then_flights_work(bench_with_sender):
    make, sender = bench_with_sender
    bench = make(hold_s=1.0)
    # the vehicle stays in Hold; 20 Hz, the app's own idle rate: the stream the sampled echo
    # (PX4's 10 Hz) could hide behind the app's setpoints, seen at the rate the pre-flight asks
    other = sender(bench, rates_rad_s=(0.3, 0.0, 0.0), set_offboard=False, rate_hz=20.0)
    time.sleep(1.0)
    rc, out, _ = run_app(bench)
    assert rc == 2, out
    assert "another program is streaming offboard setpoints to the vehicle: in OFFBOARD PX4 echoed" in out, out
    assert "(0.300, 0.000, 0.000)" in out and "Nothing was armed" in out
    assert "arming (--yes)" not in out
    other.stop()
    time.sleep(1.0)
    # the refused app left the vehicle in OFFBOARD (disarmed, its idle stream stopped): not another source
    rc, out, _ = run_app(bench, "--yes")
    assert rc == 0 and "mission COMPLETED" in out, out
    assert "OFFBOARD (was OFFBOARD" in out and "no other offboard stream (OFFBOARD" in out, out
    m = re.search(r"offboard echo\s+(\d+) setpoint echoes in ([\d.]+) s, all the app's idle setpoint", out)
    assert m and int(m.group(1)) >= 15 * float(m.group(2)), out  # each of the app's 20 Hz setpoints echoed
    # the mocap pose on its own: level, at rest, on the floor (app.core.preflight_pose)
    for row in (r"\blevel\s+tilt \d+\.\d deg \(at most 5\)\s+ok", r"\bvehicle at rest\s+\d+\.\d cm/s over",
                r"\bvehicle on the floor\s+z \+0\.1\d\d m"):
        assert re.search(row, out), (row, out)
