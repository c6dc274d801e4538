"""Handing the vehicle to the app in OFFBOARD: one sequence for every vehicle link.

PX4 accepts OFFBOARD only while setpoints are arriving (it needs them for COM_OF_LOSS_T and
asks for a stream, not a single message), and an app should not arm a vehicle that will not
fly its setpoints. So every link (MAVSDK in real time, the PX4-like commander in simulated
time) runs the same sequence:

1. STREAMING: setpoints go out every tick from the first one; nothing else happens until the
   stream has lasted ``prestream_s`` (> 1 s, what PX4 v1.17 SITL accepts, with margin) without
   a gap longer than ``max_gap_s``.
2. REQUESTED: the link asks for OFFBOARD once (MAVSDK ``offboard.start()``, or
   MAV_CMD_DO_SET_MODE main mode 6); a refusal is reported with its reason and asked again
   after ``retry_s``.
3. ACTIVE: the autopilot reports OFFBOARD. An ARM the flight code asked for before this is
   held back (the phase machine keeps asking until armed) and released now if it was asked
   within the last ``retry_s``.
4. RELEASED: the app asked for LAND, HOLD or DISARM: the autopilot flies on its own and the
   sequence never asks for OFFBOARD again.
5. TAKEN_OVER: the autopilot left OFFBOARD, or was disarmed, without the app asking: a safety
   pilot's switch or kill switch, a ground station's command, or PX4's own failsafe (every action
   but arming releases first, so a disarm in the air while ACTIVE is never the app's). Someone
   else has the vehicle: the link
   stops its setpoints at once and sends no command for the rest of the flight
   (:attr:`OffboardSequencer.taken_over` says who and when); the flight is not completed.

Pure logic on the caller's clock (integer nanoseconds): no I/O, no clock, no threads. The
link calls :meth:`on_setpoint` for every setpoint it sends, :meth:`poll` once per tick with the
mode the autopilot reports, :meth:`request_arm` when the flight code asks to arm,
:meth:`on_offboard_result` with the answer to its request and :meth:`release` when it hands
control back; :meth:`pop_events` gives what happened, for the flight log.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import NamedTuple

from app.core.validation import check_number


class OffboardStage(str, Enum):
    STREAMING = "streaming"
    REQUESTED = "requested"
    ACTIVE = "active"
    RELEASED = "released"
    TAKEN_OVER = "taken_over"


@dataclass(frozen=True)
class OffboardConfig:
    """prestream_s: setpoint stream before OFFBOARD is asked [s] (PX4 needs it arriving, at
    least 1 s here); max_gap_s: a longer gap restarts the stream [s] (PX4: > 2 Hz);
    retry_s: wait before asking again after a refusal or an unanswered request, and how long
    a held-back ARM stays valid [s]."""

    prestream_s: float = 1.2
    max_gap_s: float = 0.5
    retry_s: float = 1.0

    def __post_init__(self) -> None:
        for k in ("prestream_s", "max_gap_s", "retry_s"):
            check_number(f"OffboardConfig.{k}", getattr(self, k), lo=0.0)


class SequencerOrders(NamedTuple):
    """What the link must do this tick: ask for OFFBOARD, send the held-back ARM."""

    request_offboard: bool
    arm: bool


@dataclass(frozen=True, slots=True)
class SequencerEvent:
    t_ns: int
    kind: str      # "offboard" (stage changes, refusals) or "arm" (held back / released)
    text: str
    severity: str = "info"


class OffboardSequencer:
    """See the module docstring."""

    def __init__(self, config: OffboardConfig | None = None):
        self.config = c = config or OffboardConfig()
        self._prestream_ns = round(c.prestream_s * 1e9)
        self._max_gap_ns = round(c.max_gap_s * 1e9)
        self._retry_ns = round(c.retry_s * 1e9)
        self.stage = OffboardStage.STREAMING
        self._stream_start_ns: int | None = None
        self._last_sp_ns: int | None = None
        self._requested_ns: int | None = None
        self._arm_wanted_ns: int | None = None
        self._in_offboard = False
        self._events: list[SequencerEvent] = []
        self.requests = 0
        #: why the app no longer commands the vehicle (None: it may), set on a takeover
        self.taken_over: str | None = None
        self._seen_armed = False  # armed seen while ACTIVE (a disarm then is a takeover)

    @property
    def active(self) -> bool:
        """The autopilot flies the app's setpoints (it reports OFFBOARD, and the app has not
        handed control back)."""
        return self.stage == OffboardStage.ACTIVE and self._in_offboard

    def stream_age_s(self, t_ns: int) -> float:
        return 0.0 if self._stream_start_ns is None else (t_ns - self._stream_start_ns) * 1e-9

    # ------------------------------------------------------------------ inputs
    def on_setpoint(self, t_ns: int) -> None:
        if self._last_sp_ns is None or t_ns - self._last_sp_ns > self._max_gap_ns:
            self._stream_start_ns = t_ns
        self._last_sp_ns = t_ns

    def request_arm(self, t_ns: int) -> bool:
        """The flight code asks to arm: True when the link may send it now; otherwise it is
        held back until OFFBOARD is active (and :meth:`poll` orders it then)."""
        if self.stage == OffboardStage.TAKEN_OVER:
            return False
        if self.active or self.stage == OffboardStage.RELEASED:
            self._arm_wanted_ns = None
            return True
        if self._arm_wanted_ns is None:
            self._say(t_ns, "arm", "arm held back until the autopilot is in offboard")
        self._arm_wanted_ns = t_ns
        return False

    def on_offboard_result(self, t_ns: int, accepted: bool, text: str | None = None) -> None:
        """The autopilot's answer to the OFFBOARD request (its reason when refused)."""
        if self.stage != OffboardStage.REQUESTED:
            return
        if accepted:
            self._say(t_ns, "offboard", "offboard accepted")
        else:
            self._say(t_ns, "offboard", f"offboard refused: {text or 'no reason given'}; retry in {self.config.retry_s:g} s",
                      "warning")
            self.stage = OffboardStage.STREAMING

    def release(self, t_ns: int, why: str) -> None:
        """The app hands control back to the autopilot (LAND, HOLD, DISARM asked)."""
        if self.stage not in (OffboardStage.RELEASED, OffboardStage.TAKEN_OVER):
            self.stage = OffboardStage.RELEASED
            self._arm_wanted_ns = None
            self._say(t_ns, "offboard", f"control handed to the autopilot: {why}")

    # ------------------------------------------------------------------ the tick
    def poll(self, t_ns: int, in_offboard: bool, mode: str = "", armed: bool | None = None,
             landed: bool = False) -> SequencerOrders:
        """Once per tick, with the mode the autopilot reports now (``mode``: its name, for the
        takeover's report), whether it is armed (None: not known) and landed."""
        was, self._in_offboard = self._in_offboard, bool(in_offboard)
        st = self.stage
        if st in (OffboardStage.RELEASED, OffboardStage.TAKEN_OVER):
            return SequencerOrders(False, False)
        if st == OffboardStage.ACTIVE:
            if armed is False and self._seen_armed and not landed:
                # disarmed in the air while the app flew it, the app having asked for nothing (every
                # action but arming releases first): the pilot's kill switch, or PX4's own. (On the
                # ground PX4 disarms by itself: COM_DISARM_PRFLT, COM_DISARM_LAND.)
                self.stage = OffboardStage.TAKEN_OVER
                self.taken_over = ("the vehicle was disarmed without the app asking (the safety pilot's kill "
                                   "switch, a ground station or PX4 itself): the app stopped commanding")
                self._say(t_ns, "takeover", self.taken_over, "error")
                return SequencerOrders(False, False)
            if armed:
                self._seen_armed = True
            if was and not in_offboard:
                # Left without the app asking: a person (safety pilot, ground station) or PX4's
                # failsafe has the vehicle. Never fought: no setpoint, no command from now on.
                self.stage = OffboardStage.TAKEN_OVER
                self.taken_over = (f"the autopilot left OFFBOARD for {mode or 'another mode'} without the app asking "
                                   "(the safety pilot, a ground station or PX4's failsafe): the app stopped commanding")
                self._say(t_ns, "takeover", self.taken_over, "error")
            return SequencerOrders(False, False)
        if in_offboard:
            self.stage = OffboardStage.ACTIVE
            self._say(t_ns, "offboard", f"autopilot in offboard after a {self.stream_age_s(t_ns):.2f} s setpoint stream")
            arm = False
            if self._arm_wanted_ns is not None:
                arm = t_ns - self._arm_wanted_ns <= self._retry_ns
                self._say(t_ns, "arm", "held-back arm sent" if arm else "held-back arm dropped: no longer asked for")
                self._arm_wanted_ns = None
            return SequencerOrders(False, arm)
        retry_due = self._requested_ns is None or t_ns - self._requested_ns >= self._retry_ns
        if st == OffboardStage.REQUESTED:
            if not retry_due:
                return SequencerOrders(False, False)
            self._say(t_ns, "offboard", f"autopilot not in offboard {self.config.retry_s:g} s after the request", "warning")
            self.stage = OffboardStage.STREAMING
        ready = (self._last_sp_ns is not None and self._stream_start_ns is not None
                 and t_ns - self._last_sp_ns <= self._max_gap_ns
                 and t_ns - self._stream_start_ns >= self._prestream_ns)
        if ready and retry_due:
            self.stage = OffboardStage.REQUESTED
            self._requested_ns = t_ns
            self.requests += 1
            return SequencerOrders(True, False)
        return SequencerOrders(False, False)

    def pop_events(self) -> list[SequencerEvent]:
        out, self._events = self._events, []
        return out

    def _say(self, t_ns: int, kind: str, text: str, severity: str = "info") -> None:
        self._events.append(SequencerEvent(t_ns, kind, text, severity))
