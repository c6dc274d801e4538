"""Lift-off with a cable shorter or longer than configured, in simulated time.

The bench mission (sim/scenarios/bench.toml: floor start, lift-off, a lap of a circle,
set-down) with the plant's cable 0.8, 1.0 and 1.2 times the configured 0.5 m (the flight code
is told 0.5 m; the cable tolerance is 25 %). What ``slung faults`` judges on the bench
(``cable_20pct_longer``: the load touches the floor at most at its set-down) is judged here on
the simulator's truth:

* from arming to the set-down the load leaves the floor exactly once (no grazing: a load that
  touches down again, or is dragged at the end of the take-off, leaves it twice or more);
* from the moment the flight code declares the lift-off (SETTLE) to the set-down (SETDOWN)
  the load stays more than ``MARGIN_M`` above the floor, and it is ``liftoff_height_m`` above
  it when the horizontal motion starts (HANDOVER);
* the climb lifts the load ``liftoff_height_m`` within ``RISE_MAX_S`` of its leaving the
  floor (a climb at the lift-off speed, 0.15 m/s, needs 0.7 s plus the cascade's lag), not
  after seconds of the load hanging a few millimetres above the floor;
* the mission completes with the load tracking error under the fault campaign's 0.30 m.
"""

from __future__ import annotations

import numpy as np
import pytest

from sim.scenarios.loader import load_scenario
from sim.scenarios.runner import run_scenario

CONFIGURED_M = 0.5
#: the load's height above the floor [m] that counts as on the floor (the simulator's floor is
#: z = 0 and a load resting there reads 0 to within 1e-6 m)
ON_FLOOR_M = 5e-4
#: the least height above the floor [m] between the declared lift-off and the set-down
MARGIN_M = 0.08
#: the longest time [s] from the load leaving the floor to its being liftoff_height_m above it
RISE_MAX_S = 1.5


def _fly(factor: float):
    sc = load_scenario("bench", {"load": {"cable_length_m": CONFIGURED_M * factor},
                                 "flight": {"cable_length_m": CONFIGURED_M}})
    assert sc.sim.load.cable_length_m == pytest.approx(CONFIGURED_M * factor)
    return sc, run_scenario(sc, "slung", seed=0, record=True)


@pytest.fixture(scope="module", params=[0.8, 1.0, 1.2], ids=lambda f: f"cable_x{f}")
def flight(request):
    return (request.param, *_fly(request.param))


def _phase_start(summary: dict, phase: str) -> float:
    times = [p["t_s"] for p in summary["phases"] if p["phase"] == phase]
    assert times, f"phase {phase} never entered: {[p['phase'] for p in summary['phases']]}"
    return times[0]


def test_mission_completes_within_the_error_bound(flight):
    factor, sc, res = flight
    s = res.summary
    assert s["completed"] and s["failsafe"] is None, (s["failsafe"], s["end"])
    assert s["max_err_m"] < 0.30
    ident = s["identification"]
    assert ident["flown"] and ident["cable_length_m"] == pytest.approx(CONFIGURED_M * factor, abs=0.01), ident["text"]


def test_load_leaves_the_floor_once_before_the_setdown(flight):
    factor, sc, res = flight
    log, s = res.log, res.summary
    t, lz = log["t"], log["load"][:, 2] - sc.mission.floor_z_m
    before = t < _phase_start(s, "release")
    off = lz[before] > ON_FLOOR_M
    leaves = int(np.sum(off[1:] & ~off[:-1]))
    assert leaves == 1, f"cable x{factor}: the load left the floor {leaves} times before the set-down (grazing)"
    # the summary's figure (from the simulator's contact events, what the Monte Carlo judges) agrees
    assert s["load_touchdowns_before_setdown"] == 0


def test_load_clear_of_the_floor_from_liftoff_to_setdown(flight):
    factor, sc, res = flight
    log, s = res.log, res.summary
    prof = sc.mission.profile
    t, lz = log["t"], log["load"][:, 2] - sc.mission.floor_z_m
    t_lift, t_hand, t_set = (_phase_start(s, ph) for ph in ("settle", "handover", "setdown"))
    win = (t >= t_lift) & (t < t_set)
    assert lz[win].min() > MARGIN_M, f"cable x{factor}: load {lz[win].min():.4f} m above the floor after lift-off"
    i_hand = int(np.searchsorted(t, t_hand))
    assert lz[i_hand] > prof.liftoff_height_m, f"cable x{factor}: load {lz[i_hand]:.4f} m up at the hand-over"
    t_off = t[np.argmax(lz > ON_FLOOR_M)]
    t_up = t[np.argmax(lz > prof.liftoff_height_m)]
    assert t_up - t_off < RISE_MAX_S, f"cable x{factor}: {t_up - t_off:.2f} s from leaving the floor to lifted"
