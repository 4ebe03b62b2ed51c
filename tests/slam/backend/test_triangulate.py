"""vslam.slam.backend.triangulate: new map points from two keyframes with known poses.

Truth: known 3-D points projected exactly into two known cameras (each point's descriptor the
same in both views, the second keyframe's features shuffled) must come back at their true
positions, paired feature to feature; with pixel noise the points must equal OpenCV's linear
triangulation (``cv2.triangulatePoints``) of the returned pixel pairs. Each of ORB-SLAM's
CreateNewMapPoints rejections is exercised on its own: a baseline shorter than the rig's,
features off their epipolar lines, descriptors too far apart, scale-inconsistent octaves, and
features that already have a point. The epipolar band and ratio test against OpenCV's masked
2-NN matcher are in tests/slam/backend/test_local_mapping.py.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tests.support.slam_keyframes import CAM
from vslam.slam.backend.map import KeyFrame, Map
from vslam.slam.backend.triangulate import commit_pair, triangulate_new_points, triangulate_pair
from vslam.slam.frontend.frame import Pyramid
from vslam.slam.geometry import invert
from vslam.slam.settings import Settings

PYR = Pyramid.from_settings(Settings())
rng0 = np.random.default_rng(0)
#: World points 5–12 m in front of the first camera.
POINTS = rng0.uniform([-4, -2.5, 5], [4, 2.5, 12], (120, 3))
DESC = rng0.integers(0, 256, (len(POINTS), 32), dtype=np.uint8)


def _pose(t: list[float], yaw: float = 0.0) -> np.ndarray:
    """Camera-to-world pose T_wc: a rotation about the camera's y axis and a translation."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("y", yaw).as_matrix()
    T[:3, 3] = t
    return T


T1 = _pose([0.0, 0.0, 0.0])
T2 = _pose([1.0, 0.05, 0.3], yaw=0.04)


def _visible(T_wc: np.ndarray) -> np.ndarray:
    """Mask of the points in front of the camera and inside its image."""
    pc = (POINTS - T_wc[:3, 3]) @ T_wc[:3, :3]
    uv = CAM.project(pc)
    return (pc[:, 2] > 0.5) & (uv[:, 0] > 1) & (uv[:, 0] < CAM.width - 1) & (uv[:, 1] > 1) & (
        uv[:, 1] < CAM.height - 1)


SEEN = np.flatnonzero(_visible(T1) & _visible(T2))


def _keyframe(kf_id: int, T_wc: np.ndarray, pts: np.ndarray, *, stereo: bool = False,
              noise: float = 0.0, octave: int = 0, seed: int = 1) -> KeyFrame:
    """A keyframe observing points ``pts`` (indices into POINTS), features in that order."""
    rng = np.random.default_rng(seed)
    pc = (POINTS[pts] - T_wc[:3, 3]) @ T_wc[:3, :3]
    uvr = CAM.project(pc)
    n = len(pts)
    xy = uvr[:, :2] + rng.normal(0.0, noise, (n, 2)) if noise else uvr[:, :2].copy()
    return KeyFrame(
        id=kf_id, frame_index=kf_id, timestamp=float(kf_id), T_cw=invert(T_wc), xy=xy,
        octave=np.full(n, octave, np.int32), angle=np.zeros(n, np.float32),
        descriptors=DESC[pts].copy(),
        u_right=uvr[:, 2].copy() if stereo else np.full(n, -1.0),
        depth=pc[:, 2].copy() if stereo else np.full(n, -1.0),
        point_ids=np.full(n, -1, np.int64),
    )


def _pair(second: np.ndarray = T2, **kw: object) -> tuple[KeyFrame, KeyFrame, np.ndarray]:
    """(kf at T1 in SEEN order, kf2 at ``second`` with the SEEN points shuffled, kf2's point
    order)."""
    order = np.random.default_rng(2).permutation(SEEN)
    kw2 = {k: v for k, v in kw.items() if k != "octave2"}
    kf = _keyframe(1, T1, SEEN, **kw2)  # type: ignore[arg-type]
    kw2["octave"] = kw.get("octave2", kw.get("octave", 0))
    kf2 = _keyframe(2, second, order, seed=3, **kw2)  # type: ignore[arg-type]
    return kf, kf2, order


def test_exact_projections_triangulate_back_exactly() -> None:
    """Every point seen by both cameras comes back at its true position, each feature of kf
    paired with the feature of kf2 that sees the same point."""
    assert SEEN.size > 80
    kf, kf2, order = _pair()
    f1, f2, X = triangulate_pair(PYR, kf, kf2, CAM)
    assert f1.size == SEEN.size  # none lost
    np.testing.assert_array_equal(SEEN[f1], order[f2])  # the same point in both views
    np.testing.assert_allclose(X, POINTS[SEEN[f1]], atol=1e-8)


def test_stereo_keyframes_triangulate_back_exactly() -> None:
    """A 0.4 m move, sideways and forward, exact stereo depths: where the stereo baseline gives more
    parallax than the motion (kf's depth is then used) and elsewhere, the points come back
    at their true positions."""
    forward = _pose([0.35, 0.0, 0.2])
    rays1 = POINTS[SEEN] - T1[:3, 3]
    rays2 = POINTS[SEEN] - forward[:3, 3]
    motion = np.arccos(np.einsum("ij,ij->i", rays1, rays2) / np.linalg.norm(rays1, axis=1)
                       / np.linalg.norm(rays2, axis=1))
    stereo = 2 * np.arctan2(CAM.baseline / 2, POINTS[SEEN, 2])
    assert 10 < np.count_nonzero(stereo > motion) < SEEN.size - 10  # both cases occur
    kf, kf2, order = _pair(forward, stereo=True)
    f1, f2, X = triangulate_pair(PYR, kf, kf2, CAM)
    assert f1.size == SEEN.size
    np.testing.assert_array_equal(SEEN[f1], order[f2])
    np.testing.assert_allclose(X, POINTS[SEEN[f1]], atol=1e-8)


def test_noisy_pixels_equal_opencv_linear_triangulation() -> None:
    """With 0.5 px noise the points are OpenCV's DLT triangulation of the same pixel pairs,
    and within a few centimetres of the truth."""
    kf, kf2, _ = _pair(noise=0.5)
    f1, f2, X = triangulate_pair(PYR, kf, kf2, CAM)
    assert f1.size > 0.9 * SEEN.size  # a few may fail the χ² bound
    P1, P2 = CAM.K @ kf.T_cw[:3], CAM.K @ kf2.T_cw[:3]
    Xh = cv2.triangulatePoints(P1, P2, kf.xy[f1].T.copy(), kf2.xy[f2].T.copy())
    np.testing.assert_allclose(X, (Xh[:3] / Xh[3]).T, rtol=1e-7, atol=1e-7)
    # first-order depth error of a two-view point: σ_z ≈ z²·σ_d / (f·b), with disparity noise
    # σ_d = √2·0.5 px, f = 450 px, b = 1.04 m (about 0.07 m at 8 m, 0.22 m at 12 m)
    z = POINTS[SEEN[f1], 2]
    sigma = z**2 * np.sqrt(2) * 0.5 / (CAM.fx * np.linalg.norm(T2[:3, 3]))
    err = np.linalg.norm(X - POINTS[SEEN[f1]], axis=1)
    assert np.all(err < 4 * sigma) and np.median(err / sigma) < 1.5


def test_a_baseline_shorter_than_the_rigs_creates_nothing() -> None:
    """Keyframes 0.2 m apart (< the 0.32 m stereo baseline): no points, however good."""
    kf = _keyframe(1, T1, SEEN)
    kf2 = _keyframe(2, _pose([0.2, 0.0, 0.0]), SEEN)
    f1, f2, X = triangulate_pair(PYR, kf, kf2, CAM)
    assert f1.size == f2.size == 0 and X.shape == (0, 3)


def test_features_off_their_epipolar_lines_are_not_paired() -> None:
    """kf2's features moved 12 px off their epipolar lines (the band is √(3.84·σ²) ≈ 2 px at
    octave 0): nothing is matched; moved 12 px along the lines instead, they are matched."""
    kf, kf2, order = _pair()
    # epipolar line of each kf feature in image 2, from the fundamental matrix built here by
    # hand: F = K⁻ᵀ [t]ₓ R K⁻¹ with (R, t) = T_21 (camera 1 to camera 2)
    T21 = kf2.T_cw @ np.linalg.inv(kf.T_cw)
    R, t = T21[:3, :3], T21[:3, 3]
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    Kinv = np.linalg.inv(CAM.K)
    F = Kinv.T @ tx @ R @ Kinv  # x2ᵀ F x1 = 0
    pos = {p: i for i, p in enumerate(SEEN)}
    x1 = np.column_stack([kf.xy[[pos[p] for p in order]], np.ones(order.size)])
    lines = x1 @ F.T  # l2 = F x1, one per kf2 feature
    normal = lines[:, :2] / np.linalg.norm(lines[:, :2], axis=1, keepdims=True)
    assert np.abs(np.einsum("ij,ij->i", lines, np.column_stack(
        [kf2.xy, np.ones(order.size)]))).max() < 1e-6  # the premise: exact features on them
    off = _keyframe(2, T2, order, seed=3)
    off.xy = kf2.xy + 12.0 * normal
    assert triangulate_pair(PYR, kf, off, CAM)[0].size == 0
    along = _keyframe(2, T2, order, seed=3)
    along.xy = kf2.xy + 12.0 * normal[:, ::-1] * [1.0, -1.0]
    # along the line they still pair (the points then triangulate elsewhere, so the χ² and
    # scale checks may drop some): the epipolar test alone does not reject them
    from vslam.slam.backend.triangulate import _epipolar_matches

    g1, g2 = _epipolar_matches(PYR, kf, along, CAM)
    assert g1.size > 0.9 * SEEN.size
    np.testing.assert_array_equal(SEEN[g1], order[g2])


def test_descriptors_beyond_th_low_are_not_paired() -> None:
    """kf2's descriptors each differ from kf's in 60 bits (> TH_LOW = 50): no points."""
    kf, kf2, _ = _pair()
    flip = np.zeros(256, np.uint8)
    flip[:60] = 1
    mask = np.packbits(flip)
    kf2.descriptors = kf2.descriptors ^ mask
    assert triangulate_pair(PYR, kf, kf2, CAM)[0].size == 0
    flip[:] = 0
    flip[:40] = 1  # 40 bits (≤ TH_LOW, and far below the 0.6 ratio to other points): kept
    kf2.descriptors = _pair()[1].descriptors ^ np.packbits(flip)
    assert triangulate_pair(PYR, kf, kf2, CAM)[0].size == SEEN.size


@pytest.mark.parametrize(("octave", "octave2", "kept"), [(0, 0, True), (2, 2, True),
                                                         (0, 4, False), (4, 0, False)])
def test_octaves_must_agree_with_the_distances(octave: int, octave2: int, kept: bool) -> None:
    """Seen from about the same distance, the octaves' scale ratio 1.2^(o1 − o2) must be within
    1.5× the distance ratio (≈ 1 here): equal octaves pass, four levels apart (2.07×) fail."""
    kf, kf2, _ = _pair(octave=octave, octave2=octave2)
    n = triangulate_pair(PYR, kf, kf2, CAM)[0].size
    assert (n == SEEN.size) if kept else (n == 0)


def test_features_with_points_are_left_alone() -> None:
    """Features of kf that already observe a map point are not triangulated again."""
    kf, kf2, _ = _pair()
    kf.point_ids[:30] = 7
    f1, _, _ = triangulate_pair(PYR, kf, kf2, CAM)
    assert f1.size == SEEN.size - 30 and f1.min() >= 30


def _map_with_pair() -> tuple[Map, KeyFrame, KeyFrame, np.ndarray]:
    """A map holding the two keyframes, covisible (as local mapping would have connected them
    through earlier shared points)."""
    kf, kf2, order = _pair()
    mp = Map(PYR, capacity=16)
    mp.add_keyframe(kf)
    mp.add_keyframe(kf2)
    mp.covis[1][2] = mp.covis[2][1] = 40
    return mp, kf, kf2, order


def test_commit_creates_points_observed_by_both_keyframes() -> None:
    """commit_pair creates one point per pair at the triangulated position, observed by the
    pair's features; a pair whose feature was taken meanwhile is skipped."""
    mp, kf, kf2, _ = _map_with_pair()
    f1, f2, X = triangulate_pair(PYR, kf, kf2, CAM)
    kf2.point_ids[f2[:5]] = 99  # matched by something else in the meantime
    n = commit_pair(mp, kf, kf2, f1, f2, X)
    assert n == f1.size - 5 == mp.n_points
    ids = kf.point_ids[f1[5:]]
    np.testing.assert_array_equal(ids, kf2.point_ids[f2[5:]])
    np.testing.assert_allclose(mp.pos[ids], POINTS[SEEN[f1[5:]]], atol=1e-8)
    assert (kf.point_ids[f1[:5]] == -1).all()
    kfs, pts = mp.observations(ids)
    assert sorted(kfs.tolist()) == sorted([1, 2] * ids.size) and set(pts.tolist()) == set(
        ids.tolist())
    # a culled keyframe takes part in nothing
    kf2.bad = True
    assert commit_pair(mp, kf, kf2, f1, f2, X) == 0


def test_new_points_from_the_covisible_neighbours() -> None:
    """triangulate_new_points over kf's covisible keyframes creates every point at its true
    place; an explicit neighbour list naming an unknown keyframe creates nothing more."""
    mp, kf, _, _ = _map_with_pair()
    n = triangulate_new_points(mp, kf, CAM)
    assert n == SEEN.size == mp.n_points
    ids = mp.point_ids()
    feat = np.array([np.flatnonzero(kf.point_ids == i)[0] for i in ids])
    np.testing.assert_allclose(mp.pos[ids], POINTS[SEEN[feat]], atol=1e-8)
    assert triangulate_new_points(mp, kf, CAM, neighbours=[2, 42]) == 0  # all features used
    mp2, kf_b, _, _ = _map_with_pair()
    assert triangulate_new_points(mp2, kf_b, CAM, neighbours=[42]) == 0
    assert triangulate_new_points(mp2, kf_b, CAM, n_neighbours=0) == 0
