"""The bench rig: ``slung sim --mocap qtm`` and ``slung bridge`` as separate processes on free
ports of 127.0.0.1, and the app (``slung fly``) against them, each in its own process group.

Used by ``slung bench``, ``slung benchmark bench`` and the end-to-end tests. Every process is
stopped on every way out: SIGTERM to its group, then SIGKILL after a bounded wait
(:meth:`Child.stop`); :class:`Bench` as a context manager stops all of them, the simulator last.
"""

from __future__ import annotations

import os
import contextlib
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from app.core.errors import SlungError
from app.plumbing.net import free_local_port
from sim.bench.lines import first_match

REPO = Path(__file__).resolve().parents[2]
DEFAULT_MISSION = "bench"
#: The roles' QTM names on the bench (the simulator serves them, the bridge maps them).
VEHICLE_BODY, LOAD_BODY = "vehicle", "load"


class BenchError(SlungError, RuntimeError):
    """The bench could not be brought up (a process did not start, or said why it stopped)."""


# ------------------------------------------------------------------------------ processes
@dataclass
class Child:
    """A process of the bench, in its own process group, its output collected line by line
    (and copied to ``log_path``) by a reader thread."""

    name: str
    proc: subprocess.Popen
    log_path: Path | None = None
    lines: list[str] = field(default_factory=list)
    _cond: threading.Condition = field(default_factory=threading.Condition, repr=False)
    _reader: threading.Thread | None = field(default=None, repr=False)
    #: why the copy to ``log_path`` stopped early (None: it did not)
    copy_error: OSError | None = None

    @property
    def pid(self) -> int:
        return self.proc.pid

    def start_reader(self) -> None:
        if self.proc.stdout is None:
            return
        self._reader = threading.Thread(target=self._read, name=f"bench-{self.name}-out", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        """Read the output to its end; copy each line to ``log_path`` until a write fails (a
        full or read-only run folder: ``copy_error`` says why, the copy stops there and the
        reading goes on, so the process never blocks on a full pipe)."""
        out = None
        if self.log_path:
            try:
                out = open(self.log_path, "w")
            except OSError as e:
                self.copy_error = e
        try:
            for raw in self.proc.stdout:
                line = raw.rstrip("\n")
                if out is not None:
                    try:
                        out.write(line + "\n")
                        out.flush()
                    except OSError as e:
                        self.copy_error = e
                        with contextlib.suppress(OSError):
                            out.close()
                        out = None
                with self._cond:
                    self.lines.append(line)
                    self._cond.notify_all()
        except (OSError, ValueError):
            pass  # the pipe closed under us (the process killed with its group)
        finally:
            if out is not None:
                with contextlib.suppress(OSError):
                    out.close()
            with self._cond:
                self._cond.notify_all()

    def wait_for(self, pattern: str, timeout_s: float, since: int = 0) -> re.Match:
        """The first output line from line ``since`` on matching ``pattern``; BenchError if the
        process exits or ``timeout_s`` passes first (the error quotes the process's last lines)."""
        m, why = first_match(self._cond, self.lines, pattern, timeout_s, since, lambda: self.proc.poll() is not None
                             and (self._reader is None or not self._reader.is_alive()))
        if m is not None:
            return m
        if why == "ended":
            raise BenchError(f"{self.name} exited with code {self.proc.returncode} before it was ready:\n"
                             + self.tail())
        raise BenchError(f"{self.name} was not ready within {timeout_s:g} s:\n" + self.tail())

    def tail(self, n: int = 15) -> str:
        return "\n".join(f"  {self.name}| {line}" for line in self.lines[-n:])

    def signal_group(self, sig: int) -> bool:
        """Send ``sig`` to the process group; False when it is gone."""
        try:
            os.killpg(self.proc.pid, sig)
            return True
        except (ProcessLookupError, PermissionError):
            return False

    def stop(self, sig: int = signal.SIGTERM, timeout_s: float = 10.0, kill_timeout_s: float = 5.0) -> int | None:
        """``sig`` to the group, wait up to ``timeout_s``, then SIGKILL and wait up to
        ``kill_timeout_s``; the group is killed in any case (no orphan survives its leader)."""
        if self.proc.poll() is None:
            self.signal_group(sig)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                pass
        if self.proc.poll() is None:
            self.signal_group(signal.SIGKILL)
            try:
                self.proc.wait(kill_timeout_s)
            except subprocess.TimeoutExpired:
                pass
        # anything left in the group (the leader exited, a child did not)
        self.signal_group(signal.SIGKILL)
        if self._reader is not None:
            self._reader.join(2.0)
        return self.proc.returncode


def spawn(name: str, argv: list[str], *, log_path: Path | None = None, capture: bool = True,
          env: dict | None = None, stdin=subprocess.DEVNULL, rt_priority: int = 0, module: str = "app.cli") -> Child:
    """Start ``python -m app.cli ARGV`` (this interpreter, this source tree; ``module``: another
    module's entry, e.g. ``sim.bench.sih_truth``) in a new process group. ``capture``:
    stdout+stderr into the reader (and ``log_path``); otherwise inherited. ``rt_priority``
    (1..99): the whole process SCHED_FIFO at that priority, every thread it starts inheriting it
    (refused: normal priority; :func:`app.plumbing.rtsched.process_fifo`)."""
    e = dict(os.environ if env is None else env)
    e["PYTHONUNBUFFERED"] = "1"
    e.setdefault("PYTHONPATH", str(REPO))
    pre = None
    if rt_priority:
        from app.plumbing.rtsched import process_fifo

        def pre():
            process_fifo(rt_priority)
    return spawn_command(name, [sys.executable, "-m", module, *argv], cwd=REPO, log_path=log_path, capture=capture,
                         env=e, stdin=stdin, preexec_fn=pre)


def spawn_command(name: str, cmd: list[str], *, cwd: Path, log_path: Path | None = None, capture: bool = True,
                  env: dict | None = None, stdin=subprocess.DEVNULL, preexec_fn=None) -> Child:
    """Start any program ``cmd`` in ``cwd`` in a new process group (its output as :func:`spawn`'s);
    the rig starts PX4 SITL with it."""
    proc = subprocess.Popen(cmd, cwd=str(cwd), env=env, stdin=stdin,
                            stdout=subprocess.PIPE if capture else None,
                            stderr=subprocess.STDOUT if capture else None,
                            text=True, bufsize=1, start_new_session=True, preexec_fn=preexec_fn,
                            errors="replace")
    child = Child(name, proc, log_path)
    child.start_reader()
    return child


# ------------------------------------------------------------------------------ the bench
@dataclass
class BenchAddresses:
    mavlink_port: int          # where the app listens (udpin), the simulator sends to it
    zenoh_endpoint: str        # where the bridge listens, the app connects
    qtm_port: int = 0          # the simulator's QTM RT server (known once it runs)
    prefix: str = "slung"

    @property
    def mavlink_url(self) -> str:
        return f"udpin://127.0.0.1:{self.mavlink_port}"


def _start_on_a_free_zenoh_port(rig, start, ready: str, busy_text: str) -> Child:
    """Start the child ``start()`` that listens on ``rig.addr.zenoh_endpoint`` and wait for its
    ``ready`` line; when the free port was taken between its choice and the bind (a line with
    ``busy_text``), try another free port, three times at most."""
    for attempt in range(3):
        child = start()
        rig.children.append(child)
        try:
            child.wait_for(ready, rig.ready_timeout_s)
            return child
        except BenchError:
            if attempt == 2 or not any(busy_text in line for line in child.lines):
                raise
            child.stop()
            rig.addr.zenoh_endpoint = f"tcp/127.0.0.1:{free_local_port(socket.SOCK_STREAM)}"
    raise AssertionError("unreachable")


class _Rig:
    """A set of processes started by ``start()`` and stopped, every one, by ``stop()``; as a
    context manager it stops them on every way out, a failed start included."""

    def start(self) -> None:
        raise NotImplementedError

    def stop(self) -> None:
        raise NotImplementedError

    def __enter__(self):
        try:
            self.start()
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


class Bench(_Rig):
    """``slung sim --mocap qtm`` + ``slung bridge`` on free ports, and the app against them.

    Use as a context manager: leaving it stops every process it started (reverse order).
    ``sim_mavlink_port`` lets a caller put something between the vehicle and the app (the
    end-to-end tests put a UDP relay there to cut the link).

    ``rt_priority`` (1..99; 0, the default: every process at normal priority): real-time
    scheduling for the mocap -> setpoint path, as a lab would give it: ``slung sim
    --rt-priority N`` (physics, QTM server loop, MAVLink endpoint), ``slung fly --rt-priority N``
    (control loop, mocap intake, MAVSDK sender) and the bridge process as a whole (every
    thread of it: it has no option of its own)."""

    def __init__(self, mission: str = DEFAULT_MISSION, run_dir: Path | None = None, *,
                 sim_args: list[str] | None = None, sim_mavlink_port: int | None = None,
                 app_mavlink_port: int | None = None, ready_timeout_s: float = 90.0, rt_priority: int = 0):
        if isinstance(rt_priority, bool) or not isinstance(rt_priority, int) or not 0 <= rt_priority <= 99:
            raise ValueError(f"rt_priority must be an int in 0..99 (0: off), got {rt_priority!r}")
        self.rt_priority = rt_priority
        self.mission = mission
        stamp = time.strftime("%Y%m%d-%H%M%S")
        self.run_dir = Path(run_dir) if run_dir is not None else REPO / "flight_logs" / f"bench-{stamp}"
        self.run_dir = self.run_dir.resolve()
        self.sim_args = list(sim_args or [])
        self.addr = BenchAddresses(mavlink_port=app_mavlink_port or free_local_port(socket.SOCK_DGRAM),
                                   zenoh_endpoint=f"tcp/127.0.0.1:{free_local_port(socket.SOCK_STREAM)}")
        self.sim_mavlink_port = sim_mavlink_port or self.addr.mavlink_port
        self.ready_timeout_s = ready_timeout_s
        self.sim: Child | None = None
        self.bridge: Child | None = None
        self.app: Child | None = None
        self.children: list[Child] = []

    @property
    def stats_path(self) -> Path:
        return self.run_dir / "sim_stats.json"

    def sim_argv(self) -> list[str]:
        from sim.scenarios.loader import load_scenario

        sc = load_scenario(self.mission)  # ValueError names the file and field
        vx, vy = sc.vehicle_start_m[:2]
        return ["sim", "--scenario", self.mission, "--mocap", "qtm", "--qtm-port", "0",
                "--vehicle-body", VEHICLE_BODY, "--load-body", LOAD_BODY,
                "--mavlink-port", str(self.sim_mavlink_port), "--mavlink-bind", "127.0.0.1:0",
                "--start-xy", f"{vx},{vy}", "--stats-json", str(self.stats_path), "--status-period", "1",
                *(["--rt-priority", str(self.rt_priority)] if self.rt_priority else []), *self.sim_args]

    def _load_body_args(self) -> list[str]:
        """The bridge's load body, unless the mission flies a bare vehicle (``load.enabled = false``)."""
        from sim.scenarios.loader import load_scenario

        return ["--body", f"load={LOAD_BODY}"] if load_scenario(self.mission).sim.load.enabled else []

    def start(self) -> None:
        """Start the simulator, then the bridge against its QTM server; return when frames stream."""
        self.run_dir.mkdir(parents=True, exist_ok=True)
        argv = self.sim_argv()
        self.sim = spawn("sim", argv, log_path=self.run_dir / "sim.log")
        self.children.append(self.sim)
        m = self.sim.wait_for(r"QTM RT server tcp [\d.]+:(\d+)", self.ready_timeout_s)
        self.addr.qtm_port = int(m.group(1))
        self.sim.wait_for(r"slung sim: running", self.ready_timeout_s)
        def bridge() -> Child:
            return spawn("bridge", ["bridge", "--qtm", f"127.0.0.1:{self.addr.qtm_port}",
                                    "--body", f"vehicle={VEHICLE_BODY}", *self._load_body_args(),
                                    "--listen", self.addr.zenoh_endpoint, "--prefix", self.addr.prefix,
                                    "--status-period", "1"],
                         log_path=self.run_dir / "bridge.log", rt_priority=self.rt_priority)
        self.bridge = _start_on_a_free_zenoh_port(self, bridge, r"\[bridge\] streaming", "already in use")

    def fly_argv(self, extra: list[str] = ()) -> list[str]:
        """``slung fly mission MISSION`` against this bench (``--yes``: nobody types on the bench)."""
        return ["fly", "mission", self.mission, "--config", self.mission, "--no-lab", "--mavlink", self.addr.mavlink_url,
                "--connect", self.addr.zenoh_endpoint, "--prefix", self.addr.prefix, "--yes",
                "--log-dir", str(self.run_dir), *(["--rt-priority", str(self.rt_priority)] if self.rt_priority else []),
                *extra]

    def start_app(self, extra: list[str] = (), capture: bool = True) -> Child:
        self.app = spawn("app", self.fly_argv(list(extra)), log_path=self.run_dir / "app.log" if capture else None,
                         capture=capture)
        self.children.append(self.app)
        return self.app

    def flight_logs(self) -> list[Path]:
        return sorted(self.run_dir.glob("*.mcap"))

    def stop(self) -> None:
        """Stop every process (app, bridge, simulator: the simulator last, so the vehicle
        outlives whatever still commands it); idempotent."""
        for child in reversed(self.children):
            child.stop()


# ------------------------------------------------------------------------------ a real PX4 (SIH)
#: The bare-vehicle missions for a real PX4 SITL with SIH: its plant and nominal model are SIH's
#: quadrotor (sim/scenarios/px4-sih/*.toml); ``slung bench --autopilot px4-sih`` flies hover.toml
#: unless told otherwise.
SIH_MISSION_DIR = REPO / "sim" / "scenarios" / "px4-sih"
SIH_DEFAULT_MISSION = str(SIH_MISSION_DIR / "hover.toml")
#: SIH's default quadrotor (``simulator_sih/sih_params.c``): mass [kg], total thrust [N].
SIH_MASS_KG, SIH_THRUST_MAX_N = 1.0, 20.0


def sih_mission_notes(mission: str) -> list[str]:
    """Why ``mission`` cannot fly on PX4 SIH (raises ValueError: a load), and warnings (a nominal
    model other than SIH's quadrotor) as lines."""
    from sim.scenarios.loader import load_scenario

    sc = load_scenario(mission)  # ValueError names the file and field
    if sc.sim.load.enabled:
        raise ValueError(f"mission {mission}: PX4 SIH flies a bare vehicle and this mission has a load: give a "
                         "bare-vehicle mission ([load] enabled = false), e.g. "
                         f"{Path(SIH_DEFAULT_MISSION).relative_to(REPO)}")
    notes = []
    thrust = 4.0 * sc.sim.rotors.thrust_max_n
    if abs(sc.flight.vehicle_mass_kg - SIH_MASS_KG) > 0.05 or abs(thrust - SIH_THRUST_MAX_N) > 1.0:
        notes.append(f"the mission's nominal model ({sc.flight.vehicle_mass_kg:g} kg, {thrust:g} N of thrust) is "
                     f"not SIH's quadrotor ({SIH_MASS_KG:g} kg, {SIH_THRUST_MAX_N:g} N): the flight code flies "
                     f"with the mission's (the missions in {SIH_MISSION_DIR.relative_to(REPO)} carry SIH's)")
    return notes


class Px4SihBench(_Rig):
    """A real PX4 SITL with its SIH simulator, :mod:`sim.bench.sih_truth` publishing SIH's truth as
    mocap on zenoh, and ``slung fly`` against PX4's offboard port: the bare vehicle on a real
    autopilot, the app unchanged. Same use as :class:`Bench` (``start``, ``start_app``,
    ``stop``; a context manager), several flights against one PX4 allowed (``start_app`` again
    once the previous app ended).

    * PX4: ``px4 -i I -d -w RUN/px4 ETC`` (:mod:`sim.px4.sitl`), instance ``I`` free among 3..9
      (or ``instance``), in a fresh working folder ``RUN/px4`` (parameters from their defaults),
      the SIH quadrotor, ``params`` (and the ``profile``'s, :data:`sim.px4.sitl.PROFILES`: the
      vision-only lab profile unless told otherwise, the one the app's pre-flight accepts) set
      by PX4's ``PX4_PARAM_*`` hook; its console in ``RUN/px4.log``. Ready when the start-up
      script returned, and with a GPS also when PX4 says "Ready for takeoff" (a vision-only
      PX4 is ready only once the app's vision flows: the app's own pre-flight wait covers it).
    * the truth: ``python -m sim.bench.sih_truth`` on PX4's SIH link (19410 + I), publishing on a
      free zenoh endpoint (``RUN/truth.log``); ready at >= 50 frames/s.
    * the app: ``slung fly mission MISSION --config MISSION --mavlink udpin://127.0.0.1:14540+I
      --autopilot-sysid I+1 ...`` (``RUN/app.log``, ``app-2.log``, ...).

    Every process in its own group, stopped on every way out (reverse order, PX4 last): SIGTERM,
    SIGKILL after a bounded wait."""

    def __init__(self, px4: str, mission: str = SIH_DEFAULT_MISSION, run_dir: Path | None = None, *,
                 instance: int | None = None, profile: str = "vision-only", params: dict[str, str] | None = None,
                 truth_rate_hz: float = 250.0, ready_timeout_s: float = 90.0, takeoff_ready_timeout_s: float = 120.0,
                 rt_priority: int = 0):
        from sim.px4 import sitl

        if isinstance(rt_priority, bool) or not isinstance(rt_priority, int) or not 0 <= rt_priority <= 99:
            raise ValueError(f"rt_priority must be an int in 0..99 (0: off), got {rt_priority!r}")
        if profile not in sitl.PROFILES:
            raise ValueError(f"PX4 profile {profile!r}: one of {', '.join(sitl.PROFILES)}")
        if instance is not None and not (isinstance(instance, int) and 0 <= instance <= 9):
            raise ValueError(f"PX4 instance {instance!r}: must be within 0..9")
        self.px4_bin, self.etc = sitl.check_binary(px4)  # ValueError says what is wrong
        self.mission = str(mission)
        self.notes = sih_mission_notes(self.mission)       # ValueError: a load
        self.profile = profile
        self.params = dict(sitl.PROFILES[profile])
        for n, v in (params or {}).items():
            n, v = sitl.check_param(n, v)
            self.params[n] = v
        self.requested_instance = instance
        self.truth_rate_hz = float(truth_rate_hz)
        self.ready_timeout_s = ready_timeout_s
        self.takeoff_ready_timeout_s = takeoff_ready_timeout_s
        self.rt_priority = rt_priority
        stamp = time.strftime("%Y%m%d-%H%M%S")
        self.run_dir = (Path(run_dir) if run_dir is not None else REPO / "flight_logs" / f"bench-px4-{stamp}").resolve()
        self.addr = BenchAddresses(mavlink_port=0, zenoh_endpoint=f"tcp/127.0.0.1:{free_local_port(socket.SOCK_STREAM)}")
        self.ports = None
        self.px4: Child | None = None
        self.truth: Child | None = None
        self.app: Child | None = None
        self.children: list[Child] = []
        self.flights = 0

    @property
    def stats_path(self) -> Path:
        """No simulator statistics here (PX4 is the simulator): a path that never exists."""
        return self.run_dir / "sim_stats.json"

    @property
    def rootfs(self) -> Path:
        return self.run_dir / "px4"

    def px4_argv(self) -> list[str]:
        from sim.px4 import sitl

        return sitl.px4_command(self.px4_bin, self.etc, self.ports.instance, self.rootfs)

    def _start_px4(self) -> None:
        from sim.px4 import sitl

        if self.requested_instance is not None:
            why = sitl.instance_problem(self.requested_instance)
            if why:
                raise BenchError(f"PX4 {why}")
            instance = self.requested_instance
        else:
            try:
                instance = sitl.choose_instance()
            except RuntimeError as e:
                raise BenchError(str(e)) from None
        self.ports = sitl.Px4Ports(instance)
        self.addr.mavlink_port = self.ports.offboard_remote
        self.rootfs.mkdir()
        env = sitl.px4_environment(dict(os.environ), self.params)
        shims = sitl.replay_standin(self.px4_bin, self.run_dir / "px4-bin")  # a build without the replay module
        if shims is not None:
            env["PATH"] = f"{env.get('PATH', os.defpath)}:{shims}"
        self.px4 = spawn_command("px4", self.px4_argv(), cwd=self.rootfs, log_path=self.run_dir / "px4.log", env=env)
        self.children.append(self.px4)
        m = self.px4.wait_for(f"({sitl.STARTED_LINE})|({sitl.START_FAILED_LINE})", self.ready_timeout_s)
        if m.group(2):
            raise BenchError("PX4 did not start:\n" + self.px4.tail(25))

    def _start_truth(self) -> None:
        def truth() -> Child:
            return spawn("truth", ["--listen-port", str(self.ports.sih_remote), "--px4-port",
                                   str(self.ports.sih_local), "--zenoh-listen", self.addr.zenoh_endpoint,
                                   "--prefix", self.addr.prefix, "--rate", f"{self.truth_rate_hz:g}",
                                   "--status-period", "1"],
                         module="sim.bench.sih_truth", log_path=self.run_dir / "truth.log",
                         rt_priority=self.rt_priority)
        self.truth = _start_on_a_free_zenoh_port(self, truth, r"\[sih-truth\] streaming", "could not open")

    def start(self) -> None:
        """PX4 (ready), then the truth publisher (streaming); with a GPS, PX4 ready for take-off."""
        from sim.px4 import sitl

        self.run_dir.mkdir(parents=True, exist_ok=True)
        if self.rootfs.exists():
            raise BenchError(f"{self.rootfs} exists: each run needs a fresh PX4 working folder (parameters from "
                             "their defaults); give another run folder")
        self._start_px4()
        self._start_truth()
        if sitl.expects_gps(self.params):
            self.px4.wait_for(sitl.READY_LINE, self.takeoff_ready_timeout_s)

    def fly_argv(self, extra: list[str] = ()) -> list[str]:
        """``slung fly mission MISSION`` against this PX4 (``--yes``: nobody types on the bench)."""
        return ["fly", "mission", self.mission, "--config", self.mission, "--no-lab", "--mavlink", self.ports.mavsdk_url,
                "--autopilot-sysid", str(self.ports.sysid), "--connect", self.addr.zenoh_endpoint,
                "--prefix", self.addr.prefix, "--yes", "--log-dir", str(self.run_dir),
                *(["--rt-priority", str(self.rt_priority)] if self.rt_priority else []), *extra]

    def start_app(self, extra: list[str] = (), capture: bool = True) -> Child:
        if self.app is not None and self.app.proc.poll() is None:
            raise BenchError("the previous flight's app is still running")
        self.flights += 1
        name = "app.log" if self.flights == 1 else f"app-{self.flights}.log"
        self.app = spawn("app", self.fly_argv(list(extra)), log_path=self.run_dir / name if capture else None,
                         capture=capture)
        self.children.append(self.app)
        return self.app

    def flight_logs(self) -> list[Path]:
        return sorted(self.run_dir.glob("*.mcap"))

    def stop(self) -> None:
        """Stop every process (apps, truth, PX4 last); idempotent. PX4's client socket
        ``/tmp/px4-sock-I`` is removed once its server is gone (PX4 leaves it behind)."""
        from sim.px4 import sitl

        for child in reversed(self.children):
            child.stop()
        if self.px4 is not None and self.px4.proc.poll() is not None and not sitl.px4_lock_held(self.ports.instance):
            try:
                os.unlink(sitl.SOCKET_FILE.format(self.ports.instance))
            except OSError:
                pass

    def shell(self, *command: str, timeout_s: float = 15.0) -> subprocess.CompletedProcess:
        """A command of PX4's shell on this instance (``px4-param --instance I show EKF2_EV_CTRL``:
        ``shell("param", "show", "EKF2_EV_CTRL")``), through the ``px4-*`` client of the build;
        its output (PX4 prints it on the client's stdout) and exit code."""
        if self.ports is None or not command:
            raise BenchError("PX4 is not started" if self.ports is None else "no command")
        client = self.px4_bin.parent / f"px4-{command[0]}"
        if not client.exists():
            raise BenchError(f"{client}: no such PX4 client in the build")
        return subprocess.run([str(client), "--instance", str(self.ports.instance), *command[1:]],
                              cwd=str(self.rootfs), capture_output=True, text=True, errors="replace",
                              timeout=timeout_s, stdin=subprocess.DEVNULL)


# ------------------------------------------------------------------------------ a real PX4 on the slung-load physics
class Px4HilBench(Bench):
    """The emulated bench's processes with a real PX4 SITL flying the physics: ``slung sim
    --autopilot px4`` (the physics as PX4's simulator, :mod:`sim.bench.hil_runtime`, which starts
    PX4 itself in ``RUN/px4``, its console in ``RUN/px4.log``, its ULog under ``RUN/px4/log/``;
    the QTM server fed from the same physics), ``slung bridge`` against that QTM server, and
    ``slung fly mission MISSION --mavlink udpin://127.0.0.1:14540+I --autopilot-sysid I+1``
    against PX4's own offboard link. Any mission of the emulated bench (default ``bench``: the
    load lifted off the floor, the circle, set-down, landing).

    The same use as :class:`Bench` (``start``, ``start_app``, ``stop``, a context manager);
    stopping the simulator stops PX4 (first, while the physics still answers it, so its logger
    closes the ULog)."""

    def __init__(self, px4: str, mission: str = DEFAULT_MISSION, run_dir: Path | None = None, *,
                 instance: int | None = None, profile: str = "vision-only", params: dict[str, str] | None = None,
                 params_file: str | None = None, sim_args: list[str] | None = None,
                 ready_timeout_s: float = 120.0, rt_priority: int = 0, app_mavlink_port: int | None = None,
                 relay_factory=None):
        from sim.px4 import sitl

        if profile not in sitl.PROFILES:
            raise ValueError(f"PX4 profile {profile!r}: one of {', '.join(sitl.PROFILES)}")
        if instance is not None and not (isinstance(instance, int) and 0 <= instance <= 9):
            raise ValueError(f"PX4 instance {instance!r}: must be within 0..9")
        self.px4_bin, self.etc = sitl.check_binary(px4, hil=True)  # ValueError says what is wrong
        super().__init__(mission, run_dir, sim_args=sim_args, ready_timeout_s=ready_timeout_s,
                         rt_priority=rt_priority)
        self.profile = profile
        self.params = {}
        for n, v in (params or {}).items():
            n, v = sitl.check_param(n, v)
            self.params[n] = v
        self.params_file = params_file
        if params_file:
            sitl.read_param_file(params_file)  # ValueError names the line
        self.requested_instance = instance
        self.ports = None
        #: ``relay_factory(px4_port)`` (the port PX4 sends its offboard link to, 14540 + I), called
        #: at the end of :meth:`start`: something between PX4 and the app (the
        #: tests' UDP relay, bound there and forwarding to ``app_mavlink_port``, where the app
        #: then listens); None: the app listens on PX4's port itself
        self.relay_factory = relay_factory
        self.relay = None
        self.app_mavlink_port = app_mavlink_port

    @property
    def rootfs(self) -> Path:
        """PX4's working folder (its ULog under ``log/``)."""
        return self.run_dir / "px4"

    @property
    def px4_console(self) -> Path:
        return self.run_dir / "px4.log"

    def ulogs(self) -> list[Path]:
        from sim.bench.hil_runtime import ulog_files

        return ulog_files(self.rootfs)

    def sim_argv(self) -> list[str]:
        argv = super().sim_argv()
        argv += ["--autopilot", "px4", "--px4", str(self.px4_bin), "--px4-instance", str(self.ports.instance),
                 "--px4-dir", str(self.rootfs), "--px4-profile", self.profile, "--px4-ready-timeout",
                 f"{self.ready_timeout_s:g}"]
        if self.params_file:
            argv += ["--px4-params", str(self.params_file)]
        for n, v in self.params.items():
            argv += ["--px4-param", f"{n}={v}"]
        # the emulated vehicle's MAVLink options name nobody here: PX4 has its own link
        i = argv.index("--mavlink-port")
        del argv[i:i + 4]
        return argv

    def start(self) -> None:
        from sim.bench.hil_runtime import hil_instance

        if self.rootfs.exists():
            raise BenchError(f"{self.rootfs} exists: each run needs a fresh PX4 working folder (parameters from "
                             "the airframe); give another run folder")
        try:
            instance = hil_instance(self.requested_instance)
        except ValueError as e:
            raise BenchError(f"PX4 {e}" if self.requested_instance is not None else str(e)) from None
        from sim.px4 import sitl

        self.ports = sitl.Px4Ports(instance)
        self.addr.mavlink_port = self.ports.offboard_remote
        super().start()
        if self.relay_factory is not None:  # after the simulator checked PX4's ports free
            self.relay = self.relay_factory(self.ports.offboard_remote)
            self.addr.mavlink_port = self.app_mavlink_port

    def fly_argv(self, extra: list[str] = ()) -> list[str]:
        """``slung fly mission MISSION`` against this PX4 (before :meth:`start` chose the
        instance, the first candidate's system id: for checking the arguments only)."""
        from sim.px4 import sitl

        argv = super().fly_argv(list(extra))
        ports = self.ports or sitl.Px4Ports(self.requested_instance if self.requested_instance is not None
                                            else sitl.DEFAULT_INSTANCES[0])
        k = argv.index("--yes")
        return argv[:k] + ["--autopilot-sysid", str(ports.sysid)] + argv[k:]

    def stop(self) -> None:
        """Stop every process (app, bridge, simulator with its PX4: the simulator last); PX4's
        client socket ``/tmp/px4-sock-I`` is removed once its server is gone."""
        from sim.px4 import sitl

        super().stop()
        if self.relay is not None:
            self.relay.close()
        if self.ports is not None and not sitl.px4_lock_held(self.ports.instance):
            try:
                os.unlink(sitl.SOCKET_FILE.format(self.ports.instance))
            except OSError:
                pass
