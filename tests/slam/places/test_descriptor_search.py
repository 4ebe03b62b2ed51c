"""Loop-verification descriptor search against brute force in numpy: mutual ratio-test matches
(OpenCV path without nodes, dense path with vocabulary nodes) and the best keypoint within an
octave-scaled radius, with hand-built boundary cases (radius and Hamming bars are inclusive,
ties go to the lowest index, the ratio test runs within a node).

(``test_loop_verify.py`` checks a permuted-copy match set, a node split that removes every
match and a loop brute force of ``best_within_radius`` at one parameter set.)"""

from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray

from vslam.slam.places.descriptor_search import best_within_radius, match_descriptors


def flip(desc: NDArray[np.uint8], n_bits: NDArray[np.int64] | int,
         rng: np.random.Generator) -> NDArray[np.uint8]:
    """Each row with ``n_bits`` (per row or one for all) distinct random bits flipped."""
    bits = np.unpackbits(np.atleast_2d(desc), axis=1)
    n = np.broadcast_to(np.asarray(n_bits), (len(bits),))
    for i, k in enumerate(n):
        cols = rng.choice(256, int(k), replace=False)
        bits[i, cols] ^= 1
    return np.packbits(bits, axis=1)


def naive_hamming(a: NDArray[np.uint8], b: NDArray[np.uint8]) -> NDArray[np.int64]:
    return np.unpackbits(a[:, None, :] ^ b[None, :, :], axis=2).sum(axis=2).astype(np.int64)


def reference_matches(a: NDArray[np.uint8], b: NDArray[np.uint8], max_distance: int,
                      ratio: float, nodes_a: NDArray | None = None,
                      nodes_b: NDArray | None = None) -> set[tuple[int, int]]:
    """The rule, one query at a time: among b under the same node, the nearest (d1) and the
    second nearest (d2, inf if none); keep (i, j) if d1 <= max_distance, d1 < ratio·d2 and i is
    the nearest a of j (under j's node)."""
    d = naive_hamming(a, b).astype(float)
    if nodes_a is not None and nodes_b is not None:
        d[nodes_a[:, None] != nodes_b[None, :]] = np.inf
    out = set()
    for i in range(len(a)):
        order = np.argsort(d[i], kind="stable")
        j = int(order[0])
        d1 = d[i, j]
        d2 = d[i, order[1]] if len(order) > 1 else np.inf
        if d1 <= max_distance and d1 < ratio * d2 and int(np.argmin(d[:, j])) == i:
            out.add((i, j))
    return out


def _pairs(m: NDArray[np.int64]) -> set[tuple[int, int]]:
    assert m.shape[1] == 2 and m.dtype == np.int64
    return {(int(i), int(j)) for i, j in m}


def _scene(seed: int) -> tuple[NDArray[np.uint8], NDArray[np.uint8]]:
    """80 queries, 110 targets: 60 targets are copies of queries with 0–70 bits flipped (some
    beyond the bar), 10 queries have a second close target (ratio test), 10 queries are near
    copies of other queries (not mutual), the rest unrelated."""
    rng = np.random.default_rng(seed)
    a = rng.integers(0, 256, (80, 32), dtype=np.uint8)
    a[70:] = flip(a[:10], 4, rng)  # near-duplicate queries of 0..9
    b = rng.integers(0, 256, (110, 32), dtype=np.uint8)
    b[:60] = flip(a[:60], rng.integers(0, 71, 60), rng)
    b[60:70] = flip(a[20:30], 12, rng)  # second candidates of queries 20..29
    return a, b


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize(("max_distance", "ratio"), [(50, 0.75), (30, 0.9), (70, 0.6)])
def test_match_descriptors_equal_brute_force_on_both_paths(seed: int, max_distance: int,
                                                           ratio: float) -> None:
    """Without nodes (OpenCV's matcher) and with one node for every feature (the dense
    matrix), the matches are the brute-force rule's; all three outcomes occur."""
    a, b = _scene(seed)
    want = reference_matches(a, b, max_distance, ratio)
    got_bf = _pairs(match_descriptors(a, b, max_distance, ratio))
    got_dense = _pairs(match_descriptors(a, b, max_distance, ratio, np.zeros(80, np.int32),
                                         np.zeros(110, np.int32)))
    assert got_bf == want and got_dense == want
    assert 10 < len(want) < 60  # some queries fail the bar, the ratio test or mutuality


def test_node_restriction_compares_only_within_a_node() -> None:
    """Per-node matching equals the brute force with cross-node distances removed; the ratio
    test sees only the node's candidates: a query whose partner has a near twin matches only
    when the twin is under another node."""
    rng = np.random.default_rng(3)
    a, b = _scene(3)
    na = rng.integers(0, 4, 80).astype(np.int32)
    nb = rng.integers(0, 4, 110).astype(np.int32)
    nb[:60] = na[:60]  # true partners share the node
    got = _pairs(match_descriptors(a, b, 50, 0.75, na, nb))
    assert got == reference_matches(a, b, 50, 0.75, na, nb)
    q = rng.integers(0, 256, (1, 32), dtype=np.uint8)
    pair = np.vstack([flip(q, 3, rng), flip(q, 4, rng)])  # d1 = 3, d2 <= 7: 3 < 0.75·d2 iff d2 > 4
    d = naive_hamming(q, pair)[0]
    assert not d[0] < 0.75 * d[1]  # together they fail the ratio test
    assert len(match_descriptors(q, pair, nodes_a=np.array([0]), nodes_b=np.array([0, 0]))) == 0
    apart = match_descriptors(q, pair, nodes_a=np.array([0]), nodes_b=np.array([0, 1]))
    np.testing.assert_array_equal(apart, [[0, 0]])


def test_max_distance_is_inclusive_and_empty_inputs_give_no_matches() -> None:
    """A lone pair at Hamming distance exactly max_distance matches, one bit more does not
    (both paths); no queries or no targets: an empty (0, 2) array."""
    rng = np.random.default_rng(4)
    a = rng.integers(0, 256, (1, 32), dtype=np.uint8)
    b = np.vstack([flip(a, 20, rng), np.bitwise_not(a)])  # second candidate 256 bits away
    for nodes in ((None, None), (np.zeros(1, np.int32), np.zeros(2, np.int32))):
        np.testing.assert_array_equal(match_descriptors(a, b, 20, 0.75, *nodes), [[0, 0]])
        assert len(match_descriptors(a, b, 19, 0.75, *nodes)) == 0
    for x, y in ((a[:0], b), (a, b[:0])):
        m = match_descriptors(x, y)
        assert m.shape == (0, 2) and m.dtype == np.int64


def dense_best_within_radius(uv_p: NDArray, d_src: NDArray, uv_d: NDArray, octave: NDArray,
                             d_dst: NDArray, radius: float, scale: float,
                             max_h: int) -> NDArray[np.int64]:
    """The full N×M distance and Hamming matrices: admissible = within radius·scale^octave and
    Hamming <= max_h; pick the lowest Hamming, then the lowest destination index."""
    r = radius * scale ** octave.astype(float)
    inside = ((uv_p[:, None, :] - uv_d[None, :, :]) ** 2).sum(2) <= r[None, :] ** 2
    ham = naive_hamming(d_src, d_dst)
    key = np.where(inside & (ham <= max_h), ham * len(uv_d) + np.arange(len(uv_d)), np.iinfo(
        np.int64).max)
    best = np.argmin(key, axis=1) if len(uv_d) else np.zeros(len(uv_p), np.int64)
    has = (key.min(axis=1) < np.iinfo(np.int64).max) if len(uv_d) else np.zeros(len(uv_p), bool)
    return np.where(has, best, -1)


@pytest.mark.parametrize(("radius", "scale", "max_h"), [(4.0, 2.0, 30), (10.0, 1.0, 80),
                                                        (3.0, 1.5, 256)])
def test_best_within_radius_equals_dense_matrices(radius: float, scale: float,
                                                  max_h: int) -> None:
    """Against the dense-matrix statement on integer pixels (exact distance ties on the
    radius) with repeated descriptors (exact Hamming ties), at several radius/scale/bar
    settings."""
    rng = np.random.default_rng(int(radius * 10 + max_h))
    n, m = 150, 200
    uv_p = np.round(rng.uniform(0, 100, (n, 2)))  # some beyond every keypoint
    uv_d = np.round(rng.uniform(0, 80, (m, 2)))
    base = rng.integers(0, 256, (6, 32), dtype=np.uint8)
    d_src = base[rng.integers(0, 6, n)]
    d_dst = flip(base[rng.integers(0, 6, m)], rng.integers(0, 40, m), rng)
    octave = rng.integers(0, 4, m)
    got = best_within_radius(uv_p, d_src, uv_d, octave, d_dst, radius, scale, max_h)
    want = dense_best_within_radius(uv_p, d_src, uv_d, octave, d_dst, radius, scale, max_h)
    np.testing.assert_array_equal(got, want)
    assert (want >= 0).sum() > 20 and (want < 0).sum() > 0


def test_best_within_radius_boundaries_by_hand() -> None:
    """One source at the origin. Keypoint 0 at (6, 8), 10 px away, octave 1 with radius 5 and
    scale 2 (r = 10: on the circle, admitted); keypoint 1 at (0, 5.01), octave 0 (r = 5: just
    outside); keypoint 2 at (3, 4), octave 0 (5 px: on the circle) with the same Hamming
    distance as keypoint 0 but a higher index; keypoint 3 inside with Hamming one above the
    bar."""
    rng = np.random.default_rng(5)
    src = rng.integers(0, 256, (1, 32), dtype=np.uint8)
    dst = np.vstack([flip(src, 10, rng), src, flip(src, 10, rng), flip(src, 21, rng)])
    uv_d = np.array([[6.0, 8.0], [0.0, 5.01], [3.0, 4.0], [1.0, 1.0]])
    octave = np.array([1, 0, 0, 0])
    got = best_within_radius(np.zeros((1, 2)), src, uv_d, octave, dst, 5.0, 2.0, 20)
    np.testing.assert_array_equal(got, [0])  # 1 is outside; 0 and 2 tie; 3 is over the bar
    only2 = best_within_radius(np.zeros((1, 2)), src, uv_d[1:], octave[1:], dst[1:], 5.0, 2.0,
                               20)
    np.testing.assert_array_equal(only2, [1])  # keypoint 2 of the full list
    only3 = best_within_radius(np.zeros((1, 2)), src, uv_d[3:], octave[3:], dst[3:], 5.0, 2.0,
                               20)
    np.testing.assert_array_equal(only3, [-1])
    assert best_within_radius(np.zeros((1, 2)), src, uv_d[3:], octave[3:], dst[3:], 5.0, 2.0,
                              21)[0] == 0
    empty = best_within_radius(np.zeros((2, 2)), np.vstack([src, src]), uv_d[:0], octave[:0],
                               dst[:0], 5.0, 2.0, 20)
    np.testing.assert_array_equal(empty, [-1, -1])
    assert best_within_radius(np.zeros((0, 2)), src[:0], uv_d, octave, dst, 5.0, 2.0,
                              20).shape == (0,)
