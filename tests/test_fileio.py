"""vslam.fileio.write_json_atomic: the file holds exactly the payload, an old file is replaced
whole or not at all, permissions follow the umask, and impossible targets are one error."""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path

import pytest

from vslam.errors import VslamError
from vslam.fileio import OutputPathError, write_json_atomic


def test_payload_round_trips_and_folders_are_made(tmp_path: Path) -> None:
    path = tmp_path / "a" / "b" / "run.json"
    payload = {"ape": 0.125, "frames": [1, 2, 3], "name": "lemniscate"}
    write_json_atomic(path, payload)
    assert json.loads(path.read_text()) == payload
    assert path.read_text().endswith("\n")
    assert [p.name for p in path.parent.iterdir()] == ["run.json"]  # no temp file left


def test_mode_follows_the_umask_as_open_does(tmp_path: Path) -> None:
    old = os.umask(0o027)
    try:
        write_json_atomic(tmp_path / "x.json", {})
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "x.json").stat().st_mode) == 0o640


def test_a_failed_write_keeps_the_old_file_and_leaves_no_temp(tmp_path: Path) -> None:
    path = tmp_path / "run.json"
    write_json_atomic(path, {"v": 1})
    with pytest.raises(TypeError):
        write_json_atomic(path, {"v": object()})  # not JSON-serialisable, mid-dump
    assert json.loads(path.read_text()) == {"v": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.json"]


def test_impossible_targets_are_one_workbench_error(tmp_path: Path) -> None:
    with pytest.raises(OutputPathError, match="is a folder, expected a file path"):
        write_json_atomic(tmp_path, {})
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(OutputPathError, match="is a file, expected a folder"):
        write_json_atomic(blocker / "sub" / "run.json", {})
    assert issubclass(OutputPathError, VslamError) and issubclass(OutputPathError, OSError)
