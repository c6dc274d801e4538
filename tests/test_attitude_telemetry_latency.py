"""The bench mission in simulated time with the vehicle status's attitude delivered as the real
link delivers it: PX4's ATTITUDE_QUATERNION at 50 Hz (sim/px4/mavlink_endpoint.py, as PX4
SITL streams it), each sample arriving 10 ms after it was taken (MAVLink, MAVSDK, asyncio).

In real time the flight computer used to close its attitude layer on that telemetry: the tilt
loop and the cable swing oscillated at about 2 Hz, the e_w . tau term of the b_hat law
rectified the oscillation, b_hat ran to -b_max (-0.444 N, the plant's b being +0.1 N) and the
load climbed 0.3-0.8 m above the reference with the thrust at hover (the campaign's "load
climbs without any fault"). This run reproduced it deterministically (max error 0.44 m, b_hat
-0.444 N) before the flight computer took the fresher mocap attitude while the vehicle is
tracked; the telemetry one now only stands in when mocap has none."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

import sim.sim_link as sim_link
from sim.closed_loop import run_scenario
from sim.scenarios import load_scenario

pytestmark = pytest.mark.timeout(900)

TELEMETRY_RATE_HZ = 50.0
TELEMETRY_DELAY_S = 0.010


class _TelemetryAttitude:
    """Zero-order hold of the status attitude on a 1/rate grid, each sample delivered
    ``delay_s`` after it was taken (simulated clock: the vehicle snapshot's time)."""

    def __init__(self, rate_hz: float, delay_s: float):
        self.rate_hz, self.delay_s = rate_hz, delay_s
        self._k = None
        self._queue: list[tuple[float, tuple]] = []
        self.q = None
        self.samples = 0

    def __call__(self, t_s: float, q_truth: tuple) -> tuple:
        k = math.floor(t_s * self.rate_hz + 1e-9)
        if k != self._k:
            self._k = k
            self._queue.append((t_s + self.delay_s, q_truth))
            self.samples += 1
        while self._queue and self._queue[0][0] <= t_s + 1e-12:
            self.q = self._queue.pop(0)[1]
        return self.q if self.q is not None else q_truth


def test_bench_mission_with_telemetry_rate_and_latency_attitude_tracks_and_b_hat_converges(monkeypatch):
    tel = _TelemetryAttitude(TELEMETRY_RATE_HZ, TELEMETRY_DELAY_S)
    orig = sim_link.SimTimeLink.status
    seen = {"differs": 0, "n": 0}

    def status(self):
        st = orig(self)
        if st.attitude_quat_wxyz is None:
            return st
        q = tel(self.vehicle.snapshot.t_s, st.attitude_quat_wxyz)
        seen["n"] += 1
        seen["differs"] += q != st.attitude_quat_wxyz
        return dataclasses.replace(st, attitude_quat_wxyz=q)

    monkeypatch.setattr(sim_link.SimTimeLink, "status", status)
    r = run_scenario(load_scenario("bench"), record=True)
    s = r.summary
    # the telemetry model was in the loop: held and late on most ticks
    assert seen["n"] > 5000 and seen["differs"] > 0.5 * seen["n"], seen
    assert s["completed"], s["end"]
    # without the fix: max error 0.44 m, b_hat at -b_max = -0.444 N
    assert s["max_err_m"] < 0.03, s["max_err_m"]
    b = np.asarray(r.log["bhat"], float)
    b = b[np.isfinite(b)]
    assert b.min() > -0.2, b.min()
    assert abs(s["bhat_final_n"] - s["b_effective_n"]) < 0.1, (s["bhat_final_n"], s["b_effective_n"])


def _frame(k, t, P, p, vehicle_tracked=True):
    from app.core.mocap_types import BodySample, MocapFrame

    return MocapFrame(k, int(round(t * 1e6)), 0, (BodySample("vehicle", tuple(P), (1.0, 0.0, 0.0, 0.0), tracked=vehicle_tracked),
                                                  BodySample("load", tuple(p), tracked=True)))


def test_attitude_layer_uses_mocap_attitude_while_tracked_and_the_autopilots_when_lost():
    """A late, 10 deg tilted autopilot attitude changes nothing while mocap tracks the vehicle
    (its attitude is the identity here); once the vehicle is lost (untracked frames for more
    than the 0.1 s timeout) the autopilot's attitude is what the level command is built on."""
    from app.core.flight import FlightComputer, VehicleStatus
    from app.core.mission import mission_from_dict
    from app.core.phases import Phase

    a = math.radians(10.0)
    tilted = VehicleStatus(True, False, (math.cos(a / 2), math.sin(a / 2), 0.0, 0.0))
    level = VehicleStatus(True, False, (1.0, 0.0, 0.0, 0.0))
    m = mission_from_dict({"start": "hanging", "reference": {"kind": "hold", "position_m": [0.0, 0.0, 1.5], "duration_s": 10.0}})
    fcs = [FlightComputer(m), FlightComputer(m)]
    same = 0
    for k in range(80):
        t = k * 0.005
        ca, cb = (fc.step(t, [_frame(k, t, (0, 0, 2.0), (0, 0, 1.5))], st) for fc, st in zip(fcs, (tilted, level)))
        if fcs[0].last_estimate.vehicle_ok:  # (before the estimator's first fix: the autopilot's)
            np.testing.assert_array_equal(ca.rate_sp_frd_rad_s, cb.rate_sp_frd_rad_s)
            assert ca.thrust_norm == cb.thrust_norm
            same += 1
    assert same >= 70, same
    assert fcs[0].machine.phase == Phase.SETTLE
    differ = 0
    for k in range(80, 140):  # 0.3 s of frames without the vehicle
        t = k * 0.005
        ca, cb = (fc.step(t, [_frame(k, t, (0, 0, 2.0), (0, 0, 1.5), vehicle_tracked=False)], st)
                  for fc, st in zip(fcs, (tilted, level)))
        if not fcs[0].last_estimate.vehicle_ok:
            differ += float(np.max(np.abs(ca.rate_sp_frd_rad_s - cb.rate_sp_frd_rad_s))) > 0.1
    assert differ > 20, differ
