"""Identify the vehicle's inner loop (the autopilot's rate loop, motors included) from the
body-rate setpoints sent and the attitude measured, and fit the attitude layer and the
slung-load law's time scale to it (pure math; the take-off excitation and the refusal are in
:mod:`app.core.inner_loop_takeoff`).

Model, per body axis (roll, pitch; FLU), from the rate setpoint ``u`` to the body rate ``w``:

* first order + delay:   w(s)/u(s) = K e^{-theta s} / (T s + 1)
* second order + delay:  w(s)/u(s) = K e^{-theta s} w_n^2 / (s^2 + 2 zeta w_n s + w_n^2)

Fitted in the *angle* domain, so the measured attitude is never differentiated (mocap
attitude noise of 0.1 deg at 200 Hz is 0.5 rad/s as a rate): the setpoint, held between its
times (zero-order hold, as the autopilot holds it), is resampled on a uniform grid; the model
with its integrator (``phi' = w``) is discretized exactly (matrix exponential of the
augmented system) and run for every candidate (T, or w_n and zeta); its angle, shifted by the
candidate delay, is regressed on the measured angle ``phi_meas(t) = K phi_model(t - theta) + b0
+ b1 t`` by linear least squares (the offset b0: the starting attitude; the drift b1: a rate
bias, e.g. the rate loop's integrator). The candidates are a grid, refined once around the
best (so a fit costs a few ms and is deterministic). The gain K is reported: a rate loop with
an integrator has K = 1, and a sign or unit error shows as K = -1 or K far from 1.

Figures of the fit (:class:`AxisFit`): ``r2`` (share of the measured angle's variance the
model explains), ``rms_rad`` (the residual), the *effective lag* ``theta + T`` (first order)
or ``theta + 2 zeta / w_n`` (second order): the mean time by which the response follows the
setpoint (the first moment of the impulse response), the number the attitude prediction and
the margin use; its 95 % interval from the residual-sum profile over the grid
(``RSS <= RSS_min (1 + 3.84 / N_eff)``, ``N_eff`` the sample count reduced by the residuals'
lag-one autocorrelation). The second-order model is chosen when it lowers the residual sum by
:data:`SECOND_ORDER_GAIN` or more.

The fit of the attitude gain and the law's time scale (:func:`fit_inner_loop_law`) is argued in
docs/design.md ("The inner loop at take-off"): the attitude layer's loop ``k_R G(s) / s`` must
keep a phase margin of :data:`PHASE_MARGIN_DEG` at its crossover ~k_R (``k_R`` lowered until it
does), and the law's time scale tau must stay :data:`TIME_SCALE_SEPARATION` times the attitude
loop's closed-loop lag ``1/k_R + lag_eff`` (tau raised until it does), and the law's cable-direction
gains k_th, k_om are lowered together until ``k_om (1/k_R + lag_eff)`` is at most
:data:`CABLE_LOOP_SEPARATION`; beyond :data:`K_R_MIN_1_S` or :data:`TIME_MAX_S` there is no safe fit
and the load is not lifted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: the second-order model is chosen when its residual sum is at most this share of the first-order one's
SECOND_ORDER_GAIN = 0.8
#: grids of the fit (coarse; refined once around the best)
T_GRID_S = tuple(np.geomspace(0.004, 0.5, 28).tolist())
WN_GRID_RAD_S = tuple(np.geomspace(4.0, 200.0, 14).tolist())
ZETA_GRID = (0.3, 0.5, 0.7, 0.9, 1.2, 1.6)
DELAY_MAX_S = 0.1
DELAY_STEP_S = 0.004
#: the coarse search uses at most this many attitude samples (evenly picked; the refined one all)
COARSE_SAMPLES = 250
#: the attitude layer's loop keeps this phase margin at its crossover [deg]
PHASE_MARGIN_DEG = 60.0
#: the law's time scale is at least this many times the attitude loop's closed-loop lag [-], and
#: the cable-direction loop's gain k_om [1/s] times that lag at most
#: :data:`CABLE_LOOP_SEPARATION` (k_th and k_om lowered together until it is). Chosen on the
#: campaign over vehicles (20 draws each, `slung montecarlo bench|liftoff --vehicles`, seed 0):
#: tau-only at 1.35 flew 13/20 and 15/20 (the slower law left a 0.8 rad/s sway of 2-3.5 cm: a
#: longer tau rejects the vehicle's drag less), tau at 1.0 with the cable gains fitted at 1.1
#: 17/20 and 17/20 (the others: two safe refusals, one oscillation trip, one 2.02 cm); tau at 0.9
#: 14/20 (the cable loop's 1.5 Hz oscillation); the cable fit alone at 0.8 with tau at 1.35 made a
#: slow growing whirl (the cable loop slower, the outer law's margin gone)
TIME_SCALE_SEPARATION = 1.0
#: the bench vehicle's own product is 3 1/s x (1/6 + 0.088 s) = 0.76: its gains are kept. 1.1 left
#: a 1.45 Hz oscillation of the commanded pitch rate on the campaign's soft rate loops (gains
#: x0.6, motors x2); with the adaptive path feed-forward (app.core.path_adaptation) removing the
#: drag and mass errors the lower cable gains had cost, 0.8 flew bench 18/20 and liftoff 18/20
#: (17 and 16 at 1.1, the same 20 draws; the gain tolerance at 0.5 in both)
CABLE_LOOP_SEPARATION = 0.8
#: the smallest attitude gain flown [1/s] (below it the attitude layer lags the law by > 0.4 s)
K_R_MIN_1_S = 2.5
#: the largest law time scale flown [s] (as app.core.envelope.TIME_MAX_S)
TIME_MAX_S = 1.0
#: a fit is trusted when it explains this share of the angle's variance ...
MIN_R2 = 0.8
#: ... with a DC gain within this of 1 (what it catches: a sign or frame error, -1; a unit error,
#: 57 or 0.017; a saturated loop, far below 1. A soft P + I rate loop, gains x0.5-0.6 with slow
#: motors, overshoots and fits as a first-order gain of 1.2-1.4: at 0.3 those vehicles were
#: refused, at 0.5 they fly) ...
GAIN_TOLERANCE = 0.5
#: ... an effective lag known to this share (95 % interval's width over the value) ...
MAX_LAG_SPREAD = 0.5
#: ... and the excitation moved the attitude by at least this (peak to peak) [rad]
MIN_EXCITATION_RAD = math.radians(1.5)


@dataclass(frozen=True)
class AxisFit:
    """One axis's identified inner loop (module docstring). ``model``: ``"first-order"`` (``lag_s``
    = T) or ``"second-order"`` (``wn_rad_s``, ``zeta``); ``delay_s`` theta; ``gain`` K;
    ``effective_lag_s`` with its 95 % interval ``effective_lag_ci_s`` (lo, hi); ``r2``,
    ``rms_rad``; ``n_samples``; ``excitation_rad`` the measured angle's peak to peak;
    ``first_order_rss_ratio`` RSS(second) / RSS(first)."""

    axis: str
    model: str
    lag_s: float
    delay_s: float
    wn_rad_s: float
    zeta: float
    gain: float
    effective_lag_s: float
    effective_lag_ci_s: tuple
    r2: float
    rms_rad: float
    n_samples: int
    excitation_rad: float
    first_order_rss_ratio: float

    def problems(self) -> list[str]:
        """Why this fit is not to be trusted (empty: it is)."""
        out = []
        if not self.excitation_rad >= MIN_EXCITATION_RAD:
            out.append(f"{self.axis}: the excitation moved the attitude {math.degrees(self.excitation_rad):.2f} deg "
                       f"peak to peak (< {math.degrees(MIN_EXCITATION_RAD):.1f})")
        if not self.r2 >= MIN_R2:
            out.append(f"{self.axis}: the model explains {100 * self.r2:.0f} % of the attitude (< {100 * MIN_R2:.0f} %)")
        lo, hi = self.effective_lag_ci_s
        if not (hi - lo) <= MAX_LAG_SPREAD * self.effective_lag_s:
            out.append(f"{self.axis}: effective lag {1000 * self.effective_lag_s:.0f} ms known only to "
                       f"{1000 * lo:.0f}..{1000 * hi:.0f} ms (95 %)")
        if not abs(self.gain - 1.0) <= GAIN_TOLERANCE:
            out.append(f"{self.axis}: gain {self.gain:.2f} from rate setpoint to rate (expected 1 +- {GAIN_TOLERANCE:g}: "
                       "a sign or frame error, or a saturated rate loop)")
        return out

    def describe(self) -> str:
        lo, hi = self.effective_lag_ci_s
        m = (f"lag {1000 * self.lag_s:.0f} ms" if self.model == "first-order"
             else f"w_n {self.wn_rad_s:.1f} rad/s, zeta {self.zeta:.2f}")
        return (f"{self.axis} {self.model} ({m}, delay {1000 * self.delay_s:.0f} ms, gain {self.gain:.2f}): effective lag "
                f"{1000 * self.effective_lag_s:.0f} ms [{1000 * lo:.0f}..{1000 * hi:.0f}], R^2 {self.r2:.3f}")

    def as_dict(self) -> dict:
        return {"axis": self.axis, "model": self.model, "lag_s": self.lag_s, "delay_s": self.delay_s,
                "wn_rad_s": self.wn_rad_s, "zeta": self.zeta, "gain": self.gain,
                "effective_lag_s": self.effective_lag_s, "effective_lag_ci_s": list(self.effective_lag_ci_s),
                "r2": self.r2, "rms_rad": self.rms_rad, "n_samples": self.n_samples,
                "excitation_rad": self.excitation_rad, "second_to_first_rss": self.first_order_rss_ratio}

    def phase_lag_rad(self, w_rad_s: float) -> float:
        """The model's phase lag at ``w_rad_s`` [rad] (delay included)."""
        if self.model == "first-order":
            return math.atan(self.lag_s * w_rad_s) + self.delay_s * w_rad_s
        x = w_rad_s / self.wn_rad_s
        return math.atan2(2.0 * self.zeta * x, 1.0 - x * x) + self.delay_s * w_rad_s


# -- the discretized models --------------------------------------------------------------------
def _expm(a: np.ndarray) -> np.ndarray:
    """exp of a batch of small square matrices (..., n, n): scaling and squaring, Taylor to 14."""
    nrm = np.max(np.sum(np.abs(a), axis=-1), axis=-1)
    s = int(max(0, math.ceil(math.log2(max(float(np.max(nrm)), 1e-12))) + 1))
    a = a / (2.0 ** s)
    n = a.shape[-1]
    out = np.broadcast_to(np.eye(n), a.shape).copy()
    term = out.copy()
    for k in range(1, 15):
        term = term @ a / k
        out = out + term
    for _ in range(s):
        out = out @ out
    return out


def _augmented(first_order: bool, p1: np.ndarray, p2: np.ndarray | None, h: float):
    """Exact zero-order-hold discretization (Ad, Bd) over ``h`` of the rate model with its
    angle integrator, for each candidate: first order (p1 = T) state (w, phi); second order
    (p1 = w_n, p2 = zeta) state (w, w', phi)."""
    nc = len(p1)
    if first_order:
        n = 2
        a = np.zeros((nc, n + 1, n + 1))
        a[:, 0, 0] = -1.0 / p1
        a[:, 0, 2] = 1.0 / p1
        a[:, 1, 0] = 1.0
    else:
        if p2 is None:
            raise ValueError("_augmented: the second-order model needs p2 (the damping ratios)")
        n = 3
        a = np.zeros((nc, n + 1, n + 1))
        a[:, 0, 1] = 1.0
        a[:, 1, 0] = -p1 * p1
        a[:, 1, 1] = -2.0 * p2 * p1
        a[:, 1, 3] = p1 * p1
        a[:, 2, 0] = 1.0
    e = _expm(a * h)
    return e[:, :n, :n], e[:, :n, n], n - 1  # Ad, Bd, index of phi


def _model_angles(first_order: bool, p1, p2, u: np.ndarray, h: float) -> np.ndarray:
    """(candidates, len(u) + 1): the model angle at the grid times from rest, input ``u``
    held over each grid step."""
    ad, bd, iphi = _augmented(first_order, np.asarray(p1, float), None if p2 is None else np.asarray(p2, float), h)
    nc, n = ad.shape[0], ad.shape[1]
    x = np.zeros((nc, n))
    out = np.empty((nc, len(u) + 1))
    out[:, 0] = 0.0
    adt = np.transpose(ad, (0, 2, 1))
    for k in range(len(u)):
        x = np.einsum("ci,cij->cj", x, adt) + bd * u[k]
        out[:, k + 1] = x[:, iphi]
    return out


def _regress(phi_grid: np.ndarray, t0: float, h: float, tm: np.ndarray, ym: np.ndarray, delays: np.ndarray):
    """Least squares of ``ym ~ K phi(tm - delay) + b0 + b1 (tm - tm0)`` for every candidate
    row of ``phi_grid`` and every delay: (rss (nc, nd), gain (nc, nd))."""
    nc, ng = phi_grid.shape
    tau = (tm[None, :] - delays[:, None] - t0) / h  # (nd, nm) fractional grid index
    i0 = np.clip(np.floor(tau).astype(int), 0, ng - 2)
    f = np.clip(tau - i0, 0.0, 1.0)
    m = phi_grid[:, i0] * (1.0 - f) + phi_grid[:, i0 + 1] * f  # (nc, nd, nm)
    tt = tm - tm[0]
    n = float(len(tm))
    s1, st, stt = n, float(tt.sum()), float((tt * tt).sum())
    sy, syt, syy = float(ym.sum()), float((ym * tt).sum()), float((ym * ym).sum())
    smm = np.einsum("cdm,cdm->cd", m, m)
    sm = m.sum(axis=2)
    smt = m @ tt
    smy = m @ ym
    g = np.empty(smm.shape + (3, 3))
    g[..., 0, 0], g[..., 0, 1], g[..., 0, 2] = smm, sm, smt
    g[..., 1, 0], g[..., 1, 1], g[..., 1, 2] = sm, s1, st
    g[..., 2, 0], g[..., 2, 1], g[..., 2, 2] = smt, st, stt
    rhs = np.stack([smy, np.full_like(smy, sy), np.full_like(smy, syt)], axis=-1)
    g = g + np.eye(3) * 1e-12 * (1.0 + np.abs(g).max())
    beta = np.linalg.solve(g, rhs[..., None])[..., 0]
    rss = syy - np.sum(beta * rhs, axis=-1)
    return np.maximum(rss, 0.0), beta[..., 0]


def _residuals(phi_grid_row, t0, h, tm, ym, delay):
    rss, gain = _regress(phi_grid_row[None, :], t0, h, tm, ym, np.array([delay]))
    tau = (tm - delay - t0) / h
    i0 = np.clip(np.floor(tau).astype(int), 0, len(phi_grid_row) - 2)
    f = np.clip(tau - i0, 0.0, 1.0)
    m = phi_grid_row[i0] * (1.0 - f) + phi_grid_row[i0 + 1] * f
    tt = tm - tm[0]
    x = np.stack([m, np.ones_like(m), tt], axis=1)
    beta, *_ = np.linalg.lstsq(x, ym, rcond=None)
    return ym - x @ beta


def _n_eff(res: np.ndarray) -> float:
    """Sample count reduced by the residuals' lag-one autocorrelation."""
    r = res - res.mean()
    den = float(r @ r)
    rho = float(r[:-1] @ r[1:]) / den if den > 0 else 0.0
    rho = min(max(rho, 0.0), 0.99)
    return max(len(res) * (1.0 - rho) / (1.0 + rho), 2.0)


def _search(first_order: bool, u, h, t0, tm, ym):
    """Coarse grid, then a refined grid around the best: (rss grid, p1, p2, delays, gains, best idx)."""
    delays = np.arange(0.0, DELAY_MAX_S + 1e-12, DELAY_STEP_S)
    if first_order:
        p1 = np.array(T_GRID_S)
        p2 = None
    else:
        w, z = np.meshgrid(np.array(WN_GRID_RAD_S), np.array(ZETA_GRID), indexing="ij")
        p1, p2 = w.ravel(), z.ravel()
    phi = _model_angles(first_order, p1, p2, u, h)
    pick = np.unique(np.linspace(0, len(tm) - 1, min(len(tm), COARSE_SAMPLES)).astype(int))
    rss, gain = _regress(phi, t0, h, tm[pick], ym[pick], delays)
    ic, idl = (int(k) for k in np.unravel_index(int(np.argmin(rss)), rss.shape))
    # refine: around the best candidate and delay
    d_best = delays[idl]
    delays_f = np.unique(np.clip(np.arange(d_best - 3 * DELAY_STEP_S, d_best + 3 * DELAY_STEP_S + 1e-12,
                                           DELAY_STEP_S / 4), 0.0, DELAY_MAX_S))
    if first_order:
        g = np.array(T_GRID_S)
        lo, hi = g[max(ic - 1, 0)], g[min(ic + 1, len(g) - 1)]
        p1f = np.geomspace(lo, hi, 13)
        p2f = None
    else:
        wg, zg = np.array(WN_GRID_RAD_S), np.array(ZETA_GRID)
        iw, iz = divmod(int(ic), len(zg))
        wl, wh = wg[max(iw - 1, 0)], wg[min(iw + 1, len(wg) - 1)]
        zl, zh = zg[max(iz - 1, 0)], zg[min(iz + 1, len(zg) - 1)]
        w, z = np.meshgrid(np.geomspace(wl, wh, 5), np.linspace(zl, zh, 5), indexing="ij")
        p1f, p2f = w.ravel(), z.ravel()
    phi_f = _model_angles(first_order, p1f, p2f, u, h)
    rss_f, gain_f = _regress(phi_f, t0, h, tm, ym, delays_f)
    return rss_f, p1f, p2f, delays_f, gain_f, phi_f


def resample_zoh(t_sp: np.ndarray, u_sp: np.ndarray, t_start: float, t_end: float, h: float) -> np.ndarray:
    """The setpoint held from each of its times to the next, averaged over each grid step
    [t_start + k h, t_start + (k + 1) h) (exact for a zero-order hold)."""
    edges = t_start + h * np.arange(int(round((t_end - t_start) / h)) + 1)
    # integral of the held setpoint up to each edge
    seg = np.diff(t_sp)
    cum = np.concatenate([[0.0], np.cumsum(u_sp[:-1] * seg)])
    idx = np.clip(np.searchsorted(t_sp, edges, side="right") - 1, 0, len(t_sp) - 1)
    integ = cum[idx] + u_sp[idx] * (edges - t_sp[idx])
    integ = np.where(edges < t_sp[0], 0.0, integ)
    return np.diff(integ) / h


def fit_axis(axis: str, t_sp, u_sp, t_meas, phi_meas, h: float = 0.004) -> AxisFit:
    """Fit one axis (module docstring). ``t_sp``, ``u_sp``: the rate setpoints [s, rad/s] (held
    until the next); ``t_meas``, ``phi_meas``: the measured angle about the same body axis
    [s, rad] (capture times, on the setpoints' clock). ValueError when there is too little data.
    The same as :class:`AxisFitJob` run to its end."""
    job = AxisFitJob(axis, t_sp, u_sp, t_meas, phi_meas, h)
    while (fit := job.step()) is None:
        pass
    return fit


class AxisFitJob:
    """:func:`fit_axis` in three steps (each :meth:`step` a part of the work: the first-order
    search, the second-order search, the choice), so a control loop can spread it over ticks.
    Validation errors (ValueError) are raised at construction."""

    def __init__(self, axis: str, t_sp, u_sp, t_meas, phi_meas, h: float = 0.004):
        t_sp, u_sp = np.asarray(t_sp, float), np.asarray(u_sp, float)
        tm, ym = np.asarray(t_meas, float), np.asarray(phi_meas, float)
        if len(t_sp) < 10 or len(tm) < 20:
            raise ValueError(f"inner-loop fit {axis}: {len(t_sp)} setpoints and {len(tm)} attitude samples "
                             "(need 10 and 20)")
        if not (np.all(np.isfinite(t_sp)) and np.all(np.isfinite(u_sp)) and np.all(np.isfinite(tm))
                and np.all(np.isfinite(ym))):
            raise ValueError(f"inner-loop fit {axis}: non-finite samples")
        if np.any(np.diff(t_sp) <= 0) or np.any(np.diff(tm) <= 0):
            raise ValueError(f"inner-loop fit {axis}: times must increase")
        # the measurements the model can explain: from DELAY_MAX_S after the first setpoint on
        keep = (tm >= t_sp[0] + DELAY_MAX_S) & (tm <= t_sp[-1])
        tm, ym = tm[keep], ym[keep]
        if len(tm) < 20:
            raise ValueError(f"inner-loop fit {axis}: {len(tm)} attitude samples inside the setpoints' span (need 20)")
        self.axis, self.h, self.tm, self.ym = axis, float(h), tm, ym
        self.t0 = float(t_sp[0])
        self.u = resample_zoh(t_sp, u_sp, self.t0, float(t_sp[-1]), self.h)
        self.fits: dict = {}
        self.result: AxisFit | None = None

    def step(self) -> AxisFit | None:
        """Do the next part; the fit once done (then :attr:`result`), else None."""
        if self.result is not None:
            return self.result
        for first in (True, False):
            if first not in self.fits:
                self.fits[first] = self._model(first)
                return None
        self.result = self._choose()
        return self.result

    def _model(self, first: bool) -> dict:
        h, t0, tm, ym = self.h, self.t0, self.tm, self.ym
        rss, p1, p2, delays, gain, phi = _search(first, self.u, h, t0, tm, ym)
        ic, idl = np.unravel_index(int(np.argmin(rss)), rss.shape)
        res = _residuals(phi[ic], t0, h, tm, ym, delays[idl])
        neff = _n_eff(res)
        rmin = float(rss[ic, idl])
        inside = rss <= rmin * (1.0 + 3.84 / neff) + 1e-300
        if first:
            eff = p1[:, None] + delays[None, :]
        else:
            eff = 2.0 * p2[:, None] / p1[:, None] + delays[None, :]
        return dict(rss=rmin, p1=float(p1[ic]), p2=None if p2 is None else float(p2[ic]),
                    delay=float(delays[idl]), gain=float(gain[ic, idl]), eff=float(eff[ic, idl]),
                    ci=(float(eff[inside].min()), float(eff[inside].max())))

    def _choose(self) -> AxisFit:
        ym = self.ym
        syy = float(np.sum((ym - ym.mean()) ** 2))
        f1, f2 = self.fits[True], self.fits[False]
        ratio = f2["rss"] / f1["rss"] if f1["rss"] > 0 else 1.0
        use = f2 if ratio <= SECOND_ORDER_GAIN else f1
        second = use is f2
        r2 = 1.0 - use["rss"] / syy if syy > 0 else 0.0
        return AxisFit(axis=self.axis, model="second-order" if second else "first-order",
                       lag_s=math.nan if second else use["p1"], delay_s=use["delay"],
                       wn_rad_s=use["p1"] if second else math.nan, zeta=use["p2"] if second else math.nan,
                       gain=use["gain"], effective_lag_s=use["eff"], effective_lag_ci_s=use["ci"], r2=float(r2),
                       rms_rad=float(math.sqrt(use["rss"] / len(self.tm))), n_samples=int(len(self.tm)),
                       excitation_rad=float(ym.max() - ym.min()), first_order_rss_ratio=float(ratio))


# -- the law fitted to the inner loop -----------------------------------------------------------
@dataclass(frozen=True)
class InnerLoopLaw:
    """What :func:`fit_inner_loop_law` chose: ``ok`` (a safe fit exists), the attitude gain
    ``k_rp_1_s``, the law's time scale ``time_s`` (at least the preflight's), the rate lag for
    the attitude prediction ``rate_lag_s``, the attitude loop's phase margin ``phase_margin_deg``
    at its crossover ``crossover_rad_s``, the time scale the separation needs ``time_needed_s``,
    ``cable_scale`` (the factor on the law's cable-direction gains k_th and k_om, <= 1) and
    ``reason`` (the refusal, or how the fit was made)."""

    ok: bool
    k_rp_1_s: float
    time_s: float
    rate_lag_s: float
    phase_margin_deg: float
    crossover_rad_s: float
    time_needed_s: float
    reason: str
    cable_scale: float = 1.0

    @property
    def delay_margin_s(self) -> float:
        """The further pure delay the attitude loop tolerates at its crossover [s]: PM / w_c."""
        return math.radians(self.phase_margin_deg) / self.crossover_rad_s if self.crossover_rad_s > 0 else math.nan

    def as_dict(self) -> dict:
        return {"ok": self.ok, "k_roll_pitch_1_s": self.k_rp_1_s, "law_time_s": self.time_s,
                "rate_lag_s": self.rate_lag_s, "phase_margin_deg": self.phase_margin_deg,
                "crossover_rad_s": self.crossover_rad_s, "delay_margin_s": self.delay_margin_s,
                "law_time_needed_s": self.time_needed_s, "cable_scale": self.cable_scale,
                "reason": self.reason}


def attitude_loop_margin(fits, k: float) -> tuple[float, float]:
    """(phase margin [deg], crossover [rad/s]) of the attitude layer's loop ``k G(s) / s`` on the
    worst of ``fits`` (|G| taken as 1 up to the crossover: the crossover is k)."""
    pm = min(90.0 - math.degrees(f.phase_lag_rad(k)) for f in fits)
    return pm, k


def fit_inner_loop_law(fits, k_rp_1_s: float, time_s: float, phase_margin_deg: float = PHASE_MARGIN_DEG,
                       separation: float = TIME_SCALE_SEPARATION, k_min_1_s: float = K_R_MIN_1_S,
                       time_max_s: float = TIME_MAX_S, k_om_1_s: float | None = None,
                       cable_separation: float = CABLE_LOOP_SEPARATION) -> InnerLoopLaw:
    """The attitude gain and the law's time scale for the identified inner loop (``fits``: the
    roll and pitch :class:`AxisFit`): the configured ``k_rp_1_s`` lowered until the attitude loop
    keeps ``phase_margin_deg`` (docs/design.md), the law's ``time_s`` raised to ``separation``
    times the attitude loop's closed-loop lag ``1/k + lag_eff`` (the worst axis's upper 95 %
    bound), and, given the law's cable-direction gain ``k_om_1_s``, the cable gains k_th and k_om
    scaled down together (``cable_scale``) until ``k_om (1/k + lag_eff) <= cable_separation``. Not ok
    (no safe fit) when the gain would go below ``k_min_1_s`` or the time scale above
    ``time_max_s`` (within those two the cable scale is at least 0.37 for FLIGHT_GAINS)."""
    fits = list(fits)
    lag = max(f.effective_lag_ci_s[1] for f in fits)
    lag_pred = max(f.effective_lag_s for f in fits)
    k = float(k_rp_1_s)
    pm, wc = attitude_loop_margin(fits, k)
    if pm < phase_margin_deg:
        lo, hi = 0.0, k  # the margin falls with k: bisect the largest k that keeps it
        for _ in range(50):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if attitude_loop_margin(fits, mid)[0] >= phase_margin_deg else (lo, mid)
        k = lo
        pm, wc = attitude_loop_margin(fits, k)
    closed = 1.0 / k + lag if k > 0 else math.inf
    need = separation * closed
    tau = max(float(time_s), need)
    cable = 1.0 if k_om_1_s is None else min(1.0, cable_separation / (float(k_om_1_s) * closed))
    fig = f"rate loop effective lag {1000 * lag_pred:.0f} ms (<= {1000 * lag:.0f} ms at 95 %)"
    if k < k_min_1_s:
        why = (f"{fig}: the attitude layer keeps {phase_margin_deg:g} deg of phase margin only with k_R <= "
               f"{k:.2f} 1/s (the law needs >= {k_min_1_s:g} 1/s): no safe fit, not lifting the load")
        return InnerLoopLaw(False, k, tau, lag_pred, pm, wc, need, why, cable)
    if need > time_max_s:
        why = (f"{fig}, k_R {k:.2f} 1/s: the law needs tau >= {separation:g} x (1/k_R + lag) = {need:.3f} s, "
               f"beyond {time_max_s:g} s: no safe fit, not lifting the load")
        return InnerLoopLaw(False, k, tau, lag_pred, pm, wc, need, why, cable)
    how = (f"{fig}: k_R {k:.2f} 1/s (phase margin {pm:.0f} deg at {wc:.1f} rad/s, delay margin "
           f"{1000 * math.radians(pm) / wc:.0f} ms), law tau {tau:.3f} s (needs >= {need:.3f} s = {separation:g} x "
           f"(1/k_R + lag))")
    if k_om_1_s is not None:
        how += (f", cable gains x{cable:.2f}" + ("" if cable < 1.0 else " (unchanged)")
                + f" (k_om (1/k_R + lag) <= {cable_separation:g})")
    return InnerLoopLaw(True, k, tau, lag_pred, pm, wc, need, how, cable)
