"""Global bundle adjustment after a loop closure, run in a background process and merged back.

ORB-SLAM3 launches a full bundle adjustment in a thread after each loop correction and, when
it finishes, writes the result into the map: keyframes and points that were in the
optimisation take the optimised values, keyframes created meanwhile are moved with their
spanning-tree parent and points created meanwhile with their reference keyframe. gtsam's
Python binding holds the GIL while it optimises (a 30 s LM call stalls every other Python
thread for 30 s), so a thread would block tracking; the optimisation runs in a spawned worker
process instead (``mode="background"``) and :class:`GlobalBundleAdjuster` merges the result
on a later keyframe-hook call. ``mode="inline"`` solves at once (tests, deterministic runs).

The problem is the back-end's one :class:`~vslam.slam.backend.ba_problem.BAProblem`
(:func:`~vslam.slam.backend.ba_problem.map_problem`, the whole map copied), solved by
:func:`~vslam.slam.backend.local_ba.bundle_adjust` in the worker and written back by
:func:`merge_global_ba` (``write_back(..., propagate=True)``: what was added meanwhile moves
with the corrected keyframes, as :func:`apply_keyframe_correction` does for the loop
correction).
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing as mp_
import threading
import time
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from typing import Literal

from vslam.camera import StereoCamera
from vslam.errors import VslamError
from vslam.slam.backend.ba_problem import (
    BAProblem,
    BAResult,
    LocalBAParams,
    apply_keyframe_correction,
    map_problem,
    write_back,
)
from vslam.slam.backend.local_ba import bundle_adjust
from vslam.slam.backend.map import Map

__all__ = [
    "GlobalBAError",
    "GlobalBAMerge",
    "GlobalBAParams",
    "GlobalBundleAdjuster",
    "apply_keyframe_correction",
    "merge_global_ba",
]

log = logging.getLogger(__name__)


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


def merge_global_ba(
    mp: Map, problem: BAProblem, result: BAResult, *, loop_kf: int = -1, wait_s: float = 0.0
) -> GlobalBAMerge:
    """Write a finished global BA into the live map without losing what was added meanwhile.

    Keyframes of the problem still in the map take the optimised pose; the others (created
    during the BA) keep their pose relative to their spanning-tree parent, walked from the
    corrected ones. Points of the problem still alive take the optimised position; other live
    points move rigidly with their reference keyframe. Outlier observations are dropped only
    where the map row still holds the same keyframe and point.
    """
    done = write_back(mp, problem, result, propagate=True)
    return GlobalBAMerge(
        loop_kf,
        done.n_kf_optimised,
        done.n_kf_propagated,
        done.n_points_optimised,
        done.n_points_moved,
        done.n_outliers_dropped,
        result.seconds,
        wait_s,
    )


def _worker(conn: Connection) -> None:
    """Worker process body: receive (camera, problem), solve, send the result (or the error
    text) back. One BLAS thread: the worker shares the cores with tracking."""
    from vslam.slam.blas import single_threaded_blas

    single_threaded_blas()
    try:
        camera, problem = conn.recv()
        conn.send(("ok", bundle_adjust(camera, problem)))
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
        self._problem: BAProblem | None = None
        self._loop_kf = -1
        self._proc: mp_.process.BaseProcess | None = None
        self._conn: Connection | None = None
        self._inline: BAResult | None = None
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
        problem = map_problem(mp, params=self.params.ba, iterations=self.params.iterations)
        if problem.n_obs == 0:
            return False
        self._problem, self._loop_kf = problem, int(loop_kf)
        self._t_start = time.perf_counter()
        if self.params.mode == "inline":
            self._inline = bundle_adjust(self.camera, problem)
            return True
        ctx = mp_.get_context("spawn")  # no fork of a multi-threaded process
        parent, child = ctx.Pipe(duplex=True)
        proc = ctx.Process(target=_worker, args=(child,), name=f"global-ba-{loop_kf}", daemon=True)
        proc.start()
        child.close()
        # The problem (megabytes) goes over the pipe from a helper thread: the write blocks
        # until the worker has started and imported gtsam, which must not stall the caller.
        threading.Thread(
            target=_send, args=(parent, (self.camera, problem)),
            name="global-ba-send", daemon=True,
        ).start()
        self._proc, self._conn = proc, parent
        log.info(
            "global BA started at keyframe %d: %d keyframes, %d points, %d obs",
            loop_kf, problem.n_keyframes, len(problem.point_ids), problem.n_obs,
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
        merged = merge_global_ba(mp, problem, result, loop_kf=self._loop_kf, wait_s=wait_s)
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
