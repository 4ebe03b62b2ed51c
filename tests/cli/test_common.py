"""vslam.cli.common.emit_json: ``-`` prints the payload on stdout, a path gets the same JSON
written atomically (the ``--json`` flag of eval, info, actuation, closed-loop)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from vslam.cli.common import emit_json
from vslam.fileio import OutputPathError


def test_dash_is_stdout_and_a_path_is_a_file(tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    payload = {"metric": "ape", "rmse": 0.0125, "pairs": 3}
    emit_json("-", payload)
    out = capsys.readouterr().out
    assert json.loads(out) == payload and out.endswith("}\n")
    emit_json(str(tmp_path / "sub" / "m.json"), payload)
    assert json.loads((tmp_path / "sub" / "m.json").read_text()) == payload
    assert capsys.readouterr().out == ""


def test_a_folder_target_is_the_workbench_error(tmp_path: Path) -> None:
    with pytest.raises(OutputPathError, match="is a folder"):
        emit_json(str(tmp_path), {})
