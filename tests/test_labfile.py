"""The lab file (app.plumbing.labfile, slung.toml): found in the working folder or the user's
config, read into what the flight code believes, overridden by the mission file and flags, and
a misplaced table or key named with where it belongs."""

import socket
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import SMALLEST_MISSION

from app.plumbing.labfile import find_lab, merge_under, read_lab, source_of
from app.plumbing.net import free_local_port

REPO = Path(__file__).resolve().parents[1]
LAB = """
[vehicle]
mass_kg = 1.6
rotor_thrust_max_n = 9.0
[load]
mass_kg = 0.2
cable_length_m = 0.6
[qtm]
latency_s = 0.008
[link]
prefix = "lab1"
[geofence]
min_m = [-2.0, -2.0, -0.2]
max_m = [2.0, 2.0, 2.5]
[logs]
dir = "LOGS"
"""
MISSION = SMALLEST_MISSION


def test_the_lab_file_stands_for_the_flight_codes_belief_and_the_mission_wins(tmp_path):
    p = tmp_path / "slung.toml"
    p.write_text(LAB)
    lab = read_lab(p)
    assert lab.tables["flight"] == {"vehicle_mass_kg": 1.6, "load_mass_kg": 0.2, "cable_length_m": 0.6}
    assert lab.tables["rotors"] == {"thrust_max_n": 9.0} and lab.tables["mocap"] == {"latency_s": 0.008}
    assert lab.options == {"log_dir": "LOGS"} and lab.tables["link"] == {"prefix": "lab1"}
    own = {"flight": {"cable_length_m": 0.55}, "mission": {"reference": {"kind": "hold"}}}
    data = merge_under(lab, own)
    assert data["flight"] == {"vehicle_mass_kg": 1.6, "load_mass_kg": 0.2, "cable_length_m": 0.55}
    assert data["mission"]["geofence"] == {"min_m": [-2.0, -2.0, -0.2], "max_m": [2.0, 2.0, 2.5]}
    # a mission's own box wins over the lab's
    own2 = {"mission": {"geofence": {"min_m": [-1, -1, 0], "max_m": [1, 1, 1]}}}
    assert merge_under(lab, own2)["mission"]["geofence"]["max_m"] == [1, 1, 1]
    assert source_of("flight.cable_length_m", lab, own) == "mission file"
    assert source_of("flight.vehicle_mass_kg", lab, own) == "lab file [vehicle] mass_kg"
    assert source_of("flight.estimator_jerk_psd", lab, own) == "default"


def test_a_lab_with_a_draught_turns_the_force_estimate_on_for_every_mission(tmp_path):
    from app.core.flight_config import FORCE_ESTIMATE_GAINS
    from sim.scenarios.loader import scenario_from_dict
    from sim.scenarios.runner import flight_config_for

    p = tmp_path / "slung.toml"
    p.write_text("[vehicle]\nforce_estimate = true\nestimate_drag = false\n")
    lab = read_lab(p)
    assert lab.tables["flight"] == {"force_estimate": True, "estimate_drag": False}
    mission = {"mission": {"reference": {"kind": "hold", "position_m": [0, 0, 1.5], "duration_s": 5.0}}}
    cfg = flight_config_for(scenario_from_dict(merge_under(lab, mission)))
    assert {k: getattr(cfg, k) for k in FORCE_ESTIMATE_GAINS} == FORCE_ESTIMATE_GAINS
    assert cfg.drag_estimate is False
    p.write_text("[vehicle]\nforce_estimate = 1\n")
    with pytest.raises(ValueError, match=r"\[vehicle\] force_estimate must be true or false, got 1"):
        read_lab(p)
    # slung check says so
    from sim.scenarios.mission_check import check_mission_file
    (tmp_path / "m.toml").write_text(MISSION)
    p.write_text("[vehicle]\nforce_estimate = true\n")
    assert "horizontal force estimate on" in "\n".join(check_mission_file(tmp_path / "m.toml", lab=read_lab(p)).lines)
    assert "force estimate" not in "\n".join(check_mission_file(tmp_path / "m.toml").lines)
    # a mission file that says otherwise wins
    off = {**mission, "flight": {"force_estimate": False}}
    assert flight_config_for(scenario_from_dict(merge_under(lab, off))).force_estimate_gain == 0.0


def test_misplaced_tables_and_keys_are_named_with_where_they_belong(tmp_path):
    p = tmp_path / "slung.toml"
    for text, needle in (("[mission]\nstart = 'floor'\n", "[mission] does not belong in the lab file: it goes in the "
                                                          "mission file"),
                         ("[flight]\nvehicle_mass_kg = 1.0\n", "the vehicle is [vehicle]"),
                         ("[rotors]\nthrust_max_n = 9.0\n", "[vehicle] rotor_thrust_max_n"),
                         ("[vehicle]\nmass = 1.0\n", "[vehicle] mass is not a lab setting"),
                         ("[vehicle]\nmass_kg = -1.0\n", "[vehicle] mass_kg must be a mass in kilograms, > 0 and at most 30 (an IRIS+ is 1.442, not 1442 g)"),
                         ("[link]\nautopilot_sysid = 300\n", "1..255"),
                         ("[geofence]\nmin_m = [0, 0, 0]\n", "needs both min_m and max_m")):
        p.write_text(text)
        with pytest.raises(ValueError, match=None) as e:
            read_lab(p)
        assert needle in str(e.value), (text, str(e.value))


def test_found_in_the_working_folder_then_the_users_config(tmp_path):
    cwd, home = tmp_path / "cwd", tmp_path / "home"
    (home / ".config" / "slung").mkdir(parents=True)
    cwd.mkdir()
    assert find_lab(cwd=cwd, home=home) is None
    (home / ".config" / "slung" / "slung.toml").write_text("")
    assert find_lab(cwd=cwd, home=home) == home / ".config" / "slung" / "slung.toml"
    (cwd / "slung.toml").write_text("")
    assert find_lab(cwd=cwd, home=home) == cwd / "slung.toml"
    assert find_lab(no_lab=True, cwd=cwd, home=home) is None
    with pytest.raises(ValueError, match="no such file"):
        find_lab(str(tmp_path / "nope.toml"))


def test_check_and_fly_read_the_lab_file_in_the_working_folder(tmp_path):
    (tmp_path / "slung.toml").write_text(LAB.replace("LOGS", str(tmp_path / "lab-logs")))
    (tmp_path / "m.toml").write_text(MISSION)
    env = {"PYTHONPATH": str(REPO), "HOME": str(tmp_path)}
    r = subprocess.run([sys.executable, "-m", "app.cli", "check", "m.toml"], capture_output=True, text=True,
                       timeout=60, cwd=tmp_path, env=env)
    assert r.returncode == 0, r.stderr
    assert "vehicle 1.6 kg, load 0.2 kg, cable 0.6 m" in r.stdout
    assert "figures from: vehicle mass lab file [vehicle] mass_kg" in r.stdout and f"lab file: {tmp_path}" in r.stdout
    r = subprocess.run([sys.executable, "-m", "app.cli", "check", "m.toml", "--no-lab"], capture_output=True,
                       text=True, timeout=60, cwd=tmp_path, env=env)
    assert "vehicle 1.442 kg, load 0.144 kg" in r.stdout and "lab file: none" in r.stdout
    # fly: the lab's load and log folder, no autopilot there: refused, its log where the lab says
    r = subprocess.run([sys.executable, "-m", "app.cli", "fly", "mission", "m.toml", "--yes", "--connect-timeout", "1",
                        "--mavlink", f"udpin://127.0.0.1:{free_local_port(socket.SOCK_DGRAM)}",
                        "--connect", f"tcp/127.0.0.1:{free_local_port()}"],
                       capture_output=True, text=True, timeout=90, cwd=tmp_path, env=env)
    assert r.returncode == 2, r.stderr
    assert "0.2 kg on 0.6 m" in r.stdout and f"{tmp_path}/slung.toml" in r.stdout, r.stdout
    assert len(list((tmp_path / "lab-logs").glob("*.mcap"))) == 1
    # a lab table in a mission file is named as the lab file's
    (tmp_path / "m2.toml").write_text("[qtm]\nlatency_s = 0.01\n" + MISSION)
    r = subprocess.run([sys.executable, "-m", "app.cli", "check", "m2.toml"], capture_output=True, text=True,
                       timeout=60, cwd=tmp_path, env=env)
    assert r.returncode == 2 and "[qtm] belongs in the lab file" in r.stderr, r.stderr


def test_a_lab_files_load_and_force_estimate_are_left_out_of_a_bare_vehicle_mission(tmp_path):
    """The lab file holds the lab's load for every mission that carries it; a bare-vehicle
    mission (what a lab flies first) is not refused for them, and the check does not claim
    them. The same keys in the bare mission's own file are still refused, by name."""
    from sim.scenarios.loader import scenario_from_dict
    from sim.scenarios.mission_check import check_mission_file

    root = Path(__file__).resolve().parents[1]
    bare = root / "sim" / "scenarios" / "examples" / "hover-bare.toml"
    p = tmp_path / "slung.toml"
    p.write_text("[vehicle]\nforce_estimate = true\nmass_kg = 1.5\n[load]\nmass_kg = 0.2\ncable_length_m = 0.6\n")
    lab = read_lab(p)
    mc = check_mission_file(bare, lab=lab)
    text = "\n".join(mc.lines)
    assert not mc.problems and "OK: the mission may fly" in text, text
    assert "no load (a bare vehicle)" in text and "force estimate" not in text and "load mass" not in text
    import tomllib
    own = tomllib.loads(bare.read_text())
    merged = merge_under(lab, own)
    assert not set(merged["flight"]) & {"load_mass_kg", "cable_length_m", "force_estimate"}
    assert scenario_from_dict(merged).flight.vehicle_mass_kg == own["flight"]["vehicle_mass_kg"]  # the mission's wins
    # the lab's load still reaches a mission with the load
    assert merge_under(lab, {"mission": {}})["flight"]["load_mass_kg"] == 0.2
    # written in the bare mission itself: refused, naming the key
    with pytest.raises(ValueError, match=r"flight\.force_estimate does not apply to a bare vehicle"):
        scenario_from_dict(merge_under(lab, {**own, "flight": {**own["flight"], "force_estimate": True}}))
