"""The interactive review page of ``slung review LOG --html OUT``: one self-contained HTML file.

    from app.flightlog import read_log
    from app.flightlog import review as R
    from app.flightlog.review_html import write_interactive_html

    log = read_log("flight_logs/....mcap")
    write_interactive_html([R.summarize(log)], [R.figure_data(log)], "review.html", R.format_summary(...))

Plotly draws the figures (zoom, pan and hover per panel, a legend that hides a series on a
click) from data embedded in the page, with plotly.js itself inlined once in the page's head: the
file opens offline, from a USB stick or an e-mail, with no server and no CDN. (Bokeh would do the
same; Plotly was chosen for its 3D scene, which the load path needs, and its pure-Python wheel.)

The page, per log: the verdict at the top, the key figures against their bounds, the loop rate
explained by what started the ticks (:func:`app.flightlog.review._tick_causes`), the phases and
the warnings; then the figures of the paper (the load path, the tracking error, the cable angle
against the reference's, b_hat with the true b where the log knows it, thrust and tension, the
attitude and the commanded body rates), the setpoint period as a histogram with its
percentiles, ticks per second by cause, the mocap frames per tick (mean and max per second,
without the start-up burst), latency and intervals, and the tracked share of each body on an
axis from just under its lowest value to 100 %. With two logs the time plots overlay them (the
second dashed).

Long series are decimated for display to at most :data:`MAX_POINTS` points per series (each
bucket of samples keeps its minimum and its maximum, so a spike stays visible); the page says so
under each figure that was. ``--json`` and ``--csv`` keep every sample.
"""

from __future__ import annotations

import html
import itertools
import math
from pathlib import Path

import numpy as np

from app.flightlog import review as R

#: samples per series drawn at most (min and max of each bucket of samples)
MAX_POINTS = 2400
#: points of a 3D / top-view path at most (every k-th sample)
MAX_PATH_POINTS = 3000

_COLOURS = {"tab:blue": "#1f77b4", "tab:orange": "#ff7f0e", "tab:green": "#2ca02c", "tab:red": "#d62728",
            "tab:purple": "#9467bd", "tab:brown": "#8c564b", "tab:pink": "#e377c2", "tab:gray": "#7f7f7f",
            "tab:olive": "#bcbd22", "tab:cyan": "#17becf", "k": "#000000", "0.5": "#808080"}
_DASH = ("solid", "dash")
_CAUSE_COLOURS = {"frame": "#1f77b4", "deadline": "#ff7f0e", "grid": "#2ca02c", "unknown": "#bbbbbb"}


def _colour(c: str) -> str:
    return _COLOURS.get(c, c)


def decimate(x, y, n_max: int = MAX_POINTS) -> tuple[np.ndarray, np.ndarray, bool]:
    """``(x, y)`` with at most about ``n_max`` points: the samples split into ``n_max / 2``
    buckets in order, each keeping its minimum and its maximum (in time order), a bucket with
    no finite value one NaN (a gap stays a gap). True when anything was dropped."""
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    n = x.size
    if n <= n_max:
        return x, y, False
    nb = max(n_max // 2, 1)
    edges = np.linspace(0, n, nb + 1).astype(int)
    idx: list[int] = []
    for a, b in itertools.pairwise(edges):
        if b <= a:
            continue
        seg = y[a:b]
        ok = np.isfinite(seg)
        if not ok.any():
            idx.append(a)
            continue
        lo = a + int(np.argmin(np.where(ok, seg, np.inf)))
        hi = a + int(np.argmax(np.where(ok, seg, -np.inf)))
        idx.extend((lo, hi) if lo < hi else (hi, lo) if hi < lo else (lo,))
    ii = np.asarray(idx, int)
    return x[ii], y[ii], True


def _per_second(t: np.ndarray, mask: np.ndarray, t_lo: float, t_hi: float) -> tuple[np.ndarray, np.ndarray]:
    """Counts of ``mask`` per whole second from ``t_lo`` to ``t_hi`` (bin centres, counts)."""
    edges = np.arange(math.floor(t_lo), math.ceil(t_hi) + 1.0, 1.0)
    if edges.size < 2:
        edges = np.array([t_lo, t_lo + 1.0])
    c, _ = np.histogram(t[mask], bins=edges)
    return 0.5 * (edges[:-1] + edges[1:]), c


class _Page:
    """The figures of the page, in order, each with its caption and whether it was decimated."""

    def __init__(self, datas: list[dict]):
        import plotly.graph_objects as go
        from plotly.subplots import make_subplots

        self.go, self.make_subplots = go, make_subplots
        self.datas = datas
        self.figs: list[tuple[str, str, object, bool]] = []  # (name, caption, figure, decimated)

    # -------------------------------------------------------------------- building blocks
    def _shade(self, fig, rows: int) -> None:
        """The phases as background colour on every row, their names on the top row; the second
        flight's phase changes dotted; a truncated log's end red. (Set as one list: plotly's
        add_vrect per shape costs a quadratic time in the shapes.)"""
        d = self.datas[0]
        span = max(d["t_end_s"] - (d["phases"][0]["t_s"] if d["phases"] else 0.0), 1e-9)
        shapes, notes = [], []

        def ax(r: int) -> tuple[str, str]:
            return ("x" if r == 1 else f"x{r}"), ("y domain" if r == 1 else f"y{r} domain")
        for p in d["phases"]:
            if p["end_s"] <= p["t_s"]:
                continue
            colour = R._PHASE_COLOURS.get(p["phase"], "#eeeeee")
            for r in range(1, rows + 1):
                xr, yr = ax(r)
                shapes.append({"type": "rect", "xref": xr, "yref": yr, "x0": p["t_s"], "x1": p["end_s"], "y0": 0,
                               "y1": 1, "fillcolor": colour, "opacity": 0.45, "line": {"width": 0}, "layer": "below"})
            if (p["end_s"] - p["t_s"]) / span > 0.025:
                notes.append({"x": p["t_s"], "xref": "x", "y": 1, "yref": "y domain", "text": p["phase"],
                              "showarrow": False, "xanchor": "left", "yanchor": "top",
                              "font": {"size": 9, "color": "#555"}})

        def vline(x: float, **line) -> None:
            for r in range(1, rows + 1):
                xr, yr = ax(r)
                shapes.append({"type": "line", "xref": xr, "yref": yr, "x0": x, "x1": x, "y0": 0, "y1": 1,
                               "line": line})
        for d2 in self.datas[1:]:
            for p in d2["phases"]:
                vline(p["t_s"], dash="dot", color="#666", width=1)
        for dd in self.datas:
            if dd.get("truncated"):
                vline(dd["t_end_s"], color="red", width=2)
        fig.update_layout(shapes=list(fig.layout.shapes) + shapes, annotations=list(fig.layout.annotations) + notes)

    def _layout(self, fig, title: str, height: int, xlabel: str | None = None, rows: int = 1) -> None:
        fig.update_layout(title={"text": title, "font": {"size": 14}}, height=height, template="plotly_white",
                          margin={"l": 70, "r": 20, "t": 50, "b": 45}, hovermode="x unified",
                          legend={"orientation": "h", "yanchor": "bottom", "y": 1.0, "xanchor": "right", "x": 1.0,
                                  "font": {"size": 10}})
        if xlabel:
            fig.update_xaxes(title_text=xlabel, row=rows, col=1)

    def _xlabel(self) -> str:
        return self.datas[0].get("time_axis", "time since the first tick [s]")

    def _label(self, label: str, i: int) -> str:
        return label if len(self.datas) == 1 else f"{label} ({self.datas[i]['label']})"

    def time_fig(self, name: str, title: str, caption: str, panels, row_px: int = 170, yranges=None):
        """Stacked time plots sharing the time axis. ``panels``: [(ylabel, [(getter, label, colour)])],
        the getters of :mod:`app.flightlog.review`; ``yranges``: per row None or (lo, hi)."""
        go = self.go
        rows = len(panels)
        fig = self.make_subplots(rows=rows, cols=1, shared_xaxes=True, vertical_spacing=min(0.06, 0.25 / rows))
        dec = False
        shown: set[str] = set()  # one legend entry per name (a body on two rows, say)
        empty = []
        for r, (ylabel, series) in enumerate(panels, 1):
            n_before = len(fig.data)
            for i, d in enumerate(self.datas):
                for get, label, colour in series:
                    xy = get(d)
                    if xy is None:
                        continue
                    x, y, cut = decimate(*xy)
                    dec |= cut
                    nm = self._label(label or ylabel.split(" [")[0], i)
                    show = (bool(label) or len(self.datas) > 1) and nm not in shown
                    shown.add(nm)
                    fig.add_trace(go.Scatter(x=x.astype(np.float32), y=y.astype(np.float32), mode="lines", name=nm,
                                             line={"color": _colour(colour), "width": 1.2, "dash": _DASH[i % 2]},
                                             showlegend=show, legendgroup=nm),
                                  row=r, col=1)
            fig.update_yaxes(title_text=ylabel, title_font={"size": 11}, row=r, col=1)
            if len(fig.data) == n_before:
                empty.append(r)
            elif yranges and yranges[r - 1] == "log":
                fig.update_yaxes(type="log", row=r, col=1)
            elif yranges and yranges[r - 1] is not None:
                fig.update_yaxes(range=list(yranges[r - 1]), row=r, col=1)
        self._shade(fig, rows)
        for r in empty:  # say it, rather than an empty frame that reads as zero
            fig.add_annotation(text="no data in this log", xref="x domain" if r == 1 else f"x{r} domain",
                               yref="y domain" if r == 1 else f"y{r} domain", x=0.5, y=0.5, showarrow=False,
                               font={"size": 12, "color": "#888"})
        self._layout(fig, title, row_px * rows + 110, self._xlabel(), rows)
        self.figs.append((name, caption, fig, dec))
        return fig

    # -------------------------------------------------------------------- the figures
    def path(self) -> None:
        go = self.go
        fig = self.make_subplots(rows=1, cols=2, specs=[[{"type": "scene"}, {"type": "xy"}]],
                                 column_widths=[0.55, 0.45], subplot_titles=("3D (world, z up)", "top view (x-y)"))
        dec = False
        for i, d in enumerate(self.datas):
            dash = _DASH[i % 2]
            curves = []
            if "estimate" in d:
                curves += [(d["estimate"]["load_pos_m"], "load (estimated)", "#ff7f0e", 2.0),
                           (d["estimate"]["vehicle_pos_m"], "vehicle (mocap)", "#1f77b4", 1.0)]
            if "reference" in d:
                curves.append((d["reference"]["load_ref_m"], "load reference p*", "#2ca02c", 1.5))
            if "vehicle_reference" in d:
                curves.append((d["vehicle_reference"]["vehicle_ref_m"], "vehicle reference P*", "#2ca02c", 1.5))
            for p, label, colour, w in curves:
                p = np.asarray(p, float)
                k = max(1, math.ceil(p.shape[0] / MAX_PATH_POINTS))
                dec |= k > 1
                p = p[::k].astype(np.float32)
                nm = self._label(label, i)
                line = {"color": colour, "width": w, "dash": dash}
                fig.add_trace(go.Scatter3d(x=p[:, 0], y=p[:, 1], z=p[:, 2], mode="lines", name=nm, legendgroup=nm,
                                           line={"color": colour, "width": 4 if w > 1.2 else 2}), row=1, col=1)
                fig.add_trace(go.Scatter(x=p[:, 0], y=p[:, 1], mode="lines", name=nm, legendgroup=nm,
                                         showlegend=False, line=line, hovertemplate="x %{x:.3f} m, y %{y:.3f} m"),
                              row=1, col=2)
        fig.update_scenes(xaxis_title="x [m]", yaxis_title="y [m]", zaxis_title="z [m]", aspectmode="data")
        fig.update_xaxes(title_text="x [m]", row=1, col=2)
        fig.update_yaxes(title_text="y [m]", scaleanchor="x", scaleratio=1, row=1, col=2)
        self._layout(fig, "Load path (estimated) against the reference p*; the vehicle's path thinner", 600)
        fig.update_layout(hovermode="closest", margin={"b": 80},
                          legend={"orientation": "h", "yanchor": "top", "y": -0.1, "xanchor": "left", "x": 0.0})
        self.figs.append(("path", "Drag the 3D view to turn it; the top view zooms with the mouse.", fig, dec))

    def setpoint_period(self) -> None:
        go = self.go
        fig = self.make_subplots(rows=1, cols=1)
        notes = []
        for i, d in enumerate(self.datas):
            v = R.setpoint_periods_ms(d)
            if v is None:
                continue
            p50, p90, p99, mx = (float(np.percentile(v, q)) for q in (50, 90, 99, 100))
            hi = max(p99 * 1.5, p50 * 2.0)
            counts, edges = np.histogram(np.clip(v, 0, hi), bins=120, range=(0, hi))
            centres = 0.5 * (edges[:-1] + edges[1:])
            lab = self._label("setpoint period", i)
            fig.add_trace(go.Bar(x=centres, y=counts, width=edges[1] - edges[0], name=lab, opacity=0.85 / (1 + i),
                                 hovertemplate="%{x:.2f} ms: %{y} setpoints<extra></extra>"))
            for q, val, dash in (("p50", p50, "solid"), ("p99", p99, "dash")):
                fig.add_vline(x=val, line_color="#d62728" if q == "p99" else "#333", line_dash=dash, line_width=1,
                              annotation_text=f"{q} {val:.2f} ms", annotation_position="top right",
                              annotation_font_size=10)
            over = int((v > hi).sum())
            notes.append(f"{d['label']}: {v.size} periods, p50 {p50:.2f} ms, p90 {p90:.2f} ms, p99 {p99:.2f} ms, "
                         f"max {mx:.1f} ms" + (f"; {over} past {hi:.1f} ms drawn in the last bin" if over else ""))
        fig.update_yaxes(type="log", title_text="setpoints [-]")
        fig.update_xaxes(title_text="setpoint period [ms]")
        self._layout(fig, "Setpoint period: how regularly the loop sent", 340)
        fig.update_layout(hovermode="closest", bargap=0)
        cap = "Histogram of the time between setpoints (log scale). " + "; ".join(notes)
        self.figs.append(("timing", cap, fig, False))

    def ticks_by_cause(self, summaries: list[dict]) -> None:
        """Ticks per second, stacked by what started them: the loop rate explained."""
        go = self.go
        d = self.datas[0]
        tk = d.get("tick")
        if tk is None or not len(tk["t_s"]):
            return
        t = np.asarray(tk["t_s"], float)
        li = (summaries[0].get("link") or {}) if summaries else {}
        cause = np.array([c if c is not None else "unknown" for c in tk["cause"]], dtype=object)
        basis = li.get("tick_cause_basis") or ""
        if (cause == "unknown").all():  # an older log: as the summary estimated it
            if (li.get("ticks_by_cause") or {}).get("grid"):
                cause[:] = "grid"
            else:
                cause = np.where(np.asarray(tk["frames"]) > 0, "frame", "deadline").astype(object)
        fig = self.make_subplots(rows=1, cols=1)
        lo, hi = float(t[0]), float(t[-1])
        for c in ("frame", "deadline", "grid", "unknown"):
            m = cause == c
            if not m.any():
                continue
            x, n = _per_second(t, m, lo, hi)
            fig.add_trace(go.Bar(x=x, y=n, name={"frame": "on a mocap frame", "deadline": "on the deadline",
                                                 "grid": "on the fixed grid", "unknown": "not known"}[c],
                                 marker_color=_CAUSE_COLOURS[c], width=1.0,
                                 hovertemplate="%{y} ticks in this second<extra>" + c + "</extra>"))
        fig.update_layout(barmode="stack", bargap=0)
        fig.update_yaxes(title_text="ticks per second [1/s]")
        self._layout(fig, "Ticks per second by what started them", 300, self._xlabel())
        fig.update_layout(hovermode="x unified")
        self.figs.append(("ticks", (li.get("rate_explained") or "") + (f" (source: {basis})" if basis else ""),
                          fig, False))


def _frames_per_tick_windows(d: dict, window_s: float = 1.0, skip_s: float = 1.0):
    """Mean and max of the frames consumed per tick over ``window_s`` windows, from ``skip_s``
    after the first tick (the start-up burst of frames queued while the loop began)."""
    sp = d.get("setpoint")
    if sp is None or not len(sp["t_s"]):
        return None
    t, f = np.asarray(sp["t_s"], float), np.asarray(sp["frames_in_tick"], float)
    m = (t >= t[0] + skip_s) & np.isfinite(f)
    if not m.any():
        return None
    t, f = t[m], f[m]
    k = np.floor((t - t[0]) / window_s).astype(int)
    n = int(k.max()) + 1
    cnt = np.bincount(k, minlength=n)
    s = np.bincount(k, weights=f, minlength=n)
    mx = np.full(n, -np.inf)
    np.maximum.at(mx, k, f)
    ok = cnt > 0
    x = t[0] + (np.arange(n) + 0.5) * window_s
    return x[ok], (s[ok] / cnt[ok]), mx[ok]


def _frames_axis(datas: list[dict]):
    """"log" when a stall's burst (the most frames one tick took in a second) is over ten times
    the typical mean, so that both the burst and the usual one or two frames per tick show."""
    means, maxes = [], []
    for d in datas:
        w = _frames_per_tick_windows(d)
        if w is not None:
            means.append(w[1])
            maxes.append(w[2])
    if not means:
        return None
    m, mx = np.concatenate(means), np.concatenate(maxes)
    typical = float(np.median(m[m > 0])) if (m > 0).any() else 0.0
    return "log" if typical > 0 and float(mx.max()) > 10.0 * typical else None


def _robust(values: list, lo_q: float = 0.5, hi_q: float = 99.5, floor=None):
    v = np.concatenate([np.asarray(a, float).ravel() for a in values]) if values else np.zeros(0)
    v = v[np.isfinite(v)]
    if v.size < 10:
        return None
    lo, hi = np.percentile(v, [lo_q, hi_q])
    pad = max(0.1 * (hi - lo), 1e-6)
    lo, hi = lo - pad, hi + pad
    if floor is not None:
        lo = max(lo, floor)
    return (float(lo), float(hi)) if hi > lo else None


def _series(datas, get) -> list:
    out = []
    for d in datas:
        xy = get(d)
        if xy is not None:
            out.append(xy[1])
    return out


def build_figures(datas: list[dict], summaries: list[dict]) -> list[tuple[str, str, object, bool]]:
    """The page's Plotly figures, in order: (name, caption, figure, decimated)."""
    pg = _Page(datas)
    pg.path()
    bare = not any("reference" in d for d in datas) and any("vehicle_reference" in d for d in datas)
    src, key, what = (("vehicle_reference", "vehicle_err_m", "Vehicle tracking error P_hat - P* (a bare vehicle)")
                      if bare else ("reference", "load_err_m", "Load tracking error p_hat - p*"))
    pg.time_fig("error", f"{what} per axis (world) and its norm", "Background colour: the phase.", [
        ("x error [m]", [(R._get(src, key, col=0), "", "tab:red")]),
        ("y error [m]", [(R._get(src, key, col=1), "", "tab:green")]),
        ("z error [m]", [(R._get(src, key, col=2), "", "tab:blue")]),
        ("|error| [m]", [(R._get(src, key, fn=lambda y: np.linalg.norm(y, axis=1)), "", "k")])])
    pg.time_fig("cable", "Cable direction n (estimated, load -> vehicle) against the reference's n*",
                "n* = (g e3 + p*'')/|g e3 + p*''|, what the reference asks for; the angle between n and n*, and "
                "the swing from vertical.", [
                    ("n_x [-]", [(R._n_comp(0), "n_x", "tab:red"), (R._nstar_comp(0), "n*_x", "k")]),
                    ("n_y [-]", [(R._n_comp(1), "n_y", "tab:green"), (R._nstar_comp(1), "n*_y", "k")]),
                    ("angle(n, n*) [deg]", [(R._n_angle, "", "tab:purple")]),
                    ("swing from vertical [deg]", [(R._get("estimate", "swing_deg"), "", "tab:brown")])])
    has_true = any(d.get("b_true_n") is not None for d in datas)
    pg.time_fig("b_hat", "Thrust-disturbance estimate b_hat" + (" against the true b" if has_true else ""),
                "The estimate of the constant thrust disturbance b and its final value" +
                (", with the simulated plant's true b." if has_true else
                 "; the true b is not in this log (a real flight)."), [
                    ("b_hat [N]", [(R._get("controller", "b_hat_n"), "b_hat", "tab:purple"),
                                   (R._bhat_final, "final value", "0.5"),
                                   (R._b_true_line, "true b (the simulated plant's)", "tab:red")])], row_px=260)
    pg.time_fig("thrust", "Thrust and cable tension", "Commanded thrust U [N], the normalized thrust setpoint "
                "sent, and the estimated against the commanded cable tension.", [
                    ("thrust [N]", [(R._get("controller", "thrust_n"), "commanded thrust U", "tab:blue")]),
                    ("thrust setpoint [0..1]", [(R._get("setpoint", "thrust_norm"), "", "tab:cyan")]),
                    ("cable tension [N]", [(R._get("estimate", "tension_est_n"), "estimated", "tab:orange"),
                                           (R._get("controller", "tension_cmd_n"), "commanded", "k")])])
    deg = 180.0 / math.pi
    pg.time_fig("attitude", "Attitude and commanded body rates", "Roll and pitch of the vehicle (mocap), and the "
                "body-rate setpoints sent to the autopilot (FRD).", [
                    ("attitude [deg]", [(R._get("estimate", "roll_deg"), "roll", "tab:red"),
                                        (R._get("estimate", "pitch_deg"), "pitch", "tab:green")]),
                    ("rate setpoint [deg/s]", [
                        (R._get("setpoint", "rate_sp_frd_rad_s", col=0, fn=lambda y: y * deg), "roll rate p", "tab:red"),
                        (R._get("setpoint", "rate_sp_frd_rad_s", col=1, fn=lambda y: y * deg), "pitch rate q",
                         "tab:green"),
                        (R._get("setpoint", "rate_sp_frd_rad_s", col=2, fn=lambda y: y * deg), "yaw rate r",
                         "tab:blue")])], row_px=220)
    pg.setpoint_period()
    pg.ticks_by_cause(summaries)

    def fpt(stat):
        def g(d):
            w = _frames_per_tick_windows(d)
            return None if w is None else (w[0], w[1] if stat == "mean" else w[2])
        return g
    lat, itv = R._get("mocap", "latency_ms"), R._get("mocap", "interval_ms")
    pg.time_fig("timing_series", "Timing: mocap frames per tick, latency and capture intervals",
                "Frames consumed per tick as mean and maximum over each second, from 1 s after the first tick (the "
                "start-up burst left out; a log axis when a stall's burst dwarfs the rest); latency and intervals "
                "on an axis over the bulk of their values "
                "(0.5-99.5 %): zoom out (double-click) for the rest.", [
                    ("frames per tick [-]", [(fpt("mean"), "mean per second", "tab:gray"),
                                             (fpt("max"), "max per second", "tab:brown")]),
                    ("capture -> receive [ms]", [(lat, "", "tab:red")]),
                    ("capture interval [ms]", [(itv, "", "tab:green")])],
                yranges=[_frames_axis(datas), _robust(_series(datas, lat)), _robust(_series(datas, itv), floor=0.0)])
    roles = sorted({r for d in datas for r in (d.get("mocap") or {}).get("bodies", {})})
    cols = ("tab:blue", "tab:orange", "tab:green", "tab:red")
    tracked = [(R._body(r, "tracked", R._running_tracked), r, cols[i % 4]) for i, r in enumerate(roles)]
    ys = [y for g, _, _ in tracked for y in _series(datas, g)]
    low = min((float(np.nanmin(y)) for y in ys if np.isfinite(y).any()), default=100.0)
    pg.time_fig("health", "Health: mocap tracking, residuals, battery",
                "Share of the last 50 frames each body was tracked (axis from just under its lowest value to 100 %), "
                "marker residuals and battery voltage.", [
                    ("tracked, last 50 frames [%]", tracked),
                    ("residual [mm]", [(R._body(r, "residual_mm"), r, cols[i % 4]) for i, r in enumerate(roles)]),
                    ("battery [V]", [(R._battery, "", "tab:olive")])],
                yranges=[(max(0.0, min(low, 99.0) - 1.0), 100.5), None, None])
    return pg.figs


_CSS = ("body{font-family:sans-serif;max-width:1600px;margin:auto;padding:1em;color:#222}"
        "table{border-collapse:collapse;margin:0.4em 0 1em}td,th{border:1px solid #ccc;padding:3px 8px;"
        "font-size:13px;text-align:left;vertical-align:top}th{background:#f0f0f0}"
        "td:nth-child(-n+2){white-space:nowrap}"
        ".ok{background:#e6f4ea;border-left:6px solid #1e8e3e}.bad{background:#fce8e6;border-left:6px solid #d93025}"
        ".verdict{padding:0.7em 1em;font-size:17px;margin:0.5em 0}"
        ".grid{display:grid;grid-template-columns:repeat(auto-fit,minmax(700px,1fr));gap:1em}"
        ".fig{border:1px solid #ddd;padding:0.3em 0.5em;min-width:0}.fig.wide{grid-column:1/-1}"
        ".cap{font-size:13px;color:#444;margin:0.2em 0 0.4em}.dec{font-size:12px;color:#8a5a00}"
        "pre{background:#f6f6f6;padding:0.8em;overflow-x:auto;font-size:12px}.note{color:#b00;font-weight:bold}"
        ".phases span{display:inline-block;padding:1px 6px;margin:1px;border-radius:3px;font-size:12px}")
#: figures given the page's whole width
_WIDE = ("path", "error", "ticks")


def _key_rows(s: dict) -> list[list[str]]:
    rows = R._key_figures(s)
    li, mo = s.get("link") or {}, s.get("mocap") or {}
    if li.get("tick_rate_hz") is not None:
        tb = li.get("ticks_by_cause") or {}
        parts = [f"{k} {tb[k]}" for k in ("frame", "deadline", "grid", "unknown") if tb.get(k)]
        rows.append(["loop rate", f"{R._f(li.get('tick_rate_hz'), '{:.1f}')} Hz",
                     (li.get("rate_explained") or "") + (f" [ticks: {', '.join(parts)}]" if parts else "")])
    if mo:
        rows.append(["mocap", f"{R._f(mo.get('rate_hz'), '{:.1f}')} Hz",
                     (f"latency median {R._f(mo.get('latency_median_ms'), '{:.2f}')} ms, p99 "
                      f"{R._f(mo.get('latency_p99_ms'), '{:.2f}')} ms; {mo.get('frames_missing')} frames missing")])
    return rows


def write_interactive_html(summaries: list[dict], datas: list[dict], path: str | Path, text: str = "") -> Path:
    """The review page (module docstring) written to ``path``; returns it."""
    from plotly.offline import get_plotlyjs

    e = html.escape
    p = Path(path)
    figs = build_figures(datas, summaries)
    parts = ["<!doctype html><html><head><meta charset='utf-8'><title>slung flight review: "
             + e(" vs ".join(sm["file"] for sm in summaries)) + "</title>",
             f"<style>{_CSS}</style>",
             # plotly.js, once, inline: the page works offline (no CDN, no server)
             "<script type='text/javascript'>" + get_plotlyjs() + "</script></head><body>",
             "<h1>Flight review: " + e(" vs ".join(sm["file"] for sm in summaries)) + "</h1>"]
    for sm in summaries:
        v = str(sm.get("verdict") or "")
        cls = "ok" if v.startswith("COMPLETED") else "bad"
        when = f", started {sm['start_utc']} UTC" if sm.get("start_utc") else ""
        parts.append(f"<div class='verdict {cls}'><b>{e(sm['file'])}: {e(v)}</b></div>")
        parts.append(f"<p>{R._f(sm.get('duration_s'), '{:.1f}')} s, {sm.get('ticks')} ticks, clock "
                     f"{e(str(sm.get('clock')))}{e(when)}, slung {e(str((sm.get('versions') or {}).get('slung')))}</p>")
        if sm.get("truncated"):
            parts.append(f"<p class='note'>{e(str(sm['note']))}</p>")
        parts.append(R._html_table(["figure", "value", "against"], _key_rows(sm)))
        parts.append("<div class='phases'>phases: " + "".join(
            f"<span style='background:{R._PHASE_COLOURS.get(x['phase'], '#eee')}' title='{e(x['reason'])}'>"
            f"{e(x['phase'])} {R._f(x['t_s'], '{:.1f}')} s</span>" for x in sm.get("phases", [])) + "</div>")
        parts.append(R.html_phases(sm, "phases with their reasons"))
        parts.append(R.html_warnings(sm, when_none="none"))
    if len(datas) > 1:
        parts.append(f"<p>Time plots overlay the flights: {e(datas[0]['label'])} solid and phase-shaded, "
                     f"{e(datas[1]['label'])} dashed with its phase changes dotted.</p>")
    parts.append("<h2>Figures</h2><p class='cap'>Zoom by dragging, double-click to zoom out, hover for values, "
                 "click a legend entry to hide a series. Series longer than "
                 f"{MAX_POINTS} samples are drawn decimated (each bucket's minimum and maximum kept, so spikes "
                 "stay); <code>slung review --json / --csv</code> have every sample.</p><div class='grid'>")
    config = {"responsive": True, "displaylogo": False, "toImageButtonOptions": {"format": "png", "scale": 2}}
    for name, cap, fig, dec in figs:
        div = fig.to_html(full_html=False, include_plotlyjs=False, config=config, div_id=f"fig-{name}")
        parts.append(f"<div class='fig{' wide' if name in _WIDE else ''}'>{div}<p class='cap'>{e(cap)}</p>"
                     + (f"<p class='dec'>decimated for display (at most {MAX_POINTS} points per series)</p>"
                        if dec else "") + "</div>")
    parts.append("</div>")
    return R.finish_html(parts, text, p)
