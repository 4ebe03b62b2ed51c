"""The INS of a ROS bag as the left camera's trajectory: NavSatFix + orientation + lever arm.

A bag recorded on the robot holds the INS as ``sensor_msgs/NavSatFix`` (position) and an
orientation topic (``sensor_msgs/Imu``, or a pose topic). :func:`find_ins_topics` picks them:
the one NavSatFix topic, and the one Imu topic (or, among several, the one in the fix's
namespace); ambiguity is a :class:`~vslam.errors.SequenceError` asking for ``ins=TOPIC`` /
``ins_orientation=TOPIC``. :func:`read_ins_trajectory` converts the fixes to a local
east-north-up frame whose origin is the first valid fix (pymap3d, WGS-84), slerps the
orientation to the fix stamps, and carries the pose from the fix's ``frame_id`` to the camera's
through the ``/tf_static`` tree (the lever arm, via the two frames' lowest common ancestor), so
the result is comparable with the SLAM's left-camera trajectory. All fixes without a fix
(status < 0) is an error, not an empty INS.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from vslam.arrays import F64
from vslam.errors import FormatError, SequenceError, VslamError
from vslam.io.bag_poses import (
    POSE_MSGTYPES,
    _read_fix,
    _tf_rows,
    imu_lacks_orientation,
    open_reader,
)
from vslam.trajectory import Trajectory, pq_to_matrices

__all__ = ["FIX_MSGTYPE", "IMU_MSGTYPE", "find_ins_topics", "imu_topic_has_orientation",
           "read_ins_trajectory", "static_transform"]

log = logging.getLogger(__name__)

FIX_MSGTYPE = "sensor_msgs/msg/NavSatFix"
IMU_MSGTYPE = "sensor_msgs/msg/Imu"


def _namespace(topic: str) -> str:
    """``/ins/fix`` → ``/ins``."""
    return topic.rsplit("/", 1)[0]


def _pick_orientation(where: str, fix: str, types: dict[str, str],
                      oriented: Callable[[str], bool]) -> str | None:
    """The orientation topic of INS ``fix``: the one Imu topic, or the one in its namespace.
    Imu topics for which ``oriented`` is False (no orientation estimate) are not candidates;
    leaving them out is logged."""
    imus = sorted(t for t, m in types.items() if m == IMU_MSGTYPE)
    blind = [t for t in imus if not oriented(t)]
    if blind:
        log.warning("%s: Imu %s carries no orientation (orientation_covariance[0] = -1, "
                    "sensor_msgs/Imu's 'no estimate'): not an INS orientation", where,
                    ", ".join(blind))
        imus = [t for t in imus if t not in blind]
    if len(imus) <= 1:
        return imus[0] if imus else None
    near = [t for t in imus if _namespace(t) == _namespace(fix)]
    if len(near) == 1:
        return near[0]
    raise SequenceError(f"{where}: {len(imus)} Imu topics ({', '.join(imus)}) could orient the "
                        f"INS {fix}; give ins_orientation=TOPIC")


def imu_topic_has_orientation(reader: Any, topic: str) -> bool:
    """False when the first message of Imu ``topic`` says it has no orientation
    (``orientation_covariance[0] == -1``); True otherwise (also for an empty topic, which
    reading the INS then reports)."""
    conns = [c for c in reader.connections if c.topic == topic]
    try:
        for conn, _, raw in reader.messages(connections=conns):
            return not imu_lacks_orientation(reader.deserialize(raw, conn.msgtype))
    except Exception:  # a damaged bag: reading the INS reports it in one line
        return True
    return True


def find_ins_topics(where: str, types: dict[str, str], ins: str | None,
                    orientation: str | None, reader: Any = None) -> tuple[str, str] | None:
    """(fix topic, orientation topic) of the bag's INS, or None when it has none.

    ``ins`` (a topic, or ``none``) and ``orientation`` are the user's choice; without them the
    bag must hold one NavSatFix topic (two are refused: which one is the INS?) and an Imu
    topic. A NavSatFix without any orientation topic is not used as INS (logged). With the open
    bag ``reader``, an Imu topic whose messages say they carry no orientation
    (``orientation_covariance[0] == -1``) is not picked as the orientation."""
    if ins is not None and ins.lower() == "none":
        return None
    named = ins is not None or orientation is not None
    fixes = sorted(t for t, m in types.items() if m == FIX_MSGTYPE)
    if ins is None:
        if not fixes:
            return None
        if len(fixes) > 1:
            raise SequenceError(f"{where}: {len(fixes)} NavSatFix topics could be the INS "
                                f"({', '.join(fixes)}); give ins=TOPIC (or ins=none)")
        ins = fixes[0]
    elif types.get(ins) != FIX_MSGTYPE:
        found = f"{types[ins]}" if ins in types else "absent"
        raise SequenceError(f"{where}: ins={ins}: expected a NavSatFix topic ({found}); "
                            f"NavSatFix topics: {', '.join(fixes) or 'none'}")

    def oriented(topic: str) -> bool:
        return reader is None or imu_topic_has_orientation(reader, topic)

    orientation = orientation or _pick_orientation(where, ins, types, oriented)
    if orientation is None:
        if named:
            raise SequenceError(f"{where}: INS {ins} needs an orientation: give "
                                "ins_orientation=TOPIC (Imu or a pose topic)")
        log.warning("%s: NavSatFix %s has no Imu topic with an orientation beside it: not used "
                    "as INS (give ins_orientation=TOPIC to use it)", where, ins)
        return None
    allowed = (IMU_MSGTYPE, *POSE_MSGTYPES)
    if types.get(orientation) not in allowed:
        raise SequenceError(f"{where}: ins_orientation={orientation}: expected a topic of "
                            f"type {', '.join(allowed)} ({types.get(orientation, 'absent')})")
    return ins, orientation


def _ancestors(edges: dict[str, tuple[str, F64]], frame: str) -> dict[str, F64]:
    """``{ancestor: pose of frame in ancestor}`` walking up the tree from ``frame`` (itself
    included, identity); stops at the root or at a loop."""
    out = {frame: np.eye(4)}
    pose = np.eye(4)
    for _ in range(len(edges)):
        if frame not in edges:
            break
        par, mat = edges[frame]
        if par in out:  # a loop in a malformed tree
            break
        pose = mat @ pose
        frame = par
        out[frame] = pose
    return out


def static_transform(reader: Any, parent: str, child: str) -> F64 | None:
    """4×4 pose of ``child`` in ``parent`` composed from ``/tf_static`` edges (None: the two
    frames are not in one tree).

    The chain runs through the lowest common ancestor, so siblings such as REP 105's
    ``base_link → gps`` and ``base_link → cam0`` are found: ``T_parent_child =
    T_lca_parent⁻¹ · T_lca_child`` (either frame may also be the other's ancestor)."""
    parent, child = parent.lstrip("/"), child.lstrip("/")
    if parent == child:
        return np.eye(4)
    topics = {c.topic for c in reader.connections}
    static = next((t for t in ("/tf_static", "tf_static") if t in topics), None)
    if static is None:
        return None
    edges: dict[str, tuple[str, F64]] = {}
    for (par, chi, _), rows in _tf_rows(reader, ((static, True),)).items():
        r = np.asarray(rows[-1][1:], dtype=np.float64)
        edges[chi] = (par, pq_to_matrices(r[None, :3], r[None, 3:])[0])
    of_child = _ancestors(edges, child)
    for frame, t_frame_parent in _ancestors(edges, parent).items():  # nearest first
        if frame in of_child:
            return np.asarray(np.linalg.inv(t_frame_parent) @ of_child[frame], np.float64)
    return None


def _fix_frame(reader: Any, topic: str) -> str:
    """``header.frame_id`` of the first message of a topic."""
    conns = [c for c in reader.connections if c.topic == topic]
    for conn, _, raw in reader.messages(connections=conns):
        return str(reader.deserialize(raw, conn.msgtype).header.frame_id).lstrip("/")
    return ""


def read_ins_trajectory(path: str | Path, fix_topic: str, orientation_topic: str,
                        camera_frame: str, reader: Any = None) -> Trajectory:
    """The INS as poses of ``camera_frame`` in local ENU (origin: the first valid fix).

    Raises FormatError when no fix is valid or the orientation does not overlap the fixes.
    Without a ``/tf_static`` path between the fix's frame and ``camera_frame`` the INS frame is
    used as is, with a warning (the lever arm then biases APE by its length). ``reader``: the
    bag already open (left open), else it is opened and closed here."""
    path = Path(path)
    own = reader is None
    reader = open_reader(path) if own else reader
    try:
        base = _read_fix(path, reader, fix_topic, orientation_topic)
        frame = _fix_frame(reader, fix_topic)
        lever = static_transform(reader, frame, camera_frame)
    except VslamError:
        raise
    except Exception as err:  # rosbags / deserialisation errors of a damaged bag
        raise FormatError(f"{path}#{fix_topic}: cannot read the INS (truncated or corrupt "
                          f"bag?): {err}") from err
    finally:
        if own:
            reader.close()
    if lever is None:
        log.warning("%s: no /tf_static chain from the INS frame %r to the camera frame %r: the "
                    "INS is scored as if it were the camera (lever arm ignored)", path, frame,
                    camera_frame)
        lever = np.eye(4)
    traj = Trajectory.from_matrices(base.timestamps, base.matrices() @ lever,
                                    name=f"{path}#{fix_topic},{orientation_topic}")
    log.info("%s: INS from %s + %s (%d fixes, %s → %s)", path, fix_topic, orientation_topic,
             len(traj), frame or "?", camera_frame)
    return traj
