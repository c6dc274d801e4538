"""What started each tick, in the flight log and in the review: the control loop records with
every ``/tick`` whether a mocap frame started it, the fallback deadline (no frame within a
period) or the fixed-rate grid; ``slung review`` counts them and explains the loop's rate by
them (a loop on 200 Hz frames with a 250 Hz deadline runs at about 400 Hz, and says why);
logs from before the cause was recorded still read, explained from what they have."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
from conftest import assert_every_message_valid

from app.flightlog import FlightRecorder, flight_metadata, read_log
from app.flightlog import review as R
from app.plumbing.deadline import DeadlineSchedule, WakeSignal
from app.runtime.loop import FlightLoop
from app.runtime.realtime import RealtimeLoop

pytestmark = pytest.mark.timeout(600)


class _Mocap:
    def drain(self):
        return SimpleNamespace(frames=(), offset_s=None, clock_restarted=False, notes=())


class _Loop:
    def __init__(self):
        self.causes = []

    def tick(self, now, frames, abort, capture_clock_offset_s=None, cause=None):
        self.causes.append(cause)


@pytest.mark.parametrize("woken, on_signal, cause", [(True, True, "frame"), (True, False, "deadline"),
                                                     (False, False, "grid")])
def test_the_realtime_loop_tells_the_flight_loop_what_started_the_tick(woken, on_signal, cause):
    fl = _Loop()
    rl = RealtimeLoop(fl, _Mocap(), 250.0)
    rl.schedule = DeadlineSchedule(rl.period_ns, wake=WakeSignal() if woken else None)
    rl.schedule.woke_on_signal = on_signal
    rl._tick(1_000_000)
    assert fl.causes == [cause]


def test_the_flight_loop_hands_the_cause_to_the_recorder():
    from app.core.flight import VehicleStatus
    from app.core.phases import Action, Phase

    got = []

    class _Rec:
        def tick(self, *a, **k):
            got.append(k.get("cause"))

        def event(self, *a, **k):
            pass

    cmd = SimpleNamespace(phase=Phase.PREFLIGHT, reason="", telemetry={}, rate_sp_frd_rad_s=[0.0, 0.0, 0.0],
                          thrust_norm=0.0, action=Action.NONE)
    computer = SimpleNamespace(step=lambda *a: cmd, last_estimate=None,
                               estimator=SimpleNamespace(set_capture_clock_offset=lambda s: None))
    link = SimpleNamespace(status=lambda: VehicleStatus(armed=False, landed=True),
                           send_setpoint=lambda *a: None, request_action=lambda *a: None)
    loop = FlightLoop(computer, link, _Rec())
    loop.tick(1, (), cause="frame")
    loop.tick(2, ())
    assert got == ["frame", None]


class _CauseFromFrames:
    """A recorder in front of the flight recorder that records each tick as the woken real-time
    loop would: "frame" when the tick took a frame, "deadline" when none (simulated time itself
    runs on a fixed grid: see the next test)."""

    def __init__(self, rec):
        self.rec = rec

    def tick(self, t_ns, frames, *a, **k):
        k["cause"] = "frame" if frames else "deadline"
        self.rec.tick(t_ns, frames, *a, **k)

    def __getattr__(self, name):
        return getattr(self.rec, name)


def _fly(path, wrap=None, duration_s=2.0):
    from sim.scenarios.loader import load_scenario
    from sim.scenarios.runner import flight_config_for, run_scenario

    sc = load_scenario("hover")
    cfg = flight_config_for(sc)
    meta = flight_metadata(cfg, sc.mission, mission_source=sc.source, clock="simulated",
                           extra={"simulation": {"scenario": sc.name, "control_rate_hz": sc.control_rate_hz}})
    with FlightRecorder(path, meta, start_ns=0, yield_s=0.0, when_full="wait") as rec:
        run_scenario(sc, flight_config=cfg, duration_s=duration_s, recorder=wrap(rec) if wrap else rec)
    return read_log(path)


@pytest.fixture(scope="module")
def grid_log(tmp_path_factory):
    return _fly(tmp_path_factory.mktemp("cause") / "grid.mcap")


@pytest.fixture(scope="module")
def woken_log(tmp_path_factory):
    return _fly(tmp_path_factory.mktemp("cause") / "woken.mcap", _CauseFromFrames)


def test_a_simulated_flight_records_every_tick_on_the_grid_and_the_review_says_so(grid_log):
    tk = grid_log["/tick"]
    assert [r["cause"] for r in tk.records] == ["grid"] * len(tk)
    assert_every_message_valid(grid_log)
    li = R.summarize(grid_log)["link"]
    assert li["ticks_by_cause"] == {"frame": 0, "deadline": 0, "grid": len(tk), "unknown": 0}
    assert li["tick_cause_basis"] == "recorded with each tick, /tick cause"
    assert "on its fixed" in li["rate_explained"] and f"({len(tk)} ticks)" in li["rate_explained"]


def test_ticks_on_frames_and_on_the_deadline_are_counted_and_explain_the_rate(woken_log):
    tk = woken_log["/tick"]
    assert_every_message_valid(woken_log)
    n_frame = sum(1 for r in tk.records if r["frame_numbers"])
    n_deadline = len(tk) - n_frame
    assert [r["cause"] for r in tk.records] == ["frame" if r["frame_numbers"] else "deadline" for r in tk.records]
    assert n_frame > 0 and n_deadline > 0  # the hover scenario: mocap slower than the loop
    s = R.summarize(woken_log)
    li = s["link"]
    assert li["ticks_by_cause"] == {"frame": n_frame, "deadline": n_deadline, "grid": 0, "unknown": 0}
    span = (tk.t_ns[-1] - tk.t_ns[0]) * 1e-9
    assert li["tick_rate_by_cause_hz"]["frame"] == pytest.approx(n_frame / span)
    assert li["tick_rate_by_cause_hz"]["deadline"] == pytest.approx(n_deadline / span)
    text = R.format_summary(s)
    assert f"ticks by cause: frame {n_frame}, deadline {n_deadline}, grid 0" in text
    line = next(ln for ln in text.splitlines() if ln.startswith("  ticks: loop"))
    assert f"({n_frame} ticks, {n_frame / span:.1f} Hz" in line and f"({n_deadline} ticks" in line
    assert "on each mocap frame" in line and "deadline when no frame came" in line


def test_a_log_from_before_the_cause_was_recorded_is_explained_from_what_it_has():
    from pathlib import Path

    data = Path(__file__).resolve().parents[1] / "tests" / "data"
    bench = R.summarize(read_log(data / "review_bench.mcap"))["link"]  # real time, a fixed 100 Hz grid
    assert bench["ticks_by_cause"]["grid"] == 3557 and "older log" in bench["tick_cause_basis"]
    assert bench["rate_explained"].startswith("loop 100.0 Hz on its fixed 100 Hz grid")
    circle = R.summarize(read_log(data / "review_circle.mcap"))["link"]  # simulated time
    assert circle["ticks_by_cause"]["grid"] == 520 and "simulated time" in circle["tick_cause_basis"]


def test_an_older_woken_log_is_estimated_from_the_frames_each_tick_took(woken_log, tmp_path):
    """The same log with its causes taken out (as a log of an earlier version reads) and no
    loop summary: a tick that took a frame counts as a frame tick, and the review says it is an
    estimate."""
    import copy

    log = copy.copy(woken_log)
    log.channels = dict(woken_log.channels)
    tk = copy.copy(woken_log["/tick"])
    tk.records = [{k: v for k, v in r.items() if k != "cause"} for r in tk.records]
    log.channels["/tick"] = tk
    log.metadata = {"slung": {**woken_log.metadata["slung"], "clock": {"log_time": "monotonic"}}}
    li = R._tick_causes(log, {}, 100.0, {"rate_hz": 50.0}, None)
    n_frame = sum(1 for r in tk.records if r["frame_numbers"])
    assert li["ticks_by_cause"]["frame"] == n_frame and "estimated" in li["tick_cause_basis"]


@pytest.mark.parametrize("rate_cfg, overruns, says", [
    (100.0, None, "add up to more ticks than the configured rate"),
    (2000.0, 7, "fewer ticks than the configured rate, the loop fell behind (7 overruns)"),
    (250.0, None, "together about the configured rate")])
def test_the_rate_is_explained_against_the_configured_rate(woken_log, rate_cfg, overruns, says):
    """The hover flight's ticks (about 250 per second, on frames and on the deadline) against a
    configured rate below, above and at what the loop ran."""
    li = R._tick_causes(woken_log, {}, rate_cfg, {"rate_hz": 100.0}, True, overruns)
    assert li["tick_rate_hz"] == pytest.approx(250.0, rel=0.02)
    assert says in li["rate_explained"], li["rate_explained"]
    assert f"with {rate_cfg:g} Hz configured" in li["rate_explained"]
