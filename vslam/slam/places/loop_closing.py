"""Loop closing at each new keyframe: place recognition, verification, essential-graph correction.

``LoopCloser`` is a keyframe hook (``closer(map, keyframe)``). As ORB-SLAM's LoopClosing it
indexes each keyframe's bag of words; once the map has enough keyframes it queries keyframes
sharing words but not covisible with the current one, scoring at least the current keyframe's
worst covisible neighbour, groups them by covisibility, requires the group to recur over three
consecutive keyframes, verifies the candidate geometrically (:func:`verify_loop`) and a
plausibility bound on the implied drift, then corrects: the current covisible group is moved by
the loop transform, the essential graph (spanning tree, covisibility >= 100, loop edges) is
optimised in gtsam, map points follow their reference keyframe and the loop's matched points are
fused; then a global bundle adjustment runs in a background process (:mod:`global_ba`) and is
merged into the map at a later keyframe, keeping what was tracked meanwhile. Stereo gives
metric scale, so poses are SE(3) (ORB-SLAM's Sim(3) with s = 1).

When tracking itself re-observes old map points (a slow revisit with little drift: the local
map reaches the old keyframes before any place candidate would), the old keyframes become
covisible with the current one and are excluded from detection, in ORB-SLAM3 too; the loop is
then closed in the map but its interior keeps the drift. The closer recognises such a return
(points re-observed after a long gap in their observations) and starts the same global BA.

Locking, as ORB-SLAM3: called with the map ``lock`` (local mapping passes its timed lock), the
closer holds it only for short structural steps: the detection query, a snapshot of what
verification needs (copies of the two keyframes' keypoints, 3-D points and poses), a snapshot
of the essential graph, and the write-back. Verification (RANSAC, guided matching) and the
pose-graph optimisation run unlocked; before the write-back the loop's keyframes are checked
to be still alive (culled meanwhile: the loop is abandoned) and keyframes and points created
meanwhile follow the correction through the spanning tree / their reference keyframe
(:func:`vslam.slam.backend.global_ba.apply_keyframe_correction`, shared with the global-BA merge).
gtsam holds the GIL for a whole solve, so a large essential graph (>= 100 keyframes by
default) is optimised in the mapper's worker process (``offload``). The essential graph
carries ORB-SLAM's loop connections: every keyframe of the current group to every keyframe
of the loop keyframe's covisible group.
"""

from __future__ import annotations

import contextlib
import logging
import time
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vslam.arrays import F64
from vslam.camera import StereoCamera
from vslam.slam.backend.global_ba import (
    GlobalBAMerge,
    GlobalBAParams,
    GlobalBundleAdjuster,
    apply_keyframe_correction,
)
from vslam.slam.backend.map import KeyFrame, Map
from vslam.slam.geometry import invert, orthonormalize, so3_log
from vslam.slam.places.loop_correction import EssentialGraph, essential_graph, fuse_loop_points
from vslam.slam.places.loop_verify import (
    LoopConsistency,
    LoopKeyframe,
    LoopVerification,
    LoopVerifyParams,
    loop_keyframe,
    verify_loop,
)
from vslam.slam.places.place_index import PlaceIndex
from vslam.slam.places.vocabulary import BowVector, Vocabulary

__all__ = ["EssentialGraph", "LoopClosedEvent", "LoopCloser", "LoopClosingParams"]

log = logging.getLogger(__name__)


#: Called while the closer does not hold the map lock, with (map, stage, current keyframe id,
#: loop keyframe id); stage is "verify" (candidates snapshot taken) or "pose_graph" (graph
#: snapshot taken, before the write-back). For tests and instrumentation.
UnlockedHook = Callable[[Map, str, int, int], None]


@dataclass(frozen=True, slots=True)
class LoopClosingParams:
    """Thresholds of loop detection and correction (ORB-SLAM's where it has one).

    ``min_keyframes``: no detection before the map has this many keyframes (issue 5: 12).
    ``keyframes_after_loop``: no detection this many keyframes after a loop (ORB-SLAM: 10).
    ``min_common_ratio``/``group_score_ratio``: DBoW2's 0.8 and 0.75 candidate filters;
    candidates whose covisible group touches the current keyframe's connected ones are skipped
    and at most ``max_candidates`` consistent ones are verified (ORB-SLAM3: 3).
    ``strong_covis``: covisibility weight of essential-graph edges (ORB-SLAM: 100).
    ``max_drift_fraction``/``drift_allowance_m``/``max_drift_rot_deg``: the loop's implied
    correction must be below ``allowance + fraction x distance travelled`` since the
    candidate (and the rotation below the bound): a guard against false loops (not ORB-SLAM).
    ``reassociation_*``: when tracking itself re-observes old map points (>= ``min_weight``
    points of the current keyframe were last seen >= ``min_path_m`` of travel back, from a
    keyframe closer than ``max_chord`` x that path, on ``consecutive`` keyframes in a row),
    the loop is closed in the map already and no place
    candidate survives the covisibility exclusion (ORB-SLAM3 behaves the same); the drift
    inside the loop is then spread by a global BA, as after a loop closure (not ORB-SLAM).
    Once per return: re-armed after ``consecutive`` keyframes without re-observation.
    ``pose_graph_worker_keyframes``: an essential graph this large is optimised in the
    worker process given as ``LoopCloser.offload`` (measured: gtsam holds the GIL for the
    whole solve, 30 ms at 200 keyframes, 56 ms at 400, 95 ms at 800; smaller ones solve in
    the mapper thread, unlocked). ``seed``: of the verification RANSAC (its re-fit uses
    ``seed + 1``); a deterministic run sets it from ``--seed``.
    """

    min_keyframes: int = 12
    keyframes_after_loop: int = 10
    min_consecutive: int = 3
    min_common_ratio: float = 0.8
    group_score_ratio: float = 0.75
    group_neighbours: int = 10
    max_candidates: int = 3
    strong_covis: int = 100
    max_drift_fraction: float = 0.1
    drift_allowance_m: float = 0.5
    max_drift_rot_deg: float = 10.0
    verify: LoopVerifyParams = field(default_factory=LoopVerifyParams)
    global_ba: GlobalBAParams = field(default_factory=GlobalBAParams)
    reassociation_ba: bool = True
    reassociation_min_path_m: float = 8.0
    reassociation_min_weight: int = 20
    reassociation_consecutive: int = 3
    reassociation_max_chord: float = 0.5
    pose_graph_worker_keyframes: int = 100
    seed: int = 0


@dataclass(frozen=True, slots=True)
class LoopClosedEvent:
    """A closed loop: current and matched keyframe ids, the correction and the evidence."""

    current_kf: int
    loop_kf: int
    correction_m: float
    correction_deg: float
    n_inliers: int
    n_fused: int
    ms: float


class LoopCloser:
    """Keyframe hook detecting, verifying and closing loops in the active map."""

    def __init__(
        self,
        camera: StereoCamera,
        vocabulary: Vocabulary | None = None,
        params: LoopClosingParams | None = None,
        on_correction: Callable[[], None] | None = None,
        offload: Callable[..., Any] | None = None,
    ) -> None:
        """``on_correction`` is called after the map was corrected (tracking refreshes poses);
        ``offload(fn, *args)`` runs a pose graph of >= ``pose_graph_worker_keyframes``
        keyframes in a worker process (the system passes the mapper's BA worker's ``run``;
        None: in this thread)."""
        self.camera = camera
        self.vocab = vocabulary if vocabulary is not None else Vocabulary.default()
        self.params = params or LoopClosingParams()
        self.index = PlaceIndex(self.vocab.n_words)
        self.consistency = LoopConsistency(self.params.min_consecutive)
        self.on_correction = on_correction
        self.events: list[LoopClosedEvent] = []
        self.rejected: list[tuple[int, int, str]] = []
        self.loop_edges: list[tuple[int, int]] = []
        self.place_query_ms: list[float] = []
        self.loop_ms: list[float] = []
        #: Per locked section (``loop_*``), each hold of the map lock (ms).
        self.lock_ms: dict[str, list[float]] = {}
        #: Unlocked work per loop attempt (ms): "verify" per candidate, "pose_graph" per loop.
        self.unlocked_ms: dict[str, list[float]] = {}
        #: Called between the snapshot and the write-back, lock released (tests).
        self.unlocked_hook: UnlockedHook | None = None
        self.offload = offload
        self._last_loop_kf = -(10**9)
        self._reassoc_streak = 0
        self._reassoc_armed = True
        self._reassoc_quiet = 0
        #: (keyframe id, oldest re-observed keyframe id) of each re-association global BA.
        self.reassociations: list[tuple[int, int]] = []
        self.gba = GlobalBundleAdjuster(camera, self.params.global_ba)
        self._gba_map: Map | None = None

    @contextlib.contextmanager
    def _locked(self, lock: AbstractContextManager[Any], stage: str) -> Iterator[None]:
        """Hold ``lock`` for one short section labelled ``stage`` (timed, and named on a lock
        that records holds per stage, as local mapping's)."""
        if hasattr(lock, "stage"):
            lock.stage = stage
        with lock:
            t0 = time.perf_counter()
            try:
                yield
            finally:
                self.lock_ms.setdefault(stage, []).append((time.perf_counter() - t0) * 1e3)

    def _unlocked(self, mp: Map, stage: str, kf_id: int, loop_id: int) -> None:
        """Call :attr:`unlocked_hook` (the lock is not held here)."""
        if self.unlocked_hook is not None:
            self.unlocked_hook(mp, stage, kf_id, loop_id)

    @property
    def global_ba_merges(self) -> list[GlobalBAMerge]:
        """Global bundle adjustments merged into the map so far."""
        return self.gba.merges

    def close(self, mp: Map | None = None, wait: float = 0.0) -> GlobalBAMerge | None:
        """End of run: merge a global BA still running into ``mp`` (waiting up to ``wait`` s
        for it), then release its worker. The merge, if any, is returned."""
        merged = None
        if mp is not None and mp is self._gba_map and self.gba.running:
            merged = self.gba.poll(mp, wait)
            if merged is not None and self.on_correction is not None:
                self.on_correction()
        self.gba.close()
        return merged

    @property
    def loops_closed(self) -> int:
        """Loops closed so far."""
        return len(self.events)

    # ----------------------------------------------------------------- hook
    def __call__(
        self, mp: Map, kf: KeyFrame, lock: AbstractContextManager[Any] | None = None
    ) -> None:
        """Process a new keyframe of ``mp``: index it, maybe detect, verify and close a loop.

        ``lock``: the map lock, taken only for short sections (verification and the pose
        graph run without it); None when the caller already holds it (or runs alone)."""
        guard: AbstractContextManager[Any] = lock if lock is not None else contextlib.nullcontext()
        t0 = time.perf_counter()
        with self._locked(guard, "loop_merge_gba"):
            self._merge_global_ba(mp)
        bow = self.vocab.keyframe_bow(kf)
        try:
            with self._locked(guard, "loop_detect"):
                cands = [] if kf.bad else self._detect(mp, kf, bow)
            self.place_query_ms.append((time.perf_counter() - t0) * 1e3)
            n_loops = len(self.events)
            if cands:
                self._verify_and_close(mp, kf, cands, t0, guard)
            if len(self.events) == n_loops:
                with self._locked(guard, "loop_reassociation"):
                    if not kf.bad:
                        self._check_reassociation(mp, kf)
        finally:
            self.index.add(kf.id, bow)

    # ----------------------------------------------------------------- re-association
    def _check_reassociation(self, mp: Map, kf: KeyFrame) -> None:
        """Start a global BA when tracking has re-observed old map points for a few keyframes
        in a row (a loop closed by tracking, which leaves the drift inside the loop)."""
        p = self.params
        if not p.reassociation_ba or p.global_ba.mode == "off":
            return
        old = self._far_neighbours(mp, kf)
        if not old:  # a return episode (or a loop's) ends after a quiet stretch of keyframes
            self._reassoc_streak = 0
            self._reassoc_quiet += 1
            if self._reassoc_quiet >= p.reassociation_consecutive:
                self._reassoc_armed = True
            return
        self._reassoc_quiet = 0
        self._reassoc_streak += 1
        if not self._reassoc_armed or self._reassoc_streak < p.reassociation_consecutive:
            return
        if self.gba.running:
            return
        if kf.id < self._last_loop_kf + p.keyframes_after_loop:
            return
        if self.gba.start(mp, kf.id):
            self._gba_map = mp
            self._last_loop_kf = kf.id
            self._reassoc_armed = False  # once per return: lap 2 re-observes lap 1 throughout
            self.reassociations.append((kf.id, min(old)))
            log.info(
                "keyframe %d re-observes keyframes %s (>= %.0f m of travel back): global BA",
                kf.id,
                sorted(old)[:5],
                p.reassociation_min_path_m,
            )
            if p.global_ba.mode == "inline":
                self._merge_global_ba(mp)

    def _far_neighbours(self, mp: Map, kf: KeyFrame) -> list[int]:
        """Old keyframes whose points ``kf`` re-observes after a gap: points of ``kf`` whose
        observers, ordered along the keyframe trajectory, skip at least the minimum path length
        (seen, then not seen for that long, then seen again). [] unless >= the weight bar.

        A point seen continuously (a far facade passing by a side-looking camera) has no gap,
        so long-lived covisibility alone does not count; nor does a point lost and re-found
        further along a drive (the current keyframe must be back near the earlier observer:
        straight distance <= ``reassociation_max_chord`` x the path between). Only a return.
        """
        p = self.params
        pts = kf.point_ids[kf.point_ids >= 0]
        pts = pts[mp.alive[pts]]
        if pts.size < p.reassociation_min_weight:
            return []
        ids = np.array(sorted(k for k in mp.keyframes if k <= kf.id), dtype=np.int64)
        c = np.stack([mp.keyframes[int(k)].center for k in ids])
        cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(c, axis=0), axis=1))])
        n = mp.n_obs_rows
        mask = np.zeros(len(mp.alive), dtype=bool)
        mask[pts] = True
        rows = np.flatnonzero(mp.obs_alive[:n] & mask[mp.obs_pt[:n]])
        okf, opt = mp.obs_kf[rows], mp.obs_pt[rows]
        pos = np.searchsorted(ids, okf)
        live = (pos < len(ids)) & (ids[np.minimum(pos, len(ids) - 1)] == okf)
        okf, opt, dist = okf[live], opt[live], cum[pos[live]]
        order = np.lexsort((dist, opt))
        okf, opt, dist, opos = okf[order], opt[order], dist[order], pos[live][order]
        gap = np.diff(dist)
        jump = (opt[1:] == opt[:-1]) & (gap >= p.reassociation_min_path_m)
        # A return, not a point merely lost and re-found further on: the current keyframe is
        # back near the earlier observer (straight distance well below the path between).
        here = c[-1] if ids[-1] == kf.id else kf.center
        near = np.linalg.norm(c[opos[:-1]] - here, axis=1) <= p.reassociation_max_chord * gap
        jump &= near
        if np.unique(opt[1:][jump]).size < p.reassociation_min_weight:
            return []
        return np.unique(okf[:-1][jump]).tolist()

    def _merge_global_ba(self, mp: Map) -> None:
        """Write a finished background global BA into the map it was started on."""
        if not self.gba.running:
            return
        if mp is not self._gba_map:  # a new map was started: the result is for the old one
            self.gba.abort()
            return
        if self.gba.poll(mp) is not None and self.on_correction is not None:
            self.on_correction()

    # ----------------------------------------------------------------- detection
    def _detect(self, mp: Map, kf: KeyFrame, bow: BowVector) -> list[int]:
        """Consistent loop candidates for ``kf`` (DBoW2 scoring, ORB-SLAM grouping)."""
        p = self.params
        if mp.n_keyframes < p.min_keyframes or len(self.index) == 0:
            self.consistency.reset()
            return []
        if kf.id < self._last_loop_kf + p.keyframes_after_loop:
            self.consistency.reset()
            return []
        score, common = self.index.scores(bow)
        row_kf, alive = self.index.row_keyframes()
        in_map = alive & np.isin(row_kf, np.fromiter(mp.keyframes, np.int64, mp.n_keyframes))
        connected = set(mp.covis.get(kf.id, {})) | {kf.id}
        conn_rows = np.isin(row_kf, np.fromiter(connected, np.int64, len(connected)))
        # the worst score among the covisible neighbours is the bar (ORB-SLAM's minScore)
        nb = in_map & conn_rows & (row_kf != kf.id)
        if not nb.any():
            self.consistency.reset()
            return []
        min_score = float(score[nb].min())
        ok = in_map & ~conn_rows & (common > 0)
        if not ok.any():
            self.consistency.reset()
            return []
        max_common = int(common[ok].max())
        ok &= (common >= p.min_common_ratio * max_common) & (score >= min_score) & (score > 0)
        rows = np.flatnonzero(ok)
        if rows.size == 0:
            self.consistency.reset()
            return []
        cand_score = dict(zip(row_kf[rows].tolist(), score[rows].tolist(), strict=True))
        # group scores: a candidate plus its best covisible keyframes that also scored
        groups: list[tuple[float, int, list[int]]] = []
        for c in cand_score:
            nbs = mp.covisible(c, p.group_neighbours)
            if connected.intersection(nbs):
                continue  # ORB-SLAM3: the candidate's group touches the current one's
            members = [c, *[n for n in nbs if n in cand_score]]
            acc = float(sum(cand_score[m] for m in members))
            best = max(members, key=cand_score.__getitem__)
            groups.append((acc, best, [c, *nbs]))
        if not groups:
            self.consistency.reset()
            return []
        best_acc = max(g[0] for g in groups)
        chosen: dict[int, list[int]] = {}
        acc_of: dict[int, float] = {}
        for acc, best, members in sorted(groups, key=lambda g: -g[0]):
            if acc >= p.group_score_ratio * best_acc and best not in chosen:
                chosen[best] = members
                acc_of[best] = acc
        ready = self.consistency.update(list(chosen.items()))
        # verify the best few (ORB-SLAM3 takes 3): each verification costs a full match
        ready.sort(key=lambda k: -acc_of.get(k, 0.0))
        return ready[: p.max_candidates]

    # ----------------------------------------------------------------- verification
    def _loop_keyframe(self, mp: Map, kf: KeyFrame) -> LoopKeyframe:
        """Keypoints of ``kf`` with 3-D points in its camera (:func:`loop_keyframe`)."""
        return loop_keyframe(self.camera, mp, kf)

    def _travelled(self, mp: Map, a: int, b: int) -> float:
        """Path length of the keyframe centres from keyframe id ``a`` to ``b`` (by id)."""
        ids = [k for k in sorted(mp.keyframes) if a <= k <= b]
        if len(ids) < 2:
            return 0.0
        c = np.stack([mp.keyframes[k].center for k in ids])
        return float(np.linalg.norm(np.diff(c, axis=0), axis=1).sum())

    def _verify_and_close(
        self,
        mp: Map,
        kf: KeyFrame,
        cands: list[int],
        t0: float,
        guard: AbstractContextManager[Any],
    ) -> None:
        """Verify the candidates on snapshots (unlocked), close the first accepted loop."""
        with self._locked(guard, "loop_snapshot"):
            if kf.bad or kf.id not in mp.keyframes:
                return
            cur = self._loop_keyframe(mp, kf)
            T_wc_cur = kf.T_wc.copy()
            snaps = [
                (c, self._loop_keyframe(mp, ck), ck.T_wc.copy(), self._travelled(mp, c, kf.id))
                for c in cands
                if (ck := mp.keyframes.get(c)) is not None
            ]
        for c, cand, T_wc_cand, travelled in snaps:
            self._unlocked(mp, "verify", kf.id, c)
            tv = time.perf_counter()
            res = verify_loop(
                self.camera, cur, cand, params=self.params.verify, seed=self.params.seed
            )
            self.unlocked_ms.setdefault("verify", []).append((time.perf_counter() - tv) * 1e3)
            if not res.accepted:
                self.rejected.append((kf.id, c, res.reason))
                log.debug("loop %d-%d rejected: %s", kf.id, c, res.reason)
                continue
            d_t, d_r = self._plausible(kf.id, c, res, T_wc_cur, T_wc_cand, travelled)
            if d_t is None:
                continue
            n_fused = self._close(mp, kf, c, res, guard)
            if n_fused is None:
                continue
            self._closed(mp, kf, c, res, (d_t, d_r), n_fused, t0, guard)
            return

    def _plausible(
        self,
        kf_id: int,
        c: int,
        res: LoopVerification,
        T_wc_cur: F64,
        T_wc_cand: F64,
        travelled: float,
    ) -> tuple[float, float] | tuple[None, None]:
        """The loop's implied correction (m, deg), or (None, None) when it is above the drift
        bound for the distance ``travelled`` since the candidate (rejected, recorded)."""
        p = self.params
        # corrected current pose: T_wc_cur' = T_wc_cand · T_cur_cand^-1
        T_wc_new = orthonormalize(T_wc_cand @ invert(res.T_cur_cand))
        corr = invert(T_wc_cur) @ T_wc_new
        d_t = float(np.linalg.norm(T_wc_new[:3, 3] - T_wc_cur[:3, 3]))
        d_r = float(np.degrees(np.linalg.norm(so3_log(corr[:3, :3]))))
        bound = p.drift_allowance_m + p.max_drift_fraction * travelled
        if d_t > bound or d_r > p.max_drift_rot_deg:
            reason = f"correction {d_t:.2f} m / {d_r:.1f} deg above {bound:.2f} m"
            self.rejected.append((kf_id, c, reason))
            log.info("loop %d-%d rejected: %s", kf_id, c, reason)
            return None, None
        return d_t, d_r

    def _close(
        self,
        mp: Map,
        kf: KeyFrame,
        c: int,
        res: LoopVerification,
        guard: AbstractContextManager[Any],
    ) -> int | None:
        """Snapshot the essential graph, optimise it unlocked, write it back and fuse the
        loop's points; #points fused, None when a keyframe was culled meanwhile (abandoned)."""
        with self._locked(guard, "loop_graph"):
            graph = None
            if self._alive(mp, kf.id, c):
                # from the live candidate pose (the same unless moved meanwhile)
                T_wc_new = orthonormalize(mp.keyframes[c].T_wc @ invert(res.T_cur_cand))
                graph = self._essential_graph(mp, kf, c, T_wc_new)
        if graph is None:
            self._abandon(kf.id, c, "keyframe culled during verification")
            return None
        tp = time.perf_counter()
        big = len(graph.kf_ids) >= self.params.pose_graph_worker_keyframes
        new_wc = graph.optimize(self.offload if big else None)
        self.unlocked_ms.setdefault("pose_graph", []).append((time.perf_counter() - tp) * 1e3)
        self._unlocked(mp, "pose_graph", kf.id, c)
        n_fused = None
        with self._locked(guard, "loop_apply"):
            if self._alive(mp, kf.id, c):
                self.gba.abort()  # ORB-SLAM: a new loop stops the running global BA
                n_fused = self._apply(mp, kf, mp.keyframes[c], graph, new_wc, res)
                self._last_loop_kf = kf.id
                self._reassoc_armed = False  # the loop's fusion re-observes the loop kf
                self.consistency.reset()
                if self.on_correction is not None:
                    self.on_correction()
        if n_fused is None:
            self._abandon(kf.id, c, "keyframe culled during the pose graph")
        return n_fused

    def _closed(
        self,
        mp: Map,
        kf: KeyFrame,
        c: int,
        res: LoopVerification,
        correction: tuple[float, float],
        n_fused: int,
        t0: float,
        guard: AbstractContextManager[Any],
    ) -> None:
        """Record a closed loop and start the global BA it calls for."""
        d_t, d_r = correction
        ms = (time.perf_counter() - t0) * 1e3
        self.loop_ms.append(ms)
        ev = LoopClosedEvent(kf.id, c, d_t, d_r, res.n_guided_inliers, n_fused, ms)
        self.events.append(ev)
        log.info(
            "loop closed: keyframe %d with %d (%d inliers), correction %.3f m %.2f deg",
            kf.id,
            c,
            res.n_guided_inliers,
            d_t,
            d_r,
        )
        with self._locked(guard, "loop_start_gba"):
            self.start_global_ba(mp, kf.id)

    def start_global_ba(self, mp: Map, kf_id: int, *, merged: bool = False, run: bool = True
                        ) -> None:
        """Start the global BA a loop (or a map merge, ``merged``: no loop detection for a
        while, as after a loop) calls for (``run``); under the map lock."""
        if merged:
            self.gba.abort()
            self._last_loop_kf = kf_id
            self._reassoc_armed = False
            self.consistency.reset()
        if run and self.gba.start(mp, kf_id):
            self._gba_map = mp
            if self.params.global_ba.mode == "inline":
                self._merge_global_ba(mp)

    @staticmethod
    def _alive(mp: Map, kf_id: int, loop_id: int) -> bool:
        """Both keyframes of a loop are still in the map (culling may have removed one)."""
        return all(k in mp.keyframes and not mp.keyframes[k].bad for k in (kf_id, loop_id))

    def _abandon(self, kf_id: int, loop_id: int, reason: str) -> None:
        """Drop a verified loop whose keyframes are gone (ORB-SLAM3 checks isBad the same)."""
        self.rejected.append((kf_id, loop_id, reason))
        log.info("loop %d-%d abandoned: %s", kf_id, loop_id, reason)

    # ----------------------------------------------------------------- correction
    def _essential_graph(
        self, mp: Map, kf: KeyFrame, loop_id: int, T_wc_new: F64
    ) -> EssentialGraph:
        """The loop's essential graph with this closer's loop edges and parameters."""
        p = self.params
        return essential_graph(
            mp, kf, loop_id, T_wc_new, self.loop_edges, p.strong_covis, p.group_neighbours
        )

    def _apply(
        self,
        mp: Map,
        kf: KeyFrame,
        loop_kf: KeyFrame,
        graph: EssentialGraph,
        new_wc: F64,
        res: LoopVerification,
    ) -> int:
        """Write an optimised essential graph into the live map (under the lock) and fuse the
        loop's matched points; #points fused.

        Keyframes of the graph still alive take the optimised pose; keyframes created since
        the snapshot follow their spanning-tree parent and every live point its reference
        keyframe (:func:`apply_keyframe_correction`); culled ones are simply absent."""
        self.loop_edges.append((loop_kf.id, kf.id))
        new_cw = {
            int(k): orthonormalize(invert(new_wc[i]))
            for i, k in enumerate(graph.kf_ids.tolist())
            if k in mp.keyframes
        }
        apply_keyframe_correction(mp, new_cw)
        n_fused = fuse_loop_points(mp, kf, loop_kf, res.matches)
        for k in {kf.id, loop_kf.id, *graph.group}:
            if k in mp.keyframes:
                mp.update_connections(k)
        return n_fused
