"""The beyond-paper add-ons (app.core.flight_addons): the drag feed-forward gives the load its
drag force and nothing more, the integral force integrates the horizontal load error at its
rate up to its clamp, and the reference-shift integral is clamped and off at gain 0."""

from __future__ import annotations

import numpy as np
import pytest

from app.core.flight_addons import drag_compensated, drag_feedforward_n, force_integral_step, integral_shifted
from app.core.reference import RefSample

REF = RefSample(np.array([0.5, -0.2, 1.1]), np.array([0.3, 0.4, 0.0]), np.array([-0.1, 0.2, 0.05]),
                np.array([0.01, 0.0, -0.02]), np.array([0.0, 0.03, 0.0]))


def test_drag_compensation_off_is_the_same_reference():
    assert drag_compensated(REF, 0.0) is REF


def test_drag_compensation_asks_the_cable_for_the_load_drag():
    m, c_l = 0.1, 0.02
    k = c_l / m
    r = drag_compensated(REF, k)
    # at the equilibrium the cable supplies m (g e3 + p*''_law): the drag c_l p*' on top of m p*''
    np.testing.assert_allclose(m * np.asarray(r.acc_m_s2), m * REF.acc_m_s2 + c_l * REF.vel_m_s, rtol=1e-12)
    # and its derivatives follow (the law differentiates its reference)
    np.testing.assert_allclose(r.jerk_m_s3, REF.jerk_m_s3 + k * REF.acc_m_s2, rtol=1e-12)
    np.testing.assert_allclose(r.snap_m_s4, REF.snap_m_s4 + k * REF.jerk_m_s3, rtol=1e-12)
    np.testing.assert_array_equal(r.pos_m, REF.pos_m)
    np.testing.assert_array_equal(r.vel_m_s, REF.vel_m_s)


def test_drag_feedforward_adds_exactly_the_two_drags():
    """The input map asks (M + m) k p*' for the compensated reference; with the feed-forward the
    total extra thrust is the vehicle's drag c_V V plus the load's c_l p*', no more."""
    M, m, c_V, c_l = 1.2, 0.1, 0.05, 0.02
    k = c_l / m
    V = np.array([0.25, 0.35, -0.05])
    total = (M + m) * k * REF.vel_m_s + drag_feedforward_n(c_V, V, M, k, REF.vel_m_s)
    np.testing.assert_allclose(total, c_V * V + c_l * REF.vel_m_s, rtol=1e-12, atol=1e-15)


def test_the_drag_feedforward_moves_to_the_reference_velocity_on_a_slow_inner_loop():
    """The share of p*' in the feed-forward's velocity: 0 up to an attitude-loop lag of 0.3 s
    (the bench vehicle, 0.25 s: the measured velocity as before), 1 from 0.5 s, linear between; with
    share 1 the vehicle's own velocity no longer enters (no stiffness through the lag)."""
    from app.core.flight_addons import drag_reference_share

    assert drag_reference_share(1.0 / 6.0 + 0.088) == 0.0 and drag_reference_share(0.1) == 0.0
    assert drag_reference_share(0.4) == pytest.approx(0.5) and drag_reference_share(0.53) == 1.0
    assert drag_reference_share(float("nan")) == 0.0
    M, c_V = 1.2, 0.4
    V = np.array([0.25, 0.35, -0.05])
    np.testing.assert_allclose(drag_feedforward_n(c_V, V, M, 0.0, REF.vel_m_s, 1.0), c_V * REF.vel_m_s, atol=1e-15)
    np.testing.assert_allclose(drag_feedforward_n(c_V, V, M, 0.0, REF.vel_m_s, 0.5),
                               c_V * 0.5 * (V + REF.vel_m_s), atol=1e-15)


def test_a_soft_slow_draggy_vehicle_no_longer_whirls(monkeypatch):
    """The campaign's softest vehicle on ``bench`` (rate gains x0.52, motors x2.3, drag 0.74 N s/m,
    draw 0): the fitted attitude loop lags 0.53 s, and the drag feed-forward on the measured
    velocity made the load whirl at 2 rad/s (with the drag learnt only above 0.2 m/s it grew
    until the watchdog landed; learnt from 0.05 m/s it stays, 3.8 cm rms and 6.1 cm at worst);
    on the reference velocity it was gone (2.3 cm rms, 3.4 cm at worst). With the integral force
    slowed with the fitted law as well: 1.77 cm rms, 3.3 cm at worst on the reference velocity,
    2.32 cm and 4.0 cm on the measured one."""
    import app.core.flight as flight_mod
    from sim.scenarios.loader import load_scenario
    from sim.scenarios.montecarlo import draw
    from sim.scenarios.runner import run_scenario
    from sim.scenarios.vehicle_campaign import vehicle_ranges

    sc, drawn = draw(load_scenario("bench"), np.random.default_rng(0), vehicle_ranges())
    assert drawn["rate_loop.gain_scale"] < 0.55 and drawn["vehicle.linear_drag_n_s_m"] > 0.7
    s = run_scenario(sc, "slung", seed=0).summary
    assert s["completed"] and s["failsafe"] is None, s["failsafe"]
    assert s["inner_loop"]["drag_ff_reference_share"] == 1.0
    assert s["rms_err_m"] < 0.02 and s["max_err_m"] < 0.04
    monkeypatch.setattr(flight_mod, "drag_reference_share", lambda lag_s: 0.0)
    off = run_scenario(sc, "slung", seed=0).summary
    assert not off["completed"] or (off["rms_err_m"] > 1.2 * s["rms_err_m"] and off["max_err_m"] > 1.15 * s["max_err_m"]), off


def test_force_integral_integrates_the_horizontal_error_up_to_its_clamp():
    k, lim, dt = 1.5, 1.0, 0.004
    e = np.array([0.1, -0.05, 0.3])  # load error; the vertical part is b_hat's job
    F = np.zeros(3)
    steps = 0
    while steps < 10000:
        F_new = force_integral_step(F, REF.pos_m + e, REF.pos_m, dt, k, lim)
        assert F_new is not F and F_new[2] == 0.0
        if steps < 100:
            np.testing.assert_allclose(F_new - F, [-k * e[0] * dt, -k * e[1] * dt, 0.0], rtol=1e-9, atol=1e-15)
        F = F_new
        steps += 1
    assert F[0] == -lim and F[1] == lim, "each axis is clamped to the bound"
    # dt = 4 ms, k e_x = 0.15 N/s: the x axis reaches the clamp after lim / (k e_x) = 6.67 s
    F = np.zeros(3)
    for _ in range(int(round(5.0 / dt))):
        F = force_integral_step(F, REF.pos_m + e, REF.pos_m, dt, k, lim)
    assert F[0] == pytest.approx(-k * e[0] * 5.0, rel=1e-9)


def test_force_integral_holds_on_a_non_finite_error():
    F = np.array([0.2, -0.1, 0.0])
    assert force_integral_step(F, np.array([np.nan, 0.0, 1.0]), REF.pos_m, 0.004, 1.5, 1.0) is F


def test_reference_shift_off_and_held():
    ref, integ = integral_shifted(REF, REF.pos_m + 0.1, np.zeros(3), 0.004, 0.0, 1.0, True)
    assert ref is REF and not integ.any()
    I0 = np.array([0.02, -0.01, 0.0])
    ref, integ = integral_shifted(REF, REF.pos_m + 0.1, I0, 0.004, 0.5, 1.0, False)
    np.testing.assert_array_equal(integ, I0)
    np.testing.assert_allclose(ref.pos_m, REF.pos_m - 0.5 * I0, rtol=1e-12)
    np.testing.assert_array_equal(ref.vel_m_s, REF.vel_m_s)  # held: no rate term


def test_reference_shift_moves_against_the_error_and_is_clamped():
    k, smax, dt = 0.5, 0.3, 0.01
    e = np.array([0.2, 0.0, 0.4])
    integ = np.zeros(3)
    for _ in range(20000):
        ref, integ = integral_shifted(REF, REF.pos_m + e, integ, dt, k, smax, True)
    shift = np.asarray(ref.pos_m) - REF.pos_m
    assert shift[0] == pytest.approx(-smax) and shift[1] == 0.0 and shift[2] == 0.0
    np.testing.assert_allclose(np.asarray(ref.vel_m_s) - REF.vel_m_s, [-k * e[0], 0.0, 0.0], rtol=1e-12)
