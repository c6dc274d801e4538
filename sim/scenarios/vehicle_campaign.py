"""The campaign over vehicles: the flight code against the vehicles and set-ups labs have.

``slung montecarlo --vehicles liftoff bench paper-circle`` draws, for each run, a vehicle that
differs from the configured one as labs' vehicles do (:data:`sim.scenarios.loader.MC_VEHICLE_RANGES`:
rate-loop gains x0.5-1.5, motor time constants x0.5-2.5, mocap latency 5-30 ms and rate
100-300 Hz, vehicle mass and thrust curve +-15 % against the configuration, vehicle drag
0.05-1.0 N s/m, gyro noise up to 0.01 rad/s, one load occlusion of up to 0.5 s), and flies
the same draws (run ``i`` of every controller uses seed ``seed + i``) with the slung-load law
and with the two baselines (``baseline``: the load-unaware PX4 cascade; ``shaped``: that
cascade with a ZV shaper and the cable feed-forward). ``--range KEY=...`` replaces a range.

Every scenario is flown with :data:`CAMPAIGN_FLIGHT` over its ``[flight]`` table: a hanging start
(``paper-circle``) identifies the drawn vehicle's rate loop in its SETTLE hold, as a floor start
does on take-off.

Each run's outcome is one of:

* **success**: completed, rms load error and swing within the campaign's bounds (2 cm, 10 deg),
  no load touchdown between lift-off and set-down;
* **safe refusal**: the flight code stopped before it flew the law with the load (pre-flight,
  take-off, lift-off, settle, hand-over: a refusal with its reason) and the vehicle is safe
  (no crash);
* **failure**: after the hand-over, a failsafe (hold, land), a run that did not complete, a
  flight that left its own stated bounds and said so, or a completed flight whose rms error
  is above the campaign's bound (within the flight's own bounds: not unsafe);
* **unsafe**: a crash, the load touching the floor before its set-down, or a flight that
  reported COMPLETED while outside its stated bounds (the swing bound, or the flight's own
  ``bounds_violation``).

The verdict per scenario: success >= 99 %, no unsafe outcome, and the law's median rms error
(over its completed runs) at least 3x below the shaped baseline's.
"""

from __future__ import annotations

import math
from collections import Counter

from sim.scenarios.loader import MC_VEHICLE_RANGES, parse_range

#: Outcomes, in report order.
SUCCESS, REFUSAL, FAILURE, UNSAFE = "success", "safe refusal", "failure", "unsafe"
OUTCOMES = (SUCCESS, REFUSAL, FAILURE, UNSAFE)
#: The campaign's verdict: at least this success fraction ...
MIN_SUCCESS = 0.99
#: ... and the shaped baseline's median rms error at least this many times the law's.
MIN_RATIO_TO_SHAPED = 3.0
#: What the campaign sets in every scenario's ``[flight]``: a hanging start identifies its rate
#: loop in SETTLE (``identify_inner_loop_hanging``), as a floor start does on take-off, since the
#: vehicle is drawn unknown (off, the paper circle flew 14/20 instead of 19/20 on the same draws:
#: the soft rate loops oscillated at 1.6 Hz on the configured attitude gain).
CAMPAIGN_FLIGHT = {"flight": {"identify_inner_loop_hanging": True}}
#: The controllers flown on the same draws: the law first, the baselines after.
CONTROLLERS = ("slung", "baseline", "shaped")


def vehicle_ranges(overrides=()) -> tuple:
    """:data:`MC_VEHICLE_RANGES` as ranges, ``overrides`` (MonteCarloRange) replacing them key by key."""
    table = {k: parse_range(k, v, "vehicle range") for k, v in MC_VEHICLE_RANGES}
    for r in overrides:
        table[r.key] = r
    return tuple(table[k] for k in sorted(table))


def outcome(run: dict) -> str:
    """One run's outcome (module docstring) from its Monte Carlo record (``success``,
    ``failure_class``, ``completed``, ``crash``, ``bounds_violation``)."""
    if run.get("success"):
        return SUCCESS
    cls = run.get("failure_class")
    if run.get("crash") or cls in ("crash", "floor contact"):
        return UNSAFE
    if run.get("completed") and (cls == "swing" or run.get("bounds_violation")):
        return UNSAFE
    if cls in ("refused before hand-over", "run refused"):
        return REFUSAL
    return FAILURE


def _median(vals) -> float:
    v = sorted(x for x in vals if x is not None and math.isfinite(x))
    if not v:
        return math.nan
    n = len(v)
    return v[n // 2] if n % 2 else 0.5 * (v[n // 2 - 1] + v[n // 2])


def summarize(scenario: str, by_controller: dict) -> dict:
    """The figures of one scenario: ``by_controller`` maps a controller to its Monte Carlo
    summary (:func:`sim.scenarios.montecarlo.run_montecarlo`, with ``per_run``)."""
    out = {"scenario": scenario, "controllers": {}}
    for c, s in by_controller.items():
        runs = s["per_run"]
        counts = {o: 0 for o in OUTCOMES}
        listed = {o: [] for o in OUTCOMES if o != SUCCESS}
        for r in runs:
            o = outcome(r)
            counts[o] += 1
            if o != SUCCESS:
                listed[o].append({"run": r["run"], "reason": r.get("failure_reason"), "drawn": r.get("drawn")})
        done = [r for r in runs if r.get("completed")]
        out["controllers"][c] = {
            "runs": len(runs), "counts": counts, "success_rate": counts[SUCCESS] / max(len(runs), 1),
            "median_rms_m": _median(r.get("rms_err_m") for r in done),
            "median_max_swing_deg": _median(r.get("max_swing_deg") for r in done),
            "completed": len(done), "not_success": listed, "wall_time_s": s.get("wall_time_s"),
        }
    law = out["controllers"].get("slung")
    shaped = out["controllers"].get("shaped")
    ratio = math.nan
    if law and shaped and law["median_rms_m"] > 0.0:
        ratio = shaped["median_rms_m"] / law["median_rms_m"]
    # the same draws flown by both and completed by both: the paired ratio of medians
    paired = math.nan
    if "slung" in by_controller and "shaped" in by_controller:
        a = {r["run"]: r for r in by_controller["slung"]["per_run"] if r.get("completed")}
        b = {r["run"]: r for r in by_controller["shaped"]["per_run"] if r.get("completed")}
        both = sorted(set(a) & set(b))
        ma, mb = _median(a[i].get("rms_err_m") for i in both), _median(b[i].get("rms_err_m") for i in both)
        if both and ma > 0.0:
            paired = mb / ma
    out["ratio_shaped_to_law"] = ratio
    out["ratio_shaped_to_law_paired"] = paired
    verdict = []
    if law:
        if law["success_rate"] < MIN_SUCCESS:
            verdict.append(f"success {law['success_rate']:.1%} < {MIN_SUCCESS:.0%}")
        if law["counts"][UNSAFE]:
            verdict.append(f"{law['counts'][UNSAFE]} unsafe")
    if law and shaped and not (ratio >= MIN_RATIO_TO_SHAPED):
        verdict.append(f"the law's median rms is {ratio:.2f}x better than the shaped baseline's "
                       f"(< {MIN_RATIO_TO_SHAPED:g}x)")
    out["compared_to_shaped"] = bool(shaped)
    out["ok"] = bool(law) and not verdict
    out["verdict"] = ("ok" if shaped else "ok (the shaped baseline not flown: the law not compared with it)") \
        if out["ok"] else "; ".join(verdict) or "the law was not flown"
    return out


def run_vehicle_campaign(scenarios, runs: int, controllers=CONTROLLERS, seed: int = 0, jobs: int = 1,
                         duration_s: float | None = None, ranges=(), progress: bool = True, cluster: str | None = None,
                         max_rms_m: float | None = None, max_swing_deg: float | None = None,
                         cluster_timeout_s: float | None = None) -> dict:
    """The campaign (module docstring) over ``scenarios``; the summary: per scenario the
    figures of :func:`summarize` and every controller's Monte Carlo summary."""
    from sim.scenarios.montecarlo import run_montecarlo

    rs = vehicle_ranges(ranges)
    bad = [c for c in controllers if c not in CONTROLLERS]
    if bad or not controllers:
        raise ValueError(f"controllers must be among {', '.join(CONTROLLERS)}, got {', '.join(controllers) or 'none'}")
    twice = sorted(c for c, n in Counter(controllers).items() if n > 1)
    if twice:
        raise ValueError(f"controllers: {', '.join(twice)} given more than once (each is flown once on the same draws): "
                         f"give each controller once, e.g. {','.join(dict.fromkeys(controllers))}")
    out = {"ranges": [{"key": r.key, "range": r.text} for r in rs], "runs": runs, "seed": seed, "scenarios": []}
    for name in scenarios:
        by = {}
        for c in controllers:
            by[c] = run_montecarlo(name, runs, c, seed, jobs, duration_s, progress=progress, cluster=cluster,
                                   cluster_timeout_s=cluster_timeout_s, overrides=CAMPAIGN_FLIGHT,
                                   ranges=rs, max_rms_m=max_rms_m, max_swing_deg=max_swing_deg)
        sc = summarize(by[controllers[0]]["scenario"], by)
        sc["montecarlo"] = by
        out["scenarios"].append(sc)
    out["ok"] = all(s["ok"] for s in out["scenarios"])
    return out


def report_lines(summary: dict) -> list[str]:
    """The campaign's report as printed."""
    lines = [f"campaign over vehicles: {summary['runs']} runs per scenario and controller, seeds "
             f"{summary['seed']}..{summary['seed'] + summary['runs'] - 1} (the same draws for every controller)",
             "  draws: " + ", ".join(f"{r['key']} {r['range']}" for r in summary["ranges"])]
    for s in summary["scenarios"]:
        lines.append(f"{s['scenario']}: {s['verdict']}")
        lines.append(f"  {'controller':10s} {'success':>8s} {'refused':>8s} {'failed':>7s} {'unsafe':>7s} "
                     f"{'median rms':>11s} {'median swing':>13s}")
        for c, f in s["controllers"].items():
            n = f["counts"]
            lines.append(f"  {c:10s} {n[SUCCESS]:>8d} {n[REFUSAL]:>8d} {n[FAILURE]:>7d} {n[UNSAFE]:>7d} "
                         f"{f['median_rms_m'] * 100:>9.2f} cm {f['median_max_swing_deg']:>9.2f} deg")
        if math.isfinite(s["ratio_shaped_to_law"]):
            lines.append(f"  shaped / law median rms: {s['ratio_shaped_to_law']:.1f}x "
                         f"(on the draws both completed: {s['ratio_shaped_to_law_paired']:.1f}x)")
        law = s["controllers"].get("slung")
        if law:
            for o in (UNSAFE, FAILURE, REFUSAL):
                for r in law["not_success"][o][:10]:
                    drawn = ", ".join(f"{k} {v:.4g}" for k, v in (r["drawn"] or {}).items())
                    lines.append(f"    law run {r['run']}: {o}: {r['reason']} [{drawn}]")
                more = len(law["not_success"][o]) - 10
                if more > 0:
                    lines.append(f"    ... {more} more {o} runs (--json has them all)")
    compared = all(s.get("compared_to_shaped", True) for s in summary["scenarios"])
    lines.append("verdict: " + ("ok" if summary["ok"] else "NOT met") + f" (success >= {MIN_SUCCESS:.0%}, no unsafe "
                 "outcome" + (f", median rms >= {MIN_RATIO_TO_SHAPED:g}x below the shaped baseline's)" if compared else
                              "; the shaped baseline was not flown, so the law's median rms was not compared with it: "
                              "add shaped to --controllers)"))
    return lines
