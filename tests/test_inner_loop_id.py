"""The inner-loop identification (app.core.inner_loop_id, app.core.inner_loop_takeoff) on
synthetic data with a known lag, delay and noise: it recovers them, and a sign, unit or frame
error is caught; the law's fit keeps its stated margin or refuses with the figures."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.core.inner_loop_id import (CABLE_LOOP_SEPARATION, K_R_MIN_1_S, PHASE_MARGIN_DEG, TIME_SCALE_SEPARATION,
                                    AxisFit, fit_axis,
                                    fit_inner_loop_law, resample_zoh)
from app.core.inner_loop_takeoff import InnerLoopTakeoff

MOCAP_NOISE_RAD = math.radians(0.1)  # the bench mocap's attitude noise


def _doublet_sp(t, t0=0.3, a=0.4, p=0.1):
    x = t - t0
    return np.where((x >= 0) & (x < p), a, 0.0) - np.where((x >= p) & (x < 3 * p), a, 0.0) \
        + np.where((x >= 3 * p) & (x < 4 * p), a, 0.0)


def _plant(t_sp, u_sp, t_meas, lag=None, delay=0.0, second=None, gain=1.0, h=1e-4, t_end=2.6):
    """The true angle at ``t_meas``: the held setpoint, delayed, through the rate model, integrated
    (Euler at 0.1 ms: an independent integration from the fit's exact discretization)."""
    t = np.arange(0.0, t_end, h)
    idx = np.searchsorted(t_sp, t - delay, side="right") - 1
    u = np.where(idx >= 0, u_sp[np.clip(idx, 0, None)], 0.0) * gain
    w = wd = phi = 0.0
    out = np.empty_like(t)
    for k in range(len(t)):
        if second is None:
            w += h * (u[k] - w) / lag
        else:
            wn, z = second
            wd += h * (wn * wn * (u[k] - w) - 2 * z * wn * wd)
            w += h * wd
        phi += h * w
        out[k] = phi
    return np.interp(t_meas, t, out)


def _data(lag=0.05, delay=0.012, second=None, gain=1.0, noise=MOCAP_NOISE_RAD, seed=3, fs_sp=250.0, fs_m=200.0):
    rng = np.random.default_rng(seed)
    t_sp = np.arange(0.0, 2.6, 1.0 / fs_sp)
    # the doublet plus the attitude layer's feedback-like jitter
    u_sp = _doublet_sp(t_sp) + 0.03 * rng.standard_normal(len(t_sp))
    t_m = np.arange(0.0013, 2.6, 1.0 / fs_m)
    y = _plant(t_sp, u_sp, t_m, lag, delay, second, gain) + 0.02 + noise * rng.standard_normal(len(t_m))
    return t_sp, u_sp, t_m, y


@pytest.mark.parametrize("lag,delay", [(0.04, 0.008), (0.07, 0.015), (0.14, 0.02), (0.02, 0.03)])
def test_first_order_lag_and_delay_are_recovered(lag, delay):
    f = fit_axis("roll", *_data(lag=lag, delay=delay))
    assert f.model == "first-order"
    assert f.lag_s == pytest.approx(lag, rel=0.12, abs=0.004)
    assert f.delay_s == pytest.approx(delay, abs=0.004)
    assert f.effective_lag_s == pytest.approx(lag + delay, rel=0.06, abs=0.003)
    lo, hi = f.effective_lag_ci_s
    assert lo <= f.effective_lag_s <= hi and hi - lo < 0.3 * (lag + delay)
    assert f.gain == pytest.approx(1.0, abs=0.05)
    assert f.r2 > 0.8 and not f.problems(), f.describe()


def test_second_order_is_chosen_where_it_fits_better_and_its_mean_lag_is_right():
    wn, z, delay = 30.0, 0.45, 0.01
    f = fit_axis("pitch", *_data(second=(wn, z), delay=delay, noise=0.3 * MOCAP_NOISE_RAD))
    assert f.model == "second-order", f.describe()
    assert f.wn_rad_s == pytest.approx(wn, rel=0.15)
    assert f.zeta == pytest.approx(z, abs=0.12)
    assert f.effective_lag_s == pytest.approx(delay + 2 * z / wn, abs=0.006)


def test_a_sign_error_shows_as_a_negative_gain_and_is_not_trusted():
    t_sp, u_sp, t_m, y = _data()
    f = fit_axis("roll", t_sp, u_sp, t_m, -y)
    assert f.gain == pytest.approx(-1.0, abs=0.1)
    assert any("gain" in p for p in f.problems())


def test_a_units_error_degrees_for_radians_is_not_trusted():
    t_sp, u_sp, t_m, y = _data()
    f = fit_axis("roll", t_sp, u_sp, t_m, np.degrees(y))
    assert f.gain > 20 and any("gain" in p for p in f.problems())


def test_a_delay_is_not_mistaken_for_lead_a_later_response_fits_a_longer_lag():
    a = fit_axis("roll", *_data(lag=0.05, delay=0.0))
    b = fit_axis("roll", *_data(lag=0.05, delay=0.03))
    assert b.effective_lag_s - a.effective_lag_s == pytest.approx(0.03, abs=0.006)


def test_no_excitation_is_not_trusted():
    t_sp, _, t_m, _ = _data()
    rng = np.random.default_rng(1)
    f = fit_axis("roll", t_sp, 0.002 * rng.standard_normal(len(t_sp)), t_m, MOCAP_NOISE_RAD * rng.standard_normal(len(t_m)))
    assert f.problems()


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="need 10 and 20"):
        fit_axis("roll", [0.0, 1.0], [0.0, 0.0], [0.0], [0.0])
    t_sp, u_sp, t_m, y = _data()
    y[5] = math.nan
    with pytest.raises(ValueError, match="non-finite"):
        fit_axis("roll", t_sp, u_sp, t_m, y)


def test_zero_order_hold_resampling_keeps_the_integral():
    t = np.array([0.0, 0.003, 0.011, 0.02])
    u = np.array([1.0, -2.0, 0.5, 7.0])
    h = 0.002
    r = resample_zoh(t, u, 0.0, 0.02, h)
    assert r.sum() * h == pytest.approx(1.0 * 0.003 - 2.0 * 0.008 + 0.5 * 0.009)


def _fit(axis="pitch", lag=0.07, delay=0.014, hi=None):
    eff = lag + delay
    return AxisFit(axis, "first-order", lag, delay, math.nan, math.nan, 1.0, eff, (eff * 0.98, hi or eff * 1.02),
                   0.97, 0.001, 400, 0.08, 1.0)


def test_the_law_fit_keeps_the_configured_law_on_a_fast_inner_loop():
    law = fit_inner_loop_law([_fit(lag=0.03, delay=0.01)], 6.0, 0.35)
    assert law.ok and law.k_rp_1_s == 6.0 and law.time_s == 0.35
    assert law.phase_margin_deg >= PHASE_MARGIN_DEG


def test_a_slower_inner_loop_lowers_the_attitude_gain_to_the_margin_and_lengthens_the_law():
    law = fit_inner_loop_law([_fit(lag=0.14, delay=0.02)], 6.0, 0.35)
    assert law.ok and law.k_rp_1_s < 6.0
    # the margin holds exactly at the gain chosen: 90 - atan(T k) - delay k = PM
    k = law.k_rp_1_s
    assert 90.0 - math.degrees(math.atan(0.14 * k) + 0.02 * k) == pytest.approx(PHASE_MARGIN_DEG, abs=0.01)
    hi = 0.16 * 1.02
    assert law.time_s == pytest.approx(TIME_SCALE_SEPARATION * (1.0 / k + hi))
    # slower still: smaller gain, longer law
    slower = fit_inner_loop_law([_fit(lag=0.2, delay=0.03)], 6.0, 0.35)
    assert slower.k_rp_1_s < k and slower.time_s > law.time_s


def test_the_cable_gains_are_kept_on_the_bench_vehicle_and_lowered_with_the_attitude_loops_lag():
    # the bench vehicle's loop (k_R 6, effective lag 0.088 s): k_om (1/6 + 0.088) = 0.76 <= 1.1, kept
    bench = fit_inner_loop_law([_fit(lag=0.07, delay=0.018, hi=0.088)], 6.0, 0.35, k_om_1_s=3.0)
    assert bench.ok and bench.cable_scale == 1.0 and "cable gains x1.00 (unchanged)" in bench.reason
    # a soft rate loop (effective lag 0.16 s): k_R lowered, and k_om scaled to the separation exactly
    soft = fit_inner_loop_law([_fit(lag=0.14, delay=0.02)], 6.0, 0.35, k_om_1_s=3.0)
    closed = 1.0 / soft.k_rp_1_s + 0.16 * 1.02
    assert soft.ok and soft.cable_scale < 1.0
    assert 3.0 * soft.cable_scale * closed == pytest.approx(CABLE_LOOP_SEPARATION)
    assert soft.as_dict()["cable_scale"] == soft.cable_scale
    # not asked (no k_om): the cable gains are not touched
    assert fit_inner_loop_law([_fit(lag=0.14, delay=0.02)], 6.0, 0.35).cable_scale == 1.0


def test_no_safe_fit_refuses_with_the_figures():
    law = fit_inner_loop_law([_fit(lag=0.5, delay=0.06)], 6.0, 0.35)
    assert not law.ok
    assert "not lifting the load" in law.reason and "rate loop effective lag 560 ms" in law.reason
    assert law.k_rp_1_s < K_R_MIN_1_S or law.time_needed_s > 1.0


def _quat_about(axis, ang):
    q = [math.cos(ang / 2), 0.0, 0.0, 0.0]
    q[1 + axis] = math.sin(ang / 2)
    return q


def test_takeoff_identifier_excites_records_and_fits_both_axes_in_flu():
    """The take-off identifier on a simulated vehicle whose rate follows the FRD setpoint with a
    known lag: roll FLU x = FRD x, pitch FLU y = -FRD y (a frame error would give gain -1)."""
    il = InnerLoopTakeoff(6.0, 0.35)
    il.start(1.0)
    lag, dt = 0.06, 0.004
    w = np.zeros(2)
    ang = np.zeros(2)
    t = 1.0
    amp = 0.0
    while not il.step(t):
        sp = np.asarray(il.excitation_frd(t))
        amp = max(amp, float(np.max(np.abs(sp))))
        flu = np.array([sp[0], -sp[1]])
        qr, qp = _quat_about(0, ang[0]), _quat_about(1, ang[1])
        # compose the two small rotations (x then y): the attitude now, captured now
        q = [qr[0] * qp[0], qr[1] * qp[0], qr[0] * qp[2], qr[1] * qp[2]]
        il.add(t, sp, t, q, True)
        for _ in range(40):  # then the vehicle flies this setpoint until the next
            w += (flu - w) * (1 - math.exp(-0.0001 / lag))
            ang += w * 0.0001
        t += dt
        assert t < 10.0
    res = il.result
    assert amp == pytest.approx(0.4)
    assert res.refusal is None, res.describe()
    for f in res.fits:
        assert f.gain == pytest.approx(1.0, abs=0.05), f.describe()
        assert f.effective_lag_s == pytest.approx(lag, abs=0.006), f.describe()
    assert res.law.ok and "flying" not in res.describe()


def test_takeoff_identifier_refuses_a_vehicle_that_does_not_answer():
    il = InnerLoopTakeoff(6.0, 0.35)
    il.start(0.0)
    t = 0.0
    while not il.step(t):
        il.add(t, il.excitation_frd(t), t, [1.0, 0.0, 0.0, 0.0], True)
        t += 0.004
    assert il.result.refusal is not None and "not lifting the load" in il.result.refusal
