"""The vehicle cascade's integral when the hover-thrust measurement changes the thrust model
flown (app.core.flight_blending.integral_rebased): what the integral already learnt of the
error leaves it, never more, never past zero."""

from __future__ import annotations

import numpy as np
import pytest

from app.core.flight_blending import integral_rebased

M, KI = 1.442, 0.4


def _force(integ):
    return M * KI * float(integ[2])


def test_a_weak_vehicles_wound_up_integral_gives_back_what_the_new_model_now_provides():
    # the model overrates the motors: the integral wound up to +3 N while the vehicle sat on the
    # floor commanding 17 N; the measurement says the motors make 0.8 of the model
    integ = np.array([0.01, -0.02, 3.0 / (M * KI)])
    out = integral_rebased(integ, 17.0, 1.0, 0.8, M, KI)
    # at the same throttle the model now gives 0.8 x: 17 N -> 13.6 N, 3.4 N of the correction
    # is in the model, so the integral's 3 N leave it (never past zero)
    assert _force(out) == pytest.approx(0.0)
    assert out[0] == integ[0] and out[1] == integ[1]
    # a smaller step takes out only its share
    out = integral_rebased(integ, 17.0, 1.0, 0.9, M, KI)
    assert _force(out) == pytest.approx(3.0 - 1.7)


def test_a_strong_vehicle_is_rebased_the_other_way():
    integ = np.array([0.0, 0.0, -2.0 / (M * KI)])  # the integral took 2 N off
    out = integral_rebased(integ, 12.0, 1.0, 1.25, M, KI)  # the model gives 1.25 x: +3 N at the same throttle
    assert _force(out) == pytest.approx(0.0)
    out = integral_rebased(integ, 12.0, 1.0, 1.1, M, KI)  # +1.2 N
    assert _force(out) == pytest.approx(-0.8)


def test_an_integral_of_the_other_sign_or_none_is_left_alone():
    integ = np.array([0.0, 0.0, -1.0 / (M * KI)])
    assert np.array_equal(integral_rebased(integ, 15.0, 1.0, 0.8, M, KI), integ)  # k down, integral negative
    zero = np.zeros(3)
    assert np.array_equal(integral_rebased(zero, 15.0, 1.0, 0.8, M, KI), zero)
    assert np.array_equal(integral_rebased(integ, float("nan"), 1.0, 1.2, M, KI), integ)
    assert np.array_equal(integral_rebased(integ, 15.0, 1.0, 1.2, M, 0.0), integ)  # no integral action


def test_the_input_is_not_modified_in_place():
    integ = np.array([0.0, 0.0, 5.0])
    integral_rebased(integ, 17.0, 1.0, 0.8, M, KI)
    assert integ[2] == 5.0
