"""KITTI odometry benchmark drift: translational error (%) and rotational error (deg/100 m).

As the KITTI devkit (``evaluate_odometry.cpp``): segment lengths 100, 200, …, 800 m measured
on the ground truth's path, start frames every 10 frames, the segment ends at the first frame
whose distance exceeds start + length; error pose E = (P_i⁻¹P_j)⁻¹(Q_i⁻¹Q_j), translational
error ‖t_E‖/length, rotational error acos((tr R_E − 1)/2)/length; both averaged over all
segments. Vectorised over start frames.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vslam.errors import AssociationError, SettingsError
from vslam.metrics.align import Alignment, align_trajectory
from vslam.metrics.associate import AssociationSettings, associate
from vslam.metrics.raw import relative_translations
from vslam.trajectory import Trajectory

__all__ = ["KITTI_LENGTHS", "DriftResult", "kitti_drift", "kitti_segment_errors"]

KITTI_LENGTHS: tuple[float, ...] = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)


@dataclass(frozen=True, eq=False)
class DriftResult:
    """Mean KITTI drift over all segments, and per segment length."""

    translational_pct: float
    rotational_deg_per_100m: float
    segments: int
    lengths: tuple[float, ...]
    per_length_pct: tuple[float, ...]
    per_length_deg_per_100m: tuple[float, ...]
    per_length_segments: tuple[int, ...]
    align: str
    alignment: Alignment
    #: Warnings about the evaluation (e.g. under half of the shorter trajectory paired).
    warnings: tuple[str, ...] = ()

    def to_json(self) -> dict[str, Any]:
        """metric, align, pairs (segments), translational %, rotational deg/100 m, per length
        (+ ``scale`` with sim3/scale alignment, as APE/RPE, + ``warnings`` when there are any)."""
        out: dict[str, Any] = {
            "metric": "kitti-drift",
            "align": self.align,
            "pairs": self.segments,
            "trans_pct": self.translational_pct,
            "rot_deg_per_100m": self.rotational_deg_per_100m,
            "per_length": [
                {"length_m": L, "segments": c, "trans_pct": _finite(t),
                 "rot_deg_per_100m": _finite(r)}
                for L, c, t, r in zip(self.lengths, self.per_length_segments,
                                      self.per_length_pct, self.per_length_deg_per_100m,
                                      strict=True)
            ],
        }
        if self.align in ("sim3", "scale"):
            out["scale"] = float(self.alignment.scale)
        if self.warnings:
            out["warnings"] = list(self.warnings)
        return out


def _finite(x: float) -> float | None:
    """``x``, or None (JSON null) for a length with no segment: bare NaN is not JSON."""
    return x if np.isfinite(x) else None


def kitti_segment_errors(ref: Trajectory, est: Trajectory,
                         lengths: tuple[float, ...] = KITTI_LENGTHS, step: int = 10
                         ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """(M,) translational error per metre, rotational error (rad) per metre and segment length
    of every valid KITTI segment (paired trajectories of equal length)."""
    if len(ref) != len(est):
        raise AssociationError(f"KITTI drift needs equal lengths, got {len(ref)} and {len(est)}")
    dist = ref.cumulative_distance()
    n = dist.size
    first = np.arange(0, n, step)
    t_all, r_all, l_all = [], [], []
    for length in lengths:  # 8 lengths: not a loop over poses
        last = np.searchsorted(dist, dist[first] + length, side="right")
        ok = last < n
        i, j = first[ok], last[ok]
        if i.size == 0:
            continue
        _, dr_q = ref.relative(i, j)
        _, dr_p = est.relative(i, j)
        dt_q = relative_translations(ref, i, j)
        dt_p = relative_translations(est, i, j)
        inv_p = dr_p.inv()
        rot = inv_p * dr_q
        trans = inv_p.apply(dt_q - dt_p)
        m = rot.as_matrix()
        cos = np.clip(0.5 * (m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2] - 1.0), -1.0, 1.0)
        t_all.append(np.linalg.norm(trans, axis=1) / length)
        r_all.append(np.arccos(cos) / length)
        l_all.append(np.full(i.size, length))
    if not t_all:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    return np.concatenate(t_all), np.concatenate(r_all), np.concatenate(l_all)


def kitti_drift(
    ref: Trajectory,
    est: Trajectory,
    *,
    align: str = "none",
    n_to_align: int = -1,
    association: AssociationSettings | None = None,
    lengths: tuple[float, ...] = KITTI_LENGTHS,
    step: int = 10,
) -> DriftResult:
    """KITTI benchmark drift of ``est`` against ``ref`` after association (and alignment)."""
    if step < 1 or not lengths or min(lengths) <= 0:
        raise SettingsError(f"KITTI drift: expected step >= 1 and segment lengths > 0, got "
                            f"step={step}, lengths={lengths}")
    pair = associate(ref, est, association)
    # relative errors do not depend on the alignment's rotation (a straight line is fine)
    est_al, alignment = align_trajectory(pair.est, pair.ref, align, n_to_align,
                                         straight_ok=True)
    t_err, r_err, seg_len = kitti_segment_errors(pair.ref, est_al, lengths, step)
    if t_err.size == 0:
        raise AssociationError(
            f"KITTI drift: {ref.name or 'reference'} path is "
            f"{pair.ref.path_length():.1f} m, shorter than the shortest segment "
            f"({min(lengths):.0f} m)"
        )
    to_deg100 = 180.0 / np.pi * 100.0
    per_t, per_r, per_c = [], [], []
    for length in lengths:
        sel = seg_len == length
        c = int(sel.sum())
        per_c.append(c)
        per_t.append(float(t_err[sel].mean() * 100.0) if c else float("nan"))
        per_r.append(float(r_err[sel].mean() * to_deg100) if c else float("nan"))
    return DriftResult(
        translational_pct=float(t_err.mean() * 100.0),
        rotational_deg_per_100m=float(r_err.mean() * to_deg100),
        segments=int(t_err.size),
        lengths=tuple(float(x) for x in lengths),
        per_length_pct=tuple(per_t),
        per_length_deg_per_100m=tuple(per_r),
        per_length_segments=tuple(per_c),
        align=align,
        alignment=alignment,
        warnings=pair.warnings + alignment.warnings,
    )
