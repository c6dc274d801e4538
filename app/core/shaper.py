"""Zero-vibration input shaping of the load reference and the cable feed-forward: the
stronger comparison (``--controller shaped``) that a careful user could build without the
slung-load law, on top of the load-unaware PX4 cascade.

ZV shaper (two impulses) for an oscillator of natural frequency w [rad/s] and damping zeta:

    K = exp(-zeta pi / sqrt(1 - zeta^2)),  A1 = 1/(1+K),  A2 = K/(1+K)  (A1 + A2 = 1),
    t1 = 0,  t2 = pi / (w sqrt(1 - zeta^2))  (half the damped period)

An input u convolved with the impulses leaves no residual oscillation of the mode: the
second impulse's response cancels the first's. For the cable pendulum w = sqrt(g/d).

The mission reference is known in advance, so the shaper is applied without delay: the
shaped reference is centred on the impulses' mean time (``advance``, A2 t2),

    p_s(t) = sum_i A_i p*(t - t_i + advance)

(same for every derivative), which keeps p_s in phase with p* (a causal shaper lags it by
A2 t2 = 0.35 s on a 0.5 m cable: 22 cm on the paper's circle). The vehicle reference is the
load reference shifted along the cable at its equilibrium (the paper's Definition 1):

    P_ref = p_s + d n(t),   n = (g e3 + p_s'')/|g e3 + p_s''|,

with n' = Pi(n) j/|G| and n'' from the snap (:class:`CableFeedForwardRef`).
"""

from __future__ import annotations

import math

import numpy as np

from app.core.reference import RefSample
from app.core.validation import check_number


def zv_impulses(freq_rad_s: float, damping: float = 0.0) -> tuple[tuple[float, float], tuple[float, float]]:
    """((A1, A2), (t1, t2)) of the ZV shaper for natural frequency ``freq_rad_s`` [rad/s] and
    damping ratio ``damping`` in [0, 1) (module docstring)."""
    check_number("freq_rad_s", freq_rad_s, lo=0.0)
    check_number("damping", damping, lo=0.0, hi=1.0, lo_open=False, hi_open=True)
    root = math.sqrt(1.0 - damping * damping)
    K = math.exp(-damping * math.pi / root)
    return (1.0 / (1.0 + K), K / (1.0 + K)), (0.0, math.pi / (freq_rad_s * root))


def pendulum_frequency_rad_s(cable_length_m: float, gravity_m_s2: float) -> float:
    """sqrt(g/d): the cable pendulum's small-swing natural frequency [rad/s]."""
    check_number("cable_length_m", cable_length_m, lo=0.0)
    return math.sqrt(gravity_m_s2 / cable_length_m)


class ShapedRef:
    """``ref`` (anything with ``sample(t) -> RefSample``) convolved with the impulses
    ``(amplitudes, times)``, advanced by ``advance_s`` (default: the impulses' mean time, so
    the shaped reference has no delay)."""

    def __init__(self, ref, impulses, advance_s: float | None = None):
        amps, times = impulses
        if len(amps) != len(times) or not amps:
            raise ValueError("ShapedRef: impulses need as many amplitudes as times")
        self.ref = ref
        self.amps = tuple(float(a) for a in amps)
        self.times = tuple(float(t) for t in times)
        self.advance_s = sum(a * t for a, t in zip(self.amps, self.times, strict=True)) if advance_s is None else float(advance_s)

    def sample(self, t_s: float) -> RefSample:
        acc: list[np.ndarray] | None = None
        for a, ti in zip(self.amps, self.times, strict=True):
            s = self.ref.sample(t_s - ti + self.advance_s)
            part = [a * np.asarray(x, float) for x in (s.pos_m, s.vel_m_s, s.acc_m_s2, s.jerk_m_s3, s.snap_m_s4)]
            acc = part if acc is None else [x + y for x, y in zip(acc, part, strict=True)]
        assert acc is not None, "ShapedRef: no impulses"  # never: __init__ refuses an empty set
        return RefSample(*acc)


class CableFeedForwardRef:
    """Vehicle reference ``p* + d n*`` for a load reference ``ref`` (module docstring):
    position, velocity and acceleration exact from p*'' to p*'''' (jerk and snap of the
    vehicle reference are not needed by the cascade and set to 0)."""

    def __init__(self, ref, cable_length_m: float, gravity_m_s2: float):
        check_number("cable_length_m", cable_length_m, lo=0.0)
        self.ref, self.d, self.g = ref, float(cable_length_m), float(gravity_m_s2)

    def sample(self, t_s: float) -> RefSample:
        s = self.ref.sample(t_s)
        G = np.asarray(s.acc_m_s2, float) + np.array([0.0, 0.0, self.g])
        j = np.asarray(s.jerk_m_s3, float)
        sn = np.asarray(s.snap_m_s4, float)
        gn = float(np.linalg.norm(G))
        n = G / gn
        nj = float(n @ j)
        n1 = (j - n * nj) / gn
        # n'' = (s - n' (n.j) - n (n'.j + n.s)) / |G| - n' (n.j) / |G|
        n2 = (sn - n1 * nj - n * (float(n1 @ j) + float(n @ sn))) / gn - n1 * nj / gn
        d = self.d
        z = np.zeros(3)
        return RefSample(np.asarray(s.pos_m, float) + d * n, np.asarray(s.vel_m_s, float) + d * n1,
                         np.asarray(s.acc_m_s2, float) + d * n2, z, z)
