"""The fault campaign: its injectors (no processes), its verdicts, and a short CI subset on the
real bench (`slung sim`, `slung bridge`, `slung fly` as processes; the faults injected at the
simulator's QTM stream and on the MAVLink path), bounded to about two minutes."""

from __future__ import annotations

from itertools import pairwise
import json
import math
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from app.benchmarks import fault_campaign as campaign
from slung_wire.mocap_types import ROLE_LOAD, ROLE_VEHICLE, BodySample, MocapFrame
from app.core.mission import Geofence
from sim.bench.faults import Fault, FaultControl, FaultInjector, parse_command, send_fault
from sim.bench.relays import TcpRelay, UdpRelay
from helpers import floor_mission_toml

#: real-time: the relays (wall-clock timeouts), the control socket and the CI subset on the bench;
#: the injectors, the verdicts and the command's refusals run with the simulated-time tests
realtime = pytest.mark.realtime

REPO = Path(__file__).resolve().parents[1]
#: see tests/test_soak.py: a machine this busy cannot fly the real-time bench reliably
SWAMPED_LOAD_PER_CORE = 2.0

SHORT_MISSION = floor_mission_toml(
    "faults CI: lift-off, 6 s hold at 1 m, set-down, land",
    """
kind = "hold"
position_m = [0.3, 0.0, 1.0]
duration_s = 6.0
""")


class _FakeSim:
    """Only the packed parameter vector and armed flag the injector touches."""

    def __init__(self):
        from sim.physics.packing import PI_B0, PI_WIND, pack_params
        from sim.physics.params import SimParams

        self._prm = pack_params(SimParams.default(), 0)
        self.armed = True
        self.PI_B0, self.PI_WIND = PI_B0, PI_WIND


class _State:
    def __init__(self, t):
        self.t_s = t
        self.vehicle_pos_m = np.array([0.0, 0.0, 1.5])
        self.load_pos_m = np.array([0.0, 0.0, 1.0])
        self.load_on_ground = False


def _frame(n: int, t_us: int) -> MocapFrame:
    return MocapFrame(n, t_us, 0, (BodySample(ROLE_VEHICLE, (1.0, 2.0, 1.5), (1.0, 0.0, 0.0, 0.0), 0.5, True),
                                   BodySample(ROLE_LOAD, (1.0, 2.0, 1.0), (1.0, 0.0, 0.0, 0.0), 0.5, True)))


def _stream(inj: FaultInjector, faults: list[Fault], n: int = 60, start_at: int = 10) -> list[MocapFrame]:
    out: list[MocapFrame] = []
    sink = inj.wrap_sink(out.append)
    for k in range(n):
        if k == start_at:
            for f in faults:
                inj.command(f)
        sink(_frame(k + 1, k * 5000))      # 200 Hz
    return out


def test_parse_command_names_the_bad_field():
    f = parse_command(json.dumps({"fault": "occlude_load", "duration_s": 0.5}).encode())
    assert (f.kind, f.duration_s, f.value) == ("occlude_load", 0.5, 0.0)
    for bad, word in ((b"not json", "JSON"), (b"[1]", "JSON"), (b'{"fault": "nope"}', "fault"),
                      (b'{"fault": "gust", "duration_s": -1}', "duration_s"),
                      (b'{"fault": "gust", "value": "3"}', "value"),
                      (b'{"fault": "gust", "value": 1e9}', "value")):
        with pytest.raises(ValueError, match=word):
            parse_command(bad)


def test_occlusion_window_runs_on_capture_time():
    out = _stream(FaultInjector(_FakeSim()), [Fault("occlude_load", 0.1)])
    lost = [f.frame_number for f in out if not f.body(ROLE_LOAD).tracked]
    assert lost == list(range(11, 31))            # 20 frames of 5 ms from the frame after the command
    assert all(f.body(ROLE_VEHICLE).tracked for f in out)
    assert all(math.isnan(f.body(ROLE_LOAD).pos_world_m[0]) for f in out if f.frame_number in lost)


def test_duplicate_reorder_and_marker_swap():
    out = _stream(FaultInjector(_FakeSim()), [Fault("duplicate", 0.05)])
    nums = [f.frame_number for f in out]
    assert len(nums) == 70 and nums.count(11) == 2 and nums.count(20) == 2 and nums.count(21) == 1
    out = _stream(FaultInjector(_FakeSim()), [Fault("reorder", 0.05)])
    nums = [f.frame_number for f in out]
    assert sorted(nums) == list(range(1, 61))    # nothing lost
    assert nums[10:14] == [12, 11, 14, 13]        # swapped in pairs
    assert sum(1 for a, b in pairwise(nums) if b < a) == 5
    out = _stream(FaultInjector(_FakeSim()), [Fault("marker_swap", 0.0, 2.0)])
    xs = [f.body(ROLE_VEHICLE).pos_world_m[0] for f in out]
    assert xs[10] == pytest.approx(3.0) and sum(1 for x in xs if x != 1.0) == 1


def test_swapped_labels_and_a_frozen_stream():
    def frame(n, t_us):  # a vehicle that moves 1 mm a frame
        return MocapFrame(n, t_us, 0, (BodySample(ROLE_VEHICLE, (1.0, 2.0, 1.5 + 1e-3 * n), (1.0, 0.0, 0.0, 0.0), 0.5, True),
                                       BodySample(ROLE_LOAD, (1.0, 2.0, 1.0 + 1e-3 * n), (math.nan,) * 4, 0.4, True)))

    def stream(f):
        inj, out = FaultInjector(_FakeSim()), []
        sink = inj.wrap_sink(out.append)
        for k in range(60):
            if k == 10:
                inj.command(f)
            sink(frame(k + 1, k * 5000))
        return out

    out = stream(Fault("swap_labels", 0.05))
    swapped = [f.frame_number for f in out if f.body(ROLE_VEHICLE).pos_world_m[2] < f.body(ROLE_LOAD).pos_world_m[2]]
    assert swapped == list(range(11, 21))  # 10 frames of 5 ms
    f = next(f for f in out if f.frame_number == 11)
    assert f.body(ROLE_VEHICLE).pos_world_m == pytest.approx((1.0, 2.0, 1.011)) and f.body(ROLE_LOAD).quat_wxyz[0] == 1.0
    assert math.isnan(f.body(ROLE_VEHICLE).quat_wxyz[0])
    out = stream(Fault("freeze", 0.05))
    assert [f.frame_number for f in out] == list(range(1, 61))  # new numbers and stamps
    frozen = [f.frame_number for f in out if f.body(ROLE_VEHICLE).pos_world_m[2] == pytest.approx(1.511)]
    assert frozen == list(range(11, 21))
    assert out[20].body(ROLE_VEHICLE).pos_world_m[2] == pytest.approx(1.521)


def test_plant_faults_change_the_simulators_parameters_and_the_truth_track():
    sim = _FakeSim()
    b0 = float(sim._prm[sim.PI_B0])
    inj = FaultInjector(sim, track_period_s=0.05)
    inj.on_tick(_State(0.0))
    inj.command(Fault("thrust_step", 0.0, 0.5))
    inj.command(Fault("gust", 1.0, 3.0))
    inj.command(Fault("battery_sag", 2.0, 0.4))
    inj.on_tick(_State(1.0))
    assert sim._prm[sim.PI_B0] == pytest.approx(b0 + 0.5)
    assert sim._prm[sim.PI_WIND] == pytest.approx(3.0)
    inj.on_tick(_State(2.0))        # sag half way, gust over
    assert sim._prm[sim.PI_B0] == pytest.approx(b0 + 0.5 - 0.2)
    assert sim._prm[sim.PI_WIND] == pytest.approx(0.0)
    inj.on_tick(_State(5.0))
    assert sim._prm[sim.PI_B0] == pytest.approx(b0 + 0.5 - 0.4)
    fig = inj.figures()
    assert [a["fault"] for a in fig["applied"]] == ["thrust_step", "gust", "battery_sag"]
    assert [r[0] for r in fig["truth"]] == [0.0, 1.0, 2.0, 5.0] and len(fig["truth_columns"]) == len(fig["truth"][0])


@realtime
def test_fault_control_socket_answers():
    inj = FaultInjector(_FakeSim())
    ctl = FaultControl(inj).start()
    try:
        assert send_fault(ctl.port, "gust", 1.0, 2.0)["ok"] is True
        r = send_fault(ctl.port, "bogus")
        assert r["ok"] is False and "bogus" in r["error"]
    finally:
        ctl.stop()
    assert [a["fault"] for a in inj.figures()["applied"]] == ["gust"]


@realtime
def test_relays_drop_and_cut():
    # UDP: 50 % loss drops about half; cut drops all
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.settimeout(0.3)
    r = UdpRelay(sink.getsockname()[1], seed=1)
    src = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        def burst(n):
            got = 0
            for i in range(n):
                src.sendto(b"x%d" % i, ("127.0.0.1", r.port))
            try:
                while True:
                    sink.recvfrom(100)
                    got += 1
            except TimeoutError:
                pass
            return got
        assert burst(50) == 50
        r.loss = 0.5
        assert 10 <= burst(200) <= 190
        r.loss = 0.0
        r.cut.set()
        assert burst(20) == 0
    finally:
        r.close()
        src.close()
        sink.close()
    # TCP: bytes flow, stop while cut, flow again after
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    t = TcpRelay(srv.getsockname())
    c = socket.create_connection(("127.0.0.1", t.port), timeout=2)
    a, _ = srv.accept()
    a.settimeout(0.5)
    try:
        c.sendall(b"hello")
        assert a.recv(10) == b"hello"
        t.cut.set()
        time.sleep(0.15)
        c.sendall(b"later")
        with pytest.raises(socket.timeout):
            a.recv(10)
        t.cut.clear()
        assert a.recv(10) == b"later"
    finally:
        for s in (c, a, srv):
            s.close()
        t.close()


def test_touchdowns_and_verdicts_from_the_truth():
    floor, air = True, False
    row = lambda t, on, armed=True, x=0.0: [t, x, 0, 1, x, 0, 0 if on else 0.5, on, armed]
    # lifted once and set down once: fine; a dip in between: two touchdowns
    once = [row(i * 0.05, floor) for i in range(10)] + [row(0.5 + i * 0.05, air) for i in range(40)] + \
           [row(2.5 + i * 0.05, floor, armed=False) for i in range(10)]
    assert campaign._touchdowns(once) == (1, 1)
    dip = once[:30] + [row(1.6 + i * 0.05, floor) for i in range(6)] + once[30:]
    assert campaign._touchdowns(dip) == (2, 2)
    case = campaign.BY_NAME["vehicle_lost_1s"]
    gf = Geofence()
    v = campaign.evaluate(case, rc=1, log_path=None, stats={"faults": {"truth": dip}}, geofence=gf, kill_ns=None, notes=[])
    assert not v["passed"] and any("floor" in p for p in v["problems"]) and any("log" in p for p in v["problems"])
    out = [row(0, floor, x=3.5)] + once[1:]
    v = campaign.evaluate(case, rc=1, log_path=None, stats={"faults": {"truth": out}}, geofence=gf, kill_ns=None, notes=[])
    assert any("geofence" in p for p in v["problems"])
    v = campaign.evaluate(case, rc=-11, log_path=None, stats={"faults": {"truth": once}}, geofence=gf, kill_ns=None, notes=[])
    assert any("crash" in p for p in v["problems"])


def test_cli_list_only_and_bad_names():
    run = lambda *a: subprocess.run([sys.executable, "-m", "app.cli", "faults", *a], cwd=REPO,
                                    capture_output=True, text=True, timeout=60)
    p = run("--list")
    assert p.returncode == 0
    for c in campaign.FAULTS:
        assert c.name in p.stdout and c.expect_text in p.stdout
    assert len(campaign.FAULTS) >= 23
    p = run("--list", "--only", "gust,app_killed")
    assert p.returncode == 0 and "gust" in p.stdout and "app_killed" in p.stdout and "bridge_killed" not in p.stdout
    p = run("--only", "gust,nonsense")
    assert p.returncode == 2 and "nonsense" in p.stderr and "Traceback" not in p.stderr
    p = subprocess.run([sys.executable, "-m", "app.cli", "soak", "--minutes", "100"], cwd=REPO, capture_output=True,
                       text=True, timeout=60)
    assert p.returncode == 2 and "--minutes" in p.stderr and "Traceback" not in p.stderr
    p = subprocess.run([sys.executable, "-m", "app.cli", "sim", "--fault-port", "70000"], cwd=REPO, capture_output=True,
                       text=True, timeout=60)
    assert p.returncode == 2 and "--fault-port" in p.stderr and "Traceback" not in p.stderr


# ---------------------------------------------------------------------------------------------
@realtime
@pytest.mark.timeout(300)
# (both extended, for make test's 10 minutes: vehicle_lost_1s's landing on a lost pose is also
# flown by test_runtime_flight.py::test_mocap_loss_lands, and the campaign's verdicts are tested
# without processes in test_faults_refused.py)
@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.extended) for n in campaign.CI_SUBSET])
def test_ci_subset_on_the_bench(name, tmp_path):
    import psutil

    mission = tmp_path / "short.toml"
    mission.write_text(SHORT_MISSION)
    case = campaign.BY_NAME[name]
    before = {p.pid for p in psutil.Process().children(recursive=True)}
    r = campaign.run_fault(case, tmp_path / name, str(mission))
    left = [p for p in psutil.Process().children(recursive=True) if p.pid not in before and p.status() != "zombie"]
    assert not left, left
    load_per_core = os.getloadavg()[0] / (os.cpu_count() or 1)
    if not r["passed"] and ((r.get("sim_deadline_miss_pct") or 0.0) > campaign.SWAMPED_MISS_PCT
                            or load_per_core > SWAMPED_LOAD_PER_CORE):
        pytest.skip(f"{name}: the machine is too busy for a real-time bench: the simulator missed "
                    f"{r.get('sim_deadline_miss_pct') or 0.0:.1f} % of its deadlines, load average "
                    f"{load_per_core:.1f} per core; {r['problems']}")
    assert r["passed"], json.dumps(r, indent=1, default=str)
    assert r["log"] and Path(r["log"]).is_file()
    if case.expected == "ride":
        assert r["outcome"] == "completed" and r["max_err_m"] < case.max_err_m
    else:
        assert r["outcome"] == "failsafe" and r["reason"]
    assert r["final_armed"] is False and r["load_lifts"] == 1
