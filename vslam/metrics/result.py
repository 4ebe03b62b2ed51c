"""Result values of the trajectory metrics: frozen dataclasses with a fixed JSON shape."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vslam.metrics.align import Alignment
from vslam.metrics.stats import ErrorStats
from vslam.trajectory import Trajectory

__all__ = ["JSON_KEYS", "MetricResult"]

#: The keys of ``MetricResult.to_json()`` in order (``scale`` only with sim3/scale alignment,
#: then ``warnings`` only when the evaluation raised any).
JSON_KEYS = ("metric", "relation", "align", "pairs", "rmse", "mean", "median", "std", "min",
             "max", "sse")


@dataclass(frozen=True, eq=False)
class MetricResult:
    """One APE or RPE evaluation: its statistics, per-pair errors and how it was computed."""

    metric: str
    relation: str
    align: str
    stats: ErrorStats
    errors: NDArray[np.float64]
    alignment: Alignment
    ref_name: str = ""
    est_name: str = ""
    #: Pose index pairs (i, j) of the associated trajectories (RPE), or (k, k) for APE.
    pairs: NDArray[np.intp] = field(default_factory=lambda: np.zeros((0, 2), np.intp))
    #: RPE only: delta, its unit and whether all pairs were used.
    delta: float | None = None
    unit: str | None = None
    all_pairs: bool = False
    #: The associated reference and the associated, aligned estimate (equal lengths; for plots
    #: of the error over time or of both paths).
    reference: Trajectory | None = None
    aligned_estimate: Trajectory | None = None
    #: Warnings about the evaluation (e.g. under half of the shorter trajectory paired).
    warnings: tuple[str, ...] = ()

    @property
    def scale(self) -> float:
        """Scale of the alignment (1 unless sim3/scale)."""
        return float(self.alignment.scale)

    def to_json(self) -> dict[str, Any]:
        """``metric, relation, align, pairs, rmse, mean, median, std, min, max, sse`` (+ scale,
        + ``warnings`` when there are any, so a script sees what the log said)."""
        s = self.stats
        out: dict[str, Any] = {
            "metric": self.metric,
            "relation": self.relation,
            "align": self.align,
            "pairs": int(s.pairs),
            "rmse": s.rmse,
            "mean": s.mean,
            "median": s.median,
            "std": s.std,
            "min": s.min,
            "max": s.max,
            "sse": s.sse,
        }
        if self.align in ("sim3", "scale"):
            out["scale"] = self.scale
        if self.warnings:
            out["warnings"] = list(self.warnings)
        return out
