"""Adaptive feed-forward along the reference's velocity and acceleration (beyond the paper).

On a path that turns (the paper's circle), a force error that scales with the speed (drag not
removed: the coefficient's residual, the rotors' drag, the load's) or with the acceleration
(a vehicle mass or thrust curve not as configured; the inner loop's lag, which turns the
force the vehicle makes behind the one commanded) is steady in the path's frame and turns in
the world's. The world-frame integral force F_I follows a turning force only with a lag, and
the bounded law is soft (about ``0.425 (M+m)/tau^2`` N per metre for small errors), so such a
force stays as a tracking error: in the campaign over vehicles a paper circle flown with
vehicle drag 0.9 N s/m and the true mass held 2 cm of radial and 2.8 cm of along-path error
with the drag coefficient itself estimated right.

The feed-forward is a horizontal force on the vehicle [N, world]

    F_a = alpha V* + beta A*              (V*, A*: the load reference's horizontal velocity and
                                           acceleration; alpha [N s/m], beta [kg])

and alpha, beta follow the normalized gradient of the load's error with a phase lead,
``s = e + lambda v_e`` (e = p - p*, v_e = v - v*, ``lambda = PATH_LEAD_PER_TAU tau``):

    alpha' = -gamma K (s . V*) / (|V*|^2 + v0^2)
    beta'  = -gamma K (s . A*) / (|A*|^2 + a0^2)

projected onto ``|alpha| <= alpha_max``, ``|beta| <= beta_max`` (clamps). ``K`` is the law's
small-error stiffness ``0.425 (M+m)/tau^2`` [N/m] (app.core.double_integrator): a force error
``dF`` holds a quasi-static error ``e ~ dF/K``, so with a residual ``dalpha V*`` the update
is ``alpha' ~ gamma dalpha |V*|^2/(|V*|^2 + v0^2)``: alpha (and likewise beta) approaches its
right value at the rate gamma once the path is faster than v0 (a0). Averaged over a turning
path the update is stable when s lags the force by less than 90 degrees at the path's
frequency (the averaged dynamics of (alpha, beta) on a circle have the eigenvalues
``-gamma (cos phi +- i sin phi)``, phi that lag). The law's position loop (natural frequency
w_n = 0.65/tau rad/s, damping 0.73) makes e lag by 29 degrees at the paper's 0.63 rad/s for
tau = 0.35 s, but by 61 degrees on a circle twice as fast, and the inner loop and the estimator
add theirs: on ``circle-fast`` the plain error made (alpha, beta) swing slowly and tripled the
rms error (0.88 -> 2.75 cm). The lead ``lambda = 2 zeta / w_n`` cancels the loop's first-order
lag (16 degrees left at twice the paper's speed; 0.29 cm there). The clamps bound F_a by ``alpha_max |V*| + beta_max |A*|`` whatever the error
does (docs/disturbances.md). Where the path is at rest (a hover, a waypoint's stop) V* and A*
vanish, and so do F_a and the update: nothing is learnt or flown there. Where the path's speed
changes (a leg's start or stop: the tangential acceleration ``a_t = (V* . A*)/|V*|``), the error
is the law's own transient, not a force that scales with V* or A*: the update is scaled by
``1 / (1 + (a_t/a_t0)^2)`` (a_t0 = 0.1 m/s^2; ``waypoint-fast`` flew 2.53 cm rms without it,
1.95 cm with it and 1.93 cm with the feed-forward off; a circle has a_t = 0).

Pure functions on floats; the flight computer holds (alpha, beta) between steps, steps them
only in the law's tracking with the load seen and the law's thrust and tilt not limited, and
adds F_a to the force it sends (and to the estimator's model input, as F_I).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from app.core.validation import check_number

#: the law's small-error stiffness per unit of total mass and of 1/tau^2 (app.core.double_integrator)
LAW_STIFFNESS_TAU2 = 0.425
#: the phase lead of the error the update uses, ``s = e + lambda v_e``, lambda per tau [-]:
#: 2 zeta / w_n of the law's position loop (zeta 0.73, w_n 0.65/tau), which cancels the loop's
#: first-order lag (module docstring)
PATH_LEAD_PER_TAU = 2.0 * 0.73 / 0.65


@dataclass(frozen=True)
class PathAdaptationParams:
    """rate_1_s: gamma, the rate at which alpha and beta approach their values on a fast path
    [1/s] (0: off, F_a = 0); speed_floor_m_s v0, accel_floor_m_s2 a0: the normalizations'
    floors; alpha_max_n_s_m, beta_max_kg: the clamps; tangential_accel_m_s2 a_t0: the update
    is scaled by ``1 / (1 + (a_t / a_t0)^2)``, a_t the reference's tangential acceleration."""

    rate_1_s: float = 0.0
    speed_floor_m_s: float = 0.2
    accel_floor_m_s2: float = 0.2
    alpha_max_n_s_m: float = 0.5
    beta_max_kg: float = 0.5
    tangential_accel_m_s2: float = 0.1

    def __post_init__(self) -> None:
        check_number("PathAdaptationParams.rate_1_s", self.rate_1_s, lo=0.0, lo_open=False, hi=5.0)
        for k in ("speed_floor_m_s", "accel_floor_m_s2", "tangential_accel_m_s2"):
            check_number(f"PathAdaptationParams.{k}", getattr(self, k), lo=0.0)
        for k in ("alpha_max_n_s_m", "beta_max_kg"):
            check_number(f"PathAdaptationParams.{k}", getattr(self, k), lo=0.0, lo_open=False)

    @property
    def enabled(self) -> bool:
        return self.rate_1_s > 0.0


def law_stiffness_n_m(total_mass_kg: float, time_s: float) -> float:
    """K = 0.425 (M+m)/tau^2 [N/m]: the force that holds one metre of load error in the law's
    small-error region."""
    return LAW_STIFFNESS_TAU2 * total_mass_kg / (time_s * time_s)


def path_adaptation_step(state: tuple, dt_s: float, err_m, ref_vel_m_s, ref_acc_m_s2, stiffness_n_m: float,
                         p: PathAdaptationParams) -> tuple:
    """``(alpha, beta)`` after ``dt_s`` (module docstring): ``err_m`` the load's position error
    p - p* [m, world], ``ref_vel_m_s`` / ``ref_acc_m_s2`` the reference's velocity and
    acceleration (their horizontal parts are used); the flight computer passes the phase-led
    ``s = e + lambda v_e`` as ``err_m``. Unchanged with a non-finite input or off."""
    a, b = state
    if not (p.enabled and dt_s > 0.0):
        return state
    ex, ey = float(err_m[0]), float(err_m[1])
    vx, vy = float(ref_vel_m_s[0]), float(ref_vel_m_s[1])
    ax, ay = float(ref_acc_m_s2[0]), float(ref_acc_m_s2[1])
    if not all(math.isfinite(x) for x in (ex, ey, vx, vy, ax, ay, stiffness_n_m)):
        return state
    # learnt only where the path's speed is steady (a turn at constant speed, a cruise): the
    # tangential acceleration a_t = (V* . A*)/|V*| of a leg's start or stop makes errors of the
    # law's own transient, not of a force that scales with V* or A*
    vv = vx * vx + vy * vy + p.speed_floor_m_s ** 2
    at2 = (vx * ax + vy * ay) ** 2 / vv
    g = p.rate_1_s * stiffness_n_m * dt_s / (1.0 + at2 / (p.tangential_accel_m_s2 ** 2))
    a -= g * (ex * vx + ey * vy) / vv
    b -= g * (ex * ax + ey * ay) / (ax * ax + ay * ay + p.accel_floor_m_s2 ** 2)
    am, bm = p.alpha_max_n_s_m, p.beta_max_kg
    return (min(am, max(-am, a)), min(bm, max(-bm, b)))


def path_feedforward_n(state: tuple, ref_vel_m_s, ref_acc_m_s2) -> tuple:
    """F_a = alpha V* + beta A* [N, world, z = 0] (3 floats); zero where an input is not finite."""
    a, b = state
    fx = a * float(ref_vel_m_s[0]) + b * float(ref_acc_m_s2[0])
    fy = a * float(ref_vel_m_s[1]) + b * float(ref_acc_m_s2[1])
    if not (math.isfinite(fx) and math.isfinite(fy)):
        return (0.0, 0.0, 0.0)
    return (fx, fy, 0.0)
