"""Essential-graph optimisation in gtsam and map-point correction after a loop.

After a verified loop, ORB-SLAM optimises the essential graph (spanning tree, strong
covisibility edges, loop edges) and moves each map point with its reference keyframe; then a
global bundle adjustment refines everything (:mod:`vslam.slam.backend.global_ba`). Here:
``BetweenFactorPose3`` per edge with robust noise (stereo has metric scale, so SE(3) stands in
for ORB-SLAM's Sim(3)), the first keyframe held, Levenberg-Marquardt. Poses are ``T_wc``
(camera in world), gtsam's convention.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Literal

import gtsam
import numpy as np
from gtsam.symbol_shorthand import X
from numpy.typing import NDArray

from vslam.errors import VslamError
from vslam.slam.geometry import invert

__all__ = [
    "EDGE_COVIS",
    "EDGE_LOOP",
    "EDGE_TREE",
    "PoseGraphError",
    "PoseGraphParams",
    "correct_points",
    "optimize_essential_graph",
    "relative_poses",
]

log = logging.getLogger(__name__)

#: ``edge_kind`` codes: spanning-tree parent edge, strong covisibility edge, loop edge.
EDGE_TREE = 0
EDGE_COVIS = 1
EDGE_LOOP = 2


class PoseGraphError(VslamError, ValueError):
    """Pose-graph inputs are inconsistent (shapes, indices, non-finite values)."""


@dataclass(frozen=True, slots=True)
class PoseGraphParams:
    """Noise and kernel of the essential graph.

    ``sigma_rot`` (rad) and ``sigma_trans`` (m) per edge kind, indexed by the ``EDGE_*`` codes;
    ORB-SLAM weights all essential-graph edges equally, which the defaults do too. The robust
    kernel width is in sigma units of the whitened error.
    """

    sigma_rot: tuple[float, float, float] = (0.01, 0.01, 0.01)
    sigma_trans: tuple[float, float, float] = (0.05, 0.05, 0.05)
    kernel: Literal["huber", "cauchy"] = "huber"
    kernel_width: float = 3.0
    max_iterations: int = 50
    fixed_prior_sigma: float = 1e-6


def relative_poses(
    poses_wc: NDArray[np.float64], i: NDArray[np.int64], j: NDArray[np.int64]
) -> NDArray[np.float64]:
    """(E,4,4) relative transforms ``T_ij = T_wi^-1 T_wj`` (pose of j in i), vectorised."""
    poses = np.asarray(poses_wc, dtype=np.float64)
    return invert(poses[np.asarray(i)]) @ poses[np.asarray(j)]


def _validate(
    poses: NDArray[np.float64],
    ei: NDArray[np.int64],
    ej: NDArray[np.int64],
    rel: NDArray[np.float64],
    kind: NDArray[np.int64],
    fixed: NDArray[np.int64],
) -> None:
    """Raise :class:`PoseGraphError` naming the first inconsistent input."""
    k, e = len(poses), len(ei)
    checks = [
        (poses.shape == (k, 4, 4) and k > 0, "kf_poses_wc must be (K,4,4) with K >= 1"),
        (ej.shape == (e,) and kind.shape == (e,), "edges_i, edges_j, edge_kind must be (E,)"),
        (rel.shape == (e, 4, 4), f"rel_ij must be ({e},4,4)"),
        (
            e == 0 or (min(ei.min(), ej.min()) >= 0 and max(ei.max(), ej.max()) < k),
            f"edges_i/edges_j must index keyframes 0..{k - 1}",
        ),
        (bool(np.all(ei != ej)), "edges_i and edges_j must differ (no self-edges)"),
        (e == 0 or (kind.min() >= 0 and kind.max() <= EDGE_LOOP), "edge_kind must be 0, 1 or 2"),
        (fixed.size > 0 and fixed.min() >= 0 and fixed.max() < k,
         f"fixed_kf must index keyframes 0..{k - 1}"),
        (bool(np.all(np.isfinite(poses))), "kf_poses_wc has non-finite values"),
        (bool(np.all(np.isfinite(rel))), "rel_ij has non-finite values"),
    ]
    for ok, msg in checks:
        if not ok:
            raise PoseGraphError(f"pose graph: {msg}")


def _edge_noise(params: PoseGraphParams, robust: bool) -> list[gtsam.noiseModel.Base]:
    """One noise model per edge kind (gtsam Pose3 tangent order: rotation, then translation)."""
    models = []
    for sr, st in zip(params.sigma_rot, params.sigma_trans, strict=True):
        base = gtsam.noiseModel.Diagonal.Sigmas(np.array([sr, sr, sr, st, st, st]))
        if robust:
            if params.kernel == "cauchy":
                est = gtsam.noiseModel.mEstimator.Cauchy.Create(params.kernel_width)
            else:
                est = gtsam.noiseModel.mEstimator.Huber.Create(params.kernel_width)
            base = gtsam.noiseModel.Robust.Create(est, base)
        models.append(base)
    return models


def optimize_essential_graph(
    kf_poses_wc: NDArray[np.float64],
    edges_i: NDArray[np.int64],
    edges_j: NDArray[np.int64],
    rel_ij: NDArray[np.float64],
    edge_kind: NDArray[np.int64],
    fixed_kf: int | NDArray[np.int64] = 0,
    robust: bool = True,
    params: PoseGraphParams | None = None,
) -> NDArray[np.float64]:
    """Optimised (K,4,4) ``T_wc`` poses of the essential graph.

    Edge e measures ``rel_ij[e] = T_w,i^-1 T_w,j`` between keyframes ``edges_i[e]`` and
    ``edges_j[e]`` (use :func:`relative_poses` on the uncorrected poses for tree/covisibility
    edges and the verified loop transform for loop edges). Keyframe ``fixed_kf`` is held (an
    array: each of them, e.g. a map merge's welded window).
    Keyframes without any edge keep their pose.
    """
    params = params or PoseGraphParams()
    poses = np.asarray(kf_poses_wc, dtype=np.float64)
    ei = np.asarray(edges_i, dtype=np.int64).reshape(-1)
    ej = np.asarray(edges_j, dtype=np.int64).reshape(-1)
    rel = np.asarray(rel_ij, dtype=np.float64).reshape(-1, 4, 4)
    kind = np.asarray(edge_kind, dtype=np.int64).reshape(-1)
    fixed = np.atleast_1d(np.asarray(fixed_kf, dtype=np.int64)).reshape(-1)
    _validate(poses, ei, ej, rel, kind, fixed)

    # 1. Graph with a tight prior on each held keyframe.
    graph = gtsam.NonlinearFactorGraph()
    prior = gtsam.noiseModel.Isotropic.Sigma(6, params.fixed_prior_sigma)
    for f in fixed.tolist():
        graph.add(gtsam.PriorFactorPose3(X(f), gtsam.Pose3(poses[f]), prior))

    # 2. One between factor per essential-graph edge, robust noise by edge kind.
    noise = _edge_noise(params, robust)
    for a, b, k, T in zip(ei.tolist(), ej.tolist(), kind.tolist(), rel, strict=True):
        graph.add(gtsam.BetweenFactorPose3(X(a), X(b), gtsam.Pose3(T), noise[k]))

    # 3. Initial values: the current (drifted) poses of every keyframe in the graph.
    used = np.zeros(len(poses), dtype=bool)
    used[ei] = True
    used[ej] = True
    used[fixed] = True
    values = gtsam.Values()
    for i in np.flatnonzero(used).tolist():
        values.insert(X(i), gtsam.Pose3(poses[i]))

    # 4. Levenberg-Marquardt.
    lm = gtsam.LevenbergMarquardtParams()
    lm.setMaxIterations(params.max_iterations)
    lm.setRelativeErrorTol(1e-8)
    lm.setAbsoluteErrorTol(1e-10)
    optimizer = gtsam.LevenbergMarquardtOptimizer(graph, values, lm)
    result = optimizer.optimize()
    log.debug(
        "essential graph: %d keyframes, %d edges, error %.3g -> %.3g in %d iterations",
        int(used.sum()),
        len(ei),
        graph.error(values),
        graph.error(result),
        optimizer.iterations(),
    )

    # 5. Typed result: the poses array with the optimised keyframes written in.
    out = poses.copy()
    for i in np.flatnonzero(used).tolist():
        out[i] = result.atPose3(X(i)).matrix()
    out[fixed] = poses[fixed]
    return out


def correct_points(
    points_w: NDArray[np.float64],
    ref_kf: NDArray[np.int64],
    old_poses_wc: NDArray[np.float64],
    new_poses_wc: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Move each point rigidly with its reference keyframe: ``p' = T_new T_old^-1 p``."""
    pts = np.asarray(points_w, dtype=np.float64)
    ref = np.asarray(ref_kf, dtype=np.int64)
    old = np.asarray(old_poses_wc, dtype=np.float64)
    new = np.asarray(new_poses_wc, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or ref.shape != (len(pts),):
        raise PoseGraphError("correct_points: points_w must be (P,3) and ref_kf (P,)")
    if old.shape != new.shape or old.ndim != 3 or old.shape[1:] != (4, 4):
        raise PoseGraphError("correct_points: old/new poses must both be (K,4,4)")
    if len(ref) and (ref.min() < 0 or ref.max() >= len(old)):
        raise PoseGraphError(f"correct_points: ref_kf must index keyframes 0..{len(old) - 1}")
    # Per keyframe correction C = T_new R_old^T (rotation part) applied to p - t_old.
    R_corr = new[:, :3, :3] @ np.swapaxes(old[:, :3, :3], 1, 2)
    local = pts - old[ref, :3, 3]
    return np.einsum("pij,pj->pi", R_corr[ref], local) + new[ref, :3, 3]
