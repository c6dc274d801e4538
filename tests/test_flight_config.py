"""FlightConfig's controller choice is an enum that reads and writes as its text, bad values
raise ConfigurationError naming the field."""

from __future__ import annotations

import dataclasses
import json

import pytest

from app.core.errors import ConfigurationError
from app.core.flight_config import Controller, FlightConfig
from app.core.mission import mission_from_dict


@pytest.mark.parametrize("text", ["slung", "baseline", "shaped"])
def test_controller_text_round_trips(text):
    c = FlightConfig(controller=text)
    assert c.controller is Controller(text) and c.controller == text
    assert f"{c.controller}" == text and json.dumps(c.controller) == json.dumps(text)
    assert dataclasses.replace(c, switch_blend_s=0.2).controller is c.controller
    assert c.controller.is_cascade == (text != "slung")


@pytest.mark.parametrize("field, value", [("controller", "pid"), ("controller", None), ("switch_blend_s", -0.1),
                                          ("law_scale_margin", 0.9), ("load_force_integral_n_m_s", float("nan"))])
def test_bad_configuration_raises_a_configuration_error_naming_the_field(field, value):
    with pytest.raises(ConfigurationError, match=f"FlightConfig.{field}") as exc:
        FlightConfig(**{field: value})
    assert isinstance(exc.value, ValueError), "callers catching ValueError keep working"


def _mission(rev_per_s):
    return mission_from_dict({"reference": {"kind": "circle", "center_m": [0.0, 0.0, 1.2], "radius_m": 0.5,
                                            "rev_per_s": rev_per_s, "duration_s": 10.0}})


