"""Identification of the cable length and the load mass on lift-off (pure, no I/O).

Mocap sees both ends of the cable and the thrust model says what force the vehicle makes,
so the flight code measures the two figures the slung-load law depends on most instead of
trusting the configuration:

* cable length d: the mean of the measured distance |P - p| [m] while the load hangs (the
  SETTLE phase: load off the floor, the cable taut; mocap noise averages out);
* load mass m: the vertical force the vehicle makes, less its own inertia,
  ``W = F_z - M a_Vz`` [N] (F_z: the sent thrust through the thrust model along the body z
  axis, a_Vz: the mocap filter's vertical acceleration), equals ``M g - b`` with the load on
  the floor and the cable slack, and ``(M + m) g - b + m a_lz`` with the load hanging. So

      m = (mean(W_after - m_cfg a_lz) - mean(W_before)) / g,

  a constant thrust disturbance b cancels, and so does an error of M (only its product with
  the small mean acceleration remains). The "before" window is the last
  ``before_window_s`` of airborne samples (vehicle ``airborne_height_m`` above its start)
  with the load on the floor and the cable at least ``slack_gap_m`` shorter than the
  identified length; the "after" window is SETTLE. A hanging start has no "before" window:
  the mass is then the configuration's, and the result says so (``mass_source``).

The hand-over is refused when either figure differs from the configuration by more than its
tolerance (:attr:`IdentificationResult.refusal`, the identified values in the text).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from app.core.validation import check_number

#: What remains unknown of a load mass measured from the thrust (fraction of it): the
#: identification's accuracy (within 2 % in the simulated lift-offs at +-30 %; 10 % stated).
MASS_ID_ACCURACY_FRAC = 0.1
#: a hover-check factor k further than this from 1 is named beside the load mass weighed with it
#: (the load's mass is then read in units where the vehicle weighs its configured mass; 5 %: half
#: the identification's stated accuracy)
THRUST_SCALE_NOTE_FRAC = 0.05


@dataclass(frozen=True)
class IdentificationResult:
    """Identified figures and their check against the configuration.

    cable_length_m, load_mass_kg: what the flight code flies from the hand-over on (the
    configuration's mass when it could not be measured); mass_source: ``"thrust"`` or
    ``"configuration"``; configured_*: the configuration; refusal: why the hand-over is
    refused, None when both are within tolerance; samples: (before, after) counts.
    """

    cable_length_m: float
    load_mass_kg: float
    mass_source: str
    configured_cable_length_m: float
    configured_load_mass_kg: float
    cable_tolerance_frac: float
    mass_tolerance_frac: float
    refusal: str | None
    samples: tuple = (0, 0)
    #: the factor k the hover-thrust check measured on the configured thrust model, flown when
    #: the mass was measured (1: none): the thrust is then read in units where the vehicle
    #: weighs its configured mass, and so is the load's mass
    thrust_scale: float = 1.0
    vehicle_mass_kg: float = math.nan  # the configured vehicle mass [kg] (for the text)

    def describe(self) -> str:
        """One line for the operator."""
        d0, m0 = self.configured_cable_length_m, self.configured_load_mass_kg
        src = "from the thrust" if self.mass_source == "thrust" else "not measured (no thrust before lift-off): the configuration's"
        text = (f"identified cable {self.cable_length_m:.3f} m (configured {d0:.3f} m, "
                f"{100.0 * (self.cable_length_m / d0 - 1.0):+.1f} %), load mass {self.load_mass_kg:.3f} kg {src} "
                f"(configured {m0:.3f} kg, {100.0 * (self.load_mass_kg / m0 - 1.0):+.1f} %)")
        if self.mass_source == "thrust" and abs(self.thrust_scale - 1.0) > THRUST_SCALE_NOTE_FRAC:
            # the hover check cannot tell a vehicle lighter than configured from a thrust curve
            # stronger than modelled: k makes the model right for the configured mass, and the
            # load is weighed in the same units (what the law flies, with that mass)
            text += (f" (weighed against the vehicle's configured {self.vehicle_mass_kg:.3f} kg with the hover check's "
                     f"k = {self.thrust_scale:.3f}: if the vehicle's own mass, not its thrust curve, is off, the "
                     f"load's is off by the same factor)")
        return text

    def as_dict(self) -> dict:
        return {"cable_length_m": self.cable_length_m, "load_mass_kg": self.load_mass_kg,
                "mass_source": self.mass_source, "configured_cable_length_m": self.configured_cable_length_m,
                "configured_load_mass_kg": self.configured_load_mass_kg,
                "cable_tolerance_frac": self.cable_tolerance_frac, "mass_tolerance_frac": self.mass_tolerance_frac,
                "refusal": self.refusal, "samples": list(self.samples), "thrust_scale": self.thrust_scale}


class LoadIdentifier:
    """Collects the samples (module docstring) and gives the :class:`IdentificationResult`.

    Call :meth:`add_before` in TAKEOFF / LIFTOFF, :meth:`add_after` in SETTLE, then
    :meth:`result`."""

    def __init__(self, cable_length_m: float, load_mass_kg: float, vehicle_mass_kg: float, gravity_m_s2: float,
                 cable_tolerance_frac: float = 0.25, mass_tolerance_frac: float = 0.4, *,
                 before_window_s: float = 1.0, slack_gap_m: float = 0.03, airborne_height_m: float = 0.1,
                 max_before_samples: int = 20000, recent_window_s: float = 1.0):
        for k, v in (("cable_length_m", cable_length_m), ("load_mass_kg", load_mass_kg),
                     ("vehicle_mass_kg", vehicle_mass_kg), ("gravity_m_s2", gravity_m_s2),
                     ("cable_tolerance_frac", cable_tolerance_frac), ("mass_tolerance_frac", mass_tolerance_frac),
                     ("before_window_s", before_window_s), ("slack_gap_m", slack_gap_m)):
            check_number(f"LoadIdentifier.{k}", v, lo=0.0)
        self.d0, self.m0, self.M, self.g = float(cable_length_m), float(load_mass_kg), float(vehicle_mass_kg), float(gravity_m_s2)
        self.cable_tol, self.mass_tol = float(cable_tolerance_frac), float(mass_tolerance_frac)
        self.before_window_s, self.slack_gap_m = float(before_window_s), float(slack_gap_m)
        self.airborne_height_m = float(airborne_height_m)
        self._before: deque = deque(maxlen=max_before_samples)  # (t_s, dist_m, W_n)
        self._vehicle_z0: float | None = None
        self._n_after = 0
        self._sum_dist = 0.0
        self._sum_w_after = 0.0
        self._recent_w: deque = deque()  # (t_s, W - m a_lz) of the last recent_window_s in SETTLE
        self.recent_window_s = float(recent_window_s)
        self._before_mean: tuple = (math.nan, 0)  # (mean W before lift-off [N], samples)
        self.result_cache: IdentificationResult | None = None
        #: the factor flown on the configured thrust model when the thrust samples were taken
        #: (the hover-thrust check's k; the flight code sets it), for the result's text
        self.thrust_scale = 1.0

    # -- samples ------------------------------------------------------------------------
    def vertical_weight_n(self, thrust_z_n: float, vehicle_acc_z_m_s2: float) -> float:
        """W = F_z - M a_Vz [N]."""
        return thrust_z_n - self.M * vehicle_acc_z_m_s2

    def add_before(self, t_s: float, vehicle_z_m: float, load_on_floor: bool, dist_m: float, thrust_z_n: float,
                   vehicle_acc_z_m_s2: float) -> None:
        if self._vehicle_z0 is None and math.isfinite(vehicle_z_m):
            self._vehicle_z0 = vehicle_z_m
        if not (load_on_floor and self._vehicle_z0 is not None and vehicle_z_m > self._vehicle_z0 + self.airborne_height_m):
            return
        w = self.vertical_weight_n(thrust_z_n, vehicle_acc_z_m_s2)
        if math.isfinite(w) and math.isfinite(dist_m):
            self._before.append((t_s, dist_m, w))

    def add_after(self, dist_m: float, thrust_z_n: float, vehicle_acc_z_m_s2: float, load_acc_z_m_s2: float,
                  t_s: float = math.nan) -> None:
        w = self.vertical_weight_n(thrust_z_n, vehicle_acc_z_m_s2) - self.m0 * load_acc_z_m_s2
        if math.isfinite(w) and math.isfinite(dist_m):
            if math.isfinite(t_s):
                rw = self._recent_w
                rw.append((t_s, w))
                while rw and rw[0][0] < t_s - self.recent_window_s:
                    rw.popleft()
            if self._n_after == 0:  # the slack window, once (the 3 cm gap dwarfs the length's refinement)
                self._before_mean = self._before_weight_n(dist_m)
                self._before.clear()
            self._n_after += 1
            self._sum_dist += dist_m
            self._sum_w_after += w
            self.result_cache = None

    def clear_before(self) -> None:
        """Forget the samples before lift-off (the thrust model they were computed with changed)."""
        self._before.clear()
        self.result_cache = None

    @property
    def n_after(self) -> int:
        return self._n_after

    def mean_weight_after_n(self) -> float:
        """Mean of W - m_cfg a_lz over SETTLE [N]: (M + m) g - b (NaN before any sample)."""
        return self._sum_w_after / self._n_after if self._n_after else math.nan

    def recent_weight_n(self) -> tuple[float, int]:
        """(mean of W - m_cfg a_lz over the last ``recent_window_s`` of SETTLE [N], samples):
        ``(M + m) g - b`` as the vehicle flies at the hand-over (NaN, 0 without timed samples).
        The whole SETTLE's mean also holds its first moments, which in a hanging start may not
        be flown by this code yet (the autopilot holds until its offboard mode engages)."""
        rw = self._recent_w
        if not rw:
            return math.nan, 0
        return sum(w for _, w in rw) / len(rw), len(rw)

    def cable_length_estimate_m(self) -> float:
        """Mean taut distance so far [m] (NaN before any SETTLE sample)."""
        return self._sum_dist / self._n_after if self._n_after else math.nan

    # -- result ---------------------------------------------------------------------------
    def _before_weight_n(self, d_hat: float) -> tuple[float, int]:
        slack = [(t, w) for t, dist, w in self._before if dist < d_hat - self.slack_gap_m]
        if not slack:
            return math.nan, 0
        t_last = slack[-1][0]
        win = [w for t, w in slack if t >= t_last - self.before_window_s]
        return sum(win) / len(win), len(win)

    def result(self) -> IdentificationResult | None:
        """The identification from the samples so far (None before any SETTLE sample)."""
        if self._n_after == 0:
            return None
        if self.result_cache is not None:
            return self.result_cache
        d_hat = self._sum_dist / self._n_after
        w_before, n_before = self._before_mean
        if n_before:
            m_hat, src = (self._sum_w_after / self._n_after - w_before) / self.g, "thrust"
        else:
            m_hat, src = self.m0, "configuration"
        why = []
        if abs(d_hat / self.d0 - 1.0) > self.cable_tol:
            why.append(f"cable length {d_hat:.3f} m differs from the configured {self.d0:.3f} m by more than "
                       f"{100.0 * self.cable_tol:.0f} %")
        if not m_hat > 0.0 or abs(m_hat / self.m0 - 1.0) > self.mass_tol:
            why.append(f"load mass {m_hat:.3f} kg differs from the configured {self.m0:.3f} kg by more than "
                       f"{100.0 * self.mass_tol:.0f} %")
        refusal = None
        if why:
            refusal = ("identification out of tolerance: " + "; ".join(why)
                       + f" (identified cable {d_hat:.3f} m, load mass {m_hat:.3f} kg)")
        m_fly = m_hat if m_hat > 0.0 else self.m0
        self.result_cache = IdentificationResult(d_hat, m_fly, src, self.d0, self.m0, self.cable_tol, self.mass_tol,
                                                 refusal, (n_before, self._n_after), self.thrust_scale, self.M)
        return self.result_cache
