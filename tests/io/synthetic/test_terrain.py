"""Rough terrain: the height field's statistics match its parameters, and the body pose from
four wheel contacts matches a hand-computed case."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vslam.io.synthetic.terrain import (
    TRACK,
    WHEELBASE,
    HeightField,
    TerrainParams,
    VibrationParams,
    body_poses,
    vibration,
)


def test_height_field_rms_matches_parameter() -> None:
    hf = HeightField(TerrainParams(rms=0.03, wl_min=0.5, wl_max=5.0, seed=3))
    xx, yy = np.meshgrid(np.arange(0, 200, 0.13), np.arange(0, 200, 0.17))
    z = hf(xx, yy)
    assert float(np.sqrt(np.mean(z ** 2))) == pytest.approx(0.03, rel=0.1)
    assert abs(float(z.mean())) < 0.005


def test_height_field_dominant_wavelength_by_fft() -> None:
    hf = HeightField(TerrainParams(rms=0.02, wl_min=2.0, wl_max=2.0, seed=1))
    n, dx = 512, 0.1
    xx, yy = np.meshgrid(np.arange(n) * dx, np.arange(n) * dx)
    z = hf(xx, yy) * np.outer(np.hanning(n), np.hanning(n))
    spec = np.abs(np.fft.fft2(z)) ** 2
    f = np.fft.fftfreq(n, dx)
    fr = np.hypot(*np.meshgrid(f, f))
    bins = np.arange(0, 2.0, 1.0 / (n * dx))
    power = np.bincount(np.digitize(fr.ravel(), bins), spec.ravel(), minlength=bins.size + 1)
    peak = bins[int(np.argmax(power[1:bins.size]))] + 0.5 / (n * dx)
    assert 1.0 / peak == pytest.approx(2.0, rel=0.06)


def test_stones_have_their_height() -> None:
    hf = HeightField(TerrainParams(stones=0.2, stone_height=0.05, stone_radius=0.2, seed=2))
    xx, yy = np.meshgrid(np.arange(0, 40, 0.02), np.arange(0, 40, 0.02))
    z = hf(xx, yy)
    assert z.min() == 0.0
    # Heights are stone_height·[0.5, 1.5); stones may touch, so allow a little above.
    assert 0.05 <= z.max() <= 0.1
    assert 0.0 < float((z > 0).mean()) < 0.2 * math.pi * 0.2 ** 2 * 1.2


class _FrontLeftBump:
    """A field that is h under the front-left wheel of a robot at the origin facing +x."""

    def __init__(self, h: float) -> None:
        self.h = h

    def __call__(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return np.where((x > 0) & (y > 0), self.h, 0.0)


def test_body_pose_from_bump_under_front_left_wheel() -> None:
    h = 0.1
    T = body_poses([0.0], [0.0], [0.0], _FrontLeftBump(h))[0]  # type: ignore[arg-type]
    assert T[2, 3] == pytest.approx(h / 4)
    # Front up → nose up: the body's x axis gains +z; left up → the y axis gains +z.
    pitch_up = math.asin(T[2, 0])
    roll_left_up = math.asin(T[2, 1] / math.cos(pitch_up))
    assert pitch_up == pytest.approx(math.atan((h / 2) / WHEELBASE), rel=1e-9)
    assert roll_left_up == pytest.approx(math.atan((h / 2) / TRACK), rel=1e-9)
    # Heading unchanged, rotation orthonormal.
    assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3))
    assert T[1, 0] == pytest.approx(0.0, abs=1e-12)


def test_body_pose_turned_robot_rotates_contacts() -> None:
    # Facing +y, the front-left wheel is at (−0.9, +0.9): the same bump now lies under the
    # front-right wheel's mirror, so the roll changes sign and pitch stays nose-up.
    h = 0.1
    T = body_poses([0.0], [0.0], [math.pi / 2], _FrontLeftBump(h))[0]  # type: ignore[arg-type]
    fwd, left = T[:3, 0], T[:3, 1]
    assert fwd[2] == pytest.approx(math.sin(math.atan(h / 2 / WHEELBASE)), rel=1e-6)
    assert left[2] < 0


def test_vibration_amplitude_and_band() -> None:
    p = VibrationParams(amp_deg=0.1, amp_m=0.002, seed=4)
    t = np.arange(0, 20, 1e-3)
    v = vibration(t, p)
    # Each channel: RMS = amplitude/√2 (weights normalised), energy inside 10–30 Hz.
    assert np.sqrt(np.mean(v[:, 1] ** 2)) == pytest.approx(math.radians(0.1) / math.sqrt(2),
                                                           rel=0.05)
    spec = np.abs(np.fft.rfft(v[:, 0])) ** 2
    f = np.fft.rfftfreq(t.size, 1e-3)
    assert spec[(f >= 10) & (f <= 30)].sum() > 0.99 * spec.sum()
