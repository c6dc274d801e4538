"""The controller kernels' named argument and output layout (app.core.controller: CtlIn,
FltIn, CtlOut, FltOut) matches the kernels: the packers fill every argument, each name reads
the output it says (checked against an independent computation), and the flight step
unpacks the same values as the control step."""

from __future__ import annotations

import inspect
import math

import numpy as np
import pytest

from app.core import controller as C
from app.core.params import BacksteppingGains, EstimatorParams, SystemParams
from app.core.reference import RefSample


def _groups(enum, end):
    starts = sorted(int(g) for g in enum)
    return [b - a for a, b in zip(starts, starts[1:] + [end], strict=True)]


def test_the_argument_layout_covers_the_kernel_signatures():
    n_ctl = len(inspect.signature(C.control_kernel).parameters)
    n_flt = len(inspect.signature(C.flight_kernel).parameters)
    assert (n_ctl, n_flt) == (C.N_CONTROL_IN, C.N_FLIGHT_IN)
    assert min(C.CtlIn) == 0 and max(C.CtlIn) < C.N_CONTROL_IN <= min(C.FltIn)
    assert all(n > 0 for n in _groups(C.CtlIn, C.N_CONTROL_IN) + _groups(C.FltIn, C.N_FLIGHT_IN))
    # the parameter names at each group's start
    names = list(inspect.signature(C.flight_kernel).parameters)
    assert [names[g] for g in (C.CtlIn.LOAD_POS, C.CtlIn.VEHICLE_POS, C.CtlIn.REF, C.CtlIn.B_HAT, C.CtlIn.LAW,
                               C.FltIn.ATTITUDE, C.FltIn.DT, C.FltIn.R_PREV, C.FltIn.RDOT_PREV, C.FltIn.LIMITS)] == \
        ["p0", "P0", "rp0", "b_hat", "M", "qw", "dt", "rpr0", "rdf0", "rdot_tau"]


def test_the_packers_fill_every_argument_in_place():
    s, g, e = SystemParams(), BacksteppingGains(), EstimatorParams()
    ref = RefSample(np.array([1.0, 2.0, 3.0]), np.array([4.0, 5.0, 6.0]), np.zeros(3), np.zeros(3), np.zeros(3))
    consts = C._law_consts(s, g, e)
    a = C.pack_control_args((0.1, 0.2, 0.3), (0.4, 0.5, 0.6), (0.7, 0.8, 1.3), (1.0, 1.1, 1.2), ref, 0.25, consts)
    assert len(a) == C.N_CONTROL_IN
    assert a[C.CtlIn.VEHICLE_POS + 2] == 1.3 and a[C.CtlIn.REF + 4] == 5.0 and a[C.CtlIn.B_HAT] == 0.25
    assert a[C.CtlIn.LAW:] == consts
    f = C.pack_flight_args(a, (1.0, 0.0, 0.0, 0.0), 0.3, 0.0, 0.004, 1.0, (0.0, 0.1, 0.99), (0.5, 0.6, 0.7), (9,) * 9)
    assert len(f) == C.N_FLIGHT_IN and f[:C.N_CONTROL_IN] == a
    assert f[C.FltIn.ATTITUDE + 4] == 0.3 and f[C.FltIn.DT] == 0.004 and f[C.FltIn.R_PREV + 2] == 0.99
    assert f[C.FltIn.RDOT_PREV] == 0.5 and f[C.FltIn.LIMITS:] == (9,) * 9


@pytest.mark.parametrize("jit", [False])
def test_the_output_names_read_what_they_say(jit):
    rng = np.random.default_rng(4)
    s = SystemParams()
    ctl = C.SlungLoadController(s, jit=jit)
    fl = C.FlightController(s, jit=jit)
    for _ in range(20):
        p = rng.normal(0, 0.2, 3) + (0, 0, 1.0)
        n = rng.normal(0, 0.2, 3) + (0, 0, 1.0)
        P = p + s.cable_length_m * n / np.linalg.norm(n)
        v, V = rng.normal(0, 0.3, 3), rng.normal(0, 0.3, 3)
        ref = RefSample(p + rng.normal(0, 0.1, 3), rng.normal(0, 0.2, 3), rng.normal(0, 0.2, 3), np.zeros(3),
                        np.zeros(3))
        b = float(rng.normal(0, 0.1))
        out = ctl.step(p, v, P, V, ref, b)
        raw = out.raw
        assert len(raw) == C.N_CONTROL_OUT
        # defining relations of the named outputs
        assert math.isclose(out.cable_length_m, float(np.linalg.norm(P - p)), rel_tol=1e-12)
        np.testing.assert_allclose(out.e_m, p - ref.pos_m, atol=1e-12)
        np.testing.assert_allclose(out.v_e_m_s, v - ref.vel_m_s, atol=1e-12)
        np.testing.assert_allclose(out.n, (P - p) / np.linalg.norm(P - p), atol=1e-12)
        assert math.isclose(out.ux_norm_n, float(np.linalg.norm(out.ux_n)), rel_tol=1e-12)
        assert math.isclose(out.thrust_n, out.ux_norm_n - b, rel_tol=1e-12, abs_tol=1e-12)
        np.testing.assert_allclose(out.thrust_dir_world, out.ux_n / out.ux_norm_n, atol=1e-12)
        assert math.isclose(out.n_dot_ux_n, float(out.n @ out.ux_n), rel_tol=1e-9, abs_tol=1e-12)
        # the flight step's control part is the control step's; its b_hat integrates b_hat'
        fl.reset(b_hat_n=b)
        q = (1.0, 0.0, 0.0, 0.0)
        fo = fl.step(0.004, p, v, P, V, q, ref, 0.0)
        assert len(fo.control.raw) == C.N_FLIGHT_OUT
        assert fo.control.raw[C.CtlOut.UX_N:C.CtlOut.UX_N + 3] == raw[C.CtlOut.UX_N:C.CtlOut.UX_N + 3]
        if not (fo.thrust_limited or fo.tilt_limited):
            np.testing.assert_allclose(fo.thrust_dir_sent_world, out.thrust_dir_world, atol=1e-15)
            assert math.isclose(fo.thrust_sent_n, out.thrust_n, rel_tol=1e-15)
            lim = fl.estimator_params.b_max_n + fl.estimator_params.eps_n
            assert math.isclose(fo.b_hat_n, min(lim, max(-lim, b + 0.004 * out.b_hat_dot_n_s)), rel_tol=1e-12)
        assert 0.0 <= fo.thrust_norm <= 1.0
