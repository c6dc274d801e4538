"""The flight application: mocap in (zenoh) -> the fixed-rate loop -> MAVSDK out, supervised.

What ``slung fly`` (and, through it, ``slung bench``) calls; the same program flies the vehicle
and the bench, apart from the addresses it is given::

    app = FlightApp(mission, config, mavlink_url="udpin://0.0.0.0:14540",
                    zenoh=ZenohSettings(connect=("tcp/127.0.0.1:7447",)), prefix="slung",
                    rate_hz=250.0, recorder=recorder, on_status=print_status_line)
    async with app:
        report = await app.prepare()          # connect, wait for mocap + vehicle, check params
        print(report.table())                  # the operator's pre-flight table
        if report.ok and confirmed_by_operator:
            outcome = await app.fly()          # arm, offboard, the mission, land, disarm
    sys.exit(outcome.exit_code)

or in one call: ``outcome = await run(mission, config, mavlink_url=..., confirm=ask)``.

Operator inputs (thread- and signal-safe, call them from a SIGINT handler or another task):

* :meth:`FlightApp.interrupt` -- Ctrl-C. First press: controlled set-down and landing (the
  flight computer's abort). Second press: immediate LAND by the autopilot.
* :meth:`FlightApp.request_kill` then :meth:`FlightApp.confirm_kill` -- the emergency motor
  kill (the vehicle falls): the first returns a one-time code, the second kills only with that
  code within :attr:`RuntimeConfig.kill_confirm_s`.

Outcome and exit codes: :class:`FlightOutcome` ``exit_code`` 0 = mission completed, 1 = not
completed (a failsafe, a supervisor action, operator abort), 2 = refused before arming (bad
input, pre-flight failure, vehicle refused to arm or to take offboard).
"""

from __future__ import annotations

import asyncio
import inspect
import logging
import math
import os
import random
import signal
import sys
import time
from dataclasses import dataclass, field, replace
from collections.abc import Awaitable, Callable
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from app.core.flight_config import FlightConfig
from app.core.flight import FlightComputer, make_flight_computer
from app.core import foreign_offboard, preflight_pose, px4_lab, reference_grid
from slung_wire.mocap_types import ROLE_LOAD, ROLE_VEHICLE
from app.core.phases import Phase
from app.core.mission import MissionSpec, Start
from app.core.px4_lab import MOCAP_SAFE_OFFBOARD_LOSS, OffboardLossAction
from app.core.validation import check_number
from app.plumbing.gc_watch import GcPauses, freeze_startup_objects
from app.plumbing.vehicle_lock import VehicleBusy, VehicleLock
from app.core.loop import FlightLoop, Recorder
from app.runtime.mavsdk_link import LinkRefused, MavsdkLink
from app.runtime.mocap_in import MocapIn, MocapInConfig
from app.runtime.realtime import RealtimeLoop
from app.plumbing.rtsched import request_fifo, rt_throttle
from app.runtime.supervisor import Supervisor, SupervisorConfig
from slung_wire.keys import DEFAULT_PREFIX, validate_prefix

if TYPE_CHECKING:
    from zenoh import Session as ZenohSession

LOG = logging.getLogger("app.runtime.app")

#: The bench's and PX4 SITL's offboard link (the vehicle sends to this port).
DEFAULT_MAVLINK_URL = "udpin://0.0.0.0:14540"


class SessionSettings(Protocol):
    """Where and how to open the zenoh session the mocap frames arrive on: in practice
    ``mocap_bridge.zenoh_config.ZenohSettings``, which the command line builds (the runtime does
    not import the bridge; the wire contract it shares with it is :mod:`slung_wire`)."""

    def open(self):
        """Open the session (the caller closes it)."""


@dataclass(frozen=True)
class RuntimeConfig:
    """Timing and safety settings of the runtime (validated; a bad value names its field).

    rate_hz: control rate [Hz], 100..500 (default 250).
    tick_on_frame: the loop also ticks when a mocap frame is accepted, with ``rate_hz`` as the
        fallback deadline (:mod:`app.runtime.realtime`); False: the fixed-rate grid only.
    stall_s: the app's own loop is stalled when no tick completed for this long [s]; the
        supervisor then commands the autopilot itself (``stall_action``). MAVSDK keeps
        re-sending the last setpoint at 20 Hz, so PX4 alone would not notice.
    stall_action: ``"land"`` or ``"hold"``.
    mocap_loss_s: no accepted mocap frame for this long -> the supervisor lands [s] (the flight
        computer's own vehicle-lost failsafe acts first on the estimator's timeouts).
    heartbeat_loss_s: no autopilot heartbeat for this long -> link lost [s].
    mocap_nominal_latency_s: known capture -> receive latency [s], subtracted from the
        minimum observed ``recv - capture`` to give the capture clock offset.
    offset_window_s: window of the running minimum of ``recv - capture`` [s].
    offset_jump_s: a frame whose ``recv - capture`` differs from the current estimate by more
        than this is a clock jump candidate (QTM restarted) [s]; confirmed after the
        candidates agree for ``jump_confirm_s`` [s] (:mod:`app.runtime.mocap_in`); the frames
        are dropped meanwhile, so it stays well below the estimator's ``vehicle_timeout_s``
        (0.1 s) or every QTM restart would end the flight in a failsafe.
    stale_s: frames whose capture time maps to more than this before their receipt are stale
        and dropped [s].
    vision_rate_hz: rate of the vision pose forwarded to PX4 [Hz] (>= 50).
    offboard_prestream_s: setpoints streamed before ``offboard.start()`` [s] (> 1).
    offboard_loss_timeout_s: COM_OF_LOSS_T set on the vehicle [s]: 0.5 s (PX4's default 1 s). It
        bounds what a vehicle does on the last setpoint when the app's process stops (SIGSTOP, a
        frozen companion computer: MAVSDK's re-sending stops with it), about half the climb of
        1 s; the app's own supervisor acts first (0.25 s) whenever its process runs; the
        setpoints arrive at 250 Hz, so 0.5 s is over 100 lost in a row.
    offboard_loss_action: COM_OBL_RC_ACT wanted on the vehicle: 4 Land or 5 Hold (PX4 ships
        0 = Position, which needs a position estimate a mocap-only vehicle loses with mocap).
    set_params: set the two parameters above when they differ (False: refuse instead).
    set_px4_params: set the EKF2 parameters of the vision-only lab profile
        (:data:`app.core.px4_lab.LAB_PROFILE`) where PX4's differ; False (default): a misfit is
        named and refused. Those PX4 applies only after a reboot refuse this run after setting.
    kill_confirm_s: validity of a kill confirmation code [s].
    status_hz: rate of the ``on_status`` callback [Hz].
    connect_timeout_s: wait for the autopilot, its health and the first mocap frames [s].
    max_flight_s: the flight ends (supervisor LAND) after this long [s]; None: the mission's
        tracking time + 180 s.
    autopilot_sysid: the MAVLink system id of the autopilot to fly (None: the first one seen);
        an autopilot with another id is refused (:class:`app.runtime.mavsdk_link.MavsdkLink`).
    tick_hook: test hook called inside every tick with the tick time [ns] (None in flight):
        the end-to-end tests use it to stall the loop of the real app process.
    rt_priority: SCHED_FIFO priority 1..99 of the threads on the mocap -> setpoint path (the
        control loop, zenoh's thread that delivers the frames, the MAVSDK sender); 0 (default):
        normal priority. Needs CAP_SYS_NICE; a refusal is logged and shown, not fatal
        (:mod:`app.plumbing.rtsched`).
    """

    rate_hz: float = 250.0
    tick_on_frame: bool = True
    stall_s: float = 0.25
    stall_action: str = "land"
    mocap_loss_s: float = 0.5
    heartbeat_loss_s: float = 3.0
    mocap_nominal_latency_s: float = 0.0
    offset_window_s: float = 0.5
    offset_jump_s: float = 0.25
    jump_confirm_s: float = 0.05
    stale_s: float = 0.1
    vision_rate_hz: float = 50.0
    offboard_prestream_s: float = 1.2
    offboard_loss_timeout_s: float = 0.5
    offboard_loss_action: OffboardLossAction = OffboardLossAction.LAND
    set_params: bool = True
    set_px4_params: bool = False
    kill_confirm_s: float = 10.0
    status_hz: float = 5.0
    connect_timeout_s: float = 20.0
    max_flight_s: float | None = None
    autopilot_sysid: int | None = None
    tick_hook: Callable[[int], None] | None = None
    rt_priority: int = 0

    def __post_init__(self) -> None:
        if isinstance(self.rt_priority, bool) or not isinstance(self.rt_priority, int) or not 0 <= self.rt_priority <= 99:
            raise ValueError(f"RuntimeConfig.rt_priority must be an int in 0..99 (0: off), got {self.rt_priority!r}")
        check_number("RuntimeConfig.rate_hz", self.rate_hz, lo=100.0, hi=500.0, lo_open=False)
        for k in ("stall_s", "mocap_loss_s", "heartbeat_loss_s", "offset_window_s", "offset_jump_s", "jump_confirm_s", "stale_s",
                  "offboard_loss_timeout_s", "kill_confirm_s", "status_hz", "connect_timeout_s"):
            check_number(f"RuntimeConfig.{k}", getattr(self, k), lo=0.0)
        check_number("RuntimeConfig.mocap_nominal_latency_s", self.mocap_nominal_latency_s, lo=0.0, lo_open=False)
        check_number("RuntimeConfig.vision_rate_hz", self.vision_rate_hz, lo=50.0, hi=500.0, lo_open=False)
        check_number("RuntimeConfig.offboard_prestream_s", self.offboard_prestream_s, lo=1.0)
        if self.stall_action not in ("land", "hold"):
            raise ValueError(f"RuntimeConfig.stall_action must be 'land' or 'hold', got {self.stall_action!r}")
        if self.autopilot_sysid is not None and (isinstance(self.autopilot_sysid, bool)
                                                 or not isinstance(self.autopilot_sysid, int)
                                                 or not 1 <= self.autopilot_sysid <= 255):
            raise ValueError(f"RuntimeConfig.autopilot_sysid must be a MAVLink system id 1..255, got {self.autopilot_sysid!r}")
        if self.offboard_loss_action not in MOCAP_SAFE_OFFBOARD_LOSS:
            raise ValueError("RuntimeConfig.offboard_loss_action must be 4 (Land) or 5 (Hold), got "
                             f"{self.offboard_loss_action!r}: PX4's default 0 (Position) needs a position "
                             "estimate that a mocap-only vehicle does not have without mocap")


@dataclass(frozen=True)
class StatusLine:
    """What the operator's live status line shows (``on_status``, about ``status_hz``)."""

    t_s: float                    # flight clock [s]
    phase: str
    load_err_m: float             # |load - reference| [m] (a bare vehicle: its own; NaN without a reference)
    tension_n: float              # estimated cable tension [N]
    b_hat_n: float                # thrust-disturbance estimate [N]
    setpoint_rate_hz: float       # setpoints handed to MAVSDK per second
    mocap_rate_hz: float          # accepted mocap frames per second
    mocap_age_ms: float           # age of the newest accepted frame [ms]
    link: str                     # e.g. "armed OFFBOARD in_air" / "lost"
    overruns: int                 # loop ticks that missed their deadline
    log: str = ""                 # the flight log's trouble ("" when it records), e.g. "STOPPED: disk full"
    phase_s: float = math.nan     # time in the current phase [s]
    track_s: float = math.nan     # the mission's tracking time [s] (progress: phase_s of it in track)


@dataclass(frozen=True)
class PreflightReport:
    """The pre-flight checks (``prepare``): each row ``(item, value, ok)``; ``ok`` only if all are."""

    rows: tuple[tuple[str, str, bool], ...]
    reasons: tuple[str, ...]      # why the flight must not start (empty when ok)

    @property
    def ok(self) -> bool:
        return not self.reasons

    def table(self) -> str:
        w = max((len(r[0]) for r in self.rows), default=4)
        return "\n".join(f"{name:<{w}}  {'ok ' if ok else 'BAD'}  {value}" for name, value, ok in self.rows)


@dataclass(frozen=True)
class FlightOutcome:
    """How a flight ended.

    completed: the mission reached DONE. exit_code: 0 completed, 1 not completed, 2 refused
    before arming. final_phase: the phase machine's last phase. reason: one line saying why it
    ended. failsafes: every failsafe and supervisor action with its reason, in order.
    figures: loop timing (ticks run, skipped_ticks, overruns, tick work p50/p99 [us], period
    jitter p99 [ms]),
    mocap counters, setpoints sent, CPU share of the process.
    """

    completed: bool
    exit_code: int
    final_phase: str
    reason: str
    failsafes: tuple[str, ...] = ()
    figures: dict = field(default_factory=dict)


def warm_up_kernels(config: FlightConfig) -> None:
    """Run the flight law's compiled kernels once on a hanging equilibrium (a throwaway
    controller, so the flight's own state is untouched)."""
    from app.core.controller import FlightController
    from app.core.reference import HoldReference

    s, c = config.system, config
    ctrl = FlightController(s, c.gains, c.estimator_params, c.limits, c.thrust_model, c.attitude_gains)
    p = np.array([0.0, 0.0, 1.0])
    ctrl.step(0.004, p, np.zeros(3), p + np.array([0.0, 0.0, s.cable_length_m]), np.zeros(3),
              np.array([1.0, 0.0, 0.0, 0.0]), HoldReference(p).sample(0.0), 0.0)
    # the same step with the flight computer's add-ons in one kernel (its slung-load phases)
    ctrl.step_floats_addons(0.004, (0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0 + s.cable_length_m, 0.0, 0.0, 0.0),
                            (0.0, 0.0, 1.0) + (0.0,) * 12, (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0,
                            (0.0, 0.0, 1.0, 0.0, 0.0, 0.0), True, 0.1, 1.0, (0.0,) * 3)


#: How long [s] the pre-flight watches PX4's setpoint echoes for another offboard source (PX4
#: streams ATTITUDE_TARGET at 10 Hz on an onboard link, 2 Hz on a normal one: 3 echoes at the least).
FOREIGN_WATCH_S = 1.5
#: The ATTITUDE_TARGET rate [Hz] asked while the app's idle stream holds PX4 in OFFBOARD: at
#: PX4's default 10 Hz the sampled echo may show the app's setpoint every time when the other
#: stream's period is locked to the app's 20 Hz; at 250 Hz each setpoint is seen.
ECHO_WATCH_HZ = 250.0
#: The longest [s] the idle setpoints go at random periods (ended at the echo verdict before).
JITTER_MAX_S = 30.0


class _EchoLog:
    """PX4's setpoint echoes (ATTITUDE_TARGET, POSITION_TARGET_LOCAL_NED) as heard, with the
    vehicle's mode and armed state then (:class:`app.core.foreign_offboard.Echo`), the newest
    :attr:`MAX`; filled in MAVSDK's thread through MavlinkDirect."""

    MAX = 4000

    def __init__(self):
        self.t0: float | None = None
        self._items: list = []
        self._direct: Any = None  # mavsdk's MavlinkDirect plugin (untyped)

    def start(self, link) -> None:
        import json

        from mavsdk.plugins.mavlink_direct import MavlinkDirect

        def on_msg(msg, _ud):
            try:
                d = json.loads(msg.fields_json)
                if msg.message_name == foreign_offboard.ATTITUDE_TARGET:
                    rates = (float(d["body_roll_rate"]), float(d["body_pitch_rate"]), float(d["body_yaw_rate"]))
                    mask = int(d.get("type_mask", 0))
                else:
                    rates, mask = (math.nan, math.nan, math.nan), 0
                self._items.append(foreign_offboard.Echo(time.monotonic(), msg.message_name, link.info.flight_mode,
                                                         link.status().armed, rates, mask))
                if len(self._items) > 2 * self.MAX:
                    del self._items[:self.MAX]
            except (ValueError, KeyError, TypeError):
                pass

        try:
            self._direct = MavlinkDirect(link.system._system)
            self._subs = [self._direct.subscribe_message(name, on_msg)
                          for name in (foreign_offboard.ATTITUDE_TARGET, foreign_offboard.POSITION_TARGET_LOCAL_NED)]
            self.t0 = time.monotonic()
        except Exception as e:  # noqa: BLE001 - then the check says it could not look
            LOG.info("setpoint echoes not subscribed: %s", e)

    def set_rate(self, link, hz: float | None) -> bool:
        """Ask the autopilot for ATTITUDE_TARGET at ``hz`` (None: its default rate) with
        MAV_CMD_SET_MESSAGE_INTERVAL (blocking: run it in a thread); True when accepted. At a
        high rate PX4 sends one for nearly every setpoint it publishes, so a second stream's
        setpoints cannot hide between the samples of the default 10 Hz."""
        import json

        from mavsdk.plugins.mavlink_direct import MavlinkMessage

        if self._direct is None:
            return False
        interval_us = 0.0 if hz is None else 1e6 / hz
        fields = {"target_system": int(link.autopilot_sysid or 1), "target_component": 1, "command": 511,
                  "confirmation": 0, "param1": 83.0, "param2": interval_us, "param3": 0.0, "param4": 0.0,
                  "param5": 0.0, "param6": 0.0, "param7": 0.0}
        try:
            ack = self._direct.send_command(MavlinkMessage(message_name="COMMAND_LONG",
                                                           fields_json=json.dumps(fields)))
            return int(json.loads(ack.fields_json).get("result", -1)) == 0
        except Exception as e:  # noqa: BLE001 - the default rate then: still looked at
            LOG.info("ATTITUDE_TARGET rate not set: %s", e)
            return False

    def stop(self) -> None:
        """No more recording (the pre-flight is over); idempotent."""
        subs, self._subs = getattr(self, "_subs", []), []
        for h in subs:
            try:
                self._direct.unsubscribe_message(h)
            except Exception as e:  # noqa: BLE001 - the plugin went with MAVSDK: nothing left to unsubscribe
                LOG.debug("setpoint echo unsubscribe: %s", e)

    def echoes(self) -> list:
        return list(self._items)

    def count(self) -> int:
        return len(self._items)


class FlightApp:
    """See the module docstring. One instance flies one mission.

    Recorder calls come from the control-loop thread and the asyncio thread: the recorder
    must queue (``app.flightlog.FlightRecorder`` does)."""

    def __init__(self, mission: MissionSpec, config: FlightConfig | None = None, *,
                 mavlink_url: str = DEFAULT_MAVLINK_URL,
                 zenoh: SessionSettings | None = None, prefix: str = DEFAULT_PREFIX,
                 rate_hz: float | None = None, recorder: Recorder | None = None,
                 on_status: Callable[[StatusLine], None] | None = None,
                 on_reason: Callable[[str], None] | None = None,
                 runtime: RuntimeConfig | None = None):
        self.mission = mission
        self.config = config or FlightConfig()
        self.mavlink_url = mavlink_url
        self.zenoh = zenoh
        self.prefix = validate_prefix(prefix)
        rt = runtime or RuntimeConfig()
        if rate_hz is not None and rate_hz != rt.rate_hz:
            rt = replace(rt, rate_hz=rate_hz)
        self.runtime = rt
        self.recorder = recorder
        self.on_status = on_status
        self.on_reason = on_reason
        self._health_told = 0  # the health events already shown (_tell_health)
        self.computer: FlightComputer | None = None
        self.session: ZenohSession | None = None
        self.mocap: MocapIn | None = None
        self.link: MavsdkLink | None = None
        self.rt_status: dict = {}
        self.loop: RealtimeLoop | None = None
        self.supervisor: Supervisor | None = None
        self.report: PreflightReport | None = None
        self.mocap_latency_ms = math.nan
        self._tasks: list[asyncio.Task] = []
        self._pending_interrupts = 0
        self._closed = False
        self.vehicle_lock: VehicleLock | None = None
        self._echoes = _EchoLog()
        self._offboard_since: float | None = None  # when the app's idle stream had PX4 in OFFBOARD
        self._jitter: asyncio.Task | None = None  # the idle setpoints at random periods (pre-flight)
        #: what the pre-flight waits for and until when (time.monotonic()), None when not waiting:
        #: the operator's countdown (``slung fly``)
        self.waiting: tuple[str, float] | None = None
        self._echo_fast = False  # ATTITUDE_TARGET asked at ECHO_WATCH_HZ (set back before the flight)

    async def __aenter__(self) -> FlightApp:
        return self

    async def __aexit__(self, *exc) -> None:
        await self.close()

    # The parts prepare() makes, for the steps that run after it (a step called before it
    # gets a RuntimeError that says so, not an AttributeError on None).
    @property
    def _computer(self) -> FlightComputer:
        if self.computer is None:
            raise RuntimeError("FlightApp: no flight computer: prepare() makes it")
        return self.computer

    @property
    def _link(self) -> MavsdkLink:
        if self.link is None:
            raise RuntimeError("FlightApp: no MAVLink link: prepare() opens it")
        return self.link

    @property
    def _mocap(self) -> MocapIn:
        if self.mocap is None:
            raise RuntimeError("FlightApp: no mocap input: prepare() opens it")
        return self.mocap

    @property
    def _rt_loop(self) -> RealtimeLoop:
        if self.loop is None:
            raise RuntimeError("FlightApp: no real-time loop: fly() starts it")
        return self.loop

    def _event(self, kind: str, text: str, severity: str = "info") -> None:
        if self.recorder is not None:
            self.recorder.event(time.monotonic_ns(), kind, text, severity)

    def refused(self, report: PreflightReport, why: str) -> FlightOutcome:
        """A flight that does not start: the pre-flight rows that failed and ``why`` into the
        flight log's /events (so the log of a refused attempt says why it ends there)."""
        for name, value, ok in report.rows:
            if not ok:
                self._event("preflight", f"{name}: {value}", "error")
        self._event("preflight", why, "error")
        return FlightOutcome(False, 2, Phase.PREFLIGHT.value, why)

    # ------------------------------------------------------------------ prepare
    async def prepare(self) -> PreflightReport:
        """Open zenoh and MAVSDK, wait for the autopilot, its health and mocap of both bodies,
        read (and where allowed set and read back) COM_OF_LOSS_T and COM_OBL_RC_ACT, start the
        vision forwarding, and run the mission's pre-flight checks. Never arms."""
        if self.zenoh is None:
            raise ValueError("zenoh: no session settings to open the mocap stream with; pass "
                             "zenoh=mocap_bridge.zenoh_config.ZenohSettings(connect=(ENDPOINT,))")
        rt = self.runtime
        rows: list[tuple[str, str, bool]] = []
        reasons: list[str] = []
        # one app per vehicle: before anything else (nothing is sent to a vehicle another app holds)
        busy = self._take_vehicle_lock()
        if busy is not None:
            rows.append(("vehicle lock", busy, False))
            reasons.append(busy)
            self.report = PreflightReport(tuple(rows), tuple(reasons))
            self._event("preflight", "refused: " + busy, "error")
            return self.report
        self.computer = make_flight_computer(self.mission, self.config)
        reference_grid.forget()  # the mission checks' sampled grids: not kept through the flight
        # The slung-load law is a numba kernel compiled (or loaded from the disk cache) on its
        # first call, which would take a tick of 0.1-10 s at the hand-over: call it here once.
        await asyncio.get_running_loop().run_in_executor(None, warm_up_kernels, self.config)
        self.link = MavsdkLink(self.mavlink_url, recorder=self.recorder, vision_rate_hz=rt.vision_rate_hz,
                               offboard_prestream_s=rt.offboard_prestream_s, autopilot_sysid=rt.autopilot_sysid)
        self.session = await asyncio.get_running_loop().run_in_executor(None, self.zenoh.open)
        self.mocap = MocapIn(self.session, MocapInConfig(
            prefix=self.prefix, nominal_latency_s=rt.mocap_nominal_latency_s, offset_window_s=rt.offset_window_s,
            offset_jump_s=rt.offset_jump_s, jump_confirm_s=rt.jump_confirm_s, stale_s=rt.stale_s),
            on_accept=self.link.post_vision)
        try:
            self.waiting = (f"the autopilot on {self.mavlink_url}", time.monotonic() + rt.connect_timeout_s)
            try:
                await self.link.connect(rt.connect_timeout_s)
            finally:
                self.waiting = None
            rows.append(("link", f"{self.mavlink_url}, autopilot {self.link.autopilot_version}, MAVLink system id "
                                 f"{self.link.autopilot_sysid}", True))
            self._echoes.start(self.link)  # PX4's setpoint echoes, from before the app sends any
        except LinkRefused as e:
            rows.append(("link", str(e), False))
            reasons.append(str(e))
            self.report = PreflightReport(tuple(rows), tuple(reasons))
            return self.report
        # a vehicle that is armed or flying is someone else's (a pilot, another app): send nothing
        busy = await self._vehicle_in_use()
        if busy is not None:
            rows.append(("vehicle", busy, False))
            reasons.append(busy)
            self.report = PreflightReport(tuple(rows), tuple(reasons))
            self._event("preflight", "refused: " + busy, "error")
            return self.report
        # mocap: rate and tracking of both bodies over one second
        t_end = time.monotonic() + rt.connect_timeout_s
        if self.mocap.last_frame is None:
            self.waiting = (f"mocap frames on {self.mocap.key}", t_end)
        while self.mocap.last_frame is None and time.monotonic() < t_end:
            await asyncio.sleep(0.05)
        self.waiting = None
        n0 = self.mocap.stats().accepted
        ages = []
        frames = []  # the bodies' poses over this second: the at-rest check
        for _ in range(20):
            await asyncio.sleep(0.05)
            ages.append(self.mocap.newest_age_s(time.monotonic_ns()))
            if self.mocap.last_frame is not None:
                frames.append(self.mocap.last_frame)
        rate = self.mocap.stats().accepted - n0
        #: capture -> app latency [ms]: the youngest the newest frame was (sampled at 20 Hz)
        self.mocap_latency_ms = min(ages) * 1e3 if ages and math.isfinite(min(ages)) else math.nan
        f = self.mocap.last_frame
        ok_rate = rate >= 50
        rows.append(("mocap", f"{rate} frames/s on {self.mocap.key}, clock offset "
                     f"{self.mocap.gate.offset_s() if f else float('nan'):.6f} s", ok_rate))
        if not ok_rate:
            reasons.append(f"mocap: {rate} frames/s on {self.mocap.key} (need >= 50)")
        bare = not self.config.has_load
        if bare:
            b = f.body(ROLE_LOAD) if f is not None else None
            rows.append((f"mocap {ROLE_LOAD}", "no load configured" + (
                "; a load body is in the frames: ignored (counted)" if b is not None and b.tracked else ""), True))
        for role in (ROLE_VEHICLE,) if bare else (ROLE_VEHICLE, ROLE_LOAD):
            b = f.body(role) if f is not None else None
            ok = b is not None and b.tracked
            rows.append((f"mocap {role}", (f"tracked at {np.round(b.pos_world_m, 3).tolist()} m" if ok and b else
                                           "NOT tracked" if b is not None else "not in the frames"), ok))
            if not ok:
                reasons.append(f"mocap: {role} not tracked")
        # another program streaming offboard setpoints: looked at before the app sends any
        foreign = await self._foreign_offboard_before(rows, reasons)
        if foreign is None:
            await self._px4_checks(rows, reasons, f)
        i = self.link.info
        rows.append(("battery", f"{i.battery_v:.2f} V, {i.battery_pct:.0f} %" if math.isfinite(i.battery_v) else "unknown",
                     True))
        prow = [] if foreign is not None else \
            await self.link.ensure_params(rt.offboard_loss_timeout_s, rt.offboard_loss_action, rt.set_params)
        if rt.offboard_loss_action == OffboardLossAction.HOLD and self.link.ekf_flags is not None \
                and not px4_lab.EkfSolution(self.link.ekf_flags).global_position:
            # Hold needs a global position (mode_requirements.cpp): PX4's failsafe falls back to Land
            prow = [(n, v + ("; PX4 has no global position (no GNSS, no global origin): its Hold failsafe lands"
                             if n == "COM_OBL_RC_ACT" else ""), ok) for n, v, ok in prow]
        rows.extend(prow)
        reasons.extend(f"parameter {n}: {v}" for n, v, ok in prow if not ok)
        if f is not None:
            fence = self.mission.geofence
            inside = all(fence.contains(b.pos_world_m) for b in f.bodies
                         if b.tracked and not (bare and b.role == ROLE_LOAD))
            rows.append(("geofence", f"{fence.min_m} .. {fence.max_m} m, bodies inside: {inside}", inside))
            if not inside:
                reasons.append("a tracked body is outside the mission's geofence")
        # the mocap pose on its own: level, at rest, z up (app.core.preflight_pose)
        for r in self._pose_rows(frames):
            rows.append((r.item, r.value, r.ok))
            if not r.ok:
                reasons.append(r.reason)
        # one mocap publisher on the prefix, over the whole pre-flight (mocap_in: SourceTracker)
        conflict = self.mocap.conflict
        rows.append(("mocap sources", self.mocap.sources_summary(), conflict is None))
        if conflict is not None:
            reasons.append(conflict)
        fail = self.computer.preflight_failures
        rows.append(("mission", "feasible" if not fail else "; ".join(fail), not fail))
        reasons.extend(fail)
        self._echoes.stop()
        self.report = PreflightReport(tuple(rows), tuple(reasons))
        self._event("preflight", "ok" if self.report.ok else "refused: " + "; ".join(reasons),
                    "info" if self.report.ok else "error")
        return self.report

    async def _vehicle_in_use(self) -> str | None:
        """Why this app must not touch the vehicle (None: it may): armed or in the air, unless
        the mission is a declared hanging start taking over a hover. Waits for the first armed
        and landed-state telemetry (at most 2 s)."""
        link = self._link
        t_end = time.monotonic() + 2.0
        while link.info.landed_state == "UNKNOWN" and time.monotonic() < t_end:
            await asyncio.sleep(0.05)
        s, i = link.status(), link.info
        if not (s.armed or i.landed_state in ("IN_AIR", "TAKING_OFF", "LANDING")):
            return None
        if self.mission.start == Start.HANGING:
            self._event("preflight", f"taking over a vehicle armed in the air ({i.flight_mode}, {i.landed_state}): "
                                     "declared hanging start")
            return None
        return (f"the vehicle is {'armed' if s.armed else 'disarmed'}, {i.landed_state.lower().replace('_', ' ')}, in "
                f"{i.flight_mode}: a pilot or another program is flying it; slung fly sent it nothing (a mission "
                "that takes over a hover must say start = \"hanging\")")

    async def _px4_checks(self, rows: list, reasons: list, frame) -> None:
        """The pre-flight's PX4 rows, read from PX4: the lab profile's EKF2 parameters (set on
        request), what EKF2 says it fuses, PX4's pose against the mocap pose, and whether PX4
        would arm, with its own reasons. See :mod:`app.core.px4_lab`."""
        link, rt = self._link, self.runtime
        t0 = time.monotonic_ns()
        # the mode is known from the first HEARTBEAT; a PX4 left in OFFBOARD by the last flight
        # needs the offboard signal before its arming checks mean anything
        t_end = time.monotonic() + 3.0
        while link.info.flight_mode == "UNKNOWN" and time.monotonic() < t_end:
            await asyncio.sleep(0.05)
        if not link.status().armed:
            # PX4's arming checks are those of its current mode: Hold (a vision-only lab has no
            # global position: never armable), or OFFBOARD left by the last flight (armable only
            # with the offboard signal). Disarmed, the app puts PX4 in the mode it arms in.
            was = link.info.flight_mode
            link.start_keepalive()
            await asyncio.sleep(0.3)
            text = await link.enter_offboard_disarmed()
            ok = text is None
            if ok:
                # every setpoint PX4 now publishes must be the app's: watch them at a high rate
                aloop = asyncio.get_running_loop()
                self._echo_fast = await aloop.run_in_executor(None, self._echoes.set_rate, link, ECHO_WATCH_HZ)
                self._offboard_since = time.monotonic()
                # the idle setpoints at random periods while watched (app.core.foreign_offboard),
                # up to the echo verdict (the pre-flight's PX4 rows may take EKF2's settling time)
                self._jitter = asyncio.create_task(link.jitter_idle(self._offboard_since + JITTER_MAX_S,
                                                                    random.Random()))
            rows.append(("px4: mode", (f"OFFBOARD (was {was}; disarmed, idle setpoints stream) so that PX4's arming "
                                       "checks are those of the mode the app arms in") if ok else
                         f"{was}; switching to OFFBOARD refused: {text}", ok))
            if not ok:
                reasons.append(f"PX4 refused OFFBOARD while disarmed: {text}")
        # EKF2 parameters of a vision-only lab
        lat = self.mocap_latency_ms
        checks = px4_lab.check_profile(await link.read_params(px4_lab.LAB_PROFILE), lat)
        need_reboot = []
        for c in checks:
            if c.ok or not rt.set_px4_params or not math.isfinite(c.have):
                rows.append((f"px4: {c.name}", c.text + ("" if c.ok or rt.set_px4_params else
                                                         " (slung fly --set-px4-params sets the lab profile)"), c.ok))
                if not c.ok:
                    reasons.append(f"PX4 parameter {c.name}: {c.text}")
                continue
            r = px4_lab.rule(c.name)
            back = await link.set_param(c.name, r.is_int, r.want)
            ok = back is not None and r.fits(back, lat)
            text = (f"{r.show(back)} (was {r.show(c.have)}, set by the app)" if back is not None else
                    f"{r.show(c.have)}: setting {r.show(r.want)} refused by PX4")
            self._event("param", f"{c.name}: {r.show(c.have)} -> {r.show(back) if back is not None else 'refused'}",
                        "info" if ok else "error")
            if ok and r.reboot:
                need_reboot.append(c.name)
                text += ": PX4 applies it after a reboot"
            rows.append((f"px4: {c.name}", text, ok and not r.reboot))
            if not ok:
                reasons.append(f"PX4 parameter {c.name}: {text}")
        if need_reboot:
            reasons.append(f"PX4 must reboot for {', '.join(need_reboot)} to take effect: reboot the autopilot "
                           "(QGroundControl: Vehicle Setup > Parameters > Tools > Reboot) and run slung fly again")
        # what EKF2 says it fuses (ESTIMATOR_STATUS, 1 Hz)
        t_end = time.monotonic() + 2.5
        while link.ekf_flags is None and time.monotonic() < t_end:
            await asyncio.sleep(0.05)
        if link.ekf_flags is None:
            rows.append(("px4: EKF2", "ESTIMATOR_STATUS not received: judged by the pose comparison below", True))
        else:
            sol = px4_lab.EkfSolution(link.ekf_flags)
            rows.append(("px4: EKF2", sol.describe(), sol.ok_for_lab))
            if not sol.ok_for_lab:
                reasons.append(f"EKF2 does not fuse the vision pose: {sol.describe()}")
        # PX4's pose against the mocap pose: a wrong axis, frame or body name shows here
        b = frame.body(ROLE_VEHICLE) if frame is not None else None
        t_end = time.monotonic() + 2.0
        while (link.px4_pos_ned_m is None or link.px4_q_ned_frd is None) and time.monotonic() < t_end:
            await asyncio.sleep(0.05)
        newest = self._mocap.last_frame.body(ROLE_VEHICLE) if self._mocap.last_frame is not None else b
        if newest is None or not newest.tracked:
            rows.append(("px4: vs mocap", "no mocap pose of the vehicle to compare", False))
            reasons.append("PX4's pose could not be compared with mocap: the vehicle is not tracked")
        elif link.px4_pos_ned_m is None or link.px4_q_ned_frd is None:
            rows.append(("px4: vs mocap", "PX4 sent no local position or attitude", False))
            reasons.append("PX4 sent no local position or attitude (LOCAL_POSITION_NED, ATTITUDE_QUATERNION)")
        else:
            ag = px4_lab.pose_agreement(link.px4_pos_ned_m, link.px4_q_ned_frd, newest.pos_world_m, newest.quat_wxyz)
            waited = 0.0
            if px4_lab.may_settle(ag):
                # a few centimetres off with heading and tilt right: EKF2 still converging on the
                # vision (after a landing it may reject it for a while, then resets to it)
                t_w0 = time.monotonic()
                while not ag.ok and time.monotonic() - t_w0 < px4_lab.POSE_SETTLE_S:
                    await asyncio.sleep(0.2)
                    last = self._mocap.last_frame.body(ROLE_VEHICLE) if self._mocap.last_frame is not None else None
                    if last is not None and last.tracked:
                        ag = px4_lab.pose_agreement(link.px4_pos_ned_m, link.px4_q_ned_frd, last.pos_world_m,
                                                    last.quat_wxyz)
                waited = time.monotonic() - t_w0
            rows.append(("px4: vs mocap", f"position {ag.pos_err_m:.3f} m, heading {ag.yaw_err_deg:+.1f} deg, tilt "
                                          f"{ag.tilt_err_deg:.1f} deg (at most {px4_lab.POS_AGREE_M:g} m, "
                                          f"{px4_lab.YAW_AGREE_DEG:g} deg, {px4_lab.TILT_AGREE_DEG:g} deg)"
                                          + (f"; after {waited:.1f} s of EKF2 settling" if waited > 0.0 else ""), ag.ok))
            reasons.extend(ag.problems())
        # would PX4 arm? its own reasons when not
        armable = await link.wait_armable(min(rt.connect_timeout_s, 10.0))
        why = "" if armable else link.arming_reason(t0)
        rows.append(("armable", "yes (PX4's arming checks pass)" if armable else f"no: {why}", armable))
        if not armable:
            reasons.append(f"PX4 would not arm: {why}")
        await self._foreign_offboard_after(rows, reasons)

    # ------------------------------------------------------------------ pre-flight helpers
    def _take_vehicle_lock(self) -> str | None:
        """Take this vehicle's lock (:mod:`app.plumbing.vehicle_lock`: the MAVLink link and the
        system id flown), held until :meth:`close`; the refusal naming the holder when another
        process holds it."""
        lock = VehicleLock(self.mavlink_url, self.runtime.autopilot_sysid)
        try:
            self.vehicle_lock = lock.acquire()
        except VehicleBusy as e:
            return str(e)
        except OSError as e:  # the lock folder is not usable: say so, fly nothing
            return (f"the vehicle lock {lock.path} cannot be taken ({e.strerror or e}): set SLUNG_LOCK_DIR to a "
                    "writable folder; slung fly sent the vehicle nothing")
        self._event("preflight", f"vehicle lock {lock.path} taken (pid {os.getpid()})")
        return None

    async def _other_systems(self) -> list:
        """The MAVLink systems on the link besides the autopilot, with their component ids."""
        out = []
        try:
            for s in await self._link.mavsdk.get_systems():
                sid = int(await s.get_system_id())
                if sid != self._link.autopilot_sysid:
                    try:
                        comps = tuple(int(c) for c in await s.component_ids())
                    except Exception as e:  # noqa: BLE001 - informative only: the system is listed without them
                        LOG.debug("component ids of system %s: %s", sid, e)
                        comps = ()
                    out.append(foreign_offboard.OtherSystem(sid, comps))
        except Exception as e:  # noqa: BLE001 - informative only: the systems seen so far are listed
            LOG.debug("other systems on the link: %s", e)
        return out

    async def _foreign_offboard_before(self, rows: list, reasons: list) -> str | None:
        """Before the app's own setpoints: PX4 in OFFBOARD echoing setpoints means another
        program streams them (:func:`app.core.foreign_offboard.foreign_before_stream`). Looks
        for at least :data:`FOREIGN_WATCH_S` from the connection (the wait is mostly the mocap
        second already spent); the refusal, or None."""
        log = self._echoes
        if log.t0 is None:
            rows.append(("px4: offboard source", "setpoint echoes not subscribed: not checked", True))
            return None
        left = log.t0 + FOREIGN_WATCH_S - time.monotonic()
        if left > 0:
            await asyncio.sleep(left)
        t1 = time.monotonic()
        mode = self._link.info.flight_mode
        # echoes heard before MAVSDK decoded the first HEARTBEAT: of the mode PX4 reports now
        echoes = [replace(e, mode=mode) if e.mode == "UNKNOWN" else e for e in log.echoes()]
        why = foreign_offboard.foreign_before_stream(echoes, log.t0, t1, await self._other_systems())
        if why is None:
            rows.append(("px4: offboard source", f"no other offboard stream ({mode}, {log.count()} setpoint echoes in "
                                                 f"{t1 - log.t0:.1f} s before the app's own)", True))
            return None
        rows.append(("px4: offboard source", why, False))
        reasons.append(why)
        self._event("preflight", "refused: " + why, "error")
        return why

    def _stop_jitter(self) -> None:
        """The jittered idle setpoints end (MAVSDK's fixed repeat goes on); idempotent."""
        task, self._jitter = self._jitter, None
        if task is not None:
            task.cancel()

    async def _foreign_offboard_after(self, rows: list, reasons: list) -> None:
        """With the app's idle stream holding PX4 in OFFBOARD (disarmed): every setpoint PX4
        echoes must be the app's (:func:`app.core.foreign_offboard.foreign_after_stream`)."""
        t0, log = self._offboard_since, self._echoes
        if t0 is None or log.t0 is None:
            return
        left = t0 + FOREIGN_WATCH_S - time.monotonic()
        if left > 0:
            await asyncio.sleep(left)
        t1 = time.monotonic()
        self._stop_jitter()
        if self._echo_fast:  # back to PX4's default rate before the flight
            self._echo_fast = not await asyncio.get_running_loop().run_in_executor(None, self._echoes.set_rate,
                                                                                   self.link, None)
        # (the first echoes after the mode change may still be of the setpoint before it)
        why = foreign_offboard.foreign_after_stream(log.echoes(), t0 + 0.2, t1, (0.0, 0.0, 0.0),
                                                    await self._other_systems())
        n = sum(1 for e in log.echoes() if t0 + 0.2 <= e.t_s <= t1)
        rows.append(("px4: offboard echo", why if why is not None else
                     f"{n} setpoint echoes in {t1 - t0 - 0.2:.1f} s, all the app's idle setpoint", why is None))
        if why is not None:
            reasons.append(why)
            self._event("preflight", "refused: " + why, "error")

    def _pose_rows(self, frames) -> list:
        """The mocap pose on its own (:mod:`app.core.preflight_pose`) from the frames of the
        mocap second: a floor start level and at rest, and both starts z up and consistent with
        the configured cable."""
        if not frames:
            return []
        bare = not self.config.has_load
        newest = frames[-1]
        veh, load = newest.body(ROLE_VEHICLE), None if bare else newest.body(ROLE_LOAD)
        vpos = veh.pos_world_m if veh is not None and veh.tracked else None
        lpos = load.pos_world_m if load is not None and load.tracked else None
        out = []
        start = self.mission.start
        if veh is not None and veh.tracked:
            if start == Start.FLOOR:
                out.append(preflight_pose.level_row(veh.quat_wxyz))
            else:
                out.append(preflight_pose.up_axis_row(veh.quat_wxyz))
        if start == Start.FLOOR:
            for role, b in ((ROLE_VEHICLE, veh), (ROLE_LOAD, load)):
                if b is None or not b.tracked:
                    continue
                samples = []
                for fr in frames:
                    x = fr.body(role)
                    if x is not None and x.tracked:
                        samples.append((fr.capture_time_us * 1e-6, x.pos_world_m))
                out.append(preflight_pose.rest_row(role, samples))
        out += preflight_pose.placement_rows(start, self.mission.floor_z_m,
                                             None if bare else self.config.system.cable_length_m,
                                             self.config.cable_tolerance_frac, vpos, lpos)
        return out

    # ------------------------------------------------------------------ fly
    async def fly(self) -> FlightOutcome:
        """Fly the prepared mission to its end (or a failsafe) and return the outcome."""
        if self.report is None or not self.report.ok:
            why = "not prepared" if self.report is None else "; ".join(self.report.reasons)
            return FlightOutcome(False, 2, Phase.PREFLIGHT.value, f"refused before arming: {why}")
        import psutil

        rt = self.runtime
        sys.setswitchinterval(0.0005)  # a GIL-bound helper thread must not hold the tick for 5 ms
        proc = psutil.Process()
        cpu0, wall0 = proc.cpu_times(), time.monotonic()
        floop = FlightLoop(self._computer, self._link, self.recorder)
        # Everything built so far (modules, kernels, the mission's plan) lives until exit: keep the
        # collector from walking it again (a full collection stops the loop for tens of ms).
        frozen = freeze_startup_objects()
        gcp = GcPauses().install()
        self.loop = RealtimeLoop(floop, self.mocap, rt.rate_hz, recorder=self.recorder, tick_hook=rt.tick_hook,
                                 mocap_stats=self._mocap.stats, mocap_age_s=self._mocap.newest_age_s,
                                 resume_wait_max_s=0.03, resume_budget_s=0.92 * rt.stall_s,
                                 wake=self._mocap.wake if rt.tick_on_frame else None, gc_pauses=gcp,
                                 rt_priority=rt.rt_priority)
        self.supervisor = sup = Supervisor(SupervisorConfig(
            stall_s=rt.stall_s, stall_action=rt.stall_action, mocap_loss_s=rt.mocap_loss_s,
            heartbeat_loss_s=rt.heartbeat_loss_s, kill_confirm_s=rt.kill_confirm_s),
            self.loop, self.link, self.mocap, recorder=self.recorder, on_reason=self.on_reason)
        for name, t in zip(("armed", "mode", "landed", "attitude", "battery", "health", "status_text", "connection"),
                           self._link.tasks, strict=False):
            sup.watch(f"telemetry:{name}", t)
        self._event("flight", f"start: mission {self.mission.name}, {rt.rate_hz:g} Hz"
                    + (" (and on each mocap frame)" if rt.tick_on_frame else " (fixed grid)"))
        self.loop.start()
        if rt.rt_priority:
            self._real_time_priority(rt.rt_priority)
        st = asyncio.create_task(sup.run())
        self._tasks.append(st)
        # the status line (when asked for) and the link and mocap rates into the log (always)
        self._tasks.append(asyncio.create_task(self._status_task()))
        sup.watch("status", self._tasks[-1])
        for _ in range(self._pending_interrupts):
            sup.interrupt()
        max_s = rt.max_flight_s if rt.max_flight_s is not None else self.mission.track_duration_s + 180.0
        t_start = time.monotonic()
        t_start_ns = time.monotonic_ns()
        was_armed = False
        disarmed_since = None
        outcome = None
        taken = None
        stopped = None  # the app's own loop stopped longer than the vehicle's offboard timeout
        told: set[str] = set()  # what the operator was told once: the model check, the hand-over's figures
        last_iter_ns = time.monotonic_ns()
        while outcome is None:
            await asyncio.sleep(0.05)
            now_ns = time.monotonic_ns()
            # this coroutine itself did not run for that long: the whole process was stopped (SIGSTOP,
            # a frozen computer), MAVSDK's re-sending with it (a stall of the control loop alone is
            # the supervisor's, which keeps running and lands)
            paused_s, last_iter_ns = (now_ns - last_iter_ns) * 1e-9, now_ns
            self._tell_model_checks(told)
            self._tell_health(told)
            self._tell_log_problem(told, t_start_ns)
            self._tell_ride_through(t_start_ns)
            if self._mocap.conflict is not None and sup.took_over is None:
                # a second mocap publisher (or a replay) on the prefix: land on the frames taken
                sup._take_over(self._mocap.conflict, "land")
            if stopped is None and was_armed and paused_s >= 0.8 * rt.offboard_loss_timeout_s:
                stopped = (f"the app's process stopped for {paused_s:.2f} s at t = "
                           f"{(now_ns - t_start_ns) * 1e-9 - paused_s:.1f} s (stopped, or the computer froze): "
                           f"PX4's offboard-loss failsafe (COM_OF_LOSS_T {rt.offboard_loss_timeout_s:g} s) took the "
                           "vehicle meanwhile")
                self._event("flight", stopped, "error")
                if self.on_reason is not None:
                    self.on_reason(stopped)
            if taken is None and self._link.taken_over is not None:
                taken = f"at t = {time.monotonic() - t_start:.1f} s {self._link.taken_over}"
                if stopped is not None:
                    taken += " (after the app's own loop had stopped: PX4's offboard-loss failsafe)"
                self._event("flight", f"taken over {taken}; logging until disarmed", "error")
                if self.on_reason is not None:
                    self.on_reason(f"{taken}; logging until the vehicle is disarmed")
            if st.done():
                exc = st.exception() if not st.cancelled() else None
                self._event("supervisor", f"supervisor task ended: {exc!r}", "error")
                await self._link.do_action("land", f"supervisor task died: {exc!r}")
                outcome = (1, f"supervisor task died: {exc!r}")
                break
            s = self._link.status()
            cmd = floop.last_command
            phase = cmd.phase if cmd is not None else Phase.PREFLIGHT
            was_armed = was_armed or s.armed
            if phase == Phase.REFUSED:
                outcome = (2, f"refused before arming: {self._mocap.conflict or (cmd.reason if cmd else None)}")
            elif self._link.fatal is not None and not was_armed:
                outcome = (2, f"refused before arming: {self._link.fatal}")
            elif was_armed and not s.armed:
                disarmed_since = disarmed_since or time.monotonic()
                if time.monotonic() - disarmed_since > 0.5:
                    # DONE is also reached by landing after a failsafe: that is not a completion
                    done = (phase == Phase.DONE and sup.took_over is None and self._computer.machine.failsafe is None
                            and sup.link_lost_reason is None and taken is None
                            and self._computer.bounds_violation is None)
                    outcome = (0, "mission completed") if done else \
                        (1, stopped) if stopped is not None else \
                        (1, f"taken over {taken}") if taken is not None else (1, self._why_not(floop, sup))
            elif self._link.fatal is not None:
                outcome = (1, self._link.fatal)
            else:
                disarmed_since = None
            if outcome is None and taken is None and time.monotonic() - t_start > max_s:
                sup._take_over(f"flight time limit {max_s:g} s reached", "land")
                max_s += 60.0
            if outcome is None and sup.heartbeat_lost and time.monotonic() - (sup._lost_since_ns or 0) * 1e-9 > 10.0:
                outcome = (1, "autopilot link lost (the vehicle's own failsafe acts)")
        self.loop.stop()
        gcp.remove()
        cpu1, wall1 = proc.cpu_times(), time.monotonic()
        code, reason = outcome
        figures = dict(self.loop.figures())
        figures["rt_priority"] = dict(self.rt_status, **{"mocap-intake": self._mocap.rt_status}) if self.rt_status else "off"
        figures.update(self._link.setpoint_figures())
        ms = self._mocap.stats()
        figures.update({f"mocap_{k}": v for k, v in ms.__dict__.items() if isinstance(v, int)})
        figures.update(gcp.figures(), gc_frozen_objects=frozen)
        figures["cpu_pct"] = 100.0 * ((cpu1.user + cpu1.system) - (cpu0.user + cpu0.system)) / max(wall1 - wall0, 1e-9)
        figures["vision_sent"] = self._link.counters.vision_sent
        figures["identification"] = self._computer.identification_summary()["text"]
        if getattr(self.computer, "health", None) is not None:  # each bound next to its figure
            figures["bounds"] = self._computer.health.figures()
        figures["tracking_error_max_m"] = float(getattr(self.computer, "tracking_error_max_m", float("nan")))
        figures["max_tracking_error_bound_m"] = float(self._computer.config.max_tracking_error_m)
        figures["tracking_error_persist_s"] = float(self._computer.config.tracking_error_persist_s)
        if hasattr(self.computer, "inner_loop_summary"):
            figures["inner_loop"] = self._computer.inner_loop_summary()["text"]
        fails = tuple(t.reason for t in self._computer.machine.transitions
                      if t.to_phase in (Phase.HOLD, Phase.FAILSAFE_LAND)) + tuple(sup.reasons)
        last = floop.last_command
        out = FlightOutcome(code == 0, code, (last.phase.value if last else Phase.PREFLIGHT.value), reason, fails, figures)
        self._event("flight", f"end: exit {code}: {reason}", "info" if code == 0 else "error")
        if self.recorder is not None:
            self.recorder.telemetry(time.monotonic_ns(), "loop_summary", figures)
        return out

    def _log_problem(self) -> dict | None:
        """The flight log's disk failure, if the recorder can say (``storage_problem``)."""
        ask = getattr(self.recorder, "storage_problem", None)
        return ask() if ask is not None else None

    def _tell_log_problem(self, told: set, t_start_ns: int) -> None:
        """Say on the console at once when the flight log's disk fails (full, read-only, an I/O
        error): the recording stops, the flight goes on (a log is not worth a landing), and the
        summary at the end comes from the flight's own figures."""
        if "log" in told:
            return
        pb = self._log_problem()
        if pb is None:
            return
        told.add("log")
        when = max(int(pb.get("t_ns") or t_start_ns) - t_start_ns, 0) * 1e-9
        path = getattr(self.recorder, "path", None)
        text = (f"FLIGHT LOG STOPPED: {pb['kind']} at t = {when:.1f} s ({pb['error']})"
                + (f" in {path.parent}" if path else "")
                + ": the flight goes on unrecorded (Ctrl-C to land); the summary at the end comes from the flight's "
                  "own figures")
        if self.on_reason is not None:
            self.on_reason(text)
        else:
            LOG.error(text)

    def _tell_model_checks(self, told: set) -> None:
        """Say on the console, once each, what the first seconds of the flight measured against
        the configuration: the hover thrust (decided on the climb) and the cable length and load
        mass (at the hand-over), before the mission is flown on them, not only in the summary."""
        c = self._computer
        if self.on_reason is None or "hover" in told and ("ident" in told or not self.config.has_load) \
                and "inner" in told:
            return  # nothing (more) to tell: no work on this 20 Hz path
        inner = getattr(c, "inner", None)
        if "inner" not in told and (inner is None or inner.decided):
            told.add("inner")
            if inner is not None:
                self.on_reason(f"model check: {c.inner_loop_summary()['text']}")
        hv = c.hover_thrust_summary()
        if "hover" not in told and hv.get("checked"):
            told.add("hover")
            self.on_reason(f"model check: {hv['text']}")
        ident = getattr(c, "identification", None)
        if "ident" not in told and ident is not None:
            told.add("ident")
            off = [f"{name} {100.0 * (got / want - 1.0):+.0f} %" for name, got, want in
                   (("cable", ident.cable_length_m, ident.configured_cable_length_m),
                    ("load mass", ident.load_mass_kg, ident.configured_load_mass_kg))
                   if want > 0 and abs(got / want - 1.0) > 0.1]
            self.on_reason(f"hand-over: {ident.describe()}: flying the identified values"
                           + (f"; the configuration is off ({', '.join(off)}): correct [flight] cable_length_m / "
                              "load_mass_kg for the next flight" if off else ""))

    def _tell_health(self, told: set) -> None:
        """Say on the console each health event of the flight computer (a bound left, the
        watchdog's trip: :mod:`app.core.health`) as it happens; the flight log has them as
        events of kind ``health`` (the flight loop records them)."""
        hm = getattr(self.computer, "health", None)
        if hm is None or self.on_reason is None:
            return
        n = len(hm.history)
        seen = self._health_told
        if n > seen:
            self._health_told = n
            for _, text in hm.history[seen:n]:
                self.on_reason(text)

    #: the estimator's events that end a pose gap ridden through on the model (measured again,
    #: or lost past the limit): each is said on the console
    _RIDE_END = ("measured again", "beyond the ride-through limit", "prediction stopped")

    def _tell_ride_through(self, t_start_ns: int) -> None:
        """Say on the console each mocap pose gap the flight rode through on the model, when it
        ends (measured again: for how long, how far off the prediction was) or fails (past its
        limit: the failsafe follows), so the operator knows it happened."""
        ev = getattr(self.computer, "estimator_events", None)
        n = getattr(self, "_ride_told", 0)
        if self.on_reason is None or ev is None or len(ev) <= n:
            return
        self._ride_told = len(ev)
        for t_s, text in ev[n:]:
            if "pose predicted" in text and any(w in text for w in self._RIDE_END) \
                    or "pose prediction stopped" in text:
                self.on_reason(f"mocap gap at t = {t_s - t_start_ns * 1e-9:.1f} s: {text}")

    def _real_time_priority(self, priority: int) -> None:
        """The mocap -> setpoint path's threads SCHED_FIFO at ``priority`` (RuntimeConfig.rt_priority):
        the control loop (it asks itself when it starts), the MAVSDK sender, zenoh's delivering
        thread (:meth:`MocapIn.set_rt_priority`, on its next sample); the outcome is logged."""
        self._rt_loop.wait_started()
        sender = getattr(getattr(self.link, "_thread", None), "native_id", None)
        status = {"control-loop": self._rt_loop.rt_status,
                  "mavsdk-sender": request_fifo(priority, sender) if sender else "no thread"}
        self._mocap.set_rt_priority(priority)
        self.rt_status = status
        text = ("real-time priority: " + ", ".join(f"{k} {v}" for k, v in status.items())
                + f", mocap intake SCHED_FIFO {priority} asked (kernel throttle {rt_throttle()})")
        refused = any(v.startswith("refused") for v in status.values())
        self._event("scheduling", text, "warning" if refused else "info")
        if refused and self.on_reason is not None:
            self.on_reason(text + ": flying at normal priority")

    @staticmethod
    def _why_not(floop, sup) -> str:
        if sup.took_over is not None:
            return f"supervisor: {sup.took_over}"
        if sup.link_lost_reason is not None:
            return sup.link_lost_reason
        fs = floop.computer.machine.failsafe
        if fs is not None:
            return f"failsafe: {fs}"
        if floop.computer.bounds_violation:
            return f"bounds left: {floop.computer.bounds_violation}"
        cmd = floop.last_command
        return f"vehicle disarmed in phase {cmd.phase.value if cmd else 'preflight'}"

    async def _status_task(self) -> None:
        """Every ``1 / status_hz``: the operator's status line (``on_status``); every second:
        ``/telemetry/link`` (setpoint rate) and ``/telemetry/mocap`` (accepted frame rate and
        the newest frame's age) into the log, what the shipped Foxglove layout plots."""
        period = 1.0 / self.runtime.status_hz
        last_n, last_sp, last_t = self._mocap.stats().accepted, self._link.counters.setpoints_sent, time.monotonic()
        tel_n, tel_sp, tel_t = last_n, last_sp, last_t
        phase_now, phase_t0 = None, time.monotonic()
        while True:
            await asyncio.sleep(period)
            now = time.monotonic()
            n, sp = self._mocap.stats().accepted, self._link.counters.setpoints_sent
            if self.recorder is not None and now - tel_t >= 1.0:
                dtt, t_ns = now - tel_t, time.monotonic_ns()
                ms = self._mocap.stats()
                self.recorder.telemetry(t_ns, "link", {
                    "setpoints_sent": int(sp), "setpoint_rate_hz": (sp - tel_sp) / dtt,
                    "connected": bool(self._link.info.connected)})
                self.recorder.telemetry(t_ns, "mocap", {
                    "frames_accepted": int(n), "rate_hz": (n - tel_n) / dtt,
                    "age_ms": self._mocap.age_s(t_ns) * 1e3,
                    "frames_stale": int(ms.stale), "frames_duplicate": int(ms.duplicate),
                    "frames_out_of_order": int(ms.out_of_order)})
                tel_n, tel_sp, tel_t = n, sp, now
            if self.on_status is None:
                continue
            dt = max(now - last_t, 1e-9)
            cmd = self._rt_loop.flight_loop.last_command
            if cmd is not None and cmd.phase != phase_now:
                phase_now, phase_t0 = cmd.phase, now
            tel = cmd.telemetry if cmd is not None else {}
            ref, pos = tel.get("load_ref_m"), tel.get("load_pos_est_m")
            if ref is None and tel.get("vehicle_ref_m") is not None:  # a bare vehicle: its own error
                ref, pos = tel["vehicle_ref_m"], tel.get("vehicle_pos_est_m")
            err = float(np.linalg.norm(np.asarray(ref) - np.asarray(pos))) if ref is not None and pos is not None else math.nan
            i, s = self._link.info, self._link.status()
            link = "lost" if not i.connected else f"{'armed' if s.armed else 'disarmed'} {i.flight_mode} {i.landed_state}"
            line = StatusLine(t_s=time.monotonic_ns() * 1e-9, phase=cmd.phase.value if cmd else "preflight",
                              load_err_m=err, tension_n=float(tel.get("tension_est_n", math.nan)),
                              b_hat_n=float(tel.get("b_hat_n", math.nan)), setpoint_rate_hz=(sp - last_sp) / dt,
                              mocap_rate_hz=(n - last_n) / dt, mocap_age_ms=self._mocap.age_s(time.monotonic_ns()) * 1e3,
                              link=link, overruns=self._rt_loop.schedule.stats.misses if self._rt_loop.schedule else 0,
                              log=f"STOPPED: {pb['kind']}" if (pb := self._log_problem()) is not None else "",
                              phase_s=now - phase_t0, track_s=float(self.mission.track_duration_s))
            last_n, last_sp, last_t = n, sp, now
            self.on_status(line)

    # ------------------------------------------------------------------ operator
    def interrupt(self) -> str:
        """Ctrl-C: the first call asks for a controlled set-down and landing, the second for an
        immediate LAND. Returns what was done, for the operator."""
        if self.supervisor is None:
            self._pending_interrupts += 1
            return "interrupt before the flight started: nothing is armed"
        return self.supervisor.interrupt()

    def request_kill(self) -> str:
        """First step of the emergency kill: returns the one-time code that confirms it."""
        if self.supervisor is None:
            raise RuntimeError("request_kill: no flight running")
        return self.supervisor.request_kill()

    def confirm_kill(self, code: str) -> bool:
        """Kill the motors now if ``code`` is the pending one (the vehicle falls)."""
        return self.supervisor is not None and self.supervisor.confirm_kill(code)

    async def close(self) -> None:
        """Stop every task and thread, close MAVSDK and zenoh (idempotent)."""
        if self._closed:
            return
        self._closed = True
        if self.loop is not None:
            self.loop.stop()
        self._stop_jitter()
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            try:
                await t
            except BaseException:  # noqa: BLE001 - cancelled, or failed and already reported
                pass
        if self._echo_fast and self.link is not None:  # a pre-flight cut short: PX4's default echo rate back
            await asyncio.get_running_loop().run_in_executor(None, self._echoes.set_rate, self.link, None)
        self._echoes.stop()
        if self.link is not None:
            await self.link.close()
        if self.mocap is not None:
            self.mocap.close()
        if self.session is not None:
            try:
                self.session.close()
            except Exception as e:  # noqa: BLE001 - shutdown: the vehicle lock below must still be released
                LOG.debug("zenoh session close: %s", e)
        if self.vehicle_lock is not None:  # the last: the vehicle is free once nothing of this app talks to it
            self.vehicle_lock.release()


async def run(mission: MissionSpec, config: FlightConfig | None = None, *,
              mavlink_url: str = DEFAULT_MAVLINK_URL, zenoh: SessionSettings | None = None,
              prefix: str = DEFAULT_PREFIX, rate_hz: float | None = None, recorder: Recorder | None = None,
              on_status: Callable[[StatusLine], None] | None = None, runtime: RuntimeConfig | None = None,
              confirm: Callable[[PreflightReport], bool | Awaitable[bool]] | None = None,
              on_reason: Callable[[str], None] | None = None,
              handle_sigint: bool = True) -> FlightOutcome:
    """Prepare, ask ``confirm(report)`` (None: go on when the report is ok), fly, close.

    A failed pre-flight or a denied confirmation returns exit code 2 without arming.
    With ``handle_sigint`` SIGINT calls :meth:`FlightApp.interrupt` while flying."""
    app = FlightApp(mission, config, mavlink_url=mavlink_url, zenoh=zenoh, prefix=prefix, rate_hz=rate_hz,
                    recorder=recorder, on_status=on_status, on_reason=on_reason, runtime=runtime)
    aloop = asyncio.get_running_loop()
    installed = False
    try:
        report = await app.prepare()
        if not report.ok:
            return app.refused(report, "refused before arming: " + "; ".join(report.reasons))
        if confirm is not None:
            ok = confirm(report)
            if inspect.isawaitable(ok):
                ok = await ok
            if not ok:
                return app.refused(report, "refused before arming: the operator declined")
        if handle_sigint:
            try:
                aloop.add_signal_handler(signal.SIGINT, lambda: print(app.interrupt(), file=sys.stderr, flush=True))
                installed = True
            except (NotImplementedError, RuntimeError, ValueError):  # not the main thread
                pass
        return await app.fly()
    finally:
        if installed:
            aloop.remove_signal_handler(signal.SIGINT)
        await app.close()
