"""Global bundle adjustment after a loop closure, run in a background process and merged back.

ORB-SLAM3 launches a full bundle adjustment in a thread after each loop correction and, when
it finishes, writes the result into the map: keyframes and points that were in the
optimisation take the optimised values, keyframes created meanwhile are moved with their
spanning-tree parent and points created meanwhile with their reference keyframe. gtsam's
Python binding holds the GIL while it optimises (a 30 s LM call stalls every other Python
thread for 30 s), so a thread would block tracking; the optimisation runs in a spawned worker
process instead (``mode="background"``) and :class:`GlobalBundleAdjuster` merges the result
on a later keyframe-hook call. ``mode="inline"`` solves at once (tests, deterministic runs).

Pieces: :func:`snapshot_map` (the map as arrays, copied), :func:`solve_global_ba` (pure, runs
in the worker), :func:`merge_global_ba` (writes a result into the live map), and
:func:`apply_keyframe_correction` (the propagation to what was added meanwhile, shared with
the loop correction).
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing as mp_
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from vslam.camera import StereoCamera
from vslam.errors import VslamError
from vslam.slam.backend.local_ba import LocalBAParams, local_bundle_adjust
from vslam.slam.backend.map import Map
from vslam.slam.geometry import invert, orthonormalize

__all__ = [
    "GlobalBAError",
    "GlobalBAMerge",
    "GlobalBAParams",
    "GlobalBAProblem",
    "GlobalBAResult",
    "GlobalBundleAdjuster",
    "apply_keyframe_correction",
    "merge_global_ba",
    "snapshot_map",
    "solve_global_ba",
]

log = logging.getLogger(__name__)

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]


class GlobalBAError(VslamError, ValueError):
    """Global bundle-adjustment settings or inputs are not what was expected."""


@dataclass(frozen=True, slots=True)
class GlobalBAParams:
    """How the global BA runs: ``mode`` (background process, inline, off), LM iterations of
    the first pass (ORB-SLAM: 10), and the minimum keyframes worth optimising."""

    mode: Literal["background", "inline", "off"] = "background"
    iterations: int = 10
    min_keyframes: int = 3
    ba: LocalBAParams = field(default_factory=LocalBAParams)

    def __post_init__(self) -> None:
        if self.mode not in ("background", "inline", "off"):
            raise GlobalBAError(
                f"global BA mode: expected background, inline or off, got {self.mode!r}"
            )
        if self.iterations < 1:
            raise GlobalBAError(f"global BA iterations must be >= 1, got {self.iterations}")


@dataclass(frozen=True, eq=False)
class GlobalBAProblem:
    """A copy of the whole map as bundle-adjustment arrays, taken when the BA starts.

    ``kf_ids`` (K,) map keyframe ids with ``kf_poses_cw`` (K,4,4) and ``kf_fixed`` (K,);
    ``point_ids`` (P,) map point ids with ``points_w`` (P,3); observations index those arrays
    (``obs_kf``, ``obs_pt``) and carry ``obs_uvr`` (M,3), ``obs_octave`` (M,) and their map
    table rows ``obs_row`` (M,). ``loop_kf`` is the keyframe whose loop triggered it.
    """

    loop_kf: int
    kf_ids: I64 = field(repr=False)
    kf_poses_cw: F64 = field(repr=False)
    kf_fixed: NDArray[np.bool_] = field(repr=False)
    point_ids: I64 = field(repr=False)
    points_w: F64 = field(repr=False)
    obs_kf: I64 = field(repr=False)
    obs_pt: I64 = field(repr=False)
    obs_uvr: F64 = field(repr=False)
    obs_octave: I64 = field(repr=False)
    obs_row: I64 = field(repr=False)
    inv_level_sigma2: F64 = field(repr=False)

    @property
    def n_keyframes(self) -> int:
        """Keyframes in the problem."""
        return len(self.kf_ids)


@dataclass(frozen=True, eq=False)
class GlobalBAResult:
    """Optimised ``T_cw`` (K,4,4) and points (P,3) of a problem, the inlier mask (M,), the
    final RMS reprojection error (px) and the solve time (s, in the worker)."""

    kf_poses_cw: F64 = field(repr=False)
    points_w: F64 = field(repr=False)
    inlier_mask: NDArray[np.bool_] = field(repr=False)
    initial_rms_px: float
    final_rms_px: float
    seconds: float


@dataclass(frozen=True, slots=True)
class GlobalBAMerge:
    """What a merge did: keyframes set from the BA / moved with their parent, points set from
    the BA / moved with their reference keyframe, outlier observations dropped."""

    loop_kf: int
    n_kf_optimised: int
    n_kf_propagated: int
    n_points_optimised: int
    n_points_moved: int
    n_outliers_dropped: int
    solve_s: float
    wait_s: float


def snapshot_map(mp: Map, loop_kf: int, inv_level_sigma2: F64 | None = None) -> GlobalBAProblem:
    """Every keyframe, live point and live observation of ``mp`` as copied arrays; the map's
    root keyframe (else the oldest) is held fixed."""
    ids = np.array(sorted(mp.keyframes), dtype=np.int64)
    if ids.size == 0:
        raise GlobalBAError("global BA: the map has no keyframes")
    n = mp.n_obs_rows
    rows = np.flatnonzero(mp.obs_alive[:n])
    rows = rows[mp.alive[mp.obs_pt[rows]] & np.isin(mp.obs_kf[rows], ids)]
    pts = np.unique(mp.obs_pt[rows])
    kf_index = np.searchsorted(ids, mp.obs_kf[rows])
    pt_index = np.searchsorted(pts, mp.obs_pt[rows])
    feats = mp.obs_feat[rows]
    # Gather keypoints of all keyframes through one concatenation (no loop over observations).
    kfs = [mp.keyframes[int(k)] for k in ids]
    sizes = np.array([len(k.xy) for k in kfs], dtype=np.int64)
    offs = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    flat = offs[kf_index] + feats
    xy = np.concatenate([k.xy for k in kfs])
    ur = np.concatenate([k.u_right for k in kfs])
    octv = np.concatenate([k.octave for k in kfs]).astype(np.int64)
    uvr = np.column_stack([xy[flat], ur[flat]]).astype(np.float64)
    fixed = np.zeros(len(ids), dtype=bool)
    root = mp.root if mp.root is not None and mp.root in mp.keyframes else int(ids[0])
    fixed[int(np.searchsorted(ids, root))] = True
    sig = mp.pyramid.inv_level_sigma2 if inv_level_sigma2 is None else inv_level_sigma2
    return GlobalBAProblem(
        loop_kf=int(loop_kf),
        kf_ids=ids,
        kf_poses_cw=np.stack([k.T_cw for k in kfs]).astype(np.float64),
        kf_fixed=fixed,
        point_ids=pts.astype(np.int64),
        points_w=mp.pos[pts].astype(np.float64).copy(),
        obs_kf=kf_index.astype(np.int64),
        obs_pt=pt_index.astype(np.int64),
        obs_uvr=uvr,
        obs_octave=octv[flat],
        obs_row=rows.astype(np.int64),
        inv_level_sigma2=np.asarray(sig, dtype=np.float64).copy(),
    )


def solve_global_ba(
    camera: StereoCamera, problem: GlobalBAProblem, params: GlobalBAParams | None = None
) -> GlobalBAResult:
    """Bundle adjustment of a snapshot (gtsam, stereo/mono factors, Huber, outlier pass)."""
    params = params or GlobalBAParams()
    t0 = time.perf_counter()
    res = local_bundle_adjust(
        camera,
        problem.kf_poses_cw,
        problem.kf_fixed,
        problem.points_w,
        problem.obs_kf,
        problem.obs_pt,
        problem.obs_uvr,
        problem.obs_octave,
        problem.inv_level_sigma2,
        iterations=params.iterations,
        params=params.ba,
    )
    return GlobalBAResult(
        res.kf_poses_cw,
        res.points_w,
        res.inlier_mask,
        res.initial_rms_px,
        res.final_rms_px,
        time.perf_counter() - t0,
    )


def apply_keyframe_correction(
    mp: Map, new_cw: dict[int, F64], keep_points: NDArray[np.bool_] | None = None
) -> tuple[int, int]:
    """Set the corrected ``T_cw`` of keyframes (``new_cw``, id -> pose) in the live map and
    carry the correction to everything else: keyframes not in ``new_cw`` (created or not
    optimised meanwhile) keep their pose relative to their spanning-tree parent, walked from
    the corrected ones, and live points move rigidly with their reference keyframe, except
    those marked in ``keep_points`` (a mask over point ids, already set). Shared by the
    global-BA merge and the loop correction; returns (#keyframes propagated, #points moved).
    """
    old_cw = {k: kf.T_cw.copy() for k, kf in mp.keyframes.items()}
    new_cw = {k: T for k, T in new_cw.items() if k in mp.keyframes}
    n_given = len(new_cw)
    # Propagate through the spanning tree: T_child' = (T_child T_parent^-1) T_parent'.
    pending = deque(sorted(k for k in mp.keyframes if k not in new_cw))
    stalled = 0
    while pending and stalled <= len(pending):
        k = pending.popleft()
        par = mp.parent.get(k)
        if par is not None and par in new_cw:
            new_cw[k] = orthonormalize(old_cw[k] @ invert(old_cw[par]) @ new_cw[par])
            stalled = 0
        else:
            pending.append(k)
            stalled += 1
    for k, T in new_cw.items():
        mp.keyframes[k].T_cw = T
    live = mp.point_ids()
    rest = live if keep_points is None else live[~keep_points[live]]
    ref = mp.ref_kf[rest]
    movable = np.isin(ref, np.fromiter(new_cw, np.int64, len(new_cw)))
    rest, ref = rest[movable], ref[movable]
    if rest.size:
        ref_u, inv = np.unique(ref, return_inverse=True)
        old = np.stack([old_cw[int(r)] for r in ref_u])
        new = invert(np.stack([new_cw[int(r)] for r in ref_u]))
        corr = new @ old  # T_wc' T_cw: old world -> corrected world
        p = mp.pos[rest]
        mp.pos[rest] = np.einsum("nij,nj->ni", corr[inv, :3, :3], p) + corr[inv, :3, 3]
    return len(new_cw) - n_given, int(rest.size)


def merge_global_ba(
    mp: Map, problem: GlobalBAProblem, result: GlobalBAResult, wait_s: float = 0.0
) -> GlobalBAMerge:
    """Write a finished global BA into the live map without losing what was added meanwhile.

    Keyframes of the problem still in the map take the optimised pose; the others (created
    during the BA) keep their pose relative to their spanning-tree parent, walked from the
    corrected ones. Points of the problem still alive take the optimised position; other live
    points move rigidly with their reference keyframe. Outlier observations are dropped only
    where the map row still holds the same keyframe and point.
    """
    new_cw: dict[int, F64] = {}
    for k, T in zip(problem.kf_ids.tolist(), result.kf_poses_cw, strict=True):
        if k in mp.keyframes and np.all(np.isfinite(T)):
            new_cw[k] = orthonormalize(T)
    n_opt = len(new_cw)
    # Points: optimised where they were in the problem, else with the reference keyframe.
    alive = mp.alive[problem.point_ids] & np.all(np.isfinite(result.points_w), axis=1)
    mp.pos[problem.point_ids[alive]] = result.points_w[alive]
    in_problem = np.zeros(len(mp.alive), dtype=bool)
    in_problem[problem.point_ids[alive]] = True
    n_prop, n_moved = apply_keyframe_correction(mp, new_cw, in_problem)
    # Outliers: only rows that still mean the same observation (the table may have been
    # compacted meanwhile, which renumbers rows).
    bad = ~result.inlier_mask
    out_rows = problem.obs_row[bad]
    in_table = out_rows < mp.n_obs_rows
    r = np.where(in_table, out_rows, 0)
    same = (
        in_table
        & mp.obs_alive[r]
        & (mp.obs_kf[r] == problem.kf_ids[problem.obs_kf[bad]])
        & (mp.obs_pt[r] == problem.point_ids[problem.obs_pt[bad]])
    )
    mp.erase_observations(out_rows[same])
    return GlobalBAMerge(
        problem.loop_kf,
        n_opt,
        n_prop,
        int(alive.sum()),
        n_moved,
        int(same.sum()),
        result.seconds,
        wait_s,
    )


def _worker(conn: Connection) -> None:
    """Worker process body: receive (camera, problem, params), solve, send the result (or the
    error text) back. One BLAS thread: the worker shares the cores with tracking."""
    from vslam.slam.blas import single_threaded_blas

    single_threaded_blas()
    try:
        camera, problem, params = conn.recv()
        conn.send(("ok", solve_global_ba(camera, problem, params)))
    except Exception as err:  # reported to the parent, which logs it
        conn.send(("error", f"{type(err).__name__}: {err}"))
    finally:
        conn.close()


def _send(conn: Connection, payload: object) -> None:
    """Send to a worker; a worker terminated meanwhile (abort) is not an error."""
    # a closed connection raises OSError, or TypeError once its handle is gone
    with contextlib.suppress(OSError, EOFError, ValueError, TypeError):
        conn.send(payload)


class GlobalBundleAdjuster:
    """At most one global BA at a time: :meth:`start` it after a loop, :meth:`poll` it at each
    keyframe (merges a finished one into the map), :meth:`abort` it when a new loop closes."""

    def __init__(self, camera: StereoCamera, params: GlobalBAParams | None = None) -> None:
        """Nothing runs until :meth:`start`."""
        self.camera = camera
        self.params = params or GlobalBAParams()
        self.merges: list[GlobalBAMerge] = []
        self.aborted = 0
        self.failed = 0
        self._problem: GlobalBAProblem | None = None
        self._proc: mp_.process.BaseProcess | None = None
        self._conn: Connection | None = None
        self._inline: GlobalBAResult | None = None
        self._t_start = 0.0

    @property
    def running(self) -> bool:
        """A global BA was started and not merged or aborted yet."""
        return self._problem is not None

    def start(self, mp: Map, loop_kf: int) -> bool:
        """Snapshot ``mp`` and start a global BA (aborting one already running); False when
        the mode is off or the map is too small."""
        if self.params.mode == "off" or mp.n_keyframes < self.params.min_keyframes:
            return False
        self.abort()
        problem = snapshot_map(mp, loop_kf)
        if problem.obs_kf.size == 0:
            return False
        self._problem = problem
        self._t_start = time.perf_counter()
        if self.params.mode == "inline":
            self._inline = solve_global_ba(self.camera, problem, self.params)
            return True
        ctx = mp_.get_context("spawn")  # no fork of a multi-threaded process
        parent, child = ctx.Pipe(duplex=True)
        proc = ctx.Process(target=_worker, args=(child,), name=f"global-ba-{loop_kf}", daemon=True)
        proc.start()
        child.close()
        # The problem (megabytes) goes over the pipe from a helper thread: the write blocks
        # until the worker has started and imported gtsam, which must not stall the caller.
        threading.Thread(
            target=_send, args=(parent, (self.camera, problem, self.params)),
            name="global-ba-send", daemon=True,
        ).start()
        self._proc, self._conn = proc, parent
        log.info(
            "global BA started at keyframe %d: %d keyframes, %d points, %d obs",
            loop_kf, problem.n_keyframes, len(problem.point_ids), len(problem.obs_kf),
        )
        return True

    def poll(self, mp: Map, wait: float = 0.0) -> GlobalBAMerge | None:
        """Merge a finished global BA into ``mp`` (waiting up to ``wait`` s); None if none."""
        if self._problem is None:
            return None
        result = self._inline
        if result is None:
            assert self._conn is not None and self._proc is not None
            if not self._conn.poll(wait):
                if not self._proc.is_alive() and not self._conn.poll(0.0):
                    log.warning("global BA worker exited without a result")
                    self.failed += 1
                    self._clear()
                return None
            try:
                status, payload = self._conn.recv()
            except (EOFError, OSError) as err:
                log.warning("global BA result lost: %s", err)
                self.failed += 1
                self._clear()
                return None
            if status != "ok":
                log.warning("global BA failed: %s", payload)
                self.failed += 1
                self._clear()
                return None
            result = payload
        problem = self._problem
        wait_s = time.perf_counter() - self._t_start
        self._clear()
        merged = merge_global_ba(mp, problem, result, wait_s)
        self.merges.append(merged)
        log.info(
            "global BA merged (started at keyframe %d): %d keyframes optimised, %d moved with "
            "their parent, rms %.2f -> %.2f px, solved in %.1f s, merged %.1f s after start",
            merged.loop_kf, merged.n_kf_optimised, merged.n_kf_propagated,
            result.initial_rms_px, result.final_rms_px, result.seconds, wait_s,
        )
        return merged

    def abort(self) -> None:
        """Stop a running global BA and forget its result (ORB-SLAM aborts on a new loop)."""
        if self._problem is None:
            return
        self.aborted += 1
        self._clear()

    def _clear(self) -> None:
        if self._proc is not None and self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(timeout=2.0)
        if self._conn is not None:
            self._conn.close()
        self._problem, self._proc, self._conn, self._inline = None, None, None, None

    def close(self) -> None:
        """Release the worker process, if any."""
        self._clear()
