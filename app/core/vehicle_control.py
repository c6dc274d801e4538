"""Vehicle-only position controller: the controller a user would fly without this project.

Used for take-off, lift-off, set-down, landing and the HOLD failsafe, and as the baseline
(``--controller baseline``) that tracks the load reference by placing the vehicle at
``p*(t) + d e3`` and ignoring the swing.

Structure (PX4 ``mc_pos_control``'s cascade, its default gains): position P -> velocity
setpoint (with feed-forward, clamped) -> velocity PID -> acceleration setpoint (with
feed-forward) -> force::

    v_sp = clamp(v_ref + K_p (P_ref - P))                            [m/s]
    a_sp = a_ref + K_v (v_sp - V) + K_i int(v_sp - V) dt - K_d A     [m/s^2]
    F    = M (a_sp + g e3) + f_taut m g e3                           [N, world]

The load is treated as a vertical weight ``m g`` scaled by ``f_taut`` in [0, 1], the
fraction of the load carried by the cable (1 when taut, 0 with the load on the floor; the
flight code estimates it from the cable geometry). The force is tilt-limited by shrinking
its horizontal part (altitude first, as PX4 does), and its magnitude clamped into the
thrust range. Output: ``thrust_n = |F|``, ``thrust_dir_world = F/|F|``: the same interface
as the slung-load controller, so both feed the same attitude layer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from app.core.params import G_M_S2
from app.core.validation import check_number, floats3

E3 = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class VehicleGains:
    """Cascade gains per axis group (PX4 defaults: MPC_XY_P, MPC_Z_P, MPC_XY_VEL_*_ACC,
    MPC_Z_VEL_*_ACC) [1/s, 1/s, 1/s^2, 1]; velocity limits [m/s]; integral limit [m/s^2]."""

    kp_xy: float = 0.95
    kp_z: float = 1.0
    kv_xy: float = 1.8
    kv_z: float = 4.0
    ki_xy: float = 0.4
    ki_z: float = 2.0
    kd_xy: float = 0.2
    kd_z: float = 0.0
    max_vel_xy_m_s: float = 2.0
    max_vel_z_m_s: float = 1.0
    integral_limit_m_s2: float = 3.0
    #: upward velocity limit [m/s] (None: ``max_vel_z_m_s`` both ways; PX4 MPC_Z_VEL_MAX_UP)
    max_vel_z_up_m_s: float | None = None

    def __post_init__(self) -> None:
        positive = ("max_vel_xy_m_s", "max_vel_z_m_s", "kp_xy", "kp_z", "kv_xy", "kv_z", "max_vel_z_up_m_s")
        for k in self.__dataclass_fields__:
            if getattr(self, k) is None and k == "max_vel_z_up_m_s":
                continue
            check_number(f"VehicleGains.{k}", getattr(self, k), lo=0.0, lo_open=k in positive)


#: The load-unaware PX4 cascade a user would fly (``--controller baseline`` and ``shaped``):
#: PX4 v1.14 defaults MPC_XY_P 0.95, MPC_XY_VEL_P_ACC 1.8, MPC_XY_VEL_I_ACC 0.4,
#: MPC_XY_VEL_D_ACC 0.2, MPC_Z_P 1.0, MPC_Z_VEL_P_ACC 4.0, MPC_Z_VEL_I_ACC 2.0,
#: MPC_Z_VEL_D_ACC 0, MPC_XY_VEL_MAX 12 m/s, MPC_Z_VEL_MAX_UP 3 m/s, MPC_Z_VEL_MAX_DN 1.5 m/s.
PX4_BASELINE_GAINS = VehicleGains(max_vel_xy_m_s=12.0, max_vel_z_m_s=1.5, max_vel_z_up_m_s=3.0)
#: PX4's MPC_TILTMAX_AIR default [rad] (the cascade's own tilt limit; the vehicle's limit
#: ``VehicleLimits.tilt_max_rad`` and the mission's ``max_tilt_deg`` still apply on top).
PX4_TILTMAX_AIR_RAD = math.radians(45.0)
#: PX4's MPC_ACC_HOR default [m/s^2]: the acceleration its trajectory generator plans with
#: (here the mission's profile plans the legs; reported with the baseline for reference).
PX4_ACC_HOR_M_S2 = 3.0


class VehicleCommand:
    """Output of :class:`VehiclePositionController` (world frame, z up): ``thrust_n`` [N],
    ``thrust_dir_world``, ``force_world_n`` [N], ``acc_sp_m_s2``, ``vel_sp_m_s``, ``saturated``.
    Read-only by convention (a plain class: one is made every control step; the controller's
    own makes ``thrust_dir_world``, ``acc_sp_m_s2`` and ``vel_sp_m_s`` when first read)."""

    __slots__ = ("thrust_n", "force_world_n", "saturated", "_floats", "_dir", "_acc", "_vel")
    thrust_n: float
    force_world_n: np.ndarray
    saturated: bool
    _floats: tuple                              # the 9 floats, or () when made from arrays
    _dir: np.ndarray | None
    _acc: np.ndarray | None
    _vel: np.ndarray | None

    def __init__(self, thrust_n: float, thrust_dir_world: np.ndarray, force_world_n: np.ndarray,
                 acc_sp_m_s2: np.ndarray, vel_sp_m_s: np.ndarray, saturated: bool):
        self.thrust_n, self.force_world_n, self.saturated = thrust_n, force_world_n, saturated
        # no floats to make arrays of: all three are given
        self._floats, self._dir, self._acc, self._vel = (), thrust_dir_world, acc_sp_m_s2, vel_sp_m_s

    @staticmethod
    def _of_floats(thrust_n: float, force_world_n: np.ndarray, f9: tuple, saturated: bool) -> VehicleCommand:
        """The command with thrust direction, acceleration and velocity setpoints as the 9
        floats ``f9`` (made into arrays when first read)."""
        c = object.__new__(VehicleCommand)
        c.thrust_n, c.force_world_n, c.saturated = thrust_n, force_world_n, saturated
        c._floats, c._dir, c._acc, c._vel = f9, None, None, None
        return c

    @property
    def thrust_dir_world(self) -> np.ndarray:
        if self._dir is None:
            self._dir = np.array(self._floats[0:3])
        return self._dir

    @property
    def acc_sp_m_s2(self) -> np.ndarray:
        if self._acc is None:
            self._acc = np.array(self._floats[3:6])
        return self._acc

    @property
    def vel_sp_m_s(self) -> np.ndarray:
        if self._vel is None:
            self._vel = np.array(self._floats[6:9])
        return self._vel

    def __repr__(self) -> str:
        return (f"VehicleCommand(thrust_n={self.thrust_n!r}, thrust_dir_world={self.thrust_dir_world!r}, "
                f"force_world_n={self.force_world_n!r}, acc_sp_m_s2={self.acc_sp_m_s2!r}, "
                f"vel_sp_m_s={self.vel_sp_m_s!r}, saturated={self.saturated!r})")


class VehiclePositionController:
    """Cascaded P-PID position controller (module docstring). Stateful: the velocity integral
    and the previous velocity for the derivative term.

    The step runs on Python floats (numpy's per-call overhead dominates on 3-vectors), with the
    operations of the vector form in the same order, so it computes the same numbers."""

    def __init__(self, vehicle_mass_kg: float, load_mass_kg: float, gains: VehicleGains | None = None,
                 tilt_max_rad: float = math.radians(35.0), thrust_min_n: float = 0.5,
                 thrust_max_n: float = 30.0):
        if not vehicle_mass_kg > 0:
            raise ValueError(f"vehicle_mass_kg must be > 0, got {vehicle_mass_kg!r}")
        if not load_mass_kg >= 0:
            raise ValueError(f"load_mass_kg must be >= 0, got {load_mass_kg!r}")
        if not 0 < tilt_max_rad < math.pi / 2:
            raise ValueError(f"tilt_max_rad must be in (0, pi/2), got {tilt_max_rad!r}")
        if not 0 <= thrust_min_n < thrust_max_n:
            raise ValueError("thrust_min_n must be >= 0 and < thrust_max_n")
        self.M, self.m = float(vehicle_mass_kg), float(load_mass_kg)
        self.g = gains or VehicleGains()
        self.tilt_max_rad = float(tilt_max_rad)
        self.thrust_min_n, self.thrust_max_n = float(thrust_min_n), float(thrust_max_n)
        #: velocity integral [m/s] (replaced, never modified in place: callers keep references)
        self.integral = np.zeros(3)
        self._prev_vel: tuple | None = None
        self._gains_src: VehicleGains | None = None
        self._consts: tuple = ()

    def _gain_consts(self) -> tuple:
        """The gains as floats, remade when ``self.g`` is replaced."""
        g = self.g
        if g is not self._gains_src:
            v_up = g.max_vel_z_m_s if g.max_vel_z_up_m_s is None else g.max_vel_z_up_m_s
            il = g.integral_limit_m_s2
            self._consts = (float(g.kp_xy), float(g.kp_z), float(g.kv_xy), float(g.kv_z), float(g.ki_xy),
                            float(g.ki_z), float(g.kd_xy), float(g.kd_z), float(g.max_vel_xy_m_s),
                            float(g.max_vel_z_m_s), float(v_up),
                            # [m/s] per axis: |K_i int| <= limit (numpy.maximum's NaN rule kept)
                            il / _max_nan(g.ki_xy, 1e-9), il / _max_nan(g.ki_z, 1e-9))
            self._gains_src = g
        return self._consts

    def reset(self, integral_m_s2=None) -> None:
        """Clear the state; ``integral_m_s2`` pre-loads the integral (bumpless hand-back)."""
        self.integral = np.zeros(3) if integral_m_s2 is None else np.asarray(integral_m_s2, float).copy()
        self._prev_vel = None

    def step(self, dt_s: float, pos_m, vel_m_s, ref_pos_m, ref_vel_m_s=None, ref_acc_m_s2=None,
             taut_fraction: float = 1.0, acc_m_s2=None, swing_rel_vel_m_s=None,
             swing_damping_1_s: float = 0.0, hover_with_load: bool = False) -> VehicleCommand:
        """One step. ``acc_m_s2``: the vehicle's estimated acceleration for the D term (the
        mocap filter's; a backward difference of the velocity is used when None).

        Swing damping (optional, off for the baseline): with the load's horizontal velocity
        relative to the vehicle ``x_r'`` (``swing_rel_vel_m_s``), adding ``k x_r'`` to the
        horizontal acceleration turns the cable pendulum ``x_r'' = -(g/d) x_r - a_V`` into
        ``x_r'' = -(g/d) x_r - k x_r'``: damping ratio ``k / (2 sqrt(g/d))`` (0.28 for
        k = 2.5 1/s on a 0.5 m cable).

        ``hover_with_load``: the force is ``(M + f m)(a_sp + g e3)``, as PX4 scales its
        acceleration setpoint by the hover thrust its estimator has learned with the load
        hanging (instead of ``M (a_sp + g e3) + f m g e3``)."""
        kp_xy, kp_z, kv_xy, kv_z, ki_xy, ki_z, kd_xy, kd_z, vmax_xy, vmax_z, v_up, lim_xy, lim_z = \
            self._gain_consts()
        px, py, pz = floats3(pos_m, "pos_m")
        vx, vy, vz = floats3(vel_m_s, "vel_m_s")
        rx, ry, rz = floats3(ref_pos_m, "ref_pos_m")
        rvx, rvy, rvz = (0.0, 0.0, 0.0) if ref_vel_m_s is None else floats3(ref_vel_m_s, "ref_vel_m_s")
        rax, ray, raz = (0.0, 0.0, 0.0) if ref_acc_m_s2 is None else floats3(ref_acc_m_s2, "ref_acc_m_s2")
        dt = float(dt_s)
        # velocity setpoint, clamped
        sx, sy, sz = rvx + kp_xy * (rx - px), rvy + kp_xy * (ry - py), rvz + kp_z * (rz - pz)
        h = math.hypot(sx, sy)
        if h > vmax_xy:
            c = vmax_xy / h
            sx, sy = sx * c, sy * c
        sz = min(max(sz, -vmax_z), v_up)
        ex, ey, ez = sx - vx, sy - vy, sz - vz
        if acc_m_s2 is not None:
            dx, dy, dz = floats3(acc_m_s2, "acc_m_s2")
        elif self._prev_vel is None or dt <= 0:
            dx = dy = dz = 0.0
        else:
            qx, qy, qz = self._prev_vel
            dx, dy, dz = (vx - qx) / dt, (vy - qy) / dt, (vz - qz) / dt
        self._prev_vel = (vx, vy, vz)
        ix, iy, iz = self.integral.tolist()
        ax = rax + kv_xy * ex + ki_xy * ix - kd_xy * dx
        ay = ray + kv_xy * ey + ki_xy * iy - kd_xy * dy
        az = raz + kv_z * ez + ki_z * iz - kd_z * dz
        if swing_rel_vel_m_s is not None and swing_damping_1_s > 0.0:
            k = float(swing_damping_1_s)
            wx, wy, _ = floats3(swing_rel_vel_m_s, "swing_rel_vel_m_s")
            ax, ay = ax + k * wx, ay + k * wy
        f = min(max(float(taut_fraction), 0.0), 1.0)
        M = self.M
        if hover_with_load:
            Mt = M + f * self.m
            Fx, Fy, Fz = Mt * (ax + 0.0), Mt * (ay + 0.0), Mt * (az + G_M_S2)
        else:
            w = f * self.m * G_M_S2
            Fx, Fy, Fz = M * (ax + 0.0) + w * 0.0, M * (ay + 0.0) + w * 0.0, M * (az + G_M_S2) + w
        # Tilt limit: keep the vertical component, shrink the horizontal one.
        saturated = False
        Fz = max(Fz, 1e-3)
        Fh = math.hypot(Fx, Fy)
        Fh_max = Fz * math.tan(self.tilt_max_rad)
        if Fh > Fh_max:
            c = Fh_max / Fh
            Fx, Fy = Fx * c, Fy * c
            saturated = True
        U = math.sqrt(Fx * Fx + Fy * Fy + Fz * Fz)
        if U > self.thrust_max_n or U < self.thrust_min_n:
            saturated = True
            c = min(max(U, self.thrust_min_n), self.thrust_max_n) / U
            Fx, Fy, Fz = Fx * c, Fy * c, Fz * c
            U = math.sqrt(Fx * Fx + Fy * Fy + Fz * Fz)
        # Anti-windup: integrate only while not saturated (or when it unwinds).
        if dt > 0 and (not saturated):
            # (a vertical integral beyond its limit, wound there by the take-off spool-up, is
            # integrated back, not cut to the limit: takeoff_spool_up)
            self.integral = np.array((min(max(ix + ex * dt, -lim_xy), lim_xy), min(max(iy + ey * dt, -lim_xy), lim_xy),
                                      min(max(iz + ez * dt, min(-lim_z, iz)), max(lim_z, iz))))
        return VehicleCommand._of_floats(U, np.array((Fx, Fy, Fz)), (Fx / U, Fy / U, Fz / U, ax, ay, az, sx, sy, sz),
                                         saturated)


#: Take-off from the floor, until the vehicle has left it (risen ``TAKEOFF_LIFTED_M`` [m] above
#: its height when the take-off began): the cascade's vertical integral also grows by
#: ``TAKEOFF_SPOOL_M_S3`` [m/s^2 per s] while the climb asks to go up, and the horizontal one is
#: held (:func:`takeoff_spool_up`). A vehicle the thrust model overrates (a third heavier or
#: weaker than configured: the hover-thrust check accepts up to its tolerance) otherwise sat on the
#: floor for 7 s while the integral wound up at the position error's pace, and ran out of the
#: hover-thrust check's time; and its horizontal integral, wound up against the floor's
#: friction, threw it 0.37 m sideways when it came free. A vehicle the model fits leaves the
#: floor on the feed-forward within a few ticks. (PX4's mc_pos_control resets its integrators
#: until its take-off ramp starts, then ramps the climb's velocity limit over MPC_TKO_RAMP_T
#: with the tilt limited to MPC_TILTMAX_LND until it flies: MulticopterPositionControl.cpp.)
TAKEOFF_SPOOL_M_S3 = 1.5
TAKEOFF_LIFTED_M = 0.01


def takeoff_spool_limit_m_s2(gains: VehicleGains, tolerance_frac: float) -> float:
    """How far the take-off spool-up may wind the vertical integral on the floor [m/s^2]: far
    enough for the heaviest vehicle the hover-thrust check accepts (k = 1 - ``tolerance_frac``:
    it needs ``g (1/k - 1)`` more than the model's hover, with a tenth more for the climb), and
    never less than the cascade's own ``integral_limit_m_s2``."""
    tol = min(max(float(tolerance_frac), 0.0), 0.9)
    return max(float(gains.integral_limit_m_s2), 1.1 * G_M_S2 * (1.0 / (1.0 - tol) - 1.0))


def takeoff_spool_up(ctrl: VehiclePositionController, integral_before, ground_z_m: float, z_m: float,
                     cmd: VehicleCommand, dt_s: float, limit_m_s2: float | None = None) -> tuple[np.ndarray, float]:
    """``(integral, ground_z_m)`` after one take-off step ``cmd`` of ``ctrl``: on the floor
    (the vehicle's height ``z_m`` [m] not yet :data:`TAKEOFF_LIFTED_M` above ``ground_z_m``
    [m]) the vertical part of the integral ``ctrl`` left ramped by :data:`TAKEOFF_SPOOL_M_S3`
    while the command's velocity setpoint points up, up to ``limit_m_s2``
    (:func:`takeoff_spool_limit_m_s2`; None: the integral limit), the
    horizontal part back to ``integral_before``; off the floor (or ``ground_z_m`` NaN) the
    integral as ``ctrl`` left it and ``ground_z_m`` NaN from then on. Wound past the cascade's
    integral limit, the vertical integral is kept there once the vehicle flies
    (:meth:`VehiclePositionController.step` only integrates it back), until the hover-thrust
    measurement flies the thrust the vehicle makes: the flight code then takes the part the
    new model explains out of it (:func:`app.core.flight_blending.integral_rebased`) and cuts the
    rest back to the limit (:func:`integral_within_limit`)."""
    i1 = ctrl.integral
    if not z_m <= ground_z_m + TAKEOFF_LIFTED_M:  # off the floor (NaN: already)
        return i1, math.nan
    g = ctrl.g
    iz = float(i1[2])
    ki = float(g.ki_z)
    if ki > 0.0 and dt_s > 0.0 and cmd.vel_sp_m_s[2] > 0.0:
        lim = g.integral_limit_m_s2 if limit_m_s2 is None else max(float(limit_m_s2), g.integral_limit_m_s2)
        iz = min(iz + TAKEOFF_SPOOL_M_S3 * dt_s / ki, lim / ki)
    return np.array((float(integral_before[0]), float(integral_before[1]), iz)), ground_z_m


def integral_within_limit(ctrl: VehiclePositionController) -> np.ndarray:
    """``ctrl``'s integral with its vertical part cut back to the cascade's limit (x and y as
    they are): once the hover-thrust measurement flies the vehicle's thrust, what the take-off
    spool-up wound past the limit is not the vehicle's weight (a vehicle held down, or snagged,
    on the floor), and a climb on it would not stop."""
    i = ctrl.integral
    g = ctrl.g
    lim = g.integral_limit_m_s2 / _max_nan(g.ki_z, 1e-9)
    iz = float(i[2])
    if -lim <= iz <= lim:
        return i
    return np.array((float(i[0]), float(i[1]), min(max(iz, -lim), lim)))


def _max_nan(a: float, b: float) -> float:
    """``numpy.maximum`` of two floats (NaN if either is NaN)."""
    a, b = float(a), float(b)
    return a if (a != a or a >= b) else b if b == b else b
