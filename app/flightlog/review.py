"""Post-flight review of a flight log: what happened, was it healthy.

    from app.flightlog import read_log
    from app.flightlog.review import summarize, format_summary, figure_data, write_figures, write_html, write_csv

    log = read_log("flight_logs/2026-12-16T07-30-00Z_bench.mcap")
    s = summarize(log)                 # JSON-ready dict: phases, events, tracking per phase, b_hat, health
    print(format_summary(s))           # the terminal tables (units in every header)
    data = figure_data(log)            # every figure's series as data (what --json writes)
    pngs = write_figures([data], "out")          # PNG files; two flights: write_figures([a, b], ...)
    write_html([s], pngs, "out/report.html")     # one self-contained page (PNG embedded as base64)
    write_csv(log, "out/csv")          # every channel as CSV, units in the column names

Times are seconds from the first tick of the log (``t [s]``). Quantities:

* tracking error: ``|p_hat - p*|`` from ``/reference`` (estimated load position minus the
  reference), per phase: rms, max and final value [m]; for a bare vehicle (no load) the
  vehicle's own, ``|P_hat - P*|`` from ``/controller`` (``vehicle_pos_est_m - vehicle_ref_m``);
* swing: angle of the estimated cable direction n from vertical [deg]; tension: the
  estimator's cable tension [N]; a slack event is the estimated vehicle-load distance dropping
  below ``d - 1 cm`` in a slung-load phase (d from the log's configuration);
* verdict and bounds: the flight's stated bounds (from the log's configuration: the tracking
  bound ``max_tracking_error_m``, the health bounds ``watchdog``, :mod:`app.core.health`) next
  to the figures the flight code measured against them, found by running the same detectors
  (:class:`app.core.health.HealthMonitor`, :class:`app.core.tracking_bound.TrackingBound`) on
  the logged estimate, reference and setpoints of the slung-load phases; the verdict is
  "COMPLETED" only for a flight that reached the mission's end without a failsafe *and* stayed
  inside every bound;
* b_hat: final value, and the time from the start of the hand-over until it stays within 10 %
  of its final value ("time to 90 %");
* mocap: frame rate, frame-number gaps, the longest interval between capture times, capture ->
  receive latency (receive time minus capture time minus the capture clock offset), residuals
  and the share of frames each body was tracked;
* link: setpoint rate, the longest gap between setpoints, refused commands, status texts, and
  the period jitter: on a fixed grid ``|period - 1/rate|``; when the loop ticks on each mocap
  frame (and at the fixed rate without one) the spacing is uneven by design, so the jitter is
  the loop's own figure, each tick's start behind its due time (``/telemetry/loop_summary``);
  loop: overruns reported by the runtime (``/telemetry/loop``) and setpoint gaps over 1.5
  periods of the loop's rate; battery: first and last voltage and remaining charge;
* inner loop: the take-off identification of the vehicle's rate loop
  (:mod:`app.core.inner_loop_takeoff`): its lines (the fits, the attitude gain and law time
  scale flown, or the refusal) from the flight computer's events in ``/controller``, and the
  attitude gain, the attitude prediction's rate lag and the law's time scale flown at the
  first and the last tick (``attitude_k_rp_1_s``, ``rate_lag_s``, ``law_time_s``, the cable gains
  ``law_k_th_1_s``, ``law_k_om_1_s``).

A log that stops early is reviewed as far as it goes. When its disk failed in flight, the
recorder's record at its end (``FlightLog.loss``) gives ``summary["loss"]``: what failed and
when, the messages on disk and lost, the flight's real length, the phases after the log stops
and the flight's own figures (kept in memory over the whole flight); the recorder's line then
counts what reached the disk and what was lost. A log that stops without such a record says so,
and that what came after is not known. Every series of a channel has one value per message: a
message that lacks a field, or holds something else (null, a vector of another length, a
string), is a missing sample (NaN), and a mocap body missing from a frame is untracked in it.
"""

from __future__ import annotations

import base64
import csv
import html
import json
import math
import re
from pathlib import Path

import numpy as np

from app.core.params import G_M_S2
from app.core.phases import AFTER_SLUNG_FAILSAFES as _AFTER_SLUNG
from app.flightlog.reader import FlightLog
from app.plumbing.jsonsafe import json_safe
from app.plumbing.stats import percentile

SLUNG = ("handover", "track", "hover", "setdown")
#: the failsafes after the slung-load phases whose swing the flight code logs
AFTER_SLUNG_FAILSAFES = tuple(p.value for p in _AFTER_SLUNG)
_PHASE_COLOURS = {"preflight": "#dddddd", "takeoff": "#cfe3ff", "liftoff": "#b8d4ff", "settle": "#d9f2d9",
                  "handover": "#fff2b3", "track": "#ffe0c2", "hover": "#ffd6e7", "setdown": "#e6d9ff",
                  "release": "#d6f5f5", "aside": "#e0e0ff", "land": "#cce0cc", "hold": "#ffc9c9",
                  "failsafe_land": "#ff9e9e", "done": "#eeeeee", "refused": "#ff8080"}


def _t0(log: FlightLog) -> int:
    tk = log.get("/tick")
    if tk is not None and len(tk):
        return int(tk.t_ns[0])
    return int(log.start_ns or 0)


def _cable_length(log: FlightLog) -> float:
    cfg = log.metadata.get("slung", {}).get("config") or {}
    return float((cfg.get("system") or {}).get("cable_length_m", 0.5))


def _phases(log: FlightLog, t0: int, t_end_s: float) -> list[dict]:
    ph = log.get("/phase")
    out = []
    for t, r in zip(ph.log_time_list, ph.records, strict=False) if ph else ():
        t = r.get("t_ns", t)
        if isinstance(t, int) and isinstance(r.get("phase"), str):
            out.append({"t_s": (t - t0) * 1e-9, "phase": r["phase"], "reason": str(r.get("reason") or "")})
    for i, p in enumerate(out):
        p["end_s"] = out[i + 1]["t_s"] if i + 1 < len(out) else t_end_s
        p["duration_s"] = p["end_s"] - p["t_s"]
    return out


def _phase_at(phases: list[dict], t_s: np.ndarray) -> np.ndarray:
    """The phase in force at each time (a phase starts at the tick that entered it)."""
    names = np.array([""] * len(t_s), dtype=object)
    for p in phases:
        names[t_s >= p["t_s"] - 1e-12] = p["phase"]
    return names


def _is_num(x) -> bool:
    return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, (bool, np.bool_))


def _floats(col: np.ndarray) -> np.ndarray:
    """A logged number field (:meth:`ChannelData.field`) as (N,) float, whatever some messages
    hold instead: null, nothing, a list, a string, a boolean -> NaN."""
    if col.dtype != object and col.dtype != bool and col.ndim == 1:
        return col.astype(float)
    n = col.shape[0] if col.ndim else 0
    out = np.full(n, math.nan)
    if col.dtype == object and col.ndim == 1:
        for i, v in enumerate(col):
            if _is_num(v):
                out[i] = float(v)
    return out


def _ints(col: np.ndarray) -> np.ndarray | None:
    """A logged integer field (times, counters) as int64, or None when some messages lack it
    (then :func:`_floats`: NaN where missing)."""
    return col if col.dtype == np.int64 and col.ndim == 1 else None


def _vecs(col: np.ndarray, k: int = 3) -> np.ndarray:
    """A logged k-vector field as (N, k) float, whatever some messages hold instead (null,
    nothing, a vector of another length, a number, a string): a row of NaN. A field that is null
    in every message reads as (N,) NaN; this is (N, k) NaN."""
    n = col.shape[0] if col.ndim else 0
    if col.dtype != object and col.dtype != bool and col.ndim == 2 and col.shape[1] == k:
        return col.astype(float)
    out = np.full((n, k), math.nan)
    if col.dtype == object and col.ndim == 1:
        for i, v in enumerate(col):
            if isinstance(v, (list, tuple)) and len(v) == k:
                out[i] = [float(x) if _is_num(x) else math.nan for x in v]
    return out




def _tracking_per_phase(phases: list[dict], t_s: np.ndarray, err_m: np.ndarray) -> list[dict]:
    """rms, max and final of ``|err_m|`` per phase (the rows of a tracking table)."""
    err = np.linalg.norm(err_m, axis=1)
    ph = _phase_at(phases, t_s)
    rows = []
    for p in phases:
        m = (ph == p["phase"]) & (t_s >= p["t_s"] - 1e-12) & np.isfinite(err)
        if p is not phases[-1]:
            m &= t_s < p["end_s"] - 1e-12
        if m.any():
            e = err[m]
            rows.append({"phase": p["phase"], "t_s": p["t_s"], "samples": int(m.sum()),
                         "rms_m": float(np.sqrt(np.mean(e * e))), "max_m": float(e.max()), "final_m": float(e[-1])})
    return rows


def _stat_max(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(x.max()) if x.size else math.nan


def _stat_min(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(x.min()) if x.size else math.nan


# --------------------------------------------------------------------------------------------
# figure data: every series the figures draw (and --json writes)


def _b_true(log: FlightLog) -> float | None:
    """The thrust disturbance b of the simulated plant, where the log knows it: the scenario's
    ``[disturbance] thrust_bias_n`` in the log's mission source (``slung simulate``, or
    ``slung bench`` flying its scenario); None for a real flight."""
    src = (log.metadata.get("slung", {}) or {}).get("mission_source") or {}
    dist = src.get("disturbance") if isinstance(src, dict) else None
    if isinstance(dist, dict) and _is_num(dist.get("thrust_bias_n")) and not dist.get("schedule"):
        return float(dist["thrust_bias_n"])
    return None


def _robust_ylim(ax, y, lo_q: float = 0.5, hi_q: float = 99.5, floor=None, ceil=None) -> None:
    """The y-axis over the bulk of ``y`` (percentiles), so that one spike does not flatten the rest."""
    v = np.asarray(y, float)
    v = v[np.isfinite(v)]
    if v.size < 10:
        return
    lo, hi = np.percentile(v, [lo_q, hi_q])
    pad = max(0.1 * (hi - lo), 1e-6)
    lo, hi = lo - pad, hi + pad
    if floor is not None:
        lo = max(lo, floor)
    if ceil is not None:
        hi = min(hi, ceil)
    if hi > lo:
        ax.set_ylim(lo, hi)


def _n_frames(tick: dict) -> int:
    """The frames a ``/tick`` record took (0 where its ``frame_numbers`` is not a list)."""
    v = tick.get("frame_numbers")
    return len(v) if isinstance(v, list) else 0


def figure_data(log: FlightLog) -> dict:
    """The series of every figure, as arrays (times in s from the first tick)."""
    t0 = _t0(log)
    d: dict = {"label": Path(log.path).name, "truncated": log.truncated, "note": log.note}
    tk = log.get("/tick")
    t_end = ((int(tk.t_ns[-1]) - t0) * 1e-9) if tk is not None and len(tk) else log.duration_s
    d["t_end_s"] = t_end
    d["phases"] = _phases(log, t0, t_end)
    if tk is not None and len(tk):
        # what started each tick (None in logs from before it was recorded) and the frames it took
        d["tick"] = {"t_s": (tk.t_ns - t0) * 1e-9,
                     "cause": [c if isinstance(c := r.get("cause"), str) else None for r in tk.records],
                     "frames": np.array([_n_frames(r) for r in tk.records], float)}
    # every series of a channel has one value per message (NaN where a message lacks it or holds
    # something else), so the arrays of one channel always line up with its times
    ref = log.get("/reference")
    if ref is not None and len(ref):
        d["reference"] = {"t_s": (ref.t_ns - t0) * 1e-9, "load_ref_m": _vecs(ref.field("load_ref_m")),
                          "load_err_m": _vecs(ref.field("load_err_m")), "phase": ref.field("phase")}
        gv = _vecs(ref.field("load_ref_acc_m_s2")) + np.array([0.0, 0.0, G_M_S2])
        with np.errstate(invalid="ignore", divide="ignore"):
            d["reference"]["n_star"] = gv / np.linalg.norm(gv, axis=1, keepdims=True)
    est = log.get("/estimate")
    if est is not None and len(est):
        q = _vecs(est.field("vehicle_quat_wxyz"), 4)
        w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
        roll = np.degrees(np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)))
        pitch = np.degrees(np.arcsin(np.clip(2 * (w * y - z * x), -1, 1)))
        n = _vecs(est.field("cable_dir"))
        d["estimate"] = {"t_s": (est.t_ns - t0) * 1e-9, "load_pos_m": _vecs(est.field("load_pos_m")),
                         "vehicle_pos_m": _vecs(est.field("vehicle_pos_meas_m")), "cable_dir": n,
                         "swing_deg": np.degrees(np.arccos(np.clip(n[:, 2], -1, 1))),
                         "cable_dist_m": _floats(est.field("cable_dist_m")),
                         "tension_est_n": _floats(est.field("tension_est_n")),
                         "roll_deg": roll, "pitch_deg": pitch}
    d["b_true_n"] = _b_true(log)
    ctl = log.get("/controller")
    if ctl is not None and len(ctl):
        d["controller"] = {"t_s": (ctl.t_ns - t0) * 1e-9, "b_hat_n": _floats(ctl.field("b_hat_n")),
                           "thrust_n": _floats(ctl.field("thrust_n")),
                           "tension_cmd_n": _floats(ctl.field("tension_cmd_n"))}
        if "vehicle_ref_m" in ctl.fields():  # a bare vehicle: the reference is the vehicle's own
            # (null in the ticks without one: before take-off, or throughout a flight that never got
            # that far, such as a vehicle whose tracking flaps on the floor)
            ref_v, pos_v = _vecs(ctl.field("vehicle_ref_m")), _vecs(ctl.field("vehicle_pos_est_m"))
            have = np.isfinite(ref_v).all(axis=1)
            if have.any():
                d["vehicle_reference"] = {"t_s": ((ctl.t_ns - t0) * 1e-9)[have], "vehicle_ref_m": ref_v[have],
                                          "vehicle_err_m": (pos_v - ref_v)[have]}
    sp = log.get("/setpoint")
    if sp is not None and len(sp):
        sent = _ints(sp.field("sent_ns"))
        period = np.diff(sent) * 1e-6 if sent is not None else np.diff(_floats(sp.field("sent_ns"))) * 1e-6
        d["setpoint"] = {"t_s": (sp.t_ns - t0) * 1e-9, "thrust_norm": _floats(sp.field("thrust_norm")),
                         "rate_sp_frd_rad_s": _vecs(sp.field("rate_sp_frd_rad_s")),
                         "period_ms": np.concatenate([[math.nan], period]),
                         "frames_in_tick": _floats(sp.field("frames_in_tick"))}
    mf = log.get("/mocap/frames")
    if mf is not None and len(mf):
        cap_i, recv_i = _ints(mf.field("capture_time_us")), _ints(mf.field("recv_ns"))
        cap_us = cap_i if cap_i is not None else _floats(mf.field("capture_time_us"))
        # a frame's time: its receipt as recorded (the message's log time when the field is missing)
        recv = recv_i if recv_i is not None else np.where(np.isfinite(_floats(mf.field("recv_ns"))),
                                                          _floats(mf.field("recv_ns")), mf.t_ns.astype(float))
        off_s = 0.0
        clk = log.get("/telemetry/mocap_clock")
        if clk is not None and len(clk):
            offs = _floats(clk.field("capture_clock_offset_s"))
            if np.isfinite(offs).any():
                off_s = float(np.nanmedian(offs))
        lat_ms = (recv - cap_us * 1000) * 1e-6 - off_s * 1e3
        # per body one value per frame: a body missing from a frame is untracked in it
        roles: dict[str, dict] = {}
        for i, r in enumerate(mf.records):
            bodies = r.get("bodies")
            for b in bodies if isinstance(bodies, list) else ():
                if not isinstance(b, dict) or not isinstance(b.get("role"), str):
                    continue
                e = roles.get(b["role"])
                if e is None:
                    e = roles[b["role"]] = {"tracked": np.zeros(len(mf), bool),
                                            "residual_mm": np.full(len(mf), math.nan)}
                e["tracked"][i] = bool(b.get("tracked"))
                e["residual_mm"][i] = float(b["residual_mm"]) if _is_num(b.get("residual_mm")) else math.nan
        d["mocap"] = {"t_s": (recv - t0) * 1e-9, "frame_number": _floats(mf.field("frame_number")),
                      "capture_s": cap_us * 1e-6, "latency_ms": lat_ms,
                      "interval_ms": np.concatenate([[math.nan], np.diff(cap_us) * 1e-3]),
                      "bodies": roles}
    bat = log.get("/telemetry/battery")
    if bat is not None and len(bat):
        d["battery"] = {"t_s": (bat.t_ns - t0) * 1e-9, "voltage_v": _floats(bat.field("voltage_v"))}
    return d


def align(data: dict, phase: str) -> dict:
    """``data`` with time zero moved to the first entry into ``phase`` (so two flights of the
    same mission line up at, e.g., the start of tracking); ValueError when the flight never
    entered it."""
    t = next((p["t_s"] for p in data["phases"] if p["phase"] == phase), None)
    if t is None:
        raise ValueError(f"{data['label']} never entered phase {phase!r} "
                         f"(its phases: {', '.join(dict.fromkeys(p['phase'] for p in data['phases']))})")

    def shift(obj):
        if isinstance(obj, dict):
            return {k: (v - t if k in ("t_s", "end_s") else shift(v)) for k, v in obj.items()}
        if isinstance(obj, list):
            return [shift(v) for v in obj]
        return obj

    out = shift(data)
    out["time_axis"] = f"time since the start of {phase} [s]"
    out["t_end_s"] = data["t_end_s"] - t
    out["label"] = data["label"]
    return out


# --------------------------------------------------------------------------------------------
# the summary


def _bhat_t90(t: np.ndarray, b: np.ndarray, t_start: float) -> tuple[float, float]:
    """(final b_hat, time from t_start until b_hat stays within 10 % of its final value)."""
    m = (t >= t_start) & np.isfinite(b)
    if not m.any():
        return math.nan, math.nan
    tt, bb = t[m], b[m]
    final = float(bb[-1])
    band = 0.1 * max(abs(final - bb[0]), 1e-12)
    out = np.nonzero(np.abs(bb - final) > band)[0]
    if out.size == 0:
        return final, 0.0
    i = out[-1] + 1
    return final, (float(tt[i] - t_start) if i < tt.size else math.nan)


def _utc(t_ns: int) -> str:
    import datetime as _dt

    return _dt.datetime.fromtimestamp(t_ns * 1e-9, _dt.UTC).strftime("%Y-%m-%d %H:%M:%S")


def summarize(log: FlightLog) -> dict:
    """The review summary (module docstring) as a JSON-ready dict."""
    d = figure_data(log)
    t0 = _t0(log)
    phases = d["phases"]
    meta = log.metadata.get("slung", {})
    s: dict = {"file": Path(log.path).name, "truncated": log.truncated, "note": log.note,
               "size_bytes": log.size_bytes, "messages": log.message_count,
               "clock": (meta.get("clock") or {}).get("flight_clock") or (meta.get("clock") or {}).get("log_time"),
               "start_utc": _utc(log.log_minus_flight_ns + t0) if log.log_minus_flight_ns else None,
               "versions": {k: (meta.get("versions") or {}).get(k) for k in ("slung", "slung_git")},
               "duration_s": d["t_end_s"], "ticks": len(log["/tick"]) if "/tick" in log else 0}
    s["has_load"] = bool((meta.get("config") or {}).get("has_load", True))
    s["phases"] = [{k: p[k] for k in ("t_s", "phase", "duration_s", "reason")} for p in phases]
    s["final_phase"] = phases[-1]["phase"] if phases else None
    s["bounds"] = _bounds(log, t0) if s["has_load"] else {}
    s["verdict"] = _verdict(s, meta)
    s["events"] = [{"t_s": (int(e["t_ns"]) - t0) * 1e-9, "kind": str(e.get("kind")), "severity": str(e.get("severity")),
                    "text": str(e.get("text"))} for e in log.events
                   if isinstance(e.get("t_ns"), int) and e.get("kind") != "phase"]
    s["events"].sort(key=lambda e: e["t_s"])  # stable: same-time events keep the file's order
    # tracking per phase: the load's, and a bare vehicle's own
    s["inner_loop"] = _inner_loop(log, t0)
    s["tracking"] = (_tracking_per_phase(phases, d["reference"]["t_s"], d["reference"]["load_err_m"])
                     if "reference" in d else [])
    vr = d.get("vehicle_reference")
    s["vehicle_tracking"] = _tracking_per_phase(phases, vr["t_s"], vr["vehicle_err_m"]) if vr else []
    # cable
    cab: dict = {"cable_length_m": _cable_length(log)}
    if "estimate" in d:
        e = d["estimate"]
        ph = _phase_at(phases, e["t_s"])
        slung = np.isin(ph, SLUNG)
        cab["max_swing_deg"] = _stat_max(e["swing_deg"][slung]) if slung.any() else math.nan
        cab["min_tension_n"] = _stat_min(e["tension_est_n"][slung]) if slung.any() else math.nan
        slack = slung & (e["cable_dist_m"] < cab["cable_length_m"] - 0.01)
        starts = np.nonzero(slack & ~np.concatenate([[False], slack[:-1]]))[0]
        cab["slack_events"] = int(starts.size)
        cab["slack_at_s"] = [float(e["t_s"][i]) for i in starts[:10]]
    s["cable"] = cab
    # b_hat
    bh: dict = {}
    if "controller" in d:
        c = d["controller"]
        hand = [p["t_s"] for p in phases if p["phase"] == "handover"]
        t_start = hand[0] if hand else 0.0
        final, t90 = _bhat_t90(c["t_s"], c["b_hat_n"], t_start)
        bh = {"final_n": final, "from_s": t_start, "t90_s": t90, "max_abs_n": _stat_max(np.abs(c["b_hat_n"]))}
    if d.get("b_true_n") is not None:
        bh["true_n"] = d["b_true_n"]  # the simulated plant's, where the log knows it
    s["b_hat"] = bh
    # mocap health
    mo: dict = {}
    if "mocap" in d:
        m = d["mocap"]
        span = float(m["capture_s"][-1] - m["capture_s"][0]) if m["capture_s"].size > 1 else math.nan
        fn = m["frame_number"]
        gaps = np.diff(fn) - 1 if fn.size > 1 else np.zeros(0)
        mo = {"frames": int(fn.size), "rate_hz": (fn.size - 1) / span if span and span > 0 else math.nan,
              "frame_gaps": int((gaps > 0).sum()), "frames_missing": int(gaps[gaps > 0].sum()),
              "max_interval_ms": _stat_max(m["interval_ms"]),
              "latency_median_ms": percentile(m["latency_ms"], 50), "latency_p99_ms": percentile(m["latency_ms"], 99),
              "latency_max_ms": _stat_max(m["latency_ms"]),
              "bodies": {k: {"tracked_pct": 100.0 * float(v["tracked"].mean()),
                             "residual_median_mm": percentile(v["residual_mm"], 50),
                             "residual_max_mm": _stat_max(v["residual_mm"])} for k, v in m["bodies"].items()}}
    s["mocap"] = mo
    # link and loop
    li: dict = {}
    lp = log.get("/telemetry/loop")
    summ = log.get("/telemetry/loop_summary")
    summary = summ.records[-1] if summ is not None and len(summ) else {}
    rate_cfg = summary.get("rate_hz")
    if rate_cfg is None and lp is not None and len(lp) and "rate_hz" in lp.fields():
        rate_cfg = lp.records[-1].get("rate_hz")
    if "setpoint" in d:
        sp = d["setpoint"]
        per = sp["period_ms"][1:]
        # the loop's fixed rate when the log has it (the median period otherwise)
        nominal = 1e3 / float(rate_cfg) if rate_cfg else (float(np.median(per)) if per.size else math.nan)
        rate = (sp["t_s"].size - 1) / float(sp["t_s"][-1] - sp["t_s"][0]) if sp["t_s"].size > 1 else math.nan
        woken = summary.get("tick_on_frame")
        if woken is None:  # a log cut short (no summary): ticking on frames shows as extra ticks
            woken = bool(rate_cfg) and rate > 1.1 * float(rate_cfg)
        li = {"setpoints": int(sp["t_s"].size), "rate_hz": rate, "period_nominal_ms": nominal,
              "tick_on_frame": bool(woken), "gap_max_ms": _stat_max(per),
              # gaps the fixed-rate schedule should not leave: past 1.5 periods
              "late_ticks": int((per > 1.5 * nominal).sum()) if per.size else 0}
        if woken:
            # ticks start on frames and at the deadline: their spacing is uneven by design, so
            # the jitter is each tick's start behind its due time (the loop's own figure)
            li.update(jitter_basis="tick start behind its due time (frame or deadline)",
                      jitter_p99_ms=summary.get("period_jitter_p99_ms", math.nan), jitter_max_ms=math.nan)
        else:
            jit = np.abs(per - nominal)
            li.update(jitter_basis="|setpoint period - 1/rate|", jitter_p99_ms=percentile(jit, 99),
                      jitter_max_ms=_stat_max(jit))
    li["refused"] = sum(1 for e in s["events"] if e["kind"] == "refused" or "refused" in e["text"].lower())
    st = log.get("/telemetry/status_text")
    li["status_texts"] = [{"t_s": (int(t) - t0) * 1e-9, "severity": r.get("severity"), "text": r.get("text")}
                          for t, r in zip(st.t_ns, st.records, strict=False)] if st else []
    if lp is not None and len(lp):
        last = lp.records[-1]
        li["loop_overruns"] = last.get("overruns")
        li["loop_max_late_ms"] = _stat_max(_floats(lp.field("max_late_ms"))) if "max_late_ms" in lp.fields() else None
    li.update(_tick_causes(log, summary, rate_cfg, mo, li.get("tick_on_frame"), li.get("loop_overruns")))
    s["link"] = li
    ba: dict = {}
    bat = log.get("/telemetry/battery")
    if bat is not None and len(bat):
        v = _floats(bat.field("voltage_v"))
        rem = None
        for k, scale in (("remaining_pct", 1.0), ("remaining_frac", 100.0)):
            if k in bat.fields():
                rr = _floats(bat.field(k)) * scale
                rem = (float(rr[0]), float(rr[-1]))
                break
        ba = {"voltage_first_v": float(v[0]), "voltage_last_v": float(v[-1]), "voltage_min_v": _stat_min(v),
              "remaining_first_pct": rem[0] if rem else None, "remaining_last_pct": rem[1] if rem else None}
    s["battery"] = ba
    rs = log.get("/flightlog/stats")
    if rs is not None and len(rs):
        s["recorder"] = {k: rs.records[-1].get(k) for k in ("written", "dropped", "write_errors")}
        if log.truncated and log.loss is None:  # its last report, from before the log stops
            s["recorder"]["last_report_s"] = (int(rs.t_ns[-1]) - t0) * 1e-9
    loss = log.loss
    if loss is not None:
        # what the recorder could say at the end: it replaces its last report from before the failure
        s["recorder"] = {"written": loss.get("messages_on_disk"), "dropped": loss.get("calls_dropped"),
                         "write_errors": loss.get("write_errors"), "lost": loss.get("messages_lost")}
        fl = loss.get("flight") if isinstance(loss.get("flight"), dict) else {}
        s["loss"] = {k: loss.get(k) for k in ("state", "kind", "error", "errno", "after_s", "messages_on_disk",
                                              "messages_lost", "calls_dropped", "write_errors")}
        s["loss"]["flight"] = fl
        s["loss"]["phases_after_log"] = [p for p in fl.get("phases") or () if isinstance(p, dict)
                                         and isinstance(p.get("t_s"), (int, float)) and p["t_s"] > d["t_end_s"] + 1e-9]
    return json_safe(s, 9)


_FAILSAFE_PHASES = ("hold", "failsafe_land", "pilot", "refused")


def _tick_causes(log: FlightLog, loop_summary: dict, rate_cfg, mocap: dict, woken, overruns=None) -> dict:
    """What started the ticks, counted, and the loop rate explained by it: ``ticks_by_cause``
    (frame, deadline, grid; unknown), ``tick_cause_basis`` (where the counts come from),
    ``tick_rate_hz`` (ticks over the span from the first to the last) and ``rate_explained``
    (one sentence). The counts come from each ``/tick``'s ``cause`` (logs from this version on),
    else from the loop's own count at the end (``/telemetry/loop_summary`` ``frame_ticks``),
    else a fixed grid where the log says so (simulated time; a loop that did not tick on frames:
    ``woken`` False), else from whether a tick consumed a frame, an estimate said so."""
    from app.flightlog.schemas import TICK_CAUSES

    tk = log.get("/tick")
    if tk is None or not len(tk):
        return {}
    n = len(tk)
    span = (int(tk.t_ns[-1]) - int(tk.t_ns[0])) * 1e-9 if n > 1 else math.nan
    rate = (n - 1) / span if span and span > 0 else math.nan
    recorded = [r.get("cause") for r in tk.records]
    counts = {k: 0 for k in TICK_CAUSES}
    if any(c in TICK_CAUSES for c in recorded):
        for c in recorded:
            if c in counts:
                counts[c] += 1
        basis = "recorded with each tick, /tick cause"
    elif isinstance(loop_summary.get("frame_ticks"), int) and isinstance(loop_summary.get("ticks"), int):
        woken = loop_summary.get("tick_on_frame")
        ft, tt = int(loop_summary["frame_ticks"]), int(loop_summary["ticks"])
        if woken:
            counts.update(frame=ft, deadline=max(tt - ft, 0))
        else:
            counts["grid"] = tt
        n = tt
        basis = "the loop's own count at the end, /telemetry/loop_summary (an older log: the cause is not recorded per tick)"
    elif log.metadata.get("slung", {}).get("clock", {}).get("log_time") == "simulated":
        counts["grid"] = n
        basis = "simulated time, a fixed grid (an older log: the cause is not recorded per tick)"
    elif woken is False:
        counts["grid"] = n
        basis = "a fixed-grid loop (an older log: the cause is not recorded per tick)"
    else:
        fr = [_n_frames(r) for r in tk.records]
        woke = sum(1 for x in fr if x)
        counts.update(frame=woke, deadline=n - woke)
        basis = ("not recorded (an older log): estimated from whether a tick consumed a frame (a tick on "
                 "the deadline that found a frame counts as a frame tick)")
    known = sum(counts.values())
    out = {"ticks_by_cause": {**counts, "unknown": max(n - known, 0)}, "tick_cause_basis": basis,
           "tick_rate_hz": rate}
    per_s = {k: (v / span if span and span > 0 else math.nan) for k, v in counts.items()}
    out["tick_rate_by_cause_hz"] = per_s
    if not (_is_num(rate_cfg) and rate_cfg):  # simulated time: the scenario's control rate
        rate_cfg = (log.metadata.get("slung", {}).get("simulation") or {}).get("control_rate_hz")
    cfg = f"{float(rate_cfg):g} Hz" if _is_num(rate_cfg) and rate_cfg else "its configured rate"
    frames = f"{mocap['rate_hz']:.1f} Hz" if _is_num(mocap.get("rate_hz")) and math.isfinite(mocap["rate_hz"]) \
        else "the mocap rate"
    if counts["frame"] or counts["deadline"]:
        period = f"{1e3 / float(rate_cfg):.3g} ms" if _is_num(rate_cfg) and rate_cfg else "a period"
        text = (f"loop {_f(rate, '{:.1f}')} Hz with {cfg} configured: it ticks on each mocap frame "
                f"({counts['frame']} ticks, {_f(per_s['frame'], '{:.1f}')} Hz; frames at {frames}) and on the {cfg} "
                f"deadline when no frame came within {period} of the previous tick's due time ({counts['deadline']} "
                f"ticks, {_f(per_s['deadline'], '{:.1f}')} Hz)")
        nominal = float(rate_cfg) if _is_num(rate_cfg) and rate_cfg else math.nan
        if rate > 1.1 * nominal:
            text += (": a tick on every frame, and a deadline tick in each gap between frames longer than a period, "
                     "add up to more ticks than the configured rate")
        elif rate < 0.9 * nominal:
            text += (": fewer ticks than the configured rate, the loop fell behind"
                     + (f" ({overruns} overruns)" if isinstance(overruns, int) and overruns else "")
                     + ", taking several frames per tick")
        elif math.isfinite(nominal):
            text += ": together about the configured rate"
        out["rate_explained"] = text
    elif counts["grid"]:
        out["rate_explained"] = (f"loop {_f(rate, '{:.1f}')} Hz on its fixed {cfg} grid ({counts['grid']} ticks); "
                                 f"each tick takes the mocap frames ({frames}) that came since the last")
    return out


def _bounds(log: FlightLog, t0: int) -> dict:
    """The stated bounds next to their figures (module docstring): the flight code's own
    detectors run again on the logged slung-load ticks."""
    from app.core.health import HealthBounds, HealthMonitor
    from app.core.tracking_bound import TrackingBound

    cfg = log.metadata.get("slung", {}).get("config") or {}
    wd, note = cfg.get("watchdog"), None
    try:
        hb = HealthBounds(**{**wd, "oscillation_band_hz": tuple(wd["oscillation_band_hz"])}) if isinstance(wd, dict) \
            else HealthBounds()
        if not isinstance(wd, dict):
            note = "the log's configuration states no health bounds (an older log): the defaults are shown"
    except (TypeError, ValueError, KeyError) as e:
        hb, note = HealthBounds(), f"the log's health bounds do not read ({e}): the defaults are shown"

    def num(k, default):
        v = cfg.get(k, default)
        return float(v) if _is_num(v) else default
    tb = TrackingBound(num("max_tracking_error_m", 0.1), num("tracking_error_persist_s", 1.0))
    est, ref, sp = log.get("/estimate"), log.get("/reference"), log.get("/setpoint")
    hm = HealthMonitor(hb)
    if est is not None and ref is not None and sp is not None:
        n_at = {r.get("t_ns"): r.get("cable_dir") for r in est.records if r.get("load_ok", True)}
        w_at = {r.get("t_ns"): r.get("rate_sp_frd_rad_s") for r in sp.records}
        for r in ref.records:
            t, ph = r.get("t_ns"), r.get("phase")
            if ph not in SLUNG or not isinstance(t, int):
                continue
            n, w, a, e = n_at.get(t), w_at.get(t), r.get("load_ref_acc_m_s2"), r.get("load_err_m")
            if not all(isinstance(v, list) and len(v) == 3 and all(_is_num(x) for x in v) for v in (n, w, a, e)):
                continue
            err = math.sqrt(sum(float(x) * float(x) for x in e))
            ts = (t - t0) * 1e-9
            if ph == "track":
                tb.update(ts, err)
            hm.update(ts, n, a, err, w)
    ctl = log.get("/controller")
    if ctl is not None:  # the swing in a failsafe after the slung-load phases, as the flight code logged it
        for r in ctl.records:
            t, sw = r.get("t_ns"), r.get("swing_deg")
            if r.get("phase") in AFTER_SLUNG_FAILSAFES and isinstance(t, int) and _is_num(sw) and math.isfinite(sw) \
                    and not hm.max_swing_after_deg >= sw:
                hm.max_swing_after_deg, hm.max_swing_after_t_s = float(sw), (t - t0) * 1e-9
    out = hm.figures()
    out.update(tracking_error_max_m=tb.max_error_m, max_tracking_error_bound_m=tb.bound_m,
               tracking_error_persist_s=tb.persist_s, tracking_violation=tb.text, note=note)
    return out


def _verdict(s: dict, meta: dict) -> str:
    """COMPLETED only at the mission's end, without a failsafe, inside every bound."""
    land_after = (meta.get("mission") or {}).get("land_after", True)
    end = "done" if land_after is not False else "hover"
    names = [p["phase"] for p in s["phases"]]
    why = []
    if s.get("final_phase") != end:
        why.append(f"ended in {s.get('final_phase')} (the mission ends in {end})")
    fs = [p for p in s["phases"] if p["phase"] in _FAILSAFE_PHASES]
    if fs:
        why.append(f"failsafe at {fs[0]['t_s']:.2f} s: {fs[0]['phase']}: {fs[0]['reason']}")
    b = s.get("bounds") or {}
    if b.get("tracking_violation"):
        why.append(b["tracking_violation"])
    if b.get("left"):  # each with its time since the log's first tick
        why.append("bounds left: " + "; ".join(f"{x['text']} at {x['t_s']:.2f} s" for x in b["left"]))
    if s.get("truncated") and not why:
        why.append("the log stops early: how the flight ended is not in it")
    if not names:
        return "NOT completed: no phases in the log"
    return "COMPLETED inside its stated bounds" if not why else "NOT completed: " + "; ".join(why)


def _bounds_lines(s: dict) -> list[str]:
    from app.core.health import format_bounds

    b = s.get("bounds") or {}
    L = ["", f"verdict: {s.get('verdict')}"]
    if not b:
        return L
    L.append(f"bounds: tracking error max {_f(b.get('tracking_error_max_m'), '{:.3f}')} m in track (bound "
             f"{_f(b.get('max_tracking_error_bound_m'), '{:g}')} m held {_f(b.get('tracking_error_persist_s'), '{:g}')} s)")
    L += format_bounds(b)
    if b.get("note"):
        L.append(f"bounds: {b['note']}")
    return L


def _inner_loop(log: FlightLog, t0: int) -> dict:
    """The inner-loop identification as the flight computer logged it (module docstring)."""
    ctl = log.get("/controller")
    if ctl is None or not len(ctl):
        return {}
    out: dict = {}
    fields = ctl.fields()
    for k in ("attitude_k_rp_1_s", "rate_lag_s", "law_time_s", "law_k_th_1_s", "law_k_om_1_s"):
        if k in fields:
            v = _floats(ctl.field(k))
            v = v[np.isfinite(v)]
            if v.size:
                out[k] = {"first": float(v[0]), "last": float(v[-1])}
    lines = []
    if "estimator_events" in fields:
        for t, r in zip(ctl.t_ns, ctl.records, strict=False):
            for ev in r.get("estimator_events") or ():
                txt = ev[1] if isinstance(ev, (list, tuple)) and len(ev) == 2 else ev
                if isinstance(txt, str) and "inner loop" in txt:
                    lines.append({"t_s": (int(t) - t0) * 1e-9, "text": txt})
    out["lines"] = lines
    return out


def _inner_loop_section(s: dict) -> list[str]:
    il = s.get("inner_loop") or {}
    if not il:
        return []
    L = ["", "inner loop (take-off identification of the rate loop)"]
    L += [f"  {x['t_s']:8.3f} s  {x['text']}" for x in il.get("lines", [])] or \
        ["  (not identified in this flight: a hanging start, the identification off, or a log from before it)"]
    rows = [[name, _f((il.get(k) or {}).get("first")), _f((il.get(k) or {}).get("last"))]
            for k, name in (("attitude_k_rp_1_s", "attitude gain k_R [1/s]"), ("rate_lag_s", "prediction rate lag [s]"),
                            ("law_time_s", "law time scale tau [s]"), ("law_k_th_1_s", "law cable gain k_th [1/s]"),
                            ("law_k_om_1_s", "law cable gain k_om [1/s]")) if k in il]
    if rows:
        L += _table(["flown", "first tick", "last tick"], rows)
    return L


def _f(v, fmt="{:.4g}") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return fmt.format(v) if isinstance(v, (int, float)) else str(v)


def _table(head, rows) -> list[str]:
    widths = [max(len(str(r[i])) for r in rows + [head]) for i in range(len(head))]
    out = ["  ".join(str(x).ljust(w) for x, w in zip(head, widths, strict=False)).rstrip(), "  ".join("-" * w for w in widths)]
    return out + ["  ".join(str(x).ljust(w) for x, w in zip(r, widths, strict=False)).rstrip() for r in rows]


def format_summary(s: dict) -> str:
    """The terminal report of :func:`summarize` (tables, units in every header)."""
    L = [f"flight log {s['file']}: {_f(s['duration_s'], '{:.3f}')} s, {s['ticks']} ticks, {s['messages']} messages, "
         f"clock {s['clock']}" + (f", started {s['start_utc']} UTC" if s.get("start_utc") else "")
         + f", slung {s['versions'].get('slung')} ({s['versions'].get('slung_git')})"]
    if s["truncated"]:
        L.append(f"NOTE: {s['note']}")
    L += ["", "phases"]
    L += _table(["t [s]", "phase", "duration [s]", "reason"],
                [[_f(p["t_s"], "{:.3f}"), p["phase"], _f(p["duration_s"], "{:.3f}"), p["reason"]] for p in s["phases"]])
    L += _bounds_lines(s)
    L += ["", "events"]
    ev = [e for e in s["events"] if e["severity"] != "debug"]
    L += _table(["t [s]", "kind", "severity", "text"],
                [[_f(e["t_s"], "{:.3f}"), e["kind"], e["severity"], e["text"]] for e in ev]) if ev else ["  (none)"]
    if not s.get("has_load", True):
        L += ["", "no load (a bare vehicle): no load tracking, cable or disturbance estimate"]
        L += ["", "vehicle tracking error |P_hat - P*| per phase"]
        vt = s.get("vehicle_tracking") or []
        L += _tracking_table(vt) if vt else ["  (no vehicle reference in the log)"]
    else:
        L += _inner_loop_section(s)
        L += _load_sections(s)
    return _format_rest(s, L)


def _load_sections(s: dict) -> list[str]:
    """The load tracking and cable / b_hat tables of :func:`format_summary`."""
    L = ["", "load tracking error |p_hat - p*| per phase"]
    L += _tracking_table(s["tracking"]) if s["tracking"] else ["  (no reference: no slung-load phase)"]
    c, b = s["cable"], s["b_hat"]
    L += ["", "cable and disturbance estimate (slung-load phases)"]
    L += _table(["max swing from vertical [deg]", "min tension [N]", "slack events [-]", "b_hat final [N]",
                 "b_hat time to 90 % [s]", "from t [s]"],
                [[_f(c.get("max_swing_deg")), _f(c.get("min_tension_n")), _f(c.get("slack_events")),
                  _f(b.get("final_n")), _f(b.get("t90_s")), _f(b.get("from_s"), "{:.3f}")]])
    return L


def _tracking_table(rows: list[dict]) -> list[str]:
    return _table(["phase", "from t [s]", "samples", "rms [m]", "max [m]", "final [m]"],
                  [[t["phase"], _f(t["t_s"], "{:.3f}"), t["samples"], _f(t["rms_m"]), _f(t["max_m"]), _f(t["final_m"])]
                   for t in rows])


def _format_rest(s: dict, L: list[str]) -> str:
    """:func:`format_summary` from the mocap health on."""
    m = s["mocap"]
    L += ["", "mocap health"]
    if m:
        L += _table(["frames [-]", "rate [Hz]", "gaps [-]", "missing [frames]", "max interval [ms]",
                     "latency median [ms]", "latency p99 [ms]", "latency max [ms]"],
                    [[m["frames"], _f(m["rate_hz"]), m["frame_gaps"], m["frames_missing"], _f(m["max_interval_ms"]),
                      _f(m["latency_median_ms"]), _f(m["latency_p99_ms"]), _f(m["latency_max_ms"])]])
        L += _table(["body", "tracked [%]", "residual median [mm]", "residual max [mm]"],
                    [[k, _f(v["tracked_pct"], "{:.2f}"), _f(v["residual_median_mm"]), _f(v["residual_max_mm"])]
                     for k, v in m["bodies"].items()])
    else:
        L.append("  (no mocap frames)")
    li = s["link"]
    L += ["", "link and loop"]
    L += _table(["setpoints [-]", "rate [Hz]", "period [ms]", "jitter p99 [ms]", "jitter max [ms]", "longest gap [ms]",
                 "late ticks (> 1.5 period) [-]", "loop overruns [-]", "refused commands [-]", "status texts [-]"],
                [[_f(li.get("setpoints")), _f(li.get("rate_hz")), _f(li.get("period_nominal_ms")),
                  _f(li.get("jitter_p99_ms")), _f(li.get("jitter_max_ms")), _f(li.get("gap_max_ms")),
                  _f(li.get("late_ticks")), _f(li.get("loop_overruns")), _f(li.get("refused")),
                  len(li.get("status_texts", []))]])
    if li.get("rate_explained"):
        tb = li.get("ticks_by_cause") or {}
        L.append(f"  ticks: {li['rate_explained']}")
        L.append(f"  ticks by cause: frame {tb.get('frame', 0)}, deadline {tb.get('deadline', 0)}, grid "
                 f"{tb.get('grid', 0)}" + (f", not known {tb['unknown']}" if tb.get("unknown") else "")
                 + f"; source: {li.get('tick_cause_basis')}")
    if li.get("jitter_basis"):
        L.append(f"  jitter: {li['jitter_basis']}" + ("; ticks on each mocap frame and at the fixed rate"
                                                     if li.get("tick_on_frame") else ""))
    for t in li.get("status_texts", [])[:20]:
        L.append(f"  status text at {t['t_s']:.3f} s [{t['severity']}]: {t['text']}")
    ba = s["battery"]
    L += ["", "battery"]
    L += _table(["first [V]", "last [V]", "min [V]", "remaining first [%]", "remaining last [%]"],
                [[_f(ba.get("voltage_first_v")), _f(ba.get("voltage_last_v")), _f(ba.get("voltage_min_v")),
                  _f(ba.get("remaining_first_pct")), _f(ba.get("remaining_last_pct"))]]) if ba else ["  (no battery telemetry)"]
    if s.get("loss"):
        L += _loss_section(s)
    if s.get("recorder"):
        r = s["recorder"]
        if s.get("loss"):
            n = {k: _f(r.get(k), "{}") for k in ("written", "lost", "dropped", "write_errors")}
            L.append(f"\nrecorder: {n['written']} messages on disk, {n['lost']} lost after the disk failed, "
                     f"{n['dropped']} dropped, {n['write_errors']} write errors")
        elif r.get("last_report_s") is not None:
            L.append(f"\nrecorder: its last report in the log, at {r['last_report_s']:.3f} s: {r['written']} messages "
                     f"written, {r['dropped']} dropped, {r['write_errors']} write errors; the log stops early and "
                     "holds no record of why, so what came after is not known")
        else:
            L.append(f"\nrecorder: {r['written']} messages written, {r['dropped']} dropped, "
                     f"{r['write_errors']} write errors")
    elif s.get("truncated"):
        L.append("\nrecorder: no report of its own in the log; the log stops early and holds no record of why, so "
                 "what came after is not known")
    return "\n".join(L)


def _loss_section(s: dict) -> list[str]:
    """What the log lacks, from the recorder's record of its failed disk (:func:`format_summary`)."""
    lo = s["loss"]
    at = f"after {lo['after_s']:.1f} s of flight" if isinstance(lo.get("after_s"), (int, float)) else \
        "before the flight's first tick"
    L = ["", f"what the log lacks (the recorder's record): {lo.get('kind')} {at} ({lo.get('error')})"]
    fl = lo.get("flight") or {}
    if lo.get("state") != "closed" or not fl:
        L.append(f"  at least {_f(lo.get('messages_lost'), '{}')} messages lost; the recorder's final count is not in "
                 "the log (the app was killed, or the disk had no room even for that): how the flight went on is not "
                 "known")
        return L
    L.append(f"  the flight lasted {_f(fl.get('duration_s'), '{:.1f}')} s (first tick to last); the log holds its "
             f"first {_f(s.get('duration_s'), '{:.1f}')} s; {_f(lo.get('messages_lost'), '{}')} messages lost")
    after = lo.get("phases_after_log") or []
    if after:
        L.append("  phases after the log stops")
        rows = [[_f(p.get("t_s"), "{:.3f}"), p.get("phase"), p.get("reason", "")] for p in after]
        L += ["  " + x for x in _table(["t [s]", "phase", "reason"], rows)]
    L.append("  the flight's own figures (kept in memory by the recorder over the whole flight): "
             f"tracking rms {_f(fl.get('rms_err_m'))} m, max {_f(fl.get('max_err_m'))} m (load, in track); "
             f"min tension {_f(fl.get('min_tension_n'))} N; b_hat final {_f(fl.get('bhat_final_n'), '{:+.3f}')} N")
    return L


# --------------------------------------------------------------------------------------------
# figures

_STYLES = ("-", "--")


def _shade(ax, data: dict, first: bool) -> None:
    """Phase shading of flight ``data`` (the first flight shaded, the second's transitions dashed)."""
    for p in data["phases"]:
        if first:
            ax.axvspan(p["t_s"], p["end_s"], color=_PHASE_COLOURS.get(p["phase"], "#eeeeee"), alpha=0.45, lw=0)
        else:
            ax.axvline(p["t_s"], color="0.4", ls=":", lw=0.8)
    if data.get("truncated"):
        ax.axvline(data["t_end_s"], color="red", lw=1.5)


def _phase_legend(fig, datas) -> None:
    import matplotlib.patches as mpatches

    seen = []
    for p in datas[0]["phases"]:
        if p["phase"] not in seen:
            seen.append(p["phase"])
    handles = [mpatches.Patch(color=_PHASE_COLOURS.get(n, "#eeeeee"), alpha=0.6, label=n) for n in seen]
    if len(datas) > 1:
        import matplotlib.lines as mlines
        handles += [mlines.Line2D([], [], color="k", ls=_STYLES[i], label=d["label"]) for i, d in enumerate(datas)]
    if any(d.get("truncated") for d in datas):
        import matplotlib.lines as mlines
        handles.append(mlines.Line2D([], [], color="red", label="log ends (truncated)"))
    fig.legend(handles=handles, loc="lower center", ncol=min(len(handles), 8), fontsize=8, frameon=False,
               title="phases (shaded)" + (f" of {datas[0]['label']}; dotted lines: phases of {datas[1]['label']}"
                                          if len(datas) > 1 else ""), title_fontsize=8)


def _time_fig(datas, title, panels):
    """One figure of stacked time plots. ``panels``: [(ylabel, [(key path getter, label, colour)])]."""
    import matplotlib.pyplot as plt

    height_in = 2.4 * len(panels) + 1.6
    fig, axes = plt.subplots(len(panels), 1, figsize=(11, height_in), sharex=True, squeeze=False)
    axes = axes[:, 0]
    for ax, (ylabel, series) in zip(axes, panels, strict=False):
        for i, d in enumerate(datas):
            _shade(ax, d, i == 0)
            for get, label, colour in series:
                xy = get(d)
                if xy is None:
                    continue
                x, y = xy
                lab = label if len(datas) == 1 else f"{label} ({d['label']})"
                ax.plot(x, y, _STYLES[i % 2], color=colour, lw=1.1, label=lab)
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
        if any(s[1] for s in series):
            _legend(ax, loc="upper right", fontsize=7, ncol=2)
    axes[-1].set_xlabel(datas[0].get("time_axis", "time since the first tick [s]"))
    fig.suptitle(title, fontsize=11)
    _phase_legend(fig, datas)
    fig.tight_layout(rect=(0, 1.0 / height_in, 1, 1 - 0.35 / height_in))  # 1 in for the phase legend
    return fig


def _legend(ax, **kw) -> None:
    """A legend when the axes has labelled lines, else a "no data" note."""
    if ax.get_legend_handles_labels()[1]:
        ax.legend(**kw)
    elif not ax.get_lines():
        if hasattr(ax, "text2D"):  # 3D axes
            ax.text2D(0.5, 0.5, "no data in this log", transform=ax.transAxes, ha="center", va="center", color="0.4")
        else:
            ax.text(0.5, 0.5, "no data in this log", transform=ax.transAxes, ha="center", va="center", color="0.4")


def _get(*keys, col=None, fn=None):
    def g(d):
        cur = d
        for k in keys[:-1]:
            if k not in cur:
                return None
            cur = cur[k]
        y = cur.get(keys[-1])
        if y is None:
            return None
        y = np.asarray(y, float)
        if col is not None:
            y = y[:, col]
        if fn is not None:
            y = fn(y)
        return cur["t_s"], y
    return g


def _path_fig(datas):
    import matplotlib.pyplot as plt

    ncol = len(datas)
    fig = plt.figure(figsize=(6.2 * ncol, 10))
    for i, d in enumerate(datas):
        ax3 = fig.add_subplot(2, ncol, i + 1, projection="3d")
        ax2 = fig.add_subplot(2, ncol, ncol + i + 1)
        if "estimate" in d:
            p = d["estimate"]["load_pos_m"]
            P = d["estimate"]["vehicle_pos_m"]
            ax3.plot(p[:, 0], p[:, 1], p[:, 2], color="tab:orange", lw=1.2, label="load (estimated)")
            ax3.plot(P[:, 0], P[:, 1], P[:, 2], color="tab:blue", lw=0.6, alpha=0.5, label="vehicle (mocap)")
            ax2.plot(p[:, 0], p[:, 1], color="tab:orange", lw=1.2, label="load (estimated)")
            ax2.plot(P[:, 0], P[:, 1], color="tab:blue", lw=0.6, alpha=0.5, label="vehicle (mocap)")
            ax2.plot(p[0, 0], p[0, 1], "o", color="tab:orange", ms=5, label="load at start")
        if "reference" in d:
            r = d["reference"]["load_ref_m"]
            ax3.plot(r[:, 0], r[:, 1], r[:, 2], "--", color="tab:green", lw=1.2, label="load reference p*")
            ax2.plot(r[:, 0], r[:, 1], "--", color="tab:green", lw=1.2, label="load reference p*")
        if "vehicle_reference" in d:
            r = d["vehicle_reference"]["vehicle_ref_m"]
            ax3.plot(r[:, 0], r[:, 1], r[:, 2], "--", color="tab:green", lw=1.2, label="vehicle reference P*")
            ax2.plot(r[:, 0], r[:, 1], "--", color="tab:green", lw=1.2, label="vehicle reference P*")
        ax3.set_xlabel("x [m]")
        ax3.set_ylabel("y [m]")
        ax3.set_zlabel("z [m]")
        ax3.set_title(f"{d['label']}\nload path and reference, 3D (world, z up)", fontsize=9)
        _legend(ax3, fontsize=7, loc="upper left")
        ax2.set_xlabel("x [m]")
        ax2.set_ylabel("y [m]")
        ax2.set_aspect("equal", adjustable="datalim")
        ax2.grid(True, alpha=0.3)
        ax2.set_title("top view (x-y)", fontsize=9)
        _legend(ax2, fontsize=7, loc="best")
    fig.tight_layout()
    return fig


def _n_angle(d):
    if "estimate" not in d or "reference" not in d:
        return None
    e, r = d["estimate"], d["reference"]
    idx = np.searchsorted(e["t_s"], r["t_s"])
    idx = np.clip(idx, 0, len(e["t_s"]) - 1)
    n = e["cable_dir"][idx]
    c = np.clip(np.sum(n * r["n_star"], axis=1), -1, 1)
    return r["t_s"], np.degrees(np.arccos(c))


def _n_comp(k):
    def g(d):
        if "estimate" not in d:
            return None
        return d["estimate"]["t_s"], d["estimate"]["cable_dir"][:, k]
    return g


def _nstar_comp(k):
    def g(d):
        if "reference" not in d:
            return None
        return d["reference"]["t_s"], d["reference"]["n_star"][:, k]
    return g


def _b_true_line(d):
    b, ctl = d.get("b_true_n"), d.get("controller")
    if b is None or ctl is None or not len(ctl["t_s"]):
        return None
    t = np.asarray(ctl["t_s"], float)
    return np.array([t[0], t[-1]]), np.array([b, b])


def _bhat_final(d):
    if "controller" not in d:
        return None
    t, b = d["controller"]["t_s"], d["controller"]["b_hat_n"]
    ok = np.isfinite(b)
    if not ok.any():
        return None
    return t, np.full_like(t, b[ok][-1])


def _body(role, key, fn=None):
    def g(d):
        m = d.get("mocap")
        if m is None or role not in m["bodies"]:
            return None
        y = m["bodies"][role][key].astype(float)
        return m["t_s"], (fn(y) if fn else y)
    return g


def _running_tracked(y):
    """Share of the last 50 frames (fewer at the start) in which the body was tracked [%]."""
    k = 50
    c = np.concatenate([[0.0], np.cumsum(y)])
    i = np.arange(1, y.size + 1)
    lo = np.maximum(i - k, 0)
    return 100.0 * (c[i] - c[lo]) / (i - lo)


def _battery(d):
    b = d.get("battery")
    return None if b is None else (b["t_s"], b["voltage_v"])


FIGURES = ("path", "error", "cable", "thrust_attitude", "b_hat", "timing", "timing_series", "health")


def make_figures(datas: list[dict]) -> dict:
    """matplotlib figures (name -> Figure) of one flight or two overlaid / side by side."""
    import matplotlib

    matplotlib.use("Agg")
    figs = {"path": _path_fig(datas)}
    bare = not any("reference" in d for d in datas) and any("vehicle_reference" in d for d in datas)
    src, key, title = (("vehicle_reference", "vehicle_err_m", "Vehicle tracking error P_hat - P* (a bare vehicle)")
                       if bare else ("reference", "load_err_m", "Load tracking error p_hat - p*"))
    figs["error"] = _time_fig(datas, f"{title} per axis (world) and its norm", [
        ("x error [m]", [(_get(src, key, col=0), "", "tab:red")]),
        ("y error [m]", [(_get(src, key, col=1), "", "tab:green")]),
        ("z error [m]", [(_get(src, key, col=2), "", "tab:blue")]),
        ("|error| [m]", [(_get(src, key, fn=lambda y: np.linalg.norm(y, axis=1)), "", "k")])])
    figs["cable"] = _time_fig(datas, "Cable direction n (estimated, load -> vehicle) against the reference's n*", [
        ("n_x [-]", [(_n_comp(0), "n", "tab:red"), (_nstar_comp(0), "n*", "k")]),
        ("n_y [-]", [(_n_comp(1), "n", "tab:green"), (_nstar_comp(1), "n*", "k")]),
        ("angle(n, n*) [deg]", [(_n_angle, "", "tab:purple")]),
        ("swing from vertical [deg]", [(_get("estimate", "swing_deg"), "", "tab:brown")])])
    figs["thrust_attitude"] = _time_fig(datas, "Thrust and attitude", [
        ("thrust [N]", [(_get("controller", "thrust_n"), "commanded thrust U", "tab:blue")]),
        ("thrust setpoint [0..1]", [(_get("setpoint", "thrust_norm"), "", "tab:cyan")]),
        ("attitude [deg]", [(_get("estimate", "roll_deg"), "roll", "tab:red"),
                            (_get("estimate", "pitch_deg"), "pitch", "tab:green")]),
        ("cable tension [N]", [(_get("estimate", "tension_est_n"), "estimated", "tab:orange"),
                               (_get("controller", "tension_cmd_n"), "commanded", "k")])])
    figs["b_hat"] = _time_fig(datas, "Thrust-disturbance estimate b_hat", [
        ("b_hat [N]", [(_get("controller", "b_hat_n"), "b_hat", "tab:purple"), (_bhat_final, "final value", "0.5"),
                       (_b_true_line, "true b (the simulated plant's)", "tab:red")])])
    figs["timing"] = _timing_fig(datas)
    figs["_timing_series"] = _time_fig(datas, "Timing: mocap frames per tick, latency and intervals", [
        ("frames per tick [-]", [(_after_start(_get("setpoint", "frames_in_tick")), "", "tab:gray")]),
        ("mocap capture -> receive [ms]", [(_get("mocap", "latency_ms"), "", "tab:red")]),
        ("mocap capture interval [ms]", [(_get("mocap", "interval_ms"), "", "tab:green")])])
    _robust_axes(figs["_timing_series"])
    figs["timing_series"] = figs.pop("_timing_series")
    roles = sorted({r for d in datas for r in (d.get("mocap") or {}).get("bodies", {})})
    colours = ("tab:blue", "tab:orange", "tab:green", "tab:red")
    figs["health"] = _time_fig(datas, "Health: mocap tracking, residuals, battery", [
        ("tracked, running share of 50 frames [%]", [(_body(r, "tracked", _running_tracked), r, colours[i % 4])
                                                    for i, r in enumerate(roles)]),
        ("residual [mm]", [(_body(r, "residual_mm"), r, colours[i % 4]) for i, r in enumerate(roles)]),
        ("battery [V]", [(_battery, "", "tab:olive")])])
    ax = figs["health"].axes[0]
    ys = np.concatenate([ln.get_ydata() for ln in ax.get_lines()]) if ax.get_lines() else np.zeros(0)
    ys = ys[np.isfinite(ys)]
    if ys.size:  # tracked share: from a little under its lowest to 100 %, not 96-104 %
        ax.set_ylim(max(0.0, min(float(ys.min()), 99.0) - 1.0), 100.5)
    return figs


def _after_start(get, skip_s: float = 1.0):
    """``get`` without the series' first ``skip_s`` seconds (the start-up burst of frames queued
    while the loop began), NaN there so the times still line up."""
    def g(d):
        xy = get(d)
        if xy is None:
            return None
        x, y = np.asarray(xy[0], float), np.asarray(xy[1], float).copy()
        if x.size:
            y[x < x[0] + skip_s] = math.nan
        return x, y
    return g


def _robust_axes(fig) -> None:
    for ax in fig.axes:
        lines = ax.get_lines()
        if lines:
            _robust_ylim(ax, np.concatenate([ln.get_ydata() for ln in lines]))


def _timing_fig(datas):
    """The setpoint period as a histogram with its percentiles (a time plot of it at 250 Hz is a
    solid band): what the loop held, how often it was late."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 1, figsize=(11, 3.6))
    for _i, d in enumerate(datas):
        v = setpoint_periods_ms(d)
        if v is None:
            continue
        p50, p99, mx = np.percentile(v, 50), np.percentile(v, 99), float(v.max())
        hi = max(p99 * 1.5, p50 * 2.0)
        ax.hist(np.clip(v, 0, hi), bins=120, range=(0, hi), alpha=0.6 if len(datas) > 1 else 0.9,
                label=f"{d['label'] if len(datas) > 1 else 'setpoint period'}: p50 {p50:.2f} ms, p99 {p99:.2f} ms, "
                      f"max {mx:.1f} ms (values past {hi:.1f} ms in the last bin)")
    ax.set_yscale("log")
    ax.set_xlabel("setpoint period [ms]")
    ax.set_ylabel("setpoints [-]")
    ax.grid(True, alpha=0.3)
    _legend(ax, loc="upper right", fontsize=8)
    fig.suptitle("Setpoint period: how regularly the loop sent", fontsize=11)
    fig.tight_layout()
    return fig


def write_figures(datas: list[dict], out_dir: str | Path) -> dict[str, Path]:
    """PNG files of :func:`make_figures` in ``out_dir`` (name -> path)."""
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {}
    for name, fig in make_figures(datas).items():
        p = out / f"{name}.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths[name] = p
    return paths


_CAPTIONS = {
    "path": "Load path (estimated) against the load reference p*, in 3D and from above; the vehicle's path is faint.",
    "error": "Tracking error of the load (for a bare vehicle: of the vehicle), per world axis and its norm; "
             "background colour = phase.",
    "cable": "Cable direction n against n* = (g e3 + p*'')/|g e3 + p*''| (what the reference asks for), the angle "
             "between them and the swing from vertical.",
    "thrust_attitude": "Commanded thrust U [N], the normalized thrust setpoint, roll/pitch of the vehicle and the "
                       "estimated against the commanded cable tension.",
    "b_hat": "The estimate of the constant thrust disturbance b, with its final value.",
    "timing": "The setpoint period as a histogram (log scale) with its median, 99th percentile and maximum.",
    "timing_series": "Mocap frames consumed per tick (after the first second's start-up burst), capture -> receive "
                     "latency and capture intervals; each axis over the bulk of its values (0.5-99.5 %).",
    "health": "Share of frames each body was tracked, marker residuals, battery voltage.",
    "px4_estimate": "PX4's own position estimate (from its ULog, shifted onto the flight log's clock by the fitted "
                    "offset) against the mocap vehicle track, per world axis.",
}


def _html_table(head, rows) -> str:
    e = html.escape
    return ("<table><tr>" + "".join(f"<th>{e(str(h))}</th>" for h in head) + "</tr>"
            + "".join("<tr>" + "".join(f"<td>{e(str(c))}</td>" for c in r) + "</tr>" for r in rows) + "</table>")


def _key_figures(s: dict) -> list[list[str]]:
    """The figures a reader looks for first, each next to its bound."""
    b = s.get("bounds") or {}
    track = next((t for t in s.get("tracking") or () if t.get("phase") == "track"), None)
    rows = [["duration", f"{_f(s.get('duration_s'), '{:.1f}')} s", f"ended in {s.get('final_phase')}"]]
    if track:
        rows.append(["load error in track (rms / max)", f"{_f(track['rms_m'] * 100, '{:.2f}')} / "
                     f"{_f(track['max_m'] * 100, '{:.2f}')} cm",
                     f"bound {_f(b.get('max_tracking_error_bound_m'), '{:g}')} m held "
                     f"{_f(b.get('tracking_error_persist_s'), '{:g}')} s"])
    if b.get("max_swing_deg") is not None:
        rows.append(["max swing", f"{_f(b.get('max_swing_deg'), '{:.2f}')} deg",
                     f"bound {_f(b.get('max_swing_bound_deg'), '{:g}')} deg"])
    after = b.get("max_swing_after_deg")
    if _is_num(after) and math.isfinite(after):
        rows.append(["max swing in the failsafe after the slung-load phases", f"{_f(after, '{:.2f}')} deg",
                     f"at {_f(b.get('max_swing_after_t_s'), '{:.2f}')} s (from the vertical; bound "
                     f"{_f(b.get('max_swing_bound_deg'), '{:g}')} deg in the slung-load phases)"])
    if b.get("max_load_error_rms_m") is not None:
        rows.append(["load error rms over a window (max)", f"{_f(b['max_load_error_rms_m'] * 100, '{:.2f}')} cm",
                     f"bound {_f(b.get('load_error_rms_bound_m'), '{:g}')} m over "
                     f"{_f(b.get('load_error_window_s'), '{:g}')} s"])
    bh = s.get("b_hat") or {}
    if bh.get("final_n") is not None:
        rows.append(["b_hat final", f"{_f(bh.get('final_n'), '{:+.3f}')} N",
                     f"true b {_f(bh.get('true_n'), '{:+.3f}')} N" if bh.get("true_n") is not None else
                     "(true b unknown: a real flight)"])
    return rows


def html_phases(sm: dict, summary: str = "phases") -> str:
    """The phases of a review summary as a folded HTML table (time, phase, duration, reason)."""
    return f"<details><summary>{html.escape(summary)}</summary>" + _html_table(
        ["t [s]", "phase", "duration [s]", "reason"],
        [[_f(x["t_s"], "{:.2f}"), x["phase"], _f(x["duration_s"], "{:.2f}"), x["reason"]]
         for x in sm.get("phases", [])]) + "</details>"


def html_warnings(sm: dict, when_none: str | None = None) -> str:
    """The warnings and errors of a review summary as a folded HTML table; with none, "" (or
    the section saying ``when_none``)."""
    ev = [x for x in sm.get("events", []) if x.get("severity") in ("warning", "error", "fatal")]
    if not ev and when_none is None:
        return ""
    return f"<details><summary>warnings and errors ({len(ev)})</summary>" + (_html_table(
        ["t [s]", "kind", "severity", "text"],
        [[_f(x["t_s"], "{:.2f}"), x["kind"], x["severity"], x["text"]] for x in ev]) if ev else when_none) \
        + "</details>"


def finish_html(parts: list[str], text: str, p: Path) -> Path:
    """End an HTML page: the terminal report folded away (when given), then written to ``p``."""
    if text:
        parts.append("<details><summary>the full report (as slung review prints it)</summary><pre>"
                     + html.escape(text) + "</pre></details>")
    parts.append("</body></html>")
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text("\n".join(parts))
    return p


def setpoint_periods_ms(d: dict) -> np.ndarray | None:
    """The flight's setpoint periods [ms], finite and positive (None: none in the log)."""
    per = (d.get("setpoint") or {}).get("period_ms")
    if per is None:
        return None
    v = np.asarray(per, float)
    v = v[np.isfinite(v) & (v > 0)]
    return v if v.size else None


def write_html(summaries: list[dict], pngs: dict[str, Path], path: str | Path, text: str = "") -> Path:
    """One self-contained HTML report: per log a verdict at the top and its key figures next to
    their bounds, the phases and events as tables, the figures laid out two to a row (the PNGs
    embedded as base64), and the terminal report folded away at the end."""
    e = html.escape
    p = Path(path)
    parts = ["<!doctype html><html><head><meta charset='utf-8'><title>slung flight review</title>",
             "<style>body{font-family:sans-serif;max-width:1500px;margin:auto;padding:1em;color:#222}"
             "table{border-collapse:collapse;margin:0.4em 0 1em}td,th{border:1px solid #ccc;padding:3px 8px;"
             "font-size:13px;text-align:left}th{background:#f0f0f0}"
             ".ok{background:#e6f4ea;border-left:6px solid #1e8e3e}.bad{background:#fce8e6;border-left:6px solid #d93025}"
             ".verdict{padding:0.7em 1em;font-size:16px;margin:0.5em 0}.grid{display:grid;"
             "grid-template-columns:repeat(auto-fit,minmax(640px,1fr));gap:1em}.fig img{width:100%;"
             "border:1px solid #ddd}pre{background:#f6f6f6;padding:0.8em;overflow-x:auto;font-size:12px}"
             ".note{color:#b00;font-weight:bold}</style></head><body>",
             "<h1>Flight review: " + e(" vs ".join(sm["file"] for sm in summaries)) + "</h1>"]
    for sm in summaries:
        v = str(sm.get("verdict") or "")
        cls = "ok" if v.startswith("COMPLETED") else "bad"
        when = f", started {sm['start_utc']} UTC" if sm.get("start_utc") else ""
        parts.append(f"<h2>{e(sm['file'])}{e(when)}</h2><div class='verdict {cls}'><b>{e(v)}</b></div>")
        if sm.get("truncated"):
            parts.append(f"<p class='note'>{e(str(sm['note']))}</p>")
        parts.append(_html_table(["figure", "value", "against"], _key_figures(sm)))
        parts.append(html_phases(sm))
        parts.append(html_warnings(sm))
    parts.append("<h2>Figures</h2><div class='grid'>")
    for name, png in pngs.items():
        b64 = base64.b64encode(Path(png).read_bytes()).decode()
        parts.append(f"<div class='fig'><h3>{e(name)}</h3><p>{e(_CAPTIONS.get(name, ''))}</p>"
                     f"<img alt='{e(name)}' src='data:image/png;base64,{b64}'></div>")
    parts.append("</div>")
    return finish_html(parts, text, p)


def figures_json(datas: list[dict]) -> dict:
    """The figures' series as JSON data (what ``--json`` writes): per flight, per figure group."""
    out = []
    for d in datas:
        out.append(json_safe(d, 9))
    return {"flights": out, "figures": list(FIGURES),
            "units": {"t_s": "s from the first tick", "load_err_m": "m", "load_ref_m": "m", "load_pos_m": "m",
                      "vehicle_err_m": "m", "vehicle_ref_m": "m",
                      "vehicle_pos_m": "m", "swing_deg": "deg", "cable_dist_m": "m", "tension_est_n": "N",
                      "roll_deg": "deg", "pitch_deg": "deg", "b_hat_n": "N", "thrust_n": "N", "tension_cmd_n": "N",
                      "thrust_norm": "1", "rate_sp_frd_rad_s": "rad/s (FRD)", "period_ms": "ms",
                      "latency_ms": "ms", "interval_ms": "ms", "residual_mm": "mm", "voltage_v": "V",
                      "n_star": "unit vector", "cable_dir": "unit vector"}}


# --------------------------------------------------------------------------------------------
# CSV

_UNIT_RE = re.compile(r"_(m_s2|m_s3|m_s|rad_s|n_m_s|n_s_m|1_s|m|rad|deg|n|s|ns|us|ms|mm|v|a|pct|frac|hz)$")
_COMP = {3: ("x", "y", "z"), 4: ("w", "x", "y", "z")}


def split_unit(name: str) -> tuple[str, str]:
    """``"load_pos_m"`` -> ``("load_pos", "m")``; no unit suffix -> ``(name, "")``."""
    m = _UNIT_RE.search(name)
    return (name[:m.start()], m.group(1)) if m else (name, "")


def _col(name: str, comp: str) -> str:
    base, unit = split_unit(name)
    if name.endswith("_wxyz") or name == "quat_wxyz":
        return f"{name[:-5]}_{comp}"
    return f"{base}_{comp}_{unit}" if unit else f"{base}_{comp}"


def _flatten(rec: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in rec.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        elif isinstance(v, list) and v and all(isinstance(b, dict) and "role" in b for b in v):
            for b in v:
                out.update(_flatten({kk: vv for kk, vv in b.items() if kk != "role"}, f"{key}.{b['role']}."))
        elif isinstance(v, list) and len(v) in _COMP and all(x is None or isinstance(x, (int, float)) for x in v):
            comps = _COMP[len(v)] if not k.endswith("_wxyz") else ("w", "x", "y", "z")
            for c, x in zip(comps, v, strict=False):
                out[(prefix + _col(k, c))] = x
        elif isinstance(v, list):
            out[key] = json.dumps(v)
        else:
            out[key] = v
    return out


def write_csv(log: FlightLog, out_dir: str | Path) -> dict[str, Path]:
    """Every channel as ``out_dir/<topic with / as __>.csv``: a ``log_time_ns`` column, then the
    fields flattened (vectors as ``<name>_<x|y|z>_<unit>``, quaternions ``<name>_<w|x|y|z>``,
    mocap bodies as ``bodies.<role>.<field>``, nested tables dotted, other lists as JSON);
    null (NaN) is an empty cell."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {}
    for topic in log.topics:
        ch = log[topic]
        rows = [_flatten(r) for r in ch.records]
        cols: dict[str, None] = {}
        for r in rows:
            cols.update(dict.fromkeys(r))
        p = out / (topic.strip("/").replace("/", "__") + ".csv")
        with p.open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["log_time_ns"] + list(cols))
            for t, r in zip(ch.log_time_list, rows, strict=False):
                w.writerow([t] + ["" if r.get(c) is None else (repr(r[c]) if isinstance(r[c], float) else r[c])
                                  for c in cols])
        paths[topic] = p
    return paths
