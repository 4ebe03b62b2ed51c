"""The one skid-steer kinematics: its numpy and CasADi forms agree on random states and
inputs, analytic cases (straight line at r·θ̇, turn in place at r·θ̇/c, a circle of the
geometry's radius), slip and drift as the plant applies them, and every user takes its
geometry from the robot."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from control_loop.kinematics import SkidSteerKinematics
from control_loop.nmpc import NmpcParams
from control_loop.robot import RobotParams, SkidSteerRobot
from control_loop.terrain import IdealTerrain
from vslam.errors import ControlError

KIN = SkidSteerKinematics(wheel_radius=0.45, half_track=0.8)


def _casadi(kin: SkidSteerKinematics, dt: float) -> tuple[ca.Function, ca.Function]:
    x, u = ca.SX.sym("x", 3), ca.SX.sym("u", 2)
    rate = ca.Function("f", [x, u], [kin.rate_casadi(x, u)])
    step = ca.Function("F", [x, u], [kin.rk4_casadi(x, u, dt)])
    return rate, step


def test_numpy_and_casadi_forms_agree_on_random_states_and_inputs() -> None:
    rng = np.random.default_rng(7)
    poses = rng.uniform([-20.0, -20.0, -7.0], [20.0, 20.0, 7.0], (200, 3))
    wheels = rng.uniform(-1.5, 1.5, (200, 2))
    dt = 0.2
    rate, step = _casadi(KIN, dt)
    np_rates = KIN.se2_rate(poses, wheels)  # vectorised over the batch
    for pose, th, r_np in zip(poses, wheels, np_rates, strict=True):
        np.testing.assert_allclose(np.asarray(rate(pose, th)).ravel(), r_np, rtol=0, atol=1e-12)
        np.testing.assert_allclose(
            np.asarray(step(pose, th)).ravel(), KIN.rk4(pose, th, dt), rtol=0, atol=1e-12
        )


def test_equal_wheel_speeds_drive_straight_at_r_omega() -> None:
    w, a0, dt, n = 0.6, 0.7, 0.01, 500
    v, vy, om = KIN.twist_floats(w, w)
    assert (v, vy, om) == (pytest.approx(0.45 * w, abs=1e-15), 0.0, 0.0)
    pose = np.array([1.0, 2.0, a0])
    for _ in range(n):
        pose = KIN.rk4(pose, (w, w), dt)
    d = 0.45 * w * n * dt
    np.testing.assert_allclose(pose, [1.0 + d * math.cos(a0), 2.0 + d * math.sin(a0), a0],
                               atol=1e-12)


def test_opposite_wheel_speeds_turn_in_place_at_the_geometry_rate() -> None:
    w, dt, n = 0.5, 0.01, 300
    v, _, om = KIN.twist_floats(w, -w)
    assert v == 0.0
    assert om == pytest.approx(0.45 * w / 0.8, rel=1e-15)  # ω = r·θ̇/c
    x, u = ca.SX.sym("x", 3), ca.SX.sym("u", 2)
    step = ca.Function("F", [x, u], [KIN.rk4_casadi(x, u, dt)])
    s_np = s_ca = np.array([3.0, -1.0, 0.2])
    for _ in range(n):
        s_np = KIN.rk4(s_np, (w, -w), dt)
        s_ca = np.asarray(step(s_ca, [w, -w])).ravel()
    expected = [3.0, -1.0, 0.2 + 0.45 * w / 0.8 * n * dt]
    np.testing.assert_allclose(s_np, expected, atol=1e-12)
    np.testing.assert_allclose(s_ca, expected, atol=1e-12)


def test_unequal_wheel_speeds_trace_the_circle_the_geometry_gives() -> None:
    wr, wl, T, dt = 0.7, 0.3, 6.0, 0.05
    r, c = KIN.wheel_radius, KIN.half_track
    R = c * (wr + wl) / (wr - wl)  # turning radius from the geometry alone
    om = r * (wr - wl) / (2 * c)
    pose = np.zeros(3)
    for _ in range(round(T / dt)):
        pose = KIN.rk4(pose, (wr, wl), dt)
    exact = [R * math.sin(om * T), R * (1 - math.cos(om * T)), om * T]
    np.testing.assert_allclose(pose, exact, atol=1e-8)  # RK4 error at this step: ~1e-10


def test_inverse_recovers_wheel_speeds_and_jacobian_is_the_paper_matrix() -> None:
    th = np.array([[0.8, 0.1], [-0.3, 0.5], [0.4, 0.4]])
    tw = KIN.twist(th)
    np.testing.assert_allclose(KIN.wheel_speeds(tw[:, 0], tw[:, 2]), th, atol=1e-14)
    np.testing.assert_allclose(tw, th @ KIN.jacobian().T, atol=1e-15)
    np.testing.assert_allclose(
        KIN.jacobian(), 0.225 * np.array([[1, 1], [0, 0], [1 / 0.8, -1 / 0.8]]), atol=1e-15
    )


def test_slip_and_drift_as_the_plant_applies_them() -> None:
    wr, wl, s_r, s_l, k = 0.8, 0.4, 0.2, 0.1, 0.15
    er, el = wr * (1 - s_r), wl * (1 - s_l)
    v, om = 0.45 * (er + el) / 2, 0.45 * (er - el) / (2 * 0.8)
    got = KIN.twist_floats(wr, wl, s_r, s_l, k)
    np.testing.assert_allclose(got, (v, -k * v * om, om), rtol=1e-14)
    np.testing.assert_allclose(KIN.twist([wr, wl], [s_r, s_l], k), got, rtol=1e-15)


def test_the_robot_owns_the_geometry_its_users_take() -> None:
    rp = RobotParams(wheel_radius=0.4, half_track=0.7)
    assert rp.kinematics == SkidSteerKinematics(0.4, 0.7)
    assert NmpcParams.for_robot(rp).kinematics == rp.kinematics
    robot = SkidSteerRobot(rp, IdealTerrain())
    robot.step(np.array([0.5, 0.5]), 1.0)
    assert robot.pose[0] == pytest.approx(0.4 * 0.5)  # the plant moves on r = 0.4, not 0.5


def test_geometry_is_validated() -> None:
    with pytest.raises(ControlError, match="half_track"):
        SkidSteerKinematics(0.5, 0.0)
    with pytest.raises(ControlError, match="wheel_radius"):
        SkidSteerKinematics(math.nan, 0.9)
