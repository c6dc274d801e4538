"""Another program streaming offboard setpoints (app.core.foreign_offboard): the verdicts on
PX4's setpoint echoes before and after the app's own idle stream, and the bench vehicle's
echoes doing what PX4's do (sim/px4: an OFFBOARD setpoint is echoed on receipt, armed or not,
whoever sent it; ATTITUDE_TARGET only for a setpoint published since the last one)."""

from __future__ import annotations

import argparse
import math
import os
import socket
import time

import pytest
from helpers import wait_until

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

from app.core import foreign_offboard as fo
from app.plumbing.net import free_local_port
from sim.px4 import commander as C
from sim.px4 import params as P


def echo(t, mode="OFFBOARD", rates=(0.0, 0.0, 0.0), mask=128, armed=False, msg=fo.ATTITUDE_TARGET):
    return fo.Echo(t, msg, mode, armed, rates, mask)


# ---------------------------------------------------------------------------- the verdicts
def test_echoes_in_offboard_before_the_app_streams_are_another_program():
    es = [echo(0.1 * k, rates=(0.3, 0.0, 0.0)) for k in range(10)]
    why = fo.foreign_before_stream(es, 0.0, 1.5, [fo.OtherSystem(77, (191,))])
    assert why is not None and why.startswith("another program is streaming offboard setpoints to the vehicle")
    assert "10 ATTITUDE_TARGET" in why and "system id 77 component 191" in why and "disarmed" in why
    assert "sent the vehicle no setpoint and no command" in why
    # unseen sender: the reason says where to look
    assert "not visible on this link" in fo.foreign_before_stream(es, 0.0, 1.5)
    # PX4's other modes echo their own controllers: nothing to say; one echo is no stream
    assert fo.foreign_before_stream([echo(0.1 * k, mode="HOLD") for k in range(10)], 0.0, 1.5) is None
    assert fo.foreign_before_stream([echo(0.5)], 0.0, 1.5) is None
    assert fo.foreign_before_stream(es, 5.0, 6.0) is None  # outside the window
    # a position-setpoint program shows as the position controller's setpoints
    pos = [echo(0.2 * k, msg=fo.POSITION_TARGET_LOCAL_NED) for k in range(3)]
    assert "3 POSITION_TARGET_LOCAL_NED" in fo.foreign_before_stream(pos, 0.0, 1.5)


def test_after_the_apps_idle_stream_every_echo_must_be_the_apps():
    mine = [echo(0.1 * k) for k in range(15)]
    assert fo.foreign_after_stream(mine, 0.0, 1.5) is None
    # PX4 leaves type_mask 0 in its echo; zero rates are the app's
    assert fo.foreign_after_stream([echo(0.1 * k, mask=0) for k in range(15)], 0.0, 1.5) is None
    mixed = mine + [echo(0.05 + 0.1 * k, rates=(0.3, 0.0, 0.0)) for k in range(15)]
    why = fo.foreign_after_stream(mixed, 0.0, 1.5)
    assert why is not None and "15 of 30" in why and "(0.300, 0.000, 0.000)" in why and "Nothing was armed" in why
    # an attitude setpoint (type_mask without ATTITUDE_IGNORE) is not the app's
    assert fo.foreign_after_stream(mine + [echo(0.01 + 0.1 * k, mask=7) for k in range(3)], 0.0, 1.5) is not None
    # one odd echo (the setpoint before the mode change) is not a stream
    assert fo.foreign_after_stream(mine + [echo(0.05, rates=(0.3, 0, 0))], 0.0, 1.5) is None


# ---------------------------------------------------------------------------- the bench vehicle
def view(t):
    return C.VehicleView(t, [0.0, 0.0, -0.1], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0], True, 12.4)


def target(t, rates, mask=128, thrust=0.0):
    return C.AttitudeTarget(t, mask, (1.0, 0.0, 0.0, 0.0), rates, thrust)


def _sampled_echoes(arrivals, tick_s=0.004, t_end_s=1.3):
    """PX4's ATTITUDE_TARGET stream at the watch rate: at each tick the newest setpoint, if
    one arrived since the last tick. ``arrivals``: (time [s], sender); the echoed senders."""
    arrivals = sorted(arrivals)
    out, i, newest = [], 0, None
    for k in range(1, int(t_end_s / tick_s) + 1):
        t = k * tick_s
        fresh = False
        while i < len(arrivals) and arrivals[i][0] <= t:
            newest, fresh, i = arrivals[i][1], True, i + 1
        if fresh:
            out.append(newest)
    return out


def _app_times(periods, t0=0.0005):
    t, out = t0, []
    for p in periods:
        out.append(t)
        t += p
    return out


@pytest.mark.parametrize("lead_ms", [0.3, 1.0, 2.5, 3.5])
def test_a_stream_locked_to_mavsdks_fixed_repeat_shows_only_with_the_jittered_idle_stream(lead_ms):
    import random

    # another program at 20 Hz whose setpoints arrive lead_ms before each of the app's
    other = [(0.0005 - lead_ms / 1000.0 + 0.05 * k, "other") for k in range(1, 27)]
    if lead_ms < 0.5:  # within one tick of MAVSDK's fixed 20 Hz repeat: hidden every time
        fixed = [(t, "app") for t in _app_times([0.05] * 26)]
        assert _sampled_echoes(other + fixed).count("other") == 0
    for seed in range(20):
        periods = fo.idle_periods(random.Random(seed), 60)
        assert all(fo.IDLE_PERIOD_S[0] <= p <= fo.IDLE_PERIOD_S[1] < 0.05 for p in periods)
        seen = _sampled_echoes(other + [(t, "app") for t in _app_times(periods)])
        assert seen.count("other") >= 10 * fo.MIN_ECHOES, (seed, seen.count("other"))
        assert seen.count("app") >= 20


def test_bench_vehicle_echoes_offboard_setpoints_disarmed_as_px4():
    import numpy as np

    cmd = C.Commander(P.ParamStore())
    cmd.on_vision(0.0)
    cmd.step(0.004, C.VehicleView(0.0, np.array([0.0, 0.0, -0.1]), np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3),
                                  True, 12.4))
    # outside OFFBOARD a setpoint is the offboard signal, not a published setpoint: no echo
    for k in range(60):
        cmd.on_attitude_target(target(0.02 * k, (0.3, 0.0, 0.0)))
    assert cmd.echo_target is None and cmd.applied_target is None
    assert cmd.handle_command(1.2, mavlink.MAV_CMD_DO_SET_MODE, (1.0, 6.0)).result == mavlink.MAV_RESULT_ACCEPTED
    assert not cmd.armed and cmd.nav == C.NavState.OFFBOARD
    # disarmed in OFFBOARD: each setpoint received is echoed (whoever sent it), none flown
    a = target(1.22, (0.3, 0.0, 0.0))
    cmd.on_attitude_target(a)
    assert cmd.echo_target is a and cmd.applied_target is None
    b = target(1.23, (0.0, 0.0, 0.0))
    cmd.on_attitude_target(b)
    assert cmd.echo_target is b


def _sim_args(*extra):
    from app.commands import sim as sim_cli

    parser = argparse.ArgumentParser()
    sim_cli.add_arguments(parser)
    return parser.parse_args(["--mocap", "none", "--mavlink-bind", "127.0.0.1:0", *extra])


@pytest.mark.realtime
@pytest.mark.timeout(60)
def test_bench_endpoint_echoes_a_second_senders_stream_and_only_on_update():
    """The bench vehicle in OFFBOARD, disarmed, with no stream: no ATTITUDE_TARGET (PX4 sends
    one only for a setpoint published since the last); another program's SET_ATTITUDE_TARGET
    from its own port and system id: echoed at the stream's 10 Hz with its body rates."""
    from app.commands import sim as sim_cli
    from sim.px4.offboard_sender import OffboardSender

    app_port = free_local_port(socket.SOCK_DGRAM)
    rt = sim_cli.build(_sim_args("--mavlink-port", str(app_port), "--mavlink-allow-sysid", "77"),
                       log=lambda *a, **k: None)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", app_port))
    sock.settimeout(0.05)
    dec = mavlink.MAVLink(None)

    def collect(span_s):
        got = []
        t_end = time.monotonic() + span_s
        while time.monotonic() < t_end:
            try:
                data = sock.recv(65535)
            except TimeoutError:
                continue
            got += [m for m in (dec.parse_buffer(data) or []) if m.get_type() in ("ATTITUDE_TARGET", "HEARTBEAT")]
        return got

    try:
        vehicle = rt.endpoint.local_address
        with OffboardSender(vehicle, sysid=77, compid=191, rate_hz=50.0, rates_rad_s=(0.3, 0.0, 0.0),
                            set_offboard=True) as sender:
            wait_until(lambda: rt.vehicle.commander.nav == C.NavState.OFFBOARD, 5.0, 0.05)
            assert rt.vehicle.commander.nav == C.NavState.OFFBOARD and not rt.vehicle.snapshot.armed
            got = [m for m in collect(2.0) if m.get_type() == "ATTITUDE_TARGET"]
            assert 14 <= len(got) <= 23, len(got)  # 10 Hz
            assert all(m.body_roll_rate == pytest.approx(0.3, abs=1e-6) and m.type_mask == 128 for m in got)
            assert sender.sent > 50
        time.sleep(0.3)  # (the last setpoint received is echoed once more, as PX4 does)
        collect(0.1)  # what arrived meanwhile
        # the stream stopped: PX4 stays in OFFBOARD (disarmed) and echoes nothing more
        got = [m for m in collect(1.5) if m.get_type() == "ATTITUDE_TARGET"]
        assert rt.vehicle.commander.nav == C.NavState.OFFBOARD and got == []
        hb = [m for m in collect(1.2) if m.get_type() == "HEARTBEAT"]
        assert hb and (hb[-1].custom_mode >> 16) & 0xFF == 6 and not hb[-1].base_mode & 128
    finally:
        sock.close()
        rt.stop()
    assert math.isfinite(rt.vehicle.snapshot.t_s)
