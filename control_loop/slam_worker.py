"""Render + track one capture for the SLAM pose source, inline or on a background thread.

:func:`track_frame` renders the stereo pair at a camera pose and feeds it to ``Slam.track``,
timing the render (the camera: it does not count as processing) and the track call (with its
inline keyframe part, ``map_ms``). :class:`SlamWorker` runs it on one background thread so the
closed loop keeps simulating while the SLAM works; it publishes when tracking of the frame in
flight began, which bounds from below how long that frame's processing will have taken (the
loop uses it to never step past a time the pose could be due without knowing it). OpenCV's
ORB extraction, the renderer's numpy kernels and local mapping release the GIL; measured in
``benchmarks/bench_slam_in_loop.py --compare-workers``.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from vslam.arrays import F64
from vslam.camera import StereoFrame

__all__ = ["FrameOutcome", "SlamWorker", "track_frame", "tracked_s"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class FrameOutcome:
    """What one capture cost and gave: render, whole ``track`` and its keyframe part (ms), and
    the SLAM camera pose (None when tracking returned none)."""

    render_ms: float
    track_ms: float
    map_ms: float
    T_slam_cam: F64 | None


def track_frame(
    world: Any,
    slam: Any,
    T_w_c: F64,
    stamp: float,
    index: int,
    on_track: Callable[[float, float], None] | None = None,
) -> FrameOutcome:
    """Render the stereo pair at ``T_w_c`` and track it; ``on_track(start, end)`` gets the
    ``perf_counter`` time ``Slam.track`` starts (end NaN) and then both when it returned."""
    r0 = time.perf_counter()
    left, right = world.render(T_w_c, index=index)[:2]
    map_times = slam.timings.get("map", [])
    n_map = len(map_times)
    r1 = time.perf_counter()
    if on_track is not None:
        on_track(r1, math.nan)
    res = slam.track(StereoFrame(stamp, left, right, index))
    r2 = time.perf_counter()
    if on_track is not None:
        on_track(r1, r2)
    return FrameOutcome(
        render_ms=(r1 - r0) * 1e3,
        track_ms=(r2 - r1) * 1e3,
        map_ms=float(sum(map_times[n_map:])),
        T_slam_cam=None if res is None else np.asarray(res.T_wc, dtype=np.float64),
    )


def tracked_s(start: float, end: float) -> float:
    """Seconds ``Slam.track`` has run: ``end − start`` once it returned (``end`` finite), else
    up to now (``perf_counter``); 0 before it started (``start`` NaN)."""
    if not math.isfinite(start):
        return 0.0
    return (end if math.isfinite(end) else time.perf_counter()) - start


class SlamWorker:
    """One background thread that renders and tracks one frame at a time (see module doc).

    :meth:`submit` a frame while idle, :meth:`wait` for its :class:`FrameOutcome`; an
    exception raised while tracking is raised again by :meth:`wait`. :meth:`close` stops the
    thread (it does not close the SLAM or the world)."""

    def __init__(self, world: Any, slam: Any) -> None:
        self.world = world
        self.slam = slam
        self._jobs: queue.SimpleQueue[tuple[F64, float, int] | None] = queue.SimpleQueue()
        self._done = threading.Event()
        self._done.set()
        self._outcome: FrameOutcome | None = None
        self._error: BaseException | None = None
        self._track: tuple[float, float] | None = None  # (start, end or NaN) of track()
        self._thread = threading.Thread(target=self._run, name="slam-worker", daemon=True)
        self._thread.start()

    def submit(self, T_w_c: F64, stamp: float, index: int) -> None:
        """Start rendering + tracking one frame (the previous one must have been collected)."""
        if not self._done.is_set() or self._outcome is not None:
            raise RuntimeError("SlamWorker.submit: the previous frame was not collected")
        self._track = None
        self._done.clear()
        self._jobs.put((T_w_c, stamp, index))

    def tracking_for_s(self) -> float:
        """Wall seconds the frame in flight has been tracked so far (0 while it renders; its
        whole track time once tracking returned)."""
        tr = self._track
        return 0.0 if tr is None else tracked_s(*tr)

    def wait(self, timeout: float | None = None) -> FrameOutcome | None:
        """The submitted frame's outcome once done (None if still running after ``timeout`` s);
        each outcome is returned once."""
        if not self._done.wait(timeout):
            return None
        err, self._error = self._error, None
        if err is not None:
            raise err
        out, self._outcome = self._outcome, None
        return out

    def _mark(self, start: float, end: float) -> None:
        self._track = (start, end)

    def _run(self) -> None:
        while (job := self._jobs.get()) is not None:
            try:
                self._outcome = track_frame(self.world, self.slam, *job, on_track=self._mark)
            except BaseException as exc:  # handed to the loop thread by wait()
                log.debug("SLAM worker: frame %d raised %r", job[2], exc)
                self._error = exc
            finally:
                self._done.set()

    def close(self) -> None:
        """Stop the thread after the frame in flight (if any)."""
        if self._thread.is_alive():
            self._jobs.put(None)
            self._thread.join()
