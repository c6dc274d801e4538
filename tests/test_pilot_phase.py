"""A takeover puts the flight code in its PILOT phase: nothing checked, nothing asked, until the
disarm (app.core.phases). The phase machine alone, and the slung and bare flight computers in
closed loop against the bench vehicle, whose mode a safety pilot switches to Position."""

from app.core.phases import Action, Phase, PhaseInputs, PhaseMachine, PhaseParams
from sim.scenarios.loader import load_scenario
from sim.scenarios.runner import run_scenario

WHY = "the autopilot left OFFBOARD for POSCTL without the app asking"


def _machine_in(phase: Phase) -> PhaseMachine:
    m = PhaseMachine(PhaseParams())
    m.phase, m.since_s = phase, 0.0
    return m


def test_a_takeover_in_the_air_is_pilot_and_nothing_is_checked_or_asked_until_the_disarm():
    m = _machine_in(Phase.TRACK)
    d = m.step(PhaseInputs(1.0, armed=True, landed=False, piloted=WHY))
    assert d.phase == Phase.PILOT and d.entered and WHY in d.reason and d.action == Action.NONE
    assert m.failsafe == f"taken over: {WHY}"
    # what would be failsafes, and a low vehicle in a landing, ask nothing now
    for t in (2.0, 3.0, 30.0):
        d = m.step(PhaseInputs(t, armed=True, landed=False, vehicle_ok=False, load_ok=False, abort="x",
                               cable_dist_m=0.1, estimator_saturation="b", vehicle_pos_m=(0, 0, 0.05), piloted=WHY))
        assert d.phase == Phase.PILOT and d.action == Action.NONE and not d.entered
    d = m.step(PhaseInputs(31.0, armed=False, landed=True, piloted=WHY))
    assert d.phase == Phase.DONE and d.action == Action.NONE
    assert [t.to_phase for t in m.transitions] == [Phase.PILOT, Phase.DONE]
    assert m.failsafe == f"taken over: {WHY}"


def test_a_takeover_before_arming_refuses_and_never_asks_to_arm():
    m = _machine_in(Phase.PREFLIGHT)
    d = m.step(PhaseInputs(5.0, armed=False, landed=True, piloted=WHY))
    assert d.phase == Phase.REFUSED and d.action == Action.NONE and "before take-off" in d.reason


def test_slung_flight_taken_over_in_tracking_stops_asking_and_ends_piloted():
    sc = load_scenario("bench")
    res = run_scenario(sc, duration_s=24.0, keep_commands=True, pilot_at_s=14.0)
    s = res.summary
    names = [p["phase"] for p in s["phases"]]
    assert names[-1] == "pilot", names
    assert "track" in names and "hold" not in names and "failsafe_land" not in names
    assert s["failsafe"].startswith("taken over: the autopilot left OFFBOARD for POSCTL"), s["failsafe"]
    assert not s["completed"]
    t_pilot = next(p["t_s"] for p in s["phases"] if p["phase"] == "pilot")
    assert 14.0 <= t_pilot < 14.2
    after = [c for c in res.commands if c.phase == Phase.PILOT]
    assert after and all(c.action == Action.NONE for c in after)


def test_bare_flight_taken_over_ends_piloted():
    sc = load_scenario("bench", {"load": {"enabled": False}})
    res = run_scenario(sc, duration_s=20.0, keep_commands=True, pilot_at_s=16.0)
    s = res.summary
    names = [p["phase"] for p in s["phases"]]
    assert names[-2:] == ["track", "pilot"], names
    assert s["failsafe"].startswith("taken over"), s["failsafe"]
    assert not s["completed"]
    assert all(c.action == Action.NONE for c in res.commands if c.phase == Phase.PILOT)
