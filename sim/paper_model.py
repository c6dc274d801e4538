"""The seed's taut-cable model, eqs. (1)-(3), closed with the controller and the estimator.

State z = (p, v, P, V): load and quadrotor position [m] / velocity [m/s], world frame z up.
Inputs: thrust U [N] along the unit direction r, plus a constant thrust disturbance b [N]:

    p' = v,   v' = (Tbar/m) n - g e3,   P' = V,   V' = (U + b) r / M - (Tbar/M) n - g e3
    n  = (P - p)/|P - p|,   Tbar = m/(M+m) ((U + b) r . n + M |V - v|^2 / d)   [N]

(Tbar is the cable tension, seed eq. (3) corrected: M |V - v|^2 / d.) The model integrates P
and p separately, so the cable length |P - p| drifts with the integrator: it is measured, not
enforced. The closed loop integrates b_hat with the state in one fixed-step RK4 (13 states),
evaluating the controller at every stage.

Flat arrays live only in :func:`_rk4_run`; :func:`run_paper` returns named results.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from app.core.controller import ControllerFault, CtlOut, FaultReason, SlungLoadController, ref_floats
from app.core.params import BacksteppingGains, EstimatorParams, SystemParams
from app.core.reference import CircleReference


def paper_rhs(z, U, r, b, M, m, d, grav):
    """dz/dt of eqs. (1)-(3) for z = (p, v, P, V) as a 12-sequence of floats, thrust U [N],
    direction r (3 floats, unit), disturbance b [N]. Returns (dz (12-tuple), tension [N])."""
    p0, p1, p2, v0, v1, v2, P0, P1, P2, V0, V1, V2 = z
    c0, c1, c2 = P0 - p0, P1 - p1, P2 - p2
    L = math.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
    n0, n1, n2 = c0 / L, c1 / L, c2 / L
    F = U + b
    r0, r1, r2 = r
    dv0, dv1, dv2 = V0 - v0, V1 - v1, V2 - v2
    Tb = m / (M + m) * (F * (r0 * n0 + r1 * n1 + r2 * n2) + M * (dv0 * dv0 + dv1 * dv1 + dv2 * dv2) / d)
    a_l = Tb / m
    a_q = Tb / M
    FM = F / M
    return ((v0, v1, v2, a_l * n0, a_l * n1, a_l * n2 - grav,
             V0, V1, V2, FM * r0 - a_q * n0, FM * r1 - a_q * n1, FM * r2 - a_q * n2 - grav), Tb)


@dataclass(frozen=True)
class PaperRun:
    """A closed-loop run of the paper scenario, sampled every ``log_every`` steps.

    t_s (N,); load_pos_m, load_vel_m_s, vehicle_pos_m, vehicle_vel_m_s (N, 3) world z up;
    ref_pos_m (N, 3); e_m (N, 3); n, n_star (N, 3); thrust_n (N,) U sent; thrust_dir (N, 3) r;
    b_hat_n (N,); tension_n (N,) cable tension of eq. (3) [N]; lyapunov_v (N,);
    cable_length_m (N,) |P - p|. Extremes over every RK4 step (not only logged ones):
    tension_min_n, cable_length_drift_m (max | |P - p| - d |), lyapunov_v_max.
    """

    t_s: np.ndarray
    load_pos_m: np.ndarray
    load_vel_m_s: np.ndarray
    vehicle_pos_m: np.ndarray
    vehicle_vel_m_s: np.ndarray
    ref_pos_m: np.ndarray
    e_m: np.ndarray
    n: np.ndarray
    n_star: np.ndarray
    thrust_n: np.ndarray
    thrust_dir: np.ndarray
    b_hat_n: np.ndarray
    tension_n: np.ndarray
    lyapunov_v: np.ndarray
    cable_length_m: np.ndarray
    tension_min_n: float
    cable_length_drift_m: float
    lyapunov_v_max: float
    dt_s: float
    b_n: float
    estimator: bool


def run_paper(duration_s: float = 60.0, dt_s: float = 0.005, b_n: float = 0.2, estimator: bool = True,
              system: SystemParams = SystemParams(), gains: BacksteppingGains = BacksteppingGains(),
              estimator_params: EstimatorParams = EstimatorParams(), reference=None,
              log_every: int | None = None, jit: bool = True) -> PaperRun:
    """Sec. VII of the seed: circle of radius 1 m at 0.1 rev/s, z(0) = (0, 0, 0.5 e3, 0),
    b = ``b_n`` [N], fixed-step RK4 with step ``dt_s`` [s]; logs about every 0.02 s."""
    if not (math.isfinite(duration_s) and duration_s > 0.0):
        raise ValueError(f"duration_s must be > 0, got {duration_s!r}")
    if not (math.isfinite(dt_s) and 0.0 < dt_s <= 0.1):
        raise ValueError(f"dt_s must be in (0, 0.1] s, got {dt_s!r}")
    if not math.isfinite(b_n):
        raise ValueError(f"b_n must be finite, got {b_n!r}")
    ref = reference if reference is not None else CircleReference((0.0, 0.0, 0.0), 1.0, 10.0)
    ctrl = SlungLoadController(system, gains, estimator_params, jit=jit)
    n_steps = int(round(duration_s / dt_s))
    if log_every is None:
        log_every = max(1, int(round(0.02 / dt_s)))
    d = system.cable_length_m
    z0 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, d, 0.0, 0.0, 0.0)
    return _rk4_run(ctrl, ref, z0, n_steps, dt_s, b_n, estimator, log_every, system)


def _rk4_run(ctrl, ref, z0, n_steps, dt, b, estimator, log_every, system):
    M, m, d, grav = system.vehicle_mass_kg, system.load_mass_kg, system.cable_length_m, system.gravity_m_s2
    use_est = 1.0 if estimator else 0.0
    # plain ints for the inner loop (the kernel output's layout, app.core.controller.CtlOut)
    i_u, i_r, i_bdot = int(CtlOut.THRUST_N), int(CtlOut.R), int(CtlOut.B_HAT_DOT_N_S)
    n_check = int(CtlOut.PHI_DV) + 1  # the law's outputs up to the estimator's

    def f(t, y, rs):
        z, bh = y[:12], y[12]
        raw = ctrl.step_floats(z, rs, bh)
        if not all(math.isfinite(x) for x in raw[:n_check]):
            raise ControllerFault(f"control law undefined at t = {t:.4f} s", reason=FaultReason.NOT_FINITE)
        dz, Tb = paper_rhs(z, raw[i_u], (raw[i_r], raw[i_r + 1], raw[i_r + 2]), b, M, m, d, grav)
        return dz + (use_est * raw[i_bdot],), raw, Tb

    t = 0.0
    y = tuple(z0) + (0.0,)
    logs = []
    tension_min = math.inf
    drift = 0.0
    vmax = -math.inf
    h = dt
    cache = {}

    def refs(tt):
        key = round(tt / h * 2.0)  # stage times are multiples of h/2
        r = cache.get(key)
        if r is None:
            r = ref_floats(ref.sample(tt))
            if len(cache) > 4:
                cache.clear()
            cache[key] = r
        return r

    for k in range(n_steps + 1):
        r0 = refs(t)
        k1, raw, Tb = f(t, y, r0)
        L = raw[CtlOut.CABLE_LENGTH_M]
        drift = max(drift, abs(L - d))
        tension_min = min(tension_min, Tb)
        vmax = max(vmax, raw[CtlOut.LYAPUNOV_V])
        if k % log_every == 0 or k == n_steps:
            logs.append((t, y, raw, Tb, r0))
        if k == n_steps:
            break
        rh = refs(t + 0.5 * h)
        k2, _, _ = f(t + 0.5 * h, tuple(a + 0.5 * h * b_ for a, b_ in zip(y, k1, strict=True)), rh)
        k3, _, _ = f(t + 0.5 * h, tuple(a + 0.5 * h * b_ for a, b_ in zip(y, k2, strict=True)), rh)
        k4, _, _ = f(t + h, tuple(a + h * b_ for a, b_ in zip(y, k3, strict=True)), refs(t + h))
        y = tuple(a + (h / 6.0) * (q1 + 2.0 * q2 + 2.0 * q3 + q4) for a, q1, q2, q3, q4 in zip(y, k1, k2, k3, k4, strict=True))
        t = (k + 1) * h

    ts = np.array([row[0] for row in logs])
    Y = np.array([row[1] for row in logs])
    RAW = np.array([row[2] for row in logs])
    REF = np.array([row[4] for row in logs])
    g_vec = REF[:, 6:9] + np.array([0.0, 0.0, grav])
    n_star = g_vec / np.linalg.norm(g_vec, axis=1, keepdims=True)
    return PaperRun(
        t_s=ts, load_pos_m=Y[:, 0:3], load_vel_m_s=Y[:, 3:6], vehicle_pos_m=Y[:, 6:9],
        vehicle_vel_m_s=Y[:, 9:12], ref_pos_m=REF[:, 0:3], e_m=RAW[:, CtlOut.E_M:CtlOut.E_M + 3],
        n=RAW[:, CtlOut.N:CtlOut.N + 3], n_star=n_star, thrust_n=RAW[:, CtlOut.THRUST_N],
        thrust_dir=RAW[:, CtlOut.R:CtlOut.R + 3], b_hat_n=Y[:, 12],
        tension_n=np.array([row[3] for row in logs]), lyapunov_v=RAW[:, CtlOut.LYAPUNOV_V],
        cable_length_m=RAW[:, CtlOut.CABLE_LENGTH_M],
        tension_min_n=float(tension_min), cable_length_drift_m=float(drift), lyapunov_v_max=float(vmax),
        dt_s=float(dt), b_n=float(b), estimator=bool(estimator),
    )
