"""Rectified stereo camera and stereo frame: the value types every sequence source yields."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from vslam.errors import CalibrationError, SequenceError

__all__ = ["StereoCamera", "StereoFrame"]


@dataclass(frozen=True, slots=True)
class StereoCamera:
    """A rectified pinhole stereo pair: left intrinsics, baseline (m) and image size (px).

    The right camera is the left one shifted by ``baseline`` along +x of the left camera frame
    (x right, y down, z forward), so a point at depth z has disparity ``fx * baseline / z``.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    baseline: float
    width: int
    height: int

    def __post_init__(self) -> None:
        vals = np.array([self.fx, self.fy, self.cx, self.cy, self.baseline], dtype=float)
        if not np.all(np.isfinite(vals)):
            raise CalibrationError(f"stereo camera has non-finite parameters: {self}")
        if self.fx <= 0 or self.fy <= 0:
            raise CalibrationError(f"focal lengths must be > 0, got fx={self.fx}, fy={self.fy}")
        if self.baseline <= 0:
            raise CalibrationError(f"stereo baseline must be > 0 m, got {self.baseline}")
        if self.width <= 0 or self.height <= 0:
            raise CalibrationError(f"image size must be positive, got {self.width}x{self.height}")

    @property
    def bf(self) -> float:
        """Baseline times focal length (px·m): disparity = bf / depth."""
        return self.fx * self.baseline

    @property
    def K(self) -> NDArray[np.float64]:  # noqa: N802 - the field's name for it
        """3×3 intrinsic matrix of the left camera."""
        return np.array(
            [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=np.float64
        )

    def project(self, points_c: NDArray[np.float64]) -> NDArray[np.float64]:
        """Project (N,3) left-camera points to (N,3) ``(u_left, v, u_right)`` pixels."""
        p = np.asarray(points_c, dtype=np.float64)
        inv_z = 1.0 / p[:, 2]
        u = self.fx * p[:, 0] * inv_z + self.cx
        v = self.fy * p[:, 1] * inv_z + self.cy
        return np.column_stack([u, v, u - self.bf * inv_z])

    def project_visible(
        self, points_c: NDArray[np.float64], min_depth: float = 1e-3
    ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """(N,3) ``(u_left, v, u_right)`` of left-camera points and (N,) whether each is in view:
        depth > ``min_depth`` and 0 <= u < width, 0 <= v < height (rows not in view are junk)."""
        p = np.asarray(points_c, dtype=np.float64)
        front = p[:, 2] > min_depth
        proj = self.project(np.where(front[:, None], p, 1.0))
        u, v = proj[:, 0], proj[:, 1]
        return proj, front & (u >= 0) & (u < self.width) & (v >= 0) & (v < self.height)

    def backproject(
        self, uv: NDArray[np.float64], depth: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """Lift (N,2) left pixels with (N,) depths to (N,3) left-camera points."""
        uv = np.asarray(uv, dtype=np.float64)
        z = np.asarray(depth, dtype=np.float64)
        x = (uv[:, 0] - self.cx) * z / self.fx
        y = (uv[:, 1] - self.cy) * z / self.fy
        return np.column_stack([x, y, z])


@dataclass(frozen=True, slots=True)
class StereoFrame:
    """One rectified stereo pair: timestamp (s), left and right uint8 grayscale images."""

    timestamp: float
    left: NDArray[np.uint8] = field(repr=False)
    right: NDArray[np.uint8] = field(repr=False)
    index: int = 0

    def __post_init__(self) -> None:
        if self.left.dtype != np.uint8 or self.right.dtype != np.uint8:
            raise SequenceError(
                f"frame {self.index}: images must be uint8, "
                f"got {self.left.dtype}/{self.right.dtype}"
            )
        if self.left.ndim != 2 or self.left.shape != self.right.shape:
            raise SequenceError(
                f"frame {self.index}: left/right must be equal-size grayscale images, "
                f"got {self.left.shape} and {self.right.shape}"
            )
