"""The operator's console during ``slung fly`` without repeated lines: an identical line (a
failsafe, a flapping heartbeat, a warning a module logs again and again) is printed once, then
counted, and shown again with its count once the quiet time has passed, and the counts still
owed at the end of the flight; the supervisor's lines are not printed twice (once through the
operator's channel, once bare through Python's last-resort logging handler); the flight log
keeps every event. And a normal landing is logged as info, not as a warning, and its repeats
(the flight computer asks again while it waits) at debug."""

from __future__ import annotations

import asyncio
import io
import logging
from types import SimpleNamespace

import pytest

from app.commands.fly import _Console, _counted
from app.plumbing.console import QuietRepeats


class _Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def test_quiet_repeats_prints_a_line_once_then_its_count():
    out, clk = [], _Clock()
    q = QuietRepeats(out.append, quiet_s=10.0, clock=clk)
    for _ in range(5):
        q("mocap lost")
        clk.t += 1.0
    q("another line")
    assert out == ["mocap lost", "another line"]
    clk.t = 12.0  # 12 s after the first showing: shown again with the 4 repeats it stood for
    q("mocap lost")
    assert out[-1] == "mocap lost (repeated 4 times in the 12 s since it was last shown)"
    q("mocap lost")
    q.flush()
    assert out[-1] == "mocap lost (repeated 1 time more)"
    q.flush()  # nothing more owed
    assert len(out) == 4
    assert q.suppressed == 5


def test_quiet_repeats_forgets_the_oldest_line_with_its_count():
    out, clk = [], _Clock()
    q = QuietRepeats(out.append, quiet_s=10.0, clock=clk, max_lines=2)
    q("a")
    q("a")
    q("b")
    q("c")  # "a" forgotten, its repeat told
    assert out == ["a", "b", "c", "a (repeated 1 time more)"]
    with pytest.raises(ValueError, match="quiet_s"):
        QuietRepeats(out.append, quiet_s=float("nan"))


class _Status:
    def __init__(self):
        self.ended = 0

    def end_line(self):
        self.ended += 1


class _Events:
    def __init__(self):
        self.events = []

    def event(self, t_ns, kind, text, severity="info"):
        self.events.append((kind, text, severity))


def test_a_flapping_heartbeat_is_one_console_line_each_way_and_every_event_in_the_log(capsys):
    from app.runtime.supervisor import Supervisor, SupervisorConfig

    machine = SimpleNamespace(failsafe=None, transitions=[])
    loop = SimpleNamespace(error=None, schedule=None, alive=True, last_tick_ns=None, abort=False,
                           flight_loop=SimpleNamespace(computer=SimpleNamespace(machine=machine)))
    info = SimpleNamespace(connected=True)
    link = SimpleNamespace(status=lambda: SimpleNamespace(armed=False), info=info)
    stream, rec = io.StringIO(), _Events()
    console = _Console(_Status(), stream=stream)
    console.capture_warnings()
    try:
        sup = Supervisor(SupervisorConfig(), loop, link, SimpleNamespace(age_s=lambda now: 0.0), recorder=rec,
                         on_reason=console, clock=lambda: 0)
        for _ in range(20):
            info.connected = False
            sup.check()  # lost: noted from the second check on
            sup.check()
            info.connected = True
            sup.check()  # back
        fs = "watchdog: load swing 21.3 deg > 10 deg bound for 0.5 s: hold 3 s, then land"
        machine.failsafe = fs
        sup.check()
    finally:
        console.close()
    lines = stream.getvalue().splitlines()
    lost = [ln for ln in lines if "heartbeat lost" in ln]
    back = [ln for ln in lines if "heartbeat back" in ln]
    assert lost[0].startswith("slung fly: autopilot heartbeat lost (MAVSDK timeout")
    assert len(lost) == 2 and lost[1].endswith("(repeated 19 times more)")       # once, then its count
    assert back == ["slung fly: autopilot heartbeat back", "slung fly: autopilot heartbeat back (repeated 19 times more)"]
    assert f"slung fly: flight computer failsafe: {fs}" in lines
    # the flight log keeps every one
    kinds = [t for k, t, s in rec.events if k == "supervisor"]
    assert sum("heartbeat lost" in t for t in kinds) == 20 and sum("heartbeat back" in t for t in kinds) == 20
    assert capsys.readouterr().err == ""  # nothing printed bare by logging's last-resort handler


def test_warnings_the_runtime_logs_reach_the_console_once_with_the_prefix(capsys):
    stream = io.StringIO()
    console = _Console(_Status(), stream=stream)
    console.capture_warnings()
    log = logging.getLogger("app.runtime.mocap_in")
    try:
        for _ in range(30):
            log.warning("mocap source changed: %s silent for %.3f s", "qtm-a", 0.25)
        logging.getLogger("app.runtime.realtime").info("an info line stays off the console")
    finally:
        console.close()
    assert stream.getvalue().splitlines() == [
        "slung fly: mocap source changed: qtm-a silent for 0.250 s",
        "slung fly: mocap source changed: qtm-a silent for 0.250 s (repeated 29 times more)"]
    assert capsys.readouterr().err == ""
    # closed: the handler is gone
    assert not [h for h in logging.getLogger("app").handlers if type(h).__name__ == "_Handler"]


def test_the_summarys_failsafes_are_listed_once_with_their_count():
    assert _counted(["a", "b", "a", "a"]) == [("a", 3), ("b", 1)]


def test_a_normal_landing_is_logged_as_info_and_its_repeats_at_debug():
    """The flight computer asks for LAND at the end of the mission and again every second while
    it waits for the touchdown: the first is an info event, the repeats debug, none a warning
    (an older version logged each as "warning LAND")."""
    from app.runtime.mavsdk_link import MavsdkLink, VehicleInfo

    t = {"ns": 0}
    rec = _Events()
    link = MavsdkLink("udpin://127.0.0.1:0", recorder=rec, clock=lambda: t["ns"])
    landed = []

    async def land():
        landed.append(t["ns"])

    link.action = SimpleNamespace(land=land)
    link.info = VehicleInfo(connected=True)

    async def fly():
        link._action_lock = asyncio.Lock()
        for k in range(4):
            t["ns"] = k * 1_000_000_000
            assert await link.do_action("land", "flight computer")

    asyncio.run(fly())
    assert len(landed) == 4
    actions = [(text, sev) for kind, text, sev in rec.events if kind == "action"]
    assert actions[0] == ("LAND (flight computer)", "info")
    assert actions[1:] == [("LAND asked again (flight computer)", "debug")] * 3
    assert not [e for e in rec.events if e[2] in ("warning", "error")], rec.events
