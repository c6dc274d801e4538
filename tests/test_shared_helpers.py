"""The helpers that had several copies have one home each, and behave as their callers need."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from app.core.validation import floats3, table_number
from app.plumbing.jsonsafe import number_or
from app.plumbing.stats import percentile

REPO = Path(__file__).resolve().parents[1]
#: each helper, and the one module that defines it (the bridge keeps its own json_safe: it does
#: not import app)
HOMES = {"json_safe": {"app/plumbing/jsonsafe.py", "mocap_bridge/stats.py"}, "floats3": {"app/core/validation.py"},
         "table_number": {"app/core/validation.py"}, "number_or": {"app/plumbing/jsonsafe.py"},
         "percentile": {"app/plumbing/stats.py"}}
_DEF = re.compile(r"^\s*def (_?json_safe|_?floats3|_num|_pct|_?percentile|table_number|number_or)\(", re.M)


def test_each_helper_is_defined_once():
    found: dict[str, set[str]] = {}
    for pkg in ("app", "sim", "mocap_bridge"):
        for path in (REPO / pkg).rglob("*.py"):
            for m in _DEF.finditer(path.read_text()):
                found.setdefault(m.group(1).lstrip("_"), set()).add(str(path.relative_to(REPO)))
    assert "num" not in found and "pct" not in found, found  # now number_or, table_number, percentile
    for name, where in found.items():
        assert where <= HOMES[name], f"{name} defined in {sorted(where)}, its home is {sorted(HOMES[name])}"


def test_floats3():
    t = (1.0, 2.0, 3.0)
    assert floats3(t) is t
    a = floats3(np.array([1.0, 2.0, 3.0]))
    assert a == t and all(type(x) is float for x in a)
    assert floats3(np.array([1, 2, 3])) == t and floats3([1, 2, 3]) == t
    with pytest.raises(ValueError, match="expected a 3-vector, got 6 components"):
        floats3(np.arange(6.0))
    with pytest.raises(ValueError, match="pos_m must have 3 components, got 4"):
        floats3((1.0, 2.0, 3.0, 4.0), "pos_m")
    with pytest.raises(ValueError, match="pos_m must have 3 components, got 2"):
        floats3(np.array([1.0, 2.0]), "pos_m")


def test_table_number():
    assert table_number({"a": 2}, "a", "t", lo=0.0) == 2.0
    assert table_number({}, "a", "t", 0.5) == 0.5 and table_number({}, "a", "t", None) is None
    with pytest.raises(ValueError, match=r"t\.a is required"):
        table_number({}, "a", "t")
    with pytest.raises(ValueError, match=r"t\.a must be > 0"):
        table_number({"a": 0.0}, "a", "t", lo=0.0)
    assert table_number({"a": 0.0}, "a", "t", lo=0.0, lo_open=False) == 0.0
    with pytest.raises(ValueError, match=r"t\.a must be <= 1"):
        table_number({"a": 2.0}, "a", "t", hi=1.0)
    with pytest.raises(ValueError, match=r"t\.a must be a number"):
        table_number({"a": "1.5"}, "a", "t")


def test_number_or_and_percentile():
    assert number_or(3) == 3.0 and math.isnan(number_or(None)) and number_or(True, 0.0) == 0.0
    assert number_or("1", -1.0) == -1.0
    assert percentile([1.0, 2.0, math.nan, 3.0], 50) == 2.0
    assert math.isnan(percentile([], 99)) and math.isnan(percentile([math.nan], 50))
