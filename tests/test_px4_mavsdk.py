"""The bench vehicle against the real MAVSDK (4.x native binding) over UDP on 127.0.0.1.

Each test starts its own ``slung sim`` in-process (real simulator, real endpoint, real
physics thread at real time) on free ports and connects the real MAVSDK to it as the app
does (``udpin://127.0.0.1:PORT``; the vehicle sends to it, as PX4 SITL does to 14540).
Vision comes in through MAVSDK ``set_odometry`` (estimator VISION, frame LOCAL_FRD).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import math
import socket
import time

import numpy as np
import pytest

from app.plumbing.net import free_local_port
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mocap import MocapAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.plugins.action import ActionError, ActionResult
from mavsdk.plugins.offboard import AttitudeRate, OffboardError, OffboardResult
from mavsdk.plugins.param import ParamError
from mavsdk.plugins.telemetry import FlightMode, LandedState

from app.core.frames import quat_angle_between, quat_to_rotmat, wrap_pi
from app.commands import sim as sim_cli

pytestmark = [pytest.mark.realtime, pytest.mark.timeout(60)]


# ---------------------------------------------------------------------------- the bench harness
def free_udp_port() -> int:
    return free_local_port(socket.SOCK_DGRAM)


def sim_args(*extra: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    sim_cli.add_arguments(parser)
    return parser.parse_args(["--mocap", "none", "--mavlink-bind", "127.0.0.1:0", *extra])


class Bench:
    """A running bench (``rt``: :class:`sim.bench.runtime.SimRuntime`) and MAVSDK handles."""

    def __init__(self, rt, app_port: int, gcs_port: int | None):
        self.rt = rt
        self.app_port = app_port
        self.gcs_port = gcs_port
        self.texts: list[str] = []
        self._tasks: list[asyncio.Task] = []
        self._vision_stop = asyncio.Event()

    @property
    def snap(self):
        return self.rt.vehicle.snapshot

    @property
    def commander(self):
        return self.rt.vehicle.commander

    async def connect(self, port: int):
        from mavsdk import ComponentType
        from mavsdk.asyncio import Configuration, Mavsdk

        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        ms = Mavsdk(cfg)
        await ms.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await ms.first_autopilot(timeout_s=10.0)
        assert system is not None, f"no autopilot seen on udpin://127.0.0.1:{port}"
        return ms, system

    async def collect_status_texts(self, telemetry) -> None:
        """Record every STATUSTEXT MAVSDK delivers (subscribed before this returns)."""
        subscribed = asyncio.Event()

        async def run():
            gen = telemetry.subscribe_status_text()
            first = asyncio.ensure_future(gen.__anext__())
            await asyncio.sleep(0)  # the generator has registered its MAVSDK callback
            subscribed.set()
            self.texts.append((await first).text)
            async for st in gen:
                self.texts.append(st.text)

        self._tasks.append(asyncio.create_task(run()))
        await subscribed.wait()
        await asyncio.sleep(0.05)

    def start_vision(self, mocap, hz: float = 30.0) -> None:
        """Forward the simulator's truth as a vision estimate (as the app forwards mocap):
        MAVSDK set_vision_position_estimate (VISION_POSITION_ESTIMATE, NED: what EKF2 fuses and
        takes its heading from)."""
        from mavsdk.plugins.mocap import AngleBody, Covariance, PositionBody, VisionPositionEstimate

        from app.core.px4_lab import euler_zyx_of_quat

        async def run():
            while not self._vision_stop.is_set():
                s = self.snap
                p = s.truth.pos_ned_m
                vpe = VisionPositionEstimate(position_body=PositionBody(*map(float, p)),
                                             angle_body=AngleBody(*euler_zyx_of_quat(s.truth.quat_ned_frd_wxyz)),
                                             pose_covariance=Covariance([math.nan]))
                await mocap.set_vision_position_estimate(vpe)
                await asyncio.sleep(1.0 / hz)

        self._tasks.append(asyncio.create_task(run()))

    async def wait_for(self, cond, timeout_s: float, what: str, period_s: float = 0.02):
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            v = cond()
            if v:
                return v
            await asyncio.sleep(period_s)
        raise AssertionError(f"timed out after {timeout_s} s waiting for {what}; "
                             f"mode {self.commander.nav.name}, armed {self.snap.armed}, "
                             f"pos_ned {np.round(self.snap.pos_ned_m, 3)}, texts {self.texts[-6:]}")

    async def text_seen(self, needle: str, timeout_s: float):
        return await self.wait_for(lambda: any(needle in t for t in self.texts), timeout_s, f"STATUSTEXT {needle!r}")

    async def close(self):
        self._vision_stop.set()
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            with contextlib.suppress(BaseException):
                await t


@contextlib.asynccontextmanager
async def bench(*extra: str, gcs: bool = False):
    """Start the sim (in-process) and yield a :class:`Bench`; stops everything at exit."""
    app_port = free_udp_port()
    gcs_port = free_udp_port() if gcs else None
    args = sim_args("--mavlink-port", str(app_port), *(("--gcs-port", str(gcs_port)) if gcs else ()), *extra)
    rt = sim_cli.build(args, log=lambda *a, **k: None)
    # a lab with a global origin set (SET_GPS_GLOBAL_ORIGIN): PX4's Hold, the mode these tests
    # arm and take off from, needs a global position (tests/test_px4_ekf2_lab.py: without one)
    rt.vehicle.set_global_origin()
    b = Bench(rt, app_port, gcs_port)
    try:
        yield b
    finally:
        await b.close()
        rt.stop()


async def take_off(b: Bench, action, telemetry, alt_m: float = 1.0) -> None:
    """Arm and fly PX4's Takeoff mode to ``alt_m`` (then Hold), through MAVSDK."""
    await action.set_takeoff_altitude(alt_m)  # MIS_TAKEOFF_ALT over the parameter protocol
    await b.wait_for(lambda: b.snap.vision_ok, 3.0, "vision estimate fused")
    await action.arm()
    await action.takeoff()
    await b.wait_for(lambda: b.commander.nav.name == "HOLD" and -b.snap.pos_ned_m[2] > alt_m - 0.15, 15.0,
                     f"takeoff to {alt_m} m")


# ---------------------------------------------------------------------------- tests


def plugins(system):
    return ActionAsync(system), TelemetryAsync(system), MocapAsync(system), OffboardAsync(system), ParamAsync(system)


@contextlib.asynccontextmanager
async def app_link(*extra: str):
    """A :func:`bench` with the app's MAVSDK connected on its port and STATUSTEXT recorded;
    yields ``(bench, system, (action, telemetry, mocap, offboard, param))``."""
    async with bench(*extra) as b:
        ms, system = await b.connect(b.app_port)
        try:
            p = plugins(system)
            await b.collect_status_texts(p[1])
            yield b, system, p
        finally:
            ms.destroy()


async def test_connect_identity_modes_and_refused_arming_without_vision():
    async with app_link() as (b, system, (action, tel, mocap, _, _)):
        assert (await system.autopilot_type()).name == "PX4"
        # (MAVSDK reports UNKNOWN until the first HEARTBEAT / EXTENDED_SYS_STATE is in.)
        assert await _eventually(tel.flight_mode, FlightMode.HOLD)
        assert await _eventually(tel.armed, False)
        assert await _eventually(tel.landed_state, LandedState.ON_GROUND)
        # No vision estimate: PX4 refuses to arm, and says why.
        with pytest.raises(ActionError) as err:
            await action.arm()
        assert err.value.result == ActionResult.COMMAND_DENIED
        await b.text_seen("heading estimate not stable", 3.0)
        assert not b.snap.armed
        health = await tel.health()
        assert not health.is_armable  # SYS_STATUS pre-arm bit clear
        # With vision forwarded, arming succeeds; disarm on the ground works.
        b.start_vision(mocap)
        await b.wait_for(lambda: b.snap.vision_ok, 3.0, "vision fused")
        await b.wait_for(lambda: b.snap.prearm_ok, 3.0, "pre-arm ok")
        await action.arm()
        assert b.commander.armed  # decided before the ACK went out
        await b.wait_for(lambda: b.snap.armed, 1.0, "armed snapshot")
        await b.wait_for(lambda: "Armed by external command" in b.texts, 3.0, "arm announcement")
        await action.disarm()
        assert not b.commander.armed


async def test_odometry_in_mocap_frame_is_not_fused():
    """MAVSDK's set_odometry defaults (MOCAP_NED, estimator MOCAP) are not fused by EKF2."""
    from mavsdk.plugins.mocap import Covariance, Odometry, PositionBody, Quaternion

    async with app_link() as (b, _, (action, _, mocap, _, _)):
        for _ in range(10):
            await mocap.set_odometry(Odometry(frame_id=Odometry.MavFrame.MOCAP_NED, position_body=PositionBody(0.0, 0.0, -0.1),
                                              q=Quaternion(1.0, 0.0, 0.0, 0.0), estimator_type=Odometry.MavEstimatorType.MOCAP,
                                              pose_covariance=Covariance([math.nan]), velocity_covariance=Covariance([math.nan])))
            await asyncio.sleep(0.03)
        await b.text_seen("not fused", 3.0)
        assert not b.snap.vision_ok
        with pytest.raises(ActionError):
            await action.arm()


async def test_offboard_start_needs_setpoints_then_body_rates_move_the_vehicle_in_frd():
    async with app_link() as (b, _, (action, tel, mocap, offboard, param)):
        b.start_vision(mocap)
        # MAVSDK itself refuses to start without a setpoint.
        with pytest.raises(OffboardError) as err:
            await offboard.start()
        assert err.value.result == OffboardResult.NO_SETPOINT_SET
        await take_off(b, action, tel, alt_m=1.5)
        hover = await param.get_param_float("MPC_THR_HOVER")
        assert hover == pytest.approx(b.rt.vehicle.params.get("MPC_THR_HOVER"), abs=1e-6)
        # MAVSDK sends the setpoint at once and re-sends it at 20 Hz: the stream is alive
        # (the last setpoint younger than COM_OF_LOSS_T), so OFFBOARD engages, as on PX4.
        await offboard.set_attitude_rate(AttitudeRate(0.0, 0.0, 0.0, hover))
        await asyncio.sleep(0.3)
        await offboard.start()
        await b.wait_for(lambda: b.commander.nav.name == "OFFBOARD", 1.0, "OFFBOARD")
        assert await _flight_mode_soon(tel, FlightMode.OFFBOARD)

        # Each axis: a +40 deg/s pulse, then -40 deg/s back. The simulated vehicle's body
        # rate (truth, FRD) must follow with the commanded sign on that axis only.
        rate = 40.0
        for axis in range(3):
            cmd = [0.0, 0.0, 0.0]
            cmd[axis] = rate
            v0_body = _vel_body_frd(b.snap)
            yaw0 = b.snap.euler_rad[2]
            await offboard.set_attitude_rate(AttitudeRate(*cmd, hover))
            # yaw authority is small (rotor drag torque): PX4 too reaches a yaw-rate step in ~0.7 s
            await asyncio.sleep(0.6 if axis == 2 else 0.15)
            w = await _mean_rate_frd(b, 0.1)
            assert w[axis] == pytest.approx(math.radians(rate), rel=0.25), f"axis {axis}: {np.degrees(w)}"
            others = [w[i] for i in range(3) if i != axis]
            assert max(abs(x) for x in others) < math.radians(8.0), f"axis {axis}: {np.degrees(w)}"
            # Telemetry says the same, in FRD, through MAVSDK.
            av = await tel.attitude_angular_velocity_body()
            tel_w = [av.roll_rad_s, av.pitch_rad_s, av.yaw_rad_s]
            assert tel_w[axis] > math.radians(rate) * 0.5
            cmd[axis] = -rate
            await offboard.set_attitude_rate(AttitudeRate(*cmd, hover))
            if axis == 0:
                # Rolled right and still tilted: the thrust pushes the vehicle to its right.
                await asyncio.sleep(0.05)
                assert _vel_body_frd(b.snap)[1] - v0_body[1] > 0.02
            elif axis == 1:
                # Pitched up: the thrust pushes it backwards.
                await asyncio.sleep(0.05)
                assert _vel_body_frd(b.snap)[0] - v0_body[0] < -0.02
            else:
                # Positive yaw rate FRD: heading (NED, clockwise from north) increased.
                assert wrap_pi(b.snap.euler_rad[2] - yaw0) > math.radians(rate) * 0.1
            await asyncio.sleep(0.2 if axis == 2 else 0.15)
            await offboard.set_attitude_rate(AttitudeRate(0.0, 0.0, 0.0, hover))
            await asyncio.sleep(0.3)
        # The echo of the applied setpoint (ATTITUDE_TARGET) carries type_mask 128 rates.
        assert b.commander.applied_target is not None and b.commander.applied_target.type_mask & 128
        # offboard.stop() switches to Hold, which holds position from there.
        await offboard.stop()
        await b.wait_for(lambda: b.commander.nav.name == "HOLD", 1.0, "HOLD after offboard.stop()")
        await action.kill()


async def test_offboard_loss_lands_and_disarms_on_the_ground():
    async with bench(gcs=True) as b:
        app_ms, app_sys = await b.connect(b.app_port)
        gcs_ms, gcs_sys = await b.connect(b.gcs_port)
        try:
            action, tel, mocap, offboard, _ = plugins(app_sys)
            gcs_tel = TelemetryAsync(gcs_sys)
            await b.collect_status_texts(gcs_tel)
            b.start_vision(mocap)
            await take_off(b, action, tel, alt_m=1.0)
            hover = b.rt.vehicle.params.get("MPC_THR_HOVER")
            await offboard.set_attitude_rate(AttitudeRate(0.0, 0.0, 0.0, hover))
            await asyncio.sleep(1.1)
            await offboard.start()
            await b.wait_for(lambda: b.commander.nav.name == "OFFBOARD", 1.0, "OFFBOARD")
            # The app dies: its MAVSDK (and the 20 Hz setpoint re-sends) are gone.
            b._vision_stop.set()
            t_lost = time.monotonic()
            app_ms.destroy()
            app_ms = None
            await b.text_seen("Offboard lost", 3.0)
            dt_failsafe = time.monotonic() - t_lost
            loss_t = b.rt.vehicle.params.get("COM_OF_LOSS_T")
            assert loss_t - 0.1 < dt_failsafe < loss_t + 0.8
            assert b.commander.nav.name == "LAND"
            assert any("Land" in t for t in b.texts if "Offboard lost" in t)
            vz_down = []

            def landed_and_disarmed():
                vz_down.append(float(b.snap.vel_ned_m_s[2]))
                return not b.snap.armed

            await b.wait_for(landed_and_disarmed, 15.0, "disarm after landing")
            assert b.snap.on_ground and b.snap.pos_ned_m[2] > -0.2
            # Land descends at MPC_LAND_SPEED (NED z velocity positive down), not faster:
            # PX4's 0.7 m/s below MPC_LAND_ALT2
            land_speed = b.rt.vehicle.params.get("MPC_LAND_SPEED")
            assert land_speed == pytest.approx(0.7)
            assert 0.8 * land_speed <= max(vz_down) <= 1.3 * land_speed, max(vz_down)
            await b.text_seen("Landing detected", 1.0)
            await b.text_seen("Disarmed by landing", 1.0)
            assert await _armed_soon(gcs_tel, False)
            # PX4 v1.17: after the failsafe landing and disarm the mode is OFFBOARD again (the
            # requested one), not Hold.
            assert await _flight_mode_soon(gcs_tel, FlightMode.OFFBOARD)
            assert b.commander.nav.name == "OFFBOARD"
        finally:
            if app_ms is not None:
                app_ms.destroy()
            gcs_ms.destroy()


async def test_kill_disarms_in_flight_and_telemetry_matches_truth_in_ned():
    # Start at (x, y) = (2, -1) world z-up, facing +y (yaw 90 deg): in NED that is north -1,
    # east 2, heading 0.
    async with app_link("--start-xy", "2,-1", "--start-yaw-deg", "90") as (b, _, (action, tel, mocap, _, _)):
        b.start_vision(mocap)
        await take_off(b, action, tel, alt_m=1.0)
        await asyncio.sleep(0.5)
        pv = await tel.position_velocity_ned()
        truth = b.snap.truth  # the simulator's state (the telemetry is the EKF2 model's estimate of it)
        assert pv.position.north_m == pytest.approx(-1.0, abs=0.1)
        assert pv.position.east_m == pytest.approx(2.0, abs=0.1)
        assert pv.position.down_m == pytest.approx(-1.1, abs=0.1)
        np.testing.assert_allclose([pv.position.north_m, pv.position.east_m, pv.position.down_m], truth.pos_ned_m, atol=0.05)
        np.testing.assert_allclose([pv.velocity.north_m_s, pv.velocity.east_m_s, pv.velocity.down_m_s], truth.vel_ned_m_s, atol=0.1)
        q = await tel.attitude_quaternion()
        assert quat_angle_between([q.w, q.x, q.y, q.z], b.snap.quat_ned_frd_wxyz) < math.radians(3.0)
        e = await tel.attitude_euler()
        assert abs(wrap_pi(math.radians(e.yaw_deg))) < math.radians(5.0)  # facing north
        odo = await tel.odometry()
        np.testing.assert_allclose([odo.position_body.x_m, odo.position_body.y_m, odo.position_body.z_m], b.snap.pos_ned_m, atol=0.05)
        assert await _eventually(tel.landed_state, LandedState.IN_AIR)
        bat = await tel.battery()
        assert bat.voltage_v == pytest.approx(b.snap.battery_v, abs=0.05)
        assert 0.0 < bat.remaining_percent <= 100.0
        health = await tel.health()
        assert health.is_armable
        # A plain disarm in the air is refused; kill (force) disarms at once.
        with pytest.raises(ActionError) as err:
            await action.disarm()
        assert err.value.result == ActionResult.COMMAND_DENIED
        assert b.snap.armed
        z0 = b.snap.pos_ned_m[2]
        await action.kill()
        assert not b.commander.armed
        await asyncio.sleep(0.3)
        assert not b.snap.armed and b.snap.command.thrust_norm == 0.0
        assert b.snap.pos_ned_m[2] > z0 + 0.2  # falling (NED z grows downwards)
        assert await _armed_soon(tel, False)


async def test_parameters_read_and_set_over_mavlink():
    async with app_link("--px4-param", "COM_OF_LOSS_T=0.8") as (b, _, (_, _, _, _, param)):
        assert await param.get_param_float("COM_OF_LOSS_T") == pytest.approx(0.8)
        assert await param.get_param_int("COM_OBL_RC_ACT") == 4
        await param.set_param_int("COM_OBL_RC_ACT", 5)
        assert await param.get_param_int("COM_OBL_RC_ACT") == 5
        assert b.rt.vehicle.params.get("COM_OBL_RC_ACT") == 5
        await param.set_param_float("COM_OF_LOSS_T", 1.5)
        assert b.rt.vehicle.params.get("COM_OF_LOSS_T") == pytest.approx(1.5)
        # Wrong type: an INT32 parameter read as float is an error, as on PX4.
        with pytest.raises(ParamError):
            await param.get_param_float("COM_OBL_RC_ACT")
        # Out of range: refused, value unchanged, reason announced.
        with pytest.raises(ParamError):
            await param.set_param_float("COM_OF_LOSS_T", 100.0)
        assert b.rt.vehicle.params.get("COM_OF_LOSS_T") == pytest.approx(1.5)
        await b.text_seen("COM_OF_LOSS_T", 2.0)
        allp = await param.get_all_params()
        names = {p.name for p in allp.int_params} | {p.name for p in allp.float_params}
        assert {"COM_OF_LOSS_T", "COM_OBL_RC_ACT", "COM_DISARM_PRFLT", "MPC_THR_HOVER"} <= names


# ---------------------------------------------------------------------------- helpers
def _vel_body_frd(snap) -> np.ndarray:
    return quat_to_rotmat(snap.quat_ned_frd_wxyz).T @ np.asarray(snap.vel_ned_m_s)


async def _mean_rate_frd(b, span_s: float) -> np.ndarray:
    """Mean truth body rate FRD over the next ``span_s`` (sampled from the snapshots)."""
    samples = []
    t_end = time.monotonic() + span_s
    while time.monotonic() < t_end:
        samples.append(np.asarray(b.snap.rate_frd_rad_s))
        await asyncio.sleep(0.004)
    return np.mean(samples, axis=0)


async def _eventually(getter, expected, timeout_s: float = 2.5) -> bool:
    """True once ``await getter() == expected`` (telemetry arrives at its stream rate)."""
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if await getter() == expected:
            return True
        await asyncio.sleep(0.05)
    return False


async def _flight_mode_soon(tel, mode, timeout_s: float = 2.5) -> bool:
    return await _eventually(tel.flight_mode, mode, timeout_s)


async def _armed_soon(tel, armed: bool, timeout_s: float = 2.5) -> bool:
    return await _eventually(tel.armed, armed, timeout_s)


async def test_raw_mavlink_acks_unsupported_requests_and_vision_position_estimate():
    """What MAVSDK does not exercise, with pymavlink on the offboard port: every command gets
    an ACK of its id, unknown ones UNSUPPORTED; AUTOPILOT_VERSION on request; message
    intervals; VISION_POSITION_ESTIMATE counts as vision; setpoints are not applied outside
    OFFBOARD."""
    import os

    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink.dialects.v20 import common as mavlink

    async with bench() as b:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", b.app_port))
        sock.settimeout(0.05)
        mav = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
        vehicle_addr = b.rt.endpoint.local_address
        loop = asyncio.get_running_loop()

        def send(msg):
            sock.sendto(msg.pack(mav), vehicle_addr)

        async def receive(pred, timeout_s=2.0):
            t_end = time.monotonic() + timeout_s
            rx = mavlink.MAVLink(None)
            while time.monotonic() < t_end:
                try:
                    data = await loop.run_in_executor(None, sock.recv, 65535)
                except TimeoutError:
                    continue
                for m in rx.parse_buffer(data) or []:
                    if pred(m):
                        return m
            raise AssertionError("expected message not received")

        try:
            hb = await receive(lambda m: m.get_type() == "HEARTBEAT")
            assert hb.autopilot == mavlink.MAV_AUTOPILOT_PX4 and hb.type == mavlink.MAV_TYPE_QUADROTOR
            assert hb.custom_mode == (3 << 24) | (4 << 16) and hb.system_status == mavlink.MAV_STATE_STANDBY
            send(mavlink.MAVLink_command_long_message(1, 1, 31010, 0, 0, 0, 0, 0, 0, 0, 0))
            ack = await receive(lambda m: m.get_type() == "COMMAND_ACK" and m.command == 31010)
            assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED
            send(mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                                      mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0))
            ver = await receive(lambda m: m.get_type() == "AUTOPILOT_VERSION")
            assert ver.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
            assert ver.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
            # ATTITUDE_QUATERNION off, then back to its default rate.
            mid = mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
            send(mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, mid, -1, 0, 0, 0, 0, 0))
            ack = await receive(lambda m: m.get_type() == "COMMAND_ACK" and m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL)
            assert ack.result == mavlink.MAV_RESULT_ACCEPTED and b.rt.endpoint.stream_hz[mid] == 0.0
            send(mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, mid, 0, 0, 0, 0, 0, 0))
            await receive(lambda m: m.get_type() == "ATTITUDE_QUATERNION")
            # Setpoints outside OFFBOARD are recorded, never applied.
            assert not b.snap.vision_ok
            for _ in range(5):
                send(mavlink.MAVLink_vision_position_estimate_message(int(time.time() * 1e6), 0.0, 0.0, -0.1, 0.0, 0.0, 0.0,
                                                                      [math.nan] + [0.0] * 20, 0))
                send(mavlink.MAVLink_set_attitude_target_message(0, 1, 1, 128, [1.0, 0.0, 0.0, 0.0], 1.0, 0.0, 0.0, 0.9))
                await asyncio.sleep(0.03)
            await b.wait_for(lambda: b.snap.vision_ok, 1.0, "vision from VISION_POSITION_ESTIMATE")
            assert b.commander.stats.setpoints_received >= 5 and b.commander.applied_target is None
            send(mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
            ack = await receive(lambda m: m.get_type() == "COMMAND_ACK" and m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM)
            assert ack.result == mavlink.MAV_RESULT_ACCEPTED and ack.target_system == 245
            await asyncio.sleep(0.2)
            assert b.snap.armed and b.snap.command.thrust_norm < 0.2  # Hold on the ground: idle, not 0.9
            # A mode the bench vehicle does not fly (Altitude: no RC sticks to model): DENIED with a reason.
            send(mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 2, 0, 0, 0, 0, 0))
            ack = await receive(lambda m: m.get_type() == "COMMAND_ACK" and m.command == mavlink.MAV_CMD_DO_SET_MODE)
            assert ack.result == mavlink.MAV_RESULT_DENIED
            txt = await receive(lambda m: m.get_type() == "STATUSTEXT" and "not available" in m.text)
            assert "ALTCTL" in txt.text
        finally:
            sock.close()


async def test_raw_mavlink_telemetry_streams_at_their_rates_and_echo_the_applied_setpoint():
    """On the wire, as PX4 sends it: every telemetry stream of DEFAULT_STREAM_HZ arrives at
    its rate (within a band wide enough for a loaded 2-core machine, narrow enough that a
    missing, halved or doubled stream fails), and in OFFBOARD the ATTITUDE_TARGET echo carries
    exactly the body rates, thrust and type_mask that were sent (float32 on the wire)."""
    import os

    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink.dialects.v20 import common as mavlink

    from sim.px4.mavlink_endpoint import DEFAULT_STREAM_HZ

    async with bench() as b:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", b.app_port))
        sock.settimeout(0.02)
        mav = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
        rx = mavlink.MAVLink(None)
        vehicle_addr = b.rt.endpoint.local_address
        loop = asyncio.get_running_loop()
        rates, thrust, mask = (0.1, -0.2, 0.05), 0.2, 128  # 128: attitude ignored, body rates FRD + thrust

        def send(msg):
            sock.sendto(msg.pack(mav), vehicle_addr)

        def vision_and_setpoint():
            send(mavlink.MAVLink_vision_position_estimate_message(int(time.time() * 1e6), 0.0, 0.0, -0.1, 0.0, 0.0, 0.0,
                                                                  [math.nan] + [0.0] * 20, 0))
            send(mavlink.MAVLink_set_attitude_target_message(0, 1, 1, mask, [1.0, 0.0, 0.0, 0.0], *rates, thrust))

        async def collect(span_s: float, feed: bool) -> dict[str, list]:
            got: dict[str, list] = {}
            t_end = time.monotonic() + span_s
            next_feed = time.monotonic()
            while time.monotonic() < t_end:
                if feed and time.monotonic() >= next_feed:
                    vision_and_setpoint()
                    next_feed += 0.02
                try:
                    data = await loop.run_in_executor(None, sock.recv, 65535)
                except TimeoutError:
                    continue
                for m in rx.parse_buffer(data) or []:
                    got.setdefault(m.get_type(), []).append(m)
            return got

        try:
            # Armed in OFFBOARD on the ground (rates on the legs do nothing), so that every stream,
            # ATTITUDE_TARGET included, is sent.
            await collect(0.4, feed=True)
            await b.wait_for(lambda: b.snap.vision_ok, 2.0, "vision from VISION_POSITION_ESTIMATE")
            send(mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
            await collect(1.1, feed=True)  # setpoints streaming before OFFBOARD
            send(mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0))
            await collect(0.2, feed=True)
            assert b.snap.armed and b.commander.nav.name == "OFFBOARD", b.texts
            span = 2.0
            got = await collect(span, feed=True)
            names = {mid: mavlink.mavlink_map[mid].msgname for mid in DEFAULT_STREAM_HZ}
            # PX4's onboard-link rates (ATTITUDE 100, ATTITUDE_QUATERNION 50, ATTITUDE_TARGET 10
            # Hz measured on PX4 v1.17 SITL; the others PX4's MAVLINK_MODE_ONBOARD defaults)
            px4_hz = {"HEARTBEAT": 1.0, "ATTITUDE": 100.0, "ATTITUDE_QUATERNION": 50.0, "ATTITUDE_TARGET": 10.0,
                      "LOCAL_POSITION_NED": 30.0, "ODOMETRY": 30.0, "EXTENDED_SYS_STATE": 5.0, "SYS_STATUS": 5.0,
                      "BATTERY_STATUS": 0.5, "ESTIMATOR_STATUS": 1.0}
            assert {names[mid]: hz for mid, hz in DEFAULT_STREAM_HZ.items()} == px4_hz
            for mid, hz in DEFAULT_STREAM_HZ.items():
                n = len(got.get(names[mid], []))
                expected = hz * span
                # 1-2 Hz streams: +/- one message; faster ones: -25 % / +15 % of the count
                lo, hi = (expected - 1, expected + 1) if hz < 5 else (0.75 * expected, 1.15 * expected)
                assert lo <= n <= hi, f"{names[mid]}: {n} messages in {span} s, expected {expected:g} ({hz:g} Hz)"
            for m in got["ATTITUDE_TARGET"]:
                assert m.type_mask == mask
                assert (m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate) == pytest.approx(rates, abs=1e-7)
                assert m.thrust == pytest.approx(thrust, abs=1e-7)
            # the echo is in NED telemetry alongside: landed state on the ground, armed health bit set
            assert got["EXTENDED_SYS_STATE"][-1].landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
            st = got["SYS_STATUS"][-1]
            assert st.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK
            assert got["HEARTBEAT"][-1].base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        finally:
            sock.close()


async def test_stray_bytes_garbage_and_a_bad_arm_command_leave_mavsdk_arming():
    """While the real MAVSDK is connected, another sender throws stray bytes and garbage at
    the vehicle between MAVSDK's datagrams and a third sends COMPONENT_ARM_DISARM with
    param1 = 5: the arm with 5 is denied and said (MAVSDK sees the STATUSTEXT), the garbage
    sender gets no telemetry, and MAVSDK then arms, and disarms, as usual."""
    import os

    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink.dialects.v20 import common as mavlink

    async with app_link("--mavlink-allow-sysid", "245", "--mavlink-allow-sysid", "246") as (b, _, (action, tel, mocap, _, _)):
        ep = b.rt.endpoint
        vehicle_addr = ep.local_address
        junk_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        bad_arm_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        bad_arm_sock.bind(("127.0.0.1", 0))
        bad_arm_addr = bad_arm_sock.getsockname()
        stop = asyncio.Event()

        async def throw_junk():
            k = 0
            while not stop.is_set():
                junk_sock.sendto(b"\xfd" if k % 2 else bytes([0xFD, 0x20, 0x00, 0x00, k & 0xFF]), vehicle_addr)
                k += 1
                await asyncio.sleep(0.005)

        junk_task = asyncio.create_task(throw_junk())
        try:
            await asyncio.sleep(0.5)  # junk between MAVSDK's heartbeats before anything else
            b.start_vision(mocap)
            await b.wait_for(lambda: b.snap.prearm_ok, 5.0, "pre-arm ok")
            mav = mavlink.MAVLink(None, srcSystem=246, srcComponent=190)  # allowed by app_link below
            bad_arm_sock.sendto(mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                                                     5.0, 0, 0, 0, 0, 0, 0).pack(mav), vehicle_addr)
            await b.text_seen("Unsupported ARM_DISARM param: 5.000", 5.0)
            assert not b.commander.armed
            await action.arm()
            assert b.commander.armed
            assert await _armed_soon(tel, True)
            await action.disarm()
            assert not b.commander.armed
        finally:
            stop.set()
            await junk_task
            junk_sock.setblocking(False)
            got_junk = []
            with contextlib.suppress(BlockingIOError):
                while True:
                    got_junk.append(junk_sock.recv(65535))
            junk_sock.close()
            bad_arm_sock.close()
        assert got_junk == []  # garbage never makes its sender a telemetry destination
        assert ep.rx.bad_datagrams >= 20 and ep.rx.bad_bytes >= ep.rx.bad_datagrams
        assert ep.peers == [bad_arm_addr]  # a valid sender; MAVSDK's port is a target already, not a peer
