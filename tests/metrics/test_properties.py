"""Property tests of the metrics (hypothesis) and checks against plain re-statements of evo's
definitions (straightforward loops written from evo's documented behaviour, used as truth)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from vslam.errors import AlignmentError, AssociationError
from vslam.metrics import (
    AssociationSettings,
    align_trajectory,
    ape,
    associate,
    error_stats,
    kitti_drift,
    matching_time_indices,
    pairs_by_index,
    pairs_by_path,
    rpe,
    umeyama,
)
from vslam.trajectory import Trajectory

seeds = st.integers(min_value=0, max_value=2**32 - 1)


def random_traj(rng: np.random.Generator, n: int = 60, step: float = 0.5) -> Trajectory:
    """A wiggly random-walk trajectory with random orientations, stamps 0.1 s apart."""
    p = np.cumsum(rng.normal(scale=step, size=(n, 3)), axis=0)
    q = Rotation.random(n, random_state=int(rng.integers(2**31))).as_quat()
    return Trajectory(np.arange(n) * 0.1, p, q, name="rand")


def random_sim3(rng: np.random.Generator, scale: bool) -> tuple[np.ndarray, np.ndarray, float]:
    r = Rotation.random(random_state=int(rng.integers(2**31))).as_matrix()
    t = rng.normal(scale=10.0, size=3)
    s = float(rng.uniform(0.2, 5.0)) if scale else 1.0
    return r, t, s


@settings(max_examples=40, deadline=None)
@given(seeds, st.booleans())
def test_alignment_recovers_random_se3_sim3(seed: int, with_scale: bool) -> None:
    """est = (random similarity)⁻¹ of ref: alignment recovers it and APE drops to ~0."""
    rng = np.random.default_rng(seed)
    ref = random_traj(rng)
    r, t, s = random_sim3(rng, with_scale)
    # est such that ref = s·R·est + t
    est_p = (ref.positions - t) @ r / s
    est = Trajectory(ref.timestamps, est_p,
                     (Rotation.from_matrix(r).inv() * ref.rotations).as_quat())
    method = "sim3" if with_scale else "se3"
    aligned, al = align_trajectory(est, ref, method)
    np.testing.assert_allclose(al.rotation, r, atol=1e-9)
    np.testing.assert_allclose(al.translation, t, atol=1e-7)
    assert al.scale == pytest.approx(s, rel=1e-9)
    np.testing.assert_allclose(aligned.positions, ref.positions, atol=1e-7)
    res = ape(ref, est, align=method, relation="rot-deg")
    assert res.stats.max < 1e-6
    assert res.aligned_estimate is not None and res.reference is not None
    np.testing.assert_allclose(res.aligned_estimate.positions, res.reference.positions, atol=1e-7)


@settings(max_examples=30, deadline=None)
@given(seeds)
def test_posyaw_recovers_yaw_and_translation(seed: int) -> None:
    """A pure yaw + 3-D shift is recovered exactly by the 4-DoF alignment."""
    rng = np.random.default_rng(seed)
    ref = random_traj(rng)
    yaw = float(rng.uniform(-np.pi, np.pi))
    rz = Rotation.from_euler("z", yaw).as_matrix()
    t = rng.normal(size=3) * 5
    est = ref.transform(rz.T, -rz.T @ t)  # ref = Rz·est + t
    _, al = align_trajectory(est, ref, "posyaw")
    np.testing.assert_allclose(al.rotation, rz, atol=1e-9)
    np.testing.assert_allclose(al.translation, t, atol=1e-8)


def test_posyaw_is_least_squares_over_yaw() -> None:
    """With noise, no other yaw gives a smaller squared error than the 4-DoF solution."""
    rng = np.random.default_rng(3)
    ref = random_traj(rng)
    est = ref.transform(Rotation.from_euler("z", 0.7).as_matrix(), [1, 2, 3])
    est = Trajectory(est.timestamps, est.positions + rng.normal(scale=0.3, size=(60, 3)),
                     est.quaternions)
    aligned, _ = align_trajectory(est, ref, "posyaw")
    best = float(np.sum((aligned.positions - ref.positions) ** 2))
    for yaw in np.linspace(-np.pi, np.pi, 721):
        rz = Rotation.from_euler("z", yaw).as_matrix()
        p = est.positions @ rz.T
        p += ref.positions.mean(axis=0) - p.mean(axis=0)
        assert float(np.sum((p - ref.positions) ** 2)) >= best - 1e-9


@settings(max_examples=30, deadline=None)
@given(seeds, st.sampled_from(["trans", "rot-deg", "rot-rad", "rot-part", "full"]),
       st.sampled_from(["none", "se3", "sim3", "origin", "posyaw"]))
def test_ape_of_trajectory_against_itself_is_zero(seed: int, relation: str, align: str) -> None:
    rng = np.random.default_rng(seed)
    t = random_traj(rng)
    res = ape(t, t, relation=relation, align=align)
    assert res.stats.max == pytest.approx(0.0, abs=1e-6)
    assert res.stats.pairs == len(t)


@settings(max_examples=30, deadline=None)
@given(seeds, st.sampled_from([("frames", 3.0), ("m", 2.0), ("deg", 60.0)]), st.booleans(),
       st.sampled_from(["trans", "rot-deg", "full"]))
def test_rpe_invariant_to_global_rigid_transform(seed: int, unit_delta: tuple[str, float],
                                                 all_pairs: bool, relation: str) -> None:
    """Moving the whole estimate (or reference) by one rigid transform leaves RPE unchanged."""
    rng = np.random.default_rng(seed)
    ref = random_traj(rng)
    noise = Trajectory(ref.timestamps, rng.normal(scale=0.05, size=(60, 3)),
                       Rotation.from_rotvec(rng.normal(scale=0.02, size=(60, 3))).as_quat())
    est = ref.compose(noise)
    unit, delta = unit_delta
    base = rpe(ref, est, relation=relation, delta=delta, unit=unit, all_pairs=all_pairs)
    r, t, _ = random_sim3(rng, scale=False)
    moved = rpe(ref, est.transform(r, t), relation=relation, delta=delta, unit=unit,
                all_pairs=all_pairs)
    np.testing.assert_array_equal(moved.pairs, base.pairs)
    np.testing.assert_allclose(moved.errors, base.errors, rtol=1e-7, atol=1e-9)
    moved_ref = rpe(ref.transform(r, t), est, relation=relation, delta=delta, unit=unit,
                    all_pairs=all_pairs)
    np.testing.assert_allclose(moved_ref.errors, base.errors, rtol=1e-7, atol=1e-9)


def _evo_rule_matching(s1: np.ndarray, s2: np.ndarray, max_diff: float) -> list[tuple[int, int]]:
    """Nearest stamp per s1 element by plain loop (ties → earlier stamp, first of duplicates
    beaten by the later one on exact equality as evo's side='right' search does)."""
    out = []
    for i, a in enumerate(s1):
        d = np.abs(s2 - a)
        m = d.min()
        if m > max_diff:
            continue
        cands = np.nonzero(d == m)[0]
        below = [c for c in cands if s2[c] <= a]
        # exact hits / equal distances: evo prefers the lower neighbour, i.e. the last stamp <= a
        j = int(below[-1]) if below else int(cands[0])
        out.append((i, j))
    return out


@settings(max_examples=60, deadline=None)
@given(seeds, st.floats(0.001, 0.2))
def test_matching_equals_loop_definition(seed: int, max_diff: float) -> None:
    rng = np.random.default_rng(seed)
    s2 = np.sort(np.round(rng.uniform(0, 5, size=80), 2))  # rounding makes duplicates/ties
    s1 = np.round(rng.uniform(-0.5, 5.5, size=40), 3)
    i1, i2 = matching_time_indices(s1, s2, max_diff)
    assert list(zip(i1.tolist(), i2.tolist(), strict=True)) == _evo_rule_matching(s1, s2,
                                                                                   max_diff)


def test_unsorted_stamps_use_linear_search() -> None:
    s2 = np.array([3.0, 1.0, 2.0, 1.0])
    i1, i2 = matching_time_indices(np.array([1.004, 2.0, 9.0]), s2, 0.01)
    assert i1.tolist() == [0, 1] and i2.tolist() == [1, 2]  # first of the equal minima


def test_association_pairs_shorter_into_longer_with_offset() -> None:
    unit_q = np.tile([0, 0, 0, 1.0], (100, 1))
    long_ = Trajectory(np.arange(100) * 0.01, np.zeros((100, 3)), unit_q)
    short = Trajectory(np.array([0.1017, 0.5, 2.0]) - 0.2, np.zeros((3, 3)),
                       np.tile([0, 0, 0, 1.0], (3, 1)))
    a = associate(long_, short, AssociationSettings(max_diff=0.004, t_offset=0.2))
    assert a.est_indices.tolist() == [0, 1] and a.ref_indices.tolist() == [10, 50]
    far = Trajectory(short.timestamps + 50.0, short.positions, short.quaternions)
    with pytest.raises(AssociationError, match="no overlapping timestamps"):
        associate(long_, far)


def test_interpolation_is_linear_between_poses() -> None:
    ref = Trajectory(np.array([0.0, 1.0, 2.0]), np.array([[0, 0, 0], [1, 0, 0], [3, 0, 0.0]]),
                     Rotation.from_euler("z", [[0], [90], [90]], degrees=True).as_quat())
    est = Trajectory(np.array([0.5, 1.5]), np.zeros((2, 3)), np.tile([0, 0, 0, 1.0], (2, 1)))
    a = associate(ref, est, AssociationSettings(max_diff=0.6, method="interpolate"))
    np.testing.assert_allclose(a.ref.positions[:, 0], [0.5, 2.0])
    np.testing.assert_allclose(a.ref.rotations.as_euler("xyz", degrees=True)[:, 2], [45, 90])


def _evo_rule_path_pairs(p: np.ndarray, delta: float) -> list[tuple[int, int]]:
    """Consecutive pairs by path: accumulate from the last chosen pose, restart at 0."""
    ids, cur = [0], 0.0
    for i in range(1, len(p)):
        cur += float(np.linalg.norm(p[i] - p[i - 1]))
        if cur >= delta:
            ids.append(i)
            cur = 0.0
    return list(itertools.pairwise(ids))


def _evo_rule_path_all_pairs(p: np.ndarray, delta: float, tol: float) -> list[tuple[int, int]]:
    d = np.concatenate([[0.0], np.cumsum(np.linalg.norm(p[:-1] - p[1:], axis=1))])
    out = []
    for i in range(d.size - 1):
        rest = d[i + 1:] - d[i]
        c = int(np.argmin(np.abs(rest - delta)))
        if abs(rest[c] - delta) <= tol:
            out.append((i, c + i + 1))
    return out


@settings(max_examples=40, deadline=None)
@given(seeds, st.floats(0.3, 6.0), st.booleans())
def test_path_pairs_equal_loop_definition(seed: int, delta: float, stops: bool) -> None:
    rng = np.random.default_rng(seed)
    steps = rng.exponential(0.4, size=(150, 3))
    if stops:  # standing still: repeated positions give equal path distances (ties)
        steps[rng.random(150) < 0.3] = 0.0
    p = np.cumsum(steps, axis=0)
    assert pairs_by_path(p, delta, 0.1 * delta).tolist() == [list(x) for x in
                                                             _evo_rule_path_pairs(p, delta)]
    got = pairs_by_path(p, delta, 0.1 * delta, all_pairs=True).tolist()
    assert got == [list(x) for x in _evo_rule_path_all_pairs(p, delta, 0.1 * delta)]


def test_index_pairs() -> None:
    assert pairs_by_index(7, 3).tolist() == [[0, 3], [3, 6]]
    assert pairs_by_index(5, 3, all_pairs=True).tolist() == [[0, 3], [1, 4]]


def test_rpe_single_known_error() -> None:
    """One pair whose estimate over-shoots by 0.5 m along the motion: RPE trans = 0.5."""
    q = np.tile([0, 0, 0, 1.0], (2, 1))
    ref = Trajectory(np.array([0.0, 1.0]), np.array([[0, 0, 0], [2.0, 0, 0]]), q)
    est = Trajectory(np.array([0.0, 1.0]), np.array([[0, 0, 0], [2.5, 0, 0]]), q)
    assert rpe(ref, est).stats.rmse == pytest.approx(0.5)


def test_stats_match_definitions() -> None:
    e = np.array([1.0, 2.0, 2.0, 5.0])
    s = error_stats(e)
    assert s.rmse == pytest.approx(np.sqrt(34 / 4)) and s.sse == 34.0
    assert s.median == 2.0 and s.std == pytest.approx(np.sqrt(np.mean((e - 2.5) ** 2)))
    assert (s.min, s.max, s.mean, s.pairs) == (1.0, 5.0, 2.5, 4)


def test_too_few_poses_to_align() -> None:
    t = random_traj(np.random.default_rng(0), n=2)
    with pytest.raises(AlignmentError, match="too few poses"):
        align_trajectory(t, t, "se3")
    still = Trajectory(np.arange(5.0), np.zeros((5, 3)), np.tile([0, 0, 0, 1.0], (5, 1)))
    with pytest.raises(AlignmentError, match="degenerate"):
        align_trajectory(still, still, "sim3")


def test_umeyama_reflection_guard() -> None:
    """A mirrored point set still yields a proper rotation (det +1)."""
    rng = np.random.default_rng(1)
    x = rng.normal(size=(20, 3))
    r, _, _ = umeyama(x, x * np.array([1, 1, -1]))
    assert np.linalg.det(r) == pytest.approx(1.0)


def test_kitti_drift_of_scaled_straight_line() -> None:
    """An estimate 1 % too long on a straight 1 km line has 1 % drift and 0 deg/100 m."""
    n = 1001
    p = np.column_stack([np.arange(n) * 1.0, np.zeros(n), np.zeros(n)])
    q = np.tile([0, 0, 0, 1.0], (n, 1))
    ref = Trajectory(np.arange(n) * 0.1, p, q)
    est = Trajectory(np.arange(n) * 0.1, p * 1.01, q)
    res = kitti_drift(ref, est, association=AssociationSettings(method="index"))
    # devkit: a segment of L m ends at the first frame *beyond* start + L, i.e. L + 1 m here,
    # and start frames are every 10th frame: errors 1 % · (L+1)/L averaged over all segments.
    lengths = np.arange(100, 900, 100)
    counts = np.array([len(range(0, n - L - 1, 10)) for L in lengths])
    want = float(np.sum(counts * (lengths + 1) / lengths) / counts.sum())
    assert res.per_length_segments == tuple(int(c) for c in counts)
    assert res.translational_pct == pytest.approx(want, rel=1e-9)
    assert res.rotational_deg_per_100m == pytest.approx(0.0, abs=1e-9)
