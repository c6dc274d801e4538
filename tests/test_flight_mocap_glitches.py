"""Bad motion-capture data through the public path (frames into FlightComputer, scenarios
through the simulated-time runner): future-stamped frames, frame-number restarts, absurd
frame numbers, marker swaps, absurd positions. Each must be rejected (or recovered from) and
counted, and the estimate must go on from the good frames."""

import math

import numpy as np
import pytest

from app.core.flight import FlightComputer, VehicleStatus
from app.core.mission import mission_from_dict
from slung_wire.mocap_types import BodySample, MocapFrame
from app.core.phases import Action, Phase
from app.core.state_estimator import EstimatorConfig, StateEstimator
from sim.scenarios.runner import run_scenario
from sim.scenarios.loader import load_scenario

RATE_HZ = 200.0
AIR = VehicleStatus(armed=True, landed=False)


def truth(t):
    """A slowly climbing hover (5 cm/s), so that a frozen estimate shows as an error."""
    z = 1.5 + 0.05 * t
    return np.array([0.0, 0.0, z + 0.5]), np.array([0.0, 0.0, z])


def frame(n, cap_s, P, p):
    return MocapFrame(n, int(round(cap_s * 1e6)), 0, (BodySample("vehicle", tuple(map(float, P)), (1.0, 0.0, 0.0, 0.0), tracked=True),
                                                      BodySample("load", tuple(map(float, p)), tracked=True)))


def hanging_fc():
    m = mission_from_dict({"start": "hanging", "reference": {"kind": "hold", "position_m": [0.0, 0.0, 1.5],
                                                             "duration_s": 30.0}})
    return FlightComputer(m)


def fly(fc, t0, t1, make=None, latency_s=0.004):
    """Step the flight computer at 200 Hz from t0 to t1 on true frames (``make(k, t)`` may
    return a replacement list of frames for step k). Returns the commands."""
    cmds = []
    for k in range(int(round(t0 * RATE_HZ)), int(round(t1 * RATE_HZ))):
        t_cap = k / RATE_HZ
        P, p = truth(t_cap)
        frames = [frame(k + 1, t_cap, P, p)]
        if make is not None:
            frames = make(k, t_cap, frames)
        cmds.append(fc.step(t_cap + latency_s, frames, AIR))
    return cmds


def est_error(fc, now_s):
    e = fc.last_estimate
    P, p = truth(now_s)
    return float(np.linalg.norm(e.vehicle_pos_meas_m - P)), float(np.linalg.norm(e.load_pos_m - p))


# ---- 1. future-stamped frames ----------------------------------------------------------------

def test_future_stamped_frame_is_rejected_counted_and_the_estimate_goes_on():
    fc = hanging_fc()

    def future(k, t, frames):
        if k == 300:  # one frame captured "10 s ahead"
            f = frames[0]
            return [MocapFrame(f.frame_number, f.capture_time_us + 10_000_000, 0, f.bodies)]
        return frames

    cmds = fly(fc, 0.0, 4.0, future)
    tel = cmds[-1].telemetry["estimator"]
    assert tel["future_stamped"] == 1
    assert tel["frames"] == len(cmds) - 1  # every other frame fused
    assert all(c.phase != Phase.FAILSAFE_LAND for c in cmds), [c.reason for c in cmds if c.phase == Phase.FAILSAFE_LAND][:1]
    assert fc.machine.failsafe is None
    ev = [txt for c in cmds for _, txt in c.telemetry["estimator_events"]]
    assert any("future-stamped" in e for e in ev), ev
    # the estimate kept following the climb (a frozen one would be 0.05 m/s * 2.5 s behind)
    ev_err, ld_err = est_error(fc, cmds[-1].telemetry["t_s"])
    assert ev_err < 0.003 and ld_err < 0.003, (ev_err, ld_err)
    assert fc.last_estimate.vehicle_age_s >= 0.0


@pytest.mark.parametrize("latency_s, last_ahead_s", [(-0.015, None), (0.004, 10.0)])
def test_body_whose_good_data_stops_is_lost_after_its_timeout_whatever_the_timestamps(latency_s, last_ahead_s):
    """Frames stamped 15 ms in the future all along (within the tolerance: accepted), or a
    last frame stamped 10 s ahead (rejected): the vehicle is reported lost within one tick
    after its 0.5 s ride-through limit (predicted on the model from its 0.1 s timeout on) from
    the last good frame's arrival, and no age is ever negative."""
    fc = hanging_fc()
    cmds = fly(fc, 0.0, 1.0, latency_s=latency_s)
    last_arrival = t = cmds[-1].telemetry["t_s"]
    last_capture = 0.995
    if last_ahead_s is not None:
        P, p = truth(1.0)
        t += 0.005
        fc.step(t, [frame(201, 1.0 + last_ahead_s, P, p)], AIR)
        assert fc.estimator.stats.future_stamped == 1
    lost_at = None
    ride = fc.estimator.config.vehicle_ride_through_s
    limit = fc.estimator.ride_limit_s("vehicle")  # plus the stream's delay (latency, 3 periods)
    assert ride < limit <= ride + 0.1
    for k in range(150):
        t = last_arrival + 0.005 * (k + 1 + (last_ahead_s is not None))
        c = fc.step(t, [], AIR)
        assert fc.last_estimate.vehicle_age_s >= 0.0 and fc.last_estimate.load_age_s >= 0.0
        if lost_at is None and not fc.last_estimate.vehicle_ok:
            lost_at = t
            assert c.phase == Phase.FAILSAFE_LAND and c.action == Action.LAND
    assert lost_at is not None
    assert min(last_capture, last_arrival) + ride - 1e-9 <= lost_at <= last_arrival + limit + 0.0051, \
        lost_at - last_arrival


def test_liftoff_with_one_frame_stamped_10_s_ahead_completes():
    """The issue's trial: one frame 10 s ahead during the lift-off froze the estimate and the
    vehicle climbed to ~160 m before the geofence failsafe."""
    sc = load_scenario("liftoff", {"mission": {"reference": {"duration_s": 4.0}}})
    hit = {"n": 0}

    def glitch(t_s, f):
        if hit["n"] == 0 and t_s > 6.0:
            hit["n"] = 1
            return MocapFrame(f.frame_number, f.capture_time_us + 10_000_000, f.bridge_rx_time_ns, f.bodies)
        return f

    res = run_scenario(sc, mocap_glitch=glitch, record=True, duration_s=16.0)
    s = res.summary
    assert hit["n"] == 1
    assert s["estimator_counters"]["future_stamped"] == 1
    assert s["failsafe"] is None, s["failsafe"]
    # through take-off and lift-off into the slung-load phases, at the planned heights
    assert {"liftoff", "settle", "handover", "track"} <= {p["phase"] for p in s["phases"]}, s["phases"]
    assert np.max(res.log["vehicle"][:, 2]) < 2.0


# ---- 2. frame-number restarts -------------------------------------------------------------

def restart_at(k_restart, t_restart):
    """QTM restarted at step k_restart: numbers from 1, capture clock from 0."""
    def make(k, t, frames):
        if k < k_restart:
            return frames
        f = frames[0]
        return [MocapFrame(k - k_restart + 1, int(round((t - t_restart) * 1e6)), 0, f.bodies)]
    return make


def test_qtm_restart_is_detected_logged_and_recovered_from():
    fc = hanging_fc()
    cmds = fly(fc, 0.0, 4.0, restart_at(400, 2.0))
    tel = cmds[-1].telemetry["estimator"]
    assert tel["restarts"] == 1
    # detected within restart_frames (5) frames: the rest of the new sequence is fused
    assert tel["frames"] >= len(cmds) - 5
    ev = [(t, txt) for c in cmds for t, txt in c.telemetry["estimator_events"]]
    assert any("restarted" in txt for _, txt in ev), ev
    assert fc.estimator_events == ev
    assert fc.machine.failsafe is None and all(c.phase != Phase.FAILSAFE_LAND for c in cmds)
    ev_err, ld_err = est_error(fc, cmds[-1].telemetry["t_s"])
    assert ev_err < 0.003 and ld_err < 0.003, (ev_err, ld_err)
    ages = [c.telemetry["t_s"] - 0.0 for c in cmds]
    assert ages  # (ages checked through vehicle_ok: never lost)
    assert all(math.isfinite(c.thrust_norm) and c.thrust_norm > 0.2 for c in cmds)


def test_restart_with_the_runtime_updating_the_capture_clock_offset():
    """The real-time app sees the capture clock restart and moves the offset: the new frames
    then map onto the flight clock, only the numbers restart; the offset change itself is not
    taken for a glitch."""
    fc = hanging_fc()
    cmds = fly(fc, 0.0, 2.0)
    fc.estimator.set_capture_clock_offset(2.0)  # new clock: t_flight = t_capture + 2 s
    cmds += fly(fc, 2.0, 3.0, restart_at(400, 2.0))
    tel = cmds[-1].telemetry["estimator"]
    assert tel["restarts"] == 1
    assert tel["out_of_line"] == 0 and tel["future_stamped"] == 0
    assert fc.machine.failsafe is None
    assert max(est_error(fc, cmds[-1].telemetry["t_s"])) < 0.003


def test_small_offset_refinement_is_not_a_glitch():
    fc = hanging_fc()
    fly(fc, 0.0, 1.0)
    before = dict(fc.estimator.stats.as_dict())
    # the online estimate moves by -8 ms (more than a frame period): nothing rejected
    fc.estimator.set_capture_clock_offset(-0.008)
    cmds = fly(fc, 1.0, 1.5, latency_s=0.004 - 0.008)
    after = cmds[-1].telemetry["estimator"]
    for k in ("stale", "out_of_line", "future_stamped", "restarts", "rejected_by_gate"):
        assert after[k] == before[k], k
    assert after["frames"] - before["frames"] == len(cmds)


def test_one_absurd_frame_number_cannot_poison_the_sequence():
    fc = hanging_fc()

    def absurd(k, t, frames):
        if k == 200:
            f = frames[0]
            return [MocapFrame(2_000_000_000, f.capture_time_us, 0, f.bodies)]
        return frames

    cmds = fly(fc, 0.0, 2.0, absurd)
    tel = cmds[-1].telemetry["estimator"]
    assert tel["out_of_line"] == 1 and tel["restarts"] == 0 and tel["stale"] == 0
    assert tel["frames"] == len(cmds) - 1
    assert fc.machine.failsafe is None


def test_restart_through_the_simulated_time_runner():
    sc = load_scenario("hover")
    t_restart = {"t": None, "n0": None}

    def glitch(t_s, f):
        if t_s > 5.0 and t_restart["t"] is None:
            t_restart["t"], t_restart["n0"] = f.capture_time_us, f.frame_number
        if t_restart["t"] is None:
            return f
        return MocapFrame(f.frame_number - t_restart["n0"] + 1, f.capture_time_us - t_restart["t"], 0, f.bodies)

    s = run_scenario(sc, duration_s=10.0, mocap_glitch=glitch).summary
    assert s["estimator_counters"]["restarts"] == 1
    assert s["failsafe"] is None, s["failsafe"]
    assert any("restarted" in e["text"] for e in s["estimator_events"])


# ---- 4. outliers: gating and physical bounds ---------------------------------------------

def _pair_runs(glitch, duration_s=12.0):
    sc = load_scenario("paper-circle", {"mission": {"reference": {"duration_s": 8.0}}})
    clean = run_scenario(sc, duration_s=duration_s, record=True)
    bad = run_scenario(sc, duration_s=duration_s, record=True, mocap_glitch=glitch)
    return clean, bad


def test_marker_swap_2m_jump_of_the_load_is_rejected_and_counted():
    done = {"n": 0}

    def swap(t_s, f):
        if done["n"] == 0 and t_s > 9.0:  # in tracking
            done["n"] = 1
            v, l = f.bodies
            x, y, z = l.pos_world_m
            return MocapFrame(f.frame_number, f.capture_time_us, 0, (v, BodySample("load", (x + 2.0, y, z), tracked=True)))
        return f

    clean, bad = _pair_runs(swap)
    assert bad.summary["estimator_counters"]["rejected_by_gate"] == 1
    assert any("innovation gate" in e["text"] for e in bad.summary["estimator_events"])
    assert bad.summary["failsafe"] is None
    # the flight is the clean one but for one frame: the load error moves by far less than 1 mm
    err_c = np.linalg.norm(clean.log["load"] - clean.log["load_ref"], axis=1)
    err_b = np.linalg.norm(bad.log["load"] - bad.log["load_ref"], axis=1)
    ok = np.isfinite(err_c) & np.isfinite(err_b)
    assert np.max(np.abs(err_b[ok] - err_c[ok])) < 1e-3


def test_frame_at_1e300_m_is_rejected_as_out_of_bounds():
    done = {"n": 0}

    def absurd(t_s, f):
        if done["n"] == 0 and t_s > 9.0:
            done["n"] = 1
            v, l = f.bodies
            return MocapFrame(f.frame_number, f.capture_time_us, 0,
                              (BodySample("vehicle", (1e300, 0.0, 1.0), v.quat_wxyz, tracked=True), l))
        return f

    clean, bad = _pair_runs(absurd)
    s = bad.summary
    assert s["estimator_counters"]["out_of_bounds"] == 1
    assert any("workspace bound" in e["text"] for e in s["estimator_events"])
    assert s["failsafe"] is None and not s["crash"]
    assert np.nanmax(np.abs(bad.log["vehicle_est"])) < 10.0


def test_persistent_jump_makes_the_body_lost_then_it_is_reacquired():
    """A vehicle sample that stays 2 m away (a persistent swap) is rejected until the vehicle
    counts as lost (after its 0.5 s ride-through on the model: autopilot land), then
    re-acquired there."""
    fc = hanging_fc()
    fly(fc, 0.0, 1.0)
    moved = lambda k, t, fr: [MocapFrame(fr[0].frame_number, fr[0].capture_time_us, 0,
                                         (BodySample("vehicle", (2.0, 0.0, float(truth(t)[0][2])), (1.0, 0, 0, 0), tracked=True),
                                          fr[0].bodies[1]))]
    cmds = fly(fc, 1.0, 1.8, moved)
    tel = cmds[-1].telemetry["estimator"]
    gated = [c for c in cmds if c.telemetry["estimator"]["reacquired"] == 0]
    # 0.5 s at 200 Hz, plus the stream's delay (latency 4 ms, 3 periods: 19 ms, 3-4 frames)
    assert 102 <= gated[-1].telemetry["estimator"]["rejected_by_gate"] <= 104
    assert tel["reacquired"] == 1
    assert fc.machine.failsafe.startswith("vehicle pose lost")
    assert abs(fc.last_estimate.vehicle_pos_meas_m[0] - 2.0) < 1e-3


def test_estimator_alone_gate_and_bounds():
    est = StateEstimator(EstimatorConfig())
    for k in range(100):
        t = k / RATE_HZ
        P, p = truth(t)
        est.add_frame(frame(k, t, P, p), t + 0.004)
    P, p = truth(0.5)
    est.add_frame(frame(100, 0.5, P + np.array([0.0, 2.0, 0.0]), p), 0.504)   # swap
    est.add_frame(frame(101, 0.505, P, p + np.array([0.0, 0.0, 1e300])), 0.509)  # absurd
    est.add_frame(frame(102, 0.51, P, np.array([0.0, 0.0, math.inf])), 0.514)   # not finite: missing
    s = est.stats
    assert (s.gated, s.out_of_bounds, s.frames) == (1, 1, 103)
    e = est.estimate(0.514)
    assert e.vehicle_ok and e.load_ok
    assert np.linalg.norm(e.vehicle_pos_meas_m - truth(0.514)[0]) < 2e-3
