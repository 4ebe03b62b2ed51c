"""Adversarial review of the stereo sequence readers (EuRoC, KITTI, bags, URIs, ``vslam info``).

Each test of the "bugs" section was a bug found in review (committed as strict xfail, the
marker removed with its fix): an input read silently wrong, or a traceback instead of one error
line. The tests of the first section pin behaviour no other test covered
(T_BS of both cameras, KITTI's real calib.txt, stamp pairing of unequal lists, size checks,
colour conversion). Truth is hand-computed geometry, OpenCV's own conversion, or the values
the tiny generated datasets were written with.
"""

from __future__ import annotations

import logging
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from vslam.camera import StereoCamera
from vslam.cli.main import main
from vslam.errors import CalibrationError, SequenceError, VslamError
from vslam.io.bag_stereo import choose_stereo_topics
from vslam.io.calibration import rectify
from vslam.io.camera_info import from_camera_info
from vslam.io.sequences import describe_sequence, open_sequence
from vslam.io.writers import BagStereoWriter

W, H = 80, 60
CAM = StereoCamera(200.0, 200.0, 40.0, 30.0, 0.25, W, H)
RNG = np.random.default_rng(5)


def _img(i: int) -> np.ndarray:
    """A distinct noise image per index (so a frame's content names the file it came from)."""
    return np.random.default_rng(100 + i).integers(0, 256, (H, W), dtype=np.uint8)


# ---------------------------------------------------------------------------- EuRoC helpers


def _euroc(root: Path, stamps0: list[int], stamps1: list[int], tbs0: np.ndarray,
           tbs1: np.ndarray, size: tuple[int, int] = (W, H)) -> dict[int, np.ndarray]:
    """An undistorted EuRoC folder; image content is ``_img(stamp index in the union)``.
    Returns stamp → image, so a test can tell which file a frame came from."""
    union = sorted(set(stamps0) | set(stamps1))
    content = {ns: _img(k) for k, ns in enumerate(union)}
    for cam, stamps, tbs in (("cam0", stamps0, tbs0), ("cam1", stamps1, tbs1)):
        d = root / "mav0" / cam / "data"
        d.mkdir(parents=True)
        doc = {"sensor_type": "camera", "rate_hz": 20, "resolution": list(size),
               "camera_model": "pinhole", "intrinsics": [CAM.fx, CAM.fy, CAM.cx, CAM.cy],
               "distortion_model": "radial-tangential", "distortion_coefficients": [0.0] * 4,
               "T_BS": {"cols": 4, "rows": 4, "data": [float(v) for v in tbs.ravel()]}}
        (root / "mav0" / cam / "sensor.yaml").write_text("%YAML:1.0\n" + yaml.safe_dump(doc))
        lines = ["#timestamp [ns],filename"]
        for ns in stamps:
            cv2.imwrite(str(d / f"{ns}.png"), content[ns])
            lines.append(f"{ns},{ns}.png")
        (root / "mav0" / cam / "data.csv").write_text("\n".join(lines) + "\n")
    return content


def _shifted(tbs0: np.ndarray, dx: float) -> np.ndarray:
    """T_BS of a camera ``dx`` m along cam0's own x axis (a rectified rig of baseline dx)."""
    step = np.eye(4)
    step[0, 3] = dx
    return tbs0 @ step


MS = 1_000_000
T0 = 1_000_000_000


# ---------------------------------------------------------------------------- KITTI helpers


def _kitti(root: Path, n: int, p0: list[float], p1: list[float], extra: str = "",
           times: int | None = None) -> Path:
    """``root/sequences/07`` with ``n`` image pairs, calib P0/P1 (+ extra lines), times.txt of
    ``times`` (default n) lines at 10 Hz."""
    seq = root / "sequences" / "07"
    for cam in ("image_0", "image_1"):
        (seq / cam).mkdir(parents=True)
        for i in range(n):
            cv2.imwrite(str(seq / cam / f"{i:06d}.png"), _img(i))
    (seq / "calib.txt").write_text("P0: " + " ".join(map(str, p0)) + "\nP1: "
                                   + " ".join(map(str, p1)) + "\n" + extra)
    count = n if times is None else times
    (seq / "times.txt").write_text("".join(f"{0.1 * i:.6f}\n" for i in range(count)))
    return seq


P0 = [200.0, 0, 40.0, 0, 0, 200.0, 30.0, 0, 0, 0, 1, 0]
P1 = [200.0, 0, 40.0, -50.0, 0, 200.0, 30.0, 0, 0, 0, 1, 0]  # b = 50 / 200 = 0.25 m


# ---------------------------------------------------------------------------- bag helpers


def _info(bag: BagStereoWriter, topic: str, ns: int, k: np.ndarray, d: np.ndarray,
          p: np.ndarray) -> None:
    """A CameraInfo with raw K, D, R = I and projection P (ROS semantics)."""
    t = bag.typestore.types
    roi = t["sensor_msgs/msg/RegionOfInterest"](0, 0, 0, 0, False)
    msg = t["sensor_msgs/msg/CameraInfo"](bag.header(ns, "cam"), H, W, "plumb_bob",
                                          np.asarray(d, float), k.ravel(), np.eye(3).ravel(),
                                          p.ravel(), 0, 0, roi)
    bag.write(topic, "sensor_msgs/msg/CameraInfo", ns, msg)


def _pair_bag(path: Path, left: str, right: str, n: int = 3, info: bool = True) -> Path:
    """A ROS 1 bag with images on ``left``/``right`` and rectified CameraInfo beside them."""
    with BagStereoWriter(path, "rosbag1") as bag:
        for i in range(n):
            ns = T0 + i * 50 * MS
            bag.image(left, ns, _img(i))
            bag.image(right, ns, _img(i + 50))
            if info:
                bag.camera_info(left.rsplit("/", 1)[0] + "/camera_info", ns, CAM, right=False)
                bag.camera_info(right.rsplit("/", 1)[0] + "/camera_info", ns, CAM, right=True)
    return path


def _rect_yaml(path: Path, baseline: str = "Stereo.b: 0.25") -> Path:
    """ORB-SLAM3 v1.0 ``Rectified`` settings for the 80×60 test camera."""
    path.write_text("%YAML:1.0\nCamera.type: \"Rectified\"\nCamera1.fx: 200.0\n"
                    "Camera1.fy: 200.0\nCamera1.cx: 40.0\nCamera1.cy: 30.0\nCamera.width: 80\n"
                    f"Camera.height: 60\n{baseline}\n")
    return path


def _tf_static(bag: BagStereoWriter, ns: int, edges: list[tuple[str, str, tuple[float, ...]]]
               ) -> None:
    """/tf_static with pure-translation edges (parent, child, xyz)."""
    t = bag.typestore.types
    out = [t["geometry_msgs/msg/TransformStamped"](
        bag.header(ns, parent), child,
        t["geometry_msgs/msg/Transform"](t["geometry_msgs/msg/Vector3"](*xyz),
                                         t["geometry_msgs/msg/Quaternion"](0.0, 0.0, 0.0, 1.0)))
        for parent, child, xyz in edges]
    bag.write("/tf_static", "tf2_msgs/msg/TFMessage", ns, t["tf2_msgs/msg/TFMessage"](out))


def _ins_bag(path: Path, fix_frame: str, imu_cov0: float = 0.0,
             tf: list[tuple[str, str, tuple[float, ...]]] | None = None) -> Path:
    """A rosbag2 stereo pair (frame cam0) with an INS: NavSatFix stepping 1e-5° east from
    60° N 25° E and an identity-orientation Imu, both in ``fix_frame``."""
    with BagStereoWriter(path, "rosbag2") as bag:
        t = bag.typestore.types
        if tf:
            _tf_static(bag, T0, tf)
        for i in range(4):
            ns = T0 + i * 50 * MS
            bag.image("/cam0/image_raw", ns, _img(i), frame_id="cam0")
            bag.image("/cam1/image_raw", ns, _img(i), frame_id="cam1")
            bag.camera_info("/cam0/camera_info", ns, CAM, right=False, frame_id="cam0")
            bag.camera_info("/cam1/camera_info", ns, CAM, right=True, frame_id="cam1")
            fix = t["sensor_msgs/msg/NavSatFix"](
                bag.header(ns, fix_frame), t["sensor_msgs/msg/NavSatStatus"](2, 1), 60.0,
                25.0 + 1e-5 * i, 100.0, np.zeros(9), 0)
            bag.write("/ins/fix", "sensor_msgs/msg/NavSatFix", ns, fix)
            v0 = t["geometry_msgs/msg/Vector3"](0.0, 0.0, 0.0)
            cov = np.zeros(9)
            cov[0] = imu_cov0
            imu = t["sensor_msgs/msg/Imu"](
                bag.header(ns, fix_frame), t["geometry_msgs/msg/Quaternion"](0.0, 0.0, 0.0, 1.0),
                cov, v0, np.zeros(9), v0, np.zeros(9))
            bag.write("/ins/imu", "sensor_msgs/msg/Imu", ns, imu)
    return path


def _warnings(caplog: pytest.LogCaptureFixture, tmp_path: Path) -> str:
    """Warning text with the test's own folder cut out (its name holds the test's words)."""
    return "\n".join(r.getMessage().replace(str(tmp_path), "TMP") for r in caplog.records
                     if r.levelno >= logging.WARNING)


# ============================================================================ passing tests


def test_euroc_pairs_unequal_lists_by_stamp_not_index(tmp_path: Path) -> None:
    """cam1 has an extra first frame and 0.3 ms jitter: each left frame gets the right image of
    its own stamp (the file written for it), never the one at the same list index."""
    s0 = [T0 + i * 50 * MS for i in range(4)]
    s1 = [T0 - 25 * MS] + [s + 300_000 for s in s0]
    content = _euroc(tmp_path, s0, s1, np.eye(4), _shifted(np.eye(4), 0.25))
    seq = open_sequence(f"euroc:{tmp_path}")
    assert seq.rectification.identity  # undistorted, pure −x translation: no remap
    frames = list(seq)
    assert len(frames) == 4 and seq.unpaired_right == 1 and seq.skipped_frames == 0
    for f, ns0, ns1 in zip(frames, s0, s1[1:], strict=True):
        assert f.timestamp == pytest.approx(ns0 * 1e-9, abs=1e-9)
        assert np.array_equal(f.left, content[ns0]) and np.array_equal(f.right, content[ns1])


def test_euroc_rig_and_ground_truth_use_both_t_bs(tmp_path: Path) -> None:
    """With cam0 rotated and offset in the body, T_c1_c0 = T_BS1⁻¹·T_BS0 is a pure 0.25 m
    −x shift (rectification identity, baseline 0.25) and body GT moves by T_BS0:
    camera position = body position + R_wb·t_BS0 (hand-composed)."""
    tbs0 = np.eye(4)
    tbs0[:3, :3] = Rotation.from_euler("zyx", [90, 10, -5], degrees=True).as_matrix()
    tbs0[:3, 3] = [0.02, -0.06, 0.01]
    stamps = [T0 + i * 50 * MS for i in range(3)]
    _euroc(tmp_path, stamps, stamps, tbs0, _shifted(tbs0, 0.25))
    r_wb = Rotation.from_euler("z", [[0.0], [30.0], [60.0]], degrees=True)
    pos = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0]])
    q = r_wb.as_quat()  # xyzw
    gt_dir = tmp_path / "mav0" / "state_groundtruth_estimate0"
    gt_dir.mkdir()
    (gt_dir / "data.csv").write_text("#t,x,y,z,qw,qx,qy,qz\n" + "".join(
        f"{ns},{p[0]},{p[1]},{p[2]},{qq[3]},{qq[0]},{qq[1]},{qq[2]}\n"
        for ns, p, qq in zip(stamps, pos, q, strict=True)))
    seq = open_sequence(f"euroc:{tmp_path}")
    assert seq.rectification.identity and seq.camera.baseline == pytest.approx(0.25, abs=1e-12)
    gt = seq.ground_truth
    assert gt is not None
    np.testing.assert_allclose(gt.positions, pos + r_wb.apply(tbs0[:3, 3]), atol=1e-9)
    want_rot = r_wb * Rotation.from_matrix(tbs0[:3, :3])
    assert (gt.rotations.inv() * want_rot).magnitude().max() < 1e-9


def test_euroc_image_size_differing_from_sensor_yaml_is_skipped(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    """A cam1 image of another size than sensor.yaml's resolution drops that pair with a
    warning and a record naming the file; the other pairs pass."""
    stamps = [T0 + i * 50 * MS for i in range(3)]
    _euroc(tmp_path, stamps, stamps, np.eye(4), _shifted(np.eye(4), 0.25))
    odd = tmp_path / "mav0" / "cam1" / "data" / f"{stamps[1]}.png"
    cv2.imwrite(str(odd), np.zeros((H, W + 2), np.uint8))
    seq = open_sequence(f"euroc:{tmp_path}")
    with caplog.at_level(logging.WARNING):
        idx = [f.index for f in seq]
    assert idx == [0, 2]
    assert [Path(r.file).name for r in seq.skipped] == [odd.name]
    assert f"{W + 2}x{H}, expected {W}x{H}" in seq.skipped[0].reason
    assert odd.name in _warnings(caplog, tmp_path)


def test_kitti_real_calib_uses_p0_p1_not_p2_p3(tmp_path: Path) -> None:
    """KITTI 00's full calib.txt (P0..P3, Tr): the gray pair's camera comes from P0/P1 and its
    baseline is ORB-SLAM2's KITTI00-02.yaml Camera.bf / fx = 386.1448 / 718.856 m (P2/P3's
    (45.38 + 337.29) / 718.856 = 0.5323 m would be the colour pair's)."""
    p0 = [718.856, 0, 607.1928, 0, 0, 718.856, 185.2157, 0, 0, 0, 1, 0]
    p1 = [718.856, 0, 607.1928, -386.1448, 0, 718.856, 185.2157, 0, 0, 0, 1, 0]
    extra = ("P2: 718.856 0 607.1928 45.38225 0 718.856 185.2157 -0.1130887 0 0 1 0.003779761\n"
             "P3: 718.856 0 607.1928 -337.2877 0 718.856 185.2157 2.369057 0 0 1 0.004915215\n"
             "Tr: 4.2768e-04 -9.9997e-01 -8.0845e-03 -1.1985e-02 -7.2106e-03 8.0812e-03 "
             "-9.9994e-01 -5.4040e-02 9.9997e-01 4.8595e-04 -7.2069e-03 -2.9220e-01\n")
    _kitti(tmp_path, 2, p0, p1, extra)
    cam = open_sequence(f"kitti:{tmp_path}#07").camera
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == (718.856, 718.856, 607.1928, 185.2157)
    assert cam.baseline == pytest.approx(386.1448 / 718.856, rel=1e-12)
    assert cam.bf == pytest.approx(386.1448, rel=1e-12)


def test_kitti_left_right_size_mismatch_and_colour(tmp_path: Path) -> None:
    """A right image one column wider drops its pair (recorded); a BGR colour PNG is read as
    OpenCV's BGR→gray of it (not one channel)."""
    seq_dir = _kitti(tmp_path, 3, P0, P1)
    cv2.imwrite(str(seq_dir / "image_1" / "000001.png"), np.zeros((H, W + 1), np.uint8))
    colour = RNG.integers(0, 256, (H, W, 3), dtype=np.uint8)
    cv2.imwrite(str(seq_dir / "image_0" / "000002.png"), colour)
    seq = open_sequence(f"kitti:{tmp_path}#07")
    frames = list(seq)
    assert [f.index for f in frames] == [0, 2]
    assert seq.skip_reasons["wrong image size"] == 1
    assert Path(seq.skipped[0].file).as_posix().endswith("image_1/000001.png")
    assert np.array_equal(frames[1].left, cv2.cvtColor(colour, cv2.COLOR_BGR2GRAY))


def test_two_obvious_pairs_are_refused() -> None:
    """Raw and rectified left/right topics side by side are two pairs: refused, all listed."""
    topics = ["/stereo/left/image_raw", "/stereo/right/image_raw",
              "/stereo/left/image_rect", "/stereo/right/image_rect"]
    with pytest.raises(SequenceError, match=r"cannot choose the stereo pair.*image_rect"):
        choose_stereo_topics(topics, "b.bag")


def test_describe_counts_what_euroc_dropped(tmp_path: Path) -> None:
    """``vslam info``'s summary of a 5-frame 20 Hz EuRoC folder missing one right image:
    4 frames, 1 skipped, 20 Hz, baseline 0.25 m, 0.2 s."""
    s0 = [T0 + i * 50 * MS for i in range(5)]
    _euroc(tmp_path, s0, s0[:2] + s0[3:], np.eye(4), _shifted(np.eye(4), 0.25))
    info = describe_sequence(open_sequence(f"euroc:{tmp_path}"))
    assert (info.frames, info.skipped_frames) == (4, 1)
    assert info.rate_hz == pytest.approx(20.0) and info.baseline == pytest.approx(0.25)
    assert info.duration == pytest.approx(0.2, abs=1e-9) and info.gt_poses == 0
    assert "frames      4 (1 skipped)" in info.lines()


# ============================================================================ bugs (fixed)


@pytest.mark.parametrize("scheme", ["euroc", "bag"])
@pytest.mark.parametrize("tol", ["inf", "1e300"])
def test_huge_tolerance_is_one_error(tmp_path: Path, scheme: str, tol: str) -> None:
    """An infinite or overflowing pairing tolerance is one workbench error, not OverflowError."""
    if scheme == "euroc":
        stamps = [T0, T0 + 50 * MS]
        _euroc(tmp_path, stamps, stamps, np.eye(4), _shifted(np.eye(4), 0.25))
        uri = f"euroc:{tmp_path}?tol={tol}"
    else:
        uri = f"bag:{_pair_bag(tmp_path / 'a.bag', '/cam0/image_raw', '/cam1/image_raw')}?tol={tol}"
    with pytest.raises(VslamError, match="tol"):
        open_sequence(uri).close()


def test_cli_info_huge_tolerance_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                         ) -> None:
    """The CLI contract: one ``vslam: error:`` line naming the option, exit code 2."""
    stamps = [T0, T0 + 50 * MS]
    _euroc(tmp_path, stamps, stamps, np.eye(4), _shifted(np.eye(4), 0.25))
    assert main(["info", f"euroc:{tmp_path}?tol=inf"]) == 2
    assert "vslam: error:" in capsys.readouterr().err


def test_same_topic_for_left_and_right_is_refused(tmp_path: Path) -> None:
    """left=right=/cam0/image_raw with a rectified calib file opens today (4 'stereo' frames of
    identical images); it must be refused."""
    path = _pair_bag(tmp_path / "a.bag", "/cam0/image_raw", "/cam1/image_raw")
    cal = _rect_yaml(tmp_path / "rect.yaml")
    with pytest.raises(SequenceError, match="/cam0/image_raw"):
        open_sequence(f"bag:{path}?left=/cam0/image_raw&right=/cam0/image_raw&calib={cal}")


def test_one_camera_info_for_both_sides_is_refused(tmp_path: Path) -> None:
    """/stereo/image_left and /stereo/image_right both find /stereo/camera_info (here the right
    camera's, P[0,3] = −fx·b): the left images are calibrated with the right camera's K, D, R."""
    path = tmp_path / "s.bag"
    with BagStereoWriter(path, "rosbag1") as bag:
        for i in range(2):
            ns = T0 + i * 50 * MS
            bag.image("/stereo/image_left", ns, _img(i))
            bag.image("/stereo/image_right", ns, _img(i))
            bag.camera_info("/stereo/camera_info", ns, CAM, right=True)
    with pytest.raises(VslamError, match="camera_info"):
        open_sequence(f"bag:{path}")


def test_unnamed_two_topics_are_not_paired_silently(tmp_path: Path,
                                                    caplog: pytest.LogCaptureFixture) -> None:
    """/camera/color/image_raw + /camera/depth/image_raw is no obvious stereo pair: refuse, or
    at least warn naming the guess so the user can give left=/right=."""
    path = _pair_bag(tmp_path / "cd.bag", "/camera/color/image_raw",
                     "/camera/depth/image_raw", info=False)
    cal = _rect_yaml(tmp_path / "rect.yaml")
    with caplog.at_level(logging.WARNING):
        try:
            open_sequence(f"bag:{path}?calib={cal}").close()
        except SequenceError:
            return
    assert "/camera/depth/image_raw" in _warnings(caplog, tmp_path)


def test_kitti_p1_intrinsics_differing_from_p0(tmp_path: Path,
                                               caplog: pytest.LogCaptureFixture) -> None:
    """Truth: KITTI images are rectified with P0/P1, so a point X shows in the right image at
    P1·X. The camera model must put it there, or the reader must refuse or warn."""
    p1 = list(P1)
    p1[2] = 45.0  # right cx
    _kitti(tmp_path, 2, P0, p1)
    with caplog.at_level(logging.WARNING):
        try:
            cam = open_sequence(f"kitti:{tmp_path}#07").camera
        except CalibrationError:
            return
    if "P1" in _warnings(caplog, tmp_path):
        return
    x = np.array([0.3, -0.1, 4.0])
    truth = np.asarray(p1, float).reshape(3, 4) @ np.append(x, 1.0)
    assert cam.project(x[None])[0, 2] == pytest.approx(truth[0] / truth[2], abs=0.01)


def test_camera_info_p1_intrinsics_differing_from_p0() -> None:
    """Raw cameras identical (K, D = 0, R = I, right 0.25 m along +x); the right CameraInfo's P
    has cx' = 45 (ROS allows it: Z = −Tx / (d − (cx_l − cx_r))). Truth: the rectified right
    image, looked up at the model's projection of a point, must show the raw right pixel of it
    (K·(X − b·e_x)/Z, hand-computed)."""
    k = CAM.K
    p0 = np.hstack([k, np.zeros((3, 1))])
    p1 = p0.copy()
    p1[0, 2], p1[0, 3] = 45.0, -CAM.fx * 0.25
    msgs = [SimpleNamespace(width=W, height=H, distortion_model="plumb_bob", d=np.zeros(5),
                            k=k.ravel(), r=np.eye(3).ravel(), p=p.ravel()) for p in (p0, p1)]
    cam, rect = rectify(from_camera_info(*msgs))
    assert rect.maps_right is not None
    mx, my = cv2.convertMaps(*rect.maps_right, cv2.CV_32FC1)
    x = np.array([0.25, 0.05, 5.0])  # model: (u_left, v, u_right) = (50, 32, 40), integers
    u_model = cam.project(x[None])[0]
    assert np.array_equal(u_model, np.rint(u_model))
    raw = k @ (x - [0.25, 0.0, 0.0])  # raw right pixel (40, 32); today the map gives (35, 32)
    ui, vi = int(u_model[2]), int(u_model[1])
    looked = np.array([mx[vi, ui], my[vi, ui]])
    assert np.abs(looked - raw[:2] / raw[2]).max() < 0.1


def test_image_rect_topics_are_not_rectified_twice(tmp_path: Path,
                                                   caplog: pytest.LogCaptureFixture) -> None:
    """stereo_image_proc's /stereo/left/image_rect is already rectified, while its CameraInfo
    (/stereo/left/camera_info) still holds the raw D. Reading it must not remap again (ROS
    uses P alone for rectified images), or must at least warn."""
    path = tmp_path / "r.bag"
    d = np.array([-0.1, 0.01, 0.0, 0.0, 0.0])
    with BagStereoWriter(path, "rosbag1") as bag:
        for i in range(2):
            ns = T0 + i * 50 * MS
            for side in ("left", "right"):
                bag.image(f"/stereo/{side}/image_rect", ns, _img(i))
                p = np.hstack([CAM.K, np.zeros((3, 1))])
                p[0, 3] = -CAM.bf if side == "right" else 0.0
                _info(bag, f"/stereo/{side}/camera_info", ns, CAM.K, d, p)
    with caplog.at_level(logging.WARNING):
        seq = open_sequence(f"bag:{path}")
    assert seq.left_topic == "/stereo/left/image_rect"
    assert seq.rectification.identity or "rect" in _warnings(caplog, tmp_path)


def test_image_rect_with_own_right_cx_and_mixed_topics(tmp_path: Path) -> None:
    """Rectified topics whose right P has cx' = 45 (left 40): the right image (in P1's K) is
    remapped into P0's, i.e. output pixel (u, v) reads rectified-right pixel (u + 5, v); the
    left passes unchanged. A rectified left beside a raw right is refused naming both."""
    d = np.array([-0.1, 0.01, 0.0, 0.0, 0.0])
    for name, right_topic in (("r.bag", "/stereo/right/image_rect"),
                              ("m.bag", "/stereo/right/image_raw")):
        with BagStereoWriter(tmp_path / name, "rosbag1") as bag:
            for i in range(2):
                ns = T0 + i * 50 * MS
                for side, topic in (("left", "/stereo/left/image_rect"), ("right", right_topic)):
                    bag.image(topic, ns, _img(i))
                    p = np.hstack([CAM.K, np.zeros((3, 1))])
                    if side == "right":
                        p[0, 2], p[0, 3] = 45.0, -CAM.bf
                    _info(bag, f"/stereo/{side}/camera_info", ns, CAM.K, d, p)
    seq = open_sequence(f"bag:{tmp_path / 'r.bag'}")
    assert seq.camera.cx == 40.0 and seq.camera.baseline == pytest.approx(0.25, abs=1e-12)
    maps = seq.rectification.maps_right
    assert maps is not None and seq.rectification.maps_left is not None
    mx, my = cv2.convertMaps(*maps, cv2.CV_32FC1)
    lx, ly = cv2.convertMaps(*seq.rectification.maps_left, cv2.CV_32FC1)
    uu, vv = np.meshgrid(np.arange(W, dtype=np.float32), np.arange(H, dtype=np.float32))
    assert np.abs(mx - (uu + 5)).max() < 0.05 and np.abs(my - vv).max() < 0.05
    assert np.abs(lx - uu).max() < 0.05 and np.abs(ly - vv).max() < 0.05
    seq.close()
    with pytest.raises(SequenceError, match=r"image_rect.*image_raw.*both"):
        open_sequence(f"bag:{tmp_path / 'm.bag'}")


def test_kitti_times_shorter_than_images(tmp_path: Path,
                                         caplog: pytest.LogCaptureFixture) -> None:
    """6 image pairs, 3 stamps: reading 3 frames is a silent truncation; refuse or warn."""
    _kitti(tmp_path, 6, P0, P1, times=3)
    with caplog.at_level(logging.WARNING):
        try:
            seq = open_sequence(f"kitti:{tmp_path}#07")
        except VslamError:
            return
    assert len(seq) == 3
    assert "times.txt" in _warnings(caplog, tmp_path)
    assert "image_0/ holds 3 and image_1/ 3 more images" in _warnings(caplog, tmp_path)
    assert seq.skipped_frames == 3 and [r.index for r in seq.skipped] == [3, 4, 5]


def test_ins_lever_arm_through_a_common_parent(tmp_path: Path) -> None:
    """/tf_static base_link→gps (0, 0, 1) and base_link→cam0 (1, 0, 0), identity orientation:
    T_gps_cam0 = T_base_gps⁻¹·T_base_cam0 = (1, 0, −1), so the INS camera track starts at
    (1, 0, −1) in ENU (origin: the first fix) and steps east like the fixes."""
    path = _ins_bag(tmp_path / "b", "gps", tf=[("base_link", "gps", (0.0, 0.0, 1.0)),
                                                ("base_link", "cam0", (1.0, 0.0, 0.0))])
    with open_sequence(f"bag:{path}") as b:
        assert b.ins is not None
        np.testing.assert_allclose(b.ins.positions[0], [1.0, 0.0, -1.0], atol=1e-6)


def test_static_transform_through_a_common_parent_with_rotations(tmp_path: Path) -> None:
    """Rotated REP-105 siblings (base_link→gps, base_link→cam0) and a frame below the camera:
    the pose of child in parent is T_base_parent⁻¹·T_base_child (scipy-composed), either way
    round, and frames of two separate trees have none."""
    from vslam.io.bag_ins import static_transform
    from vslam.io.bag_poses import open_reader

    def pose(euler: list[float], xyz: list[float]) -> np.ndarray:
        m = np.eye(4)
        m[:3, :3] = Rotation.from_euler("zyx", euler, degrees=True).as_matrix()
        m[:3, 3] = xyz
        return m

    t_gps = pose([30, 5, -10], [0.1, 0.2, 1.5])
    t_cam = pose([-80, 2, 95], [1.2, -0.3, 0.4])
    t_lens = pose([0, 0, 45], [0.0, 0.05, 0.0])
    edges = [("base_link", "gps", t_gps), ("base_link", "cam0", t_cam), ("cam0", "lens", t_lens),
             ("map", "other", np.eye(4))]
    path = tmp_path / "tf"
    with BagStereoWriter(path, "rosbag2") as bag:
        t = bag.typestore.types
        out = []
        for parent, child, m in edges:
            q = Rotation.from_matrix(m[:3, :3]).as_quat()
            out.append(t["geometry_msgs/msg/TransformStamped"](
                bag.header(T0, parent), child, t["geometry_msgs/msg/Transform"](
                    t["geometry_msgs/msg/Vector3"](*m[:3, 3]),
                    t["geometry_msgs/msg/Quaternion"](*q))))
        bag.write("/tf_static", "tf2_msgs/msg/TFMessage", T0, t["tf2_msgs/msg/TFMessage"](out))
    reader = open_reader(path)
    try:
        want = np.linalg.inv(t_gps) @ t_cam @ t_lens
        np.testing.assert_allclose(static_transform(reader, "gps", "lens"), want, atol=1e-9)
        np.testing.assert_allclose(static_transform(reader, "lens", "/gps"),
                                   np.linalg.inv(want), atol=1e-9)
        np.testing.assert_allclose(static_transform(reader, "base_link", "lens"), t_cam @ t_lens,
                                   atol=1e-9)
        assert static_transform(reader, "gps", "other") is None
        assert static_transform(reader, "gps", "nowhere") is None
    finally:
        reader.close()


def test_imu_without_orientation_is_not_the_ins_orientation(tmp_path: Path) -> None:
    """sensor_msgs/Imu: 'if you are interpreting this message, please check for a value of -1
    in the first element of each covariance matrix, and disregard the associated estimate'."""
    path = _ins_bag(tmp_path / "b", "cam0", imu_cov0=-1.0)
    try:
        seq = open_sequence(f"bag:{path}")
    except VslamError:
        return
    with seq:
        assert seq.ins is None


def test_imu_without_orientation_named_for_the_ins_is_refused(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    """Auto-picked: not used, warned naming the Imu. Named as the INS fix (its only Imu has
    no orientation): refused; named as ins_orientation: refused naming the covariance."""
    path = _ins_bag(tmp_path / "b", "cam0", imu_cov0=-1.0)
    with caplog.at_level(logging.WARNING), open_sequence(f"bag:{path}") as b:
        assert b.ins is None
    assert "/ins/imu carries no orientation" in _warnings(caplog, tmp_path)
    with pytest.raises(SequenceError, match="needs an orientation"):
        open_sequence(f"bag:{path}?ins=/ins/fix")
    with pytest.raises(VslamError, match=r"/ins/imu: no Imu message has an orientation"):
        open_sequence(f"bag:{path}?ins_orientation=/ins/imu")


def test_sixteen_bit_images_with_twelve_bit_data(tmp_path: Path,
                                                 caplog: pytest.LogCaptureFixture) -> None:
    """A 16-bit PNG with values 0..4095 (a 12-bit sensor) keeps its contrast or is warned."""
    seq_dir = _kitti(tmp_path, 2, P0, P1)
    for cam in ("image_0", "image_1"):
        for i in range(2):
            img16 = RNG.integers(0, 4096, (H, W)).astype(np.uint16)
            cv2.imwrite(str(seq_dir / cam / f"{i:06d}.png"), img16)
    with caplog.at_level(logging.WARNING):
        frame = next(iter(open_sequence(f"kitti:{tmp_path}#07")))
    assert frame.left.max() >= 128 or "bit" in _warnings(caplog, tmp_path)


def test_sixteen_bit_bag_images_warned_once_per_topic(tmp_path: Path,
                                                      caplog: pytest.LogCaptureFixture) -> None:
    """mono16 with 12-bit data: the fixed 1/256 scale is kept (value >> 8, same for every
    frame) and warned once per topic; full-range 16-bit data are not warned."""
    for name, top in (("low.bag", 4096), ("full.bag", 65536)):
        with BagStereoWriter(tmp_path / name, "rosbag1") as bag:
            for i in range(3):
                ns = T0 + i * 50 * MS
                for side in ("left", "right"):
                    img = np.random.default_rng(i).integers(0, top, (H, W)).astype(np.uint16)
                    bag.image(f"/stereo/{side}/image_raw", ns, img, encoding="mono16")
                    bag.camera_info(f"/stereo/{side}/camera_info", ns, CAM, right=side == "right")
    with caplog.at_level(logging.WARNING):
        frames = list(open_sequence(f"bag:{tmp_path / 'low.bag'}"))
    assert len(frames) == 3 and all(f.left.max() <= 15 for f in frames)
    warned = [r for r in caplog.records if "16-bit images" in r.getMessage()]
    assert len(warned) == 2 and "/stereo/left/image_raw" in warned[0].getMessage()
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        frames = list(open_sequence(f"bag:{tmp_path / 'full.bag'}"))
    assert len(frames) == 3 and not any("16-bit" in r.getMessage() for r in caplog.records)


@pytest.mark.parametrize("line", ["Stereo.b: 110.0", "Stereo.b: 0.00025"])
def test_implausible_baseline_is_warned(tmp_path: Path, caplog: pytest.LogCaptureFixture,
                                        line: str) -> None:
    """A 110 m or 0.25 mm stereo baseline is a units mistake; say so (warn or refuse)."""
    path = _pair_bag(tmp_path / "a.bag", "/cam0/image_raw", "/cam1/image_raw", info=False)
    cal = _rect_yaml(tmp_path / "rect.yaml", line)
    with caplog.at_level(logging.WARNING):
        try:
            open_sequence(f"bag:{path}?calib={cal}").close()
        except CalibrationError:
            return
    assert "baseline" in _warnings(caplog, tmp_path)


@pytest.mark.parametrize("alpha", ["5", "nan", "-3"])
def test_euroc_alpha_outside_unit_interval(tmp_path: Path, alpha: str) -> None:
    """The documented range of alpha is 0 (valid pixels only) .. 1 (all source pixels)."""
    rot = np.eye(4)
    rot[:3, :3] = Rotation.from_euler("y", 2.0, degrees=True).as_matrix()
    stamps = [T0, T0 + 50 * MS]
    _euroc(tmp_path, stamps, stamps, np.eye(4), _shifted(rot, 0.25))
    with pytest.raises(VslamError, match="alpha"):
        open_sequence(f"euroc:{tmp_path}?alpha={alpha}")


def test_query_key_given_twice(tmp_path: Path) -> None:
    """``?tol=0.001&tol=0.5``: which one was meant? Refuse naming the key."""
    stamps = [T0, T0 + 50 * MS]
    _euroc(tmp_path, stamps, stamps, np.eye(4), _shifted(np.eye(4), 0.25))
    with pytest.raises(SequenceError, match="tol"):
        open_sequence(f"euroc:{tmp_path}?tol=0.001&tol=0.5")


@pytest.mark.parametrize("index", [7, 11], ids=["vertical", "depth"])
def test_kitti_p1_vertical_or_depth_offset_is_refused(tmp_path: Path, index: int) -> None:
    """P1[1,3] (vertical) or P1[2,3] (depth) offsets are not a horizontal rectified pair: the
    model would put every right pixel on the left's row; refused naming calib.txt and P1."""
    p1 = list(P1)
    p1[index] = 3.0
    _kitti(tmp_path, 2, P0, p1)
    with pytest.raises(CalibrationError, match=r"calib\.txt: P1\[1,3\], P1\[2,3\]"):
        open_sequence(f"kitti:{tmp_path}#07")
