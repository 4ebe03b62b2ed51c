"""Terrain slip fields: ranges, smoothness, seeding, differential slip."""

from __future__ import annotations

import numpy as np
import pytest

from control_loop.terrain import Asphalt, IdealTerrain, SoftSoil, Terrain, make_terrain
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
