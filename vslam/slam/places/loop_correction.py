"""Correcting the map after a verified loop: the essential graph and the loop's point fusion.

The essential graph (ORB-SLAM's): spanning tree, strong covisibility (>= 100 shared points)
and earlier loop edges measured on the current estimates, plus the new loop's connections
from every keyframe of the loop keyframe's covisible group to every keyframe of the current
group, measured on the corrected guess (the current group moved rigidly by the loop
transform). It is copied under the map lock and optimised outside it (gtsam, possibly in a
worker process); the loop's matched points are then fused into the current keyframe.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vslam.arrays import F64, I64
from vslam.slam.backend.map import KeyFrame, Map
from vslam.slam.backend.pose_graph import (
    EDGE_COVIS,
    EDGE_LOOP,
    EDGE_TREE,
    optimize_essential_graph,
    relative_poses,
)
from vslam.slam.geometry import invert

__all__ = ["EssentialGraph", "essential_graph", "fuse_loop_points"]


@dataclass(frozen=True, eq=False)
class EssentialGraph:
    """The essential graph of a loop, copied under the map lock, optimised outside it.

    ``kf_ids`` (K,) sorted keyframe ids; ``old_wc`` (K,4,4) their ``T_wc`` at the snapshot and
    ``init_wc`` the initial guess (the current covisible ``group`` moved by the loop
    correction); edges ``ei``/``ej`` (E,) index ``kf_ids`` with measurements ``rel`` (E,4,4)
    and ``kind`` (E,) ``EDGE_*`` codes; ``fixed`` indexes the held keyframe.
    """

    current_kf: int
    loop_kf: int
    kf_ids: I64 = field(repr=False)
    old_wc: F64 = field(repr=False)
    init_wc: F64 = field(repr=False)
    ei: I64 = field(repr=False)
    ej: I64 = field(repr=False)
    rel: F64 = field(repr=False)
    kind: I64 = field(repr=False)
    fixed: int
    group: tuple[int, ...]

    def optimize(self, run: Callable[..., Any] | None = None) -> F64:
        """Optimised (K,4,4) ``T_wc`` (gtsam; needs no map or lock). ``run(fn, *args)``
        runs the solve elsewhere (a worker process: gtsam holds the GIL while it solves)."""
        args = (self.init_wc, self.ei, self.ej, self.rel, self.kind, self.fixed)
        if run is None:
            return optimize_essential_graph(*args)
        return np.asarray(run(optimize_essential_graph, *args), dtype=np.float64)


def essential_graph(
    mp: Map,
    kf: KeyFrame,
    loop_id: int,
    T_wc_new: F64,
    loop_edges: list[tuple[int, int]],
    strong_covis: int,
    group_neighbours: int,
) -> EssentialGraph:
    """Copy the essential graph of ``mp`` for the loop ``kf`` -> ``loop_id`` (under the
    lock): tree, covisibility >= ``strong_covis`` and previous ``loop_edges`` from the current
    estimates (as ORB-SLAM), the new loop between the loop keyframe's covisible group
    (``group_neighbours``) and the current group."""
    ids = np.array(sorted(mp.keyframes), dtype=np.int64)
    pos = {int(k): i for i, k in enumerate(ids)}
    old_wc = invert(np.stack([mp.keyframes[int(k)].T_cw for k in ids]))
    # initial guess: the current covisible group moved rigidly by the loop correction
    group = tuple(g for g in (kf.id, *mp.covisible(kf.id)) if g in pos)
    corr = T_wc_new @ invert(old_wc[pos[kf.id]])
    init = old_wc.copy()
    gi = np.array([pos[g] for g in group], np.int64)
    init[gi] = corr @ old_wc[gi]
    ei: list[int] = []
    ej: list[int] = []
    kind: list[int] = []
    tree = set()
    for child, parent in mp.parent.items():
        if child in pos and parent in pos:
            ei.append(pos[parent])
            ej.append(pos[child])
            kind.append(EDGE_TREE)
            tree.add((min(child, parent), max(child, parent)))
    for a, nbs in mp.covis.items():
        if a not in pos:
            continue
        for b, w in nbs.items():
            if b > a and b in pos and w >= strong_covis and (a, b) not in tree:
                ei.append(pos[a])
                ej.append(pos[b])
                kind.append(EDGE_COVIS)
    for a, b in loop_edges:
        if a in pos and b in pos:
            ei.append(pos[a])
            ej.append(pos[b])
            kind.append(EDGE_LOOP)
    rel = relative_poses(old_wc, np.array(ei, np.int64), np.array(ej, np.int64))
    # loop connections (ORB-SLAM's): every keyframe of the loop keyframe's covisible
    # group to every keyframe of the current group, measured on the corrected guess
    loop_group = [
        loop_id,
        *(k for k in mp.covisible(loop_id, group_neighbours) if k in pos and k not in group),
    ]
    li = np.array([pos[k] for k in loop_group], np.int64)
    new_i = np.repeat(li, len(gi))
    gi_all = np.tile(gi, len(li))
    rel_new = relative_poses(init, new_i, gi_all)
    root = mp.root if mp.root in pos else int(ids[0])
    return EssentialGraph(
        current_kf=kf.id,
        loop_kf=loop_id,
        kf_ids=ids,
        old_wc=old_wc,
        init_wc=init,
        ei=np.concatenate([np.array(ei, np.int64), new_i]),
        ej=np.concatenate([np.array(ej, np.int64), gi_all]),
        rel=np.concatenate([rel.reshape(-1, 4, 4), rel_new.reshape(-1, 4, 4)]),
        kind=np.concatenate([np.array(kind, np.int64), np.full(len(new_i), EDGE_LOOP)]),
        fixed=pos[int(root)],  # type: ignore[index]
        group=group,
    )


def fuse_loop_points(mp: Map, kf: KeyFrame, loop_kf: KeyFrame, matches: I64) -> int:
    """Fuse the loop's matched (current, loop) keypoints: the current keyframe's point becomes
    the loop one, a free feature of the current keyframe gains the loop point; #fused."""
    ic, ik = matches[:, 0], matches[:, 1]
    pk = loop_kf.point_ids[ik]
    ok = pk >= 0
    ok[ok] = mp.alive[pk[ok]]
    ic, pk = ic[ok], pk[ok]
    pc = kf.point_ids[ic]
    has = pc >= 0
    has[has] = mp.alive[pc[has]]
    swap = has & (pc != pk)
    n_fused = mp.replace_points(pc[swap], pk[swap])
    free = ~has & ~np.isin(pk, kf.point_ids)
    n_before = int((kf.point_ids >= 0).sum())
    mp.add_observations(kf, ic[free], pk[free])
    return n_fused + int((kf.point_ids >= 0).sum()) - n_before
