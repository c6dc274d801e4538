"""One full control step of the slung-load controller, pure and stateful.

Public API
----------
* :func:`control_kernel` / :func:`flight_kernel` -- the flat-float kernels; the first lines of
  :func:`control_kernel` are the paper's Sec. IV map (p, v, P, V) -> (e, v_e, n, w), which
  :class:`ControlOutput` reports (``e_m``, ``v_e_m_s``, ``n``, ``w_rad_s``).
* :class:`SlungLoadController` -- pure: ``.step(load_pos_m, load_vel_m_s, vehicle_pos_m,
  vehicle_vel_m_s, ref, b_hat_n) -> ControlOutput``: law (18) + backstepping (T, tau) + input map
  (U, r) + estimator rate b_hat' (the paper's eq. (18), the ECC 2016 law, eqs. (8)-(9), Sec. VI).
  No state, no clock.
* :class:`FlightController` -- stateful wrapper for flight: ``.step(dt_s, load_pos_m,
  load_vel_m_s, vehicle_pos_m, vehicle_vel_m_s, q_world_flu, ref, yaw_sp_rad) -> FlightOutput``
  adds the thrust/tilt limits, the attitude layer (:mod:`app.core.attitude`), the rate of r
  (filtered backward difference) as feed-forward, and integrates b_hat over ``dt_s`` with the
  projection (forward Euler; frozen while the thrust or tilt is saturated, because the
  estimator assumes the commanded thrust is applied).
* :class:`ControllerFault` (a ValueError) -- raised, with the reason, when the law is undefined
  (non-finite input, degenerate cable vector, |Td| = 0, |U_x| = 0). Flight code must catch it
  and fail safe.

Conventions: world frame z up (ENU-like), SI units; n = (P - p)/|P - p| (normalized, so a
measured cable a few mm off d still gives a unit vector; in the taut model |P - p| = d and this
is the seed's n = (P - p)/d), w = n x (V - v)/d.

One implementation of the math: the kernels below and the functions they call are plain-float
Python registered with numba's ``register_jitable``. ``jit=True`` (default) compiles the very
same source with ``numba.njit(cache=True)`` on first use; ``jit=False`` runs it as Python (the
reference path; tests check both agree at many random states).
numba keys its disk cache on this file only; the cache is flushed when any kernel module's source
changed by :mod:`app.plumbing.numba_cache`, which ``app/__init__.py`` runs before any kernel loads.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum, IntEnum, IntFlag
from typing import Any, cast

import numpy as np
from numba.extending import register_jitable

from app.core.attitude import attitude_kernel
from app.core.backstepping import backstepping_kernel
from app.core.errors import SlungError
from app.core.estimator import estimator_rate, phi_dot_grad_v
from app.core.input_map import input_map_kernel
from app.core.params import (AttitudeGains, BacksteppingGains, EstimatorParams, SystemParams,
                             ThrustModelParams, VehicleLimits)
from app.core.reference import RefSample
from app.core.validation import all_finite, floats3

class CtlIn(IntEnum):
    """Start of each argument group of :func:`control_kernel` (the first :data:`N_CONTROL_IN`
    arguments of :func:`flight_kernel`); packed only by :func:`pack_control_args`."""

    LOAD_POS = 0      # p [m], 3
    LOAD_VEL = 3      # v [m/s], 3
    VEHICLE_POS = 6   # P [m], 3
    VEHICLE_VEL = 9   # V [m/s], 3
    REF = 12          # reference pos, vel, acc, jerk, snap (ref_floats), 15
    B_HAT = 27        # b_hat [N]
    LAW = 28          # model, gains, estimator (_law_consts), 16


#: Number of arguments of :func:`control_kernel`.
N_CONTROL_IN = 44


class FltIn(IntEnum):
    """Start of each argument group :func:`flight_kernel` takes after the control arguments;
    packed only by :func:`pack_flight_args`."""

    ATTITUDE = 44     # q (w, x, y, z) body FLU -> world, yaw setpoint [rad], yaw rate ff [rad/s], 6
    DT = 50           # time since the previous step [s]
    HAVE_PREV = 51    # 1.0 when R_PREV holds the previous sent r
    R_PREV = 52       # previous sent r, 3
    RDOT_PREV = 55    # filtered r' [1/s], 3
    LIMITS = 58       # attitude gains, limits, thrust model (FlightController._consts2), 9


#: Number of arguments of :func:`flight_kernel`.
N_FLIGHT_IN = 67


class CtlOut(IntEnum):
    """Index (start of a 3-vector, or a scalar) in the tuple :func:`control_kernel` returns
    (also the first :data:`N_CONTROL_OUT` entries of :func:`flight_kernel`'s)."""

    THRUST_N = 0         # U = |U_x| - b_hat [N]
    R = 1                # thrust direction r, 3 (flight_kernel: the sent r)
    UX_N = 4             # U_x [N], 3
    UX_NORM_N = 7        # |U_x| [N]
    TENSION_INPUT = 8    # T [m/s^2]
    TAU = 9              # tau [rad/s^2], 3
    LYAPUNOV_V = 12
    LYAPUNOV_W = 13
    B_HAT_DOT_N_S = 14
    PHI_DV = 15          # Phi^T dV/dx
    E_M = 16             # e [m], 3
    V_E_M_S = 19         # v_e [m/s], 3
    N = 22               # n, 3
    W_RAD_S = 25         # w [rad/s], 3
    ND = 28              # nd, 3
    XI = 31
    E_W = 32             # e_w [rad/s], 3
    CABLE_LENGTH_M = 35  # |P - p| [m]
    TD_NORM = 36         # |Td| [m/s^2]
    W_D = 37             # w_d [rad/s], 3
    V_XI = 40
    N_DOT_UX_N = 41      # n . U_x [N]


#: Length of the tuple returned by :func:`control_kernel`.
N_CONTROL_OUT = 42


class FltOut(IntEnum):
    """Index in the tuple :func:`flight_kernel` returns, after the control part."""

    RATE_SP = 42         # body-rate setpoint FRD [rad/s], 3
    THRUST_NORM = 45
    ATTITUDE_ERROR = 46  # [rad]
    TILT = 47            # tilt of the sent r [rad]
    B_HAT = 48           # b_hat after dt [N]
    RDOT = 49            # filtered r' [1/s], 3
    THRUST_SENT = 52     # thrust sent [N] (after limits)
    FLAGS = 53           # the Saturation bits, as a float: 1 = thrust limited, 2 = tilt limited, 3 = both


#: Length of the tuple returned by :func:`flight_kernel`.
N_FLIGHT_OUT = 54


class Saturation(IntFlag):
    """The limits :func:`flight_kernel` applied (``FltOut.FLAGS``, written as a float; b_hat is
    frozen while any is set)."""

    THRUST = 1  # U clamped to [thrust_min, thrust_max]
    TILT = 2    # r rotated toward vertical to tilt_max


# the bits as the kernel writes them (numba compiles module-level numbers as constants)
_SAT_THRUST, _SAT_TILT = int(Saturation.THRUST), int(Saturation.TILT)
_SAT_THRUST_F, _SAT_TILT_F = float(Saturation.THRUST), float(Saturation.TILT)


class AddOut(IntEnum):
    """Index in the add-on tuple :func:`flight_addons_kernel` returns (its second element)."""

    FORCE_N = 0            # F_f = U r + drag_ff + F_I [N, world], 3
    ADDED_N = 3            # drag_ff + F_I [N], 3
    FORCE_NORM_N = 6       # |F_f| [N]
    ATTITUDE_OK = 7        # 1.0 when the attitude layer ran on F_f (|F_f| finite and > 0)
    RATE_SP = 8            # its body-rate setpoint FRD [rad/s], 3
    THRUST_NORM = 11       # its normalised thrust
    ATTITUDE_ERROR = 12    # [rad]
    TILT = 13              # [rad]
    FORCE_INTEGRAL_N = 14  # F_I after this step [N], 3
    INTEGRATED = 17        # 1.0 when F_I was stepped (not while the law saturates)
    FINITE = 18            # 1.0 when every entry of the flight kernel's tuple is finite


#: Length of the add-on tuple of :func:`flight_addons_kernel`.
N_ADDON_OUT = 19

# the indices FlightController.step reads, as plain ints (an enum member's lookup costs more)
_I_R, _I_B_HAT, _I_RDOT, _I_FLAGS = int(CtlOut.R), int(FltOut.B_HAT), int(FltOut.RDOT), int(FltOut.FLAGS)
_I_RATE_SP, _I_THRUST_NORM, _I_THRUST_SENT = int(FltOut.RATE_SP), int(FltOut.THRUST_NORM), int(FltOut.THRUST_SENT)
_I_ATTITUDE_ERROR, _I_TILT = int(FltOut.ATTITUDE_ERROR), int(FltOut.TILT)
_A_FINITE = int(AddOut.FINITE)


class FaultReason(Enum):
    """Why :class:`ControllerFault` was raised (its ``reason``)."""

    DIVISION_BY_ZERO = "division by zero"  # the pure-Python kernel divided by zero
    NOT_FINITE = "not finite"  # the law's output is not finite or not defined (the message says which)
    BAD_INPUT = "bad input"  # an argument out of its domain (a negative time step)


class ControllerFault(SlungError, ValueError):
    """The control law is undefined at this state; the message says why (``reason``: a
    :class:`FaultReason`). Fail safe."""

    reason: FaultReason


@register_jitable
def control_kernel(p0, p1, p2, v0, v1, v2, P0, P1, P2, V0, V1, V2,
                   rp0, rp1, rp2, rv0, rv1, rv2, ra0, ra1, ra2, rj0, rj1, rj2, rs0, rs1, rs2,
                   b_hat, M, m, d, grav, v_th, k_th, v_om, k_om, k_di, di_len, di_time,
                   k_b, b_max, eps, delta, n_exp):
    """Law + input map + estimator rate from the physical state (the paper's Secs. IV-VI).

    Returns the N_CONTROL_OUT-tuple (index: meaning):
    0 U [N] (= |U_x| - b_hat), 1-3 r, 4-6 U_x [N], 7 |U_x| [N], 8 T [m/s^2], 9-11 tau [rad/s^2],
    12 V, 13 W, 14 b_hat' [N/s], 15 Phi^T dV/dx, 16-18 e [m], 19-21 v_e [m/s], 22-24 n,
    25-27 w [rad/s], 28-30 nd, 31 xi, 32-34 e_w [rad/s], 35 |P - p| [m], 36 |Td| [m/s^2],
    37-39 w_d [rad/s], 40 V_xi, 41 n . U_x [N].
    """
    e0, e1, e2 = p0 - rp0, p1 - rp1, p2 - rp2
    ve0, ve1, ve2 = v0 - rv0, v1 - rv1, v2 - rv2
    c0, c1, c2 = P0 - p0, P1 - p1, P2 - p2
    L = math.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
    n0, n1, n2 = c0 / L, c1 / L, c2 / L
    dv0, dv1, dv2 = (V0 - v0) / d, (V1 - v1) / d, (V2 - v2) / d
    w0, w1, w2 = n1 * dv2 - n2 * dv1, n2 * dv0 - n0 * dv2, n0 * dv1 - n1 * dv0
    b = backstepping_kernel(e0, e1, e2, ve0, ve1, ve2, n0, n1, n2, w0, w1, w2,
                            ra0, ra1, ra2, rj0, rj1, rj2, rs0, rs1, rs2,
                            grav, v_th, k_th, v_om, k_om, k_di, di_len, di_time)
    T = b[0]
    tau0, tau1, tau2 = b[1], b[2], b[3]
    im = input_map_kernel(n0, n1, n2, w0, w1, w2, T, tau0, tau1, tau2, M, m, d)
    Uxn = im[3]
    ww = w0 * w0 + w1 * w1 + w2 * w2
    phi = phi_dot_grad_v(T, ww, n0, n1, n2, b[13], b[14], b[15], b[10], b[11], b[12],
                         tau0, tau1, tau2, Uxn, M, m, d, v_om)
    bdot = estimator_rate(phi, b_hat, k_b, b_max, eps, delta, n_exp)
    return (Uxn - b_hat, im[4], im[5], im[6], im[0], im[1], im[2], Uxn, T, tau0, tau1, tau2,
            b[4], b[5], bdot, phi, e0, e1, e2, ve0, ve1, ve2, n0, n1, n2, w0, w1, w2,
            b[6], b[7], b[8], b[9], b[10], b[11], b[12], L, b[16], b[17], b[18], b[19], b[26], im[7])


@register_jitable
def flight_kernel(p0, p1, p2, v0, v1, v2, P0, P1, P2, V0, V1, V2,
                  rp0, rp1, rp2, rv0, rv1, rv2, ra0, ra1, ra2, rj0, rj1, rj2, rs0, rs1, rs2,
                  b_hat, M, m, d, grav, v_th, k_th, v_om, k_om, k_di, di_len, di_time,
                  k_b, b_max, eps, delta, n_exp,
                  qw, qx, qy, qz, yaw, yaw_rate_ff, dt, have_prev, rpr0, rpr1, rpr2,
                  rdf0, rdf1, rdf2, rdot_tau, k_rp, k_yaw, rate_max,
                  thrust_min, thrust_max, tilt_max, tm_max, tm_fac):
    """:func:`control_kernel` + limits + r-rate feed-forward + attitude layer + b_hat update.

    Returns (control tuple..., then 12 more): N_CONTROL_OUT+0..2 rate_sp FRD [rad/s],
    +3 thrust_norm, +4 attitude error [rad], +5 tilt of the sent r [rad], +6 b_hat after dt [N],
    +7..9 filtered r' [1/s], +10 thrust sent [N] (after limits), +11 saturation flags
    (1 = thrust limited, 2 = tilt limited, 3 = both), and the sent r replaces indices 1-3.
    """
    c = control_kernel(p0, p1, p2, v0, v1, v2, P0, P1, P2, V0, V1, V2,
                       rp0, rp1, rp2, rv0, rv1, rv2, ra0, ra1, ra2, rj0, rj1, rj2, rs0, rs1, rs2,
                       b_hat, M, m, d, grav, v_th, k_th, v_om, k_om, k_di, di_len, di_time,
                       k_b, b_max, eps, delta, n_exp)
    U = c[0]
    r0, r1, r2 = c[1], c[2], c[3]
    flags = 0.0
    if U < thrust_min:
        U = thrust_min
        flags = _SAT_THRUST_F
    elif U > thrust_max:
        U = thrust_max
        flags = _SAT_THRUST_F
    # tilt limit: rotate r toward vertical, keeping its horizontal heading
    h = math.sqrt(r0 * r0 + r1 * r1)
    tilt = math.atan2(h, r2)
    if tilt > tilt_max:
        sh = math.sin(tilt_max) / h
        r0, r1, r2 = r0 * sh, r1 * sh, math.cos(tilt_max)
        flags += _SAT_TILT_F
    # feed-forward rate of r: filtered backward difference
    if have_prev > 0.5 and dt > 0.0:
        a = dt / (rdot_tau + dt)
        rdf0 = rdf0 + a * ((r0 - rpr0) / dt - rdf0)
        rdf1 = rdf1 + a * ((r1 - rpr1) / dt - rdf1)
        rdf2 = rdf2 + a * ((r2 - rpr2) / dt - rdf2)
    else:
        rdf0, rdf1, rdf2 = 0.0, 0.0, 0.0
    att = attitude_kernel(U, r0, r1, r2, yaw, qw, qx, qy, qz, rdf0, rdf1, rdf2, yaw_rate_ff,
                          k_rp, k_yaw, rate_max, tm_max, tm_fac)
    # estimator: forward Euler of the projected rate, frozen under saturation (anti-windup)
    bh = b_hat
    if flags == 0.0:
        bh = b_hat + dt * c[14]
    lim = b_max + eps
    bh = min(lim, max(-lim, bh))
    return (c[0], r0, r1, r2) + c[4:] + (att[0], att[1], att[2], att[3], att[4], att[5], bh,
                                          rdf0, rdf1, rdf2, U, flags)


@register_jitable
def flight_addons_kernel(p0, p1, p2, v0, v1, v2, P0, P1, P2, V0, V1, V2,
                         rp0, rp1, rp2, rv0, rv1, rv2, ra0, ra1, ra2, rj0, rj1, rj2, rs0, rs1, rs2,
                         b_hat, M, m, d, grav, v_th, k_th, v_om, k_om, k_di, di_len, di_time,
                         k_b, b_max, eps, delta, n_exp,
                         qw, qx, qy, qz, yaw, yaw_rate_ff, dt, have_prev, rpr0, rpr1, rpr2,
                         rdf0, rdf1, rdf2, rdot_tau, k_rp, k_yaw, rate_max,
                         thrust_min, thrust_max, tilt_max, tm_max, tm_fac,
                         c_v, mk, pp0, pp1, pv0, pv1, pv2, integrate, k_i, i_max, fp0, fp1, fp2, k_l,
                         ref_share, c_vz):
    """The flight computer's slung-load command in one call, computed as it computed it one
    function after the other:

    * the load-drag compensation of the law's reference
      (:func:`app.core.flight_addons.drag_compensated_floats`, ``k_l`` = c_l / m [1/s], 0: none):
      the acceleration, jerk and snap arguments (``ra``, ``rj``, ``rs``) each plus ``k_l``
      times the derivative below it (``rv``, ``ra``, ``rj``);
    * the integral force F_I on the vehicle (:func:`app.core.flight_addons.force_integral_step`):
      with ``integrate``, ``F_I + dt F_I'`` with ``F_I' = -k_i e_xy`` (e the load error p - p*,
      ``pp`` = p* of the reference before the add-ons), each axis clamped to ``i_max``;
      unchanged for a non-finite error (``fp`` = F_I before this step);
    * :func:`flight_kernel` (controller.md Secs. 1-5 and 7: the law (18), the backstepping, the
      input map (8)-(9), the estimator, the limits and the attitude layer) on the reference the
      add-ons made (the ``r*`` arguments);
    * the anti-windup: F_I as before this step when the law's thrust or tilt was limited;
    * the drag feed-forward ``D = c_V ((1 - s) V + s p*') - M k p*'`` (``c_v`` = c_V, ``mk`` = M k,
      ``pv`` = p*' before the add-ons, V the taut-cable vehicle velocity of the arguments, s =
      ``ref_share``, :func:`app.core.flight_addons.drag_feedforward_floats`), its vertical
      component with ``c_vz`` [N s/m] in place of c_V (the vertical coefficient, learnt apart:
      :mod:`app.core.drag_estimator`; ``c_vz = c_v``: the one coefficient);
    * ``F = U_s r + D + F_I`` (U_s, r: the thrust and direction sent) and the attitude layer
      (:func:`app.core.attitude.attitude_kernel`) on ``(|F|, F/|F|)`` with the filtered r' and no
      yaw-rate feed-forward.

    Returns ``(flight tuple, add-on tuple)``: the flight tuple is :func:`flight_kernel`'s; the
    add-on tuple holds F (0-2) [N], D + F_I (3-5) [N], |F| (6) [N], 1.0 when F is finite
    with |F| > 0 (7; else 0.0 and the attitude entries are NaN), the attitude layer's rate_sp
    FRD (8-10) [rad/s], thrust_norm (11), attitude error (12) [rad], tilt (13) [rad], the F_I
    flown after this step (14-16) [N], 1.0 when that is a new value (17; 0.0: ``fp`` kept),
    and 1.0 when every entry of the flight tuple is finite (18).
    """
    if k_l != 0.0:
        ra0, ra1, ra2, rj0, rj1, rj2, rs0, rs1, rs2 = (ra0 + k_l * rv0, ra1 + k_l * rv1, ra2 + k_l * rv2,
                                                       rj0 + k_l * ra0, rj1 + k_l * ra1, rj2 + k_l * ra2,
                                                       rs0 + k_l * rj0, rs1 + k_l * rj1, rs2 + k_l * rj2)
    stepped = False
    i0, i1, i2 = fp0, fp1, fp2
    if integrate:
        e0, e1 = p0 - pp0, p1 - pp1
        if math.isfinite(e0) and math.isfinite(e1):
            # min(max(x, -lim), lim) as Python evaluates it
            x0, x1, x2 = fp0 - k_i * e0 * dt, fp1 - k_i * e1 * dt, fp2
            x0 = -i_max if -i_max > x0 else x0
            x1 = -i_max if -i_max > x1 else x1
            x2 = -i_max if -i_max > x2 else x2
            i0 = i_max if i_max < x0 else x0
            i1 = i_max if i_max < x1 else x1
            i2 = i_max if i_max < x2 else x2
            stepped = True
    o = flight_kernel(p0, p1, p2, v0, v1, v2, P0, P1, P2, V0, V1, V2,
                      rp0, rp1, rp2, rv0, rv1, rv2, ra0, ra1, ra2, rj0, rj1, rj2, rs0, rs1, rs2,
                      b_hat, M, m, d, grav, v_th, k_th, v_om, k_om, k_di, di_len, di_time,
                      k_b, b_max, eps, delta, n_exp,
                      qw, qx, qy, qz, yaw, yaw_rate_ff, dt, have_prev, rpr0, rpr1, rpr2,
                      rdf0, rdf1, rdf2, rdot_tau, k_rp, k_yaw, rate_max,
                      thrust_min, thrust_max, tilt_max, tm_max, tm_fac)
    finite = 1.0
    for x in o:
        if not math.isfinite(x):
            finite = 0.0
            break
    if o[_I_FLAGS] != 0.0:  # thrust or tilt limited: F_I as before this step
        i0, i1, i2 = fp0, fp1, fp2
        stepped = False
    s_ = ref_share
    d0 = c_v * ((1.0 - s_) * V0 + s_ * pv0) - mk * pv0
    d1 = c_v * ((1.0 - s_) * V1 + s_ * pv1) - mk * pv1
    d2 = c_vz * ((1.0 - s_) * V2 + s_ * pv2) - mk * pv2
    U_s, r0, r1, r2 = o[_I_THRUST_SENT], o[_I_R], o[_I_R + 1], o[_I_R + 2]
    f0, f1, f2 = (U_s * r0 + d0) + i0, (U_s * r1 + d1) + i1, (U_s * r2 + d2) + i2
    U = math.sqrt(f0 * f0 + f1 * f1 + f2 * f2)
    if U > 0.0 and math.isfinite(U):
        a = attitude_kernel(U, f0 / U, f1 / U, f2 / U, yaw, qw, qx, qy, qz, o[_I_RDOT], o[_I_RDOT + 1], o[_I_RDOT + 2], 0.0,
                            k_rp, k_yaw, rate_max, tm_max, tm_fac)
        ok = 1.0
    else:
        nan = math.nan
        a = (nan, nan, nan, nan, nan, nan)
        ok = 0.0
    return o, (f0, f1, f2, d0 + i0, d1 + i1, d2 + i2, U, ok, a[0], a[1], a[2], a[3], a[4], a[5],
               i0, i1, i2, 1.0 if stepped else 0.0, finite)


_JIT_CACHE: dict[str, Callable[..., Any]] = {}


def get_kernel(name: str, jit: bool = True):
    """The kernel ``name`` ('control', 'flight' or 'flight_addons'), JIT-compiled (cached on
    disk) or pure Python."""
    # register_jitable's stubs give a bare `function`
    py = cast("Callable[..., Any]", {"control": control_kernel, "flight": flight_kernel,
                                     "flight_addons": flight_addons_kernel}[name])
    if not jit:
        return py
    k = _JIT_CACHE.get(name)
    if k is None:
        import numba

        k = numba.njit(cache=True, error_model="numpy")(py)
        _JIT_CACHE[name] = k
    return k


class ControlOutput:
    """Result of one control step (world frame z up, SI). Built from the kernel tuple; the
    arrays are made only when read. Fields: ``thrust_n`` (U = |U_x| - b_hat [N]),
    ``thrust_dir_world`` (r), ``ux_n`` (U_x [N]), ``ux_norm_n``, ``tension_input`` (T [m/s^2];
    physical tension = m T), ``tau`` [rad/s^2], ``lyapunov_v``, ``lyapunov_w``,
    ``b_hat_dot_n_s``, ``phi_dv`` (Phi^T dV/dx), transformed state ``e_m``, ``v_e_m_s``, ``n``,
    ``w_rad_s``, and ``nd``, ``xi``, ``e_w``, ``w_d``, ``cable_length_m`` (|P - p|), ``td_norm``,
    ``v_xi``, ``n_dot_ux_n``."""

    __slots__ = ("raw",)

    def __init__(self, raw: tuple):
        self.raw = raw

    def _v(self, i: int) -> np.ndarray:
        r = self.raw
        return np.array((r[i], r[i + 1], r[i + 2]))

    thrust_n = property(lambda s: s.raw[CtlOut.THRUST_N])
    thrust_dir_world = property(lambda s: s._v(CtlOut.R))
    ux_n = property(lambda s: s._v(CtlOut.UX_N))
    ux_norm_n = property(lambda s: s.raw[CtlOut.UX_NORM_N])
    tension_input = property(lambda s: s.raw[CtlOut.TENSION_INPUT])
    tau = property(lambda s: s._v(CtlOut.TAU))
    lyapunov_v = property(lambda s: s.raw[CtlOut.LYAPUNOV_V])
    lyapunov_w = property(lambda s: s.raw[CtlOut.LYAPUNOV_W])
    b_hat_dot_n_s = property(lambda s: s.raw[CtlOut.B_HAT_DOT_N_S])
    phi_dv = property(lambda s: s.raw[CtlOut.PHI_DV])
    e_m = property(lambda s: s._v(CtlOut.E_M))
    v_e_m_s = property(lambda s: s._v(CtlOut.V_E_M_S))
    n = property(lambda s: s._v(CtlOut.N))
    w_rad_s = property(lambda s: s._v(CtlOut.W_RAD_S))
    nd = property(lambda s: s._v(CtlOut.ND))
    xi = property(lambda s: s.raw[CtlOut.XI])
    e_w = property(lambda s: s._v(CtlOut.E_W))
    cable_length_m = property(lambda s: s.raw[CtlOut.CABLE_LENGTH_M])
    td_norm = property(lambda s: s.raw[CtlOut.TD_NORM])
    w_d = property(lambda s: s._v(CtlOut.W_D))
    v_xi = property(lambda s: s.raw[CtlOut.V_XI])
    n_dot_ux_n = property(lambda s: s.raw[CtlOut.N_DOT_UX_N])
    # short aliases of the transformed state
    e = e_m
    v_e = v_e_m_s
    w = w_rad_s

    def __repr__(self) -> str:
        return (f"ControlOutput(thrust_n={self.thrust_n:.4f}, r={self.thrust_dir_world.round(4).tolist()}, "
                f"T={self.tension_input:.4f}, V={self.lyapunov_v:.4g}, W={self.lyapunov_w:.4g})")


def _diagnose(raw: tuple, d: float, inputs: tuple = ()) -> str | None:
    """Reason the law is undefined at this output, or None when every output is finite."""
    # a sum of finite values is finite unless it overflows (then the element-wise check decides)
    if math.isfinite(sum(raw)) or all_finite(raw):
        return None
    bad_in = [i for i, x in enumerate(inputs) if not math.isfinite(x)]
    if bad_in:
        names = {int(g): g.name.lower() for g in (*CtlIn, *FltIn)}
        where = [f"{i} ({names[max(k for k in names if k <= i)]})" for i in bad_in[:6]]
        return f"non-finite input at flat indices {', '.join(where)}"
    L, td, uxn = raw[CtlOut.CABLE_LENGTH_M], raw[CtlOut.TD_NORM], raw[CtlOut.UX_NORM_N]
    if not (math.isfinite(L) and L > 1e-6 * d):
        return f"cable vector P - p is degenerate (|P - p| = {L!r} m)"
    if not (math.isfinite(td) and td > 0.0):
        return f"|Td| = {td!r}: the desired cable direction is undefined"
    if not (math.isfinite(uxn) and uxn > 0.0):
        return f"|U_x| = {uxn!r} N: the thrust direction r is undefined"
    bad = [i for i, x in enumerate(raw) if not math.isfinite(x)]
    return f"non-finite control outputs at indices {bad[:6]} (non-finite state or reference?)"


def ref_floats(ref: RefSample) -> tuple:
    """The 15 reference floats of the kernels (and of :meth:`SlungLoadController.step_floats`):
    position [m], velocity [m/s], acceleration [m/s^2], jerk [m/s^3], snap [m/s^4], world z up."""
    if type(ref) is RefSample:
        return ref.floats()
    f = floats3
    return (*f(ref.pos_m), *f(ref.vel_m_s), *f(ref.acc_m_s2), *f(ref.jerk_m_s3), *f(ref.snap_m_s4))


def _law_consts(s: SystemParams, g: BacksteppingGains, e: EstimatorParams) -> tuple:
    """The model, gain and estimator arguments of :func:`control_kernel`, in its order."""
    return (s.vehicle_mass_kg, s.load_mass_kg, s.cable_length_m, s.gravity_m_s2,
            g.v_th, g.k_th, g.v_om, g.k_om, g.k_di, g.di_length_m, g.di_time_s,
            e.k_b, e.b_max_n, e.eps_n, e.delta, int(e.n))


def _state_floats(*vecs) -> tuple:
    out: list[float] = []
    for v in vecs:
        out.extend(floats3(v))
    return tuple(out)


def pack_control_args(load_pos_m, load_vel_m_s, vehicle_pos_m, vehicle_vel_m_s, ref: RefSample, b_hat_n: float,
                      law_consts: tuple) -> tuple:
    """The :data:`N_CONTROL_IN` arguments of :func:`control_kernel` (layout :class:`CtlIn`)."""
    return (*_state_floats(load_pos_m, load_vel_m_s, vehicle_pos_m, vehicle_vel_m_s), *ref_floats(ref),
            float(b_hat_n), *law_consts)


def pack_flight_args(control_args: tuple, q_world_flu, yaw_sp_rad: float, yaw_rate_ff_rad_s: float, dt_s: float,
                     have_prev: float, r_prev: tuple, rdot_prev: tuple, limit_consts: tuple) -> tuple:
    """The :data:`N_FLIGHT_IN` arguments of :func:`flight_kernel` (layout :class:`CtlIn` then
    :class:`FltIn`): the control arguments, the attitude, and the r-rate filter's memory."""
    q = q_world_flu
    return (*control_args, float(q[0]), float(q[1]), float(q[2]), float(q[3]), float(yaw_sp_rad),
            float(yaw_rate_ff_rad_s), dt_s, have_prev, *r_prev, *rdot_prev, *limit_consts)


class SlungLoadController:
    """Pure control step (the paper's Secs. IV-VI): no state, no clock.

    ``step(load_pos_m, load_vel_m_s, vehicle_pos_m, vehicle_vel_m_s, ref, b_hat_n)`` with
    world-frame (z up) positions [m] and velocities [m/s], ``ref`` a
    :class:`app.core.reference.RefSample` and the current estimate ``b_hat_n`` [N] returns a
    :class:`ControlOutput`; raises :class:`ControllerFault` where the law is undefined.
    """

    def __init__(self, system: SystemParams = SystemParams(), gains: BacksteppingGains = BacksteppingGains(),
                 estimator_params: EstimatorParams = EstimatorParams(), *, jit: bool = True):
        self.system = system
        self.gains = gains
        self.estimator_params = estimator_params
        self._kernel = get_kernel("control", jit)
        self._consts = _law_consts(system, gains, estimator_params)

    def step_floats(self, state12: tuple, ref15: tuple, b_hat_n: float) -> tuple:
        """Kernel call on flat floats (for integrators): returns the raw N_CONTROL_OUT-tuple
        (see :func:`control_kernel`), unchecked."""
        return self._kernel(*state12, *ref15, b_hat_n, *self._consts)

    def step(self, load_pos_m, load_vel_m_s, vehicle_pos_m, vehicle_vel_m_s, ref: RefSample,
             b_hat_n: float = 0.0) -> ControlOutput:
        args = pack_control_args(load_pos_m, load_vel_m_s, vehicle_pos_m, vehicle_vel_m_s, ref, b_hat_n,
                                 self._consts)
        try:
            raw = self._kernel(*args)
        except ZeroDivisionError as exc:  # pure-Python path; the JIT path yields inf/nan instead
            raise ControllerFault(f"control law undefined: division by zero ({exc})",
                                  reason=FaultReason.DIVISION_BY_ZERO) from None
        why = _diagnose(raw, self.system.cable_length_m, args)
        if why is not None:
            raise ControllerFault(f"control law undefined: {why}", reason=FaultReason.NOT_FINITE)
        return ControlOutput(raw)


@dataclass(frozen=True, init=False)
class FlightOutput:
    """One flight control step: setpoints for PX4 and what produced them.

    rate_sp_frd_rad_s: body-rate setpoint, body FRD [rad/s] (send as-is to offboard, in deg/s);
    thrust_norm: normalized collective thrust in [0, 1]; thrust_sent_n: thrust [N] after limits;
    thrust_dir_sent_world: r after the tilt limit; thrust_limited / tilt_limited: saturation
    flags (b_hat frozen while either is set); b_hat_n: estimate after this step [N];
    attitude_error_rad, tilt_rad: diagnostics; control: the law's :class:`ControlOutput`
    (its thrust_dir_world is the sent r)."""

    rate_sp_frd_rad_s: np.ndarray
    thrust_norm: float
    thrust_sent_n: float
    thrust_dir_sent_world: np.ndarray
    thrust_limited: bool
    tilt_limited: bool
    b_hat_n: float
    attitude_error_rad: float
    tilt_rad: float
    control: ControlOutput = field(repr=False)

    def __init__(self, rate_sp_frd_rad_s, thrust_norm, thrust_sent_n, thrust_dir_sent_world, thrust_limited,
                 tilt_limited, b_hat_n, attitude_error_rad, tilt_rad, control):
        # the frozen dataclass's generated __init__ sets each field through object.__setattr__,
        # several times slower; one is made every control step
        d = self.__dict__
        d["rate_sp_frd_rad_s"], d["thrust_norm"], d["thrust_sent_n"] = rate_sp_frd_rad_s, thrust_norm, thrust_sent_n
        d["thrust_dir_sent_world"], d["thrust_limited"], d["tilt_limited"] = (thrust_dir_sent_world, thrust_limited,
                                                                              tilt_limited)
        d["b_hat_n"], d["attitude_error_rad"], d["tilt_rad"], d["control"] = b_hat_n, attitude_error_rad, tilt_rad, control

    @staticmethod
    def _of_raw(raw: tuple, b_hat_n: float) -> FlightOutput:
        """The output of :func:`flight_kernel`'s tuple ``raw``: the same fields, its two arrays
        (``rate_sp_frd_rad_s``, ``thrust_dir_sent_world``) made when first read."""
        o = object.__new__(FlightOutput)
        d = o.__dict__
        flags = int(raw[_I_FLAGS])
        d["thrust_norm"], d["thrust_sent_n"] = raw[_I_THRUST_NORM], raw[_I_THRUST_SENT]
        d["thrust_limited"], d["tilt_limited"], d["b_hat_n"] = (flags & _SAT_THRUST) != 0, (flags & _SAT_TILT) != 0, b_hat_n
        d["attitude_error_rad"], d["tilt_rad"], d["control"] = raw[_I_ATTITUDE_ERROR], raw[_I_TILT], ControlOutput(raw)
        return o

    def __getattr__(self, name: str):
        # only called for a field not in __dict__: the arrays of an output made by _of_raw
        i = _FLIGHT_OUTPUT_VECTORS.get(name)
        c = self.__dict__.get("control") if i is not None else None
        if i is None or c is None:
            raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")
        a = self.__dict__[name] = np.array(c.raw[i:i + 3])
        return a


#: the array fields of :class:`FlightOutput` and where each starts in :func:`flight_kernel`'s tuple
_FLIGHT_OUTPUT_VECTORS = {"rate_sp_frd_rad_s": _I_RATE_SP, "thrust_dir_sent_world": _I_R}


class FlightController:
    """Stateful controller for flight: holds b_hat and the r-rate filter between steps.

    ``step(dt_s, load_pos_m, load_vel_m_s, vehicle_pos_m, vehicle_vel_m_s, q_world_flu, ref,
    yaw_sp_rad, yaw_rate_ff_rad_s=0.0) -> FlightOutput``. ``dt_s`` [s] is the time since the
    previous step (integrates b_hat and differentiates r); q_world_flu is the vehicle attitude
    (w, x, y, z) body FLU -> world; yaw_sp_rad is the ENU yaw setpoint. :meth:`reset` clears the
    r-rate history (call it on entering the taut-cable phase); b_hat is kept unless given.
    """

    def __init__(self, system: SystemParams = SystemParams(), gains: BacksteppingGains = BacksteppingGains(),
                 estimator_params: EstimatorParams = EstimatorParams(),
                 limits: VehicleLimits = VehicleLimits(), thrust_model: ThrustModelParams = ThrustModelParams(),
                 attitude_gains: AttitudeGains = AttitudeGains(), *, b_hat0_n: float = 0.0, jit: bool = True):
        self.system, self.gains, self.estimator_params = system, gains, estimator_params
        self.limits, self.thrust_model, self.attitude_gains = limits, thrust_model, attitude_gains
        self._kernel = get_kernel("flight", jit)
        self._addons_kernel = get_kernel("flight_addons", jit)
        self._consts1 = _law_consts(system, gains, estimator_params)
        a, lim, tm = attitude_gains, limits, thrust_model
        self._consts2 = (a.rdot_filter_tau_s, a.k_roll_pitch_1_s, a.k_yaw_1_s, lim.rate_max_rad_s,
                         lim.thrust_min_n, lim.thrust_max_n, lim.tilt_max_rad, tm.thrust_max_n, tm.curve_factor)
        self.b_hat_n = float(b_hat0_n)
        self.reset()

    @property
    def thrust_dir_rate_world_1_s(self) -> np.ndarray:
        """Filtered rate of the sent thrust direction r [1/s, world frame z up] after the last
        :meth:`step` (the attitude layer's feed-forward); zeros after :meth:`reset`. A copy."""
        return np.array(self._rdot, dtype=float)

    def set_thrust_model(self, thrust_model: ThrustModelParams) -> None:
        """Fly another thrust model from the next step on (the state is kept): the force-to-
        thrust map of the attitude layer (:mod:`app.core.thrust_tracking`)."""
        tm = self.thrust_model = thrust_model
        self._consts2 = self._consts2[:7] + (tm.thrust_max_n, tm.curve_factor)

    def reset(self, b_hat_n: float | None = None) -> None:
        """Forget the previous r (feed-forward restarts at zero); optionally set b_hat [N]."""
        self._have_prev = 0.0
        self._r_prev = (0.0, 0.0, 1.0)
        self._rdot = (0.0, 0.0, 0.0)
        if b_hat_n is not None:
            self.b_hat_n = float(b_hat_n)

    def step(self, dt_s: float, load_pos_m, load_vel_m_s, vehicle_pos_m, vehicle_vel_m_s, q_world_flu,
             ref: RefSample, yaw_sp_rad: float, yaw_rate_ff_rad_s: float = 0.0) -> FlightOutput:
        return self.step_floats(dt_s, _state_floats(load_pos_m, load_vel_m_s, vehicle_pos_m, vehicle_vel_m_s),
                                ref_floats(ref), q_world_flu, yaw_sp_rad, yaw_rate_ff_rad_s)

    def step_floats(self, dt_s: float, state12: tuple, ref15: tuple, q_world_flu, yaw_sp_rad: float,
                    yaw_rate_ff_rad_s: float = 0.0) -> FlightOutput:
        """:meth:`step` with the state (p, v, P, V) and the reference (:func:`ref_floats`) as
        flat Python floats (the flight computer's per-tick form)."""
        args = self._flight_args(dt_s, state12, ref15, q_world_flu, yaw_sp_rad, yaw_rate_ff_rad_s)
        try:
            raw = self._kernel(*args)
        except ZeroDivisionError as exc:
            raise ControllerFault(f"control law undefined: division by zero ({exc})",
                                  reason=FaultReason.DIVISION_BY_ZERO) from None
        return self._advance(raw, args)

    def step_floats_addons(self, dt_s: float, state12: tuple, ref15: tuple, q_world_flu, yaw_sp_rad: float,
                           drag_vehicle_n_s_m: float, vehicle_mass_times_k_1_s: float, ref_pos_vel: tuple,
                           integrate: bool, k_integral_n_m_s: float, integral_max_n: float,
                           force_integral_n: tuple, load_drag_k_1_s: float = 0.0,
                           drag_ref_share: float = 0.0,
                           drag_vertical_n_s_m: float | None = None) -> tuple[FlightOutput, tuple]:
        """:meth:`step_floats` (no yaw-rate feed-forward) with, in the same kernel call, the
        flight computer's add-ons and their attitude layer (:func:`flight_addons_kernel`):
        ``(FlightOutput, add-on tuple)``. ``ref15``: the law's reference before the load-drag
        compensation with ``load_drag_k_1_s`` [1/s] (0: none, ``ref15`` as it is);
        ``ref_pos_vel``: p* and p*' of the reference before the add-ons (6 floats); the integral force F_I (``force_integral_n``, 3 floats, before
        this step) is stepped when ``integrate``, with gain ``k_integral_n_m_s`` [N/(m s)] and
        the clamp ``integral_max_n`` [N]; ``drag_ref_share``: the reference velocity's share in the
        drag feed-forward (:func:`app.core.flight_addons.drag_reference_share`);
        ``drag_vertical_n_s_m``: the coefficient of its vertical component (None: the same
        ``drag_vehicle_n_s_m``)."""
        args = self._flight_args(dt_s, state12, ref15, q_world_flu, yaw_sp_rad, 0.0)
        try:
            raw, addons = self._addons_kernel(*args, drag_vehicle_n_s_m, vehicle_mass_times_k_1_s, ref_pos_vel[0],
                                              ref_pos_vel[1], ref_pos_vel[3], ref_pos_vel[4], ref_pos_vel[5],
                                              bool(integrate), k_integral_n_m_s, integral_max_n, *force_integral_n,
                                              float(load_drag_k_1_s), float(drag_ref_share),
                                              float(drag_vehicle_n_s_m if drag_vertical_n_s_m is None
                                                    else drag_vertical_n_s_m))
        except ZeroDivisionError as exc:
            raise ControllerFault(f"control law undefined: division by zero ({exc})",
                                  reason=FaultReason.DIVISION_BY_ZERO) from None
        return self._advance(raw, args, addons[_A_FINITE] == 1.0), addons

    def _flight_args(self, dt_s, state12, ref15, q_world_flu, yaw_sp_rad, yaw_rate_ff_rad_s) -> tuple:
        dt = float(dt_s)
        if not (dt >= 0.0 and math.isfinite(dt)):
            raise ControllerFault(f"dt_s must be finite and >= 0, got {dt_s!r}", reason=FaultReason.BAD_INPUT)
        return pack_flight_args((*state12, *ref15, float(self.b_hat_n), *self._consts1),
                                q_world_flu, yaw_sp_rad, yaw_rate_ff_rad_s, dt, self._have_prev, self._r_prev,
                                self._rdot, self._consts2)

    def _advance(self, raw: tuple, args: tuple, finite: bool = False) -> FlightOutput:
        """Check the flight kernel's tuple (``finite``: the kernel found every entry finite),
        keep its state (b_hat, r and its rate), and name it."""
        why = None if finite else _diagnose(raw, self.system.cable_length_m, args)
        if why is not None:
            # state is left untouched: the previous b_hat and r history stay valid
            raise ControllerFault(f"control law undefined: {why}", reason=FaultReason.NOT_FINITE)
        self.b_hat_n = raw[_I_B_HAT]
        self._r_prev = raw[_I_R:_I_R + 3]
        self._rdot = raw[_I_RDOT:_I_RDOT + 3]
        self._have_prev = 1.0
        return FlightOutput._of_raw(raw, self.b_hat_n)
