"""``slung benchmark controller``: time of one full control step at random states.

One step = :meth:`app.core.controller.FlightController.step`: law (18) + backstepping + input
map + estimator update (projection, Euler over dt) + thrust/tilt limits + r-rate feed-forward +
attitude layer + thrust model, from numpy state vectors and a RefSample to the FRD body-rate
and normalized-thrust setpoints. Prints the median and 99th percentile [us]; ``--json FILE``
writes ``median_us``, ``p99_us`` and the rest. Speed is measured here, never asserted in tests.
"""

from __future__ import annotations

import argparse
import os
import math
import time

import numpy as np

from app.plumbing.measurement import start as start_measurement
from app.plumbing.measurement import write_measurement

from app.plumbing.stats import percentiles


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--steps", type=int, default=20000, help="timed steps (default 20000, at least 10000 advised)")
    parser.add_argument("--seed", type=int, default=1, help="random seed of the states")
    parser.add_argument("--python", action="store_true", help="time the pure-Python reference path instead of the JIT one")
    parser.add_argument("--json", default=None, metavar="FILE", help="write the figures to FILE")


def random_inputs(n: int, seed: int = 1):
    """n random (load_pos, load_vel, vehicle_pos, vehicle_vel, q_world_flu, ref, yaw) tuples
    near the paper's operating region (taut cable within 40 deg of vertical)."""
    from app.core.reference import CircleReference

    rng = np.random.default_rng(seed)
    ref = CircleReference((0.0, 0.0, 1.0), 1.0, 10.0)
    out = []
    for _ in range(n):
        t = rng.uniform(0.0, 10.0)
        rs = ref.sample(t)
        p = rs.pos_m + rng.normal(scale=0.3, size=3)
        v = rs.vel_m_s + rng.normal(scale=0.3, size=3)
        tilt, az = rng.uniform(0.0, math.radians(40.0)), rng.uniform(-math.pi, math.pi)
        nvec = np.array([math.sin(tilt) * math.cos(az), math.sin(tilt) * math.sin(az), math.cos(tilt)])
        w = rng.normal(scale=0.5, size=3)
        w -= nvec * (w @ nvec)
        P = p + 0.5 * nvec
        V = v + 0.5 * np.cross(w, nvec)
        q = rng.normal(size=4)
        q[0] = abs(q[0]) + 3.0
        q /= np.linalg.norm(q)
        out.append((p, v, P, V, q, rs, rng.uniform(-math.pi, math.pi)))
    return out


def run(args: argparse.Namespace) -> int:
    started = start_measurement()
    from app.core.controller import ControllerFault, FlightController

    if args.steps < 1:
        print("slung benchmark controller: --steps must be >= 1")
        return 2
    jit = not args.python
    t0 = time.perf_counter()
    ctrl = FlightController(jit=jit)
    warm = random_inputs(50, args.seed + 1)
    for p, v, P, V, q, rs, yaw in warm:  # first call compiles (or loads the on-disk cache)
        ctrl.step(0.005, p, v, P, V, q, rs, yaw)
    warm_s = time.perf_counter() - t0
    inputs = random_inputs(args.steps, args.seed)
    times = np.empty(len(inputs))
    faults = 0
    clock = time.perf_counter_ns
    for i, (p, v, P, V, q, rs, yaw) in enumerate(inputs):
        a = clock()
        try:
            ctrl.step(0.005, p, v, P, V, q, rs, yaw)
        except ControllerFault:
            faults += 1
        times[i] = clock() - a
    us = times / 1000.0
    pc = percentiles(us, (50, 90, 99))
    figures = {
        "target": "controller",
        "path": "jit (numba)" if jit else "pure python",
        "steps": int(args.steps),
        "median_us": pc["p50"],
        "p90_us": pc["p90"],
        "p99_us": pc["p99"],
        "max_us": float(us.max()),
        "mean_us": float(us.mean()),
        "faults": faults,
        "first_call_and_warmup_s": warm_s,
        "cpu_count": os.cpu_count(),
        "load_avg_1min": os.getloadavg()[0],
    }
    print(f"controller step ({figures['path']}), {args.steps} random states: median {pc['p50']:.1f} us, "
          f"p90 {pc['p90']:.1f} us, p99 {pc['p99']:.1f} us, max {figures['max_us']:.0f} us "
          f"(target median <= 50 us); compile/cache load + warm-up {warm_s:.2f} s; faults {faults}")
    write_measurement(args.json, figures, "benchmark controller", started)
    return 0
