"""The three controllers fly the built-in missions in simulated time: the slung-load law with
the scales preflight fitted (no manual gains on the twice-speed circle and the 2 m/s leg),
the load-unaware PX4 baseline and the ZV-shaped cascade with the cable feed-forward."""

import pytest

from app.core.flight_config import FLIGHT_GAINS
from sim.scenarios.runner import run_scenario
from sim.scenarios.loader import load_scenario


@pytest.mark.parametrize("name", ["circle-fast", "waypoint-fast"])
def test_fast_missions_fly_with_fitted_scales_and_beat_both_cascades(name):
    sc = load_scenario(name)
    res = run_scenario(sc, "slung", keep_commands=True)
    s = res.summary
    assert s["completed"], s["phases"]
    assert s["preflight_failures"] == []
    # scales chosen by preflight, not by hand: shorter than the configured length, same tau
    assert s["law_scale"]["changed"] and s["law_scale"]["ok"]
    assert s["law_length_m"] < FLIGHT_GAINS.di_length_m and s["law_time_s"] == FLIGHT_GAINS.di_time_s
    tel = res.commands[-1].telemetry
    assert (tel["law_length_m"], tel["law_time_s"]) == (s["law_length_m"], s["law_time_s"])
    assert s["rms_err_m"] <= 0.02 and s["slack_events"] == 0
    others = {c: run_scenario(sc, c).summary for c in ("baseline", "shaped")}
    for c, o in others.items():
        # both cascades fly the mission to its end, but far outside the stated tracking bound
        # (0.1 m held 1 s): not completed
        assert o["failsafe"] is None and o["end"] == "hover after the mission", (c, o["phases"])
        assert o["bounds_violation"] is not None and not o["completed"], c
        assert o["law_scale"] is None
        assert o["rms_err_m"] > s["rms_err_m"], c
    # the shaper and the feed-forward help the cascade
    assert others["shaped"]["rms_err_m"] < others["baseline"]["rms_err_m"]
    assert others["shaped"]["max_swing_deg"] < others["baseline"]["max_swing_deg"]


@pytest.mark.parametrize("controller", ["baseline", "shaped"])
def test_cascades_fly_floor_to_floor(controller):
    s = run_scenario(load_scenario("liftoff"), controller).summary
    assert s["completed"], s["phases"]
    assert [p["phase"] for p in s["phases"]][-1] == "done"
    assert s["rms_err_m"] < 0.05
