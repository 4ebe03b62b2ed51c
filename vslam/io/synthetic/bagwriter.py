"""The paper's robot recording of a synthetic sequence as a ROS 1 / ROS 2 (sqlite3, MCAP) bag.

Topics (:data:`ROBOT_TOPICS`): the stereo pair as ``sensor_msgs/Image`` mono8 (or, with
``image_format``, ``sensor_msgs/CompressedImage`` PNG/JPEG on ``…/image_raw/compressed``), a
``sensor_msgs/CameraInfo`` per camera holding the *given* calibration (what SLAM is told, not the
true rig), the INS as ``sensor_msgs/NavSatFix`` at the INS rate (20 Hz by default) plus its
attitude as ``sensor_msgs/Imu`` (orientation only: the angular-velocity and acceleration
covariances carry ``-1``, "not provided", as the message defines), the wheel speeds as
``sensor_msgs/JointState`` (four wheel joints, velocity rad/s, position rad), ``/tf`` (``map →
base_link``: the INS pose) and ``/tf_static`` (the rig: ``base_link → cam0 → cam1``), and the
exact left-camera pose as ``geometry_msgs/PoseStamped`` ``/ground_truth``.

The INS reports the robot base (``base_link``: x forward, y left, z up, REP 103); the world frame
of the synthetic sequence is taken as east-north-up at :data:`SYNTH_ORIGIN` and converted to
WGS-84 latitude/longitude/ellipsoid height with pymap3d. Composing the fix and the Imu attitude
with the static ``base_link → cam0`` edge gives back the synthetic INS of the left camera (the
bag reader does that; a round trip is sub-millimetre over a work site).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from scipy.spatial.transform import Rotation

from vslam.arrays import F64
from vslam.camera import StereoCamera
from vslam.errors import SequenceError
from vslam.io.sequences import seconds_to_ns
from vslam.io.synthetic.ins import InsNoise
from vslam.io.synthetic.sequence import SyntheticSequence
from vslam.io.synthetic.terrain import TRACK
from vslam.io.writers import BagStereoWriter
from vslam.trajectory import Trajectory

__all__ = [
    "ROBOT_TOPICS",
    "SYNTH_ORIGIN",
    "GeoOrigin",
    "RobotBagOptions",
    "RobotBagWriter",
    "enu_to_geodetic",
    "wheel_speeds",
    "write_robot_bag",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class GeoOrigin:
    """WGS-84 point (degrees, metres above the ellipsoid) where the local ENU frame starts."""

    latitude: float
    longitude: float
    altitude: float


#: Where the synthetic world's origin lies on Earth: an arbitrary open field at 60° N 25° E,
#: 100 m above the ellipsoid (world x = east, y = north, z = up there).
SYNTH_ORIGIN = GeoOrigin(60.0, 25.0, 100.0)

#: Topics of the robot bag (images move to ``…/compressed`` with ``image_format``).
ROBOT_TOPICS = {
    "left": "/cam0/image_raw",
    "right": "/cam1/image_raw",
    "left_info": "/cam0/camera_info",
    "right_info": "/cam1/camera_info",
    "fix": "/ins/fix",
    "imu": "/ins/imu",
    "wheels": "/wheels/joint_states",
    "tf": "/tf",
    "tf_static": "/tf_static",
    "gt": "/ground_truth",
}

#: Wheel joints of the four-wheel skid-steer base (left side first).
WHEEL_JOINTS = ("front_left_wheel_joint", "rear_left_wheel_joint", "front_right_wheel_joint",
                "rear_right_wheel_joint")

# NavSatFix / NavSatStatus constants (sensor_msgs): an RTK fix is a ground-based augmentation.
_STATUS_GBAS_FIX = 2
_SERVICE_GPS = 1
_COVARIANCE_DIAGONAL_KNOWN = 2


@dataclass(frozen=True)
class RobotBagOptions:
    """How to write the robot bag: bag kind, storage, compression, image encoding, wheels.

    ``image_format`` None writes raw mono8 ``Image``; ``"png"``/``"jpeg"`` write
    ``CompressedImage``. ``wheel_radius`` and ``half_track`` are the closed loop's robot
    defaults (1.0 m tyres, 1.8 m track), copied as numbers since ``vslam`` does not import
    ``control_loop``.
    """

    version: Literal["rosbag1", "rosbag2"] = "rosbag1"
    storage: Literal["sqlite3", "mcap"] = "sqlite3"
    compression: str = "none"
    compression_mode: str = "message"
    image_format: Literal["png", "jpeg"] | None = None
    wheel_rate: float = 50.0
    wheel_radius: float = 0.5
    half_track: float = 0.5 * TRACK
    origin: GeoOrigin = SYNTH_ORIGIN

    def __post_init__(self) -> None:
        if self.image_format not in (None, "png", "jpeg"):
            raise SequenceError(f"--compressed {self.image_format!r}: expected png or jpeg")
        for name in ("wheel_rate", "wheel_radius", "half_track"):
            val = getattr(self, name)
            if not (math.isfinite(val) and val > 0):
                raise SequenceError(f"robot bag {name} must be > 0, got {val}")


def enu_to_geodetic(positions: F64, origin: GeoOrigin = SYNTH_ORIGIN) -> F64:
    """(N,3) east/north/up metres about ``origin`` → (N,3) latitude, longitude (deg), height."""
    import pymap3d

    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    lat, lon, alt = pymap3d.enu2geodetic(p[:, 0], p[:, 1], p[:, 2], origin.latitude,
                                         origin.longitude, origin.altitude)
    return np.column_stack([lat, lon, alt]).astype(np.float64)


def wheel_speeds(seq: SyntheticSequence, t: F64, radius: float, half_track: float) -> F64:
    """(N,4) wheel angular speeds (rad/s, :data:`WHEEL_JOINTS` order) of the skid-steer base
    at times ``t``: left v − ω·c, right v + ω·c over the radius (central differences, 1 ms)."""
    h = 1e-3
    tau = seq.path_time(np.asarray(t, dtype=np.float64))  # where on the path (start, kidnap)
    x0, y0, yaw0 = seq.path.at(np.clip(tau - h, 0.0, None))
    x1, y1, yaw1 = seq.path.at(tau + h)
    dt = (tau + h) - np.clip(tau - h, 0.0, None)
    v = np.hypot(x1 - x0, y1 - y0) / dt
    w = np.angle(np.exp(1j * (yaw1 - yaw0))) / dt
    left, right = (v - w * half_track) / radius, (v + w * half_track) / radius
    return np.column_stack([left, left, right, right])


class RobotBagWriter(BagStereoWriter):
    """:class:`BagStereoWriter` plus the INS, wheel and TF messages of the robot bag."""

    def __init__(self, path: str | Path, options: RobotBagOptions) -> None:
        super().__init__(path, options.version,
                         storage=options.storage if options.version == "rosbag2" else None,
                         compression=options.compression,
                         compression_mode=options.compression_mode)
        if self.ros1 and "tf2_msgs/msg/TFMessage" not in self.typestore.types:
            from rosbags.typesys import get_types_from_msg

            # rosbags' Noetic store lacks tf2_msgs; its ROS 1 definition is one line
            self.typestore.register(get_types_from_msg(
                "geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))

    def navsat_fix(self, topic: str, stamp_ns: int, lla: F64, sigmas_enu: F64,
                   frame_id: str = "base_link") -> None:
        """A ``sensor_msgs/NavSatFix`` with an RTK (GBAS) fix and a diagonal covariance."""
        types = self.typestore.types
        status = types["sensor_msgs/msg/NavSatStatus"](_STATUS_GBAS_FIX, _SERVICE_GPS)
        cov = np.diag(np.asarray(sigmas_enu, dtype=np.float64) ** 2).reshape(-1)
        msgtype = "sensor_msgs/msg/NavSatFix"
        msg = types[msgtype](self.header(stamp_ns, frame_id), status, float(lla[0]),
                             float(lla[1]), float(lla[2]), cov, _COVARIANCE_DIAGONAL_KNOWN)
        self.write(topic, msgtype, stamp_ns, msg)

    def imu_orientation(self, topic: str, stamp_ns: int, quat_xyzw: F64, sigmas_rpy: F64,
                        frame_id: str = "base_link") -> None:
        """A ``sensor_msgs/Imu`` carrying only the orientation (the rest marked not provided)."""
        types = self.typestore.types
        q = types["geometry_msgs/msg/Quaternion"](*(float(v) for v in quat_xyzw))
        zero = types["geometry_msgs/msg/Vector3"](0.0, 0.0, 0.0)
        none = np.zeros(9)
        none[0] = -1.0
        cov = np.diag(np.asarray(sigmas_rpy, dtype=np.float64) ** 2).reshape(-1)
        msgtype = "sensor_msgs/msg/Imu"
        msg = types[msgtype](self.header(stamp_ns, frame_id), q, cov, zero, none, zero,
                             none.copy())
        self.write(topic, msgtype, stamp_ns, msg)

    def joint_state(self, topic: str, stamp_ns: int, names: tuple[str, ...], position: F64,
                    velocity: F64) -> None:
        """A ``sensor_msgs/JointState`` (no effort)."""
        msgtype = "sensor_msgs/msg/JointState"
        msg = self.typestore.types[msgtype](
            self.header(stamp_ns, ""), list(names), np.asarray(position, dtype=np.float64),
            np.asarray(velocity, dtype=np.float64), np.zeros(0))
        self.write(topic, msgtype, stamp_ns, msg)

    def tf(self, topic: str, stamp_ns: int, edges: list[tuple[str, str, F64]]) -> None:
        """A ``tf2_msgs/TFMessage`` of (parent, child, 4×4 pose of child in parent) edges."""
        types = self.typestore.types
        out = []
        for parent, child, mat in edges:
            x, y, z = (float(v) for v in mat[:3, 3])
            qx, qy, qz, qw = (float(v) for v in Rotation.from_matrix(mat[:3, :3]).as_quat())
            tr = types["geometry_msgs/msg/Transform"](
                types["geometry_msgs/msg/Vector3"](x, y, z),
                types["geometry_msgs/msg/Quaternion"](qx, qy, qz, qw))
            out.append(types["geometry_msgs/msg/TransformStamped"](
                self.header(stamp_ns, parent), child, tr))
        msgtype = "tf2_msgs/msg/TFMessage"
        self.write(topic, msgtype, stamp_ns, types[msgtype](out))


def _ins_base(seq: SyntheticSequence) -> F64:
    """(N,4,4) INS base poses: the synthetic INS of the left camera back through the mount."""
    return seq.ins.matrices() @ np.linalg.inv(seq.mount.T_base_cleft())


def _write_ins(bag: RobotBagWriter, seq: SyntheticSequence, origin: GeoOrigin) -> int:
    """NavSatFix, Imu and ``/tf`` map → base_link at every INS sample; returns the count."""
    base = _ins_base(seq)
    lla = enu_to_geodetic(base[:, :3, 3], origin)
    quats = Rotation.from_matrix(base[:, :3, :3]).as_quat()
    sig = InsNoise(tau=seq.config.ins_tau).sigmas()
    for k, ns in enumerate(seconds_to_ns(seq.ins.timestamps).tolist()):
        bag.navsat_fix(ROBOT_TOPICS["fix"], ns, lla[k], sig[:3])
        bag.imu_orientation(ROBOT_TOPICS["imu"], ns, quats[k], sig[3:])
        bag.tf(ROBOT_TOPICS["tf"], ns, [("map", "base_link", base[k])])
    return int(base.shape[0])


def _write_wheels(bag: RobotBagWriter, seq: SyntheticSequence, opts: RobotBagOptions) -> None:
    """JointState of the four wheels at ``opts.wheel_rate`` over the sequence."""
    end = float(seq.path.timestamps[-1])
    t = np.arange(0.0, end + 1e-9, 1.0 / opts.wheel_rate)
    vel = wheel_speeds(seq, t, opts.wheel_radius, opts.half_track)
    dt = np.diff(t, prepend=t[:1])
    pos = np.cumsum(vel * dt[:, None], axis=0)  # rectangle rule: angles, not exact truth
    for k, ns in enumerate(seconds_to_ns(t).tolist()):
        bag.joint_state(ROBOT_TOPICS["wheels"], ns, WHEEL_JOINTS, pos[k], vel[k])


def _write_static(bag: RobotBagWriter, seq: SyntheticSequence, camera: StereoCamera) -> None:
    """``/tf_static``: base_link → cam0 (the mount) and cam0 → cam1 (the given baseline)."""
    right = np.eye(4)
    right[0, 3] = camera.baseline
    bag.tf(ROBOT_TOPICS["tf_static"], 0, [("base_link", "cam0", seq.mount.T_base_cleft()),
                                          ("cam0", "cam1", right)])


def _write_truth(bag: RobotBagWriter, truth: Trajectory) -> None:
    """Exact left-camera poses as PoseStamped ``/ground_truth``."""
    for ns, p, q in zip(seconds_to_ns(truth.timestamps).tolist(), truth.positions,
                        truth.quaternions, strict=True):
        bag.pose(ROBOT_TOPICS["gt"], ns, p, q)


def _image_topics(opts: RobotBagOptions) -> tuple[str, str]:
    """Left and right image topics (image_transport's ``/compressed`` when compressed)."""
    suffix = "/compressed" if opts.image_format else ""
    return ROBOT_TOPICS["left"] + suffix, ROBOT_TOPICS["right"] + suffix


def write_robot_bag(seq: SyntheticSequence, path: str | Path, options: RobotBagOptions,
                    on_frame: Callable[[], None] | None = None) -> Path:
    """Write ``seq`` as the robot's bag at ``path`` (topics in the module docstring); calls
    ``on_frame()`` after each stereo pair. Returns ``path``."""
    path = Path(path)
    cam = seq.camera  # the given calibration, as SLAM is told
    left_topic, right_topic = _image_topics(options)
    n = 0
    with RobotBagWriter(path, options) as bag:
        _write_static(bag, seq, cam)
        n_ins = _write_ins(bag, seq, options.origin)
        _write_wheels(bag, seq, options)
        if seq.ground_truth is not None:
            _write_truth(bag, seq.ground_truth)
        for frame in seq:
            ns = int(seconds_to_ns(np.array([frame.timestamp]))[0])
            for topic, img, fid in ((left_topic, frame.left, "cam0"),
                                    (right_topic, frame.right, "cam1")):
                if options.image_format:
                    bag.compressed(topic, ns, img, options.image_format, frame_id=fid)
                else:
                    bag.image(topic, ns, img, frame_id=fid)
            bag.camera_info(ROBOT_TOPICS["left_info"], ns, cam, right=False, frame_id="cam0")
            bag.camera_info(ROBOT_TOPICS["right_info"], ns, cam, right=True, frame_id="cam1")
            n += 1
            if on_frame is not None:
                on_frame()
    if not n:
        raise SequenceError(f"{seq.uri}: sequence yielded no frames; bag {path} is empty")
    log.info("wrote %d stereo frames and %d INS fixes to %s", n, n_ins, path)
    return path
