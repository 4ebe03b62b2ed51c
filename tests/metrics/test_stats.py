"""vslam.metrics.stats: evo's summary figures, checked on values small enough to do by hand."""

from __future__ import annotations

import math

import pytest

from vslam.errors import AssociationError
from vslam.metrics.stats import error_stats


def test_figures_of_a_hand_computed_sample() -> None:
    # e = 1, 2, 2, 7: Σe = 12, Σe² = 58; mean 3, median 2, population variance 58/4 − 9 = 5.5
    s = error_stats([1.0, 2.0, 2.0, 7.0])
    assert (s.mean, s.median, s.min, s.max, s.sse, s.pairs) == (3.0, 2.0, 1.0, 7.0, 58.0, 4)
    assert s.rmse == pytest.approx(math.sqrt(58.0 / 4.0), rel=1e-15)
    assert s.std == pytest.approx(math.sqrt(5.5), rel=1e-15)  # ddof = 0, as evo
    assert s.to_dict()["sse"] == 58.0 and set(s.to_dict()) == {
        "rmse", "mean", "median", "std", "min", "max", "sse", "pairs"}


def test_rmse_is_not_the_mean_for_signed_errors() -> None:
    s = error_stats([-2.0, 2.0])
    assert s.mean == 0.0 and s.rmse == 2.0 and s.std == 2.0


def test_no_values_is_an_error_not_nan() -> None:
    with pytest.raises(AssociationError, match="0 pairs"):
        error_stats([])
