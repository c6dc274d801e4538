"""``slung bench [MISSION] [--live]``: the whole flight application against the bench.

Starts ``slung sim --mocap qtm`` (the vehicle, its load and a QTM RT server) and
``slung bridge`` (QTM -> zenoh) as separate processes on free ports of 127.0.0.1, then flies
``slung fly mission MISSION`` against them as a third process, through the real MAVSDK and
the real zenoh: exactly the program and the command a lab runs, apart from the addresses.
MISSION is a built-in scenario name or a scenario-format TOML file (default ``bench``:
lift-off from the floor, one lap of a 0.5 m circle at 1 m, set-down and landing); the same
file sets the simulated plant (``slung sim --scenario``) and the flight code's nominal model
(``slung fly --config``).

Why ``slung fly`` as its own process rather than in-process: the bench then tests the
operator command itself (its arguments, pre-flight report, signals and exit codes), the
app's CPU share is measured apart from the simulator's, and a fault of the app (a crash,
``kill -9``) is the app's alone, as on the vehicle.

Every process is started in its own process group and stopped on every way out (mission
end, failure, Ctrl-C): SIGTERM to the group, then SIGKILL after a bounded wait. Ctrl-C is
passed to the app: the first asks for a controlled set-down and landing, the second for an
immediate LAND; a third stops everything at once.

Output: the app's pre-flight report, status line and summary on the terminal; the run's
folder ``LOG_DIR/bench-YYYYmmdd-HHMMSS/`` holds the flight log (MCAP), ``sim.log``,
``bridge.log`` and the simulator's figures ``sim_stats.json``. Exit code: the app's (0
completed, 1 not completed, 2 refused), 1 when the bench itself could not start.

``--autopilot px4 --px4 PATH``: the user's own PX4 SITL build flies the project's slung-load
physics (:class:`sim.bench.rig.Px4HilBench`): ``slung sim --autopilot px4`` (the physics as
PX4's simulator through PX4's simulator MAVLink interface, in lockstep; it starts PX4 in the
run's ``px4/`` folder with the bench airframe) with the QTM server fed from the same physics,
``slung bridge`` against it, and ``slung fly`` against PX4's own offboard link; any bench
mission (default ``bench``). The run folder keeps PX4's console (``px4.log``) and working folder
(``px4/``, its ULog under ``px4/log/``) beside the flight log; the end of the run prints the
lockstep's figures and PX4's warnings.

``--autopilot px4-sih --px4 PATH``: a real PX4 SITL (a build of the user's, PX4's own
instructions) with its SIH simulator instead of the emulated vehicle, and
:mod:`sim.bench.sih_truth` publishing SIH's true pose as the bridge's mocap frames instead of the
simulated QTM and the bridge (:class:`sim.bench.rig.Px4SihBench`): the bare vehicle only (SIH
has no load; MISSION must be a bare-vehicle mission, default
``sim/scenarios/px4-sih/hover.toml``). PX4 runs as instance 3..9 (``--px4-instance``) in a fresh
working folder of the run (parameters from their defaults), with ``--px4-profile``
(``vision-only``, the mocap lab's EKF2 and the default, or ``stock``) and ``--px4-param
NAME=VALUE`` / ``--px4-params FILE`` on top. The run folder keeps PX4's console (``px4.log``, and PX4's own logs under ``px4/``),
``truth.log`` and ``app.log``.
"""

from __future__ import annotations

import argparse
import errno
import shutil
import signal
import socket
import sys
import time
from pathlib import Path

from app.flightlog.reader import tail_loss_record
from app.plumbing.jsonsafe import number_or
from app.plumbing.net import free_local_port
from sim.bench.rig import DEFAULT_MISSION, REPO, SIH_DEFAULT_MISSION, Bench, BenchError, Px4HilBench, Px4SihBench

#: The environment variable naming a PX4 SITL binary (``--px4``'s default; the px4_sitl test tier's).
PX4_ENV = "SLUNG_PX4_SITL"


# ------------------------------------------------------------------------------ command
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("mission", nargs="?", default=None, metavar="MISSION",
                        help=f"built-in scenario name or scenario-format TOML file (default {DEFAULT_MISSION}; "
                             f"with --autopilot px4-sih a bare-vehicle mission, default "
                             f"{Path(SIH_DEFAULT_MISSION).relative_to(REPO)})")
    parser.add_argument("--live", action="store_true", help="stream the flight to the Foxglove app (WebSocket on 127.0.0.1)")
    parser.add_argument("--log-dir", default=str(REPO / "flight_logs"), metavar="DIR",
                        help="parent folder of the run's folder (default: the repository's flight_logs)")
    parser.add_argument("--sim-arg", action="append", default=[], metavar="ARG",
                        help="extra argument for `slung sim` (repeatable), e.g. --sim-arg=--seed=3")
    parser.add_argument("--fly-arg", action="append", default=[], metavar="ARG",
                        help="extra argument for `slung fly` (repeatable), e.g. --fly-arg=--rate=200")
    parser.add_argument("--rt-priority", type=int, default=0, metavar="N",
                        help="SCHED_FIFO priority N (1..99) for the mocap -> setpoint path: `slung sim --rt-priority N`, "
                             "`slung fly --rt-priority N` and the bridge process (needs CAP_SYS_NICE; default 0: "
                             "every process at normal priority)")
    p = parser.add_argument_group("a real PX4 SITL (--autopilot px4, px4-sih)")
    p.add_argument("--autopilot", choices=("emulated", "px4", "px4-sih"), default="emulated",
                   help="emulated: the bench vehicle (`slung sim`) and QTM + bridge (default); px4: a real PX4 SITL "
                        "(--px4) flying the project's slung-load physics through PX4's simulator MAVLink interface "
                        "(`slung sim --autopilot px4`, lockstep), QTM + bridge as on the emulated bench, any bench "
                        "mission; px4-sih: a real PX4 SITL with its SIH simulator, SIH's truth as mocap, the bare "
                        "vehicle only")
    p.add_argument("--px4", default=None, metavar="PATH",
                   help=f"the px4 binary of your own PX4 SITL (default ${PX4_ENV})")
    p.add_argument("--px4-instance", type=int, default=None, metavar="N",
                   help="PX4 instance (0..9; its ports shift by N; default: the first free of 3..9)")
    p.add_argument("--px4-profile", choices=("vision-only", "stock"), default="vision-only",
                   help="PX4 parameter profile: vision-only (default: EKF2 on the app's vision alone, no GPS, no "
                        "magnetometer: the mocap lab, what slung fly's pre-flight wants) or stock (PX4's shipped "
                        "parameters: SIH's GPS, baro and magnetometer; the app refuses it unless "
                        "--fly-arg=--set-px4-params)")
    p.add_argument("--px4-param", action="append", default=[], metavar="NAME=VALUE",
                   help="a PX4 parameter set at start-up, after the profile (repeatable)")
    p.add_argument("--px4-params", default=None, metavar="FILE",
                   help="PX4 parameters from a file (NAME VALUE or NAME=VALUE lines, or a QGroundControl .params "
                        "export), after the profile, before --px4-param")


#: a run folder with less room than this left [bytes] is reported as full at the end
FULL_BYTES = 64 * 1024


def _read_stats(path: Path) -> tuple[dict | None, str | None]:
    """(the simulator's figures, None) or (None, why they are not there: missing, empty, not JSON)."""
    import json

    try:
        text = path.read_text()
    except FileNotFoundError:
        return None, f"{path.name} was not written"
    except OSError as e:
        return None, f"{path.name} cannot be read: {e.strerror or e}"
    if not text.strip():
        return None, f"{path.name} is empty"
    try:
        st = json.loads(text)
    except ValueError as e:
        return None, f"{path.name} is not complete JSON ({e.msg} at character {e.pos} of {len(text)})"
    if not isinstance(st, dict):
        return None, f"{path.name} holds no figures"
    return st, None


def _free_bytes(folder: Path) -> int | None:
    try:
        return shutil.disk_usage(folder).free
    except OSError:
        return None


def _summary_lines(bench: Bench, storage: list[str] | None = None) -> list[str]:
    """The end of a bench run: the simulator's figures, the flight logs, the run folder, and one
    line on the run folder's disk when anything could not be written (``storage``: what the run
    saw fail)."""
    out = []
    storage = list(storage or [])
    st, why = _read_stats(bench.stats_path)
    if st is not None:
        ph = st.get("physics") if isinstance(st.get("physics"), dict) else {}
        sp = st.get("setpoints") if isinstance(st.get("setpoints"), dict) else {}
        line = (f"bench: simulator {number_or(st.get('sim_time_s')):.1f} s, deadline misses "
                f"{ph.get('deadline_misses', '?')} ({number_or(ph.get('deadline_miss_pct')):.3f} %)")
        if number_or(sp.get("count"), 0) >= 3:
            line += (f"; setpoints received {sp['count']} at {number_or(sp.get('setpoint_rate_hz')):.1f} Hz, jitter p99 "
                     f"{number_or(sp.get('jitter_p99_ms')):.2f} ms")
        out.append(line)
    else:
        out.append(f"bench: the simulator's figures are not available: {why}")
        storage.append(why)
    for p in bench.flight_logs():
        loss = tail_loss_record(p)
        if loss is None:
            out.append(f"bench: flight log {p}")
            continue
        after = loss.get("after_s")
        when = f"after {after:.1f} s of flight" if isinstance(after, (int, float)) else "before the flight's first tick"
        what = f"{loss.get('kind', 'write error')} {when}"
        out.append(f"bench: flight log {p} (INCOMPLETE: {what})")
        storage.insert(0, f"the flight log stops early ({what}, {loss.get('messages_lost')} messages lost)")
    out.append(f"bench: run folder {bench.run_dir} (sim.log, bridge.log, sim_stats.json)")
    free = _free_bytes(bench.run_dir)
    if free is not None and free < FULL_BYTES:
        out.append(f"bench: STORAGE: the run folder's disk is full ({free} bytes free): "
                   f"{'; '.join(dict.fromkeys(storage)) or 'sim.log, bridge.log and the flight log may end early'}; "
                   "the mission's outcome above is the app's own")
    elif storage:
        out.append(f"bench: STORAGE: {'; '.join(dict.fromkeys(storage))}; the mission's outcome above is the app's own")
    return out


def _copy_failures(bench) -> list[str]:
    """The processes' output copies (``sim.log``, ``bridge.log``) that stopped early (a full or
    read-only run folder: :attr:`sim.bench.rig.Child.copy_error`), one line each, told once."""
    out = []
    for c in getattr(bench, "children", ()):
        exc = getattr(c, "copy_error", None)
        if exc is None:
            continue
        name = c.log_path.name if c.log_path is not None else c.name
        out.append(f"{name} stops early ({'disk full' if exc.errno == errno.ENOSPC else exc.strerror or exc})")
    return out


def _px4_binary(args: argparse.Namespace) -> str:
    """``--px4`` (or ``$SLUNG_PX4_SITL``); ValueError when neither names a binary."""
    import os

    px4 = args.px4 or os.environ.get(PX4_ENV)
    if not px4:
        raise ValueError(f"--autopilot {args.autopilot} needs --px4 PATH (or ${PX4_ENV}): the px4 binary of a PX4 "
                         "SITL build")
    return px4


def _px4_bench(args: argparse.Namespace, run_dir: Path) -> Px4SihBench:
    """The PX4 SIH bench of the arguments; ValueError naming what is wrong."""
    from sim.px4 import sitl

    if args.sim_arg:
        raise ValueError("--sim-arg: applies to the emulated bench only (PX4 takes --px4-param)")
    px4 = _px4_binary(args)
    params = sitl.read_param_file(args.px4_params) if args.px4_params else {}
    params.update(sitl.parse_param_assignments(args.px4_param))
    return Px4SihBench(px4, args.mission or SIH_DEFAULT_MISSION, run_dir, instance=args.px4_instance,
                       profile=args.px4_profile, params=params, rt_priority=args.rt_priority)


def _px4_hil_bench(args: argparse.Namespace, run_dir: Path) -> Px4HilBench:
    """The PX4-on-the-physics bench of the arguments; ValueError naming what is wrong."""
    from sim.px4 import sitl

    px4 = _px4_binary(args)
    return Px4HilBench(px4, args.mission, run_dir, instance=args.px4_instance, profile=args.px4_profile,
                       params=sitl.parse_param_assignments(args.px4_param), params_file=args.px4_params,
                       sim_args=args.sim_arg, rt_priority=args.rt_priority)


def _hil_summary_lines(bench: Px4HilBench) -> list[str]:
    """The end of a run with PX4 on the physics: the lockstep's figures, PX4's warnings, its
    ULog beside the flight log."""
    out = []
    st, why = _read_stats(bench.stats_path)
    if st is not None and isinstance(st.get("hil"), dict):
        h = st["hil"]
        px = st.get("px4") if isinstance(st.get("px4"), dict) else {}
        ratio = h.get("realtime_ratio")
        out.append(f"bench: simulator {number_or(st.get('sim_time_s')):.1f} s in lockstep with PX4: "
                   f"{h.get('steps', '?')} steps (free-run {h.get('free_run_steps', '?')}), PX4 outputs "
                   f"{h.get('actuator_msgs', '?')}, late steps {h.get('late_steps', '?')}, behind max "
                   f"{number_or(h.get('behind_max_s')) * 1e3:.1f} ms, real-time ratio "
                   + (f"{ratio:.3f}" if isinstance(ratio, (int, float)) else "-"))
        trouble = px.get("lockstep_trouble") or []
        warn = px.get("warnings") or []
        out.append(f"bench: PX4 console: {len(warn)} warning/error lines, {len(trouble)} on sensor timeouts or "
                   "EKF resets" + (f" (first: {trouble[0]})" if trouble else ""))
    else:
        out.append(f"bench: the simulator's figures are not available: {why or 'no HIL figures'}")
    for p in bench.flight_logs():
        out.append(f"bench: flight log {p}")
    for p in bench.ulogs():
        out.append(f"bench: PX4 ULog {p}")
    if not bench.ulogs():
        out.append(f"bench: PX4 ULog: none under {bench.rootfs / 'log'}")
    out.append(f"bench: run folder {bench.run_dir} (sim.log, bridge.log, app.log, px4.log: PX4's console, px4/: its "
               "working folder, sim_stats.json)")
    return out


def _px4_summary_lines(bench: Px4SihBench) -> list[str]:
    out = []
    if bench.truth is not None:
        last = [ln for ln in bench.truth.lines if ln.startswith("[sih-truth] streaming")]
        if last:
            out.append(f"bench: {last[-1].removeprefix('[sih-truth] ')}")
    for p in bench.flight_logs():
        out.append(f"bench: flight log {p}")
    out.append(f"bench: run folder {bench.run_dir} (px4.log: PX4's console, px4/: its working folder and logs, "
               "truth.log)")
    return out


def _check_fly_args(argv: list[str]) -> str | None:
    """Why `slung ARGV` (a `slung fly` command line) would be refused before connecting, as its
    own parser and mission checks say (None: it would start)."""
    import contextlib
    import io

    from app.commands import fly

    p = fly._OneLineParser(prog="slung fly")
    fly.add_arguments(p)
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            fly.build_plan(p.parse_args(argv[1:]))
    except SystemExit:
        return err.getvalue().strip().removeprefix("slung fly: ") or "refused"
    except fly.BadInput as e:
        return str(e)
    return None


def run(args: argparse.Namespace) -> int:
    from sim.scenarios.loader import load_scenario

    px4_sih = args.autopilot == "px4-sih"
    px4_hil = args.autopilot == "px4"
    if not px4_sih:
        if not px4_hil and (args.px4 or args.px4_instance is not None or args.px4_param or args.px4_params
                            or args.px4_profile != "vision-only"):
            print("slung bench: --px4* options apply to --autopilot px4 and px4-sih only", file=sys.stderr)
            return 2
        args.mission = args.mission or DEFAULT_MISSION
        try:
            load_scenario(args.mission)
        except ValueError as e:
            print(f"slung bench: {e}", file=sys.stderr)
            return 2
    if not 0 <= args.rt_priority <= 99:
        print(f"slung bench: --rt-priority {args.rt_priority}: must be within 0..99 (0: off)", file=sys.stderr)
        return 2
    stamp = time.strftime("%Y%m%d-%H%M%S")
    if px4_sih:
        make, prefix = _px4_bench, "bench-px4"
    elif px4_hil:
        make, prefix = _px4_hil_bench, "bench-hil"
    else:
        def make(a, run_dir):
            return Bench(a.mission, run_dir, sim_args=a.sim_arg, rt_priority=a.rt_priority)
        prefix = "bench"
    try:
        bench = make(args, Path(args.log_dir) / f"{prefix}-{stamp}")
    except ValueError as e:
        print(f"slung bench: {e}", file=sys.stderr)
        return 2
    if px4_sih:
        for note in bench.notes:
            print(f"slung bench: note: {note}", file=sys.stderr)
    else:
        bad = _check_fly_args(bench.fly_argv(list(args.fly_arg)))
        if bad:  # before any process is started
            print(f"slung bench: --fly-arg: {bad}", file=sys.stderr)
            return 2
    presses = {"n": 0}

    def on_sigint(signum, frame):
        presses["n"] += 1
        app = bench.app
        if app is None or app.proc.poll() is not None or presses["n"] >= 3:
            raise KeyboardInterrupt
        app.signal_group(signal.SIGINT)
        if presses["n"] == 1:
            print("\nslung bench: Ctrl-C passed to the app: controlled set-down (with a load) and landing "
                  "(again: immediate LAND, a third time: stop everything)", file=sys.stderr, flush=True)
        else:
            print("\nslung bench: Ctrl-C again: immediate LAND asked (a third time stops everything)",
                  file=sys.stderr, flush=True)

    old_int = signal.signal(signal.SIGINT, on_sigint)
    def on_sigterm(signum, frame):
        raise KeyboardInterrupt

    old_term = signal.signal(signal.SIGTERM, on_sigterm)
    rc = 1
    try:
        if px4_sih:
            print(f"slung bench: mission {bench.mission}; starting PX4 SITL (SIH, profile {bench.profile}"
                  + (f", parameters {' '.join(f'{n}={v}' for n, v in bench.params.items())}" if bench.params else "")
                  + f") and the truth publisher in {bench.run_dir}", flush=True)
            bench.start()
            a, pp = bench.addr, bench.ports
            print(f"slung bench: PX4 instance {pp.instance} (MAVLink system id {pp.sysid}), offboard link -> "
                  f"{pp.mavsdk_url}, SIH truth UDP {pp.sih_remote} -> zenoh {a.zenoh_endpoint} (prefix {a.prefix}); "
                  f"px4 pid {bench.px4.pid}, truth pid {bench.truth.pid}", flush=True)
        elif px4_hil:
            print(f"slung bench: mission {args.mission}; starting slung sim --autopilot px4 (PX4 SITL {bench.px4_bin} "
                  f"on the slung-load physics, profile {bench.profile}) and slung bridge in {bench.run_dir}", flush=True)
            bench.start()
            a, pp = bench.addr, bench.ports
            print(f"slung bench: PX4 instance {pp.instance} (MAVLink system id {pp.sysid}), simulator TCP "
                  f"{pp.simulator_tcp}, offboard link -> {pp.mavsdk_url}, QTM 127.0.0.1:{a.qtm_port}, zenoh "
                  f"{a.zenoh_endpoint} (prefix {a.prefix}); sim pid {bench.sim.pid} (PX4 its child), bridge pid "
                  f"{bench.bridge.pid}", flush=True)
        else:
            print(f"slung bench: mission {args.mission}; starting slung sim and slung bridge in {bench.run_dir}",
                  flush=True)
            bench.start()
            a = bench.addr
            print(f"slung bench: vehicle MAVLink -> {a.mavlink_url}, QTM 127.0.0.1:{a.qtm_port}, "
                  f"zenoh {a.zenoh_endpoint} (prefix {a.prefix}); sim pid {bench.sim.pid}, bridge pid {bench.bridge.pid}",
                  flush=True)
        extra = list(args.fly_arg)
        if args.live:  # a free port, so a second bench (or a test's) does not collide on 8765
            extra += ["--live", "--live-port", str(free_local_port(socket.SOCK_STREAM))]
        app = bench.start_app(extra, capture=False)
        rc = app.proc.wait()
        if rc < 0:
            print(f"slung bench: the app was stopped by signal {-rc}", file=sys.stderr)
            rc = 1
    except BenchError as e:
        print(f"slung bench: {e}", file=sys.stderr)
        rc = 1
    except KeyboardInterrupt:
        print("slung bench: stopped", file=sys.stderr)
        rc = 1
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # the teardown itself is not interruptible
        try:
            bench.stop()
        finally:
            signal.signal(signal.SIGINT, old_int)
            signal.signal(signal.SIGTERM, old_term)
    failed = _copy_failures(bench)
    for line in failed:
        print(f"slung bench: cannot write {line.split(' stops early')[0]} in {bench.run_dir}: the copy stopped "
              f"there{line.split('stops early')[1]} (the process ran on)", file=sys.stderr, flush=True)
    for line in (_px4_summary_lines(bench) if px4_sih else _hil_summary_lines(bench) if px4_hil
                 else _summary_lines(bench, failed)):
        print(line)
    return rc
