"""Frame conversions both ways, against hand-checked cases."""

import math
import subprocess
import sys

import numpy as np
import pytest
from helpers import random_unit_quaternions

from app.core import frames as F


def _random_quats(n, seed=0):
    return random_unit_quaternions(np.random.default_rng(seed), n)


def test_vector_conversions_hand_cases():
    # East is NED +y, North is NED +x, Up is NED -z.
    np.testing.assert_allclose(F.enu_to_ned([1, 0, 0]), [0, 1, 0])
    np.testing.assert_allclose(F.enu_to_ned([0, 1, 0]), [1, 0, 0])
    np.testing.assert_allclose(F.enu_to_ned([0, 0, 1]), [0, 0, -1])
    # Body left is FRD -y; body up is FRD -z.
    np.testing.assert_allclose(F.flu_to_frd([0, 1, 0]), [0, -1, 0])
    np.testing.assert_allclose(F.flu_to_frd([0, 0, 1]), [0, 0, -1])


def test_vector_round_trips():
    rng = np.random.default_rng(1)
    for v in rng.normal(size=(50, 3)):
        np.testing.assert_allclose(F.ned_to_enu(F.enu_to_ned(v)), v, atol=0)
        np.testing.assert_allclose(F.frd_to_flu(F.flu_to_frd(v)), v, atol=0)


def test_quat_rotmat_round_trip():
    for q in _random_quats(200):
        R = F.quat_to_rotmat(q)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
        q2 = F.rotmat_to_quat(R)
        assert F.quat_angle_between(q, q2) < 1e-7


def test_quat_mul_matches_matrix_product():
    qs = _random_quats(40, seed=2)
    for a, b in zip(qs[::2], qs[1::2], strict=True):
        np.testing.assert_allclose(F.quat_to_rotmat(F.quat_mul(a, b)), F.quat_to_rotmat(a) @ F.quat_to_rotmat(b), atol=1e-12)


def test_attitude_enu_flu_ned_frd_both_ways():
    # Level, nose east in ENU (yaw_enu = 0) is level, heading 90 deg in NED.
    q_ned = F.quat_enu_flu_to_ned_frd([1, 0, 0, 0])
    roll, pitch, yaw = F.euler_zyx_from_rotmat(F.quat_to_rotmat(q_ned))
    assert roll == pytest.approx(0, abs=1e-12) and pitch == pytest.approx(0, abs=1e-12)
    assert yaw == pytest.approx(math.pi / 2, abs=1e-12)
    for q in _random_quats(100, seed=3):
        R = F.quat_to_rotmat(q)
        R_ned = F.rotmat_enu_flu_to_ned_frd(R)
        # The same physical vector, expressed both ways, must agree.
        v_flu = np.array([0.3, -1.2, 0.7])
        np.testing.assert_allclose(F.enu_to_ned(R @ v_flu), R_ned @ F.flu_to_frd(v_flu), atol=1e-12)
        back = F.quat_ned_frd_to_enu_flu(F.quat_enu_flu_to_ned_frd(q))
        assert F.quat_angle_between(q, back) < 1e-7


def test_yaw_conversion_both_ways():
    for yaw in np.linspace(-3, 3, 13):
        assert F.wrap_pi(F.yaw_ned_to_enu(F.yaw_enu_to_ned(yaw)) - yaw) == pytest.approx(0, abs=1e-12)
        R = F.rotmat_from_euler_zyx(0.0, 0.0, yaw)
        _, _, yaw_ned = F.euler_zyx_from_rotmat(F.rotmat_enu_flu_to_ned_frd(R))
        assert F.wrap_pi(yaw_ned - F.yaw_enu_to_ned(yaw)) == pytest.approx(0, abs=1e-12)


def test_euler_round_trip():
    rng = np.random.default_rng(4)
    for roll, pitch, yaw in rng.uniform([-3, -1.5, -3], [3, 1.5, 3], size=(50, 3)):
        assert np.allclose(F.euler_zyx_from_rotmat(F.rotmat_from_euler_zyx(roll, pitch, yaw)), (roll, pitch, yaw), atol=1e-9)


def test_core_imports_no_io_libraries():
    code = (
        "import sys, pkgutil, importlib, app.core\n"
        "for m in pkgutil.walk_packages(app.core.__path__, 'app.core.'):\n"
        "    importlib.import_module(m.name)\n"
        "bad = [n for n in ('mavsdk', 'zenoh', 'mcap', 'pymavlink', 'qtm_rt', 'asyncio') if n in sys.modules]\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "", f"app.core imported I/O libraries: {out.stdout.strip()}"


def test_yaw_of_quat_is_the_zyx_heading():
    from app.core.frames import euler_zyx_from_rotmat, quat_to_rotmat, rotmat_from_euler_zyx, rotmat_to_quat, yaw_of_quat

    for roll, pitch, yaw in ((0.0, 0.0, 0.7), (0.3, -0.2, -2.5), (-0.5, 0.4, 3.0)):
        q = rotmat_to_quat(rotmat_from_euler_zyx(roll, pitch, yaw))
        assert yaw_of_quat(q) == pytest.approx(yaw, abs=1e-12)
        assert yaw_of_quat(q) == euler_zyx_from_rotmat(quat_to_rotmat(q))[2]
