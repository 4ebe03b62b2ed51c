"""RSDNN law: formula, sign convention, barrier safety, χ̂ bounded and positive, Lyapunov
constants as Section V defines them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control_loop.actuation import ActuationSettings, simulate_step
from control_loop.actuator import DrivePair
from control_loop.rsdnn import RSDNN, RsdnnGains, barrier_log2, estimate_d_star
from control_loop.sdnn import default_sdnn
from vslam.errors import ControlError


@pytest.fixture(scope="module")
def sdnn():  # type: ignore[no-untyped-def]
    return default_sdnn()


def test_law_matches_equation(sdnn) -> None:  # type: ignore[no-untyped-def]
    g = RsdnnGains(
        epsilon=(1000.0, 800.0),
        gamma=(500.0, 300.0),
        delta=(0.2, 0.3),
        chi0=(0.5, 0.25),
        kappa=(400.0, 300.0),
    )
    c = RSDNN(sdnn, g)
    ref, meas, E = np.array([0.6, 0.4]), np.array([0.55, 0.45]), 0.2
    u = c.command(ref, meas, E, 1e-3)
    e = meas - ref
    L2 = math.log(0.4 / 0.2) ** 2
    expected = (
        sdnn.rpm_for_wheel_speed(ref)
        - 0.5 * np.array([1000.0, 800.0]) * e
        - np.array([500.0, 300.0]) * e * L2 * np.array([0.5, 0.25])
    )
    np.testing.assert_allclose(u, expected)
    # measured below reference → more rpm (sign convention e = θ̇_msr − θ̇)
    assert u[0] > sdnn.rpm_for_wheel_speed(0.6)
    # χ̂ integrated exactly: χ̂(dt) = χ̂0 e^{-δdt} + γ e² L² (1 − e^{-δdt}) / δ
    d = np.exp(-np.array([0.2, 0.3]) * 1e-3)
    chi = np.array([0.5, 0.25]) * d + np.array([500.0, 300.0]) * e**2 * L2 * (1 - d) / [0.2, 0.3]
    np.testing.assert_allclose(c.chi_hat, chi)


def test_barrier_clipped_and_finite(sdnn) -> None:  # type: ignore[no-untyped-def]
    top = math.log(0.4 / 1e-3) ** 2
    assert barrier_log2(0.0, 0.4, 1e-3) == 0.0
    assert barrier_log2(0.5, 0.4, 1e-3) == pytest.approx(top)
    assert barrier_log2(float("nan"), 0.4, 1e-3) == pytest.approx(top)
    assert barrier_log2(-1.0, 0.4, 1e-3) == 0.0
    c = RSDNN(sdnn)
    for E in (0.4, 0.41, 10.0, float("inf"), float("nan")):
        u = c.command([0.6, 0.6], [0.3, 0.9], E, 1e-3)
        assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= c.gains.u_max)
        assert np.all(np.isfinite(c.chi_hat))
    with pytest.raises(ControlError, match="theta_dot_meas"):
        c.command([0.6, 0.6], [np.nan, 0.6], 0.1, 1e-3)


def test_chi_hat_stays_bounded_and_positive(sdnn) -> None:  # type: ignore[no-untyped-def]
    # out of distribution (hot oil, heavy load) so the adaptive law keeps working
    s = ActuationSettings(duration=8.0, E=0.3)
    c = RSDNN(sdnn)
    drive = DrivePair().with_conditions(viscosity_factor=0.5)
    chis = []
    orig = c.command

    def spy(*a, **k):  # type: ignore[no-untyped-def]
        out = orig(*a, **k)
        chis.append(c.chi_hat.copy())
        return out

    c.command = spy  # type: ignore[method-assign]
    _, ref, w = simulate_step(c, drive, s, 0.7)
    chis_a = np.array(chis)
    assert np.all(chis_a > 0)
    # bound from the law: χ̂ ≤ max(χ̂0, γ·max(e²)·L²/δ) for a constant barrier
    L2 = math.log(0.4 / 0.1) ** 2
    e_max = np.max(np.abs(w - ref[:, None])) + 0.02
    bound = max(max(c.gains.chi0), max(c.gains.gamma) * e_max**2 * L2 / min(c.gains.delta))
    assert chis_a.max() <= bound
    assert chis_a[-1].max() > c.gains.chi0[0]  # it did adapt


def test_pure_sdnn_ablation_and_lyapunov(sdnn) -> None:  # type: ignore[no-untyped-def]
    c = RSDNN(sdnn, adaptive=False)
    u = c.command([0.6, 0.5], [0.1, 0.1], 0.3, 1e-3)
    np.testing.assert_allclose(u, sdnn.rpm_for_wheel_speed(np.array([0.6, 0.5])))
    g = RsdnnGains(
        epsilon=(1000.0, 1200.0), kappa=(500.0, 400.0), delta=(0.05, 0.2), A=(150.0, 100.0)
    )
    full = RSDNN(sdnn, g)
    assert full.lyapunov_value([0.1, -0.2], [1.0, 2.0]) == pytest.approx(
        75 * 0.01 + 50 * 0.04 + 0.5 + 2.0
    )
    sc = full.stability_constants([100.0, 50.0])
    assert sc.mu == pytest.approx(min(500 / 150, 800 / 100, 0.05, 0.2))
    assert sc.ell == pytest.approx(100**2 / 1000 + 50**2 / 800)
    d = estimate_d_star(sdnn, viscosity_factors=(1.0, 0.5))
    assert d.shape == (2,) and np.all(d > 0) and np.all(np.isfinite(d))
    assert RsdnnGains(epsilon=1200.0, kappa=600.0).epsilon == (1200.0, 1200.0)
    with pytest.raises(ControlError, match="kappa"):
        RsdnnGains(epsilon=(100.0, 100.0), kappa=(200.0, 50.0))


def test_optional_integral_removes_the_steady_error_the_paper_law_leaves(sdnn) -> None:  # type: ignore[no-untyped-def]
    # out of distribution (hot oil, heavy load): the proportional law keeps a steady error;
    # the opt-in integral term drives the true wheel speed to the reference
    s = ActuationSettings(duration=10.0)
    drive = DrivePair().with_conditions(viscosity_factor=0.5)
    _, ref, w_p = simulate_step(RSDNN(sdnn), drive, s, 0.7)
    _, _, w_i = simulate_step(RSDNN(sdnn, RsdnnGains(ki=1000.0)), drive, s, 0.7)
    last = slice(-2000, None)  # final 2 s
    err_p = np.abs(w_p[last] - ref[last, None]).mean()
    err_i = np.abs(w_i[last] - ref[last, None]).mean()
    assert err_p > 0.01  # rad/s: what Table III's RSDNN row shows in this condition
    assert err_i < 0.2 * err_p
    # ki = 0 is exactly the paper's law
    a, b = RSDNN(sdnn), RSDNN(sdnn, RsdnnGains(ki=0.0))
    args = (np.array([0.6, 0.4]), np.array([0.5, 0.45]), 0.2, 1e-3)
    np.testing.assert_array_equal(a.command(*args), b.command(*args))


def test_integral_holds_while_the_output_saturates(sdnn) -> None:  # type: ignore[no-untyped-def]
    c = RSDNN(sdnn, RsdnnGains(ki=1000.0))
    for _ in range(100):  # the wheel cannot follow: large error, output pinned at u_max
        u = c.command(np.array([2.5, 2.5]), np.array([0.0, 0.0]), 0.1, 1e-3)
    assert np.all(u == c.gains.u_max)
    assert np.all(c.integral == 0.0)  # conditional integration: no wind-up
    c.command(np.array([0.5, 0.5]), np.array([0.52, 0.52]), 0.1, 1e-3)  # unsaturated
    np.testing.assert_allclose(c.integral, 0.02 * 1e-3)
    c.reset()
    assert np.all(c.integral == 0.0)
    with pytest.raises(ControlError, match="ki"):
        RsdnnGains(ki=-1.0)


@pytest.mark.parametrize("bad_e", [math.nan, math.inf, 0.4, 0.9])
def test_untrusted_pose_error_freezes_adaptation_and_integral(bad_e: float) -> None:
    # Issue 15: with E non-finite or at/over O the law must not integrate it (log² at the
    # clip would multiply the adaptive gain ~40×); the barrier term holds its last value.
    from control_loop.rsdnn import barrier_log2

    sdnn = default_sdnn()
    gains = RsdnnGains(ki=1000.0)
    ctl = RSDNN(sdnn, gains)
    ref, meas = np.array([0.5, 0.4]), np.array([0.45, 0.42])
    for _ in range(50):
        ctl.command(ref, meas, 0.1, 1e-3)
    chi, integ = ctl.chi_hat.copy(), ctl.integral.copy()
    u = ctl.command(ref, meas, bad_e, 1e-3)
    np.testing.assert_array_equal(ctl.chi_hat, chi)
    np.testing.assert_array_equal(ctl.integral, integ)
    e = meas - ref
    L2 = barrier_log2(0.1, gains.barrier_O, gains.e_clip)
    expect = (sdnn.rpm_for_wheel_speed(ref) - 0.5 * np.asarray(gains.epsilon) * e
              - np.asarray(gains.gamma) * e * L2 * chi - gains.ki * integ)
    np.testing.assert_allclose(u, np.clip(expect, -gains.u_max, gains.u_max), rtol=1e-12)
