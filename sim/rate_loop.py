"""PX4-like multicopter rate controller and quad-X mixer (numba kernels).

Rate controller (PX4 ``RateControl::update`` of ``mc_rate_control``), per FRD axis:

    e      = rate_sp - rate
    torque = P e + I_int - D ang_acc + FF rate_sp                    (normalized torque)
    I_int += max(0, 1 - (e / 400 deg/s)^2) * I * e * dt,  |I_int| <= int_lim

``ang_acc`` is the finite difference of the measured rate low-passed at ``dgyro_cutoff_hz``
(PX4's IMU_DGYRO_CUTOFF). Anti-windup as PX4: the integrator does not move in a direction in
which the mixer saturated at the previous update; it is reset while landed or disarmed.

Mixer: PX4's legacy ``quad_x`` table (FRD roll, pitch, yaw scales per motor, motors 1..4)

    roll  (-0.7071,  0.7071,  0.7071, -0.7071)
    pitch ( 0.7071, -0.7071,  0.7071, -0.7071)
    yaw   ( 1,       1,      -1,      -1     )

with PX4's priorities when outputs leave [0, 1] ("airmode disabled"): roll/pitch are kept by
reducing the thrust near full throttle and are scaled down near zero throttle (thrust is not
raised), and yaw gets what headroom is left. Every reduction sets the axis's saturation
flag. The per-motor normalized thrust is turned into a motor command with PX4's THR_MDL_FAC
inverse curve and the idle offset: ``u = idle + (1 - idle) * curve_inv(t)``.
"""

from __future__ import annotations

import math

from numba import njit

from sim.params import (
    PI_DGYRO_A, PI_DT, PI_IDLE, PI_ILIM, PI_KD, PI_KFF, PI_KI, PI_KP, PI_PXFAC,
)
from sim.state import (
    SU_ARMED, SU_RATE, SU_THRUST, SX_RACC, SX_RI, SX_RPREV, SX_SATN, SX_SATP, SX_TORQ, SX_UCMD, SX_VGND, SX_W,
)

_S = 0.7071067811865476
MIX_ROLL = (-_S, _S, _S, -_S)
MIX_PITCH = (_S, -_S, _S, -_S)
MIX_YAW = (1.0, 1.0, -1.0, -1.0)
_I_ERR_REF = math.radians(400.0)  # PX4's i_factor reference rate error [rad/s]


@njit(cache=True)
def curve_inv(t, fac):
    """Inverse of ``fac u^2 + (1 - fac) u`` on [0, 1]."""
    if t <= 0.0:
        return 0.0
    if t >= 1.0:
        return 1.0
    if fac <= 1e-12:
        return t
    b = 1.0 - fac
    return (-b + math.sqrt(b * b + 4.0 * fac * t)) / (2.0 * fac)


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
def rate_control(x, u, prm, tbuf, sat):
    """One rate-loop update at the start of a physics step; writes the motor commands.

    Reads the measured body rate from the state (FLU, converted to FRD here), the setpoint
    from ``u`` (FRD rates, normalized thrust, armed flag). ``tbuf`` (4) and ``sat`` (6) are
    scratch arrays.
    """
    dt = prm[PI_DT]
    # measured rate FLU -> FRD: (x, -y, -z)
    r0 = x[SX_W]
    r1 = -x[SX_W + 1]
    r2 = -x[SX_W + 2]
    a = prm[PI_DGYRO_A]
    for k in range(3):
        rk = r0 if k == 0 else (r1 if k == 1 else r2)
        acc_raw = (rk - x[SX_RPREV + k]) / dt
        x[SX_RACC + k] += a * (acc_raw - x[SX_RACC + k])
        x[SX_RPREV + k] = rk
    armed = u[SU_ARMED] > 0.5
    if not armed:
        for k in range(3):
            x[SX_RI + k] = 0.0
            x[SX_TORQ + k] = 0.0
            x[SX_SATP + k] = 0.0
            x[SX_SATN + k] = 0.0
        for i in range(4):
            x[SX_UCMD + i] = 0.0
        return
    landed = x[SX_VGND] > 0.5
    for k in range(3):
        rk = x[SX_RPREV + k]  # this update's measured rate, FRD (stored above)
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
    mix(x[SX_TORQ], x[SX_TORQ + 1], x[SX_TORQ + 2], u[SU_THRUST], tbuf, sat)
    for k in range(3):
        x[SX_SATP + k] = sat[k]
        x[SX_SATN + k] = sat[3 + k]
    idle = prm[PI_IDLE]
    fac = prm[PI_PXFAC]
    for i in range(4):
        x[SX_UCMD + i] = idle + (1.0 - idle) * curve_inv(tbuf[i], fac)
