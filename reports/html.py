"""The static HTML report: a summary first (best cell or tie, closed-loop outcomes, the warnings
of the runs behind them), then sweep tables, Pareto plot, trajectories, APE over time,
closed-loop E(t) against the barrier, wheel tracking and the actuation table; every figure a PNG
whose caption names the run (cell settings, repetition) and the reference it is scored against.

``build_report(dirs, out)`` scans result folders for what it knows (``summary.json`` from a
sweep, ``run.json`` + TUM files from a run, ``closed_loop.json`` + ``*.npz`` series from the
closed loop, ``actuation.json``), renders what is there and lists what is missing. A figure that
cannot be made (a run too short to align, a broken series) is skipped with a note in the page;
it never aborts the report.
"""


from __future__ import annotations

import datetime as _dt
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from jinja2 import Environment, FileSystemLoader, select_autoescape

from reports import plots
from reports.closed_loop import closed_loop_section
from reports.runs import read_json, run_figures, run_warnings, standalone_identity
from reports.sweeps import sweep_section
from vslam.errors import InputFileError

__all__ = ["Report", "build_report", "find_artifacts"]

log = logging.getLogger(__name__)


@dataclass
class Artifacts:
    """What was found in the input folders."""

    sweeps: list[Path] = field(default_factory=list)
    runs: list[Path] = field(default_factory=list)
    closed_loops: list[Path] = field(default_factory=list)
    actuation: list[Path] = field(default_factory=list)


@dataclass(frozen=True)
class Report:
    """Where the report went, what it holds, what was missing and which figures were skipped."""

    index: Path
    figures: list[Path]
    missing: list[str]
    skipped: list[str] = field(default_factory=list)
    verdicts: list[str] = field(default_factory=list)


def find_artifacts(dirs: Sequence[Path]) -> Artifacts:
    """Walk the folders (two levels deep) for known result files."""
    art = Artifacts()
    for d in dirs:
        if not d.exists():
            raise InputFileError(f"{d}: result folder not found")
        if d.is_file():
            if d.name == "actuation.json" or d.suffix == ".json":
                art.actuation.append(d)
            continue
        for f in sorted([*d.glob("summary.json"), *d.glob("*/summary.json")]):
            art.sweeps.append(f.parent)
        for f in sorted([*d.glob("run.json"), *d.glob("*/run.json")]):
            art.runs.append(f.parent)
        for f in sorted([*d.glob("closed_loop.json"), *d.glob("*/closed_loop.json")]):
            art.closed_loops.append(f)
        for f in sorted([*d.glob("actuation.json"), *d.glob("*/actuation.json")]):
            art.actuation.append(f)
    return art



def _actuation_section(files: Sequence[Path]) -> dict | None:
    """Table III from the first ``actuation.json`` with controllers, best per column marked."""
    keys = [("peak_time_s", "Peak time (s)"), ("overshoot_mps", "Max overshoot (m/s)"),
            ("settling_time_s", "Settling time (s)"),
            ("steady_state_error_mps", "Steady-state error (m/s)")]
    for f in files:
        doc = read_json(f)
        ctrls = doc.get("controllers") if doc else None
        if not ctrls:
            continue
        best = {}
        for k, _ in keys:
            vals = [c[k] for c in ctrls if c.get(k) is not None and math.isfinite(c[k])]
            best[k] = min(vals) if vals else None
        rows = []
        for c in ctrls:
            row = [{"text": c["name"], "cls": "", "note": ""}]
            for k, _ in keys:
                v = c.get(k)
                on = v is not None and best[k] is not None and math.isclose(v, best[k])
                row.append({"text": "–" if v is None else f"{v:.3f}",
                            "cls": "best" if on else "", "note": ""})
            rows.append(row)
        return {"headers": ["Controller", *(h for _, h in keys)], "rows": rows,
                "source": str(f)}
    return None


# --- the page -------------------------------------------------------------------------------

def _render(out: Path, **context: Any) -> Path:
    """Write ``out/index.html`` from the page template."""
    env = Environment(loader=FileSystemLoader(Path(__file__).parent / "templates"),
                      autoescape=select_autoescape(["html", "j2"]))
    html = env.get_template("report.html.j2").render(
        generated=_dt.datetime.now().isoformat(timespec="seconds"), **context)
    index = out / "index.html"
    index.write_text(html)
    return index


def build_report(dirs: Sequence[Path], out: Path, title: str = "vslam-workbench report",
                 plane: str = "auto", max_runs: int = 4) -> Report:
    """Render ``out/index.html`` and ``out/figures/*.png`` from the given result folders.

    ``plane`` picks the trajectory top view: ``auto`` (the two axes of largest extent, so
    KITTI's camera frame shows x–z), ``xy``, ``xz`` or ``yz``; ``max_runs`` bounds how many run
    folders get trajectory figures.
    """
    plots.plane_axes(np.zeros((0, 3)), plane)  # refuse a bad --plane before any work
    art = find_artifacts([Path(d) for d in dirs])
    out.mkdir(parents=True, exist_ok=True)
    fig_dir = out / "figures"
    fig_dir.mkdir(exist_ok=True)
    missing: list[str] = []
    skipped: list[str] = []

    def skip(fig_title: str, why: str) -> dict[str, Any]:
        skipped.append(f"{fig_title}: {why}")
        return {"title": fig_title, "skipped": why}

    sweeps = sweep_section(art.sweeps, fig_dir, missing, skip)
    figures, warnings, idents = sweeps.figures, sweeps.warnings, sweeps.idents
    for run_dir in art.runs:
        if run_dir not in idents:
            idents[run_dir] = standalone_identity(run_dir)
            warnings += [f"{run_dir}: {w}" for w in run_warnings(run_dir)]
    for j, ident in enumerate(list(idents.values())[:max_runs]):
        figures += run_figures(ident, fig_dir, f"run{j}", plane, missing, skip)
    closed = closed_loop_section(art.closed_loops, fig_dir, missing, skip)
    figures += closed.figures
    for o in closed.outcomes:
        warnings += [f"closed loop {o['name']}: {w}" for w in o["warnings"]]
    if not art.closed_loops:
        missing.append("closed-loop results (closed_loop.json)")
    actuation = _actuation_section(art.actuation)
    if actuation is None:
        missing.append("actuation comparison (actuation.json)")
    index = _render(out, title=title, sources=[str(d) for d in dirs], missing=missing,
                    skipped=skipped, best_lines=sweeps.best_lines, outcomes=closed.outcomes,
                    warnings=warnings, sweep_tables=sweeps.tables, figures=figures,
                    closed_loop=closed.table, actuation=actuation)
    written = sorted({fig_dir / Path(f["src"]).name for f in figures if "src" in f})
    return Report(index, written, missing, skipped,
                  [f"{b['scope']}: {b['verdict']}" for b in sweeps.best_lines])
