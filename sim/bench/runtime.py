"""``slung sim`` assembled: the bench vehicle, its MAVLink endpoint, the physics thread and the
mocap side, built from the command's parsed options and stopped in the right order.

Threads: physics (deadline schedule, :mod:`sim.bench.realtime`), MAVLink I/O
(:mod:`sim.px4.mavlink_endpoint`) and the QTM server's own event loop, which also sends each
mocap frame at its time (:mod:`sim.bench.mocap_pump`; ``--mocap-pump thread`` or ``--mocap
zenoh``: the pump's own thread). The physics never waits on I/O: the other threads read immutable
snapshots.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import dataclass, field

from slung_wire.checks import parse_host_port
from app.plumbing.options import UsageError
from app.plumbing.rtsched import request_fifo, rt_throttle
from sim.bench.mocap_pump import MocapPump, qtm_sink, zenoh_publisher, zenoh_sink

#: the one MAVLink system id the bench vehicle takes messages from by default: MAVSDK's own (the
#: flight app's link; a ground station or any other sender is refused unless allowed, ``slung sim
#: --mavlink-allow-sysid ID|any``)
DEFAULT_ALLOWED_SYSID = 245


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
    """SimParams of ``--scenario`` (a built-in name or a TOML file, :mod:`sim.scenarios.loader`) with the
    ``--param`` overrides (ValueError naming the bad one)."""
    from sim.physics.params import SimParams

    d: dict = {}
    for item in overrides:
        k, v = _parse_kv(item, "--param")
        try:
            val = json.loads(v)
        except json.JSONDecodeError:
            val = v
        _nested(d, k, val)
    if scenario:
        from sim.scenarios.loader import load_scenario

        return load_scenario(scenario, d or None).sim
    return SimParams.from_dict(d)


@dataclass(kw_only=True)
class MocapOutputs:
    """The mocap side a runtime started (:func:`start_mocap_output`, :func:`start_mocap_pump`):
    the pump, and the QTM RT server or the zenoh publisher with its session (None: not started)."""

    pump: MocapPump | None = None
    qtm: object | None = None
    zenoh_session: object | None = None
    zenoh_pub: object | None = None

    def stop_mocap_output(self) -> None:
        """Stop the QTM server's thread, or the zenoh publisher and its session; what was not
        started is skipped (the pump is its owner's to stop, before the physics)."""
        if self.qtm is not None:
            self.qtm.stop_thread()
        if self.zenoh_pub is not None:
            try:
                self.zenoh_pub.undeclare()
            except Exception:  # noqa: BLE001 - shutdown: the session is closed next either way
                pass
        if self.zenoh_session is not None:
            self.zenoh_session.close()


@dataclass
class SimRuntime(MocapOutputs):
    """Everything `slung sim` started, so it can be stopped in the right order."""

    vehicle: object
    endpoint: object
    physics: object
    faults: object | None = None
    fault_control: object | None = None
    #: thread name -> what became of its real-time priority request (``--rt-priority``)
    rt_status: dict = field(default_factory=dict)
    _stopped: bool = False

    def stop(self) -> None:
        """Stop every part (idempotent)."""
        if self._stopped:
            return
        self._stopped = True
        if self.fault_control is not None:
            self.fault_control.stop()
        if self.pump is not None:
            self.pump.stop()
        self.physics.stop()
        self.endpoint.stop()
        self.stop_mocap_output()

    def figures(self) -> dict:
        ep = self.endpoint
        fig = {
            "physics": self.physics.figures(),
            "setpoints": ep.setpoint_figures(),
            "mavlink": {**ep.rx_figures(), "tx": ep.tx_count, "tx_errors": ep.tx_errors},
            "commander": vars(self.vehicle.commander.stats).copy(),
            "sim_time_s": self.vehicle.snapshot.t_s,
            "rt_priority": dict(self.rt_status) or "off",
        }
        if self.pump is not None:
            fig["mocap"] = {"frames_sent": self.pump.frames_sent, "resyncs": self.pump.resyncs, "errors": self.pump.errors,
                            "last_error": self.pump.last_error, "pump": "thread" if self.pump._loop is None else "loop",
                            "loop_wakeups_by_physics": self.pump.pokes}
        if self.faults is not None:
            fig["faults"] = self.faults.figures()
        return fig


def build(args: argparse.Namespace, log=print) -> SimRuntime:
    """Construct and start every part from parsed arguments (ValueError on bad input)."""
    from sim.px4.bench_vehicle import BenchVehicle
    from sim.px4.mavlink_endpoint import EndpointConfig, MavlinkEndpoint
    from sim.px4.params import ParamStore
    from sim.bench.realtime import PhysicsThread
    from sim.physics.params import check_liftable
    from sim.physics.simulator import Simulator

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
    params = ParamStore(px4_overrides, profile=getattr(args, "px4_profile", "vision-only"))

    try:
        sx, sy = (float(v) for v in args.start_xy.split(","))
    except ValueError:
        raise ValueError(f"--start-xy {args.start_xy!r}: expected X,Y in metres") from None
    if not (math.isfinite(sx) and math.isfinite(sy)):
        raise ValueError(f"--start-xy {args.start_xy!r}: X and Y must be finite")
    from sim.physics.simulator import InitialCondition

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
    # the safe default: MAVLink only from MAVSDK's system id (the app); 'any': any system but
    # the vehicle's own (allowed_sysids empty)
    allow = list(getattr(args, "mavlink_allow_sysid", None) or [DEFAULT_ALLOWED_SYSID])
    bad = [s for s in allow if s != "any" and not (isinstance(s, int) and 1 <= s <= 255)]
    if bad or ("any" in allow and len(allow) > 1):
        raise UsageError(f"--mavlink-allow-sysid must be system ids in 1..255 or one 'any', got {allow}")
    if "any" not in allow:
        peer_opts["allowed_sysids"] = tuple(allow)
    ep_config = EndpointConfig(bind_host=bind[0], bind_port=bind[1], targets=tuple(targets), **peer_opts)
    endpoint = MavlinkEndpoint(vehicle, ep_config)
    physics = PhysicsThread(vehicle.tick, steps * sim_params.dt_s, speed=args.speed, rt_priority=args.rt_priority,
                            duration_s=getattr(args, "duration", 0.0) or 0.0)
    rt = SimRuntime(vehicle=vehicle, endpoint=endpoint, physics=physics)
    try:
        endpoint.start()
        host, port = endpoint.local_address
        log(f"slung sim: MAVLink udp {host}:{port} -> " + ", ".join(f"{h}:{p}" for h, p in targets)
            + f"  (MAVSDK: add_any_connection(\"udpin://{args.mavlink_host}:{args.mavlink_port}\"))")
        log(f"slung sim: physics {args.tick_hz:g} Hz x {steps} steps of {sim_params.dt_s * 1e3:g} ms, speed {args.speed:g}, seed {args.seed}, "
            f"telemetry {'EKF2 vision-fusion model' if estimator is not None else 'truth'}, PX4 parameters "
            f"{params.profile} profile")
        if args.mocap != "none":
            sink = start_mocap_output(args, sim_params, rt, log)
            if args.fault_port is not None:
                from sim.bench.faults import FaultControl, FaultInjector

                rt.faults = FaultInjector(sim, rt.qtm, clock_offset_us=sim_params.mocap.clock_offset_us)
                sink = rt.faults.wrap_sink(sink)
                vehicle.observers.append(rt.faults.on_tick)
                rt.fault_control = FaultControl(rt.faults, args.fault_port).start()
                log(f"slung sim: fault control udp 127.0.0.1:{rt.fault_control.port}")
            rt.pump = start_mocap_pump(args, sim_params, rt, sink, steps * sim_params.dt_s)
            vehicle.observers.append(rt.pump.feed)
        else:
            log("slung sim: no mocap output (--mocap none): send ODOMETRY / VISION_POSITION_ESTIMATE yourself to arm")
        # Physics last, once every other thread is up: their start-up would cost it deadlines.
        physics.start()
        if args.rt_priority:
            # the threads that time the bench's I/O too: the QTM server's loop sends each mocap
            # frame at its time, the MAVLink endpoint stamps each setpoint's arrival
            io = [("mavlink-endpoint", getattr(endpoint, "_thread", None))]
            if rt.qtm is not None:
                io.append(("qtm-server", rt.qtm.thread))
            for name, th in io:
                tid = getattr(th, "native_id", None)
                rt.rt_status[name] = request_fifo(args.rt_priority, tid) if tid else "no thread"
            time.sleep(0.05)
            rt.rt_status["physics"] = physics.rt_status
            log("slung sim: real-time priority: " + ", ".join(f"{k} {v}" for k, v in rt.rt_status.items())
                + f" (kernel throttle {rt_throttle()})")
    except BaseException:
        rt.stop()
        raise
    return rt


def start_mocap_output(args: argparse.Namespace, sim_params, rt: MocapOutputs, log=print):
    """The mocap side's output of ``--mocap qtm`` (a QTM RT server, started on its own thread,
    kept in ``rt.qtm``) or ``--mocap zenoh`` (a publisher, ``rt.zenoh_session`` /
    ``rt.zenoh_pub``): the sink a :class:`MocapPump` sends each frame to. Shared by the
    emulated bench vehicle and the PX4 HIL mode (:mod:`sim.bench.hil_runtime`)."""
    if args.mocap == "qtm":
        from sim.bench.qtm.server import QtmServer

        has_load = sim_params.load.enabled
        marker = sim_params.mocap.load_is_marker
        bodies = [args.vehicle_body] if marker or not has_load else [args.vehicle_body, args.load_body]
        markers = [args.load_body] if marker and has_load else []
        rt.qtm = QtmServer(bodies, markers, host=args.qtm_host, port=args.qtm_port,
                           capture_rate_hz=sim_params.mocap.rate_hz, password=args.qtm_password,
                           axis_upwards=getattr(args, "qtm_axis_up", "+Z")).start_in_thread()
        load_desc = (f", {'3D marker' if marker else '6D body'} {args.load_body!r}" if has_load
                     else "; no load (load.enabled = false)")
        log(f"slung sim: QTM RT server tcp {args.qtm_host}:{rt.qtm.port} (6D body {args.vehicle_body!r}"
            f"{load_desc}, {sim_params.mocap.rate_hz:g} Hz)  bridge: slung bridge --qtm "
            f"{args.qtm_host}:{rt.qtm.port} --body vehicle={args.vehicle_body}"
            + (f" --body load={args.load_body}" if has_load else ""))
        return qtm_sink(rt.qtm, marker)
    rt.zenoh_session, rt.zenoh_pub, key, desc = zenoh_publisher(args)
    log(f"slung sim: mocap frames on zenoh key {key} ({desc}), {sim_params.mocap.rate_hz:g} Hz")
    return zenoh_sink(rt.zenoh_pub)


def start_mocap_pump(args: argparse.Namespace, sim_params, rt: MocapOutputs, sink, tick_s: float) -> MocapPump:
    """The pump that captures mocap frames from the physics (the mocap model, its noise and
    dropouts, seeded by ``--seed``) and sends each to ``sink`` at its time; its ``feed`` is
    called with every new physics state (every ``tick_s`` simulated seconds)."""
    from sim.physics.mocap_model import MocapModel, mocap_roles

    model = MocapModel(sim_params.mocap, seed=args.seed, roles=mocap_roles(sim_params))
    loop = rt.qtm.thread_loop if rt.qtm is not None and getattr(args, "mocap_pump", "loop") == "loop" else None
    # on the QTM server's loop every frame is queued from its capture on (horizon: the
    # modelled latency and a tick), so the loop's timer is armed for the next frame when
    # it sends one and the physics thread need not wake it: one wake-up per frame
    mp = sim_params.mocap
    horizon_s = tick_s + (mp.latency_s + mp.latency_jitter_s if loop is not None else 0.0)
    # resync after the physics is 3 ticks behind its schedule (it re-anchors at 10)
    return MocapPump(model, sink, speed=args.speed, horizon_s=horizon_s, resync_s=3 * tick_s / args.speed,
                     record_times=getattr(args, "stats_mocap_times", False), loop=loop).start()
