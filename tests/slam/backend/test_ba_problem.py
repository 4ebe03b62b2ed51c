"""The back-end's one bundle-adjustment problem (vslam.slam.backend.ba_problem): the local
window and the whole-map problem hold what ORB-SLAM's local/global BA optimise, checked
against the map's observation table read row by row; the write-back keeps fixed keyframes,
dead points and re-used rows as they are; a local BA asked for without gtsam is refused."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from tests.support.slam_keyframes import CAM, observing_keyframe
from vslam.errors import VslamError
from vslam.slam.backend.ba_problem import (
    BackendUnavailableError,
    BAResult,
    map_problem,
    window_problem,
    write_back,
)
from vslam.slam.backend.local_mapping import LocalMapper, LocalMappingOptions
from vslam.slam.backend.map import Map
from vslam.slam.frontend.frame import Pyramid
from vslam.slam.settings import Settings

PYR = Pyramid.from_settings(Settings())


def corridor_map(n_kf: int = 5, seed: int = 0) -> Map:
    """Keyframes 1 m apart along x over a 40 m wide field of points: each sees its
    neighbours' points, so covisibility links consecutive keyframes, fading with distance."""
    rng = np.random.default_rng(seed)
    pts = np.column_stack(
        [rng.uniform(-4, 4 + n_kf, 1500), rng.uniform(-2, 2, 1500), rng.uniform(4, 9, 1500)]
    )
    mp = Map(PYR)
    pid_of = np.full(len(pts), -1, np.int64)
    for k in range(n_kf):
        T = np.eye(4)
        T[0, 3] = 1.0 * k
        kf, vis = observing_keyframe(k, T, T, pts, rng, 0.0)
        mp.add_keyframe(kf)
        new = pid_of[vis] < 0
        pid_of[vis[new]] = mp.create_points(kf, np.flatnonzero(new), pts[vis[new]])
        mp.add_observations(kf, np.flatnonzero(~new), pid_of[vis[~new]])
        mp.update_connections(k)
    return mp


def table_rows(mp: Map) -> list[tuple[int, int, int, int]]:
    """(row, keyframe, point, feature) of every live observation, read one row at a time."""
    return [
        (r, int(mp.obs_kf[r]), int(mp.obs_pt[r]), int(mp.obs_feat[r]))
        for r in range(mp.n_obs_rows)
        if mp.obs_alive[r]
    ]


def test_window_holds_the_local_keyframes_points_and_their_other_observers_fixed() -> None:
    mp = corridor_map()
    local = {4, *mp.covisible(4, 2)}
    assert len(local) == 3
    prob = window_problem(mp, 4, 2, iterations=7)
    assert prob is not None and prob.iterations == 7
    rows = table_rows(mp)
    pts = sorted({p for _, k, p, _ in rows if k in local})
    assert prob.point_ids.tolist() == pts
    want = [(r, k, p, f) for r, k, p, f in rows if p in set(pts)]
    assert prob.obs_row.tolist() == [r for r, *_ in want]
    observers = sorted({k for _, k, _, _ in want})
    assert prob.kf_ids.tolist() == observers and len(observers) > len(local)
    assert prob.kf_fixed.tolist() == [k not in local for k in observers]
    for m, (_r, k, p, f) in enumerate(want):
        kf = mp.keyframes[k]
        assert prob.kf_ids[prob.obs_kf[m]] == k and prob.point_ids[prob.obs_pt[m]] == p
        np.testing.assert_array_equal(prob.obs_uvr[m], [*kf.xy[f], kf.u_right[f]])
        assert prob.obs_octave[m] == kf.octave[f]
    np.testing.assert_array_equal(prob.points_w, mp.pos[pts])
    np.testing.assert_array_equal(prob.inv_level_sigma2, PYR.inv_level_sigma2)


def test_window_of_the_whole_map_fixes_its_oldest_keyframe_and_none_when_nothing_moves() -> None:
    mp = corridor_map(3)
    prob = window_problem(mp, 2, 10)  # every keyframe is local: the oldest holds the gauge
    assert prob is not None and prob.kf_fixed.tolist() == [True, False, False]
    mp.erase_points(mp.point_ids())
    assert window_problem(mp, 2, 10) is None


def test_map_problem_is_every_live_observation_with_the_root_fixed() -> None:
    mp = corridor_map()
    mp.erase_points(np.arange(0, mp.n_point_slots, 7))
    prob = map_problem(mp)
    assert prob.obs_row.tolist() == [r for r, *_ in table_rows(mp)]
    assert prob.kf_fixed.tolist() == [True, False, False, False, False]
    assert prob.point_ids.tolist() == mp.point_ids().tolist()


def solved(prob_poses: np.ndarray, points: np.ndarray, inliers: np.ndarray) -> BAResult:
    """A result as a solver would return it (no solve: the write-back is under test)."""
    return BAResult(prob_poses, points, inliers, 1.0, 0.5, 2.0, 1.0, 3)


def test_local_write_back_moves_free_keyframes_only_and_keeps_dead_points_dead() -> None:
    mp = corridor_map()
    prob = window_problem(mp, 4, 2)
    assert prob is not None
    poses = prob.kf_poses_cw.copy()
    poses[:, 0, 3] += 0.5  # every keyframe "moved" by the solver
    points = prob.points_w + 0.25
    inliers = np.ones(prob.n_obs, bool)
    inliers[::50] = False
    fixed_before = {int(k): mp.keyframes[int(k)].T_cw.copy()
                    for k in prob.kf_ids[prob.kf_fixed]}
    dead = int(prob.point_ids[1])
    mp.erase_points(np.array([dead]))  # culled while the BA ran
    done = write_back(mp, prob, solved(poses, points, inliers))
    for i, k in enumerate(prob.kf_ids.tolist()):
        want = fixed_before[k] if prob.kf_fixed[i] else poses[i]
        np.testing.assert_array_equal(mp.keyframes[k].T_cw, want)
    assert done.n_kf_optimised == int((~prob.kf_fixed).sum()) and done.n_kf_propagated == 0
    alive = mp.alive[prob.point_ids]
    np.testing.assert_array_equal(mp.pos[prob.point_ids[alive]], points[alive])
    assert not mp.alive[dead] and not np.allclose(mp.pos[dead], points[1])
    # the outliers' rows are dead now (those of the culled point were already)
    assert not mp.obs_alive[prob.obs_row[~inliers]].any()
    assert done.n_outliers_dropped == int((~inliers & (prob.point_ids[prob.obs_pt] != dead)).sum())


def test_write_back_leaves_rows_that_no_longer_mean_the_same_observation() -> None:
    mp = corridor_map()
    prob = map_problem(mp)
    m = int(np.flatnonzero(prob.point_ids[prob.obs_pt] == prob.point_ids[0])[0])
    row = int(prob.obs_row[m])
    mp.obs_pt[row] = prob.point_ids[-1]  # e.g. the row was fused into another point meanwhile
    inliers = np.ones(prob.n_obs, bool)
    inliers[m] = False
    done = write_back(mp, prob, solved(prob.kf_poses_cw, prob.points_w, inliers), propagate=True)
    assert mp.obs_alive[row] and done.n_outliers_dropped == 0


def test_local_ba_asked_for_without_gtsam_is_an_error_that_says_so(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setitem(sys.modules, "vslam.slam.backend.local_ba", None)  # import fails
    opts = LocalMappingOptions(threaded=False)
    with pytest.raises(BackendUnavailableError, match=r"local BA.*gtsam") as info:
        LocalMapper(CAM, PYR, 10.0, options=opts)
    assert isinstance(info.value, VslamError) and "\n" not in str(info.value)
    off = LocalMapper(CAM, PYR, 10.0, options=LocalMappingOptions(threaded=False, local_ba=False))
    assert off._ba is None  # not asked for: no error, no BA
