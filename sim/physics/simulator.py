"""The stepping API of the hybrid-dynamics simulator (one code path for the closed-loop
runner and the real-time bench).

Usage::

    from sim.physics.params import SimParams
    from sim.physics.simulator import InitialCondition, Simulator

    p = SimParams.default()
    sim = Simulator(p, initial=InitialCondition.hovering(p, pos_m=(0, 0, 1.5), swing_rad=0.2))
    sim.set_armed(True)
    sim.set_rate_setpoint((0.0, 0.0, 0.0), p.hover_thrust_norm())   # FRD rad/s, thrust [0, 1]
    sim.step(1000)                                                 # 1000 physics steps
    s = sim.state                                                  # SimState (named)
    for ev in sim.pop_events(): print(ev.t_s, ev.kind, ev.body)

The physics (rate loop, rotor lag, rigid body, cable, contacts, events) runs in the numba
kernel :func:`sim.physics.hybrid.advance`; ``step(n)`` holds the setpoint for the ``n`` steps. The
named state is built lazily (only when ``state`` is read), so stepping once per millisecond
from Python stays cheap.
"""

from __future__ import annotations

import dataclasses

import math
from dataclasses import dataclass

import numpy as np

from app.core import frames
from sim.physics import hybrid
from sim.physics.dynamics import mechanical_energy
from sim.physics.packing import PI_YTQ, alpha_filter_factor, pack_params
from sim.physics.params import SimParams
from sim.physics.state import (
    EV_MAX, EVENT_KINDS, N_INPUT, SU_ARMED, SU_RATE, SU_THRUST, SX_F, SX_RT0, SX_T, SX_UCMD, SimEvent, SimState, pack_initial,
    unpack_state,
)


_RADIAL_TOL_M_S = 1e-9  # relative speed along the cable below which a full-length cable starts taut


def named_state(x: np.ndarray, params: SimParams) -> SimState:
    """The named state of one vehicle's flat state vector, with the thrust disturbance b(t)
    [N] and battery voltage [V] of its parameters at the state's time (single and batch)."""
    t = float(x[SX_T])
    d = params.disturbance
    f0, f1, f2, f3 = x[SX_F:SX_F + 4].tolist()
    # the sum in np.sum's order for 4 elements (((f0 + f1) + f2) + f3): the same double
    return unpack_state(x, d.thrust_disturbance_n(t), d.battery_voltage_v(t, f0 + f1 + f2 + f3),
                        params.g_m_s2, has_load=params.load.enabled)


@dataclass(frozen=True)
class InitialCondition:
    """Named initial state. World z up [m, m/s]; quaternion (w, x, y, z) FLU -> world; body
    rates FLU [rad/s]; rotor thrusts [N] (PX4 motor order).

    Also the initial input: ``armed`` and the held ``thrust_norm`` (rate setpoint zero).
    Use :meth:`landed` or :meth:`hovering` for the usual cases.
    """

    vehicle_pos_m: tuple[float, float, float]
    load_pos_m: tuple[float, float, float]
    vehicle_vel_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    vehicle_quat_wxyz: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    vehicle_rate_flu_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    load_vel_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rotor_thrust_n: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    cable_taut: bool | None = None  # None: taut iff at full length with no speed along the cable (see pack)
    vehicle_on_ground: bool | None = None  # None: iff z <= leg height + 1e-9 and at rest
    load_on_ground: bool | None = None  # None: iff z <= 1e-9 and not rising
    armed: bool = False
    thrust_norm: float = 0.0
    t_s: float = 0.0

    @classmethod
    def landed(cls, params: SimParams, vehicle_xy_m=(0.0, 0.0), yaw_rad: float = 0.0,
               load_offset_m=(0.3, 0.0)) -> InitialCondition:
        """Vehicle standing on its legs, disarmed; load resting on the floor at a horizontal
        offset from the vehicle (``(0, 0)``: right below it), cable slack (a bare vehicle,
        ``load.enabled = false``: the vehicle only)."""
        x, y = (float(v) for v in vehicle_xy_m)
        ox, oy = (float(v) for v in load_offset_m)
        h = params.vehicle.leg_height_m
        if params.load.enabled and math.hypot(math.hypot(ox, oy), h) >= params.load.cable_length_m:
            raise ValueError(f"load_offset_m={load_offset_m!r} puts the load at or beyond the cable length "
                             f"{params.load.cable_length_m} m from the landed vehicle (the cable must be slack)")
        return cls(
            vehicle_pos_m=(x, y, h),
            load_pos_m=(x + ox, y + oy, 0.0),
            vehicle_quat_wxyz=tuple(frames.rotmat_to_quat(frames.rotmat_from_euler_zyx(0.0, 0.0, yaw_rad))),
            cable_taut=False,
            vehicle_on_ground=True,
            load_on_ground=params.load.enabled,
        )

    @classmethod
    def hovering(cls, params: SimParams, pos_m=(0.0, 0.0, 1.5), yaw_rad: float = 0.0, swing_rad: float = 0.0,
                 swing_azimuth_rad: float = 0.0, armed: bool = True) -> InitialCondition:
        """Vehicle at rest at ``pos_m``, level, rotors at the hover thrust of vehicle + load
        (with the constant thrust bias), armed with the hover thrust held; load at rest on
        the taut cable, ``swing_rad`` from the vertical towards ``swing_azimuth_rad`` (world
        azimuth from +x). With ``swing_rad = 0`` this is an exact equilibrium (no wind). A bare
        vehicle (``load.enabled = false``) hovers at its own hover thrust."""
        P = np.asarray(pos_m, dtype=float)
        d = params.load.cable_length_m
        if not 0.0 <= swing_rad < math.pi / 2:
            raise ValueError(f"swing_rad={swing_rad!r} must be in [0, pi/2)")
        n = np.array([math.sin(swing_rad) * math.cos(swing_azimuth_rad),
                      math.sin(swing_rad) * math.sin(swing_azimuth_rad), math.cos(swing_rad)])
        pl = P - d * n
        if (params.load.enabled and pl[2] < 0.0) or P[2] < params.vehicle.leg_height_m:
            raise ValueError(f"pos_m={pos_m!r} too low: the hanging load would be below the floor")
        thr = params.hover_thrust_norm()
        f = params.collective_thrust_n(thr) / 4.0
        return cls(
            vehicle_pos_m=tuple(P),
            load_pos_m=tuple(pl),
            vehicle_quat_wxyz=tuple(frames.rotmat_to_quat(frames.rotmat_from_euler_zyx(0.0, 0.0, yaw_rad))),
            rotor_thrust_n=(f, f, f, f),
            cable_taut=params.load.enabled,
            vehicle_on_ground=False,
            load_on_ground=bool(params.load.enabled and pl[2] <= 1e-9),
            armed=armed,
            thrust_norm=thr,
        )

    def pack(self, params: SimParams) -> np.ndarray:
        """The kernel's flat state. The cable is taut only at full length (``|P - p| >= d -
        1e-9``) with no relative speed along it (1e-9 m/s): ends that approach start slack (an
        explicit ``cable_taut=True`` is refused: a cable cannot push); ends that separate start
        slack at full length, and the simulator applies the cable's jerk at ``t_s`` (impulse,
        restitution and its ``impact`` / ``taut`` events, as for any jerk), also when
        ``cable_taut=False`` says slack: a slack cable at full length with separating ends jerks."""
        P = np.asarray(self.vehicle_pos_m, dtype=float)
        pl = np.asarray(self.load_pos_m, dtype=float)
        V = np.asarray(self.vehicle_vel_m_s, dtype=float)
        vl = np.asarray(self.load_vel_m_s, dtype=float)
        if not params.load.enabled:
            # a bare vehicle: the load's slots hold zeros (never integrated), cable slack
            pl = np.zeros(3)
            vl = np.zeros(3)
            if self.cable_taut:
                raise ValueError("cable_taut=True for a vehicle without a load (load.enabled = false)")
            return self._pack_vehicle_only(params, P, V)
        d = params.load.cable_length_m
        dist = float(np.linalg.norm(P - pl))
        if dist > d * (1.0 + 1e-9):
            raise ValueError(f"initial |P - p| = {dist:.6f} m exceeds the cable length {d} m")
        if pl[2] < -1e-12:
            raise ValueError(f"initial load_pos_m z = {pl[2]} is below the floor (z = 0)")
        if P[2] < params.vehicle.leg_height_m - 1e-12:
            raise ValueError(f"initial vehicle_pos_m z = {P[2]} is below the leg height {params.vehicle.leg_height_m} m")
        if not (0.0 <= self.thrust_norm <= 1.0):
            raise ValueError(f"thrust_norm={self.thrust_norm!r} must be in [0, 1]")
        full = dist >= d - 1e-9 or (bool(self.cable_taut) and dist >= d * (1.0 - 1e-6))
        if self.cable_taut and not full:
            raise ValueError(f"cable_taut=True but |P - p| = {dist:.6f} m < cable length {d} m")
        vg = self.vehicle_on_ground
        if vg is None:
            vg = P[2] <= params.vehicle.leg_height_m + 1e-9 and not np.any(V)
        lg = self.load_on_ground if self.load_on_ground is not None else (pl[2] <= 1e-9 and vl[2] <= 0.0)
        if vg:
            P[2] = params.vehicle.leg_height_m
            V = np.zeros(3)
        if lg:
            pl[2] = 0.0
            vl = np.array([vl[0], vl[1], 0.0])
        taut = False
        if full and self.cable_taut is not False:
            n = (P - pl) / dist
            pl = P - d * n  # exactly on the constraint
            u = float(n @ (V - vl))  # separating speed of the ends along the cable [m/s]
            if u < -_RADIAL_TOL_M_S:
                if self.cable_taut:
                    raise ValueError(f"cable_taut=True but the ends approach at {-u:.6g} m/s along the cable: a taut "
                                     f"cable cannot push (leave cable_taut unset to start slack)")
            elif u > _RADIAL_TOL_M_S:
                pass  # starts slack at full length; the simulator applies the cable's jerk at t_s
            else:
                taut = True
        return self._pack(P, V, pl, vl, taut, vg, lg)

    def _pack_vehicle_only(self, params: SimParams, P, V) -> np.ndarray:
        if P[2] < params.vehicle.leg_height_m - 1e-12:
            raise ValueError(f"initial vehicle_pos_m z = {P[2]} is below the leg height {params.vehicle.leg_height_m} m")
        if not (0.0 <= self.thrust_norm <= 1.0):
            raise ValueError(f"thrust_norm={self.thrust_norm!r} must be in [0, 1]")
        vg = self.vehicle_on_ground
        if vg is None:
            vg = P[2] <= params.vehicle.leg_height_m + 1e-9 and not np.any(V)
        if vg:
            P = P.copy()
            P[2] = params.vehicle.leg_height_m
            V = np.zeros(3)
        return self._pack(P, V, np.zeros(3), np.zeros(3), False, vg, False)

    def _pack(self, P, V, pl, vl, taut, vg, lg) -> np.ndarray:
        return pack_initial(
            t_s=self.t_s, vehicle_pos_m=P, vehicle_vel_m_s=V, vehicle_quat_wxyz=self.vehicle_quat_wxyz,
            vehicle_rate_flu_rad_s=(0.0, 0.0, 0.0) if vg else self.vehicle_rate_flu_rad_s,
            load_pos_m=pl, load_vel_m_s=vl, rotor_thrust_n=self.rotor_thrust_n, cable_taut=bool(taut),
            vehicle_on_ground=bool(vg), load_on_ground=bool(lg),
        )


class Simulator:
    """Single-vehicle hybrid simulator.

    Parameters
    ----------
    params : SimParams
    initial : InitialCondition, optional
        Default: :meth:`InitialCondition.landed`.
    seed : int
        Seeds the gust realisation and the gyro noise (the mocap model has its own seed).
    """

    def __init__(self, params: SimParams | None = None, initial: InitialCondition | None = None, seed: int = 0):
        self.params = params if params is not None else SimParams.default()
        if not isinstance(self.params, SimParams):
            raise ValueError(f"params must be a SimParams, got {type(self.params).__name__}")
        self.initial = initial if initial is not None else InitialCondition.landed(self.params)
        self.seed = int(seed)
        self._prm = pack_params(self.params, self.seed)
        self._x = self.initial.pack(self.params)
        self._u = np.zeros(N_INPUT)
        self._u[SU_THRUST] = self.initial.thrust_norm
        self._u[SU_ARMED] = 1.0 if self.initial.armed else 0.0
        self._ev = np.zeros((EV_MAX, 3))
        self._ws = hybrid.make_workspace()
        self._events: list[SimEvent] = []
        self._state: SimState | None = None
        self._advance = hybrid.advance
        # a cable at full length whose ends separate jerks now; then fill the output slots
        # (tension, floor reaction) of the initial state
        nev = hybrid.initial_jerk(self._x, self._prm, self._ev)
        if nev:
            self._collect(nev)
        hybrid.advance(self._x, self._u, self._prm, 0, self._ev, self._ws)

    # ---- inputs ------------------------------------------------------------------------------
    def set_yaw_torque_cutoff(self, cutoff_hz: float) -> None:
        """Change PX4's MC_YAW_TQ_CUTOFF of the rate loop [Hz] (0 disables the filter) from
        the next tick on (``params.rate_loop.yaw_torque_cutoff_hz`` follows)."""
        rl = dataclasses.replace(self.params.rate_loop, yaw_torque_cutoff_hz=cutoff_hz)  # checks the value
        self.params = dataclasses.replace(self.params, rate_loop=rl)
        self._prm[PI_YTQ] = alpha_filter_factor(rl.rate_hz, rl.yaw_torque_cutoff_hz)

    def set_armed(self, armed: bool) -> None:
        """Arm (motors follow the mixer, idle at zero thrust) or disarm (motors off)."""
        self._u[SU_ARMED] = 1.0 if armed else 0.0

    @property
    def armed(self) -> bool:
        return bool(self._u[SU_ARMED] > 0.5)

    def set_rate_setpoint(self, rate_sp_frd_rad_s, thrust_norm: float) -> None:
        """Body-rate setpoint, FRD [rad/s], and normalized collective thrust [0, 1] (clamped),
        as PX4's rate loop takes them. Non-finite values raise ValueError (nothing is changed)."""
        r0, r1, r2 = rate_sp_frd_rad_s
        r0 = float(r0)
        r1 = float(r1)
        r2 = float(r2)
        t = float(thrust_norm)
        if not (math.isfinite(r0) and math.isfinite(r1) and math.isfinite(r2) and math.isfinite(t)):
            raise ValueError(f"non-finite rate setpoint {rate_sp_frd_rad_s!r} / thrust {thrust_norm!r}")
        u = self._u
        u[SU_RATE] = r0
        u[SU_RATE + 1] = r1
        u[SU_RATE + 2] = r2
        u[SU_THRUST] = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)

    def set_motor_commands(self, u) -> None:
        """Drive the four motors directly with commands in [0, 1] (PX4 motor order: 1
        front-right CCW, 2 rear-left CCW, 3 front-left CW, 4 rear-right CW), as an external
        autopilot's mixer does (a real PX4 through HIL_ACTUATOR_CONTROLS, :mod:`sim.px4.hil`).

        The first call hands the motors over for good: the built-in rate loop never ticks
        again (its clock is parked at +inf, so a physics step is never split for it), and the
        commands hold until the next call. The rotors' thrust curve
        (``rotors.thrust_curve_fac``) and first-order lag act on these commands exactly as on
        the rate loop's. The rate setpoint, thrust and armed inputs no longer move the motors.
        A value outside [0, 1] or not finite raises ValueError (nothing is changed)."""
        vals = [float(v) for v in u]
        if len(vals) != 4 or not all(0.0 <= v <= 1.0 for v in vals):
            raise ValueError(f"motor commands must be 4 numbers in [0, 1] (PX4 motor order), got {u!r}")
        self._x[SX_RT0] = math.inf
        self._x[SX_UCMD:SX_UCMD + 4] = vals
        self._state = None

    @property
    def external_motors(self) -> bool:
        """True once :meth:`set_motor_commands` has taken the motors from the rate loop."""
        return bool(self._x[SX_RT0] == math.inf)

    @property
    def rate_setpoint_frd_rad_s(self) -> np.ndarray:
        return self._u[SU_RATE:SU_RATE + 3].copy()

    @property
    def thrust_setpoint(self) -> float:
        return float(self._u[SU_THRUST])

    # ---- stepping ----------------------------------------------------------------------------
    def step(self, n: int = 1) -> None:
        """Advance ``n`` physics steps of ``params.dt_s`` with the current setpoint held."""
        nev = self._advance(self._x, self._u, self._prm, n, self._ev, self._ws)
        self._state = None
        if nev:
            if nev < 0:
                raise FloatingPointError(f"simulator state became non-finite by t = {self.t_s:.6f} s "
                                         f"(rate setpoint {self._u[SU_RATE:SU_RATE + 3]}, thrust {self._u[SU_THRUST]})")
            self._collect(nev)

    def run_for(self, duration_s: float) -> None:
        """Advance by ``duration_s`` (rounded to whole steps)."""
        self.step(max(0, int(round(duration_s / self.params.dt_s))))

    def _collect(self, nev: int) -> None:
        for t, code, value in self._ev[:nev]:
            kind, body = EVENT_KINDS[int(code)]
            self._events.append(SimEvent(float(t), kind, body, float(value)))

    # ---- outputs -----------------------------------------------------------------------------
    @property
    def t_s(self) -> float:
        return float(self._x[SX_T])

    @property
    def state(self) -> SimState:
        """The named state (cached until the next step)."""
        if self._state is None:
            self._state = named_state(self._x, self.params)
        return self._state

    @property
    def events(self) -> list[SimEvent]:
        """Every mode-switch event since the start (or the last :meth:`pop_events`)."""
        return self._events

    def pop_events(self) -> list[SimEvent]:
        ev, self._events = self._events, []
        return ev

    def thrust_disturbance_n(self) -> float:
        """b(t) [N] (see :class:`sim.physics.params.DisturbanceParams`)."""
        return self.params.disturbance.thrust_disturbance_n(self.t_s)

    def battery_voltage_v(self) -> float:
        """Reported battery voltage [V] (see :class:`sim.physics.params.DisturbanceParams`)."""
        return self.params.disturbance.battery_voltage_v(self.t_s, float(np.sum(self._x[SX_F:SX_F + 4])))

    def mechanical_energy_j(self) -> float:
        """Kinetic (translational + rotational) plus potential energy of vehicle and load [J]."""
        return float(mechanical_energy(self._x, self._prm))

    @property
    def flat_state(self) -> np.ndarray:
        """A copy of the kernel's flat state vector (layout in :mod:`sim.physics.state`)."""
        return self._x.copy()
