"""Pure right-hand sides of the vehicle + cable + load model (numba kernels).

Model (world z up, body FLU, ground z = 0):

* Vehicle, a rigid body of mass M and inertia J = diag(Jxx, Jyy, Jzz):
  ``M V' = (sum f_i + b(t)) R e3 - M g e3 - c_v (V - w(t)) - tension * n`` and
  ``J omega' = tau_rotors - omega x J omega``, ``q' = q (x) (0, omega) / 2``.
* Rotors in PX4's quad-X order: each thrust follows a first-order lag towards its command,
  solved exactly within a step: ``f(t) = f_cmd + (f_0 - f_cmd) exp(-t / tau)`` (``tau_up`` when
  spinning up, ``tau_down`` when spinning down). Torques, FLU:
  ``tau_x = y (f2 + f3 - f1 - f4)``, ``tau_y = -x (f1 + f3 - f2 - f4)``,
  ``tau_z = k_m (-f1 - f2 + f3 + f4)`` (motors 1, 2 turn CCW).
* Load, a point mass m on a massless cable of length d from the vehicle's centre of mass:
  ``m v' = -m g e3 - c_l (v - w(t)) + tension * n (+ floor reaction)``, ``n = (P - p) / |P - p|``.
* Cable taut: the tension keeps ``d^2/dt^2 |P - p|^2 = 0``:
  ``n . (a_P - a_p) + |V - v|^2 / |P - p| = 0`` with ``a_P - a_p = A0 + tension A1`` affine in
  the tension, so ``tension = -(n . A0 + |V - v|^2 / |P - p|) / (n . A1)`` (closed form; with
  both bodies free ``tension = mu (n . (F_P / M - F_p / m) + |V - v|^2 / |P - p|)``,
  ``mu = M m / (M + m)``).
* Contacts: a vehicle on its legs is fixed (infinite mass in the formula above); a load on
  the floor has ``p_z' = v_z' = 0``, normal force ``N = -(F_p,z + tension n_z)`` and Coulomb
  friction with one coefficient ``mu_f`` for sticking and sliding. Stuck (a load slower than
  ``v_reg`` whose holding friction, the horizontal force on it, is within ``mu_f N``): its
  horizontal acceleration is zero (the hybrid integrator zeroes the residual velocity, at most
  ``v_reg``, when the load sticks). Sliding: friction ``-mu_f N s`` with ``s`` the unit
  velocity at ``|v_h| >= v_reg`` and, below, the unit of ``v_h + (v_reg - |v_h|) t`` with
  ``t`` the unit horizontal force that broke the stuck guess: at breakaway (``v_h = 0``)
  the friction is still ``mu_f N`` against the pull, continuous with the stuck friction at
  its limit (no drop in tension).

Complementarity is resolved at every evaluation of the right-hand side
(:func:`derivatives`): a taut cable whose closed-form tension would be below
``-slack_tension_n`` is treated as slack; a stuck load whose holding friction exceeds
``mu_f N`` (or whose N would be negative) slides; a floor reaction that would pull in the
mode that holds is dropped (the body lifts). The friction capacity is tested before the
floor is released: a load dragged from rest slides, it does not lift off while the cable's
vertical pull is below its weight. The modes only relax (fixed -> free, stuck -> sliding,
taut -> slack), so the resolution takes at most five passes. The hybrid integrator
(:mod:`sim.physics.hybrid`) takes the resolved modes at the start of each step as the new mode flags.
"""

from __future__ import annotations

import math

from numba import njit

import sim.physics.state  # noqa: F401 - imported for its effect: checks the kernels' on-disk cache before any kernel is defined
from sim.physics.packing import (
    N_GUST, PI_B0, PI_BDRIFT, PI_BMAX, PI_CDL, PI_CDV, PI_G, PI_GUST_A, PI_GUST_PH, PI_GUST_REF, PI_GUST_SIG0,
    PI_GUST_W, PI_GUSTON, PI_J, PI_KM, PI_LOAD_ON, PI_M, PI_ML, PI_MU, PI_NSCHED, PI_RX, PI_RY, PI_SCHED, PI_TAU_DN,
    PI_TAU_UP, PI_TSLACK, PI_VREG, PI_WIND, SC_DB, SC_DSIG, SC_DW, SC_KIND, SC_T0, SC_T1, SCHED_W,
)
from sim.physics.params import SCHEDULE_TOL_S
from sim.physics.state import N_Y, SX_P, SX_PL, SX_Q, SX_V, SX_VL, SX_W

# What derivatives() writes to its ``out`` (6): written here and read by name elsewhere.
OUT_TENSION = 0      # cable tension [N]
OUT_LOAD_NORMAL = 1  # floor normal force on the load [N]
OUT_VEH_NORMAL = 2   # floor normal force on the vehicle [N]
OUT_THRUST_SUM = 3   # total rotor thrust [N]
OUT_REL_LOAD = 4     # net upward force on the load at a floor switch [N]
OUT_REL_VEH = 5      # net upward force on the vehicle at a floor switch [N]
N_OUT = 6

# Bits of the resolved mode returned by derivatives().
MODE_TAUT = 1
MODE_VEH_FIXED = 2
MODE_LOAD_FIXED = 4
MODE_LOAD_STUCK = 8  # on the floor and held by static friction


@njit(cache=True, inline="always")
def rotor_thrust_at(f0, fc, t_local, prm, i):
    """Exact first-order lag: thrust [N] of rotor ``i`` ``t_local`` [s] after the step start."""
    tau = prm[PI_TAU_UP] if fc[i] > f0[i] else prm[PI_TAU_DN]
    return fc[i] + (f0[i] - fc[i]) * math.exp(-t_local / tau)


@njit(cache=True, inline="always")
def schedule_weight(prm, j, t_s, t_edge_s):
    """Fraction in effect of scheduled change ``j`` (:class:`sim.physics.params.ScheduledChange`):
    a ramp at ``t_s``; the edges of a step or a pulse at ``t_edge_s``, the start of the
    integration segment (the hybrid integrator splits its steps at every edge, so the whole
    segment sees one side of it; an edge within ``SCHEDULE_TOL_S`` of the start is in effect)."""
    row = PI_SCHED + j * SCHED_W
    t0 = prm[row + SC_T0]
    kind = prm[row + SC_KIND]
    if kind == 1.0:
        t1 = prm[row + SC_T1]
        if t_s <= t0:
            return 0.0
        if t_s >= t1:
            return 1.0
        return (t_s - t0) / (t1 - t0)
    if t_edge_s < t0 - SCHEDULE_TOL_S:
        return 0.0
    if kind == 2.0 and t_edge_s >= prm[row + SC_T1] - SCHEDULE_TOL_S:
        return 0.0
    return 1.0


@njit(cache=True)
def thrust_disturbance(t_s, prm, t_edge_s):
    """``b(t) = b0 + clip(drift * t, -max, max) + scheduled changes`` [N] along body z
    (``t_edge_s``: see :func:`schedule_weight`)."""
    dr = prm[PI_BDRIFT] * t_s
    m = prm[PI_BMAX]
    if dr > m:
        dr = m
    elif dr < -m:
        dr = -m
    b = prm[PI_B0] + dr
    for j in range(int(prm[PI_NSCHED])):
        db = prm[PI_SCHED + j * SCHED_W + SC_DB]
        if db != 0.0:
            b += db * schedule_weight(prm, j, t_s, t_edge_s)
    return b


@njit(cache=True)
def wind_component(t_s, prm, k, t_edge_s):
    """Wind velocity along world axis ``k`` [m/s] at ``t_s``: mean + sum of gust sinusoids
    scaled to the gust rms, both with their scheduled changes."""
    w = prm[PI_WIND + k]
    sig = prm[PI_GUST_SIG0]
    for j in range(int(prm[PI_NSCHED])):
        row = PI_SCHED + j * SCHED_W
        dw = prm[row + SC_DW + k]
        ds = prm[row + SC_DSIG]
        if dw != 0.0 or ds != 0.0:
            f = schedule_weight(prm, j, t_s, t_edge_s)
            w += dw * f
            sig += ds * f
    if prm[PI_GUSTON] > 0.5:
        gf = sig / prm[PI_GUST_REF]  # exactly 1 without a scheduled gust change
        base = k * N_GUST
        for j in range(N_GUST):
            w += (gf * prm[PI_GUST_A + base + j]) * math.sin(prm[PI_GUST_W + base + j] * t_s
                                                             + prm[PI_GUST_PH + base + j])
    return w


@njit(cache=True)
def next_schedule_edge(prm, t_from_s, t_to_s):
    """The first scheduled start or end in ``(t_from_s + tol, t_to_s - tol)``, else ``inf``."""
    t_next = math.inf
    for j in range(int(prm[PI_NSCHED])):
        row = PI_SCHED + j * SCHED_W
        for t_e in (prm[row + SC_T0], prm[row + SC_T1]):
            if t_from_s + SCHEDULE_TOL_S < t_e < t_to_s - SCHEDULE_TOL_S and t_e < t_next:
                t_next = t_e
    return t_next


@njit(cache=True)
def derivatives(y, t_abs, t_local, f0, fc, taut, veh_gnd, load_gnd, prm, dy, out):
    """Right-hand side ``dy = f(y)`` of the 19 integrated states (see :mod:`sim.physics.state`).

    ``out`` (6) receives ``[tension_n, load_normal_n, vehicle_normal_n, total_rotor_thrust_n,
    load_release_n, vehicle_release_n]``: the last two are the net upward force [N] on a body
    whose floor contact this evaluation released (0 otherwise).
    Returns the resolved mode bits (``MODE_*``) for this evaluation.
    """
    M = prm[PI_M]
    m = prm[PI_ML]
    g = prm[PI_G]
    cdv = prm[PI_CDV]
    cdl = prm[PI_CDL]
    # --- rotors (exact lag) and thrust along body z
    f1 = rotor_thrust_at(f0, fc, t_local, prm, 0)
    f2 = rotor_thrust_at(f0, fc, t_local, prm, 1)
    f3 = rotor_thrust_at(f0, fc, t_local, prm, 2)
    f4 = rotor_thrust_at(f0, fc, t_local, prm, 3)
    fsum = f1 + f2 + f3 + f4
    t_edge = t_abs - t_local  # the start of the integration segment (see schedule_weight)
    T = fsum + thrust_disturbance(t_abs, prm, t_edge)
    qw, qx, qy, qz = y[SX_Q], y[SX_Q + 1], y[SX_Q + 2], y[SX_Q + 3]
    # third column of R(q): the thrust axis in world
    r13 = 2.0 * (qx * qz + qw * qy)
    r23 = 2.0 * (qy * qz - qw * qx)
    r33 = 1.0 - 2.0 * (qx * qx + qy * qy)
    # --- wind (world)
    wx = wind_component(t_abs, prm, 0, t_edge)
    wy = wind_component(t_abs, prm, 1, t_edge)
    wz = wind_component(t_abs, prm, 2, t_edge)
    # --- external forces (no cable, no contact)
    Fqx = T * r13 - cdv * (y[SX_V] - wx)
    Fqy = T * r23 - cdv * (y[SX_V + 1] - wy)
    Fqz = T * r33 - M * g - cdv * (y[SX_V + 2] - wz)
    Flx = -cdl * (y[SX_VL] - wx)
    Fly = -cdl * (y[SX_VL + 1] - wy)
    Flz = -m * g - cdl * (y[SX_VL + 2] - wz)
    # --- cable geometry
    rx = y[SX_P] - y[SX_PL]
    ry = y[SX_P + 1] - y[SX_PL + 1]
    rz = y[SX_P + 2] - y[SX_PL + 2]
    rn = math.sqrt(rx * rx + ry * ry + rz * rz)
    if rn > 1e-12:
        nx, ny, nz = rx / rn, ry / rn, rz / rn
    else:
        nx, ny, nz = 0.0, 0.0, 1.0
        rn = 1e-12
    rvx = y[SX_V] - y[SX_VL]
    rvy = y[SX_V + 1] - y[SX_VL + 1]
    rvz = y[SX_V + 2] - y[SX_VL + 2]
    rv2 = rvx * rvx + rvy * rvy + rvz * rvz
    # Floor contact of the load (Coulomb friction, one coefficient mu for sticking and sliding).
    # Stuck: horizontal acceleration zero, friction whatever holds it, within mu N. Sliding:
    # friction mu N against the direction s: the velocity's at |v_h| >= v_reg; below, the
    # velocity blended with the direction of the applied tangential force t (so that at
    # breakaway, v_h = 0, the friction is still mu N against the pull: no drop in tension).
    vreg = prm[PI_VREG]
    mu = prm[PI_MU]
    vh2 = y[SX_VL] * y[SX_VL] + y[SX_VL + 1] * y[SX_VL + 1]
    stick = load_gnd and vh2 < vreg * vreg
    sx = 0.0
    sy = 0.0
    if load_gnd and not stick:
        vh = math.sqrt(vh2)
        sx = y[SX_VL] / vh
        sy = y[SX_VL + 1] / vh

    load_on = prm[PI_LOAD_ON] > 0.5  # a bare vehicle: no cable, the load's slots stay still
    cable = taut and load_on
    vfix = veh_gnd
    lfix = load_gnd and load_on
    tension = 0.0
    nload = 0.0
    nveh = 0.0
    rel_load = 0.0
    rel_veh = 0.0
    for _ in range(6):
        tension = 0.0
        if cable:
            iM = 0.0 if vfix else 1.0 / M
            # load acceleration a_l = a_l0 + tension * a_l1
            if lfix and stick:
                al0x = 0.0
                al0y = 0.0
                al0z = 0.0
                al1x = 0.0
                al1y = 0.0
                al1z = 0.0
            elif lfix:
                al0x = (Flx + mu * Flz * sx) / m
                al0y = (Fly + mu * Flz * sy) / m
                al0z = 0.0
                al1x = (nx + mu * nz * sx) / m
                al1y = (ny + mu * nz * sy) / m
                al1z = 0.0
            else:
                al0x, al0y, al0z = Flx / m, Fly / m, Flz / m
                al1x, al1y, al1z = nx / m, ny / m, nz / m
            A0x = iM * Fqx - al0x
            A0y = iM * Fqy - al0y
            A0z = iM * Fqz - al0z
            A1x = -iM * nx - al1x
            A1y = -iM * ny - al1y
            A1z = -iM * nz - al1z
            den = nx * A1x + ny * A1y + nz * A1z
            if den < -1e-12:
                tension = -(nx * A0x + ny * A0y + nz * A0z + rv2 / rn) / den
            else:
                tension = 0.0  # the cable cannot be tensioned in this configuration
            if tension < -prm[PI_TSLACK]:
                cable = False
                continue
        nload = 0.0
        if lfix:
            nload = -(Flz + tension * nz)
            if stick:
                # the friction that holds the load, against its capacity mu N (tested before
                # the normal force: a stuck guess that fails slides, it does not lift)
                ftx = Flx + tension * nx
                fty = Fly + tension * ny
                ft2 = ftx * ftx + fty * fty
                if nload < 0.0 or ft2 > (mu * nload) ** 2:
                    stick = False
                    # sliding direction: velocity blended with the applied tangential force
                    ft = math.sqrt(ft2)
                    vh = math.sqrt(vh2)
                    wx = y[SX_VL]
                    wy = y[SX_VL + 1]
                    if ft > 0.0:
                        wx += (vreg - vh) * ftx / ft
                        wy += (vreg - vh) * fty / ft
                    wn = math.sqrt(wx * wx + wy * wy)
                    if wn > 1e-15:
                        sx = wx / wn
                        sy = wy / wn
                    continue
            if nload < 0.0:
                lfix = False
                rel_load = -nload
                continue
        nveh = 0.0
        if vfix:
            nveh = -(Fqz - tension * nz)
            if nveh < 0.0:
                vfix = False
                rel_veh = -nveh
                continue
        break

    # --- vehicle
    if vfix:
        for k in range(SX_P, SX_PL):
            dy[k] = 0.0
    else:
        iM = 1.0 / M
        dy[SX_P] = y[SX_V]
        dy[SX_P + 1] = y[SX_V + 1]
        dy[SX_P + 2] = y[SX_V + 2]
        dy[SX_V] = iM * (Fqx - tension * nx)
        dy[SX_V + 1] = iM * (Fqy - tension * ny)
        dy[SX_V + 2] = iM * (Fqz - tension * nz)
        wbx, wby, wbz = y[SX_W], y[SX_W + 1], y[SX_W + 2]
        dy[SX_Q] = 0.5 * (-qx * wbx - qy * wby - qz * wbz)
        dy[SX_Q + 1] = 0.5 * (qw * wbx + qy * wbz - qz * wby)
        dy[SX_Q + 2] = 0.5 * (qw * wby - qx * wbz + qz * wbx)
        dy[SX_Q + 3] = 0.5 * (qw * wbz + qx * wby - qy * wbx)
        Jx, Jy, Jz = prm[PI_J], prm[PI_J + 1], prm[PI_J + 2]
        ax = prm[PI_RX]
        ay = prm[PI_RY]
        km = prm[PI_KM]
        tx = ay * (f2 + f3 - f1 - f4)
        ty = -ax * (f1 + f3 - f2 - f4)
        tz = km * (-f1 - f2 + f3 + f4)
        dy[SX_W] = (tx - (Jz - Jy) * wby * wbz) / Jx
        dy[SX_W + 1] = (ty - (Jx - Jz) * wbz * wbx) / Jy
        dy[SX_W + 2] = (tz - (Jy - Jx) * wbx * wby) / Jz
    # --- load
    dy[SX_PL] = y[SX_VL]
    dy[SX_PL + 1] = y[SX_VL + 1]
    if not load_on:
        for k in range(SX_PL, N_Y):
            dy[k] = 0.0
    elif lfix and stick:
        dy[SX_PL + 2] = 0.0
        dy[SX_VL] = 0.0
        dy[SX_VL + 1] = 0.0
        dy[SX_VL + 2] = 0.0
    elif lfix:
        fr = mu * (Flz + tension * nz)  # = -mu N (<= 0)
        dy[SX_PL + 2] = 0.0
        dy[SX_VL] = (Flx + tension * nx + fr * sx) / m
        dy[SX_VL + 1] = (Fly + tension * ny + fr * sy) / m
        dy[SX_VL + 2] = 0.0
    else:
        dy[SX_PL + 2] = y[SX_VL + 2]
        dy[SX_VL] = (Flx + tension * nx) / m
        dy[SX_VL + 1] = (Fly + tension * ny) / m
        dy[SX_VL + 2] = (Flz + tension * nz) / m
    out[OUT_TENSION] = tension
    out[OUT_LOAD_NORMAL] = nload
    out[OUT_VEH_NORMAL] = nveh
    out[OUT_THRUST_SUM] = fsum
    out[OUT_REL_LOAD] = rel_load
    out[OUT_REL_VEH] = rel_veh
    mode = 0
    if lfix and stick:
        mode |= MODE_LOAD_STUCK
    if cable:
        mode |= MODE_TAUT
    if vfix:
        mode |= MODE_VEH_FIXED
    if lfix:
        mode |= MODE_LOAD_FIXED
    return mode


@njit(cache=True)
def mechanical_energy(y, prm):
    """Kinetic + potential energy of vehicle and load [J] (rotational energy included)."""
    M = prm[PI_M]
    m = prm[PI_ML]
    g = prm[PI_G]
    ek = 0.5 * M * (y[SX_V] ** 2 + y[SX_V + 1] ** 2 + y[SX_V + 2] ** 2) + 0.5 * m * (y[SX_VL] ** 2 + y[SX_VL + 1] ** 2 + y[SX_VL + 2] ** 2)
    er = 0.5 * (prm[PI_J] * y[SX_W] ** 2 + prm[PI_J + 1] * y[SX_W + 1] ** 2 + prm[PI_J + 2] * y[SX_W + 2] ** 2)
    return ek + er + M * g * y[SX_P + 2] + m * g * y[SX_PL + 2]

