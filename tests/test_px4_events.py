"""The bench vehicle's events protocol: PX4's health and arming-check report, read by the real
MAVSDK Events plugin (component metadata over MAVLink FTP, then EVENT messages), as the app
reads it from a real PX4 (``app/runtime/mavsdk_link.py`` ``_watch_arming_checks``).

The message definitions the installed pymavlink lacks are checked against the CRC_EXTRA
values of MAVLink's common.xml (the C headers' ``MAVLINK_MSG_ID_*_CRC``); the FTP server and
the event sender are checked on their own, without a network.
"""

from __future__ import annotations

import asyncio
import json
import struct
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sim.px4 import events as EV
from sim.px4 import mavlink_extra as MX
from sim.px4.mavlink_ftp import (CMD_BURST_READ_FILE, CMD_OPEN_FILE_RO, CMD_READ_FILE, CMD_TERMINATE_SESSION,
                                 ERR_EOF, ERR_FILE_NOT_FOUND, RSP_ACK, RSP_NAK, FtpPayload, FtpServer)


# ---------------------------------------------------------------------------- no network
def test_message_crc_extras_are_mavlinks():
    # common.xml's values (MAVLINK_MSG_ID_<NAME>_CRC in the generated C headers)
    assert {m.msgname: m.crc_extra for m in MX.ALL} == {
        "COMPONENT_METADATA": 182, "EVENT": 160, "CURRENT_EVENT_SEQUENCE": 106, "REQUEST_EVENT": 33,
        "RESPONSE_EVENT_ERROR": 77}
    # the algorithm against a message pymavlink knows
    assert MX.crc_extra("TIMESYNC", [("int64_t", "tc1"), ("int64_t", "ts1")]) \
        == mavlink.MAVLink_timesync_message.crc_extra


def test_extra_messages_round_trip_through_pymavlinks_decoder():
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    e = MX.Event(0, 0, (1 << 24) | 16642797, 1234, 7, 0x33, [1, 2, 3] + [0] * 37)
    d = mavlink.MAVLink(None).decode(bytearray(e.pack(mav)))
    assert d.get_type() == "EVENT"
    assert (d.id, d.event_time_boot_ms, d.sequence, d.log_levels) == ((1 << 24) | 16642797, 1234, 7, 0x33)
    assert list(d.arguments[:4]) == [1, 2, 3, 0]
    c = mavlink.MAVLink(None).decode(bytearray(MX.ComponentMetadata(5, 99, "mftp://a/b.json").pack(mav)))
    uri = c.uri.decode() if isinstance(c.uri, bytes) else c.uri
    assert (c.time_boot_ms, c.file_crc, uri) == (5, 99, "mftp://a/b.json")
    r = mavlink.MAVLink(None).decode(bytearray(MX.RequestEvent(1, 1, 65535, 2).pack(mav)))
    assert (r.target_system, r.first_sequence, r.last_sequence) == (1, 65535, 2)
    # a corrupted byte fails the CRC, as for any known message
    buf = bytearray(e.pack(mav))
    buf[12] ^= 0xFF
    with pytest.raises(mavlink.MAVError):
        mavlink.MAVLink(None).decode(buf)


def _req(seq, opcode, session=0, offset=0, data=b"", size=None):
    return FtpPayload(seq, session, opcode, len(data) if size is None else size, 0, 0, offset, data).encode()


def test_ftp_server_serves_a_file_by_burst_and_by_read_then_eof():
    content = bytes(range(256)) * 5  # 1280 bytes: 6 packets
    srv = FtpServer({"etc/x.json": content})
    [ack] = srv.handle(_req(10, CMD_OPEN_FILE_RO, data=b"etc/x.json\0"))
    assert (ack.opcode, ack.req_opcode, ack.seq) == (RSP_ACK, CMD_OPEN_FILE_RO, 11)
    assert struct.unpack("<I", ack.data)[0] == len(content)
    burst = srv.handle(_req(11, CMD_BURST_READ_FILE, session=ack.session, size=239))
    assert b"".join(p.data for p in burst) == content
    assert [p.seq for p in burst] == list(range(12, 12 + len(burst)))
    assert [p.burst_complete for p in burst] == [0] * (len(burst) - 1) + [1]
    [part] = srv.handle(_req(20, CMD_READ_FILE, session=ack.session, offset=300, size=10))
    assert part.data == content[300:310] and part.offset == 300
    [eof] = srv.handle(_req(21, CMD_READ_FILE, session=ack.session, offset=len(content), size=10))
    assert (eof.opcode, eof.data[0]) == (RSP_NAK, ERR_EOF)
    [bye] = srv.handle(_req(22, CMD_TERMINATE_SESSION, session=ack.session))
    assert bye.opcode == RSP_ACK
    [nf] = srv.handle(_req(23, CMD_OPEN_FILE_RO, data=b"etc/none.json\0"))
    assert (nf.opcode, nf.data[0]) == (RSP_NAK, ERR_FILE_NOT_FOUND)


def test_report_encodes_summary_checks_and_health_and_resends_on_request():
    s = EV.EventSender()
    checks = [EV.ArmingCheck("check_modes_offboard_signal", EV.modes("offboard"), "system")]
    msgs = s.report(1000, checks, ("accel", "gyro"))
    assert [m.sequence for m in msgs] == [0, 1, 2]
    summary, check, health = msgs
    assert summary.id == (1 << 24) | EV.ARMING_SUMMARY[1]
    chunk, err, warn, can_arm, can_run = struct.unpack_from("<BIIII", bytes(summary.arguments))
    assert err == 1 << EV.HEALTH["system"][0]
    assert not can_arm & EV.modes("offboard") and can_arm & EV.modes("posctl")
    assert not can_arm & EV.modes("land") and can_run & EV.modes("land")  # Land prevents arming
    assert struct.unpack_from("<IB", bytes(check.arguments)) == (EV.modes("offboard"), EV.HEALTH["system"][0])
    assert check.log_levels == 0x33 and summary.log_levels == 0x88
    assert health.id == (1 << 24) | EV.HEALTH_SUMMARY[1]
    again = s.on_request(1, 2, 255, 190)
    assert [m.sequence for m in again] == [1, 2]
    [missing] = s.on_request(40, 40, 255, 190)
    assert missing.get_type() == "RESPONSE_EVENT_ERROR" and missing.sequence == 40


def test_definitions_name_every_event_the_sender_uses_and_map_every_reported_mode():
    d = EV.event_definitions()["components"]["1"]
    ids = {int(k) for g in d["event_groups"].values() for k in g["events"]}
    assert {sub for sub, _ in EV.CHECK_EVENTS.values()} | {EV.ARMING_SUMMARY[1], EV.HEALTH_SUMMARY[1]} <= ids
    from sim.px4.commander import _NAV_CUSTOM
    mapped = {cm for modes in d["navigation_mode_groups"]["groups"].values() for cm in modes}
    for main, sub in _NAV_CUSTOM.values():
        assert (int(sub) << 24) | (int(main) << 16) in mapped
    files = EV.metadata_files()
    general = json.loads(files[EV.GENERAL_PATH])
    assert general["metadataTypes"][0]["uri"] == f"mftp://{EV.EVENTS_PATH}"


# ---------------------------------------------------------------------------- real MAVSDK
@pytest.mark.realtime
@pytest.mark.timeout(60)
async def test_mavsdk_events_plugin_reports_the_bench_vehicles_failing_checks_by_mode():
    """Through the real MAVSDK: metadata downloaded over FTP, the report for the current mode.
    Without vision: the heading and position checks fail; with vision, in OFFBOARD with no
    setpoints: only "No offboard signal"; with an idle setpoint stream: armable."""
    from mavsdk.asyncio.plugins.events import EventsAsync
    from mavsdk.plugins.offboard import AttitudeRate

    from test_px4_mavsdk import app_link

    async with app_link() as (b, system, (action, tel, mocap, offboard, _)):
        events = EventsAsync(system)
        latest = {}

        async def watch():
            async for rep in events.subscribe_health_and_arming_checks():
                m = rep.current_mode_intention
                latest["r"] = (str(m.mode_name), bool(m.can_arm_or_run), [str(p.message) for p in m.problems])

        task = asyncio.create_task(watch())
        try:
            async def until(pred, what, timeout_s=15.0):
                t_end = time.monotonic() + timeout_s
                while time.monotonic() < t_end:
                    if "r" in latest and pred(*latest["r"]):
                        return latest["r"]
                    await asyncio.sleep(0.05)
                raise AssertionError(f"no report with {what}: last {latest.get('r')}")

            # Hold without vision: heading, local and global position
            _, can, problems = await until(lambda n, c, p: "Heading estimate not stable" in p, "the heading check")
            assert not can
            assert "Navigation error: No valid position estimate" in problems
            b.start_vision(mocap)
            await b.wait_for(lambda: b.snap.vision_ok, 3.0, "vision fused")
            # with an idle setpoint stream (the app's pre-flight keepalive), in OFFBOARD: armable
            await offboard.set_attitude_rate(AttitudeRate(0.0, 0.0, 0.0, 0.0))
            await offboard.start()
            await b.wait_for(lambda: b.commander.nav.name == "OFFBOARD", 3.0, "OFFBOARD")
            await until(lambda n, c, p: n == "Offboard" and c and not p, "OFFBOARD armable with the setpoint stream")
            # the stream ends with PX4 left in OFFBOARD (where it is after a landing, its
            # user-mode intention; destroying the plugin ends MAVSDK's re-sending without the
            # Hold request of offboard.stop()): PX4's own words
            offboard._plugin.destroy()
            name, can, problems = await until(lambda n, c, p: "No offboard signal" in p, "no offboard signal")
            assert name == "Offboard" and not can and problems == ["No offboard signal"]
            assert b.commander.nav.name == "OFFBOARD"
        finally:
            task.cancel()
            with pytest.raises(asyncio.CancelledError):
                await task
