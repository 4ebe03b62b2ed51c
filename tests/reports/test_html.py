"""The HTML report renders from a small result set and says what is missing from a partial one."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from control_loop.report import ClosedLoopReport
from control_loop.scenarios import ScenarioResult
from tuning.grid import settings_hash
from tuning.store import RunKey, RunRow
from tuning.sweep import write_tables
from tuning.tables import summarize
from vslam.cli.main import main
from vslam.io import write_trajectory
from vslam.trajectory import Trajectory


def _circle(n: int, noise: float, seed: int) -> Trajectory:
    rng = np.random.default_rng(seed)
    a = np.linspace(0, 2 * np.pi, n)
    p = np.column_stack([5 * np.cos(a), 5 * np.sin(a), np.zeros(n)]) + rng.normal(0, noise, (n, 3))
    q = Rotation.from_euler("z", (a + np.pi / 2)[:, None]).as_quat()
    return Trajectory(np.arange(n) * 0.1, p, q)


def _result_set(root: Path) -> None:
    run_dir = root / "sweep" / "runs" / "cell0"
    run_dir.mkdir(parents=True)
    write_trajectory(_circle(100, 0.0, 0), run_dir / "reference.tum", "tum")
    write_trajectory(_circle(100, 0.02, 1), run_dir / "frames.tum", "tum")
    write_trajectory(_circle(100, 0.01, 2)[::10], run_dir / "keyframes.tum", "tum")
    rows = []
    for nf, ape in ((1000, 0.03), (2000, 0.02)):
        s = {"ORBextractor.nFeatures": nf, "ORBextractor.iniThFAST": 20, "Stereo.ThDepth": 40}
        m = {"ape_kf_rmse": ape, "ape_odom_rmse": ape * 1.5, "rpe_odom_rmse": ape / 5,
             "cpu_percent": nf / 50, "mem_percent": 1.2, "fps": 20.0, "loops_closed": 0}
        rows.append(RunRow(RunKey(settings_hash(s), "synthetic:lemniscate", 0), s, 1, "ok",
                           None, m, 3.0, str(run_dir)))
    write_tables(summarize(rows), root / "sweep")
    runs = []
    t = np.linspace(0, 10, 200)
    for config, gain in (("no-nmpc", 0.05), ("full", 0.01)):
        runs.append(ScenarioResult(
            "soft-soil", config, config == "full", None if config == "full" else "barrier",
            0.41, 0.1, -0.01, 1.0, 0.01, 0.2, 0.5, t=t, E=gain * t,
            state=(t > 8).astype(float), pose=np.column_stack([t, np.sin(t), t * 0]),
            ref=np.column_stack([t, t * 0, t * 0]), wheel_ref=np.column_stack([t, t]) * 0.1,
            wheel_meas=np.column_stack([t, t]) * 0.09))
    ClosedLoopReport.from_results(runs, pose_source="truth", solver="rti", horizon_s=4.0,
                                  nmpc_period_ms=1.0, laps=0.1, rsdnn_ki=1000.0,
                                  ).save(root / "closed_loop")
    (root / "actuation.json").write_text(json.dumps({"controllers": [
        {"name": "rsdnn", "peak_time_s": 3.0, "overshoot_mps": 0.025, "settling_time_s": 4.55,
         "steady_state_error_mps": 0.008},
        {"name": "model-free-rac", "peak_time_s": 3.5, "overshoot_mps": 0.08,
         "settling_time_s": 6.0, "steady_state_error_mps": 0.05}]}))


def _report(results: Path) -> tuple[Path, str]:
    """``vslam report results --out results/report`` (must exit 0): the folder and its page."""
    out = results / "report"
    assert main(["report", str(results), "--out", str(out)]) == 0
    return out, (out / "index.html").read_text()


def test_report_holds_tables_and_figures(tmp_path: Path, capsys) -> None:
    _result_set(tmp_path)
    out, html = _report(tmp_path)
    assert 'id="sweep-table-1"' in html and "APE KF (mm)" in html
    # 2000 features has the lowest APE KF (20.0 mm) but one repetition per cell: a tie, not bold
    assert 'class="lead" title="tie (1 repetition: no spread)">20.0<' in html
    assert "tie (1 repetition: no spread)" in html
    assert 'id="closed-loop-table"' in html and "stopped: barrier" in html
    assert 'id="actuation-table"' in html and "rsdnn" in html
    pngs = {p.name for p in (out / "figures").glob("*.png")}
    assert {"pareto_0.png", "traj_run0.png", "ape_run0.png", "barrier_soft-soil.png",
            "robot_soft-soil.png", "wheels_soft-soil.png"} <= pngs
    for name in pngs:
        assert f"figures/{name}" in html
        assert (out / "figures" / name).stat().st_size > 5000
    assert "Partial results" not in html


def test_partial_results_render_and_list_what_is_missing(tmp_path: Path, capsys) -> None:
    _result_set(tmp_path)
    (tmp_path / "actuation.json").unlink()
    (tmp_path / "closed_loop" / "soft-soil_full.npz").unlink()
    _, html = _report(tmp_path)
    assert "Partial results" in html and "actuation comparison" in html
    assert "soft-soil_full.npz" in html
    assert 'id="sweep-table-1"' in html
    err = capsys.readouterr().err
    assert "missing: actuation comparison" in err


def test_missing_folder_is_exit_2(tmp_path: Path, capsys) -> None:
    assert main(["report", str(tmp_path / "nope"), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nope: result folder not found" in err[0]


def test_old_closed_loop_file_is_listed_as_unreadable_not_guessed(tmp_path: Path,
                                                                   capsys) -> None:
    _result_set(tmp_path)
    path = tmp_path / "closed_loop" / "closed_loop.json"
    doc = json.loads(path.read_text())
    del doc["format_version"]  # as written before the format had a version
    path.write_text(json.dumps(doc))
    _, html = _report(tmp_path)
    assert 'id="closed-loop-table"' not in html and "barrier_soft-soil.png" not in html
    err = capsys.readouterr().err
    assert f"missing: {path}: format_version: expected 1" in err
