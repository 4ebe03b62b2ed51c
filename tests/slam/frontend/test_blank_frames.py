"""Blank frames on real data (issue 16): a copy of the shared KITTI clip whose frames 20-25 are
black. Tracking must resume (or a new map start) by frame 27, every later frame must have a
pose, and ``frames_final.tum`` over frames 27-50 must be within 2x the clean clip's Sim(3) APE
over the same frames (ground truth: the clip's poses). Before the blank-frame hold, 4 of 12
concurrent runs never re-found the map (30 lost frames, a new map at frame 50, keyframe APE
8.09 m); with the hold but a keyframe only after relocalisation's lockout, the two frames after
the gap kept a 7 m-old reference keyframe and were 10-12 cm off (2.1-7.5x the clean APE).
Uses ../shared/data (skips without it)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from vslam.cli.main import main
from vslam.io import read_trajectory
from vslam.metrics import umeyama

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


def _sim3_ape_after(out: Path, times: np.ndarray, first: int) -> float:
    """Sim(3)-aligned RMSE of ``frames_final.tum``'s frames >= ``first`` against the run's
    ``ground_truth.tum`` (the clip's poses), aligned over those frames only."""
    est, gt = (read_trajectory(str(out / n)) for n in ("frames_final.tum", "ground_truth.tum"))
    idx = np.array([int(np.argmin(np.abs(times - t))) for t in est.timestamps])
    keep = idx >= first
    gi = [int(np.argmin(np.abs(gt.timestamps - t))) for t in est.timestamps[keep]]
    p, g = est.positions[keep], gt.positions[gi]
    R, t, s = umeyama(p, g, with_scale=True)
    return float(np.sqrt(np.mean(np.sum((s * p @ R.T + t - g) ** 2, axis=1))))


@pytest.mark.shared
@pytest.mark.slow
def test_kitti_black_frames_resume_by_frame_27(tmp_path: Path, shared_data: Path) -> None:
    clip = _blacked_clip(shared_data / "kitti_clip", tmp_path / "clip")
    out, clean = tmp_path / "run", tmp_path / "clean"
    # deterministic: the accuracy bound below is then a repeatable fact, not a thread-timing
    # draw (a concurrent run once gave 0.028 against 0.010 m; see the note on issue 16)
    assert main(["run", f"kitti:{clip}#90", "--out", str(out), "--quiet",
                 "--deterministic"]) == 0
    assert main(["run", f"kitti:{shared_data / 'kitti_clip'}#90", "--out", str(clean),
                 "--quiet", "--deterministic"]) == 0
    s = json.loads((out / "run.json").read_text())
    times = np.loadtxt(clip / "sequences" / "90" / "times.txt")
    stamps = read_trajectory(str(out / "frames.tum")).timestamps
    posed = {int(np.argmin(np.abs(times - t))) for t in stamps}
    assert not posed & set(BLACK)  # no pose is made up for a black frame
    assert set(range(27, len(times))) <= posed  # every later frame has a pose
    assert s["lost_frames"] <= len(BLACK) + 1
    assert s["retracked_after_hold"] + s["relocalizations"] >= 1 or s["maps_created"] == 2
    assert all(f <= 28 for f in s["new_map_frames"])  # tracker frame count: 1-based
    # the Atlas trajectory after the gap is as accurate as the clean run's over the same frames
    # (measured, 4 concurrent runs each: 0.0072-0.0097 m against clean 0.0063-0.0108 m;
    # deterministic 0.0087 against 0.0080 m)
    ape_black, ape_clean = (_sim3_ape_after(o, times, 27) for o in (out, clean))
    assert ape_black <= 2.0 * ape_clean, (ape_black, ape_clean)
