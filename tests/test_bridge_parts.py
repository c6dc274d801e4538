"""The bridge's parts without QTM or zenoh: QTM's parameters, body resolution, frame-gap
accounting, the status line."""

from itertools import pairwise
import math

import pytest

from mocap_bridge.config import BodySpec, BridgeConfig, BridgeConfigError, parse_body_spec
from mocap_bridge.frame_mapping import KIND_3D, KIND_6D, FrameMapper, resolve_bodies
from mocap_bridge.qtm_parameters import QtmParameters, parse_parameters
from mocap_bridge.stats import BridgeStats, StatusWindow, format_status, frame_gap, json_safe, status_dict
from sim.bench.qtm.commands import parse_parameter_groups
from sim.bench.qtm.parameters_xml import parameters_xml


def _cfg(*pairs, **kw):
    return BridgeConfig(qtm_host="127.0.0.1", bodies=tuple(BodySpec(r, n) for r, n in pairs), **kw)


def test_parameters_written_by_the_bench_server_read_back():
    bodies, markers = ("quad", "a&b <x>"), ("load",)
    pts = {b: ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)) for b in bodies}
    xml = parameters_xml(parse_parameter_groups(["general", "6d", "3d"]), version="1.25", capture_rate_hz=183.5,
                         bodies=bodies, markers=markers, body_points_mm=pts)
    assert parse_parameters(xml.encode()) == QtmParameters(bodies, markers, 183.5, "+Z")
    # only 6d asked for: no frequency, no labels, no axis
    xml6 = parameters_xml(parse_parameter_groups(["6d"]), version="1.25", capture_rate_hz=100.0, bodies=bodies,
                          markers=markers, body_points_mm=pts)
    assert parse_parameters(xml6) == QtmParameters(bodies, (), None, None)


@pytest.mark.parametrize("text", ["", "<QTM_Parameters", "not xml at all"])
def test_parameters_that_are_not_xml_are_refused(text):
    with pytest.raises(ValueError, match="not valid XML"):
        parse_parameters(text)


def test_bad_frequency_is_unknown_not_an_error():
    for f in ("0", "-5", "fast"):
        assert parse_parameters(f"<P><General><Frequency>{f}</Frequency></General></P>").frequency_hz is None


def test_resolution_prefers_6d_and_names_every_missing_body():
    params = QtmParameters(("quad", "both"), ("load", "both"), 100.0, "+Z")
    got = resolve_bodies(_cfg(("v", "quad"), ("l", "load"), ("x", "both")), params)
    assert [(r.role, r.kind, r.index) for r in got] == [("v", KIND_6D, 0), ("l", KIND_3D, 0), ("x", KIND_6D, 1)]
    assert FrameMapper(got, params).components == ["6dres", "3dres"]
    assert FrameMapper(got[:1], params).components == ["6dres"]
    with pytest.raises(BridgeConfigError, match=r"v=nope, l=gone"):
        resolve_bodies(_cfg(("v", "nope"), ("l", "gone"), ("q", "quad")), params)


def test_body_spec_text():
    assert parse_body_spec(" vehicle = quad 1 ") == BodySpec("vehicle", "quad 1")
    for bad in ("vehicle", "=quad", "vehicle=", " = "):
        with pytest.raises(ValueError, match="ROLE=NAME"):
            parse_body_spec(bad)


@pytest.mark.parametrize("last, fn, step, want", [
    (None, 7, 1, (0, False, 1)),      # first frame of a connection: nothing to count
    (7, 8, 1, (0, False, 1)),
    (7, 10, 1, (2, False, 1)),        # 8 and 9 missed
    (9, 18, 3, (2, False, 3)),        # frequency:N at step 3: 12 and 15 missed
    (9, 11, 3, (0, False, 3)),        # a step shorter than expected rounds to none missed
    (9, 10, None, (0, False, 1)),     # unknown step: the first one seen is the step
    (10, 10, 1, (0, True, 1)),        # repeated number: QTM restarted
    (500, 1, 3, (0, True, 3)),        # backwards: a reset, never a drop
])
def test_frame_gap(last, fn, step, want):
    g = frame_gap(last, fn, step)
    assert (g.missed, g.reset, g.step) == want


def test_frame_gap_counts_every_missing_frame_of_a_decimated_stream():
    kept = [n for n in range(0, 300, 3) if n not in (30, 33, 90)]
    step, missed = None, 0
    for a, b in pairwise(kept):
        g = frame_gap(a, b, step)
        step, missed = g.step, missed + g.missed
    assert (step, missed) == (3, 3)


def test_status_window_and_line():
    cfg = _cfg(("vehicle", "quad"), ("load", "load"))
    s = BridgeStats(state="streaming", published=40, drops=2)
    w = StatusWindow()
    w.t0 -= 0.5
    w.frames, w.proc_ns, w.tracked = 40, [1_000_000 * k for k in range(1, 41)], {"vehicle": 40, "load": 30}
    st = status_dict(cfg, s, w)
    assert 40 / 0.6 < st["rate_hz"] <= 40 / 0.5
    assert st["proc_latency_p50_ms"] == 21.0 and st["proc_latency_max_ms"] == 40.0
    assert st["tracked_fraction"] == {"vehicle": 1.0, "load": 0.75}
    assert math.isnan(st["rx_gap_max_ms"]) and json_safe(st)["rx_gap_max_ms"] is None
    line = format_status(st)
    assert "vehicle=100% load=75%" in line and "p50/max=21.00/40.00 ms" in line and "max gap=--" in line
    empty = status_dict(cfg, BridgeStats(), StatusWindow())
    assert "vehicle=-- load=--" in format_status(empty) and "p50/max=--" in format_status(empty)
