"""Monte Carlo robustness runs: one scenario, N random plants the flight code does not know.

The question a campaign asks is stated in the scenario's ``[montecarlo]`` table or by flags
(flags win, key by key)::

    [montecarlo]
    runs = 100
    max_rms_m = 0.02        # success: completed AND rms load error <= this [m] (default 0.02)
    max_swing_deg = 10.0    # ... AND max swing from the equilibrium direction <= this (default 10)
    [montecarlo.ranges]
    load.mass_kg = "x0.7:1.3"            # a factor of what [flight] believes (0.144 kg)
    load.cable_length_m = "x0.8:1.2"     # a factor of flight.cable_length_m
    disturbance.thrust_bias_n = "0:0.25" # an offset from what the flight code assumes (b = 0)

Each range draws its quantity uniformly, ``"xLO:HI"`` as ``reference * U(LO, HI)``, ``"LO:HI"``
as ``reference + U(LO, HI)``, ``"=LO:HI"`` as ``U(LO, HI)`` itself. The *reference* is what the flight code believes
(:func:`reference_value`): ``vehicle.mass_kg``, ``load.mass_kg``, ``load.cable_length_m``,
``vehicle.linear_drag_n_s_m`` and ``load.linear_drag_n_s_m`` are relative to ``[flight]``;
``disturbance.thrust_bias_n`` / ``drift_n_per_s``, ``wind.speed_m_s`` (horizontal mean wind,
heading uniform), ``wind.gust_sigma_m_s`` and ``scenario.initial_swing_deg`` to 0 (the flight
code assumes none); ``flight.thrust_scale`` (the flight code's thrust curve drawn wrong: a
factor on the curve it is told, the plant unchanged) to ``[flight]``'s; any other plant scalar
(``mocap.latency_s`` ...) to the scenario's plant value. Group factors on the plant's own values
(reference 1): ``rate_loop.gain_scale`` (P, I, D and FF of every rate-loop axis),
``rotors.tau_scale`` (both motor time constants) and ``rotors.thrust_curve_scale`` (the motors
make that many times the configured curve's thrust); ``mocap.load_occlusion_s`` adds one
occlusion of the load of that length, starting at a time drawn over the mission's tracking
(``mocap.load_occlusion_start_s`` in the drawn values). The campaign over vehicles
(:mod:`sim.scenarios.vehicle_campaign`) draws these. Without ranges a campaign draws :data:`sim.scenarios.loader.MC_DEFAULT_RANGES` (mass +-30 %,
cable +-20 %, b in [0, 0.25] N). Quantities not drawn keep the scenario's plant values.

Run ``i`` draws from ``numpy.random.default_rng(seed + i)``, the ranges in key order, so a run
depends on its seed only. A run *succeeds* when the mission completes (no failsafe, no crash), the
load never touches the floor again between its lift-off and its set-down
(``load_touchdowns_before_setdown`` of the summary, from the simulator's contact events) and
its rms and swing are within the bounds; every other run is listed in ``failure_list``
with its reason and its drawn values, classified as ``refused before hand-over`` (the flight
code stopped in preflight, take-off, lift-off, settle or hand-over, before it flew the law:
its reason says why), ``watchdog`` (the health watchdog held, then landed: the swing, the load
error or an oscillation past its bound, :mod:`app.core.health`), ``failsafe`` / ``crash`` /
``incomplete`` after hand-over, ``bounds`` (the flight left a stated bound without a failsafe,
e.g. a short excursion, ``bounds_violation``: not completed), ``rms`` or
``swing`` (completed outside the bounds), ``floor contact`` (completed, but the load touched
the floor before its set-down) or ``run refused`` (the drawn plant cannot be set up).
The summary gives the success rate, the percentiles of the tracking rms / max error, swing and
|b_hat - b| over the completed runs, and the failure counts by class. Runs are independent
single-vehicle simulations: the per-run cost is the flight code itself (estimator, phase
machine and controller in Python at 250 Hz), not the physics (numba, a few per cent of the
wall time), so the batch simulator would not speed this up; ``jobs > 1`` runs them in worker
processes instead.

Beyond one machine, ``cluster="tcp://HOST:8786"`` sends the runs to an existing Dask
``distributed`` scheduler (``dask scheduler`` on one machine, ``dask worker tcp://HOST:8786`` on
each of the others, every one with this project installed at the same version). A run depends
on its seed only and the scenario travels with the task (a scenario file need not exist on the
workers), so a cluster campaign gives the runs of a local one bit for bit, in run order; only
``wall_time_s`` and the new ``cluster`` field differ.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from app.core.bare_flight import BARE_CONTROLLER
from app.core.flight_config import Controller
from app.core.mission import Start
from app.core.validation import check_number
from app.plumbing.stats import percentiles
from app.core.phases import Phase
from sim.scenarios.loader import (
    MC_DEFAULT_RANGES, MC_MAX_RMS_M, MC_MAX_SWING_DEG, Initial, MonteCarloRange, Scenario, load_scenario, parse_range,
)

#: plant quantity -> the [flight] field the flight code believes it to be
FLIGHT_REFERENCE = {
    "vehicle.mass_kg": "vehicle_mass_kg",
    "load.mass_kg": "load_mass_kg",
    "load.cable_length_m": "cable_length_m",
    "vehicle.linear_drag_n_s_m": "vehicle_drag_n_s_m",
    "load.linear_drag_n_s_m": "load_drag_n_s_m",
}
#: the flight code's own beliefs drawn wrong on purpose (applied to ``[flight]``, not the plant):
#: ``flight.thrust_scale``, a factor on the thrust curve it flies (a thrust stand's calibration
#: off by that much; the rotors' curve, ``rotors.thrust_max_n``, is what an identified model
#: measures, so drawing it changes the flight code's model with the plant's)
FLIGHT_SELF = {"flight.thrust_scale"}
#: quantities the flight code assumes to be zero (it estimates b, it does not know the wind)
ZERO_REFERENCE = {"disturbance.thrust_bias_n", "disturbance.drift_n_per_s", "wind.speed_m_s", "wind.gust_sigma_m_s",
                  "scenario.initial_swing_deg", "mocap.load_occlusion_s"}
#: factors on a group of the plant's own values (reference 1: the scenario's plant)
SCALE_KEYS = {"rate_loop.gain_scale": ("rate_loop", ("p", "i", "d", "ff")),
              "rotors.tau_scale": ("rotors", ("tau_up_s", "tau_down_s"))}
#: When the drawn load occlusion starts [s]: uniform over the mission's tracking, which starts
#: about this long after the run does (take-off, lift-off, settle and hand-over from the floor;
#: settle and hand-over when hanging).
OCCLUSION_TRACK_START_S = {Start.FLOOR: 11.0, Start.HANGING: 3.0}
#: phases before the flight code flies the law with the load: a stop there is a refusal
PRE_HANDOVER = {p.value for p in (Phase.PREFLIGHT, Phase.TAKEOFF, Phase.LIFTOFF, Phase.SETTLE, Phase.HANDOVER)}


def reference_value(scenario: Scenario, key: str) -> tuple[float, str]:
    """(value, where it comes from) that range ``key`` is relative to."""
    if key in FLIGHT_REFERENCE:
        f = FLIGHT_REFERENCE[key]
        return float(getattr(scenario.flight, f)), f"flight.{f}"
    if key in ZERO_REFERENCE:
        return 0.0, "assumed 0 by the flight code"
    if key in SCALE_KEYS:
        sec, names = SCALE_KEYS[key]
        return 1.0, f"the plant's {sec} {'/'.join(names)}"
    if key == "rotors.thrust_curve_scale":
        return 1.0, "the configured thrust curve"
    if key in FLIGHT_SELF:
        f = key.split(".", 1)[1]
        return float(getattr(scenario.flight, f)), key
    sec, name = key.split(".", 1)
    return float(getattr(getattr(scenario.sim, sec), name)), f"plant {key}"


def resolve_ranges(scenario: Scenario, ranges=None) -> tuple[MonteCarloRange, ...]:
    """The campaign's ranges: the scenario's ``[montecarlo.ranges]`` with ``ranges`` (flags)
    replacing them key by key; :data:`MC_DEFAULT_RANGES` when neither gives any. A factor
    range on a zero reference is refused (it could only draw 0)."""
    table = {r.key: r for r in (scenario.montecarlo.ranges if scenario.montecarlo else ())}
    for r in ranges or ():
        r = r if isinstance(r, MonteCarloRange) else parse_range(*r)
        table[r.key] = r
    bare = not scenario.sim.load.enabled
    if not table:
        table = {k: parse_range(k, v, "default range") for k, v in MC_DEFAULT_RANGES
                 if not (bare and k.startswith("load."))}  # a bare vehicle: no load to vary
    if bare and (loads := sorted(k for k in table if k.startswith("load."))):
        raise ValueError(f"range {loads[0]}: the scenario flies a bare vehicle (load.enabled = false), "
                         f"there is no load to vary")
    out = tuple(table[k] for k in sorted(table))
    for r in out:
        ref, src = reference_value(scenario, r.key)
        if r.factor and ref == 0.0 and not r.absolute:
            raise ValueError(f"range {r.key} = {r.text!r}: a factor of {src} (= 0) draws only 0; give an offset "
                             f"range \"LO:HI\"")
    # both ends must make a plant the simulator takes (a bad range fails here, not in run 37)
    for end in ("lo", "hi"):
        vals = {r.key: _value(scenario, r, getattr(r, end)) for r in out}
        try:
            apply_values(scenario, vals, heading_rad=0.0)
        except ValueError as e:
            raise ValueError(f"ranges at their {'lower' if end == 'lo' else 'upper'} ends "
                             f"({', '.join(f'{k} = {v:.6g}' for k, v in vals.items())}): {e}") from None
    return out


def _value(scenario: Scenario, r: MonteCarloRange, u: float) -> float:
    if r.absolute:
        return u
    ref, _ = reference_value(scenario, r.key)
    return ref * u if r.factor else ref + u


def apply_values(scenario: Scenario, values: dict, heading_rad: float = 0.0, occlusion_start_s: float = 0.0) -> Scenario:
    """A copy of ``scenario`` whose plant (only: the flight code keeps ``[flight]``, but for
    the thrust curve it is told) has the drawn ``values``; ValueError when they make an
    impossible plant. ``rotors.thrust_curve_scale`` v: the motors make v times the thrust of
    the curve the flight code is configured with (the plant's curve times v, the flight code's
    ``thrust_scale`` over v). A drawn
    ``mocap.load_occlusion_s`` adds one occlusion of the load from ``occlusion_start_s``."""
    from sim.physics.params import Occlusion, check_liftable

    sp = scenario.sim
    secs: dict[str, dict] = {}
    flight: dict[str, float] = {}
    swing = scenario.initial_swing_deg
    for key, v in values.items():
        sec, name = key.split(".", 1)
        if key in SCALE_KEYS:
            sub, names = SCALE_KEYS[key]
            have = getattr(sp, sub)
            for n in names:
                old = getattr(have, n)
                secs.setdefault(sub, {})[n] = tuple(float(x) * v for x in old) if isinstance(old, tuple) \
                    else float(old) * v
        elif key == "rotors.thrust_curve_scale":
            # the motors make v times the thrust of the curve the flight code is configured with
            secs.setdefault("rotors", {})["thrust_max_n"] = sp.rotors.thrust_max_n * v
            flight["thrust_scale"] = flight.get("thrust_scale", scenario.flight.thrust_scale) / v
        elif key == "mocap.load_occlusion_s":
            if v > 0.0:
                secs.setdefault("mocap", {})["occlusions"] = sp.mocap.occlusions + (
                    Occlusion("load", occlusion_start_s, occlusion_start_s + v),)
        elif key in FLIGHT_SELF:
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"{key} must be > 0, got {v:g}")
            flight[name] = v
        elif key == "wind.speed_m_s":
            secs.setdefault("wind", {})["mean_m_s"] = (v * math.cos(heading_rad), v * math.sin(heading_rad),
                                                       sp.wind.mean_m_s[2])
        elif key == "scenario.initial_swing_deg":
            swing = v if scenario.initial == Initial.HANGING else 0.0
        else:
            secs.setdefault(sec, {})[name] = v
    try:
        sim = dataclasses.replace(sp, **{sec: dataclasses.replace(getattr(sp, sec), **kw) for sec, kw in secs.items()})
    except (TypeError, ValueError) as e:
        raise ValueError(str(e)) from None
    check_liftable(sim)
    fl = dataclasses.replace(scenario.flight, **flight) if flight else scenario.flight
    return dataclasses.replace(scenario, sim=sim, flight=fl, initial_swing_deg=swing)


def draw(scenario: Scenario, rng: np.random.Generator, ranges=None) -> tuple[Scenario, dict]:
    """A randomised copy of ``scenario`` (the true plant only) and the drawn values (keyed as
    the ranges, plus ``wind.heading_rad`` when the wind speed is drawn)."""
    rs = resolve_ranges(scenario, ranges) if ranges is None or not all(isinstance(r, MonteCarloRange) for r in ranges) \
        else tuple(sorted(ranges, key=lambda r: r.key))
    vals = {r.key: _value(scenario, r, float(rng.uniform(r.lo, r.hi))) for r in rs}
    heading = float(rng.uniform(0.0, 2.0 * math.pi)) if "wind.speed_m_s" in vals else 0.0
    drawn = dict(vals)
    if "wind.speed_m_s" in vals:
        drawn["wind.heading_rad"] = heading
    t_occ = 0.0
    if "mocap.load_occlusion_s" in vals:
        t0 = OCCLUSION_TRACK_START_S.get(scenario.mission.start, 3.0)
        t_occ = t0 + float(rng.uniform(0.0, max(scenario.mission.track_duration_s - vals["mocap.load_occlusion_s"],
                                                0.0)))
        drawn["mocap.load_occlusion_start_s"] = t_occ
    return apply_values(scenario, vals, heading, t_occ), drawn


def judge(summary: dict, max_rms_m: float, max_swing_deg: float) -> tuple[bool, str | None, str | None]:
    """(success, failure class, reason) of one run's summary against the bounds."""
    if summary.get("refused_run"):
        return False, "run refused", summary["failsafe"]
    reached = [p["phase"] for p in summary.get("phases", [])]
    if not summary.get("completed"):
        why = summary.get("failsafe")
        if summary.get("crash"):
            return False, "crash", f"crash ({why or 'no failsafe'})"
        if Phase.TRACK.value not in reached and why:
            ph = summary.get("phases", [])
            at = next((i for i, p in enumerate(ph) if p.get("reason") == why), len(ph))
            last = ph[at - 1]["phase"] if 0 < at <= len(ph) else "preflight"
            return False, "refused before hand-over", f"{why} (in {last})"
        if why:  # the health watchdog's trips are a class of their own (app.core.health)
            return False, "watchdog" if why.startswith("watchdog: ") else "failsafe", why
        if summary.get("bounds_violation"):
            return False, "bounds", summary["bounds_violation"]
        return False, "incomplete", f"ended in {summary.get('final_phase')} ({summary.get('end')})"
    touchdowns = summary.get("load_touchdowns_before_setdown")
    if touchdowns:
        return False, "floor contact", f"the load touched the floor {touchdowns} times between lift-off and set-down"
    rms, swing = summary.get("rms_err_m"), summary.get("max_swing_deg")
    if rms is None or not math.isfinite(rms) or rms > max_rms_m:
        return False, "rms", f"rms load error {rms:.4f} m > {max_rms_m:g} m"
    if summary.get("has_load", True) and (swing is None or not math.isfinite(swing) or swing > max_swing_deg):
        return False, "swing", f"max swing {swing:.2f} deg > {max_swing_deg:g} deg"
    return True, None, None


def _one(args):
    from sim.scenarios.runner import run_scenario

    sc, ranges, bounds, controller, seed, i, duration_s = args
    rng = np.random.default_rng(seed + i)
    try:
        sc_i, drawn = draw(sc, rng, ranges)
    except ValueError as e:
        s = {"completed": False, "failsafe": f"run refused: {e}", "crash": False, "refused_run": True, "drawn": None}
        drawn = None
    else:
        try:
            s = run_scenario(sc_i, controller, seed=seed + i, duration_s=duration_s).summary
        except ValueError as e:  # e.g. an initial condition the drawn plant cannot take
            s = {"completed": False, "failsafe": f"run refused: {e}", "crash": False, "refused_run": True}
    s.pop("events", None)
    ok, cls, why = judge(s, *bounds)
    s["success"], s["failure_class"], s["failure_reason"] = ok, cls, why
    s["drawn"] = drawn
    s["run"] = i
    return s


class _Bar:
    """A plain stderr progress bar (no dependency)."""

    def __init__(self, total: int, stream=None, width: int = 30):
        self.total, self.width, self.t0 = total, width, time.perf_counter()
        self.stream = stream if stream is not None else sys.stderr

    def update(self, done: int, ok: int) -> None:
        frac = done / max(self.total, 1)
        fill = int(round(self.width * frac))
        el = time.perf_counter() - self.t0
        eta = el / done * (self.total - done) if done else math.nan
        self.stream.write(f"\r[{'#' * fill}{'.' * (self.width - fill)}] {done}/{self.total} ok {ok} "
                          f"elapsed {el:5.1f} s eta {eta:5.1f} s")
        self.stream.flush()
        if done == self.total:
            self.stream.write("\n")


#: How long to wait for a Dask scheduler to answer [s].
CLUSTER_CONNECT_TIMEOUT_S = 10.0


def _check_cluster_address(address: str) -> str:
    if not isinstance(address, str) or "://" not in address or not address.split("://", 1)[1]:
        raise ValueError(f"cluster: {address!r} is not a scheduler address like tcp://127.0.0.1:8786")
    return address


def _map_on_cluster(address: str, tasks: list, on_result, timeout_s: float | None = None) -> None:
    """Run ``_one`` over ``tasks`` on the Dask scheduler at ``address``; ``on_result`` sees each
    summary as it finishes (any order). ``timeout_s``: how long to wait for the scheduler and its
    first worker (None: :data:`CLUSTER_CONNECT_TIMEOUT_S`)."""
    if timeout_s is not None:
        check_number("cluster_timeout_s", timeout_s, lo=0.0)
    wait_s = CLUSTER_CONNECT_TIMEOUT_S if timeout_s is None else float(timeout_s)
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise ValueError("cluster: needs Dask distributed (pip install 'slung[cluster]')") from None
    try:
        client = Client(address, timeout=wait_s)
    except (OSError, TimeoutError) as e:
        raise ValueError(f"cluster: no Dask scheduler answers at {address!r} within "
                         f"{wait_s:g} s ({type(e).__name__}: {e})") from None
    try:
        if not client.scheduler_info().get("workers"):
            client.wait_for_workers(1, timeout=wait_s)
        futures = client.map(_one, tasks, pure=False)
        for fut in as_completed(futures):
            on_result(fut.result())
    except TimeoutError:
        raise ValueError(f"cluster: the scheduler at {address!r} has no worker") from None
    finally:
        client.close()


def run_montecarlo(name: str, runs: int | None = None, controller: str = "slung", seed: int | None = None,
                   jobs: int = 1, duration_s: float | None = None, progress: bool = True, cluster: str | None = None,
                   ranges=None, max_rms_m: float | None = None, max_swing_deg: float | None = None,
                   cluster_timeout_s: float | None = None, overrides: dict | None = None) -> dict:
    """N randomised runs of scenario ``name``; returns the summary (see module docstring).
    ``cluster_timeout_s``: how long to wait for the ``cluster`` scheduler (default 10 s);
    ``overrides``: tables merged over the scenario's (as :func:`load_scenario` takes them).

    ``runs``, ``seed``, ``max_rms_m``, ``max_swing_deg``: ``None`` takes the scenario's
    ``[montecarlo]`` value, else 20 runs, seed 0, :data:`MC_MAX_RMS_M`, :data:`MC_MAX_SWING_DEG`.
    ``ranges``: :class:`MonteCarloRange` (or ``(key, "xLO:HI")`` pairs) replacing the table's
    ranges key by key. ``cluster``: a Dask scheduler address (``tcp://HOST:PORT``) to run on
    instead of local processes (``jobs`` is then ignored)."""
    if jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs}")
    if controller not in {c.value for c in Controller}:
        raise ValueError(f"controller must be one of {', '.join(c.value for c in Controller)}, got {controller!r}")
    if cluster is not None:
        _check_cluster_address(cluster)
    sc = load_scenario(name, overrides)  # validate before starting workers; the task carries it
    from sim.scenarios.runner import check_flyable, check_sim_duration

    check_flyable(sc)  # the simulated-time limit, before any worker starts
    check_sim_duration(duration_s)
    spec = sc.montecarlo
    runs = runs if runs is not None else (spec.runs if spec and spec.runs is not None else 20)
    seed = seed if seed is not None else (spec.seed if spec and spec.seed is not None else 0)
    if runs < 1:
        raise ValueError(f"runs must be >= 1, got {runs}")
    bounds = []
    for val, attr, default, flag in ((max_rms_m, "max_rms_m", MC_MAX_RMS_M, "max-rms-m"),
                                     (max_swing_deg, "max_swing_deg", MC_MAX_SWING_DEG, "max-swing-deg")):
        v = val if val is not None else (getattr(spec, attr) if spec and getattr(spec, attr) is not None else default)
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ValueError(f"--{flag} must be a number > 0, got {v!r}")
        bounds.append(float(v))
    rs = resolve_ranges(sc, ranges)
    tasks = [(sc, rs, tuple(bounds), controller, seed, i, duration_s) for i in range(runs)]
    bar = _Bar(runs) if progress else None
    results = []
    wall0 = time.perf_counter()

    def collect(summaries) -> None:
        for r in summaries:
            results.append(r)
            if bar:
                bar.update(len(results), sum(x["success"] for x in results))

    if cluster is not None:
        _map_on_cluster(cluster, tasks, lambda r: collect([r]), cluster_timeout_s)
        results.sort(key=lambda r: r["run"])
    elif jobs == 1:
        collect(map(_one, tasks))
    else:
        with ProcessPoolExecutor(max_workers=jobs) as ex:
            collect(ex.map(_one, tasks))
    out = summarize_runs(sc, controller, seed, results, time.perf_counter() - wall0, rs, bounds)
    out["cluster"] = cluster
    return out


def summarize_runs(sc: Scenario, controller, seed, results, wall_s, ranges, bounds) -> dict:
    done = [r for r in results if r.get("completed")]
    ok = [r for r in results if r.get("success")]

    def pct(key, rs, qs=(50, 90, 99)):
        vals = [r[key] for r in rs if r.get(key) is not None and math.isfinite(r[key])]
        return percentiles(vals, qs) if vals else None

    bh = [abs(r["bhat_final_n"] - r["b_effective_n"]) for r in done if r.get("bhat_final_n") is not None]
    classes: dict[str, int] = {}
    failure_list = []
    for r in results:
        if not r.get("success"):
            classes[r["failure_class"]] = classes.get(r["failure_class"], 0) + 1
            failure_list.append({"run": r["run"], "class": r["failure_class"], "reason": r["failure_reason"],
                                 "drawn": r.get("drawn"), "rms_err_m": r.get("rms_err_m"),
                                 "max_swing_deg": r.get("max_swing_deg")})
    range_list = []
    for r in ranges:
        ref, src = reference_value(sc, r.key)
        range_list.append({"key": r.key, "range": r.text, "kind": "factor" if r.factor else "offset",
                           "reference": ref, "reference_from": src,
                           "min": _value(sc, r, r.lo), "max": _value(sc, r, r.hi)})
    return {
        "scenario": sc.name,
        "controller": controller if sc.sim.load.enabled else BARE_CONTROLLER,
        "seed": seed,
        "runs": len(results),
        "success_rate": len(ok) / len(results),
        "completed_rate": len(done) / len(results),
        "success_means": {"completed": True, "max_rms_m": bounds[0], "max_swing_deg": bounds[1]},
        "ranges": range_list,
        # percentiles over the completed runs
        "rms_err_m": pct("rms_err_m", done),
        "max_err_m": pct("max_err_m", done),
        "max_swing_deg": pct("max_swing_deg", done),
        # |b_hat - b_eff|, b_eff = b + g (nominal - true total mass): what b_hat should reach
        "bhat_abs_err_n": percentiles(bh, (50, 90, 99)) if bh else None,
        "slack_events_total": int(sum(r.get("slack_events") or 0 for r in results)),
        "failures": classes,
        "failure_list": failure_list,
        "wall_time_s": wall_s,
        "per_run": [{k: r.get(k) for k in ("run", "controller", "success", "completed", "failure_class", "failure_reason",
                                           "rms_err_m", "max_err_m", "max_swing_deg", "bhat_final_n", "b_true_n",
                                           "b_effective_n", "failsafe", "crash", "bounds_violation", "drawn")}
                    for r in results],
    }
