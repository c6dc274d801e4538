"""Garbage collections timed (app.plumbing.gc_watch) and reported by the control loop."""

from __future__ import annotations

import gc

from app.plumbing.gc_watch import GcPauses, freeze_startup_objects


def _cycles(n: int) -> None:
    for _ in range(n):
        a: list = []
        a.append(a)


def test_pauses_are_counted_per_generation_and_stop_when_removed():
    gp = GcPauses(note_ms=0.0).install()
    try:
        _cycles(1000)
        gc.collect()
        gc.collect(0)
        f = gp.figures()
        assert f["gc_gen2_collections"] >= 1 and f["gc_gen0_collections"] >= 1
        assert f["gc_gen2_max_ms"] > 0.0 and f["gc_total_ms"] >= f["gc_gen2_max_ms"]
        # note_ms = 0: every collection is a noted pause, with its generation and duration
        assert gp.long_total == sum(gp.count) and gp.long and gp.long[-1][1] in (0, 2)
    finally:
        gp.remove()
    before = list(gp.count)
    gc.collect()
    assert gp.count == before
    assert gp._callback not in gc.callbacks


def test_short_pauses_are_not_noted_and_the_note_list_is_bounded():
    gp = GcPauses(note_ms=1e6).install()
    try:
        for _ in range(3):
            gc.collect()
    finally:
        gp.remove()
    assert gp.count[2] >= 3 and gp.long_total == 0 and not gp.long
    gp = GcPauses(note_ms=0.0).install()
    try:
        for _ in range(200):
            gc.collect(0)
    finally:
        gp.remove()
    assert gp.long_total >= 200 and len(gp.long) == gp.long.maxlen


def test_freeze_moves_the_survivors_out_of_later_collections():
    try:
        frozen = freeze_startup_objects()
        # (a frozen object another thread lets go of since, freed, leaves the permanent generation)
        assert frozen > 1000 and 0 <= frozen - gc.get_freeze_count() <= 100
        # a full collection now walks only what was made after the freeze
        gp = GcPauses(note_ms=0.0).install()
        try:
            gc.collect()
        finally:
            gp.remove()
        assert gp.count[2] == 1
    finally:
        gc.unfreeze()
    assert gc.get_freeze_count() == 0


def test_the_loop_reports_gc_figures_and_each_long_pause_once():
    from app.runtime.realtime import RealtimeLoop

    events, telemetry = [], []

    class _Rec:
        def event(self, t, kind, text, severity="info"):
            events.append((t, kind, text, severity))

        def telemetry(self, t, kind, data):
            telemetry.append((kind, dict(data)))

    class _Mocap:
        def drain(self):
            from types import SimpleNamespace
            return SimpleNamespace(frames=(), offset_s=None, clock_restarted=False, notes=())

    class _Loop:
        def tick(self, now, frames, abort, capture_clock_offset_s=None, cause=None):
            pass

    gp = GcPauses(note_ms=1e6)
    rl = RealtimeLoop(_Loop(), _Mocap(), 250.0, recorder=_Rec(), gc_pauses=gp)
    from app.plumbing.deadline import DeadlineSchedule

    rl.schedule = DeadlineSchedule(rl.period_ns)
    gp.long.append((123, 2, 71.5))
    gp.long_total = 1
    gp.count[2] = 1
    rl._tick(1_000_000_000)
    rl._tick(3_000_000_000)  # a second later: the same pause is not reported again
    pauses = [e for e in events if e[1] == "gc_pause"]
    assert len(pauses) == 1 and pauses[0][0] == 123 and "71.5 ms" in pauses[0][2] and "generation 2" in pauses[0][2]
    loops = [d for k, d in telemetry if k == "loop"]
    assert len(loops) == 2 and loops[0]["gc_gen2_collections"] == 1 and loops[0]["gc_long_pauses"] == 1
