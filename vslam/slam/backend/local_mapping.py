"""Local mapping beside tracking, as ORB-SLAM's LocalMapping thread: one keyframe at a time.

For each new keyframe (in order): cull recent map points, triangulate new points with the
covisible keyframes, fuse duplicates with the neighbours, run a gtsam local bundle adjustment,
cull redundant keyframes (these three only when no other keyframe is queued, as ORB-SLAM),
index the keyframe for relocalisation and call the back-end hooks (loop closing).

With ``threaded`` (the default) this runs in a background thread; the map lock is held only
for short structural updates (one neighbour, one culling check, the write-back), and the
bundle adjustment is optimised from a snapshot outside the lock, in the worker process of
:mod:`vslam.slam.backend.ba_worker` (gtsam holds the GIL while it optimises), stopped by
:meth:`LocalMapper.close`. The relocalisation index is
:mod:`vslam.slam.backend.keyframe_db`.
Synchronous mode runs the same steps at the keyframe (BA in-process), for deterministic
tests.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from contextlib import AbstractContextManager
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from vslam.arrays import I64
from vslam.camera import StereoCamera
from vslam.slam.backend.ba_problem import BackendUnavailableError, window_problem, write_back
from vslam.slam.backend.ba_worker import BAWorker
from vslam.slam.backend.keyframe_db import KeyframeDatabase
from vslam.slam.backend.map import KeyFrame, Map
from vslam.slam.constants import (
    CHI2_MONO_95_FUSE,
    CHI2_STEREO_95_FUSE,
    MAX_DIST_FACTOR,
    MIN_DIST_FACTOR,
    MIN_VIEW_COS,
)
from vslam.slam.frontend.frame import Pyramid
from vslam.slam.frontend.matching import TH_LOW, search_by_projection

__all__ = [
    "KeyframeHook",
    "LocalMapper",
    "LocalMappingOptions",
    "LockingKeyframeHook",
    "fuse_points",
    "fuse_with_neighbours",
]

log = logging.getLogger(__name__)


class KeyframeHook(Protocol):
    """A back-end step local mapping calls after each processed keyframe, under the map
    lock: ``hook(map, keyframe)``."""

    def __call__(self, mp: Map, kf: KeyFrame, /) -> None:
        """Act on the new keyframe (the map is consistent and locked)."""


class LockingKeyframeHook(Protocol):
    """A back-end step called after the :class:`KeyframeHook` ones, outside the map lock, as
    ``hook(map, keyframe, lock)``: it takes the lock itself for short sections (loop
    closing, whose pose graph must not stall tracking)."""

    def __call__(self, mp: Map, kf: KeyFrame, lock: AbstractContextManager[Any], /) -> None:
        """Act on the new keyframe, taking ``lock`` around each change of the map."""


@dataclass(frozen=True, slots=True)
class LocalMappingOptions:
    """What local mapping does and how; defaults follow ORB-SLAM3 (stereo).

    ``threaded``: run in a background thread (else inline at each keyframe, deterministic).
    ``ba_window``: covisible keyframes optimised with the new one; ``ba_iterations`` for the
    first pass. ``fuse_neighbours``/``fuse_second_neighbours``: first- and second-level
    neighbours searched for duplicates. ``keyframe_redundancy``/``redundant_observers``: a
    keyframe whose close points are ≥ 90 % seen by ≥ 3 other keyframes is culled, checked among
    at most ``cull_candidates`` covisible keyframes. ``max_queue``: tracking inserts no
    keyframe while this many wait (ORB-SLAM: 3). ``place_index``: keep a bag-of-words index of
    the keyframes for relocalisation (needs the default vocabulary). ``ba_process``: with
    ``threaded``, optimise in a worker process (gtsam holds the GIL while optimising).
    ``backpressure``: tracking inserts a needed keyframe even while the mapper is busy, and
    waits (outside the map lock) only when ``max_queue`` keyframes are already queued, so the
    keyframes chosen do not depend on machine load; False is ORB-SLAM's rule (a busy mapper
    gets a keyframe only on weak tracking or after ``fps`` frames; a full queue drops it).
    """

    threaded: bool = True
    local_ba: bool = True
    ba_window: int = 10
    ba_iterations: int = 10
    triangulate: bool = True
    triangulation_neighbours: int = 6
    fuse: bool = True
    fuse_neighbours: int = 10
    fuse_second_neighbours: int = 5
    cull_points: bool = True
    cull_keyframes: bool = True
    keyframe_redundancy: float = 0.9
    redundant_observers: int = 3
    cull_candidates: int = 20
    max_queue: int = 3
    place_index: bool = True
    ba_process: bool = True
    backpressure: bool = True


# ----------------------------------------------------------------------------- fusion
def fuse_points(
    mp: Map, kf: KeyFrame, pts: I64, camera: StereoCamera, th: float = 3.0
) -> tuple[int, int]:
    """ORB-SLAM's Fuse: project map points into ``kf``; a match (descriptor ≤ TH_LOW within
    ``th``·scale px, predicted octave, χ² below the 95 % bound) to a feature that already has a
    point fuses the two (the one with fewer observations dies), to a free feature adds an
    observation. Returns (#fused, #observations added)."""
    pts = np.unique(np.asarray(pts, np.int64))
    pts = pts[mp.alive[pts]]
    own = kf.point_ids[kf.point_ids >= 0]
    pts = pts[~mp.point_mask(own)[pts]] if own.size else pts
    if pts.size == 0:
        return 0, 0
    R, t = kf.T_cw[:3, :3], kf.T_cw[:3, 3]
    pw = mp.pos[pts]
    proj, ok = camera.project_visible(pw @ R.T + t)
    po = pw - kf.center
    dist = np.linalg.norm(po, axis=1)
    ok &= dist >= MIN_DIST_FACTOR * mp.min_dist[pts]
    ok &= dist <= MAX_DIST_FACTOR * mp.max_dist[pts]
    ok &= np.einsum("ij,ij->i", po, mp.normals(pts)) >= MIN_VIEW_COS * dist
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return 0, 0
    pts, proj, dist = pts[idx], proj[idx], dist[idx]
    level = mp.predict_level(pts, dist)
    radius = th * mp.pyramid.scale_factors[level]
    pi, fi, _ = search_by_projection(
        kf.xy,
        kf.octave,
        kf.descriptors,
        proj[:, :2],
        radius,
        mp.desc[pts],
        level - 1,
        level,
        th=TH_LOW,
    )
    if pi.size == 0:
        return 0, 0
    # reprojection χ² (stereo: u, v, u_right) at the feature's octave
    e2 = np.sum((proj[pi, :2] - kf.xy[fi]) ** 2, axis=1)
    ur = kf.u_right[fi]
    stereo = ur >= 0
    e2 = e2 + np.where(stereo, (proj[pi, 2] - ur) ** 2, 0.0)
    chi2 = e2 * mp.pyramid.inv_level_sigma2[kf.octave[fi]]
    good = chi2 <= np.where(stereo, CHI2_STEREO_95_FUSE, CHI2_MONO_95_FUSE)
    pi, fi = pi[good], fi[good]
    p_new = pts[pi]
    existing = kf.point_ids[fi]
    has = existing >= 0
    has[has] = mp.alive[existing[has]]
    # a free feature: the projected point gains an observation
    free = ~has & (existing < 0)
    n_before = int((kf.point_ids >= 0).sum())
    mp.add_observations(kf, fi[free], p_new[free])
    n_added = int((kf.point_ids >= 0).sum()) - n_before
    # a feature with a point: keep whichever point is observed more
    a, b = existing[has], p_new[has]
    a_wins = mp.n_obs[a] > mp.n_obs[b]
    old = np.where(a_wins, b, a)
    new = np.where(a_wins, a, b)
    n_fused = mp.replace_points(old, new)
    return n_fused, n_added


def fuse_with_neighbours(
    mp: Map,
    kf: KeyFrame,
    camera: StereoCamera,
    n_first: int = 10,
    n_second: int = 5,
    lock: AbstractContextManager[Any] | None = None,
) -> int:
    """ORB-SLAM's SearchInNeighbors: fuse ``kf``'s points into its first- and second-level
    neighbours and theirs into ``kf``; #points fused. With ``lock``, each target is one short
    locked section."""
    guard: AbstractContextManager[Any] = lock if lock is not None else threading.RLock()
    with guard:
        first = mp.covisible(kf.id, n_first)
        targets = list(first)
        seen = {kf.id, *first}
        for k in first:
            for k2 in mp.covisible(k, n_second):
                if k2 not in seen:
                    seen.add(k2)
                    targets.append(k2)
    fused = 0
    for tid in targets:
        with guard:
            other = mp.keyframes.get(tid)
            if other is None or kf.bad:
                continue
            own = kf.point_ids[kf.point_ids >= 0]
            fused += fuse_points(mp, other, own, camera)[0]
    with guard:
        if kf.bad:
            return fused
        cands = [mp.keyframes[t].point_ids for t in targets if t in mp.keyframes]
        if cands:
            pts = np.concatenate(cands)
            fused += fuse_points(mp, kf, pts[pts >= 0], camera)[0]
        mp.update_connections(kf.id)
    return fused


def _local_ba_solver() -> Callable[..., Any]:
    """The gtsam bundle-adjustment solver; local BA was asked for, so a missing gtsam is an
    error that says so (not a silent map without BA)."""
    try:
        from vslam.slam.backend.local_ba import bundle_adjust
    except ImportError as err:
        raise BackendUnavailableError(
            f"local BA: needs gtsam, which cannot be imported ({err}); "
            "install gtsam or turn local BA off"
        ) from err
    return bundle_adjust


# ----------------------------------------------------------------------------- the mapper
class _TimedLock:
    """The map lock as a context manager that records the longest hold (ms)."""

    def __init__(self, lock: Any, by_stage: dict[str, list[float]] | None = None) -> None:
        self.lock = lock
        self.max_ms = 0.0
        self._t0 = 0.0
        #: Label of the next sections; their longest hold per keyframe goes to ``by_stage``.
        self.stage = ""
        self._by_stage = by_stage
        self._stage_max: dict[str, float] = {}

    def done(self) -> None:
        """Record this keyframe's longest hold per stage."""
        if self._by_stage is not None:
            for k, v in self._stage_max.items():
                self._by_stage.setdefault(k, []).append(v)

    def __enter__(self) -> _TimedLock:
        self.lock.acquire()
        self._t0 = time.perf_counter()
        return self

    def __exit__(self, *exc: object) -> None:
        ms = (time.perf_counter() - self._t0) * 1e3
        self.lock.release()
        self.max_ms = max(self.max_ms, ms)
        self._stage_max[self.stage] = max(self._stage_max.get(self.stage, 0.0), ms)


class LocalMapper:
    """Processes new keyframes in order (thread or inline) and calls the back-end hooks."""

    def __init__(
        self,
        camera: StereoCamera,
        pyramid: Pyramid,
        th_depth: float,
        hooks: list[KeyframeHook] | None = None,
        options: LocalMappingOptions | None = None,
        lock: Any = None,
        database: KeyframeDatabase | None = None,
        *,
        locking_hooks: list[LockingKeyframeHook] | None = None,
        worker: BAWorker | None = None,
    ) -> None:
        """``hooks`` run under the map lock after each keyframe, then ``locking_hooks``
        (loop closing) outside it; ``worker`` is the BA worker process, shared with the
        hooks that offload solves to it (one of its own by default: in a process when
        ``threaded`` and ``ba_process``)."""
        self.camera = camera
        self.pyramid = pyramid
        self.th_depth = th_depth
        self.hooks: list[KeyframeHook] = list(hooks or [])
        self.locking_hooks: list[LockingKeyframeHook] = list(locking_hooks or [])
        self.options = options or LocalMappingOptions()
        self.lock = lock if lock is not None else threading.RLock()
        self.database = database
        opt = self.options
        self.worker = worker if worker is not None else BAWorker(opt.threaded and opt.ba_process)
        #: The bundle-adjustment solver (``bundle_adjust``) when ``local_ba`` is on.
        self._ba: Callable[..., Any] | None = _local_ba_solver() if self.options.local_ba else None
        self._queue: queue.Queue[tuple[Map, KeyFrame] | None] = queue.Queue()
        self._busy = False
        self._abort = False
        self._error: BaseException | None = None
        self._thread: threading.Thread | None = None
        # figures
        self.ba_ms: list[float] = []
        self.process_ms: list[float] = []
        self.max_lock_ms: list[float] = []
        #: Per stage, the longest map-lock hold of each keyframe (ms).
        self.lock_ms_by_stage: dict[str, list[float]] = {}
        self.created_points = 0
        self.culled_points = 0
        self.fused_points = 0
        self.culled_keyframes = 0
        self.processed = 0
        if self.options.threaded:
            self._thread = threading.Thread(target=self._run, name="local-mapping", daemon=True)
            self._thread.start()
            if self._ba is not None:
                self.worker.warm()

    # ----------------------------------------------------------------- tracking side
    @property
    def idle(self) -> bool:
        """No keyframe waiting or being processed (ORB-SLAM's AcceptKeyFrames)."""
        return not self._busy and self._queue.empty()

    @property
    def queue_len(self) -> int:
        """Keyframes waiting."""
        return self._queue.qsize()

    def interrupt_ba(self) -> None:
        """Tracking has a new keyframe: skip the rest of the running bundle adjustment."""
        self._abort = True
        self.worker.set_abort()

    def insert(self, mp: Map, kf: KeyFrame) -> None:
        """A new keyframe (already in ``mp`` with its tracked and stereo points)."""
        if self._thread is None:
            self.process(mp, kf)
        else:
            self._busy = True
            self._queue.put((mp, kf))

    def wait_for_room(self) -> float:
        """With ``backpressure``: block until fewer than ``max_queue`` keyframes wait (call
        without holding the map lock); ms waited."""
        if self._thread is None or not self.options.backpressure:
            return 0.0
        t0 = time.perf_counter()
        while self._queue.qsize() >= self.options.max_queue and self._thread.is_alive():
            time.sleep(0.002)
        return (time.perf_counter() - t0) * 1e3

    def flush(self) -> None:
        """Wait until every inserted keyframe is processed."""
        if self._thread is not None:
            self._queue.join()
        if self._error is not None:
            err, self._error = self._error, None
            raise RuntimeError("local mapping failed") from err

    def close(self) -> None:
        """Finish the queue, stop the thread and the BA worker."""
        if self._thread is not None and self._thread.is_alive():
            self._queue.join()
            self._queue.put(None)
            self._thread.join(timeout=30.0)
        self._thread = None
        self.shutdown()

    def shutdown(self) -> None:
        """Stop without waiting for queued keyframes (also the owner's finaliser)."""
        if self._thread is not None and self._thread.is_alive():
            self._queue.put(None)
        self.worker.shutdown()

    # ----------------------------------------------------------------- mapper side
    def _run(self) -> None:
        while True:
            item = self._queue.get()
            try:
                if item is None:
                    return
                self._busy = True
                self.process(*item)
            except BaseException as err:  # never kill the thread; report on flush
                log.exception("local mapping failed at a keyframe")
                self._error = err
            finally:
                self._busy = not self._queue.empty()
                self._queue.task_done()

    def process(self, mp: Map, kf: KeyFrame) -> None:
        """All local-mapping steps for one keyframe, then the hooks."""
        opt = self.options
        t_start = time.perf_counter()
        guard = _TimedLock(self.lock, self.lock_ms_by_stage)
        self._abort = False
        self.worker.clear_abort()
        guard.stage = "cull_points"
        with guard:
            if kf.bad or kf.id not in mp.keyframes:
                return
            # 1. recent map points that tracking rarely finds
            if opt.cull_points:
                self.culled_points += mp.cull_recent_points(kf.id)
            nbs = mp.covisible(kf.id, opt.triangulation_neighbours) if opt.triangulate else []
        # 2. new points by triangulation with each neighbour
        guard.stage = "triangulate"
        if nbs:
            self._triangulate(mp, kf, nbs, guard)
        # 3. duplicates with the neighbours; as ORB-SLAM, fusion, BA and keyframe culling wait
        #    while more keyframes are queued, so a mapper that fell behind catches up
        guard.stage = "fuse"
        if opt.fuse and self._queue.empty():
            self.fused_points += fuse_with_neighbours(
                mp, kf, self.camera, opt.fuse_neighbours, opt.fuse_second_neighbours, guard
            )
        # 4. local BA: snapshot under the lock, optimise outside, write back what is alive
        guard.stage = "local_ba"
        if self._ba is not None and self._queue.empty():
            self._local_ba(mp, kf, guard)
        # 5. redundant keyframes among the covisible ones (never the first or unprocessed)
        guard.stage = "cull_keyframes"
        if opt.cull_keyframes and self._queue.empty():
            self._cull_keyframes(mp, kf, guard)
        # 6. index for relocalisation, hooks (loop closing) on a consistent map, compaction
        guard.stage = "hooks"
        self._index_and_hooks(mp, kf, guard)
        guard.stage = "compact"
        with guard:
            mp.compact_observations()
        guard.done()
        self.processed += 1
        self.max_lock_ms.append(guard.max_ms)
        self.process_ms.append((time.perf_counter() - t_start) * 1e3)

    def _triangulate(self, mp: Map, kf: KeyFrame, nbs: list[int], guard: _TimedLock) -> None:
        """New points with each neighbour: matched and triangulated outside the lock (only
        this thread changes old keyframes), created under it."""
        from vslam.slam.backend.triangulate import commit_pair, triangulate_pair

        for nid in nbs:
            with guard:
                kf2 = mp.keyframes.get(nid)
            if kf2 is None or kf.bad:
                continue
            f1, f2, X = triangulate_pair(self.pyramid, kf, kf2, self.camera)
            with guard:
                self.created_points += commit_pair(mp, kf, kf2, f1, f2, X)
        with guard:
            if not kf.bad:
                mp.update_connections(kf.id)

    def _cull_keyframes(self, mp: Map, kf: KeyFrame, guard: _TimedLock) -> None:
        """ORB-SLAM's keyframe culling among ``kf``'s covisible keyframes: one locked check
        per candidate; culled ones leave the relocalisation database too."""
        opt = self.options
        with guard:
            cands = [
                k for k in mp.covisible(kf.id, opt.cull_candidates) if k != mp.root and k < kf.id
            ]
        for k in cands:
            with guard:
                if k not in mp.keyframes:
                    continue
                frac = mp.redundant_fraction(k, self.th_depth, opt.redundant_observers)
                if frac > opt.keyframe_redundancy and mp.erase_keyframe(k):
                    self.culled_keyframes += 1
                    if self.database is not None:
                        self.database.remove(k)

    def _index_and_hooks(self, mp: Map, kf: KeyFrame, guard: _TimedLock) -> None:
        """Index ``kf`` for relocalisation and run the hooks: the plain ones under the lock,
        then the locking ones (loop closing), which take it for short sections themselves."""
        bow = self.database.words(kf) if self.database is not None else None
        with guard:
            if not kf.bad:
                if self.database is not None:
                    self.database.add(kf, bow)
                for hook in self.hooks:
                    hook(mp, kf)
        for locking_hook in self.locking_hooks:
            if not kf.bad:
                locking_hook(mp, kf, guard)

    def _local_ba(self, mp: Map, kf: KeyFrame, guard: _TimedLock) -> None:
        """Snapshot the window under the lock, optimise outside it (in the BA worker process
        when there is one), write back under it."""
        opt = self.options
        with guard:
            problem = None
            if not kf.bad:
                problem = window_problem(
                    mp, kf.id, opt.ba_window,
                    inv_level_sigma2=self.pyramid.inv_level_sigma2, iterations=opt.ba_iterations,
                )
        if problem is None or problem.n_obs < 10:
            return
        assert self._ba is not None
        t0 = time.perf_counter()
        try:
            res = self.worker.solve(self.camera, problem)
            if res is None:
                res = self._ba(self.camera, problem, should_stop=lambda: self._abort)
        except Exception as err:  # a failed BA must never stop mapping
            log.warning("local BA at keyframe %d failed: %s", kf.id, err)
            return
        self.ba_ms.append((time.perf_counter() - t0) * 1e3)
        with guard:
            write_back(mp, problem, res)
