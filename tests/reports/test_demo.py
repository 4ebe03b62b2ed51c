"""``vslam demo`` as a library pipeline (``reports.demo.run_demo``): every stage writes what its
subcommand writes, the sweep table's numbers are what ``vslam eval`` gives on the run folders,
the best cell is the one with the lowest APE against exact truth, and the closed-loop results
load back as the report the pipeline returned."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from control_loop.report import ClosedLoopReport
from reports.demo import DemoParams, run_demo
from vslam.cli.main import main


def _eval_ape(tmp: Path, ref: Path, est: Path) -> float:
    """``vslam eval ape REF EST --align se3``'s RMSE (m)."""
    out = tmp / f"eval_{len(list(tmp.glob('eval_*')))}.json"
    assert main(["eval", "ape", str(ref), str(est), "--align", "se3", "--json", str(out)]) == 0
    return float(json.loads(out.read_text())["rmse"])


def _md_rows(md: str) -> dict[str, list[str]]:
    """Markdown table rows by their first column (nFeatures in thousands), bold removed."""
    rows: dict[str, list[str]] = {}
    header: list[str] = []
    for line in md.splitlines():
        if not line.startswith("|") or line.startswith("|---"):
            continue
        cells = [c.strip().strip("*") for c in line.strip("|").split("|")]
        if cells[0].startswith("nFeat"):
            header = cells
            continue
        rows[cells[0]] = cells
    rows["header"] = header
    return rows


def test_demo_sweeps_the_rough_site_and_the_old_world_stays_reachable() -> None:
    """The demo's default sequence is the rough work site (issue 14): SLAM is handed the
    calibration errors ``datasets/presets/rough-site.yaml`` sets, and the cameras heave and
    roll on the rough ground; ``preset=default`` over the same path still glides flat."""
    import yaml

    from vslam.cli.main import build_parser
    from vslam.io.sequences import open_sequence

    preset = yaml.safe_load((Path(__file__).resolve().parents[2] / "datasets" / "presets"
                             / "rough-site.yaml").read_text())
    demo = build_parser().parse_args(["demo"])
    assert demo.sequence == DemoParams().sequence  # the CLI and the library agree
    with open_sequence(demo.sequence) as seq:
        errs = seq.calib_errors
        gt = seq.ground_truth
    assert (errs.baseline_scale, errs.rot_deg, errs.fx_scale, errs.cx_px) == (
        preset["calib_baseline_scale"], preset["calib_rot_deg"], preset["calib_fx_scale"],
        preset["calib_cx_px"])
    assert seq.camera.baseline == pytest.approx(0.32 * preset["calib_baseline_scale"])
    roll = gt.rotations.as_euler("xyz", degrees=True)[:, 0]
    assert gt.positions[:, 2].std() > 0.005 and roll.std() > 0.1  # heave (m), roll (deg)
    flat_uri = demo.sequence.replace("preset=rough-site", "preset=default")
    with open_sequence(flat_uri) as flat:
        assert flat.ground_truth.positions[:, 2].std() < 1e-9
        assert flat.camera.baseline == 0.32
        assert len(flat) == len(seq)


@pytest.mark.slow
def test_demo_pipeline_writes_every_stage_and_its_table_equals_vslam_eval(
        tmp_path: Path) -> None:
    grid = tmp_path / "grid.yaml"
    grid.write_text("grid:\n  ORBextractor.nFeatures: [1000, 1500]\n"
                    "fixed:\n  ORBextractor.iniThFAST: 20\n  Stereo.ThDepth: 40\n")
    out = tmp_path / "demo"
    stages: list[str] = []
    res = run_demo(DemoParams(out=out, workers=2, pose_source="truth", laps=0.02,
                              grid=str(grid), max_frames=40, actuation_s=4.0,
                              terrains=("asphalt",), configs=("no-nmpc",)),
                   on_stage=stages.append)
    assert [s[:3] for s in stages] == ["1/4", "2/4", "3/4", "4/4"]
    for name in ("sweep/summary.json", "sweep/tables.md", "sweep/tables.csv",
                 "sweep/pareto.png", "actuation.json", "closed_loop/closed_loop.json",
                 "closed_loop/asphalt_no-nmpc.npz", "report/index.html"):
        assert (out / name).stat().st_size > 0, name

    # The sweep's figures are what `vslam eval` computes on each run's own outputs.
    cells = json.loads((out / "sweep" / "summary.json").read_text())["cells"]
    assert len(cells) == 2 and all(c["runs"] == 1 and c["failed"] == 0 for c in cells)
    rows = _md_rows((out / "sweep" / "tables.md").read_text())
    truth_col = rows["header"].index("APE Odom. truth (mm)")
    ins_col = rows["header"].index("APE Odom. (mm)")
    truth_mm: dict[int, float] = {}
    for c in cells:
        run_dir = Path(c["run_dirs"][0])
        est = run_dir / "frames.tum"
        truth = _eval_ape(tmp_path, run_dir / "ground_truth.tum", est) * 1000
        ins = _eval_ape(tmp_path, run_dir / "ins.tum", est) * 1000
        assert c["ape_odom_truth_mm"] == pytest.approx(truth, abs=2e-3)  # run.json: 1e-6 m
        assert c["ape_odom_mm"] == pytest.approx(ins, abs=2e-3)
        row = rows[f"{c['settings']['ORBextractor.nFeatures'] / 1000:g}"]
        assert float(row[truth_col]) == pytest.approx(truth, abs=0.005 + 2e-3)  # 2 decimals
        assert float(row[ins_col]) == pytest.approx(ins, abs=0.05 + 2e-3)  # 1 decimal
        truth_mm[c["settings"]["ORBextractor.nFeatures"]] = truth
    # the closed loop ran the cell with the lowest APE against exact truth
    assert res.best_settings["ORBextractor.nFeatures"] == min(truth_mm, key=truth_mm.get)
    assert res.best_settings["ORBextractor.iniThFAST"] == 20

    # Closed loop: the saved report is the one returned, its series the run's E.
    saved = ClosedLoopReport.load(out / "closed_loop")
    assert saved.to_json() == res.closed_loop.to_json()
    (run,) = saved.runs
    assert (run.terrain, run.config, run.pose_source) == ("asphalt", "no-nmpc", "truth")
    assert run.series is not None
    assert float(np.max(run.series.E)) == pytest.approx(run.max_E, abs=0.01)
    assert run.min_margin == pytest.approx(saved.barrier_O - run.max_E)

    act = json.loads((out / "actuation.json").read_text())
    assert {c["name"] for c in act["controllers"]} == {
        c.name for c in res.actuation.controllers} and len(act["controllers"]) == 4
    html = res.report.index.read_text()
    assert 'id="sweep-table-1"' in html and 'id="closed-loop-table"' in html
    assert 'id="actuation-table"' in html and "asphalt / no-nmpc" in html
    assert res.report.missing == []
