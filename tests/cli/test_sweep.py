"""``vslam sweep`` end to end with the real ``vslam run``, grid validation before any run, and
the optuna search over the same runner and store."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from tuning.grid import SearchSpace, settings_hash
from tuning.runner import LocalExecutor, RunCommand
from tuning.search import run_search
from tuning.store import ResultsStore
from vslam.cli.main import main

MARK = re.compile(r"\\textcolor\{darkergreen\}\{([^}]*)\}")
SEQ = "synthetic:lemniscate?laps=0.05&speed=1&rate=10&width=480&height=320"


def test_unknown_key_and_out_of_range_rejected_before_any_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    grid = tmp_path / "g.yaml"
    grid.write_text("ORBextractor.nFeaturez: [1000]\n")
    out = tmp_path / "out"
    assert main(["sweep", SEQ, "--grid", str(grid), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "ORBextractor.nFeatures" in err[0]  # lists the valid keys
    assert not (out / "results.sqlite").exists()  # nothing ran
    grid.write_text("ORBextractor.iniThFAST: [12, 400]\n")
    assert main(["sweep", SEQ, "--grid", str(grid), "--out", str(out)]) == 2
    assert "iniThFAST" in capsys.readouterr().err
    assert not (out / "results.sqlite").exists()


@pytest.mark.slow
def test_sweep_runs_real_slam_and_writes_tables(tmp_path: Path) -> None:
    grid = tmp_path / "g.yaml"
    grid.write_text("grid:\n  ORBextractor.nFeatures: [600, 1000]\n  Stereo.ThDepth: [40]\n")
    out = tmp_path / "out"
    rc = main(["sweep", SEQ, "--grid", str(grid), "--workers", "2", "--out", str(out),
               "--max-frames", "25"])
    assert rc == 0
    summary = json.loads((out / "summary.json").read_text())
    cells = {(c["sequence"], c["settings"]["ORBextractor.nFeatures"]): c
             for c in summary["cells"]}
    assert len(cells) == 2
    for nf in (600, 1000):
        ok = cells[(SEQ, nf)]
        assert ok["runs"] == 1 and ok["failed"] == 0
        # scored against the synthetic INS (σ 5 cm): tens of mm, never zero; exact truth: mm
        assert 5.0 < ok["ape_odom_mm"] < 200.0
        assert 0.0 < ok["ape_odom_truth_mm"] < 30.0
        assert 0.0 < ok["cpu_percent"] <= 100.0 and ok["fps"] > 0
    for name in ("tables.md", "tables.csv", "pareto.png", "table_0_thdepth40.tex"):
        assert (out / name).exists(), name
    assert "APE KF (mm)" in (out / "tables.md").read_text()
    # one settings hash: the store's key is the hash of every setting the run reports it
    # used (its run.json hash also covers the sequence's camera), 25 frames each
    with ResultsStore(out / "results.sqlite") as store:
        rows = store.rows()
    assert len(rows) == 2
    for row in rows:
        run = json.loads((Path(row.out_dir or "") / "run.json").read_text())
        used = {k: v for k, v in run["settings"].items() if k != "camera"}
        assert row.key.settings_hash == settings_hash(used) and run["frames"] == 25
    # another frame limit is another run, not a 'skipped' reuse of the 25-frame rows
    assert main(["sweep", SEQ, "--grid", str(grid), "--out", str(out), "--max-frames", "10",
                 "--no-plot"]) == 0
    with ResultsStore(out / "results.sqlite") as store:
        frames = sorted(r.metrics["frames"] for r in store.rows())
    assert frames == [10, 10, 25, 25]


@pytest.mark.slow
def test_optuna_search_uses_the_same_runner_and_store(tmp_path: Path) -> None:
    pytest.importorskip("optuna")
    space = SearchSpace((("ORBextractor.nFeatures", 500.0, 1200.0, True),))
    res = run_search(space, (SEQ,), 3, LocalExecutor(1, RunCommand()), tmp_path / "r.sqlite",
                     tmp_path, objective="ape_odom_truth_mm", max_frames=20)
    assert len(res.cells) >= 2  # TPE may repeat a value; repeated cells are resumed, not rerun
    assert res.best is not None
    nf = res.best.settings["ORBextractor.nFeatures"]
    assert 500 <= nf <= 1200
    assert res.best.get("ape_odom_truth_mm") == min(c.get("ape_odom_truth_mm") for c in res.cells)


def test_table_style_paper_writes_the_papers_layout(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``--table-style paper`` through the CLI (runs by the fake ``vslam run``): 7 columns,
    rows by FAST then nFeat, two decimals for CPU/Mem, one label per table; a wrong style is
    one error line before any run."""
    import sys

    fake = Path(__file__).resolve().parents[1] / "support" / "tuning_fake_run.py"
    grid = tmp_path / "g.yaml"
    grid.write_text("grid:\n  ORBextractor.nFeatures: [2000, 1000]\n"
                    "  ORBextractor.iniThFAST: [20, 12]\n  Stereo.ThDepth: [40, 50]\n")
    out = tmp_path / "out"
    base = ["sweep", SEQ, "--grid", str(grid), "--out", str(out), "--no-plot",
            "--launcher", f"{sys.executable} {fake}", "--workers", "2"]
    with pytest.raises(SystemExit) as stop:  # argparse's choices, one line (main.py)
        main([*base, "--table-style", "latex"])
    assert stop.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--table-style" in err[0] and "paper" in err[0]
    assert not (out / "results.sqlite").exists()
    assert main([*base, "--repeat", "2", "--table-style", "paper"]) == 0
    printed = capsys.readouterr().out
    assert "Mem (%)" in printed and "APE Odom. truth" not in printed  # the paper's 7 columns
    texs = sorted(out.glob("table_*_thdepth*.tex"))
    assert len(texs) == 2
    labels = []
    for tex in texs:
        lines = tex.read_text().splitlines()
        body = lines[lines.index(r"\midrule") + 1:lines.index(r"\bottomrule")]
        lead = [tuple(r.split(" & ")[:2]) for r in body]
        assert lead == [("1", "12"), ("2", "12"), ("1", "20"), ("2", "20")]  # FAST, then nFeat
        cpu_mem = body[0].removesuffix(r" \\").split(" & ")[-2:]
        # the fake run's CPU is nFeatures / 100 and Mem 1.5, the same in both repetitions
        assert [MARK.sub(r"\1", v) for v in cpu_mem] == ["10.00 $\\pm$ 0.00",
                                                          "1.50 $\\pm$ 0.00"]
        assert all(len(r.split(" & ")) == 7 for r in body)
        labels += [ln for ln in lines if ln.startswith(r"\label")]
    assert len(labels) == 2 and len(set(labels)) == 2
    md = (out / "tables.md").read_text()
    assert "| nFeat ×1000 | FAST ini | APE KF (mm) | APE Odom. (mm) | RPE Odom. (mm) | CPU (%) " \
           "| Mem (%) |" in md and "Welch's t-test" in md
