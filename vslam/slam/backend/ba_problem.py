"""The one bundle-adjustment problem of the back-end: local BA, global BA and the BA worker.

A :class:`BAProblem` is a frozen copy of part of the map as arrays (keyframe poses ``T_cw``
with a fixed mask, points, observations with stereo ``u_right``, the pyramid's inverse level
sigmas, the robust-kernel settings). :func:`window_problem` builds the local window of a new
keyframe, :func:`map_problem` the whole map after a loop;
:func:`vslam.slam.backend.local_ba.bundle_adjust` solves either (in gtsam, possibly in the
worker process) into a :class:`BAResult`, and :func:`write_back` writes a result into the live
map. No gtsam here: building and writing back stay cheap to import.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from vslam.arrays import F64, I64
from vslam.errors import VslamError
from vslam.slam.backend.map import Map
from vslam.slam.constants import CHI2_MONO_95, CHI2_STEREO_95
from vslam.slam.geometry import invert, orthonormalize

__all__ = [
    "BAProblem",
    "BAResult",
    "BAWriteBack",
    "BackendUnavailableError",
    "BundleAdjustmentError",
    "LocalBAParams",
    "apply_keyframe_correction",
    "map_problem",
    "window_problem",
    "write_back",
]

log = logging.getLogger(__name__)


class BundleAdjustmentError(VslamError, ValueError):
    """Bundle-adjustment inputs are inconsistent (shapes, indices, non-finite values)."""


class BackendUnavailableError(VslamError, RuntimeError):
    """A back-end step that was asked for cannot run here (e.g. gtsam cannot be imported)."""


@dataclass(frozen=True, slots=True)
class LocalBAParams:
    """Settings of one bundle adjustment (robust kernel, outlier gates); ORB-SLAM3's defaults.

    ``huber_*`` are the Huber kernel widths on the whitened residual norm (sqrt of the chi-square
    thresholds); ``fixed_prior_sigma`` is the (rad, m) sigma of the priors that pin fixed
    keyframes; ``second_pass_iterations`` > 0 re-optimises without the outliers, as ORB-SLAM2
    did (5 + 10); ORB-SLAM3 runs one pass (10 iterations) and only drops the outliers.
    Measured with ``benchmarks/bench_slam.py --sync`` (deterministic): equal accuracy (KITTI
    clip keyframe APE 0.0530 m one pass vs 0.0555 m two; lemniscate 0.3 laps 0.0073 vs
    0.0072 m), local BA p95 195 → 123 ms per keyframe on KITTI. Each pass also stops when the
    error drops by less than ``relative_error_tol`` (relative) in an iteration.
    """

    second_pass_iterations: int = 0
    chi2_stereo: float = CHI2_STEREO_95
    chi2_mono: float = CHI2_MONO_95
    huber_stereo: float = math.sqrt(CHI2_STEREO_95)
    huber_mono: float = math.sqrt(CHI2_MONO_95)
    fixed_prior_sigma: float = 1e-6
    min_depth: float = 0.0
    relative_error_tol: float = 1e-4


def _as(value: object, dtype: type, shape: tuple[int, ...] | None = None) -> NDArray:
    """``value`` as a numpy array of ``dtype`` (reshaped when ``shape`` is given)."""
    arr = np.asarray(value, dtype=dtype)
    return arr.reshape(shape) if shape is not None else arr


@dataclass(frozen=True, eq=False)
class BAProblem:
    """A bundle-adjustment problem: keyframes, points and observations as copied arrays.

    ``kf_poses_cw`` (K,4,4) world -> camera with ``kf_fixed`` (K,) held; ``points_w`` (P,3);
    observation m sees point ``obs_pt[m]`` from keyframe ``obs_kf[m]`` (indices into those
    arrays) at ``obs_uvr[m] = (u_left, v, u_right)`` (``u_right < 0``: mono) in pyramid level
    ``obs_octave[m]``, weighted by ``inv_level_sigma2[level]``. ``kf_ids``, ``point_ids`` and
    ``obs_row`` name them in the map (default: 0..n-1); ``params`` are the kernel and
    outlier settings, ``iterations`` those of the first pass. Checked on construction.
    """

    kf_poses_cw: F64 = field(repr=False)
    kf_fixed: NDArray[np.bool_] = field(repr=False)
    points_w: F64 = field(repr=False)
    obs_kf: I64 = field(repr=False)
    obs_pt: I64 = field(repr=False)
    obs_uvr: F64 = field(repr=False)
    obs_octave: I64 = field(repr=False)
    inv_level_sigma2: F64 = field(repr=False)
    kf_ids: I64 = field(default=None, repr=False)  # type: ignore[assignment]
    point_ids: I64 = field(default=None, repr=False)  # type: ignore[assignment]
    obs_row: I64 = field(default=None, repr=False)  # type: ignore[assignment]
    params: LocalBAParams = field(default_factory=LocalBAParams)
    iterations: int = 10

    def __post_init__(self) -> None:
        """Coerce the arrays to their dtypes and refuse inconsistent ones."""
        set_ = object.__setattr__
        set_(self, "kf_poses_cw", _as(self.kf_poses_cw, np.float64))
        set_(self, "kf_fixed", _as(self.kf_fixed, bool))
        set_(self, "points_w", _as(self.points_w, np.float64))
        for name in ("obs_kf", "obs_pt", "obs_octave"):
            set_(self, name, _as(getattr(self, name), np.int64))
        set_(self, "obs_uvr", _as(self.obs_uvr, np.float64, (-1, 3)))
        set_(self, "inv_level_sigma2", _as(self.inv_level_sigma2, np.float64))
        for name, n in (("kf_ids", len(self.kf_poses_cw)), ("point_ids", len(self.points_w)),
                        ("obs_row", len(self.obs_kf))):
            value = getattr(self, name)
            default = np.arange(n, dtype=np.int64)
            set_(self, name, default if value is None else _as(value, np.int64))
        self._validate()

    def _validate(self) -> None:
        """Raise :class:`BundleAdjustmentError` naming the first inconsistent array."""
        k, p, m = len(self.kf_poses_cw), len(self.points_w), len(self.obs_kf)
        n_lvl = len(self.inv_level_sigma2)
        okf, opt, octv = self.obs_kf, self.obs_pt, self.obs_octave
        checks = [
            (self.kf_poses_cw.shape == (k, 4, 4) and k > 0,
             "kf_poses_cw must be (K,4,4) with K >= 1"),
            (self.kf_fixed.shape == (k,), f"kf_fixed must be ({k},) bool"),
            (self.kf_ids.shape == (k,), f"kf_ids must be ({k},)"),
            (self.points_w.ndim == 2 and self.points_w.shape[1] == 3, "points_w must be (P,3)"),
            (self.point_ids.shape == (p,), f"point_ids must be ({p},)"),
            (opt.shape == (m,) and octv.shape == (m,) and self.obs_row.shape == (m,),
             "obs_* arrays must all be (M,)"),
            (self.obs_uvr.shape == (m, 3), f"obs_uvr must be ({m},3) (u_left, v, u_right)"),
            (m == 0 or (okf.min() >= 0 and okf.max() < k), f"obs_kf must index 0..{k - 1}"),
            (m == 0 or (opt.min() >= 0 and opt.max() < p), f"obs_pt must index 0..{p - 1}"),
            (m == 0 or (octv.min() >= 0 and octv.max() < n_lvl),
             f"obs_octave must index inv_level_sigma2 (0..{n_lvl - 1})"),
            (bool(np.all(np.isfinite(self.kf_poses_cw))), "kf_poses_cw has non-finite values"),
            (bool(np.all(np.isfinite(self.points_w))), "points_w has non-finite values"),
            (bool(np.all(np.isfinite(self.obs_uvr))), "obs_uvr has non-finite values"),
            (bool(np.all(self.inv_level_sigma2 > 0)), "inv_level_sigma2 must be > 0"),
            (self.iterations >= 0, f"iterations must be >= 0, got {self.iterations}"),
        ]
        for ok, msg in checks:
            if not ok:
                raise BundleAdjustmentError(f"bundle adjustment: {msg}")

    @property
    def n_keyframes(self) -> int:
        """Keyframes in the problem."""
        return len(self.kf_ids)

    @property
    def n_obs(self) -> int:
        """Observations in the problem."""
        return len(self.obs_kf)


@dataclass(frozen=True, eq=False)
class BAResult:
    """Optimised ``T_cw`` poses (K,4,4), points (P,3), per-observation inlier mask (M,).

    ``initial_error`` / ``final_error`` are the mean chi-square (whitened squared residual) of
    the final inlier observations before and after optimisation, so they are comparable;
    ``initial_rms_px`` / ``final_rms_px`` are the same in pixels (unweighted RMS per coordinate);
    ``iterations`` LM iterations in all; ``seconds`` the solve's wall time.
    """

    kf_poses_cw: F64 = field(repr=False)
    points_w: F64 = field(repr=False)
    inlier_mask: NDArray[np.bool_] = field(repr=False)
    initial_error: float
    final_error: float
    initial_rms_px: float
    final_rms_px: float
    iterations: int
    seconds: float = 0.0

    @property
    def n_inliers(self) -> int:
        """Number of observations kept."""
        return int(self.inlier_mask.sum())


@dataclass(frozen=True, slots=True)
class BAWriteBack:
    """What :func:`write_back` did: keyframes set from the BA / moved with their parent,
    points set from the BA / moved with their reference keyframe, outlier rows dropped."""

    n_kf_optimised: int
    n_kf_propagated: int
    n_points_optimised: int
    n_points_moved: int
    n_outliers_dropped: int


# ----------------------------------------------------------------------------- building
def _problem_from_rows(
    mp: Map, kf_ids: I64, fixed: NDArray[np.bool_], pts: I64, rows: I64,
    inv_level_sigma2: F64 | None, params: LocalBAParams | None, iterations: int,
) -> BAProblem:
    """The problem of keyframes ``kf_ids`` (sorted), points ``pts`` (sorted) and live
    observation ``rows``: keypoints gathered through one concatenation of the keyframes'."""
    kfs = [mp.keyframes[int(k)] for k in kf_ids]
    kf_index = np.searchsorted(kf_ids, mp.obs_kf[rows])
    sizes = np.array([len(k.xy) for k in kfs], dtype=np.int64)
    flat = np.concatenate([[0], np.cumsum(sizes)[:-1]])[kf_index] + mp.obs_feat[rows]
    xy = np.concatenate([k.xy for k in kfs])
    ur = np.concatenate([k.u_right for k in kfs])
    octv = np.concatenate([k.octave for k in kfs]).astype(np.int64)
    sig = mp.pyramid.inv_level_sigma2 if inv_level_sigma2 is None else inv_level_sigma2
    return BAProblem(
        kf_ids=kf_ids,
        kf_poses_cw=np.stack([k.T_cw for k in kfs]).astype(np.float64),
        kf_fixed=fixed,
        point_ids=pts.astype(np.int64),
        points_w=mp.pos[pts].astype(np.float64),
        obs_kf=kf_index.astype(np.int64),
        obs_pt=np.searchsorted(pts, mp.obs_pt[rows]).astype(np.int64),
        obs_uvr=np.column_stack([xy[flat], ur[flat]]).astype(np.float64),
        obs_octave=octv[flat],
        obs_row=rows.astype(np.int64),
        inv_level_sigma2=np.asarray(sig, dtype=np.float64).copy(),
        params=params or LocalBAParams(),
        iterations=iterations,
    )


def window_problem(
    mp: Map,
    kf_id: int,
    n_covisible: int = 10,
    *,
    inv_level_sigma2: F64 | None = None,
    params: LocalBAParams | None = None,
    iterations: int = 10,
) -> BAProblem | None:
    """ORB-SLAM's local window: keyframe ``kf_id``, its best covisible keyframes and their
    points; other keyframes observing those points are held fixed (and the oldest local one
    when nothing else is). None when there is nothing to optimise."""
    local = [kf_id, *mp.covisible(kf_id, n_covisible)]
    local_set = set(local)
    alive_rows = mp.live_rows()
    ok_kf = np.isin(mp.obs_kf[alive_rows], np.array(local))
    pts = np.unique(mp.obs_pt[alive_rows[ok_kf]])
    pts = pts[mp.alive[pts]]
    if pts.size == 0:
        return None
    rows = alive_rows[mp.point_mask(pts)[mp.obs_pt[alive_rows]]]
    kfs_all = np.unique(mp.obs_kf[rows])
    kfs_all = np.array([k for k in kfs_all if int(k) in mp.keyframes], dtype=np.int64)
    rows = rows[np.isin(mp.obs_kf[rows], kfs_all)]
    fixed = np.array([int(k) not in local_set for k in kfs_all], dtype=bool)
    if fixed.all():
        return None
    if not fixed.any():
        fixed[int(np.argmin(kfs_all))] = True  # hold the gauge when nothing else does
    return _problem_from_rows(mp, kfs_all, fixed, pts, rows, inv_level_sigma2, params, iterations)


def map_problem(
    mp: Map,
    *,
    inv_level_sigma2: F64 | None = None,
    params: LocalBAParams | None = None,
    iterations: int = 10,
) -> BAProblem:
    """Every keyframe, live point and live observation of ``mp`` (a global BA after a loop);
    the map's root keyframe (else the oldest) is held fixed."""
    ids = np.array(sorted(mp.keyframes), dtype=np.int64)
    if ids.size == 0:
        raise BundleAdjustmentError("global BA: the map has no keyframes")
    rows = mp.live_rows()
    rows = rows[mp.alive[mp.obs_pt[rows]] & np.isin(mp.obs_kf[rows], ids)]
    pts = np.unique(mp.obs_pt[rows])
    fixed = np.zeros(len(ids), dtype=bool)
    root = mp.root if mp.root is not None and mp.root in mp.keyframes else int(ids[0])
    fixed[int(np.searchsorted(ids, root))] = True
    return _problem_from_rows(mp, ids, fixed, pts, rows, inv_level_sigma2, params, iterations)


# ----------------------------------------------------------------------------- writing back
def apply_keyframe_correction(
    mp: Map, new_cw: dict[int, F64], keep_points: NDArray[np.bool_] | None = None
) -> tuple[int, int]:
    """Set the corrected ``T_cw`` of keyframes (``new_cw``, id -> pose) in the live map and
    carry the correction to everything else: keyframes not in ``new_cw`` (created or not
    optimised meanwhile) keep their pose relative to their spanning-tree parent, walked from
    the corrected ones, and live points move rigidly with their reference keyframe, except
    those marked in ``keep_points`` (a mask over point ids, already set). Shared by the
    global-BA write-back and the loop correction; returns (#keyframes propagated, #points moved).
    """
    old_cw = {k: kf.T_cw.copy() for k, kf in mp.keyframes.items()}
    new_cw = {k: T for k, T in new_cw.items() if k in mp.keyframes}
    n_given = len(new_cw)
    # Propagate through the spanning tree: T_child' = (T_child T_parent^-1) T_parent'.
    pending = deque(sorted(k for k in mp.keyframes if k not in new_cw))
    stalled = 0
    while pending and stalled <= len(pending):
        k = pending.popleft()
        par = mp.parent.get(k)
        if par is not None and par in new_cw:
            new_cw[k] = orthonormalize(old_cw[k] @ invert(old_cw[par]) @ new_cw[par])
            stalled = 0
        else:
            pending.append(k)
            stalled += 1
    for k, T in new_cw.items():
        mp.keyframes[k].T_cw = T
    live = mp.point_ids()
    rest = live if keep_points is None else live[~keep_points[live]]
    ref = mp.ref_kf[rest]
    movable = np.isin(ref, np.fromiter(new_cw, np.int64, len(new_cw)))
    rest, ref = rest[movable], ref[movable]
    if rest.size:
        ref_u, inv = np.unique(ref, return_inverse=True)
        old = np.stack([old_cw[int(r)] for r in ref_u])
        new = invert(np.stack([new_cw[int(r)] for r in ref_u]))
        corr = new @ old  # T_wc' T_cw: old world -> corrected world
        p = mp.pos[rest]
        mp.pos[rest] = np.einsum("nij,nj->ni", corr[inv, :3, :3], p) + corr[inv, :3, 3]
    return len(new_cw) - n_given, int(rest.size)


def _same_rows(mp: Map, problem: BAProblem, sel: NDArray[np.bool_]) -> I64:
    """The map rows of the problem's observations ``sel`` that still mean the same
    observation (the table may have been compacted, or a point fused, meanwhile)."""
    rows = problem.obs_row[sel]
    in_table = rows < mp.n_obs_rows
    r = np.where(in_table, rows, 0)
    same = (
        in_table
        & mp.obs_alive[r]
        & (mp.obs_kf[r] == problem.kf_ids[problem.obs_kf[sel]])
        & (mp.obs_pt[r] == problem.point_ids[problem.obs_pt[sel]])
    )
    return rows[same]


def write_back(
    mp: Map, problem: BAProblem, result: BAResult, *, propagate: bool = False
) -> BAWriteBack:
    """Write a solved problem into the live map: keyframes still in the map take their
    optimised pose, points still alive their position, and outlier observations are dropped
    where the row still means the same one.

    ``propagate=False`` (local BA) writes only the non-fixed keyframes. ``propagate=True``
    (global BA, which may finish many keyframes later) orthonormalises every pose, moves
    keyframes created meanwhile with their spanning-tree parent and other live points with
    their reference keyframe (:func:`apply_keyframe_correction`).
    """
    new_cw: dict[int, F64] = {}
    for k_i, (k, T) in enumerate(zip(problem.kf_ids.tolist(), result.kf_poses_cw, strict=True)):
        if k not in mp.keyframes or not np.all(np.isfinite(T)):
            continue
        if propagate:
            new_cw[k] = orthonormalize(T)
        elif not problem.kf_fixed[k_i]:
            new_cw[k] = np.array(T)
    # points culled or fused away while the problem was solved stay dead
    ok = mp.alive[problem.point_ids] & np.all(np.isfinite(result.points_w), axis=1)
    mp.pos[problem.point_ids[ok]] = result.points_w[ok]
    n_prop = n_moved = 0
    if propagate:
        in_problem = np.zeros(len(mp.alive), dtype=bool)
        in_problem[problem.point_ids[ok]] = True
        n_prop, n_moved = apply_keyframe_correction(mp, new_cw, in_problem)
    else:
        for k, T in new_cw.items():
            mp.keyframes[k].T_cw = T
    out_rows = _same_rows(mp, problem, ~result.inlier_mask)
    mp.erase_observations(out_rows)
    return BAWriteBack(len(new_cw), n_prop, int(ok.sum()), n_moved, int(out_rows.size))
