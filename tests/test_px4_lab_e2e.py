"""The vision-only lab PX4 through real processes (`slung sim`, `slung bridge`, `slung fly` with
the real MAVSDK): a stock PX4 is refused with each misfitting parameter named, and
`--set-px4-params` sets them and asks for the reboot PX4 needs; the lab profile flies three
short bare-vehicle flights in a row against the same vehicle with no operator action between
them (after a flight PX4 stays in OFFBOARD, where it is not armable without the offboard
signal: the pre-flight streams it and arms in OFFBOARD, as a real PX4 wants)."""

from __future__ import annotations

import socket
import subprocess
import time

import psutil
import pytest

from app.plumbing.net import free_local_port
from sim.bench.rig import Bench, spawn

pytestmark = [pytest.mark.realtime, pytest.mark.timeout(240)]

#: a bare hop: up to 0.5 m, hold 1 s, land (the shortest flight that arms, flies and disarms)
HOP = """
[scenario]
description = "bare hop for flights in a row"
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
duration_s = 2.0
"""


@pytest.fixture
def hop_bench(tmp_path):
    made = []

    def make(sim_args=()):
        mission = tmp_path / "hop.toml"
        mission.write_text(HOP)
        b = Bench(str(mission), tmp_path / f"run{len(made)}", app_mavlink_port=free_local_port(socket.SOCK_DGRAM),
                  sim_args=list(sim_args))
        made.append(b)
        b.start()
        return b

    yield make
    pids = []
    for b in made:
        pids += [c.pid for c in b.children]
        b.stop()
    deadline = time.monotonic() + 10.0
    while any(psutil.pid_exists(p) and psutil.Process(p).status() != psutil.STATUS_ZOMBIE for p in pids) \
            and time.monotonic() < deadline:
        time.sleep(0.1)


def bench_params(bench: Bench) -> dict:
    """The lab profile's parameters as the bench vehicle holds them, read over MAVLink
    (PARAM_REQUEST_READ -> PARAM_VALUE, INT32 bytewise as PX4) with pymavlink, as MAVSDK's
    system id (the only one the bench vehicle listens to by default)."""
    import re
    import struct

    from pymavlink.dialects.v20 import common as mavlink

    from app.core.px4_lab import LAB_PROFILE
    from sim.bench.runtime import DEFAULT_ALLOWED_SYSID

    m = next(re.search(r"MAVLink udp ([\d.]+):(\d+)", ln) for ln in bench.sim.lines if "MAVLink udp" in ln)
    addr = (m.group(1), int(m.group(2)))
    mav = mavlink.MAVLink(None, srcSystem=DEFAULT_ALLOWED_SYSID, srcComponent=190)
    dec = mavlink.MAVLink(None)
    out = {}
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        s.settimeout(0.5)
        for r in LAB_PROFILE:
            for _ in range(5):
                s.sendto(mavlink.MAVLink_param_request_read_message(1, 1, r.name.encode(), -1).pack(mav), addr)
                try:
                    while True:
                        msg = dec.parse_char(s.recv(65535))
                        if msg is not None and msg.get_type() == "PARAM_VALUE" and msg.param_id == r.name:
                            v = msg.param_value
                            out[r.name] = struct.unpack("<i", struct.pack("<f", v))[0] if r.is_int else v
                            break
                except socket.timeout:
                    continue
                break
    return out


def _run_app(bench: Bench, *extra, timeout_s: float = 120.0) -> tuple[int, str]:
    child = bench.start_app(["--status-period", "0", *extra])
    try:
        rc = child.proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        raise AssertionError(f"the app did not end within {timeout_s} s:\n{child.tail(40)}") from None
    deadline = time.monotonic() + 5.0
    while child._reader is not None and child._reader.is_alive() and time.monotonic() < deadline:
        time.sleep(0.05)
    return rc, "\n".join(child.lines)


def test_stock_px4_is_refused_with_each_parameter_named_and_set_on_request(hop_bench):
    bench = hop_bench(sim_args=["--px4-profile", "stock"])
    rc, out = _run_app(bench)
    assert rc == 2, out
    for name in ("EKF2_EV_CTRL", "EKF2_HGT_REF", "EKF2_GPS_CTRL", "EKF2_MAG_TYPE", "SYS_HAS_MAG", "SYS_HAS_GPS"):
        assert f"PX4 parameter {name}" in out, (name, out)
    assert "--set-px4-params" in out
    # PX4 ignores the vision (EKF2 says so) and takes its heading from an indoor magnetometer
    assert "EKF2 does not fuse the vision pose" in out and "PX4's heading differs from the mocap heading" in out
    assert "armed" not in [ln.split(":")[-1].strip() for ln in out.splitlines() if "action" in ln]
    rc, out = _run_app(bench, "--set-px4-params")
    assert rc == 2, out
    assert "was 0 (vision off), set by the app" in out  # EKF2_EV_CTRL shown before and after
    assert "PX4 must reboot for EKF2_HGT_REF, EKF2_MAG_TYPE, SYS_HAS_MAG, SYS_HAS_GPS" in out
    # PX4 saved them: the vehicle now holds the lab profile
    p = bench_params(bench)
    assert p["EKF2_EV_CTRL"] == 15 and p["EKF2_MAG_TYPE"] == 5 and p["SYS_HAS_GPS"] == 0, p


def test_three_flights_in_a_row_and_a_second_app_never_commands_the_vehicle_in_flight(hop_bench):
    """Three flights in a row with no operator action between them. During the first, a second
    `slung fly` with the same MAVLink address is refused (the port is taken), and one on the
    vehicle's other link (a ground-station port) sees the vehicle armed in the air and is
    refused having sent it nothing."""
    gcs = free_local_port(socket.SOCK_DGRAM)
    bench = hop_bench(sim_args=["--gcs-port", str(gcs)])
    first = bench.start_app(["--status-period", "0.25"])
    first.wait_for(r"link=armed OFFBOARD IN_AIR", 60)
    argv = bench.fly_argv(["--status-period", "0"])
    for url, why in ((bench.addr.mavlink_url, "is already in use on this computer"),
                     (f"udpin://127.0.0.1:{gcs}", "a pilot or another program is flying it")):
        second = spawn("second", [a if a != bench.addr.mavlink_url else url for a in argv])
        bench.children.append(second)
        rc = second.proc.wait(60)
        time.sleep(0.2)
        out = "\n".join(second.lines)
        assert rc == 2 and why in out, out
        assert "arming (--yes)" not in out and "PX4 parameter" not in out
    assert first.proc.wait(90) == 0, first.tail(30)
    assert "mission COMPLETED" in "\n".join(first.lines)
    for k in (2, 3):
        rc, out = _run_app(bench, "--yes")
        assert rc == 0 and "mission COMPLETED" in out, f"flight {k}:\n{out}"
        # the last flight left PX4 in OFFBOARD, where it is not armable without the stream
        assert "OFFBOARD (was OFFBOARD" in out, out
