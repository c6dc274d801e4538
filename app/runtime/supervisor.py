"""Supervision of the running flight: the app watches itself and the vehicle fails safe.

MAVSDK re-sends the last setpoint at 20 Hz on its own thread, so PX4 never sees an offboard
loss when the app's control loop stalls: the vehicle would keep flying a stale command. The
:class:`Supervisor` (an asyncio task, ``period_s`` = 20 ms) therefore commands the autopilot
itself when

=================================  ==========================================  =============
condition                          threshold                                   action
=================================  ==========================================  =============
control loop stalled               no completed tick for ``stall_s``           stall_action
control loop thread died           its exception                               LAND
a supervised asyncio task died     its exception                               LAND
mocap lost                         no accepted frame for ``mocap_loss_s``      LAND
autopilot heartbeat lost           ``heartbeat_loss_s`` (MAVSDK's 3 s)         none possible:
                                                                               PX4's offboard
                                                                               loss failsafe
operator: Ctrl-C once              :meth:`interrupt`                           abort: the
                                                                               flight computer
                                                                               sets down, lands
operator: Ctrl-C twice             :meth:`interrupt`                           LAND
operator: kill + confirmation      :meth:`request_kill`, :meth:`confirm_kill`  KILL
=================================  ==========================================  =============

(the LAND and HOLD above are the autopilot's own modes, commanded through MAVSDK; they apply
only while the vehicle is armed). Once the supervisor has taken over, the flight computer is
also aborted, so its log shows the failsafe. A failsafe of the phase machine is flown by the
flight computer itself (HOLD / FAILSAFE_LAND in offboard); the supervisor logs and shows it,
each entry into HOLD or FAILSAFE_LAND with its reason (a health watchdog's HOLD, then its
landing: :mod:`app.core.health`).
Every action is recorded with its reason (``recorder.event``, kind ``supervisor``) and passed
to ``on_reason`` for the operator.
"""

from __future__ import annotations

import asyncio
import logging
import secrets
import time
from dataclasses import dataclass
from collections.abc import Callable

from app.core.phases import Phase

LOG = logging.getLogger("app.runtime.supervisor")
#: the phase machine's failsafe phases, each entry shown to the operator with its reason
_FAILSAFE_PHASES = frozenset({Phase.HOLD, Phase.FAILSAFE_LAND})


@dataclass(frozen=True)
class SupervisorConfig:
    stall_s: float = 0.25
    stall_action: str = "land"
    mocap_loss_s: float = 0.5
    heartbeat_loss_s: float = 3.0
    kill_confirm_s: float = 10.0
    period_s: float = 0.02


class Supervisor:
    """See the module docstring. ``loop``: :class:`~app.runtime.realtime.RealtimeLoop`;
    ``link``: :class:`~app.runtime.mavsdk_link.MavsdkLink` (``status()``, ``info``,
    ``do_action``, ``fatal``); ``mocap``: anything with ``age_s(now_ns)``."""

    def __init__(self, config: SupervisorConfig, loop, link, mocap, *, recorder=None,
                 on_reason: Callable[[str], None] | None = None, clock: Callable[[], int] = time.monotonic_ns):
        self.c = config
        self.loop = loop
        self.link = link
        self.mocap = mocap
        self.recorder = recorder
        self.on_reason = on_reason
        self._clock = clock
        self.tasks: list[tuple[str, asyncio.Task]] = []
        self.took_over: str | None = None      # the reason of the first takeover
        self.reasons: list[str] = []           # every supervisor action, in order
        self.heartbeat_lost = False
        self.link_lost_reason: str | None = None   # the first heartbeat loss, for the outcome
        self.interrupts = 0
        self._kill_code: str | None = None
        self._kill_until_ns = 0
        self._lost_since_ns: int | None = None
        self._seen_failsafe: str | None = None
        self._seen_transitions = 0
        self._aloop: asyncio.AbstractEventLoop | None = None

    def watch(self, name: str, task: asyncio.Task) -> None:
        """Supervise ``task``: if it ends with an exception, the vehicle lands."""
        self.tasks.append((name, task))

    # ------------------------------------------------------------------ operator (any thread)
    def interrupt(self) -> str:
        self.interrupts += 1
        if self.interrupts == 1:
            self.loop.abort = True
            msg = "operator interrupt: controlled set-down and landing (press Ctrl-C again for an immediate LAND)"
            self._note(msg, "warning")
            return msg
        msg = "operator interrupt (second): immediate LAND"
        self._threadsafe(self._take_over, msg, "land")
        return msg

    def request_kill(self) -> str:
        self._kill_code = secrets.token_hex(3)
        self._kill_until_ns = self._clock() + int(self.c.kill_confirm_s * 1e9)
        self._note(f"emergency kill requested: confirm with code {self._kill_code} within "
                   f"{self.c.kill_confirm_s:g} s", "warning")
        return self._kill_code

    def confirm_kill(self, code: str) -> bool:
        ok = (self._kill_code is not None and secrets.compare_digest(str(code), self._kill_code)
              and self._clock() <= self._kill_until_ns)
        if not ok:
            self._note("emergency kill NOT confirmed (wrong or expired code)", "warning")
            return False
        self._kill_code = None
        self._threadsafe(self._take_over, "emergency kill confirmed by the operator", "kill")
        return True

    def _threadsafe(self, fn, *args) -> None:
        aloop = self._aloop
        try:
            running = asyncio.get_running_loop()
        except RuntimeError:
            running = None
        if aloop is not None and running is not aloop:
            aloop.call_soon_threadsafe(fn, *args)
        else:
            fn(*args)

    # ------------------------------------------------------------------ the watch
    async def run(self) -> None:
        self._aloop = asyncio.get_running_loop()
        while True:
            self.check()
            await asyncio.sleep(self.c.period_s)

    def check(self) -> None:
        """One pass over the table of the module docstring."""
        now = self._clock()
        status = self.link.status()
        armed = status.armed
        lp = self.loop
        if lp.error is not None or (lp.schedule is not None and not lp.alive and lp.error is None and not lp._stop.is_set()):
            self._take_over(f"control loop died: {lp.error!r}", "land")
        elif lp.last_tick_ns is not None and armed:
            stalled_s = (now - lp.last_tick_ns) * 1e-9
            if stalled_s > self.c.stall_s:
                self._take_over(f"control loop stalled: no tick for {stalled_s:.3f} s (> {self.c.stall_s:g} s); "
                                "MAVSDK would keep re-sending the last setpoint", self.c.stall_action)
        for name, t in self.tasks:
            if t.done() and not t.cancelled() and t.exception() is not None:
                self._take_over(f"task {name} died: {t.exception()!r}", "land")
        if armed and lp.last_tick_ns is not None:
            age = self.mocap.age_s(now)
            if age > self.c.mocap_loss_s:
                self._take_over(f"mocap lost: no frame for {age:.3f} s (> {self.c.mocap_loss_s:g} s)", "land")
        connected = self.link.info.connected
        if not connected:
            if self._lost_since_ns is None:
                self._lost_since_ns = now
            elif not self.heartbeat_lost:  # MAVSDK already waited heartbeat_loss_s
                self.heartbeat_lost = True
                self.link_lost_reason = self.link_lost_reason or "autopilot link lost (the vehicle's own failsafe acted)"
                self._note(f"autopilot heartbeat lost (MAVSDK timeout {self.c.heartbeat_loss_s:g} s): the vehicle's "
                           "own offboard-loss failsafe (COM_OBL_RC_ACT) acts", "error")
        else:
            if self.heartbeat_lost:
                self._note("autopilot heartbeat back", "info")
            self._lost_since_ns = None
            self.heartbeat_lost = False
        machine = lp.flight_loop.computer.machine
        fs = machine.failsafe
        if fs is not None and fs != self._seen_failsafe:
            self._seen_failsafe = fs
            self._note(f"flight computer failsafe: {fs}", "warning")
        tr = machine.transitions
        if len(tr) > self._seen_transitions:
            # a failsafe after the first (a watchdog's HOLD that now lands, a hold timeout): shown too
            for t in tr[self._seen_transitions:]:
                if t.to_phase in _FAILSAFE_PHASES and t.reason != fs:
                    self._note(f"flight computer {t.to_phase.value}: {t.reason}", "warning")
            self._seen_transitions = len(tr)

    def _take_over(self, reason: str, action: str) -> None:
        if self.took_over is not None and action != "kill" and not reason.startswith("operator interrupt"):
            return
        first = self.took_over is None
        self.took_over = self.took_over or reason
        if not self.loop.abort:  # the flight computer's failsafe names the supervisor's reason
            self.loop.abort = f"supervisor: {reason}"
        self._note(f"{reason} -> {action.upper()}", "error")
        if self.link.status().armed or action == "kill" or first:
            asyncio.get_running_loop().create_task(self.link.do_action(action, f"supervisor: {reason}"))

    def _note(self, text: str, severity: str) -> None:
        self.reasons.append(text)
        # the operator is told through on_reason (once); a warning logged too would print twice
        if self.on_reason is None and severity != "info":
            LOG.warning(text)
        else:
            LOG.info(text)
        if self.recorder is not None:
            self.recorder.event(self._clock(), "supervisor", text, severity)
        if self.on_reason is not None:
            try:
                self.on_reason(text)
            except Exception:  # a display bug must not stop the supervision
                LOG.exception("on_reason failed")
