"""Planar SE(2) kinematics of the 6,000 kg four-wheel skid-steer robot (ẋ = Ad_G·J·θ̇) and
the simulated robot with the skid-steer realities the controller does not model:
per-side longitudinal slip, lateral drift in turns, and turning resistance on the drives."""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from control_loop.kinematics import SkidSteerKinematics
from control_loop.plant import FloatArray, as_finite_vector, check_dt
from control_loop.terrain import Terrain, ground
from vslam.errors import ControlError

__all__ = [
    "RobotParams",
    "SkidSteerRobot",
    "body_twist",
    "se2_rate",
    "turning_tightness",
    "wheel_jacobian",
]


@dataclass(frozen=True)
class RobotParams:
    """Geometry and load model of the robot. Defaults fit a 6,000 kg four-wheel skid-steer
    off-road machine: 1.0 m diameter off-road tyres (r = 0.5 m) and a 1.8 m track (c = 0.9 m,
    half the lateral wheel spacing), 1.8 m wheelbase. With the NMPC's 0 ≤ θ̇ ≤ 0.8 rad/s this
    gives ≤ 0.4 m/s, i.e. a ~50 m lemniscate lap in about 3 minutes as in the paper.

    The drive load is normalised to the drive's rated load torque (1.0 = rated):
    ``rolling_load`` (asphalt's; the terrain scales it, see
    :func:`control_loop.terrain.rolling_factor`) on both sides, plus ± ``turn_load_gain`` ×
    the signed turning tightness (θ̇_R − θ̇_L) / (|θ̇_R| + |θ̇_L|) (0 straight, ±1 spinning on
    the spot; it equals c·κ for a path of curvature κ) on the outer/inner side, clipped to
    ±``max_load``. Skid steering must scrub the tyres sideways to turn: the resisting yaw
    moment loads the outer drive far more than straight driving and back-drives the inner
    one, which must then brake. (Loading both sides alike would be a positive feedback: a
    lagging inner wheel would raise the load that slows it further.)"""

    wheel_radius: float = 0.5
    half_track: float = 0.9
    mass: float = 6000.0
    wheelbase: float = 1.8
    rolling_load: float = 0.12
    turn_load_gain: float = 1.2
    max_load: float = 1.0
    speed_eps: float = 0.05

    def __post_init__(self) -> None:
        for name in ("wheel_radius", "half_track", "mass", "wheelbase", "speed_eps"):
            val = getattr(self, name)
            if not (np.isfinite(val) and val > 0.0):
                raise ControlError(f"RobotParams.{name}: expected a finite value > 0, got {val}")
        for name in ("rolling_load", "turn_load_gain", "max_load"):
            val = getattr(self, name)
            if not (np.isfinite(val) and val >= 0.0):
                raise ControlError(f"RobotParams.{name}: expected a finite value >= 0, got {val}")

    @functools.cached_property
    def kinematics(self) -> SkidSteerKinematics:
        """The skid-steer equations on this robot's geometry (the one source of r and c)."""
        return SkidSteerKinematics(self.wheel_radius, self.half_track)


def wheel_jacobian(params: RobotParams) -> FloatArray:
    """J (3, 2) mapping θ̇ = (θ̇_R, θ̇_L) to the body twist (v_x, v_y, ω):
    J = r/2 · [[1, 1], [0, 0], [1/c, −1/c]]."""
    return params.kinematics.jacobian()


def body_twist(theta_dot: FloatArray, params: RobotParams) -> FloatArray:
    """Body twist (v, 0, ω) for wheel speeds ``theta_dot`` (..., 2) (rad/s), vectorised."""
    return params.kinematics.twist(theta_dot)


def se2_rate(pose: FloatArray, theta_dot: FloatArray, params: RobotParams) -> FloatArray:
    """ẋ = Ad_G · J · θ̇ for pose (x, y, α): (v cos α, v sin α, ω). Works on (..., 3) poses."""
    return params.kinematics.se2_rate(pose, theta_dot)


def turning_tightness(theta_dot: FloatArray, speed_eps: float = 0.05) -> FloatArray:
    """|θ̇_R − θ̇_L| / (|θ̇_R| + |θ̇_L| + eps) in [0, 1): 0 straight, → 1 spinning on the spot."""
    td = np.asarray(theta_dot, dtype=np.float64)
    return np.abs(td[..., 0] - td[..., 1]) / (np.abs(td[..., 0]) + np.abs(td[..., 1]) + speed_eps)


class SkidSteerRobot:
    """The simulated robot: RK4 integration of the kinematics with terrain slip (effective
    wheel speed θ̇_i(1 − s_i)) and outward lateral drift v_y = −k·v·ω, slip sampled at the
    pose at the start of each step. Heading α is kept continuous (not wrapped).
    Satisfies :class:`control_loop.plant.Plant` (u = actual wheel speeds, observation = pose)."""

    def __init__(
        self,
        params: RobotParams,
        terrain: Terrain,
        seed: int = 0,
        pose: FloatArray | None = None,
    ) -> None:
        self.params = params
        self.terrain = terrain
        self.seed = seed
        self._rng = np.random.default_rng(seed)
        self.pose: FloatArray = (
            np.zeros(3) if pose is None else as_finite_vector(pose, 3, "pose").copy()
        )
        self.last_slip: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._ground_xy: tuple[float, float] | None = None
        self._ground: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
        self._kin = params.kinematics

    def reset(self, pose: FloatArray) -> None:
        """Place the robot at ``pose`` (x, y, α)."""
        self.pose = as_finite_vector(pose, 3, "pose").copy()

    def observe(self) -> FloatArray:
        """True pose (a copy)."""
        return self.pose.copy()

    def _ground_here(self) -> tuple[float, float, float, float]:
        """Slip, drift gain and rolling factor at the current pose, evaluated once per pose
        (the 1 kHz loop asks for the load and then the twist at the same pose)."""
        xy = (float(self.pose[0]), float(self.pose[1]))
        if xy != self._ground_xy:
            self._ground = ground(self.terrain, self.pose[:2])
            self._ground_xy = xy
        return self._ground

    def effective_twist(self, theta_dot: FloatArray) -> FloatArray:
        """Body twist (v, v_y, ω) actually achieved at the current pose under terrain slip."""
        return np.array(self._twist_here(float(theta_dot[0]), float(theta_dot[1])))

    def _twist_here(self, wr: float, wl: float) -> tuple[float, float, float]:
        """(v, v_y, ω) at the current pose as floats (records the slip it used)."""
        s_r, s_l, k_drift, _ = self._ground_here()
        self.last_slip = (s_r, s_l, k_drift)
        return self._kin.twist_floats(wr, wl, s_r, s_l, k_drift)

    def step(self, u: FloatArray, dt: float) -> FloatArray:
        """Advance by ``dt`` s under actual wheel speeds ``u`` = (θ̇_R, θ̇_L) rad/s; returns
        the new pose (a copy)."""
        theta_dot = as_finite_vector(u, 2, "theta_dot_actual")
        dt = check_dt(dt)
        v, vy, w = self._twist_here(float(theta_dot[0]), float(theta_dot[1]))
        x, y, a = self.pose.tolist()
        self.pose = np.array(self._kin.rk4_floats(x, y, a, v, vy, w, dt))
        return self.pose.copy()

    def turning_load(self, theta_dot: FloatArray) -> FloatArray:
        """Normalised drive loads (2,) (R, L) for wheel speeds ``theta_dot`` (1.0 = the
        drive's rated load torque, negative = the ground drives the wheel): the rolling share
        on both sides (× the terrain's rolling factor at the current pose) plus the
        skid-steer turning-resistance moment, which loads the outer
        side and back-drives the inner side (its drive must brake) in proportion to the
        signed turning tightness (θ̇_R − θ̇_L) / (|θ̇_R| + |θ̇_L| + eps)."""
        td = np.asarray(theta_dot, dtype=np.float64)
        if not np.all(np.isfinite(td)):
            raise ControlError(f"theta_dot: expected finite values, got {td.tolist()}")
        p = self.params
        signed = float(td[0] - td[1]) / (abs(float(td[0])) + abs(float(td[1])) + p.speed_eps)
        m = p.turn_load_gain * signed
        lim = p.max_load
        roll = p.rolling_load * self._ground_here()[3]
        return np.array([min(max(roll + m, -lim), lim), min(max(roll - m, -lim), lim)])
