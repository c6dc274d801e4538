"""The closed loop's fast paths in simulated time give the values of the array code they
replaced, bit for bit: the mocap model's frames, the NED / FRD attitude of the bench vehicle,
the slot-setting constructors, the runner's log (the figures come from `slung benchmark
closedloop`; nothing here times anything)."""

from __future__ import annotations

import dataclasses
import itertools
import math
import struct

import numpy as np
import pytest

from app.core import frames
from app.core.frames import quat_mul
from slung_wire.mocap_types import ROLE_LOAD, ROLE_VEHICLE, BodySample, MocapFrame
from app.plumbing.frozen import fast_constructor
from sim.physics.mocap_model import MocapModel, _small_rotation
from sim.physics.params import MocapParams, Occlusion, SimParams
from sim.physics.simulator import InitialCondition, Simulator
from sim.px4.bench_vehicle import quat_enu_flu_to_ned_frd_floats

_NAN3 = (math.nan,) * 3
_NAN4 = (math.nan,) * 4


def _bits(values) -> list[int]:
    """Each float's IEEE bits (NaN == NaN, -0.0 != 0.0)."""
    return [struct.unpack("<q", struct.pack("<d", float(v)))[0] for v in values]


class _ArrayMocapModel(MocapModel):
    """The mocap model's capture as the array code had it (the reference)."""

    def _capture(self, tk, a, b):
        p = self.params
        rng = self._rng
        self.frames_captured += 1
        drop_frame = rng.random() < p.frame_drop_prob
        jitter = rng.random() * p.latency_jitter_s
        span = b.t_s - a.t_s
        s = 0.0 if span <= 0.0 else min(1.0, max(0.0, (tk - a.t_s) / span))
        bodies = []
        for role in self.roles:
            lost_draw = rng.random()
            noise = rng.normal(size=6)
            res_draw = rng.normal()
            if role == ROLE_VEHICLE:
                pa, pb = a.vehicle_pos_m, b.vehicle_pos_m
                prob = p.dropout_prob_vehicle
            else:
                pa, pb = a.load_pos_m, b.load_pos_m
                prob = p.dropout_prob_load
            lost = lost_draw < prob or any(o.role == role and o.t_start_s <= tk < o.t_end_s for o in p.occlusions)
            if lost:
                self.body_losses[role] += 1
                bodies.append(BodySample(role=role, pos_world_m=_NAN3, quat_wxyz=_NAN4, residual_mm=math.nan, tracked=False))
                continue
            pos = (1.0 - s) * pa + s * pb + p.pos_noise_m * noise[:3]
            if role == ROLE_VEHICLE:
                qa, qb = a.vehicle_quat_wxyz, b.vehicle_quat_wxyz
                if float(qa @ qb) < 0.0:
                    qb = -qb
                qt = (1.0 - s) * qa + s * qb
                qt = qt / math.sqrt(float(qt @ qt))
                qt = quat_mul(qt, _small_rotation(p.att_noise_rad * noise[3:6]))
                if qt[0] < 0.0:
                    qt = -qt
                quat = (float(qt[0]), float(qt[1]), float(qt[2]), float(qt[3]))
            elif p.load_is_marker:
                quat = _NAN4
            else:
                quat = (1.0, 0.0, 0.0, 0.0)
            residual = abs(p.residual_mm * (1.0 + 0.2 * res_draw))
            bodies.append(BodySample(role=role, pos_world_m=(float(pos[0]), float(pos[1]), float(pos[2])),
                                     quat_wxyz=quat, residual_mm=residual, tracked=True))
        if drop_frame:
            self.frames_dropped += 1
            return
        frame = MocapFrame(frame_number=int(p.first_frame_number + self._k),
                           capture_time_us=int(p.clock_offset_us + round(tk * 1e6)),
                           bridge_rx_time_ns=0, bodies=tuple(bodies))
        avail = max(tk + p.latency_s + jitter, self._last_avail)
        self._last_avail = avail
        self._queue.append((avail, frame))


def _frame_key(avail, f: MocapFrame) -> tuple:
    return (_bits([avail]), f.frame_number, f.capture_time_us, f.bridge_rx_time_ns,
            [(b.role, _bits(b.pos_world_m), _bits(b.quat_wxyz), _bits([b.residual_mm]), b.tracked) for b in f.bodies])


@pytest.mark.parametrize("load_is_marker", [True, False])
def test_mocap_frames_are_the_array_codes_bit_for_bit(load_is_marker):
    # losses, whole-frame drops, an occlusion, jitter and a swinging, turning vehicle: every
    # branch of the capture, and the random stream drawn in runs
    mp = MocapParams(dropout_prob_vehicle=0.05, dropout_prob_load=0.1, frame_drop_prob=0.05, latency_jitter_s=0.002,
                     occlusions=(Occlusion(ROLE_LOAD, 0.3, 0.5),), load_is_marker=load_is_marker,
                     att_noise_rad=math.radians(0.5))
    p = SimParams.default()
    p = dataclasses.replace(p, mocap=mp)
    sim = Simulator(p, InitialCondition.hovering(p, pos_m=(0.0, 0.0, 2.0), swing_rad=0.3), seed=3)
    sim.set_rate_setpoint((0.4, -0.3, 1.5), p.hover_thrust_norm())
    fast, ref = MocapModel(mp, seed=11), _ArrayMocapModel(mp, seed=11)
    got, want = [], []
    for _ in range(400):
        sim.step(4)
        s = sim.state
        got += [_frame_key(a, f) for a, f in fast.poll(s)]
        want += [_frame_key(a, f) for a, f in ref.poll(s)]
    assert len(want) > 250 and got == want
    assert (fast.frames_captured, fast.frames_dropped, fast.body_losses) == \
        (ref.frames_captured, ref.frames_dropped, ref.body_losses)
    assert fast.body_losses[ROLE_VEHICLE] > 0 and fast.body_losses[ROLE_LOAD] > 0 and fast.frames_dropped > 0


def test_mocap_frames_of_a_bare_vehicle_are_the_array_codes():
    mp = MocapParams(dropout_prob_vehicle=0.1, frame_drop_prob=0.05)
    p = dataclasses.replace(SimParams.default(), mocap=mp)
    sim = Simulator(p, InitialCondition.hovering(p, pos_m=(0.0, 0.0, 2.0)), seed=1)
    fast, ref = MocapModel(mp, seed=2, roles=(ROLE_VEHICLE,)), _ArrayMocapModel(mp, seed=2, roles=(ROLE_VEHICLE,))
    got, want = [], []
    for _ in range(200):
        sim.step(4)
        got += [_frame_key(a, f) for a, f in fast.poll(sim.state)]
        want += [_frame_key(a, f) for a, f in ref.poll(sim.state)]
    assert len(want) > 100 and got == want


def _quaternions():
    rng = np.random.default_rng(7)
    qs = [q / math.sqrt(float(q @ q)) for q in rng.normal(size=(3000, 4))]
    # signed zeros and exact axes: the entries whose zero sign the matrix products decide
    for c in itertools.product((0.0, -0.0, 1.0, -1.0, 0.5, -0.5), repeat=4):
        if any(c):
            q = np.array(c)
            qs.append(q / math.sqrt(float(q @ q)))
    return qs


def test_ned_frd_quaternion_is_the_matrix_codes_bit_for_bit():
    bad = [q for q in _quaternions()
           if _bits(quat_enu_flu_to_ned_frd_floats(q)) != _bits(frames.quat_enu_flu_to_ned_frd(q))]
    assert bad == []


def test_ned_frd_quaternion_of_a_non_finite_input_is_the_frames_functions():
    q = np.array([math.nan, 0.0, 0.0, 1.0])
    assert _bits(quat_enu_flu_to_ned_frd_floats(q)) == _bits(frames.quat_enu_flu_to_ned_frd(q))


@dataclasses.dataclass(frozen=True, slots=True)
class _Rec:
    a: float
    b: tuple
    c: object = None


def test_fast_constructor_makes_the_same_frozen_object():
    make = fast_constructor(_Rec)
    r = make(1.5, (1, 2), c="x")
    assert type(r) is _Rec and r == _Rec(1.5, (1, 2), "x")
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.a = 2.0
    with pytest.raises(TypeError):
        make(1.0, (1,))  # every field is required: no defaults


def test_fast_constructor_refuses_classes_it_cannot_build_faithfully():
    @dataclasses.dataclass(frozen=True)
    class NoSlots:
        a: float

    @dataclasses.dataclass(slots=True)
    class NotFrozen:
        a: float

    @dataclasses.dataclass(frozen=True, slots=True)
    class Checked:
        a: float

        def __post_init__(self):
            if self.a < 0:
                raise ValueError("a < 0")

    for cls in (NoSlots, NotFrozen, Checked):
        with pytest.raises(ValueError, match=cls.__name__):
            fast_constructor(cls)


def test_runner_log_columns_are_the_step_values():
    """The log's estimate columns are the estimate the command flew on (its telemetry), the
    thrust and b_hat the command's, and the state columns the simulator's."""
    from sim.scenarios.loader import load_scenario
    from sim.scenarios.runner import run_scenario

    res = run_scenario(load_scenario("hover"), duration_s=3.0, record=True, keep_commands=True)
    log, cmds = res.log, res.commands
    assert len(cmds) == len(log["t"]) > 500
    tel = [c.telemetry for c in cmds]
    assert np.array_equal(log["load_est"], np.array([t["load_pos_est_m"] for t in tel]), equal_nan=True)
    assert np.array_equal(log["vehicle_est"], np.array([t["vehicle_pos_est_m"] for t in tel]), equal_nan=True)
    assert np.array_equal(log["bhat"], np.array([t["b_hat_n"] for t in tel]), equal_nan=True)
    assert np.array_equal(log["thrust_norm"], np.array([c.thrust_norm for c in cmds]))
    assert np.array_equal(log["rate_sp"], np.array([c.rate_sp_frd_rad_s for c in cmds]))
    assert list(log["phase"]) == [c.phase.value for c in cmds]
    for k in ("load", "vehicle", "load_est", "n_est", "w_est", "rate_sp"):
        assert log[k].shape == (len(cmds), 3) and log[k].flags.c_contiguous
    # the hanging load: about the total weight on the rotors, and the cable's length apart
    assert np.all(np.abs(np.linalg.norm(log["vehicle"] - log["load"], axis=1) - 0.5) < 1e-6)
    assert 10.0 < float(np.median(log["rotor_sum"])) < 25.0


def test_position_controllers_cross_product_is_numpys_bit_for_bit():
    from sim.px4.position_control import _cross3

    rng = np.random.default_rng(4)
    pairs = [(a, b) for a, b in zip(rng.normal(size=(2000, 3)), rng.normal(size=(2000, 3)), strict=True)]
    vals = (0.0, -0.0, 1.0, -1.0, 0.5)
    pairs += [(np.array(a), np.array(b)) for a in itertools.product(vals, repeat=3) for b in itertools.product(vals, repeat=3)]
    assert [p for p in pairs if _bits(_cross3(*p)) != _bits(np.cross(*p))] == []


def test_specific_force_made_when_read_is_the_accelerometers():
    """R(q)^T (a + g e3): level and at rest it reads +g along body z; tilted, gravity leans into
    body x and y as the rotation says (the transpose, not R)."""
    p = SimParams.default()
    sim = Simulator(p, InitialCondition.hovering(p, pos_m=(0.0, 0.0, 2.0)), seed=0)
    s = sim.state
    assert np.allclose(s.vehicle_specific_force_flu_m_s2, [0.0, 0.0, p.g_m_s2], atol=1e-6)
    assert not s.vehicle_specific_force_flu_m_s2.flags.writeable
    sim = Simulator(p, InitialCondition.hovering(p, pos_m=(0.0, 0.0, 2.0), yaw_rad=0.0), seed=0)
    x = sim.flat_state
    from sim.physics.state import SX_ACC, SX_Q, unpack_state

    pitch = 0.3  # rotated 0.3 rad about body y: nose down
    x[SX_Q:SX_Q + 4] = (math.cos(pitch / 2), 0.0, math.sin(pitch / 2), 0.0)
    x[SX_ACC:SX_ACC + 3] = 0.0
    sf = unpack_state(x, 0.0, 12.0, p.g_m_s2).vehicle_specific_force_flu_m_s2
    R = frames.quat_to_rotmat(x[SX_Q:SX_Q + 4])
    assert np.array_equal(sf, R.T @ np.array([0.0, 0.0, p.g_m_s2]))
    assert sf[0] == pytest.approx(-p.g_m_s2 * math.sin(pitch)) and sf[2] == pytest.approx(p.g_m_s2 * math.cos(pitch))
