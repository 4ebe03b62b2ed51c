"""Camera mount geometry: height, 5° pitch, baseline direction, vectorised == scalar."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vslam.errors import CalibrationError
from vslam.io.synthetic.rig import CameraMount, camera_pose_from_robot, camera_poses_from_robot


def test_default_mount_is_the_papers_rig() -> None:
    m = CameraMount()
    T = camera_pose_from_robot(0.0, 0.0, 0.0, m)
    R = T[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    # Optical axis (camera z) points forward (+x of the robot) and 5° below the horizon.
    z = R[:, 2]
    assert math.degrees(math.asin(-z[2])) == pytest.approx(5.0)
    assert z[0] > 0.99
    # Camera x (image right) is horizontal and points to the robot's right (-y).
    np.testing.assert_allclose(R[:, 0], [0.0, -1.0, 0.0], atol=1e-12)
    # Left camera: 2 m up, baseline/2 to the left of the rig centre, forward offset kept.
    np.testing.assert_allclose(T[:3, 3], [m.forward, 0.16, 2.0], atol=1e-12)
    # The right camera (left · T_lr) is 0.32 m to the robot's right of the left one.
    Tr = T @ m.T_cleft_cright()
    np.testing.assert_allclose(Tr[:3, 3] - T[:3, 3], [0.0, -0.32, 0.0], atol=1e-12)


def test_yaw_rotates_the_whole_rig_about_world_up() -> None:
    m = CameraMount()
    T0 = camera_pose_from_robot(1.0, 2.0, 0.0, m)
    T1 = camera_pose_from_robot(1.0, 2.0, math.pi / 2, m)
    # Forward offset now along +y from the robot position; optical axis rotated likewise.
    np.testing.assert_allclose(T1[:3, 3], [1.0 - 0.16, 2.0 + m.forward, 2.0], atol=1e-12)
    rz = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]])
    np.testing.assert_allclose(T1[:3, :3], rz @ T0[:3, :3], atol=1e-12)


def test_vectorised_matches_scalar() -> None:
    rng = np.random.default_rng(0)
    x, y, yaw = rng.normal(size=(3, 50))
    mats = camera_poses_from_robot(x, y, yaw)
    for i in range(0, 50, 7):
        np.testing.assert_allclose(mats[i], camera_pose_from_robot(x[i], y[i], yaw[i]),
                                   atol=1e-12)


@pytest.mark.parametrize("kw", [{"baseline": 0.0}, {"height": -1.0}, {"pitch_deg": 95.0}])
def test_bad_mount_rejected(kw: dict[str, float]) -> None:
    with pytest.raises(CalibrationError):
        CameraMount(**kw)
