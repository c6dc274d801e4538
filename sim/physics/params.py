"""Parameters of the hybrid-dynamics simulator: validated, frozen data with units and sources.

Compose them with :class:`SimParams`; override with :func:`dataclasses.replace` or from a
(possibly nested) dict with :meth:`SimParams.from_dict` (the runner's scenario TOML files use
it). A bad value raises ``ValueError`` naming the field; an unknown key raises ``ValueError``
naming the key and listing the known ones. Values from a dict are taken as written: a quoted
``"0.2"`` or ``"300"`` where a number or a list is expected is refused, never converted.

Defaults describe a 3DR IRIS+ class quadrotor (M = 1.442 kg) carrying a 0.144 kg point load on a
0.5 m cable (the paper's Sec. VII numbers). Sources or reasons are given next to each default.

Frames: world z up (ENU-like), body FLU, as in :mod:`app.core.frames`. The autopilot side
(rate setpoints, mixer) is in PX4's FRD body frame.

Reading them from a nested dict is :mod:`sim.physics.params_toml`; the flat ``float64``
parameter vector that the numba kernels read is built in :mod:`sim.physics.packing`. The
thrust curve is :mod:`app.core.thrust_model`'s.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field, fields
from enum import StrEnum

from app.core.params import G_M_S2  # standard gravity [m/s^2], one constant for the project
from app.core.params import MAX_MOCAP_LATENCY_S
from app.core.thrust_model import curve, curve_inverse, motor_command
from app.core.validation import check_number, check_vector
from sim.physics import params_toml
from slung_wire.mocap_types import ROLE_LOAD, ROLE_VEHICLE

#: Lightest load [kg] the simulator takes: 1 g, lighter than any load worth a cable and a
#: mocap marker. Far below it the load's weight vanishes against the 1e-6 N slack tolerance
#: and its drag time constant m / c against the step (1e-300 kg went non-finite in 4 ms).
MIN_LOAD_MASS_KG = 0.001
#: Highest hover thrust (normalized, vehicle + hanging load) a configuration may need: PX4
#: bounds MPC_THR_HOVER to [0.1, 0.8]; above 0.8 nothing is left to climb and to hold the
#: attitude with.
MAX_HOVER_THRUST_NORM = 0.8
#: Explicit RK4 damps a linear drag term ``-c v / m`` stably only for ``c dt / m`` below
#: about 2.785; the simulator's checks keep it under this.
RK4_DAMPING_LIMIT = 2.7


def _check(cond: bool, cls: str, name: str, msg: str, value) -> None:
    if not cond:
        raise ValueError(f"{cls}.{name} {msg}, got {value!r}")


def _numbers(obj, names, **bounds) -> None:
    """The project's number check (finite, in range, ``Class.field`` named) on each field."""
    c = type(obj).__name__
    for name in names:
        check_number(f"{c}.{name}", getattr(obj, name), **bounds)


# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class VehicleParams:
    """Rigid body of the quadrotor.

    Attributes
    ----------
    mass_kg : float
        Mass M [kg]. 1.442 kg: the paper's (Sec. VII) IRIS+ mass.
    inertia_kg_m2 : (Jxx, Jyy, Jzz)
        Principal inertia about the body FLU axes [kg m^2]. (0.029125, 0.029125, 0.055225): the
        ``iris`` model of PX4's Gazebo SITL (``iris.sdf``), a 1.5 kg IRIS+ replica.
    leg_height_m : float
        Height of the centre of mass above the floor when the vehicle stands on its legs [m].
        0.10 m: IRIS+ landing gear (about 0.1 m of ground clearance under the body).
    linear_drag_n_s_m : float
        Linear drag coefficient on air-relative velocity, world frame [N s/m]. 0.10: about 0.5 N
        at 5 m/s, the order of rotor drag on an IRIS-sized vehicle; 0 disables it.
    crash_speed_m_s : float
        Touchdown speed above which a ``crash`` event is reported as well [m/s].
    crash_tilt_rad : float
        Tilt at touchdown above which a ``crash`` event is reported as well [rad].
    """

    mass_kg: float = 1.442
    inertia_kg_m2: tuple[float, float, float] = (0.029125, 0.029125, 0.055225)
    leg_height_m: float = 0.10
    linear_drag_n_s_m: float = 0.10
    crash_speed_m_s: float = 2.0
    crash_tilt_rad: float = math.radians(35.0)

    def __post_init__(self):
        c = "VehicleParams"
        _numbers(self, ("mass_kg", "leg_height_m"), lo=0.0)
        _numbers(self, ("linear_drag_n_s_m",), lo=0.0, lo_open=False)
        j = check_vector(f"{c}.inertia_kg_m2", self.inertia_kg_m2, 3)
        _check(all(x > 0 for x in j), c, "inertia_kg_m2", "entries must be > 0", self.inertia_kg_m2)
        # Principal moments of a real body satisfy the triangle inequality.
        _check(j[0] + j[1] >= j[2] and j[1] + j[2] >= j[0] and j[0] + j[2] >= j[1], c, "inertia_kg_m2",
               "must satisfy the triangle inequality of a rigid body", self.inertia_kg_m2)
        object.__setattr__(self, "inertia_kg_m2", j)
        # may be infinite: touchdowns are then never reported as crashes for their speed
        _check(self.crash_speed_m_s > 0, c, "crash_speed_m_s", "must be > 0", self.crash_speed_m_s)
        _numbers(self, ("crash_tilt_rad",), lo=0.0, hi=math.pi)


@dataclass(frozen=True)
class RotorParams:
    """Four rotors in PX4's quadrotor-X order and directions.

    PX4 ``quad_x`` (FRD body): motor 1 front-right CCW, 2 rear-left CCW, 3 front-left CW,
    4 rear-right CW. Rotor ``i`` sits at ``(+-x_m, +-y_m)``; its thrust along body +z (FLU) is
    ``f = thrust_max_n * (fac u^2 + (1 - fac) u)`` for the motor command ``u`` in [0, 1] (PX4's
    THR_MDL_FAC curve) and its drag torque about body z is ``-+ yaw_moment_m * f`` (CCW rotors
    push the body clockwise seen from above).

    Attributes
    ----------
    thrust_max_n : float
        Thrust of one rotor at full command [N]. 8.3 N (about 850 gf): the AC2830-358 950 kV
        motor with a 10x4.7 prop on 3S of the IRIS+; with the curve below, the bare vehicle
        hovers at u = 0.50 (like a PX4 SIH quad at ~0.49) and with the 0.144 kg load at
        u = 0.54; total thrust-to-weight with the load 2.1.
    thrust_curve_fac : float
        The motors' true curve factor in [0, 1] (0 linear, 1 quadratic) [-]. 0.3: a typical
        identified value for small electric motors (PX4 docs suggest 0.3 as a start).
    rotor_x_m, rotor_y_m : float
        Rotor offsets from the centre of mass along body forward / lateral axes [m].
        0.13 m / 0.22 m: the rotor positions of PX4's Gazebo ``iris`` model.
    yaw_moment_m : float
        Rotor drag torque per newton of thrust [N m / N]. 0.016: a 10x4.7 propeller's static
        torque-to-thrust ratio ``C_P D / (2 pi C_T)`` (C_T ~ 0.11, C_P ~ 0.045, D = 0.254 m). It
        sets the yaw authority: with PX4's default yaw-rate gains a +45 deg/s yaw-rate step
        held 1 s turns the vehicle 28 deg (a PX4 v1.17 SIH quad, whose SIH_Q_MAX / SIH_T_MAX is
        0.02, turned 26 deg); the Gazebo ``iris`` ``momentConstant`` 0.06 gave 41 deg.
    tau_up_s, tau_down_s : float
        First-order thrust time constants when spinning up / down [s]. 0.0125 / 0.025: the
        ``timeConstantUp`` / ``timeConstantDown`` of the Gazebo ``iris`` motors.
    idle_u : float
        Motor command while armed at zero thrust (PX4's minimum output, rotors spinning) [-].
    """

    thrust_max_n: float = 8.3
    thrust_curve_fac: float = 0.3
    rotor_x_m: float = 0.13
    rotor_y_m: float = 0.22
    yaw_moment_m: float = 0.016
    tau_up_s: float = 0.0125
    tau_down_s: float = 0.025
    idle_u: float = 0.0

    def __post_init__(self):
        _numbers(self, ("thrust_max_n", "rotor_x_m", "rotor_y_m", "yaw_moment_m", "tau_up_s", "tau_down_s"), lo=0.0)
        _numbers(self, ("thrust_curve_fac",), lo=0.0, lo_open=False, hi=1.0)
        _numbers(self, ("idle_u",), lo=0.0, lo_open=False, hi=0.5, hi_open=True)


@dataclass(frozen=True)
class RateLoopParams:
    """PX4 ``mc_rate_control`` gains, limits, clock and gyro filters (FRD body axes roll,
    pitch, yaw).

    The controller runs on its own clock, ``rate_hz`` (PX4 runs it at the gyro rate,
    IMU_GYRO_RATEMAX), independent of the physics step; its motor commands are held between
    its ticks. Each tick: gyro = true body rate + Gaussian noise, low-passed by PX4's
    second-order Butterworth (``LowPassFilter2p``) at ``gyro_cutoff_hz``; the angular
    acceleration for the D term is the finite difference of the unfiltered gyro, low-passed
    the same way at ``dgyro_cutoff_hz``; then
    ``torque = P e + I_int - D ang_acc + FF rate_sp`` with ``e = rate_sp - gyro``
    (normalized torque, PX4 units), integrator ``I_int += i_factor I e dt`` with PX4's
    ``i_factor = max(0, 1 - (e / 400 deg/s)^2)``, clamped to ``+-int_lim``, frozen in a
    direction in which the mixer saturated, reset while landed or disarmed. Defaults are PX4
    v1.14 parameter defaults (MC_ROLLRATE_*, MC_PITCHRATE_*, MC_YAWRATE_*, IMU_GYRO_RATEMAX,
    IMU_GYRO_CUTOFF, IMU_DGYRO_CUTOFF).

    Attributes
    ----------
    p, i, d, ff : (roll, pitch, yaw)
        Gains [normalized torque per rad/s (P, FF), per rad (I), per rad/s^2 (D)].
    int_lim : (roll, pitch, yaw)
        Integrator limits [normalized torque].
    rate_hz : float
        Rate-loop clock [Hz]. 400: PX4's IMU_GYRO_RATEMAX default.
    gyro_cutoff_hz : float
        Gyro low-pass cutoff [Hz] (IMU_GYRO_CUTOFF, 40). 0, or at or above half the rate,
        disables it (as PX4 does).
    dgyro_cutoff_hz : float
        Low-pass cutoff of the angular-acceleration estimate used by the D term [Hz]
        (IMU_DGYRO_CUTOFF, 30); 0 disables it.
    gyro_noise_rad_s : float
        Standard deviation of the white gyro noise per sample and axis [rad/s], seeded by
        the simulator's seed. 0 (default): a noiseless gyro, so that an equilibrium stays
        exact; about 0.005 is a Pixhawk-class IMU at 400 Hz (the ADIS16448 of PX4's Gazebo
        model, 0.00034 rad/s/sqrt(Hz)).
    thr_mdl_fac : float
        PX4's THR_MDL_FAC: the autopilot's model of the motor curve, used to linearize thrust
        (0 = PX4 default: the normalized thrust is the motor command).
    yaw_torque_cutoff_hz : float
        PX4's MC_YAW_TQ_CUTOFF [Hz] (2, PX4 v1.15+ default): a first-order low-pass
        (``AlphaFilter``) of the yaw torque demand, applied after the PID and before the mixer
        on every tick (``y += a (tau - y)``, ``a = T / (T + 1 / (2 pi f_c))``); 0 disables it.
        Reset while disarmed.
    """

    p: tuple[float, float, float] = (0.15, 0.15, 0.2)
    i: tuple[float, float, float] = (0.2, 0.2, 0.1)
    d: tuple[float, float, float] = (0.003, 0.003, 0.0)
    ff: tuple[float, float, float] = (0.0, 0.0, 0.0)
    int_lim: tuple[float, float, float] = (0.3, 0.3, 0.3)
    rate_hz: float = 400.0
    gyro_cutoff_hz: float = 40.0
    dgyro_cutoff_hz: float = 30.0
    gyro_noise_rad_s: float = 0.0
    thr_mdl_fac: float = 0.0
    yaw_torque_cutoff_hz: float = 2.0

    def __post_init__(self):
        c = "RateLoopParams"
        for name in ("p", "i", "d", "ff", "int_lim"):
            v = check_vector(f"{c}.{name}", getattr(self, name), 3)
            _check(all(x >= 0 for x in v), c, name, "entries must be >= 0", getattr(self, name))
            object.__setattr__(self, name, v)
        _numbers(self, ("rate_hz",), lo=50.0, lo_open=False, hi=10000.0)
        _numbers(self, ("gyro_cutoff_hz", "dgyro_cutoff_hz", "gyro_noise_rad_s", "yaw_torque_cutoff_hz"), lo=0.0,
                 lo_open=False)
        _numbers(self, ("thr_mdl_fac",), lo=0.0, lo_open=False, hi=1.0)


@dataclass(frozen=True)
class LoadParams:
    """Point-mass load on a massless inextensible cable attached at the vehicle's centre of mass.

    Attributes
    ----------
    enabled : bool
        False: a bare vehicle, no cable and no load (the other fields are then ignored; the
        mocap model and the QTM server serve the vehicle only).
    mass_kg : float
        Load mass m [kg] (paper Sec. VII: 0.144), at least :data:`MIN_LOAD_MASS_KG` (1 g); the
        runners also refuse a load the vehicle cannot carry (:func:`check_liftable`). A bare
        vehicle is ``enabled = false``.
    cable_length_m : float
        Cable length d [m] (paper: 0.5).
    restitution : float
        Restitution e in [0, 1] of the cable's jerk (slack -> taut impact) along the cable [-].
        0: fully inelastic (a real rope absorbs the jerk).
    linear_drag_n_s_m : float
        Linear drag on the load's air-relative velocity [N s/m]. 0.005: a ~5 cm object.
    slack_tension_n : float
        Taut -> slack when the constraint tension drops below ``-slack_tension_n`` [N]: the
        documented tolerance that keeps round-off around exactly zero tension (free fall) from
        flipping the mode. 1e-6 N is 1e-6 of the load's weight.
    zeno_speed_m_s : float
        Impacts slower than this along the cable are made fully inelastic, so that a bouncing
        load (e > 0) settles taut in finite time instead of chattering [m/s].
    """

    enabled: bool = True
    mass_kg: float = 0.144
    cable_length_m: float = 0.5
    restitution: float = 0.0
    linear_drag_n_s_m: float = 0.005
    slack_tension_n: float = 1e-6
    zeno_speed_m_s: float = 1e-3

    def __post_init__(self):
        _check(isinstance(self.enabled, bool), "LoadParams", "enabled", "must be true or false", self.enabled)
        _check(not (isinstance(self.mass_kg, (int, float)) and self.mass_kg == 0), "LoadParams", "mass_kg",
               "must be > 0 (a vehicle without a load: load.enabled = false)", self.mass_kg)
        _numbers(self, ("mass_kg",), lo=MIN_LOAD_MASS_KG, lo_open=False)
        _numbers(self, ("cable_length_m",), lo=0.0)
        _numbers(self, ("restitution",), lo=0.0, lo_open=False, hi=1.0)
        _numbers(self, ("linear_drag_n_s_m", "slack_tension_n", "zeno_speed_m_s"), lo=0.0, lo_open=False)


@dataclass(frozen=True)
class GroundParams:
    """The floor, plane z = 0 (world frame).

    Attributes
    ----------
    load_friction_coeff : float
        Coulomb friction coefficient between load and floor [-].
    friction_reg_speed_m_s : float
        Stick speed of the Coulomb friction law [m/s] (:mod:`sim.physics.dynamics`): a load on the floor
        slower than this sticks when the friction it needs is within ``mu N`` (its residual
        velocity is removed); below it, the sliding friction's direction is blended towards
        the pull, so breakaway is continuous. It must exceed the speed friction takes off in
        one step, ``mu g dt`` (a sliding load then always stops inside the band instead of
        reversing); 0.01 m/s keeps that ratio at 0.5 at dt = 1 ms.
    load_restitution : float
        Vertical restitution of the load hitting the floor [-] (0: it stops).
    load_hop_speed_m_s : float
        A cable jerk that would lift a load resting on the floor at less than this vertical
        speed leaves it on the floor instead (the floor takes the vertical part of the jerk)
        [m/s]. 0.01 m/s is a 5 um hop: without it a load dragged along the floor makes a
        Zeno sequence of ever smaller hops (jerk, hop, land, slack, jerk...).
    """

    load_friction_coeff: float = 0.5
    friction_reg_speed_m_s: float = 0.01
    load_restitution: float = 0.0
    load_hop_speed_m_s: float = 0.01

    def __post_init__(self):
        _numbers(self, ("load_friction_coeff", "load_hop_speed_m_s"), lo=0.0, lo_open=False)
        _numbers(self, ("friction_reg_speed_m_s",), lo=0.0)
        _numbers(self, ("load_restitution",), lo=0.0, lo_open=False, hi=1.0, hi_open=True)


class ChangeKind(StrEnum):
    """The kind of a scheduled disturbance change (:class:`ScheduledChange`; the values are the
    text of the TOML file), in the kernel's code order."""

    STEP = "step"
    RAMP = "ramp"
    PULSE = "pulse"


#: Kinds of a scheduled disturbance change (:class:`ScheduledChange`), in the kernel's code order.
SCHEDULE_KINDS = tuple(ChangeKind)
#: Most scheduled changes one run takes (the kernels' parameter vector has a slot for each).
MAX_SCHEDULE = 32
#: Scheduled edges within this of a physics-step boundary take effect there [s].
SCHEDULE_TOL_S = 1e-9


@dataclass(frozen=True)
class ScheduledChange:
    """A change of the disturbance at a stated simulated time (``[[disturbance.schedule]]``).

    ``kind`` ``"step"``: the change applies from ``t_s`` on; ``"ramp"``: it grows linearly
    from 0 at ``t_s`` to the full change at ``t_s + duration_s`` (rate change / duration_s) and
    stays; ``"pulse"``: it applies on ``[t_s, t_s + duration_s)`` and is then removed. The
    changes (added to the configured values, several quantities may change at once):
    ``thrust_bias_n`` (b [N]), ``wind_mean_m_s`` (mean wind, world (x, y, z) [m/s]) and
    ``gust_sigma_m_s`` (gust rms per axis [m/s]; from 0 it turns gusts on, back to 0 off).

    Attributes
    ----------
    t_s : float  start [s], simulated time
    kind : str  ``"step" | "ramp" | "pulse"``
    duration_s : float  ramp / pulse length [s] (> 0); 0 for a step
    thrust_bias_n : float  change of b [N]
    wind_mean_m_s : (x, y, z)  change of the mean wind [m/s]
    gust_sigma_m_s : float  change of the gust rms [m/s]
    """

    t_s: float
    kind: ChangeKind = ChangeKind.STEP
    duration_s: float = 0.0
    thrust_bias_n: float = 0.0
    wind_mean_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_sigma_m_s: float = 0.0

    def __post_init__(self):
        c = "ScheduledChange"
        _check(isinstance(self.kind, str) and self.kind in SCHEDULE_KINDS, c, "kind",
               f"must be one of {', '.join(SCHEDULE_KINDS)}", self.kind)
        object.__setattr__(self, "kind", ChangeKind(self.kind))
        _numbers(self, ("t_s",), lo=0.0, lo_open=False)
        if self.kind == ChangeKind.STEP:
            _check(self.duration_s == 0, c, "duration_s", "must be 0 (or absent) for a step", self.duration_s)
        else:
            _numbers(self, ("duration_s",), lo=0.0)
        _numbers(self, ("thrust_bias_n", "gust_sigma_m_s"))
        object.__setattr__(self, "wind_mean_m_s", check_vector(f"{c}.wind_mean_m_s", self.wind_mean_m_s, 3))
        _check(self.thrust_bias_n != 0 or any(self.wind_mean_m_s) or self.gust_sigma_m_s != 0, c, "thrust_bias_n",
               "changes nothing: give thrust_bias_n, wind_mean_m_s or gust_sigma_m_s", 0.0)

    @property
    def end_s(self) -> float:
        return self.t_s + self.duration_s

    def weight(self, t_s: float, left: bool = False) -> float:
        """The fraction of the change in effect at ``t_s`` (``left``: just before ``t_s``)."""
        if self.kind == ChangeKind.RAMP:
            return min(1.0, max(0.0, (t_s - self.t_s) / self.duration_s))
        on = t_s > self.t_s if left else t_s >= self.t_s
        if self.kind == ChangeKind.PULSE:
            on = on and (t_s <= self.end_s if left else t_s < self.end_s)
        return 1.0 if on else 0.0


def _schedule(entries, path: str) -> tuple:
    out = []
    for i, o in enumerate(entries):
        if isinstance(o, ScheduledChange):
            out.append(o)
        elif isinstance(o, dict):
            out.append(params_toml.from_dict(ScheduledChange, o, f"{path}[{i}]"))
        else:
            raise ValueError(f"{path}[{i}] must be a table (t_s, kind, duration_s, thrust_bias_n, wind_mean_m_s, "
                             f"gust_sigma_m_s), got {o!r}")
    if len(out) > MAX_SCHEDULE:
        raise ValueError(f"{path} has {len(out)} entries, at most {MAX_SCHEDULE}")
    return tuple(out)


@dataclass(frozen=True)
class DisturbanceParams:
    """Thrust disturbance and battery, and the schedule of disturbance changes.

    The actual collective thrust is the rotors' thrust plus ``b(t)`` along the body z axis:
    ``b(t) = thrust_bias_n + clip(drift_n_per_s * t, -drift_max_n, +drift_max_n)
    + sum_k w_k(t) schedule[k].thrust_bias_n`` (the paper's b, a slow drift such as battery sag,
    and the scheduled steps, ramps and pulses, :class:`ScheduledChange`, whose ``w_k(t)`` is
    the fraction in effect). The schedule changes the wind's mean and gust rms the same way
    (:meth:`wind_mean_m_s` / :meth:`gust_sigma_m_s`). The simulator applies a step or a pulse
    edge exactly at its time (a physics step is split there; an edge within 1e-9 s of a step
    boundary is taken at the boundary). The battery voltage is reported only (it does not
    change the thrust; model its effect with the drift):
    ``V = full_v - sag_v_per_s * t - internal_ohm * amps_per_newton * total_rotor_thrust``.

    Attributes
    ----------
    thrust_bias_n : float  [N]  (paper Sec. VII uses 0.2)
    drift_n_per_s : float  [N/s]
    drift_max_n : float  [N] (absolute cap of the drift part)
    battery_full_v : float  [V] 12.6: a charged 3S LiPo (IRIS+ 5.1 Ah 3S).
    battery_sag_v_per_s : float  [V/s] 0.0023: 12.6 V -> 10.5 V in a 15 min flight.
    battery_internal_ohm : float  [ohm]
    battery_amps_per_newton : float  [A/N] 0.75: about 12 A at the 15.6 N hover with the load.
    schedule : tuple of ScheduledChange  (at most :data:`MAX_SCHEDULE`)
    """

    thrust_bias_n: float = 0.0
    drift_n_per_s: float = 0.0
    drift_max_n: float = 0.0
    battery_full_v: float = 12.6
    battery_sag_v_per_s: float = 0.0023
    battery_internal_ohm: float = 0.03
    battery_amps_per_newton: float = 0.75
    schedule: tuple[ScheduledChange, ...] = ()

    def thrust_disturbance_n(self, t_s: float) -> float:
        """b(t) [N] along body z (the kernel's :func:`sim.physics.dynamics.thrust_disturbance`)."""
        drift = min(self.drift_max_n, max(-self.drift_max_n, self.drift_n_per_s * t_s))
        b = self.thrust_bias_n + drift
        for e in self.schedule:
            if e.thrust_bias_n != 0:
                b += e.thrust_bias_n * e.weight(t_s)
        return b

    def wind_mean_m_s(self, base_m_s, t_s: float, left: bool = False) -> tuple[float, float, float]:
        """The mean wind [m/s] at ``t_s``: ``base_m_s`` (``WindParams.mean_m_s``) plus the schedule."""
        w = [float(x) for x in base_m_s]
        for e in self.schedule:
            f = e.weight(t_s, left)
            for k in range(3):
                w[k] += e.wind_mean_m_s[k] * f
        return (w[0], w[1], w[2])

    def gust_sigma_m_s(self, base_m_s: float, t_s: float, left: bool = False) -> float:
        """The gust rms [m/s] at ``t_s``: ``base_m_s`` (``WindParams.gust_sigma_m_s``) plus the schedule."""
        return base_m_s + sum(e.gust_sigma_m_s * e.weight(t_s, left) for e in self.schedule)

    def battery_voltage_v(self, t_s: float, total_rotor_thrust_n: float) -> float:
        """Reported battery voltage [V] at ``t_s`` with the rotors producing a total thrust [N]."""
        return (self.battery_full_v - self.battery_sag_v_per_s * t_s
                - self.battery_internal_ohm * self.battery_amps_per_newton * total_rotor_thrust_n)

    def __post_init__(self):
        _numbers(self, ("thrust_bias_n", "drift_n_per_s"))
        _numbers(self, ("drift_max_n", "battery_full_v", "battery_sag_v_per_s", "battery_internal_ohm",
                        "battery_amps_per_newton"), lo=0.0, lo_open=False)
        if not isinstance(self.schedule, (list, tuple)):
            raise ValueError(f"DisturbanceParams.schedule must be a list of scheduled changes, got {self.schedule!r}")
        object.__setattr__(self, "schedule", _schedule(self.schedule, "disturbance.schedule"))


@dataclass(frozen=True)
class WindParams:
    """Wind: constant plus gusts, world frame.

    Gusts are a sum of :data:`sim.physics.packing.N_GUST` sinusoids per axis
    (:func:`sim.physics.packing.gust_components`) with random phases (from the simulator's seed), log-spaced frequencies in [0.05, 20] rad/s and amplitudes that follow
    the Dryden-like spectrum ``Phi(w) = sigma^2 (2 L / (pi V)) / (1 + (L w / V)^2)`` with
    ``V = max(|mean|, 1 m/s)``: deterministic given the seed, identical in single and batch runs.
    Drag acts on the air-relative velocity of both bodies (linear coefficients in
    :class:`VehicleParams` and :class:`LoadParams`).

    Attributes
    ----------
    mean_m_s : (x, y, z)  [m/s], world frame
    gust_sigma_m_s : float  RMS gust speed per axis [m/s] (0 disables gusts)
    gust_length_scale_m : float  Dryden length scale L [m]
    """

    mean_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_sigma_m_s: float = 0.0
    gust_length_scale_m: float = 5.0

    def __post_init__(self):
        c = "WindParams"
        object.__setattr__(self, "mean_m_s", check_vector(f"{c}.mean_m_s", self.mean_m_s, 3))
        _numbers(self, ("gust_sigma_m_s",), lo=0.0, lo_open=False)
        _numbers(self, ("gust_length_scale_m",), lo=0.0)


#: the bodies a scripted occlusion may hide
OCCLUSION_ROLES = (ROLE_VEHICLE, ROLE_LOAD)


@dataclass(frozen=True)
class Occlusion:
    """A scripted occlusion: ``role`` is not tracked for capture times in [t_start_s, t_end_s)."""

    role: str
    t_start_s: float
    t_end_s: float

    def __post_init__(self):
        _check(self.role in OCCLUSION_ROLES, "Occlusion", "role",
               f"must be one of {', '.join(repr(r) for r in OCCLUSION_ROLES)} (the body hidden; lower case)", self.role)
        _check(math.isfinite(self.t_start_s) and math.isfinite(self.t_end_s) and self.t_end_s > self.t_start_s,
               "Occlusion", "t_end_s", "must be finite and > t_start_s", (self.t_start_s, self.t_end_s))


@dataclass(frozen=True)
class MocapParams:
    """What QTM reports: see :mod:`sim.physics.mocap_model`.

    Attributes
    ----------
    rate_hz : float  capture rate [Hz] (200)
    latency_s : float  capture -> available delay [s]; 0.0065: measured Qualisys end-to-end
        latency in labs is about 6-7 ms at 160-200 Hz.
    latency_jitter_s : float  uniform extra delay in [0, jitter] per frame [s]
    pos_noise_m : float  per-axis Gaussian position noise [m] (0.2 mm)
    att_noise_rad : float  per-axis small-angle Gaussian attitude noise [rad] (0.1 deg)
    residual_mm : float  reported mean fit residual [mm]
    dropout_prob_vehicle, dropout_prob_load : float  per-frame probability that the body is
        lost (NaN, tracked False) [-]
    frame_drop_prob : float  per-frame probability that a whole frame never arrives (a gap in
        frame numbers) [-]
    occlusions : tuple of Occlusion  scripted losses
    first_frame_number : int
    clock_offset_us : int  QTM's capture clock at simulated t = 0 [us]
    load_is_marker : bool  the load is a 3D marker (no orientation: quaternion NaN)
    """

    rate_hz: float = 200.0
    latency_s: float = 0.0065
    latency_jitter_s: float = 0.0005
    pos_noise_m: float = 0.0002
    att_noise_rad: float = math.radians(0.1)
    residual_mm: float = 0.5
    dropout_prob_vehicle: float = 0.0
    dropout_prob_load: float = 0.0
    frame_drop_prob: float = 0.0
    occlusions: tuple[Occlusion, ...] = ()
    first_frame_number: int = 1
    clock_offset_us: int = 0
    load_is_marker: bool = True

    def __post_init__(self):
        c = "MocapParams"
        _numbers(self, ("rate_hz",), lo=0.0, hi=10000.0)
        _numbers(self, ("latency_s", "latency_jitter_s", "pos_noise_m", "att_noise_rad", "residual_mm"), lo=0.0,
                 lo_open=False)
        for name in ("latency_s", "latency_jitter_s"):
            _check(getattr(self, name) <= MAX_MOCAP_LATENCY_S, c, name,
                   f"is a delay in seconds, at most {MAX_MOCAP_LATENCY_S:g} s (QTM's processing latency is a few "
                   f"milliseconds: 6.5 ms is 0.0065; a value typed in milliseconds is 1000 times too large)",
                   getattr(self, name))
        _numbers(self, ("dropout_prob_vehicle", "dropout_prob_load", "frame_drop_prob"), lo=0.0, lo_open=False, hi=1.0)
        occ = []
        for o in self.occlusions:
            if isinstance(o, Occlusion):
                occ.append(o)
            elif isinstance(o, dict):
                occ.append(params_toml.from_dict(Occlusion, o, "mocap.occlusions[]"))
            else:
                try:
                    occ.append(Occlusion(*o))
                except TypeError:
                    raise ValueError(f"MocapParams.occlusions entries must be Occlusion, dict or (role, t_start_s, t_end_s), got {o!r}") from None
        object.__setattr__(self, "occlusions", tuple(occ))
        _check(int(self.first_frame_number) == self.first_frame_number and self.first_frame_number >= 0, c,
               "first_frame_number", "must be an integer >= 0", self.first_frame_number)


_SECTIONS = {
    "vehicle": VehicleParams,
    "rotors": RotorParams,
    "rate_loop": RateLoopParams,
    "load": LoadParams,
    "ground": GroundParams,
    "disturbance": DisturbanceParams,
    "wind": WindParams,
    "mocap": MocapParams,
}



# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SimParams:
    """Everything the simulator needs, composed.

    Attributes
    ----------
    dt_s : float
        Physics step [s]. 0.001 s. The rate loop has its own clock (``rate_loop.rate_hz``;
        a tick inside a step splits it there), so refining the step refines the integration
        only: the trajectory converges at fourth order (``tests/test_sim_accuracy.py``).
    g_m_s2 : float
        Gravity [m/s^2].
    """

    vehicle: VehicleParams = field(default_factory=VehicleParams)
    rotors: RotorParams = field(default_factory=RotorParams)
    rate_loop: RateLoopParams = field(default_factory=RateLoopParams)
    load: LoadParams = field(default_factory=LoadParams)
    ground: GroundParams = field(default_factory=GroundParams)
    disturbance: DisturbanceParams = field(default_factory=DisturbanceParams)
    wind: WindParams = field(default_factory=WindParams)
    mocap: MocapParams = field(default_factory=MocapParams)
    dt_s: float = 0.001
    g_m_s2: float = G_M_S2

    def __post_init__(self):
        c = "SimParams"
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in ("dt_s", "g_m_s2"):
                continue
            if not isinstance(v, _SECTIONS[f.name]):
                raise ValueError(f"{c}.{f.name} must be a {_SECTIONS[f.name].__name__}, got {type(v).__name__}")
        _check(math.isfinite(self.dt_s) and 1e-5 <= self.dt_s <= 0.004, c, "dt_s",
               "must be in [1e-5, 0.004] s", self.dt_s)
        _numbers(self, ("g_m_s2",), lo=0.0)
        _check(self.ground.friction_reg_speed_m_s > self.ground.load_friction_coeff * self.g_m_s2 * self.dt_s,
               c, "ground.friction_reg_speed_m_s", "too small for dt_s (needs mu g dt / v_reg < 1)",
               self.ground.friction_reg_speed_m_s)
        for e in self.disturbance.schedule:
            for t in (e.t_s, e.end_s):
                for left in (False, True):
                    sg = self.disturbance.gust_sigma_m_s(self.wind.gust_sigma_m_s, t, left)
                    _check(sg >= -1e-12, c, "disturbance.schedule",
                           f"takes the gust rms to {sg:g} m/s at t = {t:g} s (it must stay >= 0)", e)
        for sec, body in (("load", self.load), ("vehicle", self.vehicle)):
            _check(body.linear_drag_n_s_m * self.dt_s < RK4_DAMPING_LIMIT * body.mass_kg, c, f"{sec}.linear_drag_n_s_m",
                   f"too large for {sec}.mass_kg = {body.mass_kg:g} kg and dt_s (needs c dt / m < {RK4_DAMPING_LIMIT})",
                   body.linear_drag_n_s_m)

    # ---- constructors ----------------------------------------------------------------------
    @classmethod
    def default(cls) -> SimParams:
        """IRIS+ class vehicle with the paper's load, no disturbance, no wind."""
        return cls()

    @classmethod
    def from_dict(cls, d: dict, base: SimParams | None = None) -> SimParams:
        """Parameters from a nested dict, starting from ``base`` (default: :meth:`default`).

        ``{"dt_s": 0.002, "load": {"mass_kg": 0.2}, "wind": {"mean_m_s": [1, 0, 0]}}``.
        Unknown keys and bad values raise ``ValueError`` naming them.
        """
        return params_toml.from_dict(cls, d, "", base=base if base is not None else cls.default())

    def to_dict(self) -> dict:
        """Plain nested dict (JSON/TOML-friendly) that :meth:`from_dict` reads back."""
        return params_toml.to_plain(dataclasses.asdict(self))

    # ---- thrust model helpers (what a flight tool needs to turn newtons into thrust_norm) ---
    @property
    def load_mass_kg(self) -> float:
        """The load's mass [kg], 0 for a bare vehicle (``load.enabled = false``)."""
        return self.load.mass_kg if self.load.enabled else 0.0

    @property
    def total_mass_kg(self) -> float:
        return self.vehicle.mass_kg + self.load_mass_kg

    def collective_thrust_n(self, thrust_norm: float) -> float:
        """Total rotor thrust [N] in steady state for a collective normalized thrust with zero
        torque demand (equal motor commands), disturbance not included."""
        u = motor_command(float(thrust_norm), self.rate_loop.thr_mdl_fac, self.rotors.idle_u)
        return 4.0 * self.rotors.thrust_max_n * curve(u, self.rotors.thrust_curve_fac)

    def thrust_norm_for(self, total_thrust_n: float) -> float:
        """Inverse of :meth:`collective_thrust_n`: the normalized thrust giving a total rotor
        thrust [N]; raises ValueError outside the achievable range."""
        r = self.rotors
        frac = float(total_thrust_n) / (4.0 * r.thrust_max_n)
        u = curve_inverse(frac, r.thrust_curve_fac) if frac <= 1.0 + 1e-12 else math.nan
        if not u >= r.idle_u - 1e-12:
            raise ValueError(f"total_thrust_n={total_thrust_n!r} outside the achievable range "
                             f"[{self.collective_thrust_n(0.0):.3f}, {self.collective_thrust_n(1.0):.3f}] N")
        t_lin = (u - r.idle_u) / (1.0 - r.idle_u)
        return min(1.0, max(0.0, curve(t_lin, self.rate_loop.thr_mdl_fac)))

    def hover_thrust_norm(self, with_load: bool = True) -> float:
        """Normalized thrust that holds the vehicle (and the hanging load) in hover with the
        configured constant thrust bias ``b`` (drift and drag not included)."""
        m = self.total_mass_kg if with_load else self.vehicle.mass_kg
        return self.thrust_norm_for(m * self.g_m_s2 - self.disturbance.thrust_bias_n)


def max_load_mass_kg(p: SimParams) -> float:
    """Heaviest load [kg] the vehicle of ``p`` hovers with at :data:`MAX_HOVER_THRUST_NORM`
    (the constant thrust bias ``b`` included): ``(T(0.8) + b) / g - M``. May be <= 0 when the
    vehicle alone needs more."""
    return (p.collective_thrust_n(MAX_HOVER_THRUST_NORM) + p.disturbance.thrust_bias_n) / p.g_m_s2 - p.vehicle.mass_kg


def check_liftable(p: SimParams) -> None:
    """Raise ValueError (naming ``load.mass_kg`` and its bound) unless the vehicle hovers with
    its load at no more than :data:`MAX_HOVER_THRUST_NORM`. The simulator itself can simulate
    an overloaded vehicle (it stays on the floor); a flight or a bench session with one is
    nonsense, so the runners call this before they start."""
    m_max = max_load_mass_kg(p)
    full = f"4 rotors x {p.rotors.thrust_max_n:g} N at full thrust"
    if m_max <= 0.0:
        raise ValueError(f"vehicle.mass_kg = {p.vehicle.mass_kg:g} kg: the vehicle alone needs more than "
                         f"{MAX_HOVER_THRUST_NORM:.0%} of its thrust ({full}) to hover (PX4's MPC_THR_HOVER limit)")
    if p.load_mass_kg >= m_max:
        raise ValueError(f"load.mass_kg = {p.load.mass_kg:g} kg is more than the vehicle can carry: it must be "
                         f"< {m_max:.3g} kg, the load the {p.vehicle.mass_kg:g} kg vehicle hovers with at "
                         f"{MAX_HOVER_THRUST_NORM:.0%} of its thrust ({full}; PX4's MPC_THR_HOVER limit)")
