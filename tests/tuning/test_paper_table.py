"""``tuning.paper_table`` (``--table-style paper``) without the paper's source: stored runs of
three cells go through ``tables.summarize`` into the paper layout, and every figure printed is
checked against the mean ± sample std worked out by hand from the raw runs; a best mark
appears exactly where scipy's Welch test separates the leader. Also the row order, caption,
label, style dispatch and its refusal of an unknown style. (The byte-for-byte comparison with
the paper's own Tables I/II is in ``test_tables_paper.py``, shared data only.)"""

from __future__ import annotations

import hashlib
import re

import numpy as np
import pytest
from scipy import stats

from tuning.grid import settings_hash
from tuning.paper_table import (
    PAPER_COLUMNS,
    TABLE_STYLES,
    check_style,
    paper_caption,
    paper_label,
    paper_order,
    render_paper_latex,
    style_latex,
    style_markdown,
    style_rich,
)
from tuning.store import RunKey, RunRow
from tuning.tables import CellSummary, summarize
from vslam.errors import SettingsError

SEQ = "seq_1&2"
#: Raw per-run figures of three cells (APE/RPE in mm here, stored in m below; CPU/Mem in %).
#: (nFeatures, iniThFAST) -> three repetitions of (APE KF, APE Odom., RPE Odom., CPU, Mem).
RUNS = {
    (1000, 12): [(10.0, 5.0, 2.0, 50.0, 1.5), (10.2, 6.0, 2.5, 50.1, 1.5),
                 (10.4, 7.0, 3.0, 50.2, 1.5)],
    (2000, 12): [(20.0, 5.5, 2.2, 60.0, 1.5), (20.4, 6.5, 2.7, 60.2, 1.5),
                 (20.8, 7.5, 3.2, 60.4, 1.5)],
    (1500, 20): [(30.0, 6.0, 2.1, 70.0, 1.5), (31.0, 7.0, 2.6, 70.3, 1.5),
                 (32.0, 8.0, 3.1, 70.6, 1.5)],
}
#: The rows worked out by hand from RUNS: mean ± sample std (ddof 1) of each column, one
#: decimal for APE/RPE and two for CPU/Mem, in the paper's order (FAST, then nFeat). E.g. APE
#: KF of (1000, 12): mean (10.0 + 10.2 + 10.4)/3 = 10.2, std sqrt((0.04 + 0 + 0.04)/2) = 0.2.
#: Marked: APE KF and CPU of (1000, 12) (Welch separates it, checked with scipy below).
G = r"\textcolor{darkergreen}"
EXPECTED_ROWS = [
    rf"1 & 12 & {G}{{10.2 $\pm$ 0.2}} & 6.0 $\pm$ 1.0 & 2.5 $\pm$ 0.5 & {G}{{50.10 $\pm$ 0.10}}"
    r" & 1.50 $\pm$ 0.00 \\",
    r"2 & 12 & 20.4 $\pm$ 0.4 & 6.5 $\pm$ 1.0 & 2.7 $\pm$ 0.5 & 60.20 $\pm$ 0.20"
    r" & 1.50 $\pm$ 0.00 \\",
    r"1.5 & 20 & 31.0 $\pm$ 1.0 & 7.0 $\pm$ 1.0 & 2.6 $\pm$ 0.5 & 70.30 $\pm$ 0.30"
    r" & 1.50 $\pm$ 0.00 \\",
]


def _cells(depth: int = 40) -> list[CellSummary]:
    rows = []
    for (nf, fast), reps in RUNS.items():
        s = {"ORBextractor.nFeatures": nf, "ORBextractor.iniThFAST": fast,
             "Stereo.ThDepth": depth}
        h = settings_hash(s)
        for r, (kf, odom, rpe, cpu, mem) in enumerate(reps):
            m = {"ape_kf_rmse": kf / 1000, "ape_odom_rmse": odom / 1000,
                 "rpe_odom_rmse": rpe / 1000, "cpu_percent": cpu, "mem_percent": mem}
            rows.append(RunRow(RunKey(h, SEQ, r, "v"), s, r, "ok", None, m, 1.0, None))
    return summarize(rows)


def _between(lines: list[str], first: str, last: str) -> list[str]:
    return lines[lines.index(first) + 1:lines.index(last)]


def test_marks_are_where_welch_separates_the_leader() -> None:
    """The independent check behind EXPECTED_ROWS's marks: scipy's one-sided Welch test of
    the leader against the runner-up is < 0.05 for APE KF and CPU, not for the others."""
    def p(col: int, lead: tuple[int, int], second: tuple[int, int]) -> float:
        a = [r[col] for r in RUNS[lead]]
        b = [r[col] for r in RUNS[second]]
        return float(stats.ttest_ind(a, b, equal_var=False, alternative="less").pvalue)

    best, c2, c3 = (1000, 12), (2000, 12), (1500, 20)
    assert p(0, best, c2) < 0.05 and p(3, best, c2) < 0.05  # APE KF, CPU: marked
    assert p(1, best, c2) > 0.05  # APE Odom.: 6.0 vs 6.5 ± 1.0: tie
    assert p(2, best, c3) > 0.05  # RPE Odom.: 2.5 vs 2.6 ± 0.5 (runner-up is (1500, 20))
    # Mem: every run 1.5, no spread and equal means: tie


def test_paper_latex_rows_figures_and_frame() -> None:
    """In any input order: the rows are EXPECTED_ROWS (figures from the raw runs), the
    tabular has 2 + 5 centred columns, the header has the paper's seven ``\\shortstack``
    headings in order, the caption names the sequence escaped, the label is the
    sequence's, and the footnote calls the unmarked columns ties."""
    cells = _cells()
    assert [round(c.get("ape_kf_mm"), 9) for c in paper_order(cells)] == [
        round(float(np.mean([r[0] for r in RUNS[k]])), 9)
        for k in ((1000, 12), (2000, 12), (1500, 20))]
    for order in (cells, cells[::-1]):
        tex = render_paper_latex(order, SEQ, "40")
        lines = tex.splitlines()
        assert _between(lines, r"\midrule", r"\bottomrule") == EXPECTED_ROWS
        assert r"\begin{tabular}{@{}ccccccc@{}}" in lines
        header = " ".join(_between(lines, r"\toprule", r"\midrule"))
        assert re.findall(r"\\shortstack\{([^}]*)\}", header) == [
            r"nFeat\\x1000", r"FAST\\ini", r"APE KF\\(mm)", r"APE Odom.\\(mm)",
            r"RPE Odom.\\(mm)", r"CPU\\(\%)", r"Mem\\(\%)"]
        assert (r"\caption{Parameters for ORB-SLAM3 with setup depth 40. Sequence: "
                r"seq\_1\&2.}") in lines
        assert rf"\label{{{paper_label(SEQ, '40')}}}" in lines
        (foot,) = [ln for ln in lines if ln.startswith(r"\par\smallskip")]
        for head in ("APE Odom. (mm)", "RPE Odom. (mm)", "Mem (\\%)"):
            assert f"{head}: tie" in foot
        assert "APE KF (mm): best" in foot and "CPU (\\%): best" in foot
        assert lines[-2:] == [r"\end{table}", r"\endgroup"] and tex.endswith("\n")


def test_paper_order_is_fast_threshold_then_features() -> None:
    """Rows by iniThFAST, then nFeatures; a cell without a (numeric) FAST threshold sorts
    first, where nFeatures decides between such cells."""
    def cell(**s: object) -> CellSummary:
        settings = {k.replace("_", "."): v for k, v in s.items()}
        return CellSummary(settings, "h", "s", 1, 0, {}, {}, ())

    a = cell(ORBextractor_iniThFAST=20, ORBextractor_nFeatures=1000)
    b = cell(ORBextractor_iniThFAST=12, ORBextractor_nFeatures=2000)
    c = cell(ORBextractor_iniThFAST=12, ORBextractor_nFeatures=1000)
    d = cell(ORBextractor_nFeatures=5000)
    e = cell(ORBextractor_iniThFAST="high", ORBextractor_nFeatures=500)
    assert paper_order([a, b, c, d, e]) == [e, d, c, b, a]


def test_caption_and_label() -> None:
    """The caption is the paper's sentence plus the sequence; the label is the depth (its
    non-alphanumeric runs as one dash) and the sequence's sha1 (first 8 hex), so it is
    stable, one per (sequence, depth), and LaTeX-safe."""
    assert paper_caption("kitti:/d#00", "50") == (
        "Parameters for ORB-SLAM3 with setup depth 50. Sequence: kitti:/d#00.")
    h = hashlib.sha1(b"kitti:/d#00").hexdigest()[:8]
    assert paper_label("kitti:/d#00", "50") == f"tab:orbslam3-depth50-{h}"
    assert paper_label("kitti:/d#00", "0.5 m") == f"tab:orbslam3-depth0-5-m-{h}"
    labels = {paper_label(s, d) for s in ("a", "b") for d in ("40", "50")}
    assert len(labels) == 4
    assert all(re.fullmatch(r"tab:[A-Za-z0-9-]+", x) for x in labels)


def test_styles_dispatch_and_an_unknown_style_is_refused() -> None:
    """``paper`` gives the paper layout (its LaTeX, 7 columns with 2-decimal CPU/Mem in
    Markdown and the terminal); ``default`` gives every column with the default digits and
    its own caption and label; anything else is a SettingsError naming the styles."""
    cells = _cells()
    assert TABLE_STYLES == ("default", "paper")
    assert check_style("paper") == "paper" and check_style("default") == "default"
    with pytest.raises(SettingsError, match=r"--table-style: expected one of default, "
                                            r"paper, got 'fancy'"):
        check_style("fancy")
    for fn in (lambda: style_latex("fancy", cells, SEQ, "40", 0),
               lambda: style_markdown("fancy", cells, "t"),
               lambda: style_rich("fancy", cells, "t")):
        with pytest.raises(SettingsError):
            fn()

    assert style_latex("paper", cells, SEQ, "40", 3) == render_paper_latex(cells, SEQ, "40")
    default = style_latex("default", cells, SEQ, "40", 3).splitlines()
    assert r"\caption{seq\_1\&2 --- ThDepth 40}" in default and r"\label{tab:sweep3}" in default

    md = style_markdown("paper", cells[::-1], "T").splitlines()
    assert md[:2] == ["### T", ""]
    assert md[2] == ("| nFeat ×1000 | FAST ini | APE KF (mm) | APE Odom. (mm) | RPE Odom. (mm) "
                     "| CPU (%) | Mem (%) |")
    assert md[4] == ("| 1 | 12 | **10.2 ± 0.2** | 6.0 ± 1.0 | 2.5 ± 0.5 | **50.10 ± 0.10** "
                     "| 1.50 ± 0.00 |")
    assert md[6].startswith("| 1.5 | 20 | 31.0 ± 1.0 |")
    md_default = style_markdown("default", cells, "T").splitlines()
    assert md_default[2].count("|") == 2 + 9 + 1  # every column
    assert "**50.1 ± 0.1**" in md_default[4]  # CPU with its default single decimal

    table = style_rich("paper", cells, "T")
    assert [c.header for c in table.columns] == [
        "nFeat ×1000", "FAST ini", *(c.header for c in PAPER_COLUMNS)]
    assert table.row_count == 3
    assert len(style_rich("default", cells, "T").columns) == 11
