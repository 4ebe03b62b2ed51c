"""vslam.io.text_table: numeric tables parsed to the values written, and each malformed line
named (file, line, column, what was expected) — the shared core of the TUM/KITTI/EuRoC
readers."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest

from vslam.errors import FormatError, InputFileError
from vslam.io.text_table import check_quaternions, check_stamps, first_data_line, read_table


def _file(tmp_path: Path, text: str, name: str = "t.txt") -> Path:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


def test_rows_are_the_numbers_written(tmp_path: Path) -> None:
    p = _file(tmp_path, "# header\n\n1 2.5 -3e2\n4 5 6  # trailing comment\n")
    np.testing.assert_array_equal(read_table(p, 3), [[1.0, 2.5, -300.0], [4.0, 5.0, 6.0]])
    c = _file(tmp_path, "1, 2\n3, 4\n", "c.csv")
    np.testing.assert_array_equal(read_table(c, (2, 3), delimiter=","), [[1, 2], [3, 4]])
    assert first_data_line(p) == "1 2.5 -3e2"


@pytest.mark.parametrize(
    ("text", "ncols", "match"),
    [
        ("1 2 3\n4 5\n", 3, r"line 2: 2 columns, expected 3 \(poses\)"),
        ("1 2 3\n4 x 6\n", 3, r"line 2: column 2 is 'x', expected a number \(poses\)"),
        ("1 2 3\n4 1_000 6\n", 3, r"line 2: column 2 is '1_000'"),  # Python float() would take it
        ("1 2\n3 4 5\n", (2, 3), r"line 2: 3 columns, expected 2 as in the first data line"),
        ("1 2 3\n4 nan 6\n", 3, r"non-finite value in data row 2"),
        ("# only a comment\n", 3, r"no data rows \(poses\)"),
    ],
    ids=["short-row", "word", "underscore", "mixed-counts", "nan", "empty"],
)
def test_malformed_tables_name_the_line(tmp_path: Path, text: str,
                                        ncols: int | tuple[int, ...], match: str) -> None:
    with pytest.raises(FormatError, match=match):
        read_table(_file(tmp_path, text), ncols, what="poses")


def test_missing_file_and_folder(tmp_path: Path) -> None:
    with pytest.raises(InputFileError, match="poses file not found"):
        read_table(tmp_path / "none.txt", 3, what="poses")
    with pytest.raises(InputFileError, match="expected a poses file, found a folder"):
        read_table(tmp_path, 3, what="poses")


def test_non_unit_quaternion_names_its_row() -> None:
    q = np.array([[0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 1.0005], [0.0, 0.0, 0.0, 1.1]])
    check_quaternions(Path("f.txt"), q[:2], "qx qy qz qw")  # within UNIT_QUAT_TOL: accepted
    with pytest.raises(FormatError, match=r"f\.txt: quaternion \(qx qy qz qw\) in data row 3 "
                                          r"has norm 1\.1"):
        check_quaternions(Path("f.txt"), q, "qx qy qz qw")


def test_nanosecond_stamps_are_refused_where_seconds_are_expected() -> None:
    ns = np.array([1.4e18, 1.4e18 + 5e7])
    with pytest.raises(FormatError, match="look like nanoseconds"):
        check_stamps("f.txt", ns)
    check_stamps("f.txt", ns, expect="ns")  # the EuRoC reader expects them


def test_unsorted_and_duplicate_stamps_warn_and_are_kept(caplog: pytest.LogCaptureFixture
                                                         ) -> None:
    with caplog.at_level(logging.WARNING):
        check_stamps("f.txt", np.array([0.0, 1.0, 0.5, 2.0, 2.0]))
    assert "data row 3 goes back in time" in caplog.text
    assert "1 duplicated timestamp(s) (first 2.000000000 at data row 5)" in caplog.text
