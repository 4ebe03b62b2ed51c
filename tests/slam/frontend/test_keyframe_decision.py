"""The keyframe rules (vslam.slam.frontend.keyframe_decision) on hand-built maps and frames:
ORB-SLAM3's stereo NeedNewKeyFrame conditions (Tracking.cc), each threshold met from both
sides, and CreateNewKeyFrame's new points (closest first, ThDepth, the minimum count) on a
worked example, with the new points' positions checked by re-projecting them."""

from __future__ import annotations

import numpy as np
import pytest

from vslam.camera import StereoCamera
from vslam.slam.backend.map import KeyFrame, Map
from vslam.slam.frontend.frame import Frame, Pyramid
from vslam.slam.frontend.keyframe_decision import (
    KeyframeTiming,
    add_keyframe_points,
    create_stereo_points,
    keyframe_wanted,
)
from vslam.slam.settings import Settings

CAM = StereoCamera(450.0, 450.0, 376.0, 240.0, 0.32, 752, 480)
PYR = Pyramid.from_settings(Settings())
TH_DEPTH = 10.0
IDLE = KeyframeTiming(timed_out=False, idle=True, backpressure=False)
BUSY = KeyframeTiming(timed_out=False, idle=False, backpressure=False)


def _keyframe(kf_id: int, n: int, T_cw: np.ndarray | None = None) -> KeyFrame:
    rng = np.random.default_rng(kf_id)
    return KeyFrame(
        id=kf_id, frame_index=kf_id, timestamp=float(kf_id),
        T_cw=np.eye(4) if T_cw is None else T_cw,
        xy=rng.uniform([0, 0], [752, 480], (n, 2)), octave=np.zeros(n, np.int32),
        angle=np.zeros(n, np.float32), descriptors=rng.integers(0, 256, (n, 32), np.uint8),
        u_right=np.full(n, 300.0), depth=np.full(n, 5.0), point_ids=np.full(n, -1, np.int64),
    )


def _map(n_obs: list[int], n_kfs: int) -> tuple[Map, KeyFrame]:
    """A map whose reference keyframe (id 0) made len(n_obs) points observed n_obs times,
    plus n_kfs - 1 other keyframes."""
    mp = Map(PYR)
    n = len(n_obs)
    ref = _keyframe(0, n)
    mp.add_keyframe(ref)
    ids = mp.create_points(ref, np.arange(n), np.random.default_rng(0).uniform(1, 5, (n, 3)))
    mp.n_obs[ids] = n_obs  # observation counts as the rule reads them (hand-set)
    for k in range(1, n_kfs):
        mp.add_keyframe(_keyframe(k, 0))
    assert mp.n_keyframes == n_kfs
    return mp, ref


def _frame(
    tracked_far: int = 0, tracked_close: int = 0, untracked_close: int = 0,
    outliers: int = 0, untracked_depth: float = 1.0,
) -> Frame:
    """Features: tracked far (depth 50), tracked close (depth 1), outliers (matched, flagged),
    untracked at ``untracked_depth``, and 5 untracked without depth."""
    depth = np.concatenate([
        np.full(tracked_far, 50.0), np.full(tracked_close, 1.0), np.full(outliers, 1.0),
        np.full(untracked_close, untracked_depth), np.full(5, -1.0),
    ])
    n = depth.size
    f = Frame(
        timestamp=0.0, index=0, xy=np.zeros((n, 2)), octave=np.zeros(n, np.int32),
        angle=np.zeros(n, np.float32), descriptors=np.zeros((n, 32), np.uint8),
        u_right=np.where(depth > 0, 0.0, -1.0), depth=depth,
    )
    n_matched = tracked_far + tracked_close + outliers
    f.point_ids[:n_matched] = np.arange(n_matched)
    f.outlier[tracked_far + tracked_close : n_matched] = True
    return f


def _wanted(mp: Map, ref: KeyFrame, f: Frame, timing: KeyframeTiming = IDLE,
            n_matched: int = 0) -> bool:
    return keyframe_wanted(mp, ref, f, TH_DEPTH, n_matched, timing)


# --- NeedNewKeyFrame --------------------------------------------------------------------------


def test_inlier_ratio_to_the_reference_keyframe() -> None:
    """>= 3 keyframes: thRefRatio 0.75 of 100 reference points: 74 inliers ask, 75 do not."""
    mp, ref = _map([3] * 100, n_kfs=3)
    assert _wanted(mp, ref, _frame(tracked_far=74))
    assert not _wanted(mp, ref, _frame(tracked_far=75))


def test_reference_points_need_three_observations_beyond_two_keyframes() -> None:
    """nMinObs is 3 with > 2 keyframes (60 of 100 points count: threshold 45) and 2 with
    <= 2 keyframes (all 100 count: threshold 75)."""
    n_obs = [3] * 60 + [2] * 40
    mp, ref = _map(n_obs, n_kfs=3)
    assert _wanted(mp, ref, _frame(tracked_far=44))
    assert not _wanted(mp, ref, _frame(tracked_far=45))
    mp, ref = _map(n_obs, n_kfs=2)
    assert _wanted(mp, ref, _frame(tracked_far=74))
    assert not _wanted(mp, ref, _frame(tracked_far=75))


def test_first_keyframe_uses_the_lower_ratio() -> None:
    """One keyframe in the map: thRefRatio 0.4 of 100 points: 39 ask, 40 do not."""
    mp, ref = _map([2] * 100, n_kfs=1)
    assert _wanted(mp, ref, _frame(tracked_far=39))
    assert not _wanted(mp, ref, _frame(tracked_far=40))


def test_dead_reference_points_do_not_count() -> None:
    """20 of the 100 reference points culled: 80 count, threshold 0.75·80 = 60."""
    mp, ref = _map([3] * 100, n_kfs=3)
    mp.erase_points(np.arange(20))
    assert _wanted(mp, ref, _frame(tracked_far=59))
    assert not _wanted(mp, ref, _frame(tracked_far=60))


def test_outliers_are_not_tracked_inliers() -> None:
    """80 matches of which 10 pose outliers: 70 inliers < 75 asks; 80 clean inliers do not."""
    mp, ref = _map([3] * 100, n_kfs=3)
    assert _wanted(mp, ref, _frame(tracked_far=70, outliers=10))
    assert not _wanted(mp, ref, _frame(tracked_far=80))


def test_busy_mapper_needs_a_quarter_ratio_or_the_timeout() -> None:
    """Mapper busy (c1b false): c1c needs < 0.25·100 inliers (24 yes, 25 no), unless the
    max-frames timeout (c1a) or backpressure (c1b) holds."""
    mp, ref = _map([3] * 100, n_kfs=3)
    assert _wanted(mp, ref, _frame(tracked_far=24), BUSY)
    assert not _wanted(mp, ref, _frame(tracked_far=25), BUSY)
    for timing in (KeyframeTiming(True, False, False), KeyframeTiming(False, False, True)):
        assert _wanted(mp, ref, _frame(tracked_far=25), timing)
    # the timeout alone does not make a keyframe: c2 must hold too
    assert not _wanted(mp, ref, _frame(tracked_far=90), KeyframeTiming(True, True, True))


def test_a_keyframe_needs_more_than_fifteen_inliers() -> None:
    """c2's > 15: 15 map inliers are too few unless the frame had 16 matched inliers in all
    (visual-odometry matches included)."""
    mp, ref = _map([3] * 100, n_kfs=3)
    assert not _wanted(mp, ref, _frame(tracked_far=15), n_matched=15)
    assert _wanted(mp, ref, _frame(tracked_far=15), n_matched=16)
    assert _wanted(mp, ref, _frame(tracked_far=16), n_matched=0)


def test_close_points_untracked_ask_for_a_keyframe() -> None:
    """bNeedToInsertClose: < 100 close tracked and > 70 close untracked, even with a good
    ratio (80 or 100 of 100 inliers) and a busy mapper (it is part of c1c)."""
    mp, ref = _map([3] * 100, n_kfs=3)
    for timing in (IDLE, BUSY):
        assert _wanted(mp, ref, _frame(tracked_far=80, untracked_close=71), timing)
        assert not _wanted(mp, ref, _frame(tracked_far=80, untracked_close=70), timing)
    assert _wanted(mp, ref, _frame(tracked_close=99, untracked_close=71))
    assert not _wanted(mp, ref, _frame(tracked_close=100, untracked_close=71))


def test_close_means_depth_below_th_depth() -> None:
    """Untracked stereo points at exactly ThDepth (or beyond) are not close; just below are."""
    mp, ref = _map([3] * 100, n_kfs=3)
    just_below = np.nextafter(TH_DEPTH, 0.0)
    assert _wanted(mp, ref, _frame(tracked_far=80, untracked_close=71, untracked_depth=just_below))
    assert not _wanted(mp, ref, _frame(tracked_far=80, untracked_close=71,
                                       untracked_depth=TH_DEPTH))


# --- CreateNewKeyFrame ------------------------------------------------------------------------

# A pose with a rotation (30° about y) and a translation: world -> camera.
_C, _S = np.cos(np.radians(30.0)), np.sin(np.radians(30.0))
T_CW = np.array([[_C, 0, -_S, 0.4], [0, 1, 0, -0.2], [_S, 0, _C, 1.5], [0, 0, 0, 1.0]])


def _project(T_cw: np.ndarray, p_w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pinhole (u, v) and depth of world points seen from T_cw (written out, not the camera's)."""
    pc = p_w @ T_cw[:3, :3].T + T_cw[:3, 3]
    uv = np.column_stack([CAM.fx * pc[:, 0] / pc[:, 2] + CAM.cx,
                          CAM.fy * pc[:, 1] / pc[:, 2] + CAM.cy])
    return uv, pc[:, 2]


def _new_keyframe_setup() -> tuple[Map, KeyFrame, Frame]:
    """Map: keyframe 0 made points 0, 1, 2; point 1 was culled. The new frame's features:
    f0 -> point 0 (live), f1 -> point 1 (dead), f2 -> point 2 flagged an outlier, f3..f7 free;
    depths 1, 2, 3, 9, 4, -1 (none), 6, 0.5."""
    mp = Map(PYR)
    kf0 = _keyframe(0, 3)
    mp.add_keyframe(kf0)
    mp.create_points(kf0, np.arange(3), np.array([[0, 0, 4.0], [1, 0, 5.0], [0, 1, 6.0]]))
    mp.erase_points(np.array([1]))
    depth = np.array([1.0, 2.0, 3.0, 9.0, 4.0, -1.0, 6.0, 0.5])
    n = depth.size
    rng = np.random.default_rng(3)
    f = Frame(
        timestamp=1.0, index=1, xy=rng.uniform([50, 50], [700, 430], (n, 2)),
        octave=np.array([0, 1, 0, 2, 0, 0, 1, 0], np.int32), angle=np.zeros(n, np.float32),
        descriptors=rng.integers(0, 256, (n, 32), np.uint8),
        u_right=np.where(depth > 0, 100.0, -1.0), depth=depth, T_cw=T_CW.copy(),
    )
    f.point_ids[:3] = [0, 1, 2]
    f.outlier[2] = True
    kf = KeyFrame.from_frame(1, f, map_id=0)
    mp.add_keyframe(kf)
    return mp, kf, f


# Stereo features by depth: f7 (0.5), f0 (1), f1 (2), f2 (3), f4 (4), f6 (6), f3 (9); f0 is
# already observed (a live tracked point), so it never makes a new point.
@pytest.mark.parametrize(
    ("th_depth", "min_new", "created"),
    [
        (5.0, 0, [7, 1, 2, 4]),  # all closer than 5 m
        (5.0, 6, [7, 1, 2, 4, 6]),  # ... and the 6 closest stereo features
        (5.0, 7, [7, 1, 2, 4, 6, 3]),  # ... and all 7
        (0.1, 2, [7]),  # none close: the 2 closest (f7, and f0 which exists)
    ],
)
def test_new_points_are_the_closest_stereo_features(
    th_depth: float, min_new: int, created: list[int]
) -> None:
    """The keyframe observes its live tracked point and creates points, closest first, for
    the free stereo features closer than ThDepth or among the ``min_new`` closest."""
    mp, kf, f = _new_keyframe_setup()
    add_keyframe_points(mp, kf, f, CAM, th_depth, min_new)
    assert kf.point_ids[0] == 0  # observation of the tracked live point
    assert mp.n_obs[0] == 2 + 2  # stereo observations count twice (keyframe 0 and this one)
    new = kf.point_ids[created]
    assert new.tolist() == list(range(3, 3 + len(created)))  # new ids, in order of depth
    untouched = sorted(set(range(8)) - set(created) - {0})
    assert np.all(kf.point_ids[untouched] == -1)
    assert mp.n_points == 2 + len(created)
    np.testing.assert_array_equal(f.point_ids[created], new)
    # positions: seen from the keyframe's pose they re-project onto their features' pixels
    uv, z = _project(T_CW, mp.pos[new])
    np.testing.assert_allclose(uv, f.xy[created], atol=1e-9)
    np.testing.assert_allclose(z, f.depth[created], rtol=1e-12)
    np.testing.assert_allclose(f.point_xyz[created], mp.pos[new])
    np.testing.assert_array_equal(mp.desc[new], f.descriptors[created])
    # the one shared live point connects the keyframe to keyframe 0 (its only neighbour)
    assert mp.covis[1] == {0: 1} and mp.parent[1] == 0


def test_create_stereo_points_backprojects_at_the_keyframe_pose() -> None:
    """Points from given stereo features: ids after the existing ones, the frame takes them,
    and their world positions re-project onto the features at the keyframe's pose."""
    mp, kf, f = _new_keyframe_setup()
    feat = np.array([6, 3, 4])
    ids = create_stereo_points(mp, kf, f, feat, CAM)
    assert ids.tolist() == [3, 4, 5]
    np.testing.assert_array_equal(f.point_ids[feat], ids)
    np.testing.assert_array_equal(kf.point_ids[feat], ids)
    uv, z = _project(T_CW, mp.pos[ids])
    np.testing.assert_allclose(uv, f.xy[feat], atol=1e-9)
    np.testing.assert_allclose(z, f.depth[feat], rtol=1e-12)
    # max distance: camera-centre distance × 1.2^octave (octaves 1, 2, 0)
    centre = -T_CW[:3, :3].T @ T_CW[:3, 3]
    dist = np.linalg.norm(mp.pos[ids] - centre, axis=1)
    np.testing.assert_allclose(mp.max_dist[ids], dist * 1.2 ** np.array([1, 2, 0]), rtol=1e-12)
