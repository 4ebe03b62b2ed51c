"""Loop closing in the SLAM system: a revisited place closes a loop and lowers the keyframe APE
against exact truth; sequences without a revisit close none; the loop fusion bookkeeping."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from slam_keyframes import CAM, observing_keyframe
from slam_planar_world import PlanarCorridor

from vslam.metrics import ape
from vslam.slam.frame import Pyramid
from vslam.slam.global_ba import GlobalBAParams
from vslam.slam.loop_closing import LoopCloser, LoopClosingParams
from vslam.slam.map import KeyFrame, Map
from vslam.slam.place_index import PlaceIndex, Vocabulary
from vslam.slam.run import run_slam
from vslam.slam.settings import Settings
from vslam.slam.system import Slam

#: A 6 m rounded square driven 1.3 times at 1 m/s, 10 Hz, small images: the start is revisited
#: after one lap (about 20 m, ~270 frames).
SQUARE = "synthetic:square-loop?side=6&laps=1.3&speed=1.0&rate=10&width=376&height=240"
#: The same world driven straight: no place is seen twice.
STRAIGHT = "synthetic:straight?distance=12&speed=1.0&rate=10&width=376&height=240"


def _keyframe(kf_id: int, n: int, T_cw: np.ndarray) -> KeyFrame:
    rng = np.random.default_rng(kf_id)
    return KeyFrame(
        id=kf_id,
        frame_index=kf_id,
        timestamp=float(kf_id),
        T_cw=T_cw,
        xy=rng.uniform(0, 100, (n, 2)),
        octave=np.zeros(n, np.int32),
        angle=np.zeros(n, np.float32),
        descriptors=rng.integers(0, 256, (n, 32), dtype=np.uint8),
        u_right=np.full(n, 10.0),
        depth=np.full(n, 5.0),
        point_ids=np.full(n, -1, np.int64),
    )




def _observing_keyframe(
    kf_id: int, T_est: np.ndarray, T_true: np.ndarray, pts_w: np.ndarray, rng: np.random.Generator
) -> tuple[KeyFrame, np.ndarray]:
    """A keyframe at the estimated pose observing the true points it sees (0.3 px noise)."""
    return observing_keyframe(kf_id, T_est, T_true, pts_w, rng, 0.3)


def _track_into_map(
    truth_x: np.ndarray, drift_y: np.ndarray, pts: np.ndarray, closer: LoopCloser
) -> tuple[Map, np.ndarray, np.ndarray]:
    """Keyframes at x = truth_x looking along +z (estimates off by drift_y in y) are added one
    by one as tracking would: seen points are re-used when already mapped, else created at
    the keyframe's estimated pose; the closer runs after each. Returns (map, truth, est)."""
    rng = np.random.default_rng(0)
    n = len(truth_x)
    truth = np.tile(np.eye(4), (n, 1, 1))
    truth[:, 0, 3] = truth_x
    est = truth.copy()
    est[:, 1, 3] += drift_y
    mp = Map(Pyramid.from_settings(Settings()))
    pid = np.full(len(pts), -1, np.int64)
    for k in range(n):
        kf, vis = _observing_keyframe(k, est[k], truth[k], pts, rng)
        mp.add_keyframe(kf)
        new = pid[vis] < 0
        p_est = (pts[vis[new]] - truth[k, :3, 3]) + est[k, :3, 3]  # no rotation in the path
        pid[vis[new]] = mp.create_points(kf, np.flatnonzero(new), p_est)
        mp.add_observations(kf, np.flatnonzero(~new), pid[vis[~new]])
        mp.update_connections(k)
        closer(mp, kf)
    return mp, truth, est


def _closer() -> LoopCloser:
    return LoopCloser(CAM, params=LoopClosingParams(global_ba=GlobalBAParams(mode="inline")))


def test_points_seen_without_a_gap_do_not_count_as_a_return() -> None:
    """A far wall seen all along a 14 m drive: long covisibility, but no return, no BA."""
    rng = np.random.default_rng(1)
    wall = np.column_stack(
        [rng.uniform(-20, 35, 1500), rng.uniform(-3, 3, 1500), rng.uniform(25, 35, 1500)]
    )
    closer = _closer()
    x = 0.5 * np.arange(29)
    mp, _, _ = _track_into_map(x, np.zeros(len(x)), wall, closer)
    assert mp.covis[28].get(0, 0) >= 20  # the last keyframe still shares points with the first
    assert closer.reassociations == [] and closer.global_ba_merges == []
    assert closer.loops_closed == 0


def test_return_to_mapped_points_starts_a_global_ba_that_removes_the_drift() -> None:
    """Drive 10 m out along x while drifting 2 cm per keyframe in y, jump back to the start
    (the world is re-observed as tracking re-associates it): a global BA is started on the
    third returning keyframe and pulls the returned keyframes back to truth."""
    rng = np.random.default_rng(2)
    pts = np.column_stack(
        [rng.uniform(-6, 22, 2500), rng.uniform(-2, 2, 2500), rng.uniform(5, 9, 2500)]
    )
    x = np.concatenate([0.5 * np.arange(21), [0.2, 0.5, 0.8, 1.1]])
    drift = np.concatenate([0.02 * np.arange(21), 0.42 + 0.02 * np.arange(1, 5)])
    drift[0] = 0.0
    closer = _closer()
    mp, truth, est = _track_into_map(x, drift, pts, closer)
    assert closer.loops_closed == 0  # no place candidate: the keyframes are covisible
    assert [k for k, _ in closer.reassociations] == [23]
    assert closer.reassociations[0][1] <= 2
    assert len(closer.global_ba_merges) == 1
    err_before = np.abs(est[21:, 1, 3] - truth[21:, 1, 3])
    out = np.stack([mp.keyframes[k].T_wc for k in range(21, 25)])
    err_after = np.linalg.norm(out[:, :3, 3] - truth[21:, :3, 3], axis=1)
    assert err_before.min() > 0.4
    assert err_after[:3].max() < 0.05  # the three that were in the BA


def test_points_refound_further_along_a_drive_are_not_a_return() -> None:
    """Points seen at x = 0, not matched for 10 m, found again at x = 10 (a forward drive
    with intermittent matching) are no return; the same points seen again back at x = 0.5
    after that are."""
    rng = np.random.default_rng(3)
    pts = np.column_stack(
        [rng.uniform(-3, 13, 400), rng.uniform(-2, 2, 400), rng.uniform(30, 40, 400)]
    )
    mp = Map(Pyramid.from_settings(Settings()))
    pid = np.full(len(pts), -1, np.int64)
    closer = _closer()
    kfs = []
    for k, x in enumerate([0.0, 5.0, 10.0, 0.5]):
        T = np.eye(4)
        T[0, 3] = x
        kf, vis = _observing_keyframe(k, T, T, pts, rng)
        mp.add_keyframe(kf)
        new = pid[vis] < 0
        pid[vis[new]] = mp.create_points(kf, np.flatnonzero(new), pts[vis[new]])
        # keyframe 1 (x = 5) matches nothing old: the points are "lost" in between
        if k != 1:
            mp.add_observations(kf, np.flatnonzero(~new), pid[vis[~new]])
        kfs.append(kf)
    assert closer._far_neighbours(mp, kfs[2]) == []  # 10 m on, 10 m away: not a return
    assert 0 in closer._far_neighbours(mp, kfs[3])  # back within 0.5 m of keyframe 0


def test_replace_point_moves_observations_and_kills_the_old_point() -> None:
    mp = Map(Pyramid.from_settings(Settings()))
    a, b, c = (_keyframe(i, 4, np.eye(4)) for i in range(3))
    for kf in (a, b, c):
        mp.add_keyframe(kf)
    xyz = np.array([[0.0, 0.0, 5.0], [1.0, 0.0, 5.0]])
    old_new = mp.create_points(a, np.array([0, 1]), xyz)  # a sees p0, p1
    old, new = int(old_new[0]), int(old_new[1])
    mp.add_observations(b, np.array([2]), np.array([old]))  # b sees p0 only
    mp.add_observations(c, np.array([0, 3]), np.array([old, new]))  # c sees both
    n_new = int(mp.n_obs[new])
    mp.replace_point(old, new)
    assert not mp.alive[old] and mp.alive[new]
    # b's observation moved to the new point; a and c already saw it, so theirs were dropped
    assert b.point_ids[2] == new
    assert a.point_ids[0] == -1 and a.point_ids[1] == new
    assert c.point_ids[0] == -1 and c.point_ids[3] == new
    assert mp.n_obs[new] == n_new + 2  # one stereo observation (weight 2) gained
    rows = np.flatnonzero(mp.obs_alive[: mp._obs_n])
    assert not np.isin(old, mp.obs_pt[rows])
    assert sorted(mp.obs_kf[rows][mp.obs_pt[rows] == new].tolist()) == [0, 1, 2]


def test_row_keyframes_follow_adds_and_removes() -> None:
    vocab = Vocabulary.default()
    index = PlaceIndex(vocab.n_words)
    rng = np.random.default_rng(0)
    for k in (7, 3, 9):
        bow, _ = vocab.transform(rng.integers(0, 256, (50, 32), dtype=np.uint8))
        index.add(k, bow)
    index.remove(3)
    ids, alive = index.row_keyframes()
    assert ids.tolist() == [7, 3, 9] and alive.tolist() == [True, False, True]
    score, _ = index.scores(index.bow(9))
    assert int(ids[np.argmax(score)]) == 9


def test_loop_closing_setting_switches_the_closer() -> None:
    cam = PlanarCorridor(n=2).camera
    assert Slam(Settings(loop_closing=0), cam).loop_closer is None
    on = Slam(Settings(), cam)
    assert on.loop_closer is not None and on.loops_closed == 0


def test_corridor_without_revisit_closes_no_loop() -> None:
    """A straight corridor: detection runs (>= 12 keyframes) but no loop is ever closed."""
    seq = PlanarCorridor(n=40, step=0.3, seed=5)
    slam = Slam(Settings(), seq.camera)
    for f in seq:
        slam.track(f)
    slam.close()
    lc = slam.loop_closer
    assert lc is not None
    assert slam.map.n_keyframes >= 12  # detection was active, not skipped
    # every keyframe was queried (the first one too when the mapper calls hooks for it)
    assert len(lc.place_query_ms) >= slam.n_keyframes - 1
    assert slam.loops_closed == 0 and not lc.events


@pytest.fixture(scope="module")
def square_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[int, dict[str, object]]:
    out = tmp_path_factory.mktemp("square")
    runs = {}
    for lc in (1, 0):
        res = run_slam(SQUARE, Settings(loop_closing=lc), out / str(lc), progress=False,
                       reference="truth")
        runs[lc] = res.summary
    return runs


@pytest.mark.slow
def test_square_loop_closes_and_lowers_keyframe_ape(
    square_runs: dict[int, dict[str, object]],
) -> None:
    on, off = square_runs[1], square_runs[0]
    assert on["loops_closed"] >= 1 and off["loops_closed"] == 0
    assert on["loop_closure"] is True and off["loop_closure"] is False
    assert on["lost_frames"] == 0 and on["maps"] == 1
    # Against exact truth the corrected keyframes beat the drifted ones and stay within
    # 0.16 % of the ~28 m path. (With the threaded mapper both runs vary from run to run:
    # measured off 0.041-0.083 m, on 0.028-0.031 m, so no fixed on/off ratio is asserted.)
    assert float(on["ape_kf_rmse"]) < float(off["ape_kf_rmse"])
    assert float(on["ape_kf_rmse"]) < 0.045
    assert on["loop_ms_p50"] is not None and on["place_query_ms_p50"] is not None


@pytest.mark.slow
def test_synthetic_straight_drive_closes_no_loop(tmp_path: Path) -> None:
    """The synthetic world driven straight for 12 m (no revisit): no loop, same keyframes."""
    res = run_slam(STRAIGHT, Settings(), tmp_path, progress=False, reference="truth")
    assert res.summary["loops_closed"] == 0
    assert res.summary["keyframes"] >= 12  # detection was active
    assert res.summary["place_query_ms_p50"] is not None


@pytest.mark.shared
@pytest.mark.slow
def test_kitti_clip_closes_no_loop(shared_data: Path) -> None:
    from vslam.io import open_sequence

    with open_sequence(f"kitti:{shared_data / 'kitti_clip'}#90") as seq:
        slam = Slam(Settings(), seq.camera)
        for f in seq:
            slam.track(f)
        gt = seq.ground_truth
    slam.close()
    assert gt is not None and slam.lost_frames == 0
    assert slam.loops_closed == 0
    assert ape(gt, slam.keyframe_trajectory(), align="se3").stats.rmse <= 0.10


@pytest.mark.slow
def test_loop_implying_more_drift_than_allowed_is_rejected() -> None:
    """The same verified revisit is refused when the drift bound is set below its correction."""
    from vslam.io import open_sequence
    from vslam.slam.loop_closing import LoopCloser, LoopClosingParams

    with open_sequence(SQUARE) as seq:
        strict = LoopCloser(seq.camera, params=LoopClosingParams(max_drift_fraction=0.0,
                                                                 drift_allowance_m=0.005))
        slam = Slam(Settings(loop_closing=0), seq.camera, hooks=[strict])
        for f in seq:
            slam.track(f)
    slam.close()
    assert strict.loops_closed == 0
    assert any(r.startswith("correction") for _, _, r in strict.rejected)
