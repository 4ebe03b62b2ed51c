"""Local mapping beside tracking, as ORB-SLAM's LocalMapping thread: one keyframe at a time.

For each new keyframe (in order): cull recent map points, triangulate new points with the
covisible keyframes, fuse duplicates with the neighbours, run a gtsam local bundle adjustment,
cull redundant keyframes (these three only when no other keyframe is queued, as ORB-SLAM),
index the keyframe for relocalisation and call the back-end hooks (loop closing).

With ``threaded`` (the default) this runs in a background thread; the map lock is held only
for short structural updates (one neighbour, one culling check, the write-back), and the
bundle adjustment is optimised from a snapshot outside the lock, in a worker process: gtsam's
Python binding holds the GIL for a whole ``optimize()`` call (measured: a 0.8 s call stalls
every other thread for 0.8 s), so a BA in a thread would stall tracking. The worker is
spawned on the first BA (scripts need the usual ``if __name__ == "__main__":`` guard; without
it the BA falls back to the mapper thread) and stopped by :meth:`LocalMapper.close`.
Synchronous mode runs the same steps at the keyframe (BA in-process), for deterministic
tests.
"""

from __future__ import annotations

import logging
import multiprocessing
import queue
import threading
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from contextlib import AbstractContextManager
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vslam.camera import StereoCamera
from vslam.slam.backend.map import KeyFrame, LocalWindow, Map
from vslam.slam.frontend.frame import Pyramid
from vslam.slam.frontend.matching import TH_LOW, search_by_projection

__all__ = [
    "KeyframeDatabase",
    "LocalMapper",
    "LocalMappingOptions",
    "fuse_points",
    "fuse_with_neighbours",
]

log = logging.getLogger(__name__)

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]

#: Called after each new keyframe with (map, keyframe): the back-end hooks (loop closing).
#: A hook with a true ``takes_map_lock`` attribute is called outside the map lock as
#: ``hook(map, keyframe, lock)`` and takes the lock itself for short sections.
KeyframeHook = Callable[[Map, KeyFrame], None]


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
    pc = pw @ R.T + t
    front = pc[:, 2] > 1e-3
    proj = camera.project(np.where(front[:, None], pc, 1.0))
    ok = (
        front
        & (proj[:, 0] >= 0)
        & (proj[:, 0] < camera.width)
        & (proj[:, 1] >= 0)
        & (proj[:, 1] < camera.height)
    )
    po = pw - kf.center
    dist = np.linalg.norm(po, axis=1)
    ok &= (dist >= 0.8 * mp.min_dist[pts]) & (dist <= 1.2 * mp.max_dist[pts])
    ok &= np.einsum("ij,ij->i", po, mp.normals(pts)) >= 0.5 * dist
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
    good = chi2 <= np.where(stereo, 7.8, 5.99)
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


# ----------------------------------------------------------------------------- place index
class KeyframeDatabase:
    """Bag-of-words index of the live keyframes for relocalisation (ORB-SLAM's
    KeyFrameDatabase): candidates are keyframes sharing words with the query, scored and
    grouped by covisibility."""

    def __init__(self, vocabulary: object) -> None:
        from vslam.slam.places.place_index import PlaceIndex, Vocabulary

        assert isinstance(vocabulary, Vocabulary)
        self.vocab = vocabulary
        self.index = PlaceIndex(vocabulary.n_words)
        self.query_ms: list[float] = []

    @classmethod
    def default(cls) -> KeyframeDatabase | None:
        """A database over the package's default vocabulary, or None when it cannot load."""
        try:
            from vslam.slam.places.place_index import Vocabulary

            return cls(Vocabulary.default())
        except Exception as err:  # no vocabulary: relocalisation falls back to brute force
            log.warning("no vocabulary for relocalisation (%s): brute-force candidates", err)
            return None

    def __len__(self) -> int:
        """Keyframes indexed."""
        return len(self.index)

    def add(self, kf: KeyFrame, bow: object | None = None) -> None:
        """Index a keyframe's words (``bow`` from :meth:`words`, computed when omitted)."""
        self.index.add(kf.id, bow if bow is not None else self.words(kf))  # type: ignore[arg-type]

    def words(self, kf: KeyFrame) -> object:
        """The keyframe's bag of words (no index state: callable outside the map lock)."""
        return self.vocab.keyframe_bow(kf)

    def remove(self, kf_id: int) -> None:
        """Forget a culled keyframe."""
        self.index.remove(kf_id)

    def candidates(
        self, mp: Map, descriptors: NDArray[np.uint8], top: int = 5, n_group: int = 10
    ) -> list[int]:
        """Keyframes of ``mp`` to try relocalising against, best first (DBoW2/ORB-SLAM rules:
        common words ≥ 0.8 × the best, group score = own + covisible candidates' scores,
        groups ≥ 0.75 × the best group, each group represented by its best keyframe), then
        the other candidates by score, ``top`` in all."""
        t0 = time.perf_counter()
        try:
            if len(self.index) == 0 or len(descriptors) == 0:
                return []
            bow, _ = self.vocab.transform(descriptors)
            score, common = self.index.scores(bow)
            row_kf, alive = self.index.row_keyframes()
            ids = np.fromiter(mp.keyframes, np.int64, mp.n_keyframes)
            ok = alive & np.isin(row_kf, ids) & (common > 0)
            if not ok.any():
                return []
            ok &= common >= 0.8 * common[ok].max()
            rows = np.flatnonzero(ok)
            cand = dict(zip(row_kf[rows].tolist(), score[rows].tolist(), strict=True))
            groups: dict[int, float] = {}
            for c in cand:
                members = [c, *[n for n in mp.covisible(c, n_group) if n in cand]]
                acc = float(sum(cand[m] for m in members))
                best = max(members, key=cand.__getitem__)
                groups[best] = max(groups.get(best, 0.0), acc)
            best_acc = max(groups.values())
            keep = [(a, k) for k, a in groups.items() if a >= 0.75 * best_acc]
            keep.sort(reverse=True)
            out = [k for _, k in keep[:top]]
            # repetitive texture flattens the scores: fill up with the best other candidates
            rest = sorted((k for k in cand if k not in groups), key=lambda k: -cand[k])
            return (out + rest)[:top]
        finally:
            self.query_ms.append((time.perf_counter() - t0) * 1e3)


# ----------------------------------------------------------------------------- BA worker
#: In the BA worker process only: the abort event shared with the mapper (set by tracking).
_WORKER_ABORT: Any = None


def _worker_init(abort: Any) -> None:
    """Worker-process initialiser: remember the shared abort event; one BLAS thread (the
    worker shares the cores with tracking, see :mod:`vslam.slam.blas`)."""
    global _WORKER_ABORT
    from vslam.slam.blas import single_threaded_blas

    single_threaded_blas()
    _WORKER_ABORT = abort


def _worker_warm() -> None:
    """Worker-process warm-up: import the bundle adjustment (and gtsam) before it is needed."""
    import vslam.slam.backend.local_ba  # noqa: F401


def _worker_ba(args: tuple[Any, ...], kwargs: dict[str, Any]) -> Any:
    """Run one local BA in the worker; the abort event skips its second pass."""
    from vslam.slam.backend.local_ba import local_bundle_adjust

    stop = _WORKER_ABORT.is_set if _WORKER_ABORT is not None else None
    return local_bundle_adjust(*args, should_stop=stop, **kwargs)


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
    ) -> None:
        self.camera = camera
        self.pyramid = pyramid
        self.th_depth = th_depth
        self.hooks: list[KeyframeHook] = list(hooks or [])
        self.options = options or LocalMappingOptions()
        self.lock = lock if lock is not None else threading.RLock()
        self.database = database
        self._ba: Callable[..., Any] | None = None
        if self.options.local_ba:
            try:
                from vslam.slam.backend.local_ba import local_bundle_adjust

                self._ba = local_bundle_adjust
            except ImportError as err:
                log.warning("local BA unavailable: %s", err)
        self._queue: queue.Queue[tuple[Map, KeyFrame] | None] = queue.Queue()
        self._busy = False
        self._abort = False
        self._error: BaseException | None = None
        self._thread: threading.Thread | None = None
        self._pool: ProcessPoolExecutor | None = None
        self._pool_failed = False
        self._abort_event: Any = None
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
                self._warm_worker()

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
        if self._abort_event is not None:
            self._abort_event.set()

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
        self.shutdown_worker()

    def shutdown_worker(self) -> None:
        """Stop the BA worker process, if any."""
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None

    def run_in_worker(self, fn: Callable[..., Any], *args: Any) -> Any:
        """``fn(*args)`` in the BA worker process when there is one (call from the mapper
        thread, e.g. a hook's gtsam solve, which would hold the GIL here), else in this
        thread. ``fn`` and its arguments must pickle."""
        pool = self._worker()
        if pool is not None:
            try:
                return pool.submit(fn, *args).result()
            except (BrokenProcessPool, OSError) as err:
                log.warning("worker process unavailable (%s): running in-process", err)
                self._pool_failed = True
                self.shutdown_worker()
        return fn(*args)

    def _warm_worker(self) -> None:
        """Start the BA worker now, importing gtsam there in the background: spawned on the
        first BA instead, its ~0.5 s start-up stalled tracking once per run (KITTI clip: a
        211 ms backpressure wait at frame 5)."""
        pool = self._worker()
        if pool is not None:
            try:
                pool.submit(_worker_warm)
            except (BrokenProcessPool, OSError, RuntimeError) as err:
                log.warning("worker process unavailable (%s): running in-process", err)
                self._pool_failed = True
                self.shutdown_worker()

    def _worker(self) -> ProcessPoolExecutor | None:
        """The BA worker process (spawned on first use), or None when BA runs in-process."""
        if not (self.options.threaded and self.options.ba_process) or self._pool_failed:
            return None
        if self._pool is None:
            ctx = multiprocessing.get_context("spawn")
            self._abort_event = ctx.Event()
            self._pool = ProcessPoolExecutor(
                1, mp_context=ctx, initializer=_worker_init, initargs=(self._abort_event,)
            )
        return self._pool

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
        if self._abort_event is not None:
            self._abort_event.clear()
        guard.stage = "cull_points"
        with guard:
            if kf.bad or kf.id not in mp.keyframes:
                return
            # 1. recent map points that tracking rarely finds
            if opt.cull_points:
                self.culled_points += mp.cull_recent_points(kf.id)
            nbs = mp.covisible(kf.id, opt.triangulation_neighbours) if opt.triangulate else []
        # 2. new points by triangulation with each neighbour: matched and triangulated
        #    outside the lock (only this thread changes old keyframes), created under it
        guard.stage = "triangulate"
        if nbs:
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
            with guard:
                cands = [
                    k
                    for k in mp.covisible(kf.id, opt.cull_candidates)
                    if k != mp.root and k < kf.id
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
        # 6. index for relocalisation, hooks (loop closing) on a consistent map, compaction
        guard.stage = "hooks"
        bow = self.database.words(kf) if self.database is not None else None
        with guard:
            if not kf.bad:
                if self.database is not None:
                    self.database.add(kf, bow)
                for hook in self.hooks:
                    if not getattr(hook, "takes_map_lock", False):
                        hook(mp, kf)
        # hooks that take the lock themselves for short sections (loop closing) get it
        for hook in self.hooks:
            if getattr(hook, "takes_map_lock", False) and not kf.bad:
                hook(mp, kf, guard)  # type: ignore[call-arg]
        guard.stage = "compact"
        with guard:
            mp.compact_observations()
        guard.done()
        self.processed += 1
        self.max_lock_ms.append(guard.max_ms)
        self.process_ms.append((time.perf_counter() - t_start) * 1e3)

    def _local_ba(self, mp: Map, kf: KeyFrame, guard: _TimedLock) -> None:
        """Snapshot the window under the lock, optimise outside it, write back under it."""
        with guard:
            win: LocalWindow | None = None
            if not kf.bad:
                win = mp.local_window(kf.id, self.options.ba_window)
        if win is None or win.obs_kf.size < 10:
            return
        assert self._ba is not None
        t0 = time.perf_counter()
        args = (
            self.camera,
            win.kf_poses_cw,
            win.kf_fixed,
            win.points_w,
            win.obs_kf,
            win.obs_pt,
            win.obs_uvr,
            win.obs_octave,
            self.pyramid.inv_level_sigma2,
        )
        kwargs = {"iterations": self.options.ba_iterations}
        try:
            pool = self._worker()
            res = None
            if pool is not None:
                try:
                    res = pool.submit(_worker_ba, args, kwargs).result()
                except (BrokenProcessPool, OSError, RuntimeError) as err:
                    # e.g. a script without ``if __name__ == "__main__":`` cannot spawn
                    log.warning("local BA worker process unavailable (%s): BA in-process", err)
                    self._pool_failed = True
                    self.shutdown_worker()
            if res is None:
                res = self._ba(*args, should_stop=lambda: self._abort, **kwargs)
        except Exception as err:  # a failed BA must never stop mapping
            log.warning("local BA at keyframe %d failed: %s", kf.id, err)
            return
        self.ba_ms.append((time.perf_counter() - t0) * 1e3)
        with guard:
            mp.apply_window(win, res.kf_poses_cw, res.points_w, res.inlier_mask)
