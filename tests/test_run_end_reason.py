"""A simulated run's end reason: an enum whose text is what the JSON summary and the log say."""

import json

from app.core.phases import TERMINAL
from sim.scenarios.loader import load_scenario
from sim.scenarios.runner import EndReason, run_scenario


class _Events:
    def __init__(self):
        self.events = []

    def tick(self, *a, **k):
        pass

    def telemetry(self, *a, **k):
        pass

    def event(self, t_ns, kind, text, severity="info"):
        self.events.append((kind, text))


def test_every_terminal_phase_is_an_end_reason_of_the_same_text():
    for phase in TERMINAL:
        assert EndReason(phase.value) == phase.value
    assert len({r.value for r in EndReason}) == len(EndReason)


def test_time_limit_is_written_as_its_text_in_json_and_log():
    rec = _Events()
    s = run_scenario(load_scenario("liftoff"), duration_s=0.3, recorder=rec).summary
    assert s["end"] == EndReason.TIME_LIMIT and type(s["end"]) is str
    assert json.loads(json.dumps(s["end"])) == "time limit"
    assert ("run", "simulation ended: time limit") in rec.events
    assert "mocap_model" not in s
