"""Geometric verification of loop candidates: SE(3) RANSAC, guided re-matching, consistency.

Stereo gives metric 3-D points in both keyframes, so a loop hypothesis is a rigid transform
found by RANSAC over 3-point Horn/Umeyama fits (all hypotheses fitted and scored in one batch).
``verify_loop`` applies ORB-SLAM's bars (>= 20 matches, >= 15 RANSAC inliers, then a guided
projection search with the estimated transform and >= 40 inliers) plus a visibility check
against perceptual aliasing: the inliers must re-find a minimum fraction of the candidate's
points that the transform puts inside the current image and cover most of the image cells
those points fall in, which a repeated texture (the same poster or facade element hung in a
different place) cannot achieve: it matches only where it is. ``LoopConsistency`` requires the
candidate's covisibility group to recur over consecutive keyframes, as ORB-SLAM does.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from vslam.camera import StereoCamera
from vslam.errors import VslamError
from vslam.slam.places.vocabulary import hamming_matrix

__all__ = [
    "LoopConsistency",
    "LoopKeyframe",
    "LoopVerification",
    "LoopVerifyError",
    "LoopVerifyParams",
    "SE3Result",
    "estimate_se3_ransac",
    "guided_matches",
    "match_descriptors",
    "umeyama_se3",
    "verify_loop",
]


class LoopVerifyError(VslamError, ValueError):
    """Inputs to loop verification are inconsistent (shapes, indices)."""


@dataclass(frozen=True, slots=True)
class SE3Result:
    """RANSAC result: ``T_ab`` with ``p_a ~ R p_b + t``, inlier mask (N,), success flag."""

    T_ab: NDArray[np.float64] = field(repr=False)
    inliers: NDArray[np.bool_] = field(repr=False)
    success: bool
    n_inliers: int
    rmse: float


def _kabsch(
    a: NDArray[np.float64], b: NDArray[np.float64], w: NDArray[np.float64] | None = None
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Batched Horn/Umeyama without scale: (R (H,3,3), t (H,3)) minimising |a - (R b + t)|^2.

    ``a``, ``b`` are (H, n, 3) point sets, ``w`` optional (H, n) weights.
    """
    if w is None:
        w = np.ones(a.shape[:2])
    ws = w.sum(1, keepdims=True)
    ca = (w[..., None] * a).sum(1) / ws
    cb = (w[..., None] * b).sum(1) / ws
    A = a - ca[:, None]
    B = b - cb[:, None]
    H = np.einsum("hn,hni,hnj->hij", w, B, A)
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.swapaxes(Vt, 1, 2) @ np.swapaxes(U, 1, 2)))
    D = np.zeros_like(H)
    D[:, 0, 0] = 1.0
    D[:, 1, 1] = 1.0
    D[:, 2, 2] = np.where(d == 0, 1.0, d)
    R = np.swapaxes(Vt, 1, 2) @ D @ np.swapaxes(U, 1, 2)
    t = ca - np.einsum("hij,hj->hi", R, cb)
    return R, t


def umeyama_se3(p_a: NDArray[np.float64], p_b: NDArray[np.float64]) -> NDArray[np.float64]:
    """Least-squares rigid transform ``T_ab`` (4,4) with ``p_a ~ R p_b + t`` (Umeyama 1991)."""
    a = np.asarray(p_a, dtype=np.float64)
    b = np.asarray(p_b, dtype=np.float64)
    if a.shape != b.shape or a.ndim != 2 or a.shape[1] != 3 or len(a) < 3:
        raise LoopVerifyError(
            f"umeyama_se3: need two equal (N>=3,3) arrays, got {a.shape}, {b.shape}"
        )
    R, t = _kabsch(a[None], b[None])
    T = np.eye(4)
    T[:3, :3] = R[0]
    T[:3, 3] = t[0]
    return T


def _residual_ok(
    T_R: NDArray[np.float64],
    T_t: NDArray[np.float64],
    p_a: NDArray[np.float64],
    p_b: NDArray[np.float64],
    threshold: float | NDArray[np.float64],
    camera: StereoCamera | None,
    uv_a: NDArray[np.float64] | None,
    uv_b: NDArray[np.float64] | None,
    sigma2_a: NDArray[np.float64] | None,
    sigma2_b: NDArray[np.float64] | None,
    chi2: float,
) -> NDArray[np.bool_]:
    """(H,N) inlier masks of hypotheses (R (H,3,3), t (H,3)): metric or two-way reprojection."""
    pa_hat = np.swapaxes(T_R @ p_b.T, 1, 2) + T_t[:, None, :]  # (H, N, 3), BLAS batched
    if camera is None:
        return np.linalg.norm(pa_hat - p_a[None], axis=2) < threshold
    # Reprojection both ways, as ORB-SLAM's Sim3Solver: b's point into image a, a's into b.
    pb_hat = (p_a[None] - T_t[:, None, :]) @ T_R
    ok = np.ones(pa_hat.shape[:2], dtype=bool)
    for p, uv, s2 in ((pa_hat, uv_a, sigma2_a), (pb_hat, uv_b, sigma2_b)):
        z = p[..., 2]
        zs = np.where(z > 1e-6, z, 1e-6)
        du = camera.fx * p[..., 0] / zs + camera.cx - uv[None, :, 0]  # type: ignore[index]
        dv = camera.fy * p[..., 1] / zs + camera.cy - uv[None, :, 1]  # type: ignore[index]
        ok &= (z > 1e-6) & (du * du + dv * dv < chi2 * s2[None, :])  # type: ignore[index]
    return ok


def _refine_reprojection(
    R: NDArray[np.float64],
    t: NDArray[np.float64],
    a: NDArray[np.float64],
    b: NDArray[np.float64],
    camera: StereoCamera,
    uv_a: NDArray[np.float64],
    uv_b: NDArray[np.float64],
    s2_a: NDArray[np.float64],
    s2_b: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Refine (R, t) by minimising the two-way reprojection error (as ORB-SLAM's OptimizeSim3).

    Stereo depth errors grow with z^2, so a 3-D least-squares fit is biased by far points;
    image-space residuals weight every point by its keypoint accuracy instead.
    """
    w_a, w_b = 1.0 / np.sqrt(s2_a), 1.0 / np.sqrt(s2_b)

    def residuals(x: NDArray[np.float64]) -> NDArray[np.float64]:
        dR = Rotation.from_rotvec(x[:3]).as_matrix()
        R1, t1 = dR @ R, dR @ t + x[3:]
        pa = b @ R1.T + t1
        pb = (a - t1) @ R1
        out = []
        for p, uv, w in ((pa, uv_a, w_a), (pb, uv_b, w_b)):
            z = np.maximum(p[:, 2], 1e-3)
            out.append((camera.fx * p[:, 0] / z + camera.cx - uv[:, 0]) * w)
            out.append((camera.fy * p[:, 1] / z + camera.cy - uv[:, 1]) * w)
        return np.concatenate(out)

    sol = least_squares(residuals, np.zeros(6), method="lm", max_nfev=200)
    dR = Rotation.from_rotvec(sol.x[:3]).as_matrix()
    return (dR @ R)[None], (dR @ t + sol.x[3:])[None]


def estimate_se3_ransac(
    p_a: NDArray[np.float64],
    p_b: NDArray[np.float64],
    iterations: int = 300,
    inlier_threshold_m: float = 0.1,
    min_inliers: int = 15,
    seed: int = 0,
    *,
    camera: StereoCamera | None = None,
    uv_a: NDArray[np.float64] | None = None,
    uv_b: NDArray[np.float64] | None = None,
    sigma2_a: NDArray[np.float64] | None = None,
    sigma2_b: NDArray[np.float64] | None = None,
    chi2: float = 9.21,
) -> SE3Result:
    """RANSAC over 3-point rigid fits of matched 3-D points ``p_a[i] <-> p_b[i]``.

    Inliers are within ``inlier_threshold_m`` metres, or, when ``camera`` and the keypoints
    ``uv_a``/``uv_b`` (N,2) with their level variances ``sigma2_*`` (N,) are given, reproject
    within ``chi2 * sigma2`` px^2 in both images (ORB-SLAM's test, chi2 0.99 = 9.21). The best
    hypothesis is refitted on its inliers twice. ``success`` when >= ``min_inliers``.
    """
    a = np.asarray(p_a, dtype=np.float64)
    b = np.asarray(p_b, dtype=np.float64)
    n = len(a)
    if a.shape != b.shape or a.ndim != 2 or a.shape[1] != 3:
        raise LoopVerifyError(
            f"estimate_se3_ransac: p_a, p_b must be equal (N,3), got {a.shape}, {b.shape}"
        )
    reproj = camera is not None
    if reproj and any(x is None or len(x) != n for x in (uv_a, uv_b, sigma2_a, sigma2_b)):
        raise LoopVerifyError(
            "estimate_se3_ransac: reprojection test needs uv_a, uv_b, "
            f"sigma2_a, sigma2_b of length {n}"
        )
    fail = SE3Result(np.eye(4), np.zeros(n, dtype=bool), False, 0, float("nan"))
    if n < 3:
        return fail
    args = (camera, uv_a, uv_b, sigma2_a, sigma2_b, chi2)
    rng = np.random.default_rng(seed)
    # Draw hypotheses as 3 distinct indices each; drop (near-)collinear samples.
    idx = rng.integers(0, n, (iterations, 3))
    idx = idx[(idx[:, 0] != idx[:, 1]) & (idx[:, 0] != idx[:, 2]) & (idx[:, 1] != idx[:, 2])]
    sa, sb = a[idx], b[idx]
    area = np.linalg.norm(np.cross(sb[:, 1] - sb[:, 0], sb[:, 2] - sb[:, 0]), axis=1)
    sa, sb = sa[area > 1e-4], sb[area > 1e-4]
    if not len(sa):
        return fail
    # Score in chunks; stop once the best inlier ratio w makes another good sample unlikely to
    # be missed: 1 - (1 - w^3)^k >= 0.99 (adaptive RANSAC).
    best_count, inl = -1, np.zeros(n, dtype=bool)
    R_b, t_b = np.eye(3)[None], np.zeros((1, 3))
    for start in range(0, len(sa), 64):
        R, t = _kabsch(sa[start : start + 64], sb[start : start + 64])
        ok = _residual_ok(R, t, a, b, inlier_threshold_m, *args)
        counts = ok.sum(1)
        h = int(np.argmax(counts))
        if counts[h] > best_count:
            best_count, inl = int(counts[h]), ok[h]
            R_b, t_b = R[h : h + 1], t[h : h + 1]
        w = best_count / n
        done = start + 64
        if w > 0 and 1.0 - (1.0 - w**3) ** done >= 0.99:
            break
    for _ in range(2):  # refit on the inliers, re-score
        if inl.sum() < 3:
            break
        if reproj:
            R_b, t_b = _refine_reprojection(
                R_b[0],
                t_b[0],
                a[inl],
                b[inl],
                camera,
                uv_a[inl],
                uv_b[inl],
                sigma2_a[inl],
                sigma2_b[inl],
            )
        else:
            R_b, t_b = _kabsch(a[inl][None], b[inl][None])
        inl = _residual_ok(R_b, t_b, a, b, inlier_threshold_m, *args)[0]
    T = np.eye(4)
    T[:3, :3] = R_b[0]
    T[:3, 3] = t_b[0]
    res = a - (b @ T[:3, :3].T + T[:3, 3])
    rmse = float(np.sqrt((res[inl] ** 2).sum(1).mean())) if inl.any() else float("nan")
    k = int(inl.sum())
    return SE3Result(T, inl, k >= min_inliers, k, rmse)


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
        [(m[0].queryIdx, m[0].trainIdx, m[0].distance, m[1].distance if len(m) > 1 else np.inf)
         for m in fwd if len(m)],
        dtype=np.float64,
    ).reshape(-1, 4)
    ia, ib = rows[:, 0].astype(np.int64), rows[:, 1].astype(np.int64)
    ok = (rows[:, 2] <= max_distance) & (rows[:, 2] < ratio * rows[:, 3]) & (best_a[ib] == ia)
    return np.column_stack([ia[ok], ib[ok]]).astype(np.int64)


@dataclass(frozen=True, slots=True)
class LoopKeyframe:
    """What verification needs of a keyframe: its left keypoints (N,2), octaves (N,),
    descriptors (N,32) and each keypoint's 3-D point in this keyframe's camera frame (N,3),
    NaN where it has none (no stereo depth / no map point)."""

    uv: NDArray[np.float64] = field(repr=False)
    octave: NDArray[np.int64] = field(repr=False)
    descriptors: NDArray[np.uint8] = field(repr=False)
    points_c: NDArray[np.float64] = field(repr=False)

    def __post_init__(self) -> None:
        n = len(self.uv)
        if (
            self.uv.shape != (n, 2)
            or self.octave.shape != (n,)
            or self.descriptors.shape != (n, 32)
            or self.points_c.shape != (n, 3)
        ):
            raise LoopVerifyError(
                "loop keyframe: uv (N,2), octave (N,), descriptors (N,32), points_c (N,3) must "
                f"agree, got {self.uv.shape}, {self.octave.shape}, {self.descriptors.shape}, "
                f"{self.points_c.shape}"
            )

    @property
    def has_point(self) -> NDArray[np.bool_]:
        """Which keypoints carry a 3-D point."""
        return np.all(np.isfinite(self.points_c), axis=1)


@dataclass(frozen=True, slots=True)
class LoopVerifyParams:
    """Bars of loop verification (ORB-SLAM's where it has one)."""

    min_matches: int = 20
    min_ransac_inliers: int = 15
    min_guided_inliers: int = 40
    min_found_ratio: float = 0.1
    min_coverage: float = 0.5
    coverage_grid: tuple[int, int] = (4, 4)
    ransac_iterations: int = 300
    ransac_chi2: float = 9.21
    guided_radius_px: float = 7.5
    guided_max_hamming: int = 50
    final_chi2: float = 5.991
    scale_factor: float = 1.2
    n_levels: int = 8


@dataclass(frozen=True, slots=True)
class LoopVerification:
    """Outcome: ``accepted``, why not (``reason``), ``T_cur_cand`` (p_cur = T p_cand), counts,
    and the final inlier matches (K,2) as (current index, candidate index).

    ``found_ratio`` = guided inliers / candidate points the transform puts in the current view;
    ``coverage`` = fraction of the image grid cells holding >= 3 such points that also hold an
    inlier (a repeated poster covers few cells, a real revisit most of them)."""

    accepted: bool
    reason: str
    T_cur_cand: NDArray[np.float64] = field(repr=False)
    n_matches: int
    n_ransac_inliers: int
    n_guided_inliers: int
    found_ratio: float
    coverage: float
    matches: NDArray[np.int64] = field(repr=False)


#: Candidate points nearer than this (m) are not counted as in view of the other keyframe.
MIN_VIEW_DEPTH = 0.1


def _project(camera: StereoCamera, p: NDArray[np.float64]) -> tuple[NDArray, NDArray]:
    """(uv (N,2), in-view mask (N,)) of camera-frame points."""
    proj, inside = camera.project_visible(p, min_depth=MIN_VIEW_DEPTH)
    return proj[:, :2], inside


#: Set bits of each byte value (Hamming distance of packed descriptors by table look-up).
_POPCOUNT = np.unpackbits(np.arange(256, dtype=np.uint8)[:, None], axis=1).sum(1)


def _search(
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


def guided_matches(
    camera: StereoCamera,
    current: LoopKeyframe,
    candidate: LoopKeyframe,
    T_cur_cand: NDArray[np.float64],
    params: LoopVerifyParams | None = None,
) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Mutual projection matches under ``T_cur_cand`` and where the candidate's points land in
    the current view: ((K,2) (current, candidate) pairs, (V,2) projected in-view pixels)."""
    params = params or LoopVerifyParams()
    R, t = T_cur_cand[:3, :3], T_cur_cand[:3, 3]
    cand_idx = np.flatnonzero(candidate.has_point)
    cur_idx = np.flatnonzero(current.has_point)
    # Candidate points into the current image, and current points into the candidate image.
    uv_c2, vis_c2 = _project(camera, candidate.points_c[cand_idx] @ R.T + t)
    uv_c1, vis_c1 = _project(camera, (current.points_c[cur_idx] - t) @ R)
    src = cand_idx[vis_c2]
    fwd = _search(
        uv_c2[vis_c2],
        candidate.descriptors[src],
        current.uv,
        current.octave,
        current.descriptors,
        params.guided_radius_px,
        params.scale_factor,
        params.guided_max_hamming,
    )
    src2 = cur_idx[vis_c1]
    bwd = _search(
        uv_c1[vis_c1],
        current.descriptors[src2],
        candidate.uv,
        candidate.octave,
        candidate.descriptors,
        params.guided_radius_px,
        params.scale_factor,
        params.guided_max_hamming,
    )
    back_of_cur = np.full(len(current.uv), -1, dtype=np.int64)
    back_of_cur[src2] = bwd
    hit = fwd >= 0
    pairs = np.column_stack([fwd[hit], src[hit]])
    # Mutual: the current keypoint found, if it has a point, must project back to the same one.
    mutual = np.ones(len(pairs), dtype=bool)
    cur_has = current.has_point[pairs[:, 0]] if len(pairs) else mutual
    mutual &= ~cur_has | (back_of_cur[pairs[:, 0]] == pairs[:, 1])
    pairs = pairs[mutual]
    # One candidate per current keypoint (keep the first; duplicates are ambiguous anyway).
    _, first = np.unique(pairs[:, 0], return_index=True)
    return pairs[np.sort(first)], uv_c2[vis_c2]


def verify_loop(
    camera: StereoCamera,
    current: LoopKeyframe,
    candidate: LoopKeyframe,
    matches: NDArray[np.int64] | None = None,
    params: LoopVerifyParams | None = None,
    seed: int = 0,
) -> LoopVerification:
    """Accept or reject a loop candidate geometrically; see the module docstring for the bars.

    ``matches`` (M,2) are (current, candidate) keypoint pairs from BoW matching; when omitted
    they are found by :func:`match_descriptors`. The returned ``T_cur_cand`` maps candidate-
    frame points into the current frame, so the current keyframe's corrected pose is
    ``T_w_cand @ inv(T_cur_cand)`` (``T_wc`` convention).
    """
    params = params or LoopVerifyParams()
    inv_s2 = params.scale_factor ** (-2.0 * np.arange(params.n_levels))
    sigma2 = 1.0 / inv_s2

    def early(reason: str, T: NDArray[np.float64], nm: int, nr: int) -> LoopVerification:
        return LoopVerification(False, reason, T, nm, nr, 0, 0.0, 0.0, np.zeros((0, 2), np.int64))

    if matches is None:
        matches = match_descriptors(current.descriptors, candidate.descriptors)
    matches = np.asarray(matches, dtype=np.int64).reshape(-1, 2)
    if len(matches) and (
        matches[:, 0].max() >= len(current.uv)
        or matches[:, 1].max() >= len(candidate.uv)
        or matches.min() < 0
    ):
        raise LoopVerifyError("verify_loop: matches index outside the keyframes' keypoints")
    both = current.has_point[matches[:, 0]] & candidate.has_point[matches[:, 1]]
    m3 = matches[both]
    empty = np.zeros((0, 2), dtype=np.int64)
    if len(m3) < params.min_matches:
        return early(
            f"{len(m3)} matches with 3-D points < {params.min_matches}", np.eye(4), len(m3), 0
        )
    ic, ik = m3[:, 0], m3[:, 1]
    se3 = estimate_se3_ransac(
        current.points_c[ic],
        candidate.points_c[ik],
        params.ransac_iterations,
        min_inliers=params.min_ransac_inliers,
        seed=seed,
        camera=camera,
        uv_a=current.uv[ic],
        uv_b=candidate.uv[ik],
        sigma2_a=sigma2[current.octave[ic]],
        sigma2_b=sigma2[candidate.octave[ik]],
        chi2=params.ransac_chi2,
    )
    if not se3.success:
        return early(
            f"{se3.n_inliers} RANSAC inliers < {params.min_ransac_inliers}",
            se3.T_ab,
            len(m3),
            se3.n_inliers,
        )

    # Guided re-match with the estimated transform, refit on the matches with 3-D on both
    # sides, then count matches that reproject within the 95 % chi-square bound.
    T = se3.T_ab
    pairs = empty
    uv_vis = np.zeros((0, 2))
    for _ in range(2):
        pairs, uv_vis = guided_matches(camera, current, candidate, T, params)
        p3 = pairs[current.has_point[pairs[:, 0]]]
        if len(p3) >= params.min_ransac_inliers:
            gc, gk = p3[:, 0], p3[:, 1]
            refit = estimate_se3_ransac(
                current.points_c[gc],
                candidate.points_c[gk],
                params.ransac_iterations,
                min_inliers=params.min_ransac_inliers,
                seed=seed + 1,
                camera=camera,
                uv_a=current.uv[gc],
                uv_b=candidate.uv[gk],
                sigma2_a=sigma2[current.octave[gc]],
                sigma2_b=sigma2[candidate.octave[gk]],
                chi2=params.ransac_chi2,
            )
            if refit.success:
                T = refit.T_ab
    gc, gk = pairs[:, 0], pairs[:, 1]
    uv_hat, vis = _project(camera, candidate.points_c[gk] @ T[:3, :3].T + T[:3, 3])
    e2 = ((uv_hat - current.uv[gc]) ** 2).sum(1)
    inl = vis & (e2 < params.final_chi2 * sigma2[current.octave[gc]])
    final = pairs[inl]
    n_g = len(final)
    found = n_g / max(len(uv_vis), 1)
    cover = _coverage(camera, uv_vis, current.uv[final[:, 0]], params.coverage_grid)

    def out(ok: bool, reason: str) -> LoopVerification:
        return LoopVerification(ok, reason, T, len(m3), se3.n_inliers, n_g, found, cover, final)

    if n_g < params.min_guided_inliers:
        return out(False, f"{n_g} guided inliers < {params.min_guided_inliers}")
    if found < params.min_found_ratio or cover < params.min_coverage:
        return out(
            False,
            f"inliers re-find {found:.0%} of the {len(uv_vis)} candidate points in view and "
            f"cover {cover:.0%} of the image cells (need {params.min_found_ratio:.0%} and "
            f"{params.min_coverage:.0%}): likely repeated texture",
        )
    return out(True, "accepted")


def _coverage(
    camera: StereoCamera,
    uv_visible: NDArray[np.float64],
    uv_inliers: NDArray[np.float64],
    grid: tuple[int, int],
) -> float:
    """Fraction of grid cells with >= 3 visible candidate points that hold an inlier."""
    gx, gy = grid

    def cells(uv: NDArray[np.float64]) -> NDArray[np.int64]:
        cx = np.clip((uv[:, 0] * gx / camera.width).astype(np.int64), 0, gx - 1)
        cy = np.clip((uv[:, 1] * gy / camera.height).astype(np.int64), 0, gy - 1)
        return cy * gx + cx

    seen = np.bincount(cells(uv_visible), minlength=gx * gy) >= 3
    if not seen.any():
        return 0.0
    hit = np.bincount(cells(uv_inliers), minlength=gx * gy) > 0
    return float((hit & seen).sum() / seen.sum())


class LoopConsistency:
    """Track candidate covisibility groups over consecutive keyframes (ORB-SLAM's DetectLoop).

    Each call to :meth:`update` passes the current keyframe's candidates as
    ``(candidate_kf, group)`` where ``group`` is the candidate and its covisible keyframes. A
    candidate is returned once a group sharing a keyframe with it has been seen in
    ``min_consecutive`` consecutive updates (this one included). Groups that are not continued
    are dropped, so a gap resets the count.
    """

    def __init__(self, min_consecutive: int = 3) -> None:
        """Start with no groups; ``min_consecutive`` >= 1."""
        if min_consecutive < 1:
            raise LoopVerifyError(f"min_consecutive must be >= 1, got {min_consecutive}")
        self.min_consecutive = min_consecutive
        self._groups: list[tuple[frozenset[int], int]] = []

    def reset(self) -> None:
        """Forget all groups (e.g. after a loop was closed)."""
        self._groups = []

    @property
    def groups(self) -> list[tuple[frozenset[int], int]]:
        """Current (group, consecutive count) pairs."""
        return list(self._groups)

    def update(self, candidates: Iterable[tuple[int, Iterable[int]]]) -> list[int]:
        """Advance one keyframe; return the candidates that are now consistent enough."""
        new_groups: list[tuple[frozenset[int], int]] = []
        ready: list[int] = []
        for cand, group in candidates:
            g = frozenset(group) | {cand}
            count = 1
            for prev, prev_count in self._groups:
                if g & prev:
                    count = max(count, prev_count + 1)
            new_groups.append((g, count))
            if count >= self.min_consecutive and cand not in ready:
                ready.append(cand)
        self._groups = new_groups
        return ready
