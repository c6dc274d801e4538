"""PX4 SIH's truth as mocap (:mod:`sim.bench.sih_truth`) and a real PX4 SITL's start
(:mod:`sim.px4.sitl`), without PX4: the conversion to the world frame both ways, the datagram
scan, the rate request against a fake PX4 link that starts at 25 Hz as PX4's does, the process
entry publishing the bridge's frames on zenoh, and ``slung bench --autopilot px4-sih``'s input
checks. The flights against a real PX4 are tests/test_px4_sitl.py (marker ``px4_sitl``)."""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from app.core.frames import quat_enu_flu_to_ned_frd, quat_ned_frd_to_enu_flu, rotmat_from_euler_zyx, rotmat_to_quat, \
    yaw_of_quat
from slung_wire.mocap_types import ROLE_VEHICLE
from app.plumbing.net import free_local_port
from slung_wire import codec, keys
from mocap_bridge.subscriber import MocapSubscriber
from mocap_bridge.zenoh_config import ZenohSettings, open_session
from sim.bench import sih_truth as st
from sim.px4 import sitl

from helpers import random_unit_quaternions, run_cli

REPO = Path(__file__).resolve().parents[1]
#: SIH's default home (sih_params.c), as HIL_STATE_QUATERNION carries it
LAT0_E7, LON0_E7, ALT0_MM = 473977420, 85455940, 489400


# ---- conversion -------------------------------------------------------------------------------
def test_origin_is_the_first_valid_sample_and_the_floor_is_z_zero():
    c = st.TruthConverter()
    assert c.body(0, 0, 0, (0.0, 0.0, 0.0, 0.0)) is None  # PX4 before SIH published: zeroed topics
    assert c.body(LAT0_E7, LON0_E7, ALT0_MM, (0.0, 0.0, 0.0, 0.0)) is None  # zero quaternion
    b = c.body(LAT0_E7, LON0_E7, ALT0_MM, (1.0, 0.0, 0.0, 0.0))
    assert c.invalid == 2 and b.role == ROLE_VEHICLE and b.tracked
    assert b.pos_world_m == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)
    assert c.origin == st.GeoOrigin(47.397742, 8.545594, 489.4)
    # 1 m up, 1e-5 deg north (1.112 m) and east (1.112 cos(lat) m): world x east, y north, z up
    b2 = c.body(LAT0_E7 + 100, LON0_E7 + 100, ALT0_MM + 1000, (1.0, 0.0, 0.0, 0.0))
    arc = math.radians(1e-5) * st.EARTH_RADIUS_M
    x, y, z = b2.pos_world_m
    assert x == pytest.approx(arc * math.cos(math.radians(47.397742)), rel=1e-6)
    assert y == pytest.approx(arc, rel=1e-6) and z == pytest.approx(1.0, abs=1e-9)


def test_a_vehicle_sunk_through_sihs_ground_is_published_on_the_floor():
    # SIH's ground gives way while the rotors carry the weight (9 cm after PX4's Land): a lab
    # floor does not, so the height is held at z = 0 (counted); without the hold, the truth
    c = st.TruthConverter()
    c.body(LAT0_E7, LON0_E7, ALT0_MM, (1.0, 0.0, 0.0, 0.0))
    b = c.body(LAT0_E7, LON0_E7, ALT0_MM - 90, (1.0, 0.0, 0.0, 0.0))
    assert b.pos_world_m[2] == 0.0 and c.floored == 1
    raw = st.TruthConverter(floor_z_m=None)
    raw.body(LAT0_E7, LON0_E7, ALT0_MM, (1.0, 0.0, 0.0, 0.0))
    assert raw.body(LAT0_E7, LON0_E7, ALT0_MM - 90, (1.0, 0.0, 0.0, 0.0)).pos_world_m[2] == pytest.approx(-0.09)


def test_capture_grid_stamps_fit_the_frame_numbers_whatever_the_arrival():
    g = st.CaptureGrid(4000)
    # steady, late by up to a period, a gap, a burst of three read at once, two within one slot
    got = [g.stamps(1_000_000)[0], g.stamps(1_004_100)[0], g.stamps(1_008_300)[0], g.stamps(1_019_000)[0],
           *g.stamps(1_031_500, 3), g.stamps(1_032_000)[0], g.stamps(1_032_500)[0], g.stamps(1_033_000)[0]]
    assert got[:4] == [(1, 1_000_000), (2, 1_004_000), (3, 1_008_000), (5, 1_016_000)]
    assert got[4:7] == [(6, 1_020_000), (7, 1_024_000), (8, 1_028_000)]  # the burst: the slots before it
    assert got[7] == (9, 1_032_000)
    assert got[8] == (10, 1_036_000)            # the slot taken: the next one, at most a period ahead
    assert got[9] is None and g.crowded == 1    # no free slot within a period: dropped, counted
    numbers = [x[0] for x in got if x]
    assert numbers == sorted(set(numbers))
    assert all(c == 1_000_000 + (n - 1) * 4000 for n, c in (x for x in got if x))
    with pytest.raises(ValueError):
        st.CaptureGrid(100)


def test_projection_matches_px4s_map_projection_and_keeps_millimetres_over_the_lab():
    o = st.GeoOrigin(47.397742, 8.545594, 489.4)
    # a 3 m x 3 m lab: PX4's azimuthal equidistant projection vs the flat-earth arc lengths
    for dlat, dlon in ((2.7e-5, 0.0), (0.0, 4.0e-5), (-2.7e-5, -4.0e-5)):
        n, e = st.project_north_east(o.lat_deg + dlat, o.lon_deg + dlon, o)
        lat = math.radians(o.lat_deg + dlat)
        assert n == pytest.approx(math.radians(dlat) * st.EARTH_RADIUS_M, abs=1e-4)
        assert e == pytest.approx(math.radians(dlon) * st.EARTH_RADIUS_M * math.cos(lat), abs=1e-4)
    assert st.project_north_east(o.lat_deg, o.lon_deg, o) == (0.0, 0.0)


def test_attitude_ned_frd_to_enu_flu_both_ways():
    # level, nose north (NED identity) -> FLU in ENU: the body x axis along world +y, yaw 90 deg
    q = st.truth_quat_world((1.0, 0.0, 0.0, 0.0))
    assert yaw_of_quat(q) == pytest.approx(math.pi / 2)
    # level, nose east (NED yaw +90 deg) -> world identity
    q_east = rotmat_to_quat(rotmat_from_euler_zyx(0.0, 0.0, math.pi / 2))
    assert st.truth_quat_world(q_east) == pytest.approx((1.0, 0.0, 0.0, 0.0), abs=1e-12)
    # every attitude round-trips through the project's converters
    for q_ned in random_unit_quaternions(np.random.default_rng(3), 200):
        q_w = st.truth_quat_world(q_ned)
        assert abs(math.sqrt(sum(c * c for c in q_w)) - 1.0) < 1e-12
        back = quat_enu_flu_to_ned_frd(q_w)
        assert abs(float(np.dot(back, q_ned))) == pytest.approx(1.0, abs=1e-12)
        assert np.allclose(q_w, quat_ned_frd_to_enu_flu(q_ned))


def test_frames_are_the_bridges_wire_format():
    from slung_wire.mocap_types import MocapFrame

    c = st.TruthConverter()
    c.body(LAT0_E7, LON0_E7, ALT0_MM, (1.0, 0.0, 0.0, 0.0))
    q = rotmat_to_quat(rotmat_from_euler_zyx(0.1, -0.2, 0.3))
    b = c.body(LAT0_E7 + 5, LON0_E7 - 7, ALT0_MM + 1234, tuple(q))
    f = MocapFrame(frame_number=2, capture_time_us=123456, bridge_rx_time_ns=789, bodies=(b,))
    back = codec.decode_frame(codec.encode_frame(f))
    assert (back.frame_number, back.capture_time_us, back.bridge_rx_time_ns) == (2, 123456, 789)
    assert len(back.bodies) == 1 and back.bodies[0].role == ROLE_VEHICLE and back.bodies[0].tracked
    assert back.bodies[0].pos_world_m == b.pos_world_m and back.bodies[0].quat_wxyz == b.quat_wxyz
    assert math.isnan(back.bodies[0].residual_mm)  # unknown, as the bridge says for a body without a fit


def test_origin_parse_and_checks():
    assert st.GeoOrigin.parse("47.1, 8.5, 400") == st.GeoOrigin(47.1, 8.5, 400.0)
    for bad in ("47.1,8.5", "a,b,c", "95,0,0", "0,200,0", "0,0,nan"):
        with pytest.raises(ValueError):
            st.GeoOrigin.parse(bad)


# ---- MAVLink ------------------------------------------------------------------------------------
def _mav(sysid: int = 4) -> mavlink.MAVLink:
    return mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)


def _hil(mav, lat=LAT0_E7, lon=LON0_E7, alt=ALT0_MM, q=(1.0, 0.0, 0.0, 0.0)) -> bytes:
    return mavlink.MAVLink_hil_state_quaternion_message(0, list(q), 0, 0, 0, lat, lon, alt, 0, 0, 0, 0, 0, 0, 0, 0
                                                         ).pack(mav)


def test_datagram_scan_decodes_only_truth_and_acks_skipping_the_rest():
    mav = _mav()
    act = mavlink.MAVLink_hil_actuator_controls_message(0, [0.5] * 16, 0, 0).pack(mav)
    ack = mavlink.MAVLink_command_ack_message(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0).pack(mav)
    hil = _hil(mav, lat=LAT0_E7 + 3)
    corrupt = bytearray(_hil(mav))
    corrupt[-1] ^= 0xFF
    data = b"\x00\x13" + act + hil + bytes(corrupt) + ack + hil[:20]
    msgs = st.wanted_messages(data, _mav())
    assert [m.get_msgId() for m in msgs] == [115, 77]
    assert msgs[0].lat == LAT0_E7 + 3


class FakePx4SihLink:
    """PX4's SIH link as far as the publisher sees it: HIL_STATE_QUATERNION at 25 Hz to the
    listener's port, MAV_CMD_SET_MESSAGE_INTERVAL acknowledged and obeyed (to the sender)."""

    def __init__(self, listen_port: int):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.001)
        self.port = self.sock.getsockname()[1]
        self.dest = ("127.0.0.1", listen_port)
        self.interval_s = 1 / 25
        self.requests = 0
        self.mav = _mav()
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        t_next, k = time.monotonic(), 0
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(2048)
                for m in self.mav.parse_buffer(data) or []:
                    if m.get_type() == "COMMAND_LONG" and m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
                        self.requests += 1
                        assert int(m.param1) == 115
                        self.interval_s = m.param2 * 1e-6
                        self.dest = addr
                        self.sock.sendto(mavlink.MAVLink_command_ack_message(m.command, 0).pack(self.mav), addr)
            except TimeoutError:
                pass
            if time.monotonic() >= t_next:
                t_next += self.interval_s
                k += 1
                try:
                    self.sock.sendto(_hil(self.mav, lat=LAT0_E7 + k % 7, alt=ALT0_MM + k), self.dest)
                except OSError:
                    pass

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self.thread.join(2)
        self.sock.close()


@pytest.mark.realtime
@pytest.mark.timeout(60)
def test_publisher_asks_px4_for_its_rate_and_streams_consecutive_frames():
    listen = free_local_port(socket.SOCK_DGRAM)
    frames, statuses = [], []
    with FakePx4SihLink(listen) as px4:
        pub = st.SihTruthPublisher(listen, frames.append, px4_port=px4.port, rate_hz=250, status_period_s=0.5,
                                   on_status=lambda line, ok: statuses.append((line, ok)))
        t = threading.Thread(target=pub.run, daemon=True)
        t.start()
        try:
            deadline = time.monotonic() + 20
            while time.monotonic() < deadline and not (len(statuses) >= 3 and statuses[-1][1]):
                time.sleep(0.1)
        finally:
            pub.stop()
            t.join(5)
            pub.close()
    assert px4.requests >= 1 and pub.stats.ack == "ACCEPTED"
    assert statuses[-1][1], statuses
    assert "[sih-truth] streaming" in statuses[-1][0] and "ACCEPTED" in statuses[-1][0]
    assert max(pub.stats.rates) > 150, pub.stats.rates
    # QTM's stamps: increasing frame numbers, capture times on the grid of SIH's step
    nums = [f.frame_number for f in frames]
    assert nums == sorted(set(nums)) and nums[0] == 1
    c0 = frames[0].capture_time_us
    assert all(f.capture_time_us == c0 + (f.frame_number - 1) * 4000 for f in frames)
    assert len(frames) > 0.5 * (nums[-1] - nums[0])  # most slots filled once the rate is up
    assert all(f.body(ROLE_VEHICLE).tracked for f in frames)


@pytest.mark.realtime
@pytest.mark.timeout(90)
def test_process_entry_publishes_on_zenoh_as_the_bridge_and_stops_on_sigterm(tmp_path):
    listen = free_local_port(socket.SOCK_DGRAM)
    endpoint = f"tcp/127.0.0.1:{free_local_port(socket.SOCK_STREAM)}"
    with FakePx4SihLink(listen) as px4:
        log = open(tmp_path / "truth.log", "w")
        proc = subprocess.Popen([sys.executable, "-m", "sim.bench.sih_truth", "--listen-port", str(listen),
                                 "--px4-port", str(px4.port), "--zenoh-listen", endpoint, "--prefix", "px4t",
                                 "--status-period", "0.5"], cwd=str(REPO), stdout=log, stderr=subprocess.STDOUT,
                                env=dict(os.environ, PYTHONUNBUFFERED="1"), start_new_session=True)
        try:
            got = []
            deadline = time.monotonic() + 30
            while "streaming" not in (tmp_path / "truth.log").read_text() and time.monotonic() < deadline:
                time.sleep(0.1)
            session = open_session(ZenohSettings(connect=(endpoint,)))
            sub = MocapSubscriber(session, keys.frame_key("px4t"), ring_capacity=4096,
                                  on_frame=lambda f, t: got.append(f))
            try:
                while len(got) < 100 and time.monotonic() < deadline:
                    time.sleep(0.05)
            finally:
                sub.close()
                session.close()
            proc.send_signal(signal.SIGTERM)
            rc = proc.wait(10)
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(5)
            log.close()
    text = (tmp_path / "truth.log").read_text()
    assert len(got) >= 100, text[-2000:]
    assert rc == 0 and "[sih-truth] stopped:" in text, text[-2000:]
    assert all(f.bodies[0].role == ROLE_VEHICLE and f.bodies[0].tracked for f in got)
    nums = [f.frame_number for f in got]
    assert nums == sorted(nums)


def test_process_entry_refuses_bad_input_with_one_line():
    r = subprocess.run([sys.executable, "-m", "sim.bench.sih_truth", "--listen-port", "19413", "--origin", "1,2"],
                       cwd=str(REPO), capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "origin '1,2': expected LAT,LON,ALT" in r.stderr


# ---- PX4 SITL's start ---------------------------------------------------------------------------
def test_ports_of_an_instance_follow_px4s_posix_startup():
    p = sitl.Px4Ports(4)
    assert (p.offboard_local, p.offboard_remote, p.gcs_local, p.sih_local, p.sih_remote, p.sysid) == \
        (14584, 14544, 18574, 19454, 19414, 5)
    assert p.mavsdk_url == "udpin://127.0.0.1:14544"
    assert st.sih_ports(4) == (19454, 19414)


def test_choose_instance_skips_a_running_px4_and_busy_ports(tmp_path, monkeypatch):
    import fcntl

    monkeypatch.setattr(sitl, "LOCK_FILE", str(tmp_path / "px4_lock-{}"))
    busy = {sitl.Px4Ports(4).sih_remote}
    monkeypatch.setattr(sitl, "_udp_port_free", lambda port: port not in busy)
    held = tmp_path / "px4_lock-3"
    fd = os.open(held, os.O_RDWR | os.O_CREAT)
    r, w = os.pipe()
    child = os.fork()
    if child == 0:  # a "PX4" of instance 3: another process holds its lock
        try:
            fcntl.lockf(fd, fcntl.LOCK_EX)
            os.write(w, b"x")
            time.sleep(30)
        finally:
            os._exit(0)
    try:
        os.read(r, 1)
        assert sitl.px4_lock_held(3) and not sitl.px4_lock_held(5)
        assert "a PX4 runs it" in sitl.instance_problem(3)
        assert "19414" in sitl.instance_problem(4)
        assert sitl.choose_instance() == 5
        assert "outside 0..9" in sitl.instance_problem(10)
        with pytest.raises(RuntimeError, match="no free PX4 instance"):
            sitl.choose_instance((3, 4))
    finally:
        os.kill(child, signal.SIGKILL)
        os.waitpid(child, 0)
        os.close(fd)


def test_environment_is_the_sih_quad_with_the_parameters_and_nothing_of_the_callers_px4():
    env = sitl.px4_environment({"PATH": "/bin", "PX4_PARAM_MPC_XY_VEL_MAX": "3", "PX4_SIM_SPEED_FACTOR": "5"},
                               {**sitl.VISION_ONLY_PARAMS, "COM_OBL_RC_ACT": "4"})
    assert env["PATH"] == "/bin" and "PX4_PARAM_MPC_XY_VEL_MAX" not in env and "PX4_SIM_SPEED_FACTOR" not in env
    assert (env["PX4_SIMULATOR"], env["PX4_SIM_MODEL"], env["PX4_SYS_AUTOSTART"]) == ("sihsim", "sihsim_quadx", "10040")
    assert env["PX4_PARAM_EKF2_EV_CTRL"] == "15" and env["PX4_PARAM_SYS_HAS_GPS"] == "0"
    assert env["PX4_PARAM_COM_OBL_RC_ACT"] == "4"
    assert not sitl.expects_gps(sitl.VISION_ONLY_PARAMS) and sitl.expects_gps({})
    assert sitl.px4_command(Path("/b/bin/px4"), Path("/b/etc"), 3, Path("/r")) == \
        ["/b/bin/px4", "-i", "3", "-d", "-w", "/r", "/b/etc"]


def test_parameter_input_forms(tmp_path):
    assert sitl.parse_param_assignment("EKF2_EV_DELAY=5") == ("EKF2_EV_DELAY", "5")
    for bad in ("EKF2_EV_DELAY", "ekf2_ev_delay=5", "EKF2_EV_DELAY=five", "A_NAME_LONGER_THAN_16=1"):
        with pytest.raises(ValueError):
            sitl.parse_param_assignment(bad)
    f = tmp_path / "lab.params"
    f.write_text("# lab\nEKF2_EV_CTRL 15\nEKF2_HGT_REF=3\n1\t1\tEKF2_EV_DELAY\t6.5\t9\n")
    assert sitl.read_param_file(f) == {"EKF2_EV_CTRL": "15", "EKF2_HGT_REF": "3", "EKF2_EV_DELAY": "6.5"}
    f.write_text("EKF2_EV_CTRL\n")
    with pytest.raises(ValueError, match="lab.params:1"):
        sitl.read_param_file(f)


def _fake_build(tmp_path: Path) -> Path:
    """The layout of a PX4 SITL build folder (nothing runs it)."""
    b = tmp_path / "build"
    (b / "bin").mkdir(parents=True)
    (b / "etc" / "init.d-posix" / "airframes").mkdir(parents=True)
    (b / "etc" / "init.d-posix" / "rcS").write_text("")
    (b / "etc" / "init.d-posix" / "airframes" / "10040_sihsim_quadx").write_text("")
    px4 = b / "bin" / "px4"
    px4.write_text("#!/bin/sh\nexit 1\n")
    px4.chmod(0o755)
    return px4


def test_check_binary_says_what_is_missing(tmp_path):
    with pytest.raises(ValueError, match="no such file"):
        sitl.check_binary(tmp_path / "px4")
    px4 = _fake_build(tmp_path)
    assert sitl.check_binary(px4) == (px4.resolve(), (tmp_path / "build" / "etc").resolve())
    (tmp_path / "build" / "etc" / "init.d-posix" / "airframes" / "10040_sihsim_quadx").unlink()
    with pytest.raises(ValueError, match="no SIH quadrotor airframe"):
        sitl.check_binary(px4)


@pytest.mark.parametrize("args, expect", [
    (["--autopilot", "px4-sih"], "needs --px4 PATH (or $SLUNG_PX4_SITL)"),
    (["--autopilot", "px4-sih", "--px4", "/nonexistent/bin/px4"], "no such file"),
    (["--px4-instance", "4"], "--px4* options apply to --autopilot px4 and px4-sih only"),
    (["--autopilot", "px4-sih", "--px4", "{px4}", "bench"], "PX4 SIH flies a bare vehicle and this mission has a load"),
    (["--autopilot", "px4-sih", "--px4", "{px4}", "--px4-param", "EKF2_EV_CTRL"], "expected NAME=VALUE"),
    (["--autopilot", "px4-sih", "--px4", "{px4}", "--sim-arg=--seed=3"], "--sim-arg: applies to the emulated bench only"),
])
def test_bench_px4_sih_refuses_bad_input_before_starting_anything(tmp_path, args, expect):
    px4 = _fake_build(tmp_path)
    env = {k: v for k, v in os.environ.items() if k != "SLUNG_PX4_SITL"}
    r = run_cli("bench", *[a.replace("{px4}", str(px4)) for a in args], "--log-dir", str(tmp_path / "logs"),
                timeout_s=120, env=env)
    assert r.returncode == 2, r.stdout + r.stderr
    assert expect in r.stderr, r.stderr
    assert not (tmp_path / "logs").exists() or not any((tmp_path / "logs").iterdir())


def test_a_vehicle_resting_below_sihs_ground_stands_on_the_floor_and_takes_off_from_it():
    """Sunk 0.2 m through SIH's ground and at rest: that height becomes the floor, so the next
    take-off is seen from its first millimetre (held at 0 it rose 0.2 m unseen); a vehicle at
    rest back on SIH's ground leaves out nothing; a hover is not a floor."""
    c = st.TruthConverter()
    q = (1.0, 0.0, 0.0, 0.0)
    c.body(LAT0_E7, LON0_E7, ALT0_MM, q)
    for _ in range(5):   # sinking: held at the floor
        assert c.body(LAT0_E7, LON0_E7, ALT0_MM - 150, q).pos_world_m[2] == 0.0
    for _ in range(st.REST_SAMPLES + 1):
        b = c.body(LAT0_E7, LON0_E7, ALT0_MM - 200, q)
    assert c.sunk_m == pytest.approx(-0.2) and c.refloored == 1 and b.pos_world_m[2] == pytest.approx(0.0)
    assert c.body(LAT0_E7, LON0_E7, ALT0_MM - 190, q).pos_world_m[2] == pytest.approx(0.01)   # lifting off
    for _ in range(st.REST_SAMPLES + 1):   # a hover at 1 m (above SIH's ground): the floor stays
        c.body(LAT0_E7, LON0_E7, ALT0_MM + 800, q)
    assert c.sunk_m == pytest.approx(-0.2) and c.refloored == 1
    for _ in range(st.REST_SAMPLES + 1):   # landed on SIH's ground itself
        b = c.body(LAT0_E7, LON0_E7, ALT0_MM, q)
    assert c.sunk_m == 0.0 and c.refloored == 2 and b.pos_world_m[2] == pytest.approx(0.0)
