"""slung review on the committed log tests/data/review_circle.mcap (written by
``slung simulate tests/data/review_circle.toml --log ...``): the summary against its golden
file, the summary's figures recomputed from the raw channels, every message against its
channel's schema, the CSV round trip, the figures and the HTML report, two logs side by side,
and a truncated log."""

from __future__ import annotations

import base64
import csv
import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
from helpers import assert_every_message_valid, run_cli

from app.flightlog import read_log
from app.flightlog import review as R

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "tests" / "data"
LOG = DATA / "review_circle.mcap"
GOLDEN = DATA / "review_circle.summary.txt"
#: set to 1 to rewrite the golden file (deliberately, after a change of the review's output)
REGENERATE = os.environ.get("SLUNG_REGENERATE_GOLDEN") == "1"


@pytest.fixture(scope="module")
def log():
    return read_log(LOG)


@pytest.fixture(scope="module")
def summary(log):
    return R.summarize(log)


def _num(cell: str) -> float:
    """A CSV cell as written by write_csv: empty = null = NaN."""
    return float(cell) if cell != "" else math.nan


def _cli(*args, timeout=240):
    return run_cli(*args, timeout_s=timeout)


def test_committed_log_is_small_and_complete(log):
    assert LOG.stat().st_size < 1_000_000
    assert not log.truncated
    assert log.metadata["slung"]["clock"]["log_time"] == "simulated"


def test_summary_matches_golden_file(summary):
    text = R.format_summary(summary) + "\n"
    if REGENERATE:
        GOLDEN.write_text(text)
    assert GOLDEN.read_text() == text, "review summary changed; if deliberate, rerun with SLUNG_REGENERATE_GOLDEN=1"


def test_every_message_valid_against_its_channel_schema(log):
    assert_every_message_valid(log)


def test_phases_and_tracking_from_raw_channels(log, summary):
    ph = log["/phase"].records
    assert [p["phase"] for p in summary["phases"]] == [r["phase"] for r in ph]
    assert [p["reason"] for p in summary["phases"]] == [r["reason"] for r in ph]
    assert sum(p["duration_s"] for p in summary["phases"]) == pytest.approx(summary["duration_s"], abs=1e-9)
    # tracking error of the track phase, recomputed from /reference (recorded phase field) and
    # independently from /estimate - /reference positions
    ref = log["/reference"]
    m = ref.field("phase") == "track"
    err = np.linalg.norm(ref.field("load_err_m")[m], axis=1)
    row = next(t for t in summary["tracking"] if t["phase"] == "track")
    assert row["samples"] == int(m.sum())
    assert row["rms_m"] == pytest.approx(float(np.sqrt(np.mean(err ** 2))), rel=1e-6)
    assert row["max_m"] == pytest.approx(float(err.max()), rel=1e-6)
    est = log["/estimate"]
    idx = np.searchsorted(est.t_ns, ref.t_ns[m])
    e2 = np.linalg.norm(est.field("load_pos_m")[idx] - ref.field("load_ref_m")[m], axis=1)
    assert row["final_m"] == pytest.approx(float(e2[-1]), rel=1e-6)
    # no row for phases without a reference
    assert {t["phase"] for t in summary["tracking"]} <= {"handover", "track", "hover", "setdown"}


def test_bhat_time_to_90_percent(log, summary):
    ctl = log["/controller"]
    t = (ctl.t_ns - log["/tick"].t_ns[0]) * 1e-9
    b = ctl.field("b_hat_n").astype(float)
    bh = summary["b_hat"]
    assert bh["final_n"] == pytest.approx(b[-1], abs=1e-9)
    t_start = next(p["t_s"] for p in summary["phases"] if p["phase"] == "handover")
    band = 0.1 * abs(b[-1] - b[t >= t_start - 1e-9][0])
    after = (t >= t_start + bh["t90_s"] - 1e-9)
    assert np.all(np.abs(b[after] - b[-1]) <= band + 1e-12)          # stays inside from t90 on
    before = (t >= t_start - 1e-9) & (t < t_start + bh["t90_s"] - 1e-9)
    assert np.abs(b[before][-1] - b[-1]) > band                       # and was outside just before


def test_mocap_and_link_health(log, summary):
    mo = summary["mocap"]
    mf = log["/mocap/frames"]
    assert mo["frames"] == len(mf)
    cap = mf.field("capture_time_us")
    assert mo["rate_hz"] == pytest.approx((len(cap) - 1) / ((cap[-1] - cap[0]) * 1e-6), rel=1e-9)
    lat = (mf.field("recv_ns") - cap * 1000) * 1e-6
    assert mo["latency_max_ms"] == pytest.approx(float(lat.max()), rel=1e-6)
    assert set(mo["bodies"]) == {"vehicle", "load"}
    li = summary["link"]
    sp = log["/setpoint"]
    assert li["setpoints"] == len(sp)
    assert li["period_nominal_ms"] == pytest.approx(10.0, abs=1e-6)    # 100 Hz scenario
    assert li["status_texts"] and li["status_texts"][0]["text"] == log["/telemetry/status_text"].records[0]["text"]


def test_csv_round_trip_with_units(log, tmp_path):
    files = R.write_csv(log, tmp_path)
    assert set(files) == set(log.topics)
    for topic, p in files.items():
        with p.open() as f:
            rows = list(csv.DictReader(f))
        assert len(rows) == len(log[topic]), topic
    with files["/setpoint"].open() as f:
        rows = list(csv.DictReader(f))
    sp = log["/setpoint"]
    got = np.array([[_num(r[f"rate_sp_frd_{c}_rad_s"]) for c in "xyz"] for r in rows])
    assert np.array_equal(got, sp.field("rate_sp_frd_rad_s"), equal_nan=True)              # exact: repr round trip
    assert np.array_equal([float(r["thrust_norm"]) for r in rows], sp.field("thrust_norm"))
    assert [int(r["log_time_ns"]) for r in rows] == sp.t_ns.tolist()
    with files["/estimate"].open() as f:
        rows = list(csv.DictReader(f))
    est = log["/estimate"]
    for name in ("load_pos_m", "vehicle_vel_m_s", "cable_rate_rad_s"):
        base, unit = R.split_unit(name)
        got = np.array([[_num(r[f"{base}_{c}_{unit}"]) for c in "xyz"] for r in rows])
        assert np.array_equal(got, est.field(name), equal_nan=True), name
    got = np.array([[_num(r[f"vehicle_quat_{c}"]) for c in "wxyz"] for r in rows])
    assert np.array_equal(got, est.field("vehicle_quat_wxyz"), equal_nan=True)
    with files["/mocap/frames"].open() as f:
        rows = list(csv.DictReader(f))
    load_x = [r["bodies.load.pos_world_x_m"] for r in rows]
    assert [_num(x) for x in load_x] == [b["pos_world_m"][0] for rec in log["/mocap/frames"].records
                                          for b in rec["bodies"] if b["role"] == "load"]
    # units in the column names of the numeric channels
    unitless = {"log_time_ns", "t_ns", "thrust_norm", "alpha", "phase", "reason", "controller", "action", "kind",
                "text", "severity", "vehicle_ok", "load_ok", "armed", "landed", "previous", "frame_numbers",
                "mocap_frame_number", "frames_in_tick", "frame_number"}
    for topic in ("/setpoint", "/estimate", "/controller", "/reference"):
        with files[topic].open() as f:
            head = next(csv.reader(f))
        for c in head:
            if (c in unitless or "_quat_" in c or c.startswith("cable_dir") or c.startswith("attitude_quat")
                    or c.startswith("estimator.") or c == "estimator_events"):  # the estimator's counts and event texts
                continue
            assert R.split_unit(c)[1] or c.endswith("_ns"), f"{topic}: column {c} has no unit"


def test_review_cli_figures_html_json_csv(tmp_path):
    out, js, cs = tmp_path / "out", tmp_path / "r.json", tmp_path / "csv"
    r = _cli("review", str(LOG), "--out", str(out), "--json", str(js), "--csv", str(cs))
    assert r.returncode == 0, r.stderr
    assert "load tracking error" in r.stdout and "[m]" in r.stdout
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert pngs == sorted(f"{n}.png" for n in R.FIGURES)
    page = (out / "report.html").read_text()
    for n in R.FIGURES:
        png = (out / f"{n}.png").read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n"
        assert base64.b64encode(png).decode() in page                   # embedded, self-contained
    assert "src='http" not in page and 'src="http' not in page
    data = json.loads(js.read_text())
    assert data["figures"] == list(R.FIGURES)
    fl = data["flights"][0]
    log = read_log(LOG)
    assert len(fl["reference"]["t_s"]) == len(log["/reference"])
    assert np.allclose(np.array(fl["reference"]["load_err_m"], float), log["/reference"].field("load_err_m"), atol=1e-9)
    assert data["summaries"][0]["tracking"] == R.summarize(log)["tracking"]
    assert len(list(cs.glob("*.csv"))) == len(log.topics)


def test_two_logs_side_by_side_and_overlaid(log):
    d = R.figure_data(log)
    d2 = dict(d, label="second")
    figs = R.make_figures([d, d2])
    try:
        assert len([a for a in figs["path"].axes]) == 4                # 3D + top view per flight, as columns
        for name in ("error", "b_hat", "thrust_attitude"):
            for ax in figs[name].axes:
                styles = {ln.get_linestyle() for ln in ax.get_lines() if len(ln.get_xdata()) > 2}
                assert styles >= {"-", "--"}, name                       # both flights on the same axes
    finally:
        import matplotlib.pyplot as plt
        for f in figs.values():
            plt.close(f)


def test_two_logs_cli(tmp_path):
    r = _cli("review", str(LOG), str(LOG), "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    assert r.stdout.count("flight log review_circle.mcap") == 2
    assert (tmp_path / "report.html").is_file()


def test_truncated_log_reviewed_with_a_note(tmp_path):
    data = LOG.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    lg = read_log(cut)
    assert lg.truncated
    s = R.summarize(lg)
    assert s["truncated"] and "truncated" in s["note"]
    assert 0 < s["duration_s"] < R.summarize(read_log(LOG))["duration_s"]
    r = _cli("review", str(cut), "--out", str(tmp_path / "o"))
    assert r.returncode == 0, r.stderr
    assert "NOTE: truncated log" in r.stdout
    assert "truncated" in (tmp_path / "o" / "report.html").read_text()


def test_unreadable_log_is_one_line_exit_2(tmp_path):
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"not a log")
    r = _cli("review", str(bad))
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "not an MCAP file" in r.stderr


def test_align_at_a_phase(log, tmp_path):
    d = R.figure_data(log)
    a = R.align(d, "track")
    t_track = next(p["t_s"] for p in d["phases"] if p["phase"] == "track")
    assert next(p["t_s"] for p in a["phases"] if p["phase"] == "track") == 0.0
    assert np.allclose(a["reference"]["t_s"], d["reference"]["t_s"] - t_track)
    assert np.array_equal(a["reference"]["load_err_m"], d["reference"]["load_err_m"])
    with pytest.raises(ValueError, match="never entered phase 'land'"):
        R.align(d, "land")
    r = _cli("review", str(LOG), "--align", "land")
    assert r.returncode == 2 and "never entered phase 'land'" in r.stderr and r.stdout == ""


def test_log_cut_before_the_first_tick(tmp_path):
    cut = tmp_path / "tiny.mcap"
    cut.write_bytes(LOG.read_bytes()[:3000])
    r = _cli("review", str(cut), "--out", str(tmp_path / "o"))
    assert r.returncode == 0, r.stderr
    assert "NOTE: truncated log" in r.stdout and "(no mocap frames)" in r.stdout
    assert "Warning" not in r.stderr
    assert sorted(p.name for p in (tmp_path / "o").glob("*.png")) == sorted(f"{n}.png" for n in R.FIGURES)
    r = _cli("replay", str(cut))
    # cut before the first tick (and, depending on the metadata's size, before the configuration)
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "has no recorded ticks" in r.stderr or "has no flight configuration" in r.stderr, r.stderr


def test_jitter_of_a_loop_ticking_on_frames_is_the_loops_own_figure(log):
    """Ticks on each mocap frame and at the fixed rate are unevenly spaced by design: the review
    then reports the loop's lateness (its summary), not |period - nominal|, and infers the mode
    from the extra ticks when the summary is missing (a log cut short)."""
    import copy
    import dataclasses

    from app.flightlog.reader import ChannelData

    sp = copy.deepcopy(log["/setpoint"])
    t = [r["sent_ns"] for r in sp.records]
    # two ticks per 10 ms period, 3 ms and 7 ms apart
    for i, r in enumerate(sp.records):
        r["sent_ns"] = t[0] + (i // 2) * 10_000_000 + (i % 2) * 3_000_000
    sp.log_time_list = [r["sent_ns"] for r in sp.records]
    chans = dict(log.channels, **{"/setpoint": sp})
    summ = ChannelData("/telemetry/loop_summary", "slung.LoopSummaryTelemetry", {},
                       [{"t_ns": log.end_ns, "rate_hz": 100.0, "tick_on_frame": True, "period_jitter_p99_ms": 0.7}],
                       [log.end_ns])
    woken = R.summarize(dataclasses.replace(log, channels=dict(chans, **{"/telemetry/loop_summary": summ})))["link"]
    assert woken["tick_on_frame"] and woken["jitter_p99_ms"] == 0.7 and woken["period_nominal_ms"] == pytest.approx(10.0)
    assert woken["gap_max_ms"] == pytest.approx(7.0, abs=1e-6) and woken["late_ticks"] == 0
    # without the summary (the loop's once-a-second telemetry has the rate): twice the rate's
    # ticks -> ticking on frames; the lateness is not in the log
    loop = ChannelData("/telemetry/loop", "slung.LoopTelemetry", {}, [{"t_ns": log.end_ns, "rate_hz": 100.0}],
                       [log.end_ns])
    cut = R.summarize(dataclasses.replace(log, channels=dict(chans, **{"/telemetry/loop": loop})))["link"]
    assert cut["tick_on_frame"] and cut["jitter_p99_ms"] is None  # unknown: null in the summary
    # the same stream on a fixed grid would have read as 3-7 ms of jitter
    grid = R.summarize(log)["link"]
    assert not grid["tick_on_frame"] and grid["jitter_p99_ms"] < 0.5


def test_the_html_report_opens_with_the_verdict_and_the_key_figures_against_their_bounds(tmp_path):
    from app.cli import main
    from app.flightlog import read_log
    from app.flightlog import review as R

    log_path = tmp_path / "hover.mcap"
    main(["simulate", "hover", "--log", str(log_path), "--duration", "8"])
    log = read_log(log_path)
    s = R.summarize(log)
    assert s["b_hat"]["true_n"] == 0.2  # the hover scenario's [disturbance] thrust_bias_n
    d = R.figure_data(log)
    pngs = R.write_figures([d], tmp_path / "fig")
    assert {"timing", "timing_series"} <= set(pngs)
    page = R.write_html([s], pngs, tmp_path / "fig" / "report.html", R.format_summary(s)).read_text()
    head = page[: page.index("<h2>Figures</h2>")]
    assert "class='verdict bad'" in head and "NOT completed: ended in track" in head  # 8 s: cut short
    assert "<td>b_hat final</td>" in head and "true b +0.200 N" in head
    assert "<td>max swing</td>" in head and "bound 10 deg" in head
    assert page.index("class='verdict") < page.index("<h2>Figures</h2>") < page.index("the full report")
