"""Tests of the pose sources: 20 Hz capture grid, delivery delay, INS noise statistics,
dropout, and the SLAM callback slot."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control_loop.pose_source import (
    CallbackPoseSource,
    InsNoise,
    PoseSource,
    SampledPoseSource,
    make_pose_source,
)
from vslam.errors import ControlError, VslamError

DT = 1e-3


def drive(src: PoseSource, seconds: float) -> list[tuple[float, np.ndarray, float]]:
    """Call ``measure`` every 1 ms with a moving true pose; return (t, pose, stamp)."""
    out = []
    for k in range(round(seconds / DT) + 1):
        t = k * DT
        m = src.measure(t, np.array([t, 2 * t, 0.1 * t]))
        if m is not None:
            out.append((t, m[0], m[1]))
    return out


def test_truth_is_exact_at_20_hz() -> None:
    src = make_pose_source("truth")
    assert isinstance(src, PoseSource)
    got = drive(src, 1.0)
    stamps = np.array([s for _, _, s in got])
    np.testing.assert_allclose(np.diff(stamps), 0.05, atol=1e-9)
    assert len(got) == 21
    for t, pose, stamp in got:
        assert t == pytest.approx(stamp, abs=1e-9)
        np.testing.assert_allclose(pose, [stamp, 2 * stamp, 0.1 * stamp], atol=1e-12)


def test_delay_is_applied_and_pose_is_the_capture() -> None:
    src = SampledPoseSource(rate_hz=20.0, delay_s=0.03)
    got = drive(src, 1.0)
    for t, pose, stamp in got:
        assert t - stamp == pytest.approx(0.03, abs=DT + 1e-9)
        np.testing.assert_allclose(pose, [stamp, 2 * stamp, 0.1 * stamp], atol=1e-12)


def test_ins_noise_has_the_specified_spread() -> None:
    noise = InsNoise(tau=0.0)  # white, so the sample std converges fast
    src = SampledPoseSource(rate_hz=20.0, noise=noise, seed=3)
    got = drive(src, 400.0)
    err = np.array([pose - [s, 2 * s, 0.1 * s] for _, pose, s in got])
    horiz = np.sqrt(np.mean(err[:, 0] ** 2 + err[:, 1] ** 2))
    assert horiz == pytest.approx(0.05, rel=0.05)  # BD992 INS-RTK: 0.05 m horizontal
    assert np.std(err[:, 2]) == pytest.approx(math.radians(0.09), rel=0.05)
    # Gauss–Markov (default 2 s): same stationary spread, strongly correlated samples.
    gm = SampledPoseSource(rate_hz=20.0, noise=InsNoise(tau=2.0), seed=4)
    e = np.array([p[0] - s for _, p, s in drive(gm, 400.0)])
    assert np.corrcoef(e[:-1], e[1:])[0, 1] > 0.9
    assert np.std(e) == pytest.approx(0.05 / math.sqrt(2), rel=0.25)
    ins = make_pose_source("ins", seed=1)
    assert ins.delay_s > 0 and ins.noise is not None


def test_dropout_stops_deliveries() -> None:
    src = SampledPoseSource(dropout_after_s=0.5)
    got = drive(src, 1.0)
    assert max(s for _, _, s in got) < 0.5


def test_callback_slot_for_slam() -> None:
    calls = []

    def fake_slam(stamp: float, true_pose: np.ndarray) -> np.ndarray | None:
        calls.append(stamp)
        return None if 0.2 <= stamp < 0.35 else true_pose + 0.01  # lost for 3 frames

    src = CallbackPoseSource(fake_slam, rate_hz=20.0, delay_s=0.05)
    got = drive(src, 1.0)
    assert len(calls) == 21
    stamps = [s for _, _, s in got]
    assert all(not (0.2 <= s < 0.35) for s in stamps)
    for t, pose, s in got:
        assert t - s == pytest.approx(0.05, abs=DT + 1e-9)
        np.testing.assert_allclose(pose, np.array([s, 2 * s, 0.1 * s]) + 0.01, atol=1e-12)
    bad = CallbackPoseSource(lambda s, p: np.zeros(2))
    with pytest.raises(ControlError, match="slam pose"):
        drive(bad, 0.1)


def test_bad_settings_raise() -> None:
    with pytest.raises(ControlError, match="rate_hz"):
        SampledPoseSource(rate_hz=0.0)
    with pytest.raises(ControlError, match="pose source"):
        make_pose_source("gps")
    with pytest.raises(VslamError, match="INS noise"):
        InsNoise(sigma_horizontal=-1.0)
