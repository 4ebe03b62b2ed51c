"""Robot paths: the paper's 19 m × 10 m lemniscate, two laps at 0.3 m/s and 20 Hz; others."""

from __future__ import annotations

import numpy as np
import pytest

from vslam.errors import SequenceError
from vslam.io.synthetic.paths import lemniscate, make_path, square_loop, straight
from vslam.io.synthetic.rig import CameraMount


def test_lemniscate_dimensions_laps_and_speed() -> None:
    p = lemniscate()
    assert p.x.max() - p.x.min() == pytest.approx(19.0, abs=1e-3)
    assert p.y.max() - p.y.min() == pytest.approx(10.0, abs=1e-3)
    lap = p.curve.lap_length
    # Independent arc length of x = 9.5 sin s, y = 5 sin 2s by dense polyline summation.
    s = np.linspace(0, 2 * np.pi, 400001)
    poly = np.hypot(np.diff(9.5 * np.sin(s)), np.diff(5.0 * np.sin(2 * s))).sum()
    assert lap == pytest.approx(poly, rel=1e-6)
    # Two laps at 0.3 m/s sampled at 20 Hz.
    assert p.duration == pytest.approx(2 * lap / 0.3)
    assert len(p) == int(np.floor(2 * lap / 0.3 * 20 + 1e-9)) + 1
    np.testing.assert_allclose(np.diff(p.timestamps), 0.05)
    steps = np.hypot(np.diff(p.x), np.diff(p.y))
    np.testing.assert_allclose(steps, 0.3 / 20, rtol=1e-3)
    # A closed figure-eight: ends where it started, passes the crossing 4 times in two laps.
    np.testing.assert_allclose([p.x[-1], p.y[-1]], [p.x[0], p.y[0]], atol=0.02)
    near_origin = np.hypot(p.x, p.y) < 0.01
    crossings = np.count_nonzero(np.diff(near_origin.astype(int)) == 1) + int(near_origin[0])
    assert crossings == 4


def test_heading_is_tangent_of_motion() -> None:
    p = lemniscate(laps=0.5)
    dx, dy = np.diff(p.x), np.diff(p.y)
    mid = 0.5 * (p.yaw[1:] + p.yaw[:-1])
    err = np.angle(np.exp(1j * (np.arctan2(dy, dx) - mid)))
    assert np.abs(err).max() < 1e-3


def test_camera_trajectory_follows_base_with_mount() -> None:
    p = lemniscate(laps=0.1)
    m = CameraMount()
    cam = p.camera_trajectory(m)
    assert len(cam) == len(p)
    np.testing.assert_allclose(cam.positions[:, 2], m.height)
    base = p.base_trajectory()
    np.testing.assert_allclose(base.positions[:, :2], p.xy)
    d = np.linalg.norm(cam.positions[:, :2] - p.xy, axis=1)
    np.testing.assert_allclose(d, np.hypot(m.forward, m.baseline / 2), atol=1e-9)


def test_square_loop_and_straight() -> None:
    q = square_loop(side=10.0, laps=1.0)
    assert q.x.max() - q.x.min() == pytest.approx(10.0, abs=1e-6)
    assert q.y.max() - q.y.min() == pytest.approx(10.0, abs=1e-6)
    assert q.curve.lap_length == pytest.approx(4 * 6.0 + 2 * np.pi * 2.0)
    np.testing.assert_allclose(np.hypot(np.diff(q.x), np.diff(q.y)), 0.015, rtol=1e-5)
    s = straight(distance=12.0, speed=0.5, rate=10.0)
    assert s.x[-1] == pytest.approx(12.0)
    np.testing.assert_allclose(s.y, 0.0)
    assert len(s) == 241


def test_duration_overrides_laps_and_bad_names() -> None:
    assert len(lemniscate(duration=1.0)) == 21
    with pytest.raises(SequenceError, match="expected one of"):
        make_path("circle")
    with pytest.raises(SequenceError, match="speed"):
        lemniscate(speed=0.0)
