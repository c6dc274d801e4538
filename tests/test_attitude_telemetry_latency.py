"""The bench mission in simulated time with the vehicle status's attitude delivered as the real
link delivers it: PX4's ATTITUDE_QUATERNION at 50 Hz (sim/px4/mavlink_endpoint.py, as PX4
SITL streams it), each sample arriving 10 ms after it was taken (MAVLink, MAVSDK, asyncio).

The flight computer closes its attitude layer on that telemetry attitude (simulated time gives
it the truth). Fed that late, the tilt loop and the cable swing oscillate at about 2.2 Hz, the
e_w . tau term of the b_hat law rectifies the oscillation, b_hat runs to -b_max (-0.444 N, the
plant's b being +0.1 N) and the load climbs above the reference with the thrust at hover: the
campaign's "load climbs without any fault". This run reproduces it deterministically (max error
0.44 m, b_hat -0.444 N). Flying on the mocap attitude while the vehicle is tracked removes it
here (6.5 mm, b_hat +0.127 N) but moves paper-circle's b_hat to 0.225 N (target 0.2 +- 0.02,
tests/test_closed_loop.py) through the mocap's own 6.5 ms latency, so the fix is not in yet:
a strict expected failure until the attitude the layer flies on is made fresh (docs/design.md)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

import sim.scenarios.sim_link as sim_link
from sim.scenarios.runner import run_scenario
from sim.scenarios.loader import load_scenario
from app.benchmarks.soak import scenario_text as soak_scenario_text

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


@pytest.mark.extended  # a 27 s record of a known limitation
@pytest.mark.xfail(strict=True, reason="known: late telemetry attitude in the attitude layer -> b_hat drifts "
                   "to -b_max and the load climbs (0.44 m, b_hat -0.444 N); see the module docstring")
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



# --------------------------------------------------------------------------------------------
# The real-time attitude path: the mocap attitude, and the bench's setpoint transport delay.
#
# `slung fly` flies on the mocap attitude (the link hands no telemetry attitude): the newest
# frame's quaternion as it is, not predicted to the tick (6.5 ms of modelled QTM latency, the
# 200 Hz frame hold and the wait for the tick behind it). On the real-time bench a setpoint
# then takes a little longer to reach the rate loop than in simulated time (MAVSDK, UDP, and the
# simulator's own 250 Hz physics tick, not synchronous with the app's: 0..4 ms). Measured in a
# one-minute real-time hold (`slung soak --minutes 1`, 2026-12-16 10:06 UTC): a 2.5 Hz pitch
# oscillation (FRD y; the pitch arm is 0.13 m against 0.22 m for roll) grows from 36 s into
# the hold (rate setpoint std 0.05 -> 2.1 rad/s), b_hat leaves +0.117 N and runs to -0.60 N,
# failsafe. The same hold in simulated time: truth attitude 0.028 rad/s, b_hat +0.110 N;
# mocap attitude, no setpoint delay: 0.03..0.09 rad/s (as the real-time hold before its onset),
# b_hat +0.120 N; mocap attitude and ONE tick (4 ms) of setpoint delay: the real-time failure,
# b_hat -0.602 N and the saturation failsafe; truth attitude and the same delay: b_hat +0.110 N.
# So the attitude layer flown on the raw mocap attitude had less than 4 ms of delay margin.
# Fixed: the flight computer predicts the mocap attitude to the tick with the body rates it
# commanded (app.core.attitude_prediction; and `slung fly` gives the runtime the config's stated
# mocap latency, so the frames' age includes it): this hold then keeps b_hat at +0.118 N with
# one tick of delay and with two (8 ms), and fails at three (12 ms); the true attitude fails at
# none of these.

#: the soak's own mission (`slung soak --minutes 1`), flown here in simulated time
SOAK_HOLD_TOML = soak_scenario_text(1.0)

#: two ticks (8 ms): about three times what the real-time bench adds
SETPOINT_DELAY_TICKS = 2


def test_soak_hold_on_mocap_attitude_with_setpoint_delay_keeps_b_hat(monkeypatch, tmp_path):
    import collections

    orig_status = sim_link.SimTimeLink.status
    orig_send = sim_link.SimTimeLink.send_setpoint
    seen = {"sent": 0, "delayed": 0}

    def status(self):  # what the real-time link hands: no autopilot attitude
        return dataclasses.replace(orig_status(self), attitude_quat_wxyz=None)

    def send_setpoint(self, t_ns, rate_sp_frd_rad_s, thrust_norm):
        q = self.__dict__.setdefault("_delay_queue", collections.deque())
        q.append((np.array(rate_sp_frd_rad_s, float), float(thrust_norm)))
        r, u = q.popleft() if len(q) > SETPOINT_DELAY_TICKS else q[0]
        seen["sent"] += 1
        seen["delayed"] += not np.array_equal(r, rate_sp_frd_rad_s)
        orig_send(self, t_ns, r, u)

    monkeypatch.setattr(sim_link.SimTimeLink, "status", status)
    monkeypatch.setattr(sim_link.SimTimeLink, "send_setpoint", send_setpoint)
    path = tmp_path / "soak_hold.toml"
    path.write_text(SOAK_HOLD_TOML)
    r = run_scenario(load_scenario(str(path)), record=True)
    s = r.summary
    # the delay was in the loop (the rates change on most ticks in flight)
    assert seen["sent"] > 15000 and seen["delayed"] > 0.5 * seen["sent"], seen
    b = np.asarray(r.log["bhat"], float)
    b = b[np.isfinite(b)]
    assert s["completed"], s["end"]
    # without the prediction: b_hat -0.602 N, past b_max 0.39 N -> saturation failsafe (one tick already)
    assert b.min() > -0.2, b.min()
    assert abs(s["bhat_final_n"] - s["b_effective_n"]) < 0.1, (s["bhat_final_n"], s["b_effective_n"])
