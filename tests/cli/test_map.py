"""``vslam run --save-map / --load-map / --localization-only`` through the real CLI.

The map built by one ``vslam run`` is the map the next one localises in: its ``run.json``
records the file and the mode, adds no keyframe, and ``vslam eval ape --align none`` of its
``frames.tum`` against its ``ground_truth.tum`` (written in the map's frame) is the figure
``run.json`` states and stays within the issue's 1.5x of the mapping run's. A map that cannot
be written costs none of the run's other outputs.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.support.bad_input import run_cli

SMALL = "speed=1&rate=10&width=320&height=240"
MAPPING = f"synthetic:lemniscate?laps=0.06&{SMALL}"
LOCALISE = f"synthetic:lemniscate?laps=0.03&start=0.02&noise_seed=1&{SMALL}"


def _eval_noalign(out: Path, capsys: pytest.CaptureFixture[str]) -> float:
    """``vslam eval ape ground_truth.tum frames.tum --align none`` of a run folder: the RMSE."""
    js = out / "ape.json"
    code, _o, err = run_cli(["eval", "ape", str(out / "ground_truth.tum"),
                             str(out / "frames.tum"), "--align", "none", "--json", str(js)],
                            capsys)
    assert code == 0, err
    return float(json.loads(js.read_text())["rmse"])


@pytest.mark.slow
def test_save_then_localise(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    m = tmp_path / "site.vmap"
    code, _o, err = run_cli(["run", MAPPING, "--deterministic", "--quiet", "--reference",
                             "truth", "--save-map", str(m), "--out", str(tmp_path / "a")], capsys)
    assert code == 0, err
    a = json.loads((tmp_path / "a" / "run.json").read_text())
    assert a["saved_map"] == str(m) and a["saved_map_bytes"] == m.stat().st_size > 0
    code, _o, err = run_cli(["run", LOCALISE, "--deterministic", "--quiet", "--reference",
                             "truth", "--load-map", str(m), "--localization-only", "--out",
                             str(tmp_path / "b")], capsys)
    assert code == 0, err
    b = json.loads((tmp_path / "b" / "run.json").read_text())
    assert b["loaded_map"] == str(m) and b["localization_only"] is True
    assert b["mode"] == "deterministic" and b["ground_truth_frame"] == "map 0"
    assert b["keyframes_created"] == 0 and b["first_pose_frame"] < 10
    own, loc = _eval_noalign(tmp_path / "a", capsys), _eval_noalign(tmp_path / "b", capsys)
    assert own == pytest.approx(a["ape_odom_rmse_noalign"], abs=1e-6)
    assert loc == pytest.approx(b["ape_odom_rmse_noalign"], abs=1e-6)
    assert loc <= 1.5 * own, (loc, own)


def test_a_map_that_cannot_be_written_keeps_the_outputs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "plain.txt").write_text("a file, not a folder\n")
    bad = tmp_path / "plain.txt" / "m.vmap"
    out = tmp_path / "o"
    code, _o, err = run_cli(["run", f"synthetic:lemniscate?laps=0.01&{SMALL}", "--quiet",
                             "--save-map", str(bad), "--out", str(out)], capsys)
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert code == 2 and "Traceback" not in err
    assert lines[-1].startswith("vslam: error: ") and "m.vmap" in lines[-1]
    for name in ("frames.tum", "keyframes.tum", "frames_final.tum", "ground_truth.tum"):
        assert (out / name).stat().st_size > 0, name
    rec = json.loads((out / "run.json").read_text())
    assert rec["saved_map"] == str(bad) and rec["saved_map_bytes"] is None
    assert "m.vmap" in rec["map_save_error"] and rec["tracked_frames"] > 0
