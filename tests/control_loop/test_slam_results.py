"""``control_loop.slam_results``: the accuracy of the poses a SLAM-fed controller received
(``received_pose_metrics``) on trajectories built here with known errors (a rigid offset, a
constant shift, a frame change) so each figure is known in closed form; and the stale-pose
explanation (``explain_stale_stop``) on hand-built capture records whose sentence is derived
by hand, branch by branch (the closed-loop version is in ``test_monte_carlo.py``)."""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from control_loop.slam_results import _round_down, explain_stale_stop, received_pose_metrics
from control_loop.slam_source import CaptureRecord, SlamSourceParams
from vslam.trajectory import Trajectory


def _planar(x: np.ndarray, y: np.ndarray, yaw: np.ndarray, z: float = 0.0) -> np.ndarray:
    """(N,4,4) poses at (x, y, z) turned by ``yaw`` about z."""
    T = np.tile(np.eye(4), (len(x), 1, 1))
    c, s = np.cos(yaw), np.sin(yaw)
    T[:, 0, 0], T[:, 0, 1], T[:, 1, 0], T[:, 1, 1] = c, -s, s, c
    T[:, 0, 3], T[:, 1, 3], T[:, 2, 3] = x, y, z
    return T


def _rigid(yaw_deg: float, t: tuple[float, float, float]) -> np.ndarray:
    return _planar(np.array([t[0]]), np.array([t[1]]), np.radians([yaw_deg]), t[2])[0]


STAMPS = np.arange(41) * 0.05  # 2 s at 20 Hz
X = STAMPS.copy()  # 1 m/s along x: a 2 m path
Y = 0.2 * np.sin(2.0 * STAMPS)
YAW = np.arctan2(0.4 * np.cos(2.0 * STAMPS), 1.0)
BASE = _planar(X, Y, YAW)
CAM = BASE @ _rigid(-90.0, (0.3, 0.0, 2.0))  # some camera mount
OFFSET = _rigid(10.0, (0.3, -0.2, 0.0))  # the received poses' rigid error


class FakeSource:
    """What ``received_pose_metrics`` reads of a ``SlamPoseSource``."""

    def __init__(self, rec_idx: np.ndarray, cam_idx: np.ndarray, online_idx: np.ndarray,
                 base: np.ndarray = BASE) -> None:
        self.base, self.rec_idx, self.cam_idx = base, rec_idx, cam_idx
        online = np.linalg.inv(CAM[0]) @ CAM[online_idx]  # the SLAM's own frame
        self.slam = SimpleNamespace(online_trajectory=lambda: _traj(online_idx, online))

    def true_trajectory(self) -> Trajectory:
        return Trajectory.from_matrices(STAMPS[:len(self.base)], self.base, "truth")

    def received_trajectory(self) -> Trajectory:
        if not len(self.rec_idx):
            return Trajectory.empty("rec")
        return _traj(self.rec_idx, OFFSET @ self.base[self.rec_idx])

    def true_camera_trajectory(self) -> Trajectory:
        return Trajectory.from_matrices(STAMPS, CAM, "cam truth")

    def slam_camera_trajectory(self) -> Trajectory:
        if not len(self.cam_idx):
            return Trajectory.empty("cam")
        shifted = CAM[self.cam_idx].copy()
        shifted[:, 0, 3] += 0.1  # 10 cm off in x everywhere
        return _traj(self.cam_idx, shifted)

    def stats(self) -> Any:
        return SimpleNamespace(to_json=lambda: {"delivered": len(self.rec_idx), "captures": 41})


def _traj(idx: np.ndarray, mats: np.ndarray) -> Trajectory:
    if not len(idx):
        return Trajectory.empty("online")
    return Trajectory.from_matrices(STAMPS[idx], mats, "t")


def test_received_pose_figures_match_the_errors_put_in() -> None:
    """Received = every other true pose under a 10° / (0.3, −0.2) m rigid error: unaligned
    APE is the RMS of that offset's displacement (numpy), heading error 10°, SE(3)-aligned
    APE and RPE (relative motion is unchanged by a rigid error) ~0; the SLAM camera 10 cm
    off gives exactly 0.1 m; its own-frame trajectory aligns to ~0; stats are merged in."""
    rec = np.arange(0, 41, 2)
    m = received_pose_metrics(FakeSource(rec, np.arange(41), np.arange(41)))
    p = BASE[rec, :3, 3]
    moved = p @ OFFSET[:3, :3].T + OFFSET[:3, 3]
    want = math.sqrt(float(np.mean(np.sum((moved - p) ** 2, axis=1))))
    assert m["pose_ape_rmse"] == pytest.approx(want, rel=1e-9)
    assert want > 0.25  # a real error, not zero
    assert m["pose_yaw_rmse_deg"] == pytest.approx(10.0, rel=1e-9)
    assert m["pose_ape_se3_rmse"] == pytest.approx(0.0, abs=1e-9)
    assert m["pose_rpe_rmse"] == pytest.approx(0.0, abs=1e-9)
    assert m["slam_cam_ape_rmse"] == pytest.approx(0.1, rel=1e-9)
    assert m["slam_ape_se3_rmse"] == pytest.approx(0.0, abs=1e-9)
    assert m["delivered"] == 21 and m["captures"] == 41


def test_figures_needing_more_poses_are_none() -> None:
    """Two received poses: APE and heading are defined, SE(3) alignment and RPE are not
    (need 3); no received pose, no SLAM camera pose and < 3 online poses: all None."""
    m = received_pose_metrics(FakeSource(np.array([0, 40]), np.array([], int), np.array([0, 1])))
    assert m["pose_ape_rmse"] is not None and m["pose_yaw_rmse_deg"] == pytest.approx(10.0)
    assert m["pose_ape_se3_rmse"] is None and m["pose_rpe_rmse"] is None
    assert m["slam_cam_ape_rmse"] is None and m["slam_ape_se3_rmse"] is None
    m = received_pose_metrics(FakeSource(np.array([], int), np.array([], int), np.array([], int)))
    assert {k: m[k] for k in ("pose_ape_rmse", "pose_yaw_rmse_deg", "pose_ape_se3_rmse",
                              "pose_rpe_rmse")} == dict.fromkeys(
        ("pose_ape_rmse", "pose_yaw_rmse_deg", "pose_ape_se3_rmse", "pose_rpe_rmse"))
    assert m["delivered"] == 0


def test_rpe_over_a_path_shorter_than_one_metre_is_none_not_an_error() -> None:
    """Ten poses 5 cm apart (0.45 m of path): no pose pair is 1 m apart, so the 1 m RPE is
    None while the SE(3)-aligned APE is still computed."""
    rec = np.arange(10)
    m = received_pose_metrics(FakeSource(rec, rec, rec, base=BASE[:10]))
    assert m["pose_rpe_rmse"] is None
    assert m["pose_ape_se3_rmse"] == pytest.approx(0.0, abs=1e-9)


# --------------------------------------------------------------------------- stale stops
def _rec(k: int, status: str, proc_ms: float = math.nan, delivered_at: float = math.nan,
         ready: float = math.nan, pose: bool = True) -> CaptureRecord:
    stamp = k / 20.0
    return CaptureRecord(k, stamp, np.zeros(3), status, proc_ms=proc_ms, ready=ready,
                         delivered_at=delivered_at, pose=np.zeros(3) if pose else None)


def _source(records: list[CaptureRecord], scale: float = 1.0) -> Any:
    return SimpleNamespace(records=records, params=SlamSourceParams(time_scale=scale))


def test_only_a_stale_pose_stop_is_explained() -> None:
    """No stop, or a stop of another kind: None."""
    src = _source([_rec(0, "delivered", 40.0, 0.04, 0.04)])
    assert explain_stale_stop(src, None, None, 0.5) is None
    assert explain_stale_stop(src, "cross-track error 0.61 m > 0.50 m", 1.0, 0.5) is None


def test_slow_frame_explanation_with_both_rerun_hints() -> None:
    """Frames 0, 1 delivered (40 ms); frame 2 (t = 0.10 s) takes 900 ms and is ready at
    1.00 s; 3..12 dropped busy; braking at 0.61 s with a 0.5 s timeout. By hand: p99 of
    [40, 40, 900] = 40 + 0.98 × 860 = 882.8 ms → 0.88 s; new scale 0.5 × 0.5 / 0.9 = 0.277…
    → 0.27 (1/0.27 = 3.7×); the gap 1.00 − 0.05 = 0.95 s > 0.5 → ceil(0.95 × 1.2 × 20)/20 =
    1.15 s."""
    recs = [_rec(0, "delivered", 40.0, 0.04, 0.04), _rec(1, "delivered", 40.0, 0.10, 0.09),
            _rec(2, "pending", 900.0, ready=1.00), *(_rec(k, "busy") for k in range(3, 13))]
    text = explain_stale_stop(_source(recs), "stale pose (0.560 s > 0.500 s)", 0.61, 0.5)
    assert text == (
        "stale pose: the SLAM took 0.90 s (p99 track 0.88 s) for the frame captured at "
        "t=0.10 s, and no pose captured after t=0.05 s had arrived by t=0.61 s "
        "(--pose-timeout-s 0.5); rerun with --slam-time-scale 0.27 to emulate a computer "
        "3.7× as fast as this one, or --pose-timeout-s 1.15 (a longer wait before braking "
        "on a real pose loss)")
    assert float(np.percentile([40, 40, 900], 99)) == pytest.approx(882.8)  # the hand figure


def test_nothing_processed_since_the_last_pose() -> None:
    """Every frame after the last delivered one was dropped busy: the sentence says the SLAM
    processed none of them (10 frames in (0.00, 0.55] s); with no pose delivered at all the
    reference point is the start and the stop time defaults to the last capture."""
    recs = [_rec(0, "delivered", 40.0, 0.04, 0.04), *(_rec(k, "busy") for k in range(1, 11))]
    text = explain_stale_stop(_source(recs), "stale pose", 0.55, 0.5)
    assert text == ("stale pose: no pose captured after t=0.00 s had arrived by t=0.55 s "
                    "(--pose-timeout-s 0.5); the SLAM processed none of the 10 frames "
                    "captured since (busy with an earlier frame); rerun with a smaller "
                    "--slam-time-scale or a larger --pose-timeout-s")
    busy = [_rec(k, "busy") for k in range(5)]
    text = explain_stale_stop(_source(busy), "stale pose", None, 0.25)
    assert text is not None and text.startswith(
        "stale pose: no pose captured after the start had arrived by t=0.20 s "
        "(--pose-timeout-s 0.25); the SLAM processed none of the 5 frames")


def test_lost_frames_with_a_time_scale_and_no_hint() -> None:
    """Time scale 2, every frame after the first lost at 100 ms measured (0.20 s scaled):
    the scale is named, all 12 frames since are counted lost; no hint, since 0.5 × 0.5 / 0.2
    × 2 = 2.5 is not below the scale and no pose was ready to measure a gap (p99 of
    [40, 100 × 12] = 100 ms × 2 = 0.20 s)."""
    recs = [_rec(0, "delivered", 40.0, 0.04, 0.04),
            *(_rec(k, "lost", 100.0, pose=False) for k in range(1, 13))]
    text = explain_stale_stop(_source(recs, scale=2.0), "stale pose", 0.60, 0.5)
    assert text == ("stale pose: the SLAM took 0.20 s (p99 track 0.20 s) for the frame "
                    "captured at t=0.05 s (100 ms measured here × --slam-time-scale 2), and "
                    "no pose captured after t=0.00 s had arrived by t=0.60 s "
                    "(--pose-timeout-s 0.5); 12 of the 12 frames since were lost by the "
                    "tracker")


@pytest.mark.parametrize(("x", "expected"), [
    (0.2777, 0.27), (0.0999, 0.099), (1.0, 1.0), (12.34, 12.0), (987.0, 980.0),
    (0.0, 0.0), (-1.0, 0.0), (math.nan, 0.0), (math.inf, 0.0),
])
def test_round_down_keeps_two_significant_figures(x: float, expected: float) -> None:
    """Two significant figures, towards zero (a flag value never above the computed one);
    non-positive or non-finite input gives 0."""
    got = _round_down(x)
    assert got == pytest.approx(expected, rel=1e-12, abs=0.0)
    assert got <= x or not math.isfinite(x) or x <= 0
