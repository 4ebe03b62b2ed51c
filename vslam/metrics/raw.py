"""Raw rotation blocks carried through association and alignment (for evo-exact KITTI RPE).

Poses read from KITTI files keep their verbatim, slightly non-orthonormal 3×3 blocks
(:class:`vslam.io.kitti_poses.MatrixTrajectory`); these helpers select, transform and use
them so that relative translations are computed as evo does (Rᵢᵀ(tⱼ − tᵢ) with the raw Rᵢ).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from vslam.arrays import F64
from vslam.io.kitti_poses import MatrixTrajectory
from vslam.trajectory import Trajectory

__all__ = ["raw_rotations", "relative_translations", "rotation_matrices", "take", "with_raw"]


def raw_rotations(traj: Trajectory) -> F64 | None:
    """The verbatim (N,3,3) rotation blocks of ``traj``, or None for an ordinary trajectory."""
    return getattr(traj, "rotation_matrices", None)


def rotation_matrices(traj: Trajectory) -> F64:
    """(N,3,3) rotations: the raw blocks if present, else from the quaternions."""
    raw = raw_rotations(traj)
    return raw if raw is not None else traj.rotations.as_matrix()


def with_raw(traj: Trajectory, raw: F64 | None) -> Trajectory:
    """``traj`` carrying ``raw`` rotation blocks (unchanged when ``raw`` is None)."""
    if raw is None:
        return traj
    return MatrixTrajectory(traj.timestamps, traj.positions, traj.quaternions, name=traj.name,
                            rotation_matrices=raw)


def take(traj: Trajectory, idx: NDArray[np.integer]) -> Trajectory:
    """``traj[idx]`` keeping the raw rotation blocks."""
    raw = raw_rotations(traj)
    return with_raw(traj[idx], None if raw is None else raw[idx])


def relative_translations(traj: Trajectory, i: NDArray[np.intp], j: NDArray[np.intp]) -> F64:
    """(M,3) translations of T_i⁻¹T_j computed as Rᵢᵀ(tⱼ − tᵢ) with the raw Rᵢ when present."""
    d = traj.positions[j] - traj.positions[i]
    raw = raw_rotations(traj)
    if raw is None:
        return traj.rotations[i].inv().apply(d) if len(i) else np.zeros((0, 3))
    return np.einsum("mji,mj->mi", raw[i], d)
