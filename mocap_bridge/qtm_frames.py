"""QTM world <-> project world: the ONE place where Qualisys coordinates are converted.

Conventions
-----------
* **QTM world**: the lab's calibrated frame, z up (``AxisUpwards = +Z`` in QTM's 3D
  parameters), positions in **millimetres**, rigid-body rotation as a 3x3 matrix
  ``R_qtm`` with ``p_world = R_qtm p_body + t``, sent on the wire **column-major**:
  the 9 floats are ``R11, R21, R31, R12, R22, R32, R13, R23, R33``.
* **Project world** (:mod:`app.core.frames`): z up, metres, same axes as QTM's world (the
  lab's QTM calibration defines x/y; this module only rescales mm -> m and changes the
  rotation representation). Orientation is a unit quaternion ``(w, x, y, z)`` rotating the
  body frame into the world.
* **Body frame**: QTM's rigid-body local frame, which the operator must define in QTM as FLU
  (x forward, y left, z up) so that it equals the project's body frame.

Lost bodies: QTM sends NaN for every float of an untracked body; any non-finite value in a
position or rotation makes the whole pose "not tracked" here (NaN position and quaternion),
so a half-valid pose never reaches the estimator.

Both directions live here: QTM -> project (bridge) and project -> QTM (the simulator's
QTM-protocol server in :mod:`sim.bench.qtm`).
"""

from __future__ import annotations

import math

import numpy as np

from slung_wire.quaternions import quat_to_rotmat, rotmat_to_quat
from slung_wire.checks import all_finite

#: Millimetres per metre (QTM's length unit).
MM_PER_M = 1000.0

_NAN3 = (math.nan, math.nan, math.nan)
_NAN4 = (math.nan, math.nan, math.nan, math.nan)
_NAN9 = (math.nan,) * 9

#: Largest deviation from orthonormality accepted for a QTM rotation matrix (float32 data
#: gives ~1e-7; a larger error means a corrupt packet, not a rounding artefact).
ROTATION_ORTHONORMAL_TOL = 1e-3


def qtm_position_mm_to_world_m(xyz_mm) -> tuple[float, float, float]:
    """QTM world position [mm] -> project world position [m] (NaN triple when not finite)."""
    x, y, z = (float(v) for v in xyz_mm)
    if not all_finite((x, y, z)):
        return _NAN3
    return (x / MM_PER_M, y / MM_PER_M, z / MM_PER_M)


def world_m_to_qtm_position_mm(pos_world_m) -> tuple[float, float, float]:
    """Project world position [m] -> QTM world position [mm] (NaN triple when not finite)."""
    x, y, z = (float(v) for v in pos_world_m)
    if not all_finite((x, y, z)):
        return _NAN3
    return (x * MM_PER_M, y * MM_PER_M, z * MM_PER_M)


def qtm_rotation_colmajor_to_rotmat(rot9) -> np.ndarray:
    """The 9 column-major floats of a QTM 6D body -> 3x3 matrix ``R`` (body -> world)."""
    r = np.asarray(rot9, dtype=float)
    if r.shape != (9,):
        raise ValueError(f"QTM rotation must have 9 elements, got shape {r.shape}")
    # Column-major: element k is R[k % 3, k // 3]; numpy's Fortran order is exactly that.
    return r.reshape((3, 3), order="F")


def rotmat_to_qtm_rotation_colmajor(R) -> tuple[float, ...]:
    """3x3 matrix ``R`` (body -> world) -> the 9 column-major floats QTM sends."""
    R = np.asarray(R, dtype=float)
    if R.shape != (3, 3):
        raise ValueError(f"rotation matrix must be 3x3, got shape {R.shape}")
    return tuple(R.reshape(9, order="F").tolist())


def qtm_rotation_to_quat_wxyz(rot9) -> tuple[float, float, float, float]:
    """QTM column-major rotation -> quaternion ``(w, x, y, z)``, ``w >= 0``, body -> world.

    Returns NaN when any element is not finite. Raises ValueError when the matrix is not a
    rotation (orthonormality error above :data:`ROTATION_ORTHONORMAL_TOL` or det < 0).
    """
    r = tuple(float(v) for v in rot9)
    if len(r) != 9:
        raise ValueError(f"QTM rotation must have 9 elements, got {len(r)}")
    if not all_finite(r):
        return _NAN4
    # Columns of R are r[0:3], r[3:6], r[6:9]: orthonormal with det +1 for a rotation. Checked in
    # plain floats (this runs once per body per frame in the bridge; numpy's overhead dominates).
    c0, c1, c2 = r[0:3], r[3:6], r[6:9]

    def dot(a, b):
        return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]

    err = max(abs(dot(c0, c0) - 1.0), abs(dot(c1, c1) - 1.0), abs(dot(c2, c2) - 1.0),
              abs(dot(c0, c1)), abs(dot(c0, c2)), abs(dot(c1, c2)))
    cross01 = (c0[1] * c1[2] - c0[2] * c1[1], c0[2] * c1[0] - c0[0] * c1[2], c0[0] * c1[1] - c0[1] * c1[0])
    if err > ROTATION_ORTHONORMAL_TOL or dot(cross01, c2) < 0.0:
        raise ValueError(f"QTM rotation matrix is not a proper rotation (|R^T R - I| = {err:.3g})")
    q = rotmat_to_quat(qtm_rotation_colmajor_to_rotmat(r))
    return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))


def quat_wxyz_to_qtm_rotation(quat_wxyz) -> tuple[float, ...]:
    """Quaternion ``(w, x, y, z)`` body -> world -> QTM's 9 column-major floats.

    The quaternion is normalised first; NaN (or a zero quaternion) gives nine NaN, which is
    how QTM marks a lost body.
    """
    q = tuple(float(v) for v in quat_wxyz)
    if len(q) != 4:
        raise ValueError(f"quaternion must have 4 elements (w, x, y, z), got {len(q)}")
    n = math.sqrt(sum(c * c for c in q))
    if not (math.isfinite(n) and n > 0.0):
        return _NAN9
    return rotmat_to_qtm_rotation_colmajor(quat_to_rotmat(tuple(c / n for c in q)))


def qtm_pose_to_world(xyz_mm, rot9) -> tuple[tuple[float, float, float], tuple[float, float, float, float], bool]:
    """QTM 6D pose -> ``(pos_world_m, quat_wxyz, tracked)``; NaN pose and False when lost."""
    pos = qtm_position_mm_to_world_m(xyz_mm)
    quat = qtm_rotation_to_quat_wxyz(rot9)
    if not (all_finite(pos) and all_finite(quat)):
        return _NAN3, _NAN4, False
    return pos, quat, True


def world_pose_to_qtm(pos_world_m, quat_wxyz) -> tuple[tuple[float, float, float], tuple[float, ...]]:
    """Project pose -> QTM ``(xyz_mm, rot9_colmajor)``; all NaN when either part is lost."""
    pos = world_m_to_qtm_position_mm(pos_world_m)
    rot = quat_wxyz_to_qtm_rotation(quat_wxyz)
    if not (all_finite(pos) and all_finite(rot)):
        return _NAN3, _NAN9
    return pos, rot
