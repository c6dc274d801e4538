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
from pathlib import Path

import psutil
import pytest
from helpers import wait_until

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
duration_s = 1.0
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


def _sim_address(bench: Bench) -> tuple[str, int]:
    import re

    m = next(re.search(r"MAVLink udp ([\d.]+):(\d+)", ln) for ln in bench.sim.lines if "MAVLink udp" in ln)
    return m.group(1), int(m.group(2))


def bench_params(bench: Bench) -> dict:
    """The lab profile's parameters as the bench vehicle holds them, read over MAVLink
    (PARAM_REQUEST_READ -> PARAM_VALUE, INT32 bytewise as PX4) with pymavlink, as MAVSDK's
    system id (the only one the bench vehicle listens to by default)."""
    import struct

    from pymavlink.dialects.v20 import common as mavlink

    from app.core.px4_lab import LAB_PROFILE
    from sim.bench.runtime import DEFAULT_ALLOWED_SYSID

    addr = _sim_address(bench)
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
                except TimeoutError:
                    continue
                break
    return out


def _run_app(bench: Bench, *extra, timeout_s: float = 120.0) -> tuple[int, str]:
    child = bench.start_app(["--status-period", "0", *extra])
    try:
        rc = child.proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        raise AssertionError(f"the app did not end within {timeout_s} s:\n{child.tail(40)}") from None
    wait_until(lambda: not (child._reader is not None and child._reader.is_alive()), 5.0, 0.05)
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


@pytest.mark.extended  # the campaign's second_app; flights in a row also in tests/test_preflight_e2e.py
def test_three_flights_in_a_row_and_a_second_app_never_commands_the_vehicle_in_flight(hop_bench):
    """Three flights in a row with no operator action between them. During the first, a second
    `slung fly` with the same MAVLink address is refused (the port is taken), and one on the
    vehicle's other link (a ground-station port) sees the vehicle armed in the air and is
    refused having sent it nothing."""
    gcs = free_local_port(socket.SOCK_DGRAM)
    bench = hop_bench(sim_args=["--gcs-port", str(gcs)])
    hop = bench.mission
    long_hold = Path(hop).with_name("hold-6s.toml")  # the first flight lasts while the others try
    long_hold.write_text(Path(hop).read_text().replace("duration_s = 1.0", "duration_s = 6.0"))
    bench.mission = str(long_hold)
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
    bench.mission = hop
    for k in (2, 3):
        rc, out = _run_app(bench, "--yes")
        assert rc == 0 and "mission COMPLETED" in out, f"flight {k}:\n{out}"
        # the last flight left PX4 in OFFBOARD, where it is not armable without the stream
        assert "OFFBOARD (was OFFBOARD" in out, out


def test_the_pilot_takes_over_and_the_app_stops_commanding(hop_bench):
    """The safety pilot's switch to Position mid-flight (a ground station's DO_SET_MODE from
    system id 255): the app stops its setpoints at once, sends no command for the rest of the
    flight, says so, keeps logging until the pilot lands and disarms, and exits 1."""
    from pymavlink.dialects.v20 import common as mavlink

    from app.flightlog import read_log

    bench = hop_bench(sim_args=["--mavlink-allow-sysid", "245", "--mavlink-allow-sysid", "255",
                                "--stats-setpoint-times"])
    app = bench.start_app(["--status-period", "0.25"])
    app.wait_for(r"link=armed OFFBOARD IN_AIR", 60)
    gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    addr = _sim_address(bench)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.sendto(gcs.command_long_encode(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 3, 0, 0, 0, 0, 0).pack(gcs), addr)
        app.wait_for(r"the app stopped commanding", 10)
        time.sleep(3.0)  # the vehicle holds in Position; the app sends nothing
        s.sendto(gcs.command_long_encode(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 4, 6, 0, 0, 0, 0).pack(gcs), addr)
        rc = app.proc.wait(60)
    out = "\n".join(app.lines)
    assert rc == 1 and "mission NOT completed" in out and "POSCTL" in out, out
    log = read_log(bench.flight_logs()[0])
    ev = [(r.get("kind"), r.get("text")) for r in log.channels["/events"].records]
    i = next(k for k, (kind, _) in enumerate(ev) if kind == "takeover")
    after = ev[i:]
    assert not [t for kind, t in after if kind == "action"], after  # no LAND, HOLD or DISARM of its own
    assert any("setpoint stream stopped" in t for _, t in after)
    assert any(kind == "armed" and t == "disarmed" for kind, t in after)  # logged to the disarm
    # the vehicle's side: no SET_ATTITUDE_TARGET reached it 0.2 s after the takeover (MAVSDK's
    # own 20 Hz re-sending of the last setpoint stopped too); both clocks are CLOCK_MONOTONIC
    t_take = next(t for t, r in zip(log.channels["/events"].log_time_list, log.channels["/events"].records, strict=True)
                  if r.get("kind") == "takeover")
    bench.stop()
    import json

    rx = json.loads(bench.stats_path.read_text())["setpoint_rx_ns"]
    late = [t for t in rx if t > t_take + 200_000_000]
    assert not late, f"{len(late)} setpoints after the takeover, the last {(late[-1] - t_take) * 1e-9:.2f} s after"
