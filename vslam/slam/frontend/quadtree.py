"""ORB-SLAM's quadtree keypoint distribution, solved for every pyramid level at once in numpy.

Each level has its own tree over its search rectangle: the root is ``round(width / height)``
side-by-side nodes; every round splits each node holding > 1 keypoint into 4 (empty children
dropped); a round that could overshoot the level's budget splits largest-first and stops at the
budget; a level stops when it reaches its budget or a round adds no node. The strongest corner
of each final node is kept. The levels' trees do not interact, so one numpy pass per round
serves all of them (the call overhead is divided by the number of levels).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["distribute_quadtree", "distribute_quadtree_levels"]

_Q_FIRST = np.array([True, False, False, False])


@dataclass
class _Nodes:
    """The node table of all levels' trees: bounds, level and keypoint count per node."""

    x0: NDArray[np.int64]
    x1: NDArray[np.int64]
    y0: NDArray[np.int64]
    y1: NDArray[np.int64]
    level: NDArray[np.int64]
    count: NDArray[np.int64]

    def __len__(self) -> int:
        return int(self.x0.shape[0])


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


def _root_nodes(
    kx: NDArray[np.int32],
    klev: NDArray[np.int64],
    widths: NDArray[np.int64],
    heights: NDArray[np.int64],
) -> tuple[_Nodes, NDArray[np.int32]]:
    """The non-empty root nodes (``round(w / h)`` columns per level) and each keypoint's node."""
    n_lev = widths.shape[0]
    n_ini = np.maximum(1, np.floor(widths / np.maximum(heights, 1) + 0.5)).astype(np.int64)
    h_x = widths / n_ini
    first = np.concatenate([[0], np.cumsum(n_ini)[:-1]])
    node_level = np.repeat(np.arange(n_lev), n_ini)
    col = np.arange(node_level.shape[0]) - first[node_level]
    x0 = (col * h_x[node_level]).astype(np.int64)
    x1 = ((col + 1) * h_x[node_level]).astype(np.int64)
    y0 = np.zeros_like(x0)
    y1 = heights[node_level].copy()
    kp_node = first[klev] + np.minimum((kx / h_x[klev]).astype(np.int64), n_ini[klev] - 1)
    counts = np.bincount(kp_node, minlength=x0.shape[0])
    keep = counts > 0
    new_id = np.cumsum(keep) - 1
    nodes = _Nodes(x0[keep], x1[keep], y0[keep], y1[keep], node_level[keep], counts[keep])
    return nodes, new_id[kp_node].astype(np.int32)


def _largest_first(
    nodes: _Nodes,
    split: NDArray[np.bool_],
    partial: NDArray[np.bool_],
    nonempty: NDArray[np.bool_],
    nodes_per_level: NDArray[np.int64],
    targets: NDArray[np.int64],
) -> NDArray[np.bool_]:
    """Nodes split in a round that could overshoot: largest first, until the level's budget.

    ORB-SLAM sorts by keypoint count; its tie order is by memory address, here top-to-bottom
    then left-to-right.
    """
    cand = np.nonzero(split & partial[nodes.level])[0]
    order = cand[
        np.lexsort((nodes.x0[cand], nodes.y0[cand], -nodes.count[cand], nodes.level[cand]))
    ]
    gained = nonempty[order].sum(axis=1) - 1
    lv = nodes.level[order]
    cum = np.cumsum(gained)
    start = np.searchsorted(lv, lv, side="left")
    before = cum - gained - (cum[start] - gained[start])
    chosen = split.copy()
    chosen[order] = nodes_per_level[lv] + before < targets[lv]
    return chosen


def _child_nodes(
    nodes: _Nodes,
    chosen: NDArray[np.bool_],
    nonempty: NDArray[np.bool_],
    child_count: NDArray[np.int64],
    mid_x: NDArray[np.int64],
    mid_y: NDArray[np.int64],
) -> tuple[_Nodes, NDArray[np.int32]]:
    """The next node table (a chosen node becomes its non-empty children) and slot → new id."""
    n_nodes = len(nodes)
    valid = np.where(chosen[:, None], nonempty, _Q_FIRST[None, :])
    slot_valid = valid.ravel()
    slot_id = (np.cumsum(slot_valid) - 1).astype(np.int32).reshape(n_nodes, 4)
    # an unsplit node maps all 4 quadrant slots to its own new id
    slot_id = np.where(chosen[:, None], slot_id, slot_id[:, :1])
    q = np.tile(np.arange(4), n_nodes)
    parent = np.repeat(np.arange(n_nodes), 4)
    ch = chosen[parent]
    right = ch & (q % 2 == 1)
    below = ch & (q >= 2)
    left_half = ch & (q % 2 == 0)
    upper_half = ch & (q < 2)
    nx0 = np.where(right, mid_x[parent], nodes.x0[parent])
    nx1 = np.where(left_half, mid_x[parent], nodes.x1[parent])
    ny0 = np.where(below, mid_y[parent], nodes.y0[parent])
    ny1 = np.where(upper_half, mid_y[parent], nodes.y1[parent])
    ncount = np.where(ch, child_count.ravel(), nodes.count[parent])
    new = _Nodes(
        nx0[slot_valid],
        nx1[slot_valid],
        ny0[slot_valid],
        ny1[slot_valid],
        nodes.level[parent[slot_valid]],
        ncount[slot_valid],
    )
    return new, slot_id.ravel()


def _best_per_node(
    response: NDArray[np.floating], kp_node: NDArray[np.int32], n_nodes: int
) -> NDArray[np.int64]:
    """Sorted indices of the best response of each node (first in input order among equals).

    Maximises rank = response rank · n − index with one unbuffered scatter-max, not a sort.
    """
    n = kp_node.shape[0]
    resp = np.asarray(response, dtype=np.float64)
    if np.all(resp == np.floor(resp)) and float(np.ptp(resp)) < 2.0**31:
        rank = (resp - resp.min()).astype(np.int64)  # FAST scores are integers
    else:
        rank = np.unique(resp, return_inverse=True)[1].astype(np.int64).ravel()
    key = rank * n - np.arange(n, dtype=np.int64)
    best = np.full(n_nodes, np.iinfo(np.int64).min, dtype=np.int64)
    np.maximum.at(best, kp_node, key)
    return np.flatnonzero(key == best[kp_node])


def distribute_quadtree_levels(
    x: NDArray[np.integer],
    y: NDArray[np.integer],
    response: NDArray[np.floating],
    level: NDArray[np.integer],
    widths: NDArray[np.integer],
    heights: NDArray[np.integer],
    n_targets: NDArray[np.integer],
) -> NDArray[np.int64]:
    """``distribute_quadtree`` run on every pyramid level at once (one numpy pass per round).

    Each level ``l`` has its own tree over ``widths[l] × heights[l]`` with budget
    ``n_targets[l]``; keypoint ``i`` belongs to level ``level[i]``. Returns the sorted indices
    of the kept keypoints.
    """
    if int(np.shape(x)[0]) == 0:
        return np.zeros(0, dtype=np.int64)
    kx = np.asarray(x, dtype=np.int32)
    ky = np.asarray(y, dtype=np.int32)
    klev = np.asarray(level, dtype=np.int64)
    widths = np.asarray(widths, dtype=np.int64)
    targets = np.asarray(n_targets, dtype=np.int64)
    n_lev = widths.shape[0]
    nodes, kp_node = _root_nodes(kx, klev, widths, np.asarray(heights, dtype=np.int64))
    active = (targets > 0) & (np.bincount(klev, minlength=n_lev) > 0)
    first_round = True
    while True:
        n_nodes = len(nodes)
        nodes_per_level = np.bincount(nodes.level, minlength=n_lev)
        split = (nodes.count > 1) & active[nodes.level]
        split_per_level = np.bincount(nodes.level[split], minlength=n_lev)
        active &= split_per_level > 0
        if not active.any():
            break
        mid_x = nodes.x0 + (nodes.x1 - nodes.x0 + 1) // 2  # ORB-SLAM: half = ceil(extent / 2)
        mid_y = nodes.y0 + (nodes.y1 - nodes.y0 + 1) // 2
        child_key = kp_node * np.int32(4)
        child_key += kx >= mid_x.astype(np.int32)[kp_node]
        child_key += (ky >= mid_y.astype(np.int32)[kp_node]) * np.int32(2)
        child_count = np.bincount(child_key, minlength=4 * n_nodes).reshape(n_nodes, 4)
        nonempty = child_count > 0
        chosen = split
        if not first_round:
            partial = active & (nodes_per_level + 3 * split_per_level > targets)
            if partial.any():
                chosen = _largest_first(nodes, split, partial, nonempty, nodes_per_level, targets)
        first_round = False
        nodes, slot_id = _child_nodes(nodes, chosen, nonempty, child_count, mid_x, mid_y)
        kp_node = slot_id[child_key]
        new_per_level = np.bincount(nodes.level, minlength=n_lev)
        active &= (new_per_level < targets) & (new_per_level != nodes_per_level)
        if not active.any():
            break
    return _best_per_node(response, kp_node, len(nodes))
