"""The stages :func:`control_loop.scheduler.run_closed_loop` wires together, one job each: the
wheel sensors, the pose predictor (measurements gated and held or propagated), the high level
(NMPC or the path's inverse kinematics), the actuation (supervisor + low level), the metrics
accumulator, the Lyapunov check and the recorder of the decimated time series.

All of them run inside the 1 kHz loop, so they work on plain floats and preallocated arrays
(numpy on 2-vectors is slower than the work itself)."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Protocol

import numpy as np

from control_loop.plant import FloatArray
from control_loop.pose_monitor import PoseMonitor
from control_loop.pose_source import PoseSource
from control_loop.reference import ReferencePath
from control_loop.safety import SafetySupervisor, SupervisorState
from vslam.errors import VslamError

if TYPE_CHECKING:
    from control_loop.nmpc import NmpcSolver

__all__ = [
    "Actuation",
    "DrivesLike",
    "HighLevel",
    "LoopMetrics",
    "LoopRecorder",
    "LowLevel",
    "LyapunovCheck",
    "PosePredictor",
    "WheelSensors",
]

_CAP = SupervisorState.CAP
_STOP = SupervisorState.SAFE_STOP
_BRAKE = SupervisorState.BRAKE
_RUN = SupervisorState.RUN


class LowLevel(Protocol):
    """Wheel-speed controller: rpm (2,) for reference and measured wheel speeds (rad/s)."""

    def command(
        self, theta_dot_ref: FloatArray, theta_dot_meas: FloatArray, E: float, dt: float
    ) -> FloatArray:
        """PMSM rpm command (2,)."""
        ...


class DrivesLike(Protocol):
    """What the loop needs from the drives (``DrivePair``)."""

    wheel_speed: FloatArray

    def step(self, rpm_cmd: FloatArray, load: FloatArray, dt: float) -> FloatArray:
        """Advance under rpm commands and loads; returns wheel speeds."""
        ...


class WheelSensors:
    """Measured wheel speeds: the drives' speeds plus seeded white noise; a non-finite
    reading counts as a dropout and reads 0."""

    def __init__(self, drives: DrivesLike, noise_std: float, n_steps: int, seed: int) -> None:
        self.drives = drives
        rng = np.random.default_rng(seed)
        self._noise = rng.normal(0.0, noise_std, (n_steps + 1, 2)) if noise_std > 0.0 else None

    def read(self, k: int) -> tuple[float, float, bool]:
        """(θ̇_R, θ̇_L, sensors ok) at step ``k``."""
        ws = self.drives.wheel_speed
        wr, wl = float(ws[0]), float(ws[1])
        if self._noise is not None:
            wr += float(self._noise[k, 0])
            wl += float(self._noise[k, 1])
        if not (math.isfinite(wr) and math.isfinite(wl)):
            return 0.0, 0.0, False
        return wr, wl, True


class PosePredictor:
    """The pose the controllers see: the source's measurements, each gated by the
    :class:`~control_loop.pose_monitor.PoseMonitor`, held or propagated by odometry."""

    def __init__(self, source: PoseSource, monitor: PoseMonitor) -> None:
        self.source = source
        self.monitor = monitor

    def update(
        self, k: int, t: float, true_pose: FloatArray, wr: float, wl: float
    ) -> tuple[float, float, float, float]:
        """Integrate the wheels, take a delivered measurement; returns (x, y, α, age s)."""
        mon = self.monitor
        mon.step(k, wr, wl)
        m = self.source.measure(t, true_pose)
        if m is not None:
            mon.deliver(t, m[0], m[1])
        mon.check_silence(t)
        return mon.ex, mon.ey, mon.ea, t - mon.stamp


class HighLevel:
    """Wheel references: the NMPC's command from the estimated pose, or (no NMPC) the
    path's analytic inverse kinematics. Keeps the NMPC solve times; a failed solve gives
    NaN (the supervisor brakes on it)."""

    def __init__(self, nmpc: NmpcSolver | None, reference: ReferencePath, n_calls: int) -> None:
        self.nmpc = nmpc
        self.reference = reference
        self.solve_ms = np.zeros(n_calls if nmpc is not None else 0)
        self.n_solves = 0
        self._last_t = 0.0
        self._h = (nmpc.params.dt_ocp, nmpc.params.n_steps) if nmpc is not None else (0.0, 0)

    def command(
        self, t: float, est: tuple[float, float, float], wr: float, wl: float,
        path_cmd: tuple[float, float],
    ) -> tuple[float, float]:
        """(θ̇_R, θ̇_L) reference at ``t``; ``path_cmd`` is the path's own."""
        if self.nmpc is None:
            return path_cmd
        rs, rr = self.reference.horizon(t, self._h[0], self._h[1])
        try:
            sol = self.nmpc.solve(
                np.array(est),
                np.array((wr, wl)),
                rs,
                rr,
                elapsed_s=t - self._last_t if self.n_solves else 0.0,
            )
            cmd = float(sol.theta_dot_cmd[0]), float(sol.theta_dot_cmd[1])
            self.solve_ms[self.n_solves] = sol.solve_ms
        except VslamError:
            cmd = math.nan, math.nan
        self.n_solves += 1
        self._last_t = t
        return cmd


class Actuation:
    """The supervisor's filter on the wheel reference, then the low level's rpm; motors off
    at a (near-)zero command or a stop, an E-stop on a non-finite rpm."""

    def __init__(
        self, supervisor: SafetySupervisor, low_level: LowLevel, zero_speed_cmd: float,
        dt: float,
    ) -> None:
        self.supervisor = supervisor
        self.low_level = low_level
        self.zero_cmd = zero_speed_cmd
        self.dt = dt

    def step(
        self, t: float, cmd: tuple[float, float], err: float, age: float, sensors_ok: bool,
        monitor: PoseMonitor, wr: float, wl: float,
    ) -> tuple[float, float, FloatArray]:
        """(safe θ̇_R, safe θ̇_L, rpm (2,)) for this control step."""
        sup = self.supervisor
        safe_r, safe_l = sup.filter_floats(
            cmd[0], cmd[1], err, age, t, sensors_ok, monitor.fault, monitor.suspect
        )
        if sup.state == _STOP or (safe_r <= self.zero_cmd and safe_l <= self.zero_cmd):
            return safe_r, safe_l, np.zeros(2)
        rpm = np.asarray(
            self.low_level.command(np.array((safe_r, safe_l)), np.array((wr, wl)), err, self.dt),
            dtype=np.float64,
        )
        if not (math.isfinite(float(rpm[0])) and math.isfinite(float(rpm[1]))):
            sup.estop(t, "non-finite actuator command")
            rpm = np.zeros(2)
        return safe_r, safe_l, rpm


class LoopMetrics:
    """Scalar outcome accumulated on every physics step: max/RMS E (measured and true) up to
    the step braking starts, time capped, wheel-tracking RMSE while not stopped, the
    tracking cost with the NMPC's weights, and when braking and the stop began."""

    def __init__(
        self, cost_weights: tuple[tuple[float, float, float], tuple[float, float]]
    ) -> None:
        self._q = cost_weights[0]
        self._r = cost_weights[1]
        self.max_e = 0.0
        self.max_e_true = 0.0
        self._sum_e2 = 0.0
        self._n_stats = 0
        self._stats_on = True
        self.capped_steps = 0
        self._wsum2 = 0.0
        self._wn = 0
        self._cost_sum = 0.0
        self.stop_t: float | None = None
        self.brake_t: float | None = None

    def add(
        self, t: float, state: int, err: float, err_true: float, wheel_err: tuple[float, float],
        pose_err: tuple[float, float, float], safe: tuple[float, float],
    ) -> None:
        """One step: ``wheel_err`` measured − safe wheel speeds, ``pose_err`` the true pose
        minus the reference (heading unwrapped here), ``safe`` the supervisor's command."""
        if state == _CAP:
            self.capped_steps += 1
        if self.stop_t is None and state == _STOP:
            self.stop_t = t
        if self.brake_t is None and state >= _BRAKE:
            self.brake_t = t
        # frozen once braking starts: the reference runs on while the robot stops
        if self._stats_on:
            self.max_e = max(self.max_e, err)
            self.max_e_true = max(self.max_e_true, err_true)
            self._sum_e2 += err * err
            self._n_stats += 1
            if state >= _BRAKE:
                self._stats_on = False
        if state != _STOP:
            er, el = wheel_err
            self._wsum2 += er * er + el * el
            self._wn += 1
        dxt, dyt, dat = pose_err
        dat = math.remainder(dat, 2.0 * math.pi)
        (qx, qy, qa), (rR, rL) = self._q, self._r
        safe_r, safe_l = safe
        self._cost_sum += (
            qx * dxt * dxt
            + qy * dyt * dyt
            + qa * dat * dat
            + rR * safe_r * safe_r
            + rL * safe_l * safe_l
        )

    @property
    def rms_e(self) -> float:
        """RMS of the measured E over the steps counted."""
        return math.sqrt(self._sum_e2 / max(self._n_stats, 1))

    @property
    def wheel_rmse(self) -> float:
        """RMS wheel-speed tracking error per wheel (rad/s) while not stopped."""
        return math.sqrt(self._wsum2 / (2 * self._wn)) if self._wn else 0.0

    def tracking_cost(self, n_steps: int) -> float:
        """Time mean of the tracking cost over ``n_steps`` steps."""
        return self._cost_sum / n_steps


class LyapunovCheck:
    """V̄ of the low level's adaptive state sampled at the log rate and, with a bound
    (μ, ℓ), the check V̄̇ ≤ −μV̄ + ℓ by finite differences while running or capped."""

    def __init__(
        self, lyapunov: Callable[[float, float], float], bound: tuple[float, float] | None,
        interval_s: float,
    ) -> None:
        self.lyapunov = lyapunov
        self.bound = bound
        self.interval_s = interval_s
        self._prev = math.nan
        self.worst = math.inf
        self.n_violations = 0
        self.n_checked = 0

    def sample(self, e_r: float, e_l: float, state: int) -> float:
        """V̄ for wheel errors (e_R, e_L); checks the decay against the previous sample."""
        V = float(self.lyapunov(e_r, e_l))
        prev = self._prev
        if self.bound is not None and state in (_RUN, _CAP) and prev == prev:
            dV = (V - prev) / self.interval_s
            margin = -self.bound[0] * prev + self.bound[1] - dV
            self.n_checked += 1
            if margin < 0.0:
                self.n_violations += 1
            if margin < self.worst:
                self.worst = margin
        self._prev = V
        return V

    @property
    def worst_margin(self) -> float | None:
        """Smallest −μV̄ + ℓ − V̄̇ seen (None: nothing checked)."""
        return None if self.n_checked == 0 else self.worst

    @property
    def violation_fraction(self) -> float | None:
        """Share of checked intervals that broke the bound (None: nothing checked)."""
        return None if self.n_checked == 0 else self.n_violations / self.n_checked


class LoopRecorder:
    """The decimated time series, in arrays preallocated for ``n`` rows (:meth:`series`
    returns the rows written)."""

    def __init__(self, n: int) -> None:
        self.t = np.zeros(n)
        self.pose = np.zeros((n, 3))
        self.pose_msr = np.zeros((n, 3))
        self.ref = np.zeros((n, 3))
        self.E = np.zeros(n)
        self.E_true = np.zeros(n)
        self.state = np.zeros(n)
        self.wheel_ref = np.zeros((n, 2))
        self.wheel_meas = np.zeros((n, 2))
        self.rpm = np.zeros((n, 2))
        self.lyapunov = np.full(n, np.nan)
        self.n = 0

    def record(
        self, t: float, pose: tuple[float, float, float], est: tuple[float, float, float],
        ref: tuple[float, float, float], errs: tuple[float, float], state: int,
        safe: tuple[float, float], meas: tuple[float, float], rpm: FloatArray,
        V: float | None,
    ) -> None:
        """Write one row: true/estimated/reference pose, (E, E_true), supervisor state,
        wheel command/measurement, rpm and V̄ (None: not sampled, stays NaN)."""
        i = self.n
        self.t[i] = t
        self.pose[i] = pose
        self.pose_msr[i] = est
        self.ref[i] = ref
        self.E[i], self.E_true[i] = errs
        self.state[i] = int(state)
        self.wheel_ref[i] = safe
        self.wheel_meas[i] = meas
        self.rpm[i] = (float(rpm[0]), float(rpm[1]))
        if V is not None:
            self.lyapunov[i] = V
        self.n = i + 1

    def series(self) -> dict[str, FloatArray]:
        """The written rows of every series, by :class:`~control_loop.scheduler.LoopLog`
        field name."""
        n = self.n
        names = ("t", "pose", "pose_msr", "ref", "E", "E_true", "state", "wheel_ref",
                 "wheel_meas", "rpm", "lyapunov")
        return {name: getattr(self, name)[:n] for name in names}
