"""Baseline controllers: interface, formulas, adaptation direction, finite outputs."""

from __future__ import annotations

import numpy as np
import pytest

from control_loop.actuation import ActuationSettings, simulate_step
from control_loop.actuator import RPM_TO_RAD_S, DrivePair, DriveParams
from control_loop.baselines import (
    ModelBasedRAC,
    ModelBasedRacGains,
    ModelFreeRAC,
    ModelFreeRacGains,
)
from vslam.errors import ControlError


def test_model_free_first_step_and_adaptation() -> None:
    c = ModelFreeRAC(ModelFreeRacGains(k=500.0, gamma_u=1000.0, gamma_rho=1e4))
    u = c.command([0.6, 0.6], [0.5, 0.6], 0.0, 1e-3)
    np.testing.assert_allclose(u, [-500.0 * -0.1, 0.0])  # û = ρ̂ = 0 at start
    assert c.u_hat[0] > 0 and c.u_hat[1] == 0.0 and c.rho_hat[0] > 0


def test_model_based_uses_the_datasheet_ratio() -> None:
    dp = DriveParams()
    c = ModelBasedRAC(dp, ModelBasedRacGains(k=0.0))
    u = c.command([0.6, 0.3], [0.6, 0.3], 0.0, 1e-3)
    np.testing.assert_allclose(u, np.array([0.6, 0.3]) / (dp.ideal_ratio * RPM_TO_RAD_S))
    # with the wheel too slow the RBF weights move to add rpm next time
    c.command([0.6, 0.6], [0.5, 0.5], 0.0, 1e-3)
    assert c.command([0.6, 0.6], [0.6, 0.6], 0.0, 1e-3)[0] > u[0]


@pytest.mark.parametrize("ctrl", [ModelFreeRAC(), ModelBasedRAC()])
def test_tracks_a_step_and_rejects_nan(ctrl) -> None:  # type: ignore[no-untyped-def]
    s = ActuationSettings(duration=8.0)
    _, ref, w = simulate_step(ctrl, DrivePair(), s, 0.15)
    assert np.all(np.isfinite(w))
    assert np.abs(w[-1000:] - ref[-1000:, None]).mean() < 0.06  # within 3 cm/s of 0.3 m/s
    with pytest.raises(ControlError):
        ctrl.command([0.6, np.inf], [0.6, 0.6], 0.0, 1e-3)


@pytest.mark.parametrize("robust", ["gain", "bound"])
def test_model_free_law_matches_closed_form_under_constant_error(robust: str) -> None:
    # constant error e0 for T s: ρ̂(T) = γ·f(e0)/δ·(1 − exp(−δT)) exactly (exact exponential
    # update), with f = e² ("gain") or |e| ("bound"); u uses ρ̂ from before the update
    g = ModelFreeRacGains(k=300.0, gamma_rho=2000.0, delta_rho=0.2, phi=0.05, robust=robust)
    c = ModelFreeRAC(g)
    e0, dt, n = -0.1, 1e-3, 2000
    for _ in range(n):
        u = c.command([0.6, 0.6], [0.6 + e0, 0.6], 0.0, dt)
    f = e0 * e0 if robust == "gain" else abs(e0)
    rho = lambda t: g.gamma_rho * f / g.delta_rho * (1 - np.exp(-g.delta_rho * t))  # noqa: E731
    assert c.rho_hat[0] == pytest.approx(rho(n * dt), rel=1e-9)
    assert c.rho_hat[1] == 0.0 and u[1] == 0.0
    r_prev = rho((n - 1) * dt)
    expect = -(g.k + r_prev) * e0 if robust == "gain" else -g.k * e0 - r_prev * np.tanh(e0 / g.phi)
    assert u[0] == pytest.approx(expect, rel=1e-9)


def test_model_free_default_has_no_integral_action() -> None:
    # the cited design adapts a gain/bound with leakage, not an input estimate: with the
    # adaptation off, a constant error gives a constant command (a PI would ramp)
    c = ModelFreeRAC(ModelFreeRacGains(gamma_rho=0.0))
    us = [c.command([0.6, 0.6], [0.5, 0.5], 0.0, 1e-3)[0] for _ in range(500)]
    np.testing.assert_allclose(us, c.gains.k * 0.1)
    assert ModelFreeRacGains().gamma_u == 0.0 and np.all(c.u_hat == 0.0)
    # opting into the input estimate does ramp the command
    pi = ModelFreeRAC(ModelFreeRacGains(gamma_rho=0.0, gamma_u=1000.0, sigma_u=0.0))
    us = [pi.command([0.6, 0.6], [0.5, 0.5], 0.0, 1e-3)[0] for _ in range(500)]
    assert us[-1] == pytest.approx(pi.gains.k * 0.1 + 1000.0 * 0.1 * 499e-3, rel=1e-9)
    with pytest.raises(ControlError, match="robust"):
        ModelFreeRacGains(robust="sliding")
    with pytest.raises(ControlError, match="phi"):
        ModelFreeRacGains(phi=0.0)
