"""Aggregate stored runs into grid cells and render the paper's tables (Markdown, CSV, LaTeX, rich).

One table per depth cutoff (``Stereo.ThDepth``) and sequence, columns as the paper's Tables I–II
plus exact-truth APE, loops closed and fps; mean ± std over repetitions (n shown where the cells'
repetitions differ). A column's best cell is marked only when Welch's one-sided t-test separates
it from the runner-up (``tuning.ranking``); otherwise the footnote says which cells tie.
"""

from __future__ import annotations

import csv
import io
import math
from collections import defaultdict
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tuning.ranking import Ranking, cell_stats, rank_cells, tied_cells
from tuning.store import RunRow
from vslam.errors import SettingsError, SweepError

__all__ = [
    "ALPHA",
    "COLUMNS",
    "HEADERS",
    "LEAD_HEADERS",
    "CellSummary",
    "Column",
    "canonical_keys",
    "cell_name",
    "cells_from_summary",
    "column",
    "depth_of",
    "footnote_lines",
    "format_cell",
    "latex_footnote",
    "latex_rows",
    "latex_text",
    "lead_cells",
    "marked_rows",
    "rank_columns",
    "render_csv",
    "render_latex",
    "render_markdown",
    "reps_differ",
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
    Column("APE KF truth (mm)", "ape_kf_truth_mm", "ape_kf_rmse_truth", 1000.0, "low", 2),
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
    #: repetitions behind each mean (a figure some runs lack has fewer than ``runs - failed``)
    n: dict[str, int] = field(default_factory=dict)
    #: what the runs' APE/RPE were scored against (run.json ``reference``: ins, truth), if known
    reference: str | None = None

    def get(self, key: str) -> float:
        """Mean of a summary key (NaN when no successful run has it)."""
        return self.mean.get(key, math.nan)

    def count(self, key: str) -> int:
        """Repetitions behind the mean of ``key`` (0 when no successful run has it)."""
        if key not in self.mean:
            return 0
        return self.n.get(key, self.runs - self.failed)


def _slam_settings(settings: Mapping[str, Any]) -> Any | None:
    """The SLAM's own reading of a cell (``Settings`` with aliases resolved, values typed), or
    None when it refuses the cell; tables read depth and sort keys from it, so ``ThDepth: 40``,
    ``Stereo.ThDepth: 40.0`` and an unset depth (the default 40) are one depth."""
    from vslam.slam.settings import Settings, apply_overrides

    try:
        return apply_overrides(Settings(), [f"{k}={v}" for k, v in settings.items()])
    except SettingsError:
        return None


def canonical_keys(settings: Mapping[str, Any]) -> dict[str, Any]:
    """``settings`` with each alias (``ThDepth``) spelled as its ORB-SLAM3 key
    (``Stereo.ThDepth``), so tables, CSV columns and footnotes name one key once."""
    from vslam.slam.settings import ALIASES

    return {ALIASES.get(str(k), str(k)): v for k, v in settings.items()}


def summarize(rows: Sequence[RunRow]) -> list[CellSummary]:
    """Group rows by (cell, sequence) and average the figures of the successful ones; the
    cell's settings keys are canonical (aliases resolved)."""
    groups: dict[tuple[str, str], list[RunRow]] = defaultdict(list)
    for row in rows:
        groups[(row.key.settings_hash, row.key.sequence)].append(row)
    out = []
    for (h, seq), group in sorted(groups.items(), key=lambda kv: _sort_key(kv[1][0].settings,
                                                                           kv[0][1])):
        ok = [r for r in group if r.status == "ok"]
        mean: dict[str, float] = {}
        std: dict[str, float] = {}
        n: dict[str, int] = {}
        for col in COLUMNS:
            vals = np.array([float(r.metrics[col.run_key]) * col.scale for r in ok
                             if r.metrics.get(col.run_key) is not None], dtype=float)
            vals = vals[np.isfinite(vals)]
            if vals.size:
                mean[col.summary_key] = float(vals.mean())
                # one run has no spread (0/0), not a spread of zero: NaN, JSON null, CSV blank
                std[col.summary_key] = float(vals.std(ddof=1)) if vals.size > 1 else math.nan
                n[col.summary_key] = int(vals.size)
        errors = tuple(r.error or "" for r in group if r.status == "failed")
        out.append(CellSummary(canonical_keys(group[0].settings), h, seq, len(group),
                               sum(r.status == "failed" for r in group), mean, std, errors,
                               tuple(r.out_dir for r in ok if r.out_dir), n, _reference(ok)))
    return out


def _reference(ok: Sequence[RunRow]) -> str | None:
    """The runs' scoring reference (run.json ``reference``), ``a/b`` when they disagree."""
    kinds = sorted({str(r.metrics["reference"]) for r in ok if r.metrics.get("reference")})
    return "/".join(kinds) or None


def _sort_key(settings: Mapping[str, Any], seq: str) -> tuple[Any, ...]:
    """Table order: sequence, then depth, nFeatures, iniThFAST as the SLAM reads them (an
    alias or another spelling of a value sorts with its equal); a cell the SLAM refuses
    sorts last in its sequence."""
    slam = _slam_settings(settings)
    if slam is None:
        return (seq, 1, 0.0, 0.0, 0.0, str(sorted(settings.items())))
    return (seq, 0, float(slam.th_depth), float(slam.n_features), float(slam.ini_th_fast),
            str(sorted(canonical_keys(settings).items())))


def depth_of(settings: Mapping[str, Any]) -> str:
    """A cell's depth cutoff as the tables name it: the SLAM's ``th_depth`` (alias, spelling
    and default resolved) printed with ``:g`` (``40``, ``12.5``); ``default`` only for a
    cell the SLAM refuses and that sets no depth."""
    slam = _slam_settings(settings)
    if slam is not None:
        return f"{float(slam.th_depth):g}"
    return str(canonical_keys(settings).get("Stereo.ThDepth", "default"))


def summary_json(cells: Sequence[CellSummary]) -> dict[str, Any]:
    """The ``summary.json`` payload: ``{"cells": [...]}`` with settings, counts and means."""
    items = []
    for c in cells:
        item: dict[str, Any] = {"settings": c.settings, "sequence": c.sequence,
                                "runs": c.runs, "failed": c.failed}
        for col in COLUMNS:
            v = c.mean.get(col.summary_key)
            item[col.summary_key] = v
        item["std"] = {k: (v if math.isfinite(v) else None) for k, v in c.std.items()}
        item["n"] = {k: c.count(k) for k in c.mean}
        item["reference"] = c.reference
        item["errors"] = list(c.errors)
        item["run_dirs"] = list(c.run_dirs)
        items.append(item)
    return {"cells": items}


def _number(where: str, value: Any) -> float:
    """A finite JSON number of a summary (not a bool, text or non-finite value)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) \
            or not math.isfinite(value):
        raise SweepError(f"{where}: expected a finite number, got {value!r}")
    return float(value)


def _count(where: str, value: Any) -> int:
    """A whole number >= 0 of a summary."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise SweepError(f"{where}: expected a whole number >= 0, got {value!r}")
    return value


def _texts(where: str, value: Any) -> tuple[str, ...]:
    """A list of strings of a summary (absent: empty)."""
    if value is None:
        return ()
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise SweepError(f"{where}: expected a list of strings, got {value!r}")
    return tuple(value)


def _cell_from_item(where: str, item: Any) -> CellSummary:
    """One ``summary.json`` cell, every field checked (see :func:`cells_from_summary`)."""
    from tuning.grid import settings_hash

    if not isinstance(item, dict):
        raise SweepError(f"{where}: expected an object, got {type(item).__name__}")
    for name in ("settings", "sequence", "runs", "failed"):
        if name not in item:
            raise SweepError(f"{where}: missing {name!r}")
    settings, seq = item["settings"], item["sequence"]
    if not isinstance(settings, dict):
        raise SweepError(f"{where}: 'settings' must be an object, got {settings!r}")
    if not isinstance(seq, str):
        raise SweepError(f"{where}: 'sequence' must be a string, got {seq!r}")
    runs, failed = _count(f"{where}: 'runs'", item["runs"]), _count(f"{where}: 'failed'",
                                                                    item["failed"])
    if failed > runs:
        raise SweepError(f"{where}: 'failed' ({failed}) exceeds 'runs' ({runs})")
    try:
        h = settings_hash(settings)
    except SettingsError as err:
        raise SweepError(f"{where}: settings: {err}") from None
    mean = {col.summary_key: _number(f"{where}: {col.summary_key!r}", item[col.summary_key])
            for col in COLUMNS if item.get(col.summary_key) is not None}
    std_doc, n_doc = item.get("std") or {}, item.get("n") or {}
    if not isinstance(std_doc, dict) or not isinstance(n_doc, dict):
        raise SweepError(f"{where}: 'std' and 'n' must be objects")
    std = {str(k): math.nan if v is None else _number(f"{where}: std {k!r}", v)
           for k, v in std_doc.items()}
    n = {str(k): _count(f"{where}: n {k!r}", v) for k, v in n_doc.items()}
    ref = item.get("reference")
    if ref is not None and not isinstance(ref, str):
        raise SweepError(f"{where}: 'reference' must be a string or null, got {ref!r}")
    return CellSummary(canonical_keys(settings), h, seq, runs, failed, mean, std,
                       _texts(f"{where}: 'errors'", item.get("errors")),
                       _texts(f"{where}: 'run_dirs'", item.get("run_dirs")), n, ref)


def cells_from_summary(payload: Any, source: str = "summary.json") -> list[CellSummary]:
    """Rebuild cell summaries from a ``summary.json`` payload (for reports).

    A hand-edited or foreign file is refused with :class:`SweepError` naming ``source``, the
    cell and the field (a missing count, a figure that is text, settings the SLAM refuses),
    so no figure is read from it half-way and nothing ends in a traceback.
    """
    if not isinstance(payload, dict) or not isinstance(payload.get("cells", []), list):
        raise SweepError(f"{source}: expected an object with a 'cells' list")
    return [_cell_from_item(f"{source}: cell {i}", item)
            for i, item in enumerate(payload.get("cells", []))]


def tables_by_depth(cells: Sequence[CellSummary]) -> dict[tuple[str, str], list[CellSummary]]:
    """Split cells into one table per (sequence, ThDepth) as the paper does; the depth is the
    one the runs used (:func:`depth_of`), whatever key or spelling the grid gave it."""
    out: dict[tuple[str, str], list[CellSummary]] = defaultdict(list)
    for c in cells:
        out[(c.sequence, depth_of(c.settings))].append(c)
    return dict(out)


def format_cell(c: CellSummary, col: Column, show_n: bool = False) -> str:
    """A cell's mean (± std over its repetitions; one run: the value alone) as the tables
    print it, `` (n=k)`` appended with ``show_n``; a count column (Loops) whose value is a
    whole number with no spread prints as an integer."""
    m = c.get(col.summary_key)
    if not math.isfinite(m):
        return "–" if c.failed < c.runs else "failed"
    s = c.std.get(col.summary_key, math.nan)
    k = c.count(col.summary_key)
    if col.summary_key == "loops_closed" and float(m).is_integer() and (k <= 1 or s == 0.0):
        txt = f"{int(m)}"
    else:
        txt = f"{m:.{col.digits}f}"
        if k > 1:
            txt += f" ± {s:.{col.digits}f}"
    return f"{txt} (n={k})" if show_n else txt


def lead_cells(c: CellSummary) -> list[str]:
    """The paper's lead columns of a cell: nFeatures in thousands, iniThFAST."""
    nf = c.settings.get("ORBextractor.nFeatures")
    fast = c.settings.get("ORBextractor.iniThFAST")
    return [f"{float(nf) / 1000:g}" if nf is not None else "–",
            f"{fast}" if fast is not None else "–"]


LEAD_HEADERS = ("nFeat ×1000", "FAST ini")
#: Every table's headers: the lead columns, then one per ``COLUMNS`` figure.
HEADERS: tuple[str, ...] = (*LEAD_HEADERS, *(c.header for c in COLUMNS))
#: The significance level a best mark needs (Welch's one-sided t-test against the runner-up).
ALPHA = 0.05
_SHORT_KEYS = {"ORBextractor.nFeatures": "nFeat", "ORBextractor.iniThFAST": "FAST ini",
               "Stereo.ThDepth": "ThDepth"}


def column(summary_key: str) -> Column:
    """The figure column of a summary key (e.g. ``ape_odom_mm``)."""
    for col in COLUMNS:
        if col.summary_key == summary_key:
            return col
    raise KeyError(summary_key)


def reps_differ(cells: Sequence[CellSummary],
                columns: Sequence[Column] = COLUMNS) -> frozenset[str]:
    """Summary keys where a figure does not rest on every run its cell made: the cells (those
    with a value) rest on different repetition counts, or some cell's count is below its runs
    (failed repetitions, runs without the figure). The tables show ``(n=k)`` there, so a
    single run is not read as a mean and a mean of 2 is not read as one of 3, even when every
    cell lost the same number."""
    out = set()
    for col in columns:
        counts = {c.count(col.summary_key) for c in cells} - {0}
        short = any(0 < c.count(col.summary_key) < c.runs for c in cells)
        if len(counts) > 1 or short:
            out.add(col.summary_key)
    return frozenset(out)


def _shortfall_line(cells: Sequence[CellSummary], columns: Sequence[Column]) -> str | None:
    """Which runs are not behind the figures: each cell's failed repetitions and, per column
    some cell has, the successful runs that lack the figure (a column no run has, such as
    exact truth on real data, is not listed)."""
    measured = [col for col in columns if any(c.count(col.summary_key) for c in cells)]
    parts = []
    for c in cells:
        bits = [f"{c.failed} of {c.runs} failed"] if c.failed else []
        ok = c.runs - c.failed
        lacking: dict[int, list[str]] = defaultdict(list)
        for col in measured:
            if ok > 0 and c.count(col.summary_key) < ok:
                lacking[ok - c.count(col.summary_key)].append(col.header)
        bits += [f"{'/'.join(heads)} missing in {k} of {ok} successful"
                 for k, heads in sorted(lacking.items())]
        if bits:
            parts.append(f"{cell_name(c, cells)}: {', '.join(bits)}")
    if not parts:
        return None
    return "Runs not in the figures: " + "; ".join(parts) + "."


def row_texts(c: CellSummary, columns: Sequence[Column] = COLUMNS,
              show_n: frozenset[str] = frozenset()) -> list[str]:
    """A cell's row as every table prints it (under ``HEADERS``), without best marks;
    ``show_n`` (see :func:`reps_differ`) names the columns that print ``(n=k)``."""
    return [*lead_cells(c), *(format_cell(c, col, col.summary_key in show_n) for col in columns)]


def cell_name(c: CellSummary, cells: Sequence[CellSummary] = ()) -> str:
    """A cell named by its settings for footnotes (``nFeat 2000 · FAST ini 20``); with
    ``cells``, only the settings that vary among them."""
    keys = sorted(c.settings)
    if cells:
        varying = [k for k in keys if len({str(o.settings.get(k)) for o in cells}) > 1]
        keys = varying or keys
    return " · ".join(f"{_SHORT_KEYS.get(k, k)} {c.settings[k]}" for k in keys)


def rank_columns(cells: Sequence[CellSummary], columns: Sequence[Column] = COLUMNS,
                 alpha: float = ALPHA, label: Callable[[CellSummary], str] | None = None
                 ) -> dict[str, Ranking]:
    """Welch's verdict (best or tie) per ranked column; none for a table of one cell.
    ``label`` names a cell in the verdicts (default :func:`cell_name` among ``cells``)."""
    if len(cells) < 2:
        return {}
    name = label or (lambda c: cell_name(c, cells))
    return {col.summary_key: rank_cells(cells, col.summary_key, col.better, label=name,
                                        alpha=alpha)
            for col in columns if col.better in ("low", "high")}


def marked_rows(cells: Sequence[CellSummary], mark: tuple[str, str],
                columns: Sequence[Column] = COLUMNS,
                ranks: dict[str, Ranking] | None = None) -> list[list[str]]:
    """Every cell's row with each column's Welch-separated best wrapped in ``mark``."""
    ranks = rank_columns(cells, columns) if ranks is None else ranks
    show_n = reps_differ(cells, columns)
    lead = len(LEAD_HEADERS)
    rows = []
    for c in cells:
        row = row_texts(c, columns, show_n)
        for j, col in enumerate(columns):
            rank = ranks.get(col.summary_key)
            if rank is not None and rank.best is not None and rank.best.cell is c:
                row[lead + j] = f"{mark[0]}{row[lead + j]}{mark[1]}"
        rows.append(row)
    return rows


def _reference_note(cells: Sequence[CellSummary], columns: Sequence[Column]) -> str | None:
    """Which reference the APE/RPE columns are scored against, from the runs' run.json."""
    refs = {c.reference for c in cells} - {None}
    if not refs:
        return None
    truth = any(col.summary_key.endswith("_truth_mm") for col in columns)
    if refs == {"ins"}:
        return ("APE/RPE against the INS (as the paper)"
                + ("; 'truth' columns against exact ground truth." if truth else "."))
    if refs == {"truth"}:
        return "APE/RPE against exact ground truth."
    return f"APE/RPE against mixed references ({', '.join(sorted(str(r) for r in refs))})."


def _verdict_line(cells: Sequence[CellSummary], col: Column, rank: Ranking) -> str:
    """One column's footnote: its best cell and Welch's p, or the cells that tie and why."""
    if rank.best is not None:
        return f"{col.header}: {rank.verdict}"
    rows = cell_stats(cells, col.summary_key, label=lambda c: cell_name(c, cells))
    names = ", ".join(r.label for r in tied_cells(rows, rank))
    if rank.p_value is None:
        return (f"{col.header}: tie — no test possible ({rank.reason}), no best marked; "
                f"tied: {names}")
    return f"{col.header}: tie ({rank.reason}); tied: {names}"


def footnote_lines(cells: Sequence[CellSummary], columns: Sequence[Column] = COLUMNS,
                   ranks: dict[str, Ranking] | None = None) -> list[str]:
    """The table's footnote: what a cell shows, the test behind a best mark, the reference,
    the failed repetitions and runs without a figure (if any), and one verdict line per
    ranked column."""
    ranks = rank_columns(cells, columns) if ranks is None else ranks
    n_note = ("; (n=k): the runs behind a figure, where the cells' counts differ or fall "
              "short of the runs made" if reps_differ(cells, columns) else "")
    lines = [f"Cells: mean ± std over repetitions (one run: the value){n_note}.",
             f"Best (marked) only when it beats the runner-up by Welch's t-test "
             f"(scipy.stats.ttest_ind, equal_var=False), one-sided, p < {ALPHA:g}; "
             f"otherwise tie."]
    ref = _reference_note(cells, columns)
    if ref:
        lines.append(ref)
    shortfall = _shortfall_line(cells, columns)
    if shortfall:
        lines.append(shortfall)
    if len(cells) < 2:
        lines.append("One cell: nothing to rank.")
    by_key = {col.summary_key: col for col in columns}
    lines += [_verdict_line(cells, by_key[k], r) for k, r in ranks.items()
              if r.leader is not None]
    return lines


def render_markdown(cells: Sequence[CellSummary], title: str = "",
                    columns: Sequence[Column] = COLUMNS) -> str:
    """A GitHub Markdown table, Welch-separated best values in bold, the footnote below."""
    headers = (*LEAD_HEADERS, *(c.header for c in columns))
    ranks = rank_columns(cells, columns)
    lines = [f"### {title}", ""] if title else []
    lines.append("| " + " | ".join(headers) + " |")
    lines.append("|" + "|".join("---:" for _ in headers) + "|")
    lines += ["| " + " | ".join(r) + " |" for r in marked_rows(cells, ("**", "**"), columns,
                                                                ranks)]
    lines += ["", *(f"- {ln}" for ln in footnote_lines(cells, columns, ranks))]
    return "\n".join(lines) + "\n"


def render_csv(cells: Sequence[CellSummary]) -> str:
    """Flat CSV: sequence, every setting, runs, failed, and mean/std of each figure (std
    blank where one run has none: a 0 would read as an exact figure)."""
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
            row += ["" if m is None else f"{m:.6g}",
                    "" if s is None or not math.isfinite(s) else f"{s:.6g}"]
        w.writerow(row)
    return buf.getvalue()


_LATEX = str.maketrans({
    "\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_",
    "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}",
    "±": r"$\pm$", "×": r"$\times$", "≥": r"$\geq$", "≤": r"$\leq$", "·": r"$\cdot$",
    "–": "--", "—": "---", "<": r"$<$", ">": r"$>$",
})


def latex_text(text: str) -> str:
    """``text`` escaped for LaTeX: the ten special characters and the tables' unicode signs."""
    return text.translate(_LATEX)


def latex_rows(rows: Sequence[Sequence[str]]) -> list[str]:
    """Table rows as LaTeX body lines (cells already carry their LaTeX marks)."""
    return [" & ".join(r).replace("±", r"$\pm$").replace("–", "--") + r" \\" for r in rows]


def latex_footnote(lines: Sequence[str]) -> str:
    """The footnote lines, escaped, as one small paragraph under the tabular."""
    return r"\par\smallskip{\footnotesize " + r"\par ".join(latex_text(ln) for ln in lines) + "}"


def render_latex(cells: Sequence[CellSummary], caption: str = "", label: str = "",
                 columns: Sequence[Column] = COLUMNS) -> str:
    """A ``booktabs`` table, Welch-separated best values in bold, the footnote below;
    ``caption`` is plain text (escaped here)."""
    headers = (*LEAD_HEADERS, *(c.header for c in columns))
    ranks = rank_columns(cells, columns)
    body = latex_rows(marked_rows(cells, (r"\textbf{", "}"), columns, ranks))
    lines = [r"\begin{table}[t]", r"\centering"]
    if caption:
        lines.append(rf"\caption{{{latex_text(caption)}}}")
    if label:
        lines.append(rf"\label{{{label}}}")
    lines += [r"\begin{tabular}{" + "r" * len(headers) + "}", r"\toprule",
              " & ".join(latex_text(h) for h in headers) + r" \\", r"\midrule", *body,
              r"\bottomrule", r"\end{tabular}", latex_footnote(footnote_lines(cells, columns,
                                                                               ranks)),
              r"\end{table}"]
    return "\n".join(lines) + "\n"


def rich_table(cells: Sequence[CellSummary], title: str = "",
               columns: Sequence[Column] = COLUMNS) -> Any:
    """A ``rich.table.Table`` for the terminal, Welch-separated best values highlighted and
    the footnote as its caption."""
    from rich.markup import escape
    from rich.table import Table

    ranks = rank_columns(cells, columns)
    notes = footnote_lines(cells, columns, ranks)
    table = Table(title=title or None, caption=escape("\n".join(notes)), caption_justify="left")
    for h in (*LEAD_HEADERS, *(c.header for c in columns)):
        table.add_column(h, justify="right")
    for r in marked_rows(cells, ("[bold green]", "[/bold green]"), columns, ranks):
        table.add_row(*r)
    return table
