"""The committed bench log tests/data/review_bench.mcap: a real-time flight of ``slung bench``
(``slung sim`` + ``slung bridge`` + ``slung fly``, real MAVSDK and zenoh), floor to floor, made by

    slung bench tests/data/review_bench.toml --log-dir /tmp/bench --fly-arg=--rate=100
    python tests/data/recompress.py /tmp/bench/bench-*/*_fly.mcap tests/data/review_bench.mcap

(recompress: the same records in zstd chunks, to keep it small). Its review summary against its
golden file (rewrite deliberately with SLUNG_REGENERATE_GOLDEN=1), every message against its
channel's schema, and its replay with a changed gain. That a real-time log replays identically
(every ``/tick`` carries the capture clock offset applied before its step and the abort input)
is tested on a log this version flies itself (tests/test_bench_e2e.py, the mission test): this
committed log was flown by an earlier version of the flight code, so its plain replay shows
where that version and this one differ, which is what replay is for, not a failure."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from app.flightlog import read_log
from app.flightlog import review as R
from app.flightlog.replay import replay
from helpers import assert_every_message_valid

DATA = Path(__file__).resolve().parents[1] / "tests" / "data"
LOG = DATA / "review_bench.mcap"
GOLDEN = DATA / "review_bench.summary.txt"
REGENERATE = os.environ.get("SLUNG_REGENERATE_GOLDEN") == "1"


@pytest.fixture(scope="module")
def log():
    return read_log(LOG)


def test_committed_bench_log_is_a_complete_real_time_flight(log):
    assert LOG.stat().st_size < 3_500_000
    assert not log.truncated
    assert log.metadata["slung"]["clock"]["log_time"] == "monotonic"
    phases = [r["phase"] for r in log["/phase"].records]
    for ph in ("takeoff", "liftoff", "track", "setdown", "land", "done"):
        assert ph in phases, phases
    ticks = log["/tick"].records
    # the replay's inputs are recorded on every tick; the runtime applied its offset at least once
    assert all("abort" in r and "capture_clock_offset_s" in r for r in ticks)
    offsets = [r["capture_clock_offset_s"] for r in ticks if r["capture_clock_offset_s"] is not None]
    assert offsets and not any(r["abort"] for r in ticks)


def test_bench_summary_matches_golden_file(log):
    text = R.format_summary(R.summarize(log)) + "\n"
    if REGENERATE:
        GOLDEN.write_text(text)
    assert GOLDEN.read_text() == text, "review summary changed; if deliberate, rerun with SLUNG_REGENERATE_GOLDEN=1"


def test_every_bench_message_valid_against_its_channel_schema(log):
    assert_every_message_valid(log)


def test_replay_with_a_changed_gain_differs_on_the_bench_log(log):
    res = replay(log, {"flight.k_b": 20.0})
    assert res.max_abs_diff() > 1e-6
