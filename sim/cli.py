"""``slung sim``: the simulator in real time, with a PX4-like MAVLink endpoint on one side and
the mocap (QTM RT protocol server, or a direct zenoh publisher) on the other.

Threads: physics (deadline schedule, :mod:`sim.realtime`), MAVLink I/O
(:mod:`sim.px4.mavlink_endpoint`), mocap pump (this module) and the QTM server's own event
loop. The physics never waits on I/O: the other threads read immutable snapshots.

Runs until Ctrl-C / SIGTERM (or ``--duration``), then stops every thread and socket and,
with ``--stats-json``, writes its figures (deadline misses, setpoint stream, counters).
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import queue
import signal
import sys
import threading
import time
from dataclasses import dataclass

import numpy as np

from app.commands.common import UsageError, check_option, check_output_file, write_json
from app.core.mocap_types import ROLE_LOAD, ROLE_VEHICLE, MocapFrame

#: Physics tick [Hz]: PX4 SIH runs its physics and rate control at 250 Hz; setpoints faster
#: than the tick add nothing. Each tick advances the simulator by tick / SimParams.dt_s steps.
DEFAULT_TICK_HZ = 250.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("scenario")
    g.add_argument("--scenario", metavar="NAME|FILE",
                   help="built-in scenario name (sim/scenarios: hover, gust, ...) or TOML file: its vehicle, load, "
                        "disturbance, wind and mocap tables set the simulated plant (the vehicle starts landed)")
    g.add_argument("--param", action="append", default=[], metavar="KEY=VALUE",
                   help="override one simulator parameter, dotted key, JSON value, e.g. load.mass_kg=0.2 "
                        "or wind.mean_m_s=[1,0,0] (repeatable)")
    g.add_argument("--px4-param", action="append", default=[], metavar="NAME=VALUE",
                   help="initial value of a PX4 parameter, e.g. COM_OBL_RC_ACT=5 (repeatable)")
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
                   help="run the physics thread SCHED_FIFO at priority N (1..99; needs CAP_SYS_NICE; default 0: off)")
    g.add_argument("--fault-port", type=int, default=None, metavar="PORT",
                   help="take fault-injection commands on this UDP port of 127.0.0.1 (0: any; see sim/faults.py)")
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
    m.add_argument("--mavlink-allow-sysid", type=int, action="append", default=[], metavar="ID",
                   help="accept MAVLink only from this system id (repeatable; default: any but the vehicle's own)")
    q = parser.add_argument_group("mocap")
    q.add_argument("--mocap", choices=("qtm", "zenoh", "none"), default="qtm",
                   help="qtm: serve the QTM RT protocol (run `slung bridge` against it); zenoh: publish frames "
                        "directly; none: no mocap (default qtm)")
    q.add_argument("--qtm-host", default="127.0.0.1", help="QTM server bind address (default 127.0.0.1)")
    q.add_argument("--qtm-port", type=int, default=22223, help="QTM server port (default 22223; 0: any)")
    q.add_argument("--qtm-password", default=None, metavar="PASSWORD",
                   help="password QTM's takecontrol must give (default: none set, any accepted, as QTM without one)")
    q.add_argument("--vehicle-body", default="vehicle", help="QTM 6D body name of the vehicle (default vehicle)")
    q.add_argument("--load-body", default="load", help="QTM name of the load (3D marker or 6D body, default load)")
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


# ---------------------------------------------------------------------------- configuration
def _parse_kv(text: str, what: str) -> tuple[str, str]:
    k, eq, v = text.partition("=")
    if not eq or not k.strip() or not v.strip():
        raise ValueError(f"{what} {text!r}: expected KEY=VALUE")
    return k.strip(), v.strip()


def _nested(d: dict, dotted: str, value) -> None:
    parts = dotted.split(".")
    for p in parts[:-1]:
        d = d.setdefault(p, {})
        if not isinstance(d, dict):
            raise ValueError(f"--param {dotted}: {p!r} is not a section")
    d[parts[-1]] = value


def sim_params_from_args(scenario: str | None, overrides: list[str]):
    """SimParams of ``--scenario`` (a built-in name or a TOML file, :mod:`sim.scenarios`) with the
    ``--param`` overrides (ValueError naming the bad one)."""
    from sim.params import SimParams

    d: dict = {}
    for item in overrides:
        k, v = _parse_kv(item, "--param")
        try:
            val = json.loads(v)
        except json.JSONDecodeError:
            val = v
        _nested(d, k, val)
    if scenario:
        from sim.scenarios import load_scenario

        return load_scenario(scenario, d or None).sim
    return SimParams.from_dict(d)


def parse_host_port(text: str, what: str) -> tuple[str, int]:
    host, colon, port = text.rpartition(":")
    if not colon or not host:
        raise ValueError(f"{what} {text!r}: expected HOST:PORT")
    try:
        p = int(port)
    except ValueError:
        raise ValueError(f"{what} {text!r}: port is not an integer") from None
    if not 0 <= p <= 65535:
        raise ValueError(f"{what} {text!r}: port outside 0..65535")
    return host, p


# ---------------------------------------------------------------------------- mocap side
class MocapPump:
    """Carries mocap frames from the physics thread to a sink on its own thread, each at its
    own time.

    The physics thread calls :meth:`feed` with every new simulator state: the simulator's
    :class:`sim.mocap_model.MocapModel` captures the frames due (noise, dropouts) and hands
    over those that become available within the next ``horizon_s`` simulated seconds (one
    physics tick). The pump thread sends each one (``sink(frame)``: QTM server submit, or
    zenoh put) when its available time comes on the wall clock, so the stream has QTM's
    steady frame period and the configured latency, not the physics tick's granularity
    (at 200 Hz on 4 ms ticks frames would otherwise come 4 or 8 ms apart and up to a tick
    late). Publishing never delays the physics.

    Simulated time maps to the wall clock affinely, ``wall = offset + t / speed`` (the physics
    thread runs on a drift-free deadline schedule). ``offset`` is the earliest
    ``now - t / speed`` seen at a feed, so a tick that ran late does not delay every later
    frame; when the physics has fallen behind the map by more than ``resync_s`` (a stall,
    after which the deadline schedule re-anchors too), the map is re-anchored at now. A
    frame already late is sent at once. ``clock`` and ``wait`` (``wait(timeout_s)``
    returning True on stop) are injectable for tests.

    With ``record_times`` the pump keeps, per frame sent, ``(frame_number, sent_ns,
    capture_ns)``: the send time and the capture instant on ``time.monotonic_ns``'s clock (the
    capture mapped through the same affine map, so ``sent - capture`` is the modelled latency
    plus the pump's own lateness).
    """

    def __init__(self, model, sink, *, speed: float = 1.0, horizon_s: float = 0.0, resync_s: float = 0.05,
                 clock=time.monotonic, wait=None, record_times: bool = False):
        if not (math.isfinite(speed) and speed > 0.0):
            raise ValueError(f"MocapPump speed must be > 0, got {speed!r}")
        self._model = model
        self._sink = sink
        self.speed = float(speed)
        self.horizon_s = float(horizon_s)
        self.resync_s = float(resync_s)
        self._clock = clock
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._stop = threading.Event()
        self._wait = wait if wait is not None else self._stop.wait
        self._offset: float | None = None  # wall - t / speed [s]
        self.frames_sent = 0
        self.resyncs = 0
        self.errors = 0
        self.last_error: str | None = None
        self._thread = threading.Thread(target=self._run, name="mocap-pump", daemon=True)
        self.times: list[tuple[int, int, int]] | None = [] if record_times else None
        self._capture_offset_s = getattr(getattr(model, "params", None), "clock_offset_us", 0) * 1e-6

    def start(self) -> "MocapPump":
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._q.put(None)
        self._thread.join(timeout=2.0)

    def wall_time_of(self, t_s: float) -> float:
        """Wall clock time [s, ``clock``'s scale] of simulated time ``t_s`` (after the first feed)."""
        return self._offset + t_s / self.speed

    def feed(self, state) -> None:
        """Physics thread: poll the model with the new state, queue what becomes available
        before the next tick, each with its wall-clock send time."""
        off = self._clock() - state.t_s / self.speed
        if self._offset is None or off < self._offset:
            self._offset = off  # first feed, or this tick was earlier than the map: tighter
        elif off - self._offset > self.resync_s:
            self._offset = off  # the physics fell behind (stall): re-anchor
            self.resyncs += 1
        for avail_t, frame in self._model.poll(state, self.horizon_s):
            capture = self.wall_time_of(frame.capture_time_us * 1e-6 - self._capture_offset_s) if self.times is not None else 0.0
            self._q.put((self.wall_time_of(avail_t), frame, capture))

    def _run(self) -> None:
        while not self._stop.is_set():
            item = self._q.get()
            if item is None:
                break
            due, frame, capture = item
            rem = due - self._clock()
            if rem > 0.0 and self._wait(rem):
                break  # stopped while waiting
            try:
                self._sink(frame)
                self.frames_sent += 1
                if self.times is not None:
                    self.times.append((frame.frame_number, time.monotonic_ns(), int(capture * 1e9)))
            except Exception as exc:  # keep pumping; counted and shown at exit
                self.errors += 1
                self.last_error = f"{type(exc).__name__}: {exc}"


# ---------------------------------------------------------------------------- the runner
@dataclass
class SimRuntime:
    """Everything `slung sim` started, so it can be stopped in the right order."""

    vehicle: object
    endpoint: object
    physics: object
    pump: MocapPump | None = None
    qtm: object | None = None
    zenoh_session: object | None = None
    zenoh_pub: object | None = None
    faults: object | None = None
    fault_control: object | None = None

    def stop(self) -> None:
        if self.fault_control is not None:
            self.fault_control.stop()
        if self.pump is not None:
            self.pump.stop()
        self.physics.stop()
        self.endpoint.stop()
        if self.qtm is not None:
            self.qtm.stop_thread()
        if self.zenoh_pub is not None:
            try:
                self.zenoh_pub.undeclare()
            except Exception:
                pass
        if self.zenoh_session is not None:
            self.zenoh_session.close()

    def figures(self) -> dict:
        ep = self.endpoint
        fig = {
            "physics": self.physics.figures(),
            "setpoints": ep.setpoint_figures(),
            "mavlink": {**ep.rx_figures(), "tx": ep.tx_count, "tx_errors": ep.tx_errors},
            "commander": vars(self.vehicle.commander.stats).copy(),
            "sim_time_s": self.vehicle.snapshot.t_s,
        }
        if self.pump is not None:
            fig["mocap"] = {"frames_sent": self.pump.frames_sent, "resyncs": self.pump.resyncs, "errors": self.pump.errors,
                            "last_error": self.pump.last_error}
        if self.faults is not None:
            fig["faults"] = self.faults.figures()
        return fig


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
        if not 1 <= sid <= 255:
            raise UsageError(f"--mavlink-allow-sysid must be in 1..255, got {sid}")
    if args.fault_port is not None and not 0 <= args.fault_port <= 65535:
        raise UsageError(f"--fault-port must be in 0..65535, got {args.fault_port}")
    check_output_file(args.stats_json, "--stats-json")


def build(args: argparse.Namespace, log=print) -> SimRuntime:
    """Construct and start every part from parsed arguments (ValueError on bad input)."""
    from sim.px4.bench_vehicle import BenchVehicle
    from sim.px4.mavlink_endpoint import EndpointConfig, MavlinkEndpoint
    from sim.px4.params import ParamStore
    from sim.realtime import PhysicsThread
    from sim.params import check_liftable
    from sim.simulator import Simulator

    check_arguments(args)
    sim_params = sim_params_from_args(args.scenario, args.param)
    check_liftable(sim_params)
    steps = round(1.0 / (args.tick_hz * sim_params.dt_s))
    if steps < 1 or abs(steps * sim_params.dt_s * args.tick_hz - 1.0) > 1e-6:
        raise ValueError(f"--tick-hz {args.tick_hz}: the tick must be a whole number of simulator steps (dt_s = {sim_params.dt_s})")
    px4_overrides = {}
    for item in args.px4_param:
        k, v = _parse_kv(item, "--px4-param")
        try:
            px4_overrides[k] = float(v)
        except ValueError:
            raise ValueError(f"--px4-param {item!r}: the value of {k} must be a number") from None
    # PX4's hover-thrust estimator converges to the vehicle's true hover thrust; start there.
    px4_overrides.setdefault("MPC_THR_HOVER", round(sim_params.hover_thrust_norm(with_load=True), 3))
    px4_overrides.setdefault("BAT1_N_CELLS", max(1, round(sim_params.disturbance.battery_full_v / 4.2)))
    params = ParamStore(px4_overrides)

    try:
        sx, sy = (float(v) for v in args.start_xy.split(","))
    except ValueError:
        raise ValueError(f"--start-xy {args.start_xy!r}: expected X,Y in metres") from None
    if not (math.isfinite(sx) and math.isfinite(sy)):
        raise ValueError(f"--start-xy {args.start_xy!r}: X and Y must be finite")
    from sim.simulator import InitialCondition

    initial = InitialCondition.landed(sim_params, vehicle_xy_m=(sx, sy), yaw_rad=math.radians(args.start_yaw_deg))
    sim = Simulator(sim_params, initial=initial, seed=args.seed)
    estimator = None
    if args.telemetry == "ekf":
        from sim.px4.ekf_model import VisionEkfModel

        estimator = VisionEkfModel(seed=args.seed)
    vehicle = BenchVehicle(sim, params, steps_per_tick=steps, estimator=estimator)
    bind = parse_host_port(args.mavlink_bind, "--mavlink-bind")
    targets = [(args.mavlink_host, args.mavlink_port)]
    if args.gcs_port:
        targets.append((args.mavlink_host, args.gcs_port))
    peer_opts = {}
    if args.mavlink_max_peers is not None:
        peer_opts["max_peers"] = args.mavlink_max_peers
    if args.mavlink_peer_timeout is not None:
        peer_opts["peer_timeout_s"] = args.mavlink_peer_timeout
    if args.mavlink_allow_sysid:
        peer_opts["allowed_sysids"] = tuple(args.mavlink_allow_sysid)
    ep_config = EndpointConfig(bind_host=bind[0], bind_port=bind[1], targets=tuple(targets), **peer_opts)
    endpoint = MavlinkEndpoint(vehicle, ep_config)
    physics = PhysicsThread(vehicle.tick, steps * sim_params.dt_s, speed=args.speed, rt_priority=args.rt_priority)
    rt = SimRuntime(vehicle=vehicle, endpoint=endpoint, physics=physics)
    try:
        endpoint.start()
        host, port = endpoint.local_address
        log(f"slung sim: MAVLink udp {host}:{port} -> " + ", ".join(f"{h}:{p}" for h, p in targets)
            + f"  (MAVSDK: add_any_connection(\"udpin://{args.mavlink_host}:{args.mavlink_port}\"))")
        log(f"slung sim: physics {args.tick_hz:g} Hz x {steps} steps of {sim_params.dt_s * 1e3:g} ms, speed {args.speed:g}, seed {args.seed}, "
            f"telemetry {'EKF2 vision-fusion model' if estimator is not None else 'truth'}")
        if args.mocap != "none":
            from sim.mocap_model import MocapModel, mocap_roles

            model = MocapModel(sim_params.mocap, seed=args.seed, roles=mocap_roles(sim_params))
            if args.mocap == "qtm":
                from sim.qtm_server import QtmServer

                has_load = sim_params.load.enabled
                marker = sim_params.mocap.load_is_marker
                bodies = [args.vehicle_body] if marker or not has_load else [args.vehicle_body, args.load_body]
                markers = [args.load_body] if marker and has_load else []
                rt.qtm = QtmServer(bodies, markers, host=args.qtm_host, port=args.qtm_port,
                                   capture_rate_hz=sim_params.mocap.rate_hz, password=args.qtm_password).start_in_thread()
                sink = _qtm_sink(rt.qtm, marker)
                load_desc = (f", {'3D marker' if marker else '6D body'} {args.load_body!r}" if has_load
                             else "; no load (load.enabled = false)")
                log(f"slung sim: QTM RT server tcp {args.qtm_host}:{rt.qtm.port} (6D body {args.vehicle_body!r}"
                    f"{load_desc}, {sim_params.mocap.rate_hz:g} Hz)  bridge: slung bridge --qtm "
                    f"{args.qtm_host}:{rt.qtm.port} --body vehicle={args.vehicle_body}"
                    + (f" --body load={args.load_body}" if has_load else ""))
            else:
                rt.zenoh_session, rt.zenoh_pub, key, desc = _zenoh_publisher(args)
                sink = _zenoh_sink(rt.zenoh_pub)
                log(f"slung sim: mocap frames on zenoh key {key} ({desc}), {sim_params.mocap.rate_hz:g} Hz")
            if args.fault_port is not None:
                from sim.faults import FaultControl, FaultInjector

                rt.faults = FaultInjector(sim, rt.qtm, clock_offset_us=sim_params.mocap.clock_offset_us)
                sink = rt.faults.wrap_sink(sink)
                vehicle.observers.append(rt.faults.on_tick)
                rt.fault_control = FaultControl(rt.faults, args.fault_port).start()
                log(f"slung sim: fault control udp 127.0.0.1:{rt.fault_control.port}")
            tick_s = steps * sim_params.dt_s
            # resync after the physics is 3 ticks behind its schedule (it re-anchors at 10)
            rt.pump = MocapPump(model, sink, speed=args.speed, horizon_s=tick_s, resync_s=3 * tick_s / args.speed,
                                record_times=getattr(args, "stats_mocap_times", False)).start()
            vehicle.observers.append(rt.pump.feed)
        else:
            log("slung sim: no mocap output (--mocap none): send ODOMETRY / VISION_POSITION_ESTIMATE yourself to arm")
        # Physics last, once every other thread is up: their start-up would cost it deadlines.
        physics.start()
        if args.rt_priority:
            time.sleep(0.05)
            log(f"slung sim: physics thread priority: {physics.rt_status}")
    except BaseException:
        rt.stop()
        raise
    return rt


def _qtm_sink(server, load_is_marker: bool = True):
    """Frame -> QtmServer.submit_frame: the vehicle is a 6D body; the load a labelled 3D
    marker (default) or a second 6D body; a frame without a load (a bare vehicle) has the
    vehicle only."""

    def sink(frame: MocapFrame) -> None:
        veh = frame.body(ROLE_VEHICLE)
        load = frame.body(ROLE_LOAD)
        if load is None:
            server.submit_frame(
                frame_number=frame.frame_number, capture_time_us=frame.capture_time_us,
                body_pos_world_m=np.array([veh.pos_world_m]), body_quat_wxyz=np.array([veh.quat_wxyz]),
                body_residual_mm=np.array([veh.residual_mm]),
            )
        elif load_is_marker:
            server.submit_frame(
                frame_number=frame.frame_number, capture_time_us=frame.capture_time_us,
                body_pos_world_m=np.array([veh.pos_world_m]), body_quat_wxyz=np.array([veh.quat_wxyz]),
                body_residual_mm=np.array([veh.residual_mm]),
                marker_pos_world_m=np.array([load.pos_world_m]), marker_residual_mm=np.array([load.residual_mm]),
            )
        else:
            server.submit_frame(
                frame_number=frame.frame_number, capture_time_us=frame.capture_time_us,
                body_pos_world_m=np.array([veh.pos_world_m, load.pos_world_m]),
                body_quat_wxyz=np.array([veh.quat_wxyz, load.quat_wxyz]),
                body_residual_mm=np.array([veh.residual_mm, load.residual_mm]),
            )

    return sink


def _zenoh_publisher(args):
    from mocap_bridge import keys, zenoh_config
    from mocap_bridge.bridge import declare_frame_publisher

    settings = zenoh_config.settings_from_args(args, default_role="listen")
    session = zenoh_config.open_session(settings)
    prefix = args.prefix or keys.DEFAULT_PREFIX
    # the bridge's publisher (key, encoding, real-time QoS): the app cannot tell the two apart
    pub = declare_frame_publisher(session, prefix)
    return session, pub, keys.frame_key(prefix), settings.describe()


def _zenoh_sink(pub):
    from mocap_bridge import codec

    def sink(frame: MocapFrame) -> None:
        # The sim is the capture system here: stamp the send time as the "bridge" receive time.
        f = MocapFrame(frame.frame_number, frame.capture_time_us, time.time_ns(), frame.bodies)
        pub.put(codec.encode_frame(f))

    return sink


def run(args: argparse.Namespace) -> int:
    log = (lambda *a, **k: None) if args.quiet else (lambda *a, **k: print(*a, **k, flush=True))
    stop = threading.Event()

    def on_signal(signum, _frame):
        stop.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        try:
            rt = build(args, log)
        except (ValueError, KeyError, OSError) as exc:
            # str(KeyError) is the repr of its message: print the message itself
            msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
            print(f"slung sim: {msg}", file=sys.stderr)
            return 2
        # Everything built so far lives until exit: keep the collector from re-scanning it
        # (full collections otherwise pause every thread, the physics included).
        gc.freeze()
        # Threads hand the interpreter over every 0.5 ms instead of 5 ms, so a setpoint that
        # arrives while the physics thread computes waits at most about that long.
        sys.setswitchinterval(0.0005)
        log("slung sim: running (Ctrl-C stops)")
        t_end = time.monotonic() + args.duration if args.duration > 0 else math.inf
        next_status = time.monotonic() + args.status_period if args.status_period > 0 else math.inf
        rc = 0
        while not stop.is_set():
            now = time.monotonic()
            if now >= t_end:
                break
            if not rt.physics.alive:
                print(f"slung sim: physics stopped: {rt.physics.error!r}", file=sys.stderr)
                rc = 1
                break
            if now >= next_status:
                next_status += args.status_period
                log(_status_line(rt))
            stop.wait(min(0.1, max(0.0, min(t_end, next_status) - now)))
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
    finally:
        for s, h in old.items():
            signal.signal(s, h)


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
