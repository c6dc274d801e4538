"""Frames and rotations: the one home of every frame convention in the project.

Conventions
-----------
* Quaternions are tuples/arrays ``(w, x, y, z)`` (scalar first), unit norm, and describe the
  rotation from a body frame to a world frame: ``v_world = R(q) v_body``.
* Project world frame: ENU-like, z up (``e3 = [0, 0, 1]``), metres. Body frame: FLU.
* PX4 world frame: NED; PX4 body frame: FRD.

  - world vectors: ``x_ned = y_enu, y_ned = x_enu, z_ned = -z_enu`` (an involution);
  - body vectors: ``FRD = (x, -y, -z) FLU`` (an involution);
  - attitude: ``R_ned_frd = T_ENU2NED @ R_enu_flu @ T_FLU2FRD``.
* Qualisys (QTM) world: z up, millimetres; converted by :mod:`mocap_bridge` in one place.
* The quaternion <-> matrix pair (:func:`quat_to_rotmat`, :func:`rotmat_to_quat`) is the mocap
  payload's convention and lives with it, in :mod:`slung_wire.quaternions`.
"""

from __future__ import annotations

import math

import numpy as np

from slung_wire.quaternions import quat_to_rotmat, rotmat_to_quat

#: Maps an ENU world vector to NED (and back: the matrix is its own inverse).
T_ENU_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
#: Maps an FLU body vector to FRD (and back).
T_FLU_FRD = np.diag([1.0, -1.0, -1.0])


def enu_to_ned(v_enu) -> np.ndarray:
    """World vector ENU -> NED."""
    v = np.asarray(v_enu, dtype=float)
    return np.array([v[1], v[0], -v[2]])


def ned_to_enu(v_ned) -> np.ndarray:
    """World vector NED -> ENU."""
    v = np.asarray(v_ned, dtype=float)
    return np.array([v[1], v[0], -v[2]])


def flu_to_frd(v_flu) -> np.ndarray:
    """Body vector FLU -> FRD."""
    v = np.asarray(v_flu, dtype=float)
    return np.array([v[0], -v[1], -v[2]])


def frd_to_flu(v_frd) -> np.ndarray:
    """Body vector FRD -> FLU."""
    v = np.asarray(v_frd, dtype=float)
    return np.array([v[0], -v[1], -v[2]])


def quat_normalize(q) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    n = math.sqrt(float(q @ q))
    if not n > 0.0:
        raise ValueError("quaternion has zero or NaN norm")
    return q / n


def quat_mul(a, b) -> np.ndarray:
    """Hamilton product ``a * b`` of ``(w, x, y, z)`` quaternions (apply b, then a)."""
    aw, ax, ay, az = (float(c) for c in a)
    bw, bx, by, bz = (float(c) for c in b)
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def quat_conj(q) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    return np.array([q[0], -q[1], -q[2], -q[3]])


def quat_angle_between(a, b) -> float:
    """Angle [rad] of the relative rotation between two attitudes (sign of q ignored)."""
    d = abs(float(np.dot(quat_normalize(a), quat_normalize(b))))
    return 2.0 * math.acos(min(1.0, d))


def yaw_of_quat(q_wxyz) -> float:
    """Yaw [rad] of a body -> world quaternion ``(w, x, y, z)``: the z-y'-x'' heading about the
    world z axis from the world x axis (ENU/FLU: from +x, counter-clockwise; NED/FRD: from
    north, clockwise)."""
    R = quat_to_rotmat(q_wxyz)
    return math.atan2(R[1, 0], R[0, 0])


def euler_zyx_from_rotmat(R) -> tuple[float, float, float]:
    """(roll, pitch, yaw) [rad], intrinsic z-y'-x'' (aerospace) of a body->world matrix."""
    R = np.asarray(R, dtype=float)
    roll = math.atan2(R[2, 1], R[2, 2])
    pitch = -math.asin(max(-1.0, min(1.0, R[2, 0])))
    yaw = math.atan2(R[1, 0], R[0, 0])
    return roll, pitch, yaw


def rotmat_from_euler_zyx(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Body->world matrix ``Rz(yaw) Ry(pitch) Rx(roll)``."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def rotmat_enu_flu_to_ned_frd(R_enu_flu) -> np.ndarray:
    """Attitude body FLU -> world ENU  ==>  body FRD -> world NED (and back: an involution)."""
    return T_ENU_NED @ np.asarray(R_enu_flu, dtype=float) @ T_FLU_FRD


rotmat_ned_frd_to_enu_flu = rotmat_enu_flu_to_ned_frd


def quat_enu_flu_to_ned_frd(q_enu_flu) -> np.ndarray:
    """Quaternion ``(w,x,y,z)`` FLU->ENU  ==>  FRD->NED (sign chosen with w >= 0)."""
    return rotmat_to_quat(rotmat_enu_flu_to_ned_frd(quat_to_rotmat(q_enu_flu)))


def quat_ned_frd_to_enu_flu(q_ned_frd) -> np.ndarray:
    """Quaternion ``(w,x,y,z)`` FRD->NED  ==>  FLU->ENU (sign chosen with w >= 0)."""
    return rotmat_to_quat(rotmat_ned_frd_to_enu_flu(quat_to_rotmat(q_ned_frd)))


def yaw_enu_to_ned(yaw_enu_rad: float) -> float:
    """Heading: ENU yaw (from +x east, counter-clockwise) -> NED yaw (from north, clockwise)."""
    return wrap_pi(math.pi / 2.0 - yaw_enu_rad)


def yaw_ned_to_enu(yaw_ned_rad: float) -> float:
    return wrap_pi(math.pi / 2.0 - yaw_ned_rad)


def wrap_pi(a: float) -> float:
    """Angle wrapped into [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi
