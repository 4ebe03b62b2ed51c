"""``vslam report`` (``vslam.cli.report``) through the CLI entry: what it hands the report builder
(folders in order, --out, --title, --plane, and their defaults), what it prints (verdicts and the
report's path on stdout, missing and skipped items on stderr), and a real run on a folder holding
no results. (Report contents are tested in tests/reports/test_html.py and test_summary.py.)"""

from __future__ import annotations

import html
from pathlib import Path
from typing import Any

import pytest

import reports.html as report_html
from reports.html import Report
from vslam.cli.main import build_parser, main


class FakeBuild:
    """Stands in for build_report: records its arguments, returns a fixed Report."""

    def __init__(self, tmp: Path) -> None:
        self.calls: list[tuple[Any, ...]] = []
        self.report = Report(tmp / "out" / "index.html",
                             [tmp / "out" / "figures" / f"f{i}.png" for i in range(3)],
                             ["actuation comparison (actuation.json)", "closed-loop results"],
                             ["Trajectories (run1): too short"],
                             ["best: nFeatures 2000", "closed loop asphalt / full: completed"])

    def __call__(self, dirs: Any, out: Path, title: str, plane: str = "auto") -> Report:
        self.calls.append((list(dirs), out, title, plane))
        return self.report


@pytest.fixture
def fake(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> FakeBuild:
    """build_report replaced where the command imports it from."""
    f = FakeBuild(tmp_path)
    monkeypatch.setattr(report_html, "build_report", f)
    return f


def test_defaults() -> None:
    """``--out report``, the workbench title and the automatic plane unless given."""
    args = build_parser().parse_args(["report", "a", "b"])
    assert (args.dirs, args.out, args.title, args.plane) == (
        [Path("a"), Path("b")], Path("report"), "vslam-workbench report", "auto")


def test_arguments_reach_the_builder(fake: FakeBuild, tmp_path: Path) -> None:
    """Every folder in the given order, --out, --title and --plane as typed."""
    a, b = tmp_path / "sweep", tmp_path / "closed"
    assert main(["report", str(a), str(b), "--out", str(tmp_path / "r"), "--title",
                 "Site 3 — week 12", "--plane", "xz"]) == 0
    assert fake.calls == [([a, b], tmp_path / "r", "Site 3 — week 12", "xz")]


def test_output_streams(fake: FakeBuild, tmp_path: Path,
                        capsys: pytest.CaptureFixture[str]) -> None:
    """stdout: the verdicts, then ``report: ABSOLUTE_INDEX (N figures)``; stderr: one
    ``missing:`` line per missing item and one ``skipped:`` line per skipped figure."""
    assert main(["report", str(tmp_path)]) == 0
    cap = capsys.readouterr()
    assert cap.out.splitlines() == [
        "best: nFeatures 2000", "closed loop asphalt / full: completed",
        f"report: {(tmp_path / 'out' / 'index.html').resolve()} (3 figures)"]
    assert cap.err.splitlines() == [
        "missing: actuation comparison (actuation.json)", "missing: closed-loop results",
        "skipped: Trajectories (run1): too short"]


def test_a_folder_without_results_still_gets_a_page(tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    """An empty folder (the real builder): exit 0, an index.html carrying the --title, no
    figures, and the missing closed-loop and actuation results listed on stderr."""
    empty = tmp_path / "nothing_yet"
    empty.mkdir()
    out = tmp_path / "rep"
    assert main(["report", str(empty), "--out", str(out), "--title", "Empty <run>"]) == 0
    cap = capsys.readouterr()
    assert cap.out.splitlines()[-1] == f"report: {(out / 'index.html').resolve()} (0 figures)"
    assert "missing: closed-loop results (closed_loop.json)" in cap.err.splitlines()
    assert "missing: actuation comparison (actuation.json)" in cap.err.splitlines()
    page = (out / "index.html").read_text()
    assert f"<title>{html.escape('Empty <run>')}</title>" in page
    assert list((out / "figures").glob("*.png")) == []


def test_no_folder_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    """``vslam report`` without a folder: argparse's one-line error, exit 2."""
    with pytest.raises(SystemExit) as stop:
        main(["report"])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("vslam: error: the following arguments are required: DIR")
    assert err.count("\n") == 1
