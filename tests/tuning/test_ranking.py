"""Best cell or tie: Welch's one-sided t-test on the cells' summary rows, checked analytically
and against scipy's test on the raw samples."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from tuning import CellStat, best_cell, cell_stats
from tuning.tables import CellSummary


def _row(label: str, sample: list[float]) -> CellStat:
    a = np.asarray(sample, dtype=float)
    return CellStat(label, float(a.mean()), float(a.std(ddof=1)) if a.size > 1 else math.nan,
                    int(a.size))


def test_clearly_separated_samples_give_the_lower_cell() -> None:
    low = [10.0, 10.2, 9.9, 10.1]
    high = [12.0, 12.3, 11.8, 12.1]
    r = best_cell([_row("high", high), _row("low", low)], "ape")
    assert r.best is not None and r.best.label == "low"
    assert not r.tie and r.runner_up is not None and r.runner_up.label == "high"
    assert r.p_value is not None and r.p_value < 1e-4
    assert r.verdict.startswith("best: low")


def test_overlapping_samples_are_a_tie() -> None:
    a = [10.0, 11.0, 12.0]
    b = [10.5, 11.5, 12.5]  # means 0.5 apart, std 1 each: p ~ 0.28
    r = best_cell([_row("b", b), _row("a", a)], "ape")
    assert r.tie and r.best is None
    assert r.leader is not None and r.leader.label == "a"
    assert r.p_value is not None and 0.05 < r.p_value < 0.5
    assert r.verdict.startswith("tie (")


def test_single_repetitions_are_a_tie_with_reason() -> None:
    r = best_cell([_row("a", [10.0]), _row("b", [30.0])], "ape")
    assert r.tie and r.p_value is None
    assert r.verdict == "tie (1 repetition: no spread)"
    # one repeated cell against one single run: still no spread to test against
    r = best_cell([_row("a", [10.0, 10.1, 9.9]), _row("b", [30.0])], "ape")
    assert r.verdict == "tie (1 repetition: no spread)"


@pytest.mark.parametrize("seed", range(6))
def test_p_value_equals_scipy_welch_on_the_raw_samples(seed: int) -> None:
    rng = np.random.default_rng(seed)
    a = rng.normal(10.0, 1.0 + seed * 0.3, 3 + seed)
    b = rng.normal(10.8, 0.5 + seed * 0.2, 2 + 2 * seed)
    r = best_cell([_row("a", list(a)), _row("b", list(b))], "ape")
    lead, other = (a, b) if a.mean() < b.mean() else (b, a)
    ref = stats.ttest_ind(lead, other, equal_var=False, alternative="less").pvalue
    assert r.p_value == pytest.approx(float(ref), rel=1e-10)
    assert (r.best is not None) == (ref < 0.05)


def test_higher_is_better_flips_the_direction() -> None:
    slow = [20.0, 20.5, 19.5]
    fast = [30.0, 30.5, 29.5]
    r = best_cell([_row("slow", slow), _row("fast", fast)], "fps", better="high")
    assert r.best is not None and r.best.label == "fast"
    ref = stats.ttest_ind(fast, slow, equal_var=False, alternative="greater").pvalue
    assert r.p_value == pytest.approx(float(ref), rel=1e-10)


def test_no_spread_and_edge_cases() -> None:
    assert best_cell([], "ape").leader is None
    only = best_cell([_row("a", [1.0, 2.0])], "ape")
    assert only.best is not None and only.best.label == "a"
    same = best_cell([_row("a", [5.0, 5.0]), _row("b", [5.0, 5.0])], "ape")
    assert same.tie
    apart = best_cell([_row("a", [5.0, 5.0]), _row("b", [6.0, 6.0])], "ape")
    assert apart.best is not None and apart.best.label == "a" and apart.p_value == 0.0
    nan = best_cell([CellStat("x", math.nan, math.nan, 0), _row("a", [1.0])], "ape")
    assert nan.best is not None and nan.best.label == "a"
    with pytest.raises(ValueError, match="better"):
        best_cell([], "ape", better="lower")


def test_cell_stats_reads_sweep_summaries() -> None:
    a = np.array([10.0, 10.2, 9.9])
    b = np.array([12.0, 12.3])

    def cell(h: str, v: np.ndarray, failed: int) -> CellSummary:
        return CellSummary({"ORBextractor.nFeatures": 1000}, h, "seq", v.size + failed, failed,
                           {"ape_odom_mm": float(v.mean())},
                           {"ape_odom_mm": float(v.std(ddof=1))}, ())

    cells = [cell("aaa", a, 1), cell("bbb", b, 0),
             CellSummary({}, "ccc", "seq", 1, 1, {}, {}, ("boom",))]
    rows = cell_stats(cells, "ape_odom_mm")
    assert [(r.label, r.n) for r in rows] == [("aaa", 3), ("bbb", 2)]
    r = best_cell(rows, "ape_odom_mm")
    ref = stats.ttest_ind(a, b, equal_var=False, alternative="less").pvalue
    assert r.p_value == pytest.approx(float(ref), rel=1e-10)
    assert r.best is not None and r.best.cell is cells[0]


def test_tied_cells_are_those_the_leader_does_not_separate_from() -> None:
    from tuning.ranking import tied_cells, welch_p

    a, b, c = [10.0, 11.0, 12.0], [10.5, 11.5, 12.5], [20.0, 20.5, 19.5]
    rows = [_row("c", c), _row("b", b), _row("a", a), _row("d", [40.0])]
    r = best_cell(rows, "ape")
    assert r.tie
    # c is beaten beyond the spread (scipy's p on the raw samples); d has one run: no test
    assert stats.ttest_ind(a, c, equal_var=False, alternative="less").pvalue < 0.05
    assert welch_p(rows[2], rows[0]) == pytest.approx(
        float(stats.ttest_ind(a, c, equal_var=False, alternative="less").pvalue), rel=1e-10)
    assert welch_p(rows[2], rows[3]) is None
    assert [t.label for t in tied_cells(rows, r)] == ["a", "b", "d"]
    sep = best_cell([_row("a", a), _row("c", c)], "ape")
    assert sep.best is not None and tied_cells(rows, sep) == []
