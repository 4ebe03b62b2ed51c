"""``vslam info``: the summary of real and generated sequences, and exit 2 on bad input."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from vslam.cli.main import main
from vslam.io.writers import BagStereoWriter


def _kitti(root: Path, n: int = 5, bf: float = 30.0) -> Path:
    seq = root / "sequences" / "00"
    for cam in ("image_0", "image_1"):
        (seq / cam).mkdir(parents=True)
        for i in range(n):
            cv2.imwrite(str(seq / cam / f"{i:06d}.png"), np.full((20, 30), i * 10, np.uint8))
    (seq / "calib.txt").write_text(f"P0: 100 0 15 0 0 100 10 0 0 0 1 0\n"
                                   f"P1: 100 0 15 {-bf} 0 100 10 0 0 0 1 0\n")
    (seq / "times.txt").write_text("\n".join(f"{0.25 * i}" for i in range(n)) + "\n")
    (root / "poses").mkdir()
    (root / "poses" / "00.txt").write_text(
        "".join(f"1 0 0 {2.0 * i} 0 1 0 0 0 0 1 0\n" for i in range(n)))
    return root


def test_info_of_generated_kitti(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Frames, 4 Hz rate, resolution, fx, baseline 0.3 m, 1 s duration, GT 8 m path."""
    root = _kitti(tmp_path)
    out_json = tmp_path / "info.json"
    assert main(["info", f"kitti:{root}#00", "--json", str(out_json)]) == 0
    text = capsys.readouterr().out
    assert "frames      5" in text and "4.000 Hz" in text and "30x20" in text
    assert "fx 100.0000" in text and "baseline    0.3000 m" in text
    info = json.loads(out_json.read_text())
    assert info["frames"] == 5 and info["duration"] == pytest.approx(1.0)
    assert info["gt_poses"] == 5 and info["gt_path_length"] == pytest.approx(8.0)
    assert info["gt_frames_covered"] == 5


@pytest.mark.shared
def test_info_of_shared_kitti_clip(shared_data: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The shared clip: 51 frames at 10 Hz, fx 707.0912, baseline 0.5372 m, 51 GT poses."""
    assert main(["info", f"kitti:{shared_data / 'kitti_clip'}#90", "--json", "-"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["frames"] == 51 and info["rate_hz"] == pytest.approx(10.0)
    assert info["fx"] == pytest.approx(707.0912) and round(info["baseline"], 4) == 0.5372
    assert info["gt_poses"] == 51


def _run_err(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 2, err
    assert "Traceback" not in err
    lines = [ln for ln in err.strip().splitlines() if ln.startswith("vslam: error:")]
    assert len(lines) == 1, err
    return lines[0]


def test_bad_inputs_exit_2_with_one_line(tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    """Missing path, unknown scheme, bad calibration, backwards stamps, truncated bag, encoding."""
    assert "does not exist" in _run_err(["info", str(tmp_path / "nope")], capsys)
    assert "unknown sequence scheme 'tum'" in _run_err(["info", "tum:x"], capsys)
    bad = _kitti(tmp_path / "bad", bf=-30.0)
    assert "baseline" in _run_err(["info", f"kitti:{bad}#00"], capsys)
    back = _kitti(tmp_path / "back")
    (back / "sequences/00/times.txt").write_text("0\n0.5\n0.25\n1\n1.25\n")
    assert "times.txt: timestamps not strictly increasing" in _run_err(
        ["info", f"kitti:{back}#00"], capsys)
    cut = tmp_path / "cut.bag"
    cut.write_bytes(b"#ROSBAG V2.0\n" + b"\x00" * 40)
    assert "truncated or corrupt" in _run_err(["info", str(cut)], capsys)
    enc = tmp_path / "enc.bag"
    with BagStereoWriter(enc, "rosbag1") as bag:
        img = np.zeros((4, 6, 2), np.uint8)
        bag.image("/cam0/image_raw", 10**9, img, encoding="yuv422")
        bag.image("/cam1/image_raw", 10**9, img, encoding="yuv422")
    msg = _run_err(["info", f"bag:{enc}?calib={tmp_path}/none.yaml"], capsys)
    assert "none.yaml: calibration file not found" in msg
    cal = tmp_path / "r.yaml"
    cal.write_text("%YAML:1.0\nCamera.type: \"Rectified\"\nCamera1.fx: 5.0\nCamera1.fy: 5.0\n"
                   "Camera1.cx: 3.0\nCamera1.cy: 2.0\nCamera.width: 6\nCamera.height: 4\n"
                   "Stereo.b: 0.1\n")
    msg = _run_err(["info", f"bag:{enc}?calib={cal}"], capsys)
    assert "/cam0/image_raw: unsupported image encoding 'yuv422'" in msg


def _stereo_bag(path: Path, n: int, gt: str | None) -> Path:
    """A ROS 1 bag with n mono8 stereo pairs (+ CameraInfo) and, if named, 2n ground-truth
    poses on topic ``gt``."""
    from vslam.camera import StereoCamera

    cam = StereoCamera(200.0, 200.0, 40.0, 30.0, 0.25, 80, 60)
    img = np.random.default_rng(2).integers(0, 256, (60, 80), dtype=np.uint8)
    with BagStereoWriter(path, "rosbag1") as bag:
        for i in range(n):
            ns = 10**9 + i * 50_000_000
            bag.image("/stereo/left/image_raw", ns, img)
            bag.image("/stereo/right/image_raw", ns, img)
            bag.camera_info("/stereo/left/camera_info", ns, cam, right=False)
            bag.camera_info("/stereo/right/camera_info", ns, cam, right=True)
        for k in range(2 * n if gt else 0):
            bag.pose(gt or "", 10**9 + k * 25_000_000, np.array([0.1 * k, 0.0, 0.0]),
                     np.array([0.0, 0.0, 0.0, 1.0]))
    return path


def test_info_of_bag_lists_topics_counts_and_picks(tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    """Every topic with its type and message count, and which topics were picked for left,
    right and ground truth (text and JSON)."""
    bag = _stereo_bag(tmp_path / "s.bag", 6, "/ground_truth/pose")
    assert main(["info", f"bag:{bag}", "--json", str(tmp_path / "i.json")]) == 0
    text = capsys.readouterr().out
    rows = text.splitlines()
    assert any("/stereo/left/image_raw" in r and " 6 msgs" in r and "sensor_msgs/msg/Image" in r
               and r.endswith("<- left") for r in rows)
    assert any("/stereo/right/image_raw" in r and r.endswith("<- right") for r in rows)
    assert any("/ground_truth/pose" in r and "12 msgs" in r and "geometry_msgs/msg/PoseStamped"
               in r and r.endswith("<- ground truth") for r in rows)
    assert ("picked      left /stereo/left/image_raw, right /stereo/right/image_raw, ground truth "
            "/ground_truth/pose") in text
    info = json.loads((tmp_path / "i.json").read_text())
    assert info["frames"] == 6 and info["gt_poses"] == 12
    assert info["left_topic"] == "/stereo/left/image_raw"
    assert info["gt_topic"] == "/ground_truth/pose"
    assert {t["topic"]: t["messages"] for t in info["topics"]} == {
        "/ground_truth/pose": 12, "/stereo/left/camera_info": 6, "/stereo/left/image_raw": 6,
        "/stereo/right/camera_info": 6, "/stereo/right/image_raw": 6}


def test_info_of_bag_without_stereo_pair_lists_topics_before_the_error(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A bag of poses only: its topics are printed, then the one error line, exit 2."""
    from vslam.io.bag_poses import write_bag_trajectory
    from vslam.trajectory import Trajectory

    n = 7
    write_bag_trajectory(Trajectory(np.arange(n) * 0.1, np.zeros((n, 3)),
                                    np.tile([0, 0, 0, 1.0], (n, 1))), tmp_path / "p.bag", "/odom")
    code = main(["info", f"bag:{tmp_path / 'p.bag'}"])
    cap = capsys.readouterr()
    assert code == 2
    assert cap.out.split() == ["topics", "/odom", "7", "msgs", "geometry_msgs/msg/PoseStamped"]
    assert cap.err.strip().startswith("vslam: error: ") and "left=TOPIC" in cap.err


def test_closed_stdout_exits_quietly() -> None:
    """``vslam info … | head``: the reader goes away; no traceback, no message, exit 141
    (128 + SIGPIPE, what a shell reports for a Unix tool killed by the broken pipe)."""
    import subprocess
    import sys

    proc = subprocess.Popen([sys.executable, "-m", "vslam.cli", "info", "synthetic:straight"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 141
    assert err == ""


def test_info_shows_the_true_and_the_given_calibration(tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]
                                                       ) -> None:
    # Issue 14: SLAM is handed a calibration with Kalibr-sized errors; info shows both.
    out = tmp_path / "i.json"
    uri = "synthetic:straight?duration=1&calib_baseline_scale=1.004&calib_fx_scale=0.998"
    assert main(["info", uri, "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "calibration true" in text and "calibration given" in text
    doc = json.loads(out.read_text())
    t, g = doc["true_camera"], doc["given_camera"]
    assert g["baseline"] == pytest.approx(1.004 * t["baseline"], rel=1e-12)
    assert g["fx"] == pytest.approx(0.998 * t["fx"], rel=1e-12)
    assert main(["info", "synthetic:straight?duration=1", "--json", str(out)]) == 0
    assert "calibration true" not in capsys.readouterr().out
    assert "true_camera" not in json.loads(out.read_text())


def test_info_of_bag_shows_the_ins_topics_it_scores_against(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A bag with a NavSatFix + Imu INS: both topics are marked, the picked line names them,
    and the INS line counts the fixes written (5, 50 ms apart → 0.2 s); ``ins=none`` says
    there is none; a bag without INS says so too (JSON: ``ins_topic`` null)."""
    from tests.support.bag_ins import write_ins_bag

    bag = write_ins_bag(tmp_path / "ins_bag", frames=5)
    assert main(["info", f"bag:{bag}", "--json", str(tmp_path / "i.json")]) == 0
    rows = capsys.readouterr().out.splitlines()
    assert any("/ins/fix" in r and " 5 msgs" in r and "NavSatFix" in r
               and r.endswith("<- INS position") for r in rows)
    assert any("/ins/imu" in r and r.endswith("<- INS orientation") for r in rows)
    assert any(r.startswith("picked") and r.endswith("INS /ins/fix + /ins/imu") for r in rows)
    (ins_row,) = [r for r in rows if r.startswith("ins ")]
    assert "5 fixes over 0.200 s (start 1.000000 s) from /ins/fix + /ins/imu" in ins_row
    info = json.loads((tmp_path / "i.json").read_text())
    assert (info["ins_topic"], info["ins_orientation_topic"]) == ("/ins/fix", "/ins/imu")
    assert info["ins_poses"] == 5
    assert info["ins_duration"] == pytest.approx(0.2, abs=1e-9)
    assert info["ins_start"] == pytest.approx(1.0, abs=1e-9)

    assert main(["info", f"bag:{bag}?ins=none", "--json", str(tmp_path / "n.json")]) == 0
    rows = capsys.readouterr().out.splitlines()
    assert not any("<- INS" in r for r in rows)
    assert any(r.startswith("ins         none") for r in rows)
    assert any(r.startswith("picked") and "INS none" in r for r in rows)
    assert json.loads((tmp_path / "n.json").read_text())["ins_topic"] is None

    plain = write_ins_bag(tmp_path / "plain_bag", fixes=(), imus=(), frames=3)
    assert main(["info", f"bag:{plain}", "--json", str(tmp_path / "p.json")]) == 0
    assert any(r.startswith("ins         none") for r in capsys.readouterr().out.splitlines())
    got = json.loads((tmp_path / "p.json").read_text())
    assert got["ins_topic"] is None and got["ins_poses"] == 0
