"""control_loop.plant: the shared value types and validators (``SideSpeeds``,
``as_finite_vector``, ``check_dt``) and the ``Plant`` protocol's contract, checked on the
library's plants driven only through that interface against closed-form motion."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control_loop.actuator import DrivePair, DrivePlant
from control_loop.plant import Plant, SideSpeeds, as_finite_vector, check_dt
from control_loop.robot import RobotParams, SkidSteerRobot
from control_loop.terrain import IdealTerrain
from vslam.errors import ControlError


def _run(plant: Plant, u: np.ndarray, dt: float, n: int) -> np.ndarray:
    """Drive any Plant through its protocol only, as the simulator does."""
    obs = plant.observe()
    for _ in range(n):
        obs = plant.step(u, dt)
    return obs


def test_side_speeds_array_is_right_then_left_float64() -> None:
    """SideSpeeds.as_array keeps the (right, left) order every control_loop user relies on."""
    arr = SideSpeeds(right=1, left=-2).as_array()
    assert arr.dtype == np.float64
    assert arr.tolist() == [1.0, -2.0]


def test_as_finite_vector_accepts_valid_input_as_float64() -> None:
    """A list of ints of the right length comes back as float64 with the same values."""
    out = as_finite_vector([1, 2, 3], 3, "pose")
    assert out.dtype == np.float64 and out.shape == (3,)
    np.testing.assert_array_equal(out, [1.0, 2.0, 3.0])


@pytest.mark.parametrize(
    ("value", "match"),
    [
        ([1.0, 2.0], r"pose: expected shape \(3,\), got \(2,\)"),
        ([[1.0, 2.0, 3.0]], r"pose: expected shape \(3,\), got \(1, 3\)"),
        (5.0, r"pose: expected shape \(3,\), got \(\)"),
        ([1.0, float("nan"), 3.0], "pose: expected finite values"),
        ([1.0, 2.0, -float("inf")], "pose: expected finite values"),
    ],
)
def test_as_finite_vector_rejects_wrong_shape_and_non_finite(value: object, match: str) -> None:
    """Wrong shapes (2-D, scalar, short) and NaN/Inf raise a ControlError naming the input."""
    with pytest.raises(ControlError, match=match):
        as_finite_vector(value, 3, "pose")


def test_check_dt_accepts_positive_finite_and_rejects_the_rest() -> None:
    """check_dt returns a float for dt > 0 and rejects 0, negatives, NaN and Inf by name."""
    assert check_dt(np.float32(0.5)) == 0.5 and isinstance(check_dt(1), float)
    for bad in (0.0, -1e-3, float("nan"), float("inf")):
        with pytest.raises(ControlError, match="step: expected a finite time step > 0"):
            check_dt(bad, name="step")


def test_plant_protocol_is_structural() -> None:
    """Any object with step and observe is a Plant; one missing observe is not."""

    class Integrator:
        def __init__(self) -> None:
            self.x = np.zeros(1)

        def step(self, u: np.ndarray, dt: float) -> np.ndarray:
            self.x = self.x + dt * u
            return self.x.copy()

        def observe(self) -> np.ndarray:
            return self.x.copy()

    class StepOnly:
        def step(self, u: np.ndarray, dt: float) -> np.ndarray:
            return u

    assert isinstance(Integrator(), Plant)
    assert not isinstance(StepOnly(), Plant)


@pytest.mark.parametrize(
    "make",
    [
        lambda: SkidSteerRobot(RobotParams(), IdealTerrain(), pose=np.array([1.0, 2.0, 0.5])),
        lambda: DrivePlant(DrivePair(seed=0), load=(0.1, 0.1)),
    ],
    ids=["robot", "drive"],
)
def test_library_plants_return_fresh_observations(make: object) -> None:
    """Protocol contract: observe() has no side effects and returns a copy, and step()'s
    return equals the next observe(); mutating a returned array must not move the plant."""
    plant = make()  # type: ignore[operator]
    u = np.array([0.5, 0.3]) if isinstance(plant, SkidSteerRobot) else np.array([800.0, 900.0])
    first = plant.observe()
    np.testing.assert_array_equal(plant.observe(), first)  # no side effect
    stepped = plant.step(u, 0.01)
    saved = stepped.copy()
    np.testing.assert_array_equal(plant.observe(), saved)
    stepped += 100.0
    obs = plant.observe()
    obs -= 7.0
    np.testing.assert_array_equal(plant.observe(), saved)


def test_robot_through_the_plant_interface_spins_in_place_exactly() -> None:
    """Opposite wheel speeds: the body twist is (0, 0, ω) with ω = r·2θ̇/(2c), so through
    the Plant interface x, y stay put and α grows by exactly ω·t (closed form)."""
    p = RobotParams()
    robot = SkidSteerRobot(p, IdealTerrain(), pose=np.array([3.0, -1.0, 0.2]))
    th = 0.6
    pose = _run(robot, np.array([th, -th]), 0.05, 200)
    w = p.wheel_radius * (2 * th) / (2 * p.half_track)  # r(θ̇_R − θ̇_L)/(2c)
    np.testing.assert_allclose(pose, [3.0, -1.0, 0.2 + w * 10.0], atol=1e-12)


def test_robot_through_the_plant_interface_follows_the_constant_twist_arc() -> None:
    """Constant wheel speeds give a circle of radius v/ω; a coarse dt = 0.1 s (RK4's error
    O(dt⁴)) must still land on the closed-form arc endpoint to 1e-6 m after a quarter turn."""
    p = RobotParams()
    u = np.array([0.8, 0.4])
    v = p.wheel_radius * (u[0] + u[1]) / 2  # 0.3 m/s
    w = p.wheel_radius * (u[0] - u[1]) / (2 * p.half_track)  # 1/9 rad/s
    t = (math.pi / 2) / w
    n = 100
    pose = _run(SkidSteerRobot(p, IdealTerrain()), u, t / n, n)
    R = v / w  # 2.7 m; a quarter turn from the origin heading +x ends at (R, R, π/2)
    np.testing.assert_allclose(pose, [R, R, math.pi / 2], atol=1e-6)
