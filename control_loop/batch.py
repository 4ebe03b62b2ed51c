"""A set of closed-loop scenarios run one after the other, as ``vslam closed-loop`` (without
``--monte-carlo``) runs them: every selected terrain × configuration with the same settings,
a fresh SLAM per run with ``pose_source="slam"``, an optional injected fault, and the result as
a :class:`~control_loop.report.ClosedLoopReport`."""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal

from control_loop.faults import FaultSpec
from control_loop.nmpc import NmpcParams
from control_loop.report import ClosedLoopReport, SlamFigures
from control_loop.rsdnn import RsdnnGains
from control_loop.safety import SafetyParams
from control_loop.scenarios import CLOSED_LOOP_GAINS, CONFIGS, TERRAINS, ScenarioResult
from control_loop.scheduler import SchedulerParams

__all__ = ["ClosedLoopParams", "run_closed_loop_set"]

log = logging.getLogger(__name__)

#: ``(terrain, config) -> tick(t, t_end)``: a progress callback for one run.
ProgressFactory = Callable[[str, str], Callable[[float, float], None]]
#: Called after each run with its result and the SLAM pose source (None without SLAM).
RunHook = Callable[[ScenarioResult, Any], None]


@dataclass(frozen=True)
class ClosedLoopParams:
    """What to run: terrains × configs with one pose source and one set of controller,
    scheduler and supervisor settings. ``slam_settings`` (a ``vslam.slam.settings.Settings``)
    is used with ``pose_source="slam"``; ``nmpc_period_ms`` is recorded as given."""

    terrains: tuple[str, ...] = TERRAINS
    configs: tuple[str, ...] = CONFIGS
    pose_source: str = "truth"
    laps: float = 1.0
    seed: int = 0
    nmpc: NmpcParams = field(default_factory=NmpcParams)
    nmpc_period_ms: float = 1.0
    solver: Literal["rti", "ipopt"] = "rti"
    scheduler: SchedulerParams = field(default_factory=SchedulerParams)
    safety: SafetyParams = field(default_factory=SafetyParams)
    gains: RsdnnGains = CLOSED_LOOP_GAINS
    fault: FaultSpec | None = None
    slam_settings: Any = None
    slam_time_scale: float = 1.0

    @classmethod
    def build(cls, *, terrains: tuple[str, ...] = TERRAINS, configs: tuple[str, ...] = CONFIGS,
              pose_source: str = "truth", laps: float = 1.0, seed: int = 0,
              nmpc_period_ms: float = 1.0, horizon_s: float = 4.0, dt_ocp: float = 0.2,
              solver: Literal["rti", "ipopt"] = "rti", predict_pose: bool = False,
              pose_timeout_s: float = 0.5, barrier_margin: float | None = None,
              gains: RsdnnGains = CLOSED_LOOP_GAINS, fault: FaultSpec | None = None,
              slam_settings: Any = None, slam_time_scale: float = 1.0) -> ClosedLoopParams:
        """From ``vslam closed-loop``'s flat options (its defaults): one NMPC period for the
        NMPC and the scheduler, ``seed`` for the scheduler too."""
        period_s = nmpc_period_ms / 1e3
        return cls(
            terrains=terrains, configs=configs, pose_source=pose_source, laps=laps, seed=seed,
            nmpc=NmpcParams(horizon_s=horizon_s, dt_ocp=dt_ocp, period_s=period_s),
            nmpc_period_ms=nmpc_period_ms, solver=solver,
            scheduler=SchedulerParams(nmpc_period_s=period_s, predict_pose=predict_pose,
                                      seed=seed),
            safety=SafetyParams(pose_timeout_s=pose_timeout_s, measurement_margin=barrier_margin),
            gains=gains, fault=fault, slam_settings=slam_settings,
            slam_time_scale=slam_time_scale)


def _pose_source(params: ClosedLoopParams) -> tuple[Any, Any]:
    """The pose source of one run and the SLAM behind it (None without SLAM)."""
    from control_loop.slam_source import SlamSourceParams, make_slam_pose_source

    slam = None
    source: Any = params.pose_source
    if params.pose_source == "slam":
        slam = source = make_slam_pose_source(
            params.slam_settings, params=SlamSourceParams(time_scale=params.slam_time_scale))
    if params.fault is not None:
        from control_loop.faults import FaultyPoseSource
        from control_loop.pose_source import make_pose_source

        if isinstance(source, str):
            source = make_pose_source(source, params.seed)
        source = FaultyPoseSource(source, params.fault, params.seed)
    return source, slam


def _run_one(params: ClosedLoopParams, terrain: str, config: str,
             tick: Callable[[float, float], None] | None, on_run: RunHook | None,
             ) -> tuple[ScenarioResult, SlamFigures | None, str | None]:
    """One scenario; with SLAM also the received poses' figures and a stale stop's reason."""
    from control_loop.scenarios import run_scenario
    from control_loop.slam_source import explain_stale_stop, received_pose_metrics

    source, slam = _pose_source(params)
    try:
        res = run_scenario(terrain, config, pose_source=source, laps=params.laps,
                           seed=params.seed, nmpc_params=params.nmpc, solver=params.solver,
                           scheduler_params=params.scheduler, safety_params=params.safety,
                           gains=params.gains, progress=tick)
        if on_run is not None:
            on_run(res, source if slam is not None else None)
    finally:
        if slam is not None:
            slam.close()
    if slam is None:
        return res, None, None
    figures = SlamFigures.from_metrics(received_pose_metrics(slam))
    why = explain_stale_stop(slam, res.stopped_by, res.brake_s, params.safety.pose_timeout_s)
    return res, figures, why


def run_closed_loop_set(params: ClosedLoopParams, progress: ProgressFactory | None = None,
                        on_run: RunHook | None = None) -> ClosedLoopReport:
    """Run every terrain × config of ``params`` in order and collect the report."""
    results: list[ScenarioResult] = []
    figures: list[SlamFigures | None] = []
    reasons: list[str | None] = []
    for terrain in params.terrains:
        for config in params.configs:
            tick = progress(terrain, config) if progress is not None else None
            res, figs, why = _run_one(params, terrain, config, tick, on_run)
            if tick is not None:
                tick(1.0, 1.0)
            log.info("closed loop %s / %s: %s, max E %.3f m", terrain, config,
                     "completed" if res.completed else f"stopped: {res.stopped_by}", res.max_E)
            results.append(res)
            figures.append(figs)
            reasons.append(why)
    return ClosedLoopReport.from_results(
        results, pose_source=params.pose_source, solver=params.solver,
        horizon_s=params.nmpc.horizon_s, nmpc_period_ms=params.nmpc_period_ms,
        laps=params.laps, rsdnn_ki=params.gains.ki, slam_figures=figures,
        stop_explained=reasons)
