"""Local mapping rules on constructed maps (ORB-SLAM3's thresholds): recent map-point culling,
keyframe culling with the parent-chain pose, duplicate fusion; relocalisation candidates from
the place index (and the brute-force fallback); the threaded mapper against the inline one."""

from __future__ import annotations

import numpy as np
import pytest

from tests.support.slam_planar_world import PlanarCorridor
from vslam.camera import StereoCamera, StereoFrame
from vslam.metrics import ape
from vslam.slam.backend.local_mapping import LocalMapper, LocalMappingOptions, fuse_points
from vslam.slam.backend.map import KeyFrame, Map
from vslam.slam.frontend.frame import Pyramid
from vslam.slam.geometry import invert, se3_exp
from vslam.slam.settings import Settings
from vslam.slam.system import Slam

CAM = StereoCamera(450.0, 450.0, 376.0, 240.0, 0.3, 752, 480)
PYR = Pyramid.from_settings(Settings())
TH_DEPTH = 40 * CAM.baseline


def _kf(kf_id: int, T_wc: np.ndarray, pw: np.ndarray, desc: np.ndarray,
        octave: int | np.ndarray = 0) -> KeyFrame:
    """A keyframe whose features are the exact stereo projections of world points ``pw``."""
    T_cw = invert(T_wc)
    pc = pw @ T_cw[:3, :3].T + T_cw[:3, 3]
    uvr = CAM.project(pc)
    n = len(pw)
    return KeyFrame(
        id=kf_id, frame_index=kf_id, timestamp=float(kf_id), T_cw=T_cw,
        xy=uvr[:, :2].copy(), octave=np.broadcast_to(np.asarray(octave, np.int32), n).copy(),
        angle=np.zeros(n, np.float32), descriptors=desc.copy(), u_right=uvr[:, 2].copy(),
        depth=pc[:, 2].copy(), point_ids=np.full(n, -1, np.int64),
    )


def _scene(n: int = 200, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    pw = np.column_stack([rng.uniform(-3, 3, n), rng.uniform(-2, 2, n), rng.uniform(4, 8, n)])
    desc = rng.integers(0, 256, (n, 32), dtype=np.uint8)
    return pw, desc


def _pose(x: float) -> np.ndarray:
    T = np.eye(4)
    T[0, 3] = x
    return T


# ----------------------------------------------------------------------------- point culling
def test_recent_point_culling_follows_orbslam_thresholds() -> None:
    pw, desc = _scene(40)
    mp = Map(PYR)
    kfs = [_kf(i, _pose(0.1 * i), pw, desc) for i in range(5)]
    for k in kfs:
        mp.add_keyframe(k)
    feat = np.arange(40)
    ids = mp.create_points(kfs[0], feat, pw)  # one stereo keyframe: 2 observation units
    # points 10..19 also seen by keyframe 1 (stereo): 4 units
    mp.add_observations(kfs[1], feat[10:20], ids[10:20])
    # found in < 25 % of the frames that should have seen them: points 20..24
    mp.visible[ids[20:25]] = 20
    mp.found[ids[20:25]] = 4
    # points 25..29 were created long ago (not recent any more): rules do not apply
    mp.first_kf[ids[25:30]] = -10
    mp.visible[ids[25:30]] = 20
    mp.found[ids[25:30]] = 1
    # at keyframe 1 (age 1): only the found-ratio rule applies
    assert mp.cull_recent_points(1) == 5
    assert not mp.alive[ids[20:25]].any() and mp.alive[ids[:20]].all()
    # at keyframe 2 (age 2): points seen with <= 3 units (one stereo keyframe) go
    mp.cull_recent_points(2)
    assert mp.alive[ids[10:20]].all(), "seen by two stereo keyframes: kept"
    assert not mp.alive[ids[:10]].any() and not mp.alive[ids[30:]].any()
    assert mp.alive[ids[25:30]].all(), "old points are not judged as recent"
    # culled points are gone from the keyframes too
    assert (kfs[0].point_ids[:10] == -1).all()


# ----------------------------------------------------------------------------- keyframe culling
def _redundant_map(observer_octave: int) -> tuple[Map, list[KeyFrame], np.ndarray]:
    """Keyframes 0..4 all seeing the same close points; keyframe 1 at octave 0, the others at
    ``observer_octave``; spanning tree 0 <- 1 <- 2 <- 3 <- 4."""
    pw, desc = _scene(120)
    mp = Map(PYR)
    kfs = [_kf(i, _pose(0.2 * i), pw, desc, 0 if i == 1 else observer_octave) for i in range(5)]
    for k in kfs:
        mp.add_keyframe(k)
    feat = np.arange(len(pw))
    ids = mp.create_points(kfs[1], feat, pw)
    for k in (0, 2, 3, 4):
        mp.add_observations(kfs[k], feat, ids)
    for k in range(5):
        mp.update_connections(k)
    mp.parent = {1: 0, 2: 1, 3: 2, 4: 3}
    return mp, kfs, ids


def test_keyframe_redundancy_counts_same_or_finer_scale_observers() -> None:
    mp, _, _ = _redundant_map(observer_octave=1)  # octave <= own + 1: counts
    assert mp.redundant_fraction(1, TH_DEPTH) == pytest.approx(1.0)
    mp, _, _ = _redundant_map(observer_octave=2)  # coarser: does not
    assert mp.redundant_fraction(1, TH_DEPTH) == 0.0
    # far points (depth > ThDepth) are not considered at all
    mp, _, _ = _redundant_map(observer_octave=0)
    assert mp.redundant_fraction(1, th_depth=1.0) == 0.0


def test_mapper_culls_redundant_keyframe_never_the_first() -> None:
    mp, kfs, ids = _redundant_map(observer_octave=0)
    mapper = LocalMapper(CAM, PYR, TH_DEPTH, options=LocalMappingOptions(
        threaded=False, local_ba=False, triangulate=False, fuse=False, cull_points=False,
        place_index=False), lock=mp.lock)
    before = {k.id: k.T_cw.copy() for k in kfs}
    mapper.process(mp, kfs[4])
    # 1..3 are each redundant (4 other observers); checked strongest neighbour first (3, 2,
    # then 1), culling 3 and 2 leaves 1 with two observers: kept, as are the first and current
    assert 0 in mp.keyframes and 4 in mp.keyframes
    assert mapper.culled_keyframes == 2 and kfs[3].bad and kfs[2].bad and not kfs[1].bad
    assert all(k.bad == (k.id not in mp.keyframes) for k in kfs)
    # the spanning tree still reaches the root from every live keyframe
    for k in mp.keyframes:
        seen = {k}
        while k != mp.root:
            k = mp.parent[k]
            assert k in mp.keyframes and k not in seen
            seen.add(k)
    # points survive (other observers) and none references a culled keyframe
    assert mp.alive[ids].all()
    assert np.isin(mp.ref_kf[ids], list(mp.keyframes)).all()
    # a culled keyframe's pose is unchanged by culling and then follows its parent chain
    for k in kfs:
        np.testing.assert_allclose(k.final_T_cw(), before[k.id], atol=1e-12)
    delta = se3_exp(np.array([0.3, -0.1, 0.2, 0.02, 0.01, -0.03]))
    for k in mp.keyframes.values():
        k.T_cw = k.T_cw @ delta  # a rigid world correction, as a loop closure applies
    for k in kfs:
        np.testing.assert_allclose(k.final_T_cw(), before[k.id] @ delta, atol=1e-9)


def test_culled_keyframes_keep_every_frame_pose_right(
    corridor: tuple[PlanarCorridor, list[StereoFrame]],
) -> None:
    """Frames whose reference keyframe is culled are still written, through the parent
    chain: exactly the same poses right after culling, and they follow later corrections."""
    seq, frames = corridor
    slam = Slam(Settings(loop_closing=0), seq.camera,
                mapping_options=LocalMappingOptions(threaded=False, cull_keyframes=False))
    for f in frames:
        slam.track(f)
    slam.close()
    mp = slam.map
    before = slam.final_trajectory().matrices()
    n_before = slam.n_keyframes
    victims = sorted(mp.keyframes)[1:-1:2]
    for k in victims:
        assert mp.erase_keyframe(k)
    assert not mp.erase_keyframe(mp.root)  # never the first
    assert np.array([r.bad for r in slam._refs]).any()
    after = slam.final_trajectory()
    assert len(after) == len(frames)
    np.testing.assert_allclose(after.matrices(), before, atol=1e-9)
    kfs = slam.keyframe_trajectory()
    assert len(kfs) == slam.n_keyframes == n_before - len(victims)
    assert not np.isin([mp_kf.timestamp for mp_kf in slam.keyframes_all if mp_kf.bad],
                       kfs.timestamps).any()
    # a rigid correction of the live keyframes moves every frame with it
    delta = se3_exp(np.array([0.2, 0.1, -0.3, 0.01, -0.02, 0.03]))
    for k in mp.keyframes.values():
        k.T_cw = k.T_cw @ delta
    moved = slam.final_trajectory().matrices()
    np.testing.assert_allclose(moved, invert(delta) @ before, atol=1e-9)


# ----------------------------------------------------------------------------- fusion
def test_fusion_merges_duplicates_and_adds_missing_observations() -> None:
    pw, desc = _scene(150, seed=4)
    mp = Map(PYR)
    a, b = _kf(0, _pose(0.0), pw, desc), _kf(1, _pose(0.3), pw, desc)
    mp.add_keyframe(a)
    mp.add_keyframe(b)
    f = np.arange(len(pw))
    pa = mp.create_points(a, f, pw)
    # keyframe b made its own copies of points 0..99 (duplicates); 100..149 it has none
    pb = mp.create_points(b, f[:100], pw[:100] + 0.002)
    # point 140 has a different descriptor: must not be attached to b's feature 140
    mp.desc[pa[140]] = np.bitwise_not(desc[140])
    n_fused, n_added = fuse_points(mp, b, pa, CAM)
    assert n_fused == 100 and n_added == 49
    assert not mp.alive[pb].any() and mp.alive[pa].all()
    np.testing.assert_array_equal(b.point_ids[:140], pa[:140])
    assert b.point_ids[140] == -1
    assert (mp.n_obs[pa[:140]] == 4).all()  # two stereo keyframes each
    # idempotent: nothing left to fuse
    assert fuse_points(mp, b, pa, CAM) == (0, 0)


def test_fusion_keeps_the_point_with_more_observations() -> None:
    pw, desc = _scene(60, seed=5)
    mp = Map(PYR)
    kfs = [_kf(i, _pose(0.2 * i), pw, desc) for i in range(3)]
    for k in kfs:
        mp.add_keyframe(k)
    f = np.arange(len(pw))
    p_old = mp.create_points(kfs[0], f, pw)
    mp.add_observations(kfs[1], f, p_old)  # 4 units
    p_new = mp.create_points(kfs[2], f, pw)  # 2 units
    fuse_points(mp, kfs[2], p_old, CAM)
    assert mp.alive[p_old].all() and not mp.alive[p_new].any()
    np.testing.assert_array_equal(kfs[2].point_ids, p_old)
    assert (mp.n_obs[p_old] == 6).all()


def test_search_in_neighbours_fuses_a_new_keyframes_duplicates() -> None:
    """A new keyframe that re-created points its covisible neighbour already has (untracked
    features): searching the neighbours merges them, and covisibility grows accordingly."""
    from vslam.slam.backend.local_mapping import fuse_with_neighbours

    pw, desc = _scene(200, seed=6)
    mp = Map(PYR)
    kfs = [_kf(i, _pose(0.25 * i), pw, desc) for i in range(2)]
    for k in kfs:
        mp.add_keyframe(k)
    f = np.arange(len(pw))
    shared = mp.create_points(kfs[0], f[:100], pw[:100])
    mp.add_observations(kfs[1], f[:100], shared)
    old = mp.create_points(kfs[0], f[100:], pw[100:])
    dup = mp.create_points(kfs[1], f[100:], pw[100:] + 0.003)
    for k in kfs:
        mp.update_connections(k.id)
    assert mp.covis[1][0] == 100
    fused = fuse_with_neighbours(mp, kfs[1], CAM, lock=mp.lock)
    assert fused == 100 and mp.n_points == 200
    assert mp.alive[old].sum() + mp.alive[dup].sum() == 100
    assert mp.covis[1][0] == 200 and mp.covis[0][1] == 200


# ----------------------------------------------------------------------------- relocalisation
@pytest.fixture(scope="module")
def corridor() -> tuple[PlanarCorridor, list[StereoFrame]]:
    seq = PlanarCorridor(n=34, step=0.2, seed=1)
    return seq, seq.frames()


@pytest.mark.parametrize("place_index", [True, False])
def test_lost_frame_relocalises_against_the_right_keyframe(
    corridor: tuple[PlanarCorridor, list[StereoFrame]], place_index: bool
) -> None:
    seq, frames = corridor
    slam = Slam(Settings(loop_closing=0), seq.camera, mapping_options=LocalMappingOptions(
        threaded=False, place_index=place_index))
    for f in frames[:30]:
        slam.track(f)
    black = np.zeros_like(frames[0].left)
    t = frames[29].timestamp
    for i in range(3):  # lost
        assert slam.track(StereoFrame(t + 0.05 * (i + 1), black, black, 100 + i)) is None
    # the camera is back where frame 12 was taken
    q = frames[12]
    pose = slam.track(StereoFrame(t + 0.5, q.left, q.right, 200))
    assert pose is not None and pose.relocalized
    src = slam.tracker.reloc_sources
    assert src[-1] == ("place_index" if place_index else "brute_force")
    gt = seq.ground_truth
    T_true = gt.matrices()[12]
    assert np.linalg.norm(pose.position - T_true[:3, 3]) < 0.05
    # relocalised against a keyframe taken near frame 12 (within 1 m along the corridor)
    ref = slam.tracker.ref_kf
    assert ref is not None and abs(gt.positions[ref.frame_index, 2] - T_true[2, 3]) < 1.0


def test_place_index_candidates_share_words_and_skip_culled(
    corridor: tuple[PlanarCorridor, list[StereoFrame]],
) -> None:
    seq, frames = corridor
    slam = Slam(Settings(loop_closing=0), seq.camera,
                mapping_options=LocalMappingOptions(threaded=False))
    for f in frames[:30]:
        slam.track(f)
    db, mp = slam.tracker.database, slam.map
    assert db is not None and all(k in db.index for k in mp.keyframes)
    assert not any(k.id in db.index for k in slam.keyframes_all if k.bad)
    kf = mp.keyframes[max(mp.keyframes)]
    cands = db.candidates(mp, kf.descriptors)
    assert kf.id in cands and all(c in mp.keyframes for c in cands)
    # unrelated texture: random descriptors share few words with any keyframe
    rnd = np.random.default_rng(0).integers(0, 256, (800, 32), dtype=np.uint8)
    score_kf = db.index.scores(db.vocab.transform(kf.descriptors)[0])[0].max()
    score_rnd = db.index.scores(db.vocab.transform(rnd)[0])[0].max()
    assert score_rnd < 0.5 * score_kf


# ----------------------------------------------------------------------------- threaded mapper
def test_threaded_mapping_matches_inline_accuracy(
    corridor: tuple[PlanarCorridor, list[StereoFrame]],
) -> None:
    seq, frames = corridor
    out = {}
    for threaded in (False, True):
        slam = Slam(Settings(loop_closing=0), seq.camera,
                    mapping_options=LocalMappingOptions(threaded=threaded))
        for f in frames:
            slam.track(f)
        slam.close()
        assert slam.lost_frames == 0 and slam.mapper.processed == slam.n_keyframes_created
        assert len(slam.tracker.lock_wait_ms) == len(frames)
        out[threaded] = ape(seq.ground_truth, slam.keyframe_trajectory(), align="se3").stats.rmse
    path = seq.ground_truth.path_length()
    assert out[False] < 0.005 * path and out[True] < 0.005 * path


def test_busy_mapper_orbslam_rule_queues_at_most_three_and_hooks_run_in_order(
    corridor: tuple[PlanarCorridor, list[StereoFrame]],
) -> None:
    """While the mapper is stuck in a bundle adjustment, tracking goes on, interrupts the BA
    and queues at most ``max_queue`` keyframes; hooks then see every keyframe once, in
    order, with the map lock held (a consistent map)."""
    import threading

    from vslam.slam.backend.local_ba import bundle_adjust

    seq, frames = corridor
    seen: list[int] = []

    def hook(mp: Map, kf: KeyFrame) -> None:
        assert mp.lock._is_owned()  # type: ignore[attr-defined]
        assert kf.id in mp.keyframes
        seen.append(kf.id)

    slam = Slam(Settings(loop_closing=0), seq.camera, hooks=[hook],
                mapping_options=LocalMappingOptions(ba_process=False, backpressure=False))
    gate = threading.Event()
    aborted: list[bool] = []

    def stuck_ba(camera: StereoCamera, problem: object, should_stop: object = None) -> object:
        gate.wait(timeout=60)
        aborted.append(bool(should_stop()))  # type: ignore[operator]
        return bundle_adjust(camera, problem, should_stop=should_stop)  # type: ignore[arg-type]

    slam.mapper._ba = stuck_ba
    queue_lens = []
    for f in frames[:24]:
        assert slam.track(f) is not None
        queue_lens.append(slam.mapper.queue_len)
    assert max(queue_lens) <= slam.mapper.options.max_queue
    gate.set()
    slam.close()
    assert aborted and aborted[0], "tracking asked the stuck BA to stop"
    created = [k.id for k in slam.keyframes_all]
    assert seen == sorted(seen) == created


def test_backpressure_waits_for_a_stuck_mapper_instead_of_dropping_keyframes(
    corridor: tuple[PlanarCorridor, list[StereoFrame]],
) -> None:
    """With backpressure (the default) a busy mapper still gets the keyframes tracking needs:
    tracking waits while the queue is full, and more keyframes are made than with ORB-SLAM's
    drop rule behind the same stuck mapper."""
    import threading
    import time

    seq, frames = corridor
    made = {}
    for backpressure in (True, False):
        gate = threading.Event()

        def stuck(mp: Map, kf: KeyFrame, gate: threading.Event = gate) -> None:
            mp.lock.release()  # a slow mapper step, without holding the map lock
            try:
                gate.wait(timeout=60)
            finally:
                mp.lock.acquire()

        slam = Slam(Settings(loop_closing=0), seq.camera, local_ba=False, hooks=[stuck],
                    mapping_options=LocalMappingOptions(backpressure=backpressure))
        done = threading.Event()

        def unstick(slam: Slam = slam, gate: threading.Event = gate,
                    done: threading.Event = done) -> None:
            # Free the mapper once its queue has been full for 0.3 s (tracking is then
            # blocked, with backpressure): by events, not by a wall-clock guess, so a
            # loaded machine gives the same verdict.
            full_since = None
            while not done.is_set() and not gate.is_set():
                full = slam.mapper.queue_len >= slam.mapper.options.max_queue
                now = time.perf_counter()
                full_since = (full_since or now) if full else None
                if full_since is not None and now - full_since > 0.3:
                    gate.set()
                time.sleep(0.01)

        watcher = threading.Thread(target=unstick, daemon=True)
        if backpressure:
            watcher.start()
        queue_lens = []
        for f in frames[:24]:
            slam.track(f)
            queue_lens.append(slam.mapper.queue_len)
        done.set()
        gate.set()
        slam.close()
        if backpressure:
            watcher.join(timeout=5)
        assert max(queue_lens) <= slam.mapper.options.max_queue
        assert slam.lost_frames == 0
        if backpressure:
            assert max(slam.tracker.backpressure_ms) > 0.0
        made[backpressure] = slam.n_keyframes_created
    assert made[True] > made[False]


def test_epipolar_two_nn_ratio_matches_opencv_masked_knn() -> None:
    """Triangulation's pair search (epipolar band, then best-two ratio test per feature) equals
    OpenCV's masked 2-NN matcher on the same band mask (the reference implementation)."""
    import cv2

    from vslam.slam.backend.triangulate import _best_two_ratio, _epipolar_pairs
    from vslam.slam.frontend.descriptors import hamming_pairs

    rng = np.random.default_rng(7)
    n, m = 300, 400
    lines = rng.standard_normal((n, 3)).astype(np.float32)
    lines[:, 2] *= 300
    lines /= np.linalg.norm(lines[:, :2], axis=1, keepdims=True)
    x2 = rng.uniform(0, 600, (m, 2))
    lim = rng.uniform(1.0, 40.0, m)
    base = rng.integers(0, 256, (40, 32), dtype=np.uint8)  # few prototypes: near-ties happen
    a = base[rng.integers(0, 40, n)] ^ (rng.random((n, 32)) < 0.05).astype(np.uint8)
    b = base[rng.integers(0, 40, m)] ^ (rng.random((m, 32)) < 0.05).astype(np.uint8)
    mask = np.abs(lines[:, :2] @ x2.T.astype(np.float32) + lines[:, 2:3]) < lim[None, :]
    rows, cols = _epipolar_pairs(lines, x2, lim)
    band = np.zeros((n, m), bool)
    band[rows, cols] = True
    assert (band != mask).sum() <= 2  # float rounding at the band edge only
    mask = band
    i1, i2, d = _best_two_ratio(rows, cols, hamming_pairs(a[rows], b[cols]))
    knn = cv2.BFMatcher(cv2.NORM_HAMMING).knnMatch(a, b, k=2, mask=mask.astype(np.uint8))
    ref = {
        (k[0].queryIdx, k[0].trainIdx, k[0].distance)
        for k in knn
        if k and k[0].distance < 0.6 * (k[1].distance if len(k) > 1 else 1e9)
    }
    assert len(ref) > 20
    assert set(zip(i1.tolist(), i2.tolist(), d.tolist(), strict=True)) == ref


def test_threaded_mapper_starts_its_ba_worker_before_the_first_keyframe() -> None:
    """The BA worker process is spawned (and warmed) with the mapper, not on the first BA,
    so its start-up never makes tracking wait for room in the queue."""
    import os

    mapper = LocalMapper(CAM, PYR, TH_DEPTH, options=LocalMappingOptions())
    try:
        assert mapper.worker.started  # exists before any keyframe was inserted
        assert mapper.worker.run(os.getpid) != os.getpid()
    finally:
        mapper.shutdown()
