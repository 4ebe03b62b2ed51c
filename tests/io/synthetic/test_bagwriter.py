"""``vslam.io.synthetic.bagwriter``: the robot's bag of a synthetic sequence, read back with the
``rosbags`` library's own reader (not the workbench's bag reader).

Truth: the synthetic sequence itself (its rendered frames, exact ground truth, INS, the mount
and the given calibration), an independent WGS-84 geodetic → ECEF → ENU conversion written out
here, the ROS message conventions (receive time = header stamp, ``-1`` = covariance not
provided) and the kinematics of a straight drive (every wheel at v/r, angle v·t/r).
"""

from __future__ import annotations

import math
from collections import defaultdict
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vslam.errors import SequenceError
from vslam.io.synthetic import SyntheticSequence, open_synthetic
from vslam.io.synthetic.bagwriter import (
    ROBOT_TOPICS,
    SYNTH_ORIGIN,
    WHEEL_JOINTS,
    GeoOrigin,
    RobotBagOptions,
    enu_to_geodetic,
    write_robot_bag,
)

#: WGS-84 ellipsoid.
A_WGS84 = 6378137.0
F_WGS84 = 1.0 / 298.257223563
E2_WGS84 = F_WGS84 * (2.0 - F_WGS84)

#: 0.3 s of the straight path (7 frames at 20 Hz, INS at 40 Hz: 13 fixes), 64×48 px, a 0.3 %
#: long given baseline; the world: ground, sky and horizon only, coarse texels.
PARAMS = {"distance": "1", "duration": "0.3", "width": "64", "height": "48", "ins_rate": "40",
          "calib_baseline_scale": "1.003"}
TINY_WORLD = ("density: 0\nfar_structures: 0\nground_texel: 0.05\nmax_distance: 5.0\n"
              "backdrop_radius: 65.0\n")
WHEELS = RobotBagOptions(wheel_rate=25.0, wheel_radius=0.4)


def _geodetic_to_enu(lat_deg: float, lon_deg: float, h: float, origin: GeoOrigin
                     ) -> np.ndarray:
    """East/north/up metres of a WGS-84 point about ``origin`` (textbook formulas)."""
    def ecef(lat: float, lon: float, alt: float) -> np.ndarray:
        la, lo = math.radians(lat), math.radians(lon)
        n = A_WGS84 / math.sqrt(1.0 - E2_WGS84 * math.sin(la) ** 2)
        return np.array([(n + alt) * math.cos(la) * math.cos(lo),
                         (n + alt) * math.cos(la) * math.sin(lo),
                         (n * (1.0 - E2_WGS84) + alt) * math.sin(la)])

    d = ecef(lat_deg, lon_deg, h) - ecef(origin.latitude, origin.longitude, origin.altitude)
    la, lo = math.radians(origin.latitude), math.radians(origin.longitude)
    east = np.array([-math.sin(lo), math.cos(lo), 0.0])
    north = np.array([-math.sin(la) * math.cos(lo), -math.sin(la) * math.sin(lo), math.cos(la)])
    up = np.array([math.cos(la) * math.cos(lo), math.cos(la) * math.sin(lo), math.sin(la)])
    return np.array([d @ east, d @ north, d @ up])


def _read(path: Path) -> dict[str, list[tuple[int, str, Any]]]:
    """Every message of a bag as (receive time ns, msgtype, message) per topic, by rosbags."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    out: dict[str, list[tuple[int, str, Any]]] = defaultdict(list)
    with AnyReader([path], default_typestore=get_typestore(Stores.LATEST)) as reader:
        for conn, t, raw in reader.messages():
            out[conn.topic].append((int(t), conn.msgtype, reader.deserialize(raw, conn.msgtype)))
    return dict(out)


def _matrix(msg: Any, name: str) -> np.ndarray:
    """A CameraInfo matrix field: ``k``/``p`` in ROS 2, ``K``/``P`` in ROS 1."""
    return np.asarray(getattr(msg, name) if hasattr(msg, name) else getattr(msg, name.upper()))


def _stamp_ns(msg: Any) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


@pytest.fixture(scope="module")
def seq(tmp_path_factory: pytest.TempPathFactory) -> SyntheticSequence:
    """The tiny synthetic sequence every bag here is written from."""
    world = tmp_path_factory.mktemp("preset") / "tiny.yaml"
    world.write_text(TINY_WORLD)
    return open_synthetic("straight", {**PARAMS, "preset": str(world)})


@pytest.fixture(scope="module")
def ros1(seq: SyntheticSequence, tmp_path_factory: pytest.TempPathFactory
         ) -> tuple[Path, int, dict[str, list[tuple[int, str, Any]]]]:
    """A ROS 1 robot bag with raw images: (path, on_frame calls, its messages)."""
    calls = []
    path = write_robot_bag(seq, tmp_path_factory.mktemp("bag") / "robot.bag", WHEELS,
                           on_frame=lambda: calls.append(1))
    return path, len(calls), _read(path)


def _base(seq: SyntheticSequence) -> np.ndarray:
    """(N,4,4) robot base poses the INS reports: the left-camera INS back through the mount."""
    return seq.ins.matrices() @ np.linalg.inv(seq.mount.T_base_cleft())


def test_every_topic_with_its_type_and_count(seq: SyntheticSequence, ros1: Any) -> None:
    """Images, CameraInfo and ground truth once per frame; fix, Imu and /tf once per INS
    sample; wheels at their rate over the run (0.3 s · 25 Hz + 1); one /tf_static; on_frame
    once per pair; the written path is returned."""
    path, calls, msgs = ros1
    n, n_ins = len(seq), len(seq.ins)
    assert (n, n_ins) == (7, 13)
    want = {ROBOT_TOPICS["left"]: ("sensor_msgs/msg/Image", n),
            ROBOT_TOPICS["right"]: ("sensor_msgs/msg/Image", n),
            ROBOT_TOPICS["left_info"]: ("sensor_msgs/msg/CameraInfo", n),
            ROBOT_TOPICS["right_info"]: ("sensor_msgs/msg/CameraInfo", n),
            ROBOT_TOPICS["gt"]: ("geometry_msgs/msg/PoseStamped", n),
            ROBOT_TOPICS["fix"]: ("sensor_msgs/msg/NavSatFix", n_ins),
            ROBOT_TOPICS["imu"]: ("sensor_msgs/msg/Imu", n_ins),
            ROBOT_TOPICS["tf"]: ("tf2_msgs/msg/TFMessage", n_ins),
            ROBOT_TOPICS["wheels"]: ("sensor_msgs/msg/JointState", 8),
            ROBOT_TOPICS["tf_static"]: ("tf2_msgs/msg/TFMessage", 1)}
    got = {topic: (items[0][1], len(items)) for topic, items in msgs.items()}
    assert got == want
    assert path.is_file() and path.suffix == ".bag" and calls == n


def test_receive_times_are_the_header_stamps_at_the_sequence_times(seq: SyntheticSequence,
                                                                   ros1: Any) -> None:
    """Each message's bag time equals its header stamp; frames are stamped at the frame times
    and INS messages at the INS times (rounded to the nanosecond by hand here)."""
    _, _, msgs = ros1
    for topic, items in msgs.items():
        for t, _, m in items:
            stamps = [_stamp_ns(tr) for tr in m.transforms] if topic.startswith("/tf") else [
                _stamp_ns(m)]
            assert all(s == t for s in stamps), topic
    frame_ns = [round(float(t) * 1e9) for t in seq.timestamps()]
    ins_ns = [round(float(t) * 1e9) for t in seq.ins.timestamps]
    for key in ("left", "right", "left_info", "right_info", "gt"):
        assert [t for t, _, _ in msgs[ROBOT_TOPICS[key]]] == frame_ns, key
    for key in ("fix", "imu", "tf"):
        assert [t for t, _, _ in msgs[ROBOT_TOPICS[key]]] == ins_ns, key
    assert msgs[ROBOT_TOPICS["tf_static"]][0][0] == 0


def test_images_are_the_rendered_frames(seq: SyntheticSequence, ros1: Any) -> None:
    """Image messages carry the rendered left/right pixels as mono8 rows of width bytes, in
    frames cam0/cam1."""
    _, _, msgs = ros1
    for i in (0, 3, len(seq) - 1):
        frame = seq.frame(i)
        for key, img, fid in (("left", frame.left, "cam0"), ("right", frame.right, "cam1")):
            m = msgs[ROBOT_TOPICS[key]][i][2]
            assert (m.encoding, m.height, m.width, m.step) == ("mono8", 48, 64, 64)
            assert m.header.frame_id == fid
            np.testing.assert_array_equal(np.asarray(m.data).reshape(48, 64), img)


def test_camera_info_is_the_given_rectified_calibration(seq: SyntheticSequence,
                                                       ros1: Any) -> None:
    """CameraInfo holds what SLAM is told: K of the given camera, the right P with
    −fx·b of the given (0.3 % long) baseline, not the true rig's."""
    _, _, msgs = ros1
    cam, true = seq.camera, seq.true_camera
    assert cam.baseline == pytest.approx(1.003 * true.baseline, rel=1e-12)
    left = msgs[ROBOT_TOPICS["left_info"]][0][2]
    right = msgs[ROBOT_TOPICS["right_info"]][0][2]
    np.testing.assert_array_equal(_matrix(left, "k").reshape(3, 3), cam.K)
    p = _matrix(right, "p").reshape(3, 4)
    assert p[0, 3] == pytest.approx(-cam.fx * cam.baseline, rel=1e-12)
    assert _matrix(left, "p").reshape(3, 4)[0, 3] == 0.0
    assert (left.width, left.height, right.header.frame_id) == (64, 48, "cam1")


def test_fix_and_attitude_are_the_ins_base_pose(seq: SyntheticSequence, ros1: Any) -> None:
    """NavSatFix latitude/longitude/height, taken back to east-north-up about SYNTH_ORIGIN by
    the textbook WGS-84 formulas, are the INS base positions (to 1 µm); the Imu orientation is
    the base attitude; /tf map → base_link is the same pose."""
    _, _, msgs = ros1
    base = _base(seq)
    for k, (_, _, fix) in enumerate(msgs[ROBOT_TOPICS["fix"]]):
        enu = _geodetic_to_enu(fix.latitude, fix.longitude, fix.altitude, SYNTH_ORIGIN)
        np.testing.assert_allclose(enu, base[k, :3, 3], atol=1e-6)
        assert (fix.status.status, fix.header.frame_id) == (2, "base_link")
    for k, (_, _, imu) in enumerate(msgs[ROBOT_TOPICS["imu"]]):
        q = imu.orientation
        R = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
        np.testing.assert_allclose(R, base[k, :3, :3], atol=1e-12)
    for k, (_, _, tf) in enumerate(msgs[ROBOT_TOPICS["tf"]]):
        (edge,) = tf.transforms
        assert (edge.header.frame_id, edge.child_frame_id) == ("map", "base_link")
        tr, rot = edge.transform.translation, edge.transform.rotation
        np.testing.assert_allclose([tr.x, tr.y, tr.z], base[k, :3, 3], atol=1e-12)
        R = Rotation.from_quat([rot.x, rot.y, rot.z, rot.w]).as_matrix()
        np.testing.assert_allclose(R, base[k, :3, :3], atol=1e-12)


def test_imu_carries_orientation_only_with_the_quoted_accuracy(ros1: Any) -> None:
    """Orientation covariance is diag(0.10°, 0.10°, 0.09°)² in rad² (the INS datasheet
    figures); angular velocity and acceleration are marked "not provided" (element 0 = −1,
    the sensor_msgs/Imu convention) with zero vectors."""
    _, _, msgs = ros1
    imu = msgs[ROBOT_TOPICS["imu"]][0][2]
    want = np.diag(np.radians([0.10, 0.10, 0.09]) ** 2)
    np.testing.assert_allclose(np.asarray(imu.orientation_covariance).reshape(3, 3), want,
                               rtol=1e-12, atol=0)
    for cov in (imu.angular_velocity_covariance, imu.linear_acceleration_covariance):
        assert np.asarray(cov)[0] == -1.0 and not np.asarray(cov)[1:].any()
    for vec in (imu.angular_velocity, imu.linear_acceleration):
        assert (vec.x, vec.y, vec.z) == (0.0, 0.0, 0.0)


def test_tf_static_is_the_mount_and_the_given_baseline(seq: SyntheticSequence,
                                                      ros1: Any) -> None:
    """/tf_static: base_link → cam0 is the camera mount, cam0 → cam1 a pure +x shift by the
    given baseline."""
    _, _, msgs = ros1
    edges = {(e.header.frame_id, e.child_frame_id): e.transform
             for e in msgs[ROBOT_TOPICS["tf_static"]][0][2].transforms}
    assert set(edges) == {("base_link", "cam0"), ("cam0", "cam1")}
    mount = seq.mount.T_base_cleft()
    tr, rot = edges["base_link", "cam0"].translation, edges["base_link", "cam0"].rotation
    np.testing.assert_allclose([tr.x, tr.y, tr.z], mount[:3, 3], atol=1e-12)
    np.testing.assert_allclose(Rotation.from_quat([rot.x, rot.y, rot.z, rot.w]).as_matrix(),
                               mount[:3, :3], atol=1e-12)
    tr, rot = edges["cam0", "cam1"].translation, edges["cam0", "cam1"].rotation
    assert (tr.x, tr.y, tr.z) == (pytest.approx(seq.camera.baseline, rel=1e-12), 0.0, 0.0)
    assert abs(rot.w) == pytest.approx(1.0)


def test_ground_truth_is_the_exact_left_camera_trajectory(seq: SyntheticSequence,
                                                         ros1: Any) -> None:
    """PoseStamped /ground_truth holds the sequence's exact left-camera poses."""
    _, _, msgs = ros1
    gt = seq.ground_truth
    assert gt is not None
    pos = np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z]
                    for _, _, m in msgs[ROBOT_TOPICS["gt"]]])
    quat = np.array([[m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z,
                      m.pose.orientation.w] for _, _, m in msgs[ROBOT_TOPICS["gt"]]])
    np.testing.assert_array_equal(pos, gt.positions)
    np.testing.assert_allclose(np.abs(np.einsum("ij,ij->i", quat, gt.quaternions)), 1.0,
                               atol=1e-12)


def test_wheels_of_a_straight_drive_turn_at_v_over_r(seq: SyntheticSequence,
                                                    ros1: Any) -> None:
    """Driving straight at 0.3 m/s on 0.4 m wheels every joint turns at 0.75 rad/s and has
    turned 0.75·t rad at time t (the rectangle rule is exact for a constant speed); the joints
    are named left side first; no effort."""
    _, _, msgs = ros1
    items = msgs[ROBOT_TOPICS["wheels"]]
    t = np.array([ts for ts, _, _ in items]) * 1e-9
    np.testing.assert_allclose(t, np.arange(8) / 25.0, atol=1e-9)
    w = seq.config.speed / WHEELS.wheel_radius
    for (ts, _, m) in items:
        assert list(m.name) == list(WHEEL_JOINTS) and len(m.effort) == 0
        np.testing.assert_allclose(m.velocity, w, rtol=1e-6)
        np.testing.assert_allclose(m.position, w * ts * 1e-9, rtol=1e-6, atol=1e-12)


def test_ros2_mcap_with_png_images_reads_back_losslessly(seq: SyntheticSequence,
                                                         tmp_path: Path) -> None:
    """A ROS 2 MCAP bag with PNG CompressedImage topics (…/compressed): a folder with an
    .mcap file; cv2 decodes each PNG to the rendered frame exactly."""
    opts = RobotBagOptions(version="rosbag2", storage="mcap", image_format="png")
    path = write_robot_bag(seq, tmp_path / "robot2", opts)
    assert path.is_dir() and len(list(path.glob("*.mcap"))) == 1
    msgs = _read(path)
    left = msgs[ROBOT_TOPICS["left"] + "/compressed"]
    right = msgs[ROBOT_TOPICS["right"] + "/compressed"]
    assert ROBOT_TOPICS["left"] not in msgs
    assert {left[0][1], right[0][1]} == {"sensor_msgs/msg/CompressedImage"}
    for i in (0, len(seq) - 1):
        frame = seq.frame(i)
        for items, img in ((left, frame.left), (right, frame.right)):
            m = items[i][2]
            assert m.format == "png"
            decoded = cv2.imdecode(np.asarray(m.data, np.uint8), cv2.IMREAD_UNCHANGED)
            np.testing.assert_array_equal(decoded, img)
    assert len(msgs[ROBOT_TOPICS["fix"]]) == len(seq.ins)


def test_enu_to_geodetic_inverts_the_textbook_conversion() -> None:
    """enu_to_geodetic, taken back with the WGS-84 formulas written here, returns the east/
    north/up metres (to 0.1 mm over 2 km); the origin maps to itself; another origin is
    honoured."""
    enu = np.array([[0.0, 0.0, 0.0], [10.0, -5.0, 2.0], [1500.0, 900.0, -30.0],
                    [-2000.0, 100.0, 50.0]])
    for origin in (SYNTH_ORIGIN, GeoOrigin(-33.9, 151.2, 20.0)):
        lla = enu_to_geodetic(enu, origin)
        assert lla.shape == (4, 3)
        np.testing.assert_allclose(lla[0], [origin.latitude, origin.longitude,
                                            origin.altitude], atol=1e-9)
        back = np.array([_geodetic_to_enu(*row, origin) for row in lla])
        np.testing.assert_allclose(back, enu, atol=1e-4)
    # 1 m north at 60° N is 1/111 412 m per degree of latitude (meridian arc, WGS-84).
    assert enu_to_geodetic(np.array([0.0, 1.0, 0.0]))[0, 0] - 60.0 == pytest.approx(
        1.0 / 111_412.0, rel=1e-4)


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"image_format": "tiff"}, "expected png or jpeg"),
    ({"wheel_rate": 0.0}, "wheel_rate must be > 0"),
    ({"wheel_radius": -1.0}, "wheel_radius must be > 0"),
    ({"half_track": float("nan")}, "half_track must be > 0"),
])
def test_bad_bag_options_are_refused(kwargs: dict[str, Any], match: str) -> None:
    """Options that cannot describe a robot bag are SequenceErrors naming the option."""
    with pytest.raises(SequenceError, match=match):
        RobotBagOptions(**kwargs)


def test_an_existing_bag_is_never_overwritten(seq: SyntheticSequence, ros1: Any) -> None:
    """Writing onto an existing bag path is refused and leaves the file unchanged."""
    path = ros1[0]
    before = path.read_bytes()
    with pytest.raises(SequenceError, match="exists already"):
        write_robot_bag(seq, path, RobotBagOptions())
    assert path.read_bytes() == before


def test_a_sequence_without_frames_is_an_error(seq: SyntheticSequence, tmp_path: Path,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    """A sequence that yields no frames cannot make a robot bag: SequenceError naming it."""
    monkeypatch.setattr(seq, "_frames", lambda: iter(()))
    with pytest.raises(SequenceError, match="yielded no frames"):
        write_robot_bag(seq, tmp_path / "empty.bag", RobotBagOptions())
