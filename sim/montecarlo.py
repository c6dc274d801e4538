"""Monte Carlo robustness runs: one scenario, N random plants the flight code does not know.

Each run draws (uniformly, independently, from ``numpy.random.default_rng(seed + i)``):

=========================  =============================  =====================================
quantity                   range                          the flight code assumes
=========================  =============================  =====================================
load mass m                [0.124, 0.164] kg              0.144 kg (weighed to +-20 g)
vehicle mass M             nominal x [0.99, 1.01]         1.442 kg (weighed to +-1 %)
cable length d             [0.48, 0.52] m                 0.50 m (measured to +-2 cm)
thrust disturbance b       [-0.2, 0.2] N                  estimated (b_max = 0.25 N)
mean wind                  [0, 1.0] m/s, random heading   not known
gust rms                   [0, 0.3] m/s                   not known
mocap position noise       [0.1, 0.5] mm                  its own sigma from the nominal
mocap latency              [4, 12] ms                     compensated by prediction
initial swing              [0, 15] deg (hanging starts)   not known
=========================  =============================  =====================================

Every mass error is a thrust disturbance too (``-g dM``, ``-g dm``): the ranges keep the
worst total (0.2 + 0.196 + 0.14 = 0.54 N) inside what the estimator's projection allows
(``b_max + eps = 0.55 N``); wider mass ranges need a larger ``b_max``.

A run *succeeds* when the mission completes (no failsafe, no crash); the summary gives the
success rate, percentiles of the tracking rms / max error, swing and |b_hat - b|, and the
failsafe reasons. Runs are independent single-vehicle simulations: the per-run cost is the
flight code itself (estimator, phase machine and controller in Python at 250 Hz), not the
physics (numba, a few per cent of the wall time), so the batch simulator would not speed
this up; ``jobs > 1`` runs them in worker processes instead.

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

from app.commands.common import percentiles
from sim.scenarios import Scenario, load_scenario

RANGES = {
    "load_mass_kg": (0.124, 0.164),
    "vehicle_mass_scale": (0.99, 1.01),
    "cable_length_m": (0.48, 0.52),
    "thrust_bias_n": (-0.2, 0.2),
    "wind_speed_m_s": (0.0, 1.0),
    "gust_sigma_m_s": (0.0, 0.3),
    "mocap_noise_m": (0.0001, 0.0005),
    "mocap_latency_s": (0.004, 0.012),
    "initial_swing_deg": (0.0, 15.0),
}


def draw(scenario: Scenario, rng: np.random.Generator) -> tuple[Scenario, dict]:
    """A randomised copy of ``scenario`` (the true plant only) and the drawn values."""
    u = {k: float(rng.uniform(*r)) for k, r in RANGES.items()}
    heading = float(rng.uniform(0.0, 2.0 * math.pi))
    sp = scenario.sim
    wind = (u["wind_speed_m_s"] * math.cos(heading), u["wind_speed_m_s"] * math.sin(heading), 0.0)
    sim = dataclasses.replace(
        sp,
        vehicle=dataclasses.replace(sp.vehicle, mass_kg=sp.vehicle.mass_kg * u["vehicle_mass_scale"]),
        load=dataclasses.replace(sp.load, mass_kg=u["load_mass_kg"], cable_length_m=u["cable_length_m"]),
        disturbance=dataclasses.replace(sp.disturbance, thrust_bias_n=u["thrust_bias_n"]),
        wind=dataclasses.replace(sp.wind, mean_m_s=wind, gust_sigma_m_s=u["gust_sigma_m_s"]),
        mocap=dataclasses.replace(sp.mocap, pos_noise_m=u["mocap_noise_m"], latency_s=u["mocap_latency_s"]),
    )
    swing = u["initial_swing_deg"] if scenario.initial == "hanging" else 0.0
    drawn = dict(u, wind_heading_rad=heading, initial_swing_deg=swing)
    return dataclasses.replace(scenario, sim=sim, initial_swing_deg=swing), drawn


def _one(args):
    from sim.closed_loop import run_scenario

    sc, controller, seed, i, duration_s = args
    rng = np.random.default_rng(seed + i)
    sc_i, drawn = draw(sc, rng)
    try:
        s = run_scenario(sc_i, controller, seed=seed + i, duration_s=duration_s).summary
    except ValueError as e:  # e.g. an initial condition the drawn plant cannot take
        s = {"completed": False, "failsafe": f"run refused: {e}", "crash": False}
    s.pop("events", None)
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


def _map_on_cluster(address: str, tasks: list, on_result) -> None:
    """Run ``_one`` over ``tasks`` on the Dask scheduler at ``address``; ``on_result`` sees each
    summary as it finishes (any order)."""
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise ValueError("cluster: needs Dask distributed (pip install 'slung[cluster]')") from None
    try:
        client = Client(address, timeout=CLUSTER_CONNECT_TIMEOUT_S)
    except (OSError, TimeoutError) as e:
        raise ValueError(f"cluster: no Dask scheduler answers at {address!r} within "
                         f"{CLUSTER_CONNECT_TIMEOUT_S:g} s ({type(e).__name__}: {e})") from None
    try:
        if not client.scheduler_info().get("workers"):
            client.wait_for_workers(1, timeout=CLUSTER_CONNECT_TIMEOUT_S)
        futures = client.map(_one, tasks, pure=False)
        for fut in as_completed(futures):
            on_result(fut.result())
    except TimeoutError:
        raise ValueError(f"cluster: the scheduler at {address!r} has no worker") from None
    finally:
        client.close()


def run_montecarlo(name: str, runs: int, controller: str = "slung", seed: int = 0, jobs: int = 1,
                   duration_s: float | None = None, progress: bool = True, cluster: str | None = None) -> dict:
    """N randomised runs of scenario ``name``; returns the summary (see module docstring).

    ``cluster``: a Dask scheduler address (``tcp://HOST:PORT``) to run on instead of local
    processes (``jobs`` is then ignored)."""
    if runs < 1:
        raise ValueError(f"runs must be >= 1, got {runs}")
    if jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs}")
    if cluster is not None:
        _check_cluster_address(cluster)
    sc = load_scenario(name)  # validate before starting workers; the task carries it
    tasks = [(sc, controller, seed, i, duration_s) for i in range(runs)]
    bar = _Bar(runs) if progress else None
    results = []
    wall0 = time.perf_counter()

    def collect(summaries) -> None:
        for r in summaries:
            results.append(r)
            if bar:
                bar.update(len(results), sum(x["completed"] for x in results))

    if cluster is not None:
        _map_on_cluster(cluster, tasks, lambda r: collect([r]))
        results.sort(key=lambda r: r["run"])
    elif jobs == 1:
        collect(map(_one, tasks))
    else:
        with ProcessPoolExecutor(max_workers=jobs) as ex:
            collect(ex.map(_one, tasks))
    out = summarize_runs(name, controller, seed, results, time.perf_counter() - wall0)
    out["cluster"] = cluster
    return out


def summarize_runs(name, controller, seed, results, wall_s) -> dict:
    ok = [r for r in results if r.get("completed")]

    def pct(key, rs, qs=(50, 90, 99)):
        vals = [r[key] for r in rs if r.get(key) is not None and math.isfinite(r[key])]
        return percentiles(vals, qs) if vals else None

    bh = [abs(r["bhat_final_n"] - r["b_effective_n"]) for r in ok if r.get("bhat_final_n") is not None]
    reasons: dict[str, int] = {}
    for r in results:
        if not r.get("completed"):
            why = r.get("failsafe") or ("crash" if r.get("crash") else f"ended in {r.get('final_phase')}")
            key = why.split(":")[0]
            reasons[key] = reasons.get(key, 0) + 1
    return {
        "scenario": name,
        "controller": controller,
        "seed": seed,
        "runs": len(results),
        "success_rate": len(ok) / len(results),
        "ranges": {k: list(v) for k, v in RANGES.items()},
        "rms_err_m": pct("rms_err_m", ok),
        "max_err_m": pct("max_err_m", ok),
        "max_swing_deg": pct("max_swing_deg", ok),
        # |b_hat - b_eff|, b_eff = b + g (nominal - true total mass): what b_hat should reach
        "bhat_abs_err_n": percentiles(bh, (50, 90, 99)) if bh else None,
        "slack_events_total": int(sum(r.get("slack_events") or 0 for r in results)),
        "failures": reasons,
        "wall_time_s": wall_s,
        "per_run": [{k: r.get(k) for k in ("run", "completed", "rms_err_m", "max_err_m", "max_swing_deg", "bhat_final_n",
                                           "b_true_n", "b_effective_n", "failsafe", "drawn")} for r in results],
    }
