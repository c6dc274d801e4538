"""``slung sim``: the simulator in real time, with a PX4-like MAVLink endpoint on one side and
the mocap (QTM RT protocol server, or a direct zenoh publisher) on the other.

The parts are assembled by :func:`sim.bench.runtime.build`; this module parses and checks the
options, runs until stopped and prints the figures.

``--autopilot px4 --px4 PATH``: instead of the PX4-like vehicle, a real PX4 SITL build flies the
physics through PX4's simulator MAVLink interface (:mod:`sim.bench.hil_runtime`,
``docs/px4-hil.md``); the mocap side is the same.

Runs until Ctrl-C / SIGTERM (or ``--duration``), then stops every thread and socket and,
with ``--stats-json``, writes its figures (deadline misses, setpoint stream, counters).
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import threading
import time


from app.plumbing.gc_watch import freeze_startup_objects
from app.plumbing.jsonsafe import write_json
from app.plumbing.options import UsageError, check_option, check_output_file
from sim.bench.runtime import DEFAULT_ALLOWED_SYSID, SimRuntime, build

#: Physics tick [Hz]: PX4 SIH runs its physics and rate control at 250 Hz; setpoints faster
#: than the tick add nothing. Each tick advances the simulator by tick / SimParams.dt_s steps.
DEFAULT_TICK_HZ = 250.0


def _sysid_or_any(text: str):
    if text.strip().lower() == "any":
        return "any"
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a system id 1..255 or 'any', got {text!r}") from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    a = parser.add_argument_group("autopilot")
    a.add_argument("--autopilot", choices=("emulated", "px4"), default="emulated",
                   help="emulated: the PX4-like bench vehicle with its MAVLink endpoint (default); px4: a real PX4 "
                        "SITL (--px4) flies the physics through PX4's simulator MAVLink interface (HIL_SENSOR / "
                        "HIL_ACTUATOR_CONTROLS over TCP 4560+instance, lockstep); the mocap side is the same, PX4's "
                        "own offboard link is UDP 14540+instance (the MAVLink options below do not apply)")
    a.add_argument("--px4", default=None, metavar="PATH",
                   help="with --autopilot px4: the px4 binary of your own PX4 SITL build (default $SLUNG_PX4_SITL)")
    a.add_argument("--px4-instance", type=int, default=None, metavar="N",
                   help="with --autopilot px4: PX4 instance 0..9 (its ports shift by N; default the first free of 3..9)")
    a.add_argument("--px4-dir", default=None, metavar="DIR",
                   help="with --autopilot px4: PX4's working folder, absent or empty (PX4 writes its ULog under "
                        "DIR/log/, its console goes to DIR.log; default flight_logs/sim-px4-STAMP/px4)")
    a.add_argument("--px4-airframe", default=None, metavar="FILE",
                   help="with --autopilot px4: PX4 parameters of the airframe from FILE instead of the bench "
                        "airframe made from the scenario's vehicle (sim/px4/airframes/slung_bench_quad.params for "
                        "the default one)")
    a.add_argument("--px4-params", default=None, metavar="FILE",
                   help="with --autopilot px4: more PX4 parameters from a file (NAME VALUE lines or a "
                        "QGroundControl .params export), after the airframe, before --px4-param")
    a.add_argument("--px4-ready-timeout", type=float, default=90.0, metavar="S",
                   help="with --autopilot px4: wall seconds PX4 may take to connect and finish its start-up (default 90)")
    a.add_argument("--hil-gps-hz", type=float, default=0.0, metavar="HZ",
                   help="with --autopilot px4: also send HIL_GPS at HZ (default 0: none, a mocap lab has no GNSS)")
    a.add_argument("--hil-stall-timeout", type=float, default=10.0, metavar="S",
                   help="with --autopilot px4: end with an error when PX4 sends no motor outputs for S wall seconds "
                        "in lockstep (default 10)")
    g = parser.add_argument_group("scenario")
    g.add_argument("--scenario", metavar="NAME|FILE",
                   help="built-in scenario name (sim/scenarios: hover, gust, ...) or TOML file: its vehicle, load, "
                        "disturbance, wind and mocap tables set the simulated plant (the vehicle starts landed)")
    g.add_argument("--param", action="append", default=[], metavar="KEY=VALUE",
                   help="override one simulator parameter, dotted key, JSON value, e.g. load.mass_kg=0.2 "
                        "or wind.mean_m_s=[1,0,0] (repeatable)")
    g.add_argument("--px4-profile", choices=("vision-only", "stock"), default="vision-only",
                   help="PX4 parameters the bench vehicle boots with: 'vision-only' the motion-capture lab's "
                        "(EKF2 on the mocap pose alone; default), 'stock' PX4's shipped defaults (vision ignored)")
    g.add_argument("--px4-param", action="append", default=[], metavar="NAME=VALUE",
                   help="initial value of a PX4 parameter, e.g. COM_OBL_RC_ACT=5 (repeatable; with --autopilot px4 "
                        "set by PX4's PX4_PARAM_ hook after the airframe)")
    g.add_argument("--start-xy", default="0,0", metavar="X,Y",
                   help="where the vehicle stands at start, world frame x,y [m] (z up; default 0,0)")
    g.add_argument("--start-yaw-deg", type=float, default=0.0,
                   help="heading at start, world frame (z up, from +x counter-clockwise) [deg]")
    g.add_argument("--seed", type=int, default=0, help="random seed of noise, wind and dropouts (default 0)")
    g.add_argument("--telemetry", choices=("ekf", "truth"), default="ekf",
                   help="what the vehicle reports and its autonomous modes fly on: ekf = a model of EKF2 fusing "
                        "vision (lagged, noisy: sim.px4.ekf_model), truth = the simulator's state (default ekf)")
    g.add_argument("--speed", type=float, default=1.0, help="simulated seconds per wall second (default 1)")
    g.add_argument("--tick-hz", type=float, default=DEFAULT_TICK_HZ, help="physics/control tick (default 250)")
    g.add_argument("--rt-priority", type=int, default=0, metavar="N",
                   help="run the physics thread, the QTM server's loop (it times the mocap frames) and the MAVLink "
                        "endpoint SCHED_FIFO at priority N (1..99; needs CAP_SYS_NICE; a refusal is reported and "
                        "they run at normal priority; default 0: off)")
    g.add_argument("--fault-port", type=int, default=None, metavar="PORT",
                   help="take fault-injection commands on this UDP port of 127.0.0.1 (0: any; see sim/bench/faults.py)")
    g.add_argument("--duration", type=float, default=0.0, metavar="S", help="stop after S wall seconds (0: until stopped)")
    m = parser.add_argument_group("MAVLink")
    m.add_argument("--mavlink-host", default="127.0.0.1", help="where the offboard computer listens (default 127.0.0.1)")
    m.add_argument("--mavlink-port", type=int, default=14540, help="offboard port the vehicle sends to (MAVSDK udpin, default 14540)")
    m.add_argument("--mavlink-bind", default="127.0.0.1:14580", metavar="HOST:PORT",
                   help="local UDP address of the vehicle (default 127.0.0.1:14580; port 0: any)")
    m.add_argument("--gcs-port", type=int, default=0, help="also send telemetry to this port on --mavlink-host (e.g. 14550; 0: off)")
    m.add_argument("--mavlink-max-peers", type=int, default=None, metavar="N",
                   help="other senders of valid MAVLink that also get telemetry, at most N (default 8)")
    m.add_argument("--mavlink-peer-timeout", type=float, default=None, metavar="S",
                   help="stop sending telemetry to a peer silent for S seconds (default 5)")
    m.add_argument("--mavlink-allow-sysid", type=_sysid_or_any, action="append", default=[], metavar="ID|any",
                   help=f"accept MAVLink only from this system id (repeatable; default {DEFAULT_ALLOWED_SYSID}, "
                        "MAVSDK's own, i.e. the flight app; 'any': any system but the vehicle's own)")
    q = parser.add_argument_group("mocap")
    q.add_argument("--mocap", choices=("qtm", "zenoh", "none"), default="qtm",
                   help="qtm: serve the QTM RT protocol (run `slung bridge` against it); zenoh: publish frames "
                        "directly; none: no mocap (default qtm)")
    q.add_argument("--qtm-host", default="127.0.0.1", help="QTM server bind address (default 127.0.0.1)")
    q.add_argument("--qtm-port", type=int, default=22223, help="QTM server port (default 22223; 0: any)")
    q.add_argument("--qtm-password", default=None, metavar="PASSWORD",
                   help="password QTM's takecontrol must give (default: none set, any accepted, as QTM without one)")
    q.add_argument("--qtm-axis-up", default="+Z", choices=("+Z", "+Y"),
                   help="the axis the QTM set-up calls up (default +Z, the project's; +Y: a y-up calibration, "
                        "y and z swapped as QTM would serve them, to try the app's pre-flight against)")
    q.add_argument("--vehicle-body", default="vehicle", help="QTM 6D body name of the vehicle (default vehicle)")
    q.add_argument("--load-body", default="load", help="QTM name of the load (3D marker or 6D body, default load)")
    q.add_argument("--mocap-pump", choices=("loop", "thread"), default="loop",
                   help="with --mocap qtm, who sends each frame at its time: loop = a timer on the QTM server's "
                        "event loop (one wake-up per frame), thread = a pump thread of its own (three wake-ups in "
                        "two threads per frame); the same frames at the same times (default loop)")
    q.add_argument("--prefix", default=None, help="zenoh key prefix for --mocap zenoh (default slung)")
    from mocap_bridge import zenoh_config

    zenoh_config.add_arguments(parser)
    o = parser.add_argument_group("output")
    o.add_argument("--stats-json", metavar="FILE", help="write figures (deadline misses, setpoint stream) at exit")
    o.add_argument("--stats-setpoint-times", action="store_true",
                   help="also write the receive time (CLOCK_MONOTONIC ns) of every SET_ATTITUDE_TARGET")
    o.add_argument("--stats-mocap-times", action="store_true",
                   help="also write, per mocap frame sent, its number, send time and capture time on the wall "
                        "clock (CLOCK_MONOTONIC ns), for end-to-end latency figures")
    o.add_argument("--status-period", type=float, default=0.0, metavar="S", help="print a status line every S s (0: off)")
    o.add_argument("--quiet", action="store_true", help="print only errors")


def check_arguments(args: argparse.Namespace) -> None:
    """The plain option checks, before anything starts (UsageError naming the option)."""
    if not (math.isfinite(args.speed) and 0.05 <= args.speed <= 20.0):
        raise UsageError(f"--speed {args.speed}: must be in [0.05, 20]")
    if not (math.isfinite(args.tick_hz) and 50.0 <= args.tick_hz <= 2000.0):
        raise UsageError(f"--tick-hz {args.tick_hz}: must be in [50, 2000]")
    check_option("--duration", args.duration, lo=0.0, lo_open=False)  # 0: until stopped
    check_option("--status-period", args.status_period, lo=0.0, lo_open=False)
    check_option("--start-yaw-deg", args.start_yaw_deg)
    if not 0 <= args.rt_priority <= 99:
        raise UsageError(f"--rt-priority must be in 0..99, got {args.rt_priority}")
    for opt, port in (("--mavlink-port", args.mavlink_port), ("--gcs-port", args.gcs_port), ("--qtm-port", args.qtm_port)):
        if not 0 <= port <= 65535:
            raise UsageError(f"{opt} must be in 0..65535, got {port}")
    if args.mavlink_port == 0:
        raise UsageError("--mavlink-port must be in 1..65535 (the port the offboard computer listens on), got 0")
    if args.mavlink_max_peers is not None and not 0 <= args.mavlink_max_peers <= 64:
        raise UsageError(f"--mavlink-max-peers must be in 0..64, got {args.mavlink_max_peers}")
    if args.mavlink_peer_timeout is not None:
        check_option("--mavlink-peer-timeout", args.mavlink_peer_timeout, lo=0.0)
    for sid in args.mavlink_allow_sysid:
        if sid != "any" and not 1 <= sid <= 255:
            raise UsageError(f"--mavlink-allow-sysid must be in 1..255 or 'any', got {sid}")
    if "any" in args.mavlink_allow_sysid and len(args.mavlink_allow_sysid) > 1:
        raise UsageError("--mavlink-allow-sysid any cannot be combined with system ids")
    if args.fault_port is not None and not 0 <= args.fault_port <= 65535:
        raise UsageError(f"--fault-port must be in 0..65535, got {args.fault_port}")
    check_output_file(args.stats_json, "--stats-json")
    if getattr(args, "autopilot", "emulated") == "px4":
        if args.fault_port is not None:
            raise UsageError("--fault-port: applies to --autopilot emulated only (the fault injector acts on the "
                             "emulated vehicle's link)")
        if args.px4_instance is not None and not 0 <= args.px4_instance <= 9:
            raise UsageError(f"--px4-instance must be in 0..9, got {args.px4_instance}")
        check_option("--px4-ready-timeout", args.px4_ready_timeout, lo=0.0)
        check_option("--hil-gps-hz", args.hil_gps_hz, lo=0.0, lo_open=False)
        check_option("--hil-stall-timeout", args.hil_stall_timeout, lo=0.0)
    elif args.px4 or args.px4_instance is not None or args.px4_dir or args.px4_airframe or args.px4_params:
        raise UsageError("--px4, --px4-instance, --px4-dir, --px4-airframe, --px4-params: apply to --autopilot px4 only")


def _running(log) -> None:
    """The start of the run, once everything is built: everything built so far lives until exit,
    so the collector stops re-scanning it (full collections otherwise pause every thread, the
    physics included); threads hand the interpreter over every 0.5 ms instead of 5 ms, so a
    setpoint that arrives while the physics thread computes waits at most about that long."""
    freeze_startup_objects()
    sys.setswitchinterval(0.0005)
    log("slung sim: running (Ctrl-C stops)")


def run(args: argparse.Namespace) -> int:
    """Build the runtime (the emulated vehicle, or with ``--autopilot px4`` the physics as a real
    PX4 SITL's simulator, :mod:`sim.bench.hil_runtime`), serve until stopped, print the figures.
    Exit code 2 on bad input, 1 when it could not start or stopped on an error."""
    px4 = getattr(args, "autopilot", "emulated") == "px4"
    log = (lambda *a, **k: None) if args.quiet else (lambda *a, **k: print(*a, **k, flush=True))
    stop = threading.Event()

    def on_signal(signum, _frame):
        stop.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    rt = None
    try:
        try:
            check_arguments(args)
            if px4:
                from sim.bench import hil_runtime

                rt = hil_runtime.build(args, log)
            else:
                rt = build(args, log)
        except (ValueError, KeyError, OSError) as exc:
            # str(KeyError) is the repr of its message: print the message itself
            msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
            print(f"slung sim: {msg}", file=sys.stderr)
            return 2
        except RuntimeError as exc:  # PX4 did not come up
            print(f"slung sim: {exc}", file=sys.stderr)
            return 1
        _running(log)
        return (_serve_px4 if px4 else _serve_emulated)(args, rt, stop, log)
    finally:
        if rt is not None:
            rt.stop()
        for s, h in old.items():
            signal.signal(s, h)


def _serve_emulated(args: argparse.Namespace, rt: SimRuntime, stop: threading.Event, log) -> int:
    """The emulated vehicle's run until ``stop`` (or the physics thread ends: ``--duration``)."""
    next_status = time.monotonic() + args.status_period if args.status_period > 0 else math.inf
    rc = 0
    while not stop.is_set():
        now = time.monotonic()
        if not rt.physics.alive:
            if rt.physics.ended:
                break
            print(f"slung sim: physics stopped: {rt.physics.error!r}", file=sys.stderr)
            rc = 1
            break
        if now >= next_status:
            next_status += args.status_period
            log(_status_line(rt))
        stop.wait(min(0.02 if args.duration > 0 else 0.1, max(0.0, next_status - now)))
    rt.stop()
    fig = rt.figures()
    if args.stats_setpoint_times:
        fig["setpoint_rx_ns"] = rt.endpoint.setpoint_log.times_ns().tolist()
    if args.stats_mocap_times and rt.pump is not None and rt.pump.times is not None:
        t = rt.pump.times
        fig["mocap_tx"] = {"frame_number": [r[0] for r in t], "sent_ns": [r[1] for r in t],
                           "capture_ns": [r[2] for r in t]}
    write_json(args.stats_json, fig)
    ph = fig["physics"]
    sp = fig["setpoints"]
    log(f"slung sim: stopped at t = {fig['sim_time_s']:.2f} s; ticks {ph['ticks']}, deadline misses "
        f"{ph['deadline_misses']} ({ph['deadline_miss_pct']:.3f} %); setpoints {sp['count']}"
        + (f" at {sp['setpoint_rate_hz']:.1f} Hz, jitter p99 {sp['jitter_p99_ms']:.3f} ms" if sp["count"] >= 3 else ""))
    return rc


def _serve_px4(args: argparse.Namespace, rt, stop: threading.Event, log) -> int:
    """The HIL simulator's run until ``stop``, ``--duration`` wall seconds, or the HIL link's end."""
    t_end = time.monotonic() + args.duration if args.duration > 0 else math.inf
    next_status = time.monotonic() + args.status_period if args.status_period > 0 else math.inf
    rc = 0
    while not stop.is_set():
        now = time.monotonic()
        if not rt.alive:
            if rt.error is not None:
                print(f"slung sim: the HIL link failed: {rt.error}", file=sys.stderr)
                rc = 1
            else:
                log(f"slung sim: {rt.hil.stats.ended}")
            break
        if now >= t_end:
            break
        if now >= next_status:
            next_status += args.status_period
            log(rt.status_line())
        stop.wait(min(0.1, max(0.0, min(next_status, t_end) - now)))
    rt.stop()
    fig = rt.figures()
    write_json(args.stats_json, fig)
    h = fig["hil"]
    log(f"slung sim: stopped at t = {fig['sim_time_s']:.2f} s; lockstep steps {h['steps']} (free-run "
        f"{h['free_run_steps']}), PX4 outputs {h['actuator_msgs']}, late steps {h['late_steps']}, behind max "
        f"{h['behind_max_s'] * 1e3:.1f} ms, real-time ratio "
        + (f"{h['realtime_ratio']:.3f}" if h["realtime_ratio"] else "-")
        + f"; PX4 warnings {len(fig['px4']['warnings'])}, ULog {', '.join(fig['px4']['ulogs']) or 'none'}")
    return rc


def _status_line(rt: SimRuntime) -> str:
    s = rt.vehicle.snapshot
    c = rt.vehicle.commander
    from sim.px4.commander import NAV_NAMES

    ph = rt.physics.counts()  # not figures(): its percentiles would stall the physics thread
    p = s.pos_ned_m
    st = s.sim_state  # the same instant as the snapshot (the physics thread owns the simulator)
    cable = "taut" if st.cable_taut else "slack"
    if not st.has_load:
        cable = "none (no load)"
    elif st.load_on_ground:
        cable += ", load on floor"
    line = (f"t={s.t_s:7.2f}s {'ARMED' if s.armed else 'disarmed'} {NAV_NAMES[c.nav]:8s} "
            f"pos_ned=({p[0]:+.2f},{p[1]:+.2f},{p[2]:+.2f}) m thrust={s.command.thrust_norm:.2f} (0..1) "
            f"cable {cable} vision={'ok' if s.vision_ok else 'NO'} "
            f"deadline misses {ph['deadline_misses']} ({ph['deadline_miss_pct']:.2f} %)")
    rx = rt.endpoint.rx  # plain counters of the MAVLink thread: reading them costs nothing
    line += (f" mavlink rx {rx.messages} msgs, bad {rx.bad_bytes} B in {rx.bad_datagrams} datagrams, "
             f"peers {len(rt.endpoint.peers)}")
    if rt.qtm is not None:
        line += f" qtm clients streaming {rt.qtm.streaming_clients}"
    return line


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="slung sim", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
