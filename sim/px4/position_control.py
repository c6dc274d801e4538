"""PX4-like multicopter position / velocity / attitude control for Hold, Takeoff and Land.

The emulator's autonomous modes need what PX4's ``mc_pos_control`` and ``mc_att_control``
provide: a position P loop, a velocity PI loop producing an acceleration setpoint, the
acceleration -> thrust-vector map with a tilt limit, the thrust vector + yaw -> attitude
map, and a quaternion attitude P loop producing body rates. The output (body rates FRD
[rad/s], collective thrust normalized 0..1) goes into the simulator's rate loop, exactly as
SET_ATTITUDE_TARGET body rates do in OFFBOARD.

Everything here is in PX4's frames (world NED, body FRD, quaternion ``(w, x, y, z)``
FRD -> NED, :mod:`app.core.frames`). Gains and limits are the PX4 parameters of
:mod:`sim.px4.params`. Pure math: no clock, no I/O; ``dt_s`` is passed in.

Equations (PX4 v1.14 ``PositionControl.cpp`` / ``AttitudeControl.cpp``):

* velocity setpoint ``v_sp = v_ff + K_p (p_sp - p)`` (per axis, where a position is set),
  limited by MPC_XY_VEL_MAX, MPC_Z_VEL_MAX_UP / _DN;
* acceleration ``a_sp = a_ff + K_v (v_sp - v) + K_i int(v_sp - v) dt`` (D term dropped: the
  simulator's velocity is noise-free, and PX4 differentiates a filtered estimate);
* thrust direction ``z_b = normalize(-a_x, -a_y, g)`` tilted at most MPC_TILTMAX_AIR,
  collective ``T = (a_z T_h / g - T_h) / z_b,z`` clipped to [MPC_THR_MIN, MPC_THR_MAX],
  where ``T_h`` = MPC_THR_HOVER;
* attitude from ``z_b`` and yaw: ``x_b = normalize(y_C x z_b)``, ``y_C = (-sin psi, cos psi, 0)``;
* body rates ``omega = 2 sign(q_e,w) K_att q_e,xyz`` with ``q_e = q^-1 q_d``, limited by
  MC_*RATE_MAX.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from app.core.frames import quat_conj, quat_mul, rotmat_to_quat, yaw_of_quat
from app.core.params import G_M_S2  # standard gravity [m/s^2]
from sim.px4.params import ParamStore


@dataclass(frozen=True, slots=True)
class NedState:
    """Vehicle state as PX4's estimator would report it (NED / FRD)."""

    pos_ned_m: np.ndarray
    vel_ned_m_s: np.ndarray
    quat_ned_frd_wxyz: np.ndarray
    rate_frd_rad_s: np.ndarray


@dataclass(frozen=True, slots=True)
class PosSetpoint:
    """Position-mode setpoint. A NaN position component makes that axis velocity-controlled
    with ``vel_ff_ned_m_s``; ``vel_limit_up_m_s`` / ``_dn`` override the climb/descent limits
    (NaN: use the parameters); ``acc_ff_ned_m_s2`` is the trajectory's acceleration, fed
    forward as PX4's trajectory generators do (None: zero)."""

    pos_ned_m: np.ndarray
    vel_ff_ned_m_s: np.ndarray
    yaw_ned_rad: float
    vel_limit_up_m_s: float = math.nan
    vel_limit_dn_m_s: float = math.nan
    acc_ff_ned_m_s2: np.ndarray | None = None


@dataclass(frozen=True, slots=True)
class RateThrust:
    """What the rate loop takes: body rates FRD [rad/s] and collective thrust 0..1."""

    rate_frd_rad_s: np.ndarray
    thrust_norm: float
    q_sp_ned_frd_wxyz: np.ndarray | None = None  # the attitude setpoint behind the rates


def _cross3(a, b) -> np.ndarray:
    """``np.cross(a, b)`` of two 3-vectors, bit for bit (numpy forms each component as the
    difference of two separately rounded products, as here), without its axis handling."""
    a0, a1, a2 = (float(x) for x in a)
    b0, b1, b2 = (float(x) for x in b)
    return np.array((a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0))


def _norm(v) -> float:
    """``np.linalg.norm(v)`` of a vector, bit for bit: the square root of numpy's own dot."""
    a = np.asarray(v, dtype=float)
    return math.sqrt(float(a.dot(a)))


def attitude_from_thrust_dir(body_z_ned: np.ndarray, yaw_ned_rad: float) -> np.ndarray:
    """Quaternion FRD->NED whose body z axis is ``body_z_ned`` (unit, pointing down-ish) and
    whose heading is ``yaw_ned_rad`` (PX4 ``ControlMath::bodyzToAttitude``)."""
    z = np.asarray(body_z_ned, dtype=float) / _norm(body_z_ned)
    y_c = np.array([-math.sin(yaw_ned_rad), math.cos(yaw_ned_rad), 0.0])
    x = _cross3(y_c, z)
    nx = _norm(x)
    if nx < 1e-6:  # thrust horizontal: any heading works, keep x north-ish
        x = np.array([1.0, 0.0, 0.0])
    else:
        x = x / nx
    y = _cross3(z, x)
    (x0, x1, x2), (y0, y1, y2), (z0, z1, z2) = x.tolist(), y.tolist(), z.tolist()
    return rotmat_to_quat(np.array([[x0, y0, z0], [x1, y1, z1], [x2, y2, z2]]))  # columns x, y, z


def attitude_rates(q_ned_frd, q_sp_ned_frd, params: ParamStore) -> np.ndarray:
    """Body rates FRD [rad/s] of PX4's quaternion attitude P law (see module docstring)."""
    qe = quat_mul(quat_conj(q_ned_frd), q_sp_ned_frd)
    sign = 1.0 if qe[0] >= 0.0 else -1.0
    k = np.array([params.get("MC_ROLL_P"), params.get("MC_PITCH_P"), params.get("MC_YAW_P")])
    rate = 2.0 * sign * k * qe[1:4]
    lim = np.radians([params.get("MC_ROLLRATE_MAX"), params.get("MC_PITCHRATE_MAX"), params.get("MC_YAWRATE_MAX")])
    return np.clip(rate, -lim, lim)


class PositionController:
    """Cascaded position -> velocity -> thrust vector -> attitude -> body rate controller."""

    def __init__(self, params: ParamStore):
        self._params = params
        self._vel_int = np.zeros(3)  # acceleration-units integrator [m/s^2]

    def reset(self) -> None:
        """Clear the velocity integrator (on mode entry, as PX4 does on takeoff)."""
        self._vel_int = np.zeros(3)

    def update(self, dt_s: float, state: NedState, sp: PosSetpoint) -> RateThrust:
        p = self._params
        pos = np.asarray(state.pos_ned_m, dtype=float)
        vel = np.asarray(state.vel_ned_m_s, dtype=float)
        kp = np.array([p.get("MPC_XY_P"), p.get("MPC_XY_P"), p.get("MPC_Z_P")])
        pos_sp = np.asarray(sp.pos_ned_m, dtype=float)
        v_sp = np.array(sp.vel_ff_ned_m_s, dtype=float)
        has_pos = np.isfinite(pos_sp)
        v_sp[has_pos] += kp[has_pos] * (pos_sp[has_pos] - pos[has_pos])
        # Velocity limits (NED: z up is negative).
        vxy_max = p.get("MPC_XY_VEL_MAX")
        nxy = math.hypot(v_sp[0], v_sp[1])
        if nxy > vxy_max > 0.0:
            v_sp[:2] *= vxy_max / nxy
        up = sp.vel_limit_up_m_s if math.isfinite(sp.vel_limit_up_m_s) else p.get("MPC_Z_VEL_MAX_UP")
        dn = sp.vel_limit_dn_m_s if math.isfinite(sp.vel_limit_dn_m_s) else p.get("MPC_Z_VEL_MAX_DN")
        v_sp[2] = min(max(v_sp[2], -up), dn)

        kv = np.array([p.get("MPC_XY_VEL_P_ACC"), p.get("MPC_XY_VEL_P_ACC"), p.get("MPC_Z_VEL_P_ACC")])
        ki = np.array([p.get("MPC_XY_VEL_I_ACC"), p.get("MPC_XY_VEL_I_ACC"), p.get("MPC_Z_VEL_I_ACC")])
        err = v_sp - vel
        acc_sp = kv * err + self._vel_int
        if sp.acc_ff_ned_m_s2 is not None:
            acc_sp = acc_sp + np.asarray(sp.acc_ff_ned_m_s2, dtype=float)

        thr_hover = p.get("MPC_THR_HOVER")
        thr_min, thr_max = p.get("MPC_THR_MIN"), p.get("MPC_THR_MAX")
        body_z = np.array([-acc_sp[0], -acc_sp[1], G_M_S2])
        body_z /= _norm(body_z)
        tilt_max = math.radians(p.get("MPC_TILTMAX_AIR"))
        tilt = math.acos(min(1.0, body_z[2]))
        if tilt > tilt_max:
            h = math.hypot(body_z[0], body_z[1])
            body_z = np.array([body_z[0] / h * math.sin(tilt_max), body_z[1] / h * math.sin(tilt_max), math.cos(tilt_max)])
        thrust_ned_z = acc_sp[2] * (thr_hover / G_M_S2) - thr_hover  # negative: upwards
        collective = -thrust_ned_z / body_z[2]
        saturated = collective > thr_max or collective < thr_min
        collective = min(max(collective, thr_min), thr_max)
        # Anti-windup: integrate only while the thrust is not saturated (PX4 does per axis).
        if not saturated:
            self._vel_int = self._vel_int + ki * err * dt_s
            # PX4 limits the vertical integrator to one g.
            self._vel_int[2] = min(max(self._vel_int[2], -G_M_S2), G_M_S2)

        q_sp = attitude_from_thrust_dir(body_z, sp.yaw_ned_rad)
        rate = attitude_rates(state.quat_ned_frd_wxyz, q_sp, p)
        return RateThrust(rate, float(collective), q_sp)


def yaw_of_quat_ned(q_ned_frd) -> float:
    """Heading [rad] (NED, from north, clockwise) of an FRD->NED quaternion."""
    return yaw_of_quat(q_ned_frd)
