"""The estimator's model input: the accelerations the sent command implies until the next
step (:func:`app.core.state_estimator.model_accelerations`), which the mocap filters predict
with. Without it, mocap noise in the cable rate w biases b_hat through the ``v_om e_w . tau``
term of its update (b_hat 0.27 N instead of 0.2 N and 2.5 cm of height error on the paper's
circle at 0.2 mm noise).

The force on the vehicle is the thrust model's thrust plus b_hat along the *current* body z
axis (so the attitude loop's lag is in it), less the horizontal integral force F_I (the
flight code's estimate of the steady external force, wind: F_I ~ -F_ext once settled).
"""

from __future__ import annotations

import math

import numpy as np

from app.core.params import SystemParams, ThrustModelParams
from app.core.state_estimator import StateEstimate, estimate_floats
from app.core.thrust_model import thrust_force_n


def model_force_n(thrust_norm: float, thrust_model: ThrustModelParams, b_hat_n: float, q_wxyz,
                  force_integral_n: np.ndarray) -> np.ndarray:
    """Force the command puts on the vehicle [N, world]: ``(U(thrust_norm) + b_hat) z_body - F_I``."""
    return np.array(_model_force_floats(thrust_norm, thrust_model, b_hat_n, q_wxyz, force_integral_n))


def _model_force_floats(thrust_norm: float, thrust_model: ThrustModelParams, b_hat_n: float, q_wxyz,
                        force_integral_n) -> tuple:
    """:func:`model_force_n` as a tuple of 3 Python floats."""
    U = thrust_force_n(thrust_norm, thrust_model) + b_hat_n
    q = q_wxyz.tolist() if type(q_wxyz) is np.ndarray else q_wxyz
    w, x, y, z = float(q[0]), float(q[1]), float(q[2]), float(q[3])
    # body z axis in world: quat_to_rotmat(q)[:, 2]
    f0, f1, f2 = force_integral_n.tolist() if type(force_integral_n) is np.ndarray else \
        (float(force_integral_n[0]), float(force_integral_n[1]), float(force_integral_n[2]))
    # per component on Python floats (numpy's overhead dominates on 3 elements)
    return (U * (2 * (x * z + w * y)) - f0, U * (2 * (y * z - w * x)) - f1, U * (1 - 2 * (x * x + y * y)) - f2)


def cable_model(est: StateEstimate, floor_z_m: float, cable_length_id_m: float, cable_length_m: float,
                cable_length_min_m: float) -> tuple[float, bool, bool]:
    """(cable length d [m], taut, load on the floor) the model flies: the measured length once
    known (then taut within 1 cm of it, off the floor); before, the configured length, and a
    load off the floor (by the same 1 cm as ``on floor``: a load there on a cable that short
    is carried by it) on a cable no shorter than the tolerance allows (``cable_length_min_m``)
    counts as hanging."""
    f = est.__dict__.get("_floats")  # an estimate of StateEstimator.estimate: its floats
    lz = f[11] if f is not None else float(est.load_pos_m[2])
    on_floor = lz < floor_z_m + 0.01
    d_id = cable_length_id_m
    if math.isfinite(d_id):
        return d_id, est.cable_dist_m > d_id - 0.01 and not on_floor, on_floor
    d = cable_length_m
    taut = est.cable_dist_m > min(d, cable_length_min_m) - 0.01 and not on_floor \
        if est.cable_dist_m < d - 0.01 else not on_floor
    return d, taut, on_floor


def model_input(est: StateEstimate, thrust_norm: float, q_wxyz, b_hat_n: float, force_integral_n: np.ndarray,
                system: SystemParams, thrust_model: ThrustModelParams, floor_z_m: float, cable_length_id_m: float,
                cable_length_min_m: float, drag_vehicle_n_s_m: float, drag_load_n_s_m: float):
    """(vehicle, load) accelerations [m/s^2, world], each a tuple of 3 Python floats, to give
    the estimator, or None when they are not finite."""
    s = system
    d, taut, on_floor = cable_model(est, floor_z_m, cable_length_id_m, s.cable_length_m, cable_length_min_m)
    f = estimate_floats(est)  # n, w, the vehicle filter's V, the load's v
    q = q_wxyz.tolist() if type(q_wxyz) is np.ndarray else q_wxyz
    fi = force_integral_n.tolist() if type(force_integral_n) is np.ndarray else force_integral_n
    # _model_force_floats and model_accelerations_floats in one compiled call
    o = (_kernel or _get_kernel())(
        float(thrust_norm), float(thrust_model.thrust_max_n), float(thrust_model.curve_factor), float(b_hat_n),
        float(q[0]), float(q[1]), float(q[2]), float(q[3]), float(fi[0]), float(fi[1]), float(fi[2]),
        float(s.vehicle_mass_kg), float(s.load_mass_kg), float(d), *f[24:30], *f[3:6], *f[12:15], bool(taut),
        bool(on_floor), float(drag_vehicle_n_s_m), float(drag_load_n_s_m), float(s.gravity_m_s2))
    if o[0] == 1.0:
        return o[1:4], o[4:7]
    return None


_kernel = None


def _get_kernel():
    """:func:`app.core.state_estimator.model_input_kernel`, compiled (:mod:`app.core.tick_kernels`)."""
    global _kernel
    from app.core.tick_kernels import get_tick_kernel

    _kernel = get_tick_kernel("model_input")
    return _kernel
