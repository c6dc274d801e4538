"""The mocap attitude predicted to the tick with the body rates commanded meanwhile.

The attitude layer (:mod:`app.core.attitude`) closes a P loop on the vehicle's attitude. Flown
on the motion-capture attitude, the quaternion it gets is the newest frame's as it is: captured
``vehicle_age_s`` ago (the capture system's processing, the frame period, the wait for the
tick; about 10 ms at 200 Hz), a delay inside the attitude loop that the rate loop cannot see.
Measured (``tests/test_attitude_telemetry_latency.py``): on the raw mocap attitude the pitch
loop has less than one tick (4 ms) of further delay margin, and the real-time bench's setpoint
transport used it up (a growing 2.5 Hz pitch oscillation, b_hat run to -b_max).

The body rates the vehicle turned at over that age are the ones this program commanded (the
autopilot's rate loop follows them), so

    q(now) = q(t_capture) (x) prod_k exp(omega_k dt_k / 2)

with ``omega_k`` the body-rate setpoint (FRD -> FLU: (x, -y, -z)) held from its tick to the
next and ``dt_k`` its overlap with [t_capture - lag, now - lag]: the rate loop follows a
setpoint ``rate_lag_s`` late (its response, motors included; :data:`RATE_LAG_S`, the configured
``attitude_rate_lag_s``; a floor start replaces it with the effective lag measured on take-off,
:mod:`app.core.inner_loop_takeoff`). Nothing is
assumed where no setpoint was recorded (before the first one, or older than the history).
Measured on the soak's hold in simulated time on the mocap attitude with two ticks (8 ms) of
setpoint delay: b_hat -0.602 N (saturated) without the prediction and with a 0 ms lag,
-0.075 N with 10 ms, +0.118 N with 20 ms (the plant's b is +0.1 N); with 20 ms and no delay the
pitch-rate setpoint's std is 0.026..0.037 rad/s, as on the true attitude (0.028).
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

#: setpoints kept [count]: 64 ticks cover 0.256 s at 250 Hz, 0.128 s at 500 Hz (the flight
#: code rejects a vehicle sample older than 0.1 s)
HISTORY_LEN = 64
#: how late the autopilot's rate loop follows a body-rate setpoint [s] (see the module docstring)
RATE_LAG_S = 0.02
#: the longest rate-loop lag the flight code flies or takes from a file [s] (a measured one is
#: clamped to it)
MAX_RATE_LAG_S = 0.2
#: a mocap attitude older than this is not predicted (the flight code rejects the sample) [s]
MAX_PREDICTION_AGE_S = 0.1


def quat_floats(q) -> tuple | None:
    """A quaternion's 4 components as Python floats, or None when it is not 4 numbers."""
    if type(q) is np.ndarray:
        q = q.tolist() if q.shape == (4,) else ()
    if len(q) != 4:
        return None
    try:
        return float(q[0]), float(q[1]), float(q[2]), float(q[3])
    except (TypeError, ValueError):
        return None


def _usable(q) -> tuple | None:
    """``q`` as 4 floats when it is a usable quaternion (4 finite numbers, norm above 0.5)."""
    if q is None:
        return None
    qa = quat_floats(q)
    isf = math.isfinite
    if qa is not None and isf(qa[0]) and isf(qa[1]) and isf(qa[2]) and isf(qa[3]) \
            and qa[0] * qa[0] + qa[1] * qa[1] + qa[2] * qa[2] + qa[3] * qa[3] > 0.25:
        return qa
    return None


def attitude_to_fly(rates: CommandedRates, now_s: float, mocap_quat, mocap_ok: bool, mocap_age_s: float,
                    autopilot_quat=None, telemetry_quat=None, telemetry_t_s: float = math.nan):
    """The attitude the attitude layer flies on at ``now_s``: the autopilot's estimate when it
    gives a usable one (4 finite numbers, norm above 0.5); else the mocap quaternion, turned by
    the rates commanded over its age when it is tracked and younger than
    :data:`MAX_PREDICTION_AGE_S`; else (a pose gap: the mocap attitude too old, or lost) the
    autopilot's attitude telemetry ``telemetry_quat`` received at ``telemetry_t_s`` [s, flight
    clock], turned by the rates commanded since (when it is usable and at most
    :data:`MAX_PREDICTION_AGE_S` old); else the mocap quaternion as it is."""
    qa = _usable(autopilot_quat)
    if qa is not None:
        return qa
    if mocap_ok and 0.0 < mocap_age_s < MAX_PREDICTION_AGE_S:
        return np.array(rates.predict(mocap_quat, now_s - mocap_age_s, now_s))
    if telemetry_quat is not None and (not mocap_ok or mocap_age_s >= MAX_PREDICTION_AGE_S):
        qt = _usable(telemetry_quat)
        age = now_s - telemetry_t_s
        if qt is not None and 0.0 <= age <= MAX_PREDICTION_AGE_S:
            return np.array(rates.predict(qt, telemetry_t_s, now_s))
    return mocap_quat


class CommandedRates:
    """History of the body-rate setpoints sent, ``(t_s, (x, y, z) FRD [rad/s])``, and the
    prediction of an attitude over an interval with them."""

    def __init__(self, maxlen: int = HISTORY_LEN, rate_lag_s: float = RATE_LAG_S):
        if not (math.isfinite(rate_lag_s) and rate_lag_s >= 0.0):
            raise ValueError(f"CommandedRates rate_lag_s must be >= 0 and finite, got {rate_lag_s!r}")
        self._hist: deque = deque(maxlen=maxlen)
        self.rate_lag_s = float(rate_lag_s)

    def clear(self) -> None:
        self._hist.clear()

    def __len__(self) -> int:
        """How many setpoints are kept."""
        return len(self._hist)

    def record(self, t_s: float, rate_frd_rad_s) -> None:
        """The setpoint sent at ``t_s`` (held until the next one); non-finite ones are not kept."""
        r = rate_frd_rad_s.tolist() if type(rate_frd_rad_s) is np.ndarray else rate_frd_rad_s
        x, y, z = float(r[0]), float(r[1]), float(r[2])
        if not (math.isfinite(t_s) and math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            return
        if self._hist and t_s < self._hist[-1][0]:
            self._hist.clear()  # a clock that went back: start again
        self._hist.append((float(t_s), x, y, z))

    def predict(self, q_wxyz, t_from_s: float, t_to_s: float) -> tuple:
        """``q_wxyz`` (body FLU -> world, at ``t_from_s``) turned by the body rates the vehicle
        flew over [t_from_s, t_to_s] [s] (the setpoints ``rate_lag_s`` earlier); the quaternion
        as given when nothing applies."""
        w, a, b, c = (float(v) for v in q_wxyz)
        h = self._hist
        if not h or not (t_to_s > t_from_s):
            return (w, a, b, c)
        t_from_s -= self.rate_lag_s
        t_to_s -= self.rate_lag_s
        n = len(h)
        i0 = n - 1  # the first setpoint that overlaps the window: scan back from the newest
        while i0 > 0 and h[i0][0] > t_from_s:
            i0 -= 1
        for i in range(i0, n):
            t0 = h[i][0]
            t1 = h[i + 1][0] if i + 1 < n else max(t_to_s, t0)
            lo, hi = max(t0, t_from_s), min(t1, t_to_s)
            if hi <= lo:
                continue
            dt = hi - lo
            # FRD -> FLU body rates, rotation vector over dt
            px, py, pz = h[i][1] * dt, -h[i][2] * dt, -h[i][3] * dt
            ang = math.sqrt(px * px + py * py + pz * pz)
            if ang < 1e-12:
                continue
            s = math.sin(0.5 * ang) / ang
            dw, dx, dy, dz = math.cos(0.5 * ang), px * s, py * s, pz * s
            # q (x) dq (body-frame increment)
            w, a, b, c = (w * dw - a * dx - b * dy - c * dz,
                          w * dx + a * dw + b * dz - c * dy,
                          w * dy - a * dz + b * dw + c * dx,
                          w * dz + a * dy - b * dx + c * dw)
        return (w, a, b, c)
