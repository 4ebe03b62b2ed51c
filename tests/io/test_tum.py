"""``vslam.io.tum`` itself: read_tum on hand-written lines with known poses (checked against scipy's
Rotation), write_tum's text layout, the write/read round trip, and the one-line errors naming the
file and the line (the facade and the fuzz suite are in tests/io/test_trajectories.py and
tests/fuzz/test_tum.py)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vslam.errors import FormatError, InputFileError
from vslam.io.tum import read_tum, write_tum
from vslam.trajectory import Trajectory

WHAT = "(TUM: t x y z qx qy qz qw)"
S45 = math.sqrt(0.5)  # sin 45° = cos 45°: the quaternion of a 90° turn has these components


def test_read_known_pose(tmp_path: Path) -> None:
    """A 90° yaw written as qx qy qz qw = 0 0 sin45 cos45 reads as that rotation: the matrix is
    scipy's Rz(90°), i.e. x→y, y→−x (hand-checked), the position and stamp as written."""
    path = tmp_path / "one.txt"
    path.write_text(f"# t x y z qx qy qz qw\n1.5 1.0 -2.0 3.25 0 0 {S45!r} {S45!r}\n")
    traj = read_tum(path)
    assert len(traj) == 1 and traj.name == str(path)
    np.testing.assert_array_equal(traj.timestamps, [1.5])
    np.testing.assert_array_equal(traj.positions, [[1.0, -2.0, 3.25]])
    rz90 = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    np.testing.assert_allclose(traj.matrices()[0, :3, :3], rz90, atol=1e-15)
    np.testing.assert_allclose(rz90, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-15)
    np.testing.assert_allclose(traj.matrices()[0, :3, 3], [1.0, -2.0, 3.25])


def test_comments_blank_lines_and_trailing_comments_are_skipped(tmp_path: Path) -> None:
    """``#`` lines, blank lines and a comment after the data are not rows: two poses remain,
    in file order, the identity quaternion stored as x y z w = 0 0 0 1."""
    path = tmp_path / "c.txt"
    path.write_text("# header\n\n0.0 0 0 0 0 0 0 1  # start\n   \n# mid\n0.1 1 0 0 0 0 0 1\n")
    traj = read_tum(path)
    np.testing.assert_array_equal(traj.timestamps, [0.0, 0.1])
    np.testing.assert_array_equal(traj.positions[:, 0], [0.0, 1.0])
    np.testing.assert_array_equal(traj.quaternions, [[0, 0, 0, 1], [0, 0, 0, 1]])


def test_write_layout_is_header_then_eight_columns(tmp_path: Path) -> None:
    """write_tum writes the TUM header, then ``t x y z qx qy qz qw`` per pose: the stamp with
    nine decimals (0.5 → ``0.500000000``), the rest as %.17g (exact), creating parent folders."""
    q = Rotation.from_euler("x", 30, degrees=True).as_quat()
    traj = Trajectory([0.5, 2.25], [[0.1, 0.2, 0.3], [-1.0, 0.0, 7.0]], [q, [0, 0, 0, 1.0]])
    path = tmp_path / "deep" / "er" / "out.tum"
    write_tum(traj, path)
    lines = path.read_text().splitlines()
    assert lines[0] == "# timestamp tx ty tz qx qy qz qw"
    fields = [ln.split() for ln in lines[1:]]
    assert [f[0] for f in fields] == ["0.500000000", "2.250000000"]
    assert all(len(f) == 8 for f in fields)
    assert [float(v) for v in fields[0][1:4]] == [0.1, 0.2, 0.3]  # %.17g: bit-exact
    np.testing.assert_array_equal([float(v) for v in fields[0][4:]], traj.quaternions[0])


def test_round_trip_is_exact_for_poses(tmp_path: Path) -> None:
    """write_tum then read_tum: positions bit-exact (%.17g), rotations equal, stamps to the
    nanosecond (the %.9f text) even at epoch-sized stamps."""
    rng = np.random.default_rng(7)
    n = 30
    stamps = 1.3e9 + np.cumsum(rng.uniform(0.01, 0.1, n))
    traj = Trajectory(stamps, rng.normal(scale=50, size=(n, 3)),
                      Rotation.random(n, random_state=7).as_quat())
    write_tum(traj, tmp_path / "rt.txt")
    back = read_tum(tmp_path / "rt.txt")
    np.testing.assert_array_equal(back.positions, traj.positions)
    np.testing.assert_allclose(back.matrices(), traj.matrices(), atol=1e-15)
    np.testing.assert_allclose(back.timestamps, stamps, rtol=0, atol=5e-10 + 2.4e-7)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("0 0 0 0 0 0 0 1\n1 0 0 0 0 0 0 1\n2 0 0 0 0 0 1\n",
         "{p} line 3: 7 columns, expected 8 {w}"),
        ("# h\n0 0 0 0 0 0 0 1\n1 0 0 x 0 0 0 1\n",
         "{p} line 3: column 4 is 'x', expected a number {w}"),
        ("0 0 0 0 0 0 0 1\n1 0 0 0 0 0 2 0\n",
         "{p}: quaternion (qx qy qz qw) in data row 2 has norm 2, expected a unit quaternion"),
        ("0 0 0 0 0 0 0 1\n1 0 nan 0 0 0 0 1\n", "{p}: non-finite value in data row 2 {w}"),
        ("# only a comment\n", "{p}: no data rows {w}"),
    ],
    ids=["columns", "not-a-number", "non-unit-quaternion", "nan", "empty"],
)
def test_malformed_file_is_one_line_naming_file_and_line(tmp_path: Path, text: str,
                                                         message: str) -> None:
    """Each defect gives one FormatError line naming the file (and the line or data row) and
    what was expected."""
    path = tmp_path / "bad.txt"
    path.write_text(text)
    with pytest.raises(FormatError) as err:
        read_tum(path)
    assert str(err.value) == message.format(p=path, w=WHAT)


def test_nanosecond_stamps_are_refused_with_the_fix(tmp_path: Path) -> None:
    """A stamp of 1.3e18 (nanoseconds since the epoch, above the 1e14 s threshold) is refused,
    saying to divide by 1e9."""
    path = tmp_path / "ns.txt"
    path.write_text("1311868164363181000 0 0 0 0 0 0 1\n")
    with pytest.raises(FormatError, match=r"ns\.txt: timestamps look like nanoseconds.*1e9"):
        read_tum(path)


def test_missing_file_and_folder_are_input_file_errors(tmp_path: Path) -> None:
    """A path that does not exist, or is a folder, is an InputFileError naming it."""
    with pytest.raises(InputFileError, match=r"nope\.txt: TUM file not found$"):
        read_tum(tmp_path / "nope.txt")
    with pytest.raises(InputFileError, match="found a folder"):
        read_tum(tmp_path)
