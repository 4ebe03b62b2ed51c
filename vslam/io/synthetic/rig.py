"""The robot's stereo camera mount: where the rectified left camera sits on the skid-steer base.

World frame: z up, robot on the ground plane z = 0. Robot base frame: x forward, y left, z up.
Camera frame: x right, y down, z forward (OpenCV). Rig as in the paper: baseline 0.32 m, both
cameras pitched 5° down, mounted about 2 m above the ground.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from vslam.arrays import F64
from vslam.errors import CalibrationError

__all__ = ["CameraMount", "camera_pose_from_robot", "camera_poses_from_robot", "robot_poses"]


@dataclass(frozen=True, slots=True)
class CameraMount:
    """Pose of the stereo rig on the robot base (metres, degrees).

    ``forward`` and ``height`` place the midpoint of the two optical centres; the left camera
    sits ``baseline / 2`` to the robot's left of it. ``pitch_deg`` > 0 tilts the optical axes
    down; ``roll_deg``/``yaw_deg`` model a mis-mounted rig.
    """

    baseline: float = 0.32
    height: float = 2.0
    forward: float = 1.2
    lateral: float = 0.0
    pitch_deg: float = 5.0
    roll_deg: float = 0.0
    yaw_deg: float = 0.0

    def __post_init__(self) -> None:
        if not (self.baseline > 0 and math.isfinite(self.baseline)):
            raise CalibrationError(f"camera mount baseline must be > 0 m, got {self.baseline}")
        if not (self.height > 0 and math.isfinite(self.height)):
            raise CalibrationError(f"camera mount height must be > 0 m, got {self.height}")
        if not -89.0 < self.pitch_deg < 89.0:
            raise CalibrationError(f"camera mount pitch must be in (-89, 89) deg, got "
                                   f"{self.pitch_deg}")

    def rotation_base_camera(self) -> F64:
        """3×3 R_base_cam: columns are the camera's x (right), y (down), z (forward) axes."""
        p = math.radians(self.pitch_deg)
        # Level camera looking along base +x: x_c = -y_b, y_c = -z_b, z_c = +x_b; then pitch
        # down about the camera x axis, then optional roll (about z_c) and yaw (about z_b).
        z_c = np.array([math.cos(p), 0.0, -math.sin(p)])
        x_c = np.array([0.0, -1.0, 0.0])
        y_c = np.cross(z_c, x_c)
        r = np.column_stack([x_c, y_c, z_c])
        if self.roll_deg:
            a = math.radians(self.roll_deg)
            rz = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0],
                           [0, 0, 1.0]])
            r = r @ rz
        if self.yaw_deg:
            a = math.radians(self.yaw_deg)
            ry = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0],
                           [0, 0, 1.0]])
            r = ry @ r
        return r

    def T_base_cleft(self) -> F64:  # noqa: N802 - transform naming T_a_b
        """4×4 pose of the rectified left camera in the robot base frame."""
        t = np.eye(4)
        r = self.rotation_base_camera()
        t[:3, :3] = r
        mid = np.array([self.forward, self.lateral, self.height])
        # The right camera is at +baseline along the camera x axis, so the left one is at -b/2.
        t[:3, 3] = mid - 0.5 * self.baseline * r[:, 0]
        return t

    def T_cleft_cright(self) -> F64:  # noqa: N802
        """4×4 pose of the right camera in the left camera frame (pure +x baseline shift)."""
        t = np.eye(4)
        t[0, 3] = self.baseline
        return t


def robot_poses(x: ArrayLike, y: ArrayLike, yaw: ArrayLike) -> F64:
    """(N,4,4) base poses on the ground plane (z = 0) from SE(2) arrays."""
    x = np.atleast_1d(np.asarray(x, dtype=np.float64))
    y = np.atleast_1d(np.asarray(y, dtype=np.float64))
    yaw = np.atleast_1d(np.asarray(yaw, dtype=np.float64))
    c, s = np.cos(yaw), np.sin(yaw)
    out = np.zeros((x.shape[0], 4, 4))
    out[:, 0, 0], out[:, 0, 1] = c, -s
    out[:, 1, 0], out[:, 1, 1] = s, c
    out[:, 2, 2] = 1.0
    out[:, 0, 3], out[:, 1, 3] = x, y
    out[:, 3, 3] = 1.0
    return out


def camera_poses_from_robot(
    x: ArrayLike, y: ArrayLike, yaw: ArrayLike, mount: CameraMount | None = None
) -> F64:
    """(N,4,4) ``T_w_cleft`` for robot base poses (x, y, yaw) on the ground (vectorised)."""
    m = mount or CameraMount()
    return robot_poses(x, y, yaw) @ m.T_base_cleft()


def camera_pose_from_robot(
    x: float, y: float, yaw: float, mount: CameraMount | None = None
) -> F64:
    """(4,4) ``T_w_cleft`` of the left camera for one robot base pose on the ground."""
    return camera_poses_from_robot([x], [y], [yaw], mount)[0]
