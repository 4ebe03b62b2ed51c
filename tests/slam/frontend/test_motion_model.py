"""Frame-to-frame matching (vslam.slam.frontend.motion_model) on synthetic frames whose true
correspondences are known: the last frame's points projected at the constant-velocity
prediction T_pred = V·T_last (ORB-SLAM's mVelocity·mLastFrame.mTcw) land on the new frame's
features, the 7 px then 14 px search and the 20-match bar are met from both sides, ORB-SLAM's
forward/backward octave windows, the visual-odometry points' round trip, and the
prediction-free descriptor matches to the last frame and the reference keyframe."""

from __future__ import annotations

import numpy as np
import pytest

from vslam.camera import StereoCamera
from vslam.slam.backend.map import KeyFrame, Map
from vslam.slam.frontend.frame import Frame, Pyramid
from vslam.slam.frontend.motion_model import (
    add_visual_odometry_points,
    drop_dead_points,
    last_frame_descriptors,
    match_by_motion,
    match_descriptors_rotation,
    match_last_frame,
    match_reference_keyframe,
    search_last_frame,
)
from vslam.slam.frontend.track_types import TrackerOptions
from vslam.slam.settings import Settings

CAM = StereoCamera(450.0, 450.0, 376.0, 240.0, 0.32, 752, 480)
PYR = Pyramid.from_settings(Settings())
OPTS = TrackerOptions()


def _rot_y(deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _pose(R: np.ndarray, t: tuple[float, float, float]) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


T_LAST = _pose(_rot_y(10.0), (0.3, -0.1, 0.5))  # world -> last camera
V = _pose(_rot_y(2.0), (0.05, 0.01, -0.1))  # one frame of motion (last camera -> current)


def _frame(xy: np.ndarray, depth: np.ndarray, desc: np.ndarray, *,
           u_right: np.ndarray | None = None, octave: np.ndarray | None = None,
           angle: np.ndarray | None = None, T_cw: np.ndarray | None = None) -> Frame:
    n = xy.shape[0]
    return Frame(
        timestamp=0.0, index=0, xy=np.asarray(xy, float),
        octave=np.zeros(n, np.int32) if octave is None else np.asarray(octave, np.int32),
        angle=np.zeros(n, np.float32) if angle is None else np.asarray(angle, np.float32),
        descriptors=desc,
        u_right=np.where(depth > 0, xy[:, 0] - CAM.bf / np.abs(depth), -1.0)
        if u_right is None else u_right,
        depth=np.asarray(depth, float), T_cw=T_cw,
    )


def _project(T_cw: np.ndarray, p_w: np.ndarray) -> np.ndarray:
    """(u, v, u_right) of world points at T_cw, written out (not the camera's method)."""
    pc = p_w @ T_cw[:3, :3].T + T_cw[:3, 3]
    u = CAM.fx * pc[:, 0] / pc[:, 2] + CAM.cx
    return np.column_stack([u, CAM.fy * pc[:, 1] / pc[:, 2] + CAM.cy, u - CAM.bf / pc[:, 2]])


def _last_frame(n: int = 60, octave: int = 0, seed: int = 0) -> tuple[Map, Frame]:
    """An empty map and a last frame at T_LAST whose stereo features all get VO points."""
    rng = np.random.default_rng(seed)
    xy = np.column_stack([rng.uniform(80, 670, n), rng.uniform(60, 420, n)])
    last = _frame(xy, rng.uniform(4, 10, n), rng.integers(0, 256, (n, 32), np.uint8),
                  octave=np.full(n, octave), T_cw=T_LAST.copy())
    mp = Map(PYR)
    add_visual_odometry_points(mp, CAM, last)
    return mp, last


def _current(last: Frame, T_cur: np.ndarray, keep: np.ndarray | None = None,
             dv: float = 0.0, octave: np.ndarray | None = None) -> Frame:
    """The new frame at T_cur: a feature at the true projection of each kept last point
    (moved ``dv`` px down), with the last feature's descriptor and angle."""
    keep = np.arange(last.n) if keep is None else keep
    uvr = _project(T_cur, last.point_xyz[keep])
    return _frame(uvr[:, :2] + [0.0, dv], np.full(keep.size, 5.0), last.descriptors[keep].copy(),
                  u_right=uvr[:, 2], octave=last.octave[keep] if octave is None else octave,
                  angle=last.angle[keep])


# --- bookkeeping ------------------------------------------------------------------------------


def test_drop_dead_points_unmatches_only_culled_map_points() -> None:
    """Ids [-1, -2, 0, 1, 2] with point 1 culled: live mask [F, F, T, F, T], point 1's feature
    unmatched, the temporary (-2) and other ids untouched."""
    mp = Map(PYR)
    kf = KeyFrame(0, 0, 0.0, np.eye(4), np.zeros((3, 2)), np.zeros(3, np.int32),
                  np.zeros(3, np.float32), np.zeros((3, 32), np.uint8), np.full(3, -1.0),
                  np.full(3, 5.0), np.full(3, -1, np.int64))
    mp.add_keyframe(kf)
    mp.create_points(kf, np.arange(3), np.ones((3, 3)))
    mp.erase_points(np.array([1]))
    f = _frame(np.zeros((5, 2)), np.full(5, 5.0), np.zeros((5, 32), np.uint8))
    f.point_ids[:] = [-1, -2, 0, 1, 2]
    assert drop_dead_points(mp, f).tolist() == [False, False, True, False, True]
    assert f.point_ids.tolist() == [-1, -2, 0, -1, 2]


def test_visual_odometry_points_are_the_last_frames_stereo_backprojected() -> None:
    """Free stereo features (and one whose map point died) get temporary points (-2) at the
    world positions that re-project onto them at the last pose; old -2s are redone; a map
    point stays; features without depth stay unmatched; outlier flags are cleared."""
    rng = np.random.default_rng(1)
    mp = Map(PYR)
    kf = KeyFrame(0, 0, 0.0, np.eye(4), np.zeros((2, 2)), np.zeros(2, np.int32),
                  np.zeros(2, np.float32), np.zeros((2, 32), np.uint8), np.full(2, -1.0),
                  np.full(2, 5.0), np.full(2, -1, np.int64))
    mp.add_keyframe(kf)
    mp.create_points(kf, np.arange(2), np.array([[0.0, 0, 5], [1.0, 0, 5]]))
    mp.erase_points(np.array([1]))
    xy = np.column_stack([rng.uniform(50, 700, 6), rng.uniform(50, 430, 6)])
    depth = np.array([3.0, 4.0, 5.0, -1.0, 7.0, 8.0])
    last = _frame(xy, depth, np.zeros((6, 32), np.uint8), T_cw=T_LAST.copy())
    last.point_ids[:] = [0, 1, -2, -1, -1, -1]  # live map point, dead map point, stale VO
    last.point_xyz[2] = 99.0
    last.outlier[0] = True
    add_visual_odometry_points(mp, CAM, last)
    assert last.point_ids.tolist() == [0, -2, -2, -1, -2, -2]
    assert not last.outlier.any()
    vo = np.flatnonzero(last.point_ids == -2)
    uvr = _project(T_LAST, last.point_xyz[vo])
    np.testing.assert_allclose(uvr[:, :2], xy[vo], atol=1e-9)
    pc = last.point_xyz[vo] @ T_LAST[:3, :3].T + T_LAST[:3, 3]
    np.testing.assert_allclose(pc[:, 2], depth[vo], rtol=1e-12)


def test_last_frame_descriptors_take_the_map_points_descriptor_when_asked() -> None:
    """use_map: features of map points read the map's descriptor, VO features their own."""
    mp = Map(PYR)
    kf = KeyFrame(0, 0, 0.0, np.eye(4), np.zeros((1, 2)), np.zeros(1, np.int32),
                  np.zeros(1, np.float32), np.full((1, 32), 7, np.uint8), np.full(1, -1.0),
                  np.full(1, 5.0), np.full(1, -1, np.int64))
    mp.add_keyframe(kf)
    mp.create_points(kf, np.arange(1), np.ones((1, 3)))  # point 0, descriptor all 7s
    desc = np.arange(3 * 32, dtype=np.uint8).reshape(3, 32)
    last = _frame(np.zeros((3, 2)), np.full(3, 5.0), desc)
    last.point_ids[:] = [-2, 0, -2]
    sel = np.array([0, 1, 2])
    got = last_frame_descriptors(mp, last, sel, use_map=True)
    np.testing.assert_array_equal(got, np.stack([desc[0], np.full(32, 7, np.uint8), desc[2]]))
    np.testing.assert_array_equal(last_frame_descriptors(mp, last, sel, use_map=False), desc)
    assert np.array_equal(last.descriptors, desc)  # a copy: the frame is not changed


# --- the constant-velocity search -------------------------------------------------------------


def test_constant_velocity_prediction_finds_every_point_again() -> None:
    """The new frame is at V·T_last; predicting there, every last point matches its own
    feature; predicting no motion (T_last: a 2° turn is ~16 px) fails."""
    mp, last = _last_frame()
    T_cur = V @ T_LAST
    cur = _current(last, T_cur)
    rng = np.random.default_rng(2)
    perm = rng.permutation(cur.n)  # feature order must not matter
    for name in ("xy", "octave", "angle", "descriptors", "u_right", "depth"):
        setattr(cur, name, getattr(cur, name)[perm])
    assert match_by_motion(CAM, PYR, mp, cur, last, T_cur, OPTS)
    assert np.all(cur.point_ids == -2)
    np.testing.assert_allclose(cur.point_xyz, last.point_xyz[perm])
    assert not match_by_motion(CAM, PYR, mp, cur, last, T_LAST, OPTS)


@pytest.mark.parametrize(("dv", "found"), [(6.9, True), (10.0, True), (13.9, True), (14.1, False)])
def test_seven_then_fourteen_pixels(dv: float, found: bool) -> None:
    """Features off their prediction by dv px: within 7 px the first search finds them,
    within 14 px the second does, beyond it neither."""
    mp, last = _last_frame()
    T_cur = V @ T_LAST
    cur = _current(last, T_cur, dv=dv)
    assert match_by_motion(CAM, PYR, mp, cur, last, T_cur, OPTS) is found
    n7 = search_last_frame(CAM, PYR, cur, last, np.arange(last.n), T_cur, 7.0,
                           last.descriptors, None)
    assert n7 == (last.n if dv < 7.0 else 0)


@pytest.mark.parametrize(("n", "found"), [(19, False), (20, True)])
def test_twenty_matches_are_needed(n: int, found: bool) -> None:
    """ORB-SLAM's bar: fewer than 20 matches (at 7 and at 14 px) is a failed motion search."""
    mp, last = _last_frame()
    T_cur = V @ T_LAST
    cur = _current(last, T_cur, keep=np.arange(n))
    assert match_by_motion(CAM, PYR, mp, cur, last, T_cur, OPTS) is found
    assert int((cur.point_ids == -2).sum()) == n


def test_no_last_points_no_search() -> None:
    """A last frame without points (no stereo, no map) gives nothing to search."""
    mp, last = _last_frame()
    last.point_ids[:] = -1
    cur = _current(last, V @ T_LAST)
    assert not match_by_motion(CAM, PYR, mp, cur, last, V @ T_LAST, OPTS)
    assert np.all(cur.point_ids == -1)


@pytest.mark.parametrize(
    ("move", "matched_octaves"),
    [
        ((0.0, 0.0, 0.5), {2, 3, 4}),  # forward (> baseline 0.32): the last octave and coarser
        ((0.0, 0.0, -0.5), {0, 1, 2}),  # backward: the last octave and finer
        ((0.3, 0.0, 0.3), {1, 2, 3}),  # neither: the last octave ± 1
    ],
)
def test_octave_window_follows_forward_and_backward_motion(
    move: tuple[float, float, float], matched_octaves: set[int]
) -> None:
    """ORB-SLAM's bForward / bBackward (current centre in the last camera, z beyond ±b):
    last features at octave 2; new features at octaves 0..4 (in turn) at the true projections."""
    _, last = _last_frame(n=75, octave=2)
    T_cur = _pose(np.eye(3), tuple(-np.array(move))) @ T_LAST  # camera centre moved by `move`
    octave = np.arange(75) % 5
    cur = _current(last, T_cur, octave=octave)
    n = search_last_frame(CAM, PYR, cur, last, np.arange(75), T_cur, 7.0, last.descriptors, None)
    got = set(octave[cur.point_ids == -2].tolist())
    assert got == matched_octaves
    assert n == 15 * len(matched_octaves)


def test_rotation_inconsistent_matches_are_dropped() -> None:
    """40 matches agree on a 0° keypoint rotation; 3 at 180° and 2 at 90° are below a tenth
    of the dominant bin and are removed."""
    _, last = _last_frame(n=45)
    T_cur = V @ T_LAST
    cur = _current(last, T_cur)
    cur.angle[40:43] = 180.0
    cur.angle[43:45] = 90.0
    n = search_last_frame(CAM, PYR, cur, last, np.arange(45), T_cur, 7.0, last.descriptors, None)
    assert n == 40
    assert np.flatnonzero(cur.point_ids == -2).tolist() == list(range(40))


# --- prediction-free matching -----------------------------------------------------------------


def _flip_bits(desc: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """Each descriptor with k of its 256 bits flipped (Hamming distance exactly k)."""
    out = desc.copy()
    for row in out:
        bits = rng.choice(256, k, replace=False)
        np.bitwise_xor.at(row, bits // 8, (1 << (bits % 8)).astype(np.uint8))
    return out


def test_descriptor_matches_need_distance_at_most_fifty_and_a_consistent_rotation() -> None:
    """TH_LOW = 50: 50 flipped bits match, 51 do not; matches rotated against the dominant
    30° rotation are dropped."""
    rng = np.random.default_rng(3)
    target = rng.integers(0, 256, (40, 32), np.uint8)
    frame_desc = np.concatenate([_flip_bits(target[:20], 50, rng),
                                 _flip_bits(target[20:30], 51, rng), target[30:]])
    f = _frame(np.zeros((40, 2)), np.full(40, 5.0), frame_desc)
    f.angle[:] = 30.0
    f.angle[35] = 200.0  # one match rotated differently
    qi, ti = match_descriptors_rotation(f, target, np.zeros(40, np.float32), ratio=0.7)
    assert qi.tolist() == ti.tolist()
    assert set(qi.tolist()) == set(range(20)) | set(range(30, 40)) - {35}


def test_last_frame_descriptor_match_assigns_the_last_points() -> None:
    """The new frame holds the last frame's features shuffled (a few bits off): each gets its
    source's id and position; below 15 matches (or 15 points) it is a failure."""
    rng = np.random.default_rng(4)
    mp, last = _last_frame(n=30)
    perm = rng.permutation(30)
    cur = _frame(np.zeros((30, 2)), np.full(30, 5.0), _flip_bits(last.descriptors[perm], 8, rng))
    assert match_last_frame(mp, cur, last, OPTS)
    np.testing.assert_allclose(cur.point_xyz, last.point_xyz[perm])
    assert np.all(cur.point_ids == -2)
    # only 14 features can match (the rest are unrelated): not enough
    cur2 = _frame(np.zeros((30, 2)), np.full(30, 5.0),
                  np.concatenate([last.descriptors[:14], rng.integers(0, 256, (16, 32), np.uint8)]))
    assert not match_last_frame(mp, cur2, last, OPTS)
    assert np.all(cur2.point_ids == -1)
    last.point_ids[14:] = -1  # 14 points left: not even tried
    assert not match_last_frame(mp, cur, last, OPTS)


def test_reference_keyframe_match_uses_only_live_points() -> None:
    """Keyframe with 20 live points, 3 culled and 7 free features; the frame holds all 30
    descriptors: the 20 live ones match to their map points (id and map position)."""
    rng = np.random.default_rng(5)
    n = 30
    kf = KeyFrame(0, 0, 0.0, np.eye(4), np.zeros((n, 2)), np.zeros(n, np.int32),
                  np.zeros(n, np.float32), rng.integers(0, 256, (n, 32), np.uint8),
                  np.full(n, -1.0), np.full(n, 5.0), np.full(n, -1, np.int64))
    mp = Map(PYR)
    mp.add_keyframe(kf)
    ids = mp.create_points(kf, np.arange(23), rng.uniform(1, 5, (23, 3)))
    mp.erase_points(ids[20:])
    perm = rng.permutation(n)
    f = _frame(np.zeros((n, 2)), np.full(n, 5.0), kf.descriptors[perm].copy())
    assert match_reference_keyframe(mp, f, kf)
    live = perm < 20
    np.testing.assert_array_equal(f.point_ids[live], ids[perm[live]])
    assert np.all(f.point_ids[~live] == -1)
    np.testing.assert_allclose(f.point_xyz[live], mp.pos[ids[perm[live]]])
    mp.erase_points(ids[:6])  # 14 live points left
    assert not match_reference_keyframe(mp, f, kf)
