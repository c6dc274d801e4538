"""Who may send what, on loopback: the lab set-up of mocap_bridge/zenoh_configs (a zenoh router
process, the real `slung bridge` process against a QTM-protocol server, the app's subscriber),
with TLS from a throwaway CA made here and user/password authentication, both through zenoh's
own configuration. A client without the credentials (no password, a wrong one, plain TCP, TLS
with a CA of its own) receives nothing and publishes nothing the app accepts; a client with
credentials is still held to the configured key and the schema."""

from __future__ import annotations

import datetime
import ipaddress
import json
import os
import shutil
import signal
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from helpers import wait_until

zenoh = pytest.importorskip("zenoh")
x509 = pytest.importorskip("cryptography.x509")

from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID

from app.plumbing.net import free_local_port
from slung_wire.mocap_types import BodySample, MocapFrame
from slung_wire import codec, keys
from mocap_bridge.subscriber import MocapSubscriber
from mocap_bridge.zenoh_config import CONFIG_DIR, ZenohOpenError, ZenohSettings, open_session
from sim.bench.qtm.server import QtmServer

pytestmark = [pytest.mark.realtime, pytest.mark.timeout(180)]
REPO = Path(__file__).resolve().parents[1]
ENV = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
LAB_ENDPOINT = "192.168.1.10:7447"  # what the shipped files name; the tests put 127.0.0.1:PORT there
INTRUDER_BASE = 10**12  # frame numbers an intruder uses: none of them may reach the app


# ---------------------------------------------------------------------------- certificates
def _name(cn: str):
    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def make_ca(out: Path, stem: str):
    key = ec.generate_private_key(ec.SECP256R1())
    now = datetime.datetime.now(datetime.UTC)
    cert = (x509.CertificateBuilder().subject_name(_name(f"{stem} test CA")).issuer_name(_name(f"{stem} test CA"))
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5)).not_valid_after(now + datetime.timedelta(days=1))
            .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True, content_commitment=False,
                                         key_encipherment=False, data_encipherment=False, key_agreement=False,
                                         encipher_only=False, decipher_only=False), critical=True)
            .sign(key, hashes.SHA256()))
    (out / f"{stem}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    return key, cert


def make_server_cert(out: Path, stem: str, ca_key, ca_cert, ips=("127.0.0.1",)):
    """A server certificate for ``localhost`` and the addresses ``ips``, signed by the CA."""
    key = ec.generate_private_key(ec.SECP256R1())
    now = datetime.datetime.now(datetime.UTC)
    cert = (x509.CertificateBuilder().subject_name(_name("localhost")).issuer_name(ca_cert.subject)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5)).not_valid_after(now + datetime.timedelta(days=1))
            .add_extension(x509.SubjectAlternativeName([x509.DNSName("localhost")] + [
                x509.IPAddress(ipaddress.ip_address(a)) for a in ips]), critical=False)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .sign(ca_key, hashes.SHA256()))
    (out / f"{stem}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    (out / f"{stem}.key").write_bytes(key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                                        serialization.NoEncryption()))


def lab_file(tmp: Path, role: str, port: int, edit=None) -> Path:
    """The shipped configuration of ``role`` with the lab address and certificate folder
    pointed at this test's router port and temporary folder (nothing else changed)."""
    text = (CONFIG_DIR / f"{role}.json5").read_text()
    assert LAB_ENDPOINT in text and "/etc/slung/zenoh/" in text
    text = text.replace(LAB_ENDPOINT, f"127.0.0.1:{port}").replace("/etc/slung/zenoh/", f"{tmp}/")
    if edit:
        text = edit(text)
    p = tmp / f"{role}-{abs(hash(text)) % 10**8}.json5"
    p.write_text(text)
    return p


# ---------------------------------------------------------------------------- the lab on loopback
def _stop(p: subprocess.Popen) -> str:
    if p.poll() is None:
        p.send_signal(signal.SIGINT)
        try:
            p.wait(timeout=15)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=5)
    return p.stderr.read() if p.stderr else ""


class Lab:
    def __init__(self, tmp: Path):
        self.tmp = tmp
        ca_key, ca_cert = make_ca(tmp, "ca")
        make_server_cert(tmp, "router", ca_key, ca_cert)
        shutil.copy(CONFIG_DIR / "users.txt.example", tmp / "users.txt")
        self.port = free_local_port()
        self.procs: list[subprocess.Popen] = []
        self.stop_pump = threading.Event()
        self.qtm = None
        self.pump = None

    def start(self):
        router = subprocess.Popen([sys.executable, "-m", "mocap_bridge.router", "-c", str(lab_file(self.tmp, "router", self.port))],
                                  cwd=REPO, env=ENV, text=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        self.procs.append(router)
        line = router.stdout.readline()  # blocks until up or dead
        assert line.startswith("router up"), (line, _stop(router))
        self.qtm = QtmServer(["vehicle", "load"], host="127.0.0.1", port=0).start_in_thread()
        self.pump = threading.Thread(target=self._pump, daemon=True)
        self.pump.start()
        bridge = subprocess.Popen([sys.executable, "-m", "app.cli", "bridge", "--qtm", f"127.0.0.1:{self.qtm.port}",
                                   "--body", "vehicle=vehicle", "--body", "load=load", "--quiet",
                                   "--zenoh-config", str(lab_file(self.tmp, "bridge", self.port))],
                                  cwd=REPO, env=ENV, text=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        self.procs.append(bridge)
        return self

    def _pump(self):
        k = 0
        while not self.stop_pump.is_set():
            self.qtm.submit_frame(frame_number=k, capture_time_us=k * 5000, body_pos_world_m=[[0.0, 0.0, 1.0], [0.0, 0.0, 0.5]],
                                  body_quat_wxyz=[[1, 0, 0, 0], [1, 0, 0, 0]])
            k += 1
            time.sleep(0.005)

    def session(self, role: str, edit=None):
        return open_session(ZenohSettings(config_file=str(lab_file(self.tmp, role, self.port, edit))))

    def close(self) -> str:
        self.stop_pump.set()
        if self.pump is not None:
            self.pump.join(timeout=5)
        errs = "".join(_stop(p) for p in reversed(self.procs))
        if self.qtm is not None:
            self.qtm.stop_thread()
        return errs


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    lab = Lab(tmp_path_factory.mktemp("lab"))
    try:
        yield lab.start()
    finally:
        lab.close()


@pytest.fixture(scope="module")
def app_sub(lab):
    """The app's side: a client with the app's credentials, subscribed to the configured key."""
    session = lab.session("app")
    got: list[MocapFrame] = []
    sub = MocapSubscriber(session, keys.frame_key("slung"), ring_capacity=4096, on_frame=lambda f, t: got.append(f))
    try:
        deadline = time.monotonic() + 60
        while len(got) < 50 and time.monotonic() < deadline:
            time.sleep(0.05)
        yield sub, got
    finally:
        sub.close()
        session.close()


def _frame(n: int, z: float = 9.0) -> bytes:
    return codec.encode_frame(MocapFrame(frame_number=n, capture_time_us=n, bridge_rx_time_ns=0, bodies=(
        BodySample("vehicle", (0.0, 0.0, z), (1.0, 0.0, 0.0, 0.0), 0.0, True), BodySample("load", (0.0, 0.0, z - 0.5),
                                                                                        (1.0, 0.0, 0.0, 0.0), 0.0, True))))


def test_bridge_to_app_through_the_router_with_tls_and_passwords(lab, app_sub):
    sub, got = app_sub
    assert len(got) >= 50, f"the app received {len(got)} frames through the router"
    nums = [f.frame_number for f in got]
    assert nums == sorted(nums)
    assert all(f.body("vehicle").tracked and abs(f.body("vehicle").pos_world_m[2] - 1.0) < 1e-9 for f in got)
    assert sub.stats.malformed == 0 and sub.stats.wrong_encoding == 0
    # the ground station (its own credentials) watches the same stream
    gs = lab.session("groundstation")
    try:
        seen = []
        s = gs.declare_subscriber("slung/**", lambda sample: seen.append(str(sample.key_expr)))
        wait_until(lambda: "slung/mocap/frame" in seen, 30, 0.05)
        s.undeclare()
    finally:
        gs.close()
    assert "slung/mocap/frame" in seen


def _no_password(text):
    return text.replace('usrpwd: { user: "groundstation", password: "CHANGE-ME-groundstation" }', "usrpwd: {}")


def _wrong_password(text):
    return text.replace("CHANGE-ME-groundstation", "guessed")


def _plain_tcp(text):
    return text.replace("tls/127.0.0.1", "tcp/127.0.0.1")


def _own_ca(tmp):
    def edit(text):
        if not (tmp / "rogue.pem").exists():
            make_ca(tmp, "rogue")
        return text.replace(f"{tmp}/ca.pem", f"{tmp}/rogue.pem")
    return edit


@pytest.mark.parametrize("how", ["no_password", "wrong_password", "plain_tcp", "own_ca"])
def test_a_client_without_the_credentials_receives_nothing_and_is_not_heard(lab, app_sub, how):
    sub, got = app_sub
    edit = {"no_password": _no_password, "wrong_password": _wrong_password, "plain_tcp": _plain_tcp,
            "own_ca": _own_ca(lab.tmp)}[how]
    assert len(got) >= 50
    n_before = len(got)
    heard = []
    try:
        intruder = lab.session("groundstation", edit)
    except ZenohOpenError as e:  # refused at the handshake: the expected outcome in client mode
        assert "could not open" in str(e)
        intruder = None
    if intruder is not None:  # if the session opened at all, it must be cut off from the router
        try:
            s = intruder.declare_subscriber("**", lambda sample: heard.append(str(sample.key_expr)))
            pub = intruder.declare_publisher(keys.frame_key("slung"), encoding=zenoh.Encoding(codec.ENCODING))
            for i in range(100):
                pub.put(_frame(INTRUDER_BASE + i))
                time.sleep(0.01)
            time.sleep(0.5)
            s.undeclare()
            pub.undeclare()
        finally:
            intruder.close()
    else:
        time.sleep(0.5)
    assert heard == [], f"an intruder ({how}) received {len(heard)} samples"
    assert len(got) > n_before, "the legitimate stream stopped"
    assert not [f for f in got if f.frame_number >= INTRUDER_BASE], f"the app accepted an intruder's frame ({how})"


def test_with_credentials_the_app_still_takes_only_its_key_and_schema(lab, app_sub):
    sub, got = app_sub
    s0 = json.loads(json.dumps(vars(sub.stats)))
    gs = lab.session("groundstation")
    try:
        key = keys.frame_key("slung")
        wrong_enc = gs.declare_publisher(key, encoding=zenoh.Encoding("application/octet-stream"))
        right = gs.declare_publisher(key, encoding=zenoh.Encoding(codec.ENCODING))
        other_prefix = gs.declare_publisher(keys.frame_key("other"), encoding=zenoh.Encoding(codec.ENCODING))
        v2 = bytearray(_frame(INTRUDER_BASE + 1))
        struct.pack_into("<H", v2, 4, codec.SCHEMA_VERSION + 1)
        for i in range(20):
            wrong_enc.put(_frame(INTRUDER_BASE + 100 + i))  # the right bytes, declared as something else
            right.put(bytes(v2))  # the right key and encoding, the next schema version
            other_prefix.put(_frame(INTRUDER_BASE + 200 + i))  # another prefix: never subscribed
            time.sleep(0.01)
        time.sleep(1.0)
        for p in (wrong_enc, right, other_prefix):
            p.undeclare()
    finally:
        gs.close()
    assert not [f for f in got if f.frame_number >= INTRUDER_BASE]
    assert sub.stats.wrong_encoding - s0["wrong_encoding"] >= 15  # the drop-when-congested QoS may lose a few
    assert sub.stats.malformed - s0["malformed"] >= 15
    assert "unsupported schema version" in sub.stats.last_error or "encoding" in sub.stats.last_error


def test_subscriber_refuses_a_key_pattern():
    with pytest.raises(ValueError, match="concrete key"):
        MocapSubscriber(None, "slung/**")
    with pytest.raises(ValueError, match="concrete key"):
        MocapSubscriber(None, "*/mocap/frame")


# ---------------------------------------------------------------------------- shipped files and defaults
@pytest.mark.parametrize("role", ["router", "bridge", "app", "groundstation"])
def test_shipped_configurations_have_no_discovery_and_explicit_endpoints(role):
    f = CONFIG_DIR / f"{role}.json5"
    conf = zenoh.Config.from_file(str(f))
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert json.loads(conf.get_json("scouting/gossip/enabled")) is False
    listen, connect = json.loads(conf.get_json("listen/endpoints")), json.loads(conf.get_json("connect/endpoints"))
    if role == "router":
        assert listen == [f"tls/{LAB_ENDPOINT}"] and connect == []
    else:
        assert json.loads(conf.get_json("mode")) == "client" and listen == [] and connect == [f"tls/{LAB_ENDPOINT}"]
        assert json.loads(conf.get_json("transport/auth/usrpwd/user")) == role
    # what the project's settings make of it keeps all of that
    final = ZenohSettings(config_file=str(f)).to_config()  # the default mode keeps the file's
    assert json.loads(final.get_json("mode")) == ("router" if role == "router" else "client")
    assert json.loads(final.get_json("listen/endpoints")) == listen


def test_a_file_that_names_no_endpoint_listens_nowhere_and_discovers_nothing(tmp_path):
    f = tmp_path / "bare.json5"
    f.write_text('{ scouting: { multicast: { enabled: true }, gossip: { enabled: true } } }')
    conf = ZenohSettings(config_file=str(f)).to_config()
    assert json.loads(conf.get_json("listen/endpoints")) == []  # zenoh's default would be tcp/[::]:0
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert json.loads(conf.get_json("scouting/gossip/enabled")) is False
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: ")
    with pytest.raises(ValueError, match="bad.json5"):
        ZenohSettings(config_file=str(bad)).to_config()


def test_router_helper_refuses_a_bad_start_in_one_line(tmp_path):
    r = subprocess.run([sys.executable, "-m", "mocap_bridge.router"], cwd=REPO, env=ENV, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--config" in r.stderr and "Traceback" not in r.stderr
    with __import__("socket").socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen(1)
        ep = f"tcp/127.0.0.1:{busy.getsockname()[1]}"
        r = subprocess.run([sys.executable, "-m", "mocap_bridge.router", "--listen", ep], cwd=REPO, env=ENV,
                           capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and ep in r.stderr and "Traceback" not in r.stderr, r.stderr
