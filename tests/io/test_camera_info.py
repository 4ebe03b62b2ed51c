"""vslam.io.camera_info: stereo rigs from ROS CameraInfo pairs, checked against the pinhole
geometry they encode (baseline −P1[0,3]/P1[0,0], K from P), ROS 1/ROS 2 field names, and
the one-line refusals of pairs that cannot describe one rig."""

from __future__ import annotations

import logging
from types import SimpleNamespace

import numpy as np
import pytest

from vslam.errors import CalibrationError, FormatError
from vslam.io.calibration import rectify
from vslam.io.camera_info import from_camera_info, from_rectified_camera_info

W, H, FX, CX, CY, B = 320, 240, 300.0, 160.5, 120.25, 0.12
K = np.array([[FX, 0.0, CX], [0.0, FX, CY], [0.0, 0.0, 1.0]])


def _msg(p: np.ndarray, d: np.ndarray | None = None, upper: bool = False,
         size: tuple[int, int] = (W, H)) -> SimpleNamespace:
    """A CameraInfo with raw K, distortion ``d`` (zero), R = I and projection ``p``."""
    fields = {"k": K.ravel(), "d": np.zeros(5) if d is None else d, "r": np.eye(3).ravel(),
              "p": p.ravel()}
    if upper:
        fields = {k.upper(): v for k, v in fields.items()}
    return SimpleNamespace(width=size[0], height=size[1], distortion_model="plumb_bob", **fields)


def _pair(baseline: float = B) -> tuple[np.ndarray, np.ndarray]:
    """Left P = [K | 0], right P = [K | −fx·b] (ROS's convention for a rectified pair)."""
    p0 = np.hstack([K, np.zeros((3, 1))])
    p1 = p0.copy()
    p1[0, 3] = -FX * baseline
    return p0, p1


@pytest.mark.parametrize("upper", [False, True], ids=["ros2", "ros1"])
def test_a_rectified_pair_gives_its_pinhole_camera(upper: bool) -> None:
    """K, baseline and size of the rectified camera are the ones the P matrices encode."""
    p0, p1 = _pair()
    rig = from_camera_info(_msg(p0, upper=upper), _msg(p1, upper=upper))
    assert rig.baseline == pytest.approx(B, rel=1e-12)
    cam, _ = rectify(rig)
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == pytest.approx((FX, FX, CX, CY))
    assert cam.baseline == pytest.approx(B, rel=1e-12)
    assert (cam.width, cam.height) == (W, H)
    # a point at depth Z has disparity fx·b/Z in that camera (the geometry, by hand)
    u = cam.project(np.array([[0.3, -0.1, 4.0]]))[0]
    assert u[0] - u[2] == pytest.approx(FX * B / 4.0, rel=1e-9)


def test_rectified_topics_ignore_the_raw_distortion() -> None:
    """``image_rect`` CameraInfo keeps the raw D; applying it again would bend straight lines:
    from P alone the pair needs no remap at all."""
    p0, p1 = _pair()
    d = np.array([-0.3, 0.1, 0.001, 0.002, 0.0])
    rig = from_rectified_camera_info(_msg(p0, d), _msg(p1, d))
    cam, rect = rectify(rig)
    assert rect.maps_left is None and rect.maps_right is None
    assert cam.baseline == pytest.approx(B) and cam.cx == pytest.approx(CX)
    raw = from_camera_info(_msg(p0, d), _msg(p1, d))
    _, raw_rect = rectify(raw)
    assert raw_rect.maps_left is not None  # the raw reading does undistort


def test_pairs_that_cannot_be_one_rig_are_refused() -> None:
    """Different sizes, an empty P (an uncalibrated camera) and a missing field: one line each,
    naming the source or the field."""
    p0, p1 = _pair()
    with pytest.raises(CalibrationError, match=r"bagX: left 320x240 and right 160x120"):
        from_camera_info(_msg(p0), _msg(p1, size=(160, 120)), source="bagX")
    with pytest.raises(CalibrationError, match="P is empty"):
        from_rectified_camera_info(_msg(np.zeros((3, 4))), _msg(p1))
    with pytest.raises(FormatError, match="no field 'p'"):
        from_camera_info(SimpleNamespace(k=K.ravel(), d=np.zeros(5), r=np.eye(3).ravel(),
                                         width=W, height=H, distortion_model="plumb_bob"),
                         _msg(p1))


def test_a_baseline_in_millimetres_is_warned(caplog: pytest.LogCaptureFixture) -> None:
    """P1[0,3] written with the baseline in mm (120 "m") is read, but the log says so."""
    p0, p1 = _pair(baseline=120.0)
    with caplog.at_level(logging.WARNING):
        rig = from_camera_info(_msg(p0), _msg(p1), source="rig.bag")
    assert rig.baseline == pytest.approx(120.0)
    assert any("rig.bag" in r.getMessage() and "millimetres read as metres" in r.getMessage()
               for r in caplog.records)


def test_the_old_import_path_still_works() -> None:
    """Scripts importing the readers from vslam.io.calibration get the same functions."""
    from vslam.io import calibration, camera_info

    assert calibration.from_camera_info is camera_info.from_camera_info
    assert calibration.from_rectified_camera_info is camera_info.from_rectified_camera_info
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        _ = calibration.nope
