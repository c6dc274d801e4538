"""The bench vehicle's MAVLink receive path with real datagrams on 127.0.0.1.

Each test runs a real `slung sim` bench in-process (simulator, physics thread, endpoint on a
free UDP port) and talks to it with plain UDP sockets and pymavlink-built packets: one
datagram is parsed on its own (a stray byte costs no valid datagram), bad bytes are counted,
only senders of valid MAVLink get telemetry (capped, expiring), and arming with a param1
other than 0 or 1 is denied with a reason.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import socket
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

from app.plumbing.net import free_local_port
from app.commands import sim as sim_cli
from sim.px4.mavlink_endpoint import parse_datagram

pytestmark = [pytest.mark.realtime, pytest.mark.timeout(90)]

GCS_SYSID, GCS_COMPID = 245, 190


def _packer(sysid=GCS_SYSID, compid=GCS_COMPID):
    return mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)


# ---------------------------------------------------------------------------- parse_datagram
def test_parse_datagram_keeps_valid_frames_around_garbage_and_counts_the_rest():
    mav = _packer()
    hb = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(mav)
    ts = mavlink.MAVLink_timesync_message(0, 42).pack(mav)
    dec = mavlink.MAVLink(None)
    # garbage (with start markers inside) in front of, between and after valid frames
    junk1, junk2, junk3 = b"\x00\xfd\x03", b"\xfe", b"\xfd\xff\x00\x00"
    msgs, bad = parse_datagram(junk1 + hb + junk2 + ts + junk3, dec)
    assert [m.get_type() for m in msgs] == ["HEARTBEAT", "TIMESYNC"] and msgs[1].ts1 == 42
    assert bad == len(junk1) + len(junk2) + len(junk3)
    # a frame with one flipped payload byte fails its CRC: all of it is bad, nothing decoded
    broken = bytearray(ts)
    broken[12] ^= 0x40
    assert parse_datagram(bytes(broken), dec) == ([], len(broken))
    # truncated: the header promises more bytes than the datagram has
    assert parse_datagram(hb[:-3], dec) == ([], len(hb) - 3)
    # MAVLink 1 frames are read too
    v1 = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(mav, force_mavlink1=True)
    msgs, bad = parse_datagram(b"\x55" + v1, dec)
    assert [m.get_type() for m in msgs] == ["HEARTBEAT"] and bad == 1
    # an id outside the dialect cannot have its CRC checked: counted as bad bytes
    unknown = bytearray(hb)
    unknown[7:10] = bytes([0x39, 0x30, 0x00])  # msgid 12345
    assert parse_datagram(bytes(unknown), dec) == ([], len(unknown))


# ---------------------------------------------------------------------------- the bench
def _sim_args(*extra: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    sim_cli.add_arguments(parser)
    return parser.parse_args(["--mocap", "none", "--mavlink-bind", "127.0.0.1:0",
                              "--mavlink-port", str(free_local_port(socket.SOCK_DGRAM)), *extra])


@contextlib.contextmanager
def bench(*extra: str):
    """A running bench (:class:`sim.bench.runtime.SimRuntime`) and a factory of UDP client sockets on
    127.0.0.1; everything is closed and stopped at exit, also when the test fails."""
    rt = sim_cli.build(_sim_args(*extra), log=lambda *a, **k: None)
    socks: list[socket.socket] = []

    def client() -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        s.setblocking(False)
        socks.append(s)
        return s

    try:
        yield rt, client
    finally:
        for s in socks:
            s.close()
        rt.stop()


def _drain(sock) -> list[bytes]:
    out = []
    while True:
        try:
            out.append(sock.recv(65535))
        except BlockingIOError:
            return out


def _collect(sock, span_s: float) -> list:
    """Every MAVLink message arriving on ``sock`` within ``span_s``."""
    dec = mavlink.MAVLink(None)
    got = []
    t_end = time.monotonic() + span_s
    while time.monotonic() < t_end:
        for data in _drain(sock):
            got += parse_datagram(data, dec)[0]
        time.sleep(0.005)
    return got


class Inbox:
    """Messages arriving on one socket, kept until a :meth:`wait` takes them (a reply and the
    STATUSTEXT after it often come in one drain)."""

    def __init__(self, sock):
        self.sock = sock
        self._dec = mavlink.MAVLink(None)
        self._kept: list = []

    def wait(self, pred, timeout_s: float = 5.0):
        t_end = time.monotonic() + timeout_s
        while True:
            for data in _drain(self.sock):
                self._kept += parse_datagram(data, self._dec)[0]
            for i, m in enumerate(self._kept):
                if pred(m):
                    del self._kept[:i + 1]
                    return m
            self._kept.clear()
            if time.monotonic() >= t_end:
                raise AssertionError("expected message not received")
            time.sleep(0.005)


def _wait_for(sock, pred, timeout_s: float = 5.0):
    return Inbox(sock).wait(pred, timeout_s)


def _heartbeat(mav) -> bytes:
    return mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3).pack(mav)


@pytest.mark.parametrize("stray", [b"\xfd", b"\xfe", b"\x55", b"\xfd\x30\x00\x00"],
                         ids=["v2-marker", "v1-marker", "junk", "v2-header"])
def test_a_stray_datagram_costs_no_valid_datagram(stray):
    """One stray datagram (a lone start marker is the worst case: it announces a long frame),
    then N valid TIMESYNC requests in N datagrams: every one is answered (each reply echoes
    its ts1), and the stray bytes are counted."""
    n = 20
    with bench() as (rt, client):
        s = client()
        ep = rt.endpoint
        addr = ep.local_address
        mav = _packer()
        s.sendto(stray, addr)
        for i in range(n):
            s.sendto(mavlink.MAVLink_timesync_message(0, 1000 + i).pack(mav), addr)
            time.sleep(0.002)
        want = set(range(1000, 1000 + n))
        seen: set[int] = set()
        dec = mavlink.MAVLink(None)
        t_end = time.monotonic() + 10.0
        while seen != want and time.monotonic() < t_end:
            for data in _drain(s):
                seen |= {m.ts1 for m in parse_datagram(data, dec)[0] if m.get_type() == "TIMESYNC" and m.tc1 != 0}
            time.sleep(0.005)
        assert seen == want, f"{len(want - seen)} of {n} valid datagrams lost after a stray {stray!r}"
        assert ep.rx.datagrams == n + 1 and ep.rx.messages == n
        assert ep.rx.bad_bytes == len(stray) and ep.rx.bad_datagrams == 1


def test_only_senders_of_valid_mavlink_from_another_system_get_telemetry():
    """A garbage-only sender, and one that sends valid MAVLink under the vehicle's own
    identity (sysid 1 / compid 1, an echo), get nothing; a GCS that sends one HEARTBEAT gets
    the telemetry streams from then on. (With any system id allowed: the echo is refused
    for its identity, not by the default allow-list of MAVSDK's system id.)"""
    with bench("--mavlink-allow-sysid", "any") as (rt, client):
        ep = rt.endpoint
        addr = ep.local_address
        garbage, echo, gcs = client(), client(), client()
        junk = bytes(range(256)) * 2  # contains both start markers
        echo_hb = _heartbeat(_packer(1, 1))
        t_end = time.monotonic() + 1.5
        sent_junk = 0
        while time.monotonic() < t_end:
            garbage.sendto(junk, addr)
            garbage.sendto(b"\xfd", addr)
            sent_junk += len(junk) + 1
            echo.sendto(echo_hb, addr)
            time.sleep(0.05)
        gcs.sendto(_heartbeat(_packer()), addr)
        got_gcs = _collect(gcs, 1.2)
        assert _drain(garbage) == [] and _drain(echo) == []
        types = {m.get_type() for m in got_gcs}
        assert {"HEARTBEAT", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED"} <= types, types
        assert len(got_gcs) > 50  # the 100 Hz + 50 Hz + ... streams, not a one-off reply
        assert ep.peers == [gcs.getsockname()]
        assert ep.rx.bad_bytes == sent_junk
        # the junk does contain valid-looking starts; none was taken for a message
        assert ep.rx.messages == ep.rx.datagrams - ep.rx.bad_datagrams


def test_peers_are_capped_and_expire_when_silent():
    """--mavlink-max-peers 2, --mavlink-peer-timeout 1: a third GCS is refused while two are
    active; a GCS that goes silent stops getting telemetry after the timeout, which frees its
    place for the third."""
    with bench("--mavlink-max-peers", "2", "--mavlink-peer-timeout", "1") as (rt, client):
        ep = rt.endpoint
        addr = ep.local_address
        a, b, c = client(), client(), client()
        mav = _packer()
        for s in (a, b):
            s.sendto(_heartbeat(mav), addr)
        time.sleep(0.05)
        c.sendto(_heartbeat(mav), addr)
        # a and b keep talking (a GCS heartbeat every 0.3 s); c talked once, while full
        got = {s: [] for s in (a, b, c)}
        t_end = time.monotonic() + 1.2
        while time.monotonic() < t_end:
            for s in (a, b):
                s.sendto(_heartbeat(mav), addr)
            for s in (a, b, c):
                got[s] += _collect(s, 0.1)
        assert len(got[a]) > 50 and len(got[b]) > 50
        assert got[c] == [] and ep.rx.peers_refused >= 1
        assert sorted(ep.peers) == sorted([a.getsockname(), b.getsockname()])
        # b goes silent: after the timeout it gets nothing more, a still does
        t_silent = time.monotonic()
        while time.monotonic() - t_silent < 1.0 + 0.5:
            a.sendto(_heartbeat(mav), addr)
            _collect(a, 0.2)
            _collect(b, 0.0)
        _drain(b)
        late_b = []
        late_a = []
        t_end = time.monotonic() + 1.0
        while time.monotonic() < t_end:
            a.sendto(_heartbeat(mav), addr)
            late_a += _collect(a, 0.2)
            late_b += _collect(b, 0.0)
        assert late_b == [] and len(late_a) > 50
        assert ep.rx.peers_expired >= 1 and b.getsockname() not in ep.peers
        # its place is free: c is admitted now
        c.sendto(_heartbeat(mav), addr)
        assert _wait_for(c, lambda m: m.get_type() == "ATTITUDE_QUATERNION", 3.0)
        assert c.getsockname() in ep.peers


@pytest.mark.parametrize("param1", [math.nan, 5.0, 0.5, -1.0])
def test_arm_with_a_param1_other_than_1_is_denied_with_a_statustext(param1):
    """With a fused vision estimate (so param1 = 1 arms), COMPONENT_ARM_DISARM with param1 NaN,
    5, 0.5 or -1 is answered DENIED with a STATUSTEXT saying why, and the vehicle stays
    disarmed; param1 = 1 then arms."""
    with bench() as (rt, client):
        s = client()
        addr = rt.endpoint.local_address
        mav = _packer()
        # Hold, the mode it arms in here, needs a global position: the lab sets a global origin
        s.sendto(mavlink.MAVLink_set_gps_global_origin_message(1, 0, 0, 0).pack(mav), addr)
        t_end = time.monotonic() + 5.0
        while not rt.vehicle.snapshot.prearm_ok and time.monotonic() < t_end:
            s.sendto(mavlink.MAVLink_vision_position_estimate_message(int(time.time() * 1e6), 0.0, 0.0, -0.1, 0.0, 0.0, 0.0,
                                                                      [math.nan] + [0.0] * 20, 0).pack(mav), addr)
            time.sleep(0.03)
        assert rt.vehicle.snapshot.prearm_ok

        inbox = Inbox(s)

        def arm(p1):
            s.sendto(mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                                          p1, 0, 0, 0, 0, 0, 0).pack(mav), addr)
            return inbox.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM)

        _drain(s)
        ack = arm(param1)
        assert ack.result == mavlink.MAV_RESULT_DENIED
        text = inbox.wait(lambda m: m.get_type() == "STATUSTEXT" and "ARM_DISARM" in m.text, 3.0)
        assert text.text.startswith("Unsupported ARM_DISARM param") and text.severity == mavlink.MAV_SEVERITY_CRITICAL
        assert not rt.vehicle.commander.armed
        time.sleep(0.1)
        assert not rt.vehicle.snapshot.armed
        s.sendto(mavlink.MAVLink_vision_position_estimate_message(int(time.time() * 1e6), 0.0, 0.0, -0.1, 0.0, 0.0, 0.0,
                                                                  [math.nan] + [0.0] * 20, 0).pack(mav), addr)
        assert arm(1.0).result == mavlink.MAV_RESULT_ACCEPTED
        assert rt.vehicle.commander.armed
