"""Robot kinematics against closed-form arcs and the skid-steer realities (slip, drift, load)."""

from __future__ import annotations

import numpy as np
import pytest

from control_loop.plant import Plant
from control_loop.robot import (
    RobotParams,
    SkidSteerRobot,
    body_twist,
    se2_rate,
    wheel_jacobian,
)
from control_loop.terrain import IdealTerrain, SoftSoil
from vslam.errors import ControlError


def test_jacobian_matches_paper() -> None:
    p = RobotParams(wheel_radius=0.4, half_track=0.8)
    J = wheel_jacobian(p)
    assert J.shape == (3, 2)
    np.testing.assert_allclose(J, 0.2 * np.array([[1, 1], [0, 0], [1 / 0.8, -1 / 0.8]]))
    tw = body_twist(np.array([[1.0, 1.0], [1.0, -1.0]]), p)
    np.testing.assert_allclose(tw, [[0.4, 0.0, 0.0], [0.0, 0.0, 0.4 / 0.8]])


def test_se2_rate_rotates_twist() -> None:
    p = RobotParams()
    rate = se2_rate(np.array([0.0, 0.0, np.pi / 2]), np.array([0.6, 0.6]), p)
    np.testing.assert_allclose(rate, [0.0, 0.3, 0.0], atol=1e-12)


@pytest.mark.parametrize("td", [(0.7, 0.5), (0.3, 0.8), (0.4, -0.4)])
def test_constant_wheel_speeds_trace_closed_form_arc(td: tuple[float, float]) -> None:
    p = RobotParams()
    r, c = p.wheel_radius, p.half_track
    robot = SkidSteerRobot(p, IdealTerrain(), pose=np.array([1.0, -2.0, 0.3]))
    dt, n = 0.01, 1000
    for _ in range(n):
        robot.step(np.array(td), dt)
    t = dt * n
    v = r * (td[0] + td[1]) / 2
    w = r * (td[0] - td[1]) / (2 * c)
    R = c * (td[0] + td[1]) / (td[0] - td[1])  # signed radius from the formula
    np.testing.assert_allclose(v / w, R, rtol=1e-12)
    a0 = 0.3
    expected = np.array(
        [
            1.0 + R * (np.sin(a0 + w * t) - np.sin(a0)),
            -2.0 - R * (np.cos(a0 + w * t) - np.cos(a0)),
            a0 + w * t,
        ]
    )
    np.testing.assert_allclose(robot.pose, expected, atol=1e-9)


def test_slip_slows_and_drift_pushes_outward() -> None:
    p = RobotParams()
    ideal = SkidSteerRobot(p, IdealTerrain())
    soft = SkidSteerRobot(p, SoftSoil(seed=3))
    for _ in range(500):
        ideal.step(np.array([0.8, 0.8]), 0.01)
        soft.step(np.array([0.8, 0.8]), 0.01)
    assert soft.pose[0] < ideal.pose[0] * 0.96  # >= 5 % slip
    # left turn: drift points to the right of the body (negative body y)
    soft2 = SkidSteerRobot(p, SoftSoil(seed=3))
    tw = soft2.effective_twist(np.array([0.8, 0.4]))
    assert tw[2] > 0 and tw[1] < 0


def test_turning_load_loads_the_outer_side_and_back_drives_the_inner() -> None:
    p = RobotParams()
    robot = SkidSteerRobot(p, IdealTerrain())
    straight = robot.turning_load(np.array([0.6, 0.6]))
    gentle = robot.turning_load(np.array([0.65, 0.55]))  # right faster: a left turn
    tight = robot.turning_load(np.array([0.8, 0.2]))
    np.testing.assert_allclose(straight, p.rolling_load)
    # outer (right) side loaded more the tighter the turn, inner side relieved by as much
    assert straight[0] < gentle[0] < tight[0] <= p.max_load
    assert tight[1] < gentle[1] < straight[1]
    np.testing.assert_allclose(tight.sum(), 2 * p.rolling_load)  # a pure yaw moment
    # signed tightness (0.8 - 0.2) / (1.0 + eps) scaled by the gain, analytically
    m = p.turn_load_gain * 0.6 / (1.0 + p.speed_eps)
    np.testing.assert_allclose(tight, [p.rolling_load + m, p.rolling_load - m])
    # mirror turn swaps the sides
    np.testing.assert_allclose(robot.turning_load(np.array([0.2, 0.8])), tight[::-1])


def test_robot_is_a_plant_and_rejects_bad_input() -> None:
    robot = SkidSteerRobot(RobotParams(), IdealTerrain())
    assert isinstance(robot, Plant)
    with pytest.raises(ControlError, match="theta_dot_actual"):
        robot.step(np.array([np.nan, 0.0]), 0.01)
    with pytest.raises(ControlError, match="dt"):
        robot.step(np.array([0.1, 0.0]), 0.0)
    with pytest.raises(ControlError, match="wheel_radius"):
        RobotParams(wheel_radius=-1.0)


def test_soft_soil_scales_the_rolling_share_of_the_load() -> None:
    p = RobotParams()
    soil = SoftSoil(seed=3)
    robot = SkidSteerRobot(p, soil, pose=np.array([2.0, 1.0, 0.0]))
    factor = soil.rolling_factor(robot.pose[:2])
    np.testing.assert_allclose(robot.turning_load(np.array([0.6, 0.6])), p.rolling_load * factor)
    gentle = robot.turning_load(np.array([0.65, 0.55]))  # unclipped: a pure yaw moment on top
    np.testing.assert_allclose(gentle.sum(), 2 * p.rolling_load * factor)
