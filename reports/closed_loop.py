"""Closed-loop results in the report, read as :class:`control_loop.report.ClosedLoopReport`:
the results table, one outcome line per run (with what a reader must know about it), and per
terrain E(t) against the barrier, the robot paths and the wheel-speed tracking."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from markupsafe import Markup

from control_loop.report import ClosedLoopReport, ClosedLoopRun, table_cells
from reports import plots
from reports.runs import FIGURE_ERRORS, Skip
from vslam.errors import VslamError

__all__ = ["ClosedLoopSection", "closed_loop_section"]

#: The report table's columns (of ``control_loop.report.TABLE_HEADERS``).
HEADERS = ["terrain", "config", "pose source", "outcome", "max E (m)", "RMS E (m)",
           "min margin (m)", "capped (s)", "wheel RMSE (rad/s)", "NMPC p50/p99 (ms)",
           "pose APE (m)"]


@dataclass
class ClosedLoopSection:
    """The closed-loop table (None without runs), its figures and one outcome per run."""

    table: dict[str, Any] | None = None
    figures: list[dict[str, Any]] = field(default_factory=list)
    outcomes: list[dict[str, Any]] = field(default_factory=list)


def _row(run: ClosedLoopRun) -> list[Any]:
    """One table row, the outcome styled."""
    cells: dict[str, Any] = table_cells(run)
    cells["outcome"] = (Markup('<span class="ok">completed</span>') if run.completed else
                        Markup('<span class="bad">stopped: {}</span>').format(run.stopped_by))
    return [cells[h] for h in HEADERS]


def _warnings(run: ClosedLoopRun, barrier: float) -> list[str]:
    """What a reader must know about one run: rejected poses, and a true error past the
    barrier that the supervisor's pose did not show."""
    out = []
    if run.poses_rejected > 0:
        out.append(f"{run.poses_rejected} poses rejected by the pose monitor")
    e_true = run.max_E_true
    if math.isfinite(e_true) and e_true >= barrier > run.max_E:
        out.append(f"the true pose crossed the barrier (max E {e_true:.3f} m ≥ O = "
                   f"{barrier:g} m) while the supervisor's pose did not")
    return out


def _outcome(run: ClosedLoopRun, barrier: float) -> dict[str, Any]:
    """The summary's line for one run: how it ended against O, the true error, a fault."""
    what = "completed" if run.completed else f"stopped by {run.stopped_by}"
    text = f"{what}; max E {run.max_E:.3f} m against O = {barrier:g} m"
    if math.isfinite(run.max_E_true) and run.pose_source != "truth":
        text += f" (true pose: max E {run.max_E_true:.3f} m)"
    if run.fault:
        text += f"; injected fault: {run.fault}"
    return {"name": f"{run.terrain} / {run.config} (pose source {run.pose_source})",
            "ok": run.completed, "text": text, "warnings": _warnings(run, barrier)}


def _terrain_figures(sel: Sequence[ClosedLoopRun], terrain: str, barrier: float, where: Path,
                     fig_dir: Path, tag: str, skip: Skip) -> list[dict[str, Any]]:
    """E(t) against O, robot paths and the last run's wheel tracking on one terrain."""
    figs: list[dict[str, Any]] = []
    names = ", ".join(f"{r.config} (pose source {r.pose_source})" for r in sel)
    who = f"Runs: {terrain}: {names} ({where})."
    try:
        p = plots.barrier_plot([(r.config, r.series.t, r.series.E, r.series.state)
                                for r in sel if r.series is not None], barrier,
                               fig_dir / f"barrier_{terrain}{tag}.png",
                               f"E(t) against the barrier — {terrain}")
        figs.append({"title": f"E(t) against O ({terrain})", "src": f"figures/{p.name}",
                     "caption": f"{who} E = ‖x_msr − xʳ‖ with x_msr the pose the supervisor "
                                "sees (its pose source); shaded: supervisor CAP / BRAKE / "
                                "SAFE_STOP."})
    except FIGURE_ERRORS as err:
        figs.append(skip(f"E(t) against O ({terrain})", f"{who} {err!r}"))
    try:
        tops = [("reference path", sel[0].series.ref[:, :2])]
        tops += [(r.config, r.series.pose[:, :2]) for r in sel]
        p = plots.trajectory_topview(tops, fig_dir / f"robot_{terrain}{tag}.png",
                                     f"Robot paths — {terrain}")
        figs.append({"title": f"Robot paths ({terrain})", "src": f"figures/{p.name}",
                     "caption": f"{who} Reference: the lemniscate path (x–y)."})
    except FIGURE_ERRORS as err:
        figs.append(skip(f"Robot paths ({terrain})", f"{who} {err!r}"))
    last = sel[-1]
    name = f"{last.terrain}/{last.config}"
    if len(last.series.wheel_ref):
        try:
            p = plots.wheel_tracking_plot(last.series.t, last.series.wheel_ref,
                                          last.series.wheel_meas,
                                          fig_dir / f"wheels_{terrain}{tag}.png",
                                          f"Wheel-speed tracking — {name}")
            figs.append({"title": f"Wheel-speed tracking ({name})", "src": f"figures/{p.name}",
                         "caption": f"Run: {name} (pose source {last.pose_source}, {where}). "
                                    "Reference: the supervisor's wheel-speed command."})
        except FIGURE_ERRORS as err:
            figs.append(skip(f"Wheel-speed tracking ({name})", f"{err!r}"))
    return figs


def _series_problem(npz: Path, err: VslamError | None) -> str:
    """The missing-list entry of a run's absent (``err`` None) or unreadable time series."""
    if err is None:
        return f"{npz} (time series of {npz.stem.replace('_', '/', 1)})"
    return f"{npz}: unreadable time series ({err})"


def closed_loop_section(files: Sequence[Path], fig_dir: Path, missing: list[str],
                        skip: Skip) -> ClosedLoopSection:
    """The closed-loop table, its figures and one outcome line per run for the summary."""
    sec = ClosedLoopSection()
    rows: list[list[Any]] = []
    for idx, f in enumerate(files):
        try:
            rep = ClosedLoopReport.load(f, on_series_error=lambda npz, err: missing.append(
                _series_problem(npz, err)))
        except VslamError as err:
            missing.append(f"{err} (not a readable closed_loop.json)")
            continue
        rows += [_row(r) for r in rep.runs]
        sec.outcomes += [_outcome(r, rep.barrier_O) for r in rep.runs]
        drawn = [r for r in rep.runs if r.series is not None]
        tag = "" if len(files) == 1 else f"_{idx}"
        for terrain in sorted({r.terrain for r in drawn}):
            sel = [r for r in drawn if r.terrain == terrain]
            sec.figures += _terrain_figures(sel, terrain, rep.barrier_O, f, fig_dir, tag, skip)
    sec.table = {"headers": HEADERS, "rows": rows} if rows else None
    return sec
