"""Writers: a small in-memory sequence round-trips through EuRoC and both rosbag versions."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vslam.camera import StereoCamera, StereoFrame
from vslam.errors import SequenceError
from vslam.io.sequences import BaseSequence, ns_to_seconds, open_sequence, seconds_to_ns
from vslam.io.writers import write_euroc, write_rosbag
from vslam.trajectory import Trajectory


class TinySequence(BaseSequence):
    """Random-texture stereo frames with a random-walk ground truth (test fixture)."""

    def __init__(self, n: int = 6, t0: float = 1403715273.262142976, seed: int = 7) -> None:
        rng = np.random.default_rng(seed)
        cam = StereoCamera(fx=301.123456789, fy=299.987654321, cx=80.25, cy=59.75,
                           baseline=0.3217, width=160, height=120)
        # irregular stamps with sub-microsecond parts, at EuRoC-like epoch magnitude
        stamps = t0 + np.cumsum(rng.uniform(0.045, 0.055, n))
        self._imgs = rng.integers(0, 256, (n, 2, 120, 160), dtype=np.uint8)
        self._stamps = stamps
        gt_t = t0 + np.arange(3 * n) * 0.02
        gt = Trajectory(gt_t, rng.normal(size=(3 * n, 3)),
                        Rotation.random(3 * n, random_state=seed).as_quat(), name="tiny gt")
        super().__init__("tiny:", cam, gt)

    def __len__(self) -> int:
        return len(self._stamps)

    def _frames(self) -> Iterator[StereoFrame]:
        for i, t in enumerate(self._stamps):
            yield StereoFrame(float(t), self._imgs[i, 0], self._imgs[i, 1], i)


def _assert_same(src: TinySequence, uri: str) -> None:
    with open_sequence(uri) as back:
        assert len(back) == len(src)
        for name in ("fx", "fy", "cx", "cy", "baseline"):
            assert getattr(back.camera, name) == pytest.approx(getattr(src.camera, name),
                                                               abs=1e-9), name
        assert (back.camera.width, back.camera.height) == (160, 120)
        frames = list(back)
        assert back.skipped_frames == 0
    want = list(src)
    assert len(frames) == len(want)
    got_ns = seconds_to_ns(np.array([f.timestamp for f in frames]))
    want_ns = seconds_to_ns(np.array([f.timestamp for f in want]))
    assert np.abs(got_ns - want_ns).max() <= 1
    for a, b in zip(frames, want, strict=True):
        assert np.array_equal(a.left, b.left) and np.array_equal(a.right, b.right)
    gt, ref = back.ground_truth, src.ground_truth
    assert gt is not None and ref is not None and len(gt) == len(ref)
    assert np.abs(seconds_to_ns(gt.timestamps) - seconds_to_ns(ref.timestamps)).max() <= 1
    assert np.allclose(gt.positions, ref.positions, atol=1e-12, rtol=0)
    assert (gt.rotations.inv() * ref.rotations).magnitude().max() < 1e-9


def test_seconds_ns_round_trip_is_exact() -> None:
    """Float seconds → ns → seconds returns the same float at epoch magnitudes."""
    s = 1403715273.262142976 + np.random.default_rng(0).uniform(0, 1e4, 1000)
    assert np.array_equal(ns_to_seconds(seconds_to_ns(s)), s)
    naive = np.round(s * 1e9).astype(np.int64)  # the ~128 ns error seconds_to_ns avoids
    assert np.abs(naive - seconds_to_ns(s)).max() > 1


def test_euroc_round_trip(tmp_path: Path) -> None:
    """write_euroc then euroc: reads images, stamps, camera and GT back identically."""
    src = TinySequence()
    write_euroc(src, tmp_path / "out")
    assert (tmp_path / "out/mav0/cam1/sensor.yaml").read_text().startswith("%YAML:1.0")
    _assert_same(src, f"euroc:{tmp_path / 'out'}")
    with pytest.raises(SequenceError, match="exists already"):
        write_euroc(src, tmp_path / "out")


@pytest.mark.parametrize("version,name", [("rosbag1", "x.bag"), ("rosbag2", "x2"),
                                          ("rosbag2", "x3.mcap")])
def test_rosbag_round_trip(tmp_path: Path, version: str, name: str) -> None:
    """write_rosbag (ROS 1, ROS 2 sqlite3, ROS 2 MCAP) then bag: reads back identically."""
    src = TinySequence()
    path = write_rosbag(src, tmp_path / name, version)  # type: ignore[arg-type]
    _assert_same(src, f"bag:{path}")
    with pytest.raises(SequenceError, match="exists already"):
        write_rosbag(src, path, version)  # type: ignore[arg-type]
