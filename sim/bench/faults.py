"""Fault injection in the bench vehicle (``slung sim --fault-port PORT``): what goes wrong at the
motion-capture system and in the air, applied where it happens.

A UDP control socket on 127.0.0.1 takes one JSON object per datagram,
``{"fault": KIND, "duration_s": S, "value": V}``, and answers ``{"ok": true, "t_s": ...}`` (the
simulated time the fault was taken at) or ``{"ok": false, "error": "..."}``. A fault starts at
the next mocap frame (mocap kinds; its window runs on the frames' capture times, i.e. simulated
time) or at the next physics tick (plant kinds):

mocap (applied to the frames the QTM server streams, :meth:`FaultInjector.wrap_sink`):
  ``occlude_load`` / ``occlude_vehicle``  the body is not tracked for ``duration_s``;
  ``latency_spike``                      the stream stops for ``value`` s once, then the held frames follow;
  ``duplicate``                          every frame sent twice for ``duration_s``;
  ``reorder``                            frames swapped in pairs (out of order) for ``duration_s``;
  ``marker_swap``                        one frame with the vehicle ``value`` m off along x;
  ``swap_labels``                        the vehicle's and the load's labels exchanged for
                                         ``duration_s`` (each body reported at the other's place:
                                         QTM's identification swapped them);
  ``freeze``                             QTM stalled: the poses of the window's first frame
                                         re-sent for ``duration_s``, with new frame numbers and
                                         capture times;
  ``qtm_restart``                        QTM closes and starts a new measurement: no frames for
                                         ``duration_s``, then frame numbers and capture clock restart;
plant (the simulator's parameters, :meth:`FaultInjector.on_tick` on the physics thread):
  ``thrust_step``   the thrust disturbance b steps by ``value`` N (for ``duration_s``, 0: for good);
  ``gust``          a wind of ``value`` m/s along x for ``duration_s``;
  ``battery_sag``   thrust lost linearly, ``value`` N over ``duration_s``, then kept (the rotors
                    give less thrust per command as the voltage sags).
QTM's set-up (the QTM server's configuration, taken at once; sent before a client connects it
is how that QTM was set up all along):
  ``qtm_y_up``      QTM calibrated y up: ``<AxisUpwards>`` +Y, positions and attitudes in that
                    world (y and z swapped with z = -y, attitudes turned 90 deg about x:
                    :mod:`sim.bench.qtm.axes`).

The injector also keeps a decimated truth track (every ``track_period_s`` of simulated time:
time, vehicle and load positions [m, world ENU], load on the floor, armed) that ``slung sim``
writes into ``--stats-json`` as ``truth``, so a campaign checks geofence and floor contact
against the plant itself, not against what the flight code believed.

:class:`MavlinkWitness` is the other outside witness: the UDP relay between the vehicle and
the app (:class:`sim.bench.relays.UdpRelay`) that also decodes what reaches the vehicle from
the app's side (each message with its receive time, sender address, system, component and
sequence number), so a campaign checks from the vehicle's side which commands and setpoints
arrived, when, and whether more than one program sent them.
"""

from __future__ import annotations

import json
import math
import os
import queue
import socket
import threading
import time
from dataclasses import dataclass
from enum import StrEnum

from slung_wire.mocap_types import BodySample, MocapFrame, ROLE_LOAD, ROLE_VEHICLE
from sim.bench.relays import UdpRelay

class FaultKind(StrEnum):
    """A fault the injector applies (the ``fault`` field of a control datagram, and of the
    ``applied`` records: the values are those strings)."""

    OCCLUDE_LOAD = "occlude_load"
    OCCLUDE_VEHICLE = "occlude_vehicle"
    LATENCY_SPIKE = "latency_spike"
    DUPLICATE = "duplicate"
    REORDER = "reorder"
    MARKER_SWAP = "marker_swap"
    QTM_RESTART = "qtm_restart"
    SWAP_LABELS = "swap_labels"
    FREEZE = "freeze"
    THRUST_STEP = "thrust_step"
    GUST = "gust"
    BATTERY_SAG = "battery_sag"
    QTM_Y_UP = "qtm_y_up"


K = FaultKind
MOCAP_KINDS = (K.OCCLUDE_LOAD, K.OCCLUDE_VEHICLE, K.LATENCY_SPIKE, K.DUPLICATE, K.REORDER, K.MARKER_SWAP, K.QTM_RESTART,
               K.SWAP_LABELS, K.FREEZE)
PLANT_KINDS = (K.THRUST_STEP, K.GUST, K.BATTERY_SAG)
QTM_SETUP_KINDS = (K.QTM_Y_UP,)
KINDS = MOCAP_KINDS + PLANT_KINDS + QTM_SETUP_KINDS
del K


@dataclass
class Fault:
    kind: FaultKind
    duration_s: float = 0.0
    value: float = 0.0
    start: float | None = None   # capture time [us] (mocap) or simulated time [s] (plant)
    done: bool = False
    held: tuple | None = None    # freeze: the bodies re-sent


def parse_command(data: bytes) -> Fault:
    """A control datagram -> Fault (ValueError naming the bad field)."""
    try:
        d = json.loads(data)
    except ValueError:
        raise ValueError("not a JSON object") from None
    if not isinstance(d, dict):
        raise ValueError("not a JSON object")
    kind = d.get("fault")
    if not isinstance(kind, str) or kind not in KINDS:
        raise ValueError(f"fault {kind!r}: expected one of {', '.join(KINDS)}")
    out = {}
    for key in ("duration_s", "value"):
        v = d.get(key, 0.0)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or abs(v) > 1e3:
            raise ValueError(f"{key} {v!r}: must be a finite number of magnitude <= 1000")
        out[key] = float(v)
    if out["duration_s"] < 0:
        raise ValueError(f"duration_s {out['duration_s']}: must be >= 0")
    return Fault(FaultKind(kind), out["duration_s"], out["value"])


class FaultInjector:
    """Faults on the mocap stream and the plant; commands from :meth:`command` (any thread)."""

    def __init__(self, sim, qtm=None, *, track_period_s: float = 0.05, clock_offset_us: int = 0):
        from sim.physics.packing import PI_B0, PI_WIND

        self._sim = sim
        self._qtm = qtm
        self._pi_b0, self._pi_wind = PI_B0, PI_WIND
        self._b0 = float(sim._prm[PI_B0])
        self._wind_x = float(sim._prm[PI_WIND])
        self._mocap_q: queue.SimpleQueue = queue.SimpleQueue()
        self._plant_q: queue.SimpleQueue = queue.SimpleQueue()
        self._mocap: list[Fault] = []
        self._plant: list[Fault] = []
        self._held: MocapFrame | None = None
        self.applied: list[dict] = []      # what was applied, when (simulated time)
        self.track: list[list] = []
        self._track_period_s = float(track_period_s)
        self._next_track_t = 0.0
        self._t_s = 0.0
        self._clock_offset_us = int(clock_offset_us)
        self._lock = threading.Lock()

    # ------------------------------------------------------------------ commands
    def command(self, f: Fault) -> float:
        """Take fault ``f`` (any thread); the simulated time it was taken at. ValueError when
        it cannot apply here (a QTM set-up without a QTM server)."""
        if f.kind in QTM_SETUP_KINDS:
            if self._qtm is None:
                raise ValueError(f"fault {f.kind}: no QTM server here (slung sim --mocap qtm)")
            self._qtm.axis_upwards = "+Y"
        else:
            (self._mocap_q if f.kind in MOCAP_KINDS else self._plant_q).put(f)
        with self._lock:
            self.applied.append({"fault": f.kind, "duration_s": f.duration_s, "value": f.value, "t_s": self._t_s})
        return self._t_s

    # ------------------------------------------------------------------ plant (physics thread)
    def on_tick(self, state) -> None:
        t = state.t_s
        self._t_s = t
        if t >= self._next_track_t:
            self._next_track_t = t + self._track_period_s
            p, q = state.vehicle_pos_m, state.load_pos_m
            self.track.append([round(t, 3), round(float(p[0]), 4), round(float(p[1]), 4), round(float(p[2]), 4),
                               round(float(q[0]), 4), round(float(q[1]), 4), round(float(q[2]), 4),
                               bool(state.load_on_ground), bool(self._sim.armed)])
        changed = False
        while True:
            try:
                f = self._plant_q.get_nowait()
            except queue.Empty:
                break
            f.start = t
            self._plant.append(f)
            changed = True
        if not self._plant and not changed:
            return
        db, wind = 0.0, 0.0
        for f in self._plant:
            age = t - f.start
            if f.kind == FaultKind.THRUST_STEP:
                if f.duration_s == 0.0 or age < f.duration_s:
                    db += f.value
            elif f.kind == FaultKind.GUST:
                if age < f.duration_s:
                    wind += f.value
            elif f.kind == FaultKind.BATTERY_SAG:
                db -= f.value * (min(1.0, age / f.duration_s) if f.duration_s > 0 else 1.0)
        prm = self._sim._prm
        prm[self._pi_b0] = self._b0 + db
        prm[self._pi_wind] = self._wind_x + wind

    # ------------------------------------------------------------------ mocap (pump thread)
    def wrap_sink(self, sink):
        def faulty_sink(frame: MocapFrame) -> None:
            while True:
                try:
                    f = self._mocap_q.get_nowait()
                except queue.Empty:
                    break
                f.start = frame.capture_time_us
                self._mocap.append(f)
            if not self._mocap and self._held is None:
                sink(frame)
                return
            out = [frame]
            keep = []
            for f in self._mocap:
                end_us = f.start + f.duration_s * 1e6
                active = frame.capture_time_us < end_us
                if f.kind in (FaultKind.OCCLUDE_LOAD, FaultKind.OCCLUDE_VEHICLE) and active:
                    role = ROLE_LOAD if f.kind == FaultKind.OCCLUDE_LOAD else ROLE_VEHICLE
                    out = [_without(fr, role) for fr in out]
                elif f.kind == FaultKind.LATENCY_SPIKE and not f.done:
                    f.done = True
                    time.sleep(max(0.0, f.value))  # the pump then sends the frames held meanwhile at once
                elif f.kind == FaultKind.MARKER_SWAP and not f.done:
                    f.done = True
                    out = [_shifted(fr, ROLE_VEHICLE, f.value) for fr in out]
                elif f.kind == FaultKind.SWAP_LABELS and active:
                    out = [_labels_swapped(fr) for fr in out]
                elif f.kind == FaultKind.FREEZE and active:
                    if f.held is None and out:
                        f.held = out[0].bodies
                    if f.held is not None:
                        out = [MocapFrame(fr.frame_number, fr.capture_time_us, fr.bridge_rx_time_ns, f.held)
                               for fr in out]
                elif f.kind == FaultKind.DUPLICATE and active:
                    out = [fr for fr in out for _ in (0, 1)]
                elif f.kind == FaultKind.REORDER and active:
                    if self._held is None:
                        self._held, out = out[0], out[1:]
                    else:
                        out = out + [self._held]
                        self._held = None
                elif f.kind == FaultKind.QTM_RESTART and not f.done:
                    f.done = True
                    self._restart_qtm(f.duration_s)
                if active or not f.done and f.kind in (FaultKind.LATENCY_SPIKE, FaultKind.MARKER_SWAP, FaultKind.QTM_RESTART):
                    keep.append(f)
            self._mocap = keep
            if self._held is not None and not any(f.kind == FaultKind.REORDER for f in keep):
                out.append(self._held)  # the window closed with a frame held: it comes late
                self._held = None
            for fr in out:
                sink(fr)

        return faulty_sink

    def _restart_qtm(self, pause_s: float) -> None:
        """QTM's operator closes the measurement and starts a new one (frames and clock restart)."""
        q = self._qtm
        if q is None or q._loop is None:
            return
        from sim.bench.qtm.commands import ST_CLOSED, ST_PREVIEW

        def close():
            q._set_state(ST_CLOSED)
            q._loop.call_later(max(0.0, pause_s), lambda: q._set_state(ST_PREVIEW, restart=True))

        q._loop.call_soon_threadsafe(close)

    def figures(self) -> dict:
        with self._lock:
            applied = list(self.applied)
        return {"applied": applied,
                "truth_columns": ["t_s", "veh_x_m", "veh_y_m", "veh_z_m", "load_x_m", "load_y_m", "load_z_m",
                                  "load_on_floor", "armed"],
                "truth": self.track}


def _without(frame: MocapFrame, role: str) -> MocapFrame:
    bodies = tuple(BodySample(role=b.role, tracked=False) if b.role == role else b for b in frame.bodies)
    return MocapFrame(frame.frame_number, frame.capture_time_us, frame.bridge_rx_time_ns, bodies)


def _labels_swapped(frame: MocapFrame) -> MocapFrame:
    """The vehicle reported where the load is and the load where the vehicle is (their poses
    exchanged, the labels kept)."""
    by = {b.role: b for b in frame.bodies}
    v, ld = by.get(ROLE_VEHICLE), by.get(ROLE_LOAD)
    if v is None or ld is None:
        return frame
    swap = {ROLE_VEHICLE: ld, ROLE_LOAD: v}
    bodies = tuple(BodySample(role=b.role, pos_world_m=swap[b.role].pos_world_m, quat_wxyz=swap[b.role].quat_wxyz,
                              residual_mm=swap[b.role].residual_mm, tracked=swap[b.role].tracked)
                   if b.role in swap else b for b in frame.bodies)
    return MocapFrame(frame.frame_number, frame.capture_time_us, frame.bridge_rx_time_ns, bodies)


def _shifted(frame: MocapFrame, role: str, dx_m: float) -> MocapFrame:
    bodies = tuple(BodySample(role=b.role, pos_world_m=(b.pos_world_m[0] + dx_m, b.pos_world_m[1], b.pos_world_m[2]),
                              quat_wxyz=b.quat_wxyz, residual_mm=b.residual_mm, tracked=b.tracked)
                   if b.role == role else b for b in frame.bodies)
    return MocapFrame(frame.frame_number, frame.capture_time_us, frame.bridge_rx_time_ns, bodies)


class FaultControl:
    """The UDP control socket on 127.0.0.1 (its own thread)."""

    def __init__(self, injector: FaultInjector, port: int = 0, host: str = "127.0.0.1"):
        self.injector = injector
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="fault-control", daemon=True)

    def start(self) -> FaultControl:
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(4096)
            except (TimeoutError, OSError):
                continue
            try:
                t = self.injector.command(parse_command(data))
                reply = {"ok": True, "t_s": t}
            except ValueError as e:
                reply = {"ok": False, "error": str(e)}
            try:
                self.sock.sendto(json.dumps(reply).encode(), addr)
            except OSError:
                pass

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self.sock.close()


def send_fault(port: int, kind: str, duration_s: float = 0.0, value: float = 0.0, timeout_s: float = 2.0) -> dict:
    """Send one fault to ``slung sim --fault-port PORT`` and return its reply (OSError on no reply)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(timeout_s)
        s.sendto(json.dumps({"fault": kind, "duration_s": duration_s, "value": value}).encode(), ("127.0.0.1", port))
        data, _ = s.recvfrom(4096)
    return json.loads(data)


# ------------------------------------------------------------------------------ the vehicle's witness
#: Messages from the app's side that command the vehicle (anything but telemetry requests,
#: heartbeats, the vision pose and the setpoint stream, which are counted on their own).
ACTING_MESSAGES = frozenset({
    "COMMAND_LONG", "COMMAND_INT", "SET_MODE", "PARAM_SET", "PARAM_EXT_SET", "SET_POSITION_TARGET_LOCAL_NED",
    "SET_POSITION_TARGET_GLOBAL_INT", "MANUAL_CONTROL", "RC_CHANNELS_OVERRIDE", "MISSION_COUNT", "MISSION_ITEM_INT",
    "MISSION_SET_CURRENT", "SET_GPS_GLOBAL_ORIGIN", "SET_HOME_POSITION"})
#: COMMAND_LONG / COMMAND_INT ids that only ask for telemetry (MAVSDK sends them on its own
#: when it connects and subscribes): they change nothing on the vehicle.
REQUEST_COMMANDS = frozenset({
    410,   # MAV_CMD_GET_HOME_POSITION
    511,   # MAV_CMD_SET_MESSAGE_INTERVAL
    512,   # MAV_CMD_REQUEST_MESSAGE
    519,   # MAV_CMD_REQUEST_PROTOCOL_VERSION
    520,   # MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES
    521, 522, 525, 526, 527, 528,   # camera / storage / flight information requests
    2504, 2505,                     # video stream information / status requests
})
SETPOINT_MESSAGES = frozenset({"SET_ATTITUDE_TARGET"})


@dataclass(frozen=True)
class Received:
    """One message that reached the vehicle from the app's side."""

    t_ns: int              # CLOCK_MONOTONIC of its arrival at the witness
    src: tuple             # the sender's (host, port)
    name: str              # MAVLink message name
    sysid: int
    compid: int
    seq: int
    command: int | None    # COMMAND_LONG / COMMAND_INT: the command id

    @property
    def acting(self) -> bool:
        """It commands the vehicle (not a telemetry request, heartbeat, vision pose or setpoint)."""
        return self.name in ACTING_MESSAGES and not (self.command is not None and self.command in REQUEST_COMMANDS)

    def describe(self) -> str:
        return self.name + (f"({self.command})" if self.command is not None else "") + f" from {self.src[0]}:{self.src[1]}"


class MavlinkWitness(UdpRelay):
    """The vehicle <-> app UDP relay (:class:`sim.bench.relays.UdpRelay`, loss and cuts as
    there) that also decodes every datagram going to the vehicle and keeps it in
    :attr:`received` (:class:`Received`, in arrival order)."""

    def __init__(self, app_port: int, *, seed: int = 0):
        os.environ.setdefault("MAVLINK20", "1")
        from pymavlink.dialects.v20 import common as mavlink

        self._mavlink = mavlink
        self._parsers: dict[tuple, object] = {}
        self.received: list[Received] = []
        self.undecoded = 0
        super().__init__(app_port, seed=seed)

    def _witness(self, data: bytes, addr: tuple) -> None:
        t_ns = time.monotonic_ns()
        p = self._parsers.get(addr)
        if p is None:
            p = self._parsers[addr] = self._mavlink.MAVLink(None)
            p.robust_parsing = True
        try:
            msgs = p.parse_buffer(data) or []
        except Exception:  # noqa: BLE001 - a datagram pymavlink cannot read is counted, never fatal
            self.undecoded += 1
            return
        for m in msgs:
            name = m.get_type()
            if name == "BAD_DATA":
                self.undecoded += 1
                continue
            hdr = m.get_header()
            cmd = int(m.command) if name in ("COMMAND_LONG", "COMMAND_INT") else None
            self.received.append(Received(t_ns, addr, name, int(hdr.srcSystem), int(hdr.srcComponent), int(hdr.seq),
                                          cmd))

    def _to_vehicle(self, data: bytes, addr) -> None:
        self._witness(data, addr)


def acting_after(received: list[Received], t_ns: int) -> list[Received]:
    """The messages that commanded the vehicle at or after ``t_ns``."""
    return [r for r in received if r.t_ns >= t_ns and r.acting]


def setpoints_after(received: list[Received], t_ns: int) -> int:
    """How many setpoints reached the vehicle at or after ``t_ns``."""
    return sum(1 for r in received if r.t_ns >= t_ns and r.name in SETPOINT_MESSAGES)


def senders(received: list[Received]) -> dict[tuple, int]:
    """Messages per sender: ``(host, port, sysid, compid)`` -> count."""
    out: dict[tuple, int] = {}
    for r in received:
        k = (r.src[0], r.src[1], r.sysid, r.compid)
        out[k] = out.get(k, 0) + 1
    return out


def sequence_breaks(received: list[Received]) -> int:
    """Steps of the MAVLink sequence number other than +1 (mod 256), per sender: one program
    sending over a loss-free path has none, two programs sending as the same system and
    component interleave two counters."""
    last: dict[tuple, int] = {}
    breaks = 0
    for r in received:
        k = (r.src, r.sysid, r.compid)
        prev = last.get(k)
        if prev is not None and r.seq != (prev + 1) & 0xFF:
            breaks += 1
        last[k] = r.seq
    return breaks
