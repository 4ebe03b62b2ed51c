"""Tests of the one lemniscate definition (:class:`vslam.io.synthetic.paths.Lemniscate`): its
arc length against adaptive quadrature, its centre as a pure shift, σ over several laps and its
derivatives against finite differences."""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import quad

from vslam.io.synthetic.paths import Lemniscate


def _lap_length(length: float, width: float) -> float:
    """One lap of (L/2·sin σ, W/2·sin 2σ) by adaptive quadrature (independent of the table)."""
    def speed(s: float) -> float:
        return math.hypot(0.5 * length * math.cos(s), width * math.cos(2.0 * s))

    return sum(quad(speed, k * math.pi / 2, (k + 1) * math.pi / 2, epsabs=1e-12, limit=200,
                    epsrel=1e-12)[0] for k in range(4))


def test_lap_length_matches_quadrature_at_both_table_sizes() -> None:
    exact = _lap_length(19.0, 10.0)
    assert abs(Lemniscate().lap_length - exact) < 1e-6
    assert abs(Lemniscate(samples=400_001).lap_length - exact) < 1e-8


def test_center_is_a_pure_shift() -> None:
    s = np.linspace(0.0, Lemniscate().lap_length, 777)
    x0, y0, h0 = Lemniscate().evaluate(s)
    x1, y1, h1 = Lemniscate(center=(9.5, -5.0)).evaluate(s)
    np.testing.assert_allclose(x1 - 9.5, x0, atol=1e-12)
    np.testing.assert_allclose(y1 + 5.0, y0, atol=1e-12)
    np.testing.assert_array_equal(h1, h0)
    assert (x0[0], y0[0]) == (0.0, 0.0)  # starts at the crossing


def test_sigma_counts_laps_and_matches_evaluate_within_one() -> None:
    c = Lemniscate(12.0, 7.0)
    s = np.linspace(0.0, c.lap_length, 501)
    sig = c.sigma(s)
    np.testing.assert_allclose(c.sigma(s + 2.0 * c.lap_length), sig + 4.0 * math.pi, atol=1e-9)
    x, y, *_ = c.local_geometry(sig)
    ex, ey, _ = c.evaluate(s)
    np.testing.assert_allclose(x, ex, atol=1e-12)
    np.testing.assert_allclose(y, ey, atol=1e-12)
    # arc length is what σ(s) says: consecutive points 1/500 lap apart along the curve
    seg = np.hypot(np.diff(x), np.diff(y))
    np.testing.assert_allclose(seg, c.lap_length / 500, rtol=2e-3)


def test_local_geometry_derivatives_match_finite_differences() -> None:
    c = Lemniscate(19.0, 10.0)
    sig = np.linspace(0.1, 6.0, 50)
    h = 1e-5
    _, _, dx, dy, ddx, ddy = c.local_geometry(sig)
    xp, yp, dxp, dyp, _, _ = c.local_geometry(sig + h)
    xm, ym, dxm, dym, _, _ = c.local_geometry(sig - h)
    np.testing.assert_allclose(dx, (xp - xm) / (2 * h), atol=1e-6)
    np.testing.assert_allclose(dy, (yp - ym) / (2 * h), atol=1e-6)
    np.testing.assert_allclose(ddx, (dxp - dxm) / (2 * h), atol=1e-6)
    np.testing.assert_allclose(ddy, (dyp - dym) / (2 * h), atol=1e-6)
