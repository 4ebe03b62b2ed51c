"""Compiled (numba) kernels of tracking: motion-only BA, the search by projection and the SAD
refinement of stereo matching.

Each is a loop over a few hundred to a few thousand small items (observations, projected
points) that numpy spreads over hundreds of tiny array operations and Python lists per call;
compiled, one call does the whole job with the GIL released, so the mapper thread runs
meanwhile. ``cache=True`` keeps the machine code next to this file; the module (and numba) is
imported on first use only. Results equal the numpy code they replaced: the search bit for
bit, the pose to 1e-9 with the same inliers
(``tests/slam/frontend/test_matching_recorded.py``).
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray

__all__ = [
    "pose_cost",
    "pose_levenberg_marquardt",
    "pose_normal_equations",
    "pose_residuals",
    "projection_best_matches",
    "sad_curves",
    "stereo_best_hamming",
    "warm",
]


# --- motion-only BA (tracking's pose optimisation) -------------------------------------------


@numba.njit(cache=True, nogil=True)
def pose_residuals(
    T: NDArray[np.float64], pw: NDArray[np.float64], obs: NDArray[np.float64],
    stereo: NDArray[np.bool_], cam: NDArray[np.float64],
    e: NDArray[np.float64], pc: NDArray[np.float64], front: NDArray[np.bool_],
) -> None:
    """Fill e = obs − proj (third entry 0 for mono), camera points pc and the z > 0 mask."""
    fx, fy, cx, cy, bf = cam[0], cam[1], cam[2], cam[3], cam[4]
    for i in range(pw.shape[0]):
        for r in range(3):
            pc[i, r] = T[r, 0] * pw[i, 0] + T[r, 1] * pw[i, 1] + T[r, 2] * pw[i, 2] + T[r, 3]
        z = pc[i, 2]
        front[i] = z > 1e-6
        inv_z = 1.0 / z if front[i] else 1.0
        u = fx * pc[i, 0] * inv_z + cx
        e[i, 0] = obs[i, 0] - u
        e[i, 1] = obs[i, 1] - (fy * pc[i, 1] * inv_z + cy)
        e[i, 2] = obs[i, 2] - (u - bf * inv_z) if stereo[i] else 0.0


@numba.njit(cache=True, nogil=True)
def pose_cost(
    e: NDArray[np.float64], front: NDArray[np.bool_], info: NDArray[np.float64],
    active: NDArray[np.bool_], delta: NDArray[np.float64], robust: bool,
) -> float:
    """Huber (``robust``) or plain cost of the active points, +1e6 per one behind the camera."""
    cost = 0.0
    behind = 0
    for i in range(e.shape[0]):
        if not active[i]:
            continue
        if not front[i]:
            behind += 1
            continue
        chi2 = info[i] * (e[i, 0] * e[i, 0] + e[i, 1] * e[i, 1] + e[i, 2] * e[i, 2])
        if robust:
            r = np.sqrt(chi2)
            d = delta[i]
            cost += chi2 if r <= d else 2.0 * d * r - d * d
        else:
            cost += chi2
    return cost + 1e6 * behind


@numba.njit(cache=True, nogil=True)
def pose_normal_equations(
    e: NDArray[np.float64], pc: NDArray[np.float64], front: NDArray[np.bool_],
    stereo: NDArray[np.bool_], info: NDArray[np.float64], active: NDArray[np.bool_],
    delta: NDArray[np.float64], robust: bool, cam: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """H = Σ w JᵀJ and b = Σ w Jᵀe over active points in front (left perturbation (ρ, φ))."""
    fx, fy, bf = cam[0], cam[1], cam[4]
    H = np.zeros((6, 6))
    b = np.zeros(6)
    J = np.zeros((3, 6))
    for i in range(e.shape[0]):
        if not (active[i] and front[i]):
            continue
        chi2 = info[i] * (e[i, 0] * e[i, 0] + e[i, 1] * e[i, 1] + e[i, 2] * e[i, 2])
        w = 1.0
        if robust:
            r = np.sqrt(chi2)
            if r > delta[i]:
                w = delta[i] / max(r, 1e-12)
        sw = np.sqrt(w * info[i])
        x, y = pc[i, 0], pc[i, 1]
        iz = 1.0 / pc[i, 2]
        xz, yz = x * iz, y * iz
        J[0, 0], J[0, 1], J[0, 2] = fx * iz, 0.0, -fx * iz * xz
        J[0, 3], J[0, 4], J[0, 5] = -fx * xz * yz, fx * (1.0 + xz * xz), -fx * yz
        J[1, 0], J[1, 1], J[1, 2] = 0.0, fy * iz, -fy * iz * yz
        J[1, 3], J[1, 4], J[1, 5] = -fy * (1.0 + yz * yz), fy * xz * yz, fy * xz
        rows = 2
        if stereo[i]:
            bz2 = bf * iz * iz
            for k in range(6):
                J[2, k] = J[0, k]
            J[2, 2] += bz2
            J[2, 3] += bz2 * y
            J[2, 4] -= bz2 * x
            rows = 3
        for r3 in range(rows):
            for k in range(6):
                a_k = J[r3, k] * sw
                b[k] += a_k * (e[i, r3] * sw)
                for m in range(k, 6):
                    H[k, m] += a_k * (J[r3, m] * sw)
    for k in range(6):
        for m in range(k):
            H[k, m] = H[m, k]
    return H, b


@numba.njit(cache=True, nogil=True)
def _se3_exp(xi: NDArray[np.float64]) -> NDArray[np.float64]:
    """Tangent vector (ρ, φ) to a (4,4) pose: Rodrigues and the left Jacobian, exact near 0."""
    K = np.zeros((3, 3))
    K[0, 1], K[0, 2], K[1, 0] = -xi[5], xi[4], xi[5]
    K[1, 2], K[2, 0], K[2, 1] = -xi[3], -xi[4], xi[3]
    K2 = K @ K
    theta = np.sqrt(xi[3] * xi[3] + xi[4] * xi[4] + xi[5] * xi[5])
    if theta < 1e-8:
        a, b, c = 1.0, 0.5, 1.0 / 6.0
    else:
        a = np.sin(theta) / theta
        b = (1.0 - np.cos(theta)) / theta**2
        c = (theta - np.sin(theta)) / theta**3
    T = np.eye(4)
    V = np.eye(3) + b * K + c * K2
    T[:3, :3] = np.eye(3) + a * K + b * K2
    for r in range(3):
        T[r, 3] = V[r, 0] * xi[0] + V[r, 1] * xi[1] + V[r, 2] * xi[2]
    return T


@numba.njit(cache=True, nogil=True)
def _orthonormalize(T: NDArray[np.float64]) -> NDArray[np.float64]:
    """The pose with its rotation block projected onto SO(3) (SVD, reflection removed)."""
    u, _, vt = np.linalg.svd(np.ascontiguousarray(T[:3, :3]))
    R = u @ vt
    if np.linalg.det(R) < 0:
        u[:, 2] *= -1.0
        R = u @ vt
    out = T.copy()
    out[:3, :3] = R
    out[3, 0], out[3, 1], out[3, 2], out[3, 3] = 0.0, 0.0, 0.0, 1.0
    return out


@numba.njit(cache=True, nogil=True)
def pose_levenberg_marquardt(
    T0: NDArray[np.float64], pw: NDArray[np.float64], obs: NDArray[np.float64],
    info: NDArray[np.float64], stereo: NDArray[np.bool_], thr: NDArray[np.float64],
    cam: NDArray[np.float64], rounds: int, iterations: int,
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """ORB-SLAM's PoseOptimization: ``rounds`` × ≤ ``iterations`` damped Gauss–Newton steps,
    the χ² inlier re-classification after each round, Huber only in the first two.

    ``cam`` is (fx, fy, cx, cy, bf); returns the (not yet re-orthonormalised) pose and inliers.
    """
    m = pw.shape[0]
    delta = np.sqrt(thr)
    inlier = np.ones(m, dtype=np.bool_)
    e, pc, front = np.empty((m, 3)), np.empty((m, 3)), np.empty(m, dtype=np.bool_)
    e_new, pc_new, front_new = np.empty((m, 3)), np.empty((m, 3)), np.empty(m, dtype=np.bool_)
    T = T0.copy()
    pose_residuals(T, pw, obs, stereo, cam, e, pc, front)
    for rnd in range(rounds):
        robust = rnd < 2
        lam = 1e-4
        cost = pose_cost(e, front, info, inlier, delta, robust)
        for _ in range(iterations):
            H, b = pose_normal_equations(e, pc, front, stereo, info, inlier, delta, robust, cam)
            improved = False
            small = False
            for _try in range(6):
                Hd = H.copy()
                for k in range(6):
                    Hd[k, k] = H[k, k] + lam * (H[k, k] + 1e-9)
                if not np.all(np.isfinite(Hd)) or abs(np.linalg.det(Hd)) == 0.0:
                    lam *= 10.0
                    continue
                step = np.linalg.solve(Hd, b)
                T_new = _orthonormalize(_se3_exp(step) @ T)
                pose_residuals(T_new, pw, obs, stereo, cam, e_new, pc_new, front_new)
                new_cost = pose_cost(e_new, front_new, info, inlier, delta, robust)
                if new_cost <= cost:
                    T, cost = T_new, new_cost
                    e, e_new, pc, pc_new = e_new, e, pc_new, pc
                    front, front_new = front_new, front
                    lam = max(lam * 0.1, 1e-7)
                    improved = True
                    small = np.abs(step).max() < 1e-7
                    break
                lam *= 10.0
            if not improved or small:
                break
        n_in = 0
        for i in range(m):
            chi2 = info[i] * (e[i, 0] * e[i, 0] + e[i, 1] * e[i, 1] + e[i, 2] * e[i, 2])
            inlier[i] = front[i] and chi2 <= thr[i]
            n_in += inlier[i]
        if n_in < 10:
            break
    return T, inlier


# --- search by projection (tracking's and fusion's descriptor search in a radius) -----------

_M1 = np.uint64(0x5555555555555555)
_M2 = np.uint64(0x3333333333333333)
_M4 = np.uint64(0x0F0F0F0F0F0F0F0F)
_H01 = np.uint64(0x0101010101010101)


@numba.njit(cache=True, nogil=True)
def _hamming_words(a: NDArray[np.uint64], b: NDArray[np.uint64]) -> int:
    """Hamming distance of two descriptors viewed as four uint64 words (SWAR popcount)."""
    n = 0
    for k in range(4):
        x = a[k] ^ b[k]
        x = x - ((x >> np.uint64(1)) & _M1)
        x = (x & _M2) + ((x >> np.uint64(2)) & _M2)
        x = (x + (x >> np.uint64(4))) & _M4
        n += int((x * _H01) >> np.uint64(56))
    return n


@numba.njit(cache=True, nogil=True)
def _feature_grid(
    xy: NDArray[np.float64], cell: float
) -> tuple[NDArray[np.int64], NDArray[np.int64], float, float, int, int]:
    """Features bucketed by a ``cell``-px grid: (start offsets, order, x0, y0, width, height)."""
    n = xy.shape[0]
    x0, y0 = xy[:, 0].min(), xy[:, 1].min()
    gw = int((xy[:, 0].max() - x0) // cell) + 1
    gh = int((xy[:, 1].max() - y0) // cell) + 1
    cid = np.empty(n, dtype=np.int64)
    start = np.zeros(gw * gh + 1, dtype=np.int64)
    for i in range(n):
        cid[i] = int((xy[i, 1] - y0) // cell) * gw + int((xy[i, 0] - x0) // cell)
        start[cid[i] + 1] += 1
    for c in range(gw * gh):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    order = np.empty(n, dtype=np.int64)
    for i in range(n):
        order[fill[cid[i]]] = i
        fill[cid[i]] += 1
    return start, order, x0, y0, gw, gh


@numba.njit(cache=True, nogil=True)
def projection_best_matches(
    feat_xy: NDArray[np.float64], feat_octave: NDArray[np.int32], feat_desc: NDArray[np.uint64],
    feat_ok: NDArray[np.bool_], feat_ur: NDArray[np.float64], rank: NDArray[np.int64],
    uv: NDArray[np.float64], radius: NDArray[np.float64], desc: NDArray[np.uint64],
    lo: NDArray[np.int64], hi: NDArray[np.int64], ur: NDArray[np.float64], use_right: bool,
    th: int, ratio: float, ratio_any_level: bool,
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """Per point, the best feature within its radius (ties: lowest ``rank``) passing the octave,
    free and right-coordinate tests, ``th`` and the ratio test (``ratio`` < 0: none) against
    the runner-up; then one point per feature (smallest distance, then lowest point index).
    Returns (point, feature, distance) sorted by feature.
    """
    n = feat_xy.shape[0]
    start, order, x0, y0, gw, gh = _feature_grid(feat_xy, 16.0)
    best_d = np.full(n, 1 << 30, dtype=np.int64)
    best_p = np.full(n, -1, dtype=np.int64)
    for p in range(uv.shape[0]):
        u, v, r = uv[p, 0], uv[p, 1], radius[p]
        cx0 = max(int(np.floor((u - r - x0) / 16.0)), 0)
        cx1 = min(int(np.floor((u + r - x0) / 16.0)), gw - 1)
        cy0 = max(int(np.floor((v - r - y0) / 16.0)), 0)
        cy1 = min(int(np.floor((v + r - y0) / 16.0)), gh - 1)
        d1, f1, d2, f2 = 1 << 30, -1, 1 << 30, -1
        for cy in range(cy0, cy1 + 1):
            for cx in range(cx0, cx1 + 1):
                c = cy * gw + cx
                for j in range(start[c], start[c + 1]):
                    f = order[j]
                    dx, dy = feat_xy[f, 0] - u, feat_xy[f, 1] - v
                    if dx * dx + dy * dy > r * r or not feat_ok[f]:
                        continue
                    if feat_octave[f] < lo[p] or feat_octave[f] > hi[p]:
                        continue
                    if use_right and feat_ur[f] >= 0 and not abs(ur[p] - feat_ur[f]) <= r:
                        continue
                    d = _hamming_words(desc[p], feat_desc[f])
                    if d < d1 or (d == d1 and rank[f] < rank[f1]):
                        d2, f2, d1, f1 = d1, f1, d, f
                    elif d < d2 or (d == d2 and rank[f] < rank[f2]):
                        d2, f2 = d, f
        if f1 < 0 or d1 > th:
            continue
        same_level = ratio_any_level or feat_octave[f2] == feat_octave[f1]
        if ratio >= 0 and f2 >= 0 and same_level and d1 > ratio * d2:
            continue
        if d1 < best_d[f1]:
            best_d[f1], best_p[f1] = d1, p
    k = 0
    for f in range(n):
        k += best_p[f] >= 0
    pi, fi, dd = np.empty(k, np.int64), np.empty(k, np.int64), np.empty(k, np.int64)
    k = 0
    for f in range(n):
        if best_p[f] >= 0:
            pi[k], fi[k], dd[k] = best_p[f], f, best_d[f]
            k += 1
    return pi, fi, dd


@numba.njit(cache=True, nogil=True)
def stereo_best_hamming(
    first: NDArray[np.int64], last: NDArray[np.int64], entry_right: NDArray[np.int64],
    desc_l: NDArray[np.uint64], desc_r: NDArray[np.uint64],
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Per left keypoint ``i``, the smallest Hamming distance to the right keypoints
    ``entry_right[first[s]:last[s]]`` of its slots ``s = 3i..3i+2`` and, among equal
    distances, the smallest right index: (distance, right index; -1 without candidates)."""
    n_l = desc_l.shape[0]
    dist = np.full(n_l, 1 << 30, dtype=np.int64)
    best = np.full(n_l, -1, dtype=np.int64)
    for i in range(n_l):
        for s in range(3 * i, 3 * i + 3):
            for pos in range(first[s], last[s]):
                r = entry_right[pos]
                d = _hamming_words(desc_l[i], desc_r[r])
                if d < dist[i] or (d == dist[i] and r < best[i]):
                    dist[i] = d
                    best[i] = r
    return dist, best


# --- stereo matching's SAD refinement ---------------------------------------------------------


@numba.njit(cache=True, nogil=True)
def sad_curves(
    flat_l: NDArray[np.uint8], flat_r: NDArray[np.uint8], at_l: NDArray[np.int64],
    at_r: NDArray[np.int64], cols_l: NDArray[np.int64], cols_r: NDArray[np.int64], w: int,
    big_l: int,
) -> NDArray[np.int64]:
    """SAD of the (2w+1)² windows, each minus its centre pixel, at the shifts −L..L: (k, 2L+1).

    Match ``i``'s left window is centred on ``flat_l[at_l[i]]`` (rows ``cols_l[i]`` apart), its
    right window of shift ``s`` on ``flat_r[at_r[i] + s]``: integer sums, the values of the
    numpy gather-and-shift form they replaced, without its (k, 2w+1, 2w+2L+1) temporaries.
    """
    k = at_l.shape[0]
    n_shift = 2 * big_l + 1
    side = 2 * w + 1
    sad = np.zeros((k, n_shift), dtype=np.int64)
    win = np.empty((side, side), dtype=np.int32)  # left window minus its centre
    for i in range(k):
        cl, cr = cols_l[i], cols_r[i]
        lc = np.int32(flat_l[at_l[i]])
        for dy in range(side):
            lrow = at_l[i] + (dy - w) * cl - w
            for dx in range(side):
                win[dy, dx] = np.int32(flat_l[lrow + dx]) - lc
        for sh in range(n_shift):
            rpos = at_r[i] + sh - big_l
            rc = np.int32(flat_r[rpos])
            acc = np.int64(0)
            for dy in range(side):
                rrow = rpos + (dy - w) * cr - w
                for dx in range(side):
                    acc += abs(win[dy, dx] - (np.int32(flat_r[rrow + dx]) - rc))
            sad[i, sh] = acc
    return sad


def warm() -> None:
    """Call each kernel here once on a tiny problem with the argument types of
    ``stereo.match_stereo`` (first frame), ``pose_opt.optimize_pose`` and
    ``matching.search_by_projection`` (second frame on), so numba loads them from its disk
    cache (on the start-up warm-up thread) in the order the frames need them.

    Only this module is imported: a background thread importing the front-end's other
    modules could meet the main thread importing them (circular-import races)."""
    words = np.zeros((2, 4), dtype=np.uint64)
    slots = np.zeros(6, dtype=np.int64)
    stereo_best_hamming(slots, slots, np.zeros(1, dtype=np.int64), words, words)
    img = np.zeros(64 * 64, dtype=np.uint8)
    at = np.array([32 * 64 + 32], dtype=np.int64)
    cols = np.array([64], dtype=np.int64)
    sad_curves(img, img, at, at, cols, cols, 5, 5)
    pw = np.array([[0.0, 0.0, 5.0], [1.0, 0.0, 5.0], [0.0, 1.0, 6.0], [1.0, 1.0, 7.0]])
    obs = np.column_stack([pw[:, :2] / pw[:, 2:] * 500.0 + 300.0, np.full(4, -1.0)])
    stereo = obs[:, 2] >= 0
    cam = np.array([500.0, 500.0, 300.0, 300.0, 50.0])
    pose_levenberg_marquardt(np.eye(4), pw, obs, np.ones(4), stereo, np.full(4, 5.991), cam, 4,
                             10)
    xy = np.array([[10.0, 10.0], [20.0, 10.0]])
    ur = np.array([8.0, 18.0])
    lv = np.zeros(2, dtype=np.int64)
    projection_best_matches(xy, np.zeros(2, np.int32), words, np.ones(2, np.bool_), ur,
                            np.arange(2, dtype=np.int64), xy + 0.5, np.full(2, 3.0), words, lv,
                            lv, ur, True, 100, 0.8, False)
