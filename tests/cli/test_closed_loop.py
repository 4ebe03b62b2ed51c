"""Tests of ``vslam closed-loop``: JSON output with exactly the documented keys, the --out
folder the report reads, and one-line errors with exit code 2 on bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from control_loop.scenarios import CLOSED_LOOP_GAINS, JSON_KEYS
from vslam.cli.main import main


def test_closed_loop_writes_json_and_series(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out_json = tmp_path / "runs.json"
    out_dir = tmp_path / "out"
    rc = main(
        [
            "closed-loop",
            "--terrain",
            "asphalt",
            "--config",
            "no-nmpc",
            "--laps",
            "0.02",
            "--pose-source",
            "truth",
            "--quiet",
            "--json",
            str(out_json),
            "--out",
            str(out_dir),
        ]
    )
    assert rc == 0
    doc = json.loads(out_json.read_text())
    assert list(doc) == ["runs"] and len(doc["runs"]) == 1
    run = doc["runs"][0]
    assert tuple(run) == JSON_KEYS
    assert run["terrain"] == "asphalt" and run["config"] == "no-nmpc"
    assert run["completed"] is True and run["stopped_by"] is None
    assert run["nmpc_ms_p50"] is None
    assert run["min_margin"] == pytest.approx(0.4 - run["max_E"])
    full = json.loads((out_dir / "closed_loop.json").read_text())
    assert full["runs"][0]["max_E"] == run["max_E"]
    assert full["rsdnn_ki"] == CLOSED_LOOP_GAINS.ki  # the default low level is recorded
    assert full["runs"][0]["stop_explained"] is None  # completed: nothing to explain
    with np.load(out_dir / "asphalt_no-nmpc.npz") as z:
        assert {"t", "pose", "ref", "E", "state", "wheel_ref", "wheel_meas"} <= set(z.files)
        assert z["E"].max() == pytest.approx(run["max_E"], abs=0.01)
    assert "completed" in capsys.readouterr().out  # the results table


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--laps", "0"], "--laps"),
        (["--laps", "nan"], "--laps"),
        (["--horizon-s", "4.1"], "--horizon-s"),
        (["--nmpc-period-ms", "0.5"], "--nmpc-period-ms"),
        (["--dt-ocp", "-1"], "--dt-ocp"),
        (["--rsdnn-ki", "-5"], "--rsdnn-ki"),
    ],
)
def test_bad_values_exit_2_with_one_line(
    argv: list[str], needle: str, capsys: pytest.CaptureFixture[str]
) -> None:
    rc = main(["closed-loop", "--quiet", "--terrain", "asphalt", "--config", "no-nmpc", *argv])
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("vslam: error:") and needle in err[0]


def test_bad_choice_is_rejected_by_argparse(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["closed-loop", "--terrain", "mud"])
    assert exc.value.code == 2
    assert "invalid choice" in capsys.readouterr().err


def test_unknown_slam_setting_exits_2_listing_valid_keys(
    capsys: pytest.CaptureFixture[str],
) -> None:
    rc = main(["closed-loop", "--quiet", "--terrain", "asphalt", "--config", "full",
               "--set", "ORBextractor.nFeatur=2000"])
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "ORBextractor.nFeatures" in err[0]


@pytest.mark.slow
def test_slam_in_the_loop_completes_and_reports_received_pose_accuracy(tmp_path: Path) -> None:
    out_json = tmp_path / "runs.json"
    rrd = tmp_path / "cl.rrd"
    rc = main(["closed-loop", "--quiet", "--terrain", "asphalt", "--config", "full",
               "--laps", "0.03", "--pose-source", "slam", "--json", str(out_json),
               "--out", str(tmp_path / "out"), "--rerun", str(rrd)])
    assert rc == 0
    run = json.loads(out_json.read_text())["runs"][0]
    assert run["completed"] is True and run["stopped_by"] is None
    assert run["max_E"] < 0.1
    # The controller received SLAM poses, a few mm to cm from truth, and their accuracy agrees
    # with the SLAM's own SE(3)-aligned score (they differ only through the camera lever arm).
    assert 0.0 < run["pose_ape_rmse"] < 0.05
    assert run["pose_ape_se3_rmse"] == pytest.approx(run["slam_ape_se3_rmse"], abs=0.01)
    assert run["slam"]["lost"] == 0 and run["slam"]["delivered"] > 50
    assert rrd.stat().st_size > 100_000  # robot, reference, SLAM poses, images, map points
