"""Descriptor matching for loop verification: mutual ratio-test matches (optionally under one
vocabulary node, as DBoW2's direct index) and the best keypoint within a radius of a projection.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from vslam.slam.places.vocabulary import hamming_matrix

__all__ = ["best_within_radius", "match_descriptors"]


def match_descriptors(
    desc_a: NDArray[np.uint8],
    desc_b: NDArray[np.uint8],
    max_distance: int = 50,
    ratio: float = 0.75,
    nodes_a: NDArray[np.int32] | None = None,
    nodes_b: NDArray[np.int32] | None = None,
) -> NDArray[np.int64]:
    """(M,2) index pairs (a, b): best Hamming match under ``max_distance``, ratio test, mutual.

    With ``nodes_a``/``nodes_b`` (vocabulary node ids, DBoW2's direct index) only features under
    the same node are compared, as ORB-SLAM's SearchByBoW does.
    """
    if len(desc_a) == 0 or len(desc_b) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    if nodes_a is None or nodes_b is None:
        return _match_bf(desc_a, desc_b, max_distance, ratio)
    d = hamming_matrix(desc_a, desc_b).astype(np.float64)
    if nodes_a is not None and nodes_b is not None:
        d[np.asarray(nodes_a)[:, None] != np.asarray(nodes_b)[None, :]] = np.inf
    best_b = np.argmin(d, axis=1)
    rows = np.arange(len(d))
    d1 = d[rows, best_b]
    d2 = np.partition(d, 1, axis=1)[:, 1] if d.shape[1] > 1 else np.full(len(d), np.inf)
    best_a = np.argmin(d, axis=0)
    ok = (d1 <= max_distance) & (d1 < ratio * d2) & (best_a[best_b] == rows)
    return np.column_stack([rows[ok], best_b[ok]]).astype(np.int64)


def _match_bf(
    desc_a: NDArray[np.uint8], desc_b: NDArray[np.uint8], max_distance: int, ratio: float
) -> NDArray[np.int64]:
    """:func:`match_descriptors` without node restriction on OpenCV's brute-force Hamming
    matcher (best two a->b, best b->a): the same rule, ~10x faster than the dense matrix."""
    import cv2

    bf = cv2.BFMatcher(cv2.NORM_HAMMING)
    a = np.ascontiguousarray(desc_a, dtype=np.uint8)
    b = np.ascontiguousarray(desc_b, dtype=np.uint8)
    fwd = bf.knnMatch(a, b, k=2)
    bwd = bf.match(b, a)
    best_a = np.full(len(b), -1, dtype=np.int64)
    for m in bwd:
        best_a[m.queryIdx] = m.trainIdx
    rows = np.array(
        [
            (m[0].queryIdx, m[0].trainIdx, m[0].distance, m[1].distance if len(m) > 1 else np.inf)
            for m in fwd
            if len(m)
        ],
        dtype=np.float64,
    ).reshape(-1, 4)
    ia, ib = rows[:, 0].astype(np.int64), rows[:, 1].astype(np.int64)
    ok = (rows[:, 2] <= max_distance) & (rows[:, 2] < ratio * rows[:, 3]) & (best_a[ib] == ia)
    return np.column_stack([ia[ok], ib[ok]]).astype(np.int64)


#: Set bits of each byte value (Hamming distance of packed descriptors by table look-up).
_POPCOUNT = np.unpackbits(np.arange(256, dtype=np.uint8)[:, None], axis=1).sum(1)


def best_within_radius(
    uv_proj: NDArray[np.float64],
    desc_src: NDArray[np.uint8],
    uv_dst: NDArray[np.float64],
    octave_dst: NDArray[np.int64],
    desc_dst: NDArray[np.uint8],
    radius: float,
    scale_factor: float,
    max_hamming: int,
) -> NDArray[np.int64]:
    """For each projected source point, the best destination keypoint within the octave-scaled
    radius and under the Hamming bar (-1 if none; ties to the lowest index).

    Only pairs within the largest radius are formed (a k-d tree), not the dense N x M
    distance and Hamming matrices: 1000 x 1000 keypoints took ~36 ms dense, ~3 ms here."""
    out = np.full(len(uv_proj), -1, dtype=np.int64)
    if len(uv_proj) == 0 or len(uv_dst) == 0:
        return out
    r = radius * scale_factor ** octave_dst.astype(np.float64)
    near = cKDTree(uv_proj).sparse_distance_matrix(
        cKDTree(uv_dst), float(r.max()), output_type="ndarray"
    )
    i = near["i"].astype(np.int64)
    j = near["j"].astype(np.int64)
    keep = near["v"] ** 2 <= r[j] ** 2
    i, j = i[keep], j[keep]
    if i.size == 0:
        return out
    ham = _POPCOUNT[np.bitwise_xor(desc_src[i], desc_dst[j])].sum(1)
    order = np.lexsort((j, ham, i))  # per source: lowest distance, then lowest index
    i, j, ham = i[order], j[order], ham[order]
    first = np.flatnonzero(np.r_[True, i[1:] != i[:-1]])
    ok = ham[first] <= max_hamming
    out[i[first[ok]]] = j[first[ok]]
    return out
