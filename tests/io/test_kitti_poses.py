"""``vslam.io.kitti_poses`` itself: a hand-written ``[R|t]`` line read as the pose scipy gives, the
rotation blocks kept verbatim, index stamps vs a times file (found, explicit, ignored), the
rotation check at its tolerance, write_kitti_poses' files and the round trip, and one-line
errors (the facade and fuzz suites are tests/io/test_trajectories.py, tests/fuzz/)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vslam.errors import FormatError
from vslam.io.kitti_poses import (
    MatrixTrajectory,
    find_times_file,
    is_stampless,
    read_kitti_poses,
    write_kitti_poses,
)
from vslam.trajectory import Trajectory

S45 = math.sqrt(0.5)
# Rz(90°) row-major with t = (1, 2, 3): r11 r12 r13 tx r21 r22 r23 ty r31 r32 r33 tz
RZ90_LINE = "0 -1 0 1 1 0 0 2 0 0 1 3\n"
IDENTITY_LINE = "1 0 0 0 0 1 0 0 0 0 1 0\n"


def test_known_line_is_the_pose_scipy_gives(tmp_path: Path) -> None:
    """``0 -1 0 1 1 0 0 2 0 0 1 3`` is Rz(90°) with t = (1, 2, 3): quaternion (0, 0, sin45,
    cos45) as scipy computes it from the matrix, stamps 0.. and flagged stampless."""
    path = tmp_path / "poses.txt"
    path.write_text(IDENTITY_LINE + RZ90_LINE)
    traj = read_kitti_poses(path)
    assert isinstance(traj, MatrixTrajectory) and is_stampless(traj)
    assert traj.name == str(path)
    np.testing.assert_array_equal(traj.timestamps, [0.0, 1.0])
    np.testing.assert_array_equal(traj.positions, [[0, 0, 0], [1, 2, 3]])
    want = Rotation.from_matrix([[0, -1, 0], [1, 0, 0], [0, 0, 1]]).as_quat()
    np.testing.assert_allclose(want, [0, 0, S45, S45], atol=1e-15)
    assert abs(float(np.dot(traj.quaternions[1], want))) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_array_equal(traj.rotation_matrices[1], [[0, -1, 0], [1, 0, 0], [0, 0, 1]])


def test_rotation_blocks_are_kept_verbatim(tmp_path: Path) -> None:
    """A rotation printed to 6 digits (slightly off orthonormal) is kept as printed in
    ``rotation_matrices``, while the quaternion's matrix is orthonormal and within 1e-6."""
    r = np.round(Rotation.from_euler("zyx", [0.3, -0.2, 0.1]).as_matrix(), 6)
    t = np.array([4.0, 5.0, 6.0])
    row = np.column_stack([r, t]).reshape(12)
    path = tmp_path / "r6.txt"
    path.write_text(" ".join(f"{v:.6f}" for v in row) + "\n")
    traj = read_kitti_poses(path)
    np.testing.assert_array_equal(traj.rotation_matrices[0], r)
    orth = traj.matrices()[0, :3, :3]
    np.testing.assert_allclose(orth.T @ orth, np.eye(3), atol=1e-14)
    np.testing.assert_allclose(orth, r, atol=1e-6)
    assert np.abs(r.T @ r - np.eye(3)).max() > 1e-8  # the printed block is not orthonormal


def test_times_file_next_to_the_poses_is_found_unless_turned_off(tmp_path: Path) -> None:
    """``poses_times.txt`` beside ``poses.txt`` gives the stamps (not stampless); with
    find_times=False the stamps are 0..N−1 again; an explicit times file wins over it."""
    path = tmp_path / "poses.txt"
    path.write_text(IDENTITY_LINE * 3)
    assert find_times_file(path) is None
    (tmp_path / "poses_times.txt").write_text("0.0\n0.1037359\n0.2074719\n")
    assert find_times_file(path) == tmp_path / "poses_times.txt"
    found = read_kitti_poses(path)
    np.testing.assert_array_equal(found.timestamps, [0.0, 0.1037359, 0.2074719])
    assert not is_stampless(found)
    off = read_kitti_poses(path, find_times=False)
    np.testing.assert_array_equal(off.timestamps, [0.0, 1.0, 2.0])
    assert is_stampless(off)
    (tmp_path / "mine.txt").write_text("5\n6\n7.5\n")
    mine = read_kitti_poses(path, tmp_path / "mine.txt")
    np.testing.assert_array_equal(mine.timestamps, [5.0, 6.0, 7.5])


def test_times_file_of_another_length_is_refused(tmp_path: Path) -> None:
    """Two stamps for three poses: one line naming both files and both counts."""
    path = tmp_path / "p.txt"
    path.write_text(IDENTITY_LINE * 3)
    times = tmp_path / "t.txt"
    times.write_text("0\n1\n")
    with pytest.raises(FormatError) as err:
        read_kitti_poses(path, times)
    assert str(err.value) == f"{times}: 2 stamps for 3 poses in {path}"


@pytest.mark.parametrize(("scale", "ok"), [(1.0004, True), (1.002, False)])
def test_rotation_tolerance_is_on_rt_r_minus_i(tmp_path: Path, scale: float, ok: bool) -> None:
    """The identity with its first row scaled by s has (RᵀR − I)₀₀ = s² − 1 and det = s
    (hand-computed): s = 1.0004 → 8.0e-4 ≤ 1e-3 is read, s = 1.002 → 4.0e-3 is refused naming
    the row (det 1.002 prints as 1 at 3 significant digits)."""
    path = tmp_path / "s.txt"
    path.write_text(IDENTITY_LINE + f"{scale!r} 0 0 0 0 1 0 0 0 0 1 0\n")
    if ok:
        assert len(read_kitti_poses(path)) == 2
        return
    with pytest.raises(FormatError, match=r"s\.txt: data row 2 is not a rotation "
                                          r"\(\|RᵀR−I\| = 0\.004, det = 1\)"):
        read_kitti_poses(path)


def test_mirror_is_refused_by_its_determinant(tmp_path: Path) -> None:
    """diag(1, 1, −1) is orthonormal but det = −1: not a rotation."""
    path = tmp_path / "m.txt"
    path.write_text("1 0 0 0 0 1 0 0 0 0 -1 0\n")
    with pytest.raises(FormatError, match=r"data row 1 is not a rotation .*det = -1\)"):
        read_kitti_poses(path)


def test_malformed_line_is_one_line_naming_file_and_line(tmp_path: Path) -> None:
    """A line with 11 numbers after good ones: the file, line 3 and the 12-column layout."""
    path = tmp_path / "cols.txt"
    path.write_text(IDENTITY_LINE * 2 + "1 0 0 0 0 1 0 0 0 0 1\n")
    with pytest.raises(FormatError) as err:
        read_kitti_poses(path)
    assert str(err.value) == (f"{path} line 3: 11 columns, expected 12 (KITTI: r11 r12 r13 tx "
                              "r21 r22 r23 ty r31 r32 r33 tz)")


def test_write_without_real_stamps_writes_no_times_file(tmp_path: Path) -> None:
    """Stamps 0..N−1: only the poses file, 12 numbers per line equal to the top 3×4 of each
    pose matrix; None is returned."""
    q = Rotation.from_euler("y", [[10], [20], [30]], degrees=True).as_quat()
    traj = Trajectory([0.0, 1.0, 2.0], [[1, 2, 3], [4, 5, 6], [7, 8, 9.5]], q)
    path = tmp_path / "sub" / "k.txt"
    assert write_kitti_poses(traj, path) is None
    assert sorted(p.name for p in path.parent.iterdir()) == ["k.txt"]
    rows = np.loadtxt(path)
    assert rows.shape == (3, 12)
    np.testing.assert_array_equal(rows.reshape(3, 3, 4), traj.matrices()[:, :3, :])


def test_write_with_stamps_writes_the_times_file_and_reads_back(tmp_path: Path) -> None:
    """Real stamps go to ``<stem>_times.txt`` (returned), or to an explicit path; reading the
    poses back finds them and restores positions exactly and rotations to 1e-15."""
    rng = np.random.default_rng(3)
    traj = Trajectory([0.0, 0.1037359, 0.25, 1.5], rng.normal(size=(4, 3)),
                      Rotation.random(4, random_state=3).as_quat())
    path = tmp_path / "est.txt"
    times = write_kitti_poses(traj, path)
    assert times == tmp_path / "est_times.txt"
    assert times.read_text().splitlines() == ["0.000000000", "0.103735900", "0.250000000",
                                              "1.500000000"]
    back = read_kitti_poses(path)
    np.testing.assert_array_equal(back.timestamps, traj.timestamps)
    np.testing.assert_array_equal(back.positions, traj.positions)
    np.testing.assert_allclose(back.matrices(), traj.matrices(), atol=1e-15)
    explicit = tmp_path / "elsewhere.txt"
    assert write_kitti_poses(traj, tmp_path / "e2.txt", explicit) == explicit
    assert not (tmp_path / "e2_times.txt").exists()


def test_ordinary_operations_give_a_plain_trajectory(tmp_path: Path) -> None:
    """Slicing a MatrixTrajectory drops the verbatim blocks (a plain Trajectory); a plain
    Trajectory is never stampless."""
    path = tmp_path / "p.txt"
    path.write_text(IDENTITY_LINE + RZ90_LINE)
    part = read_kitti_poses(path)[:1]
    assert type(part) is Trajectory and not hasattr(part, "rotation_matrices")
    assert not is_stampless(Trajectory([0.0], [[0, 0, 0]], [[0, 0, 0, 1.0]]))
