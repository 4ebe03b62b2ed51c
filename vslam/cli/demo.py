"""``vslam demo``: the workbench's main job end to end on the built-in synthetic world.

Reduced sweep (the paper's 12 cells, one repetition, a short lemniscate segment) → the best
cell's settings drive the SLAM inside the closed loop (both terrains, the paper's three
configurations) → the actuation comparison → the HTML report. No download needed.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import time
from pathlib import Path

from vslam.errors import SweepError

__all__ = ["DEMO_SEQUENCE", "best_cell_settings", "register"]

log = logging.getLogger(__name__)

#: The sweep's sequence: ~5 m of the 19 m × 10 m lemniscate at 20 Hz (about 320 frames).
DEMO_SEQUENCE = "synthetic:lemniscate?laps=0.08&seed=0"


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add the ``demo`` subcommand."""
    p = sub.add_parser(
        "demo",
        help="run the main job on built-in synthetic data: sweep → closed loop → report",
        description="Sweep the paper's 12 SLAM cells on a short synthetic lemniscate, run the "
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
    p.set_defaults(func=run)


def best_cell_settings(summary_path: Path) -> dict[str, object]:
    """Settings of the cell with the lowest mean APE odometry in a sweep's ``summary.json``.

    Against exact truth when the sweep has it (synthetic data), else against the reference
    the runs were scored on: the INS's own noise would otherwise pick the winner.
    """
    cells = json.loads(summary_path.read_text()).get("cells", [])
    for key in ("ape_odom_truth_mm", "ape_odom_mm"):
        scored = [c for c in cells if c.get(key) is not None and math.isfinite(c[key])]
        if scored:
            return dict(min(scored, key=lambda c: c[key])["settings"])
    raise SweepError(f"{summary_path}: no successful sweep run to pick a best cell from")


def run(args: argparse.Namespace) -> int:
    """Run the four stages in order, each writing under ``--out``; print where the report is."""
    from rich.console import Console

    from vslam.cli.main import main as vslam

    console = Console(stderr=True)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    # the demo's runs are short: --workers runs share the cores (one CPU each, as before)
    sweep_args = ["sweep", args.sequence, "--grid", "paper", "--repeat", "1",
                  "--workers", str(args.workers), "--cpus-per-run", "1",
                  "--out", str(out / "sweep")]
    laps = args.laps
    if args.quick:
        grid = out / "quick_grid.yaml"
        grid.write_text("grid:\n  ORBextractor.nFeatures: [1000, 2000]\n"
                        "  Stereo.ThDepth: [40, 50]\nfixed:\n  ORBextractor.iniThFAST: 20\n")
        sweep_args[sweep_args.index("paper")] = str(grid)
        sweep_args += ["--max-frames", "60"]
        laps = min(laps, 0.05)

    def stage(title: str, argv: list[str]) -> None:
        console.rule(f"[bold]{title}")
        start = time.perf_counter()
        code = vslam(argv)
        if code != 0:
            raise SweepError(f"demo stage '{title}' failed (exit {code}); see messages above")
        console.print(f"{title}: {time.perf_counter() - start:.0f} s")

    stage("1/4 sweep (SLAM grid on synthetic data)", sweep_args)
    best = best_cell_settings(out / "sweep" / "summary.json")
    console.print(f"best cell (lowest APE odometry): {best}")
    stage("2/4 actuation comparison (Table III)",
          ["actuation", "--json", str(out / "actuation.json")]
          + (["--duration", "10"] if args.quick else []))
    cl = ["closed-loop", "--terrain", "all", "--config", "all", "--pose-source", args.pose_source,
          "--laps", str(laps), "--out", str(out / "closed_loop")]
    for key, value in best.items():
        cl += ["--set", f"{key}={value}"]
    stage(f"3/4 closed loop ({args.pose_source} poses, {laps} laps)", cl)
    stage("4/4 report", ["report", str(out), "--out", str(out / "report")])
    index = (out / "report" / "index.html").resolve()
    console.print(f"demo finished in {time.perf_counter() - t0:.0f} s")
    print(f"report: {index}")
    return 0
