"""Thrust model: normalized thrust u in [0, 1] <-> thrust force [N].

PX4's ``THR_MDL_FAC`` curve: force_n = thrust_max_n * (f u^2 + (1 - f) u), f = curve_factor.
A calibration error here is a constant-ish thrust disturbance b, which the estimator removes
(docs/design.md "The controller and the paper reproduction"): log b_hat to see it.
"""

from __future__ import annotations

import math

from numba.extending import register_jitable

from app.core.params import ThrustModelParams
from app.core.validation import check_number


@register_jitable
def curve(u, curve_factor):
    """PX4's THR_MDL_FAC curve ``f u^2 + (1 - f) u`` (f = ``curve_factor``), not clamped."""
    return curve_factor * u * u + (1.0 - curve_factor) * u


@register_jitable
def curve_inverse(t, curve_factor):
    """The u in [0, 1] with ``curve(u, curve_factor) == t``, for t clamped to [0, 1] (NaN gives 0).

    The one inverse of the curve in the project, callable from numba kernels and from Python.
    It is the positive root of ``f u^2 + (1 - f) u - t = 0`` written as
    ``2 t / (b + sqrt(b^2 + 4 f t))`` with ``b = 1 - f``: no cancellation as f -> 0 (the
    textbook ``(-b + sqrt(...)) / (2 f)`` loses every digit there), and exactly ``t`` at f = 0.
    """
    if not t > 0.0:
        return 0.0
    if t >= 1.0:
        return 1.0
    b = 1.0 - curve_factor
    u = 2.0 * t / (b + math.sqrt(b * b + 4.0 * curve_factor * t))
    return min(1.0, u)


@register_jitable
def motor_command(thrust_norm, curve_factor, idle):
    """PX4's output stage: the motor command in [idle, 1] for a per-motor normalized thrust
    (clamped to [0, 1]) through the inverse THR_MDL_FAC curve and the idle offset."""
    return idle + (1.0 - idle) * curve_inverse(thrust_norm, curve_factor)


@register_jitable
def force_to_norm(force_n, thrust_max_n, curve_factor):
    """Normalized thrust u in [0, 1] giving ``force_n`` [N] (clamped; NaN force gives 0)."""
    if not force_n > 0.0:
        return 0.0
    return curve_inverse(force_n / thrust_max_n, curve_factor)


@register_jitable
def norm_to_force(u, thrust_max_n, curve_factor):
    """Thrust force [N] of normalized thrust u (clamped to [0, 1])."""
    return thrust_max_n * curve(min(1.0, max(0.0, u)), curve_factor)


def from_hover_throttle(hover_throttle: float, hover_force_n: float,
                        curve_factor: float = 0.0) -> ThrustModelParams:
    """Thrust model calibrated from a measured hover throttle: ``hover_force_n`` [N] (e.g.
    (M+m) g with the load hanging) is produced at normalized thrust ``hover_throttle``."""
    check_number("hover_throttle", hover_throttle, lo=0.0, hi=1.0, hi_open=True)
    check_number("hover_force_n", hover_force_n, lo=0.0)
    check_number("curve_factor", curve_factor, lo=0.0, lo_open=False, hi=1.0)
    h = float(hover_throttle)
    return ThrustModelParams(thrust_max_n=hover_force_n / curve(h, curve_factor),
                             curve_factor=curve_factor)


def thrust_norm(force_n: float, model: ThrustModelParams) -> float:
    """Named form of :func:`force_to_norm`."""
    return force_to_norm(float(force_n), model.thrust_max_n, model.curve_factor)


def thrust_force_n(u: float, model: ThrustModelParams) -> float:
    """Named form of :func:`norm_to_force`."""
    return norm_to_force(float(u), model.thrust_max_n, model.curve_factor)
