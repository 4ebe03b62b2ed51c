"""Loop verification: SE(3) RANSAC, a true revisit accepted, repeated texture elsewhere rejected."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from vslam.camera import StereoCamera
from vslam.slam.backend.local_ba import invert_poses
from vslam.slam.places.loop_verify import (
    LoopConsistency,
    LoopKeyframe,
    LoopVerifyError,
    estimate_se3_ransac,
    match_descriptors,
    umeyama_se3,
    verify_loop,
)

CAM = StereoCamera(fx=450.0, fy=450.0, cx=376.0, cy=240.0, baseline=0.32, width=752, height=480)


def random_se3(rng: np.random.Generator, deg: float = 30.0, m: float = 2.0) -> NDArray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rng.normal(size=3) * np.radians(deg) / 1.7).as_matrix()
    T[:3, 3] = rng.uniform(-m, m, 3)
    return T


def pose(x: float, yaw_deg: float) -> NDArray:
    """Camera pose T_wc at (x, 0, 0) looking along +z, yawed about the camera's y axis."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("y", yaw_deg, degrees=True).as_matrix()
    T[0, 3] = x
    return T


def flip_bits(desc: NDArray[np.uint8], n_bits: int, rng: np.random.Generator) -> NDArray:
    """Flip n_bits random bits of every descriptor (viewpoint/noise change of ORB)."""
    bits = np.unpackbits(desc, axis=1)
    cols = np.argsort(rng.random(bits.shape), axis=1)[:, :n_bits]
    np.put_along_axis(bits, cols, 1 - np.take_along_axis(bits, cols, axis=1), axis=1)
    return np.packbits(bits, axis=1)


def view(
    T_wc: NDArray, pts_w: NDArray, desc: NDArray, rng: np.random.Generator, n_clutter: int = 100
) -> LoopKeyframe:
    """A stereo keyframe seeing the points: noisy keypoints, noisy stereo depth, clutter."""
    pc = (pts_w - T_wc[:3, 3]) @ T_wc[:3, :3]
    uvr = CAM.project(pc)
    vis = (pc[:, 2] > 0.5) & (uvr[:, 0] >= 0) & (uvr[:, 0] < CAM.width)
    vis &= (uvr[:, 1] >= 0) & (uvr[:, 1] < CAM.height)
    uvr = uvr[vis] + rng.normal(0.0, 0.5, (vis.sum(), 3))
    depth = CAM.bf / (uvr[:, 0] - uvr[:, 2])
    pts_c = CAM.backproject(uvr[:, :2], depth)
    d = flip_bits(desc[vis], 6, rng)
    # Clutter: keypoints without a 3-D point and with unrelated descriptors.
    cl_uv = rng.uniform([0, 0], [CAM.width, CAM.height], (n_clutter, 2))
    cl_d = rng.integers(0, 256, (n_clutter, 32), dtype=np.uint8)
    uv = np.vstack([uvr[:, :2], cl_uv])
    order = rng.permutation(len(uv))
    return LoopKeyframe(
        uv=uv[order],
        octave=rng.integers(0, 3, len(uv))[order],
        descriptors=np.vstack([d, cl_d])[order],
        points_c=np.vstack([pts_c, np.full((n_clutter, 3), np.nan)])[order],
    )


def world(rng: np.random.Generator, n: int = 500) -> NDArray:
    return np.column_stack([rng.uniform(-8, 8, n), rng.uniform(-3, 3, n), rng.uniform(4, 16, n)])


def test_umeyama_recovers_exact_transform() -> None:
    rng = np.random.default_rng(0)
    T = random_se3(rng)
    b = rng.normal(size=(20, 3)) * 3
    a = b @ T[:3, :3].T + T[:3, 3]
    np.testing.assert_allclose(umeyama_se3(a, b), T, atol=1e-10)


def test_ransac_recovers_transform_with_40_percent_outliers() -> None:
    rng = np.random.default_rng(1)
    T = random_se3(rng)
    b = world(rng, 200)
    a = b @ T[:3, :3].T + T[:3, 3] + rng.normal(0.0, 0.01, (200, 3))
    bad = rng.random(200) < 0.4
    a[bad] = world(rng, int(bad.sum()))
    res = estimate_se3_ransac(a, b, iterations=200, inlier_threshold_m=0.05, seed=3)
    assert res.success
    assert res.inliers[~bad].mean() > 0.95
    assert not res.inliers[bad].any()
    np.testing.assert_allclose(res.T_ab[:3, 3], T[:3, 3], atol=0.02)
    assert Rotation.from_matrix(res.T_ab[:3, :3].T @ T[:3, :3]).magnitude() < np.radians(0.2)


def test_ransac_fails_on_unrelated_points() -> None:
    rng = np.random.default_rng(2)
    res = estimate_se3_ransac(world(rng, 100), world(rng, 100), inlier_threshold_m=0.05)
    assert not res.success
    assert res.n_inliers < 15


def test_true_revisit_is_accepted_with_correct_transform() -> None:
    rng = np.random.default_rng(4)
    pts, desc = world(rng), rng.integers(0, 256, (500, 32), dtype=np.uint8)
    T_cur, T_cand = pose(0.0, 0.0), pose(0.6, 8.0)
    cur, cand = view(T_cur, pts, desc, rng), view(T_cand, pts, desc, rng)
    out = verify_loop(CAM, cur, cand, seed=1)
    assert out.accepted, out.reason
    assert out.n_guided_inliers >= 40 and out.found_ratio > 0.5 and out.coverage > 0.8
    truth = invert_poses(T_cur[None])[0] @ T_cand  # p_cur = T_cw(cur) T_wc(cand) p_cand
    np.testing.assert_allclose(out.T_cur_cand[:3, 3], truth[:3, 3], atol=0.05)
    ang = Rotation.from_matrix(out.T_cur_cand[:3, :3].T @ truth[:3, :3]).magnitude()
    assert np.degrees(ang) < 0.5


def aliased_pair(rng: np.random.Generator, n_patch: int) -> tuple[LoopKeyframe, LoopKeyframe]:
    """Current view of place A; candidate view of place B with a texture that repeats A's.

    B holds a rigid copy of a planar poster of A (``n_patch`` points; the same poster hung
    elsewhere); 15 % of B's other points also carry A's descriptors (similar texture at
    unrelated positions), the rest are unrelated.
    """
    pts_a, desc_a = world(rng), rng.integers(0, 256, (500, 32), dtype=np.uint8)
    pts_b = world(rng)
    desc_b = rng.integers(0, 256, (500, 32), dtype=np.uint8)
    similar = rng.random(500) < 0.15
    desc_b[similar] = desc_a[similar]
    # The poster: a planar 2.5 m x 1.5 m board 8 m ahead in A carrying n_patch of A's points.
    patch = np.arange(n_patch)
    pts_a[patch] = np.column_stack(
        [rng.uniform(0.5, 3.0, n_patch), rng.uniform(-0.75, 0.75, n_patch), np.full(n_patch, 8.0)]
    )
    move = random_se3(rng, deg=20.0, m=1.0)
    pts_b[patch] = pts_a[patch] @ move[:3, :3].T + move[:3, 3]
    desc_b[patch] = desc_a[patch]
    T = pose(0.0, 0.0)
    return view(T, pts_a, desc_a, rng), view(T, pts_b, desc_b, rng)


@pytest.mark.parametrize("n_patch", [30, 70])
def test_repeated_texture_at_another_place_is_rejected(n_patch: int) -> None:
    rng = np.random.default_rng(10 + n_patch)
    cur, cand = aliased_pair(rng, n_patch)
    out = verify_loop(CAM, cur, cand, seed=2)
    # Appearance alone would accept it: the texture gives enough descriptor matches, and the
    # repeated patch is rigid, so RANSAC passes its bar too.
    assert out.n_matches >= 20
    assert out.n_ransac_inliers >= 15
    assert not out.accepted
    if n_patch < 40:
        assert "guided inliers" in out.reason
    else:  # enough guided inliers: the visibility check is what stops it
        assert out.n_guided_inliers >= 40
        assert "repeated texture" in out.reason
        assert out.coverage < 0.5


def test_tiled_texture_gives_ambiguous_matches_and_is_rejected() -> None:
    rng = np.random.default_rng(7)
    patterns = rng.integers(0, 256, (12, 32), dtype=np.uint8)
    desc = patterns[rng.integers(0, 12, 500)]  # a wall of 12 repeated tiles
    cur = view(pose(0.0, 0.0), world(rng), desc, rng)
    cand = view(pose(0.0, 0.0), world(rng), desc, rng)
    out = verify_loop(CAM, cur, cand)
    assert not out.accepted


def test_too_few_matches_reason() -> None:
    rng = np.random.default_rng(8)
    pts, desc = world(rng, 15), rng.integers(0, 256, (15, 32), dtype=np.uint8)
    cur = view(pose(0, 0), pts, desc, rng)
    out = verify_loop(CAM, cur, cur)
    assert not out.accepted and "matches" in out.reason


def test_match_descriptors_mutual_and_node_restricted() -> None:
    rng = np.random.default_rng(9)
    a = rng.integers(0, 256, (50, 32), dtype=np.uint8)
    perm = rng.permutation(50)
    b = flip_bits(a[perm], 5, rng)
    m = match_descriptors(a, b)
    assert len(m) == 50
    np.testing.assert_array_equal(perm[m[:, 1]], m[:, 0])
    nodes_a = np.arange(50) % 2
    nodes_b = (perm % 2 + 1) % 2  # every true partner under a different node
    assert len(match_descriptors(a, b, nodes_a=nodes_a, nodes_b=nodes_b)) == 0


def test_loop_consistency_needs_three_consecutive_keyframes() -> None:
    lc = LoopConsistency(min_consecutive=3)
    assert lc.update([(10, {9, 11})]) == []
    assert lc.update([(11, {10, 12})]) == []
    assert lc.update([(12, {11, 13}), (40, {41})]) == [12]
    # A gap resets: 40 was new at the last step, missing now, back again -> count restarts.
    assert lc.update([]) == []
    assert lc.update([(41, {40})]) == []
    # Unrelated groups never accumulate.
    lc.reset()
    for c in (100, 200, 300):
        assert lc.update([(c, {c + 1})]) == []


def test_bad_keyframe_shapes_raise() -> None:
    with pytest.raises(LoopVerifyError, match="uv"):
        LoopKeyframe(
            np.zeros((3, 2)), np.zeros(2, int), np.zeros((3, 32), np.uint8), np.zeros((3, 3))
        )


@pytest.mark.slow
def test_synthetic_repetitive_world_revisits_accepted_lookalikes_rejected() -> None:
    """Rendered images of the synthetic world's ``repetitive`` preset (objects share textures,
    periodic paving). Keyframes every 2.4 m along a lap; a revisit 0.4 m aside and 5 deg turned
    must verify against its own keyframe, and the three keyframes > 6 m away that the place
    index finds most similar must all be rejected. Depth comes from the renderer's depth image
    with 0.3 px disparity noise (the stereo matcher is tested elsewhere)."""
    from vslam.io.synthetic import SyntheticWorld, lemniscate, preset
    from vslam.slam.frontend.features import OrbExtractor, OrbParams
    from vslam.slam.places.place_index import PlaceIndex
    from vslam.slam.places.vocabulary import Vocabulary

    rng = np.random.default_rng(0)
    path = lemniscate(laps=1.0, rate=1.0)
    world = SyntheticWorld(preset("repetitive", seed=0), path_xy=path.xy)
    cam = world.camera
    T = path.camera_matrices(world.mount)
    ex = OrbExtractor(OrbParams(n_features=1000), (cam.height, cam.width))

    def keyframe(T_wc: NDArray, index: int) -> LoopKeyframe:
        left, _, depth = world.render(T_wc, index=index, depth=True)
        f = ex.extract(left)
        uv = f.xy.astype(np.float64)
        iy = np.clip(np.rint(uv[:, 1]).astype(int), 0, cam.height - 1)
        ix = np.clip(np.rint(uv[:, 0]).astype(int), 0, cam.width - 1)
        z = depth[iy, ix].astype(np.float64)
        close = np.isfinite(z) & (z < 40 * cam.baseline)
        disp = cam.bf / np.where(close, z, 1.0) + rng.normal(0.0, 0.3, len(z))
        z = np.where(close & (disp > 0.5), cam.bf / np.maximum(disp, 1e-6), np.nan)
        return LoopKeyframe(uv, f.octave.astype(np.int64), f.descriptors, cam.backproject(uv, z))

    kf_ids = list(range(0, len(T), 8))
    kfs = {i: keyframe(T[i], i) for i in kf_ids}
    vocab = Vocabulary.default()
    index = PlaceIndex(vocab.n_words)
    for i, k in kfs.items():
        index.add(i, vocab.transform(k.descriptors)[0])
    pos = T[:, :3, 3]
    turn = Rotation.from_euler("y", 5.0, degrees=True).as_matrix()
    accepted_true, rejected_far, n_far = 0, 0, 0
    queries = kf_ids[1::4]
    for i in queries:
        Q = T[i].copy()
        Q[:3, :3] = Q[:3, :3] @ turn
        Q[:3, 3] += Q[:3, :3] @ np.array([0.3, 0.0, 0.3])
        q = keyframe(Q, 5000 + i)
        out = verify_loop(cam, q, kfs[i])
        accepted_true += out.accepted
        ranked = index.query(vocab.transform(q.descriptors)[0])
        far = [j for j, _ in ranked if np.linalg.norm(pos[j] - pos[i]) > 6.0][:3]
        for j in far:
            n_far += 1
            rejected_far += not verify_loop(cam, q, kfs[j]).accepted
    ex.close()
    assert n_far == 3 * len(queries)
    assert rejected_far == n_far  # a false loop is worse than a missed one
    assert accepted_true >= len(queries) - 1


def test_guided_search_equals_dense_brute_force() -> None:
    """The k-d tree search picks, per projected point, the same keypoint as checking every
    keypoint: within the octave-scaled radius, lowest Hamming distance, then lowest index."""
    from vslam.slam.places.descriptor_search import best_within_radius

    rng = np.random.default_rng(11)
    for trial in range(30):
        n, m = int(rng.integers(0, 120)), int(rng.integers(0, 120))
        uv_p = rng.uniform(0, 120, (n, 2))
        uv_d = rng.uniform(0, 120, (m, 2))
        if trial % 2:  # integer pixels: exact ties in distance and in Hamming
            uv_p, uv_d = np.round(uv_p), np.round(uv_d)
        d_src = rng.integers(0, 256, (n, 32), dtype=np.uint8)
        d_dst = rng.integers(0, 256, (m, 32), dtype=np.uint8)
        k = min(n, m)
        d_dst[:k] = flip_bits(d_src[:k], 8, rng) if k else d_dst[:k]
        octave = rng.integers(0, 8, m)
        got = best_within_radius(uv_p, d_src, uv_d, octave, d_dst, 7.5, 1.2, 50)
        want = np.full(n, -1)
        bits_s, bits_d = np.unpackbits(d_src, axis=1), np.unpackbits(d_dst, axis=1)
        for i in range(n):
            best, best_h = -1, 51
            for j in range(m):
                r = 7.5 * 1.2 ** octave[j]
                if ((uv_p[i] - uv_d[j]) ** 2).sum() <= r * r:
                    h = int((bits_s[i] != bits_d[j]).sum())
                    if h < best_h:
                        best, best_h = j, h
            want[i] = best
        np.testing.assert_array_equal(got, want)
