"""The figures of `slung benchmark bench` computed from known records (no timing asserted):
per frame, the first setpoint computed with it, matched to its arrival at the simulator."""

import math

import numpy as np
import pytest

from app.benchmarks.bench import flight_window_misses, jitter_p99_ms, latency_figures

MS = 1_000_000


def test_latency_is_measured_from_the_frames_send_to_the_first_setpoint_using_it():
    # frames 10, 11 sent by the sim at 100 ms and 105 ms, captured 6.5 ms before each
    tx_frame, tx_sent, tx_cap = [10, 11], [100 * MS, 105 * MS], [int(93.5 * MS), int(98.5 * MS)]
    # app ticks at 101, 102 (no new frame), 106 (frame 11), 110 (frame 11 again, stale)
    sent = [101 * MS, 102 * MS, 106 * MS, 110 * MS]
    used = [10, 10, 11, 11]
    fresh = [1, 0, 1, 0]
    # arrivals: a MAVSDK re-send at 100.5 (before the first send), then each setpoint 0.3 ms later
    rx = [int(100.5 * MS), int(101.3 * MS), int(102.3 * MS), int(106.3 * MS), int(110.3 * MS)]
    fig = latency_figures(sent, used, fresh, rx, tx_frame, tx_sent, tx_cap,
                          app_recv={10: int(100.4 * MS), 11: int(105.6 * MS)})
    assert fig["frames_matched"] == 2 and fig["frames_unmatched"] == 0
    lat = sorted([1.3, 1.3])
    assert fig["mocap_to_setpoint_p50_ms"] == pytest.approx(np.percentile(lat, 50), abs=1e-9)
    assert fig["mocap_to_setpoint_total_p99_ms"] == pytest.approx(1.3 + 6.5, abs=1e-9)
    assert fig["mocap_to_setpoint_max_ms"] == pytest.approx(1.3, abs=1e-9)
    # the three parts add up to the whole: 0.4 + 0.6 + 0.3 (frame 10), 0.6 + 0.4 + 0.3 (frame 11)
    assert fig["mavlink_out_p99_ms"] == pytest.approx(0.3, abs=1e-9)
    assert fig["mocap_in_p50_ms"] + fig["in_app_p50_ms"] + fig["mavlink_out_p50_ms"] == pytest.approx(1.3, abs=1e-9)


def test_a_setpoint_never_received_is_counted_not_matched_to_a_later_one():
    fig = latency_figures([100 * MS], [5], [1], [int(300 * MS)], [5], [99 * MS], [92 * MS])
    assert fig["frames_matched"] == 0 and fig["frames_unmatched"] == 1
    assert math.isnan(fig["mocap_to_setpoint_p99_ms"])


def test_simulator_misses_while_the_app_flew_count_only_the_flight_window():
    # the app sent setpoints from 1.0 s to 5.0 s: 1000 physics ticks of 4 ms
    sent = [1000 * MS, 3000 * MS, 5000 * MS]
    # misses: 3 at the start-up (one a re-anchoring booking 2), 2 in flight (one booking 3), 1 after
    at = [[100 * MS, 1], [200 * MS, 2], [1500 * MS, 1], [4200 * MS, 3], [5000 * MS, 1], [6000 * MS, 1]]
    fig = flight_window_misses({"misses_at_ns": at, "period_ms": 4.0}, sent)
    assert fig["deadline_misses_in_flight"] == 5  # 1 + 3 + 1 (at the last setpoint: inside)
    assert fig["deadline_miss_pct_in_flight"] == pytest.approx(100.0 * 5 / 1000, rel=1e-12)
    # a simulator without the record (older): no figure, not zero
    fig = flight_window_misses({"period_ms": 4.0}, sent)
    assert fig["deadline_misses_in_flight"] is None and math.isnan(fig["deadline_miss_pct_in_flight"])


def test_period_jitter_is_the_deviation_from_the_nominal_period():
    sent = np.cumsum([0] + [4 * MS] * 98 + [6 * MS])
    assert jitter_p99_ms(sent, 250.0) == pytest.approx(np.percentile([0.0] * 98 + [2.0], 99), abs=1e-9)


@pytest.mark.realtime
def test_cpu_meter_gives_each_named_thread_its_share():
    """A child process with a thread that names itself and burns CPU, and one that sleeps:
    the burner's share is most of a core, the sleeper's about nothing, both under their names."""
    import subprocess
    import sys
    import time

    from app.benchmarks.bench import CpuMeter

    code = ("import threading, time\n"
            "from app.plumbing.threadname import name_os_thread\n"
            "def burn():\n"
            "    name_os_thread('burner')\n"
            "    end = time.monotonic() + 3.0\n"
            "    while time.monotonic() < end: pass\n"
            "def sleep():\n"
            "    name_os_thread('sleeper')\n"
            "    time.sleep(3.0)\n"
            "ts = [threading.Thread(target=burn), threading.Thread(target=sleep)]\n"
            "[t.start() for t in ts]; [t.join() for t in ts]\n")
    proc = subprocess.Popen([sys.executable, "-c", code])
    try:
        meter = CpuMeter()
        meter.add("child", proc.pid)
        t_end = time.monotonic() + 2.5
        while time.monotonic() < t_end:
            meter.sample()
            time.sleep(0.1)
        threads = meter.thread_shares_pct()["child"]
        total = meter.shares_pct()["child"]
    finally:
        proc.kill()
        proc.wait(10)
    assert "burner" in threads and "sleeper" in threads, threads
    # on a loaded 2-core machine the burner gets at least a fifth of a core; the sleeper ~0
    assert threads["burner"] > 20.0, threads
    assert threads["sleeper"] < 2.0, threads
    assert sum(threads.values()) == pytest.approx(total, abs=15.0)
