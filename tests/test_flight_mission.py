"""Mission and scenario parsing (errors name the field), C^4 blends, geometry checks."""


import math

import numpy as np
import pytest
from helpers import REF_FIELDS, assert_reference_derivatives

from app.core.flight_config import FlightConfig
from app.core.flight import preflight_checks
from app.core.mission import BlendRef, Figure8Ref, check_mission_geometry, mission_from_dict, smoothstep9
from app.core.reference import CircleReference, HoldReference
from sim.scenarios.loader import builtin_names, load_scenario

CIRCLE = {"kind": "circle", "center_m": [0.0, 0.0, 1.5], "radius_m": 1.0, "rev_per_s": 0.1, "duration_s": 60.0}


@pytest.mark.parametrize("patch, field", [
    ({"reference": {**CIRCLE, "radius_m": -1.0}}, "mission.reference.radius_m"),
    ({"reference": {**CIRCLE, "kind": "spiral"}}, "mission.reference.kind"),
    ({"reference": {**CIRCLE, "speed": 1.0}}, "speed"),
    ({"reference": {"kind": "waypoints", "points_m": [[0, 0, 1]]}}, "mission.reference.points_m"),
    ({"reference": {"kind": "waypoints", "points_m": [[0, 0, 1], [1, 0]]}}, "mission.reference.points_m[1]"),
    ({"start": "roof"}, "mission.start"),
    ({"geofence": {"min_m": [0, 0, 0], "max_m": [1, -1, 1]}}, "mission.geofence.min_m[1]"),
    ({"profile": {"lower_speed_m_s": 0.0}}, "mission.profile.lower_speed_m_s"),
    ({"profile": {"warp": 9}}, "warp"),
    ({"setdown_xy_m": [1.0]}, "mission.setdown_xy_m"),
    ({"max_tilt_deg": 85.0}, "mission.max_tilt_deg"),
])
def test_bad_mission_fields_are_named(patch, field):
    d = {"reference": dict(CIRCLE), **patch}
    with pytest.raises(ValueError) as e:
        mission_from_dict(d)
    assert field in str(e.value)


def test_waypoints_plan_duration_and_too_short_duration():
    pts = [[0, 0, 1.5], [1, 0, 1.5], [1, 1, 1.5]]
    m = mission_from_dict({"reference": {"kind": "waypoints", "points_m": pts, "stop_s": 1.0}})
    assert m.track_duration_s == pytest.approx(m.reference.duration_s)
    with pytest.raises(ValueError, match="shorter than the waypoint plan"):
        mission_from_dict({"reference": {"kind": "waypoints", "points_m": pts, "duration_s": 1.0}})


def _fd_check(ref, ts):
    assert_reference_derivatives(ref, ts, h=1e-4, atol=1e-5, rtol=1e-4)


def test_blend_derivatives_match_finite_differences_and_ends_are_c4():
    circle = CircleReference((0, 0, 1.5), 1.0, 10.0)
    b = BlendRef(HoldReference((0.2, -0.1, 1.4)), circle, 2.0, 4.0)
    _fd_check(b, [2.3, 3.1, 4.0, 5.7])
    # at both ends the blend equals its neighbours in position and 1st-4th derivatives
    for t, other in ((2.0, HoldReference((0.2, -0.1, 1.4))), (6.0, circle)):
        s, o = b.sample(t), other.sample(t)
        for f in REF_FIELDS:
            np.testing.assert_allclose(getattr(s, f), getattr(o, f), atol=1e-9)
        s_in = b.sample(t + (1e-6 if t == 2.0 else -1e-6))
        np.testing.assert_allclose(s_in.snap_m_s4, o.snap_m_s4, atol=1e-3)


def _blend_reference(b: BlendRef, t: float) -> tuple:
    """Leibniz's rule over the derivatives in its loop form, ``A_k + sum_j C(k, j) s^(j) D_(k-j)``
    summed over j = 0..k: the blend's written-out sample must give these floats to the bit."""
    A, B = b.a.sample(t).floats(), b.b.sample(t).floats()
    s = smoothstep9((t - b.t0_s) / b.blend_s)
    sj = [s[j] / b.blend_s ** j for j in range(5)]
    out = []
    for k in range(5):
        x = list(A[3 * k:3 * k + 3])
        for j in range(k + 1):
            c = float(math.comb(k, j)) * sj[j]
            for i in range(3):
                x[i] = x[i] + c * (B[3 * (k - j) + i] - A[3 * (k - j) + i])
        out += x
    return tuple(out)


def test_the_blend_is_leibniz_rule_to_the_bit():
    circle = CircleReference((0.3, -0.2, 1.5), 0.7, 9.0, phase_rad=0.4)
    inner = BlendRef(HoldReference((0.2, -0.1, 1.4)), circle, 2.0, 4.0)
    b = BlendRef(inner, HoldReference((1.0, 0.5, 0.3)), 3.0, 6.5)  # a blend of a blend, as a set-down's
    for t in np.linspace(3.0001, 9.4999, 97):
        got = b.sample(float(t)).floats()
        assert got == _blend_reference(b, float(t))
        assert all(type(x) is float for x in got)


def test_figure8_derivatives():
    _fd_check(Figure8Ref((0, 0, 1.5), 1.0, 0.5, 20.0), [0.0, 3.3, 11.1])


def test_smoothstep_ends():
    assert smoothstep9(0.0) == (0.0,) * 5 and smoothstep9(1.0)[0] == 1.0
    s = smoothstep9(0.5)
    assert s[0] == pytest.approx(0.5) and s[1] > 0


def test_geometry_check_names_the_problem():
    m = mission_from_dict({"reference": {"kind": "hold", "position_m": [2.95, 0.0, 1.5], "duration_s": 5.0}})
    reasons = check_mission_geometry(m, 0.5)
    assert any("geofence" in r for r in reasons)
    low = mission_from_dict({"reference": {"kind": "hold", "position_m": [0.0, 0.0, 0.05], "duration_s": 5.0}})
    assert any("lift-off height" in r for r in check_mission_geometry(low, 0.5))
    aside = mission_from_dict({"reference": dict(CIRCLE), "profile": {"aside_m": 0.6}})
    assert any("drag the load" in r for r in check_mission_geometry(aside, 0.5))


def test_builtin_missions_pass_preflight():
    for name in builtin_names():
        sc = load_scenario(name)
        assert preflight_checks(sc.mission, FlightConfig()) == [], name


def test_builtins_exist():
    assert {"paper-circle", "hover", "waypoints", "figure8", "liftoff", "gust"} <= set(builtin_names())


@pytest.mark.parametrize("override, text", [
    ({"scenario": {"initial": "upside-down"}}, "scenario.initial"),
    ({"scenario": {"initial_swing_deg": 75.0}}, "scenario.initial_swing_deg"),
    ({"load": {"mass_kg": -1.0}}, "mass_kg"),
    ({"flight": {"thrust_model": "magic"}}, "flight.thrust_model"),
    ({"rotors": {"nope": 1}}, "nope"),
    ({"extra_table": {}}, "extra_table"),
    ({"scenario": {"initial": "landed"}}, "does not match mission.start"),
])
def test_bad_scenarios_are_named(override, text):
    with pytest.raises(ValueError) as e:
        load_scenario("paper-circle", override)
    assert text in str(e.value) and "paper-circle.toml" in str(e.value)


def test_unknown_scenario_lists_builtins(tmp_path):
    with pytest.raises(ValueError, match="built-ins are"):
        load_scenario("no-such-scenario")
    p = tmp_path / "bad.toml"
    p.write_text("[mission\n")
    with pytest.raises(ValueError, match="bad.toml: not valid TOML"):
        load_scenario(p)


def test_scenario_number_fields_are_checked_in_place():
    # a negative drag and a quoted number are refused naming the field (the shared number check)
    with pytest.raises(ValueError, match=r"flight\.load_drag_n_s_m must be >= 0, got -0\.1"):
        load_scenario("paper-circle", {"flight": {"load_drag_n_s_m": -0.1}})
    with pytest.raises(ValueError, match=r"scenario\.load_start_m\[2\] must be a number, got '1\.5'"):
        load_scenario("paper-circle", {"scenario": {"load_start_m": [0.0, 0.0, "1.5"]}})
    with pytest.raises(ValueError, match=r"mission\.reference\.radius_m must be > 0, got -1"):
        mission_from_dict({"reference": {**CIRCLE, "radius_m": -1}})


def test_the_missions_max_tilt_binds_the_slung_load_law():
    import math

    from app.core.flight import FlightComputer, preflight_checks, with_mission_limits
    from app.core.flight_config import FlightConfig
    from app.core.mission import mission_from_dict

    ref = {"kind": "circle", "center_m": [0.0, 0.0, 1.0], "radius_m": 0.5, "rev_per_s": 0.1, "duration_s": 10.0}
    loose = mission_from_dict({"reference": ref})
    tight = mission_from_dict({"reference": ref, "max_tilt_deg": 1.0})
    cfg = FlightConfig()
    assert with_mission_limits(loose, cfg) is cfg  # 35 deg, the vehicle's own: nothing changes
    assert FlightComputer(tight, cfg).config.limits.tilt_max_rad == math.radians(1.0)
    assert not preflight_checks(loose, cfg)
    assert any("reference infeasible" in r for r in preflight_checks(tight, cfg))
