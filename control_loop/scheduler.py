"""Multi-rate closed-loop scheduler: physics and wheel sensors at 1 kHz, pose measurements at
the pose source's rate (20 Hz) with its delay, the high level (NMPC, or the path's analytic
inverse kinematics) every ``nmpc_period_s`` (1 ms by default), the safety supervisor and the
low level every ``lowlevel_period_s`` (1 ms). The inner loop works on plain floats and writes
decimated logs into preallocated arrays (numpy on 2-vectors is slower than the work itself)."""

from __future__ import annotations

import gc
import math
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from control_loop.nmpc import NmpcSolver
from control_loop.plant import FloatArray
from control_loop.pose_monitor import PoseGateParams, PoseMonitor, source_noise
from control_loop.pose_source import PoseSource
from control_loop.reference import ReferencePath
from control_loop.safety import SafetySupervisor, SupervisorState
from vslam.errors import ControlError, VslamError

__all__ = [
    "DrivesLike",
    "LoopLog",
    "LowLevel",
    "RobotLike",
    "SchedulerParams",
    "no_gc",
    "run_closed_loop",
]


class LowLevel(Protocol):
    """Wheel-speed controller: rpm (2,) for reference and measured wheel speeds (rad/s)."""

    def command(
        self, theta_dot_ref: FloatArray, theta_dot_meas: FloatArray, E: float, dt: float
    ) -> FloatArray:
        """PMSM rpm command (2,)."""
        ...


class RobotLike(Protocol):
    """What the loop needs from the simulated robot (``SkidSteerRobot``)."""

    pose: FloatArray

    def step(self, u: FloatArray, dt: float) -> FloatArray:
        """Advance under actual wheel speeds."""
        ...

    def turning_load(self, theta_dot: FloatArray) -> FloatArray:
        """Normalised drive load (2,)."""
        ...


class DrivesLike(Protocol):
    """What the loop needs from the drives (``DrivePair``)."""

    wheel_speed: FloatArray

    def step(self, rpm_cmd: FloatArray, load: FloatArray, dt: float) -> FloatArray:
        """Advance under rpm commands and loads; returns wheel speeds."""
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
    n_log = n_steps // p.log_every + 2
    k_nmpc = round(p.nmpc_period_s / dt)
    k_ll = round(p.lowlevel_period_s / dt)
    dt_ll = k_ll * dt
    rng = np.random.default_rng(p.seed)
    noise_std = p.wheel_noise_std
    wheel_noise = rng.normal(0.0, noise_std, (n_steps + 1, 2)) if noise_std > 0.0 else None

    L_t = np.zeros(n_log)
    L_pose = np.zeros((n_log, 3))
    L_msr = np.zeros((n_log, 3))
    L_ref = np.zeros((n_log, 3))
    L_E = np.zeros(n_log)
    L_Et = np.zeros(n_log)
    L_state = np.zeros(n_log)
    L_wref = np.zeros((n_log, 2))
    L_wmeas = np.zeros((n_log, 2))
    L_rpm = np.zeros((n_log, 2))
    L_V = np.full(n_log, np.nan)
    nmpc_ms = np.zeros(n_steps // k_nmpc + 2 if nmpc is not None else 0)
    n_solves = 0

    qx, qy, qa = cost_weights[0]
    rR, rL = cost_weights[1]
    r_wheel = getattr(getattr(robot, "params", None), "wheel_radius", 0.5)
    c_half = getattr(getattr(robot, "params", None), "half_track", 0.9)

    pose0 = np.asarray(robot.pose, dtype=np.float64)
    monitor = PoseMonitor(
        pose_gate if pose_gate is not None else PoseGateParams(),
        source_noise(pose_source),
        pose0,
        dt,
        n_steps,
        r_wheel,
        c_half,
        predict=p.predict_pose,
    )
    brake_t: float | None = None

    cmd_r, cmd_l = 0.0, 0.0
    safe_r, safe_l = 0.0, 0.0
    zero_cmd = p.zero_speed_cmd
    rpm = np.zeros(2)
    last_solve_t = 0.0
    stop_t: float | None = None
    max_e = 0.0
    sum_e2 = 0.0
    n_stats = 0
    stats_on = True
    max_et = 0.0
    capped_steps = 0
    wsum2 = 0.0
    wn = 0
    cost_sum = 0.0
    li = 0
    V_prev = math.nan
    worst = math.inf
    n_viol = 0
    n_checked = 0
    mu_l = lyapunov_bound
    wall0 = time.perf_counter()
    next_progress = 0.0
    h_dt = nmpc.params.dt_ocp if nmpc is not None else 0.0
    h_n = nmpc.params.n_steps if nmpc is not None else 0
    sqrt = math.sqrt
    CAP = SupervisorState.CAP
    STOP = SupervisorState.SAFE_STOP
    BRAKE = SupervisorState.BRAKE
    k = 0
    t = 0.0
    with no_gc():  # the loop makes no reference cycles: no collector pauses
        for k in range(n_steps + 1):
            t = k * dt
            pose = robot.pose
            px, py, pa = float(pose[0]), float(pose[1]), float(pose[2])
            ws = drives.wheel_speed
            wr, wl = float(ws[0]), float(ws[1])
            if wheel_noise is not None:
                wr += float(wheel_noise[k, 0])
                wl += float(wheel_noise[k, 1])
            sensors_ok = math.isfinite(wr) and math.isfinite(wl)
            if not sensors_ok:
                wr, wl = 0.0, 0.0

            # Pose measurement: gated against time and the wheels, held or propagated.
            monitor.step(k, wr, wl)
            m = pose_source.measure(t, pose)
            if m is not None:
                monitor.deliver(t, m[0], m[1])
            monitor.check_silence(t)
            ex, ey, ea = monitor.ex, monitor.ey, monitor.ea
            age = t - monitor.stamp

            xr, yr, ar, tr_r, tr_l = reference.point(t)
            dxe, dye = ex - xr, ey - yr
            err = sqrt(dxe * dxe + dye * dye)
            dxt, dyt = px - xr, py - yr
            err_true = sqrt(dxt * dxt + dyt * dyt)

            # High level.
            if k % k_nmpc == 0:
                if nmpc is None:
                    cmd_r, cmd_l = tr_r, tr_l
                else:
                    rs, rr = reference.horizon(t, h_dt, h_n)
                    try:
                        sol = nmpc.solve(
                            np.array((ex, ey, ea)),
                            np.array((wr, wl)),
                            rs,
                            rr,
                            elapsed_s=t - last_solve_t if n_solves else 0.0,
                        )
                        cmd_r, cmd_l = float(sol.theta_dot_cmd[0]), float(sol.theta_dot_cmd[1])
                        nmpc_ms[n_solves] = sol.solve_ms
                    except VslamError:
                        cmd_r, cmd_l = math.nan, math.nan
                    n_solves += 1
                    last_solve_t = t

            # Supervisor + low level.
            if k % k_ll == 0:
                safe_r, safe_l = supervisor.filter_floats(
                    cmd_r, cmd_l, err, age, t, sensors_ok, monitor.fault, monitor.suspect
                )
                if supervisor.state == STOP or (safe_r <= zero_cmd and safe_l <= zero_cmd):
                    rpm = np.zeros(2)
                else:
                    rpm = np.asarray(
                        low_level.command(
                            np.array((safe_r, safe_l)), np.array((wr, wl)), err, dt_ll
                        ),
                        dtype=np.float64,
                    )
                    if not (math.isfinite(float(rpm[0])) and math.isfinite(float(rpm[1]))):
                        supervisor.estop(t, "non-finite actuator command")
                        rpm = np.zeros(2)
            state = supervisor.state
            if state == CAP:
                capped_steps += 1
            if stop_t is None and state == STOP:
                stop_t = t
            if brake_t is None and state >= BRAKE:
                brake_t = t

            # Metrics on every step while driving (frozen once braking starts: the reference
            # runs on while the robot stops, which says nothing about tracking).
            if stats_on:
                max_e = max(max_e, err)
                max_et = max(max_et, err_true)
                sum_e2 += err * err
                n_stats += 1
                if state >= BRAKE:
                    stats_on = False
            if state != STOP:
                er, el = wr - safe_r, wl - safe_l
                wsum2 += er * er + el * el
                wn += 1
            dat = pa - ar
            dat = math.remainder(dat, 2.0 * math.pi)
            cost_sum += (
                qx * dxt * dxt
                + qy * dyt * dyt
                + qa * dat * dat
                + rR * safe_r * safe_r
                + rL * safe_l * safe_l
            )

            if k % p.log_every == 0:
                L_t[li] = t
                L_pose[li] = (px, py, pa)
                L_msr[li] = (ex, ey, ea)
                L_ref[li] = (xr, yr, ar)
                L_E[li] = err
                L_Et[li] = err_true
                L_state[li] = int(state)
                L_wref[li] = (safe_r, safe_l)
                L_wmeas[li] = (wr, wl)
                L_rpm[li] = (float(rpm[0]), float(rpm[1]))
                if lyapunov is not None:
                    V = float(lyapunov(wr - safe_r, wl - safe_l))
                    L_V[li] = V
                    if (
                        mu_l is not None
                        and state in (SupervisorState.RUN, CAP)
                        and V_prev == V_prev
                    ):
                        dV = (V - V_prev) / (p.log_every * dt)
                        margin = -mu_l[0] * V_prev + mu_l[1] - dV
                        n_checked += 1
                        if margin < 0.0:
                            n_viol += 1
                        if margin < worst:
                            worst = margin
                    V_prev = V
                li += 1
                if progress is not None and t >= next_progress:
                    progress(t, t_end)
                    next_progress = t + 1.0

            if stop_t is not None and t - stop_t >= p.stop_linger_s:
                break

            # Physics (1 kHz): drives under the load, then the robot on the actual speeds.
            load = robot.turning_load(drives.wheel_speed)
            wheel = drives.step(rpm, load, dt)
            robot.step(wheel, dt)

    n_done = k + 1
    wall = time.perf_counter() - wall0
    completed = stop_t is None
    stopped_by = None if completed else (supervisor.stop_reason or "safe stop")
    return LoopLog(
        t=L_t[:li],
        pose=L_pose[:li],
        pose_msr=L_msr[:li],
        ref=L_ref[:li],
        E=L_E[:li],
        E_true=L_Et[:li],
        state=L_state[:li],
        wheel_ref=L_wref[:li],
        wheel_meas=L_wmeas[:li],
        rpm=L_rpm[:li],
        lyapunov=L_V[:li],
        nmpc_ms=nmpc_ms[:n_solves],
        completed=completed,
        stopped_by=stopped_by,
        max_e=max_e,
        rms_e=math.sqrt(sum_e2 / max(n_stats, 1)),
        max_e_true=max_et,
        time_capped_s=capped_steps * dt,
        wheel_rmse=math.sqrt(wsum2 / (2 * wn)) if wn else 0.0,
        tracking_cost=cost_sum / n_done,
        sim_time_s=t,
        wall_time_s=wall,
        lyapunov_worst_margin=None if n_checked == 0 else worst,
        lyapunov_violation_fraction=None if n_checked == 0 else n_viol / n_checked,
        poses_accepted=monitor.n_accepted,
        poses_rejected=monitor.n_rejected,
        first_rejection_s=monitor.first_rejection_t,
        pose_fault_s=monitor.fault_t,
        gate_max_d2=monitor.max_d2,
        brake_s=brake_t,
    )
