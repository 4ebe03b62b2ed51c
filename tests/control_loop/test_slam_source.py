"""Tests of the SLAM pose source: the real SLAM on stereo rendered at the robot's true pose,
its poses mapped to the robot frame and delivered late by the measured track time; the queue
arithmetic and the frame mapping against a perfect fake SLAM; lost tracking delivers nothing."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from dataclasses import replace

import numpy as np
import pytest

from control_loop import slam_source, slam_worker
from control_loop.pose_source import PoseSource
from control_loop.reference import LemniscateParams, lemniscate_path
from control_loop.slam_process import SlamProcess
from control_loop.slam_source import (
    SlamPoseSource,
    SlamSourceParams,
    base_poses_from_camera,
    control_site_xy,
    control_world,
    make_slam_pose_source,
    received_pose_metrics,
)
from control_loop.slam_worker import FrameOutcome
from vslam.errors import ControlError
from vslam.io.synthetic import CameraMount, SyntheticWorld, camera_pose_from_robot
from vslam.metrics import ape
from vslam.slam.settings import Settings
from vslam.slam.system import Pose, Slam

DT = 1e-3
LP = LemniscateParams()
CURVE = LP.curve()
SPEED = 0.27  # the reference's cruise speed (m/s)


def lemniscate_pose(t: float) -> np.ndarray:
    """True base pose driving the closed loop's lemniscate from its start at constant speed."""
    x, y, a = CURVE.evaluate(np.array([SPEED * t]))
    return np.array([x[0], y[0], a[0]])


def drive(
    src: SlamPoseSource, seconds: float, pose_fn: Callable[[float], np.ndarray] = lemniscate_pose
) -> list[tuple[float, np.ndarray, float]]:
    """Call ``measure`` at 1 kHz with the true pose; return (t, pose, stamp) of deliveries."""
    out = []
    for k in range(round(seconds / DT) + 1):
        t = k * DT
        m = src.measure(t, pose_fn(t))
        if m is not None:
            out.append((t, m[0], m[1]))
    return out


# ----------------------------------------------------------------------- geometry, no SLAM
def test_reference_and_slam_camera_path_agree_at_the_same_arc_length() -> None:
    # One lemniscate: the reference the controller follows and the path the SLAM source's
    # world is laid out around (and its camera would see) are the same curve at the same arc
    # length, to 1e-9 m, with no offset reconciled in between.
    lp = LemniscateParams(laps=1.0)
    ref = lemniscate_path(lp)
    assert ref.path_s is not None and ref.path_poses is not None
    n = len(ref.path_s)
    site = control_site_xy(lp, n)  # evenly spaced over one lap: the same arc lengths
    np.testing.assert_array_equal(np.linspace(0.0, ref.lap_length_m, n), ref.path_s)
    np.testing.assert_allclose(site, ref.path_poses[:, :2], rtol=0.0, atol=1e-9)
    x, y, heading = lp.curve().evaluate(ref.path_s)
    mount = CameraMount()
    idx = np.arange(0, n, 97)
    cam_ref = np.stack([camera_pose_from_robot(*ref.path_poses[i], mount) for i in idx])
    cam_src = np.stack([camera_pose_from_robot(x[i], y[i], heading[i], mount) for i in idx])
    np.testing.assert_allclose(cam_src[:, :3, 3], cam_ref[:, :3, 3], rtol=0.0, atol=1e-9)
    np.testing.assert_allclose(site[0], ref.start_pose[:2], atol=1e-12)
    # and it is the paper's curve: x − cx = L/2·sin σ, y − cy = W/2·sin 2σ ⇒
    # (y − cy)² = W²/L²·(x − cx)²·(1 − 4(x − cx)²/L²) (Gerono's implicit form)
    u, v = site[:, 0] - lp.center[0], site[:, 1] - lp.center[1]
    L, W = lp.length_m, lp.width_m
    np.testing.assert_allclose(v**2, (W / L) ** 2 * u**2 * (4.0 - 16.0 * u**2 / L**2),
                               atol=1e-9)


def test_base_from_camera_inverts_the_mount() -> None:
    mount = CameraMount()
    rng = np.random.default_rng(1)
    poses = np.column_stack([rng.uniform(-5, 5, 20), rng.uniform(-5, 5, 20),
                             rng.uniform(-3, 3, 20)])
    cams = np.stack([camera_pose_from_robot(*p, mount) for p in poses])
    got = base_poses_from_camera(cams, mount)
    np.testing.assert_allclose(got[:, :2], poses[:, :2], atol=1e-12)
    np.testing.assert_allclose(np.exp(1j * got[:, 2]), np.exp(1j * poses[:, 2]), atol=1e-12)


def test_bad_params_are_rejected() -> None:
    with pytest.raises(ControlError, match="queue"):
        SlamSourceParams(queue="fifo")  # type: ignore[arg-type]
    with pytest.raises(ControlError, match="rate_hz"):
        SlamSourceParams(rate_hz=0.0)
    with pytest.raises(ControlError, match="worker"):
        SlamSourceParams(worker="fork")  # type: ignore[arg-type]
    world = FakeWorld()
    with pytest.raises(ControlError, match="process"):  # its world is built in the process
        make_slam_pose_source(world=world, params=SlamSourceParams(worker="process"))  # type: ignore[arg-type]
    with pytest.raises(ControlError, match="process"):
        SlamPoseSource(PerfectSlam(world, lambda k: 0.0), world, lemniscate_pose(0.0),  # type: ignore[arg-type]
                       SlamSourceParams(worker="process"))


# ----------------------------------------------------------------------- perfect fake SLAM
class FakeWorld:
    """Stands in for SyntheticWorld: remembers the pose it was asked to render."""

    def __init__(self) -> None:
        self.mount = CameraMount()
        self.last: np.ndarray | None = None

    def render(self, T: np.ndarray, index: int = 0) -> tuple[np.ndarray, np.ndarray]:
        self.last = T
        img = np.zeros((8, 8), np.uint8)
        return img, img

    def close(self) -> None:
        pass


class PerfectSlam:
    """A SLAM that returns the exact camera pose in its first camera's frame after sleeping
    ``work_s`` (so the measured track time is known to be at least that)."""

    def __init__(self, world: FakeWorld, work_s: Callable[[int], float],
                 map_s: Callable[[int], float] = lambda k: 0.0) -> None:
        self.world = world
        self.work_s = work_s
        self.map_s = map_s  # an inline keyframe part (timed into timings["map"])
        self.T0: np.ndarray | None = None
        self.n = 0
        self.n_maps, self.relocalizations, self.n_keyframes = 1, 0, 0
        self.timings: dict[str, list[float]] = {"map": []}

    def track(self, frame: object) -> Pose | None:
        time.sleep(self.work_s(self.n))
        if (m := self.map_s(self.n)) > 0.0:
            t0 = time.perf_counter()
            time.sleep(m)
            self.timings["map"].append((time.perf_counter() - t0) * 1e3)
        self.n += 1
        T = self.world.last
        assert T is not None
        if self.T0 is None:
            self.T0 = T
        return Pose(0.0, np.linalg.inv(self.T0) @ T)

    def close(self) -> None:
        pass


def fake_source(queue: str, work_s: Callable[[int], float], worker: str = "thread",
                map_s: Callable[[int], float] = lambda k: 0.0) -> SlamPoseSource:
    world = FakeWorld()
    slam = PerfectSlam(world, work_s, map_s)
    params = SlamSourceParams(queue=queue, latency_s=0.004, worker=worker)  # type: ignore[arg-type]
    return SlamPoseSource(slam, world, lemniscate_pose(0.0), params)  # type: ignore[arg-type]


WORKERS = pytest.mark.parametrize("worker", ["thread", "inline"])


@WORKERS
def test_perfect_slam_gives_the_true_pose_late_by_track_time(worker: str) -> None:
    src = fake_source("independent", lambda k: 0.012, worker)
    assert isinstance(src, PoseSource)
    got = drive(src, 1.04)  # captures at 0, 0.05, …, 1.0, all delivered by 1.04
    stamps = np.array([s for _, _, s in got])
    np.testing.assert_allclose(stamps, np.arange(21) * 0.05, atol=1e-9)  # every capture
    recs = {r.stamp: r for r in src.records}
    for t, pose, stamp in got:
        r = recs[stamp]
        want = stamp + r.proc_ms / 1e3 + 0.004
        assert want - 1e-9 <= t < want + DT + 1e-9  # the first 1 ms step at or after ready
        assert r.track_ms >= 12.0
        np.testing.assert_allclose(pose, lemniscate_pose(stamp), atol=1e-9)
    st = src.stats()
    assert (st.captures, st.delivered, st.lost, st.dropped_busy) == (21, 21, 0, 0)


@WORKERS
def test_an_older_pose_ready_in_the_same_step_never_replaces_a_newer_one(
    worker: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Uneven track times (a loaded machine): capture 1 (stamp 0.05) takes 80.5 ms and capture
    # 2 (stamp 0.10) 30.2 ms, so 2 is ready at 0.1342, just before 1 at 0.1345, and both are
    # first seen at the 0.135 step. The newer pose (2) is delivered and the older superseded,
    # never the other way round (the measured times are replaced: no sleeps, deterministic).
    proc = {0: 20.0, 1: 80.5, 2: 30.2}
    real = slam_worker.track_frame

    def timed(world: object, slam: object, T_w_c: np.ndarray, stamp: float, index: int,
              on_track: Callable[[float, float], None] | None = None) -> FrameOutcome:
        out = real(world, slam, T_w_c, stamp, index, on_track)
        return replace(out, track_ms=proc.get(index, 10.0), map_ms=0.0)

    monkeypatch.setattr(slam_source, "track_frame", timed)  # inline
    monkeypatch.setattr(slam_worker, "track_frame", timed)  # on the worker thread
    src = fake_source("independent", lambda k: 0.0, worker)
    got = drive(src, 0.3)
    recs = src.records
    assert [(r.index, r.status) for r in recs[:4]] == [
        (0, "delivered"), (1, "superseded"), (2, "delivered"), (3, "delivered")]
    assert recs[2].ready < recs[1].ready and recs[1].ready - recs[2].ready < DT
    assert [round(s, 9) for _, _, s in got] == [0.0, 0.1, 0.15, 0.2, 0.25]
    assert got[1][0] == pytest.approx(0.135, abs=1e-9)
    for t, _, stamp in got:
        r = next(x for x in recs if x.stamp == stamp)
        assert r.ready - 1e-9 <= t < r.ready + DT + 1e-9
    for r in recs:  # the rule test_real_slam_poses_arrive_at_20_hz_late_by_track_time checks
        if r.status == "superseded":
            assert any(q.stamp > r.stamp and q.ready <= r.ready + DT for q in recs)
    src.close()


class MergingSlam(PerfectSlam):
    """A perfect SLAM that loses its map at frame 10, tracks frames 10-19 in a second map (its
    own frame: 1 m and 30° off), and merges that map into the first at frame 20 (issue 16 item
    5): from then on the poses are in the first map's frame again and one map is kept."""

    OFFSET = np.array([[math.cos(0.5), -math.sin(0.5), 0, 1.0], [math.sin(0.5), math.cos(0.5),
                       0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])

    def track(self, frame: object) -> Pose | None:
        k = self.n
        pose = super().track(frame)
        assert pose is not None
        self.n_maps = 2 if 10 <= k < 20 else 1
        return Pose(0.0, self.OFFSET @ pose.T_wc) if self.n_maps == 2 else pose


@WORKERS
def test_poses_of_a_map_merged_into_the_anchored_one_are_delivered_again(worker: str) -> None:
    """Frames of the second map are not delivered (their frame is unknown in the world); from
    the merge on the poses are in the anchored map's frame and delivered, at the true pose."""
    world = FakeWorld()
    slam = MergingSlam(world, lambda k: 0.002)
    src = SlamPoseSource(slam, world, lemniscate_pose(0.0),  # type: ignore[arg-type]
                         SlamSourceParams(queue="independent", latency_s=0.004, worker=worker))
    got = drive(src, 1.54)  # captures 0..30
    frame_of = {r.stamp: r.index for r in src.records}
    delivered = sorted(frame_of[s] for _, _, s in got)
    assert delivered == [*range(10), *range(20, 31)]
    for _, pose, stamp in got:
        np.testing.assert_allclose(pose, lemniscate_pose(stamp), atol=1e-9)
    st = src.stats()
    assert st.unanchored == 10 and st.maps == 1


@WORKERS
def test_latest_queue_drops_frames_while_busy(worker: str) -> None:
    # 70 ms of work per frame > the 50 ms period: a frame captured while busy waits for the
    # SLAM, is replaced if a newer one comes first, and each delay includes the wait.
    src = fake_source("latest", lambda k: 0.07, worker)
    got = drive(src, 1.0)
    recs = src.records
    busy = [r for r in recs if r.status == "busy"]
    done = [r for r in recs if r.status != "busy"]
    assert busy and len(done) < len(recs)
    finish = -math.inf
    for r in done:
        start = r.stamp if finish <= r.stamp + 1e-9 else finish
        assert start < r.stamp + 0.05 + 1e-9  # never older than one period when started
        finish = start + r.proc_ms / 1e3
        assert r.ready == pytest.approx(finish + 0.004, abs=1e-9)
    for t, _, stamp in got:
        r = next(x for x in recs if x.stamp == stamp)
        assert r.ready - 1e-9 <= t < r.ready + DT + 1e-9
    assert max(t - s for t, _, s in got) < 0.05 + 0.07 + 0.05  # delays stay bounded


def _steps_during_tracking(src: SlamPoseSource) -> tuple[list[int], list]:
    """Drive ``src`` for 1 s; per tracked frame, how many ``measure`` calls ran meanwhile."""
    steps: list[int] = []
    calls = [0]
    measure, track = src.measure, src.slam.track

    def counted(t: float, pose: np.ndarray) -> tuple[np.ndarray, float] | None:
        calls[0] += 1
        return measure(t, pose)

    def timed_track(frame: object) -> Pose | None:
        c0 = calls[0]
        out = track(frame)  # type: ignore[arg-type]
        steps.append(calls[0] - c0)
        return out

    src.slam.track = timed_track  # type: ignore[method-assign]
    src.measure = counted  # type: ignore[method-assign]
    return steps, drive(src, 1.0)


@WORKERS
def test_background_worker_lets_the_loop_run_while_it_tracks(worker: str) -> None:
    # The loop keeps stepping while the SLAM works (inline it stands still), yet every pose
    # arrives at the first step at or after its ready time, never before.
    src = fake_source("latest", lambda k: 0.03, worker)
    steps, got = _steps_during_tracking(src)
    assert (max(steps) > 0) is (worker == "thread"), steps
    recs = {r.stamp: r for r in src.records}
    for t, _, stamp in got:
        assert recs[stamp].ready - 1e-9 <= t < recs[stamp].ready + DT + 1e-9
    assert len(got) >= 15 and src.stats().late == 0
    src.close()


def test_keyframe_insertion_never_makes_a_pose_early_and_lateness_is_reported() -> None:
    # Every 3rd frame has a 40 ms inline keyframe part that does not count as delay: the loop
    # cannot know that until the frame is done, so such a pose may come late (reported), never
    # early; the others arrive on time.
    src = fake_source("latest", lambda k: 0.01, "thread", lambda k: 0.04 if k % 3 == 0 else 0.0)
    got = drive(src, 1.5)
    recs = {r.stamp: r for r in src.records}
    late = 0
    for t, _, stamp in got:
        r = recs[stamp]
        assert t >= r.ready - 1e-9
        if r.late_ms > 0.0:
            late += 1
            assert r.map_ms > 0.0 and t == pytest.approx(r.ready + r.late_ms / 1e3, abs=1e-9)
        else:
            assert t < r.ready + DT + 1e-9
    assert any(recs[stamp].map_ms > 0.0 for _, _, stamp in got)  # keyframe poses were checked
    st = src.stats()
    assert st.late == late and (late == 0) == (st.late_ms_max == 0.0)
    src.close()


def test_worker_error_reaches_the_loop() -> None:
    def work(k: int) -> float:
        if k == 3:
            raise ValueError("tracker blew up")
        return 0.001

    src = fake_source("latest", work, "thread")
    with pytest.raises(ValueError, match="tracker blew up"):
        drive(src, 1.0)
    src.close()


def test_all_queue_processes_every_frame_and_delays_grow() -> None:
    src = fake_source("all", lambda k: 0.07)
    got = drive(src, 1.0)
    d = [t - s for t, _, s in got]
    assert all(r.status != "busy" for r in src.records)
    assert d[-1] > d[0] + 0.15  # 20 ms more per frame piles up


# ----------------------------------------------------------------------- the real SLAM
@pytest.fixture(scope="module")
def world() -> Iterator[SyntheticWorld]:
    w = control_world(LP)
    yield w
    w.close()


@pytest.fixture(scope="module")
def slam_run(world: SyntheticWorld) -> tuple[SlamPoseSource, list]:
    src = SlamPoseSource(Slam(Settings(), world.camera), world, lemniscate_pose(0.0),
                         SlamSourceParams(queue="independent"))
    got = drive(src, 3.0)
    src.slam.close()
    return src, got


def test_real_slam_poses_arrive_at_20_hz_late_by_track_time(slam_run: tuple) -> None:
    src, got = slam_run
    # "independent": each capture is tracked and ready at stamp + its own track time; one
    # overtaken by a newer capture that was ready first is dropped as stale.
    st = src.stats()
    assert st.lost == 0 and st.unanchored == 0 and st.captures == 61
    stamps = np.array([s for _, _, s in got])
    grid = np.round(stamps / 0.05)
    np.testing.assert_allclose(stamps, grid * 0.05, atol=1e-9)  # on the 20 Hz capture grid
    assert np.all(np.diff(stamps) > 0)
    recs = src.records
    # Every capture is accounted for; how many are overtaken depends on this machine's
    # track time (a benchmark figure, bench_slam_in_loop.py), not on the logic.
    status = [r.status for r in recs]
    assert len(got) == status.count("delivered") >= 1
    assert len(recs) == 61 and set(status) <= {"delivered", "superseded", "pending"}
    by_stamp = {r.stamp: r for r in recs}
    for t, _, stamp in got:
        want = stamp + by_stamp[stamp].proc_ms / 1e3
        assert want - 1e-9 <= t < want + DT + 1e-9
    kf = [r for r in recs if r.map_ms > 0]  # keyframe + local BA: its own thread in ORB-SLAM3
    assert kf and st.keyframes >= len(kf)
    for r in recs:
        assert r.proc_ms == pytest.approx(r.track_ms - r.map_ms)
        if r.status == "superseded":
            assert any(q.stamp > r.stamp and q.ready <= r.ready + DT for q in recs)


def test_real_slam_received_poses_stay_near_truth(slam_run: tuple) -> None:
    src, got = slam_run
    err = np.array([np.hypot(*(p[:2] - lemniscate_pose(s)[:2])) for _, p, s in got])
    yaw = np.array([p[2] - lemniscate_pose(s)[2] for _, p, s in got])
    assert err.max() < 0.05  # a few cm over 0.8 m of driving
    assert np.abs(yaw).max() < math.radians(1.0)
    m = received_pose_metrics(src)
    assert m["pose_ape_rmse"] == pytest.approx(float(np.sqrt(np.mean(err**2))), rel=1e-6)
    assert m["delivered"] == len(got)


def test_received_pose_ape_matches_the_slam_runs(slam_run: tuple) -> None:
    # Base error = camera error − ΔR·lever, projected on the ground, so by the triangle
    # inequality |APE_base − APE_cam| ≤ |lever|·RMS(rotation error) + RMS(z error).
    src, _ = slam_run
    rec = src.received_trajectory()
    cam = src.slam_camera_trajectory()
    cam = cam[np.isin(cam.timestamps, rec.timestamps)]
    cam_truth = src.true_camera_trajectory()
    a_base = ape(src.true_trajectory(), rec).stats.rmse
    a_cam = ape(cam_truth, cam).stats.rmse
    rot = ape(cam_truth, cam, relation="rot-rad").stats.rmse
    truth_z = cam_truth[np.isin(cam_truth.timestamps, cam.timestamps)].positions[:, 2]
    z = float(np.sqrt(np.mean((cam.positions[:, 2] - truth_z) ** 2)))
    lever = float(np.linalg.norm(src.world.mount.T_base_cleft()[:3, 3]))
    assert abs(a_base - a_cam) <= lever * rot + z + 1e-6
    assert a_cam > 0  # a real SLAM is not exact, so the check has something to compare
    # And against the SLAM run's own score (its own frame, SE(3)-aligned): same to a few mm.
    m = received_pose_metrics(src)
    assert abs(m["pose_ape_se3_rmse"] - m["slam_ape_se3_rmse"]) <= lever * rot + z + 2e-3


@pytest.mark.slow
def test_slam_in_a_worker_process_matches_the_truth_and_reports_after_close() -> None:
    # The default source: render + SLAM in a worker process with its own world. Poses arrive
    # at their ready time near the true pose; the map, the SLAM's own trajectory and the
    # stats are there after the process has stopped.
    src = make_slam_pose_source(path_params=LP)
    assert isinstance(src.slam, SlamProcess)
    got = drive(src, 3.0)
    pts = src.world_map_points()
    src.close()
    assert not src.slam._proc.is_alive()
    recs = {r.stamp: r for r in src.records}
    assert len(got) >= 3
    for t, pose, stamp in got:
        r = recs[stamp]
        assert t >= r.ready - 1e-9 and (r.late_ms > 0.0 or t < r.ready + DT + 1e-9)
        assert np.hypot(*(pose[:2] - lemniscate_pose(stamp)[:2])) < 0.05
    assert pts.shape[0] > 100 and np.isfinite(pts).all()
    m = received_pose_metrics(src)
    assert m["delivered"] == len(got) and m["keyframes"] >= 1 and m["maps"] == 1
    assert m["slam_ape_se3_rmse"] is not None and m["slam_ape_se3_rmse"] < 0.05


def test_lost_tracking_delivers_nothing_and_recovers(
    world: SyntheticWorld, monkeypatch: pytest.MonkeyPatch
) -> None:
    black = set(range(10, 13))
    real = world.render

    def render(T: np.ndarray, *, index: int = 0, **kw: object) -> tuple:
        left, right = real(T, index=index)[:2]
        if index in black:
            return np.zeros_like(left), np.zeros_like(right)
        return left, right

    monkeypatch.setattr(world, "render", render)
    src = SlamPoseSource(Slam(Settings(), world.camera), world, lemniscate_pose(0.0),
                         SlamSourceParams(queue="independent"))
    got = drive(src, 1.2)
    src.slam.close()
    recs = src.records
    assert [r.status for r in recs if r.index in black] == ["lost"] * 3
    stamps = {s for _, _, s in got}
    assert not stamps & {r.stamp for r in recs if r.index in black}
    assert any(r.index > max(black) and r.stamp in stamps for r in recs)  # tracking resumed
    assert src.stats().lost == 3


def test_map_started_after_the_survey_is_not_delivered(
    world: SyntheticWorld, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Black first frames: the SLAM can only start its map later, away from the surveyed start,
    # so its frame is unknown in the world; nothing is delivered rather than a wrong pose.
    real = world.render

    def render(T: np.ndarray, *, index: int = 0, **kw: object) -> tuple:
        left, right = real(T, index=index)[:2]
        return (np.zeros_like(left), np.zeros_like(right)) if index < 2 else (left, right)

    monkeypatch.setattr(world, "render", render)
    src = SlamPoseSource(Slam(Settings(), world.camera), world, lemniscate_pose(0.0),
                         SlamSourceParams(queue="independent"))
    got = drive(src, 0.4)
    src.slam.close()
    st = src.stats()
    assert got == [] and st.delivered == 0
    assert st.unanchored >= 1 and st.unanchored == st.tracked
