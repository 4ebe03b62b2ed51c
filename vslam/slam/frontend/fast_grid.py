"""ORB-SLAM's gridded FAST on one pyramid level: iniThFAST per ~35 px cell, minThFAST where empty.

ORB-SLAM runs FAST on every cell window (35 px + 3 px margins) at ``iniThFAST`` and searches a
cell again at ``minThFAST`` only when it found none. Here one non-max-suppressed pass at
``iniThFAST`` covers the whole level and a per-cell count finds the empty cells; those are then
searched on their own windows (or, when there are many, by one ``minThFAST`` pass whose corners
in those cells are kept: FAST's score is the largest threshold at which the pixel is still a
corner, so the passes agree on every corner they share). The one known difference: ORB-SLAM
suppresses non-maxima inside each cell window, a global pass also across cell borders, so a
corner on a cell's outermost row/column next to a stronger corner of the neighbouring cell is
kept by ORB-SLAM and dropped here (a few % of the candidates).
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from operator import attrgetter

import cv2
import numpy as np
from numpy.typing import NDArray

__all__ = ["CELL_SIZE", "FAST_BORDER", "LevelGrid"]

CELL_SIZE = 35
"""Nominal side of the FAST grid cells (ORB-SLAM's ``W``)."""
FAST_BORDER = 3
"""FAST needs a 3 px ring around a candidate."""
_RESPONSE = attrgetter("response")
_THREAD = threading.local()
_PER_CELL_LIMIT = 24  # empty cells searched one by one up to max(24, 2/3 of the cells)

Corners = tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float32]]


def _detector(threshold: int) -> cv2.FastFeatureDetector:
    """This thread's non-max-suppressing FAST detector at ``threshold`` (made once per thread)."""
    cache: dict[int, cv2.FastFeatureDetector] = _THREAD.__dict__.setdefault("detectors", {})
    det = cache.get(threshold)
    if det is None:
        det = cache[threshold] = cv2.FastFeatureDetector_create(
            threshold=threshold, nonmaxSuppression=True
        )
    return det


def fast_corners(img: NDArray[np.uint8], threshold: int) -> Corners:
    """Non-max-suppressed FAST-9 corners of ``img`` (raster order): integer x, y and score.

    OpenCV's SIMD FAST: a scalar compiled FAST measured 10× slower on whole levels and 2×
    slower on the empty cells' windows; recomputing the scores of its corners 4× slower than
    reading them. Its one Python ``KeyPoint`` per corner is turned into arrays right away.
    """
    kps = _detector(int(threshold)).detect(img)
    if not kps:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty.copy(), np.zeros(0, dtype=np.float32)
    pts = cv2.KeyPoint_convert(kps)  # (n, 2) float32 holding integers
    resp = np.fromiter(map(_RESPONSE, kps), dtype=np.float32, count=len(kps))
    return pts[:, 0].astype(np.int64), pts[:, 1].astype(np.int64), resp


@dataclass(frozen=True)
class LevelGrid:
    """The FAST cell grid of one level's search rectangle (computed once per image size)."""

    rows: int
    cols: int
    n_cell_cols: int
    n_cell_rows: int
    cell_w: int
    cell_h: int

    @classmethod
    def for_level(cls, rows: int, cols: int, border: int) -> LevelGrid:
        """The grid of a ``rows × cols`` level searched ``border`` px inside its edges."""
        width = cols - 2 * border
        height = rows - 2 * border
        n_cc = width // CELL_SIZE
        n_cr = height // CELL_SIZE
        return cls(rows, cols, n_cc, n_cr, math.ceil(width / n_cc), math.ceil(height / n_cr))

    @property
    def n_cells(self) -> int:
        """Number of grid cells."""
        return self.n_cell_cols * self.n_cell_rows

    def cell_of(self, qx: NDArray[np.int64], qy: NDArray[np.int64]) -> NDArray[np.int64]:
        """ORB-SLAM grid cell index of search-rectangle coordinates (detection at >= 3 px)."""
        cj = np.minimum((qx - FAST_BORDER) // self.cell_w, self.n_cell_cols - 1)
        ci = np.minimum((qy - FAST_BORDER) // self.cell_h, self.n_cell_rows - 1)
        return ci * self.n_cell_cols + cj

    def candidates(
        self, level: NDArray[np.uint8], border: int, ini_th: int, min_th: int
    ) -> Corners:
        """Corners that enter the quadtree: (x, y, FAST score) in the coordinates of the search
        rectangle, ``level`` (C-contiguous) less ``border`` px on every side."""
        roi = level[border : self.rows - border, border : self.cols - border]
        qx, qy, resp = fast_corners(roi, ini_th)
        weak = np.flatnonzero(np.bincount(self.cell_of(qx, qy), minlength=self.n_cells) == 0)
        if weak.size == 0 or min_th == ini_th:
            return qx, qy, resp
        if weak.size <= max(_PER_CELL_LIMIT, (2 * self.n_cells) // 3):
            extra = self._per_cell(roi, weak, ini_th, min_th)
        else:
            extra = self._in_cells(roi, weak, min_th)
        return (
            np.concatenate([qx, extra[0]]),
            np.concatenate([qy, extra[1]]),
            np.concatenate([resp, extra[2]]),
        )

    def _per_cell(
        self, roi: NDArray[np.uint8], weak: NDArray[np.int64], ini_th: int, min_th: int
    ) -> Corners:
        """minThFAST on each empty cell's own window (35 px + 3 px margins), as ORB-SLAM does.

        A cell whose best corner reaches iniThFAST here was only emptied by the global pass
        (suppressed by a stronger corner across its border); ORB-SLAM's iniThFAST search of
        that cell finds it, so such a cell keeps its iniThFAST corners only.
        """
        roi_h, roi_w = roi.shape
        parts: list[Corners] = []
        for c in weak.tolist():  # textureless cells (a loop over cells, not features)
            i, j = divmod(c, self.n_cell_cols)
            y0, x0 = i * self.cell_h, j * self.cell_w
            if y0 >= roi_h - FAST_BORDER or x0 >= roi_w - 2 * FAST_BORDER:
                continue
            y1 = min(y0 + self.cell_h + 2 * FAST_BORDER, roi_h)
            x1 = min(x0 + self.cell_w + 2 * FAST_BORDER, roi_w)
            cx, cy, cresp = fast_corners(roi[y0:y1, x0:x1], min_th)
            if cx.shape[0] == 0:
                continue
            keep = cresp >= ini_th if cresp.max() >= ini_th else slice(None)
            parts.append((cx[keep] + x0, cy[keep] + y0, cresp[keep]))
        if not parts:
            empty = np.zeros(0, dtype=np.int64)
            return empty, empty.copy(), np.zeros(0, dtype=np.float32)
        return (
            np.concatenate([p[0] for p in parts]),
            np.concatenate([p[1] for p in parts]),
            np.concatenate([p[2] for p in parts]),
        )

    def _in_cells(self, roi: NDArray[np.uint8], weak: NDArray[np.int64], min_th: int) -> Corners:
        """One minThFAST pass over the whole rectangle, keeping its corners in the empty cells."""
        mx, my, mresp = fast_corners(roi, min_th)
        in_weak = np.zeros(self.n_cells, dtype=bool)
        in_weak[weak] = True
        sel = in_weak[self.cell_of(mx, my)]
        return mx[sel], my[sel], mresp[sel]
