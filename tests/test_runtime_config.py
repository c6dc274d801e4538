"""Runtime settings: every bad value is refused with its field named (and why, for the PX4 one)."""

from __future__ import annotations

import math

import pytest

from app.runtime.app import PreflightReport, RuntimeConfig
from app.runtime.mocap_in import MocapInConfig


@pytest.mark.parametrize("field,value,needle", [
    ("rate_hz", 99.0, "RuntimeConfig.rate_hz must be >= 100"),
    ("rate_hz", 501.0, "RuntimeConfig.rate_hz must be <= 500"),
    ("rate_hz", math.nan, "RuntimeConfig.rate_hz must be finite"),
    ("stall_s", 0.0, "RuntimeConfig.stall_s must be > 0"),
    ("vision_rate_hz", 30.0, "RuntimeConfig.vision_rate_hz must be >= 50"),
    ("offboard_prestream_s", 1.0, "RuntimeConfig.offboard_prestream_s must be > 1"),
    ("stall_action", "position", "RuntimeConfig.stall_action must be 'land' or 'hold'"),
    ("offboard_loss_action", 0, "PX4's default 0 (Position) needs a position estimate"),
])
def test_bad_runtime_settings_are_named(field, value, needle):
    with pytest.raises(ValueError) as e:
        RuntimeConfig(**{field: value})
    assert needle in str(e.value)


def test_rate_bounds_are_inclusive():
    assert RuntimeConfig(rate_hz=100.0).rate_hz == 100.0
    assert RuntimeConfig(rate_hz=500.0).rate_hz == 500.0


@pytest.mark.parametrize("kw,needle", [
    ({"prefix": "a/*"}, "prefix 'a/*'"),
    ({"stale_s": 0.3, "offset_jump_s": 0.25}, "MocapInConfig.stale_s (0.3) must be < offset_jump_s"),
    ({"nominal_latency_s": -0.001}, "MocapInConfig.nominal_latency_s must be >= 0"),
    ({"max_pending": 0}, "MocapInConfig.max_pending"),
])
def test_bad_mocap_settings_are_named(kw, needle):
    with pytest.raises(ValueError) as e:
        MocapInConfig(**kw)
    assert needle in str(e.value)


def test_preflight_report_is_ok_only_without_reasons_and_shows_every_row():
    rows = (("link", "udpin://0.0.0.0:14540", True), ("COM_OBL_RC_ACT", "0 (not Land/Hold)", False))
    bad = PreflightReport(rows, ("parameter COM_OBL_RC_ACT: 0",))
    assert not bad.ok and PreflightReport(rows[:1], ()).ok
    lines = bad.table().splitlines()
    assert len(lines) == 2 and "BAD" in lines[1] and "COM_OBL_RC_ACT" in lines[1] and "ok" in lines[0]
