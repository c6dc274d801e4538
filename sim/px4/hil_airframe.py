"""The bench vehicle as a PX4 airframe: the parameters that make a real PX4 fly the project's
IRIS+-class quadrotor on :mod:`sim.px4.hil`, each traced to the vehicle model.

:func:`airframe_params` computes them from a :class:`sim.physics.params.SimParams` (so a lab
that changes the model gets matching parameters); :data:`AIRFRAME_FILE` is the file for the
default vehicle, in the project's parameter-file format (``NAME VALUE  # where it comes
from``, read by :func:`sim.px4.sitl.read_param_file` and handed to PX4 as
``PX4_PARAM_NAME=VALUE``: PX4's ``rcS`` sets them after the airframe's defaults). A test keeps
the file equal to what the function writes.

PX4 conventions (``src/modules/control_allocator/module.yaml``): rotor positions
``CA_ROTORn_PX/PY`` are FRD body [m] from the centre of gravity; ``CA_ROTORn_KM`` is the yaw
moment per newton of thrust, positive for a CCW rotor; ``CA_ROTORn_CT`` the thrust at full
output [N] (``Thrust = CT * u^2``, only its ratio between rotors matters to a multicopter's
normalized allocation). Rotor ``n`` is output ``PWM_MAIN_FUNC(n+1) = 101 + n`` (Motor n+1),
the project's motor ``n+1`` (``RotorParams``: 1 front-right CCW, 2 rear-left CCW, 3
front-left CW, 4 rear-right CW).
"""

from __future__ import annotations

from pathlib import Path

from app.core.px4_lab import LAB_PROFILE
from sim.physics.params import SimParams

#: The default vehicle's airframe file.
AIRFRAME_FILE = Path(__file__).resolve().parent / "airframes" / "slung_bench_quad.params"

#: PX4 airframe the parameters go on: ``10016_none_iris`` (``ROMFS/px4fmu_common/init.d-posix/
#: airframes``), a quadrotor whose simulator is ``simulator_mavlink`` (``px4-rc.simulator``:
#: not SIH, not Gazebo, not jMAVSim), started with ``PX4_SYS_AUTOSTART=10016``.
BASE_AUTOSTART = 10016

#: Rotor n (PX4 CA index) -> (sign of x, sign of y in FRD, sign of KM, name)
_LAYOUT = ((+1, +1, +1, "motor 1 front-right CCW"), (-1, -1, +1, "motor 2 rear-left CCW"),
           (+1, -1, -1, "motor 3 front-left CW"), (-1, +1, -1, "motor 4 rear-right CW"))


def _g(v: float) -> str:
    return f"{v:.6g}"


def airframe_params(p: SimParams | None = None, profile: str = "vision-only") -> list[tuple[str, str, str]]:
    """``(NAME, VALUE, where it comes from)`` for the vehicle of ``p`` (default: the default
    vehicle with its load). ``profile``: ``vision-only`` (the mocap lab's EKF2, from
    :data:`app.core.px4_lab.LAB_PROFILE`) or ``stock`` (PX4's EKF2 defaults)."""
    if profile not in ("vision-only", "stock"):
        raise ValueError(f"profile {profile!r}: expected 'vision-only' or 'stock'")
    p = p if p is not None else SimParams.default()
    r = p.rotors
    out: list[tuple[str, str, str]] = [
        ("CA_AIRFRAME", "0", "multicopter (control_allocator module.yaml)"),
        ("CA_ROTOR_COUNT", "4", "RotorParams: four rotors, PX4 quad-X order"),
    ]
    for n, (sx, sy, sk, name) in enumerate(_LAYOUT):
        out += [
            (f"CA_ROTOR{n}_PX", _g(sx * r.rotor_x_m), f"{name}: RotorParams.rotor_x_m, FRD x forward [m]"),
            (f"CA_ROTOR{n}_PY", _g(sy * r.rotor_y_m), f"{name}: RotorParams.rotor_y_m, FRD y right [m]"),
            (f"CA_ROTOR{n}_KM", _g(sk * r.yaw_moment_m),
             f"{name}: RotorParams.yaw_moment_m [N m / N], + for CCW"),
            (f"CA_ROTOR{n}_CT", _g(r.thrust_max_n), f"{name}: RotorParams.thrust_max_n, thrust at full output [N]"),
        ]
    for n in range(4):
        out.append((f"PWM_MAIN_FUNC{n + 1}", str(101 + n), f"output {n + 1} is Motor {n + 1} (HIL_ACTUATOR_CONTROLS "
                                                           f"controls[{n}])"))
    fac = p.rate_loop.thr_mdl_fac
    hover = p.hover_thrust_norm()
    out += [
        ("THR_MDL_FAC", _g(fac), "RateLoopParams.thr_mdl_fac (PX4's default): PX4 hands its normalized thrust to "
                                 "the motors unchanged, as the emulated bench's autopilot does and as the flight "
                                 f"code's thrust model assumes (force = the motors' own curve, fac "
                                 f"{_g(r.thrust_curve_fac)}, of it)"),
        ("MPC_THR_HOVER", f"{hover:.3f}",
         f"SimParams.hover_thrust_norm with THR_MDL_FAC {_g(fac)}: vehicle {_g(p.vehicle.mass_kg)} kg + load "
         f"{_g(p.load_mass_kg)} kg at {_g(p.g_m_s2)} m/s^2 over 4 x {_g(r.thrust_max_n)} N"),
    ]
    if profile == "vision-only":
        for rule in LAB_PROFILE:
            v = int(rule.want) if rule.is_int else rule.want
            out.append((rule.name, _g(v), f"app.core.px4_lab.LAB_PROFILE: {rule.why}"))
    return out


def airframe_text(p: SimParams | None = None, profile: str = "vision-only") -> str:
    """The parameter file of :func:`airframe_params` (the format of :data:`AIRFRAME_FILE`)."""
    rows = airframe_params(p, profile)
    head = [
        "# The slung-load bench vehicle as a PX4 airframe, for PX4 SITL on the project's HIL simulator",
        "# (sim/px4/hil.py). Written by sim.px4.hil_airframe.airframe_text() from the default SimParams;",
        "# each value says where it comes from in the vehicle model. Load it onto PX4's airframe",
        f"# {BASE_AUTOSTART}_none_iris (PX4_SYS_AUTOSTART={BASE_AUTOSTART}) as PX4_PARAM_NAME=VALUE variables.",
        f"# Profile: {profile}.",
    ]
    w = max(len(n) + len(v) + 1 for n, v, _ in rows)
    return "\n".join(head + [f"{(n + ' ' + v).ljust(w)}  # {why}" for n, v, why in rows]) + "\n"
