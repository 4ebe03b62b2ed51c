"""Atlas map merging (issue 16 item 1): a place of an inactive map recognised from the active
map merges the two into the inactive map's frame.

Truth is independent of the merger: a constructed two-map case (points and camera poses known,
the second map built in a frame offset by a known transform) must come back in the first map's
frame with the known offset; a run losing tracking in a blackout must end with one map, merged
at the revisit, as accurate as the run without the blackout (against the sequence's exact
ground truth); a run with a repeated texture must not merge.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tests.support.slam_keyframes import CAM, observing_keyframe
from vslam.io import open_sequence
from vslam.metrics import ape
from vslam.slam.backend.global_ba import GlobalBAParams
from vslam.slam.backend.map import KeyFrame, Map
from vslam.slam.frontend.frame import Pyramid
from vslam.slam.frontend.tracking import Tracker
from vslam.slam.geometry import invert
from vslam.slam.places.loop_closing import LoopCloser, LoopClosingParams
from vslam.slam.places.loop_verify import loop_keyframe, verify_loop
from vslam.slam.places.map_merge import MapMergeParams, MapMerger, merge_transform
from vslam.slam.settings import Settings
from vslam.slam.system import Slam
from vslam.trajectory import Trajectory

F64 = np.ndarray


def _pose(rot_deg: tuple[float, float, float], t: tuple[float, float, float]) -> F64:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", rot_deg, degrees=True).as_matrix()
    T[:3, 3] = t
    return T


#: The second map's frame relative to the first: p_first = S_TRUE p_second.
S_TRUE = _pose((2.0, 25.0, -3.0), (3.0, -0.4, 2.5))


def test_merge_transform_is_the_offset_between_the_two_frames() -> None:
    """A camera seen at T_wc in the first frame and at S⁻¹·T_wc in the second, matched to a
    first-map keyframe with the true relative pose: the merge transform is S (analytic)."""
    T_true_cur = _pose((0.0, 10.0, 0.0), (1.0, 0.0, 0.5))
    T_true_cand = _pose((0.0, 4.0, 1.0), (0.8, 0.1, 0.0))
    T_cur_cand = invert(T_true_cur) @ T_true_cand  # p_cur = T p_cand
    S = merge_transform(invert(S_TRUE) @ T_true_cur, T_true_cand, T_cur_cand)
    np.testing.assert_allclose(S, S_TRUE, atol=1e-12)


def _two_maps(
    rng: np.random.Generator, pyramid: Pyramid
) -> tuple[Map, Map, F64, dict[int, tuple[KeyFrame, F64, np.ndarray]]]:
    """A first map (keyframes 0-5, true frame) and a second (6-11, frame offset by S_TRUE)
    driving past the same points, each keyframe observing the true points it sees (0.3 px);
    descriptors belong to the points. Returns (first, second, points, {kf id: (keyframe, true
    T_wc, indices of its points)})."""
    pts = np.column_stack(
        [rng.uniform(-8, 10, 900), rng.uniform(-2, 2, 900), rng.uniform(4, 14, 900)]
    )
    desc = rng.integers(0, 256, (len(pts), 32), dtype=np.uint8)
    truth: dict[int, tuple[KeyFrame, F64, np.ndarray]] = {}
    maps = []
    for m, (first, frame_of) in enumerate(((0, np.eye(4)), (6, invert(S_TRUE)))):
        mp = Map(pyramid, map_id=m)
        ids = np.full(len(pts), -1, np.int64)
        for k in range(first, first + 6):
            # the second drive passes 0.12 m beside the first's keyframes
            T_true = _pose((0.0, 2.0 * (k % 6), 0.0), (0.35 * (k % 6) + 0.12 * m, 0.0, 0.0))
            kf, vis = observing_keyframe(k, frame_of @ T_true, T_true, pts, rng, 0.3)
            kf.descriptors = desc[vis].copy()
            mp.add_keyframe(kf)
            new = ids[vis] < 0
            if new.any():
                feat = np.flatnonzero(new)
                ids[vis[feat]] = mp.create_points(kf, feat, (frame_of @ np.c_[pts[vis[feat]],
                                                  np.ones(feat.size)].T).T[:, :3])
            old = np.flatnonzero(~new)
            mp.add_observations(kf, old, ids[vis[old]])
            mp.update_connections(k)
            truth[k] = (kf, T_true, vis)
        maps.append(mp)
    return maps[0], maps[1], pts, truth


def test_verification_between_two_constructed_maps_finds_the_true_offset() -> None:
    """Loop verification of a second-map keyframe against the first-map keyframe of the same
    place, then the merge transform: S within 2 cm / 0.2° of the constructed offset."""
    rng = np.random.default_rng(5)
    first, second, _, _ = _two_maps(rng, Pyramid.from_settings(Settings()))
    cur = loop_keyframe(CAM, second, second.keyframes[9])
    cand = loop_keyframe(CAM, first, first.keyframes[3])
    res = verify_loop(CAM, cur, cand)
    assert res.accepted, res.reason
    S = merge_transform(second.keyframes[9].T_wc, first.keyframes[3].T_wc, res.T_cur_cand)
    assert np.linalg.norm(S[:3, 3] - S_TRUE[:3, 3]) < 0.02
    dR = Rotation.from_matrix(S[:3, :3] @ S_TRUE[:3, :3].T).magnitude()
    assert np.degrees(dR) < 0.2


def test_merger_brings_the_active_map_into_the_old_frame_with_its_points_fused() -> None:
    """The real tracker as Atlas, the real loop closer's place index: feeding the second map's
    keyframes as they would arrive, the merger merges once the place recurs over three
    keyframes; then one map remains, every keyframe sits at its true pose in the first frame
    (<= 3 cm), its observed points at their true positions (median <= 3 cm; the 95th percentile
    <= 20 cm: 0.3 px at 14 m is ~0.4 m of depth), duplicated points are fused,
    the spanning tree is one tree, and the tracker's last pose moved with the map."""
    rng = np.random.default_rng(7)
    settings = Settings()
    pyramid = Pyramid.from_settings(settings)
    first, second, pts, truth = _two_maps(rng, pyramid)
    tracker = Tracker(settings, CAM, pyramid)
    tracker.map, tracker.maps = second, [first, second]
    last_T_wc = truth[11][1] @ _pose((0.0, 1.0, 0.0), (0.1, 0.0, 0.0))
    tracker.last_good_T_cw = invert(invert(S_TRUE) @ last_T_wc)
    closer = LoopCloser(CAM, params=LoopClosingParams(global_ba=GlobalBAParams(mode="off")))
    for kf in first.keyframes.values():
        closer.index.add(kf.id, closer.vocab.keyframe_bow(kf))
    from vslam.slam.backend.local_ba import bundle_adjust

    merger = MapMerger(
        CAM, closer, tracker, MapMergeParams(min_keyframes=3), pyramid.inv_level_sigma2,
        bundle_adjust,
    )
    n_points_before = first.n_points + second.n_points
    merged_at = None
    for k in sorted(second.keyframes):
        merger(second, second.keyframes[k])
        if merger.events:
            merged_at = k
            break
        closer(second, second.keyframes[k])
    assert merged_at is not None and merged_at >= 8  # three consecutive keyframes (6, 7, 8 first)
    assert tracker.maps == [second] and tracker.maps_merged == 1
    assert second.map_id == 0 and set(second.keyframes) == set(range(12))
    ev = merger.events[0]
    assert (ev.active_map, ev.into_map) == (1, 0)
    for k, (kf, T_true, vis) in truth.items():
        assert kf.map_id == 0
        assert np.linalg.norm(kf.T_wc[:3, 3] - T_true[:3, 3]) < 0.03, k
        has = kf.point_ids >= 0
        err = np.linalg.norm(second.pos[kf.point_ids[has]] - pts[vis[has]], axis=1)
        assert np.median(err) < 0.03 and np.percentile(err, 95) < 0.2, k  # far: depth noise
    assert ev.n_fused > 100
    assert second.n_points < n_points_before - 100
    # one tree: every keyframe reaches the first map's root
    for k in second.keyframes:
        seen = {k}
        while (p := second.parent_of(k)) is not None:
            assert p not in seen
            seen.add(p)
            k = p
        assert k == second.root == 0
    # the tracker's last pose moved by the merge transform, which is the true offset (<= 1 cm)
    moved = invert(tracker.last_good_T_cw)
    np.testing.assert_allclose(moved, ev.S @ invert(S_TRUE) @ last_T_wc, atol=1e-9)
    np.testing.assert_allclose(moved, last_T_wc, atol=0.01)


#: A 6 m rounded square driven 1.3 times at 1 m/s, 10 Hz, small images (loop closing's test
#: sequence); the blackout (3 s to 6.5 s) outlasts 30 lost frames: a second map starts.
SQUARE = "synthetic:square-loop?side=6&laps=1.3&speed=1.0&rate=10&width=376&height=240"
BLACKOUT = (3.0, 6.5)


def _track(uri: str) -> tuple[Slam, Trajectory]:
    """A deterministic run over ``uri``: the closed system and the sequence's exact truth."""
    with open_sequence(uri) as seq:
        slam = Slam(Settings(deterministic=True), seq.camera, seed=0)
        for f in seq:
            slam.track(f)
        gt = seq.ground_truth
    slam.close()
    assert gt is not None
    return slam, gt


def _first_revisit(gt: Trajectory, before: float, after: float) -> float:
    """Truth only: the first time after ``after`` the camera is back within 0.5 m and 15° of
    where it was before ``before`` (the first map's places)."""
    t = gt.timestamps
    old, new = t < before, t > after
    d = np.linalg.norm(gt.positions[new][:, None] - gt.positions[old][None], axis=2)
    fwd_new = gt.rotations[new].apply([0.0, 0.0, 1.0])
    fwd_old = gt.rotations[old].apply([0.0, 0.0, 1.0])
    same_way = fwd_new @ fwd_old.T > np.cos(np.radians(15.0))
    hit = ((d < 0.5) & same_way).any(axis=1)
    assert hit.any()
    return float(t[new][np.argmax(hit)])


@pytest.fixture(scope="module")
def clean_run() -> tuple[float, float]:
    """(keyframe, final-trajectory) APE of the square run without losing tracking."""
    clean, gt = _track(SQUARE)
    assert clean.maps_created == 1 and clean.maps_merged == 0
    return (ape(gt, clean.keyframe_trajectory(), align="se3").stats.rmse,
            ape(gt, clean.final_trajectory(), align="se3").stats.rmse)


@pytest.mark.slow
@pytest.mark.parametrize(("loss", "span", "factor"), [
    (f"blackout={BLACKOUT[0]}:{BLACKOUT[1]}", BLACKOUT, 2.0),
    # A quarter lap ahead, then 30 frames lost on ground the first lap never saw: the ~9 m
    # between the maps are not driven again within 1.3 laps, so the second map's drift is
    # never closed (measured 0.087 m, 2.19x; on the lemniscate, whose second lap closes it,
    # benchmarks/bench_atlas.py measured 0.63x).
    ("kidnap=3", (3.0, 3.0), 2.5),
])
def test_lost_run_merges_its_second_map_at_the_revisit_as_accurate_as_without(
    loss: str, span: tuple[float, float], factor: float, clean_run: tuple[float, float]
) -> None:
    """Black frames for 3.5 s, or a kidnap: a second map starts after them; when the square's
    start comes back into view the second map recognises the first's place and merges into it
    within 2 s of the first revisit (truth), the run ends with one map in the first map's
    frame, and the keyframe APE (SE(3) alignment, exact truth) is at most ``factor`` x the run
    without the loss (measured, blackout: 0.070 against 0.039 m). Every tracked frame is in that one
    frame: the final trajectory of all of them, with one alignment, within 3x the clean run's
    (blackout: 0.088 against 0.039 m)."""
    slam, gt = _track(f"{SQUARE}&{loss}")
    assert slam.maps_created == 2 and slam.maps_merged == 1 and slam.n_maps == 1
    (ev,) = slam.map_merger.events
    revisit = _first_revisit(gt, *span)
    assert abs(ev.timestamp - revisit) <= 2.0, (revisit, ev.timestamp)
    assert ev.into_map == 0 and slam.map.map_id == 0
    ape_kf = ape(gt, slam.keyframe_trajectory(), align="se3").stats.rmse
    ape_final = ape(gt, slam.final_trajectory(), align="se3").stats.rmse
    assert ape_kf <= factor * clean_run[0], (ape_kf, clean_run)
    # the frames tracked between the loss and the merge carry the unclosed gap's drift
    assert ape_final <= 3.0 * clean_run[1], (ape_final, clean_run)


def _true_view(gt: Trajectory, t: float) -> tuple[F64, F64]:
    """The true camera centre and viewing direction at time ``t`` (a frame's stamp)."""
    i = int(np.argmin(np.abs(gt.timestamps - t)))
    return gt.positions[i], gt.rotations[i].apply([0.0, 0.0, 1.0])


@pytest.mark.slow
def test_repetitive_world_merges_and_closes_only_at_true_revisits() -> None:
    """The repetitive preset (objects share textures) with the same blackout: whatever merges
    or loops happen, each joins two keyframes that truly see the same place (camera centres
    within 3 m, viewing directions within 30°), never two lookalike places; the run ends with
    one map, and its keyframes fit the truth with one SE(3) alignment to 0.25 m RMSE (a merge
    with a lookalike would put the second map's keyframes metres off)."""
    t0, t1 = BLACKOUT
    slam, gt = _track(f"{SQUARE}&preset=repetitive&blackout={t0}:{t1}")
    assert slam.maps_created == 2
    kf_time = {k.id: k.timestamp for k in slam.keyframes_all}
    pairs = [(e.current_kf, e.merge_kf) for e in slam.map_merger.events]
    assert slam.loop_closer is not None
    pairs += [(e.current_kf, e.loop_kf) for e in slam.loop_closer.events]
    for a, b in pairs:
        (ca, fa), (cb, fb) = _true_view(gt, kf_time[a]), _true_view(gt, kf_time[b])
        assert np.linalg.norm(ca - cb) < 3.0 and fa @ fb > np.cos(np.radians(30.0)), (a, b)
    assert slam.maps_merged == 1 and slam.n_maps == 1
    assert ape(gt, slam.keyframe_trajectory(), align="se3").stats.rmse < 0.25


def _chain_graph(window: list[int]) -> tuple[object, np.ndarray]:
    """A 5-keyframe chain 1 m apart along x (spanning-tree edges only) as the merge's rest
    graph, with ``window`` the welded keyframes held; their ``T_wc`` and the graph."""
    from vslam.slam.backend.pose_graph import EDGE_TREE
    from vslam.slam.places.map_merge import _RestGraph

    wc = np.tile(np.eye(4), (5, 1, 1))
    wc[:, 0, 3] = np.arange(5.0)
    ids = np.arange(5, dtype=np.int64)
    graph = _RestGraph(ids, wc, ids[:-1], ids[1:], np.full(4, EDGE_TREE, np.int64),
                       5 - len(window))
    return graph, wc


def test_rest_of_the_active_map_spreads_the_welded_correction_between_held_keyframes() -> None:
    """Held at both ends (the window's BA moved keyframe 4 by 0.4 m sideways, keyframe 0 not
    at all), the essential graph spreads the correction along the chain, about 0.1 m a
    keyframe (not exactly: each edge's residual is in its first keyframe's frame and the poses
    may turn slightly); held at one end only, the rest follows rigidly (what the spanning tree
    alone gives). Following keyframe 0 or 4 rigidly would move the rest by 0 or 0.4 m."""
    graph, wc = _chain_graph([0, 4])
    moved = wc[[0, 4]].copy()
    moved[1, 1, 3] += 0.4
    rest = graph.solve(np.array([0, 4]), invert(moved))
    y = {k: invert(T)[1, 3] for k, T in rest.items()}
    assert sorted(rest) == [1, 2, 3]
    assert 0.0 < y[1] < y[2] < y[3] < 0.4
    for k in (1, 2, 3):
        assert y[k] == pytest.approx(0.1 * k, abs=0.02), y
    graph, wc = _chain_graph([4])
    moved = wc[[4]].copy()
    moved[0, 1, 3] += 0.4
    rest = graph.solve(np.array([4]), invert(moved))
    for k, T in rest.items():
        np.testing.assert_allclose(invert(T)[:3, 3], [k, 0.4, 0.0], atol=1e-6)
