"""Backstepping law, input map and Lyapunov identities, checked through the physical model.

dV/dt is taken by central finite differences of V along the seed's model (1)-(3) driven by the
controller's own (U, r): this checks the transformation, law (18), the ECC law, the input map
(M, not m) and the model in one identity, dV/dt = -W (+ grad V . Phi (b - b_hat)).
"""

import math

import numpy as np
import pytest

from app.core.backstepping import backstepping_kernel
from app.core.controller import ControllerFault, SlungLoadController, get_kernel
from app.core.feasibility import equilibrium
from app.core.params import BacksteppingGains, SystemParams
from app.core.reference import CircleReference, WaypointReference
from sim.paper_model import paper_rhs

SYS = SystemParams()
CTRL = SlungLoadController(jit=False)
# a non-trivial time/length scaling of law (18): every identity must hold there too
SCALED_GAINS = BacksteppingGains(di_length_m=0.5, di_time_s=0.4)
CTRLS = {"paper": CTRL, "scaled": SlungLoadController(gains=SCALED_GAINS, jit=False)}
GAINS = {"paper": BacksteppingGains(), "scaled": SCALED_GAINS}
CIRCLE = CircleReference((0.0, 0.0, 0.0), 1.0, 10.0)


def _random_state(rng, ref_sample, max_tilt_deg=50.0):
    p = ref_sample.pos_m + rng.normal(scale=0.5, size=3)
    v = ref_sample.vel_m_s + rng.normal(scale=0.5, size=3)
    tilt, az = rng.uniform(0.0, math.radians(max_tilt_deg)), rng.uniform(-math.pi, math.pi)
    n = np.array([math.sin(tilt) * math.cos(az), math.sin(tilt) * math.sin(az), math.cos(tilt)])
    w = rng.normal(scale=0.8, size=3)
    w -= n * (w @ n)
    d = SYS.cable_length_m
    return p, v, p + d * n, v + d * np.cross(w, n)


def _z(p, v, P, V):
    return tuple(np.concatenate([p, v, P, V]).tolist())


def _V(z, t, ref, b_hat, ctrl=CTRL):
    z = np.asarray(z)
    return ctrl.step(z[0:3], z[3:6], z[6:9], z[9:12], ref.sample(t), b_hat).lyapunov_v


def _dVdt_along_model(z, t, ref, b, b_hat, h=1e-6, ctrl=CTRL):
    s = ref.sample(t)
    o = ctrl.step(np.array(z[0:3]), np.array(z[3:6]), np.array(z[6:9]), np.array(z[9:12]), s, b_hat)
    dz, _ = paper_rhs(z, o.thrust_n, tuple(o.thrust_dir_world), b, SYS.vehicle_mass_kg,
                      SYS.load_mass_kg, SYS.cable_length_m, SYS.gravity_m_s2)
    zp = tuple(a + h * q for a, q in zip(z, dz, strict=True))
    zm = tuple(a - h * q for a, q in zip(z, dz, strict=True))
    return (_V(zp, t + h, ref, b_hat, ctrl) - _V(zm, t - h, ref, b_hat, ctrl)) / (2 * h), o


@pytest.mark.parametrize("ref", [CIRCLE, WaypointReference([[0, 0, 0], [1.5, -1.0, 0.8]], 1.0, 1.5)],
                         ids=["circle", "waypoint"])
@pytest.mark.parametrize("scaling", ["paper", "scaled"])
def test_dV_dt_equals_minus_W_along_closed_loop(ref, scaling):
    rng = np.random.default_rng(3)
    checked = 0
    for _ in range(60):
        t = rng.uniform(0.0, 4.0)
        z = _z(*_random_state(rng, ref.sample(t)))
        dV, o = _dVdt_along_model(z, t, ref, b=0.0, b_hat=0.0, ctrl=CTRLS[scaling])
        assert o.lyapunov_w >= 0.0
        assert dV == pytest.approx(-o.lyapunov_w, rel=1e-5, abs=1e-6 * (1 + o.lyapunov_w))
        checked += 1
    assert checked == 60


@pytest.mark.parametrize("scaling", ["paper", "scaled"])
def test_dV_dt_with_disturbance_has_the_phi_term(scaling):
    rng = np.random.default_rng(4)
    significant = 0
    for _ in range(60):
        t = rng.uniform(0.0, 10.0)
        z = _z(*_random_state(rng, CIRCLE.sample(t)))
        b, b_hat = rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5)
        dV, o = _dVdt_along_model(z, t, CIRCLE, b=b, b_hat=b_hat, ctrl=CTRLS[scaling])
        tol = 1e-5 * abs(o.lyapunov_w) + 1e-6 * (1 + o.lyapunov_w)
        expected = -o.lyapunov_w + o.phi_dv * (b - b_hat)
        assert abs(dV - expected) <= tol
        # the Phi term must matter: a wrong sign or a missing term would fail these samples
        significant += abs(o.phi_dv * (b - b_hat)) > 100 * tol
    assert significant >= 30


@pytest.mark.parametrize("scaling", ["paper", "scaled"])
def test_dV_dve_against_finite_differences(scaling):
    rng = np.random.default_rng(5)
    g = GAINS[scaling]
    for _ in range(80):
        e, ve = rng.normal(scale=0.8, size=3), rng.normal(scale=1.0, size=3)
        n = rng.normal(size=3)
        n[2] = abs(n[2]) + 1.0
        n /= np.linalg.norm(n)
        w = rng.normal(size=3)
        w -= n * (w @ n)
        a, j, s = rng.normal(scale=0.5, size=3), rng.normal(scale=0.5, size=3), rng.normal(scale=0.5, size=3)

        def k(vv, e=e, n=n, w=w, a=a, j=j, s=s):
            return backstepping_kernel(*e, *vv, *n, *w, *a, *j, *s, 9.81, g.v_th, g.k_th, g.v_om, g.k_om, g.k_di,
                                       g.di_length_m, g.di_time_s)

        o = k(ve)
        h = 1e-6
        for i in range(3):
            dp, dm = ve.copy(), ve.copy()
            dp[i] += h
            dm[i] -= h
            fd = (k(dp)[4] - k(dm)[4]) / (2 * h)
            assert fd == pytest.approx(o[13 + i], rel=1e-5, abs=1e-5)


@pytest.mark.parametrize("t", [0.4, 1.3, 2.9])
def test_equilibrium_x_star_u_star(t):
    """At x* (e = v_e = 0, n = n*, w = w*) the law returns T = |g|, tau = -n* x w*', V = W = 0."""
    for ref in (CIRCLE, WaypointReference([[0, 0, 0], [2.0, 1.0, 0.5]], 1.2, 1.0)):
        s = ref.sample(t)
        eq = equilibrium(s, SYS)
        d = SYS.cable_length_m
        P = s.pos_m + d * eq.n_star
        V = s.vel_m_s + d * np.cross(eq.w_star_rad_s, eq.n_star)
        o = CTRL.step(s.pos_m, s.vel_m_s, P, V, s, 0.0)
        assert o.tension_input == pytest.approx(eq.tension_input, rel=1e-12)
        np.testing.assert_allclose(o.tau, eq.tau_star, atol=1e-10)
        np.testing.assert_allclose(o.ux_n, eq.ux_n, atol=1e-9)
        assert abs(o.lyapunov_v) < 1e-12 and abs(o.lyapunov_w) < 1e-20
        np.testing.assert_allclose(o.w_d, eq.w_star_rad_s, atol=1e-12)
        # and w*' of the closed form is the time derivative of w*(t)
        h = 1e-5
        wdot_fd = (equilibrium(ref.sample(t + h), SYS).w_star_rad_s - equilibrium(ref.sample(t - h), SYS).w_star_rad_s) / (2 * h)
        np.testing.assert_allclose(eq.w_star_dot_rad_s2, wdot_fd, atol=1e-7)


def test_input_map_uses_vehicle_mass_and_tension():
    rng = np.random.default_rng(6)
    M, m, d = SYS.vehicle_mass_kg, SYS.load_mass_kg, SYS.cable_length_m
    for _ in range(20):
        t = rng.uniform(0, 10)
        p, v, P, V = _random_state(rng, CIRCLE.sample(t))
        o = CTRL.step(p, v, P, V, CIRCLE.sample(t), 0.1)
        w = o.w_rad_s
        assert o.n @ o.ux_n == pytest.approx((M + m) * o.tension_input - M * d * (w @ w), rel=1e-12)
        np.testing.assert_allclose(o.ux_n - o.n * (o.n @ o.ux_n), M * d * o.tau, atol=1e-12)
        assert o.thrust_n == pytest.approx(np.linalg.norm(o.ux_n) - 0.1, rel=1e-14)
        # tension of the model (3) with thrust U + b_hat along r equals m T
        _, Tb = paper_rhs(_z(p, v, P, V), o.thrust_n, tuple(o.thrust_dir_world), 0.1, M, m, d, 9.81)
        assert Tb == pytest.approx(m * o.tension_input, rel=1e-10)


@pytest.mark.parametrize("scaling", ["paper", "scaled"])
def test_jit_matches_pure_python_at_random_states(scaling):
    rng = np.random.default_rng(7)
    py, jt = get_kernel("control", jit=False), get_kernel("control", jit=True)
    pf, jf = get_kernel("flight", jit=False), get_kernel("flight", jit=True)
    consts = CTRLS[scaling]._consts
    for i in range(150):
        t = rng.uniform(0, 10)
        s = CIRCLE.sample(t)
        st = _z(*_random_state(rng, s, max_tilt_deg=80.0))
        rf = tuple(np.concatenate([s.pos_m, s.vel_m_s, s.acc_m_s2, s.jerk_m_s3, s.snap_m_s4]).tolist())
        bh = rng.uniform(-0.6, 0.6)
        a, b = np.array(py(*st, *rf, bh, *consts)), np.array(jt(*st, *rf, bh, *consts))
        np.testing.assert_allclose(b, a, rtol=1e-10, atol=1e-12)
        q = rng.normal(size=4)
        extra = (*q, rng.uniform(-3, 3), 0.1, 0.005, float(i % 2), 0.0, 0.1, 0.99, 0.2, -0.1, 0.0,
                 0.02, 6.0, 2.8, 3.8, 2.0, 30.0, 0.6, 32.0, 0.3)
        a, b = np.array(pf(*st, *rf, bh, *consts, *extra)), np.array(jf(*st, *rf, bh, *consts, *extra))
        np.testing.assert_allclose(b, a, rtol=1e-10, atol=1e-12)


def test_faults_name_the_reason():
    s = CIRCLE.sample(0.0)
    with pytest.raises(ControllerFault, match="degenerate|division"):
        CTRL.step([0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], s, 0.0)
    jit_ctrl = SlungLoadController()
    with pytest.raises(ControllerFault, match="degenerate"):
        jit_ctrl.step([0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], s, 0.0)
    with pytest.raises(ControllerFault, match="non-finite"):
        jit_ctrl.step([0, 0, math.nan], [0, 0, 0], [0, 0, 0.5], [0, 0, 0], s, 0.0)


def test_tension_input_is_positive_while_V_is_under_v_th():
    """T = |Td| (1 - xi) and v_th xi <= V: V < v_th implies T > 0 (the cable-taut argument)."""
    rng = np.random.default_rng(8)
    seen_small_V = 0
    for _ in range(400):
        t = rng.uniform(0, 10)
        p, v, P, V = _random_state(rng, CIRCLE.sample(t), max_tilt_deg=120.0)
        o = CTRL.step(p, v, P, V, CIRCLE.sample(t), 0.0)
        assert o.tension_input == pytest.approx(o.td_norm * (1.0 - o.xi), rel=1e-9, abs=1e-12)
        assert 50.0 * o.xi <= o.lyapunov_v + 1e-12
        if o.lyapunov_v < 50.0:
            seen_small_V += 1
            assert o.tension_input > 0.0
    assert 50 < seen_small_V < 400  # both regimes were sampled


def test_unit_scaling_is_the_paper_law_bit_for_bit():
    """L = 1 m, tau = 1 s must give exactly the paper's law (the paper reproduction relies on it)."""
    rng = np.random.default_rng(9)
    explicit = SlungLoadController(gains=BacksteppingGains(di_length_m=1.0, di_time_s=1.0), jit=False)
    for _ in range(30):
        t = rng.uniform(0, 10)
        p, v, P, V = _random_state(rng, CIRCLE.sample(t))
        a = CTRL.step(p, v, P, V, CIRCLE.sample(t), 0.1).raw
        b = explicit.step(p, v, P, V, CIRCLE.sample(t), 0.1).raw
        assert a == b


def test_scaled_law_is_stiffer_and_still_has_the_equilibrium():
    """At a scaling the small-error response is (L/tau^2) times larger per metre of position error
    (u_p = ubar_p / tau^2), and x* stays an equilibrium (V = W = 0, T = |g|)."""
    s = CIRCLE.sample(1.0)
    eq = equilibrium(s, SYS)
    d = SYS.cable_length_m
    P = s.pos_m + d * eq.n_star
    V = s.vel_m_s + d * np.cross(eq.w_star_rad_s, eq.n_star)
    o = CTRLS["scaled"].step(s.pos_m, s.vel_m_s, P, V, s, 0.0)
    assert o.tension_input == pytest.approx(eq.tension_input, rel=1e-12)
    assert abs(o.lyapunov_v) < 1e-12 and abs(o.lyapunov_w) < 1e-20
    from app.core.double_integrator import di_axis

    u_paper = di_axis(0.01, 0.0, 1.0)[0]
    u_scaled = di_axis(0.01, 0.0, 1.0, 0.5, 0.4)[0]
    # small error: u ~ -(0.425/tau^2) p in both; ratio 1/tau^2 = 6.25 to within the nonlinearity
    assert u_scaled / u_paper == pytest.approx(1.0 / 0.4 ** 2, rel=2e-3)
