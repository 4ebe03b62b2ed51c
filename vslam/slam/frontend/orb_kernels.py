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
