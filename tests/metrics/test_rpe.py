"""vslam.metrics.rpe: relative pose error of estimates with a known per-step drift.

Truth: closed forms — an estimate that over-travels 10 % per step has RPE 0.1·δ over δ
frames; one that turns an extra ε per step has rotational RPE δ·ε and a translational RPE
given by trigonometric sums; a scaled estimate has half-chord errors on a circle and 0 after
Sim(3). Every relation equals evo's E = (Q_i⁻¹Q_j)⁻¹(P_i⁻¹P_j) computed with numpy 4×4
matrices, and the angle pair search equals a plain loop over evo's rules. Path pairs, index
pairs, rigid-transform invariance and one single-pair case are in
tests/metrics/test_properties.py, the evo reference numbers in tests/metrics/test_reference.py.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vslam.errors import AssociationError, SettingsError
from vslam.metrics import pairs_by_angle, pairs_by_index, pairs_by_path, rpe, rpe_errors
from vslam.metrics.ape import RELATIONS
from vslam.metrics.rpe import pairs_by_accumulation
from vslam.trajectory import Trajectory

N = 30
UNIT_Q = np.tile([0.0, 0.0, 0.0, 1.0], (N, 1))


def _line(step: float, n: int = N) -> Trajectory:
    """A straight path along x, ``step`` m per pose, identity orientations."""
    p = np.column_stack([np.arange(n) * step, np.zeros(n), np.zeros(n)])
    return Trajectory(np.arange(n) * 0.1, p, UNIT_Q[:n], name=f"line{step}")


def _turning(eps: float, n: int = N) -> Trajectory:
    """1 m forward in the body frame, then a yaw of ``eps`` rad, at every step (dead
    reckoning with a constant heading drift): pose k has yaw k·ε."""
    yaw = np.arange(n) * eps
    steps = np.column_stack([np.cos(yaw), np.sin(yaw), np.zeros(n)])
    p = np.vstack([np.zeros(3), np.cumsum(steps[:-1], axis=0)])
    q = Rotation.from_euler("z", yaw[:, None]).as_quat()
    return Trajectory(np.arange(n) * 0.1, p, q, name="turning")


def _matrix_errors(ref: Trajectory, est: Trajectory, pairs: np.ndarray) -> dict[str, np.ndarray]:
    """Every relation of E = inv(inv(Q_i)Q_j) @ (inv(P_i)P_j) with numpy's general inverse."""
    Q, P = ref.matrices(), est.matrices()
    i, j = pairs[:, 0], pairs[:, 1]
    dq = np.linalg.inv(Q[i]) @ Q[j]
    dp = np.linalg.inv(P[i]) @ P[j]
    E = np.linalg.inv(dq) @ dp
    R = E[:, :3, :3]
    ang = np.arccos(np.clip((np.trace(R, axis1=1, axis2=2) - 1) / 2, -1, 1))
    return {
        "trans": np.linalg.norm(E[:, :3, 3], axis=1),
        "rot-rad": ang,
        "rot-deg": np.degrees(ang),
        "rot-part": np.linalg.norm(R - np.eye(3), axis=(1, 2)),
        "full": np.linalg.norm(E - np.eye(4), axis=(1, 2)),
    }


def test_scale_drift_per_step_gives_a_tenth_of_delta() -> None:
    """est travels 1.1 m where ref travels 1 m: RPE (trans) over δ frames is 0.1·δ, for
    consecutive pairs and for all pairs."""
    ref, est = _line(1.0), _line(1.1)
    for delta in (1, 3, 7):
        res = rpe(ref, est, delta=delta)
        np.testing.assert_allclose(res.errors, 0.1 * delta, rtol=1e-9)
        np.testing.assert_array_equal(res.pairs, pairs_by_index(N, delta))
        every = rpe(ref, est, delta=delta, all_pairs=True)
        assert every.stats.pairs == N - delta and every.all_pairs
        np.testing.assert_allclose(every.errors, 0.1 * delta, rtol=1e-9)
    assert rpe(ref, est, delta=3, relation="rot-deg").stats.max == 0.0


def test_metre_pairs_come_from_the_estimate_or_the_reference() -> None:
    """δ = 2.1 m: on the estimate (1.1 m steps) pairs are 2 frames apart (error 0.2 m); with
    ``pairs_from_reference`` (1 m steps) they are 3 frames apart (error 0.3 m)."""
    ref, est = _line(1.0), _line(1.1)
    own = rpe(ref, est, delta=2.1, unit="m")
    np.testing.assert_array_equal(own.pairs, pairs_by_index(N, 2))
    np.testing.assert_allclose(own.errors, 0.2, rtol=1e-9)
    from_ref = rpe(ref, est, delta=2.1, unit="m", pairs_from_reference=True)
    np.testing.assert_array_equal(from_ref.pairs, pairs_by_index(N, 3))
    np.testing.assert_allclose(from_ref.errors, 0.3, rtol=1e-9)
    assert (own.delta, own.unit, own.metric) == (2.1, "m", "rpe")


@pytest.mark.parametrize("delta", [1, 2, 5])
def test_heading_drift_per_step(delta: int) -> None:
    """est turns an extra ε per 1 m step against a straight ref: over δ frames the rotation
    error is δ·ε, and the translation error is ‖(Σcos kε − δ, Σsin kε)‖, k = 0..δ−1."""
    eps = np.radians(2.0)
    ref, est = _line(1.0), _turning(eps)
    k = np.arange(delta)
    trans = np.hypot(np.cos(k * eps).sum() - delta, np.sin(k * eps).sum())
    np.testing.assert_allclose(rpe(ref, est, delta=delta).errors, trans, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(rpe(ref, est, delta=delta, relation="rot-deg").errors,
                               2.0 * delta, rtol=1e-9)
    np.testing.assert_allclose(rpe(ref, est, delta=delta, relation="rot-rad").errors,
                               eps * delta, rtol=1e-9)


def test_degree_pairs_of_a_steady_turn() -> None:
    """A 2° per step turn: δ = 5.8° pairs every 3 steps (2°, 4°, 6° ≥ 5.8°) consecutively, and
    all pairs within 5.8° ± 0.58° are exactly the (i, i+3)."""
    est = _turning(np.radians(2.0))
    ref = est  # the pairs are searched on the (aligned) estimate
    res = rpe(ref, est, delta=5.8, unit="deg")
    np.testing.assert_array_equal(res.pairs, pairs_by_index(N, 3))
    every = rpe(ref, est, delta=5.8, unit="deg", all_pairs=True)
    np.testing.assert_array_equal(every.pairs, pairs_by_index(N, 3, all_pairs=True))
    rad = rpe(ref, est, delta=np.radians(5.8), unit="rad")
    np.testing.assert_array_equal(rad.pairs, res.pairs)
    assert res.stats.max < 1e-9  # the trajectory against itself


def test_sim3_removes_a_scale_error() -> None:
    """est = ref/2 on a circle of radius 5 with 10° per pose: RPE (trans, δ = 1) is half the
    chord 2·5·sin(5°); Sim(3) alignment recovers the scale and RPE drops to 0."""
    n = 36
    phi = np.radians(10.0) * np.arange(n)
    p = np.column_stack([5 * np.cos(phi), 5 * np.sin(phi), np.zeros(n)])
    q = Rotation.from_euler("z", (phi + np.pi / 2)[:, None]).as_quat()
    ref = Trajectory(np.arange(n) * 0.1, p, q)
    est = Trajectory(ref.timestamps, p / 2, q)
    np.testing.assert_allclose(rpe(ref, est).errors, 5 * np.sin(np.radians(5.0)), rtol=1e-9)
    al = rpe(ref, est, align="sim3")
    assert al.scale == pytest.approx(2.0, rel=1e-9) and al.stats.max < 1e-9


@pytest.mark.parametrize("relation", RELATIONS)
@pytest.mark.parametrize("all_pairs", [False, True])
def test_relations_equal_the_matrix_definition(relation: str, all_pairs: bool) -> None:
    """On a noisy estimate each relation equals evo's E computed with 4×4 matrix inverses."""
    rng = np.random.default_rng(11)
    p = np.cumsum(rng.normal(scale=0.5, size=(N, 3)), axis=0)
    ref = Trajectory(np.arange(N) * 0.1, p, Rotation.random(N, random_state=11).as_quat())
    noise = Trajectory(ref.timestamps, rng.normal(scale=0.1, size=(N, 3)),
                       Rotation.from_rotvec(rng.normal(scale=0.1, size=(N, 3))).as_quat())
    est = ref.compose(noise)
    res = rpe(ref, est, relation=relation, delta=4, all_pairs=all_pairs)
    want = _matrix_errors(ref, est, res.pairs)[relation]
    np.testing.assert_allclose(res.errors, want, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(rpe_errors(ref, est, res.pairs, relation), want, rtol=1e-8,
                               atol=1e-12)


def _loop_angle_pairs(rot: Rotation, delta: float, tol: float, all_pairs: bool
                      ) -> list[tuple[int, int]]:
    """evo's angle rules as plain loops: accumulate consecutive angles from the last chosen
    pose (restart at 0), or every (i, j > i) whose direct angle is within δ ± tol."""
    n = len(rot)
    if not all_pairs:
        ids, cur = [0], 0.0
        for k in range(1, n):
            cur += float((rot[k - 1].inv() * rot[k]).magnitude())
            if cur >= delta:
                ids.append(k)
                cur = 0.0
        return list(itertools.pairwise(ids))
    return [(i, j) for i in range(n - 1) for j in range(i + 1, n)
            if delta - tol <= float((rot[i].inv() * rot[j]).magnitude()) <= delta + tol]


@pytest.mark.parametrize("all_pairs", [False, True])
def test_angle_pairs_equal_the_loop_definition(all_pairs: bool) -> None:
    """pairs_by_angle on a random rotation walk equals the loop form of evo's rules."""
    rng = np.random.default_rng(12)
    n = 60
    rot = Rotation.from_rotvec(np.cumsum(rng.normal(scale=0.15, size=(n, 3)), axis=0))
    for delta in (0.2, 0.5, 1.0):
        got = pairs_by_angle(rot, delta, 0.1 * delta, all_pairs).tolist()
        want = _loop_angle_pairs(rot, delta, 0.1 * delta, all_pairs)
        assert got == [list(x) for x in want], delta
        assert len(want) > 3  # the comparison is not empty
    assert pairs_by_angle(rot[:1], 0.5, 0.05).shape == (0, 2)


def test_accumulation_restarts_at_each_chosen_pose() -> None:
    """Steps 0.5 0.5 1.0 0.2 0.9 3.0, δ = 1: sums 0.5 → 1.0 (pose 2), 1.0 (pose 3),
    0.2 → 1.1 (pose 5), 3.0 (pose 6)."""
    steps = np.array([0.5, 0.5, 1.0, 0.2, 0.9, 3.0])
    assert pairs_by_accumulation(steps, 1.0).tolist() == [[0, 2], [2, 3], [3, 5], [5, 6]]
    assert pairs_by_accumulation(steps, 100.0).shape == (0, 2)


def test_accumulation_rounds_as_a_running_sum() -> None:
    """Ten steps of 0.1 add up to 0.9999999999999999 with ``+=`` (as evo's loop sums), short of
    δ = 1: no pair; an eleventh step reaches it."""
    assert sum([0.1] * 10) < 1.0  # the float fact the test rests on
    assert pairs_by_accumulation(np.full(10, 0.1), 1.0).shape == (0, 2)
    assert pairs_by_accumulation(np.full(11, 0.1), 1.0).tolist() == [[0, 11]]


def test_path_pairs_of_a_line_with_a_known_step() -> None:
    """0.5 m steps, δ = 2 m: consecutive pairs every 4 poses; all pairs (i, i+4)."""
    p = _line(0.5).positions
    assert pairs_by_path(p, 2.0, 0.2).tolist() == pairs_by_index(N, 4).tolist()
    assert pairs_by_path(p, 2.0, 0.2, all_pairs=True).tolist() == pairs_by_index(
        N, 4, all_pairs=True).tolist()


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"relation": "angle_deg"}, "unknown pose relation"),
    ({"unit": "f"}, "unknown delta unit 'f'"),
    ({"delta": 1.5}, "positive number and an integer for frames"),
    ({"delta": 0.0}, "positive number"),
    ({"delta": float("nan"), "unit": "m"}, "positive number, got nan"),
    ({"delta": 181.0, "unit": "deg"}, "beyond a half turn"),
    ({"delta": 3.2, "unit": "rad"}, "beyond a half turn"),
    ({"rel_delta_tol": -0.1, "unit": "m"}, "--delta-tol"),
])
def test_bad_settings_are_refused(kwargs: dict, match: str) -> None:
    """Each impossible option is one SettingsError naming it."""
    t = _line(1.0)
    with pytest.raises(SettingsError, match=match):
        rpe(t, t, **kwargs)


def test_a_delta_beyond_the_trajectory_has_no_pairs() -> None:
    """δ = 50 frames on 30 poses (or 100 m on 29 m): AssociationError asking for a smaller δ."""
    t = _line(1.0)
    with pytest.raises(AssociationError, match="use a smaller delta"):
        rpe(t, t, delta=50)
    with pytest.raises(AssociationError, match=r"delta = 100\.0 m gives no pose pairs among 30"):
        rpe(t, t, delta=100.0, unit="m")
