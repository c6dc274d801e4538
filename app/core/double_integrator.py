"""Bounded double-integrator law, seed eq. (18), with its analytic partials, V and W.

the paper's eq. (18). Per axis, with (p, v) = (e_i, v_e_i):

    sigma(s) = 0.25 s / sqrt(1+s^2),   rho(s) = 0.70 s / sqrt(1+s^2)
    D = Omega(v) + sigma(p),   Psi = (v + sigma(p)) / D   (Psi = 1 where |v| <= 1)
    u = -rho(D) - k Psi sigma(p) / Omega'(v) - sigma'(p) v / Omega'(v)
    V = 0.25 k (sqrt(1+p^2) - 1) + D^2/2,   W = k sigma^2 + Omega'(v) D rho(D)

so that dV/dt = V_p v + V_v u = -W along p' = v, v' = u.

Time/length scaling (beyond the paper; exact). At the paper's unit scales the law is soft
(small errors: u ~ -0.95 v - 0.425 p, natural frequency 0.65 rad/s, |u| <= 1.380 m/s^2).
For a length scale L [m] and a time scale tau [s], with ubar, Vbar, Wbar the law above,

    u(p, v) = (L/tau^2) ubar(p/L, v tau/L)
    V(p, v) = c Vbar(p/L, v tau/L),   W(p, v) = (c/tau) Wbar(p/L, v tau/L),   c = (L/tau)^2

is again a bounded, globally stabilizing law of p'' = u: in the scaled time s = t/tau the
scaled state (pb, vb) = (p/L, v tau/L) obeys pb' = vb, vb' = ubar, so dVbar/ds = -Wbar, i.e.
dV/dt = (c/tau) dVbar/ds = -W exactly. Small errors: u ~ -(0.95/tau) v - (0.425/tau^2) p
(natural frequency 0.65/tau rad/s, same damping 0.73); the linear region is |p| < ~L,
|v| < L/tau; the bound is |u| <= 1.380 L/tau^2 per axis (:func:`u_bound_m_s2`).
c = (L/tau)^2 keeps V in (m/s)^2 and keeps V_v = D Omega'(.) L/tau ~ v for small errors, as
in the paper: the backstepping's cross term (|Td|/v_th) n x grad_v V_xi and the weight v_th
of the cable-direction term xi in V keep the balance they have at L = tau = 1 whatever the
scaling (c = 1 would shrink grad_v V_xi by tau/L and change that balance and the estimator's
gain with every retuning). L = tau = 1 gives the paper's law bit for bit.

The functions below are scalar, plain-float Python (``math`` only). They are registered with
numba's ``register_jitable`` so that the same source is compiled inline into the controller's
JIT kernel (:mod:`app.core.controller`); called from Python they run as ordinary Python. The
vector helper :func:`di_law` is a convenience for tests and plots, not for the hot path.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba.extending import register_jitable

SIGMA_GAIN = 0.25
RHO_GAIN = 0.70
#: Bound on |u| per axis of the unit-scale law (18) at k = 1 [m/s^2] (the paper's eq. (18)):
#: |rho| < 0.70, |Psi sigma/Omega'| <= 0.25 (|Psi| <= 1, Omega' >= 1), |sigma' v/Omega'| <= 0.25 * 1.7192.
U_BOUND_UNIT = 1.380


def u_bound_m_s2(length_m: float = 1.0, time_s: float = 1.0, k: float = 1.0) -> float:
    """Bound on |u| per axis of the scaled law [m/s^2]: 1.380 L/tau^2 at k = 1, and
    (0.70 + 0.25 k + 0.25 * 1.7192) L/tau^2 for another gain k (the three terms of u bounded
    one by one, as for 1.380)."""
    unit = U_BOUND_UNIT if k == 1.0 else 0.70 + 0.25 * k + 0.25 * 1.7192
    return unit * length_m / (time_s * time_s)


@register_jitable
def omega(s):
    """Omega(s) of Sec. VII and its 1st-3rd derivatives: (O, O', O'', O''').

    Odd, C^3, Omega''' = 0 on [0,1), s-1 on [1,2], 1 beyond, Omega(0)=0, Omega'(0)=1,
    Omega''(0)=0 (closed form: the paper's Sec. VII). O and O'' are odd, O', O''' even.
    """
    a = abs(s)
    if a <= 1.0:
        o, o1, o2, o3 = a, 1.0, 0.0, 0.0
    elif a <= 2.0:
        t = a - 1.0
        o = a + t * t * t * t / 24.0
        o1 = 1.0 + t * t * t / 6.0
        o2 = 0.5 * t * t
        o3 = t
    else:
        o = (4.0 * a * a * a - 18.0 * a * a + 52.0 * a - 15.0) / 24.0
        o1 = (3.0 * a * a - 9.0 * a + 13.0) / 6.0
        o2 = a - 1.5
        o3 = 1.0
    if s < 0.0:
        return -o, o1, -o2, o3
    return o, o1, o2, o3


@register_jitable
def sat_jet(c, s):
    """f(s) = c s / sqrt(1+s^2) and its 1st-3rd derivatives (sigma: c=0.25, rho: c=0.70)."""
    q = 1.0 + s * s
    r = 1.0 / math.sqrt(q)          # (1+s^2)^(-1/2)
    r3 = r / q                      # (1+s^2)^(-3/2)
    r5 = r3 / q
    r7 = r5 / q
    return c * s * r, c * r3, -3.0 * c * s * r5, 3.0 * c * (4.0 * s * s - 1.0) * r7


@register_jitable
def di_axis_unit(p, v, k):
    """Law (18) on one axis at unit scales (L = 1 m, tau = 1 s), with its partials and
    Lyapunov terms: the paper's law exactly (the paper's eq. (18)).

    Returns (u, u_p, u_v, u_pp, u_pv, u_vv, V, W, V_p, V_v, V_pv, V_vv) for position error
    p [m] and velocity error v [m/s] of that axis.
    """
    o, o1, o2, o3 = omega(v)
    s, s1, s2, s3 = sat_jet(SIGMA_GAIN, p)
    D = o + s
    rh, rh1, rh2, _ = sat_jet(RHO_GAIN, D)
    # D's partials: D_p = s1, D_v = o1, D_pp = s2, D_pv = 0, D_vv = o2.
    # A = -rho(D)
    A = -rh
    A_p = -rh1 * s1
    A_v = -rh1 * o1
    A_pp = -rh2 * s1 * s1 - rh1 * s2
    A_pv = -rh2 * s1 * o1
    A_vv = -rh2 * o1 * o1 - rh1 * o2
    # Q = sigma(p) / Omega'(v)
    i1 = 1.0 / o1
    Q = s * i1
    Q_p = s1 * i1
    Q_v = -s * o2 * i1 * i1
    Q_pp = s2 * i1
    Q_pv = -s1 * o2 * i1 * i1
    Q_vv = -s * (o3 * o1 - 2.0 * o2 * o2) * i1 * i1 * i1
    # Psi = (v + sigma)/D; identically 1 for |v| <= 1 (there Omega(v) = v), smooth across |v| = 1.
    if abs(v) <= 1.0:
        Ps, Ps_p, Ps_v, Ps_pp, Ps_pv, Ps_vv = 1.0, 0.0, 0.0, 0.0, 0.0, 0.0
    else:
        # quotient h = N/D: h_x = (N_x - h D_x)/D, h_xy = (N_xy - h_x D_y - h_y D_x - h D_xy)/D
        N = v + s
        iD = 1.0 / D
        Ps = N * iD
        Ps_p = (s1 - Ps * s1) * iD
        Ps_v = (1.0 - Ps * o1) * iD
        Ps_pp = (s2 - 2.0 * Ps_p * s1 - Ps * s2) * iD
        Ps_pv = (0.0 - Ps_p * o1 - Ps_v * s1) * iD
        Ps_vv = (0.0 - 2.0 * Ps_v * o1 - Ps * o2) * iD
    # B = -k Psi Q
    B = -k * Ps * Q
    B_p = -k * (Ps_p * Q + Ps * Q_p)
    B_v = -k * (Ps_v * Q + Ps * Q_v)
    B_pp = -k * (Ps_pp * Q + 2.0 * Ps_p * Q_p + Ps * Q_pp)
    B_pv = -k * (Ps_pv * Q + Ps_p * Q_v + Ps_v * Q_p + Ps * Q_pv)
    B_vv = -k * (Ps_vv * Q + 2.0 * Ps_v * Q_v + Ps * Q_vv)
    # C = -sigma'(p) R, R = v / Omega'(v)
    R = v * i1
    R_v = (1.0 - R * o2) * i1
    R_vv = (-2.0 * R_v * o2 - R * o3) * i1
    C = -s1 * R
    C_p = -s2 * R
    C_v = -s1 * R_v
    C_pp = -s3 * R
    C_pv = -s2 * R_v
    C_vv = -s1 * R_vv
    u = A + B + C
    u_p = A_p + B_p + C_p
    u_v = A_v + B_v + C_v
    u_pp = A_pp + B_pp + C_pp
    u_pv = A_pv + B_pv + C_pv
    u_vv = A_vv + B_vv + C_vv
    Vl = SIGMA_GAIN * k * (math.sqrt(1.0 + p * p) - 1.0) + 0.5 * D * D
    Wl = k * s * s + o1 * D * rh
    V_p = k * s + D * s1
    V_v = D * o1
    V_pv = s1 * o1
    V_vv = o1 * o1 + D * o2
    return u, u_p, u_v, u_pp, u_pv, u_vv, Vl, Wl, V_p, V_v, V_pv, V_vv


@register_jitable
def di_axis(p, v, k, length_m=1.0, time_s=1.0):
    """Time/length-scaled law (18) on one axis: the scaled law of the module docstring.

    With L = ``length_m`` [m], tau = ``time_s`` [s], pb = p/L, vb = v tau/L and ubar, Vbar,
    Wbar the unit-scale law (:func:`di_axis_unit` at (pb, vb)):

        u = (L/tau^2) ubar,   V = (L/tau)^2 Vbar,   W = (L^2/tau^3) Wbar
        u_p = ubar_p/tau^2,  u_v = ubar_v/tau,  u_pp = ubar_pp/(L tau^2),
        u_pv = ubar_pv/(L tau),  u_vv = ubar_vv/L,
        V_p = (L/tau^2) Vbar_p,  V_v = (L/tau) Vbar_v,  V_pv = Vbar_pv/tau,  V_vv = Vbar_vv

    Returns (u, u_p, u_v, u_pp, u_pv, u_vv, V, W, V_p, V_v, V_pv, V_vv) for position error
    p [m] and velocity error v [m/s]. At L = tau = 1 every factor is exactly 1.0, so the result
    is bit-identical to :func:`di_axis_unit` (the paper's law).
    """
    iL = 1.0 / length_m
    o = di_axis_unit(p * iL, v * time_s * iL, k)
    it = 1.0 / time_s
    us = length_m * it * it           # L/tau^2 [m/s^2]
    c = (length_m * it) * (length_m * it)   # (L/tau)^2 [m^2/s^2]
    return (us * o[0], it * it * o[1], it * o[2], iL * it * it * o[3], iL * it * o[4], iL * o[5],
            c * o[6], c * it * o[7], us * o[8], length_m * it * o[9], it * o[10], o[11])


class DIResult(NamedTuple):
    """Vector form of law (18): each field is a (3,) array over world axes x, y, z, except
    ``V`` and ``W`` (sums over the axes)."""

    u: np.ndarray
    u_p: np.ndarray
    u_v: np.ndarray
    u_pp: np.ndarray
    u_pv: np.ndarray
    u_vv: np.ndarray
    V: float
    W: float
    V_p: np.ndarray
    V_v: np.ndarray
    V_pv: np.ndarray
    V_vv: np.ndarray


def di_law(e_m, v_e_m_s, k: float = 1.0, length_m: float = 1.0, time_s: float = 1.0) -> DIResult:
    """Law (18), scaled by ``length_m`` L [m] and ``time_s`` tau [s], applied per axis to
    position error ``e_m`` [m] and velocity error ``v_e_m_s`` [m/s] (world frame); V and W
    summed over the axes (the paper's eq. (18), vector form)."""
    e = np.asarray(e_m, dtype=float).reshape(3)
    ve = np.asarray(v_e_m_s, dtype=float).reshape(3)
    rows = np.array([di_axis(float(e[i]), float(ve[i]), float(k), float(length_m), float(time_s)) for i in range(3)])
    return DIResult(rows[:, 0], rows[:, 1], rows[:, 2], rows[:, 3], rows[:, 4], rows[:, 5],
                    float(rows[:, 6].sum()), float(rows[:, 7].sum()),
                    rows[:, 8], rows[:, 9], rows[:, 10], rows[:, 11])
