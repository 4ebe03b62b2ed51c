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
import json
import logging
import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from jinja2 import Environment, FileSystemLoader, select_autoescape
from markupsafe import Markup

from reports import plots
from tuning.ranking import Ranking, best_cell, cell_stats
from tuning.tables import (
    COLUMNS,
    LEAD_HEADERS,
    CellSummary,
    Column,
    cells_from_summary,
    format_cell,
    lead_cells,
    tables_by_depth,
)
from vslam.errors import InputFileError, VslamError

__all__ = ["Report", "build_report", "find_artifacts"]

log = logging.getLogger(__name__)

#: File names a run folder may hold its reference trajectory under (first found wins).
REFERENCE_NAMES = ("reference.tum", "ground_truth.tum", "gt.tum")
#: What each reference file is, for captions ("which reference a figure shows").
_REFERENCE_KIND = {"ground_truth.tum": "exact truth", "gt.tum": "ground truth",
                   "reference.tum": "reference", "ins.tum": "INS"}
#: Grid keys shown as a cell's name, in this order, with short names.
_CELL_KEYS = (("ORBextractor.nFeatures", "nFeatures"), ("ORBextractor.iniThFAST", "iniThFAST"),
              ("Stereo.ThDepth", "ThDepth"))
#: Errors a figure may raise on data it cannot draw; the figure is skipped with a note.
_FIGURE_ERRORS = (VslamError, ValueError, KeyError, IndexError, OSError, np.linalg.LinAlgError)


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


# --- naming runs, cells and references --------------------------------------------------------

def cell_label(settings: dict[str, Any]) -> str:
    """A cell's name from its grid settings: ``nFeatures 2000 · iniThFAST 20 · ThDepth 40``."""
    parts = [f"{short} {settings[key]}" for key, short in _CELL_KEYS if key in settings]
    known = {k for k, _ in _CELL_KEYS}
    parts += [f"{k} {v}" for k, v in sorted(settings.items()) if k not in known]
    return " · ".join(parts) if parts else "default settings"


def _repetition(run_dir: Path) -> int | None:
    """The repetition index of a sweep run folder (``…/seq0_rep2`` → 2), None when unnamed."""
    m = re.search(r"_rep(\d+)$", run_dir.name)
    return int(m.group(1)) if m else None


def _read_json(path: Path) -> dict[str, Any] | None:
    """A JSON object from ``path``, None (with a log line) when absent or unreadable."""
    try:
        doc = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        log.debug("cannot read %s: %s", path, err)
        return None
    return doc if isinstance(doc, dict) else None


def run_warnings(run_dir: Path) -> list[str]:
    """What a reader should know about one SLAM run before trusting its figures.

    From ``run.json``: its ``warnings`` list when it has one, and lost, skipped, frozen frames,
    relocalisations and map restarts (each a reason the trajectory may have gaps or jumps).
    """
    doc = _read_json(run_dir / "run.json")
    if doc is None:
        return ["no readable run.json"]
    out = [str(w) for w in doc.get("warnings") or []]
    frames = doc.get("frames")
    of = f" of {frames}" if isinstance(frames, int) else ""
    for key, what in (("lost_frames", "frames lost"), ("skipped_frames", "frames skipped"),
                      ("frozen_frames", "frozen frames held"),
                      ("relocalizations", "relocalisations")):
        n = doc.get(key)
        if isinstance(n, int | float) and not isinstance(n, bool) and n > 0:
            out.append(f"{int(n)}{of if key != 'relocalizations' else ''} {what}")
    maps = doc.get("maps")
    if isinstance(maps, int) and maps > 1:
        out.append(f"tracking restarted: {maps} maps")
    return out


def _run_reference_kind(run_dir: Path) -> str | None:
    """``ins`` or ``truth``: what the run's own figures in run.json were scored against."""
    doc = _read_json(run_dir / "run.json")
    ref = doc.get("reference") if doc else None
    return str(ref) if ref else None


# --- sweep: tables and the best cell ----------------------------------------------------------

def _rank(cells: Sequence[CellSummary], key: str, better: str) -> Ranking:
    return best_cell(cell_stats(cells, key, label=lambda c: cell_label(c.settings)), key,
                     better=better)


def _sweep_table(cells: Sequence[CellSummary], title: str) -> dict[str, Any]:
    """One table; a column's best cell marked only when it beats the runner-up (Welch)."""
    ranks = {c.summary_key: _rank(cells, c.summary_key, c.better) for c in COLUMNS
             if c.better in ("low", "high") and len(cells) > 1}
    rows = []
    for cell in cells:
        row: list[dict[str, Any]] = [{"text": t, "cls": "", "note": ""} for t in lead_cells(cell)]
        for col in COLUMNS:
            r = ranks.get(col.summary_key)
            cls, note = "", ""
            if r is not None and r.leader is not None and r.leader.cell is cell:
                cls, note = ("best", r.verdict) if r.best is not None else ("lead", r.verdict)
            row.append({"text": format_cell(cell, col), "cls": cls, "note": note})
        rows.append(row)
    return {"title": title, "headers": [*LEAD_HEADERS, *(c.header for c in COLUMNS)],
            "rows": rows}


def _accuracy_key(cells: Sequence[CellSummary]) -> str:
    """APE against exact truth where the runs have it (INS-scored APE is the INS's noise)."""
    has_truth = any(math.isfinite(c.get("ape_odom_truth_mm")) for c in cells)
    return "ape_odom_truth_mm" if has_truth else "ape_odom_mm"


def _reference_words(key: str, cells: Sequence[CellSummary]) -> str:
    """Which reference an accuracy key of these cells is scored against, for a reader."""
    if key.endswith("_truth_mm"):
        return "exact truth"
    kinds = {_run_reference_kind(Path(d)) for c in cells for d in c.run_dirs[:1]} - {None}
    names = {"ins": "INS", "truth": "ground truth"}
    return " / ".join(sorted(names.get(k, k) for k in kinds if k)) or "the runs' reference"


def _best_summary(sweep: Path, seq: str, cells: Sequence[CellSummary]) -> dict[str, Any]:
    """The summary line of one sweep sequence: best cell or tie, on which metric and reference."""
    key = _accuracy_key(cells)
    rank = _rank(cells, key, "low")
    ref = _reference_words(key, cells)
    header = next(c.header for c in COLUMNS if c.summary_key == key)
    pick = rank.best or rank.leader
    cell = pick.cell if pick is not None else None
    failed = sum(c.failed for c in cells)
    detail = ""
    if cell is not None:
        n = cell.runs - cell.failed
        detail = (f"{cell_label(cell.settings)}: {format_cell(cell, _column(key))} mm over {n} "
                  f"repetition{'s' if n != 1 else ''}")
        if rank.tie and rank.runner_up is not None:
            other = rank.runner_up.cell
            detail += (f"; runner-up {cell_label(other.settings)}: "
                       f"{format_cell(other, _column(key))} mm")
    return {"scope": f"{seq} ({sweep})", "metric": f"{header} against {ref}",
            "verdict": rank.verdict if rank.leader is not None else rank.reason,
            "tie": rank.tie, "detail": detail, "cell": cell, "failed": failed, "rank": rank}


def _column(key: str) -> Column:
    return next(c for c in COLUMNS if c.summary_key == key)


# --- figures --------------------------------------------------------------------------------

def _read_tum(path: Path) -> Any:
    from vslam.io import read_trajectory

    return read_trajectory(f"tum:{path}")


@dataclass(frozen=True)
class _RunIdentity:
    """Which run a figure shows: its folder, cell settings and repetition."""

    run_dir: Path
    settings: dict[str, Any]
    repetition: int | None

    def words(self) -> str:
        rep = f"repetition {self.repetition}" if self.repetition is not None else "single run"
        return f"cell {cell_label(self.settings)}, {rep} ({self.run_dir})"


def _standalone_identity(run_dir: Path) -> _RunIdentity:
    """A run not found through a sweep: its grid settings from run.json where it has them."""
    doc = _read_json(run_dir / "run.json") or {}
    flat = _flatten(doc.get("settings") or {})
    settings = {k: flat[k] for k, _ in _CELL_KEYS if k in flat}
    return _RunIdentity(run_dir, settings, _repetition(run_dir))


def _flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        name = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, name + "."))
        else:
            out[name] = v
    return out


def _pick_reference(run_dir: Path) -> tuple[Path | None, str]:
    """The trajectory figures align to: exact truth when the folder has it, else the INS."""
    for name in (*REFERENCE_NAMES, "ins.tum"):
        if (run_dir / name).exists():
            return run_dir / name, _REFERENCE_KIND[name]
    return None, ""


def _run_figures(ident: _RunIdentity, fig_dir: Path, tag: str, plane: str,
                 missing: list[str], skip: Callable[[str, str], dict[str, Any]]) -> list[dict]:
    """Top view and APE-over-time figures of one run folder; skipped with a note if impossible."""
    from vslam.metrics import ape

    run_dir = ident.run_dir
    online = run_dir / "frames.tum"
    title_traj, title_ape = f"Trajectories ({tag})", f"APE over time ({tag})"
    if not online.exists():
        missing.append(f"{online} (online SLAM poses)")
        return [skip(title_traj, f"{online} not found ({ident.words()})")]
    try:
        est = _read_tum(online)
        kfs = _read_tum(run_dir / "keyframes.tum") if (run_dir / "keyframes.tum").exists() \
            else None
        ref_path, ref_kind = _pick_reference(run_dir)
        ins_path = run_dir / "ins.tum"
    except _FIGURE_ERRORS as err:
        return [skip(title_traj, f"cannot read the run's trajectories: {err} ({ident.words()})")]
    figs: list[dict] = []
    series: list[tuple[str, np.ndarray]] = []
    if ref_path is None:
        missing.append(f"{run_dir}: no reference trajectory "
                       f"({' / '.join((*REFERENCE_NAMES, 'ins.tum'))})")
        series.append(("SLAM online", est.positions))
        if kfs is not None:
            series.append(("SLAM keyframes", kfs.positions))
        ref_traj = est
        caption_ref = "no reference: SLAM poses as published, not aligned"
        figs.append(skip(title_ape, f"no reference trajectory in {run_dir} ({ident.words()})"))
    else:
        span = (est.timestamps[0] - 1e-6, est.timestamps[-1] + 1e-6) if len(est) else (0.0, 0.0)

        def crop(traj: Any) -> Any:  # the reference over the span the SLAM ran (--max-frames)
            keep = (traj.timestamps >= span[0]) & (traj.timestamps <= span[1])
            return traj[keep] if keep.any() else traj

        try:
            ref = crop(_read_tum(ref_path))
            res = ape(ref, est, align="se3")
        except _FIGURE_ERRORS as err:
            why = (f"{online.name} has {len(est)} poses, too short to align to the {ref_kind}: "
                   f"{err}")
            log.warning("report: %s skipped: %s", run_dir, why)
            return [skip(title_traj, f"{why} ({ident.words()})"),
                    skip(title_ape, f"{why} ({ident.words()})")]
        series.append((ref_kind, ref.positions))
        ref_traj = ref
        if ins_path.exists() and ins_path != ref_path:
            series.append(("INS", crop(_read_tum(ins_path)).positions))
        aligned = res.aligned_estimate if res.aligned_estimate is not None else est
        series.append(("SLAM online", aligned.positions))
        if kfs is not None:
            try:
                ka = ape(ref, kfs, align="se3").aligned_estimate
                series.append(("SLAM keyframes", (ka if ka is not None else kfs).positions))
            except _FIGURE_ERRORS as err:
                log.warning("report: keyframes of %s not drawn: %s", run_dir, err)
        caption_ref = f"SE(3)-aligned to the {ref_kind} ({ref_path.name})"
        if res.reference is not None:
            p = plots.error_over_time(res.reference.timestamps, res.errors,
                                      fig_dir / f"ape_{tag}.png", "APE (m)",
                                      f"APE of online poses against the {ref_kind} — {tag}")
            figs.append({"title": title_ape, "src": f"figures/{p.name}",
                         "caption": f"Run: {ident.words()}. Reference: {ref_kind} "
                                    f"({ref_path.name}), SE(3)-aligned."})
    axes = plots.plane_axes(series[0][1], plane, down=_camera_down(ref_traj))
    view = f"{'xyz'[axes[0]]}–{'xyz'[axes[1]]}"
    how = "the two axes of largest extent" if plane == "auto" else f"--plane {plane}"
    if axes != plots.plane_axes(series[0][1], plane):
        how = ("the path's long axis and the horizontal one: the two smaller extents are "
               "close, so the cameras' image-down axis marks the vertical")
    p = plots.trajectory_topview(series, fig_dir / f"traj_{tag}.png",
                                 f"Top view ({view}) — {tag}", axes)
    figs.insert(0, {"title": title_traj, "src": f"figures/{p.name}",
                    "caption": f"Run: {ident.words()}. Reference: {caption_ref}. "
                               f"Top view {view} ({how})."})
    return figs


def _camera_down(traj: Any) -> np.ndarray | None:
    """World direction of the cameras' image-down (y) axis, averaged; None without poses."""
    if traj is None or not len(traj):
        return None
    from scipy.spatial.transform import Rotation

    d = Rotation.from_quat(traj.quaternions).apply([0.0, 1.0, 0.0]).mean(axis=0)
    return d if np.linalg.norm(d) > 1e-6 else None


# --- closed loop ----------------------------------------------------------------------------

def _closed_loop_section(files: Sequence[Path], fig_dir: Path, missing: list[str],
                         skip: Callable[[str, str], dict[str, Any]]
                         ) -> tuple[dict | None, list[dict], list[dict[str, Any]]]:
    """The closed-loop table, its figures and one outcome line per run for the summary."""
    headers = ["terrain", "config", "pose source", "outcome", "max E (m)", "RMS E (m)",
               "min margin (m)", "capped (s)", "wheel RMSE (rad/s)", "NMPC p50/p99 (ms)",
               "pose APE (m)"]
    rows: list[list[Any]] = []
    figs: list[dict] = []
    outcomes: list[dict[str, Any]] = []
    for idx, f in enumerate(files):
        doc = _read_json(f)
        if doc is None:
            missing.append(f"{f}: not a readable closed_loop.json")
            continue
        barrier = float(doc.get("barrier_O", 0.4))
        series = []
        for run in doc.get("runs", []):
            ok = bool(run.get("completed"))
            src = run.get("pose_source", doc.get("pose_source", "–"))
            outcome = (Markup('<span class="ok">completed</span>') if ok else
                       Markup('<span class="bad">stopped: {}</span>').format(
                           run.get("stopped_by")))
            p50, p99 = run.get("nmpc_ms_p50"), run.get("nmpc_ms_p99")
            nm = "–" if p50 is None else f"{p50:.3f} / {p99:.3f}"
            ape_v = run.get("pose_ape_rmse")
            max_e = _num(run.get("max_E"))
            rows.append([run.get("terrain"), run.get("config"), src, outcome,
                         f"{max_e:.3f}", f"{_num(run.get('rms_E')):.3f}",
                         f"{_num(run.get('min_margin')):.3f}",
                         f"{_num(run.get('time_capped_s'), 0.0):.1f}",
                         f"{_num(run.get('wheel_rmse')):.4f}", nm,
                         "–" if ape_v is None else f"{ape_v:.3f}"])
            what = "completed" if ok else f"stopped by {run.get('stopped_by')}"
            text = f"{what}; max E {max_e:.3f} m against O = {barrier:g} m"
            e_true = _num(run.get("max_E_true"))
            if math.isfinite(e_true) and src != "truth":
                text += f" (true pose: max E {e_true:.3f} m)"
            if run.get("fault"):
                text += f"; injected fault: {run['fault']}"
            outcomes.append({"name": f"{run.get('terrain')} / {run.get('config')} "
                                     f"(pose source {src})",
                             "ok": ok, "text": text, "warnings": _closed_loop_warnings(
                                 run, barrier, e_true)})
            npz = f.parent / f"{run.get('terrain')}_{run.get('config')}.npz"
            if npz.exists():
                try:
                    with np.load(npz) as z:
                        series.append((f"{run.get('terrain')}/{run.get('config')}", dict(z),
                                       src))
                except (OSError, ValueError) as err:
                    missing.append(f"{npz}: unreadable time series ({err})")
            else:
                missing.append(f"{npz} (time series of {run.get('terrain')}/{run.get('config')})")
        tag = "" if len(files) == 1 else f"_{idx}"
        for terrain in sorted({name.split("/")[0] for name, _, _ in series}):
            sel = [(n, z, s) for n, z, s in series if n.startswith(terrain + "/")]
            names = ", ".join(f"{n.split('/')[1]} (pose source {s})" for n, _, s in sel)
            who = f"Runs: {terrain}: {names} ({f})."
            try:
                p = plots.barrier_plot([(n.split("/")[1], z["t"], z["E"], z["state"])
                                        for n, z, _ in sel], barrier,
                                       fig_dir / f"barrier_{terrain}{tag}.png",
                                       f"E(t) against the barrier — {terrain}")
                figs.append({"title": f"E(t) against O ({terrain})", "src": f"figures/{p.name}",
                             "caption": f"{who} E = ‖x_msr − xʳ‖ with x_msr the pose the "
                                        "supervisor sees (its pose source); shaded: supervisor "
                                        "CAP / BRAKE / SAFE_STOP."})
            except _FIGURE_ERRORS as err:
                figs.append(skip(f"E(t) against O ({terrain})", f"{who} {err!r}"))
            try:
                tops = [("reference path", sel[0][1]["ref"][:, :2])]
                tops += [(n.split("/")[1], z["pose"][:, :2]) for n, z, _ in sel]
                p = plots.trajectory_topview(tops, fig_dir / f"robot_{terrain}{tag}.png",
                                             f"Robot paths — {terrain}")
                figs.append({"title": f"Robot paths ({terrain})", "src": f"figures/{p.name}",
                             "caption": f"{who} Reference: the lemniscate path (x–y)."})
            except _FIGURE_ERRORS as err:
                figs.append(skip(f"Robot paths ({terrain})", f"{who} {err!r}"))
            name, z, src = sel[-1]
            if "wheel_ref" in z and len(z["wheel_ref"]):
                try:
                    p = plots.wheel_tracking_plot(z["t"], z["wheel_ref"], z["wheel_meas"],
                                                  fig_dir / f"wheels_{terrain}{tag}.png",
                                                  f"Wheel-speed tracking — {name}")
                    figs.append({"title": f"Wheel-speed tracking ({name})",
                                 "src": f"figures/{p.name}",
                                 "caption": f"Run: {name} (pose source {src}, {f}). Reference: "
                                            "the supervisor's wheel-speed command."})
                except _FIGURE_ERRORS as err:
                    figs.append(skip(f"Wheel-speed tracking ({name})", f"{err!r}"))
    return ({"headers": headers, "rows": rows} if rows else None), figs, outcomes


def _closed_loop_warnings(run: dict[str, Any], barrier: float, e_true: float) -> list[str]:
    """What a reader must know about one closed-loop run: its own warnings, rejected poses,
    and a true error past the barrier that the supervisor's pose did not show."""
    out = [str(w) for w in run.get("warnings") or []]
    rejected = run.get("poses_rejected")
    if isinstance(rejected, int) and rejected > 0:
        out.append(f"{rejected} poses rejected by the pose monitor")
    if math.isfinite(e_true) and e_true >= barrier > _num(run.get("max_E"), -math.inf):
        out.append(f"the true pose crossed the barrier (max E {e_true:.3f} m ≥ O = "
                   f"{barrier:g} m) while the supervisor's pose did not")
    return out


def _num(v: Any, default: float = math.nan) -> float:
    """A JSON number as float (None and non-numbers as ``default``)."""
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else default


def _actuation_section(files: Sequence[Path]) -> dict | None:
    keys = [("peak_time_s", "Peak time (s)"), ("overshoot_mps", "Max overshoot (m/s)"),
            ("settling_time_s", "Settling time (s)"),
            ("steady_state_error_mps", "Steady-state error (m/s)")]
    for f in files:
        doc = _read_json(f)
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

    sweep_tables, figures = [], []
    best_lines: list[dict[str, Any]] = []
    idents: dict[Path, _RunIdentity] = {}
    warnings: list[str] = []
    if not art.sweeps:
        missing.append("sweep results (summary.json)")
    for i, sweep in enumerate(art.sweeps):
        payload = _read_json(sweep / "summary.json")
        if payload is None:
            missing.append(f"{sweep / 'summary.json'}: not a readable sweep summary")
            continue
        cells = cells_from_summary(payload)
        for (seq, depth), group in sorted(tables_by_depth(cells).items()):
            sweep_tables.append(_sweep_table(group, f"{seq} — ThDepth {depth}"))
        by_seq: dict[str, list[CellSummary]] = {}
        for c in cells:
            by_seq.setdefault(c.sequence, []).append(c)
        for seq, group in sorted(by_seq.items()):
            line = _best_summary(sweep, seq, group)
            best_lines.append(line)
            cell = line["cell"]
            if cell is None:
                continue
            for err in cell.errors:
                warnings.append(f"{cell_label(cell.settings)} ({seq}): failed repetition: {err}")
            for d in cell.run_dirs:
                run_dir = Path(d)
                for w in run_warnings(run_dir):
                    rep = _repetition(run_dir)
                    warnings.append(f"{cell_label(cell.settings)} ({seq}), repetition "
                                    f"{'?' if rep is None else rep}: {w}")
            if cell.run_dirs:
                first = Path(cell.run_dirs[0])
                idents.setdefault(first, _RunIdentity(first, dict(cell.settings),
                                                      _repetition(first)))
        try:
            p = plots.pareto_plot(cells, fig_dir / f"pareto_{i}.png")
            acc = _accuracy_key(cells)
            figures.append({"title": "Pareto: accuracy against CPU", "src": f"figures/{p.name}",
                            "caption": f"Every cell of {sweep}, mean over its repetitions. "
                                       f"Accuracy: {_column(acc).header} against "
                                       f"{_reference_words(acc, cells)}."})
        except _FIGURE_ERRORS as err:
            figures.append(skip("Pareto: accuracy against CPU", f"{sweep}: {err!r}"))
        failed = sum(c.failed for c in cells)
        if failed:
            missing.append(f"{failed} failed run(s) in {sweep} (see summary.json errors)")
    for run_dir in art.runs:
        if run_dir not in idents:
            idents[run_dir] = _standalone_identity(run_dir)
            warnings += [f"{run_dir}: {w}" for w in run_warnings(run_dir)]
    for j, ident in enumerate(list(idents.values())[:max_runs]):
        figures += _run_figures(ident, fig_dir, f"run{j}", plane, missing, skip)
    closed, cl_figs, outcomes = _closed_loop_section(art.closed_loops, fig_dir, missing, skip)
    figures += cl_figs
    for o in outcomes:
        warnings += [f"closed loop {o['name']}: {w}" for w in o["warnings"]]
    if not art.closed_loops:
        missing.append("closed-loop results (closed_loop.json)")
    actuation = _actuation_section(art.actuation)
    if actuation is None:
        missing.append("actuation comparison (actuation.json)")
    env = Environment(loader=FileSystemLoader(Path(__file__).parent / "templates"),
                      autoescape=select_autoescape(["html", "j2"]))
    html = env.get_template("report.html.j2").render(
        title=title, generated=_dt.datetime.now().isoformat(timespec="seconds"),
        sources=[str(d) for d in dirs], missing=missing, skipped=skipped,
        best_lines=best_lines, outcomes=outcomes, warnings=warnings,
        sweep_tables=sweep_tables, figures=figures, closed_loop=closed, actuation=actuation)
    index = out / "index.html"
    index.write_text(html)
    written = sorted({fig_dir / Path(f["src"]).name for f in figures if "src" in f})
    return Report(index, written, missing, skipped,
                  [f"{b['scope']}: {b['verdict']}" for b in best_lines])
