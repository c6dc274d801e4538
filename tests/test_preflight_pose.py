"""The mocap pose on its own before a flight (app.core.preflight_pose): level, at rest, z up,
each row with a reason that says what to fix."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.core import preflight_pose as pp


def quat_axis_angle(axis, deg):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    h = math.radians(deg) / 2
    return (math.cos(h), *(math.sin(h) * a))


LEVEL = (1.0, 0.0, 0.0, 0.0)


def test_level_within_the_named_limit():
    assert pp.level_row(LEVEL).ok
    assert pp.level_row(quat_axis_angle((0, 0, 1), 137.0)).ok  # heading does not matter
    assert pp.level_row(quat_axis_angle((1, 1, 0), pp.LEVEL_MAX_DEG - 0.2)).ok
    r = pp.level_row(quat_axis_angle((1, 0, 0), 8.0))
    assert not r.ok and "8.0 deg off level" in r.reason and "put it level" in r.reason


def test_a_y_up_set_up_is_named():
    # QTM calibrated y up: a level vehicle's up axis is the world's y (turned 90 deg about x)
    r = pp.level_row(quat_axis_angle((1, 0, 0), -90.0))
    assert not r.ok
    assert "QTM axes: z must be up; y-up set-up detected" in r.reason and "calibrate QTM z up" in r.reason
    assert "y-up" in r.value  # the table's value says it too
    assert "x-up set-up detected" in pp.level_row(quat_axis_angle((0, 1, 0), 90.0)).reason
    assert "points down" in pp.level_row(quat_axis_angle((1, 0, 0), 180.0)).reason
    # a hanging start: tilted in hover is fine, another vertical is not
    assert pp.up_axis_row(quat_axis_angle((1, 0, 0), 15.0)).ok
    assert "y-up" in pp.up_axis_row(quat_axis_angle((1, 0, 0), 90.0)).reason


def test_no_orientation_is_not_level():
    r = pp.level_row((math.nan,) * 4)
    assert not r.ok and "6DOF rigid body" in r.reason


def _samples(v, n=20, dt=0.05, noise=0.0005, seed=1):
    rng = np.random.default_rng(seed)
    p0 = np.array([0.1, -0.2, 0.1])
    return [(k * dt, tuple(p0 + np.asarray(v) * k * dt + rng.normal(0, noise, 3))) for k in range(n)]


def test_at_rest_averages_out_the_mocap_noise():
    r = pp.rest_row("vehicle", _samples((0.0, 0.0, 0.0), noise=0.001))
    assert r.ok, r
    v, span, n = pp.speed_fit_m_s(_samples((0.03, 0.0, 0.0), noise=0.0))
    assert v == pytest.approx(0.03) and n == 20 and span == pytest.approx(0.95)
    r = pp.rest_row("load", _samples((0.0, 0.08, 0.0), noise=0.0))
    assert not r.ok and "the load moves at 8.0 cm/s" in r.reason and "come to rest" in r.reason


def test_at_rest_uses_the_last_second_and_needs_frames():
    moving_then_still = [(t - 2.0, (1.0 * (t - 2.0), 0.0, 0.0)) for t, _ in _samples((0, 0, 0), n=20)]
    still = [(k * 0.05, (0.0, 0.0, 0.0)) for k in range(21)]
    assert pp.speed_fit_m_s(moving_then_still + still)[0] == pytest.approx(0.0)
    r = pp.rest_row("vehicle", still[:3])
    assert not r.ok and "could not be measured" in r.reason
    # the same frame seen twice (the pre-flight samples faster than frames change) counts once
    assert pp.speed_fit_m_s([(0.0, (0, 0, 0))] * 10)[2] == 1


def test_floor_start_placement():
    rows = pp.placement_rows("floor", 0.0, 0.5, 0.25, (0.0, 0.0, 0.1), (0.3, 0.0, 0.02))
    assert [r.item for r in rows] == ["mocap: vehicle on the floor", "mocap: load on the floor", "mocap: cable"]
    assert all(r.ok for r in rows), rows
    # z down: both below the floor
    rows = pp.placement_rows("floor", 0.0, 0.5, 0.25, (0.0, 0.0, -0.1), (0.3, 0.0, -0.02))
    assert not rows[0].ok and "below the floor" in rows[0].reason and "z up" in rows[0].reason
    # the vehicle held up in the air, and the load beyond the cable's reach
    rows = pp.placement_rows("floor", 0.0, 0.5, 0.25, (0.0, 0.0, 0.9), (1.2, 0.0, 0.0))
    assert not rows[0].ok and "a floor start needs it landed" in rows[0].reason
    assert rows[1].ok and not rows[2].ok and "cable_length_m" in rows[2].reason
    # a bare vehicle: no load rows
    assert [r.item for r in pp.placement_rows("floor", 0.0, None, 0.25, (0.0, 0.0, 0.1))] == ["mocap: vehicle on the floor"]


def test_hanging_start_placement():
    ok = pp.placement_rows("hanging", 0.0, 0.5, 0.25, (0.0, 0.0, 2.0), (0.02, 0.0, 1.5))
    assert all(r.ok for r in ok) and ok[-1].item == "mocap: load below the vehicle"
    # the load above the vehicle: z is not up (or the bodies swapped)
    bad = pp.placement_rows("hanging", 0.0, 0.5, 0.25, (0.0, 0.0, 1.5), (0.0, 0.0, 2.0))
    assert not bad[-1].ok and "not below the vehicle" in bad[-1].reason
    # hanging at 0.9 m on a configured 0.5 m cable
    bad = pp.placement_rows("hanging", 0.0, 0.5, 0.25, (0.0, 0.0, 2.0), (0.0, 0.0, 1.1))
    assert not bad[-1].ok and "correct [flight] cable_length_m" in bad[-1].reason
    below = pp.placement_rows("hanging", 0.0, None, 0.25, (0.0, 0.0, -0.4))
    assert not below[0].ok and "needs it hovering" in below[0].reason
    # a vehicle standing on the floor with the load beside it is no hanging start
    landed = pp.placement_rows("hanging", 0.0, 0.5, 0.25, (0.0, 0.0, 0.1), (0.3, 0.0, 0.0))
    assert not landed[0].ok and "with the load hanging off the floor on the 0.5 m cable" in landed[0].reason
    # an untracked body is not judged here (the tracking rows say so)
    assert pp.placement_rows("hanging", 0.0, 0.5, 0.25, (0.0, 0.0, 2.0), (math.nan,) * 3)[-1].item \
        == "mocap: vehicle above the floor"
