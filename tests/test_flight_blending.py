"""Controller choice and blending (app.core.flight_blending): the blends are continuous and
end on the new controller's force, the hand-over and hand-back carry what one controller
learned into the other, and the cascade targets put the vehicle a cable length above the load
reference."""

from __future__ import annotations


import numpy as np
import pytest

from app.core.flight_blending import (CascadeTarget, SwitchBlend, blend, hand_back_integral, handover_b_hat0,
                                      handover_b_hat_measured,
                                      smoothstep)
from app.core.flight_config import Controller
from app.core.reference import CircleReference, HoldReference


def test_smoothstep_is_a_c1_monotone_weight_from_0_to_1():
    xs = np.linspace(-0.5, 1.5, 2001)
    ys = np.array([smoothstep(x) for x in xs])
    assert ys[0] == 0.0 and ys[-1] == 1.0 and np.all(np.diff(ys) >= 0)
    h = 1e-6
    for x in (0.0, 1.0):  # zero slope at both ends: no kink where the blend starts or stops
        assert abs(smoothstep(x + h) - smoothstep(x - h)) / (2 * h) < 1e-5
    assert smoothstep(0.5) == pytest.approx(0.5)


def test_blend_ends_on_each_force():
    a, b = np.array([1.0, 2.0, 10.0]), np.array([-1.0, 0.5, 12.0])
    np.testing.assert_array_equal(blend(a, b, 0.0), a)
    np.testing.assert_array_equal(blend(a, b, 1.0), b)


def test_switch_blend_starts_at_the_frozen_force_and_ends_on_the_new_one():
    sb = SwitchBlend(0.3)
    F_new = np.array([0.0, 0.0, 15.0])
    np.testing.assert_array_equal(sb.apply(0.0, F_new), F_new)  # nothing frozen: the new force
    F_old = np.array([1.0, -0.5, 13.0])
    sb.freeze(1.0, F_old)
    F_old[0] = 99.0  # the frozen force is a copy
    np.testing.assert_allclose(sb.apply(1.0, F_new), [1.0, -0.5, 13.0])
    prev = sb.apply(1.0, F_new)
    for t in np.linspace(1.0, 1.3, 31)[1:]:
        F = sb.apply(t, F_new)
        assert np.linalg.norm(F - prev) < 0.3, "the blend must not jump"
        prev = F
    np.testing.assert_array_equal(prev, F_new)
    assert not sb.active, "the blend ends once it reached the new force"
    sb.freeze(2.0, np.array([np.nan, 0.0, 1.0]))
    assert not sb.active, "a non-finite force is never frozen"


def test_switch_blend_state_round_trips():
    sb = SwitchBlend(0.3)
    sb.freeze(1.0, np.array([0.0, 0.0, 5.0]))
    saved = sb.state
    sb.apply(2.0, np.zeros(3))
    sb.state = saved
    assert sb.active and sb.t0_s == 1.0


def test_handover_b_hat0_is_the_thrust_error_the_integral_learned():
    M, ki = 1.2, 0.4
    # the cascade's integral I_z made a force M k_i I_z: b_hat takes that, with the sign of a thrust error
    assert handover_b_hat0(M, ki, -0.25, 1.0) == pytest.approx(M * ki * 0.25)
    assert handover_b_hat0(M, ki, -100.0, 0.5) == 0.5 and handover_b_hat0(M, ki, 100.0, 0.5) == -0.5


def test_handover_b_hat_measured_is_the_weight_the_thrust_misses():
    """Thrust actual = U + b: with the load hanging W = F_z - M a_Vz - m a_lz averages to
    (M + m) g - b, so b = (M + m) g - W; clamped to the projection's bound."""
    Mt, g = 1.6, 9.81
    assert handover_b_hat_measured(Mt, g, Mt * g - 0.7, 5.0) == pytest.approx(0.7)
    assert handover_b_hat_measured(Mt, g, Mt * g + 0.3, 5.0) == pytest.approx(-0.3)
    assert handover_b_hat_measured(Mt, g, 0.0, 2.0) == 2.0 and handover_b_hat_measured(Mt, g, 100.0, 2.0) == -2.0


def test_hand_back_and_handover_are_inverse_for_the_slung_law():
    M, m, ki, b = 1.2, 0.1, 0.4, 0.17
    integ = hand_back_integral(Controller.SLUNG, b, M, m, ki, np.zeros(3))
    assert integ[0] == integ[1] == 0.0
    assert handover_b_hat0(M, ki, integ[2], 10.0) == pytest.approx(b, rel=1e-12)


def test_hand_back_from_a_cascade_keeps_its_integral_force():
    M, m, ki = 1.2, 0.1, 0.4
    tr = np.array([0.01, -0.02, 0.3])
    for c in (Controller.BASELINE, Controller.SHAPED):
        integ = hand_back_integral(c, 0.0, M, m, ki, tr)
        np.testing.assert_allclose(M * integ, (M + m) * tr, rtol=1e-12)  # same force on M as on M + m
    np.testing.assert_array_equal(hand_back_integral(Controller.SLUNG, 0.2, M, m, 0.0, tr), np.zeros(3))


def test_baseline_target_is_a_cable_length_above_the_load_reference():
    ref = CircleReference(center_m=(0.0, 0.0, 1.0), radius_m=0.5, period_s=8.0)
    ct = CascadeTarget(Controller.BASELINE, 0.5, 9.81)
    for t in (0.0, 1.3, 4.0):
        pos, r = ct.sample(ref, t, 0.5, 9.81)
        np.testing.assert_allclose(pos, ref.sample(t).pos_m + [0.0, 0.0, 0.5], atol=1e-12)


def test_shaped_target_hangs_the_load_on_the_shaped_reference():
    """At rest on a hold the shaped target is straight above the load; on a moving reference
    the cable feed-forward tilts it by the shaped acceleration: |target - p_s| = d."""
    d, g = 0.5, 9.81
    ct = CascadeTarget(Controller.SHAPED, d, g)
    pos, _ = ct.sample(HoldReference((0.2, 0.0, 1.0)), 5.0, d, g)
    np.testing.assert_allclose(pos, (0.2, 0.0, 1.5), atol=1e-12)
    ref = CircleReference(center_m=(0.0, 0.0, 1.0), radius_m=0.5, period_s=8.0)
    ct.sample(ref, 0.0, d, g)
    shaped = ct._shaped.ref  # the ZV-shaped load reference, built once for this load reference
    for t in (3.0, 5.0, 7.5):
        pos, r = ct.sample(ref, t, d, g)
        assert ct._shaped.ref is shaped
        ps = shaped.sample(t)
        cable = np.asarray(pos) - ps.pos_m
        assert np.linalg.norm(cable) == pytest.approx(d, rel=1e-12)
        G = np.asarray(ps.acc_m_s2) + [0.0, 0.0, g]  # the load's acceleration plus gravity, along the cable
        np.testing.assert_allclose(cable / d, G / np.linalg.norm(G), atol=1e-12)
        assert np.linalg.norm(ps.pos_m - ref.sample(t).pos_m) < 0.5, "shaping delays, it does not move far"
