"""The flat vectors of the physics kernels: every slot named exactly once, the names used
by the kernels (no literal indices), and the packing and unpacking in one place each."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from sim.physics import hybrid, packing, state
from sim.physics.dynamics import N_OUT, OUT_LOAD_NORMAL, OUT_REL_LOAD, OUT_REL_VEH, OUT_TENSION, OUT_THRUST_SUM, OUT_VEH_NORMAL
from sim.physics.params import MAX_SCHEDULE, ScheduledChange, SimParams, WindParams, DisturbanceParams

ROOT = Path(__file__).resolve().parents[1]


def _tiles(widths: dict[int, int], n: int) -> list[int]:
    """How often each slot of [0, n) is covered by the (start -> width) blocks."""
    cover = [0] * n
    for start, w in widths.items():
        assert w > 0 and 0 <= start and start + w <= n, (start, w, n)
        for i in range(start, start + w):
            cover[i] += 1
    return cover


def _named(module, prefix: str) -> dict[str, int]:
    return {k: v for k, v in vars(module).items() if k.startswith(prefix) and isinstance(v, int)}


def test_state_names_cover_the_state_vector_exactly_once():
    names = _named(state, "SX_")
    assert len(set(names.values())) == len(names), "two SX_ names share a start"
    assert set(state.STATE_WIDTHS) == set(names.values()), "a named block without a width, or the reverse"
    assert _tiles(state.STATE_WIDTHS, state.N_STATE) == [1] * state.N_STATE
    # the continuously integrated part is the two bodies' positions, velocities, attitude, rate
    assert sum(state.STATE_WIDTHS[k] for k in (state.SX_P, state.SX_V, state.SX_Q, state.SX_W, state.SX_PL,
                                               state.SX_VL)) == state.N_Y
    assert max(k + w for k, w in state.STATE_WIDTHS.items() if k < state.N_Y) == state.N_Y


def test_param_names_cover_the_parameter_vector_exactly_once():
    names = {k: v for k, v in _named(packing, "PI_").items()}
    assert len(set(names.values())) == len(names), "two PI_ names share a start"
    assert set(packing.PARAM_WIDTHS) == set(names.values())
    assert _tiles(packing.PARAM_WIDTHS, packing.N_PARAMS) == [1] * packing.N_PARAMS
    sc = _named(packing, "SC_")
    assert set(packing.SCHED_FIELD_WIDTHS) == set(sc.values()) and len(sc) == len(set(sc.values()))
    assert _tiles(packing.SCHED_FIELD_WIDTHS, packing.SCHED_W) == [1] * packing.SCHED_W


def test_pack_params_writes_each_named_block_from_its_field():
    sched = tuple(ScheduledChange(t_s=1.0 + j, kind="pulse", duration_s=0.5, thrust_bias_n=0.01 * (j + 1),
                                  wind_mean_m_s=(0.1, -0.2, 0.3 * j), gust_sigma_m_s=0.05)
                  for j in range(MAX_SCHEDULE))
    p = SimParams(wind=WindParams(mean_m_s=(1.5, -0.5, 0.25), gust_sigma_m_s=0.4),
                  disturbance=DisturbanceParams(thrust_bias_n=0.2, schedule=sched))
    a = packing.pack_params(p, seed=7)
    assert a.shape == (packing.N_PARAMS,) and np.all(np.isfinite(a))
    assert a[packing.PI_J:packing.PI_J + 3].tolist() == list(p.vehicle.inertia_kg_m2)
    assert a[packing.PI_WIND:packing.PI_WIND + 3].tolist() == list(p.wind.mean_m_s)
    assert a[packing.PI_B0] == 0.2 and a[packing.PI_G] == p.g_m_s2 and a[packing.PI_DT] == p.dt_s
    assert a[packing.PI_NSCHED] == MAX_SCHEDULE
    last = packing.PI_SCHED + (MAX_SCHEDULE - 1) * packing.SCHED_W
    assert a[last + packing.SC_T0] == sched[-1].t_s and a[last + packing.SC_T1] == sched[-1].end_s
    assert a[last + packing.SC_DW:last + packing.SC_DW + 3].tolist() == list(sched[-1].wind_mean_m_s)
    assert last + packing.SCHED_W == packing.N_PARAMS


def test_kernel_scratch_layout_fits_the_workspace():
    ws = hybrid.make_workspace()
    assert ws.shape == (hybrid.N_WS_ROWS, hybrid.N_WS) and state.N_Y <= hybrid.N_WS
    rows = [hybrid.WS_Y, hybrid.WS_K1, hybrid.WS_K2, hybrid.WS_K3, hybrid.WS_K4, hybrid.WS_TMP, hybrid.WS_YTR,
            hybrid.WS_MISC]
    assert sorted(rows) == list(range(hybrid.N_WS_ROWS))
    misc = {hybrid.MISC_F0: 4, hybrid.MISC_FC: 4, hybrid.MISC_TBUF: 4, hybrid.MISC_SAT: 6, hybrid.MISC_V0: 3,
            hybrid.MISC_OUT: N_OUT}
    assert max(_tiles(misc, hybrid.N_WS)) == 1  # no two buffers overlap
    outs = [OUT_TENSION, OUT_LOAD_NORMAL, OUT_VEH_NORMAL, OUT_THRUST_SUM, OUT_REL_LOAD, OUT_REL_VEH]
    assert sorted(outs) == list(range(N_OUT))


@pytest.mark.parametrize("path", ["sim/physics/hybrid.py", "sim/physics/dynamics.py", "sim/physics/rate_loop.py"])
def test_kernels_index_the_flat_vectors_by_name(path):
    """No literal index into a state, derivative, workspace or scratch vector: ``y[13]``,
    ``dy[3 + k]``, ``ws[7]``, ``misc[0:4]`` would each read a slot the layout names."""
    src = (ROOT / path).read_text()
    code = "\n".join(line.split("#", 1)[0] for line in src.splitlines())
    hits = re.findall(r"\b(?:x|y|dy|ws|misc|aux|out|prm)\[\s*\d+", code)
    assert hits == [], f"{path}: literal indices {hits}"


#: the flight code's flat float tuples and the names they go by in app/core: the estimate
#: (``ef``; slots app.core.state_estimator.EstF), the reference (``rf``; RefF), the flight
#: kernel's output and the add-ons (``o``, ``raw``, ``ad``, ``addons``; app.core.controller's
#: CtlOut, FltOut, AddOut), and the same tuples read straight from their makers
_CORE_FLAT = (r"(?:\b(?:ef|rf|ad|addons|raw)|estimate_floats\(\w+\)|\.floats\(\))\[\s*\d+",
              r"\bo\[\s*\d+")
#: the core modules that read those tuples; in the first group, only the named tuples are
#: checked (their other modules' ``o`` is a small kernel's own tuple: an attitude, a gain set)
_CORE_FILES = {"app/core/flight.py": 1, "app/core/bare_flight.py": 1, "app/core/force_estimator.py": 1,
               "app/core/flight_addons.py": 1, "app/core/tick_kernels.py": 1,
               "app/core/controller.py": 2, "app/core/state_estimator.py": 2}


@pytest.mark.parametrize("path", sorted(_CORE_FILES))
def test_core_indexes_the_flat_tuples_by_name(path):
    """No literal index into the estimate, reference, flight-kernel or add-on tuples in the
    core: ``ef[9:15]``, ``o[53]``, ``ad[17]`` would each read a slot a layout class names."""
    src = (ROOT / path).read_text()
    code = "\n".join(line.split("#", 1)[0] for line in src.splitlines())
    hits = [h for pattern in _CORE_FLAT[:_CORE_FILES[path]] for h in re.findall(pattern, code)]
    assert hits == [], f"{path}: literal indices {hits}"


def test_core_layout_classes_name_each_slot_once():
    from app.core.controller import N_ADDON_OUT, AddOut
    from app.core.reference import RefF
    from app.core.state_estimator import N_EST_FLOATS, EstF, FilterOut

    for cls, n in ((EstF, N_EST_FLOATS), (AddOut, N_ADDON_OUT), (RefF, 15), (FilterOut, 17)):
        starts = sorted(int(k) for k in cls)
        assert len(set(starts)) == len(starts) and starts[0] == 0 and starts[-1] < n, cls
        widths = [b - a for a, b in zip(starts, starts[1:] + [n], strict=True)]
        assert set(widths) <= {1, 3, 6}, (cls, widths)


def test_estimate_floats_match_the_named_slots():
    """Each EstF slot of the estimate's tuple holds the StateEstimate field it is named after."""
    from slung_wire.mocap_types import BodySample, MocapFrame
    from app.core.state_estimator import N_EST_FLOATS, EstF, StateEstimator, estimate_floats

    est = StateEstimator()
    for k in range(40):
        t = 0.005 * k
        est.add_frame(MocapFrame(k, int(round(t * 1e6)), 0, (
            BodySample("vehicle", (0.1 + 0.2 * t, 0.2, 1.5), (1.0, 0.0, 0.0, 0.0), tracked=True),
            BodySample("load", (0.1 + 0.2 * t, 0.25, 1.0), tracked=True))))
    e = est.estimate(0.2)
    f = estimate_floats(e)
    assert len(f) == N_EST_FLOATS and e.load_ok and e.vehicle_ok
    assert len(set(f)) > 10, "the slots hold different numbers"
    for k in EstF:
        v = getattr(e, k.name.lower())
        if isinstance(v, np.ndarray):
            assert v.tolist() == list(f[k:k + 3]), k
        else:
            assert v == f[k], k


def test_unpacked_state_reads_each_block_from_its_name():
    x = np.arange(state.N_STATE, dtype=float) * 0.5 + 0.25
    s = state.unpack_state(x, 0.1, 12.0, 9.81)
    assert s.t_s == x[state.SX_T]
    for field_name, start, n in (("vehicle_pos_m", state.SX_P, 3), ("vehicle_vel_m_s", state.SX_V, 3),
                                 ("vehicle_quat_wxyz", state.SX_Q, 4), ("vehicle_rate_flu_rad_s", state.SX_W, 3),
                                 ("load_pos_m", state.SX_PL, 3), ("load_vel_m_s", state.SX_VL, 3),
                                 ("rotor_thrust_n", state.SX_F, 4), ("motor_cmd", state.SX_UCMD, 4),
                                 ("rate_integral_frd", state.SX_RI, 3), ("torque_sp_frd", state.SX_TORQ, 3),
                                 ("gyro_frd_rad_s", state.SX_GYRO, 3), ("vehicle_acc_m_s2", state.SX_ACC, 3)):
        assert getattr(s, field_name).tolist() == x[start:start + n].tolist(), field_name
        assert state.STATE_WIDTHS[start] == n, field_name


def test_params_dict_round_trip_keeps_every_field():
    p = SimParams.from_dict({"dt_s": 0.002, "load": {"mass_kg": 0.2},
                             "disturbance": {"schedule": [{"t_s": 1.0, "thrust_bias_n": 0.1}]},
                             "mocap": {"occlusions": [{"role": "load", "t_start_s": 1.0, "t_end_s": 2.0}]}})
    d = json.loads(json.dumps(p.to_dict()))
    assert SimParams.from_dict(d) == p
    with pytest.raises(ValueError, match=r"unknown parameter 'load\.mas_kg'"):
        SimParams.from_dict({"load": {"mas_kg": 0.2}})
