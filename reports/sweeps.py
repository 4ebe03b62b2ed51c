"""Sweeps in the report: one table per sequence and depth cutoff (the column's best cell marked
only when Welch separates it from the runner-up), the summary line naming the best cell or the
tie, the Pareto figure, and the warnings of the runs behind the best cell."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from reports import plots
from reports.runs import (
    FIGURE_ERRORS,
    RunIdentity,
    Skip,
    cell_label,
    read_json,
    repetition,
    run_reference_kind,
    run_warnings,
)
from tuning.ranking import Ranking, accuracy_key, rank_cells
from tuning.tables import (
    COLUMNS,
    HEADERS,
    LEAD_HEADERS,
    CellSummary,
    cells_from_summary,
    column,
    format_cell,
    rank_columns,
    reps_differ,
    row_texts,
    tables_by_depth,
)
from vslam.errors import SweepError

__all__ = ["SweepSection", "sweep_section"]


@dataclass
class SweepSection:
    """What the sweeps give the page: tables, figures, summary lines, the runs to draw
    (best cells' first repetitions) and the warnings of the best cells' runs."""

    tables: list[dict[str, Any]] = field(default_factory=list)
    figures: list[dict[str, Any]] = field(default_factory=list)
    best_lines: list[dict[str, Any]] = field(default_factory=list)
    idents: dict[Path, RunIdentity] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)


def _rank(cells: Sequence[CellSummary], key: str, better: str) -> Ranking:
    """The Welch ranking of one column, cells named by their settings."""
    return rank_cells(cells, key, better, label=lambda c: cell_label(c.settings))


def _mark(rank: Ranking | None, cell: CellSummary) -> tuple[str, str]:
    """(css class, note) of one table entry: ``best`` or ``lead`` for the column's leader."""
    if rank is None or rank.leader is None or rank.leader.cell is not cell:
        return "", ""
    return ("best", rank.verdict) if rank.best is not None else ("lead", rank.verdict)


def sweep_table(cells: Sequence[CellSummary], title: str) -> dict[str, Any]:
    """One table; a column's best cell marked only when it beats the runner-up (Welch)."""
    ranks = rank_columns(cells, COLUMNS, label=lambda c: cell_label(c.settings))
    show_n = reps_differ(cells)  # (n=k) where the cells' repetition counts differ
    rows = []
    for cell in cells:
        marks = [("", "")] * len(LEAD_HEADERS)
        marks += [_mark(ranks.get(col.summary_key), cell) for col in COLUMNS]
        texts = row_texts(cell, show_n=show_n)
        rows.append([{"text": t, "cls": cls, "note": note}
                     for t, (cls, note) in zip(texts, marks, strict=True)])
    return {"title": title, "headers": list(HEADERS), "rows": rows}


def reference_words(key: str, cells: Sequence[CellSummary]) -> str:
    """Which reference an accuracy key of these cells is scored against, for a reader."""
    if key.endswith("_truth_mm"):
        return "exact truth"
    kinds = {run_reference_kind(Path(d)) for c in cells for d in c.run_dirs[:1]} - {None}
    names = {"ins": "INS", "truth": "ground truth"}
    return " / ".join(sorted(names.get(k, k) for k in kinds if k)) or "the runs' reference"


def best_summary(sweep: Path, seq: str, cells: Sequence[CellSummary]) -> dict[str, Any]:
    """The summary line of one sweep sequence: best cell or tie, on which metric and reference."""
    key = accuracy_key(cells)
    rank = _rank(cells, key, "low")
    pick = rank.best or rank.leader
    cell = pick.cell if pick is not None else None
    detail = ""
    if cell is not None:
        n = cell.count(key)  # the runs behind this figure, not every successful run
        detail = (f"{cell_label(cell.settings)}: {format_cell(cell, column(key))} mm over {n} "
                  f"repetition{'s' if n != 1 else ''}")
        if rank.tie and rank.runner_up is not None:
            other = rank.runner_up.cell
            detail += (f"; runner-up {cell_label(other.settings)}: "
                       f"{format_cell(other, column(key))} mm")
    return {"scope": f"{seq} ({sweep})",
            "metric": f"{column(key).header} against {reference_words(key, cells)}",
            "verdict": rank.verdict if rank.leader is not None else rank.reason,
            "tie": rank.tie, "detail": detail, "cell": cell,
            "failed": sum(c.failed for c in cells), "rank": rank}


def _best_cell_runs(sec: SweepSection, seq: str, cell: CellSummary) -> None:
    """The best cell's failed repetitions and run warnings, and its first run to draw."""
    for err in cell.errors:
        sec.warnings.append(f"{cell_label(cell.settings)} ({seq}): failed repetition: {err}")
    for d in cell.run_dirs:
        run_dir = Path(d)
        for w in run_warnings(run_dir):
            rep = repetition(run_dir)
            sec.warnings.append(f"{cell_label(cell.settings)} ({seq}), repetition "
                                f"{'?' if rep is None else rep}: {w}")
    if cell.run_dirs:
        first = Path(cell.run_dirs[0])
        sec.idents.setdefault(first, RunIdentity(first, dict(cell.settings), repetition(first)))


def _pareto(sec: SweepSection, i: int, sweep: Path, cells: Sequence[CellSummary],
            fig_dir: Path, skip: Skip) -> None:
    """The sweep's Pareto figure (accuracy against CPU), or a note why it is missing."""
    try:
        p = plots.pareto_plot(cells, fig_dir / f"pareto_{i}.png")
        acc = accuracy_key(cells)
        sec.figures.append({"title": "Pareto: accuracy against CPU", "src": f"figures/{p.name}",
                            "caption": f"Every cell of {sweep}, mean over its repetitions. "
                                       f"Accuracy: {column(acc).header} against "
                                       f"{reference_words(acc, cells)}."})
    except FIGURE_ERRORS as err:
        sec.figures.append(skip("Pareto: accuracy against CPU", f"{sweep}: {err!r}"))


def sweep_section(sweeps: Sequence[Path], fig_dir: Path, missing: list[str],
                  skip: Skip) -> SweepSection:
    """Tables, summary lines, Pareto figures and warnings of every sweep folder."""
    sec = SweepSection()
    if not sweeps:
        missing.append("sweep results (summary.json)")
    for i, sweep in enumerate(sweeps):
        payload = read_json(sweep / "summary.json")
        if payload is None:
            missing.append(f"{sweep / 'summary.json'}: not a readable sweep summary")
            continue
        try:
            cells = cells_from_summary(payload, str(sweep / "summary.json"))
        except SweepError as err:  # listed as missing like an unreadable one: the report
            missing.append(str(err))  # goes on with the other sources
            continue
        for (seq, depth), group in sorted(tables_by_depth(cells).items()):
            sec.tables.append(sweep_table(group, f"{seq} — ThDepth {depth}"))
        by_seq: dict[str, list[CellSummary]] = {}
        for c in cells:
            by_seq.setdefault(c.sequence, []).append(c)
        for seq, group in sorted(by_seq.items()):
            line = best_summary(sweep, seq, group)
            sec.best_lines.append(line)
            if line["cell"] is not None:
                _best_cell_runs(sec, seq, line["cell"])
        _pareto(sec, i, sweep, cells, fig_dir, skip)
        failed = sum(c.failed for c in cells)
        if failed:
            missing.append(f"{failed} failed run(s) in {sweep} (see summary.json errors)")
    return sec
