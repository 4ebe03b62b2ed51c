"""control_loop.batch: ``vslam closed-loop``'s flat options land in the right parameter
objects, and a set of scenarios is those scenarios run one by one (same deterministic
figures as a direct ``run_scenario``), in order, with the progress and run hooks called."""

from __future__ import annotations

from collections.abc import Callable

import pytest

from control_loop.batch import ClosedLoopParams, run_closed_loop_set
from control_loop.scenarios import run_scenario


def test_build_puts_each_option_where_it_acts() -> None:
    p = ClosedLoopParams.build(terrains=("asphalt",), configs=("full",), nmpc_period_ms=20.0,
                               horizon_s=2.0, dt_ocp=0.25, seed=3, predict_pose=True,
                               pose_timeout_s=0.3, barrier_margin=0.05, laps=0.5)
    assert (p.nmpc.horizon_s, p.nmpc.dt_ocp, p.nmpc.period_s) == (2.0, 0.25, 0.02)
    assert (p.scheduler.nmpc_period_s, p.scheduler.seed, p.scheduler.predict_pose) == (
        0.02, 3, True)
    assert (p.safety.pose_timeout_s, p.safety.measurement_margin) == (0.3, 0.05)
    assert (p.terrains, p.configs, p.laps, p.seed, p.nmpc_period_ms) == (
        ("asphalt",), ("full",), 0.5, 3, 20.0)


@pytest.mark.slow
def test_a_set_is_its_scenarios_run_one_by_one() -> None:
    """~8 s of simulation per run on a loaded 2-core machine: two runs, hence slow."""
    ticks: list[tuple[str, str, float, float]] = []
    hooked: list[tuple[float, object]] = []

    def progress(terrain: str, config: str) -> Callable[[float, float], None]:
        return lambda t, t_end: ticks.append((terrain, config, t, t_end))

    params = ClosedLoopParams(terrains=("asphalt",), configs=("no-nmpc",), laps=0.02)
    report = run_closed_loop_set(params, progress=progress,
                                 on_run=lambda res, slam: hooked.append((res.max_E, slam)))
    direct = run_scenario("asphalt", "no-nmpc", laps=0.02)
    (run,) = report.runs
    assert (run.terrain, run.config, run.completed) == ("asphalt", "no-nmpc", direct.completed)
    assert (run.max_E, run.rms_E, run.wheel_rmse) == (direct.max_E, direct.rms_E,
                                                      direct.wheel_rmse)
    assert hooked == [(direct.max_E, None)]  # no SLAM behind a truth pose source
    assert ticks[-1] == ("asphalt", "no-nmpc", 1.0, 1.0) and len(ticks) > 1
    assert run.slam_figures is None and run.stop_explained is None
