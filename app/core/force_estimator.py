"""Horizontal force-disturbance estimate on the vehicle (beyond the paper's b).

The paper's estimator (:mod:`app.core.estimator`) removes a thrust *magnitude* error b, a force
``b r`` along the thrust. Wind pushes the vehicle sideways: a force ``f`` [N, world] that b
cannot represent. Any force ``f`` on the vehicle enters the transformed state x = (e, v_e, n, w)
(controller.md Sec. 1) through (the paper's Phi for ``b r`` is ``Phi_f r``)

    Phi_f f = [0; n (n . f)/(M+m); 0; (n x f)/(M d)]

so that, with ``dV/dw = -v_om n x e_w`` and ``e_w . n = 0`` (controller.md Sec. 5),

    Y = Phi_f^T dV/dx = n (n . dV/dv_e)/(M+m) - v_om e_w/(M d)          [unit of V per N, 3-vector]

(``r . Y`` is the paper's scalar Phi^T dV/dx: a check the tests make). The estimate ``d_hat``
keeps the horizontal components (x, y) only: the vertical is the paper's b (``r`` is within a
few degrees of e3 where the law flies, so the two are separately identifiable). The update law
is composite (a Lyapunov-gradient term and a prediction-error term):

    d_hat_i' = Proj( k_d Y_i + gamma (f_obs,i - d_hat_i), d_hat_i ),   i = x, y,   d_hat(0) = 0

with the scalar Cai projection per axis (a box of half-width d_max) and ``f_obs`` the external
force measured by a third-order observer on the centre of mass of vehicle and load (whose
dynamics hold no cable tension). For a constant horizontal force with ``|f_i| <= d_max`` and
a perfect observer,

    d/dt [ V + (b - b_hat)^2/(2 k_b) + |f_xy - d_hat|^2/(2 k_d) ] <= -W - (gamma/k_d) |f_xy - d_hat|^2

and the observer's error enters as an input that decays (docs/disturbances.md: derivation,
bounds, assumptions). The estimate is of the force on vehicle and load together, split as
the modelled drag coefficients are (:meth:`ForceEstimate.law_inputs`): the load's share
enters the law's reference acceleration, the vehicle's is removed where it acts. The
functions are pure; :class:`ForceEstimate` holds d_hat and the observer between steps, the
flight computer decides when d_hat is frozen (the law's thrust or tilt limited, as b_hat).
Off (``k_d = gamma = 0``) nothing is computed and d_hat stays 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from app.core.controller import CtlOut
from app.core.estimator import cai_projection
from app.core.state_estimator import EstF
from app.core.validation import check_number

# the slots of the estimate floats (EstF) the observer reads, as plain ints
_E_PV, _E_VV = int(EstF.VEHICLE_POS_MEAS_M), int(EstF.VEHICLE_VEL_MEAS_M_S)
_E_P, _E_V = int(EstF.LOAD_POS_M), int(EstF.LOAD_VEL_M_S)

_I_N, _I_EW, _I_TAU = int(CtlOut.N), int(CtlOut.E_W), int(CtlOut.TAU)
_I_PHI, _I_UXN, _I_NUX = int(CtlOut.PHI_DV), int(CtlOut.UX_NORM_N), int(CtlOut.N_DOT_UX_N)

#: The mean wind speed a flight states it can meet, by default [m/s] (FlightConfig.wind_bound_m_s).
WIND_BOUND_M_S = 3.0


@dataclass(frozen=True)
class ForceEstimatorParams:
    """Gains and box of the horizontal force estimate.

    k_d: adaptation gain of the Lyapunov-gradient term [N^2 per unit of V per s]; gamma_1_s:
    rate at which d_hat follows the observer's force [1/s] (both 0: the estimate is off, d_hat
    stays 0); observer_rate_1_s: the observer's triple pole [1/s]; d_max_n: half-width of the box in which each horizontal component of the force is known
    to lie [N]; eps_n: the projection's margin [N] (|d_hat_i| <= d_max_n + eps_n); delta, n:
    the Cai projection's smoothing constant and order (as :class:`app.core.params.EstimatorParams`)."""

    k_d: float = 0.0
    gamma_1_s: float = 0.0
    observer_rate_1_s: float = 10.0
    d_max_n: float = 0.4
    eps_n: float = 0.1
    delta: float = 0.01
    n: int = 1

    def __post_init__(self) -> None:
        check_number("ForceEstimatorParams.k_d", self.k_d, lo=0.0, lo_open=False)
        check_number("ForceEstimatorParams.gamma_1_s", self.gamma_1_s, lo=0.0, lo_open=False)
        check_number("ForceEstimatorParams.observer_rate_1_s", self.observer_rate_1_s, lo=0.0)
        for k in ("d_max_n", "eps_n", "delta"):
            check_number(f"ForceEstimatorParams.{k}", getattr(self, k), lo=0.0)
        if isinstance(self.n, bool) or not isinstance(self.n, int) or self.n < 1:
            raise ValueError(f"ForceEstimatorParams.n must be an integer >= 1, got {self.n!r}")

    @property
    def enabled(self) -> bool:
        """The estimate d_hat is on (``k_d`` or ``gamma_1_s`` above 0)."""
        return self.k_d > 0.0 or self.gamma_1_s > 0.0

    @property
    def bound_n(self) -> float:
        """d_max + eps [N]: the projection keeps each |d_hat_i| at or under this."""
        return self.d_max_n + self.eps_n


def n_dot_dv_from_phi(phi_dv: float, ux_norm_n: float, n_dot_ux_n: float, e_w, tau, M: float, m: float,
                      v_om: float) -> float:
    """``n . dV/dv_e`` recovered from the paper's scalar ``phi = Phi^T dV/dx`` of the same step
    (controller.md Sec. 5): ``phi |U_x| = (n . U_x)/(M+m) (n . dV/dv_e) - v_om e_w . tau``, so
    ``n . dV/dv_e = (M+m) (phi |U_x| + v_om e_w . tau) / (n . U_x)``. Defined where the law
    flies (``n . U_x`` > 0: the cable's share of the thrust holds the load up); NaN otherwise."""
    if not n_dot_ux_n > 0.0:
        return math.nan
    ewt = e_w[0] * tau[0] + e_w[1] * tau[1] + e_w[2] * tau[2]
    return (M + m) * (phi_dv * ux_norm_n + v_om * ewt) / n_dot_ux_n


def force_regressor(n, e_w, n_dot_dv: float, M: float, m: float, d: float, v_om: float) -> tuple:
    """``Y = Phi_f^T dV/dx = n (n . dV/dv_e)/(M+m) - v_om e_w/(M d)`` (3 floats): how V's rate
    depends on an unremoved force on the vehicle, ``dV/dt = -W + Y . (f - d_hat)``."""
    a = n_dot_dv / (M + m)
    c = v_om / (M * d)
    return (n[0] * a - c * e_w[0], n[1] * a - c * e_w[1], n[2] * a - c * e_w[2])


#: most sub-steps of one axis's update inside the projection's margin (see force_estimate_step)
MAX_SUBSTEPS = 64
#: largest gamma dt of one forward Euler step of the estimate (a longer step is sub-stepped)
MAX_GAMMA_DT = 0.25
#: longest step of the force observer [s] (a longer one, a stalled loop, is sub-stepped)
MAX_OBSERVER_DT_S = 0.006


def force_estimate_step(d_hat: tuple, dt_s: float, y: tuple, y_f: tuple, p: ForceEstimatorParams) -> tuple:
    """The horizontal estimate after ``dt_s``: the projected composite rate
    ``Proj(k_d Y_i + gamma (y_f_i - d_hat_i), d_hat_i)`` integrated per axis, ``(d_x, d_y, 0.0)``
    [N]. ``y``: the regressor (:func:`force_regressor`); ``y_f``: the observer's force (x, y)
    [N]. Inside the box one forward Euler step; where the step reaches into the projection's
    margin (|d_hat_i| > d_max) the stiff Cai term is integrated in sub-steps of at most
    ``eps/20`` each (up to :data:`MAX_SUBSTEPS`; one Euler step of 4 ms at gamma = 50 crossed
    its equilibrium and chattered between 0.33 and 0.5 N), and the result is clamped to
    ``p.bound_n``. A non-finite input leaves ``d_hat`` as it is."""
    if not (math.isfinite(y[0]) and math.isfinite(y[1]) and math.isfinite(y_f[0]) and math.isfinite(y_f[1])):
        return d_hat
    lim, dm = p.bound_n, p.d_max_n
    out = []
    for i in (0, 1):
        a, g = p.k_d * y[i], p.gamma_1_s
        d = d_hat[i]
        mu = a + g * (y_f[i] - d)
        nxt = d + dt_s * cai_projection(mu, d, dm, p.eps_n, p.delta, p.n)
        if abs(nxt) > dm or abs(d) > dm or g * dt_s > MAX_GAMMA_DT:
            # (a long step, a stalled loop: forward Euler of gamma's term is stable for gamma dt < 2)
            n_sub = min(MAX_SUBSTEPS, max(1, math.ceil(abs(dt_s * mu) / (0.05 * p.eps_n)),
                                          math.ceil(g * dt_s / MAX_GAMMA_DT)))
            h = dt_s / n_sub
            for _ in range(n_sub):
                d = min(lim, max(-lim, d + h * cai_projection(a + g * (y_f[i] - d), d, dm, p.eps_n, p.delta, p.n)))
            nxt = d
        out.append(min(lim, max(-lim, nxt)))
    return (out[0], out[1], 0.0)


def derived_d_max_n(vehicle_drag_n_s_m: float, wind_bound_m_s: float, extra_force_n: float) -> float:
    """The box's half-width from stated bounds [N]: the vehicle's drag in the strongest wind
    stated, ``c_V w_max``, plus any other steady horizontal force stated (a cable or tether
    pull, an unbalanced airframe): ``c_V w_max + F_extra``."""
    return vehicle_drag_n_s_m * wind_bound_m_s + extra_force_n


class ForceEstimate:
    """The flight computer's horizontal force estimate d_hat [N, world, z = 0] between steps,
    with the momentum filter of its prediction-error term (docs/disturbances.md).

    ``step(dt_s, control, system, v_om, frozen, ef, q, thrust_n, c_v, c_l)`` advances it by one
    step of the slung-load law: ``control`` the law's :class:`app.core.controller.ControlOutput`
    (the state the compensation ``-d_hat`` was sent with), ``ef`` the estimate's floats
    (:func:`app.core.state_estimator.estimate_floats`: measured vehicle velocity at 3-5, load
    velocity at 12-14), ``q`` the vehicle attitude (w, x, y, z), ``thrust_n`` the thrust the
    vehicle makes now [N] (the previous command's, b_hat included), ``c_v``, ``c_l`` the
    modelled linear drag of vehicle and load [N s/m]. ``frozen`` (the law's thrust or tilt
    limited, the hand-over blend) holds d_hat, as b_hat; the momentum filter runs on.
    :meth:`reset` sets d_hat to zero and restarts the filter (each hand-over)."""

    __slots__ = ("params", "d_hat_n", "_x", "y_f_n", "observe")

    def __init__(self, params: ForceEstimatorParams, observe: bool = False):
        self.params = params
        #: run the observer (``y_f_n``) even with the estimate d_hat off (the drag estimate uses it)
        self.observe = bool(observe)
        self.reset()

    @property
    def enabled(self) -> bool:
        """The estimate d_hat is on (it is then compensated by the law)."""
        return self.params.enabled

    @property
    def observing(self) -> bool:
        """The observer runs (d_hat on, or the drag estimate needs f_obs)."""
        return self.observe or self.enabled

    def reset(self) -> None:
        self.d_hat_n = (0.0, 0.0, 0.0)
        self._x: tuple | None = None  # momentum filter state (3 floats) [N s]; None: restart on the next step
        self.y_f_n = (0.0, 0.0, 0.0)  # the observer's force f_obs [N]

    @property
    def state(self) -> tuple:
        return self.d_hat_n, self._x, self.y_f_n

    @state.setter
    def state(self, st: tuple) -> None:
        self.d_hat_n, self._x, self.y_f_n = st

    def saturated(self) -> bool:
        """True when a component is past the box's half-width d_max (a force beyond what was stated)."""
        dm = self.params.d_max_n
        return abs(self.d_hat_n[0]) > dm or abs(self.d_hat_n[1]) > dm

    def step(self, dt_s: float, control, system, v_om: float, frozen: bool, ef, q, thrust_n: float, c_v: float,
             c_l: float) -> None:
        p = self.params
        if not self.observing:
            return
        M, m, d = system.vehicle_mass_kg, system.load_mass_kg, system.cable_length_m
        # the force observer on the centre of mass c = (M P + m p)/(M+m) of vehicle and load
        # (the cable's tension is internal to it): (M+m) c'' = F_known + f, with F_known the
        # thrust along the body z axis, the modelled drag and the weight; states (c, c', f),
        # the three poles at -omega (docs/disturbances.md)
        Mt = M + m
        iP, ip = _E_PV, _E_P
        c_meas = ((M * ef[iP] + m * ef[ip]) / Mt, (M * ef[iP + 1] + m * ef[ip + 1]) / Mt, (M * ef[iP + 2] + m * ef[ip + 2]) / Mt)
        if not (math.isfinite(c_meas[0]) and math.isfinite(c_meas[1]) and math.isfinite(c_meas[2])):
            pass
        elif self._x is None:
            iV, iv = _E_VV, _E_V
            vc = ((M * ef[iV] + m * ef[iv]) / Mt, (M * ef[iV + 1] + m * ef[iv + 1]) / Mt, (M * ef[iV + 2] + m * ef[iv + 2]) / Mt)
            self._x = (c_meas, vc if all(math.isfinite(v) for v in vc) else (0.0, 0.0, 0.0), self.y_f_n)
        else:
            qw, qx, qy, qz = float(q[0]), float(q[1]), float(q[2]), float(q[3])
            iV, iv = _E_VV, _E_V
            fk = (thrust_n * 2.0 * (qx * qz + qw * qy) - c_v * ef[iV] - c_l * ef[iv],
                  thrust_n * 2.0 * (qy * qz - qw * qx) - c_v * ef[iV + 1] - c_l * ef[iv + 1],
                  thrust_n * (1.0 - 2.0 * (qx * qx + qy * qy)) - c_v * ef[iV + 2] - c_l * ef[iv + 2] - Mt * system.gravity_m_s2)
            w = p.observer_rate_1_s
            l1, l2, l3 = 3.0 * w, 3.0 * w * w, Mt * w * w * w
            (cn, vn, fn) = self._x
            n_sub = 1 if dt_s <= MAX_OBSERVER_DT_S else min(MAX_SUBSTEPS, math.ceil(dt_s / (0.5 * MAX_OBSERVER_DT_S)))
            h = dt_s / n_sub
            m0, m1, m2 = c_meas
            k0, k1, k2 = fk
            hl3 = h * l3
            for _ in range(n_sub):  # per axis: r = c_meas - c; c += h (v + l1 r); v += h ((fk + f)/Mt + l2 r); f += h l3 r
                (c0, c1, c2), (v0, v1, v2), (f0, f1, f2) = cn, vn, fn
                r0, r1, r2 = m0 - c0, m1 - c1, m2 - c2
                cn = (c0 + h * (v0 + l1 * r0), c1 + h * (v1 + l1 * r1), c2 + h * (v2 + l1 * r2))
                vn = (v0 + h * ((k0 + f0) / Mt + l2 * r0), v1 + h * ((k1 + f1) / Mt + l2 * r1),
                      v2 + h * ((k2 + f2) / Mt + l2 * r2))
                fn = (f0 + hl3 * r0, f1 + hl3 * r1, f2 + hl3 * r2)
            self._x = (cn, vn, fn)
            self.y_f_n = fn
        if frozen or not self.enabled:
            return
        raw = control.raw
        n, e_w, tau = raw[_I_N:_I_N + 3], raw[_I_EW:_I_EW + 3], raw[_I_TAU:_I_TAU + 3]
        if p.k_d > 0.0:
            ndv = n_dot_dv_from_phi(raw[_I_PHI], raw[_I_UXN], raw[_I_NUX], e_w, tau, M, m, v_om)
            y = force_regressor(n, e_w, ndv, M, m, d, v_om)
        else:
            y = (0.0, 0.0, 0.0)
        self.d_hat_n = force_estimate_step(self.d_hat_n, dt_s, y, self.y_f_n, p)

    def load_share_n(self, c_v: float, c_l: float) -> tuple:
        """The part of d_hat that acts on the load [N]: the estimate is of the force on vehicle
        and load together, taken as wind drag and split as the modelled drag coefficients
        are, ``c_l / (c_V + c_l)`` of it on the load (zero without a drag model)."""
        cs = c_v + c_l
        if not cs > 0.0 or c_l == 0.0:
            return (0.0, 0.0, 0.0)
        k = c_l / cs
        d = self.d_hat_n
        return (k * d[0], k * d[1], k * d[2])

    def law_inputs(self, ref15: tuple, force_integral_n, system, c_v: float, c_l: float) -> tuple:
        """``(ref15', added force [N] for the law's kernel, added force [N] for the model
        input)``: the compensation of d_hat. Its load share ``f_l`` enters the law's reference
        acceleration as ``-f_l/m`` (the cable then holds the load against it; as
        :func:`app.core.flight_addons.drag_compensated` does for the load's drag) and the
        input map's ``-(M+m) f_l/m`` is corrected on the vehicle by ``+M f_l/m``; the
        vehicle's share ``d_hat - f_l`` is removed where it acts, so the kernel adds
        ``F_I - d_hat + (M+m)/m f_l`` to ``U r`` and the vehicle's net change is ``-d_hat``.
        The model input's added force (the vehicle's, ``F_I - d_hat + f_l``: the estimator's
        model of the vehicle believes ``d_hat - f_l - F_I`` acts on it, besides the thrust).
        An empty ``ref15`` is returned as it is."""
        d = self.d_hat_n
        fi = force_integral_n
        if d[0] == 0.0 and d[1] == 0.0 and d[2] == 0.0:
            return ref15, fi, fi
        fl = self.load_share_n(c_v, c_l)
        m, M = system.load_mass_kg, system.vehicle_mass_kg
        if ref15 and (fl[0] != 0.0 or fl[1] != 0.0 or fl[2] != 0.0):
            ref15 = ref15[:6] + (ref15[6] - fl[0] / m, ref15[7] - fl[1] / m, ref15[8] - fl[2] / m) + ref15[9:]
        k = (M + m) / m
        f0, f1, f2 = float(fi[0]), float(fi[1]), float(fi[2])
        kern = (f0 - d[0] + k * fl[0], f1 - d[1] + k * fl[1], f2 - d[2] + k * fl[2])
        model = (f0 - d[0] + fl[0], f1 - d[1] + fl[1], f2 - d[2] + fl[2])
        return ref15, kern, model
