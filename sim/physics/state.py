"""Named simulator state, and the flat state vector of the kernels (packed/unpacked only here).

World frame z up (ENU-like), metres; body FLU; quaternions ``(w, x, y, z)`` body FLU -> world
(:mod:`app.core.frames`). Ground plane z = 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from app.core import frames
from app.core.params import G_M_S2
from app.plumbing.frozen import fast_constructor

# ---- flat state vector layout (float64) ---------------------------------------------------
SX_P = 0         # vehicle position, world [m] (3)
SX_V = 3         # vehicle velocity, world [m/s] (3)
SX_Q = 6         # vehicle attitude quaternion (w, x, y, z), FLU -> world (4)
SX_W = 10        # vehicle body rate, FLU [rad/s] (3)
SX_PL = 13       # load position, world [m] (3)
SX_VL = 16       # load velocity, world [m/s] (3)
N_Y = 19         # the continuously integrated part is x[0:N_Y]
SX_F = 19        # rotor thrusts (lagged) [N] (4), PX4 motor order
SX_RI = 23       # rate-loop integrator, FRD [normalized torque] (3)
SX_RPREV = 26    # previous raw gyro sample, FRD [rad/s] (3)
SX_RACC = 29     # filtered angular acceleration, FRD [rad/s^2] (3)
SX_SATP = 32     # mixer saturation flags, positive direction, roll/pitch/yaw (3)
SX_SATN = 35     # mixer saturation flags, negative direction (3)
SX_TAUT = 38     # 1.0 when the cable is taut
SX_VGND = 39     # 1.0 when the vehicle stands on its legs
SX_LGND = 40     # 1.0 when the load rests on the floor
SX_T = 41        # simulated time [s]
SX_TENSION = 42  # cable tension at the end of the last step [N]
SX_ACC = 43      # vehicle mean acceleration over the last step, world [m/s^2] (3)
SX_LNORMAL = 46  # floor normal force on the load [N]
SX_UCMD = 47     # motor commands in [0, 1] (4)
SX_TORQ = 51     # rate-loop normalized torque demand, FRD (3)
SX_GLP = 54      # gyro low-pass delay elements, 2 per FRD axis (6)
SX_DLP = 60      # angular-acceleration low-pass delay elements, 2 per FRD axis (6)
SX_GYRO = 66     # filtered gyro, the rate loop's feedback, FRD [rad/s] (3)
SX_RK = 69       # rate-loop ticks done
SX_RT0 = 70      # time of the first rate-loop tick [s]
SX_RNG = 71      # gyro noise generator state (2; 0: not seeded yet)
SX_YTQ = 73      # yaw torque low-pass state, FRD [normalized torque] (MC_YAW_TQ_CUTOFF)
N_STATE = 74
#: start -> width of every named block of the state vector: together they tile [0, N_STATE)
STATE_WIDTHS = {
    SX_P: 3, SX_V: 3, SX_Q: 4, SX_W: 3, SX_PL: 3, SX_VL: 3, SX_F: 4, SX_RI: 3, SX_RPREV: 3, SX_RACC: 3,
    SX_SATP: 3, SX_SATN: 3, SX_TAUT: 1, SX_VGND: 1, SX_LGND: 1, SX_T: 1, SX_TENSION: 1, SX_ACC: 3,
    SX_LNORMAL: 1, SX_UCMD: 4, SX_TORQ: 3, SX_GLP: 6, SX_DLP: 6, SX_GYRO: 3, SX_RK: 1, SX_RT0: 1, SX_RNG: 2, SX_YTQ: 1,
}

# ---- flat input vector (held over a call of the kernel) -------------------------------------
SU_RATE = 0      # body-rate setpoint, FRD [rad/s] (3)
SU_THRUST = 3    # normalized collective thrust [0, 1]
SU_ARMED = 4     # 1.0 armed
N_INPUT = 5

# ---- events written by the kernel: rows (t_s, code, value) ----------------------------------
EV_SLACK = 1            # cable taut -> slack (tension guard, or ends approaching after a contact); value 0
EV_TAUT = 2             # cable slack -> taut by an impact; value: impulse [N s]
EV_LOAD_LIFTOFF = 3     # value: net upward force [N] at the switch (0 when lifted by a cable jerk)
EV_LOAD_TOUCHDOWN = 4   # value: vertical speed [m/s]
EV_VEH_LIFTOFF = 5      # value: net upward force [N] at the switch
EV_VEH_TOUCHDOWN = 6    # value: touchdown speed [m/s]
EV_CRASH = 7            # touchdown too fast or too tilted; value: speed [m/s]
EV_OVERFLOW = 8         # more events in one call than the buffer holds
EV_IMPACT = 9           # cable jerk (slack -> full length, separating); value: impulse [N s]
EV_MAX = 64             # event rows per kernel call

#: code -> (kind, body)
EVENT_KINDS = {
    EV_SLACK: ("slack", "cable"),
    EV_TAUT: ("taut", "cable"),
    EV_LOAD_LIFTOFF: ("liftoff", "load"),
    EV_LOAD_TOUCHDOWN: ("touchdown", "load"),
    EV_VEH_LIFTOFF: ("liftoff", "vehicle"),
    EV_VEH_TOUCHDOWN: ("touchdown", "vehicle"),
    EV_CRASH: ("crash", "vehicle"),
    EV_OVERFLOW: ("overflow", "sim"),
    EV_IMPACT: ("impact", "cable"),
}


@dataclass(frozen=True, slots=True)
class SimEvent:
    """A mode switch of the hybrid model.

    ``kind`` is one of slack, taut, impact, liftoff, touchdown, crash (overflow: events were
    lost); ``body`` is cable, load or vehicle; ``value`` is the event's figure (see the
    ``EV_*`` codes: impulse [N s], force [N] or speed [m/s]). An ``impact`` is the cable's
    jerk when it reaches full length with the ends separating; it is followed by ``taut``
    unless the restitution bounced the ends apart again.
    """

    t_s: float
    kind: str
    body: str
    value: float

    @property
    def impulse_n_s(self) -> float:
        return self.value if self.kind == "impact" else 0.0


@dataclass(frozen=True, slots=True)
class SimState:
    """The simulator's state at ``t_s``; arrays are read-only copies.

    Attributes
    ----------
    t_s : simulated time [s]
    vehicle_pos_m, vehicle_vel_m_s : world [m], [m/s]
    vehicle_quat_wxyz : attitude FLU -> world
    vehicle_rate_flu_rad_s : body rate, FLU [rad/s]
    vehicle_acc_m_s2 : mean acceleration over the last step, world [m/s^2]
    vehicle_specific_force_flu_m_s2 : what an accelerometer measures, body FLU [m/s^2] (made
        when read: ``R(q)^T (acc + g e3)``)
    rotor_thrust_n : (4,) rotor thrusts [N], PX4 motor order
    motor_cmd : (4,) motor commands [0, 1]
    load_pos_m, load_vel_m_s : world [m], [m/s]
    cable_taut, cable_tension_n [N], cable_length_m : |P - p| [m]
    vehicle_on_ground, load_on_ground : bool
    load_normal_force_n : floor reaction on the load [N]
    thrust_disturbance_n : b(t) [N] along body z
    battery_voltage_v : [V]
    rate_integral_frd : rate-loop integrator (normalized torque), FRD
    torque_sp_frd : rate-loop output (normalized torque), FRD
    gyro_frd_rad_s : the rate loop's filtered gyro at its last tick (noise included), FRD
    has_load : False for a bare vehicle (``load.enabled = false``): the load's positions and
        velocities and the cable length are NaN, the cable slack with zero tension
    """

    t_s: float
    vehicle_pos_m: np.ndarray
    vehicle_vel_m_s: np.ndarray
    vehicle_quat_wxyz: np.ndarray
    vehicle_rate_flu_rad_s: np.ndarray
    vehicle_acc_m_s2: np.ndarray
    rotor_thrust_n: np.ndarray
    motor_cmd: np.ndarray
    load_pos_m: np.ndarray
    load_vel_m_s: np.ndarray
    cable_taut: bool
    cable_tension_n: float
    cable_length_m: float
    vehicle_on_ground: bool
    load_on_ground: bool
    load_normal_force_n: float
    thrust_disturbance_n: float
    battery_voltage_v: float
    rate_integral_frd: np.ndarray
    torque_sp_frd: np.ndarray
    gyro_frd_rad_s: np.ndarray
    has_load: bool = True
    g_m_s2: float = G_M_S2  # gravity of the plant [m/s^2] (the specific force's)

    @property
    def vehicle_specific_force_flu_m_s2(self) -> np.ndarray:
        """What an accelerometer measures, body FLU [m/s^2]: ``R(q)^T (acc + g e3)``, read-only
        (made when read: the runner and the bench read the state every tick, this rarely)."""
        g = np.array([0.0, 0.0, self.g_m_s2])
        sf = frames.quat_to_rotmat(self.vehicle_quat_wxyz).T @ (self.vehicle_acc_m_s2 + g)
        sf.flags.writeable = False
        return sf

    @property
    def vehicle_rate_frd_rad_s(self) -> np.ndarray:
        return frames.flu_to_frd(self.vehicle_rate_flu_rad_s)

    @property
    def vehicle_rotmat(self) -> np.ndarray:
        return frames.quat_to_rotmat(self.vehicle_quat_wxyz)


_make_sim_state = fast_constructor(SimState)


def unpack_state(x: np.ndarray, disturbance_n: float, battery_v: float, g_m_s2: float,
                 has_load: bool = True) -> SimState:
    """The named state of a flat state vector (the only unpacking of the layout).

    The arrays are read-only views into one private copy of ``x`` (cheap: the real-time bench
    reads the state every millisecond)."""
    c = x.copy()
    if not has_load:
        c[SX_PL:SX_PL + 3] = np.nan
        c[SX_VL:SX_VL + 3] = np.nan
    c.flags.writeable = False
    f = c.tolist()  # the same doubles as Python floats: scalar fields without numpy scalars
    rx = f[SX_P] - f[SX_PL]
    ry = f[SX_P + 1] - f[SX_PL + 1]
    rz = f[SX_P + 2] - f[SX_PL + 2]
    return _make_sim_state(
        t_s=f[SX_T],
        vehicle_pos_m=c[SX_P:SX_P + 3],
        vehicle_vel_m_s=c[SX_V:SX_V + 3],
        vehicle_quat_wxyz=c[SX_Q:SX_Q + 4],
        vehicle_rate_flu_rad_s=c[SX_W:SX_W + 3],
        vehicle_acc_m_s2=c[SX_ACC:SX_ACC + 3],
        rotor_thrust_n=c[SX_F:SX_F + 4],
        motor_cmd=c[SX_UCMD:SX_UCMD + 4],
        load_pos_m=c[SX_PL:SX_PL + 3],
        load_vel_m_s=c[SX_VL:SX_VL + 3],
        cable_taut=f[SX_TAUT] > 0.5,
        cable_tension_n=f[SX_TENSION],
        cable_length_m=math.sqrt(rx * rx + ry * ry + rz * rz),
        vehicle_on_ground=f[SX_VGND] > 0.5,
        load_on_ground=f[SX_LGND] > 0.5,
        load_normal_force_n=f[SX_LNORMAL],
        thrust_disturbance_n=float(disturbance_n),
        battery_voltage_v=float(battery_v),
        rate_integral_frd=c[SX_RI:SX_RI + 3],
        torque_sp_frd=c[SX_TORQ:SX_TORQ + 3],
        gyro_frd_rad_s=c[SX_GYRO:SX_GYRO + 3],
        has_load=bool(has_load),
        g_m_s2=float(g_m_s2),
    )


def state_vector(state: SimState) -> np.ndarray:
    """The read-only flat vector behind ``state``'s arrays: :func:`unpack_state`'s private copy
    (the load's entries NaN for a bare vehicle). One array to keep per step instead of the state
    (the closed-loop runner's log: :func:`state_columns`)."""
    c = state.vehicle_pos_m.base
    if not (isinstance(c, np.ndarray) and c.shape == (N_STATE,)):
        raise ValueError("state_vector: the state was not made by unpack_state (its arrays view no state vector)")
    return c


def state_columns(X: np.ndarray) -> dict[str, np.ndarray]:
    """Named columns (contiguous copies) of stacked state vectors ``X`` (N, N_STATE), as the
    :class:`SimState` fields of the same names: ``vehicle_pos_m``, ``vehicle_vel_m_s``,
    ``load_pos_m``, ``load_vel_m_s`` (N, 3), ``rotor_thrust_n`` (N, 4), ``cable_tension_n`` (N,)."""
    X = np.asarray(X, dtype=float).reshape(-1, N_STATE)
    return {"vehicle_pos_m": X[:, SX_P:SX_P + 3].copy(), "vehicle_vel_m_s": X[:, SX_V:SX_V + 3].copy(),
            "load_pos_m": X[:, SX_PL:SX_PL + 3].copy(), "load_vel_m_s": X[:, SX_VL:SX_VL + 3].copy(),
            "rotor_thrust_n": X[:, SX_F:SX_F + 4].copy(), "cable_tension_n": X[:, SX_TENSION].copy()}


def pack_initial(
    *,
    t_s: float,
    vehicle_pos_m,
    vehicle_vel_m_s,
    vehicle_quat_wxyz,
    vehicle_rate_flu_rad_s,
    load_pos_m,
    load_vel_m_s,
    rotor_thrust_n,
    cable_taut: bool,
    vehicle_on_ground: bool,
    load_on_ground: bool,
) -> np.ndarray:
    """A flat state vector from named initial values (controller memories zero)."""
    x = np.zeros(N_STATE)
    x[SX_P:SX_P + 3] = vehicle_pos_m
    x[SX_V:SX_V + 3] = vehicle_vel_m_s
    x[SX_Q:SX_Q + 4] = frames.quat_normalize(vehicle_quat_wxyz)
    x[SX_W:SX_W + 3] = vehicle_rate_flu_rad_s
    x[SX_PL:SX_PL + 3] = load_pos_m
    x[SX_VL:SX_VL + 3] = load_vel_m_s
    x[SX_F:SX_F + 4] = rotor_thrust_n
    x[SX_RPREV:SX_RPREV + 3] = frames.flu_to_frd(vehicle_rate_flu_rad_s)
    x[SX_TAUT] = 1.0 if cable_taut else 0.0
    x[SX_VGND] = 1.0 if vehicle_on_ground else 0.0
    x[SX_LGND] = 1.0 if load_on_ground else 0.0
    x[SX_T] = t_s
    x[SX_RT0] = t_s
    if not np.all(np.isfinite(x)):
        raise ValueError("initial state has non-finite entries")
    return x


def pack_input(rate_sp_frd_rad_s, thrust_norm: float, armed: bool, out: np.ndarray | None = None) -> np.ndarray:
    """The flat input vector (layout: ``SU_*``)."""
    u = np.zeros(N_INPUT) if out is None else out
    u[SU_RATE:SU_RATE + 3] = rate_sp_frd_rad_s
    u[SU_THRUST] = thrust_norm
    u[SU_ARMED] = 1.0 if armed else 0.0
    return u
