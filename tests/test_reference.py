"""Reference trajectories: derivatives against finite differences, C^4 joints, timing limits."""

import math

import numpy as np
import pytest
from helpers import REF_FIELDS, assert_reference_derivatives

from app.core.reference import CircleReference, HoldReference, WaypointReference, S1_MAX

FIELDS = REF_FIELDS


def _check_derivatives(ref, times):
    assert_reference_derivatives(ref, times, h=1e-5, atol=1e-6, rtol=1e-7, atol_relative=True)


@pytest.mark.parametrize("clockwise", [False, True])
def test_circle_derivatives_and_geometry(clockwise):
    ref = CircleReference((0.5, -1.0, 1.2), 0.8, 4.0, phase_rad=0.3, clockwise=clockwise)
    _check_derivatives(ref, np.linspace(0.1, 7.9, 17))
    s = ref.sample(1.234)
    assert np.linalg.norm(s.pos_m - ref.center_m) == pytest.approx(0.8, rel=1e-14)
    assert np.linalg.norm(s.vel_m_s) == pytest.approx(0.8 * 2 * math.pi / 4.0, rel=1e-14)
    # direction: counter-clockwise means positive z angular momentum about the centre
    lz = np.cross(s.pos_m - ref.center_m, s.vel_m_s)[2]
    assert (lz < 0) == clockwise
    assert ref.duration_s == math.inf


def test_paper_circle_starts_where_the_paper_says():
    s = CircleReference((0, 0, 0), 1.0, 10.0).sample(0.0)
    np.testing.assert_allclose(s.pos_m, [1, 0, 0], atol=1e-15)
    np.testing.assert_allclose(s.vel_m_s, [0, 0.2 * math.pi, 0], atol=1e-15)


def test_hold():
    ref = HoldReference([1.0, 2.0, 3.0])
    s = ref.sample(12.0)
    np.testing.assert_array_equal(s.pos_m, [1, 2, 3])
    for f in FIELDS[1:]:
        np.testing.assert_array_equal(getattr(s, f), 0.0)


def _wp():
    return WaypointReference([[0, 0, 1], [2, 0, 1], [2, 1.5, 2.0], [2, 1.5, 2.0], [0, 0, 1]], 0.8, 0.6, stop_s=0.5)


def test_waypoint_derivatives_inside_legs():
    ref = _wp()
    ts = []
    for t0, dur in ref.leg_times_s:
        if dur > 0:
            ts += list(t0 + dur * np.array([0.13, 0.5, 0.77]))
    _check_derivatives(ref, ts)


def test_waypoint_is_c4_at_every_joint():
    ref = _wp()
    eps = 1e-7
    for t0, dur in ref.leg_times_s:
        for tj in (t0, t0 + dur):
            a, b = ref.sample(tj - eps), ref.sample(tj + eps)
            for f in FIELDS:
                np.testing.assert_allclose(getattr(a, f), getattr(b, f), atol=1e-5, err_msg=f"{f} jumps at t={tj}")
            for f in FIELDS[1:]:  # at rest at every waypoint, up to the snap
                assert np.abs(getattr(b, f)).max() < 1e-4


def test_waypoint_timing_meets_speed_and_acceleration_limits():
    ref = _wp()
    ts = np.linspace(0, ref.duration_s, 20001)
    speed = np.array([np.linalg.norm(ref.sample(t).vel_m_s) for t in ts])
    acc = np.array([np.linalg.norm(ref.sample(t).acc_m_s2) for t in ts])
    assert speed.max() <= 0.8 * (1 + 1e-9) and acc.max() <= 0.6 * (1 + 1e-9)
    # and one of the limits is reached on every leg (legs are not slower than needed)
    for t0, dur in ref.leg_times_s:
        if dur == 0:
            continue
        sel = (ts >= t0) & (ts <= t0 + dur)
        assert speed[sel].max() > 0.8 * 0.999 or acc[sel].max() > 0.6 * 0.999
    assert S1_MAX == pytest.approx(630 / 256, rel=1e-9)
    # duration = sum of legs + dwells; ends at the last point
    assert ref.duration_s == pytest.approx(sum(d for _, d in ref.leg_times_s) + 0.5 * 4, rel=1e-12)
    np.testing.assert_allclose(ref.sample(ref.duration_s + 3).pos_m, [0, 0, 1])
    np.testing.assert_allclose(ref.sample(-1).pos_m, [0, 0, 1])


def test_bad_inputs_name_the_field():
    with pytest.raises(ValueError, match="radius_m"):
        CircleReference((0, 0, 0), -1.0, 10.0)
    with pytest.raises(ValueError, match="period_s"):
        CircleReference((0, 0, 0), 1.0, 0.0)
    with pytest.raises(ValueError, match="center_m"):
        CircleReference((0, 0), 1.0, 1.0)
    with pytest.raises(ValueError, match="points_m"):
        WaypointReference([[0, 0]], 1.0, 1.0)
    with pytest.raises(ValueError, match="max_speed_m_s"):
        WaypointReference([[0, 0, 0], [1, 0, 0]], 0.0, 1.0)
    with pytest.raises(ValueError, match="max_acc_m_s2"):
        WaypointReference([[0, 0, 0], [1, 0, 0]], 1.0, math.nan)
    with pytest.raises(ValueError, match="stop_s"):
        WaypointReference([[0, 0, 0], [1, 0, 0]], 1.0, 1.0, stop_s=-1)
    with pytest.raises(ValueError, match="point_m"):
        HoldReference([0, 0, math.inf])
