"""slung replay on a log written by this version (``slung simulate tests/data/review_circle.toml
--log``, the scenario of the committed review log, flown afresh so that a change of the flight
code does not turn the zero-difference check into a comparison of two versions): the
configuration rebuilt from the log's metadata equals the one it flew with; the same version and configuration give
zero difference (within REPLAY_TOLERANCE, measured exactly 0); a changed gain gives a reported
non-zero difference that starts where that gain starts to act."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from helpers import run_cli

from app.core.flight_config import FlightConfig
from app.flightlog import read_log
from app.flightlog.replay import (REPLAY_TOLERANCE, ConfigError, apply_overrides, flight_config_from_metadata,
                                  mission_from_metadata, parse_set, replay)
from sim.scenarios.runner import flight_config_for
from sim.scenarios.loader import load_scenario

REPO = Path(__file__).resolve().parents[1]
SCENARIO = REPO / "tests" / "data" / "review_circle.toml"


def _cli(*args):
    return run_cli(*args, timeout_s=240)


@pytest.fixture(scope="module")
def log_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("replay") / "review_circle.mcap"
    r = _cli("simulate", str(SCENARIO), "--log", str(path))
    # 5.2 s of a longer mission: it ends at its time limit ("not completed", exit code 1)
    assert r.returncode in (0, 1) and path.is_file(), r.stderr
    return path


@pytest.fixture(scope="module")
def log(log_path):
    return read_log(log_path)


def test_config_and_mission_from_metadata(log):
    sc = load_scenario(SCENARIO)
    assert flight_config_from_metadata(log.metadata) == flight_config_for(sc)
    m = mission_from_metadata(log.metadata)
    assert m.reference_kind == sc.mission.reference_kind and m.profile == sc.mission.profile
    assert m.track_duration_s == sc.mission.track_duration_s and m.geofence == sc.mission.geofence


def test_missing_config_is_a_clear_error():
    with pytest.raises(ConfigError, match="no flight configuration"):
        flight_config_from_metadata({"slung": {}})
    with pytest.raises(ConfigError, match=r"config: unknown field\(s\) not_a_field"):
        flight_config_from_metadata({"slung": {"config": {"not_a_field": 1}}})


def test_replay_same_version_same_config_is_zero(log):
    res = replay(log)
    assert res.ticks == len(log["/tick"]) == len(log["/setpoint"])
    assert res.max_abs_diff() <= REPLAY_TOLERANCE
    assert res.max_abs_diff() == 0.0          # measured: bit for bit
    assert res.identical and res.first_phase_divergence_t_s is None and res.action_mismatches == 0
    assert res.phases_replayed == res.phases_recorded
    assert [p for _, p in res.phases_recorded] == [r["phase"] for r in log["/phase"].records]


def test_replay_changed_gain_reports_where_it_diverges(log):
    res = replay(log, {"flight.k_b": 20})
    assert not res.identical
    assert res.max_abs_diff() > 1e-4
    t_hand = next((int(r["t_ns"]) - int(log["/tick"].t_ns[0])) * 1e-9 for r in log["/phase"].records
                  if r["phase"] == "handover")
    thrust = next(c for c in res.channels if c.name == "thrust_norm")
    # b_hat (k_b) acts only from the hand-over on: nothing differs before it
    for c in res.channels:
        assert c.first_over_t_s is None or c.first_over_t_s >= t_hand - 1e-9, c
    assert thrust.first_over_t_s is not None and thrust.max_abs > 1e-4
    assert thrust.at_t_s >= t_hand and thrust.at_phase in ("handover", "track")
    assert abs(thrust.recorded - thrust.replayed) == pytest.approx(thrust.max_abs)


def test_overrides_paths_and_errors(log):
    cfg = flight_config_from_metadata(log.metadata)
    table = log.metadata["slung"]["mission_source"]["mission"]
    c2, _ = apply_overrides(cfg, table, parse_set(["flight.k_b=20", "flight.gains.di_time_s=0.4",
                                                   "flight.swing_damping_1_s=1"]))
    assert c2.estimator_params.k_b == 20.0 and c2.gains.di_time_s == 0.4 and c2.swing_damping_1_s == 1.0
    assert isinstance(c2, FlightConfig) and cfg.estimator_params.k_b == 10.0
    _, t2 = apply_overrides(cfg, table, {"mission.profile.settle_s": 1.5})
    assert t2["profile"]["settle_s"] == 1.5 and table["profile"]["settle_s"] == 0.5
    with pytest.raises(ConfigError, match="ambiguous.*flight.system.cable_length_m.*flight.estimator.cable_length_m"):
        apply_overrides(cfg, table, {"flight.cable_length_m": 0.6})
    with pytest.raises(ConfigError, match="no field 'nope'"):
        apply_overrides(cfg, table, {"flight.nope": 1})
    with pytest.raises(ConfigError, match="k_b"):
        apply_overrides(cfg, table, {"flight.k_b": -1})
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        parse_set(["flight.k_b"])


def test_replay_cli(tmp_path, log_path):
    r = _cli("replay", str(log_path), "--json", str(tmp_path / "r.json"))
    assert r.returncode == 0, r.stderr
    assert "IDENTICAL: largest difference 0" in r.stdout
    assert json.loads((tmp_path / "r.json").read_text())["identical"] is True
    r = _cli("replay", str(log_path), "--set", "flight.k_b=20")
    assert r.returncode == 1, r.stderr
    assert "DIFFERENT" in r.stdout and "thrust_norm" in r.stdout
    r = _cli("replay", str(log_path), "--set", "flight.nope=1")
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "nope" in r.stderr
