"""vslam.metrics.associate on hand-made stamps whose right pairing is known: nearest within
max_diff (ties to the earlier stamp), offsets, interpolation against the analytic pose, index
pairing, and the guards that keep a poor association from passing silently."""

from __future__ import annotations

import logging

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vslam.errors import AssociationError
from vslam.metrics.associate import (
    AssociationSettings,
    associate,
    interpolate_trajectory,
    matching_time_indices,
)
from vslam.trajectory import Trajectory


def _line(stamps: np.ndarray, name: str = "") -> Trajectory:
    """Poses at x = t (m), yaw = 0.1·t (rad): the true pose at any time is known."""
    t = np.asarray(stamps, dtype=float)
    pos = np.column_stack([t, np.zeros_like(t), np.zeros_like(t)])
    q = Rotation.from_euler("z", 0.1 * t[:, None]).as_quat()
    return Trajectory(t, pos, q, name=name)


def test_nearest_within_max_diff_and_ties_to_the_earlier_stamp() -> None:
    s1 = np.array([0.0, 1.0, 2.0, 3.5, 10.0])
    s2 = np.array([0.0625, 0.75, 1.25, 2.5, 3.25, 3.75])  # exact binary fractions: true ties
    i1, i2 = matching_time_indices(s1, s2, max_diff=0.25)
    # 1.0 is 0.25 from both 0.75 and 1.25: the earlier wins; 2.0 is 0.5 away: unpaired;
    # 3.5 is 0.25 from 3.25 and 3.75: the earlier wins; 10.0 is out of range
    np.testing.assert_array_equal(i1, [0, 1, 3])
    np.testing.assert_array_equal(i2, [0, 1, 4])


def test_offset_is_added_to_the_second_stamps() -> None:
    s1 = np.array([1.0, 2.0, 3.0])
    s2 = s1 - 0.5
    assert matching_time_indices(s1, s2, 0.01)[0].size == 0
    i1, i2 = matching_time_indices(s1, s2, 0.01, offset_2=0.5)
    np.testing.assert_array_equal(i1, [0, 1, 2])
    np.testing.assert_array_equal(i2, [0, 1, 2])


def test_unsorted_stamps_still_pair_by_nearest(caplog: pytest.LogCaptureFixture) -> None:
    s1 = np.array([0.0, 1.0, 2.0])
    s2 = np.array([2.001, 0.002, 1.003])
    with caplog.at_level(logging.WARNING):
        i1, i2 = matching_time_indices(s1, s2, 0.01)
    np.testing.assert_array_equal(i1, [0, 1, 2])
    np.testing.assert_array_equal(i2, [1, 2, 0])
    assert "not sorted" in caplog.text


def test_associate_pairs_the_shorter_trajectory_into_the_longer() -> None:
    ref = _line(np.arange(0.0, 10.0, 0.1), "gt")  # 100 poses
    est = _line(np.arange(0.0, 10.0, 0.5) + 0.003, "est")  # 20 poses, 3 ms late
    a = associate(ref, est, AssociationSettings(max_diff=0.01))
    assert len(a) == 20 and a.warnings == ()
    np.testing.assert_array_equal(a.est_indices, np.arange(20))
    np.testing.assert_array_equal(a.ref_indices, np.arange(0, 100, 5))
    np.testing.assert_allclose(a.ref.timestamps, a.est.timestamps - 0.003, atol=1e-12)


def test_interpolation_gives_the_analytic_pose_between_samples() -> None:
    traj = _line(np.array([0.0, 1.0, 2.0, 4.0]))
    stamps = np.array([0.25, 1.5, 3.0, -1.0, 9.0])
    out, left = interpolate_trajectory(traj, stamps)
    # inside: x = t and yaw = 0.1 t exactly (linear motion, constant yaw rate); outside: clamped
    want_t = np.array([0.25, 1.5, 3.0, 0.0, 4.0])
    np.testing.assert_allclose(out.positions[:, 0], want_t, atol=1e-12)
    yaw = Rotation.from_quat(out.quaternions).as_euler("zyx")[:, 0]
    np.testing.assert_allclose(yaw, 0.1 * want_t, atol=1e-12)
    np.testing.assert_array_equal(left, [0, 1, 2, 0, 2])
    with pytest.raises(AssociationError, match="cannot interpolate 1 pose"):
        interpolate_trajectory(traj[:1], stamps)


def test_associate_interpolate_resamples_the_longer_side_at_the_shorter_stamps() -> None:
    ref = _line(np.arange(0.0, 5.0, 0.1))
    est = _line(np.array([0.53, 1.27, 3.91]))
    a = associate(ref, est, AssociationSettings(max_diff=0.05, method="interpolate"))
    np.testing.assert_allclose(a.ref.timestamps, est.timestamps)
    np.testing.assert_allclose(a.ref.positions, est.positions, atol=1e-12)


def test_index_pairing_needs_equal_lengths() -> None:
    a = associate(_line(np.arange(5.0)), _line(np.arange(5.0) + 100.0),
                  AssociationSettings(method="index"))
    np.testing.assert_array_equal(a.ref_indices, np.arange(5))
    with pytest.raises(AssociationError, match="needs equal lengths"):
        associate(_line(np.arange(5.0)), _line(np.arange(4.0)),
                  AssociationSettings(method="index"))


def test_no_overlap_names_both_spans_and_hints_at_nanoseconds() -> None:
    ref = _line(np.arange(0.0, 5.0))
    est = _line(np.arange(0.0, 5.0) * 1e9 + 1e9)
    with pytest.raises(AssociationError, match=r"no overlapping timestamps.*nanoseconds"):
        associate(ref, est)


def test_pairing_under_half_warns_and_keeps_the_warning(caplog: pytest.LogCaptureFixture
                                                        ) -> None:
    ref = _line(np.arange(0.0, 10.0, 1.0))
    est = _line(np.concatenate([np.arange(0.0, 3.0, 1.0), np.arange(20.0, 27.0, 1.0)]))
    with caplog.at_level(logging.WARNING):
        a = associate(ref, est)
    assert len(a) == 3
    assert len(a.warnings) == 1 and "only 3 of 10 poses" in a.warnings[0]
    assert "only 3 of 10 poses" in caplog.text


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"max_diff": -1.0}, "t-max-diff"), ({"max_diff": float("nan")}, "t-max-diff"),
     ({"t_offset": float("inf")}, "t-offset"), ({"method": "closest"}, "unknown association")],
)
def test_settings_refuse_impossible_values(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(AssociationError, match=match):
        AssociationSettings(**kwargs)  # type: ignore[arg-type]
