"""Imperfect calibration: the world renders with the true rig, SLAM gets the erroneous one, and
the depth it triangulates is off by the analytic amount."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from vslam.io.synthetic.sequence import open_synthetic

BASE = {"laps": "0.05", "noise": "0", "exposure": "0"}


def _disparity(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    sgbm = cv2.StereoSGBM_create(minDisparity=0, numDisparities=96, blockSize=7,
                                 uniquenessRatio=15, P1=8 * 49, P2=32 * 49)
    return sgbm.compute(left, right).astype(np.float64) / 16.0


def test_baseline_scale_scales_triangulated_depth() -> None:
    exact = open_synthetic("lemniscate", BASE)
    off = open_synthetic("lemniscate", {**BASE, "calib_baseline_scale": "1.005"})
    assert off.camera.baseline == pytest.approx(1.005 * exact.camera.baseline)
    assert off.true_camera == exact.camera
    fe, fo = exact.frame(3), off.frame(3)
    # Same true rig → identical images; only the calibration handed over differs.
    assert np.array_equal(fe.left, fo.left) and np.array_equal(fe.right, fo.right)
    _, _, depth = exact.world.render(exact.ground_truth.matrices()[3], depth=True, clean=True)
    disp = _disparity(fe.left, fe.right)
    ok = (disp > 8) & np.isfinite(depth) & (depth < 20)
    assert ok.sum() > 20000
    ratio_exact = np.median(exact.camera.bf / disp[ok] / depth[ok])
    ratio_off = np.median(off.camera.bf / disp[ok] / depth[ok])
    # SGBM's sub-pixel disparities carry a ~1 % bias of their own (measured 1.0096 here), so
    # the absolute check is loose; the same disparities with the handed-over calibration give
    # depth 1.005 × the true-calibration depth.
    assert ratio_exact == pytest.approx(1.0, abs=0.015)
    assert ratio_off / ratio_exact == pytest.approx(1.005, rel=1e-9)


def test_right_camera_rotation_offsets_disparity() -> None:
    exact = open_synthetic("lemniscate", BASE)
    rot = open_synthetic("lemniscate", {**BASE, "calib_rot_deg": "0.5"})
    assert rot.camera == exact.camera  # rotation is not in the handed-over calibration
    fe, fr = exact.frame(3), rot.frame(3)
    assert np.array_equal(fe.left, fr.left)
    de, dr = _disparity(fe.left, fe.right), _disparity(fr.left, fr.right)
    ok = (de > 8) & (dr > 8)
    shift = float(np.median(dr[ok] - de[ok]))
    # A yaw θ of the right camera shifts its image by about fx·tan θ pixels.
    assert abs(shift) == pytest.approx(exact.camera.fx * math.tan(math.radians(0.5)), rel=0.15)
