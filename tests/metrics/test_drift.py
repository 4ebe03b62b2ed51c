"""vslam.metrics.drift (KITTI devkit drift) on paths whose drift is known in closed form: a
pure scale error gives its percentage, a pure heading-rate error its degrees per 100 m, and
the segment count follows the devkit's rule (starts every 10 frames, a segment ends at the
first frame *beyond* start + length)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vslam.errors import AssociationError, SettingsError
from vslam.metrics.drift import KITTI_LENGTHS, kitti_drift, kitti_segment_errors
from vslam.trajectory import Trajectory

N = 1001  # poses 1 m apart along x: a 1000 m straight path


def _straight(scale: float = 1.0, yaw_per_m: float = 0.0) -> Trajectory:
    d = np.arange(N, dtype=float)
    pos = np.column_stack([scale * d, np.zeros(N), np.zeros(N)])
    q = Rotation.from_euler("z", yaw_per_m * d[:, None]).as_quat()
    return Trajectory(d * 0.1, pos, q)


def _devkit_counts() -> list[int]:
    """Starts i = 0, 10, 20, … with a frame beyond i + L: i + L + 1 <= N − 1."""
    return [len(range(0, N - 1 - int(L), 10)) for L in KITTI_LENGTHS]


def test_exact_estimate_has_no_drift() -> None:
    res = kitti_drift(_straight(), _straight())
    assert res.translational_pct == pytest.approx(0.0, abs=1e-9)
    assert res.rotational_deg_per_100m == pytest.approx(0.0, abs=1e-6)
    assert list(res.per_length_segments) == _devkit_counts()
    assert res.segments == sum(_devkit_counts()) == 440


def test_scale_error_is_its_percentage_over_the_devkit_segment() -> None:
    """2 % too long: each segment spans L + 1 m on this 1 m grid (the first frame beyond
    start + L), divided by L as the devkit does: 2·(L+1)/L %."""
    res = kitti_drift(_straight(), _straight(scale=1.02))
    want = [2.0 * (L + 1.0) / L for L in KITTI_LENGTHS]
    np.testing.assert_allclose(res.per_length_pct, want, rtol=1e-9)
    counts = np.array(_devkit_counts(), dtype=float)
    assert res.translational_pct == pytest.approx(float(np.dot(want, counts) / counts.sum()),
                                                  rel=1e-9)
    assert res.rotational_deg_per_100m == pytest.approx(0.0, abs=1e-6)


def test_heading_rate_error_is_its_degrees_per_100m() -> None:
    eps = math.radians(0.5) / 100.0  # 0.5 deg per 100 m of heading drift
    t_err, r_err, seg_len = kitti_segment_errors(_straight(), _straight(yaw_per_m=eps))
    np.testing.assert_allclose(r_err, eps * (seg_len + 1.0) / seg_len, rtol=1e-6)
    res = kitti_drift(_straight(), _straight(yaw_per_m=eps))
    want = [0.5 * (L + 1.0) / L for L in KITTI_LENGTHS]
    np.testing.assert_allclose(res.per_length_deg_per_100m, want, rtol=1e-6)
    assert t_err.shape == r_err.shape == seg_len.shape == (440,)


def test_sim3_alignment_removes_a_pure_scale_error() -> None:
    """On a curved path half-size estimate positions are scaled back by exactly 2 and leave no
    drift; on a straight one too (drift is relative: the undetermined twist about the line does
    not enter it), with the warning that the twist was not determined."""
    ref = _straight()
    curve = ref.positions + np.column_stack([np.zeros(N), 10.0 * np.sin(ref.positions[:, 0] / 50),
                                             np.zeros(N)])
    ref = Trajectory(ref.timestamps, curve, ref.quaternions)
    est = Trajectory(ref.timestamps, 0.5 * curve, ref.quaternions)
    res = kitti_drift(ref, est, align="sim3")
    assert res.translational_pct == pytest.approx(0.0, abs=1e-7)
    assert res.alignment.scale == pytest.approx(2.0, rel=1e-9)
    line = kitti_drift(_straight(), _straight(scale=0.5), align="sim3")
    assert line.alignment.scale == pytest.approx(2.0, rel=1e-9)
    assert line.translational_pct == pytest.approx(0.0, abs=1e-7)
    assert any("straight line" in w for w in line.warnings)


def test_a_path_shorter_than_the_shortest_segment_is_refused() -> None:
    short = _straight()[:90]
    with pytest.raises(AssociationError, match="shorter than the shortest segment"):
        kitti_drift(short, short)


def test_json_lists_every_length() -> None:
    doc = kitti_drift(_straight(), _straight(scale=1.02)).to_json()
    assert doc["metric"] == "kitti-drift" and doc["pairs"] == 440
    assert [p["length_m"] for p in doc["per_length"]] == list(KITTI_LENGTHS)
    assert "warnings" not in doc


def test_sim3_drift_reports_its_scale_and_bad_settings_are_refused() -> None:
    """As APE/RPE do, a sim3/scale drift's JSON carries the alignment's scale (here exactly 2,
    the half-size estimate's); step 0 or a non-positive length is a SettingsError, not a
    division by zero."""
    ref = _straight()
    curve = ref.positions + np.column_stack([np.zeros(N), 10.0 * np.sin(ref.positions[:, 0] / 50),
                                             np.zeros(N)])
    ref = Trajectory(ref.timestamps, curve, ref.quaternions)
    est = Trajectory(ref.timestamps, 0.5 * curve, ref.quaternions)
    doc = kitti_drift(ref, est, align="sim3").to_json()
    assert doc["scale"] == pytest.approx(2.0, rel=1e-9)
    assert "scale" not in kitti_drift(ref, ref, align="se3").to_json()
    for bad in ({"step": 0}, {"lengths": (0.0, 100.0)}, {"lengths": ()}):
        with pytest.raises(SettingsError, match="KITTI drift"):
            kitti_drift(ref, est, **bad)  # type: ignore[arg-type]
