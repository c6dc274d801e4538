"""Law (18): Omega, sigma/rho, the analytic partials against finite differences, V and W."""


import numpy as np
import pytest
from helpers import central_difference, numeric_jacobian

from app.core.double_integrator import di_axis, di_axis_unit, di_law, omega, sat_jet, u_bound_m_s2

# (L [m], tau [s]): the paper's unit scales and a non-trivial time/length scaling
SCALINGS = [(1.0, 1.0), (0.5, 0.4)]


def test_omega_table_and_oddness():
    # closed forms of the paper's eq. (18) at hand-computed points
    assert omega(0.5) == (0.5, 1.0, 0.0, 0.0)
    o = omega(1.5)
    assert o[0] == pytest.approx(1.5 + 0.5 ** 4 / 24, abs=1e-15)
    assert o[1] == pytest.approx(1 + 0.5 ** 3 / 6, abs=1e-15)
    o3 = omega(3.0)
    assert o3[0] == pytest.approx((4 * 27 - 18 * 9 + 52 * 3 - 15) / 24, abs=1e-14)
    for s in (0.3, 1.2, 1.9, 2.5, 7.0):
        a, b = omega(s), omega(-s)
        assert b[0] == -a[0] and b[2] == -a[2]      # odd
        assert b[1] == a[1] and b[3] == a[3]        # even


@pytest.mark.parametrize("s0", [1.0, 2.0, -1.0, -2.0])
def test_omega_is_c3_at_the_joints(s0):
    lo, hi = omega(s0 - 1e-9), omega(s0 + 1e-9)
    for k in range(4):
        assert abs(lo[k] - hi[k]) < 1e-7, (s0, k)


def test_omega_and_sat_derivatives_against_finite_differences():
    rng = np.random.default_rng(0)
    for s in np.concatenate([rng.uniform(-4, 4, 200), [0.0, 0.7, 1.5, 3.3]]):
        if min(abs(abs(s) - 1), abs(abs(s) - 2)) < 1e-4:
            continue
        for k in range(3):
            assert central_difference(lambda x, k=k: omega(x)[k], s, 1e-6) == pytest.approx(omega(s)[k + 1], abs=1e-6)
            for c in (0.25, 0.7):
                assert central_difference(lambda x, c=c, k=k: sat_jet(c, x)[k], s, 1e-6) == pytest.approx(sat_jet(c, s)[k + 1], abs=1e-6)


def _random_pv(n, seed=1):
    rng = np.random.default_rng(seed)
    pts = np.column_stack([rng.normal(scale=2.0, size=n), rng.normal(scale=1.5, size=n)])
    extra = [(0.0, 0.0), (0.3, -0.2), (-3.0, 1.5), (5.0, -2.7), (0.1, 1.3), (-0.4, -2.2)]
    return np.vstack([pts, extra])


@pytest.mark.parametrize("L,tau", SCALINGS)
def test_partials_against_finite_differences(L, tau):
    h = 1e-6
    for p, v in _random_pv(300):
        p, v = p * L, v * L / tau   # same points of the scaled plane
        if min(abs(abs(v * tau / L) - 1), abs(abs(v * tau / L) - 2)) < 1e-3:
            continue
        o = di_axis(p, v, 1.0, L, tau)
        # rows: u and its analytic first partials u_p, u_v, then the V terms 6 and 9; columns d/dp, d/dv
        jac = numeric_jacobian(lambda x: np.take(di_axis(x[0], x[1], 1.0, L, tau), [0, 1, 2, 6, 9]), (p, v), h)
        analytic = np.array([[o[1], o[2]],       # first partials of u
                             [o[3], o[4]],       # second partials from the analytic first ones
                             [o[4], o[5]],
                             [o[8], o[9]],       # gradient and Hessian terms of V
                             [o[10], o[11]]])
        np.testing.assert_allclose(jac[:3], analytic[:3], rtol=0, atol=2e-7, err_msg=f"p={p}, v={v}")
        np.testing.assert_allclose(jac[3:], analytic[3:], rtol=0, atol=1e-6, err_msg=f"p={p}, v={v}")


@pytest.mark.parametrize("L,tau", SCALINGS)
def test_lyapunov_decrease_and_bounds(L, tau):
    bound = u_bound_m_s2(L, tau)
    assert bound == pytest.approx(1.380 * L / tau ** 2, rel=1e-15)
    for p, v in _random_pv(2000, seed=2):
        p, v = p * L * 1.3, v * 0.7   # not aligned with the unit-scale points
        u, *_rest = di_axis(p, v, 1.0, L, tau)
        o = di_axis(p, v, 1.0, L, tau)
        V, W, Vp, Vv = o[6], o[7], o[8], o[9]
        # dV/dt along p' = v, v' = u is exactly -W
        assert Vp * v + Vv * u == pytest.approx(-W, rel=1e-10, abs=1e-12)
        assert W >= 0.0 and V >= 0.0
        assert abs(u) <= bound * (1 + 1e-12)     # sup |u| = 1.380 L/tau^2 (the paper's eq. (18), scaled)
    # V and W vanish only at the origin; u(0,0) = 0
    assert di_axis(0.0, 0.0, 1.0)[0] == 0.0 and di_axis(0.0, 0.0, 1.0)[6] == 0.0


def test_psi_branch_is_continuous_across_unit_speed():
    for p in (-1.0, 0.0, 0.8):
        a, b = di_axis(p, 1.0 - 1e-9, 1.0), di_axis(p, 1.0 + 1e-9, 1.0)
        for k in range(6):
            assert abs(a[k] - b[k]) < 1e-6


def test_vector_form_sums_axes():
    e, ve = np.array([0.3, -1.2, 2.0]), np.array([0.5, 1.7, -0.1])
    r = di_law(e, ve)
    for i in range(3):
        o = di_axis(e[i], ve[i], 1.0)
        assert r.u[i] == o[0] and r.V_vv[i] == o[11]
    assert r.V == pytest.approx(sum(di_axis(e[i], ve[i], 1.0)[6] for i in range(3)), rel=1e-14)


def test_scaling_relations_and_unit_scale_identity():
    """u = (L/tau^2) ubar(p/L, v tau/L), V = (L/tau)^2 Vbar, W = (L^2/tau^3) Wbar; L = tau = 1
    reproduces the unit-scale law bit for bit."""
    L, tau = 0.5, 0.4
    for p, v in _random_pv(100, seed=3):
        assert di_axis(p, v, 1.0) == di_axis_unit(p, v, 1.0)
        assert di_axis(p, v, 1.0, 1.0, 1.0) == di_axis_unit(p, v, 1.0)
        o, ob = di_axis(p, v, 1.0, L, tau), di_axis_unit(p / L, v * tau / L, 1.0)
        assert o[0] == pytest.approx(L / tau ** 2 * ob[0], rel=1e-13, abs=1e-15)
        assert o[6] == pytest.approx((L / tau) ** 2 * ob[6], rel=1e-13, abs=1e-15)
        assert o[7] == pytest.approx(L ** 2 / tau ** 3 * ob[7], rel=1e-13, abs=1e-15)


def test_scaled_bound_is_approached():
    """The bound 1.380 L/tau^2 (the sum of the three terms' bounds) holds at a scaling and is not
    loose by more than ~25 %: on this grid the law reaches 3.34 of 4.31 m/s^2 (the terms do not
    peak together), so the limits checks that use it are conservative but not absurd."""
    L, tau = 0.5, 0.4
    best = max(abs(di_axis(p, v, 1.0, L, tau)[0]) for p in np.linspace(-20, 20, 81) for v in np.linspace(-20, 20, 161))
    assert 0.75 * u_bound_m_s2(L, tau) < best <= u_bound_m_s2(L, tau)
