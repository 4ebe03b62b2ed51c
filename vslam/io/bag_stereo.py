"""Stereo replay from ROS bags: ``bag:PATH?left=T&right=T&gt=T&calib=FILE&tol=0.005``.

ROS 1 ``.bag``, ROS 2 folders / ``.db3`` / ``.mcap`` through rosbags' ``AnyReader``. Images:
``sensor_msgs/Image`` (mono8, mono16, bgr8, rgb8, bgra8, rgba8, bayer_*8) and
``CompressedImage`` (``cv2.imdecode``). Left/right are paired by ``header.stamp`` (mutual
nearest within ``tol`` seconds); unpaired frames are dropped, counted (``skipped_frames`` for
left, ``unpaired_right``) and logged. Calibration, in order: ``calib=FILE`` (ORB-SLAM3 settings
or Kalibr camchain), ``left_info=``/``right_info=`` topics, or the ``camera_info`` topics next to
the image topics; for ``image_rect*`` topics (already rectified by image_proc) only the
CameraInfo's ``P`` is used, as ROS does, so they are not undistorted and rectified again.
Ground truth (the left camera's pose) via ``vslam.io.bag_poses`` from
``gt=TOPIC`` (``gt_orientation=TOPIC`` for NavSatFix), or a pose topic whose name says ground
truth; ``gt=none`` disables it. The INS (``ins``, what ``vslam run`` scores against, as the
paper did) via ``vslam.io.bag_ins``: the one NavSatFix topic with its Imu orientation and the
``/tf_static`` lever arm to the left camera, or ``ins=TOPIC&ins_orientation=TOPIC``;
``ins=none`` disables it.

Opening makes one pass over the image topics reading only the raw header stamps (no image
decoding), so ``len()`` is exact; iteration decodes lazily and holds only pairs whose partner
has not arrived yet.
"""

from __future__ import annotations

import logging
import re
import struct
from collections.abc import Iterator
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from vslam.camera import StereoCamera, StereoFrame
from vslam.errors import CalibrationError, InputFileError, SequenceError, VslamError
from vslam.io.calibration import Rectification, StereoRig, read_calibration, rectify
from vslam.io.camera_info import from_camera_info, from_rectified_camera_info
from vslam.io.euroc import pair_stamps
from vslam.io.sequences import (
    BaseSequence,
    SequenceSpec,
    check_tolerance,
    first_non_increasing,
    ns_to_seconds,
    to_gray_u8,
)
from vslam.trajectory import Trajectory

__all__ = [
    "IMAGE_TYPES",
    "BagStereoSequence",
    "choose_stereo_topics",
    "decode_image",
    "is_rectified_topic",
    "read_ground_truth",
]

log = logging.getLogger(__name__)

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
_INFO = "sensor_msgs/msg/CameraInfo"
_GT_NAME = re.compile(r"ground_?truth|groundtruth|(^|/)gt($|/|_)|vicon|mocap", re.IGNORECASE)
# ROS bayer_XXXX8 → OpenCV code (OpenCV names the pattern by the 2nd row/col, as cv_bridge does)
_BAYER = {
    "bayer_rggb8": "COLOR_BayerBG2GRAY",
    "bayer_bggr8": "COLOR_BayerRG2GRAY",
    "bayer_gbrg8": "COLOR_BayerGR2GRAY",
    "bayer_grbg8": "COLOR_BayerGB2GRAY",
}
_COLOR = {"bgr8": "COLOR_BGR2GRAY", "rgb8": "COLOR_RGB2GRAY", "bgra8": "COLOR_BGRA2GRAY",
          "rgba8": "COLOR_RGBA2GRAY"}
SUPPORTED_ENCODINGS = ("mono8", "8UC1", "mono16", "16UC1", *_COLOR, *_BAYER)


def decode_image(msg: Any, msgtype: str, where: str) -> NDArray[np.uint8] | None:
    """uint8 grayscale of an Image/CompressedImage message; None if undecodable data.

    Raises SequenceError naming ``where`` (bag#topic) for an unsupported encoding. mono16 is
    scaled by 1/256 (12-bit or less data warned once per ``where``).
    """
    import cv2

    if msgtype.endswith("CompressedImage"):
        buf = np.frombuffer(bytes(msg.data), dtype=np.uint8) if len(msg.data) else None
        img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED) if buf is not None else None
        return None if img is None else to_gray_u8(img, where)
    enc = str(msg.encoding)
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.asarray(msg.data, dtype=np.uint8)
    if enc not in SUPPORTED_ENCODINGS:
        raise SequenceError(
            f"{where}: unsupported image encoding {enc!r}: expected one of "
            f"{', '.join(SUPPORTED_ENCODINGS)}"
        )
    if h <= 0 or w <= 0 or step <= 0 or data.size < h * step:
        return None
    rows = data[: h * step].reshape(h, step)
    if enc in ("mono8", "8UC1"):
        return np.ascontiguousarray(rows[:, :w])
    if enc in ("mono16", "16UC1"):
        dt = np.dtype(">u2" if msg.is_bigendian else "<u2")
        img16 = rows[:, : 2 * w].copy().view(dt).reshape(h, w).astype(np.uint16)
        return to_gray_u8(img16, where)
    if enc in _COLOR:
        ch = 4 if enc.endswith("a8") else 3
        img = np.ascontiguousarray(rows[:, : ch * w]).reshape(h, w, ch)
        return cv2.cvtColor(img, getattr(cv2, _COLOR[enc]))
    return cv2.cvtColor(np.ascontiguousarray(rows[:, :w]), getattr(cv2, _BAYER[enc]))


def is_rectified_topic(topic: str) -> bool:
    """True for image_proc's rectified outputs (``…/image_rect``, ``image_rect_color``, …,
    also ``…/compressed``): their CameraInfo's K, D, R describe the raw camera."""
    name = topic.removesuffix("/compressed").rstrip("/").rsplit("/", 1)[-1]
    return name.lower().startswith("image_rect")


def _pair_key(topic: str) -> tuple[str, int] | None:
    """('pattern', side) if a topic name says left (0) or right (1), else None."""
    for pat, side_of in ((r"left", 0), (r"right", 1)):
        if re.search(pat, topic, re.IGNORECASE):
            return re.sub(pat, "*", topic, flags=re.IGNORECASE), side_of
    m = re.search(r"(cam(?:era)?_?|image_|infra)([0-3])", topic, re.IGNORECASE)
    if m:
        digit = int(m.group(2))
        key = topic[: m.start(2)] + "*" + topic[m.end(2):]
        if m.group(1).lower() == "infra":  # RealSense: infra1 = left, infra2 = right
            return (f"{key}|0", digit - 1) if digit in (1, 2) else None
        return f"{key}|{digit // 2}", digit % 2  # cam0/cam1, KITTI-like image_2/image_3
    return None


def choose_stereo_topics(image_topics: list[str], where: str) -> tuple[str, str]:
    """The one obvious (left, right) pair among image topics, else SequenceError listing them.

    Two image topics whose names do not make such a pair are a guess (taken in name order;
    colour + depth would pass): it is warned, naming both."""
    groups: dict[str, dict[int, str]] = {}
    for t in image_topics:
        key = _pair_key(t)
        if key is not None:
            groups.setdefault(key[0], {})[key[1]] = t
    pairs = [(g[0], g[1]) for g in groups.values() if 0 in g and 1 in g]
    if len(pairs) != 1 and len(image_topics) == 2:
        a, b = sorted(image_topics)
        pairs = [(a, b)]
        log.warning("%s: the two image topics' names do not make a left/right or "
                    "camera-number pair; guessing left=%s, right=%s by name order (check "
                    "them, or give left=TOPIC&right=TOPIC)", where, a, b)
    if len(pairs) == 1:
        return pairs[0]
    raise SequenceError(
        f"{where}: cannot choose the stereo pair; give left=TOPIC&right=TOPIC. Image topics: "
        f"{', '.join(sorted(image_topics)) or 'none'}"
    )


def _header_stamp_ns(raw: bytes | memoryview, is2: bool) -> int:
    """header.stamp of a serialised Image/CompressedImage without deserialising the image."""
    if is2:  # CDR: 4-byte encapsulation (byte 1: 0 = big, 1 = little endian), int32, uint32
        fmt = "<iI" if raw[1] == 1 else ">iI"
        sec, nsec = struct.unpack_from(fmt, raw, 4)
    else:  # ROS 1: uint32 seq, uint32 sec, uint32 nsec
        sec, nsec = struct.unpack_from("<II", raw, 4)
    return int(sec) * 1_000_000_000 + int(nsec)


def _open_reader(path: Path) -> Any:
    """An opened AnyReader; InputFileError when missing, SequenceError when unreadable."""
    from vslam.io.bag_poses import open_reader

    try:
        return open_reader(path)
    except InputFileError:
        raise
    except VslamError as err:
        raise SequenceError(str(err)) from err


def read_ground_truth(
    path: str | Path, topic: str, orientation_topic: str | None = None
) -> Trajectory:
    """Ground-truth trajectory of one bag topic (delegates to ``vslam.io.bag_poses``)."""
    from vslam.io.bag_poses import read_bag_trajectory

    try:
        return read_bag_trajectory(Path(path), topic, orientation_topic)
    except VslamError:
        raise
    except Exception as err:  # backend errors → one line naming the bag
        raise SequenceError(f"{path}#{topic}: cannot read ground truth: {err}") from err


class BagStereoSequence(BaseSequence):
    """Rectified stereo frames replayed from a ROS bag (see module docstring for options)."""

    OPTIONS: ClassVar[frozenset[str]] = frozenset(
        {"left", "right", "gt", "gt_orientation", "calib", "tol", "left_info", "right_info",
         "ins", "ins_orientation"}
    )

    def __init__(
        self, path: str | Path, uri: str = "", *, left: str | None = None,
        right: str | None = None, gt: str | None = None, gt_orientation: str | None = None,
        calib: str | Path | None = None, tol: float = 0.005, left_info: str | None = None,
        right_info: str | None = None, ins: str | None = None,
        ins_orientation: str | None = None,
    ) -> None:
        self.path = Path(path)
        tol = check_tolerance(tol, uri or f"bag:{self.path}")
        self._reader = _open_reader(self.path)
        try:
            self._setup(uri, left, right, gt, gt_orientation, calib, tol, left_info, right_info)
            self._setup_ins(ins, ins_orientation)
        except BaseException:
            self._reader.close()
            raise

    # ------------------------------------------------------------------ opening
    def _setup(
        self, uri: str, left: str | None, right: str | None, gt: str | None,
        gt_orientation: str | None, calib: str | Path | None, tol: float,
        left_info: str | None, right_info: str | None,
    ) -> None:
        from vslam.io.bag_poses import topic_table

        reader = self._reader
        #: (topic, type, messages) of every topic, for ``vslam info``
        self.topics: list[tuple[str, str, int]] = topic_table(reader)
        self.gt_topic: str | None = None
        types: dict[str, str] = {}
        for c in reader.connections:
            types.setdefault(c.topic, c.msgtype)
        self._types = types
        calibration: StereoRig | StereoCamera | None = None
        if calib:
            calibration = read_calibration(Path(calib).expanduser())
        left, right = self._image_topics(left, right, calibration)
        self.left_topic, self.right_topic = left, right
        if calibration is None:
            calibration = self._calibration_from_info(left, right, left_info, right_info)
        elif (isinstance(calibration, StereoRig) and not calibration.is_rectified()
              and (is_rectified_topic(left) or is_rectified_topic(right))):
            log.warning("%s: %s / %s look already rectified (image_rect*) but calib=%s is a "
                        "raw rig: the images are undistorted and rectified again; give a "
                        "rectified calibration (or the image_raw topics)", self.path, left,
                        right, calib)
        stamps, first = self._scan_stamps()
        #: ``header.frame_id`` of the left images (the INS lever arm ends there)
        self.left_frame = str(first[left].header.frame_id).lstrip("/")
        camera = self._camera(calibration, first)
        tol_ns = round(tol * 1e9)
        ls, rs = stamps[left], stamps[right]
        li, ri = pair_stamps(ls, rs, tol_ns)
        ground_truth = self._ground_truth(gt, gt_orientation, types)
        super().__init__(uri or f"bag:{self.path}", camera, ground_truth)
        self.calibration = calibration
        self.tolerance = tol
        self._ns_left = ls[li]
        self._ns_right = rs[ri]
        unpaired_left = int(ls.size - li.size)
        self.unpaired_right = int(rs.size - ri.size)
        for _ in range(unpaired_left):
            self._skip("no right frame within tolerance")
        if unpaired_left or self.unpaired_right:
            log.warning("%s: %d left and %d right frame(s) have no partner within %g s and "
                        "are dropped", self.uri, unpaired_left, self.unpaired_right, tol)
        if not li.size:
            raise SequenceError(f"{self.path}: no left/right pair within {tol} s "
                                f"({left}: {ls.size} images, {right}: {rs.size} images)")

    def _image_topics(self, left: str | None, right: str | None,
                      calibration: StereoRig | StereoCamera | None) -> tuple[str, str]:
        """The (left, right) image topics: given, named by a Kalibr camchain, or the one
        obvious pair; each must exist and be an image."""
        where, types = str(self.path), self._types
        image_topics = [t for t, m in types.items() if m in IMAGE_TYPES]
        if left is None or right is None:
            if isinstance(calibration, StereoRig) and calibration.topics and all(
                    t in types for t in calibration.topics):
                left, right = left or calibration.topics[0], right or calibration.topics[1]
            else:
                left, right = choose_stereo_topics(image_topics, where)
        for side, topic in (("left", left), ("right", right)):
            if topic not in types:
                raise SequenceError(
                    f"{where}: no {side} image topic {topic!r}; image topics: "
                    f"{', '.join(sorted(image_topics)) or 'none'}"
                )
            if types[topic] not in IMAGE_TYPES:
                raise SequenceError(f"{where}: {side} topic {topic} is {types[topic]}, "
                                    "not an image")
        if left == right:
            raise SequenceError(f"{where}: left and right are both {left}: expected two "
                                "image topics, one per camera")
        return left, right

    def _camera(self, calibration: StereoRig | StereoCamera, first: dict[str, Any]
                ) -> StereoCamera:
        """The rectified camera; sets ``rectification``. The first images must decode and
        match each other and the calibration in size."""
        where, left, right = str(self.path), self.left_topic, self.right_topic
        first_imgs = {}
        for topic in (left, right):
            img = decode_image(first[topic], self._types[topic], f"{where}#{topic}")
            if img is None:
                raise SequenceError(f"{where}#{topic}: first image cannot be decoded")
            first_imgs[topic] = img
        h, w = first_imgs[left].shape
        if first_imgs[right].shape != (h, w):
            raise SequenceError(f"{where}: left images are {w}x{h}, right "
                                f"{first_imgs[right].shape[1]}x{first_imgs[right].shape[0]}")
        if isinstance(calibration, StereoCamera):
            camera, self.rectification = calibration, Rectification(np.eye(3))
            size = (camera.width, camera.height)
        else:
            camera, self.rectification = rectify(calibration)
            size = (calibration.width, calibration.height)
        if size != (w, h):
            raise CalibrationError(
                f"{where}: calibration is for {size[0]}x{size[1]} images but {left} has {w}x{h}"
            )
        return camera

    def _setup_ins(self, ins: str | None, orientation: str | None) -> None:
        """``ins`` / ``ins_topic``: the bag's INS as left-camera poses (see ``bag_ins``)."""
        from vslam.io.bag_ins import find_ins_topics, read_ins_trajectory

        #: the INS as the left camera's trajectory in local ENU (None: the bag has no INS)
        self.ins: Trajectory | None = None
        self.ins_topic: str | None = None
        self.ins_orientation_topic: str | None = None
        picked = find_ins_topics(str(self.path), self._types, ins, orientation, self._reader)
        if picked is not None:
            self.ins = read_ins_trajectory(self.path, picked[0], picked[1], self.left_frame,
                                           reader=self._reader)
            self.ins_topic, self.ins_orientation_topic = picked

    def _calibration_from_info(
        self, left: str, right: str, left_info: str | None, right_info: str | None
    ) -> StereoRig:
        where = str(self.path)
        infos = []
        for topic, given in ((left, left_info), (right, right_info)):
            cand = given or topic.rsplit("/", 1)[0] + "/camera_info"
            beside = topic.removesuffix("/compressed").rsplit("/", 1)[0] + "/camera_info"
            if not given and self._types.get(cand) != _INFO and self._types.get(beside) == _INFO:
                cand = beside  # image_transport: /cam/image_raw/compressed, /cam/camera_info
            if self._types.get(cand) != _INFO:
                found = sorted(t for t, m in self._types.items() if m == _INFO)
                raise SequenceError(
                    f"{where}: no calibration for {topic}: expected CameraInfo topic {cand} "
                    f"(found: {', '.join(found) or 'none'}); or give calib=FILE "
                    "(ORB-SLAM3 settings or Kalibr camchain)"
                )
            infos.append(cand)
        if infos[0] == infos[1]:
            raise SequenceError(
                f"{where}: {left} and {right} would both be calibrated by {infos[0]}: expected "
                "one camera_info topic per camera (give left_info=TOPIC&right_info=TOPIC or "
                "calib=FILE)"
            )
        msgs = []
        for topic in infos:
            conns = [c for c in self._reader.connections if c.topic == topic]
            try:
                conn, _, raw = next(iter(self._reader.messages(connections=conns)))
                msgs.append(self._reader.deserialize(raw, conn.msgtype))
            except StopIteration as err:
                raise SequenceError(f"{where}#{topic}: CameraInfo topic has no messages") from err
            except VslamError:
                raise
            except Exception as err:
                raise SequenceError(f"{where}#{topic}: cannot read CameraInfo "
                                    f"(truncated or corrupt bag?): {err}") from err
        source = f"{where}#{infos[0]},{infos[1]}"
        rect = [is_rectified_topic(t) for t in (left, right)]
        if rect[0] != rect[1]:
            raise SequenceError(
                f"{where}: {left if rect[0] else right} is rectified (image_rect*) but "
                f"{right if rect[0] else left} is not: expected both raw or both rectified"
            )
        if rect[0]:
            log.info("%s: %s and %s are rectified images: the camera is their CameraInfo's P "
                     "alone (K, D, R are the raw camera's and are not applied again)", where,
                     left, right)
            return from_rectified_camera_info(msgs[0], msgs[1], source=source)
        return from_camera_info(msgs[0], msgs[1], source=source)

    def _scan_stamps(self) -> tuple[dict[str, NDArray[np.int64]], dict[str, Any]]:
        """Header stamps of both image topics (raw bytes only) and their first messages."""
        where = str(self.path)
        topics = (self.left_topic, self.right_topic)
        conns = [c for c in self._reader.connections if c.topic in topics]
        is2 = bool(self._reader.is2)
        out: dict[str, list[int]] = {t: [] for t in topics}
        first: dict[str, Any] = {}
        try:
            for conn, _, raw in self._reader.messages(connections=conns):
                out[conn.topic].append(_header_stamp_ns(raw, is2))
                if conn.topic not in first:
                    first[conn.topic] = self._reader.deserialize(raw, conn.msgtype)
        except VslamError:
            raise
        except Exception as err:
            raise SequenceError(f"{where}: cannot read image messages (truncated or corrupt "
                                f"bag?): {err}") from err
        arrays = {}
        for topic in topics:
            arr = np.asarray(out[topic], dtype=np.int64)
            if arr.size == 0:
                raise SequenceError(f"{where}#{topic}: image topic has no messages")
            if (i := first_non_increasing(arr)) is not None:
                raise SequenceError(
                    f"{where}#{topic}: header stamps not strictly increasing at message {i + 1} "
                    f"({arr[i]} ns after {arr[i - 1]} ns)"
                )
            arrays[topic] = arr
        return arrays, first

    def _ground_truth(
        self, gt: str | None, gt_orientation: str | None, types: dict[str, str]
    ) -> Trajectory | None:
        if gt is not None and gt.lower() == "none":
            return None
        if gt is None:
            from vslam.io.bag_poses import POSE_MSGTYPES

            cands = [t for t, m in types.items() if m in POSE_MSGTYPES and _GT_NAME.search(t)]
            if len(cands) != 1:
                return None
            gt = cands[0]
            log.info("%s: using %s as ground truth", self.path, gt)
        traj = read_ground_truth(self.path, gt, gt_orientation)
        self.gt_topic = gt
        return traj

    @classmethod
    def from_spec(cls, spec: SequenceSpec) -> BagStereoSequence:
        """Open ``bag:PATH?…`` (options in the module docstring)."""
        spec.check_params(cls.OPTIONS)
        p = dict(spec.params)
        tol = check_tolerance(p.pop("tol", 0.005), spec.uri)
        return cls(spec.path(), uri=spec.uri, tol=tol, **p)

    # ------------------------------------------------------------------ reading
    def __len__(self) -> int:
        return int(self._ns_left.size)

    def timestamps(self) -> NDArray[np.float64]:
        """Left header stamps (s) of the paired frames."""
        return ns_to_seconds(self._ns_left)

    def close(self) -> None:
        """Close the bag."""
        self._reader.close()

    def _frames(self) -> Iterator[StereoFrame]:
        where = str(self.path)
        left_idx = {int(n): k for k, n in enumerate(self._ns_left.tolist())}
        right_idx = {int(n): k for k, n in enumerate(self._ns_right.tolist())}
        conns = [c for c in self._reader.connections
                 if c.topic in (self.left_topic, self.right_topic)]
        is2 = bool(self._reader.is2)
        pending: dict[int, list[NDArray[np.uint8] | bool | None]] = {}
        next_k = 0
        n = len(self)
        stamps = ns_to_seconds(self._ns_left)
        try:
            for conn, _, raw in self._reader.messages(connections=conns):
                stamp = _header_stamp_ns(raw, is2)
                side = 0 if conn.topic == self.left_topic else 1
                k = (left_idx if side == 0 else right_idx).get(stamp)
                if k is None or k < next_k:
                    continue
                msg = self._reader.deserialize(raw, conn.msgtype)
                img = decode_image(msg, conn.msgtype, f"{where}#{conn.topic}")
                slot = pending.setdefault(k, [False, False])
                slot[side] = img if img is not None else None
                while next_k < n and next_k in pending and all(
                        v is not False for v in pending[next_k]):
                    lft, rgt = pending.pop(next_k)
                    if lft is None or rgt is None:
                        self._skip("undecodable image", f"pair {next_k}")
                    else:
                        assert isinstance(lft, np.ndarray) and isinstance(rgt, np.ndarray)
                        if lft.shape != rgt.shape or lft.shape != (
                                self.rig_size[1], self.rig_size[0]):
                            self._skip("wrong image size", f"pair {next_k}")
                        else:
                            lr, rr = self.rectification.apply(lft, rgt)
                            yield StereoFrame(float(stamps[next_k]), lr, rr, next_k)
                    next_k += 1
        except VslamError:
            raise
        except Exception as err:
            raise SequenceError(f"{where}: cannot read image messages (truncated or corrupt "
                                f"bag?): {err}") from err
        for _ in range(n - next_k):
            self._skip("message vanished")

    @property
    def rig_size(self) -> tuple[int, int]:
        """(width, height) of the raw images."""
        cal = self.calibration
        return (cal.width, cal.height)
