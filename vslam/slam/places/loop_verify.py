"""Geometric verification of loop candidates: SE(3) RANSAC, guided re-matching, consistency.

Stereo gives metric 3-D points in both keyframes, so a loop hypothesis is a rigid transform
(:mod:`~vslam.slam.places.se3_ransac`; the descriptor searches are in
:mod:`~vslam.slam.places.descriptor_search`).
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

from vslam.camera import StereoCamera
from vslam.slam.backend.map import KeyFrame, Map
from vslam.slam.constants import CHI2_MONO_95, CHI2_MONO_99
from vslam.slam.geometry import transform
from vslam.slam.places.descriptor_search import best_within_radius, match_descriptors
from vslam.slam.places.se3_ransac import (
    LoopVerifyError,
    SE3Result,
    estimate_se3_ransac,
    umeyama_se3,
)

__all__ = [
    "LoopConsistency",
    "LoopKeyframe",
    "LoopVerification",
    "LoopVerifyError",
    "LoopVerifyParams",
    "SE3Result",
    "estimate_se3_ransac",
    "guided_matches",
    "loop_keyframe",
    "match_descriptors",
    "umeyama_se3",
    "verify_loop",
]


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
    ransac_chi2: float = CHI2_MONO_99
    guided_radius_px: float = 7.5
    guided_max_hamming: int = 50
    final_chi2: float = CHI2_MONO_95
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


def loop_keyframe(camera: StereoCamera, mp: Map, kf: KeyFrame) -> LoopKeyframe:
    """What verification needs of ``kf`` (copies, taken under the map lock): each keypoint's
    3-D point in its camera from its map point, else from its stereo depth."""
    pts = np.full((len(kf.xy), 3), np.nan)
    has_d = np.isfinite(kf.depth) & (kf.depth > 0)
    if has_d.any():
        pts[has_d] = camera.backproject(kf.xy[has_d], kf.depth[has_d])
    pid = kf.point_ids
    m = pid >= 0
    m[m] = mp.alive[pid[m]]
    if m.any():
        pts[m] = transform(kf.T_cw, mp.pos[pid[m]])
    return LoopKeyframe(
        kf.xy.astype(np.float64), kf.octave.astype(np.int64), kf.descriptors, pts
    )


#: Candidate points nearer than this (m) are not counted as in view of the other keyframe.
MIN_VIEW_DEPTH = 0.1


def _project(camera: StereoCamera, p: NDArray[np.float64]) -> tuple[NDArray, NDArray]:
    """(uv (N,2), in-view mask (N,)) of camera-frame points."""
    proj, inside = camera.project_visible(p, min_depth=MIN_VIEW_DEPTH)
    return proj[:, :2], inside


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
    fwd = best_within_radius(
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
    bwd = best_within_radius(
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
    sigma2 = 1.0 / params.scale_factor ** (-2.0 * np.arange(params.n_levels))

    def early(reason: str, T: NDArray[np.float64], nm: int, nr: int) -> LoopVerification:
        return LoopVerification(False, reason, T, nm, nr, 0, 0.0, 0.0, np.zeros((0, 2), np.int64))

    m3 = _matches_with_points(current, candidate, matches)
    if len(m3) < params.min_matches:
        return early(
            f"{len(m3)} matches with 3-D points < {params.min_matches}", np.eye(4), len(m3), 0
        )
    se3 = _ransac(camera, current, candidate, m3, params, sigma2, seed)
    if not se3.success:
        return early(
            f"{se3.n_inliers} RANSAC inliers < {params.min_ransac_inliers}",
            se3.T_ab,
            len(m3),
            se3.n_inliers,
        )
    T, pairs, uv_vis = _guided_refit(camera, current, candidate, se3.T_ab, params, sigma2, seed)
    # count the guided matches that reproject within the 95 % chi-square bound
    gc, gk = pairs[:, 0], pairs[:, 1]
    uv_hat, vis = _project(camera, candidate.points_c[gk] @ T[:3, :3].T + T[:3, 3])
    e2 = ((uv_hat - current.uv[gc]) ** 2).sum(1)
    final = pairs[vis & (e2 < params.final_chi2 * sigma2[current.octave[gc]])]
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


def _matches_with_points(
    current: LoopKeyframe, candidate: LoopKeyframe, matches: NDArray[np.int64] | None
) -> NDArray[np.int64]:
    """The (current, candidate) matches (found by descriptors when None) whose keypoints both
    carry a 3-D point; refuses indices outside the keyframes."""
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
    return matches[both]


def _ransac(
    camera: StereoCamera,
    current: LoopKeyframe,
    candidate: LoopKeyframe,
    pairs: NDArray[np.int64],
    params: LoopVerifyParams,
    sigma2: NDArray[np.float64],
    seed: int,
) -> SE3Result:
    """SE(3) RANSAC on (current, candidate) pairs with 3-D points, two-way reprojection test."""
    ic, ik = pairs[:, 0], pairs[:, 1]
    return estimate_se3_ransac(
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


def _guided_refit(
    camera: StereoCamera,
    current: LoopKeyframe,
    candidate: LoopKeyframe,
    T: NDArray[np.float64],
    params: LoopVerifyParams,
    sigma2: NDArray[np.float64],
    seed: int,
) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.float64]]:
    """Twice: guided re-match with ``T``, refit on the matches with 3-D on both sides; (T, the
    last guided pairs, the candidate points projected in view)."""
    pairs = np.zeros((0, 2), dtype=np.int64)
    uv_vis = np.zeros((0, 2))
    for _ in range(2):
        pairs, uv_vis = guided_matches(camera, current, candidate, T, params)
        p3 = pairs[current.has_point[pairs[:, 0]]]
        if len(p3) >= params.min_ransac_inliers:
            refit = _ransac(camera, current, candidate, p3, params, sigma2, seed + 1)
            if refit.success:
                T = refit.T_ab
    return T, pairs, uv_vis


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
