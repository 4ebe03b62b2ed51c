"""New map points by triangulating unmatched features between a keyframe and its neighbours.

ORB-SLAM's CreateNewMapPoints, vectorised: features of the new keyframe that have no map point
are matched to unmatched features of each covisible neighbour by descriptor (TH_LOW, ratio 0.6,
rotation-consistency) under the epipolar constraint (distance² < 3.84 σ²), triangulated
linearly, and kept when in front of both cameras, with enough parallax, a χ² reprojection error
below 5.991 (mono) / 7.815 (stereo) in both views and scale-consistent octaves.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from vslam.arrays import F64, I64
from vslam.camera import StereoCamera
from vslam.slam.backend.map import KeyFrame, Map
from vslam.slam.constants import CHI2_1DOF_95, CHI2_MONO_95, CHI2_STEREO_95_FUSE
from vslam.slam.frontend.descriptors import hamming_pairs
from vslam.slam.frontend.frame import Pyramid
from vslam.slam.frontend.matching import TH_LOW, orientation_consistent

__all__ = ["commit_pair", "triangulate_new_points", "triangulate_pair"]


#: Rays of a new point must be less parallel than this cosine (ORB-SLAM: 0.9998, ~1.1°).
_MAX_PARALLAX_COS = 0.9998


def _epipolar_pairs(l2: NDArray[np.float32], x2: F64, lim: F64) -> tuple[I64, I64]:
    """(row, column) of every feature pair whose point x2[col] lies within lim[col] pixels of
    the epipolar line l2[row] (unit normal): one (N,3)@(3,M) product with the columns
    pre-scaled by 1/lim, so the test is |l·x| < 1 (a BLAS call, not N×M broadcasts)."""
    inv = (1.0 / lim).astype(np.float32)
    xs = np.empty((3, x2.shape[0]), dtype=np.float32)
    xs[0] = x2[:, 0] * inv
    xs[1] = x2[:, 1] * inv
    xs[2] = inv
    num = l2 @ xs
    np.abs(num, out=num)
    flat = np.flatnonzero(num < 1.0)  # row-major: sorted by row, then column
    rows, cols = np.divmod(flat, x2.shape[0])
    return rows, cols


def _best_two_ratio(
    rows: I64, cols: I64, dist: NDArray[np.int32], ratio: float = 0.6
) -> tuple[I64, I64, NDArray[np.float64]]:
    """Per row, the nearest allowed column if it passes the ratio test against the second
    nearest (absent second = always passes), as a masked 2-NN matcher does; (ia, ib, dist).

    ``rows`` must be sorted (as :func:`_epipolar_pairs` returns them): two segmented minima
    (``reduceat``) replace a sort; ties for the best take the lowest column."""
    if rows.size == 0:
        z = np.zeros(0, np.int64)
        return z, z, np.zeros(0)
    d = dist.astype(np.float64)
    new_row = np.r_[True, rows[1:] != rows[:-1]]
    starts = np.flatnonzero(new_row)
    group = np.cumsum(new_row) - 1
    d1 = np.minimum.reduceat(d, starts)
    at_min = np.flatnonzero(d == d1[group])
    first_min = at_min[np.r_[True, group[at_min[1:]] != group[at_min[:-1]]]]
    d[first_min] = 1e9  # the rest of each group: the second nearest (1e9 if none)
    d2 = np.minimum.reduceat(d, starts)
    keep = d1 < ratio * d2
    sel = first_min[keep]
    return rows[sel], cols[sel], d1[keep]


def _fundamental(kf1: KeyFrame, kf2: KeyFrame, K: F64) -> F64:
    """F12 with x1ᵀ F12 x2 = 0 for pixel coordinates of kf1 (x1) and kf2 (x2)."""
    T12 = kf1.T_cw @ np.linalg.inv(kf2.T_cw)
    R, t = T12[:3, :3], T12[:3, 3]
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    Kinv = np.linalg.inv(K)
    return Kinv.T @ tx @ R @ Kinv


def _triangulate(P1: F64, P2: F64, x1: F64, x2: F64) -> F64:
    """Linear (DLT) triangulation of (N,2) pixel pairs with 3×4 projection matrices."""
    A = np.empty((x1.shape[0], 4, 4))
    A[:, 0] = x1[:, 0, None] * P1[2] - P1[0]
    A[:, 1] = x1[:, 1, None] * P1[2] - P1[1]
    A[:, 2] = x2[:, 0, None] * P2[2] - P2[0]
    A[:, 3] = x2[:, 1, None] * P2[2] - P2[1]
    _, _, vt = np.linalg.svd(A)
    X = vt[:, -1, :]
    w = X[:, 3:4]
    with np.errstate(divide="ignore", invalid="ignore"):
        return X[:, :3] / w


def _chi2(kf: KeyFrame, feat: I64, Xw: F64, cam: StereoCamera, inv_s2: F64) -> F64:
    """Reprojection χ² of points in ``kf`` over ORB-SLAM's bound (< 1 passes; inf behind)."""
    pc = Xw @ kf.T_cw[:3, :3].T + kf.T_cw[:3, 3]
    z = np.where(pc[:, 2] > 1e-6, pc[:, 2], np.nan)
    u = cam.fx * pc[:, 0] / z + cam.cx
    v = cam.fy * pc[:, 1] / z + cam.cy
    e = (u - kf.xy[feat, 0]) ** 2 + (v - kf.xy[feat, 1]) ** 2
    ur_obs = kf.u_right[feat]
    ur = u - cam.bf / z
    e = e + np.where(ur_obs >= 0, (ur - ur_obs) ** 2, 0.0)
    chi2 = e * inv_s2[kf.octave[feat]]
    thr = np.where(ur_obs >= 0, CHI2_STEREO_95_FUSE, CHI2_MONO_95)
    return np.where(np.isfinite(chi2), chi2 / thr, np.inf)


def _epipolar_matches(
    pyr: Pyramid, kf: KeyFrame, kf2: KeyFrame, camera: StereoCamera
) -> tuple[I64, I64]:
    """Free features of ``kf`` and ``kf2`` matched under the epipolar constraint (away from
    the epipole): descriptor ≤ TH_LOW, ratio 0.6, one-to-one, rotation-consistent."""
    K = camera.K
    u1 = np.flatnonzero(kf.point_ids < 0)
    u2 = np.flatnonzero(kf2.point_ids < 0)
    none = (np.zeros(0, np.int64), np.zeros(0, np.int64))
    if u1.size == 0 or u2.size == 0:
        return none
    F = _fundamental(kf, kf2, K)
    # epipolar line in image 2 of each x1: l2 = F^T x1
    x1h = np.column_stack([kf.xy[u1], np.ones(u1.size)]).astype(np.float32)
    l2 = x1h @ F.astype(np.float32)  # (N,3) epipolar lines in image 2
    l2 /= np.sqrt(l2[:, 0:1] ** 2 + l2[:, 1:2] ** 2) + np.float32(1e-12)
    # the epipole region (points too close to the other camera centre) is excluded
    ep = K @ (kf2.T_cw[:3, :3] @ kf.center + kf2.T_cw[:3, 3])
    if ep[2] > 1e-9:
        e_uv = ep[:2] / ep[2]
        near = np.sum((kf2.xy[u2] - e_uv) ** 2, axis=1) < 100 * pyr.scale_factors[kf2.octave[u2]]
        u2 = u2[~near]
        if u2.size == 0:
            return none
    lim = np.sqrt(CHI2_1DOF_95 * pyr.level_sigma2[kf2.octave[u2]])
    rows, cols = _epipolar_pairs(l2, kf2.xy[u2], lim)
    if rows.size == 0:
        return none
    dist = hamming_pairs(kf.descriptors[u1[rows]], kf2.descriptors[u2[cols]])
    i1, i2, d1 = _best_two_ratio(rows, cols, dist)
    good = d1 <= TH_LOW
    i1, i2, d1 = i1[good], i2[good], d1[good]
    if i1.size == 0:
        return none
    # one-to-one: keep the best per feature in kf2
    o = np.lexsort((d1, i2))
    i1, i2 = i1[o], i2[o]
    first = np.ones(i2.size, bool)
    first[1:] = i2[1:] != i2[:-1]
    f1, f2 = u1[i1[first]], u2[i2[first]]
    keep = orientation_consistent(kf.angle[f1], kf2.angle[f2])
    return f1[keep], f2[keep]


def _points_with_parallax(
    kf: KeyFrame, kf2: KeyFrame, f1: I64, f2: I64, camera: StereoCamera
) -> tuple[I64, I64, F64]:
    """Matches triangulated (DLT) where the rays have enough parallax, or placed at ``kf``'s
    stereo depth where stereo gives more parallax (as ORB-SLAM); (f1, f2, world points)."""
    K = camera.K
    c1, c2 = kf.center, kf2.center
    X = _triangulate(K @ kf.T_cw[:3], K @ kf2.T_cw[:3], kf.xy[f1], kf2.xy[f2])
    finite = np.all(np.isfinite(X), axis=1)
    r1 = X - c1
    r2 = X - c2
    n1 = np.linalg.norm(r1, axis=1)
    n2 = np.linalg.norm(r2, axis=1)
    cos_par = np.einsum("ij,ij->i", r1, r2) / np.maximum(n1 * n2, 1e-12)
    valid = finite & (cos_par < _MAX_PARALLAX_COS) & (cos_par > 0)
    has_st = kf.depth[f1] > 0
    if has_st.any():
        st_cos = np.cos(2 * np.arctan2(camera.baseline / 2, np.maximum(kf.depth[f1], 1e-6)))
        use_st = has_st & (st_cos < cos_par)
        if use_st.any():
            xc = camera.backproject(kf.xy[f1[use_st]], kf.depth[f1[use_st]])
            X[use_st] = (xc - kf.T_cw[:3, 3]) @ kf.T_cw[:3, :3]
            valid[use_st] = True
    return f1[valid], f2[valid], X[valid]


def _consistent(
    pyr: Pyramid, kf: KeyFrame, kf2: KeyFrame, f1: I64, f2: I64, X: F64, camera: StereoCamera
) -> NDArray[np.bool_]:
    """Points that reproject within the χ² bound in both views at scale-consistent octaves."""
    s = pyr.scale_factors
    ok = (_chi2(kf, f1, X, camera, pyr.inv_level_sigma2) < 1.0) & (
        _chi2(kf2, f2, X, camera, pyr.inv_level_sigma2) < 1.0
    )
    d_1 = np.linalg.norm(X - kf.center, axis=1)
    d_2 = np.linalg.norm(X - kf2.center, axis=1)
    ratio_dist = d_2 / np.maximum(d_1, 1e-9)
    ratio_oct = s[kf.octave[f1]] / s[kf2.octave[f2]]
    return ok & (ratio_dist * 1.5 > ratio_oct) & (ratio_dist < ratio_oct * 1.5)


def triangulate_pair(
    pyr: Pyramid, kf: KeyFrame, kf2: KeyFrame, camera: StereoCamera
) -> tuple[I64, I64, F64]:
    """Candidate new points between two keyframes: (features of ``kf`` (N,), features of
    ``kf2`` (N,), world points (N,3)). Reads only the two keyframes (no map state), so local
    mapping runs it outside the map lock and commits with :func:`commit_pair`."""
    empty = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3)))
    if np.linalg.norm(kf2.center - kf.center) < camera.baseline:
        return empty
    f1, f2 = _epipolar_matches(pyr, kf, kf2, camera)
    if f1.size == 0:
        return empty
    f1, f2, X = _points_with_parallax(kf, kf2, f1, f2, camera)
    if f1.size == 0:
        return empty
    ok = _consistent(pyr, kf, kf2, f1, f2, X, camera)
    return f1[ok], f2[ok], X[ok]


def commit_pair(mp: Map, kf: KeyFrame, kf2: KeyFrame, f1: I64, f2: I64, X: F64) -> int:
    """Create the points of :func:`triangulate_pair` whose features are still free in both
    keyframes (something may have matched them meanwhile); #created."""
    if f1.size == 0 or kf.bad or kf2.bad:
        return 0
    ok = (kf.point_ids[f1] < 0) & (kf2.point_ids[f2] < 0)
    f1, f2, X = f1[ok], f2[ok], X[ok]
    if f1.size == 0:
        return 0
    ids = mp.create_points(kf, f1, X)
    mp.add_observations(kf2, f2, ids)
    return int(ids.size)


def triangulate_new_points(
    mp: Map,
    kf: KeyFrame,
    camera: StereoCamera,
    n_neighbours: int = 10,
    neighbours: list[int] | None = None,
) -> int:
    """Create map points from ``kf``'s unmatched features and its best neighbours'; count.

    ``neighbours`` (keyframe ids) replaces the ``n_neighbours`` best covisible keyframes.
    """
    created = 0
    nbs = mp.covisible(kf.id, n_neighbours) if neighbours is None else neighbours
    for nid in nbs:
        kf2 = mp.keyframes.get(nid)
        if kf2 is None:
            continue
        f1, f2, X = triangulate_pair(mp.pyramid, kf, kf2, camera)
        created += commit_pair(mp, kf, kf2, f1, f2, X)
    return created
