"""Load on the floor dragged by the cable: Coulomb friction checked against closed forms.

The set-up is a "balloon on a string": the vehicle, level, holds part of the load's weight on
a taut cable at an angle, while wind pushes it sideways. With the load stuck, the vehicle's net
force (thrust - weight, plus its drag) is carried by the cable to the load: the load's floor
reaction N and the friction that holds it follow from statics. The slide starts when the pull
reaches mu N (the Coulomb limit), and the load lifts off when the vertical pull reaches its
weight: one liftoff event, no spurious slack/impact/touchdown events, no penetration of the
floor, and a tension that changes smoothly from one physics step to the next.
"""

from __future__ import annotations

import dataclasses as dc
import math

import numpy as np
import pytest

from sim.physics.dynamics import MODE_LOAD_FIXED, MODE_LOAD_STUCK, MODE_TAUT, derivatives
from sim.physics.packing import pack_params
from sim.physics.params import SimParams
from sim.physics.simulator import InitialCondition, Simulator
from sim.physics.state import N_Y

WIND_M_S = 1.0


def _params() -> SimParams:
    p = SimParams.default()
    return dc.replace(p, wind=dc.replace(p.wind, mean_m_s=(WIND_M_S, 0.0, 0.0)))


def _balloon(p: SimParams, lift_n: float) -> tuple[InitialCondition, float]:
    """Vehicle level above the load at the static cable angle for a net upward force
    ``lift_n`` (thrust - M g) and the wind's drag on it; returns (initial, thrust_norm)."""
    M, d = p.vehicle.mass_kg, p.load.cable_length_m
    fw = p.vehicle.linear_drag_n_s_m * WIND_M_S
    th = math.atan2(fw, lift_n)
    thr = p.thrust_norm_for(M * p.g_m_s2 + lift_n)
    f = p.collective_thrust_n(thr) / 4
    ic = InitialCondition(vehicle_pos_m=(d * math.sin(th), 0.0, d * math.cos(th)), load_pos_m=(0.0, 0.0, 0.0),
                          rotor_thrust_n=(f,) * 4, cable_taut=True, vehicle_on_ground=False, load_on_ground=True,
                          armed=True, thrust_norm=thr)
    return ic, thr


def _pull_and_normal(p: SimParams, s) -> tuple[float, float]:
    """Horizontal force on the load besides friction (cable + its drag) [N], floor reaction [N]."""
    n = (s.vehicle_pos_m - s.load_pos_m) / s.cable_length_m
    fx = s.cable_tension_n * n[0] + p.load.linear_drag_n_s_m * (WIND_M_S - s.load_vel_m_s[0])
    fy = s.cable_tension_n * n[1] - p.load.linear_drag_n_s_m * s.load_vel_m_s[1]
    return math.hypot(fx, fy), s.load_normal_force_n


def test_steady_sideways_pull_below_the_limit_holds_the_load_without_events():
    p = _params()
    M, m, g = p.vehicle.mass_kg, p.load.mass_kg, p.g_m_s2
    lift = 0.5 * m * g  # the vehicle carries half the load's weight
    ic, thr = _balloon(p, lift)
    # start 5 deg off the static angle: the vehicle swings about the stuck load
    th = math.atan2(ic.vehicle_pos_m[0], ic.vehicle_pos_m[2]) + math.radians(5.0)
    d = p.load.cable_length_m
    # and the load creeping sideways at 4 mm/s (below the stick speed): the floor stops it at once
    ic = dc.replace(ic, vehicle_pos_m=(d * math.sin(th), 0.0, d * math.cos(th)), load_vel_m_s=(0.0, 0.004, 0.0))
    sim = Simulator(p, ic)
    tensions = []
    for _ in range(3000):
        sim.step()
        s = sim.state
        assert s.load_on_ground and s.cable_taut
        assert s.load_pos_m[2] == 0.0
        np.testing.assert_allclose(s.load_pos_m, 0.0, atol=1e-12)  # static friction: no creep
        pull, normal = _pull_and_normal(p, s)
        assert pull < p.ground.load_friction_coeff * normal  # below the Coulomb limit: stuck
        tensions.append(s.cable_tension_n)
    assert sim.events == []
    # the tension follows the swing smoothly: a step changes it by far less than 1 mN
    # (before, the contact solver's stuck guess made it jump between 0 and 1.15 N)
    assert np.max(np.abs(np.diff(tensions))) < 1e-3
    # the swing is damped by the vehicle's drag only: the mean tension is the static one,
    # |net force on the vehicle| = hypot(lift, drag), plus the swing's centripetal part
    t_static = math.hypot(lift, p.vehicle.linear_drag_n_s_m * WIND_M_S)
    assert np.mean(tensions) == pytest.approx(t_static, rel=0.02)
    # the floor carries the rest of the weight, N = m g - T n_z, exactly
    s = sim.state
    n = (s.vehicle_pos_m - s.load_pos_m) / d
    assert s.load_normal_force_n == pytest.approx(m * g - s.cable_tension_n * n[2], abs=1e-9)
    assert M > 0


def test_slow_lift_ramp_breaks_away_at_the_coulomb_limit_then_lifts_off_once():
    """The vehicle's thrust ramps up slowly (0.4 N/s, 0.4 mN per step) with the wind on it: the floor reaction
    falls, the pull reaches mu N and the load slides (breakaway), then the vertical pull
    reaches the load's weight and it lifts off: one event, nothing else."""
    p = _params()
    M, m, g = p.vehicle.mass_kg, p.load.mass_kg, p.g_m_s2
    mu = p.ground.load_friction_coeff
    lift0 = 0.4 * m * g
    ic, _ = _balloon(p, lift0)
    sim = Simulator(p, ic)
    ramp_n_s = 0.4
    tensions, breakaway, prev = [], None, None
    for k in range(4000):
        lift = lift0 + ramp_n_s * k * p.dt_s
        sim.set_rate_setpoint((0.0, 0.0, 0.0), p.thrust_norm_for(M * g + lift))
        sim.step()
        s = sim.state
        assert s.load_pos_m[2] >= 0.0
        assert s.cable_taut
        if s.load_on_ground:
            assert s.load_pos_m[2] == 0.0 and s.load_vel_m_s[2] == 0.0
        tensions.append(s.cable_tension_n)
        if breakaway is None and s.load_on_ground and abs(s.load_pos_m[0]) > 1e-9:
            breakaway = (prev, s)
        prev = s
        if not s.load_on_ground:
            break
    assert breakaway is not None, "the load never slid"
    (before, after) = breakaway
    r0 = _pull_and_normal(p, before)
    r1 = _pull_and_normal(p, after)
    # the mode is resolved at each step's start: the last stuck step ends within 0.2 % of the
    # limit, and the slide starts at it (1 %)
    assert r0[0] <= mu * r0[1] * (1 + 2e-3)
    assert r1[0] / r1[1] == pytest.approx(mu, rel=0.01)
    # (the vehicle swings on the cable while the thrust ramps, a pendulum of about 5 s
    # period, so the breakaway is read from the forces on the load, not from the thrust)
    assert after.t_s > 0.1
    # one event: the liftoff by the force guard (net upward force >= 0), at the weight
    assert [(e.kind, e.body) for e in sim.events] == [("liftoff", "load")]
    n = (sim.state.vehicle_pos_m - sim.state.load_pos_m) / p.load.cable_length_m
    assert sim.state.cable_tension_n * n[2] == pytest.approx(m * g, rel=0.01)
    # continuous tension across breakaway and sliding: the ramp adds 0.4 mN per step
    assert np.max(np.abs(np.diff(tensions))) < 2e-3


def _stuck_state(p: SimParams, pull_angle_rad: float):
    d = p.load.cable_length_m
    y = np.zeros(N_Y)
    y[6] = 1.0
    y[0:3] = (d * math.sin(pull_angle_rad), 0.0, d * math.cos(pull_angle_rad))
    return y


def test_breakaway_keeps_the_friction_at_mu_n_and_the_tension_continuous():
    """Right-hand side at the load's rest state while the cable's pull angle crosses the
    Coulomb limit: stuck below it, sliding above it with friction mu N against the pull (not
    the regularised zero at zero speed), and the tension, the floor reaction and the friction
    are continuous across the switch."""
    p = dc.replace(SimParams.default(), load=dc.replace(SimParams.default().load, linear_drag_n_s_m=0.0),
                   vehicle=dc.replace(SimParams.default().vehicle, linear_drag_n_s_m=0.0))
    prm = pack_params(p)
    M, m, g = p.vehicle.mass_kg, p.load.mass_kg, p.g_m_s2
    mu = p.ground.load_friction_coeff
    # thrust so that the vehicle is pulled up with 0.9 m g net, level: with the load stuck the
    # tension is the radial part of that, and pull / N = 0.9 cos sin / (1 - 0.9 cos^2)
    # crosses mu = 0.5 near 3.3 deg
    f0 = np.full(4, (M * g + 0.9 * m * g) / 4)
    dy = np.zeros(N_Y)
    aux = np.zeros(6)
    rows = []
    for ang in np.radians(np.linspace(0.5, 10.0, 3801)):
        y = _stuck_state(p, ang)
        mode = derivatives(y, 0.0, 0.0, f0, f0, True, False, True, prm, dy, aux)
        assert mode & MODE_TAUT and mode & MODE_LOAD_FIXED
        tension, normal = aux[0], aux[1]
        n = y[0:3] / p.load.cable_length_m
        friction = m * dy[16] - tension * n[0]  # the horizontal force the floor applies
        rows.append((bool(mode & MODE_LOAD_STUCK), tension, normal, friction, tension * n[0], dy[16]))
    stuck = np.array([r[0] for r in rows])
    k = int(np.argmin(stuck))  # first sliding sample
    assert stuck[:k].all() and not stuck[k:].any() and 0 < k < len(rows) - 1
    _, t0, n0, f0_, pull0, a0 = rows[k - 1]
    _, t1, n1, f1, pull1, a1 = rows[k]
    assert pull0 <= mu * n0 * (1 + 1e-12) and pull1 > mu * n1
    # sliding at zero speed: friction mu N, against the pull
    assert f1 == pytest.approx(-mu * n1, rel=1e-9)
    # continuity (a 0.0025 deg step of the pull angle): tension, N and friction move by < 0.5 mN
    assert abs(t1 - t0) < 5e-4 and abs(n1 - n0) < 5e-4 and abs(f1 - f0_) < 5e-4
    assert a0 == 0.0 and 0.0 < a1 < 0.01  # the slide starts from zero acceleration
    # sliding fast: friction mu N against the velocity
    y = _stuck_state(p, math.radians(30.0))
    y[16] = 0.3
    derivatives(y, 0.0, 0.0, f0, f0, True, False, True, prm, dy, aux)
    n = y[0:3] / p.load.cable_length_m
    assert m * dy[16] - aux[0] * n[0] == pytest.approx(-mu * aux[1], rel=1e-12)
