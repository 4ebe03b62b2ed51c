"""``control_loop.slam_process``: the parent side (``SlamProcess``) and the worker's serve loop
(``_serve``) speak over a real ``multiprocessing`` pipe and shared track-time array, but the
worker runs on a thread with a fake world and SLAM instead of a spawned process with the real
ones, so each reply can be checked against what the fakes did. (The real spawned worker is
covered once, slow, in ``test_slam_source.py``.) Checked: frames in order with their poses,
counters and map mirrored to the parent, the final state kept after ``close``, errors raised by
``wait``, a worker dying mid-frame, the track clock, and the worker stopping when the parent
drops its end without closing."""

from __future__ import annotations

import gc
import multiprocessing
import os
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from typing import Any, ClassVar

import numpy as np
import pytest

import control_loop.slam_process as sp
import control_loop.slam_source
import vslam.slam.system
from control_loop.slam_process import SlamProcess, SlamSpec
from vslam.errors import ControlError
from vslam.slam.settings import Settings
from vslam.trajectory import Trajectory

WAIT_S = 10.0  # bound on any hand-over between the threads (reached only if the code hangs)


class FakeWorld:
    """What ``control_world`` builds: a camera, a renderer that remembers the pose, close()."""

    camera = "the-camera"

    def __init__(self) -> None:
        self.last: np.ndarray | None = None
        self.closed = False

    def render(self, T: np.ndarray, index: int = 0) -> tuple[np.ndarray, np.ndarray]:
        self.last = np.array(T)
        return np.zeros((8, 8), np.uint8), np.zeros((8, 8), np.uint8)

    def close(self) -> None:
        self.closed = True


class _Pose:
    def __init__(self, T: np.ndarray) -> None:
        self.T_wc = T


class _Map:
    def __init__(self) -> None:
        self.pos = np.zeros((0, 3))

    def point_ids(self) -> np.ndarray:
        return np.arange(self.pos.shape[0])


class FakeSlam:
    """Tracks the rendered pose exactly (shifted 1 m in y), adds one keyframe and one map
    point (at the camera position) per frame; ``behaviour`` may block or raise per index."""

    made: ClassVar[list[FakeSlam]] = []
    behaviour: ClassVar[dict[int, Any]] = {}

    def __init__(self, settings: Settings, camera: Any, local_ba: bool = True) -> None:
        self.settings, self.camera, self.local_ba = settings, camera, local_ba
        self.world: FakeWorld | None = None
        self.n_maps, self.relocalizations, self.n_keyframes = 1, 0, 0
        self.timings: dict[str, list[float]] = {"map": []}
        self.map = _Map()
        self.stamps: list[float] = []
        self.mats: list[np.ndarray] = []
        self.closed = False
        FakeSlam.made.append(self)

    def track(self, frame: Any) -> _Pose:
        act = FakeSlam.behaviour.get(frame.index)
        if act is not None:
            act()
        assert self.world is not None and self.world.last is not None
        T = self.world.last.copy()
        T[1, 3] += 1.0
        self.n_keyframes += 1
        self.relocalizations = frame.index // 2
        self.map.pos = np.vstack([self.map.pos, T[:3, 3]])
        self.stamps.append(frame.timestamp)
        self.mats.append(T)
        return _Pose(T)

    def online_trajectory(self) -> Trajectory:
        if not self.stamps:
            return Trajectory.empty("online")
        return Trajectory.from_matrices(np.array(self.stamps), np.stack(self.mats), "online")

    def close(self) -> None:
        self.closed = True


class ThreadProcess:
    """A ``Process`` stand-in running the target on a thread with its own copy of the child
    end of the pipe (the parent closes its copy after ``start``, as with a real process);
    the copy is closed when the target ends, as a dying process's would be."""

    def __init__(self, target: Any, args: tuple[Any, ...], name: str = "") -> None:
        self.target, self.args, self.name = target, args, name
        self.exitcode: int | None = None
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        conn, *rest = self.args
        try:
            self.target(conn, *rest)
            self.exitcode = 0
        except BaseException as exc:  # a worker dying: the pipe end closes below
            self.error = exc
            self.exitcode = 1
        finally:
            conn.close()

    def start(self) -> None:
        conn, *rest = self.args
        self.args = (Connection(os.dup(conn.fileno())), *rest)
        self.thread.start()

    def is_alive(self) -> bool:
        return self.thread.is_alive()

    def join(self, timeout: float | None = None) -> None:
        self.thread.join(timeout)


class _Ctx:
    RawArray = staticmethod(multiprocessing.RawArray)
    Pipe = staticmethod(multiprocessing.Pipe)
    Process = ThreadProcess


@dataclass
class Harness:
    """The fakes one test's worker uses."""

    worlds: list[FakeWorld] = field(default_factory=list)
    warm_ups: list[tuple[FakeWorld, SlamSpec]] = field(default_factory=list)
    procs: list[ThreadProcess] = field(default_factory=list)

    @property
    def slam(self) -> FakeSlam:
        (slam,) = FakeSlam.made
        return slam


@pytest.fixture
def harness(monkeypatch: pytest.MonkeyPatch) -> Iterator[Harness]:
    """Route ``SlamProcess`` to a thread worker with the fake world, SLAM and warm-up."""
    h = Harness()
    FakeSlam.made = []
    FakeSlam.behaviour = {}

    def control_world(path_params: Any, world_params: Any) -> FakeWorld:
        w = FakeWorld()
        h.worlds.append(w)
        return w

    def make_slam(settings: Settings, camera: Any, local_ba: bool = True) -> FakeSlam:
        slam = FakeSlam(settings, camera, local_ba)
        slam.world = h.worlds[-1]
        return slam

    class Mp:
        @staticmethod
        def get_context(method: str) -> type[_Ctx]:
            assert method == "spawn"
            return _Ctx

        @staticmethod
        def active_children() -> list[Any]:
            return []

    def process(target: Any, args: tuple[Any, ...], name: str = "") -> ThreadProcess:
        p = ThreadProcess(target, args, name)
        h.procs.append(p)
        return p

    monkeypatch.setattr(_Ctx, "Process", staticmethod(process))
    monkeypatch.setattr(sp, "mp", Mp)
    monkeypatch.setattr(sp, "_warm_up", lambda world, spec: h.warm_ups.append((world, spec)))
    monkeypatch.setattr(control_loop.slam_source, "control_world", control_world)
    monkeypatch.setattr(vslam.slam.system, "Slam", make_slam)
    yield h
    for p in h.procs:
        p.join(WAIT_S)
        assert not p.is_alive(), "the worker thread did not stop"


def _pose(x: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = (x, 0.0, 2.0)
    return T


def test_frames_round_trip_with_counters_map_and_final_state(harness: Harness) -> None:
    """Three frames: each outcome carries the pose the fake SLAM computed for that frame,
    the counters are mirrored after each, the map and trajectory read through the pipe equal
    the SLAM's; ``close`` finishes the SLAM, and its final state stays readable after."""
    spec = SlamSpec(settings=Settings(), local_ba=False)
    proc = SlamProcess(spec)
    for k in range(3):
        proc.submit(_pose(float(k)), 0.05 * k, k)
        out = proc.wait(WAIT_S)
        assert out is not None and out.T_slam_cam is not None
        np.testing.assert_array_equal(out.T_slam_cam[:3, 3], (k, 1.0, 2.0))
        assert proc.n_keyframes == k + 1 and proc.relocalizations == k // 2
        assert proc.n_maps == 1
    slam = harness.slam
    assert slam.local_ba is False and slam.camera == "the-camera"  # built from the spec
    assert len(harness.warm_ups) == 1 and harness.warm_ups[0][0] is harness.worlds[0]
    assert np.isfinite(proc.startup_s) and proc.startup_s >= 0.0
    np.testing.assert_array_equal(proc.map.pos, [[0, 1, 2], [1, 1, 2], [2, 1, 2]])
    np.testing.assert_array_equal(proc.map.point_ids(), [0, 1, 2])
    traj = proc.online_trajectory()
    np.testing.assert_allclose(traj.timestamps, [0.0, 0.05, 0.10])
    np.testing.assert_allclose(traj.positions, [[0, 1, 2], [1, 1, 2], [2, 1, 2]])
    assert not slam.closed
    proc.close()
    assert slam.closed and harness.worlds[0].closed
    assert not harness.procs[0].is_alive()
    np.testing.assert_allclose(proc.online_trajectory().positions[:, 0], [0, 1, 2])
    assert proc.map.pos.shape == (3, 3)
    proc.close()  # again: nothing to do


def test_tracking_error_is_raised_by_wait_and_the_worker_carries_on(harness: Harness) -> None:
    """A ``track`` that raises in the worker is raised by ``wait`` with its message; a
    second ``submit`` before collecting is refused; the next frame is tracked normally."""

    def boom() -> None:
        raise ValueError("tracker blew up on frame 1")

    FakeSlam.behaviour[1] = boom
    proc = SlamProcess(SlamSpec())
    try:
        proc.submit(_pose(0.0), 0.0, 0)
        with pytest.raises(RuntimeError, match="previous frame was not collected"):
            proc.submit(_pose(0.5), 0.025, 9)
        assert proc.wait(WAIT_S) is not None
        proc.submit(_pose(1.0), 0.05, 1)
        with pytest.raises(ValueError, match="tracker blew up on frame 1"):
            proc.wait(WAIT_S)
        proc.submit(_pose(2.0), 0.10, 2)
        out = proc.wait(WAIT_S)
        assert out is not None and out.T_slam_cam is not None
        assert out.T_slam_cam[0, 3] == 2.0
        assert proc.n_keyframes == 2  # frame 1 never reached the keyframe count
    finally:
        proc.close()


def test_tracking_for_s_follows_the_frame_in_flight(harness: Harness) -> None:
    """0 while idle; while the worker is inside ``track`` it lies between 0 and the time
    since the submit (the worker's start time comes through the shared array); 0 again once
    the frame is collected."""
    gate, started = threading.Event(), threading.Event()

    def hold() -> None:
        started.set()
        assert gate.wait(WAIT_S)

    FakeSlam.behaviour[0] = hold
    proc = SlamProcess(SlamSpec())
    try:
        assert proc.tracking_for_s() == 0.0
        t0 = time.perf_counter()
        proc.submit(_pose(0.0), 0.0, 0)
        assert started.wait(WAIT_S)
        during = proc.tracking_for_s()
        t1 = time.perf_counter()
        assert 0.0 < during <= t1 - t0
        assert proc.wait(0.0) is None  # still tracking
        gate.set()
        assert proc.wait(WAIT_S) is not None
        assert proc.tracking_for_s() == 0.0
    finally:
        gate.set()
        proc.close()


def test_a_worker_dying_mid_frame_is_a_control_error(harness: Harness) -> None:
    """The worker ends without answering (here ``SystemExit`` out of ``track``, which the
    serve loop does not catch): ``wait`` raises ``ControlError`` naming the exit code, and
    ``close`` then keeps an empty trajectory and map."""

    def die() -> None:
        raise SystemExit(1)

    FakeSlam.behaviour[0] = die
    proc = SlamProcess(SlamSpec())
    proc.submit(_pose(0.0), 0.0, 0)
    with pytest.raises(ControlError, match=r"exited \(code 1\) before answering"):
        proc.wait(WAIT_S)
    harness.procs[0].join(WAIT_S)
    assert harness.worlds[0].closed  # the serve loop's finally ran
    proc.close()
    assert len(proc.online_trajectory()) == 0 and proc.map.pos.shape == (0, 3)


def _start_and_drop(harness: Harness) -> None:
    proc = SlamProcess(SlamSpec())
    proc.submit(_pose(0.0), 0.0, 0)
    assert proc.wait(WAIT_S) is not None
    # returning drops the last reference without close()


def test_a_dropped_unclosed_process_hangs_up_and_the_worker_stops(harness: Harness) -> None:
    """A ``SlamProcess`` collected without ``close`` hangs up its pipe end (its finaliser),
    so the worker's loop ends, closing its SLAM and world: nothing is left to hang the
    interpreter's exit."""
    _start_and_drop(harness)
    gc.collect()
    worker = harness.procs[0]
    worker.join(WAIT_S)
    assert not worker.is_alive() and worker.error is None
    assert harness.slam.closed and harness.worlds[0].closed
