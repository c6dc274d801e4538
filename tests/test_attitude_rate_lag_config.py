"""The rate-loop lag the mocap attitude is predicted with is the lab's figure, not a constant:
``[flight] attitude_rate_lag_s`` reaches both flight computers, and a bad value is refused."""

from __future__ import annotations

import math

import pytest

from app.core.errors import ConfigurationError
from app.core.flight import make_flight_computer
from app.core.flight_config import FlightConfig
from sim.scenarios.loader import load_scenario
from sim.scenarios.runner import flight_config_for


def _scenario(tmp_path, lag_line: str, bare: bool = False):
    base = (tmp_path / "s.toml")
    load = "[load]\nenabled = false\n" if bare else ""
    base.write_text(f"""[scenario]
initial = "landed"
{load}
[flight]
{lag_line}

[mission]
start = "floor"

[mission.reference]
kind = "hold"
position_m = [0.3, 0.0, 1.0]
duration_s = 5
""")
    return load_scenario(str(base))


@pytest.mark.parametrize("bare", [False, True])
def test_the_configured_lag_reaches_the_flight_computer(tmp_path, bare):
    sc = _scenario(tmp_path, "attitude_rate_lag_s = 0.035", bare)
    cfg = flight_config_for(sc)
    assert cfg.attitude_rate_lag_s == 0.035
    fc = make_flight_computer(sc.mission, cfg)
    assert fc.commanded_rates.rate_lag_s == 0.035


def test_default_is_the_bench_rate_loop_lag(tmp_path):
    assert flight_config_for(_scenario(tmp_path, "")).attitude_rate_lag_s == pytest.approx(0.02)


@pytest.mark.parametrize("value, match", [("-0.01", "attitude_rate_lag_s"), ("0.5", "attitude_rate_lag_s"),
                                          ('"0.02"', "attitude_rate_lag_s")])
def test_a_bad_lag_in_the_file_is_refused_naming_the_key(tmp_path, value, match):
    with pytest.raises(ValueError, match=match):
        _scenario(tmp_path, f"attitude_rate_lag_s = {value}")


def test_a_bad_lag_in_the_config_is_a_configuration_error():
    for bad in (-1e-3, math.nan, 1.0):
        with pytest.raises(ConfigurationError, match="attitude_rate_lag_s"):
            FlightConfig(attitude_rate_lag_s=bad)


def test_both_computers_record_each_setpoint_they_send(tmp_path):
    from app.core.flight import VehicleStatus

    for bare in (False, True):
        sc = _scenario(tmp_path, "", bare=bare)
        fc = make_flight_computer(sc.mission, flight_config_for(sc))
        for k in range(5):
            fc.step(0.004 * k, (), VehicleStatus(armed=False, landed=True))
        assert len(fc.commanded_rates) == 5, bare
