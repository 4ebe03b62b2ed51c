"""``vslam.io.bag_poses`` itself, on tiny bags written with rosbags' own writers: bag detection and
the one-line reasons a path is no bag, topic listings and counts, pose messages read as written,
TF edges and chains (composed by hand with scipy), NavSatFix orientation-topic errors, and
write_bag_trajectory's messages read back with rosbags' reader. (Round trips of every pose type
through the facade, TF interpolation and NavSatFix → ENU are in tests/io/test_trajectories.py;
the fuzz suite is tests/fuzz/test_bag_poses.py.)"""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vslam.errors import FormatError, InputFileError
from vslam.io.bag_poses import (
    bag_open_problem,
    bag_topic_table,
    bag_topics,
    is_bag_path,
    open_reader,
    read_bag_trajectory,
    write_bag_trajectory,
)
from vslam.trajectory import Trajectory

POSE = "geometry_msgs/msg/PoseStamped"
ODOM = "nav_msgs/msg/Odometry"
TF = "tf2_msgs/msg/TFMessage"


def _ros1(path: Path, fill: Callable[[Any, Any, Any], None]) -> Path:
    """A ROS 1 bag at ``path`` written by rosbags' ROS 1 writer; ``fill(writer, types, ts)``."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    with Writer(path) as w:
        fill(w, ts.types, ts)
    return path


def _hdr1(T: Any, seq: int, sec: int, nsec: int, frame: str = "map") -> Any:
    """A ROS 1 header (seq, stamp, frame_id)."""
    return T["std_msgs/msg/Header"](seq, T["builtin_interfaces/msg/Time"](sec, nsec), frame)


def _pose(T: Any, xyz: tuple[float, float, float], q: Any) -> Any:
    """geometry_msgs/Pose from a position and an x y z w quaternion."""
    return T["geometry_msgs/msg/Pose"](T["geometry_msgs/msg/Point"](*map(float, xyz)),
                                       T["geometry_msgs/msg/Quaternion"](*map(float, q)))


#: /pose messages of the topic bag: (sec, nsec, position, yaw in degrees)
POSES = [(100, 0, (0.0, 0.0, 0.0), 0.0), (100, 500_000_000, (1.0, 0.5, 0.0), 30.0),
         (101, 250_000_000, (2.0, 1.5, -0.25), 90.0)]


@pytest.fixture(scope="module")
def topic_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """ROS 1 bag: /pose (3 PoseStamped), /odom (2 Odometry), /chatter (1 String), /empty (a
    PoseStamped connection without messages)."""

    def fill(w: Any, T: Any, ts: Any) -> None:
        cp = w.add_connection("/pose", POSE, typestore=ts)
        co = w.add_connection("/odom", ODOM, typestore=ts)
        cs = w.add_connection("/chatter", "std_msgs/msg/String", typestore=ts)
        w.add_connection("/empty", POSE, typestore=ts)
        for k, (sec, nsec, xyz, yaw) in enumerate(POSES):
            q = Rotation.from_euler("z", yaw, degrees=True).as_quat()
            msg = T[POSE](_hdr1(T, k, sec, nsec), _pose(T, xyz, q))
            w.write(cp, sec * 10**9 + nsec, ts.serialize_ros1(msg, POSE))
        cov = np.zeros(36)
        v0 = T["geometry_msgs/msg/Vector3"](0.0, 0.0, 0.0)
        for k in range(2):
            msg = T[ODOM](_hdr1(T, k, 200 + k, 0, "odom"), "base",
                          T["geometry_msgs/msg/PoseWithCovariance"](
                              _pose(T, (10.0 * k, 0.0, 0.0), (0, 0, 0, 1)), cov),
                          T["geometry_msgs/msg/TwistWithCovariance"](
                              T["geometry_msgs/msg/Twist"](v0, v0), cov))
            w.write(co, (200 + k) * 10**9, ts.serialize_ros1(msg, ODOM))
        w.write(cs, 10**9, ts.serialize_ros1(T["std_msgs/msg/String"]("hi"),
                                             "std_msgs/msg/String"))

    return _ros1(tmp_path_factory.mktemp("bags") / "topics.bag", fill)


# ---------------------------------------------------------------- detection and opening
def test_is_bag_path_by_suffix_or_metadata(tmp_path: Path) -> None:
    """.bag/.db3/.mcap (any case) are bags by name; a folder only with metadata.yaml."""
    assert all(is_bag_path(tmp_path / n) for n in ("a.bag", "b.DB3", "c.mcap", "d.Bag"))
    assert not is_bag_path(tmp_path / "poses.txt")
    folder = tmp_path / "ros2"
    folder.mkdir()
    assert not is_bag_path(folder)
    (folder / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    assert is_bag_path(folder)


def test_paths_that_are_no_bag_get_one_line_reasons(tmp_path: Path) -> None:
    """Missing → InputFileError; a folder without metadata.yaml, a text file, a damaged .bag →
    one FormatError line each saying which of the three it is."""
    with pytest.raises(InputFileError, match=r"nope\.bag: bag not found"):
        open_reader(tmp_path / "nope.bag")
    folder = tmp_path / "plain"
    folder.mkdir()
    notes = tmp_path / "notes.txt"
    notes.write_text("not a bag\n")
    junk = tmp_path / "junk.bag"
    junk.write_bytes(b"#ROSBAG V2.0\n" + b"\x00\x17" * 40)
    for path, reason in ((folder, "a folder without metadata.yaml, expected a ROS 2 bag folder"),
                         (notes, "not a ROS bag (expected a .bag, .db3 or .mcap file or a ROS 2 "
                                 "folder): "),
                         (junk, "cannot open as a ROS bag (truncated or corrupt?): ")):
        with pytest.raises(FormatError) as err:
            open_reader(path)
        msg = str(err.value)
        assert msg.startswith(f"{path}: {reason}") and "\n" not in msg
        assert bag_open_problem(path, ValueError("x")).startswith(reason)


def test_topics_and_counts_are_the_bags(topic_bag: Path) -> None:
    """bag_topics maps every connection to its type; bag_topic_table lists (topic, type,
    message count) by topic name, with the counts written (3, 2, 1, 0)."""
    assert bag_topics(topic_bag) == {"/pose": POSE, "/odom": ODOM,
                                     "/chatter": "std_msgs/msg/String", "/empty": POSE}
    assert bag_topic_table(topic_bag) == [("/chatter", "std_msgs/msg/String", 1),
                                          ("/empty", POSE, 0), ("/odom", ODOM, 2),
                                          ("/pose", POSE, 3)]


# ---------------------------------------------------------------- pose topics
def test_pose_stamped_reads_as_written(topic_bag: Path) -> None:
    """Stamps are header sec + nsec·1e-9 (100.0, 100.5, 101.25), positions and the written
    yaws (scipy's quaternions) come back, named ``BAG#TOPIC``."""
    traj = read_bag_trajectory(topic_bag, "/pose")
    assert traj.name == f"{topic_bag}#/pose"
    np.testing.assert_allclose(traj.timestamps, [100.0, 100.5, 101.25], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(traj.positions, [p[2] for p in POSES])
    np.testing.assert_allclose(traj.rotations.as_euler("xyz", degrees=True)[:, 2],
                               [p[3] for p in POSES], atol=1e-12)


def test_odometry_reads_its_pose(topic_bag: Path) -> None:
    """nav_msgs/Odometry: the pose of pose.pose at header stamps 200 and 201."""
    traj = read_bag_trajectory(topic_bag, "/odom")
    np.testing.assert_array_equal(traj.timestamps, [200.0, 201.0])
    np.testing.assert_array_equal(traj.positions[:, 0], [0.0, 10.0])


@pytest.mark.parametrize(
    ("topic", "needle"),
    [
        ("/chatter", "#/chatter: message type std_msgs/msg/String is not a pose; supported: "
                     "geometry_msgs/msg/PoseStamped"),
        ("/empty", "#/empty: topic has no messages"),
        ("/nope", ": no topic '/nope'; the bag has: /chatter (std_msgs/msg/String), /empty "
                  "(geometry_msgs/msg/PoseStamped), /odom (nav_msgs/msg/Odometry), /pose "
                  "(geometry_msgs/msg/PoseStamped)"),
    ],
)
def test_topics_that_are_no_trajectory_are_one_line(topic_bag: Path, topic: str,
                                                    needle: str) -> None:
    """A non-pose type, an empty topic, an absent topic (listing the bag's topics): one line."""
    with pytest.raises(FormatError) as err:
        read_bag_trajectory(topic_bag, topic)
    assert str(err.value).startswith(f"{topic_bag}{needle}")
    assert "\n" not in str(err.value)


def test_orientation_topic_is_ignored_for_poses_with_a_warning(
        topic_bag: Path, caplog: pytest.LogCaptureFixture) -> None:
    """An orientation topic only means something for NavSatFix: warned, the poses unchanged."""
    with caplog.at_level(logging.WARNING):
        traj = read_bag_trajectory(topic_bag, "/pose", orientation_topic="/odom")
    assert "orientation topic /odom ignored" in caplog.text
    np.testing.assert_array_equal(traj.positions, [p[2] for p in POSES])


def test_non_unit_quaternion_names_the_message(tmp_path: Path) -> None:
    """Message 1 (0-based) with q = (0, 0, 0, 2): refused naming bag, topic, message, norm."""

    def fill(w: Any, T: Any, ts: Any) -> None:
        c = w.add_connection("/p", POSE, typestore=ts)
        for k, q in enumerate(((0, 0, 0, 1), (0, 0, 0, 2))):
            msg = T[POSE](_hdr1(T, k, k, 0), _pose(T, (0, 0, 0), q))
            w.write(c, k * 10**9 + 1, ts.serialize_ros1(msg, POSE))

    bag = _ros1(tmp_path / "q.bag", fill)
    with pytest.raises(FormatError) as err:
        read_bag_trajectory(bag, "/p")
    assert str(err.value) == (f"{bag}#/p: message 1 has a quaternion of norm 2, expected a unit "
                              "quaternion")


# ---------------------------------------------------------------- TF
def _tf_msg(T: Any, sec: float, parent: str, child: str, xyz: tuple[float, float, float],
            yaw_deg: float) -> Any:
    """A one-transform ROS 2 TFMessage."""
    s, ns = divmod(round(sec * 1e9), 10**9)
    hdr = T["std_msgs/msg/Header"](T["builtin_interfaces/msg/Time"](s, ns), parent)
    q = Rotation.from_euler("z", yaw_deg, degrees=True).as_quat()
    tr = T["geometry_msgs/msg/Transform"](T["geometry_msgs/msg/Vector3"](*xyz),
                                          T["geometry_msgs/msg/Quaternion"](*q))
    return T[TF]([T["geometry_msgs/msg/TransformStamped"](hdr, child, tr)])


#: odom→base at t = 10, 10.5, 11: x = 0, 1, 2 m with yaw 0°, 45°, 90°
ODOM_BASE = [(10.0, (0.0, 0.0, 0.0), 0.0), (10.5, (1.0, 0.0, 0.0), 45.0),
             (11.0, (2.0, 0.0, 0.0), 90.0)]
BASE_CAM = ((0.5, 0.0, 1.0), -90.0)  # static


@pytest.fixture(scope="module")
def tf_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """ROS 2 bag: /tf odom→base (3 stamps) and map→odom (t = 100, 101: never overlapping the
    first), /tf_static base→cam."""
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.LATEST)
    T = ts.types
    bag = tmp_path_factory.mktemp("tf") / "tf"
    with Writer(bag, version=9) as w:
        c_tf = w.add_connection("/tf", TF, typestore=ts)
        c_st = w.add_connection("/tf_static", TF, typestore=ts)
        xyz, yaw = BASE_CAM
        w.write(c_st, 1, ts.serialize_cdr(_tf_msg(T, 0.0, "base", "cam", xyz, yaw), TF))
        for sec, xyz, yaw in ODOM_BASE:
            w.write(c_tf, round(sec * 1e9), ts.serialize_cdr(
                _tf_msg(T, sec, "odom", "base", xyz, yaw), TF))
        for sec in (100.0, 101.0):
            w.write(c_tf, round(sec * 1e9), ts.serialize_cdr(
                _tf_msg(T, sec, "/map", "/odom", (0.0, 0.0, 0.0), 0.0), TF))
    return bag


def test_tf_child_alone_is_its_direct_edge(tf_bag: Path) -> None:
    """``/tf:base`` is the odom→base edge as written."""
    traj = read_bag_trajectory(tf_bag, "/tf:base")
    np.testing.assert_allclose(traj.timestamps, [e[0] for e in ODOM_BASE], atol=1e-12)
    np.testing.assert_allclose(traj.positions, [e[1] for e in ODOM_BASE], atol=1e-12)
    np.testing.assert_allclose(traj.rotations.as_euler("xyz", degrees=True)[:, 2],
                               [e[2] for e in ODOM_BASE], atol=1e-9)


def test_tf_chain_composes_the_static_edge(tf_bag: Path) -> None:
    """``/tf:odom.cam`` = T_odom_base ∘ T_base_cam at each odom→base stamp, composed here with
    scipy: p = p_ob + R_ob·p_bc, R = R_ob·R_bc."""
    traj = read_bag_trajectory(tf_bag, "/tf:odom.cam")
    assert traj.name == f"{tf_bag}#/tf:odom.cam"
    p_bc, yaw_bc = np.array(BASE_CAM[0]), BASE_CAM[1]
    for k, (sec, p_ob, yaw_ob) in enumerate(ODOM_BASE):
        r_ob = Rotation.from_euler("z", yaw_ob, degrees=True)
        want_p = np.array(p_ob) + r_ob.apply(p_bc)
        want_r = r_ob * Rotation.from_euler("z", yaw_bc, degrees=True)
        assert traj.timestamps[k] == pytest.approx(sec, abs=1e-12)
        np.testing.assert_allclose(traj.positions[k], want_p, atol=1e-12)
        assert (traj.rotations[k] * want_r.inv()).magnitude() == pytest.approx(0.0, abs=1e-9)
    # the yaw of the composed chain is yaw_ob − 90°: −90, −45, 0 (hand sum)
    np.testing.assert_allclose(traj.rotations.as_euler("xyz", degrees=True)[:, 2],
                               [-90.0, -45.0, 0.0], atol=1e-9)


@pytest.mark.parametrize(
    ("spec", "needle"),
    [
        ("/tf", "#/tf: a TF topic needs a frame: use /tf:PARENT.CHILD or /tf:CHILD"),
        ("/tf:base.cam", "#/tf:base.cam: the chain to 'cam' has only static TF edges"),
        ("/tf:world.base", "#/tf:world.base: frame 'base' is not below 'world'; edges: "
                           "base.cam, map.odom, odom.base"),
        ("/tf:map.base", "#/tf:map.base: the dynamic TF edges of the chain never overlap in "
                         "time"),
        ("/tf:map.nope", "#/tf:map.nope: no TF edge to child frame 'nope'; edges: base.cam, "
                         "map.odom, odom.base"),
    ],
)
def test_tf_specs_that_cannot_be_read(tf_bag: Path, spec: str, needle: str) -> None:
    """No frame, static-only chains, a parent not above the child, dynamic edges that never
    share a time and an unknown child: one line each, listing the edges where that helps (the
    leading / of ``/map`` and ``/odom`` frame ids dropped)."""
    with pytest.raises(FormatError) as err:
        read_bag_trajectory(tf_bag, spec)
    assert str(err.value) == f"{tf_bag}{needle}"


# ---------------------------------------------------------------- NavSatFix orientation
@pytest.fixture(scope="module")
def fix_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """ROS 1 bag: /fix (fixes at t = 10, 11, 12), /yaw (PoseStamped yaw 0° at t = 9, 90° at
    t = 13), /imu1 (one Imu), /imu_late (two Imu at t = 50, 51), /chatter (String)."""

    def fill(w: Any, T: Any, ts: Any) -> None:
        fix_t, imu_t = "sensor_msgs/msg/NavSatFix", "sensor_msgs/msg/Imu"
        cf = w.add_connection("/fix", fix_t, typestore=ts)
        cy = w.add_connection("/yaw", POSE, typestore=ts)
        c1 = w.add_connection("/imu1", imu_t, typestore=ts)
        cl = w.add_connection("/imu_late", imu_t, typestore=ts)
        cs = w.add_connection("/chatter", "std_msgs/msg/String", typestore=ts)
        for k in range(3):
            status = T["sensor_msgs/msg/NavSatStatus"](0, 1)
            msg = T[fix_t](_hdr1(T, k, 10 + k, 0, "gps"), status, 61.45 + 1e-5 * k, 23.85,
                           120.0, np.zeros(9), 0)
            w.write(cf, (10 + k) * 10**9, ts.serialize_ros1(msg, fix_t))
        for k, (sec, yaw) in enumerate(((9, 0.0), (13, 90.0))):
            q = Rotation.from_euler("z", yaw, degrees=True).as_quat()
            w.write(cy, sec * 10**9, ts.serialize_ros1(
                T[POSE](_hdr1(T, k, sec, 0), _pose(T, (0, 0, 0), q)), POSE))
        v0 = T["geometry_msgs/msg/Vector3"](0.0, 0.0, 0.0)
        q0 = T["geometry_msgs/msg/Quaternion"](0.0, 0.0, 0.0, 1.0)
        for conn, secs in ((c1, (10,)), (cl, (50, 51))):
            for k, sec in enumerate(secs):
                imu = T[imu_t](_hdr1(T, k, sec, 0, "imu"), q0, np.zeros(9), v0, np.zeros(9),
                               v0, np.zeros(9))
                w.write(conn, sec * 10**9, ts.serialize_ros1(imu, imu_t))
        w.write(cs, 10**9, ts.serialize_ros1(T["std_msgs/msg/String"]("x"),
                                             "std_msgs/msg/String"))

    return _ros1(tmp_path_factory.mktemp("fix") / "fix.bag", fill)


def test_fix_orientation_from_a_pose_topic_is_slerped(fix_bag: Path) -> None:
    """Yaw 0° at t = 9 and 90° at t = 13 slerped to the fixes at 10, 11, 12: 22.5°, 45°, 67.5°
    (a one-axis slerp is linear in the angle); the name lists both topics."""
    traj = read_bag_trajectory(fix_bag, "/fix", orientation_topic="/yaw")
    assert traj.name == f"{fix_bag}#/fix,/yaw"
    np.testing.assert_array_equal(traj.timestamps, [10.0, 11.0, 12.0])
    np.testing.assert_allclose(traj.rotations.as_euler("xyz", degrees=True)[:, 2],
                               [22.5, 45.0, 67.5], atol=1e-9)
    np.testing.assert_allclose(traj.positions[0], [0.0, 0.0, 0.0], atol=1e-9)  # the origin


@pytest.mark.parametrize(
    ("orient", "needle"),
    [
        ("/chatter", "{b}#/chatter: orientation topic type std_msgs/msg/String unsupported; "
                     "expected sensor_msgs/msg/Imu or one of geometry_msgs/msg/PoseStamped"),
        ("/imu1", "{b}#/imu1: 1 orientation messages, need at least 2"),
        ("/imu_late", "{b}: orientation topic '/imu_late' does not overlap the fixes of '/fix' "
                      "in time"),
        ("/nope", "{b}: no topic '/nope'; the bag has: /chatter (std_msgs/msg/String)"),
    ],
)
def test_fix_orientation_topics_that_cannot_serve(fix_bag: Path, orient: str,
                                                  needle: str) -> None:
    """An orientation topic of another type, with one message, outside the fixes' time span,
    or absent: one line each naming it."""
    with pytest.raises(FormatError) as err:
        read_bag_trajectory(fix_bag, "/fix", orientation_topic=orient)
    assert str(err.value).startswith(needle.format(b=fix_bag))


# ---------------------------------------------------------------- writing
def test_written_odometry_carries_frames_seq_and_split_stamps(tmp_path: Path) -> None:
    """write_bag_trajectory to a ``.bag``: rosbags' own reader finds Odometry messages with
    frame_id/child_frame_id as given, header.seq = 0, 1, … and the stamp split into whole
    seconds and nanoseconds (1.25 s → 1 s + 250000000 ns), the pose as written."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    q = Rotation.from_euler("z", [[0.0], [60.0]], degrees=True).as_quat()
    traj = Trajectory([1.25, 2.000000001], [[1.0, 2.0, 3.0], [-4.0, 5.0, 0.5]], q)
    bag = tmp_path / "w.bag"
    write_bag_trajectory(traj, bag, "/est", msgtype=ODOM, frame_id="world", child_frame_id="rig")
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS1_NOETIC)) as reader:
        (conn,) = reader.connections
        assert (conn.topic, conn.msgtype) == ("/est", ODOM)
        msgs = [reader.deserialize(raw, conn.msgtype) for _, _, raw in reader.messages()]
    assert [(m.header.stamp.sec, m.header.stamp.nanosec) for m in msgs] == [
        (1, 250_000_000), (2, 1)]
    assert [m.header.seq for m in msgs] == [0, 1]
    assert {m.header.frame_id for m in msgs} == {"world"}
    assert {m.child_frame_id for m in msgs} == {"rig"}
    p = msgs[1].pose.pose
    assert (p.position.x, p.position.y, p.position.z) == (-4.0, 5.0, 0.5)
    np.testing.assert_allclose([p.orientation.x, p.orientation.y, p.orientation.z,
                                p.orientation.w], q[1], atol=0)


def test_written_tf_reads_back_as_its_edge(tmp_path: Path) -> None:
    """A TFMessage topic written to a ROS 2 folder reads back through ``/tf:PARENT.CHILD``."""
    rng = np.random.default_rng(2)
    traj = Trajectory(5.0 + np.arange(6) * 0.1, rng.normal(size=(6, 3)),
                      Rotation.random(6, random_state=2).as_quat())
    bag = tmp_path / "tfw"
    write_bag_trajectory(traj, bag, "/tf", msgtype=TF, frame_id="map", child_frame_id="rig")
    back = read_bag_trajectory(bag, "/tf:map.rig")
    np.testing.assert_allclose(back.timestamps, traj.timestamps, atol=1e-9)
    np.testing.assert_array_equal(back.positions, traj.positions)
    np.testing.assert_allclose(back.matrices(), traj.matrices(), atol=1e-12)


def test_writer_never_overwrites_and_refuses_other_types(tmp_path: Path) -> None:
    """An existing path is refused untouched; a message type that is no pose is refused."""
    existing = tmp_path / "keep.bag"
    existing.write_bytes(b"precious")
    traj = Trajectory([1.0], [[0, 0, 0]], [[0, 0, 0, 1.0]])
    with pytest.raises(InputFileError, match=r"keep\.bag: exists already; bags are never "
                                             "overwritten"):
        write_bag_trajectory(traj, existing, "/p")
    assert existing.read_bytes() == b"precious"
    with pytest.raises(FormatError, match=r"cannot write message type sensor_msgs/msg/Imu"):
        write_bag_trajectory(traj, tmp_path / "imu.bag", "/p", msgtype="sensor_msgs/msg/Imu")
