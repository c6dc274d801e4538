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
from sim.closed_loop import flight_config_for, run_scenario
from sim.mission_check import check_mission_file, mission_problems
from sim.scenarios import SCENARIO_DIR, load_scenario

REPO = Path(__file__).resolve().parents[1]
EXAMPLES = SCENARIO_DIR / "examples"
CIRCLE = (EXAMPLES / "circle.toml").read_text()
HOVER = (EXAMPLES / "hover.toml").read_text()


def _edit(text: str, old: str, new: str) -> str:
    assert old in text, old
    return text.replace(old, new, 1)


#: (name, mission text, expected line, where it is printed)
BROKEN = [
    ("negative radius", _edit(CIRCLE, "radius_m = 0.5", "radius_m = -0.5"),
     "slung check: bad.toml: mission.reference.radius_m must be > 0.0, got -0.5", "err"),
    ("unknown mission field", _edit(CIRCLE, 'start = "hanging"', 'start = "hanging"\nspeed = 3'),
     "slung check: bad.toml: mission: unknown field(s) speed (allowed: floor_z_m, geofence, land_after, max_tilt_deg, "
     "profile, reference, setdown_xy_m, start)", "err"),
    ("quoted number", _edit(CIRCLE, "radius_m = 0.5", 'radius_m = "0.5"'),
     "slung check: bad.toml: mission.reference.radius_m must be a number, got '0.5'", "err"),
    ("zero law time scale", _edit(HOVER, "di_time_s = 0.35", "di_time_s = 0"),
     "slung check: bad.toml: flight.gains.di_time_s must be > 0, got 0", "err"),
    ("tilt limit out of range", _edit(HOVER, "tilt_max_deg = 35.0", "tilt_max_deg = 95.0"),
     "slung check: bad.toml: flight.limits.tilt_max_deg must be within (0, 90), got 95", "err"),
    ("battery reserve above 100 %", _edit(HOVER, "reserve_pct = 30", "reserve_pct = 120"),
     "slung check: bad.toml: battery.reserve_pct must be within 0..100 %, got 120", "err"),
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
    ("battery too small", _edit(HOVER, "capacity_mah = 5100", "capacity_mah = 100"),
     "refused: flight time 45 s exceeds the battery's 22 s (100 mAh from 100 % to the 30 % reserve at 11.7 A)", "out"),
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


@pytest.mark.parametrize("name", ["hover", "waypoints", "circle"])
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
                                      ("circle", "hover after the mission")])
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
        "slung check: bad.toml: battery.reserve_pct must be within 0..100 %, got 120",
        "slung check: bad.toml: flight.gains.di_time_s must be > 0, got -1",
        "slung check: bad.toml: mission.reference.position_m must be a list of 3 numbers, got [0.3, 0.0]",
        "slung check: bad.toml: mission.geofence.min_m[1] = -2 must be < max_m[1] = -3",
    ])


def test_waypoint_leg_speeds():
    sc = load_scenario(EXAMPLES / "waypoints.toml")
    ref = sc.mission.reference
    assert ref.leg_speeds_m_s == [0.4, 0.2, 0.4]
    for (t0, dur), v in zip(ref.leg_times_s, ref.leg_speeds_m_s):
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
