"""``vslam synth``: writes readable files; user errors give one line and exit code 2."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from vslam.cli.main import main


def test_synth_euroc_writes_readable_folder(tmp_path: Path) -> None:
    out = tmp_path / "run"
    rc = main(["synth", "lemniscate", "--out", str(out), "--set", "duration=0.1", "-q"])
    assert rc == 0
    assert (out / "mav0" / "cam0" / "data.csv").is_file()
    meta = json.loads((out / "synthetic.json").read_text())
    assert meta["frames"] == 3 and meta["uri"].startswith("synthetic:lemniscate")
    tum = (out / "ins_left_cam.tum").read_text().splitlines()
    assert len([ln for ln in tum if ln and not ln.startswith("#")]) == 3
    from vslam.io import open_sequence

    with open_sequence(f"euroc:{out}") as seq:
        assert len(seq) == 3


def test_synth_rosbag1(tmp_path: Path) -> None:
    rc = main(["synth", "straight", "--out", str(tmp_path), "--format", "rosbag1",
               "--set", "duration=0.1", "--set", "distance=4", "--set", "density=0", "-q"])
    assert rc == 0
    assert (tmp_path / "straight.bag").is_file()


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--set", "bogus=1"], "valid keys are"),
        (["--set", "laps"], "expected key=value"),
        (["--set", "laps=zero"], "laps='zero'"),
    ],
)
def test_synth_user_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                           args: list[str], needle: str) -> None:
    rc = main(["synth", "lemniscate", "--out", str(tmp_path / "o"), "-q", *args])
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("vslam: error:") and needle in err and "\n" not in err


def test_synth_unknown_name(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["synth", "circle", "--out", str(tmp_path), "-q"]) == 2
    assert "lemniscate" in capsys.readouterr().err
