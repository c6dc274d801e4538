"""The flight computer computes the same commands as the recorded reference: the inputs of
every step of short paper-circle and liftoff runs, with the commands the flight code gave,
are in tests/data/tick_reference_*.npz; replayed through a fresh FlightComputer they must
give the same body rates, thrust and phase to 1e-12 (a speed-up must not change what is
computed). A deliberate change of the flight law or its defaults rewrites the references:

    from app.benchmarks.tick import record_ticks, save_ticks
    m, cfg, inputs, cmds = record_ticks("paper-circle", 4.0)   # ("liftoff", 15.0)
    save_ticks("tests/data/tick_reference_paper-circle.npz", inputs, cmds)
"""

from pathlib import Path

import numpy as np
import pytest

from app.benchmarks.tick import command_array, load_ticks, max_command_difference, replay
from app.core.phases import Phase
from sim.scenarios.runner import flight_config_for
from sim.scenarios.loader import load_scenario

DATA = Path(__file__).parent / "data"


@pytest.mark.parametrize("name, phases", [("paper-circle", {"settle", "handover", "track"}),
                                          ("liftoff", {"takeoff", "liftoff", "settle", "handover", "track"})])
def test_replayed_commands_equal_the_reference(name, phases):
    inputs, ref = load_ticks(DATA / f"tick_reference_{name}.npz")
    sc = load_scenario(name)
    out = command_array(replay(sc.mission, flight_config_for(sc), inputs))
    assert out.shape == ref.shape and len(out) > 500
    # the reference covers the phases whose code paths it guards
    seen = {list(Phase)[int(i)].value for i in ref[:, 4]}
    assert phases <= seen, seen
    assert np.all(np.isfinite(out))
    assert max_command_difference(out, ref) <= 1e-12
