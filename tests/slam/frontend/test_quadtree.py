"""ORB-SLAM's quadtree distribution (vslam.slam.frontend.quadtree) on hand-built trees whose
splits are worked out on paper, and its per-level form: level independence, the per-level
budget (reached, overshot by at most 3 nodes) and the strongest corner of a level surviving.
(The single-level distribution against a literal re-implementation is in test_features.py.)"""

from __future__ import annotations

import numpy as np

from vslam.slam.frontend.quadtree import distribute_quadtree, distribute_quadtree_levels


def _arr(*v: float) -> np.ndarray:
    return np.array(v)


# Level A: a 64×64 rectangle (one root: round(64/64) = 1). The root splits at x = y = 32 into
# four quadrants; each quadrant holds three corners, so the first (always full) round makes
# exactly 4 nodes = the budget and stops: the strongest corner of each quadrant is kept.
A_X = _arr(5, 20, 10, 40, 60, 50, 3, 25, 12, 45, 33, 60)
A_Y = _arr(5, 8, 25, 2, 10, 30, 40, 63, 50, 40, 60, 33)
A_R = _arr(1, 7, 3, 9, 2, 4, 5, 5.5, 1, 2, 3, 8)
#          TL: 1 (7)  TR: 3 (9)  BL: 7 (5.5)  BR: 11 (8)
A_KEEP = [1, 3, 7, 11]


def test_first_round_keeps_the_strongest_corner_of_each_quadrant() -> None:
    """Budget 4, one root with 3 corners per quadrant: one split, the best of each quadrant."""
    got = distribute_quadtree(A_X.astype(int), A_Y.astype(int), A_R, 64, 64, 4)
    assert got.tolist() == A_KEEP


# Level B: a 128×64 rectangle: round(128/64) = 2 roots of 64 px. Left root: two corners in its
# top-left quadrant (x, y < 32) and one in its bottom-right; right root: one corner. Budget 3:
# the left root splits into 2 non-empty children, the right root (1 corner) does not: 3 nodes.
B_X = _arr(4, 20, 50, 100)
B_Y = _arr(4, 20, 50, 10)
B_R = _arr(3, 6, 1, 2)
B_KEEP = [1, 2, 3]


def test_two_roots_and_empty_children_dropped() -> None:
    """Two side-by-side roots; a split drops empty children; the budget is met exactly."""
    got = distribute_quadtree(B_X.astype(int), B_Y.astype(int), B_R, 128, 64, 3)
    assert got.tolist() == B_KEEP


def test_overshooting_round_splits_the_most_populated_node_first() -> None:
    """64×64, budget 5. Round 1 gives quadrants holding 3, 2, 1, 1 corners (4 nodes); a full
    round 2 would make 4 + 3·2 > 5, so only the 3-corner node splits (into 3): 6 nodes, and
    the 2-corner node keeps only its stronger corner."""
    x = np.array([5, 20, 5, 40, 50, 10, 50])
    y = np.array([5, 5, 20, 10, 12, 50, 50])
    r = np.array([1.0, 1.0, 1.0, 3.0, 8.0, 1.0, 1.0])
    got = distribute_quadtree(x, y, r, 64, 64, 5)
    assert got.tolist() == [0, 1, 2, 4, 5, 6]  # corner 3 (weaker of the TR pair) dropped
    # had the 2-corner node split first, both of its corners would have survived instead
    assert 3 not in got.tolist()


def test_corners_at_one_pixel_keep_the_first_of_equal_responses() -> None:
    """Two corners at the same pixel cannot be separated (a round that adds no node ends the
    level): the stronger survives, or the lower index among equal responses."""
    x = np.array([10, 10, 50, 10, 50])
    y = np.array([10, 10, 10, 50, 50])
    for resp, kept in (([2.0, 5.0, 1, 1, 1], 1), ([4.0, 4.0, 1, 1, 1], 0)):
        got = distribute_quadtree(x, y, np.array(resp), 64, 64, 100)
        assert got.tolist() == sorted([kept, 2, 3, 4])


def test_levels_are_independent_trees() -> None:
    """Levels A and B in one call (B's corners listed first) keep each level's own answer,
    though the two levels' corners overlap in the image."""
    x = np.concatenate([B_X, A_X]).astype(int)
    y = np.concatenate([B_Y, A_Y]).astype(int)
    r = np.concatenate([B_R, A_R])
    level = np.array([1] * B_X.size + [0] * A_X.size)
    got = distribute_quadtree_levels(
        x, y, r, level, np.array([64, 128]), np.array([64, 64]), np.array([4, 3])
    )
    expect = sorted(B_KEEP + [B_X.size + k for k in A_KEEP])
    assert got.tolist() == expect
    assert got.dtype == np.int64


def test_level_budgets_are_met_and_the_best_corner_of_each_level_survives() -> None:
    """Dense random corners on 4 levels of shrinking size: each level keeps between its budget
    and budget + 3 corners (the last split adds at most 3 nodes) and its strongest corner."""
    rng = np.random.default_rng(7)
    widths, heights = np.array([640, 533, 444, 370]), np.array([480, 400, 333, 278])
    budgets = np.array([120, 90, 70, 50])
    xs, ys, rs, ls = [], [], [], []
    for lev, (w, h) in enumerate(zip(widths, heights, strict=True)):
        flat = rng.choice(w * h, 1500, replace=False)  # distinct pixels, as FAST returns
        xs.append(flat % w)
        ys.append(flat // w)
        rs.append(rng.uniform(0, 100, flat.size))
        ls.append(np.full(flat.size, lev))
    x, y, r, lev = (np.concatenate(v) for v in (xs, ys, rs, ls))
    got = distribute_quadtree_levels(x, y, r, lev, widths, heights, budgets)
    per_level = np.bincount(lev[got], minlength=4)
    assert np.all(per_level >= budgets) and np.all(per_level <= budgets + 3), per_level
    for k in range(4):
        on = np.flatnonzero(lev == k)
        assert on[np.argmax(r[on])] in set(got.tolist())
    # every level alone gives the same corners as in the joint call
    for k in range(4):
        on = np.flatnonzero(lev == k)
        alone = distribute_quadtree(x[on], y[on], r[on], widths[k], heights[k], budgets[k])
        np.testing.assert_array_equal(on[alone], got[lev[got] == k])


def test_large_budget_keeps_everything_and_empty_levels_are_skipped() -> None:
    """A 4×4 grid of corners, one per 16-px cell of a 64×64 level, with a budget of 500: two
    full rounds (4 nodes, then 16 single-corner nodes) keep every corner; a level without
    corners and an empty input keep nothing."""
    gx, gy = np.meshgrid(8 + 16 * np.arange(4), 8 + 16 * np.arange(4))
    x, y = gx.ravel(), gy.ravel()
    lev = np.full(16, 2)  # only level 2 has corners
    resp = np.random.default_rng(8).uniform(size=16)
    side = np.full(3, 64)
    got = distribute_quadtree_levels(x, y, resp, lev, side, side, np.full(3, 500))
    assert got.tolist() == list(range(16))
    empty = distribute_quadtree(np.zeros(0, int), np.zeros(0, int), np.zeros(0), 64, 64, 10)
    assert empty.size == 0 and empty.dtype == np.int64
