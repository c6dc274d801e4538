"""Cable-direction backstepping (the ECC 2016 law), V_x, W_x and dV/dv_e (for the paper's Sec. VI estimator).

Transformed state (the paper's Sec. IV), all world frame z up:
    e = p - p* [m], v_e = v - p*' [m/s], n = (P - p)/d (unit), w = n x (V - v)/d [rad/s].
Reference terms: g(t) = g e3 + p*'' [m/s^2], g' = p*''' [m/s^3], g'' = p*'''' [m/s^4].

:func:`backstepping_kernel` computes, in plain floats,

    T   = n . Td,  Td = g + u(e, v_e)                                  (the tension input, m/s^2)
          (u: law (18) scaled by L = gains.di_length_m, tau = gains.di_time_s; every partial of
          u and V_xi below is the scaled one, so dV/dt = -W holds at any scaling)
    tau = n x ( -w_d' - (v_th/v_om)(n x nd) - (n . w_d)(n x w_d) ) + k_om e_w   [rad/s^2]
    V   = V_xi + v_th xi + (v_om/2)|e_w|^2
    W   = W_xi + v_th k_th |n x nd|^2 + v_om k_om |e_w|^2      (dV/dt = -W when b = 0)
    dV/dv_e = G - v_th (dnd/dv)^T n + v_om (dw_d/dv)^T (n x e_w)   (the paper's Sec. VI)

with every intermediate of section 3. It is numba-``register_jitable``: the controller's JIT
kernel inlines this very source; from Python it runs as plain Python (the reference path used
by the tests). :func:`backstepping` is the named, numpy-facing form.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba.extending import register_jitable

from app.core.double_integrator import di_axis


@register_jitable
def _cross(a0, a1, a2, b0, b1, b2):
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@register_jitable
def backstepping_kernel(e0, e1, e2, v0, v1, v2, n0, n1, n2, w0, w1, w2,
                        a0, a1, a2, j0, j1, j2, s0, s1, s2,
                        grav, v_th, k_th, v_om, k_om, k_di, di_len, di_time):
    """The ECC 2016 law in scalars.

    Inputs: e [m], v_e [m/s], n (unit), w [rad/s], reference acceleration a = p*'' [m/s^2],
    jerk j = p*''' [m/s^3], snap s = p*'''' [m/s^4], gravity [m/s^2] and the gains; di_len [m]
    and di_time [s] are the length and time scales L, tau of law (18)
    (:func:`app.core.double_integrator.di_axis`; 1, 1 = the paper's law).
    Returns the 27-tuple
    (T, tau0, tau1, tau2, V, W, nd0, nd1, nd2, xi, ew0, ew1, ew2, dV0, dV1, dV2,
     Td_norm, wd0, wd1, wd2, G0, G1, G2, u0, u1, u2, V_xi)
    where dV = dV/dv_e, G = grad_v V_xi, u = law (18) output.
    """
    # --- law (18) per axis
    ux, upx, uvx, uppx, upvx, uvvx, Vx, Wx, Vpx, Vvx, Vpvx, Vvvx = di_axis(e0, v0, k_di, di_len, di_time)
    uy, upy, uvy, uppy, upvy, uvvy, Vy, Wy, Vpy, Vvy, Vpvy, Vvvy = di_axis(e1, v1, k_di, di_len, di_time)
    uz, upz, uvz, uppz, upvz, uvvz, Vz, Wz, Vpz, Vvz, Vpvz, Vvvz = di_axis(e2, v2, k_di, di_len, di_time)
    V_xi = Vx + Vy + Vz
    W_xi = Wx + Wy + Wz
    # --- g(t), Td, T, nd, xi
    g0, g1, g2 = a0, a1, a2 + grav
    Td0, Td1, Td2 = g0 + ux, g1 + uy, g2 + uz
    T = n0 * Td0 + n1 * Td1 + n2 * Td2
    Tn = math.sqrt(Td0 * Td0 + Td1 * Td1 + Td2 * Td2)
    iTn = 1.0 / Tn
    nd0, nd1, nd2 = Td0 * iTn, Td1 * iTn, Td2 * iTn
    xi = 1.0 - (n0 * nd0 + n1 * nd1 + n2 * nd2)
    # --- closed-loop v_e' and time derivatives
    A0, A1, A2 = T * n0 - g0, T * n1 - g1, T * n2 - g2           # a = T n - g
    dn0, dn1, dn2 = _cross(w0, w1, w2, n0, n1, n2)              # n' = w x n
    Tdd0 = j0 + upx * v0 + uvx * A0                              # Td'
    Tdd1 = j1 + upy * v1 + uvy * A1
    Tdd2 = j2 + upz * v2 + uvz * A2
    Tdot = (dn0 * Td0 + dn1 * Td1 + dn2 * Td2) + (n0 * Tdd0 + n1 * Tdd1 + n2 * Tdd2)
    Ad0, Ad1, Ad2 = Tdot * n0 + T * dn0 - j0, Tdot * n1 + T * dn1 - j1, Tdot * n2 + T * dn2 - j2
    Tddd0 = s0 + uppx * v0 * v0 + 2.0 * upvx * v0 * A0 + uvvx * A0 * A0 + upx * A0 + uvx * Ad0
    Tddd1 = s1 + uppy * v1 * v1 + 2.0 * upvy * v1 * A1 + uvvy * A1 * A1 + upy * A1 + uvy * Ad1
    Tddd2 = s2 + uppz * v2 * v2 + 2.0 * upvz * v2 * A2 + uvvz * A2 * A2 + upz * A2 + uvz * Ad2
    Tnd = nd0 * Tdd0 + nd1 * Tdd1 + nd2 * Tdd2                   # |Td|'
    ndd0, ndd1, ndd2 = (Tdd0 - Tnd * nd0) * iTn, (Tdd1 - Tnd * nd1) * iTn, (Tdd2 - Tnd * nd2) * iTn
    c0, c1, c2 = Tdd0 * iTn, Tdd1 * iTn, Tdd2 * iTn            # Td'/|Td|
    wn0, wn1, wn2 = _cross(nd0, nd1, nd2, c0, c1, c2)            # w_nd
    k2 = 2.0 * Tnd * iTn * iTn
    q0, q1, q2 = Tddd0 * iTn - k2 * Tdd0, Tddd1 * iTn - k2 * Tdd1, Tddd2 * iTn - k2 * Tdd2
    wnd0, wnd1, wnd2 = _cross(nd0, nd1, nd2, q0, q1, q2)         # w_nd'
    G0, G1, G2 = Vvx, Vvy, Vvz                                   # grad_v V_xi
    Gd0 = Vpvx * v0 + Vvvx * A0
    Gd1 = Vpvy * v1 + Vvvy * A1
    Gd2 = Vpvz * v2 + Vvvz * A2
    nxnd0, nxnd1, nxnd2 = _cross(n0, n1, n2, nd0, nd1, nd2)
    nxG0, nxG1, nxG2 = _cross(n0, n1, n2, G0, G1, G2)
    cth = Tn / v_th
    wd0 = wn0 + k_th * nxnd0 - cth * nxG0
    wd1 = wn1 + k_th * nxnd1 - cth * nxG1
    wd2 = wn2 + k_th * nxnd2 - cth * nxG2
    # w_d' = w_nd' + k_th (n' x nd + n x nd') - (|Td|'/v_th)(n x G) - (|Td|/v_th)(n' x G + n x G')
    t10, t11, t12 = _cross(dn0, dn1, dn2, nd0, nd1, nd2)
    t20, t21, t22 = _cross(n0, n1, n2, ndd0, ndd1, ndd2)
    t30, t31, t32 = _cross(dn0, dn1, dn2, G0, G1, G2)
    t40, t41, t42 = _cross(n0, n1, n2, Gd0, Gd1, Gd2)
    cthd = Tnd / v_th
    wdd0 = wnd0 + k_th * (t10 + t20) - cthd * nxG0 - cth * (t30 + t40)
    wdd1 = wnd1 + k_th * (t11 + t21) - cthd * nxG1 - cth * (t31 + t41)
    wdd2 = wnd2 + k_th * (t12 + t22) - cthd * nxG2 - cth * (t32 + t42)
    ew0, ew1, ew2 = _cross(n0, n1, n2, w0 - wd0, w1 - wd1, w2 - wd2)
    nwd = n0 * wd0 + n1 * wd1 + n2 * wd2
    nxwd0, nxwd1, nxwd2 = _cross(n0, n1, n2, wd0, wd1, wd2)
    r = v_th / v_om
    m0 = -wdd0 - r * nxnd0 - nwd * nxwd0
    m1 = -wdd1 - r * nxnd1 - nwd * nxwd1
    m2 = -wdd2 - r * nxnd2 - nwd * nxwd2
    tq0, tq1, tq2 = _cross(n0, n1, n2, m0, m1, m2)
    tau0, tau1, tau2 = tq0 + k_om * ew0, tq1 + k_om * ew1, tq2 + k_om * ew2
    # --- Lyapunov function and its decrease rate
    ew2n = ew0 * ew0 + ew1 * ew1 + ew2 * ew2
    V = V_xi + v_th * xi + 0.5 * v_om * ew2n
    W = W_xi + v_th * k_th * (nxnd0 * nxnd0 + nxnd1 * nxnd1 + nxnd2 * nxnd2) + v_om * k_om * ew2n
    # --- dV/dv_e (the paper's Sec. VI), as transposed products, never 3x3 matrices:
    # J = dnd/dv = Pi(nd) Uv/|Td|,  J^T z = u_v * Pi(nd) z / |Td|.
    y0, y1, y2 = _cross(n0, n1, n2, ew0, ew1, ew2)              # y = n x e_w
    # (dw_d/dv)^T y = J^T (c x y + k_th (y x n))
    #               + K^T (y x nd),  K = dTd'/dv/|Td| - Td' (nd^T Uv)/|Td|^2
    #               - (1/v_th) [ u_v*nd (G . (y x n)) + |Td| V_vv * (y x n) ]
    cy0, cy1, cy2 = _cross(c0, c1, c2, y0, y1, y2)
    yn0, yn1, yn2 = _cross(y0, y1, y2, n0, n1, n2)
    z0, z1, z2 = cy0 + k_th * yn0, cy1 + k_th * yn1, cy2 + k_th * yn2
    # J^T applied to z and to n: Pi(nd) z = z - nd (nd . z)
    ndz = nd0 * z0 + nd1 * z1 + nd2 * z2
    JTz0 = uvx * (z0 - nd0 * ndz) * iTn
    JTz1 = uvy * (z1 - nd1 * ndz) * iTn
    JTz2 = uvz * (z2 - nd2 * ndz) * iTn
    ndn = 1.0 - xi
    JTn0 = uvx * (n0 - nd0 * ndn) * iTn
    JTn1 = uvy * (n1 - nd1 * ndn) * iTn
    JTn2 = uvz * (n2 - nd2 * ndn) * iTn
    h0, h1, h2 = _cross(y0, y1, y2, nd0, nd1, nd2)               # y x nd
    # (dTd'/dv)^T h = diag(u_p + u_pv v_e + u_vv a) h + u_v*n (n . (u_v*h))
    nUh = n0 * uvx * h0 + n1 * uvy * h1 + n2 * uvz * h2
    DT0 = (upx + upvx * v0 + uvvx * A0) * h0 + uvx * n0 * nUh
    DT1 = (upy + upvy * v1 + uvvy * A1) * h1 + uvy * n1 * nUh
    DT2 = (upz + upvz * v2 + uvvz * A2) * h2 + uvz * n2 * nUh
    cTh = (Tdd0 * h0 + Tdd1 * h1 + Tdd2 * h2) * iTn * iTn
    KT0 = DT0 * iTn - uvx * nd0 * cTh
    KT1 = DT1 * iTn - uvy * nd1 * cTh
    KT2 = DT2 * iTn - uvz * nd2 * cTh
    Gyn = G0 * yn0 + G1 * yn1 + G2 * yn2
    iv = 1.0 / v_th
    LT0 = iv * (uvx * nd0 * Gyn + Tn * Vvvx * yn0)
    LT1 = iv * (uvy * nd1 * Gyn + Tn * Vvvy * yn1)
    LT2 = iv * (uvz * nd2 * Gyn + Tn * Vvvz * yn2)
    dV0 = G0 - v_th * JTn0 + v_om * (JTz0 + KT0 - LT0)
    dV1 = G1 - v_th * JTn1 + v_om * (JTz1 + KT1 - LT1)
    dV2 = G2 - v_th * JTn2 + v_om * (JTz2 + KT2 - LT2)
    return (T, tau0, tau1, tau2, V, W, nd0, nd1, nd2, xi, ew0, ew1, ew2, dV0, dV1, dV2,
            Tn, wd0, wd1, wd2, G0, G1, G2, ux, uy, uz, V_xi)


class BacksteppingResult(NamedTuple):
    """Named output of :func:`backstepping` (world frame z up; vectors are (3,) arrays)."""

    tension_input: float          # T [m/s^2] (physical tension = m T)
    tau: np.ndarray               # cable "torque" input [rad/s^2], perpendicular to n
    lyapunov_v: float             # V_x
    lyapunov_w: float             # W_x (>= 0)
    nd: np.ndarray                # desired cable direction Td/|Td|
    xi: float                     # 1 - n . nd
    e_w: np.ndarray               # n x (w - w_d) [rad/s]
    dV_dve: np.ndarray            # gradient of V_x with respect to v_e [s/m * unit of V]
    td_norm: float                # |Td| [m/s^2]
    w_d: np.ndarray               # desired cable angular velocity [rad/s]
    grad_v_vxi: np.ndarray        # G = grad_v V_xi
    u_di: np.ndarray              # law (18) output u(e, v_e) [m/s^2]
    v_xi: float                   # V_xi


def backstepping(e_m, v_e_m_s, n, w_rad_s, acc_ref_m_s2, jerk_ref_m_s3, snap_ref_m_s4,
                 gravity_m_s2: float, gains) -> BacksteppingResult:
    """Named form of :func:`backstepping_kernel` (gains: :class:`app.core.params.BacksteppingGains`)."""
    vals = [float(x) for x in (*np.ravel(e_m), *np.ravel(v_e_m_s), *np.ravel(n), *np.ravel(w_rad_s),
                               *np.ravel(acc_ref_m_s2), *np.ravel(jerk_ref_m_s3), *np.ravel(snap_ref_m_s4))]
    if len(vals) != 21:
        raise ValueError("backstepping: every vector argument must have 3 components")
    vals += [float(gravity_m_s2), gains.v_th, gains.k_th, gains.v_om, gains.k_om, gains.k_di, gains.di_length_m,
             gains.di_time_s]
    o = backstepping_kernel(*vals)
    return BacksteppingResult(o[0], np.array(o[1:4]), o[4], o[5], np.array(o[6:9]), o[9],
                              np.array(o[10:13]), np.array(o[13:16]), o[16], np.array(o[17:20]),
                              np.array(o[20:23]), np.array(o[23:26]), o[26])
