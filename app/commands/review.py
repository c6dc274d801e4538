"""``slung review LOG.mcap [LOG2.mcap]``: what happened in a flight, and was it healthy.

Prints the review tables (:func:`app.flightlog.review.format_summary`); ``--html FILE`` writes
the interactive review page (:mod:`app.flightlog.review_html`: Plotly, one self-contained file
that opens offline); ``--out DIR`` writes the PNG figures and ``DIR/report.html`` (static, the
PNGs embedded); ``--json FILE``
the summary and every figure's series as data; ``--csv DIR`` every channel as CSV. With two
logs the figures show both: the path figure as two columns, the time plots overlaid (the first
log solid and phase-shaded, the second dashed with its phase changes dotted). A truncated log
(the recorder was killed) is reviewed up to its last complete record, with a note of where it
ends; a log whose disk failed in flight is reviewed as far as it goes, with what the recorder's
record at its end says it lacks (what failed and when, the messages lost, the flight's real
length, the phases after the log stops and the flight's own figures); a log that stops without
such a record says that what came after is not known. Ragged channels (a field missing from some
messages, vectors of the wrong length, a body missing from some frames) read as missing samples.
PX4's own log (ULog) of the flight, found under ``px4/log/`` beside the flight log (``slung bench
--autopilot px4`` and ``px4-sih`` keep PX4's working folder there) or named with ``--ulog``, is
shown after the review: its length, dropouts, PX4's warnings and errors as it logged them, and
its estimate's track (``vehicle_local_position``) in the lab's frame and against the flight log's
mocap vehicle track over the armed window (aligned on arming, the clock shift fitted within
2 s); ``--json`` has them too
(:mod:`app.flightlog.ulog`, a small reader of its own, no dependency).
``--align PHASE`` puts time zero of the figures at the first entry into PHASE. Exit code 0, or 2
when a log cannot be read.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from app.plumbing.jsonsafe import write_json


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("logs", nargs="+", metavar="LOG.mcap", help="one flight log, or two to compare")
    parser.add_argument("--out", default=None, metavar="DIR", help="write the PNG figures and report.html to DIR")
    parser.add_argument("--html", default=None, metavar="FILE",
                        help="write the interactive review page to FILE (Plotly: zoom and hover per panel; one "
                             "self-contained file that opens offline)")
    parser.add_argument("--json", default=None, metavar="FILE", help="write the summary and the figures' data to FILE")
    parser.add_argument("--align", default=None, metavar="PHASE",
                        help="time zero of the figures at the first entry into PHASE (e.g. track), so two flights "
                             "line up (default: each log's first tick)")
    parser.add_argument("--foxglove-layout", default=None, metavar="FILE",
                        help="write the Foxglove layout (3D scene, the paper's Fig. 2 panels, phases, link) to FILE "
                             "(the same as docs/foxglove/slung-layout.json)")
    parser.add_argument("--ulog", action="append", default=[], metavar="FILE.ulg",
                        help="PX4's own log of the flight (ULog) to show beside it (repeatable; default: the ULogs "
                             "under px4/log/ beside the flight log, where slung bench --autopilot px4 keeps them)")
    parser.add_argument("--csv", default=None, metavar="DIR",
                        help="write every channel as CSV to DIR (with two logs: DIR/<log name>/)")


def _px4_logs(args, logs=()) -> dict:
    """PX4's ULogs of the flight (``--ulog``, or those beside the flight logs): per file, the
    review's lines (:func:`app.flightlog.ulog.summary_lines`, and PX4's estimate against the
    first flight log's vehicle estimate, aligned on arming) and its figures for ``--json``."""
    from app.flightlog import ulog as U

    paths = [Path(p) for p in args.ulog] or [p for lg in args.logs for p in U.find_ulogs(Path(lg).resolve())]
    out = {}
    for p in dict.fromkeys(paths):
        try:
            u = U.read_ulog(p, topics=("vehicle_local_position", "vehicle_status"))
        except (OSError, U.ULogError) as e:
            out[p] = {"lines": [f"PX4 ULog {p}: cannot be read ({getattr(e, 'strerror', None) or e})"],
                      "json": {"path": str(p), "error": str(e)}}
            continue
        world = U.estimate_track_world(u)
        track = None
        if world is not None:
            ts, xyz = world
            track = {"t_s": [t - u.start_us * 1e-6 for t in ts], "x_world_m": [v[0] for v in xyz],
                     "y_world_m": [v[1] for v in xyz], "z_world_m": [v[2] for v in xyz]}
        lines = U.summary_lines(u)
        mocap = _flight_log_vehicle_track(logs[0]) if logs and world is not None else None
        cmp = _against_flight_log(u, world, mocap) if mocap is not None else None
        plot = None
        if cmp is not None:
            plot = {"log_t_s": mocap[1], "log_xyz": mocap[2], "px4_t_s": [t + cmp["offset_s"] for t in world[0]],
                    "px4_xyz": world[1]}
            lines.append(f"  PX4's estimate vs the flight log's mocap vehicle track, armed: {cmp['samples']} samples, "
                         f"rms {cmp['rms_m']:.4f} m, max {cmp['max_m']:.4f} m (PX4's clock + {cmp['offset_s']:.3f} s, "
                         f"fitted within 2 s of the arming alignment, {cmp['arming_offset_s']:.3f} s)")
        out[p] = {"lines": lines, "plot": plot, "json": {
            "path": str(p), "info": u.info, "duration_s": u.duration_s, "truncated": u.truncated,
            "dropouts": u.dropouts, "dropout_ms": u.dropout_ms, "topics": u.topic_counts,
            "messages": [{"level": m.level, "t_s": (m.timestamp_us - u.start_us) * 1e-6, "text": m.text}
                         for m in u.messages],
            "estimate_track": track, "estimate_vs_flight_log": cmp}}
    return out


def _flight_log_vehicle_track(log) -> tuple[float, list[float], list[list[float]]] | None:
    """(the log's first 'armed' event, the mocap vehicle track's times, positions) on the
    flight log's review clock: ``/mocap/frames`` at their arrival, world frame; None without
    frames or an arming."""
    from app.flightlog import review as R

    frames = log.channels.get("/mocap/frames")
    ev = log.channels.get("/events")
    if frames is None or ev is None:
        return None
    t0 = R._t0(log)
    armed = [r for r in ev.records if r.get("kind") == "armed" and r.get("text") == "armed"]
    if not armed:
        return None
    lt, lp = [], []
    for r in frames.records:
        for b in r.get("bodies") or ():
            pos = b.get("pos_world_m")
            if b.get("role") == "vehicle" and b.get("tracked") and isinstance(pos, list) and len(pos) == 3 \
                    and isinstance(r.get("recv_ns"), int):
                lt.append((r["recv_ns"] - t0) * 1e-9)
                lp.append([float("nan") if v is None else v for v in pos])
    if not lt:
        return None
    return (int(armed[0]["t_ns"]) - t0) * 1e-9, lt, lp


def _against_flight_log(u, world, mocap) -> dict | None:
    """PX4's estimate against the flight log's mocap vehicle track (:func:`_flight_log_vehicle_track`)
    over PX4's armed window: aligned on arming (PX4's arming_state, the log's first 'armed'
    event), the shift then fitted within 2 s (the two clocks share no epoch)."""
    from app.flightlog import ulog as U

    win = U.armed_window_us(u)
    if win is None:
        return None
    log_arm, lt, lp = mocap
    ts, xyz = world
    end = log_arm + (win[1] - win[0]) * 1e-6
    return U.compare_tracks(ts, xyz, win[0] * 1e-6, lt, lp, log_arm, window_s=(log_arm, end), search_s=2.0)


def _px4_track_figure(plots: list[dict], out_dir: Path) -> Path:
    """``px4_estimate.png``: PX4's position estimate (from its ULog, shifted onto the flight
    log's clock) against the mocap vehicle track of the flight log, per world axis."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(10, 7), sharex=True)
    for k, (ax, name) in enumerate(zip(axes, "xyz", strict=True)):
        for i, pl in enumerate(plots):
            tag = f" ({i + 1})" if len(plots) > 1 else ""
            ax.plot(pl["log_t_s"], [v[k] for v in pl["log_xyz"]], lw=1.6, color="C0", label=f"mocap (flight log){tag}")
            ax.plot(pl["px4_t_s"], [v[k] for v in pl["px4_xyz"]], lw=1.0, ls="--", color="C3",
                    label=f"PX4 estimate (ULog){tag}")
        ax.set_ylabel(f"{name} [m]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[0].set_title("vehicle position: PX4's estimate against mocap (world frame)")
    axes[-1].set_xlabel("flight log time [s]")
    fig.tight_layout()
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "px4_estimate.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def run(args) -> int:
    from app.flightlog import LogReadError, read_log
    from app.flightlog import review as R

    if len(args.logs) > 2:
        print(f"slung review: give one or two logs, got {len(args.logs)}", file=sys.stderr)
        return 2
    logs = []
    for p in args.logs:
        try:
            logs.append(read_log(p))
        except LogReadError as e:
            print(f"slung review: {e}", file=sys.stderr)
            return 2
    datas = [R.figure_data(lg) for lg in logs]
    if args.align:
        try:
            datas = [R.align(d, args.align) for d in datas]
        except ValueError as e:
            print(f"slung review: --align: {e}", file=sys.stderr)
            return 2
    summaries = [R.summarize(lg) for lg in logs]
    texts = [R.format_summary(s) for s in summaries]
    print(("\n\n" + "=" * 100 + "\n\n").join(texts))
    ulogs = _px4_logs(args, logs)
    if ulogs:
        print()
        for lines in ulogs.values():
            print("\n".join(lines["lines"]))
    if args.out:
        pngs = R.write_figures(datas, args.out)
        plots = [v["plot"] for v in ulogs.values() if v.get("plot")]
        if plots:
            pngs["px4_estimate"] = _px4_track_figure(plots, Path(args.out))
        page = R.write_html(summaries, pngs, Path(args.out) / "report.html", "\n\n".join(texts))
        print(f"\nfigures: {', '.join(str(p) for p in pngs.values())}\nreport: {page}")
    if args.html:
        from app.flightlog.review_html import write_interactive_html

        try:
            page = write_interactive_html(summaries, datas, args.html, "\n\n".join(texts))
        except OSError as e:
            print(f"slung review: cannot write --html {args.html}: {e.strerror or e}", file=sys.stderr)
            return 2
        print(f"\nreview page: {page} ({page.stat().st_size / 1e6:.1f} MB, opens offline in a browser)")
    if args.json:
        write_json(args.json, {"summaries": summaries, **R.figures_json(datas),
                               "px4_ulogs": [v["json"] for v in ulogs.values()]})
        print(f"json: {args.json}")
    if args.foxglove_layout:
        import json

        from app.flightlog.foxglove_layout import layout

        try:
            Path(args.foxglove_layout).write_text(json.dumps(layout(), indent=2) + "\n")
        except OSError as e:
            print(f"slung review: cannot write --foxglove-layout {args.foxglove_layout}: {e.strerror or e}",
                  file=sys.stderr)
            return 2
        print(f"foxglove layout: {args.foxglove_layout}")
    lay = args.foxglove_layout or "slung-layout.json"
    print(f"\nin Foxglove: Layouts > Import from file... {lay}"
          + ("" if args.foxglove_layout else f" (slung review LOG --foxglove-layout {lay} writes it)")
          + f", then Open local file... {Path(logs[0].path).name}")
    if args.csv:
        for lg in logs:
            d = Path(args.csv) if len(logs) == 1 else Path(args.csv) / Path(lg.path).stem
            files = R.write_csv(lg, d)
            print(f"csv: {len(files)} channels in {d}")
    return 0
