"""EuRoC ground-truth CSV: ``t[ns], px, py, pz, qw, qx, qy, qz[, …]`` (body frame), ``#`` header.

Stamps are integer nanoseconds in the file and seconds (``ns / 1e9``, as evo does) in the
returned Trajectory; extra columns (velocities, biases of ``state_groundtruth_estimate0``) are
ignored.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from vslam.errors import FormatError
from vslam.io.text_table import check_quaternions, check_stamps, read_table
from vslam.trajectory import Trajectory

__all__ = ["read_euroc_gt", "write_euroc_gt"]

_WHAT = "EuRoC CSV: t[ns],px,py,pz,qw,qx,qy,qz"


def read_euroc_gt(path: str | os.PathLike[str]) -> Trajectory:
    """Read an EuRoC ground-truth CSV (quaternion ``w x y z`` → stored as x y z w)."""
    path = Path(path)
    mat = read_table(path, tuple(range(8, 40)), delimiter=",", what=_WHAT)
    ns = mat[:, 0]
    frac = np.abs(ns - np.round(ns)) > 0
    if frac.any() and float(np.max(np.abs(ns))) < 1e12:
        raise FormatError(
            f"{path}: timestamps look like seconds (e.g. {float(ns[int(np.argmax(frac))])}); "
            "EuRoC CSV expects integer nanoseconds"
        )
    stamps = np.divide(ns, 1e9)
    check_stamps(path, stamps, expect="s")
    wxyz = mat[:, 4:8]
    check_quaternions(path, wxyz, "qw qx qy qz")
    quats = np.roll(wxyz, -1, axis=1)
    return Trajectory(stamps, mat[:, 1:4].copy(), quats, name=str(path))


def write_euroc_gt(traj: Trajectory, path: str | os.PathLike[str]) -> None:
    """Write an EuRoC ground-truth CSV with integer-nanosecond stamps."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    ns = np.round(traj.timestamps * 1e9).astype(np.int64)
    wxyz = np.roll(traj.quaternions, 1, axis=1)
    header = ("#timestamp [ns],p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m],"
              "q_RS_w [],q_RS_x [],q_RS_y [],q_RS_z []")
    strs = np.char.mod("%.17g", np.column_stack([traj.positions, wxyz]))
    rows = [",".join((str(int(n)), *r)) for n, r in zip(ns, strs, strict=True)]
    path.write_text(header + "\n" + "".join(r + "\n" for r in rows))
