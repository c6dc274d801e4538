"""What a long soak needs, without flying one: the flight-duration limits (a real-time flight up
to 1 h, a run in simulated time up to 900 s), the soak's simulated supply as its ``[battery]``
(the pre-flight endurance check runs and passes for a stated reason), and per-tick records that
do not grow with the ticks (a fixed ring instead of lists)."""

from __future__ import annotations

import time
import tomllib
import tracemalloc

import numpy as np
import pytest
from helpers import run_cli

from app.benchmarks.soak import MINUTES_MAX, scenario_text
from app.plumbing.deadline import DeadlineSchedule
from app.plumbing.stats import Int64Ring
from sim.px4.mavlink_endpoint import SetpointRxLog
from sim.scenarios.loader import MAX_FLIGHT_DURATION_S, MAX_SIM_DURATION_S, scenario_from_dict
from sim.scenarios.mission_check import mission_problems
from sim.scenarios.runner import check_flyable, flight_config_for

pytestmark = pytest.mark.timeout(120)


def _soak(minutes: float, **edit):
    data = tomllib.loads(scenario_text(minutes))
    for k, v in edit.items():
        sec, key = k.split("__")
        if v is None:
            data[sec].pop(key)
        else:
            data[sec][key] = v
    return scenario_from_dict(data, name="soak")


# ---------------------------------------------------------------------------- duration limits
@pytest.mark.parametrize("minutes", [0.5, 30.0, MINUTES_MAX])
def test_soak_mission_loads_and_passes_the_battery_check_on_the_stated_supply(minutes):
    sc = _soak(minutes)
    assert sc.mission.track_duration_s == pytest.approx(minutes * 60.0)
    assert sc.sim.disturbance.battery_sag_v_per_s == 0.0  # the supply does not sag
    text = scenario_text(minutes)
    assert "simulated supply" in text and "[battery]" in text  # the reason is written in the file
    assert mission_problems(sc, flight_config_for(sc)) == []
    # the capacity is the reason the check passes: the default 5100 mAh pack refuses 30 min and more
    plain = _soak(minutes, battery__capacity_mah=None)
    probs = mission_problems(plain, flight_config_for(plain))
    if minutes >= 30.0:
        assert len(probs) == 1 and "exceeds the battery" in probs[0] and "5100 mAh" in probs[0], probs
    # the supply covers the hold with the reserve and the stated margin, and not wildly more
    thrust_n = (1.442 + 0.144) * 9.81
    need_s = minutes * 60.0 + 600.0
    assert sc.battery.endurance_s(1.2 * thrust_n) >= need_s
    assert sc.battery.endurance_s(1.2 * thrust_n) < need_s + 120.0


def test_loader_refuses_a_flight_over_one_hour_naming_the_limit():
    assert MAX_FLIGHT_DURATION_S == 3600.0 and MAX_SIM_DURATION_S == 900.0
    data = tomllib.loads(scenario_text(30.0))
    data["mission"]["reference"]["duration_s"] = 3601.0
    with pytest.raises(ValueError, match=r"tracking phase lasts 3601 s, more than the longest flight \(3600 s, 1 h\)"):
        scenario_from_dict(data)
    data["mission"]["reference"]["duration_s"] = 3600.0
    assert scenario_from_dict(data).mission.track_duration_s == 3600.0
    data["scenario"]["duration_s"] = 3700.0
    with pytest.raises(ValueError, match=r"scenario.duration_s must be <= 3600 s"):
        scenario_from_dict(data)


def test_simulated_time_refuses_more_than_900_s_naming_its_limit():
    check_flyable(_soak(15.0))  # 900 s: the simulated-time limit itself
    with pytest.raises(ValueError, match=r"tracking phase lasts 1800 s, more than the longest run in simulated "
                                         r"time \(900 s: the runner keeps per-step records"):
        check_flyable(_soak(30.0))
    from sim.scenarios.runner import run_scenario

    with pytest.raises(ValueError, match=r"duration_s = 901 s is more than the longest run in simulated time"):
        run_scenario(_soak(1.0), duration_s=901.0)


@pytest.mark.parametrize("minutes", ["0.4", "60.5", "nan"])
def test_soak_minutes_out_of_range_is_one_line_exit_2(minutes):
    r = run_cli("soak", "--minutes", minutes, timeout_s=60)
    assert r.returncode == 2, (r.stdout[-500:], r.stderr[-1500:])
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "--minutes" in lines[0] and "[0.5, 60]" in lines[0], r.stderr
    assert "Traceback" not in r.stderr


# ---------------------------------------------------------------------------- bounded records
def test_int64_ring_keeps_the_newest_in_order():
    r = Int64Ring(5)
    assert len(r) == 0 and np.asarray(r).size == 0
    for v in range(3):
        r.append(v)
    assert list(r) == [0, 1, 2] and r.total == 3
    for v in range(3, 12):
        r.append(v)
    assert list(r) == [7, 8, 9, 10, 11] and len(r) == 5 and r.total == 12
    assert np.asarray(r, dtype=float).tolist() == [7.0, 8.0, 9.0, 10.0, 11.0]
    a = r.values()
    a[0] = -1  # a copy: the ring is not changed through it
    assert list(r)[0] == 7
    for bad in (0, -1, 2.5, True):
        with pytest.raises(ValueError, match="capacity"):
            Int64Ring(bad)


def _traced_growth(setup, step, n: int) -> int:
    """Bytes still allocated after ``n`` calls of ``step(obj, i)`` on ``setup()``'s object."""
    tracemalloc.start()
    try:
        obj = setup()
        step(obj, 0)
        base = tracemalloc.get_traced_memory()[0]
        for i in range(1, n):
            step(obj, i)
        return tracemalloc.get_traced_memory()[0] - base
    finally:
        tracemalloc.stop()


def test_deadline_schedule_records_do_not_grow_with_the_ticks():
    """50 000 ticks on a simulated clock: the lateness and work records keep their size (the
    former lists of ints grew 36 bytes a tick each, 65 MB/h at 250 Hz), and the figures over
    the kept ticks are right."""
    clock = {"now": 0}

    def sleep(dt_s):
        clock["now"] += int(round(dt_s * 1e9))

    def setup():
        return DeadlineSchedule(4_000_000, clock=lambda: clock["now"], sleep=sleep, spin_ns=0, record_capacity=1 << 16)

    def step(sch, i):
        sch.wait()
        clock["now"] += 1000 + i % 7  # 1-1.006 us of work
        sch.done()

    growth = _traced_growth(setup, step, 50_000)
    assert growth < 32_000, growth  # a list would have grown by 3.6 MB


def test_ring_of_the_schedule_gives_the_right_figures():
    clock = {"now": 0}
    sch = DeadlineSchedule(4_000_000, clock=lambda: clock["now"], sleep=lambda s: clock.__setitem__(
        "now", clock["now"] + int(round(s * 1e9))), spin_ns=0, record_capacity=100)
    for i in range(250):
        sch.wait()
        clock["now"] += 2000 * (i + 1)
        sch.done()
    work = np.asarray(sch.work_ns)
    assert work.tolist() == [2000 * (i + 1) for i in range(150, 250)]  # the newest 100 ticks, oldest first
    assert sch.stats.ticks == 250 and sch.work_ns.total == 250 and sch.late_ns.total == 250


def test_setpoint_rx_log_keeps_the_newest_without_growing():
    growth = _traced_growth(lambda: SetpointRxLog(maxlen=1000), lambda log, i: log.add(10**12 + i), 20_000)
    assert growth < 16_000, growth  # the former deque grew 40 bytes a setpoint up to its maxlen
    log = SetpointRxLog(maxlen=1000)
    for i in range(2500):
        log.add(i * 4_000_000)
    t = log.times_ns()
    assert t.dtype == np.int64 and t.size == 1000 and t[0] == 1500 * 4_000_000 and t[-1] == 2499 * 4_000_000


def test_a_constant_reference_is_checked_once_with_the_same_result():
    """An hour-long hold is checked as fast as a short one (one sample: the reference says it
    is constant), with the same law scales and lines as the full grid."""
    import time

    from app.core.reference import HoldReference, sample_times
    from sim.scenarios.mission_check import check_mission, preflight_report

    assert sample_times(HoldReference([0.0, 0.0, 1.0]), 3600.0, 0.02) == [0.0]
    assert len(sample_times(object(), 1.0, 0.02)) == 51  # others: the grid, both ends included
    sc_long = _soak(MINUTES_MAX)
    cfg = flight_config_for(sc_long)
    t0 = time.perf_counter()
    pre_long = preflight_report(sc_long.mission, cfg)
    assert time.perf_counter() - t0 < 10.0  # the grid took about 2 min for an hour
    sc = _soak(0.5)
    fast, fast_lines = preflight_report(sc.mission, cfg), check_mission(sc, cfg).lines
    HoldReference.constant = False
    try:
        grid, grid_lines = preflight_report(sc.mission, cfg), check_mission(sc, cfg).lines
    finally:
        HoldReference.constant = True
    assert fast[0] == grid[0] == pre_long[0] == []
    assert (fast[1].length_m, fast[1].time_s) == (grid[1].length_m, grid[1].time_s) == (pre_long[1].length_m,
                                                                                       pre_long[1].time_s)
    assert fast_lines == grid_lines


def test_memory_figures_tell_a_leak_from_a_flat_run_with_its_trace():
    from app.benchmarks.soak import RSS_ALLOWANCE_MB, RSS_SLOPE_MB_H, memory_figures

    t1 = 1800.0  # a 30-minute hold sampled every 2 s
    flat = [(t, 150.0 + (0.5 if t > 300.0 else 0.0)) for t in np.arange(0.0, t1 + 1e-9, 2.0)]  # one arena step
    leak = [(t, 150.0 + 20.0 * t / 3600.0) for t in np.arange(0.0, t1 + 1e-9, 2.0)]  # 20 MB/h
    f, m = memory_figures(flat, 0.0, t1), memory_figures(leak, 0.0, t1)
    assert f["passed"] and f["growth_mb"] < 1.0
    assert not m["passed"] and m["slope_mb_h"] == pytest.approx(20.0, rel=1e-6)
    assert m["bound_mb"] == pytest.approx(RSS_SLOPE_MB_H * m["window_s"] / 3600.0 + RSS_ALLOWANCE_MB)
    warm = max(10.0, 0.2 * t1)
    assert m["trace"][0][0] >= warm and m["trace"][-1][0] == t1 and len(m["trace"]) == m["samples"]


def test_flight_recorder_memory_per_chunk_stays_small_and_the_log_reads_back(tmp_path):
    """The MCAP writer keeps each chunk's index until close: the stock writer's objects, with
    message indexes, took 1.2 kB a chunk (16 MB/h at the 4 chunks/s of a hold); FastWriter keeps
    each as its record's bytes (app.flightlog.fast_mcap), message indexes included, which the
    Foxglove app needs; the log still reads back whole, through the project's reader and mcap's
    indexed reader."""
    from mcap.reader import make_reader

    from app.flightlog import FlightRecorder, flight_metadata, read_log

    path = tmp_path / "chunks.mcap"
    n = 3000
    rec = FlightRecorder(path, flight_metadata(None, None), chunk_size_bytes=2048, chunk_max_age_s=1e-3,
                         start_ns=0, when_full="wait", yield_s=0.0)
    tracemalloc.start()
    try:
        for i in range(n):
            t = (i + 1) * 4_000_000
            for k in ("loop", "mocap_clock", "link", "battery", "estimator", "identification", "sequencer", "rate"):
                rec.telemetry(t, k, {"ticks": i, "x": 0.25 * i})
            rec.event(t, "note", f"message {i}")
            if i == 499:
                while rec.stats()["queue_depth"]:
                    time.sleep(0.01)
                base = tracemalloc.get_traced_memory()[0]
        while rec.stats()["queue_depth"]:
            time.sleep(0.01)
        grown = tracemalloc.get_traced_memory()[0] - base
    finally:
        tracemalloc.stop()
        rec.close()
    log = read_log(path)
    assert not log.truncated and len(log.channels["/telemetry/loop"].records) == n
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        total = len(reader.get_summary().chunk_indexes)
        loop = [m for _, ch, m in reader.iter_messages(topics=["/telemetry/loop"])]
    assert len(loop) == n
    chunks = total * (n - 500) / n  # the chunks written after the baseline (they are even)
    assert chunks > 500, total
    assert grown / chunks < 600.0, (grown, chunks)  # the stock writer's objects: about 1 kB for 9 channels


def test_soak_timing_is_on_tick_gaps_and_catches_a_degrading_loop():
    """timing_figures: gaps between ticks per window (uneven by design when ticking on frames),
    late ticks over 1.5 periods, and the trend of the gap p99 over the hold."""
    import numpy as np

    from app.benchmarks.soak import timing_figures

    period = 0.004
    # 200 Hz frames plus 250 Hz deadline ticks for 8 minutes: gaps of 1 to 4 ms, none late
    frames = np.arange(0, 480.0, 0.005)
    steady = np.unique(np.concatenate([frames, np.arange(0, 480.0, period)]))
    t_ns = (steady * 1e9).astype(np.int64)
    ok = timing_figures(t_ns, int(t_ns[0]), int(t_ns[-1]), period)
    assert ok["passed"] and len(ok["windows"]) == 8 and ok["window_s"] == 60.0
    assert all(w["late_ticks"] == 0 and w["gap_max_ms"] <= 4.0 + 1e-6 for w in ok["windows"])
    assert abs(ok["p99_growth_ms"]) < 0.1
    # the same loop getting slower: from minute 4 on, every 20th gap stretches by 3 ms more a minute
    slow = steady.copy()
    for k in range(4, 8):
        m = (slow >= 60.0 * k) & (slow < 60.0 * (k + 1))
        idx = np.flatnonzero(m)[::20]
        extra = np.zeros_like(slow)
        extra[idx] = 0.003 * (k - 3)
        slow = slow + np.cumsum(extra)
    t2 = (slow * 1e9).astype(np.int64)
    bad = timing_figures(t2, int(t2[0]), int(t2[-1]), period)
    assert not bad["passed"] and bad["p99_growth_ms"] > 1.0
    assert bad["windows"][-1]["late_ticks"] > 0 and bad["windows"][0]["late_ticks"] == 0


def test_soak_report_lines_state_each_figure_and_the_verdict():
    from app.benchmarks.soak import report_lines

    res = {"passed": False, "app_exit_code": 1, "sim_deadline_miss_pct": 0.25,
           "memory": {"app": {"rss_start_mb": 100.0, "rss_end_mb": 101.5, "slope_mb_h": 3.0, "growth_mb": 1.5,
                              "bound_mb": 2.5, "passed": True},
                      "bridge": {"note": "too few samples after warm-up", "passed": False}},
           "timing": {"windows": [{"t_s": 0.0, "gap_p50_ms": 4.0, "gap_p99_ms": 4.5, "gap_max_ms": 9.0,
                                   "late_ticks_per_min": 0.5}],
                      "p99_trend_ms_per_min": 0.01, "p99_growth_ms": 0.02, "passed": True},
           "log": {"size_mb": 30.0, "duration_s": 120.0, "write_rate_mb_h": 900.0, "write_rate_kb_s": 250.0,
                   "complete": True}}
    lines = report_lines(res)
    assert lines[0].startswith("slung soak: app    RSS 100.0 -> 101.5 MB") and lines[0].endswith("(bound 2.50) ok")
    assert lines[1] == "slung soak: bridge too few samples after warm-up"
    assert "tick gap p50 4.000 ms, p99 4.500 ms" in lines[2]
    assert "growth over the hold +0.020 ms" in lines[3] and "complete" in lines[4]
    assert lines[-1] == "slung soak: FAIL (app exit 1; the simulator missed 0.25 % of its deadlines)"
