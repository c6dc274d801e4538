"""Hover-thrust measurement (pure, no I/O, no clock): how much force the vehicle really makes
against what the configured thrust model says, measured in flight from motion capture, as
PX4's ``mc_hover_thrust_estimator`` measures its hover throttle, here in this project's force
terms.

With the cable slack (or no load) only the thrust, the weight and the drag act vertically on
the vehicle, so (world z up)::

    M (a_z + g) + c_V V_z = k F_model(u) cos(tilt)

M the configured vehicle mass [kg], a_z and V_z the mocap filter's vertical acceleration
[m/s^2] and velocity [m/s] (``StateEstimate.vehicle_acc_m_s2``, ``vehicle_vel_meas_m_s``),
c_V the configured linear drag [N s/m], F_model(u) the configured thrust model's force [N] at
the normalized thrust u in force while the sample was taken, tilt the angle of the body z
axis from vertical (the mocap attitude: ``cos(tilt) = 1 - 2 (x^2 + y^2)``), and k the ratio
measured: the force the vehicle makes over the force the model says. k is measured against
M, so a wrong mass and a wrong thrust curve look the same; both are what the flight code
must correct, and flying the model scaled by k (``thrust_max_n * k``) makes the commanded
acceleration whichever of the two is wrong.

Estimator: a scalar Kalman filter (recursive least squares) of k with its own variance P on
``y = M (a_z + g) + c_V V_z``, ``x = F_model(u) cos(tilt)``::

    P- = P exp(dt / tau)                     (forgetting; tau = inf: none, the default)
    K  = P- x / (x^2 P- + R),   k <- k + K (y - k x),   P <- (1 - K x) P-
    R  = (M sigma_a)^2 max(1, tau_c / dt)

sigma_a the acceleration error of one sample, the larger of ``acc_noise_m_s2`` and the rms of
the recent residuals ``(y - k x) / M`` (an exponential average over ``noise_window_s``), and
``tau_c`` (``noise_corr_s``) the error's correlation time: the mocap filter's acceleration is
smooth, so samples closer than tau_c are not independent and each counts for dt / tau_c of one.
The stated variance P is then honest for the samples' real spread.

Samples are rejected (not counted) on the ground or near the floor (less than
``min_height_m`` above where the vehicle started), at low thrust (``x`` below
``min_thrust_frac`` of M g), tilted more than ``max_tilt_rad``, with ``|a_z|`` above
``max_acc_m_s2`` (transients, where the filter's lag and the motors' lag matter most), and,
once ``min_time_s`` of samples are in, when the innovation is beyond ``gate_sigma`` standard
deviations.

Converged (:attr:`HoverThrustEstimator.converged`): samples accepted over at least
``min_time_s`` (1 s) and the standard deviation of k at most ``converged_std`` (1 %): then the
flight code compares k with the model (:meth:`HoverThrustEstimator.check`, tolerance
``FlightConfig.hover_thrust_tolerance_frac``). Usable (:attr:`HoverThrustEstimator.usable`):
samples over ``use_time_s`` and std(k) <= ``use_std``: the flight code flies the running
estimate from then on, so that a gross error (a 30 % heavier configured mass: 30 % too much
thrust) is corrected within the first few centimetres of the climb instead of over the
cascade's integral time (which let the vehicle overshoot by 0.3 m and lift the load).

The acceleration must be the measured one: the slung-load flight computer gives the mocap
filters no model acceleration until the check is decided (a model input pulls the filter's
acceleration towards the model being checked: +48 % read for a +30 % mass error).

Measured (simulated time, default mocap, the running estimate flown): the bare example
(hover-bare) decides within 2-4 s of take-off with k within 2 % of the plant's (thrust_scale
0.9, 0.7, 1.3: 1.117 / 1.437 / 0.755 for 1.111 / 1.429 / 0.769); offline, on the same flights
without flying it, within 0.4 %.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from app.core.params import ThrustModelParams
from app.core.thrust_model import thrust_force_n, thrust_norm
from app.core.validation import check_number

#: default tolerance of the measured k against the configured model (FlightConfig.hover_thrust_tolerance_frac):
#: a vehicle 15 % heavier than configured on a thrust curve 15 % weaker than its calibration
#: hovers at k = 1.15/0.85 = 1.35 (1.38 with b = 0.25 N): the flight code measures it and flies
#: it; beyond 40 % the configuration is wrong, not the vehicle
HOVER_THRUST_TOLERANCE_FRAC = 0.4


@dataclass(frozen=True)
class HoverThrustParams:
    """Tuning of :class:`HoverThrustEstimator` (module docstring). Units in the names."""

    k0: float = 1.0
    k0_std: float = 0.5
    acc_noise_m_s2: float = 0.3
    noise_corr_s: float = 0.1
    noise_window_s: float = 1.0
    min_height_m: float = 0.05
    min_thrust_frac: float = 0.3
    max_tilt_rad: float = math.radians(25.0)
    max_acc_m_s2: float = 3.0
    gate_sigma: float = 5.0
    min_time_s: float = 1.0
    converged_std: float = 0.01
    use_time_s: float = 0.04
    use_std: float = 0.1
    #: forgetting time constant once converged [s] (math.inf: none; the bare flight tracks
    #: the battery's sag with a finite one)
    tracking_tau_s: float = math.inf

    def __post_init__(self) -> None:
        for k in self.__dataclass_fields__:
            v = getattr(self, k)
            if k == "tracking_tau_s" and v == math.inf:
                continue
            check_number(f"HoverThrustParams.{k}", v, lo=0.0, lo_open=k in ("k0", "k0_std", "noise_corr_s",
                                                                           "noise_window_s", "converged_std",
                                                                           "tracking_tau_s", "acc_noise_m_s2"))


class HoverThrustEstimator:
    """The scalar estimate of k (module docstring). Feed :meth:`update` once per control step
    while the cable is slack (or there is no load); read :attr:`k`, :attr:`std`,
    :attr:`converged`, :meth:`check`."""

    def __init__(self, vehicle_mass_kg: float, gravity_m_s2: float, thrust_model: ThrustModelParams,
                 drag_n_s_m: float = 0.0, params: HoverThrustParams | None = None):
        check_number("HoverThrustEstimator.vehicle_mass_kg", vehicle_mass_kg, lo=0.0)
        check_number("HoverThrustEstimator.gravity_m_s2", gravity_m_s2, lo=0.0)
        check_number("HoverThrustEstimator.drag_n_s_m", drag_n_s_m, lo=0.0, lo_open=False)
        self.M, self.g, self.c = float(vehicle_mass_kg), float(gravity_m_s2), float(drag_n_s_m)
        self.model = thrust_model
        self.p = p = params or HoverThrustParams()
        self.k = float(p.k0)
        self.P = float(p.k0_std) ** 2
        #: the vehicle's height standing on the floor [m] (:meth:`set_ground_height`; None: the
        #: first sample's height)
        self.z0_m: float | None = None
        self._t_last: float | None = None  # time of the last accepted sample
        self._t_first: float | None = None
        self.accepted = 0
        self.rejected = 0
        self.accepted_time_s = 0.0  # time covered by accepted samples (gaps over 0.1 s not counted)
        self._res2 = p.acc_noise_m_s2 ** 2  # exponential mean of the residual^2 / M^2 [m^2/s^4]
        self.converged_at_s: float | None = None
        self.tracking = False
        #: the highest the vehicle has been above its ground height while airborne [m]
        self.max_rise_m = 0.0
        #: the largest force the configured model gives for a thrust sent while airborne [N]
        self.max_model_force_n = 0.0

    # ------------------------------------------------------------------------------------
    @property
    def std(self) -> float:
        """Standard deviation of k."""
        return math.sqrt(max(self.P, 0.0))

    @property
    def converged(self) -> bool:
        """Samples over at least ``min_time_s`` and std(k) <= ``converged_std``."""
        return self.accepted_time_s >= self.p.min_time_s and self.std <= self.p.converged_std

    @property
    def usable(self) -> bool:
        """Good enough to fly before the check is decided: samples over ``use_time_s`` and
        std(k) <= ``use_std`` (the take-off's transient is then flown on it)."""
        return self.accepted_time_s >= self.p.use_time_s and self.std <= self.p.use_std

    def set_ground_height(self, z_m: float) -> None:
        """The vehicle's height standing on the floor [m] (samples count from ``min_height_m`` above it)."""
        if math.isfinite(z_m):
            self.z0_m = float(z_m)

    def start_tracking(self) -> None:
        """From now on forget old samples with ``tracking_tau_s`` (a slowly changing k)."""
        self.tracking = True

    def noise_m_s2(self) -> float:
        """The acceleration error of one sample used in R [m/s^2]."""
        return max(self.p.acc_noise_m_s2, math.sqrt(self._res2))

    # ------------------------------------------------------------------------------------
    def update(self, t_s: float, thrust_norm_sent: float, q_wxyz, vehicle_z_m: float, vel_z_m_s: float,
               acc_z_m_s2: float, airborne: bool = True) -> bool:
        """One sample: ``thrust_norm_sent`` the normalized thrust in force (the last one sent),
        ``q_wxyz`` the mocap attitude (body FLU -> world), the vehicle's height [m], vertical
        velocity [m/s] and acceleration [m/s^2] from the mocap filter. Returns True when the
        sample was used (module docstring: what is rejected)."""
        p = self.p
        vals = (t_s, thrust_norm_sent, vehicle_z_m, vel_z_m_s, acc_z_m_s2)
        if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in vals):
            self.rejected += 1
            return False
        if self.z0_m is None:
            self.z0_m = float(vehicle_z_m)
        w, x, y, z = (float(v) for v in q_wxyz)
        n2 = w * w + x * x + y * y + z * z
        if not (n2 > 0.0 and math.isfinite(n2)):
            self.rejected += 1
            return False
        cos_tilt = 1.0 - 2.0 * (x * x + y * y) / n2
        F = thrust_force_n(thrust_norm_sent, self.model)
        if airborne:
            self.max_rise_m = max(self.max_rise_m, vehicle_z_m - self.z0_m)
            self.max_model_force_n = max(self.max_model_force_n, F)
        xr = F * cos_tilt
        yr = self.M * (acc_z_m_s2 + self.g) + self.c * vel_z_m_s
        ok = (airborne and vehicle_z_m - self.z0_m >= p.min_height_m and cos_tilt >= math.cos(p.max_tilt_rad)
              and xr >= p.min_thrust_frac * self.M * self.g and abs(acc_z_m_s2) <= p.max_acc_m_s2)
        dt = 0.0 if self._t_last is None else t_s - self._t_last
        if ok and self._t_last is not None and not dt > 0.0:
            ok = False  # not newer than the last sample
        if not ok:
            self.rejected += 1
            return False
        dt_eff = min(dt, 0.1) if self._t_last is not None else 0.0
        sig = self.noise_m_s2()
        R = (self.M * sig) ** 2 * max(1.0, p.noise_corr_s / max(dt_eff, 1e-6))
        P = self.P
        if self.tracking and math.isfinite(p.tracking_tau_s) and dt_eff > 0.0:
            P *= math.exp(dt_eff / p.tracking_tau_s)
        innov = yr - self.k * xr
        S = xr * xr * P + R
        if self.accepted_time_s >= p.min_time_s and innov * innov > (p.gate_sigma ** 2) * S:
            self.rejected += 1
            return False
        K = P * xr / S
        self.k += K * innov
        self.P = (1.0 - K * xr) * P
        res = (yr - self.k * xr) / self.M
        a = min(1.0, dt_eff / p.noise_window_s) if dt_eff > 0.0 else 0.0
        self._res2 += a * (res * res - self._res2)
        self._t_last = t_s
        if self._t_first is None:
            self._t_first = t_s
        self.accepted += 1
        self.accepted_time_s += dt_eff
        if self.converged_at_s is None and self.converged:
            self.converged_at_s = t_s
        return True

    # ------------------------------------------------------------------------------------
    def scaled_model(self, k: float | None = None) -> ThrustModelParams:
        """The configured model scaled by k (the measured one by default): what to fly."""
        k = self.k if k is None else k
        return ThrustModelParams(thrust_max_n=self.model.thrust_max_n * k, curve_factor=self.model.curve_factor)

    def hover_figures(self) -> dict:
        """The comparison's figures: the configured model's hover throttle u_c (where it gives
        M g), the force the vehicle makes there (k M g, the measured hover thrust), and the
        throttle the vehicle really hovers at (M g / k through the model)."""
        W = self.M * self.g
        u_c = thrust_norm(W, self.model)
        return {"thrust_scale": self.k, "thrust_scale_std": self.std, "hover_thrust_n": self.k * thrust_force_n(u_c, self.model),
                "model_hover_thrust_n": thrust_force_n(u_c, self.model), "configured_hover_norm": u_c,
                "hover_thrust_norm": thrust_norm(W / self.k, self.model) if self.k > 0 else math.nan,
                "samples": self.accepted, "rejected": self.rejected, "time_s": self.accepted_time_s}

    def describe(self) -> str:
        """One line with both figures."""
        f = self.hover_figures()
        return (f"measured hover thrust {f['hover_thrust_n']:.1f} N at u = {f['configured_hover_norm']:.2f}, "
                f"configured model gives {f['model_hover_thrust_n']:.1f} N ({100.0 * (self.k - 1.0):+.0f} %; "
                f"the vehicle hovers at u = {f['hover_thrust_norm']:.2f}; k = {self.k:.3f} +- {self.std:.3f})")

    def not_measured(self, timeout_s: float, since: str = "", tolerance_frac: float | None = None) -> str:
        """Why the check could not be decided within ``timeout_s`` (``since`` what: text) (for the
        refusal): the samples and k when there are any; a vehicle that did not rise
        ``min_height_m`` from the floor, with the most force the configured model gives for what
        was sent (a vehicle that stays down at ``r`` times its modelled weight makes about ``1/r``
        of what the model says or less, k <= 1/r: beyond ``tolerance_frac`` when 1/r < 1 - it)."""
        why = f"hover thrust not measured within {timeout_s:g} s{since}"
        if self.accepted:
            why += f" ({self.accepted} samples over {self.accepted_time_s:.2f} s; k = {self.k:.3f} +- {self.std:.3f})"
        if self.max_rise_m < self.p.min_height_m:
            why += f": the vehicle rose only {self.max_rise_m:.3f} m from where it stood"
            r = self.max_model_force_n / (self.M * self.g)
            if r > 0.0:
                k_max = 1.0 / r
                tol = math.nan if tolerance_frac is None else float(tolerance_frac)
                beyond = k_max < 1.0 - tol  # (NaN: no tolerance given, not said)
                why += (f" with up to {r:.2f} times the force the configured model gives for its weight sent: it "
                        f"makes about {k_max:.2f} of what the model says or less (k <= {k_max:.2f}"
                        + (f", beyond the {100.0 * tol:.0f} % tolerance)" if beyond else ")"))
            why += (": the configured model gives more force than the vehicle makes (or the mass is set too low): "
                    "check [flight] vehicle_mass_kg and the thrust curve")
        return why

    def check(self, tolerance_frac: float) -> str | None:
        """Why the measured k forbids going on (|k - 1| beyond ``tolerance_frac``), or None."""
        if abs(self.k - 1.0) <= tolerance_frac:
            return None
        return (f"{self.describe()}: beyond the {100.0 * tolerance_frac:.0f} % tolerance: "
                "check [flight] vehicle_mass_kg and the thrust curve")
