"""Light and air of the synthetic work site: cloud shadows, sun/shade edges, a lagging
auto-exposure, glare near the sun and haze.

Scene light on a world point is ``ambient + (1 − ambient)·cloud·shade``: ``cloud`` is a smooth
field drifting with the wind (cloud shadows, ~``cloud_scale`` m across, soft edges ~1/10 of
that), ``shade`` a static field with sharp (0.2 m) sun/shade boundaries, both evaluated on the
ground point the sun's ray through the world point lands on. The auto-exposure measures the mean
scene light over the view and follows its inverse as a first-order lag with time constant
``ae_tau`` (so a cloud darkens the image first and the camera catches up). Haze blends a point
at distance d toward the airlight: ``I·e^(−βd) + A·(1 − e^(−βd))``. Glare adds a veil
``glare·255·θ0²/(θ² + θ0²)`` around the sun direction (θ0 = 4°). All maps are computed on a
1/8-resolution grid from the view's depth and resized: light varies slowly except at shade
edges, which are then ~8 px wide.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from vslam.arrays import F32, F64
from vslam.camera import StereoCamera
from vslam.errors import SequenceError

__all__ = ["LightParams", "Lighting", "first_order_lag"]


#: Distance (m) used for sky pixels by haze and the shadow lookup.
SKY_DISTANCE = 250.0
#: Grid step (px) of the light maps.
STEP = 8


@dataclass(frozen=True)
class LightParams:
    """Light knobs (0 = off for each effect).

    ``clouds``: light lost in a cloud shadow (0..0.9); ``cloud_scale``: cloud size (m);
    ``wind``: cloud drift speed (m/s); ``shade``: light lost in sun/shade patches (0..0.9);
    ``ae_tau``: auto-exposure time constant (s); ``glare``: veil strength at the sun (0..1);
    ``sun_az_deg``/``sun_el_deg``: sun azimuth (from world x toward y) and elevation; ``haze``:
    extinction coefficient β (1/m; 0.004 ≈ 750 m visibility); ``airlight``: haze gray level.
    """

    clouds: float = 0.0
    cloud_scale: float = 30.0
    wind: float = 3.0
    shade: float = 0.0
    ae_tau: float = 0.5
    glare: float = 0.0
    sun_az_deg: float = 30.0
    sun_el_deg: float = 25.0
    haze: float = 0.0
    airlight: float = 200.0
    seed: int = 0

    def __post_init__(self) -> None:
        checks = [("clouds", 0 <= self.clouds <= 0.9), ("shade", 0 <= self.shade <= 0.9),
                  ("cloud_scale", 1 <= self.cloud_scale <= 1e4), ("wind", 0 <= self.wind <= 50),
                  ("ae_tau", 0 <= self.ae_tau <= 60), ("glare", 0 <= self.glare <= 1),
                  ("sun_el_deg", 1 <= self.sun_el_deg <= 89), ("haze", 0 <= self.haze <= 0.1),
                  ("airlight", 0 <= self.airlight <= 255),
                  ("sun_az_deg", math.isfinite(self.sun_az_deg))]
        for name, ok in checks:
            if not ok:
                raise SequenceError(f"light parameter {name} out of range: {self}")

    @property
    def active(self) -> bool:
        """True when any light or air effect is on."""
        return self.clouds > 0 or self.shade > 0 or self.glare > 0 or self.haze > 0

    def sun(self) -> F64:
        """Unit vector toward the sun (world, z up)."""
        a, e = math.radians(self.sun_az_deg), math.radians(self.sun_el_deg)
        return np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])


def first_order_lag(target: F64, dt: float, tau: float) -> F64:
    """y[k] = y[k−1] + α(target[k] − y[k−1]), α = 1 − e^(−dt/τ), y[0] = target[0]: the exact
    sampled response of τ·ẏ = u − y to a piecewise-constant input (τ = 0: y = target)."""
    target = np.asarray(target, dtype=np.float64)
    if tau <= 0 or target.size == 0:
        return target.copy()
    from scipy.signal import lfilter

    a = 1.0 - math.exp(-dt / tau)
    y, _ = lfilter([a], [1.0, -(1.0 - a)], target[1:], zi=[(1.0 - a) * target[0]])
    return np.concatenate([target[:1], y])


class Lighting:
    """Per-view light maps and the auto-exposure of a sequence (deterministic per seed)."""

    def __init__(self, params: LightParams, camera: StereoCamera) -> None:
        self.params = params
        self.camera = camera
        rng = np.random.default_rng([params.seed, 4242])
        n = 12
        lam = params.cloud_scale * np.exp(rng.uniform(math.log(0.5), math.log(2.0), n))
        ang = rng.uniform(0, 2 * math.pi, n)
        self._ck = np.column_stack([np.cos(ang), np.sin(ang)]) * (2 * math.pi / lam)[:, None]
        self._cph = rng.uniform(0, 2 * math.pi, n)
        lam2 = np.exp(rng.uniform(math.log(3.0), math.log(15.0), n))
        ang2 = rng.uniform(0, 2 * math.pi, n)
        self._sk = np.column_stack([np.cos(ang2), np.sin(ang2)]) * (2 * math.pi / lam2)[:, None]
        self._sph = rng.uniform(0, 2 * math.pi, n)
        wa = rng.uniform(0, 2 * math.pi)
        self._wind = params.wind * np.array([math.cos(wa), math.sin(wa)])
        c = camera
        us = np.arange(STEP // 2, c.width, STEP, dtype=np.float64)
        vs = np.arange(STEP // 2, c.height, STEP, dtype=np.float64)
        self._gu, self._gv = np.meshgrid(us, vs)
        self._rays = np.stack([(self._gu - c.cx) / c.fx, (self._gv - c.cy) / c.fy,
                               np.ones_like(self._gu)], axis=-1)  # unit-depth camera rays
        self._exposure: F64 | None = None
        # Haze along each pixel's ray: exp(−β·depth·|K⁻¹(u,v,1)|), depth capped so a sky
        # pixel's ray is SKY_DISTANCE long.
        vv, uu = np.mgrid[0:c.height, 0:c.width].astype(np.float64)
        ray_len = np.sqrt(((uu - c.cx) / c.fx) ** 2 + ((vv - c.cy) / c.fy) ** 2 + 1.0)
        self._neg_beta_len = (-params.haze * ray_len).astype(np.float32)
        self._sky_depth = (SKY_DISTANCE / ray_len).astype(np.float32)

    # ------------------------------------------------------------------ fields
    def scene_light(self, x: F64, y: F64, z: F64, t: float) -> F64:
        """Light factor in (0, 1] at world points (x, y, z) at time t (1 = full sun)."""
        p = self.params
        s = self.params.sun()
        # The point's shadow is cast from the ground spot its sun ray passes through.
        k = z / s[2]
        gx, gy = x + k * s[0], y + k * s[1]
        light = np.ones_like(x)
        if p.clouds > 0:
            f = _wave_sum(gx - self._wind[0] * t, gy - self._wind[1] * t, self._ck, self._cph)
            cloud = 1.0 / (1.0 + np.exp(-4.0 * (f - 0.6)))  # ~30 % of the ground shadowed
            light = light * (1.0 - p.clouds * cloud)
        if p.shade > 0:
            f = _wave_sum(gx, gy, self._sk, self._sph)
            # Edge width ~0.2 m: the field's gradient is ~2π/λ·|f'| ≈ 1 per m.
            shade = 0.5 * (1.0 + np.tanh((f - 0.3) / 0.1))
            light = light * (1.0 - p.shade * shade)
        return light

    def _grid_points(self, T_w_c: F64, depth: F32 | None
                     ) -> tuple[F64, F64, F64, NDArray[np.bool_]]:
        """World points of the light grid (from depth, or the ground plane), and sky mask."""
        R, pc = T_w_c[:3, :3], T_w_c[:3, 3]
        rw = self._rays @ R.T
        if depth is not None:
            d = depth[self._gv.astype(int), self._gu.astype(int)].astype(np.float64)
        else:
            with np.errstate(divide="ignore", invalid="ignore"):
                d = np.where(rw[..., 2] < -1e-6, -pc[2] / rw[..., 2], np.inf)
        sky = ~np.isfinite(d) | (d > SKY_DISTANCE)
        d = np.where(sky, SKY_DISTANCE, d)
        pts = pc + rw * d[..., None]
        return pts[..., 0], pts[..., 1], pts[..., 2], sky

    def mean_light(self, T_w_c: F64, t: float) -> float:
        """What the auto-exposure meters: mean scene light over the view (sky counts as 1)."""
        x, y, z, sky = self._grid_points(T_w_c, None)
        sl = self.scene_light(x[::3, ::3], y[::3, ::3], z[::3, ::3], t)
        return float(np.where(sky[::3, ::3], 1.0, sl).mean())

    def set_exposure(self, cam_mats: F64, times: F64) -> None:
        """Precompute the lagging auto-exposure gain for every frame of a sequence."""
        if len(times) == 0:
            self._exposure = np.ones(0)
            return
        meter = np.array([self.mean_light(m, float(t)) for m, t in zip(cam_mats, times,
                                                                       strict=True)])
        dt = float(np.median(np.diff(times))) if len(times) > 1 else 0.05
        self._exposure = first_order_lag(1.0 / meter, dt, self.params.ae_tau)

    def exposure(self, index: int) -> float:
        """Auto-exposure gain of frame ``index`` (1 when not precomputed)."""
        if self._exposure is None or not 0 <= index < len(self._exposure):
            return 1.0
        return float(self._exposure[index])

    def maps(self, T_w_c: F64, depth: F32 | None, t: float) -> tuple[F32, F32, F32]:
        """Full-resolution (gain, haze transmission, glare add) maps of one view."""
        p = self.params
        x, y, z, sky = self._grid_points(T_w_c, depth)
        gain = np.ones_like(x)
        lit = ~sky
        # Sky pixels keep gain 1: evaluate the light fields on the scene points only.
        gain[lit] = self.scene_light(x[lit], y[lit], z[lit], t)
        add = np.zeros_like(x)
        if p.glare > 0:
            rw = self._rays @ T_w_c[:3, :3].T
            cosang = (rw @ p.sun()) / np.linalg.norm(rw, axis=-1)
            th = np.arccos(np.clip(cosang, -1.0, 1.0))
            th0 = math.radians(4.0)
            add = p.glare * 255.0 * th0 ** 2 / (th ** 2 + th0 ** 2)
        if p.haze <= 0:
            full = np.ones((self.camera.height, self.camera.width), np.float32)
        elif depth is not None:
            # Full resolution from the depth image (no halo at object edges); the light
            # travels the ray's length, depth × |K⁻¹(u,v,1)|, not the camera depth.
            full = cv2.exp(cv2.min(depth, self._sky_depth) * self._neg_beta_len)
        else:
            dist = np.linalg.norm(np.stack([x, y, z], -1) - T_w_c[:3, 3], axis=-1)
            full = self._up(np.exp(-p.haze * dist))
        return self._up(gain), full, self._up(add)

    def _up(self, a: F64) -> F32:
        """A light-grid map resized to the full image."""
        c = self.camera
        return cv2.resize(a.astype(np.float32), (c.width, c.height),
                          interpolation=cv2.INTER_LINEAR)


def _wave_sum(x: F64, y: F64, k: F64, phase: F64) -> F64:
    """Σᵢ sin(kᵢ·(x, y) + φᵢ) / √(n/2) at points of any shape (unit-variance field).

    Evaluated in float32 (phases of a few hundred rad keep ~1e-5 rad, far below what a light
    factor shows) as one matrix product and one vectorised sine."""
    pts = np.column_stack([np.ravel(x), np.ravel(y), np.ones(np.size(x))]).astype(np.float32)
    arg = pts @ np.vstack([k.T, phase[None, :]]).astype(np.float32)  # (N, n) wave phases
    np.sin(arg, out=arg)
    f = arg.sum(axis=1, dtype=np.float64) / math.sqrt(len(phase) / 2.0)
    return f.reshape(np.shape(x))
