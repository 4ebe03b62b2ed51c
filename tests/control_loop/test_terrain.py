"""Terrain slip fields: ranges, smoothness, seeding, differential slip."""

from __future__ import annotations

import numpy as np
import pytest

from control_loop.terrain import (
    Asphalt,
    IdealTerrain,
    SoftSoil,
    Terrain,
    make_terrain,
    rolling_factor,
)
from vslam.errors import ControlError


def _grid() -> np.ndarray:
    g = np.linspace(-15, 15, 121)
    return np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)


def test_asphalt_slip_is_minimal() -> None:
    s = Asphalt(seed=1).slip_field(_grid())
    assert s[:, :2].min() >= 0.0009 and s[:, :2].max() <= 0.0033  # 0.1-0.3 % +-10 %
    assert np.isclose(s[:, :2].mean(), 0.002, atol=0.0006)


def test_soft_soil_varies_in_range_with_differential() -> None:
    s = SoftSoil(seed=1).slip_field(_grid())
    base = s[:, :2].mean(axis=1)
    assert 0.05 <= base.min() < 0.09 and 0.21 < base.max() <= 0.25
    diff = s[:, 0] - s[:, 1]
    assert np.abs(diff).max() > 0.02  # sides slip differently somewhere
    assert np.all((s[:, 2] >= 0.05) & (s[:, 2] <= 0.15))


def test_fused_slip_equals_field() -> None:
    t = SoftSoil(seed=4)
    for xy in _grid()[::997]:
        np.testing.assert_allclose(t.slip(xy), t.slip_field(xy), rtol=1e-12)


def test_field_is_smooth_and_seeded() -> None:
    t = SoftSoil(seed=7)
    a = np.array(t.slip((2.0, 3.0)))
    b = np.array(t.slip((2.01, 3.0)))
    assert np.abs(a - b).max() < 2e-3  # 1 cm moves the slip by < 0.2 %-points
    assert t.slip((2.0, 3.0)) == SoftSoil(seed=7).slip((2.0, 3.0))
    assert t.slip((2.0, 3.0)) != SoftSoil(seed=8).slip((2.0, 3.0))


def test_make_terrain_and_protocol() -> None:
    for name in ("asphalt", "soft-soil", "ideal"):
        assert isinstance(make_terrain(name, 0), Terrain)
    assert IdealTerrain().slip((1.0, 1.0)) == (0.0, 0.0, 0.0)
    with pytest.raises(ControlError, match="terrain"):
        make_terrain("ice", 0)
    with pytest.raises(ControlError, match="slip_range"):
        SoftSoil(slip_range=(0.3, 0.1))


def test_soft_soil_resists_rolling_more_where_it_slips_more() -> None:
    soil = SoftSoil(seed=1)
    xy = _grid()[::37]
    factor = np.array([soil.rolling_factor(p) for p in xy])
    assert factor.min() >= 2.5 and factor.max() <= 4.5 and np.ptp(factor) > 1.0
    base = soil.slip_field(xy)[:, :2].mean(axis=1)
    # both come from the same field: the factor is an increasing affine map of the base slip
    np.testing.assert_allclose(factor, 2.5 + 2.0 * (base - 0.05) / 0.20, atol=1e-9)
    assert rolling_factor(Asphalt(seed=1), xy[0]) == 1.0
    assert rolling_factor(IdealTerrain(), xy[0]) == 1.0


def test_rolling_factor_defaults_to_one_for_slip_only_terrains() -> None:
    class SlipOnly:
        def slip(self, xy: np.ndarray) -> tuple[float, float, float]:
            return 0.1, 0.1, 0.0

    assert rolling_factor(SlipOnly(), np.zeros(2)) == 1.0


def test_rolling_range_is_validated() -> None:
    with pytest.raises(ControlError, match="rolling_range"):
        SoftSoil(rolling_range=(0.0, 1.0))
