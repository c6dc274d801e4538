"""``slung sim --autopilot px4``: the project's physics as a real PX4 SITL's simulator, with the
mocap side fed from the same physics.

Parts (all started by :func:`build`, stopped by :meth:`HilRuntime.stop`):

* the physics, :class:`sim.physics.simulator.Simulator` with the scenario's vehicle, cable,
  load, floor, wind and disturbances, landed at ``--start-xy`` / ``--start-yaw-deg``;
* :class:`sim.px4.hil.HilSimulator` on its own thread, listening on TCP ``4560 + instance``
  (where PX4's ``px4-rc.mavlinksim`` connects), in lockstep with PX4 and paced to
  ``--speed`` times the wall clock: PX4's motor outputs drive the rotor model, the physics
  answers with HIL_SENSOR (IMU, magnetometer, barometer) and HIL_STATE_QUATERNION;
* the mocap side exactly as on the emulated bench (:func:`sim.bench.runtime.start_mocap_output`,
  :func:`sim.bench.runtime.start_mocap_pump`): the mocap model captures frames from every
  physics step and the QTM RT server (or the zenoh publisher) sends them at their time, so
  ``slung bridge`` and ``slung fly`` run unchanged;
* PX4 itself: ``px4 -i I -d -w DIR ETC`` (:mod:`sim.px4.sitl`) in a fresh working folder
  ``DIR`` (``--px4-dir``; PX4 writes its ULog under ``DIR/log/``), airframe ``10016_none_iris``
  (simulator_mavlink) with the bench vehicle's parameters
  (:data:`sim.px4.hil_airframe.AIRFRAME_FILE`) and the caller's on top, set by PX4's own
  ``PX4_PARAM_NAME=VALUE`` hook; its console in ``DIR.log`` (beside the folder). PX4 runs in
  this process's process group (a ``killpg`` of the simulator's group reaches it too) and is
  stopped first on the way out, while the physics still answers it, so its logger closes the
  ULog in lockstep.

PX4's offboard/API link is its own (UDP ``14540 + I``, system id ``I + 1``,
:class:`sim.px4.sitl.Px4Ports`): ``slung fly --mavlink udpin://127.0.0.1:14540+I
--autopilot-sysid I+1`` talks to PX4, not to this process.
"""

from __future__ import annotations

import argparse
import math
import os
import re
import signal
import subprocess
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from app.plumbing.net import port_free
from sim.bench.lines import first_match
from sim.bench.runtime import MocapOutputs, sim_params_from_args, start_mocap_output, start_mocap_pump

#: PX4 console lines counted as warnings in the figures (and what the lockstep must never show:
#: ``sensor timeout`` from the sensors module, EKF2's resets, ``poll timeout`` of simulator_mavlink)
PX4_WARNING = re.compile(r"WARN|ERROR|timeout|reset", re.IGNORECASE)
LOCKSTEP_TROUBLE = re.compile(r"sensor timeout|poll timeout|accel.*timeout|gyro.*timeout|reset", re.IGNORECASE)
#: the console line of simulator_mavlink once PX4 connected (``SimulatorMavlink.cpp``)
CONNECTED_LINE = "Simulator connected on TCP port"


def hil_instance_problem(instance: int) -> str | None:
    """Why PX4 instance ``instance`` cannot be flown on the HIL simulator now (a PX4 runs it, one
    of its UDP ports or its simulator TCP port ``4560 + instance`` is taken), or None."""
    from sim.px4 import sitl

    why = sitl.instance_problem(instance)
    if why:
        return why
    port = sitl.Px4Ports(instance).simulator_tcp
    if not port_free(port):
        return f"instance {instance}: TCP port {port} (the simulator's, 4560 + instance) in use"
    return None


def hil_instance(requested: int | None) -> int:
    """The PX4 instance to fly: ``requested`` when it is free, else the first free one of 3..9;
    ValueError naming why not (``requested`` taken, or none free)."""
    if requested is not None:
        why = hil_instance_problem(requested)
        if why:
            raise ValueError(why)
        return requested
    try:
        return choose_hil_instance()
    except RuntimeError as e:
        raise ValueError(str(e)) from None


def choose_hil_instance(candidates=None) -> int:
    """The first free instance of ``candidates`` (default 3..9) for the HIL simulator."""
    from sim.px4 import sitl

    return sitl.choose_instance(sitl.DEFAULT_INSTANCES if candidates is None else candidates, hil_instance_problem)


def px4_params_from_args(args: argparse.Namespace, sim_params=None) -> tuple[dict[str, str], str]:
    """(PX4's parameters, where they come from): the airframe (``--px4-airframe FILE``, or the
    bench airframe of the flown vehicle, :func:`sim.px4.hil_airframe.airframe_params` of
    ``sim_params`` with ``--px4-profile``: for the default vehicle exactly
    :data:`sim.px4.hil_airframe.AIRFRAME_FILE`), then ``--px4-params FILE``, then each
    ``--px4-param NAME=VALUE`` (ValueError naming a bad one)."""
    from sim.px4 import sitl
    from sim.px4.hil_airframe import AIRFRAME_FILE, airframe_params, airframe_text

    if getattr(args, "px4_airframe", None):
        params = sitl.read_param_file(args.px4_airframe)
        source = f"airframe file {args.px4_airframe}"
    else:
        profile = getattr(args, "px4_profile", "vision-only")
        params = {n: v for n, v, _ in airframe_params(sim_params, profile)}
        same = airframe_text(sim_params, profile) == AIRFRAME_FILE.read_text()
        source = (f"the bench airframe ({AIRFRAME_FILE.name})" if same else
                  f"the bench airframe of this scenario's vehicle (sim.px4.hil_airframe, profile {profile})")
    if getattr(args, "px4_params", None):
        params.update(sitl.read_param_file(args.px4_params))
    params.update(sitl.parse_param_assignments(args.px4_param))
    return params, source


class Px4Process:
    """PX4 SITL started by the HIL simulator: its console copied line by line to a file, the
    lines that matter kept; stopped with SIGTERM, then SIGKILL after a bounded wait."""

    def __init__(self, cmd: list[str], cwd: Path, env: dict[str, str], console: Path):
        self.console = console
        self.lines: list[str] = []
        self.warnings: list[str] = []
        self.trouble: list[str] = []
        self._cond = threading.Condition()
        self._out = open(console, "w")
        # in this process's group (no new session): a killpg of the simulator reaches PX4 too
        self.proc = subprocess.Popen(cmd, cwd=str(cwd), env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True, bufsize=1, errors="replace")
        self._reader = threading.Thread(target=self._read, name="px4-console", daemon=True)
        self._reader.start()

    @property
    def pid(self) -> int:
        return self.proc.pid

    def _read(self) -> None:
        try:
            for raw in self.proc.stdout:
                line = raw.rstrip("\n")
                try:
                    self._out.write(line + "\n")
                    self._out.flush()
                except (OSError, ValueError):
                    pass
                with self._cond:
                    self.lines.append(line)
                    if len(self.lines) > 5000:
                        del self.lines[:1000]
                    if PX4_WARNING.search(line) and len(self.warnings) < 200:
                        self.warnings.append(line)
                    if LOCKSTEP_TROUBLE.search(line) and len(self.trouble) < 200:
                        self.trouble.append(line)
                    self._cond.notify_all()
        except (OSError, ValueError):
            pass
        finally:
            with self._cond:
                self._cond.notify_all()

    def wait_for(self, pattern: str, timeout_s: float, stop: threading.Event | None = None) -> re.Match | None:
        """The first console line matching ``pattern`` (None: PX4 exited, ``stop`` was set or
        ``timeout_s`` passed first)."""
        return first_match(self._cond, self.lines, pattern, timeout_s, 0, lambda: (
            self.proc.poll() is not None and not self._reader.is_alive()) or (stop is not None and stop.is_set()))[0]

    def tail(self, n: int = 15) -> str:
        with self._cond:
            return "\n".join(f"  px4| {line}" for line in self.lines[-n:])

    def stop(self, timeout_s: float = 15.0) -> int | None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                try:
                    self.proc.wait(5.0)
                except subprocess.TimeoutExpired:
                    pass
        self._reader.join(2.0)
        try:
            self._out.close()
        except OSError:
            pass
        return self.proc.returncode


def ulog_files(px4_dir: Path) -> list[Path]:
    """PX4's ULog files under its working folder (``log/YYYY-MM-DD/HH_MM_SS.ulg``), oldest first."""
    return sorted(Path(px4_dir).glob("log/**/*.ulg"))


@dataclass
class HilRuntime(MocapOutputs):
    """Everything ``slung sim --autopilot px4`` started, stopped in the right order."""

    hil: object
    instance: int
    px4_dir: Path
    px4: Px4Process | None = None
    error: BaseException | None = None
    #: what was done for a reduced PX4 build (the replay stand-in), or None
    startup_note: str | None = None
    _thread: threading.Thread | None = None
    _stopped: bool = False
    started_wall: float = field(default_factory=time.monotonic)

    @property
    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    @property
    def ended(self) -> bool:
        """The HIL link ended without an error (PX4 closed it)."""
        return self._thread is not None and not self._thread.is_alive() and self.error is None

    def serve_in_thread(self, accept_timeout_s: float) -> None:
        def run():
            try:
                self.hil.serve(accept_timeout_s=accept_timeout_s)
            except BaseException as e:  # noqa: BLE001 - reported by the command
                self.error = e

        self._thread = threading.Thread(target=run, name="hil", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """PX4 first (the physics still answers it while it shuts down and closes its ULog),
        then the HIL link, the mocap pump, the QTM server / zenoh; idempotent."""
        if self._stopped:
            return
        self._stopped = True
        if self.px4 is not None:
            self.px4.stop()
        if self._thread is not None and self.hil.connected:
            self._thread.join(5.0)  # PX4 gone: the link closes and serve() returns
        self.hil.close()  # (and a serve() still waiting for PX4 to connect returns)
        if self._thread is not None:
            self._thread.join(5.0)
        if self.pump is not None:
            self.pump.stop()
        self.stop_mocap_output()

    def figures(self) -> dict:
        st = self.hil.stats
        t = st.last_state.t_s if st.last_state is not None else 0.0
        fig = {
            "autopilot": "px4",
            "sim_time_s": t,
            "hil": {
                "steps": st.steps, "sensor_msgs": st.sensor_msgs, "actuator_msgs": st.actuator_msgs,
                "free_run_steps": st.free_run_steps, "state_msgs": st.state_msgs, "gps_msgs": st.gps_msgs,
                "nonfinite_controls": st.nonfinite_controls, "px4_heartbeat": st.px4_heartbeat,
                "px4_lockstep": st.px4_lockstep, "state_interval_us": st.state_interval_us, "armed": st.armed,
                "late_steps": st.late_steps, "resyncs": st.resyncs, "behind_max_s": st.behind_max_s, "wall_s": st.wall_s,
                "realtime_ratio": (t / st.wall_s) if st.wall_s > 0 else None,
                "ended": st.ended, "error": None if self.error is None else str(self.error),
                "other_msgs": dict(st.other_msgs),
            },
            "px4": {
                "instance": self.instance, "working_folder": str(self.px4_dir),
                "console": str(self.px4.console) if self.px4 is not None else None,
                "startup_note": self.startup_note,
                "exit_code": self.px4.proc.returncode if self.px4 is not None else None,
                "warnings": list(self.px4.warnings) if self.px4 is not None else [],
                "lockstep_trouble": list(self.px4.trouble) if self.px4 is not None else [],
                "ulogs": [str(p) for p in ulog_files(self.px4_dir)],
            },
        }
        if self.pump is not None:
            fig["mocap"] = {"frames_sent": self.pump.frames_sent, "resyncs": self.pump.resyncs,
                            "errors": self.pump.errors, "last_error": self.pump.last_error}
        return fig

    def status_line(self) -> str:
        st = self.hil.stats
        s = st.last_state
        if s is None:
            return f"t=   0.00s waiting for PX4 on TCP 127.0.0.1:{self.hil.port}"
        cable = "none (no load)" if not s.has_load else ("taut" if s.cable_taut else "slack")
        if s.has_load and s.load_on_ground:
            cable += ", load on floor"
        p = s.vehicle_pos_m
        m = s.motor_cmd
        line = (f"t={s.t_s:7.2f}s PX4 {'ARMED' if st.armed else 'disarmed'} pos_enu=({p[0]:+.2f},{p[1]:+.2f},"
                f"{p[2]:+.2f}) m motors=({m[0]:.2f},{m[1]:.2f},{m[2]:.2f},{m[3]:.2f}) cable {cable}; lockstep "
                f"steps {st.steps} (free-run {st.free_run_steps}), PX4 outputs {st.actuator_msgs}, late steps "
                f"{st.late_steps}, behind max {st.behind_max_s * 1e3:.1f} ms, resyncs {st.resyncs}")
        if self.qtm is not None:
            line += f"; qtm clients streaming {self.qtm.streaming_clients}"
        return line


def check_px4_dir(path: Path) -> Path:
    """A fresh PX4 working folder: absent (made here) or empty; ValueError otherwise."""
    p = Path(path).expanduser().resolve()
    if p.exists():
        if not p.is_dir():
            raise ValueError(f"--px4-dir {p}: not a folder")
        if any(p.iterdir()):
            raise ValueError(f"--px4-dir {p}: not empty (each run needs a fresh PX4 working folder: no "
                             "parameters.bson, every parameter from the airframe); give a new folder")
    return p


def build(args: argparse.Namespace, log=print) -> HilRuntime:
    """Start the physics, the HIL link, the mocap side and PX4 (ValueError on bad input,
    RuntimeError when PX4 does not come up)."""
    from sim.physics.params import check_liftable
    from sim.physics.simulator import InitialCondition, Simulator
    from sim.px4 import sitl
    from sim.px4.hil import HilConfig, HilSimulator

    px4 = args.px4 or os.environ.get("SLUNG_PX4_SITL")
    if not px4:
        raise ValueError("--autopilot px4 needs --px4 PATH (or $SLUNG_PX4_SITL): the px4 binary of a PX4 SITL build")
    px4_bin, etc = sitl.check_binary(px4, hil=True)
    sim_params = sim_params_from_args(args.scenario, args.param)
    check_liftable(sim_params)
    params, source = px4_params_from_args(args, sim_params)
    try:
        sx, sy = (float(v) for v in args.start_xy.split(","))
    except ValueError:
        raise ValueError(f"--start-xy {args.start_xy!r}: expected X,Y in metres") from None
    if not (math.isfinite(sx) and math.isfinite(sy)):
        raise ValueError(f"--start-xy {args.start_xy!r}: X and Y must be finite")
    try:
        instance = hil_instance(args.px4_instance)
    except ValueError as e:
        raise ValueError(f"--px4-instance: {e}" if args.px4_instance is not None else str(e)) from None
    stamp = time.strftime("%Y%m%d-%H%M%S")
    px4_dir = check_px4_dir(Path(args.px4_dir) if args.px4_dir else
                            Path(__file__).resolve().parents[2] / "flight_logs" / f"sim-px4-{stamp}" / "px4")
    ports = sitl.Px4Ports(instance)
    initial = InitialCondition.landed(sim_params, vehicle_xy_m=(sx, sy), yaw_rad=math.radians(args.start_yaw_deg))
    sim = Simulator(sim_params, initial=initial, seed=args.seed)
    config = HilConfig(realtime_factor=args.speed, seed=args.seed, gps_rate_hz=args.hil_gps_hz,
                       stall_timeout_s=args.hil_stall_timeout)
    hil = HilSimulator(sim, config, port=ports.simulator_tcp)  # HilError: the port is taken
    rt = HilRuntime(hil=hil, instance=instance, px4_dir=px4_dir)
    try:
        if args.mocap != "none":
            sink = start_mocap_output(args, sim_params, rt, log)
            rt.pump = start_mocap_pump(args, sim_params, rt, sink, config.step_s)
            feed = rt.pump.feed
            hil.on_step = lambda s: feed(s.state)
        else:
            log("slung sim: no mocap output (--mocap none): PX4's EKF2 needs vision to arm with the lab profile")
        log(f"slung sim: PX4 HIL simulator tcp 127.0.0.1:{hil.port} (PX4 instance {instance} connects there); "
            f"lockstep {config.step_s * 1e3:g} ms steps of {sim_params.dt_s * 1e3:g} ms physics, speed {args.speed:g}, "
            f"seed {args.seed}")
        rt.serve_in_thread(accept_timeout_s=args.px4_ready_timeout)
        px4_dir.mkdir(parents=True, exist_ok=True)
        env = sitl.px4_hil_environment(dict(os.environ), params)
        shims = sitl.replay_standin(px4_bin, px4_dir.parent / f"{px4_dir.name}-bin")
        if shims is not None:
            env["PATH"] = f"{env.get('PATH', os.defpath)}:{shims}"
            rt.startup_note = (f"this PX4 build has no replay module: {shims / 'px4-replay'} stands in for it "
                               "(not in replay mode), so the start-up script's last line succeeds")
            log(f"slung sim: note: {rt.startup_note}")
        console = px4_dir.parent / f"{px4_dir.name}.log"
        rt.px4 = Px4Process(sitl.px4_command(px4_bin, etc, instance, px4_dir), px4_dir, env, console)
        log(f"slung sim: PX4 {px4_bin} pid {rt.px4.pid}, instance {instance} (MAVLink system id {ports.sysid}), "
            f"airframe {sitl.HIL_AUTOSTART}_{sitl.HIL_MODEL} + {len(params)} parameters from {source}, working folder {px4_dir}, "
            f"console {console}")
        log(f"slung sim: PX4 offboard link -> {ports.mavsdk_url} (slung fly --mavlink {ports.mavsdk_url} "
            f"--autopilot-sysid {ports.sysid})")
        m = rt.px4.wait_for(f"({sitl.STARTED_LINE})|({sitl.START_FAILED_LINE})", args.px4_ready_timeout)
        if m is None or m.group(2):
            # PX4's main exits after a start-up script that returned non-zero
            why = ("exited" if rt.px4.proc.poll() is not None else
                   f"did not finish its start-up within {args.px4_ready_timeout:g} s") if m is None else "failed to start"
            st = rt.hil.stats
            err = (f" (HIL link: {rt.error})" if rt.error is not None else
                   f" (HIL link: {st.steps} steps, {st.actuator_msgs} PX4 outputs)")
            raise RuntimeError(f"PX4 {why}{err}:\n" + rt.px4.tail(25))
        if rt.error is not None:
            raise RuntimeError(f"the HIL link failed: {rt.error}")
        log(f"slung sim: PX4 started, {CONNECTED_LINE.lower()} {hil.port}: {hil.stats.steps} steps, "
            f"{hil.stats.actuator_msgs} outputs so far")
    except BaseException:
        rt.stop()
        raise
    return rt
