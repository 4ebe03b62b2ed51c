"""Aggregation (mean ± std over repetitions), best-cell marking and the three table formats."""

from __future__ import annotations

import csv
import io

import numpy as np
import pytest

from tuning.grid import settings_hash
from tuning.store import RunKey, RunRow
from tuning.tables import (
    render_csv,
    render_latex,
    render_markdown,
    summarize,
    summary_json,
    tables_by_depth,
)


def _row(nf: int, depth: int, rep: int, ape: float, status: str = "ok") -> RunRow:
    s = {"ORBextractor.nFeatures": nf, "ORBextractor.iniThFAST": 20, "Stereo.ThDepth": depth}
    m = {"ape_kf_rmse": ape, "ape_odom_rmse": 2 * ape, "rpe_odom_rmse": ape / 10,
         "cpu_percent": nf / 100, "mem_percent": 1.0, "fps": 20.0, "loops_closed": 1}
    return RunRow(RunKey(settings_hash(s), "synthetic:x", rep), s, rep, status,
                  None if status == "ok" else "boom", m if status == "ok" else {}, 1.0, None)


ROWS = [
    _row(1000, 40, 0, 0.010), _row(1000, 40, 1, 0.014),
    _row(2000, 40, 0, 0.008), _row(2000, 40, 1, 0.0, status="failed"),
    _row(1000, 50, 0, 0.020),
]


def test_mean_std_and_failed_counts() -> None:
    cells = summarize(ROWS)
    assert len(cells) == 3
    c = next(c for c in cells if c.settings["ORBextractor.nFeatures"] == 1000
             and c.settings["Stereo.ThDepth"] == 40)
    assert c.runs == 2 and c.failed == 0
    assert c.get("ape_kf_mm") == pytest.approx(12.0)
    assert c.std["ape_kf_mm"] == pytest.approx(np.std([10.0, 14.0], ddof=1))
    c2 = next(c for c in cells if c.settings["ORBextractor.nFeatures"] == 2000)
    assert c2.runs == 2 and c2.failed == 1 and c2.errors == ("boom",)
    assert c2.get("ape_kf_mm") == pytest.approx(8.0)
    payload = summary_json(cells)
    assert {"settings", "sequence", "runs", "failed", "ape_kf_mm", "ape_odom_mm", "rpe_odom_mm",
            "cpu_percent", "mem_percent", "fps", "loops_closed"} <= set(payload["cells"][0])


def test_one_table_per_depth_with_best_marked() -> None:
    tables = tables_by_depth(summarize(ROWS))
    assert set(tables) == {("synthetic:x", "40"), ("synthetic:x", "50")}
    md = render_markdown(tables[("synthetic:x", "40")])
    # 2000 features has the lowest APE KF but from one run (its second failed): no test, no
    # bold; the repetition counts differ (2 and 1), so every figure says its n
    assert "**" not in md.split("\n\n")[0]
    assert "| 12.0 ± 2.8 (n=2) |" in md and "| 8.0 (n=1) |" in md
    assert "- APE KF (mm): tie — no test possible (1 repetition: no spread)" in md
    tex = render_latex(tables[("synthetic:x", "40")], caption="c")
    assert r"\toprule" in tex and r"\textbf" not in tex and r"12.0 $\pm$ 2.8" in tex
    assert "Welch's t-test (scipy.stats.ttest\\_ind, equal\\_var=False)" in tex
    rows = list(csv.reader(io.StringIO(render_csv(summarize(ROWS)))))
    assert rows[0][:4] == ["sequence", "ORBextractor.iniThFAST", "ORBextractor.nFeatures",
                           "Stereo.ThDepth"]
    assert len(rows) == 4


def test_best_settings_is_the_lowest_mean_ape_against_truth_where_runs_have_it() -> None:
    from tuning.ranking import accuracy_key, best_settings
    from vslam.errors import SweepError

    cells = summarize(ROWS)  # no truth figures: ranked on APE odometry (2 x APE KF here)
    assert accuracy_key(cells) == "ape_odom_mm"
    assert best_settings(cells)["ORBextractor.nFeatures"] == 2000  # 16 mm vs 24 and 40 mm
    truth = [_row(1000, 40, 0, 0.010), _row(2000, 40, 0, 0.008)]
    truth[0].metrics["ape_odom_rmse_truth"] = 0.001  # worse against the INS, best on truth
    truth[1].metrics["ape_odom_rmse_truth"] = 0.005
    cells = summarize(truth)
    assert accuracy_key(cells) == "ape_odom_truth_mm"
    assert best_settings(cells)["ORBextractor.nFeatures"] == 1000
    with pytest.raises(SweepError, match=r"s\.json: no successful sweep run"):
        best_settings(summarize([_row(1000, 40, 0, 0.0, status="failed")]), source="s.json")


def test_every_format_prints_the_same_row_texts() -> None:
    from tuning.tables import HEADERS, reps_differ, row_texts

    group = tables_by_depth(summarize(ROWS))[("synthetic:x", "40")]
    md = render_markdown(group).replace("**", "")
    lines = [ln for ln in md.splitlines() if ln.startswith("| ")]
    assert lines[0] == "| " + " | ".join(HEADERS) + " |"
    show_n = reps_differ(group)
    assert "ape_kf_mm" in show_n and "ape_odom_truth_mm" not in show_n  # no cell has truth
    assert lines[1:] == ["| " + " | ".join(row_texts(c, show_n=show_n)) + " |" for c in group]
    assert row_texts(group[0])[:2] == ["1", "20"]  # nFeatures in thousands, iniThFAST
