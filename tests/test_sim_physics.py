"""Physics of the hybrid simulator checked against closed forms, with explicit tolerances."""

from __future__ import annotations

from itertools import pairwise
import dataclasses as dc
import math

import numpy as np
import pytest
from helpers import random_unit_quaternions

from sim.physics.batch import BatchSimulator
from sim.physics.dynamics import derivatives
from sim.physics.packing import pack_params
from sim.physics.params import SimParams
from sim.physics.simulator import InitialCondition, Simulator
from sim.physics.state import N_Y

G = 9.81


def _no_drag(p: SimParams, **load_kw) -> SimParams:
    return dc.replace(p, vehicle=dc.replace(p.vehicle, linear_drag_n_s_m=0.0),
                      load=dc.replace(p.load, linear_drag_n_s_m=0.0, **load_kw))


@pytest.fixture(scope="module")
def P0():
    return _no_drag(SimParams.default())


def _momentum(s, p):
    return p.vehicle.mass_kg * s.vehicle_vel_m_s + p.load.mass_kg * s.load_vel_m_s


def _free_pair(p, P, V, pl, vl, rate=(0.0, 0.0, 0.0), taut=None):
    return InitialCondition(vehicle_pos_m=tuple(P), load_pos_m=tuple(pl), vehicle_vel_m_s=tuple(V),
                            load_vel_m_s=tuple(vl), vehicle_rate_flu_rad_s=rate, cable_taut=taut,
                            vehicle_on_ground=False, load_on_ground=False)


def test_closed_form_tension_keeps_the_constraint_acceleration_zero(P0):
    """d^2/dt^2 |P - p|^2 = 2 (r . r'' + |r'|^2) = 0 for the tension of the RHS, at random taut
    states, for a free vehicle, a vehicle on the ground and a load on the floor."""
    rng = np.random.default_rng(3)
    prm = pack_params(P0)
    d = P0.load.cable_length_m
    dy = np.zeros(N_Y)
    aux = np.zeros(6)
    f0 = rng.uniform(2.0, 6.0, size=4)
    checked = 0
    for trial in range(60):
        y = np.zeros(N_Y)
        y[6:10] = random_unit_quaternions(rng, 1)[0]
        y[10:13] = rng.normal(size=3)
        case = trial % 3
        n = rng.normal(size=3)
        n[2] = abs(n[2]) + 0.3
        n /= np.linalg.norm(n)
        y[0:3] = (0.0, 0.0, 3.0)
        y[3:6] = rng.normal(size=3)
        if case == 1:  # vehicle on the ground: at rest
            y[3:6] = 0.0
        y[13:16] = y[0:3] - d * n
        rv = rng.normal(size=3)
        rv -= (rv @ n) * n  # on the constraint: no radial relative velocity
        y[16:19] = y[3:6] - rv
        if case == 2:  # load on the floor: z = 0, v_z = 0 (and the vehicle's v_z makes rv tangent)
            y[15] = 0.0
            y[0:3] = y[13:16] + d * n
            vl = rng.normal(size=3)
            vl[2] = 0.0
            y[16:19] = vl
            V = vl + rv
            y[3:6] = V
        mode = derivatives(y, 0.0, 0.0, f0, f0, True, case == 1, case == 2, prm, dy, aux)
        if not mode & 1:
            continue  # this random state pulls the cable slack: no constraint to check
        r = y[0:3] - y[13:16]
        rdot = y[3:6] - y[16:19]
        rdd = dy[3:6] - dy[16:19]
        assert abs(r @ rdd + rdot @ rdot) < 1e-9 * (1.0 + rdot @ rdot), (case, r @ rdd + rdot @ rdot)
        assert aux[0] >= -1e-6
        checked += 1
    assert checked >= 30


def test_hover_with_hanging_load_is_an_exact_equilibrium():
    p = SimParams.default()  # with drag: at rest in still air it does nothing
    sim = Simulator(p, InitialCondition.hovering(p, pos_m=(1.0, -2.0, 1.5), yaw_rad=0.7))
    s0 = sim.state
    sim.run_for(10.0)
    s = sim.state
    assert abs(s.t_s - 10.0) < 1e-9
    np.testing.assert_allclose(s.vehicle_pos_m, s0.vehicle_pos_m, atol=1e-9)
    np.testing.assert_allclose(s.load_pos_m, s0.load_pos_m, atol=1e-9)
    np.testing.assert_allclose(s.vehicle_vel_m_s, 0.0, atol=1e-10)
    np.testing.assert_allclose(s.vehicle_rate_flu_rad_s, 0.0, atol=1e-10)
    assert s.cable_taut and sim.events == []
    assert s.cable_tension_n == pytest.approx(p.load.mass_kg * p.g_m_s2, rel=1e-9)
    # with a thrust bias, the hover helper still gives the equilibrium
    pb = dc.replace(p, disturbance=dc.replace(p.disturbance, thrust_bias_n=0.2))
    sim = Simulator(pb, InitialCondition.hovering(pb))
    sim.run_for(5.0)
    np.testing.assert_allclose(sim.state.vehicle_vel_m_s, 0.0, atol=1e-9)


def test_spinning_pair_in_free_fall_keeps_energy_and_the_cable_taut_by_rotation_alone(P0):
    p = P0
    M, m, d = p.vehicle.mass_kg, p.load.mass_kg, p.load.cable_length_m
    w = 4.0  # rad/s about the centre of mass
    n = np.array([1.0, 0.0, 0.0])
    t_hat = np.array([0.0, 0.6, 0.8])
    c = np.array([0.0, 0.0, 300.0])
    P = c + m / (M + m) * d * n
    pl = c - M / (M + m) * d * n
    vc = np.array([0.3, -0.2, 1.0])
    V = vc + m / (M + m) * w * d * t_hat
    vl = vc - M / (M + m) * w * d * t_hat
    sim = Simulator(p, _free_pair(p, P, V, pl, vl, rate=(0.4, -0.3, 1.1), taut=True))
    e0 = sim.mechanical_energy_j()
    p0 = _momentum(sim.state, p)
    mu = M * m / (M + m)
    tension0 = mu * (w * d) ** 2 / d
    assert sim.state.cable_tension_n == pytest.approx(tension0, rel=1e-9)
    for _ in range(50):
        sim.step(100)
        s = sim.state
        assert s.cable_taut
        assert abs(s.cable_length_m - d) < 1e-12
        assert s.cable_tension_n == pytest.approx(tension0, rel=1e-6)
        assert abs(sim.mechanical_energy_j() - e0) < 1e-8 * abs(e0)
        np.testing.assert_allclose(_momentum(s, p), p0 - (M + m) * G * s.t_s * np.array([0, 0, 1]), atol=1e-9)
    assert sim.events == []


def test_slack_phase_is_ballistic_and_conserves_energy(P0):
    p = P0
    P = np.array([0.0, 0.0, 100.0])
    V = np.array([0.5, -0.1, 0.3])
    pl = P - np.array([0.1, 0.05, 0.2])
    vl = V + np.array([0.02, -0.01, 0.01])  # separating slowly: stays inside d for 2 s
    sim = Simulator(p, _free_pair(p, P, V, pl, vl, taut=False))
    e0 = sim.mechanical_energy_j()
    sim.run_for(2.0)
    s = sim.state
    t = s.t_s
    g = np.array([0.0, 0.0, -G])
    np.testing.assert_allclose(s.vehicle_pos_m, P + V * t + 0.5 * g * t * t, atol=1e-9)
    np.testing.assert_allclose(s.load_pos_m, pl + vl * t + 0.5 * g * t * t, atol=1e-9)
    np.testing.assert_allclose(s.load_vel_m_s, vl + g * t, atol=1e-10)
    assert abs(sim.mechanical_energy_j() - e0) < 1e-9 * abs(e0)
    assert not s.cable_taut and sim.events == []


@pytest.mark.parametrize("e", [0.0, 0.4])
def test_impact_time_momentum_and_energy_loss(P0, e):
    """In free fall the relative motion is uniform, so the jerk happens exactly when
    |r0 + rv t| = d; momentum changes only by gravity; energy drops by mu u^2 (1 - e^2) / 2."""
    p = dc.replace(P0, load=dc.replace(P0.load, restitution=e))
    M, m, d = p.vehicle.mass_kg, p.load.mass_kg, p.load.cable_length_m
    mu = M * m / (M + m)
    P = np.array([0.0, 0.0, 200.0])
    V = np.array([1.0, 0.5, 0.0])
    pl = np.array([0.3, 0.0, 200.0])
    vl = np.array([-0.5, 0.0, 0.2])
    r0, rv = P - pl, V - vl
    # |r0 + rv t| = d
    a, b, c = rv @ rv, 2 * r0 @ rv, r0 @ r0 - d * d
    t_star = (-b + math.sqrt(b * b - 4 * a * c)) / (2 * a)
    n_star = (r0 + rv * t_star) / d
    u_star = n_star @ rv
    sim = Simulator(p, _free_pair(p, P, V, pl, vl, taut=False))
    e0 = sim.mechanical_energy_j()
    p0 = _momentum(sim.state, p)
    n_steps = int(math.ceil(t_star / p.dt_s)) + 3
    sim.step(n_steps)
    impacts = [ev for ev in sim.events if ev.kind == "impact"]
    assert len(impacts) == 1
    assert impacts[0].t_s == pytest.approx(t_star, abs=2e-9)
    assert impacts[0].impulse_n_s == pytest.approx((1 + e) * mu * u_star, rel=1e-6)
    s = sim.state
    np.testing.assert_allclose(_momentum(s, p), p0 - (M + m) * G * s.t_s * np.array([0, 0, 1]), atol=1e-9)
    loss = 0.5 * mu * u_star**2 * (1 - e * e)
    e1 = sim.mechanical_energy_j()
    assert e1 <= e0 + 1e-9
    assert e0 - e1 == pytest.approx(loss, rel=1e-5, abs=1e-9)
    kinds = [ev.kind for ev in sim.events]
    assert kinds == (["impact", "taut"] if e == 0.0 else ["impact"])
    assert s.cable_taut == (e == 0.0)


def test_load_dropped_into_the_cable_switches_at_the_right_time(P0):
    """A vehicle holding its own weight; the load released 0.3 m above full length falls
    freely, jerks the cable at t = sqrt(2 * 0.3 / g), then both move together."""
    p = P0
    M, m, d = p.vehicle.mass_kg, p.load.mass_kg, p.load.cable_length_m
    thr = p.hover_thrust_norm(with_load=False)
    f = p.collective_thrust_n(thr) / 4
    P = np.array([0.0, 0.0, 3.0])
    ic = InitialCondition(vehicle_pos_m=tuple(P), load_pos_m=tuple(P - [0, 0, d - 0.3]), rotor_thrust_n=(f,) * 4,
                          cable_taut=False, vehicle_on_ground=False, load_on_ground=False, armed=True, thrust_norm=thr)
    sim = Simulator(p, ic)
    sim.step(200)
    assert sim.events == []
    np.testing.assert_allclose(sim.state.vehicle_vel_m_s, 0.0, atol=1e-12)  # the vehicle holds still
    sim.step(100)
    t_star = math.sqrt(2 * 0.3 / G)
    kinds = [(ev.kind, ev.body) for ev in sim.events]
    assert kinds == [("impact", "cable"), ("taut", "cable")]
    assert sim.events[0].t_s == pytest.approx(t_star, abs=2e-9)
    # right after: common velocity m (-g t*) / (M + m), then the pair sinks at m g / (M + m)
    s = sim.state
    vz = -m * G * t_star / (M + m) - m * G / (M + m) * (s.t_s - t_star)
    assert s.vehicle_vel_m_s[2] == pytest.approx(vz, abs=1e-6)
    assert s.load_vel_m_s[2] == pytest.approx(vz, abs=1e-6)
    assert abs(s.cable_length_m - d) < 1e-12


def test_pendulum_period_of_a_small_swing_under_a_hovering_vehicle(P0):
    """Vehicle + load swing about their common centre of mass: omega^2 = g (M + m) / (M d)."""
    p = P0
    M, m, d = p.vehicle.mass_kg, p.load.mass_kg, p.load.cable_length_m
    T_theory = 2 * math.pi * math.sqrt(M * d / (G * (M + m)))
    sim = Simulator(p, InitialCondition.hovering(p, pos_m=(0, 0, 3.0), swing_rad=0.03))
    xs, ts = [], []
    for _ in range(int(6 * T_theory / p.dt_s)):
        sim.step()
        s = sim.state
        xs.append(s.vehicle_pos_m[0] - s.load_pos_m[0])
        ts.append(s.t_s)
    xs, ts = np.array(xs), np.array(ts)
    i = np.nonzero((xs[:-1] < 0) & (xs[1:] >= 0))[0]  # upward zero crossings
    tc = ts[i] - xs[i] * (ts[i + 1] - ts[i]) / (xs[i + 1] - xs[i])
    assert len(tc) >= 4
    T_meas = float(np.mean(np.diff(tc)))
    assert T_meas == pytest.approx(T_theory, rel=2e-4)
    assert sim.state.cable_taut and sim.events == []


def test_bouncing_load_does_not_freeze_and_settles_taut(P0):
    """Restitution 0.6: the load bounces on the cable again and again (Zeno sequence); the
    integrator keeps advancing time and the load ends up taut."""
    p = _no_drag(SimParams.default(), restitution=0.6)
    thr = p.hover_thrust_norm(with_load=False)
    f = p.collective_thrust_n(thr) / 4
    P = np.array([0.0, 0.0, 30.0])
    ic = InitialCondition(vehicle_pos_m=tuple(P), load_pos_m=tuple(P - [0, 0, 0.2]), rotor_thrust_n=(f,) * 4,
                          cable_taut=False, vehicle_on_ground=False, load_on_ground=False, armed=True, thrust_norm=thr)
    sim = Simulator(p, ic)
    for k in range(30):
        sim.step(100)
        assert sim.t_s == pytest.approx((k + 1) * 0.1, abs=1e-9)
        assert sim.state.cable_length_m <= p.load.cable_length_m + 1e-9
    impacts = [ev for ev in sim.events if ev.kind == "impact"]
    assert len(impacts) >= 5
    assert all(b.impulse_n_s < a.impulse_n_s for a, b in pairwise(impacts))  # decaying bounces
    assert [ev.kind for ev in sim.events][-1] == "taut"
    assert sim.state.cable_taut
    assert np.all(np.diff([ev.t_s for ev in sim.events]) >= 0)


def test_load_whirled_over_the_top_goes_slack_and_taut_again(P0):
    """A load thrown upwards on a vertical circle without the speed to loop: the tension
    reaches zero above the horizontal (slack: the tension guard), the load flies ballistic
    inside the cable length and jerks the cable again, with time always advancing."""
    p = P0
    thr = p.hover_thrust_norm()
    f = p.collective_thrust_n(thr) / 4
    P = np.array([0.0, 0.0, 30.0])
    d = p.load.cable_length_m
    ic = InitialCondition(vehicle_pos_m=tuple(P), load_pos_m=tuple(P - [d, 0, 0]), load_vel_m_s=(0, 0, 3.2),
                          rotor_thrust_n=(f,) * 4, cable_taut=True, vehicle_on_ground=False, load_on_ground=False,
                          armed=True, thrust_norm=thr)
    sim = Simulator(p, ic)
    tensions = []
    for _ in range(3000):
        sim.step()
        s = sim.state
        assert s.cable_length_m <= d + 1e-9
        if s.cable_taut:
            tensions.append(s.cable_tension_n)
    kinds = [ev.kind for ev in sim.events]
    assert kinds[:3] == ["slack", "impact", "taut"]
    assert min(tensions) >= -p.load.slack_tension_n - 1e-12
    assert sim.t_s == pytest.approx(3.0, abs=1e-9)


def test_landed_vehicle_and_resting_load_do_not_sink_or_jitter():
    p = SimParams.default()
    sim = Simulator(p, InitialCondition.landed(p, vehicle_xy_m=(1.0, 2.0), yaw_rad=0.3, load_offset_m=(0.0, 0.0)))
    s0 = sim.state
    sim.set_armed(True)  # armed at zero thrust: idle, still on the legs
    sim.set_rate_setpoint((0.1, -0.1, 0.2), 0.0)
    for _ in range(30):
        sim.step(100)
        s = sim.state
        assert s.vehicle_on_ground and s.load_on_ground and not s.cable_taut
        np.testing.assert_array_equal(s.vehicle_pos_m, s0.vehicle_pos_m)
        np.testing.assert_array_equal(s.load_pos_m, s0.load_pos_m)
        np.testing.assert_array_equal(s.vehicle_vel_m_s, 0.0)
        np.testing.assert_array_equal(s.vehicle_quat_wxyz, s0.vehicle_quat_wxyz)
        assert s.load_normal_force_n == pytest.approx(p.load.mass_kg * p.g_m_s2, rel=1e-12)
        np.testing.assert_array_equal(s.rate_integral_frd, 0.0)  # reset while landed, like PX4
    assert sim.events == []


def test_takeoff_lifts_the_load_off_the_floor_then_set_down_and_landing():
    p = SimParams.default()
    sim = Simulator(p, InitialCondition.landed(p, load_offset_m=(0.0, 0.0)))
    sim.set_armed(True)
    sim.set_rate_setpoint((0, 0, 0), p.hover_thrust_norm() + 0.06)
    sim.run_for(2.0)
    s = sim.state
    assert not s.vehicle_on_ground and not s.load_on_ground and s.cable_taut
    seq = [(ev.kind, ev.body) for ev in sim.events]
    assert seq[0] == ("liftoff", "vehicle")
    i = seq.index(("impact", "cable"))
    assert seq[i + 1:i + 3] in ([("liftoff", "load"), ("taut", "cable")], [("taut", "cable"), ("liftoff", "load")])
    # the cable jerk came when the vehicle had climbed to d above the load
    t_imp = sim.events[i].t_s
    assert 0.0 < t_imp < 2.0
    # descend at 0.3 m/s (a vertical-speed loop in the test) until both are on the floor
    sim.pop_events()
    for _ in range(20000):
        s = sim.state
        assert s.load_pos_m[2] >= 0.0 and s.vehicle_pos_m[2] >= p.vehicle.leg_height_m
        if s.vehicle_on_ground:
            break
        hover = p.hover_thrust_norm(with_load=not s.load_on_ground)
        sim.set_rate_setpoint((0, 0, 0), hover + 0.1 * (-0.3 - s.vehicle_vel_m_s[2]))
        sim.step(4)
    seq = [(ev.kind, ev.body) for ev in sim.events]
    assert ("touchdown", "load") in seq and ("touchdown", "vehicle") in seq
    i_td = seq.index(("touchdown", "load"))
    assert seq[i_td + 1] == ("slack", "cable")  # set down: the vehicle keeps sinking, the cable slackens
    assert seq.index(("touchdown", "load")) < seq.index(("touchdown", "vehicle"))
    assert ("crash", "vehicle") not in seq
    td = sim.events[seq.index(("touchdown", "vehicle"))]
    assert td.value == pytest.approx(0.3, abs=0.05)  # touchdown speed [m/s]
    assert sim.state.load_on_ground and not sim.state.cable_taut and sim.state.vehicle_on_ground
    sim.set_rate_setpoint((0, 0, 0), p.hover_thrust_norm(with_load=False) - 0.05)
    sim.run_for(0.5)
    assert sim.state.vehicle_on_ground  # thrust below the weight: it stays on its legs
    sim.set_armed(False)
    z = sim.state.vehicle_pos_m.copy()
    sim.run_for(1.0)
    np.testing.assert_array_equal(sim.state.vehicle_pos_m, z)
    np.testing.assert_allclose(sim.state.rotor_thrust_n, 0.0, atol=1e-9 * p.rotors.thrust_max_n + 1e-12)


def test_load_on_the_floor_slides_with_friction_and_stops():
    """A load pushed along the floor decelerates at mu g (regularised Coulomb friction) and stops."""
    p = SimParams.default()
    ld = dc.replace(p.load, linear_drag_n_s_m=0.0)
    p = dc.replace(p, load=ld)
    ic = InitialCondition(vehicle_pos_m=(0, 0, p.vehicle.leg_height_m), load_pos_m=(0.0, 0.0, 0.0),
                          load_vel_m_s=(0.4, 0.0, 0.0), cable_taut=False, vehicle_on_ground=True, load_on_ground=True)
    sim = Simulator(p, ic)
    mu = p.ground.load_friction_coeff
    sim.run_for(0.05)
    # (the regularisation v / sqrt(v^2 + v_reg^2) weakens friction by < 0.2 % at these speeds)
    assert sim.state.load_vel_m_s[0] == pytest.approx(0.4 - mu * G * 0.05, abs=1e-3)
    sim.run_for(0.5)
    s = sim.state
    assert abs(s.load_vel_m_s[0]) < 1e-3 and s.load_pos_m[2] == 0.0
    # stopping distance of Coulomb friction v^2 / (2 mu g), within the regularisation's slack
    assert s.load_pos_m[0] == pytest.approx(0.4**2 / (2 * mu * G), abs=2e-3)


def test_thrust_curve_and_rotor_lag():
    """Steady rotor thrust follows thrust_max (fac u^2 + (1 - fac) u); the lag is first order
    with the documented spin-up time constant."""
    p = SimParams.default()
    ic = InitialCondition.hovering(p, pos_m=(0, 0, 50.0))
    sim = Simulator(p, ic)
    f_hover = sim.state.rotor_thrust_n[0]
    u = 0.7
    sim.set_rate_setpoint((0, 0, 0), u)
    sim.step(1)
    f_cmd = p.rotors.thrust_max_n * (p.rotors.thrust_curve_fac * u * u + (1 - p.rotors.thrust_curve_fac) * u)
    alpha = 1 - math.exp(-p.dt_s / p.rotors.tau_up_s)
    np.testing.assert_allclose(sim.state.rotor_thrust_n, f_hover + alpha * (f_cmd - f_hover), rtol=1e-12)
    sim.step(9)
    np.testing.assert_allclose(sim.state.rotor_thrust_n, f_cmd + (f_hover - f_cmd) * (1 - alpha) ** 10, rtol=1e-12)
    assert p.collective_thrust_n(u) == pytest.approx(4 * f_cmd, rel=1e-12)


def test_load_dragged_off_the_floor_by_a_climbing_vehicle_settles_without_chatter():
    """The load beside the vehicle: the cable jerks taut at an angle, the load hops a few
    times, then slides on the floor with the cable taut and lifts off when the cable's
    vertical pull exceeds its weight (a force guard), not through endless micro-hops."""
    p = SimParams.default()
    sim = Simulator(p, InitialCondition.landed(p, load_offset_m=(0.4, 0.1)))
    sim.set_armed(True)
    slid_taut = 0
    for _ in range(3000):
        s = sim.state
        hover = p.hover_thrust_norm(with_load=not s.load_on_ground)
        sim.set_rate_setpoint((0, 0, 0), hover + 0.02 + 0.05 * (0.3 - s.vehicle_vel_m_s[2]))
        sim.step()
        s = sim.state
        assert s.load_pos_m[2] >= 0.0 and s.cable_length_m <= p.load.cable_length_m + 1e-9
        if s.load_on_ground and s.cable_taut:
            slid_taut += 1
            assert s.load_normal_force_n >= 0.0
            assert s.load_normal_force_n < p.load.mass_kg * p.g_m_s2  # the cable carries part of it
    assert len(sim.events) < 40
    assert slid_taut > 50  # >= 50 ms sliding on the floor with a taut cable
    assert not sim.state.load_on_ground and sim.state.cable_taut
    last_liftoff = [ev for ev in sim.events if (ev.kind, ev.body) == ("liftoff", "load")][-1]
    assert last_liftoff.value > 0.0  # released by the force guard: net upward force [N]


def test_load_on_the_floor_sticks_under_a_pull_below_the_friction_limit():
    """Vehicle hovering beside and above the load with the cable taut, carrying half the
    load's weight: the sideways pull (~0.15 N) is below mu N (~0.35 N), so the load stays put
    (static friction, no creep), while the floor carries the rest of its weight."""
    p = SimParams.default()
    d = p.load.cable_length_m
    thr = p.thrust_norm_for((p.vehicle.mass_kg + 0.5 * p.load.mass_kg) * p.g_m_s2)
    f = p.collective_thrust_n(thr) / 4
    ic = InitialCondition(vehicle_pos_m=(0.1, 0.0, math.sqrt(d * d - 0.01)), load_pos_m=(0.0, 0.0, 0.0),
                          rotor_thrust_n=(f,) * 4, cable_taut=True, vehicle_on_ground=False, load_on_ground=True,
                          armed=True, thrust_norm=thr)
    sim = Simulator(p, ic)
    for _ in range(30):
        sim.step(100)
        s = sim.state
        assert s.load_on_ground and s.cable_taut
        n = (s.vehicle_pos_m - s.load_pos_m) / d
        pull = s.cable_tension_n * math.hypot(n[0], n[1])
        assert pull < p.ground.load_friction_coeff * s.load_normal_force_n
        assert abs(s.load_normal_force_n + s.cable_tension_n * n[2] - p.load.mass_kg * p.g_m_s2) < 1e-9
    np.testing.assert_allclose(sim.state.load_pos_m, 0.0, atol=1e-4)
    assert sim.events == []


# ---- initial states at full cable length: the cable never pushes ----------------------------
def _full_length_pair(p, u_m_s, taut=None, e=0.0):
    """A load hanging d under a vehicle at rest in the air, the load moving up (u < 0: the ends
    approach) or down (u > 0: they separate) at |u| m/s."""
    q = dc.replace(p, load=dc.replace(p.load, restitution=e))
    d = q.load.cable_length_m
    P = np.array([0.0, 0.0, 50.0])
    return q, _free_pair(q, P, (0.0, 0.0, 0.0), P - [0.0, 0.0, d], (0.0, 0.0, -u_m_s), taut=taut)


def test_initial_state_with_the_ends_approaching_starts_slack_and_flies_ballistic(P0):
    """A load moving up at 1 m/s at full length: the cable cannot push, so it starts slack and
    both bodies fly free (before, the cable was marked taut and the load was merged with the
    vehicle silently)."""
    p, ic = _full_length_pair(P0, -1.0)
    sim = Simulator(p, ic)
    assert not sim.state.cable_taut and sim.events == []
    sim.run_for(0.1)
    s = sim.state
    t = s.t_s
    np.testing.assert_allclose(s.load_vel_m_s, (0.0, 0.0, 1.0 - G * t), atol=1e-9)
    np.testing.assert_allclose(s.vehicle_vel_m_s, (0.0, 0.0, -G * t), atol=1e-9)
    assert sim.events == []
    # an explicit taut cable is refused, naming the speed
    _, ic_taut = _full_length_pair(P0, -1.0, taut=True)
    with pytest.raises(ValueError, match="cable_taut=True but the ends approach at 1 m/s"):
        Simulator(p, ic_taut)


@pytest.mark.parametrize("e", [0.0, 0.5])
def test_initial_state_with_the_ends_separating_jerks_the_cable_at_the_start(P0, e):
    """A load moving down at 1 m/s at full length: the cable's jerk is applied at t = 0 with
    its events, the impulse (1 + e) mu u and momentum conserved; restitution 0.5 bounces the
    ends apart (slack), 0 leaves the cable taut (before, the bounce was dropped)."""
    u = 1.0
    for taut in (None, True, False):
        p, ic = _full_length_pair(P0, u, taut=taut, e=e)
        M, m = p.vehicle.mass_kg, p.load.mass_kg
        mu = M * m / (M + m)
        sim = Simulator(p, ic)
        kinds = [(ev.kind, ev.t_s) for ev in sim.events]
        assert kinds == ([("impact", 0.0), ("taut", 0.0)] if e == 0.0 else [("impact", 0.0)])
        assert sim.events[0].impulse_n_s == pytest.approx((1 + e) * mu * u, rel=1e-12)
        s = sim.state
        assert s.cable_taut == (e == 0.0)
        np.testing.assert_allclose(_momentum(s, p), (0.0, 0.0, -m * u), atol=1e-12)
        # relative speed along the cable after the jerk: -e u (the ends approach again)
        assert s.vehicle_vel_m_s[2] - s.load_vel_m_s[2] == pytest.approx(-e * u, abs=1e-12)
        # the batch simulator applies the same jerk and counts its events
        b = BatchSimulator(p, initial=[ic])
        np.testing.assert_array_equal(b.X[0], sim.flat_state)
        assert b.event_count("impact", "cable")[0] == 1
        assert b.event_count("taut", "cable")[0] == (1 if e == 0.0 else 0)
    # and the motion goes on from there in free fall: with e = 0 the pair falls together,
    # taut; with e = 0.5 the relative motion is uniform, the ends approach at e u
    n0 = len(sim.events)
    sim.run_for(0.2)
    assert len(sim.events) == n0
    assert sim.state.cable_length_m == pytest.approx(p.load.cable_length_m - e * u * 0.2, abs=1e-9)
