"""``foamlab report DIR``: one self-contained HTML page for a run folder
(:mod:`foamlab.io.report`)."""

from __future__ import annotations

import sys
from pathlib import Path

from ..io.report import ReportError, make_report


def cmd_report(args) -> int:
    try:
        path = make_report(Path(args.dir), Path(args.out) if args.out else None, args.title)
    except (ReportError, FileNotFoundError) as exc:
        print(f"foamlab: error: {exc}", file=sys.stderr)
        return 2
    if not args.quiet:
        print(f"report written to {path}")
    return 0


def register(sub) -> None:
    p = sub.add_parser("report", help="turn a run folder into one self-contained HTML page",
                       description="Write DIR/report.html: the run's plots with plotly.js "
                                   "inlined (opens offline, no server needed).")
    p.add_argument("dir", help="a folder written by `foamlab run SCENE --out DIR`")
    p.add_argument("--out", help="where to write the page (default DIR/report.html)")
    p.add_argument("--title", help="page title")
    p.add_argument("--quiet", action="store_true", help="print nothing on success")
    p.set_defaults(func=cmd_report)
