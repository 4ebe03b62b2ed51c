"""Loop correction on a hand-built six-keyframe chain: the essential graph's initial guess (the
current group moved by the known correction), its tree / strong-covisibility / earlier-loop /
new-loop edges and their measurements computed by hand from the poses, the held root; the
optimisation (a consistent graph is a fixed point; a drifted chain closed on the truth is
pulled back to it); and the loop's point fusion counted by hand case by case."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from vslam.slam.backend.map import KeyFrame, Map
from vslam.slam.backend.pose_graph import EDGE_COVIS, EDGE_LOOP, EDGE_TREE
from vslam.slam.frontend.frame import Pyramid
from vslam.slam.places.loop_correction import EssentialGraph, essential_graph, fuse_loop_points
from vslam.slam.settings import Settings

F64 = NDArray[np.float64]


def se3(yaw_deg: float, t: tuple[float, float, float]) -> F64:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("y", yaw_deg, degrees=True).as_matrix()
    T[:3, 3] = t
    return T


def inv(T: F64) -> F64:
    return np.linalg.inv(T)


def keyframe(kf_id: int, T_wc: F64, n: int, seed: int = 0) -> KeyFrame:
    rng = np.random.default_rng(100 + kf_id + seed)
    return KeyFrame(
        id=kf_id, frame_index=kf_id, timestamp=float(kf_id), T_cw=inv(T_wc),
        xy=rng.uniform(0, 700, (n, 2)), octave=np.zeros(n, np.int32),
        angle=np.zeros(n, np.float32), descriptors=rng.integers(0, 256, (n, 32), np.uint8),
        u_right=np.full(n, -1.0), depth=np.full(n, -1.0), point_ids=np.full(n, -1, np.int64),
    )


#: Truth: six keyframes 1 m apart along x, turning 4° each.
TRUTH = np.stack([se3(4.0 * k, (float(k), 0.0, 0.1 * k)) for k in range(6)])


def chain_map(poses_wc: F64) -> Map:
    """Keyframes 0..5 at ``poses_wc``; 40 points shared by each consecutive pair, 20 more by
    0 and 2 (one covisibility edge of weight 20 outside the tree). Connections are updated in
    order, so the tree is the chain 0-1-2-3-4-5 (strongest earlier neighbour)."""
    mp = Map(Pyramid.from_settings(Settings()))
    shared = [((k, k + 1), 40) for k in range(5)] + [((0, 2), 20)]
    n_feat = {k: sum(c for pair, c in shared if k in pair) for k in range(6)}
    kfs = [keyframe(k, poses_wc[k], n_feat[k]) for k in range(6)]
    for kf in kfs:
        mp.add_keyframe(kf)
    used = dict.fromkeys(range(6), 0)
    rng = np.random.default_rng(0)
    for (a, b), c in shared:
        fa = np.arange(used[a], used[a] + c)
        fb = np.arange(used[b], used[b] + c)
        used[a] += c
        used[b] += c
        pid = mp.create_points(kfs[a], fa, rng.uniform(-5, 5, (c, 3)) + np.array([a, 0.0, 8.0]))
        mp.add_observations(kfs[b], fb, pid)
    for k in range(6):
        mp.update_connections(k)
    return mp


def test_chain_map_is_what_the_tests_assume() -> None:
    """The fixture itself: tree 0-1-2-3-4-5, covisibility weights 40 (chain) and 20 (0-2)."""
    mp = chain_map(TRUTH)
    assert mp.parent == {1: 0, 2: 1, 3: 2, 4: 3, 5: 4} and mp.root == 0
    assert mp.covis[0] == {1: 40, 2: 20} and mp.covis[5] == {4: 40}


def test_essential_graph_initial_guess_and_edges_by_hand() -> None:
    """Loop 5 -> 0 with kf 5's corrected pose T_new: corr = T_new·T_wc(5)⁻¹ moves the current
    group {5, 4} (5 and its covisible keyframes), the others keep their poses. Edges: the five
    tree edges (parent, child), the 0-2 covisibility edge (20 ≥ strong_covis 15, not a tree
    edge), the earlier loop 1-3 (a loop edge naming a missing keyframe is skipped), all
    measured T_i⁻¹T_j on the old poses; then loop group {0, 1, 2} × current group {5, 4},
    measured on the corrected guess. Keyframe 0 (the root) is held."""
    old = np.stack([se3(4.0 * k + 0.5 * k * k, (k * 1.02, 0.03 * k, 0.1 * k)) for k in range(6)])
    mp = chain_map(old)
    T_new = se3(21.0, (5.1, -0.2, 0.4))
    g = essential_graph(mp, mp.keyframes[5], 0, T_new, [(1, 3), (2, 99)], 15, 5)
    np.testing.assert_array_equal(g.kf_ids, np.arange(6))
    np.testing.assert_allclose(g.old_wc, old, atol=1e-12)
    corr = T_new @ inv(old[5])
    init = old.copy()
    init[[4, 5]] = corr @ old[[4, 5]]
    np.testing.assert_allclose(g.init_wc, init, atol=1e-12)
    np.testing.assert_allclose(g.init_wc[5], T_new, atol=1e-12)
    assert g.group == (5, 4) and (g.current_kf, g.loop_kf, g.fixed) == (5, 0, 0)
    want = [(k - 1, k, EDGE_TREE, old) for k in range(1, 6)]
    want += [(0, 2, EDGE_COVIS, old), (1, 3, EDGE_LOOP, old)]
    want += [(i, j, EDGE_LOOP, init) for i in (0, 1, 2) for j in (5, 4)]
    got = sorted(zip(g.ei.tolist(), g.ej.tolist(), g.kind.tolist(), range(len(g.ei)),
                     strict=True))
    assert [(i, j, k) for i, j, k, _ in got] == sorted((i, j, k) for i, j, k, _ in want)
    for i, j, k, e in got:
        poses = next(p for a, b, c, p in want if (a, b, c) == (i, j, k))
        np.testing.assert_allclose(g.rel[e], inv(poses[i]) @ poses[j], atol=1e-12)


def test_strong_covisibility_threshold_and_loop_group_size() -> None:
    """With strong_covis 21 the weight-20 edge 0-2 is left out; with group_neighbours 1 the
    loop group is 0 and its best neighbour 1 only (weight 40 over 20)."""
    mp = chain_map(TRUTH)
    g = essential_graph(mp, mp.keyframes[5], 0, TRUTH[5], [], 21, 1)
    assert EDGE_COVIS not in g.kind.tolist()
    loop_pairs = {(i, j) for i, j, k in zip(g.ei, g.ej, g.kind, strict=True) if k == EDGE_LOOP}
    assert loop_pairs == {(0, 5), (0, 4), (1, 5), (1, 4)}


def test_a_consistent_graph_is_a_fixed_point_of_the_optimisation() -> None:
    """No correction (T_new = the current pose): every edge agrees with the poses, so the
    optimised poses are the old ones; ``run`` is called once with the solver and the graph's
    arrays, and its answer is returned."""
    mp = chain_map(TRUTH)
    g = essential_graph(mp, mp.keyframes[5], 0, TRUTH[5], [(1, 3)], 15, 5)
    np.testing.assert_allclose(g.optimize(), TRUTH, atol=1e-6)
    calls = []

    def run(fn: object, *args: object) -> object:
        calls.append((fn, args))
        return fn(*args)  # type: ignore[operator]

    out = g.optimize(run)
    assert len(calls) == 1 and calls[0][1][0] is g.init_wc and calls[0][1][5] == g.fixed
    assert out.dtype == np.float64
    np.testing.assert_allclose(out, TRUTH, atol=1e-6)


def test_closing_a_drifted_chain_on_the_truth_pulls_it_back() -> None:
    """Keyframes 3-5 carry a rigid drift D (0.39 m, 3°): only the tree edge 2-3 measures it.
    The loop sets kf 5 to its true pose: the guess moves the group {4, 5} by D⁻¹ (back to the
    truth) and the six loop edges agree with the truth, so every keyframe tied to them ends
    within 3 cm of the truth where the drift was over 0.35 m; kf 3, held only by the tree
    edges 2-3 (drifted) and 3-4 (true), settles between them: its error at least halves."""
    D = se3(3.0, (0.3, 0.0, -0.25))
    est = TRUTH.copy()
    est[3:] = D @ TRUTH[3:]
    mp = chain_map(est)
    g = essential_graph(mp, mp.keyframes[5], 0, TRUTH[5], [], 15, 5)
    np.testing.assert_allclose(g.init_wc[[4, 5]], TRUTH[[4, 5]], atol=1e-12)
    new = g.optimize()
    before = np.linalg.norm(est[:, :3, 3] - TRUTH[:, :3, 3], axis=1)
    after = np.linalg.norm(new[:, :3, 3] - TRUTH[:, :3, 3], axis=1)
    assert before[3:].min() > 0.35
    assert after[[0, 1, 2, 4, 5]].max() < 0.03
    assert after[3] < 0.5 * before[3]
    np.testing.assert_allclose(new[0], TRUTH[0], atol=1e-9)  # the held root


def test_fuse_loop_points_case_by_case() -> None:
    """Matches (current, loop) covering each case: a different live point (fused: the current
    one dies, its other observers move to the loop one), a free feature (gains the loop
    point), the same point (nothing), a loop feature without a point (skipped), a loop point
    the current keyframe already sees elsewhere (skipped), a feature whose point died (free:
    gains). Returned count: 1 fused + 2 gained."""
    mp = Map(Pyramid.from_settings(Settings()))
    loop = keyframe(0, TRUTH[0], 6)
    other = keyframe(1, TRUTH[1], 4)
    cur = keyframe(2, TRUTH[2], 8)
    for kf in (loop, other, cur):
        mp.add_keyframe(kf)
    rng = np.random.default_rng(1)
    # loop points L0..L4 on loop features 0..4 (feature 5 has none)
    lp = mp.create_points(loop, np.arange(5), rng.uniform(-3, 3, (5, 3)) + np.array([0, 0, 8]))
    c0 = int(mp.create_points(cur, np.array([0]), np.array([[0.0, 0.0, 9.0]]))[0])
    c7 = int(mp.create_points(cur, np.array([7]), np.array([[1.0, 0.0, 9.0]]))[0])
    mp.add_observations(other, np.array([0]), np.array([c0]))  # another observer of C0
    mp.add_observations(cur, np.array([2, 6]), lp[[2, 4]])  # current sees L2 and L4
    mp.erase_points(np.array([c7]))  # feature 7's point is dead
    matches = np.array([[0, 0], [1, 1], [2, 2], [3, 5], [4, 4], [7, 3]])
    n = fuse_loop_points(mp, cur, loop, matches)
    assert n == 3
    np.testing.assert_array_equal(cur.point_ids, [lp[0], lp[1], lp[2], -1, -1, -1, lp[4],
                                                  lp[3]])
    assert not mp.alive[c0] and mp.alive[lp].all()
    assert other.point_ids[0] == lp[0]
    kfs, pts = mp.observations(lp[[0, 1, 3]])
    assert sorted(zip(kfs.tolist(), pts.tolist(), strict=True)) == sorted(
        [(0, lp[0]), (1, lp[0]), (2, lp[0]), (0, lp[1]), (2, lp[1]), (0, lp[3]), (2, lp[3])])


def test_essential_graph_is_a_frozen_snapshot() -> None:
    """The graph holds copies: moving a keyframe of the map afterwards changes nothing in it
    (it is optimised outside the map lock)."""
    mp = chain_map(TRUTH)
    g = essential_graph(mp, mp.keyframes[5], 0, TRUTH[5], [], 15, 5)
    assert isinstance(g, EssentialGraph)
    before = g.old_wc.copy()
    mp.keyframes[3].T_cw = inv(se3(40.0, (9.0, 9.0, 9.0)))
    np.testing.assert_array_equal(g.old_wc, before)
    with pytest.raises(AttributeError):
        g.fixed = 3  # type: ignore[misc]
