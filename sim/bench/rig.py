"""The bench rig: ``slung sim --mocap qtm`` and ``slung bridge`` as separate processes on free
ports of 127.0.0.1, and the app (``slung fly``) against them, each in its own process group.

Used by ``slung bench``, ``slung benchmark bench`` and the end-to-end tests. Every process is
stopped on every way out: SIGTERM to its group, then SIGKILL after a bounded wait
(:meth:`Child.stop`); :class:`Bench` as a context manager stops all of them, the simulator last.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from app.plumbing.net import free_local_port

REPO = Path(__file__).resolve().parents[2]
DEFAULT_MISSION = "bench"
#: The roles' QTM names on the bench (the simulator serves them, the bridge maps them).
VEHICLE_BODY, LOAD_BODY = "vehicle", "load"


class BenchError(RuntimeError):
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

    @property
    def pid(self) -> int:
        return self.proc.pid

    def start_reader(self) -> None:
        if self.proc.stdout is None:
            return
        self._reader = threading.Thread(target=self._read, name=f"bench-{self.name}-out", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        out = open(self.log_path, "w") if self.log_path else None
        try:
            for raw in self.proc.stdout:
                line = raw.rstrip("\n")
                if out:
                    out.write(line + "\n")
                    out.flush()
                with self._cond:
                    self.lines.append(line)
                    self._cond.notify_all()
        finally:
            if out:
                out.close()
            with self._cond:
                self._cond.notify_all()

    def wait_for(self, pattern: str, timeout_s: float, since: int = 0) -> re.Match:
        """The first output line from line ``since`` on matching ``pattern``; BenchError if the
        process exits or ``timeout_s`` passes first (the error quotes the process's last lines)."""
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout_s
        seen = since
        with self._cond:
            while True:
                for line in self.lines[seen:]:
                    m = rx.search(line)
                    if m:
                        return m
                seen = len(self.lines)
                if self.proc.poll() is not None and (self._reader is None or not self._reader.is_alive()):
                    raise BenchError(f"{self.name} exited with code {self.proc.returncode} before it was ready:\n"
                                     + self.tail())
                left = deadline - time.monotonic()
                if left <= 0:
                    raise BenchError(f"{self.name} was not ready within {timeout_s:g} s:\n" + self.tail())
                self._cond.wait(min(left, 0.2))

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
          env: dict | None = None, stdin=subprocess.DEVNULL, rt_priority: int = 0) -> Child:
    """Start ``python -m app.cli ARGV`` (this interpreter, this source tree) in a new process
    group. ``capture``: stdout+stderr into the reader (and ``log_path``); otherwise inherited.
    ``rt_priority`` (1..99): the whole process SCHED_FIFO at that priority, every thread it
    starts inheriting it (refused: normal priority; :func:`app.plumbing.rtsched.process_fifo`)."""
    e = dict(os.environ if env is None else env)
    e["PYTHONUNBUFFERED"] = "1"
    e.setdefault("PYTHONPATH", str(REPO))
    pre = None
    if rt_priority:
        from app.plumbing.rtsched import process_fifo

        def pre():
            process_fifo(rt_priority)
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", *argv], cwd=str(REPO), env=e, stdin=stdin,
                            stdout=subprocess.PIPE if capture else None,
                            stderr=subprocess.STDOUT if capture else None,
                            text=True, bufsize=1, start_new_session=True, preexec_fn=pre)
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


class Bench:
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

    def __enter__(self) -> "Bench":
        try:
            self.start()
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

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
        for attempt in range(3):
            self.bridge = spawn("bridge", ["bridge", "--qtm", f"127.0.0.1:{self.addr.qtm_port}",
                                           "--body", f"vehicle={VEHICLE_BODY}", *self._load_body_args(),
                                           "--listen", self.addr.zenoh_endpoint, "--prefix", self.addr.prefix,
                                           "--status-period", "1"],
                                log_path=self.run_dir / "bridge.log", rt_priority=self.rt_priority)
            self.children.append(self.bridge)
            try:
                self.bridge.wait_for(r"\[bridge\] streaming", self.ready_timeout_s)
                return
            except BenchError:
                # the free port was taken between its choice and the bridge's bind: another one
                if attempt == 2 or not any("already in use" in line for line in self.bridge.lines):
                    raise
                self.bridge.stop()
                self.addr.zenoh_endpoint = f"tcp/127.0.0.1:{free_local_port(socket.SOCK_STREAM)}"

    def fly_argv(self, extra: list[str] = ()) -> list[str]:
        """``slung fly mission MISSION`` against this bench (``--yes``: nobody types on the bench)."""
        return ["fly", "mission", self.mission, "--config", self.mission, "--mavlink", self.addr.mavlink_url,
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
