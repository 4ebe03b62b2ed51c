"""Multi-rate closed-loop scheduler: physics and wheel sensors at 1 kHz, pose measurements at
the pose source's rate (20 Hz) with its delay, the high level (NMPC, or the path's analytic
inverse kinematics) every ``nmpc_period_s`` (1 ms by default), the safety supervisor and the
low level every ``lowlevel_period_s`` (1 ms). :func:`run_closed_loop` wires the stages of
:mod:`control_loop.loop_stages` (pose predictor, high level, actuation, metrics, recorder)."""

from __future__ import annotations

import gc
import math
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from control_loop.loop_stages import (
    Actuation,
    DrivesLike,
    HighLevel,
    LoopMetrics,
    LoopRecorder,
    LowLevel,
    LyapunovCheck,
    PosePredictor,
    WheelSensors,
)
from control_loop.nmpc import NmpcSolver
from control_loop.plant import FloatArray
from control_loop.pose_monitor import PoseGateParams, PoseMonitor, source_noise
from control_loop.pose_source import PoseSource
from control_loop.reference import ReferencePath
from control_loop.robot import RobotParams
from control_loop.safety import SafetySupervisor
from vslam.errors import ControlError

__all__ = [
    "DrivesLike",
    "LoopLog",
    "LowLevel",
    "RobotLike",
    "SchedulerParams",
    "no_gc",
    "run_closed_loop",
]


class RobotLike(Protocol):
    """What the loop needs from the simulated robot (``SkidSteerRobot``); its ``params``
    give the geometry the pose monitor dead-reckons with."""

    pose: FloatArray
    params: RobotParams

    def step(self, u: FloatArray, dt: float) -> FloatArray:
        """Advance under actual wheel speeds."""
        ...

    def turning_load(self, theta_dot: FloatArray) -> FloatArray:
        """Normalised drive load (2,)."""
        ...


@contextmanager
def no_gc() -> Iterator[None]:
    """Pause Python's cyclic garbage collector (its pauses are the 1 kHz loop's worst tail)."""
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


@dataclass(frozen=True)
class SchedulerParams:
    """Rates and options of the loop. ``predict_pose``: between pose updates, propagate the
    last pose (from its capture stamp, so the delay is compensated too) with wheel odometry
    instead of holding it (the paper holds it). ``log_every`` decimates the logged series
    (every 10 physics steps = 100 Hz by default). After the reference ends the loop runs
    ``settle_s`` more; after a latched stop it runs ``stop_linger_s`` more. When both wheel
    commands are at or below ``zero_speed_cmd`` (rad/s) the drives get 0 rpm (motors off):
    the learned inverse model maps θ̇ = 0 to ~130 rpm, which creeps at ~0.04 rad/s."""

    dt: float = 1e-3
    nmpc_period_s: float = 1e-3
    lowlevel_period_s: float = 1e-3
    predict_pose: bool = False
    wheel_noise_std: float = 0.0
    log_every: int = 10
    settle_s: float = 3.0
    stop_linger_s: float = 1.0
    zero_speed_cmd: float = 1e-3
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("dt", "nmpc_period_s", "lowlevel_period_s"):
            val = float(getattr(self, name))
            if not (math.isfinite(val) and val > 0.0):
                raise ControlError(
                    f"SchedulerParams.{name}: expected a finite value > 0, got {val}"
                )
        for name in ("nmpc_period_s", "lowlevel_period_s"):
            ratio = getattr(self, name) / self.dt
            if abs(ratio - round(ratio)) > 1e-6:
                raise ControlError(
                    f"SchedulerParams.{name}: expected a multiple of dt={self.dt}, "
                    f"got {getattr(self, name)}"
                )
        if self.log_every < 1:
            raise ControlError(f"SchedulerParams.log_every: expected >= 1, got {self.log_every}")

    @property
    def nmpc_every(self) -> int:
        """Physics steps between high-level updates."""
        return round(self.nmpc_period_s / self.dt)

    @property
    def lowlevel_every(self) -> int:
        """Physics steps between supervisor + low-level updates."""
        return round(self.lowlevel_period_s / self.dt)


@dataclass(frozen=True)
class LoopLog:
    """Outcome and decimated time series of one closed-loop run. Scalars are computed on
    every physics step; ``E`` is the supervisor's error (measured pose vs reference),
    ``E_true`` the true pose's. ``tracking_cost`` is the time mean of ‖x − xʳ‖²_Qx (true
    pose, heading included) + ‖θ̇_cmd‖²_R with the NMPC's weights. ``max_e``/``rms_e`` cover
    the run up to and including the step on which braking starts."""

    t: FloatArray
    pose: FloatArray
    pose_msr: FloatArray
    ref: FloatArray
    E: FloatArray
    E_true: FloatArray
    state: FloatArray
    wheel_ref: FloatArray
    wheel_meas: FloatArray
    rpm: FloatArray
    lyapunov: FloatArray
    nmpc_ms: FloatArray
    completed: bool
    stopped_by: str | None
    max_e: float
    rms_e: float
    max_e_true: float
    time_capped_s: float
    wheel_rmse: float
    tracking_cost: float
    sim_time_s: float
    wall_time_s: float
    lyapunov_worst_margin: float | None
    lyapunov_violation_fraction: float | None
    poses_accepted: int = 0
    poses_rejected: int = 0
    first_rejection_s: float | None = None
    pose_fault_s: float | None = None
    gate_max_d2: float = 0.0
    brake_s: float | None = None


def run_closed_loop(
    robot: RobotLike,
    drives: DrivesLike,
    low_level: LowLevel,
    reference: ReferencePath,
    supervisor: SafetySupervisor,
    pose_source: PoseSource,
    nmpc: NmpcSolver | None,
    params: SchedulerParams | None = None,
    lyapunov: Callable[[float, float], float] | None = None,
    lyapunov_bound: tuple[float, float] | None = None,
    cost_weights: tuple[tuple[float, float, float], tuple[float, float]] = (
        (20.0, 20.0, 12.0),
        (0.2, 0.2),
    ),
    progress: Callable[[float, float], None] | None = None,
    pose_gate: PoseGateParams | None = None,
) -> LoopLog:
    """Run the loop from the robot's current pose until the reference ends (+ settle time)
    or the supervisor latches a stop. ``nmpc`` None means configuration (1): the wheel
    references are the path's analytic inverse kinematics. ``lyapunov(e_R, e_L)`` gives
    V̄ for the low level's current adaptive state; with ``lyapunov_bound`` = (μ, ℓ) the loop
    checks V̄̇ ≤ −μV̄ + ℓ (finite differences over the log interval, while running).
    Every delivered pose passes the :class:`~control_loop.pose_monitor.PoseMonitor`
    (``pose_gate``; default: the conservative soft-soil allowances) before E is formed."""
    p = params if params is not None else SchedulerParams()
    dt = p.dt
    t_end = reference.duration + p.settle_s
    n_steps = math.ceil(t_end / dt)
    k_nmpc, k_ll = p.nmpc_every, p.lowlevel_every
    st = _Stages.build(robot, drives, low_level, reference, supervisor, pose_source, nmpc, p,
                       n_steps, pose_gate)
    wheels, poses, high, act, monitor = st.wheels, st.poses, st.high, st.act, st.poses.monitor
    metrics = LoopMetrics(cost_weights)
    lyap = None if lyapunov is None else LyapunovCheck(
        lyapunov, lyapunov_bound, p.log_every * dt)
    cmd = safe = (0.0, 0.0)
    rpm = np.zeros(2)
    wall0 = time.perf_counter()
    next_progress = 0.0
    sqrt = math.sqrt
    k = 0
    t = 0.0
    with no_gc():  # the loop makes no reference cycles: no collector pauses
        for k in range(n_steps + 1):
            t = k * dt
            pose = robot.pose
            px, py, pa = float(pose[0]), float(pose[1]), float(pose[2])
            wr, wl, sensors_ok = wheels.read(k)
            ex, ey, ea, age = poses.update(k, t, pose, wr, wl)
            xr, yr, ar, tr_r, tr_l = reference.point(t)
            dxe, dye = ex - xr, ey - yr
            err = sqrt(dxe * dxe + dye * dye)
            dxt, dyt = px - xr, py - yr
            err_true = sqrt(dxt * dxt + dyt * dyt)
            if k % k_nmpc == 0:
                cmd = high.command(t, (ex, ey, ea), wr, wl, (tr_r, tr_l))
            if k % k_ll == 0:
                safe_r, safe_l, rpm = act.step(t, cmd, err, age, sensors_ok, monitor, wr, wl)
                safe = (safe_r, safe_l)
            state = supervisor.state
            wheel_err = (wr - safe[0], wl - safe[1])
            metrics.add(t, state, err, err_true, wheel_err, (dxt, dyt, pa - ar), safe)
            if k % p.log_every == 0:
                V = None if lyap is None else lyap.sample(wheel_err[0], wheel_err[1], state)
                st.rec.record(t, (px, py, pa), (ex, ey, ea), (xr, yr, ar), (err, err_true),
                              state, safe, (wr, wl), rpm, V)
                if progress is not None and t >= next_progress:
                    progress(t, t_end)
                    next_progress = t + 1.0
            if metrics.stop_t is not None and t - metrics.stop_t >= p.stop_linger_s:
                break
            # Physics (1 kHz): drives under the load, then the robot on the actual speeds.
            load = robot.turning_load(drives.wheel_speed)
            robot.step(drives.step(rpm, load, dt), dt)
    return _loop_log(st, metrics, lyap, supervisor, dt, k + 1, t, time.perf_counter() - wall0)


@dataclass(frozen=True)
class _Stages:
    """The loop's stages for one run (see :mod:`control_loop.loop_stages`)."""

    wheels: WheelSensors
    poses: PosePredictor
    high: HighLevel
    act: Actuation
    rec: LoopRecorder

    @staticmethod
    def build(
        robot: RobotLike, drives: DrivesLike, low_level: LowLevel, reference: ReferencePath,
        supervisor: SafetySupervisor, pose_source: PoseSource, nmpc: NmpcSolver | None,
        p: SchedulerParams, n_steps: int, pose_gate: PoseGateParams | None,
    ) -> _Stages:
        """Stages sized for ``n_steps`` physics steps; the pose monitor starts at the robot's
        pose and dead-reckons on the robot's own kinematics."""
        monitor = PoseMonitor(
            pose_gate if pose_gate is not None else PoseGateParams(),
            source_noise(pose_source),
            np.asarray(robot.pose, dtype=np.float64),
            p.dt,
            n_steps,
            robot.params.kinematics,
            predict=p.predict_pose,
        )
        return _Stages(
            wheels=WheelSensors(drives, p.wheel_noise_std, n_steps, p.seed),
            poses=PosePredictor(pose_source, monitor),
            high=HighLevel(nmpc, reference, n_steps // p.nmpc_every + 2),
            act=Actuation(supervisor, low_level, p.zero_speed_cmd, p.lowlevel_every * p.dt),
            rec=LoopRecorder(n_steps // p.log_every + 2),
        )


def _loop_log(
    st: _Stages, metrics: LoopMetrics, lyap: LyapunovCheck | None,
    supervisor: SafetySupervisor, dt: float, n_done: int, t: float, wall: float,
) -> LoopLog:
    """The run's :class:`LoopLog` from its stages once the loop has ended at time ``t``."""
    completed = metrics.stop_t is None
    high, monitor = st.high, st.poses.monitor
    return LoopLog(
        **st.rec.series(),
        nmpc_ms=high.solve_ms[: high.n_solves],
        completed=completed,
        stopped_by=None if completed else (supervisor.stop_reason or "safe stop"),
        max_e=metrics.max_e,
        rms_e=metrics.rms_e,
        max_e_true=metrics.max_e_true,
        time_capped_s=metrics.capped_steps * dt,
        wheel_rmse=metrics.wheel_rmse,
        tracking_cost=metrics.tracking_cost(n_done),
        sim_time_s=t,
        wall_time_s=wall,
        lyapunov_worst_margin=None if lyap is None else lyap.worst_margin,
        lyapunov_violation_fraction=None if lyap is None else lyap.violation_fraction,
        poses_accepted=monitor.n_accepted,
        poses_rejected=monitor.n_rejected,
        first_rejection_s=monitor.first_rejection_t,
        pose_fault_s=monitor.fault_t,
        gate_max_d2=monitor.max_d2,
        brake_s=metrics.brake_t,
    )
