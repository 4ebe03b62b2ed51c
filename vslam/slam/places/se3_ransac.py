"""Rigid loop transforms from matched 3-D points: batched Horn/Umeyama fits and SE(3) RANSAC.

Stereo gives metric 3-D points in both keyframes, so a loop hypothesis is a rigid transform
found by RANSAC over 3-point fits, all hypotheses of a chunk fitted and scored in one batch;
inliers are within a metric bound, or reproject within chi2·σ² in both images (ORB-SLAM's
Sim3Solver test), and the best hypothesis is refined on the two-way reprojection error.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from vslam.camera import StereoCamera
from vslam.errors import VslamError
from vslam.slam.constants import CHI2_MONO_99

__all__ = ["LoopVerifyError", "SE3Result", "estimate_se3_ransac", "umeyama_se3"]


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
    chi2: float = CHI2_MONO_99,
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
    sa, sb = _sample_triplets(a, b, iterations, seed)
    if not len(sa):
        return fail
    R_b, t_b, inl = _best_hypothesis(a, b, sa, sb, inlier_threshold_m, args)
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


def _sample_triplets(
    a: NDArray[np.float64], b: NDArray[np.float64], iterations: int, seed: int
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``iterations`` random 3-point samples (H,3,3) of a and b: distinct indices, b's triangle
    not (near-)degenerate."""
    rng = np.random.default_rng(seed)
    n = len(a)
    idx = rng.integers(0, n, (iterations, 3))
    idx = idx[(idx[:, 0] != idx[:, 1]) & (idx[:, 0] != idx[:, 2]) & (idx[:, 1] != idx[:, 2])]
    sa, sb = a[idx], b[idx]
    area = np.linalg.norm(np.cross(sb[:, 1] - sb[:, 0], sb[:, 2] - sb[:, 0]), axis=1)
    return sa[area > 1e-4], sb[area > 1e-4]


def _best_hypothesis(
    a: NDArray[np.float64],
    b: NDArray[np.float64],
    sa: NDArray[np.float64],
    sb: NDArray[np.float64],
    threshold: float,
    args: tuple[Any, ...],
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """Fit and score the samples in chunks of 64: (R (1,3,3), t (1,3), inliers) of the best;
    stops once another good sample is unlikely to be missed, 1 - (1 - w^3)^k >= 0.99."""
    n = len(a)
    best_count, inl = -1, np.zeros(n, dtype=bool)
    R_b, t_b = np.eye(3)[None], np.zeros((1, 3))
    for start in range(0, len(sa), 64):
        R, t = _kabsch(sa[start : start + 64], sb[start : start + 64])
        ok = _residual_ok(R, t, a, b, threshold, *args)
        counts = ok.sum(1)
        h = int(np.argmax(counts))
        if counts[h] > best_count:
            best_count, inl = int(counts[h]), ok[h]
            R_b, t_b = R[h : h + 1], t[h : h + 1]
        w = best_count / n
        done = start + 64
        if w > 0 and 1.0 - (1.0 - w**3) ** done >= 0.99:
            break
    return R_b, t_b, inl
