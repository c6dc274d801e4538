"""Attitude layer: (U, r, yaw) -> body-rate (FRD, rad/s) and normalized-thrust setpoints.

docs/design.md "The controller and the paper reproduction". The paper treats U [N] and the thrust direction r (unit, world z up)
as inputs; PX4 offboard takes body rates and a normalized collective thrust. Here:

* desired attitude R_d = [b1, b2, r] (body FLU axes in world): b2 = r x c/|r x c|, b1 = b2 x r,
  c = (cos yaw, sin yaw, 0) with yaw [rad] measured in the world frame from +x, counter-clockwise
  (ENU yaw; convert a PX4 heading with :func:`app.core.frames.yaw_ned_to_enu`);
* attitude error (Lee et al., SO(3)): e_R = vee(R_d^T R - R^T R_d)/2, body FLU;
* body-rate command (FLU): omega_ff_world = r x r_dot + yaw_rate_ff_rad_s * e3, omega_cmd = R^T omega_ff_world - K e_R,
  K = diag(k_rp, k_rp, k_yaw), each component clamped to +-rate_max;
  r x r_dot is the angular velocity that turns the thrust axis as r turns (its minimal part);
* FLU -> FRD: (x, -y, -z) (:mod:`app.core.frames`);
* normalized thrust u from U with the thrust model (:mod:`app.core.thrust_model`).

Where r_dot comes from: the stateful :class:`app.core.controller.FlightController` takes the
backward difference of r between control steps, low-pass filtered (time constant
``AttitudeGains.rdot_filter_tau_s``). Pass zeros to disable the feed-forward.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba.extending import register_jitable

from app.core.validation import all_finite

from app.core.thrust_model import force_to_norm


@register_jitable
def attitude_kernel(U, r0, r1, r2, yaw, qw, qx, qy, qz, rd0, rd1, rd2, yaw_rate_ff,
                    k_rp, k_yaw, rate_max, thrust_max_n, curve_factor):
    """Returns (rate_frd_x, rate_frd_y, rate_frd_z [rad/s], thrust_norm in [0,1],
    attitude_error_angle_rad, tilt_rad of r from vertical)."""
    # current attitude, body FLU -> world (normalize q: mocap quaternions drift off unit)
    qn = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    qw, qx, qy, qz = qw / qn, qx / qn, qy / qn, qz / qn
    R00 = 1.0 - 2.0 * (qy * qy + qz * qz)
    R01 = 2.0 * (qx * qy - qw * qz)
    R02 = 2.0 * (qx * qz + qw * qy)
    R10 = 2.0 * (qx * qy + qw * qz)
    R11 = 1.0 - 2.0 * (qx * qx + qz * qz)
    R12 = 2.0 * (qy * qz - qw * qx)
    R20 = 2.0 * (qx * qz - qw * qy)
    R21 = 2.0 * (qy * qz + qw * qx)
    R22 = 1.0 - 2.0 * (qx * qx + qy * qy)
    # desired attitude
    rn = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
    r0, r1, r2 = r0 / rn, r1 / rn, r2 / rn
    c0, c1 = math.cos(yaw), math.sin(yaw)
    # b2 = r x c, c = (c0, c1, 0)
    b20, b21, b22 = -r2 * c1, r2 * c0, r0 * c1 - r1 * c0
    nb = math.sqrt(b20 * b20 + b21 * b21 + b22 * b22)
    if nb < 1e-6:
        # r horizontal and along the yaw heading: keep the current body y axis instead
        b20, b21, b22 = R01, R11, R21
        p = b20 * r0 + b21 * r1 + b22 * r2
        b20, b21, b22 = b20 - p * r0, b21 - p * r1, b22 - p * r2
        nb = math.sqrt(b20 * b20 + b21 * b21 + b22 * b22)
    b20, b21, b22 = b20 / nb, b21 / nb, b22 / nb
    b10, b11, b12 = b21 * r2 - b22 * r1, b22 * r0 - b20 * r2, b20 * r1 - b21 * r0
    # E = R_d^T R; e_R = vee(E - E^T)/2
    E01 = b10 * R01 + b11 * R11 + b12 * R21
    E02 = b10 * R02 + b11 * R12 + b12 * R22
    E10 = b20 * R00 + b21 * R10 + b22 * R20
    E12 = b20 * R02 + b21 * R12 + b22 * R22
    E20 = r0 * R00 + r1 * R10 + r2 * R20
    E21 = r0 * R01 + r1 * R11 + r2 * R21
    E00 = b10 * R00 + b11 * R10 + b12 * R20
    E11 = b20 * R01 + b21 * R11 + b22 * R21
    E22 = r0 * R02 + r1 * R12 + r2 * R22
    eR0 = 0.5 * (E21 - E12)
    eR1 = 0.5 * (E02 - E20)
    eR2 = 0.5 * (E10 - E01)
    cth = 0.5 * (E00 + E11 + E22 - 1.0)
    err_angle = math.acos(min(1.0, max(-1.0, cth)))
    # feed-forward in world, then body: omega_ff = r x r_dot + yaw_rate e3
    f0 = r1 * rd2 - r2 * rd1
    f1 = r2 * rd0 - r0 * rd2
    f2 = r0 * rd1 - r1 * rd0 + yaw_rate_ff
    wb0 = R00 * f0 + R10 * f1 + R20 * f2 - k_rp * eR0
    wb1 = R01 * f0 + R11 * f1 + R21 * f2 - k_rp * eR1
    wb2 = R02 * f0 + R12 * f1 + R22 * f2 - k_yaw * eR2
    wb0 = min(rate_max, max(-rate_max, wb0))
    wb1 = min(rate_max, max(-rate_max, wb1))
    wb2 = min(rate_max, max(-rate_max, wb2))
    u = force_to_norm(U, thrust_max_n, curve_factor)
    tilt = math.acos(min(1.0, max(-1.0, r2)))
    return wb0, -wb1, -wb2, u, err_angle, tilt


class AttitudeSetpoint(NamedTuple):
    rate_sp_frd_rad_s: np.ndarray   # body-rate setpoint, body FRD [rad/s]
    thrust_norm: float              # normalized collective thrust in [0, 1]
    attitude_error_rad: float       # angle between current and desired attitude [rad]
    tilt_rad: float                 # angle of r from world vertical [rad]


_compiled_kernel = None


def _kernel():
    """:func:`attitude_kernel` compiled by numba (:mod:`app.core.tick_kernels`), made on
    first use (imported here: that module imports this one)."""
    global _compiled_kernel
    if _compiled_kernel is None:
        from app.core.tick_kernels import get_tick_kernel

        _compiled_kernel = get_tick_kernel("attitude")
    return _compiled_kernel


def _floats(v) -> list:
    """A short vector's components as a list of Python floats (flattened)."""
    if isinstance(v, np.ndarray):
        return v.reshape(-1).tolist()
    if type(v) is tuple or type(v) is list:
        try:
            return list(map(float, v))
        except TypeError:  # nested: flattened below
            pass
    return [float(x) for x in np.ravel(v)]


def attitude_setpoint(thrust_n: float, thrust_dir_world, yaw_sp_rad: float, q_world_flu,
                      gains, limits, thrust_model, rdot_world_1_s=(0.0, 0.0, 0.0),
                      yaw_rate_ff_rad_s: float = 0.0) -> AttitudeSetpoint:
    """Named form of :func:`attitude_kernel` (run compiled by numba).

    thrust_n: U [N]; thrust_dir_world: r (world z up); yaw_sp_rad: ENU yaw [rad];
    q_world_flu: current attitude (w, x, y, z) body FLU -> world; gains: AttitudeGains;
    limits: VehicleLimits (rate_max_rad_s); thrust_model: ThrustModelParams;
    rdot_world_1_s: rate of r [1/s] for the feed-forward.
    """
    # plain floats: numpy's per-call overhead would dominate on 3- and 4-vectors
    r, q, rd = _floats(thrust_dir_world), _floats(q_world_flu), _floats(rdot_world_1_s)
    if len(r) != 3 or len(q) != 4 or len(rd) != 3:
        raise ValueError("attitude_setpoint: thrust direction and rate need 3 components, the quaternion 4")
    if not (all_finite(r) and all_finite(q) and math.isfinite(thrust_n)):
        raise ValueError("attitude_setpoint: non-finite thrust, thrust direction or attitude")
    if not (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]) > 0.0 or not (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]) > 0.0:
        raise ValueError("attitude_setpoint: zero thrust direction or quaternion")
    o = (_compiled_kernel or _kernel())(float(thrust_n), r[0], r[1], r[2], float(yaw_sp_rad), q[0], q[1], q[2], q[3],
                        rd[0], rd[1], rd[2], float(yaw_rate_ff_rad_s), gains.k_roll_pitch_1_s,
                        gains.k_yaw_1_s, limits.rate_max_rad_s, thrust_model.thrust_max_n,
                        thrust_model.curve_factor)
    return AttitudeSetpoint(np.array(o[0:3]), o[3], o[4], o[5])
