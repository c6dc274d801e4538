"""Nonsense on the command line or in a scenario file: the real `slung` CLI as a process.

Every case must end with exit code 2 and exactly one line on stderr that names the bad field
or option and the problem, no traceback, and nothing on stdout: the check comes before the
run (a simulation, a benchmark, the bench vehicle, the bridge) starts.
"""

from __future__ import annotations

import socket
from pathlib import Path

import pytest
from helpers import run_cli

from app.plumbing.net import free_local_port
from sim.scenarios.loader import SCENARIO_DIR

pytestmark = pytest.mark.timeout(120)

HOVER = (SCENARIO_DIR / "hover.toml").read_text()


def _with(tmp: Path, name: str, text: str) -> str:
    p = tmp / name
    p.write_text(text)
    return str(p)


def _file_under_a_file(tmp: Path, name: str) -> str:
    blocker = tmp / "not-a-folder"
    blocker.write_text("")
    return str(blocker / name)


def _sim(*args: str) -> list[str]:
    return ["sim", "--mocap", "none", "--mavlink-bind", "127.0.0.1:0",
            "--mavlink-port", str(free_local_port(socket.SOCK_DGRAM)), *args]


# (id, argv builder (tmp_path, qtm_port) -> argv, substrings the one stderr line must contain)
CASES = [
    ("wind-as-string", lambda t, q: ["simulate", _with(t, "w.toml", HOVER + '\n[wind]\nmean_m_s = "300"\n')],
     ["wind.mean_m_s", "'300'", "not a string"]),
    ("mass-as-string", lambda t, q: ["simulate", _with(t, "m.toml", HOVER + '\n[load]\nmass_kg = "0.2"\n')],
     ["load.mass_kg", "'0.2'", "not a string"]),
    ("sim-param-as-string", lambda t, q: _sim("--param", 'wind.mean_m_s="300"'),
     ["wind.mean_m_s", "not a string"]),
    ("load-5kg", lambda t, q: ["simulate", _with(t, "h.toml", HOVER + "\n[load]\nmass_kg = 5.0\n")],
     ["load.mass_kg = 5 kg", "must be < 1.1", "MPC_THR_HOVER"]),
    ("sim-load-5kg", lambda t, q: _sim("--param", "load.mass_kg=5"),
     ["load.mass_kg = 5 kg", "must be < 1.1"]),
    ("load-1e-300kg", lambda t, q: ["simulate", _with(t, "l.toml", HOVER + "\n[load]\nmass_kg = 1e-300\n")],
     ["mass_kg", ">= 0.001", "1e-300"]),
    ("start-below-floor", lambda t, q: ["simulate", _with(t, "f.toml", HOVER.replace("load_start_m = [0.0, 0.0, 1.5]",
                                                                                     "load_start_m = [0.0, 0.0, -1.0]"))],
     ["scenario.load_start_m", "below the floor"]),
    ("duration-1e308", lambda t, q: ["simulate", _with(t, "d.toml", HOVER.replace("rms_window_s = 10.0",
                                                                                  "rms_window_s = 10.0\nduration_s = 1e308"))],
     ["scenario.duration_s", "<= 3600", "1 h, the longest flight"]),
    ("mission-duration-1e308", lambda t, q: ["simulate", _with(t, "md.toml", HOVER.replace("duration_s = 20.0",
                                                                                          "duration_s = 1e308"))],
     ["tracking phase", "3600 s, 1 h"]),
    # a flight up to 1 h is loadable, but the simulated-time runner stops at 900 s (per-step records)
    ("simulate-duration-1000", lambda t, q: ["simulate", _with(t, "d1.toml", HOVER.replace("rms_window_s = 10.0",
                                                                                         "rms_window_s = 10.0\nduration_s = 1000"))],
     ["scenario.duration_s = 1000 s", "longest run in simulated time (900 s", "per-step records"]),
    ("simulate-mission-1000", lambda t, q: ["simulate", _with(t, "md1.toml", HOVER.replace("duration_s = 20.0",
                                                                                         "duration_s = 1000.0"))],
     ["tracking phase lasts 1000 s", "simulated time (900 s", "up to 3600 s"]),
    ("simulate-option-duration-1000", lambda t, q: ["simulate", "hover", "--duration", "1000"],
     ["--duration = 1000 s", "simulated time (900 s"]),
    ("simulate-seed-negative", lambda t, q: ["simulate", "hover", "--seed", "-1"], ["--seed", "[0, 2^32)", "got -1"]),
    ("montecarlo-mission-1000", lambda t, q: ["montecarlo", _with(t, "mc1.toml", HOVER.replace("duration_s = 20.0",
                                                                                             "duration_s = 1000.0"))],
     ["tracking phase lasts 1000 s", "simulated time (900 s"]),
    ("benchmark-batch-0", lambda t, q: ["benchmark", "sim", "--batch", "0"], ["--batch", "got 0"]),
    ("fly-rt-priority-100", lambda t, q: ["fly", "hover", "--at", "0,0,1", "--duration", "5", "--rt-priority", "100"],
     ["--rt-priority 100", "0..99"]),
    ("bench-rt-priority-negative", lambda t, q: ["bench", "--rt-priority", "-1"], ["--rt-priority -1", "0..99"]),
    ("simulate-json-unwritable", lambda t, q: ["simulate", "hover", "--json", _file_under_a_file(t, "s.json")],
     ["--json", "not a folder"]),
    ("simulate-json-is-a-directory", lambda t, q: ["simulate", "hover", "--json", str(t)], ["--json", "is a directory"]),
    ("paper-out-unwritable", lambda t, q: ["paper", "--out", _file_under_a_file(t, "paper")], ["--out", "not a folder"]),
    ("sim-stats-json-unwritable", lambda t, q: _sim("--stats-json", _file_under_a_file(t, "stats.json")),
     ["--stats-json", "not a folder"]),
    ("benchmark-json-unwritable", lambda t, q: ["benchmark", "sim", "--json", _file_under_a_file(t, "b.json")],
     ["--json", "not a folder"]),
    ("montecarlo-json-unwritable", lambda t, q: ["montecarlo", "hover", "--json", _file_under_a_file(t, "mc.json")],
     ["--json", "not a folder"]),
    ("scenario-is-a-directory", lambda t, q: ["simulate", str(t)], ["is a folder"]),
    ("scenario-is-binary", lambda t, q: ["simulate", str(_binary(t))], ["garbage.toml", "not a text"]),
    ("check-mission-is-binary", lambda t, q: ["check", str(_binary(t))], ["garbage.toml", "not a text", "byte 0x80"]),
    ("fly-mission-is-binary", lambda t, q: ["fly", "mission", str(_binary(t))], ["garbage.toml", "not a text"]),
    ("sim-duration-negative", lambda t, q: _sim("--duration", "-5"), ["--duration", ">= 0", "-5"]),
    ("simulate-abort-at-nan", lambda t, q: ["simulate", "hover", "--abort-at", "nan"], ["--abort-at", "finite", "nan"]),
    ("bridge-protocol-version-refused",
     lambda t, q: ["bridge", "--qtm", f"127.0.0.1:{q}", "--body", "vehicle=quad", "--protocol-version", "9.99",
                   "--listen", f"tcp/127.0.0.1:{free_local_port()}", "--quiet", "--connect-timeout", "10"],
     ["9.99", "Version NOT supported", "--protocol-version"]),
]


def _binary(t: Path) -> Path:
    p = t / "garbage.toml"
    p.write_bytes(bytes(range(128, 256)) * 4)
    return p


@pytest.fixture(scope="module")
def qtm_port():
    """The project's QTM-protocol server (answers "Version NOT supported" to 9.99)."""
    from sim.bench.qtm.server import QtmServer

    with QtmServer(["quad"], ["ball"], port=0) as srv:
        yield srv.port


@pytest.mark.parametrize("build, needles", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_input_exits_2_with_one_line_naming_the_problem(tmp_path, qtm_port, build, needles):
    argv = build(tmp_path, qtm_port)
    r = run_cli(*argv, timeout_s=90)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2, (r.returncode, r.stdout[-500:], r.stderr[-2000:])
    assert "Traceback" not in r.stderr
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith(f"slung {argv[0]}: "), lines[0]
    for needle in needles:
        assert needle in lines[0], f"{needle!r} not in {lines[0]!r}"
    assert r.stdout == ""  # refused before anything ran
