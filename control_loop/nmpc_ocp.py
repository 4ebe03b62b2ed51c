"""The NMPC's optimal-control problem, shared by both solvers: its settings
(:class:`NmpcParams`), what a solve returns (:class:`NmpcSolution`), the solver interface the
scheduler calls (:class:`NmpcSolver`), the objective in numpy, and the warm-start and
command helpers. The problem itself is stated in :mod:`control_loop.nmpc`."""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any, Literal, Protocol

import numpy as np

from control_loop.kinematics import SkidSteerKinematics
from control_loop.plant import FloatArray
from control_loop.robot import RobotParams
from vslam.errors import ControlError

__all__ = [
    "NU",
    "NX",
    "NmpcParams",
    "NmpcSolution",
    "NmpcSolver",
    "check_inputs",
    "issue_command",
    "next_period",
    "ocp_cost",
    "reference_controls",
    "shift_plan",
    "unwrap_to",
]

#: State (x, y, α) and control (θ̇_R, θ̇_L) sizes.
NX = 3
NU = 2


@dataclass(frozen=True)
class NmpcParams:
    """NMPC settings. The horizon is chosen by its length in seconds (``horizon_s``) and the
    OCP step ``dt_ocp``; N = horizon_s / dt_ocp. Weights and bounds default to the paper's
    (Section VI): Q_x = Q_xN = diag(20, 20, 12), R = diag(0.2, 0.2), 0 ≤ θ̇ ≤ 0.8 rad/s,
    |θ̈| ≤ 0.2 rad/s². Geometry defaults are ``RobotParams``'s (r = 0.5 m, c = 0.9 m); a run
    on another robot takes its geometry with :meth:`for_robot`.

    ``period_s`` is how far the warm start is shifted per call when the caller gives no
    elapsed time (the NMPC runs every 1 ms in the paper).

    ``initial_control``: "measured" pins θ̇_0 = θ̇_msr (the paper's literal x_0/θ̇_0
    condition); "commanded" (default) pins θ̇_0 to the solver's previous command (θ̇_msr on
    the first call). Why the default departs from the paper: with "measured", a low level
    whose steady-state error leaves θ̇_msr more than θ̈_max·Δt (0.04 rad/s) below the
    command can never raise the wheel speeds, since every command stays within θ̈_max·Δt
    of θ̇_msr — the loop stalls (seen with an earlier SDNN that lagged ~0.04 rad/s: the
    soft-soil "sdnn" quarter lap stalled and crossed O). The paper's RSDNN lags 0.016 rad/s,
    below that trap; the option keeps the literal form.
    ``command``: "next" sends θ̇_1; "interpolate" sends θ̇_0 + (θ̇_1 − θ̇_0)·period/Δt, the
    piecewise-linear plan one NMPC period ahead, so the issued command itself respects
    |θ̈| ≤ θ̈_max from call to call. ``compile`` selects C code
    generation: "auto" compiles with ``compiler`` when it is on PATH and falls back to
    CasADi's virtual machine otherwise; "always" raises if compiling fails; "never" skips it.
    """

    horizon_s: float = 4.0
    dt_ocp: float = 0.2
    wheel_radius: float = RobotParams.wheel_radius
    half_track: float = RobotParams.half_track
    q_x: tuple[float, float, float] = (20.0, 20.0, 12.0)
    q_xn: tuple[float, float, float] = (20.0, 20.0, 12.0)
    q_xdot: tuple[float, float, float] = (1.0, 1.0, 1.0)
    r: tuple[float, float] = (0.2, 0.2)
    theta_dot_min: float = 0.0
    theta_dot_max: float = 0.8
    theta_ddot_max: float = 0.2
    period_s: float = 0.001
    initial_control: Literal["measured", "commanded"] = "commanded"
    command: Literal["next", "interpolate"] = "interpolate"
    warmup_iterations: int = 10
    compile: Literal["auto", "always", "never"] = "auto"
    compiler: str = "gcc"
    cache_dir: str | None = None
    ipopt_tol: float = 1e-8
    ipopt_max_iter: int = 200

    def __post_init__(self) -> None:
        for name in ("horizon_s", "dt_ocp", "wheel_radius", "half_track", "theta_ddot_max"):
            val = float(getattr(self, name))
            if not (math.isfinite(val) and val > 0.0):
                raise ControlError(f"NmpcParams.{name}: expected a finite value > 0, got {val}")
        if not (self.period_s >= 0.0 and math.isfinite(self.period_s)):
            raise ControlError(f"NmpcParams.period_s: expected finite >= 0, got {self.period_s}")
        ratio = self.horizon_s / self.dt_ocp
        if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 2:
            raise ControlError(
                f"NmpcParams.horizon_s: expected an integer multiple (>= 2) of dt_ocp="
                f"{self.dt_ocp}, got {self.horizon_s}"
            )
        if not (self.theta_dot_min < self.theta_dot_max):
            raise ControlError(
                f"NmpcParams.theta_dot_min: expected < theta_dot_max={self.theta_dot_max}, "
                f"got {self.theta_dot_min}"
            )
        for name in ("q_x", "q_xn", "q_xdot", "r"):
            vals = getattr(self, name)
            if not all(math.isfinite(v) and v >= 0.0 for v in vals):
                raise ControlError(f"NmpcParams.{name}: expected finite weights >= 0, got {vals}")
        if min(self.r) <= 0.0:
            raise ControlError(f"NmpcParams.r: expected weights > 0, got {self.r}")
        if self.initial_control not in ("measured", "commanded"):
            raise ControlError(
                "NmpcParams.initial_control: expected 'measured' or 'commanded', got "
                f"{self.initial_control!r}"
            )
        if self.command not in ("next", "interpolate"):
            raise ControlError(
                f"NmpcParams.command: expected 'next' or 'interpolate', got {self.command!r}"
            )
        if self.compile not in ("auto", "always", "never"):
            raise ControlError(
                f"NmpcParams.compile: expected 'auto', 'always' or 'never', got {self.compile!r}"
            )

    @classmethod
    def for_robot(cls, robot: RobotParams, **kwargs: Any) -> NmpcParams:
        """Settings whose model geometry is ``robot``'s (other fields from ``kwargs``)."""
        return cls(wheel_radius=robot.wheel_radius, half_track=robot.half_track, **kwargs)

    @functools.cached_property
    def kinematics(self) -> SkidSteerKinematics:
        """The prediction model's skid-steer equations on this geometry."""
        return SkidSteerKinematics(self.wheel_radius, self.half_track)

    @property
    def n_steps(self) -> int:
        """Horizon length N in OCP steps."""
        return round(self.horizon_s / self.dt_ocp)

    @property
    def decision_size(self) -> int:
        """Size of the multiple-shooting decision vector, 5N + 3."""
        return 5 * self.n_steps + 3


@dataclass(frozen=True)
class NmpcSolution:
    """One NMPC solve: the command for the low level, the planned trajectory, the wall time
    of the solve (ms) and a status string ("ok", or why the plan is a fallback)."""

    theta_dot_cmd: FloatArray
    states: FloatArray
    controls: FloatArray
    solve_ms: float
    status: str


class NmpcSolver(Protocol):
    """What the scheduler needs from an NMPC: a solve from the measured state."""

    params: NmpcParams

    def solve(
        self,
        x_msr: FloatArray,
        theta_dot_msr: FloatArray,
        ref_states: FloatArray,
        ref_rates: FloatArray,
        elapsed_s: float | None = None,
    ) -> NmpcSolution:
        """Solve from ``x_msr`` (3,), ``theta_dot_msr`` (2,) against references (N+1, 3)."""
        ...

    def reset(self) -> None:
        """Forget the warm start (next solve starts cold)."""
        ...


def unwrap_to(angle: float, reference: float) -> float:
    """``angle`` shifted by a multiple of 2π to lie within π of ``reference``."""
    return reference + math.remainder(angle - reference, 2.0 * math.pi)


def ocp_cost(
    params: NmpcParams,
    states: FloatArray,
    controls: FloatArray,
    ref_states: FloatArray,
    ref_rates: FloatArray,
) -> float:
    """The OCP objective for a plan (states (N+1, 3), controls (N, 2)), in numpy."""
    p = params
    N = p.n_steps
    xs, us = np.asarray(states), np.asarray(controls)
    fx = p.kinematics.se2_rate(xs[:N], us)
    ex = xs - ref_states
    ed = fx - ref_rates[:N]
    stage = (
        ex[1:N] ** 2 @ np.asarray(p.q_x)
        + ed[1:N] ** 2 @ np.asarray(p.q_xdot)
        + us[1:N] ** 2 @ np.asarray(p.r)
    )
    return float(0.5 * stage.sum() + ex[N] ** 2 @ np.asarray(p.q_xn))


def reference_controls(p: NmpcParams, ref_states: FloatArray, ref_rates: FloatArray) -> FloatArray:
    """θ̇ʳ = J⁺ (v, 0, ω) from the reference rates, clipped to the box (cold start guess)."""
    return np.clip(p.kinematics.wheel_speeds_for_rates(ref_states[:-1], ref_rates[:-1]),
                   p.theta_dot_min, p.theta_dot_max)


def next_period(p: NmpcParams, elapsed_s: float | None) -> float:
    """Time until the next call, estimated as the time since the last one."""
    return p.period_s if elapsed_s is None or not elapsed_s > 0.0 else float(elapsed_s)


def issue_command(p: NmpcParams, u0: FloatArray, u1: FloatArray, elapsed: float) -> FloatArray:
    """The command sent to the low level from the plan's θ̇_0 and θ̇_1 (see NmpcParams)."""
    if p.command == "next":
        return u1.copy()
    frac = min(1.0, max(elapsed, 0.0) / p.dt_ocp)
    return u0 + frac * (u1 - u0)


def check_inputs(
    p: NmpcParams, x_msr: FloatArray, u_msr: FloatArray, xr: FloatArray, xdr: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """The solver inputs as float64 arrays, or a ControlError naming a wrong shape or NaN."""
    N = p.n_steps
    x_msr = np.asarray(x_msr, dtype=np.float64)
    u_msr = np.asarray(u_msr, dtype=np.float64)
    xr = np.asarray(xr, dtype=np.float64)
    xdr = np.asarray(xdr, dtype=np.float64)
    for name, arr, shape in (
        ("x_msr", x_msr, (3,)),
        ("theta_dot_msr", u_msr, (2,)),
        ("ref_states", xr, (N + 1, 3)),
        ("ref_rates", xdr, (N + 1, 3)),
    ):
        if arr.shape != shape:
            raise ControlError(f"NMPC {name}: expected shape {shape}, got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ControlError(f"NMPC {name}: expected finite values")
    return x_msr, u_msr, xr, xdr


def shift_plan(a: FloatArray, frac: float) -> None:
    """Move a trajectory on a uniform grid forward by ``frac`` steps (linear interpolation
    between samples; the tail holds the last sample, for states and controls alike)."""
    if frac <= 0.0:
        return
    whole = int(frac)
    rest = frac - whole
    if whole > 0:
        whole = min(whole, a.shape[0] - 1)
        a[:-whole] = a[whole:].copy()
        a[-whole:] = a[-whole - 1]
    if rest > 0.0:
        d = a[1:] - a[:-1]
        a[:-1] += rest * d
