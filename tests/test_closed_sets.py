"""Strings that stand for a closed set are enums whose values are those strings: the files
are read as before, the members compare equal to the text, and JSON writes the same text."""

from __future__ import annotations

import json

import pytest

from app.core.controller import Saturation
from app.core.mission import RefKind, Start, mission_from_dict
from app.core.phases import PhaseParams
from app.core.px4_lab import MOCAP_SAFE_OFFBOARD_LOSS, OffboardLossAction
from sim.bench.faults import KINDS, FaultKind, parse_command
from sim.physics.params import ChangeKind, ScheduledChange, SimParams
from sim.px4 import params as px4_params

_HOLD = {"kind": "hold", "position_m": [0.0, 0.0, 1.5], "duration_s": 2.0}


@pytest.mark.parametrize("start", ["floor", "hanging"])
def test_mission_start_and_kind_are_members_equal_to_their_text(start):
    m = mission_from_dict({"start": start, "reference": _HOLD})
    assert m.start is Start(start) and m.start == start and f"{m.start}" == start
    assert m.reference_kind is RefKind.HOLD and m.reference_kind == "hold"
    assert json.loads(json.dumps({"start": m.start, "kind": m.reference_kind})) == {"start": start, "kind": "hold"}
    assert PhaseParams(start=m.start).start == start


def test_a_start_outside_the_set_is_refused_as_before():
    with pytest.raises(ValueError, match=r"mission\.start must be 'floor' or 'hanging', got 'landed'"):
        mission_from_dict({"start": "landed", "reference": _HOLD})
    with pytest.raises(ValueError, match=r"mission\.reference\.kind must be one of circle, figure8, hold, waypoints"):
        mission_from_dict({"reference": {**_HOLD, "kind": "spiral"}})


def test_scenario_initial_follows_the_mission_and_reads_the_file_text():
    from sim.scenarios.loader import Initial, scenario_from_dict

    sc = scenario_from_dict({"scenario": {"initial": "landed"}, "mission": {"start": "floor", "reference": _HOLD}})
    assert sc.initial is Initial.LANDED and sc.initial == "landed"
    sc = scenario_from_dict({"mission": {"start": "hanging", "reference": _HOLD}})
    assert sc.initial is Initial.HANGING
    with pytest.raises(ValueError, match=r"scenario\.initial = 'hanging' does not match mission\.start = 'floor'"):
        scenario_from_dict({"scenario": {"initial": "hanging"}, "mission": {"start": "floor", "reference": _HOLD}})


def test_disturbance_change_kind_reads_and_writes_its_text():
    c = ScheduledChange(1.0, "ramp", 2.0, thrust_bias_n=0.1)
    assert c.kind is ChangeKind.RAMP and c.weight(2.0) == 0.5
    p = SimParams.from_dict({"disturbance": {"schedule": [{"t_s": 1.0, "kind": "pulse", "duration_s": 1.0,
                                                           "thrust_bias_n": 0.1}]}})
    d = p.to_dict()
    assert type(d["disturbance"]["schedule"][0]["kind"]) is str and d["disturbance"]["schedule"][0]["kind"] == "pulse"
    assert SimParams.from_dict(json.loads(json.dumps(d))) == p
    with pytest.raises(ValueError, match="ScheduledChange.kind must be one of step, ramp, pulse, got 'spike'"):
        ScheduledChange(1.0, "spike", 1.0, thrust_bias_n=0.1)


def test_fault_kinds():
    f = parse_command(b'{"fault": "gust", "duration_s": 1.0, "value": 2.0}')
    assert f.kind is FaultKind.GUST and f.kind == "gust"
    assert set(KINDS) == set(FaultKind)
    with pytest.raises(ValueError, match="fault 'nope': expected one of occlude_load, "):
        parse_command(b'{"fault": "nope"}')


def test_offboard_loss_actions_are_px4s_values():
    assert [int(a) for a in OffboardLossAction] == list(range(8))
    spec = next(s for s in px4_params.PARAM_SPECS if s.name == "COM_OBL_RC_ACT")
    for a in OffboardLossAction:  # the parameter's description lists every value by name
        assert f"{int(a)} {a.name.title() if a is not OffboardLossAction.RTL else 'RTL'}" in spec.text
    assert px4_params.OBL_ACT_LAND == 4 and MOCAP_SAFE_OFFBOARD_LOSS == (4, 5)


def test_saturation_bits_decode_as_the_kernel_writes_them():
    from app.core.controller import N_FLIGHT_OUT, FlightOutput, FltOut

    for flags, thrust, tilt in ((0, False, False), (Saturation.THRUST, True, False), (Saturation.TILT, False, True),
                                (Saturation.THRUST | Saturation.TILT, True, True)):
        raw = [0.0] * N_FLIGHT_OUT
        raw[FltOut.FLAGS] = float(flags)
        out = FlightOutput._of_raw(tuple(raw), 0.0)
        assert (out.thrust_limited, out.tilt_limited) == (thrust, tilt), flags
