"""Electro-hydrostatic drive: static map vs its parameters, dynamics converge to it, limits."""

from __future__ import annotations

import numpy as np
import pytest

from control_loop.actuator import RPM_TO_RAD_S, DrivePair, DriveParams, DrivePlant
from control_loop.plant import Plant
from vslam.errors import ControlError


def test_no_loss_map_is_pure_displacement_ratio() -> None:
    q = DriveParams(
        leakage=0.0,
        droop=0.0,
        coulomb_friction=0.0,
        viscous_friction=0.0,
        deadband_rpm=0.0,
        side_mismatch=0.0,
    )
    d = DrivePair(q)
    w = d.steady_state_wheel_speed(1200.0, 0.5)
    expected = 1200 * RPM_TO_RAD_S * 28e-6 / (2 * 440e-6 * 5.0)
    np.testing.assert_allclose(w, [expected, expected], rtol=1e-12)


def test_leakage_droop_formula_matches_parameters() -> None:
    # With b = 0 and no PMSM droop: ω = (D_p·n − C_L·T/K_t) / K_q exactly.
    q = DriveParams(droop=0.0, viscous_friction=0.0, side_mismatch=0.0, deadband_rpm=50.0)
    d = DrivePair(q)
    rpm, load = 900.0, 0.4
    n = (rpm - 50.0) * RPM_TO_RAD_S
    T = load * q.rated_load_torque + q.coulomb_friction
    expected = (q.pump_rad * n - q.leakage * T / q.torque_gain) / q.flow_gain
    np.testing.assert_allclose(d.steady_state_wheel_speed(rpm, load), expected, rtol=1e-12)


def test_static_map_monotone_deadband_saturation() -> None:
    d = DrivePair()
    rpm = np.linspace(-3500, 3500, 701)[:, None]
    w = d.steady_state_wheel_speed(rpm, 0.3)
    assert np.all(np.diff(w, axis=0) >= 0)
    assert np.all(w[np.abs(rpm[:, 0]) <= 50.0] == 0.0)
    np.testing.assert_allclose(w[0], -w[-1], rtol=1e-12)  # odd map
    np.testing.assert_allclose(
        d.steady_state_wheel_speed(3500.0, 0.3), d.steady_state_wheel_speed(3000.0, 0.3)
    )
    # more load, hotter oil: slower
    assert np.all(d.steady_state_wheel_speed(900.0, 0.8) < d.steady_state_wheel_speed(900.0, 0.1))
    hot = d.with_conditions(viscosity_factor=0.5)
    assert np.all(hot.steady_state_wheel_speed(900.0, 0.3) < d.steady_state_wheel_speed(900.0, 0.3))


@pytest.mark.parametrize(("rpm", "load"), [(900.0, 0.0), (1500.0, 0.6), (-700.0, 0.3)])
def test_dynamics_settle_on_static_map(rpm: float, load: float) -> None:
    d = DrivePair(seed=2)
    for _ in range(3000):
        d.step(np.array([rpm, rpm]), np.array([load, load]), 2e-3)
    np.testing.assert_allclose(d.wheel_speed, d.steady_state_wheel_speed(rpm, load), rtol=1e-4)


def test_substeps_match_fine_steps_and_bad_input() -> None:
    a, b = DrivePair(), DrivePair()
    for _ in range(100):
        a.step([1000.0, 800.0], [0.2, 0.2], 1e-3)
    for _ in range(20):
        b.step([1000.0, 800.0], [0.2, 0.2], 5e-3)
    np.testing.assert_allclose(a.wheel_speed, b.wheel_speed, rtol=1e-6)
    assert isinstance(DrivePlant(a), Plant)
    with pytest.raises(ControlError, match="rpm_cmd"):
        a.step([np.inf, 0.0], [0.0, 0.0], 1e-3)
    with pytest.raises(ControlError, match="viscosity_factor"):
        DriveParams(viscosity_factor=0.0)
    with pytest.raises(ControlError, match="with_conditions"):
        DriveParams().with_conditions(colour=1)
