"""QTM world (z up, mm, column-major rotation) <-> project world (m, quaternion w,x,y,z)."""

import math

import numpy as np
import pytest
from helpers import random_unit_quaternions

from app.core.frames import quat_angle_between, quat_to_rotmat
from mocap_bridge import qtm_frames as qf


def test_column_major_layout_of_a_yaw_of_90_degrees():
    # Body x (forward) points along world +y after a +90 deg yaw: R = [[0,-1,0],[1,0,0],[0,0,1]].
    s = math.sqrt(0.5)
    rot9 = qf.quat_wxyz_to_qtm_rotation((s, 0.0, 0.0, s))
    # Column-major: R11 R21 R31 | R12 R22 R32 | R13 R23 R33.
    np.testing.assert_allclose(rot9, [0, 1, 0, -1, 0, 0, 0, 0, 1], atol=1e-15)
    R = qf.qtm_rotation_colmajor_to_rotmat(rot9)
    np.testing.assert_allclose(R @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-15)
    q = qf.qtm_rotation_to_quat_wxyz(rot9)
    assert quat_angle_between(q, (s, 0, 0, s)) < 1e-12


def test_row_major_reading_would_be_the_inverse_rotation():
    # Guards the layout: reading QTM's floats row-major gives R^T, a different attitude.
    rng = np.random.default_rng(1)
    q = random_unit_quaternions(rng, 1)[0]
    rot9 = np.array(qf.quat_wxyz_to_qtm_rotation(q))
    R_wrong = rot9.reshape(3, 3)  # row-major
    np.testing.assert_allclose(R_wrong, quat_to_rotmat(q).T, atol=1e-12)
    assert np.max(np.abs(R_wrong - quat_to_rotmat(q))) > 1e-3


def test_rotation_round_trips_both_ways():
    rng = np.random.default_rng(2)
    for q in random_unit_quaternions(rng, 200):
        q2 = qf.qtm_rotation_to_quat_wxyz(qf.quat_wxyz_to_qtm_rotation(q))
        assert q2[0] >= 0.0
        assert quat_angle_between(q, q2) < 1e-7
        R = quat_to_rotmat(q)
        rot9 = qf.rotmat_to_qtm_rotation_colmajor(R)
        np.testing.assert_allclose(qf.qtm_rotation_colmajor_to_rotmat(rot9), R, atol=0)


def test_float32_wire_rotation_is_accepted_and_accurate():
    rng = np.random.default_rng(3)
    for q in random_unit_quaternions(rng, 100):
        rot32 = np.float32(qf.quat_wxyz_to_qtm_rotation(q)).astype(float)
        assert quat_angle_between(q, qf.qtm_rotation_to_quat_wxyz(rot32)) < 1e-6


def test_positions_mm_to_m_both_ways():
    rng = np.random.default_rng(4)
    for p in rng.normal(size=(100, 3)) * 3.0:
        mm = qf.world_m_to_qtm_position_mm(p)
        np.testing.assert_allclose(mm, p * 1000.0, rtol=1e-15)
        np.testing.assert_allclose(qf.qtm_position_mm_to_world_m(mm), p, rtol=1e-15)
    assert qf.qtm_position_mm_to_world_m((1500.0, -250.0, 1000.0)) == (1.5, -0.25, 1.0)


def test_pose_both_ways_and_lost_bodies_become_nan():
    s = math.sqrt(0.5)
    xyz, rot = qf.world_pose_to_qtm((1.0, 2.0, 3.0), (s, s, 0.0, 0.0))
    pos, quat, tracked = qf.qtm_pose_to_world(xyz, rot)
    assert tracked and pos == (1.0, 2.0, 3.0) and quat_angle_between(quat, (s, s, 0, 0)) < 1e-12
    # QTM marks a lost body with NaN everywhere; one NaN anywhere makes the whole pose lost.
    for bad_xyz, bad_rot in [((math.nan,) * 3, rot), (xyz, (math.nan,) * 9), ((1.0, math.nan, 2.0), rot)]:
        pos, quat, tracked = qf.qtm_pose_to_world(bad_xyz, bad_rot)
        assert not tracked and all(math.isnan(v) for v in (*pos, *quat))
    xyz, rot = qf.world_pose_to_qtm((math.nan,) * 3, (1, 0, 0, 0))
    assert all(math.isnan(v) for v in (*xyz, *rot))
    xyz, rot = qf.world_pose_to_qtm((0, 0, 0), (0, 0, 0, 0))
    assert all(math.isnan(v) for v in (*xyz, *rot))


def test_non_rotations_are_rejected():
    with pytest.raises(ValueError, match="not a proper rotation"):
        qf.qtm_rotation_to_quat_wxyz([2, 0, 0, 0, 1, 0, 0, 0, 1])
    with pytest.raises(ValueError, match="not a proper rotation"):
        qf.qtm_rotation_to_quat_wxyz([-1, 0, 0, 0, 1, 0, 0, 0, 1])  # reflection, det = -1
    with pytest.raises(ValueError, match="9 elements"):
        qf.qtm_rotation_to_quat_wxyz([1, 0, 0])
    with pytest.raises(ValueError, match="4 elements"):
        qf.quat_wxyz_to_qtm_rotation([1, 0, 0])
