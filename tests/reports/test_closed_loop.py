"""``reports.closed_loop.closed_loop_section`` itself, on closed-loop folders saved by the library:
table rows formatted from the runs' own figures (by hand here), outcome lines and warnings against
the barrier, which figures each terrain gets and under which names, runs whose series or file is
unreadable, and figures that fail becoming skip notes. (The rendered page is tested through
``vslam report`` in tests/reports/test_html.py and test_summary.py.)"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from markupsafe import Markup

import reports.plots as plots
from control_loop.report import ClosedLoopReport, SlamFigures
from control_loop.scenarios import ScenarioResult
from reports.closed_loop import HEADERS, closed_loop_section


def _result(terrain: str, config: str, *, completed: bool, max_e: float, max_e_true: float,
            pose_source: str = "truth", stopped_by: str | None = None, rejected: int = 0,
            fault: str | None = None, wheels: bool = True) -> ScenarioResult:
    """A ScenarioResult with given outcome figures and a 50-sample series."""
    t = np.linspace(0, 5, 50)
    wheel = np.column_stack([t, t]) * 0.1 if wheels else np.zeros((0, 2))
    return ScenarioResult(
        terrain, config, completed, stopped_by, max_e, 0.1234, 0.4 - max_e, 1.25, 0.01234,
        0.2, 0.5, pose_source=pose_source, max_E_true=max_e_true, poses_rejected=rejected,
        fault=fault, t=t, E=max_e * t / 5, state=(t > 4).astype(float),
        pose=np.column_stack([t, np.sin(t), t * 0]), ref=np.column_stack([t, t * 0, t * 0]),
        wheel_ref=wheel, wheel_meas=wheel * 0.9)


def _save(folder: Path, results: list[ScenarioResult], pose_source: str = "truth",
          slam: list[SlamFigures | None] | None = None) -> Path:
    """Save a closed-loop report folder; its closed_loop.json."""
    return ClosedLoopReport.from_results(
        results, pose_source=pose_source, solver="rti", horizon_s=4.0, nmpc_period_ms=1.0,
        laps=0.1, rsdnn_ki=1000.0, slam_figures=slam).save(folder)


class Recorder:
    """Stands in for the three plot functions: records each call, returns the path."""

    def __init__(self, fail: str | None = None) -> None:
        self.calls: list[tuple[str, Any, Path]] = []
        self.fail = fail

    def make(self, name: str) -> Any:
        def plot(*args: Any) -> Path:
            path = next(a for a in args if isinstance(a, Path))
            self.calls.append((name, args, path))
            if name == self.fail:
                raise ValueError(f"{name} cannot draw this")
            return path
        return plot


@pytest.fixture
def recorder(monkeypatch: pytest.MonkeyPatch) -> Recorder:
    """Plots recorded, not drawn (fast)."""
    rec = Recorder()
    for name in ("barrier_plot", "trajectory_topview", "wheel_tracking_plot"):
        monkeypatch.setattr(plots, name, rec.make(name))
    return rec


def _skip_list() -> tuple[list[str], Any]:
    notes: list[str] = []

    def skip(title: str, why: str) -> dict[str, Any]:
        notes.append(f"{title}: {why}")
        return {"title": title, "skipped": why}

    return notes, skip


def test_table_rows_are_the_runs_figures_formatted(tmp_path: Path, recorder: Recorder) -> None:
    """Each row has the HEADERS' columns in order with the run's numbers as the table prints
    them (3 decimals for E and margin, 1 for capped time, 4 for wheel RMSE, p50 / p99, the
    received pose's APE or – without SLAM figures); the outcome is styled, and a stop reason is
    escaped."""
    files = [_save(tmp_path / "cl", [
        _result("asphalt", "full", completed=True, max_e=0.12, max_e_true=0.13),
        _result("asphalt", "no-nmpc", completed=False, max_e=0.41, max_e_true=0.42,
                stopped_by="pose fault: <stale>"),
    ], slam=[SlamFigures(pose_ape_rmse=0.0456), None])]
    missing: list[str] = []
    sec = closed_loop_section(files, tmp_path / "fig", missing, _skip_list()[1])
    assert missing == []
    assert sec.table is not None and sec.table["headers"] == HEADERS
    full, stopped = sec.table["rows"]
    assert full == [
        "asphalt", "full", "truth", Markup('<span class="ok">completed</span>'), "0.120",
        "0.123", "0.280", "1.2", "0.0123", "0.200 / 0.500", "0.046"]
    assert stopped[3] == Markup('<span class="bad">stopped: pose fault: &lt;stale&gt;</span>')
    assert stopped[4:7] == ["0.410", "0.123", "-0.010"] and stopped[-1] == "–"


def test_outcome_lines_and_warnings(tmp_path: Path, recorder: Recorder) -> None:
    """Outcome text: how the run ended against O, the true pose's max E for a non-truth pose
    source, an injected fault; warnings for rejected poses and for a true error at or past the
    barrier that the supervisor's pose stayed below (not when the supervisor saw it too)."""
    files = [_save(tmp_path / "cl", [
        _result("soft-soil", "full", completed=True, max_e=0.30, max_e_true=0.4,
                pose_source="slam", rejected=3, fault="spike@2"),
        _result("soft-soil", "sdnn", completed=False, max_e=0.41, max_e_true=0.45,
                pose_source="slam", stopped_by="barrier"),
    ], pose_source="slam")]
    sec = closed_loop_section(files, tmp_path / "fig", [], _skip_list()[1])
    first, second = sec.outcomes
    assert first == {
        "name": "soft-soil / full (pose source slam)", "ok": True,
        "text": "completed; max E 0.300 m against O = 0.4 m (true pose: max E 0.400 m); "
                "injected fault: spike@2",
        "warnings": ["3 poses rejected by the pose monitor",
                     "the true pose crossed the barrier (max E 0.400 m ≥ O = 0.4 m) while the "
                     "supervisor's pose did not"]}
    assert second["ok"] is False and second["warnings"] == []
    assert second["text"] == ("stopped by barrier; max E 0.410 m against O = 0.4 m (true pose: "
                              "max E 0.450 m)")


def test_truth_fed_run_has_no_true_pose_note(tmp_path: Path, recorder: Recorder) -> None:
    """With pose source truth the measured and true errors are one: no '(true pose …)'."""
    files = [_save(tmp_path / "cl", [_result("asphalt", "full", completed=True, max_e=0.1,
                                             max_e_true=0.1)])]
    (o,) = closed_loop_section(files, tmp_path / "fig", [], _skip_list()[1]).outcomes
    assert o["text"] == "completed; max E 0.100 m against O = 0.4 m"


def test_figures_per_terrain_and_their_names(tmp_path: Path, recorder: Recorder) -> None:
    """One file, two terrains: per terrain (sorted) E(t) with every run of it, the robot paths
    (reference first) and the last run's wheels, named without a file tag; the barrier is O."""
    files = [_save(tmp_path / "cl", [
        _result("soft-soil", "full", completed=True, max_e=0.1, max_e_true=0.1),
        _result("asphalt", "no-nmpc", completed=True, max_e=0.2, max_e_true=0.2),
        _result("asphalt", "full", completed=True, max_e=0.1, max_e_true=0.1),
    ])]
    fig_dir = tmp_path / "fig"
    sec = closed_loop_section(files, fig_dir, [], _skip_list()[1])
    assert [f["title"] for f in sec.figures] == [
        "E(t) against O (asphalt)", "Robot paths (asphalt)",
        "Wheel-speed tracking (asphalt/full)", "E(t) against O (soft-soil)",
        "Robot paths (soft-soil)", "Wheel-speed tracking (soft-soil/full)"]
    assert [f["src"] for f in sec.figures] == [
        "figures/barrier_asphalt.png", "figures/robot_asphalt.png", "figures/wheels_asphalt.png",
        "figures/barrier_soft-soil.png", "figures/robot_soft-soil.png",
        "figures/wheels_soft-soil.png"]
    name, args, path = recorder.calls[0]
    assert name == "barrier_plot" and path == fig_dir / "barrier_asphalt.png"
    assert [r[0] for r in args[0]] == ["no-nmpc", "full"] and args[1] == 0.4
    _, args, _ = recorder.calls[1]
    assert [label for label, _ in args[0]] == ["reference path", "no-nmpc", "full"]
    assert all(xy.shape == (50, 2) for _, xy in args[0])
    assert "pose source truth" in sec.figures[0]["caption"]
    assert str(files[0]) in sec.figures[0]["caption"]


def test_two_files_get_tagged_names(tmp_path: Path, recorder: Recorder) -> None:
    """Two closed_loop.json files: figure names carry _0 and _1 so they never overwrite each
    other; both files' rows are in the one table, in file order."""
    a = _save(tmp_path / "a", [_result("asphalt", "full", completed=True, max_e=0.1,
                                       max_e_true=0.1)])
    b = _save(tmp_path / "b", [_result("asphalt", "sdnn", completed=True, max_e=0.1,
                                       max_e_true=0.1)])
    sec = closed_loop_section([a, b], tmp_path / "fig", [], _skip_list()[1])
    assert [f["src"] for f in sec.figures] == [
        "figures/barrier_asphalt_0.png", "figures/robot_asphalt_0.png",
        "figures/wheels_asphalt_0.png", "figures/barrier_asphalt_1.png",
        "figures/robot_asphalt_1.png", "figures/wheels_asphalt_1.png"]
    assert sec.table is not None and [r[1] for r in sec.table["rows"]] == ["full", "sdnn"]
    assert {p.name for _, _, p in recorder.calls} == {f["src"][8:] for f in sec.figures}


def test_series_shorter_than_its_time_axis_is_unreadable(tmp_path: Path,
                                                         recorder: Recorder) -> None:
    """Wheel data of 0 samples beside 50 time samples is a broken series: listed with the
    array and both lengths, the run kept in the table without figures."""
    f = _save(tmp_path / "cl", [_result("asphalt", "sdnn", completed=True, max_e=0.1,
                                        max_e_true=0.1, wheels=False)])
    missing: list[str] = []
    sec = closed_loop_section([f], tmp_path / "fig", missing, _skip_list()[1])
    assert len(missing) == 1
    assert "asphalt_sdnn.npz: unreadable time series (" in missing[0]
    assert "wheel_ref: expected 50 samples (as t), got 0" in missing[0]
    assert sec.figures == [] and sec.table is not None and len(sec.table["rows"]) == 1


def test_unreadable_file_and_missing_series_are_listed(tmp_path: Path,
                                                       recorder: Recorder) -> None:
    """A closed_loop.json of another format version is listed missing and adds nothing; a run
    whose .npz is gone stays in the table but gets no figures, its series listed missing; a
    broken .npz is listed unreadable."""
    old = _save(tmp_path / "old", [_result("asphalt", "full", completed=True, max_e=0.1,
                                           max_e_true=0.1)])
    doc = json.loads(old.read_text())
    doc["format_version"] = 0
    old.write_text(json.dumps(doc))
    cur = _save(tmp_path / "cur", [
        _result("asphalt", "full", completed=True, max_e=0.1, max_e_true=0.1),
        _result("soft-soil", "full", completed=True, max_e=0.1, max_e_true=0.1),
        _result("soft-soil", "sdnn", completed=True, max_e=0.1, max_e_true=0.1)])
    (tmp_path / "cur" / "asphalt_full.npz").unlink()
    (tmp_path / "cur" / "soft-soil_sdnn.npz").write_bytes(b"not a zip")
    missing: list[str] = []
    sec = closed_loop_section([old, cur], tmp_path / "fig", missing, _skip_list()[1])
    assert missing[0].startswith(f"{old}: format_version: expected 1")
    assert missing[0].endswith("(not a readable closed_loop.json)")
    assert missing[1] == (f"{tmp_path / 'cur' / 'asphalt_full.npz'} (time series of "
                          "asphalt/full)")
    assert missing[2].startswith(f"{tmp_path / 'cur' / 'soft-soil_sdnn.npz'}: unreadable time "
                                 "series (")
    assert len(missing) == 3
    assert sec.table is not None and len(sec.table["rows"]) == 3
    assert {f["title"] for f in sec.figures} == {"E(t) against O (soft-soil)",
                                                 "Robot paths (soft-soil)",
                                                 "Wheel-speed tracking (soft-soil/full)"}


def test_no_readable_file_means_no_table(tmp_path: Path, recorder: Recorder) -> None:
    """Only an unreadable file: table None, no figures, no outcomes, one missing entry."""
    bad = tmp_path / "closed_loop.json"
    bad.write_text("{not json")
    missing: list[str] = []
    sec = closed_loop_section([bad], tmp_path / "fig", missing, _skip_list()[1])
    assert (sec.table, sec.figures, sec.outcomes) == (None, [], [])
    assert len(missing) == 1 and missing[0].startswith(f"{bad}: expected a closed_loop.json")


@pytest.mark.parametrize("failing", ["barrier_plot", "trajectory_topview",
                                     "wheel_tracking_plot"])
def test_a_figure_that_fails_becomes_a_skip_note(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                 failing: str) -> None:
    """A plot raising ValueError is replaced by the skip callback's entry under the same
    title, with the error in the note; the other figures are still made."""
    rec = Recorder(fail=failing)
    for name in ("barrier_plot", "trajectory_topview", "wheel_tracking_plot"):
        monkeypatch.setattr(plots, name, rec.make(name))
    files = [_save(tmp_path / "cl", [_result("asphalt", "full", completed=True, max_e=0.1,
                                             max_e_true=0.1)])]
    notes, skip = _skip_list()
    sec = closed_loop_section(files, tmp_path / "fig", [], skip)
    title = {"barrier_plot": "E(t) against O (asphalt)",
             "trajectory_topview": "Robot paths (asphalt)",
             "wheel_tracking_plot": "Wheel-speed tracking (asphalt/full)"}[failing]
    assert len(sec.figures) == 3 and len(notes) == 1
    (skipped,) = [f for f in sec.figures if "skipped" in f]
    assert skipped["title"] == title and f"{failing} cannot draw this" in skipped["skipped"]
    assert notes[0].startswith(f"{title}: ")


def test_real_figures_are_drawn(tmp_path: Path) -> None:
    """Without stand-ins the three PNGs of one terrain are written where ``src`` points."""
    files = [_save(tmp_path / "cl", [_result("asphalt", "full", completed=True, max_e=0.1,
                                             max_e_true=0.1)])]
    fig_dir = tmp_path / "figures"
    fig_dir.mkdir()
    sec = closed_loop_section(files, fig_dir, [], _skip_list()[1])
    assert len(sec.figures) == 3
    for f in sec.figures:
        png = tmp_path / f["src"]
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5000
