"""PX4's MC_YAW_TQ_CUTOFF in the bench rate loop: a first-order low-pass of the yaw torque
demand (PX4 ``AlphaFilter`` in ``mc_rate_control``, default 2 Hz), settable as a PX4 parameter."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.physics.packing import PI_YTQ, alpha_filter_factor, pack_params
from sim.physics.params import SimParams
from sim.physics.simulator import InitialCondition, Simulator
from sim.px4.bench_vehicle import BenchVehicle
from sim.px4.params import ParamStore, spec


def _yaw_deg(sim) -> float:
    R = sim.state.vehicle_rotmat
    return math.degrees(math.atan2(R[1, 0], R[0, 0]))


def _step(p: SimParams, rate_frd_deg_s: float = 45.0, span_s: float = 1.0, sim=None):
    """(yaw turned [deg, FRD sense], the torque demand's yaw samples, one per physics step)."""
    sim = sim or Simulator(p, InitialCondition.hovering(p, pos_m=(0.0, 0.0, 20.0)))
    sim.set_rate_setpoint((0.0, 0.0, math.radians(rate_frd_deg_s)), p.hover_thrust_norm())
    y0 = _yaw_deg(sim)
    tq = []
    for _ in range(int(round(span_s / p.dt_s))):
        sim.step(1)
        tq.append(float(sim.state.torque_sp_frd[2]))
    return -(_yaw_deg(sim) - y0), np.array(tq)


def test_default_is_px4s_and_the_factor_is_the_alpha_filter():
    assert SimParams.default().rate_loop.yaw_torque_cutoff_hz == 2.0
    assert spec("MC_YAW_TQ_CUTOFF").default == 2.0
    T, fc = 1.0 / 400.0, 2.0
    assert alpha_filter_factor(400.0, fc) == pytest.approx(T / (T + 1.0 / (2.0 * math.pi * fc)), rel=1e-15)
    assert alpha_filter_factor(400.0, 0.0) == 1.0
    assert pack_params(SimParams.default())[PI_YTQ] == pytest.approx(alpha_filter_factor(400.0, 2.0), rel=1e-15)
    with pytest.raises(ValueError, match="yaw_torque_cutoff_hz"):
        SimParams.from_dict({"rate_loop": {"yaw_torque_cutoff_hz": -1.0}})


def test_the_yaw_torque_is_low_passed_and_the_yaw_step_is_near_px4s():
    """+45 deg/s for 1 s: PX4 v1.17 SITL turned 26 deg. The filtered demand rises with the
    filter's time constant (1 / (2 pi 2 Hz) = 80 ms): the unfiltered one jumps at once."""
    filt = SimParams.default()
    off = SimParams.from_dict({"rate_loop": {"yaw_torque_cutoff_hz": 0.0}})
    yaw_f, tq_f = _step(filt)
    yaw_0, tq_0 = _step(off)
    print(f"yaw step: {yaw_f:.1f} deg with MC_YAW_TQ_CUTOFF 2 Hz, {yaw_0:.1f} deg without (PX4 26)")
    assert yaw_f == pytest.approx(26.0, abs=2.0)
    assert yaw_f < yaw_0 - 0.5
    # first rate-loop tick: the unfiltered demand is P e (+ I, + FF); the filtered one a of it
    a = alpha_filter_factor(filt.rate_loop.rate_hz, 2.0)
    first_0 = tq_0[tq_0 != 0.0][0]
    first_f = tq_f[tq_f != 0.0][0]
    assert first_f == pytest.approx(a * first_0, rel=1e-9)
    # 80 ms later the filtered demand has reached about 1 - 1/e of the unfiltered one's
    n80 = int(round(0.08 / filt.dt_s))
    assert 0.5 < tq_f[n80] / tq_0[n80] < 0.8


def test_mc_yaw_tq_cutoff_is_a_px4_parameter_of_the_bench_vehicle():
    p = SimParams.default()
    sim = Simulator(p, InitialCondition.hovering(p, pos_m=(0.0, 0.0, 20.0)))
    store = ParamStore()
    vehicle = BenchVehicle(sim, store)
    assert store.get("MC_YAW_TQ_CUTOFF") == 2.0 and sim._prm[PI_YTQ] == alpha_filter_factor(400.0, 2.0)
    store.set("MC_YAW_TQ_CUTOFF", 0.0)
    vehicle.tick(p.dt_s)
    assert sim.params.rate_loop.yaw_torque_cutoff_hz == 0.0 and sim._prm[PI_YTQ] == 1.0
    with pytest.raises(ValueError, match="MC_YAW_TQ_CUTOFF"):
        store.set("MC_YAW_TQ_CUTOFF", -1.0)
    # the plant's own value seeds the parameter of a store left at PX4's default
    q = SimParams.from_dict({"rate_loop": {"yaw_torque_cutoff_hz": 5.0}})
    s2 = Simulator(q, InitialCondition.hovering(q, pos_m=(0.0, 0.0, 20.0)))
    assert BenchVehicle(s2).params.get("MC_YAW_TQ_CUTOFF") == 5.0
    # an explicitly set parameter wins over the plant's
    s3 = Simulator(q, InitialCondition.hovering(q, pos_m=(0.0, 0.0, 20.0)))
    BenchVehicle(s3, ParamStore({"MC_YAW_TQ_CUTOFF": 1.0}))
    assert s3.params.rate_loop.yaw_torque_cutoff_hz == 1.0
