"""The BA worker process of local mapping: one spawned process for gtsam solves.

gtsam's Python binding holds the GIL for a whole ``optimize()`` call (measured: a 0.8 s call
stalls every other thread for 0.8 s), so the mapper's local BA and loop closing's large pose
graphs run here instead of in a thread. The process is spawned on first use (scripts need
the usual ``if __name__ == "__main__":`` guard; when it cannot start, the work runs
in-process with a warning) and shares an abort event with the mapper so that a new keyframe
skips the second pass of a running BA.
"""

from __future__ import annotations

import logging
import multiprocessing
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from vslam.camera import StereoCamera
    from vslam.slam.backend.ba_problem import BAProblem, BAResult

__all__ = ["BAWorker"]

log = logging.getLogger(__name__)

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


def _worker_ba(camera: StereoCamera, problem: BAProblem) -> BAResult:
    """Solve one bundle-adjustment problem in the worker; the abort event skips its second
    pass."""
    from vslam.slam.backend.local_ba import bundle_adjust

    stop = _WORKER_ABORT.is_set if _WORKER_ABORT is not None else None
    return bundle_adjust(camera, problem, should_stop=stop)


class BAWorker:
    """One spawned worker process (when ``enabled``) for the mapper's BA and other pickled
    solves; after a failure to start or a broken pool everything runs in-process."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self._pool: ProcessPoolExecutor | None = None
        self._failed = False
        self._abort_event: Any = None

    @property
    def started(self) -> bool:
        """The process exists (spawned and not shut down)."""
        return self._pool is not None

    def set_abort(self) -> None:
        """Ask a BA running in the worker to skip its second pass."""
        if self._abort_event is not None:
            self._abort_event.set()

    def clear_abort(self) -> None:
        """A new BA may run both passes."""
        if self._abort_event is not None:
            self._abort_event.clear()

    def shutdown(self) -> None:
        """Stop the process, if any (without waiting for it)."""
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None

    def _give_up(self, message: str, err: BaseException) -> None:
        """The process cannot be used: warn, and run in-process from now on."""
        log.warning(message, err)
        self._failed = True
        self.shutdown()

    def pool(self) -> ProcessPoolExecutor | None:
        """The worker process (spawned on first use), or None when work runs in-process."""
        if not self.enabled or self._failed:
            return None
        if self._pool is None:
            ctx = multiprocessing.get_context("spawn")
            self._abort_event = ctx.Event()
            self._pool = ProcessPoolExecutor(
                1, mp_context=ctx, initializer=_worker_init, initargs=(self._abort_event,)
            )
        return self._pool

    def warm(self) -> None:
        """Start the process now, importing gtsam there in the background: spawned on the
        first BA instead, its ~0.5 s start-up stalled tracking once per run (KITTI clip: a
        211 ms backpressure wait at frame 5)."""
        pool = self.pool()
        if pool is not None:
            try:
                pool.submit(_worker_warm)
            except (BrokenProcessPool, OSError, RuntimeError) as err:
                self._give_up("worker process unavailable (%s): running in-process", err)

    def run(self, fn: Callable[..., Any], *args: Any) -> Any:
        """``fn(*args)`` in the worker process when there is one (call from the mapper
        thread, e.g. a hook's gtsam solve, which would hold the GIL here), else in this
        thread. ``fn`` and its arguments must pickle."""
        pool = self.pool()
        if pool is not None:
            try:
                return pool.submit(fn, *args).result()
            except (BrokenProcessPool, OSError) as err:
                self._give_up("worker process unavailable (%s): running in-process", err)
        return fn(*args)

    def solve(self, camera: StereoCamera, problem: BAProblem) -> BAResult | None:
        """One bundle-adjustment problem solved in the worker (the problem is sent, the
        result received); None when there is no worker (the caller solves it in-process)."""
        pool = self.pool()
        if pool is None:
            return None
        try:
            return pool.submit(_worker_ba, camera, problem).result()
        except (BrokenProcessPool, OSError, RuntimeError) as err:
            # e.g. a script without ``if __name__ == "__main__":`` cannot spawn
            self._give_up("local BA worker process unavailable (%s): BA in-process", err)
            return None
