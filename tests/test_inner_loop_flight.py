"""The inner-loop identification on take-off in simulated time (the whole flight code path):
the bench vehicle's rate loop is measured and the law fitted to it; a softer rate loop gets a
lower attitude gain, a longer law time scale and lower cable gains and flies the bench mission
within its bounds, as does a soft vehicle with drag from the campaign over vehicles; a vehicle
with no safe fit is landed before the load is lifted, with the figures; a hanging start keeps
the configured values and says so; the identification reaches the summary, the flight log and
``slung review``."""

from __future__ import annotations

import dataclasses
import re

import pytest

from app.flightlog import read_log
from app.flightlog import review as R
from sim.scenarios.loader import load_scenario
from sim.scenarios.runner import flight_config_for, run_scenario

pytestmark = pytest.mark.timeout(600)


def _rate_gains(scale: float) -> dict:
    """[rate_loop] overrides: PX4's default roll/pitch rate gains (sim.physics.params) scaled."""
    return {"rate_loop": {"p": [0.15 * scale, 0.15 * scale, 0.2], "i": [0.2 * scale, 0.2 * scale, 0.1],
                          "d": [0.003 * scale, 0.003 * scale, 0.0]}}


def test_bench_vehicle_is_identified_and_flies_the_configured_law():
    s = run_scenario(load_scenario("bench")).summary
    il = s["inner_loop"]
    assert il["identified"] and il["law"]["ok"], il["text"]
    roll, pitch = il["fits"]
    # the bench's rate loop (PX4 defaults): pitch (larger inertia) slower than roll, both
    # tens of ms, gain about 1 (a sign or frame error would be -1)
    assert 0.03 < roll["effective_lag_s"] < pitch["effective_lag_s"] < 0.12
    assert 0.85 < roll["gain"] < 1.3 and 0.85 < pitch["gain"] < 1.3
    # fast enough: the configured attitude gain and law time scale are kept
    assert il["attitude_k_rp_1_s"] == 6.0 and il["law_time_s"] == pytest.approx(0.35)
    assert il["rate_lag_s"] == pytest.approx(pitch["effective_lag_s"])
    assert il["load_force_integral_n_m_s"] == 1.5  # the law's time scale kept: F_I's gain too
    assert s["completed"] and s["rms_err_m"] < 0.005, (s["rms_err_m"], s["failsafe"])


def test_softer_rate_loop_is_flown_with_a_fitted_law_within_bounds():
    """PX4 roll/pitch rate gains 50 % lower: the law on the bench-fitted constants saturated b_hat
    and failed (15 cm rms, 27 deg swing); fitted to the measured inner loop it flies."""
    s = run_scenario(load_scenario("bench", _rate_gains(0.5))).summary
    il = s["inner_loop"]
    assert il["law"]["ok"], il["text"]
    assert il["attitude_k_rp_1_s"] < 5.0 and il["law_time_s"] > 0.4
    # the cable-direction gains lowered to the attitude loop's lag (app.core.inner_loop_id)
    assert il["law"]["cable_scale"] < 0.95
    assert il["law_k_om_1_s"] == pytest.approx(3.0 * il["law"]["cable_scale"])
    assert il["law_k_th_1_s"] == pytest.approx(2.0 * il["law"]["cable_scale"])
    assert il["law"]["phase_margin_deg"] >= 59.9
    assert s["completed"], (s["failsafe"], s["end"])
    assert s["rms_err_m"] < 0.02 and s["max_swing_deg"] < 10.0


#: a vehicle of the campaign over vehicles (bench, seed 0, run 18): rate gains x0.58, motors x1.63,
#: drag 0.6 N s/m, 15 ms / 156 Hz mocap, 0.36 s load occlusion. With tau alone fitted (tau >= 1.35
#: (1/k_R + lag), cable gains as configured) it flew 2.36 cm rms, a 0.8 rad/s sway of 3.5 cm
SOFT_DRAGGY = {"mocap.latency_s": 0.01498, "mocap.load_occlusion_s": 0.3587, "mocap.rate_hz": 156.2,
               "rate_loop.gain_scale": 0.5827, "rate_loop.gyro_noise_rad_s": 0.0097, "rotors.tau_scale": 1.628,
               "rotors.thrust_curve_scale": 1.0433, "vehicle.linear_drag_n_s_m": 0.598, "vehicle.mass_kg": 1.4313}


def test_a_soft_vehicle_with_drag_flies_with_the_cable_gains_fitted_within_two_centimetres():
    from sim.scenarios.montecarlo import apply_values, judge

    sc = apply_values(load_scenario("bench"), SOFT_DRAGGY, occlusion_start_s=12.42)
    s = run_scenario(sc, seed=18).summary
    il = s["inner_loop"]
    assert il["law"]["ok"], il["text"]
    assert il["law"]["cable_scale"] < 0.95 and il["law_k_om_1_s"] < 2.9
    ok, cls, why = judge(s, 0.02, 10.0)
    assert ok, (cls, why, s["rms_err_m"])


#: the campaign's softest paper-circle vehicle (seed 0, run 52): rate gains x0.51, motors x2.44
SOFT_SLOW = {"mocap.latency_s": 0.02039, "mocap.load_occlusion_s": 0.2871, "mocap.rate_hz": 203.9,
             "rate_loop.gain_scale": 0.5064, "rate_loop.gyro_noise_rad_s": 0.005503, "rotors.tau_scale": 2.437,
             "rotors.thrust_curve_scale": 0.9694, "vehicle.linear_drag_n_s_m": 0.06505, "vehicle.mass_kg": 1.331}


def test_the_integral_force_slows_with_the_fitted_law_on_a_soft_slow_vehicle():
    """At its fixed 1.5 N/(m s) the integral force made the law fitted to this vehicle (tau
    0.545 s) whirl at 2.3 rad/s, growing, until the watchdog landed (7.4 cm rms); its gain
    scaled by (0.35 / tau)^3 the paper circle flies."""
    from sim.scenarios.montecarlo import apply_values, judge

    sc = apply_values(load_scenario("paper-circle", {"flight": {"identify_inner_loop_hanging": True}}), SOFT_SLOW,
                      occlusion_start_s=59.52)
    s = run_scenario(sc, seed=52).summary
    il = s["inner_loop"]
    assert il["law"]["ok"] and il["law_time_s"] > 0.5, il["text"]
    assert il["load_force_integral_n_m_s"] == pytest.approx(1.5 * (0.35 / il["law_time_s"]) ** 3)
    ok, cls, why = judge(s, 0.02, 10.0)
    assert ok, (cls, why, s["rms_err_m"])


def test_no_safe_fit_lands_before_the_load_is_lifted_with_the_figures():
    s = run_scenario(load_scenario("bench", _rate_gains(0.25))).summary
    assert not s["completed"]
    phases = [p["phase"] for p in s["phases"]]
    assert "liftoff" not in phases and "failsafe_land" in phases, phases
    why = next(p["reason"] for p in s["phases"] if p["phase"] == "failsafe_land")
    # the attitude ran past the identification's excursion bound under its doublets (before
    # that bound, the fit refused it on its lag: "... ms ...")
    assert "inner-loop identification" in why and "not lifting the load" in why, why
    assert re.search(r"the attitude went \d+\.\d\d deg \((roll|pitch)\) from where the excitation started, beyond "
                     r"6\.88 deg", why), why
    assert s["load_touchdowns_before_setdown"] in (0, None)


def test_an_attitude_beyond_the_excursion_bound_ends_the_doublets_and_refuses_with_the_angle():
    """The identification's own check, on its samples: a vehicle whose attitude runs away in
    the hover (here 1 deg per 0.1 s in pitch) is refused once it is 3x the doublets' 2.3 deg from
    where the excitation started, and no more doublets are flown; one that stays near its
    start is not refused for it."""
    import math

    from app.core.inner_loop_takeoff import MAX_EXCURSION_FACTOR, InnerLoopTakeoff

    def q_pitch(deg):  # a pitch of deg about the body y axis (FLU), as mocap gives it
        h = math.radians(deg) / 2
        return (math.cos(h), 0.0, math.sin(h), 0.0)

    il = InnerLoopTakeoff(6.0, 0.35)
    il.start(0.0)
    bound = math.degrees(MAX_EXCURSION_FACTOR * il.A * il.pulse_s)
    assert bound == pytest.approx(3 * math.degrees(0.04))  # 6.88 deg
    t = 0.0
    while not il.decided and t < 2.0:
        t += 0.01
        il.add(t, (0.0, 0.0, 0.0), t, q_pitch(10.0 * t), True)
    assert il.decided and il.result.law is None
    assert t == pytest.approx(0.01 + bound / 10.0, abs=0.011)  # the first sample beyond it (from the first, at 0.01 s)
    why = il.result.refusal
    assert "the attitude went 6.90 deg (pitch)" in why and "beyond 6.88 deg" in why and "not lifting the load" in why
    assert il.excitation_frd(t + 0.3) == (0.0, 0.0, 0.0)  # no more doublets
    # a hanging start's hold (the swinging load tilts the vehicle too): not bounded
    hanging = InnerLoopTakeoff(6.0, 0.35, excursion_bound=False)
    hanging.start(0.0)
    for k in range(1, 100):
        hanging.add(k * 0.01, (0.0, 0.0, 0.0), k * 0.01, q_pitch(10.0 * k * 0.01), True)
    assert not hanging.decided and math.degrees(hanging.max_excursion_rad) == pytest.approx(9.8, rel=0.01)
    calm = InnerLoopTakeoff(6.0, 0.35)
    calm.start(0.0)
    for k in range(200):
        calm.add(k * 0.01, (0.0, 0.0, 0.0), k * 0.01, q_pitch(2.5 * math.sin(k * 0.05)), True)
    assert not calm.decided and calm.max_excursion_rad == pytest.approx(math.radians(2.5), rel=1e-3)


def test_a_vehicle_that_does_not_hold_its_attitude_in_the_hover_is_landed_without_the_load():
    """Rate gains x0.4 and motors 6.4x slower than the bench's: in the take-off hover the
    attitude runs away (50 deg by the end of the doublets, and a crash, when the fit was left to
    decide on R^2 alone): the identification stops at 6.9 deg and the vehicle lands, the load
    left on the floor."""
    ov = {**_rate_gains(0.4), "rotors": {"tau_up_s": 0.08, "tau_down_s": 0.16}}
    s = run_scenario(load_scenario("liftoff", ov)).summary
    phases = [p["phase"] for p in s["phases"]]
    assert phases[:3] == ["preflight", "takeoff", "failsafe_land"] and phases[-1] == "done", phases
    why = s["phases"][2]["reason"]
    assert "the attitude went" in why and "does not hold its attitude" in why and "not lifting the load" in why, why
    assert not s["crash"] and s["autopilot"]["landed"] and not s["autopilot"]["armed"]
    assert not s["completed"] and s["load_touchdowns_before_setdown"] in (0, None)


def test_hanging_start_keeps_the_configured_values_and_says_so():
    sc = load_scenario("paper-circle")
    cfg = flight_config_for(sc)
    s = run_scenario(sc, duration_s=3.0).summary
    il = s["inner_loop"]
    assert not il["identified"] and "hanging start" in il["text"]
    assert il["rate_lag_s"] == cfg.attitude_rate_lag_s and il["attitude_k_rp_1_s"] == 6.0


def test_identification_off_keeps_the_configured_values():
    sc = load_scenario("liftoff")
    cfg = dataclasses.replace(flight_config_for(sc), identify_inner_loop=False)
    s = run_scenario(sc, flight_config=cfg, duration_s=12.0).summary
    assert "off" in s["inner_loop"]["text"] and not s["inner_loop"]["identified"]


def test_the_identification_reaches_the_flight_log_and_review(tmp_path):
    from app.flightlog import FlightRecorder, flight_metadata

    path = tmp_path / "liftoff.mcap"
    sc = load_scenario("liftoff")
    cfg = flight_config_for(sc)
    meta = flight_metadata(cfg, sc.mission, mission_source=sc.source, clock="simulated")
    with FlightRecorder(path, meta, start_ns=0, yield_s=0.0, when_full="wait") as rec:
        run_scenario(sc, flight_config=cfg, recorder=rec, duration_s=16.0)
    s = R.summarize(read_log(path))
    il = s["inner_loop"]
    assert any("inner loop identified" in x["text"] for x in il["lines"]), il
    assert il["attitude_k_rp_1_s"]["last"] == 6.0 and "rate_lag_s" in il
    # the bench vehicle keeps the law's cable gains (FLIGHT_GAINS k_th 2, k_om 3)
    assert il["law_k_th_1_s"]["last"] == 2.0 and il["law_k_om_1_s"]["last"] == 3.0
    text = R.format_summary(s)
    assert "inner loop (take-off identification of the rate loop)" in text and "effective lag" in text
    assert "law cable gain k_om [1/s]" in text and "cable gains x1.00 (unchanged)" in text


def test_hanging_start_identifies_in_its_hold_when_asked():
    """``identify_inner_loop_hanging`` (off by default): the doublets flown in a hanging start's
    SETTLE hold with the load hanging; the hand-over waits for the fit, then the law flies it."""
    sc = load_scenario("paper-circle")
    cfg = dataclasses.replace(flight_config_for(sc), identify_inner_loop_hanging=True)
    s = run_scenario(sc, flight_config=cfg, duration_s=12.0).summary
    il = s["inner_loop"]
    assert il["identified"] and il["law"]["ok"], il["text"]
    assert 0.03 < il["fits"][1]["effective_lag_s"] < 0.12
    handover = next(p["t_s"] for p in s["phases"] if p["phase"] == "handover")
    assert handover > il["t_start_s"] + 2.7  # the hand-over waited for the excitation and the fit
    assert s["failsafe"] is None


#: the bench's motors 2.5 times slower (both time constants: the top of the campaign over
#: vehicles' x0.5-2.5), the rest of the vehicle as configured
SLOW_MOTORS = {"rotors": {"tau_up_s": 0.0125 * 2.5, "tau_down_s": 0.025 * 2.5}}


def test_motors_two_and_a_half_times_slower_trip_the_watchdog_and_land_safely():
    """A limit of the identification: its lag figure barely sees the motors' lag (pitch 89 ms
    against the bench's 86 ms, 95 ms at x2), so the cable-direction gains are kept, and the law's
    cable loop limit-cycles at about 2.1 Hz in pitch. The watchdog catches it: hold, then land,
    the flight not completed; the load's error stays within 3 cm, the swing within 1 deg."""
    r = run_scenario(load_scenario("bench", SLOW_MOTORS), record=True)
    s = r.summary
    assert not s["completed"] and s["end"] == "done", s["end"]
    assert "sustained oscillation of the commanded pitch rate" in s["failsafe"], s["failsafe"]
    assert [p["phase"] for p in s["phases"]][-3:] == ["hold", "failsafe_land", "done"], s["phases"]
    assert not any(e["kind"] == "crash" for e in s["events"]), s["events"]
    assert s["max_err_m"] < 0.03 and s["max_swing_deg"] < 1.0, (s["max_err_m"], s["max_swing_deg"])


@pytest.mark.xfail(strict=True, reason="known: the inner-loop identification's lag figure does not see motors 2.5x "
                                       "slower, the cable gains are kept and the law's cable loop limit-cycles in pitch "
                                       "(the watchdog lands it): the fit should scale the cable gains for it")
def test_motors_two_and_a_half_times_slower_are_flown_with_a_fitted_law():
    s = run_scenario(load_scenario("bench", SLOW_MOTORS)).summary
    assert s["completed"] and s["rms_err_m"] < 0.02, (s["failsafe"], s["rms_err_m"])
