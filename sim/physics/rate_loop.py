"""PX4-like multicopter rate controller and quad-X mixer (numba kernels).

Rate controller (PX4 ``RateControl::update`` of ``mc_rate_control``) on its own clock
(``RateLoopParams.rate_hz``, period ``T``), per FRD axis and tick:

    gyro_raw = rate + noise                                          (seeded, white)
    gyro     = LPF2p_gyro(gyro_raw)                                  (IMU_GYRO_CUTOFF)
    ang_acc  = LPF2p_dgyro((gyro_raw - gyro_raw_prev) / T)           (IMU_DGYRO_CUTOFF)
    e        = rate_sp - gyro
    torque   = P e + I_int - D ang_acc + FF rate_sp                  (normalized torque)
    torque_yaw <- torque_yaw_prev + a (torque_yaw - torque_yaw_prev) (MC_YAW_TQ_CUTOFF)
    I_int   += max(0, 1 - (e / 400 deg/s)^2) * I * e * T,  |I_int| <= int_lim

``LPF2p`` is PX4's ``math::LowPassFilter2p`` (second-order Butterworth, direct form II,
reset to the first sample), run at the rate-loop clock. The yaw torque then goes through
PX4's first-order ``AlphaFilter`` at MC_YAW_TQ_CUTOFF (``a`` from
:func:`sim.physics.packing.alpha_filter_factor`; 1 disables it), as ``mc_rate_control`` filters
it before publishing the torque setpoint. Anti-windup as PX4: the integrator
does not move in a direction in which the mixer saturated at the previous update; it is reset
while landed or disarmed. The motor commands are held until the next tick (the hybrid
integrator splits a physics step at a tick inside it).

Gyro noise: L'Ecuyer's combined multiplicative congruential generator (its state in the
vehicle's flat state, seeded from the simulator's seed), exact in float64 arithmetic, and
Box-Muller: the same numbers in the kernel, in plain Python and in every batch row.

Mixer: PX4's legacy ``quad_x`` table (FRD roll, pitch, yaw scales per motor, motors 1..4)

    roll  (-0.7071,  0.7071,  0.7071, -0.7071)
    pitch ( 0.7071, -0.7071,  0.7071, -0.7071)
    yaw   ( 1,       1,      -1,      -1     )

with PX4's priorities when outputs leave [0, 1] ("airmode disabled"): roll/pitch are kept by
reducing the thrust near full throttle and are scaled down near zero throttle (thrust is not
raised), and yaw gets what headroom is left. Every reduction sets the axis's saturation
flag. The per-motor normalized thrust is turned into a motor command with PX4's THR_MDL_FAC
inverse curve and the idle offset: ``u = idle + (1 - idle) * curve_inverse(t)``
(:func:`app.core.thrust_model.motor_command`).
"""

from __future__ import annotations

import math

from numba import njit

from app.core.thrust_model import motor_command
from sim.physics.packing import (
    PI_DLP, PI_GLP, PI_GNOISE, PI_GSEED, PI_IDLE, PI_ILIM, PI_KD, PI_KFF, PI_KI, PI_KP, PI_PXFAC, PI_RDT, PI_YTQ, RNG_M1,
    RNG_M2,
)
from sim.physics.state import (
    SU_ARMED, SU_RATE, SU_THRUST, SX_DLP, SX_GLP, SX_GYRO, SX_RACC, SX_RI, SX_RK, SX_RNG, SX_RPREV, SX_SATN, SX_SATP,
    SX_TORQ, SX_UCMD, SX_VGND, SX_YTQ,
)

_S = 0.7071067811865476
MIX_ROLL = (-_S, _S, _S, -_S)
MIX_PITCH = (_S, -_S, _S, -_S)
MIX_YAW = (1.0, 1.0, -1.0, -1.0)
_I_ERR_REF = math.radians(400.0)  # PX4's i_factor reference rate error [rad/s]


@njit(cache=True)
def mix(roll, pitch, yaw, thrust, out_t, sat):
    """Quad-X mixer of the rate loop's torque demand ``roll, pitch, yaw`` (normalized
    torque, FRD body axes) and the collective ``thrust`` (normalized, [0, 1]). ``out_t`` (4)
    receives per-motor normalized thrusts in [0, 1] (PX4 motor order); ``sat`` (6) receives
    saturation flags (positive roll/pitch/yaw, then negative)."""
    for k in range(6):
        sat[k] = 0.0
    c = min(1.0, max(0.0, thrust))
    rp0 = roll * MIX_ROLL[0] + pitch * MIX_PITCH[0]
    rp1 = roll * MIX_ROLL[1] + pitch * MIX_PITCH[1]
    rp2 = roll * MIX_ROLL[2] + pitch * MIX_PITCH[2]
    rp3 = roll * MIX_ROLL[3] + pitch * MIX_PITCH[3]
    rmin = min(min(rp0, rp1), min(rp2, rp3))
    rmax = max(max(rp0, rp1), max(rp2, rp3))
    scale = 1.0
    if rmax - rmin > 1.0:
        scale = 1.0 / (rmax - rmin)
        c = -rmin * scale
    else:
        if c + rmax > 1.0:
            c = 1.0 - rmax  # keep attitude authority by reducing thrust
        if c + rmin < 0.0 and rmin < 0.0:
            scale = c / (-rmin)  # do not raise thrust: scale roll/pitch down
    if scale < 1.0:
        if roll > 0.0:
            sat[0] = 1.0
        elif roll < 0.0:
            sat[3] = 1.0
        if pitch > 0.0:
            sat[1] = 1.0
        elif pitch < 0.0:
            sat[4] = 1.0
    o0 = c + scale * rp0
    o1 = c + scale * rp1
    o2 = c + scale * rp2
    o3 = c + scale * rp3
    # yaw headroom: motors 1, 2 take +yaw, motors 3, 4 take -yaw
    ymax = min(min(1.0 - o0, 1.0 - o1), min(o2, o3))
    ymin = max(max(-o0, -o1), max(o2 - 1.0, o3 - 1.0))
    y = yaw
    if y > ymax:
        y = max(ymax, 0.0)
        sat[2] = 1.0
    elif y < ymin:
        y = min(ymin, 0.0)
        sat[5] = 1.0
    out_t[0] = min(1.0, max(0.0, o0 + y))
    out_t[1] = min(1.0, max(0.0, o1 + y))
    out_t[2] = min(1.0, max(0.0, o2 - y))
    out_t[3] = min(1.0, max(0.0, o3 - y))


@njit(cache=True)
def uniform(x):
    """Next uniform number in (0, 1) of the generator whose state is ``x[SX_RNG:SX_RNG + 2]``."""
    s1 = (40014.0 * x[SX_RNG]) % RNG_M1
    s2 = (40692.0 * x[SX_RNG + 1]) % RNG_M2
    x[SX_RNG] = s1
    x[SX_RNG + 1] = s2
    z = s1 - s2
    if z < 1.0:
        z += RNG_M1 - 1.0
    return z / RNG_M1


@njit(cache=True)
def gaussian(x):
    """Standard normal number (Box-Muller, cosine branch)."""
    u1 = uniform(x)
    u2 = uniform(x)
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)


@njit(cache=True, inline="always")
def _lpf2p(x, i, c, prm, sample):
    """One sample through PX4's LowPassFilter2p, delay elements ``x[i], x[i + 1]``,
    coefficients ``prm[c:c + 5]`` = (b0, b1, b2, a1, a2)."""
    d0 = sample - x[i] * prm[c + 3] - x[i + 1] * prm[c + 4]
    out = d0 * prm[c] + x[i] * prm[c + 1] + x[i + 1] * prm[c + 2]
    x[i + 1] = x[i]
    x[i] = d0
    return out


@njit(cache=True)
def rate_control(x, w_flu, u, prm, tbuf, sat):
    """One rate-loop tick; writes the motor commands (held until the next tick).

    ``w_flu`` is the true body rate FLU at the tick (converted to FRD here); the setpoint is
    ``u`` (FRD rates, normalized thrust, armed flag). ``tbuf`` (4) and ``sat`` (6) are
    scratch arrays.
    """
    dt = prm[PI_RDT]
    first = x[SX_RK] < 0.5
    noise = prm[PI_GNOISE]
    if noise > 0.0 and x[SX_RNG] < 0.5:
        x[SX_RNG] = prm[PI_GSEED]
        x[SX_RNG + 1] = prm[PI_GSEED + 1]
    for k in range(3):
        # true rate FLU -> FRD: (x, -y, -z)
        raw = w_flu[0] if k == 0 else -w_flu[k]
        if noise > 0.0:
            raw += noise * gaussian(x)
        i = SX_GLP + 2 * k
        if first:
            # PX4's reset: the filter starts at the first sample (d = sample / sum(b))
            v = raw / (prm[PI_GLP] + prm[PI_GLP + 1] + prm[PI_GLP + 2])
            x[i] = v
            x[i + 1] = v
        x[SX_GYRO + k] = _lpf2p(x, i, PI_GLP, prm, raw)
        acc_raw = 0.0 if first else (raw - x[SX_RPREV + k]) / dt
        x[SX_RACC + k] = _lpf2p(x, SX_DLP + 2 * k, PI_DLP, prm, acc_raw)
        x[SX_RPREV + k] = raw
    x[SX_RK] += 1.0
    armed = u[SU_ARMED] > 0.5
    if not armed:
        for k in range(3):
            x[SX_RI + k] = 0.0
            x[SX_TORQ + k] = 0.0
            x[SX_SATP + k] = 0.0
            x[SX_SATN + k] = 0.0
        x[SX_YTQ] = 0.0
        for i in range(4):
            x[SX_UCMD + i] = 0.0
        return
    landed = x[SX_VGND] > 0.5
    for k in range(3):
        rk = x[SX_GYRO + k]  # this tick's filtered gyro, FRD
        sp = u[SU_RATE + k]
        e = sp - rk
        x[SX_TORQ + k] = prm[PI_KP + k] * e + x[SX_RI + k] - prm[PI_KD + k] * x[SX_RACC + k] + prm[PI_KFF + k] * sp
        if landed:
            x[SX_RI + k] = 0.0
            continue
        # anti-windup: freeze in the saturated direction (flags from the previous mix)
        ei = e
        if x[SX_SATP + k] > 0.5 and ei > 0.0:
            ei = 0.0
        if x[SX_SATN + k] > 0.5 and ei < 0.0:
            ei = 0.0
        q = ei / _I_ERR_REF
        ifac = max(0.0, 1.0 - q * q)
        ri = x[SX_RI + k] + ifac * prm[PI_KI + k] * ei * dt
        lim = prm[PI_ILIM + k]
        x[SX_RI + k] = min(lim, max(-lim, ri))
    # PX4's yaw torque low-pass (MC_YAW_TQ_CUTOFF), on the demand the mixer gets
    x[SX_YTQ] += prm[PI_YTQ] * (x[SX_TORQ + 2] - x[SX_YTQ])
    x[SX_TORQ + 2] = x[SX_YTQ]
    mix(x[SX_TORQ], x[SX_TORQ + 1], x[SX_TORQ + 2], u[SU_THRUST], tbuf, sat)
    for k in range(3):
        x[SX_SATP + k] = sat[k]
        x[SX_SATN + k] = sat[3 + k]
    idle = prm[PI_IDLE]
    fac = prm[PI_PXFAC]
    for i in range(4):
        x[SX_UCMD + i] = motor_command(tbuf[i], fac, idle)
