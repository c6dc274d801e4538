"""Tracking the thrust model's k in the slung-load phases (:mod:`app.core.thrust_tracking`):
a battery sag is moved from b_hat into k and the flight completes; a thrust step beyond b_max
still saturates the estimator (the check keeps its meaning); without the tracking the same
sag ends the flight as "estimator saturated" (so the closed-loop test can fail)."""

import math

import pytest

import app.core.thrust_tracking as T
from sim.scenarios.loader import load_scenario
from sim.scenarios.runner import run_scenario

T0 = 14.3


def _tracker(k0=1.0):
    tt = T.ThrustTracker()
    tt.start(0.0, k0)
    return tt


def test_b_hat_moved_into_k_keeps_the_thrust_sent_and_stays_within_rate_and_span():
    tt = _tracker()
    # b_hat = -0.2 N over 0.1 s with tau 2 s: 0.01 N moved, k down by 0.01 / T0
    delta, k = tt.update(0.1, -0.2, 0.39, 1.0, T0)
    assert delta == pytest.approx(-0.01) and k == pytest.approx(1.0 - 0.01 / T0)
    # the thrust sent is kept: U = |U_x| - b_hat changes by delta (b_hat' = b_hat - delta)
    # and the force-to-thrust map divides by k' = k (1 + delta / T0): U' / k' == U / k at U = T0
    U = T0
    assert (U + delta) / k == pytest.approx(U / 1.0, rel=1e-12)
    # the rate limit: 1 % of T0 per second
    tt = _tracker()
    delta, _ = tt.update(0.1, -0.3, 10.0, 1.0, T0)  # a large b_max: the gate does not act
    assert delta == pytest.approx(-0.01 * T0 * 0.1)  # not -0.3 * 0.1 / 2
    tt = _tracker()
    delta, _ = tt.update(1.0, -3.0, 10.0, 1.0, T0)
    assert delta == pytest.approx(-0.01 * T0 * 1.0)
    # the span: k stays within 15 % of the take-off value
    tt = _tracker(k0=1.0)
    r = tt.update(1.0, -3.0, 10.0, 0.851, T0)
    assert r[1] == pytest.approx(0.85)
    assert tt.update(2.0, -3.0, 10.0, 0.85, T0) is None


def test_nothing_moves_near_the_bound_too_often_or_before_start():
    tt = T.ThrustTracker()
    assert tt.update(1.0, -0.2, 0.39, 1.0, T0) is None  # not started
    tt = _tracker()
    assert tt.update(0.05, -0.2, 0.39, 1.0, T0) is None  # under the 0.1 s interval
    assert tt.update(0.2, -0.32, 0.39, 1.0, T0) is None  # |b_hat| above 80 % of b_max: a disturbance
    assert tt.update(0.3, math.nan, 0.39, 1.0, T0) is None
    assert tt.update(0.4, -0.1, 0.39, 1.0, T0) is not None


def test_the_operator_is_told_every_two_percent():
    tt = _tracker(1.0)
    assert tt.tell(0.99) is None
    msg = tt.tell(0.979)
    assert "1.000 -> 0.979" in msg and "-2.1 %" in msg
    assert tt.tell(0.97) is None


def _bench(schedule):
    sc = load_scenario("bench", {"disturbance": {"thrust_bias_n": 0.1, "schedule": schedule}})
    return run_scenario(sc, duration_s=60.0).summary


SAG = [{"t_s": 16.0, "kind": "ramp", "duration_s": 5.0, "thrust_bias_n": -0.4}]  # the campaign's battery_sag


def test_a_battery_sag_in_tracking_is_tracked_and_the_flight_completes():
    s = _bench(SAG)
    assert s["completed"], s.get("failsafe")
    k0 = s["hover_thrust"]["thrust_scale"]
    # 0.4 N of a 14.3 N hover lost: k down by about 2.8 %
    assert s["thrust_scale"] / k0 - 1.0 == pytest.approx(-0.4 / 14.3, abs=0.008)
    assert any("thrust model tracked in flight" in e["text"] for e in s["estimator_events"]), s["estimator_events"]


def test_without_the_tracking_the_same_sag_saturates_the_estimator(monkeypatch):
    monkeypatch.setattr(T.ThrustTracker, "update", lambda self, *a: None)
    s = _bench(SAG)
    assert not s["completed"] and "estimator saturated" in s["failsafe"]


def test_a_thrust_step_beyond_b_max_still_saturates_the_estimator():
    s = _bench([{"t_s": 16.0, "kind": "step", "thrust_bias_n": 0.5}])
    assert not s["completed"] and "estimator saturated" in s["failsafe"]
