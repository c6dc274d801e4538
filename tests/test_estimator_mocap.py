"""The mocap state estimator: error statistics on a known truth, latency compensation,
dropouts (bounded prediction, then lost), stale frames, the cable-direction constraint."""

import math

import numpy as np
import pytest

from slung_wire.mocap_types import BodySample, MocapFrame
from app.core.reference import CircleReference
from app.core.state_estimator import EstimatorConfig, StateEstimator

D = 0.5
G = np.array([0.0, 0.0, 9.81])
CIRCLE = CircleReference((0.0, 0.0, 1.5), 1.0, 10.0)  # the paper's circle, 0.1 rev/s


def truth(t):
    """Load on the circle, vehicle on the equilibrium cable direction above it."""
    s = CIRCLE.sample(t)
    gv = G + s.acc_m_s2
    n = gv / np.linalg.norm(gv)
    # n' from the jerk (d/dt of gv/|gv|)
    ndot = (s.jerk_m_s3 - n * (n @ s.jerk_m_s3)) / np.linalg.norm(gv)
    return s.pos_m, s.vel_m_s, s.pos_m + D * n, s.vel_m_s + D * ndot, n, np.cross(n, ndot)


def frames(t_end, rate_hz=200.0, sigma=0.0005, seed=1, drop_load=None):
    rng = np.random.default_rng(seed)
    out = []
    for k in range(int(t_end * rate_hz)):
        t = k / rate_hz
        p, _, P, _, _, _ = truth(t)
        lost = drop_load is not None and drop_load[0] <= t < drop_load[1]
        load = BodySample("load", tuple(p + rng.normal(0, sigma, 3)), tracked=True) if not lost else BodySample("load")
        out.append((t, MocapFrame(k, int(round(t * 1e6)), 0,
                                  (BodySample("vehicle", tuple(P + rng.normal(0, sigma, 3)), (1.0, 0.0, 0.0, 0.0), tracked=True),
                                   load))))
    return out


def run(est, fr, latency_s, t_from=1.0):
    errs = []
    for t, f in fr:
        est.add_frame(f)
        now = t + latency_s  # the frame arrives latency_s after capture; the controller acts now
        if t >= t_from:
            e = est.estimate(now)
            p, v, P, V, n, w = truth(now)
            errs.append((np.linalg.norm(e.load_pos_m - p), np.linalg.norm(e.load_vel_m_s - v),
                         np.linalg.norm(e.vehicle_pos_meas_m - P), np.linalg.norm(e.vehicle_vel_meas_m_s - V),
                         math.degrees(math.acos(min(1.0, float(e.cable_dir @ n)))), np.linalg.norm(e.cable_rate_rad_s - w)))
    return np.array(errs)


def test_error_statistics_at_default_noise_and_latency():
    est = StateEstimator(EstimatorConfig(cable_length_m=D))
    errs = run(est, frames(12.0), latency_s=0.007)
    rms = np.sqrt(np.mean(errs**2, axis=0))
    # 0.5 mm noise at 200 Hz, 7 ms latency, 0.63 m/s: the filter must beat the raw sample's
    # latency error (4.4 mm) by far and keep velocities within a few cm/s.
    assert rms[0] < 1.0e-3 and rms[2] < 1.0e-3, rms
    assert rms[1] < 0.035 and rms[3] < 0.035, rms
    assert rms[4] < 0.3, rms  # cable direction [deg]
    assert rms[5] < 0.1, rms  # cable rate [rad/s]


def test_latency_compensation_beats_the_last_sample():
    est = StateEstimator(EstimatorConfig(cable_length_m=D))
    lat = 0.010
    errs = run(est, frames(6.0, sigma=0.0), latency_s=lat)
    # the last raw sample is 0.63 m/s * 10 ms = 6.3 mm behind; the prediction is not
    assert np.max(errs[:, 0]) < 1.0e-3


def test_cable_constraint_and_consistent_vehicle_state():
    est = StateEstimator(EstimatorConfig(cable_length_m=D))
    for _, f in frames(2.0):
        est.add_frame(f)
    e = est.estimate(2.0)
    assert abs(float(e.cable_dir @ e.cable_rate_rad_s)) < 1e-12
    assert abs(np.linalg.norm(e.cable_dir) - 1.0) < 1e-12
    np.testing.assert_allclose(e.vehicle_pos_m, e.load_pos_m + D * e.cable_dir, atol=1e-12)
    np.testing.assert_allclose(e.vehicle_vel_m_s, e.load_vel_m_s + D * np.cross(e.cable_rate_rad_s, e.cable_dir), atol=1e-12)
    assert abs(e.cable_dist_m - D) < 2e-3
    # tension of a load on the paper circle: m |g + a| = 0.144 * 9.818 = 1.414 N
    assert abs(e.tension_est_n - 0.144 * np.linalg.norm(G + CIRCLE.sample(2.0).acc_m_s2)) < 0.15


def test_load_dropout_predicts_then_reports_lost():
    cfg = EstimatorConfig(cable_length_m=D, load_timeout_s=0.15)
    est = StateEstimator(cfg)
    fr = frames(4.0, drop_load=(3.0, 4.0))
    for t, f in fr:
        est.add_frame(f)
        if 3.0 <= t < 3.1:
            e = est.estimate(t)
            assert e.load_ok, t  # bounded prediction while the sample is missing
            assert np.linalg.norm(e.load_pos_m - truth(t)[0]) < 0.02  # vs 6 cm if frozen
        if t >= 3.16:
            e = est.estimate(t)
            assert not e.load_ok and e.vehicle_ok
            assert e.load_age_s > cfg.load_timeout_s
    assert est.stats.load_missing == 200
    # the prediction stops at the timeout horizon: it does not run away
    far = est.estimate(10.0)
    near = est.estimate(3.0 + cfg.load_timeout_s)
    np.testing.assert_allclose(far.load_pos_m, near.load_pos_m, atol=1e-9)


def test_stale_vehicle_frames():
    est = StateEstimator(EstimatorConfig(cable_length_m=D, vehicle_timeout_s=0.1))
    for _t, f in frames(1.0):
        est.add_frame(f)
    assert est.estimate(1.05).vehicle_ok
    e = est.estimate(1.2)
    assert not e.vehicle_ok and e.vehicle_age_s == pytest.approx(1.2 - 0.995, abs=1e-9)


def test_out_of_order_and_repeated_frames_are_ignored():
    est = StateEstimator(EstimatorConfig(cable_length_m=D))
    fr = frames(0.5)
    for _, f in fr:
        est.add_frame(f)
    before = est.estimate(0.5)
    est.add_frame(fr[10][1])
    est.add_frame(fr[-1][1])
    after = est.estimate(0.5)
    assert est.stats.stale_frames == 2
    np.testing.assert_array_equal(before.load_pos_m, after.load_pos_m)


def test_not_converged_until_init_frames():
    est = StateEstimator(EstimatorConfig(cable_length_m=D, init_frames=10))
    fr = frames(0.2)
    for _, f in fr[:5]:
        est.add_frame(f)
    assert not est.estimate(0.025).valid
    for _, f in fr[5:12]:
        est.add_frame(f)
    assert est.estimate(0.06).valid


def test_never_seen_body_is_nan_and_lost():
    est = StateEstimator()
    est.add_frame(MocapFrame(0, 0, 0, (BodySample("vehicle", (0, 0, 0.1), (1, 0, 0, 0), tracked=True), BodySample("load"))))
    e = est.estimate(0.0)
    assert not e.load_ok and np.all(np.isnan(e.load_pos_m))


@pytest.mark.parametrize("field, value", [("load_sigma_m", 0.0), ("vehicle_timeout_s", -1.0), ("init_frames", 0),
                                          ("cable_length_m", math.nan)])
def test_bad_config_names_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        EstimatorConfig(**{field: value})


def test_compiled_estimate_equals_the_python_source():
    """The numba-compiled estimate (default) and the same source run as Python (jit=False)
    give the same state, through a load dropout (lost, then re-acquired), with and without a
    model acceleration, before the vehicle is seen and before convergence."""
    fr = frames(1.5, drop_load=(0.6, 0.9))
    fields = ("load_pos_m", "load_vel_m_s", "load_acc_m_s2", "vehicle_pos_m", "vehicle_vel_m_s",
              "vehicle_pos_meas_m", "vehicle_vel_meas_m_s", "vehicle_acc_m_s2", "cable_dir", "cable_rate_rad_s")
    scalars = ("cable_dist_m", "tension_est_n", "vehicle_age_s", "load_age_s")
    ests = [StateEstimator(jit=True), StateEstimator(jit=False)]
    assert ests[0]._estimate_kernel is not ests[1]._estimate_kernel
    seen_lost = seen_ok = 0
    for k, (t, f) in enumerate([(0.0, None)] + fr):
        for e in ests:
            if f is not None:
                e.add_frame(f, t + 0.004)
            if k % 3 == 0:  # a model acceleration on some steps
                e.set_model_acceleration((0.1, -0.2, 0.05 * math.sin(t)), (-0.3, 0.2, 0.0))
            elif k % 3 == 1:
                e.set_model_acceleration(None, None)
        for dt_now in (0.004, 0.05, 0.3):  # the last one beyond both timeouts
            a, b = (e.estimate(t + dt_now) for e in ests)
            for name in fields:
                x, y = getattr(a, name), getattr(b, name)
                assert x.shape == (3,) and np.array_equal(np.isnan(x), np.isnan(y)), name
                assert np.allclose(x, y, rtol=0, atol=1e-12, equal_nan=True), (name, x, y)
            for name in scalars:
                x, y = getattr(a, name), getattr(b, name)
                assert (math.isnan(x) and math.isnan(y)) or x == pytest.approx(y, rel=1e-12, abs=1e-12), name
            assert (a.vehicle_ok, a.load_ok) == (b.vehicle_ok, b.load_ok)
            seen_lost += not a.load_ok
            seen_ok += a.valid
    assert seen_lost > 0 and seen_ok > 0


def test_compiled_filter_update_equals_the_python_source():
    """PointFilter.update compiled (default) and as Python (jit=False): the same state,
    covariance and result codes through model accelerations, a gated outlier, a stale sample
    and a re-acquisition after a gap."""
    from app.core.state_estimator import GATED, REACQUIRED, STALE, PointFilter

    rng = np.random.default_rng(3)
    fs = [PointFilter(0.0005, 20.0, jit=True), PointFilter(0.0005, 20.0, jit=False)]
    codes = set()
    t = 0.0
    for k in range(400):
        t += 0.005 if k != 300 else 0.5  # one gap beyond lost_after_s
        z = (math.cos(t), math.sin(t), 1.0 + 0.1 * t) + rng.normal(0.0, 0.0005, 3)
        if k == 200:
            z = z + 1.0  # an outlier
        u = (0.2, -0.1, 0.3) if k % 2 else None
        q = 0.02 if u is not None else None
        tt = t if k != 250 else t - 0.01  # one sample older than the last update
        res = [f.update(tt, z, u, q, gate_chi2=30.0, gate_min_m=0.05, lost_after_s=0.1) for f in fs]
        assert res[0] == res[1]
        codes.add(res[0])
        assert np.allclose(fs[0].x, fs[1].x, rtol=0, atol=1e-12)
        assert np.allclose(fs[0].P, fs[1].P, rtol=1e-12, atol=0)
    assert {GATED, REACQUIRED, STALE} <= codes


def _lift_frames(t_end_s: float, hidden_from_s: float):
    """200 Hz frames: the load resting on the floor below a vehicle that climbs from 0.40 m to
    0.60 m above it at 0.15 m/s; the load lifted by the cable once it is taut (|P - p| = D) and
    missing from the frames from ``hidden_from_s`` (occluded by the vehicle above it)."""
    out = []
    for k in range(int(t_end_s * 200) + 1):
        t = k / 200.0
        zv = 0.40 + 0.15 * t
        zl = max(zv - D, 0.0)
        bodies = [BodySample("vehicle", (0.0, 0.0, zv), (1.0, 0.0, 0.0, 0.0), tracked=True)]
        bodies.append(BodySample("load") if t >= hidden_from_s else BodySample("load", (0.0, 0.0, zl), tracked=True))
        out.append((t, MocapFrame(k, int(t * 1e6), 0, tuple(bodies))))
    return out


def test_load_predicted_on_the_floor_is_lifted_by_the_taut_cable():
    """A load that rested on the floor (model acceleration 0) while occluded stays within the
    cable length of the climbing vehicle: the prediction lifts it as the taut cable does (on
    the floor it would be 0.6 m from a vehicle on a 0.5 m cable)."""
    est = StateEstimator(EstimatorConfig(cable_length_m=D))
    assert est.cable_hold_m == D
    for t, f in _lift_frames(1.3, hidden_from_s=0.5):
        est.add_frame(f, t + 0.005)
        est.set_model_acceleration((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))  # the model: the load rests
        e = est.estimate(t + 0.005)
        assert e.load_ok or t < 0.1, t  # (converged after init_frames)
    zv = 0.40 + 0.15 * 1.3
    assert est.predicted_s("load", 1.305) > 0.5
    assert e.cable_dist_m <= D + 0.01
    # predicted to ``now`` less the latency margin: lifted about zv - D, never left on the floor
    assert 0.05 < e.load_pos_m[2] <= zv - D + 0.005
    assert e.load_vel_m_s[2] == pytest.approx(0.15, abs=0.03)
    # the hold follows the radius the flight code sets (the measured cable length)
    est2 = StateEstimator(EstimatorConfig(cable_length_m=D))
    est2.cable_hold_m = 0.55
    for t, f in _lift_frames(1.3, hidden_from_s=0.5):
        est2.add_frame(f, t + 0.005)
        est2.set_model_acceleration((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        e2 = est2.estimate(t + 0.005)
    assert e2.cable_dist_m == pytest.approx(0.55, abs=0.005)
    assert e2.load_pos_m[2] < e.load_pos_m[2] - 0.04
