"""Thrust-disturbance estimator with the Cai smooth projection (the paper's Sec. VI).

The disturbance b [N] adds to the thrust along r. In x-coordinates it enters through
    Phi = [0; n (n . r)/(M+m); 0; (n x r)/(M d)]
and the update law is
    b_hat' = Proj( k_b * Phi^T dV/dx, b_hat ),  b_hat(0) = 0, with
    Phi^T dV/dx = (1/|U_x|) [ ((M+m)T - M d|w|^2)/(M+m) * (n . dV/dv_e) - v_om e_w . tau ]
so that V + (b - b_hat)^2/(2 k_b) never grows (dV/dt = -W + grad V . Phi (b - b_hat)).

Cai projection (Z. Cai, M. de Queiroz, D. Dawson, IEEE TAC 51(1), 2006), scalar:
    Proj(mu, bh) = mu                                             if bh^2 <= b_max^2
                 = mu - (bh^2 - b_max^2)^(n+1) (bh mu + sqrt(bh^2 mu^2 + delta^2)) bh
                        / (2 (eps^2 + 2 eps b_max)^(n+1) b_max^2)        otherwise
It keeps |b_hat| <= b_max + eps: at |bh| = b_max + eps the outward rate is non-positive.
"""

from __future__ import annotations

import math

from numba.extending import register_jitable


@register_jitable
def cai_projection(mu, bh, b_max, eps, delta, n):
    """Proj(mu, b_hat) of the Cai smooth projection [N/s]; mu is the unprojected rate [N/s]."""
    bh2 = bh * bh
    bm2 = b_max * b_max
    if bh2 <= bm2:
        return mu
    num = (bh2 - bm2) ** (n + 1) * (bh * mu + math.sqrt(bh2 * mu * mu + delta * delta)) * bh
    den = 2.0 * (eps * eps + 2.0 * eps * b_max) ** (n + 1) * bm2
    return mu - num / den


@register_jitable
def phi_dot_grad_v(T, ww, n0, n1, n2, dV0, dV1, dV2, ew0, ew1, ew2, tau0, tau1, tau2,
                   ux_norm, M, m, d, v_om):
    """Phi^T dV/dx (the paper's Sec. VI): ww = |w|^2 [rad^2/s^2], dV = dV/dv_e,
    ux_norm = |U_x| [N]. Returns the scalar [unit of V per N]."""
    along = ((M + m) * T - M * d * ww) / (M + m)
    ndv = n0 * dV0 + n1 * dV1 + n2 * dV2
    ewt = ew0 * tau0 + ew1 * tau1 + ew2 * tau2
    return (along * ndv - v_om * ewt) / ux_norm


@register_jitable
def estimator_rate(phi_dv, b_hat, k_b, b_max, eps, delta, n):
    """b_hat' = Proj(k_b * Phi^T dV/dx, b_hat) [N/s]."""
    return cai_projection(k_b * phi_dv, b_hat, b_max, eps, delta, n)
