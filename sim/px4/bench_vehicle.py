"""The bench vehicle: the simulator, the PX4-like commander and its parameters behind one lock.

The physics thread calls :meth:`BenchVehicle.tick`; the MAVLink thread calls the ``on_*`` /
``command`` methods and reads :attr:`BenchVehicle.snapshot` (an immutable value swapped in
one assignment, so readers never see a half-written state and never block the physics).

What PX4 would report (telemetry, and what the commander's autonomous modes fly on) is the
estimator's view of the truth: :class:`sim.px4.ekf_model.VisionEkfModel` (EKF2 fusing
vision: lagged, noisy) when one is given, else the truth itself. The snapshot carries both.

Frames: the simulator works in the project frames (world z-up ENU, body FLU, quaternion
``(w, x, y, z)`` FLU -> world); PX4 and MAVLink in NED / FRD. The conversion happens here,
once, with :mod:`app.core.frames`.
"""

from __future__ import annotations

import math

import threading
from dataclasses import dataclass

import numpy as np

from app.core.frames import quat_enu_flu_to_ned_frd, quat_mul
from sim.px4.commander import ActuatorCommand, AttitudeTarget, Commander, CommandResult, VehicleView
from sim.px4.ekf2_fusion import Ekf2State, PoseFrame
from sim.px4.params import ParamStore, spec
from app.plumbing.frozen import fast_constructor


@dataclass(frozen=True, slots=True)
class VehicleSnapshot:
    """Everything telemetry needs, at one simulated instant (NED / FRD unless named).

    ``pos_ned_m`` .. ``euler_rad`` are the estimate PX4 reports; ``truth`` and
    ``truth_euler_rad`` the simulator's truth at the same instant (equal without an
    estimator model)."""

    t_s: float
    pos_ned_m: np.ndarray
    vel_ned_m_s: np.ndarray
    quat_ned_frd_wxyz: np.ndarray
    rate_frd_rad_s: np.ndarray
    on_ground: bool
    battery_v: float
    armed: bool
    base_mode: int
    custom_mode: int
    landed_state: int
    prearm_ok: bool
    vision_ok: bool
    ekf: Ekf2State  # what EKF2 fuses and knows (ESTIMATOR_STATUS)
    command: ActuatorCommand
    applied_target: AttitudeTarget | None  # what ATTITUDE_TARGET echoes (see Commander.echo_target)
    sim_state: object  # the simulator's own SimState (world z-up), for the mocap side
    truth: VehicleView

    @property
    def euler_rad(self) -> tuple[float, float, float]:
        """Roll, pitch, yaw [rad] of the reported attitude (NED / FRD, z-y-x)."""
        return euler_zyx_of_quat(self.quat_ned_frd_wxyz)

    @property
    def truth_euler_rad(self) -> tuple[float, float, float]:
        """Roll, pitch, yaw [rad] of the true attitude (NED / FRD, z-y-x)."""
        return euler_zyx_of_quat(self.truth.quat_ned_frd_wxyz)


_make_vehicle_snapshot = fast_constructor(VehicleSnapshot)
_make_view = fast_constructor(VehicleView)
_make_target = fast_constructor(AttitudeTarget)


def euler_zyx_of_quat(q_wxyz) -> tuple[float, float, float]:
    """``frames.euler_zyx_from_rotmat(frames.quat_to_rotmat(q))`` bit for bit, without the
    3x3 array: the five matrix entries it reads, each the same float expression as in
    :func:`app.core.frames.quat_to_rotmat` (computed on demand, for ATTITUDE at 100 Hz, instead
    of twice per 250 Hz physics tick)."""
    w, x, y, z = (float(c) for c in q_wxyz)
    r00 = 1 - 2 * (y * y + z * z)
    r10 = 2 * (x * y + w * z)
    r20 = 2 * (x * z - w * y)
    r21 = 2 * (y * z + w * x)
    r22 = 1 - 2 * (x * x + y * y)
    return math.atan2(r21, r22), -math.asin(max(-1.0, min(1.0, r20))), math.atan2(r10, r00)


def quat_enu_flu_to_ned_frd_floats(q_wxyz) -> np.ndarray:
    """:func:`app.core.frames.quat_enu_flu_to_ned_frd` bit for bit, in scalar arithmetic (a
    finite quaternion; anything else goes to that function).

    That function's ``T_ENU_NED @ R @ T_FLU_FRD`` only permutes and negates entries of ``R``
    (products with 0 and +-1 are exact), and numpy's matrix product accumulates from +0, so a
    zero entry comes out +0 whatever its sign: ``x + 0.0`` here. Shepperd's method is then the
    same float expressions; the normalisation keeps numpy's dot (its BLAS rounds it its own way).
    """
    w, x, y, z = q_wxyz.tolist() if type(q_wxyz) is np.ndarray and q_wxyz.dtype == np.float64 \
        else (float(c) for c in q_wxyz)
    if not (math.isfinite(w) and math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        return quat_enu_flu_to_ned_frd(np.asarray(q_wxyz, dtype=float))
    # frames.quat_to_rotmat's entries, the same expressions
    r00 = 1 - 2 * (y * y + z * z)
    r01 = 2 * (x * y - w * z)
    r02 = 2 * (x * z + w * y)
    r10 = 2 * (x * y + w * z)
    r11 = 1 - 2 * (x * x + z * z)
    r12 = 2 * (y * z - w * x)
    r20 = 2 * (x * z - w * y)
    r21 = 2 * (y * z + w * x)
    r22 = 1 - 2 * (x * x + y * y)
    # M = T_ENU_NED @ R @ T_FLU_FRD: rows (R1, R0, -R2), columns (c0, -c1, -c2)
    m00, m01, m02 = r10 + 0.0, -r11 + 0.0, -r12 + 0.0
    m10, m11, m12 = r00 + 0.0, -r01 + 0.0, -r02 + 0.0
    m20, m21, m22 = -r20 + 0.0, r21 + 0.0, r22 + 0.0
    # frames.rotmat_to_quat(M)
    tr = m00 + m11 + m22
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = np.array((0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s))
    elif m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        q = np.array(((m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s))
    elif m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        q = np.array(((m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s))
    else:
        s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
        q = np.array(((m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s))
    q = q / math.sqrt(float(q.dot(q)))
    return -q if q[0] < 0.0 else q


def view_from_sim_state(t_s: float, s) -> VehicleView:
    """Simulator state (z-up world, FLU) -> the commander's NED / FRD view (each conversion
    :mod:`app.core.frames`' bit for bit, in scalars: this runs every physics tick)."""
    px, py, pz = s.vehicle_pos_m.tolist()
    vx, vy, vz = s.vehicle_vel_m_s.tolist()
    wx, wy, wz = s.vehicle_rate_flu_rad_s.tolist()
    return _make_view(
        t_s=float(t_s),
        pos_ned_m=np.array((py, px, -pz)),  # enu_to_ned
        vel_ned_m_s=np.array((vy, vx, -vz)),
        quat_ned_frd_wxyz=quat_enu_flu_to_ned_frd_floats(s.vehicle_quat_wxyz),
        rate_frd_rad_s=np.array((wx, -wy, -wz)),  # flu_to_frd
        on_ground=bool(s.vehicle_on_ground),
        battery_v=float(s.battery_voltage_v),
    )


class BenchVehicle:
    """Simulator + commander. ``sim`` must offer ``t_s``, ``state``, ``set_armed(bool)``,
    ``set_rate_setpoint(rate_sp_frd_rad_s, thrust_norm)`` and ``step(n)``; only :meth:`tick`
    steps it (the commander's view of a tick is the state the previous tick left)."""

    def __init__(self, sim, params: ParamStore | None = None, steps_per_tick: int = 1, estimator=None):
        if steps_per_tick < 1:
            raise ValueError(f"steps_per_tick must be >= 1, got {steps_per_tick}")
        self.sim = sim
        self.params = params if params is not None else ParamStore()
        self.commander = Commander(self.params)
        self.steps_per_tick = int(steps_per_tick)
        self.lock = threading.Lock()
        #: ``update(truth: VehicleView) -> VehicleView`` once per tick, or None: report truth
        self.estimator = estimator
        #: callables(sim_state) run on the physics thread after every tick (keep them short)
        self.observers: list = []
        # MC_YAW_TQ_CUTOFF is the simulator's rate loop's: the store starts at the plant's value
        # unless it was given another one, and a change over MAVLink applies at the next tick
        self._set_ytq = getattr(sim, "set_yaw_torque_cutoff", None)
        self._ytq_hz = math.nan
        if self._set_ytq is not None:
            plant_hz = float(sim.params.rate_loop.yaw_torque_cutoff_hz)
            if params is None or self.params.get("MC_YAW_TQ_CUTOFF") == spec("MC_YAW_TQ_CUTOFF").default:
                self.params.set("MC_YAW_TQ_CUTOFF", plant_hz)
            self._apply_params()
        self._truth = view_from_sim_state(sim.t_s, sim.state)  # NED / FRD view of the current state
        self.commander.start_land_detector(self._truth.on_ground)
        self._view = self._estimate(self._truth)  # what PX4 reports and flies on
        self.snapshot: VehicleSnapshot = self._make_snapshot(self._view, sim.state)

    def _estimate(self, truth: VehicleView) -> VehicleView:
        return truth if self.estimator is None else self.estimator.update(truth)

    def _apply_params(self) -> None:
        """Hand the rate loop's PX4 parameters (MC_YAW_TQ_CUTOFF) to the simulator when changed."""
        hz = self.params.get("MC_YAW_TQ_CUTOFF")
        if hz != self._ytq_hz:
            self._set_ytq(hz)
            self._ytq_hz = hz

    # ---------------------------------------------------------------- physics thread
    def tick(self, dt_s: float) -> VehicleSnapshot:
        """One control + physics tick of ``dt_s`` simulated seconds (``steps_per_tick`` steps)."""
        with self.lock:
            cmd = self.commander.step(dt_s, self._view)
        if self._set_ytq is not None:
            self._apply_params()
        self.sim.set_armed(cmd.armed)
        self.sim.set_rate_setpoint(cmd.rate_frd_rad_s, float(cmd.thrust_norm))  # (it takes any 3 numbers)
        self.sim.step(self.steps_per_tick)
        state = self.sim.state
        self._truth = view_from_sim_state(self.sim.t_s, state)  # converted once per tick
        self._view = self._estimate(self._truth)
        snap = self._make_snapshot(self._view, state)
        self.snapshot = snap
        for obs in self.observers:
            obs(state)
        return snap

    def _make_snapshot(self, v: VehicleView, state) -> VehicleSnapshot:
        c = self.commander
        with self.lock:
            prearm_ok = c.prearm_ok()
            ekf = c.ekf.state(v.t_s)
            armed, base_mode, custom_mode, landed_state = c.armed, c.base_mode, c.custom_mode, c.landed_state
            vision_ok, command, applied_target = c.vision_ok(), c.last_command, c.echo_target
        pos, vel, q = v.pos_ned_m, v.vel_ned_m_s, v.quat_ned_frd_wxyz
        if not ekf.local_position:
            # no horizontal aiding: EKF2 holds its horizontal position where it started (the
            # origin) and reports no horizontal motion; the height comes from the barometer
            pos = np.array([0.0, 0.0, float(pos[2])])
            vel = np.array([0.0, 0.0, float(vel[2])])
        if ekf.heading_source == "magnetometer":
            # an indoor magnetometer's heading: off by the building's field
            h = 0.5 * c.ekf.mag_heading_error_rad
            q = quat_mul(np.array([math.cos(h), 0.0, 0.0, math.sin(h)]), np.asarray(q, dtype=float))
        return _make_vehicle_snapshot(
            t_s=v.t_s,
            pos_ned_m=pos,
            vel_ned_m_s=vel,
            quat_ned_frd_wxyz=q,
            rate_frd_rad_s=v.rate_frd_rad_s,
            on_ground=v.on_ground,
            battery_v=v.battery_v,
            armed=armed,
            base_mode=base_mode,
            custom_mode=custom_mode,
            landed_state=landed_state,
            prearm_ok=prearm_ok,
            vision_ok=vision_ok,
            ekf=ekf,
            command=command,
            applied_target=applied_target,
            sim_state=state,
            truth=self._truth,
        )

    def refresh(self) -> VehicleSnapshot:
        """A new snapshot of the current state (no time passes): what telemetry shows right
        after a change made between ticks (e.g. a vehicle armed before the first tick)."""
        snap = self._make_snapshot(self._view, self.sim.state)
        self.snapshot = snap
        return snap

    # ---------------------------------------------------------------- MAVLink thread
    def arming_checks(self):
        """The commander's failing checks and the health components present (events report)."""
        with self.lock:
            c = self.commander
            present = ("accel", "gyro", "absolute_pressure", "battery", "attitude_estimate", "system")
            if c.vision_ok():
                present += ("vision_position", "local_position_estimate")
            return c.arming_checks(), present

    def command(self, command_id: int, p: tuple[float, ...]) -> CommandResult:
        with self.lock:
            return self.commander.handle_command(self.snapshot.t_s, command_id, p)

    def on_attitude_target(self, type_mask: int, q, rates_frd, thrust: float) -> None:
        q0, q1, q2, q3 = q
        r0, r1, r2 = rates_frd
        sp = _make_target(self.snapshot.t_s, int(type_mask), (float(q0), float(q1), float(q2), float(q3)),
                          (float(r0), float(r1), float(r2)), float(thrust))
        with self.lock:
            self.commander.on_attitude_target(sp)

    def on_vision(self, frame: PoseFrame = PoseFrame.NED) -> None:
        """A vision message EKF2 takes, with its pose frame (NONE: it is not fused)."""
        with self.lock:
            self.commander.on_vision(self.snapshot.t_s, frame)

    def set_global_origin(self) -> None:
        with self.lock:
            self.commander.set_global_origin()

    def has_status_texts(self) -> bool:
        """Whether a status text waits (no lock: a read of the commander's list, which is only
        ever replaced or appended to; a text appended meanwhile is seen on the next call)."""
        return bool(self.commander._texts)

    def pop_status_texts(self) -> list[tuple[int, str]]:
        with self.lock:
            return self.commander.pop_status_texts()

    def say(self, severity: int, text: str) -> None:
        with self.lock:
            self.commander.say(severity, text)
