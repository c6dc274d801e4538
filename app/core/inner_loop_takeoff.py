"""The inner-loop identification on take-off (pure, no I/O, no clock): the excitation flown
during the take-off hover with the cable slack, the samples it records, the fit
(:mod:`app.core.inner_loop_id`) and the decision (fly the fitted attitude gain, law time
scale and rate lag, or refuse to lift the load).

Excitation (:class:`InnerLoopTakeoff`): once the take-off climb has ended at its hover point
(cable slack, load on the floor), ``settle_s`` of quiet, then a body-rate doublet about roll,
``gap_s`` of quiet, the same about pitch, and ``tail_s`` of quiet: each doublet is
``+A`` for ``pulse_s``, ``-A`` for ``2 pulse_s``, ``+A`` for ``pulse_s`` added to the attitude
layer's rate setpoint, so the attitude goes to ``A pulse_s`` (0.4 rad/s x 0.1 s = 2.3 deg), to
``-A pulse_s`` and back: a few degrees, a few centimetres of drift, over 2.7 s. The attitude
layer's feedback stays on (it answers the doublet; what the fit uses is the setpoint sent,
excitation and feedback together). The samples: every setpoint sent (FRD -> FLU roll x, pitch
-y) and every new mocap attitude at its capture time (the raw frame's, not the prediction,
which itself uses the lag), as the angle about the body x / y axis from the attitude at the
excitation's start (small angles: ``2 vec(q0^-1 q)``).

The fit runs once the excitation has ended, one part per control step (per axis: the
first-order search, the second-order search, the choice: :class:`app.core.inner_loop_id.AxisFitJob`;
each part 24-56 ms of numpy measured on a busy 2-core machine: four longer ticks, not one
long one). Decided (:attr:`InnerLoopTakeoff.decided`): ``result``
holds the fits, the law fitted (:func:`app.core.inner_loop_id.fit_inner_loop_law`) and
``refusal`` (None: fly it). A refusal names the figures: an untrusted fit (too little
excitation, poor R^2, a gain far from 1) or no safe law fit (``InnerLoopLaw.reason``). An
attitude that moves more than :data:`MAX_EXCURSION_FACTOR` times the doublets' excursion from
where the excitation started ends the identification at once (no more doublets) with a
refusal naming the angle: a vehicle that does not hold its attitude in a hover with the cable
slack is not given the load (``excursion_bound``; not in a hanging start's hold, where the
swinging load tilts the vehicle as well).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from app.core.inner_loop_id import AxisFit, AxisFitJob, InnerLoopLaw, fit_inner_loop_law

#: the excitation's defaults (module docstring)
AMPLITUDE_RAD_S = 0.4
PULSE_S = 0.1
SETTLE_S = 0.4
GAP_S = 0.7
TAIL_S = 0.8
#: the attitude may move this many times the doublets' own excursion (``A pulse_s``, 2.3 deg)
#: from where the excitation started; beyond it the vehicle is not holding its attitude (the
#: bench: 2.6 deg nominal, 2.8 deg with the rate gains x0.5 and the motors x3.5; 14.6 deg with
#: the gains x0.4 and the motors x4.8, a vehicle the law then flew to a trip and a 64 deg swing
#: in the hold; 50 deg on one slower still, which crashed) and the identification stops
MAX_EXCURSION_FACTOR = 3.0


@dataclass(frozen=True)
class InnerLoopResult:
    """The identification's outcome: ``fits`` (roll, pitch; empty when the fit failed),
    ``law`` (None when no fit), ``refusal`` (None: fly it) and ``excitation`` (amplitude [rad/s],
    pulse [s])."""

    fits: tuple
    law: InnerLoopLaw | None
    refusal: str | None
    amplitude_rad_s: float
    pulse_s: float
    t_start_s: float

    def describe(self) -> str:
        if self.refusal is not None or self.law is None:  # no law comes with a refusal
            return "inner loop: " + (self.refusal or "not identified")
        fits = "; ".join(f.describe() for f in self.fits)
        return f"inner loop identified ({fits}): {self.law.reason}"

    def as_dict(self) -> dict:
        return {"fits": [f.as_dict() for f in self.fits], "law": None if self.law is None else self.law.as_dict(),
                "refusal": self.refusal, "amplitude_rad_s": self.amplitude_rad_s, "pulse_s": self.pulse_s,
                "t_start_s": self.t_start_s}


def _doublet(x: float, pulse_s: float) -> float:
    """+1, -1, -1, +1 over four pulses from x = 0 (0 outside)."""
    if x < 0.0 or x >= 4.0 * pulse_s:
        return 0.0
    return 1.0 if (x < pulse_s or x >= 3.0 * pulse_s) else -1.0


class InnerLoopTakeoff:
    """See the module docstring. ``k_rp_1_s``: the configured attitude gain; ``law_time_s``: the
    law's time scale preflight chose (the fit never shortens it)."""

    def __init__(self, k_rp_1_s: float, law_time_s: float, amplitude_rad_s: float = AMPLITUDE_RAD_S,
                 pulse_s: float = PULSE_S, settle_s: float = SETTLE_S, gap_s: float = GAP_S, tail_s: float = TAIL_S,
                 k_om_1_s: float | None = None, excursion_bound: bool = True):
        for k, v in (("amplitude_rad_s", amplitude_rad_s), ("pulse_s", pulse_s)):
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"InnerLoopTakeoff.{k} must be > 0, got {v!r}")
        self.k_rp_1_s, self.law_time_s = float(k_rp_1_s), float(law_time_s)
        self.k_om_1_s = None if k_om_1_s is None else float(k_om_1_s)
        self.A, self.pulse_s, self.settle_s, self.gap_s, self.tail_s = (float(amplitude_rad_s), float(pulse_s),
                                                                        float(settle_s), float(gap_s), float(tail_s))
        self.t_start_s = math.nan
        self._sp: list = []     # (t, roll FLU, pitch FLU) [s, rad/s]
        self._att: list = []    # (t capture, roll, pitch) [s, rad]
        self._q0: list[float] | None = None
        self._t_last_q = -math.inf
        self._fits: list[AxisFit] = []
        self._job: AxisFitJob | None = None
        self._fit_error: str | None = None
        self.result: InnerLoopResult | None = None
        #: the largest attitude excursion from the excitation's start seen [rad], and its bound
        self.max_excursion_rad = 0.0
        #: (inf: not bounded: a hanging start's hold, where the swinging load tilts the vehicle too)
        self.max_excursion_bound_rad = MAX_EXCURSION_FACTOR * self.A * self.pulse_s if excursion_bound else math.inf

    # -- timing -----------------------------------------------------------------------------
    @property
    def started(self) -> bool:
        return math.isfinite(self.t_start_s)

    @property
    def decided(self) -> bool:
        return self.result is not None

    @property
    def duration_s(self) -> float:
        """Start to the excitation's end [s]."""
        return self.settle_s + 8.0 * self.pulse_s + self.gap_s + self.tail_s

    def start(self, now_s: float) -> None:
        if not self.started:
            self.t_start_s = float(now_s)

    def excitation_frd(self, now_s: float) -> tuple:
        """The rate added to the setpoint at ``now_s`` [rad/s, FRD] ((0, 0, 0) outside the doublets)."""
        if not self.started or self.decided:
            return (0.0, 0.0, 0.0)
        x = now_s - self.t_start_s - self.settle_s
        roll = self.A * _doublet(x, self.pulse_s)
        pitch_flu = self.A * _doublet(x - 4.0 * self.pulse_s - self.gap_s, self.pulse_s)
        return (roll, -pitch_flu, 0.0)

    def excitation_over(self, now_s: float) -> bool:
        return self.started and now_s >= self.t_start_s + self.duration_s

    # -- samples ------------------------------------------------------------------------------
    def add(self, now_s: float, rate_sp_frd, t_capture_s: float, q_wxyz, attitude_ok: bool) -> None:
        """This step's setpoint sent and the mocap attitude (its capture time), while exciting."""
        if not self.started or self.decided or now_s > self.t_start_s + self.duration_s:
            return
        r = rate_sp_frd.tolist() if type(rate_sp_frd) is np.ndarray else rate_sp_frd
        x, y = float(r[0]), float(r[1])
        if math.isfinite(x) and math.isfinite(y) and (not self._sp or now_s > self._sp[-1][0]):
            self._sp.append((float(now_s), x, -y))
        if not attitude_ok or not (math.isfinite(t_capture_s) and t_capture_s > self._t_last_q):
            return
        q = [float(v) for v in q_wxyz]
        n = math.sqrt(sum(v * v for v in q))
        if not (math.isfinite(n) and n > 0.5):
            return
        q = [v / n for v in q]
        self._t_last_q = float(t_capture_s)
        if self._q0 is None:
            self._q0 = q
        w0, x0, y0, z0 = self._q0
        w1, x1, y1, z1 = q
        # q0^-1 (x) q (body frame)
        w = w0 * w1 + x0 * x1 + y0 * y1 + z0 * z1
        rx = w0 * x1 - x0 * w1 - y0 * z1 + z0 * y1
        ry = w0 * y1 + x0 * z1 - y0 * w1 - z0 * x1
        s = 2.0 if w >= 0.0 else -2.0
        ex, ey = s * rx, s * ry
        self._att.append((float(t_capture_s), ex, ey))
        e = max(abs(ex), abs(ey))
        if e > self.max_excursion_rad:
            self.max_excursion_rad = e
            if e > self.max_excursion_bound_rad:
                deg = math.degrees
                self.give_up(f"not identified: the attitude went {deg(e):.2f} deg "
                             f"({'roll' if abs(ex) >= abs(ey) else 'pitch'}) from where the excitation started, beyond "
                             f"{deg(self.max_excursion_bound_rad):.2f} deg ({MAX_EXCURSION_FACTOR:g}x the "
                             f"{deg(self.A * self.pulse_s):.1f} deg the doublets move it): the vehicle does not hold its "
                             "attitude in the hover: not lifting the load")

    # -- the fit ------------------------------------------------------------------------------
    def step(self, now_s: float) -> bool:
        """After the excitation: fit one axis per call, then decide. True once decided."""
        if self.decided:
            return True
        if not self.excitation_over(now_s):
            return False
        if self._fit_error is None and len(self._fits) < 2:
            axis = len(self._fits)
            try:
                if self._job is None:
                    sp = np.array(self._sp, float).reshape(-1, 3)
                    att = np.array(self._att, float).reshape(-1, 3)
                    self._job = AxisFitJob(("roll", "pitch")[axis], sp[:, 0], sp[:, 1 + axis], att[:, 0],
                                           att[:, 1 + axis])
                fit = self._job.step()  # one part of the fit per control step
                if fit is not None:
                    self._fits.append(fit)
                    self._job = None
            except ValueError as exc:
                self._fit_error = str(exc)
            return False
        self.result = self._decide()
        return True

    def give_up(self, why: str) -> None:
        """Decide without a fit (``why``: the refusal, e.g. the hover never reached)."""
        if not self.decided:
            self.result = InnerLoopResult(tuple(self._fits), None, why, self.A, self.pulse_s, self.t_start_s)

    def _decide(self) -> InnerLoopResult:
        args = (self.A, self.pulse_s, self.t_start_s)
        if self._fit_error is not None:
            return InnerLoopResult(tuple(self._fits), None, f"not identified ({self._fit_error}): not lifting the load",
                                   *args)
        problems = [p for f in self._fits for p in f.problems()]
        if problems:
            figs = "; ".join(f.describe() for f in self._fits)
            return InnerLoopResult(tuple(self._fits), None,
                                   f"not identified ({'; '.join(problems)}) [{figs}]: not lifting the load", *args)
        law = fit_inner_loop_law(self._fits, self.k_rp_1_s, self.law_time_s, k_om_1_s=self.k_om_1_s)
        return InnerLoopResult(tuple(self._fits), law, None if law.ok else law.reason, *args)
