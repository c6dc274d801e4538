"""The health watchdog (app.core.health): its detectors, its bounds' validation, its place in
the phase machine's failsafe table, and the flights it must catch or leave alone."""

import math
import re

import numpy as np
import pytest

from app.core.errors import ConfigurationError
from app.core.params import G_M_S2
from app.core.health import (HealthBounds, HealthMonitor, OscillationDetector, SlidingRms, format_bounds, swing_deg,
                             swing_vector_deg)
from app.core.phases import Phase, PhaseInputs, PhaseMachine, PhaseParams
from sim.scenarios.loader import load_scenario, scenario_from_dict

G = G_M_S2  # the project's g (app.core.params), as the equilibrium uses
BAND = (0.5, 5.0)


# -- swing --------------------------------------------------------------------------------------
def test_swing_is_zero_along_the_equilibrium_direction_of_an_accelerating_reference():
    a = np.array([1.5, -0.7, 0.4])
    n_eq = (a + [0, 0, G]) / np.linalg.norm(a + [0, 0, G])
    assert swing_deg(n_eq, a) == pytest.approx(0.0, abs=1e-6)
    assert swing_deg([0, 0, 1], [0, 0, 0]) == pytest.approx(0.0, abs=1e-9)


def test_swing_of_a_hanging_cable_under_a_sideways_acceleration_and_a_sign_error():
    a = 2.0
    tilt = math.degrees(math.atan2(a, G))
    # the load accelerating along +x hangs tilted towards +x: a vertical cable is off by the tilt
    assert swing_deg([0, 0, 1], [a, 0, 0]) == pytest.approx(tilt, rel=1e-9)
    # a cable tilted the wrong way (a sign error in the equilibrium or the cable direction) is
    # off by twice the tilt, and the right tilt by nothing
    n_wrong = np.array([-a, 0, G]) / math.hypot(a, G)
    n_right = np.array([a, 0, G]) / math.hypot(a, G)
    assert swing_deg(n_wrong, [a, 0, 0]) == pytest.approx(2 * tilt, rel=1e-9)
    assert swing_deg(n_right, [a, 0, 0]) == pytest.approx(0.0, abs=1e-6)
    # upside down is 180 deg, not 0
    assert swing_deg([0, 0, -1], [0, 0, 0]) == pytest.approx(180.0)
    sx, sy = swing_vector_deg([math.sin(0.1), 0, math.cos(0.1)], [0, 0, 0])
    assert sx == pytest.approx(math.degrees(math.sin(0.1))) and sy == 0.0
    assert math.isnan(swing_deg([math.nan, 0, 1], [0, 0, 0]))


# -- the load error over a window ----------------------------------------------------------------
def test_sliding_rms_is_over_time_not_samples_and_forgets_the_old():
    r = SlidingRms(2.0)
    for i in range(500):  # 0.2 m for 2 s at 250 Hz
        r.add(i * 0.004, 0.2)
    assert r.rms == pytest.approx(0.2)
    # then zeros, sampled ten times slower: 2 s later the old samples are gone whatever their count
    t = 2.0
    while t < 4.1:
        r.add(t, 0.0)
        t += 0.04
    assert r.rms == pytest.approx(0.0, abs=1e-6)
    r.add(t, math.nan)
    assert r.rms == math.inf


# -- the oscillation detector --------------------------------------------------------------------
def _first_trip(det: OscillationDetector, f, amp, t_end=10.0, dt=0.004, noise=0.0, seed=0, offset=0.0):
    rng = np.random.default_rng(seed)
    for k in range(int(t_end / dt)):
        t = k * dt
        x = offset + amp * math.sin(2 * math.pi * f * t) + (noise * rng.standard_normal() if noise else 0.0)
        if det.update(t, x):
            return t
    return None


def test_a_sine_in_the_band_above_the_amplitude_trips_after_the_stated_cycles():
    det = OscillationDetector(20.0, BAND, 3)
    t = _first_trip(det, 1.7, 30.0, offset=15.0)  # about a steady rate: the slow mean is taken out
    assert t is not None
    # 3 cycles of alternations after the first one (which comes within the first cycle)
    assert 3 / 1.7 <= t <= 4.5 / 1.7
    assert det.frequency_hz == pytest.approx(1.7, rel=0.05)
    assert det.amplitude > 20.0


@pytest.mark.parametrize("f, amp, noise", [
    (1.7, 15.0, 0.0),      # in the band, below the amplitude
    (1 / 12, 60.0, 0.0),   # a 12 s circle's rates: below the band, however large
    (12.0, 40.0, 0.0),     # above the band (faster than 5 Hz)
    (1.7, 0.0, 6.0),       # noise alone (6 deg/s rms) does not alternate past +-20 in rhythm
])
def test_what_is_not_a_sustained_oscillation_in_the_band(f, amp, noise):
    assert _first_trip(OscillationDetector(20.0, BAND, 3), f, amp, noise=noise) is None


def test_two_cycles_are_not_sustained_and_the_count_restarts_after_a_pause():
    det = OscillationDetector(20.0, BAND, 3)
    f, dt = 1.7, 0.004
    tripped = False
    for k in range(int(8.0 / dt)):
        t = k * dt
        burst = (t < 2.0 / f) or (3.0 <= t < 3.0 + 2.0 / f)  # two cycles, a pause, two cycles
        tripped |= det.update(t, 30.0 * math.sin(2 * math.pi * f * t) if burst else 0.0)
    assert not tripped


# -- the monitor --------------------------------------------------------------------------------
def _cable(deg):
    r = math.radians(deg)
    return (math.sin(r), 0.0, math.cos(r))


def test_a_short_swing_excursion_is_recorded_not_acted_on_and_a_long_one_trips():
    hm = HealthMonitor(HealthBounds())
    t, dt = 0.0, 0.004
    for _ in range(int(0.4 / dt)):  # 12 deg for 0.4 s: less than the 0.5 s persistence
        assert hm.update(t, _cable(12.0), (0, 0, 0), 0.01, (0, 0, 0)) is None
        t += dt
    for _ in range(int(1.0 / dt)):
        hm.update(t, _cable(1.0), (0, 0, 0), 0.01, (0, 0, 0))
        t += dt
    assert hm.trip is None
    assert hm.violation is not None and "load swing 12.0 deg > 10 deg bound" in hm.violation
    assert hm.max_swing_deg == pytest.approx(12.0)
    trips = []
    for _ in range(int(0.6 / dt)):
        why = hm.update(t, _cable(12.0), (0, 0, 0), 0.01, (0, 0, 0))
        if why:
            trips.append((t, why))
        t += dt
    assert len(trips) == 1 and trips[0][1] == "load swing 12.0 deg > 10 deg bound for 0.5 s"
    assert hm.trip == trips[0][1]


def test_the_load_error_over_the_window_trips_and_a_good_one_does_not():
    hm = HealthMonitor(HealthBounds())
    t = 0.0
    for _ in range(1000):
        assert hm.update(t, _cable(0.5), (0, 0, 0), 0.02, (0, 0, 0)) is None
        t += 0.004
    assert hm.violation is None and hm.max_load_error_rms_m == pytest.approx(0.02)
    why = None
    while why is None and t < 10.0:
        why = hm.update(t, _cable(0.5), (0, 0, 0), 0.25, (0, 0, 0))
        t += 0.004
    assert why is not None and why.startswith("load error rms") and "> 0.1 m bound" in why


def test_an_oscillating_pitch_rate_trips_the_monitor_with_its_figures():
    hm = HealthMonitor(HealthBounds())
    why, t = None, 0.0
    while why is None and t < 10.0:
        why = hm.update(t, _cable(0.5), (0, 0, 0), 0.01, (0.0, math.radians(40.0) * math.sin(2 * math.pi * 1.7 * t), 0.0))
        t += 0.004
    assert why is not None and "commanded pitch rate" in why
    f = float(re.search(r"at ([0-9.]+) Hz", why).group(1))
    a = float(re.search(r": ([0-9.]+) deg/s amplitude", why).group(1))
    assert f == pytest.approx(1.7, rel=0.03) and 30.0 < a <= 40.0
    fig = hm.figures()
    assert fig["oscillation"]["pitch_rate"]["detected"] and not fig["oscillation"]["roll_rate"]["detected"]
    text = "\n".join(format_bounds(fig))
    assert "max swing 0.5 deg (bound 10)" in text and "pitch_rate" in text and "DETECTED" in text



def test_the_swing_after_the_slung_phases_is_recorded_apart_from_the_bounds_and_shown():
    hm = HealthMonitor(HealthBounds())
    assert not any("after the slung-load" in x for x in format_bounds(hm.figures()))
    tilt = math.radians(16.0)
    n = (math.sin(tilt), 0.0, math.cos(tilt))
    assert hm.update_after(20.0, n) == pytest.approx(16.0)
    assert hm.update_after(20.1, (0.0, 0.0, 1.0)) == pytest.approx(0.0)
    f = hm.figures()
    assert f["max_swing_after_deg"] == pytest.approx(16.0) and f["max_swing_after_t_s"] == 20.0
    assert f["violation"] is None and f["trip"] is None  # the flight had already failed: not a bound of its own
    line = next(x for x in format_bounds(f) if "after the slung-load" in x)
    assert "16.0 deg at 20.00 s" in line and "beyond the 10 deg bound" in line
    hm2 = HealthMonitor(HealthBounds())
    hm2.update_after(1.0, (math.sin(math.radians(4.0)), 0.0, math.cos(math.radians(4.0))))
    assert "beyond" not in next(x for x in format_bounds(hm2.figures()) if "after the slung-load" in x)


@pytest.mark.parametrize("kw, field", [
    ({"max_swing_deg": -1.0}, "max_swing_deg"), ({"max_swing_deg": 120.0}, "max_swing_deg"),
    ({"oscillation_band_hz": (5.0, 1.0)}, "oscillation_band_hz"), ({"oscillation_cycles": 0}, "oscillation_cycles"),
    ({"oscillation_cycles": 2.5}, "oscillation_cycles"), ({"hold_s": 0.0}, "hold_s"),
    ({"max_load_error_rms_m": math.nan}, "max_load_error_rms_m"), ({"enabled": "yes"}, "enabled"),
])
def test_bad_bounds_are_refused_naming_the_field(kw, field):
    with pytest.raises(ConfigurationError, match=f"FlightConfig.watchdog.{field}"):
        HealthBounds(**kw)


def _scenario(watchdog: dict):
    return {"flight": {"watchdog": watchdog},
            "mission": {"start": "hanging", "reference": {"kind": "hold", "position_m": [0, 0, 1.5], "duration_s": 5.0}}}


def test_the_scenario_file_sets_the_bounds_and_names_a_bad_one():
    sc = scenario_from_dict(_scenario({"max_swing_deg": 8, "oscillation_band_hz": [0.3, 4.0], "enabled": False}))
    assert sc.flight.watchdog == HealthBounds(max_swing_deg=8.0, oscillation_band_hz=(0.3, 4.0), enabled=False)
    for bad, match in (({"max_swing_deg": "10"}, "flight.watchdog.max_swing_deg must be a number"),
                       ({"max_swing": 10}, "flight.watchdog: unknown field"),
                       ({"swing_persist_s": -1}, r"flight.watchdog.swing_persist_s must be within \[0, 5\]"),
                       ({"oscillation_cycles": 1.5}, "flight.watchdog.oscillation_cycles"),
                       # a bound so wide that it watches nothing (the watchdog is turned off with enabled = false)
                       ({"load_error_window_s": 60.0}, r"flight.watchdog.load_error_window_s must be within \(0, 10\]"),
                       ({"max_load_error_rms_m": 1e9}, r"flight.watchdog.max_load_error_rms_m must be within \(0, 1\]"),
                       ({"rate_oscillation_deg_s": 1e9}, r"flight.watchdog.rate_oscillation_deg_s must be within \(0, 500\]"),
                       ({"oscillation_band_hz": [0.5, 1000.0]},
                        r"upper edge 1000 Hz is above half the control rate 250 Hz \(the default \[scenario\] control_rate_hz\) \(125 Hz\)")):
        with pytest.raises(ValueError, match=match):
            scenario_from_dict(_scenario(bad))


# -- the phase machine --------------------------------------------------------------------------
def _in_track(m: PhaseMachine, now: float):
    m.phase, m.since_s = Phase.TRACK, now


def test_a_watchdog_trip_in_a_slung_phase_holds_then_lands():
    m = PhaseMachine(PhaseParams(watchdog_hold_s=3.0))
    _in_track(m, 0.0)
    kw = dict(armed=True, landed=False, cable_dist_m=0.5, vehicle_pos_m=(0, 0, 1.5), load_pos_m=(0, 0, 1.0),
              ux_norm_n=15.0, tension_cmd_n=1.4)
    assert m.step(PhaseInputs(now_s=1.0, **kw)).phase == Phase.TRACK
    d = m.step(PhaseInputs(now_s=1.004, health="load swing 21.3 deg > 10 deg bound for 0.5 s", **kw))
    assert d.phase == Phase.HOLD and d.entered
    assert d.reason == "watchdog: load swing 21.3 deg > 10 deg bound for 0.5 s: hold 3 s, then land"
    assert m.failsafe == d.reason
    # the hold lasts 3 s (not the generic 10 s hold timeout), whatever the watchdog sees now
    assert m.step(PhaseInputs(now_s=3.9, **kw)).phase == Phase.HOLD
    d = m.step(PhaseInputs(now_s=4.004, **kw))
    assert d.phase == Phase.FAILSAFE_LAND and d.reason.startswith("watchdog: held 3 s")


def test_the_watchdog_does_not_act_outside_the_slung_phases():
    m = PhaseMachine(PhaseParams())
    m.phase, m.since_s = Phase.SETTLE, 0.0
    kw = dict(armed=True, landed=False, cable_dist_m=0.5, vehicle_pos_m=(0, 0, 1.5), load_pos_m=(0, 0, 1.0),
              load_speed_m_s=1.0)
    assert m.step(PhaseInputs(now_s=0.5, health="load swing 12 deg > 10 deg bound for 0.5 s", **kw)).phase == Phase.SETTLE
    assert m.failsafe is None


# -- flights in simulated time ------------------------------------------------------------------
#: the rate loop of another airframe's tune: roll/pitch P and D 40 % lower than the bench's
#: a softer rate loop (another airframe's tune) flown on the bench-fitted attitude gain and rate
#: lag (no identification on take-off, which would fit the law to it): the load swings
SOFT_RATE_LOOP = {"rate_loop": {"p": [0.09, 0.09, 0.2], "d": [0.0018, 0.0018, 0.0]},
                  "flight": {"identify_inner_loop": False}}


def test_the_soft_rate_loop_bench_flight_is_caught_held_landed_and_not_completed():
    from sim.scenarios.runner import run_scenario

    res = run_scenario(load_scenario("bench", SOFT_RATE_LOOP), record=True)
    s, log = res.summary, res.log
    assert not s["completed"]
    ph = [p["phase"] for p in s["phases"]]
    i = ph.index("hold")
    assert ph[i - 1] == "track" and ph[i + 1] == "failsafe_land" and ph[-1] == "done"
    why = s["phases"][i]["reason"]
    assert why.startswith("watchdog: ") and ("oscillation" in why or "swing" in why) and why.endswith("then land")
    assert s["failsafe"] == why
    assert s["phases"][i + 1]["t_s"] - s["phases"][i]["t_s"] == pytest.approx(3.0, abs=0.01)
    # it lands safely: no crash, disarmed on the floor, the load's true swing kept small
    assert not s["crash"] and s["end"] == "done" and s["autopilot"]["landed"] and not s["autopilot"]["armed"]
    assert s["max_swing_deg"] < 10.0
    # the hold calms what the oscillation started (it swung the load to about 11 deg as it
    # tripped): over the hold's last half second the true cable is within 3 deg of vertical
    # and the commanded rates are quiet, before the descent
    t_land = s["phases"][i + 1]["t_s"]
    end_of_hold = (log["t"] >= t_land - 0.5) & (log["t"] < t_land)
    vertical = np.degrees(np.arccos(np.clip(log["n_true"][end_of_hold][:, 2], -1.0, 1.0)))
    assert vertical.max() < 3.0
    assert np.degrees(np.abs(log["rate_sp"][end_of_hold][:, :2])).max() < 15.0
    assert s["bounds"]["trip"] is not None and s["bounds"]["left"][0]["t_s"] == pytest.approx(s["phases"][i]["t_s"],
                                                                                             abs=0.01)
    # what the load swung after the trip is in the summary: the flight code's estimate of the
    # largest angle from the vertical in the hold and the landing, load hanging, as the truth's
    after = (log["phase"] == "hold") | (log["phase"] == "failsafe_land")
    hanging = after & (log["tension"] > 0.5) & (log["load"][:, 2] > 0.05)
    true_after = np.degrees(np.arccos(np.clip(log["n_true"][hanging][:, 2], -1.0, 1.0))).max()
    assert s["bounds"]["max_swing_after_deg"] == pytest.approx(true_after, abs=1.0)
    assert t_land - 3.0 <= s["bounds"]["max_swing_after_t_s"] <= log["t"][after][-1]


def test_with_the_watchdog_off_the_soft_flight_is_flown_on_and_still_not_completed():
    from sim.scenarios.runner import run_scenario

    ov = {**SOFT_RATE_LOOP, "flight": {**SOFT_RATE_LOOP["flight"], "watchdog": {"enabled": False}}}
    s = run_scenario(load_scenario("bench", ov)).summary
    assert not s["completed"]
    assert "hold" not in [p["phase"] for p in s["phases"]]
    assert "sustained oscillation" in s["bounds_violation"]
    assert s["bounds"]["max_swing_deg"] > s["bounds"]["max_swing_bound_deg"]  # the 21 deg swing it would not stop


def test_the_bench_mission_completes_with_the_watchdog_on_and_shows_its_bounds():
    from sim.scenarios.runner import run_scenario

    s = run_scenario(load_scenario("bench")).summary
    assert s["completed"], s["bounds_violation"]
    b = s["bounds"]
    assert b["watchdog"] and b["trip"] is None and b["violation"] is None
    assert b["max_swing_deg"] < 0.2 * b["max_swing_bound_deg"]
    assert b["max_load_error_rms_m"] < 0.1 * b["load_error_rms_bound_m"]
    for v in b["oscillation"].values():
        assert v["max_amplitude"] < 0.5 * v["bound"] and not v["detected"]


def test_the_log_of_a_tripped_flight_reviews_not_completed_with_the_flights_own_figures(tmp_path):
    """``slung simulate --log`` of the soft flight: the log has the watchdog's events, and
    ``slung review`` runs the same detectors on it and finds the flight's own trip and figures."""
    import json

    from app.cli import main
    from app.flightlog import read_log
    from app.flightlog import review as R

    toml = tmp_path / "soft.toml"
    src = load_scenario("bench").source
    toml.write_text(_toml_of({**src, **SOFT_RATE_LOOP, "flight": {**src.get("flight", {}), **SOFT_RATE_LOOP["flight"]}}))
    log_path, js = tmp_path / "soft.mcap", tmp_path / "soft.json"
    assert main(["simulate", str(toml), "--log", str(log_path), "--json", str(js)]) == 1  # not completed
    flown = json.loads(js.read_text())
    log = read_log(log_path)
    rv = R.summarize(log)
    assert rv["verdict"].startswith("NOT completed: failsafe at ")
    assert rv["bounds"]["trip"] == flown["bounds"]["trip"] and rv["bounds"]["trip"] is not None
    assert rv["bounds"]["max_swing_deg"] == pytest.approx(flown["bounds"]["max_swing_deg"], rel=1e-9)
    kinds = [e["text"] for e in rv["events"] if e["kind"] == "health"]
    assert any(t.startswith("watchdog: ") for t in kinds) and any(t.startswith("bound left: ") for t in kinds)
    text = R.format_summary(rv)
    assert "verdict: NOT completed" in text and "(bound 10)" in text and "DETECTED" in text


def _toml_of(d: dict, prefix: str = "") -> str:
    """A scenario table as TOML (tables of numbers, strings, booleans and lists of them)."""
    def val(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return '"' + v.replace('"', '\\"') + '"'
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(val(x) for x in v) + "]"
        return repr(v)
    scalars = [f"{k} = {val(v)}" for k, v in d.items() if not isinstance(v, dict)]
    out = ([f"[{prefix}]"] if prefix and scalars else []) + scalars
    for k, v in d.items():
        if isinstance(v, dict):
            out.append(_toml_of(v, f"{prefix}.{k}" if prefix else k))
    return "\n".join(out) + "\n"


def test_the_supervisor_shows_the_watchdogs_hold_and_then_its_landing():
    """The real-time app's supervisor says every entry into HOLD or FAILSAFE_LAND with its
    reason (not only the first failsafe): the watchdog's hold, then its landing."""
    from types import SimpleNamespace

    from app.core.phases import Transition
    from app.runtime.supervisor import Supervisor, SupervisorConfig

    machine = SimpleNamespace(failsafe=None, transitions=[])
    loop = SimpleNamespace(error=None, schedule=None, alive=True, last_tick_ns=None, abort=False,
                           flight_loop=SimpleNamespace(computer=SimpleNamespace(machine=machine)))
    link = SimpleNamespace(status=lambda: SimpleNamespace(armed=False), info=SimpleNamespace(connected=True))
    told = []
    sup = Supervisor(SupervisorConfig(), loop, link, SimpleNamespace(age_s=lambda now: 0.0), on_reason=told.append,
                     clock=lambda: 0)
    machine.transitions.append(Transition(1.0, Phase.SETTLE, Phase.HANDOVER, "settled"))
    sup.check()
    assert told == []
    hold = "watchdog: load swing 21.3 deg > 10 deg bound for 0.5 s: hold 3 s, then land"
    machine.transitions.append(Transition(2.0, Phase.TRACK, Phase.HOLD, hold))
    machine.failsafe = hold
    sup.check()
    assert told == [f"flight computer failsafe: {hold}"]
    land = "watchdog: held 3 s after leaving the health bounds: land"
    machine.transitions.append(Transition(5.0, Phase.HOLD, Phase.FAILSAFE_LAND, land))
    sup.check()
    sup.check()
    assert told == [f"flight computer failsafe: {hold}", f"flight computer failsafe_land: {land}"]


def test_the_figures_read_as_beyond_their_bounds():
    """A load error just past its bound does not print as the bound itself, and an excursion
    past an oscillation amplitude that was not sustained says so."""
    hm = HealthMonitor(HealthBounds(max_load_error_rms_m=0.1, load_error_window_s=1.0))
    why = None
    for k in range(300):
        why = why or hm.update(k * 0.01, (0.0, 0.0, 1.0), (0.0, 0.0, 0.0), 0.1004, (0.0, 0.0, 0.0))
    assert why is not None and why.startswith("load error rms 0.1004 m over 1 s > 0.1 m bound"), why
    fig = hm.figures()
    fig["oscillation"]["pitch_rate"]["max_amplitude"] = 112.0  # one large excursion, no rhythm
    line = next(x for x in format_bounds(fig) if "largest excursion" in x)
    assert "pitch_rate 112.0 deg/s (bound 30) past it, not a sustained oscillation" in line
    assert "roll_rate 0.0 deg/s (bound 30)," in line


def test_a_load_error_window_never_half_filled_is_said_not_judged():
    hm = HealthMonitor(HealthBounds(load_error_window_s=10.0))
    for k in range(500):  # 2 s of slung-load steps: the 10 s window is never half filled
        hm.update(0.004 * k, (0.0, 0.0, 1.0), (0.0, 0.0, 0.0), 0.5, (0.0, 0.0, 0.0))
    fig = hm.figures()
    assert math.isnan(fig["max_load_error_rms_m"]) and hm.trip is None
    text = " ".join(format_bounds(fig))
    assert "load error rms over 10 s not judged (the slung-load phases were shorter than half its window)" in text
    judged = HealthMonitor(HealthBounds(load_error_window_s=2.0))
    for k in range(500):
        judged.update(0.004 * k, (0.0, 0.0, 1.0), (0.0, 0.0, 0.0), 0.05, (0.0, 0.0, 0.0))
    assert "load error rms over 2 s max 0.050 m (bound 0.1)" in " ".join(format_bounds(judged.figures()))
