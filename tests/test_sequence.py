"""``vslam.sequence.StereoSequence``: the protocol every source satisfies is checked structurally at
run time, so a hand-written source with the members is one, and one missing any member is not;
the shipped sources satisfy it (the synthetic one is also checked in tests/io/synthetic/)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from vslam.camera import StereoCamera, StereoFrame
from vslam.sequence import StereoSequence
from vslam.trajectory import Trajectory

MEMBERS = ("uri", "camera", "ground_truth", "__len__", "__iter__", "__enter__", "__exit__")


class ListSequence:
    """A two-frame in-memory source written against the protocol's documentation only."""

    def __init__(self) -> None:
        self.uri = "memory:two"
        self.camera = StereoCamera(100.0, 100.0, 32.0, 24.0, 0.1, 64, 48)
        img = np.zeros((48, 64), np.uint8)
        self._frames = [StereoFrame(0.1 * i, img, img, i) for i in range(2)]

    @property
    def ground_truth(self) -> Trajectory | None:
        return None

    def __len__(self) -> int:
        return len(self._frames)

    def __iter__(self) -> Iterator[StereoFrame]:
        return iter(self._frames)

    def __enter__(self) -> ListSequence:
        return self

    def __exit__(self, *exc: object) -> None:
        return None


def test_a_hand_written_source_is_a_stereo_sequence() -> None:
    """A class that never names the protocol but has its members is one (structural typing),
    and it iterates its frames in time order."""
    seq = ListSequence()
    assert isinstance(seq, StereoSequence)
    with seq as s:
        assert [f.index for f in s] == [0, 1] and len(s) == 2


@pytest.mark.parametrize("missing", MEMBERS)
def test_a_source_missing_any_member_is_not(missing: str) -> None:
    """Removing any one member (attribute, property or dunder) makes isinstance false: every
    member is part of the contract (the same construction without removing one is one)."""

    def build(without: str) -> object:
        attrs = {k: v for k, v in vars(ListSequence).items() if k != without}
        obj = object.__new__(type("Partial", (), attrs))
        if without != "uri":
            obj.uri = "memory:partial"  # type: ignore[attr-defined]
        if without != "camera":
            obj.camera = StereoCamera(100.0, 100.0, 32.0, 24.0, 0.1, 64, 48)  # type: ignore
        return obj

    assert isinstance(build(""), StereoSequence)
    assert not isinstance(build(missing), StereoSequence)


def test_shipped_sources_satisfy_it(tmp_path: Path) -> None:
    """A KITTI-layout folder and the planar test corridor open as StereoSequences."""
    import cv2

    from tests.support.slam_planar_world import PlanarCorridor
    from vslam.io import open_sequence

    root = tmp_path / "kitti"
    seq_dir = root / "sequences" / "00"
    for cam in ("image_0", "image_1"):
        (seq_dir / cam).mkdir(parents=True)
        for i in range(2):
            cv2.imwrite(str(seq_dir / cam / f"{i:06d}.png"), np.full((48, 64), 100, np.uint8))
    p = "P{}: 100 0 32 {} 0 100 24 0 0 0 1 0\n"
    (seq_dir / "calib.txt").write_text(p.format(0, 0) + p.format(1, -10))
    (seq_dir / "times.txt").write_text("0.0\n0.1\n")
    with open_sequence(f"kitti:{root}#00") as kitti:
        assert isinstance(kitti, StereoSequence) and len(kitti) == 2
    assert isinstance(PlanarCorridor(n=2), StereoSequence)
