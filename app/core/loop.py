"""The one loop body of the flight application, shared by the real-time runtime and the
simulated-time runner, so the two can never drift apart.

    frames that arrived since the last tick -> FlightComputer.step -> setpoint to the vehicle
    link -> action requests (arm / land / disarm / hold) -> the flight recorder

:class:`FlightLoop.tick` reads no clock and does no I/O of its own: the caller passes the tick
time ``now_ns`` (integer nanoseconds on the flight clock: ``time.monotonic_ns()`` in real time,
the simulated clock in simulated time) and the frames, the :class:`VehicleLink` sends (without
blocking) and the :class:`Recorder` queues (without blocking).

Actions are level-triggered in :class:`~app.core.flight.Command` (the phase machine asks for
ARM on every PREFLIGHT step until the vehicle reports armed); the loop forwards an action to
the link when it first appears and then at most once per ``action_retry_s`` while it is still
asked for, so a link never sees a request per tick.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol
from collections.abc import Sequence

import numpy as np

from app.core.flight import Command, FlightComputer, VehicleStatus
from slung_wire.mocap_types import MocapFrame
from app.core.phases import Action, Phase
from app.core.state_estimator import StateEstimate


@dataclass(frozen=True, slots=True)
class ReceivedFrame:
    """A mocap frame and the time the app received it [ns, flight clock]."""

    frame: MocapFrame
    recv_ns: int


class VehicleLink(Protocol):
    """The autopilot side as the loop body sees it. Every call returns at once."""

    def status(self) -> VehicleStatus:
        """The newest autopilot status (armed, landed, attitude)."""

    def send_setpoint(self, t_ns: int, rate_sp_frd_rad_s: np.ndarray, thrust_norm: float) -> None:
        """Send one body-rate (FRD, rad/s) + normalized-thrust [0, 1] setpoint."""

    def request_action(self, t_ns: int, action: Action) -> None:
        """Ask the autopilot for ``action``; the outcome is reported to the recorder as an event."""


class Recorder(Protocol):
    """The flight log as the loop body sees it. Every call queues and returns at once."""

    def tick(self, t_ns: int, frames: Sequence[ReceivedFrame], status: VehicleStatus, command: Command,
             estimate: StateEstimate | None, sent_ns: int, abort: bool = False,
             capture_clock_offset_s: float | None = None, cause: str | None = None) -> None:
        """One control tick: the frames it consumed, the status it read, what it commanded and
        the estimate it flew on; ``sent_ns`` the time the setpoint was handed to the link;
        ``abort`` the abort input it stepped with; ``capture_clock_offset_s`` the capture clock
        offset [s] it applied to the estimator before stepping (None: none this tick);
        ``cause`` what started the tick ("frame", "deadline", "grid"; None: not known)."""

    def event(self, t_ns: int, kind: str, text: str, severity: str = "info") -> None:
        """A phase change, failsafe, refused command, status text or operator input."""

    def telemetry(self, t_ns: int, kind: str, data: dict) -> None:
        """Vehicle telemetry, link and loop statistics (``kind`` names the channel)."""


@dataclass
class LoopCounters:
    ticks: int = 0
    frames: int = 0
    actions_sent: int = 0


class FlightLoop:
    """One tick of the flight application (module docstring)."""

    def __init__(self, computer: FlightComputer, link: VehicleLink, recorder: Recorder | None = None,
                 action_retry_s: float = 1.0):
        if not (math.isfinite(action_retry_s) and action_retry_s > 0.0):
            raise ValueError(f"FlightLoop.action_retry_s must be finite and > 0, got {action_retry_s!r}")
        self.computer = computer
        self.link = link
        self.recorder = recorder
        self.action_retry_ns = int(round(action_retry_s * 1e9))
        self.counters = LoopCounters()
        self.last_command: Command | None = None
        self._last_action = Action.NONE
        self._last_action_ns: int | None = None
        self._last_phase: Phase | None = None

    def tick(self, now_ns: int, frames: Sequence[ReceivedFrame] = (), abort: bool | str = False,
             capture_clock_offset_s: float | None = None, cause: str | None = None) -> Command:
        """One tick at ``now_ns``. ``capture_clock_offset_s`` (real time: the runtime's new
        estimate of the capture clock offset [s]) is applied to the estimator before the step
        and recorded with the tick, as is ``abort``, so a replay is exact by construction.
        ``cause`` (what started the tick: "frame", "deadline", "grid") is only recorded."""
        if capture_clock_offset_s is not None:
            self.computer.estimator.set_capture_clock_offset(capture_clock_offset_s)
        status = self.link.status()
        cmd = self.computer.step(now_ns * 1e-9, [r.frame for r in frames], status, abort)
        self.link.send_setpoint(now_ns, cmd.rate_sp_frd_rad_s, cmd.thrust_norm)
        self._forward_action(now_ns, cmd.action)
        c = self.counters
        c.ticks += 1
        c.frames += len(frames)
        if self.recorder is not None:
            if cmd.phase != self._last_phase:
                self.recorder.event(now_ns, "phase", f"{cmd.phase.value}: {cmd.reason}")
            hev = cmd.telemetry.get("health_events")
            if hev:  # the health watchdog's trips and bounds left (app.core.health)
                for _, text in hev:
                    self.recorder.event(now_ns, "health", text, "warning")
            self.recorder.tick(now_ns, frames, status, cmd, self.computer.last_estimate, now_ns,
                               abort=bool(abort), capture_clock_offset_s=capture_clock_offset_s, cause=cause)
        self._last_phase = cmd.phase
        self.last_command = cmd
        return cmd

    def _forward_action(self, now_ns: int, action: Action) -> None:
        if action == Action.NONE:
            self._last_action = Action.NONE
            return
        due = (action != self._last_action or self._last_action_ns is None
               or now_ns - self._last_action_ns >= self.action_retry_ns)
        if due:
            self.link.request_action(now_ns, action)
            self._last_action, self._last_action_ns = action, now_ns
            self.counters.actions_sent += 1
