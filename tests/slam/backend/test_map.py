"""The map's public accessors of its storage (vslam.slam.backend.map): used slots and
observation rows, and the live rows of a set of points, checked against a hand-built map."""

from __future__ import annotations

import numpy as np

from tests.support.slam_keyframes import CAM, observing_keyframe
from vslam.slam.backend.map import Map
from vslam.slam.frontend.frame import Pyramid
from vslam.slam.settings import Settings


def _two_keyframe_map() -> tuple[Map, int, int]:
    """Keyframe 0 creates a point per visible feature, keyframe 1 observes the first 10."""
    rng = np.random.default_rng(1)
    pts = rng.uniform([-3, -2, 5], [3, 2, 12], (30, 3))
    mp = Map(Pyramid.from_settings(Settings()), capacity=8)  # small: storage must grow
    kf0, vis0 = observing_keyframe(0, np.eye(4), np.eye(4), pts, rng, 0.0, CAM)
    mp.add_keyframe(kf0)
    ids = mp.create_points(kf0, np.arange(len(vis0)), pts[vis0])
    T1 = np.eye(4)
    T1[0, 3] = 0.2
    kf1, _ = observing_keyframe(1, T1, T1, pts[vis0[:10]], rng, 0.0, CAM)
    mp.add_keyframe(kf1)
    mp.add_observations(kf1, np.arange(10), ids[:10])
    return mp, len(vis0), 10


def test_slots_and_rows_count_what_was_created() -> None:
    mp, n0, n1 = _two_keyframe_map()
    assert mp.n_point_slots == n0 == mp.n_points
    assert mp.n_obs_rows == n0 + n1


def test_rows_with_points_are_the_live_rows_of_those_points() -> None:
    mp, n0, _ = _two_keyframe_map()
    n = mp.n_obs_rows
    for pts in (np.array([0, 3]), np.arange(n0), np.array([n0 - 1])):
        expect = [r for r in range(n) if mp.obs_alive[r] and mp.obs_pt[r] in set(pts.tolist())]
        assert mp.rows_with_points(pts).tolist() == expect
    # point 0 is seen by both keyframes, the last one by keyframe 0 only
    assert sorted(mp.obs_kf[mp.rows_with_points(np.array([0]))].tolist()) == [0, 1]
    assert mp.obs_kf[mp.rows_with_points(np.array([n0 - 1]))].tolist() == [0]
    mp.erase_points(np.array([0]))
    assert mp.rows_with_points(np.array([0])).size == 0  # dead rows are not returned
    assert mp.n_point_slots == n0 and mp.n_points == n0 - 1  # a slot is not reused


def test_observation_queries_equal_a_row_by_row_reading_of_the_table() -> None:
    """The public queries tracking and loop closing use instead of the table's arrays."""
    mp, n0, _ = _two_keyframe_map()
    mp.erase_points(np.array([2]))
    live = [r for r in range(mp.n_obs_rows) if mp.obs_alive[r]]
    assert mp.live_rows().tolist() == live
    pts = np.array([0, 2, 5, n0 - 1])
    kfs, pids = mp.observations(pts)
    want = [(int(mp.obs_kf[r]), int(mp.obs_pt[r])) for r in live if mp.obs_pt[r] in {0, 5, n0 - 1}]
    assert list(zip(kfs.tolist(), pids.tolist(), strict=True)) == want
    # keyframe 0 sees all three live points, keyframe 1 only point 0 and 5: 0 first
    assert mp.observing_keyframes(pts) == [0, 1]
    assert mp.observing_keyframes(np.array([0])) == [0, 1]  # a tie: by id
    assert mp.observing_keyframes(np.array([n0 - 1])) == [0]


def test_graph_queries_are_the_covisibility_and_spanning_tree_edges() -> None:
    mp, _, n1 = _two_keyframe_map()
    assert mp.covisibility_edges() == []  # nothing connected yet
    assert mp.spanning_tree() == [] and mp.parent_of(1) is None
    mp.update_connections(1)
    # fewer than 15 shared points, but a keyframe keeps its best neighbour, once (a < b)
    assert mp.covisibility_edges() == [(0, 1, n1)]
    assert mp.covisibility_edges(min_weight=n1 + 1) == []
    # the new keyframe's parent is its strongest neighbour; the root has none
    assert mp.parent_of(1) == 0 and mp.parent_of(0) is None
    assert mp.spanning_tree() == [(1, 0)]
