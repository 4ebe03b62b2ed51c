"""``vslam demo``: the workbench's main job end to end on the built-in synthetic world.

Reduced sweep (the paper's 12 cells, one repetition, a short lemniscate segment of the rough
work site, ``preset=rough-site``; the old flat world is ``preset=default``) → the best
cell's settings drive the SLAM inside the closed loop (both terrains, the paper's three
configurations) → the actuation comparison → the HTML report. No download needed. The
pipeline is :func:`reports.demo.run_demo`; this command parses, runs it and prints.
"""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path
from typing import Any

from reports.demo_defaults import DEMO_SEQUENCE

__all__ = ["DEMO_SEQUENCE", "register"]

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add the ``demo`` subcommand."""
    p = sub.add_parser(
        "demo",
        help="run the main job on built-in synthetic data: sweep → closed loop → report",
        description="Sweep the paper's 12 SLAM cells on a short lemniscate segment of the rough "
        "work site (preset=rough-site: rough ground, vibration, calibration errors, changing "
        "light; --sequence 'synthetic:lemniscate?preset=default&laps=0.06' for the old flat "
        "world), run the "
        "closed-loop scenarios (asphalt and soft soil; no-nmpc, sdnn, full) with the best "
        "cell's SLAM in the loop, compare the actuation controllers, and write an HTML report.",
    )
    p.add_argument("--out", type=Path, default=Path("demo_out"))
    p.add_argument("--sequence", default=DEMO_SEQUENCE, help="sweep sequence URI")
    p.add_argument("--workers", type=int, default=2, help="concurrent sweep runs")
    p.add_argument("--laps", type=float, default=0.12,
                   help="closed-loop lemniscate laps per scenario (default 0.12)")
    p.add_argument("--pose-source", choices=("slam", "ins", "truth"), default="slam")
    p.add_argument("--quick", action="store_true",
                   help="smaller everything (for tests): 4 sweep cells, 60 frames, 0.05 laps")
    p.add_argument("--table-style", choices=("default", "paper"), default="default",
                   help="sweep tables as in `vslam sweep --table-style` (paper: Tables I/II)")
    p.set_defaults(func=run)


def _print_results(res: Any, style: str = "default") -> None:
    """The sweep tables (in ``style``), Table III, the closed-loop table and the verdicts."""
    from rich.console import Console

    from control_loop.actuation import render_table
    from tuning.paper_table import style_rich
    from tuning.tables import tables_by_depth
    from vslam.cli.closed_loop import print_table

    out = Console()
    if not out.is_terminal:  # pipes and logs: do not squeeze the tables to 80 columns
        out = Console(width=160)
    for (seq, depth), group in sorted(tables_by_depth(res.sweep.cells).items()):
        out.print(style_rich(style, group, f"{seq} — ThDepth {depth}"))
    out.print(render_table(res.actuation.controllers, "Table III (mean over "
                           f"{len(res.actuation.per_condition) or 1} conditions)"))
    print_table(out, res.closed_loop)
    for v in res.report.verdicts:
        out.print(v, markup=False, highlight=False)


def run(args: argparse.Namespace) -> int:
    """Run the pipeline; print each stage, the results and where the report is."""
    from rich.console import Console

    from reports.demo import DemoParams, run_demo

    console = Console(stderr=True)
    t0 = time.perf_counter()
    res = run_demo(DemoParams(out=args.out, sequence=args.sequence, workers=args.workers,
                              laps=args.laps, pose_source=args.pose_source, quick=args.quick,
                              table_style=args.table_style),
                   on_stage=lambda title: console.rule(f"[bold]{title}"))
    for title, seconds in res.stage_s.items():
        console.print(f"{title}: {seconds:.0f} s")
    console.print(f"best cell (lowest APE odometry): {res.best_settings}")
    _print_results(res, args.table_style)
    console.print(f"demo finished in {time.perf_counter() - t0:.0f} s")
    print(f"report: {res.report.index.resolve()}")
    return 0
