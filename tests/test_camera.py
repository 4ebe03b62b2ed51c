"""``vslam.camera``: stereo projection against a hand pinhole computation and OpenCV's
``projectPoints`` for both cameras, the disparity/depth relation d = fx·b/z, back-projection as
the inverse of projection, and the validation of cameras and frames."""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest

from vslam.camera import StereoCamera, StereoFrame
from vslam.errors import CalibrationError, SequenceError

CAM = StereoCamera(fx=450.0, fy=440.0, cx=376.0, cy=240.0, baseline=0.32, width=752, height=480)


def _points(n: int = 50, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(-3, 3, n), rng.uniform(-2, 2, n), rng.uniform(0.5, 40, n)])


def test_intrinsics_and_bf_by_hand() -> None:
    """K is [[fx,0,cx],[0,fy,cy],[0,0,1]]; bf = 450 · 0.32 = 144 px·m."""
    np.testing.assert_array_equal(CAM.K, [[450.0, 0, 376.0], [0, 440.0, 240.0], [0, 0, 1]])
    assert CAM.K.dtype == np.float64
    assert CAM.bf == pytest.approx(144.0)


def test_project_one_point_by_hand() -> None:
    """(0.5, -0.2, 2): u = 450·0.25 + 376 = 488.5, v = 440·(-0.1) + 240 = 196,
    u_r = 488.5 − 144/2 = 416.5."""
    np.testing.assert_allclose(CAM.project(np.array([[0.5, -0.2, 2.0]])), [[488.5, 196.0, 416.5]])


def test_left_and_right_pixels_equal_opencv_projection() -> None:
    """Left pixels are OpenCV's pinhole projection with K; the right column is the same K
    seeing the points from the right camera, ``baseline`` along +x (translation −b)."""
    pts = _points()
    uvr = CAM.project(pts)
    zero = np.zeros(3)
    left, _ = cv2.projectPoints(pts, zero, zero, CAM.K, None)
    right, _ = cv2.projectPoints(pts, zero, np.array([-CAM.baseline, 0.0, 0.0]), CAM.K, None)
    np.testing.assert_allclose(uvr[:, :2], left[:, 0], rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(uvr[:, 2], right[:, 0, 0], rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(right[:, 0, 1], uvr[:, 1], atol=1e-9)  # rectified: same row


def test_disparity_is_bf_over_depth_and_gives_depth_back() -> None:
    """u_l − u_r = fx·b/z for every point, so z = bf / disparity; nearer is larger."""
    pts = _points()
    uvr = CAM.project(pts)
    disp = uvr[:, 0] - uvr[:, 2]
    np.testing.assert_allclose(disp, 450.0 * 0.32 / pts[:, 2], rtol=1e-12)
    np.testing.assert_allclose(CAM.bf / disp, pts[:, 2], rtol=1e-12)
    order = np.argsort(pts[:, 2])
    assert np.all(np.diff(disp[order]) < 0)


def test_backproject_inverts_project() -> None:
    """Lifting each left pixel with its true depth gives the original point back."""
    pts = _points(seed=3)
    uvr = CAM.project(pts)
    np.testing.assert_allclose(CAM.backproject(uvr[:, :2], pts[:, 2]), pts, rtol=1e-12, atol=1e-12)


def test_backproject_of_the_principal_point_is_on_the_axis() -> None:
    """The principal point at depth z is (0, 0, z); one fx to the right at z = 1 is x = 1."""
    np.testing.assert_allclose(CAM.backproject(np.array([[376.0, 240.0], [826.0, 240.0]]),
                                               np.array([7.0, 1.0])),
                               [[0.0, 0.0, 7.0], [1.0, 0.0, 1.0]])


def test_project_visible_marks_behind_points_but_keeps_finite_junk() -> None:
    """A point at z = 0 or behind is not in view and its row is finite (no division by 0);
    the in-view rows equal plain projection."""
    pts = np.array([[0.1, 0.1, 3.0], [0.0, 0.0, 0.0], [1.0, 1.0, -2.0]])
    proj, vis = CAM.project_visible(pts)
    np.testing.assert_array_equal(vis, [True, False, False])
    assert np.all(np.isfinite(proj))
    np.testing.assert_allclose(proj[0], CAM.project(pts[:1])[0])


@pytest.mark.parametrize(("field", "value", "needle"), [
    ("fx", 0.0, "focal lengths must be > 0"),
    ("fy", -1.0, "focal lengths must be > 0"),
    ("baseline", 0.0, "baseline must be > 0"),
    ("baseline", -0.3, "baseline must be > 0"),
    ("width", 0, "image size must be positive"),
    ("height", -5, "image size must be positive"),
    ("cx", math.nan, "non-finite"),
    ("fx", math.inf, "non-finite"),
])
def test_invalid_cameras_raise_calibration_error(field: str, value: float, needle: str) -> None:
    """Each impossible parameter is refused with a CalibrationError naming the problem."""
    with pytest.raises(CalibrationError, match=needle):
        dataclasses.replace(CAM, **{field: value})


def test_camera_is_immutable_and_hashable() -> None:
    """Frozen value type: equal cameras compare and hash equal; fields cannot be reassigned."""
    twin = dataclasses.replace(CAM)
    assert twin == CAM and hash(twin) == hash(CAM)
    with pytest.raises(dataclasses.FrozenInstanceError):
        CAM.fx = 1.0  # type: ignore[misc]


def test_stereo_frame_checks_dtype_and_shapes() -> None:
    """uint8, 2-D, equal-size left and right; anything else is a SequenceError naming the
    frame index."""
    img = np.zeros((4, 6), np.uint8)
    f = StereoFrame(1.5, img, img, index=3)
    assert (f.timestamp, f.index) == (1.5, 3)
    with pytest.raises(SequenceError, match="frame 3: images must be uint8"):
        StereoFrame(0.0, img.astype(np.uint16), img, index=3)
    with pytest.raises(SequenceError, match="frame 4: left/right must be equal-size"):
        StereoFrame(0.0, img, np.zeros((4, 7), np.uint8), index=4)
    with pytest.raises(SequenceError, match="grayscale"):
        rgb = np.zeros((4, 6, 3), np.uint8)
        StereoFrame(0.0, rgb, rgb)
