"""Tracking pieces against independent truth: SE(3) maps, Hamming distances, motion-only BA,
and the tracker on an exactly rendered stereo corridor (bounded error, relocalisation after
blank frames, degenerate frames, a frozen camera)."""

from __future__ import annotations

import numpy as np
import pytest

from tests.support.slam_planar_world import PlanarCorridor
from vslam.camera import StereoCamera, StereoFrame
from vslam.metrics import ape
from vslam.slam.backend.local_mapping import LocalMappingOptions
from vslam.slam.frontend.matching import hamming, orientation_consistent
from vslam.slam.frontend.pose_opt import optimize_pose
from vslam.slam.geometry import invert, orthonormalize, se3_exp, se3_log, so3_exp
from vslam.slam.settings import Settings
from vslam.slam.system import Slam

CAM = StereoCamera(450.0, 450.0, 376.0, 240.0, 0.3, 752, 480)

#: Local mapping inline at each keyframe: deterministic runs.
INLINE = LocalMappingOptions(threaded=False)


@pytest.fixture(scope="module")
def corridor() -> tuple[PlanarCorridor, list[StereoFrame]]:
    seq = PlanarCorridor(n=40, step=0.2, seed=1)
    return seq, seq.frames()


def test_se3_exp_log_round_trip_and_orthonormalize() -> None:
    rng = np.random.default_rng(0)
    for _ in range(20):
        xi = rng.normal(0, 0.7, 6)
        T = se3_exp(xi)
        np.testing.assert_allclose(se3_log(T), xi, atol=1e-9)
        np.testing.assert_allclose(invert(T) @ T, np.eye(4), atol=1e-12)
    # a slightly non-rigid matrix is projected back onto SO(3)
    T = se3_exp(np.array([1.0, 2, 3, 0.1, 0.2, 0.3]))
    T[:3, :3] *= 1.001
    R = orthonormalize(T)[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    # Rodrigues against a rotation about z by 90°
    np.testing.assert_allclose(so3_exp(np.array([0, 0, np.pi / 2])) @ [1, 0, 0], [0, 1, 0],
                               atol=1e-12)


def test_hamming_matches_bit_count() -> None:
    rng = np.random.default_rng(1)
    a = rng.integers(0, 256, (50, 32), dtype=np.uint8)
    b = rng.integers(0, 256, (50, 32), dtype=np.uint8)
    ref = np.unpackbits(np.bitwise_xor(a, b), axis=1).sum(axis=1)
    np.testing.assert_array_equal(hamming(a, b), ref)


def test_orientation_check_keeps_the_dominant_rotation() -> None:
    rng = np.random.default_rng(2)
    good = rng.normal(0.0, 4.0, 200)  # straddles 0°, the common case
    bad = rng.uniform(60, 300, 20)
    keep = orientation_consistent(np.concatenate([good, bad]) % 360, np.zeros(220))
    assert keep[:200].mean() > 0.97
    assert keep[200:].mean() < 0.2


def test_project_visible_is_the_pinhole_and_the_image_bounds() -> None:
    """Stereo pixels by hand (u = fx·x/z + cx, u_r = u − fx·b/z) and the in-view rule."""
    pts = np.array(
        [
            [0.5, -0.2, 2.0],  # in view
            [0.0, 0.0, -1.0],  # behind
            [0.0, 0.0, 5e-4],  # in front but nearer than the default 1e-3 m
            [10.0, 0.0, 2.0],  # right of the image
            [0.0, -2.0, 1.0],  # above the image (v < 0)
            [-376.0 / 450.0, 0.0, 1.0],  # exactly u = 0: inside
            [(752.0 - 376.0) / 450.0, 0.0, 1.0],  # exactly u = width: outside
        ]
    )
    proj, vis = CAM.project_visible(pts)
    np.testing.assert_array_equal(vis, [True, False, False, False, False, True, False])
    u = 450.0 * 0.5 / 2.0 + 376.0
    np.testing.assert_allclose(proj[0], [u, 450.0 * -0.2 / 2.0 + 240.0, u - 450.0 * 0.3 / 2.0])
    assert np.all(np.isfinite(proj))
    _, vis_far = CAM.project_visible(pts, min_depth=2.5)
    assert not vis_far.any()


def test_motion_only_ba_recovers_pose_and_flags_outliers() -> None:
    rng = np.random.default_rng(3)
    n = 400
    pw = np.column_stack([rng.uniform(-5, 5, n), rng.uniform(-3, 3, n), rng.uniform(3, 30, n)])
    T_true = se3_exp(np.array([0.2, -0.05, 0.4, 0.03, -0.05, 0.02]))
    pc = pw @ T_true[:3, :3].T + T_true[:3, 3]
    obs = CAM.project(pc)
    obs[:, :2] += rng.normal(0, 0.7, (n, 2))
    obs[:, 2] = np.where(pc[:, 2] < 12, obs[:, 2] + rng.normal(0, 0.7, n), -1.0)
    outl = rng.choice(n, 40, replace=False)
    obs[outl, :2] += rng.uniform(20, 60, (40, 2))
    res = optimize_pose(np.eye(4), pw, obs, np.ones(n), CAM)
    err = invert(res.T_cw) @ T_true
    assert np.linalg.norm(err[:3, 3]) < 0.02
    assert np.degrees(np.linalg.norm(se3_log(err)[3:])) < 0.1
    assert not res.inliers[outl].any()
    assert res.inliers.sum() >= n - 40 - 10


def test_tracking_error_stays_bounded(corridor: tuple[PlanarCorridor, list[StereoFrame]]) -> None:
    seq, frames = corridor
    slam = Slam(Settings(), seq.camera, local_ba=False, mapping_options=INLINE)
    for f in frames:
        slam.track(f)
    online = slam.online_trajectory()
    assert len(online) == len(frames) and slam.lost_frames == 0
    r = ape(seq.ground_truth, online, align="se3")
    path = seq.ground_truth.path_length()
    assert r.stats.rmse < 0.01 * path, (r.stats.rmse, path)
    assert r.stats.max < 0.03 * path
    assert slam.n_keyframes >= 2


def test_relocalises_after_blank_frames(corridor: tuple[PlanarCorridor, list[StereoFrame]]) -> None:
    seq, frames = corridor
    black = np.zeros_like(frames[0].left)
    slam = Slam(Settings(), seq.camera, local_ba=False, mapping_options=INLINE)
    published = {}
    for f in frames:
        if 20 <= f.index < 25:
            f = StereoFrame(f.timestamp, black, black, f.index)
        pose = slam.track(f)
        if pose is not None:
            published[f.index] = pose
    # blank frames are held like a frozen camera (not counted as frozen), then re-tracked
    assert slam.tracker.freeze_retracks + slam.relocalizations >= 1
    assert slam.tracker.frozen_frames == 0
    assert slam.lost_frames >= 5 and slam.n_maps == 1
    assert 25 in published  # the first pair with features again has a pose
    assert not any(20 <= i < 25 for i in published)
    assert max(published) == len(frames) - 1  # tracking resumed to the end
    r = ape(seq.ground_truth, slam.online_trajectory(), align="se3")
    assert r.stats.max < 0.05 * seq.ground_truth.path_length()


def test_degenerate_frames_do_not_crash_or_corrupt(
    corridor: tuple[PlanarCorridor, list[StereoFrame]],
) -> None:
    seq, frames = corridor
    slam = Slam(Settings(), seq.camera, local_ba=False, mapping_options=INLINE)
    black = np.zeros_like(frames[0].left)
    white = np.full_like(frames[0].left, 255)
    stream = []
    for f in frames[:16]:
        stream.append(f)
        if f.index == 5:
            stream.append(StereoFrame(f.timestamp + 0.01, black, black, 100))  # black
        if f.index == 8:
            stream.append(StereoFrame(f.timestamp + 0.01, white, white, 101))  # saturated
        if f.index == 10:
            stream.append(StereoFrame(f.timestamp + 0.01, f.left, f.right, 102))  # duplicate image
            stream.append(StereoFrame(f.timestamp, f.left, f.right, 103))  # duplicate stamp
    poses = [slam.track(f) for f in stream]
    assert slam.skipped_frames == 1
    by_index = {f.index: p for f, p in zip(stream, poses, strict=True)}
    assert by_index[100] is None and by_index[101] is None and by_index[103] is None
    # the repeated pair is a frozen camera: held (no pose), and the next fresh frame is
    # re-tracked without the stale velocity
    assert by_index[102] is None and slam.tracker.frozen_frames == 1
    assert by_index[10] is not None and by_index[11] is not None
    r = ape(seq.ground_truth, slam.online_trajectory().with_name("est")[
        np.flatnonzero(np.isin(slam.online_trajectory().timestamps, seq.stamps))], align="se3")
    assert r.stats.max < 0.05


def test_new_map_when_relocalisation_keeps_failing(
    corridor: tuple[PlanarCorridor, list[StereoFrame]],
) -> None:
    from vslam.slam.settings import apply_overrides

    seq, frames = corridor
    black = np.zeros_like(frames[0].left)
    settings = apply_overrides(Settings(), ["Tracking.maxLostFrames=3"])
    slam = Slam(settings, seq.camera, local_ba=False, mapping_options=INLINE)
    published = {}
    for f in frames[:34]:
        if 20 <= f.index < 25:
            f = StereoFrame(f.timestamp, black, black, f.index)
        pose = slam.track(f)
        if pose is not None:
            published[f.index] = pose
    assert slam.n_maps == 2 and len(slam.tracker.new_map_frames) == 1
    assert slam.lost_frames == 5
    # the new map starts at the last good pose (chained), then tracks the true motion
    np.testing.assert_allclose(published[25].T_wc, published[19].T_wc, atol=1e-9)
    tail = slam.online_trajectory()[np.arange(len(published) - 9, len(published))]
    gt_tail = seq.ground_truth[np.arange(25, 34)]
    assert ape(gt_tail, tail, align="se3").stats.rmse < 0.02
