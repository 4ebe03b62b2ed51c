"""KITTI odometry pose files: 12 numbers per line (row-major 3×4 ``[R|t]``), optional times file.

A poses file has no stamps. Like evo, a poses file read on its own gets stamps 0, 1, …, N−1
and is flagged ``index_stamps`` (see :func:`is_stampless`), so that the metrics refuse to pair
it by time with a stamped trajectory; when a times file is given (or found next to it as
``<stem>_times.txt``) its stamps are used.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from vslam.errors import FormatError
from vslam.io.text_table import check_stamps, read_table
from vslam.trajectory import Trajectory

__all__ = [
    "ROTATION_TOL",
    "MatrixTrajectory",
    "find_times_file",
    "is_stampless",
    "read_kitti_poses",
    "write_kitti_poses",
]

log = logging.getLogger(__name__)

#: Max |RᵀR − I| entry accepted for the (6-7 significant digit) rotation blocks of KITTI files.
ROTATION_TOL = 1e-3

_WHAT = "KITTI: r11 r12 r13 tx r21 r22 r23 ty r31 r32 r33 tz"


@dataclass(frozen=True, eq=False)
class MatrixTrajectory(Trajectory):
    """A Trajectory that also keeps the file's 3×3 rotation blocks verbatim.

    KITTI files print rotations to ~7 digits, so they are not exactly orthonormal. evo computes
    relative poses with these raw matrices (inverse = Rᵀ); the metrics use ``rotation_matrices``
    when present so that RPE translations match evo to 1e-12 instead of ~2e-6. Every ordinary
    Trajectory operation drops them (the result is a plain Trajectory).
    """

    rotation_matrices: NDArray[np.float64] | None = None
    #: True when the stamps are the row indices 0..N−1 (no times file): not real times.
    index_stamps: bool = False


def is_stampless(traj: Trajectory) -> bool:
    """True for a trajectory whose stamps are made-up indices (a KITTI file without times)."""
    return bool(getattr(traj, "index_stamps", False))


def find_times_file(path: Path) -> Path | None:
    """``<stem>_times.txt`` next to a poses file, if it exists."""
    cand = path.with_name(f"{path.stem}_times.txt")
    return cand if cand.is_file() else None


def read_kitti_poses(
    path: str | os.PathLike[str],
    times: str | os.PathLike[str] | None = None,
    *,
    find_times: bool = True,
) -> Trajectory:
    """Read a KITTI poses file; stamps from ``times`` (or a ``<stem>_times.txt``), else 0..N−1.

    Raises FormatError naming the file and row for wrong column counts, non-numeric fields,
    rotation blocks that are not rotations, and a times file whose length does not match.
    """
    path = Path(path)
    mat = read_table(path, 12, what=_WHAT)
    mats = mat.reshape(-1, 3, 4)
    rot = mats[:, :, :3]
    ortho = np.abs(np.einsum("nji,njk->nik", rot, rot) - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(rot)
    bad = (ortho > ROTATION_TOL) | (det < 0)
    if bad.any():
        i = int(np.argmax(bad))
        raise FormatError(
            f"{path}: data row {i + 1} is not a rotation (|RᵀR−I| = {ortho[i]:.3g}, "
            f"det = {det[i]:.3g}); expected {_WHAT}"
        )
    times_path = Path(times) if times is not None else (find_times_file(path) if find_times
                                                         else None)
    if times_path is not None:
        stamps = read_table(times_path, 1, what="KITTI times: one stamp (s) per line")[:, 0].copy()
        if stamps.shape[0] != mats.shape[0]:
            raise FormatError(
                f"{times_path}: {stamps.shape[0]} stamps for {mats.shape[0]} poses in {path}"
            )
        check_stamps(times_path, stamps, expect="s")
        log.info("%s: stamps from %s", path, times_path)
    else:
        stamps = np.arange(mats.shape[0], dtype=np.float64)
    base = Trajectory.from_matrices(stamps, mats, name=str(path))
    return MatrixTrajectory(base.timestamps, base.positions, base.quaternions, name=base.name,
                            rotation_matrices=np.ascontiguousarray(rot),
                            index_stamps=times_path is None)


def write_kitti_poses(
    traj: Trajectory,
    path: str | os.PathLike[str],
    times: str | os.PathLike[str] | None = None,
) -> Path | None:
    """Write 12-column KITTI poses; stamps go to ``times`` (default ``<stem>_times.txt``).

    The times file is written when ``times`` is given or the stamps are not 0..N−1 (so that
    reading the file back restores them). Returns the times path written, if any.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    flat = traj.matrices()[:, :3, :].reshape(-1, 12)
    np.savetxt(path, flat, fmt="%.17g")
    implicit = np.array_equal(traj.timestamps, np.arange(len(traj), dtype=np.float64))
    if times is None and implicit:
        return None
    times_path = Path(times) if times is not None else path.with_name(f"{path.stem}_times.txt")
    np.savetxt(times_path, traj.timestamps, fmt="%.9f")
    return times_path
