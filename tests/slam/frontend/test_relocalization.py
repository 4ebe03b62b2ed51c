"""Relocalisation pieces on a hand-built map: brute-force candidates ranked by the number of
the frame's matched points each keyframe observes (counts set by construction), the choice
between the place index and brute force, and the EPnP RANSAC hypothesis against a keyframe
recovering the frame's known pose with the wrong-position matches left out.

(``test_tracking.py`` and ``test_blank_frames.py`` only count relocalisations of whole runs.)"""

from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from tests.support.slam_keyframes import CAM
from vslam.slam.backend.keyframe_db import KeyframeDatabase
from vslam.slam.backend.map import KeyFrame, Map
from vslam.slam.frontend.frame import Frame, Pyramid
from vslam.slam.frontend.relocalization import (
    brute_force_candidates,
    pnp_hypothesis,
    relocalization_candidates,
)
from vslam.slam.places.vocabulary import Vocabulary
from vslam.slam.settings import Settings

F64 = NDArray[np.float64]
N_POINTS = 300
#: Matched points (the frame carries their descriptors): ids 0..99; the rest are never seen.
MATCHED = np.arange(100)
#: Keyframe k observes the first COUNTS[k] matched points and 100 − COUNTS[k] unmatched ones
#: (every keyframe observes 100 points: only the matched ones may rank them).
COUNTS = [20, 60, 35, 80, 50, 10, 70]


def flip_bits(desc: NDArray[np.uint8], n: int, rng: np.random.Generator) -> NDArray[np.uint8]:
    bits = np.unpackbits(desc, axis=1)
    cols = np.argsort(rng.random(bits.shape), axis=1)[:, :n]
    np.put_along_axis(bits, cols, 1 - np.take_along_axis(bits, cols, axis=1), axis=1)
    return np.packbits(bits, axis=1)


def world(seed: int = 0) -> tuple[F64, NDArray[np.uint8]]:
    rng = np.random.default_rng(seed)
    pts = np.column_stack([rng.uniform(-5, 5, N_POINTS), rng.uniform(-2, 2, N_POINTS),
                           rng.uniform(5, 15, N_POINTS)])
    return pts, rng.integers(0, 256, (N_POINTS, 32), dtype=np.uint8)


def keyframe(kf_id: int, desc: NDArray[np.uint8]) -> KeyFrame:
    n = len(desc)
    return KeyFrame(
        id=kf_id, frame_index=kf_id, timestamp=float(kf_id), T_cw=np.eye(4),
        xy=np.zeros((n, 2)), octave=np.zeros(n, np.int32), angle=np.zeros(n, np.float32),
        descriptors=desc.copy(), u_right=np.full(n, -1.0), depth=np.full(n, -1.0),
        point_ids=np.full(n, -1, np.int64),
    )


def build_map(pts: F64, desc: NDArray[np.uint8], observed: list[NDArray[np.int64]]) -> Map:
    """Keyframe k observes world points ``observed[k]`` (feature j = point observed[k][j]);
    map point id = world point index (points are created in index order first)."""
    mp = Map(Pyramid.from_settings(Settings()))
    holder = keyframe(100, desc)  # creates every point, then leaves the map
    mp.add_keyframe(holder)
    assert (mp.create_points(holder, np.arange(N_POINTS), pts) == np.arange(N_POINTS)).all()
    for k, ids in enumerate(observed):
        kf = keyframe(k, desc[ids])
        mp.add_keyframe(kf)
        mp.add_observations(kf, np.arange(len(ids)), ids)
    mp.erase_observations(np.flatnonzero(mp.obs_kf[: mp.n_obs_rows] == 100))
    del mp.keyframes[100]
    return mp


def frame(xy: F64, desc: NDArray[np.uint8]) -> Frame:
    n = len(desc)
    return Frame(timestamp=0.0, index=0, xy=xy, octave=np.zeros(n, np.int32),
                 angle=np.zeros(n, np.float32), descriptors=desc, u_right=np.full(n, -1.0),
                 depth=np.full(n, -1.0))


def ranked_scene() -> tuple[Map, Frame, list[NDArray[np.int64]]]:
    pts, desc = world()
    unmatched = np.arange(100, N_POINTS)
    rng = np.random.default_rng(1)
    observed = [np.concatenate([MATCHED[:c], rng.choice(unmatched, 100 - c, replace=False)])
                for c in COUNTS]
    mp = build_map(pts, desc, observed)
    clutter = np.random.default_rng(2).integers(0, 256, (80, 32), dtype=np.uint8)
    # clutter: only descriptors over TH_HIGH = 100 bits from every map descriptor (no match)
    near = np.unpackbits(clutter[:, None] ^ desc[None], axis=2).sum(2).min(1)
    clutter = clutter[near > 100]
    assert len(clutter) > 30
    fdesc = np.vstack([desc[MATCHED], clutter])
    return mp, frame(np.zeros((len(fdesc), 2)), fdesc), observed


def test_brute_force_candidates_rank_by_matched_points_observed() -> None:
    """Counts 20, 60, 35, 80, 50, 10, 70 of matched points (each keyframe sees 100 points):
    the five best are 3, 6, 1, 4, 2 in that order."""
    mp, f, observed = ranked_scene()
    # the map is what it was built to be: the observed points live, the holder gone
    np.testing.assert_array_equal(mp.point_ids(), np.unique(np.concatenate(observed)))
    assert sorted(mp.keyframes) == list(range(7))
    assert brute_force_candidates(mp, f) == [3, 6, 1, 4, 2]


def test_brute_force_needs_fifteen_matches_and_fifteen_points() -> None:
    """Only 14 of the frame's descriptors match (ORB-SLAM's 15 minimum): no candidates; a map
    of 14 live points: none either."""
    mp, f, _ = ranked_scene()
    few = frame(np.zeros((14, 2)), f.descriptors[:14])
    assert brute_force_candidates(mp, few) == []
    assert brute_force_candidates(mp, frame(np.zeros((15, 2)), f.descriptors[:15])) != []
    pts, desc = world()
    small = build_map(pts, desc, [np.arange(14)])
    small.erase_points(np.arange(14, N_POINTS))
    assert small.n_points == 14
    assert brute_force_candidates(small, f) == []


@pytest.fixture(scope="module")
def vocab() -> Vocabulary:
    return Vocabulary.default()


def test_candidates_from_the_place_index_or_brute_force(vocab: Vocabulary) -> None:
    """No database, or an empty one: brute force. A database indexing this map's keyframes:
    the place index, with the keyframe whose descriptors the frame repeats first. A database
    holding only another map's keyframes: brute force again."""
    mp, f, _ = ranked_scene()
    want = ([3, 6, 1, 4, 2], "brute_force")
    assert relocalization_candidates(mp, None, f) == want
    db = KeyframeDatabase(vocab)
    assert relocalization_candidates(mp, db, f) == want
    for kf in mp.keyframes.values():
        db.add(kf)
    f4 = frame(np.zeros((100, 2)), mp.keyframes[4].descriptors)
    cands, how = relocalization_candidates(mp, db, f4)
    assert how == "place_index" and cands[0] == 4
    other = KeyframeDatabase(vocab)
    for kid in (1, 3):
        kf = mp.keyframes[kid]
        other.add(keyframe(200 + kid, kf.descriptors))  # ids not in mp
    assert relocalization_candidates(mp, other, f)[1] == "brute_force"


def pnp_scene(seed: int) -> tuple[Map, KeyFrame, Frame, F64, NDArray[np.int64], NDArray]:
    """A keyframe observing 150 points; a frame at a known pose seeing them with 0.3 px noise
    and 5 flipped descriptor bits, 30 of them at wrong image positions, plus 40 clutter
    features. Returns (map, keyframe, frame, true T_cw, point of each frame feature (-1 for
    clutter), mask of the wrong-position features)."""
    pts, desc = world(seed)
    rng = np.random.default_rng(seed + 10)
    seen = rng.choice(N_POINTS, 150, replace=False)
    mp = build_map(pts, desc, [seen])
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", [1.0, -4.0, 2.0], degrees=True).as_matrix()
    T[:3, 3] = [0.3, -0.05, 0.4]
    pc = pts[seen] @ T[:3, :3].T + T[:3, 3]
    xy = CAM.project(pc)[:, :2] + rng.normal(0.0, 0.3, (150, 2))
    wrong = np.zeros(150, bool)
    wrong[rng.choice(150, 30, replace=False)] = True
    xy[wrong] = rng.uniform([0, 0], [CAM.width, CAM.height], (30, 2))
    fdesc = np.vstack([flip_bits(desc[seen], 5, rng),
                       rng.integers(0, 256, (40, 32), dtype=np.uint8)])
    fxy = np.vstack([xy, rng.uniform([0, 0], [CAM.width, CAM.height], (40, 2))])
    order = rng.permutation(190)
    truth_pid = np.concatenate([seen, np.full(40, -1)])[order]
    wrong_f = np.concatenate([wrong, np.zeros(40, bool)])[order]
    return mp, mp.keyframes[0], frame(fxy[order], fdesc[order]), T, truth_pid, wrong_f


def test_pnp_hypothesis_recovers_the_frame_pose_without_the_wrong_matches() -> None:
    """The EPnP RANSAC pose is the true one (1 cm, 0.2°), every inlier feature is matched to
    its own point and is not one of the wrong-position features, the reported positions are
    the map's, and n_matches counts the ratio-test matches (all 150 true pairs, no
    clutter)."""
    mp, kf, f, T, truth_pid, wrong = pnp_scene(3)
    hyp = pnp_hypothesis(mp, CAM, f, kf)
    assert hyp is not None
    np.testing.assert_allclose(hyp.T_cw[:3, 3], T[:3, 3], atol=0.01)
    ang = Rotation.from_matrix(hyp.T_cw[:3, :3].T @ T[:3, :3]).magnitude()
    assert np.degrees(ang) < 0.2
    np.testing.assert_array_equal(hyp.T_cw[3], [0, 0, 0, 1])
    assert hyp.n_matches == 150
    np.testing.assert_array_equal(hyp.point_ids, truth_pid[hyp.feat])
    assert not wrong[hyp.feat].any()
    assert len(hyp.feat) >= 110  # nearly all 120 right-position matches
    np.testing.assert_array_equal(hyp.point_xyz, mp.pos[hyp.point_ids])


def test_pnp_hypothesis_none_without_enough_live_points_or_matches() -> None:
    """A keyframe left with 14 live points, or a frame of unrelated descriptors: None."""
    mp, kf, f, _, _, _ = pnp_scene(4)
    unrelated = frame(f.xy, np.random.default_rng(9).integers(0, 256, f.descriptors.shape,
                                                               dtype=np.uint8))
    assert pnp_hypothesis(mp, CAM, unrelated, kf) is None
    live = kf.point_ids[kf.point_ids >= 0]
    mp.erase_points(live[14:])
    assert (kf.point_ids >= 0).sum() == 14
    assert pnp_hypothesis(mp, CAM, f, kf) is None
