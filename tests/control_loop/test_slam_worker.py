"""``control_loop.slam_worker``: one frame rendered and tracked (timings split into render /
track / its keyframe part, the pose handed back), the track clock ``tracked_s``, and the
background thread ``SlamWorker`` (one frame at a time, errors re-raised by ``wait``). A fake
world and SLAM stand in, so every figure the worker reports can be checked against what the
fakes were asked and did; the real SLAM behind it is tested in ``test_slam_source.py``."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

from control_loop.slam_worker import FrameOutcome, SlamWorker, track_frame, tracked_s
from vslam.camera import StereoFrame

WAIT_S = 10.0  # generous bound on any thread hand-over (never reached unless the code hangs)


class FakeWorld:
    """Renders an 8×8 pair whose left image encodes the frame index; remembers each call."""

    def __init__(self) -> None:
        self.calls: list[tuple[np.ndarray, int]] = []

    def render(self, T: np.ndarray, index: int = 0) -> tuple[np.ndarray, np.ndarray, str]:
        self.calls.append((np.array(T), index))
        left = np.full((8, 8), index % 256, np.uint8)
        return left, np.zeros((8, 8), np.uint8), "extra channel (ignored)"


class _Pose:
    def __init__(self, T: np.ndarray) -> None:
        self.T_wc = T


class FakeSlam:
    """Returns ``T_w_c`` of the last render shifted by 1 m in x (or None on ``lost`` frames),
    appends ``map_ms`` to its keyframe timings, can block on ``gate`` and raise on ``fail``."""

    def __init__(self, world: FakeWorld, lost: tuple[int, ...] = (), fail: tuple[int, ...] = (),
                 map_ms: tuple[float, ...] = (2.0, 3.0)) -> None:
        self.world = world
        self.lost, self.fail, self.map_ms = lost, fail, map_ms
        self.timings: dict[str, list[float]] = {"map": [100.0]}  # from before: not this frame's
        self.frames: list[StereoFrame] = []
        self.started = threading.Event()
        self.gate: threading.Event | None = None

    def track(self, frame: StereoFrame) -> _Pose | None:
        self.frames.append(frame)
        self.started.set()
        if self.gate is not None:
            assert self.gate.wait(WAIT_S), "test never released the gate"
        if frame.index in self.fail:
            raise ValueError(f"tracker blew up on frame {frame.index}")
        self.timings["map"].extend(self.map_ms)
        if frame.index in self.lost:
            return None
        T = self.world.calls[-1][0].copy()
        T[0, 3] += 1.0
        return _Pose(T)


def _pose(x: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = (x, 2.0, 0.5)
    return T


# --------------------------------------------------------------------------- tracked_s
def test_tracked_s_is_zero_before_start_then_elapsed_then_the_whole_call() -> None:
    """NaN start: not started (0, whatever the end says); finite end: exactly end − start;
    NaN end: elapsed up to now, bracketed by perf_counter read before and after the call."""
    assert tracked_s(math.nan, math.nan) == 0.0
    assert tracked_s(math.nan, 5.0) == 0.0
    assert tracked_s(2.5, 4.0) == 1.5  # 4.0 − 2.5, exact in binary
    start = time.perf_counter() - 3.0
    lo = time.perf_counter() - start
    got = tracked_s(start, math.nan)
    hi = time.perf_counter() - start
    assert lo <= got <= hi and got >= 3.0


# --------------------------------------------------------------------------- track_frame
def test_track_frame_renders_at_the_pose_and_reports_only_this_frames_keyframe_time() -> None:
    """The world renders at the given pose and index, the SLAM sees that pair with the stamp,
    ``map_ms`` sums only the keyframe timings this call added (2 + 3 ms, not the earlier
    100 ms), and the SLAM pose comes back as float64."""
    world = FakeWorld()
    slam = FakeSlam(world)
    T = _pose(4.0)
    out = track_frame(world, slam, T, 1.25, 7)
    assert isinstance(out, FrameOutcome)
    assert len(world.calls) == 1 and world.calls[0][1] == 7
    np.testing.assert_array_equal(world.calls[0][0], T)
    frame = slam.frames[0]
    assert (frame.timestamp, frame.index) == (1.25, 7)
    assert int(frame.left[0, 0]) == 7  # the pair rendered for this index, the 3rd item dropped
    assert out.map_ms == 5.0
    assert out.T_slam_cam is not None and out.T_slam_cam.dtype == np.float64
    expected = T.copy()
    expected[0, 3] += 1.0
    np.testing.assert_array_equal(out.T_slam_cam, expected)
    assert out.render_ms >= 0.0 and out.track_ms >= 0.0


def test_track_frame_gives_no_pose_when_tracking_is_lost() -> None:
    """A ``track`` returning None gives an outcome without a pose (and still its timings)."""
    world = FakeWorld()
    out = track_frame(world, FakeSlam(world, lost=(3,)), _pose(0.0), 0.15, 3)
    assert out.T_slam_cam is None and out.map_ms == 5.0


def test_on_track_brackets_the_track_call_and_matches_track_ms() -> None:
    """``on_track`` is called once before ``Slam.track`` runs (end NaN) and once after with
    the same start; ``track_ms`` is exactly (end − start) × 1000 of those two times."""
    world = FakeWorld()
    slam = FakeSlam(world)
    calls: list[tuple[float, float, int]] = []

    def on_track(start: float, end: float) -> None:
        calls.append((start, end, len(slam.frames)))  # how many frames the SLAM had seen

    out = track_frame(world, slam, _pose(1.0), 0.05, 1, on_track=on_track)
    assert len(calls) == 2
    (s0, e0, seen0), (s1, e1, seen1) = calls
    assert math.isnan(e0) and seen0 == 0  # before track ran
    assert s1 == s0 and seen1 == 1 and e1 >= s1
    assert out.track_ms == (e1 - s1) * 1e3


# --------------------------------------------------------------------------- SlamWorker
def _worker_threads() -> set[threading.Thread]:
    return {t for t in threading.enumerate() if t.name == "slam-worker"}


def test_worker_returns_each_outcome_once_and_stops_on_close() -> None:
    """Frames submitted one after the other come back with their own poses; a collected
    outcome is not returned again; ``close`` ends the worker's thread."""
    before = _worker_threads()
    world = FakeWorld()
    worker = SlamWorker(world, FakeSlam(world))
    (thread,) = _worker_threads() - before
    for k in range(3):
        worker.submit(_pose(float(k)), 0.05 * k, k)
        out = worker.wait(WAIT_S)
        assert out is not None and out.T_slam_cam is not None
        assert out.T_slam_cam[0, 3] == pytest.approx(k + 1.0)  # x of frame k, shifted 1 m
        assert worker.wait(0.0) is None  # returned once
    worker.close()
    assert not thread.is_alive()
    worker.close()  # a second close is harmless


def test_worker_refuses_a_second_frame_while_one_is_in_flight_and_times_its_track() -> None:
    """While a frame is being tracked ``wait(0)`` gives None, ``submit`` refuses, and
    ``tracking_for_s`` is between 0 and the time since the submit; once done it is the
    frame's whole track time (``track_ms``)."""
    world = FakeWorld()
    slam = FakeSlam(world)
    slam.gate = threading.Event()
    worker = SlamWorker(world, slam)
    try:
        assert worker.tracking_for_s() == 0.0  # nothing submitted
        t0 = time.perf_counter()
        worker.submit(_pose(0.0), 0.0, 0)
        assert slam.started.wait(WAIT_S)
        during = worker.tracking_for_s()
        t1 = time.perf_counter()
        assert 0.0 <= during <= t1 - t0
        assert worker.wait(0.0) is None
        with pytest.raises(RuntimeError, match="previous frame was not collected"):
            worker.submit(_pose(1.0), 0.05, 1)
        slam.gate.set()
        out = worker.wait(WAIT_S)
        assert out is not None
        assert worker.tracking_for_s() == pytest.approx(out.track_ms * 1e-3, rel=1e-12)
    finally:
        if slam.gate is not None:
            slam.gate.set()
        worker.close()


def test_worker_hands_a_tracking_error_to_wait_and_keeps_working() -> None:
    """An exception raised by ``track`` on the thread is raised by ``wait`` (the same
    exception), once; the next frame is tracked normally."""
    world = FakeWorld()
    worker = SlamWorker(world, FakeSlam(world, fail=(1,)))
    try:
        worker.submit(_pose(0.0), 0.0, 0)
        assert worker.wait(WAIT_S) is not None
        worker.submit(_pose(1.0), 0.05, 1)
        with pytest.raises(ValueError, match="tracker blew up on frame 1"):
            worker.wait(WAIT_S)
        assert worker.wait(0.0) is None  # raised once, not again
        worker.submit(_pose(2.0), 0.10, 2)
        out = worker.wait(WAIT_S)
        assert out is not None and out.T_slam_cam is not None
        assert out.T_slam_cam[0, 3] == pytest.approx(3.0)
    finally:
        worker.close()
