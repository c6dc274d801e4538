"""Mission files: ``slung check`` on broken missions (each with its one-line message and exit
code 2), the examples' checks and reference peaks, ``slung fly`` refusing before arming with
the same line, and every example mission flown in simulated time."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from app.cli import main
from sim.scenarios.runner import flight_config_for, run_scenario
from sim.scenarios.mission_check import check_mission_file, mission_problems
from sim.scenarios.loader import SCENARIO_DIR, load_scenario

REPO = Path(__file__).resolve().parents[1]
EXAMPLES = SCENARIO_DIR / "examples"
CIRCLE = (EXAMPLES / "circle.toml").read_text()
HOVER = (EXAMPLES / "hover.toml").read_text()
LEGS = (EXAMPLES / "legs.toml").read_text()


def _edit(text: str, old: str, new: str) -> str:
    assert old in text, old
    return text.replace(old, new, 1)


#: (name, mission text, expected line, where it is printed)
BROKEN = [
    ("negative radius", _edit(CIRCLE, "radius_m = 0.5", "radius_m = -0.5"),
     "slung check: bad.toml: mission.reference.radius_m must be > 0, got -0.5", "err"),
    ("unknown mission field", _edit(CIRCLE, 'start = "hanging"', 'start = "hanging"\nspeed = 3'),
     "slung check: bad.toml: mission: unknown field(s) speed (allowed: floor_z_m, geofence, land_after, legs, "
     "max_tilt_deg, profile, reference, setdown_xy_m, start)", "err"),
    ("quoted number", _edit(CIRCLE, "radius_m = 0.5", 'radius_m = "0.5"'),
     "slung check: bad.toml: mission.reference.radius_m must be a number, got '0.5'", "err"),
    ("zero law time scale", _edit(HOVER, "di_time_s = 0.35", "di_time_s = 0"),
     "slung check: bad.toml: flight.gains.di_time_s must be > 0, got 0", "err"),
    ("tilt limit out of range", _edit(HOVER, "tilt_max_deg = 35.0", "tilt_max_deg = 95.0"),
     "slung check: bad.toml: flight.limits.tilt_max_deg must be within (0, 90), got 95", "err"),
    ("battery reserve above 100 %", _edit(HOVER, "reserve_pct = 30", "reserve_pct = 120"),
     "slung check: bad.toml: battery.reserve_pct must be within [0, 100], got 120", "err"),
    ("mavlink address", _edit(HOVER, 'mavlink_url = "udpin://0.0.0.0:14540"', 'mavlink_url = "14540"'),
     "slung check: bad.toml: link.mavlink_url must be a MAVSDK URL such as udpin://0.0.0.0:14540, got '14540'", "err"),
    ("circle outside the geofence", _edit(CIRCLE, "max_m = [2.0, 2.0, 2.5]", "max_m = [0.45, 2.0, 2.5]"),
     "refused: load reference leaves the geofence (0.1 m margin) at t = 0.00 s: [0.5, 0.0, 1.5]", "out"),
    ("vehicle above the geofence", _edit(CIRCLE, "max_m = [2.0, 2.0, 2.5]", "max_m = [2.0, 2.0, 1.9]"),
     "refused: vehicle equilibrium leaves the geofence (0.1 m margin) at t = 0.00 s: [0.493, 0.0, 2.0]", "out"),
    ("no law scale under a 1 deg tilt limit", CIRCLE + "\n[flight.limits]\ntilt_max_deg = 1.0\n",
     "refused: reference infeasible: no law scale in L 0.05..0.27 m, tau 0.35..1 s passes with 10 % margin", "out"),
    ("circle too fast", _edit(CIRCLE, "rev_per_s = 0.08333333333333333", "rev_per_s = 1.0"),
     "refused: reference infeasible: law scales L 0.05 m, tau 1 s (the smallest bound in L 0.05..0.27 m, "
     "tau 0.35..1 s): law_thrust_max fails at t=0.620 s: value 35.1467, limit 27", "out"),
    ("thrust limit below the hover thrust", HOVER.replace("thrust_max_n = 30.0", "thrust_max_n = 15.0"),
     "refused: reference infeasible: thrust_max fails at t=", "out"),
    ("negative radius of a leg", _edit(LEGS, "radius_m = 0.4", "radius_m = -0.4"),
     "slung check: bad.toml: mission.legs[2].radius_m must be > 0, got -0.4", "err"),
    ("unknown field of a leg", _edit(LEGS, "period_s = 12.0", "period_s = 12.0\nspeed = 1"),
     "slung check: bad.toml: mission.legs[4]: unknown field(s) speed (allowed: center_m, duration_s, half_height_m, "
     "half_width_m, kind, period_s)", "err"),
    ("leg joined with a jump", _edit(LEGS, "duration_s = 12.0\nblend_s = 6.0", "duration_s = 12.0"),
     "slung check: bad.toml: mission.legs[2] starts with a position [0.4, 0.0, 1.2] but mission.legs[1] ends with "
     "[0.0, 0.0, 1.2]: set mission.legs[2].blend_s > 0 to blend into it", "err"),
    ("blend longer than its leg", _edit(LEGS, "duration_s = 6.0\nblend_s = 6.0", "duration_s = 6.0\nblend_s = 7.0"),
     "slung check: bad.toml: mission.legs[3].blend_s = 7 must be at most the leg's duration_s = 6", "err"),
    ("both a reference and legs", LEGS.replace("\n[[mission.legs]]\n", "\n[mission.reference]\nkind = \"hold\"\n"
                                                "position_m = [0.0, 0.0, 1.2]\nduration_s = 1.0\n\n[[mission.legs]]\n", 1),
     "slung check: bad.toml: mission needs exactly one of mission.reference (one reference) or mission.legs "
     "(a list of legs), got both", "err"),
    ("legs' blend too short to fly", _edit(LEGS, "duration_s = 12.0\nblend_s = 6.0", "duration_s = 12.0\nblend_s = 1.0"),
     "refused: reference infeasible: tilt fails at t=14.180 s", "out"),
    ("battery too small", _edit(HOVER, "capacity_mah = 5100", "capacity_mah = 100"),
     "refused: flight time 49 s exceeds the battery's 22 s (100 mAh from 100 % to the 30 % reserve at 11.7 A)", "out"),
]


@pytest.mark.parametrize("name,text,expected,stream", BROKEN, ids=[b[0] for b in BROKEN])
def test_check_refuses_broken_mission(tmp_path, capsys, name, text, expected, stream):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    rc = main(["check", str(p)])
    out, err = capsys.readouterr()
    assert rc == 2
    if stream == "err":
        assert err == expected + "\n"
        assert out == ""
    else:
        lines = out.splitlines()
        assert any(ln.startswith(expected) for ln in lines), out
        assert lines[-1].startswith("REFUSED:")
        assert err == ""


@pytest.mark.parametrize("name", ["hover", "waypoints", "circle", "legs"])
def test_examples_pass_the_check(capsys, name):
    rc = main(["check", str(EXAMPLES / f"{name}.toml")])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert out.splitlines()[-1] == "OK: the mission may fly"
    for what in ("geofence:", "reference peaks: speed", "acceleration", "tilt", "tension", "flight time:"):
        assert what in out


def test_reference_peaks_are_the_reference_s():
    mc = check_mission_file(EXAMPLES / "circle.toml")
    r, f = 0.5, 1.0 / 12.0
    w = 2 * math.pi * f
    assert mc.peaks["speed_m_s"] == pytest.approx(r * w, rel=1e-3)           # |v| = r w on the circle
    assert mc.peaks["acc_m_s2"] == pytest.approx(r * w * w, rel=1e-2)        # centripetal r w^2
    m = 0.144
    assert mc.peaks["tension_n"] == pytest.approx(m * math.hypot(9.81, r * w * w), rel=1e-3)
    assert mc.peaks["tilt_deg"] == pytest.approx(math.degrees(math.atan2(r * w * w, 9.81)), abs=0.3)
    hov = check_mission_file(EXAMPLES / "hover.toml")
    assert hov.peaks["speed_m_s"] == 0.0 and hov.peaks["tension_n"] == pytest.approx(m * 9.81, rel=1e-9)
    # battery: 5100 mAh * 70 % at 0.75 A/N of the hover thrust (M + m) g
    assert hov.endurance_s == pytest.approx(5.1 * 0.7 / (0.75 * 1.586 * 9.81) * 3600, rel=1e-3)


def test_fly_refuses_before_arming_with_the_same_line(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text(_edit(HOVER, "capacity_mah = 5100", "capacity_mah = 100"))
    sc = load_scenario(p)
    expected = mission_problems(sc, flight_config_for(sc))
    assert len(expected) == 1
    # no vehicle, no bridge: the refusal must come before any connection
    r = subprocess.run([sys.executable, "-m", "app.cli", "fly", "mission", str(p), "--yes",
                        "--mavlink", "udpin://127.0.0.1:9"], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stdout + r.stderr
    assert expected[0] in r.stdout
    assert "refused before arming" in r.stderr


@pytest.mark.parametrize("name,end", [("hover", "done"), ("waypoints", "hover after the mission"),
                                      ("circle", "hover after the mission"), ("legs", "hover after the mission")])
def test_examples_fly_in_simulated_time(name, end):
    sc = load_scenario(EXAMPLES / f"{name}.toml")
    s = run_scenario(sc, "slung", seed=0).summary
    assert s["completed"], s["failsafe"]
    assert s["end"] == end
    assert s["failsafe"] is None and s["slack_events"] == 0
    assert s["max_err_m"] < 0.05


def test_check_names_every_bad_field_of_different_tables(tmp_path, capsys):
    text = _edit(_edit(_edit(HOVER, "reserve_pct = 30", "reserve_pct = 120"), "di_time_s = 0.35", "di_time_s = -1"),
                 'position_m = [0.3, 0.0, 1.0]', 'position_m = [0.3, 0.0]')
    text = _edit(text, "max_m = [2.0, 2.0, 2.5]", "max_m = [2.0, -3.0, 2.5]")
    p = tmp_path / "bad.toml"
    p.write_text(text)
    rc = main(["check", str(p)])
    out, err = capsys.readouterr()
    assert rc == 2 and out == ""
    assert sorted(err.splitlines()) == sorted([
        "slung check: bad.toml: battery.reserve_pct must be within [0, 100], got 120",
        "slung check: bad.toml: flight.gains.di_time_s must be > 0, got -1",
        "slung check: bad.toml: mission.reference.position_m must be a list of 3 numbers, got [0.3, 0.0]",
        "slung check: bad.toml: mission.geofence.min_m[1] = -2 must be < max_m[1] = -3",
    ])


def test_waypoint_leg_speeds():
    sc = load_scenario(EXAMPLES / "waypoints.toml")
    ref = sc.mission.reference
    assert ref.leg_speeds_m_s == [0.4, 0.2, 0.4]
    for (t0, dur), v in zip(ref.leg_times_s, ref.leg_speeds_m_s, strict=True):
        peak = max(float(np.linalg.norm(ref.sample(t).vel_m_s)) for t in np.linspace(t0, t0 + dur, 401))
        assert peak <= v * (1 + 1e-9)          # each leg within its own limit
    t0, dur = ref.leg_times_s[1]               # the 0.2 m/s leg is speed-limited: it reaches its limit
    peak1 = max(float(np.linalg.norm(ref.sample(t).vel_m_s)) for t in np.linspace(t0, t0 + dur, 2001))
    assert peak1 == pytest.approx(0.2, rel=1e-3)
    # the 0.2 m/s leg is the slow one: its duration is set by its speed limit
    (_, d0), (_, d1), _ = ref.leg_times_s
    L0 = np.linalg.norm(ref.points_m[1] - ref.points_m[0])
    L1 = np.linalg.norm(ref.points_m[2] - ref.points_m[1])
    assert d1 / L1 > d0 / L0


def test_legs_are_one_c4_reference_flown_leg_after_leg():
    sc = load_scenario(EXAMPLES / "legs.toml")
    m = sc.mission
    assert m.reference_kind == "legs"
    ref = m.reference
    kinds = [type(r).__name__ for r, _, _ in ref.legs]
    assert kinds == ["HoldReference", "WaypointReference", "CircleReference", "HoldReference", "Figure8Ref"]
    durs = [d for _, d, _ in ref.legs]
    assert m.track_duration_s == pytest.approx(sum(durs), abs=1e-12)
    # after each blend window, the reference is the leg itself on its own time
    for (leg, dur, blend), t0 in zip(ref.legs, ref.starts_s, strict=True):
        for tau in np.linspace(blend, dur, 7)[:-1]:
            a, b = ref.sample(t0 + tau), leg.sample(tau)
            for name in ("pos_m", "vel_m_s", "acc_m_s2", "jerk_m_s3", "snap_m_s4"):  # (t0 + tau) - t0 rounds
                assert np.allclose(getattr(a, name), getattr(b, name), rtol=0.0, atol=1e-12), (t0, tau, name)
    # C^4 at every joint: position and 1st-4th derivatives continuous across each leg's start
    # and the end of its blend
    h = 1e-7
    for t0, (_, _, blend) in zip(ref.starts_s[1:], ref.legs[1:], strict=True):
        for t in (t0, t0 + blend):
            lo, hi = ref.sample(t - h), ref.sample(t + h)
            for name in ("pos_m", "vel_m_s", "acc_m_s2", "jerk_m_s3", "snap_m_s4"):
                assert np.max(np.abs(getattr(hi, name) - getattr(lo, name))) < 1e-4, (t, name)
    # the joint without a blend meets at rest: hold -> waypoints from the hold's point
    assert ref.legs[1][2] == 0.0
    s = ref.sample(ref.starts_s[1])
    assert np.array_equal(s.pos_m, [0.0, 0.0, 1.2]) and not np.any(s.vel_m_s)


from helpers import SMALLEST_MISSION as SMALLEST  # beside its tests


def test_the_smallest_mission_checks_and_simulates(tmp_path):
    from helpers import run_cli

    p = tmp_path / "smallest.toml"
    p.write_text(SMALLEST)
    r = run_cli("check", str(p), timeout_s=60)
    assert r.returncode == 0 and "OK: the mission may fly" in r.stdout, r.stdout + r.stderr
    r = run_cli("simulate", str(p), timeout_s=120)
    assert r.returncode == 0 and "completed True" in r.stdout, r.stdout[-2000:] + r.stderr
    # a start that contradicts the mission's says which line to change
    p.write_text('[scenario]\ninitial = "hanging"\n' + SMALLEST)
    r = run_cli("check", str(p), timeout_s=60)
    assert r.returncode == 2 and '[scenario] initial = "landed"' in r.stderr + r.stdout, r.stderr


def test_plant_values_written_for_a_flight_are_refused_with_what_to_set(tmp_path):
    from helpers import run_cli

    p = tmp_path / "plant.toml"
    p.write_text("[vehicle]\nmass_kg = 2.0\n[load]\ncable_length_m = 0.8\n" + SMALLEST)
    r = run_cli("check", str(p), timeout_s=60)
    assert r.returncode == 2, r.stdout
    assert "[vehicle] mass_kg = 2 is the simulated plant's" in r.stdout and "set [flight] vehicle_mass_kg = 2" in r.stdout
    assert "[load] cable_length_m = 0.8" in r.stdout and "set [flight] cable_length_m = 0.8" in r.stdout
    r = run_cli("fly", "mission", str(p), "--yes", timeout_s=60)
    assert r.returncode == 2 and "set [flight] vehicle_mass_kg = 2" in r.stderr and "connecting" not in r.stdout
    # the belief written too: a simulated plant that differs on purpose is a simulation's business
    p.write_text("[vehicle]\nmass_kg = 2.0\n[flight]\nvehicle_mass_kg = 1.9\n" + SMALLEST)
    from sim.scenarios.loader import flight_refusals_of_plant_tables, plant_belief_differences
    import tomllib

    data = tomllib.loads(p.read_text())
    assert flight_refusals_of_plant_tables(data, "plant.toml") == []
    (d,) = plant_belief_differences(data)
    assert (d["plant_value"], d["belief_value"], d["plant_set"], d["belief_set"]) == (2.0, 1.9, True, True)


def test_simulate_says_where_the_plant_differs_from_the_belief(tmp_path):
    from helpers import run_cli

    p = tmp_path / "belief.toml"
    p.write_text("[flight]\nload_mass_kg = 0.1\n" + SMALLEST.replace("5.0", "2.0"))
    r = run_cli("simulate", str(p), "--duration", "3", timeout_s=120)
    assert ("the plant differs from the belief: [load] mass_kg 0.144 kg (the default), the flight code flies "
            "[flight] load_mass_kg 0.1 kg (written)") in r.stdout, r.stdout[-2000:]


def test_a_reference_too_fast_is_refused_with_the_speed_that_flies_it(tmp_path):
    import re

    from helpers import run_cli

    p = tmp_path / "fast.toml"
    text = ('[mission.reference]\nkind = "circle"\ncenter_m = [0.0, 0.0, 1.0]\nradius_m = 1.0\nrev_per_s = 0.5\n'
            'duration_s = 8.0\n')
    p.write_text(text)
    r = run_cli("check", str(p), timeout_s=120)
    assert r.returncode == 2
    m = re.search(r"lower mission\.reference\.rev_per_s from 0\.5 to <= ([\d.]+)", r.stdout)
    assert m, r.stdout
    assert "deg, at most" in r.stdout  # tilts in degrees, as the limits are written
    p.write_text(text.replace("rev_per_s = 0.5", f"rev_per_s = {m.group(1)}"))
    r = run_cli("check", str(p), timeout_s=120)
    assert r.returncode == 0 and "OK: the mission may fly" in r.stdout, r.stdout


def test_a_short_leg_between_close_waypoints_is_walked_on_its_own_samples(tmp_path):
    """Two waypoints 10 um apart make a leg of 18 ms whose snap asks for a 180-deg tilt: the
    20 ms walk falls on both sides of it, so the leg gets samples of its own and is refused
    with a time inside it."""
    from app.core.reference import LEG_SAMPLES, WaypointReference, sample_times

    pts = [[0.0, 0.0, 1.5], [0.5, 0.0, 1.5], [0.50001, 0.0, 1.5], [0.5, 0.5, 1.5]]
    ref = WaypointReference(pts, 0.3, 0.3)
    t0, dur = ref.leg_times_s[1]
    assert dur < 0.02
    ts = sample_times(ref, ref.duration_s, 0.02)
    inside = [t for t in ts if t0 <= t <= t0 + dur]
    assert len(inside) == LEG_SAMPLES + 1
    text = _edit(EXAMPLES.joinpath("waypoints.toml").read_text(),
                 "points_m = [[0.0, 0.0, 1.5], [0.6, 0.0, 1.5], [0.6, 0.5, 1.3], [0.0, 0.0, 1.5]]",
                 f"points_m = {pts}").replace("leg_speeds_m_s = [0.4, 0.2, 0.4]\n", "")
    p = tmp_path / "close.toml"
    p.write_text(text)
    mc = check_mission_file(p)
    t0, dur = load_scenario(p).mission.reference.leg_times_s[1]  # the file's own speeds
    assert dur < 0.02
    fails = [ln for ln in mc.problems if ln.startswith("reference infeasible: tilt fails at t=")]
    assert fails, mc.problems
    t_fail = float(fails[0].split("t=")[1].split(" s")[0])
    assert t0 - 1e-3 <= t_fail <= t0 + dur + 1e-3, (t_fail, t0, dur)


def test_a_waypoint_plan_too_fast_is_refused_with_speeds_that_fly_it(tmp_path, capsys):
    """The advice scales max_speed_m_s by f and max_acc_m_s2 by f^2; the mission with the
    speeds it gives passes the check."""
    import re

    pts = [[0.0, 0.0, 1.5], [0.8, 0.0, 1.5], [0.8, 0.3, 1.5], [0.0, 0.0, 1.5]]
    text = (f'[mission]\nstart = "hanging"\n[scenario]\ninitial = "hanging"\nload_start_m = [0.0, 0.0, 1.5]\n'
            f'[mission.reference]\nkind = "waypoints"\npoints_m = {pts}\nmax_speed_m_s = 2.0\n'
            f'max_acc_m_s2 = 6.0\nstop_s = 0.5\n')
    p = tmp_path / "fast.toml"
    p.write_text(text)
    assert main(["check", str(p)]) == 2
    out = capsys.readouterr().out
    m = re.search(r"lower mission\.reference\.max_speed_m_s from 2 to <= ([\d.]+) and lower "
                  r"mission\.reference\.max_acc_m_s2 from 6 to <= ([\d.]+)", out)
    assert m, out
    v, a = float(m.group(1)), float(m.group(2))
    assert a / 6.0 == pytest.approx((v / 2.0) ** 2, rel=0.02)  # accelerations as f^2
    p.write_text(text.replace("max_speed_m_s = 2.0", f"max_speed_m_s = {v}").replace("max_acc_m_s2 = 6.0",
                                                                                       f"max_acc_m_s2 = {a}"))
    assert main(["check", str(p)]) == 0
    out = capsys.readouterr().out
    assert "OK: the mission may fly" in out, out
