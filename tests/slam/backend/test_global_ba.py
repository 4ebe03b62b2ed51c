"""Global BA after a loop: a snapshot of the map is optimised (inline or in a worker process)
and merged back without losing keyframes and points added while it ran."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from tests.support.slam_keyframes import CAM, observing_keyframe
from vslam.slam.backend.ba_problem import map_problem
from vslam.slam.backend.global_ba import (
    GlobalBAError,
    GlobalBAParams,
    GlobalBundleAdjuster,
    merge_global_ba,
)
from vslam.slam.backend.local_ba import bundle_adjust
from vslam.slam.backend.map import KeyFrame, Map
from vslam.slam.frontend.frame import Pyramid
from vslam.slam.geometry import invert
from vslam.slam.settings import Settings


def truth_poses(n: int) -> NDArray[np.float64]:
    """T_wc of n cameras 0.4 m apart along x, looking along +z, slightly yawed."""
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, 0, 3] = 0.4 * np.arange(n)
    T[:, :3, :3] = Rotation.from_euler("y", np.linspace(0, 6, n)[:, None], degrees=True).as_matrix()
    return T


def keyframe(kf_id: int, T_wc_est: NDArray, T_wc_true: NDArray, pts_w: NDArray,
             rng: np.random.Generator) -> tuple[KeyFrame, NDArray[np.int64]]:
    """A keyframe at the estimated pose observing the true points (0.5 px noise)."""
    return observing_keyframe(kf_id, T_wc_est, T_wc_true, pts_w, rng, 0.5)


def drifted_map(n_kf: int = 6, seed: int = 0) -> tuple[Map, NDArray, NDArray, NDArray]:
    """A map whose keyframes after the first drift (up to 8 cm); points are true."""
    rng = np.random.default_rng(seed)
    truth = truth_poses(n_kf)
    est = truth.copy()
    est[1:, :3, 3] += np.linspace(0.0, 0.08, n_kf)[1:, None] * np.array([1.0, -0.5, 0.7])
    pts = np.column_stack(
        [rng.uniform(-5, 8, 600), rng.uniform(-2, 2, 600), rng.uniform(4, 14, 600)]
    )
    mp = Map(Pyramid.from_settings(Settings()))
    pid_of = np.full(len(pts), -1, np.int64)
    for k in range(n_kf):
        kf, vis = keyframe(k, est[k], truth[k], pts, rng)
        mp.add_keyframe(kf)
        new = pid_of[vis] < 0
        ids = mp.create_points(kf, np.flatnonzero(new), pts[vis[new]])
        pid_of[vis[new]] = ids
        mp.add_observations(kf, np.flatnonzero(~new), pid_of[vis[~new]])
        mp.update_connections(k)
    return mp, truth, est, pts


def test_snapshot_holds_every_live_observation_and_fixes_the_root() -> None:
    mp, _truth, _est, _pts = drifted_map()
    prob = map_problem(mp)
    assert prob.kf_ids.tolist() == list(range(6))
    assert prob.kf_fixed.tolist() == [True] + [False] * 5
    n = mp.n_obs_rows
    assert len(prob.obs_row) == int(mp.obs_alive[:n].sum())
    # Each row's pixel is the observing keyframe's keypoint of that feature.
    for r, k, uvr in zip(prob.obs_row[::97], prob.obs_kf[::97], prob.obs_uvr[::97], strict=True):
        kf = mp.keyframes[int(prob.kf_ids[k])]
        f = mp.obs_feat[r]
        np.testing.assert_allclose(uvr, [*kf.xy[f], kf.u_right[f]])
    # A copy: the map moving on does not change the problem.
    mp.keyframes[3].T_cw = np.eye(4)
    assert not np.allclose(prob.kf_poses_cw[3], np.eye(4))


def test_inline_global_ba_removes_the_drift() -> None:
    mp, truth, est, _pts = drifted_map()
    gba = GlobalBundleAdjuster(CAM, GlobalBAParams(mode="inline"))
    assert gba.start(mp, loop_kf=5) and gba.running
    merged = gba.poll(mp)
    assert merged is not None and not gba.running
    assert merged.loop_kf == 5
    assert merged.n_kf_optimised == 6 and merged.n_kf_propagated == 0
    err_before = np.linalg.norm(est[:, :3, 3] - truth[:, :3, 3], axis=1)
    out = np.stack([mp.keyframes[k].T_wc for k in range(6)])
    err_after = np.linalg.norm(out[:, :3, 3] - truth[:, :3, 3], axis=1)
    assert err_before.max() > 0.07
    assert err_after.max() < 0.01


def test_whole_map_problem_holds_only_the_root_and_returns_the_rest_to_truth() -> None:
    """The solve itself (what the worker runs): the root comes back bit for bit, every other
    keyframe from up to 8 cm of drift to within 1 cm of the truth."""
    mp, truth, est, _pts = drifted_map()
    prob = map_problem(mp)
    res = bundle_adjust(CAM, prob)
    np.testing.assert_array_equal(res.kf_poses_cw[0], prob.kf_poses_cw[0])
    out = invert(res.kf_poses_cw)
    assert np.abs(est[1:, :3, 3] - truth[1:, :3, 3]).max() > 0.05
    assert np.abs(out[1:, :3, 3] - truth[1:, :3, 3]).max() < 0.01
    assert res.final_rms_px < res.initial_rms_px


def test_merge_keeps_keyframes_and_points_added_while_it_ran() -> None:
    mp, truth, est, pts = drifted_map()
    prob = map_problem(mp)
    res = bundle_adjust(CAM, prob)
    # Meanwhile tracking went on: keyframe 6 with parent 5 and a point of its own.
    rng = np.random.default_rng(3)
    T6 = truth_poses(7)[6]
    T6_est = est[5] @ invert(truth[5]) @ T6  # tracked relative to the drifted keyframe 5
    kf6, _ = keyframe(6, T6_est, T6, pts, rng)
    mp.add_keyframe(kf6)
    mp.parent[6] = 5
    p_new = (T6_est @ np.array([0.2, 0.1, 6.0, 1.0]))[None, :3]
    new_pt = mp.create_points(kf6, np.array([0]), p_new)
    rel_before = mp.keyframes[6].T_cw @ invert(mp.keyframes[5].T_cw)
    p_in_6 = (mp.keyframes[6].T_cw @ np.append(mp.pos[new_pt[0]], 1.0))[:3]
    merged = merge_global_ba(mp, prob, res)
    assert merged.n_kf_optimised == 6 and merged.n_kf_propagated == 1
    assert merged.n_points_moved == 1
    rel_after = mp.keyframes[6].T_cw @ invert(mp.keyframes[5].T_cw)
    np.testing.assert_allclose(rel_after, rel_before, atol=1e-9)
    np.testing.assert_allclose(
        (mp.keyframes[6].T_cw @ np.append(mp.pos[new_pt[0]], 1.0))[:3], p_in_6, atol=1e-9
    )
    # And keyframe 6 is now near its true pose too (it followed its corrected parent).
    assert np.linalg.norm(mp.keyframes[6].T_wc[:3, 3] - T6[:3, 3]) < 0.01


def test_background_global_ba_matches_inline() -> None:
    mp_a, _t, _e, _p = drifted_map(seed=4)
    mp_b, _t, _e, _p = drifted_map(seed=4)
    inline = GlobalBundleAdjuster(CAM, GlobalBAParams(mode="inline"))
    inline.start(mp_a, 5)
    inline.poll(mp_a)
    bg = GlobalBundleAdjuster(CAM, GlobalBAParams(mode="background"))
    try:
        assert bg.start(mp_b, 5)
        merged = bg.poll(mp_b, wait=120.0)
    finally:
        bg.close()
    assert merged is not None and merged.n_kf_optimised == 6
    for k in range(6):
        np.testing.assert_allclose(mp_b.keyframes[k].T_cw, mp_a.keyframes[k].T_cw, atol=1e-9)


def test_abort_forgets_the_result() -> None:
    mp, _truth, est, _pts = drifted_map()
    gba = GlobalBundleAdjuster(CAM, GlobalBAParams(mode="inline"))
    gba.start(mp, 5)
    gba.abort()
    assert not gba.running and gba.aborted == 1 and gba.poll(mp) is None
    np.testing.assert_allclose(mp.keyframes[5].T_wc, est[5], atol=1e-12)
    assert not GlobalBundleAdjuster(CAM, GlobalBAParams(mode="off")).start(mp, 5)


@pytest.mark.parametrize(
    ("kwargs", "needle"), [({"mode": "thread"}, "mode"), ({"iterations": 0}, "iterations")]
)
def test_bad_params_raise(kwargs: dict, needle: str) -> None:
    with pytest.raises(GlobalBAError, match=needle):
        GlobalBAParams(**kwargs)
