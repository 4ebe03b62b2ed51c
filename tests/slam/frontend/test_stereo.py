"""Tests of ORB-SLAM-style stereo matching (vslam.slam.frontend.stereo)."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.support.images import textured_image
from vslam.camera import StereoCamera
from vslam.errors import SettingsError
from vslam.slam.frontend.features import Features, OrbExtractor, OrbParams
from vslam.slam.frontend.stereo import (
    StereoParams,
    _band_candidates,
    close_mask,
    hamming_distance,
    match_stereo,
    th_depth_metres,
)

CAM = StereoCamera(
    fx=458.654, fy=457.296, cx=367.215, cy=248.375, baseline=0.11, width=752, height=480
)



def shifted(img: np.ndarray, d: float) -> np.ndarray:
    """The right view of a fronto-parallel plane at disparity d: right(x) = left(x + d)."""
    m = np.array([[1.0, 0.0, d], [0.0, 1.0, 0.0]])
    return cv2.warpAffine(
        img,
        m,
        (img.shape[1], img.shape[0]),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_REFLECT_101,
    )


def planes_pair(disparities: list[float], seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Left image, right image and per-column true disparity of vertical planar strips."""
    h, w = 480, 752
    left = textured_image((h, w), seed)
    right = np.zeros_like(left)
    truth = np.zeros(w)
    edges = np.linspace(0, w, len(disparities) + 1).astype(int)
    for d, a, b in zip(disparities, edges[:-1], edges[1:], strict=True):
        sh = shifted(left, d)
        # columns of the right image seeing plane k: right x in [a - d, b - d)
        ra, rb = max(0, math.ceil(a - d)), min(w, math.floor(b - d))
        right[:, ra:rb] = sh[:, ra:rb]
        truth[a:b] = d
    return left, right, truth


@pytest.fixture(scope="module")
def extractor() -> OrbExtractor:
    return OrbExtractor(OrbParams(n_features=2000), (480, 752))


def test_single_plane_depth_and_subpixel(extractor: OrbExtractor) -> None:
    d = 31.37  # fractional: integer-only matching would be off by 0.37 px (1.2 %)
    left = textured_image((480, 752), seed=21)
    right = shifted(left, d)
    fl, fr = extractor.extract_pair(left, right)
    m = match_stereo(fl, fr, left, right, CAM, extractor.scale_factors)
    ok = m.matched
    assert ok.sum() > 0.5 * len(fl)
    true_depth = CAM.bf / d
    rel = np.abs(m.depth[ok] - true_depth) / true_depth
    assert np.median(rel) < 0.01
    assert np.percentile(rel, 90) < 0.05
    # SAD + parabola (ORB-SLAM's refinement) is good to ~0.2 level pixels, unbiased
    u_err = m.u_right - (fl.xy[:, 0] - d)
    lvl0 = ok & (fl.octave == 0)
    assert np.median(np.abs(u_err[lvl0])) < 0.25
    assert abs(np.median(u_err[lvl0])) < 0.1
    assert np.median(np.abs(u_err[ok])) < 0.3
    # unmatched entries are flagged with -1, matched ones are consistent with bf / disparity
    assert np.all(m.depth[~ok] == -1) and np.all(m.u_right[~ok] == -1)
    np.testing.assert_allclose(m.depth[ok], CAM.bf / (fl.xy[ok, 0] - m.u_right[ok]), rtol=1e-4)


def test_several_planes_depth(extractor: OrbExtractor) -> None:
    disparities = [20.6, 31.8, 44.25, 63.4]
    left, right, truth = planes_pair(disparities, seed=22)
    fl, fr = extractor.extract_pair(left, right)
    m = match_stereo(fl, fr, None, None, CAM, extractor.scale_factors)  # features' pyramids
    ok = m.matched
    col = np.clip(np.round(fl.xy[:, 0]).astype(int), 0, 751)
    true_depth = CAM.bf / truth[col]
    # away from the strip edges (occlusions) the recovered depth is the plane's
    edges = np.linspace(0, 752, len(disparities) + 1)
    far_from_edge = np.min(np.abs(fl.xy[:, 0][:, None] - edges[None, 1:-1]), axis=1) > 70
    sel = ok & far_from_edge
    rel = np.abs(m.depth[sel] - true_depth[sel]) / true_depth[sel]
    assert sel.sum() > 400
    assert np.median(rel) < 0.01
    for d in disparities:  # every plane is found
        in_plane = sel & (truth[col] == d)
        assert in_plane.sum() > 40
        assert np.median(np.abs(m.depth[in_plane] - CAM.bf / d) / (CAM.bf / d)) < 0.02


def test_passing_images_or_pyramids_gives_same_result(extractor: OrbExtractor) -> None:
    left = textured_image((480, 752), seed=23)
    right = shifted(left, 9.6)
    fl, fr = extractor.extract_pair(left, right)
    a = match_stereo(fl, fr, left, right, CAM, extractor.scale_factors)
    b = match_stereo(fl, fr, None, None, CAM, extractor.scale_factors)
    c = match_stereo(fl, fr, fl.pyramid, fr.pyramid, CAM, extractor.scale_factors)
    # separately allocated level images (not one flat buffer) take the copying path
    d = match_stereo(
        fl,
        fr,
        [np.array(lv) for lv in fl.pyramid],
        [np.array(lv) for lv in fr.pyramid],
        CAM,
        extractor.scale_factors,
    )
    for other in (b, c, d):
        np.testing.assert_array_equal(a.u_right, other.u_right)
        np.testing.assert_array_equal(a.depth, other.depth)


def test_no_match_beyond_max_disparity(extractor: OrbExtractor) -> None:
    # the right image is the left one moved the wrong way (negative disparity): nothing valid
    left = textured_image((480, 752), seed=24)
    right = shifted(left, -15.0)
    fl, fr = extractor.extract_pair(left, right)
    m = match_stereo(fl, fr, left, right, CAM, extractor.scale_factors)
    ok = m.matched
    assert ok.sum() < 0.1 * len(fl)  # only chance look-alikes, no true match
    disp = fl.xy[ok, 0] - m.u_right[ok]
    assert np.all((disp > 0) & (disp < CAM.fx))


def test_empty_features_give_no_matches(extractor: OrbExtractor) -> None:
    blank = np.zeros((480, 752), dtype=np.uint8)
    fl, fr = extractor.extract_pair(blank, textured_image((480, 752), seed=25))
    m = match_stereo(fl, fr, blank, blank, CAM, extractor.scale_factors)
    assert m.u_right.shape == (0,)
    m2 = match_stereo(fr, fl, None, None, CAM, extractor.scale_factors)
    assert m2.n_matched == 0 and np.all(m2.depth == -1) and m2.depth.shape == (len(fr),)


def test_missing_pyramid_is_a_settings_error(extractor: OrbExtractor) -> None:
    img = textured_image((480, 752), seed=26)
    fl = extractor.extract(img).without_pyramid()
    with pytest.raises(SettingsError, match="pyramid"):
        match_stereo(fl, fl, None, None, CAM, extractor.scale_factors)
    with pytest.raises(SettingsError):
        StereoParams(max_hamming=0)


def test_hamming_distance_matches_bit_count() -> None:
    rng = np.random.default_rng(5)
    a = rng.integers(0, 256, (300, 32), dtype=np.uint8)
    b = rng.integers(0, 256, (300, 32), dtype=np.uint8)
    ref = np.unpackbits(a ^ b, axis=1).sum(axis=1)
    np.testing.assert_array_equal(hamming_distance(a, b), ref)


def _fake_features(xy: np.ndarray, octave: np.ndarray) -> Features:
    n = xy.shape[0]
    return Features(
        xy=xy.astype(np.float32),
        octave=octave.astype(np.int8),
        angle=np.zeros(n, np.float32),
        response=np.ones(n, np.float32),
        size=np.full(n, 31.0, np.float32),
        descriptors=np.zeros((n, 32), np.uint8),
    )


def test_candidate_rule_matches_brute_force() -> None:
    rng = np.random.default_rng(6)
    n = 400
    sf = 1.2 ** np.arange(8)
    left = _fake_features(
        np.column_stack([rng.uniform(0, 752, n), rng.uniform(0, 480, n)]), rng.integers(0, 8, n)
    )
    right = _fake_features(
        np.column_stack([rng.uniform(0, 752, n), rng.uniform(0, 480, n)]), rng.integers(0, 8, n)
    )
    max_d = CAM.fx
    pl, pr = _band_candidates(left, right, 480, sf, 2.0, 0.0, max_d)
    got = set(zip(pl.tolist(), pr.tolist(), strict=True))
    ref = set()
    for i in range(n):  # the rule, literally, O(n²)
        row = int(left.xy[i, 1])
        for j in range(n):
            r = 2.0 * sf[right.octave[j]]
            in_band = math.floor(right.xy[j, 1] - r) <= row <= math.ceil(right.xy[j, 1] + r)
            octave_ok = abs(int(right.octave[j]) - int(left.octave[i])) <= 1
            u_ok = left.xy[i, 0] - max_d <= right.xy[j, 0] <= left.xy[i, 0]
            if in_band and octave_ok and u_ok:
                ref.add((i, j))
    assert got == ref
    assert np.all(np.diff(pl) >= 0)  # grouped by left keypoint


def test_close_far_cutoff() -> None:
    assert th_depth_metres(40, 0.32) == pytest.approx(12.8)
    assert th_depth_metres(50, 0.32) == pytest.approx(16.0)
    depth = np.array([-1.0, 0.5, 12.79, 12.8, 30.0], dtype=np.float32)
    assert close_mask(depth, 12.8).tolist() == [False, True, True, False, False]
    with pytest.raises(SettingsError, match="ThDepth"):
        th_depth_metres(0.0, 0.32)


@pytest.mark.shared
def test_kitti_stereo_is_plausible(shared_data: Path) -> None:
    seq = shared_data / "kitti_clip/sequences/90"
    left = cv2.imread(str(seq / "image_0/000000.png"), cv2.IMREAD_GRAYSCALE)
    right = cv2.imread(str(seq / "image_1/000000.png"), cv2.IMREAD_GRAYSCALE)
    # calibration from calib.txt (P0, P1): fx = 707.0912, baseline = 379.8145 / fx
    p = {
        line.split(":")[0]: np.array(line.split()[1:], dtype=float)
        for line in (seq / "calib.txt").read_text().splitlines()
        if ":" in line
    }
    fx, cx, cy = p["P0"][0], p["P0"][2], p["P0"][6]
    cam = StereoCamera(fx, p["P0"][5], cx, cy, -p["P1"][3] / fx, left.shape[1], left.shape[0])
    ex = OrbExtractor(OrbParams(n_features=2000), left.shape)
    fl, fr = ex.extract_pair(left, right)
    m = match_stereo(fl, fr, left, right, cam, ex.scale_factors)
    ok = m.matched
    assert ok.sum() > 0.3 * len(fl)
    # rectified pair: matched rows agree (FAST positions are level pixels: 1.2^octave steps)
    dy = np.abs(fl.xy[ok, 1] - fr.xy[m.right_index[ok], 1])
    assert np.median(dy) < 1.0
    right_octave = fr.octave[m.right_index[ok]]
    # the row band: ±2·s^octave around the right row, rounded outwards, left row truncated
    assert np.all(dy <= 2.0 * ex.scale_factors[right_octave] + 2.0)
    lvl0 = fl.octave[ok] == 0
    assert np.mean(dy[lvl0] <= 1.0) > 0.85
    z = m.depth[ok]
    assert np.all(z > cam.baseline)  # disparity < fx
    assert 5.0 < np.median(z) < 60.0  # a street scene
    # below the horizon, a point's height under the camera is z (v - cy) / fy; the KITTI
    # cameras are 1.65 m above the road, so almost no point may lie below the road surface
    v = fl.xy[ok, 1]
    low = v > cy + 40
    height = z[low] * (v[low] - cy) / cam.fy
    assert low.sum() > 50
    assert np.mean(height > 1.65 * 1.15) < 0.05
    assert 1.2 < np.percentile(height, 90) < 1.65 * 1.1


def reference_stereo(
    fl: Features, fr: Features, ex: OrbExtractor, cam: StereoCamera
) -> tuple[np.ndarray, np.ndarray]:
    """ORB-SLAM's stereo search written as its loops (slow), for cross-checking."""
    sf = ex.scale_factors
    n_rows = fl.pyramid[0].shape[0]
    rows: list[list[int]] = [[] for _ in range(n_rows)]
    for j in range(len(fr)):
        r = 2.0 * sf[fr.octave[j]]
        lo = max(0, math.floor(fr.xy[j, 1] - r))
        hi = min(n_rows - 1, math.ceil(fr.xy[j, 1] + r))
        for yi in range(lo, hi + 1):
            rows[yi].append(j)
    max_d = cam.bf / cam.baseline
    u_right = np.full(len(fl), -1.0)
    depth = np.full(len(fl), -1.0)
    sads: list[tuple[int, int]] = []
    w, big_l = 5, 5
    for i in range(len(fl)):
        lvl = int(fl.octave[i])
        u_l, v_l = float(fl.xy[i, 0]), float(fl.xy[i, 1])
        best, best_j = 100, -1
        for j in rows[int(v_l)]:
            if abs(int(fr.octave[j]) - lvl) > 1:
                continue
            if u_l - max_d <= fr.xy[j, 0] <= u_l:
                dist = int(np.unpackbits(fl.descriptors[i] ^ fr.descriptors[j]).sum())
                if dist < best:
                    best, best_j = dist, j
        if best >= 75:
            continue
        inv = 1.0 / sf[lvl]
        su, sv, sr = (round(u_l * inv), round(v_l * inv), round(float(fr.xy[best_j, 0]) * inv))
        img_l = fl.pyramid[lvl].astype(np.int64)
        img_r = fr.pyramid[lvl].astype(np.int64)
        if sr - big_l - w < 0 or sr + big_l + w + 1 >= img_r.shape[1]:
            continue
        patch_l = img_l[sv - w : sv + w + 1, su - w : su + w + 1]
        patch_l = patch_l - patch_l[w, w]
        dists = []
        for inc in range(-big_l, big_l + 1):
            patch_r = img_r[sv - w : sv + w + 1, sr + inc - w : sr + inc + w + 1]
            dists.append(int(np.abs(patch_l - (patch_r - patch_r[w, w])).sum()))
        k = int(np.argmin(dists))
        if k in (0, 2 * big_l):
            continue
        d1, d2, d3 = dists[k - 1], dists[k], dists[k + 1]
        den = 2.0 * (d1 + d3 - 2.0 * d2)
        if den == 0:
            continue
        delta = (d1 - d3) / den
        if abs(delta) > 1:
            continue
        u_best = sf[lvl] * (sr + (k - big_l) + delta)
        disp = u_l - u_best
        if 0 <= disp < max_d:
            if disp <= 0:
                disp, u_best = 0.01, u_l - 0.01
            u_right[i], depth[i] = u_best, cam.bf / disp
            sads.append((d2, i))
    sads.sort()
    th = 2.1 * sads[len(sads) // 2][0]
    for dist, i in sads:
        if dist > th:
            u_right[i] = depth[i] = -1.0
    return u_right, depth


def test_matches_equal_literal_reference() -> None:
    ex = OrbExtractor(OrbParams(n_features=400), (480, 752))
    left, right, _ = planes_pair([18.3, 35.7], seed=30)
    fl, fr = ex.extract_pair(left, right)
    m = match_stereo(fl, fr, None, None, CAM, ex.scale_factors)
    u_ref, d_ref = reference_stereo(fl, fr, ex, CAM)
    assert np.count_nonzero(d_ref > 0) > 100
    np.testing.assert_array_equal(m.depth > 0, d_ref > 0)
    ok = d_ref > 0
    np.testing.assert_allclose(m.u_right[ok], u_ref[ok], atol=1e-3)
    np.testing.assert_allclose(m.depth[ok], d_ref[ok], rtol=1e-4)


def test_sad_curves_equal_their_definition_on_every_level() -> None:
    """The compiled SAD search equals Σ |(L − L_centre) − (R_s − R_s,centre)| over the window,
    summed directly on the 2-D level images, for matches on every level and every shift."""
    from vslam.slam.frontend.features import build_pyramid
    from vslam.slam.frontend.stereo import _sad_curves

    rng = np.random.default_rng(7)
    left_img = rng.integers(0, 256, (240, 320), dtype=np.uint8)
    right_img = rng.integers(0, 256, (240, 320), dtype=np.uint8)
    pyr_l = build_pyramid(left_img, 1.2, 4)
    pyr_r = build_pyramid(right_img, 1.2, 4)
    w, big_l = 5, 5
    lev = rng.integers(0, 4, 200).astype(np.int64)
    rows = np.array([p.shape[0] for p in pyr_l])[lev]
    cols = np.array([p.shape[1] for p in pyr_l])[lev]
    m = w + big_l
    sv = (rng.random(200) * (rows - 2 * m) + m).astype(np.int64)
    su = (rng.random(200) * (cols - 2 * m) + m).astype(np.int64)
    su_r = np.clip(su - rng.integers(0, 20, 200), m, cols - m - 1).astype(np.int64)
    got = _sad_curves(pyr_l, pyr_r, lev, su, sv, su_r, w, big_l)
    assert got.shape == (200, 2 * big_l + 1)
    for i in range(200):
        li = pyr_l[lev[i]].astype(np.int64)
        ri = pyr_r[lev[i]].astype(np.int64)
        v, u = sv[i], su[i]
        wl = li[v - w : v + w + 1, u - w : u + w + 1] - li[v, u]
        for s in range(-big_l, big_l + 1):
            ur = su_r[i] + s
            wr = ri[v - w : v + w + 1, ur - w : ur + w + 1] - ri[v, ur]
            assert got[i, s + big_l] == np.abs(wl - wr).sum(), (i, s)


def test_best_candidate_is_the_smallest_distance_then_the_smallest_right_index() -> None:
    """The compiled best-candidate scan equals the rule written out over the listed pairs:
    per left keypoint the smallest Hamming distance among its band candidates, the smallest
    right index among equal distances, kept only below min(max_hamming, TH_HIGH). Descriptors
    from a handful of patterns make equal distances common."""
    from vslam.slam.frontend.stereo import _band_slices, _best_in_slices

    rng = np.random.default_rng(12)
    n = 500
    sf = 1.2 ** np.arange(8)
    patterns = rng.integers(0, 256, (6, 32), dtype=np.uint8)
    feats = []
    for _ in range(2):
        f = _fake_features(
            np.column_stack([rng.uniform(0, 752, n), rng.uniform(0, 120, n)]),
            rng.integers(0, 8, n),
        )
        f.descriptors[:] = patterns[rng.integers(0, 6, n)]
        flip = rng.integers(0, 256, (n, 32), dtype=np.uint8) & (rng.random((n, 32)) < 0.05)
        f.descriptors[:] ^= flip.astype(np.uint8)
        feats.append(f)
    left, right = feats
    slices = _band_slices(left, right, 120, sf, 2.0, 0.0, CAM.fx)
    for max_hamming in (75, 200):
        got_l, got_d, got_r = _best_in_slices(left, right, *slices, max_hamming)
        pl, pr = _band_candidates(left, right, 120, sf, 2.0, 0.0, CAM.fx)
        dist = hamming_distance(left.descriptors[pl], right.descriptors[pr])
        ref = {}
        for i, j, d in zip(pl.tolist(), pr.tolist(), dist.tolist(), strict=True):
            if i not in ref or (d, j) < ref[i]:
                ref[i] = (d, j)
        ref = {i: dj for i, dj in ref.items() if dj[0] < min(max_hamming, 100)}
        assert len(ref) > 100
        pairs = zip(got_d.tolist(), got_r.tolist(), strict=True)
        got = dict(zip(got_l.tolist(), pairs, strict=True))
        assert got == ref
        ties = sum(1 for i, (d, _) in ref.items() if int((dist[pl == i] == d).sum()) > 1)
        assert ties > 20  # the tie rule was exercised
