"""The paper's reference path: a lemniscate (of Gerono) 19 m long and 10 m wide, driven for a
number of laps with a speed profile that respects the wheel-speed box, as time-stamped states
xʳ(t), rates ẋʳ(t) and analytic inverse kinematics θ̇ʳ(t) = J⁺·(v, 0, ω) (configuration (1))."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from control_loop.kinematics import SkidSteerKinematics
from control_loop.plant import FloatArray
from vslam.errors import ControlError
from vslam.io.synthetic.paths import Lemniscate

__all__ = ["LemniscateParams", "ReferencePath", "inverse_kinematics", "lemniscate_path"]

_PAD_S = 30.0  # longest horizon served by the strided fast path
_ARC_SAMPLES = 400_001  # σ grid of the reference's arc-length table (~1e-9 m trapezoid error)


@dataclass(frozen=True)
class LemniscateParams:
    """Geometry and timing of the lemniscate reference.

    x = cx + (L/2)·sin u, y = cy + (W/2)·sin 2u (u ∈ [0, 2π) per lap; 59.4 m per lap for
    19 m × 10 m; tightest turn radius 1.92 m). The speed is ``cruise_speed`` on the gentle
    parts and lowered in the tight turns so that the faster wheel's reference stays at or
    below ``max_wheel_speed`` (rad/s, kept under the NMPC's 0.8 so the NMPC has headroom to
    make up for slip), with ramps of ``max_accel`` (m/s²) from and to standstill. Defaults
    give one lap in about 4.4 minutes (the paper's is ~3): with θ̇ ≤ 0.8 rad/s and r = 0.5 m,
    the soft soil's worst slip (25 % base × 1.25 side differential ≈ 31 %) can only be made
    up at ≤ 0.27 m/s (faster, the NMPC saturates and the robot falls behind — seen at
    0.30 m/s), and the 1.9 m turns need slower still for the outer wheel."""

    length_m: float = 19.0
    width_m: float = 10.0
    center: tuple[float, float] = (9.5, 5.0)
    laps: float = 1.0
    cruise_speed: float = 0.27
    max_wheel_speed: float = 0.55
    max_accel: float = 0.02
    wheel_radius: float = 0.5
    half_track: float = 0.9
    ds: float = 0.01
    dt_table: float = 0.01

    def __post_init__(self) -> None:
        for name in (
            "length_m",
            "width_m",
            "laps",
            "cruise_speed",
            "max_wheel_speed",
            "max_accel",
            "wheel_radius",
            "half_track",
            "ds",
            "dt_table",
        ):
            val = float(getattr(self, name))
            if not (math.isfinite(val) and val > 0.0):
                raise ControlError(
                    f"LemniscateParams.{name}: expected a finite value > 0, got {val}"
                )

    def curve(self) -> Lemniscate:
        """The path's geometry: the synthetic sequences' :class:`Lemniscate`, centred on
        ``center`` (the one definition the reference and the SLAM source's world share)."""
        return Lemniscate(self.length_m, self.width_m, center=self.center, samples=_ARC_SAMPLES)


def inverse_kinematics(
    states: FloatArray, rates: FloatArray, wheel_radius: float, half_track: float
) -> FloatArray:
    """θ̇ = J⁺·(v, 0, ω) (n, 2) for poses (n, 3) and pose rates (n, 3): the body twist is
    v = ẋ cos α + ẏ sin α, ω = α̇, and J⁺ gives θ̇_R = (v + cω)/r, θ̇_L = (v − cω)/r."""
    return SkidSteerKinematics(wheel_radius, half_track).wheel_speeds_for_rates(states, rates)


class ReferencePath:
    """A time-parametrised planar reference with tables on a uniform time grid (so sampling is
    index arithmetic): columns x, y, α, ẋ, ẏ, α̇, θ̇_R, θ̇_L. After ``duration`` the reference
    holds its final pose with zero rates. ``path_s`` / ``path_poses`` (when given) are the
    geometry it was timed from: arc lengths (m) and the (x, y, α) there."""

    def __init__(
        self,
        times: FloatArray,
        table: FloatArray,
        lap_length_m: float,
        path_length_m: float,
        path_s: FloatArray | None = None,
        path_poses: FloatArray | None = None,
    ) -> None:
        if table.ndim != 2 or table.shape[1] != 8 or table.shape[0] != times.shape[0]:
            raise ControlError(f"ReferencePath table: expected (n, 8), got {table.shape}")
        self.times = times
        self.table = table
        self.dt = float(times[1] - times[0])
        self.duration = float(times[-1])
        self.lap_length_m = lap_length_m
        self.path_length_m = path_length_m
        self.path_s = path_s
        self.path_poses = path_poses
        self._n = times.shape[0]
        held = table[-1].copy()
        held[3:] = 0.0
        self._held = held
        # Padded copy (held pose after the end) so horizon windows are plain strided slices.
        self._pad = math.ceil(_PAD_S / self.dt)
        self._padded = np.vstack([table, np.tile(held, (self._pad + 2, 1))])
        self._tab_list = self._padded.tolist()  # fast scalar lookups in the 1 kHz loop

    def sample(self, t: FloatArray) -> tuple[FloatArray, FloatArray]:
        """States (n, 3) and rates (n, 3) at times ``t`` (n,) (linear interpolation)."""
        rows = self._rows(np.asarray(t, dtype=np.float64))
        return rows[:, 0:3], rows[:, 3:6]

    def wheel_speeds(self, t: FloatArray) -> FloatArray:
        """Analytic inverse kinematics θ̇ʳ(t) (n, 2) (configuration (1)'s wheel references)."""
        return self._rows(np.asarray(t, dtype=np.float64))[:, 6:8]

    def horizon(self, t0: float, dt: float, n_steps: int) -> tuple[FloatArray, FloatArray]:
        """References at t0 + k·dt, k = 0…N: states (N+1, 3), rates (N+1, 3). When dt is a
        multiple of the table step this is two strided slices (a few µs)."""
        step_f = dt / self.dt
        step = round(step_f)
        if (
            abs(step_f - step) > 1e-9
            or step < 1
            or t0 < 0.0
            or n_steps * dt > _PAD_S
            or t0 >= self.duration
        ):
            return self.sample(t0 + dt * np.arange(n_steps + 1))
        pos = t0 / self.dt
        i = int(pos)
        w = pos - i
        end = i + step * n_steps + 1
        lo = self._padded[i:end:step]
        hi = self._padded[i + 1 : end + 1 : step]
        rows = lo * (1.0 - w) + hi * w
        return rows[:, 0:3], rows[:, 3:6]

    def _rows(self, t: FloatArray) -> FloatArray:
        pos = t / self.dt
        idx = np.clip(np.floor(pos).astype(np.int64), 0, self._n - 2)
        w = np.clip(pos - idx, 0.0, 1.0)[:, None]
        rows = self.table[idx] * (1.0 - w) + self.table[idx + 1] * w
        after = t >= self.duration
        if np.any(after):
            rows[after] = self._held
        before = t <= 0.0
        if np.any(before):
            rows[before] = self.table[0]
        return rows

    def point(self, t: float) -> tuple[float, float, float, float, float]:
        """Scalar fast path for the 1 kHz loop: (x, y, α, θ̇_R, θ̇_L) at time ``t``."""
        if t >= self.duration - self.dt:
            r = self._held
            return float(r[0]), float(r[1]), float(r[2]), 0.0, 0.0
        pos = t / self.dt if t > 0.0 else 0.0
        i = int(pos)
        w = pos - i
        a, b = self._tab_list[i], self._tab_list[i + 1]
        u = 1.0 - w
        return (
            a[0] * u + b[0] * w,
            a[1] * u + b[1] * w,
            a[2] * u + b[2] * w,
            a[6] * u + b[6] * w,
            a[7] * u + b[7] * w,
        )

    @property
    def start_pose(self) -> FloatArray:
        """Reference pose at t = 0."""
        return self.table[0, 0:3].copy()


def lemniscate_path(params: LemniscateParams | None = None) -> ReferencePath:
    """Build the lemniscate reference (see :class:`LemniscateParams`)."""
    p = params if params is not None else LemniscateParams()
    curve = p.curve()
    lap = curve.lap_length
    total = p.laps * lap
    n_s = max(2, math.ceil(total / p.ds) + 1)
    s = np.linspace(0.0, total, n_s)
    x, y, dx, dy, ddx, ddy = curve.local_geometry(curve.sigma(s))
    alpha = np.unwrap(np.arctan2(dy, dx))
    kappa = (dx * ddy - dy * ddx) / np.hypot(dx, dy) ** 3
    # Speed profile: curvature limit, then acceleration-limited passes from/to standstill.
    r, c = p.wheel_radius, p.half_track
    v_lim = np.minimum(p.cruise_speed, p.max_wheel_speed * r / (1.0 + c * np.abs(kappa)))
    v = v_lim.copy()
    v[0] = 0.0
    ds = float(s[1] - s[0])
    two_a_ds = 2.0 * p.max_accel * ds
    vf = v.tolist()
    for i in range(1, n_s):  # forward pass (one-time build, O(n))
        vf[i] = min(vf[i], math.sqrt(vf[i - 1] ** 2 + two_a_ds))
    vf[-1] = 0.0
    for i in range(n_s - 2, -1, -1):
        vf[i] = min(vf[i], math.sqrt(vf[i + 1] ** 2 + two_a_ds))
    v = np.asarray(vf)
    seg_dt = ds / np.maximum(0.5 * (v[1:] + v[:-1]), 1e-9)
    t_s = np.concatenate([[0.0], np.cumsum(seg_dt)])
    duration = float(t_s[-1])
    n_t = math.ceil(duration / p.dt_table) + 1
    t = np.arange(n_t) * p.dt_table
    s_t = np.interp(t, t_s, s)
    v_t = np.interp(s_t, s, v)
    al_t = np.interp(s_t, s, alpha)
    ka_t = np.interp(s_t, s, kappa)
    cx, cy = curve.center
    x_t = np.interp(s_t, s, x) + cx
    y_t = np.interp(s_t, s, y) + cy
    w_t = ka_t * v_t
    table = np.stack(
        [
            x_t,
            y_t,
            al_t,
            v_t * np.cos(al_t),
            v_t * np.sin(al_t),
            w_t,
            (v_t + c * w_t) / r,
            (v_t - c * w_t) / r,
        ],
        axis=1,
    )
    poses = np.column_stack([x + cx, y + cy, alpha])
    return ReferencePath(t, table, lap, total, s, poses)
