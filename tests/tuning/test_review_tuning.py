"""Adversarial review of the sweep and its tables (s9): grid files that are misread, cells
that collapse or split, statistics a table prints without saying what they rest on, and a
search that runs its trials and then cannot report them.

Every figure is set here by hand (an in-memory executor or hand-built store rows) and the
expected values are worked out from those raw numbers or by scipy on the raw samples. Tests
marked xfail(strict) show a bug in today's code; the others pin behaviour not tested before.
"""

from __future__ import annotations

import csv
import io
import re
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from tests.support.bad_input import run_cli
from tuning.grid import Grid, SearchSpace, load_grid, settings_hash
from tuning.runner import JobOutcome, RunJob
from tuning.store import RunKey, RunRow
from tuning.sweep import SweepConfig, run_sweep
from tuning.tables import (
    CellSummary,
    footnote_lines,
    render_csv,
    render_markdown,
    summarize,
    tables_by_depth,
)
from vslam.errors import SettingsError

NF = "ORBextractor.nFeatures"
FAST = "ORBextractor.iniThFAST"
DEPTH = "Stereo.ThDepth"
SEQ = "memory:a"


class MemoryExecutor:
    """Runs each job in memory: APE KF = nFeatures·1e-6 m (1000 → 1 mm), APE odom twice that,
    CPU = nFeatures/100 %; records every job it was given."""

    def __init__(self) -> None:
        self.jobs: list[RunJob] = []

    def run(self, jobs: Iterable[RunJob]) -> Iterator[JobOutcome]:
        for job in jobs:
            self.jobs.append(job)
            nf = float(job.settings_dict.get(NF, 1000))
            fast = float(job.settings_dict.get(FAST, 20))
            yield JobOutcome(job, True, {"ape_kf_rmse": nf * 1e-6, "ape_odom_rmse": nf * 2e-6
                                         + fast * 1e-6, "rpe_odom_rmse": 1e-4,
                                         "cpu_percent": nf / 100, "mem_percent": 1.0,
                                         "fps": 20.0, "loops_closed": 0}, None, 0.1)


def _sweep(tmp: Path, grid: Grid, ex: MemoryExecutor, repeat: int = 1) -> list[CellSummary]:
    cfg = SweepConfig((SEQ,), grid, repeat=repeat, db=tmp / "r.sqlite", out=tmp / "out")
    return run_sweep(cfg, ex, check_sequence=None).cells


def _rows(settings: dict[str, object], apes_mm: list[float | None],
          failed: int = 0) -> list[RunRow]:
    """One cell's stored runs: APE KF/odom per ok run as given in mm (None: the run has no
    APE, as run.json writes when it cannot be computed), then ``failed`` failed runs."""
    h = settings_hash(settings)  # type: ignore[arg-type]
    out = []
    for rep, a in enumerate(apes_mm):
        m: dict[str, object] = {"ape_kf_rmse": None if a is None else a / 1000,
                                "ape_odom_rmse": None if a is None else a / 1000,
                                "rpe_odom_rmse": 1e-4, "cpu_percent": 10.0,
                                "mem_percent": 1.0, "fps": 20.0, "loops_closed": 0}
        out.append(RunRow(RunKey(h, SEQ, rep), dict(settings), rep, "ok", None, m, 1.0,
                          f"/runs/{h}/rep{rep}"))
    for k in range(failed):
        rep = len(apes_mm) + k
        out.append(RunRow(RunKey(h, SEQ, rep), dict(settings), rep, "failed",
                          "exit 2: tracking lost", {}, 1.0, None))
    return out


def _cell(nf: int) -> dict[str, object]:
    return {NF: nf, FAST: 20, DEPTH: 40}


def _table(md: str) -> str:
    """The table part of a Markdown render (before the footnote)."""
    return md.split("\n\n")[0]


# ------------------------------------------------------------------ search space
def test_search_range_beyond_the_slams_limits_is_refused_before_any_run(tmp_path: Path) -> None:
    """iniThFAST's valid range is [1, 254]; a range up to 400 must be refused before any run
    (or the refused trials skipped) — never run the valid trials and then crash."""
    pytest.importorskip("optuna")
    from tuning.search import run_search
    from tuning.sweep import validate_cell

    space = SearchSpace(((FAST, 5.0, 400.0, True),))
    ex = MemoryExecutor()
    try:
        res = run_search(space, (SEQ,), 6, ex, tmp_path / "r.sqlite", tmp_path / "out",
                         validate=validate_cell)
    except SettingsError:
        assert ex.jobs == [], f"{len(ex.jobs)} runs executed before the search was refused"
    else:
        assert all(1 <= float(c.settings[FAST]) <= 254 for c in res.cells)


# ------------------------------------------------------------------ grid files
def test_a_stray_top_level_key_beside_grid_is_refused(tmp_path: Path) -> None:
    """``Stereo.ThDepth: 50`` written beside ``grid:`` (meant under ``fixed:``) would leave
    every run at the default 40; it must be refused naming the key, not ignored."""
    f = tmp_path / "g.yaml"
    f.write_text(f"grid:\n  {NF}: [1000, 2000]\n{DEPTH}: 50\n")
    with pytest.raises(SettingsError, match=re.escape(DEPTH)):
        load_grid(str(f))
    f.write_text(f"grid:\n  {NF}: [1000, 2000]\nfixd:\n  {DEPTH}: 50\n")
    with pytest.raises(SettingsError, match="fixd"):
        load_grid(str(f))


def test_a_key_listed_twice_in_a_grid_file_is_refused(tmp_path: Path) -> None:
    """Two ``nFeatures`` lines (a copy-paste) would run only the second's values."""
    f = tmp_path / "g.yaml"
    f.write_text(f"grid:\n  {NF}: [1000, 2000]\n  {NF}: [3000]\n")
    with pytest.raises(SettingsError, match=r"twice|duplicate"):
        load_grid(str(f))


def test_a_range_with_an_unknown_option_is_refused(tmp_path: Path) -> None:
    """``{low, high, step: 500}`` or ``integer: true`` (for ``int: true``) change what the
    user asked for; only low, high and int are read, so the rest must be refused."""
    f = tmp_path / "s.yaml"
    f.write_text(f"{NF}: {{low: 500, high: 3000, integer: true}}\n")
    with pytest.raises(SettingsError, match="integer"):
        load_grid(str(f))


def test_two_axes_setting_one_key_through_an_alias_are_refused() -> None:
    """``ThDepth`` is an alias of ``Stereo.ThDepth`` (the SLAM's own table): two axes over it
    give cells whose settings are the same (2 cells, 1 distinct run here)."""
    grid_cells = [{"ThDepth": 40, DEPTH: 40}, {"ThDepth": 50, DEPTH: 40}]
    assert len({settings_hash(c) for c in grid_cells}) == 1  # the later spelling wins
    with pytest.raises(SettingsError, match="ThDepth"):
        Grid((("ThDepth", (40, 50)), (DEPTH, (40,))))


def test_an_axis_listing_one_value_twice_is_refused() -> None:
    """1000 and 1000.0 are the same SLAM setting (same settings hash)."""
    assert settings_hash({NF: 1000}) == settings_hash({NF: 1000.0})
    with pytest.raises(SettingsError, match=r"twice|duplicate"):
        Grid(((NF, (1000, 1000.0)),))


def test_string_int_and_float_spellings_of_a_cell_resume_as_one_run(tmp_path: Path) -> None:
    """YAML "1000" (string), 1000 and 1000.0 are one SLAM setting: a sweep after one with
    another spelling finds the run stored and runs nothing; the mean is the executor's
    1000·1e-3 = 1 mm APE KF."""
    first = MemoryExecutor()
    _sweep(tmp_path, Grid(((NF, ("1000",)),)), first)
    assert len(first.jobs) == 1
    for spelling in (1000, 1000.0):
        again = MemoryExecutor()
        cells = _sweep(tmp_path, Grid(((NF, (spelling,)),)), again)
        assert again.jobs == []
        assert [c.get("ape_kf_mm") for c in cells] == pytest.approx([1.0])


# ------------------------------------------------------------------ one table per depth
def test_a_grid_over_the_thdepth_alias_gives_one_table_per_depth(tmp_path: Path) -> None:
    """``ThDepth: [40, 50]`` is accepted by the grid validator; the runs are at depth 40 and
    50, so there must be a table for each (and none called 'default')."""
    f = tmp_path / "g.yaml"
    f.write_text(f"grid:\n  ThDepth: [40, 50]\n  {NF}: [1000, 2000]\n")
    grid = load_grid(str(f))
    assert isinstance(grid, Grid)
    cells = _sweep(tmp_path, grid, MemoryExecutor())
    assert len(cells) == 4
    assert sorted(d for _, d in tables_by_depth(cells)) == ["40", "50"]


def test_a_resumed_cell_stored_with_another_spelling_joins_its_depths_table(
        tmp_path: Path) -> None:
    """Sweep 1 stored nFeatures 1000 at ThDepth 40.0 (YAML ``40.0``); sweep 2 (ThDepth 40,
    nFeatures 1000 and 2000) reuses it and runs 2000: both cells are at depth 40, one table."""
    _sweep(tmp_path, Grid(((NF, (1000,)),), fixed=((DEPTH, 40.0),)), MemoryExecutor())
    ex = MemoryExecutor()
    cells = _sweep(tmp_path, Grid(((NF, (1000, 2000)),), fixed=((DEPTH, 40),)), ex)
    assert [j.settings_dict[NF] for j in ex.jobs] == [2000]  # 1000 was resumed
    assert len(tables_by_depth(cells)) == 1


# ------------------------------------------------------------------ what a figure rests on
def test_a_table_says_when_its_cells_rest_on_fewer_runs_than_were_made() -> None:
    """Two cells of three runs each, one failed in each: each figure is the mean of 2 runs
    (hand: 10 and 12 → 11.0 ± 1.4); the table or its footnote must say 2 of 3 / failed."""
    rows = _rows(_cell(1000), [10.0, 12.0], failed=1) + _rows(_cell(2000), [20.0, 22.0],
                                                               failed=1)
    cells = summarize(rows)
    assert [c.get("ape_kf_mm") for c in cells] == pytest.approx([11.0, 21.0])
    assert [c.failed for c in cells] == [1, 1]
    md = render_markdown(cells)
    assert "11.0 ± 1.4" in _table(md)
    assert "n=2" in md or "fail" in md.lower(), md


def test_a_table_says_when_runs_lack_the_figure() -> None:
    """Three ok runs per cell, one with no APE in each: the APE columns are means of 2 runs
    while the cells show runs = 3 and failed = 0, so the table must print n = 2."""
    rows = _rows(_cell(1000), [10.0, 12.0, None]) + _rows(_cell(2000), [20.0, 22.0, None])
    cells = summarize(rows)
    assert [(c.runs, c.failed, c.count("ape_kf_mm")) for c in cells] == [(3, 0, 2), (3, 0, 2)]
    assert "(n=2)" in _table(render_markdown(cells))


def test_report_summary_counts_the_repetitions_behind_the_best_figure() -> None:
    """The best cell's APE odom 5.0 mm is the mean of 2 runs (a third has no APE); the report's
    summary line must not say it is over 3 repetitions."""
    from reports.sweeps import best_summary

    rows = _rows(_cell(1000), [5.0, 5.0, None]) + _rows(_cell(2000), [50.0, 50.0, 50.0])
    line = best_summary(Path("sweep"), SEQ, summarize(rows))
    assert "over 2 repetitions" in line["detail"], line["detail"]


def test_csv_does_not_print_a_zero_std_for_a_single_run() -> None:
    """The sample std (ddof 1) of one value is 0/0, undefined; a CSV reader who re-tests the
    cells would take '0' as an exact figure."""
    cells = summarize(_rows(_cell(1000), [7.0]) + _rows(_cell(2000), [9.0, 11.0]))
    table = list(csv.DictReader(io.StringIO(render_csv(cells))))
    one = next(r for r in table if r[NF] == "1000")
    assert one["ape_kf_mm"] == "7"
    assert one["ape_kf_mm_std"] in ("", "nan"), one["ape_kf_mm_std"]


def test_welch_p_in_the_footnote_is_scipys_on_the_runs_that_have_the_figure() -> None:
    """A run without APE is left out of its cell's sample, not counted as 0: the footnote's p
    equals scipy's one-sided Welch test on the remaining raw values, and n is shown since the
    cells' counts differ (3 vs 4)."""
    a, b = [10.0, 10.4, 9.8], [12.0, 12.5, 11.7, 12.2]
    cells = summarize(_rows(_cell(1000), [*a, None]) + _rows(_cell(2000), b))
    p = float(stats.ttest_ind(a, b, equal_var=False, alternative="less").pvalue)
    assert p < 0.05
    line = next(ln for ln in footnote_lines(cells) if ln.startswith("APE KF (mm)"))
    assert line == f"APE KF (mm): best: nFeat 1000 (Welch p = {p:.3g} < 0.05 against nFeat 2000)"
    table = _table(render_markdown(cells))
    assert f"**{np.mean(a):.1f} ± {np.std(a, ddof=1):.1f} (n=3)**" in table


# ------------------------------------------------------------------ the best mark
@pytest.mark.xfail(strict=True, reason="best is tested against the runner-up by mean only: a "
                   "third cell Welch cannot separate from the leader is ignored and the leader "
                   "is marked best")
def test_a_best_mark_needs_separation_from_every_other_cell() -> None:
    """A (10.0 ± 0.1) is separated from B (11.0 ± 0.1) but not from C (11.5 ± 6.5, scipy's p
    ≈ 0.37): A is not shown to beat every cell, so no best may be marked."""
    a, b, c = [10.0, 10.1, 9.9], [11.0, 11.1, 10.9], [11.5, 5.0, 18.0]
    assert stats.ttest_ind(a, b, equal_var=False, alternative="less").pvalue < 0.05
    assert stats.ttest_ind(a, c, equal_var=False, alternative="less").pvalue > 0.05
    cells = summarize(_rows(_cell(1000), a) + _rows(_cell(2000), b) + _rows(_cell(3000), c))
    assert "**" not in _table(render_markdown(cells)).split("\n")[2]  # row of A


# ------------------------------------------------------------------ vslam report
@pytest.mark.parametrize("cell", [
    '{"settings": {}, "sequence": "a"}',
    '{"settings": {"ORBextractor.nFeatures": 1000}, "sequence": "a", "runs": 1, '
    '"failed": 0, "ape_odom_mm": "abc"}',
    '{"settings": {"nope": 1}, "sequence": "a", "runs": 1, "failed": 0, "ape_odom_mm": 1.0}',
], ids=["no_runs", "text_figure", "unknown_key"])
def test_report_on_a_malformed_summary_names_the_file_without_a_traceback(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], cell: str) -> None:
    """A hand-edited or foreign summary.json is listed as missing or refused in one line that
    names it; never a traceback."""
    (tmp_path / "sw").mkdir()
    (tmp_path / "sw" / "summary.json").write_text('{"cells": [' + cell + "]}")
    code, _out, err = run_cli(["report", str(tmp_path / "sw"), "--out",
                               str(tmp_path / "rep")], capsys)
    assert code in (0, 2) and "Traceback" not in err
    assert "summary.json" in err, err


def test_a_search_reports_its_trials_when_some_sampled_cells_are_refused(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    """Both ends of each range are valid alone, but a draw with minThFAST above iniThFAST is
    refused by the SLAM: those trials are skipped (and said so), the others are reported,
    and results() does not crash on the refused ones."""
    pytest.importorskip("optuna")
    from tuning.search import run_search
    from tuning.sweep import validate_cell

    space = SearchSpace(((FAST, 8.0, 30.0, True), ("ORBextractor.minThFAST", 1.0, 20.0, True)))
    ex = MemoryExecutor()
    with caplog.at_level("WARNING"):
        res = run_search(space, (SEQ,), 12, ex, tmp_path / "r.sqlite", tmp_path / "out",
                         validate=validate_cell)
    refused = [r for r in caplog.records if "refused" in r.getMessage()]
    assert refused, "no draw was refused: the test cannot fail"
    assert res.cells and len(res.cells) == len(ex.jobs)
    assert all(c.settings["ORBextractor.minThFAST"] <= c.settings[FAST] for c in res.cells)


def test_the_footnote_counts_the_failed_runs_and_the_runs_without_a_figure() -> None:
    """nFeat 1000: 4 runs, 1 failed, 1 of the 3 successful without APE; nFeat 2000: all 3
    with every figure. The footnote names the shortfall of the first cell only."""
    rows = _rows(_cell(1000), [10.0, 12.0, None], failed=1) + _rows(_cell(2000),
                                                                     [20.0, 22.0, 23.0])
    lines = footnote_lines(summarize(rows))
    assert ("Runs not in the figures: nFeat 1000: 1 of 4 failed, APE KF (mm)/APE Odom. (mm) "
            "missing in 1 of 3 successful.") in lines
    full = summarize(_rows(_cell(1000), [10.0, 12.0]) + _rows(_cell(2000), [20.0, 22.0]))
    assert not any(ln.startswith("Runs not in the figures") for ln in footnote_lines(full))


def test_summary_json_writes_a_single_runs_std_as_null_and_reads_it_back() -> None:
    """One run: std is null in summary.json (no spread, not 0), NaN when read back."""
    import json
    import math

    from tuning.tables import cells_from_summary, summary_json

    cells = summarize(_rows(_cell(1000), [7.0]) + _rows(_cell(2000), [9.0, 11.0]))
    doc = json.loads(json.dumps(summary_json(cells), allow_nan=False))
    assert doc["cells"][0]["std"]["ape_kf_mm"] is None
    assert doc["cells"][1]["std"]["ape_kf_mm"] == pytest.approx(np.std([9.0, 11.0], ddof=1))
    back = cells_from_summary(doc)
    assert math.isnan(back[0].std["ape_kf_mm"]) and back[0].get("ape_kf_mm") == 7.0
