"""The simulator side of PX4's simulator MAVLink interface (:mod:`sim.px4.hil`), without PX4.

A synthetic PX4 (a pymavlink TCP client, as PX4's ``simulator_mavlink`` is) connects to the
:class:`HilSimulator` on a free port, sends HIL_ACTUATOR_CONTROLS and reads HIL_SENSOR /
HIL_STATE_QUATERNION. Simulated time throughout: the server steps only when the peer answers
(lockstep), so nothing here depends on wall-clock pacing except the time-outs under test.

Motor order (PX4 quad-X, ``CA_ROTOR0..3``): 1 front-right CCW, 2 rear-left CCW, 3 front-left
CW, 4 rear-right CW. Rates are FRD: + roll = right side down, + pitch = nose up, + yaw =
clockwise seen from above.
"""

from __future__ import annotations

import dataclasses
import math
import os
import socket
import threading
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from app.core.frames import quat_to_rotmat
from app.core.params import G_M_S2
from app.core.thrust_model import curve, motor_command
from sim.physics.params import SimParams
from sim.physics.simulator import InitialCondition, Simulator
from sim.px4.hil import (
    FIELDS_ACCEL, FIELDS_BARO, FIELDS_GYRO, FIELDS_MAG, HilConfig, HilError, HilSimulator, SensorModel,
    hover_motor_command, isa_pressure_pa,
)
from sim.px4.hil_airframe import AIRFRAME_FILE, airframe_params, airframe_text
from sim.px4 import sitl
from sim.px4.sitl import read_param_file

STEP_US = 4000
QUIET = dict(accel_noise_m_s2=0.0, gyro_noise_rad_s=0.0, mag_noise_gauss=0.0, baro_noise_pa=0.0)


class Px4Peer:
    """A synthetic PX4 on the simulator link: connects, sends HIL_ACTUATOR_CONTROLS, reads."""

    def __init__(self, port: int, timeout_s: float = 20.0):
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                self.sock = socket.create_connection(("127.0.0.1", port), timeout=timeout_s)
                break
            except ConnectionRefusedError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.01)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        self.inbox: list = []
        self.received: list = []

    def send(self, msg) -> None:
        self.sock.sendall(msg.pack(self.mav))

    def actuators(self, controls, armed: bool = True, lockstep: bool = True, t_us: int = 0) -> None:
        c = [float(x) for x in controls] + [0.0] * (16 - len(controls))
        self.send(self.mav.hil_actuator_controls_encode(t_us, c, 1 | (128 if armed else 0), 1 if lockstep else 0))

    def next(self, kind: str = "HIL_SENSOR", timeout_s: float = 20.0):
        """The next message of ``kind`` (others are kept in ``received``)."""
        deadline = time.monotonic() + timeout_s
        while True:
            while self.inbox:
                m = self.inbox.pop(0)
                self.received.append(m)
                if m.get_type() == kind:
                    return m
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            self.sock.settimeout(left)
            try:
                data = self.sock.recv(65536)
            except TimeoutError:
                return None
            if not data:
                return None
            self.inbox.extend(self.mav.parse_buffer(data) or ())

    def close(self) -> None:
        """A clean close, as PX4's: FIN first, then what the simulator still sent read away
        (a socket closed with unread data in it sends a reset instead)."""
        try:
            self.sock.shutdown(socket.SHUT_WR)
            self.sock.settimeout(2.0)
            while self.sock.recv(65536):
                pass
        except OSError:
            pass
        self.sock.close()


class Served:
    """A HilSimulator serving in a thread; ``result`` / ``error`` once it ends."""

    def __init__(self, hil: HilSimulator, **kw):
        self.hil = hil
        self.result = None
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, kwargs=kw, daemon=True)
        self.thread.start()

    def _run(self, **kw):
        try:
            self.result = self.hil.serve(**kw)
        except BaseException as e:  # noqa: BLE001 - handed to the test
            self.error = e

    def join(self, timeout_s: float = 30.0):
        self.thread.join(timeout_s)
        assert not self.thread.is_alive(), "the HIL server did not end"
        return self.result


def hovering_sim(z: float = 3.0) -> Simulator:
    p = SimParams.default()
    return Simulator(p, initial=InitialCondition.hovering(p, pos_m=(0.0, 0.0, z)))


def start(sim: Simulator | None = None, **cfg) -> tuple[HilSimulator, Served, Px4Peer]:
    """A server on a free port (never PX4's 4560) that waits for the first actuator message
    (``free_run_interval_s`` long: no free-running steps), and a peer connected to it."""
    cfg.setdefault("free_run_interval_s", 20.0)
    hil = HilSimulator(sim if sim is not None else hovering_sim(), HilConfig(**cfg), port=0)
    assert hil.port not in (0, 4560)
    served = Served(hil)
    return hil, served, Px4Peer(hil.port)


def fly(peer: Px4Peer, controls, n: int, **kw) -> list:
    """Send ``n`` actuator messages, one at a time, each answered by exactly one HIL_SENSOR."""
    out = []
    for _ in range(n):
        peer.actuators(controls, **kw)
        m = peer.next("HIL_SENSOR")
        assert m is not None, "no HIL_SENSOR answered a HIL_ACTUATOR_CONTROLS"
        out.append(m)
    return out


def finish(peer: Px4Peer, served: Served):
    peer.close()
    return served.join()


# ------------------------------------------------------------------ the rotor layout (signs)
def _rate_response(controls_delta):
    """Gyro (FRD) after 0.1 s of hover outputs plus ``controls_delta``, noise off."""
    sim = hovering_sim()
    h = hover_motor_command(sim)
    hil, served, peer = start(sim, **QUIET)
    peer.next("HIL_SENSOR")
    msgs = fly(peer, [h + d for d in controls_delta], 25)
    finish(peer, served)
    last = msgs[-1]
    return np.array([last.xgyro, last.ygyro, last.zgyro])


def test_left_motors_up_rolls_right():
    """Motors 2 (rear-left) and 3 (front-left) up, 1 and 4 (right) down: the right side goes
    down, + roll rate (FRD x), and neither pitch nor yaw."""
    d = 0.05
    w = _rate_response([-d, d, d, -d])
    assert w[0] > 0.3, w
    assert abs(w[1]) < 0.01 * w[0] and abs(w[2]) < 0.05 * w[0], w


def test_front_motors_up_pitches_nose_up():
    """Motors 1 (front-right) and 3 (front-left) up: nose up, + pitch rate (FRD y)."""
    d = 0.05
    w = _rate_response([d, -d, d, -d])
    assert w[1] > 0.3, w
    assert abs(w[0]) < 0.01 * w[1] and abs(w[2]) < 0.05 * w[1], w


def test_ccw_motors_up_yaws_clockwise():
    """Motors 1 and 2 (CCW) up, 3 and 4 (CW) down: their drag torque turns the body clockwise
    seen from above, + yaw rate (FRD z); PX4's CA_ROTOR*_KM is positive for these."""
    d = 0.05
    w = _rate_response([d, d, -d, -d])
    assert w[2] > 0.01, w
    assert abs(w[0]) < 0.01 * w[2] and abs(w[1]) < 0.01 * w[2], w


def test_ground_truth_yaw_follows_the_yaw_rate():
    """HIL_STATE_QUATERNION (FRD -> NED) turns the way the gyro says: NED yaw grows with + yaw rate."""
    sim = hovering_sim()
    h = hover_motor_command(sim)
    hil, served, peer = start(sim, **QUIET)
    peer.next("HIL_SENSOR")
    fly(peer, [h + 0.1, h + 0.1, h - 0.1, h - 0.1], 100)
    finish(peer, served)
    states = [m for m in peer.received if m.get_type() == "HIL_STATE_QUATERNION"]
    w, x, y, z = states[-1].attitude_quaternion
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    assert yaw > 0.01 and states[-1].yawspeed > 0.01, (yaw, states[-1].yawspeed)


def test_a_closed_loop_on_the_link_damps_a_tumble():
    """The whole chain's signs at once: a synthetic PX4 closes an attitude and rate loop on
    what the link gives it (HIL_SENSOR gyro, HIL_STATE_QUATERNION attitude and height, all
    NED / FRD) through the project's quad-X mixer (PX4's legacy table, motor order 1..4) and
    THR_MDL_FAC inversion. Thrown into a tumble (0.6, -0.4, 0.3 rad/s), it levels and holds
    height: any sign or order error between the link and the rotor layout diverges instead."""
    from sim.physics.rate_loop import mix

    p = SimParams.default()
    ic = dataclasses.replace(InitialCondition.hovering(p, pos_m=(0.0, 0.0, 3.0)),
                             vehicle_rate_flu_rad_s=(0.6, 0.4, -0.3))  # FRD (0.6, -0.4, 0.3)
    sim = Simulator(p, initial=ic)
    hil, served, peer = start(sim, seed=11)
    fac = p.rotors.thrust_curve_fac
    hover = p.total_mass_kg * p.g_m_s2 / (4 * p.rotors.thrust_max_n)  # linear thrust through THR_MDL_FAC
    sensor = peer.next("HIL_SENSOR")
    gt = peer.next("HIL_STATE_QUATERNION")
    alt0 = gt.alt
    out_t, sat = np.zeros(4), np.zeros(6)
    worst_late = []
    for k in range(750):  # 3 s
        w, x, y, z = gt.attitude_quaternion
        roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
        pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
        gyro = np.array([sensor.xgyro, sensor.ygyro, sensor.zgyro])
        rate_sp = np.array([-6.0 * roll, -6.0 * pitch, 0.0])
        torque = np.array([0.15, 0.15, 0.2]) * (rate_sp - gyro)
        thrust = hover + 0.1 * (alt0 - gt.alt) / 1000.0 + 0.05 * gt.vz / 100.0  # alt up [mm], vz down [cm/s]
        mix(torque[0], torque[1], torque[2], thrust, out_t, sat)
        peer.actuators([motor_command(t, fac, 0.0) for t in out_t])
        sensor = peer.next("HIL_SENSOR")
        gt = peer.next("HIL_STATE_QUATERNION")
        if k >= 500:
            worst_late.append((abs(roll), abs(pitch), float(np.abs(gyro).max()), abs(gt.alt - alt0)))
    finish(peer, served)
    late = np.array(worst_late).max(axis=0)
    assert late[0] < math.radians(1.0) and late[1] < math.radians(1.0), np.degrees(late[:2])
    assert late[2] < 0.05, late[2]
    assert late[3] < 100, late[3]  # mm: the height PD holds it within 10 cm after the tumble


# ------------------------------------------------------------------ lockstep
def test_lockstep_one_sensor_per_actuator_message():
    sim = hovering_sim()
    h = hover_motor_command(sim)
    hil, served, peer = start(sim, stall_timeout_s=20.0)
    first = peer.next("HIL_SENSOR")
    assert first.time_usec == STEP_US  # PX4's clock starts one step in (a zero stamp means "none" to uORB)
    msgs = fly(peer, [h] * 4, 50)
    # time advances by exactly one step per message, and nothing comes unasked
    t = [first.time_usec] + [m.time_usec for m in msgs]
    assert np.all(np.diff(t) == STEP_US), np.diff(t)
    assert peer.next("HIL_SENSOR", timeout_s=0.3) is None
    stats = finish(peer, served)
    assert stats.sensor_msgs == 51 and stats.actuator_msgs == 50 and stats.steps == 50
    assert stats.free_run_steps == 0
    assert stats.px4_lockstep is True and stats.armed is True
    assert math.isclose(hil.sim.t_s, 50 * 0.004, abs_tol=1e-12)


def test_messages_read_together_are_at_most_one_step_each_and_the_last_wins():
    """Three HIL_ACTUATOR_CONTROLS in one TCP write: one step per read that brought any (as
    PX4's Gazebo-classic bridge), so never more steps than messages, each step answered by one
    HIL_SENSOR, and the motors end at the last message's outputs."""
    sim = hovering_sim()
    h = hover_motor_command(sim)
    hil, served, peer = start(sim)
    peer.next("HIL_SENSOR")
    burst = b"".join(peer.mav.hil_actuator_controls_encode(0, [u] * 4 + [0.0] * 12, 129, 1).pack(peer.mav)
                     for u in (0.1, 0.2, h))
    peer.sock.sendall(burst)
    first = peer.next("HIL_SENSOR")
    assert first.time_usec == 2 * STEP_US
    while peer.next("HIL_SENSOR", timeout_s=0.3) is not None:
        pass
    stats = finish(peer, served)
    assert 1 <= stats.steps <= 3 and stats.actuator_msgs == 3
    assert stats.sensor_msgs == stats.steps + 1
    assert np.allclose(hil.sim.state.motor_cmd, h)


def test_free_runs_until_px4_sends_its_first_outputs():
    """Before PX4's first HIL_ACTUATOR_CONTROLS (its modules need simulated time to start),
    the simulator steps on its own; from the first one on it waits."""
    sim = hovering_sim()
    hil, served, peer = start(sim, free_run_interval_s=0.002, stall_timeout_s=20.0)
    got = [peer.next("HIL_SENSOR") for _ in range(5)]
    assert all(m is not None for m in got)
    assert np.all(np.diff([m.time_usec for m in got]) == STEP_US)
    peer.actuators([hover_motor_command(sim)] * 4)
    # drain what free-running sent, then lockstep: silence until the next actuator message
    while peer.next("HIL_SENSOR", timeout_s=0.3) is not None:
        pass
    m = fly(peer, [hover_motor_command(sim)] * 4, 1)[0]
    assert peer.next("HIL_SENSOR", timeout_s=0.3) is None
    stats = finish(peer, served)
    assert stats.free_run_steps >= 4
    assert m.time_usec == (stats.steps + 1) * STEP_US


def test_px4_startup_messages_are_taken():
    """PX4 first sends a HEARTBEAT and asks for HIL_STATE_QUATERNION every 5000 us
    (COMMAND_LONG SET_MESSAGE_INTERVAL); the ground truth then comes at 200 Hz on 250 Hz steps."""
    sim = hovering_sim()
    h = hover_motor_command(sim)
    hil, served, peer = start(sim)
    peer.send(peer.mav.heartbeat_encode(2, 12, 0, 0, 0))
    peer.send(peer.mav.command_long_encode(0, 0, 511, 0, 115, 5000, 0, 0, 0, 0, 0))
    peer.next("HIL_SENSOR")
    fly(peer, [h] * 4, 100)
    stats = finish(peer, served)
    assert stats.px4_heartbeat and stats.state_interval_us == 5000
    n_state = sum(1 for m in peer.received if m.get_type() == "HIL_STATE_QUATERNION")
    assert 79 <= n_state <= 82, n_state  # 101 sensor steps over 0.404 s at one per 5 ms


def test_on_step_sees_every_step_and_realtime_factor_paces():
    """``on_step`` gets the simulator after each step (where the mocap model and a QTM server
    would read the same physics); ``realtime_factor`` 1 never runs ahead of the wall clock."""
    seen = []
    sim = hovering_sim()
    hil = HilSimulator(sim, HilConfig(free_run_interval_s=20.0, realtime_factor=1.0), port=0,
                       on_step=lambda s: seen.append(s.t_s))
    served = Served(hil)
    peer = Px4Peer(hil.port)
    peer.next("HIL_SENSOR")
    t0 = time.monotonic()
    fly(peer, [hover_motor_command(sim)] * 4, 25)
    wall = time.monotonic() - t0
    finish(peer, served)
    assert np.allclose(seen, np.arange(1, 26) * 0.004)
    assert wall >= 0.1 - 0.005, wall  # 25 steps of 4 ms at real time


# ------------------------------------------------------------------ sensors against the physics
def test_hover_reads_minus_g_on_body_z_and_no_rotation():
    sim = hovering_sim()
    h = hover_motor_command(sim)
    hil, served, peer = start(sim, seed=7)
    peer.next("HIL_SENSOR")
    msgs = fly(peer, [h] * 4, 250)
    stats = finish(peer, served)
    acc = np.array([[m.xacc, m.yacc, m.zacc] for m in msgs])
    gyro = np.array([[m.xgyro, m.ygyro, m.zgyro] for m in msgs])
    assert np.all(np.array([m.fields_updated & (FIELDS_ACCEL | FIELDS_GYRO) for m in msgs]) == FIELDS_ACCEL | FIELDS_GYRO)
    # 250 samples with 0.03 m/s^2 and 0.003 rad/s noise: means to well under 5 sigma / sqrt(250)
    assert abs(acc[:, 2].mean() + G_M_S2) < 0.01, acc[:, 2].mean()
    assert np.all(np.abs(acc[:, :2].mean(axis=0)) < 0.01)
    assert np.all(np.abs(gyro.mean(axis=0)) < 0.001)
    assert 0.02 < acc[:, 2].std() < 0.04 and 0.002 < gyro[:, 0].std() < 0.004  # the noise is there
    # and the vehicle stays where it hovers (ground truth, mm)
    states = [m for m in peer.received if m.get_type() == "HIL_STATE_QUATERNION"]
    alts = [m.alt for m in states]
    assert max(alts) - min(alts) <= 2, (min(alts), max(alts))
    assert stats.steps == 250


def test_standing_on_the_floor_reads_minus_g_and_disarmed_motors_stay_off():
    """Landed (the default): the accelerometer reads -g; outputs of a disarmed PX4 (mode
    without the armed bit) never spin the motors, whatever the controls say."""
    hil, served, peer = start(Simulator(), **QUIET)
    peer.next("HIL_SENSOR")
    msgs = fly(peer, [0.9] * 4, 50, armed=False)
    stats = finish(peer, served)
    assert all(math.isclose(m.zacc, -G_M_S2, rel_tol=1e-6) and abs(m.xacc) < 1e-9 for m in msgs)
    assert stats.armed is False and hil.sim.state.vehicle_on_ground
    assert np.all(hil.sim.state.rotor_thrust_n == 0.0)


def test_a_touchdown_inside_a_lockstep_step_is_in_the_accelerometer():
    """A bare vehicle dropped from 5 cm above its legs' height (motors at 0) lands and stands:
    the accelerometer, integrated over every HIL_SENSOR, gives back the velocity change, zero
    from rest to rest. The touchdown stops the vehicle within one 1 ms physics step of a 4 ms
    lockstep step; the accelerometer must carry the mean over the whole lockstep step (the last
    physics step's alone misses the stop three times in four, and PX4's EKF2 then sinks below
    the floor after every landing)."""
    p = SimParams.from_dict({"load": {"enabled": False}})
    sim = Simulator(p, initial=InitialCondition.hovering(p, pos_m=(0.0, 0.0, p.vehicle.leg_height_m + 0.05)))
    hil, served, peer = start(sim, **QUIET)
    peer.next("HIL_SENSOR")
    msgs = fly(peer, [0.0] * 4, 200, armed=True)  # 0.8 s
    finish(peer, served)
    assert hil.sim.state.vehicle_on_ground
    dv_up = sum(-(m.zacc) - G_M_S2 for m in msgs) * STEP_US * 1e-6  # level: FRD z is down
    fall_v = math.sqrt(2 * G_M_S2 * 0.05)  # about 1 m/s at touchdown (less: the rotors' lag)
    assert abs(dv_up) < 0.02 * fall_v, (dv_up, fall_v)
    assert max(-(m.zacc) for m in msgs) > 50.0  # the stop itself, tens of g in one 4 ms sample


def test_full_thrust_climbs_as_the_physics_does():
    """All four at 1.0 from hover: the sensors and the ground truth are the physics' own (a
    twin simulator driven with the same commands), and the climb is what 4 x thrust_max
    against the weight gives."""
    steps = 100
    hil, served, peer = start(hovering_sim(), **QUIET)
    peer.next("HIL_SENSOR")
    msgs = fly(peer, [1.0] * 4, steps)
    peer.next("HIL_STATE_QUATERNION")  # the last step's, sent after its HIL_SENSOR
    finish(peer, served)
    twin = hovering_sim()
    twin.set_motor_commands([1.0] * 4)
    twin.step(4 * steps - 4)
    v0 = twin.state.vehicle_vel_m_s
    twin.step(4)
    s = twin.state
    # the accelerometer carries the mean acceleration over the whole 4 ms lockstep step
    a_mean = (s.vehicle_vel_m_s - v0) / 0.004
    sf_flu = quat_to_rotmat(s.vehicle_quat_wxyz).T @ (a_mean + np.array([0.0, 0.0, G_M_S2]))
    sf_frd = sf_flu * np.array([1.0, -1.0, -1.0])
    assert np.allclose([msgs[-1].xacc, msgs[-1].yacc, msgs[-1].zacc], sf_frd, atol=1e-4)
    gt = [m for m in peer.received if m.get_type() == "HIL_STATE_QUATERNION"][-1]
    assert gt.time_usec == msgs[-1].time_usec
    assert abs(gt.alt - round((489.4 + s.vehicle_pos_m[2]) * 1000)) <= 1
    assert gt.vz == round(-s.vehicle_vel_m_s[2] * 100) and gt.vz < -100  # NED: climbing is -z
    # the vehicle and its taut load climb together: a = (T - (M + m) g - drag) / (M + m);
    # the vehicle's accelerometer reads (T - tension - its drag) / M, the tension being
    # m (g + a) + the load's drag: (T - m (g + a) - drag) / M
    p = twin.params
    T = 4 * p.rotors.thrust_max_n * curve(1.0, p.rotors.thrust_curve_fac)
    M, m = p.vehicle.mass_kg, p.load_mass_kg
    drag = (p.vehicle.linear_drag_n_s_m + p.load.linear_drag_n_s_m) * s.vehicle_vel_m_s[2]
    a = (T - (M + m) * G_M_S2 - drag) / (M + m)
    assert s.cable_taut
    assert math.isclose(-msgs[-1].zacc, (T - m * (G_M_S2 + a) - drag) / M, rel_tol=0.005)
    assert math.isclose(s.vehicle_acc_m_s2[2], a, rel_tol=0.01)


def test_baro_pressure_falls_with_altitude():
    steps = 150
    hil, served, peer = start(hovering_sim(), **QUIET)
    peer.next("HIL_SENSOR")
    msgs = fly(peer, [1.0] * 4, steps)
    finish(peer, served)
    baro = [m for m in msgs if (m.fields_updated & FIELDS_BARO) == FIELDS_BARO]
    assert len(baro) == steps // 5  # every 5th step: 50 Hz
    p = np.array([m.abs_pressure for m in baro])
    assert np.all(np.diff(p[5:]) < 0), p  # climbing
    # against the physics: the pressure altitude follows the true height
    climb = hil.sim.state.vehicle_pos_m[2] - 3.0
    dz = baro[-1].pressure_alt - baro[0].pressure_alt
    assert climb > 1.0 and abs(dz - climb) < 0.2 * climb + 0.02
    assert all((m.fields_updated & FIELDS_MAG) == FIELDS_MAG for m in baro)  # mag on the same 50 Hz


def test_sensor_model_units_and_conventions():
    """Barometer: hPa of the standard atmosphere at home altitude + height, temperature,
    pressure altitude; magnetometer: the lab field in FRD gauss, turning with the yaw."""
    cfg = HilConfig(**QUIET)
    model = SensorModel(cfg)
    p = SimParams.default()
    low = Simulator(p, initial=InitialCondition.hovering(p, pos_m=(0, 0, 1.5))).state
    high = Simulator(p, initial=InitialCondition.hovering(p, pos_m=(0, 0, 11.5))).state
    p_lo, t_lo, a_lo = model.baro(low)
    p_hi, t_hi, a_hi = model.baro(high)
    assert math.isclose(p_lo, isa_pressure_pa(489.4 + 1.5) / 100.0, rel_tol=1e-12)
    assert 950.0 < p_lo < 960.0  # about 955 hPa at 490 m
    assert math.isclose(p_lo - p_hi, 1.169 * 9.80665 * 10 / 100, rel_tol=0.01)  # rho g dh, rho(490 m) = 1.169 kg/m^3
    assert math.isclose(a_hi - a_lo, 10.0, abs_tol=1e-6) and math.isclose(a_lo, 490.9, abs_tol=1e-6)
    assert math.isclose(t_lo - t_hi, 0.065, abs_tol=1e-9)
    # facing north (world +y = NED x, yaw_enu = 90 deg): the field's north part is on body x
    north = Simulator(p, initial=InitialCondition.hovering(p, yaw_rad=math.pi / 2)).state
    east = Simulator(p, initial=InitialCondition.hovering(p, yaw_rad=0.0)).state
    assert np.allclose(model.mag(north), [0.21, 0.0, 0.43], atol=1e-12)
    # facing east (NED yaw +90 deg): north is on the left, body -y
    assert np.allclose(model.mag(east), [0.0, -0.21, 0.43], atol=1e-12)


def test_noise_is_seeded():
    s = hovering_sim().state
    a = [SensorModel(HilConfig(seed=3)).imu(s)[0] for _ in range(2)]
    b = SensorModel(HilConfig(seed=4)).imu(s)[0]
    assert np.array_equal(a[0], a[1]) and not np.array_equal(a[0], b)


def test_gps_when_enabled():
    sim = hovering_sim()
    hil, served, peer = start(sim, gps_rate_hz=10.0, **QUIET)
    peer.next("HIL_SENSOR")
    fly(peer, [hover_motor_command(sim)] * 4, 100)
    peer.next("HIL_GPS")  # the last step's, sent after its HIL_SENSOR
    stats = finish(peer, served)
    gps = [m for m in peer.received if m.get_type() == "HIL_GPS"]
    assert len(gps) == stats.gps_msgs == 5  # t = 0.004 .. 0.404 s at 10 Hz
    g = gps[-1]
    assert g.fix_type == 3 and g.lat == 473977420 and g.lon == 85455940 and g.alt == 492400
    assert np.all(np.diff([m.time_usec for m in gps]) == 100_000)


# ------------------------------------------------------------------ the link ends
def test_peer_that_disconnects_ends_the_run_cleanly():
    sim = hovering_sim()
    hil, served, peer = start(sim)
    peer.next("HIL_SENSOR")
    fly(peer, [hover_motor_command(sim)] * 4, 10)
    stats = finish(peer, served)
    assert served.error is None
    assert stats.ended == "PX4 closed the simulator link after 10 steps, at t = 0.044 s", stats.ended
    with pytest.raises(OSError):  # the listening socket is closed too
        socket.create_connection(("127.0.0.1", hil.port), timeout=1.0)


def test_peer_that_resets_the_connection_ends_the_run():
    sim = hovering_sim()
    hil, served, peer = start(sim)
    peer.next("HIL_SENSOR")
    fly(peer, [hover_motor_command(sim)] * 4, 3)
    peer.sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, b"\x01\x00\x00\x00\x00\x00\x00\x00")
    peer.sock.close()  # at once, with linger 0: a reset
    stats = served.join()
    assert served.error is None
    assert stats.ended.startswith(("PX4 dropped the simulator link", "PX4 closed the simulator link")), stats.ended
    assert "after 3 steps" in stats.ended


def test_px4_that_stops_answering_is_an_error_naming_it():
    sim = hovering_sim()
    hil, served, peer = start(sim, stall_timeout_s=0.3)
    peer.next("HIL_SENSOR")
    fly(peer, [hover_motor_command(sim)] * 4, 2)
    served.join()
    peer.close()
    assert isinstance(served.error, HilError)
    assert "PX4 sent no HIL_ACTUATOR_CONTROLS for 0.3 s" in str(served.error) and "t = 0.012 s" in str(served.error)


def test_nobody_connecting_is_an_error_naming_the_port():
    hil = HilSimulator(hovering_sim(), HilConfig(), port=0)
    with pytest.raises(HilError, match=rf"no PX4 connected to TCP 127.0.0.1:{hil.port} within 0.2 s"):
        hil.serve(accept_timeout_s=0.2)


def test_max_steps_ends_the_run():
    sim = hovering_sim()
    hil = HilSimulator(sim, HilConfig(free_run_interval_s=20.0), port=0)
    served = Served(hil, max_steps=5)
    peer = Px4Peer(hil.port)
    peer.next("HIL_SENSOR")
    fly(peer, [hover_motor_command(sim)] * 4, 5)
    stats = served.join()
    peer.close()
    assert stats.ended == "5 steps done (max_steps)" and stats.steps == 5


def test_bad_configuration_is_refused_by_name():
    with pytest.raises(ValueError, match=r"HilConfig.step_s = 0.0025 s must be a whole number of physics steps"):
        HilSimulator(hovering_sim(), HilConfig(step_s=0.0025), port=0)
    with pytest.raises(ValueError, match=r"HilConfig.mag_every must be an integer >= 1"):
        HilConfig(mag_every=0)
    with pytest.raises(ValueError, match=r"port must be an integer in \[0, 65535\]"):
        HilSimulator(hovering_sim(), HilConfig(), port=70000)
    with pytest.raises(ValueError, match=r"motor commands must be 4 numbers in \[0, 1\]"):
        hovering_sim().set_motor_commands([0.5, 0.5, 0.5, 1.5])


def test_set_motor_commands_replaces_the_rate_loop():
    """The physics hook: after set_motor_commands the rate loop's setpoint no longer moves the
    motors, and the rotors follow the commands through the thrust curve and the lag."""
    sim = hovering_sim()
    sim.set_motor_commands([0.0] * 4)
    sim.set_rate_setpoint((1.0, 0.0, 0.0), 0.9)
    sim.step(400)
    s = sim.state
    assert sim.external_motors and np.all(s.motor_cmd == 0.0)
    assert np.all(s.rotor_thrust_n < 1e-5)  # spun down (tau_down 25 ms, 0.4 s)
    sim.set_motor_commands([0.6] * 4)
    sim.step(1)
    f1 = sim.state.rotor_thrust_n[0]
    p = sim.params
    target = p.rotors.thrust_max_n * curve(0.6, p.rotors.thrust_curve_fac)
    assert math.isclose(f1, target * (1 - math.exp(-0.001 / p.rotors.tau_up_s)), rel_tol=1e-4)


def test_px4_start_up_for_the_hil_simulator(tmp_path):
    """What a PX4 on the HIL simulator is started with: airframe 10016 (simulator_mavlink),
    the bench airframe's parameters, nothing of the caller's PX4_* environment, and the TCP
    port it connects to (4560 + instance)."""
    env = sitl.px4_hil_environment({"PATH": "/bin", "PX4_SIMULATOR": "sihsim", "PX4_SIM_MODEL": "x"},
                                   read_param_file(AIRFRAME_FILE))
    assert env["PX4_SYS_AUTOSTART"] == "10016" and "PX4_SIMULATOR" not in env and "PX4_SIM_MODEL" not in env
    assert env["PX4_PARAM_CA_ROTOR2_KM"] == "-0.016" and env["PX4_PARAM_EKF2_EV_CTRL"] == "15"
    assert env["PATH"] == "/bin"
    assert sitl.Px4Ports(3).simulator_tcp == 4563
    b = tmp_path / "build"
    (b / "bin").mkdir(parents=True)
    (b / "etc" / "init.d-posix" / "airframes").mkdir(parents=True)
    (b / "etc" / "init.d-posix" / "rcS").write_text("")
    px4 = b / "bin" / "px4"
    px4.write_text("#!/bin/sh\nexit 1\n")
    px4.chmod(0o755)
    with pytest.raises(ValueError, match="no quadrotor airframe for simulator_mavlink"):
        sitl.check_binary(px4, hil=True)
    (b / "etc" / "init.d-posix" / "airframes" / "10016_none_iris").write_text("")
    assert sitl.check_binary(px4, hil=True) == (px4.resolve(), (b / "etc").resolve())


# ------------------------------------------------------------------ the real-PX4 tier
@pytest.mark.px4_sitl
@pytest.mark.realtime
@pytest.mark.skipif(not os.environ.get("SLUNG_PX4_SITL"),
                    reason="SLUNG_PX4_SITL is not set: this test connects a real PX4 SITL build to the HIL simulator "
                           "(SLUNG_PX4_SITL=/path/to/bin/px4 pytest -m px4_sitl)")
def test_real_px4_runs_in_lockstep_on_the_hil_simulator(tmp_path):
    """A real PX4 (airframe 10016, simulator_mavlink, the bench vehicle's parameters) connects
    and runs 20 s of simulated time in lockstep, disarmed on the floor."""
    import subprocess

    px4, etc = sitl.check_binary(os.environ["SLUNG_PX4_SITL"], hil=True)
    inst = sitl.choose_instance()
    hil = HilSimulator(Simulator(), HilConfig(free_run_interval_s=0.004), port=sitl.Px4Ports(inst).simulator_tcp)
    served = Served(hil, max_steps=5000, accept_timeout_s=60.0)
    rootfs = tmp_path / "rootfs"
    rootfs.mkdir()
    env = sitl.px4_hil_environment(dict(os.environ), read_param_file(AIRFRAME_FILE))
    shims = sitl.replay_standin(px4, tmp_path / "bin")  # a build without the replay module
    if shims is not None:
        env["PATH"] = f"{env.get('PATH', os.defpath)}:{shims}"
    log = open(tmp_path / "px4.log", "w")
    proc = subprocess.Popen(sitl.px4_command(px4, etc, inst, rootfs), env=env, stdout=log, stderr=subprocess.STDOUT,
                            cwd=rootfs)
    try:
        stats = served.join(timeout_s=300.0)
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)
        log.close()
    assert served.error is None, served.error
    assert stats.px4_lockstep is True and stats.px4_heartbeat and stats.state_interval_us == 5000
    assert stats.steps == 5000 and stats.actuator_msgs >= 5000 - stats.free_run_steps
    text = (tmp_path / "px4.log").read_text()
    assert "Simulator connected on TCP port" in text
    assert "poll timeout" not in text, text[-3000:]  # SimulatorMavlink.cpp: 1 s without a message from us


# ------------------------------------------------------------------ the airframe
def test_airframe_file_is_what_the_vehicle_model_gives():
    assert AIRFRAME_FILE.read_text() == airframe_text(), (
        "sim/px4/airframes/slung_bench_quad.params is stale: rewrite it with sim.px4.hil_airframe.airframe_text()")


def test_airframe_geometry_matches_the_rotor_model_and_its_signs():
    """The PX4 parameters say what the physics does: rotor n at the position of motor n+1,
    KM positive exactly for the rotors whose extra thrust gave + yaw above (1 and 2), and a
    hover thrust that holds the vehicle with its load."""
    vals = read_param_file(AIRFRAME_FILE)  # the project's reader takes it (names and numbers checked)
    p = SimParams.default()
    r = p.rotors
    pos = {n: (float(vals[f"CA_ROTOR{n}_PX"]), float(vals[f"CA_ROTOR{n}_PY"])) for n in range(4)}
    assert pos == {0: (r.rotor_x_m, r.rotor_y_m), 1: (-r.rotor_x_m, -r.rotor_y_m), 2: (r.rotor_x_m, -r.rotor_y_m),
                   3: (-r.rotor_x_m, r.rotor_y_m)}
    assert [float(vals[f"CA_ROTOR{n}_KM"]) > 0 for n in range(4)] == [True, True, False, False]
    assert all(vals[f"PWM_MAIN_FUNC{n + 1}"] == str(101 + n) for n in range(4))
    # PX4's default THR_MDL_FAC 0, as the emulated autopilot: PX4's normalized thrust is the motor
    # command, and the flight code's thrust model (the motors' own curve) holds on it
    assert float(vals["THR_MDL_FAC"]) == p.rate_loop.thr_mdl_fac == 0.0
    hover = float(vals["MPC_THR_HOVER"])
    assert math.isclose(curve(hover, r.thrust_curve_fac) * 4 * r.thrust_max_n, p.total_mass_kg * p.g_m_s2, rel_tol=2e-3)
    assert 0.1 <= hover <= 0.8  # PX4's range for MPC_THR_HOVER
    # and the motor command PX4 then sends at that thrust is the simulator's hover command
    assert math.isclose(motor_command(hover, 0.0, 0.0), hover_motor_command(hovering_sim()), abs_tol=1e-3)
    for name, want in (("EKF2_EV_CTRL", "15"), ("EKF2_HGT_REF", "3"), ("EKF2_GPS_CTRL", "0"), ("EKF2_MAG_TYPE", "5"),
                       ("SYS_HAS_MAG", "0"), ("SYS_HAS_GPS", "0")):
        assert vals[name] == want, name
    stock = {n for n, _, _ in airframe_params(profile="stock")}
    assert "EKF2_EV_CTRL" not in stock and "CA_ROTOR0_KM" in stock
    with pytest.raises(ValueError, match="profile 'gps'"):
        airframe_params(profile="gps")
