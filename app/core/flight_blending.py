"""Controller choice and blending of the flight computer: which controller flies each phase,
and how a switch between controllers avoids a setpoint jump.

* Hand-over (vehicle-only -> slung-load): both controllers run and their thrust vectors
  ``F = U r`` [N, world] are blended, ``F = (1 - a) F_vehicle + a F_slung`` with
  ``a = smoothstep(t / handover_blend_s)`` (:func:`smoothstep`, :func:`blend`); b_hat starts
  from the thrust error measured with the load hanging in SETTLE (:func:`handover_b_hat_measured`;
  the vehicle cascade's vertical integral, :func:`handover_b_hat0`, without such samples). The load reference blends from the load at rest into the mission
  (:class:`app.core.mission.BlendRef`, planned in :mod:`app.core.flight_planning`).
* Any other switch (failsafe HOLD, the hand-back for the release): the last sent thrust
  vector is frozen and blended into the new controller's over ``switch_blend_s``
  (:class:`SwitchBlend`); the vehicle cascade's integral is pre-loaded with what the slung-load
  phase had learned (:func:`hand_back_integral`).
* In the slung-load phases the controller is :class:`app.core.flight_config.Controller`:
  the paper's law, or a PX4-like cascade flying the vehicle at a target made from the load
  reference (:class:`CascadeTarget`: ``p* + d e3`` for the baseline, ``p_s + d n*`` on the
  ZV-shaped reference for the shaped comparison).
"""

from __future__ import annotations

import math

import numpy as np

from app.core.flight_config import Controller
from app.core.shaper import CableFeedForwardRef, ShapedRef, pendulum_frequency_rad_s, zv_impulses
from app.core.validation import all_finite

E3 = np.array([0.0, 0.0, 1.0])


def smoothstep(x: float) -> float:
    """C^1 smoothstep 3x^2 - 2x^3 on [0, 1] (blend weight); clamped outside."""
    x = min(max(x, 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)


def blend(F_from: np.ndarray, F_to: np.ndarray, a: float) -> np.ndarray:
    """``(1 - a) F_from + a F_to``: a = 0 is F_from, a = 1 is F_to."""
    return (1.0 - a) * F_from + a * F_to


class SwitchBlend:
    """A frozen thrust vector blended into the new controller's over ``blend_s`` [s].
    ``state`` (start time, frozen force) is what the flight computer saves and restores
    around a phase transition."""

    def __init__(self, blend_s: float):
        self.blend_s = blend_s
        self.t0_s = math.nan
        self.force_n: np.ndarray | None = None

    @property
    def active(self) -> bool:
        return math.isfinite(self.t0_s) and self.force_n is not None

    @property
    def state(self) -> tuple:
        return self.t0_s, self.force_n

    @state.setter
    def state(self, s: tuple) -> None:
        self.t0_s, self.force_n = s

    def freeze(self, now_s: float, last_force_n: np.ndarray | None) -> None:
        """Start a blend from ``last_force_n`` (nothing when there is none or it is not finite)."""
        if last_force_n is not None and all_finite(last_force_n):
            self.t0_s, self.force_n = now_s, last_force_n.copy()

    def apply(self, now_s: float, F: np.ndarray) -> np.ndarray:
        """The force to send at ``now_s`` given the new controller's ``F``; ends the blend
        once it has reached F."""
        if not self.active or self.force_n is None:  # (an active blend has its force)
            return F
        a = smoothstep((now_s - self.t0_s) / self.blend_s)
        F = blend(self.force_n, F, a)
        if a >= 1.0:
            self.t0_s, self.force_n = math.nan, None
        return F


def handover_b_hat0(vehicle_mass_kg: float, ki_z: float, integral_z: float, bound_n: float) -> float:
    """b_hat at the hand-over [N]: the thrust error the vehicle cascade's vertical integral had
    learned, ``-M k_i I_z``, within the projection's bound."""
    b0 = -vehicle_mass_kg * float(ki_z * integral_z)
    return min(max(b0, -bound_n), bound_n)


def handover_b_hat_measured(total_mass_kg: float, gravity_m_s2: float, mean_weight_n: float, bound_n: float) -> float:
    """b_hat at the hand-over from the thrust measured while the load hung in SETTLE [N]: the
    mean of ``W = F_z - M a_Vz - m a_lz`` there is ``(M + m) g - b``
    (:meth:`app.core.identification.LoadIdentifier.mean_weight_after_n`, accelerations taken
    out), so ``b = (M + m) g - mean(W)``, within the projection's bound. Unlike the vehicle
    cascade's integral it holds whatever the cascade's position error was doing (a hanging start
    with a vehicle mass 15 % off climbs 35 cm in SETTLE while the integral has learnt half of b)."""
    b0 = total_mass_kg * gravity_m_s2 - float(mean_weight_n)
    return min(max(b0, -bound_n), bound_n)


def hand_back_integral(controller: Controller, b_hat_n: float, vehicle_mass_kg: float, load_mass_kg: float,
                       ki_z: float, tracker_integral: np.ndarray) -> np.ndarray:
    """The vehicle cascade's integral [m s] when the slung-load phases end: ``-b_hat / (M k_i)``
    (z) after the paper's law, the cascade tracker's integral rescaled from (M + m) to M after
    the baseline or shaped one (its integral acts on (M + m)(a + g), the vehicle cascade's on
    M (a + g)); zero when the cascade has no integral."""
    integ = np.zeros(3)
    if ki_z > 0 and controller is Controller.SLUNG:
        integ[2] = -b_hat_n / (vehicle_mass_kg * ki_z)
    elif controller.is_cascade:
        integ = tracker_integral * ((vehicle_mass_kg + load_mass_kg) / vehicle_mass_kg)
    return integ


class CascadeTarget:
    """Where the load-unaware cascade flies the vehicle in the slung-load phases, from the load
    reference: ``p* + d e3`` (baseline) or ``p_s + d n*(p_s'')`` with p_s the ZV-shaped load
    reference (shaped, :mod:`app.core.shaper`: the shaper tuned to the configured pendulum
    frequency sqrt(g/d), the shaped reference built once per load reference)."""

    def __init__(self, controller: Controller, cable_length_m: float, gravity_m_s2: float):
        self.controller = controller
        self._shaper = zv_impulses(pendulum_frequency_rad_s(cable_length_m, gravity_m_s2))
        self._src = None
        self._shaped: CableFeedForwardRef | None = None

    def sample(self, load_ref, now_s: float, cable_length_m: float, gravity_m_s2: float) -> tuple:
        """(vehicle position target [m], the reference sample whose velocity and acceleration
        are fed forward), with the cable length flown (identified or configured)."""
        if self.controller is Controller.SHAPED:
            shaped = self._shaped
            if self._src is not load_ref or shaped is None:
                self._src = load_ref
                shaped = self._shaped = CableFeedForwardRef(ShapedRef(load_ref, self._shaper), cable_length_m,
                                                            gravity_m_s2)
            r = shaped.sample(now_s)
            return r.pos_m, r
        r = load_ref.sample(now_s)
        return np.asarray(r.pos_m) + cable_length_m * E3, r


def integral_rebased(integral_m_s: np.ndarray, force_z_n: float, k_old: float, k_new: float,
                     vehicle_mass_kg: float, ki_z: float) -> np.ndarray:
    """The vehicle cascade's integral [m s] when the thrust model flown changes from
    ``k_old`` to ``k_new`` times the configured one (the hover-thrust measurement).

    At the same normalised thrust the model's force scales with k, so the force command
    ``force_z_n`` [N] that keeps the motors where they are is ``force_z_n k_new / k_old``: the
    change of model alone is worth ``dF = force_z_n (k_new/k_old - 1)`` of force. The integral
    (force ``M k_i I_z``) may already hold part of that correction (a weak vehicle whose
    integral wound up before lift-off): that part, up to ``|dF|`` and never past zero, is
    taken out; an integral of the other sign, or none, is left as it is (the new model then
    corrects the transient at once). x and y are unchanged."""
    out = np.asarray(integral_m_s, float).copy()
    if not (ki_z > 0.0 and vehicle_mass_kg > 0.0 and k_old > 0.0 and math.isfinite(force_z_n)):
        return out
    dF = force_z_n * (k_new / k_old - 1.0)
    f_int = vehicle_mass_kg * ki_z * float(out[2])
    if f_int > 0.0 and dF < 0.0:
        f_int = max(0.0, f_int + dF)
    elif f_int < 0.0 and dF > 0.0:
        f_int = min(0.0, f_int + dF)
    else:
        return out
    out[2] = f_int / (vehicle_mass_kg * ki_z)
    return out
