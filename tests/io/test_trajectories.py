"""Trajectory file formats: detection, forced prefixes, write/read round-trips (hypothesis), bag
message types (rosbags writer), NavSatFix → ENU, TF chains, and every bad-input case."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from vslam.errors import FormatError, InputFileError
from vslam.io.bag_poses import read_bag_trajectory, write_bag_trajectory
from vslam.io.kitti_poses import read_kitti_poses
from vslam.io.trajectories import parse_uri, read_trajectory, write_trajectory
from vslam.trajectory import Trajectory

seeds = st.integers(min_value=0, max_value=2**32 - 1)
tmp_ok = settings(max_examples=15, deadline=None,
                  suppress_health_check=[HealthCheck.function_scoped_fixture])


def make_traj(seed: int, n: int = 25, t0: float = 1.3e9) -> Trajectory:
    rng = np.random.default_rng(seed)
    stamps = t0 + np.cumsum(rng.uniform(0.01, 0.2, size=n))
    return Trajectory(stamps, rng.normal(scale=20, size=(n, 3)),
                      Rotation.random(n, random_state=seed % 2**31).as_quat())


def same_poses(a: Trajectory, b: Trajectory, stamp_tol: float = 1e-6, tol: float = 1e-12
               ) -> None:
    """Equal stamps (to stamp_tol), positions and rotations (q and −q are the same rotation)."""
    assert len(a) == len(b)
    np.testing.assert_allclose(a.timestamps, b.timestamps, rtol=0, atol=stamp_tol)
    np.testing.assert_allclose(a.positions, b.positions, rtol=0, atol=tol * 1e3)
    dot = np.abs(np.sum(a.quaternions * b.quaternions, axis=1))
    np.testing.assert_allclose(dot, 1.0, atol=1e-9)


# ---------------------------------------------------------------- round trips
@tmp_ok
@given(seeds)
def test_tum_round_trip(tmp_path: Path, seed: int) -> None:
    t = make_traj(seed)
    write_trajectory(t, tmp_path / "a.txt")
    same_poses(t, read_trajectory(tmp_path / "a.txt"), stamp_tol=1e-9 * 1.3e9 * 1e-6 + 5e-7)


@tmp_ok
@given(seeds)
def test_kitti_round_trip_with_times(tmp_path: Path, seed: int) -> None:
    t = make_traj(seed, t0=0.0)
    write_trajectory(t, tmp_path / f"k{seed}.kitti")
    assert (tmp_path / f"k{seed}_times.txt").is_file()
    back = read_trajectory(f"kitti:{tmp_path}/k{seed}.kitti")
    same_poses(t, back, stamp_tol=1e-9)


def test_kitti_without_times_gets_index_stamps(tmp_path: Path) -> None:
    t = make_traj(1, t0=0.0).with_timestamps(np.arange(25.0))
    write_trajectory(t, tmp_path / "p.txt", fmt="kitti")
    assert not (tmp_path / "p_times.txt").exists()
    back = read_trajectory(tmp_path / "p.txt")  # 12 columns → KITTI
    np.testing.assert_array_equal(back.timestamps, np.arange(25.0))
    np.testing.assert_allclose(back.matrices(), t.matrices(), atol=1e-12)


def test_kitti_explicit_times_fragment(tmp_path: Path) -> None:
    t = make_traj(2, t0=0.0).with_timestamps(np.arange(25.0))
    write_trajectory(t, tmp_path / "p.txt", fmt="kitti")
    (tmp_path / "stamps.txt").write_text("".join(f"{0.5 * i}\n" for i in range(25)))
    back = read_trajectory(f"{tmp_path}/p.txt#{tmp_path}/stamps.txt")
    np.testing.assert_allclose(back.timestamps, 0.5 * np.arange(25))


@tmp_ok
@given(seeds)
def test_euroc_round_trip(tmp_path: Path, seed: int) -> None:
    t = make_traj(seed, t0=1.4e9)
    write_trajectory(t, tmp_path / "gt.csv")
    back = read_trajectory(tmp_path / "gt.csv")
    same_poses(t, back, stamp_tol=5e-7)  # float64 ns → s resolution at 1.4e9 s


@settings(max_examples=6, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seeds, st.sampled_from([".bag", "", ".mcap"]),
       st.sampled_from(["geometry_msgs/msg/PoseStamped",
                        "geometry_msgs/msg/PoseWithCovarianceStamped",
                        "nav_msgs/msg/Odometry", "geometry_msgs/msg/TransformStamped"]))
def test_bag_round_trip(tmp_path: Path, seed: int, suffix: str, msgtype: str) -> None:
    """Written with rosbags' writer (ROS 1 bag, ROS 2 sqlite3 folder, ROS 2 MCAP), read back."""
    t = make_traj(seed, n=12)
    bag = tmp_path / f"b{seed}_{msgtype.rsplit('/', 1)[-1]}{suffix}"
    write_bag_trajectory(t, bag, "/pose", msgtype=msgtype)
    same_poses(t, read_trajectory(f"bag:{bag}#/pose"), stamp_tol=5e-7)


def test_bag_round_trip_via_facade_and_db3(tmp_path: Path) -> None:
    t = make_traj(5, n=10)
    write_trajectory(t, f"bag:{tmp_path}/r2#/est")
    same_poses(t, read_trajectory(f"{tmp_path}/r2/r2.db3#/est"), stamp_tol=5e-7)
    same_poses(t, read_trajectory(f"{tmp_path}/r2#/est"), stamp_tol=5e-7)


def test_tf_chain_static_and_dynamic(tmp_path: Path) -> None:
    """map→odom (dynamic, slow) ∘ odom→base (dynamic) ∘ base→cam (static) composes like tf2."""
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.LATEST)
    T = ts.types
    bag = tmp_path / "tf"

    def tf(sec: float, parent: str, child: str, xyz: tuple[float, float, float], yaw: float):
        q = Rotation.from_euler("z", yaw).as_quat()
        s, ns = divmod(round(sec * 1e9), 10**9)
        hdr = T["std_msgs/msg/Header"](T["builtin_interfaces/msg/Time"](s, ns), parent)
        return T["geometry_msgs/msg/TransformStamped"](
            hdr, child, T["geometry_msgs/msg/Transform"](
                T["geometry_msgs/msg/Vector3"](*xyz), T["geometry_msgs/msg/Quaternion"](*q)))

    msgt = "tf2_msgs/msg/TFMessage"
    with Writer(bag, version=9) as w:
        c_tf = w.add_connection("/tf", msgt, typestore=ts)
        c_st = w.add_connection("/tf_static", msgt, typestore=ts)
        st_msg = T[msgt]([tf(0.0, "base", "cam", (0.0, 0.0, 1.0), 0.0)])
        w.write(c_st, 0, ts.serialize_cdr(st_msg, msgt))
        for k in range(11):  # odom→base at 10 Hz: x = k·0.1 s, heading 90°
            m = T[msgt]([tf(10 + 0.1 * k, "odom", "base", (k * 0.1, 0.0, 0.0), np.pi / 2)])
            w.write(c_tf, 10**10 + k * 10**8, ts.serialize_cdr(m, msgt))
        for k, sec in enumerate((10.0, 11.0)):  # map→odom at 1 Hz: y shift 0 → 2
            m = T[msgt]([tf(sec, "map", "odom", (0.0, 2.0 * k, 0.0), 0.0)])
            w.write(c_tf, round(sec * 1e9) + 1, ts.serialize_cdr(m, msgt))
    direct = read_trajectory(f"bag:{bag}#/tf:odom.base")
    np.testing.assert_allclose(direct.positions[:, 0], np.arange(11) * 0.1, atol=1e-12)
    chain = read_bag_trajectory(bag, "/tf:map.cam")
    assert len(chain) == 11
    k = np.arange(11)
    np.testing.assert_allclose(chain.positions, np.column_stack(
        [k * 0.1, 2.0 * k * 0.1, np.ones(11)]), atol=1e-9)
    np.testing.assert_allclose(chain.rotations.as_euler("xyz")[:, 2], np.pi / 2, atol=1e-9)
    with pytest.raises(FormatError, match=r"no TF edge to child frame 'nope'.*odom\.base"):
        read_bag_trajectory(bag, "/tf:map.nope")


def test_navsatfix_to_enu_with_imu_orientation(tmp_path: Path) -> None:
    """Fixes 0.001° apart in latitude → ENU north ≈ 111 m per 0.001°·1000; IMU yaw slerped."""
    import pymap3d
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    T = ts.types
    bag = tmp_path / "gps.bag"
    lat0, lon0 = 61.45, 23.85  # Tampere

    def hdr(k: int, sec: float) -> object:
        s, ns = divmod(round(sec * 1e9), 10**9)
        return T["std_msgs/msg/Header"](k, T["builtin_interfaces/msg/Time"](s, ns), "gps")

    with Writer(bag) as w:
        cf = w.add_connection("/fix", "sensor_msgs/msg/NavSatFix", typestore=ts)
        ci = w.add_connection("/imu", "sensor_msgs/msg/Imu", typestore=ts)
        for k in range(6):
            status = T["sensor_msgs/msg/NavSatStatus"](-1 if k == 5 else 0, 1)
            fix = T["sensor_msgs/msg/NavSatFix"](hdr(k, 100.0 + k), status, lat0 + 1e-4 * k, lon0,
                                                 120.0 + k, np.zeros(9), 0)
            w.write(cf, 10**11 + k * 10**9, ts.serialize_ros1(fix, cf.msgtype))
        for k in range(3):  # yaw 0 at t=99.5, 90° at 101.5, 180° at 103.5
            q = Rotation.from_euler("z", 90.0 * k, degrees=True).as_quat()
            v = T["geometry_msgs/msg/Vector3"](0.0, 0.0, 0.0)
            imu = T["sensor_msgs/msg/Imu"](hdr(k, 99.5 + 2 * k), T["geometry_msgs/msg/Quaternion"](
                *q), np.zeros(9), v, np.zeros(9), v, np.zeros(9))
            w.write(ci, round((99.5 + 2 * k) * 1e9), ts.serialize_ros1(imu, ci.msgtype))
    traj = read_trajectory(f"bag:{bag}#/fix,/imu")
    assert len(traj) == 4  # the no-fix message (status −1) and the fix after the IMU span dropped
    e, n, u = pymap3d.geodetic2enu(lat0 + 1e-4 * np.arange(4), lon0, 120.0 + np.arange(4), lat0,
                                   lon0, 120.0)
    np.testing.assert_allclose(traj.positions, np.column_stack([e, n, u]), atol=1e-9)
    assert 11.0 < traj.positions[1, 1] < 11.2  # 1e-4° of latitude ≈ 11.1 m north
    np.testing.assert_allclose(traj.rotations.as_euler("xyz", degrees=True)[:, 2],
                               [22.5, 67.5, 112.5, 157.5], atol=1e-9)
    no_orient = read_bag_trajectory(bag, "/fix")
    assert len(no_orient) == 5


# ---------------------------------------------------------------- detection
def test_format_detection_and_prefixes(tmp_path: Path) -> None:
    (tmp_path / "a.txt").write_text("# c\n1 0 0 0 0 0 0 1\n")
    (tmp_path / "b.txt").write_text("1 0 0 0 0 1 0 0 0 0 1 0\n")
    (tmp_path / "c.dat").write_text("1403715274312143104,0,0,0,1,0,0,0\n")
    assert parse_uri(tmp_path / "a.txt").fmt == "tum"
    assert parse_uri(tmp_path / "b.txt").fmt == "kitti"
    assert parse_uri(tmp_path / "c.dat").fmt == "euroc"
    assert parse_uri(f"tum:{tmp_path}/b.txt").fmt == "tum"
    assert parse_uri(f"{tmp_path}/x.bag#/t").fmt == "bag"
    assert read_trajectory(tmp_path / "c.dat").timestamps[0] == pytest.approx(1403715274.312143)


@pytest.mark.shared
def test_reads_shared_euroc_and_kitti_times(shared_data: Path) -> None:
    gt = read_trajectory(shared_data / "euroc_v101_start" / "V101_GT_left_cam.txt")
    assert gt.timestamps[0] == pytest.approx(1403715274.312143104)
    np.testing.assert_allclose(gt.quaternions[0], [0.6262011737, -0.5441421096, 0.361026079545,
                                                   0.4259596512], atol=1e-9)
    k = read_kitti_poses(shared_data / "trajectories" / "KITTI_00_gt.txt")
    assert k.timestamps[1] == pytest.approx(0.1037359)  # from KITTI_00_gt_times.txt


# ---------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    ("name", "text", "match"),
    [
        ("cols.txt", "1 2 3 4 5 6 7 8\n1 2 3\n", r"cols.txt line 2: 3 columns, expected 8"),
        ("first.txt", "1 2 3 4 5\n", r"first.txt: first data line has 5 columns"),
        ("nan.txt", "1 0 0 0 0 0 0 1\n2 0 zero 0 0 0 0 1\n",
         r"nan.txt line 2: column 3 is 'zero', expected a number"),
        ("quat.txt", "1 0 0 0 0 0 0 1\n2 0 0 0 0 0 0 0.5\n",
         r"quat.txt: quaternion \(qx qy qz qw\) in data row 2 has norm 0.5"),
        ("ns.txt", "1311868164363181000 0 0 0 0 0 0 1\n",
         r"ns.txt: timestamps look like nanoseconds"),
        ("rot.txt", "1 0 0 0 0 1 0 0 0 0 2 0\n", r"rot.txt: data row 1 is not a rotation"),
        ("secs.csv", "1403715274.312,0,0,0,1,0,0,0\n", r"secs.csv: timestamps look like seconds"),
        ("empty.txt", "# nothing\n", r"empty.txt: no data rows"),
    ],
)
def test_bad_files_one_line_errors(tmp_path: Path, name: str, text: str, match: str) -> None:
    (tmp_path / name).write_text(text)
    with pytest.raises(FormatError, match=match) as err:
        read_trajectory(tmp_path / name)
    assert "\n" not in str(err.value)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(InputFileError, match=r"nope.txt: trajectory file not found"):
        read_trajectory(tmp_path / "nope.txt")
    with pytest.raises(InputFileError, match=r"nope.bag: bag not found"):
        read_trajectory(f"bag:{tmp_path}/nope.bag#/x")


def test_unsorted_and_duplicate_stamps_warn(tmp_path: Path, caplog: pytest.LogCaptureFixture
                                            ) -> None:
    rows = "1 0 0 0 0 0 0 1\n2 1 0 0 0 0 0 1\n2 1 0 0 0 0 0 1\n1.5 2 0 0 0 0 0 1\n"
    (tmp_path / "u.txt").write_text(rows)
    with caplog.at_level(logging.WARNING):
        t = read_trajectory(tmp_path / "u.txt")
    assert len(t) == 4  # kept as evo does
    text = caplog.text
    assert "not sorted (data row 4" in text and "1 duplicated timestamp(s)" in text


def test_bag_without_topic_lists_topics(tmp_path: Path) -> None:
    bag = tmp_path / "x.bag"
    write_bag_trajectory(make_traj(3, n=4), bag, "/odom_est")
    with pytest.raises(FormatError,
                       match=r"x.bag: no topic '/gt'; the bag has: /odom_est \(geometry_msgs"):
        read_trajectory(f"bag:{bag}#/gt")
    with pytest.raises(FormatError, match="needs a topic"):
        read_trajectory(f"bag:{bag}")


@pytest.mark.shared
def test_shared_tf_edges_match_odometry_and_ros1_equals_ros2(shared_data: Path) -> None:
    """nav2's /tf odom→base_link carries the same poses as its /odom topic; the ROS 1 and
    ROS 2 copies of tf_example hold the same TF trajectory."""
    d = shared_data / "trajectories"
    odom = read_trajectory(f"{d}/nav2_turtlebot.mcap#/odom")
    tf = read_trajectory(f"bag:{d}/nav2_turtlebot.mcap#/tf:odom.base_link")
    same_poses(odom, tf, stamp_tol=0.0)
    a = read_trajectory(f"{d}/tf_example.bag#/tf:odom.base_footprint")
    b = read_trajectory(f"{d}/tf_example#/tf:odom.base_footprint")
    assert len(a) == 517
    same_poses(a, b, stamp_tol=0.0)
    chain = read_trajectory(f"{d}/nav2_turtlebot.mcap#/tf:map.base_link")  # 2 dynamic edges
    assert 0 < len(chain) <= len(tf)
