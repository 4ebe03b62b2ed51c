"""Descriptor matching for tracking: projection search within a radius and brute-force matching.

All distances are vectorised Hamming distances on 32-byte ORB descriptors (viewed as four
uint64 words, ``np.bitwise_count``). Thresholds are ORB-SLAM's: ``TH_HIGH = 100``,
``TH_LOW = 50``, a 30-bin rotation histogram keeping the three strongest bins.
"""

from __future__ import annotations

import itertools

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from vslam.slam.constants import HISTO_LENGTH, TH_HIGH, TH_LOW
from vslam.slam.frontend.descriptors import hamming_pairs

__all__ = [
    "HISTO_LENGTH",
    "TH_HIGH",
    "TH_LOW",
    "hamming",
    "knn_match",
    "orientation_consistent",
    "search_by_projection",
]

I64 = NDArray[np.int64]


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
    return cKDTree(xy) if xy.shape[0] else cKDTree(np.zeros((1, 2)) + 1e9)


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
    with ``ratio_any_level``.
    """
    empty = (np.zeros(0, np.int64),) * 3
    if uv.shape[0] == 0 or feat_xy.shape[0] == 0:
        return empty
    tree = tree if tree is not None else _tree(feat_xy)
    lists = tree.query_ball_point(uv, r=radius, return_sorted=False)
    lens = np.fromiter((len(x) for x in lists), dtype=np.int64, count=len(lists))
    if lens.sum() == 0:
        return empty
    fi = np.fromiter(itertools.chain.from_iterable(lists), dtype=np.int64, count=int(lens.sum()))
    pi = np.repeat(np.arange(uv.shape[0], dtype=np.int64), lens)
    oc = feat_octave[fi]
    ok = (oc >= min_level[pi]) & (oc <= max_level[pi])
    if feat_free is not None:
        ok &= feat_free[fi]
    if u_right is not None and feat_u_right is not None:
        fur = feat_u_right[fi]
        ok &= (fur < 0) | (np.abs(u_right[pi] - fur) <= radius[pi])
    pi, fi = pi[ok], fi[ok]
    if pi.size == 0:
        return empty
    d = hamming(desc[pi], feat_desc[fi])
    order = np.lexsort((d, pi))
    pi, fi, d = pi[order], fi[order], d[order]
    first = np.ones(pi.size, dtype=bool)
    first[1:] = pi[1:] != pi[:-1]
    best_idx = np.flatnonzero(first)
    keep = d[best_idx] <= th
    if ratio is not None:
        # second-best at the same level, per point
        has_second = np.zeros(best_idx.size, dtype=bool)
        nxt = best_idx + 1
        valid_nxt = nxt < pi.size
        has_second[valid_nxt] = pi[nxt[valid_nxt]] == pi[best_idx[valid_nxt]]
        sec = np.where(has_second, nxt, best_idx)
        same_level = has_second & (
            ratio_any_level | (feat_octave[fi[sec]] == feat_octave[fi[best_idx]])
        )
        keep &= ~(same_level & (d[best_idx] > ratio * d[sec]))
    best_idx = best_idx[keep]
    pi, fi, d = pi[best_idx], fi[best_idx], d[best_idx]
    # one point per feature: the smallest distance wins
    order = np.lexsort((d, fi))
    pi, fi, d = pi[order], fi[order], d[order]
    first = np.ones(fi.size, dtype=bool)
    first[1:] = fi[1:] != fi[:-1]
    return pi[first], fi[first], d[first]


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
