"""Tests of the lemniscate reference: geometry (19 m × 10 m), arc length against quadrature,
rate consistency, analytic inverse kinematics against J⁺, speed profile within bounds."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad

from control_loop.reference import (
    LemniscateParams,
    ReferencePath,
    inverse_kinematics,
    lemniscate_path,
)
from control_loop.robot import RobotParams, body_twist, wheel_jacobian
from vslam.errors import ControlError


@pytest.fixture(scope="module")
def ref() -> ReferencePath:
    return lemniscate_path()


def test_geometry_is_19_by_10_m(ref: ReferencePath) -> None:
    xy = ref.table[:, :2]
    assert xy[:, 0].max() - xy[:, 0].min() == pytest.approx(19.0, abs=0.01)
    assert xy[:, 1].max() - xy[:, 1].min() == pytest.approx(10.0, abs=0.01)
    np.testing.assert_allclose(ref.start_pose[:2], [9.5, 5.0], atol=1e-9)
    # Lemniscate of Gerono: (x − cx)²·... parametric identity y' = (W/2)·sin 2u with
    # sin u = x'/(L/2): y'² = W²·s²(1 − s²) where s = (x − cx)/(L/2).
    s = (xy[:, 0] - 9.5) / 9.5
    np.testing.assert_allclose((xy[:, 1] - 5.0) ** 2, 100.0 * s**2 * (1 - s**2), atol=1e-3)


def test_lap_length_matches_quadrature(ref: ReferencePath) -> None:
    a, b = 9.5, 5.0
    length, _ = quad(
        lambda u: math.hypot(a * math.cos(u), 2 * b * math.cos(2 * u)), 0, 2 * math.pi, limit=200
    )
    assert ref.lap_length_m == pytest.approx(length, abs=1e-3)
    # Distance covered by the speed profile equals the path length.
    v = np.hypot(ref.table[:, 3], ref.table[:, 4])
    assert np.trapezoid(v, ref.times) == pytest.approx(ref.path_length_m, abs=0.02)


def test_rates_are_derivatives_of_states(ref: ReferencePath) -> None:
    t = np.linspace(5.0, ref.duration - 5.0, 400)
    h = 1e-3
    s_plus, _ = ref.sample(t + h)
    s_minus, _ = ref.sample(t - h)
    _, rates = ref.sample(t)
    np.testing.assert_allclose((s_plus - s_minus) / (2 * h), rates, atol=2e-3)


def test_inverse_kinematics_is_pseudo_inverse_of_jacobian(ref: ReferencePath) -> None:
    rp = RobotParams()
    states, rates = ref.table[::50, 0:3], ref.table[::50, 3:6]  # at table knots
    a = states[:, 2]
    twist = np.stack(
        [rates[:, 0] * np.cos(a) + rates[:, 1] * np.sin(a), np.zeros_like(a), rates[:, 2]], axis=1
    )
    expected = twist @ np.linalg.pinv(wheel_jacobian(rp)).T
    np.testing.assert_allclose(ref.table[::50, 6:8], expected, atol=1e-9)
    np.testing.assert_allclose(
        inverse_kinematics(states, rates, rp.wheel_radius, rp.half_track), expected, atol=1e-9
    )
    # And the forward map returns the twist: no lateral velocity (v_y = 0).
    np.testing.assert_allclose(body_twist(expected, rp), twist, atol=1e-9)


def test_speed_profile_respects_wheel_bounds(ref: ReferencePath) -> None:
    p = LemniscateParams()
    w = ref.table[:, 6:8]
    assert w.min() >= -1e-9 and w.max() <= p.max_wheel_speed + 1e-6
    acc = np.diff(w, axis=0) / ref.dt
    assert np.abs(acc).max() <= 0.2  # the NMPC's |θ̈| bound
    v = np.hypot(ref.table[:, 3], ref.table[:, 4])
    assert v[0] == 0.0 and v[-1] < 1e-3  # from and to standstill
    assert v.max() == pytest.approx(p.cruise_speed, abs=1e-6)


def test_horizon_fast_path_equals_sampling_and_holds_after_end(ref: ReferencePath) -> None:
    for t0 in (0.0, 12.3456, ref.duration - 1.5, ref.duration + 3.0):
        a = ref.horizon(t0, 0.2, 20)
        b = ref.sample(t0 + 0.2 * np.arange(21))
        np.testing.assert_allclose(a[0], b[0], atol=1e-12)
        np.testing.assert_allclose(a[1], b[1], atol=1e-12)
    s, r = ref.sample(np.array([ref.duration + 10.0]))
    np.testing.assert_allclose(s[0], ref.table[-1, :3])
    np.testing.assert_array_equal(r[0], [0.0, 0.0, 0.0])
    x, y, a, wr, wl = ref.point(17.77)
    np.testing.assert_allclose([x, y, a], ref.sample(np.array([17.77]))[0][0], atol=1e-12)
    np.testing.assert_allclose([wr, wl], ref.wheel_speeds(np.array([17.77]))[0], atol=1e-12)


def test_two_laps_repeat_the_path() -> None:
    one = lemniscate_path(LemniscateParams(laps=1.0))
    two = lemniscate_path(LemniscateParams(laps=2.0))
    assert two.path_length_m == pytest.approx(2 * one.lap_length_m, rel=1e-9)
    # Start and end of the double lap coincide with the single lap's (closed curve).
    np.testing.assert_allclose(two.table[-1, :2], one.table[0, :2], atol=1e-6)
    assert abs(two.table[-1, 2] - one.table[0, 2]) < 1e-6  # heading does not wind


def test_bad_params_raise() -> None:
    with pytest.raises(ControlError, match="laps"):
        LemniscateParams(laps=0.0)
    with pytest.raises(ControlError, match="cruise_speed"):
        LemniscateParams(cruise_speed=float("nan"))
