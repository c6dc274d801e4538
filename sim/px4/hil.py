"""The project's hybrid physics as PX4's simulator: PX4's simulator MAVLink interface, in lockstep.

A real PX4 SITL (``simulator_mavlink``, the module PX4's Gazebo-classic and jMAVSim bridges
use) connects as a TCP client to the simulator (port 4560 + instance by default,
``px4-rc.mavlinksim``); :class:`HilSimulator` is that simulator: it listens, accepts PX4's one
connection, and then, step by step:

* takes the motor outputs of PX4's latest HIL_ACTUATOR_CONTROLS (``controls[0..3]`` in
  [0, 1], PX4 motor order; zero while PX4 is disarmed) as the motor commands of the project's
  rotor model (:meth:`sim.physics.simulator.Simulator.set_motor_commands`: the same thrust
  curve and motor lag as behind the project's own rate loop, which is switched off);
* advances the physics by one lockstep period (``HilConfig.step_s``, 4 ms: PX4's simulated
  IMU rate of 250 Hz, ``IMU_INTEG_RATE``);
* sends one HIL_SENSOR (id 0: PX4 sets its clock to its ``time_usec`` and lets its lockstep
  scheduler run to it): accelerometer (specific force, FRD, m/s^2) and gyro (FRD, rad/s) on
  every step, magnetometer (gauss, a fixed lab field) and barometer (hPa, degC, pressure
  altitude) every few steps, with seeded Gaussian noise; HIL_STATE_QUATERNION (ground truth)
  at the interval PX4 asks for; HIL_GPS only when enabled (a mocap lab has no GNSS).

Lockstep: PX4 produces actuator outputs only once its modules run, which needs simulated
time, which only HIL_SENSOR gives. So until PX4's first HIL_ACTUATOR_CONTROLS the simulator
steps on its own, one step per ``HilConfig.free_run_interval_s`` of wall time; from the first
one on it steps once per HIL_ACTUATOR_CONTROLS (several that arrive in one read are one step,
the last one's outputs) and waits for the next one before stepping again (at most
``HilConfig.stall_timeout_s``). Simulated time therefore never slips
against PX4's. The facts behind this, with PX4 source references, are in ``docs/px4-hil.md``.

Frames: the physics works in the project frames (world ENU z up, body FLU); everything on
the link is PX4's (NED / FRD), converted here with :mod:`app.core.frames`. The lab's world y
axis is "north" (x_ned = y_world), as in :mod:`app.core.px4_lab`.
"""

from __future__ import annotations

import math
import socket
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from app.core import frames
from app.core.errors import SlungError
from app.core.thrust_model import curve_inverse
from app.core.validation import check_number
from sim.physics.simulator import InitialCondition, Simulator
from sim.physics.state import SimState

#: PX4's default simulator TCP port; instance ``i`` connects to ``DEFAULT_PORT + i``
#: (``ROMFS/px4fmu_common/init.d-posix/px4-rc.mavlinksim``: ``simulator_tcp_port=$((4560+px4_instance))``).
DEFAULT_PORT = 4560

#: HIL_SENSOR.fields_updated bits as PX4 tests them (``SimulatorMavlink.hpp`` ``SensorSource``):
#: each group must be complete, PX4 compares ``(fields & GROUP) == GROUP``.
FIELDS_ACCEL = 0b111                  # bits 0-2: xacc, yacc, zacc
FIELDS_GYRO = 0b111000                # bits 3-5: xgyro, ygyro, zgyro
FIELDS_MAG = 0b111000000              # bits 6-8: xmag, ymag, zmag
FIELDS_BARO = 0b1101000000000         # bits 9, 11, 12: abs_pressure, pressure_alt, temperature
FIELDS_DIFF_PRESS = 0b10000000000     # bit 10: diff_pressure (never sent: no airspeed sensor)

#: HIL_ACTUATOR_CONTROLS.mode / flags as PX4 fills them (``SimulatorMavlink.cpp``
#: ``actuator_controls_from_outputs``): mode = 1 (custom) | 128 when armed; flags bit 0 when
#: PX4 was built with its lockstep scheduler.
MODE_FLAG_ARMED = 128
FLAG_LOCKSTEP = 1

#: PX4 sends MAV_CMD_SET_MESSAGE_INTERVAL right after connecting, asking for
#: HIL_STATE_QUATERNION every 5000 us (``request_hil_state_quaternion``).

# International standard atmosphere (troposphere)
_P0_PA = 101325.0
_T0_K = 288.15
_LAPSE_K_M = 0.0065
_ISA_EXP = 5.255876  # g M / (R L)
#: PX4's earth radius (``CONSTANTS_RADIUS_OF_EARTH``) for the local-tangent-plane projection.
EARTH_RADIUS_M = 6371000.0
_G_MG = 9.80665  # m/s^2 per g, for HIL_STATE_QUATERNION's mG


def isa_pressure_pa(alt_amsl_m: float) -> float:
    """Static pressure of the standard atmosphere at an altitude above mean sea level [Pa]."""
    return _P0_PA * (1.0 - _LAPSE_K_M * alt_amsl_m / _T0_K) ** _ISA_EXP


def isa_temperature_c(alt_amsl_m: float) -> float:
    """Temperature of the standard atmosphere [degC]."""
    return _T0_K - _LAPSE_K_M * alt_amsl_m - 273.15


def pressure_altitude_m(p_pa: float) -> float:
    """The altitude of the standard atmosphere at which the pressure is ``p_pa`` [m]."""
    return _T0_K / _LAPSE_K_M * (1.0 - (p_pa / _P0_PA) ** (1.0 / _ISA_EXP))


@dataclass(frozen=True)
class HilConfig:
    """The simulator side of the link: step, sensor rates, noise, lab field and origin.

    Attributes
    ----------
    step_s : float
        Lockstep period [s]: simulated time per HIL_SENSOR. 0.004: PX4's simulated IMU rate
        of 250 Hz (``px4-rc.simulator``: ``IMU_INTEG_RATE 250``). A whole number of physics
        steps (``SimParams.dt_s``).
    mag_every, baro_every : int
        Magnetometer / barometer in every n-th HIL_SENSOR (5: 50 Hz at 4 ms).
    gps_rate_hz : float
        HIL_GPS rate [Hz]; 0 (default): none, the mocap lab has no GNSS (the vision-only
        profile sets EKF2_GPS_CTRL 0).
    accel_noise_m_s2, gyro_noise_rad_s, mag_noise_gauss, baro_noise_pa : float
        Standard deviation of the white noise per sample and axis. 0.03 m/s^2 and 0.003
        rad/s: a Pixhawk-class IMU at 250 Hz (noise densities of about 0.0019 m/s^2/sqrt(Hz)
        and 0.0002 rad/s/sqrt(Hz), times sqrt(250 Hz)); 0.002 gauss; 1.5 Pa (about 0.12 m of
        pressure altitude).
    mag_field_ned_gauss : (N, E, D)
        The lab's magnetic field, fixed, in the local NED frame [gauss]: 0.21 north, 0 east
        (no declination), 0.43 down, a mid-latitude field of 0.48 gauss. The vision-only
        profile does not fuse it (EKF2_MAG_TYPE 5); a lab that does can put its own.
    home_lat_deg, home_lon_deg, home_alt_m : float
        Where the world origin is on the earth (HIL_STATE_QUATERNION, HIL_GPS, the barometer's
        altitude above sea level). PX4 SIH's default location (``sih_params.c``:
        SIH_LOC_LAT0 47.397742, SIH_LOC_LON0 8.545594, SIH_LOC_H0 489.4 m).
    free_run_interval_s : float
        Wall time between HIL_SENSOR before PX4's first HIL_ACTUATOR_CONTROLS [s] (PX4 needs
        simulated time to start its modules; see the module docstring).
    stall_timeout_s : float
        In lockstep, the longest wait for PX4's next HIL_ACTUATOR_CONTROLS [s] before the run
        ends with an error naming it.
    realtime_factor : float
        0 (default): step as fast as PX4 answers (simulated time); > 0: never faster than
        this multiple of wall time (1.0 for a real-time bench with mocap and a GCS).
    resync_s : float
        With ``realtime_factor`` > 0: a step that ends more than this behind its wall time
        (PX4's start-up, a stalled machine) re-anchors the pacing at now (counted in
        ``HilStats.resyncs``) instead of running the simulation faster than real time to
        catch up [s].
    seed : int
        Seeds the sensor noise.
    """

    step_s: float = 0.004
    mag_every: int = 5
    baro_every: int = 5
    gps_rate_hz: float = 0.0
    accel_noise_m_s2: float = 0.03
    gyro_noise_rad_s: float = 0.003
    mag_noise_gauss: float = 0.002
    baro_noise_pa: float = 1.5
    mag_field_ned_gauss: tuple[float, float, float] = (0.21, 0.0, 0.43)
    home_lat_deg: float = 47.397742
    home_lon_deg: float = 8.545594
    home_alt_m: float = 489.4
    free_run_interval_s: float = 0.004
    stall_timeout_s: float = 10.0
    realtime_factor: float = 0.0
    resync_s: float = 0.05
    seed: int = 0

    def __post_init__(self):
        check_number("HilConfig.step_s", self.step_s, lo=0.0, hi=0.1)
        for name in ("mag_every", "baro_every"):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
                raise ValueError(f"HilConfig.{name} must be an integer >= 1 (every n-th HIL_SENSOR), got {v!r}")
        for name in ("gps_rate_hz", "accel_noise_m_s2", "gyro_noise_rad_s", "mag_noise_gauss", "baro_noise_pa",
                     "realtime_factor", "resync_s"):
            check_number(f"HilConfig.{name}", getattr(self, name), lo=0.0, lo_open=False)
        check_number("HilConfig.home_lat_deg", self.home_lat_deg, lo=-89.0, hi=89.0, lo_open=False)
        check_number("HilConfig.home_lon_deg", self.home_lon_deg, lo=-180.0, hi=180.0, lo_open=False)
        check_number("HilConfig.home_alt_m", self.home_alt_m, lo=-500.0, hi=10000.0, lo_open=False)
        check_number("HilConfig.free_run_interval_s", self.free_run_interval_s, lo=0.0, lo_open=False)
        check_number("HilConfig.stall_timeout_s", self.stall_timeout_s, lo=0.0)
        if len(self.mag_field_ned_gauss) != 3 or not all(math.isfinite(float(v)) for v in self.mag_field_ned_gauss):
            raise ValueError(f"HilConfig.mag_field_ned_gauss must be 3 finite numbers (N, E, D gauss), "
                             f"got {self.mag_field_ned_gauss!r}")

    @property
    def step_us(self) -> int:
        return int(round(self.step_s * 1e6))


# ------------------------------------------------------------------------------ sensors
class SensorModel:
    """What the vehicle's sensors read, from the physics' named state (PX4's units and frames)."""

    def __init__(self, config: HilConfig):
        self.config = config
        self._rng = np.random.default_rng(config.seed)
        self._mag_ned = np.asarray(config.mag_field_ned_gauss, dtype=float)
        self._cos_lat0 = math.cos(math.radians(config.home_lat_deg))

    def _noise(self, sigma: float, n: int = 3) -> np.ndarray:
        return self._rng.normal(0.0, sigma, n) if sigma > 0.0 else np.zeros(n)

    def imu(self, s: SimState, mean_acc_world_m_s2=None) -> tuple[np.ndarray, np.ndarray]:
        """(accelerometer FRD [m/s^2], gyro FRD [rad/s]): specific force ``R^T (a - g)`` and the
        body rate, each with its noise. ``a``: ``mean_acc_world_m_s2`` when given (the mean over
        the whole lockstep step, :class:`HilSimulator` passes it), else the state's own (the
        mean over its last physics step only). On the floor or in hover it reads -g on body z."""
        if mean_acc_world_m_s2 is None:
            sf = s.vehicle_specific_force_flu_m_s2
        else:
            g = np.array([0.0, 0.0, s.g_m_s2])
            sf = frames.quat_to_rotmat(s.vehicle_quat_wxyz).T @ (np.asarray(mean_acc_world_m_s2, dtype=float) + g)
        acc = frames.flu_to_frd(sf) + self._noise(self.config.accel_noise_m_s2)
        gyro = s.vehicle_rate_frd_rad_s + self._noise(self.config.gyro_noise_rad_s)
        return acc, gyro

    def mag(self, s: SimState) -> np.ndarray:
        """The lab field in body FRD [gauss], with noise."""
        q_ned_frd = frames.quat_enu_flu_to_ned_frd(s.vehicle_quat_wxyz)
        return frames.quat_to_rotmat(q_ned_frd).T @ self._mag_ned + self._noise(self.config.mag_noise_gauss)

    def baro(self, s: SimState) -> tuple[float, float, float]:
        """(abs_pressure [hPa], temperature [degC], pressure_alt [m]) at the vehicle's height
        above the home altitude (standard atmosphere, pressure noise)."""
        h = self.config.home_alt_m + float(s.vehicle_pos_m[2])
        p = isa_pressure_pa(h) + float(self._noise(self.config.baro_noise_pa, 1)[0])
        return p / 100.0, isa_temperature_c(h), pressure_altitude_m(p)

    def lat_lon_alt(self, pos_world_m) -> tuple[int, int, int]:
        """(lat degE7, lon degE7, alt mm) of a world position (local tangent plane at home;
        world y north, x east)."""
        c = self.config
        lat = c.home_lat_deg + math.degrees(float(pos_world_m[1]) / EARTH_RADIUS_M)
        lon = c.home_lon_deg + math.degrees(float(pos_world_m[0]) / (EARTH_RADIUS_M * self._cos_lat0))
        return int(round(lat * 1e7)), int(round(lon * 1e7)), int(round((c.home_alt_m + float(pos_world_m[2])) * 1e3))


def _i16(v: float) -> int:
    return int(max(-32768, min(32767, round(v))))


def _u16(v: float) -> int:
    return int(max(0, min(65535, round(v))))


# ------------------------------------------------------------------------------ the server
class HilError(SlungError, RuntimeError):
    """The HIL link failed (no PX4 connected, PX4 stalled, a protocol error): the message
    names what happened and what to check."""


class _LinkClosed(SlungError):
    """PX4 went away while the simulator was sending (not an error of the run)."""


@dataclass
class HilStats:
    """What a run did (for the report and the tests)."""

    steps: int = 0                  # physics steps of step_s taken
    sensor_msgs: int = 0            # HIL_SENSOR sent
    actuator_msgs: int = 0          # HIL_ACTUATOR_CONTROLS received
    free_run_steps: int = 0         # steps before PX4's first HIL_ACTUATOR_CONTROLS
    state_msgs: int = 0             # HIL_STATE_QUATERNION sent
    gps_msgs: int = 0               # HIL_GPS sent
    nonfinite_controls: int = 0     # motor outputs that were not finite (taken as 0)
    px4_heartbeat: bool = False     # PX4 sent its HEARTBEAT on the link
    px4_lockstep: bool | None = None  # HIL_ACTUATOR_CONTROLS flags bit 0 (None: none received)
    armed: bool = False             # PX4's last mode had the armed bit
    state_interval_us: int | None = None  # HIL_STATE_QUATERNION interval PX4 asked for
    ended: str = ""                 # why the run ended
    late_steps: int = 0             # realtime_factor > 0, in lockstep: steps that ended more than one step behind their wall time
    resyncs: int = 0                # realtime_factor > 0: re-anchorings of the pacing (a step > resync_s behind)
    behind_max_s: float = 0.0       # realtime_factor > 0: the most wall time a step ended behind its due time [s]
    wall_s: float = 0.0             # wall time from PX4's connection to the last step [s]
    last_state: SimState | None = None  # the state after the last step (immutable: other threads read it)
    other_msgs: dict = field(default_factory=dict)  # other message types received, by name


class HilSimulator:
    """The project's physics as PX4's simulator (module docstring).

    Parameters
    ----------
    sim : Simulator, optional
        The physics (default: the default vehicle and load, landed on the floor). Its motors
        are handed to PX4 (:meth:`Simulator.set_motor_commands`), starting at zero.
    config : HilConfig
    port : int
        TCP port to listen on; 0 lets the system choose a free one (read :attr:`port`).
        PX4 instance ``i`` connects to ``DEFAULT_PORT + i`` unless started with
        ``simulator_mavlink start -c PORT``.
    host : str
        Address to listen on (127.0.0.1: PX4 on this machine).
    on_step : callable, optional
        Called with the simulator after every step (the mocap model, a QTM server, a logger
        read the same physics from there).
    """

    def __init__(self, sim: Simulator | None = None, config: HilConfig | None = None, port: int = DEFAULT_PORT,
                 host: str = "127.0.0.1", on_step=None):
        self.config = config if config is not None else HilConfig()
        if sim is None:
            sim = Simulator(initial=None)
        self.sim = sim
        dt = sim.params.dt_s
        n = self.config.step_s / dt
        if abs(n - round(n)) > 1e-9 or round(n) < 1:
            raise ValueError(f"HilConfig.step_s = {self.config.step_s:g} s must be a whole number of physics steps "
                             f"(SimParams.dt_s = {dt:g} s)")
        self._substeps = int(round(n))
        if not (isinstance(port, int) and 0 <= port <= 65535):
            raise ValueError(f"port must be an integer in [0, 65535] (0: a free one), got {port!r}")
        self.sensors = SensorModel(self.config)
        self.on_step = on_step
        self.stats = HilStats()
        self._motors = [0.0, 0.0, 0.0, 0.0]
        self.sim.set_motor_commands(self._motors)
        self._mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        self._mav.robust_parsing = True
        self._listen = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._listen.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self._listen.bind((host, port))
        except OSError as e:
            self._listen.close()
            raise HilError(f"cannot listen on TCP {host}:{port} for PX4 ({e}): another simulator may hold it; "
                           f"choose another port (PX4: simulator_mavlink start -c PORT)") from None
        self._listen.listen(1)
        self.host = host
        self.port = self._listen.getsockname()[1]
        self._conn: socket.socket | None = None
        self._t_us0 = 0
        self._next_state_us = 0
        self._state_interval_us: int | None = None
        self._next_gps_us = 0
        self._wall0 = 0.0
        self._conn_wall = 0.0
        self._sim_t0 = 0.0
        self._locked = False
        self._inbox: deque = deque()
        self._closed = False
        #: the vehicle's mean acceleration over the last lockstep step, world [m/s^2] (None
        #: before the first step: the state's own)
        self._acc_mean: np.ndarray | None = None

    # ---- time ------------------------------------------------------------------------------
    @property
    def time_usec(self) -> int:
        """The time stamp of the current state, as PX4 sees it (the time_usec of the last
        HIL_SENSOR) [us]. It starts at one step (PX4's clock starts at zero)."""
        return self._t_us0 + int(round(self.sim.t_s * 1e6))

    # ---- link ------------------------------------------------------------------------------
    def serve(self, max_steps: int | None = None, accept_timeout_s: float = 60.0) -> HilStats:
        """Accept PX4's connection and run until PX4 closes it, ``max_steps`` steps were
        taken, or an error. Returns the run's :class:`HilStats` (``ended`` says why it ended);
        a clean close by PX4 is not an error. Raises :class:`HilError` when nobody connects
        within ``accept_timeout_s`` or PX4 stops answering in lockstep."""
        try:
            self._accept(accept_timeout_s)
            try:
                self._run(max_steps)
            except _LinkClosed:
                pass  # stats.ended says how
        finally:
            self.close()
        return self.stats

    def _accept(self, timeout_s: float) -> None:
        self._listen.settimeout(timeout_s)
        try:
            conn, _addr = self._listen.accept()
        except TimeoutError:
            raise HilError(f"no PX4 connected to TCP {self.host}:{self.port} within {timeout_s:g} s: start PX4 SITL "
                           f"with the simulator_mavlink module pointed at this port (instance i uses "
                           f"{DEFAULT_PORT} + i, or simulator_mavlink start -c {self.port})") from None
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._conn = conn
        self._t_us0 = self.config.step_us - int(round(self.sim.t_s * 1e6))
        self._wall0 = self._conn_wall = time.monotonic()
        self._sim_t0 = self.sim.t_s

    def _run(self, max_steps: int | None) -> None:
        c = self.config
        # the first HIL_SENSOR: PX4's clock starts here (its startup script waits for it)
        self._send_sensors()
        locked = False
        while max_steps is None or self.stats.steps < max_steps:
            got = self._wait_actuators(c.stall_timeout_s if locked else c.free_run_interval_s)
            if got is None:
                return  # PX4 closed the link (stats.ended says so)
            if got:
                locked = self._locked = True
            elif locked:
                raise HilError(f"PX4 sent no HIL_ACTUATOR_CONTROLS for {c.stall_timeout_s:g} s of wall time at "
                               f"t = {self.time_usec / 1e6:.3f} s (lockstep stalled: is PX4 still running?)")
            else:
                self.stats.free_run_steps += 1
            self._step()
            self._send_sensors()
        self.stats.ended = f"{self.stats.steps} steps done (max_steps)"

    def _wait_actuators(self, timeout_s: float):
        """Read the link until a HIL_ACTUATOR_CONTROLS has arrived (True), ``timeout_s``
        passes (False) or PX4 closes it (None). Every message of the read that brought it is
        taken too, a later HIL_ACTUATOR_CONTROLS overriding an earlier one: at most one step
        per read, as PX4's Gazebo-classic bridge does (``mavlink_interface.cpp``
        ``pollForMAVLinkMessages``), so a PX4 that sometimes sends two per HIL_SENSOR cannot
        make the simulator run ahead of it."""
        conn = self._conn
        deadline = time.monotonic() + timeout_s
        got = False
        while True:
            while self._inbox:
                got = self._handle(self._inbox.popleft()) or got
            if got:
                return True
            left = deadline - time.monotonic()
            if left <= 0.0:
                return False
            conn.settimeout(left)
            try:
                data = conn.recv(65536)
            except TimeoutError:
                return False
            except (ConnectionResetError, BrokenPipeError) as e:
                self.stats.ended = (f"PX4 dropped the simulator link ({e.__class__.__name__}) after "
                                    f"{self.stats.steps} steps, at t = {self.time_usec / 1e6:.3f} s")
                return None
            if not data:
                self.stats.ended = (f"PX4 closed the simulator link after {self.stats.steps} steps, at "
                                    f"t = {self.time_usec / 1e6:.3f} s")
                return None
            self._inbox.extend(self._mav.parse_buffer(data) or ())

    def _handle(self, m) -> bool:
        """Take one message from PX4; True for a HIL_ACTUATOR_CONTROLS (the motors are set)."""
        t = m.get_type()
        if t == "HIL_ACTUATOR_CONTROLS":
            self.stats.actuator_msgs += 1
            self.stats.px4_lockstep = bool(m.flags & FLAG_LOCKSTEP)
            armed = bool(m.mode & MODE_FLAG_ARMED)
            self.stats.armed = armed
            out = []
            for v in m.controls[:4]:
                v = float(v)
                if not math.isfinite(v):
                    self.stats.nonfinite_controls += 1
                    v = 0.0
                out.append(0.0 if not armed else min(1.0, max(0.0, v)))
            self._motors = out
            self.sim.set_motor_commands(out)
            return True
        if t == "HEARTBEAT":
            self.stats.px4_heartbeat = True
        elif t == "COMMAND_LONG" and int(m.command) == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL and int(m.param1) == 115:
            iv = int(round(m.param2))
            self._state_interval_us = iv if iv > 0 else None
            self.stats.state_interval_us = iv
        elif t != "BAD_DATA":
            self.stats.other_msgs[t] = self.stats.other_msgs.get(t, 0) + 1
        return False

    def _step(self) -> None:
        v0 = self.sim.state.vehicle_vel_m_s
        t0 = self.sim.t_s
        self.sim.step(self._substeps)
        st = self.stats
        st.steps += 1
        st.last_state = self.sim.state
        # the accelerometer's mean over the whole step: a touchdown or a cable jerk in any of its
        # physics steps is in it (the state's own acceleration is its last physics step's only)
        self._acc_mean = (st.last_state.vehicle_vel_m_s - v0) / (self.sim.t_s - t0)
        if self.on_step is not None:
            self.on_step(self.sim)
        rf = self.config.realtime_factor
        now = time.monotonic()
        if rf > 0.0:
            ahead = self._wall0 + (self.sim.t_s - self._sim_t0) / rf - now
            if ahead > 0.0:
                time.sleep(ahead)
            elif self._locked:
                if -ahead > st.behind_max_s:
                    st.behind_max_s = -ahead
                if -ahead > self.config.step_s / rf:
                    st.late_steps += 1
            if -ahead > self.config.resync_s:
                self._wall0 = now - (self.sim.t_s - self._sim_t0) / rf
                st.resyncs += 1
        st.wall_s = now - self._conn_wall

    def _send(self, msg) -> None:
        try:
            self._conn.sendall(msg.pack(self._mav))
        except (ConnectionResetError, BrokenPipeError) as e:
            self.stats.ended = (f"PX4 dropped the simulator link ({e.__class__.__name__}) after "
                                f"{self.stats.steps} steps, at t = {self.time_usec / 1e6:.3f} s")
            raise _LinkClosed from None
        except OSError as e:
            raise HilError(f"sending {msg.get_type()} to PX4 failed ({e}) at t = {self.time_usec / 1e6:.3f} s") from None

    def _send_sensors(self) -> None:
        """This step's HIL_SENSOR (and HIL_STATE_QUATERNION / HIL_GPS when due)."""
        c = self.config
        s = self.sim.state
        t_us = self.time_usec
        k = self.stats.sensor_msgs
        acc, gyro = self.sensors.imu(s, self._acc_mean)
        fields = FIELDS_ACCEL | FIELDS_GYRO
        mag = (0.0, 0.0, 0.0)
        p_hpa = temp_c = p_alt = 0.0
        if k % c.mag_every == 0:
            mag = self.sensors.mag(s)
            fields |= FIELDS_MAG
        if k % c.baro_every == 0:
            p_hpa, temp_c, p_alt = self.sensors.baro(s)
            fields |= FIELDS_BARO
        self._send(self._mav.hil_sensor_encode(
            t_us, float(acc[0]), float(acc[1]), float(acc[2]), float(gyro[0]), float(gyro[1]), float(gyro[2]),
            float(mag[0]), float(mag[1]), float(mag[2]), p_hpa, 0.0, p_alt, temp_c, fields, 0))
        self.stats.sensor_msgs += 1
        iv = self._state_interval_us if self._state_interval_us is not None else c.step_us
        if t_us >= self._next_state_us:
            # on average one per interval (5 ms asked at 4 ms steps: 4 of 5 steps), never a burst
            self._send_ground_truth(s, t_us)
            nxt = self._next_state_us + iv
            self._next_state_us = nxt if nxt > t_us - iv else t_us + iv
        if c.gps_rate_hz > 0.0 and t_us >= self._next_gps_us:
            self._send_gps(s, t_us)
            self._next_gps_us = t_us + int(round(1e6 / c.gps_rate_hz))

    def _send_ground_truth(self, s: SimState, t_us: int) -> None:
        q = frames.quat_enu_flu_to_ned_frd(s.vehicle_quat_wxyz)
        w = s.vehicle_rate_frd_rad_s
        v = frames.enu_to_ned(s.vehicle_vel_m_s)
        a = frames.enu_to_ned(s.vehicle_acc_m_s2)
        lat, lon, alt = self.sensors.lat_lon_alt(s.vehicle_pos_m)
        air = float(np.linalg.norm(s.vehicle_vel_m_s)) * 100.0
        self._send(self._mav.hil_state_quaternion_encode(
            t_us, [float(x) for x in q], float(w[0]), float(w[1]), float(w[2]), lat, lon, alt,
            _i16(v[0] * 100.0), _i16(v[1] * 100.0), _i16(v[2] * 100.0), _u16(air), _u16(air),
            _i16(a[0] / _G_MG * 1000.0), _i16(a[1] / _G_MG * 1000.0), _i16(a[2] / _G_MG * 1000.0)))
        self.stats.state_msgs += 1

    def _send_gps(self, s: SimState, t_us: int) -> None:
        lat, lon, alt = self.sensors.lat_lon_alt(s.vehicle_pos_m)
        v = frames.enu_to_ned(s.vehicle_vel_m_s)
        vh = math.hypot(v[0], v[1])
        cog = _u16(math.degrees(math.atan2(v[1], v[0])) % 360.0 * 100.0) if vh > 0.2 else 65535
        self._send(self._mav.hil_gps_encode(
            t_us, 3, lat, lon, alt, 30, 50, _u16(vh * 100.0), _i16(v[0] * 100.0), _i16(v[1] * 100.0),
            _i16(v[2] * 100.0), cog, 12, 0, 0))
        self.stats.gps_msgs += 1

    @property
    def connected(self) -> bool:
        """Whether PX4 has connected (its connection may have closed since)."""
        return self._conn is not None

    def close(self) -> None:
        """Close PX4's connection and the listening socket (idempotent); a :meth:`serve` still
        waiting for PX4 to connect returns at once (the shutdown wakes its accept)."""
        if self._closed:
            return
        self._closed = True
        for s in (self._conn, self._listen):
            if s is not None:
                try:
                    s.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass  # not connected (a listening socket on some systems), or already closed
                try:
                    s.close()
                except OSError:
                    pass
        if not self.stats.ended:
            self.stats.ended = "closed"

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def hover_motor_command(sim: Simulator) -> float:
    """The motor command in [0, 1] that holds the simulator's vehicle (and its hanging load)
    in hover: each rotor gives a quarter of the weight through the true thrust curve."""
    p = sim.params
    return float(curve_inverse(p.total_mass_kg * p.g_m_s2 / (4.0 * p.rotors.thrust_max_n), p.rotors.thrust_curve_fac))


__all__ = ["DEFAULT_PORT", "HilConfig", "HilError", "HilSimulator", "HilStats", "InitialCondition", "SensorModel",
           "hover_motor_command", "isa_pressure_pa", "pressure_altitude_m"]
