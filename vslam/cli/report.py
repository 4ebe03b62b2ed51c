"""``vslam report DIR… --out report/``: a static HTML report from result folders."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

__all__ = ["register"]

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add the ``report`` subcommand."""
    p = sub.add_parser(
        "report",
        help="render index.html + PNG figures + tables from sweep/run/closed-loop folders",
        description="Scan result folders (sweep --out, run --out, closed-loop --out, "
        "actuation.json) and render a static HTML report that opens with a summary (best "
        "cell or tie, closed-loop outcomes, run warnings); partial results render what is "
        "there and list what is missing, and a figure that cannot be made is skipped with a "
        "note.",
    )
    p.add_argument("dirs", nargs="+", type=Path, metavar="DIR")
    p.add_argument("--out", type=Path, default=Path("report"),
                   help="report folder: index.html and figures/*.png")
    p.add_argument("--title", default="vslam-workbench report", help="page title")
    p.add_argument("--plane", default="auto", metavar="auto|xy|xz|yz",
                   help="trajectory top view: the two axes of largest extent (auto; KITTI's "
                   "camera frame gives x–z) or the named plane")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Build the report and say where it is, what it concludes and what is missing."""
    import sys

    from reports.html import build_report

    rep = build_report(args.dirs, args.out, args.title, plane=args.plane)
    for m in rep.missing:
        print(f"missing: {m}", file=sys.stderr)
    for s in rep.skipped:
        print(f"skipped: {s}", file=sys.stderr)
    for v in rep.verdicts:
        print(v)
    print(f"report: {rep.index.resolve()} ({len(rep.figures)} figures)")
    return 0
