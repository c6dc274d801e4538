"""`slung doctor`: the companion computer's readiness table, against the bench's PX4 endpoint
(`slung sim`, real processes, free ports) and with bad input."""

import json
import socket

from helpers import run_cli

from app.commands import doctor as D
from app.plumbing.net import free_local_port


def test_every_requirement_is_a_row_and_the_log_space_is_in_hours(tmp_path):
    rows = D.software_rows()
    names = {r.item for r in rows}
    for req in D._requirements():
        assert any(req.startswith(n) for n in names), req
    assert all(r.status == "ok" for r in rows if r.item not in ("slung", "platform")), rows
    (row,) = D.log_rows(str(tmp_path / "logs" / "not-yet"))
    assert row.status in ("ok", "warn") and "h of flight at 0.9 GB/h" in row.value and str(tmp_path) in row.value


def test_bad_input_is_one_line_exit_2():
    for argv, needle in ((["--timeout", "0"], "--timeout"), (["--connect", "udp/x"], "--connect 'udp/x'"),
                         (["--mavlink", "serial:/dev/ttyS0"], "--mavlink"), (["--qtm", "host:port"], "--qtm")):
        r = run_cli("doctor", *argv, timeout_s=60)
        assert r.returncode == 2 and needle in r.stderr and len(r.stderr.strip().splitlines()) == 1, (argv, r.stderr)


def test_doctor_reads_the_bench_px4s_heartbeat_and_lab_parameters(tmp_path, cli_process):
    port, gcs, qtm = free_local_port(socket.SOCK_DGRAM), free_local_port(socket.SOCK_DGRAM), free_local_port()
    sim = cli_process("sim", "--mavlink-port", str(port), "--gcs-port", str(gcs), "--mavlink-bind",
                      f"127.0.0.1:{free_local_port(socket.SOCK_DGRAM)}", "--mocap", "qtm", "--qtm-port", str(qtm),
                      "--duration", "60")
    assert sim.wait_for(r"slung sim: running", 60), sim.text()
    out = tmp_path / "doctor.json"
    r = run_cli("doctor", "--mavlink", f"udpin://127.0.0.1:{port}", "--qtm", f"127.0.0.1:{qtm}",
                "--connect", f"tcp/127.0.0.1:{free_local_port()}", "--timeout", "3", "--json", str(out), timeout_s=90)
    rows = {(x["group"], x["item"]): x for x in json.loads(out.read_text())["rows"]}
    assert rows[("px4", "heartbeat")]["status"] == "ok", r.stdout
    for name in ("EKF2_EV_CTRL", "EKF2_HGT_REF", "EKF2_GPS_CTRL", "EKF2_MAG_TYPE", "SYS_HAS_MAG", "SYS_HAS_GPS"):
        assert rows[("px4", name)]["status"] == "ok", (name, r.stdout)
    assert rows[("network", "QTM RT port")]["status"] == "ok"
    # nothing listens on the zenoh endpoint given: that row fails, and so does the command
    assert rows[("network", "zenoh router")]["status"] == "FAIL" and r.returncode == 1, r.stdout
    assert "not ready to fly" in r.stdout
    # no PX4 on a port: the heartbeat row fails within the timeout
    r = run_cli("doctor", "--mavlink", f"udpin://127.0.0.1:{free_local_port(socket.SOCK_DGRAM)}", "--timeout", "1",
                timeout_s=60)
    assert r.returncode == 1 and "none on udpin://127.0.0.1:" in r.stdout and "within 1 s" in r.stdout, r.stdout
