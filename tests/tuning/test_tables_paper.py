"""``--table-style paper`` against the paper's own LaTeX source: its Tables I/II parsed as the
input cells, our formatter must give the same header, the same row order and the same rows
byte for byte; every difference is named here (see test_our_block_differs_from_the_paper_...)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from tuning.grid import settings_hash
from tuning.paper_table import paper_label, paper_order, render_paper_latex
from tuning.tables import CellSummary

MARK = re.compile(r"\\textcolor\{darkergreen\}\{([^}]*)\}")
KEYS = ("ape_kf_mm", "ape_odom_mm", "rpe_odom_mm", "cpu_percent", "mem_percent")


@pytest.fixture(scope="module")
def paper_tables(shared_data: Path) -> dict[str, list[str]]:
    """The paper's ORB-SLAM3 tables as source lines (``\\begingroup`` … ``\\endgroup``), by
    depth cutoff."""
    folder = shared_data.parent / "paper"
    sources = sorted(folder.glob("*.txt")) if folder.is_dir() else []
    if not sources:
        pytest.skip(f"the paper's LaTeX source not found in {folder}")
    text = sources[0].read_text()
    out = {}
    for block in re.findall(r"\\begingroup\n.*?\\endgroup", text, flags=re.S):
        m = re.search(r"\\caption\{Parameters for ORB-SLAM3 with setup depth (\d+)\.\}", block)
        if m:
            out[m.group(1)] = block.splitlines()
    assert set(out) == {"40", "50"}, "the paper's Tables I/II (depth 40 and 50)"
    return out


def _body(lines: list[str]) -> list[str]:
    return lines[lines.index(r"\midrule") + 1:lines.index(r"\bottomrule")]


def _header(lines: list[str]) -> list[str]:
    return lines[lines.index(r"\toprule") + 1:lines.index(r"\midrule")]


def _cells(rows: list[str], depth: str) -> list[CellSummary]:
    """The paper's rows as single-run cells (its values, marks dropped)."""
    cells = []
    for row in rows:
        vals = MARK.sub(r"\1", row.removesuffix(r" \\")).split(" & ")
        s = {"ORBextractor.nFeatures": int(vals[0]) * 1000,
             "ORBextractor.iniThFAST": int(vals[1]), "Stereo.ThDepth": int(depth)}
        mean = {k: float(v) for k, v in zip(KEYS, vals[2:], strict=True)}
        cells.append(CellSummary(s, settings_hash(s), "rough terrain", 1, 0, mean,
                                 dict.fromkeys(KEYS, 0.0), ()))
    return cells


@pytest.mark.shared
@pytest.mark.parametrize("depth", ["40", "50"])
def test_paper_rows_reproduced_byte_for_byte(paper_tables: dict[str, list[str]],
                                             depth: str) -> None:
    paper = paper_tables[depth]
    rows = _body(paper)
    cells = _cells(rows, depth)
    # the paper's own order is FAST threshold, then nFeat
    keys = [(c.settings["ORBextractor.iniThFAST"], c.settings["ORBextractor.nFeatures"])
            for c in cells]
    assert keys == sorted(keys) and len(set(keys)) == 6
    ours = render_paper_latex(cells[::-1], "rough terrain", depth).splitlines()  # any input order
    assert [c.settings for c in paper_order(cells[::-1])] == [c.settings for c in cells]
    assert _header(ours) == _header(paper)  # same 7 headers, same order, same source lines
    # one run per cell: no test possible, so no mark; the paper's rows without its marks
    assert _body(ours) == [MARK.sub(r"\1", r) for r in rows]
    assert any(MARK.search(r) for r in rows)  # (the paper marks some; see below)


@pytest.mark.shared
def test_our_block_differs_from_the_paper_only_where_stated(
        paper_tables: dict[str, list[str]]) -> None:
    labels = set()
    for depth, paper in paper_tables.items():
        ours = render_paper_latex(_cells(_body(paper), depth), "a_b&c", depth).splitlines()
        ours = [ln for ln in ours if not ln.startswith("%")]  # two comment lines (xcolor)
        footnote = [ln for ln in ours if ln.startswith(r"\par\smallskip")]
        assert len(footnote) == 1 and "Welch's t-test" in footnote[0]  # 1: our footnote
        assert "no test possible" in footnote[0]
        ours.remove(footnote[0])
        assert len(ours) == len(paper)
        diff = [(p, o) for p, o in zip(paper, ours, strict=True) if p != o]
        kinds = set()
        for p, o in diff:
            if p.startswith(r"\caption"):  # 2: the caption names the sequence, escaped
                assert o == (rf"\caption{{Parameters for ORB-SLAM3 with setup depth {depth}. "
                             r"Sequence: a\_b\&c.}")
                kinds.add("caption")
            elif p.startswith(r"\label"):  # 3: our own label, one per (sequence, depth)
                assert o == rf"\label{{{paper_label('a_b&c', depth)}}}"
                kinds.add("label")
            else:  # 4: the paper's best marks on single runs (we cannot test n=1)
                assert MARK.search(p) and MARK.sub(r"\1", p) == o
                kinds.add("mark")
        assert kinds == {"caption", "label", "mark"}
        labels.add(paper_label("a_b&c", depth))
    labels.add(paper_label("another", "40"))
    assert len(labels) == 3 and all(re.fullmatch(r"tab:[A-Za-z0-9:-]+", x) for x in labels)


def test_paper_style_marks_only_a_welch_separated_cell_and_prints_two_decimals() -> None:
    def cell(nf: int, fast: int, cpu: tuple[float, float]) -> CellSummary:
        s = {"ORBextractor.nFeatures": nf, "ORBextractor.iniThFAST": fast,
             "Stereo.ThDepth": 40}
        mean = dict.fromkeys(KEYS, 500.0) | {"cpu_percent": cpu[0]}
        std = dict.fromkeys(KEYS, 10.0) | {"cpu_percent": cpu[1]}
        return CellSummary(s, settings_hash(s), "seq", 3, 0, mean, std, ())

    tex = render_paper_latex([cell(2000, 20, (12.5, 0.1)), cell(1000, 12, (14.2, 0.1))],
                             "seq", "40")
    body = _body(tex.splitlines())
    assert body[0].startswith("1 & 12 & ") and body[1].startswith("2 & 20 & ")
    assert r"\textcolor{darkergreen}{12.50 $\pm$ 0.10}" in body[1]  # CPU: separated
    assert body[0].count(r"\textcolor") == 0 and body[1].count(r"\textcolor") == 1  # APE ties
    assert "14.20 $\\pm$ 0.10" in body[0]
