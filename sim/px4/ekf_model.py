"""A model of what PX4's EKF2 reports when it fuses motion-capture vision: the bench vehicle's
telemetry (and what its autonomous modes fly on) by default, instead of the simulator's truth.

EKF2 propagates its state with the IMU and corrects it with each external-vision sample at the
time the sample was taken minus EKF2_EV_DELAY (default 0 ms). A mocap sample is older than
that when it arrives (capture latency, bridge, app, MAVLink), so the fused position and
velocity lag the truth by about the undeclared part of that age, and the estimate carries the
filter's slowly varying error. Attitude comes from the gyro integration (no lag) with a small
drift corrected by gravity and vision yaw; body rates are the gyro's (reported as truth here).

Model, per tick of ``dt_s`` (NED / FRD, :class:`sim.px4.commander.VehicleView` in and out):

* position, velocity: the truth ``delay_s`` ago (linear interpolation in a ring of past ticks)
  plus a first-order Gauss-Markov error per axis, standard deviation ``pos_sigma_m`` /
  ``vel_sigma_m_s``, correlation time ``tau_pos_s`` / ``tau_vel_s`` (EKF2_TAU_POS /
  EKF2_TAU_VEL, the output predictor's time constants, 0.25 s);
* attitude: the truth rotated by a Gauss-Markov rotation vector (body frame), standard
  deviation ``tilt_sigma_rad`` about x and y, ``yaw_sigma_rad`` about z, correlation time
  ``tau_att_s``;
* body rates, ground contact, battery: truth.

The defaults are a model's choice, not a measurement of a real vehicle: 10 ms of undeclared
vision age (QTM's 6.5 ms capture latency plus about 3 ms through bridge, app and MAVLink, with
EKF2_EV_DELAY left at 0), 1 mm / 0.01 m/s / 0.1 deg (0.2 deg yaw) of estimator error. Set
them to what a flight log of the lab's vehicle shows. Pure: no clock, no I/O; seeded noise.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from app.core.frames import quat_mul
from app.core.validation import check_number
from sim.px4.commander import VehicleView


@dataclass(frozen=True, slots=True)
class EkfModelParams:
    """See the module docstring; times [s], lengths [m], angles [rad]."""

    delay_s: float = 0.010
    pos_sigma_m: float = 0.001
    vel_sigma_m_s: float = 0.01
    tilt_sigma_rad: float = math.radians(0.1)
    yaw_sigma_rad: float = math.radians(0.2)
    tau_pos_s: float = 0.25
    tau_vel_s: float = 0.25
    tau_att_s: float = 0.5

    def __post_init__(self) -> None:
        check_number("EkfModelParams.delay_s", self.delay_s, lo=0.0, hi=0.5, lo_open=False)
        for name in ("pos_sigma_m", "vel_sigma_m_s", "tilt_sigma_rad", "yaw_sigma_rad"):
            check_number(f"EkfModelParams.{name}", getattr(self, name), lo=0.0, hi=1.0, lo_open=False)
        for name in ("tau_pos_s", "tau_vel_s", "tau_att_s"):
            check_number(f"EkfModelParams.{name}", getattr(self, name), lo=0.0, hi=100.0)


class VisionEkfModel:
    """Turns each tick's truth view into the estimate PX4 would report (see module docstring).

    Per-tick work is a few dozen float operations: the Gaussian draws come in blocks and the
    Gauss-Markov coefficients are recomputed only when the tick length changes."""

    _BLOCK = 2048  # ticks of Gaussian draws per refill

    def __init__(self, params: EkfModelParams = EkfModelParams(), seed: int = 0):
        self.params = params
        self._rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 0x656B6632])
        self._hist: deque[tuple[float, np.ndarray, np.ndarray]] = deque()
        self._sig = (params.pos_sigma_m,) * 3 + (params.vel_sigma_m_s,) * 3 + (
            params.tilt_sigma_rad, params.tilt_sigma_rad, params.yaw_sigma_rad)
        self._tau = (params.tau_pos_s,) * 3 + (params.tau_vel_s,) * 3 + (params.tau_att_s,) * 3
        self._draws = np.empty((0, 9))
        self._i = 0
        self._e = [0.0] * 9  # position (3), velocity (3), attitude rotation vector (3)
        self._coef_dt = math.nan
        self._coef: list[tuple[float, float]] = []
        self._t_last = math.nan
        self._started = False

    def _normals(self) -> np.ndarray:
        if self._i >= len(self._draws):
            self._draws = self._rng.standard_normal((self._BLOCK, 9))
            self._i = 0
        row = self._draws[self._i]
        self._i += 1
        return row

    def update(self, truth: VehicleView) -> VehicleView:
        p = self.params
        t = float(truth.t_s)
        w = self._normals()
        e = self._e
        if not self._started:
            # stationary start: the errors drawn from their steady-state distribution
            for k in range(9):
                e[k] = self._sig[k] * float(w[k])
            self._started = True
        elif t > self._t_last:
            dt = t - self._t_last
            if dt != self._coef_dt:
                self._coef_dt = dt
                self._coef = []
                for k in range(9):
                    a = math.exp(-dt / self._tau[k])
                    self._coef.append((a, self._sig[k] * math.sqrt(max(0.0, 1.0 - a * a))))
            for k in range(9):
                a, b = self._coef[k]
                e[k] = a * e[k] + b * float(w[k])
        self._t_last = t
        pos = np.asarray(truth.pos_ned_m, dtype=float)
        vel = np.asarray(truth.vel_ned_m_s, dtype=float)
        self._hist.append((t, pos, vel))
        t_d = t - p.delay_s
        while len(self._hist) > 2 and self._hist[1][0] <= t_d:
            self._hist.popleft()
        pos_d, vel_d = self._delayed(t_d)
        rx, ry, rz = e[6], e[7], e[8]
        ang = math.sqrt(rx * rx + ry * ry + rz * rz)
        if ang > 0.0:
            s = math.sin(ang / 2) / ang
            q = quat_mul(np.asarray(truth.quat_ned_frd_wxyz, dtype=float), np.array([math.cos(ang / 2), s * rx, s * ry, s * rz]))
            q = q / np.linalg.norm(q)
        else:
            q = truth.quat_ned_frd_wxyz
        return VehicleView(
            t_s=t,
            pos_ned_m=pos_d + np.array(e[0:3]),
            vel_ned_m_s=vel_d + np.array(e[3:6]),
            quat_ned_frd_wxyz=q,
            rate_frd_rad_s=truth.rate_frd_rad_s,
            on_ground=truth.on_ground,
            battery_v=truth.battery_v,
        )

    def _delayed(self, t_d: float) -> tuple[np.ndarray, np.ndarray]:
        """Truth position and velocity at ``t_d`` (the oldest kept sample before the history
        reaches that far back)."""
        h = self._hist
        t0, p0, v0 = h[0]
        if t_d <= t0 or len(h) == 1:
            return p0, v0
        t1, p1, v1 = h[1]
        if t_d >= t1:  # only when delay is 0: the newest sample
            t1, p1, v1 = h[-1]
            if t_d >= t1:
                return p1, v1
        w = (t_d - t0) / (t1 - t0)
        return p0 + w * (p1 - p0), v0 + w * (v1 - v0)
