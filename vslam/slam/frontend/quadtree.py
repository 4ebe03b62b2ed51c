"""ORB-SLAM's quadtree keypoint distribution, one tree per pyramid level (a compiled loop).

Each level has its own tree over its search rectangle: the root is ``round(width / height)``
side-by-side nodes; every round splits each node holding > 1 keypoint into 4 (empty children
dropped); a round that could overshoot the level's budget splits largest-first and stops at the
budget; a level stops when it reaches its budget or a round adds no node. The strongest corner
of each final node is kept. A round is two passes over the level's keypoints and one over its
nodes, run as plain compiled loops (``orb_kernels.quadtree_levels``; the numpy form of the same
rounds cost ~2.5× more in call overhead and temporaries).
"""

from __future__ import annotations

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
    from vslam.slam.frontend.orb_kernels import quadtree_levels  # numba loads on first use

    keep = quadtree_levels(
        np.asarray(x, dtype=np.int64),
        np.asarray(y, dtype=np.int64),
        np.asarray(response, dtype=np.float64),
        np.asarray(level, dtype=np.int64),
        np.asarray(widths, dtype=np.int64),
        np.asarray(heights, dtype=np.int64),
        np.asarray(n_targets, dtype=np.int64),
    )
    return np.flatnonzero(keep)
