"""The one trajectory value type: stamped SE(3) poses as arrays, never lists of matrices.

``Trajectory(timestamps (N,), positions (N,3), quaternions (N,4) xyzw)`` holds poses
``T_wb`` (body/camera in world). All operations are vectorised over poses.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from vslam.arrays import F64
from vslam.errors import TrajectoryError

__all__ = ["UNIT_QUAT_TOL", "Trajectory", "first_non_unit", "matrices_to_pq", "pq_to_matrices"]

#: |‖q‖ − 1| above this is rejected as a non-unit quaternion; below it q is renormalised.
UNIT_QUAT_TOL = 1e-3


def first_non_unit(quaternions: F64) -> tuple[F64, int | None]:
    """Norms of (N,4) quaternions and the first row off unit by more than UNIT_QUAT_TOL (or
    None): the one unit check every reader and the Trajectory constructor share."""
    norms = np.linalg.norm(quaternions, axis=1)
    off = np.abs(norms - 1.0) > UNIT_QUAT_TOL
    return norms, (int(np.argmax(off)) if off.any() else None)


def _rot(quaternions: F64) -> Rotation:
    """scipy Rotation from xyzw quaternions (copied: scipy rejects read-only buffers)."""
    return Rotation.from_quat(np.array(quaternions, dtype=np.float64))


def pq_to_matrices(positions: F64, quaternions: F64) -> F64:
    """(N,3) positions and (N,4) xyzw quaternions to (N,4,4) homogeneous matrices."""
    n = positions.shape[0]
    out = np.zeros((n, 4, 4))
    if n:
        out[:, :3, :3] = _rot(quaternions).as_matrix()
    out[:, :3, 3] = positions
    out[:, 3, 3] = 1.0
    return out


def matrices_to_pq(mats: F64) -> tuple[F64, F64]:
    """(N,4,4) (or (N,3,4)) matrices to (N,3) positions and (N,4) xyzw quaternions."""
    mats = np.asarray(mats, dtype=np.float64)
    if mats.shape[0] == 0:
        return np.zeros((0, 3)), np.zeros((0, 4))
    q = Rotation.from_matrix(np.array(mats[:, :3, :3])).as_quat()
    return mats[:, :3, 3].copy(), q


@dataclass(frozen=True, eq=False)
class Trajectory:
    """Stamped poses: ``timestamps`` (N,) s, ``positions`` (N,3) m, ``quaternions`` (N,4) xyzw.

    Construction validates shapes, finiteness and unit quaternions (renormalising tiny
    deviations), so every downstream function may assume a well-formed trajectory. The arrays
    are not flagged read-only (scipy rejects read-only buffers) but are never mutated: every
    operation returns a new trajectory.
    """

    timestamps: F64
    positions: F64
    quaternions: F64
    name: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        t = np.ascontiguousarray(self.timestamps, dtype=np.float64).reshape(-1)
        p = np.ascontiguousarray(self.positions, dtype=np.float64)
        q = np.ascontiguousarray(self.quaternions, dtype=np.float64)
        label = f"trajectory {self.name!r}" if self.name else "trajectory"
        n = t.shape[0]
        if p.shape != (n, 3):
            raise TrajectoryError(f"{label}: positions must be ({n}, 3), got {p.shape}")
        if q.shape != (n, 4):
            raise TrajectoryError(f"{label}: quaternions must be ({n}, 4), got {q.shape}")
        for what, arr in (("timestamps", t), ("positions", p), ("quaternions", q)):
            bad = ~np.isfinite(arr.reshape(n, -1)).all(axis=1) if n else np.zeros(0, bool)
            if bad.any():
                raise TrajectoryError(
                    f"{label}: non-finite {what} at pose {int(np.argmax(bad))}"
                )
        if n:
            norms, i = first_non_unit(q)
            if i is not None:
                raise TrajectoryError(
                    f"{label}: quaternion at pose {i} has norm {norms[i]:.6f}, expected 1"
                )
            q = q / norms[:, None]
        object.__setattr__(self, "timestamps", t)
        object.__setattr__(self, "positions", p)
        object.__setattr__(self, "quaternions", q)

    # ----------------------------------------------------------------- construction
    @classmethod
    def from_matrices(
        cls, timestamps: ArrayLike, mats: ArrayLike, name: str = ""
    ) -> Trajectory:
        """Build from (N,) stamps and (N,4,4) or (N,3,4) pose matrices."""
        p, q = matrices_to_pq(np.asarray(mats, dtype=np.float64))
        return cls(np.asarray(timestamps, dtype=np.float64), p, q, name=name)

    @classmethod
    def empty(cls, name: str = "") -> Trajectory:
        """A trajectory with no poses."""
        return cls(np.zeros(0), np.zeros((0, 3)), np.zeros((0, 4)), name=name)

    # ----------------------------------------------------------------- views
    def __len__(self) -> int:
        return int(self.timestamps.shape[0])

    def __getitem__(self, index: slice | NDArray[np.integer] | NDArray[np.bool_]) -> Trajectory:
        """Sub-trajectory by slice, index array or boolean mask."""
        if isinstance(index, (int, np.integer)):
            index = slice(int(index), int(index) + 1 or None)
        return Trajectory(
            self.timestamps[index], self.positions[index], self.quaternions[index], self.name
        )

    def with_name(self, name: str) -> Trajectory:
        """Same poses under another name."""
        return Trajectory(self.timestamps, self.positions, self.quaternions, name)

    def with_timestamps(self, timestamps: ArrayLike) -> Trajectory:
        """Same poses with other stamps (e.g. shifted by a time offset)."""
        stamps = np.asarray(timestamps, float)
        return Trajectory(stamps, self.positions, self.quaternions, self.name)

    @property
    def rotations(self) -> Rotation:
        """All orientations as one scipy ``Rotation`` (vectorised)."""
        return _rot(self.quaternions)

    def matrices(self) -> F64:
        """(N,4,4) homogeneous pose matrices (for batched linear algebra)."""
        return pq_to_matrices(self.positions, self.quaternions)

    # ----------------------------------------------------------------- SE(3) algebra
    def inverse(self) -> Trajectory:
        """Pose-wise inverse T⁻¹ (same stamps)."""
        r_inv = self.rotations.inv()
        p = -r_inv.apply(self.positions) if len(self) else self.positions
        return Trajectory(self.timestamps, p, r_inv.as_quat() if len(self) else self.quaternions,
                          self.name)

    def compose(self, other: Trajectory) -> Trajectory:
        """Pose-wise product self_i · other_i (equal lengths; stamps of ``self``)."""
        if len(other) != len(self):
            raise TrajectoryError(f"compose needs equal lengths, got {len(self)} and {len(other)}")
        r = self.rotations
        p = self.positions + r.apply(other.positions)
        q = (r * other.rotations).as_quat()
        return Trajectory(self.timestamps, p, q, self.name)

    def transform(
        self, rotation: ArrayLike, translation: ArrayLike, scale: float = 1.0
    ) -> Trajectory:
        """Left-apply a global similarity: p ← s·R·p + t, R_i ← R·R_i (re-anchoring the world)."""
        rot = Rotation.from_matrix(np.asarray(rotation, dtype=np.float64))
        t = np.asarray(translation, dtype=np.float64).reshape(3)
        if not len(self):
            return self
        p = scale * rot.apply(self.positions) + t
        q = (rot * self.rotations).as_quat()
        return Trajectory(self.timestamps, p, q, self.name)

    def right_multiply(self, mat: ArrayLike) -> Trajectory:
        """Right-apply one fixed transform: T_i ← T_i · M (change of body frame: body→camera)."""
        m = np.asarray(mat, dtype=np.float64)
        if not len(self):
            return self
        r = self.rotations
        rot_m = Rotation.from_matrix(m[:3, :3])
        p = self.positions + r.apply(m[:3, 3])
        q = (r * rot_m).as_quat()
        return Trajectory(self.timestamps, p, q, self.name)

    def relative(self, i: ArrayLike, j: ArrayLike) -> tuple[F64, Rotation]:
        """Relative motions T_i⁻¹·T_j for index arrays i, j: (M,3) translations and rotations."""
        i = np.asarray(i, dtype=np.intp)
        j = np.asarray(j, dtype=np.intp)
        ri_inv = _rot(self.quaternions[i]).inv()
        dt = ri_inv.apply(self.positions[j] - self.positions[i])
        dr = ri_inv * _rot(self.quaternions[j])
        return dt, dr

    # ----------------------------------------------------------------- geometry
    def step_lengths(self) -> F64:
        """(N-1,) distances between consecutive positions."""
        return np.linalg.norm(np.diff(self.positions, axis=0), axis=1)

    def cumulative_distance(self) -> F64:
        """(N,) path length travelled up to each pose, starting at 0."""
        return np.concatenate([[0.0], np.cumsum(self.step_lengths())]) if len(self) else np.zeros(0)

    def path_length(self) -> float:
        """Total path length (m)."""
        return float(self.step_lengths().sum()) if len(self) > 1 else 0.0

    def duration(self) -> float:
        """Time span covered (s)."""
        return float(self.timestamps[-1] - self.timestamps[0]) if len(self) else 0.0
