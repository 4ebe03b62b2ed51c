"""Robot paths on the ground plane: figure-eight lemniscate, straight line and rounded square.

Each path is driven at constant speed along its arc length and sampled at the camera rate;
:class:`RobotPath` holds the SE(2) base poses and derives base and left-camera trajectories.
The lemniscate is the paper's reference path: 19 m long (x), 10 m wide (y), two laps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike

from vslam.arrays import F64
from vslam.errors import SequenceError
from vslam.io.synthetic.rig import CameraMount, camera_poses_from_robot, robot_poses
from vslam.trajectory import Trajectory

__all__ = [
    "PATH_NAMES",
    "Curve",
    "Lemniscate",
    "RobotPath",
    "RoundedSquare",
    "StraightLine",
    "lemniscate",
    "make_path",
    "site_xy",
    "square_loop",
    "straight",
]


#: Names accepted by :func:`make_path` (and as ``synthetic:NAME`` URIs).
PATH_NAMES = ("lemniscate", "square-loop", "straight")
#: Most frames a path may have (about 28 h at 20 Hz): a URI like ``laps=1000&speed=0.01`` would
#: otherwise allocate its billions of poses before anything is checked.
MAX_PATH_SAMPLES = 2_000_000


class Curve(Protocol):
    """A closed or open planar curve parametrised by arc length ``s`` ∈ [0, lap_length]."""

    lap_length: float
    closed: bool

    def evaluate(self, s: F64) -> tuple[F64, F64, F64]:
        """(x, y, heading) at arc lengths ``s`` (vectorised)."""
        ...


@dataclass(frozen=True)
class Lemniscate:
    """Lemniscate of Gerono ``x = cx + L/2·sin σ``, ``y = cy + W/2·sin 2σ`` re-parametrised by
    arc length: the one definition of the paper's path, for synthetic sequences (centred at the
    origin) and for the closed loop's reference (``control_loop.reference``, centred on its site).

    It starts at the crossing point ``center``; each lap passes the crossing twice. ``samples``
    is the size of the σ grid of the arc-length table (its trapezoid error is ~1e-7 m at the
    default, ~1e-9 m at the closed loop's 400 001).
    """

    length: float = 19.0
    width: float = 10.0
    closed: bool = True
    center: tuple[float, float] = (0.0, 0.0)
    samples: int = 40001
    _table: tuple[F64, F64] = field(init=False, repr=False)
    lap_length: float = field(init=False)

    def __post_init__(self) -> None:
        sig = np.linspace(0.0, 2.0 * math.pi, self.samples)
        dx, dy = self._deriv(sig)
        speed = np.hypot(dx, dy)
        arc = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(sig))])
        object.__setattr__(self, "_table", (arc, sig))
        object.__setattr__(self, "lap_length", float(arc[-1]))

    def _deriv(self, sig: F64) -> tuple[F64, F64]:
        return 0.5 * self.length * np.cos(sig), self.width * np.cos(2.0 * sig)

    def sigma(self, s: F64) -> F64:
        """Curve parameter σ at arc lengths ``s`` ≥ 0 over any number of laps (σ grows 2π a lap)."""
        arc, sig_tab = self._table
        laps_done = np.floor(s / self.lap_length)
        return np.interp(s - laps_done * self.lap_length, arc, sig_tab) + 2.0 * np.pi * laps_done

    def local_geometry(self, sig: F64) -> tuple[F64, F64, F64, F64, F64, F64]:
        """x, y (about ``center``), their first and second derivatives in σ at ``sig``."""
        a, w = 0.5 * self.length, 0.5 * self.width
        dx, dy = self._deriv(sig)
        return (a * np.sin(sig), w * np.sin(2.0 * sig), dx, dy,
                -a * np.sin(sig), -2.0 * self.width * np.sin(2.0 * sig))

    def evaluate(self, s: F64) -> tuple[F64, F64, F64]:
        """(x, y, heading) at arc lengths ``s`` within one lap."""
        arc, sig_tab = self._table
        sig = np.interp(s, arc, sig_tab)
        x = 0.5 * self.length * np.sin(sig) + self.center[0]
        y = 0.5 * self.width * np.sin(2.0 * sig) + self.center[1]
        dx, dy = self._deriv(sig)
        return x, y, np.arctan2(dy, dx)


@dataclass(frozen=True)
class StraightLine:
    """Straight drive along +x from the origin."""

    lap_length: float = 30.0
    closed: bool = False

    def evaluate(self, s: F64) -> tuple[F64, F64, F64]:
        """(x, y, heading) at arc lengths ``s``."""
        s = np.asarray(s, dtype=np.float64)
        return s.copy(), np.zeros_like(s), np.zeros_like(s)


@dataclass(frozen=True)
class RoundedSquare:
    """Square loop of side ``side`` centred on the origin with circular corners of ``radius``.

    Starts at the middle of the bottom side heading +x and turns left (counter-clockwise).
    """

    side: float = 10.0
    radius: float = 2.0
    closed: bool = True
    lap_length: float = field(init=False)

    def __post_init__(self) -> None:
        if not 0 < self.radius <= self.side / 2:
            raise SequenceError(f"square-loop corner radius must be in (0, side/2], got "
                                f"{self.radius} for side {self.side}")
        straight = self.side - 2 * self.radius
        object.__setattr__(self, "lap_length", 4 * straight + 2 * math.pi * self.radius)

    def evaluate(self, s: F64) -> tuple[F64, F64, F64]:
        """(x, y, heading) at arc lengths ``s`` within one lap."""
        s = np.asarray(s, dtype=np.float64)
        a, r = self.side / 2.0, self.radius
        ls = self.side - 2 * r
        arc = 0.5 * math.pi * r
        seg = ls + arc
        # Shift so s = 0 is mid bottom side: the first half straight is ls/2 long.
        u = np.mod(s + 0.5 * ls, 4 * seg)
        k = np.floor(u / seg).astype(int) % 4
        w = u - k * seg
        on_line = w < ls
        # Local frame of side k: start point and heading.
        head0 = k * (0.5 * math.pi)
        # Start of side k (bottom: (-a + r, -a) heading +x), rotated by k·90° about the origin.
        sx0, sy0 = -a + r, -a
        c0, s0 = np.cos(head0), np.sin(head0)
        px0 = c0 * sx0 - s0 * sy0
        py0 = s0 * sx0 + c0 * sy0
        # Along the straight part.
        xl = px0 + c0 * w
        yl = py0 + s0 * w
        # Along the arc: centre is r to the left of the straight's end.
        phi = (w - ls) / r
        ex, ey = px0 + c0 * ls, py0 + s0 * ls
        cxa, cya = ex - s0 * r, ey + c0 * r
        xa = cxa + r * np.sin(head0 + phi)
        ya = cya - r * np.cos(head0 + phi)
        x = np.where(on_line, xl, xa)
        y = np.where(on_line, yl, ya)
        heading = np.where(on_line, head0, head0 + phi)
        return x, y, np.arctan2(np.sin(heading), np.cos(heading))


@dataclass(frozen=True, eq=False)
class RobotPath:
    """SE(2) robot base poses sampled at ``rate`` Hz while driving ``curve`` at ``speed`` m/s.

    ``timestamps``, ``x``, ``y``, ``yaw`` are (N,) arrays; :meth:`at` evaluates the same motion
    at any time (used for motion blur within an exposure).
    """

    name: str
    curve: Curve
    speed: float
    rate: float
    duration: float
    timestamps: F64 = field(init=False, repr=False)
    x: F64 = field(init=False, repr=False)
    y: F64 = field(init=False, repr=False)
    yaw: F64 = field(init=False, repr=False)

    def __post_init__(self) -> None:
        for what, val in (("speed", self.speed), ("rate", self.rate), ("duration", self.duration)):
            if not (math.isfinite(val) and val > 0):
                raise SequenceError(f"path {self.name!r}: {what} must be > 0, got {val}")
        n = math.floor(self.duration * self.rate + 1e-9) + 1
        if n > MAX_PATH_SAMPLES:  # each sample is a camera pose held in memory
            raise SequenceError(
                f"path {self.name!r}: {self.duration:.6g} s at {self.rate:g} Hz is {n} frames, "
                f"expected at most {MAX_PATH_SAMPLES} (shorten laps/duration or lower the rate)")
        t = np.arange(n, dtype=np.float64) / self.rate
        object.__setattr__(self, "timestamps", t)
        x, y, yaw = self.at(t)
        object.__setattr__(self, "x", x)
        object.__setattr__(self, "y", y)
        object.__setattr__(self, "yaw", np.unwrap(yaw))

    def __len__(self) -> int:
        return int(self.timestamps.shape[0])

    def at(self, t: ArrayLike) -> tuple[F64, F64, F64]:
        """(x, y, yaw) of the base at times ``t`` (s), vectorised."""
        s = self.speed * np.clip(np.asarray(t, dtype=np.float64), 0.0, None)
        if self.curve.closed:
            s = np.mod(s, self.curve.lap_length)
        return self.curve.evaluate(np.atleast_1d(s))

    @property
    def xy(self) -> F64:
        """(N,2) base positions."""
        return np.column_stack([self.x, self.y])

    @property
    def length(self) -> float:
        """Driven distance (m)."""
        return self.speed * float(self.timestamps[-1])

    def base_matrices(self) -> F64:
        """(N,4,4) base poses on the ground plane."""
        return robot_poses(self.x, self.y, self.yaw)

    def base_trajectory(self) -> Trajectory:
        """Robot base trajectory (z = 0, yaw only)."""
        return Trajectory.from_matrices(self.timestamps, self.base_matrices(), name="base")

    def camera_matrices(self, mount: CameraMount) -> F64:
        """(N,4,4) ``T_w_cleft`` for this path and mount."""
        return camera_poses_from_robot(self.x, self.y, self.yaw, mount)

    def camera_trajectory(self, mount: CameraMount) -> Trajectory:
        """Exact left-camera trajectory ``T_w_cleft``."""
        return Trajectory.from_matrices(self.timestamps, self.camera_matrices(mount),
                                        name="cam_left")


def site_xy(curve: Curve, n: int = 800) -> F64:
    """(n,2) points along one lap of ``curve``: the path a world is laid out around.

    Sequences of one name (any laps or duration) and a default :class:`SyntheticWorld` use
    this, so they all see the same world for a given seed.
    """
    x, y, _ = curve.evaluate(np.linspace(0.0, curve.lap_length, n))
    return np.column_stack([x, y])


def _duration(curve: Curve, laps: float, speed: float, duration: float | None, what: str) -> float:
    if duration is not None:
        return duration
    if not (math.isfinite(speed) and speed > 0):
        raise SequenceError(f"path {what!r}: speed must be > 0 m/s, got {speed}")
    if not (math.isfinite(laps) and laps > 0):
        raise SequenceError(f"path {what!r}: laps must be > 0, got {laps}")
    return laps * curve.lap_length / speed


def lemniscate(
    laps: float = 2.0, speed: float = 0.3, rate: float = 20.0, duration: float | None = None,
    length: float = 19.0, width: float = 10.0,
) -> RobotPath:
    """The paper's figure-eight, 19 m × 10 m, two laps at 0.3 m/s, sampled at 20 Hz."""
    curve = Lemniscate(length, width)
    return RobotPath("lemniscate", curve, speed, rate,
                     _duration(curve, laps, speed, duration, "lemniscate"))


def straight(
    distance: float = 30.0, speed: float = 0.3, rate: float = 20.0, duration: float | None = None,
) -> RobotPath:
    """A straight drive of ``distance`` m along +x."""
    if not (math.isfinite(distance) and distance > 0):
        raise SequenceError(f"path 'straight': distance must be > 0 m, got {distance}")
    curve = StraightLine(distance)
    return RobotPath("straight", curve, speed, rate,
                     _duration(curve, 1.0, speed, duration, "straight"))


def square_loop(
    side: float = 10.0, laps: float = 1.0, speed: float = 0.3, rate: float = 20.0,
    duration: float | None = None, radius: float = 2.0,
) -> RobotPath:
    """A square of side ``side`` m with rounded corners, driven counter-clockwise."""
    curve = RoundedSquare(side, min(radius, side / 2))
    return RobotPath("square-loop", curve, speed, rate,
                     _duration(curve, laps, speed, duration, "square-loop"))


def make_path(name: str, **kwargs: float | None) -> RobotPath:
    """Build a named path (:data:`PATH_NAMES`) with keyword options of that path's function."""
    makers = {"lemniscate": lemniscate, "straight": straight, "square-loop": square_loop}
    if name not in makers:
        raise SequenceError(f"unknown synthetic path {name!r}: expected one of "
                            f"{', '.join(PATH_NAMES)}")
    return makers[name](**kwargs)  # type: ignore[arg-type]
