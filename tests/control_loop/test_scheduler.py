"""Tests of the multi-rate scheduler: NMPC call rate, held vs odometry-predicted pose between
delayed 20 Hz measurements, and settings validation."""

from __future__ import annotations

import numpy as np
import pytest

from control_loop.actuator import DrivePair
from control_loop.nmpc import NmpcParams, RtiNmpc
from control_loop.pose_source import SampledPoseSource
from control_loop.reference import LemniscateParams, lemniscate_path
from control_loop.robot import RobotParams, SkidSteerRobot
from control_loop.rsdnn import RSDNN
from control_loop.safety import SafetySupervisor
from control_loop.scheduler import LoopLog, SchedulerParams, run_closed_loop
from control_loop.sdnn import default_sdnn
from control_loop.terrain import IdealTerrain
from vslam.errors import ControlError

PATH = LemniscateParams(laps=0.02, max_accel=0.1)


def run(params: SchedulerParams, nmpc: bool = True, delay: float = 0.05) -> LoopLog:
    ref = lemniscate_path(PATH)
    rp = RobotParams()
    robot = SkidSteerRobot(rp, IdealTerrain(), 0, pose=ref.start_pose)
    solver = RtiNmpc(NmpcParams(period_s=params.nmpc_period_s)) if nmpc else None
    return run_closed_loop(
        robot,
        DrivePair(),
        RSDNN(default_sdnn()),
        ref,
        SafetySupervisor(),
        SampledPoseSource(rate_hz=20.0, delay_s=delay),
        solver,
        params,
    )


def test_nmpc_runs_at_its_period() -> None:
    log = run(SchedulerParams(nmpc_period_s=0.01, settle_s=0.5))
    n_steps = round(log.sim_time_s / 1e-3) + 1
    assert log.nmpc_ms.size == pytest.approx(n_steps / 10, abs=1)
    assert log.completed


def test_odometry_prediction_beats_holding_the_delayed_pose() -> None:
    held = run(SchedulerParams(settle_s=0.5), nmpc=False)
    pred = run(SchedulerParams(settle_s=0.5, predict_pose=True), nmpc=False)
    moving = np.hypot(*np.diff(held.pose[:, :2], axis=0).T) > 1e-4
    err_h = np.hypot(*(held.pose_msr - held.pose)[1:][moving, :2].T)
    err_p = np.hypot(*(pred.pose_msr - pred.pose)[1:][moving, :2].T)
    # Held: up to v·(period + delay) ≈ 0.3 m/s × 0.1 s behind; predicted: odometry exact on
    # ideal terrain up to the Euler step.
    assert err_h.max() > 0.01
    assert err_p.max() < 0.1 * err_h.max()
    assert err_p.max() < 2e-3


def test_settings_validation() -> None:
    with pytest.raises(ControlError, match="nmpc_period_s"):
        SchedulerParams(nmpc_period_s=0.0015)
    with pytest.raises(ControlError, match="log_every"):
        SchedulerParams(log_every=0)
