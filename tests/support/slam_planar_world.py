"""Test helper: a tiny textured-corridor stereo renderer with exact ground truth.

Walls, floor and ceiling are textured planes rendered by homographies (``cv2.warpPerspective``)
for the left and right cameras, so every pixel's depth and every pose is known exactly. Much
faster than the full synthetic world (~0.1 s per stereo pair), so SLAM tests stay short.
"""

from __future__ import annotations

from collections.abc import Iterator

import cv2
import numpy as np
from numpy.typing import NDArray

from vslam.camera import StereoCamera, StereoFrame
from vslam.trajectory import Trajectory

__all__ = ["PlanarCorridor", "corridor_poses"]

F64 = NDArray[np.float64]


def _texture(rng: np.random.Generator, size: int = 512) -> NDArray[np.uint8]:
    """Random rectangles and discs on grey with pixel noise: plenty of ORB corners."""
    tex = np.full((size, size), 128, np.uint8)
    for _ in range(400):
        x, y = rng.integers(0, size, 2)
        w, h = rng.integers(4, 40, 2)
        shade = int(rng.integers(0, 256))
        cv2.rectangle(tex, (int(x), int(y)), (int(x + w), int(y + h)), shade, -1)
    for _ in range(150):
        x, y = rng.integers(0, size, 2)
        cv2.circle(tex, (int(x), int(y)), int(rng.integers(3, 20)), int(rng.integers(0, 256)), -1)
    return np.clip(tex + rng.normal(0, 12, (size, size)), 0, 255).astype(np.uint8)


def corridor_poses(n: int, step: float = 0.2) -> F64:
    """(n,4,4) camera poses T_wc moving down the corridor with a gentle sway and yaw."""
    mats = np.zeros((n, 4, 4))
    z = np.arange(n) * step
    yaw = 0.15 * np.sin(z / 3.0)
    c, s = np.cos(yaw), np.sin(yaw)
    mats[:, 0, 0], mats[:, 0, 2], mats[:, 2, 0], mats[:, 2, 2] = c, s, -s, c
    mats[:, 1, 1] = 1.0
    mats[:, 0, 3] = 0.5 * np.sin(z / 3.0)
    mats[:, 2, 3] = z
    mats[:, 3, 3] = 1.0
    return mats


class PlanarCorridor:
    """A stereo sequence down a 8 m × 4.5 m textured corridor (satisfies ``StereoSequence``)."""

    def __init__(self, n: int = 40, step: float = 0.2, seed: int = 0, length: float = 40.0,
                 camera: StereoCamera | None = None) -> None:
        rng = np.random.default_rng(seed)
        self.camera = camera or StereoCamera(450.0, 450.0, 376.0, 240.0, 0.3, 752, 480)
        self.uri = f"planar-corridor?n={n}&step={step}&seed={seed}"
        self.planes: list[tuple[F64, F64, F64, tuple[float, float]]] = []
        seg = 4.0
        ez, ey, ex = np.array([0, 0, 1.0]), np.array([0, 1.0, 0]), np.array([1.0, 0, 0])
        for z0 in np.arange(-2.0, length, seg):
            self.planes += [
                (np.array([-4.0, -3.0, z0]), ez, ey, (seg, 4.5)),
                (np.array([4.0, -3.0, z0]), ez, ey, (seg, 4.5)),
                (np.array([-4.0, 1.5, z0]), ex, ez, (8.0, seg)),
                (np.array([-4.0, -3.0, z0]), ex, ez, (8.0, seg)),
            ]
        self.planes.append((np.array([-4.0, -3.0, length]), ex, ey, (8.0, 4.5)))
        self.textures = [_texture(rng) for _ in self.planes]
        self.T_wc = corridor_poses(n, step)
        self.stamps = np.arange(n) * 0.05
        self._gt = Trajectory.from_matrices(self.stamps, self.T_wc, "ground_truth")

    @property
    def ground_truth(self) -> Trajectory:
        """Left-camera poses in the world."""
        return self._gt

    def __len__(self) -> int:
        return int(self.T_wc.shape[0])

    def render(self, T_wc: F64) -> tuple[NDArray[np.uint8], NDArray[np.uint8]]:
        """Left and right images at camera pose ``T_wc``."""
        T_cw = np.linalg.inv(T_wc)
        K = self.camera.K
        cam_z = T_wc[2, 3]
        out = []
        size = (self.camera.width, self.camera.height)
        for shift in (0.0, self.camera.baseline):
            img = np.zeros((self.camera.height, self.camera.width), np.uint8)
            R, t = T_cw[:3, :3], T_cw[:3, 3] - np.array([shift, 0.0, 0.0])
            for (o, a, b, (ea, eb)), tex0 in zip(self.planes, self.textures, strict=True):
                n = tex0.shape[0]
                pa, pb = ea / n, eb / n
                tex, origin = tex0, o
                near = cam_z + 0.6
                if a[2] == 1.0 or b[2] == 1.0:
                    along_a = a[2] == 1.0
                    if o[2] + (ea if along_a else eb) <= near:
                        continue
                    if o[2] < near:
                        off = int(np.ceil((near - o[2]) / (pa if along_a else pb)))
                        if off >= n - 2:
                            continue
                        if along_a:
                            origin, tex = o + a * off * pa, tex0[:, off:]
                        else:
                            origin, tex = o + b * off * pb, tex0[off:, :]
                elif o[2] < near:
                    continue
                H = K @ np.column_stack([R @ a * pa, R @ b * pb, R @ origin + t])
                warped = cv2.warpPerspective(tex, H, size, flags=cv2.INTER_LINEAR)
                mask = cv2.warpPerspective(np.full_like(tex, 255), H, size,
                                           flags=cv2.INTER_NEAREST)
                img[mask > 0] = warped[mask > 0]
            out.append(img)
        return out[0], out[1]

    def frames(self) -> list[StereoFrame]:
        """All frames rendered (tests reuse and modify them)."""
        out = []
        for i, T in enumerate(self.T_wc):
            left, right = self.render(T)
            out.append(StereoFrame(float(self.stamps[i]), left, right, i))
        return out

    def __iter__(self) -> Iterator[StereoFrame]:
        for i, T in enumerate(self.T_wc):
            left, right = self.render(T)
            yield StereoFrame(float(self.stamps[i]), left, right, i)

    def __enter__(self) -> PlanarCorridor:
        return self

    def __exit__(self, *exc: object) -> None:
        return None
