"""Every bench endpoint binds 127.0.0.1 unless told otherwise, and the bench vehicle can be
told to take MAVLink only from the configured system ids (real sockets on 127.0.0.1)."""

from __future__ import annotations

import argparse
import os
import socket
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

from app.plumbing.net import free_local_port
from mocap_bridge import cli as bridge_cli
from mocap_bridge import zenoh_config
from app.commands import sim as sim_cli
from sim.px4.mavlink_endpoint import parse_datagram

pytestmark = [pytest.mark.realtime, pytest.mark.timeout(90)]


def _sim_args(*extra):
    parser = argparse.ArgumentParser()
    sim_cli.add_arguments(parser)
    return parser, parser.parse_args(list(extra))


def test_bench_defaults_are_loopback_only():
    parser, args = _sim_args()
    assert args.mavlink_bind.split(":")[0] == "127.0.0.1"
    assert args.mavlink_host == "127.0.0.1" and args.qtm_host == "127.0.0.1"
    # zenoh: the bench and the bridge listen on loopback, subscribers connect there, no discovery
    s = zenoh_config.settings_from_args(args, default_role="listen")
    assert s.listen == ("tcp/127.0.0.1:7447",) and s.connect == () and not s.multicast_scouting
    bp = argparse.ArgumentParser()
    bridge_cli.add_arguments(bp)
    bargs = bp.parse_args(["--qtm", "127.0.0.1", "--body", "vehicle=quad"])
    bs = zenoh_config.settings_from_args(bargs, default_role="listen")
    assert bs.listen == ("tcp/127.0.0.1:7447",) and not bs.multicast_scouting


def test_running_bench_sockets_are_bound_to_loopback():
    _, args = _sim_args("--mocap", "qtm", "--qtm-port", "0", "--mavlink-bind", "127.0.0.1:0",
                        "--mavlink-port", str(free_local_port(socket.SOCK_DGRAM)))
    rt = sim_cli.build(args, log=lambda *a, **k: None)
    try:
        assert rt.endpoint.sock.getsockname()[0] == "127.0.0.1"
        assert [s.getsockname()[0] for s in rt.qtm._server.sockets] == ["127.0.0.1"]
    finally:
        rt.stop()


def _arm_ack(rt, sysid: int, timeout_s: float):
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=190)
    dec = mavlink.MAVLink(None)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        s.settimeout(0.1)
        s.sendto(mavlink.MAVLink_command_long_message(1, 1, 400, 0, 7.0, 0, 0, 0, 0, 0, 0).pack(mav),
                 rt.endpoint.local_address)
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            try:
                data = s.recv(65535)
            except TimeoutError:
                continue
            for m in parse_datagram(data, dec)[0]:
                if m.get_type() == "COMMAND_ACK" and m.command == 400:
                    return m
    return None


def test_mavlink_only_from_the_allowed_system_id():
    _, args = _sim_args("--mocap", "none", "--mavlink-bind", "127.0.0.1:0",
                        "--mavlink-port", str(free_local_port(socket.SOCK_DGRAM)), "--mavlink-allow-sysid", "245")
    rt = sim_cli.build(args, log=lambda *a, **k: None)
    try:
        # another system: dropped unread, counted, no answer, not a telemetry peer
        assert _arm_ack(rt, 200, 1.5) is None
        assert rt.endpoint.rx.refused_sysid >= 1 and rt.endpoint.peers == []
        # the configured one: answered (param1 7 is no valid arm request: denied, with an ACK)
        ack = _arm_ack(rt, 245, 10.0)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_DENIED
        assert len(rt.endpoint.peers) == 1
    finally:
        rt.stop()


def test_by_default_only_mavsdk_s_system_id_is_taken_and_any_opens_it():
    # the safe default: MAVSDK's own system id (245, the app) only
    _, args = _sim_args("--mocap", "none", "--mavlink-bind", "127.0.0.1:0",
                        "--mavlink-port", str(free_local_port(socket.SOCK_DGRAM)))
    rt = sim_cli.build(args, log=lambda *a, **k: None)
    try:
        assert rt.endpoint.config.allowed_sysids == (245,)
        assert _arm_ack(rt, 200, 1.5) is None and rt.endpoint.rx.refused_sysid >= 1
        ack = _arm_ack(rt, 245, 10.0)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_DENIED
    finally:
        rt.stop()
    # 'any': every system but the vehicle's own (the permissive bench of before)
    _, args = _sim_args("--mocap", "none", "--mavlink-bind", "127.0.0.1:0",
                        "--mavlink-port", str(free_local_port(socket.SOCK_DGRAM)), "--mavlink-allow-sysid", "any")
    rt = sim_cli.build(args, log=lambda *a, **k: None)
    try:
        assert rt.endpoint.config.allowed_sysids == ()
        ack = _arm_ack(rt, 200, 10.0)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_DENIED and rt.endpoint.rx.refused_sysid == 0
    finally:
        rt.stop()


def test_allowed_sysid_out_of_range_is_a_usage_error():
    _, args = _sim_args("--mocap", "none", "--mavlink-allow-sysid", "0")
    with pytest.raises(sim_cli.UsageError, match="--mavlink-allow-sysid"):
        sim_cli.check_arguments(args)  # what `slung sim` runs before it builds anything
