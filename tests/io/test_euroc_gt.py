"""``vslam.io.euroc_gt`` itself: a hand-written EuRoC row (integer ns, ``w x y z`` quaternion) read
as the pose scipy gives, extra columns ignored, write_euroc_gt's text checked with the csv module,
the round trip, and one-line errors naming the file and line (facade and fuzz suites elsewhere:
tests/io/test_trajectories.py, tests/fuzz/test_euroc_gt.py)."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vslam.errors import FormatError
from vslam.io.euroc_gt import read_euroc_gt, write_euroc_gt
from vslam.trajectory import Trajectory

HEADER = ("#timestamp [ns],p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m],"
          "q_RS_w [],q_RS_x [],q_RS_y [],q_RS_z []")
WHAT = "(EuRoC CSV: t[ns],px,py,pz,qw,qx,qy,qz)"
S45 = math.sqrt(0.5)


def test_known_row_reads_ns_as_seconds_and_wxyz_as_xyzw(tmp_path: Path) -> None:
    """``1403715274312143104`` ns is 1403715274.312143104 s (to float64's 2.4e-7 s at 1.4e9);
    qw qx qy qz = cos45 0 0 sin45 is a 90° yaw, stored x y z w = 0 0 sin45 cos45; the matrix
    is scipy's Rz(90°)."""
    path = tmp_path / "data.csv"
    path.write_text(f"{HEADER}\n1403715274312143104,4.5,-1.25,0.75,{S45!r},0,0,{S45!r}\n"
                    "1403715274362142976,4.5,-1.25,0.80,1,0,0,0\n")
    traj = read_euroc_gt(path)
    assert traj.name == str(path)
    assert traj.timestamps[0] == pytest.approx(1403715274.312143104, abs=2.4e-7)
    assert traj.timestamps[1] - traj.timestamps[0] == pytest.approx(0.049999872, abs=5e-7)
    np.testing.assert_array_equal(traj.positions[0], [4.5, -1.25, 0.75])
    np.testing.assert_allclose(traj.quaternions, [[0, 0, S45, S45], [0, 0, 0, 1]], atol=1e-15)
    np.testing.assert_allclose(traj.matrices()[0, :3, :3],
                               Rotation.from_euler("z", 90, degrees=True).as_matrix(), atol=1e-15)


def test_extra_columns_of_the_state_estimate_are_ignored(tmp_path: Path) -> None:
    """``state_groundtruth_estimate0`` rows (17 columns: velocities and biases after the pose)
    read the same pose as the 8-column row."""
    pose = "1000000000,1,2,3,1,0,0,0"
    extra = ",0.1,0.2,0.3,0.01,0.02,0.03,0.5,0.6,0.7"
    (tmp_path / "a.csv").write_text(pose + extra + "\n")
    (tmp_path / "b.csv").write_text(pose + "\n")
    a, b = read_euroc_gt(tmp_path / "a.csv"), read_euroc_gt(tmp_path / "b.csv")
    np.testing.assert_array_equal(a.timestamps, [1.0])
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.quaternions, b.quaternions)


def test_written_text_is_integer_ns_and_w_first(tmp_path: Path) -> None:
    """write_euroc_gt: the EuRoC header, stamps as integer nanoseconds (1.5 s → 1500000000,
    12.000000001 s → 12000000001), then position and ``w x y z`` (read with the csv module)."""
    q = Rotation.from_euler("x", 60, degrees=True).as_quat()  # x y z w
    traj = Trajectory([1.5, 12.000000001], [[0.25, -3.0, 1e-3], [1, 2, 3]], [q, [0, 0, 0, 1]])
    path = tmp_path / "out" / "gt.csv"
    write_euroc_gt(traj, path)
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    assert ",".join(rows[0]) == HEADER
    assert [r[0] for r in rows[1:]] == ["1500000000", "12000000001"]
    assert [float(v) for v in rows[1][1:4]] == [0.25, -3.0, 1e-3]
    np.testing.assert_array_equal([float(v) for v in rows[1][4:]], [q[3], q[0], q[1], q[2]])
    assert all(len(r) == 8 for r in rows)


def test_round_trip(tmp_path: Path) -> None:
    """write then read: positions bit-exact, rotations to 1e-15, stamps to the float64 step at
    1.4e9 s (integer ns in the file)."""
    rng = np.random.default_rng(11)
    n = 25
    stamps = 1.4e9 + np.cumsum(rng.uniform(0.005, 0.05, n))
    traj = Trajectory(stamps, rng.normal(scale=10, size=(n, 3)),
                      Rotation.random(n, random_state=11).as_quat())
    write_euroc_gt(traj, tmp_path / "rt.csv")
    back = read_euroc_gt(tmp_path / "rt.csv")
    np.testing.assert_array_equal(back.positions, traj.positions)
    np.testing.assert_allclose(back.matrices(), traj.matrices(), atol=1e-15)
    np.testing.assert_allclose(back.timestamps, stamps, rtol=0, atol=5e-10 + 4.8e-7)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("1000,0,0,0,1,0,0,0\n2000,0,0,0,1,0,0\n", "{p} line 2: 7 columns, expected >= 8 {w}"),
        ("# h\n1000,0,0,0,1,0,0,0\n2000,0,zero,0,1,0,0,0\n",
         "{p} line 3: column 3 is 'zero', expected a number {w}"),
        ("1000,0,0,0,1,0,0,0\n2000,0,0,0,0.5,0,0,0\n",
         "{p}: quaternion (qw qx qy qz) in data row 2 has norm 0.5, expected a unit quaternion"),
    ],
    ids=["columns", "not-a-number", "non-unit-quaternion"],
)
def test_malformed_file_is_one_line_naming_file_and_line(tmp_path: Path, text: str,
                                                         message: str) -> None:
    """Each defect: one FormatError line naming the file and the line (or data row)."""
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(FormatError) as err:
        read_euroc_gt(path)
    assert str(err.value) == message.format(p=path, w=WHAT)


def test_seconds_stamps_are_refused(tmp_path: Path) -> None:
    """Stamps with a fraction below 1e12 are seconds, not EuRoC's integer nanoseconds: refused
    naming the file and what the format expects."""
    path = tmp_path / "secs.csv"
    path.write_text("1403715274.312,0,0,0,1,0,0,0\n")
    with pytest.raises(FormatError, match=r"secs\.csv: timestamps look like seconds .*EuRoC CSV "
                                          r"expects integer nanoseconds$"):
        read_euroc_gt(path)


def test_seconds_error_quotes_the_stamp_as_written(tmp_path: Path) -> None:
    """The example stamp in the seconds error is the number (``e.g. 1403715274.312``), not a
    numpy repr."""
    path = tmp_path / "secs.csv"
    path.write_text("1403715274.312,0,0,0,1,0,0,0\n")
    with pytest.raises(FormatError) as err:
        read_euroc_gt(path)
    assert str(err.value) == (f"{path}: timestamps look like seconds (e.g. 1403715274.312); "
                              "EuRoC CSV expects integer nanoseconds")
