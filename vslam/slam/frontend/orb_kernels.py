"""Compiled (numba) kernels of the ORB extractor: centroid moments, rBRIEF bits, the quadtree.

Each kernel is a per-keypoint loop over a small patch that numpy can only express through large
gathers and temporaries, and that OpenCV only offers behind one Python ``cv2.KeyPoint`` per
feature (``ORB.compute``). They reproduce OpenCV's results bit for bit (the tests compare
against ``cv2.ORB.compute`` and brute-force moments) and release the GIL,
so the two images of a stereo pair run truly in parallel. ``cache=True`` keeps the machine code on
disk next to this file: a warm process loads it instead of compiling. This module (and numba) is
imported on first use only: processes that never extract (the BA worker) skip numba's import.
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray

__all__ = [
    "BRIEF_PATTERN",
    "BRIEF_PATTERN_F32",
    "centroid_moments",
    "quadtree_levels",
    "rbrief_bits",
]

_PATTERN_HEX = (
    "08fd0905040207f4f509f80207f40cf302f3020c01f90106fef6fefcf3f3f5f8f3fdf4f70a040b09f3f8f8f7f507f70c"
    "07070c06fcfbfd00f302f4fdf700f9050cfa0cfffd06fe0cfaf3fcf80bf30cf80407050105fd0afd03f9060cf8f9fafe"
    "fe0bfff6f30cf80af903fbfdfc02fd07f6f4fa0b05f406f905fa07ff010004fb090b0bf30407040c02ff0404fcf4fe07"
    "f8fbf9f6040b090c00f801f3f3fef802fdfefe03fa09fcf7080c0a070009010307fb0bf6f3faf5000a070c01fafdfa0c"
    "0af70cfcf308f8f4f300f8fc0303070805070af9ff0701f403f6050602fc03f6f300f305f3f9f40cf303f508f90cfc07"
    "06f60c08f7fff9fafefb000cf405f90503f608f3f9f9fc05fdfefff9020905f5f5f3fbf3ff0600ff05fd0502fcf3fc0c"
    "f7faf706f4f6f8fc0a020cfd070c0c0cf9f3fa05fc09fd0407ff0c02f906fb01f30bf405fd07fefa07f80cf9f3f9f5f4"
    "01fd0c0c02fa0300fc03fef3fff30109070108fa01ff030c09010c06fff7ff03f3f3f60507070a0c0cfb0c090603070b"
    "05f3060a02f40203030804fa02060cf309f40a03f804f909f50cfcfa010c02f806f707fc020303fe06030b0003fd08f8"
    "07080903f5fbfafcf60bfb0afbf8fd0cf605f70008ff0cfa04fa06f5f60cf80704fe0607fe00fe0cfbf8fb0207fa0a0c"
    "f7f3f8f8fbf3fbfe08f809f3f7f5f70001f801fe07fc0901fe01fffc0bfa0cf5f4f7fa040307070c05050a0800fc0208"
    "f70cfbf30007020cff020107050b07f7030506f8f3fcf809fb09fdfdfcf9fdf406050800f906fa0cf306fbfe01f6030a"
    "040108fcfefe02f302f40c0cfef300fa04010903faf6fdfbfdf3ff0107050cf504fe05f9f309f7fb0701080607f80706"
    "f9fcf901f80bf9f8f306f4f8020403090afb0c03fafbfa0708fd09f802f40208f5fef603f4f3f9f7f500f6fb05fd0b08"
    "fef3ff0cfff80009f3f5f4fbf6fef60bfd09fef302fd0302f7f3fc00fc06fdf6fc0cfef9faf5fc0906fd060bf30bfb05"
    "0b0b0c0607fb0cfeff0c0007fcf8fdfef901fa07f3f4f8f3f9fefaf8f805faf7fbfffc05f307f80a010505f301000af3"
    "090c0aff05f80af7ff0b01f3f7fdfa02fff6010cf301f8f608f50afa02f303fa07f30cf7f6f6fbf9f6f8f8f304fa0805"
    "030c08f3fc02fdfd05f30af404f305fff709fc03000303f7f401fa01030204f8f6f6f60908f30c0cf8f4fafb02020307"
    "0a060bf8060808f4f90afa05fdf7fd09fff3ff05fdf9fd04f8fef80304020c0c02fb030b06f70bf303ff070c0bff0c04"
    "fd00fd0604f5040c02fc0201f6faf801f307f501f30cf5f306000bf300ff0104f303f7fef708fafdf3faf8fe05f7080a"
    "020703f7fffaffff09050bfe0bfd0cf803000305ff04000a03fa0405f300f60505080c0b080909fa07fc08f4f604f609"
    "07030c0409f90afe07000cfefffa00f5"
)
BRIEF_PATTERN: NDArray[np.int8] = np.frombuffer(bytes.fromhex(_PATTERN_HEX), dtype=np.int8).reshape(
    256, 4
)
"""The learned 256-pair rBRIEF pattern (x1, y1, x2, y2 per bit, bit ``k`` of byte ``k // 8``
at position ``k % 8``): the one OpenCV's ORB and ORB-SLAM use, recovered from ``cv2.ORB.compute``
by probing it with impulse images (``tests/slam/frontend/test_features.py`` checks every bit)."""


BRIEF_PATTERN_F32 = BRIEF_PATTERN.astype(np.float32)
"""The pattern as float32, the type OpenCV rotates it in."""


@numba.njit(cache=True, nogil=True)
def centroid_moments(
    img: NDArray[np.uint8], xs: NDArray[np.int64], ys: NDArray[np.int64], umax: NDArray[np.int64]
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Moments m01 = Σ v·I and m10 = Σ u·I over the circular patch around each (x, y).

    Rows ±v are read together (the patch is symmetric), as OpenCV's ICAngle does; ``img`` must
    be C-contiguous; the sums are exact (integers).
    """
    n = xs.shape[0]
    r = umax.shape[0] - 1
    w = img.shape[1]
    flat = img.ravel()
    m01 = np.zeros(n, dtype=np.int64)
    m10 = np.zeros(n, dtype=np.int64)
    for i in range(n):
        centre = ys[i] * w + xs[i]
        b = 0
        for u in range(-r, r + 1):
            b += u * np.int64(flat[centre + u])
        a = 0
        for v in range(1, r + 1):
            half = umax[v]
            v_sum = 0
            for u in range(-half, half + 1):
                lo = np.int64(flat[centre - v * w + u])
                hi = np.int64(flat[centre + v * w + u])
                v_sum += hi - lo
                b += u * (hi + lo)
            a += v * v_sum
        m01[i] = a
        m10[i] = b
    return m01, m10


@numba.njit(cache=True, nogil=True)
def rbrief_bits(
    blurred: NDArray[np.uint8],
    xs: NDArray[np.int64],
    ys: NDArray[np.int64],
    cos_a: NDArray[np.float32],
    sin_a: NDArray[np.float32],
    pattern: NDArray[np.float32],
) -> NDArray[np.uint8]:
    """Steered BRIEF: bit k = I(R·p1) < I(R·p2) on the blurred level, rounded as OpenCV does.

    The offsets are rotated in float32 and rounded half to even (``cvRound``); each byte is
    gathered in a register. ``blurred`` must be C-contiguous.
    """
    n = xs.shape[0]
    w = blurred.shape[1]
    flat = blurred.ravel()
    out = np.zeros((n, 32), dtype=np.uint8)
    for i in range(n):
        a = cos_a[i]
        b = sin_a[i]
        centre = ys[i] * w + xs[i]
        for byte in range(32):
            bits = 0
            for j in range(8):
                k = byte * 8 + j
                x1 = pattern[k, 0] * a - pattern[k, 1] * b
                y1 = pattern[k, 0] * b + pattern[k, 1] * a
                x2 = pattern[k, 2] * a - pattern[k, 3] * b
                y2 = pattern[k, 2] * b + pattern[k, 3] * a
                o1 = int(np.rint(y1)) * w + int(np.rint(x1))
                o2 = int(np.rint(y2)) * w + int(np.rint(x2))
                bits |= (flat[centre + o1] < flat[centre + o2]) << j
            out[i, byte] = bits
    return out


# --- the quadtree of ORB-SLAM's keypoint distribution (vslam.slam.frontend.quadtree) ---


@numba.njit(cache=True, nogil=True)
def quadtree_levels(
    x: NDArray[np.int64],
    y: NDArray[np.int64],
    resp: NDArray[np.float64],
    level: NDArray[np.int64],
    widths: NDArray[np.int64],
    heights: NDArray[np.int64],
    targets: NDArray[np.int64],
) -> NDArray[np.bool_]:
    """Mask of the keypoints ORB-SLAM's quadtree keeps, each level's tree on its keypoints
    (see ``vslam.slam.frontend.quadtree``); the strongest per leaf, the first among equals."""
    keep = np.zeros(x.shape[0], dtype=np.bool_)
    for lev in range(widths.shape[0]):
        idx = np.flatnonzero(level == lev)
        if idx.shape[0] == 0:
            continue
        node = _level_tree(x[idx], y[idx], widths[lev], heights[lev], targets[lev])
        best = np.full(node.max() + 1, -1, dtype=np.int64)
        for k in range(idx.shape[0]):  # strongest per node, the first among equal scores
            b = best[node[k]]
            if b < 0 or resp[idx[k]] > resp[idx[b]]:
                best[node[k]] = k
        for b in best:
            if b >= 0:
                keep[idx[b]] = True
    return keep


@numba.njit(cache=True, nogil=True)
def _level_tree(
    x: NDArray[np.int64], y: NDArray[np.int64], width: int, height: int, target: int
) -> NDArray[np.int64]:
    """Leaf node of every keypoint of one level after ORB-SLAM's splitting rounds."""
    n = x.shape[0]
    n_ini = max(1, int(np.floor(width / max(height, 1) + 0.5)))
    h_x = width / n_ini
    cap = n_ini + 4 * n
    bounds = np.zeros((cap, 4), dtype=np.int64)  # x0, x1, y0, y1
    for c in range(n_ini):
        bounds[c, 0] = int(c * h_x)
        bounds[c, 1] = int((c + 1) * h_x)
        bounds[c, 3] = height
    node = np.empty(n, dtype=np.int64)
    for k in range(n):
        node[k] = min(int(x[k] / h_x), n_ini - 1)
    bounds, node = _compact(bounds, node, n_ini)
    first_round = True
    while target > 0:
        n_nodes = bounds.shape[0]
        quad, child_count = _quadrants(x, y, node, bounds)
        count = child_count.sum(axis=1)
        n_split = np.count_nonzero(count > 1)
        if n_split == 0:
            break
        chosen = count > 1
        if not first_round and n_nodes + 3 * n_split > target:
            chosen = _largest_first(bounds, count, child_count, target)
        first_round = False
        bounds, slot = _children(bounds, chosen, child_count)
        for k in range(n):
            node[k] = slot[node[k], quad[k]]
        if bounds.shape[0] >= target or bounds.shape[0] == n_nodes:
            break
    return node


@numba.njit(cache=True, nogil=True)
def _compact(
    bounds: NDArray[np.int64], node: NDArray[np.int64], n_nodes: int
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Drop the root nodes without keypoints (renumbering the rest in order)."""
    count = np.bincount(node, minlength=n_nodes)
    new_id = np.cumsum(count > 0) - 1
    for k in range(node.shape[0]):
        node[k] = new_id[node[k]]
    return bounds[:n_nodes][count > 0].copy(), node


@numba.njit(cache=True, nogil=True)
def _quadrants(
    x: NDArray[np.int64], y: NDArray[np.int64], node: NDArray[np.int64], bounds: NDArray[np.int64]
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Quadrant (0 top-left … 3 bottom-right) of every keypoint in its node, and the counts.

    A node splits at ``x0 + ceil((x1 - x0) / 2)``, ``y0 + ceil((y1 - y0) / 2)`` (ORB-SLAM).
    """
    quad = np.empty(x.shape[0], dtype=np.int64)
    child_count = np.zeros((bounds.shape[0], 4), dtype=np.int64)
    for k in range(x.shape[0]):
        b = bounds[node[k]]
        q = int(x[k] >= b[0] + (b[1] - b[0] + 1) // 2) + 2 * int(
            y[k] >= b[2] + (b[3] - b[2] + 1) // 2
        )
        quad[k] = q
        child_count[node[k], q] += 1
    return quad, child_count


@numba.njit(cache=True, nogil=True)
def _largest_first(
    bounds: NDArray[np.int64],
    count: NDArray[np.int64],
    child_count: NDArray[np.int64],
    target: int,
) -> NDArray[np.bool_]:
    """Nodes split in a round that could overshoot: most keypoints first, until the budget.

    ORB-SLAM sorts by keypoint count; its tie order is by memory address, here top-to-bottom
    then left-to-right.
    """
    n_nodes = bounds.shape[0]
    cand = np.flatnonzero(count > 1)
    order = np.argsort(
        (-count[cand] * (bounds[:, 3].max() + 1) + bounds[cand, 2]) * (bounds[:, 1].max() + 1)
        + bounds[cand, 0]
    )
    chosen = np.zeros(n_nodes, dtype=np.bool_)
    total = n_nodes
    for j in order:
        if total >= target:
            break
        c = cand[j]
        chosen[c] = True
        total += np.count_nonzero(child_count[c] > 0) - 1
    return chosen


@numba.njit(cache=True, nogil=True)
def _children(
    bounds: NDArray[np.int64], chosen: NDArray[np.bool_], child_count: NDArray[np.int64]
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """The next node table (a chosen node becomes its non-empty children, in quadrant order)
    and the new id of every (node, quadrant) slot (an unsplit node keeps one id for all 4)."""
    n_nodes = bounds.shape[0]
    out = np.empty((n_nodes * 4, 4), dtype=np.int64)
    slot = np.empty((n_nodes, 4), dtype=np.int64)
    m = 0
    for i in range(n_nodes):
        x0, x1, y0, y1 = bounds[i, 0], bounds[i, 1], bounds[i, 2], bounds[i, 3]
        if not chosen[i]:
            out[m] = bounds[i]
            slot[i, :] = m
            m += 1
            continue
        mx = x0 + (x1 - x0 + 1) // 2
        my = y0 + (y1 - y0 + 1) // 2
        for q in range(4):
            if child_count[i, q] == 0:
                slot[i, q] = -1
                continue
            out[m, 0] = mx if q % 2 == 1 else x0
            out[m, 1] = x1 if q % 2 == 1 else mx
            out[m, 2] = my if q >= 2 else y0
            out[m, 3] = y1 if q >= 2 else my
            slot[i, q] = m
            m += 1
    return out[:m].copy(), slot


# --- motion-only BA (tracking's pose optimisation) -------------------------------------------


@numba.njit(cache=True, nogil=True)
def _pose_residuals(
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
def _pose_cost(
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
def _pose_normal_equations(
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
    _pose_residuals(T, pw, obs, stereo, cam, e, pc, front)
    for rnd in range(rounds):
        robust = rnd < 2
        lam = 1e-4
        cost = _pose_cost(e, front, info, inlier, delta, robust)
        for _ in range(iterations):
            H, b = _pose_normal_equations(e, pc, front, stereo, info, inlier, delta, robust, cam)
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
                _pose_residuals(T_new, pw, obs, stereo, cam, e_new, pc_new, front_new)
                new_cost = _pose_cost(e_new, front_new, info, inlier, delta, robust)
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
