"""Validated parameters of the slung-load system, its controller and the vehicle (SI units).

Every class is a frozen dataclass checked in ``__post_init__``: a bad value raises
``ValueError`` naming the field. Defaults are the paper's Sec. VII constants
(the paper's Sec. VII) unless said otherwise.

Public API
----------
* :class:`SystemParams` -- quadrotor mass M, load mass m, cable length d, gravity g.
* :class:`BacksteppingGains` -- v_th, k_th, v_om, k_om (ECC 2016 law) and k_di (the gain k of
  the bounded double-integrator law (18)).
* :class:`EstimatorParams` -- k_b, b_max, eps, delta, n of the Cai projection.
* :class:`VehicleLimits` -- thrust range [N], tilt limit [rad], body-rate limit [rad/s].
* :class:`ThrustModelParams` -- PX4 ``THR_MDL_FAC`` thrust curve (see :mod:`app.core.thrust_model`).
* :class:`AttitudeGains` -- proportional attitude gains [1/s] of the attitude layer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from app.core.validation import check_number


_check = check_number

#: Standard gravity [m/s^2] of the project's models (the default of SystemParams.gravity_m_s2).
G_M_S2 = 9.81
#: the longest capture -> available delay (and its jitter) of a motion-capture stream taken from
#: a file [s]: far beyond a real system's (QTM: 6-7 ms), below the estimator's 0.5 s limit on a
#: frame's age; a value typed in milliseconds is caught by it
MAX_MOCAP_LATENCY_S = 0.2


@dataclass(frozen=True)
class SystemParams:
    """Physical constants of the quadrotor-load system (seed Sec. III / VII).

    vehicle_mass_kg: quadrotor mass M [kg]; load_mass_kg: point-mass load m [kg];
    cable_length_m: cable length d [m]; gravity_m_s2: g [m/s^2] along world -z.
    """

    vehicle_mass_kg: float = 1.442
    load_mass_kg: float = 0.144
    cable_length_m: float = 0.5
    gravity_m_s2: float = G_M_S2

    def __post_init__(self) -> None:
        _check("vehicle_mass_kg", self.vehicle_mass_kg, lo=0.0)
        _check("load_mass_kg", self.load_mass_kg, lo=0.0)
        _check("cable_length_m", self.cable_length_m, lo=0.0)
        _check("gravity_m_s2", self.gravity_m_s2, lo=0.0)

    @property
    def total_mass_kg(self) -> float:
        """M + m [kg]."""
        return self.vehicle_mass_kg + self.load_mass_kg

    @property
    def hover_thrust_n(self) -> float:
        """(M + m) g [N]: thrust that holds the system at rest."""
        return self.total_mass_kg * self.gravity_m_s2


@dataclass(frozen=True)
class BacksteppingGains:
    """Gains of the cable-direction backstepping (the ECC 2016 law) and of law (18).

    v_th, v_om: weights of the direction and angular-velocity terms in V (dimensionless);
    k_th [1/s], k_om [1/s]: convergence gains; k_di: gain k of the double-integrator law (18).
    di_length_m L [m], di_time_s tau [s]: length and time scales of law (18),
    u(p, v) = (L/tau^2) ubar(p/L, v tau/L) (:mod:`app.core.double_integrator`): small-error
    natural frequency 0.65/tau rad/s, |u| <= 1.380 L/tau^2 per axis. L = tau = 1 is the paper.
    """

    v_th: float = 50.0
    k_th: float = 1.0
    v_om: float = 50.0
    k_om: float = 1.0
    k_di: float = 1.0
    di_length_m: float = 1.0
    di_time_s: float = 1.0

    def __post_init__(self) -> None:
        for name in ("v_th", "k_th", "v_om", "k_om", "k_di", "di_length_m", "di_time_s"):
            _check(name, getattr(self, name), lo=0.0)

    @property
    def u_bound_m_s2(self) -> float:
        """Bound on |u| per axis of the scaled law (18) [m/s^2]: 1.380 L/tau^2 at k_di = 1
        (:func:`app.core.double_integrator.u_bound_m_s2`)."""
        from app.core.double_integrator import u_bound_m_s2

        return u_bound_m_s2(self.di_length_m, self.di_time_s, self.k_di)


@dataclass(frozen=True)
class EstimatorParams:
    """Thrust-disturbance estimator with the Cai projection (the paper's Sec. VI).

    k_b: adaptation gain [N^2 per unit of V per s]; b_max_n: prior bound on |b| [N];
    eps_n: projection margin [N] (|b_hat| <= b_max_n + eps_n); delta: smoothing constant;
    n: integer order of the projection (>= 1).
    """

    k_b: float = 5.0
    b_max_n: float = 0.25
    eps_n: float = 0.3
    delta: float = 0.01
    n: int = 1

    def __post_init__(self) -> None:
        _check("k_b", self.k_b, lo=0.0, lo_open=False)
        _check("b_max_n", self.b_max_n, lo=0.0)
        _check("eps_n", self.eps_n, lo=0.0)
        _check("delta", self.delta, lo=0.0)
        if isinstance(self.n, bool) or not isinstance(self.n, int) or self.n < 1:
            raise ValueError(f"n must be an integer >= 1, got {self.n!r}")

    @property
    def bound_n(self) -> float:
        """b_max + eps [N]: the projection keeps |b_hat| at or under this."""
        return self.b_max_n + self.eps_n


@dataclass(frozen=True)
class VehicleLimits:
    """What the vehicle can do: thrust range [N], tilt of the thrust axis from vertical [rad],
    body-rate magnitude per axis [rad/s]. Defaults suit the paper's 1.442 kg quadrotor with a
    0.144 kg load (hover thrust 15.6 N)."""

    thrust_min_n: float = 2.0
    thrust_max_n: float = 30.0
    tilt_max_rad: float = math.radians(35.0)
    rate_max_rad_s: float = math.radians(220.0)

    def __post_init__(self) -> None:
        _check("thrust_min_n", self.thrust_min_n, lo=0.0, lo_open=False)
        _check("thrust_max_n", self.thrust_max_n, lo=0.0)
        if not self.thrust_max_n > self.thrust_min_n:
            raise ValueError(
                f"thrust_max_n ({self.thrust_max_n}) must exceed thrust_min_n ({self.thrust_min_n})")
        _check("tilt_max_rad", self.tilt_max_rad, lo=0.0, hi=math.pi / 2, hi_open=True)
        _check("rate_max_rad_s", self.rate_max_rad_s, lo=0.0)


@dataclass(frozen=True)
class ThrustModelParams:
    """PX4 thrust curve (parameter ``THR_MDL_FAC``): force = thrust_max_n * (f u^2 + (1-f) u),
    u in [0, 1] the normalized thrust, f = curve_factor in [0, 1]. Build it from a measured
    hover throttle with :func:`app.core.thrust_model.from_hover_throttle`."""

    thrust_max_n: float = 32.0
    curve_factor: float = 0.0

    def __post_init__(self) -> None:
        _check("thrust_max_n", self.thrust_max_n, lo=0.0)
        _check("curve_factor", self.curve_factor, lo=0.0, hi=1.0, lo_open=False)


@dataclass(frozen=True)
class AttitudeGains:
    """Attitude layer gains (docs/design.md "The controller and the paper reproduction"): body-rate command =
    feed-forward + k * attitude error, per FLU body axis. k_roll_pitch_1_s, k_yaw_1_s in [1/s];
    rdot_filter_tau_s: time constant [s] of the low-pass filter on the finite-difference rate of r
    used as feed-forward by the stateful flight controller (0 = no filter)."""

    k_roll_pitch_1_s: float = 6.0
    k_yaw_1_s: float = 2.8
    rdot_filter_tau_s: float = 0.02

    def __post_init__(self) -> None:
        _check("k_roll_pitch_1_s", self.k_roll_pitch_1_s, lo=0.0)
        _check("k_yaw_1_s", self.k_yaw_1_s, lo=0.0, lo_open=False)
        _check("rdot_filter_tau_s", self.rdot_filter_tau_s, lo=0.0, lo_open=False)
