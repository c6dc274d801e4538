"""Feasibility (Definition 1 corrected + vehicle limits): accepts the paper circle, rejects each
broken condition with its reason, time, value and limit."""

import math

import pytest

from app.core.feasibility import check_feasibility, equilibrium
from app.core.params import SystemParams, VehicleLimits
from app.core.reference import CircleReference, WaypointReference

SYS = SystemParams()
LIM = VehicleLimits(thrust_min_n=2.0, thrust_max_n=30.0, tilt_max_rad=math.radians(35.0))


def _names(rep):
    return {f.condition for f in rep.failures}


def test_paper_circle_is_feasible():
    rep = check_feasibility(CircleReference((0, 0, 0), 1.0, 10.0), SYS, LIM, t_end_s=10.0, dt_s=0.01)
    assert rep.ok, rep.message
    assert rep.failures == []
    # the margins are those of the closed form: ratio = M d (R w^3)^2 / ((M+m) |g|^3), |g| = sqrt(g^2 + (R w^2)^2)
    w = 2 * math.pi / 10.0
    G = math.hypot(9.81, w * w)
    ratio = SYS.vehicle_mass_kg * 0.5 * w ** 6 / (SYS.total_mass_kg * G ** 3)
    assert rep.margins["cable_rate"][0] == pytest.approx(ratio, rel=1e-9)
    assert "feasible" in rep.message


def test_small_fast_circle_breaks_the_cable_rate_condition():
    """A 0.3 m circle at 1.67 rev/s: |U_x*| along the cable would vanish (eq. 16 >= 1)."""
    ref = CircleReference((0, 0, 0), 0.3, 0.6)
    rep = check_feasibility(ref, SYS, None, t_end_s=0.6)
    assert not rep.ok
    assert _names(rep) == {"cable_rate"}
    f = rep.failures[0]
    assert f.value > 1.0 and f.limit == 1.0 and 0.0 <= f.t_s <= 0.6
    assert "cable_rate" in f.message and "eq. 16" in f.message
    # a genuine loss of the along-cable thrust, seen in the equilibrium itself
    eq = equilibrium(ref.sample(0.1), SYS)
    M, m, d = SYS.vehicle_mass_kg, SYS.load_mass_kg, SYS.cable_length_m
    assert eq.n_star @ eq.ux_n < 0.0
    assert (M + m) * eq.tension_input - M * d * eq.w_star_rad_s @ eq.w_star_rad_s < 0.0


def test_fast_descent_breaks_the_vertical_acceleration_condition():
    ref = WaypointReference([[0, 0, 2], [0, 0, 0]], 10.0, 12.0)
    rep = check_feasibility(ref, SYS, None)
    assert "vertical_acceleration" in _names(rep)
    f = next(f for f in rep.failures if f.condition == "vertical_acceleration")
    assert f.value < 0.0 and f.value == pytest.approx(9.81 - 12.0, abs=0.05)


def test_climb_needing_more_thrust_than_the_vehicle_has():
    lim = VehicleLimits(thrust_min_n=2.0, thrust_max_n=25.0, tilt_max_rad=math.radians(35.0))
    rep = check_feasibility(WaypointReference([[0, 0, 0], [0, 0, 2]], 10.0, 6.0), SYS, lim)
    assert _names(rep) == {"thrust_max"}
    f = rep.failures[0]
    assert f.value == pytest.approx(SYS.total_mass_kg * (9.81 + 6.0), rel=1e-3)
    assert f.limit == 25.0
    # the same climb is fine for a vehicle with 30 N
    assert check_feasibility(WaypointReference([[0, 0, 0], [0, 0, 2]], 10.0, 6.0), SYS, LIM).ok


def test_wide_fast_circle_needs_more_tilt_than_allowed():
    ref = CircleReference((0, 0, 0), 2.0, 3.0)
    rep = check_feasibility(ref, SYS, LIM)
    assert _names(rep) == {"tilt"}
    f = rep.failures[0]
    assert f.value > LIM.tilt_max_rad
    # rigid rotation: cable tilted by beta = atan(R w^2/g) inward, quadrotor on a circle of
    # radius R - d sin(beta); the thrust balances both masses' centripetal forces and weight
    w = 2 * math.pi / 3.0
    M, m, d = SYS.vehicle_mass_kg, SYS.load_mass_kg, SYS.cable_length_m
    beta = math.atan(2.0 * w * w / 9.81)
    tilt = math.atan((M * (2.0 - d * math.sin(beta)) + m * 2.0) * w * w / ((M + m) * 9.81))
    assert f.value == pytest.approx(tilt, abs=1e-9)


def test_descent_under_minimum_thrust():
    rep = check_feasibility(WaypointReference([[0, 0, 2], [0, 0, 0]], 10.0, 9.0), SYS, LIM)
    assert _names(rep) == {"thrust_min"}
    assert rep.failures[0].value < LIM.thrust_min_n


def test_bad_arguments():
    with pytest.raises(ValueError, match="dt_s"):
        check_feasibility(CircleReference((0, 0, 0), 1, 10), SYS, LIM, dt_s=0.0)
    with pytest.raises(ValueError, match="t_end_s"):
        check_feasibility(CircleReference((0, 0, 0), 1, 10), SYS, LIM, t_end_s=math.inf)


def test_law_bound_conditions_follow_the_scaling():
    """With the gains given, the check bounds the thrust and tilt the bounded law may ask on top
    of the reference: |u_i| <= 1.380 L/tau^2 (the scaled law). The paper's scales leave room; a
    scaling whose bound tilts past the limit is refused, naming the condition."""
    from app.core.feasibility import law_box_extremes
    from app.core.params import BacksteppingGains

    ref = CircleReference((0, 0, 0), 1.0, 10.0)
    paper = check_feasibility(ref, SYS, LIM, t_end_s=10.0, dt_s=0.05, gains=BacksteppingGains())
    assert paper.ok, paper.message
    assert {"law_thrust_max", "law_thrust_min", "law_tilt"} <= set(paper.margins)
    # hand check of the worst tilt at hover for a bound B: atan(sqrt(2) B / (g - B))
    B = BacksteppingGains(di_length_m=0.35, di_time_s=0.4).u_bound_m_s2
    assert B == pytest.approx(1.380 * 0.35 / 0.16, rel=1e-12)
    _, _, tilt = law_box_extremes([0.0, 0.0, 9.81], B)
    assert tilt == pytest.approx(math.atan2(math.sqrt(2) * B, 9.81 - B), rel=1e-12)
    stiff = check_feasibility(ref, SYS, LIM, t_end_s=10.0, dt_s=0.05,
                              gains=BacksteppingGains(di_length_m=1.0, di_time_s=0.4))
    assert not stiff.ok
    assert {f.condition for f in stiff.failures} >= {"law_tilt"}
    assert "law_tilt" in stiff.message
