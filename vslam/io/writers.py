"""Write any StereoSequence to disk as an EuRoC/ASL folder or a ROS 1 / ROS 2 bag.

Both formats describe the frames as already rectified (zero distortion, identity rotation,
right camera at +baseline along x), so the readers in this package read them back without a
remap: images bit-identical, stamps to the nanosecond, camera to 1e-9, ground truth equal.
``BagStereoWriter`` is the small bag-building helper behind ``write_rosbag`` (tests use it to
craft bags with other encodings).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from vslam.camera import StereoCamera
from vslam.errors import SequenceError
from vslam.io.sequences import seconds_to_ns
from vslam.sequence import StereoSequence
from vslam.trajectory import Trajectory

__all__ = [
    "BAG_COMPRESSION",
    "COMPRESSION_MODES",
    "DEFAULT_TOPICS",
    "BagStereoWriter",
    "check_bag_compression",
    "write_euroc",
    "write_rosbag",
]

log = logging.getLogger(__name__)

#: Topics written by ``write_rosbag`` (and found by default by the bag reader).
DEFAULT_TOPICS = {
    "left": "/cam0/image_raw",
    "right": "/cam1/image_raw",
    "left_info": "/cam0/camera_info",
    "right_info": "/cam1/camera_info",
    "gt": "/ground_truth",
}


# ---------------------------------------------------------------------------- EuRoC


def _matrix_yaml(mat: NDArray[np.float64]) -> str:
    rows = [", ".join(repr(float(v)) for v in row) for row in mat]
    body = ",\n         ".join(rows)
    return f"  cols: 4\n  rows: 4\n  data: [{body}]\n"


def _sensor_yaml(camera: StereoCamera, t_bs: NDArray[np.float64], rate: float,
                 comment: str) -> str:
    c = camera
    return (
        "%YAML:1.0\n"
        f"# written by vslam-workbench: rectified {comment}, zero distortion\n"
        "sensor_type: camera\n"
        f"comment: {comment}\n"
        "T_BS:\n" + _matrix_yaml(t_bs) +
        f"rate_hz: {rate!r}\n"
        f"resolution: [{c.width}, {c.height}]\n"
        "camera_model: pinhole\n"
        f"intrinsics: [{c.fx!r}, {c.fy!r}, {c.cx!r}, {c.cy!r}] #fu, fv, cu, cv\n"
        "distortion_model: radial-tangential\n"
        "distortion_coefficients: [0.0, 0.0, 0.0, 0.0]\n"
    )


def _pose_rows(traj: Trajectory, extra_zeros: int) -> list[str]:
    ns = seconds_to_ns(traj.timestamps)
    zeros = ",0.0" * extra_zeros
    out = []
    for n, p, q in zip(ns.tolist(), traj.positions.tolist(), traj.quaternions.tolist(),
                       strict=True):
        vals = (p[0], p[1], p[2], q[3], q[0], q[1], q[2])
        out.append(f"{n}," + ",".join(repr(float(v)) for v in vals) + zeros)
    return out


def write_euroc(sequence: StereoSequence, out_dir: str | Path) -> Path:
    """Write ``sequence`` as an ASL folder ``out_dir/mav0`` (PNG, data.csv, sensor.yaml, GT).

    The body frame is the rectified left camera (cam0 ``T_BS = I``, cam1 at +baseline on x);
    ground truth goes to ``state_groundtruth_estimate0/data.csv`` (velocities/biases zero).
    Returns ``out_dir``. Refuses to overwrite an existing ``mav0``.
    """
    import cv2

    out = Path(out_dir)
    mav0 = out / "mav0"
    if mav0.exists():
        raise SequenceError(f"{mav0}: exists already; choose an empty output folder")
    cam = sequence.camera
    dirs = [mav0 / "cam0" / "data", mav0 / "cam1" / "data"]
    for d in dirs:
        d.mkdir(parents=True)
    lines: list[str] = []
    stamps: list[float] = []
    for frame in sequence:
        ns = int(seconds_to_ns(np.array([frame.timestamp]))[0])
        name = f"{ns}.png"
        for d, img in zip(dirs, (frame.left, frame.right), strict=True):
            if not cv2.imwrite(str(d / name), img):
                raise SequenceError(f"{d / name}: cannot write image")
        lines.append(f"{ns},{name}")
        stamps.append(frame.timestamp)
    if not lines:
        raise SequenceError(f"{sequence.uri}: sequence yielded no frames; nothing written")
    rate = float(1.0 / np.median(np.diff(stamps))) if len(stamps) > 1 else 0.0
    t_b_c1 = np.eye(4)
    t_b_c1[0, 3] = cam.baseline
    for i, t_bs in ((0, np.eye(4)), (1, t_b_c1)):
        base = mav0 / f"cam{i}"
        (base / "data.csv").write_text("#timestamp [ns],filename\n" + "\n".join(lines) + "\n")
        (base / "sensor.yaml").write_text(_sensor_yaml(cam, t_bs, rate, f"cam{i}"))
    (mav0 / "body.yaml").write_text("%YAML:1.0\ncomment: rectified left camera is the body\n")
    gt = sequence.ground_truth
    if gt is not None and len(gt):
        gdir = mav0 / "state_groundtruth_estimate0"
        gdir.mkdir()
        header = ("#timestamp [ns],p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m],q_RS_w [],q_RS_x [],"
                  "q_RS_y [],q_RS_z [],v_RS_R_x [m s^-1],v_RS_R_y [m s^-1],v_RS_R_z [m s^-1],"
                  "b_w_RS_S_x [rad s^-1],b_w_RS_S_y [rad s^-1],b_w_RS_S_z [rad s^-1],"
                  "b_a_RS_S_x [m s^-2],b_a_RS_S_y [m s^-2],b_a_RS_S_z [m s^-2]")
        (gdir / "data.csv").write_text(header + "\n" + "\n".join(_pose_rows(gt, 9)) + "\n")
    log.info("wrote %d stereo frames to %s", len(lines), mav0)
    return out


# ---------------------------------------------------------------------------- rosbag


#: Bag compression each bag kind accepts (``none`` always).
BAG_COMPRESSION = {"rosbag1": ("none", "bz2", "lz4"), "rosbag2": ("none", "zstd")}
#: ROS 2 compression modes (``storage`` is MCAP's own chunk compression).
COMPRESSION_MODES = ("file", "message", "storage")


def check_bag_compression(version: str, storage: str | None, compression: str,
                          mode: str) -> None:
    """SequenceError naming the option when a compression does not fit the bag kind."""
    allowed = BAG_COMPRESSION.get(version, ("none",))
    if compression not in allowed:
        raise SequenceError(f"--compression {compression!r}: a {version} bag takes one of "
                            f"{', '.join(allowed)}")
    if storage not in (None, "sqlite3", "mcap"):
        raise SequenceError(f"--storage {storage!r}: expected sqlite3 or mcap")
    if compression != "none" and version == "rosbag2":
        if mode not in COMPRESSION_MODES:
            raise SequenceError(f"--compression-mode {mode!r}: expected one of "
                                f"{', '.join(COMPRESSION_MODES)}")
        if mode == "storage" and storage != "mcap":
            raise SequenceError("--compression-mode storage: only with MCAP storage "
                                "(--format mcap)")


class BagStereoWriter:
    """Context manager writing image / CameraInfo / pose messages to a new ROS 1 or ROS 2 bag.

    ``version="rosbag1"`` writes a ``.bag`` file, ``"rosbag2"`` a bag folder (MCAP storage when
    ``storage="mcap"`` or the path ends in ``.mcap``, else sqlite3). ``compression``: ROS 1
    ``bz2``/``lz4`` chunks; ROS 2 ``zstd`` per ``compression_mode`` (``file``, ``message``, or
    ``storage`` = MCAP chunk compression). Receive time = header stamp.
    """

    def __init__(self, path: str | Path, version: Literal["rosbag1", "rosbag2"], *,
                 storage: str | None = None, compression: str = "none",
                 compression_mode: str = "message") -> None:
        from rosbags.typesys import Stores, get_typestore

        self.path = Path(path)
        if self.path.exists():
            raise SequenceError(f"{self.path}: exists already; bags are never overwritten")
        check_bag_compression(version, storage, compression, compression_mode)
        if version == "rosbag1":
            from rosbags.rosbag1 import Writer as Writer1

            self.ros1 = True
            self.typestore = get_typestore(Stores.ROS1_NOETIC)
            self._writer: Any = Writer1(self.path)
            if compression != "none":
                self._writer.set_compression(getattr(Writer1.CompressionFormat,
                                                     compression.upper()))
        elif version == "rosbag2":
            from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer

            self.ros1 = False
            self.typestore = get_typestore(Stores.LATEST)
            mcap = storage == "mcap" or (storage is None and self.path.suffix.lower() == ".mcap")
            plugin = StoragePlugin.MCAP if mcap else StoragePlugin.SQLITE3
            self._writer = Writer(self.path, version=9, storage_plugin=plugin)
            if compression != "none":
                self._writer.set_compression(getattr(CompressionMode, compression_mode.upper()),
                                             CompressionFormat.ZSTD)
        else:
            raise SequenceError(f"bag version {version!r}: expected 'rosbag1' or 'rosbag2'")
        self._conns: dict[str, Any] = {}
        self._seq = 0

    def __enter__(self) -> BagStereoWriter:
        self._writer.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self._writer.close()

    def header(self, stamp_ns: int, frame_id: str) -> Any:
        """A ``std_msgs/Header`` for this bag's ROS version (ROS 1 adds a running ``seq``)."""
        types = self.typestore.types
        sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
        stamp = types["builtin_interfaces/msg/Time"](sec, nsec)
        self._seq += 1
        header = types["std_msgs/msg/Header"]
        return header(self._seq, stamp, frame_id) if self.ros1 else header(stamp, frame_id)

    def write(self, topic: str, msgtype: str, stamp_ns: int, msg: Any) -> None:
        """Serialise and write one message (adds the connection on first use)."""
        if topic not in self._conns:
            self._conns[topic] = self._writer.add_connection(topic, msgtype,
                                                             typestore=self.typestore)
        ts = self.typestore
        raw = ts.serialize_ros1(msg, msgtype) if self.ros1 else ts.serialize_cdr(msg, msgtype)
        self._writer.write(self._conns[topic], int(stamp_ns), raw)

    def image(self, topic: str, stamp_ns: int, img: NDArray[Any], encoding: str = "mono8",
              frame_id: str = "cam", receive_ns: int | None = None) -> None:
        """A ``sensor_msgs/Image``; ``img`` is (H,W) or (H,W,C), uint8 or uint16 (little end.).

        ``receive_ns`` (bag time) defaults to the header stamp.
        """
        arr = np.ascontiguousarray(img)
        h, w = arr.shape[:2]
        data = arr.view(np.uint8).reshape(-1)
        msgtype = "sensor_msgs/msg/Image"
        msg = self.typestore.types[msgtype](
            self.header(stamp_ns, frame_id), h, w, encoding, 0, int(arr.strides[0]), data)
        self.write(topic, msgtype, stamp_ns if receive_ns is None else receive_ns, msg)

    def compressed(self, topic: str, stamp_ns: int, img: NDArray[np.uint8], fmt: str = "png",
                   frame_id: str = "cam") -> None:
        """A ``sensor_msgs/CompressedImage`` (PNG or JPEG via cv2.imencode)."""
        import cv2

        ok, buf = cv2.imencode(f".{fmt}", img)
        if not ok:
            raise SequenceError(f"cannot encode image as {fmt}")
        msgtype = "sensor_msgs/msg/CompressedImage"
        msg = self.typestore.types[msgtype](self.header(stamp_ns, frame_id), fmt,
                                            buf.reshape(-1).astype(np.uint8))
        self.write(topic, msgtype, stamp_ns, msg)

    def camera_info(self, topic: str, stamp_ns: int, camera: StereoCamera, right: bool,
                    frame_id: str = "cam") -> None:
        """A rectified ``sensor_msgs/CameraInfo`` (D = 0, R = I, right P[0,3] = −fx·b)."""
        types = self.typestore.types
        k = camera.K
        p = np.zeros((3, 4))
        p[:, :3] = k
        if right:
            p[0, 3] = -camera.fx * camera.baseline
        roi = types["sensor_msgs/msg/RegionOfInterest"](0, 0, 0, 0, False)
        msgtype = "sensor_msgs/msg/CameraInfo"
        msg = types[msgtype](self.header(stamp_ns, frame_id), camera.height, camera.width,
                             "plumb_bob", np.zeros(5), k.reshape(-1), np.eye(3).reshape(-1),
                             p.reshape(-1), 0, 0, roi)
        self.write(topic, msgtype, stamp_ns, msg)

    def pose(self, topic: str, stamp_ns: int, position: NDArray[np.float64],
             quaternion_xyzw: NDArray[np.float64], frame_id: str = "world") -> None:
        """A ``geometry_msgs/PoseStamped``."""
        types = self.typestore.types
        x, y, z = (float(v) for v in position)
        qx, qy, qz, qw = (float(v) for v in quaternion_xyzw)
        pose = types["geometry_msgs/msg/Pose"](types["geometry_msgs/msg/Point"](x, y, z),
                                               types["geometry_msgs/msg/Quaternion"](qx, qy, qz,
                                                                                     qw))
        msgtype = "geometry_msgs/msg/PoseStamped"
        self.write(topic, msgtype, stamp_ns, types[msgtype](self.header(stamp_ns, frame_id),
                                                            pose))


def write_rosbag(
    sequence: StereoSequence, path: str | Path, version: Literal["rosbag1", "rosbag2"]
) -> Path:
    """Write ``sequence`` as a bag: mono8 ``/cam0/image_raw``, ``/cam1/image_raw``, a rectified
    ``CameraInfo`` per camera with each frame, and ``PoseStamped`` ``/ground_truth``."""
    path = Path(path)
    cam = sequence.camera
    n = 0
    with BagStereoWriter(path, version) as bag:
        gt = sequence.ground_truth
        if gt is not None and len(gt):
            for ns, p, q in zip(seconds_to_ns(gt.timestamps).tolist(), gt.positions,
                                gt.quaternions, strict=True):
                bag.pose(DEFAULT_TOPICS["gt"], ns, p, q)
        for frame in sequence:
            ns = int(seconds_to_ns(np.array([frame.timestamp]))[0])
            bag.image(DEFAULT_TOPICS["left"], ns, frame.left, frame_id="cam0")
            bag.image(DEFAULT_TOPICS["right"], ns, frame.right, frame_id="cam1")
            bag.camera_info(DEFAULT_TOPICS["left_info"], ns, cam, right=False, frame_id="cam0")
            bag.camera_info(DEFAULT_TOPICS["right_info"], ns, cam, right=True, frame_id="cam1")
            n += 1
    if not n:
        raise SequenceError(f"{sequence.uri}: sequence yielded no frames; bag {path} is empty")
    log.info("wrote %d stereo frames to %s", n, path)
    return path
