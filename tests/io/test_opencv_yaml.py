"""vslam.io.opencv_yaml: ORB-SLAM3-style OpenCV YAML read to known values, and every way it
can be wrong named by file, line or key (never a silent default)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from vslam.errors import FormatError, InputFileError
from vslam.io.opencv_yaml import open_opencv_yaml, read_matrix, read_real, read_string

GOOD = """%YAML:1.0
# a comment
Camera.fx: 435.25
Camera.name: "left"
Camera.fps: "20"
Camera.list: [1, 2]
T_c1_c2: !!opencv-matrix
   rows: 2
   cols: 3
   dt: f
   data: [1.0, 2.0, 3.0, 4.0, 5.0, 6.5]
"""


def _write(tmp_path: Path, text: str, name: str = "s.yaml") -> Path:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


def test_values_are_read_as_written(tmp_path: Path) -> None:
    path = _write(tmp_path, "\ufeff" + GOOD)  # a byte-order mark is fine, as for OpenCV
    fs, dropped = open_opencv_yaml(path)
    try:
        assert dropped == []
        assert read_real(fs, "Camera.fx", path) == 435.25
        assert read_real(fs, "Camera.fps", path) == 20.0  # numeric text is a number
        assert read_real(fs, "Camera.missing", path, required=False) is None
        assert read_string(fs, "Camera.name") == "left"
        assert read_string(fs, "Camera.fx") == "" and read_string(fs, "nope") == ""
        m = read_matrix(fs, "T_c1_c2", path)
        assert m is not None and m.dtype == np.float64
        np.testing.assert_array_equal(m, [[1.0, 2.0, 3.0], [4.0, 5.0, 6.5]])
        assert read_matrix(fs, "absent", path, required=False) is None
    finally:
        fs.release()


def test_wrong_types_name_the_key(tmp_path: Path) -> None:
    path = _write(tmp_path, GOOD)
    fs, _ = open_opencv_yaml(path)
    try:
        with pytest.raises(FormatError, match=re.escape("missing Camera.fy")):
            read_real(fs, "Camera.fy", path)
        with pytest.raises(FormatError, match=re.escape("name must be a number, got 'left'")):
            read_real(fs, "Camera.name", path)
        with pytest.raises(FormatError, match=re.escape("list must be a number, got a list")):
            read_real(fs, "Camera.list", path)
        with pytest.raises(FormatError, match=re.escape("Camera.fx must be an !!opencv-matrix")):
            read_matrix(fs, "Camera.fx", path)
    finally:
        fs.release()


def test_a_parse_error_names_the_line_and_entry(tmp_path: Path) -> None:
    bad = GOOD.replace("   cols: 3", "      cols: 3")  # line 9, inside T_c1_c2
    path = _write(tmp_path, bad + "Later: 1\n")
    with pytest.raises(FormatError, match=r"s\.yaml:9: not valid OpenCV YAML \(in T_c1_c2\)"):
        open_opencv_yaml(path)
    # the caller may say it does not read that entry: it is left out and the rest parsed
    fs, dropped = open_opencv_yaml(path, droppable=lambda key: key == "T_c1_c2")
    try:
        assert dropped == ["T_c1_c2"]
        assert read_real(fs, "Camera.fx", path) == 435.25
        assert read_real(fs, "Later", path) == 1.0
    finally:
        fs.release()


@pytest.mark.parametrize(
    ("content", "match"),
    [(b"", "empty file"), (b"\xff\xfe\x00\x01binary", "not a text file"),
     (b"%YAML:1.0\n- 1\n- 2\n", "expected a mapping")],
    ids=["empty", "binary", "sequence"],
)
def test_files_that_are_not_settings_are_refused(tmp_path: Path, content: bytes,
                                                 match: str) -> None:
    path = tmp_path / "x.yaml"
    path.write_bytes(content)
    with pytest.raises(FormatError, match=match):
        open_opencv_yaml(path)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(InputFileError, match="calibration file not found"):
        open_opencv_yaml(tmp_path / "none.yaml")
