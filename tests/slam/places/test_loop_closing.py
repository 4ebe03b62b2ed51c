"""Loop closing in the SLAM system: a revisited place closes a loop and lowers the keyframe APE
against exact truth; sequences without a revisit close none; the loop fusion bookkeeping; the
closer holds the map lock only for short sections and copes with keyframes culled or added
while it verifies and optimises unlocked."""

from __future__ import annotations

import contextlib
import threading
from pathlib import Path

import numpy as np
import pytest

from tests.support.slam_keyframes import CAM, observing_keyframe
from tests.support.slam_planar_world import PlanarCorridor
from vslam.metrics import ape
from vslam.slam.backend.global_ba import GlobalBAParams
from vslam.slam.backend.map import KeyFrame, Map
from vslam.slam.frontend.frame import Pyramid
from vslam.slam.places.loop_closing import LoopCloser, LoopClosingParams
from vslam.slam.places.place_index import PlaceIndex
from vslam.slam.places.vocabulary import Vocabulary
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
    rows = np.flatnonzero(mp.obs_alive[: mp.n_obs_rows])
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
    from vslam.slam.places.loop_closing import LoopCloser, LoopClosingParams

    with open_sequence(SQUARE) as seq:
        strict = LoopCloser(seq.camera, params=LoopClosingParams(max_drift_fraction=0.0,
                                                                 drift_allowance_m=0.005))
        slam = Slam(Settings(loop_closing=0), seq.camera, hooks=[strict])
        for f in seq:
            slam.track(f)
    slam.close()
    assert strict.loops_closed == 0
    assert any(r.startswith("correction") for _, _, r in strict.rejected)


# ----------------------------------------------------------------------------- unlocked closing
def _drive_loop(
    closer: LoopCloser, lock: threading.RLock | None = None, n_out: int = 21, window: int = 3
) -> tuple[Map, np.ndarray, np.ndarray]:
    """A drifted loop without re-association: keyframes 0.5 m apart along x (facing +z) out
    to x = 10 and back along the same line; on the way back the estimate is off by 0.4 m in
    y (a drift step at the turn, so each leg is rigid in itself). Each world point has its
    own descriptor (a revisit shares words); a keyframe re-uses only points seen by the last
    ``window`` keyframes (tracking's local map), so the way back maps the start anew
    (duplicates, no covisibility with the way out) and only place recognition can close the
    loop. The closer runs after each keyframe (with ``lock``); the drive stops at the first
    loop closed (later keyframes would still be inserted drifted). Returns (map, true T_wc,
    estimated T_wc at insertion) per keyframe."""
    rng = np.random.default_rng(7)
    pts = np.column_stack(
        [rng.uniform(-4, 14, 1800), rng.uniform(-2, 2, 1800), rng.uniform(2, 3.5, 1800)]
    )
    desc = rng.integers(0, 256, (len(pts), 32), dtype=np.uint8)
    x = np.concatenate([0.5 * np.arange(n_out), 0.5 * np.arange(n_out - 2, 0, -1)])
    n = len(x)
    truth = np.tile(np.eye(4), (n, 1, 1))
    truth[:, 0, 3] = x
    est = truth.copy()
    est[n_out:, 1, 3] += 0.4
    mp = Map(Pyramid.from_settings(Settings()))
    pid = np.full(len(pts), -1, np.int64)
    last_seen = np.full(len(pts), -(10**6), np.int64)
    for k in range(n):
        kf, vis = _observing_keyframe(k, est[k], truth[k], pts, rng)
        kf.descriptors = desc[vis].copy()
        with lock if lock is not None else contextlib.nullcontext():
            mp.add_keyframe(kf)
            reuse = (pid[vis] >= 0) & (last_seen[vis] >= k - window)
            reuse[reuse] = mp.alive[pid[vis[reuse]]]
            new = ~reuse
            p_est = (pts[vis[new]] - truth[k, :3, 3]) + est[k, :3, 3]
            pid[vis[new]] = mp.create_points(kf, np.flatnonzero(new), p_est)
            mp.add_observations(kf, np.flatnonzero(reuse), pid[vis[reuse]])
            last_seen[vis] = k
            mp.update_connections(k)
        closer(mp, kf, lock)
        if closer.loops_closed:
            break
    return mp, truth, est


def _assert_map_consistent(mp: Map) -> None:
    """Observation table, keyframe feature slots, spanning tree and values agree."""
    n = mp.n_obs_rows
    rows = np.flatnonzero(mp.obs_alive[:n])
    assert np.isin(mp.obs_kf[rows], list(mp.keyframes)).all()
    assert mp.alive[mp.obs_pt[rows]].all()
    for k, kf in mp.keyframes.items():
        assert not kf.bad and np.all(np.isfinite(kf.T_cw))
        mine = rows[mp.obs_kf[rows] == k]
        np.testing.assert_array_equal(kf.point_ids[mp.obs_feat[mine]], mp.obs_pt[mine])
        assert int((kf.point_ids >= 0).sum()) == len(mine)
        if k != mp.root:
            assert mp.parent[k] in mp.keyframes
    live = mp.point_ids()
    assert np.all(np.isfinite(mp.pos[live]))


def _loop_error(mp: Map, truth: np.ndarray, a: int, b: int) -> float:
    """|estimated - true| position of keyframe b relative to keyframe a (m)."""
    rel = mp.keyframes[a].T_cw @ mp.keyframes[b].T_wc
    rel_true = np.linalg.inv(truth[a]) @ truth[b]
    return float(np.linalg.norm(rel[:3, 3] - rel_true[:3, 3]))


def _gba_off_closer() -> LoopCloser:
    return LoopCloser(CAM, params=LoopClosingParams(global_ba=GlobalBAParams(mode="off")))


def test_drifted_loop_is_closed_by_place_recognition_and_corrected() -> None:
    """The way back is 0.4 m off the way out; the loop is detected, verified and the
    essential graph puts the returning keyframe within 3 cm of the old one it revisits."""
    closer = _gba_off_closer()
    mp, truth, est = _drive_loop(closer)
    assert closer.loops_closed == 1, closer.rejected
    ev = closer.events[0]
    assert ev.current_kf > 21 and ev.loop_kf < 20
    assert abs(truth[ev.current_kf, 0, 3] - truth[ev.loop_kf, 0, 3]) <= 1.0
    before = np.linalg.norm(est[ev.current_kf, :3, 3] - est[ev.loop_kf, :3, 3]
                            - truth[ev.current_kf, :3, 3] + truth[ev.loop_kf, :3, 3])
    assert before > 0.3
    assert _loop_error(mp, truth, ev.loop_kf, ev.current_kf) < 0.03
    # the correction was spread: the keyframe half-way back moved too, by part of the drift
    mid = (ev.current_kf + 21) // 2
    assert np.linalg.norm(mp.keyframes[mid].T_wc[:3, 3] - est[mid, :3, 3]) > 0.05
    assert ev.n_fused > 0
    _assert_map_consistent(mp)
    # every locked section was timed; verification and the pose graph ran outside them
    assert {"loop_detect", "loop_snapshot", "loop_graph", "loop_apply"} <= set(closer.lock_ms)
    assert len(closer.unlocked_ms["pose_graph"]) == 1 and closer.unlocked_ms["verify"]


def test_map_lock_is_free_while_verifying_and_optimising() -> None:
    """Another thread (tracking) gets the map lock at once during both unlocked stages."""
    lock = threading.RLock()
    closer = _gba_off_closer()
    got: dict[str, bool] = {}

    def probe(mp: Map, stage: str, kf_id: int, loop_id: int) -> None:
        def other() -> None:
            ok = lock.acquire(timeout=1.0)
            got[stage] = ok
            if ok:
                lock.release()

        t = threading.Thread(target=other)
        t.start()
        t.join()

    closer.unlocked_hook = probe
    _drive_loop(closer, lock)
    assert closer.loops_closed == 1
    assert got == {"verify": True, "pose_graph": True}


def test_keyframes_culled_and_added_while_unlocked_are_handled() -> None:
    """Between the graph snapshot and the write-back, one keyframe of the loop's old side is
    culled and tracking adds a keyframe (parent: the current one) with a new point. The loop
    is still closed, the culled keyframe is gone cleanly, the new keyframe and its point
    follow their parent's correction, and the loop keyframes agree within 3 cm."""
    closer = _gba_off_closer()
    seen: dict[str, object] = {}

    def meanwhile(mp: Map, stage: str, kf_id: int, loop_id: int) -> None:
        if stage != "pose_graph" or "culled" in seen:
            return
        victim = next(k for k in mp.covisible(loop_id) if k not in (mp.root, loop_id))
        assert mp.erase_keyframe(victim)
        seen["culled"] = victim
        cur = mp.keyframes[kf_id]
        T_wc = cur.T_wc.copy()
        T_wc[0, 3] -= 0.3  # a new keyframe just beside the current one
        new_id = max(mp.keyframes) + 1
        kf = _keyframe(new_id, 4, np.linalg.inv(T_wc))
        mp.add_keyframe(kf)
        mp.parent[new_id] = kf_id
        pt = mp.create_points(kf, np.array([0]), (T_wc @ [0.1, 0.2, 6.0, 1.0])[None, :3])
        seen.update(new=new_id, pt=int(pt[0]), rel=kf.T_cw @ cur.T_wc, T_wc=T_wc,
                    p_c=(kf.T_cw @ np.append(mp.pos[pt[0]], 1.0))[:3])

    closer.unlocked_hook = meanwhile
    mp, truth, _ = _drive_loop(closer)
    assert closer.loops_closed == 1, closer.rejected
    ev = closer.events[0]
    assert seen["culled"] not in mp.keyframes
    new = mp.keyframes[int(seen["new"])]  # type: ignore[call-overload]
    np.testing.assert_allclose(new.T_cw @ mp.keyframes[ev.current_kf].T_wc, seen["rel"],
                               atol=1e-9)
    # it moved with the current keyframe, by about the 0.4 m drift
    assert np.linalg.norm(new.T_wc[:3, 3] - seen["T_wc"][:3, 3]) > 0.3  # type: ignore[index]
    p_c = (new.T_cw @ np.append(mp.pos[int(seen["pt"])], 1.0))[:3]  # type: ignore[call-overload]
    np.testing.assert_allclose(p_c, seen["p_c"], atol=1e-9)
    assert _loop_error(mp, truth, ev.loop_kf, ev.current_kf) < 0.03
    _assert_map_consistent(mp)


def test_loop_keyframe_culled_during_verification_abandons_that_loop() -> None:
    """The candidate is culled while verification runs unlocked: the loop is dropped with a
    reason, nothing crashes and the map stays consistent (a later keyframe may close it with
    another keyframe of the old side)."""
    closer = _gba_off_closer()
    culled: list[int] = []

    def cull_candidate(mp: Map, stage: str, kf_id: int, loop_id: int) -> None:
        if stage == "verify" and not culled and loop_id != mp.root:
            snapshot = {k: kf.T_cw.copy() for k, kf in mp.keyframes.items()}
            assert mp.erase_keyframe(loop_id)
            culled.append(loop_id)
            culled_poses.update(snapshot)

    culled_poses: dict[int, np.ndarray] = {}
    closer.unlocked_hook = cull_candidate
    mp, truth, _ = _drive_loop(closer)
    assert culled
    abandoned = [r for r in closer.rejected if r[1] == culled[0]]
    assert abandoned and all("culled" in r[2] for r in abandoned)
    assert all(ev.loop_kf != culled[0] for ev in closer.events)
    _assert_map_consistent(mp)
    for ev in closer.events:
        assert _loop_error(mp, truth, ev.loop_kf, ev.current_kf) < 0.03


def test_large_pose_graph_goes_to_the_offload_and_matches_in_thread() -> None:
    """Above ``pose_graph_worker_keyframes`` the graph is handed to ``offload`` (the mapper's
    worker process in the system); the loop comes out as when solved in the thread."""
    params = LoopClosingParams(global_ba=GlobalBAParams(mode="off"), pose_graph_worker_keyframes=5)
    calls: list[int] = []

    def offload(fn: object, *args: object) -> object:
        calls.append(len(args[0]))  # type: ignore[arg-type]
        return fn(*args)  # type: ignore[operator]

    closer = LoopCloser(CAM, params=params, offload=offload)
    mp, truth, _ = _drive_loop(closer)
    assert closer.loops_closed == 1 and len(calls) == 1 and calls[0] == mp.n_keyframes
    ev = closer.events[0]
    ref = _gba_off_closer()
    mp_ref, _, _ = _drive_loop(ref)
    for k in mp.keyframes:
        np.testing.assert_allclose(mp.keyframes[k].T_cw, mp_ref.keyframes[k].T_cw, atol=1e-9)
    assert _loop_error(mp, truth, ev.loop_kf, ev.current_kf) < 0.03


def test_mapper_worker_process_solves_the_pose_graph() -> None:
    """The local mapper's worker process (spawned) runs a pose graph like the thread does."""
    from vslam.slam.backend.local_mapping import LocalMapper, LocalMappingOptions
    from vslam.slam.backend.pose_graph import EDGE_LOOP, EDGE_TREE, optimize_essential_graph

    poses = np.tile(np.eye(4), (6, 1, 1))
    poses[:, 0, 3] = np.arange(6.0)
    drifted = poses.copy()
    drifted[:, 1, 3] += 0.05 * np.arange(6)
    ei = np.array([0, 1, 2, 3, 4, 0])
    ej = np.array([1, 2, 3, 4, 5, 5])
    odometry = np.linalg.inv(drifted[ei[:5]]) @ drifted[ej[:5]]
    rel = np.concatenate([odometry, (np.linalg.inv(poses[0]) @ poses[5])[None]])
    kind = np.array([EDGE_TREE] * 5 + [EDGE_LOOP])
    args = (drifted, ei, ej, rel, kind, 0)
    mapper = LocalMapper(CAM, Pyramid.from_settings(Settings()), 10.0,
                         options=LocalMappingOptions(threaded=True, ba_process=True))
    try:
        out = mapper.worker.run(optimize_essential_graph, *args)
        assert mapper.worker.started  # it went to the spawned worker
    finally:
        mapper.close()
    np.testing.assert_allclose(out, optimize_essential_graph(*args), atol=1e-9)
    assert abs(out[5, 1, 3]) < abs(drifted[5, 1, 3]) / 2  # the loop pulled the end back
