"""Blank frames on real data (issue 16): a copy of the shared KITTI clip whose frames 20-25 are
black. Tracking must resume (or a new map start) by frame 27 and every later frame must have a
pose; before the blank-frame hold, 4 of 12 concurrent runs never re-found the map (30 lost
frames, a new map at frame 50, keyframe APE 8.09 m). Uses ../shared/data (skips without it)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from vslam.cli.main import main
from vslam.io import read_trajectory

BLACK = range(20, 26)


def _blacked_clip(src: Path, dst: Path) -> Path:
    """A KITTI sequence folder like ``src`` with the frames of ``BLACK`` all zeros."""
    seq_src, seq_dst = src / "sequences" / "90", dst / "sequences" / "90"
    for cam in ("image_0", "image_1"):
        (seq_dst / cam).mkdir(parents=True)
        for png in sorted((seq_src / cam).glob("*.png")):
            img = cv2.imread(str(png), cv2.IMREAD_UNCHANGED)
            if int(png.stem) in BLACK:
                img = np.zeros_like(img)
            cv2.imwrite(str(seq_dst / cam / png.name), img)
    for name in ("calib.txt", "times.txt"):
        shutil.copy(seq_src / name, seq_dst / name)
    (dst / "poses").mkdir()
    shutil.copy(src / "poses" / "90.txt", dst / "poses" / "90.txt")
    return dst


@pytest.mark.shared
@pytest.mark.slow
def test_kitti_black_frames_resume_by_frame_27(tmp_path: Path, shared_data: Path) -> None:
    clip = _blacked_clip(shared_data / "kitti_clip", tmp_path / "clip")
    out = tmp_path / "run"
    assert main(["run", f"kitti:{clip}#90", "--out", str(out), "--quiet"]) == 0
    s = json.loads((out / "run.json").read_text())
    times = np.loadtxt(clip / "sequences" / "90" / "times.txt")
    stamps = read_trajectory(str(out / "frames.tum")).timestamps
    posed = {int(np.argmin(np.abs(times - t))) for t in stamps}
    assert not posed & set(BLACK)  # no pose is made up for a black frame
    assert set(range(27, len(times))) <= posed  # every later frame has a pose
    assert s["lost_frames"] <= len(BLACK) + 1
    assert s["retracked_after_hold"] + s["relocalizations"] >= 1 or s["maps_created"] == 2
    assert all(f <= 28 for f in s["new_map_frames"])  # tracker frame count: 1-based
