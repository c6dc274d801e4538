"""Mocap gaps a real lab has, flown through the simulated-time bench mission (lift-off, one
lap of a 0.5 m circle, set-down, landing): the vehicle pose lost or stale up to its 0.5 s
ride-through limit and the load up to 1.5 s are predicted on the model
(:mod:`app.core.state_estimator`, *Gaps*); swapped labels and a stalled stream re-sent are
rejected per body. Each must ride through with the load's true tracking error under 5 cm
during and after the gap, the mission completed; a 2 s vehicle loss must still land, naming
the pose loss."""

import numpy as np
import pytest

from app.core.mocap_types import BodySample, MocapFrame
from sim.scenarios.loader import load_scenario
from sim.scenarios.runner import run_scenario

#: the fault starts this far into the flight: 3.4 s into the lap (TRACK is 10.6-22.6 s)
T0_S = 14.0
#: the load's tracking error stays below this during and after a gap ridden through [m]
RIDE_MAX_ERR_M = 0.05


def _occlude(role, t0, dur):
    def g(t_s, f):
        if t0 <= t_s < t0 + dur:
            return MocapFrame(f.frame_number, f.capture_time_us, f.bridge_rx_time_ns,
                              tuple(BodySample(b.role) if b.role == role else b for b in f.bodies))
        return f
    return g


def _swap(t0, dur):
    """The labels exchanged (QTM's identification swapped the two bodies): each body reported
    at the other's place, a jump by the cable length."""
    def g(t_s, f):
        if t0 <= t_s < t0 + dur:
            by = {b.role: b for b in f.bodies}
            v, ld = by["vehicle"], by["load"]
            return MocapFrame(f.frame_number, f.capture_time_us, f.bridge_rx_time_ns,
                              (BodySample("vehicle", ld.pos_world_m, ld.quat_wxyz, ld.residual_mm, ld.tracked),
                               BodySample("load", v.pos_world_m, v.quat_wxyz, v.residual_mm, v.tracked)))
        return f
    return g


def _freeze(t0, dur):
    """QTM stalled: the last frame's poses re-sent with new frame numbers and capture times."""
    held = {}

    def g(t_s, f):
        if t0 <= t_s < t0 + dur:
            bodies = held.setdefault("b", f.bodies)
            return MocapFrame(f.frame_number, f.capture_time_us, f.bridge_rx_time_ns, bodies)
        return f
    return g


def _fly(glitch):
    res = run_scenario(load_scenario("bench"), mocap_glitch=glitch, record=True)
    return res, res.summary


def _load_error_after(res, t0, t1):
    """The load's true tracking error (truth - reference) [m], its maximum over [t0, t1]."""
    log = res.log
    t = log["t"]
    w = (t >= t0) & (t <= t1) & np.all(np.isfinite(log["load_ref"]), axis=1)
    assert np.count_nonzero(w) > 100
    return float(np.max(np.linalg.norm(log["load"][w] - log["load_ref"][w], axis=1)))


@pytest.mark.parametrize("name, glitch, dur, counter", [
    ("load occluded 0.5 s", _occlude("load", T0_S, 0.5), 0.5, "load_predicted"),
    ("load occluded 1 s", _occlude("load", T0_S, 1.0), 1.0, "load_predicted"),
    ("vehicle lost 0.3 s", _occlude("vehicle", T0_S, 0.3), 0.3, "vehicle_predicted"),
    ("labels swapped 0.1 s", _swap(T0_S, 0.1), 0.1, "rejected_by_gate"),
    ("frame re-sent 0.5 s", _freeze(T0_S, 0.5), 0.5, "frozen"),
])
def test_the_gaps_a_lab_has_ride_through(name, glitch, dur, counter):
    res, s = _fly(glitch)
    assert s["failsafe"] is None, (name, s["failsafe"])
    assert s["completed"], (name, s["final_phase"], s.get("bounds_violation"))
    assert s["estimator_counters"][counter] >= 1, s["estimator_counters"]
    err = _load_error_after(res, T0_S, T0_S + dur + 3.0)
    assert err < RIDE_MAX_ERR_M, (name, err)
    ev = [e["text"] for e in s["estimator_events"]]
    if counter.endswith("predicted"):
        role = counter.split("_")[0]
        ended = [e for e in ev if e.startswith(f"{role} pose predicted for") and "measured again" in e]
        assert ended, ev
    if counter == "frozen":
        assert any("stalled stream" in e for e in ev), ev


def test_two_second_vehicle_loss_still_lands_naming_the_pose_loss():
    res, s = _fly(_occlude("vehicle", T0_S, 2.0))
    assert not s["completed"]
    assert s["failsafe"] is not None and s["failsafe"].startswith("vehicle pose lost or stale"), s["failsafe"]
    fl = [p for p in s["phases"] if p["phase"] == "failsafe_land"]
    # after the 0.5 s ride-through limit (+ the stream's delay) from the last sample (13.995 s)
    assert fl and T0_S - 0.005 + 0.5 <= fl[0]["t_s"] <= T0_S + 0.55, fl
    ev = [e["text"] for e in s["estimator_events"]]
    assert any("beyond the ride-through limit" in e for e in ev), ev
    assert s["final_phase"] == "done" and not s["crash"], (s["final_phase"], s["phases"][-3:])
