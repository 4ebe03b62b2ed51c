"""vslam.metrics.raw: KITTI's verbatim (non-orthonormal) rotation blocks survive selection
and alignment, and relative translations use them — Rᵢᵀ(tⱼ − tᵢ) with the raw Rᵢ, as evo."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from vslam.metrics.align import align_trajectory
from vslam.metrics.raw import (
    raw_rotations,
    relative_translations,
    rotation_matrices,
    take,
    with_raw,
)
from vslam.trajectory import Trajectory

N = 6


def _base() -> Trajectory:
    rot = Rotation.from_euler("z", np.linspace(0.0, 1.0, N)[:, None])
    pos = np.column_stack([np.arange(N, dtype=float), np.arange(N) ** 2 * 0.1, np.zeros(N)])
    return Trajectory(np.arange(N, dtype=float), pos, rot.as_quat())


def _skewed() -> np.ndarray:
    """The true rotation blocks with a 1e-3 shear: what a 6-digit KITTI file holds."""
    shear = np.eye(3)
    shear[0, 1] = 1e-3
    return _base().rotations.as_matrix() @ shear


def test_ordinary_trajectories_have_no_raw_blocks() -> None:
    t = _base()
    assert raw_rotations(t) is None
    assert with_raw(t, None) is t
    np.testing.assert_allclose(rotation_matrices(t), t.rotations.as_matrix(), atol=1e-15)


def test_raw_blocks_survive_take_and_alignment() -> None:
    raw = _skewed()
    t = with_raw(_base(), raw)
    np.testing.assert_array_equal(rotation_matrices(t), raw)
    idx = np.array([4, 1, 2])
    np.testing.assert_array_equal(raw_rotations(take(t, idx)), raw[idx])
    R = Rotation.from_euler("z", 0.5).as_matrix()
    ref = Trajectory(t.timestamps, t.positions @ R.T, (Rotation.from_matrix(R)
                                                      * t.rotations).as_quat())
    aligned, al = align_trajectory(t, ref, "se3")
    np.testing.assert_allclose(raw_rotations(aligned), np.matmul(al.rotation, raw), atol=1e-12)


def test_relative_translations_use_the_raw_rotation() -> None:
    base, raw = _base(), _skewed()
    i, j = np.array([0, 1, 2]), np.array([3, 5, 4])
    d = base.positions[j] - base.positions[i]
    want_raw = np.einsum("mji,mj->mi", raw[i], d)  # Rᵢᵀ d with the sheared blocks
    want_quat = np.einsum("mji,mj->mi", base.rotations.as_matrix()[i], d)
    np.testing.assert_allclose(relative_translations(with_raw(base, raw), i, j), want_raw,
                               atol=1e-12)
    np.testing.assert_allclose(relative_translations(base, i, j), want_quat, atol=1e-12)
    assert np.abs(want_raw - want_quat).max() > 1e-4  # the shear is visible in the result
    assert relative_translations(base, i[:0], j[:0]).shape == (0, 3)
