"""The skid-steer kinematics, once: wheel speeds θ̇ = (θ̇_R, θ̇_L) → body twist (v, v_y, ω)
with per-side slip and lateral drift, and its integration into the SE(2) pose (x, y, α).

numpy / plain-float forms serve the plant, the pose monitor and the cost evaluation; CasADi
forms (imported lazily, so ``import control_loop.robot`` stays cheap) serve the NMPC model.
Every form evaluates the same expressions in the same order, so they agree to rounding:
v = (r/2)(θ̇_R(1 − s_R) + θ̇_L(1 − s_L)), ω = (r/(2c))(θ̇_R(1 − s_R) − θ̇_L(1 − s_L)),
v_y = −k·v·ω (outward drift in turns), ẋ = Ad_G·(v, v_y, ω)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from control_loop.plant import FloatArray
from vslam.errors import ControlError

if TYPE_CHECKING:
    import casadi as ca

__all__ = ["SkidSteerKinematics"]


@dataclass(frozen=True)
class SkidSteerKinematics:
    """Geometry (wheel radius r, half track c, metres) and the equations on it. ``kv`` = r/2
    and ``kw`` = r/(2c) are the twist gains, kept as attributes for the 1 kHz loops."""

    wheel_radius: float
    half_track: float
    kv: float = field(init=False, repr=False, compare=False)
    kw: float = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name in ("wheel_radius", "half_track"):
            val = getattr(self, name)
            if not (np.isfinite(val) and val > 0.0):
                raise ControlError(f"kinematics {name}: expected a finite value > 0, got {val}")
        object.__setattr__(self, "kv", 0.5 * self.wheel_radius)
        object.__setattr__(self, "kw", 0.5 * self.wheel_radius / self.half_track)

    # ------------------------------------------------------------------ numpy / floats
    def jacobian(self) -> FloatArray:
        """J (3, 2) mapping θ̇ to the body twist: J = r/2 · [[1, 1], [0, 0], [1/c, −1/c]]."""
        r, c = self.wheel_radius, self.half_track
        return 0.5 * r * np.array([[1.0, 1.0], [0.0, 0.0], [1.0 / c, -1.0 / c]])

    def twist(
        self, theta_dot: ArrayLike, slip: ArrayLike = (0.0, 0.0), drift: float = 0.0
    ) -> FloatArray:
        """Body twist (..., 3) = (v, v_y, ω) for wheel speeds (..., 2) (rad/s) under per-side
        slip (s_R, s_L) and drift gain k (s), vectorised."""
        td = np.asarray(theta_dot, dtype=np.float64)
        s = np.asarray(slip, dtype=np.float64)
        er, el = td[..., 0] * (1.0 - s[..., 0]), td[..., 1] * (1.0 - s[..., 1])
        v, w = self.kv * (er + el), self.kw * (er - el)
        return np.stack([v, -drift * v * w, w], axis=-1)

    def twist_floats(
        self, wr: float, wl: float, s_r: float = 0.0, s_l: float = 0.0, drift: float = 0.0
    ) -> tuple[float, float, float]:
        """:meth:`twist` on plain floats (the 1 kHz plant step), same expressions."""
        er, el = wr * (1.0 - s_r), wl * (1.0 - s_l)
        v, w = self.kv * (er + el), self.kw * (er - el)
        return v, -drift * v * w, w

    def wheel_speeds(self, v: ArrayLike, w: ArrayLike) -> FloatArray:
        """Inverse (J⁺): wheel speeds (..., 2) = ((v + cω)/r, (v − cω)/r) for a twist (v, ω)."""
        v_, w_ = np.asarray(v, dtype=np.float64), np.asarray(w, dtype=np.float64)
        r, c = self.wheel_radius, self.half_track
        return np.stack([(v_ + c * w_) / r, (v_ - c * w_) / r], axis=-1)

    def wheel_speeds_for_rates(self, poses: ArrayLike, rates: ArrayLike) -> FloatArray:
        """J⁺ of pose rates (..., 3) at poses (..., 3): the body twist v = ẋ cos α + ẏ sin α,
        ω = α̇, then :meth:`wheel_speeds` (the lateral rate is dropped: skid-steer has none)."""
        a = np.asarray(poses, dtype=np.float64)[..., 2]
        r = np.asarray(rates, dtype=np.float64)
        return self.wheel_speeds(r[..., 0] * np.cos(a) + r[..., 1] * np.sin(a), r[..., 2])

    def se2_rate(self, pose: ArrayLike, theta_dot: ArrayLike) -> FloatArray:
        """ẋ = Ad_G·J·θ̇ = (v cos α, v sin α, ω) for poses (..., 3), no slip, vectorised."""
        a = np.asarray(pose, dtype=np.float64)[..., 2]
        tw = self.twist(theta_dot)
        return np.stack([tw[..., 0] * np.cos(a), tw[..., 0] * np.sin(a), tw[..., 2]], axis=-1)

    @staticmethod
    def rk4_floats(
        x: float, y: float, a: float, v: float, vy: float, w: float, dt: float
    ) -> tuple[float, float, float]:
        """One RK4 step of the pose under a body twist (v, v_y, ω) held over ``dt``. Only α
        enters the right-hand side, so the four stages reduce to α, α + ωdt/2, α + ωdt."""
        cos, sin = math.cos, math.sin
        a2 = a + 0.5 * dt * w
        a4 = a + dt * w
        c1, s1 = cos(a), sin(a)
        c2, s2 = cos(a2), sin(a2)
        c4, s4 = cos(a4), sin(a4)
        cm, sm = (c1 + 4.0 * c2 + c4) / 6.0, (s1 + 4.0 * s2 + s4) / 6.0
        return x + dt * (v * cm - vy * sm), y + dt * (v * sm + vy * cm), a4

    def rk4(self, pose: ArrayLike, theta_dot: ArrayLike, dt: float) -> FloatArray:
        """:meth:`rk4_floats` for one pose (3,) under wheel speeds (2,), no slip."""
        x, y, a = (float(q) for q in np.asarray(pose, dtype=np.float64))
        td = np.asarray(theta_dot, dtype=np.float64)
        v, vy, w = self.twist_floats(float(td[0]), float(td[1]))
        return np.array(self.rk4_floats(x, y, a, v, vy, w, dt))

    @staticmethod
    def euler_floats(
        x: float, y: float, a: float, v: float, w: float, dt: float
    ) -> tuple[float, float, float]:
        """One explicit Euler step of the pose under (v, ω) (dead reckoning at 1 kHz)."""
        return x + dt * v * math.cos(a), y + dt * v * math.sin(a), a + dt * w

    # ------------------------------------------------------------------ CasADi
    def rate_casadi(self, x: ca.SX, u: ca.SX) -> ca.SX:
        """ẋ = (v cos α, v sin α, ω) as a CasADi expression of state x (3) and θ̇ u (2)."""
        import casadi as ca

        v = self.kv * (u[0] + u[1])
        w = self.kw * (u[0] - u[1])
        return ca.vertcat(v * ca.cos(x[2]), v * ca.sin(x[2]), w)

    def rk4_casadi(self, x: ca.SX, u: ca.SX, dt: float) -> ca.SX:
        """One classical RK4 step of :meth:`rate_casadi` with θ̇ held over ``dt``."""
        k1 = self.rate_casadi(x, u)
        k2 = self.rate_casadi(x + 0.5 * dt * k1, u)
        k3 = self.rate_casadi(x + 0.5 * dt * k2, u)
        k4 = self.rate_casadi(x + dt * k3, u)
        return x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
