"""The vehicle link on MAVSDK 4.x: body-rate + thrust setpoints out, vision out, telemetry in.

:class:`MavsdkLink` is the :class:`~app.core.loop.VehicleLink` of the real-time app. Its
three loop-facing calls return at once:

* :meth:`send_setpoint` stores the newest setpoint in a one-slot mailbox; a sender thread
  calls MAVSDK's ``Offboard.set_attitude_rate`` (the native, synchronous plugin: one UDP
  send) with whatever is newest when it wakes. Nothing queues up: a setpoint superseded
  before it was sent is counted (``superseded``), never sent late.
* :meth:`post_vision` (called from the mocap thread for every accepted frame) does the same
  for the vision pose, rate-limited to ``vision_rate_hz``: ``Mocap.set_vision_position_estimate``
  (MAVLink VISION_POSITION_ESTIMATE), position NED and the Z-Y-X angles of the attitude
  FRD -> NED through :mod:`app.core.frames`, the capture time on the flight clock [us] as
  ``usec`` (CLOCK_MONOTONIC, MAVSDK's clock, which PX4's timesync maps), and the mocap's
  variances. PX4 fuses it in EKF2 with pose frame NED, which is what aligns its heading without
  a magnetometer or GNSS (ODOMETRY in LOCAL_FRD does not; estimator MOCAP is not fused at all:
  :mod:`app.core.px4_lab`).
* :meth:`start_keepalive` streams an idle setpoint (zero rates, zero thrust: PX4 applies it
  only in OFFBOARD, and disarmed it drives nothing) so that a PX4 left in OFFBOARD by the last
  flight has the offboard signal its arming checks need.
* :meth:`request_action` hands ARM / LAND / DISARM / HOLD to the asyncio loop, which runs the
  MAVSDK call in its thread pool and checks its result: a refusal becomes a recorder event
  with MAVSDK's result and the newest STATUSTEXT.

OFFBOARD and ARM follow :class:`app.core.offboard.OffboardSequencer`, the sequence the
simulated-time link runs too: setpoints stream for ``offboard_prestream_s`` (> 1 s, PX4 wants a
stream), then ``offboard.start()`` (disarmed: an ARM the flight code asks for is held back until
the vehicle reports OFFBOARD, then sent); a refusal is reported with its reason and retried;
after ``max_offboard_refusals`` refusals before arming :attr:`fatal` says why. A hanging start
(already armed, no ARM asked) takes OFFBOARD from the stream alone. LAND, HOLD, DISARM and KILL
hand control to the autopilot for good (the sequencer never asks OFFBOARD again). Actions are
not sent while the heartbeat is lost: MAVSDK would block a thread for each, to no effect.

Telemetry (asyncio tasks on MAVSDK's subscriptions): armed, flight mode, landed state,
attitude, battery, health, status texts and the connection state -> :meth:`status` (a
:class:`~app.core.flight.VehicleStatus` replaced atomically, read by the loop thread) and the
recorder (``telemetry`` channels ``vehicle`` / ``battery``, events ``status_text``, ``mode``).

Whom it talks to: the link binds to one autopilot, the first MAVSDK reports (or, given
``autopilot_sysid``, the one with that MAVLink system id; another first autopilot is refused
with :class:`LinkRefused` naming both ids). Its system id and component ids are kept
(:attr:`MavsdkLink.autopilot_sysid`, :attr:`MavsdkLink.autopilot_compids`); every plugin
targets that system only, so a second system on the link is never commanded. A second system
that appears later is reported as an error event (``link``: its system id, what the link is
bound to) and counted in :attr:`MavsdkLink.foreign_systems`: on a lab network it is another
vehicle or a spoofer, and the operator must know.
"""

from __future__ import annotations

import asyncio
import logging
import math
import threading
import time
from typing import Any
from dataclasses import dataclass, field
from collections.abc import Callable
from enum import Enum

import numpy as np

from app.core.errors import SlungError
from app.core.flight import VehicleStatus
from app.core.frames import enu_to_ned, quat_enu_flu_to_ned_frd, quat_ned_frd_to_enu_flu
from slung_wire.mocap_types import ROLE_VEHICLE, MocapFrame
from app.core.phases import Action
from app.core.px4_lab import MOCAP_SAFE_OFFBOARD_LOSS, euler_zyx_of_quat
from app.plumbing.stats import Int64Ring
from app.plumbing.threadname import name_os_thread
from app.core.offboard import OffboardConfig, OffboardSequencer

LOG = logging.getLogger("app.runtime.mavsdk_link")
_RAD2DEG = 180.0 / math.pi
#: Standard deviations sent with each vision pose: a mocap lab's (about 1 mm, 0.2 deg).
VISION_POS_SIGMA_M = 0.001
VISION_ANGLE_SIGMA_RAD = math.radians(0.2)


def udp_port_in_use(url: str) -> str | None:
    """For a ``udpin://HOST:PORT`` URL, a sentence saying which program-independent fact stops
    it: the port is already bound (another `slung fly`, a ground station or MAVSDK app on this
    computer); None when it is free or the URL is not a UDP listen address. A second app on
    the same port would share the vehicle's packets and command it too."""
    import socket

    if not url.startswith("udpin://"):
        return None
    host, _, port = url[len("udpin://"):].rpartition(":")
    try:
        port_n = int(port)
    except ValueError:
        return None
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.bind((host or "0.0.0.0", port_n))
    except OSError as e:
        return (f"MAVLink address {url} is already in use on this computer ({e.strerror}): another slung fly, "
                "ground station or MAVSDK program holds it; stop it, or give --mavlink another port")
    finally:
        probe.close()
    return None


class LinkRefusal(Enum):
    """Why :class:`LinkRefused` was raised (its ``reason``)."""

    ADDRESS_IN_USE = "address in use"  # another program holds the MAVLink address
    NOT_OPENED = "not opened"  # MAVSDK could not open the connection
    NO_AUTOPILOT = "no autopilot"  # nothing answered within the timeout
    WRONG_SYSTEM_ID = "wrong system id"  # an autopilot answered, not the one this app flies


class LinkRefused(SlungError, RuntimeError):
    """The link to the autopilot could not be made; says why (``reason``: a :class:`LinkRefusal`)."""

    reason: LinkRefusal


@dataclass
class LinkCounters:
    setpoints_sent: int = 0
    superseded: int = 0
    send_errors: int = 0
    vision_sent: int = 0
    withheld: int = 0  # setpoints not sent: the vehicle was taken over
    vision_errors: int = 0
    actions: int = 0
    refusals: int = 0
    last_send_ns: int = 0
    first_send_ns: int = 0
    # the newest 2**19 send times (35 min at 250 Hz, 4 MB allocated here: no growth per send)
    send_times_ns: Int64Ring = field(default_factory=lambda: Int64Ring(1 << 19))


@dataclass(frozen=True)
class VehicleInfo:
    """Newest telemetry beyond :class:`VehicleStatus` (for the status line and reports)."""

    connected: bool = False
    flight_mode: str = "UNKNOWN"
    landed_state: str = "UNKNOWN"
    battery_v: float = math.nan
    battery_pct: float = math.nan
    armable: bool = False
    last_status_text: str = ""


class _Mailbox:
    """One-slot mailbox: ``put`` replaces, ``take`` returns the newest and empties it."""

    __slots__ = ("item", "pending")

    def __init__(self):
        self.item = None
        self.pending = False


#: A LAND or HOLD asked again within this long [ns] of the last is logged at debug level.
ACTION_REPEAT_QUIET_NS = 10_000_000_000
#: PX4's attitude telemetry reaches the app about this late [s] (the serial or UDP link and
#: MAVSDK; the 50 Hz stream's own sampling comes on top): its receive time less this is taken
#: as its time when it is flown through a mocap pose gap
TELEMETRY_LATENCY_S = 0.01


class MavsdkLink:
    """See the module docstring. Construct, then ``await connect()`` on the app's asyncio loop."""

    def __init__(self, url: str, *, recorder=None, vision_rate_hz: float = 50.0,
                 offboard_prestream_s: float = 1.2, clock: Callable[[], int] = time.monotonic_ns,
                 on_fatal: Callable[[str], None] | None = None, max_offboard_refusals: int = 5,
                 autopilot_sysid: int | None = None):
        if autopilot_sysid is not None and (isinstance(autopilot_sysid, bool) or not isinstance(autopilot_sysid, int)
                                            or not 1 <= autopilot_sysid <= 255):
            raise ValueError(f"MavsdkLink.autopilot_sysid must be a MAVLink system id 1..255, got {autopilot_sysid!r}")
        self.url = url
        #: the system id the link must bind to (None: the first autopilot seen), then the one it did
        self.expect_sysid = autopilot_sysid
        self.autopilot_sysid: int | None = None
        self.autopilot_compids: tuple[int, ...] = ()
        self.foreign_systems: set[int] = set()
        self.recorder = recorder
        self.vision_period_ns = int(round(1e9 / vision_rate_hz))
        self._clock = clock
        self._on_fatal = on_fatal
        self.counters = LinkCounters()
        self._status = VehicleStatus(armed=False, landed=True)
        self.info = VehicleInfo()
        self.fatal: str | None = None
        self.offboard_started = False
        self.seq = OffboardSequencer(OffboardConfig(prestream_s=offboard_prestream_s))
        self._seq_lock = threading.Lock()
        self._max_refusals = int(max_offboard_refusals)
        self._offboard_refusals = 0
        self.autopilot_version = ""
        #: what PX4 says of its estimate and its arming checks (None until heard)
        self.ekf_flags: int | None = None
        self.px4_pos_ned_m: tuple[float, float, float] | None = None
        self.px4_q_ned_frd: tuple[float, float, float, float] | None = None
        self.arming_problems: tuple[str, ...] | None = None  # events protocol (MAVSDK Events)
        self.can_arm_report: bool | None = None
        self.texts: list[tuple[int, str, str]] = []  # (t_ns, severity, text), the newest 50
        self.keepalive = False
        self._action_logged_ns: dict[str, int] = {}  # LAND / HOLD: when last logged (repeats quiet)
        self._takeover_handled = False
        self._send_lock = threading.Lock()  # MAVSDK's offboard plugin: a send vs its destruction
        self._cv = threading.Condition()
        self._sp = _Mailbox()
        self._vis = _Mailbox()
        self._last_vis_ns = 0
        self._stop = False
        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._tasks: list[asyncio.Task] = []
        self._action_lock: asyncio.Lock | None = None
        # mavsdk's objects (the module has no type information): the server, the autopilot's
        # System, the offboard plugin's synchronous side
        self._ms: Any = None
        self.connection_handle = None
        self.system: Any = None
        self._offboard_sync: Any = None

    # ------------------------------------------------------------------ connect (asyncio)
    async def connect(self, timeout_s: float = 20.0) -> None:
        """Open MAVSDK on ``url`` and wait for the autopilot; start telemetry and the sender."""
        from mavsdk import ComponentType, LogLevel, log_subscribe
        from mavsdk.asyncio import Configuration, Mavsdk
        from mavsdk.asyncio.plugins.action import ActionAsync
        from mavsdk.asyncio.plugins.info import InfoAsync
        from mavsdk.asyncio.plugins.mocap import MocapAsync
        from mavsdk.asyncio.plugins.offboard import OffboardAsync
        from mavsdk.asyncio.plugins.param import ParamAsync
        from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

        log_subscribe(lambda level, msg, file, line: level < LogLevel.WARN)
        self._loop = asyncio.get_running_loop()
        self._action_lock = asyncio.Lock()
        busy = udp_port_in_use(self.url)
        if busy:
            raise LinkRefused(busy, reason=LinkRefusal.ADDRESS_IN_USE)
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        self._ms = Mavsdk(cfg)
        try:
            self.connection_handle = await self._ms.add_any_connection(self.url)
        except Exception as e:  # noqa: BLE001 - MavsdkConnectionError, with its reason
            raise LinkRefused(f"MAVLink connection {self.url!r} could not open: {e}",
                              reason=LinkRefusal.NOT_OPENED) from None
        system = await self._ms.first_autopilot(timeout_s=timeout_s)
        if system is None:
            raise LinkRefused(f"no autopilot seen on {self.url} within {timeout_s:g} s", reason=LinkRefusal.NO_AUTOPILOT)
        sysid = await system.get_system_id()
        if self.expect_sysid is not None and sysid != self.expect_sysid:
            raise LinkRefused(f"the autopilot on {self.url} has MAVLink system id {sysid}, this app flies only "
                              f"system id {self.expect_sysid}", reason=LinkRefusal.WRONG_SYSTEM_ID)
        self.system = system
        self.autopilot_sysid = int(sysid)
        try:
            self.autopilot_compids = tuple(int(c) for c in await system.component_ids())
        except Exception as e:  # noqa: BLE001 - informative only: the link works without them
            LOG.debug("autopilot component ids: %s", e)
            self.autopilot_compids = ()
        self.action = ActionAsync(system)
        self.offboard = OffboardAsync(system)
        self.telemetry = TelemetryAsync(system)
        self.param = ParamAsync(system)
        self.mocap = MocapAsync(system)
        self._info = InfoAsync(system)
        self._offboard_sync = self.offboard._plugin
        self._mocap_sync = self.mocap._plugin
        self.info = VehicleInfo(connected=True)
        for coro in (self._watch_armed(), self._watch_mode(), self._watch_landed(), self._watch_attitude(),
                     self._watch_battery(), self._watch_health(), self._watch_text(), self._watch_connection(),
                     self._watch_systems(), self._watch_position(), self._watch_arming_checks()):
            self._tasks.append(asyncio.create_task(coro))
        self._watch_estimator_status(system)
        self._thread = threading.Thread(target=self._sender, name="mavsdk-sender", daemon=True)
        self._thread.start()
        try:
            v = await asyncio.wait_for(self._info.get_version(), 3.0)
            self.autopilot_version = (f"{v.flight_sw_major}.{v.flight_sw_minor}.{v.flight_sw_patch}"
                                      f" ({v.flight_sw_git_hash[:8] if v.flight_sw_git_hash else 'no hash'})")
        except Exception as e:  # noqa: BLE001 - optional: not every autopilot answers
            LOG.debug("autopilot version: %s", e)
            self.autopilot_version = f"unknown ({type(e).__name__})"

    @property
    def mavsdk(self):
        """The MAVSDK instance (``remove_connection(connection_handle)`` cuts the link: tests)."""
        return self._ms

    @property
    def tasks(self) -> list[asyncio.Task]:
        """The telemetry tasks (the supervisor watches them)."""
        return list(self._tasks)

    async def wait_armable(self, timeout_s: float) -> bool:
        """True once the autopilot reports it could arm (EKF2 fused vision, checks passed)."""
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            if self.info.armable:
                return True
            await asyncio.sleep(0.05)
        return self.info.armable

    async def ensure_params(self, offboard_loss_timeout_s: float, offboard_loss_action: int,
                            set_params: bool) -> list[tuple[str, str, bool]]:
        """Read COM_OF_LOSS_T and COM_OBL_RC_ACT; set them (and read back) where they differ and
        ``set_params``; returns report rows ``(name, value, ok)``. PX4 ships COM_OBL_RC_ACT = 0
        (Position), which needs a position estimate a mocap-only vehicle loses with mocap: only
        4 (Land) or 5 (Hold) are accepted."""
        from mavsdk.plugins.param import ParamError

        rows = []
        names = {int(a): a.name.title() for a in MOCAP_SAFE_OFFBOARD_LOSS}
        for name, want, kind in (("COM_OF_LOSS_T", float(offboard_loss_timeout_s), "float"),
                                 ("COM_OBL_RC_ACT", int(offboard_loss_action), "int")):
            get = self.param.get_param_float if kind == "float" else self.param.get_param_int
            put = self.param.set_param_float if kind == "float" else self.param.set_param_int
            try:
                have = await get(name)
            except ParamError as e:
                rows.append((name, f"not readable: {e.result.name}", False))
                continue
            same = math.isclose(have, want, abs_tol=1e-6) if kind == "float" else have == want
            shown = (lambda v: f"{v:g} s") if kind == "float" else (lambda v: f"{v} ({names.get(v, 'not Land/Hold')})")
            if same:
                rows.append((name, shown(have), True))
                continue
            if not set_params:
                why = (" (PX4's default 0 = Position needs a position estimate; a mocap-only vehicle needs Land or Hold)"
                       if name == "COM_OBL_RC_ACT" else "")
                rows.append((name, f"{shown(have)}, want {shown(want)}{why}", False))
                continue
            try:
                await put(name, want)
                back = await get(name)
            except ParamError as e:
                rows.append((name, f"{shown(have)}: setting {shown(want)} refused ({e.result.name})", False))
                continue
            ok = math.isclose(back, want, abs_tol=1e-6) if kind == "float" else back == want
            rows.append((name, f"{shown(back)} (was {shown(have)}, set by the app)", ok))
            self._event("param", f"{name}: {shown(have)} -> {shown(back)}", "info" if ok else "error")
        return rows

    # ------------------------------------------------------------------ loop-facing (any thread)
    def status(self) -> VehicleStatus:
        st = self._status
        if st.piloted is None and self.seq.taken_over is not None:  # (sticky: a telemetry update raced it)
            self._set(piloted=self.seq.taken_over)
            st = self._status
        return st

    def send_setpoint(self, t_ns: int, rate_sp_frd_rad_s: np.ndarray, thrust_norm: float) -> None:
        r = rate_sp_frd_rad_s
        item = (t_ns, float(r[0]) * _RAD2DEG, float(r[1]) * _RAD2DEG, float(r[2]) * _RAD2DEG,
                min(max(float(thrust_norm), 0.0), 1.0))
        mode = self.info.flight_mode
        with self._seq_lock:
            self.seq.on_setpoint(t_ns)
            # an unknown mode (no HEARTBEAT decoded yet, or a lossy link) is no mode change: only a
            # mode PX4 reports can be a takeover
            offboard = mode == "OFFBOARD" or (mode == "UNKNOWN" and self.seq.active)
            st = self._status
            orders = self.seq.poll(t_ns, offboard, mode, st.armed, st.landed)
            events = self.seq.pop_events()
            taken = self.seq.taken_over
        for e in events:
            self._event_at(e.t_ns, e.kind, e.text, e.severity)
        if taken is not None:
            # someone else flies the vehicle: no setpoint from now on (and MAVSDK's re-sending
            # of the last one is stopped on the asyncio loop)
            self.counters.withheld += 1
            if not self._takeover_handled:
                self._takeover_handled = True
                self._set(piloted=taken)  # the flight computer's next step sees it: its PILOT phase
                self._to_loop(self._stop_offboard_stream)
            return
        with self._cv:
            if self._sp.pending:
                self.counters.superseded += 1
            self._sp.item, self._sp.pending = item, True
            self._cv.notify()
        if orders.request_offboard:
            self._to_loop(self._start_offboard)
        if orders.arm:
            self._to_loop(self._spawn_action, Action.ARM, "flight computer (held back until OFFBOARD)")

    def post_vision(self, frame: MocapFrame, capture_flight_ns: int) -> None:
        """Forward the vehicle's pose of ``frame`` (rate-limited); ``capture_flight_ns`` is its
        capture time on the flight clock."""
        if capture_flight_ns - self._last_vis_ns < self.vision_period_ns * 0.9:
            return
        b = frame.body(ROLE_VEHICLE)
        if b is None or not b.tracked or not all(math.isfinite(c) for c in b.quat_wxyz):
            return  # no pose: send nothing, PX4's vision timeout then says so
        self._last_vis_ns = capture_flight_ns
        with self._cv:
            self._vis.item, self._vis.pending = (capture_flight_ns, b.pos_world_m, b.quat_wxyz), True
            self._cv.notify()

    def request_action(self, t_ns: int, action: Action) -> None:
        if action == Action.ARM:
            with self._seq_lock:
                now_ok = self.seq.request_arm(t_ns)
                events = self.seq.pop_events()
            for e in events:
                self._event_at(e.t_ns, e.kind, e.text, e.severity)
            if not now_ok:
                return
        self._to_loop(self._spawn_action, action, "flight computer")

    def _to_loop(self, fn, *args) -> None:
        loop = self._loop
        if loop is None or loop.is_closed():
            return
        try:
            loop.call_soon_threadsafe(fn, *args)
        except RuntimeError:  # loop closed meanwhile
            pass

    def _start_offboard(self) -> None:
        t = asyncio.get_running_loop().create_task(self._offboard_start())
        self._tasks.append(t)

    async def _offboard_start(self) -> None:
        from mavsdk.plugins.offboard import OffboardError

        try:
            await self.offboard.start()
            ok, why = True, None
        except OffboardError as e:
            ok, why = False, self._reason(e)
            self._refused("offboard.start", e, "offboard sequence")
        with self._seq_lock:
            self.seq.on_offboard_result(self._clock(), ok, why)
            events = self.seq.pop_events()
        for ev in events:
            self._event_at(ev.t_ns, ev.kind, ev.text, ev.severity)
        if ok:
            self.offboard_started = True
        else:
            self._offboard_refusals += 1
            if self._offboard_refusals >= self._max_refusals and not self._status.armed:
                self._fail(f"OFFBOARD refused {self._offboard_refusals} times: {why}")

    def setpoint_figures(self) -> dict:
        """Rate and jitter of the setpoints handed to MAVSDK (send times on the flight clock)."""
        from app.plumbing.stats import percentiles

        t = np.asarray(self.counters.send_times_ns, dtype=np.int64)
        if t.size < 3:
            return {"setpoints_sent": int(self.counters.setpoints_sent)}
        d = np.diff(t) * 1e-6
        jit = np.abs(d - d.mean())
        return {"setpoints_sent": int(self.counters.setpoints_sent), "superseded": self.counters.superseded,
                "setpoint_rate_hz": float((t.size - 1) / ((t[-1] - t[0]) * 1e-9)),
                "setpoint_jitter_p99_ms": percentiles(jit, (99,))["p99"], "setpoint_period_max_ms": float(d.max())}

    # ------------------------------------------------------------------ sender thread
    def _sender(self) -> None:
        name_os_thread()
        from mavsdk.plugins.mocap import AngleBody, Covariance, PositionBody, VisionPositionEstimate
        from mavsdk.plugins.offboard import AttitudeRate

        # the upper triangle of the 6x6 pose covariance (x, y, z, roll, pitch, yaw), row-major:
        # the diagonal sits at 0, 6, 11, 15, 18, 20 (PX4 reads those; it takes the larger of
        # these and its EKF2_EVP_NOISE / EKF2_EVA_NOISE)
        cov = [0.0] * 21
        for i in (0, 6, 11):
            cov[i] = VISION_POS_SIGMA_M ** 2
        for i in (15, 18, 20):
            cov[i] = VISION_ANGLE_SIGMA_RAD ** 2
        self._vis_cov = Covariance(cov)

        c = self.counters
        while True:
            with self._cv:
                while not (self._sp.pending or self._vis.pending or self._stop):
                    self._cv.wait()
                if self._stop:
                    return
                sp = self._sp.item if self._sp.pending else None
                vis = self._vis.item if self._vis.pending else None
                self._sp.pending = self._vis.pending = False
            if sp is not None and self._offboard_sync is not None:
                try:
                    with self._send_lock:
                        if self._offboard_sync is None:
                            raise RuntimeError("the offboard stream was stopped (takeover)")
                        self._offboard_sync.set_attitude_rate(AttitudeRate(sp[1], sp[2], sp[3], sp[4]))
                    now = self._clock()
                    c.setpoints_sent += 1
                    c.last_send_ns = now
                    if not c.first_send_ns:
                        c.first_send_ns = now
                    c.send_times_ns.append(now)
                except Exception as e:  # noqa: BLE001 - counted and logged, the stream goes on
                    c.send_errors += 1
                    if c.send_errors <= 3:
                        LOG.warning("set_attitude_rate failed: %s", e)
            if vis is not None:
                t_ns, pos_enu, q_enu_flu = vis
                p = enu_to_ned(pos_enu)
                roll, pitch, yaw = euler_zyx_of_quat(quat_enu_flu_to_ned_frd(q_enu_flu))
                vpe = VisionPositionEstimate(time_usec=int(t_ns // 1000),
                                             position_body=PositionBody(float(p[0]), float(p[1]), float(p[2])),
                                             angle_body=AngleBody(roll, pitch, yaw), pose_covariance=self._vis_cov,
                                             reset_counter=0)
                try:
                    self._mocap_sync.set_vision_position_estimate(vpe)
                    c.vision_sent += 1
                except Exception as e:  # noqa: BLE001 - counted and logged, the stream goes on
                    c.vision_errors += 1
                    if c.vision_errors <= 3:
                        LOG.warning("set_vision_position_estimate failed: %s", e)

    # ------------------------------------------------------------------ actions (asyncio)
    def _spawn_action(self, action: Action, why: str) -> None:
        t = asyncio.get_running_loop().create_task(self.do_action(action, why))
        self._tasks.append(t)
        self._tasks[:] = [x for x in self._tasks if not x.done() or x is t]

    @property
    def taken_over(self) -> str | None:
        """Why the app no longer commands the vehicle (a pilot or PX4 took it); None: it does."""
        return self.seq.taken_over

    def _stop_offboard_stream(self) -> None:
        """After a takeover: end MAVSDK's 20 Hz re-sending of the last setpoint without a mode
        command (``offboard.stop()`` would ask PX4 for Hold): the plugin is destroyed."""
        with self._send_lock:
            plugin, self._offboard_sync = self._offboard_sync, None
        if plugin is not None:
            try:
                plugin.destroy()
            except Exception as e:  # noqa: BLE001 - logged: the setpoints have stopped anyway
                LOG.warning("offboard plugin destroy: %s", e)
        self._event("takeover", "setpoint stream stopped; vision still forwarded (PX4 keeps its position estimate)",
                    "warning")

    async def do_action(self, action: Action | str, why: str = "") -> bool:
        """Run one action and check its result; True on success. ``"kill"`` kills the motors.
        After a takeover only the operator's confirmed kill is sent."""
        from mavsdk.plugins.action import ActionError

        name = action.value if isinstance(action, Action) else str(action)
        if self.seq.taken_over is not None and name != "kill":
            self.counters.refusals += 1
            self._event("refused", f"{name} not sent ({why}): the vehicle was taken over", "warning")
            return False
        self.counters.actions += 1
        if self._action_lock is None:
            raise RuntimeError(f"{name}: the link is not connected (connect() first)")
        async with self._action_lock:
            try:
                if name != "arm":
                    with self._seq_lock:
                        self.seq.release(self._clock(), f"{name} ({why})")
                        events = self.seq.pop_events()
                    for e in events:
                        self._event_at(e.t_ns, e.kind, e.text, e.severity)
                if not self.info.connected:
                    self.counters.refusals += 1
                    self._event("refused", f"{name} not sent ({why}): autopilot heartbeat lost", "error")
                    return False
                if name == "arm":
                    if self._status.armed:
                        return True
                    await self.action.arm()
                    self._event("action", f"armed ({why})")
                elif name in ("land", "hold"):
                    await (self.action.land() if name == "land" else self.action.hold())
                    # a mode change asked for: info (a failsafe that asked for it is its own
                    # event); the flight computer asks again while it waits, which is no news
                    now = self._clock()
                    again = now - self._action_logged_ns.get(name, -(1 << 62)) < ACTION_REPEAT_QUIET_NS
                    self._action_logged_ns[name] = now
                    text = f"{name.upper()} asked again ({why})" if again else f"{name.upper()} ({why})"
                    self._event("action", text, "debug" if again else "info")
                elif name == "disarm":
                    if not self._status.armed:
                        return True
                    await self.action.disarm()
                    self._event("action", f"disarmed ({why})")
                elif name == "kill":
                    await self.action.kill()
                    self._event("action", f"KILL: motors stopped ({why})", "error")
                else:
                    return True
                return True
            except ActionError as e:
                self._refused(name, e, why)
                if name != "hold":
                    return False
                # PX4's Hold needs a global position, which a vision-only lab has not (no GNSS,
                # no global origin): the safe fallback is PX4's Land, as its own failsafe does
                try:
                    await self.action.land()
                    self._event("action", f"LAND: HOLD refused by PX4 ({self._reason(e)}), landing instead ({why})",
                                "warning")
                    return True
                except ActionError as e2:
                    self._refused("land (after HOLD was refused)", e2, why)
                    return False

    def _reason(self, e) -> str:
        res = getattr(e, "result", None)
        rname = getattr(res, "name", str(res))
        txt = self.info.last_status_text
        return f"{rname}" + (f"; vehicle says: {txt!r}" if txt else "")

    def _refused(self, what: str, e, why: str) -> None:
        self.counters.refusals += 1
        msg = f"{what} refused ({why}): {self._reason(e)}"
        LOG.warning(msg)
        self._event("refused", msg, "error")

    def _fail(self, reason: str) -> None:
        if self.fatal is None:
            self.fatal = reason
            if self._on_fatal is not None:
                self._on_fatal(reason)

    def _event(self, kind: str, text: str, severity: str = "info") -> None:
        self._event_at(self._clock(), kind, text, severity)

    def _event_at(self, t_ns: int, kind: str, text: str, severity: str = "info") -> None:
        if self.recorder is not None:
            self.recorder.event(t_ns, kind, text, severity)

    def _tel(self, kind: str, data: dict) -> None:
        if self.recorder is not None:
            self.recorder.telemetry(self._clock(), kind, data)

    # ------------------------------------------------------------------ telemetry (asyncio)
    def _set(self, **kw) -> None:
        s = self._status
        self._status = VehicleStatus(armed=kw.get("armed", s.armed), landed=kw.get("landed", s.landed),
                                     attitude_quat_wxyz=kw.get("attitude_quat_wxyz", s.attitude_quat_wxyz),
                                     piloted=kw.get("piloted", s.piloted),
                                     telemetry_quat_wxyz=kw.get("telemetry_quat_wxyz", s.telemetry_quat_wxyz),
                                     telemetry_t_s=kw.get("telemetry_t_s", s.telemetry_t_s))

    def _info_set(self, **kw) -> None:
        d = self.info.__dict__.copy()
        d.update(kw)
        self.info = VehicleInfo(**d)

    async def _watch_armed(self):
        async for armed in self.telemetry.subscribe_armed():
            if armed != self._status.armed:
                self._event("armed", "armed" if armed else "disarmed")
            self._set(armed=bool(armed))

    async def _watch_mode(self):
        async for m in self.telemetry.subscribe_flight_mode():
            if m.name != self.info.flight_mode:
                self._event("mode", f"{self.info.flight_mode} -> {m.name}")
            self._info_set(flight_mode=m.name)

    async def _watch_landed(self):
        from mavsdk.plugins.telemetry import LandedState

        async for ls in self.telemetry.subscribe_landed_state():
            if ls.name != self.info.landed_state:
                self._event("landed_state", ls.name)
            self._info_set(landed_state=ls.name)
            if ls in (LandedState.ON_GROUND, LandedState.IN_AIR, LandedState.TAKING_OFF, LandedState.LANDING):
                self._set(landed=ls == LandedState.ON_GROUND)

    async def _watch_attitude(self):
        n = 0
        async for q in self.telemetry.subscribe_attitude_quaternion():
            self.px4_q_ned_frd = (q.w, q.x, q.y, q.z)
            q_enu = quat_ned_frd_to_enu_flu((q.w, q.x, q.y, q.z))
            # Logged, not flown: the flight computer's attitude layer closes on the mocap
            # attitude (VehicleStatus.attitude_quat_wxyz stays None). PX4's attitude arrives
            # here at 50 Hz and some 10 ms late, and fed that late the tilt loop and the cable
            # swing oscillate at ~2 Hz and b_hat runs to -b_max with the load climbing
            # (tests/test_attitude_telemetry_latency.py reproduces it in simulated time).
            # Through a mocap pose gap (the mocap attitude too old to predict) the flight
            # computer flies on it, turned by the rates it commanded since its time
            # (VehicleStatus.telemetry_quat_wxyz; the time less the nominal latency).
            self._set(telemetry_quat_wxyz=tuple(float(x) for x in q_enu),
                      telemetry_t_s=self._clock() * 1e-9 - TELEMETRY_LATENCY_S)
            n += 1
            if n % 10 == 0:  # ~5-10 Hz into the log is plenty for review
                s = self._status
                self._tel("vehicle", {"armed": s.armed, "landed": s.landed, "flight_mode": self.info.flight_mode,
                                      "landed_state": self.info.landed_state,
                                      "attitude_quat_wxyz_enu_flu": list(q_enu), "attitude_quat_wxyz_ned_frd":
                                      [q.w, q.x, q.y, q.z]})

    async def _watch_battery(self):
        async for b in self.telemetry.subscribe_battery():
            self._info_set(battery_v=float(b.voltage_v), battery_pct=float(b.remaining_percent))
            self._tel("battery", {"voltage_v": float(b.voltage_v), "remaining_pct": float(b.remaining_percent),
                                  "current_a": float(b.current_battery_a)})

    async def _watch_health(self):
        async for h in self.telemetry.subscribe_health():
            self._info_set(armable=bool(h.is_armable))

    async def _watch_text(self):
        async for st in self.telemetry.subscribe_status_text():
            self._info_set(last_status_text=st.text)
            sev = st.type.name.lower()
            self.texts.append((self._clock(), sev, st.text))
            del self.texts[:-50]
            if self.recorder is not None:
                self._tel("status_text", {"severity": sev, "text": st.text})
                self._event("status_text", st.text,
                            "error" if sev in ("emergency", "alert", "critical", "error") else
                            "warning" if sev == "warning" else "info")

    async def _watch_position(self):
        async for pv in self.telemetry.subscribe_position_velocity_ned():
            p = pv.position
            self.px4_pos_ned_m = (float(p.north_m), float(p.east_m), float(p.down_m))

    async def _watch_arming_checks(self):
        """PX4's health and arming-check report (the events protocol): the problems that keep
        the current mode from arming. An autopilot without the protocol never reports."""
        from mavsdk.asyncio.plugins.events import EventsAsync

        try:
            self._events = EventsAsync(self.system)
            async for rep in self._events.subscribe_health_and_arming_checks():
                m = rep.current_mode_intention
                self.can_arm_report = bool(m.can_arm_or_run)
                self.arming_problems = tuple(str(pr.message) for pr in m.problems if str(pr.message))
        except asyncio.CancelledError:
            raise
        except Exception as e:  # noqa: BLE001 - optional protocol: the status texts remain
            LOG.info("health and arming checks not available: %s", e)

    def _watch_estimator_status(self, system) -> None:
        """ESTIMATOR_STATUS (PX4 streams it at 1 Hz on an onboard link) through MAVSDK's
        MavlinkDirect: EKF2's solution flags (:class:`app.core.px4_lab.EkfSolution`)."""
        import json

        def on_msg(msg, _ud):
            try:
                self.ekf_flags = int(json.loads(msg.fields_json)["flags"])
            except (ValueError, KeyError, TypeError):
                pass

        try:
            from mavsdk.plugins.mavlink_direct import MavlinkDirect

            self._direct = MavlinkDirect(system._system)
            self._direct.subscribe_message("ESTIMATOR_STATUS", on_msg)
        except Exception as e:  # noqa: BLE001 - optional: the pose agreement check remains
            LOG.info("ESTIMATOR_STATUS not subscribed: %s", e)

    def start_keepalive(self) -> None:
        """Stream an idle setpoint (MAVSDK repeats the last one at 20 Hz): see the module
        docstring. The flight's own setpoints replace it."""
        from mavsdk.plugins.offboard import AttitudeRate

        self._offboard_sync.set_attitude_rate(AttitudeRate(0.0, 0.0, 0.0, 0.0))
        self.keepalive = True
        self._event("offboard", "idle setpoint stream started (PX4's OFFBOARD needs the offboard signal)")

    async def jitter_idle(self, until_s: float, rng) -> int:
        """While the pre-flight watches PX4's echoes (until ``time.monotonic()`` reaches
        ``until_s``, or cancelled): send the idle setpoint again after each period of
        :func:`app.core.foreign_offboard.idle_periods`, so that another program's stream cannot
        stay hidden behind MAVSDK's fixed 20 Hz repeat. MAVSDK's repeat takes over again after
        the last one. The number sent."""
        from mavsdk.plugins.offboard import AttitudeRate

        from app.core.foreign_offboard import idle_periods

        def idle() -> bool:  # never between the flight's own setpoints
            return (self.keepalive and self._sp.item is None and not self.counters.first_send_ns
                    and time.monotonic() < until_s)

        n = 0
        while idle():
            for period in idle_periods(rng, 64):
                await asyncio.sleep(period)
                if not idle():
                    return n
                with self._send_lock:
                    if self._offboard_sync is None or self._sp.item is not None or self.counters.first_send_ns:
                        return n
                    self._offboard_sync.set_attitude_rate(AttitudeRate(0.0, 0.0, 0.0, 0.0))
                n += 1
        return n

    async def enter_offboard_disarmed(self, timeout_s: float = 3.0) -> str | None:
        """Disarmed, with :meth:`start_keepalive` streaming: ask for OFFBOARD and wait until
        PX4 reports it. None when in OFFBOARD, else PX4's reason."""
        from mavsdk.plugins.offboard import OffboardError

        if self._status.armed:
            return "the vehicle is armed"
        t0 = self._clock()
        if self.info.flight_mode != "OFFBOARD":
            try:
                await self.offboard.start()
            except OffboardError as e:
                return f"{self._reason(e)}; {self.arming_reason(t0)}"
        t_end = time.monotonic() + timeout_s
        while self.info.flight_mode != "OFFBOARD" and time.monotonic() < t_end:
            await asyncio.sleep(0.05)
        if self.info.flight_mode != "OFFBOARD":
            return f"PX4 still reports {self.info.flight_mode}"
        self._event("mode", "OFFBOARD before arming (pre-flight: the arming checks of the mode the app arms in)")
        return None

    async def read_params(self, rules) -> dict[str, float]:
        """PX4's values of ``rules`` (objects with ``name`` and ``is_int``); unreadable ones left out."""
        from mavsdk.plugins.param import ParamError

        out = {}
        for r in rules:
            try:
                out[r.name] = float(await (self.param.get_param_int if r.is_int else self.param.get_param_float)(r.name))
            except ParamError:
                pass
        return out

    async def set_param(self, name: str, is_int: bool, value: float) -> float | None:
        """Set one parameter and read it back (None: refused or not readable)."""
        from mavsdk.plugins.param import ParamError

        try:
            if is_int:
                await self.param.set_param_int(name, int(value))
                return float(await self.param.get_param_int(name))
            await self.param.set_param_float(name, float(value))
            return float(await self.param.get_param_float(name))
        except ParamError:
            return None

    def arming_reason(self, since_ns: int = 0) -> str:
        """Why PX4 will not arm, in PX4's own words: its arming-check report (events protocol)
        when it sends one, else the failing checks among its status texts since ``since_ns``."""
        if self.arming_problems:
            return "; ".join(self.arming_problems)
        keys = ("preflight fail", "arming denied", "not available", "not possible", "fail", "denied", "reject")
        hits = []
        for t, sev, text in self.texts:
            if t >= since_ns and sev in ("emergency", "alert", "critical", "error", "warning") \
                    and any(k in text.lower() for k in keys) and text not in hits:
                hits.append(text)
        return "; ".join(hits) if hits else "PX4 reports it cannot arm and sent no reason"

    async def _watch_connection(self):
        async for ok in self.system.is_connected_state():
            if ok != self.info.connected:
                self._event("link", "autopilot heartbeat back" if ok else "autopilot heartbeat lost",
                            "info" if ok else "error")
            self._info_set(connected=bool(ok))

    async def _watch_systems(self):
        """A system with another id than the bound autopilot's: an error event, once per id."""
        await self._check_systems()
        async for _ in self._ms.on_new_system():
            await self._check_systems()

    async def _check_systems(self) -> None:
        for s in await self._ms.get_systems():
            sid = int(await s.get_system_id())
            if sid != self.autopilot_sysid and sid not in self.foreign_systems:
                self.foreign_systems.add(sid)
                msg = (f"another MAVLink system (id {sid}) on {self.url}: ignored, the link commands only the "
                       f"autopilot with system id {self.autopilot_sysid}")
                LOG.error(msg)
                self._event("link", msg, "error")

    # ------------------------------------------------------------------ close
    async def close(self) -> None:
        with self._cv:
            self._stop = True
            self._cv.notify()
        if self._thread is not None:
            await asyncio.get_running_loop().run_in_executor(None, self._thread.join, 2.0)
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            try:
                await t
            except BaseException:  # noqa: BLE001 - cancelled or already failed (reported)
                pass
        self._tasks.clear()
        if self._ms is not None:
            try:
                self._ms.destroy()
            except Exception as e:  # noqa: BLE001 - shutdown: the link is dropped whatever the server says
                LOG.debug("mavsdk_server destroy: %s", e)
            self._ms = None
