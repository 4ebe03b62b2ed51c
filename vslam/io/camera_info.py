"""Stereo rigs from a left/right ROS ``sensor_msgs/CameraInfo`` pair (ROS 1 or ROS 2 field
names): raw cameras with their given rectification, or already rectified topics (P only)."""

from __future__ import annotations

from typing import Any

import numpy as np

from vslam.errors import CalibrationError, FormatError
from vslam.io.calibration import (
    GivenRectification,
    StereoRig,
    normalise_distortion_model,
    rig_from_given,
    warn_implausible_baseline,
)

__all__ = ["from_camera_info", "from_rectified_camera_info"]


def _field(msg: Any, name: str) -> Any:
    """A CameraInfo field by its ROS 2 (lower-case) or ROS 1 (upper-case) name."""
    for n in (name.lower(), name.upper()):
        if hasattr(msg, n):
            return getattr(msg, n)
    raise FormatError(f"CameraInfo message has no field {name!r}")


def from_camera_info(msg_left: Any, msg_right: Any, source: str = "CameraInfo") -> StereoRig:
    """Stereo rig from a left/right ``sensor_msgs/CameraInfo`` pair (ROS 1 or ROS 2 fields).

    ROS semantics: ``K``, ``D`` describe the raw camera; ``R``, ``P`` the rectification, with
    the right ``P[0,3] = −fx'·B``. The pair's rectification is used exactly as given.
    """
    parts = []
    for msg in (msg_left, msg_right):
        k = np.asarray(_field(msg, "k"), np.float64).reshape(3, 3)
        d = np.asarray(_field(msg, "d"), np.float64).ravel()
        r = np.asarray(_field(msg, "r"), np.float64).reshape(3, 3)
        p = np.asarray(_field(msg, "p"), np.float64).reshape(3, 4)
        parts.append((k, d, r, p, normalise_distortion_model(str(msg.distortion_model), source),
                      int(msg.width), int(msg.height)))
    (k0, d0, r0, p0, m0, w0, h0), (k1, d1, r1, p1, m1, w1, h1) = parts
    if (w0, h0) != (w1, h1):
        raise CalibrationError(f"{source}: left {w0}x{h0} and right {w1}x{h1} sizes differ")
    if m0 != m1:
        raise CalibrationError(f"{source}: left and right distortion models differ")
    if not np.any(r0) or not np.any(r1) or not np.any(p0):
        raise CalibrationError(f"{source}: CameraInfo R/P are empty (camera not calibrated)")
    given = GivenRectification(r0, p0, r1, p1)
    rig = rig_from_given(k0, d0, k1, d1, given, w0, h0, m0, source)
    warn_implausible_baseline(rig.baseline, source, "the right P (-P[0,3]/P[0,0])",
                              float(p1[0, 0]))
    return rig


def from_rectified_camera_info(msg_left: Any, msg_right: Any,
                               source: str = "CameraInfo") -> StereoRig:
    """Stereo rig of images that are already rectified (ROS ``image_rect*``) from their
    CameraInfo pair: ``P`` alone, as ROS uses it for rectified images (``K``, ``D``, ``R``
    describe the raw camera and are not applied again). Equal 3×3 parts of the two ``P``
    rectify to no remap; a right ``P`` with its own 3×3 remaps the right image into the left's.
    """
    parts = []
    for msg in (msg_left, msg_right):
        p = np.asarray(_field(msg, "p"), np.float64).reshape(3, 4)
        parts.append((p, int(msg.width), int(msg.height)))
    (p0, w0, h0), (p1, w1, h1) = parts
    if (w0, h0) != (w1, h1):
        raise CalibrationError(f"{source}: left {w0}x{h0} and right {w1}x{h1} sizes differ")
    if not np.any(p0) or not np.any(p1):
        raise CalibrationError(f"{source}: CameraInfo P is empty (camera not calibrated)")
    given = GivenRectification(np.eye(3), p0, np.eye(3), p1)
    rig = rig_from_given(p0[:, :3].copy(), np.zeros(5), p1[:, :3].copy(), np.zeros(5), given,
                          w0, h0, "radtan", source)
    warn_implausible_baseline(rig.baseline, source, "the right P (-P[0,3]/P[0,0])",
                              float(p1[0, 0]))
    return rig
