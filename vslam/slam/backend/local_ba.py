"""The bundle-adjustment solver of the back-end: a :class:`BAProblem` in, a :class:`BAResult` out.

One function, :func:`bundle_adjust`, solves local windows, the whole map after a loop and
whatever the BA worker process is sent. The graph is built as gtsam's examples read: graph ->
factors with explicit (robust, per-octave) noise -> initial values -> Levenberg-Marquardt ->
typed results. Outlier handling follows ORB-SLAM: optimise, drop observations whose chi-square
exceeds the 95 % threshold (or whose point is behind the camera), optionally optimise again,
and report the final inlier set.

Pose convention: the problem and the result hold ``T_cw`` (world -> camera, as ORB-SLAM
stores them); gtsam's cameras take the camera pose in the world ``T_wc``, so poses are
inverted at the boundary.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

import gtsam
import numpy as np
from gtsam.symbol_shorthand import X
from numpy.typing import NDArray

from vslam.camera import StereoCamera
from vslam.slam.backend.ba_problem import BAProblem, BAResult, LocalBAParams
from vslam.slam.geometry import invert as invert_poses

__all__ = ["bundle_adjust", "invert_poses", "observation_chi2"]

log = logging.getLogger(__name__)

_X_BASE = ord("x") << 56
_L_BASE = ord("l") << 56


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


def _build_graph(
    camera: StereoCamera, problem: BAProblem, kf_fixed: NDArray[np.bool_],
    kf_poses_wc: NDArray[np.float64], active: NDArray[np.bool_],
) -> tuple[gtsam.NonlinearFactorGraph, NDArray[np.int64]]:
    """Factor graph of the ``active`` observations of ``problem`` plus tight priors on the
    fixed keyframes, and each observation's factor index in it (-1 when left out)."""
    params, obs_uvr = problem.params, problem.obs_uvr
    obs_kf, obs_pt, obs_octave = problem.obs_kf, problem.obs_pt, problem.obs_octave
    # 1. The graph and the calibrations.
    graph = gtsam.NonlinearFactorGraph()
    K_stereo = gtsam.Cal3_S2Stereo(camera.fx, camera.fy, 0.0, camera.cx, camera.cy, camera.baseline)
    K_mono = gtsam.Cal3_S2(camera.fx, camera.fy, 0.0, camera.cx, camera.cy)

    # 2. Fixed keyframes: priors tight enough to act as constants.
    prior_noise = gtsam.noiseModel.Isotropic.Sigma(6, params.fixed_prior_sigma)
    for i in np.flatnonzero(kf_fixed).tolist():
        graph.add(gtsam.PriorFactorPose3(X(i), gtsam.Pose3(kf_poses_wc[i]), prior_noise))

    # 3. Robust noise per octave: information = inv_level_sigma2 * I, Huber as ORB-SLAM.
    sigmas = 1.0 / np.sqrt(problem.inv_level_sigma2)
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


class _TwoPassSolve:
    """One solve of a problem: ORB-SLAM's optimise / drop outliers / optimise-again passes,
    with the graph, values and current estimate kept between them."""

    def __init__(self, camera: StereoCamera, problem: BAProblem) -> None:
        """Arrays of ``problem`` in the solver's layout; the first keyframe held when none is."""
        self.camera, self.p, self.params = camera, problem, problem.params
        self.fixed = problem.kf_fixed.copy()
        if not self.fixed.any():
            log.debug("bundle adjustment: no keyframe fixed, holding keyframe 0 (the gauge)")
            self.fixed[0] = True
        self.stereo = problem.obs_uvr[:, 2] >= 0.0
        self.w = problem.inv_level_sigma2[problem.obs_octave]
        self.coord = np.where(self.stereo, 3.0, 2.0)
        self.kf_wc = invert_poses(problem.kf_poses_cw)
        self.iterations = 0
        # the current estimate and the graph it came from (set by first_pass)
        self.wc, self.cw, self.pts = self.kf_wc, problem.kf_poses_cw.copy(), problem.points_w.copy()
        self.graph = gtsam.NonlinearFactorGraph()
        self.values = gtsam.Values()
        self.factor_of = np.full(problem.n_obs, -1)
        self.active = np.zeros(problem.n_obs, dtype=bool)

    def chi2(
        self, cw: NDArray[np.float64], pts: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """(chi2, depth, squared pixel residual) of every observation at an estimate."""
        p = self.p
        return observation_chi2(self.camera, cw, pts, p.obs_kf, p.obs_pt, p.obs_uvr, self.w)

    def outliers(self, cw: NDArray[np.float64], pts: NDArray[np.float64]) -> NDArray[np.bool_]:
        """ORB-SLAM's outlier test of every observation at an estimate."""
        chi2, depth, _ = self.chi2(cw, pts)
        return _outliers(chi2, depth, self.stereo, self.params)

    def determined(self, active: NDArray[np.bool_]) -> NDArray[np.bool_]:
        """The active observations of points with >= 3 residual coordinates (one stereo or
        two mono observations); under-constrained points stay as they are."""
        obs_pt = self.p.obs_pt
        dof = np.bincount(obs_pt[active], weights=self.coord[active], minlength=len(self.pts))
        return active & (dof[obs_pt] >= 3.0)

    def used(self, active: NDArray[np.bool_]) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
        """(keyframes, points) with at least one active observation."""
        kf_used = np.zeros(self.p.n_keyframes, dtype=bool)
        kf_used[self.p.obs_kf[active]] = True
        pt_used = np.zeros(len(self.pts), dtype=bool)
        pt_used[self.p.obs_pt[active]] = True
        return kf_used, pt_used

    def optimise(
        self,
        values: gtsam.Values,
        kf_keys: NDArray[np.bool_],
        pt_keys: NDArray[np.bool_],
        iters: int,
    ) -> gtsam.Values:
        """LM on the current graph in Schur order; the input values when gtsam gives up."""
        ordering = _schur_ordering(
            _keys(_L_BASE, np.flatnonzero(pt_keys)), _keys(_X_BASE, np.flatnonzero(kf_keys))
        )
        try:
            out, n = _optimise(self.graph, values, iters, ordering, self.params.relative_error_tol)
        except RuntimeError as err:  # gtsam: indeterminate system even with LM damping
            log.warning("bundle adjustment skipped: %s", str(err).strip().splitlines()[0])
            return values
        self.iterations += n
        return out

    def read(self, active: NDArray[np.bool_], base_wc: NDArray[np.float64],
             base_pts: NDArray[np.float64]) -> None:
        """Take the optimised values of the active keyframes/points as the estimate."""
        kf_used, pt_used = self.used(active)
        wc, pts = _read_back(self.values, base_wc, kf_used & ~self.fixed, base_pts, pt_used)
        cw = invert_poses(wc)
        cw[self.fixed] = self.p.kf_poses_cw[self.fixed]
        self.wc, self.cw, self.pts, self.active = wc, cw, pts, active

    def first_pass(self) -> None:
        """Every determined observation, robust kernels on."""
        p = self.p
        active = self.determined(np.ones(p.n_obs, dtype=bool))
        self.active = active
        if not active.any():
            return
        kf_used, pt_used = self.used(active)
        self.graph, self.factor_of = _build_graph(
            self.camera, p, self.fixed & kf_used, self.kf_wc, active
        )
        init = _values(self.kf_wc, kf_used, p.points_w, pt_used)
        self.values = self.optimise(init, kf_used, pt_used, p.iterations)
        self.read(active, self.kf_wc, p.points_w)

    def second_pass(self, active2: NDArray[np.bool_]) -> None:
        """Optimise again without the dropped observations: the same graph with their factors
        removed and variables left without factors erased (a fixed keyframe keeps its prior)."""
        active1 = self.active
        for f in self.factor_of[active1 & ~active2].tolist():
            self.graph.remove(f)
        kf_used1, pt_used1 = self.used(active1)
        kf_used2, pt_used2 = self.used(active2)
        kf_keep = kf_used2 | (kf_used1 & self.fixed)
        gone = _keys(_L_BASE, np.flatnonzero(pt_used1 & ~pt_used2))
        gone += _keys(_X_BASE, np.flatnonzero(kf_used1 & ~kf_keep))
        for key in gone:
            self.values.erase(key)
        self.values = self.optimise(
            self.values, kf_keep, pt_used2, self.params.second_pass_iterations
        )
        self.read(active2, self.wc, self.pts)


def _summary(
    solve: _TwoPassSolve, chi2_0: NDArray[np.float64], e2_0: NDArray[np.float64], t0: float
) -> BAResult:
    """The result at the final estimate: its inlier mask and the before/after errors."""
    chi2_2, depth_2, e2_2 = solve.chi2(solve.cw, solve.pts)
    inliers = ~_outliers(chi2_2, depth_2, solve.stereo, solve.params)
    n_coord = solve.coord[inliers].sum()

    def mean_or_nan(x: NDArray[np.float64]) -> float:
        return float(x[inliers].mean()) if inliers.any() else float("nan")

    def rms(e2: NDArray[np.float64]) -> float:
        return float(np.sqrt(e2[inliers].sum() / n_coord)) if inliers.any() else float("nan")

    return BAResult(
        kf_poses_cw=solve.cw,
        points_w=solve.pts,
        inlier_mask=inliers,
        initial_error=mean_or_nan(chi2_0),
        final_error=mean_or_nan(chi2_2),
        initial_rms_px=rms(e2_0),
        final_rms_px=rms(e2_2),
        iterations=solve.iterations,
        seconds=time.perf_counter() - t0,
    )


def bundle_adjust(
    camera: StereoCamera, problem: BAProblem, should_stop: Callable[[], bool] | None = None
) -> BAResult:
    """Jointly refine the problem's keyframe poses ``T_cw`` and points.

    Fixed keyframes are returned unchanged (when none is fixed the first is, to fix the
    gauge); points without a determined observation are returned unchanged. After the first
    pass (``problem.iterations``), outliers are dropped and, with
    ``problem.params.second_pass_iterations``, the rest optimised again. ``should_stop``
    (ORB-SLAM's abort flag) is polled between the two passes: True skips the second
    (gtsam's optimiser cannot be stopped mid-pass without holding the GIL per iteration).
    """
    t0 = time.perf_counter()
    solve = _TwoPassSolve(camera, problem)
    chi2_0, _, e2_0 = solve.chi2(problem.kf_poses_cw, problem.points_w)
    solve.first_pass()
    active2 = solve.determined(solve.active & ~solve.outliers(solve.cw, solve.pts))
    stop = should_stop is not None and should_stop()
    dropped = solve.active & ~active2
    if problem.params.second_pass_iterations > 0 and active2.any() and dropped.any() and not stop:
        solve.second_pass(active2)
    return _summary(solve, chi2_0, e2_0, t0)
