"""The report's summary (best cell or tie by Welch, closed-loop outcomes, run warnings), figure
captions that name run and reference, figures skipped with a note, and the top-view plane."""

from __future__ import annotations

import html as html_lib
import json
import re
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from control_loop.report import ClosedLoopReport
from control_loop.scenarios import ScenarioResult
from reports.html import build_report
from reports.plots import plane_axes
from tuning.grid import settings_hash
from tuning.store import RunKey, RunRow
from tuning.sweep import write_tables
from tuning.tables import summarize
from vslam.cli.main import main
from vslam.errors import SettingsError
from vslam.io import write_trajectory
from vslam.trajectory import Trajectory


class _Tables(HTMLParser):
    """Text of every table cell by table id, plus every element's text by id."""

    def __init__(self) -> None:
        super().__init__()
        self.tables: dict[str, list[list[str]]] = {}
        self._table: str | None = None
        self._cell: list[str] | None = None

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = dict(attrs)
        if tag == "table":
            self._table = a.get("id") or f"table{len(self.tables)}"
            self.tables[self._table] = []
        elif tag == "tr" and self._table is not None:
            self.tables[self._table].append([])
        elif tag in ("td", "th") and self._table is not None:
            self._cell = []

    def handle_endtag(self, tag: str) -> None:
        if tag in ("td", "th") and self._cell is not None and self._table is not None:
            self.tables[self._table][-1].append("".join(self._cell).strip())
            self._cell = None
        elif tag == "table":
            self._table = None

    def handle_data(self, data: str) -> None:
        if self._cell is not None:
            self._cell.append(data)


def _tables(html: str) -> dict[str, list[list[str]]]:
    p = _Tables()
    p.feed(html)
    return p.tables


def _section(html: str, element_id: str) -> str:
    """Plain text of the element with this id (up to its closing tag of the same name)."""
    m = re.search(rf'<(\w+)[^>]*id="{element_id}"[^>]*>(.*?)</\1>', html, re.S)
    assert m, f"no #{element_id} in the page"
    return html_lib.unescape(re.sub(r"<[^>]+>", "", m.group(2)))


def _line(n: int, seed: int, frame: str = "xy", noise: float = 0.0) -> Trajectory:
    """A gentle S-curve 20 m long in the given plane (the third axis nearly flat)."""
    rng = np.random.default_rng(seed)
    s = np.linspace(0, 20, n)
    lateral = 2.0 * np.sin(s / 4)
    p = np.zeros((n, 3))
    if frame == "xy":
        p[:, 0], p[:, 1], p[:, 2] = s, lateral, 0.05 * np.sin(s)
    else:  # KITTI camera frame: x right, y down, z forward
        p[:, 2], p[:, 0], p[:, 1] = s, lateral, 0.05 * np.sin(s)
    p += rng.normal(0, noise, p.shape)
    q = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
    return Trajectory(np.arange(n) * 0.1, p, q)


def _run_folder(d: Path, n: int = 60, frame: str = "xy", reference: str = "ins",
                extra: dict | None = None) -> None:
    d.mkdir(parents=True)
    write_trajectory(_line(n, 0, frame), d / "ground_truth.tum", "tum")
    write_trajectory(_line(n, 1, frame, 0.03), d / "ins.tum", "tum")
    write_trajectory(_line(n, 2, frame, 0.02), d / "frames.tum", "tum")
    write_trajectory(_line(n, 3, frame, 0.01)[::10], d / "keyframes.tum", "tum")
    doc = {"frames": n, "tracked_frames": n, "lost_frames": 0, "relocalizations": 0, "maps": 1,
           "skipped_frames": 0, "reference": reference, **(extra or {})}
    (d / "run.json").write_text(json.dumps(doc))


CELLS = ((2000, 20), (1000, 20))


def _sweep(root: Path, apes: dict[int, list[float]], loops: int = 2,
           run_extra: dict | None = None, failed: dict[int, str] | None = None) -> Path:
    """A sweep folder: one cell per nFeatures with the given APE KF per repetition (mm)."""
    sweep = root / "sweep"
    rows = []
    for nf, fast in CELLS:
        s = {"ORBextractor.nFeatures": nf, "ORBextractor.iniThFAST": fast, "Stereo.ThDepth": 40}
        h = settings_hash(s)
        for rep, ape_mm in enumerate(apes[nf]):
            run_dir = sweep / "runs" / h / f"seq0_rep{rep}"
            _run_folder(run_dir, extra=run_extra if nf == 2000 and rep == 1 else None)
            m = {"ape_kf_rmse": ape_mm / 1000, "ape_odom_rmse": ape_mm * 1.5 / 1000,
                 "ape_odom_rmse_truth": ape_mm * 0.5 / 1000, "rpe_odom_rmse": ape_mm / 5000,
                 "cpu_percent": nf / 50, "mem_percent": 1.2, "fps": 20.0, "loops_closed": loops}
            rows.append(RunRow(RunKey(h, "synthetic:lemniscate", rep), s, rep, "ok", None, m,
                               3.0, str(run_dir)))
        if failed and nf in failed:
            rows.append(RunRow(RunKey(h, "synthetic:lemniscate", 9), s, 9, "failed", failed[nf],
                               {}, 1.0, None))
    write_tables(summarize(rows), sweep)
    return sweep


def _closed_loop(root: Path) -> None:
    """A closed-loop folder saved by the library: two SLAM-fed runs on soft soil."""
    t = np.linspace(0, 10, 200)
    runs = []
    for config, ok in (("no-nmpc", False), ("full", True)):
        runs.append(ScenarioResult(
            "soft-soil", config, ok, None if ok else "barrier", 0.41 if not ok else 0.12, 0.1,
            -0.01 if not ok else 0.28, 1.0, 0.01, 0.2, 0.5, pose_source="slam",
            max_E_true=0.45 if ok else 0.43, poses_rejected=0 if ok else 7,
            t=t, E=0.01 * t, state=(t > 8).astype(float),
            pose=np.column_stack([t, np.sin(t), t * 0]), ref=np.column_stack([t, t * 0, t * 0]),
            wheel_ref=np.column_stack([t, t]) * 0.1, wheel_meas=np.column_stack([t, t]) * 0.09))
    ClosedLoopReport.from_results(runs, pose_source="slam", solver="rti", horizon_s=4.0,
                                  nmpc_period_ms=1.0, laps=0.1, rsdnn_ki=1000.0,
                                  ).save(root / "closed_loop")


def test_summary_names_the_best_cell_when_welch_separates_it(tmp_path: Path) -> None:
    apes = {2000: [20.0, 20.6, 19.7], 1000: [30.0, 29.4, 31.1]}
    _sweep(tmp_path, apes)
    rep = build_report([tmp_path], tmp_path / "report")
    html = rep.index.read_text()
    best = _section(html, "summary-best")
    # the summary ranks on APE against exact truth (0.5 x APE KF here); Welch's p from scipy
    truth = {k: np.array(v) * 0.5 for k, v in apes.items()}
    p = stats.ttest_ind(truth[2000], truth[1000], equal_var=False, alternative="less").pvalue
    assert p < 0.05
    assert "best: nFeatures 2000 · iniThFAST 20 · ThDepth 40" in best
    assert f"p = {p:.3g}" in best and "against exact truth" in best
    assert "over 3 repetitions" in best
    # the table marks the same cell best (bold) in the APE KF column
    table = _tables(html)["sweep-table-1"]
    header = table[0]
    row_2000 = next(r for r in table[1:] if r[0] == "2")
    kf = header.index("APE KF (mm)")
    assert row_2000[kf] == f"{np.mean(apes[2000]):.1f} ± {np.std(apes[2000], ddof=1):.1f}"
    assert re.search(r'<td class="best" title="best: nFeatures 2000[^"]*">20\.1 ± ', html)
    assert row_2000[header.index("Loops")] == "2"  # a count prints as an integer
    assert len(rep.verdicts) == 1 and rep.verdicts[0].endswith(
        f"best: nFeatures 2000 · iniThFAST 20 · ThDepth 40 (Welch p = {p:.3g} < 0.05 against "
        "nFeatures 1000 · iniThFAST 20 · ThDepth 40)")


def test_summary_says_tie_with_one_repetition_and_marks_no_best(tmp_path: Path) -> None:
    _sweep(tmp_path, {2000: [20.0], 1000: [30.0]}, loops=1)
    html = build_report([tmp_path], tmp_path / "report").index.read_text()
    best = _section(html, "summary-best")
    assert "tie (1 repetition: no spread)" in best
    assert "runner-up nFeatures 1000" in best
    sweep_part = html[html.index('id="sweep-table-1"'):]
    sweep_part = sweep_part[:sweep_part.index("</table>")]
    assert 'class="best"' not in sweep_part and 'class="lead"' in sweep_part
    table = _tables(html)["sweep-table-1"]
    assert {r[table[0].index("Loops")] for r in table[1:]} == {"1"}


def test_summary_says_tie_when_the_spread_overlaps(tmp_path: Path) -> None:
    apes = {2000: [20.0, 24.0, 28.0], 1000: [21.0, 25.0, 29.0]}
    _sweep(tmp_path, apes)
    best = _section(build_report([tmp_path], tmp_path / "r").index.read_text(), "summary-best")
    truth = {k: np.array(v) * 0.5 for k, v in apes.items()}
    p = stats.ttest_ind(truth[2000], truth[1000], equal_var=False, alternative="less").pvalue
    assert p > 0.05
    assert "tie (nFeatures 2000 · iniThFAST 20 · ThDepth 40 vs nFeatures 1000" in best
    assert f"Welch p = {p:.3g} ≥ 0.05" in best


def test_summary_lists_closed_loop_outcomes_and_run_warnings(tmp_path: Path) -> None:
    _sweep(tmp_path, {2000: [20.0, 20.5, 19.8], 1000: [30.0, 30.5, 29.8]},
           run_extra={"lost_frames": 3, "relocalizations": 1, "maps": 2,
                      "warnings": ["evaluation paired 10 of 60 poses"]},
           failed={2000: "vslam run exited 1: boom"})
    _closed_loop(tmp_path)
    html = build_report([tmp_path], tmp_path / "report").index.read_text()
    cl = _section(html, "summary-closed-loop")
    assert "soft-soil / no-nmpc (pose source slam): stopped by barrier; max E 0.410 m" in cl
    assert ("soft-soil / full (pose source slam): completed; max E 0.120 m against O = 0.4 m "
            "(true pose: max E 0.450 m)") in cl
    warn = _section(html, "summary-warnings")
    who = "nFeatures 2000 · iniThFAST 20 · ThDepth 40 (synthetic:lemniscate), repetition 1"
    assert f"{who}: evaluation paired 10 of 60 poses" in warn
    assert f"{who}: 3 of 60 frames lost" in warn
    assert f"{who}: 1 relocalisations" in warn and f"{who}: tracking restarted: 2 maps" in warn
    assert "failed repetition: vslam run exited 1: boom" in warn
    assert "repetition 0:" not in warn  # the clean repetitions add nothing
    assert "closed loop soft-soil / no-nmpc (pose source slam): 7 poses rejected" in warn
    assert ("closed loop soft-soil / full (pose source slam): the true pose crossed the barrier "
            "(max E 0.450 m ≥ O = 0.4 m) while the supervisor's pose did not") in warn
    assert "no-nmpc (pose source slam): the true pose" not in warn  # 0.41 seen by the supervisor
    # the summary comes before every table and figure
    assert html.index('id="summary"') < html.index("<table") < html.index("<img")


def test_clean_runs_say_no_warnings(tmp_path: Path) -> None:
    _sweep(tmp_path, {2000: [20.0, 20.5, 19.8], 1000: [30.0, 30.5, 29.8]})
    html = build_report([tmp_path], tmp_path / "report").index.read_text()
    assert _section(html, "summary-warnings").startswith("None:")


def test_every_figure_names_its_run_and_reference(tmp_path: Path) -> None:
    _sweep(tmp_path, {2000: [20.0, 20.5, 19.8], 1000: [30.0, 30.5, 29.8]})
    _closed_loop(tmp_path)
    html = build_report([tmp_path], tmp_path / "report").index.read_text()
    figs = re.findall(r'<div class="fig"><h2>(.*?)</h2><img[^>]*>\s*<p class="meta">(.*?)</p>',
                      html, re.S)
    assert len(figs) == 6  # Pareto, trajectories, APE, barrier, robot paths, wheels
    captions = dict(figs)
    cell = "cell nFeatures 2000 · iniThFAST 20 · ThDepth 40, repetition 0"
    for title in ("Trajectories (run0)", "APE over time (run0)"):
        assert cell in captions[title] and "exact truth (ground_truth.tum)" in captions[title]
    assert "APE Odom. truth (mm) against exact truth" in captions["Pareto: accuracy against CPU"]
    assert "pose source slam" in captions["E(t) against O (soft-soil)"]
    for title, caption in figs:
        assert "Run" in caption or "Every cell" in caption, title
        assert "Reference" in caption or "against" in caption or "E = " in caption, title


def test_a_run_too_short_to_align_is_skipped_with_a_note(tmp_path: Path, capsys) -> None:
    _sweep(tmp_path, {2000: [20.0, 20.5, 19.8], 1000: [30.0, 30.5, 29.8]})
    short = tmp_path / "short_run"
    _run_folder(short, n=60)
    write_trajectory(_line(60, 5)[:2], short / "frames.tum", "tum")  # 2 poses
    _closed_loop(tmp_path)
    out = tmp_path / "report"
    assert main(["report", str(tmp_path), "--out", str(out)]) == 0
    html = (out / "index.html").read_text()
    notes = re.findall(r'<div class="fig skipped"><h2>(.*?)</h2><p>Figure skipped: (.*?)</p>',
                       html, re.S)
    assert [t for t, _ in notes] == ["Trajectories (run1)", "APE over time (run1)"]
    assert all("frames.tum has 2 poses, too short to align" in n and str(short) in n
               for _, n in notes)
    assert "Figures skipped" in _section(html, "summary")
    pngs = {p.name for p in (out / "figures").glob("*.png")}
    assert "traj_run1.png" not in pngs and "ape_run1.png" not in pngs
    assert {"traj_run0.png", "ape_run0.png", "barrier_soft-soil.png"} <= pngs  # the rest render
    assert "skipped: Trajectories (run1)" in capsys.readouterr().err


def test_plane_axes_picks_the_two_largest_extents() -> None:
    rng = np.random.default_rng(0)
    kitti = np.column_stack([rng.normal(0, 2, 50), rng.normal(0, 0.1, 50), np.linspace(0, 60, 50)])
    assert plane_axes(kitti) == (0, 2)
    assert plane_axes(kitti[:, [2, 0, 1]]) == (0, 1)  # forward x, lateral y
    assert plane_axes(kitti[:, [1, 2, 0]]) == (1, 2)
    assert plane_axes(kitti, "xy") == (0, 1)
    # nearly straight (KITTI clip: extents 0.98, 1.19, 59.8 m): extents alone pick y–z, the
    # cameras' down axis (world y) says y is vertical, so the top view is x–z
    straight = np.column_stack([np.linspace(0, 0.98, 50), np.linspace(0, 1.19, 50) ** 2 / 1.19,
                                np.linspace(0, 59.8, 50)])
    assert plane_axes(straight) == (1, 2)
    assert plane_axes(straight, down=np.array([0.01, 0.99, 0.05])) == (0, 2)
    # a clear case is decided by the extents, whatever the down axis says
    assert plane_axes(kitti, down=np.array([1.0, 0.0, 0.0])) == (0, 2)
    with pytest.raises(SettingsError, match="--plane"):
        plane_axes(kitti, "top")


def test_kitti_frame_top_view_is_x_z_unless_plane_given(tmp_path: Path, capsys) -> None:
    run = tmp_path / "kitti_run"
    _run_folder(run, frame="kitti", reference="truth")
    out = tmp_path / "report"
    html = build_report([run], out).index.read_text()
    assert "Top view x–z (the two axes of largest extent)" in html
    html = build_report([run], out, plane="xy").index.read_text()
    assert "Top view x–y (--plane xy)" in html
    assert main(["report", str(run), "--out", str(out), "--plane", "yz"]) == 0
    assert "Top view y–z (--plane yz)" in (out / "index.html").read_text()
    assert main(["report", str(run), "--out", str(out), "--plane", "top"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == "vslam: error: --plane: expected auto, xy, xz or yz, got 'top'"


@pytest.mark.shared
def test_real_kitti_clip_top_view_is_x_z(tmp_path: Path, shared_data: Path) -> None:
    from vslam.io import read_trajectory

    clip = shared_data / "kitti_clip"
    times = clip / "sequences" / "90" / "times.txt"
    gt = read_trajectory(f"kitti:{clip / 'poses' / '90.txt'}#{times}")
    run = tmp_path / "kitti_run"
    run.mkdir()
    write_trajectory(gt, run / "ground_truth.tum", "tum")
    write_trajectory(gt, run / "frames.tum", "tum")
    (run / "run.json").write_text(json.dumps({"frames": len(gt), "reference": "truth"}))
    html = build_report([run], tmp_path / "report").index.read_text()
    assert "Top view x–z (the path&#39;s long axis and the horizontal one" in html
    assert "Reference: exact truth (ground_truth.tum), SE(3)-aligned." in html
