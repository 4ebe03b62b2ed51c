"""A frozen camera never gives a confident wrong pose (issue 13, part C).

The frozen-pair detector on synthetic images (identical -> frozen; sensor noise, even on a
still scene -> live; flat images -> left to the blank-frame handling) and on a real standing-
still camera (EuRoC V1_01's first frames: live, never frozen); the tracker on an exactly
rendered corridor whose images freeze; and the KITTI clip with frames 20-25 repeating frame 19
(timestamps advancing), scored against KITTI's ground truth and the clean run's APE.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.support.slam_planar_world import PlanarCorridor
from vslam.camera import StereoFrame
from vslam.metrics import ape
from vslam.slam.backend.local_mapping import LocalMappingOptions
from vslam.slam.frontend.frame import FreezeDetector
from vslam.slam.settings import Settings
from vslam.slam.system import Slam

FROZEN = range(20, 26)  # frames 20-25 repeat frame 19


@pytest.fixture(scope="module")
def corridor() -> tuple[PlanarCorridor, list[StereoFrame]]:
    """An exactly rendered stereo corridor (0.2 m steps at 20 Hz) and its frames."""
    seq = PlanarCorridor(n=40, step=0.2, seed=1)
    return seq, seq.frames()


def _texture(seed: int, shape: tuple[int, int] = (370, 1226)) -> np.ndarray:
    """A textured 8-bit image (smoothed noise, full grey range) standing in for a scene."""
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.uniform(0, 255, shape).astype(np.float32), (0, 0), 3.0)
    img = (img - img.min()) / (img.max() - img.min()) * 230 + 10
    return img.astype(np.uint8)


def _noisy(img: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """The scene as a live sensor sees it: temporal noise of ``sigma`` grey levels."""
    return np.clip(np.rint(img + rng.normal(0.0, sigma, img.shape)), 0, 255).astype(np.uint8)


def test_detector_identical_pair_is_frozen_noisy_still_scene_is_not() -> None:
    left, right = _texture(1), _texture(2)
    det = FreezeDetector()
    assert not det.update(left, right)  # nothing to compare with yet
    assert det.update(left.copy(), right.copy())  # the same pixels again: frozen
    assert det.last_mad == (0.0, 0.0)
    # a still robot with a live camera: the same scene, new sensor noise each frame. Half a
    # grey level of noise (quieter than any real 8-bit sensor: EuRoC's is ~1.2 levels) is
    # never taken for a frozen driver
    rng = np.random.default_rng(3)
    for sigma in (0.5, 1.0, 2.0):
        det.reset()
        assert not det.update(_noisy(left, sigma, rng), _noisy(right, sigma, rng))
        for _ in range(5):
            assert not det.update(_noisy(left, sigma, rng), _noisy(right, sigma, rng)), sigma
            assert min(det.last_mad) > 0.25
    # a live camera whose right image alone repeats is not a frozen stereo pair
    det.reset()
    det.update(left, right)
    assert not det.update(_noisy(left, 1.0, rng), right)
    # a frame that differs (the vehicle moved) is live, and the next repeat is frozen again
    det.reset()
    det.update(left, right)
    other_l, other_r = _texture(4), _texture(5)
    assert not det.update(other_l, other_r)
    assert det.update(other_l, other_r)


def test_detector_flat_images_and_size_changes_are_not_frozen() -> None:
    det = FreezeDetector()
    black = np.zeros((370, 1226), np.uint8)
    white = np.full((370, 1226), 255, np.uint8)
    for img in (black, white):
        det.reset()
        det.update(img, img)
        assert not det.update(img.copy(), img.copy())  # equal by clipping, not frozen
    left, right = _texture(6), _texture(7)
    det.update(left, right)
    assert not det.update(left[:, :600], right[:, :600])  # another size: nothing to compare
    with pytest.raises(ValueError):
        FreezeDetector(max_mad=-1.0)


@pytest.mark.shared
def test_detector_real_still_camera_is_live(shared_data: Path) -> None:
    """EuRoC V1_01's first 95 frames: the MAV stands still, the camera is live."""
    cam = shared_data / "euroc_v101_start" / "mav0"
    lefts = sorted((cam / "cam0" / "data").glob("*.png"))
    rights = sorted((cam / "cam1" / "data").glob("*.png"))
    assert len(lefts) == len(rights) > 90
    det = FreezeDetector()
    mads = []
    for fl, fr in zip(lefts, rights, strict=True):
        frozen = det.update(cv2.imread(str(fl), cv2.IMREAD_GRAYSCALE),
                            cv2.imread(str(fr), cv2.IMREAD_GRAYSCALE))
        assert not frozen, fl.name
        mads.append(min(det.last_mad))
    assert np.nanmin(mads) > 4 * det.max_mad  # a wide margin, not a near miss


def test_tracker_holds_frozen_corridor_frames_then_retracks(
    corridor: tuple[PlanarCorridor, list[StereoFrame]],
) -> None:
    """Exactly rendered corridor, frames 20-25 repeating frame 19: held, then re-tracked."""
    seq, frames = corridor
    slam = Slam(Settings(), seq.camera, local_ba=False,
                mapping_options=LocalMappingOptions(threaded=False))
    published = {}
    for f in frames:
        if f.index in FROZEN:
            f = StereoFrame(f.timestamp, frames[19].left, frames[19].right, f.index)
        pose = slam.track(f)
        if pose is not None:
            published[f.index] = pose
    assert slam.tracker.frozen_frames == len(FROZEN)
    assert not any(i in FROZEN for i in published)  # held frames publish no pose
    assert slam.lost_frames == 0 and slam.n_maps == 1
    assert set(published) == set(range(len(frames))) - set(FROZEN)
    # every published pose, before and after the freeze, close to the exact truth
    r = ape(seq.ground_truth, slam.online_trajectory(), align="se3")
    assert r.stats.max < 0.03 * seq.ground_truth.path_length(), r.stats.max
    # the first fresh frame is placed 1.4 m (7 steps) on from the held pose, as the truth is
    k = int(np.flatnonzero(seq.stamps == published[26].timestamp)[0])
    gt_26 = seq.ground_truth.positions[k]
    gt_19 = seq.ground_truth.positions[19]
    step = np.linalg.norm(published[26].position - published[19].position)
    assert abs(step - np.linalg.norm(gt_26 - gt_19)) < 0.05, step


def test_tracker_stopped_during_freeze_gets_the_stopped_pose(
    corridor: tuple[PlanarCorridor, list[StereoFrame]],
) -> None:
    """The camera freezes on frame 19 while the vehicle stops; when it thaws the vehicle is
    at frame 20's pose, not 7 steps on: the re-track must find that, not the extrapolation."""
    seq, frames = corridor
    slam = Slam(Settings(), seq.camera, local_ba=False,
                mapping_options=LocalMappingOptions(threaded=False))
    dt = 0.05
    stream = [*frames[:20]]
    stream += [StereoFrame(frames[19].timestamp + dt * k, frames[19].left, frames[19].right,
                           100 + k) for k in range(1, 7)]
    stream += [StereoFrame(f.timestamp + 6 * dt, f.left, f.right, f.index) for f in frames[20:]]
    poses = {f.index: slam.track(f) for f in stream}
    assert slam.tracker.frozen_frames == 6
    assert all(poses[100 + k] is None for k in range(1, 7))
    # every published pose where the truth says (frames by index: the stamps were shifted)
    for i in range(len(frames)):
        p = poses[i]
        if p is None:
            continue
        gt = seq.ground_truth.positions[i]
        assert np.linalg.norm(p.position - gt) < 0.1, (i, p.position, gt)
    assert poses[20] is not None or poses[21] is not None  # re-tracked, not left lost


# ------------------------------------------------------------------------------ KITTI
def _frozen_copy(src: Path, dst: Path) -> Path:
    """The KITTI clip with frames 20-25 of both cameras copies of frame 19 (rest symlinked)."""
    seq_src, seq_dst = src / "sequences" / "90", dst / "sequences" / "90"
    (dst / "poses").mkdir(parents=True)
    (dst / "poses" / "90.txt").symlink_to(src / "poses" / "90.txt")
    for cam in ("image_0", "image_1"):
        (seq_dst / cam).mkdir(parents=True)
        for img in sorted((seq_src / cam).glob("*.png")):
            i = int(img.stem)
            if i in FROZEN:
                shutil.copyfile(seq_src / cam / "000019.png", seq_dst / cam / img.name)
            else:
                (seq_dst / cam / img.name).symlink_to(img)
    for name in ("calib.txt", "times.txt"):
        (seq_dst / name).symlink_to(seq_src / name)
    return dst


@pytest.mark.shared
@pytest.mark.slow
def test_kitti_frozen_camera_no_confident_wrong_pose(shared_data: Path, tmp_path: Path) -> None:
    """Frames 20–25 repeat frame 19. The default (concurrent) run holds them, publishes
    nothing for them and no pose after them strays; the accuracy after the freeze is judged
    in --deterministic runs, where it does not follow thread timing (see below)."""
    import dataclasses

    from vslam.io import read_trajectory
    from vslam.slam.run import run_slam

    clip = shared_data / "kitti_clip"
    frozen = _frozen_copy(clip, tmp_path / "frozen")
    run = run_slam(f"kitti:{frozen}#90", Settings(), tmp_path / "run", progress=False)
    s = run.summary
    on_disk = json.loads((tmp_path / "run" / "run.json").read_text())
    assert on_disk["frozen_frames"] == s["frozen_frames"] == len(FROZEN)
    assert s["maps"] == 1
    # held frames are not in the published trajectory, every other frame is (or is lost)
    held = {round(0.1 * i, 3) for i in FROZEN}
    stamps = {round(float(t), 3) for t in run.online.timestamps}
    assert not stamps & held
    assert len(run.online) + s["lost_frames"] == 51 - len(FROZEN)
    # no pose after the freeze more than 1 m from the truth after SE(3) alignment
    gt = read_trajectory(tmp_path / "run" / "ground_truth.tum")
    r = ape(gt, run.online, align="se3")
    after = r.aligned_estimate.timestamps > 2.55  # type: ignore[union-attr]
    assert after.sum() >= 20
    assert r.errors[after].max() < 1.0, r.errors[after].max()
    # Accuracy: within 2x the clean run's (issue 13), frame APE over the same frames (the
    # clean run without the held ones: easy middle frames the frozen run cannot have). Judged
    # deterministically: in concurrent runs the ratio follows how far tracking runs ahead of
    # local mapping after the freeze — measured 1.36-1.84x on a quiet machine, 2.2x on a
    # loaded one once tracking became 3x faster (issue 19); deterministic: 1.05x.
    det = dataclasses.replace(Settings(), deterministic=True)
    clean_run = run_slam(f"kitti:{clip}#90", det, tmp_path / "clean_det", progress=False)
    det_run = run_slam(f"kitti:{frozen}#90", det, tmp_path / "run_det", progress=False)
    clean, sd = clean_run.summary, det_run.summary
    assert clean["frozen_frames"] == 0 and sd["frozen_frames"] == len(FROZEN)
    assert sd["ape_kf_rmse"] <= 2 * clean["ape_kf_rmse"], (sd["ape_kf_rmse"],
                                                           clean["ape_kf_rmse"])
    keep = ~np.isin(np.round(clean_run.online.timestamps, 3), sorted(held))
    clean_same = ape(gt, clean_run.online[keep], align="se3").stats.rmse
    frozen_odom = ape(gt, det_run.online, align="se3").stats.rmse
    assert frozen_odom <= 2 * clean_same, (frozen_odom, clean_same)
