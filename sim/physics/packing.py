"""The flat ``float64`` parameter vector the numba kernels read: its layout (the ``PI_*`` and
``SC_*`` index constants) and :func:`pack_params`, the one place that fills it from
:class:`sim.physics.params.SimParams`, with what packing derives (gust sinusoids, low-pass
coefficients, gyro noise seeds).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from sim.physics.params import MAX_SCHEDULE, SCHEDULE_KINDS, SimParams, WindParams

N_GUST = 12  # sinusoids per axis

PI_M = 0           # vehicle mass [kg]
PI_J = 1           # inertia (3) [kg m^2]
PI_LEG = 4         # leg height [m]
PI_CDV = 5         # vehicle linear drag [N s/m]
PI_TMAX = 6        # rotor max thrust [N]
PI_FAC = 7         # true motor curve factor
PI_RX = 8          # rotor x offset [m]
PI_RY = 9          # rotor y offset [m]
PI_KM = 10         # yaw moment [m]
PI_TAU_UP = 11     # [s]
PI_TAU_DN = 12     # [s]
PI_IDLE = 13       # idle command
PI_KP = 14         # rate P (3)
PI_KI = 17         # rate I (3)
PI_KD = 20         # rate D (3)
PI_KFF = 23        # rate FF (3)
PI_ILIM = 26       # integrator limits (3)
PI_RDT = 29        # rate-loop period [s]
PI_PXFAC = 30      # PX4 THR_MDL_FAC
PI_ML = 31         # load mass [kg]
PI_D = 32          # cable length [m]
PI_E = 33          # cable restitution
PI_CDL = 34        # load drag [N s/m]
PI_TSLACK = 35     # slack tension tolerance [N]
PI_ZENO = 36       # Zeno speed [m/s]
PI_MU = 37         # load friction coefficient
PI_VREG = 38       # friction regularisation speed [m/s]
PI_EG = 39         # load ground restitution
PI_B0 = 40         # thrust bias [N]
PI_BDRIFT = 41     # [N/s]
PI_BMAX = 42       # [N]
PI_WIND = 43       # mean wind (3) [m/s]
PI_GUSTON = 46     # 1.0 when gusts are active
PI_DT = 47         # physics step [s]
PI_G = 48          # gravity [m/s^2]
PI_CRASH_V = 49    # [m/s]
PI_CRASH_TILT = 50  # [rad]
PI_HOP = 51        # load hop speed [m/s]
PI_GUST_W = 52               # gust angular frequencies (3 * N_GUST) [rad/s]
PI_GUST_A = PI_GUST_W + 3 * N_GUST  # amplitudes [m/s]
PI_GUST_PH = PI_GUST_A + 3 * N_GUST  # phases [rad]
PI_GLP = PI_GUST_PH + 3 * N_GUST  # gyro low-pass biquad (b0, b1, b2, a1, a2)
PI_DLP = PI_GLP + 5               # angular-acceleration low-pass biquad (b0, b1, b2, a1, a2)
PI_GNOISE = PI_DLP + 5            # gyro noise standard deviation [rad/s]
PI_GSEED = PI_GNOISE + 1          # gyro noise generator seeds (2)
PI_LOAD_ON = PI_GSEED + 2         # 1.0 with a load, 0.0 for a bare vehicle
PI_GUST_SIG0 = PI_LOAD_ON + 1     # configured gust rms [m/s]
PI_GUST_REF = PI_GUST_SIG0 + 1    # the rms the packed gust amplitudes have [m/s]
PI_NSCHED = PI_GUST_REF + 1       # number of scheduled changes
PI_YTQ = PI_NSCHED + 1            # yaw torque low-pass factor per rate-loop tick (1: no filter)
PI_SCHED = PI_YTQ + 1             # MAX_SCHEDULE rows of SCHED_W: the SC_* fields below
SC_T0 = 0        # start [s]
SC_T1 = 1        # end [s] (= start for a step)
SC_KIND = 2      # index in SCHEDULE_KINDS
SC_DB = 3        # change of b [N]
SC_DW = 4        # change of the mean wind (3) [m/s]
SC_DSIG = 7      # change of the gust rms [m/s]
SCHED_W = 8
N_PARAMS = PI_SCHED + MAX_SCHEDULE * SCHED_W
#: start -> width of every named block of the parameter vector: together they tile [0, N_PARAMS)
PARAM_WIDTHS = {
    PI_M: 1, PI_J: 3, PI_LEG: 1, PI_CDV: 1, PI_TMAX: 1, PI_FAC: 1, PI_RX: 1, PI_RY: 1, PI_KM: 1, PI_TAU_UP: 1,
    PI_TAU_DN: 1, PI_IDLE: 1, PI_KP: 3, PI_KI: 3, PI_KD: 3, PI_KFF: 3, PI_ILIM: 3, PI_RDT: 1, PI_PXFAC: 1,
    PI_ML: 1, PI_D: 1, PI_E: 1, PI_CDL: 1, PI_TSLACK: 1, PI_ZENO: 1, PI_MU: 1, PI_VREG: 1, PI_EG: 1, PI_B0: 1,
    PI_BDRIFT: 1, PI_BMAX: 1, PI_WIND: 3, PI_GUSTON: 1, PI_DT: 1, PI_G: 1, PI_CRASH_V: 1, PI_CRASH_TILT: 1,
    PI_HOP: 1, PI_GUST_W: 3 * N_GUST, PI_GUST_A: 3 * N_GUST, PI_GUST_PH: 3 * N_GUST, PI_GLP: 5, PI_DLP: 5,
    PI_GNOISE: 1, PI_GSEED: 2, PI_LOAD_ON: 1, PI_GUST_SIG0: 1, PI_GUST_REF: 1, PI_NSCHED: 1, PI_YTQ: 1,
    PI_SCHED: MAX_SCHEDULE * SCHED_W,
}
#: start -> width of the fields of one schedule row: together they tile [0, SCHED_W)
SCHED_FIELD_WIDTHS = {SC_T0: 1, SC_T1: 1, SC_KIND: 1, SC_DB: 1, SC_DW: 3, SC_DSIG: 1}


def lpf2p_coefficients(sample_hz: float, cutoff_hz: float) -> tuple[float, float, float, float, float]:
    """(b0, b1, b2, a1, a2) of PX4's ``math::LowPassFilter2p``: a second-order Butterworth
    low-pass (bilinear transform); pass-through (1, 0, 0, 0, 0) when the cutoff is 0 or at
    or above half the sample rate, as PX4 disables it."""
    if cutoff_hz <= 0.0 or cutoff_hz >= 0.5 * sample_hz:
        return (1.0, 0.0, 0.0, 0.0, 0.0)
    ohm = math.tan(math.pi * cutoff_hz / sample_hz)
    c = 1.0 + 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm
    b0 = ohm * ohm / c
    return (b0, 2.0 * b0, b0, 2.0 * (ohm * ohm - 1.0) / c, (1.0 - 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm) / c)


def alpha_filter_factor(sample_hz: float, cutoff_hz: float) -> float:
    """Factor ``a`` of PX4's first-order ``AlphaFilter`` (``y += a (x - y)``) at a sample rate:
    ``a = T / (T + 1 / (2 pi f_c))`` with ``T = 1 / sample_hz``; 1 (pass-through) when the
    cutoff is 0, as PX4's ``setCutoffFreq`` leaves a zero time constant."""
    if cutoff_hz <= 0.0:
        return 1.0
    T = 1.0 / sample_hz
    return T / (T + 1.0 / (2.0 * math.pi * cutoff_hz))


#: moduli of the gyro noise generator (L'Ecuyer's combined multiplicative congruential one,
#: exact in float64 arithmetic: the kernel and plain Python draw the same numbers)
RNG_M1 = 2147483563.0
RNG_M2 = 2147483399.0


def gyro_noise_seeds(seed: int) -> tuple[float, float]:
    """Initial states (in [1, m - 1]) of the gyro noise generator for a simulator seed."""
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 0x6779726F])
    return float(rng.integers(1, int(RNG_M1) - 1)), float(rng.integers(1, int(RNG_M2) - 1))


def gust_components(wind: WindParams, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(omega [rad/s], amplitude [m/s], phase [rad]), each (3, N_GUST), of the gust sum of
    sinusoids (see :class:`WindParams`); the per-axis RMS equals ``gust_sigma_m_s`` exactly."""
    w = np.geomspace(0.05, 20.0, N_GUST)
    edges = np.sqrt(w[:-1] * w[1:])
    lo = np.concatenate([[w[0] ** 2 / edges[0]], edges])
    hi = np.concatenate([edges, [w[-1] ** 2 / edges[-1]]])
    dw = hi - lo
    v_ref = max(float(np.linalg.norm(wind.mean_m_s)), 1.0)
    L = wind.gust_length_scale_m
    psd = (2.0 * L / (math.pi * v_ref)) / (1.0 + (L * w / v_ref) ** 2)
    amp = np.sqrt(2.0 * psd * dw)
    # Scale so that the RMS of the sum is sigma (sum of a_k^2 / 2 = sigma^2).
    amp *= wind.gust_sigma_m_s / math.sqrt(float(np.sum(amp**2)) / 2.0)
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 0x67757374])
    phase = rng.uniform(0.0, 2.0 * math.pi, size=(3, N_GUST))
    return np.tile(w, (3, 1)), np.tile(amp, (3, 1)), phase


def pack_params(p: SimParams, seed: int = 0) -> np.ndarray:
    """The flat float64 parameter vector of the kernels (layout: the ``PI_*`` constants)."""
    a = np.zeros(N_PARAMS)
    v, r, rl, ld, gr, ds, wd = p.vehicle, p.rotors, p.rate_loop, p.load, p.ground, p.disturbance, p.wind
    a[PI_M] = v.mass_kg
    a[PI_J:PI_J + 3] = v.inertia_kg_m2
    a[PI_LEG] = v.leg_height_m
    a[PI_CDV] = v.linear_drag_n_s_m
    a[PI_TMAX] = r.thrust_max_n
    a[PI_FAC] = r.thrust_curve_fac
    a[PI_RX] = r.rotor_x_m
    a[PI_RY] = r.rotor_y_m
    a[PI_KM] = r.yaw_moment_m
    a[PI_TAU_UP] = r.tau_up_s
    a[PI_TAU_DN] = r.tau_down_s
    a[PI_IDLE] = r.idle_u
    a[PI_KP:PI_KP + 3] = rl.p
    a[PI_KI:PI_KI + 3] = rl.i
    a[PI_KD:PI_KD + 3] = rl.d
    a[PI_KFF:PI_KFF + 3] = rl.ff
    a[PI_ILIM:PI_ILIM + 3] = rl.int_lim
    a[PI_RDT] = 1.0 / rl.rate_hz
    a[PI_GLP:PI_GLP + 5] = lpf2p_coefficients(rl.rate_hz, rl.gyro_cutoff_hz)
    a[PI_DLP:PI_DLP + 5] = lpf2p_coefficients(rl.rate_hz, rl.dgyro_cutoff_hz)
    a[PI_YTQ] = alpha_filter_factor(rl.rate_hz, rl.yaw_torque_cutoff_hz)
    a[PI_GNOISE] = rl.gyro_noise_rad_s
    a[PI_GSEED:PI_GSEED + 2] = gyro_noise_seeds(seed)
    a[PI_PXFAC] = rl.thr_mdl_fac
    a[PI_LOAD_ON] = 1.0 if ld.enabled else 0.0
    a[PI_ML] = ld.mass_kg if ld.enabled else 0.0
    a[PI_D] = ld.cable_length_m
    a[PI_E] = ld.restitution
    a[PI_CDL] = ld.linear_drag_n_s_m
    a[PI_TSLACK] = ld.slack_tension_n
    a[PI_ZENO] = ld.zeno_speed_m_s
    a[PI_MU] = gr.load_friction_coeff
    a[PI_VREG] = gr.friction_reg_speed_m_s
    a[PI_EG] = gr.load_restitution
    a[PI_HOP] = gr.load_hop_speed_m_s
    a[PI_B0] = ds.thrust_bias_n
    a[PI_BDRIFT] = ds.drift_n_per_s
    a[PI_BMAX] = ds.drift_max_n
    a[PI_WIND:PI_WIND + 3] = wd.mean_m_s
    gusty = wd.gust_sigma_m_s > 0 or any(e.gust_sigma_m_s != 0 for e in ds.schedule)
    a[PI_GUSTON] = 1.0 if gusty else 0.0
    # gust amplitudes at the configured rms, or at 1 m/s when only the schedule turns gusts on;
    # the kernel scales them by (configured + scheduled rms) / this reference
    ref = wd.gust_sigma_m_s if wd.gust_sigma_m_s > 0 else 1.0
    a[PI_GUST_SIG0] = wd.gust_sigma_m_s
    a[PI_GUST_REF] = ref
    a[PI_NSCHED] = len(ds.schedule)
    for j, e in enumerate(ds.schedule):
        row = PI_SCHED + j * SCHED_W
        a[row + SC_T0] = e.t_s
        a[row + SC_T1] = e.end_s
        a[row + SC_KIND] = SCHEDULE_KINDS.index(e.kind)
        a[row + SC_DB] = e.thrust_bias_n
        a[row + SC_DW:row + SC_DW + 3] = e.wind_mean_m_s
        a[row + SC_DSIG] = e.gust_sigma_m_s
    a[PI_DT] = p.dt_s
    a[PI_G] = p.g_m_s2
    a[PI_CRASH_V] = v.crash_speed_m_s
    a[PI_CRASH_TILT] = v.crash_tilt_rad
    if gusty:
        w, amp, ph = gust_components(dataclasses.replace(wd, gust_sigma_m_s=ref), seed)
        a[PI_GUST_W:PI_GUST_W + 3 * N_GUST] = w.ravel()
        a[PI_GUST_A:PI_GUST_A + 3 * N_GUST] = amp.ravel()
        a[PI_GUST_PH:PI_GUST_PH + 3 * N_GUST] = ph.ravel()
    return a
