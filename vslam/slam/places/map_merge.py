"""Atlas map merging: a place of an inactive map recognised from the active one joins the two.

As ORB-SLAM3's Atlas (Campos et al. 2021 §VI; Elvira et al. 2019), behaviour matched, no code
shared. When tracking is lost for good a new map starts and the old one is kept (inactive).
``MapMerger`` is a locking keyframe hook run before loop closing: each new keyframe of the
active map queries the loop closer's place index for keyframes of the *inactive* maps (DBoW2
scores at least the current keyframe's worst covisible neighbour's, 0.8 of the most shared
words), groups them by covisibility in their own map, requires the group to recur over three
consecutive keyframes (:class:`LoopConsistency`) and verifies the best ones geometrically
(:func:`verify_loop`: SE(3) RANSAC, guided re-matching, >= 40 inliers, the visibility check
against repeated texture; stereo is metric, so SE(3)).

The merge, then: the active map is moved rigidly into the inactive map's frame by the verified
transform, the inactive map's keyframes and points are moved into it (keyframe ids are global;
point ids are offset) and it takes the inactive map's id (:func:`absorb_map`); the spanning tree
is re-rooted so the current keyframe hangs under the recognised one; duplicated points of a
welding window of keyframes around the two are fused (the verified matches, then a projection
search both ways) and covisibility reconnected; the welding window is bundle-adjusted with the
inactive map's keyframes held (ORB-SLAM3); the rest of the active map, moved rigidly with it,
is then corrected through its essential graph (spanning tree and strong covisibility, from the
poses before the welding BA) with the whole welded window held, as ORB-SLAM3's merge does; its
points follow their reference keyframe. The drift it carries is corrected when loop closing
later closes a loop or re-observes old points in the merged map (a global BA right after the
merge is optional). The tracker (the
``Atlas``) is told under the map lock, so its last pose and velocity stay consistent and
tracking goes on in the surviving map's frame.

Locking as loop closing: the map lock only for the detection query, the snapshot, the
structural merge, the BA snapshot and its write-back; verification and the BA run unlocked.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import time
from collections.abc import Callable
from contextlib import AbstractContextManager
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from vslam.arrays import F64, I64
from vslam.camera import StereoCamera
from vslam.slam.backend.ba_problem import apply_keyframe_correction, window_problem, write_back
from vslam.slam.backend.local_mapping import fuse_points
from vslam.slam.backend.map import KeyFrame, Map
from vslam.slam.backend.pose_graph import (
    EDGE_COVIS,
    EDGE_TREE,
    optimize_essential_graph,
    relative_poses,
)
from vslam.slam.geometry import invert, orthonormalize
from vslam.slam.places.loop_closing import LoopCloser
from vslam.slam.places.loop_correction import fuse_loop_points
from vslam.slam.places.loop_verify import (
    LoopConsistency,
    LoopKeyframe,
    LoopVerification,
    LoopVerifyParams,
    loop_keyframe,
    verify_loop,
)

__all__ = [
    "Atlas",
    "MapMergeParams",
    "MapMergedEvent",
    "MapMerger",
    "absorb_map",
    "attach_map_merger",
    "merge_transform",
    "reroot_tree",
    "transform_map",
]

log = logging.getLogger(__name__)


class Atlas(Protocol):
    """What the merger needs of the tracker: its maps (the active one included) and a call,
    under the map lock, once the active map has absorbed ``old`` (moved by ``S``)."""

    @property
    def map(self) -> Map:
        """The active map."""
        ...

    @property
    def maps(self) -> list[Map]:
        """Every map kept (the active one included)."""
        ...

    def map_merged(self, old: Map, S: F64) -> None:
        """The active map now holds ``old`` and lives in its frame (``p_old = S p_active``)."""
        ...


@dataclass(frozen=True, slots=True)
class MapMergeParams:
    """Thresholds of merge detection (ORB-SLAM3's where it has one).

    ``min_keyframes``: the active map needs this many keyframes before it may merge (ORB-SLAM3:
    12); ``min_consecutive``, ``min_common_ratio``, ``group_score_ratio``, ``group_neighbours``
    and ``max_candidates`` as loop closing's; ``welding_neighbours``: covisible keyframes on
    each side of the welding window; ``fuse_radius``: projection-search radius (x scale, px) of
    the window's duplicate fusion; ``ba_window``/``ba_iterations``: the welding BA (the current
    keyframe's best covisible keyframes after the fusion, both sides; the inactive map's held
    fixed with ``fix_old_side``, as ORB-SLAM3); ``essential_graph``: the rest of the active
    map is corrected by a pose graph over it with the welded window held (ORB-SLAM3; gtsam, in
    the loop closer's worker process from ``pose_graph_worker_keyframes``); else, with
    ``propagate``, it follows the welded keyframes' correction through the spanning tree
    (points with their reference keyframe in both); ``global_ba``: start the loop closer's
    global BA right after the merge (ORB-SLAM3 restarts one only if one was running; measured on
    the square-loop blackout test, deterministic: keyframe APE 0.139 m with it, 0.070 m without,
    0.039 m without the blackout); ``seed``: of the verification RANSAC (a deterministic run
    sets it from ``--seed``)."""

    min_keyframes: int = 12
    min_consecutive: int = 3
    min_common_ratio: float = 0.8
    group_score_ratio: float = 0.75
    group_neighbours: int = 10
    max_candidates: int = 3
    welding_neighbours: int = 10
    fuse_radius: float = 3.0
    ba_window: int = 20
    ba_iterations: int = 10
    fix_old_side: bool = True
    propagate: bool = True
    essential_graph: bool = True
    global_ba: bool = False
    verify: LoopVerifyParams = field(default_factory=LoopVerifyParams)
    seed: int = 0


@dataclass(frozen=True, slots=True)
class MapMergedEvent:
    """A merge: current and recognised keyframes, the map ids (``active`` absorbed ``into``),
    the frame index and time of the current keyframe, the evidence and the work."""

    current_kf: int
    merge_kf: int
    active_map: int
    into_map: int
    frame_index: int
    timestamp: float
    n_inliers: int
    n_fused: int
    keyframes_moved: int
    ms: float
    S: F64 = field(repr=False)


def merge_transform(T_wc_cur: F64, T_wc_cand: F64, T_cur_cand: F64) -> F64:
    """``S`` (4x4) taking active-map points into the inactive map's frame: the current
    keyframe's pose there is ``T_wc_cand · T_cur_cand⁻¹`` (``p_cur = T_cur_cand p_cand``),
    so ``S = T_wc_cand · T_cur_cand⁻¹ · T_wc_cur⁻¹``."""
    return orthonormalize(T_wc_cand @ invert(T_cur_cand) @ invert(T_wc_cur))


def transform_map(mp: Map, S: F64) -> None:
    """Move every keyframe and point of ``mp`` rigidly by ``S`` (``p' = S p``); culled
    keyframes follow their parents (their pose is relative). Under the map lock."""
    S_inv = invert(S)
    for kf in mp.keyframes.values():
        kf.T_cw = orthonormalize(kf.T_cw @ S_inv)
    n = mp.n_point_slots
    R, t = S[:3, :3], S[:3, 3]
    mp.pos[:n] = mp.pos[:n] @ R.T + t
    mp.normal_sum[:n] = mp.normal_sum[:n] @ R.T


def absorb_map(mp: Map, old: Map) -> int:
    """Move ``old``'s keyframes, points, observations, covisibility and spanning tree into
    ``mp`` (both in one frame already); ``mp`` takes ``old``'s id and root. Keyframe ids are
    global; ``old``'s point ids are offset by the returned amount. ``old`` is left empty."""
    off = mp.n_point_slots
    pts_a, obs_a = mp.columns()
    pts_o, obs_o = old.columns()
    obs_o = {**obs_o, "obs_pt": obs_o["obs_pt"] + off}
    mp.set_columns(
        {k: np.concatenate([pts_a[k], pts_o[k]]) for k in pts_a},
        {k: np.concatenate([obs_a[k], obs_o[k]]) for k in obs_a},
    )
    for kid, kf in old.keyframes.items():
        has = kf.point_ids >= 0
        kf.point_ids[has] += off
        mp.keyframes[kid] = kf
    mp.covis.update(old.covis)
    mp.parent.update(old.parent)
    mp.root = old.root if old.root is not None else mp.root
    mp.n_culled_keyframes += old.n_culled_keyframes
    mp.map_id = old.map_id
    for kf in mp.keyframes.values():
        kf.map_id = old.map_id
    old.keyframes, old.covis, old.parent, old.root = {}, {}, {}, None
    return off


def reroot_tree(mp: Map, kf_id: int, new_parent: int) -> None:
    """Reverse the spanning-tree path from ``kf_id`` to its root, then hang ``kf_id`` under
    ``new_parent`` (ORB-SLAM3's ChangeParent at a merge): one tree over the merged map."""
    path = [kf_id]
    while (p := mp.parent.get(path[-1])) is not None and p not in path:
        path.append(p)
    for child, parent in zip(path[1:], path[:-1], strict=True):
        mp.parent[child] = parent
    mp.parent[kf_id] = new_parent


class MapMerger:
    """Locking keyframe hook: recognise a place of an inactive map and merge into it."""

    def __init__(
        self,
        camera: StereoCamera,
        closer: LoopCloser,
        atlas: Atlas,
        params: MapMergeParams | None = None,
        inv_level_sigma2: F64 | None = None,
        bundle_adjust: Callable[..., Any] | None = None,
    ) -> None:
        """``closer``'s place index, vocabulary, loop edges and global BA are shared (it
        indexes every keyframe of every map); ``bundle_adjust(camera, problem)`` solves the
        welding window (None: no welding BA; the global BA still runs)."""
        self.camera = camera
        self.closer = closer
        self.atlas = atlas
        self.params = params or MapMergeParams()
        self.inv_level_sigma2 = inv_level_sigma2
        self.bundle_adjust = bundle_adjust
        self.consistency = LoopConsistency(self.params.min_consecutive)
        self.events: list[MapMergedEvent] = []
        self.rejected: list[tuple[int, int, str]] = []

    @property
    def maps_merged(self) -> int:
        """Merges done so far."""
        return len(self.events)

    def __call__(
        self, mp: Map, kf: KeyFrame, lock: AbstractContextManager[Any] | None = None
    ) -> None:
        """Process a new keyframe of ``mp``: detect a place of another map, verify, merge."""
        guard: AbstractContextManager[Any] = lock if lock is not None else contextlib.nullcontext()
        t0 = time.perf_counter()
        with guard:
            cands = self._detect(mp, kf)
            snaps = self._snapshot(mp, kf, cands) if cands else None
        if snaps is None:
            return
        cur, found = snaps
        for c, other, cand in found:
            res = verify_loop(
                self.camera, cur, cand, params=self.params.verify, seed=self.params.seed
            )
            if not res.accepted:
                self.rejected.append((kf.id, c, res.reason))
                log.debug("merge %d-%d rejected: %s", kf.id, c, res.reason)
                continue
            if self._merge(mp, kf, other, c, res, guard, t0):
                return

    # ----------------------------------------------------------------- detection
    def _inactive(self, mp: Map) -> list[Map]:
        """The maps kept besides ``mp`` that hold keyframes."""
        return [m for m in self.atlas.maps if m is not mp and m.n_keyframes]

    def _detect(self, mp: Map, kf: KeyFrame) -> list[tuple[int, Map]]:
        """Consistent candidates of ``kf`` in the inactive maps: (keyframe id, its map)."""
        p = self.params
        others = self._inactive(mp) if mp is self.atlas.map and not kf.bad else []
        index = self.closer.index
        if not others or mp.n_keyframes < p.min_keyframes or len(index) == 0:
            self.consistency.reset()
            return []
        owner = {k: m for m in others for k in m.keyframes}
        score, common = index.scores(self.closer.vocab.keyframe_bow(kf))
        row_kf, alive = index.row_keyframes()
        nbs = mp.covisible(kf.id)
        nb_rows = alive & np.isin(row_kf, np.array(nbs, np.int64))
        ok = alive & np.isin(row_kf, np.fromiter(owner, np.int64, len(owner))) & (common > 0)
        if not nb_rows.any() or not ok.any():
            self.consistency.reset()
            return []
        min_score = float(score[nb_rows].min())
        ok &= (common >= p.min_common_ratio * int(common[ok].max())) & (score >= min_score)
        cand_score = dict(zip(row_kf[ok].tolist(), score[ok].tolist(), strict=True))
        groups: list[tuple[float, int, list[int]]] = []
        for c in cand_score:
            members = [c, *owner[c].covisible(c, p.group_neighbours)]
            scored = [m for m in members if m in cand_score]
            best = max(scored, key=cand_score.__getitem__)
            groups.append((float(sum(cand_score[m] for m in scored)), best, members))
        chosen: dict[int, list[int]] = {}
        acc_of: dict[int, float] = {}
        best_acc = max((g[0] for g in groups), default=0.0)
        for acc, best, members in sorted(groups, key=lambda g: -g[0]):
            if acc >= p.group_score_ratio * best_acc and best not in chosen:
                chosen[best], acc_of[best] = members, acc
        ready = self.consistency.update(list(chosen.items()))
        ready.sort(key=lambda k: -acc_of.get(k, 0.0))
        return [(k, owner[k]) for k in ready[: p.max_candidates]]

    def _snapshot(
        self, mp: Map, kf: KeyFrame, cands: list[tuple[int, Map]]
    ) -> tuple[LoopKeyframe, list[tuple[int, Map, LoopKeyframe]]]:
        """Copies verification needs of ``kf`` and of each candidate (under the lock)."""
        cur = loop_keyframe(self.camera, mp, kf)
        found = [
            (c, other, loop_keyframe(self.camera, other, ck))
            for c, other in cands
            if (ck := other.keyframes.get(c)) is not None
        ]
        return cur, found

    # ----------------------------------------------------------------- the merge
    def _merge(
        self,
        mp: Map,
        kf: KeyFrame,
        other: Map,
        c: int,
        res: LoopVerification,
        guard: AbstractContextManager[Any],
        t0: float,
    ) -> bool:
        """Merge ``mp`` into ``other`` at the verified match ``kf`` - ``c``; False when the
        maps changed meanwhile (a keyframe culled, another map active: abandoned)."""
        p = self.params
        with guard:
            live = mp is self.atlas.map and other in self.atlas.maps
            ck = other.keyframes.get(c)
            if not live or ck is None or kf.bad or kf.id not in mp.keyframes:
                self.rejected.append((kf.id, c, "maps changed during verification"))
                return False
            S = merge_transform(kf.T_wc, ck.T_wc, res.T_cur_cand)
            win_cur = [kf.id, *mp.covisible(kf.id, p.welding_neighbours)]
            win_old = [c, *other.covisible(c, p.welding_neighbours)]
            active_id, n_moved, old_ids = mp.map_id, other.n_keyframes, set(other.keyframes)
            self.closer.gba.abort()
            transform_map(mp, S)
            absorb_map(mp, other)
            reroot_tree(mp, kf.id, c)
            self.closer.loop_edges.append((c, kf.id))
            self.atlas.map_merged(other, S)
            n_fused = fuse_loop_points(mp, kf, ck, res.matches)
            n_fused += self._weld(mp, win_cur, win_old)
        self._welding_ba(mp, kf.id, old_ids if p.fix_old_side else set(), guard, old_ids)
        with guard:
            self.closer.start_global_ba(mp, kf.id, merged=True, run=p.global_ba)
            if self.closer.on_correction is not None:
                self.closer.on_correction()
        self.consistency.reset()
        ms = (time.perf_counter() - t0) * 1e3
        ev = MapMergedEvent(
            kf.id, c, active_id, mp.map_id, kf.frame_index, kf.timestamp,
            res.n_guided_inliers, n_fused, n_moved, ms, S,
        )
        self.events.append(ev)
        log.info(
            "map %d merged into map %d: keyframe %d (frame %d) recognised keyframe %d "
            "(%d inliers), %d points fused, %.0f ms",
            active_id, mp.map_id, kf.id, kf.frame_index, c, res.n_guided_inliers, n_fused, ms,
        )
        return True

    def _weld(self, mp: Map, win_cur: list[int], win_old: list[int]) -> int:
        """Fuse the duplicates of the two sides of the welding window (each side's points
        projected into the other side's keyframes) and reconnect covisibility; #fused."""
        def points(ids: list[int]) -> I64:
            got = [mp.keyframes[k].point_ids for k in ids if k in mp.keyframes]
            pts = np.concatenate(got) if got else np.zeros(0, np.int64)
            pts = np.unique(pts[pts >= 0])
            return pts[mp.alive[pts]]

        n = 0
        for targets, source in ((win_cur, win_old), (win_old, win_cur)):
            pts = points(source)
            for k in targets:
                if k in mp.keyframes and pts.size:
                    fused, added = fuse_points(
                        mp, mp.keyframes[k], pts, self.camera, self.params.fuse_radius
                    )
                    n += fused + added
        for k in {*win_cur, *win_old}:
            if k in mp.keyframes:
                mp.update_connections(k)
        return n

    def _welding_ba(
        self,
        mp: Map,
        kf_id: int,
        fixed: set[int],
        guard: AbstractContextManager[Any],
        old_ids: set[int],
    ) -> None:
        """Bundle-adjust the welding window (keyframes ``fixed`` held), then correct the rest
        of the active map (not ``old_ids``): snapshots locked, solves unlocked, write-backs
        locked."""
        if self.bundle_adjust is None:
            return
        p = self.params
        graph = None
        with guard:
            problem = None
            if kf_id in mp.keyframes:
                problem = window_problem(
                    mp, kf_id, p.ba_window,
                    inv_level_sigma2=self.inv_level_sigma2, iterations=p.ba_iterations,
                )
            if problem is not None and p.essential_graph:
                graph = _RestGraph.snapshot(mp, problem.kf_ids, old_ids,
                                            self.closer.params.strong_covis)
        if problem is not None and fixed:
            held = problem.kf_fixed | np.isin(problem.kf_ids, np.fromiter(fixed, np.int64))
            problem = None if held.all() else dataclasses.replace(problem, kf_fixed=held)
        if problem is None or problem.n_obs < 10:
            return
        try:
            result = self.bundle_adjust(self.camera, problem)
        except Exception as err:  # a failed BA must not stop mapping; the global BA follows
            log.warning("welding BA at keyframe %d failed: %s", kf_id, err)
            return
        rest_cw: dict[int, F64] = {}
        if graph is not None and graph.n_rest:
            t0 = time.perf_counter()
            big = len(graph.ids) >= self.closer.params.pose_graph_worker_keyframes
            rest_cw = graph.solve(problem.kf_ids, result.kf_poses_cw,
                                  self.closer.offload if big else None)
            log.info("merge: %d keyframes outside the welding window corrected through their "
                     "essential graph (%.0f ms)", len(rest_cw), (time.perf_counter() - t0) * 1e3)
        with guard:
            if graph is None:
                write_back(mp, problem, result, propagate=p.propagate)
                return
            write_back(mp, problem, result, propagate=False)
            kept = np.zeros(len(mp.alive), dtype=bool)
            kept[problem.point_ids] = True
            # the window and the old map as they are now; the rest corrected; keyframes made
            # meanwhile follow their spanning-tree parent
            new_cw = {k: mp.keyframes[k].T_cw for k in graph.ids.tolist()
                      if k in mp.keyframes and k not in rest_cw}
            new_cw |= {k: mp.keyframes[k].T_cw for k in old_ids if k in mp.keyframes}
            new_cw |= {k: T for k, T in rest_cw.items() if k in mp.keyframes}
            apply_keyframe_correction(mp, new_cw, kept)


@dataclass(frozen=True, eq=False)
class _RestGraph:
    """The essential graph of the active map's keyframes outside the welding window, with the
    window's keyframes as held anchors: copied under the lock before the welding BA."""

    ids: I64
    old_wc: F64
    ei: I64
    ej: I64
    kind: I64
    n_rest: int

    @staticmethod
    def snapshot(mp: Map, window: I64, old_ids: set[int], strong: int) -> _RestGraph:
        """Tree and covisibility (>= ``strong``) edges among the active map's keyframes."""
        active = [k for k in mp.keyframes if k not in old_ids]
        ids = np.array(sorted({*active, *window.tolist()} & set(mp.keyframes)), np.int64)
        pos = {int(k): i for i, k in enumerate(ids)}
        edges = [(pos[p], pos[c], EDGE_TREE) for c, p in mp.spanning_tree()
                 if c in pos and p in pos]
        tree = {(min(a, b), max(a, b)) for a, b, _ in edges}
        edges += [(pos[a], pos[b], EDGE_COVIS) for a, b, _ in mp.covisibility_edges(strong)
                  if a in pos and b in pos and (min(pos[a], pos[b]), max(pos[a], pos[b]))
                  not in tree]
        e = np.array(edges, np.int64).reshape(-1, 3)
        old_wc = invert(np.stack([mp.keyframes[int(k)].T_cw for k in ids]))
        n_rest = int((~np.isin(ids, window)).sum())
        return _RestGraph(ids, old_wc, e[:, 0], e[:, 1], e[:, 2], n_rest)

    def solve(self, window: I64, window_cw: F64,
              run: Callable[..., Any] | None = None) -> dict[int, F64]:
        """``T_cw`` of the rest after the pose graph, the window held at its BA poses."""
        rel = relative_poses(self.old_wc, self.ei, self.ej)
        init = self.old_wc.copy()
        at = np.searchsorted(self.ids, window)
        ok = (at < len(self.ids)) & (self.ids[np.minimum(at, len(self.ids) - 1)] == window)
        init[at[ok]] = invert(window_cw[ok])
        held = at[ok]
        args = (init, self.ei, self.ej, rel, self.kind, held)
        new_wc = (optimize_essential_graph(*args) if run is None
                  else np.asarray(run(optimize_essential_graph, *args), dtype=np.float64))
        rest = ~np.isin(self.ids, window)
        return {int(k): orthonormalize(invert(T))
                for k, T in zip(self.ids[rest], new_wc[rest], strict=True)}


def attach_map_merger(closer: LoopCloser, tracker: Any, seed: int | None = None) -> MapMerger:
    """A :class:`MapMerger` over ``tracker``'s maps, sharing ``closer``'s place index, run by
    the tracker's local mapper before loop closing (``seed``: a deterministic run's). The
    welding BA runs when the mapper's local BA does."""
    mapper = tracker.mapper
    solver = None
    if mapper.options.local_ba:
        from vslam.slam.backend.local_ba import bundle_adjust as solver
    params = MapMergeParams(seed=seed) if seed is not None else MapMergeParams()
    merger = MapMerger(
        closer.camera, closer, tracker, params, tracker.pyramid.inv_level_sigma2, solver
    )
    mapper.locking_hooks.insert(0, merger)
    return merger
