"""Run folders in the report: naming runs, cells and references, what a reader should know
about a run (its warnings), and a run's trajectory and APE-over-time figures."""

from __future__ import annotations

import json
import logging
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from reports import plots
from vslam.errors import VslamError

__all__ = ["FIGURE_ERRORS", "REFERENCE_NAMES", "RunIdentity", "Skip", "cell_label", "read_json",
           "repetition", "run_figures", "run_reference_kind", "run_warnings",
           "standalone_identity"]

log = logging.getLogger(__name__)

#: ``skip(figure title, why) -> entry``: records a figure that cannot be made, with a note.
Skip = Callable[[str, str], dict[str, Any]]

REFERENCE_NAMES = ("reference.tum", "ground_truth.tum", "gt.tum")
#: What each reference file is, for captions ("which reference a figure shows").
_REFERENCE_KIND = {"ground_truth.tum": "exact truth", "gt.tum": "ground truth",
                   "reference.tum": "reference", "ins.tum": "INS"}
#: Grid keys shown as a cell's name, in this order, with short names.
_CELL_KEYS = (("ORBextractor.nFeatures", "nFeatures"), ("ORBextractor.iniThFAST", "iniThFAST"),
              ("Stereo.ThDepth", "ThDepth"))
#: Errors a figure may raise on data it cannot draw; the figure is skipped with a note.
FIGURE_ERRORS = (VslamError, ValueError, KeyError, IndexError, OSError, np.linalg.LinAlgError)


def cell_label(settings: dict[str, Any]) -> str:
    """A cell's name from its grid settings: ``nFeatures 2000 · iniThFAST 20 · ThDepth 40``."""
    parts = [f"{short} {settings[key]}" for key, short in _CELL_KEYS if key in settings]
    known = {k for k, _ in _CELL_KEYS}
    parts += [f"{k} {v}" for k, v in sorted(settings.items()) if k not in known]
    return " · ".join(parts) if parts else "default settings"


def repetition(run_dir: Path) -> int | None:
    """The repetition index of a sweep run folder (``…/seq0_rep2`` → 2), None when unnamed."""
    m = re.search(r"_rep(\d+)$", run_dir.name)
    return int(m.group(1)) if m else None


def read_json(path: Path) -> dict[str, Any] | None:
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
    doc = read_json(run_dir / "run.json")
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


def run_reference_kind(run_dir: Path) -> str | None:
    """``ins`` or ``truth``: what the run's own figures in run.json were scored against."""
    doc = read_json(run_dir / "run.json")
    ref = doc.get("reference") if doc else None
    return str(ref) if ref else None



def read_tum(path: Path) -> Any:
    from vslam.io import read_trajectory

    return read_trajectory(f"tum:{path}")


@dataclass(frozen=True)
class RunIdentity:
    """Which run a figure shows: its folder, cell settings and repetition."""

    run_dir: Path
    settings: dict[str, Any]
    repetition: int | None

    def words(self) -> str:
        rep = f"repetition {self.repetition}" if self.repetition is not None else "single run"
        return f"cell {cell_label(self.settings)}, {rep} ({self.run_dir})"


def standalone_identity(run_dir: Path) -> RunIdentity:
    """A run not found through a sweep: its grid settings from run.json where it has them."""
    doc = read_json(run_dir / "run.json") or {}
    flat = _flatten(doc.get("settings") or {})
    settings = {k: flat[k] for k, _ in _CELL_KEYS if k in flat}
    return RunIdentity(run_dir, settings, repetition(run_dir))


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


def run_figures(ident: RunIdentity, fig_dir: Path, tag: str, plane: str,
                 missing: list[str], skip: Skip) -> list[dict]:
    """Top view and APE-over-time figures of one run folder; skipped with a note if impossible."""
    from vslam.metrics import ape

    run_dir = ident.run_dir
    online = run_dir / "frames.tum"
    title_traj, title_ape = f"Trajectories ({tag})", f"APE over time ({tag})"
    if not online.exists():
        missing.append(f"{online} (online SLAM poses)")
        return [skip(title_traj, f"{online} not found ({ident.words()})")]
    try:
        est = read_tum(online)
        kfs = read_tum(run_dir / "keyframes.tum") if (run_dir / "keyframes.tum").exists() \
            else None
        ref_path, ref_kind = _pick_reference(run_dir)
        ins_path = run_dir / "ins.tum"
    except FIGURE_ERRORS as err:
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
            ref = crop(read_tum(ref_path))
            res = ape(ref, est, align="se3")
        except FIGURE_ERRORS as err:
            why = (f"{online.name} has {len(est)} poses, too short to align to the {ref_kind}: "
                   f"{err}")
            log.warning("report: %s skipped: %s", run_dir, why)
            return [skip(title_traj, f"{why} ({ident.words()})"),
                    skip(title_ape, f"{why} ({ident.words()})")]
        series.append((ref_kind, ref.positions))
        ref_traj = ref
        if ins_path.exists() and ins_path != ref_path:
            series.append(("INS", crop(read_tum(ins_path)).positions))
        aligned = res.aligned_estimate if res.aligned_estimate is not None else est
        series.append(("SLAM online", aligned.positions))
        if kfs is not None:
            try:
                ka = ape(ref, kfs, align="se3").aligned_estimate
                series.append(("SLAM keyframes", (ka if ka is not None else kfs).positions))
            except FIGURE_ERRORS as err:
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

