"""Property: whatever mocap glitches a lab throws at the flight computer during a hover
(position jumps, NaN, dropped bodies and frames, timestamp jitter and jumps, frame-number
resets and absurd numbers, duplicates), every command stays finite and within the vehicle's
limits, the thrust is never zero in the air, and the flight ends either tracking with an
estimate that agrees with the truth, or in a failsafe whose reason is named."""

import math

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from app.core.flight import FlightComputer, VehicleStatus
from app.core.mission import mission_from_dict
from slung_wire.mocap_types import BodySample, MocapFrame
from app.core.phases import Phase

RATE_HZ = 200.0
LAT_S = 0.004
AIR = VehicleStatus(armed=True, landed=False)
P_TRUE = np.array([0.0, 0.0, 2.0])
p_TRUE = np.array([0.0, 0.0, 1.5])
N_GOOD0, N_GLITCH, N_GOOD1 = 300, 300, 240  # 1.5 s settle, 1.5 s of glitches, 1.2 s clean

glitch = st.one_of(
    st.tuples(st.just("jump"), st.sampled_from(["vehicle", "load"]), st.floats(0.05, 5.0), st.integers(1, 3)),
    st.tuples(st.just("nan"), st.sampled_from(["vehicle", "load"]), st.just(0.0), st.integers(1, 5)),
    st.tuples(st.just("drop_body"), st.sampled_from(["vehicle", "load"]), st.just(0.0), st.integers(1, 40)),
    st.tuples(st.just("drop_frames"), st.just(""), st.just(0.0), st.integers(1, 30)),
    st.tuples(st.just("jitter"), st.just(""), st.floats(-0.004, 0.004), st.integers(1, 20)),
    st.tuples(st.just("time_jump"), st.just(""), st.floats(-30.0, 30.0), st.integers(1, 2)),
    st.tuples(st.just("reset"), st.sampled_from(["numbers", "clock"]), st.just(0.0), st.just(1)),
    st.tuples(st.just("huge_number"), st.just(""), st.just(0.0), st.integers(1, 2)),
    st.tuples(st.just("duplicate"), st.just(""), st.just(0.0), st.integers(1, 3)),
    st.tuples(st.just("swap"), st.just(""), st.just(0.0), st.integers(1, 40)),
    st.tuples(st.just("freeze"), st.just(""), st.just(0.0), st.integers(1, 120)),
)
schedule = st.lists(st.tuples(st.integers(0, N_GLITCH - 1), glitch), min_size=1, max_size=8)
#: the gaps a lab has, each within its ride-through limit (vehicle 0.5 s, load 1.5 s): a burst
#: of swapped labels, a stalled stream re-sent, an occluded body (a frame is 5 ms)
lab_gap = st.one_of(
    st.tuples(st.just("swap"), st.just(""), st.just(0.0), st.integers(1, 20)),
    st.tuples(st.just("freeze"), st.just(""), st.just(0.0), st.integers(1, 60)),
    st.tuples(st.just("drop_body"), st.just("vehicle"), st.just(0.0), st.integers(1, 60)),
    st.tuples(st.just("drop_body"), st.just("load"), st.just(0.0), st.integers(1, 200)),
    st.tuples(st.just("jump"), st.sampled_from(["vehicle", "load"]), st.floats(0.3, 5.0), st.integers(1, 20)),
)
#: at most two, far enough apart that each gap ends (and the filter converges again) before the next
lab_schedule = st.lists(st.tuples(st.integers(0, 1), lab_gap), min_size=1, max_size=2, unique_by=lambda e: e[0])


def _body(role, pos):
    q = (1.0, 0.0, 0.0, 0.0) if role == "vehicle" else (math.nan,) * 4
    return BodySample(role, tuple(map(float, pos)), q, 0.5, True)


def _hover_fc():
    m = mission_from_dict({"start": "hanging", "reference": {"kind": "hold", "position_m": [0.0, 0.0, 1.5],
                                                             "duration_s": 60.0}})
    return FlightComputer(m)


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(schedule, st.integers(0, 2**31 - 1))
def test_random_mocap_glitches_during_a_hover(events, seed):
    _fly_glitches(events, seed)


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(lab_schedule, st.integers(0, 2**31 - 1))
def test_the_gaps_a_lab_has_ride_through_without_a_failsafe(events, seed):
    """Swapped labels, a re-sent stalled stream, an occluded body or a jumped marker, each
    within its ride-through limit: no failsafe, the rejected samples counted, and the estimate
    back on the truth afterwards."""
    fc = _fly_glitches([(k * 250, g) for k, g in events], seed)
    assert fc.machine.failsafe is None, (events, fc.machine.failsafe, fc.estimator_events[-5:])
    c = fc.estimator.stats
    for _, (kind, _role, _, _n) in events:
        if kind == "swap":
            assert c.gated >= 1
    # (a stalled stream of a body at rest is fused: harmless, and not told from a body at rest)


def _fly_glitches(events, seed):
    rng = np.random.default_rng(seed)
    fc = _hover_fc()
    limits = fc.config.limits
    by_k: dict[int, list] = {}
    for k, g in events:
        by_k.setdefault(k, []).append(g)
    active: list = []         # (kind, role, value, steps left)
    n_base, cap_base_s = 0, 0.0  # numbering / capture clock of the current QTM "session"
    last = None
    cmds = []
    n_total = N_GOOD0 + N_GLITCH + N_GOOD1
    for k in range(n_total):
        t = k / RATE_HZ
        gk = k - N_GOOD0
        frames = []
        new = by_k.get(gk, []) if 0 <= gk < N_GLITCH else []
        for kind, role, val, n in new:
            if kind == "reset":  # QTM restarted: numbers from 1 (and its clock from 0)
                n_base = -k + 1
                if role == "clock":
                    cap_base_s = -t
            else:
                active.append([kind, role, val, n])
        P = P_TRUE + rng.normal(0.0, 2e-4, 3)
        p = p_TRUE + rng.normal(0.0, 2e-4, 3)
        bodies = {"vehicle": _body("vehicle", P), "load": _body("load", p)}
        number, cap_s = k + n_base, t + cap_base_s
        drop_frame = False
        for a in active:
            kind, role, val = a[:3]
            if kind == "swap":  # the labels exchanged: each body reported at the other's place
                bodies = {"vehicle": _body("vehicle", p), "load": _body("load", P)}
            elif kind == "freeze":  # QTM stalled: the pose of its last frame re-sent, numbers and stamps new
                if len(a) == 4:
                    a.append(last.bodies if last is not None else (bodies["vehicle"], bodies["load"]))
                bodies = {"vehicle": a[4][0], "load": a[4][1]}
            elif kind == "jump":
                off = np.zeros(3)
                off[int(rng.integers(0, 3))] = val
                bodies[role] = _body(role, (P if role == "vehicle" else p) + off)
            elif kind == "nan":
                bodies[role] = _body(role, (math.nan, math.nan, math.nan))
            elif kind == "drop_body":
                bodies[role] = BodySample(role)
            elif kind == "drop_frames":
                drop_frame = True
            elif kind == "jitter":
                cap_s += val
            elif kind == "time_jump":
                cap_s += val
            elif kind == "huge_number":
                number += 10**9
            a[3] -= 1
        active = [a for a in active if a[3] > 0]
        if not drop_frame:
            f = MocapFrame(number, int(round(cap_s * 1e6)), 0, (bodies["vehicle"], bodies["load"]))
            frames.append(f)
            if any(g[0] == "duplicate" for g in new) and last is not None:
                frames.append(last)
                frames.append(f)
            last = f
        cmd = fc.step(t + LAT_S, frames, AIR)
        cmds.append(cmd)
        r = cmd.rate_sp_frd_rad_s
        assert np.all(np.isfinite(r)) and math.isfinite(cmd.thrust_norm), (k, cmd.phase, cmd.reason)
        assert np.max(np.abs(r)) <= limits.rate_max_rad_s + 1e-9, (k, r)
        assert 0.05 < cmd.thrust_norm <= 1.0, (k, cmd.thrust_norm, cmd.phase, cmd.reason)
    phase, failsafe = fc.machine.phase, fc.machine.failsafe
    if failsafe is None:
        assert phase in (Phase.SETTLE, Phase.HANDOVER, Phase.TRACK), phase
        e = fc.last_estimate
        assert e.vehicle_ok and e.load_ok
        assert np.linalg.norm(e.vehicle_pos_meas_m - P_TRUE) < 0.01 and np.linalg.norm(e.load_pos_m - p_TRUE) < 0.01
    else:
        assert phase in (Phase.HOLD, Phase.FAILSAFE_LAND), (phase, failsafe)
        assert isinstance(failsafe, str) and len(failsafe) > 10
    c = cmds[-1].telemetry["estimator"]
    assert all(isinstance(v, int) and v >= 0 for v in c.values())
    return fc
