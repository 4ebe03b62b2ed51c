"""Trajectories from ROS bag topics (ROS 1 ``.bag``, ROS 2 folders, ``.db3``, ``.mcap``).

Supported topic types: ``geometry_msgs/PoseStamped``, ``PoseWithCovarianceStamped``,
``TransformStamped``, ``nav_msgs/Odometry``, ``tf2_msgs/TFMessage`` (TF edges, see below) and
``sensor_msgs/NavSatFix`` (converted to a local ENU frame with pymap3d, origin = first valid
fix; orientation from an optional second topic, e.g. ``sensor_msgs/Imu``, slerp-interpolated to
the fix stamps). Stamps always come from ``header.stamp`` as ``sec + nanosec·1e-9`` (like evo),
in bag order.

TF selection: ``/tf:PARENT.CHILD`` (evo's ID syntax) or ``/tf:CHILD`` (the direct edge from
whatever parent publishes it). The chain PARENT → … → CHILD is composed from ``/tf_static`` and
``/tf`` edges; it takes the stamps of its most frequent dynamic edge, the other dynamic edges
are interpolated there (lerp/slerp, like a tf2 buffer) and stamps outside their span dropped.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation, Slerp

from vslam.arrays import F64
from vslam.errors import FormatError, InputFileError, VslamError
from vslam.trajectory import Trajectory, first_non_unit

__all__ = [
    "BAG_SUFFIXES",
    "POSE_MSGTYPES",
    "bag_open_problem",
    "bag_topic_table",
    "bag_topics",
    "imu_lacks_orientation",
    "is_bag_path",
    "open_reader",
    "read_bag_trajectory",
    "topic_table",
    "write_bag_trajectory",
]

log = logging.getLogger(__name__)

BAG_SUFFIXES = (".bag", ".db3", ".mcap")

#: Message types read as a pose trajectory, and the attribute path to their Pose.
POSE_MSGTYPES: dict[str, tuple[str, ...]] = {
    "geometry_msgs/msg/PoseStamped": ("pose",),
    "geometry_msgs/msg/PoseWithCovarianceStamped": ("pose", "pose"),
    "nav_msgs/msg/Odometry": ("pose", "pose"),
    "geometry_msgs/msg/TransformStamped": ("transform",),
}
_TF = "tf2_msgs/msg/TFMessage"
_FIX = "sensor_msgs/msg/NavSatFix"
_IMU = "sensor_msgs/msg/Imu"


def is_bag_path(path: str | os.PathLike[str]) -> bool:
    """True for a ``.bag``/``.db3``/``.mcap`` path or a folder holding ``metadata.yaml``."""
    p = Path(path)
    return p.suffix.lower() in BAG_SUFFIXES or (p.is_dir() and (p / "metadata.yaml").is_file())


def bag_open_problem(path: Path, err: Exception) -> str:
    """One-line reason why rosbags cannot open ``path`` (for the error message)."""
    if path.is_dir() and not (path / "metadata.yaml").is_file():
        return "a folder without metadata.yaml, expected a ROS 2 bag folder"
    if path.is_file() and path.suffix.lower() not in BAG_SUFFIXES:
        return (f"not a ROS bag (expected a .bag, .db3 or .mcap file or a ROS 2 folder): "
                f"{err}")
    return f"cannot open as a ROS bag (truncated or corrupt?): {err}"


def open_reader(path: Path) -> Any:
    """An opened rosbags AnyReader for ``path``; InputFileError when it does not exist,
    FormatError (one line) for anything rosbags cannot open."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    if not path.exists():
        raise InputFileError(f"{path}: bag not found")
    try:
        reader = AnyReader([path], default_typestore=get_typestore(Stores.LATEST))
        reader.open()
    except Exception as err:  # rosbags raises several unrelated error types
        raise FormatError(f"{path}: {bag_open_problem(path, err)}") from err
    return reader


class _Open:
    """Context manager opening a bag and turning rosbags errors into one-line FormatErrors."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.reader: Any = None

    def __enter__(self) -> Any:
        self.reader = open_reader(self.path)
        return self.reader

    def __exit__(self, *exc: object) -> None:
        if self.reader is not None:
            self.reader.close()


def bag_topics(path: str | os.PathLike[str]) -> dict[str, str]:
    """Topic → message type of every connection in the bag."""
    with _Open(Path(path)) as reader:
        return {c.topic: c.msgtype for c in reader.connections}


def topic_table(reader: Any) -> list[tuple[str, str, int]]:
    """(topic, message type, message count) of every topic of an opened reader, by topic name
    (counts from the bag's index, summed over connections, as ``rosbag info`` lists them)."""
    counts: dict[str, int] = {}
    types: dict[str, str] = {}
    for c in reader.connections:
        types.setdefault(c.topic, c.msgtype)
        counts[c.topic] = counts.get(c.topic, 0) + int(getattr(c, "msgcount", 0) or 0)
    return [(t, types[t], counts[t]) for t in sorted(types)]


def bag_topic_table(path: str | os.PathLike[str]) -> list[tuple[str, str, int]]:
    """:func:`topic_table` of the bag at ``path`` (InputFileError / FormatError if unreadable)."""
    with _Open(Path(path)) as reader:
        return topic_table(reader)


def _topics_line(reader: Any) -> str:
    """'a (type), b (type)' for an error message."""
    seen: dict[str, str] = {}
    for c in reader.connections:
        seen.setdefault(c.topic, c.msgtype)
    return ", ".join(f"{t} ({m})" for t, m in sorted(seen.items())) or "no topics"


def _stamp(msg: Any) -> float:
    """header.stamp in seconds, computed exactly as evo does (sec + nanosec·1e-9)."""
    st = msg.header.stamp
    return st.sec + st.nanosec * 1e-9


def _messages(reader: Any, topic: str) -> list[Any]:
    """Deserialised messages of one topic, in bag order."""
    conns = [c for c in reader.connections if c.topic == topic]
    return [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(connections=conns)]


def _pose_arrays(msgs: list[Any], path_attrs: tuple[str, ...]) -> tuple[F64, F64, F64]:
    """(N,) stamps, (N,3) positions, (N,4) xyzw quaternions of pose-like messages."""
    stamps = np.array([_stamp(m) for m in msgs], dtype=np.float64)
    vals = []
    for m in msgs:
        p = m
        for a in path_attrs:
            p = getattr(p, a)
        pos = p.translation if hasattr(p, "translation") else p.position
        rot = p.rotation if hasattr(p, "rotation") else p.orientation
        vals.append((pos.x, pos.y, pos.z, rot.x, rot.y, rot.z, rot.w))
    arr = np.array(vals, dtype=np.float64).reshape(-1, 7)
    return stamps, arr[:, :3].copy(), arr[:, 3:].copy()


def _check_quats(path: Path, topic: str, quats: F64) -> None:
    """FormatError naming bag, topic and message index for a non-unit quaternion."""
    norms, i = first_non_unit(quats)
    if i is not None:
        raise FormatError(
            f"{path}#{topic}: message {i} has a quaternion of norm {norms[i]:.6g}, "
            "expected a unit quaternion"
        )


@dataclass(frozen=True)
class _Edge:
    """One TF edge parent→child: stamps (empty for static) and poses."""

    parent: str
    child: str
    stamps: F64
    positions: F64
    quaternions: F64
    static: bool


def _tf_rows(reader: Any, topics: tuple[tuple[str, bool], ...]
             ) -> dict[tuple[str, str, bool], list[tuple[float, ...]]]:
    """(parent, child, static) → rows (stamp, x, y, z, qx, qy, qz, qw) of TF topics."""
    rows: dict[tuple[str, str, bool], list[tuple[float, ...]]] = {}
    for topic, static in topics:
        for msg in _messages(reader, topic):
            for tr in msg.transforms:
                t, r = tr.transform.translation, tr.transform.rotation
                key = (tr.header.frame_id.lstrip("/"), tr.child_frame_id.lstrip("/"), static)
                rows.setdefault(key, []).append(
                    (_stamp(tr), t.x, t.y, t.z, r.x, r.y, r.z, r.w)
                )
    return rows


def _tf_edges(reader: Any, tf_topic: str, static_topic: str) -> dict[str, _Edge]:
    """child frame → edge, from the dynamic and static TF topics (last static value wins)."""
    rows = _tf_rows(reader, ((tf_topic, False), (static_topic, True)))
    edges: dict[str, _Edge] = {}
    for (parent, child, static), vals in rows.items():
        a = np.array(vals, dtype=np.float64)
        if static:
            a = a[-1:]
        if child in edges and not edges[child].static:
            continue  # a dynamic edge wins over a static one for the same child
        edges[child] = _Edge(parent, child, a[:, 0].copy(), a[:, 1:4].copy(), a[:, 4:].copy(),
                             static)
    return edges


def _read_tf(path: Path, reader: Any, spec: str) -> Trajectory:
    """Trajectory of TF spec ``/tf:PARENT.CHILD`` or ``/tf:CHILD`` (one dynamic edge)."""
    tf_topic, _, frames = spec.partition(":")
    parent, _, child = frames.rpartition(".") if "." in frames else ("", "", frames)
    parent, child = parent.lstrip("/"), child.lstrip("/")
    topics = {c.topic for c in reader.connections}
    if tf_topic not in topics:
        raise FormatError(f"{path}: no topic {tf_topic!r}; the bag has: {_topics_line(reader)}")
    static_topic = "/tf_static" if tf_topic.startswith("/") else "tf_static"
    edges = _tf_edges(reader, tf_topic, static_topic)
    names = sorted(f"{e.parent}.{e.child}" for e in edges.values())
    avail = ", ".join(names[:12]) + (f", … ({len(names) - 12} more)" if len(names) > 12 else "")
    avail = avail or "none"
    if child not in edges:
        raise FormatError(f"{path}#{spec}: no TF edge to child frame {child!r}; edges: {avail}")
    chain: list[_Edge] = []
    frame = child
    while frame in edges and frame != parent and len(chain) <= len(edges):
        chain.append(edges[frame])
        frame = edges[frame].parent
        if not parent:
            break
    if parent and frame != parent:
        raise FormatError(f"{path}#{spec}: frame {child!r} is not below {parent!r}; edges: {avail}")
    chain.reverse()  # parent → … → child
    dyn = [e for e in chain if not e.static]
    if not dyn:
        raise FormatError(f"{path}#{spec}: the chain to {child!r} has only static TF edges")
    base = max(dyn, key=lambda e: e.stamps.size)
    stamps = base.stamps
    inside = np.ones(stamps.size, dtype=bool)
    for e in dyn:
        if e is not base:
            inside &= (stamps >= e.stamps.min()) & (stamps <= e.stamps.max())
    if not inside.any():
        raise FormatError(f"{path}#{spec}: the dynamic TF edges of the chain never overlap in time")
    if (~inside).any():
        log.warning("%s#%s: dropped %d stamps outside the span of the other TF edges", path,
                    spec, int((~inside).sum()))
    stamps = stamps[inside]
    out = Trajectory(stamps, np.zeros((stamps.size, 3)), np.tile([0.0, 0.0, 0.0, 1.0],
                                                                 (stamps.size, 1)))
    for e in chain:
        if e is base:
            step = Trajectory(stamps, e.positions[inside], e.quaternions[inside])
        elif e.static:
            step = Trajectory(stamps, np.tile(e.positions[0], (stamps.size, 1)),
                              np.tile(e.quaternions[0], (stamps.size, 1)))
        else:
            step = _interp_edge(e, stamps)
        out = out.compose(step)
    if len(dyn) > 1:
        log.info("%s#%s: %d dynamic TF edges, interpolated at the stamps of %s.%s", path, spec,
                 len(dyn), base.parent, base.child)
    return out.with_name(f"{path}#{spec}")


def _interp_edge(e: _Edge, stamps: F64) -> Trajectory:
    """A dynamic TF edge at ``stamps`` (inside its span): lerp translation, slerp rotation."""
    order = np.argsort(e.stamps, kind="stable")
    t, p, q = e.stamps[order], e.positions[order], e.quaternions[order]
    keep = np.concatenate([[True], np.diff(t) > 0])
    t, p, q = t[keep], p[keep], q[keep]
    if t.size == 1:
        return Trajectory(stamps, np.tile(p[0], (stamps.size, 1)), np.tile(q[0], (stamps.size, 1)))
    pos = np.column_stack([np.interp(stamps, t, p[:, k]) for k in range(3)])
    rot = Slerp(t, Rotation.from_quat(q))(stamps).as_quat()
    return Trajectory(stamps, pos, rot)


def imu_lacks_orientation(msg: Any) -> bool:
    """True for a ``sensor_msgs/Imu`` whose ``orientation_covariance[0]`` is −1: per the message
    definition its orientation is no estimate and must be disregarded."""
    cov = np.asarray(msg.orientation_covariance, dtype=np.float64).ravel()
    return bool(cov.size and cov[0] == -1.0)


def _orientation_at(
    path: Path, reader: Any, topic: str, stamps: F64
) -> tuple[F64, NDArray[np.bool_]]:
    """Slerp orientation of ``topic`` at ``stamps``; (M,4) quats and the mask of stamps covered."""
    conn = next((c for c in reader.connections if c.topic == topic), None)
    if conn is None:
        raise FormatError(f"{path}: no topic {topic!r}; the bag has: {_topics_line(reader)}")
    msgs = _messages(reader, topic)
    if conn.msgtype == _IMU:
        # sensor_msgs/Imu: orientation_covariance[0] == -1 means "no orientation estimate"
        # (the quaternion is a placeholder, often identity or zeros): those are left out.
        given = [m for m in msgs if not imu_lacks_orientation(m)]
        if len(given) < len(msgs):
            if not given:
                raise FormatError(
                    f"{path}#{topic}: no Imu message has an orientation (orientation_covariance"
                    f"[0] = -1 in all {len(msgs)}: 'no estimate' per sensor_msgs/Imu); expected "
                    "an orientation topic"
                )
            log.warning("%s#%s: dropped %d of %d Imu messages without an orientation "
                        "(orientation_covariance[0] = -1)", path, topic, len(msgs) - len(given),
                        len(msgs))
        msgs = given
        t = np.array([_stamp(m) for m in msgs], dtype=np.float64)
        q = np.array([(m.orientation.x, m.orientation.y, m.orientation.z, m.orientation.w)
                      for m in msgs], dtype=np.float64).reshape(-1, 4)
    elif conn.msgtype in POSE_MSGTYPES:
        t, _, q = _pose_arrays(msgs, POSE_MSGTYPES[conn.msgtype])
    else:
        raise FormatError(
            f"{path}#{topic}: orientation topic type {conn.msgtype} unsupported; expected "
            f"{_IMU} or one of {', '.join(POSE_MSGTYPES)}"
        )
    if t.size < 2:
        raise FormatError(f"{path}#{topic}: {t.size} orientation messages, need at least 2")
    _check_quats(path, topic, q)
    order = np.argsort(t, kind="stable")
    t, q = t[order], q[order]
    keep = np.concatenate([[True], np.diff(t) > 0])
    t, q = t[keep], q[keep]
    inside = (stamps >= t[0]) & (stamps <= t[-1])
    out = np.zeros((stamps.size, 4))
    if inside.any():
        out[inside] = Slerp(t, Rotation.from_quat(q))(stamps[inside]).as_quat()
    return out, inside


def _read_fix(path: Path, reader: Any, topic: str, orientation_topic: str | None) -> Trajectory:
    """NavSatFix → local ENU positions (origin = first valid fix), optional orientation."""
    import pymap3d

    msgs = _messages(reader, topic)
    stamps = np.array([_stamp(m) for m in msgs], dtype=np.float64)
    lla = np.array([(m.latitude, m.longitude, m.altitude) for m in msgs],
                   dtype=np.float64).reshape(-1, 3)
    status = np.array([m.status.status for m in msgs], dtype=np.int64)
    valid = (status >= 0) & np.isfinite(lla).all(axis=1)
    if (~valid).any():
        log.warning("%s#%s: dropped %d fixes without a valid position (status < 0 or NaN)",
                    path, topic, int((~valid).sum()))
    stamps, lla = stamps[valid], lla[valid]
    if stamps.size == 0:
        raise FormatError(f"{path}#{topic}: no NavSatFix message has a fix (all {valid.size} "
                          "have status < 0, STATUS_NO_FIX, or a NaN position); expected fixes")
    e, n, u = pymap3d.geodetic2enu(lla[:, 0], lla[:, 1], lla[:, 2], lla[0, 0], lla[0, 1], lla[0, 2])
    pos = np.column_stack([e, n, u]).astype(np.float64)
    if orientation_topic is None:
        log.warning("%s#%s: NavSatFix has no orientation and no orientation topic was given; "
                    "using identity (rotation metrics are meaningless)", path, topic)
        quats = np.tile([0.0, 0.0, 0.0, 1.0], (stamps.size, 1))
    else:
        quats, inside = _orientation_at(path, reader, orientation_topic, stamps)
        if not inside.any():
            raise FormatError(
                f"{path}: orientation topic {orientation_topic!r} does not overlap the fixes "
                f"of {topic!r} in time"
            )
        if (~inside).any():
            log.warning("%s#%s: dropped %d fixes outside the time span of %s", path, topic,
                        int((~inside).sum()), orientation_topic)
        stamps, pos, quats = stamps[inside], pos[inside], quats[inside]
    name = f"{path}#{topic}" + (f",{orientation_topic}" if orientation_topic else "")
    return Trajectory(stamps, pos, quats, name=name)


def read_bag_trajectory(
    path: str | os.PathLike[str], topic: str, orientation_topic: str | None = None
) -> Trajectory:
    """Trajectory of one bag topic (see the module docstring for types and TF syntax).

    Raises InputFileError for a missing bag and FormatError (one line) for an absent topic
    (listing the bag's topics), an unsupported type, no messages or a non-unit quaternion.
    """
    path = Path(path)
    try:
        return _read_bag_trajectory(path, topic, orientation_topic)
    except VslamError:
        raise
    except Exception as err:  # rosbags / deserialisation errors of a damaged bag
        raise FormatError(f"{path}#{topic}: cannot read the messages (truncated or corrupt "
                          f"bag?): {err}") from err


def _read_bag_trajectory(path: Path, topic: str, orientation_topic: str | None) -> Trajectory:
    """:func:`read_bag_trajectory` without the backend-error translation."""
    with _Open(path) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        if topic not in types and ":" in topic and topic.partition(":")[0] in types:
            return _read_tf(path, reader, topic)
        if topic not in types:
            raise FormatError(f"{path}: no topic {topic!r}; the bag has: {_topics_line(reader)}")
        msgtype = types[topic]
        if msgtype == _TF:
            raise FormatError(
                f"{path}#{topic}: a TF topic needs a frame: use {topic}:PARENT.CHILD "
                f"or {topic}:CHILD"
            )
        if msgtype == _FIX:
            return _read_fix(path, reader, topic, orientation_topic)
        if orientation_topic:
            log.warning("%s#%s: orientation topic %s ignored (only used for NavSatFix)", path,
                        topic, orientation_topic)
        if msgtype not in POSE_MSGTYPES:
            raise FormatError(
                f"{path}#{topic}: message type {msgtype} is not a pose; supported: "
                f"{', '.join([*POSE_MSGTYPES, _FIX, _TF])}"
            )
        msgs = _messages(reader, topic)
    if not msgs:
        raise FormatError(f"{path}#{topic}: topic has no messages")
    stamps, pos, quats = _pose_arrays(msgs, POSE_MSGTYPES[msgtype])
    _check_quats(path, topic, quats)
    from vslam.io.text_table import check_stamps

    check_stamps(f"{path}#{topic}", stamps, expect="s")
    return Trajectory(stamps, pos, quats, name=f"{path}#{topic}")


def _writer(path: Path) -> tuple[Any, Any, bool]:
    """(writer, typestore, is_ros1) for a new bag at ``path`` (ROS 1 for ``.bag``)."""
    from rosbags.typesys import Stores, get_typestore

    if path.suffix.lower() == ".bag":
        from rosbags.rosbag1 import Writer as Writer1

        return Writer1(path), get_typestore(Stores.ROS1_NOETIC), True
    from rosbags.rosbag2 import StoragePlugin, Writer

    plugin = StoragePlugin.MCAP if path.suffix.lower() == ".mcap" else StoragePlugin.SQLITE3
    return Writer(path, version=9, storage_plugin=plugin), get_typestore(Stores.LATEST), False


def write_bag_trajectory(
    traj: Trajectory,
    path: str | os.PathLike[str],
    topic: str,
    *,
    msgtype: str = "geometry_msgs/msg/PoseStamped",
    frame_id: str = "map",
    child_frame_id: str = "base_link",
) -> None:
    """Write ``traj`` as one topic of a new bag (``.bag`` → ROS 1, else a ROS 2 folder;
    ``.mcap`` suffix → MCAP storage). ``msgtype`` is any of POSE_MSGTYPES or TFMessage."""
    path = Path(path)
    if path.exists():
        raise InputFileError(f"{path}: exists already; bags are never overwritten")
    writer, ts, ros1 = _writer(path)
    T = ts.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    Point, Quat, Vec3 = (T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"],
                         T["geometry_msgs/msg/Vector3"])
    Pose, Tf = T["geometry_msgs/msg/Pose"], T["geometry_msgs/msg/Transform"]
    TfStamped = T["geometry_msgs/msg/TransformStamped"]
    ns = np.round(traj.timestamps * 1e9).astype(np.int64)
    with writer:
        conn = writer.add_connection(topic, msgtype, typestore=ts)
        for k in range(len(traj)):
            sec, nsec = divmod(int(ns[k]), 1_000_000_000)
            stamp = Time(sec, nsec)
            hdr = Header(k, stamp, frame_id) if ros1 else Header(stamp, frame_id)
            x, y, z = (float(v) for v in traj.positions[k])
            qx, qy, qz, qw = (float(v) for v in traj.quaternions[k])
            pose = Pose(Point(x, y, z), Quat(qx, qy, qz, qw))
            cov = np.zeros(36)
            if msgtype == "geometry_msgs/msg/PoseStamped":
                msg = T[msgtype](hdr, pose)
            elif msgtype == "geometry_msgs/msg/PoseWithCovarianceStamped":
                msg = T[msgtype](hdr, T["geometry_msgs/msg/PoseWithCovariance"](pose, cov))
            elif msgtype == "nav_msgs/msg/Odometry":
                twist = T["geometry_msgs/msg/TwistWithCovariance"](
                    T["geometry_msgs/msg/Twist"](Vec3(0.0, 0.0, 0.0), Vec3(0.0, 0.0, 0.0)), cov)
                msg = T[msgtype](hdr, child_frame_id,
                                 T["geometry_msgs/msg/PoseWithCovariance"](pose, cov), twist)
            elif msgtype in ("geometry_msgs/msg/TransformStamped", _TF):
                tfs = TfStamped(hdr, child_frame_id, Tf(Vec3(x, y, z), Quat(qx, qy, qz, qw)))
                msg = tfs if msgtype != _TF else T[_TF]([tfs])
            else:
                raise FormatError(f"{path}: cannot write message type {msgtype}")
            raw = ts.serialize_ros1(msg, msgtype) if ros1 else ts.serialize_cdr(msg, msgtype)
            writer.write(conn, int(ns[k]), raw)
