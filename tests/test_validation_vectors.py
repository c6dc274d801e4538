"""The project's one vector check (app.core.validation) and the scenario thrust-model enum:
bad input refused with the field's name, values from a file taken as written."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from app.core.validation import all_finite, check_toml_vector, check_vector, table_vector
from sim.scenarios.loader import SCENARIO_DIR, ThrustModelKind, load_scenario, scenario_from_dict


def test_check_vector_takes_any_sequence_of_finite_numbers():
    assert check_vector("a.b", np.array([1, 2, 3]), 3) == (1.0, 2.0, 3.0)
    assert check_vector("a.b", [0.5, -1.0], 2) == (0.5, -1.0)
    for bad, what in ((3.0, "must be a sequence of 3 numbers"), ([1.0, 2.0], "must have 3 entries"),
                      ([1.0, math.nan, 0.0], "must be finite"), ([1.0, math.inf, 0.0], "must be finite"),
                      (["x", 1.0, 2.0], "must be a sequence of 3 numbers")):
        with pytest.raises(ValueError, match=r"^a\.b " + what):
            check_vector("a.b", bad, 3)


def test_vectors_from_a_file_are_taken_as_written():
    assert check_toml_vector("m.c", [1, 2.5, -3], 3) == (1.0, 2.5, -3.0)
    with pytest.raises(ValueError, match=r"m\.c\[1\]"):
        check_toml_vector("m.c", [1.0, "2.5", 3.0], 3)  # a quoted number is refused, not converted
    with pytest.raises(ValueError, match=r"m\.c\[0\]"):
        check_toml_vector("m.c", [True, 0.0, 0.0], 3)
    with pytest.raises(ValueError, match=r"m\.c must be a list of 3 numbers"):
        check_toml_vector("m.c", [1.0, 2.0], 3)
    assert table_vector({}, "k", "t", 2, default=(1, 2)) == (1.0, 2.0)
    assert table_vector({"k": [3, 4]}, "k", "t", 2, default=(1, 2)) == (3.0, 4.0)
    with pytest.raises(ValueError, match=r"t\.k is required"):
        table_vector({}, "k", "t")


def test_all_finite_on_tuples_lists_and_arrays():
    assert all_finite((0.0, 1e308, -2.0)) and all_finite(np.zeros(4)) and all_finite([])
    assert not all_finite([0.0, math.nan]) and not all_finite(np.array([1.0, -math.inf]))


def test_thrust_model_is_an_enum_with_the_file_text():
    base = (SCENARIO_DIR / "hover.toml")
    sc = load_scenario(str(base))
    assert sc.flight.thrust_model is ThrustModelKind.IDENTIFIED
    assert json.dumps({"thrust_model": sc.flight.thrust_model}) == '{"thrust_model": "identified"}'
    assert f"{ThrustModelKind.HOVER_LINEAR}" == "hover_linear"
    import tomllib
    data = tomllib.loads(base.read_text())
    data.setdefault("flight", {})["thrust_model"] = "hover_linear"
    assert scenario_from_dict(data, "hover").flight.thrust_model is ThrustModelKind.HOVER_LINEAR
    for bad in ("magic", "IDENTIFIED", 3):
        data["flight"]["thrust_model"] = bad
        with pytest.raises(ValueError, match=r"flight\.thrust_model must be one of 'identified', 'hover_linear'"):
            scenario_from_dict(data, "hover")
