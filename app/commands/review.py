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
    parser.add_argument("--csv", default=None, metavar="DIR",
                        help="write every channel as CSV to DIR (with two logs: DIR/<log name>/)")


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
    if args.out:
        pngs = R.write_figures(datas, args.out)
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
        write_json(args.json, {"summaries": summaries, **R.figures_json(datas)})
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
