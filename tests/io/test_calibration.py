"""Stereo calibration: rectification geometry, ORB-SLAM3 / Kalibr / CameraInfo readers, errors."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from vslam.camera import StereoCamera
from vslam.errors import CalibrationError, FormatError, InputFileError
from vslam.io.calibration import (
    StereoRig,
    read_calibration,
    read_kalibr_camchain,
    read_orbslam3_calibration,
    rectify,
)
from vslam.io.camera_info import from_camera_info

# EuRoC V1_01 VI-sensor calibration (mav0/cam*/sensor.yaml), a realistic radtan rig.
K0 = np.array([[458.654, 0, 367.215], [0, 457.296, 248.375], [0, 0, 1.0]])
D0 = np.array([-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05])
K1 = np.array([[457.587, 0, 379.999], [0, 456.134, 255.238], [0, 0, 1.0]])
D1 = np.array([-0.28368365, 0.07451284, -0.00010473, -3.55590700e-05])


def _t_c1_c0() -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = Rotation.from_euler("xyz", [0.3, -0.5, 0.2], degrees=True).as_matrix()
    t[:3, 3] = [-0.11, 0.0004, -0.0006]
    return t


def _rig(model: str = "radtan") -> StereoRig:
    if model == "equidistant":
        d = np.array([0.01, -0.003, 0.001, -0.0002])
        return StereoRig(K0, d, K1, d * 0.9, _t_c1_c0(), 752, 480, "equidistant")
    return StereoRig(K0, D0, K1, D1, _t_c1_c0(), 752, 480)


def _float_map(maps: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    return cv2.convertMaps(maps[0], maps[1], cv2.CV_32FC1)


@pytest.mark.parametrize("model", ["radtan", "equidistant"])
def test_rectified_projection_matches_raw_projection(model: str) -> None:
    """3-D points projected by the rectified camera map back to their raw distorted pixels.

    Independent truth: cv2.projectPoints / cv2.fisheye.projectPoints of the raw cameras. The
    rectified left/right rows are equal by construction of StereoCamera.project, so this checks
    R_rect0, the baseline and both remap tables together.
    """
    rig = _rig(model)
    cam, rect = rectify(rig)
    assert cam.baseline == pytest.approx(rig.baseline, rel=1e-9)
    rng = np.random.default_rng(3)
    pts_rect = np.column_stack([rng.uniform(-1, 1, 200), rng.uniform(-0.6, 0.6, 200),
                                rng.uniform(2, 8, 200)])
    uvr = cam.project(pts_rect)
    inside = (uvr[:, 0] > 40) & (uvr[:, 2] > 40) & (uvr[:, 0] < cam.width - 40) & (
        uvr[:, 1] > 40) & (uvr[:, 1] < cam.height - 40)
    pts_rect, uvr = pts_rect[inside], uvr[inside]
    assert len(pts_rect) > 50
    pts_c0 = pts_rect @ rect.R_rect0  # x_c0 = R_rect0ᵀ x_rect (row-vector form)
    pts_c1 = pts_c0 @ rig.T_c1_c0[:3, :3].T + rig.T_c1_c0[:3, 3]
    zero = np.zeros(3)
    if model == "equidistant":
        raw0 = cv2.fisheye.projectPoints(pts_c0[None], zero, zero, K0, rig.D0)[0][0]
        raw1 = cv2.fisheye.projectPoints(pts_c1[None], zero, zero, K1, rig.D1)[0][0]
    else:
        raw0 = cv2.projectPoints(pts_c0, zero, zero, K0, D0)[0][:, 0]
        raw1 = cv2.projectPoints(pts_c1, zero, zero, K1, D1)[0][:, 0]
    assert rect.maps_left is not None and rect.maps_right is not None
    for maps, u, raw in ((rect.maps_left, uvr[:, 0], raw0), (rect.maps_right, uvr[:, 2], raw1)):
        mx, my = _float_map(maps)
        ui, vi = np.rint(u).astype(int), np.rint(uvr[:, 1]).astype(int)
        looked = np.column_stack([mx[vi, ui], my[vi, ui]])
        # rounding to the pixel grid moves a point ≤ 0.71 px before (mild) distortion
        assert np.abs(looked - raw).max() < 1.5
        assert np.median(np.linalg.norm(looked - raw, axis=1)) < 0.6


def test_rectified_rig_passes_through_exactly() -> None:
    """An already rectified rig needs no remap and keeps its intrinsics bit-exactly."""
    k = np.array([[400.5, 0, 320.25], [0, 401.0, 240.5], [0, 0, 1]])
    t = np.eye(4)
    t[0, 3] = -0.32
    cam, rect = rectify(StereoRig(k, np.zeros(4), k, np.zeros(4), t, 640, 480))
    assert rect.identity
    assert cam == StereoCamera(400.5, 401.0, 320.25, 240.5, 0.32, 640, 480)


def test_rig_validation_errors() -> None:
    """Non-orthonormal rotation, zero baseline, NaN and swapped cameras are CalibrationErrors."""
    t = _t_c1_c0()
    bad_rot = t.copy()
    bad_rot[:3, :3] *= 1.01
    with pytest.raises(CalibrationError, match="not orthonormal"):
        StereoRig(K0, D0, K1, D1, bad_rot, 752, 480)
    zero = t.copy()
    zero[:3, 3] = 0
    with pytest.raises(CalibrationError, match="baseline"):
        StereoRig(K0, D0, K1, D1, zero, 752, 480)
    nan_k = K0.copy()
    nan_k[0, 2] = np.nan
    with pytest.raises(CalibrationError, match="non-finite"):
        StereoRig(nan_k, D0, K1, D1, t, 752, 480)
    swapped = t.copy()
    swapped[:3, 3] *= -1
    with pytest.raises(CalibrationError, match="baseline must be > 0"):
        rectify(StereoRig(K0, D0, K1, D1, swapped, 752, 480))
    vertical = np.eye(4)
    vertical[1, 3] = -0.1
    with pytest.raises(CalibrationError, match="vertical"):
        rectify(StereoRig(K0, D0, K1, D1, vertical, 752, 480))


def _write_fs(path: Path, entries: dict[str, object]) -> Path:
    """Write an ORB-SLAM-style %YAML:1.0 file (cv2.FileStorage refuses dotted keys on write)."""
    lines = ["%YAML:1.0", "---"]
    for key, value in entries.items():
        if isinstance(value, np.ndarray):
            m = np.atleast_2d(value)
            data = ", ".join(repr(float(v)) for v in m.ravel())
            lines += [f"{key}: !!opencv-matrix", f"   rows: {m.shape[0]}",
                      f"   cols: {m.shape[1]}", "   dt: d", f"   data: [{data}]"]
        elif isinstance(value, str):
            lines.append(f'{key}: "{value}"')
        else:
            lines.append(f"{key}: {float(value)!r}" if isinstance(value, float)
                         else f"{key}: {value}")
    path.write_text("\n".join(lines) + "\n")
    return path


def test_orbslam3_legacy_left_right_rectification(tmp_path: Path) -> None:
    """ORB-SLAM2/3 legacy LEFT.K/D/R/P + RIGHT.*: camera from P, extrinsics recovered from R, P."""
    rig = _rig()
    r0, r1, p0, p1, *_ = cv2.stereoRectify(K0, D0, K1, D1, (752, 480), rig.T_c1_c0[:3, :3],
                                          rig.T_c1_c0[:3, 3:], flags=cv2.CALIB_ZERO_DISPARITY,
                                          alpha=0)
    path = _write_fs(tmp_path / "EuRoC.yaml", {
        "Camera.type": "PinHole", "Camera.fx": float(p0[0, 0]), "Camera.fy": float(p0[1, 1]),
        "Camera.cx": float(p0[0, 2]), "Camera.cy": float(p0[1, 2]), "Camera.k1": 0.0,
        "Camera.width": 752, "Camera.height": 480, "Camera.bf": float(-p1[0, 3]),
        "LEFT.K": K0, "LEFT.D": D0[None], "LEFT.R": r0, "LEFT.P": p0,
        "RIGHT.K": K1, "RIGHT.D": D1[None], "RIGHT.R": r1, "RIGHT.P": p1,
    })
    got = read_orbslam3_calibration(path)
    assert isinstance(got, StereoRig)
    assert np.allclose(got.T_c1_c0, rig.T_c1_c0, atol=1e-9)
    cam, rect = rectify(got)
    assert cam.fx == pytest.approx(p0[0, 0]) and cam.bf == pytest.approx(-p1[0, 3])
    assert np.allclose(rect.R_rect0, r0)


def test_orbslam3_v1_formats(tmp_path: Path) -> None:
    """v1.0 PinHole with Stereo.T_c1_c2 (right → left), and Rectified with Stereo.b."""
    rig = _rig()
    t12 = np.linalg.inv(rig.T_c1_c0)
    path = _write_fs(tmp_path / "v1.yaml", {
        "File.version": "1.0", "Camera.type": "PinHole",
        **{f"Camera1.{k}": float(v) for k, v in zip(
            ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2"),
            (K0[0, 0], K0[1, 1], K0[0, 2], K0[1, 2], *D0), strict=True)},
        **{f"Camera2.{k}": float(v) for k, v in zip(
            ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2"),
            (K1[0, 0], K1[1, 1], K1[0, 2], K1[1, 2], *D1), strict=True)},
        "Camera.width": 752, "Camera.height": 480, "Stereo.T_c1_c2": t12,
    })
    got = read_orbslam3_calibration(path)
    assert isinstance(got, StereoRig)
    assert np.allclose(got.T_c1_c0, rig.T_c1_c0, atol=1e-12)
    assert np.allclose(got.D1, D1) and np.allclose(got.K1, K1)
    rect_path = _write_fs(tmp_path / "rect.yaml", {
        "Camera.type": "Rectified", "Camera1.fx": 500.0, "Camera1.fy": 501.0,
        "Camera1.cx": 376.0, "Camera1.cy": 240.0, "Camera.width": 752, "Camera.height": 480,
        "Stereo.b": 0.32,
    })
    assert read_orbslam3_calibration(rect_path) == StereoCamera(500, 501, 376, 240, 0.32, 752, 480)
    legacy = _write_fs(tmp_path / "kitti.yaml", {
        "Camera.fx": 718.856, "Camera.fy": 718.856, "Camera.cx": 607.19, "Camera.cy": 185.22,
        "Camera.width": 1241, "Camera.height": 376, "Camera.bf": 386.1448,
    })
    cam = read_calibration(legacy)
    assert isinstance(cam, StereoCamera) and cam.baseline == pytest.approx(386.1448 / 718.856)


def test_orbslam3_errors(tmp_path: Path) -> None:
    """Missing keys name the key; bad rotation and non-positive baseline are CalibrationErrors."""
    with pytest.raises(InputFileError):
        read_orbslam3_calibration(tmp_path / "absent.yaml")
    p = _write_fs(tmp_path / "nobf.yaml", {"Camera.fx": 1.0, "Camera.fy": 1.0, "Camera.cx": 1.0,
                                          "Camera.cy": 1.0, "Camera.width": 4,
                                          "Camera.height": 4})
    with pytest.raises(FormatError, match=r"missing Camera\.bf"):
        read_orbslam3_calibration(p)
    bad = np.eye(4)
    bad[0, 0] = 2.0
    p = _write_fs(tmp_path / "rot.yaml", {
        "Camera.type": "PinHole", **{f"Camera{i}.{k}": 1.0 for i in (1, 2)
                                     for k in ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2")},
        "Camera.width": 4, "Camera.height": 4, "Stereo.T_c1_c2": bad})
    with pytest.raises(CalibrationError, match="not orthonormal"):
        read_orbslam3_calibration(p)
    p = _write_fs(tmp_path / "neg.yaml", {"Camera.type": "Rectified", "Camera1.fx": 1.0,
                                         "Camera1.fy": 1.0, "Camera1.cx": 1.0, "Camera1.cy": 1.0,
                                         "Camera.width": 4, "Camera.height": 4, "Stereo.b": -1.0})
    with pytest.raises(CalibrationError, match=r"Stereo\.b"):
        read_orbslam3_calibration(p)


def test_kalibr_camchain(tmp_path: Path) -> None:
    """Kalibr cam1.T_cn_cnm1 is T_c1_c0; topics come from rostopic."""
    rig = _rig()
    doc = {
        f"cam{i}": {"camera_model": "pinhole", "intrinsics": [float(k[0, 0]), float(k[1, 1]),
                                                         float(k[0, 2]), float(k[1, 2])],
                    "distortion_model": "radtan", "distortion_coeffs": d.tolist(),
                    "resolution": [752, 480], "rostopic": f"/cam{i}/image_raw"}
        for i, (k, d) in enumerate(((K0, D0), (K1, D1)))
    }
    doc["cam1"]["T_cn_cnm1"] = rig.T_c1_c0.tolist()
    path = tmp_path / "camchain.yaml"
    path.write_text(yaml.safe_dump(doc))
    got = read_calibration(path)
    assert isinstance(got, StereoRig)
    assert np.allclose(got.T_c1_c0, rig.T_c1_c0) and got.topics == ("/cam0/image_raw",
                                                                   "/cam1/image_raw")
    doc["cam1"]["distortion_model"] = "fov"
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(CalibrationError, match="unknown distortion model 'fov'"):
        read_kalibr_camchain(path)


def test_from_camera_info_ros1_and_ros2_fields() -> None:
    """CameraInfo pairs (ROS 2 lower-case and ROS 1 upper-case fields) give the same rig."""
    rig = _rig()
    r0, r1, p0, p1, *_ = cv2.stereoRectify(K0, D0, K1, D1, (752, 480), rig.T_c1_c0[:3, :3],
                                          rig.T_c1_c0[:3, 3:], flags=cv2.CALIB_ZERO_DISPARITY)
    ros2 = [SimpleNamespace(width=752, height=480, distortion_model="plumb_bob", d=d.ravel(),
                            k=k.ravel(), r=r.ravel(), p=p.ravel())
            for k, d, r, p in ((K0, D0, r0, p0), (K1, D1, r1, p1))]
    ros1 = [SimpleNamespace(width=752, height=480, distortion_model="plumb_bob", D=m.d, K=m.k,
                            R=m.r, P=m.p) for m in ros2]
    for left, right in (ros2, ros1):
        got = from_camera_info(left, right)
        assert np.allclose(got.T_c1_c0, rig.T_c1_c0, atol=1e-9)
        cam, _ = rectify(got)
        assert cam.bf == pytest.approx(-p1[0, 3])
    empty = SimpleNamespace(**{**vars(ros2[1]), "p": np.zeros(12), "r": np.zeros(9)})
    with pytest.raises(CalibrationError):
        from_camera_info(ros2[0], empty)


def test_rig_that_does_not_rectify(caplog: pytest.LogCaptureFixture) -> None:
    """Cameras 60° apart map no pixel (error); alpha=1 at 10° keeps < 50% valid (warning)."""
    t = np.eye(4)
    t[:3, 3] = [-0.11, 0.0, 0.0]
    t[:3, :3] = Rotation.from_euler("y", 60, degrees=True).as_matrix()
    with pytest.raises(CalibrationError, match="does not rectify"):
        rectify(StereoRig(K0, D0, K0, D0, t, 752, 480))
    t[:3, :3] = Rotation.from_euler("y", 10, degrees=True).as_matrix()
    with caplog.at_level("WARNING"):
        _, rect = rectify(StereoRig(K0, D0, K0, D0, t, 752, 480), alpha=1.0)
    assert rect.valid_fraction < 0.5
    assert f"only {100 * rect.valid_fraction:.0f}% of rectified pixels" in caplog.text
