"""The workbench's main job end to end on the built-in synthetic world (``vslam demo``).

Reduced sweep (the paper's 12 cells, one repetition, a short lemniscate segment of the rough
work site, ``preset=rough-site``; the old flat world is ``preset=default``) → the best
cell's settings drive the SLAM inside the closed loop (both terrains, the paper's three
configurations) → the actuation comparison → the HTML report. No download needed. Each stage
writes under ``DemoParams.out`` what the matching ``vslam`` subcommand writes."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from control_loop.report import ClosedLoopReport
from reports.demo_defaults import DEMO_SEQUENCE, QUICK_GRID
from reports.html import Report, build_report
from tuning.sweep import SweepResult
from vslam.errors import SettingsError

__all__ = ["DEMO_SEQUENCE", "QUICK_GRID", "DemoParams", "DemoResult", "run_demo"]

log = logging.getLogger(__name__)



@dataclass(frozen=True)
class DemoParams:
    """What the demo runs: the sweep's sequence and concurrent runs, the closed loop's laps
    and pose source; ``quick`` shrinks everything (4 cells, 60 frames, ≤ 0.05 laps, a 10 s
    actuation run). ``grid`` (a grid YAML file), ``max_frames``, ``actuation_s``,
    ``terrains`` and ``configs`` shrink it further (None: the paper's / quick's)."""

    out: Path = Path("demo_out")
    sequence: str = DEMO_SEQUENCE
    workers: int = 2
    laps: float = 0.12
    pose_source: str = "slam"
    quick: bool = False
    grid: str | None = None
    max_frames: int | None = None
    actuation_s: float | None = None
    terrains: tuple[str, ...] = ("asphalt", "soft-soil")
    configs: tuple[str, ...] = ("no-nmpc", "sdnn", "full")
    table_style: str = "default"  # the sweep tables' style: default or paper (Tables I/II)

    @property
    def closed_loop_laps(self) -> float:
        """The closed loop's laps (``quick`` caps them at 0.05)."""
        return min(self.laps, 0.05) if self.quick else self.laps


@dataclass(frozen=True)
class DemoResult:
    """What the demo wrote: the sweep, the best cell's settings, the closed-loop report, the
    actuation comparison and its JSON, the HTML report, and each stage's wall time (s)."""

    sweep: SweepResult
    best_settings: dict[str, Any]
    closed_loop: ClosedLoopReport
    actuation: Any  # control_loop.actuation.ActuationReport
    actuation_json: Path
    report: Report
    stage_s: dict[str, float] = field(default_factory=dict)


def _sweep(params: DemoParams) -> SweepResult:
    """Stage 1: the grid (paper or quick) on the synthetic sequence, tables and Pareto plot."""
    from reports.plots import pareto_plot
    from tuning.grid import load_grid
    from tuning.runner import LocalExecutor, local_workers
    from tuning.sweep import SweepConfig, run_sweep

    grid = params.grid or "paper"
    if params.quick and params.grid is None:
        params.out.mkdir(parents=True, exist_ok=True)
        path = params.out / "quick_grid.yaml"
        path.write_text(QUICK_GRID)
        grid = str(path)
    out = params.out / "sweep"
    # the demo's runs are short: the workers share the cores (one CPU each)
    workers = local_workers(cpus_per_run=1, workers=params.workers)
    spec = load_grid(grid)
    frames = params.max_frames if params.max_frames is not None else (
        60 if params.quick else None)
    cfg = SweepConfig((params.sequence,), spec, 1, out / "results.sqlite", out, frames,
                      table_style=params.table_style)
    result = run_sweep(cfg, LocalExecutor(workers=workers))
    pareto_plot(result.cells, out / "pareto.png")
    return result


def _actuation(params: DemoParams) -> tuple[Any, Path]:
    """Stage 2: Table III (the four actuation controllers), written to ``actuation.json``."""
    from control_loop.actuation import ActuationSettings, report_to_json, run_actuation
    from control_loop.rsdnn import RsdnnGains
    from vslam.fileio import write_json_atomic

    seconds = params.actuation_s if params.actuation_s is not None else (
        10.0 if params.quick else None)
    settings = ActuationSettings() if seconds is None else ActuationSettings(duration=seconds)
    report = run_actuation(settings, rsdnn_gains=RsdnnGains(ki=0.0))
    path = params.out / "actuation.json"
    write_json_atomic(path, report_to_json(report))
    return report, path


def _closed_loop(params: DemoParams, best: dict[str, Any]) -> ClosedLoopReport:
    """Stage 3: every terrain × config with the best cell's SLAM (or the INS / truth)."""
    from control_loop.batch import ClosedLoopParams, run_closed_loop_set
    from vslam.slam.settings import Settings, apply_overrides

    slam = None
    if params.pose_source == "slam":
        slam = apply_overrides(Settings(), [f"{k}={v}" for k, v in best.items()])
    report = run_closed_loop_set(ClosedLoopParams.build(
        terrains=params.terrains, configs=params.configs, pose_source=params.pose_source,
        laps=params.closed_loop_laps, slam_settings=slam))
    report.save(params.out / "closed_loop")
    return report


def run_demo(params: DemoParams, on_stage: Callable[[str], None] | None = None) -> DemoResult:
    """Run the four stages in order, each writing under ``params.out`` (``on_stage`` is told
    each stage's title as it starts)."""
    from tuning.ranking import best_settings

    if params.pose_source not in ("slam", "ins", "truth"):
        raise SettingsError(f"--pose-source: expected slam, ins or truth, got "
                            f"{params.pose_source!r}")
    params.out.mkdir(parents=True, exist_ok=True)
    times: dict[str, float] = {}

    def stage(title: str, fn: Callable[[], Any]) -> Any:
        if on_stage is not None:
            on_stage(title)
        start = time.perf_counter()
        value = fn()
        times[title] = time.perf_counter() - start
        log.info("demo %s: %.0f s", title, times[title])
        return value

    sweep = stage("1/4 sweep (SLAM grid on synthetic data)", lambda: _sweep(params))
    best = best_settings(sweep.cells, source=str(params.out / "sweep" / "summary.json"))
    log.info("demo: best cell (lowest APE odometry): %s", best)
    act, act_path = stage("2/4 actuation comparison (Table III)", lambda: _actuation(params))
    closed = stage(f"3/4 closed loop ({params.pose_source} poses, {params.closed_loop_laps} "
                   "laps)", lambda: _closed_loop(params, best))
    report = stage("4/4 report", lambda: build_report([params.out], params.out / "report"))
    return DemoResult(sweep, best, closed, act, act_path, report, times)
