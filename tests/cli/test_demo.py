"""``vslam demo`` (``vslam.cli.demo``) through the CLI entry, without running the pipeline: the
parser's defaults are the library's (``reports.demo.DemoParams``), every flag reaches the
pipeline's parameters, the results it returns are printed (sweep tables in the chosen style,
Table III, the closed-loop table, the verdicts, where the report is), and bad choices or a
failing stage end in one error line. ``reports.demo.run_demo`` is replaced by a stand-in
returning hand-made results (the real pipeline is tests/reports/test_demo.py, marked slow)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import reports.demo as demo
from control_loop.actuation import ActuationReport, ControllerResult
from control_loop.report import ClosedLoopReport
from control_loop.scenarios import ScenarioResult
from reports.demo import DemoParams
from tuning.grid import settings_hash
from tuning.store import RunKey, RunRow
from tuning.sweep import SweepResult
from tuning.tables import summarize
from vslam.cli.main import build_parser, main
from vslam.errors import SweepError

SEQ = "synthetic:lemniscate?laps=0.02"


@dataclass
class FakeReport:
    """The HTML report's fields the command prints."""

    index: Path
    verdicts: list[str] = field(default_factory=list)


@dataclass
class FakeResult:
    """What run_demo returns, reduced to what the command reads."""

    sweep: SweepResult
    best_settings: dict[str, Any]
    closed_loop: ClosedLoopReport
    actuation: ActuationReport
    report: FakeReport
    stage_s: dict[str, float]


def _result(tmp: Path) -> FakeResult:
    """Two sweep cells, two actuation rows over two conditions, one closed-loop run."""
    rows = []
    for nf, ape in ((1000, 0.031), (2000, 0.024)):
        s = {"ORBextractor.nFeatures": nf, "ORBextractor.iniThFAST": 20, "Stereo.ThDepth": 40}
        m = {"ape_kf_rmse": ape, "ape_odom_rmse": ape, "rpe_odom_rmse": 0.001,
             "cpu_percent": 12.0, "mem_percent": 1.0, "fps": 20.0, "loops_closed": 0}
        rows.append(RunRow(RunKey(settings_hash(s), SEQ, 0), s, 0, "ok", None, m, 1.0, None))
    cells = summarize(rows)
    act_rows = (ControllerResult("rsdnn", 3.0, 0.025, 4.55, 0.008),
                ControllerResult("model-free-rac", 3.5, 0.08, 6.0, 0.05))
    actuation = ActuationReport(act_rows, {"nominal": act_rows, "hot-oil": act_rows})
    t = np.linspace(0, 2, 20)
    run = ScenarioResult("asphalt", "no-nmpc", False, "barrier", 0.41, 0.1, -0.01, 1.0, 0.01,
                         None, None, t=t, E=t / 5, state=t * 0, pose=np.zeros((20, 3)),
                         ref=np.zeros((20, 3)), wheel_ref=np.zeros((20, 2)),
                         wheel_meas=np.zeros((20, 2)))
    closed = ClosedLoopReport.from_results([run], pose_source="truth", solver="rti",
                                           horizon_s=4.0, nmpc_period_ms=1.0, laps=0.05,
                                           rsdnn_ki=1000.0)
    report = FakeReport(tmp / "rep" / "index.html",
                        ["best: nFeatures 2000 [bold]not markup[/bold]", "closed loop: 1 run"])
    return FakeResult(SweepResult(2, 0, 0, cells, []), {"ORBextractor.nFeatures": 2000},
                      closed, actuation, report, {"1/4 sweep": 12.4, "2/4 closed loop": 3.0})


class FakeDemo:
    """Stands in for run_demo: records the parameters, announces the stages, returns a
    FakeResult (or raises ``error``)."""

    def __init__(self, tmp: Path, error: Exception | None = None) -> None:
        self.params: list[DemoParams] = []
        self.tmp = tmp
        self.error = error

    def __call__(self, params: DemoParams, on_stage: Any = None) -> FakeResult:
        self.params.append(params)
        if on_stage is not None:
            on_stage("1/4 sweep")
            on_stage("2/4 closed loop")
        if self.error is not None:
            raise self.error
        return _result(self.tmp)


@pytest.fixture
def fake(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> FakeDemo:
    """run_demo replaced where the command imports it from."""
    f = FakeDemo(tmp_path)
    monkeypatch.setattr(demo, "run_demo", f)
    return f


def test_parser_defaults_are_the_librarys() -> None:
    """``vslam demo`` with no flags asks for exactly DemoParams()'s defaults."""
    args = build_parser().parse_args(["demo"])
    want = DemoParams()
    assert (args.out, args.sequence, args.workers, args.laps, args.pose_source, args.quick,
            args.table_style) == (want.out, want.sequence, want.workers, want.laps,
                                  want.pose_source, want.quick, want.table_style)


def test_flags_reach_the_pipeline(fake: FakeDemo, tmp_path: Path) -> None:
    """Every flag lands in its DemoParams field; the rest keep the library's defaults."""
    out = tmp_path / "d"
    assert main(["demo", "--out", str(out), "--sequence", SEQ, "--workers", "3", "--laps",
                 "0.2", "--pose-source", "truth", "--quick", "--table-style", "paper"]) == 0
    (p,) = fake.params
    assert (p.out, p.sequence, p.workers, p.laps, p.pose_source, p.quick, p.table_style) == (
        out, SEQ, 3, 0.2, "truth", True, "paper")
    assert (p.grid, p.max_frames, p.terrains) == (None, None, DemoParams().terrains)
    assert p.closed_loop_laps == 0.05  # --quick caps the closed loop's laps (min(0.2, 0.05))


def test_results_are_printed(fake: FakeDemo, tmp_path: Path,
                             capsys: pytest.CaptureFixture[str]) -> None:
    """stdout: the sweep table titled by sequence and ThDepth, Table III over the two
    conditions, the closed-loop table, each verdict verbatim (brackets are not rich markup),
    and last the report's absolute path; stderr: the stages, their times and the best cell."""
    assert main(["demo", "--out", str(tmp_path / "d")]) == 0
    cap = capsys.readouterr()
    out = cap.out
    assert f"{SEQ} — ThDepth 40" in out
    assert "Table III (mean over 2 conditions)" in out and "model-free-rac" in out
    assert "Closed loop on the lemniscate" in out and "stopped: barrier" in out
    assert "best: nFeatures 2000 [bold]not markup[/bold]" in out
    assert out.rstrip("\n").splitlines()[-1] == f"report: {(tmp_path / 'rep' / 'index.html')}"
    assert out.index("ThDepth 40") < out.index("Table III") < out.index("Closed loop") < \
        out.index("best: nFeatures")
    err = cap.err
    assert "1/4 sweep" in err and "2/4 closed loop" in err
    assert "1/4 sweep: 12 s" in err and "2/4 closed loop: 3 s" in err  # rounded to 1 s
    assert "best cell (lowest APE odometry): {'ORBextractor.nFeatures': 2000}" in err


def test_table_style_picks_the_columns(fake: FakeDemo, tmp_path: Path,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    """default prints the workbench columns (fps, Loops); paper only the paper's Tables I/II
    columns (APE KF/Odom., RPE, CPU, Mem), so fps and Loops are gone."""
    assert main(["demo", "--out", str(tmp_path / "a")]) == 0
    default = capsys.readouterr().out
    assert main(["demo", "--out", str(tmp_path / "b"), "--table-style", "paper"]) == 0
    paper = capsys.readouterr().out
    sweep_default = default[:default.index("Table III")]
    sweep_paper = paper[:paper.index("Table III")]
    assert "fps" in sweep_default and "Loops" in sweep_default
    assert "fps" not in sweep_paper and "Loops" not in sweep_paper
    assert "APE KF" in sweep_paper and "CPU" in sweep_paper


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--pose-source", "gps"], "argument --pose-source: invalid choice: 'gps'"),
        (["--table-style", "fancy"], "argument --table-style: invalid choice: 'fancy'"),
        (["--workers", "two"], "argument --workers: invalid int value: 'two'"),
    ],
)
def test_bad_choices_are_one_line(fake: FakeDemo, capsys: pytest.CaptureFixture[str],
                                  args: list[str], needle: str) -> None:
    """Invalid choices and values: exit 2, one ``vslam: error:`` line, the pipeline not run."""
    with pytest.raises(SystemExit) as stop:
        main(["demo", *args])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith(f"vslam: error: {needle}") and err.count("\n") == 1
    assert fake.params == []


def test_a_failing_stage_is_one_error_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    """A workbench error inside the pipeline: exit 2 with its message, nothing on stdout."""
    f = FakeDemo(tmp_path, SweepError("sweep: every run failed"))
    monkeypatch.setattr(demo, "run_demo", f)
    assert main(["demo", "--out", str(tmp_path / "d")]) == 2
    cap = capsys.readouterr()
    assert cap.err.splitlines()[-1] == "vslam: error: sweep: every run failed"
    assert cap.out == ""
