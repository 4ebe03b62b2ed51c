"""ORB-SLAM's quadtree keypoint distribution, one tree per pyramid level (a compiled loop).

Each level has its own tree over its search rectangle: the root is ``round(width / height)``
side-by-side nodes; every round splits each node holding > 1 keypoint into 4 (empty children
dropped); a round that could overshoot the level's budget splits largest-first and stops at the
budget; a level stops when it reaches its budget or a round adds no node. The strongest corner
of each final node is kept. A round is two passes over the level's keypoints and one over its
nodes, which numba runs as plain loops (the numpy form of the same rounds took ~8 ms per
2,000-feature image in call overhead and temporaries, the loop ~0.5 ms).
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray

__all__ = ["distribute_quadtree", "distribute_quadtree_levels"]


def distribute_quadtree(
    x: NDArray[np.integer],
    y: NDArray[np.integer],
    response: NDArray[np.floating],
    width: int,
    height: int,
    n_target: int,
) -> NDArray[np.int64]:
    """Indices of the keypoints ORB-SLAM's quadtree keeps: the best response of each leaf node.

    ``x``, ``y`` are integer coordinates inside the ``width × height`` search rectangle. The root
    is ``round(width / height)`` side-by-side nodes; every round splits each node holding > 1
    keypoint into 4 (children with none are dropped). When a full round could overshoot
    (nodes + 3·splittable > n_target) nodes are split largest-first and the splitting stops as
    soon as there are ``n_target`` nodes (among nodes with equal counts, top-left first).
    Splitting also stops when a round adds no node.
    """
    level = np.zeros(np.shape(x)[0], dtype=np.int64)
    return distribute_quadtree_levels(
        x, y, response, level, np.array([width]), np.array([height]), np.array([n_target])
    )


def distribute_quadtree_levels(
    x: NDArray[np.integer],
    y: NDArray[np.integer],
    response: NDArray[np.floating],
    level: NDArray[np.integer],
    widths: NDArray[np.integer],
    heights: NDArray[np.integer],
    n_targets: NDArray[np.integer],
) -> NDArray[np.int64]:
    """``distribute_quadtree`` run on every pyramid level (keypoint ``i`` on ``level[i]``).

    Level ``l`` has its own tree over ``widths[l] × heights[l]`` with budget ``n_targets[l]``.
    Returns the sorted indices of the kept keypoints.
    """
    if int(np.shape(x)[0]) == 0:
        return np.zeros(0, dtype=np.int64)
    keep = _quadtree_levels(
        np.asarray(x, dtype=np.int64),
        np.asarray(y, dtype=np.int64),
        np.asarray(response, dtype=np.float64),
        np.asarray(level, dtype=np.int64),
        np.asarray(widths, dtype=np.int64),
        np.asarray(heights, dtype=np.int64),
        np.asarray(n_targets, dtype=np.int64),
    )
    return np.flatnonzero(keep)


@numba.njit(cache=True, nogil=True)
def _quadtree_levels(
    x: NDArray[np.int64],
    y: NDArray[np.int64],
    resp: NDArray[np.float64],
    level: NDArray[np.int64],
    widths: NDArray[np.int64],
    heights: NDArray[np.int64],
    targets: NDArray[np.int64],
) -> NDArray[np.bool_]:
    """Mask of the kept keypoints: each level's tree solved on that level's keypoints."""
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
