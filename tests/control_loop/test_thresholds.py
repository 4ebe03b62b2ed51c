"""The control loop's χ² thresholds against the closed-form χ² tails they stand for."""

from __future__ import annotations

import math

import pytest

from control_loop.thresholds import CHI2_3DOF_1E4, MARGIN_SIGMAS, chi2_quantile


def _chi2_3dof_tail(x: float) -> float:
    """P(χ²₃ > x) = erfc(√(x/2)) + √(2x/π)·e^(−x/2) (closed form for 3 degrees of freedom)."""
    return math.erfc(math.sqrt(x / 2.0)) + math.sqrt(2.0 * x / math.pi) * math.exp(-x / 2.0)


def test_pose_gate_bound_is_the_3dof_quantile_at_1e4() -> None:
    assert _chi2_3dof_tail(CHI2_3DOF_1E4) == pytest.approx(1e-4, rel=1e-9)
    assert abs(CHI2_3DOF_1E4 - 21.107513) < 1e-6  # the value the gate always had


def test_barrier_margin_is_the_2d_gaussian_5_percent_radius_as_published() -> None:
    # 2 dof: P(χ²₂ > x) = e^(−x/2), so the 5 % radius is √(−2 ln 0.05) = 2.4477...
    exact = math.sqrt(-2.0 * math.log(0.05))
    assert math.sqrt(chi2_quantile(0.95, 2)) == pytest.approx(exact, rel=1e-12)
    assert MARGIN_SIGMAS == round(exact, 2) == 2.45
