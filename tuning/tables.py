"""Aggregate stored runs into grid cells and render the paper's tables (Markdown, CSV, LaTeX, rich).

One table per depth cutoff (``Stereo.ThDepth``) and sequence, columns as the paper's Tables I–II
plus loops closed and fps; mean ± std over repetitions; the best cell per column marked.
"""

from __future__ import annotations

import csv
import io
import math
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from tuning.store import RunRow

__all__ = [
    "COLUMNS",
    "HEADERS",
    "LEAD_HEADERS",
    "CellSummary",
    "Column",
    "cells_from_summary",
    "column",
    "format_cell",
    "lead_cells",
    "render_csv",
    "render_latex",
    "render_markdown",
    "rich_table",
    "row_texts",
    "summarize",
    "summary_json",
    "tables_by_depth",
]


@dataclass(frozen=True)
class Column:
    """One figure column: its header, the ``run.json`` key, unit scale and which way is better."""

    header: str
    summary_key: str
    run_key: str
    scale: float
    better: str  # "low" | "high" | "none"
    digits: int


COLUMNS: tuple[Column, ...] = (
    Column("APE KF (mm)", "ape_kf_mm", "ape_kf_rmse", 1000.0, "low", 1),
    Column("APE Odom. (mm)", "ape_odom_mm", "ape_odom_rmse", 1000.0, "low", 1),
    Column("RPE Odom. (mm)", "rpe_odom_mm", "rpe_odom_rmse", 1000.0, "low", 1),
    # Synthetic sequences score against their INS (as the paper did); exact truth beside it.
    Column("APE Odom. truth (mm)", "ape_odom_truth_mm", "ape_odom_rmse_truth", 1000.0, "low", 2),
    Column("CPU (%)", "cpu_percent", "cpu_percent", 1.0, "low", 1),
    Column("Mem (%)", "mem_percent", "mem_percent", 1.0, "low", 2),
    Column("Loops", "loops_closed", "loops_closed", 1.0, "none", 1),
    Column("fps", "fps", "fps", 1.0, "high", 1),
)


@dataclass(frozen=True)
class CellSummary:
    """Mean and std of each figure over one cell's successful repetitions on one sequence."""

    settings: dict[str, Any]
    settings_hash: str
    sequence: str
    runs: int
    failed: int
    mean: dict[str, float]
    std: dict[str, float]
    errors: tuple[str, ...]
    run_dirs: tuple[str, ...] = ()

    def get(self, key: str) -> float:
        """Mean of a summary key (NaN when no successful run has it)."""
        return self.mean.get(key, math.nan)


def summarize(rows: Sequence[RunRow]) -> list[CellSummary]:
    """Group rows by (cell, sequence) and average the figures of the successful ones."""
    groups: dict[tuple[str, str], list[RunRow]] = defaultdict(list)
    for row in rows:
        groups[(row.key.settings_hash, row.key.sequence)].append(row)
    out = []
    for (h, seq), group in sorted(groups.items(), key=lambda kv: _sort_key(kv[1][0].settings,
                                                                           kv[0][1])):
        ok = [r for r in group if r.status == "ok"]
        mean: dict[str, float] = {}
        std: dict[str, float] = {}
        for col in COLUMNS:
            vals = np.array([float(r.metrics[col.run_key]) * col.scale for r in ok
                             if r.metrics.get(col.run_key) is not None], dtype=float)
            vals = vals[np.isfinite(vals)]
            if vals.size:
                mean[col.summary_key] = float(vals.mean())
                std[col.summary_key] = float(vals.std(ddof=1)) if vals.size > 1 else 0.0
        errors = tuple(r.error or "" for r in group if r.status == "failed")
        out.append(CellSummary(dict(group[0].settings), h, seq, len(group),
                               sum(r.status == "failed" for r in group), mean, std, errors,
                               tuple(r.out_dir for r in ok if r.out_dir)))
    return out


def _sort_key(settings: dict[str, Any], seq: str) -> tuple[Any, ...]:
    return (seq, float(settings.get("Stereo.ThDepth", 0)),
            float(settings.get("ORBextractor.nFeatures", 0)),
            float(settings.get("ORBextractor.iniThFAST", 0)), str(sorted(settings.items())))


def summary_json(cells: Sequence[CellSummary]) -> dict[str, Any]:
    """The ``summary.json`` payload: ``{"cells": [...]}`` with settings, counts and means."""
    items = []
    for c in cells:
        item: dict[str, Any] = {"settings": c.settings, "sequence": c.sequence,
                                "runs": c.runs, "failed": c.failed}
        for col in COLUMNS:
            v = c.mean.get(col.summary_key)
            item[col.summary_key] = v
        item["std"] = dict(c.std)
        item["errors"] = list(c.errors)
        item["run_dirs"] = list(c.run_dirs)
        items.append(item)
    return {"cells": items}


def cells_from_summary(payload: dict[str, Any]) -> list[CellSummary]:
    """Rebuild cell summaries from a ``summary.json`` payload (for reports)."""
    from tuning.grid import settings_hash

    out = []
    for item in payload.get("cells", []):
        mean = {col.summary_key: float(item[col.summary_key]) for col in COLUMNS
                if item.get(col.summary_key) is not None}
        out.append(CellSummary(dict(item["settings"]), settings_hash(item["settings"]),
                               str(item["sequence"]), int(item["runs"]), int(item["failed"]),
                               mean, {k: float(v) for k, v in item.get("std", {}).items()},
                               tuple(item.get("errors", [])), tuple(item.get("run_dirs", []))))
    return out


def tables_by_depth(cells: Sequence[CellSummary]) -> dict[tuple[str, str], list[CellSummary]]:
    """Split cells into one table per (sequence, ThDepth) as the paper does."""
    out: dict[tuple[str, str], list[CellSummary]] = defaultdict(list)
    for c in cells:
        depth = c.settings.get("Stereo.ThDepth", "default")
        out[(c.sequence, str(depth))].append(c)
    return dict(out)


def _best(cells: Sequence[CellSummary], col: Column) -> float | None:
    vals = [c.get(col.summary_key) for c in cells]
    vals = [v for v in vals if math.isfinite(v)]
    if not vals or col.better == "none" or len(cells) < 2:
        return None
    return min(vals) if col.better == "low" else max(vals)


def format_cell(c: CellSummary, col: Column) -> str:
    """A cell's mean (± std over its successful repetitions) as the tables print it; a count
    column (Loops) whose value is a whole number with no spread prints as an integer."""
    m = c.get(col.summary_key)
    if not math.isfinite(m):
        return "–" if c.failed < c.runs else "failed"
    s = c.std.get(col.summary_key, 0.0)
    if col.summary_key == "loops_closed" and float(m).is_integer() and s == 0.0:
        return f"{int(m)}"
    txt = f"{m:.{col.digits}f}"
    if c.runs - c.failed > 1:
        txt += f" ± {s:.{col.digits}f}"
    return txt


def lead_cells(c: CellSummary) -> list[str]:
    """The paper's lead columns of a cell: nFeatures in thousands, iniThFAST."""
    nf = c.settings.get("ORBextractor.nFeatures")
    fast = c.settings.get("ORBextractor.iniThFAST")
    return [f"{float(nf) / 1000:g}" if nf is not None else "–",
            f"{fast}" if fast is not None else "–"]


LEAD_HEADERS = ("nFeat ×1000", "FAST ini")
#: Every table's headers: the lead columns, then one per ``COLUMNS`` figure.
HEADERS: tuple[str, ...] = (*LEAD_HEADERS, *(c.header for c in COLUMNS))


def column(summary_key: str) -> Column:
    """The figure column of a summary key (e.g. ``ape_odom_mm``)."""
    for col in COLUMNS:
        if col.summary_key == summary_key:
            return col
    raise KeyError(summary_key)


def row_texts(c: CellSummary) -> list[str]:
    """A cell's row as every table prints it (under ``HEADERS``), without best marks."""
    return [*lead_cells(c), *(format_cell(c, col) for col in COLUMNS)]


def _rows(cells: Sequence[CellSummary], mark: tuple[str, str]) -> list[list[str]]:
    """Every cell's row with the best value of each column wrapped in ``mark``."""
    best = {col.summary_key: _best(cells, col) for col in COLUMNS}
    lead = len(LEAD_HEADERS)
    rows = []
    for c in cells:
        row = row_texts(c)
        for j, col in enumerate(COLUMNS):
            b = best[col.summary_key]
            if b is not None and math.isclose(c.get(col.summary_key), b, rel_tol=1e-12):
                row[lead + j] = f"{mark[0]}{row[lead + j]}{mark[1]}"
        rows.append(row)
    return rows


def render_markdown(cells: Sequence[CellSummary], title: str = "") -> str:
    """A GitHub Markdown table, best values in bold."""
    headers = HEADERS
    lines = [f"### {title}", ""] if title else []
    lines.append("| " + " | ".join(headers) + " |")
    lines.append("|" + "|".join("---:" for _ in headers) + "|")
    lines += ["| " + " | ".join(r) + " |" for r in _rows(cells, ("**", "**"))]
    return "\n".join(lines) + "\n"


def render_csv(cells: Sequence[CellSummary]) -> str:
    """Flat CSV: sequence, every setting, runs, failed, and mean/std of each figure."""
    keys = sorted({k for c in cells for k in c.settings})
    buf = io.StringIO()
    w = csv.writer(buf)
    header = ["sequence", *keys, "runs", "failed"]
    for col in COLUMNS:
        header += [col.summary_key, f"{col.summary_key}_std"]
    w.writerow(header)
    for c in cells:
        row: list[Any] = [c.sequence, *(c.settings.get(k, "") for k in keys), c.runs, c.failed]
        for col in COLUMNS:
            m = c.mean.get(col.summary_key)
            s = c.std.get(col.summary_key)
            row += ["" if m is None else f"{m:.6g}", "" if s is None else f"{s:.6g}"]
        w.writerow(row)
    return buf.getvalue()


def render_latex(cells: Sequence[CellSummary], caption: str = "", label: str = "") -> str:
    """A ``booktabs`` table, best values in bold."""
    headers = HEADERS
    esc = [h.replace("%", r"\%").replace("×", r"$\times$") for h in headers]
    rows = _rows(cells, (r"\textbf{", "}"))
    body = [" & ".join(r).replace("±", r"$\pm$").replace("–", "--") + r" \\" for r in rows]
    lines = [r"\begin{table}[t]", r"\centering"]
    if caption:
        lines.append(rf"\caption{{{caption}}}")
    if label:
        lines.append(rf"\label{{{label}}}")
    lines += [r"\begin{tabular}{" + "r" * len(headers) + "}", r"\toprule",
              " & ".join(esc) + r" \\", r"\midrule", *body, r"\bottomrule", r"\end{tabular}",
              r"\end{table}"]
    return "\n".join(lines) + "\n"


def rich_table(cells: Sequence[CellSummary], title: str = "") -> Any:
    """A ``rich.table.Table`` for the terminal, best values highlighted."""
    from rich.table import Table

    table = Table(title=title or None)
    for h in HEADERS:
        table.add_column(h, justify="right")
    for r in _rows(cells, ("[bold green]", "[/bold green]")):
        table.add_row(*r)
    return table
