"""The interactive review page (``slung review LOG --html OUT``, app/flightlog/review_html.py) of
the committed simulated log tests/data/review_circle.mcap: the verdict first, the key figures
with the loop rate explained, plotly.js inlined once (the page opens offline), every panel of
the paper with its data, the true b where the log knows it, the readable panels (the setpoint
period as a histogram with percentiles, frames per tick without the start-up burst, the tracked
share on an axis that ends at 100 %), and long series decimated for display so that a
three-minute flight stays a few MB."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest
from helpers import run_cli

from app.flightlog import read_log
from app.flightlog import review as R
from app.flightlog import review_html as H


REPO = Path(__file__).resolve().parents[1]
LOG = REPO / "tests" / "data" / "review_circle.mcap"
FIGS = ("path", "error", "cable", "b_hat", "thrust", "attitude", "timing", "ticks", "timing_series", "health")


@pytest.fixture(scope="module")
def log():
    return read_log(LOG)


@pytest.fixture(scope="module")
def built(log):
    d, s = R.figure_data(log), R.summarize(log)
    return d, s, {name: (cap, fig, dec) for name, cap, fig, dec in H.build_figures([d], [s])}


def _traces(fig, name):
    return [t for t in fig.data if t.name == name]


def test_decimation_keeps_spikes_gaps_and_bounds_the_points():
    x = np.arange(100_000) * 0.004
    y = np.sin(x)
    y[12_345] = 50.0     # one spike
    y[70_000:71_000] = np.nan  # a gap
    xd, yd, cut = H.decimate(x, y, 2000)
    assert cut and xd.size <= 2000
    assert np.nanmax(yd) == 50.0 and xd[np.nanargmax(yd)] == x[12_345]
    assert np.all(np.diff(xd) > 0)                                  # still in time order
    assert np.isnan(yd[(xd >= x[70_000]) & (xd < x[71_000])]).all() and np.isnan(yd).any()
    assert np.nanmin(yd) == pytest.approx(-1.0, abs=1e-6)
    short = np.arange(10.0)
    _, ys, cut = H.decimate(short, short, 2000)
    assert not cut and np.array_equal(ys, short)


def test_every_panel_is_drawn_from_the_logs_data(log, built):
    _, s, figs = built
    assert list(figs) == list(FIGS)
    # the error panels are the logged /reference load_err_m (every sample: the log is short)
    err = figs["error"][1]
    x_err = next(t for t in err.data if t.name == "x error")
    assert np.allclose(np.asarray(x_err.y, float), log["/reference"].field("load_err_m")[:, 0], atol=1e-6,
                       equal_nan=True)
    # the rate setpoints in deg/s
    q = _traces(figs["attitude"][1], "pitch rate q")[0]
    assert np.allclose(np.asarray(q.y, float), np.degrees(log["/setpoint"].field("rate_sp_frd_rad_s")[:, 1]),
                       rtol=1e-5, atol=1e-4)
    # b_hat with the true b of the simulated plant, from the log's own scenario
    assert s["b_hat"]["true_n"] is not None
    true_b = _traces(figs["b_hat"][1], "true b (the simulated plant's)")[0]
    assert np.allclose(np.asarray(true_b.y, float), s["b_hat"]["true_n"])
    assert "true b" in figs["b_hat"][1].layout.title.text


def test_readable_timing_and_health_panels(log, built):
    d, _, figs = built
    # the setpoint period: a histogram with its p50 and p99 marked, not a time plot
    per = figs["timing"][1]
    assert [t.type for t in per.data] == ["bar"]
    notes = " ".join(a.text for a in per.layout.annotations)
    p50 = float(np.percentile(d["setpoint"]["period_ms"][1:], 50))
    assert f"p50 {p50:.2f} ms" in notes and "p99" in notes
    assert per.layout.yaxis.type == "log"
    # frames per tick: from 1 s after the first tick (the start-up burst left out), per second
    ts = figs["timing_series"][1]
    mean = _traces(ts, "mean per second")[0]
    t0 = float(d["setpoint"]["t_s"][0])
    assert min(mean.x) >= t0 + 1.0
    assert max(mean.y) < 5.0
    # the tracked share ends at 100 % and starts just under its lowest value (not 96-104 %)
    lo, hi = figs["health"][1].layout.yaxis.range
    assert hi == 100.5 and 0.0 <= lo <= 99.0
    # ticks per second by cause add up to the loop's rate
    ticks = figs["ticks"][1]
    total = sum(np.asarray(t.y, float) for t in ticks.data)
    assert np.median(total) == pytest.approx(100.0, abs=1.0)  # the log's 100 Hz loop
    assert "fixed 100 Hz grid" in figs["ticks"][0]


def test_the_page_opens_offline_with_the_verdict_first(log, tmp_path):
    from plotly.offline import get_plotlyjs

    out = tmp_path / "review.html"
    r = run_cli("review", str(LOG), "--html", str(out), timeout_s=300)
    assert r.returncode == 0, r.stderr
    assert f"review page: {out}" in r.stdout
    page = out.read_text()
    js = get_plotlyjs()
    assert page.count(js) == 1                                      # plotly.js inlined once
    assert not re.search(r"<script[^>]+src=", page)                 # nothing fetched: no CDN
    first_fig = page.index("id=\"fig-path\"")
    assert page.index("class='verdict") < page.index("<td>loop rate</td>") < first_fig
    assert "<td>b_hat final</td>" in page[:first_fig] and "true b +" in page[:first_fig]
    for name in FIGS:
        assert f'id="fig-{name}"' in page, name
    assert page.index("the full report") > page.index('id="fig-health"')
    assert out.stat().st_size < 8_000_000


def test_a_three_minute_flight_stays_a_few_megabytes(log, tmp_path):
    """The committed log's series stretched to three minutes at 250 Hz (45 000 ticks, 36 000
    mocap frames): every series drawn with at most MAX_POINTS points, the page says it is
    decimated, and the file stays well under 10 MB."""
    d, s = R.figure_data(log), R.summarize(log)
    span = 180.0

    def stretch(block: dict, rate_hz: float) -> dict:
        t = np.asarray(block["t_s"], float)
        tn = np.arange(0.0, span, 1.0 / rate_hz)
        src = t[0] + (tn / span) * (t[-1] - t[0])
        out = {"t_s": tn}
        for k, v in block.items():
            if k == "t_s":
                continue
            if k == "bodies":  # per body: tracked and residual, one value per frame
                out[k] = {b: {kk: np.interp(src, t, np.asarray(vv, float)) for kk, vv in bb.items()}
                          for b, bb in v.items()}
                continue
            a = np.asarray(v)
            if a.dtype == object or a.shape[:1] != t.shape:
                out[k] = v
                continue
            a = a.astype(float)
            if a.ndim == 1:
                out[k] = np.interp(src, t, a)
            else:
                out[k] = np.stack([np.interp(src, t, a[:, j]) for j in range(a.shape[1])], axis=1)
        return out

    long = dict(d)
    for k, rate in (("reference", 250), ("estimate", 250), ("controller", 250), ("setpoint", 250), ("mocap", 200)):
        long[k] = stretch(d[k], rate)
    long["setpoint"]["period_ms"] = 4.0 + 0.3 * np.random.default_rng(1).standard_normal(int(span * 250))
    long["tick"] = {"t_s": long["setpoint"]["t_s"], "cause": ["grid"] * int(span * 250),
                    "frames": np.ones(int(span * 250))}
    long["t_end_s"] = span
    scale = span / d["t_end_s"]
    long["phases"] = [dict(p, t_s=p["t_s"] * scale, end_s=p["end_s"] * scale) for p in d["phases"]]
    figs = H.build_figures([long], [s])
    for name, _, fig, _dec in figs:
        for tr in fig.data:
            n = len(tr.x) if tr.x is not None else 0
            assert n <= max(H.MAX_POINTS, H.MAX_PATH_POINTS) + 2, (name, tr.name, n)
    assert {n for n, _, _, dec in figs if dec} >= {"path", "error", "cable", "b_hat", "attitude"}
    page = H.write_interactive_html([s], [long], tmp_path / "long.html")
    size = page.stat().st_size
    assert size < 10_000_000, size
    assert "decimated for display" in page.read_text()


def test_two_logs_overlay_on_one_page(log, tmp_path):
    d, s = R.figure_data(log), R.summarize(log)
    d2 = dict(d, label="second.mcap")
    figs = {n: f for n, _, f, _ in H.build_figures([d, d2], [s, s])}
    dashes = {t.line.dash for t in figs["error"].data}
    assert dashes == {"solid", "dash"}
    names = {t.name for t in figs["error"].data}
    assert any("second.mcap" in n for n in names)
    page = H.write_interactive_html([s, s], [d, d2], tmp_path / "two.html").read_text()
    assert page.count("class='verdict") == 2
    assert not math.isnan(s["duration_s"])


def test_an_empty_panel_says_so_and_a_stalls_burst_gets_a_log_axis(log):
    """A flight that never reached the slung-load phases has no load reference: its error rows
    say "no data in this log" (not an empty frame that reads as zero). A stall's burst of frames
    in one tick (a hundred, against one or two) puts frames per tick on a log axis."""
    d, s = R.figure_data(log), R.summarize(log)
    d = {k: v for k, v in d.items() if k != "reference"}
    sp = dict(d["setpoint"])
    f = np.array(sp["frames_in_tick"], float)
    f[np.searchsorted(sp["t_s"], 3.0)] = 100.0
    sp["frames_in_tick"] = f
    d["setpoint"] = sp
    figs = {n: fig for n, _, fig, _ in H.build_figures([d], [s])}
    notes = [a.text for a in figs["error"].layout.annotations]
    assert notes.count("no data in this log") == 4
    assert "no data in this log" not in [a.text for a in figs["thrust"].layout.annotations]
    assert figs["timing_series"].layout.yaxis.type == "log"
    plain = {n: fig for n, _, fig, _ in H.build_figures([R.figure_data(log)], [s])}
    assert plain["timing_series"].layout.yaxis.type != "log"
