"""`slung fly` before any connection: arguments, the mission it builds (the scenario format's
[mission] table, not a second format), the pre-flight table's mission rows, the confirmation
rule, the status line and exit code 2 with one line naming the bad argument."""

from __future__ import annotations

import argparse
import re
import io
import math
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from app.commands import fly
from app.core.mission import mission_from_dict
from sim.scenarios.loader import load_scenario

REPO = Path(__file__).resolve().parents[1]


def _plan(*argv):
    p = argparse.ArgumentParser(prog="slung fly")
    fly.add_arguments(p)
    return fly.build_plan(p.parse_args(list(argv)))


def _same_reference(a, b, t_end_s):
    for t in np.linspace(0.0, t_end_s, 37):
        sa, sb = a.sample(float(t)), b.sample(float(t))
        for x, y in zip((sa.pos_m, sa.vel_m_s, sa.acc_m_s2, sa.jerk_m_s3, sa.snap_m_s4),
                        (sb.pos_m, sb.vel_m_s, sb.acc_m_s2, sb.jerk_m_s3, sb.snap_m_s4), strict=True):
            np.testing.assert_allclose(x, y, rtol=0, atol=1e-12)


def test_circle_flags_build_the_mission_table_a_file_would():
    plan = _plan("circle", "--center", "0.3,0,1", "--radius", "0.5", "--period", "12", "--laps", "2")
    m = plan.mission
    ref = mission_from_dict({"reference": {"kind": "circle", "center_m": [0.3, 0.0, 1.0], "radius_m": 0.5,
                                           "rev_per_s": 1 / 12, "duration_s": 24.0}})
    assert m.reference_kind == "circle" and m.start == "floor" and m.land_after
    assert m.track_duration_s == pytest.approx(24.0, abs=1e-12)
    _same_reference(m.reference, ref.reference, 24.0)
    # one lap per period: the reference returns to its start after 12 s
    np.testing.assert_allclose(m.reference.sample(12.0).pos_m, m.reference.sample(0.0).pos_m, atol=1e-12)
    assert plan.rate_hz == 250.0 and plan.mavlink_url == fly.DEFAULT_MAVLINK_URL
    assert plan.zenoh.connect == ("tcp/127.0.0.1:7447",) and plan.prefix == "slung"


def test_hover_with_a_config_keeps_the_configs_mission_settings_and_model():
    plan = _plan("hover", "--at", "0.3,0,1.2", "--duration", "5", "--config", "bench", "--rate", "200",
                 "--mavlink", "udpin://127.0.0.1:14999", "--connect", "tcp/127.0.0.1:7999", "--prefix", "lab")
    bench = load_scenario("bench")
    m = plan.mission
    assert m.reference_kind == "hold" and m.track_duration_s == 5.0
    np.testing.assert_allclose(m.reference.sample(3.0).pos_m, [0.3, 0.0, 1.2], atol=0)
    assert m.setdown_xy_m == bench.mission.setdown_xy_m == (0.3, 0.0)
    assert plan.scenario.sim == bench.sim   # the config's plant tables (thrust model, masses)
    assert (plan.rate_hz, plan.mavlink_url, plan.zenoh.connect, plan.prefix) == (
        200.0, "udpin://127.0.0.1:14999", ("tcp/127.0.0.1:7999",), "lab")


def test_mission_and_waypoint_files_are_the_scenario_format():
    plan = _plan("mission", "bench")
    _same_reference(plan.mission.reference, load_scenario("bench").mission.reference, 12.0)
    wp = _plan("waypoints", str(REPO / "sim" / "scenarios" / "waypoints.toml"))
    ref = load_scenario("waypoints").mission
    assert wp.mission.reference_kind == "waypoints" and wp.mission.start == ref.start
    _same_reference(wp.mission.reference, ref.reference, ref.track_duration_s)
    # start and set-down flags override the file
    hanging = _plan("hover", "--at", "0,0,1.5", "--duration", "3", "--start", "hanging")
    assert hanging.mission.start == "hanging" and not hanging.mission.land_after
    sd = _plan("hover", "--at", "0,0,1.5", "--duration", "3", "--setdown", "0.5,-0.25")
    assert sd.mission.setdown_xy_m == (0.5, -0.25)


def test_mission_rows_report_feasibility_and_refuse_an_infeasible_mission():
    ok = fly.mission_checks(_plan("mission", "bench"))
    assert fly.report_passes(ok)
    assert [r.ok for r in ok if r.group == "feasibility"] == [True]
    table = fly.format_table(ok)
    lines = table.splitlines()
    assert lines[0].split() == ["check", "item", "value", "status", "note"]
    assert any("circle r 0.50 m" in ln for ln in lines) and any("geofence" in ln for ln in lines)
    # columns aligned: every row's value starts where the header's does
    col = lines[0].index("value")
    assert all(ln[col - 2:col] == "  " for ln in lines[2:])
    bad = fly.mission_checks(_plan("hover", "--at", "2.95,0,1", "--duration", "5"))
    assert not fly.report_passes(bad)
    fails = [r for r in bad if r.ok is False]
    assert fails and all("geofence" in r.note for r in fails)
    assert "FAIL" in fly.format_table(bad)


def test_the_report_says_when_the_force_estimate_is_flown(capsys):
    on = fly.mission_checks(_plan("mission", "gust"))  # the gust scenario turns it on
    assert [r.value.split(":")[0] for r in on if r.item == "force estimate"] == ["on"]
    assert not [r for r in fly.mission_checks(_plan("mission", "bench")) if r.item == "force estimate"]
    # a cascade does not fly it: `slung check --controller baseline` does not say it is on
    from app.cli import main

    assert main(["check", "gust", "--controller", "baseline"]) == 0
    out = capsys.readouterr().out
    assert "controller baseline" in out and "force estimate" not in out
    assert main(["check", "gust"]) == 0
    assert "horizontal force estimate on" in capsys.readouterr().out


def test_an_oscillation_band_beyond_the_flown_rate_is_refused(tmp_path):
    src = (Path(__file__).resolve().parents[1] / "sim" / "scenarios" / "liftoff.toml").read_text()
    f = tmp_path / "band.toml"
    f.write_text(src + "\n[flight.watchdog]\noscillation_band_hz = [0.5, 80.0]\n")
    assert _plan("mission", str(f)).rate_hz == 250.0  # within 125 Hz: flown
    with pytest.raises(fly.BadInput, match=r"upper edge 80 Hz is above half the control rate --rate 100 Hz"):
        _plan("mission", str(f), "--rate", "100")


def test_the_report_says_when_the_health_watchdog_is_off(tmp_path):
    src = (Path(__file__).resolve().parents[1] / "sim" / "scenarios" / "liftoff.toml").read_text()
    f = tmp_path / "wd_off.toml"
    f.write_text(src + "\n[flight.watchdog]\nenabled = false\n")
    rows = [r for r in fly.mission_checks(_plan("mission", str(f))) if r.item == "health watchdog"]
    assert len(rows) == 1 and rows[0].value.startswith("OFF ([flight.watchdog] enabled = false)")
    assert "not acted on" in rows[0].value
    assert not [r for r in fly.mission_checks(_plan("mission", "liftoff")) if r.item == "health watchdog"]
    from sim.scenarios.mission_check import check_mission_file

    text = "\n".join(check_mission_file(f).lines)
    assert "health watchdog OFF ([flight.watchdog] enabled = false)" in text
    assert "health watchdog" not in "\n".join(check_mission_file(Path(__file__).resolve().parents[1] / "sim" /
                                                                  "scenarios" / "liftoff.toml").lines)


def test_infeasible_mission_is_refused_before_any_connection():
    out = subprocess.run([sys.executable, "-m", "app.cli", "fly", "circle", "--center", "0,0,1", "--radius", "2.95",
                          "--period", "10", "--yes", "--mavlink", "udpin://127.0.0.1:9"],
                         cwd=REPO, capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert "refused before arming" in out.stderr and "FAIL" in out.stdout
    assert "connecting" not in out.stdout


@pytest.mark.parametrize("argv, named", [
    (["hover", "--at", "1,2", "--duration", "3"], "--at"),
    (["hover", "--at", "0,0,nan", "--duration", "3"], "--at"),
    (["hover", "--at", "0,0,1", "--duration", "-3"], "--duration"),
    (["hover", "--duration", "3"], "--at"),
    (["circle", "--center", "0,0,1", "--radius", "0.5", "--period", "x"], "--period"),
    (["circle", "--center", "0,0,1", "--radius", "0", "--period", "10"], "--radius"),
    (["circle", "--center", "0,0,1", "--radius", "0.5", "--period", "10", "--laps", "inf"], "--laps"),
    (["waypoints", "sim/scenarios/hover.toml"], "mission.reference.kind"),
    (["waypoints", "no/such/file.toml"], "no/such/file.toml"),
    (["mission", "nope"], "'nope'"),
    (["hover", "--at", "0,0,1", "--duration", "3", "--rate", "50"], "--rate"),
    (["hover", "--at", "0,0,1", "--duration", "3", "--connect", "nowhere"], "nowhere"),
    (["hover", "--at", "0,0,1", "--duration", "3", "--mavlink", "14540"], "--mavlink"),
    (["hover", "--at", "0,0,1", "--duration", "3", "--setdown", "1"], "--setdown"),
    (["hover", "--at", "0,0,1", "--duration", "3", "--live-port", "0"], "--live-port"),
    (["hover", "--at", "0,0,1", "--duration", "3", "--config", "bench", "--start", "sideways"], "--start"),
    (["orbit"], "orbit"),
])
def test_bad_arguments_exit_2_with_one_line_naming_them(argv, named):
    out = subprocess.run([sys.executable, "-m", "app.cli", "fly", *argv], cwd=REPO, capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 2, (out.stdout, out.stderr)
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and named in lines[0], out.stderr
    assert "Traceback" not in out.stderr and out.stdout == ""


def test_bad_field_in_a_config_file_is_named(tmp_path):
    f = tmp_path / "lab.toml"
    f.write_text("[flight]\nload_mass_kg = -0.1\n[mission.geofence]\nmax_m = [3, 3, 3]\n")
    out = subprocess.run([sys.executable, "-m", "app.cli", "fly", "hover", "--at", "0,0,1", "--duration", "3",
                          "--config", str(f)], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert "lab.toml" in out.stderr and "flight.load_mass_kg" in out.stderr


class _Tty(io.StringIO):
    def isatty(self):
        return True


def test_confirmation_needs_a_terminal_and_an_explicit_yes():
    assert fly.confirm("Fly?", yes=True, stdin=io.StringIO(""))[0]
    go, why = fly.confirm("Fly?", yes=False, stdin=io.StringIO("yes\n"))   # a pipe, not a terminal
    assert not go and "--yes" in why
    out = io.StringIO()
    assert fly.confirm("Fly?", yes=False, stdin=_Tty("yes\n"), stdout=out)[0]
    assert "Fly?" in out.getvalue()
    for answer in ("y\n", "no\n", "\n", ""):
        go, why = fly.confirm("Fly?", yes=False, stdin=_Tty(answer), stdout=io.StringIO())
        assert not go and "not armed" in why


def test_status_line_shows_every_field_with_units():
    line = fly.format_status({"t_s": 12.5, "phase": "track", "load_err_m": 0.0123, "tension_n": 1.41,
                              "b_hat_n": 0.102, "setpoint_rate_hz": 250.0, "mocap_rate_hz": 199.6,
                              "mocap_age_ms": 7.4, "link": "armed OFFBOARD"})
    for part in ("12.50s", "track", "err=0.012m", "T=1.41N", "b_hat=+0.102N", "sp=250Hz", "mocap=200Hz",
                 "age=7.4ms", "link=armed OFFBOARD"):
        assert part in line, (part, line)
    missing = fly.format_status({"phase": "preflight", "load_err_m": math.nan})
    assert "err=-m" in missing and "T=-N" in missing
    # progress through the mission: the time in the phase, in tracking of the mission's time
    assert "track           4.2/12.0s err=" in fly.format_status({"phase": "track", "phase_s": 4.23, "track_s": 12.0})
    assert "settle          1.5s err=" in fly.format_status({"phase": "settle", "phase_s": 1.46, "track_s": 12.0})


class _KillApp:
    """The two FlightApp methods the terminal's kill protocol calls, recorded."""

    def __init__(self):
        self.requested = 0
        self.confirmed: list[str] = []

    def request_kill(self):
        self.requested += 1
        return f"c0de{self.requested}"

    def confirm_kill(self, code):
        self.confirmed.append(code)
        return code == f"c0de{self.requested}"


def test_emergency_kill_from_the_terminal_needs_the_one_time_code(monkeypatch, capsys):
    app = _KillApp()
    status = fly._StatusPrinter(0.0, io.StringIO())
    k = fly._KillInput(app, status)
    feed = iter(["kill\n", "c0de0\n", "kill\n", "c0de2\n", "hello\n"])
    monkeypatch.setattr(sys, "stdin", io.StringIO("".join(feed)))
    for _ in range(5):
        k.on_line()
    err = capsys.readouterr().err
    # the first code is mistyped: no kill; the second request's code confirms
    assert app.requested == 2 and app.confirmed == ["c0de2"]
    assert "type c0de1" in err and "NOT confirmed" in err and "EMERGENCY KILL confirmed" in err
    assert "'hello' ignored" in err


def test_an_unwritable_log_folder_is_one_line_exit_2_before_anything_is_sent(tmp_path):
    """A flight without its log is not flown: the folder is checked before the vehicle is
    contacted (here a path under a regular file; a read-only disk fails the same way)."""
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    r = subprocess.run([sys.executable, "-m", "app.cli", "fly", "mission", "hover", "--log-dir", str(blocker / "logs"),
                        "--mavlink", "udpin://127.0.0.1:9", "--connect", "tcp/127.0.0.1:9", "--yes"],
                       capture_output=True, text=True, timeout=60, cwd=REPO)
    assert r.returncode == 2, r.stderr
    assert "cannot write the flight log" in r.stderr and "--log-dir" in r.stderr and "Traceback" not in r.stderr
    assert "nothing was sent to the vehicle" in r.stderr


def test_a_folder_given_as_the_mission_file_is_named_as_a_folder(tmp_path):
    r = subprocess.run([sys.executable, "-m", "app.cli", "fly", "mission", str(tmp_path), "--yes"],
                       capture_output=True, text=True, timeout=60, cwd=REPO)
    assert r.returncode == 2 and "is a folder, not a .toml file" in r.stderr, r.stderr


def test_a_folder_named_like_a_built_in_scenario_does_not_hide_it(tmp_path):
    (tmp_path / "bench").mkdir()  # what `slung fly --log-dir bench` leaves in the working folder
    for argv in (["check", "bench"], ["check", "hover"]):
        (tmp_path / argv[1]).mkdir(exist_ok=True)
        r = subprocess.run([sys.executable, "-m", "app.cli", *argv], capture_output=True, text=True, timeout=120,
                           cwd=tmp_path, env={**os.environ, "PYTHONPATH": str(REPO)})
        assert r.returncode == 0, r.stderr
    assert "mission bench:" in subprocess.run([sys.executable, "-m", "app.cli", "check", "bench"], capture_output=True,
                                          text=True, timeout=120, cwd=tmp_path,
                                          env={**os.environ, "PYTHONPATH": str(REPO)}).stdout
    # a path to the folder is still a folder
    r = subprocess.run([sys.executable, "-m", "app.cli", "check", "./bench/"], capture_output=True, text=True,
                       timeout=60, cwd=tmp_path, env={**os.environ, "PYTHONPATH": str(REPO)})
    assert r.returncode == 2 and "is a folder" in r.stderr, r.stderr


def test_bench_refuses_a_bad_fly_arg_before_starting_anything(tmp_path):
    r = subprocess.run([sys.executable, "-m", "app.cli", "bench", "--fly-arg=--rate=5000", "--log-dir", str(tmp_path)],
                       capture_output=True, text=True, timeout=60, cwd=REPO)
    assert r.returncode == 2 and "--fly-arg: --rate 5000: must be within 100..500 Hz" in r.stderr, r.stderr
    assert list(tmp_path.iterdir()) == []  # no run folder: no simulator, no bridge was started


def test_a_refused_attempt_says_what_it_waits_for_and_its_log_holds_the_refusal(tmp_path):
    from app.flightlog.reader import read_log
    from app.plumbing.net import free_local_port

    logs = tmp_path / "logs"
    r = subprocess.run([sys.executable, "-m", "app.cli", "fly", "hover", "--at", "0,0,1", "--duration", "5",
                        "--log-dir", str(logs), "--mavlink", f"udpin://127.0.0.1:{free_local_port(socket.SOCK_DGRAM)}",
                        "--connect", f"tcp/127.0.0.1:{free_local_port()}", "--connect-timeout", "4", "--yes"],
                       capture_output=True, text=True, timeout=90, cwd=REPO)
    assert r.returncode == 2, r.stderr
    # the countdown from the 4 s timeout (its first line 4 s, or less on a busy machine)
    assert re.search(r"slung fly: waiting for the autopilot on udpin://127\.0\.0\.1:\d+: [1-4] s left", r.stderr), \
        r.stderr
    assert "no autopilot seen" in r.stderr and "within 4 s" in r.stderr
    (log,) = logs.glob("*.mcap")
    ev = [(e["kind"], e["severity"], e["text"]) for e in read_log(log).events]
    assert ("preflight", "error", next(t for k, s, t in ev if t.startswith("refused before arming"))) in ev
    assert any(t.startswith("link: no autopilot seen") for _, _, t in ev), ev
    assert subprocess.run([sys.executable, "-m", "app.cli", "fly", "hover", "--at", "0,0,1", "--connect-timeout", "0.1",
                           "--yes"], capture_output=True, text=True, timeout=60, cwd=REPO).returncode == 2
