"""The lab set-up with each role in its own network namespace: QTM-protocol server and the real
`slung bridge` in one, the zenoh router in another, the app's subscriber in a third, joined by
veth pairs; then again with link delay and loss injected by `tc netem` on the router's links.
Needs root and `ip netns` (and the kernel's netem qdisc for the second); skipped with the
reason otherwise. The namespaces are created and deleted here.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

pytestmark = [pytest.mark.realtime, pytest.mark.timeout(240)]
REPO = Path(__file__).resolve().parents[1]
ENV = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
TAG = f"slg{os.getpid() % 100000}"
NS = {role: f"{TAG}{role[0]}" for role in ("router", "bridge", "app")}
ADDR = {"rb": "10.231.1.1", "b": "10.231.1.2", "ra": "10.231.2.1", "a": "10.231.2.2"}
DELAY_MS, LOSS_PCT = 25, 2


def _sh(*cmd, check=True):
    return subprocess.run(list(cmd), capture_output=True, text=True, timeout=30, check=check)


def _why_not() -> str | None:
    if sys.platform != "linux" or os.geteuid() != 0:
        return "needs root on Linux (ip netns, tc netem)"
    if not shutil.which("ip") or not shutil.which("tc"):
        return "needs the ip and tc tools (iproute2)"
    probe = f"{TAG}p"
    r = _sh("ip", "netns", "add", probe, check=False)
    if r.returncode != 0:
        return f"ip netns add is not permitted here: {r.stderr.strip()}"
    _sh("ip", "netns", "del", probe, check=False)
    return None


def _why_no_netem() -> str | None:
    probe = f"{TAG}q"
    _sh("ip", "netns", "add", probe)
    try:
        r = _sh("ip", "netns", "exec", probe, "tc", "qdisc", "add", "dev", "lo", "root", "netem", "delay", "1ms", check=False)
        return None if r.returncode == 0 else f"tc netem is not available here (kernel module sch_netem?): {r.stderr.strip()}"
    finally:
        _sh("ip", "netns", "del", probe, check=False)


@pytest.fixture(scope="module")
def netns():
    why = _why_not()
    if why:
        pytest.skip(why)
    try:
        for ns in NS.values():
            _sh("ip", "netns", "add", ns)
            _sh("ip", "-n", ns, "link", "set", "lo", "up")
        for peer, rside, pside in (("bridge", "rb", "b"), ("app", "ra", "a")):
            r_if, p_if = f"{TAG}{rside}", f"{TAG}{pside}x"
            _sh("ip", "link", "add", r_if, "netns", NS["router"], "type", "veth", "peer", "name", p_if, "netns", NS[peer])
            _sh("ip", "-n", NS["router"], "addr", "add", f"{ADDR[rside]}/24", "dev", r_if)
            _sh("ip", "-n", NS[peer], "addr", "add", f"{ADDR[pside]}/24", "dev", p_if)
            _sh("ip", "-n", NS["router"], "link", "set", r_if, "up")
            _sh("ip", "-n", NS[peer], "link", "set", p_if, "up")
        yield NS
    finally:
        for ns in NS.values():
            _sh("ip", "netns", "del", ns, check=False)


def _in(ns: str, *cmd, **kw) -> subprocess.Popen:
    return subprocess.Popen(["ip", "netns", "exec", ns, *cmd], cwd=REPO, env=ENV, text=True, **kw)


def _stop(p: subprocess.Popen) -> None:
    if p.poll() is None:
        p.send_signal(signal.SIGINT)
        try:
            p.wait(timeout=15)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=5)


QTM_PUMP = textwrap.dedent("""
    import sys, time
    from sim.bench.qtm.server import QtmServer
    srv = QtmServer(["vehicle", "load"], host="127.0.0.1", port=0).start_in_thread()
    print(srv.port, flush=True)
    k = 0
    try:
        while True:
            srv.submit_frame(frame_number=k, capture_time_us=k * 5000, body_pos_world_m=[[0, 0, 1.0], [0, 0, 0.5]],
                             body_quat_wxyz=[[1, 0, 0, 0], [1, 0, 0, 0]])
            k += 1
            time.sleep(0.005)
    except KeyboardInterrupt:
        srv.stop_thread()
""")

APP_SUB = textwrap.dedent("""
    import json, sys, time
    from slung_wire import keys
    from mocap_bridge.subscriber import MocapSubscriber
    from mocap_bridge.zenoh_config import ZenohSettings, open_session
    conf, out, span = sys.argv[1], sys.argv[2], float(sys.argv[3])
    session = open_session(ZenohSettings(config_file=conf))
    got = []
    sub = MocapSubscriber(session, keys.frame_key("slung"), ring_capacity=8192,
                          on_frame=lambda f, t: got.append((f.frame_number, time.time_ns() - f.bridge_rx_time_ns)))
    t_end = time.monotonic() + 90
    while not got and time.monotonic() < t_end:
        time.sleep(0.01)
    time.sleep(span)
    sub.close()
    session.close()
    json.dump({"frames": got, "malformed": sub.stats.malformed}, open(out, "w"))
""")


ROUTER_IFS = (f"{TAG}rb", f"{TAG}ra")


@pytest.fixture()
def netem(netns):
    """Delay and loss on what the router sends towards each role, removed afterwards."""
    why = _why_no_netem()
    if why:
        pytest.skip(why)
    try:
        for r_if in ROUTER_IFS:
            _sh("ip", "netns", "exec", netns["router"], "tc", "qdisc", "add", "dev", r_if, "root", "netem",
                "delay", f"{DELAY_MS}ms", "loss", f"{LOSS_PCT}%")
        yield DELAY_MS
    finally:
        for r_if in ROUTER_IFS:
            _sh("ip", "netns", "exec", netns["router"], "tc", "qdisc", "del", "dev", r_if, "root", check=False)


def test_bridge_router_app_each_in_its_namespace(netns, tmp_path):
    _run_lab(netns, tmp_path, delay_ms=0)


def test_bridge_router_app_in_namespaces_with_netem_delay_and_loss(netns, netem, tmp_path):
    _run_lab(netns, tmp_path, delay_ms=netem)


def _run_lab(netns, tmp_path, delay_ms: float):
    pytest.importorskip("cryptography")
    from test_zenoh_security import lab_file, make_ca, make_server_cert  # the same shipped files and CA

    ca_key, ca_cert = make_ca(tmp_path, "ca")
    make_server_cert(tmp_path, "router", ca_key, ca_cert, ips=(ADDR["rb"], ADDR["ra"]))  # the addresses clients dial
    shutil.copy(REPO / "mocap_bridge" / "zenoh_configs" / "users.txt.example", tmp_path / "users.txt")
    port = 7447
    router_conf = lab_file(tmp_path, "router", port)
    bridge_conf = lab_file(tmp_path, "bridge", port, lambda t: t.replace(f"127.0.0.1:{port}", f"{ADDR['rb']}:{port}"))
    app_conf = lab_file(tmp_path, "app", port, lambda t: t.replace(f"127.0.0.1:{port}", f"{ADDR['ra']}:{port}"))
    (tmp_path / "pump.py").write_text(QTM_PUMP)
    (tmp_path / "sub.py").write_text(APP_SUB)
    out = tmp_path / "app.json"
    procs = []
    try:
        router = _in(netns["router"], sys.executable, "-m", "mocap_bridge.router", "-c", str(router_conf),
                     "--listen", f"tls/{ADDR['rb']}:{port}", "--listen", f"tls/{ADDR['ra']}:{port}",
                     stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        procs.append(router)
        assert router.stdout.readline().startswith("router up"), router.stderr.read()
        pump = _in(netns["bridge"], sys.executable, str(tmp_path / "pump.py"), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        procs.append(pump)
        qtm_port = int(pump.stdout.readline())
        bridge = _in(netns["bridge"], sys.executable, "-m", "app.cli", "bridge", "--qtm", f"127.0.0.1:{qtm_port}",
                     "--body", "vehicle=vehicle", "--body", "load=load", "--quiet", "--zenoh-config", str(bridge_conf),
                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        procs.append(bridge)
        app = _in(netns["app"], sys.executable, str(tmp_path / "sub.py"), str(app_conf), str(out), "3",
                  stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        procs.append(app)
        app.wait(timeout=150)
        assert app.returncode == 0, app.stderr.read()
        # the app's namespace cannot reach the bridge's: only the router joins them
        r = _sh("ip", "netns", "exec", netns["app"], "ping", "-c", "1", "-W", "1", ADDR["b"], check=False)
        assert r.returncode != 0
    finally:
        for p in reversed(procs):
            _stop(p)
    res = json.loads(out.read_text())
    frames = res["frames"]
    nums = [n for n, _ in frames]
    lat_ms = sorted(d * 1e-6 for _, d in frames)
    assert len(frames) >= 300, f"{len(frames)} frames in 3 s at 200 Hz"  # drop-when-congested may shed some
    assert nums == sorted(nums) and len(set(nums)) == len(nums)
    assert res["malformed"] == 0
    # every frame crossed the router's link: none faster than its netem delay, the median near it
    assert lat_ms[0] >= delay_ms * 0.95, lat_ms[:5]
    assert lat_ms[len(lat_ms) // 2] < delay_ms + 200, lat_ms[len(lat_ms) // 2]
