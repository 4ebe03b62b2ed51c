"""Bag stereo replay: encodings, pairing, topic defaults, calibration sources, faults, real bags."""

from __future__ import annotations

import logging
from pathlib import Path

import cv2
import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from vslam.camera import StereoCamera
from vslam.errors import SequenceError, VslamError
from vslam.io.bag_stereo import BagStereoSequence, choose_stereo_topics, read_ground_truth
from vslam.io.sequences import open_sequence
from vslam.io.writers import BagStereoWriter

CAM = StereoCamera(200.0, 200.0, 40.0, 30.0, 0.25, 80, 60)
RNG = np.random.default_rng(11)
IMG = RNG.integers(0, 256, (60, 80), dtype=np.uint8)


def _bag(path: Path, version: str = "rosbag1", n: int = 4, left: str = "/cam0/image_raw",
         right: str = "/cam1/image_raw", info: bool = True, right_jitter_ns: int = 0,
         encoding: str = "mono8", skip_right: tuple[int, ...] = ()) -> Path:
    with BagStereoWriter(path, version) as bag:  # type: ignore[arg-type]
        for i in range(n):
            ns = 1_000_000_000 + i * 50_000_000
            img = np.roll(IMG, i, axis=1)
            data = img if encoding == "mono8" else np.dstack([img] * 3)
            bag.image(left, ns, data, encoding=encoding)
            if i not in skip_right:
                bag.image(right, ns + right_jitter_ns, data, encoding=encoding)
            if info:
                base_l, base_r = left.rsplit("/", 1)[0], right.rsplit("/", 1)[0]
                bag.camera_info(f"{base_l}/camera_info", ns, CAM, right=False)
                bag.camera_info(f"{base_r}/camera_info", ns, CAM, right=True)
    return path


def test_color_and_mono16_encodings(tmp_path: Path) -> None:
    """bgr8/rgb8 become the same gray as cv2's conversion; mono16 keeps the high byte."""
    color = RNG.integers(0, 256, (60, 80, 3), dtype=np.uint8)
    hi = RNG.integers(0, 256, (60, 80)).astype(np.uint16)
    mono16 = (hi << 8) | 0x5A
    path = tmp_path / "enc.bag"
    with BagStereoWriter(path, "rosbag1") as bag:
        for i in range(2):
            ns = 10**9 + i * 10**8
            bag.image("/a/left", ns, color, encoding="bgr8")
            bag.image("/a/right", ns, color[:, :, ::-1], encoding="rgb8")
            bag.image("/b/left", ns, mono16, encoding="mono16")
            bag.image("/b/right", ns, mono16, encoding="16UC1")
    cal = tmp_path / "rect.yaml"
    cal.write_text("%YAML:1.0\nCamera.type: \"Rectified\"\nCamera1.fx: 200.0\nCamera1.fy: 200.0\n"
                   "Camera1.cx: 40.0\nCamera1.cy: 30.0\nCamera.width: 80\nCamera.height: 60\n"
                   "Stereo.b: 0.25\n")
    seq = open_sequence(f"bag:{path}?left=/a/left&right=/a/right&calib={cal}")
    frame = next(iter(seq))
    want = cv2.cvtColor(color, cv2.COLOR_BGR2GRAY)
    assert np.array_equal(frame.left, want) and np.array_equal(frame.right, want)
    assert seq.camera == StereoCamera(200, 200, 40, 30, 0.25, 80, 60)
    seq16 = open_sequence(f"bag:{path}?left=/b/left&right=/b/right&calib={cal}")
    f16 = next(iter(seq16))
    assert np.array_equal(f16.left, hi.astype(np.uint8)) and np.array_equal(f16.right, f16.left)


@pytest.mark.parametrize("pattern", ["rggb", "bggr", "gbrg", "grbg"])
def test_bayer_pattern_mapping(tmp_path: Path, pattern: str) -> None:
    """A pure-red scene mosaiced as bayer_<pattern>8 decodes to red's luma (0.299·R), not blue's."""
    mosaic = np.zeros((60, 80), np.uint8)
    r_pos = {"rggb": (0, 0), "bggr": (1, 1), "gbrg": (1, 0), "grbg": (0, 1)}[pattern]
    mosaic[r_pos[0]::2, r_pos[1]::2] = 200
    path = tmp_path / f"{pattern}.bag"
    with BagStereoWriter(path, "rosbag1") as bag:
        bag.image("/l/image", 10**9, mosaic, encoding=f"bayer_{pattern}8")
        bag.image("/r/image", 10**9, mosaic, encoding=f"bayer_{pattern}8")
        bag.camera_info("/l/camera_info", 10**9, CAM, right=False)
        bag.camera_info("/r/camera_info", 10**9, CAM, right=True)
    frame = next(iter(open_sequence(f"bag:{path}?left=/l/image&right=/r/image")))
    interior = frame.left[10:-10, 10:-10].astype(float)
    assert np.median(interior) == pytest.approx(0.299 * 200, abs=3)


def test_compressed_and_unknown_encoding(tmp_path: Path) -> None:
    """PNG CompressedImage decodes exactly; an unknown encoding names topic and encoding."""
    path = tmp_path / "c"
    with BagStereoWriter(path, "rosbag2") as bag:
        for i in range(3):
            ns = 10**9 + i * 10**8
            bag.compressed("/left/image/compressed", ns, IMG, "png")
            bag.compressed("/right/image/compressed", ns, IMG[:, ::-1].copy(), "png")
            bag.image("/x/left", ns, np.dstack([IMG, IMG]), encoding="yuv422")
            bag.image("/x/right", ns, np.dstack([IMG, IMG]), encoding="yuv422")
            for side in ("left", "right"):
                bag.camera_info(f"/{side}/image/camera_info", ns, CAM, right=side == "right")
                bag.camera_info(f"/x/camera_info_{side}", ns, CAM, right=side == "right")
    seq = open_sequence(f"bag:{path}?left=/left/image/compressed&right=/right/image/compressed")
    frames = list(seq)
    assert len(frames) == 3 and np.array_equal(frames[0].left, IMG)
    assert np.array_equal(frames[2].right, IMG[:, ::-1])
    with pytest.raises(SequenceError, match=r"#/x/left: unsupported image encoding 'yuv422'"):
        open_sequence(f"bag:{path}?left=/x/left&right=/x/right&left_info=/x/camera_info_left"
                      "&right_info=/x/camera_info_right")


def test_pairing_drops_and_counts_unpaired(tmp_path: Path,
                                          caplog: pytest.LogCaptureFixture) -> None:
    """Right frames 2 ms late pair at tol 5 ms, not at tol 1 ms; a missing right is counted."""
    path = _bag(tmp_path / "p.bag", n=6, right_jitter_ns=2_000_000, skip_right=(3,))
    with caplog.at_level(logging.WARNING):
        seq = open_sequence(f"bag:{path}")
    assert len(seq) == 5 and seq.skipped_frames == 1 and seq.unpaired_right == 0
    assert "1 left and 0 right" in caplog.text
    frames = list(seq)
    assert [f.index for f in frames] == [0, 1, 2, 3, 4]
    assert frames[3].timestamp == pytest.approx(1.2)  # frame 3 of the bag is the dropped one
    with pytest.raises(SequenceError, match=r"no left/right pair within 0\.001 s"):
        open_sequence(f"bag:{path}?tol=0.001")


def test_topic_defaults_and_errors(tmp_path: Path) -> None:
    """left/right topics are found when obvious; otherwise the error lists the image topics."""
    path = _bag(tmp_path / "s.bag", left="/stereo/left/image_rect",
                right="/stereo/right/image_rect")
    seq = BagStereoSequence(path)
    assert (seq.left_topic, seq.right_topic) == ("/stereo/left/image_rect",
                                                 "/stereo/right/image_rect")
    assert choose_stereo_topics(["/cam1/img", "/cam0/img", "/imu"], "x") == ("/cam0/img",
                                                                             "/cam1/img")
    assert choose_stereo_topics(
        ["/camera/infra2/image_rect_raw", "/camera/infra1/image_rect_raw",
         "/camera/color/image_raw"], "x") == ("/camera/infra1/image_rect_raw",
                                              "/camera/infra2/image_rect_raw")
    with pytest.raises(SequenceError, match=r"Image topics: /a, /b, /c"):
        choose_stereo_topics(["/c", "/a", "/b"], "bagname")
    with pytest.raises(SequenceError, match=r"no calibration for /cam0/image_raw.*calib=FILE"):
        open_sequence(f"bag:{_bag(tmp_path / 'n.bag', info=False)}")
    with pytest.raises(SequenceError, match="unknown option"):
        open_sequence(f"bag:{path}?lft=/x")


def test_non_monotonic_stamps_and_truncated_bag(tmp_path: Path) -> None:
    """Header stamps going backwards name bag and topic; a truncated bag is a clear error."""
    path = tmp_path / "back.bag"
    with BagStereoWriter(path, "rosbag1") as bag:
        for i, ns in enumerate([10**9, 10**9 + 2, 10**9 + 1]):  # header stamps go back
            bag.image("/cam0/image_raw", ns, IMG, receive_ns=10**9 + i)
            bag.image("/cam1/image_raw", 10**9 + i, IMG)
            bag.camera_info("/cam0/camera_info", ns, CAM, right=False)
            bag.camera_info("/cam1/camera_info", ns, CAM, right=True)
    with pytest.raises(SequenceError, match=r"back\.bag#/cam0/image_raw: header stamps not"):
        open_sequence(f"bag:{path}")
    good = _bag(tmp_path / "t.bag", n=8)
    data = good.read_bytes()
    cut = tmp_path / "cut.bag"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(SequenceError, match=r"cut\.bag: cannot .*truncated or corrupt"):
        seq = open_sequence(f"bag:{cut}")
        list(seq)


def test_kalibr_calibration_rectifies_raw_bag(tmp_path: Path) -> None:
    """A Kalibr camchain with distortion gives a remapped sequence and its topics."""
    path = _bag(tmp_path / "k.bag", info=False, left="/cam0/image_raw", right="/cam1/image_raw")
    chain = tmp_path / "camchain.yaml"
    chain.write_text(
        "cam0:\n  camera_model: pinhole\n  intrinsics: [200, 200, 40, 30]\n"
        "  distortion_model: radtan\n  distortion_coeffs: [-0.05, 0.01, 0, 0]\n"
        "  resolution: [80, 60]\n  rostopic: /cam0/image_raw\n"
        "cam1:\n  camera_model: pinhole\n  intrinsics: [201, 199, 41, 29]\n"
        "  distortion_model: radtan\n  distortion_coeffs: [-0.04, 0.01, 0, 0]\n"
        "  resolution: [80, 60]\n  rostopic: /cam1/image_raw\n"
        "  T_cn_cnm1: [[1, 0, 0, -0.25], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]\n"
    )
    seq = open_sequence(f"bag:{path}?calib={chain}")
    assert seq.camera.baseline == pytest.approx(0.25, rel=1e-9)
    assert not seq.rectification.identity
    frame = next(iter(seq))
    assert frame.left.shape == (60, 80) and not np.array_equal(frame.left, IMG)


def _direct_positions(path: Path, topic: str) -> np.ndarray:
    """Positions of a pose topic read straight with rosbags (independent of our readers)."""
    with AnyReader([path], default_typestore=get_typestore(Stores.LATEST)) as r:
        conns = [c for c in r.connections if c.topic == topic]
        out = []
        for c, _, raw in r.messages(connections=conns):
            m = r.deserialize(raw, c.msgtype)
            pose = m.pose.pose if hasattr(m.pose, "pose") else m.pose
            out.append([pose.position.x, pose.position.y, pose.position.z])
    return np.array(out)


@pytest.mark.shared
@pytest.mark.parametrize("name,topic", [("ROS_example.bag", "groundtruth"),
                                        ("ROS_example.bag", "S-PTAM"),
                                        ("nav2_turtlebot.mcap", "/odom"),
                                        ("nav2_turtlebot.mcap", "/amcl_pose")])
def test_real_bags_are_ground_truth_sources(shared_data: Path, name: str, topic: str) -> None:
    """The shared bags' pose topics read as ground truth with every message's position."""
    path = shared_data / "trajectories" / name
    gt = read_ground_truth(path, topic)
    want = _direct_positions(path, topic)
    assert len(gt) == len(want) > 10
    assert np.allclose(gt.positions, want, atol=1e-12)


@pytest.mark.shared
@pytest.mark.parametrize("name", ["tf_example.bag", "tf_example"])
def test_real_tf_bags_are_ground_truth_sources(shared_data: Path, name: str) -> None:
    """ROS 1 and ROS 2 TF bags give the same odom → base_link trajectory."""
    gt = read_ground_truth(shared_data / "trajectories" / name, "/tf:odom.base_link")
    assert len(gt) > 10
    ref = read_ground_truth(shared_data / "trajectories" / "tf_example.bag",
                            "/tf:odom.base_link")
    assert np.allclose(gt.positions, ref.positions)


@pytest.mark.shared
def test_real_bag_without_images_is_a_clear_error(shared_data: Path) -> None:
    """Opening a pose-only bag as a stereo sequence lists that there are no image topics."""
    with pytest.raises(SequenceError, match="Image topics: none"):
        open_sequence(f"bag:{shared_data / 'trajectories' / 'ROS_example.bag'}")
    with pytest.raises(VslamError, match="no topic"):
        read_ground_truth(shared_data / "trajectories" / "ROS_example.bag", "/nope")


def test_navsatfix_ground_truth_through_bag_uri(tmp_path: Path) -> None:
    """gt=/fix&gt_orientation=/imu gives INS ground truth in local ENU (east steps of ~0.557 m)."""
    bag_path = tmp_path / "ins"
    with BagStereoWriter(bag_path, "rosbag2") as bag:
        t = bag.typestore.types
        for i in range(4):
            ns = 1_000_000_000 + i * 50_000_000
            bag.image("/cam0/image_raw", ns, IMG)
            bag.image("/cam1/image_raw", ns, IMG)
            bag.camera_info("/cam0/camera_info", ns, CAM, right=False)
            bag.camera_info("/cam1/camera_info", ns, CAM, right=True)
            hdr = bag.header(ns, "gps")
            status = t["sensor_msgs/msg/NavSatStatus"](0, 1)
            fix = t["sensor_msgs/msg/NavSatFix"](hdr, status, 60.0, 24.0 + 1e-5 * i, 100.0,
                                                 np.zeros(9), 0)
            bag.write("/fix", "sensor_msgs/msg/NavSatFix", ns, fix)
            v0 = t["geometry_msgs/msg/Vector3"](0.0, 0.0, 0.0)
            imu = t["sensor_msgs/msg/Imu"](bag.header(ns, "imu"),
                                           t["geometry_msgs/msg/Quaternion"](0.0, 0.0, 0.0, 1.0),
                                           np.zeros(9), v0, np.zeros(9), v0, np.zeros(9))
            bag.write("/imu", "sensor_msgs/msg/Imu", ns, imu)
    seq = open_sequence(f"bag:{bag_path}?gt=/fix&gt_orientation=/imu")
    gt = seq.ground_truth
    assert gt is not None and len(gt) == 4 and len(seq) == 4
    east_step = 6378137.0 * np.cos(np.radians(60.0)) * np.radians(1e-5)  # spherical approx.
    assert np.diff(gt.positions[:, 0]) == pytest.approx(np.full(3, east_step), rel=5e-3)
    assert np.abs(gt.positions[:, 1:]).max() < 1e-3
