"""The control loop's tick on the mocap frame (a woken DeadlineSchedule): the schedule's due
times exactly, on a simulated clock; then the real loop thread with a real FlightComputer on
frames through real zenoh: a frame starts its tick at its arrival, the loop keeps ticking at
its rate when the frames stop (the vehicle-lost failsafe runs), and a stalled tick still stops
the supervisor's ``last_tick_ns``."""

from __future__ import annotations

import itertools
import threading
import time

import numpy as np
import pytest
import zenoh

from app.core.flight import FlightComputer, VehicleStatus
from app.core.mission import mission_from_dict
from app.core.mocap_types import BodySample, MocapFrame
from app.core.phases import Action, Phase
from app.plumbing.deadline import DeadlineSchedule, WakeSignal
from app.runtime.loop import FlightLoop
from app.runtime.mocap_in import MocapIn, MocapInConfig
from app.runtime.realtime import RealtimeLoop
from mocap_bridge import codec
from mocap_bridge.keys import frame_key

pytestmark = pytest.mark.timeout(120)
MS = 1_000_000
_prefixes = itertools.count()


# ---------------------------------------------------------------------------- simulated clock
class _SimWake:
    """A WakeSignal on a simulated clock: ``wait`` advances the clock to the next frame's
    arrival (and sets the signal) when it comes within the timeout, else by the timeout."""

    def __init__(self, clock: dict, arrivals_ns: list[int]):
        self.clock, self.arrivals = clock, sorted(arrivals_ns)
        self.stamp_ns = None

    def _deliver(self, upto_ns: int) -> None:
        while self.arrivals and self.arrivals[0] <= upto_ns:
            t = self.arrivals.pop(0)
            if self.stamp_ns is None:
                self.stamp_ns = t

    def wait(self, timeout_s: float) -> bool:
        end = self.clock["now"] + int(round(timeout_s * 1e9))
        self._deliver(self.clock["now"])
        if self.stamp_ns is None and self.arrivals and self.arrivals[0] <= end:
            self.clock["now"] = self.arrivals[0]
            self._deliver(self.clock["now"])
        if self.stamp_ns is None:
            self.clock["now"] = end
        return self.stamp_ns is not None

    def clear(self) -> None:  # the consumer took the frames
        self._deliver(self.clock["now"])
        self.stamp_ns = None


def _run_sim(arrivals_ns, period_ns, n_ticks, work_ns=lambda k: 100_000):
    clock = {"now": 0}

    def sleep(dt_s):
        clock["now"] += int(round(dt_s * 1e9))

    wake = _SimWake(clock, arrivals_ns)
    sch = DeadlineSchedule(period_ns, clock=lambda: clock["now"], sleep=sleep, wake=wake)
    starts, woken = [], []
    for k in range(n_ticks):
        sch.wait()
        starts.append(clock["now"])
        woken.append(sch.woke_on_signal)
        wake.clear()
        clock["now"] += work_ns(k)
        sch.done()
    return sch, np.array(starts), np.array(woken)


def test_woken_schedule_starts_a_tick_at_each_frame_and_keeps_the_rate_without_frames():
    period = 4 * MS
    # 200 Hz frames, not aligned with the 4 ms grid, for 100 ms; then none
    arrivals = [1_300_000 + 5 * MS * i for i in range(20)]
    sch, starts, woken = _run_sim(arrivals, period, 80)
    for a in arrivals:  # every frame starts a tick at its arrival, not at the next grid point
        assert a in starts, a
    assert woken.sum() == len(arrivals) == sch.stats.woken
    gaps = np.diff(starts)
    assert gaps.max() <= period and gaps.min() >= period // 8
    # without frames: a tick every period exactly, on the fallback deadline
    after = starts[starts > arrivals[-1]]
    assert len(after) >= 40 and np.all(np.diff(after) == period)
    assert not woken[starts > arrivals[-1]].any()
    assert sch.stats.misses == 0 and all(late == 0 for late in sch.late_ns)


def test_woken_schedule_flood_guard_and_overrun_count():
    period = 4 * MS
    # frames every 0.1 ms: the ticks are at most one per min_gap (period / 8)
    sch, starts, _ = _run_sim([i * 100_000 for i in range(1, 400)], period, 60, work_ns=lambda k: 10_000)
    assert np.diff(starts).min() >= period // 8
    # a tick whose work passes its fallback deadline is an overrun; the next tick is due at once
    sch, starts, _ = _run_sim([], period, 10, work_ns=lambda k: 6 * MS if k == 3 else 100_000)
    assert sch.stats.misses == 1 and sch.stats.first_miss_ticks == [3]
    assert starts[4] - starts[3] == 6 * MS  # started when the overrun ended, not a period later
    with pytest.raises(ValueError, match="min_gap_ns"):
        DeadlineSchedule(period, wake=WakeSignal(), min_gap_ns=period + 1)


# ---------------------------------------------------------------------------- real threads
def _frame(k: int, capture_us: int) -> MocapFrame:
    return MocapFrame(k, capture_us, 0, (BodySample("vehicle", (0.0, 0.0, 2.0), (1.0, 0.0, 0.0, 0.0), 0.1, True),
                                         BodySample("load", (0.0, 0.0, 1.5), residual_mm=0.2, tracked=True)))


class _Link:
    """The vehicle side: armed and flying; records what the loop sends."""

    def __init__(self):
        self.setpoints: list[int] = []
        self.actions: list[tuple[int, Action]] = []

    def status(self) -> VehicleStatus:
        return VehicleStatus(armed=True, landed=False)

    def send_setpoint(self, t_ns, rate_sp_frd_rad_s, thrust_norm) -> None:
        self.setpoints.append(t_ns)

    def request_action(self, t_ns, action) -> None:
        self.actions.append((t_ns, action))


class _RecordingLoop(FlightLoop):
    """The real loop body; keeps per tick its time, the frames' receive times and the phase."""

    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        self.ticks: list[tuple[int, tuple[int, ...], Phase]] = []

    def tick(self, now_ns, frames=(), abort=False, capture_clock_offset_s=None, cause=None):
        cmd = super().tick(now_ns, frames, abort, capture_clock_offset_s, cause)
        self.ticks.append((now_ns, tuple(r.recv_ns for r in frames), cmd.phase))
        return cmd


@pytest.fixture
def mocap_loop(zenoh_pair):
    pub_s, sub_s = zenoh_pair
    prefix = f"tick{next(_prefixes)}"
    mi = MocapIn(sub_s, MocapInConfig(prefix=prefix))
    pub = pub_s.declare_publisher(frame_key(prefix), encoding=zenoh.Encoding(codec.ENCODING))
    k = itertools.count(1)

    def put() -> None:
        pub.put(codec.encode_frame(_frame(next(k), time.monotonic_ns() // 1000)))

    t_end = time.monotonic() + 10.0  # the route
    while mi.stats().accepted == 0 and time.monotonic() < t_end:
        put()
        time.sleep(0.02)
    assert mi.stats().accepted > 0
    mission = mission_from_dict({"start": "hanging", "reference": {"kind": "hold", "position_m": [0.0, 0.0, 1.5],
                                                                  "duration_s": 30.0}})
    link = _Link()
    floop = _RecordingLoop(FlightComputer(mission), link)
    rl = None

    def start(**kw) -> RealtimeLoop:
        nonlocal rl
        mi.drain()
        rl = RealtimeLoop(floop, mi, 250.0, mocap_age_s=mi.newest_age_s, wake=mi.wake, **kw).start()
        return rl

    try:
        yield mi, put, floop, link, start
    finally:
        if rl is not None:
            rl.stop()
        pub.undeclare()
        mi.close()


def _feed(put, duration_s: float, period_s: float = 0.005) -> None:
    t_next, t_end = time.monotonic(), time.monotonic() + duration_s
    while t_next < t_end:
        put()
        t_next += period_s
        time.sleep(max(t_next - time.monotonic(), 0.0))


def test_a_frame_starts_its_tick_at_arrival_and_without_frames_the_loop_ticks_at_its_rate_and_lands(mocap_loop):
    mi, put, floop, link, start = mocap_loop
    rl = start()
    _feed(put, 1.5)  # 200 Hz for 1.5 s: the vehicle hovers in SETTLE / the hold
    t_stop = time.monotonic_ns()
    n_frames = mi.stats().accepted
    time.sleep(1.2)  # no frames
    rl.stop()
    assert rl.error is None, rl.error
    ticks = list(floop.ticks)
    # every frame consumed once, at its own tick, soon after its arrival
    delays = np.array([(t - r) * 1e-6 for t, recvs, _ in ticks for r in recvs])
    assert delays.size >= 0.9 * 1.5 * 200 and np.all(delays >= 0.0)
    # on a fixed 4 ms grid a frame waits 0-4 ms (a quarter of them within 1 ms); on the
    # frame it is the wake-up only: most within 1 ms, even on a loaded machine
    assert np.mean(delays <= 1.0) >= 0.5, np.percentile(delays, [50, 90, 99])
    assert delays.max() < 250.0  # the supervisor's stall bound
    assert rl.schedule.stats.woken >= 0.8 * delays.size
    # without frames: the fallback deadline keeps the rate, and the failsafe runs on it
    after = np.array([t for t, _, _ in ticks if t > t_stop + 300 * MS])
    span_s = (after[-1] - after[0]) * 1e-9
    assert span_s > 0.5 and len(after) >= 0.7 * 250.0 * span_s, (len(after), span_s)
    assert not any(recvs for t, recvs, _ in ticks if t > t_stop + 300 * MS)
    lost = [t for t, _, ph in ticks if ph == Phase.FAILSAFE_LAND]
    assert lost, [ph for _, _, ph in ticks[-3:]]
    # on a tick without frames, the estimator's 0.1 s vehicle timeout after the last frame's
    # capture (a few ms before its receipt): after the feed ends, or earlier when a loaded
    # machine held the feeder back for longer than that
    last_recv = max(r for _, recvs, _ in ticks for r in recvs if r < lost[0])
    assert 90 * MS <= lost[0] - last_recv <= 600 * MS, (lost[0] - last_recv) * 1e-6
    assert all(ph in (Phase.FAILSAFE_LAND, Phase.DONE) for t, _, ph in ticks if t > t_stop + 700 * MS)
    assert any(a == Action.LAND for _, a in link.actions)
    assert len(link.setpoints) == len(ticks) and rl.figures()["tick_on_frame"] is True
    assert n_frames > 0


def test_a_stalled_tick_stops_last_tick_ns_while_frames_keep_coming(mocap_loop):
    mi, put, floop, link, start = mocap_loop
    stall = threading.Event()

    def hook(now_ns):
        if stall.is_set():
            stall.clear()
            time.sleep(0.4)

    rl = start(tick_hook=hook)
    _feed(put, 0.3)
    stall.set()
    seen = []
    feeder = threading.Thread(target=_feed, args=(put, 0.6), daemon=True)
    feeder.start()
    t_end = time.monotonic() + 0.6
    while time.monotonic() < t_end:
        if rl.last_tick_ns is not None:
            seen.append((time.monotonic_ns(), rl.last_tick_ns))
        time.sleep(0.002)
    feeder.join(5.0)
    rl.stop()
    assert rl.error is None
    # frames arrived throughout, yet the supervisor's view of the loop aged past its stall bound
    age_ms = max((now - last) * 1e-6 for now, last in seen)
    assert age_ms >= 300.0, age_ms
    assert rl.schedule.stats.misses >= 1  # the stalled tick overran its deadline
    # and the figures say which tick it was: on time, working 0.4 s
    at = rl.figures()["overruns_t_s_late_ms_work_ms"]
    assert any(work_ms >= 390.0 for _, _, work_ms in at), at


def _fifo_allowed() -> bool:
    from app.plumbing.rtsched import request_fifo

    out = []
    th = threading.Thread(target=lambda: out.append(request_fifo(1)))
    th.start()
    th.join()
    return out[0] == "SCHED_FIFO 1"


def test_rt_priority_puts_the_loop_and_the_mocap_intake_on_sched_fifo_and_a_refusal_is_reported(mocap_loop):
    """``rt_priority`` (``slung fly --rt-priority N``): the loop thread asks SCHED_FIFO N itself
    when it starts, zenoh's delivering thread on its next sample; the OS sees them so (not just
    a flag), the loop ticks on the frames as before, and a refused request is text, not fatal."""
    import os

    from app.plumbing.rtsched import request_fifo, thread_policy

    refused = request_fifo(7, tid=2 ** 22 + 4321)  # no such thread: the OS refuses
    assert refused.startswith("refused (") and "SCHED_FIFO" not in refused
    with pytest.raises(ValueError, match="0..99"):
        request_fifo(100)
    with pytest.raises(ValueError, match="rt_priority"):
        RealtimeLoop(None, None, 250.0, rt_priority=-1)
    if not _fifo_allowed():
        pytest.skip(f"SCHED_FIFO not permitted here (euid {os.geteuid()})")
    mi, put, floop, link, start = mocap_loop
    mi.set_rt_priority(9)
    rl = start(rt_priority=9)
    assert rl.wait_started(5.0)
    try:
        _feed(put, 0.5)
        assert rl.rt_status == "SCHED_FIFO 9"
        assert thread_policy(rl._thread.native_id) == "SCHED_FIFO 9"  # what the kernel says
        assert mi.rt_status == "SCHED_FIFO 9"
        assert thread_policy(threading.get_native_id()) == "SCHED_OTHER"  # the caller untouched
    finally:
        rl.stop()
        tids = list(mi._rt_threads)
        mi.set_rt_priority(0)
        for tid in tids:
            try:  # zenoh's threads outlive this test: back to normal priority
                os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
            except OSError:
                pass
    assert rl.error is None
    assert rl.figures()["rt_priority"] == "SCHED_FIFO 9"
    recvs = [r for _, rs, _ in floop.ticks for r in rs]
    assert len(recvs) >= 0.8 * 0.5 * 200  # the frames still reach their ticks


def test_woken_schedule_after_a_late_wake_up_one_miss_and_no_catch_up_burst():
    """The thread woke 15 ms late (preempted) with no frames: that tick is one miss and one late
    start; the next tick comes a period after it, not back to back for the deadlines slept
    through (three ticks without new data, each booked as a miss, on the grid)."""
    period = 4 * MS
    clock = {"now": 0}
    late_at = {5}

    def sleep(dt_s):
        clock["now"] += int(round(dt_s * 1e9))

    class _LateWake(_SimWake):
        def wait(self, timeout_s):
            r = super().wait(timeout_s)
            if len(starts) in late_at and not r:
                clock["now"] += 15 * MS  # the OS ran something else
                late_at.discard(len(starts))
            return r

    starts = []
    sch = DeadlineSchedule(period, clock=lambda: clock["now"], sleep=sleep, wake=_LateWake(clock, []))
    for _ in range(12):
        sch.wait()
        starts.append(clock["now"])
        clock["now"] += 100_000
        sch.done()
    gaps = np.diff(starts)
    assert gaps[4] == period + 15 * MS            # the late wake-up itself
    assert np.all(gaps[5:] == period), gaps        # then a period apart: no catch-up ticks
    assert sch.stats.misses == 1 and sch.stats.first_miss_ticks == [5]
    late_ms = np.asarray(sch.late_ns) * 1e-6
    assert late_ms[5] == pytest.approx(15.0) and np.count_nonzero(late_ms) == 1


@pytest.mark.parametrize("woken", [False, True])
def test_the_first_tick_is_due_after_the_schedules_set_up_not_before_it(monkeypatch, woken):
    """Writing the schedule's two 8 MB rings takes 5-15 ms: the first tick is due when the set-up
    is over, or every loop (the app's, the simulator's physics) would start with a late tick
    booked as an overrun."""
    import app.plumbing.deadline as dl

    clock = {"now": 0}

    class _SlowRing(dl.Int64Ring):
        def __init__(self, *a, **k):
            super().__init__(*a, **k)
            clock["now"] += 10 * MS  # the allocation's cost, on the schedule's clock

    monkeypatch.setattr(dl, "Int64Ring", _SlowRing)
    sch = DeadlineSchedule(4 * MS, clock=lambda: clock["now"], sleep=lambda s: None,
                           wake=_SimWake(clock, []) if woken else None, record_capacity=16)
    sch.wait()
    clock["now"] += 100_000
    sch.done()
    assert list(sch.late_ns) == [0] and sch.stats.misses == 0
