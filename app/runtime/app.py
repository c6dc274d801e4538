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
import math
from dataclasses import dataclass, field
from typing import Awaitable, Callable

from app.core.flight import FlightConfig
from app.core.mission import MissionSpec
from app.core.validation import check_number
from app.runtime.loop import Recorder
from mocap_bridge.keys import DEFAULT_PREFIX, validate_prefix
from mocap_bridge.zenoh_config import DEFAULT_ENDPOINT, ZenohSettings

#: The bench's and PX4 SITL's offboard link (the vehicle sends to this port).
DEFAULT_MAVLINK_URL = "udpin://0.0.0.0:14540"


@dataclass(frozen=True)
class RuntimeConfig:
    """Timing and safety settings of the runtime (validated; a bad value names its field).

    rate_hz: control rate [Hz], 100..500 (default 250).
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
        than this is a clock jump candidate (QTM restarted) [s].
    stale_s: frames whose capture time maps to more than this before their receipt are stale
        and dropped [s].
    vision_rate_hz: rate of the vision pose forwarded to PX4 [Hz] (>= 50).
    offboard_prestream_s: setpoints streamed before ``offboard.start()`` [s] (> 1).
    offboard_loss_timeout_s: COM_OF_LOSS_T set on the vehicle [s].
    offboard_loss_action: COM_OBL_RC_ACT wanted on the vehicle: 4 Land or 5 Hold (PX4 ships
        0 = Position, which needs a position estimate a mocap-only vehicle loses with mocap).
    set_params: set the two parameters above when they differ (False: refuse instead).
    kill_confirm_s: validity of a kill confirmation code [s].
    status_hz: rate of the ``on_status`` callback [Hz].
    connect_timeout_s: wait for the autopilot, its health and the first mocap frames [s].
    tick_hook: test hook called inside every tick with the tick time [ns] (None in flight):
        the end-to-end tests use it to stall the loop of the real app process.
    """

    rate_hz: float = 250.0
    stall_s: float = 0.25
    stall_action: str = "land"
    mocap_loss_s: float = 0.5
    heartbeat_loss_s: float = 3.0
    mocap_nominal_latency_s: float = 0.0
    offset_window_s: float = 2.0
    offset_jump_s: float = 0.05
    stale_s: float = 0.1
    vision_rate_hz: float = 50.0
    offboard_prestream_s: float = 1.2
    offboard_loss_timeout_s: float = 1.0
    offboard_loss_action: int = 4
    set_params: bool = True
    kill_confirm_s: float = 10.0
    status_hz: float = 5.0
    connect_timeout_s: float = 20.0
    tick_hook: Callable[[int], None] | None = None

    def __post_init__(self) -> None:
        check_number("RuntimeConfig.rate_hz", self.rate_hz, lo=100.0, hi=500.0, lo_open=False)
        for k in ("stall_s", "mocap_loss_s", "heartbeat_loss_s", "offset_window_s", "offset_jump_s", "stale_s",
                  "offboard_loss_timeout_s", "kill_confirm_s", "status_hz", "connect_timeout_s"):
            check_number(f"RuntimeConfig.{k}", getattr(self, k), lo=0.0)
        check_number("RuntimeConfig.mocap_nominal_latency_s", self.mocap_nominal_latency_s, lo=0.0, lo_open=False)
        check_number("RuntimeConfig.vision_rate_hz", self.vision_rate_hz, lo=50.0, hi=500.0, lo_open=False)
        check_number("RuntimeConfig.offboard_prestream_s", self.offboard_prestream_s, lo=1.0)
        if self.stall_action not in ("land", "hold"):
            raise ValueError(f"RuntimeConfig.stall_action must be 'land' or 'hold', got {self.stall_action!r}")
        if self.offboard_loss_action not in (4, 5):
            raise ValueError("RuntimeConfig.offboard_loss_action must be 4 (Land) or 5 (Hold), got "
                             f"{self.offboard_loss_action!r}: PX4's default 0 (Position) needs a position "
                             "estimate that a mocap-only vehicle does not have without mocap")


@dataclass(frozen=True)
class StatusLine:
    """What the operator's live status line shows (``on_status``, about ``status_hz``)."""

    t_s: float                    # flight clock [s]
    phase: str
    load_err_m: float             # |load - reference| [m] (NaN without a reference)
    tension_n: float              # estimated cable tension [N]
    b_hat_n: float                # thrust-disturbance estimate [N]
    setpoint_rate_hz: float       # setpoints handed to MAVSDK per second
    mocap_rate_hz: float          # accepted mocap frames per second
    mocap_age_ms: float           # age of the newest accepted frame [ms]
    link: str                     # e.g. "armed OFFBOARD in_air" / "lost"
    overruns: int                 # loop ticks that missed their deadline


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
    figures: loop timing (ticks, overruns, tick work p50/p99 [us], period jitter p99 [ms]),
    mocap counters, setpoints sent, CPU share of the process.
    """

    completed: bool
    exit_code: int
    final_phase: str
    reason: str
    failsafes: tuple[str, ...] = ()
    figures: dict = field(default_factory=dict)


class FlightApp:
    """See the module docstring. One instance flies one mission."""

    def __init__(self, mission: MissionSpec, config: FlightConfig | None = None, *,
                 mavlink_url: str = DEFAULT_MAVLINK_URL,
                 zenoh: ZenohSettings | None = None, prefix: str = DEFAULT_PREFIX,
                 rate_hz: float | None = None, recorder: Recorder | None = None,
                 on_status: Callable[[StatusLine], None] | None = None,
                 runtime: RuntimeConfig | None = None):
        self.mission = mission
        self.config = config or FlightConfig()
        self.mavlink_url = mavlink_url
        self.zenoh = zenoh or ZenohSettings(connect=(DEFAULT_ENDPOINT,))
        self.prefix = validate_prefix(prefix)
        rt = runtime or RuntimeConfig()
        if rate_hz is not None and rate_hz != rt.rate_hz:
            from dataclasses import replace
            rt = replace(rt, rate_hz=rate_hz)
        self.runtime = rt
        self.recorder = recorder
        self.on_status = on_status

    async def __aenter__(self) -> "FlightApp":
        return self

    async def __aexit__(self, *exc) -> None:
        await self.close()

    async def prepare(self) -> PreflightReport:
        """Open zenoh and MAVSDK, wait for the autopilot, its health and mocap of both bodies,
        read (and where allowed set and read back) COM_OF_LOSS_T and COM_OBL_RC_ACT, start the
        vision forwarding, and run the mission's pre-flight checks. Never arms."""
        raise NotImplementedError

    async def fly(self) -> FlightOutcome:
        """Fly the prepared mission to its end (or a failsafe) and return the outcome."""
        raise NotImplementedError

    def interrupt(self) -> str:
        """Ctrl-C: the first call asks for a controlled set-down and landing, the second for an
        immediate LAND. Returns what was done, for the operator."""
        raise NotImplementedError

    def request_kill(self) -> str:
        """First step of the emergency kill: returns the one-time code that confirms it."""
        raise NotImplementedError

    def confirm_kill(self, code: str) -> bool:
        """Kill the motors now if ``code`` is the pending one (the vehicle falls)."""
        raise NotImplementedError

    async def close(self) -> None:
        """Stop every task and thread, close MAVSDK and zenoh (idempotent)."""


async def run(mission: MissionSpec, config: FlightConfig | None = None, *,
              mavlink_url: str = DEFAULT_MAVLINK_URL, zenoh: ZenohSettings | None = None,
              prefix: str = DEFAULT_PREFIX, rate_hz: float | None = None, recorder: Recorder | None = None,
              on_status: Callable[[StatusLine], None] | None = None, runtime: RuntimeConfig | None = None,
              confirm: Callable[[PreflightReport], bool | Awaitable[bool]] | None = None,
              handle_sigint: bool = True) -> FlightOutcome:
    """Prepare, ask ``confirm(report)`` (None: go on when the report is ok), fly, close.

    A failed pre-flight or a denied confirmation returns exit code 2 without arming.
    With ``handle_sigint`` SIGINT calls :meth:`FlightApp.interrupt` while flying."""
    raise NotImplementedError
