"""reports.runs: how the report names cells and runs and what it warns about a run, from
run.json contents written here (the words a reader sees)."""

from __future__ import annotations

import json
from pathlib import Path

from reports.runs import (
    cell_label,
    read_json,
    repetition,
    run_reference_kind,
    run_warnings,
    standalone_identity,
)


def _run(tmp_path: Path, name: str, doc: object) -> Path:
    d = tmp_path / name
    d.mkdir()
    (d / "run.json").write_text(json.dumps(doc))
    return d


def test_cell_label_orders_the_grid_keys_then_the_rest() -> None:
    s = {"Stereo.ThDepth": 40, "ORBextractor.iniThFAST": 20, "ORBextractor.nFeatures": 2000,
         "ORBextractor.scaleFactor": 1.2}
    assert cell_label(s) == ("nFeatures 2000 · iniThFAST 20 · ThDepth 40 · "
                             "ORBextractor.scaleFactor 1.2")
    assert cell_label({}) == "default settings"


def test_repetition_from_the_folder_name() -> None:
    assert repetition(Path("sweep/runs/abc_seq0_rep2")) == 2
    assert repetition(Path("sweep/runs/abc_rep12")) == 12
    assert repetition(Path("runs/k90")) is None
    assert repetition(Path("runs/rep3_old")) is None


def test_read_json_is_none_for_absent_broken_or_non_object_files(tmp_path: Path) -> None:
    assert read_json(tmp_path / "none.json") is None
    (tmp_path / "bad.json").write_text("{not json")
    assert read_json(tmp_path / "bad.json") is None
    (tmp_path / "list.json").write_text("[1, 2]")
    assert read_json(tmp_path / "list.json") is None
    (tmp_path / "ok.json").write_text('{"a": 1}')
    assert read_json(tmp_path / "ok.json") == {"a": 1}


def test_run_warnings_list_every_reason_to_distrust_a_trajectory(tmp_path: Path) -> None:
    d = _run(tmp_path, "r_rep0", {
        "warnings": ["ground truth covers 80 % of the run"], "frames": 200, "lost_frames": 3,
        "skipped_frames": 0, "frozen_frames": 2, "relocalizations": 1, "maps": 2,
    })
    assert run_warnings(d) == [
        "ground truth covers 80 % of the run", "3 of 200 frames lost",
        "2 of 200 frozen frames held", "1 relocalisations", "tracking restarted: 2 maps",
    ]
    clean = _run(tmp_path, "clean", {"frames": 10, "lost_frames": 0, "maps": 1,
                                     "relocalizations": False})
    assert run_warnings(clean) == []
    empty = tmp_path / "empty"
    empty.mkdir()
    assert run_warnings(empty) == ["no readable run.json"]


def test_identity_and_reference_of_a_standalone_run(tmp_path: Path) -> None:
    d = _run(tmp_path, "cell_rep1", {
        "reference": "ins",
        "settings": {"ORBextractor": {"nFeatures": 1000, "iniThFAST": 12}, "Viewer": {"x": 1}},
    })
    ident = standalone_identity(d)
    assert ident.settings == {"ORBextractor.nFeatures": 1000, "ORBextractor.iniThFAST": 12}
    assert ident.repetition == 1
    assert ident.words() == f"cell nFeatures 1000 · iniThFAST 12, repetition 1 ({d})"
    assert run_reference_kind(d) == "ins"
    assert run_reference_kind(tmp_path) is None
