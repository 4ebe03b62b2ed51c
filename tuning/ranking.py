"""Which grid cell is best for one metric, or a tie when the spread does not separate them.

A sweep gives each cell the mean ± std of a figure over its repetitions. The cell with the best
mean is only called *best* when it beats the runner-up beyond that spread: Welch's t-test
(unequal variances, one-sided, ``p < alpha``) on the two cells' summary statistics, which equals
``scipy.stats.ttest_ind(a, b, equal_var=False, alternative="less")`` on the raw samples. With
fewer than two repetitions in either cell there is no spread to test against, so the answer is
a tie with that reason rather than a winner picked from noise.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

from scipy import stats

from vslam.errors import SweepError

__all__ = ["CellStat", "Ranking", "accuracy_key", "best_cell", "best_settings", "cell_stats",
           "rank_cells", "tied_cells", "welch_p"]


@dataclass(frozen=True)
class CellStat:
    """One cell's figure: a label, mean and sample std (ddof=1) over ``n`` repetitions."""

    label: str
    mean: float
    std: float
    n: int
    cell: Any = None  # the row it came from (e.g. a ``CellSummary``), handed back in the result


@dataclass(frozen=True)
class Ranking:
    """The verdict for one metric: a best cell, or a tie between the best two and why."""

    metric: str
    better: Literal["low", "high"]
    best: CellStat | None  # None on a tie or when no cell has the figure
    leader: CellStat | None  # the cell with the best mean (tied or not)
    runner_up: CellStat | None
    p_value: float | None  # Welch's one-sided p, None when no test could be made
    alpha: float
    reason: str

    @property
    def tie(self) -> bool:
        """True when the leader does not beat the runner-up beyond the spread."""
        return self.best is None and self.leader is not None

    @property
    def verdict(self) -> str:
        """One line for a reader: ``best: <label> (…)``, ``tie (…)`` or ``no cell has …``."""
        if self.leader is None:
            return self.reason
        if self.best is not None:
            return f"best: {self.best.label} ({self.reason})"
        return f"tie ({self.reason})"


def cell_stats(cells: Sequence[Any], metric: str, label: Any = None) -> list[CellStat]:
    """``CellStat`` rows from sweep cell summaries (``tuning.CellSummary``) for one metric.

    ``n`` is the cell's repetitions with that figure (``CellSummary.count``); cells without a
    finite mean are left out.
    ``label`` maps a cell to its display name (default: its settings hash).
    """
    out = []
    for c in cells:
        m = float(c.get(metric))
        if not math.isfinite(m):
            continue
        n = int(c.count(metric))
        s = float(c.std.get(metric, math.nan)) if n > 1 else math.nan
        name = label(c) if label is not None else str(c.settings_hash)
        out.append(CellStat(name, m, s, n, c))
    return out


def best_cell(rows: Sequence[CellStat], metric: str = "", *, better: str = "low",
              alpha: float = 0.05) -> Ranking:
    """The best of ``rows`` for one metric, or a tie with its reason (see the module doc)."""
    if better not in ("low", "high"):
        raise ValueError(f"better: expected 'low' or 'high', got {better!r}")
    if not 0.0 < alpha < 1.0:
        raise ValueError(f"alpha: expected a level in (0, 1), got {alpha!r}")
    sign = 1.0 if better == "low" else -1.0
    finite = [r for r in rows if math.isfinite(r.mean) and r.n >= 1]
    finite.sort(key=lambda r: sign * r.mean)
    side: Literal["low", "high"] = "low" if better == "low" else "high"
    if not finite:
        return Ranking(metric, side, None, None, None, None, alpha,
                       f"no cell has {metric or 'the figure'}")
    lead = finite[0]
    if len(finite) == 1:
        return Ranking(metric, side, lead, lead, None, None, alpha, "the only cell with a value")
    second = finite[1]
    n_min = min(lead.n, second.n)
    if n_min < 2 or not (math.isfinite(lead.std) and math.isfinite(second.std)):
        reps = "repetition" if n_min == 1 else "repetitions"
        return Ranking(metric, side, None, lead, second, None, alpha,
                       f"{n_min} {reps}: no spread")
    if lead.std == 0.0 and second.std == 0.0:  # the t statistic is ±inf or 0/0
        if lead.mean == second.mean:
            return Ranking(metric, side, None, lead, second, None, alpha,
                           "equal means, no spread")
        return Ranking(metric, side, lead, lead, second, 0.0, alpha,
                       f"Welch p = 0 < {alpha:g}: no spread in either, means differ")
    p = welch_p(lead, second, side)
    assert p is not None  # both have two or more repetitions and a spread (checked above)
    if p < alpha:
        return Ranking(metric, side, lead, lead, second, p, alpha,
                       f"Welch p = {p:.3g} < {alpha:g} against {second.label}")
    return Ranking(metric, side, None, lead, second, p, alpha,
                   f"{lead.label} vs {second.label}: Welch p = {p:.3g} ≥ {alpha:g}")


def welch_p(lead: CellStat, other: CellStat, better: str = "low") -> float | None:
    """Welch's one-sided p that ``lead`` beats ``other`` (None: fewer than two repetitions in
    one of them, so no spread to test against; no spread in either: 0 if the means differ)."""
    if min(lead.n, other.n) < 2 or not (math.isfinite(lead.std) and math.isfinite(other.std)):
        return None
    sign = 1.0 if better == "low" else -1.0
    if lead.std == 0.0 and other.std == 0.0:
        return 0.0 if sign * lead.mean < sign * other.mean else 1.0
    res = stats.ttest_ind_from_stats(sign * lead.mean, lead.std, lead.n,
                                     sign * other.mean, other.std, other.n,
                                     equal_var=False, alternative="less")
    return float(res.pvalue)


def tied_cells(rows: Sequence[CellStat], ranking: Ranking) -> list[CellStat]:
    """On a tie, the leader and every row it does not beat beyond the spread (Welch p ≥ alpha
    or no test possible), best mean first; empty when there is a best or no leader."""
    lead = ranking.leader
    if lead is None or ranking.best is not None:
        return []
    sign = 1.0 if ranking.better == "low" else -1.0
    same = (lambda r: r.cell is lead.cell) if lead.cell is not None else (lambda r: r == lead)
    others = sorted((r for r in rows if not same(r) and math.isfinite(r.mean) and r.n >= 1),
                    key=lambda r: sign * r.mean)
    out = [lead]
    for r in others:
        p = welch_p(lead, r, ranking.better)
        if p is None or p >= ranking.alpha:
            out.append(r)
    return out


def rank_cells(cells: Sequence[Any], metric: str, better: str = "low", label: Any = None,
               alpha: float = 0.05) -> Ranking:
    """:func:`best_cell` over sweep cell summaries for one metric (``label`` names a cell)."""
    return best_cell(cell_stats(cells, metric, label=label), metric, better=better, alpha=alpha)


def accuracy_key(cells: Sequence[Any]) -> str:
    """The APE odometry key to rank on: against exact truth where the runs have it (an
    INS-scored APE is mostly the INS's own noise), else against the runs' reference."""
    has_truth = any(math.isfinite(c.get("ape_odom_truth_mm")) for c in cells)
    return "ape_odom_truth_mm" if has_truth else "ape_odom_mm"


def best_settings(cells: Sequence[Any], source: str = "sweep") -> dict[str, Any]:
    """Settings of the cell with the lowest mean APE odometry (:func:`accuracy_key`), as the
    demo puts in the closed loop; SweepError naming ``source`` when no run succeeded."""
    key = accuracy_key(cells)
    scored = [c for c in cells if math.isfinite(c.get(key))]
    if not scored:
        raise SweepError(f"{source}: no successful sweep run to pick a best cell from")
    return dict(min(scored, key=lambda c: c.get(key)).settings)
