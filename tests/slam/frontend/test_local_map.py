"""The local map of tracking (vslam.slam.frontend.local_map) on hand-built maps: which keyframes
are local (observers by count, one new neighbour or parent each, at most 80), their points,
and the local-map search's frustum, scale-band and viewing-angle tests and its search radius
(th · 2.5 or 4 · 1.2^level, ORB-SLAM's SearchLocalPoints) met from both sides."""

from __future__ import annotations

import numpy as np

from vslam.camera import StereoCamera
from vslam.slam.backend.map import KeyFrame, Map
from vslam.slam.frontend.frame import Frame, Pyramid
from vslam.slam.frontend.local_map import keyframe_points, local_keyframes, search_local_points
from vslam.slam.settings import Settings

CAM = StereoCamera(450.0, 450.0, 376.0, 240.0, 0.32, 752, 480)
PYR = Pyramid.from_settings(Settings())


def _keyframe(kf_id: int, n: int, T_cw: np.ndarray | None = None,
              xy: np.ndarray | None = None, depth: np.ndarray | None = None,
              desc: np.ndarray | None = None) -> KeyFrame:
    rng = np.random.default_rng(100 + kf_id)
    xy = rng.uniform([0, 0], [752, 480], (n, 2)) if xy is None else xy
    depth = np.full(n, 5.0) if depth is None else depth
    return KeyFrame(
        id=kf_id, frame_index=kf_id, timestamp=float(kf_id),
        T_cw=np.eye(4) if T_cw is None else T_cw, xy=xy, octave=np.zeros(n, np.int32),
        angle=np.zeros(n, np.float32),
        descriptors=rng.integers(0, 256, (n, 32), np.uint8) if desc is None else desc,
        u_right=xy[:, 0] - CAM.bf / depth, depth=depth, point_ids=np.full(n, -1, np.int64),
    )


def _frame_with_ids(ids: list[int]) -> Frame:
    n = len(ids)
    f = Frame(
        timestamp=0.0, index=0, xy=np.zeros((n, 2)), octave=np.zeros(n, np.int32),
        angle=np.zeros(n, np.float32), descriptors=np.zeros((n, 32), np.uint8),
        u_right=np.full(n, -1.0), depth=np.full(n, -1.0),
    )
    f.point_ids[:] = ids
    return f


def _observer_map() -> Map:
    """Keyframe 0 made points 0..29; keyframe 1 sees 0..19, keyframe 2 sees 0..4, keyframe 3
    sees 25..29, keyframes 4 and 5 see nothing. Point 29 is culled. The covisibility graph
    and the spanning tree are then set by hand."""
    mp = Map(PYR)
    kf0 = _keyframe(0, 30)
    mp.add_keyframe(kf0)
    mp.create_points(kf0, np.arange(30), np.random.default_rng(1).uniform(1, 5, (30, 3)))
    for kid, pts in ((1, np.arange(20)), (2, np.arange(5)), (3, np.arange(25, 30))):
        kf = _keyframe(kid, pts.size)
        mp.add_keyframe(kf)
        mp.add_observations(kf, np.arange(pts.size), pts)
    for kid in (4, 5):
        mp.add_keyframe(_keyframe(kid, 0))
    mp.erase_points(np.array([29]))
    mp.covis = {0: {1: 30, 3: 10, 4: 5}, 1: {0: 30, 3: 8}, 2: {}, 3: {0: 10, 1: 8},
                4: {0: 5}, 5: {}}
    mp.parent = {1: 5, 2: 6, 3: 0, 4: 0}  # keyframe 6 is not in the map
    return mp


def test_local_keyframes_are_observers_by_count_then_one_neighbour_each() -> None:
    """Frame matches points 0..9 and 20..24 (plus a culled point and VO/no matches): observers
    keyframe 0 (15), 1 (10), 2 (5) in that order, 0 the reference. Then, per keyframe, its
    first covisible neighbour (by weight) or parent not yet local: 0 adds 3 (1 is local);
    1 has only local neighbours, so its parent 5; 2's parent 6 is not in the map."""
    mp = _observer_map()
    f = _frame_with_ids([*range(10), *range(20, 25), 29, -2, -1])
    local, ref = local_keyframes(mp, f)
    assert ref is mp.keyframes[0]
    assert local == [0, 1, 2, 3, 5]


def test_no_live_matches_no_local_map() -> None:
    """A frame matching only culled, temporary or no points has no local keyframes."""
    mp = _observer_map()
    assert local_keyframes(mp, _frame_with_ids([29, -2, -1])) == ([], None)


def test_at_most_eighty_local_keyframes() -> None:
    """85 keyframes: keyframe 0 made points 0..84, keyframe k (1..84) observes points 0..k-1.
    The 80 with most shared points (0, then 84 down to 6) are local, and no neighbours are
    added once 80 are reached."""
    mp = Map(PYR)
    kf0 = _keyframe(0, 85)
    mp.add_keyframe(kf0)
    mp.create_points(kf0, np.arange(85), np.random.default_rng(2).uniform(1, 5, (85, 3)))
    for kid in range(1, 85):
        kf = _keyframe(kid, kid)
        mp.add_keyframe(kf)
        mp.add_observations(kf, np.arange(kid), np.arange(kid))
    mp.covis = {k: {(k + 1) % 85: 50} for k in range(85)}
    local, ref = local_keyframes(mp, _frame_with_ids(list(range(85))))
    assert ref is mp.keyframes[0]
    assert local == [0, *range(84, 5, -1)]


def test_keyframe_points_are_the_sorted_live_union() -> None:
    """Points of keyframes 2 and 3: 0..4 and 25..28 (29 is culled), sorted, once each."""
    mp = _observer_map()
    assert keyframe_points(mp, [3, 2]).tolist() == [0, 1, 2, 3, 4, 25, 26, 27, 28]
    assert keyframe_points(mp, [1, 2]).tolist() == list(range(20))


# --- SearchLocalPoints ------------------------------------------------------------------------


def _search_scene(shift_px: np.ndarray) -> tuple[Map, Frame, np.ndarray]:
    """Keyframe 0 at the origin makes 12 points 4-8 m ahead; the frame, at the same pose, has
    one feature per point at its projection moved ``shift_px`` down (v), same descriptor."""
    rng = np.random.default_rng(5)
    n = shift_px.size
    uv = np.column_stack([rng.uniform(100, 650, n), rng.uniform(60, 420, n)])
    z = rng.uniform(4, 8, n)
    mp = Map(PYR)
    desc = rng.integers(0, 256, (n, 32), np.uint8)
    kf = _keyframe(0, n, xy=uv, depth=z, desc=desc)
    mp.add_keyframe(kf)
    p_c = np.column_stack([(uv[:, 0] - CAM.cx) * z / CAM.fx, (uv[:, 1] - CAM.cy) * z / CAM.fy, z])
    ids = mp.create_points(kf, np.arange(n), p_c)
    f = Frame(
        timestamp=1.0, index=1, xy=uv + np.column_stack([np.zeros(n), shift_px]),
        octave=np.zeros(n, np.int32), angle=np.zeros(n, np.float32), descriptors=desc.copy(),
        u_right=uv[:, 0] - CAM.bf / z, depth=z, T_cw=np.eye(4),
    )
    return mp, f, ids


def test_radius_is_two_and_a_half_pixels_head_on_and_five_times_after_relocalisation() -> None:
    """Seen from the keyframe's own pose: level 0, viewing cosine 1, so the radius is
    1 · 2.5 · 1.2^0 = 2.5 px (or 5 · 2.5 = 12.5 px with ``wide``): features moved 2.4 px
    match, 2.6 px do not, 12.4 px only in the wide search, 12.6 px never."""
    shift = np.array([0.0, 2.4, 2.6, 12.4, 12.6, 1.0])
    for wide, expect in ((False, [0, 1, 5]), (True, [0, 1, 2, 3, 5])):
        mp, f, ids = _search_scene(shift)
        search_local_points(mp, CAM, PYR, f, ids, wide=wide)
        assert np.flatnonzero(f.point_ids >= 0).tolist() == expect
        np.testing.assert_array_equal(f.point_ids[expect], ids[expect])  # each its own point
        np.testing.assert_allclose(f.point_xyz[expect], mp.pos[ids[expect]])
        assert np.all(mp.visible[ids] == 2)  # 1 at creation + 1 predicted in view here


def _tilt_normal(mp: Map, pid: int, cos: float) -> None:
    """Set the point's mean viewing direction at angle acos(cos) to the camera-to-point ray."""
    ray = mp.pos[pid] / np.linalg.norm(mp.pos[pid])
    side = np.cross(ray, [0.0, 1.0, 0.0])
    side /= np.linalg.norm(side)
    mp.normal_sum[pid] = cos * ray + np.sqrt(1 - cos**2) * side


def test_oblique_views_widen_the_radius_and_very_oblique_ones_are_skipped() -> None:
    """Viewing cosine 0.99 (< 0.998): radius factor 4 (4 px), so a 3 px shift matches; at 0.999
    the 2.5 px radius rejects it; below 0.5 the point is not even counted visible."""
    mp, f, ids = _search_scene(np.array([3.0, 3.0, 0.0, 0.0]))
    _tilt_normal(mp, 0, 0.99)
    _tilt_normal(mp, 1, 0.999)
    _tilt_normal(mp, 2, 0.49)
    _tilt_normal(mp, 3, 0.51)
    search_local_points(mp, CAM, PYR, f, ids, wide=False)
    assert f.point_ids.tolist() == [ids[0], -1, -1, ids[3]]
    assert mp.visible[ids].tolist() == [2, 2, 1, 2]


def test_points_outside_the_scale_band_or_the_image_are_skipped() -> None:
    """dist must lie in [0.8·dmin, 1.2·dmax] and the projection inside the image; other
    points are neither matched nor counted visible."""
    mp, f, ids = _search_scene(np.zeros(6))
    d = np.linalg.norm(mp.pos[ids], axis=1)
    mp.max_dist[ids[0]] = d[0] / 1.21  # too far for its scale: 1.2·dmax < dist
    mp.max_dist[ids[1]] = d[1] / 1.19  # just inside
    mp.min_dist[ids[2]] = d[2] / 0.79  # too close: dist < 0.8·dmin
    mp.min_dist[ids[3]] = d[3] / 0.81  # just inside
    mp.pos[ids[4], 0] = 100.0  # far to the right: outside the image
    behind = mp.pos[ids[5]].copy()
    mp.pos[ids[5]] = -behind  # behind the camera
    search_local_points(mp, CAM, PYR, f, ids, wide=True)
    matched = f.point_ids >= 0
    assert matched.tolist() == [False, True, False, True, False, False]
    assert mp.visible[ids].tolist() == [1, 2, 1, 2, 1, 1]


def test_predicted_level_scales_the_radius_and_bounds_the_octave() -> None:
    """Seen from 1.2^2 times closer than it was made, a point is predicted at level 2
    (ceil(log(dmax/dist)/log 1.2)): radius 2.5·1.44 = 3.6 px, octaves 1..2 only."""
    mp, f, ids = _search_scene(np.array([3.5, 3.7, 0.0, 0.0]))
    d = np.linalg.norm(mp.pos[ids], axis=1)
    mp.max_dist[ids] = d * 1.2**2 * 0.999  # ratio just under 1.44: level ceil(1.99) = 2
    mp.min_dist[ids] = mp.max_dist[ids] / 1.2**7
    f.octave[:] = [1, 1, 0, 2]
    search_local_points(mp, CAM, PYR, f, ids, wide=False)
    # 3.5 px < 3.6 matches; 3.7 px does not; octave 0 is below level - 1 = 1; octave 2 is fine
    assert f.point_ids.tolist() == [ids[0], -1, -1, ids[3]]


def test_matched_features_are_not_taken_again() -> None:
    """A feature already matched (to a point from the motion-model search) stays as it is."""
    mp, f, ids = _search_scene(np.zeros(3))
    f.point_ids[1] = 77
    search_local_points(mp, CAM, PYR, f, ids, wide=False)
    assert f.point_ids.tolist() == [ids[0], 77, ids[2]]


def test_empty_candidates_change_nothing() -> None:
    """No candidate in view: the frame and the visibility counters are untouched."""
    mp, f, ids = _search_scene(np.zeros(2))
    mp.pos[ids, 2] = -5.0  # all behind
    search_local_points(mp, CAM, PYR, f, ids, wide=True)
    assert np.all(f.point_ids == -1) and mp.visible[ids].tolist() == [1, 1]
    search_local_points(mp, CAM, PYR, f, np.zeros(0, np.int64), wide=True)

