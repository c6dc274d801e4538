"""The shared test helpers of tests/helpers.py can fail: a wrong derivative is caught, a process that
does not end is killed with its group."""

from __future__ import annotations

import socket

import numpy as np
import psutil
import pytest
from helpers import (CliProcess, assert_reference_derivatives, central_difference, numeric_jacobian,
                      random_unit_quaternions, run_cli)

from app.core.reference import CircleReference
from app.plumbing.net import free_local_port

pytestmark = pytest.mark.realtime


def test_central_difference_and_jacobian_are_exact_on_quadratics():
    assert central_difference(lambda x: 3.0 * x * x - x, 2.0, 1e-3) == pytest.approx(11.0, rel=1e-12)
    a = np.array([[1.0, 2.0, -1.0], [0.5, 0.0, 4.0]])
    f = lambda x: a @ x + np.array([x[0] * x[1], x[2] ** 2])
    x = np.array([0.3, -1.2, 2.0])
    expected = a + np.array([[x[1], x[0], 0.0], [0.0, 0.0, 2 * x[2]]])
    np.testing.assert_allclose(numeric_jacobian(f, x, 1e-4), expected, rtol=0, atol=1e-9)


class _WrongSnap:
    """A circle whose snap is off by 1e-3 m/s^4 along x."""

    def __init__(self):
        self._c = CircleReference((0.0, 0.0, 1.0), 1.0, 4.0)

    def sample(self, t):
        s = self._c.sample(t)
        s.snap_m_s4[0] += 1e-3
        return s


def test_reference_derivative_check_passes_a_circle_and_catches_a_wrong_snap():
    assert_reference_derivatives(CircleReference((0.0, 0.0, 1.0), 1.0, 4.0), [0.3, 1.7], h=1e-4, atol=1e-6)
    with pytest.raises(AssertionError, match="snap_m_s4"):
        assert_reference_derivatives(_WrongSnap(), [0.3], h=1e-4, atol=1e-6)


def test_random_unit_quaternions_are_unit_and_spread_over_the_sphere():
    q = random_unit_quaternions(np.random.default_rng(5), 4000)
    assert q.shape == (4000, 4)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, rtol=0, atol=1e-15)
    # uniform on S^3: zero mean and E[q q^T] = I / 4 (sampling error ~ 1/sqrt(4000))
    np.testing.assert_allclose(q.mean(axis=0), 0.0, atol=0.05)
    np.testing.assert_allclose(q.T @ q / len(q), np.eye(4) / 4, atol=0.03)


def _gone(pid: int) -> bool:
    try:
        return psutil.Process(pid).status() == psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return True


@pytest.mark.timeout(120)
def test_run_cli_kills_a_process_that_does_not_end_and_fails_naming_it(tmp_path):
    # `slung sim` runs until stopped
    args = ("sim", "--mocap", "none", "--mavlink-bind", "127.0.0.1:0",
            "--mavlink-port", str(free_local_port(socket.SOCK_DGRAM)))
    with pytest.raises(AssertionError, match="slung sim --mocap none .* did not end within 4 s"):
        run_cli(*args, timeout_s=4)
    with CliProcess(*args, log_path=tmp_path / "sim.txt") as p:
        assert p.wait_for(r"running", 60), p.text()
        pid = p.pid
    assert _gone(pid)


def test_wait_until_returns_the_first_true_value_and_gives_up_at_the_timeout():
    import time

    from helpers import wait_until

    calls = []

    def third_time():
        calls.append(1)
        return len(calls) if len(calls) >= 3 else 0

    assert wait_until(third_time, 5.0, 0.001) == 3 and len(calls) == 3
    t0 = time.monotonic()
    assert wait_until(lambda: None, 0.2, 0.01) is None  # the last (false) value
    assert 0.2 <= time.monotonic() - t0 < 2.0
