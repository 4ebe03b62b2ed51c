"""``reports.sweeps.sweep_section`` on ``summary.json`` folders written here: one table per
sequence and depth cutoff, each ranked on its own; the summary line's best cell or tie (Welch's
p from scipy on the raw repetitions); which reference a metric is scored against; the best
cell's failed repetitions and run warnings; the Pareto figure or a note why it is missing."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy import stats

from reports.runs import RunIdentity
from reports.sweeps import reference_words, sweep_section
from tuning.tables import CellSummary, summary_json

TRUTH = "APE Odom. truth (mm)"


def _cell(nf: int, depth: int, truth_mm: list[float], seq: str = "synthetic:a",
          run_dirs: tuple[Path, ...] = (), errors: tuple[str, ...] = (),
          ape_mm: list[float] | None = None) -> CellSummary:
    """A cell whose means/stds are numpy's over the given repetitions (std with ddof=1)."""
    mean: dict[str, float] = {"cpu_percent": nf / 50}
    std: dict[str, float] = {"cpu_percent": 0.0}
    n: dict[str, int] = {"cpu_percent": len(truth_mm or ape_mm or [])}
    for key, vals in (("ape_odom_truth_mm", truth_mm), ("ape_odom_mm", ape_mm)):
        if vals:
            mean[key] = float(np.mean(vals))
            std[key] = float(np.std(vals, ddof=1)) if len(vals) > 1 else 0.0
            n[key] = len(vals)
    reps = len(truth_mm or ape_mm or [])
    s = {"ORBextractor.nFeatures": nf, "Stereo.ThDepth": depth}
    return CellSummary(s, f"h{nf}_{depth}", seq, reps + len(errors), len(errors), mean, std,
                       errors, tuple(str(d) for d in run_dirs), n)


def _sweep(root: Path, cells: list[CellSummary]) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    (root / "summary.json").write_text(json.dumps(summary_json(cells)))
    return root


def _run(d: Path, **doc: Any) -> Path:
    d.mkdir(parents=True)
    (d / "run.json").write_text(json.dumps({"frames": 60, **doc}))
    return d


class _Skips:
    """The ``skip`` callback ``reports.html`` passes: records (figure title, why)."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, str]] = []

    def __call__(self, title: str, why: str) -> dict[str, Any]:
        self.calls.append((title, why))
        return {"title": title, "skipped": why}


def _col(table: dict[str, Any], header: str) -> int:
    return table["headers"].index(header)


def _p(a: list[float], b: list[float]) -> float:
    """Welch's one-sided p that ``a`` is lower, from the raw repetitions."""
    return float(stats.ttest_ind(a, b, equal_var=False, alternative="less").pvalue)


A40 = ([10.0, 10.2, 9.9], [20.0, 20.3, 19.8])  # nFeatures 1000, 2000 at ThDepth 40
A50 = ([30.0, 30.2, 29.9], [40.0, 40.1, 39.7])  # the same at ThDepth 50


def _grid_cells() -> list[CellSummary]:
    return [_cell(1000, 40, A40[0]), _cell(2000, 40, A40[1]), _cell(1000, 50, A50[0]),
            _cell(2000, 50, A50[1]), _cell(1000, 40, [5.0], seq="synthetic:b")]


def test_no_sweep_folder_is_listed_as_missing(tmp_path: Path) -> None:
    """Nothing to read: an empty section and one 'missing' line."""
    missing: list[str] = []
    sec = sweep_section([], tmp_path / "fig", missing, _Skips())
    assert missing == ["sweep results (summary.json)"]
    assert (sec.tables, sec.figures, sec.best_lines, sec.warnings) == ([], [], [], [])


def test_unreadable_summary_is_listed_and_the_next_sweep_still_read(tmp_path: Path) -> None:
    """A ``summary.json`` that is not JSON is named in 'missing'; the second sweep's tables and
    its figure (numbered by its place in the list: ``pareto_1``) still come out."""
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "summary.json").write_text("{not json")
    good = _sweep(tmp_path / "good", _grid_cells()[:2])
    missing: list[str] = []
    sec = sweep_section([bad, good], tmp_path / "fig", missing, _Skips())
    assert missing == [f"{bad / 'summary.json'}: not a readable sweep summary"]
    assert [t["title"] for t in sec.tables] == ["synthetic:a — ThDepth 40"]
    assert [f["src"] for f in sec.figures] == ["figures/pareto_1.png"]
    assert (tmp_path / "fig" / "pareto_1.png").is_file()


def test_one_table_per_sequence_and_depth_each_ranked_on_its_own(tmp_path: Path) -> None:
    """Tables by (sequence, ThDepth), sorted; in the ThDepth 50 table nFeatures 1000 is marked
    best (Welch p < 0.05 against 2000 at the same depth) although every ThDepth 40 cell beats it;
    entries are numpy's mean ± std (2 decimals); a one-cell table marks nothing."""
    sec = sweep_section([_sweep(tmp_path / "s", _grid_cells())], tmp_path / "fig", [], _Skips())
    assert [t["title"] for t in sec.tables] == [
        "synthetic:a — ThDepth 40", "synthetic:a — ThDepth 50", "synthetic:b — ThDepth 40"]
    t50 = sec.tables[1]
    k = _col(t50, TRUTH)
    p = _p(A50[0], A50[1])
    assert p < 0.05
    first, second = t50["rows"]  # nFeatures 1000 then 2000 (the order of the cells)
    assert first[0]["text"] == "1" and second[0]["text"] == "2"
    assert first[k]["cls"] == "best" and f"p = {p:.3g}" in first[k]["note"]
    assert second[k]["cls"] == ""
    assert first[k]["text"] == f"{np.mean(A50[0]):.2f} ± {np.std(A50[0], ddof=1):.2f}"
    (only,) = sec.tables[2]["rows"]
    assert all(e["cls"] == "" for e in only)


def test_summary_line_names_the_best_cell_by_welch(tmp_path: Path) -> None:
    """Per sequence: ranked on APE against exact truth over every depth; the leader
    (nFeatures 1000 · ThDepth 40) beats the runner-up (2000 · 40) with scipy's Welch p; the
    detail is its mean ± std over 3 repetitions. A one-cell sequence is its only cell."""
    sweep = _sweep(tmp_path / "s", _grid_cells())
    sec = sweep_section([sweep], tmp_path / "fig", [], _Skips())
    a, b = sec.best_lines
    p = _p(A40[0], A40[1])
    assert a["scope"] == f"synthetic:a ({sweep})"
    assert a["metric"] == f"{TRUTH} against exact truth"
    assert a["verdict"] == (f"best: nFeatures 1000 · ThDepth 40 (Welch p = {p:.3g} < 0.05 "
                            "against nFeatures 2000 · ThDepth 40)")
    assert not a["tie"]
    assert a["detail"] == (f"nFeatures 1000 · ThDepth 40: {np.mean(A40[0]):.2f} ± "
                           f"{np.std(A40[0], ddof=1):.2f} mm over 3 repetitions")
    assert a["cell"].settings == {"ORBextractor.nFeatures": 1000, "Stereo.ThDepth": 40}
    assert b["scope"] == f"synthetic:b ({sweep})" and not b["tie"]
    assert b["detail"] == "nFeatures 1000 · ThDepth 40: 5.00 mm over 1 repetition"


def test_overlapping_spreads_give_a_tie_naming_the_runner_up(tmp_path: Path) -> None:
    """Overlapping repetitions: scipy's p >= 0.05, so a tie; the detail names both cells."""
    x, y = [20.0, 24.0, 28.0], [21.0, 25.0, 29.0]
    p = _p(x, y)
    assert p >= 0.05
    sweep = _sweep(tmp_path / "s", [_cell(1000, 40, x), _cell(2000, 40, y)])
    (line,) = sweep_section([sweep], tmp_path / "fig", [], _Skips()).best_lines
    assert line["tie"]
    assert line["verdict"] == (f"tie (nFeatures 1000 · ThDepth 40 vs nFeatures 2000 · ThDepth "
                               f"40: Welch p = {p:.3g} ≥ 0.05)")
    assert line["detail"].endswith("; runner-up nFeatures 2000 · ThDepth 40: 25.00 ± 4.00 mm")


@pytest.mark.parametrize(("refs", "words"), [
    (("ins", "ins"), "INS"), (("truth",), "ground truth"), (("ins", "truth"), "INS / ground truth"),
    ((), "the runs' reference"),
])
def test_reference_words_come_from_the_runs_run_json(tmp_path: Path, refs: tuple[str, ...],
                                                     words: str) -> None:
    """Without exact truth the metric is APE odometry against what the first run of each cell
    was scored against (run.json ``reference``); no run folders: a neutral phrase."""
    cells = [_cell(1000 * (i + 1), 40, [], ape_mm=[10.0 * (i + 1)],
                   run_dirs=(_run(tmp_path / f"c{i}_rep0", reference=r),))
             for i, r in enumerate(refs)] or [_cell(1000, 40, [], ape_mm=[10.0])]
    assert reference_words("ape_odom_mm", cells) == words
    sweep = _sweep(tmp_path / "s", cells)
    (line,) = sweep_section([sweep], tmp_path / "fig", [], _Skips()).best_lines
    assert line["metric"] == f"APE Odom. (mm) against {words}"
    assert reference_words("ape_kf_truth_mm", cells) == "exact truth"


def test_best_cell_brings_its_failures_warnings_and_first_run(tmp_path: Path) -> None:
    """The best cell's failed repetition and its runs' warnings (named by repetition) are
    listed, the runner-up's are not; its first run is the one to draw; the sweep's failed runs
    are counted in 'missing'."""
    rep0 = _run(tmp_path / "best" / "seq0_rep0")
    rep1 = _run(tmp_path / "best" / "seq0_rep1", lost_frames=3, warnings=["paired 10 of 60"])
    other = _run(tmp_path / "other" / "seq0_rep0", warnings=["runner-up warning"])
    best = _cell(1000, 40, A40[0], run_dirs=(rep0, rep1), errors=("vslam run exited 1: boom",))
    sweep = _sweep(tmp_path / "s", [best, _cell(2000, 40, A40[1], run_dirs=(other,))])
    missing: list[str] = []
    sec = sweep_section([sweep], tmp_path / "fig", missing, _Skips())
    name = "nFeatures 1000 · ThDepth 40 (synthetic:a)"
    assert sec.warnings == [f"{name}: failed repetition: vslam run exited 1: boom",
                            f"{name}, repetition 1: paired 10 of 60",
                            f"{name}, repetition 1: 3 of 60 frames lost"]
    assert sec.idents == {rep0: RunIdentity(rep0, best.settings, 0)}
    assert missing == [f"1 failed run(s) in {sweep} (see summary.json errors)"]


def test_pareto_figure_is_written_or_skipped_with_a_note(tmp_path: Path) -> None:
    """A writable figure folder: ``pareto_0.png`` and a caption naming the sweep, metric and
    reference. A figure folder that is a file: no figure, the skip note names the sweep."""
    sweep = _sweep(tmp_path / "s", _grid_cells()[:2])
    fig_dir = tmp_path / "fig"
    (figure,) = sweep_section([sweep], fig_dir, [], _Skips()).figures
    assert figure["src"] == "figures/pareto_0.png" and (fig_dir / "pareto_0.png").is_file()
    assert figure["caption"] == (f"Every cell of {sweep}, mean over its repetitions. "
                                 f"Accuracy: {TRUTH} against exact truth.")
    blocked = tmp_path / "blocked"
    blocked.write_text("a file, not a folder")
    skips = _Skips()
    (entry,) = sweep_section([sweep], blocked, [], skips).figures
    (call,) = skips.calls
    assert call[0] == "Pareto: accuracy against CPU" and call[1].startswith(f"{sweep}: ")
    assert entry == {"title": call[0], "skipped": call[1]}
