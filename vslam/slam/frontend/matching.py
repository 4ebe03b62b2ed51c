"""Descriptor matching for tracking: projection search within a radius and brute-force matching.

All distances are vectorised Hamming distances on 32-byte ORB descriptors (viewed as four
uint64 words, ``np.bitwise_count``). Thresholds are ORB-SLAM's: ``TH_HIGH = 100``,
``TH_LOW = 50``, a 30-bin rotation histogram keeping the three strongest bins.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from vslam.arrays import I64
from vslam.slam.constants import HISTO_LENGTH, TH_HIGH, TH_LOW
from vslam.slam.frontend.descriptors import hamming_pairs

if TYPE_CHECKING:
    from scipy.spatial import cKDTree

__all__ = [
    "HISTO_LENGTH",
    "TH_HIGH",
    "TH_LOW",
    "hamming",
    "knn_match",
    "orientation_consistent",
    "search_by_projection",
]


def hamming(a: NDArray[np.uint8], b: NDArray[np.uint8]) -> NDArray[np.int64]:
    """Row-wise Hamming distances between (K,32) descriptor arrays."""
    if a.shape[0] == 0:
        return np.zeros(0, dtype=np.int64)
    return hamming_pairs(a, b).astype(np.int64)


def orientation_consistent(
    angle_a: NDArray[np.floating], angle_b: NDArray[np.floating]
) -> NDArray[np.bool_]:
    """Keep matches whose keypoint rotation (deg) agrees with the dominant rotation.

    ORB-SLAM's rotation-consistency check over a 30-bin histogram, keeping the three most
    populated bins (the second/third only with at least a tenth of the first). Bins are
    centred on 0° and the dominant bin's two neighbours are always kept, so a near-zero
    rotation split across ±6° is not cut in half.
    """
    if angle_a.size == 0:
        return np.zeros(0, dtype=bool)
    width = 360.0 / HISTO_LENGTH
    rot = np.mod(np.asarray(angle_a, float) - np.asarray(angle_b, float) + width / 2, 360.0)
    bins = np.minimum((rot / width).astype(np.int64), HISTO_LENGTH - 1)
    counts = np.bincount(bins, minlength=HISTO_LENGTH)
    order = np.argsort(-counts, kind="stable")[:3]
    top = counts[order[0]]
    keep_bins = {
        int(order[0]),
        int((order[0] + 1) % HISTO_LENGTH),
        int((order[0] - 1) % HISTO_LENGTH),
    }
    keep_bins.update(int(b) for b in order[1:] if counts[b] > 0.1 * top)
    return np.isin(bins, list(keep_bins))


def _tree(xy: NDArray[np.float64]) -> cKDTree:
    """The k-d tree over feature positions (scipy imported here: start-up does not need it)."""
    from scipy.spatial import cKDTree

    return cKDTree(xy) if xy.shape[0] else cKDTree(np.zeros((1, 2)) + 1e9)


class _RankCache:
    """The last few feature sets' k-d-tree orders, so the searches of one frame (constant
    velocity at 7 and 14 px, then the local map) build the tree once. Entries are compared by
    content, and swapped in as one tuple (safe across the tracking and mapping threads)."""

    def __init__(self, size: int = 4) -> None:
        self.size = size
        self.entries: tuple[tuple[NDArray[np.float64], I64], ...] = ()

    def rank(self, xy: NDArray[np.float64], tree: cKDTree | None) -> I64:
        """Position of each feature in the k-d tree's leaf order (its ball queries' order)."""
        if tree is None:
            for key, rank in self.entries:
                if key.shape == xy.shape and np.array_equal(key, xy):
                    return rank
            tree = _tree(xy)
        rank = np.empty(xy.shape[0], dtype=np.int64)
        rank[tree.indices] = np.arange(xy.shape[0], dtype=np.int64)
        self.entries = ((xy.copy(), rank), *self.entries[: self.size - 1])
        return rank


_RANKS = _RankCache()


def _per_point(value: ArrayLike, m: int, dtype: type[np.generic]) -> NDArray[Any]:
    """``value`` broadcast to ``m`` entries as a writable C array: a read-only one (a
    broadcast view) is another numba signature, compiled or loaded a second time."""
    return np.require(np.broadcast_to(value, (m,)), dtype, ["C", "W"])


def search_by_projection(
    feat_xy: NDArray[np.float64],
    feat_octave: NDArray[np.int32],
    feat_desc: NDArray[np.uint8],
    uv: NDArray[np.float64],
    radius: NDArray[np.float64],
    desc: NDArray[np.uint8],
    min_level: NDArray[np.int64],
    max_level: NDArray[np.int64],
    *,
    feat_free: NDArray[np.bool_] | None = None,
    feat_u_right: NDArray[np.float64] | None = None,
    u_right: NDArray[np.float64] | None = None,
    th: int = TH_HIGH,
    ratio: float | None = None,
    ratio_any_level: bool = False,
    tree: cKDTree | None = None,
) -> tuple[I64, I64, I64]:
    """Match projected points to frame features: for each point the best feature within its
    ``radius`` (px) whose octave lies in ``[min_level, max_level]`` and (for stereo features,
    when ``u_right`` is given) whose right coordinate is within the radius too.

    Returns ``(point_idx, feature_idx, distance)``; each feature is used at most once (the
    closest descriptor wins). ``ratio`` rejects a best match whose distance exceeds
    ``ratio × second best`` at the same level (ORB-SLAM's local-map rule), or at any level
    with ``ratio_any_level``. Equal distances go to the feature a k-d-tree ball query
    (``tree``, built on ``feat_xy`` when None) lists first; the search itself is one compiled
    grid scan (:func:`.track_kernels.projection_best_matches`): the ball query's Python lists
    cost more than the matching.
    """
    from vslam.slam.frontend import track_kernels

    if uv.shape[0] == 0 or feat_xy.shape[0] == 0:
        return (np.zeros(0, np.int64),) * 3
    xy = np.ascontiguousarray(feat_xy, dtype=np.float64)
    m, n = uv.shape[0], xy.shape[0]
    use_right = u_right is not None and feat_u_right is not None
    return track_kernels.projection_best_matches(
        xy,
        np.ascontiguousarray(feat_octave, dtype=np.int32),
        np.ascontiguousarray(feat_desc, dtype=np.uint8).view(np.uint64),
        np.ones(n, bool) if feat_free is None else np.ascontiguousarray(feat_free, dtype=bool),
        np.ascontiguousarray(feat_u_right if use_right else np.zeros(n), dtype=np.float64),
        _RANKS.rank(xy, tree),
        np.ascontiguousarray(uv, dtype=np.float64),
        _per_point(radius, m, np.float64),
        np.ascontiguousarray(desc, dtype=np.uint8).view(np.uint64),
        _per_point(min_level, m, np.int64),
        _per_point(max_level, m, np.int64),
        np.ascontiguousarray(u_right if use_right else np.zeros(m), dtype=np.float64),
        use_right,
        int(th),
        -1.0 if ratio is None else float(ratio),
        bool(ratio_any_level),
    )


def knn_match(
    desc_a: NDArray[np.uint8],
    desc_b: NDArray[np.uint8],
    *,
    ratio: float = 0.75,
    th: int = TH_LOW * 2,
) -> tuple[I64, I64]:
    """Brute-force matches a→b passing Lowe's ratio test and ``distance <= th``; each b once."""
    if desc_a.shape[0] == 0 or desc_b.shape[0] < 2:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    matcher = cv2.BFMatcher(cv2.NORM_HAMMING)
    knn = matcher.knnMatch(np.ascontiguousarray(desc_a), np.ascontiguousarray(desc_b), k=2)
    rows = [m for m in knn if len(m) == 2]
    if not rows:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    arr = np.array([(m[0].queryIdx, m[0].trainIdx, m[0].distance, m[1].distance) for m in rows])
    ok = (arr[:, 2] <= th) & (arr[:, 2] < ratio * arr[:, 3])
    arr = arr[ok]
    order = np.lexsort((arr[:, 2], arr[:, 1]))
    arr = arr[order]
    first = np.ones(arr.shape[0], dtype=bool)
    first[1:] = arr[1:, 1] != arr[:-1, 1]
    arr = arr[first]
    return arr[:, 0].astype(np.int64), arr[:, 1].astype(np.int64)
