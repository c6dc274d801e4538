"""Hand-over vehicle-only -> slung-load controller without setpoint jumps, in closed loop."""

import numpy as np
import pytest

from sim.scenarios.runner import run_scenario
from sim.scenarios.loader import load_scenario

#: Stated bounds on successive setpoints (one 4 ms control period apart) around the hand-over.
MAX_DTHRUST_NORM = 0.002
MAX_DRATE_RAD_S = 0.1


def _handover_window(blend_s):
    sc = load_scenario("paper-circle", {"mission": {"profile": {"handover_blend_s": blend_s}}})
    res = run_scenario(sc, duration_s=5.5, keep_commands=True)
    phases = [c.phase.value for c in res.commands]
    i0, i1 = phases.index("handover"), phases.index("track")
    win = res.commands[i0 - 50:i1 + 125]  # 0.2 s before the blend to 0.5 s into tracking
    thrust = np.array([c.thrust_norm for c in win])
    rate = np.array([c.rate_sp_frd_rad_s for c in win])
    return res, win, np.abs(np.diff(thrust)).max(), np.abs(np.diff(rate, axis=0)).max()


@pytest.fixture(scope="module")
def blended():
    return _handover_window(0.5)


def test_successive_setpoints_stay_within_bounds_across_the_handover(blended):
    res, win, dthr, drate = blended
    sources = {c.telemetry["controller"] for c in win}
    assert {"vehicle", "blend", "slung"} <= sources  # the window spans all three
    assert dthr <= MAX_DTHRUST_NORM, dthr
    assert drate <= MAX_DRATE_RAD_S, drate


def test_blend_weight_goes_monotonically_from_zero_to_one(blended):
    _, win, _, _ = blended
    a = np.array([c.telemetry["alpha"] for c in win if c.telemetry["controller"] == "blend"])
    assert a[0] < 0.05 and a[-1] > 0.95
    assert np.all(np.diff(a) >= -1e-12)


def test_the_blend_is_what_keeps_the_steps_small_a_hard_switch_jumps(blended):
    # a one-step "blend" is a hard switch: the thrust jumps by several times the blend's largest
    # step (b_hat starts from the thrust measured in SETTLE, so the two controllers' thrust
    # magnitudes nearly agree; their directions and rates do not)
    _, _, dthr_blend, _ = blended
    _, _, dthr, _ = _handover_window(0.004)
    assert dthr > 5.0 * dthr_blend, (dthr, dthr_blend)


def test_reference_starts_at_the_load_at_rest(blended):
    res, win, _, _ = blended
    first = next(c for c in win if c.telemetry["controller"] == "blend")
    err = np.linalg.norm(np.asarray(first.telemetry["load_ref_m"]) - np.asarray(first.telemetry["load_pos_est_m"]))
    assert err < 0.005
