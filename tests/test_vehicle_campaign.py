"""The campaign over vehicles (sim.scenarios.vehicle_campaign): its draws change the plant as
labs' vehicles differ, every controller flies the same draws, and each run's outcome is one
of success, safe refusal, failure or unsafe."""

import json
import math

import numpy as np
import pytest
from helpers import run_cli

from sim.scenarios import vehicle_campaign as vc
from sim.scenarios.loader import MC_VEHICLE_RANGES, load_scenario, parse_range, parse_range_flag
from sim.scenarios.montecarlo import apply_values, draw, resolve_ranges

SHORT_HOVER = """
[scenario]
initial = "hanging"
load_start_m = [0.0, 0.0, 1.5]
[mission]
start = "hanging"
[mission.reference]
kind = "hold"
position_m = [0.0, 0.0, 1.5]
duration_s = 3.0
"""


def test_absolute_ranges_draw_the_values_themselves():
    r = parse_range("mocap.latency_s", "=0.005:0.03")
    assert (r.lo, r.hi, r.factor, r.absolute, r.text) == (0.005, 0.03, False, True, "=0.005:0.03")
    sc = load_scenario("bench")
    vals = [draw(sc, np.random.default_rng(s), [r])[1]["mocap.latency_s"] for s in range(200)]
    assert 0.005 <= min(vals) < 0.007 and 0.028 < max(vals) <= 0.03  # not offsets of the plant's 6.5 ms
    with pytest.raises(ValueError, match="is not"):
        parse_range("mocap.latency_s", "=0.005")


def test_scale_keys_scale_the_plants_own_rate_gains_and_motor_time_constants():
    sc = load_scenario("bench")
    rl, ro = sc.sim.rate_loop, sc.sim.rotors
    out = apply_values(sc, {"rate_loop.gain_scale": 0.6, "rotors.tau_scale": 2.4})
    for name in ("p", "i", "d", "ff"):
        assert getattr(out.sim.rate_loop, name) == pytest.approx(tuple(0.6 * x for x in getattr(rl, name)))
    assert out.sim.rate_loop.int_lim == rl.int_lim and out.sim.rate_loop.rate_hz == rl.rate_hz
    assert (out.sim.rotors.tau_up_s, out.sim.rotors.tau_down_s) == pytest.approx((2.4 * ro.tau_up_s, 2.4 * ro.tau_down_s))
    assert out.flight == sc.flight  # the flight code keeps its configuration
    # a thrust curve off: the motors make 1.15x, the flight code keeps the configured curve
    from sim.scenarios.runner import flight_config_for

    off = apply_values(sc, {"rotors.thrust_curve_scale": 1.15})
    assert off.sim.rotors.thrust_max_n == pytest.approx(1.15 * ro.thrust_max_n)
    assert flight_config_for(off).thrust_model.thrust_max_n == pytest.approx(flight_config_for(sc).thrust_model.thrust_max_n)
    # the reference of a scale is the plant itself: x1 changes nothing
    assert apply_values(sc, {"rate_loop.gain_scale": 1.0}).sim == sc.sim


def test_a_drawn_load_occlusion_falls_in_the_tracking():
    sc = load_scenario("bench")
    rs = [parse_range("mocap.load_occlusion_s", "0.2:0.5")]
    for seed in range(20):
        out, d = draw(sc, np.random.default_rng(seed), rs)
        (occ,) = out.sim.mocap.occlusions
        assert occ.role == "load" and occ.t_end_s - occ.t_start_s == pytest.approx(d["mocap.load_occlusion_s"])
        assert 11.0 <= occ.t_start_s and occ.t_end_s <= 11.0 + sc.mission.track_duration_s + 1e-9
    out, _ = draw(sc, np.random.default_rng(0), [parse_range("mocap.load_occlusion_s", "0:0")])
    assert out.sim.mocap.occlusions == ()


def test_the_vehicle_ranges_make_plants_at_both_ends():
    rs = vc.vehicle_ranges()
    assert {r.key for r in rs} == {k for k, _ in MC_VEHICLE_RANGES}
    for name in ("liftoff", "bench", "paper-circle"):
        resolve_ranges(load_scenario(name), rs)  # raises when an end is not a plant
    over = vc.vehicle_ranges([parse_range_flag("rotors.tau_scale=x1:1")])
    assert next(r for r in over if r.key == "rotors.tau_scale").text == "x1:1"


def _run(i, **kw):
    base = {"run": i, "success": False, "completed": False, "failure_class": None, "crash": False,
            "bounds_violation": None, "rms_err_m": None, "max_swing_deg": None, "failure_reason": "x", "drawn": {}}
    base.update(kw)
    return base


def test_outcomes_separate_refusals_failures_and_unsafe_runs():
    assert vc.outcome(_run(0, success=True, completed=True)) == vc.SUCCESS
    assert vc.outcome(_run(0, failure_class="refused before hand-over")) == vc.REFUSAL
    assert vc.outcome(_run(0, failure_class="failsafe")) == vc.FAILURE
    assert vc.outcome(_run(0, failure_class="bounds")) == vc.FAILURE  # left its bounds and said so
    assert vc.outcome(_run(0, completed=True, failure_class="rms")) == vc.FAILURE
    assert vc.outcome(_run(0, failure_class="crash", crash=True)) == vc.UNSAFE
    assert vc.outcome(_run(0, completed=True, failure_class="floor contact")) == vc.UNSAFE
    assert vc.outcome(_run(0, completed=True, failure_class="swing")) == vc.UNSAFE  # COMPLETED outside its bounds
    assert vc.outcome(_run(0, completed=True, failure_class="rms", bounds_violation="error 0.2 m")) == vc.UNSAFE


def test_the_verdict_needs_success_no_unsafe_run_and_three_times_the_shaped_baseline():
    def mc(rms, n=100, **bad):
        runs = [_run(i, success=True, completed=True, rms_err_m=rms) for i in range(n)]
        for i, kw in bad.items():
            runs[int(i[1:])] = _run(int(i[1:]), **kw)
        return {"per_run": runs, "wall_time_s": 1.0}

    s = vc.summarize("bench", {"slung": mc(0.002), "shaped": mc(0.007)})
    assert s["ok"] and s["ratio_shaped_to_law"] == pytest.approx(3.5)
    s = vc.summarize("bench", {"slung": mc(0.003), "shaped": mc(0.007)})
    assert not s["ok"] and "2.33x" in s["verdict"]
    s = vc.summarize("bench", {"slung": mc(0.002, r3=dict(failure_class="failsafe"), r4=dict(failure_class="failsafe")),
                               "shaped": mc(0.007)})
    assert not s["ok"] and "success 98.0%" in s["verdict"]
    s = vc.summarize("bench", {"slung": mc(0.002, r3=dict(failure_class="crash", crash=True)), "shaped": mc(0.007)})
    assert not s["ok"] and "1 unsafe" in s["verdict"] and s["controllers"]["slung"]["counts"][vc.UNSAFE] == 1
    alone = vc.summarize("bench", {"slung": mc(0.002)})
    assert math.isnan(alone["ratio_shaped_to_law"])
    # the law alone: judged on what was flown, and saying the comparison was not made
    assert alone["ok"] and not alone["compared_to_shaped"] and "shaped baseline not flown" in alone["verdict"]
    last = vc.report_lines({"runs": 100, "seed": 0, "ranges": [], "scenarios": [alone], "ok": alone["ok"]})[-1]
    assert last.startswith("verdict: ok (") and "was not compared with it" in last and "3x below" not in last
    assert vc.summarize("bench", {"shaped": mc(0.007)})["verdict"] == "the law was not flown"
    both = vc.report_lines({"runs": 100, "seed": 0, "ranges": [], "scenarios": [s], "ok": s["ok"]})[-1]
    assert "3x below the shaped baseline's" in both


def test_the_campaign_flies_every_controller_on_the_same_draws(tmp_path):
    p = tmp_path / "short.toml"
    p.write_text(SHORT_HOVER)
    out = tmp_path / "vc.json"
    r = run_cli("montecarlo", str(p), "--vehicles", "--runs", "2", "--controllers", "slung,shaped", "--no-progress",
                "--range", "mocap.load_occlusion_s=0:0", "--json", str(out), timeout_s=120)
    assert r.returncode in (0, 1), r.stderr
    assert "campaign over vehicles: 2 runs" in r.stdout and "shaped / law median rms" in r.stdout
    s = json.loads(out.read_text())
    (sc,) = s["scenarios"]
    law, shaped = (sc["montecarlo"][c]["per_run"] for c in ("slung", "shaped"))
    assert [x["drawn"] for x in law] == [x["drawn"] for x in shaped]  # the same vehicles
    assert law[0]["drawn"] != law[1]["drawn"]
    assert {"rate_loop.gain_scale", "rotors.tau_scale", "vehicle.mass_kg"} <= set(law[0]["drawn"])
    # several scenarios only with --vehicles
    r = run_cli("montecarlo", str(p), str(p), "--runs", "1", "--no-progress", timeout_s=60)
    assert r.returncode == 2 and "several only with --vehicles" in r.stderr
    # one option of each kind where it applies: named, not silently ignored
    r = run_cli("montecarlo", str(p), "--runs", "1", "--controllers", "baseline,shaped", "--no-progress", timeout_s=60)
    assert r.returncode == 2 and "--controllers baseline,shaped is for the campaign over vehicles" in r.stderr
    r = run_cli("montecarlo", str(p), "--vehicles", "--runs", "1", "--controller", "baseline", "--no-progress",
                timeout_s=60)
    assert r.returncode == 2 and "use --controllers baseline" in r.stderr


def test_the_campaign_identifies_a_hanging_starts_rate_loop():
    """The campaign flies every scenario with CAMPAIGN_FLIGHT: a hanging start (paper-circle)
    identifies the drawn vehicle's rate loop in SETTLE and hands over on the law fitted to it;
    the scenario itself keeps the configured values unless it says otherwise."""
    from sim.scenarios.loader import load_scenario
    from sim.scenarios.runner import flight_config_for, run_scenario
    from sim.scenarios.vehicle_campaign import CAMPAIGN_FLIGHT

    assert not flight_config_for(load_scenario("paper-circle")).identify_inner_loop_hanging
    sc = load_scenario("paper-circle", CAMPAIGN_FLIGHT)
    assert flight_config_for(sc).identify_inner_loop_hanging
    s = run_scenario(sc, duration_s=8.0).summary
    il = s["inner_loop"]
    assert il["identified"] and il["law"]["ok"] and il["refusal"] is None, il.get("text")
    handover = next(p["t_s"] for p in s["phases"] if p["phase"] == "handover")
    assert handover > il["t_start_s"]  # the hand-over waited for the fit
