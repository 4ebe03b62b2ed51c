"""Fuzz: trajectories from ROS bags (``vslam.io.bag_poses.read_bag_trajectory`` and
``read_trajectory('bag:…')``): small ROS 1 / ROS 2 (sqlite3, MCAP) bags written with rosbags
holding pose, odometry, TF, NavSatFix and other messages with random values (NaN, inf, huge,
non-unit quaternions, out-of-range nanoseconds), and damaged bag bytes.

Property: a valid Trajectory or a VslamError, never another exception; a bag of finite unit
poses reads back the poses written.
"""

from __future__ import annotations

import math
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
from hypothesis import event, given, settings
from hypothesis import strategies as st

from tests.support.fuzz import assert_valid_trajectory, call_reader, examples, fresh_dir
from vslam.errors import VslamError
from vslam.io.bag_poses import read_bag_trajectory
from vslam.io.trajectories import read_trajectory

TYPES = ["geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/PoseWithCovarianceStamped",
         "nav_msgs/msg/Odometry", "geometry_msgs/msg/TransformStamped", "tf2_msgs/msg/TFMessage",
         "sensor_msgs/msg/NavSatFix", "std_msgs/msg/String"]
odd_floats = st.one_of(st.floats(-1e3, 1e3), st.floats(), st.sampled_from([0.0, 1e308, -0.0]))


@st.composite
def pose_values(draw: st.DrawFn) -> tuple[float, ...]:
    """x y z qx qy qz qw: usually a finite unit pose, sometimes any floats."""
    if draw(st.integers(0, 3)) == 0:
        return tuple(draw(st.lists(odd_floats, min_size=7, max_size=7)))
    q = np.add(draw(st.lists(st.floats(-1, 1), min_size=4, max_size=4)), (0.0, 0.0, 0.0, 2.0))
    q /= np.linalg.norm(q)
    return (*draw(st.lists(st.floats(-1e3, 1e3), min_size=3, max_size=3)), *map(float, q))


@st.composite
def bag_case(draw: st.DrawFn) -> dict[str, Any]:
    """A bag description: storage, one topic's type and messages (stamp, values)."""
    n = draw(st.integers(0, 4))
    stamps = draw(st.lists(st.tuples(st.integers(-2**31, 2**31 - 1)
                                     if draw(st.integers(0, 4)) == 0 else st.integers(0, 2000),
                                     st.integers(0, 2**32 - 1)
                                     if draw(st.integers(0, 4)) == 0
                                     else st.integers(0, 999_999_999)),
                           min_size=n, max_size=n))
    return {"storage": draw(st.sampled_from(["ros1", "sqlite3", "mcap"])),
            "msgtype": draw(st.sampled_from(TYPES)),
            "stamps": stamps,
            "values": draw(st.lists(pose_values(), min_size=n, max_size=n)),
            "status": draw(st.lists(st.integers(-1, 2), min_size=n, max_size=n)),
            "topic": draw(st.sampled_from(["/pose"] * 6 + ["/missing", "/tf:map.base", "/tf:base",
                                                           "/pose,/pose", "", "/tf:map.", ":"]))}


def _write(path: Path, case: dict[str, Any]) -> None:
    """Write the described bag with rosbags (the topic is /pose, or /tf for TFMessage)."""
    from rosbags.typesys import Stores, get_typestore

    # rosbags' ROS 1 (Noetic) type store has no tf2_msgs: TF goes to ROS 2 storage
    ros1 = case["storage"] == "ros1" and case["msgtype"] != "tf2_msgs/msg/TFMessage"
    if ros1:
        from rosbags.rosbag1 import Writer as Writer1

        writer: Any = Writer1(path)
        ts = get_typestore(Stores.ROS1_NOETIC)
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        plugin = StoragePlugin.MCAP if case["storage"] == "mcap" else StoragePlugin.SQLITE3
        writer = Writer(path, version=9, storage_plugin=plugin)
        ts = get_typestore(Stores.LATEST)
    T = ts.types
    msgtype = case["msgtype"]
    topic = "/tf" if msgtype == "tf2_msgs/msg/TFMessage" else "/pose"
    cov = np.zeros(36)
    with writer:
        conn = writer.add_connection(topic, msgtype, typestore=ts)
        for k, ((sec, nsec), v, status) in enumerate(zip(case["stamps"], case["values"],
                                                          case["status"], strict=True)):
            stamp = T["builtin_interfaces/msg/Time"](sec, nsec)
            hdr = (T["std_msgs/msg/Header"](k, stamp, "map") if ros1
                   else T["std_msgs/msg/Header"](stamp, "map"))
            pos = T["geometry_msgs/msg/Point"](*v[:3])
            quat = T["geometry_msgs/msg/Quaternion"](*v[3:])
            pose = T["geometry_msgs/msg/Pose"](pos, quat)
            tf = T["geometry_msgs/msg/TransformStamped"](
                hdr, "base", T["geometry_msgs/msg/Transform"](
                    T["geometry_msgs/msg/Vector3"](*v[:3]), quat))
            pwc = T["geometry_msgs/msg/PoseWithCovariance"](pose, cov)
            if msgtype == "geometry_msgs/msg/PoseStamped":
                msg = T[msgtype](hdr, pose)
            elif msgtype == "geometry_msgs/msg/PoseWithCovarianceStamped":
                msg = T[msgtype](hdr, pwc)
            elif msgtype == "nav_msgs/msg/Odometry":
                v3 = T["geometry_msgs/msg/Vector3"](0.0, 0.0, 0.0)
                twist = T["geometry_msgs/msg/TwistWithCovariance"](
                    T["geometry_msgs/msg/Twist"](v3, v3), cov)
                msg = T[msgtype](hdr, "base", pwc, twist)
            elif msgtype == "geometry_msgs/msg/TransformStamped":
                msg = tf
            elif msgtype == "tf2_msgs/msg/TFMessage":
                msg = T[msgtype]([tf])
            elif msgtype == "sensor_msgs/msg/NavSatFix":
                st_cls = T["sensor_msgs/msg/NavSatStatus"]
                msg = T[msgtype](hdr, st_cls(status, 1), v[0] / 20, v[1] / 10, v[2],
                                 np.zeros(9), 0)
            else:
                msg = T[msgtype]("not a pose")
            raw = ts.serialize_ros1(msg, msgtype) if ros1 else ts.serialize_cdr(msg, msgtype)
            writer.write(conn, k, raw)


def _clean(case: dict[str, Any]) -> bool:
    """True when every message is a finite unit pose with a valid stamp (read back exactly)."""
    return bool(case["values"]) and all(
        all(math.isfinite(x) and abs(x) < 1e6 for x in v)
        and abs(math.hypot(*v[3:]) - 1) < 1e-9 and sec >= 0 and nsec < 1_000_000_000
        for (sec, nsec), v in zip(case["stamps"], case["values"], strict=True))


@settings(max_examples=examples("bag"))
@given(bag_case(), st.booleans())
def test_fuzz_bag_poses(case: dict[str, Any], facade: bool) -> None:
    """One generated bag and topic: a valid Trajectory (the poses written, for a clean pose
    topic) or a VslamError."""
    with fresh_dir() as d:
        ros1 = case["storage"] == "ros1" and case["msgtype"] != "tf2_msgs/msg/TFMessage"
        path = d / ("poses.bag" if ros1 else "poses")
        _write(path, case)
        topic = case["topic"]
        if topic == "/pose" and case["msgtype"] == "tf2_msgs/msg/TFMessage":
            topic = "/tf"
        fn = (partial(read_trajectory, f"bag:{path}#{topic}") if facade
              else partial(read_bag_trajectory, path, topic))
        what = f"{case} topic={topic!r} facade={facade}"
        result = call_reader(fn, what)
    pose_types = TYPES[:4]
    event(f"{case['msgtype'].split('/')[-1]} -> "
          f"{'error' if isinstance(result, VslamError) else 'value'}")
    if isinstance(result, VslamError):
        assert not (topic == "/pose" and case["msgtype"] in pose_types and _clean(case)), \
            f"clean pose bag refused ({result}): {what}"
        return
    assert_valid_trajectory(result, what)
    if topic == "/pose" and case["msgtype"] in pose_types:
        vals = np.array(case["values"], dtype=float)
        np.testing.assert_array_equal(result.positions, vals[:, :3])
        dots = np.abs(np.sum(result.quaternions * vals[:, 3:], axis=1))
        np.testing.assert_allclose(dots, 1.0, atol=1e-9)
        want = [sec + nsec * 1e-9 for sec, nsec in case["stamps"]]
        np.testing.assert_array_equal(result.timestamps, want)


@st.composite
def damaged_bag(draw: st.DrawFn) -> tuple[str, list[tuple[str, int, bytes]]]:
    """(storage, byte edits): truncations, overwritten and inserted bytes of a valid bag file."""
    storage = draw(st.sampled_from(["ros1", "sqlite3", "mcap"]))
    edits = draw(st.lists(st.tuples(st.sampled_from(["cut", "overwrite", "insert"]),
                                    st.integers(0, 10**6), st.binary(min_size=1, max_size=8)),
                          min_size=1, max_size=3))
    return storage, edits


@settings(max_examples=examples("bag_bytes"))
@given(damaged_bag(), st.booleans())
def test_fuzz_bag_poses_damaged_bytes(case: tuple[str, list[tuple[str, int, bytes]]],
                                      garbage: bool) -> None:
    """A valid 3-pose bag file (.bag, .db3, .mcap) with damaged bytes, or pure garbage bytes in
    a file of that suffix, read by path: a valid Trajectory or a VslamError."""
    storage, edits = case
    clean = {"storage": storage, "msgtype": "geometry_msgs/msg/PoseStamped",
             "stamps": [(1, 0), (2, 0), (3, 0)],
             "values": [(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)] * 3,
             "status": [0, 0, 0]}
    with fresh_dir() as d:
        if storage == "ros1":
            path = d / "poses.bag"
            _write(path, clean)
        else:
            _write(d / "folder", clean)
            inner = next(p for p in (d / "folder").iterdir() if p.suffix in (".db3", ".mcap"))
            path = d / f"poses{inner.suffix}"
            inner.rename(path)
        data = bytearray(b"" if garbage else path.read_bytes())
        for op, at, blob in edits:
            k = at % (len(data) + 1)
            if op == "cut":
                del data[k:]
            elif op == "overwrite":
                data[k:k + len(blob)] = blob
            else:
                data[k:k] = blob
        path.write_bytes(bytes(data))
        what = f"{storage} garbage={garbage} edits={edits}"
        result = call_reader(partial(read_trajectory, f"bag:{path}#/pose"), what)
    event(f"{storage} -> {'error' if isinstance(result, VslamError) else 'value'}")
    if not isinstance(result, VslamError):
        assert_valid_trajectory(result, what)
