"""``slung benchmark sim [--json FILE] [--batch N]``: simulator speed, measured and printed.

Single run (default): 60 s of hover with the load swinging (0.3 rad initial swing, rate loop
holding zero body rates at the hover thrust) at the default physics step. It reports
``realtime_factor`` (simulated seconds per wall second, stepping in chunks of 1000 steps as
the closed-loop runner does between controller updates) and ``realtime_factor_step1`` (one
``Simulator.step()`` call per physics step from Python, as the real-time bench does: includes
the wrapper's per-call overhead).

``--batch N``: N independent vehicles (randomised initial swing) stepped together, reports
``vehicle_steps_per_s``.

Numba compilation is done (or loaded from cache) before timing and reported as ``warmup_s``.
"""

from __future__ import annotations

import argparse
import math
import os
import time

import numpy as np

from app.plumbing.measurement import start as start_measurement
from app.plumbing.measurement import write_measurement

from app.plumbing.options import UsageError, check_option


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", metavar="FILE", default=None, help="write the figures as JSON")
    parser.add_argument("--batch", metavar="N", type=int, default=None,
                        help="step N independent vehicles at once and report vehicle_steps_per_s")
    parser.add_argument("--duration", metavar="S", type=float, default=60.0,
                        help="simulated seconds (default 60)")


def _single(duration_s: float) -> dict:
    from sim.physics.params import SimParams
    from sim.physics.simulator import InitialCondition, Simulator

    p = SimParams.default()
    t0 = time.perf_counter()
    warm = Simulator(p, InitialCondition.hovering(p, swing_rad=0.3))
    warm.step(10)
    warmup = time.perf_counter() - t0
    n = int(round(duration_s / p.dt_s))

    sim = Simulator(p, InitialCondition.hovering(p, pos_m=(0.0, 0.0, 2.0), swing_rad=0.3))
    chunk = 1000
    t0 = time.perf_counter()
    done = 0
    while done < n:
        k = min(chunk, n - done)
        sim.step(k)
        done += k
    wall = time.perf_counter() - t0
    s = sim.state
    swing = math.degrees(math.acos(min(1.0, (s.vehicle_pos_m[2] - s.load_pos_m[2]) / p.load.cable_length_m)))

    sim1 = Simulator(p, InitialCondition.hovering(p, pos_m=(0.0, 0.0, 2.0), swing_rad=0.3))
    step = sim1.step
    t0 = time.perf_counter()
    for _ in range(n):
        step()
    wall1 = time.perf_counter() - t0
    return {
        "target": "sim",
        "mode": "single",
        "dt_s": p.dt_s,
        "simulated_s": n * p.dt_s,
        "wall_s": wall,
        "realtime_factor": n * p.dt_s / wall,
        "steps_per_s": n / wall,
        "wall_s_step1": wall1,
        "realtime_factor_step1": n * p.dt_s / wall1,
        "us_per_step_call": wall1 / n * 1e6,
        "warmup_s": warmup,
        "final_swing_deg": swing,
        "cable_length_error_m": abs(s.cable_length_m - p.load.cable_length_m),
        "events": len(sim.events),
        "cpu_count": os.cpu_count(),
    }


def _batch(n_vehicles: int, duration_s: float) -> dict:
    from sim.physics.batch import BatchSimulator
    from sim.physics.params import SimParams
    from sim.physics.simulator import InitialCondition

    if n_vehicles < 1:
        raise ValueError(f"--batch must be >= 1, got {n_vehicles}")
    p = SimParams.default()
    rng = np.random.default_rng(0)
    ics = [InitialCondition.hovering(p, pos_m=(0.0, 0.0, 2.0), swing_rad=float(rng.uniform(0.0, 0.4)),
                                     swing_azimuth_rad=float(rng.uniform(0, 2 * math.pi))) for _ in range(n_vehicles)]
    t0 = time.perf_counter()
    b = BatchSimulator(p, initial=ics)
    b.step(2)
    warmup = time.perf_counter() - t0
    # at least 1 s of simulated time, and about 3e6 vehicle steps at most (a few seconds of wall time)
    n_steps = int(round(duration_s / p.dt_s))
    n_steps = max(1000, min(n_steps, int(3e6 // n_vehicles)))
    t0 = time.perf_counter()
    b.step(n_steps)
    wall = time.perf_counter() - t0
    return {
        "target": "sim",
        "mode": "batch",
        "n_vehicles": n_vehicles,
        "dt_s": p.dt_s,
        "steps": n_steps,
        "simulated_s_per_vehicle": n_steps * p.dt_s,
        "wall_s": wall,
        "vehicle_steps_per_s": n_vehicles * n_steps / wall,
        "warmup_s": warmup,
        "all_taut": bool(np.all(b.cable_taut)),
        "numba_threads": _numba_threads(),
        "cpu_count": os.cpu_count(),
    }


def _numba_threads() -> int:
    import numba

    return int(numba.get_num_threads())


#: Speed targets, printed beside the figures (``ok`` or ``BELOW TARGET``), never asserted in tests.
TARGET_REALTIME_FACTOR = 200.0
TARGET_VEHICLE_STEPS_PER_S = 200_000.0


def _verdict(value: float, target: float) -> str:
    return f"target >= {target:,.0f}  {'ok' if value >= target else 'BELOW TARGET'}"


#: Largest --batch: the initial conditions are built one by one in Python.
MAX_BATCH = 100_000
#: Longest --duration [s] (the single-run mode steps once per physics step from Python too).
MAX_DURATION_S = 3600.0


def run(args: argparse.Namespace) -> int:
    started = start_measurement()
    check_option("--duration", args.duration, lo=0.0, hi=MAX_DURATION_S)
    if args.batch is not None and not 1 <= args.batch <= MAX_BATCH:
        raise UsageError(f"--batch must be an integer in [1, {MAX_BATCH}] (vehicles stepped together), got {args.batch}")
    if args.batch is not None:
        fig = _batch(args.batch, args.duration)
        fig["target_vehicle_steps_per_s"] = TARGET_VEHICLE_STEPS_PER_S
        print(f"sim batch: {fig['n_vehicles']} vehicles x {fig['steps']} steps of {fig['dt_s'] * 1e3:g} ms "
              f"in {fig['wall_s']:.3f} s wall -> vehicle_steps_per_s = {fig['vehicle_steps_per_s']:,.0f} "
              f"({_verdict(fig['vehicle_steps_per_s'], TARGET_VEHICLE_STEPS_PER_S)}; "
              f"{fig['numba_threads']} threads; warm-up {fig['warmup_s']:.2f} s)")
    else:
        fig = _single(args.duration)
        fig["target_realtime_factor"] = TARGET_REALTIME_FACTOR
        print(f"sim single: {fig['simulated_s']:g} s of hover with a swinging load at dt = {fig['dt_s'] * 1e3:g} ms "
              f"in {fig['wall_s']:.3f} s wall -> realtime_factor = {fig['realtime_factor']:.0f} "
              f"({_verdict(fig['realtime_factor'], TARGET_REALTIME_FACTOR)})")
        print(f"  one step() call per physics step: realtime_factor_step1 = {fig['realtime_factor_step1']:.0f} "
              f"({fig['us_per_step_call']:.2f} us per call); warm-up {fig['warmup_s']:.2f} s")
    write_measurement(args.json, fig, "benchmark sim batch" if args.batch is not None else "benchmark sim", started)
    return 0
