"""Cable length and load mass identified on lift-off; estimator saturation is a failed check.

The plant is set through the scenario's simulator tables ([load] cable_length_m, mass_kg)
while [flight] keeps what the flight code believes (0.5 m, 0.144 kg)."""

from __future__ import annotations

import math
import re
from dataclasses import replace

import pytest

from app.core.flight_config import derived_b_max_n
from app.core.identification import MASS_ID_ACCURACY_FRAC, LoadIdentifier
from app.core.params import G_M_S2
from app.core.phases import Phase, PhaseParams
from sim.scenarios.runner import flight_config_for, run_scenario
from sim.scenarios.loader import load_scenario
from sim.scenarios.montecarlo import judge

CABLE_TOL_M = 0.01    # identified cable length vs the plant's
MASS_TOL_FRAC = 0.10  # identified load mass vs the plant's
RMS_MAX_M = 0.02      # tracking rms on liftoff


def _plant(name: str, cable_m: float, mass_kg: float):
    return load_scenario(name, {"load": {"cable_length_m": cable_m, "mass_kg": mass_kg}})


@pytest.mark.parametrize("cable_m, mass_kg", [(0.4, 0.144 * 1.3), (0.6, 0.144 * 0.7)])
def test_liftoff_identifies_wrong_cable_and_mass_and_flies_them(cable_m, mass_kg):
    sc = _plant("liftoff", cable_m, mass_kg)
    assert sc.flight.cable_length_m == 0.5 and sc.flight.load_mass_kg == 0.144
    res = run_scenario(sc, keep_commands=True)
    s = res.summary
    assert s["completed"], s["failsafe"]
    phases = [p["phase"] for p in s["phases"]]
    assert Phase.HANDOVER.value in phases and Phase.TRACK.value in phases
    ident = s["identification"]
    assert ident["flown"] and ident["refusal"] is None and ident["mass_source"] == "thrust"
    assert abs(ident["cable_length_m"] - cable_m) <= CABLE_TOL_M, ident
    assert abs(ident["load_mass_kg"] / mass_kg - 1.0) <= MASS_TOL_FRAC, ident
    assert s["rms_err_m"] <= RMS_MAX_M, s["rms_err_m"]
    # shown to the operator: an event with the figures, and the telemetry from the hand-over on
    texts = [e["text"] for e in s["estimator_events"]]
    assert any(t.startswith("identified cable") and f"{ident['cable_length_m']:.3f} m" in t for t in texts), texts
    track = [c for c in res.commands if c.phase == Phase.TRACK]
    assert track and all(abs(c.telemetry["cable_length_id_m"] - ident["cable_length_m"]) < 1e-12 for c in track)
    assert all(abs(c.telemetry["load_mass_id_kg"] - ident["load_mass_kg"]) < 1e-12 for c in track)
    # b_max follows the identified mass (FlightConfig's derivation)
    cfg = flight_config_for(sc)
    # (the take-off's hover-thrust check weighed the vehicle: no vehicle-mass share)
    assert ident["b_max_n"] == pytest.approx(derived_b_max_n(cfg, ident["load_mass_kg"], measured=True,
                                                             vehicle_weighed=True), abs=1e-12)
    assert ident["b_max_n"] == pytest.approx(G_M_S2 * MASS_ID_ACCURACY_FRAC * ident["load_mass_kg"] + 0.25, abs=1e-9)


def test_hand_over_refused_beyond_the_mass_tolerance_with_the_identified_values():
    sc = _plant("liftoff", 0.5, 0.25)  # +74 % against the configured 0.144 kg (tolerance 40 %)
    s = run_scenario(sc).summary
    assert not s["completed"]
    assert s["failsafe"].startswith("hand-over refused: identification out of tolerance")
    phases = [p["phase"] for p in s["phases"]]
    assert Phase.HANDOVER.value not in phases and Phase.TRACK.value not in phases
    assert phases[-3:] == [Phase.SETTLE.value, Phase.FAILSAFE_LAND.value, Phase.DONE.value]  # no hold first
    m = re.search(r"identified cable ([0-9.]+) m, load mass ([0-9.]+) kg", s["failsafe"])
    assert m, s["failsafe"]
    assert abs(float(m.group(1)) - 0.5) <= CABLE_TOL_M
    assert abs(float(m.group(2)) / 0.25 - 1.0) <= MASS_TOL_FRAC
    assert not s["identification"]["flown"]


def test_heavy_load_with_too_small_b_max_saturates_and_fails_the_check():
    # hanging start: no thrust before lift-off, so the configured 0.144 kg is flown (and said)
    sc = _plant("paper-circle", 0.5, 0.25)
    # the configuration states the mass to 10 % (default for a mass flown unmeasured: 40 %) and
    # the vehicle's mass exactly (default after a hanging start: 15 % of it)
    cfg = replace(flight_config_for(sc), load_mass_uncertainty_frac=0.1, vehicle_mass_uncertainty_kg=0.0)
    res = run_scenario(sc, keep_commands=True, flight_config=cfg)
    s = res.summary
    b_max = s["identification"]["b_max_n"]
    assert b_max == pytest.approx(G_M_S2 * 0.1 * 0.144 + 0.25, abs=1e-9)
    assert s["identification"]["mass_source"] == "configuration"
    assert not s["completed"]
    assert s["failsafe"].startswith("estimator saturated for 2.0 s")
    texts = [e["text"] for e in s["estimator_events"]]
    assert any(t.startswith("warning: estimator saturated") for t in texts), texts
    flagged = [c for c in res.commands if c.telemetry["b_saturated"]]
    assert flagged and all(abs(c.telemetry["b_hat_n"]) > b_max for c in flagged)
    hold = next(p for p in s["phases"] if p["phase"] == Phase.HOLD.value)
    first = min(c.telemetry["t_s"] for c in flagged)
    assert hold["t_s"] - first >= 2.0 - 1e-6


def test_b_max_from_the_stated_uncertainty_and_the_same_heavy_load_flies():
    sc = _plant("paper-circle", 0.5, 0.25)
    cfg = replace(flight_config_for(sc), load_mass_uncertainty_frac=0.9, vehicle_mass_uncertainty_kg=0.0)
    b_max = derived_b_max_n(cfg)
    assert b_max == pytest.approx(G_M_S2 * 0.9 * 0.144 + cfg.estimator_params.b_max_n, abs=1e-12)
    assert b_max > G_M_S2 * (0.25 - 0.144) + 0.2  # covers the true error
    s = run_scenario(sc, flight_config=cfg, duration_s=30.0).summary
    assert s["failsafe"] is None, s["failsafe"]
    assert not any(e["text"].startswith("warning: estimator saturated") for e in s["estimator_events"])


def test_hanging_start_with_the_mass_unmeasured_covers_the_stated_tolerance():
    # a hanging start cannot weigh the load (no thrust before lift-off): b_max covers the mass
    # the configuration is trusted to (40 %), so a load 30 % light with b = 0.25 N (b_hat must
    # reach b + g dm = 0.67 N) flies without saturating the estimator (with the
    # identification's 10 %, b_max = 0.39 N, it saturated)
    # (the vehicle's mass stated exactly here: the load's share is what is checked)
    sc = load_scenario("paper-circle", {"load": {"mass_kg": 0.144 * 0.7}, "disturbance": {"thrust_bias_n": 0.25}})
    cfg = replace(flight_config_for(sc), vehicle_mass_uncertainty_kg=0.0)
    b_eff = 0.25 + G_M_S2 * 0.144 * 0.3
    assert derived_b_max_n(cfg, measured=True) < b_eff < derived_b_max_n(cfg)
    s = run_scenario(sc, duration_s=30.0, flight_config=cfg).summary
    assert s["failsafe"] is None, s["failsafe"]
    assert s["identification"]["mass_source"] == "configuration"
    assert s["identification"]["b_max_n"] == pytest.approx(G_M_S2 * 0.4 * 0.144 + 0.25, abs=1e-9)
    assert not any(e["text"].startswith("warning: estimator saturated") for e in s["estimator_events"])
    assert abs(s["bhat_final_n"] - b_eff) < 0.1 * b_eff, (s["bhat_final_n"], b_eff)


def test_identifier_cancels_a_constant_disturbance_and_refuses_a_long_cable():
    M, m, d, b, g = 1.442, 0.2, 0.7, 0.3, G_M_S2
    ident = LoadIdentifier(0.5, 0.144, M, g, 0.25, 0.4)
    for k in range(200):  # airborne, load on the floor, cable slack; the vehicle accelerating
        a = 0.5 * math.sin(0.1 * k)
        ident.add_before(k * 0.01, 0.05 if k == 0 else 0.5, True, 0.4, M * g - b + M * a, a)
    for k in range(300):
        a, al = 0.2 * math.cos(0.07 * k), 0.1 * math.sin(0.05 * k)
        ident.add_after(d, (M + m) * g - b + M * a + 0.144 * al, a, al)
    r = ident.result()
    assert r.cable_length_m == pytest.approx(d, abs=1e-12)
    assert r.load_mass_kg == pytest.approx(m, rel=1e-9)
    assert r.mass_source == "thrust"
    assert r.refusal is not None and "cable length 0.700 m" in r.refusal and "load mass 0.200 kg" in r.refusal
    hanging = LoadIdentifier(0.5, 0.144, M, g)
    hanging.add_after(0.52, (M + m) * g, 0.0, 0.0)
    h = hanging.result()
    assert h.mass_source == "configuration" and h.load_mass_kg == 0.144 and h.refusal is None
    assert "not measured" in h.describe()


def test_hanging_start_refuses_as_soon_as_the_identification_is_decided():
    # hanging start, the plant's cable 30 % longer than configured (tolerance 25 %): refused
    # when the load has settled (within settle_max_s of SETTLE), not after a 10 s hold
    sc = _plant("paper-circle", 0.65, 0.144)
    s = run_scenario(sc, duration_s=40.0).summary
    assert not s["completed"] and s["final_phase"] == Phase.DONE.value, (s["final_phase"], s["failsafe"])
    assert s["failsafe"].startswith("hand-over refused: identification out of tolerance: cable length")
    ph = s["phases"]
    names = [p["phase"] for p in ph]
    assert names[:3] == [Phase.PREFLIGHT.value, Phase.SETTLE.value, Phase.FAILSAFE_LAND.value], names
    assert Phase.HOLD.value not in names and Phase.HANDOVER.value not in names
    settle_s = ph[2]["t_s"] - ph[1]["t_s"]
    params = PhaseParams()
    assert params.settle_s <= settle_s <= params.settle_max_s + 0.01, settle_s
    m = re.search(r"identified cable ([0-9.]+) m, load mass ([0-9.]+) kg", s["failsafe"])
    assert m, s["failsafe"]
    assert abs(float(m.group(1)) - 0.65) <= CABLE_TOL_M and float(m.group(2)) == pytest.approx(0.144, abs=5e-4)
    # Monte Carlo counts it as a refusal before hand-over, reason with the identified values
    ok, cls, why = judge(s, 0.02, 10.0)
    assert (ok, cls) == (False, "refused before hand-over") and "identified cable" in why and "(in settle)" in why


def test_the_recent_weight_is_the_last_second_of_settle_only():
    """The hand-over's b comes from the last second of SETTLE (its first moments, in a hanging
    start, are flown by the autopilot's hold): earlier samples leave the window, untimed ones
    never enter it, and the whole SETTLE's mean keeps them all."""
    ident = LoadIdentifier(0.5, 0.2, 1.4, G_M_S2)
    w0, n0 = ident.recent_weight_n()
    assert math.isnan(w0) and n0 == 0
    for k in range(250):  # 1 s at 250 Hz of a thrust 2 N too high (not flown by this code)
        ident.add_after(0.5, 1.6 * G_M_S2 + 2.0, 0.0, 0.0, t_s=k * 0.004)
    for k in range(250, 750):  # then 2 s of the vehicle's own hover
        ident.add_after(0.5, 1.6 * G_M_S2 - 0.4, 0.0, 0.0, t_s=k * 0.004)
    w, n = ident.recent_weight_n()
    assert n in (250, 251) and w == pytest.approx(1.6 * G_M_S2 - 0.4)
    assert ident.mean_weight_after_n() == pytest.approx(1.6 * G_M_S2 - 0.4 + 2.4 / 3.0)
    ident.add_after(0.5, 0.0, 0.0, 0.0)  # untimed: in the SETTLE mean, not the window
    assert ident.recent_weight_n()[1] == n


def test_a_load_weighed_on_a_vehicle_lighter_than_configured_says_what_its_mass_is_relative_to():
    # the vehicle 20 % lighter than configured: the hover check's k (1.25) makes the thrust model
    # right for the configured mass, and the load is weighed in the same units, 1.25 x its own
    # (what the law flies with the configured vehicle mass); the text says so
    sc = load_scenario("bench", {"vehicle": {"mass_kg": 0.8 * 1.442}})
    s = run_scenario(sc).summary
    assert s["completed"], s["failsafe"]
    ident = s["identification"]
    assert ident["load_mass_kg"] == pytest.approx(0.144 / 0.8, rel=0.05)
    assert ident["thrust_scale"] == pytest.approx(1.25, rel=0.03)
    assert re.search(r"load mass 0\.1[78]\d kg from the thrust \(configured 0\.144 kg, \+2\d\.\d %\) \(weighed against the "
                     r"vehicle's configured 1\.442 kg with the hover check's k = 1\.2\d\d: if the vehicle's own mass, not "
                     r"its thrust curve, is off, the load's is off by the same factor\)", ident["text"]), ident["text"]
    # a vehicle as configured: no such note
    s0 = run_scenario(load_scenario("bench")).summary
    assert "weighed against" not in s0["identification"]["text"], s0["identification"]["text"]
