"""EuRoC reader: the shared clip rectifies and its ground truth is the rectified left camera."""

from __future__ import annotations

import logging
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from vslam.errors import CalibrationError, FormatError, SequenceError
from vslam.io.euroc import EurocSequence, pair_stamps, read_euroc_pose_csv
from vslam.io.sequences import open_sequence


def _orb_row_offsets(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """|v_left − v_right| of cross-checked ORB matches (the epipolar-line test)."""
    orb = cv2.ORB_create(1000)
    k1, d1 = orb.detectAndCompute(left, None)
    k2, d2 = orb.detectAndCompute(right, None)
    matches = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True).match(d1, d2)
    matches = [m for m in matches if m.distance < 40]
    v1 = np.array([k1[m.queryIdx].pt[1] for m in matches])
    v2 = np.array([k2[m.trainIdx].pt[1] for m in matches])
    return np.abs(v1 - v2)


def _tbs(path: Path) -> np.ndarray:
    text = "\n".join(ln for ln in path.read_text().splitlines() if not ln.startswith("%"))
    return np.array(yaml.safe_load(text)["T_BS"]["data"], dtype=float).reshape(4, 4)


@pytest.mark.shared
def test_shared_clip_rectifies_rows_align(shared_data: Path) -> None:
    """Matched ORB features differ in row by < 1 px median after rectification (> 5 px before)."""
    root = shared_data / "euroc_v101_start"
    seq = open_sequence(f"euroc:{root}")
    assert len(seq) == 95 and seq.skipped_frames == 0
    assert seq.unpaired_right == 4  # cam1/data.csv lists 4 frames past the end of cam0
    assert (seq.camera.width, seq.camera.height) == (752, 480)
    # the VI-sensor baseline is about 11 cm (ORB-SLAM3's EuRoC.yaml: bf/fx = 0.1101 m)
    assert seq.camera.baseline == pytest.approx(0.1101, abs=5e-4)
    frame = next(iter(seq))
    rect = _orb_row_offsets(frame.left, frame.right)
    assert rect.size > 100
    assert np.median(rect) < 1.0
    name = sorted((root / "mav0/cam0/data").iterdir())[0].name
    raw = _orb_row_offsets(cv2.imread(str(root / "mav0/cam0/data" / name), 0),
                           cv2.imread(str(root / "mav0/cam1/data" / name), 0))
    assert np.median(raw) > 5.0  # the test can fail: raw pairs are not row-aligned


@pytest.mark.shared
def test_shared_ground_truth_is_rectified_left_camera(shared_data: Path) -> None:
    """GT centre = left camera; GT x axis × baseline lands on cam1's centre from its own T_BS."""
    root = shared_data / "euroc_v101_start"
    gt_file = root / "V101_GT_left_cam.txt"
    seq = open_sequence(f"euroc:{root}?gt={gt_file}")
    gt = seq.ground_truth
    assert gt is not None
    raw = read_euroc_pose_csv(gt_file)
    assert len(gt) == len(raw) == 2871
    assert gt.timestamps[0] == pytest.approx(1403715274.312, abs=1e-3)
    # optical centre unchanged: the file is already the left camera
    assert np.allclose(gt.positions, raw.positions, atol=1e-12)
    # independent route to the right camera centre: T_w_c0 · T_c0_c1 (from both sensor.yaml)
    t_c0_c1 = np.linalg.solve(_tbs(root / "mav0/cam0/sensor.yaml"),
                              _tbs(root / "mav0/cam1/sensor.yaml"))
    right_centre = raw.positions + raw.rotations.apply(t_c0_c1[:3, 3])
    b = seq.camera.baseline
    via_rect = gt.positions + gt.rotations.apply(np.array([b, 0.0, 0.0]))
    assert np.abs(via_rect - right_centre).max() < 1e-6
    # without R_rect0ᵀ the rectified x axis would miss cam1's centre by millimetres
    unrect = raw.positions + raw.rotations.apply(np.array([b, 0.0, 0.0]))
    assert np.abs(unrect - right_centre).max() > 1e-4
    # the rectified camera still looks along the raw optical axis (within a couple of degrees)
    z_raw = raw.rotations.apply([0, 0, 1.0])
    z_rect = gt.rotations.apply([0, 0, 1.0])
    assert np.degrees(np.arccos(np.clip((z_raw * z_rect).sum(1), -1, 1))).max() < 3.0


@pytest.mark.shared
def test_body_ground_truth_moves_to_camera(shared_data: Path, tmp_path: Path) -> None:
    """Body poses in state_groundtruth_estimate0 give the same GT as the left-camera file."""
    src = shared_data / "euroc_v101_start"
    dst = tmp_path / "mav0"
    for cam in ("cam0", "cam1"):
        (dst / cam / "data").mkdir(parents=True)
        shutil.copy(src / "mav0" / cam / "sensor.yaml", dst / cam / "sensor.yaml")
        names = sorted((src / "mav0" / cam / "data").iterdir())[:3]
        lines = ["#timestamp [ns],filename"]
        for f in names:
            shutil.copy(f, dst / cam / "data" / f.name)
            lines.append(f"{f.stem},{f.name}")
        (dst / cam / "data.csv").write_text("\n".join(lines) + "\n")
    cam_gt = read_euroc_pose_csv(src / "V101_GT_left_cam.txt")[np.arange(50)]
    tbs0 = _tbs(src / "mav0/cam0/sensor.yaml")
    body = cam_gt.right_multiply(np.linalg.inv(tbs0))
    (dst / "state_groundtruth_estimate0").mkdir()
    ns = [round(t * 1e6) * 1000 for t in body.timestamps]
    rows = [",".join([str(n), *(repr(float(v)) for v in (*p, q[3], q[0], q[1], q[2])), "0"])
            for n, p, q in zip(ns, body.positions, body.quaternions, strict=True)]
    (dst / "state_groundtruth_estimate0" / "data.csv").write_text("#h\n" + "\n".join(rows))
    from_body = open_sequence(f"euroc:{tmp_path}").ground_truth
    from_cam = open_sequence(
        f"euroc:{src}?gt={src / 'V101_GT_left_cam.txt'}&gt_frame=cam0").ground_truth
    assert from_body is not None and from_cam is not None
    assert np.allclose(from_body.positions, from_cam.positions[:50], atol=1e-9)
    dq = (from_body.rotations.inv() * from_cam[np.arange(50)].rotations).magnitude()
    assert dq.max() < 1e-8
    # asking for body interpretation of a camera file changes the result (test can fail)
    wrong = open_sequence(f"euroc:{src}?gt={src / 'V101_GT_left_cam.txt'}&gt_frame=body")
    assert wrong.ground_truth is not None
    assert np.abs(wrong.ground_truth.positions[:50] - from_cam.positions[:50]).max() > 0.01


# ---------------------------------------------------------------- generated folders


def _sensor_yaml(path: Path, tbs: np.ndarray, dist: list[float], model: str,
                 intr: tuple[float, float, float, float] = (200.0, 200.0, 80.0, 60.0)) -> None:
    doc = {
        "sensor_type": "camera", "rate_hz": 20, "resolution": [160, 120],
        "camera_model": "pinhole", "intrinsics": list(intr), "distortion_model": model,
        "distortion_coefficients": dist,
        "T_BS": {"cols": 4, "rows": 4, "data": [float(v) for v in tbs.ravel()]},
    }
    path.write_text("%YAML:1.0\n" + yaml.safe_dump(doc))


def _make_euroc(root: Path, n: int = 5, model: str = "radial-tangential",
                b: float = 0.1, rot1: np.ndarray | None = None) -> Path:
    rng = np.random.default_rng(1)
    tbs1 = np.eye(4)
    tbs1[0, 3] = b
    if rot1 is not None:
        tbs1[:3, :3] = rot1
    dist = [-0.1, 0.01, 0.0, 0.0] if model != "equidistant" else [0.01, -0.002, 0.0, 0.0]
    for cam, tbs in (("cam0", np.eye(4)), ("cam1", tbs1)):
        d = root / "mav0" / cam / "data"
        d.mkdir(parents=True)
        _sensor_yaml(root / "mav0" / cam / "sensor.yaml", tbs, dist, model)
        lines = ["#timestamp [ns],filename"]
        for i in range(n):
            ns = 1_000_000_000 + i * 50_000_000
            cv2.imwrite(str(d / f"{ns}.png"), rng.integers(0, 256, (120, 160), dtype=np.uint8))
            lines.append(f"{ns},{ns}.png")
        (root / "mav0" / cam / "data.csv").write_text("\n".join(lines) + "\n")
    return root


def test_missing_right_and_corrupt_images(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    """A left frame whose right partner is absent is dropped and counted; a corrupt file too."""
    root = _make_euroc(tmp_path, n=6)
    csv1 = root / "mav0/cam1/data.csv"
    lines = csv1.read_text().splitlines()
    csv1.write_text("\n".join(lines[:3] + lines[4:]) + "\n")  # drop right frame 2
    files0 = sorted((root / "mav0/cam0/data").iterdir())
    files0[4].write_bytes(b"\x89PNG garbage")
    with caplog.at_level(logging.WARNING):
        seq = open_sequence(f"euroc:{root}")
        assert len(seq) == 5 and seq.skip_reasons["right frame missing"] == 1
        frames = list(seq)
    assert [f.index for f in frames] == [0, 1, 3, 5]
    assert seq.skipped_frames == 2 and seq.skip_reasons["unreadable image"] == 1
    assert "right frame missing" in caplog.text and "unreadable image" in caplog.text
    assert [(r.index, Path(r.file).name) for r in seq.skipped] == [(2, files0[2].name),
                                                                  (4, files0[4].name)]
    assert "truncated PNG" in seq.skipped[1].reason  # the PNG signature, then garbage


@pytest.mark.shared
def test_shared_span_empty_right_image_is_recorded(tmp_path: Path, shared_data: Path) -> None:
    """A 0-byte cam1 PNG in a copy of the shared span: that pair is dropped and recorded."""
    from tests.bad_input.test_run import euroc_copy, euroc_names

    name = euroc_names(shared_data)[3]
    root = euroc_copy(tmp_path, {f"cam1/{name}": 0}, shared_data)
    seq = EurocSequence(root)
    it = iter(seq)
    idx = [next(it).index for _ in range(4)]
    assert idx == [0, 1, 2, 4]
    assert [(r.index, Path(r.file).name) for r in seq.skipped] == [(3, name)]
    assert "empty file (0 bytes)" in seq.skipped[0].reason


def test_non_monotonic_stamps_name_file(tmp_path: Path) -> None:
    """cam0/data.csv going backwards is a FormatError naming that file."""
    root = _make_euroc(tmp_path, n=4)
    csv0 = root / "mav0/cam0/data.csv"
    lines = csv0.read_text().splitlines()
    lines[2], lines[3] = lines[3], lines[2]
    csv0.write_text("\n".join(lines) + "\n")
    with pytest.raises(FormatError, match=r"cam0/data\.csv: timestamps not strictly increasing"):
        open_sequence(f"euroc:{root}")


def test_bad_calibrations_are_clear_errors(tmp_path: Path) -> None:
    """Swapped cameras (baseline ≤ 0) and a non-orthonormal T_BS raise CalibrationError."""
    with pytest.raises(CalibrationError, match="baseline must be > 0"):
        open_sequence(f"euroc:{_make_euroc(tmp_path / 'a', n=2, b=-0.1)}")
    with pytest.raises(CalibrationError, match="not orthonormal"):
        open_sequence(f"euroc:{_make_euroc(tmp_path / 'b', n=2, rot1=np.eye(3) * 1.1)}")
    with pytest.raises(SequenceError, match="gt_frame"):
        open_sequence(f"euroc:{_make_euroc(tmp_path / 'c', n=2)}?gt={tmp_path}/x.csv&gt_frame=imu")


def test_equidistant_rig_rectifies(tmp_path: Path) -> None:
    """An equidistant (fisheye) rig opens, yields frames of the declared size and +baseline."""
    rot = Rotation.from_euler("y", 2.0, degrees=True).as_matrix()
    seq = EurocSequence(_make_euroc(tmp_path, n=3, model="equidistant", rot1=rot))
    assert seq.rig.model == "equidistant"
    assert seq.camera.baseline == pytest.approx(0.1, rel=1e-9)
    frames = list(seq)
    assert len(frames) == 3 and frames[0].left.shape == (120, 160)
    assert not seq.rectification.identity


def test_pair_stamps_mutual_nearest() -> None:
    """Pairs are mutual nearest within tolerance; others are left out."""
    left = np.array([0, 100, 200, 300], dtype=np.int64)
    right = np.array([2, 150, 198, 203, 1000], dtype=np.int64)
    li, ri = pair_stamps(left, right, tol_ns=5)
    assert li.tolist() == [0, 2] and ri.tolist() == [0, 2]
