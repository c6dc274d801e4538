"""Mocap model: rate, frame numbers, timestamps, latency, noise and dropout statistics."""

from __future__ import annotations

import dataclasses as dc
import math

import numpy as np
import pytest

from app.core.frames import quat_angle_between
from sim.physics.mocap_model import MocapModel
from sim.physics.params import MocapParams, Occlusion, SimParams
from sim.physics.simulator import InitialCondition, Simulator


def _run(mp: MocapParams, duration_s: float, seed: int = 0, swing: float = 0.2):
    p = dc.replace(SimParams.default(), mocap=mp)
    sim = Simulator(p, InitialCondition.hovering(p, pos_m=(0.5, -0.3, 2.0), swing_rad=swing))
    model = MocapModel(p.mocap, seed=seed)
    got, truth = [], {0: sim.state}
    got += [(a, 0.0, f) for a, f in model.poll(sim.state)]  # capture starts at t = 0
    n = int(round(duration_s / p.dt_s))
    for _ in range(n):
        sim.step()
        s = sim.state
        truth[round(s.t_s * 1e6)] = s
        for avail, frame in model.poll(s):
            got.append((avail, s.t_s, frame))
    return got, truth, model


def test_rate_frame_numbers_timestamps_and_latency():
    mp = MocapParams(rate_hz=200.0, latency_s=0.0065, latency_jitter_s=0.0005, first_frame_number=7,
                     clock_offset_us=1_000_000)
    got, _, model = _run(mp, 2.0)
    frames = [f for _, _, f in got]
    nums = np.array([f.frame_number for f in frames])
    cap_us = np.array([f.capture_time_us for f in frames])
    np.testing.assert_array_equal(np.diff(nums), 1)
    assert nums[0] == 7
    np.testing.assert_array_equal(np.diff(cap_us), 5000)  # 200 Hz exactly
    assert cap_us[0] == 1_000_000
    lat = np.array([a - (f.capture_time_us - 1_000_000) * 1e-6 for a, _, f in got])
    assert lat.min() >= 0.0065 - 1e-9 and lat.max() <= 0.0070 + 1e-9
    assert 0.0066 < lat.mean() < 0.0069  # uniform jitter in [0, 0.5 ms]
    # delivered when available (poll once per 1 ms step), never early, in order
    seen = np.array([t for _, t, _ in got])
    avail = np.array([a for a, _, _ in got])
    assert np.all(seen >= avail - 1e-9) and np.all(seen - avail < 0.001 + 1e-9)
    assert np.all(np.diff(avail) >= 0)
    assert len(frames) == pytest.approx(2.0 * 200 - 0.007 * 200, abs=2)
    assert model.frames_captured == 401


def test_noise_and_sampling_at_capture_time():
    mp = MocapParams(pos_noise_m=0.001, att_noise_rad=math.radians(0.5), latency_jitter_s=0.0)
    got, truth, _ = _run(mp, 3.0, swing=0.3)
    errs, angs = [], []
    for _, _, f in got:
        t_us = f.capture_time_us
        s = truth.get(t_us)  # capture times fall on physics steps here (5 ms = 5 steps)
        assert s is not None
        v = f.body("vehicle")
        ld = f.body("load")
        assert v.tracked and ld.tracked
        errs.append(np.array(v.pos_world_m) - s.vehicle_pos_m)
        errs.append(np.array(ld.pos_world_m) - s.load_pos_m)
        angs.append(quat_angle_between(v.quat_wxyz, s.vehicle_quat_wxyz))
        assert all(math.isnan(c) for c in ld.quat_wxyz)  # the load is a marker
    e = np.array(errs)
    assert np.all(np.abs(e.mean(axis=0)) < 3 * 0.001 / math.sqrt(len(e)) + 1e-5)
    np.testing.assert_allclose(e.std(axis=0), 0.001, rtol=0.1)
    # rotation-angle of 3 Gaussian components: RMS = sqrt(3) sigma
    assert math.sqrt(np.mean(np.square(angs))) == pytest.approx(math.sqrt(3) * math.radians(0.5), rel=0.1)


def test_samples_the_truth_at_the_capture_time_not_the_physics_step():
    """At 240 Hz the capture times fall between the 1 ms physics steps. The reported position
    must be the truth at the capture time: compared with a cubic Hermite interpolation of the
    truth (positions and velocities at the bracketing steps), within O(a dt^2)."""
    mp = MocapParams(rate_hz=240.0, pos_noise_m=0.0, att_noise_rad=0.0, latency_jitter_s=0.0)
    p = dc.replace(SimParams.default(), mocap=mp)
    sim = Simulator(p, InitialCondition.hovering(p, pos_m=(0, 0, 2.0), swing_rad=0.4))
    model = MocapModel(mp)
    hist = [sim.state]
    frames = []
    for _ in range(1000):
        sim.step()
        hist.append(sim.state)
        frames += [f for _, f in model.poll(hist[-1])]
    ts = np.array([s.t_s for s in hist])
    worst = naive = 0.0
    for f in frames:
        tk = f.capture_time_us * 1e-6
        i = int(np.searchsorted(ts, tk - 1e-12)) - 1
        a, b = hist[max(i, 0)], hist[i + 1]
        h = b.t_s - a.t_s
        s_ = (tk - a.t_s) / h
        h00, h10, h01, h11 = 2 * s_**3 - 3 * s_**2 + 1, s_**3 - 2 * s_**2 + s_, -2 * s_**3 + 3 * s_**2, s_**3 - s_**2
        true = h00 * a.load_pos_m + h10 * h * a.load_vel_m_s + h01 * b.load_pos_m + h11 * h * b.load_vel_m_s
        worst = max(worst, float(np.max(np.abs(np.array(f.body("load").pos_world_m) - true))))
        naive = max(naive, float(np.max(np.abs(b.load_pos_m - true))))
    assert len(frames) > 200
    assert worst < 2e-6
    assert naive > 1e-4  # sampling at the step would be visibly off: the check has teeth


def test_dropout_statistics_and_scripted_occlusion():
    mp = MocapParams(dropout_prob_vehicle=0.05, dropout_prob_load=0.2, frame_drop_prob=0.1,
                     occlusions=(Occlusion("load", 1.0, 1.5),))
    got, _, model = _run(mp, 10.0, seed=4)
    frames = [f for _, _, f in got]
    n_cap = model.frames_captured
    # whole-frame drops show as gaps in frame numbers
    nums = np.array([f.frame_number for f in frames])
    gaps = int(np.sum(np.diff(nums) - 1))
    # every capture is delivered, dropped or still in flight; only drops after the last
    # delivered frame (within the latency window) are not gaps
    assert len(frames) + model.frames_dropped + model.pending == n_cap
    assert 0 < gaps <= model.frames_dropped <= gaps + 3
    frac_drop = model.frames_dropped / n_cap
    assert abs(frac_drop - 0.1) < 4 * math.sqrt(0.1 * 0.9 / n_cap)
    in_occ = [f for f in frames if 1.0 <= f.capture_time_us * 1e-6 < 1.5]
    assert in_occ and all(not f.body("load").tracked for f in in_occ)
    for f in in_occ:
        assert all(math.isnan(c) for c in f.body("load").pos_world_m) and math.isnan(f.body("load").residual_mm)
    outside = [f for f in frames if not 1.0 <= f.capture_time_us * 1e-6 < 1.5]
    for role, prob in (("vehicle", 0.05), ("load", 0.2)):
        lost = np.mean([not f.body(role).tracked for f in outside])
        assert abs(lost - prob) < 4 * math.sqrt(prob * (1 - prob) / len(outside)), (role, lost)
    # a lost body is still in the frame, in configuration order
    assert all([b.role for b in f.bodies] == ["vehicle", "load"] for f in frames)


def test_bad_mocap_parameters_are_named():
    with pytest.raises(ValueError, match="rate_hz"):
        MocapParams(rate_hz=0.0)
    with pytest.raises(ValueError, match="dropout_prob_load"):
        MocapParams(dropout_prob_load=1.5)
    with pytest.raises(ValueError, match="t_end_s"):
        Occlusion("load", 2.0, 1.0)
    with pytest.raises(ValueError, match="role"):
        MocapModel(MocapParams(), roles=("vehicle", "cat"))


def test_poll_horizon_hands_over_frames_before_they_are_due_in_order():
    """poll(state, horizon_s) returns the frames available by t + horizon (for a real-time
    sender that releases each at its own time), never one beyond, in order, none twice."""
    mp = MocapParams(rate_hz=200.0, latency_s=0.0065, latency_jitter_s=0.0005)
    p = dc.replace(SimParams.default(), mocap=mp)
    sim = Simulator(p, InitialCondition.hovering(p, pos_m=(0, 0, 2.0)))
    model = MocapModel(mp, seed=2)
    h = 0.004
    got = []
    for _ in range(250):
        sim.step(4)
        t = sim.state.t_s
        for avail, f in model.poll(sim.state, horizon_s=h):
            assert avail <= t + h + 1e-12
            got.append((avail, t, f))
    nums = [f.frame_number for _, _, f in got]
    assert nums == sorted(set(nums)) and len(nums) >= 195
    # with the latency longer than a tick, every frame is in hand before it is due
    assert all(seen <= avail + 1e-12 for avail, seen, _ in got[1:])
    assert sum(seen < avail for avail, seen, _ in got) > 0.5 * len(got)
    with pytest.raises(ValueError, match="horizon_s"):
        model.poll(sim.state, horizon_s=-1.0)
