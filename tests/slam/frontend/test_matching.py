"""search_by_projection against a plain-Python statement of its rule on random scenes."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from vslam.slam.frontend.matching import search_by_projection


def _reference(
    xy: np.ndarray, oc: np.ndarray, fdesc: np.ndarray, uv: np.ndarray, radius: np.ndarray,
    desc: np.ndarray, lo: np.ndarray, hi: np.ndarray, free: np.ndarray, fur: np.ndarray,
    ur: np.ndarray, th: int, ratio: float | None, any_level: bool,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The rule, one point at a time: candidates in the ball query's order, best/second by
    (distance, that order), th and ratio tests, then one point per feature (closest, first)."""
    tree = cKDTree(xy)
    best: dict[int, tuple[int, int]] = {}
    for p in range(uv.shape[0]):
        cands = []
        for f in tree.query_ball_point(uv[p], r=radius[p], return_sorted=False):
            if not (lo[p] <= oc[f] <= hi[p]) or not free[f]:
                continue
            if fur[f] >= 0 and abs(ur[p] - fur[f]) > radius[p]:
                continue
            d = int(np.unpackbits(desc[p] ^ fdesc[f]).sum())
            cands.append((d, len(cands), f))
        if not cands:
            continue
        cands.sort()
        d1, _, f1 = cands[0]
        if d1 > th:
            continue
        if ratio is not None and len(cands) > 1:
            d2, _, f2 = cands[1]
            if (any_level or oc[f2] == oc[f1]) and d1 > ratio * d2:
                continue
        if f1 not in best or d1 < best[f1][0]:
            best[f1] = (d1, p)
    fs = sorted(best)
    return (np.array([best[f][1] for f in fs], np.int64), np.array(fs, np.int64),
            np.array([best[f][0] for f in fs], np.int64))


def _scene(seed: int, n: int = 1200, m: int = 300) -> tuple[np.ndarray, ...]:
    """Features on a 752×480 image with few distinct descriptors (many equal distances)."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform([0, 0], [752, 480], (n, 2))
    oc = rng.integers(0, 8, n).astype(np.int32)
    base = rng.integers(0, 256, (4, 32), dtype=np.uint8)
    fdesc = base[rng.integers(0, 4, n)] ^ (rng.random((n, 32)) < 0.02).astype(np.uint8)
    uv = np.concatenate([xy[rng.integers(0, n, m - 20)] + rng.normal(0, 4, (m - 20, 2)),
                         rng.uniform(-100, 900, (20, 2))])  # some far outside the features
    desc = base[rng.integers(0, 4, m)]
    radius = rng.uniform(3, 40, m)
    lvl = rng.integers(0, 8, m)
    fur = np.where(rng.random(n) < 0.7, xy[:, 0] - rng.uniform(1, 30, n), -1.0)
    ur = uv[:, 0] - rng.uniform(1, 30, m)
    free = rng.random(n) < 0.9
    return xy, oc, fdesc, uv, radius, desc, lvl - 1, lvl + 1, free, fur, ur


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize(("th", "ratio", "any_level"),
                         [(100, None, False), (50, 0.8, False), (100, 0.9, True)])
def test_search_by_projection_follows_its_rule(seed: int, th: int, ratio: float | None,
                                               any_level: bool) -> None:
    xy, oc, fdesc, uv, radius, desc, lo, hi, free, fur, ur = _scene(seed)
    got = search_by_projection(xy, oc, fdesc, uv, radius, desc, lo, hi, feat_free=free,
                               feat_u_right=fur, u_right=ur, th=th, ratio=ratio,
                               ratio_any_level=any_level)
    want = _reference(xy, oc, fdesc, uv, radius, desc, lo, hi, free, fur, ur, th, ratio,
                      any_level)
    assert want[0].size > 30
    for g, w in zip(got, want, strict=True):
        np.testing.assert_array_equal(g, w)


def test_search_by_projection_without_right_coordinates_or_free_mask() -> None:
    """Optional arguments absent: every feature free, no right-image test."""
    xy, oc, fdesc, uv, radius, desc, lo, hi, _, _, ur = _scene(3)
    n = xy.shape[0]
    got = search_by_projection(xy, oc, fdesc, uv, radius, desc, lo, hi)
    want = _reference(xy, oc, fdesc, uv, radius, desc, lo, hi, np.ones(n, bool),
                      -np.ones(n), ur, 100, None, False)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_array_equal(g, w)


def test_search_by_projection_empty_and_single_feature() -> None:
    """No points or no features: empty; one feature: found only inside its radius."""
    d = np.zeros((1, 32), np.uint8)
    lv = np.zeros(1, np.int64)
    empty = search_by_projection(np.zeros((0, 2)), np.zeros(0, np.int32), np.zeros((0, 32),
                                 np.uint8), np.zeros((1, 2)), np.ones(1), d, lv, lv)
    assert all(a.size == 0 for a in empty)
    xy = np.array([[10.0, 10.0]])
    pts = np.array([[13.0, 14.0], [13.0, 14.1]])  # at exactly 5 px and just beyond
    pi, fi, dist = search_by_projection(xy, np.zeros(1, np.int32), d, pts, np.full(2, 5.0),
                                        np.zeros((2, 32), np.uint8), np.zeros(2, np.int64),
                                        np.zeros(2, np.int64))
    assert pi.tolist() == [0] and fi.tolist() == [0] and dist.tolist() == [0]
