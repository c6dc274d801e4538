"""The simulated-time runner flies the flight loop body of the real-time app against the PX4-like
commander of ``slung sim``: the offboard sequence, the commander's land mode and land detector,
the same FlightLoop.tick for both clocks, and ``slung simulate --log``."""

import json
import threading

import numpy as np
import pytest
from helpers import run_cli

from app.core.flight import FlightComputer
from app.core.loop import FlightLoop
from app.runtime.mocap_in import Drained
from app.core.offboard import OffboardConfig, OffboardSequencer, OffboardStage
from app.runtime.realtime import RealtimeLoop
from sim.scenarios.runner import flight_config_for, initial_condition, run_scenario
from sim.px4.bench_vehicle import BenchVehicle
from sim.px4.params import ParamStore
from sim.scenarios.loader import load_scenario
from sim.scenarios.sim_link import SimTimeLink, flight_mode_name
from sim.physics.simulator import Simulator

MS = 1_000_000
SHORT_CIRCLE = {"mission": {"reference": {"duration_s": 20.0}}}


# ---- the offboard sequence (pure) -----------------------------------------------------------

def _stream(seq, t0_ms, t1_ms, in_offboard=False, step_ms=4):
    """Setpoints every step from t0 to t1 (inclusive); the orders of each poll."""
    out = []
    for t in range(t0_ms, t1_ms + 1, step_ms):
        seq.on_setpoint(t * MS)
        out.append((t, seq.poll(t * MS, in_offboard)))
    return out


def test_offboard_is_asked_once_the_stream_has_lasted_the_prestream_time():
    seq = OffboardSequencer(OffboardConfig(prestream_s=1.2))
    orders = _stream(seq, 0, 1400)
    asked = [t for t, o in orders if o.request_offboard]
    assert asked == [1200]  # exactly at 1.2 s of stream, and once while waiting for the answer
    assert seq.stage == OffboardStage.REQUESTED


def test_a_gap_in_the_stream_restarts_the_prestream():
    seq = OffboardSequencer(OffboardConfig(prestream_s=1.2, max_gap_s=0.5))
    _stream(seq, 0, 1000)
    orders = _stream(seq, 1600, 3000)  # 0.6 s gap: a new stream from 1.6 s
    asked = [t for t, o in orders if o.request_offboard]
    assert asked == [2800]


def test_a_refused_offboard_is_asked_again_after_the_retry_time_with_the_reason_reported():
    seq = OffboardSequencer(OffboardConfig(prestream_s=1.2, retry_s=1.0))
    _stream(seq, 0, 1200)
    seq.on_offboard_result(1200 * MS, False, "no setpoint stream")
    orders = _stream(seq, 1204, 2400)
    assert [t for t, o in orders if o.request_offboard] == [2200]
    texts = [e.text for e in seq.pop_events()]
    assert any("refused: no setpoint stream" in x for x in texts), texts


def test_arm_is_held_back_until_offboard_and_released_then():
    seq = OffboardSequencer(OffboardConfig(prestream_s=1.2, retry_s=1.0))
    _stream(seq, 0, 500)
    assert seq.request_arm(500 * MS) is False  # not yet in offboard
    _stream(seq, 504, 1200)
    seq.on_offboard_result(1200 * MS, True)
    seq.on_setpoint(1204 * MS)
    o = seq.poll(1204 * MS, True)  # the autopilot now reports OFFBOARD
    assert o.arm and not o.request_offboard and seq.active
    assert seq.request_arm(1300 * MS) is True  # in offboard: at once


def test_a_held_back_arm_no_longer_asked_for_is_dropped():
    seq = OffboardSequencer(OffboardConfig(prestream_s=1.2, retry_s=0.5))
    seq.on_setpoint(0)
    assert seq.request_arm(0) is False
    _stream(seq, 4, 1200)
    o = seq.poll(1204 * MS, True)
    assert not o.arm  # asked 1.2 s ago, longer than retry_s: the flight code stopped asking


def test_after_release_offboard_is_not_asked_again():
    seq = OffboardSequencer(OffboardConfig(prestream_s=1.2))
    _stream(seq, 0, 1200)
    _stream(seq, 1204, 2000, in_offboard=True)
    seq.release(2000 * MS, "land asked")
    assert not any(o.request_offboard or o.arm for _, o in _stream(seq, 2004, 5000))
    assert seq.request_arm(5000 * MS) is True  # released: the link does what it is asked
    assert seq.taken_over is None


def test_offboard_left_without_the_app_asking_is_a_takeover_for_good():
    """A pilot's switch, a ground station's mode command or PX4's failsafe: the app stops
    commanding (no OFFBOARD request, no arm, not even when OFFBOARD comes back)."""
    seq = OffboardSequencer(OffboardConfig(prestream_s=1.2))
    _stream(seq, 0, 1200)
    _stream(seq, 1204, 2000, in_offboard=True)
    assert seq.taken_over is None
    seq.poll(2004 * MS, False, "POSCTL")
    assert seq.stage == OffboardStage.TAKEN_OVER and "POSCTL" in seq.taken_over
    assert [e.kind for e in seq.pop_events()][-1] == "takeover"
    assert not any(o.request_offboard or o.arm for _, o in _stream(seq, 2008, 5000, in_offboard=False))
    assert not any(o.request_offboard or o.arm for _, o in _stream(seq, 5004, 6000, in_offboard=True))
    assert seq.request_arm(6000 * MS) is False
    seq.release(6000 * MS, "land asked")
    assert seq.stage == OffboardStage.TAKEN_OVER


def test_a_disarm_the_app_did_not_ask_for_is_a_takeover_and_an_asked_one_is_not():
    """The pilot's kill switch (forced disarm) in OFFBOARD: the vehicle stays in OFFBOARD (as
    the bench vehicle and PX4 report after a disarm), so only the armed state tells it."""
    seq = OffboardSequencer(OffboardConfig(prestream_s=1.2))
    _stream(seq, 0, 1200)
    seq.poll(1204 * MS, True, "OFFBOARD", armed=False)  # in OFFBOARD before arming: not a takeover
    assert seq.taken_over is None
    seq.poll(1208 * MS, True, "OFFBOARD", armed=True)
    seq.poll(1212 * MS, True, "OFFBOARD", armed=False)
    assert seq.stage == OffboardStage.TAKEN_OVER and "disarmed without the app asking" in seq.taken_over
    ground = OffboardSequencer(OffboardConfig(prestream_s=1.2))
    _stream(ground, 0, 1200)
    ground.poll(1204 * MS, True, "OFFBOARD", armed=True, landed=True)
    ground.poll(1208 * MS, True, "OFFBOARD", armed=False, landed=True)  # PX4's own disarm on the ground
    assert ground.taken_over is None
    asked = OffboardSequencer(OffboardConfig(prestream_s=1.2))
    _stream(asked, 0, 1200)
    asked.poll(1204 * MS, True, "OFFBOARD", armed=True)
    asked.release(1208 * MS, "kill (operator)")
    asked.poll(1212 * MS, True, "OFFBOARD", armed=False)
    assert asked.taken_over is None


def test_bad_sequencer_config_is_refused_by_name():
    with pytest.raises(ValueError, match="OffboardConfig.prestream_s"):
        OffboardConfig(prestream_s=float("nan"))


# ---- the link against the real commander ------------------------------------------------------

def _bench(scenario_name="liftoff", prestream_s=1.2):
    sc = load_scenario(scenario_name)
    sim = Simulator(sc.sim, initial=initial_condition(sc), seed=0)
    vehicle = BenchVehicle(sim, ParamStore(), steps_per_tick=4)
    return vehicle, SimTimeLink(vehicle, sequencer=OffboardSequencer(OffboardConfig(prestream_s=prestream_s)))


def test_the_commander_refuses_offboard_without_a_live_stream_and_the_link_retries():
    # the bench commander grants OFFBOARD only while setpoints arrive within COM_OF_LOSS_T (as
    # PX4): with the timeout at 0 no stream counts as live, so the request after the 0.5 s
    # pre-stream is refused with its reason; the sequence asks again one retry later, after
    # the timeout is back at PX4's default, and is granted
    vehicle, link = _bench(prestream_s=0.5)
    vehicle.params.set("COM_OF_LOSS_T", 0.0)
    for k in range(600):  # 2.4 s at 250 Hz, thrust 0 (disarmed)
        t_ns = k * 4 * MS
        if t_ns == 1000 * MS:
            vehicle.params.set("COM_OF_LOSS_T", 1.0)
        link.send_setpoint(t_ns, np.zeros(3), 0.0)
        vehicle.tick(0.004)
    off = [c for c in link.commands if c.name == "offboard"]
    assert [(round(c.t_ns / MS), c.accepted) for c in off] == [(500, False), (1500, True)], off
    assert "no setpoint stream" in off[0].text
    assert flight_mode_name(vehicle.snapshot.custom_mode) == "OFFBOARD"
    assert not vehicle.snapshot.armed


def test_liftoff_enters_offboard_after_the_prestream_then_arms():
    s = run_scenario(load_scenario("liftoff"), duration_s=3.0).summary
    ap = s["autopilot"]
    cmds = [(c["command"], c["accepted"], c["t_s"]) for c in ap["commands"]]
    assert cmds[0][:2] == ("offboard", True) and 1.2 - 1e-9 <= cmds[0][2] < 1.25, cmds
    assert cmds[1][:2] == ("arm", True) and cmds[1][2] > cmds[0][2], cmds
    takeoff = next(p for p in s["phases"] if p["phase"] == "takeoff")
    assert takeoff["t_s"] > cmds[1][2]
    texts = [x["text"] for x in ap["status_texts"]]
    assert texts.index("Mode: Offboard") < texts.index("Armed by external command")
    assert ap["offboard_at_s"] == pytest.approx(cmds[0][2])


def test_land_asked_by_the_flight_code_is_flown_by_the_commander_land_mode_to_a_land_detector_disarm():
    # the vehicle's mocap is lost from 4 s on: the flight code asks the autopilot to land; the
    # commander descends in its land mode at MPC_LAND_SPEED and its land detector says landed
    sc = load_scenario("paper-circle", {**SHORT_CIRCLE, "mocap": {"occlusions": [
        {"role": "vehicle", "t_start_s": 4.0, "t_end_s": 1000.0}]}})
    res = run_scenario(sc, duration_s=25.0, record=True)
    s, L = res.summary, res.log
    ap = s["autopilot"]
    land = [c for c in ap["commands"] if c["command"] == "land"]
    # last capture 3.995 s; the pose flown on the model for its 0.5 s ride-through (+ the stream's delay)
    assert land and land[0]["accepted"] and 3.995 + 0.5 <= land[0]["t_s"] <= 4.6, ap["commands"]
    texts = [x["text"] for x in ap["status_texts"]]
    i_land, i_detect = texts.index("Mode: Land"), texts.index("Landing detected")
    assert i_land < i_detect and any(t.startswith("Disarmed") for t in texts[i_detect:]), texts
    # after the disarm PX4 returns to the last asked mode that does not prevent arming (not
    # Land): the app's OFFBOARD (UserModeIntention::onDisarm)
    assert not ap["armed"] and ap["landed"] and ap["flight_mode"] == "OFFBOARD"
    assert s["final_phase"] == "done" and "vehicle pose lost" in s["failsafe"] and not s["crash"]
    assert abs(L["vehicle"][-1][2] - sc.sim.vehicle.leg_height_m) < 1e-6
    # the descent is the land mode's (constant MPC_LAND_SPEED), not an open-loop thrust
    v_land = ParamStore().get("MPC_LAND_SPEED")
    t, z = L["t"], L["vehicle"][:, 2]
    mid = (t > land[0]["t_s"] + 1.0) & (z > sc.sim.vehicle.leg_height_m + 0.3)  # at its steady descent
    assert mid.sum() > 50
    vz = np.diff(z[mid]) / np.diff(t[mid])
    assert np.median(-vz) == pytest.approx(v_land, rel=0.15), (np.median(-vz), v_land)
    assert np.max(-vz) < 1.5 * v_land


# ---- one loop body for both clocks ------------------------------------------------------------

class _Capture:
    """Recorder keeping what FlightLoop.tick saw and did."""

    def __init__(self):
        self.ticks = []

    def tick(self, t_ns, frames, status, command, estimate, sent_ns, **_):
        self.ticks.append((t_ns, tuple(frames), status, command))

    def event(self, *a, **k):
        pass

    def telemetry(self, *a, **k):
        pass


class _ReplayLink:
    """The recorded autopilot status, tick by tick; setpoints collected. The virtual clock of
    the real-time loop moves to the next recorded tick once the tick has sent its setpoint."""

    def __init__(self, recorded):
        self.recorded = recorded
        self.i = 0
        self.clock_ns = recorded[0][0]
        self.done = threading.Event()

    def status(self):
        return self.recorded[self.i][2]

    def send_setpoint(self, t_ns, rate, thrust):
        assert t_ns == self.recorded[self.i][0]
        self.i += 1
        if self.i < len(self.recorded):
            self.clock_ns = self.recorded[self.i][0]
        else:
            self.i -= 1
            self.done.set()

    def request_action(self, t_ns, action):
        pass

    def clock(self):
        return self.clock_ns


class _ReplayMocap:
    def __init__(self, link):
        self.link = link

    def drain(self):
        if self.link.done.is_set():
            return Drained((), None, False, ())
        return Drained(self.link.recorded[self.link.i][1], None, False, ())


def test_the_real_time_loop_gives_the_simulated_runs_commands_from_the_same_inputs():
    """The simulated-time runner and the real-time loop thread run the same FlightLoop.tick:
    the frames and status of a simulated run, replayed through RealtimeLoop (its own thread, its
    deadline schedule on a clock that steps to each recorded tick time), give bit-identical
    commands."""
    sc = load_scenario("liftoff")
    cap = _Capture()
    # offboard, arm, take-off (with the inner loop's doublets), lift-off begins
    run_scenario(sc, duration_s=9.0, recorder=cap)
    rec = cap.ticks
    assert len(rec) == 2250 and {c.phase.value for *_, c in rec} >= {"preflight", "takeoff", "liftoff"}

    link = _ReplayLink(rec)
    replay = _Capture()
    floop = FlightLoop(FlightComputer(sc.mission, flight_config_for(sc)), link, replay)
    rt = RealtimeLoop(floop, _ReplayMocap(link), rate_hz=1e9 / (rec[1][0] - rec[0][0]), clock=link.clock)
    rt.start()
    try:
        assert link.done.wait(120.0), f"real-time loop stopped at tick {link.i} of {len(rec)} ({rt.error!r})"
    finally:
        rt.stop()
    assert rt.error is None
    got = replay.ticks[:len(rec)]
    assert [t for t, *_ in got] == [t for t, *_ in rec]
    for (t, _, _, a), (_, _, _, b) in zip(rec, got, strict=True):
        assert (a.phase, a.action, a.reason) == (b.phase, b.action, b.reason), t
        assert np.array_equal(a.rate_sp_frd_rad_s, b.rate_sp_frd_rad_s) and a.thrust_norm == b.thrust_norm, t


# ---- slung simulate --log -----------------------------------------------------------------------

def _cli(*args, timeout=600):
    return run_cli("simulate", *args, timeout_s=timeout)


def test_simulate_log_writes_a_flight_log_with_every_channel_on_the_simulated_clock(tmp_path):
    from app.flightlog import read_log
    from app.flightlog import schemas as S

    path = tmp_path / "logs" / "circle.mcap"
    out = _cli("paper-circle", "--duration", "4", "--log", str(path), "--json", str(tmp_path / "s.json"))
    assert out.returncode == 1, out.stderr  # 4 s: the mission did not complete (time limit)
    st = json.loads((tmp_path / "s.json").read_text())["log_stats"]
    assert st["dropped"] == 0 and st["write_errors"] == 0, st
    assert f"flight log: {path}" in out.stdout
    log = read_log(path)
    assert not log.truncated
    missing = set(S.CHANNELS) - set(log.topics)
    assert not missing, missing
    for topic in ("/telemetry/vehicle", "/telemetry/battery", "/telemetry/status_text"):
        assert topic in log.topics, log.topics
    ticks = log["/tick"].t_ns
    assert len(ticks) == 1000 and ticks[0] == 0 and ticks[-1] == 999 * 4 * MS  # 250 Hz, simulated ns
    assert np.all(np.diff(ticks) == 4 * MS)
    kinds = {(e["kind"], e["text"]) for e in log.events}
    assert ("mode", "HOLD -> OFFBOARD") in kinds and ("action", "offboard accepted") in kinds, kinds
    clk = log.metadata["slung"]["clock"]
    assert clk["flight_clock"] == "simulated" and clk["log_time"] == "utc"  # placed at the time it was made
    assert log.metadata["simulation_summary"]["scenario"] == "paper-circle"


def test_simulate_log_refuses_more_than_one_run_and_an_existing_file(tmp_path):
    out = _cli("all", "--log", str(tmp_path / "x.mcap"), timeout=120)
    assert out.returncode == 2 and "--log" in out.stderr and "Traceback" not in out.stderr
    p = tmp_path / "y.mcap"
    p.write_bytes(b"")
    out = _cli("hover", "--log", str(p), timeout=120)
    assert out.returncode == 2 and "exists" in out.stderr and "Traceback" not in out.stderr
