"""Tests of the ORB-SLAM3-style ORB extractor (vslam.slam.frontend.features)."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.support.images import textured_image
from vslam.errors import SettingsError
from vslam.slam.frontend.features import (
    EDGE_THRESHOLD,
    PATCH_SIZE,
    OrbExtractor,
    OrbParams,
    build_pyramid,
    circular_patch_umax,
    features_per_level,
    intensity_centroid_angles,
    pyramid_shapes,
    rbrief_descriptors,
)
from vslam.slam.frontend.quadtree import distribute_quadtree


@pytest.fixture(scope="module")
def euroc_like() -> np.ndarray:
    return textured_image((480, 752), seed=1)


# --- settings ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs",
    [
        {"n_features": 0},
        {"n_features": 2.5},
        {"scale_factor": 1.0},
        {"scale_factor": float("nan")},
        {"scale_factor": "x"},
        {"n_levels": 0},
        {"ini_th_fast": 0},
        {"min_th_fast": 300},
        {"ini_th_fast": 5, "min_th_fast": 7},
        {"n_features": True},
    ],
)
def test_bad_params_raise_settings_error(kwargs: dict[str, object]) -> None:
    with pytest.raises(SettingsError, match="ORBextractor"):
        OrbParams(**kwargs)  # type: ignore[arg-type]


def test_bad_images_raise_settings_error(euroc_like: np.ndarray) -> None:
    ex = OrbExtractor(OrbParams(), euroc_like.shape)
    with pytest.raises(SettingsError, match="uint8"):
        ex.extract(euroc_like.astype(np.float32))
    with pytest.raises(SettingsError, match="shape"):
        ex.extract(euroc_like[:-1])
    with pytest.raises(SettingsError, match="too small"):
        OrbExtractor(OrbParams(n_levels=8), (100, 120))


# --- per-level budgets -----------------------------------------------------------------------


@pytest.mark.parametrize(("n", "s", "levels"), [(1000, 1.2, 8), (2000, 1.2, 8), (1500, 1.5, 4)])
def test_features_per_level_is_geometric_series(n: int, s: float, levels: int) -> None:
    got = features_per_level(n, s, levels)
    q = 1.0 / s
    n0 = n * (1 - q) / (1 - q**levels)  # closed form of the series' first term
    expected = [round(n0 * q**k) for k in range(levels - 1)]
    assert got[:-1].tolist() == expected
    assert got.sum() == n
    assert abs(got[-1] - n0 * q ** (levels - 1)) <= levels  # remainder ~ last term


def test_pyramid_levels_have_orbslam_sizes() -> None:
    shapes = pyramid_shapes((480, 752), 1.2, 8)
    assert shapes[0] == (480, 752)
    for k, (r, c) in enumerate(shapes):
        assert (r, c) == (round(480 / 1.2**k), round(752 / 1.2**k))
    pyr = build_pyramid(textured_image((480, 752), 3), 1.2, 8)
    assert [p.shape for p in pyr] == shapes


def test_extracted_level_counts_follow_series(euroc_like: np.ndarray) -> None:
    params = OrbParams(n_features=2000)
    ex = OrbExtractor(params, euroc_like.shape)
    feats = ex.extract(euroc_like)
    per_level = np.bincount(feats.octave, minlength=params.n_levels)
    target = features_per_level(2000, 1.2, 8)
    # the quadtree stops at the first split that reaches the budget: at most +3 nodes
    assert np.all(per_level >= target)
    assert np.all(per_level <= target + 3)
    assert abs(len(feats) - 2000) <= 3 * params.n_levels


@pytest.mark.shared
def test_kitti_level_counts_and_total(shared_data: Path) -> None:
    img = cv2.imread(
        str(shared_data / "kitti_clip/sequences/90/image_0/000000.png"), cv2.IMREAD_GRAYSCALE
    )
    assert img is not None
    ex = OrbExtractor(OrbParams(n_features=2000), img.shape)
    feats = ex.extract(img)
    per_level = np.bincount(feats.octave, minlength=8)
    target = features_per_level(2000, 1.2, 8)
    assert np.all(per_level >= 0.9 * target)
    assert np.all(per_level <= target + 3)
    assert 0.95 * 2000 <= len(feats) <= 2000 + 24


# --- FAST thresholds per cell ----------------------------------------------------------------


def per_cell_fast_reference(img: np.ndarray, ini: int, min_th: int) -> set[tuple[int, int]]:
    """ORB-SLAM's search the slow way: FAST per ~35 px cell, minTh only if iniTh finds none."""
    rows, cols = img.shape
    min_b, max_bx, max_by = EDGE_THRESHOLD - 3, cols - EDGE_THRESHOLD + 3, rows - EDGE_THRESHOLD + 3
    width, height = max_bx - min_b, max_by - min_b
    n_cols, n_rows = width // 35, height // 35
    w_cell, h_cell = math.ceil(width / n_cols), math.ceil(height / n_rows)
    out: set[tuple[int, int]] = set()
    for i in range(n_rows):
        ini_y = min_b + i * h_cell
        max_y = min(ini_y + h_cell + 6, max_by)
        if ini_y >= max_by - 3:
            continue
        for j in range(n_cols):
            ini_x = min_b + j * w_cell
            max_x = min(ini_x + w_cell + 6, max_bx)
            if ini_x >= max_bx - 6:
                continue
            cell = np.ascontiguousarray(img[ini_y:max_y, ini_x:max_x])
            kps = cv2.FastFeatureDetector_create(ini, True).detect(cell)
            if not kps:
                kps = cv2.FastFeatureDetector_create(min_th, True).detect(cell)
            out |= {(round(k.pt[0]) + ini_x, round(k.pt[1]) + ini_y) for k in kps}
    return out


def two_texture_image() -> np.ndarray:
    """Left part: faint texture (FAST scores mostly below 12); right part: strong texture."""
    weak = textured_image((300, 420), seed=5, contrast=0.22)
    strong = textured_image((300, 420), seed=6, contrast=1.0)
    img = np.concatenate([weak[:, :210], strong[:, 210:]], axis=1)
    return np.ascontiguousarray(img)


def weak_patch_image() -> np.ndarray:
    """Strong texture with one faint patch: a few cells need the minThFAST search at 20."""
    img = textured_image((300, 420), seed=8, contrast=1.0)
    img[110:220, 150:260] = textured_image((110, 110), seed=9, contrast=0.3)
    return img


@pytest.mark.parametrize("make_image", [two_texture_image, weak_patch_image])
def test_fast_candidates_match_per_cell_reference(make_image: object) -> None:
    img = make_image()  # type: ignore[operator]
    geo_w = math.ceil((img.shape[1] - 32) / ((img.shape[1] - 32) // 35))
    geo_h = math.ceil((img.shape[0] - 32) / ((img.shape[0] - 32) // 35))
    for ini in (12, 20):
        ex = OrbExtractor(OrbParams(ini_th_fast=ini, min_th_fast=7, n_levels=1), img.shape)
        x, y, _ = ex.fast_candidates(img, 0)
        ours = set(zip(x.tolist(), y.tolist(), strict=True))
        ref = per_cell_fast_reference(img, ini, 7)
        assert len(ref) > 500
        # one global non-max pass vs per-cell passes: a corner on a cell's outermost row or
        # column can be suppressed by a stronger one across the border (per cell it is not)
        assert ours <= ref
        for px, py in ref - ours:
            on_x = (px - EDGE_THRESHOLD) % geo_w in (0, geo_w - 1)
            on_y = (py - EDGE_THRESHOLD) % geo_h in (0, geo_h - 1)
            assert on_x or on_y, (px, py)
        assert len(ref - ours) < 0.08 * len(ref)
    if make_image is weak_patch_image:
        # the 4 cells inside the patch have no corner at 20 and are searched on their own
        # windows at minThFAST: there the corners are exactly ORB-SLAM's
        def inside(p: tuple[int, int]) -> bool:
            return 163 <= p[0] < 235 and 136 <= p[1] < 214

        weak = {p for p in ref if inside(p)}
        assert len(weak) > 20
        assert {p for p in ours if inside(p)} == weak


@pytest.mark.shared
@pytest.mark.parametrize("ini", [12, 20])
def test_kitti_fast_candidates_match_per_cell_reference(shared_data: Path, ini: int) -> None:
    img = cv2.imread(
        str(shared_data / "kitti_clip/sequences/90/image_0/000000.png"), cv2.IMREAD_GRAYSCALE
    )
    ex = OrbExtractor(OrbParams(n_features=2000, ini_th_fast=ini), img.shape)
    pyr = build_pyramid(img, 1.2, 8)
    n_ref = n_missing = 0
    for level in range(4):
        x, y, _ = ex.fast_candidates(pyr[level], level)
        ours = set(zip(x.tolist(), y.tolist(), strict=True))
        ref = per_cell_fast_reference(pyr[level], ini, 7)
        # real images have cells whose best corner is suppressed across the border in a
        # global pass: they must still keep only their iniThFAST corners, as in ORB-SLAM
        assert ours <= ref
        n_ref += len(ref)
        n_missing += len(ref - ours)
    assert n_missing < 0.08 * n_ref


def test_raising_ini_th_fast_changes_only_cells_with_strong_corners() -> None:
    img = two_texture_image()
    sets = {}
    scores = {}
    for ini in (12, 20):
        ex = OrbExtractor(OrbParams(ini_th_fast=ini, min_th_fast=7, n_levels=1), img.shape)
        x, y, score = ex.fast_candidates(img, 0)
        sets[ini] = set(zip(x.tolist(), y.tolist(), strict=True))
        scores[ini] = dict(
            zip(zip(x.tolist(), y.tolist(), strict=True), score.tolist(), strict=True)
        )
    weak = {ini: {p for p in s if p[0] < 160} for ini, s in sets.items()}
    strong = {ini: {p for p in s if p[0] > 240} for ini, s in sets.items()}
    # weak cells have no corner at either iniThFAST: both keep the same minThFAST corners
    assert len(weak[12]) > 30
    assert weak[12] == weak[20]
    assert max(scores[12][p] for p in weak[12]) < 12
    # strong cells keep only corners reaching iniThFAST: raising it drops the 12..19 ones
    assert strong[20] < strong[12]
    assert min(scores[20][p] for p in strong[20]) >= 20
    assert min(scores[12][p] for p in strong[12]) >= 12
    assert len(strong[12] - strong[20]) > 50


# --- quadtree --------------------------------------------------------------------------------


def reference_quadtree(
    x: np.ndarray, y: np.ndarray, resp: np.ndarray, width: int, height: int, n_target: int
) -> list[int]:
    """ORB-SLAM's DistributeOctTree as a list-of-nodes loop (slow), for cross-checking.

    Node = [x0, x1, y0, y1, keypoint indices]. Ties of the largest-first order: top, then left.
    """
    n_ini = max(1, math.floor(width / height + 0.5))
    h_x = width / n_ini
    nodes: list[list] = [[int(h_x * i), int(h_x * (i + 1)), 0, height, []] for i in range(n_ini)]
    for k in range(len(x)):
        nodes[min(int(x[k] / h_x), n_ini - 1)][4].append(k)
    nodes = [n for n in nodes if n[4]]

    def divide(n: list) -> list[list]:
        mx = n[0] + math.ceil((n[1] - n[0]) / 2)
        my = n[2] + math.ceil((n[3] - n[2]) / 2)
        ch = [
            [n[0], mx, n[2], my, []],
            [mx, n[1], n[2], my, []],
            [n[0], mx, my, n[3], []],
            [mx, n[1], my, n[3], []],
        ]
        for k in n[4]:
            ch[int(x[k] >= mx) + 2 * int(y[k] >= my)][4].append(k)
        return [c for c in ch if c[4]]

    first = True
    while True:
        prev = len(nodes)
        expandable = [n for n in nodes if len(n[4]) > 1]
        if not expandable:
            break
        if not first and len(nodes) + 3 * len(expandable) > n_target:
            expandable.sort(key=lambda n: (-len(n[4]), n[2], n[0]))
            for n in expandable:
                if len(nodes) >= n_target:
                    break
                nodes.remove(n)
                nodes.extend(divide(n))
        else:
            nodes = [c for n in nodes for c in (divide(n) if len(n[4]) > 1 else [n])]
        first = False
        if len(nodes) >= n_target or len(nodes) == prev:
            break
    return sorted(max(n[4], key=lambda k: (resp[k], -k)) for n in nodes)


@pytest.mark.parametrize(
    ("n_pts", "target", "seed"),
    [(500, 60, 0), (3000, 434, 1), (800, 700, 2), (2000, 37, 3), (50, 10, 4)],
)
def test_quadtree_equals_literal_reference(n_pts: int, target: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    width, height = 720, 448
    # clustered + uniform corners, integer positions, scores with ties (FAST scores are ints)
    centres = rng.uniform([0, 0], [width, height], (8, 2))
    pts = np.concatenate(
        [
            centres[rng.integers(0, 8, n_pts // 2)] + rng.normal(0, 15, (n_pts // 2, 2)),
            rng.uniform([0, 0], [width, height], (n_pts - n_pts // 2, 2)),
        ]
    )
    pts = np.clip(np.round(pts), 3, [width - 4, height - 4]).astype(np.int64)
    pts = np.unique(pts, axis=0)  # FAST never returns a pixel twice
    rng.shuffle(pts)
    resp = rng.integers(7, 60, pts.shape[0]).astype(np.float32)
    got = distribute_quadtree(pts[:, 0], pts[:, 1], resp, width, height, target)
    ref = reference_quadtree(pts[:, 0], pts[:, 1], resp, width, height, target)
    assert got.tolist() == ref


def test_quadtree_spreads_keypoints_over_the_image() -> None:
    rng = np.random.default_rng(2)
    # a dense cluster of strong corners in one corner, sparse weak corners everywhere else
    cx = rng.integers(0, 60, 3000)
    cy = rng.integers(0, 60, 3000)
    sx = rng.integers(0, 600, 400)
    sy = rng.integers(0, 400, 400)
    x = np.concatenate([cx, sx])
    y = np.concatenate([cy, sy])
    resp = np.concatenate([rng.uniform(50, 100, 3000), rng.uniform(1, 10, 400)])
    keep = distribute_quadtree(x, y, resp, 600, 400, 200)
    assert 200 <= keep.size <= 203
    kept_far = np.count_nonzero((x[keep] >= 60) | (y[keep] >= 60))
    # top-200 by response would all be in the cluster; the quadtree gives most to the rest
    assert kept_far > 120
    # every kept corner of the cluster region is a strong one of it
    assert np.unique(np.stack([x[keep], y[keep]]), axis=1).shape[1] == keep.size


def test_quadtree_keeps_all_when_budget_is_large() -> None:
    rng = np.random.default_rng(3)
    pts = rng.choice(300 * 200, 150, replace=False)
    x, y = pts % 300, pts // 300
    keep = distribute_quadtree(x, y, rng.uniform(size=150), 300, 200, 1000)
    assert keep.tolist() == list(range(150))


def test_quadtree_keeps_best_response_per_node() -> None:
    # two corners close together: one node can hold both when the budget is 1
    x = np.array([10, 11, 200])
    y = np.array([10, 10, 150])
    keep = distribute_quadtree(x, y, np.array([5.0, 9.0, 1.0]), 300, 200, 1)
    # first round splits the root anyway (ORB-SLAM does one full round), then stops
    assert set(keep.tolist()) == {1, 2}


# --- orientation -----------------------------------------------------------------------------


def brute_force_angle(img: np.ndarray, x: int, y: int) -> float:
    umax = circular_patch_umax()
    m10 = m01 = 0.0
    for v in range(-15, 16):
        for u in range(-int(umax[abs(v)]), int(umax[abs(v)]) + 1):
            val = float(img[y + v, x + u])
            m10 += u * val
            m01 += v * val
    return math.degrees(math.atan2(m01, m10)) % 360.0


def test_circular_patch_is_symmetric_disc() -> None:
    umax = circular_patch_umax()
    assert umax[0] == 15 and umax[15] >= 1
    mask = np.zeros((31, 31), dtype=bool)
    for v in range(-15, 16):
        mask[v + 15, 15 - umax[abs(v)] : 15 + umax[abs(v)] + 1] = True
    assert np.array_equal(mask, mask.T)  # the property the column-sum m10 relies on
    yy, xx = np.mgrid[-15:16, -15:16]
    assert np.all(mask[xx**2 + yy**2 <= 13**2])
    assert not np.any(mask[xx**2 + yy**2 > 16.5**2])


def test_angles_equal_brute_force_moments(euroc_like: np.ndarray) -> None:
    rng = np.random.default_rng(4)
    x = rng.integers(20, 730, 40)
    y = rng.integers(20, 460, 40)
    got = intensity_centroid_angles(euroc_like, x, y, circular_patch_umax())
    ref = np.array(
        [brute_force_angle(euroc_like, int(a), int(b)) for a, b in zip(x, y, strict=True)]
    )
    diff = (got - ref + 180.0) % 360.0 - 180.0
    assert np.max(np.abs(diff)) < 1e-3


@pytest.mark.parametrize("theta", [30.0, 90.0, 155.0, -70.0])
def test_rotating_patch_rotates_angle(theta: float) -> None:
    img = textured_image((200, 200), seed=7)
    img = cv2.GaussianBlur(img, (0, 0), 2.0)  # smooth: interpolation barely changes moments
    c = 100.0
    rot = np.array(
        [
            [math.cos(math.radians(theta)), -math.sin(math.radians(theta))],
            [math.sin(math.radians(theta)), math.cos(math.radians(theta))],
        ]
    )
    centre = np.array([c, c])
    m = np.hstack([rot, (centre - rot @ centre)[:, None]])  # dst(R p + t) = src(p), y down
    rotated = cv2.warpAffine(img, m, (200, 200), flags=cv2.INTER_LINEAR)
    umax = circular_patch_umax()
    pts = np.array([100])
    a0 = float(intensity_centroid_angles(img, pts, pts, umax)[0])
    a1 = float(intensity_centroid_angles(rotated, pts, pts, umax)[0])
    err = (a1 - a0 - theta + 180.0) % 360.0 - 180.0
    assert abs(err) < 2.0


# --- the whole extractor -------------------------------------------------------------------------


def test_feature_arrays_are_consistent(euroc_like: np.ndarray) -> None:
    ex = OrbExtractor(OrbParams(n_features=1000), euroc_like.shape)
    f = ex.extract(euroc_like)
    n = len(f)
    assert f.xy.shape == (n, 2) and f.xy.dtype == np.float32
    assert f.octave.dtype == np.int8 and f.angle.dtype == np.float32
    assert f.descriptors.shape == (n, 32) and f.descriptors.dtype == np.uint8
    assert np.all((f.angle >= 0) & (f.angle < 360))
    np.testing.assert_allclose(f.size, PATCH_SIZE * 1.2 ** f.octave.astype(float), rtol=1e-6)
    assert np.all(f.response >= 7)
    # every keypoint lies at least EDGE_THRESHOLD level pixels inside its level
    s = ex.scale_factors[f.octave]
    lx = f.xy[:, 0] / s
    ly = f.xy[:, 1] / s
    shapes = np.array(pyramid_shapes(euroc_like.shape, 1.2, 8))[f.octave]
    assert np.all(lx >= EDGE_THRESHOLD - 1e-3) and np.all(ly >= EDGE_THRESHOLD - 1e-3)
    assert np.all(lx < shapes[:, 1] - EDGE_THRESHOLD) and np.all(ly < shapes[:, 0] - EDGE_THRESHOLD)
    np.testing.assert_allclose(ex.level_sigma2, 1.2 ** (2 * np.arange(8)))
    np.testing.assert_allclose(ex.inv_level_sigma2 * ex.level_sigma2, 1.0)
    assert len(f.pyramid) == 8 and f.pyramid[0] is not euroc_like


def test_extract_pair_equals_two_extracts(euroc_like: np.ndarray) -> None:
    other = textured_image(euroc_like.shape, seed=11)
    with OrbExtractor(OrbParams(n_features=800), euroc_like.shape) as ex:
        fl, fr = ex.extract_pair(euroc_like, other)
        gl = ex.extract(euroc_like)
        gr = ex.extract(other)
    for a, b in ((fl, gl), (fr, gr)):
        np.testing.assert_array_equal(a.xy, b.xy)
        np.testing.assert_array_equal(a.descriptors, b.descriptors)
        np.testing.assert_array_equal(a.angle, b.angle)


def test_blank_and_saturated_images_give_no_features() -> None:
    ex = OrbExtractor(OrbParams(), (240, 320))
    for value in (0, 255, 128):
        f = ex.extract(np.full((240, 320), value, dtype=np.uint8))
        assert len(f) == 0
        assert f.descriptors.shape == (0, 32)


def test_descriptors_survive_small_shift(euroc_like: np.ndarray) -> None:
    dx, dy = 6, 3
    big = textured_image((480 + dy, 752 + dx), seed=1)
    a = np.ascontiguousarray(big[dy:, dx:])  # a(x, y) = big(x + dx, y + dy)
    b = np.ascontiguousarray(big[:-dy, :-dx])  # the same scene moved by (+dx, +dy)
    ex = OrbExtractor(OrbParams(n_features=1000), a.shape)
    fa, fb = ex.extract(a), ex.extract(b)
    la = fa.octave == 0
    lb = fb.octave == 0
    key_b = {(round(x), round(y)): i for i, (x, y) in enumerate(fb.xy[lb].tolist())}
    idx_b = np.flatnonzero(lb)
    pairs = [
        (i, idx_b[key_b[(round(x) + dx, round(y) + dy)]])
        for i, (x, y) in zip(np.flatnonzero(la), fa.xy[la].tolist(), strict=True)
        if (round(x) + dx, round(y) + dy) in key_b
    ]
    assert len(pairs) > 100
    ia, ib = np.array(pairs).T
    bits = np.unpackbits(fa.descriptors[ia] ^ fb.descriptors[ib], axis=1).sum(axis=1)
    assert np.median(bits) == 0  # same pixels, same angle: the same 256 tests
    # sub-pixel shift (bilinear resampling): nearest keypoints still match closely
    m = np.array([[1.0, 0.0, 0.4], [0.0, 1.0, 0.3]])
    c = cv2.warpAffine(a, m, (a.shape[1], a.shape[0]), flags=cv2.INTER_LINEAR)
    fc = ex.extract(c)
    d = np.linalg.norm(fa.xy[:, None, :] + np.array([0.4, 0.3]) - fc.xy[None, :, :], axis=2)
    j = np.argmin(d, axis=1)
    close = (d[np.arange(len(fa)), j] < 1.0) & (fa.octave == fc.octave[j])
    assert np.count_nonzero(close) > 300
    h = np.unpackbits(fa.descriptors[close] ^ fc.descriptors[j[close]], axis=1).sum(axis=1)
    rand = np.unpackbits(fa.descriptors[:200] ^ fc.descriptors[::-1][:200], axis=1).sum(axis=1)
    assert np.median(h) < 25 < np.median(rand) - 60


def test_descriptors_are_rotation_invariant() -> None:
    # rBRIEF is steered by the keypoint angle: a rotated view gives the same bits
    img = textured_image((400, 400), seed=12)
    theta = 90.0  # exact pixel permutation: no resampling noise
    rotated = np.ascontiguousarray(np.rot90(img, k=-1))  # clockwise on screen = +90° (y down)
    ex = OrbExtractor(OrbParams(n_features=1500, n_levels=1), img.shape)
    fa, fb = ex.extract(img), ex.extract(rotated)
    # pixel (x, y) of img lands at (H-1-y, x) in the rotated image
    moved = np.column_stack([399 - fa.xy[:, 1], fa.xy[:, 0]])
    d = np.linalg.norm(moved[:, None, :] - fb.xy[None, :, :], axis=2)
    j = np.argmin(d, axis=1)
    same = d[np.arange(len(fa)), j] < 0.5
    assert np.count_nonzero(same) > 300
    dang = (fb.angle[j[same]] - fa.angle[same] - theta + 180.0) % 360.0 - 180.0
    assert np.median(np.abs(dang)) < 1.0
    h = np.unpackbits(fa.descriptors[same] ^ fb.descriptors[j[same]], axis=1).sum(axis=1)
    rand = np.unpackbits(fa.descriptors[same] ^ fa.descriptors[same][::-1], axis=1).sum(axis=1)
    assert np.median(h) < 20 < np.median(rand) - 60


def test_rbrief_equals_opencv_orb_compute() -> None:
    # independent truth: OpenCV's own ORB descriptor on the same keypoints, angles at random
    # (and at the multiples of 45° where the rotated pattern lands on rounding ties)
    rng = np.random.default_rng(21)
    orb = cv2.ORB_create(nfeatures=10, nlevels=1, edgeThreshold=EDGE_THRESHOLD, patchSize=31)
    for seed, contrast in ((30, 1.0), (31, 0.3)):
        img = textured_image((200, 300), seed=seed, contrast=contrast)
        n = 3000
        x = rng.integers(EDGE_THRESHOLD, 300 - EDGE_THRESHOLD, n)
        y = rng.integers(EDGE_THRESHOLD, 200 - EDGE_THRESHOLD, n)
        angle = rng.uniform(0.0, 360.0, n).astype(np.float32)
        angle[:300] = (rng.integers(0, 8, 300) * 45.0).astype(np.float32)
        kps = [
            cv2.KeyPoint(float(a), float(b), 31, float(t), 1.0, 0)
            for a, b, t in zip(x, y, angle, strict=True)
        ]
        out_kps, ref = orb.compute(img, kps)
        assert len(out_kps) == n
        np.testing.assert_array_equal(rbrief_descriptors(img, x, y, angle), ref)


# --- recorded reference ----------------------------------------------------------------------

REFERENCE = Path(__file__).with_name("data") / "orb_reference.npz"
"""Features of today's extractor on the images below, recorded by
``.venv/bin/python tests/slam/frontend/test_features.py --record`` at commit 7c4da78 (before the
extraction speed-up of issue 19): a faster extractor must give exactly these keypoints and bits."""
KITTI_FRAME = "kitti_clip/sequences/90/image_0/000000.png"


def reference_cases() -> dict[str, tuple[np.ndarray, OrbParams]]:
    """The recorded images: textured (every level), faint areas (both minThFAST searches)."""
    euroc = textured_image((480, 752), seed=1)
    return {
        "euroc_like_2000": (euroc, OrbParams(n_features=2000)),
        "two_texture": (two_texture_image(), OrbParams(n_features=1000)),
        "weak_patch": (weak_patch_image(), OrbParams(n_features=500, ini_th_fast=20)),
        "faint": (textured_image((480, 752), seed=2, contrast=0.2), OrbParams(n_features=1500)),
        "levels_1_5": (textured_image((360, 640), seed=3), OrbParams(800, 1.5, 4, 15, 5)),
    }


def feature_arrays(f: object) -> dict[str, np.ndarray]:
    """The arrays of ``Features`` that the reference pins (size follows from the octave)."""
    return {k: getattr(f, k) for k in ("xy", "octave", "angle", "response", "descriptors")}


def record_reference(shared: Path) -> None:
    """Write ``REFERENCE`` from the current extractor (the KITTI frame when it is present)."""
    cases = reference_cases()
    kitti = shared / KITTI_FRAME
    if kitti.is_file():
        cases["kitti"] = (cv2.imread(str(kitti), cv2.IMREAD_GRAYSCALE), OrbParams(2000))
    out: dict[str, np.ndarray] = {}
    for name, (img, params) in cases.items():
        f = OrbExtractor(params, img.shape).extract(img)
        out.update({f"{name}/{k}": v for k, v in feature_arrays(f).items()})
    REFERENCE.parent.mkdir(exist_ok=True)
    np.savez_compressed(REFERENCE, **out)


def assert_same_features(name: str, img: np.ndarray, params: OrbParams) -> None:
    """Extract ``img`` and compare every array with the recorded one, bit for bit."""
    ref = np.load(REFERENCE)
    f = OrbExtractor(params, img.shape).extract(img)
    assert len(f) > 100
    for k, v in feature_arrays(f).items():
        np.testing.assert_array_equal(v, ref[f"{name}/{k}"], err_msg=f"{name}: {k}")


@pytest.mark.parametrize("name", list(reference_cases()))
def test_features_equal_recorded_reference(name: str) -> None:
    img, params = reference_cases()[name]
    assert_same_features(name, img, params)


@pytest.mark.shared
def test_kitti_features_equal_recorded_reference(shared_data: Path) -> None:
    img = cv2.imread(str(shared_data / KITTI_FRAME), cv2.IMREAD_GRAYSCALE)
    assert_same_features("kitti", img, OrbParams(n_features=2000))


if __name__ == "__main__":
    import sys

    if sys.argv[1:] != ["--record"]:
        sys.exit("usage: test_features.py --record   (rewrites the recorded reference)")
    record_reference(Path(__file__).resolve().parents[3].parent / "shared" / "data")
