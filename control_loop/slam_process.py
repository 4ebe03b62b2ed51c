"""The SLAM pose source's render + track in a worker process (no GIL shared with the loop).

:class:`SlamProcess` starts a ``spawn`` process that builds its own world around the control
path and its own ``Slam`` from a picklable :class:`SlamSpec`, then renders and tracks one
frame at a time (:func:`control_loop.slam_worker.track_frame`). To the pose source it is both
the worker (``submit`` / ``tracking_for_s`` / ``wait`` / ``close``, as
:class:`~control_loop.slam_worker.SlamWorker`) and the SLAM (the counters, ``online_trajectory``
and the map the results need, mirrored from the process after each frame and at the end).
The track start and end times are shared as ``perf_counter`` values (one monotonic clock per
machine on Linux), so the loop's wait bound is the same as with the thread.
"""

from __future__ import annotations

import logging
import math
import multiprocessing as mp
import multiprocessing.util as mp_util
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from typing import Any

import numpy as np
from numpy.typing import NDArray

from control_loop.reference import LemniscateParams
from control_loop.slam_worker import FrameOutcome, track_frame, tracked_s
from vslam.arrays import F64
from vslam.errors import ControlError
from vslam.io.synthetic import WorldParams
from vslam.slam.settings import Settings
from vslam.trajectory import Trajectory

__all__ = ["SlamProcess", "SlamSpec"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SlamSpec:
    """What the worker process builds: the SLAM's settings and BA switch, the world's
    parameters and the control path it is laid out around."""

    settings: Settings = field(default_factory=Settings)
    path_params: LemniscateParams | None = None
    world_params: WorldParams | None = None
    local_ba: bool = True


@dataclass(frozen=True)
class _SlamState:
    """The SLAM's counters after a frame (mirrored into the parent)."""

    n_maps: int
    relocalizations: int
    n_keyframes: int


@dataclass(frozen=True)
class _MapPoints:
    """A snapshot of the SLAM map's points in its own frame (what ``world_map_points`` reads)."""

    pos: F64

    def point_ids(self) -> NDArray[np.int64]:
        """Indices of every point of the snapshot."""
        return np.arange(self.pos.shape[0])


def _state(slam: Any) -> _SlamState:
    return _SlamState(int(slam.n_maps), int(slam.relocalizations), int(slam.n_keyframes))


def _snapshot(slam: Any) -> tuple[Trajectory, F64]:
    """Online trajectory and map points of the SLAM as they are now."""
    mp_ = slam.map
    ids = mp_.point_ids()
    pts = np.asarray(mp_.pos[ids], dtype=np.float64) if len(ids) else np.zeros((0, 3))
    return slam.online_trajectory(), pts


def _warm_up(world: Any, spec: SlamSpec) -> None:
    """Track two frames at the path's start with a throw-away SLAM: the first ``track`` of a
    fresh process pays its lazy imports and caches (seconds), which in the loop would hold
    back the first pose past the supervisor's stale-pose timeout."""
    from control_loop.reference import lemniscate_path
    from vslam.io.synthetic import camera_pose_from_robot
    from vslam.slam.system import Slam

    x, y, yaw = lemniscate_path(spec.path_params).start_pose
    slam = Slam(spec.settings, world.camera, local_ba=spec.local_ba)
    try:
        for k in range(2):
            T = camera_pose_from_robot(x + 0.02 * k * math.cos(yaw), y + 0.02 * k * math.sin(yaw),
                                       yaw, world.mount)
            track_frame(world, slam, T, 0.05 * k, k)
    finally:
        slam.close()


def _serve(conn: Connection, spec: SlamSpec, track_times: Any) -> None:
    """The worker process: build world + SLAM, then answer frame / snapshot / finish requests."""
    from control_loop.slam_source import control_world
    from vslam.slam.system import Slam

    w0 = time.perf_counter()
    world = control_world(spec.path_params, spec.world_params)
    _warm_up(world, spec)
    slam = Slam(spec.settings, world.camera, local_ba=spec.local_ba)
    conn.send(("ready", time.perf_counter() - w0, None))

    def mark(start: float, end: float) -> None:
        track_times[1] = end  # end first: a reader never pairs a new start with an old end
        track_times[0] = start

    try:
        while _answer(conn, conn.recv(), world, slam, mark):
            pass
    except (EOFError, OSError):  # the loop's process hung up: stop
        slam.close()
    finally:
        world.close()
        _stop_children()


def _answer(conn: Connection, msg: tuple[Any, ...], world: Any, slam: Any,
            mark: Callable[[float, float], None]) -> bool:
    """Answer one request (frame / snapshot / finish); False after "finish"."""
    if msg[0] == "frame":
        try:
            out = track_frame(world, slam, *msg[1:], on_track=mark)
        except Exception as exc:  # handed to the loop by wait()
            conn.send(("error", exc, None))
        else:
            conn.send(("done", out, _state(slam)))
        return True
    if msg[0] == "snapshot":
        conn.send(("snapshot", _snapshot(slam), _state(slam)))
        return True
    slam.close()
    conn.send(("final", _snapshot(slam), _state(slam)))
    return False


def _stop_children(wait_s: float = 5.0) -> None:
    """Join this process's children (the SLAM's BA pool, already told to stop by
    ``Slam.close``), terminating any still there after ``wait_s``: a spawned process's exit
    joins them before the pool's own exit hook could stop them, and would hang."""
    for child in mp.active_children():
        child.join(wait_s)
        if child.is_alive():
            child.terminate()
            child.join(wait_s)


def _hang_up(conn: Connection) -> None:
    """Close the parent's end of the pipe (the worker process then stops)."""
    conn.close()


class SlamProcess:
    """Render + track in a worker process; the pose source's worker and SLAM (module doc)."""

    def __init__(self, spec: SlamSpec) -> None:
        ctx = mp.get_context("spawn")  # no fork of a multi-threaded process
        self._track_times = ctx.RawArray("d", [math.nan, math.nan])  # track() start, end
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_serve, args=(child, spec, self._track_times),
                                 name="slam-worker")  # not daemonic: its SLAM has a BA pool
        self._proc.start()
        child.close()
        # An unclosed source must not hang the interpreter's exit (which joins the process
        # after running these finalisers): hanging up the pipe makes the process stop.
        mp_util.Finalize(self, _hang_up, args=(self._conn,), exitpriority=10)
        self._busy = False
        self._final: tuple[Trajectory, F64] | None = None
        self.n_maps, self.relocalizations, self.n_keyframes = 0, 0, 0
        self.startup_s = math.nan  # world + SLAM build time in the process

    # ------------------------------------------------------------ worker protocol
    def _next(self, timeout: float | None) -> tuple[str, Any] | None:
        """The next reply after the start-up notice (None: none within ``timeout`` s), with the
        SLAM's counters mirrored from it."""
        deadline = None if timeout is None else time.perf_counter() + timeout
        while True:
            left = None if deadline is None else max(0.0, deadline - time.perf_counter())
            if not self._conn.poll(left):
                return None
            try:
                kind, payload, state = self._conn.recv()
            except (EOFError, OSError) as exc:
                raise ControlError(f"SLAM worker process: exited (code {self._proc.exitcode}) "
                                   "before answering") from exc
            if kind == "ready":
                self.startup_s = float(payload)
                log.info("SLAM worker process ready (world + SLAM built in %.1f s)", payload)
                continue
            if state is not None:
                self.n_maps, self.relocalizations, self.n_keyframes = (
                    state.n_maps, state.relocalizations, state.n_keyframes)
            return kind, payload

    def submit(self, T_w_c: F64, stamp: float, index: int) -> None:
        """Send one frame to render + track (the previous one must have been collected)."""
        if self._busy:
            raise RuntimeError("SlamProcess.submit: the previous frame was not collected")
        self._track_times[0] = self._track_times[1] = math.nan
        self._busy = True
        self._conn.send(("frame", np.asarray(T_w_c, dtype=np.float64), float(stamp), int(index)))

    def tracking_for_s(self) -> float:
        """Wall seconds the frame in flight has been tracked so far (0 while it renders)."""
        return tracked_s(*self._track_times[:]) if self._busy else 0.0

    def wait(self, timeout: float | None = None) -> FrameOutcome | None:
        """The submitted frame's outcome once done (None if not within ``timeout`` s); an
        exception raised in the process while tracking is raised here."""
        if not self._busy or (reply := self._next(timeout)) is None:
            return None
        self._busy = False
        kind, payload = reply
        if kind == "error":
            raise payload
        out: FrameOutcome = payload
        return out

    # ------------------------------------------------------------ SLAM protocol
    def _current(self) -> tuple[Trajectory, F64]:
        if self._final is not None:
            return self._final
        if self._busy:
            self.wait(None)
        self._conn.send(("snapshot",))
        reply = self._next(None)
        assert reply is not None
        return reply[1]  # type: ignore[no-any-return]

    def online_trajectory(self) -> Trajectory:
        """The SLAM's published camera poses (its own frame) so far."""
        return self._current()[0]

    @property
    def map(self) -> _MapPoints:
        """The SLAM map's points now (own frame)."""
        return _MapPoints(self._current()[1])

    def close(self) -> None:
        """Finish local mapping in the process, keep its final trajectory and map, stop it."""
        if self._final is not None:
            return
        if self._proc.is_alive():
            if self._busy:
                self.wait(None)
            self._conn.send(("finish",))
            reply = self._next(None)
            assert reply is not None
            self._final = reply[1]
            self._proc.join(timeout=30.0)
        else:
            self._final = (Trajectory.empty("frames"), np.zeros((0, 3)))
        self._conn.close()
