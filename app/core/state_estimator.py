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
cable: ``P_c = p + d n`` and ``V_c = v + d (w x n)`` (the inverse map of controller.md Sec. 1);
the measured distance ``|P - p|`` is reported separately for slack detection.

Missing data: a frame whose load is untracked updates the vehicle only. A point not updated
for longer than its timeout (``vehicle_timeout_s``, ``load_timeout_s``) is reported *lost*:
until then its estimate is the bounded-time prediction. Out-of-order or repeated frames are
ignored and counted.

Clocks: capture timestamps are on the mocap clock [us]; ``now_s`` is on the flight clock.
``capture_clock_offset_s`` maps one onto the other (``t_flight = t_capture + offset``); in
simulated time both are the same clock and the offset is 0. Pure code: no clocks read here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from app.core.mocap_types import ROLE_LOAD, ROLE_VEHICLE, MocapFrame
from app.core.params import G_M_S2
from app.core.validation import check_number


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
        ):
            check_number(f"EstimatorConfig.{name}", getattr(self, name), lo=0.0)
        check_number("EstimatorConfig.capture_clock_offset_s", self.capture_clock_offset_s)
        if not (isinstance(self.init_frames, int) and self.init_frames >= 1):
            raise ValueError(f"EstimatorConfig.init_frames must be an int >= 1, got {self.init_frames!r}")


def _transition(dt: float) -> np.ndarray:
    """State transition of the constant-acceleration model over dt [s]."""
    return np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])


def _process_noise(dt: float, q: float) -> np.ndarray:
    """Discretised white-jerk process noise (Bar-Shalom, 'Estimation with applications to
    tracking and navigation', Sec. 6.2.3, continuous Wiener-process acceleration model)."""
    d2, d3, d4, d5 = dt * dt, dt**3, dt**4, dt**5
    return q * np.array(
        [[d5 / 20.0, d4 / 8.0, d3 / 6.0], [d4 / 8.0, d3 / 3.0, d2 / 2.0], [d3 / 6.0, d2 / 2.0, dt]]
    )


class PointFilter:
    """Three per-axis constant-acceleration Kalman filters sharing one covariance.

    ``x`` is a 3x3 array: row i = axis i, columns = (position [m], velocity [m/s],
    acceleration [m/s^2]).
    """

    def __init__(self, sigma_m: float, jerk_psd: float):
        self.r = sigma_m * sigma_m
        self.q = jerk_psd
        self.x = np.zeros((3, 3))
        self.P = np.zeros((3, 3))
        self.t_s: float | None = None  # time of the last update (flight clock)
        self.n_updates = 0

    def update(self, t_s: float, pos_m, u_acc=None, q=None) -> bool:
        """Fuse one position measurement taken at ``t_s``; False if not newer than the last.

        ``u_acc`` [m/s^2, (3,)]: a model acceleration held since the last update (the
        flight code's prediction from the commanded thrust); the filter's acceleration state
        is then the *unmodelled* part. ``q`` overrides the jerk density for this interval."""
        z = np.asarray(pos_m, dtype=float)
        if self.t_s is None:
            self.x = np.zeros((3, 3))
            self.x[:, 0] = z
            # Velocity/acceleration unknown at first: large prior (1 m/s, 10 m/s^2).
            self.P = np.diag([self.r, 1.0, 100.0])
            self.t_s = t_s
            self.n_updates = 1
            return True
        dt = t_s - self.t_s
        if not dt > 0.0:
            return False
        F = _transition(dt)
        x = self.x @ F.T
        if u_acc is not None:
            u = np.asarray(u_acc, dtype=float)
            x[:, 0] += 0.5 * dt * dt * u
            x[:, 1] += dt * u
        P = F @ self.P @ F.T + _process_noise(dt, self.q if q is None else q)
        s = P[0, 0] + self.r
        k = P[:, 0] / s  # Kalman gain (H = [1, 0, 0])
        innov = z - x[:, 0]
        self.x = x + np.outer(innov, k)
        self.P = P - np.outer(k, P[0, :])
        self.P = 0.5 * (self.P + self.P.T)
        self.t_s = t_s
        self.n_updates += 1
        return True

    def predict(self, t_s: float, u_acc=None) -> np.ndarray:
        """State (3x3) predicted to ``t_s`` without changing the filter (with the model
        acceleration ``u_acc`` held, if given); column 2 is the total acceleration."""
        dt = t_s - (self.t_s if self.t_s is not None else t_s)
        x = self.x.copy() if dt <= 0.0 else self.x @ _transition(dt).T
        if u_acc is not None:
            u = np.asarray(u_acc, dtype=float)
            dt = max(dt, 0.0)
            x[:, 0] += 0.5 * dt * dt * u
            x[:, 1] += dt * u
            x[:, 2] += u
        return x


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


@dataclass
class EstimatorStats:
    frames: int = 0
    stale_frames: int = 0
    vehicle_missing: int = 0
    load_missing: int = 0


class StateEstimator:
    """Mocap frames in, :class:`StateEstimate` out (see the module docstring for the filter)."""

    def __init__(self, config: EstimatorConfig | None = None):
        self.config = config or EstimatorConfig()
        c = self.config
        self.vehicle = PointFilter(c.vehicle_sigma_m, c.vehicle_jerk_psd)
        self.load = PointFilter(c.load_sigma_m, c.load_jerk_psd)
        self.vehicle_quat_wxyz = np.array([1.0, 0.0, 0.0, 0.0])
        self.last_frame_number: int | None = None
        self.stats = EstimatorStats()
        self.u_vehicle: np.ndarray | None = None
        self.u_load: np.ndarray | None = None

    def set_model_acceleration(self, vehicle_acc_m_s2=None, load_acc_m_s2=None) -> None:
        """Model accelerations [m/s^2, world] held from now until the next call (None: no
        model, the plain constant-acceleration filter). See :func:`model_accelerations`."""
        self.u_vehicle = None if vehicle_acc_m_s2 is None else np.asarray(vehicle_acc_m_s2, float)
        self.u_load = None if load_acc_m_s2 is None else np.asarray(load_acc_m_s2, float)

    def add_frame(self, frame: MocapFrame) -> None:
        """Fuse one mocap frame at its capture time (frames older than the last are ignored)."""
        t_s = frame.capture_time_us * 1e-6 + self.config.capture_clock_offset_s
        if self.last_frame_number is not None and frame.frame_number <= self.last_frame_number:
            self.stats.stale_frames += 1
            return
        self.last_frame_number = frame.frame_number
        self.stats.frames += 1
        veh = frame.body(ROLE_VEHICLE)
        qm = self.config.model_jerk_psd
        if veh is not None and veh.tracked and all(math.isfinite(c) for c in veh.pos_world_m):
            self.vehicle.update(t_s, veh.pos_world_m, self.u_vehicle, qm if self.u_vehicle is not None else None)
            if all(math.isfinite(c) for c in veh.quat_wxyz):
                self.vehicle_quat_wxyz = np.asarray(veh.quat_wxyz, dtype=float)
        else:
            self.stats.vehicle_missing += 1
        load = frame.body(ROLE_LOAD)
        if load is not None and load.tracked and all(math.isfinite(c) for c in load.pos_world_m):
            self.load.update(t_s, load.pos_world_m, self.u_load, qm if self.u_load is not None else None)
        else:
            self.stats.load_missing += 1

    def estimate(self, now_s: float) -> StateEstimate:
        """The state predicted to ``now_s`` [s, flight clock] (never raises on missing data:
        lost points are flagged and carry their last prediction, or NaN if never seen)."""
        c = self.config
        xv, v_age, v_ok = self._point(self.vehicle, now_s, c.vehicle_timeout_s, self.u_vehicle)
        xl, l_age, l_ok = self._point(self.load, now_s, c.load_timeout_s, self.u_load)
        P, V = xv[:, 0], xv[:, 1]
        p, v, a = xl[:, 0], xl[:, 1], xl[:, 2]
        rel = P - p
        dist = float(math.sqrt(rel @ rel)) if np.all(np.isfinite(rel)) else math.nan
        # coincident or unseen points (dist NaN): the hanging direction e3
        n = rel / dist if dist > 1e-6 else np.array([0.0, 0.0, 1.0])
        w = np.cross(n, V - v) / c.cable_length_m
        P_c = p + c.cable_length_m * n
        V_c = v + c.cable_length_m * np.cross(w, n)
        tension = c.load_mass_kg * float(n @ (a + np.array([0.0, 0.0, G_M_S2])))
        return StateEstimate(
            time_s=now_s,
            load_pos_m=p,
            load_vel_m_s=v,
            load_acc_m_s2=a,
            vehicle_pos_m=P_c,
            vehicle_vel_m_s=V_c,
            vehicle_pos_meas_m=P,
            vehicle_vel_meas_m_s=V,
            vehicle_acc_m_s2=xv[:, 2],
            cable_dir=n,
            cable_rate_rad_s=w,
            cable_dist_m=dist,
            tension_est_n=tension,
            vehicle_quat_wxyz=self.vehicle_quat_wxyz.copy(),
            vehicle_age_s=v_age,
            load_age_s=l_age,
            vehicle_ok=v_ok,
            load_ok=l_ok,
        )

    def _point(self, f: PointFilter, now_s: float, timeout_s: float, u=None):
        if f.t_s is None:
            return np.full((3, 3), math.nan), math.inf, False
        age = now_s - f.t_s
        ok = f.n_updates >= self.config.init_frames and age <= timeout_s
        # Bounded prediction: never extrapolate beyond the timeout (a lost point keeps the
        # state at the timeout horizon rather than running away quadratically).
        return f.predict(f.t_s + min(max(age, 0.0), timeout_s), u), age, ok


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
    F = np.asarray(thrust_world_n, float)
    V, v = np.asarray(vehicle_vel_m_s, float), np.asarray(load_vel_m_s, float)
    M, m, d = vehicle_mass_kg, load_mass_kg, cable_length_m
    ge3 = np.array([0.0, 0.0, g_m_s2])
    FV = F - vehicle_drag_n_s_m * V
    Fl = -load_drag_n_s_m * v
    if taut:
        n = np.asarray(cable_dir, float)
        w = np.asarray(cable_rate_rad_s, float)
        Tc = (float(n @ FV) / M + d * float(w @ w) - float(n @ Fl) / m) / (1.0 / M + 1.0 / m)
        Tc = max(Tc, 0.0)
        return (FV - Tc * n) / M - ge3, (Fl + Tc * n) / m - ge3
    return FV / M - ge3, (np.zeros(3) if load_on_floor else Fl / m - ge3)
