"""Mocap gaps a real lab has, flown through the simulated-time bench mission (lift-off, one
lap of a 0.5 m circle, set-down, landing): the vehicle pose lost or stale up to its 0.5 s
ride-through limit and the load up to 1.5 s are predicted on the model
(:mod:`app.core.state_estimator`, *Gaps*); swapped labels and a stalled stream re-sent are
rejected per body. Each must ride through with the load's true tracking error under 5 cm
during and after the gap, the mission completed; a 2 s vehicle loss must still land, naming
the pose loss."""

import numpy as np
import pytest

from slung_wire.mocap_types import BodySample, MocapFrame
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


def test_a_load_hidden_as_it_is_lifted_is_not_lifted_off_on_its_prediction():
    """The load hidden for 1.4 s from the moment it leaves the floor, on a cable 20 % longer than
    configured: its prediction (on the configured cable) put it 0.1 m up at the configured
    length's height and the lift-off was declared on it, then the hand-over refused the 10 cm
    it was off. Lift-off waits for the measurement, and the mission completes."""
    sc = load_scenario("liftoff", {"load": {"cable_length_m": 0.6}, "flight": {"cable_length_m": 0.5},
                                   "mocap": {"occlusions": [{"role": "load", "t_start_s": 9.0, "t_end_s": 10.4}]}})
    s = run_scenario(sc).summary
    lift = next(p for p in s["phases"] if p["phase"] == "settle")
    assert lift["t_s"] >= 10.4 and "lifted off" in lift["reason"], lift
    assert s["completed"] and s["failsafe"] is None, (s["failsafe"], s["phases"])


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


def test_ride_through_limits_are_validated_and_named():
    from app.core.state_estimator import EstimatorConfig
    from sim.scenarios.runner import flight_config_for

    with pytest.raises(ValueError, match="flight.vehicle_ride_through_s"):
        load_scenario("bench", {"flight": {"vehicle_ride_through_s": 2.0}})
    with pytest.raises(ValueError, match="flight.load_ride_through_s"):
        load_scenario("bench", {"flight": {"load_ride_through_s": 0.05}})
    with pytest.raises(ValueError, match="vehicle_ride_through_s .* between vehicle_timeout_s"):
        EstimatorConfig(vehicle_ride_through_s=0.05)
    with pytest.raises(ValueError, match="ride_through_gate_max_frac"):
        EstimatorConfig(ride_through_gate_max_frac=0.6)
    est = flight_config_for(load_scenario("bench", {"flight": {"vehicle_ride_through_s": 0.3,
                                                               "load_ride_through_s": 0.15}})).estimator
    assert (est.vehicle_ride_through_s, est.load_ride_through_s) == (0.3, 0.15)


def test_no_ride_through_at_the_timeout_and_without_a_model_input():
    """The limit set to the timeout turns the ride-through off (lost at 0.1 s as before); and a
    gap while the flight code gives no model acceleration (on the ground, the hover-thrust
    check) is not ridden through either."""
    from app.core.flight import FlightComputer, VehicleStatus
    from app.core.flight_config import FLIGHT_MODEL_JERK_PSD, FlightConfig
    from app.core.mission import mission_from_dict
    from app.core.state_estimator import EstimatorConfig, StateEstimator

    m = mission_from_dict({"start": "hanging", "reference": {"kind": "hold", "position_m": [0.0, 0.0, 1.5],
                                                             "duration_s": 30.0}})
    air = VehicleStatus(armed=True, landed=False)

    def lost_after(cfg):
        fc = FlightComputer(m, cfg)
        t = 0.0
        for k in range(200):
            z = 1e-4 * k
            fc.step(t + 0.004, [MocapFrame(k + 1, int(round(t * 1e6)), 0,
                                           (BodySample("vehicle", (0.0, 0.0, 2.0 + z), (1.0, 0.0, 0.0, 0.0), tracked=True),
                                            BodySample("load", (0.0, 0.0, 1.5 + z), tracked=True)))], air)
            t += 0.005
        last = t - 0.005
        for k in range(1, 200):
            c = fc.step(last + 0.004 + 0.005 * k, [], air)
            if c.phase.value == "failsafe_land":
                return 0.005 * k + 0.004
        return None

    base = FlightConfig()
    ec = EstimatorConfig(cable_length_m=0.5, load_mass_kg=base.system.load_mass_kg, model_jerk_psd=FLIGHT_MODEL_JERK_PSD)
    from dataclasses import replace
    assert 0.5 <= lost_after(replace(base, estimator=ec)) <= 0.53
    assert 0.1 <= lost_after(replace(base, estimator=replace(ec, vehicle_ride_through_s=0.1))) <= 0.11
    # a standalone estimator (no model acceleration): lost at the timeout
    est = StateEstimator()
    for k in range(50):
        est.add_frame(MocapFrame(k + 1, k * 5000, 0, (BodySample("vehicle", (0.0, 0.0, 2.0 + 1e-4 * k), (1.0, 0, 0, 0), tracked=True),
                                                      BodySample("load", (0.0, 0.0, 1.5), tracked=True))), k * 0.005)
    assert est.estimate(0.245 + 0.099).vehicle_ok and not est.estimate(0.245 + 0.101).vehicle_ok


def test_a_stalled_stream_is_rejected_only_for_a_body_that_must_move():
    """The same pose to the bit in 3 frames while the vehicle flies (a model acceleration is
    given) and the filter says it moves: rejected as frozen, ridden through, and the estimate
    follows the model; a body at rest repeating itself, or without a model, is fused."""
    from app.core.state_estimator import StateEstimator

    def run(speed, model):
        est = StateEstimator()
        if model:
            est.set_model_acceleration((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        held = None
        for k in range(200):
            t = k * 0.005
            x = speed * t
            bodies = (BodySample("vehicle", (x, 0.0, 2.0), (1.0, 0.0, 0.0, 0.0), tracked=True),
                      BodySample("load", (x, 0.0, 1.5), tracked=True))
            if k >= 150:  # QTM stalls: frame 150's poses re-sent
                held = held or bodies
                bodies = held
            est.add_frame(MocapFrame(k + 1, k * 5000, 0, bodies), t + 0.004)
            e = est.estimate(t + 0.004)
        return est, e, speed * (199 * 0.005 + 0.004)

    est, e, x_true = run(0.3, True)
    assert est.stats.frozen == 2 * 48  # both bodies, from the third repeat on
    assert e.vehicle_ok and e.load_ok and est.predicted_s("vehicle", 0.999) > 0.2
    assert abs(e.vehicle_pos_meas_m[0] - x_true) < 2e-3  # on the model (constant speed), not on the stale pose
    for speed, model in ((0.0, True), (0.3, False)):
        est, e, _ = run(speed, model)
        assert est.stats.frozen == 0 and est.stats.vehicle_predicted == 0
