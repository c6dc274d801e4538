"""The mocap side of ``slung sim``: frames from the physics thread to the QTM-protocol server
or a zenoh publisher, each sent at its own time, on the pump's own thread or on the QTM
server's event loop."""

from __future__ import annotations

import collections
import math
import queue
import threading
import time


from slung_wire.mocap_types import ROLE_LOAD, ROLE_VEHICLE, MocapFrame
from app.plumbing.threadname import name_os_thread


# ---------------------------------------------------------------------------- mocap side
class MocapPump:
    """Carries mocap frames from the physics thread to a sink on its own thread, each at its
    own time.

    The physics thread calls :meth:`feed` with every new simulator state: the simulator's
    :class:`sim.physics.mocap_model.MocapModel` captures the frames due (noise, dropouts) and hands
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

    QTM's capture clock is a real-time clock: when the physics falls behind the wall clock for
    good (the machine is swamped, the physics schedule re-anchors and simulated time loses what
    it skipped), a real QTM would have gone on counting frames. The pump therefore stamps the
    frames it sends on the wall clock's side of the map: the frame numbers and capture times
    advance by the whole frame periods the map has been re-anchored by beyond its tightest
    offset (:attr:`shift_frames`, never decreasing), so a stall shows as a gap of frames (lost
    frames, counted by the app) and the frames after it keep the latency they had, instead of
    arriving with a capture clock that stepped back by the stall and reads as stale mocap for
    as long as the app's clock-offset window remembers the old offset.

    With ``record_times`` the pump keeps, per frame sent, ``(frame_number, sent_ns,
    capture_ns)``: the send time and the capture instant on ``time.monotonic_ns``'s clock (the
    capture mapped through the same affine map, so ``sent - capture`` is the modelled latency
    plus the pump's own lateness).

    ``loop`` (an asyncio event loop running on another thread, the QTM server's): the pump has
    no thread of its own; each frame is sent by a timer on that loop at its time (``sink`` is
    then called on the loop's thread, where the QTM server writes it to its clients at once).
    The frames wait in a deque; the physics thread wakes the loop only when no timer is armed
    (the loop re-arms for the next queued frame after each send), so with a ``horizon_s`` that
    covers the modelled latency (every frame is in hand from its capture on) the process wakes
    once per frame, where the pump thread took three wake-ups in two threads (the queue, the
    timed wait, the server loop's call_soon_threadsafe). The loop's timers must have a finer
    resolution than epoll's millisecond (the QTM server's thread uses a select() selector:
    :meth:`sim.bench.qtm.server.QtmServer.start_in_thread`), and ``clock`` must be the loop's
    ``time()`` (``time.monotonic``, the default). What is sent, and when (the frame's
    available time on the map above), is the same as on the pump's thread.
    """

    def __init__(self, model, sink, *, speed: float = 1.0, horizon_s: float = 0.0, resync_s: float = 0.05,
                 clock=time.monotonic, wait=None, record_times: bool = False, loop=None):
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
        rate = getattr(getattr(model, "params", None), "rate_hz", None)
        self._period_s = 1.0 / float(rate) if rate else None
        self._offset_min: float | None = None   # the tightest map offset seen [s]
        #: frame periods the stamps are advanced by (the module docstring's real-time capture clock)
        self.shift_frames = 0
        #: loop mode (class docstring): the frames waiting for their time, whether a timer (or a
        #: wake-up) of the loop is pending for them, and that timer
        self._loop = loop
        self._pending: collections.deque = collections.deque()
        self._armed = False
        self._arm_lock = threading.Lock()
        self._timer = None
        #: loop mode: the loop was woken by the physics thread (no timer armed) this many times
        self.pokes = 0

    def start(self) -> MocapPump:
        if self._loop is None:
            self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._loop is None:
            self._q.put(None)
            self._thread.join(timeout=2.0)
            return
        done = threading.Event()

        def cancel():
            if self._timer is not None:
                self._timer.cancel()
                self._timer = None
            done.set()

        try:
            self._loop.call_soon_threadsafe(cancel)
        except RuntimeError:  # the loop is closed: no timer can fire
            return
        done.wait(2.0)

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
        if self._offset_min is None or self._offset < self._offset_min:
            self._offset_min = self._offset
        elif self._period_s is not None:
            k = int(round((self._offset - self._offset_min) * self.speed / self._period_s))
            if k > self.shift_frames:
                self.shift_frames = k
        for avail_t, frame in self._model.poll(state, self.horizon_s):
            capture = self.wall_time_of(frame.capture_time_us * 1e-6 - self._capture_offset_s) if self.times is not None else 0.0
            if self.shift_frames:
                k = self.shift_frames
                frame = MocapFrame(frame.frame_number + k, frame.capture_time_us + int(round(k * self._period_s * 1e6)),
                                   frame.bridge_rx_time_ns, frame.bodies)
            item = (self.wall_time_of(avail_t), frame, capture)
            if self._loop is None:
                self._q.put(item)
                continue
            with self._arm_lock:
                self._pending.append(item)
                poke, self._armed = not self._armed, True
            if poke:
                self.pokes += 1
                try:
                    self._loop.call_soon_threadsafe(self._fire)
                except RuntimeError:  # the loop closed (stopping): nothing is sent any more
                    pass

    def _send(self, frame, capture: float) -> None:
        try:
            self._sink(frame)
            self.frames_sent += 1
            if self.times is not None:
                self.times.append((frame.frame_number, time.monotonic_ns(), int(capture * 1e9)))
        except Exception as exc:  # noqa: BLE001 - keep pumping; counted and shown at exit
            self.errors += 1
            self.last_error = f"{type(exc).__name__}: {exc}"

    def _run(self) -> None:
        name_os_thread()
        while not self._stop.is_set():
            item = self._q.get()
            if item is None:
                break
            due, frame, capture = item
            rem = due - self._clock()
            if rem > 0.0 and self._wait(rem):
                break  # stopped while waiting
            self._send(frame, capture)

    def _fire(self) -> None:
        """Loop mode, on the loop: send every queued frame whose time has come, in order, then
        arm a timer for the next one (or note that none is armed, so the next feed wakes us)."""
        self._timer = None
        pending = self._pending
        while not self._stop.is_set():
            with self._arm_lock:
                if not pending:
                    self._armed = False
                    return
                due, frame, capture = pending[0]
                rem = due - self._clock()
                if rem > 0.0:
                    break
                pending.popleft()
            self._send(frame, capture)
        else:
            return
        self._timer = self._loop.call_at(due, self._fire)  # the loop's time() is the pump's clock


def qtm_sink(server, load_is_marker: bool = True):
    """Frame -> QtmServer.submit_frame: the vehicle is a 6D body; the load a labelled 3D
    marker (default) or a second 6D body; a frame without a load (a bare vehicle) has the
    vehicle only."""

    def sink(frame: MocapFrame) -> None:
        # plain sequences, not numpy arrays: submit_frame validates them as arrays once
        veh = frame.body(ROLE_VEHICLE)
        load = frame.body(ROLE_LOAD)
        if load is None:
            server.submit_frame(
                frame_number=frame.frame_number, capture_time_us=frame.capture_time_us,
                body_pos_world_m=[veh.pos_world_m], body_quat_wxyz=[veh.quat_wxyz], body_residual_mm=[veh.residual_mm],
            )
        elif load_is_marker:
            server.submit_frame(
                frame_number=frame.frame_number, capture_time_us=frame.capture_time_us,
                body_pos_world_m=[veh.pos_world_m], body_quat_wxyz=[veh.quat_wxyz], body_residual_mm=[veh.residual_mm],
                marker_pos_world_m=[load.pos_world_m], marker_residual_mm=[load.residual_mm],
            )
        else:
            server.submit_frame(
                frame_number=frame.frame_number, capture_time_us=frame.capture_time_us,
                body_pos_world_m=[veh.pos_world_m, load.pos_world_m], body_quat_wxyz=[veh.quat_wxyz, load.quat_wxyz],
                body_residual_mm=[veh.residual_mm, load.residual_mm],
            )

    return sink


def zenoh_publisher(args):
    from mocap_bridge import zenoh_config
    from slung_wire import keys
    from mocap_bridge.publisher import declare_frame_publisher

    settings = zenoh_config.settings_from_args(args, default_role="listen")
    session = zenoh_config.open_session(settings)
    prefix = args.prefix or keys.DEFAULT_PREFIX
    # the bridge's publisher (key, encoding, real-time QoS): the app cannot tell the two apart
    pub = declare_frame_publisher(session, prefix)
    return session, pub, keys.frame_key(prefix), settings.describe()


def zenoh_sink(pub):
    from slung_wire import codec

    def sink(frame: MocapFrame) -> None:
        # The sim is the capture system here: stamp the send time as the "bridge" receive time.
        f = MocapFrame(frame.frame_number, frame.capture_time_us, time.time_ns(), frame.bodies)
        pub.put(codec.encode_frame(f))

    return sink
