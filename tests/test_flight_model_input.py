"""The estimator's model input (app.core.flight_model_input): the force is the thrust along
the body z axis less the learned external force, and the cable model picks the measured
length once known and never calls a load on the floor hanging."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from app.core.flight_model_input import cable_model, model_force_n
from app.core.frames import quat_to_rotmat
from app.core.params import ThrustModelParams
from app.core.thrust_model import thrust_force_n

TM = ThrustModelParams()


@pytest.mark.parametrize("q", [(1.0, 0.0, 0.0, 0.0), (math.cos(0.2), math.sin(0.2), 0.0, 0.0),
                               (0.9, 0.1, -0.2, 0.3)])
def test_model_force_is_thrust_plus_b_hat_along_body_z_less_the_integral_force(q):
    q = np.asarray(q) / np.linalg.norm(q)
    F_I = np.array([0.1, -0.05, 0.0])
    u, b = 0.45, 0.2
    F = model_force_n(u, TM, b, q, F_I)
    z_body = quat_to_rotmat(q)[:, 2]
    np.testing.assert_allclose(F, (thrust_force_n(u, TM) + b) * z_body - F_I, rtol=1e-12, atol=1e-12)


def _est(load_z, dist):
    return SimpleNamespace(load_pos_m=np.array([0.0, 0.0, load_z]), cable_dist_m=dist)


def test_cable_model_uses_the_measured_length_once_known():
    d, taut, on_floor = cable_model(_est(0.5, 0.548), 0.0, 0.55, 0.5, 0.375)
    assert d == 0.55 and taut and not on_floor
    d, taut, _ = cable_model(_est(0.5, 0.52), 0.0, 0.55, 0.5, 0.375)
    assert d == 0.55 and not taut, "2 cm short of the measured length: slack"


def test_a_load_on_the_floor_is_never_hanging():
    for d_id in (math.nan, 0.5):
        _, taut, on_floor = cable_model(_est(0.005, 0.5), 0.0, d_id, 0.5, 0.375)
        assert on_floor and not taut


def test_before_identification_a_lifted_load_on_a_shorter_cable_counts_as_hanging():
    # the cable may be shorter than configured, by up to its tolerance (d_min = 0.375 m)
    d, taut, _ = cable_model(_est(0.1, 0.42), 0.0, math.nan, 0.5, 0.375)
    assert d == 0.5 and taut
    # off the floor by more than the 1 cm a resting load reads within, on a distance the
    # tolerance allows: carried by the cable (modelled as falling, the estimate lags the lift
    # of a cable shorter than configured by centimetres and the lift-off is declared early)
    _, taut, on_floor = cable_model(_est(0.02, 0.42), 0.0, math.nan, 0.5, 0.375)
    assert taut and not on_floor, "2 cm above the floor on a cable the tolerance allows: hanging"
    _, taut, on_floor = cable_model(_est(0.005, 0.42), 0.0, math.nan, 0.5, 0.375)
    assert on_floor and not taut, "5 mm above the floor: still resting"
    _, taut, _ = cable_model(_est(0.1, 0.30), 0.0, math.nan, 0.5, 0.375)
    assert not taut, "shorter than any cable the tolerance allows: slack"
