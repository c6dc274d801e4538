"""From (T, tau) to the vehicle's thrust vector, the paper's eqs. (8)-(9) with M
where the paper prints m.

    U_x = n ((M+m) T - M d |w|^2) + M d Pi(n) tau        [N], world frame z up
    r   = U_x / |U_x|                                    (thrust direction, unit)
    U   = |U_x| - b_hat                                  (thrust magnitude sent, N)

(The seed prints m d |w|^2 in (8); M is right: it follows from the tension (3).)
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba.extending import register_jitable


@register_jitable
def input_map_kernel(n0, n1, n2, w0, w1, w2, T, tau0, tau1, tau2, M, m, d):
    """Returns (Ux0, Ux1, Ux2, |U_x|, r0, r1, r2, n . U_x) [N] for unit n, w [rad/s],
    T [m/s^2], tau [rad/s^2]. |U_x| = 0 gives r = (nan, nan, nan): the caller must fail safe."""
    ww = w0 * w0 + w1 * w1 + w2 * w2
    along = (M + m) * T - M * d * ww
    nt = n0 * tau0 + n1 * tau1 + n2 * tau2
    Md = M * d
    # Pi(n) tau = tau - n (n . tau)
    U0 = n0 * along + Md * (tau0 - n0 * nt)
    U1 = n1 * along + Md * (tau1 - n1 * nt)
    U2 = n2 * along + Md * (tau2 - n2 * nt)
    Un = math.sqrt(U0 * U0 + U1 * U1 + U2 * U2)
    if Un > 0.0:
        iU = 1.0 / Un
        return U0, U1, U2, Un, U0 * iU, U1 * iU, U2 * iU, along
    return U0, U1, U2, Un, math.nan, math.nan, math.nan, along


class InputMapResult(NamedTuple):
    ux_n: np.ndarray          # U_x [N], world
    ux_norm_n: float          # |U_x| [N]
    thrust_dir_world: np.ndarray  # r (unit), world
    thrust_n: float           # U = |U_x| - b_hat [N]


def input_map(n, w_rad_s, tension_input, tau, system, b_hat_n: float = 0.0) -> InputMapResult:
    """Named form of :func:`input_map_kernel` (system: :class:`app.core.params.SystemParams`)."""
    n = np.asarray(n, dtype=float).reshape(3)
    w = np.asarray(w_rad_s, dtype=float).reshape(3)
    tau = np.asarray(tau, dtype=float).reshape(3)
    o = input_map_kernel(n[0], n[1], n[2], w[0], w[1], w[2], float(tension_input), tau[0], tau[1],
                         tau[2], system.vehicle_mass_kg, system.load_mass_kg, system.cable_length_m)
    return InputMapResult(np.array(o[0:3]), o[3], np.array(o[4:7]), o[3] - float(b_hat_n))
