"""In-flight estimate of the vehicle's linear drag coefficient (beyond the paper).

The flight code removes the vehicle's drag where the thrust acts (``FlightConfig.
drag_ff_vehicle_n_s_m``, :mod:`app.core.flight_addons`), with a coefficient given by the lab
(``[flight] vehicle_drag_n_s_m``). Vehicles differ: a frame with a larger battery or prop
guards has several times the bench's 0.1 N s/m, and PX4's SIH flies 1.0 N s/m. An
uncompensated drag is a horizontal force ``-(c - c_hat) V`` that turns with the velocity; the
paper's bounded law is soft (about 0.2 m/s^2 per metre of error), so on the paper's 1 m circle
(0.63 m/s) 0.6 N s/m too little costs about 10 cm of tracking error.

The force observer on the centre of mass of vehicle and load
(:class:`app.core.force_estimator.ForceEstimate`, the cable tension internal to it) measures the
horizontal force that the modelled forces (thrust, weight, the drag with the coefficient
flown ``c_hat``) do not explain, ``f_obs``. With the vehicle's drag and a steady wind force
``w`` the only unmodelled forces, ``f_obs = -(c - c_hat) V + w``, so

    z = f_obs - c_hat V = -c V + w          (x and y, world)

is a measurement linear in the unknowns (c, w_x, w_y), whatever c_hat was flown. They are
estimated by a Kalman filter on a random-walk model (c drifts as the battery or the airframe
changes, the wind as it turns): state ``(c, w_x, w_y)``, each step two scalar measurements
with the regressors ``(-V_x, 1, 0)`` and ``(-V_y, 0, 1)``. Estimating w beside c matters: a
wind force read as drag would make c_hat swing at the circle's frequency
(``(w . V)/|V|^2`` changes sign each half lap). Drag and wind are separable where the
velocity's direction changes (a circle, a there-and-back path); on a long straight leg at
constant velocity they are not, and the filter's uncertainty there stays as it was.

No update below ``min_speed_m_s`` (0.05 m/s: a hover, nothing to learn, and the drag does
nothing there anyway; the filter weighs slow samples by their small regressor itself). At 0.2
m/s the slow moves of a short mission taught nothing: `liftoff` (a 5 s hold reached by a climb
and a 0.2 m move) flew vehicles of 0.9 N s/m at 2.0 cm rms on the configured 0.1, 1.7 cm at 0.05
m/s; the random walk's uncertainty still grows, up to its initial value. The
coefficient flown is the estimate clamped to ``[0, max_n_s_m]`` (the lab's stated bound,
``[flight] vehicle_drag_max_n_s_m``). The flight computer steps it only in the slung-load
law's tracking, not while the law's thrust or tilt is limited (as b_hat).

The vertical drag, learnt apart. A climb meets the same drag: on ``liftoff`` (a 0.4 m/s climb
to the hold) the campaign's vehicles of 0.74-0.97 N s/m flew 1.8-2.2 cm rms, the load behind
the reference in the climb and past it at the stop (b_hat reads the drag as a thrust error,
late). The observer's vertical force gives

    z_z = f_obs,z - c_hat V_z = -c_z V_z + w_z

with ``w_z`` the vertical force the models leave unexplained (the thrust error b_hat has not
learnt yet: it moves as b_hat learns, so it walks faster than the wind, ``walk_vertical_n``). A
second filter, state ``(c_z, w_z)``, regressor ``(-V_z, 1)``, at every speed (c_z and w_z
separate where the climb rate changes). It is kept apart from the horizontal one on purpose:
the vertical force also carries what the models get wrong in a climb's acceleration (a vehicle
heavier or lighter than configured), and in a first version that shared c, a vehicle 10 %
lighter with the force estimate on had c driven to 0 in the climb and the law whirled at 3.6 Hz
in roll; apart, a wrong c_z moves only the vertical feed-forward: at worst (c_z at
``max_n_s_m`` = 1.5 N s/m on a vehicle without drag) a negative damping of 1.5 N s/m against
the law's own ``0.95 (M+m)/tau`` (2.7-4.3 N s/m for tau 0.55-0.35 s). What is flown is c_z on the
vertical component of the drag feed-forward (the law's kernel takes it as that component's
coefficient; the estimator's model input takes the share beyond ``c_hat V``,
:func:`vertical_extra_n`, as it takes F_I). It reads low (0.4-0.65 N s/m for vehicles of
0.74-0.95 N s/m), and flights that mostly hover pull it down (a hover's small vertical motions
bias it): that errs on the side of less feed-forward, and those liftoff vehicles flew 1.2-1.5
cm. Pure functions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from app.core.validation import check_number


@dataclass(frozen=True)
class DragEstimatorParams:
    """enabled: estimate the drag in flight (False: the configured coefficient is flown);
    min_speed_m_s: no update below this horizontal speed [m/s]; max_n_s_m: the largest
    coefficient the lab states its vehicle may have [N s/m]; sigma_drag_n_s_m, sigma_wind_n:
    the initial uncertainty of c (about the configured value) and of the wind force w [N];
    walk_drag_n_s_m, walk_wind_n: their random walks per square root of a second;
    sigma_vertical_n, walk_vertical_n: the same of the vertical filter's bias w_z [N] (its
    coefficient c_z takes sigma_drag_n_s_m and walk_drag_n_s_m);
    sigma_force_n: the observer's force noise per sample [N] (its samples are correlated over
    the observer's time constant, so this is larger than the noise of one sample)."""

    enabled: bool = False
    min_speed_m_s: float = 0.05
    max_n_s_m: float = 1.5
    sigma_drag_n_s_m: float = 0.5
    sigma_wind_n: float = 0.3
    walk_drag_n_s_m: float = 0.01
    walk_wind_n: float = 0.02
    sigma_vertical_n: float = 0.5
    walk_vertical_n: float = 0.05
    sigma_force_n: float = 0.3

    def __post_init__(self) -> None:
        if not isinstance(self.enabled, bool):
            raise ValueError(f"DragEstimatorParams.enabled must be true or false, got {self.enabled!r}")
        for k in ("min_speed_m_s", "max_n_s_m", "sigma_drag_n_s_m", "sigma_wind_n", "sigma_vertical_n", "sigma_force_n"):
            check_number(f"DragEstimatorParams.{k}", getattr(self, k), lo=0.0)
        for k in ("walk_drag_n_s_m", "walk_wind_n", "walk_vertical_n"):
            check_number(f"DragEstimatorParams.{k}", getattr(self, k), lo=0.0, lo_open=False)


def drag_filter_init(c0_n_s_m: float, p: DragEstimatorParams) -> tuple:
    """The filter's state ``(theta, P)``: theta = (c [N s/m], w_x [N], w_y [N], world), P its
    covariance (a 3x3 tuple of tuples, in those units squared), starting at the configured
    coefficient and no wind."""
    sc, sw = p.sigma_drag_n_s_m ** 2, p.sigma_wind_n ** 2
    return (float(c0_n_s_m), 0.0, 0.0), ((sc, 0.0, 0.0), (0.0, sw, 0.0), (0.0, 0.0, sw))


def drag_filter_step(state: tuple, dt_s: float, f_obs_n, vel_m_s, c_flown_n_s_m: float,
                     p: DragEstimatorParams) -> tuple:
    """One step of the filter (module docstring): ``f_obs_n`` the observer's unexplained force
    [N, world], ``vel_m_s`` the vehicle's velocity [m/s, world], ``c_flown_n_s_m`` the
    coefficient the observer's model used. Returns the new ``(theta, P)``; unchanged with a
    non-finite input, predicted only (uncertainty grown, capped at the initial) below the
    minimum speed."""
    th, P = state
    vx, vy = float(vel_m_s[0]), float(vel_m_s[1])
    fx, fy = float(f_obs_n[0]), float(f_obs_n[1])
    if not (dt_s > 0.0 and math.isfinite(vx) and math.isfinite(vy) and math.isfinite(fx) and math.isfinite(fy)):
        return state
    qc, qw = p.walk_drag_n_s_m ** 2 * dt_s, p.walk_wind_n ** 2 * dt_s
    cc, cw = p.sigma_drag_n_s_m ** 2, p.sigma_wind_n ** 2
    # the covariance grown by the walk (each diagonal entry capped at its initial value: it
    # starts at its cap and only falls below it), entry by entry
    (p00, p01, p02), (p10, p11, p12), (p20, p21, p22) = P
    p00, p11, p22 = min(p00 + qc, cc), min(p11 + qw, cw), min(p22 + qw, cw)
    t0, t1, t2 = th
    if vx * vx + vy * vy >= p.min_speed_m_s * p.min_speed_m_s:
        r = p.sigma_force_n ** 2
        # two scalar updates, along x then y: regressor h = (-v, 1, 0) / (-v, 0, 1) and
        # z = f - c_flown v; written out per entry with every product and sum of the general
        # h (P h, s = h.P h + r, k = P h / s, theta += k (z - h.theta), P -= k (P h)^T), in
        # the order of the sums over the regressor's entries
        for h0, h1, h2, z in ((-vx, 1.0, 0.0, fx - c_flown_n_s_m * vx), (-vy, 0.0, 1.0, fy - c_flown_n_s_m * vy)):
            q0 = p00 * h0 + p01 * h1 + p02 * h2
            q1 = p10 * h0 + p11 * h1 + p12 * h2
            q2 = p20 * h0 + p21 * h1 + p22 * h2
            s = h0 * q0 + h1 * q1 + h2 * q2 + r
            k0, k1, k2 = q0 / s, q1 / s, q2 / s
            innov = z - (h0 * t0 + h1 * t1 + h2 * t2)
            t0, t1, t2 = t0 + k0 * innov, t1 + k1 * innov, t2 + k2 * innov
            p00, p01, p02 = p00 - k0 * q0, p01 - k0 * q1, p02 - k0 * q2
            p10, p11, p12 = p10 - k1 * q0, p11 - k1 * q1, p12 - k1 * q2
            p20, p21, p22 = p20 - k2 * q0, p21 - k2 * q1, p22 - k2 * q2
    return (t0, t1, t2), ((p00, p01, p02), (p10, p11, p12), (p20, p21, p22))


def drag_flown(state: tuple, p: DragEstimatorParams) -> float:
    """The coefficient the law flies [N s/m]: the estimate, clamped to ``[0, max_n_s_m]``."""
    return min(p.max_n_s_m, max(0.0, float(state[0][0])))


def vertical_filter_init(c0_n_s_m: float, p: DragEstimatorParams) -> tuple:
    """The vertical filter's state ``(theta, P)``: theta = (c_z [N s/m], w_z [N]), P its 2x2
    covariance, starting at the configured coefficient and no unexplained vertical force."""
    return (float(c0_n_s_m), 0.0), ((p.sigma_drag_n_s_m ** 2, 0.0), (0.0, p.sigma_vertical_n ** 2))


def vertical_filter_step(state: tuple, dt_s: float, f_obs_z_n: float, vel_z_m_s: float, c_flown_n_s_m: float,
                         p: DragEstimatorParams) -> tuple:
    """One step of the vertical filter: ``z = f_obs,z - c_flown V_z = -c_z V_z + w_z``, regressor
    ``(-V_z, 1)`` (module docstring). Unchanged with a non-finite input."""
    (cz, wz), ((p00, p01), (p10, p11)) = state
    v, f = float(vel_z_m_s), float(f_obs_z_n)
    if not (dt_s > 0.0 and math.isfinite(v) and math.isfinite(f)):
        return state
    p00 = min(p00 + p.walk_drag_n_s_m ** 2 * dt_s, p.sigma_drag_n_s_m ** 2)
    p11 = min(p11 + p.walk_vertical_n ** 2 * dt_s, p.sigma_vertical_n ** 2)
    h0 = -v
    ph0, ph1 = p00 * h0 + p01, p10 * h0 + p11
    sden = h0 * ph0 + ph1 + p.sigma_force_n ** 2
    k0, k1 = ph0 / sden, ph1 / sden
    innov = (f - c_flown_n_s_m * v) - (h0 * cz + wz)
    return (cz + k0 * innov, wz + k1 * innov), ((p00 - k0 * ph0, p01 - k0 * ph1), (p10 - k1 * ph0, p11 - k1 * ph1))


def vertical_extra_n(state: tuple, p: DragEstimatorParams, c_flown_n_s_m: float, v_ff_z_m_s: float) -> float:
    """The vertical force [N] that flying c_z adds to the drag feed-forward ``c_flown V_ff``:
    ``(c_z - c_flown) V_ff,z``, c_z clamped to ``[0, max_n_s_m]`` (the law's kernel flies c_z
    itself; the estimator's model input takes this share)."""
    return (min(p.max_n_s_m, max(0.0, float(state[0][0]))) - c_flown_n_s_m) * v_ff_z_m_s
