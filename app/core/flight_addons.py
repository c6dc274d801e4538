"""The flight computer's additions to the paper's law (each a :class:`FlightConfig` gain, 0
turns it off; the law itself, :mod:`app.core.controller`, is unchanged):

* drag feed-forward (:func:`drag_compensated`, :func:`drag_feedforward_n`): the paper's model
  has no drag and its bounded law is soft, so 0.06 N of drag at 0.6 m/s would cost ~0.17 m of
  error on the paper's circle;
* a horizontal integral force on the vehicle driven by the load error
  (:func:`force_integral_step`), for steady horizontal forces (wind), which b_hat (a
  thrust-magnitude error) cannot remove; the older reference-shift integral
  (:func:`integral_shifted`) is kept but off by default;
* swing damping in the vehicle-only phases lives in the cascade
  (:meth:`app.core.vehicle_control.VehiclePositionController.step`, ``swing_damping_1_s``).

All functions are pure: they take the integrator state and return the new one, so the flight
computer decides when a step is undone (anti-windup while the law saturates).
"""

from __future__ import annotations

import math

import numpy as np

from app.core.reference import RefSample
from app.core.validation import all_finite, floats3


def drag_compensated(ref: RefSample, k_load_1_s: float) -> RefSample:
    """The law's reference with the load's drag folded into its acceleration,
    ``k = c_l / m`` [1/s]: ``g(t) = g e3 + p*'' + k p*'`` (and its derivatives), so that at the
    equilibrium the cable supplies ``m (g e3 + p*'') + c_l p*'`` and the load follows p* despite
    the drag (which the law, with its soft gains, would otherwise leave as an error ~ F/(0.2 m)).
    The input map then asks ``(M+m) k p*'`` more thrust, of which only ``c_l p*'`` is needed:
    :func:`drag_feedforward_n` takes ``M k p*'`` back out of the thrust vector."""
    k = k_load_1_s
    if k == 0.0:
        return ref
    # per component on Python floats, as the vector form computes it
    v0, v1, v2 = floats3(ref.vel_m_s)
    a0, a1, a2 = floats3(ref.acc_m_s2)
    j0, j1, j2 = floats3(ref.jerk_m_s3)
    s0, s1, s2 = floats3(ref.snap_m_s4)
    arr = np.array
    return RefSample(ref.pos_m, ref.vel_m_s, arr((a0 + k * v0, a1 + k * v1, a2 + k * v2)),
                     arr((j0 + k * a0, j1 + k * a1, j2 + k * a2)), arr((s0 + k * j0, s1 + k * j1, s2 + k * j2)))


def drag_compensated_floats(ref: RefSample, k_load_1_s: float) -> tuple:
    """:func:`drag_compensated` as the 15 floats of
    :func:`app.core.controller.ref_floats` (position, velocity, acceleration, jerk, snap)."""
    f = ref.floats()
    k = k_load_1_s
    if k == 0.0:
        return f
    p0, p1, p2, v0, v1, v2, a0, a1, a2, j0, j1, j2, s0, s1, s2 = f
    return (p0, p1, p2, v0, v1, v2, a0 + k * v0, a1 + k * v1, a2 + k * v2, j0 + k * a0, j1 + k * a1, j2 + k * a2,
            s0 + k * j0, s1 + k * j1, s2 + k * j2)


def drag_feedforward_n(c_vehicle_n_s_m: float, vehicle_vel_m_s, vehicle_mass_kg: float, k_load_1_s: float,
                       ref_vel_m_s, ref_share: float = 0.0) -> np.ndarray:
    """Force added to the law's ``U r`` [N, world]: the vehicle's drag ``c_V V_ff`` where the
    thrust acts, less the vehicle's share ``M k p*'`` of the load-drag term
    :func:`drag_compensated` put in the reference. ``V_ff = (1 - s) V + s p*'``, ``s`` =
    ``ref_share`` (:func:`drag_reference_share`): the measured velocity, or towards the
    reference's on a slow inner loop."""
    return np.array(drag_feedforward_floats(c_vehicle_n_s_m, vehicle_vel_m_s, vehicle_mass_kg, k_load_1_s,
                                            ref_vel_m_s, ref_share))


def drag_feedforward_floats(c_vehicle_n_s_m: float, vehicle_vel_m_s, vehicle_mass_kg: float, k_load_1_s: float,
                            ref_vel_m_s, ref_share: float = 0.0, c_vertical_n_s_m: float | None = None) -> tuple:
    """:func:`drag_feedforward_n` as a tuple of 3 Python floats; ``c_vertical_n_s_m``: the
    vertical component's coefficient (None: ``c_vehicle_n_s_m``; the vertical drag learnt apart,
    :mod:`app.core.drag_estimator`)."""
    c, mk = c_vehicle_n_s_m, vehicle_mass_kg * k_load_1_s
    cz = c if c_vertical_n_s_m is None else c_vertical_n_s_m
    V0, V1, V2 = floats3(vehicle_vel_m_s)
    r0, r1, r2 = floats3(ref_vel_m_s)
    s = ref_share
    return (c * ((1.0 - s) * V0 + s * r0) - mk * r0, c * ((1.0 - s) * V1 + s * r1) - mk * r1,
            cz * ((1.0 - s) * V2 + s * r2) - mk * r2)


#: the attitude loop's closed-loop lag ``1/k_R + lag_eff`` [s] up to which the drag feed-forward
#: flies the measured velocity, and the span over which it moves to the reference's
DRAG_FF_LAG_FREE_S = 0.3
DRAG_FF_LAG_SPAN_S = 0.2


def drag_reference_share(attitude_lag_s: float) -> float:
    """The share of the reference velocity in the drag feed-forward's velocity (0..1) for the
    attitude loop's closed-loop lag T = 1/k_R + lag_eff [s]. The measured velocity's
    feed-forward acts through that lag: at the outer loop's frequency w it is ``c V e^{-j w T}``
    against the drag's ``-c V``, which leaves the drag's damping ``c cos(w T)`` and adds a
    negative stiffness ``c w sin(w T)`` [N/m]. On the campaign's softest vehicle (rate gains x0.52,
    motors x2.3, drag 0.74 N s/m: T = 0.53 s, the law's stiffness 2.5 N/m) that made a whirl of
    the load at 2 rad/s grow until the watchdog landed; on the reference's velocity (open loop:
    no stiffness) the same vehicle completed at 2.9 cm. The bench vehicle (T = 0.25 s) flies the
    measured velocity as before: ``(T - 0.3 s) / 0.2 s``, clamped to [0, 1]."""
    if not math.isfinite(attitude_lag_s):
        return 0.0
    return min(1.0, max(0.0, (attitude_lag_s - DRAG_FF_LAG_FREE_S) / DRAG_FF_LAG_SPAN_S))


def integral_shifted(ref: RefSample, load_pos_m, integral_m_s: np.ndarray, dt_s: float, k_1_s: float,
                     max_shift_m: float, integrate: bool) -> tuple[RefSample, np.ndarray]:
    """(the reference shifted by the slow horizontal integral, the new integral [m s]): the
    shift is ``s = -k int(e_xy) dt`` clamped to ``max_shift_m``, and ``s' = -k e_xy`` is added
    to the reference velocity (higher derivatives of the slow shift are neglected). ``integrate``
    False (the hand-over blend) holds the integral and adds no rate. k = 0: ``ref`` unchanged."""
    if k_1_s <= 0.0:
        return ref, integral_m_s
    e = np.asarray(load_pos_m) - np.asarray(ref.pos_m)
    e[2] = 0.0
    if integrate and all_finite(e):
        lim = max_shift_m / k_1_s
        integral_m_s = np.clip(integral_m_s + e * dt_s, -lim, lim)
    shift = -k_1_s * integral_m_s
    shift_rate = -k_1_s * e if integrate else np.zeros(3)
    return RefSample(np.asarray(ref.pos_m) + shift, np.asarray(ref.vel_m_s) + shift_rate, ref.acc_m_s2,
                     ref.jerk_m_s3, ref.snap_m_s4), integral_m_s


def force_integral_step(force_n: np.ndarray, load_pos_m, ref_pos_m, dt_s: float, k_n_m_s: float,
                        max_n: float) -> np.ndarray:
    """The horizontal integral force after one step [N, world]: ``F_I' = -k e_xy`` with e the
    load error, each axis clamped to ``max_n``; unchanged for a non-finite error. A new array
    (``force_n`` is never modified, so the caller can keep it to undo the step)."""
    p0, p1, _ = floats3(load_pos_m)
    r0, r1, _ = floats3(ref_pos_m)
    e0, e1 = p0 - r0, p1 - r1
    if not (math.isfinite(e0) and math.isfinite(e1)):
        return force_n
    f0, f1, f2 = floats3(force_n)
    k, lim = k_n_m_s, max_n
    return np.array((min(max(f0 - k * e0 * dt_s, -lim), lim), min(max(f1 - k * e1 * dt_s, -lim), lim),
                     min(max(f2, -lim), lim)))
