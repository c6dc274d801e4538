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
  ``qtm_restart``                        QTM closes and starts a new measurement: no frames for
                                         ``duration_s``, then frame numbers and capture clock restart;
plant (the simulator's parameters, :meth:`FaultInjector.on_tick` on the physics thread):
  ``thrust_step``   the thrust disturbance b steps by ``value`` N (for ``duration_s``, 0: for good);
  ``gust``          a wind of ``value`` m/s along x for ``duration_s``;
  ``battery_sag``   thrust lost linearly, ``value`` N over ``duration_s``, then kept (the rotors
                    give less thrust per command as the voltage sags).

The injector also keeps a decimated truth track (every ``track_period_s`` of simulated time:
time, vehicle and load positions [m, world ENU], load on the floor, armed) that ``slung sim``
writes into ``--stats-json`` as ``truth``, so a campaign checks geofence and floor contact
against the plant itself, not against what the flight code believed.
"""

from __future__ import annotations

import json
import math
import queue
import socket
import threading
import time
from dataclasses import dataclass

from app.core.mocap_types import BodySample, MocapFrame, ROLE_LOAD, ROLE_VEHICLE

MOCAP_KINDS = ("occlude_load", "occlude_vehicle", "latency_spike", "duplicate", "reorder", "marker_swap", "qtm_restart")
PLANT_KINDS = ("thrust_step", "gust", "battery_sag")
KINDS = MOCAP_KINDS + PLANT_KINDS


@dataclass
class Fault:
    kind: str
    duration_s: float = 0.0
    value: float = 0.0
    start: float | None = None   # capture time [us] (mocap) or simulated time [s] (plant)
    done: bool = False


def parse_command(data: bytes) -> Fault:
    """A control datagram -> Fault (ValueError naming the bad field)."""
    try:
        d = json.loads(data)
    except ValueError:
        raise ValueError("not a JSON object") from None
    if not isinstance(d, dict):
        raise ValueError("not a JSON object")
    kind = d.get("fault")
    if kind not in KINDS:
        raise ValueError(f"fault {kind!r}: expected one of {', '.join(KINDS)}")
    out = {}
    for key in ("duration_s", "value"):
        v = d.get(key, 0.0)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or abs(v) > 1e3:
            raise ValueError(f"{key} {v!r}: must be a finite number of magnitude <= 1000")
        out[key] = float(v)
    if out["duration_s"] < 0:
        raise ValueError(f"duration_s {out['duration_s']}: must be >= 0")
    return Fault(kind, out["duration_s"], out["value"])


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
            if f.kind == "thrust_step":
                if f.duration_s == 0.0 or age < f.duration_s:
                    db += f.value
            elif f.kind == "gust":
                if age < f.duration_s:
                    wind += f.value
            elif f.kind == "battery_sag":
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
                if f.kind in ("occlude_load", "occlude_vehicle") and active:
                    role = ROLE_LOAD if f.kind == "occlude_load" else ROLE_VEHICLE
                    out = [_without(fr, role) for fr in out]
                elif f.kind == "latency_spike" and not f.done:
                    f.done = True
                    time.sleep(max(0.0, f.value))  # the pump then sends the frames held meanwhile at once
                elif f.kind == "marker_swap" and not f.done:
                    f.done = True
                    out = [_shifted(fr, ROLE_VEHICLE, f.value) for fr in out]
                elif f.kind == "duplicate" and active:
                    out = [fr for fr in out for _ in (0, 1)]
                elif f.kind == "reorder" and active:
                    if self._held is None:
                        self._held, out = out[0], out[1:]
                    else:
                        out = out + [self._held]
                        self._held = None
                elif f.kind == "qtm_restart" and not f.done:
                    f.done = True
                    self._restart_qtm(f.duration_s)
                if active or not f.done and f.kind in ("latency_spike", "marker_swap", "qtm_restart"):
                    keep.append(f)
            self._mocap = keep
            if self._held is not None and not any(f.kind == "reorder" for f in keep):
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

    def start(self) -> "FaultControl":
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(4096)
            except (socket.timeout, OSError):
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
