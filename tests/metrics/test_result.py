"""vslam.metrics.result: MetricResult's fixed JSON shape and its scale.

Truth: the shape documented by ``JSON_KEYS`` (order, ``scale`` only for sim3/scale, then
``warnings`` only when there are any), statistics of a hand-computed sample (e = 1, 2, 2, 7:
Σe² = 58, mean 3, median 2, population variance 58/4 − 9 = 5.5), and an APE whose errors are
all ‖c‖ = 0.5 by construction.
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from vslam.metrics import JSON_KEYS, Alignment, MetricResult, ape, error_stats, rpe
from vslam.trajectory import Trajectory


def _result(align: str = "none", scale: float = 1.0, warnings: tuple[str, ...] = ()
            ) -> MetricResult:
    """A result over the hand sample 1, 2, 2, 7."""
    errors = np.array([1.0, 2.0, 2.0, 7.0])
    return MetricResult(metric="ape", relation="trans", align=align, stats=error_stats(errors),
                        errors=errors, alignment=Alignment(align, np.eye(3), np.zeros(3), scale),
                        warnings=warnings)


def test_json_holds_the_hand_computed_statistics_in_the_documented_order() -> None:
    """Keys exactly JSON_KEYS in order, values the sample's statistics, all plain JSON types."""
    out = _result().to_json()
    assert tuple(out) == JSON_KEYS
    assert out["metric"] == "ape" and out["relation"] == "trans" and out["align"] == "none"
    assert out["pairs"] == 4 and type(out["pairs"]) is int
    assert out["rmse"] == pytest.approx(math.sqrt(58 / 4), rel=1e-15)
    assert (out["mean"], out["median"], out["min"], out["max"], out["sse"]) == (
        3.0, 2.0, 1.0, 7.0, 58.0)
    assert out["std"] == pytest.approx(math.sqrt(5.5), rel=1e-15)
    assert json.loads(json.dumps(out)) == out  # serialisable as is


@pytest.mark.parametrize(("align", "has_scale"), [("none", False), ("se3", False),
                                                   ("posyaw", False), ("origin", False),
                                                   ("sim3", True), ("scale", True)])
def test_scale_is_reported_only_for_scaling_alignments(align: str, has_scale: bool) -> None:
    """``scale`` follows ``sse`` for sim3/scale and is absent otherwise; the property always
    reads the alignment's scale."""
    res = _result(align, scale=2.5 if has_scale else 1.0)
    out = res.to_json()
    assert ("scale" in out) is has_scale
    assert res.scale == (2.5 if has_scale else 1.0) and type(res.scale) is float
    if has_scale:
        assert list(out)[-1] == "scale" and out["scale"] == 2.5


def test_warnings_are_listed_last_only_when_there_are_any() -> None:
    """``warnings`` (a list) comes after everything else when the evaluation raised any."""
    assert "warnings" not in _result().to_json()
    out = _result("sim3", 2.0, ("first", "second")).to_json()
    assert list(out)[-2:] == ["scale", "warnings"] and out["warnings"] == ["first", "second"]


def test_an_ape_with_poor_overlap_carries_its_association_warning() -> None:
    """An estimate of which only 3 of 10 poses pair with the reference: the coverage warning
    of the association reaches the result and its JSON; the values are ‖c‖ = 0.5 each."""
    q = np.tile([0.0, 0.0, 0.0, 1.0], (10, 1))
    p = np.column_stack([np.arange(10.0), np.zeros(10), np.zeros(10)])
    ref = Trajectory(np.arange(10) * 0.1, p, q)
    stamps = np.concatenate([np.arange(3) * 0.1, 100.0 + np.arange(7)])
    est = Trajectory(stamps, p + np.array([0.0, 0.3, 0.4]), q, name="est")
    res = ape(ref, est)
    out = res.to_json()
    assert out["pairs"] == 3 and out["rmse"] == pytest.approx(0.5, rel=1e-12)
    assert out["sse"] == pytest.approx(3 * 0.25, rel=1e-12)
    assert len(res.warnings) == 1 and "only 3 of 10 poses of est are paired" in res.warnings[0]
    assert out["warnings"] == list(res.warnings)


def test_rpe_results_carry_their_delta_and_pairs() -> None:
    """An RPE result records δ, its unit, all-pairs and the index pairs; APE pairs are (k, k)."""
    q = np.tile([0.0, 0.0, 0.0, 1.0], (6, 1))
    p = np.column_stack([np.arange(6.0), np.zeros(6), np.zeros(6)])
    t = Trajectory(np.arange(6) * 0.1, p, q)
    r = rpe(t, t, delta=2)
    assert (r.delta, r.unit, r.all_pairs, r.metric) == (2.0, "frames", False, "rpe")
    assert r.pairs.tolist() == [[0, 2], [2, 4]] and tuple(r.to_json()) == JSON_KEYS
    a = ape(t, t)
    assert a.delta is None and a.unit is None and a.pairs.tolist() == [[k, k] for k in range(6)]


def test_results_are_frozen_with_independent_defaults() -> None:
    """A result cannot be changed after the fact; default pairs are a fresh (0, 2) array."""
    a, b = _result(), _result()
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.align = "se3"  # type: ignore[misc]
    assert a.pairs.shape == (0, 2) and a.pairs.dtype == np.intp
    assert a.pairs is not b.pairs
    assert a.reference is None and a.aligned_estimate is None and a.warnings == ()
