"""CPU renderer of the synthetic world's stereo pair (one view is :mod:`.view`'s job).

:class:`SyntheticWorld` renders the rectified stereo pair plus sensor effects (noise, slow
exposure drift, vignetting, optional motion blur) at any left-camera pose.
"""

from __future__ import annotations

import math
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import cv2
import numpy as np

from vslam.arrays import F32, F64, U8
from vslam.camera import StereoCamera
from vslam.errors import SequenceError
from vslam.io.synthetic.light import Lighting
from vslam.io.synthetic.rig import CameraMount, camera_pose_from_robot
from vslam.io.synthetic.scene import Scene
from vslam.io.synthetic.view import ViewRenderer
from vslam.io.synthetic.world import WorldParams, build_scene, cached_scene

__all__ = [
    "SensorModel",
    "SyntheticWorld",
    "ViewRenderer",
    "default_camera",
]


def default_camera(width: int = 752, height: int = 480, hfov_deg: float = 90.0,
                   baseline: float = 0.32) -> StereoCamera:
    """Rectified stereo camera with square pixels, centred principal point and given HFOV."""
    if not 10.0 <= hfov_deg <= 150.0:
        raise SequenceError(f"horizontal field of view must be in [10, 150] deg, got {hfov_deg}")
    fx = round(0.5 * width / math.tan(math.radians(hfov_deg) / 2.0), 9)
    return StereoCamera(fx=fx, fy=fx, cx=(width - 1) / 2.0, cy=(height - 1) / 2.0,
                        baseline=baseline, width=width, height=height)


@dataclass(frozen=True)
class SensorModel:
    """Camera sensor effects applied after rendering (all deterministic per seed and frame).

    ``noise``: Gaussian read noise σ in gray levels; ``exposure``: amplitude of the slow gain
    drift (auto-exposure wander); ``vignetting``: relative darkening at the image corners;
    ``right_gain``: fixed gain of the right camera relative to the left; ``blur``: fraction of
    the frame interval the shutter is open (0 = no motion blur).
    """

    noise: float = 2.0
    exposure: float = 0.04
    vignetting: float = 0.2
    right_gain: float = 1.02
    blur: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0 <= self.noise <= 50:
            raise SequenceError(f"sensor noise must be in [0, 50] gray levels, got {self.noise}")
        if not 0 <= self.exposure <= 0.5:
            raise SequenceError(f"exposure drift must be in [0, 0.5], got {self.exposure}")
        if not 0 <= self.vignetting <= 0.9:
            raise SequenceError(f"vignetting must be in [0, 0.9], got {self.vignetting}")
        if not 0 <= self.blur <= 1:
            raise SequenceError(f"motion blur must be in [0, 1] (shutter fraction), "
                                f"got {self.blur}")


def _line_blur(img: F32, motion_px: tuple[float, float]) -> F32:
    """Average of the image along a straight motion of (dx, dy) px (the exposure's smear)."""
    dx, dy = float(motion_px[0]), float(motion_px[1])
    length = math.hypot(dx, dy)
    if length < 0.25:
        return img
    r = math.ceil(0.5 * length) + 1
    k = np.zeros((2 * r + 1, 2 * r + 1), np.float32)
    n = max(3, math.ceil(2 * length) + 1)
    for s in np.linspace(-0.5, 0.5, n):
        x, y = r + s * dx, r + s * dy
        x0, y0 = math.floor(x), math.floor(y)
        fx, fy = x - x0, y - y0
        # Bilinear splat of each sample keeps sub-pixel smear lengths.
        k[y0, x0] += (1 - fx) * (1 - fy)
        k[y0, x0 + 1] += fx * (1 - fy)
        k[y0 + 1, x0] += (1 - fx) * fy
        k[y0 + 1, x0 + 1] += fx * fy
    k /= k.sum()
    return cv2.filter2D(img, -1, k, borderType=cv2.BORDER_REPLICATE)


class SyntheticWorld:
    """A procedural work site with a rectified stereo rig: render a pair at any camera pose.

    ``render(T_w_cleft)`` → ``(left, right)`` uint8 images (``depth=True`` adds the left
    camera's depth image in metres, ``inf`` for sky). Sensor effects come from ``sensor`` and
    the frame ``index`` (noise and exposure are deterministic per seed and index). The scene is
    built around ``path_xy`` ((K,2) robot positions kept clear of objects; default: the
    lemniscate area); ``cache=True`` reuses a scene built earlier in this process;
    ``threads`` (default: when there are ≥ 2 CPUs) renders the right image in a helper thread.
    """

    def __init__(
        self,
        params: WorldParams | None = None,
        camera: StereoCamera | None = None,
        mount: CameraMount | None = None,
        sensor: SensorModel | None = None,
        path_xy: F64 | None = None,
        scene: Scene | None = None,
        cache: bool = False,
        threads: bool | None = None,
        T_cleft_cright: F64 | None = None,
        lighting: Lighting | None = None,
    ) -> None:
        self.params = params or WorldParams()
        self.mount = mount or CameraMount()
        self.camera = camera or default_camera(baseline=self.mount.baseline)
        if abs(self.camera.baseline - self.mount.baseline) > 1e-9:
            raise SequenceError(
                f"camera baseline {self.camera.baseline} m differs from mount baseline "
                f"{self.mount.baseline} m")
        self.sensor = sensor or SensorModel(seed=self.params.seed)
        if scene is None:
            scene = (cached_scene if cache else build_scene)(self.params, path_xy)
        self.scene = scene
        self._views = (ViewRenderer(self.scene, self.camera),
                       ViewRenderer(self.scene, self.camera))
        self._view = self._views[0]
        use_threads = (os.cpu_count() or 1) > 1 if threads is None else threads
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="synth-right") if use_threads \
            else None
        # The true right camera (a mis-rectified rig differs from the mount's pure shift).
        self._T_lr = (self.mount.T_cleft_cright() if T_cleft_cright is None
                      else np.asarray(T_cleft_cright, dtype=np.float64))
        self.lighting = lighting
        self._vignette = self._vignette_map()
        rng = np.random.default_rng([self.sensor.seed, 991])
        m = 24
        self._noise_bank = [
            (rng.standard_normal((self.camera.height + m, self.camera.width + m))
             * self.sensor.noise).astype(np.float32)
            for _ in range(4)
        ]
        self._drift = rng.uniform(0, 2 * math.pi, 6), rng.uniform(0.02, 0.25, 3)

    def _vignette_map(self) -> F32:
        c = self.camera
        yy, xx = np.mgrid[0:c.height, 0:c.width].astype(np.float32)
        r2 = ((xx - c.cx) ** 2 + (yy - c.cy) ** 2) / (c.cx ** 2 + c.cy ** 2)
        return (1.0 - self.sensor.vignetting * r2).astype(np.float32)

    # ------------------------------------------------------------------ public API
    def render_clean(self, T_w_c: F64, depth: bool = False) -> tuple[U8, F32 | None]:
        """Noise-free image (and optional depth) of one pinhole view at pose ``T_w_c``."""
        img, dep = self._view.render(T_w_c, depth)
        return img.copy(), (dep.copy() if dep is not None else None)

    def render(
        self, T_w_cleft: F64, *, index: int = 0, depth: bool = False, clean: bool = False,
        exposure_poses: F64 | None = None, time: float = 0.0,
        motion_px: tuple[float, float] | None = None,
    ) -> tuple[U8, U8] | tuple[U8, U8, F32]:
        """Stereo pair at left-camera pose ``T_w_cleft`` (4×4); frame ``index`` seeds noise.

        ``clean=True`` skips all sensor effects. ``exposure_poses`` ((k,4,4) left poses over
        the exposure) averages k renders for motion blur. Left and right are rendered
        concurrently when the world was made with ``threads=True``. ``time`` (s) drives the
        world's lighting (if any); ``motion_px`` (dx, dy) is the image motion over the exposure
        (vibration), applied as an analytic line blur.
        """
        T = np.asarray(T_w_cleft, dtype=np.float64)
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise SequenceError(f"camera pose must be a finite 4x4 matrix, got shape {T.shape}")
        poses = [T] if exposure_poses is None else list(np.asarray(exposure_poses, float))
        if self._pool is not None:
            fut = self._pool.submit(self._render_side, 1, poses, index, False, clean, time,
                                    motion_px)
            left, depth_img = self._render_side(0, poses, index, depth, clean, time, motion_px)
            right, _ = fut.result()
        else:
            left, depth_img = self._render_side(0, poses, index, depth, clean, time, motion_px)
            right, _ = self._render_side(1, poses, index, False, clean, time, motion_px)
        if depth:
            assert depth_img is not None
            return left, right, depth_img
        return left, right

    def _render_side(self, side: int, poses: list[F64], index: int, depth: bool, clean: bool,
                     time: float = 0.0, motion_px: tuple[float, float] | None = None
                     ) -> tuple[U8, F32 | None]:
        """One camera of the pair: render (averaging exposure poses), then sensor effects."""
        view = self._views[side]
        acc: F32 | None = None
        depth_img: F32 | None = None
        lit = self.lighting is not None and not clean
        light_depth: F32 | None = None
        for j, P in enumerate(poses):
            pose = P if side == 0 else P @ self._T_lr
            want_depth = (depth or lit) and j == len(poses) // 2
            img, dep = view.render(pose, want_depth)
            if want_depth and dep is not None:
                depth_img = dep.copy() if depth else None
                # Later exposure poses render without depth, so the view's buffer stays valid.
                light_depth = dep if lit else None
            if len(poses) == 1 and clean:
                return img.copy(), depth_img
            if acc is None:
                acc = img.astype(np.float32)
            else:
                acc += img
        assert acc is not None
        if len(poses) > 1:
            acc *= np.float32(1.0 / len(poses))
        if clean:
            return cv2.convertScaleAbs(acc), depth_img
        exposure = 1.0
        if lit:
            P = poses[len(poses) // 2]
            acc = self._light(acc, P if side == 0 else P @ self._T_lr, light_depth, time)
            exposure = self.lighting.exposure(index)  # type: ignore[union-attr]
        if motion_px is not None:
            acc = _line_blur(acc, motion_px)
        # The auto-exposure gain multiplies the whole (it is the sensor's gain).
        return self._sensor(acc, index, side, exposure), depth_img

    def _light(self, acc: F32, pose: F64, depth: F32 | None, time: float) -> F32:
        """Scene light, then haze toward the airlight, then the lens's glare veil (in place)."""
        assert self.lighting is not None
        gain, trans, add = self.lighting.maps(pose, depth, time)
        air = float(self.lighting.params.airlight)
        cv2.multiply(acc, gain, dst=acc)
        cv2.subtract(acc, air, dst=acc)
        cv2.multiply(acc, trans, dst=acc)
        cv2.add(acc, air, dst=acc)
        cv2.add(acc, add, dst=acc)
        return acc

    def close(self) -> None:
        """Stop the helper thread (the world stays usable, single-threaded)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def render_robot(self, x: float, y: float, yaw: float, **kw: object
                     ) -> tuple[U8, U8] | tuple[U8, U8, F32]:
        """Stereo pair seen from a robot base pose on the ground (uses the world's mount)."""
        return self.render(camera_pose_from_robot(x, y, yaw, self.mount), **kw)  # type: ignore

    def gain(self, index: int) -> float:
        """Exposure gain of frame ``index`` (slow, smooth, deterministic)."""
        ph, fr = self._drift
        t = float(index) / 20.0
        val = (np.sin(fr[0] * t + ph[0]) + 0.6 * np.sin(fr[1] * t + ph[1])
               + 0.3 * np.sin(fr[2] * t + ph[2])) / 1.9
        return 1.0 + self.sensor.exposure * float(val)

    def _sensor(self, img: F32, index: int, side: int, exposure: float = 1.0) -> U8:
        """Gain (drift × right gain × ``exposure``), vignetting and read noise; to uint8."""
        s = self.sensor
        g = self.gain(index) * (s.right_gain if side else 1.0)
        if exposure != 1.0:
            g *= exposure
        out = cv2.multiply(img, self._vignette, scale=g)
        if s.noise > 0:
            rng = np.random.default_rng([s.seed, int(index), side])
            bank = self._noise_bank[int(rng.integers(len(self._noise_bank)))]
            m = bank.shape[0] - img.shape[0]
            dy, dx = (int(v) for v in rng.integers(0, m, 2))
            out = cv2.add(out, bank[dy:dy + img.shape[0], dx:dx + img.shape[1]])
        return cv2.convertScaleAbs(cv2.max(out, 0.0))
