"""State estimation from motion capture: p, v, P, V, n, w with latency compensation.

Filter and why
--------------
Motion capture measures positions only (vehicle rigid body and load marker), at a fixed
capture rate, with sub-millimetre noise, a few milliseconds of latency and occasional lost
frames. The controller needs velocities (and the cable rate w, a velocity difference) at the
*current* time. We therefore run, for each tracked point (vehicle, load), three independent
per-axis **constant-acceleration Kalman filters** (state ``[x, x', x'']`` per axis, driven by
white jerk of spectral density ``q`` [m^2/s^5], position measurement of standard deviation
``sigma`` [m]):

* updates happen at the frame's **capture timestamp** (not at arrival), so irregular arrival
  and dropped frames are handled exactly by the variable-step prediction;
* every query predicts the state **forward to now** (latency compensation: the estimate the
  controller uses refers to the time it acts, not the time the cameras saw the scene);
* a constant-acceleration model (rather than constant velocity) follows the accelerations of
  a slung-load flight (centripetal ~0.4 m/s^2 on the paper circle) without a velocity lag, and
  its acceleration state gives the cable tension ``m n . (a_load + g e3)`` for slack detection.

Model acceleration (optional, :meth:`StateEstimator.set_model_acceleration`): the flight
code knows the thrust it sent and the vehicle's attitude, hence (through the taut-cable
constraint, :func:`model_accelerations`) the accelerations of both bodies. Given as a known
input to the prediction, the filter's acceleration state only carries the *unmodelled*
part, so a much smaller jerk density (``model_jerk_psd``) smooths the velocities without
lag. Why it matters: the disturbance estimator's update contains ``v_om e_w . tau`` with
``tau`` itself linear in ``e_w``, so noise in the cable rate w has a non-zero mean effect on
b_hat; on the paper's circle at 0.2 mm mocap noise the plain filter (q = 1) gives
b_hat = 0.27 N for b = 0.2 N and 2.5 cm of height error, the model-aided one (q = 0.02)
0.21 N and 4 mm.

The three axes share one model and one measurement noise, so their covariances are equal:
one 3x3 covariance per point serves all axes (the state is a 3x3 array, rows = axes).

Cable direction (constraint-aware): ``n = (P - p)/|P - p|`` from the filtered positions, and
``w = n x (V - v)/d`` keeps only the tangential part of the relative velocity, so ``n . w = 0``
exactly (seed Sec. IV). The state handed to the controller is made consistent with the taut
cable: ``P_c = p + d n`` and ``V_c = v + d (w x n)`` (the inverse map of the paper's Sec. IV);
the measured distance ``|P - p|`` is reported separately for slack detection.

Missing data: a frame whose load is untracked updates the vehicle only. A point not updated
for longer than its timeout (``vehicle_timeout_s``, ``load_timeout_s``) is reported *lost*
(unless predicted on the model, *Gaps* below): until then its estimate is the bounded-time
prediction. The age of a point is measured on the
flight clock from the earlier of its last measurement's capture time and the flight time at
which that measurement was fused, so it is never negative and a point whose good data stops
is lost after its timeout whatever the timestamps said. A lost point is re-acquired by the
next good measurement (its filter restarts there and converges again over ``init_frames``).

Gaps (ride-through): the gaps a lab has are short: the load hidden by the vehicle and the
cable for half a second, a label swap or a stalled stream for a few frames. While the flight
code gives the model acceleration (it does in the air, once the hover thrust is checked, with
both points usable), a converged point without a usable measurement for longer than its
timeout is *predicted on the model*: every estimate advances its filter by the Kalman time
update (:meth:`PointFilter.coast_to`; the model acceleration of each tick held until the next,
the covariance grown by ``model_jerk_psd``) to now less the frames' latency and 30 ms (so the
frame that ends the gap is newer than the prediction), and the point stays usable up to its
ride-through limit (``vehicle_ride_through_s`` 0.5 s, ``load_ride_through_s`` 1.5 s) plus the
stream's delay (the measured latency and three capture periods, at most the timeout: a body
missing from the stream for the limit is still predicted when its next sample arrives;
:meth:`StateEstimator.ride_limit_s`). The model is the flight code's
(:mod:`app.core.flight_model_input`): the vehicle driven by the commanded thrust (thrust
model, b_hat, the integral force) along the attitude flown (PX4's own attitude through a pose
gap), the load by the taut-cable tension on the vehicle's predicted motion (the cable-pendulum
model), and never farther from the vehicle than the cable is long (``cable_hold_m``: a load
resting on the floor while the vehicle climbs is lifted when the cable goes taut, a snatch the
accelerations miss; an occlusion as the vehicle lifts the load from above). The first
measurement after the gap is fused from the prediction, with the gate's distance floor
widened by ``ride_through_gate_m_s2 t^2 / 2`` (t the gap) up to ``ride_through_gate_max_frac``
of the cable length: the prediction's error may grow, a body swapped with the other (a jump by
the cable length) still cannot pass. Past the limit the point is lost, as after its timeout
without a model; the next good measurement re-acquires it.
Without a model acceleration (on the ground, during the take-off's hover-thrust check, a
standalone estimator) nothing changes: lost after the timeout. Each gap is an event (predicted
from when; measured again after how long and how far off the prediction was; or past the
limit), counted (``vehicle_predicted``, ``load_predicted``, ``ride_through_exceeded``), and
:meth:`StateEstimator.predicted_s` says how long a point has been predicted. Measured in
simulated time on the bench mission's lap (``tests/test_flight_ride_through.py``): the
vehicle's prediction was 2-3 mm off after 0.5 s, the load's 2 mm after 1 s and 9 mm after 1.5 s.

Bad data (every rejection is counted in :class:`EstimatorStats` and, for the first of a run,
logged as an event, :meth:`StateEstimator.drain_events`):

* *frame sequence*: frame numbers must increase (older or repeated frames: ``stale``), and
  the capture time must advance with the frame number at the learned capture period
  (``|dc - dn T| <= seq_time_tol``): a frame that breaks this is ``out_of_line`` and cannot
  poison the sequence (one absurd frame number or timestamp is simply dropped);
* *flight clock* (when :meth:`add_frame` is given ``now_s``): a frame captured more than
  ``future_tolerance_s`` after now is ``future_stamped``, one older than ``max_frame_age_s``
  is ``out_of_line``;
* *restart* (QTM restarted its measurement: frame numbers from 1, capture clock from 0; or the
  capture clock jumped): ``restart_frames`` consecutive rejected frames that are consistent
  among themselves are accepted as the new sequence (``restarts``), and, if their capture
  times do not map near now, the capture clock is re-aligned so that they arrive with the
  latency seen before the restart;
* *positions*: a coordinate beyond ``workspace_bound_m`` is ``out_of_bounds`` (the codec
  accepts any finite number); a measurement whose innovation is outside the filter's predicted
  covariance (``|z - x|^2 / S > gate_chi2``, S = predicted position variance + sigma^2,
  chi-square with 3 degrees of freedom) *and* farther than ``gate_min_m`` from the prediction is
  ``gated`` (a marker swap, a reflection). The distance floor keeps real but unmodelled motion
  (an impact, a model-acceleration error) from being rejected by a sub-millimetre noise model.
  Rejections that persist make the point lost after its timeout, or its ride-through limit
  while predicted on the model (then re-acquired);
* *frozen*: a body whose pose (the position, and the vehicle's attitude) repeats to the bit in
  ``frozen_frames`` (3) consecutive frames while the model acceleration is given (the vehicle
  flies: a body in the air never repeats to the bit), and whose filter velocity says it must
  have moved more than ``frozen_motion_m`` (2 mm) since the first of them, is a stalled
  stream re-sent, new frame numbers and capture times on the old poses: the repeats from then
  on are rejected and the point rides through as over a gap (a body at rest that repeats is
  harmless: at 0.26 m/s the third frame is rejected, at 5 cm/s the ninth).

Clocks: capture timestamps are on the mocap clock [us]; ``now_s`` is on the flight clock.
``capture_clock_offset_s`` maps one onto the other (``t_flight = t_capture + offset``); in
simulated time both are the same clock and the offset is 0. The real-time app estimates the
offset online and updates it with :meth:`StateEstimator.set_capture_clock_offset`. Pure code:
no clocks read here.
"""

from __future__ import annotations

from itertools import pairwise
import math
from enum import IntEnum
from collections import deque
from dataclasses import dataclass

import numpy as np
from numba.extending import register_jitable

from slung_wire.mocap_types import ROLE_LOAD, ROLE_VEHICLE, BodySample, MocapFrame
from app.core.params import G_M_S2
from app.core.thrust_model import norm_to_force
from app.core.validation import all_finite, check_number, floats3
from app.core.lazy_fields import vector_field


@dataclass(frozen=True)
class EstimatorConfig:
    """Parameters of :class:`StateEstimator` (validated; a bad value names its field).

    Attributes
    ----------
    cable_length_m : float
        Nominal cable length d [m] (used for w and the consistent vehicle state).
    load_mass_kg : float
        Nominal load mass m [kg] (tension estimate only).
    vehicle_sigma_m, load_sigma_m : float
        Position measurement noise standard deviation [m] of the vehicle body / load marker.
    vehicle_jerk_psd, load_jerk_psd : float
        White-jerk spectral density q [m^2/s^5] of each filter (larger = faster, noisier).
    vehicle_timeout_s, load_timeout_s : float
        Longest prediction without a measurement before the point is reported lost [s].
    capture_clock_offset_s : float
        ``t_flight_s = capture_time_s + offset`` [s]; 0 in simulated time.
    init_frames : int
        Measurements needed before a point counts as converged.
    model_jerk_psd : float
        Jerk density [m^2/s^5] used instead of the ``*_jerk_psd`` while a model acceleration
        is given (:meth:`StateEstimator.set_model_acceleration`): the model carries the
        known part of the motion, so the filter can smooth harder without lag.
    future_tolerance_s : float
        A frame captured more than this after ``now_s`` (flight clock) is rejected [s].
    max_frame_age_s : float
        A frame captured more than this before ``now_s`` is rejected [s] (beyond every
        timeout: it could not make a point fresh anyway).
    seq_time_tol_s : float
        Tolerance of the capture time against the frame number at the learned capture period
        [s] (at least 0.4 periods, plus 1 % of the gap).
    restart_frames : int
        Consecutive, mutually consistent rejected frames accepted as a new frame sequence.
    gate_chi2 : float
        Innovation gate: squared innovation over its predicted variance (3 degrees of
        freedom; 30 has a false-alarm probability of about 1e-6 per measurement).
    gate_min_m : float
        Innovations shorter than this are never gated [m].
    workspace_bound_m : float
        A position with a coordinate beyond +-this is rejected as a bad frame [m].
    vehicle_ride_through_s, load_ride_through_s : float
        Ride-through limits [s] (module docstring, *Gaps*): while the flight code gives a model
        acceleration, a point without a usable measurement for longer than its timeout is
        predicted on the model and stays usable up to this age; then it is lost. Equal to
        the timeout: no ride-through. At least the timeout, at most 1 s (vehicle) and 3 s (load).
    ride_through_gate_m_s2 : float
        While a point is predicted, its gate's distance floor grows by ``a t^2 / 2`` with the
        time ``t`` since its last measurement (the prediction's stated error growth) [m/s^2] ...
    ride_through_gate_max_frac : float
        ... up to this fraction of the cable length (below one half, so a body swapped with
        the other, a jump by the cable length, stays outside the gate).
    frozen_frames : int
        A body whose pose (position, and the attitude of the vehicle) comes with the very same
        bits in this many consecutive frames while the flight code gives a model acceleration
        (the vehicle flies: a real body in the air never repeats to the bit) ...
    frozen_motion_m : float
        ... and that the filter's velocity says must have moved more than this [m] since the
        first of them, is a stalled stream re-sent: the repeats from then on are rejected
        (``frozen``). A body at rest repeating itself is harmless and is fused.
    """

    cable_length_m: float = 0.5
    load_mass_kg: float = 0.144
    vehicle_sigma_m: float = 0.0005
    load_sigma_m: float = 0.0005
    vehicle_jerk_psd: float = 20.0
    load_jerk_psd: float = 20.0
    vehicle_timeout_s: float = 0.1
    load_timeout_s: float = 0.15
    capture_clock_offset_s: float = 0.0
    init_frames: int = 10
    model_jerk_psd: float = 0.02
    future_tolerance_s: float = 0.02
    max_frame_age_s: float = 0.5
    seq_time_tol_s: float = 0.002
    restart_frames: int = 5
    gate_chi2: float = 30.0
    gate_min_m: float = 0.05
    workspace_bound_m: float = 100.0
    vehicle_ride_through_s: float = 0.5
    load_ride_through_s: float = 1.5
    ride_through_gate_m_s2: float = 1.0
    ride_through_gate_max_frac: float = 0.4
    frozen_frames: int = 3
    frozen_motion_m: float = 0.002

    def __post_init__(self) -> None:
        for name in (
            "cable_length_m",
            "load_mass_kg",
            "vehicle_sigma_m",
            "load_sigma_m",
            "vehicle_jerk_psd",
            "load_jerk_psd",
            "vehicle_timeout_s",
            "load_timeout_s",
            "model_jerk_psd",
            "future_tolerance_s",
            "max_frame_age_s",
            "seq_time_tol_s",
            "gate_chi2",
            "gate_min_m",
            "workspace_bound_m",
            "vehicle_ride_through_s",
            "load_ride_through_s",
            "ride_through_gate_m_s2",
            "ride_through_gate_max_frac",
            "frozen_motion_m",
        ):
            check_number(f"EstimatorConfig.{name}", getattr(self, name), lo=0.0)
        check_number("EstimatorConfig.capture_clock_offset_s", self.capture_clock_offset_s)
        if not (isinstance(self.init_frames, int) and self.init_frames >= 1):
            raise ValueError(f"EstimatorConfig.init_frames must be an int >= 1, got {self.init_frames!r}")
        if not (isinstance(self.restart_frames, int) and self.restart_frames >= 2):
            raise ValueError(f"EstimatorConfig.restart_frames must be an int >= 2, got {self.restart_frames!r}")
        for name in ("gate_chi2", "workspace_bound_m", "max_frame_age_s"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"EstimatorConfig.{name} must be > 0, got {getattr(self, name)!r}")
        if not (isinstance(self.frozen_frames, int) and self.frozen_frames >= 2):
            raise ValueError(f"EstimatorConfig.frozen_frames must be an int >= 2, got {self.frozen_frames!r}")
        for role, timeout, ride, most in (("vehicle", self.vehicle_timeout_s, self.vehicle_ride_through_s, 1.0),
                                          ("load", self.load_timeout_s, self.load_ride_through_s, 3.0)):
            if not timeout <= ride <= most:
                raise ValueError(f"EstimatorConfig.{role}_ride_through_s = {ride!r} s must be between "
                                 f"{role}_timeout_s ({timeout!r} s: no ride-through) and {most:g} s (a longer "
                                 f"prediction without a measurement is not bounded): change it")
        if not self.ride_through_gate_max_frac < 0.5:
            raise ValueError(f"EstimatorConfig.ride_through_gate_max_frac = {self.ride_through_gate_max_frac!r} must "
                             f"be below 0.5 (of the cable length), or a body swapped with the other would pass the "
                             f"gate: lower it")


#: :meth:`PointFilter.update` results
STALE, UPDATED, GATED, REACQUIRED = 0, 1, 2, 3


class PointFilter:
    """Three per-axis constant-acceleration Kalman filters sharing one covariance.

    State: for each axis i, ``(position [m], velocity [m/s], acceleration [m/s^2])``; the
    shared covariance is symmetric 3x3. Written out in scalars (the matrices are 3x3: numpy's
    per-call overhead would be most of the cost); :attr:`x` and :attr:`P` give them as arrays.
    """

    def __init__(self, sigma_m: float, jerk_psd: float, *, jit: bool = True):
        self.r = float(sigma_m) * float(sigma_m)
        # filter_update_kernel, compiled by numba (jit=False: the same source run as Python)
        from app.core.tick_kernels import get_tick_kernel

        self._update_kernel = get_tick_kernel("filter_update", jit)
        self.q = jerk_psd
        self._x = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))  # rows = axes
        self._P = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # p00, p01, p02, p11, p12, p22
        self.t_s: float | None = None  # time of the last update (flight clock)
        self.t_fused_s: float | None = None  # flight time at which the last update was fused
        self.n_updates = 0
        self.last_d2 = 0.0  # squared normalised innovation of the last gated measurement
        #: the state predicted without a measurement (ride-through, :meth:`coast_to`):
        #: ``(time [s], state rows, covariance)``, None when the last update is the newest state
        self.coast: tuple | None = None
        #: of the last measurement fused after a prediction: the gap [s] and the distance from
        #: the prediction to it [m] (the prediction's error)
        self.last_gap_s = math.nan
        self.last_gap_error_m = math.nan
        self.last_sample: tuple | None = None  # the last sample's pose, for the frozen check
        self.repeats = 0  # how many samples in a row repeated it to the bit
        self.repeat_since_s = 0.0  # the time of the first of them

    @property
    def x(self) -> np.ndarray:
        """State (3x3): row i = axis i, columns = (position, velocity, acceleration). A copy."""
        return np.array(self._x, dtype=float)

    @property
    def P(self) -> np.ndarray:
        p00, p01, p02, p11, p12, p22 = self._P
        return np.array([[p00, p01, p02], [p01, p11, p12], [p02, p12, p22]])

    def _start(self, t_s: float, z) -> None:
        self._x = ((float(z[0]), 0.0, 0.0), (float(z[1]), 0.0, 0.0), (float(z[2]), 0.0, 0.0))
        # Velocity/acceleration unknown at first: large prior (1 m/s, 10 m/s^2).
        self._P = (self.r, 0.0, 0.0, 1.0, 0.0, 100.0)
        self.t_s = t_s
        self.n_updates = 1
        self.coast = None

    def moved_m(self, dt_s: float) -> float:
        """How far the filter's velocity (of its prediction through a gap, else of its last
        update) moves the point in ``dt_s`` [m]."""
        x = self.coast[1] if self.coast is not None else self._x
        return math.sqrt(x[0][1] * x[0][1] + x[1][1] * x[1][1] + x[2][1] * x[2][1]) * max(dt_s, 0.0)

    def coast_to(self, t_s: float, u_acc, q: float) -> bool:
        """Predict the state to ``t_s`` without a measurement (from the last prediction, or
        the last update), the model acceleration ``u_acc`` held over the interval, jerk
        density ``q``: the Kalman time update, the covariance grown. Returns True when this
        started a prediction (the first since the last update). Nothing when ``t_s`` is not
        later than the state's time."""
        coast = self.coast
        started = coast is None
        t0, x, P = (self.t_s, self._x, self._P) if coast is None else coast
        dt = t_s - t0
        if not dt > 0.0:
            return False
        self.coast = (t_s, *_predict(x, P, dt, u_acc, q))
        return started

    def update(self, t_s: float, pos_m, u_acc=None, q=None, *, gate_chi2: float = math.inf,
               gate_min_m: float = 0.0, lost_after_s: float = math.inf, gate_growth_m_s2: float = 0.0,
               gate_max_m: float = math.inf) -> int:
        """Fuse one position measurement taken at ``t_s``. Returns :data:`UPDATED`,
        :data:`STALE` (not newer than the last update: ignored), :data:`GATED` (innovation
        outside the gate: ignored) or :data:`REACQUIRED` (the point was lost, more than
        ``lost_after_s`` since its last update: the filter restarts at this measurement).

        ``u_acc`` [m/s^2, (3,)]: a model acceleration held since the last update (the
        flight code's prediction from the commanded thrust); the filter's acceleration state
        is then the *unmodelled* part. ``q`` overrides the jerk density for this interval.

        After a prediction without measurements (:meth:`coast_to`) the measurement is fused
        from the prediction, and the gate's distance floor is ``gate_min_m`` plus
        ``gate_growth_m_s2 t^2 / 2`` (t the gap since the last update), at most ``gate_max_m``."""
        if self.t_s is None:
            self._start(t_s, pos_m)
            return UPDATED
        dt = t_s - self.t_s
        if not dt > 0.0:
            return STALE
        if dt > lost_after_s:
            self._start(t_s, pos_m)
            return REACQUIRED
        x, P = self._x, self._P
        coast = self.coast
        if coast is not None:
            # predicted over a gap (ride-through): from the prediction when it is older than
            # this measurement, the gate's floor widened by the prediction's stated error growth
            gap = dt
            if t_s > coast[0]:
                dt, x, P = t_s - coast[0], coast[1], coast[2]
            gate_min_m = max(gate_min_m, min(gate_min_m + 0.5 * gate_growth_m_s2 * gap * gap, gate_max_m))
        (a0, a1, a2), (b0, b1, b2), (c0, c1, c2) = x
        p00, p01, p02, p11, p12, p22 = P
        ux, uy, uz = (0.0, 0.0, 0.0) if u_acc is None else u_acc
        o = self._update_kernel(float(dt), a0, a1, a2, b0, b1, b2, c0, c1, c2, p00, p01, p02, p11, p12, p22,
                                float(pos_m[0]), float(pos_m[1]), float(pos_m[2]), u_acc is not None,
                                float(ux), float(uy), float(uz), float(self.q if q is None else q), self.r,
                                float(gate_chi2), float(gate_min_m))
        if o[_F_GATED]:
            self.last_d2 = o[_F_D2]
            return GATED
        if coast is not None:
            h = 0.5 * dt * dt
            e = [float(pos_m[i]) - (r[0] + dt * r[1] + h * (r[2] + (0.0 if u_acc is None else u_acc[i])))
                 for i, r in enumerate(x)]
            self.last_gap_s, self.last_gap_error_m = gap, math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
            self.coast = None
        self._x = (o[_F_X:_F_X + 3], o[_F_Y:_F_Y + 3], o[_F_Z:_F_Z + 3])
        self._P = o[_F_P:_F_P + 6]
        self.t_s = t_s
        self.n_updates += 1
        return UPDATED


def _predict(x, P, dt: float, u, q: float) -> tuple:
    """The time update of :func:`filter_update_kernel` alone (no measurement): state rows
    ``x`` and covariance ``P`` (p00, p01, p02, p11, p12, p22) predicted over ``dt`` > 0 with
    the model acceleration ``u`` (None: none) held and jerk density ``q``. Returns (rows, P)."""
    h = 0.5 * dt * dt
    ux, uy, uz = (0.0, 0.0, 0.0) if u is None else u
    rows = tuple((r[0] + dt * r[1] + h * r[2] + h * ui, r[1] + dt * r[2] + dt * ui, r[2])
                 for r, ui in zip(x, (ux, uy, uz), strict=True))
    args = (dt, *P, q)
    return rows, covariance_predict_kernel(*args)


@register_jitable
def covariance_predict_kernel(dt, p00, p01, p02, p11, p12, p22, qq):
    """P <- F P F^T + Q of one axis over ``dt`` [s] with F = [[1, dt, dt^2/2], [0, 1, dt],
    [0, 0, 1]] and the discretised white-jerk noise of density ``qq`` [m^2/s^5]
    Q = qq [[dt^5/20, dt^4/8, dt^3/6], [., dt^3/3, dt^2/2], [., ., dt]] (Bar-Shalom,
    'Estimation with applications to tracking and navigation', Sec. 6.2.3); the upper
    triangle (p00, p01, p02, p11, p12, p22) in and out."""
    h = 0.5 * dt * dt
    r00 = p00 + dt * p01 + h * p02
    r01 = p01 + dt * p11 + h * p12
    r02 = p02 + dt * p12 + h * p22
    r11 = p11 + dt * p12
    r12 = p12 + dt * p22
    d2 = dt * dt
    d3 = d2 * dt
    d4 = d3 * dt
    return (r00 + dt * r01 + h * r02 + qq * (d4 * dt / 20.0), r01 + dt * r02 + qq * (d4 / 8.0),
            r02 + qq * (d3 / 6.0), r11 + dt * r12 + qq * (d3 / 3.0), r12 + qq * (d2 / 2.0), p22 + qq * dt)


@register_jitable
def filter_update_kernel(dt, a0, a1, a2, b0, b1, b2, c0, c1, c2, p00, p01, p02, p11, p12, p22,
                         z0, z1, z2, has_u, ux, uy, uz, qq, r, gate_chi2, gate_min_m):
    """One step of :meth:`PointFilter.update` on plain numbers: the state rows a, b, c (axes
    x, y, z of (position, velocity, acceleration)) and the shared covariance p predicted over
    ``dt`` > 0 (with the model acceleration u if ``has_u``, jerk density ``qq``), then the
    position measurement z (variance ``r``) fused unless gated. Returns (gated, d^2, the new
    rows a, b, c (2-10), the new covariance p00, p01, p02, p11, p12, p22 (11-16))."""
    h = 0.5 * dt * dt
    # prediction x <- F x (+ the model acceleration), P <- F P F^T + Q with
    # F = [[1, dt, dt^2/2], [0, 1, dt], [0, 0, 1]] and the discretised white-jerk noise
    # Q = q [[dt^5/20, dt^4/8, dt^3/6], [., dt^3/3, dt^2/2], [., ., dt]] (Bar-Shalom,
    # 'Estimation with applications to tracking and navigation', Sec. 6.2.3)
    x0, v0 = a0 + dt * a1 + h * a2, a1 + dt * a2
    y0, w0 = b0 + dt * b1 + h * b2, b1 + dt * b2
    zz0, u0 = c0 + dt * c1 + h * c2, c1 + dt * c2
    if has_u:
        x0 += h * ux
        v0 += dt * ux
        y0 += h * uy
        w0 += dt * uy
        zz0 += h * uz
        u0 += dt * uz
    n00, n01, n02, n11, n12, n22 = covariance_predict_kernel(dt, p00, p01, p02, p11, p12, p22, qq)
    s = n00 + r
    i0 = z0 - x0
    i1 = z1 - y0
    i2 = z2 - zz0
    e2 = i0 * i0 + i1 * i1 + i2 * i2
    if e2 > gate_min_m * gate_min_m and e2 > gate_chi2 * s:
        return True, e2 / s, a0, a1, a2, b0, b1, b2, c0, c1, c2, p00, p01, p02, p11, p12, p22
    k0, k1, k2 = n00 / s, n01 / s, n02 / s  # Kalman gain (H = [1, 0, 0])
    # P - k P[0, :], symmetrised
    return (False, 0.0, x0 + i0 * k0, v0 + i0 * k1, a2 + i0 * k2, y0 + i1 * k0, w0 + i1 * k1, b2 + i1 * k2,
            zz0 + i2 * k0, u0 + i2 * k1, c2 + i2 * k2,
            n00 - k0 * n00, 0.5 * ((n01 - k0 * n01) + (n01 - k1 * n00)), 0.5 * ((n02 - k0 * n02) + (n02 - k2 * n00)),
            n11 - k1 * n01, 0.5 * ((n12 - k1 * n02) + (n12 - k2 * n01)), n22 - k2 * n02)


@dataclass(frozen=True)
class StateEstimate:
    """Estimated slung-load state at ``time_s`` (world frame z up, SI units).

    ``load_pos_m`` p, ``load_vel_m_s`` v, ``load_acc_m_s2`` load acceleration,
    ``vehicle_pos_m`` P and ``vehicle_vel_m_s`` V (consistent with the taut cable:
    ``P = p + d n``, ``V = v + d w x n``), ``vehicle_pos_meas_m``/``vehicle_vel_meas_m_s`` the
    vehicle filter's own values, ``cable_dir`` n (unit, load -> vehicle), ``cable_rate_rad_s``
    w (n . w = 0), ``cable_dist_m`` the measured |P - p| [m], ``tension_est_n`` m n.(a + g e3)
    [N], ``vehicle_quat_wxyz`` the last mocap attitude (body FLU -> world), ages [s] since the
    last measurement, and the flags ``vehicle_ok`` / ``load_ok`` (tracked, fresh, converged).
    """

    time_s: float
    load_pos_m: np.ndarray
    load_vel_m_s: np.ndarray
    load_acc_m_s2: np.ndarray
    vehicle_pos_m: np.ndarray
    vehicle_vel_m_s: np.ndarray
    vehicle_pos_meas_m: np.ndarray
    vehicle_vel_meas_m_s: np.ndarray
    vehicle_acc_m_s2: np.ndarray
    cable_dir: np.ndarray
    cable_rate_rad_s: np.ndarray
    cable_dist_m: float
    tension_est_n: float
    vehicle_quat_wxyz: np.ndarray
    vehicle_age_s: float
    load_age_s: float
    vehicle_ok: bool
    load_ok: bool

    @property
    def valid(self) -> bool:
        return self.vehicle_ok and self.load_ok

    def __getattr__(self, name: str):
        # only for names not in the instance's __dict__: a 3-vector field made when first read
        return vector_field(self, name, _VECTOR_FIELDS)


class EstF(IntEnum):
    """Index (start of a 3-vector, or a scalar) in the tuple :func:`estimate_kernel` returns
    and :func:`estimate_floats` gives; each member is named as the :class:`StateEstimate`
    field it holds."""

    VEHICLE_POS_MEAS_M = 0     # the vehicle filter's P [m], 3
    VEHICLE_VEL_MEAS_M_S = 3   # its V [m/s], 3
    VEHICLE_ACC_M_S2 = 6       # its A [m/s^2], 3
    LOAD_POS_M = 9             # the load filter's p [m], 3
    LOAD_VEL_M_S = 12          # its v [m/s], 3
    LOAD_ACC_M_S2 = 15         # its a [m/s^2], 3
    VEHICLE_POS_M = 18         # the taut-cable P [m], 3
    VEHICLE_VEL_M_S = 21       # the taut-cable V [m/s], 3
    CABLE_DIR = 24             # n, 3
    CABLE_RATE_RAD_S = 27      # w [rad/s], 3
    CABLE_DIST_M = 30          # |P - p| [m]
    TENSION_EST_N = 31
    VEHICLE_AGE_S = 32
    VEHICLE_OK = 33
    LOAD_AGE_S = 34
    LOAD_OK = 35


#: Length of the tuple :func:`estimate_floats` gives.
N_EST_FLOATS = 36

#: the 3-vector fields of :class:`StateEstimate` and where each starts in :func:`estimate_floats`
_VECTOR_FIELDS = {k.name.lower(): int(k) for k in EstF if int(k) < EstF.CABLE_DIST_M}


# the slots StateEstimator.estimate reads every tick, as plain ints (an enum member's lookup costs more)
_E_VEHICLE_POS_MEAS, _E_LOAD_POS = int(EstF.VEHICLE_POS_MEAS_M), int(EstF.LOAD_POS_M)
_E_CABLE_DIST, _E_TENSION = int(EstF.CABLE_DIST_M), int(EstF.TENSION_EST_N)
_E_VEHICLE_AGE, _E_VEHICLE_OK = int(EstF.VEHICLE_AGE_S), int(EstF.VEHICLE_OK)
_E_LOAD_AGE, _E_LOAD_OK = int(EstF.LOAD_AGE_S), int(EstF.LOAD_OK)


class FilterOut(IntEnum):
    """Index in the tuple :func:`filter_update_kernel` returns."""

    GATED = 0          # the measurement was gated out (state and covariance as before)
    D2 = 1             # its squared innovation over the innovation variance
    ROW_X = 2          # x axis: position, velocity, acceleration, 3
    ROW_Y = 5          # y axis, 3
    ROW_Z = 8          # z axis, 3
    COVARIANCE = 11    # the shared covariance (p00, p01, p02, p11, p12, p22), 6


_F_GATED, _F_D2, _F_X, _F_Y, _F_Z, _F_P = (int(FilterOut.GATED), int(FilterOut.D2), int(FilterOut.ROW_X),
                                          int(FilterOut.ROW_Y), int(FilterOut.ROW_Z), int(FilterOut.COVARIANCE))


def _state_estimate(fields: dict) -> StateEstimate:
    """``StateEstimate(**fields)`` without the frozen dataclass's per-field
    ``object.__setattr__`` (a third of :meth:`StateEstimator.estimate`'s cost): the same
    object, ``fields`` as its ``__dict__``: every scalar field and ``_floats`` (the
    :func:`estimate_floats` tuple), from which each 3-vector field is made when first read."""
    e = object.__new__(StateEstimate)
    object.__setattr__(e, "__dict__", fields)
    return e


def estimate_floats(est: StateEstimate) -> tuple:
    """The numbers of ``est`` as Python floats in the layout :func:`estimate_kernel` returns
    (vehicle filter P, V, A 0-8; load p, v, a 9-17; taut-cable P 18-20, V 21-23; n 24-26;
    w 27-29; |P - p| 30; tension 31; vehicle age 32, ok 33; load age 34, ok 35): the kernel's
    own tuple for an estimate of :meth:`StateEstimator.estimate` (the flight code's per-tick
    reads), else made from the fields."""
    f = est.__dict__.get("_floats")
    if f is None:
        f = (*est.vehicle_pos_meas_m.tolist(), *est.vehicle_vel_meas_m_s.tolist(), *est.vehicle_acc_m_s2.tolist(),
             *est.load_pos_m.tolist(), *est.load_vel_m_s.tolist(), *est.load_acc_m_s2.tolist(),
             *est.vehicle_pos_m.tolist(), *est.vehicle_vel_m_s.tolist(), *est.cable_dir.tolist(),
             *est.cable_rate_rad_s.tolist(), est.cable_dist_m, est.tension_est_n, est.vehicle_age_s,
             est.vehicle_ok, est.load_age_s, est.load_ok)
        f = tuple(map(float, f[:EstF.VEHICLE_OK])) + (f[EstF.VEHICLE_OK], float(f[EstF.LOAD_AGE_S]), f[EstF.LOAD_OK])
    return f


@dataclass
class EstimatorStats:
    """Counters of :class:`StateEstimator` (see the module docstring): ``frames`` fused,
    ``stale`` (frame number not newer), ``out_of_line`` (capture time inconsistent with the
    frame number, or too old for the flight clock), ``future_stamped``, ``restarts`` (new frame
    sequences accepted), ``out_of_bounds`` and ``gated`` body positions, ``reacquired`` points,
    ``vehicle_missing`` / ``load_missing`` (untracked or rejected in a fused frame), ``frozen``
    body samples (a stalled stream's repeats), gaps ``vehicle_predicted`` / ``load_predicted``
    on the model (ride-through) and ``ride_through_exceeded`` (a gap beyond its limit)."""

    frames: int = 0
    stale_frames: int = 0
    out_of_line: int = 0
    future_stamped: int = 0
    restarts: int = 0
    out_of_bounds: int = 0
    gated: int = 0
    reacquired: int = 0
    vehicle_missing: int = 0
    load_missing: int = 0
    frozen: int = 0
    vehicle_predicted: int = 0
    load_predicted: int = 0
    ride_through_exceeded: int = 0

    def as_dict(self) -> dict:
        """Plain ints, for telemetry."""
        return {"frames": self.frames, "stale": self.stale_frames, "out_of_line": self.out_of_line,
                "future_stamped": self.future_stamped, "restarts": self.restarts,
                "out_of_bounds": self.out_of_bounds, "rejected_by_gate": self.gated, "reacquired": self.reacquired,
                "vehicle_missing": self.vehicle_missing, "load_missing": self.load_missing, "frozen": self.frozen,
                "vehicle_predicted": self.vehicle_predicted, "load_predicted": self.load_predicted,
                "ride_through_exceeded": self.ride_through_exceeded}


_MAX_EVENTS = 200


class StateEstimator:
    """Mocap frames in, :class:`StateEstimate` out (see the module docstring for the filter)."""

    def __init__(self, config: EstimatorConfig | None = None, *, jit: bool = True):
        self.config = config or EstimatorConfig()
        c = self.config
        # estimate_kernel, compiled by numba (jit=False: the same source run as Python)
        from app.core.tick_kernels import get_tick_kernel

        self._estimate_kernel = get_tick_kernel("estimate", jit)
        #: the load predicted over a gap is held within this distance of the vehicle [m]
        #: (:meth:`_hold_on_cable`): the configured cable length, until the flight code has
        #: measured the length (with the load hanging) and sets that
        self.cable_hold_m = float(c.cable_length_m)
        self._consts = (float(c.cable_length_m), float(c.load_mass_kg), int(c.init_frames), float(c.vehicle_timeout_s),
                        float(c.load_timeout_s))
        self.vehicle = PointFilter(c.vehicle_sigma_m, c.vehicle_jerk_psd, jit=jit)
        self.load = PointFilter(c.load_sigma_m, c.load_jerk_psd, jit=jit)
        self.vehicle_quat_wxyz = np.array([1.0, 0.0, 0.0, 0.0])
        self.last_frame_number: int | None = None
        self.stats = EstimatorStats()
        self._u_vehicle: tuple | None = None
        self._u_load: tuple | None = None
        self.offset_s = float(c.capture_clock_offset_s)  # capture clock -> flight clock [s]
        self._align_s = 0.0          # extra offset of the current sequence after a restart [s]
        self._last_capture_s: float | None = None  # raw capture time of the last fused frame [s]
        self._period_s: float | None = None       # learned capture period [s]
        self._lag_s = 0.0            # now - capture time of fused frames (smoothed) [s]
        self._candidates: deque = deque(maxlen=c.restart_frames)  # consecutive rejected frames
        self._run = {"vehicle": 0, "load": 0, "frame": 0}  # lengths of the current rejection runs
        #: per point: predicted on the model now (ride-through), and past its limit in this gap
        self._riding = {ROLE_VEHICLE: False, ROLE_LOAD: False}
        self._ride_over = {ROLE_VEHICLE: False, ROLE_LOAD: False}
        self.events: deque = deque(maxlen=_MAX_EVENTS)  # (time [s], text), oldest dropped
        self.events_total = 0

    # -- configuration and events -----------------------------------------------------------
    def set_capture_clock_offset(self, offset_s: float) -> None:
        """Set ``t_flight = t_capture + offset_s`` for the frames added from now on (the
        real-time app's online estimate). A change of at most ``max_frame_age_s`` is a better
        estimate of the same capture clock: the stored times are re-expressed on it, so the
        filters see no jump and nothing is rejected. A larger change is a new capture clock
        (QTM restarted): stored estimates keep their flight times, and any re-alignment this
        estimator made after a detected restart is dropped (the new offset covers it)."""
        check_number("capture_clock_offset_s", offset_s)
        new = float(offset_s)
        delta = new - (self.offset_s + self._align_s)
        if abs(delta) <= self.config.max_frame_age_s:
            for f in (self.vehicle, self.load):
                if f.t_s is not None:
                    f.t_s += delta
                if f.coast is not None:
                    f.coast = (f.coast[0] + delta, *f.coast[1:])
        self.offset_s, self._align_s = new, 0.0

    def _event(self, t_s: float, text: str) -> None:
        self.events.append((t_s, text))
        self.events_total += 1

    def drain_events(self) -> list:
        """The events logged since the last call, oldest first, as ``(time_s, text)``."""
        out = list(self.events)
        self.events.clear()
        return out

    def set_model_acceleration(self, vehicle_acc_m_s2=None, load_acc_m_s2=None) -> None:
        """Model accelerations [m/s^2, world] held from now until the next call (None: no
        model, the plain constant-acceleration filter). See :func:`model_accelerations`."""
        # kept as float tuples for the filters' scalar arithmetic
        self._u_vehicle = _acc_floats(vehicle_acc_m_s2)
        self._u_load = _acc_floats(load_acc_m_s2)

    @property
    def u_vehicle(self) -> np.ndarray | None:
        """The vehicle's model acceleration held [m/s^2, world] (None: no model). A copy."""
        return None if self._u_vehicle is None else np.array(self._u_vehicle)

    @property
    def u_load(self) -> np.ndarray | None:
        """The load's model acceleration held [m/s^2, world] (None: no model). A copy."""
        return None if self._u_load is None else np.array(self._u_load)

    # -- frames -----------------------------------------------------------------------------
    def _in_line(self, n: int, c_s: float) -> bool:
        """Capture time ``c_s`` consistent with frame number ``n`` after the last fused frame."""
        last_n, last_c = self.last_frame_number, self._last_capture_s
        assert last_n is not None and last_c is not None  # called once a frame was fused
        dn = n - last_n
        dc = c_s - last_c
        if not dc > 0.0:
            return False
        T = self._period_s
        if T is None:
            return dc <= 0.1 * dn
        return abs(dc - dn * T) <= max(self.config.seq_time_tol_s, 0.4 * T) + 0.01 * dn * T

    def _reject(self, frame: MocapFrame, c_s: float, t_s: float, why: str) -> None:
        self._candidates.append((frame, c_s))
        if self._run["frame"] == 0:
            self._event(t_s, f"frame {frame.frame_number} rejected: {why}")
        self._run["frame"] += 1

    def add_frame(self, frame: MocapFrame, now_s: float | None = None) -> None:
        """Fuse one mocap frame at its capture time. ``now_s`` [s, flight clock]: the time the
        frame is handed over, for the clock checks and the age of its points (without it, only
        the frame sequence is checked). Rejected frames are counted (module docstring)."""
        c = self.config
        n = frame.frame_number
        c_s = frame.capture_time_us * 1e-6
        t_s = c_s + self.offset_s + self._align_s
        if self.last_frame_number is not None:
            if n <= self.last_frame_number:
                self.stats.stale_frames += 1
                if n < self.last_frame_number:
                    self._reject(frame, c_s, t_s, f"frame number not newer than {self.last_frame_number}")
                    self._try_restart(now_s)
                return
        if now_s is not None and t_s > now_s + c.future_tolerance_s:
            self.stats.future_stamped += 1
            self._reject(frame, c_s, t_s, f"captured {t_s - now_s:.3f} s after now (future-stamped)")
            self._try_restart(now_s)
            return
        if now_s is not None and t_s < now_s - c.max_frame_age_s:
            self.stats.out_of_line += 1
            self._reject(frame, c_s, t_s, f"captured {now_s - t_s:.3f} s before now (too old)")
            self._try_restart(now_s)
            return
        if self.last_frame_number is not None and not self._in_line(n, c_s):
            self.stats.out_of_line += 1
            self._reject(frame, c_s, t_s, f"capture time {c_s:.6f} s out of line with frame number {n} "
                                          f"(last {self.last_frame_number} at {self._last_capture_s:.6f} s)")
            self._try_restart(now_s)
            return
        if self.last_frame_number is not None and self._last_capture_s is not None:  # (set together)
            dn = n - self.last_frame_number
            if dn == 1:
                per = c_s - self._last_capture_s
                self._period_s = per if self._period_s is None else self._period_s + 0.05 * (per - self._period_s)
        self._accept(frame, n, c_s, t_s, now_s)

    def _accept(self, frame: MocapFrame, n: int, c_s: float, t_s: float, now_s: float | None) -> None:
        if self._run["frame"]:
            self._event(t_s, f"frames in line again after {self._run['frame']} rejected")
            self._run["frame"] = 0
        self._candidates.clear()
        self.last_frame_number = n
        self._last_capture_s = c_s
        if now_s is not None:
            lag = now_s - t_s
            self._lag_s = lag if self.stats.frames == 0 else self._lag_s + 0.1 * (lag - self._lag_s)
        self.stats.frames += 1
        c = self.config
        t_fused = t_s if now_s is None else now_s
        veh = self._fuse(frame, ROLE_VEHICLE, self.vehicle, c.vehicle_timeout_s, self._u_vehicle, t_s, t_fused)
        if veh is not None:
            if all_finite(veh.quat_wxyz):
                self.vehicle_quat_wxyz = np.asarray(veh.quat_wxyz, dtype=float)
        else:
            self.stats.vehicle_missing += 1
        if self._fuse(frame, ROLE_LOAD, self.load, c.load_timeout_s, self._u_load, t_s, t_fused) is None:
            self.stats.load_missing += 1

    def _fuse(self, frame: MocapFrame, role: str, f: PointFilter, timeout_s: float, u, t_s: float,
              t_fused: float) -> BodySample | None:
        """Check one body's sample and fuse it; the sample, or None when it was not used."""
        c = self.config
        b = frame.body(role)
        if b is None or not b.tracked:
            return None
        pos = b.pos_world_m
        if not all_finite(pos):
            return None
        lim = c.workspace_bound_m
        if not (-lim <= pos[0] <= lim and -lim <= pos[1] <= lim and -lim <= pos[2] <= lim):
            self.stats.out_of_bounds += 1
            self._body_rejected(role, t_s, f"{role} at {tuple(float(f'{x:.4g}') for x in pos)} m is beyond the "
                                           f"workspace bound {lim:g} m")
            return None
        # a stalled stream re-sends the same pose: a body in the air never repeats to the bit
        key: tuple = pos if type(pos) is tuple else tuple(pos)
        if role == ROLE_VEHICLE:
            q = b.quat_wxyz
            key = (key, q if type(q) is tuple else tuple(q))
        if key == f.last_sample:
            f.repeats += 1
        else:
            f.last_sample, f.repeats, f.repeat_since_s = key, 0, t_s
        if u is not None and f.repeats >= c.frozen_frames - 1 and f.moved_m(t_s - f.repeat_since_s) > c.frozen_motion_m:
            self.stats.frozen += 1
            self._body_rejected(role, t_s, f"{role} pose repeated to the bit in {f.repeats + 1} frames in a row while "
                                           f"it moves at {f.moved_m(1.0):.2f} m/s: a stalled stream re-sent, rejected")
            return None
        # a gap is fused from the model's prediction up to the ride-through limit (whether or not
        # an estimate has started the prediction yet)
        lost_after = timeout_s
        if f.t_s is not None and t_s - f.t_s > timeout_s and (
                self._riding[role] or u is not None and f.n_updates >= c.init_frames and not self._ride_over[role]):
            lost_after = self.ride_limit_s(role)
        coasted = f.coast is not None
        res = f.update(t_s, pos, u, c.model_jerk_psd if u is not None else None, gate_chi2=c.gate_chi2,
                       gate_min_m=c.gate_min_m, lost_after_s=lost_after,
                       gate_growth_m_s2=c.ride_through_gate_m_s2,
                       gate_max_m=c.ride_through_gate_max_frac * c.cable_length_m)
        if res in (UPDATED, REACQUIRED):
            self._ride_over[role] = False
            self._riding[role] = False
            if res == UPDATED and coasted and f.coast is None:
                self._event(t_s, f"{role} pose predicted for {f.last_gap_s:.2f} s, measured again: the prediction "
                                 f"was {100.0 * f.last_gap_error_m:.1f} cm off")
        if res == GATED:
            self.stats.gated += 1
            self._body_rejected(role, t_s, f"{role} measurement rejected by the innovation gate "
                                           f"(d^2 = {f.last_d2:.3g} > {c.gate_chi2:g})")
            return None
        if res == STALE:
            return None
        if res == REACQUIRED:
            self.stats.reacquired += 1
            self._event(t_s, f"{role} re-acquired at {tuple(round(float(x), 3) for x in pos)} m after "
                             f"{self._run[role]} rejected samples")
        elif self._run[role]:
            self._event(t_s, f"{role} measurements accepted again after {self._run[role]} rejected")
        self._run[role] = 0
        f.t_fused_s = t_fused
        return b

    def _body_rejected(self, role: str, t_s: float, text: str) -> None:
        if self._run[role] == 0:
            self._event(t_s, text)
        self._run[role] += 1

    def _try_restart(self, now_s: float | None) -> None:
        """Accept the rejected frames as a new sequence when ``restart_frames`` of them in a
        row are consistent among themselves (numbers and capture times increasing at one
        period)."""
        K = self.config.restart_frames
        cand = list(self._candidates)
        if len(cand) < K:
            return
        pers = []
        for (f0, c0), (f1, c1) in pairwise(cand):
            dn, dc = f1.frame_number - f0.frame_number, c1 - c0
            if dn < 1 or not (0.0 < dc <= 0.1 * dn):
                return
            pers.append(dc / dn)
        T = sorted(pers)[len(pers) // 2]
        if any(abs(p - T) > max(self.config.seq_time_tol_s, 0.4 * T) for p in pers):
            return
        frame_k, c_k = cand[-1]
        old_n = self.last_frame_number
        t_k = c_k + self.offset_s + self._align_s
        realigned = ""
        c = self.config
        if now_s is not None and not (now_s - c.max_frame_age_s <= t_k <= now_s + c.future_tolerance_s):
            lag = min(max(self._lag_s, 0.0), c.max_frame_age_s / 2)
            self._align_s = (now_s - lag) - c_k - self.offset_s
            realigned = f"; capture clock re-aligned by {t_k - (now_s - lag):+.3f} s"
        self.stats.restarts += 1
        self._event(now_s if now_s is not None else t_k,
                    f"frame sequence restarted: frame {frame_k.frame_number} after {old_n}{realigned}")
        self._run["frame"] = 0
        self._period_s = T
        self._candidates.clear()
        for fr, cs in cand:
            self._accept(fr, fr.frame_number, cs, cs + self.offset_s + self._align_s, now_s)

    def ride_limit_s(self, role: str) -> float:
        """The age [s] up to which the point ``role`` rides through a gap: its ride-through limit
        (the longest gap in its measurements) plus the stream's own delay, the frames'
        measured latency and three capture periods (at most the point's timeout), so that a
        body missing from the stream for the limit is still predicted until its next sample
        arrives."""
        c = self.config
        if role == ROLE_VEHICLE:
            ride, timeout = c.vehicle_ride_through_s, c.vehicle_timeout_s
        else:
            ride, timeout = c.load_ride_through_s, c.load_timeout_s
        if ride <= timeout:
            return timeout
        return ride + min(timeout, max(self._lag_s, 0.0) + 3.0 * (self._period_s or 0.0))

    def _ride(self, now_s: float) -> None:
        """Ride-through (module docstring, *Gaps*): a converged point without a measurement for
        longer than its timeout, while a model acceleration is held, is predicted on it to
        ``now_s`` less the frames' latency (:meth:`PointFilter.coast_to`; the last part is the
        estimate's own bounded prediction) until its ride-through limit."""
        c = self.config
        riding = self._riding
        if not (riding[ROLE_VEHICLE] or riding[ROLE_LOAD]):
            # the ordinary tick: both measured within their timeouts (the age below, spelled out)
            v, ld, tv, tl = self.vehicle, self.load, c.vehicle_timeout_s, c.load_timeout_s
            a, b, x, y = v.t_s, v.t_fused_s, ld.t_s, ld.t_fused_s
            if (a is None or now_s - a <= tv and (b is None or now_s - b <= tv)) \
                    and (x is None or now_s - x <= tl and (y is None or now_s - y <= tl)):
                return
        for role, f, u, timeout in ((ROLE_VEHICLE, self.vehicle, self._u_vehicle, c.vehicle_timeout_s),
                                    (ROLE_LOAD, self.load, self._u_load, c.load_timeout_s)):
            t, tf = f.t_s, f.t_fused_s
            if t is None:
                continue
            age = now_s - (t if tf is None or t <= tf else tf)
            if age <= timeout:
                self._riding[role] = False
                continue
            ride = self.ride_limit_s(role)
            was = self._riding[role]
            if u is None or ride <= timeout or f.n_updates < c.init_frames or self._ride_over[role]:
                if was:
                    self._event(now_s, f"{role} pose prediction stopped after {age:.2f} s: no model input, lost")
                self._riding[role] = False
                continue
            if age > ride:
                self._riding[role] = False
                self._ride_over[role] = True
                self.stats.ride_through_exceeded += 1
                self._event(now_s, f"{role} pose predicted for {age:.2f} s without a measurement: beyond the "
                                   f"ride-through limit ({self._ride_limit_text(role)}), lost")
                continue
            if not was:
                self.stats.vehicle_predicted += role == ROLE_VEHICLE
                self.stats.load_predicted += role == ROLE_LOAD
                self._event(now_s, f"{role} pose predicted on the model (no usable measurement for {age:.3f} s; "
                                   f"ride-through up to {self._ride_limit_text(role)})")
            self._riding[role] = True
            lag = min(timeout, max(self._lag_s, 0.0) + _COAST_LAG_MARGIN_S)
            f.coast_to(now_s - lag, u, c.model_jerk_psd)
            if role == ROLE_LOAD:
                self._hold_on_cable()

    def _hold_on_cable(self) -> None:
        """The load predicted over a gap never farther from the vehicle than the cable is long
        (module docstring, *Gaps*): a load that rested on the floor (model acceleration 0) while
        the vehicle climbs is lifted by the taut cable, which a model of accelerations misses
        (the cable snatches it). Beyond the cable length ``d`` from the vehicle's state at the
        prediction's time, the load's position is put back on the sphere of radius ``d`` about
        it, and its velocity takes the vehicle's along the cable when they separate."""
        lf, vf = self.load, self.vehicle
        coast = lf.coast
        if coast is None or vf.t_s is None:
            return
        t_c, rows, cov = coast
        tv, vrows = (vf.coast[0], vf.coast[1]) if vf.coast is not None else (vf.t_s, vf._x)
        dt = t_c - tv
        h = 0.5 * dt * dt
        P = [r[0] + dt * r[1] + h * r[2] for r in vrows]  # the vehicle at the prediction's time
        V = [r[1] + dt * r[2] for r in vrows]
        r0, r1, r2 = P[0] - rows[0][0], P[1] - rows[1][0], P[2] - rows[2][0]
        dist = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
        d = self.cable_hold_m
        if not (dist > d and math.isfinite(dist)):
            return
        n = (r0 / dist, r1 / dist, r2 / dist)  # load -> vehicle
        sep = sum((V[i] - rows[i][1]) * n[i] for i in range(3))  # > 0: the vehicle moves away
        k = max(sep, 0.0)
        lf.coast = (t_c, tuple((P[i] - d * n[i], rows[i][1] + k * n[i], rows[i][2]) for i in range(3)), cov)

    def _ride_limit_text(self, role: str) -> str:
        c = self.config
        ride = c.vehicle_ride_through_s if role == ROLE_VEHICLE else c.load_ride_through_s
        return f"{ride:g} s + {1000.0 * (self.ride_limit_s(role) - ride):.0f} ms of stream delay"

    def predicted_s(self, role: str, now_s: float) -> float:
        """How long the point ``role`` has been predicted on the model without a measurement
        [s] at ``now_s`` (0: measured, or lost)."""
        f = self.vehicle if role == ROLE_VEHICLE else self.load
        if not self._riding[role] or f.t_s is None:
            return 0.0
        tf = f.t_fused_s
        return now_s - (f.t_s if tf is None or f.t_s <= tf else tf)

    def estimate(self, now_s: float) -> StateEstimate:
        """The state predicted to ``now_s`` [s, flight clock] (never raises on missing data:
        lost points are flagged and carry their last prediction, or NaN if never seen)."""
        vf, lf = self.vehicle, self.load
        d, m, init, v_timeout, l_timeout = self._consts
        self._ride(now_s)
        vt, vtf, lt, ltf = vf.t_s, vf.t_fused_s, lf.t_s, lf.t_fused_s
        vx_, lx_ = vf._x, lf._x
        if vf.coast is not None:
            # from the prediction's time; the age still from the last measurement
            vtf = vt if vtf is None or (vt is not None and vt <= vtf) else vtf
            vt, vx_ = vf.coast[0], vf.coast[1]
        if self._riding[ROLE_VEHICLE]:
            v_timeout = self.ride_limit_s(ROLE_VEHICLE)
        if lf.coast is not None:
            ltf = lt if ltf is None or (lt is not None and lt <= ltf) else ltf
            lt, lx_ = lf.coast[0], lf.coast[1]
        if self._riding[ROLE_LOAD]:
            l_timeout = self.ride_limit_s(ROLE_LOAD)
        (a0, a1, a2), (b0, b1, b2), (c0, c1, c2) = vx_
        (d0, d1, d2), (e0, e1, e2), (f0, f1, f2) = lx_
        uv, ul = self._u_vehicle, self._u_load
        ux, uy, uz = uv if uv is not None else _ZERO_U
        vx, vy, vz = ul if ul is not None else _ZERO_U
        o = self._estimate_kernel(
            float(now_s), d, m, G_M_S2, init,
            vt is not None, float(vt or 0.0), vtf is not None, float(vtf or 0.0),
            vf.n_updates, v_timeout, a0, a1, a2, b0, b1, b2, c0, c1, c2, uv is not None, ux, uy, uz,
            lt is not None, float(lt or 0.0), ltf is not None, float(ltf or 0.0),
            lf.n_updates, l_timeout, d0, d1, d2, e0, e1, e2, f0, f1, f2, ul is not None, vx, vy, vz)
        # the 3-vector fields are made from ``o`` when first read (StateEstimate.__getattr__),
        # but for the two the flight computer's telemetry reads every step
        return _state_estimate({
            "time_s": now_s, "vehicle_pos_meas_m": np.array(o[_E_VEHICLE_POS_MEAS:_E_VEHICLE_POS_MEAS + 3]),
            "load_pos_m": np.array(o[_E_LOAD_POS:_E_LOAD_POS + 3]),
            "cable_dist_m": o[_E_CABLE_DIST], "tension_est_n": o[_E_TENSION],
            "vehicle_quat_wxyz": self.vehicle_quat_wxyz.copy(), "vehicle_age_s": o[_E_VEHICLE_AGE],
            "load_age_s": o[_E_LOAD_AGE], "vehicle_ok": o[_E_VEHICLE_OK], "load_ok": o[_E_LOAD_OK],
            "_floats": o,  # the same numbers as floats (estimate_floats), not a field
        })



_ZERO_U = (0.0, 0.0, 0.0)
#: a point predicted over a gap is predicted to now less the frames' latency and this margin
#: [s], so that the frame that ends the gap (captured that long ago) is newer than the prediction
_COAST_LAG_MARGIN_S = 0.03


def _acc_floats(v) -> tuple | None:
    """A model acceleration as a tuple of 3 Python floats (None stays None); a tuple of 3
    floats is taken as it is."""
    if v is None:
        return None
    if type(v) is tuple and len(v) == 3 and type(v[0]) is float and type(v[1]) is float and type(v[2]) is float:
        return v
    return tuple(np.asarray(v, float).reshape(3).tolist())


@register_jitable
def point_kernel(now_s, known, t_s, fused, t_fused_s, n_updates, init_frames, timeout_s,
                 a0, a1, a2, b0, b1, b2, c0, c1, c2, has_u, ux, uy, uz):
    """One point of :meth:`StateEstimator.estimate`: the filter (state rows a, b, c = axes x,
    y, z of (position, velocity, acceleration), last update at ``t_s``, fused at
    ``t_fused_s``) predicted to ``now_s`` with the model acceleration u held (if ``has_u``),
    never beyond ``timeout_s`` after its last update. Returns (position x3, velocity x3,
    total acceleration x3, age [s], ok); NaN, inf and False for a point never seen."""
    if not known:
        nan = math.nan
        return nan, nan, nan, nan, nan, nan, nan, nan, nan, math.inf, False
    # age on the flight clock: since the earlier of the capture time and the time the
    # sample was fused, so it is never negative and grows whatever the timestamps said
    age = max(max(now_s - t_s, now_s - t_fused_s if fused else 0.0), 0.0)
    ok = n_updates >= init_frames and age <= timeout_s
    # Bounded prediction: never extrapolate beyond the timeout (a lost point keeps the
    # state at the timeout horizon rather than running away quadratically).
    dt = (t_s + min(max(now_s - t_s, 0.0), timeout_s)) - t_s
    if dt > 0.0:  # the constant-acceleration prediction over dt
        h = 0.5 * dt * dt
        a0, a1 = a0 + dt * a1 + h * a2, a1 + dt * a2
        b0, b1 = b0 + dt * b1 + h * b2, b1 + dt * b2
        c0, c1 = c0 + dt * c1 + h * c2, c1 + dt * c2
    if has_u:
        dt = max(dt, 0.0)
        h = 0.5 * dt * dt
        a0 += h * ux
        a1 += dt * ux
        a2 += ux
        b0 += h * uy
        b1 += dt * uy
        b2 += uy
        c0 += h * uz
        c1 += dt * uz
        c2 += uz
    return a0, b0, c0, a1, b1, c1, a2, b2, c2, age, ok


@register_jitable
def estimate_kernel(now_s, d, load_mass_kg, g, init_frames,
                    v_known, v_t_s, v_fused, v_t_fused_s, v_n, v_timeout_s,
                    va0, va1, va2, vb0, vb1, vb2, vc0, vc1, vc2, v_has_u, vux, vuy, vuz,
                    l_known, l_t_s, l_fused, l_t_fused_s, l_n, l_timeout_s,
                    la0, la1, la2, lb0, lb1, lb2, lc0, lc1, lc2, l_has_u, lux, luy, luz):
    """:meth:`StateEstimator.estimate` on plain numbers (vehicle ``v_*`` and load ``l_*``
    filters as in :func:`point_kernel`). Returns the vehicle filter's P, V, A (0-8), the load's
    p, v, a (9-17), the taut-cable vehicle state P_c (18-20), V_c (21-23), n (24-26), w (27-29),
    |P - p| (30), the tension estimate (31), vehicle age (32), ok (33), load age (34), ok (35)."""
    P0, P1, P2, V0, V1, V2, A0, A1, A2, v_age, v_ok = point_kernel(
        now_s, v_known, v_t_s, v_fused, v_t_fused_s, v_n, init_frames, v_timeout_s,
        va0, va1, va2, vb0, vb1, vb2, vc0, vc1, vc2, v_has_u, vux, vuy, vuz)
    p0, p1, p2, q0, q1, q2, a0, a1, a2, l_age, l_ok = point_kernel(
        now_s, l_known, l_t_s, l_fused, l_t_fused_s, l_n, init_frames, l_timeout_s,
        la0, la1, la2, lb0, lb1, lb2, lc0, lc1, lc2, l_has_u, lux, luy, luz)
    r0, r1, r2 = P0 - p0, P1 - p1, P2 - p2
    isf = math.isfinite
    dist = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2) if (isf(r0) and isf(r1) and isf(r2)) else math.nan
    # coincident or unseen points (dist NaN): the hanging direction e3
    if dist > 1e-6:
        n0, n1, n2 = r0 / dist, r1 / dist, r2 / dist
    else:
        n0, n1, n2 = 0.0, 0.0, 1.0
    # w = n x (V - v) / d, V_c = v + d w x n
    e0, e1, e2 = V0 - q0, V1 - q1, V2 - q2
    w0, w1, w2 = (n1 * e2 - n2 * e1) / d, (n2 * e0 - n0 * e2) / d, (n0 * e1 - n1 * e0) / d
    c0, c1, c2 = w1 * n2 - w2 * n1, w2 * n0 - w0 * n2, w0 * n1 - w1 * n0
    tension = load_mass_kg * (n0 * a0 + n1 * a1 + n2 * (a2 + g))
    return (P0, P1, P2, V0, V1, V2, A0, A1, A2, p0, p1, p2, q0, q1, q2, a0, a1, a2,
            p0 + d * n0, p1 + d * n1, p2 + d * n2, q0 + d * c0, q1 + d * c1, q2 + d * c2,
            n0, n1, n2, w0, w1, w2, dist, tension, v_age, v_ok, l_age, l_ok)


def model_accelerations(thrust_world_n, vehicle_mass_kg: float, load_mass_kg: float, cable_length_m: float,
                        cable_dir, cable_rate_rad_s, vehicle_vel_m_s, load_vel_m_s, taut: bool,
                        load_on_floor: bool, vehicle_drag_n_s_m: float = 0.0, load_drag_n_s_m: float = 0.0,
                        g_m_s2: float = G_M_S2):
    """(vehicle, load) accelerations [m/s^2, world] implied by the thrust vector F [N].

    Taut cable (seed eqs. 1-3): the tension ``T_c`` follows from the constraint
    ``n . (a_V - a_l) = -d |w|^2``, giving
    ``T_c = (n . F_V / M + d |w|^2 - n . F_l / m) / (1/M + 1/m)`` with the non-cable forces
    ``F_V = F - c_V V``, ``F_l = -c_l v`` (gravity cancels in the difference); then
    ``a_V = (F_V - T_c n)/M - g e3`` and ``a_l = (F_l + T_c n)/m - g e3``.
    Slack: ``a_V = F_V/M - g e3``; the load falls (``-g e3``) or rests (0) on the floor.
    """
    aV, al = model_accelerations_floats(thrust_world_n, vehicle_mass_kg, load_mass_kg, cable_length_m, cable_dir,
                                        cable_rate_rad_s, vehicle_vel_m_s, load_vel_m_s, taut, load_on_floor,
                                        vehicle_drag_n_s_m, load_drag_n_s_m, g_m_s2)
    return np.array(aV), np.array(al)


def model_accelerations_floats(thrust_world_n, vehicle_mass_kg: float, load_mass_kg: float, cable_length_m: float,
                               cable_dir, cable_rate_rad_s, vehicle_vel_m_s, load_vel_m_s, taut: bool,
                               load_on_floor: bool, vehicle_drag_n_s_m: float = 0.0, load_drag_n_s_m: float = 0.0,
                               g_m_s2: float = G_M_S2):
    """:func:`model_accelerations` as two tuples of 3 Python floats (the per-tick form)."""
    # scalar arithmetic (3-vectors: numpy's per-call overhead would dominate)
    M, m, d = vehicle_mass_kg, load_mass_kg, cable_length_m
    cV, cl = vehicle_drag_n_s_m, load_drag_n_s_m
    t0, t1, t2 = floats3(thrust_world_n)
    V0, V1, V2 = floats3(vehicle_vel_m_s)
    v0, v1, v2 = floats3(load_vel_m_s)
    FV0, FV1, FV2 = t0 - cV * V0, t1 - cV * V1, t2 - cV * V2
    Fl0, Fl1, Fl2 = -cl * v0, -cl * v1, -cl * v2
    if taut:
        n0, n1, n2 = floats3(cable_dir)
        w0, w1, w2 = floats3(cable_rate_rad_s)
        nFV = n0 * FV0 + n1 * FV1 + n2 * FV2
        nFl = n0 * Fl0 + n1 * Fl1 + n2 * Fl2
        ww = w0 * w0 + w1 * w1 + w2 * w2
        Tc = max((nFV / M + d * ww - nFl / m) / (1.0 / M + 1.0 / m), 0.0)
        return (((FV0 - Tc * n0) / M, (FV1 - Tc * n1) / M, (FV2 - Tc * n2) / M - g_m_s2),
                ((Fl0 + Tc * n0) / m, (Fl1 + Tc * n1) / m, (Fl2 + Tc * n2) / m - g_m_s2))
    aV = (FV0 / M, FV1 / M, FV2 / M - g_m_s2)
    if load_on_floor:
        return aV, (0.0, 0.0, 0.0)
    return aV, (Fl0 / m, Fl1 / m, Fl2 / m - g_m_s2)


@register_jitable
def model_input_kernel(u, thrust_max_n, curve_factor, b_hat, qw, qx, qy, qz, fi0, fi1, fi2,
                       M, m, d, n0, n1, n2, w0, w1, w2, V0, V1, V2, v0, v1, v2, taut, on_floor, cV, cl, g):
    """The flight computer's model input on plain numbers
    (:func:`app.core.flight_model_input.model_input`): the force the command puts on the
    vehicle ``F = (U(u) + b_hat) z_body(q) - F_I`` (U: the thrust model, z_body the third
    column of q's rotation, F_I = ``fi``), then :func:`model_accelerations_floats` of it (seed
    eqs. 1-3, controller.md Sec. 1: the taut-cable tension from the constraint, or the slack
    cases), each in the same operations and order as the Python forms. Returns (1.0 when all
    six are finite else 0.0, a_V (3) [m/s^2], a_l (3) [m/s^2])."""
    U = norm_to_force(u, thrust_max_n, curve_factor) + b_hat
    t0 = U * (2 * (qx * qz + qw * qy)) - fi0
    t1 = U * (2 * (qy * qz - qw * qx)) - fi1
    t2 = U * (1 - 2 * (qx * qx + qy * qy)) - fi2
    FV0, FV1, FV2 = t0 - cV * V0, t1 - cV * V1, t2 - cV * V2
    Fl0, Fl1, Fl2 = -cl * v0, -cl * v1, -cl * v2
    if taut:
        nFV = n0 * FV0 + n1 * FV1 + n2 * FV2
        nFl = n0 * Fl0 + n1 * Fl1 + n2 * Fl2
        ww = w0 * w0 + w1 * w1 + w2 * w2
        x = (nFV / M + d * ww - nFl / m) / (1.0 / M + 1.0 / m)
        Tc = 0.0 if 0.0 > x else x  # Python's max(x, 0.0), NaN kept
        a = ((FV0 - Tc * n0) / M, (FV1 - Tc * n1) / M, (FV2 - Tc * n2) / M - g,
             (Fl0 + Tc * n0) / m, (Fl1 + Tc * n1) / m, (Fl2 + Tc * n2) / m - g)
    elif on_floor:
        a = (FV0 / M, FV1 / M, FV2 / M - g, 0.0, 0.0, 0.0)
    else:
        a = (FV0 / M, FV1 / M, FV2 / M - g, Fl0 / m, Fl1 / m, Fl2 / m - g)
    isf = math.isfinite
    ok = 1.0 if (isf(a[0]) and isf(a[1]) and isf(a[2]) and isf(a[3]) and isf(a[4]) and isf(a[5])) else 0.0
    return ok, a[0], a[1], a[2], a[3], a[4], a[5]
