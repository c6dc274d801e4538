"""The hybrid integrator: rate loop + rotor lag + RK4 + mode switching, as numba kernels.

One physics step of length ``dt`` (:func:`physics_step`):

1. The rate loop (:mod:`sim.physics.rate_loop`) runs on its own clock (``rate_loop.rate_hz``,
   ticks at ``t_first + k T``): at each tick it reads the state and sets the motor commands,
   held until its next tick (zero-order hold, like PX4's output). A tick inside a physics
   step splits the step there (steps 2-3 below run on each part), so the controller's
   sampling does not depend on the physics step and refining the step refines only the
   integration. A scheduled disturbance edge (the start or the end of a step, ramp or pulse,
   :class:`sim.physics.params.ScheduledChange`) inside a step splits it the same way, so a step change
   of b or of the wind acts from its stated time exactly.
2. The right-hand side is evaluated at the step start; the modes it resolves (a taut cable
   whose tension would drop below ``-slack_tension_n`` goes slack, a floor reaction that would
   pull is released: liftoff) become the mode flags, with an event at that time. These
   force guards are continuous in the state (the force passes through zero), so switching at
   a step boundary causes no jump; the right-hand side also resolves them at every RK4 stage,
   so a stage after the zero crossing already uses the right mode.
3. Classical RK4 over the step with the rotor thrusts given in closed form (exact first-order
   lag), then the position guards are checked: slack cable reaching ``|P - p| >= d``, airborne
   load reaching ``z < 0``, airborne vehicle reaching ``z < leg_height``. When one is crossed,
   the crossing time is located by bisection on the step fraction (re-integrating from the
   step start, to 1e-9 s), the state is advanced to it, the impact is applied and the
   remainder of the step is integrated in the new mode (up to 8 events per step): no
   simulated time is lost.
4. Impacts. Cable jerk: inelastic impulse along the cable,
   ``J = (1 + e) u / (1/M + 1/m)`` with ``u = n . (V - v) > 0`` the separating speed;
   ``V -= J n / M``, ``v += J n / m`` (momentum conserved, perpendicular velocities untouched,
   kinetic energy never increases). A vehicle on the ground has ``1/M = 0``. Floor: the load's
   vertical velocity is removed (or reversed with restitution); the vehicle stops on its legs,
   levelled with its yaw kept (a ``crash`` event when too fast or too tilted).
5. While taut, ``|P - p|`` is projected back to ``d`` after every step (mass-weighted, so the
   centre of mass does not move) and the relative velocity along the cable is removed
   (momentum-conserving). The closed-form tension already keeps the constraint to RK4
   accuracy; the projection stops the slow drift.

Chattering and freezing: a taut cable with e = 0 leaves the impact with zero separating
speed, so the position guard cannot fire again until the cable has gone slack through the
tension guard, which needs the relative acceleration to point inwards (``|P - p|`` then
decreases: no immediate re-trigger). With e > 0, impacts slower than ``zeno_speed_m_s`` are
made inelastic, so a bouncing load settles taut after finitely many bounces instead of an
infinite (Zeno) sequence. The slack tolerance keeps a pair in free fall (tension exactly zero)
from flipping modes on round-off. Floor contacts use the same pattern: floor restitution
below the zeno speed is dropped, liftoff is a force guard, and a cable jerk that would lift a
resting load slower than ``load_hop_speed_m_s`` leaves it on the floor (otherwise a dragged
load makes endless micro-hops: jerk, hop, land, slack, jerk...).

A state that becomes non-finite makes :func:`advance` return -1; the Python wrappers raise.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from sim.physics.dynamics import (
    MODE_LOAD_FIXED, MODE_LOAD_STUCK, MODE_TAUT, MODE_VEH_FIXED, N_OUT, OUT_LOAD_NORMAL, OUT_REL_LOAD, OUT_REL_VEH,
    OUT_TENSION, derivatives, next_schedule_edge, rotor_thrust_at,
)
from sim.physics.packing import (
    PI_CRASH_TILT, PI_CRASH_V, PI_D, PI_DT, PI_NSCHED, PI_E, PI_EG, PI_FAC, PI_HOP, PI_LEG, PI_LOAD_ON, PI_M, PI_ML, PI_RDT,
    PI_TMAX, PI_ZENO,
)
from sim.physics.rate_loop import rate_control
from sim.physics.state import (
    EV_CRASH, EV_IMPACT, EV_LOAD_LIFTOFF, EV_LOAD_TOUCHDOWN, EV_OVERFLOW, EV_SLACK, EV_TAUT, EV_VEH_LIFTOFF, EV_VEH_TOUCHDOWN,
    N_Y, SX_ACC, SX_F, SX_LGND, SX_LNORMAL, SX_P, SX_PL, SX_Q, SX_RK, SX_RT0, SX_T, SX_TAUT, SX_TENSION, SX_UCMD, SX_V,
    SX_VGND, SX_VL, SX_W,
)

# ---- scratch of physics_step (make_workspace): rows, and the small buffers of row WS_MISC ------
WS_Y = 0          # the integrated state being advanced (N_Y)
WS_K1 = 1         # RK4 stages (N_Y each)
WS_K2 = 2
WS_K3 = 3
WS_K4 = 4
WS_TMP = 5        # RK4 intermediate state
WS_YTR = 6        # trial state of a step
WS_MISC = 7
N_WS_ROWS = 8
N_WS = 32         # columns
MISC_F0 = 0       # rotor thrusts at the start of a segment [N] (4)
MISC_FC = 4       # rotor thrust targets (commanded) [N] (4)
MISC_TBUF = 12    # per-motor normalized thrusts of the mixer (4)
MISC_SAT = 16     # mixer saturation flags (6)
MISC_V0 = 22      # vehicle velocity at the start of the step [m/s] (3)
MISC_OUT = 25     # derivatives()' out (N_OUT)

G_CABLE = 1
G_LOAD = 2
G_VEH = 4

_MAX_EVENTS_PER_STEP = 8
_T_TOL_S = 1e-9


@njit(cache=True)
def _emit(ev, nev, t, code, value):
    cap = ev.shape[0]
    if nev < cap - 1:
        ev[nev, 0] = t
        ev[nev, 1] = code
        ev[nev, 2] = value
        return nev + 1
    if nev == cap - 1:
        ev[nev, 0] = t
        ev[nev, 1] = EV_OVERFLOW
        ev[nev, 2] = 0.0
        return nev + 1
    return nev


@njit(cache=True)
def _rk4(y, k1, t_abs, tl, h, f0, fc, taut, vg, lg, prm, yout, k2, k3, k4, tmp, aux):
    """One RK4 step of size ``h`` from ``y`` whose derivative ``k1`` is known."""
    hh = 0.5 * h
    for i in range(N_Y):
        tmp[i] = y[i] + hh * k1[i]
    derivatives(tmp, t_abs + hh, tl + hh, f0, fc, taut, vg, lg, prm, k2, aux)
    for i in range(N_Y):
        tmp[i] = y[i] + hh * k2[i]
    derivatives(tmp, t_abs + hh, tl + hh, f0, fc, taut, vg, lg, prm, k3, aux)
    for i in range(N_Y):
        tmp[i] = y[i] + h * k3[i]
    derivatives(tmp, t_abs + h, tl + h, f0, fc, taut, vg, lg, prm, k4, aux)
    h6 = h / 6.0
    for i in range(N_Y):
        yout[i] = y[i] + h6 * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i])


@njit(cache=True)
def _guards(y, taut, vg, lg, prm):
    g = 0
    if prm[PI_LOAD_ON] < 0.5:
        if not vg and y[SX_P + 2] < prm[PI_LEG]:
            g |= G_VEH
        return g
    if not taut:
        rx = y[SX_P] - y[SX_PL]
        ry = y[SX_P + 1] - y[SX_PL + 1]
        rz = y[SX_P + 2] - y[SX_PL + 2]
        d = prm[PI_D]
        if rx * rx + ry * ry + rz * rz > d * d:
            g |= G_CABLE
    if not lg and y[SX_PL + 2] < 0.0:
        g |= G_LOAD
    if not vg and y[SX_P + 2] < prm[PI_LEG]:
        g |= G_VEH
    return g


@njit(cache=True)
def _project_cable(y, vg, lg, prm):
    """Put ``|P - p|`` back to d and remove the relative velocity along the cable
    (mass-weighted: centre of mass and momentum unchanged)."""
    d = prm[PI_D]
    iM = 0.0 if vg else 1.0 / prm[PI_M]
    im = 1.0 / prm[PI_ML]
    wq = iM / (iM + im)
    wl = im / (iM + im)
    rx = y[SX_P] - y[SX_PL]
    ry = y[SX_P + 1] - y[SX_PL + 1]
    rz = y[SX_P + 2] - y[SX_PL + 2]
    rn = math.sqrt(rx * rx + ry * ry + rz * rz)
    if rn < 1e-12:
        return
    nx, ny, nz = rx / rn, ry / rn, rz / rn
    dl = rn - d
    y[SX_P] -= wq * dl * nx
    y[SX_P + 1] -= wq * dl * ny
    y[SX_P + 2] -= wq * dl * nz
    y[SX_PL] += wl * dl * nx
    y[SX_PL + 1] += wl * dl * ny
    y[SX_PL + 2] += wl * dl * nz
    if lg:
        y[SX_PL + 2] = 0.0
    ur = nx * (y[SX_V] - y[SX_VL]) + ny * (y[SX_V + 1] - y[SX_VL + 1]) + nz * (y[SX_V + 2] - y[SX_VL + 2])
    y[SX_V] -= wq * ur * nx
    y[SX_V + 1] -= wq * ur * ny
    y[SX_V + 2] -= wq * ur * nz
    y[SX_VL] += wl * ur * nx
    y[SX_VL + 1] += wl * ur * ny
    y[SX_VL + 2] += wl * ur * nz
    if lg:
        y[SX_VL + 2] = 0.0


@njit(cache=True)
def _cable_jerk(y, x, prm, t, ev, nev):
    """The cable reaches full length (or is taut when a contact changed the velocities):
    inelastic impulse if the ends separate, slack if they approach."""
    vg = x[SX_VGND] > 0.5
    lg = x[SX_LGND] > 0.5
    rx = y[SX_P] - y[SX_PL]
    ry = y[SX_P + 1] - y[SX_PL + 1]
    rz = y[SX_P + 2] - y[SX_PL + 2]
    rn = math.sqrt(rx * rx + ry * ry + rz * rz)
    if rn < 1e-12:
        return nev
    nx, ny, nz = rx / rn, ry / rn, rz / rn
    ur = nx * (y[SX_V] - y[SX_VL]) + ny * (y[SX_V + 1] - y[SX_VL + 1]) + nz * (y[SX_V + 2] - y[SX_VL + 2])
    was_taut = x[SX_TAUT] > 0.5
    if ur > 0.0:
        e = prm[PI_E]
        if ur < prm[PI_ZENO]:
            e = 0.0
        iM = 0.0 if vg else 1.0 / prm[PI_M]
        im = 1.0 / prm[PI_ML]
        J = (1.0 + e) * ur / (iM + im)
        # a jerk that would barely lift a resting load leaves it on the floor, which takes the
        # vertical part (impulse along the cable with the load's v_z held at zero)
        floor_holds = lg and J * im * nz < prm[PI_HOP]
        if floor_holds:
            den = iM + im * (1.0 - nz * nz)
            J = (1.0 + e) * ur / den if den > 1e-12 else 0.0
        y[SX_V] -= J * iM * nx
        y[SX_V + 1] -= J * iM * ny
        y[SX_V + 2] -= J * iM * nz
        y[SX_VL] += J * im * nx
        y[SX_VL + 1] += J * im * ny
        if floor_holds:
            y[SX_VL + 2] = 0.0
        else:
            y[SX_VL + 2] += J * im * nz
        nev = _emit(ev, nev, t, EV_IMPACT, J)
        if lg and not floor_holds:
            if y[SX_VL + 2] > 0.0:
                x[SX_LGND] = 0.0
                nev = _emit(ev, nev, t, EV_LOAD_LIFTOFF, 0.0)
            else:
                y[SX_VL + 2] = 0.0
        if e > 0.0:
            if was_taut:
                x[SX_TAUT] = 0.0
                nev = _emit(ev, nev, t, EV_SLACK, 0.0)
        else:
            if not was_taut:
                nev = _emit(ev, nev, t, EV_TAUT, J)
            x[SX_TAUT] = 1.0
            _project_cable(y, vg, x[SX_LGND] > 0.5, prm)
    elif was_taut:
        if ur < -1e-12:
            # a contact changed the velocities and the ends now approach: the cable slackens
            x[SX_TAUT] = 0.0
            nev = _emit(ev, nev, t, EV_SLACK, 0.0)
    elif ur < -1e-12:
        # slack and already moving inwards (round-off put |P - p| a hair over d right after a
        # bounce): stay slack, put the length back to d, keep the velocities
        _clamp_length(y, vg, lg, prm)
    else:
        # reached full length with no separating speed (grazing): taut with no impulse; the
        # tension guard decides at the next evaluation
        x[SX_TAUT] = 1.0
        nev = _emit(ev, nev, t, EV_TAUT, 0.0)
        _project_cable(y, vg, lg, prm)
    return nev


@njit(cache=True)
def _clamp_length(y, vg, lg, prm):
    """Positions only: ``|P - p|`` back to d (mass-weighted)."""
    d = prm[PI_D]
    iM = 0.0 if vg else 1.0 / prm[PI_M]
    im = 1.0 / prm[PI_ML]
    rx = y[SX_P] - y[SX_PL]
    ry = y[SX_P + 1] - y[SX_PL + 1]
    rz = y[SX_P + 2] - y[SX_PL + 2]
    rn = math.sqrt(rx * rx + ry * ry + rz * rz)
    if rn <= d:
        return
    dl = (rn - d) / rn
    wq = iM / (iM + im)
    wl = im / (iM + im)
    y[SX_P] -= wq * dl * rx
    y[SX_P + 1] -= wq * dl * ry
    y[SX_P + 2] -= wq * dl * rz
    y[SX_PL] += wl * dl * rx
    y[SX_PL + 1] += wl * dl * ry
    if not lg:
        y[SX_PL + 2] += wl * dl * rz


@njit(cache=True)
def _apply_guards(y, x, gb, t, prm, ev, nev):
    if gb & G_VEH:
        qw, qx, qy, qz = y[SX_Q], y[SX_Q + 1], y[SX_Q + 2], y[SX_Q + 3]
        r33 = 1.0 - 2.0 * (qx * qx + qy * qy)
        speed = math.sqrt(y[SX_V] * y[SX_V] + y[SX_V + 1] * y[SX_V + 1] + y[SX_V + 2] * y[SX_V + 2])
        tilt = math.acos(min(1.0, max(-1.0, r33)))
        nev = _emit(ev, nev, t, EV_VEH_TOUCHDOWN, speed)
        if speed > prm[PI_CRASH_V] or tilt > prm[PI_CRASH_TILT]:
            nev = _emit(ev, nev, t, EV_CRASH, speed)
        yaw = math.atan2(2.0 * (qx * qy + qw * qz), 1.0 - 2.0 * (qy * qy + qz * qz))
        y[SX_P + 2] = prm[PI_LEG]
        for k in range(3):
            y[SX_V + k] = 0.0
            y[SX_W + k] = 0.0
        y[SX_Q] = math.cos(0.5 * yaw)
        y[SX_Q + 1] = 0.0
        y[SX_Q + 2] = 0.0
        y[SX_Q + 3] = math.sin(0.5 * yaw)
        x[SX_VGND] = 1.0
        if x[SX_TAUT] > 0.5:
            nev = _cable_jerk(y, x, prm, t, ev, nev)
    if gb & G_LOAD:
        vz = y[SX_VL + 2]
        nev = _emit(ev, nev, t, EV_LOAD_TOUCHDOWN, -vz)
        y[SX_PL + 2] = 0.0
        eg = prm[PI_EG]
        if eg > 0.0 and -vz * eg > prm[PI_ZENO]:
            y[SX_VL + 2] = -eg * vz
        else:
            y[SX_VL + 2] = 0.0
            x[SX_LGND] = 1.0
        if x[SX_TAUT] > 0.5:
            nev = _cable_jerk(y, x, prm, t, ev, nev)
    if gb & G_CABLE:
        nev = _cable_jerk(y, x, prm, t, ev, nev)
    return nev


@njit(cache=True)
def _stop_load(y, taut, vg):
    """A load that sticks to the floor: its residual horizontal velocity (below the friction
    regularisation speed) is removed, and with a taut cable the vehicle loses the relative
    velocity along the cable this made (the stuck load does not move)."""
    y[SX_VL] = 0.0
    y[SX_VL + 1] = 0.0
    if taut and not vg:
        rx = y[SX_P] - y[SX_PL]
        ry = y[SX_P + 1] - y[SX_PL + 1]
        rz = y[SX_P + 2] - y[SX_PL + 2]
        rn = math.sqrt(rx * rx + ry * ry + rz * rz)
        if rn < 1e-12:
            return
        nx, ny, nz = rx / rn, ry / rn, rz / rn
        ur = nx * (y[SX_V] - y[SX_VL]) + ny * (y[SX_V + 1] - y[SX_VL + 1]) + nz * (y[SX_V + 2] - y[SX_VL + 2])
        y[SX_V] -= ur * nx
        y[SX_V + 1] -= ur * ny
        y[SX_V + 2] -= ur * nz


@njit(cache=True)
def _set_modes(x, mode, t, aux, ev, nev):
    """Adopt the modes resolved by the right-hand side (they only relax)."""
    if x[SX_TAUT] > 0.5 and not (mode & MODE_TAUT):
        x[SX_TAUT] = 0.0
        nev = _emit(ev, nev, t, EV_SLACK, 0.0)
    if x[SX_LGND] > 0.5 and not (mode & MODE_LOAD_FIXED):
        x[SX_LGND] = 0.0
        nev = _emit(ev, nev, t, EV_LOAD_LIFTOFF, aux[OUT_REL_LOAD])
    if x[SX_VGND] > 0.5 and not (mode & MODE_VEH_FIXED):
        x[SX_VGND] = 0.0
        nev = _emit(ev, nev, t, EV_VEH_LIFTOFF, aux[OUT_REL_VEH])
    return nev


@njit(cache=True)
def _integrate(x, y, ta, h_total, f0, fc, prm, ws, ev, nev):
    """Integrate ``y`` over ``h_total`` from absolute time ``ta`` with the rotor commands held
    (``f0``: thrusts at ``ta``, ``fc``: their targets), switching modes and locating events."""
    k1 = ws[WS_K1]
    k2 = ws[WS_K2]
    k3 = ws[WS_K3]
    k4 = ws[WS_K4]
    tmp = ws[WS_TMP]
    ytr = ws[WS_YTR]
    aux = ws[WS_MISC][MISC_OUT:MISC_OUT + N_OUT]
    tl = 0.0
    rem = h_total
    for it in range(_MAX_EVENTS_PER_STEP):
        taut = x[SX_TAUT] > 0.5
        vg = x[SX_VGND] > 0.5
        lg = x[SX_LGND] > 0.5
        mode = derivatives(y, ta + tl, tl, f0, fc, taut, vg, lg, prm, k1, aux)
        nev = _set_modes(x, mode, ta + tl, aux, ev, nev)
        taut = x[SX_TAUT] > 0.5
        vg = x[SX_VGND] > 0.5
        lg = x[SX_LGND] > 0.5
        if (mode & MODE_LOAD_STUCK) and (y[SX_VL] != 0.0 or y[SX_VL + 1] != 0.0):
            _stop_load(y, taut, vg)
            derivatives(y, ta + tl, tl, f0, fc, taut, vg, lg, prm, k1, aux)
        _rk4(y, k1, ta + tl, tl, rem, f0, fc, taut, vg, lg, prm, ytr, k2, k3, k4, tmp, aux)
        gb = _guards(ytr, taut, vg, lg, prm)
        if gb == 0 or it == _MAX_EVENTS_PER_STEP - 1:
            for i in range(N_Y):
                y[i] = ytr[i]
            break
        # locate the first crossing inside [0, rem] by bisection on the step fraction
        lo = 0.0
        hi = 1.0
        while (hi - lo) * rem > _T_TOL_S:
            mid = 0.5 * (lo + hi)
            _rk4(y, k1, ta + tl, tl, mid * rem, f0, fc, taut, vg, lg, prm, ytr, k2, k3, k4, tmp, aux)
            g = _guards(ytr, taut, vg, lg, prm)
            if g != 0:
                hi = mid
                gb = g
            else:
                lo = mid
        h = lo * rem
        if h > 0.0:
            _rk4(y, k1, ta + tl, tl, h, f0, fc, taut, vg, lg, prm, ytr, k2, k3, k4, tmp, aux)
            for i in range(N_Y):
                y[i] = ytr[i]
        tl += h
        rem -= h
        nev = _apply_guards(y, x, gb, ta + tl, prm, ev, nev)
        if rem <= 0.0:
            break
    return nev


@njit(cache=True)
def physics_step(x, u, prm, ws, ev, nev):
    """Advance the flat state ``x`` by one physics step ``dt`` with input ``u`` held.

    The rate loop ticks on its own clock (``t_k = t_first + k T``): a tick inside the step
    splits it there; the motor commands of a tick hold until the next one."""
    dt = prm[PI_DT]
    rdt = prm[PI_RDT]
    y = ws[WS_Y]
    misc = ws[WS_MISC]
    f0 = misc[MISC_F0:MISC_F0 + 4]
    fc = misc[MISC_FC:MISC_FC + 4]
    tbuf = misc[MISC_TBUF:MISC_TBUF + 4]
    sat = misc[MISC_SAT:MISC_SAT + 6]
    v0 = misc[MISC_V0:MISC_V0 + 3]
    tmax = prm[PI_TMAX]
    fac = prm[PI_FAC]
    for i in range(N_Y):
        y[i] = x[i]
    v0[0] = y[SX_V]
    v0[1] = y[SX_V + 1]
    v0[2] = y[SX_V + 2]
    t0 = x[SX_T]
    seg = 0.0  # start of the current segment, from t0 [s]
    for _ in range(100000):
        # the rate-loop ticks due now (a tick within 1e-9 s of a step boundary is taken there)
        for _k in range(64):
            if x[SX_RT0] + x[SX_RK] * rdt > t0 + seg + _T_TOL_S:
                break
            rate_control(x, y[SX_W:SX_W + 3], u, prm, tbuf, sat)
        for i in range(4):
            f0[i] = x[SX_F + i]
            uc = x[SX_UCMD + i]
            fc[i] = tmax * (fac * uc * uc + (1.0 - fac) * uc)
        tick = x[SX_RT0] + x[SX_RK] * rdt - t0
        end = dt if tick >= dt - _T_TOL_S else tick
        # a scheduled disturbance edge inside the segment splits it there
        if prm[PI_NSCHED] > 0.0:
            edge = next_schedule_edge(prm, t0 + seg, t0 + end)
            if edge < math.inf:
                end = edge - t0
        nev = _integrate(x, y, t0 + seg, end - seg, f0, fc, prm, ws, ev, nev)
        # rotor thrusts at the end of the segment: the exact solution of the lag
        for i in range(4):
            x[SX_F + i] = rotor_thrust_at(f0, fc, end - seg, prm, i)
        seg = end
        if seg >= dt:
            break
    # contacts hold exactly; the constraint is projected back
    if x[SX_VGND] > 0.5:
        y[SX_P + 2] = prm[PI_LEG]
        for k in range(3):
            y[SX_V + k] = 0.0
            y[SX_W + k] = 0.0
    if x[SX_LGND] > 0.5:
        y[SX_PL + 2] = 0.0
        y[SX_VL + 2] = 0.0
    if x[SX_TAUT] > 0.5:
        _project_cable(y, x[SX_VGND] > 0.5, x[SX_LGND] > 0.5, prm)
    qn = math.sqrt(y[SX_Q] * y[SX_Q] + y[SX_Q + 1] * y[SX_Q + 1] + y[SX_Q + 2] * y[SX_Q + 2] + y[SX_Q + 3] * y[SX_Q + 3])
    for k in range(4):
        y[SX_Q + k] /= qn
    for i in range(N_Y):
        x[i] = y[i]
    x[SX_T] = t0 + dt
    for k in range(3):
        x[SX_ACC + k] = (y[SX_V + k] - v0[k]) / dt
    return nev


@njit(cache=True)
def initial_jerk(x, prm, ev):
    """An initial state with a slack cable at full length whose ends separate: the cable's
    jerk at the initial time (impulse, restitution, events); returns the event rows."""
    if x[SX_TAUT] > 0.5 or prm[PI_LOAD_ON] < 0.5:
        return 0
    rx = x[SX_P] - x[SX_PL]
    ry = x[SX_P + 1] - x[SX_PL + 1]
    rz = x[SX_P + 2] - x[SX_PL + 2]
    d = prm[PI_D]
    rn = math.sqrt(rx * rx + ry * ry + rz * rz)
    if rn < d * (1.0 - 1e-9) or rn < 1e-12:
        return 0
    ur = (rx * (x[SX_V] - x[SX_VL]) + ry * (x[SX_V + 1] - x[SX_VL + 1]) + rz * (x[SX_V + 2] - x[SX_VL + 2])) / rn
    if ur <= 0.0:
        return 0
    return _cable_jerk(x[:N_Y], x, prm, x[SX_T], ev, 0)


@njit(cache=True)
def make_workspace():
    """Scratch of :func:`physics_step` (layout: the ``WS_*`` rows and ``MISC_*`` buffers)."""
    return np.zeros((N_WS_ROWS, N_WS))


@njit(cache=True)
def _outputs(x, prm, ws):
    """Tension and floor reaction at the current state (for the named state)."""
    misc = ws[WS_MISC]
    f0 = misc[MISC_F0:MISC_F0 + 4]
    aux = misc[MISC_OUT:MISC_OUT + N_OUT]
    for i in range(4):
        f0[i] = x[SX_F + i]
    derivatives(x[:N_Y], x[SX_T], 0.0, f0, f0, x[SX_TAUT] > 0.5, x[SX_VGND] > 0.5, x[SX_LGND] > 0.5, prm,
                ws[WS_K1], aux)
    x[SX_TENSION] = aux[OUT_TENSION]
    x[SX_LNORMAL] = aux[OUT_LOAD_NORMAL]


@njit(cache=True)
def _finite(x):
    """The kernel form of :func:`app.core.validation.all_finite` on the integrated part of
    the state, ``x[:N_Y]`` (that one is plain Python, which numba does not compile)."""
    for i in range(N_Y):
        if not math.isfinite(x[i]):
            return False
    return True


@njit(cache=True)
def advance(x, u, prm, n, ev, ws):
    """Advance ``n`` physics steps with the input held; returns the number of event rows,
    or -1 when the state became non-finite (the wrapper raises; it never silently goes on)."""
    nev = 0
    for _ in range(n):
        nev = physics_step(x, u, prm, ws, ev, nev)
    if not _finite(x):
        return -1
    _outputs(x, prm, ws)
    return nev


@njit(cache=True, parallel=True)
def advance_batch(X, U, PRM, n, EVC):
    """Advance every row of ``X`` by ``n`` steps (rows independent, run in parallel).
    ``EVC[i, code]`` accumulates vehicle ``i``'s event counts by code."""
    N = X.shape[0]
    for i in prange(N):
        ws = make_workspace()
        ev = np.zeros((EVC.shape[1] + 8, 3))
        xi = X[i]
        ui = U[i]
        pi = PRM[i]
        for _ in range(n):
            nev = physics_step(xi, ui, pi, ws, ev, 0)
            for j in range(nev):
                c = int(ev[j, 1])
                if c < EVC.shape[1]:
                    EVC[i, c] += 1
        _outputs(xi, pi, ws)
