"""Local (and global) bundle adjustment in gtsam over keyframe poses and map points.

Array in, frozen dataclass out, so the SLAM system calls it with a few lines. The graph is built
as gtsam's examples read: graph -> factors with explicit (robust, per-octave) noise -> initial
values -> Levenberg-Marquardt -> typed results. Outlier handling follows ORB-SLAM: optimise,
drop observations whose chi-square exceeds the 95 % threshold (or whose point is behind the
camera), optimise again, and report the final inlier set.

Pose convention: the inputs and outputs are ``T_cw`` (world -> camera, as ORB-SLAM stores them);
gtsam's cameras take the camera pose in the world ``T_wc``, so poses are inverted at the boundary.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import gtsam
import numpy as np
from gtsam.symbol_shorthand import X
from numpy.typing import NDArray

from vslam.camera import StereoCamera
from vslam.errors import VslamError
from vslam.slam.geometry import invert as invert_poses

__all__ = [
    "CHI2_MONO",
    "CHI2_STEREO",
    "BundleAdjustmentError",
    "LocalBAParams",
    "LocalBAResult",
    "invert_poses",
    "local_bundle_adjust",
    "observation_chi2",
]

log = logging.getLogger(__name__)

#: 95 % chi-square quantiles for 3 and 2 degrees of freedom (ORB-SLAM's outlier thresholds).
CHI2_STEREO = 7.815
CHI2_MONO = 5.991

_X_BASE = ord("x") << 56
_L_BASE = ord("l") << 56


class BundleAdjustmentError(VslamError, ValueError):
    """Bundle-adjustment inputs are inconsistent (shapes, indices, non-finite values)."""


@dataclass(frozen=True, slots=True)
class LocalBAParams:
    """Settings of one bundle adjustment; the defaults are ORB-SLAM3's.

    ``huber_*`` are the Huber kernel widths on the whitened residual norm (sqrt of the chi-square
    thresholds); ``fixed_prior_sigma`` is the (rad, m) sigma of the priors that pin fixed
    keyframes; ``second_pass_iterations`` > 0 re-optimises without the outliers, as ORB-SLAM2
    did (5 + 10); ORB-SLAM3 runs one pass (``local_bundle_adjust(iterations=10)``) and only
    drops the outliers. Measured with ``benchmarks/bench_slam.py --sync`` (deterministic):
    equal accuracy (KITTI clip keyframe APE 0.0530 m one pass vs 0.0555 m two; lemniscate
    0.3 laps 0.0073 vs 0.0072 m), local BA p95 195 → 123 ms per keyframe on KITTI. Each pass
    also stops when the error drops by less than ``relative_error_tol`` (relative) in an
    iteration.
    """

    second_pass_iterations: int = 0
    chi2_stereo: float = CHI2_STEREO
    chi2_mono: float = CHI2_MONO
    huber_stereo: float = math.sqrt(CHI2_STEREO)
    huber_mono: float = math.sqrt(CHI2_MONO)
    fixed_prior_sigma: float = 1e-6
    min_depth: float = 0.0
    relative_error_tol: float = 1e-4


@dataclass(frozen=True, slots=True)
class LocalBAResult:
    """Optimised ``T_cw`` poses (K,4,4), points (P,3), per-observation inlier mask (M,).

    ``initial_error`` / ``final_error`` are the mean chi-square (whitened squared residual) of
    the final inlier observations before and after optimisation, so they are comparable;
    ``initial_rms_px`` / ``final_rms_px`` are the same in pixels (unweighted RMS per coordinate).
    """

    kf_poses_cw: NDArray[np.float64] = field(repr=False)
    points_w: NDArray[np.float64] = field(repr=False)
    inlier_mask: NDArray[np.bool_] = field(repr=False)
    initial_error: float
    final_error: float
    initial_rms_px: float
    final_rms_px: float
    iterations: int

    @property
    def n_inliers(self) -> int:
        """Number of observations kept."""
        return int(self.inlier_mask.sum())


def observation_chi2(
    camera: StereoCamera,
    kf_poses_cw: NDArray[np.float64],
    points_w: NDArray[np.float64],
    obs_kf: NDArray[np.int64],
    obs_pt: NDArray[np.int64],
    obs_uvr: NDArray[np.float64],
    obs_inv_sigma2: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Vectorised (chi2 (M,), depth (M,), squared pixel residual sum (M,)) of observations.

    Stereo observations (``u_right >= 0``) use 3 residuals (u, v, u_right), mono ones 2.
    """
    R = kf_poses_cw[obs_kf, :3, :3]
    t = kf_poses_cw[obs_kf, :3, 3]
    pc = np.einsum("mij,mj->mi", R, points_w[obs_pt]) + t
    z = pc[:, 2]
    safe_z = np.where(np.abs(z) > 1e-9, z, 1e-9)
    inv_z = 1.0 / safe_z
    u = camera.fx * pc[:, 0] * inv_z + camera.cx
    v = camera.fy * pc[:, 1] * inv_z + camera.cy
    ur = u - camera.bf * inv_z
    stereo = obs_uvr[:, 2] >= 0.0
    e2 = (obs_uvr[:, 0] - u) ** 2 + (obs_uvr[:, 1] - v) ** 2
    e2 = e2 + np.where(stereo, (obs_uvr[:, 2] - ur) ** 2, 0.0)
    return e2 * obs_inv_sigma2, z, e2


def _keys(base: int, idx: NDArray[np.int64]) -> list[int]:
    """gtsam symbol keys (same as ``X(i)`` / ``L(j)``) for an index array, computed in bulk."""
    return (np.asarray(idx, dtype=np.uint64) | np.uint64(base)).tolist()


def _validate(
    kf_poses_cw: NDArray[np.float64],
    kf_fixed: NDArray[np.bool_],
    points_w: NDArray[np.float64],
    obs_kf: NDArray[np.int64],
    obs_pt: NDArray[np.int64],
    obs_uvr: NDArray[np.float64],
    obs_octave: NDArray[np.int64],
    inv_level_sigma2: NDArray[np.float64],
) -> None:
    """Raise :class:`BundleAdjustmentError` naming the first inconsistent input."""
    k, p, m = len(kf_poses_cw), len(points_w), len(obs_kf)
    checks = [
        (kf_poses_cw.shape == (k, 4, 4) and k > 0, "kf_poses_cw must be (K,4,4) with K >= 1"),
        (kf_fixed.shape == (k,), f"kf_fixed must be ({k},) bool"),
        (points_w.ndim == 2 and points_w.shape[1] == 3, "points_w must be (P,3)"),
        (obs_pt.shape == (m,) and obs_octave.shape == (m,), "obs_* arrays must all be (M,)"),
        (obs_uvr.shape == (m, 3), f"obs_uvr must be ({m},3) (u_left, v, u_right)"),
        (m == 0 or (obs_kf.min() >= 0 and obs_kf.max() < k), f"obs_kf must index 0..{k - 1}"),
        (m == 0 or (obs_pt.min() >= 0 and obs_pt.max() < p), f"obs_pt must index 0..{p - 1}"),
        (
            m == 0 or (obs_octave.min() >= 0 and obs_octave.max() < len(inv_level_sigma2)),
            f"obs_octave must index inv_level_sigma2 (0..{len(inv_level_sigma2) - 1})",
        ),
        (bool(np.all(np.isfinite(kf_poses_cw))), "kf_poses_cw has non-finite values"),
        (bool(np.all(np.isfinite(points_w))), "points_w has non-finite values"),
        (bool(np.all(np.isfinite(obs_uvr))), "obs_uvr has non-finite values"),
        (bool(np.all(inv_level_sigma2 > 0)), "inv_level_sigma2 must be > 0"),
    ]
    for ok, msg in checks:
        if not ok:
            raise BundleAdjustmentError(f"bundle adjustment: {msg}")


def _build_graph(
    camera: StereoCamera,
    kf_fixed: NDArray[np.bool_],
    kf_poses_wc: NDArray[np.float64],
    obs_kf: NDArray[np.int64],
    obs_pt: NDArray[np.int64],
    obs_uvr: NDArray[np.float64],
    obs_octave: NDArray[np.int64],
    inv_level_sigma2: NDArray[np.float64],
    active: NDArray[np.bool_],
    params: LocalBAParams,
) -> tuple[gtsam.NonlinearFactorGraph, NDArray[np.int64]]:
    """Factor graph of the active observations plus tight priors on the fixed keyframes, and
    each observation's factor index in it (-1 when left out)."""
    # 1. The graph and the calibrations.
    graph = gtsam.NonlinearFactorGraph()
    K_stereo = gtsam.Cal3_S2Stereo(camera.fx, camera.fy, 0.0, camera.cx, camera.cy, camera.baseline)
    K_mono = gtsam.Cal3_S2(camera.fx, camera.fy, 0.0, camera.cx, camera.cy)

    # 2. Fixed keyframes: priors tight enough to act as constants.
    prior_noise = gtsam.noiseModel.Isotropic.Sigma(6, params.fixed_prior_sigma)
    for i in np.flatnonzero(kf_fixed).tolist():
        graph.add(gtsam.PriorFactorPose3(X(i), gtsam.Pose3(kf_poses_wc[i]), prior_noise))

    # 3. Robust noise per octave: information = inv_level_sigma2 * I, Huber as ORB-SLAM.
    sigmas = 1.0 / np.sqrt(inv_level_sigma2)
    huber_s = gtsam.noiseModel.mEstimator.Huber.Create(params.huber_stereo)
    huber_m = gtsam.noiseModel.mEstimator.Huber.Create(params.huber_mono)
    noise_s = [
        gtsam.noiseModel.Robust.Create(huber_s, gtsam.noiseModel.Isotropic.Sigma(3, s))
        for s in sigmas.tolist()
    ]
    noise_m = [
        gtsam.noiseModel.Robust.Create(huber_m, gtsam.noiseModel.Isotropic.Sigma(2, s))
        for s in sigmas.tolist()
    ]

    # 4. One factor per observation: stereo (u_left, u_right, v) or mono (u, v).
    stereo = obs_uvr[:, 2] >= 0.0
    factor_of = np.full(len(obs_kf), -1, dtype=np.int64)
    for sel, is_stereo in ((active & stereo, True), (active & ~stereo, False)):
        idx = np.flatnonzero(sel)
        factor_of[idx] = graph.size() + np.arange(len(idx))
        xk = _keys(_X_BASE, obs_kf[idx])
        lk = _keys(_L_BASE, obs_pt[idx])
        octs = obs_octave[idx].tolist()
        uvr = obs_uvr[idx].tolist()
        if is_stereo:
            for a, b, o, (u, v, ur) in zip(xk, lk, octs, uvr, strict=True):
                graph.add(
                    gtsam.GenericStereoFactor3D(
                        gtsam.StereoPoint2(u, ur, v), noise_s[o], a, b, K_stereo
                    )
                )
        else:
            for a, b, o, (u, v, _) in zip(xk, lk, octs, uvr, strict=True):
                graph.add(
                    gtsam.GenericProjectionFactorCal3_S2(np.array([u, v]), noise_m[o], a, b, K_mono)
                )
    return graph, factor_of


def _values(
    kf_poses_wc: NDArray[np.float64],
    kf_used: NDArray[np.bool_],
    points_w: NDArray[np.float64],
    pt_used: NDArray[np.bool_],
) -> gtsam.Values:
    """Initial values: camera poses ``T_wc`` as X(i), points as L(j)."""
    values = gtsam.Values()
    for i in np.flatnonzero(kf_used).tolist():
        values.insert(X(i), gtsam.Pose3(kf_poses_wc[i]))
    for j, p in zip(_keys(_L_BASE, np.flatnonzero(pt_used)), points_w[pt_used], strict=True):
        values.insertPoint3(j, p)
    return values


def _schur_ordering(point_keys: list[int], pose_keys: list[int]) -> gtsam.Ordering:
    """Eliminate every point before any pose: the Schur-complement order of BA solvers."""
    ordering = gtsam.Ordering()
    for k in point_keys:
        ordering.push_back(k)
    for k in pose_keys:
        ordering.push_back(k)
    return ordering


def _optimise(
    graph: gtsam.NonlinearFactorGraph,
    values: gtsam.Values,
    iterations: int,
    ordering: gtsam.Ordering | None = None,
    relative_error_tol: float = 1e-4,
) -> tuple[gtsam.Values, int]:
    """Levenberg-Marquardt for at most ``iterations`` iterations (optionally a fixed order)."""
    lm = gtsam.LevenbergMarquardtParams()
    lm.setMaxIterations(iterations)
    lm.setRelativeErrorTol(relative_error_tol)
    lm.setAbsoluteErrorTol(1e-6)
    if ordering is not None:
        lm.setOrdering(ordering)
    opt = gtsam.LevenbergMarquardtOptimizer(graph, values, lm)
    result = opt.optimize()
    return result, int(opt.iterations())


def _read_back(
    values: gtsam.Values,
    kf_poses_wc: NDArray[np.float64],
    kf_used: NDArray[np.bool_],
    points_w: NDArray[np.float64],
    pt_used: NDArray[np.bool_],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Copies of the pose/point arrays with the optimised entries written in."""
    poses = kf_poses_wc.copy()
    for i in np.flatnonzero(kf_used).tolist():
        poses[i] = values.atPose3(X(i)).matrix()
    pts = points_w.copy()
    idx = np.flatnonzero(pt_used)
    if len(idx):
        pts[idx] = np.array([values.atPoint3(j) for j in _keys(_L_BASE, idx)])
    return poses, pts


def _outliers(
    chi2: NDArray[np.float64],
    depth: NDArray[np.float64],
    stereo: NDArray[np.bool_],
    params: LocalBAParams,
) -> NDArray[np.bool_]:
    """ORB-SLAM's outlier test: chi-square over the 95 % quantile, or point behind the camera."""
    thr = np.where(stereo, params.chi2_stereo, params.chi2_mono)
    return (chi2 > thr) | (depth <= params.min_depth)


def local_bundle_adjust(
    camera: StereoCamera,
    kf_poses_cw: NDArray[np.float64],
    kf_fixed: NDArray[np.bool_],
    points_w: NDArray[np.float64],
    obs_kf: NDArray[np.int64],
    obs_pt: NDArray[np.int64],
    obs_uvr: NDArray[np.float64],
    obs_octave: NDArray[np.int64],
    inv_level_sigma2: NDArray[np.float64],
    iterations: int = 10,
    params: LocalBAParams | None = None,
    should_stop: Callable[[], bool] | None = None,
) -> LocalBAResult:
    """Jointly refine keyframe poses ``T_cw`` and points from stereo/mono observations.

    ``obs_uvr[m] = (u_left, v, u_right)`` of observation m of point ``obs_pt[m]`` in keyframe
    ``obs_kf[m]``; ``u_right < 0`` marks a mono observation. Keyframes with ``kf_fixed`` are held
    (returned unchanged); when none is fixed the first is, to fix the gauge. Points without
    any observation are returned unchanged. ``should_stop`` (ORB-SLAM's abort flag) is
    polled between the two passes: when it returns True the second pass is skipped (gtsam's
    optimiser cannot be stopped mid-pass without holding the GIL per iteration).
    """
    params = params or LocalBAParams()
    kf_poses_cw = np.asarray(kf_poses_cw, dtype=np.float64)
    kf_fixed = np.asarray(kf_fixed, dtype=bool).copy()
    points_w = np.asarray(points_w, dtype=np.float64)
    obs_kf = np.asarray(obs_kf, dtype=np.int64)
    obs_pt = np.asarray(obs_pt, dtype=np.int64)
    obs_uvr = np.asarray(obs_uvr, dtype=np.float64).reshape(-1, 3)
    obs_octave = np.asarray(obs_octave, dtype=np.int64)
    inv_level_sigma2 = np.asarray(inv_level_sigma2, dtype=np.float64)
    _validate(
        kf_poses_cw, kf_fixed, points_w, obs_kf, obs_pt, obs_uvr, obs_octave, inv_level_sigma2
    )
    if not kf_fixed.any():
        log.debug("local BA: no keyframe fixed, holding keyframe 0 to fix the gauge")
        kf_fixed[0] = True

    stereo = obs_uvr[:, 2] >= 0.0
    w = inv_level_sigma2[obs_octave]
    chi2_0, _, e2_0 = observation_chi2(camera, kf_poses_cw, points_w, obs_kf, obs_pt, obs_uvr, w)
    kf_wc = invert_poses(kf_poses_cw)
    n_pts, n_kf = len(points_w), len(kf_wc)
    coord = np.where(stereo, 3.0, 2.0)

    def determined(active: NDArray[np.bool_]) -> NDArray[np.bool_]:
        # A point needs >= 3 residual coordinates (one stereo or two mono observations) to be
        # determined; under-constrained points stay as they are and their factors are left out.
        dof = np.bincount(obs_pt[active], weights=coord[active], minlength=n_pts)
        return active & (dof[obs_pt] >= 3.0)

    def used(active: NDArray[np.bool_]) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
        kf_used = np.zeros(n_kf, dtype=bool)
        kf_used[obs_kf[active]] = True
        pt_used = np.zeros(n_pts, dtype=bool)
        pt_used[obs_pt[active]] = True
        return kf_used, pt_used

    def optimise(
        graph: gtsam.NonlinearFactorGraph,
        values: gtsam.Values,
        kf_keys: NDArray[np.bool_],
        pt_keys: NDArray[np.bool_],
        iters: int,
    ) -> tuple[gtsam.Values, int]:
        ordering = _schur_ordering(
            _keys(_L_BASE, np.flatnonzero(pt_keys)), _keys(_X_BASE, np.flatnonzero(kf_keys))
        )
        try:
            return _optimise(graph, values, iters, ordering, params.relative_error_tol)
        except RuntimeError as err:  # gtsam: indeterminate system even with LM damping
            log.warning("bundle adjustment skipped: %s", str(err).strip().splitlines()[0])
            return values, 0

    def read(
        values: gtsam.Values,
        active: NDArray[np.bool_],
        base_wc: NDArray[np.float64],
        base_pts: NDArray[np.float64],
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        kf_used, pt_used = used(active)
        wc, pts = _read_back(values, base_wc, kf_used & ~kf_fixed, base_pts, pt_used)
        cw = invert_poses(wc)
        cw[kf_fixed] = kf_poses_cw[kf_fixed]
        return wc, cw, pts

    # 1. First pass over every determined observation, robust kernels on.
    active1 = determined(np.ones(len(obs_kf), dtype=bool))
    wc1, cw1, pts1, total_iters = kf_wc, kf_poses_cw.copy(), points_w.copy(), 0
    graph, factor_of = gtsam.NonlinearFactorGraph(), np.full(len(obs_kf), -1)
    values = gtsam.Values()
    kf_used1, pt_used1 = used(active1)
    if active1.any():
        graph, factor_of = _build_graph(
            camera,
            kf_fixed & kf_used1,
            kf_wc,
            obs_kf,
            obs_pt,
            obs_uvr,
            obs_octave,
            inv_level_sigma2,
            active1,
            params,
        )
        values, n1 = optimise(
            graph, _values(kf_wc, kf_used1, points_w, pt_used1), kf_used1, pt_used1, iterations
        )
        total_iters += n1
        wc1, cw1, pts1 = read(values, active1, kf_wc, points_w)

    # 2. Drop outliers (chi-square or behind the camera) and optimise again from there: the
    #    same graph with those factors removed, and variables left without factors erased
    #    (a fixed keyframe keeps its prior, so it stays).
    chi2_1, depth_1, _ = observation_chi2(camera, cw1, pts1, obs_kf, obs_pt, obs_uvr, w)
    active2 = determined(active1 & ~_outliers(chi2_1, depth_1, stereo, params))
    cw2, pts2 = cw1, pts1
    dropped = active1 & ~active2
    stop = should_stop is not None and should_stop()
    if params.second_pass_iterations > 0 and active2.any() and dropped.any() and not stop:
        for f in factor_of[dropped].tolist():
            graph.remove(f)
        kf_used2, pt_used2 = used(active2)
        kf_keep = kf_used2 | (kf_used1 & kf_fixed)
        gone = _keys(_L_BASE, np.flatnonzero(pt_used1 & ~pt_used2))
        gone += _keys(_X_BASE, np.flatnonzero(kf_used1 & ~kf_keep))
        for key in gone:
            values.erase(key)
        values, n2 = optimise(graph, values, kf_keep, pt_used2, params.second_pass_iterations)
        total_iters += n2
        _, cw2, pts2 = read(values, active2, wc1, pts1)

    # 3. Final outlier test at the final estimate: the inlier mask returned to the caller.
    chi2_2, depth_2, e2_2 = observation_chi2(camera, cw2, pts2, obs_kf, obs_pt, obs_uvr, w)
    inliers = ~_outliers(chi2_2, depth_2, stereo, params)

    n_coord = np.where(stereo, 3.0, 2.0)[inliers].sum()

    def mean_or_nan(x: NDArray[np.float64]) -> float:
        return float(x[inliers].mean()) if inliers.any() else float("nan")

    def rms(e2: NDArray[np.float64]) -> float:
        return float(np.sqrt(e2[inliers].sum() / n_coord)) if inliers.any() else float("nan")

    return LocalBAResult(
        kf_poses_cw=cw2,
        points_w=pts2,
        inlier_mask=inliers,
        initial_error=mean_or_nan(chi2_0),
        final_error=mean_or_nan(chi2_2),
        initial_rms_px=rms(e2_0),
        final_rms_px=rms(e2_2),
        iterations=total_iters,
    )
