"""The fault campaign on the bench: the catalogue of faults, their verdicts, one fault's run
(``slung faults``, :mod:`app.commands.faults`, is its command line).

Each fault flies the bench mission once on a fresh bench (``slung sim --mocap qtm``, ``slung
bridge``, ``slung fly`` as separate processes, real MAVSDK, zenoh and qtm-rt client) and injects
the fault where it happens, never inside the app:

* the simulator and its QTM server (``slung sim --fault-port``, :mod:`sim.bench.faults`): occlusions,
  latency, QTM restarts, duplicated / out-of-order frames, a marker swap, the two bodies' labels
  swapped, a stalled stream re-sending the same poses, thrust steps, gusts, battery sag;
* the plant differs from the configuration (``slung sim --param``; the app is told the nominal);
* the network (:mod:`sim.bench.relays`): a TCP relay between the app and the bridge's zenoh endpoint
  that stops carrying bytes, a UDP relay between the vehicle and the app that drops packets;
* processes: the bridge killed, the app stopped (SIGSTOP / SIGCONT) or killed (SIGKILL), a
  second ``slung fly`` started against the same addresses;
* people: the safety pilot's mode switch or kill switch, sent as a ground station does
  (MAVLink from system id 255 to the vehicle);
* the set-up: QTM calibrated y up, the bridge's body names swapped, the log folder read-only,
  the app told a wrong cable length (``[flight]`` of its configuration; the plant is nominal).

A fault in flight is injected once the app flies the mission in the air, a fixed time into
tracking; a fault of the set-up is there before the app starts. Its expected outcome is
written next to it: ``ride`` (the mission completes, the load's tracking error stays under
the bound), ``failsafe`` (the flight ends not completed, the reason named in the log contains
the expected words, the vehicle ends disarmed on the floor) or ``refused`` (the app refuses
before arming: exit code 2, the vehicle never armed by the simulator's truth, the reason on
its console or in its log contains the expected words, no traceback).
Every run also checks, from the outside: the app did not crash (exit code 0 or 1, or the
kill itself; 2 for a refusal), the flight log reads back (complete, or up to the kill), the
vehicle and the load stayed inside the mission's geofence (the simulator's truth track), the
vehicle armed at most once, the load touched the floor at most once after it was lifted (its
set-down; not judged where the fault drops the vehicle). Cases with the MAVLink witness
(:class:`sim.bench.faults.MavlinkWitness` between vehicle and app) also check, from the
vehicle's side, what the app sent it after the fault and that one program alone sent it.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import socket
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path
from collections.abc import Callable

from app.plumbing.net import free_local_port

from sim.bench.rig import LOAD_BODY, VEHICLE_BODY, Bench, BenchError, _start_on_a_free_zenoh_port, spawn

#: an app status line with the vehicle tracking the reference in the air
TRACKING = r"s track\s.*link=armed OFFBOARD IN_AIR"
#: the app's first status line in the tracking phase (the hand-over to the mission is over)
TRACK_LINE = r"s track\s"
#: the exit code of a refusal before arming (``slung fly``'s EXIT_REFUSED)
EXIT_REFUSED = 2
#: a refused app must have ended within this long [s] (its pre-flight waits are bounded by
#: the connect timeout, 20 s, and the armability wait, 10 s)
REFUSAL_TIMEOUT_S = 120.0
#: the app's console lines that say why it stopped (a refusal, a write error), not its progress
CONSOLE_REASON = r"^slung fly: (?!connecting|waiting for|arming|Foxglove|model check|hand-over|mocap gap)"
#: ride-through: the load's largest tracking error [m] stays below this. A completed mission is
#: already inside the flight's own bounds (tracking error 0.1 m held 1 s, the watchdog's 0.1 m
#: rms over 2 s); this bound catches what those let through: a spike shorter than their
#: persistence (one frame 2 m off, a gust). The bench mission's own is 5 mm; the gust's 9 cm.
RIDE_MAX_ERR_M = 0.30
#: the gaps a lab has, ridden through on the model: the load's tracking error stays below this [m]
RIDE_GAP_MAX_ERR_M = 0.05
#: a simulator missing more of its physics deadlines than this [%] is not running in real time
#: (the machine is swamped): a failed run is flown once more, and both are reported
SWAMPED_MISS_PCT = 2.0


@dataclass(frozen=True)
class FaultCase:
    name: str
    what: str                       # the fault, in words
    expected: str                   # "ride", "failsafe" or "refused"
    expect_text: str                # the expected outcome, in words
    inject: Callable | None         # inject(ctx) after the app tracks for ``at_s`` (None: a set-up fault)
    reason_words: tuple[str, ...] = ()   # failsafe / refused: any of these in the reasons (log, console)
    sim_args: tuple[str, ...] = ()
    mav_relay: bool = False
    zenoh_relay: bool = False
    at_s: float = 2.0
    max_err_m: float = RIDE_MAX_ERR_M
    killed: bool = False            # the app is killed: its exit code is the kill's
    #: the app must send no action after this event of its log: a kind ("takeover") or
    #: "kind:text" ("armed:disarmed")
    no_action_after: str | None = None
    # ---- the set-up (before the app starts)
    before_bridge: Callable | None = None   # before_bridge(ctx): the simulator runs, the bridge is not started
    prepare: Callable | None = None         # prepare(ctx): the bench runs, the app is not started
    bridge_bodies: tuple[str, ...] | None = None   # the bridge's --body arguments instead of the bench's
    #: the app's [flight] table told other values than the plant's ((key, value) pairs): the
    #: configuration is wrong, the plant is the mission's
    flight_config: tuple[tuple[str, float], ...] = ()
    # ---- further outside checks
    check_touchdowns: bool = True           # the load's floor contacts are judged (not where the vehicle falls)
    witness: bool = False                   # the MAVLink witness relay between vehicle and app
    quiet_after: str | None = None          # witness: no command from the app after this mark (Ctx.marks)
    setpoints_stop_s: float | None = None   # witness: no setpoint this long after ``quiet_after``
    one_sender: bool = False                # witness: one program alone sent to the vehicle
    silent: bool = False                    # witness: nothing at all reached the vehicle from the app
    console_has: tuple[str, ...] = ()       # regexes each matching a line of the app's output
    console_before_track: tuple[str, ...] = ()  # ... a line before its first tracking status line
    console_max_lines: int | None = None    # the app's output has at most this many lines
    log_stops: str | None = None            # the flight log must stop early, its note saying this


@dataclass
class Ctx:
    bench: Bench
    fault_port: int
    mav: object = None
    tcp: object = None
    notes: list[str] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)   # what an injector found wrong (judged with the rest)
    marks: dict = field(default_factory=dict)           # name -> CLOCK_MONOTONIC ns of a moment of the fault
    fly_extra: list[str] = field(default_factory=list)  # further arguments of the app


def _sim_fault(kind: str, duration_s: float = 0.0, value: float = 0.0):
    def inject(ctx: Ctx) -> None:
        from sim.bench.faults import send_fault

        r = send_fault(ctx.fault_port, kind, duration_s, value)
        if not r.get("ok"):
            raise BenchError(f"the simulator refused the fault: {r.get('error')}")
        ctx.notes.append(f"{kind} at simulated t = {r['t_s']:.2f} s")
    return inject


def _mav_loss(p: float, window_s: float):
    def inject(ctx: Ctx) -> None:
        ctx.mav.loss = p
        time.sleep(window_s)
        ctx.mav.loss = 0.0
        ctx.notes.append(f"MAVLink relay dropped {ctx.mav.dropped} of {ctx.mav.dropped + ctx.mav.passed} packets")
    return inject


def _mav_cut(ctx: Ctx) -> None:
    ctx.mav.cut.set()


def _zenoh_cut(ctx: Ctx) -> None:
    ctx.tcp.cut.set()
    time.sleep(1.0)
    ctx.tcp.cut.clear()


def _kill_bridge(ctx: Ctx) -> None:
    ctx.bench.bridge.stop(signal.SIGKILL)


def _stall_app(ctx: Ctx, seconds: float = 0.2) -> None:
    os.killpg(ctx.bench.app.pid, signal.SIGSTOP)
    t0 = time.monotonic()
    time.sleep(seconds)
    os.killpg(ctx.bench.app.pid, signal.SIGCONT)
    ctx.notes.append(f"app stopped for {time.monotonic() - t0:.3f} s")


def _kill_app(ctx: Ctx) -> None:
    os.killpg(ctx.bench.app.pid, signal.SIGKILL)


class _GroundStation:
    """A ground station on the vehicle's MAVLink port (system id 255, component 190, as
    QGroundControl): what a safety pilot's switches and a lab's ground station send. Each
    command waits for the vehicle's COMMAND_ACK (its telemetry also arrives here: a ground
    station that spoke is one of the vehicle's peers)."""

    def __init__(self, ctx: Ctx):
        os.environ.setdefault("MAVLINK20", "1")
        from pymavlink.dialects.v20 import common as mavlink

        m = next(re.search(r"MAVLink udp ([\d.]+):(\d+)", ln) for ln in ctx.bench.sim.lines if "MAVLink udp" in ln)
        self.addr = (m.group(1), int(m.group(2)))
        self.mavlink = mavlink
        self.enc = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.dec = mavlink.MAVLink(None)
        self.dec.robust_parsing = True
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.settimeout(0.1)

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.enc), self.addr)

    def command(self, command: int, *params: float, timeout_s: float = 2.0) -> str:
        """Send COMMAND_LONG ``command`` and return the vehicle's answer (``MAV_RESULT_*`` name,
        or ``"no answer"``)."""
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        self._drain()   # the telemetry queued meanwhile would fill the socket's buffer: the answer lost
        self.send(self.enc.command_long_encode(1, 1, command, 0, *p))
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                data, _ = self.sock.recvfrom(65536)
            except (TimeoutError, OSError):
                continue
            for m in self.dec.parse_buffer(data) or []:
                if m.get_type() == "COMMAND_ACK" and m.command == command:
                    return self.mavlink.enums["MAV_RESULT"][m.result].name
        return "no answer"

    def _drain(self) -> None:
        self.sock.setblocking(False)
        try:
            while True:
                self.sock.recvfrom(65536)
        except OSError:   # BlockingIOError: empty
            pass
        finally:
            self.sock.settimeout(0.1)

    def close(self) -> None:
        self.sock.close()


def _pilot_command(ctx: Ctx, gs: _GroundStation, what: str, command: int, *params: float) -> None:
    """One command of the pilot's: its answer noted; a vehicle that did not accept it is a
    problem of the run (the fault was not what the case says)."""
    ctx.marks.setdefault("pilot", time.monotonic_ns())
    r = gs.command(command, *params)
    ctx.notes.append(f"pilot: {what}: vehicle answered {r}")
    if r != "MAV_RESULT_ACCEPTED":
        ctx.problems.append(f"the vehicle did not accept the pilot's {what}: {r}")


def _pilot(main: int, sub: int, land_after_s: float | None, name: str = ""):
    """A safety pilot's mode switch, sent as a ground station does (MAV_CMD_DO_SET_MODE from
    system id 255 to the vehicle's MAVLink port); with ``land_after_s`` the pilot lands after
    that long (a Position hold or a Hold would otherwise last until the battery ends)."""
    def inject(ctx: Ctx) -> None:
        gs = _GroundStation(ctx)
        try:
            _pilot_command(ctx, gs, f"switch to {name or f'custom mode {main}/{sub}'}", gs.mavlink.MAV_CMD_DO_SET_MODE,
                           1, main, sub)
            if land_after_s is not None:
                time.sleep(land_after_s)
                _pilot_command(ctx, gs, f"switch to Land {land_after_s:g} s later", gs.mavlink.MAV_CMD_DO_SET_MODE,
                               1, 4, 6)
        finally:
            gs.close()
    return inject


#: The lab's global origin a ground station gives a PX4 without GNSS (SET_GPS_GLOBAL_ORIGIN):
#: any fixed point [deg, deg, m]; with it EKF2 has a global position and Hold can run.
LAB_ORIGIN = (48.0, 11.0, 500.0)


def _ground_station_sets_origin(ctx: Ctx) -> None:
    """Before the flight, the lab's ground station gives the vehicle its global origin
    (SET_GPS_GLOBAL_ORIGIN from system id 255), as a mocap lab does whose pilot may switch to Hold."""
    gs = _GroundStation(ctx)
    try:
        lat, lon, alt = LAB_ORIGIN
        gs.send(gs.enc.set_gps_global_origin_encode(1, int(lat * 1e7), int(lon * 1e7), int(alt * 1000), 0))
        ctx.notes.append(f"ground station set the global origin {lat:g}, {lon:g}, {alt:g} m")
        time.sleep(0.2)
    finally:
        gs.close()


def _pilot_kill(ctx: Ctx) -> None:
    """The pilot's kill switch: a forced disarm (MAV_CMD_COMPONENT_ARM_DISARM, param1 0,
    param2 21196) from the ground station, in flight."""
    gs = _GroundStation(ctx)
    try:
        _pilot_command(ctx, gs, "kill switch (forced disarm)", gs.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196)
    finally:
        gs.close()


def _second_app(ctx: Ctx) -> None:
    """A second ``slung fly`` of the same mission against the same addresses (MAVLink, zenoh,
    prefix; its own log folder), started while the first flies; it must refuse with exit 2
    having sent the vehicle nothing. Waits for it to end and judges it."""
    bench = ctx.bench
    logs = bench.run_dir / "second-app"
    logs.mkdir(parents=True, exist_ok=True)
    ctx.marks["second_app"] = time.monotonic_ns()
    child = spawn("app-2", bench.fly_argv(["--status-period", "0.25", "--log-dir", str(logs)]),
                  log_path=bench.run_dir / "app-2.log")
    bench.children.append(child)   # stopped with the bench on every way out
    try:
        rc = child.proc.wait(REFUSAL_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        rc = None
    if child._reader is not None:
        child._reader.join(2.0)
    ctx.marks["second_app_end"] = time.monotonic_ns()
    wall = (ctx.marks["second_app_end"] - ctx.marks["second_app"]) * 1e-9
    reason, problems = refusal_verdict(rc, child.lines, ("already in use",))
    ctx.notes.append(f"second app: exit {rc} after {wall:.1f} s: {reason or 'no reason on its console'}")
    ctx.problems.extend(f"second app: {p}" for p in problems)
    if rc is None:
        child.stop()


def _qtm_y_up(ctx: Ctx) -> None:
    """QTM calibrated y up (the simulator's QTM server set up so before the bridge connects)."""
    _sim_fault("qtm_y_up")(ctx)


def _rogue_mocap(*args: str):
    """A second mocap publisher on the bench's zenoh endpoint and prefix (``python -m
    sim.bench.rogue_mocap ARGS``), a process of the bench (stopped with it); returns once it
    publishes."""
    def inject(ctx: Ctx) -> None:
        b = ctx.bench
        rogue = spawn("rogue", ["--connect", b.addr.zenoh_endpoint, "--prefix", b.addr.prefix, *args],
                      module="sim.bench.rogue_mocap", log_path=b.run_dir / "rogue.log")
        b.children.append(rogue)
        rogue.wait_for(r"\[rogue\] publishing", 20)
        ctx.notes.append("rogue mocap publisher: " + " | ".join(rogue.lines[:2]))
    return inject


def _read_only_log_dir(ctx: Ctx) -> None:
    """The app's ``--log-dir`` an existing folder it cannot write: mode 0555, and, for a root
    user whom file modes do not stop, the immutable attribute too (``chattr +i``; removed when
    the run ends)."""
    d = ctx.bench.run_dir / "logs-read-only"
    d.mkdir(parents=True, exist_ok=True)
    d.chmod(0o555)
    if os.geteuid() == 0:
        r = subprocess.run(["chattr", "+i", str(d)], capture_output=True, text=True, check=False)
        if r.returncode != 0:
            raise BenchError(f"the log folder cannot be made read-only for root here (chattr +i: "
                             f"{(r.stderr or r.stdout).strip()})")
        ctx.marks["immutable"] = str(d)
    if os.access(d, os.W_OK) and os.geteuid() != 0:
        raise BenchError(f"{d} is still writable")
    ctx.notes.append(f"log folder {d} read-only (mode 0555" + (", immutable)" if "immutable" in ctx.marks else ")"))
    ctx.fly_extra += ["--log-dir", str(d)]


#: the app's log folder on a disk that fills in flight: a tmpfs this small [bytes] holds a few
#: seconds of the bench mission's log (about 0.5 MB/s)
SMALL_LOG_DISK_BYTES = 2 * 1024 * 1024


def _small_log_disk(ctx: Ctx) -> None:
    """The app's ``--log-dir`` on a 2 MB tmpfs (mounted here, root only), which fills a few
    seconds into the flight; its log is copied out before the unmount (:func:`_undo_set_up`)."""
    d = ctx.bench.run_dir / "logs-small-disk"
    d.mkdir(parents=True, exist_ok=True)
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={SMALL_LOG_DISK_BYTES}", "tmpfs", str(d)],
                       capture_output=True, text=True, check=False)
    if r.returncode != 0:
        raise BenchError(f"a small disk for the log cannot be mounted here (mount -t tmpfs needs root: "
                         f"{(r.stderr or r.stdout).strip()})")
    ctx.marks["tmpfs"] = str(d)
    ctx.notes.append(f"log folder {d} on a {SMALL_LOG_DISK_BYTES // 1024} KiB tmpfs")
    ctx.fly_extra += ["--log-dir", str(d)]


#: the other offboard program's MAVLink system and component (not the app's 245/190)
OTHER_OFFBOARD_SYSID, OTHER_OFFBOARD_COMPID = 77, 191


def _other_offboard_sender(set_offboard: bool):
    """Another program streaming body-rate setpoints (0.3 rad/s roll, thrust 0, 20 Hz) to the
    vehicle from its own UDP port as MAVLink system 77 / component 191
    (:mod:`sim.px4.offboard_sender`), started 2 s before the app. ``set_offboard``: it has put
    the vehicle in OFFBOARD and its heartbeat reaches the app's link (a PX4 forwarding
    heartbeats): the app sees it before sending anything; otherwise the vehicle stays in Hold and
    the app sees it on PX4's setpoint echoes once its own idle stream has the vehicle in OFFBOARD."""
    def prepare(ctx: Ctx) -> None:
        from sim.px4.offboard_sender import OffboardSender

        m = next(re.search(r"MAVLink udp ([\d.]+):(\d+)", ln) for ln in ctx.bench.sim.lines if "MAVLink udp" in ln)
        s = OffboardSender((m.group(1), int(m.group(2))), sysid=OTHER_OFFBOARD_SYSID, compid=OTHER_OFFBOARD_COMPID,
                           rate_hz=20.0, rates_rad_s=(0.3, 0.0, 0.0), set_offboard=set_offboard,
                           forward_heartbeat_to=("127.0.0.1", ctx.bench.addr.mavlink_port) if set_offboard else None)
        ctx.marks["offboard_sender"] = s.start()   # stopped by _undo_set_up
        time.sleep(2.0)
        ctx.notes.append(f"another offboard program (system {OTHER_OFFBOARD_SYSID}/{OTHER_OFFBOARD_COMPID}) streaming "
                         f"from udp {s.local_address[1]}" + (", the vehicle put in OFFBOARD" if set_offboard else
                                                            ", the vehicle left in Hold"))
    return prepare


def _undo_set_up(ctx: Ctx) -> None:
    sender = ctx.marks.pop("offboard_sender", None)
    if sender is not None:
        sender.stop()
    t = ctx.marks.pop("tmpfs", None)
    if t:
        import shutil

        for f in Path(t).glob("*.mcap"):
            shutil.copy2(f, ctx.bench.run_dir / f.name)
        subprocess.run(["umount", t], capture_output=True, check=False)
    d = ctx.marks.get("immutable")
    if d:
        subprocess.run(["chattr", "-i", d], capture_output=True, check=False)
    ro = ctx.bench.run_dir / "logs-read-only"
    if ro.exists():
        ro.chmod(0o755)


RIDE = ("rides through: mission completed (inside the flight's own bounds: tracking 0.1 m held 1 s, the "
        "watchdog's), largest load tracking error < {:.2f} m")
REFUSED = "refused before arming (exit 2), the vehicle never armed, the reason names {}"
LAND_SOURCES = ("failsafe: two mocap sources on the prefix, named (supervisor) -> LAND on the first publisher's "
                "frames, vehicle disarmed on the floor")
LAND_LOAD = "failsafe: load lost -> HOLD, then land (not completed), vehicle disarmed on the floor"
LAND_VEH = "failsafe: vehicle pose lost -> autopilot LAND, vehicle disarmed on the floor"
LAND_MOCAP = "failsafe: mocap lost (supervisor) -> LAND, vehicle disarmed on the floor"
LAND_PX4 = "failsafe: the vehicle's own offboard-loss failsafe lands it, app ends not completed"
TAKEN = ("the pilot has the vehicle: the app stops its setpoints and sends no command, logs until the disarm, "
         "ends not completed naming the takeover")
#: a ground station's system id may command the bench vehicle (the app's too)
_GCS_ALLOWED = ("--mavlink-allow-sysid", "245", "--mavlink-allow-sysid", "255")
_OTHER_ALLOWED = ("--mavlink-allow-sysid", "245", "--mavlink-allow-sysid", str(OTHER_OFFBOARD_SYSID))
LAND_SAT = ("failsafe: disturbance beyond b_max -> estimator saturated -> HOLD, then land (not completed), "
            "vehicle disarmed on the floor")


def _ride(e=RIDE_MAX_ERR_M):
    return RIDE.format(e)


FAULTS: list[FaultCase] = [
    FaultCase("none", "no fault: the reference flight", "ride", _ride(), lambda ctx: None),
    FaultCase("load_occluded_0.1s", "load marker occluded 0.1 s", "ride", _ride(), _sim_fault("occlude_load", 0.1)),
    # The gaps a lab has (the load hidden by the vehicle and the cable, a label swap, a stalled
    # stream): ridden through on the model (the estimator's ride-through, 0.5 s vehicle, 1.5 s
    # load), each with the load's error under 5 cm; beyond the limits the failsafes land.
    FaultCase("load_occluded_0.5s", "load marker occluded 0.5 s", "ride", _ride(RIDE_GAP_MAX_ERR_M),
              _sim_fault("occlude_load", 0.5), max_err_m=RIDE_GAP_MAX_ERR_M),
    FaultCase("load_occluded_1s", "load marker occluded 1 s", "ride", _ride(RIDE_GAP_MAX_ERR_M),
              _sim_fault("occlude_load", 1.0), max_err_m=RIDE_GAP_MAX_ERR_M),
    FaultCase("load_occluded_3s", "load marker occluded 3 s", "failsafe", LAND_LOAD, _sim_fault("occlude_load", 3.0),
              reason_words=("load",)),
    FaultCase("vehicle_lost_0.05s", "vehicle body lost 0.05 s", "ride", _ride(), _sim_fault("occlude_vehicle", 0.05)),
    FaultCase("vehicle_lost_0.3s", "vehicle body lost 0.3 s", "ride", _ride(RIDE_GAP_MAX_ERR_M),
              _sim_fault("occlude_vehicle", 0.3), max_err_m=RIDE_GAP_MAX_ERR_M),
    FaultCase("vehicle_lost_1s", "vehicle body lost 1 s", "failsafe", LAND_VEH, _sim_fault("occlude_vehicle", 1.0),
              reason_words=("vehicle pose", "mocap lost")),
    FaultCase("vehicle_lost_2s", "vehicle body lost 2 s", "failsafe", LAND_VEH, _sim_fault("occlude_vehicle", 2.0),
              reason_words=("vehicle pose", "mocap lost")),
    FaultCase("labels_swapped_0.1s", "the vehicle's and the load's labels swapped for 0.1 s", "ride",
              _ride(RIDE_GAP_MAX_ERR_M), _sim_fault("swap_labels", 0.1), max_err_m=RIDE_GAP_MAX_ERR_M),
    FaultCase("frame_resent_0.5s", "QTM stalled: the same poses re-sent with new frame numbers for 0.5 s", "ride",
              _ride(RIDE_GAP_MAX_ERR_M), _sim_fault("freeze", 0.5), max_err_m=RIDE_GAP_MAX_ERR_M),
    FaultCase("latency_spike_50ms", "mocap stream held 50 ms once", "ride", _ride(), _sim_fault("latency_spike", 0.0, 0.05)),
    FaultCase("qtm_restart", "QTM new measurement mid-flight: frame numbers and capture clock restart", "ride", _ride(),
              _sim_fault("qtm_restart", 0.0)),
    FaultCase("frames_duplicated", "every frame sent twice for 1 s", "ride", _ride(), _sim_fault("duplicate", 1.0)),
    FaultCase("frames_out_of_order", "frames swapped in pairs for 1 s", "ride", _ride(), _sim_fault("reorder", 1.0)),
    FaultCase("marker_swap_2m", "one frame with the vehicle 2 m off", "ride", _ride(), _sim_fault("marker_swap", 0.0, 2.0)),
    # +0.5 N on the bench's +0.1 N is 0.6 N against b_max = 0.39 N (the bound the flight
    # configuration derives from the stated uncertainties): beyond what the law's estimator is
    # stated to handle, so the flight code's estimator-saturation check (b_hat past b_max for
    # saturation_persist_s) is the designed outcome: HOLD, then land, named in the log. A
    # ride-through would mean the check failed to see a disturbance outside its bound.
    FaultCase("thrust_step_0.5N", "thrust disturbance steps by +0.5 N (above b_max) for good", "failsafe", LAND_SAT,
              _sim_fault("thrust_step", 0.0, 0.5), reason_words=("estimator saturated",)),
    FaultCase("gust", "a 3 m/s gust along x for 2 s", "ride", _ride(), _sim_fault("gust", 2.0, 3.0)),
    FaultCase("battery_sag", "thrust lost 0.4 N over 5 s (battery sag)", "ride", _ride(), _sim_fault("battery_sag", 5.0, 0.4)),
    FaultCase("load_30pct_heavier", "the load 30 % heavier than configured", "ride", _ride(), lambda ctx: None,
              sim_args=("--param", "load.mass_kg=@1.3",)),
    FaultCase("cable_20pct_longer", "the cable 20 % longer than configured", "ride", _ride(), lambda ctx: None,
              sim_args=("--param", "load.cable_length_m=@1.2",)),
    FaultCase("zenoh_cut_1s", "the zenoh path (bridge -> app) carries nothing for 1 s", "failsafe", LAND_MOCAP, _zenoh_cut,
              reason_words=("mocap lost", "vehicle pose"), zenoh_relay=True),
    FaultCase("bridge_killed", "the bridge process killed (SIGKILL)", "failsafe", LAND_MOCAP, _kill_bridge,
              reason_words=("mocap lost", "vehicle pose")),
    FaultCase("mavlink_loss_10pct", "MAVLink 10 % packet loss both ways for 6 s", "ride", _ride(), _mav_loss(0.10, 6.0),
              mav_relay=True),
    # 50 % loss: PX4 stays in OFFBOARD (the 250 Hz setpoints still arrive at ~125 Hz, far above
    # the 2 Hz it needs; COM_OF_LOSS_T = 1 s would take 250 losses in a row), so the vehicle's
    # own failsafe must not trigger and the app has no reason to end the mission. MAVSDK may
    # report the heartbeat lost (1 Hz HEARTBEATs, its 3 s timeout: 3 losses in a row, 1 in 8
    # per 3 s); the supervisor notes it and can do nothing else (no action reaches a vehicle it
    # does not hear). What the loss costs is the setpoints' age: each is held one period more
    # on average, tens of milliseconds at the tail, against the pitch loop's delay margin. The
    # expectation stays a ride-through with the nominal bound: a lab flies through a lossy radio
    # only if the error stays bounded as stated, and a failure here says the loop's delay
    # margin, not the expectation, is what to fix.
    FaultCase("mavlink_loss_50pct", "MAVLink 50 % packet loss both ways for 6 s", "ride", _ride(), _mav_loss(0.50, 6.0),
              mav_relay=True),
    FaultCase("mavlink_cut", "MAVLink link cut both ways for good", "failsafe", LAND_PX4, _mav_cut,
              reason_words=("heartbeat", "link", "offboard"), mav_relay=True),
    FaultCase("app_stalled_200ms", "the app process stopped 200 ms (SIGSTOP, SIGCONT)", "ride", _ride(), _stall_app),
    FaultCase("pilot_position", "the safety pilot switches to Position mid-flight, lands 3 s later", "failsafe", TAKEN,
              _pilot(3, 0, 3.0, "Position"), reason_words=("stopped commanding",), sim_args=_GCS_ALLOWED, no_action_after="takeover"),
    FaultCase("pilot_land", "the safety pilot switches to Land mid-flight", "failsafe", TAKEN, _pilot(4, 6, None, "Land"),
              reason_words=("stopped commanding",), sim_args=_GCS_ALLOWED, no_action_after="takeover"),
    # 1 s stopped: MAVSDK's re-sending stops with the process, so PX4 sees no setpoint for
    # COM_OF_LOSS_T (0.5 s, set by the app) and lands by itself; the app, resumed, finds PX4 in
    # Land, sends nothing more and names the stop as the cause
    FaultCase("app_stopped_1s", "the app process stopped 1 s (SIGSTOP, SIGCONT)", "failsafe",
              "PX4's offboard-loss failsafe lands after 0.5 s; the app names its own stop, sends nothing more",
              lambda ctx: _stall_app(ctx, 1.0), reason_words=("process stopped",)),
    FaultCase("app_killed", "the app killed mid-flight (SIGKILL)", "failsafe",
              "the vehicle lands by itself (offboard-loss failsafe), the log reads back to within 1 s of the kill",
              _kill_app, killed=True),
    # Hold (AUTO.LOITER) needs a global position (PX4's mode_requirements), which a vision-only
    # lab's PX4 has only with a global origin: the bench vehicle, like PX4, refuses the switch
    # without one ("Switching to Hold is currently not available") and the app, which never sets
    # an origin (its own HOLD falls back to LAND when refused), flies on. A lab whose pilot has
    # Hold on a switch gives the vehicle its origin from the ground station before the flight
    # (SET_GPS_GLOBAL_ORIGIN): so does this case, then the pilot switches to Hold in the circle
    # (the vehicle's ACCEPTED checked), holds 3 s and switches to Land. The witness between
    # vehicle and app checks from the vehicle's side that no command of the app's and no
    # setpoint later than 0.5 s after the switch reached it.
    FaultCase("pilot_hold", "the safety pilot switches to Hold mid-flight (a global origin set), lands 3 s later",
              "failsafe", TAKEN, _pilot(4, 3, 3.0, "Hold"), reason_words=("stopped commanding",),
              sim_args=_GCS_ALLOWED, prepare=_ground_station_sets_origin, no_action_after="takeover", witness=True,
              quiet_after="pilot", setpoints_stop_s=0.5),
    # The kill switch disarms in the air (forced): the vehicle and the load fall to the floor.
    # PX4 then reports the mode asked last (OFFBOARD): no mode change tells the app of it, only
    # the disarm. The load's touch-down count is not judged (it falls, and the vehicle on or
    # beside it; both are still reported), the geofence is (a fall is straight down). From the
    # vehicle's side (the witness): no command of the app's after the kill; from the truth: the
    # vehicle never armed again; the reason must name the disarm as not the app's (the pilot's
    # kill).
    FaultCase("pilot_kill", "the safety pilot's kill switch mid-flight (forced disarm, the vehicle falls)", "failsafe",
              "the vehicle falls disarmed; the app stops, never re-arms, sends no command after the kill, ends not "
              "completed naming the disarm as the pilot's (not its own)", _pilot_kill,
              reason_words=("pilot", "kill", "without the app"), sim_args=_GCS_ALLOWED,
              no_action_after="armed:disarmed", witness=True, quiet_after="pilot", check_touchdowns=False),
    # ---- refused before arming: the set-up is wrong, the app must see it and arm nothing
    # QTM calibrated y up: the heights arrive in y, every attitude is turned 90 deg about x; the
    # bridge warns and passes them on; the app's pre-flight compares the mocap tilt with PX4's
    # IMU (gravity): the vehicle on the floor is level, its mocap pose tilted 90 deg
    FaultCase("qtm_y_up", "QTM set up y up (y and z swapped, attitudes turned 90 deg about x)", "refused",
              REFUSED.format("QTM's axes (not z up)"), None, reason_words=("z up",), before_bridge=_qtm_y_up),
    # the bridge told the vehicle's and the load's QTM names the other way round: the vehicle's
    # pose is the load marker's (a 3D marker: no attitude, so no vision pose reaches PX4) and the
    # load's the vehicle body's; the pre-flight shows both rows and must refuse on the vehicle's
    # mocap pose against PX4's (the vision pose not fused, the mocap position off PX4's)
    FaultCase("bodies_swapped", "the bridge started with the body names swapped (--body vehicle=load --body load=vehicle)",
              "refused", REFUSED.format("the mocap bodies") + "; the pre-flight rows of both bodies printed", None,
              reason_words=("mocap position", "vision pose"),
              bridge_bodies=("--body", f"vehicle={LOAD_BODY}", "--body", f"load={VEHICLE_BODY}"),
              console_has=(r"\bmocap vehicle\s+\S", r"\bmocap load\s+\S")),
    # a flight without its log is not flown: the folder is checked before the vehicle is contacted
    FaultCase("log_dir_read_only", "the app's log folder (--log-dir) is read-only", "refused",
              REFUSED.format("--log-dir") + " in one line, no traceback", None, reason_words=("--log-dir",),
              prepare=_read_only_log_dir, console_max_lines=1, witness=True, silent=True),
    # ---- two apps: the second is refused, the first flies on
    # The second `slung fly` (same mission, same MAVLink and zenoh addresses, its own log folder)
    # is started 2 s into the first's circle, on the same computer (the bench's 127.0.0.1: the
    # first app's MAVSDK holds the udpin port). It must refuse (exit 2) having sent nothing: the
    # witness between vehicle and app sees the whole flight's traffic come from one sender (one
    # address, one MAVLink system and component, one unbroken sequence); the first flight must
    # complete as a ride-through (the second's start-up costs CPU on the 2-core bench).
    FaultCase("second_app", "a second slung fly with the same addresses while the first is in the air", "ride",
              "the second app refuses (exit 2) having sent the vehicle nothing; the first "
              + RIDE.format(RIDE_MAX_ERR_M), _second_app, witness=True, one_sender=True),
    # ---- the configuration is wrong, the plant is nominal
    # The app is told a 0.65 m cable ([flight] cable_length_m), the plant's is 0.5 m (-23 %). By
    # its design (app.core.identification, app.runtime.app FlightApp._tell_model_checks) the
    # lift-off measures the cable (|P - p| while the load hangs in SETTLE); within the 25 %
    # tolerance the hand-over goes ahead on the identified length, and the console says, before
    # the mission is flown on it, "hand-over: identified cable 0.5.. m (configured 0.650 m,
    # -23 %) ...: flying the identified values; the configuration is off (cable -23 %) ...".
    # So the expectation is that line before the first tracking status line, then a ride-through.
    # ---- storage: the log's disk fills in flight; the flight goes on and its outcome is the mission's
    FaultCase("log_disk_full", "the app's log folder on a 2 MB disk that fills a few seconds into the flight", "ride",
              "the operator told at once (FLIGHT LOG STOPPED: disk full), the flight goes on and "
              + RIDE.format(RIDE_MAX_ERR_M) + "; the log stops early saying so, no traceback",
              lambda ctx: None, prepare=_small_log_disk, log_stops="disk full",
              console_has=(r"FLIGHT LOG STOPPED: disk full", r"log incomplete: disk full after")),
    # ---- another program streams offboard setpoints: refused before the app sends anything
    FaultCase("other_offboard_source", "another program streams offboard setpoints (system 77) and has put the "
              "vehicle in OFFBOARD", "refused", REFUSED.format("the other offboard source and its system id")
              + "; no setpoint or command sent", None, reason_words=("another program is streaming offboard setpoints",),
              sim_args=_OTHER_ALLOWED, prepare=_other_offboard_sender(True), console_has=(r"system id 77 component 191",)),
    FaultCase("other_offboard_into_hold", "another program streams offboard setpoints (system 77) into the vehicle in "
              "Hold", "refused", REFUSED.format("the other offboard source (PX4's setpoint echoes)"), None,
              reason_words=("another program is streaming offboard setpoints",), sim_args=_OTHER_ALLOWED,
              prepare=_other_offboard_sender(False)),
    FaultCase("second_mocap_source_1m", "a second mocap publisher mid-flight: the live frames again with the vehicle "
              "1 m off, its own zenoh id, for 5 s", "failsafe", LAND_SOURCES,
              _rogue_mocap("--mode", "offset", "--offset", "1,0,0", "--duration", "5"),
              reason_words=("two mocap sources",)),
    FaultCase("mocap_replay_1s", "1 s of the bridge's frames recorded and replayed mid-flight with fresh stamps "
              "(the bridge's zenoh id, its old sequence numbers)", "failsafe", LAND_SOURCES,
              _rogue_mocap("--mode", "replay", "--capture", "1"), reason_words=("two mocap sources",)),
    FaultCase("second_mocap_source_preflight", "a second mocap publisher (the vehicle 1 m off) already on the prefix "
              "when the app starts", "refused", REFUSED.format("two mocap sources and both publishers"), None,
              reason_words=("two mocap sources",), prepare=_rogue_mocap("--mode", "offset", "--offset", "1,0,0")),
    FaultCase("cable_config_wrong", "the app configured with a 0.65 m cable, the real one 0.5 m", "ride",
              "the console says before the hand-over that the identified cable (0.50 m) is not the configured "
              "0.65 m, flies the identified one and " + RIDE.format(RIDE_MAX_ERR_M), lambda ctx: None,
              flight_config=(("cable_length_m", 0.65),),
              console_before_track=(r"hand-over: identified cable 0\.(49|50|51)\d m \(configured 0\.650 m",
                                    r"the configuration is off \(cable -2\d %")),
]
BY_NAME = {f.name: f for f in FAULTS}
#: the CI subset: cheap, one failsafe injected at the simulator's QTM stream and one ride-through
#: on the MAVLink path (with the 1-minute soak, about 3 minutes)
CI_SUBSET = ("vehicle_lost_1s", "mavlink_loss_10pct")


# ------------------------------------------------------------------------------ checks
def _resolve_sim_args(case: FaultCase, mission: str) -> list[str]:
    """``--param key=@F``: F times the configured value (the app keeps the configured one)."""
    from sim.bench.runtime import sim_params_from_args

    out = []
    args = list(case.sim_args)
    nominal = sim_params_from_args(mission, [])
    for i, a in enumerate(args):
        if i > 0 and args[i - 1] == "--param" and "=@" in a:
            key, fac = a.split("=@")
            obj = nominal
            for part in key.split("."):
                obj = getattr(obj, part)
            a = f"{key}={float(obj) * float(fac):.6g}"
        out.append(a)
    return out


def _touchdowns(track: list, on_floor_idx: int = 7, persist: int = 4) -> tuple[int, int]:
    """(lift-offs, touch-downs) of the load in the truth track, each state held >= ``persist`` samples."""
    lifts = downs = 0
    state = None
    run_val, run_n = None, 0
    for row in track:
        v = bool(row[on_floor_idx])
        if v == run_val:
            run_n += 1
        else:
            run_val, run_n = v, 1
        if run_n == persist and v != state:
            if state is not None:
                if v:
                    downs += 1
                else:
                    lifts += 1
            state = v
    return lifts, downs


def _arm_count(track: list, armed_idx: int = 8) -> int:
    """How many times the vehicle armed in the truth track (rising edges of ``armed``)."""
    n, prev = 0, False
    for row in track:
        a = bool(row[armed_idx])
        if a and not prev:
            n += 1
        prev = a
    return n


def console_reasons(lines: list[str]) -> list[str]:
    """The app's console lines that say why it stopped or refused (``slung fly: ...`` other
    than its progress), without the prefix."""
    rx = re.compile(CONSOLE_REASON)
    return [ln[len("slung fly: "):].strip() for ln in lines if rx.search(ln)]


def refusal_verdict(rc: int | None, lines: list[str], words: tuple[str, ...] = (), *,
                    max_lines: int | None = None, log_reasons: list[str] = ()) -> tuple[str, list[str]]:
    """(reason, problems) of an app that should have refused before arming, from its exit code
    and its console output (``lines``, stdout and stderr in order) and the reasons in its log:
    exit code 2, a reason containing any of ``words`` (none given: any reason), no traceback,
    at most ``max_lines`` lines of output."""
    problems = []
    reasons = console_reasons(lines) + [r for r in log_reasons if r]
    reason = reasons[0] if reasons else ""
    if rc != EXIT_REFUSED:
        problems.append(f"expected a refusal before arming (exit {EXIT_REFUSED}), got "
                        + ("no exit (still running)" if rc is None else f"exit {rc}"))
    if not reasons:
        problems.append("no reason on the console or in the log")
    elif words:
        text = " ".join(reasons).lower()
        if not any(w.lower() in text for w in words):
            problems.append(f"no reason naming {' / '.join(words)}: {reason[:160]!r}")
    if any("Traceback" in ln for ln in lines):
        problems.append("a traceback on the console")
    shown = [ln for ln in lines if ln.strip()]
    if max_lines is not None and len(shown) > max_lines:
        problems.append(f"{len(shown)} lines on the console (at most {max_lines})")
    return reason, problems


def _console_problems(case: FaultCase, lines: list[str]) -> list[str]:
    problems = []
    for pat in case.console_has:
        if not any(re.search(pat, ln) for ln in lines):
            problems.append(f"no line of the app's output matches {pat!r}")
    if case.console_before_track:
        rx = re.compile(TRACK_LINE)
        first = next((i for i, ln in enumerate(lines) if rx.search(ln)), None)
        for pat in case.console_before_track:
            hit = next((i for i, ln in enumerate(lines) if re.search(pat, ln)), None)
            if hit is None:
                problems.append(f"no line of the app's output matches {pat!r}")
            elif first is not None and hit > first:
                problems.append(f"the line matching {pat!r} came after the hand-over (line {hit}, tracking from "
                                f"line {first})")
            elif first is None:
                problems.append("the app never reported tracking")
    return problems


def _witness_verdict(case: FaultCase, received: list | None, marks: dict) -> tuple[dict, list[str]]:
    """What the witness between vehicle and app saw, and its problems."""
    from sim.bench.faults import acting_after, senders, sequence_breaks, setpoints_after

    if received is None:
        return {}, ["no MAVLink witness"]
    problems = []
    snd = senders(received)
    fig = {"messages": len(received), "senders": [f"{h}:{p} sys {s} comp {c}: {n}" for (h, p, s, c), n in snd.items()],
           "sequence_breaks": sequence_breaks(received)}
    if case.quiet_after:
        t = marks.get(case.quiet_after)
        if t is None:
            problems.append(f"no {case.quiet_after} moment recorded")
        else:
            acted = acting_after(received, t)
            fig["acting_after"] = [r.describe() for r in acted][:10]
            fig["setpoints_after"] = setpoints_after(received, t)
            if acted:
                problems.append(f"commands of the app reached the vehicle after the {case.quiet_after}: "
                                + ", ".join(r.describe() for r in acted[:5]))
            if case.setpoints_stop_s is not None:
                late = setpoints_after(received, t + int(case.setpoints_stop_s * 1e9))
                fig["setpoints_late"] = late
                if late:
                    problems.append(f"{late} setpoints reached the vehicle more than {case.setpoints_stop_s:g} s after "
                                    f"the {case.quiet_after}")
    if case.silent and received:
        problems.append(f"{len(received)} messages of the app reached the vehicle (nothing expected): "
                        + ", ".join(sorted({r.name for r in received}))[:160])
    if case.one_sender:
        if len(snd) != 1:
            problems.append(f"{len(snd)} senders reached the vehicle (one app expected): {fig['senders']}")
        if fig["sequence_breaks"]:
            problems.append(f"the MAVLink sequence to the vehicle broke {fig['sequence_breaks']} times (a second "
                            "program sending as the same system?)")
        t0, t1 = marks.get("second_app"), marks.get("second_app_end")
        if t0 is not None and t1 is not None:
            fig["acting_while_second_app"] = [r.describe() for r in received
                                              if t0 <= r.t_ns <= t1 + 1_000_000_000 and r.acting][:10]
    return fig, problems


def evaluate(case: FaultCase, *, rc: int | None, log_path: Path | None, stats: dict, geofence, kill_ns: int | None,
             notes: list[str], app_lines: list[str] = (), problems: list[str] = (), witness: list | None = None,
             marks: dict | None = None) -> dict:
    """The verdict of one run from what is outside the app: exit code, console output, flight
    log, the simulator's truth and (``case.witness``) what reached the vehicle. ``problems``:
    those the injectors found."""
    from app.flightlog.summary import log_summary
    from app.flightlog import LogReadError, read_log

    app_lines = list(app_lines)
    refused = case.expected == "refused"
    problems: list[str] = list(problems)
    res = {"name": case.name, "fault": case.what, "expected": case.expect_text, "exit_code": rc,
           "log": str(log_path) if log_path else None, "max_err_m": None, "reason": "", "notes": list(notes)}
    # the app: no crash
    if case.killed:
        if rc not in (-signal.SIGKILL, None):
            problems.append(f"app exit {rc} (expected the kill)")
    elif refused:
        pass   # judged with the refusal below
    elif rc not in (0, 1):
        problems.append(f"app crashed or was refused: exit code {rc}")
    # the log
    phases, reasons = [], []
    if log_path is None:
        if not refused:   # a refusal may come before the log is opened (a log folder it cannot write)
            problems.append("no flight log")
    else:
        try:
            log = read_log(log_path)
            if case.log_stops is not None:
                if not (log.truncated and case.log_stops in (log.note or "")):
                    problems.append(f"the log does not stop early saying {case.log_stops!r} ({log.note or 'complete'})")
            elif log.truncated and not case.killed:
                problems.append(f"log incomplete: {log.note}")
            if case.killed and kill_ns is not None and (log.end_ns is None or kill_ns - log.end_ns > 1_000_000_000):
                problems.append("log does not reach to within 1 s of the kill")
            ph = log.channels.get("/phase")
            if ph is not None:
                phases = [r.get("phase") for r in ph.records]
                reasons += [f"{r.get('phase')}: {r.get('reason', '')}" for r in ph.records
                            if r.get("phase") in ("hold", "failsafe_land", "refused")]
            ev = log.channels.get("/events")
            if ev is not None and case.no_action_after:
                kind, _, text = case.no_action_after.partition(":")
                at = next((i for i, r in enumerate(ev.records)
                           if r.get("kind") == kind and (not text or str(r.get("text")) == text)), None)
                if at is None:
                    problems.append(f"no {case.no_action_after} event in the log")
                else:
                    sent = [str(r.get("text")) for r in ev.records[at:] if r.get("kind") == "action"]
                    if sent:
                        problems.append(f"the app commanded the vehicle after the {case.no_action_after}: {sent}")
            if ev is not None:
                # the app's own actions (the mission's LAND, disarm) are not reasons; a takeover is
                # the reason of everything after it
                taken = [str(r.get("text")) for r in ev.records if r.get("kind") == "takeover"]
                reasons[:0] = taken[:1]
                reasons += [str(r.get("text")) for r in ev.records if r.get("kind") not in ("action", "takeover")
                            and (r.get("kind") == "supervisor" or r.get("severity") in ("error", "warning"))]
            if not refused:
                summ = log_summary(log_path)
                res["max_err_m"] = summ.get("max_err_m")
                if case.log_stops is not None:
                    # the log stops early: the tracking error of the whole flight is the app's own
                    # summary, computed from its figures in memory
                    m = next((re.search(r"^\s*max error: ([0-9.]+) m", ln) for ln in reversed(app_lines)
                              if re.search(r"^\s*max error: ", ln)), None)
                    res["max_err_m"] = float(m.group(1)) if m else None
        except (LogReadError, OSError) as e:
            problems.append(f"log not readable: {e}")
    res["phases"] = list(dict.fromkeys(phases))
    # the app's own verdict on why the mission did not complete (its process stopped, a
    # takeover, two mocap sources) comes before the phase that followed from it
    outcome = next((m.group(1) for ln in reversed(app_lines)
                    if (m := re.match(r"^mission NOT completed: (.+)$", ln.strip()))), None)
    if outcome is not None:
        reasons[:0] = [outcome]
    res["reason"] = reasons[0] if reasons else ""
    # the console
    problems += _console_problems(case, app_lines)
    if not refused and any("Traceback" in ln for ln in app_lines):
        problems.append("a traceback on the app's console")
    # the truth
    fig = stats.get("faults", {})
    track = fig.get("truth", [])
    if not track:
        problems.append("no truth track from the simulator")
    else:
        import numpy as np

        a = np.asarray([r[1:7] for r in track], dtype=float)
        outside = [i for i in range(len(a)) if not (geofence.contains(a[i, :3]) and geofence.contains(a[i, 3:6]))]
        if outside:
            problems.append(f"left the geofence at simulated t = {track[outside[0]][0]:.2f} s")
        lifts, downs = _touchdowns(track)
        res["load_lifts"], res["load_touchdowns"] = lifts, downs
        if case.check_touchdowns and (lifts > 1 or downs > 1):
            problems.append(f"load touched the floor outside set-down (lifted {lifts} times, touched down {downs})")
        res["arms"] = arms = _arm_count(track)
        if refused and arms:
            problems.append(f"the vehicle armed (the simulator's truth: {arms} time(s)); a refusal arms nothing")
        elif arms > 1:
            problems.append(f"the vehicle armed {arms} times (the app arms once)")
        last = track[-1]
        res["final_armed"] = bool(last[8])
        res["final_vehicle_z_m"] = float(last[3])
        if last[8]:
            problems.append("vehicle still armed at the end")
    # what reached the vehicle
    if case.witness:
        res["witness"], more = _witness_verdict(case, witness, marks or {})
        problems += more
    # the outcome
    completed = rc == 0
    if refused:
        res["outcome"] = "refused" if rc == EXIT_REFUSED else ("no exit" if rc is None else f"exit {rc}")
        reason, more = refusal_verdict(rc, app_lines, case.reason_words, max_lines=case.console_max_lines,
                                       log_reasons=reasons)
        res["reason"] = reason
        problems += more
    elif case.expected == "ride":
        res["outcome"] = "completed" if completed else "not completed"
        if not completed:
            problems.append(f"expected to ride through, ended not completed ({res['reason'] or 'no reason logged'})")
        if res["max_err_m"] is None or not math.isfinite(res["max_err_m"]) or res["max_err_m"] > case.max_err_m:
            problems.append(f"tracking error {res['max_err_m']} m over the bound {case.max_err_m} m")
    else:
        res["outcome"] = "failsafe" if not completed else "completed"
        if completed:
            problems.append("expected a failsafe, the mission completed")
        if case.reason_words:
            text = " ".join(reasons).lower()
            if not any(w in text for w in case.reason_words):
                problems.append(f"no reason naming {' / '.join(case.reason_words)} in the log")
    res["passed"] = not problems
    res["problems"] = problems
    return res


# ------------------------------------------------------------------------------ one run
class CampaignBench(Bench):
    """The bench (:class:`sim.bench.rig.Bench`) with what a case changes in its set-up: the
    bridge's ``--body`` arguments, a step between the simulator's start and the bridge's
    (``before_bridge()``), and the mission file the app is given (``app_mission``: its
    configuration, when the case tells it other values than the plant's)."""

    def __init__(self, *args, bridge_bodies=None, before_bridge: Callable | None = None, **kwargs):
        super().__init__(*args, **kwargs)
        self.bridge_bodies = list(bridge_bodies) if bridge_bodies else None
        self.before_bridge = before_bridge
        self.app_mission: str | None = None

    def start(self) -> None:
        """:meth:`Bench.start` with the case's bridge bodies and its step before the bridge."""
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.sim = spawn("sim", self.sim_argv(), log_path=self.run_dir / "sim.log")
        self.children.append(self.sim)
        m = self.sim.wait_for(r"QTM RT server tcp [\d.]+:(\d+)", self.ready_timeout_s)
        self.addr.qtm_port = int(m.group(1))
        self.sim.wait_for(r"slung sim: running", self.ready_timeout_s)
        if self.before_bridge is not None:
            self.before_bridge()
        bodies = self.bridge_bodies or ["--body", f"vehicle={VEHICLE_BODY}", *self._load_body_args()]

        def bridge():
            return spawn("bridge", ["bridge", "--qtm", f"127.0.0.1:{self.addr.qtm_port}", *bodies,
                                    "--listen", self.addr.zenoh_endpoint, "--prefix", self.addr.prefix,
                                    "--status-period", "1"],
                         log_path=self.run_dir / "bridge.log", rt_priority=self.rt_priority)
        self.bridge = _start_on_a_free_zenoh_port(self, bridge, r"\[bridge\] streaming", "already in use")

    def fly_argv(self, extra=()) -> list[str]:
        if self.app_mission is None:
            return super().fly_argv(extra)
        mission, self.mission = self.mission, self.app_mission
        try:
            return super().fly_argv(extra)
        finally:
            self.mission = mission


def mission_file(mission: str) -> Path:
    """The TOML file of a built-in mission name or a path."""
    from sim.scenarios.loader import SCENARIO_DIR

    p = Path(mission)
    return p if p.suffix == ".toml" or p.exists() else SCENARIO_DIR / f"{mission}.toml"


def config_with_flight(mission: str, flight: tuple[tuple[str, float], ...]) -> str:
    """The mission file's text with ``flight``'s keys in its ``[flight]`` table (added when it
    has none): the configuration the app is told. ValueError when a key is there already."""
    import tomllib

    text = mission_file(mission).read_text()
    table = tomllib.loads(text).get("flight", {})
    lines = [f"{k} = {float(v)!r}" for k, v in flight]
    twice = [k for k, _ in flight if k in table]
    if twice:
        raise ValueError(f"{mission}: [flight] {', '.join(twice)} is set there already")
    if "flight" not in tomllib.loads(text):
        return text.rstrip("\n") + "\n\n# the configuration the campaign tells the app (the plant is the mission's)\n" \
            + "[flight]\n" + "\n".join(lines) + "\n"
    out, done = [], False
    for ln in text.splitlines():
        out.append(ln)
        if not done and re.match(r"^\s*\[flight\]\s*(#.*)?$", ln):
            out += lines
            done = True
    if not done:
        raise ValueError(f"{mission}: its [flight] table is not a plain [flight] header")
    return "\n".join(out) + "\n"


def run_fault(case: FaultCase, run_dir: Path, mission: str = "bench", *, extra_fly: list[str] = (),
              echo=print) -> dict:
    from sim.bench.faults import MavlinkWitness
    from sim.bench.relays import TcpRelay, UdpRelay
    from sim.scenarios.loader import load_scenario

    geofence = load_scenario(mission).mission.geofence
    fault_port = free_local_port(socket.SOCK_DGRAM)
    app_port = free_local_port(socket.SOCK_DGRAM)
    mav = (MavlinkWitness(app_port) if case.witness else UdpRelay(app_port)) if case.mav_relay or case.witness else None
    sim_args = ["--fault-port", str(fault_port), *_resolve_sim_args(case, mission)]
    ctx = Ctx(None, fault_port, mav, None, [])
    bench = CampaignBench(mission, run_dir, sim_args=sim_args, sim_mavlink_port=mav.port if mav else None,
                          app_mavlink_port=app_port, bridge_bodies=case.bridge_bodies,
                          before_bridge=(lambda: case.before_bridge(ctx)) if case.before_bridge else None)
    ctx.bench = bench
    notes = ctx.notes
    tcp = None
    rc, kill_ns = None, None
    refused = case.expected == "refused"
    # a plant or a set-up that differs from the configuration does so from the start (other
    # simulator arguments, a ground station allowed, are no fault)
    injected = "--param" in case.sim_args or bool(case.flight_config or case.bridge_bodies)
    t0 = time.monotonic()
    try:
        bench.start()
        if case.prepare is not None:
            case.prepare(ctx)
        if case.flight_config:
            cfg = bench.run_dir / "app-config.toml"
            cfg.write_text(config_with_flight(mission, case.flight_config))
            bench.app_mission = str(cfg)
            notes.append("app told " + ", ".join(f"[flight] {k} = {v:g}" for k, v in case.flight_config)
                         + f" ({cfg.name}); the plant is {mission}'s")
        injected = injected or refused
        fly_extra = ["--status-period", "0.25", *extra_fly, *ctx.fly_extra]
        if case.zenoh_relay:
            host, port = bench.addr.zenoh_endpoint.split("/")[1].rsplit(":", 1)
            ctx.tcp = tcp = TcpRelay((host, int(port)))
            bridge_ep = bench.addr.zenoh_endpoint
            bench.addr.zenoh_endpoint = f"tcp/127.0.0.1:{tcp.port}"   # the app connects through the relay
            app = bench.start_app(fly_extra)
            bench.addr.zenoh_endpoint = bridge_ep
        else:
            app = bench.start_app(fly_extra)
        if refused:
            try:
                rc = app.proc.wait(REFUSAL_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                notes.append(f"the app did not end within {REFUSAL_TIMEOUT_S:g} s")
                rc = None
        else:
            app.wait_for(TRACKING, 120)
            time.sleep(case.at_s)
            if app.proc.poll() is not None:
                raise BenchError("the flight ended before the fault was injected")
            if case.killed:
                kill_ns = time.monotonic_ns()
            case.inject(ctx)
            injected = True
            try:
                rc = app.proc.wait(150)
            except subprocess.TimeoutExpired:
                notes.append("the app did not end within 150 s")
                rc = None
            # the vehicle's own end: wait for it to disarm (bounded)
            try:
                bench.sim.wait_for(r"disarmed", 45, since=max(0, len(bench.sim.lines) - 2))
            except BenchError:
                notes.append("the simulator did not report disarmed within 45 s")
    except BenchError as e:
        notes.append(f"bench: {str(e).splitlines()[0]}")
    finally:
        bench.stop()
        if rc is None and bench.app is not None and not case.killed:
            rc = bench.app.proc.returncode
        if mav is not None:
            mav.close()
        if tcp is not None:
            tcp.close()
        _undo_set_up(ctx)
    stats = {}
    try:
        stats = json.loads(bench.stats_path.read_text())
    except (OSError, ValueError) as e:
        notes.append(f"simulator stats not read: {e}")
    logs = bench.flight_logs()
    res = evaluate(case, rc=rc, log_path=logs[0] if logs else None, stats=stats, geofence=geofence,
                   kill_ns=kill_ns, notes=notes, app_lines=list(bench.app.lines) if bench.app is not None else [],
                   problems=ctx.problems, witness=getattr(mav, "received", None), marks=ctx.marks)
    res["injected"] = injected
    if not injected:
        res["passed"] = False
        res["problems"].insert(0, "the fault was not injected: " + (notes[-1] if notes else "the flight ended first"))
    ph = stats.get("physics", {})
    res["sim_deadline_miss_pct"] = ph.get("deadline_miss_pct")
    res["wall_s"] = round(time.monotonic() - t0, 1)
    return res


def format_table(results: list[dict]) -> str:
    """The results as a Markdown table (``docs/measurements/faults.md`` shows them from ``--json``)."""
    lines = ["| fault | expected | outcome | max err [m] | reason in the log | sim deadline misses | passed |",
             "|---|---|---|---|---|---|---|"]
    for r in results:
        e = r.get("max_err_m")
        es = f"{e:.3f}" if isinstance(e, float) else "-"
        reason = (r.get("reason") or "-").replace("|", "/")[:80]
        miss = r.get("sim_deadline_miss_pct")
        ms = f"{miss:.1f} %" if isinstance(miss, (int, float)) else "-"
        if "first_attempt" in r:
            fm = r["first_attempt"].get("sim_deadline_miss_pct")
            ms += f" (first run {fm:.1f} %)" if isinstance(fm, (int, float)) else ""
        verdict = "yes" if r["passed"] else "NO: " + "; ".join(r["problems"]).replace("|", "/")[:110]
        lines.append(f"| {r['name']} | {r['expected']} | {r['outcome']} | {es} | {reason} | {ms} | {verdict} |")
    return "\n".join(lines)
