"""Disturbance estimator: the Cai projection's bound and monotonicity, and b_hat converging in
a closed loop run by the stateful flight controller (zero-order hold at 200 Hz)."""


import numpy as np
import pytest

from app.core.controller import FlightController
from app.core.estimator import cai_projection, estimator_rate
from app.core.params import EstimatorParams, SystemParams, VehicleLimits
from app.core.reference import CircleReference
from sim.paper_model import paper_rhs

EP = EstimatorParams()


def _proj(mu, bh):
    return cai_projection(mu, bh, EP.b_max_n, EP.eps_n, EP.delta, EP.n)


def test_projection_is_identity_inside_the_prior_bound():
    for bh in np.linspace(-EP.b_max_n, EP.b_max_n, 21):
        for mu in (-3.0, -0.1, 0.0, 0.4, 10.0):
            assert _proj(mu, bh) == mu


def test_projection_points_inward_on_the_outer_bound():
    lim = EP.bound_n
    for mu in np.linspace(-50, 50, 101):
        assert _proj(mu, lim) <= 0.0
        assert _proj(mu, -lim) >= 0.0


def test_projection_never_increases_the_estimation_error():
    """(b - b_hat)(Proj(mu) - mu) >= 0 for |b| <= b_max: V + (b-b_hat)^2/(2 k_b) cannot grow."""
    rng = np.random.default_rng(0)
    for _ in range(5000):
        b = rng.uniform(-EP.b_max_n, EP.b_max_n)
        bh = rng.uniform(-EP.bound_n, EP.bound_n)
        mu = rng.normal(scale=5.0)
        assert (b - bh) * (_proj(mu, bh) - mu) >= -1e-15


@pytest.mark.parametrize("mu", [40.0, -40.0, 3.0])
def test_integrated_estimate_stays_within_bmax_plus_eps(mu):
    bh, dt, peak = 0.0, 1e-4, 0.0
    rng = np.random.default_rng(1)
    for _ in range(40000):
        m = mu + rng.normal(scale=abs(mu))
        bh += dt * estimator_rate(m / EP.k_b, bh, EP.k_b, EP.b_max_n, EP.eps_n, EP.delta, EP.n)
        peak = max(peak, abs(bh))
    assert peak <= EP.bound_n + 1e-6
    assert peak > EP.b_max_n  # the drive was strong enough to reach the projection zone


def test_flight_controller_estimates_the_thrust_disturbance():
    """FlightController (Euler-integrated b_hat, thrust/tilt limits, attitude layer) driving the
    taut-cable model with a zero-order hold at 200 Hz: b_hat -> b and the load tracks."""
    sys_ = SystemParams()
    M, m, d, g = sys_.vehicle_mass_kg, sys_.load_mass_kg, sys_.cable_length_m, sys_.gravity_m_s2
    ref = CircleReference((0.0, 0.0, 0.0), 1.0, 10.0)
    fc = FlightController(sys_, limits=VehicleLimits(thrust_min_n=1.0, thrust_max_n=40.0, tilt_max_rad=1.2))
    b = 0.2
    z = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, d, 0.0, 0.0, 0.0)
    dt, sub = 0.005, 2
    q = (1.0, 0.0, 0.0, 0.0)
    t = 0.0
    for _k in range(int(40.0 / dt)):
        za = np.array(z)
        out = fc.step(dt, za[0:3], za[3:6], za[6:9], za[9:12], q, ref.sample(t), 0.0)
        U, r = out.thrust_sent_n, tuple(out.thrust_dir_sent_world)
        h = dt / sub
        for _ in range(sub):  # RK4 of the model with the held input
            k1, _ = paper_rhs(z, U, r, b, M, m, d, g)
            k2, _ = paper_rhs(tuple(a + 0.5 * h * c for a, c in zip(z, k1, strict=True)), U, r, b, M, m, d, g)
            k3, _ = paper_rhs(tuple(a + 0.5 * h * c for a, c in zip(z, k2, strict=True)), U, r, b, M, m, d, g)
            k4, _ = paper_rhs(tuple(a + h * c for a, c in zip(z, k3, strict=True)), U, r, b, M, m, d, g)
            z = tuple(a + h / 6 * (c1 + 2 * c2 + 2 * c3 + c4) for a, c1, c2, c3, c4 in zip(z, k1, k2, k3, k4, strict=True))
        t += dt
        assert abs(fc.b_hat_n) <= EstimatorParams().bound_n + 1e-12
    err = np.linalg.norm(np.array(z[0:3]) - ref.sample(t).pos_m)
    assert fc.b_hat_n == pytest.approx(b, abs=1e-3)
    # the zero-order hold lags the input by dt/2 on average: about 4.9 mm at 200 Hz on this
    # circle (2.4 mm at 400 Hz); a wrong estimator leaves centimetres (b = 0.2 N uncompensated)
    assert err < 7.5e-3
    assert 0.0 <= out.thrust_norm <= 1.0
