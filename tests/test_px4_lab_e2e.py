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
from sim.bench.rig import Bench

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
    # set on the vehicle (PX4 saves parameters itself): the next run finds the lab profile, and
    # EKF2_EV_CTRL (no reboot needed) already makes EKF2 fuse the vision, so it flies
    rc, out = _run_app(bench)
    assert rc == 0 and "PX4 parameter" not in out and "mission COMPLETED" in out, out


def test_three_flights_in_a_row_on_the_lab_profile(hop_bench):
    bench = hop_bench()
    for k in range(3):
        rc, out = _run_app(bench, "--yes")
        assert rc == 0, f"flight {k + 1}:\n{out}"
        assert "mission COMPLETED" in out
        if k:
            # the vehicle was left in OFFBOARD by the last flight: not armable until the stream
            assert "mode            OFFBOARD (was OFFBOARD" in out or "OFFBOARD (was OFFBOARD" in out, out
