"""Tables that can rank: a best mark only where Welch's one-sided t-test (p computed here by
scipy on the raw samples) separates the cell from the runner-up, ties listed, n shown where the
repetitions differ, APE against the INS and against exact truth side by side, captions escaped."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from tuning.grid import settings_hash
from tuning.store import RunKey, RunRow
from tuning.sweep import write_tables
from tuning.tables import (
    cells_from_summary,
    footnote_lines,
    latex_text,
    render_latex,
    render_markdown,
    summarize,
    summary_json,
)

SEQ = "synthetic:lemniscate?preset=rough-site&laps=2"


def _rows(nf: int, apes_mm: list[float], *, fast: int = 20, truth: bool = False) -> list[RunRow]:
    """One cell's repetitions: APE KF per run as given (mm), the rest derived from it."""
    s = {"ORBextractor.nFeatures": nf, "ORBextractor.iniThFAST": fast, "Stereo.ThDepth": 40}
    out = []
    for rep, a in enumerate(apes_mm):
        m: dict[str, object] = {"ape_kf_rmse": a / 1000, "ape_odom_rmse": a / 1000,
                                "rpe_odom_rmse": 0.1, "cpu_percent": 12.0,
                                "mem_percent": 3.0, "fps": 20.0, "loops_closed": 1,
                                "reference": "ins" if truth else "truth"}
        if truth:  # as run.json has them when an INS is the reference
            m |= {"ape_kf_rmse_truth": a / 4000, "ape_odom_rmse_truth": a / 3000,
                  "rpe_odom_rmse_truth": 0.05}
        out.append(RunRow(RunKey(settings_hash(s), SEQ, rep), s, rep, "ok", None, m, 1.0, None))
    return out


def _bold_cells(md: str) -> list[str]:
    return re.findall(r"\*\*([^*]+)\*\*", md.split("\n\n")[0])


def test_clearly_separated_cell_is_marked_best_with_scipys_p() -> None:
    a, b = [500.0, 502.0, 498.0], [560.0, 555.0, 565.0]
    cells = summarize(_rows(2000, a) + _rows(1000, b))
    p = stats.ttest_ind(a, b, equal_var=False, alternative="less").pvalue
    assert p < 0.05
    md = render_markdown(cells)
    assert f"{np.mean(a):.1f} ± {np.std(a, ddof=1):.1f}" in _bold_cells(md)
    assert f"- APE KF (mm): best: nFeat 2000 (Welch p = {p:.3g} < 0.05 against nFeat 1000)" in md
    assert "(n=" not in md  # three repetitions everywhere


def test_overlapping_cells_are_a_tie_listing_both() -> None:
    a, b = [500.0, 540.0, 580.0], [510.0, 550.0, 590.0]
    cells = summarize(_rows(2000, a) + _rows(1000, b))
    p = stats.ttest_ind(a, b, equal_var=False, alternative="less").pvalue
    assert p >= 0.05
    md = render_markdown(cells)
    assert not any(t.startswith(f"{np.mean(a):.1f}") for t in _bold_cells(md))
    assert (f"- APE KF (mm): tie (nFeat 2000 vs nFeat 1000: Welch p = {p:.3g} ≥ 0.05); "
            "tied: nFeat 2000, nFeat 1000") in md


def test_a_third_cell_beaten_beyond_the_spread_is_not_in_the_tie() -> None:
    a, b, c = [500.0, 540.0, 580.0], [510.0, 550.0, 590.0], [900.0, 905.0, 910.0]
    assert stats.ttest_ind(a, c, equal_var=False, alternative="less").pvalue < 0.05
    cells = summarize(_rows(2000, a) + _rows(1000, b) + _rows(3000, c))
    line = next(ln for ln in footnote_lines(cells) if ln.startswith("APE KF (mm)"))
    assert line.endswith("tied: nFeat 2000, nFeat 1000")


def test_single_runs_show_the_value_alone_and_say_no_test_is_possible() -> None:
    cells = summarize(_rows(2000, [500.0]) + _rows(1000, [900.0]))
    md = render_markdown(cells)
    table = md.split("\n\n")[0]
    assert "±" not in table and "**" not in table and "(n=" not in table
    assert "| 500.0 |" in table and "| 900.0 |" in table
    assert ("- APE KF (mm): tie — no test possible (1 repetition: no spread), no best marked; "
            "tied: nFeat 2000, nFeat 1000") in md


def test_n_is_shown_where_repetitions_differ() -> None:
    cells = summarize(_rows(2000, [500.0, 502.0, 498.0]) + _rows(1000, [900.0, 910.0]))
    table = render_markdown(cells).split("\n\n")[0]
    assert "500.0 ± 2.0 (n=3)" in table and "905.0 ± 7.1 (n=2)" in table


def test_synthetic_runs_give_both_ins_and_truth_columns_and_keep_them_in_summary() -> None:
    cells = summarize(_rows(2000, [400.0, 404.0]) + _rows(1000, [800.0, 804.0]))
    assert all(np.isnan(c.get("ape_odom_truth_mm")) for c in cells)  # truth-scored runs
    cells = summarize(_rows(2000, [400.0, 404.0], truth=True)
                      + _rows(1000, [800.0, 804.0], truth=True))
    c = next(c for c in cells if c.settings["ORBextractor.nFeatures"] == 2000)
    assert c.get("ape_odom_mm") == pytest.approx(402.0)  # against the INS
    assert c.get("ape_odom_truth_mm") == pytest.approx(402.0 / 3)  # against exact truth
    assert c.get("ape_kf_truth_mm") == pytest.approx(402.0 / 4)
    assert c.reference == "ins" and c.count("ape_odom_truth_mm") == 2
    md = render_markdown(cells).replace("**", "")
    header = md.splitlines()[0]
    assert "APE Odom. (mm)" in header and "APE Odom. truth (mm)" in header
    assert "| 402.0 ± 2.8 |" in md and "| 134.00 ± 0.94 |" in md
    assert "- APE/RPE against the INS (as the paper); 'truth' columns against exact " in md
    back = cells_from_summary(json.loads(json.dumps(summary_json(cells))))
    assert [(b.n, b.reference, b.mean) for b in back] == [(c.n, c.reference, c.mean)
                                                          for c in cells]


def test_latex_captions_and_footnotes_are_escaped(tmp_path: Path) -> None:
    raw = r"a&b %c $d #e _f {g} ~h ^i \j"
    assert latex_text(raw) == (r"a\&b \%c \$d \#e \_f \{g\} \textasciitilde{}h "
                               r"\textasciicircum{}i \textbackslash{}j")
    cells = summarize(_rows(2000, [500.0]) + _rows(1000, [900.0]))
    tex = render_latex(cells, caption=raw, label="tab:x")
    assert rf"\caption{{{latex_text(raw)}}}" in tex
    files = write_tables(cells, tmp_path)
    tex = next(f for f in files if f.suffix == ".tex").read_text()
    caption = next(ln for ln in tex.splitlines() if ln.startswith(r"\caption"))
    assert r"rough-site\&laps=2" in caption and "---" in caption  # the em dash of the title
    assert re.search(r"(?<!\\)[&%#_]", caption) is None  # no unescaped special left
