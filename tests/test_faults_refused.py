"""The fault campaign's ``refused`` outcome and the outside checks of the set-up and pilot
cases, without processes: the verdict of a refusal (exit code, console, the simulator's truth),
the console checks, the arm count, the MAVLink witness's bookkeeping, the wrong configuration
the app is told, and the y-up QTM's frames."""

from __future__ import annotations

import math
import os
import tomllib

import numpy as np
import pytest

from app.benchmarks import fault_campaign as campaign
from app.core.frames import quat_to_rotmat
from app.core.mission import Geofence
from sim.bench.faults import (
    Fault, FaultInjector, MavlinkWitness, Received, acting_after, parse_command, senders, sequence_breaks,
    setpoints_after,
)
from sim.bench.qtm.axes import check_axis, position_to_axes, quat_to_axes
from sim.bench.qtm.commands import parse_parameter_groups
from sim.bench.qtm.parameters_xml import parameters_xml

REFUSAL_LINE = ("slung fly: refused before arming: mocap tilt differs from PX4's IMU by 90.0 deg: QTM's axes are "
                "not z up")


def _row(t, armed=False, on_floor=True, x=0.0):
    return [t, x, 0.0, 0.1, x + 0.3, 0.0, 0.0 if on_floor else 0.5, on_floor, armed]


def _truth(armed_at=()):
    return {"faults": {"truth": [_row(i * 0.05, armed=i in armed_at) for i in range(40)]}}


def _evaluate(case, rc, lines, stats=None, **kw):
    return campaign.evaluate(case, rc=rc, log_path=None, stats=stats if stats is not None else _truth(),
                             geofence=Geofence(), kill_ns=None, notes=[], app_lines=lines, **kw)


# ------------------------------------------------------------------------------ the refusal's verdict
def test_refusal_verdict_wants_exit_2_a_reason_with_the_words_and_no_traceback():
    lines = ["slung fly: connecting to the autopilot (udpin://127.0.0.1:9)", "check  item  value", REFUSAL_LINE]
    reason, problems = campaign.refusal_verdict(2, lines, ("z up",))
    assert problems == [] and reason.startswith("refused before arming: mocap tilt")
    # the words are looked for in every reason, the log's too, case-insensitively
    assert campaign.refusal_verdict(2, lines, ("Z UP",))[1] == []
    assert campaign.refusal_verdict(2, [], ("busy",), log_reasons=["preflight: vehicle busy"])[1] == []
    _, problems = campaign.refusal_verdict(2, lines, ("--log-dir",))
    assert len(problems) == 1 and "--log-dir" in problems[0]
    for rc, word in ((1, "exit 1"), (0, "exit 0"), (None, "still running"), (-9, "exit -9")):
        _, problems = campaign.refusal_verdict(rc, lines, ("z up",))
        assert len(problems) == 1 and word in problems[0], (rc, problems)
    _, problems = campaign.refusal_verdict(2, lines + ["Traceback (most recent call last):", "NameError: x"], ())
    assert problems == ["a traceback on the console"]
    # progress lines are not reasons
    _, problems = campaign.refusal_verdict(2, lines[:2], ())
    assert problems == ["no reason on the console or in the log"]


def test_refusal_verdict_counts_the_lines_when_asked():
    one = ["slung fly: cannot write the flight log in '/x' (choose a writable folder with --log-dir)"]
    assert campaign.refusal_verdict(2, one + [""], ("--log-dir",), max_lines=1)[1] == []
    _, problems = campaign.refusal_verdict(2, one + ["more"], ("--log-dir",), max_lines=1)
    assert problems == ["2 lines on the console (at most 1)"]


def test_console_reasons_leave_out_the_apps_progress():
    lines = ["slung fly: connecting to x", "slung fly: arming (--yes); Ctrl-C once", "slung fly: model check: ok",
             "slung fly: hand-over: identified cable 0.5 m", "t=  1.00s track  err=0.001m", REFUSAL_LINE,
             "slung fly: cannot write the flight log"]
    assert campaign.console_reasons(lines) == [REFUSAL_LINE[len("slung fly: "):], "cannot write the flight log"]


# ------------------------------------------------------------------------------ evaluate(refused)
def test_a_refusal_passes_without_a_log_when_nothing_armed():
    case = campaign.BY_NAME["qtm_y_up"]
    v = _evaluate(case, 2, [REFUSAL_LINE])
    assert v["passed"], v["problems"]
    assert v["outcome"] == "refused" and v["arms"] == 0 and v["reason"].startswith("refused before arming")


def test_a_refusal_fails_when_the_vehicle_armed_by_the_truth_or_the_exit_code_is_another():
    case = campaign.BY_NAME["qtm_y_up"]
    v = _evaluate(case, 2, [REFUSAL_LINE], stats=_truth(armed_at=range(10, 20)))
    assert not v["passed"] and any("armed" in p and "truth" in p for p in v["problems"])
    v = _evaluate(case, 1, [REFUSAL_LINE])
    assert not v["passed"] and v["outcome"] == "exit 1" and any("exit 2" in p for p in v["problems"])
    v = _evaluate(case, 2, [REFUSAL_LINE], stats={})
    assert not v["passed"] and "no truth track from the simulator" in v["problems"]
    v = _evaluate(case, 2, ["slung fly: refused before arming: the vehicle is not tracked"])
    assert not v["passed"] and any("z up" in p for p in v["problems"])


def test_a_refusal_needs_the_rows_the_case_asks_for():
    case = campaign.BY_NAME["bodies_swapped"]
    rows = ["vehicle      mocap vehicle   tracked at [0.3, 0.0, 0.0] m   ok",
            "             mocap load      tracked at [0.0, 0.0, 0.1] m   ok",
            "slung fly: refused before arming: PX4's position is 0.316 m from the mocap position (at most 0.05 m)"]
    assert _evaluate(case, 2, rows)["passed"]
    v = _evaluate(case, 2, rows[1:])
    assert not v["passed"] and any("mocap vehicle" in p for p in v["problems"])


def test_the_read_only_log_folder_case_wants_one_line_and_silence_at_the_vehicle():
    case = campaign.BY_NAME["log_dir_read_only"]
    line = [("slung fly: cannot write the flight log in '/x/logs': Operation not permitted (choose a writable folder "
             "with --log-dir); nothing was sent to the vehicle")]
    assert _evaluate(case, 2, line, witness=[])["passed"]
    v = _evaluate(case, 2, line, witness=[_rx(0, "HEARTBEAT")])
    assert not v["passed"] and any("reached the vehicle" in p for p in v["problems"])
    v = _evaluate(case, 2, line, witness=None)
    assert "no MAVLink witness" in v["problems"]


def test_ride_and_failsafe_cases_fail_on_a_second_arming_a_traceback_or_an_injectors_problem():
    case = campaign.BY_NAME["pilot_kill"]
    twice = _truth(armed_at=list(range(5, 10)) + list(range(20, 25)))
    v = _evaluate(case, 1, [], stats=twice, witness=[], marks={"pilot": 0})
    assert any("armed 2 times" in p for p in v["problems"])
    v = _evaluate(case, 1, ["Traceback (most recent call last):"], witness=[], marks={"pilot": 0})
    assert "a traceback on the app's console" in v["problems"]
    v = _evaluate(case, 1, [], witness=[], marks={"pilot": 0}, problems=["the vehicle did not accept the pilot's x"])
    assert v["problems"][0] == "the vehicle did not accept the pilot's x"


def test_the_kills_fall_is_not_judged_by_the_touchdown_count():
    dip = [_row(0.05 * i, armed=True, on_floor=(i < 10 or 20 <= i < 26 or i >= 36)) for i in range(40)]
    stats = {"faults": {"truth": dip}}
    assert campaign._touchdowns(dip) == (2, 2)
    kill = campaign.BY_NAME["pilot_kill"]
    v = _evaluate(kill, 1, [], stats=stats, witness=[], marks={"pilot": 0})
    assert not any("touched the floor" in p for p in v["problems"]) and v["load_touchdowns"] == 2
    v = _evaluate(campaign.BY_NAME["pilot_hold"], 1, [], stats=stats, witness=[], marks={"pilot": 0})
    assert any("touched the floor" in p for p in v["problems"])


def test_arm_count():
    assert campaign._arm_count(_truth()["faults"]["truth"]) == 0
    assert campaign._arm_count(_truth(armed_at=range(3, 9))["faults"]["truth"]) == 1
    assert campaign._arm_count(_truth(armed_at=[1, 2, 5, 6, 7, 30])["faults"]["truth"]) == 3


# ------------------------------------------------------------------------------ console before the hand-over
def test_the_mismatch_line_must_come_before_the_first_tracking_line():
    case = campaign.BY_NAME["cable_config_wrong"]
    said = ("slung fly: hand-over: identified cable 0.501 m (configured 0.650 m, -22.9 %), load mass 0.143 kg from "
            "the thrust (configured 0.144 kg, -0.7 %): flying the identified values; the configuration is off "
            "(cable -23 %): correct [flight] cable_length_m / load_mass_kg for the next flight")
    settle = "t=   9.00s handover      err=0.010m"
    track = "t=  10.00s track         err=0.004m T=1.41N link=armed OFFBOARD IN_AIR"
    assert campaign._console_problems(case, [settle, said, track]) == []
    late = campaign._console_problems(case, [settle, track, said])
    assert len(late) == 2 and all("after the hand-over" in p for p in late)
    assert len(campaign._console_problems(case, [settle, track])) == 2
    assert campaign._console_problems(case, [said]) == ["the app never reported tracking"] * 2
    other = said.replace("configured 0.650 m", "configured 0.500 m")
    wrong = campaign._console_problems(case, [other, track])
    assert len(wrong) == 1 and wrong[0].startswith("no line of the app's output matches") and "650" in wrong[0]


# ------------------------------------------------------------------------------ the witness
def _rx(t_ns, name, command=None, seq=0, src=("127.0.0.1", 5000), sysid=245, compid=190):
    return Received(t_ns, src, name, sysid, compid, seq, command)


def test_what_counts_as_commanding_the_vehicle():
    assert _rx(0, "COMMAND_LONG", 400).acting and _rx(0, "COMMAND_LONG", 176).acting
    assert _rx(0, "SET_MODE").acting and _rx(0, "PARAM_SET").acting
    assert not _rx(0, "COMMAND_LONG", 512).acting and not _rx(0, "COMMAND_LONG", 511).acting  # telemetry requests
    for name in ("HEARTBEAT", "SET_ATTITUDE_TARGET", "VISION_POSITION_ESTIMATE", "PARAM_REQUEST_READ"):
        assert not _rx(0, name).acting
    rx = [_rx(1, "COMMAND_LONG", 400), _rx(5, "SET_ATTITUDE_TARGET"), _rx(6, "COMMAND_LONG", 512),
          _rx(7, "SET_ATTITUDE_TARGET"), _rx(9, "COMMAND_LONG", 21)]
    assert [r.command for r in acting_after(rx, 2)] == [21]
    assert setpoints_after(rx, 6) == 1 and setpoints_after(rx, 0) == 2


def test_senders_and_sequence_breaks_tell_a_second_program_apart():
    one = [_rx(i, "SET_ATTITUDE_TARGET", seq=(250 + i) & 0xFF) for i in range(12)]     # wraps at 256
    assert sequence_breaks(one) == 0 and len(senders(one)) == 1
    two = one[:6] + [_rx(6, "HEARTBEAT", seq=17)] + one[6:]                              # interleaved counter
    assert sequence_breaks(two) == 2 and len(senders(two)) == 1
    other = one + [_rx(20, "HEARTBEAT", src=("127.0.0.1", 5001))]
    assert len(senders(other)) == 2 and sequence_breaks(other) == 0


def test_the_witness_verdict_of_the_takeover_and_the_second_app():
    hold = campaign.BY_NAME["pilot_hold"]
    ms = 1_000_000
    rx = [_rx(i * 4 * ms, "SET_ATTITUDE_TARGET", seq=i & 0xFF) for i in range(200)]          # 0 .. 0.8 s
    fig, problems = campaign._witness_verdict(hold, rx, {"pilot": 100 * ms})
    assert problems == [f"{len(rx) - 150} setpoints reached the vehicle more than 0.5 s after the pilot"]
    fig, problems = campaign._witness_verdict(hold, rx[:150], {"pilot": 100 * ms})
    assert problems == [] and fig["setpoints_after"] == 125 and fig["setpoints_late"] == 0
    fig, problems = campaign._witness_verdict(hold, rx[:150] + [_rx(700 * ms, "COMMAND_LONG", 176, seq=150)],
                                              {"pilot": 100 * ms})
    assert len(problems) == 1 and "COMMAND_LONG(176)" in problems[0]
    assert campaign._witness_verdict(hold, rx, {})[1] == ["no pilot moment recorded"]
    second = campaign.BY_NAME["second_app"]
    assert campaign._witness_verdict(second, rx, {})[1] == []
    two = rx + [_rx(900 * ms, "HEARTBEAT", src=("127.0.0.1", 5001))]
    assert any("2 senders" in p for p in campaign._witness_verdict(second, two, {})[1])


def test_the_witness_decodes_what_the_app_sends_the_vehicle():
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink.dialects.v20 import common as mavlink

    w = MavlinkWitness(9)   # the app's port: nothing is forwarded here, the decoder is called directly
    try:
        enc = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
        data = enc.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(enc)
        enc.seq += 1                      # MAVLink.send() counts; pack() alone does not
        data += enc.set_attitude_target_encode(0, 1, 1, 0, [1, 0, 0, 0], 0, 0, 0, 0.5).pack(enc)
        w._witness(data, ("127.0.0.1", 4321))
        w._witness(b"\x00garbage", ("127.0.0.1", 4321))
    finally:
        w.close()
    got = [(r.name, r.command, r.sysid, r.compid, r.seq, r.src) for r in w.received]
    assert got == [("COMMAND_LONG", 400, 245, 190, 0, ("127.0.0.1", 4321)),
                   ("SET_ATTITUDE_TARGET", None, 245, 190, 1, ("127.0.0.1", 4321))]
    assert w.received[0].acting and not w.received[1].acting


# ------------------------------------------------------------------------------ the wrong configuration
def test_the_app_is_told_another_cable_the_plant_keeps_the_missions():
    from sim.scenarios.loader import scenario_from_dict

    text = campaign.config_with_flight("bench", (("cable_length_m", 0.65),))
    data = tomllib.loads(text)
    assert data["flight"] == {"cable_length_m": 0.65} and data["mission"] == tomllib.loads(
        campaign.mission_file("bench").read_text())["mission"]
    sc = scenario_from_dict(data, name="cfg")
    assert sc.flight.cable_length_m == 0.65 and sc.sim.load.cable_length_m == 0.5


def test_a_missions_own_flight_table_gets_the_keys_and_a_key_set_there_is_refused(tmp_path):
    m = tmp_path / "m.toml"
    m.write_text('[flight]  # the nominal model\nload_mass_kg = 0.2\n\n[mission]\nstart = "floor"\n')
    data = tomllib.loads(campaign.config_with_flight(str(m), (("cable_length_m", 0.65),)))
    assert data["flight"] == {"load_mass_kg": 0.2, "cable_length_m": 0.65}
    with pytest.raises(ValueError, match="load_mass_kg"):
        campaign.config_with_flight(str(m), (("load_mass_kg", 0.3),))


# ------------------------------------------------------------------------------ a y-up QTM
def test_a_y_up_qtm_swaps_y_and_z_and_turns_the_attitude_90_deg_about_x():
    assert position_to_axes("+Z", (1.0, 2.0, 3.0)) == (1.0, 2.0, 3.0)
    assert position_to_axes("+Y", (1.0, 2.0, 3.0)) == (1.0, 3.0, -2.0)
    assert all(math.isnan(v) for v in position_to_axes("+Y", (math.nan,) * 3))
    turn = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])   # Rx(-90 deg)
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        r = quat_to_axes("+Y", q)
        assert np.allclose(quat_to_rotmat(r), turn @ quat_to_rotmat(q), atol=1e-12)
        assert np.allclose(quat_to_axes("+Z", q), q)
    # a level vehicle reads tilted by 90 deg: its body z (up) lies along the QTM world's z
    R = quat_to_rotmat(quat_to_axes("+Y", (1.0, 0.0, 0.0, 0.0)))
    assert math.degrees(math.acos(R[2, 2])) == pytest.approx(90.0)
    with pytest.raises(ValueError, match=r"\+Z, \+Y"):
        check_axis("Y")


def test_the_parameters_and_the_fault_command_set_up_a_y_up_qtm():
    groups = parse_parameter_groups(["3d"])
    kw = {"version": "1.25", "capture_rate_hz": 200.0, "bodies": (), "markers": ("load",), "body_points_mm": {}}
    assert "<AxisUpwards>+Z</AxisUpwards>" in parameters_xml(groups, **kw)
    assert "<AxisUpwards>+Y</AxisUpwards>" in parameters_xml(groups, axis_upwards="+Y", **kw)
    assert parse_command(b'{"fault": "qtm_y_up"}').kind == "qtm_y_up"

    class _Qtm:
        axis_upwards = "+Z"

    class _Sim:
        def __init__(self):
            from sim.physics.packing import pack_params
            from sim.physics.params import SimParams

            self._prm = pack_params(SimParams.default(), 0)
            self.armed = False

    qtm = _Qtm()
    inj = FaultInjector(_Sim(), qtm)
    inj.command(Fault("qtm_y_up"))
    assert qtm.axis_upwards == "+Y" and inj.figures()["applied"][0]["fault"] == "qtm_y_up"
    with pytest.raises(ValueError, match="no QTM server"):
        FaultInjector(_Sim()).command(Fault("qtm_y_up"))


def test_the_qtm_server_takes_the_axis_in_its_constructor_and_while_running():
    from sim.bench.qtm.server import QtmServer

    srv = QtmServer(["vehicle"], ["load"], port=0)
    assert srv.axis_upwards == "+Z"
    srv.axis_upwards = "+Y"
    assert srv.axis_upwards == "+Y"
    with pytest.raises(ValueError):
        srv.axis_upwards = "-Z"
    with pytest.raises(ValueError):
        QtmServer(["vehicle"], port=0, axis_upwards="z")
    assert QtmServer(["vehicle"], port=0, axis_upwards="+Y").axis_upwards == "+Y"


def test_a_y_up_servers_frames_carry_that_qtms_coordinates():
    from mocap_bridge.qtm_frames import qtm_pose_to_world
    from sim.bench.qtm.server import QtmServer

    srv = QtmServer(["vehicle"], ["load"], port=0, axis_upwards="+Y")
    got = []
    srv._submit_packed = got.append           # the frame as it would go on the wire, without a loop
    srv.submit_frame(frame_number=1, capture_time_us=0, body_pos_world_m=[(0.1, 0.2, 1.5)],
                     body_quat_wxyz=[(1.0, 0.0, 0.0, 0.0)], marker_pos_world_m=[(0.3, -0.4, 1.0)])
    (xyz, rot, _), = got[0]._bodies
    pos, quat, tracked = qtm_pose_to_world(xyz, rot)   # what the bridge makes of it
    assert tracked and np.allclose(pos, (0.1, 1.5, -0.2)) and np.allclose(got[0]._markers[0][0], (300.0, 1000.0, 400.0))
    assert math.degrees(math.acos(quat_to_rotmat(quat)[2, 2])) == pytest.approx(90.0)
    srv.axis_upwards = "+Z"
    srv.submit_frame(frame_number=2, capture_time_us=5000, body_pos_world_m=[(0.1, 0.2, 1.5)],
                     body_quat_wxyz=[(1.0, 0.0, 0.0, 0.0)], marker_pos_world_m=[(math.nan,) * 3])
    assert np.allclose(got[1]._bodies[0][0], (100.0, 200.0, 1500.0)) and math.isnan(got[1]._markers[0][0][0])


def test_the_reason_of_a_refusal_is_not_the_connection_countdown():
    case = campaign.BY_NAME["qtm_y_up"]
    lines = ["slung fly: connecting to the autopilot (udpin://127.0.0.1:9) and mocap (mode=peer)",
             "slung fly: waiting for the autopilot on udpin://127.0.0.1:9: 20 s left", REFUSAL_LINE]
    v = _evaluate(case, 2, lines)
    assert v["reason"] == REFUSAL_LINE[len("slung fly: "):], v


def test_the_apps_own_verdict_is_the_reason_before_the_phase_it_caused():
    """A stopped app: the flight computer's pose-lost landing follows from the stop; the app's
    outcome line names the stop, and that is the reason the campaign reports."""
    case = campaign.BY_NAME["app_stopped_1s"]
    stop = ("the app's process stopped for 1.07 s at t = 15.1 s (stopped, or the computer froze): PX4's "
            "offboard-loss failsafe (COM_OF_LOSS_T 0.5 s) took the vehicle meanwhile")
    lines = ["slung fly: flight computer failsafe: vehicle pose lost or stale (last sample 1.011 s ago): autopilot land",
             f"mission NOT completed: {stop}"]
    v = _evaluate(case, 1, lines)
    assert v["reason"] == stop, v
