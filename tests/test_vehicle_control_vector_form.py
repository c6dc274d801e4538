"""The vehicle-only cascade runs on Python floats per tick; it must compute what its vector
form (the module docstring's equations, written here with numpy on 3-vectors) computes, to
1e-12, on every branch: velocity and tilt limits, thrust clamps, the backward-difference D
term, swing damping, the hover thrust with the load, and the anti-windup integral."""

import math

import numpy as np
import pytest

from app.core.params import G_M_S2
from app.core.vehicle_control import PX4_BASELINE_GAINS, VehicleGains, VehiclePositionController

E3 = np.array([0.0, 0.0, 1.0])


class VectorForm:
    """The cascade of app.core.vehicle_control in numpy form (the specification)."""

    def __init__(self, M, m, g, tilt, tmin, tmax):
        self.M, self.m, self.g, self.tilt, self.tmin, self.tmax = M, m, g, tilt, tmin, tmax
        self.integral, self.prev = np.zeros(3), None

    def step(self, dt, P, V, Pr, Vr, Ar, f, acc, rel, k, hover):
        g = self.g
        kp = np.array([g.kp_xy, g.kp_xy, g.kp_z])
        kv = np.array([g.kv_xy, g.kv_xy, g.kv_z])
        ki = np.array([g.ki_xy, g.ki_xy, g.ki_z])
        kd = np.array([g.kd_xy, g.kd_xy, g.kd_z])
        v_sp = Vr + kp * (Pr - P)
        h = math.hypot(v_sp[0], v_sp[1])
        if h > g.max_vel_xy_m_s:
            v_sp[:2] *= g.max_vel_xy_m_s / h
        v_up = g.max_vel_z_m_s if g.max_vel_z_up_m_s is None else g.max_vel_z_up_m_s
        v_sp[2] = min(max(v_sp[2], -g.max_vel_z_m_s), v_up)
        e_v = v_sp - V
        if acc is not None:
            dv = acc
        else:
            dv = np.zeros(3) if self.prev is None or dt <= 0 else (V - self.prev) / dt
        self.prev = V.copy()
        a_sp = Ar + kv * e_v + ki * self.integral - kd * dv
        if rel is not None and k > 0.0:
            a_sp[:2] += k * rel[:2]
        f = min(max(f, 0.0), 1.0)
        F = (self.M + f * self.m) * (a_sp + G_M_S2 * E3) if hover else \
            self.M * (a_sp + G_M_S2 * E3) + f * self.m * G_M_S2 * E3
        sat = False
        Fz = max(F[2], 1e-3)
        Fh, Fh_max = math.hypot(F[0], F[1]), Fz * math.tan(self.tilt)
        if Fh > Fh_max:
            F[:2] *= Fh_max / Fh
            sat = True
        F[2] = Fz
        U = float(np.linalg.norm(F))
        if U > self.tmax or U < self.tmin:
            sat = True
            F *= min(max(U, self.tmin), self.tmax) / U
            U = float(np.linalg.norm(F))
        if dt > 0 and not sat:
            lim = g.integral_limit_m_s2 / np.maximum(ki, 1e-9)
            self.integral = np.clip(self.integral + e_v * dt, -lim, lim)
        return U, F / U, F, a_sp, v_sp, sat


@pytest.mark.parametrize("gains, hover", [(VehicleGains(), False), (PX4_BASELINE_GAINS, True),
                                          (VehicleGains(ki_xy=0.0, kd_z=0.3, max_vel_z_up_m_s=0.5), False)])
def test_float_step_equals_the_vector_form(gains, hover):
    rng = np.random.default_rng(7)
    args = (1.5, 0.2, gains, math.radians(35.0), 0.5, 30.0)
    fast, spec = VehiclePositionController(*args[:2], args[2], tilt_max_rad=args[3], thrust_min_n=args[4],
                                           thrust_max_n=args[5]), VectorForm(*args)
    branches = {"vel_limited": 0, "tilt": 0, "clamp": 0, "integrating": 0}
    for i in range(3000):
        scale = rng.choice([0.1, 1.0, 6.0])  # small errors, ordinary ones, and ones past every limit
        P, V, Pr = rng.normal(0, scale, 3), rng.normal(0, scale, 3), rng.normal(0, scale, 3)
        Vr, Ar = rng.normal(0, scale, 3), rng.normal(0, scale, 3)
        acc = rng.normal(0, scale, 3) if i % 3 else None
        rel = rng.normal(0, 1, 3) if i % 4 == 0 else None
        k, f, dt = float(rng.choice([0.0, 2.5])), float(rng.uniform(-0.2, 1.2)), float(rng.choice([0.0, 0.004, 0.02]))
        got = fast.step(dt, P, V, Pr, Vr, Ar, f, acc_m_s2=acc, swing_rel_vel_m_s=rel, swing_damping_1_s=k,
                        hover_with_load=hover)
        want = spec.step(dt, P.copy(), V.copy(), Pr.copy(), Vr.copy(), Ar.copy(), f, acc, rel, k, hover)
        assert got.saturated == want[5]
        assert got.thrust_n == pytest.approx(want[0], abs=1e-12)
        for a, b in zip((got.thrust_dir_world, got.force_world_n, got.acc_sp_m_s2, got.vel_sp_m_s), want[1:5], strict=True):
            assert np.max(np.abs(np.asarray(a) - b)) <= 1e-12
        assert np.max(np.abs(fast.integral - spec.integral)) <= 1e-12
        branches["vel_limited"] += math.hypot(*want[4][:2]) >= gains.max_vel_xy_m_s - 1e-9
        branches["tilt"] += want[5] and want[0] < 30.0
        branches["clamp"] += abs(want[0] - 30.0) < 1e-9 or abs(want[0] - 0.5) < 1e-9
        branches["integrating"] += (not want[5]) and dt > 0
    # every branch was taken
    assert all(n > 20 for n in branches.values()), branches


def test_ref_none_and_lists_are_accepted():
    c = VehiclePositionController(1.5, 0.2)
    a = c.step(0.01, [0.0, 0.0, 1.0], (0.0, 0.0, 0.0), np.array([0.1, 0.0, 1.2]))
    b = VehiclePositionController(1.5, 0.2).step(0.01, np.zeros(3) + E3, np.zeros(3), [0.1, 0.0, 1.2],
                                                 np.zeros(3), np.zeros(3))
    assert np.array_equal(a.force_world_n, b.force_world_n)
    with pytest.raises(ValueError, match="pos_m"):
        c.step(0.01, [0.0, 0.0], np.zeros(3), np.zeros(3))
