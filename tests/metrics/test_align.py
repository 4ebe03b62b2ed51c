"""vslam.metrics.align against analytic truth: a known similarity is recovered exactly, each
method moves only what it claims to move, and degenerate inputs are refused, not fitted."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vslam.errors import AlignmentError
from vslam.metrics.align import align_trajectory, quat_multiply, umeyama, yaw_fit
from vslam.trajectory import Trajectory

RNG_SEED = 7


def _cloud(n: int = 40, seed: int = RNG_SEED) -> np.ndarray:
    """(n,3) points spread over a few metres in every axis (well conditioned)."""
    return np.random.default_rng(seed).uniform(-3.0, 3.0, (n, 3))


def _traj(positions: np.ndarray, rotations: Rotation | None = None) -> Trajectory:
    n = len(positions)
    rot = rotations if rotations is not None else Rotation.identity(n)
    return Trajectory(np.arange(n, dtype=float), positions, rot.as_quat())


def test_umeyama_recovers_a_known_similarity() -> None:
    x = _cloud()
    R = Rotation.from_rotvec([0.3, -0.8, 1.1]).as_matrix()
    t, s = np.array([1.5, -2.0, 0.25]), 1.7
    y = s * x @ R.T + t
    r_fit, t_fit, s_fit = umeyama(x, y, with_scale=True)
    np.testing.assert_allclose(r_fit, R, atol=1e-12)
    np.testing.assert_allclose(t_fit, t, atol=1e-12)
    assert s_fit == pytest.approx(s, rel=1e-12)
    # without scale the rotation is still the best one and the scale reported is 1
    r_se3, _, s_se3 = umeyama(x, y, with_scale=False)
    np.testing.assert_allclose(r_se3, R, atol=1e-12)
    assert s_se3 == 1.0


def test_umeyama_returns_a_rotation_for_a_mirrored_cloud() -> None:
    """A reflection is not a rotation: the fit keeps det R = +1 (Umeyama's sign correction)."""
    x = _cloud()
    y = x * np.array([1.0, 1.0, -1.0])
    r_fit, _, _ = umeyama(x, y)
    assert np.linalg.det(r_fit) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(r_fit @ r_fit.T, np.eye(3), atol=1e-12)


def test_yaw_fit_recovers_yaw_and_translation_only() -> None:
    x = _cloud()
    yaw = 0.9
    Rz = Rotation.from_euler("z", yaw).as_matrix()
    t = np.array([4.0, -1.0, 0.5])
    r_fit, t_fit = yaw_fit(x, x @ Rz.T + t)
    np.testing.assert_allclose(r_fit, Rz, atol=1e-12)
    np.testing.assert_allclose(t_fit, t, atol=1e-12)


def test_quat_multiply_is_rotation_composition() -> None:
    a = Rotation.from_rotvec([[0.1, 0.2, 0.3], [-1.0, 0.5, 0.2]])
    b = Rotation.from_rotvec([[0.7, -0.1, 0.0], [0.0, 0.0, 2.5]])
    got = quat_multiply(a.as_quat(), b.as_quat())
    want = (a * b).as_quat()
    # q and −q are the same rotation
    sign = np.sign(np.sum(got * want, axis=1))[:, None]
    np.testing.assert_allclose(got * sign, want, atol=1e-12)


@pytest.mark.parametrize("method", ["se3", "sim3"])
def test_aligned_estimate_lands_on_the_reference(method: str) -> None:
    """A reference that is a rigid (sim3: similar) copy of the estimate: aligned, the poses
    coincide — positions and orientations."""
    x = _cloud()
    rots = Rotation.from_rotvec(np.random.default_rng(1).normal(0, 0.5, (len(x), 3)))
    R = Rotation.from_rotvec([0.2, 0.4, -0.6])
    s = 2.0 if method == "sim3" else 1.0
    t = np.array([0.5, 1.0, -3.0])
    est = _traj(x, rots)
    ref = _traj(s * R.apply(x) + t, R * rots)
    aligned, al = align_trajectory(est, ref, method)
    np.testing.assert_allclose(aligned.positions, ref.positions, atol=1e-10)
    ang = (Rotation.from_quat(aligned.quaternions).inv()
           * Rotation.from_quat(ref.quaternions)).magnitude()
    assert ang.max() < 1e-10
    np.testing.assert_allclose(al.matrix()[:3, :3], s * R.as_matrix(), atol=1e-10)
    np.testing.assert_allclose(al.matrix()[:3, 3], t, atol=1e-10)


def test_scale_method_moves_nothing_but_the_scale() -> None:
    x = _cloud()
    est = _traj(x)
    aligned, al = align_trajectory(est, _traj(3.0 * x), "scale")
    assert al.scale == pytest.approx(3.0, rel=1e-12)
    np.testing.assert_array_equal(al.rotation, np.eye(3))
    np.testing.assert_array_equal(al.translation, np.zeros(3))
    np.testing.assert_allclose(aligned.positions, 3.0 * x, atol=1e-12)


def test_origin_method_maps_the_first_pose_exactly() -> None:
    x = _cloud(10)
    est = _traj(x, Rotation.from_rotvec(np.tile([0.0, 0.0, 0.3], (10, 1))))
    ref = _traj(x + 5.0, Rotation.from_rotvec(np.tile([0.0, 0.0, 1.0], (10, 1))))
    aligned, _ = align_trajectory(est, ref, "origin")
    np.testing.assert_allclose(aligned.positions[0], ref.positions[0], atol=1e-12)
    ang = (Rotation.from_quat(aligned.quaternions[0]).inv()
           * Rotation.from_quat(ref.quaternions[0])).magnitude()
    assert ang < 1e-12


def test_n_to_align_fits_on_the_first_poses_only() -> None:
    """The reference jumps by 10 m after pose 20: aligned on the first 20, those match and the
    rest keep the jump; aligned on all, no pose matches."""
    x = _cloud(40)
    ref_pos = x.copy()
    ref_pos[20:] += 10.0
    est, ref = _traj(x), _traj(ref_pos)
    head, _ = align_trajectory(est, ref, "se3", n_to_align=20)
    np.testing.assert_allclose(head.positions[:20], ref_pos[:20], atol=1e-10)
    np.testing.assert_allclose(ref_pos[20:] - head.positions[20:], 10.0, atol=1e-10)
    full, _ = align_trajectory(est, ref, "se3")
    assert np.linalg.norm(full.positions - ref_pos, axis=1).min() > 0.1


def test_none_is_the_identity() -> None:
    est = _traj(_cloud(5))
    aligned, al = align_trajectory(est, _traj(_cloud(5, seed=3)), "none")
    assert aligned is est and al.scale == 1.0
    np.testing.assert_array_equal(al.matrix(), np.eye(4))


@pytest.mark.parametrize(
    ("positions", "method", "match"),
    [
        (np.zeros((5, 3)), "se3", "degenerate"),
        (np.column_stack([np.zeros(5), np.zeros(5), np.arange(5.0)]), "posyaw", "no horizontal"),
        (np.zeros((2, 3)), "sim3", "too few poses"),
    ],
    ids=["motionless", "vertical-only", "two-poses"],
)
def test_degenerate_inputs_are_refused(positions: np.ndarray, method: str, match: str) -> None:
    t = _traj(positions)
    with pytest.raises(AlignmentError, match=match):
        align_trajectory(t, t, method)


def test_bad_arguments_are_refused() -> None:
    t = _traj(_cloud(5))
    with pytest.raises(AlignmentError, match="unknown alignment"):
        align_trajectory(t, t, "affine")
    with pytest.raises(AlignmentError, match="equal lengths"):
        align_trajectory(t, t[:3], "se3")
    with pytest.raises(AlignmentError, match="n-to-align"):
        align_trajectory(t, t, "se3", n_to_align=0)
