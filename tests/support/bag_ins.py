"""Tiny hand-made stereo bags with INS topics (NavSatFix, Imu, /tf_static) for the INS tests
and the bad-input corpus: no rendering, a few 320×240 noise frames."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from vslam.camera import StereoCamera
from vslam.io.writers import BagStereoWriter

__all__ = ["CAM", "write_ins_bag"]

#: 320×240: the SLAM's default pyramid (8 levels at 1.2) needs >= 240 px per side, so a run
#: gets past the images to what the case is about.
CAM = StereoCamera(fx=200.0, fy=200.0, cx=159.5, cy=119.5, baseline=0.3, width=320, height=240)
_IMG = np.random.default_rng(7).integers(0, 256, (240, 320), dtype=np.uint8)


def write_ins_bag(path: Path, fixes: Sequence[str] = ("/ins/fix",), imus: Sequence[str] = (
        "/ins/imu",), status: int = 2, frames: int = 4) -> Path:
    """A rosbag2 with a stereo pair, CameraInfo, and per frame one NavSatFix on each of
    ``fixes`` (status ``status``: −1 = no fix; 1e-5° east steps from 60° N 25° E) and one
    identity-orientation Imu on each of ``imus``. No /tf_static. Returns ``path``."""
    with BagStereoWriter(path, "rosbag2") as bag:
        t = bag.typestore.types
        for i in range(frames):
            ns = 1_000_000_000 + i * 50_000_000
            bag.image("/cam0/image_raw", ns, _IMG, frame_id="cam0")
            bag.image("/cam1/image_raw", ns, _IMG, frame_id="cam1")
            bag.camera_info("/cam0/camera_info", ns, CAM, right=False, frame_id="cam0")
            bag.camera_info("/cam1/camera_info", ns, CAM, right=True, frame_id="cam1")
            for topic in fixes:
                fix = t["sensor_msgs/msg/NavSatFix"](
                    bag.header(ns, "base_link"), t["sensor_msgs/msg/NavSatStatus"](status, 1),
                    60.0, 25.0 + 1e-5 * i, 100.0, np.zeros(9), 0)
                bag.write(topic, "sensor_msgs/msg/NavSatFix", ns, fix)
            for topic in imus:
                v0 = t["geometry_msgs/msg/Vector3"](0.0, 0.0, 0.0)
                imu = t["sensor_msgs/msg/Imu"](
                    bag.header(ns, "base_link"),
                    t["geometry_msgs/msg/Quaternion"](0.0, 0.0, 0.0, 1.0), np.zeros(9), v0,
                    np.zeros(9), v0, np.zeros(9))
                bag.write(topic, "sensor_msgs/msg/Imu", ns, imu)
    return path
