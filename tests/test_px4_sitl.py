"""The optional real-PX4 tier (marker ``px4_sitl``): ``slung fly`` against a real PX4 SITL with
its SIH simulator, SIH's true pose published as the bridge's mocap frames by
:mod:`sim.bench.sih_truth` (:class:`sim.bench.rig.Px4SihBench`), the bare vehicle (SIH has no load).

Skipped unless ``SLUNG_PX4_SITL`` names the ``px4`` binary of the user's own PX4 SITL (PX4 main
after v1.17.0-beta1 was checked; this project contains and builds no PX4)::

    SLUNG_PX4_SITL=/path/to/bin/px4 pytest -m px4_sitl

Also ``realtime`` (real processes, wall-clock timing): ``make test`` runs them one at a time in
its real-time part when the variable is set, and ``-m "not realtime"`` never starts PX4.

The flights: a hover through the lab's command (``slung bench --autopilot px4-sih``), a circle,
three flights in a row against one PX4 process, and the vision-only lab profile (EKF2 on the
app's vision alone, no GPS, no magnetometer) armed on vision alone; every one with that profile,
the only one ``slung fly``'s pre-flight accepts (a PX4 with its stock parameters is refused
before arming, also tested). Each PX4 runs as a free
instance of 3..9 in a fresh working folder under ``tmp_path`` (its console in ``px4.log``
there); each test is bounded in time and stops every process it started, also on failure.
The figures of each flight (tracking rms and max) are printed (``pytest -s`` or ``-rA``).
"""

from __future__ import annotations

import json
import os
import re
import subprocess
from pathlib import Path

import pytest
from helpers import px4_sitl_marks, alive, started_benches

from sim.bench.rig import SIH_MISSION_DIR, Px4SihBench

PX4 = os.environ.get("SLUNG_PX4_SITL", "")
pytestmark = px4_sitl_marks(PX4)
HOVER = SIH_MISSION_DIR / "hover.toml"
CIRCLE = SIH_MISSION_DIR / "circle.toml"
WAYPOINTS = SIH_MISSION_DIR / "waypoints.toml"
#: One flight, start to landed: 4 s of pre-flight, ~23 s (hover) / ~30 s (circle) of mission.
FLIGHT_TIMEOUT_S = 150.0


def _diagnosis(bench: Px4SihBench) -> str:
    """What a failed flight shows: the app's end, PX4's warnings and errors, the truth's last status."""
    parts = []
    if bench.app is not None:
        parts.append("app:\n" + bench.app.tail(40))
    if bench.px4 is not None:
        warn = [ln for ln in bench.px4.lines if re.search(r"WARN|ERROR|Preflight|Fail|fail|denied|reject", ln)]
        parts.append("px4 (warnings and errors):\n" + "\n".join(f"  px4| {ln}" for ln in warn[-30:]))
        parts.append("px4 (last lines):\n" + bench.px4.tail(15))
    if bench.truth is not None:
        parts.append("truth:\n" + bench.truth.tail(3))
    return "\n".join(parts)


@pytest.fixture
def px4_bench(tmp_path):
    """Make a :class:`Px4SihBench` in ``tmp_path`` and start it; every process it started is
    stopped at the end (and checked gone), whatever the test did."""
    def new(mission: Path | str = HOVER, name: str = "run", **kw) -> Px4SihBench:
        return Px4SihBench(PX4, str(mission), tmp_path / name, **kw)

    yield from started_benches(new, "the PX4 SIH bench", _diagnosis)


def _tracking(log_path) -> dict[str, dict]:
    """The flight log's vehicle tracking error per phase (``slung review``'s table: rms_m, max_m)."""
    from app.flightlog import read_log
    from app.flightlog.review import summarize

    return {row["phase"]: row for row in summarize(read_log(log_path))["vehicle_tracking"]}


def _fly(bench: Px4SihBench, tag: str, timeout_s: float = FLIGHT_TIMEOUT_S) -> dict:
    """Fly the bench's mission once (``slung fly ... --json``) to its end; the summary, with the
    tracking phase's error from the log (``rms_err_m``, ``max_err_m``)."""
    out = bench.run_dir / f"summary-{tag}.json"
    app = bench.start_app(["--json", str(out), "--status-period", "2"])
    try:
        rc = app.proc.wait(timeout_s)
    except subprocess.TimeoutExpired:  # stop it and fail with what it said
        app.stop()
        pytest.fail(f"flight {tag} did not end within {timeout_s:g} s\n{_diagnosis(bench)}")
    app.stop()  # reader joined: every line is in
    if not out.is_file():  # refused before arming: no summary
        print(f"\n[px4_sitl] {tag}: exit {rc}, no flight summary")
        return {"_rc": rc, "completed": False}
    s = json.loads(out.read_text())
    s["_rc"] = rc
    track = _tracking(s["log_path"]).get("track", {})
    s["rms_err_m"], s["max_err_m"] = track.get("rms_m", float("nan")), track.get("max_m", float("nan"))
    print(f"\n[px4_sitl] {tag}: exit {rc}, completed {s.get('completed')}, tracking rms "
          f"{s.get('rms_err_m', float('nan')):.4f} m, max {s.get('max_err_m', float('nan')):.4f} m, "
          f"flight time {s.get('duration_s', float('nan')):.1f} s, failsafes {s.get('failsafes')}")
    return s


def _short_hover(tmp_path: Path, hold_s: float) -> Path:
    text = HOVER.read_text()
    assert text.count("duration_s = 8.0") == 1
    p = tmp_path / f"hover-{hold_s:g}s.toml"
    p.write_text(text.replace("duration_s = 8.0", f"duration_s = {hold_s:.1f}"))
    return p


@pytest.mark.timeout(420)
def test_hover_through_slung_bench_px4_sih(tmp_path, cli_process):
    """The lab's command as it is typed: PX4 started, the truth published, the app flown, all gone."""
    summary = tmp_path / "summary.json"
    p = cli_process("bench", "--autopilot", "px4-sih", "--px4", PX4, "--log-dir", str(tmp_path),
                    f"--fly-arg=--json={summary}", "--fly-arg=--status-period=2", log_name="bench.txt")
    rc = p.wait(300)
    text = p.text()
    pids = [int(x) for x in re.findall(r"(?:px4|truth) pid (\d+)", text)]
    assert len(pids) == 2, text[-4000:]
    assert not alive(pids), "processes left behind"
    run = next(tmp_path.glob("bench-px4-*"))
    px4_log = (run / "px4.log").read_text(errors="replace")
    assert rc == 0 and "mission COMPLETED" in text, text[-4000:] + "\npx4.log:\n" + px4_log[-3000:]
    s = json.loads(summary.read_text())
    track = _tracking(s["log_path"])["track"]
    s["rms_err_m"], s["max_err_m"] = track["rms_m"], track["max_m"]
    print(f"\n[px4_sitl] bench hover: tracking rms {s['rms_err_m']:.4f} m, max {s['max_err_m']:.4f} m; "
          + " ".join(ln for ln in text.splitlines() if ln.startswith("bench: streaming")))
    assert s["completed"] and s["rms_err_m"] < 0.05 and s["max_err_m"] < 0.15, s
    for ph in ("takeoff", "track", "land", "done"):
        assert re.search(rf"\d+\.\d+ s  {ph}\b", text), ph
    assert re.search(r"mocap vehicle\s+tracked", text) and re.search(r"load\s+no load \(a bare vehicle\)", text)
    assert "Startup script returned successfully" in px4_log  # PX4's console is kept
    assert (run / "truth.log").is_file() and len(list(run.glob("*.mcap"))) == 1
    assert (run / "px4").is_dir()  # PX4's working folder of this run (parameters, its own logs)


@pytest.mark.timeout(420)
def test_circle(px4_bench):
    bench = px4_bench(CIRCLE)
    s = _fly(bench, "circle")
    assert s["_rc"] == 0 and s["completed"], _diagnosis(bench)
    # measured on PX4 main after v1.17.0-beta1: rms 2.3 cm, max 4.8 cm (the hover's: 6-9 mm); the
    # circle's 0.26 m/s against SIH's first-order drag (SIH_KDV = 1 N s/m) is what costs the centimetres
    assert s["rms_err_m"] < 0.1 and s["max_err_m"] < 0.2, s


@pytest.mark.timeout(420)
def test_waypoints(px4_bench):
    bench = px4_bench(WAYPOINTS)
    s = _fly(bench, "waypoints")
    assert s["_rc"] == 0 and s["completed"], _diagnosis(bench)
    assert s["rms_err_m"] < 0.05 and s["max_err_m"] < 0.15, s


@pytest.mark.timeout(600)
def test_three_flights_in_a_row_against_one_px4(px4_bench, tmp_path):
    bench = px4_bench(_short_hover(tmp_path, 3.0))
    pid = bench.px4.pid
    for k in (1, 2, 3):
        s = _fly(bench, f"flight-{k}")
        assert s["_rc"] == 0 and s["completed"], f"flight {k}\n{_diagnosis(bench)}"
        assert s["rms_err_m"] < 0.05, (k, s)
        assert bench.px4.proc.poll() is None and bench.px4.pid == pid, "PX4 must outlive every flight"
    assert len(bench.flight_logs()) == 3


@pytest.mark.timeout(300)
def test_stock_px4_is_refused_before_arming(px4_bench):
    """PX4's shipped EKF2 profile (GPS, magnetometer, vision off) is not the lab's: the app says
    which parameters differ and never arms (the reason the rig starts PX4 with the lab profile)."""
    bench = px4_bench(HOVER, profile="stock")
    s = _fly(bench, "stock")
    text = "\n".join(bench.app.lines)
    assert s["_rc"] == 2 and not s.get("completed"), text[-3000:]
    assert "refused before arming" in text and "EKF2_EV_CTRL" in text, text[-3000:]
    assert not any("Armed by external command" in ln for ln in bench.px4.lines)


@pytest.mark.timeout(420)
def test_vision_only_lab_profile_arms_on_vision_alone(px4_bench):
    bench = px4_bench(HOVER, profile="vision-only")
    for name, want in (("EKF2_EV_CTRL", "15"), ("SYS_HAS_GPS", "0"), ("SENS_EN_GPSSIM", "0"), ("EKF2_HGT_REF", "3")):
        r = bench.shell("param", "show", name)
        assert re.search(rf"{name}\s*\[[^\]]*\]\s*:\s*{want}\b", r.stdout), (name, r.stdout, r.stderr)
    s = _fly(bench, "vision-only")
    text = "\n".join(bench.app.lines)
    assert s["_rc"] == 0 and s["completed"], _diagnosis(bench)
    assert re.search(r"armable\s+yes", text), text[-3000:]
    assert s["rms_err_m"] < 0.05, s


@pytest.mark.timeout(300)
def test_ctrl_c_to_slung_bench_lands_and_stops_every_process(tmp_path, cli_process):
    """Ctrl-C once in the air: the app lands PX4 and disarms, the bench stops PX4 and the truth."""
    p = cli_process("bench", "--autopilot", "px4-sih", "--px4", PX4, "--log-dir", str(tmp_path),
                    "--fly-arg=--status-period=1", log_name="bench.txt")
    assert p.wait_for(r"t=\s*\d+\.\d+s takeoff .*IN_AIR", 150), p.text()[-4000:]
    p.interrupt()
    rc = p.wait(150)
    text = p.text()
    pids = [int(x) for x in re.findall(r"(?:px4|truth) pid (\d+)", text)]
    assert len(pids) == 2 and not alive(pids), text[-3000:]
    assert rc == 1 and "Ctrl-C passed to the app" in text, text[-3000:]
    assert re.search(r"\d+\.\d+ s  done\s+(landed|disarmed)", text), text[-3000:]
    px4_log = (next(tmp_path.glob("bench-px4-*")) / "px4.log").read_text(errors="replace")
    assert "Disarmed" in px4_log and "PX4 Exiting" in px4_log, px4_log[-2000:]


@pytest.mark.timeout(600)
def test_a_wrong_vehicle_model_is_refused_or_flown_on_the_measured_hover_thrust(px4_bench, tmp_path):
    """`[flight] vehicle_mass_kg` 10 % off SIH's 1 kg: flown on the measured value within 2 cm;
    10 points beyond the hover-thrust tolerance (+50 % at the tolerance of 40 %): the check on the
    climb lands with both figures and the flight is never completed. One PX4 for both flights.

    On PX4 main after v1.17.0-beta1 the measured k follows the configured mass to 1 % (1.300 +-
    0.010 for 1.3 kg, which the tolerance flies; 1.492 +- 0.010 for 1.5 kg, refused). The refused
    flight goes last: SIH's ground (``sih.cpp`` ``equations_of_motion``) cancels the forces on a
    landed quadrotor but not its attitude, so the vehicle stays at its touchdown tilt (4-5 deg
    after the refusal's landing from the steep climb), which the next flight's pre-flight level
    check (5 deg) refuses."""
    from app.core.hover_thrust import HOVER_THRUST_TOLERANCE_FRAC

    text = _short_hover(tmp_path, 3.0).read_text()
    assert text.count("vehicle_mass_kg = 1.0") == 1
    over = HOVER_THRUST_TOLERANCE_FRAC + 0.1
    heavy, light = tmp_path / "heavy.toml", tmp_path / "light.toml"
    heavy.write_text(text.replace("vehicle_mass_kg = 1.0", f"vehicle_mass_kg = {1.0 + over:.2f}"))
    light.write_text(text.replace("vehicle_mass_kg = 1.0", "vehicle_mass_kg = 1.1"))
    bench = px4_bench(light)
    s = _fly(bench, "mass-10pct")
    assert s["_rc"] == 0 and s["completed"], _diagnosis(bench)
    assert s["rms_err_m"] < 0.02, s
    bench.mission = str(heavy)
    s = _fly(bench, f"mass-{100 * over:.0f}pct")
    out = "\n".join(bench.app.lines)
    assert s["_rc"] == 1 and not s["completed"], _diagnosis(bench)
    assert "measured hover thrust" in out and "configured model gives" in out, out[-3000:]
    assert f"beyond the {100 * HOVER_THRUST_TOLERANCE_FRAC:.0f} % tolerance" in out, out[-3000:]
