"""Imperfect stereo calibration: the world renders with the true rig, SLAM is handed another.

Kalibr-sized errors on a rectified pair: the given baseline is ``baseline_scale`` × the true one
(so triangulated depth fx·b/d is scaled by the same factor), the given focal lengths are
``fx_scale`` × the true ones, the given principal point is ``cx_px`` pixels right of the true
one, and the true right camera is rotated by ``rot_deg`` about its y axis (a residual
left–right yaw after rectification: a constant disparity offset of about fx·θ px, so depth is
biased more the farther the point).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from vslam.arrays import F64
from vslam.camera import StereoCamera
from vslam.errors import SequenceError

__all__ = ["CalibErrors"]


@dataclass(frozen=True)
class CalibErrors:
    """Errors of the calibration given to SLAM relative to the true rig (1, 0, 1, 0 = exact)."""

    baseline_scale: float = 1.0
    rot_deg: float = 0.0
    fx_scale: float = 1.0
    cx_px: float = 0.0

    def __post_init__(self) -> None:
        ok = (0.9 <= self.baseline_scale <= 1.1 and abs(self.rot_deg) <= 2.0
              and 0.9 <= self.fx_scale <= 1.1 and abs(self.cx_px) <= 50.0)
        if not ok:
            raise SequenceError(f"calibration errors out of range (baseline/fx scale 0.9-1.1, "
                                f"|rot| <= 2 deg, |cx| <= 50 px): {self}")

    @property
    def exact(self) -> bool:
        """True when the given calibration equals the true one."""
        return self == CalibErrors()

    def given_camera(self, true: StereoCamera) -> StereoCamera:
        """The calibration SLAM is handed for a rig whose true calibration is ``true``."""
        if self.exact:
            return true
        return replace(true, fx=true.fx * self.fx_scale, fy=true.fy * self.fx_scale,
                       cx=true.cx + self.cx_px, baseline=true.baseline * self.baseline_scale)

    def true_right(self, T_cleft_cright: F64) -> F64:
        """True 4×4 right-camera pose in the left frame: the ideal shift · R_y(rot_deg)."""
        a = math.radians(self.rot_deg)
        r = np.eye(4)
        r[0, 0], r[0, 2], r[2, 0], r[2, 2] = math.cos(a), math.sin(a), -math.sin(a), math.cos(a)
        return np.asarray(T_cleft_cright, dtype=np.float64) @ r
