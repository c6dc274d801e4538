"""The one PX4 THR_MDL_FAC curve inverse (app.core.thrust_model.curve_inverse): a true inverse
on [0, 1], exact and cancellation-free as the curvature goes to zero, the same from numba
kernels and from Python, and what every user of the curve (attitude layer, simulator
parameters, rate-loop mixer) now goes through."""

from __future__ import annotations

from itertools import pairwise
import math

import numpy as np
import pytest
from numba import njit

from app.core.thrust_model import curve, curve_inverse, force_to_norm, motor_command, norm_to_force
from sim.physics.params import RotorParams, RateLoopParams, SimParams

FACS = (0.0, 1e-300, 1e-16, 1e-12, 1e-9, 1e-6, 1e-3, 0.1, 0.3, 0.5, 0.9, 1.0)


@njit(cache=False)
def _inverse_in_kernel(t, fac):
    return curve_inverse(t, fac)


@pytest.mark.parametrize("fac", FACS)
def test_inverse_round_trips_the_curve_on_the_unit_interval(fac):
    u = np.linspace(0.0, 1.0, 1001)
    for ui in u:
        back = curve_inverse(curve(ui, fac), fac)
        assert abs(back - ui) <= 4e-16 * max(1.0, ui), (fac, ui, back)
    t = np.linspace(0.0, 1.0, 1001)
    for ti in t:
        assert abs(curve(curve_inverse(ti, fac), fac) - ti) <= 4e-16, (fac, ti)


def test_inverse_is_monotone_and_clamps_outside_the_unit_interval():
    for fac in FACS:
        t = np.linspace(-0.5, 1.5, 2001)
        u = [curve_inverse(ti, fac) for ti in t]
        assert all(b >= a for a, b in pairwise(u)), fac
        assert curve_inverse(-1e-3, fac) == 0.0 and curve_inverse(1.0 + 1e-3, fac) == 1.0
        assert curve_inverse(math.nan, fac) == 0.0
        assert curve_inverse(0.0, fac) == 0.0 and curve_inverse(1.0, fac) == 1.0


def test_inverse_is_cancellation_free_near_zero_curvature():
    # At f -> 0 the curve is u itself: the inverse must return t to round-off, with no switch
    # at some small threshold; the textbook root (-b + sqrt(b^2 + 4 f t)) / (2 f) loses
    # every digit there (shown here, so this test would catch a return to that form).
    for fac in (1e-300, 1e-17, 1e-14, 1e-12, 1e-10):
        for t in (1e-9, 1e-3, 0.25, 0.5, 0.999):
            exact = t + fac * t * (1.0 - t)  # first order in f: u = t + f t (1 - t) + O(f^2)
            assert abs(curve_inverse(t, fac) - exact) <= 2.5e-16 * t, (fac, t)
    fac, t = 1e-14, 0.5
    b = 1.0 - fac
    textbook = (-b + math.sqrt(b * b + 4.0 * fac * t)) / (2.0 * fac)
    assert abs(textbook - t) > 1e-6  # cancellation in the textbook form
    assert curve_inverse(0.3, 0.0) == 0.3  # exactly the identity for PX4's default linear curve


def test_inverse_in_a_kernel_equals_the_python_call():
    for fac in FACS:
        for t in (-0.1, 0.0, 1e-12, 0.1, 0.4321, 0.999999, 1.0, 2.0, math.nan):
            assert _inverse_in_kernel(t, fac) == curve_inverse(t, fac)


def test_force_and_motor_command_are_the_curve_inverse_scaled():
    tmax = 33.2
    for fac in (0.0, 0.3, 1.0):
        for f_n in (0.5, 7.0, 20.0, 33.2):
            u = force_to_norm(f_n, tmax, fac)
            assert norm_to_force(u, tmax, fac) == pytest.approx(f_n, rel=1e-15)
        assert force_to_norm(-1.0, tmax, fac) == 0.0 and force_to_norm(math.nan, tmax, fac) == 0.0
        assert force_to_norm(40.0, tmax, fac) == 1.0
        for idle in (0.0, 0.15):
            assert motor_command(0.0, fac, idle) == idle and motor_command(1.0, fac, idle) == 1.0
            u = motor_command(0.6, fac, idle)
            assert curve((u - idle) / (1.0 - idle), fac) == pytest.approx(0.6, abs=1e-15)


@pytest.mark.parametrize("px4_fac", (0.0, 0.4))
@pytest.mark.parametrize("motor_fac", (0.0, 1e-11, 0.3, 1.0))  # 1e-11: no cancellation
def test_sim_params_thrust_norm_inverts_the_collective_thrust(px4_fac, motor_fac):
    p = SimParams(rotors=RotorParams(thrust_curve_fac=motor_fac, idle_u=0.1),
                  rate_loop=RateLoopParams(thr_mdl_fac=px4_fac))
    for tn in (0.0, 0.05, 0.3, 0.55, 0.9, 1.0):
        assert p.thrust_norm_for(p.collective_thrust_n(tn)) == pytest.approx(tn, abs=1e-12)
    with pytest.raises(ValueError, match="total_thrust_n"):
        p.thrust_norm_for(p.collective_thrust_n(1.0) * 1.01)
    with pytest.raises(ValueError, match="total_thrust_n"):
        p.thrust_norm_for(0.5 * p.collective_thrust_n(0.0))  # below the idle thrust
