"""``slung benchmark tick``: cost of one :meth:`app.core.flight.FlightComputer.step`.

The inputs of every step (mocap frames, autopilot status) are recorded from closed-loop runs
of built-in scenarios in simulated time (``paper-circle`` and ``liftoff`` by default), then
replayed through a fresh flight computer with each step timed alone
(``time.perf_counter_ns``), so the figures are the flight code's own, without the simulator.
The replay must give the commands of the recorded run (checked, to 1e-12). Prints
``median_us`` and ``p99_us`` over all steps, and per scenario, and the same of the thread's
CPU time per step (``cpu_median_us``, ``cpu_p99_us``: what the step costs without the
preemptions of a loaded machine), and ``best_of_repeats_p99_us``: the p99 over the steps of
each step's fastest time in the ``--repeat`` replays (what a quiet machine would give);
``--json FILE`` writes them.
Speed is measured here, never asserted in tests.

The timed replays run under the real app's garbage-collector conditions
(:meth:`app.runtime.app.FlightApp.fly`): the flight computer is built first, then every object
that exists is frozen (:func:`app.plumbing.gc_watch.freeze_startup_objects`) and the
collector stays on, so the collections the steps' own allocations cause are in the figures
(``gc_collections`` counts them per generation). Each step's command is reduced to its
numbers outside the timed region and then dropped, as the app hands it on, so the replay does
not grow the heap the collector walks.

:func:`record_ticks` / :func:`replay` / :func:`save_ticks` / :func:`load_ticks` are also what
the equivalence test uses: a recorded short run with its commands, replayed after a change
of the flight code, must give the same commands.
"""

from __future__ import annotations

import argparse
import gc
import math
import sys
import time

import numpy as np

from app.plumbing.measurement import start as start_measurement
from app.plumbing.measurement import write_measurement

from app.plumbing.stats import percentiles

DEFAULT_SCENARIOS = ("paper-circle", "liftoff")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", action="append", default=None, metavar="NAME",
                        help="built-in scenario to record and replay (repeatable; default paper-circle and liftoff)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="simulated seconds recorded per scenario (default: the whole mission)")
    parser.add_argument("--repeat", type=int, default=3, help="replays per scenario; the figures pool them (default 3)")
    parser.add_argument("--profile", default=None, metavar="FILE",
                        help="also write a cProfile of one replay of the first scenario to FILE (pstats format)")
    parser.add_argument("--json", default=None, metavar="FILE", help="write the figures to FILE")


# ---- recording and replay ---------------------------------------------------------------------

def record_ticks(name: str, duration_s: float | None = None, controller: str = "slung"):
    """Fly built-in scenario ``name`` in simulated time and return
    ``(mission, flight_config, inputs, commands)``: every step's ``(now_s, frames, status,
    abort)`` and the :class:`~app.core.flight.Command` it gave."""
    from sim.scenarios.runner import flight_config_for, run_scenario
    from sim.scenarios.loader import load_scenario

    sc = load_scenario(name)
    cfg = flight_config_for(sc, controller)
    inputs: list = []
    res = run_scenario(sc, controller, duration_s=duration_s, keep_commands=True, flight_config=cfg, tick_inputs=inputs)
    return sc.mission, cfg, inputs, res.commands


def replay(mission, config, inputs):
    """Step a fresh flight computer through ``inputs``; returns the commands (untimed: the
    equivalence check and the warm-up; :func:`timed_replay` times the steps)."""
    from app.core.flight import make_flight_computer

    fc = make_flight_computer(mission, config)
    return [fc.step(now_s, frames, status, abort) for now_s, frames, status, abort in inputs]


def timed_replay(mission, config, inputs, timer: list, cpu_timer: list, gc_counts: list | None = None) -> np.ndarray:
    """:func:`replay` with each step's wall time [ns] appended to ``timer`` and the thread's
    CPU time [ns] (which a loaded machine's preemptions do not inflate) to ``cpu_timer``,
    under the app's collector conditions (module docstring): returns the :func:`command_array` of the commands; adds the collections per
    generation during the steps to ``gc_counts`` (3 ints)."""
    from app.core.flight import make_flight_computer
    from app.plumbing.gc_watch import freeze_startup_objects

    fc = make_flight_computer(mission, config)
    rows = []
    clock, cpu = time.perf_counter_ns, time.thread_time_ns
    was_enabled = gc.isenabled()
    freeze_startup_objects()
    gc.enable()
    before = [g["collections"] for g in gc.get_stats()]
    try:
        for now_s, frames, status, abort in inputs:
            c0 = cpu()
            t0 = clock()
            cmd = fc.step(now_s, frames, status, abort)
            t1 = clock()
            cpu_timer.append(cpu() - c0)
            timer.append(t1 - t0)
            rows.append(_command_row(cmd))
            del cmd
    finally:
        after = [g["collections"] for g in gc.get_stats()]
        gc.unfreeze()
        if not was_enabled:
            gc.disable()
    if gc_counts is not None:
        for i in range(3):
            gc_counts[i] += after[i] - before[i]
    return np.array(rows, float).reshape(-1, 5)


_PHASE_INDEX: dict = {}


def _command_row(c) -> list:
    """One row of :func:`command_array`."""
    if not _PHASE_INDEX:
        from app.core.phases import Phase

        _PHASE_INDEX.update({p: i for i, p in enumerate(Phase)})
    r = c.rate_sp_frd_rad_s
    return [float(r[0]), float(r[1]), float(r[2]), float(c.thrust_norm), float(_PHASE_INDEX[c.phase])]


def command_array(commands) -> np.ndarray:
    """(n, 5): rate setpoint FRD [rad/s] x3, normalized thrust, phase index."""
    from app.core.phases import Phase

    order = {p: i for i, p in enumerate(Phase)}
    return np.array([[*map(float, c.rate_sp_frd_rad_s), float(c.thrust_norm), float(order[c.phase])] for c in commands])


def max_command_difference(a, b) -> float:
    """Largest absolute difference of two command arrays (inf if their shapes differ)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.shape != b.shape:
        return math.inf
    return float(np.max(np.abs(a - b))) if a.size else 0.0


def save_ticks(path, inputs, commands) -> None:
    """Write recorded inputs and their commands to an ``.npz`` file (frames as arrays)."""
    rows, frames = [], []
    for i, (now_s, frs, status, abort) in enumerate(inputs):
        q = status.attitude_quat_wxyz if status.attitude_quat_wxyz is not None else (math.nan,) * 4
        rows.append([now_s, float(status.armed), float(status.landed), float(abort), *map(float, q)])
        for f in frs:
            v, ld = f.body("vehicle"), f.body("load")
            frames.append([i, f.frame_number, f.capture_time_us, float(v.tracked), *v.pos_world_m, *v.quat_wxyz,
                           v.residual_mm, float(ld.tracked), *ld.pos_world_m, *ld.quat_wxyz, ld.residual_mm])
    np.savez_compressed(path, ticks=np.array(rows, float), frames=np.array(frames, float).reshape(-1, 21),
                        commands=command_array(commands))


def load_ticks(path):
    """(inputs, command array) from :func:`save_ticks`'s file."""
    from app.core.flight import VehicleStatus
    from slung_wire.mocap_types import BodySample, MocapFrame

    z = np.load(path)
    ticks, fr = z["ticks"], z["frames"]
    per: list[list] = [[] for _ in range(len(ticks))]
    for r in fr:
        v = BodySample("vehicle", tuple(map(float, r[4:7])), tuple(map(float, r[7:11])), float(r[11]), bool(r[3]))
        ld = BodySample("load", tuple(map(float, r[13:16])), tuple(map(float, r[16:20])), float(r[20]), bool(r[12]))
        per[int(r[0])].append(MocapFrame(int(r[1]), int(r[2]), 0, (v, ld)))
    inputs = []
    for row, frs in zip(ticks, per, strict=True):
        q = tuple(map(float, row[4:8]))
        status = VehicleStatus(armed=bool(row[1]), landed=bool(row[2]),
                               attitude_quat_wxyz=None if any(math.isnan(x) for x in q) else q)
        inputs.append((float(row[0]), tuple(frs), status, bool(row[3])))
    return inputs, z["commands"]


# ---- the benchmark ---------------------------------------------------------------------------

def loadavg() -> str:
    """The 1, 5 and 15 minute load averages (empty where /proc/loadavg does not exist)."""
    try:
        with open("/proc/loadavg") as f:
            return " ".join(f.read().split()[:3])
    except OSError:
        return ""


def run(args) -> int:
    started = start_measurement()
    names = args.scenario or list(DEFAULT_SCENARIOS)
    if args.repeat < 1:
        print("slung benchmark tick: --repeat must be >= 1", file=sys.stderr)
        return 2
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        print(f"slung benchmark tick: --duration must be > 0, got {args.duration}", file=sys.stderr)
        return 2
    from sim.scenarios.loader import builtin_names

    for n in names:
        if n not in builtin_names():
            print(f"slung benchmark tick: unknown scenario {n!r} (built-ins: {', '.join(builtin_names())})",
                  file=sys.stderr)
            return 2
    results: dict = {"scenarios": {}}
    gc_counts = [0, 0, 0]
    pooled_best: list = []
    pooled: list[int] = []
    pooled_cpu: list[int] = []
    for i, name in enumerate(names):
        mission, cfg, inputs, cmds = record_ticks(name, args.duration)
        ref = command_array(cmds)
        replay(mission, cfg, inputs)  # warm-up (JIT kernels, caches)
        samples: list[int] = []
        cpu_samples: list[int] = []
        worst = 0.0
        per_repeat = []
        for _ in range(args.repeat):
            n0 = len(samples)
            got = timed_replay(mission, cfg, inputs, samples, cpu_samples, gc_counts)
            per_repeat.append(samples[n0:])
            worst = max(worst, max_command_difference(got, ref))
        best = np.min(np.asarray(per_repeat, float), axis=0) * 1e-3
        if args.profile and i == 0:
            import cProfile

            prof = cProfile.Profile()
            prof.runcall(replay, mission, cfg, inputs)
            prof.dump_stats(args.profile)
        us = np.asarray(samples, float) * 1e-3
        pc = percentiles(us, (50, 90, 99, 99.9))
        cc = percentiles(np.asarray(cpu_samples, float) * 1e-3, (50, 99))
        results["scenarios"][name] = {"steps": len(inputs), "median_us": pc["p50"], "p90_us": pc["p90"],
                                      "p99_us": pc["p99"], "p99_9_us": pc["p99.9"], "max_us": float(us.max()),
                                      "cpu_median_us": cc["p50"], "cpu_p99_us": cc["p99"],
                                      "best_of_repeats_p99_us": float(np.percentile(best, 99)),
                                      "replay_max_command_diff": worst}
        pooled_best.extend(best.tolist())
        pooled.extend(samples)
        pooled_cpu.extend(cpu_samples)
        r = results["scenarios"][name]
        print(f"{name:14s} {r['steps']:6d} steps  median {r['median_us']:7.1f} us  p99 {r['p99_us']:7.1f} us  "
              f"max {r['max_us']:8.1f} us  cpu median {cc['p50']:6.1f} us p99 {cc['p99']:6.1f} us  "
              f"(replay = recorded run to {worst:.1e})")
    us = np.asarray(pooled, float) * 1e-3
    pc = percentiles(us, (50, 99))
    cc = percentiles(np.asarray(pooled_cpu, float) * 1e-3, (50, 99))
    best_p99 = float(np.percentile(pooled_best, 99))
    results.update({"median_us": pc["p50"], "p99_us": pc["p99"], "cpu_median_us": cc["p50"], "cpu_p99_us": cc["p99"],
                    "best_of_repeats_p99_us": best_p99, "steps": int(us.size), "repeat": args.repeat,
                    "gc_collections": {"gen0": gc_counts[0], "gen1": gc_counts[1], "gen2": gc_counts[2]},
                    "gc": "collector on, start-up objects frozen (as the app flies)",
                    "loadavg": loadavg()})
    print(f"FlightComputer.step: median_us {pc['p50']:.1f}  p99_us {pc['p99']:.1f}  over {us.size} steps "
          f"(thread CPU time: median {cc['p50']:.1f} us, p99 {cc['p99']:.1f} us; each step's best of "
          f"{args.repeat}: p99 {best_p99:.1f} us)")
    print(f"collector on with the start-up objects frozen, as the app flies: {gc_counts[0]} / {gc_counts[1]} / "
          f"{gc_counts[2]} collections of generation 0 / 1 / 2 during the timed steps; load average {loadavg()}")
    write_measurement(args.json, results, "benchmark tick", started)
    return 0
