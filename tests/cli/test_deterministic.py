"""``vslam run --deterministic`` and ``vslam sweep --deterministic`` from the command line: the
same bytes in another process with other thread pools, refusals in one line, and sweep
repetitions that differ only by their seed."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tuning.grid import settings_hash
from tuning.runner import run_seed
from tuning.store import ResultsStore, RunKey
from vslam.cli.main import main

SEQ = "synthetic:lemniscate?laps=0.05&speed=1&rate=10&width=480&height=320"
OUTPUTS = ("frames.tum", "keyframes.tum", "frames_final.tum")


def _run_args(out: Path, seed: int, frames: int) -> list[str]:
    """``vslam run`` arguments of a short deterministic run."""
    return ["run", SEQ, "--out", str(out), "--deterministic", "--seed", str(seed),
            "--max-frames", str(frames), "--quiet"]


@pytest.mark.slow
def test_another_process_with_one_thread_everywhere_writes_the_same_bytes(
    tmp_path: Path,
) -> None:
    """In this process (default pools) and in a fresh one whose BLAS, OpenMP and numba pools
    are one thread each: the same files, the same figures, ``mode`` recorded."""
    assert main(_run_args(tmp_path / "here", 3, 12)) == 0
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
           "MKL_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"}
    subprocess.run([sys.executable, "-m", "vslam.cli", *_run_args(tmp_path / "there", 3, 12)],
                   check=True, env=env, capture_output=True, timeout=600)
    for name in OUTPUTS:
        assert (tmp_path / "here" / name).read_bytes() == (tmp_path / "there" / name).read_bytes()
    here, there = (json.loads((tmp_path / d / "run.json").read_text()) for d in ("here", "there"))
    assert here["mode"] == there["mode"] == "deterministic" and here["seed"] == 3
    assert here["tracked_frames"] == 12 and here["keyframes_created"] >= 2
    for key in ("ape_kf_rmse", "ape_odom_rmse", "rpe_odom_rmse", "ape_odom_rmse_truth"):
        assert here[key] == there[key], key


def test_deterministic_with_realtime_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main([*_run_args(tmp_path / "o", 3, 5), "--realtime"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("vslam: error: --deterministic")
    assert not (tmp_path / "o" / "run.json").exists()


@pytest.mark.parametrize("extra", [["--search", "optuna"], ["--realtime"]])
def test_sweep_refuses_what_cannot_repeat_before_any_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], extra: list[str]
) -> None:
    grid = tmp_path / "g.yaml"
    grid.write_text("grid:\n  ORBextractor.nFeatures: [600]\n")
    out = tmp_path / "out"
    assert main(["sweep", SEQ, "--grid", str(grid), "--out", str(out), "--deterministic",
                 *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--deterministic" in err[0]
    assert not (out / "results.sqlite").exists()


@pytest.mark.slow
def test_sweep_repetitions_differ_only_by_their_seed(tmp_path: Path) -> None:
    """Each repetition is a deterministic run with the runner's per-repetition seed (a hash
    of cell, sequence and repetition): ``vslam run --deterministic --seed S`` by hand gives
    the repetition's bytes again."""
    grid = tmp_path / "g.yaml"
    grid.write_text("grid:\n  ORBextractor.nFeatures: [600]\n")
    out = tmp_path / "out"
    assert main(["sweep", SEQ, "--grid", str(grid), "--out", str(out), "--repeat", "2",
                 "--max-frames", "8", "--workers", "1", "--deterministic", "--no-plot"]) == 0
    with ResultsStore(out / "results.sqlite") as store:
        rows = sorted(store.rows(), key=lambda r: r.key.repetition)
    assert [r.status for r in rows] == ["ok", "ok"]
    h = settings_hash({"ORBextractor.nFeatures": 600})
    seeds = []
    for row in rows:
        assert row.key.settings_hash == h
        run = json.loads((Path(row.out_dir or "") / "run.json").read_text())
        assert run["mode"] == "deterministic" and run["seed"] == row.seed
        assert row.seed == run_seed(RunKey(h, SEQ, row.key.repetition, row.key.variant))
        seeds.append(row.seed)
    assert seeds[0] != seeds[1]
    again = tmp_path / "again"
    assert main([*_run_args(again, seeds[0], 8),
                 "--set", "ORBextractor.nFeatures=600"]) == 0
    rep0 = Path(rows[0].out_dir or "")
    for name in OUTPUTS:
        assert (again / name).read_bytes() == (rep0 / name).read_bytes(), name
