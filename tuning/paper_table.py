r"""``--table-style paper``: the paper's Tables I/II exactly (its LaTeX source's layout).

Seven columns (nFeat ×1000, FAST ini, APE KF, APE Odom., RPE Odom., CPU %, Mem %), rows
ordered by FAST threshold then nFeat, one decimal for the APE/RPE columns and two for CPU/Mem,
the paper's ``\shortstack`` header and ``\textcolor{darkergreen}`` best marks (a mark only
where Welch's test separates the cell, see :mod:`tuning.tables`), caption escaped, one label
per (sequence, depth cutoff). The figures are the runs' reference figures (on synthetic data:
against the INS, as the paper scored ORB-SLAM3 against its INS-RTK).
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

from tuning.tables import (
    COLUMNS,
    CellSummary,
    Column,
    column,
    footnote_lines,
    latex_footnote,
    latex_rows,
    latex_text,
    marked_rows,
    rank_columns,
    render_latex,
    render_markdown,
    rich_table,
)
from vslam.errors import SettingsError

__all__ = [
    "PAPER_COLUMNS",
    "PAPER_HEADER_LATEX",
    "TABLE_STYLES",
    "check_style",
    "paper_caption",
    "paper_label",
    "paper_order",
    "render_paper_latex",
    "style_latex",
    "style_markdown",
    "style_rich",
]

#: The table styles ``vslam sweep --table-style`` writes.
TABLE_STYLES = ("default", "paper")

#: The paper's figure columns: APE/RPE with one decimal, CPU and Mem with two.
PAPER_COLUMNS: tuple[Column, ...] = (
    column("ape_kf_mm"), column("ape_odom_mm"), column("rpe_odom_mm"),
    replace(column("cpu_percent"), digits=2), replace(column("mem_percent"), digits=2),
)

#: The paper's header row, as its LaTeX source writes it (two source lines).
PAPER_HEADER_LATEX = (
    r"\shortstack{nFeat\\x1000} & \shortstack{FAST\\ini} & \shortstack{APE KF\\(mm)}" "\n"
    r"& \shortstack{APE Odom.\\(mm)} & \shortstack{RPE Odom.\\(mm)} & \shortstack{CPU\\(\%)}"
    r" & \shortstack{Mem\\(\%)} \\"
)

_MARK = (r"\textcolor{darkergreen}{", "}")


def check_style(style: str) -> str:
    """``style`` when it is one of :data:`TABLE_STYLES`, else a SettingsError naming them."""
    if style not in TABLE_STYLES:
        raise SettingsError(f"--table-style: expected one of {', '.join(TABLE_STYLES)}, "
                            f"got {style!r}")
    return style


def _setting(c: CellSummary, key: str) -> float:
    """A numeric setting of a cell for ordering (cells without it sort first)."""
    try:
        return float(c.settings.get(key, -1.0))
    except (TypeError, ValueError):
        return -1.0


def paper_order(cells: Sequence[CellSummary]) -> list[CellSummary]:
    """The paper's row order: by FAST threshold (iniThFAST), then nFeatures."""
    return sorted(cells, key=lambda c: (_setting(c, "ORBextractor.iniThFAST"),
                                        _setting(c, "ORBextractor.nFeatures"),
                                        str(sorted(c.settings.items()))))


def paper_caption(sequence: str, depth: str) -> str:
    """The paper's caption sentence plus the sequence (plain text; escaped when written)."""
    return f"Parameters for ORB-SLAM3 with setup depth {depth}. Sequence: {sequence}."


def paper_label(sequence: str, depth: str) -> str:
    """One label per (sequence, depth cutoff), stable across reruns, LaTeX-safe."""
    digest = hashlib.sha1(sequence.encode()).hexdigest()[:8]
    return f"tab:orbslam3-depth{re.sub(r'[^A-Za-z0-9]+', '-', depth)}-{digest}"


def render_paper_latex(cells: Sequence[CellSummary], sequence: str, depth: str) -> str:
    """One of the paper's Tables I/II for the cells of one (sequence, depth cutoff)."""
    ordered = paper_order(cells)
    ranks = rank_columns(ordered, PAPER_COLUMNS)
    body = latex_rows(marked_rows(ordered, _MARK, PAPER_COLUMNS, ranks))
    lines = [r"% --table-style paper: needs booktabs and xcolor with",
             r"% \definecolor{darkergreen}{rgb}{0.0, 0.5, 0.0}",
             r"\begingroup", r"\setlength{\tabcolsep}{3pt}", r"\renewcommand{\arraystretch}{0.9}",
             r"\begin{table}[h]", r"\centering",
             rf"\caption{{{latex_text(paper_caption(sequence, depth))}}}", r"\footnotesize",
             r"\begin{tabular}{@{}" + "c" * (2 + len(PAPER_COLUMNS)) + "@{}}", r"\toprule",
             PAPER_HEADER_LATEX, r"\midrule", *body, r"\bottomrule", r"\end{tabular}",
             rf"\label{{{paper_label(sequence, depth)}}}",
             latex_footnote(footnote_lines(ordered, PAPER_COLUMNS, ranks)),
             r"\end{table}", r"\endgroup"]
    return "\n".join(lines) + "\n"


def style_latex(style: str, cells: Sequence[CellSummary], sequence: str, depth: str,
                index: int) -> str:
    """The LaTeX file of table ``index`` (one sequence and depth cutoff) in ``style``."""
    if check_style(style) == "paper":
        return render_paper_latex(cells, sequence, depth)
    return render_latex(cells, caption=f"{sequence} — ThDepth {depth}", label=f"tab:sweep{index}")


def style_markdown(style: str, cells: Sequence[CellSummary], title: str) -> str:
    """One Markdown table in ``style`` (paper: its seven columns and row order)."""
    if check_style(style) == "paper":
        return render_markdown(paper_order(cells), title, PAPER_COLUMNS)
    return render_markdown(cells, title, COLUMNS)


def style_rich(style: str, cells: Sequence[CellSummary], title: str) -> Any:
    """One terminal table in ``style``."""
    if check_style(style) == "paper":
        return rich_table(paper_order(cells), title, PAPER_COLUMNS)
    return rich_table(cells, title, COLUMNS)
