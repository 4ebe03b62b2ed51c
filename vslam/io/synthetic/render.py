"""CPU renderer of the synthetic world: every surface is a plane, so every draw is one warp.

Per view: sky (cloud-plane homography) → ground (horizontal bands, each warped from the texture
level that matches its footprint, 2× vertical supersampling) → quads back to front (one
``cv2.warpPerspective`` of a gray+alpha texture into the quad's screen box, alpha-blended).
:class:`SyntheticWorld` renders the rectified stereo pair plus sensor effects (noise, slow
exposure drift, vignetting, optional motion blur) at any left-camera pose.
"""

from __future__ import annotations

import itertools
import math
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from vslam.camera import StereoCamera
from vslam.errors import SequenceError
from vslam.io.synthetic.light import Lighting
from vslam.io.synthetic.rig import CameraMount, camera_pose_from_robot
from vslam.io.synthetic.world import (
    GroundLevel,
    Scene,
    WorldParams,
    build_scene,
    cached_scene,
)

__all__ = [
    "SensorModel",
    "SyntheticWorld",
    "ViewRenderer",
    "default_camera",
]

F64 = NDArray[np.float64]
F32 = NDArray[np.float32]
U8 = NDArray[np.uint8]

_WARP = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
#: Nearest distance (m) at which quads are drawn; closer parts are clipped.
NEAR = 0.05
#: Ground farther than this (camera depth, m) is left to the horizon ring.
GROUND_FAR = 400.0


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


def _homography_plane(K: F64, R: F64, t: F64, level: GroundLevel, z: float) -> F64:
    """3×3 homography texel (col, row, 1) → image pixel for a horizontal textured plane."""
    r = level.res
    ox, oy = level.x0 + 0.5 * r, level.y0 + 0.5 * r
    m = np.column_stack([r * R[:, 0], r * R[:, 1], ox * R[:, 0] + oy * R[:, 1] + z * R[:, 2] + t])
    return K @ m


def _clip_near(poly: F64, near: float) -> F64:
    """Clip a convex polygon (k,3) in camera coordinates to z ≥ near (Sutherland–Hodgman)."""
    out = []
    k = poly.shape[0]
    for i in range(k):
        a, b = poly[i], poly[(i + 1) % k]
        ina, inb = a[2] >= near, b[2] >= near
        if ina:
            out.append(a)
        if ina != inb:
            s = (near - a[2]) / (b[2] - a[2])
            out.append(a + s * (b - a))
    return np.array(out).reshape(-1, 3)


class ViewRenderer:
    """Renders one pinhole view of a :class:`Scene` (gray image, optional depth in metres).

    Allocates its output buffers once; ``render`` returns views of them, so copy the result if
    you keep it across calls (:class:`SyntheticWorld` does).
    """

    def __init__(self, scene: Scene, camera: StereoCamera, supersample: int = 2) -> None:
        self.scene = scene
        self.camera = camera
        self.K = camera.K
        self.Kinv = np.linalg.inv(self.K)
        self.W, self.H = camera.width, camera.height
        self.ss = int(supersample)
        self._img = np.zeros((self.H, self.W), np.uint8)
        self._depth = np.zeros((self.H, self.W), np.float32)
        uu, vv = np.meshgrid(np.arange(self.W, dtype=np.float32),
                             np.arange(self.H, dtype=np.float32))
        self._uu, self._vv = uu, vv
        self._level_res = np.array([lv.res for lv in scene.ground], dtype=np.float64)
        ext = np.array([lv.extent for lv in scene.ground], dtype=np.float64)
        self._level_ext = ext
        self._sync_quads()

    def _sync_quads(self) -> None:
        """Cache per-quad arrays (call again after adding quads to the scene)."""
        s = self.scene
        self._n_quads = s.n_quads
        self._corners = s.corners()
        lmax = max((len(p) for p in s.textures), default=1)
        wh = np.ones((len(s.textures), lmax, 2), dtype=np.float64)
        for i, pyr in enumerate(s.textures):
            pad = 2 if s.texture_alpha[i] else 0
            for k, lv in enumerate(pyr):
                wh[i, k] = (lv.shape[1] - pad, lv.shape[0] - pad)
        self._tex_wh = wh
        self._tex_levels = np.array([len(p) for p in s.textures], dtype=np.int64)
        self._tex_alpha = np.array(s.texture_alpha, dtype=bool).reshape(-1)
        self._is_backdrop = np.array([s.objects[o].kind == "backdrop" for o in s.obj],
                                     dtype=bool)

    # ------------------------------------------------------------------ one view
    def render(self, T_w_c: F64, depth: bool = False) -> tuple[U8, F32 | None]:
        """Render the view from camera pose ``T_w_c`` (4×4); returns (image, depth or None)."""
        if self.scene.n_quads != self._n_quads:
            self._sync_quads()
        T = np.asarray(T_w_c, dtype=np.float64)
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise SequenceError(f"camera pose must be a finite 4x4 matrix, got shape {T.shape}")
        R_wc = T[:3, :3]
        p_c = T[:3, 3]
        R = R_wc.T
        t = -R @ p_c
        img = self._img
        dep = self._depth if depth else None
        if dep is not None:
            dep.fill(np.inf)
        img.fill(128)
        # Linear function f(u,v) = world-z component of the ray K⁻¹(u,v,1) (unit camera depth).
        g = R_wc[2, :] @ self.Kinv
        self._draw_sky(R, t, g, p_c)
        if p_c[2] > 1e-3:
            self._draw_ground(R, t, g, p_c, dep)
        self._draw_quads(R, t, p_c, dep)
        return img, dep

    def _rows(self, g: F64, thr: float) -> tuple[F64, F64]:
        """Per-row min and max over columns of f(u,v) = g·(u,v,1)."""
        v = np.arange(self.H, dtype=np.float64)
        f0 = g[1] * v + g[2]
        f1 = f0 + g[0] * (self.W - 1)
        return np.minimum(f0, f1), np.maximum(f0, f1)

    def _draw_sky(self, R: F64, t: F64, g: F64, p_c: F64) -> None:
        sky = self.scene.sky
        thr = -p_c[2] / GROUND_FAR if p_c[2] > 0 else 0.0
        _fmin, fmax = self._rows(g, thr)
        rows = np.nonzero(fmax > thr)[0]
        if rows.size == 0:
            return
        v1 = int(rows.max()) + 1
        Hs = _homography_plane(self.K, R, t, sky.level, sky.height)
        # The cloud layer is smooth: warp at 1/4 resolution and upsample.
        f = 4
        A = np.array([[f, 0.0, 0.5 * f - 0.5], [0.0, f, 0.5 * f - 0.5], [0.0, 0.0, 1.0]])
        wq, hq = -(-self.W // f), -(-v1 // f)
        small = cv2.warpPerspective(sky.level.image, np.linalg.inv(Hs) @ A, (wq, hq),
                                    flags=_WARP, borderMode=cv2.BORDER_REPLICATE)
        big = cv2.resize(small, (wq * f, hq * f), interpolation=cv2.INTER_LINEAR)
        self._img[:v1] = big[:v1, :self.W]

    def _draw_ground(self, R: F64, t: F64, g: F64, p_c: F64, dep: F32 | None) -> None:
        h = p_c[2]
        thr = -h / GROUND_FAR
        fmin, fmax = self._rows(g, thr)
        ground_rows = np.nonzero(fmin < thr)[0]
        if ground_rows.size == 0:
            return
        va = int(ground_rows.min())
        vb = int(ground_rows.max()) + 1
        # Homography image → ground metres (level-independent), for footprints and extents.
        base = GroundLevel(1.0, -0.5, -0.5, self.scene.ground[0].image[:1, :1])
        Hm = np.linalg.inv(_homography_plane(self.K, R, t, base, 0.0))
        step = 8
        samp_v = np.arange(va, vb, step, dtype=np.float64)
        cols = np.array([0.0, 0.25, 0.5, 0.75, 1.0]) * (self.W - 1)
        U, V = np.meshgrid(cols, samp_v)
        fv = g[0] * U + g[1] * V + g[2]
        valid = fv < thr
        P = np.stack([U, V, np.ones_like(U)], axis=-1) @ Hm.T
        w = P[..., 2]
        w = np.where(np.abs(w) < 1e-12, 1e-12, w)
        X, Y = P[..., 0] / w, P[..., 1] / w
        dXu = (Hm[0, 0] - X * Hm[2, 0]) / w
        dYu = (Hm[1, 0] - Y * Hm[2, 0]) / w
        dXv = (Hm[0, 1] - X * Hm[2, 1]) / w
        dYv = (Hm[1, 1] - Y * Hm[2, 1]) / w
        su = np.hypot(dXu, dYu)
        sv_raw = np.hypot(dXv, dYv)
        # Rows seen at a grazing angle (range footprint ≫ lateral) get 2× vertical supersampling.
        aniso = np.where(valid, sv_raw / np.maximum(su, 1e-12), 0.0).max(axis=1)
        row_ss = np.where(aniso > 2.2, self.ss, 1)
        sv = sv_raw / row_ss[:, None]
        want = np.sqrt(su * np.maximum(su, sv))
        res0 = self._level_res[0]
        lvl = np.floor(np.log2(np.maximum(want, 1e-9) / res0) + 0.25)
        lvl = np.where(valid, lvl, np.inf)
        nlev = len(self.scene.ground)
        row_lvl = np.clip(np.min(lvl, axis=1), 0, nlev - 1)
        row_lvl = np.where(np.isfinite(np.min(lvl, axis=1)), row_lvl, nlev - 1).astype(int)
        # Coarser level where the finer one does not cover the visible ground points.
        ext = self._level_ext
        inside = ((X[..., None] >= ext[:, 0]) & (X[..., None] <= ext[:, 2])
                  & (Y[..., None] >= ext[:, 1]) & (Y[..., None] <= ext[:, 3]))
        # Finest level containing each point (levels nest, coarsest contains all).
        finest = np.where(inside.any(axis=2), np.argmax(inside, axis=2), nlev - 1)
        need = np.where(valid, finest, 0).max(axis=1)
        row_lvl = np.maximum(row_lvl, need)
        # Group sample rows into bands of constant level.
        key = row_lvl * 8 + row_ss
        starts = [0, *np.nonzero(np.diff(key))[0] + 1, key.shape[0]]
        for a, b in itertools.pairwise(starts):
            ss = int(row_ss[a])
            r0 = va + a * step
            r1 = min(vb, va + b * step)
            if r1 <= r0:
                continue
            level = self.scene.ground[row_lvl[a]]
            Mi = np.linalg.inv(_homography_plane(self.K, R, t, level, 0.0))
            A = np.array([[1.0, 0.0, 0.0], [0.0, 1.0 / ss, r0 + 0.5 / ss - 0.5], [0, 0, 1.0]])
            n = r1 - r0
            full = fmax[r0:r1].max() < thr
            dst = self._img[r0:r1] if full else np.empty((n, self.W), np.uint8)
            if ss > 1:
                band = cv2.warpPerspective(level.image, Mi @ A, (self.W, n * ss), flags=_WARP,
                                           borderMode=cv2.BORDER_REPLICATE)
                # Box-average the two sub-rows (strided views; much cheaper than resize).
                cv2.addWeighted(band[0::2], 0.5, band[1::2], 0.5, 0.0, dst=dst)
            else:
                cv2.warpPerspective(level.image, Mi @ A, (self.W, n), dst=dst, flags=_WARP,
                                    borderMode=cv2.BORDER_REPLICATE)
            band = dst
            if not full:
                f = g[0] * self._uu[r0:r1] + g[1] * self._vv[r0:r1] + g[2]
                np.copyto(self._img[r0:r1], band, where=f < thr)
            if dep is not None:
                f = g[0] * self._uu[r0:r1] + g[1] * self._vv[r0:r1] + g[2]
                with np.errstate(divide="ignore"):
                    z = np.where(f < thr, -h / f, np.inf).astype(np.float32)
                dep[r0:r1] = z

    def _draw_quads(self, R: F64, t: F64, p_c: F64, dep: F32 | None) -> None:
        s = self.scene
        if s.n_quads == 0:
            return
        C = self._corners @ R.T + t  # (M,4,3) camera coordinates
        z = C[..., 2]
        front = z.max(axis=1) > NEAR
        facing = s.two_sided | (np.einsum("ij,ij->i", s.normal, p_c[None, :] - s.center) > 0)
        cand = np.nonzero(front & facing)[0]
        if cand.size == 0:
            return
        Cc = C[cand]
        zc = Cc[..., 2]
        clipped = zc.min(axis=1) <= NEAR
        K = self.K
        zs = np.where(zc > NEAR, zc, NEAR)
        u = K[0, 0] * Cc[..., 0] / zs + K[0, 2]
        v = K[1, 1] * Cc[..., 1] / zs + K[1, 2]
        W, H = self.W, self.H
        umin, umax = u.min(axis=1), u.max(axis=1)
        vmin, vmax = v.min(axis=1), v.max(axis=1)
        on = clipped | ((umax >= -1) & (umin <= W) & (vmax >= -1) & (vmin <= H))
        # Screen area (shoelace) for mip selection and culling of sub-pixel quads.
        area = 0.5 * np.abs(
            (u * np.roll(v, -1, axis=1) - np.roll(u, -1, axis=1) * v).sum(axis=1))
        on &= clipped | (area > 10.0)
        sel = np.nonzero(on)[0]
        if sel.size == 0:
            return
        idx = cand[sel]
        clipped = clipped[sel]
        # Painter's order: objects far to near, then quads far to near within an object.
        obj_key = np.linalg.norm(s.obj_center[s.obj[idx]] - p_c, axis=1)
        obj_key = np.where(self._is_backdrop[idx], 1e9, obj_key)
        quad_key = np.linalg.norm(s.center[idx] - p_c, axis=1)
        order = np.lexsort((-quad_key, -obj_key))
        idx, sel, clipped = idx[order], sel[order], clipped[order]
        tid = s.texture[idx]
        wh0 = self._tex_wh[tid, 0]
        ratio = np.sqrt(wh0[:, 0] * wh0[:, 1] / np.maximum(area[sel], 1.0))
        level = np.clip(np.floor(np.log2(np.maximum(ratio, 1.0)) + 0.3), 0,
                        self._tex_levels[tid] - 1).astype(np.int64)
        wh = self._tex_wh[tid, level]
        eu = (s.edge_u[idx] @ R.T) / wh[:, 0:1]
        ev = (s.edge_v[idx] @ R.T) / wh[:, 1:2]
        # Texel centre (c, r) ↦ quad (c+½)/w, (r+½)/h; padded textures start one texel early.
        off = np.where(self._tex_alpha[tid], -0.5, 0.5)[:, None]
        ro = s.origin[idx] @ R.T + t + off * (eu + ev)
        Ht = K[None] @ np.stack([eu, ev, ro], axis=2)  # texel → pixel, (k,3,3)
        x0 = np.clip(np.floor(umin[sel]), 0, W).astype(np.int64)
        x1 = np.clip(np.ceil(umax[sel]) + 1, 0, W).astype(np.int64)
        y0 = np.clip(np.floor(vmin[sel]), 0, H).astype(np.int64)
        y1 = np.clip(np.ceil(vmax[sel]) + 1, 0, H).astype(np.int64)
        det = np.linalg.det(Ht)
        good = np.abs(det) > 1e-12 * np.abs(Ht).max(axis=(1, 2)) ** 3
        Ht[~good] = np.eye(3)
        Mi = np.linalg.inv(Ht)
        # Shift so the warp's destination is the quad's screen box.
        Mi[:, :, 2] += Mi[:, :, 0] * x0[:, None] + Mi[:, :, 1] * y0[:, None]
        if dep is not None:
            n_c = s.normal[idx] @ R.T
            d_c = np.einsum("ij,ij->i", n_c, s.origin[idx] @ R.T + t)
            coef = (n_c @ self.Kinv) / np.where(np.abs(d_c) > 1e-12, d_c, np.nan)[:, None]
        img = self._img
        textures = s.textures
        alpha_tex = self._tex_alpha[tid].tolist()
        tids, lvls = tid.tolist(), level.tolist()
        boxes = np.column_stack([x0, x1, y0, y1]).tolist()
        clip_l, good_l = clipped.tolist(), good.tolist()
        warp = cv2.warpPerspective
        for k in range(len(tids)):
            if not good_l[k]:
                continue
            tex = textures[tids[k]][lvls[k]]
            if clip_l[k]:
                self._draw_clipped(tids[k], tex, Ht[k], Cc[sel[k]], dep,
                                   coef[k] if dep is not None else None)
                continue
            xa, xb, ya, yb = boxes[k]
            if xb <= xa or yb <= ya:
                continue
            roi = img[ya:yb, xa:xb]
            if not alpha_tex[k]:
                warp(tex, Mi[k], (xb - xa, yb - ya), dst=roi, flags=_WARP,
                     borderMode=cv2.BORDER_TRANSPARENT)
                if dep is None:
                    continue
                cover = np.zeros((yb - ya, xb - xa), np.uint8)
                pts = np.column_stack([u[sel[k]] - xa, v[sel[k]] - ya])
                cv2.fillConvexPoly(cover, np.round(pts * 16).astype(np.int32), 255, shift=4)
            else:
                ch = cv2.split(warp(tex, Mi[k], (xb - xa, yb - ya), flags=_WARP,
                                    borderMode=cv2.BORDER_CONSTANT, borderValue=0))
                cover = cv2.compare(ch[1], 127, cv2.CMP_GT)
                cv2.copyTo(ch[0], cover, roi)
                if dep is None:
                    continue
            self._write_depth(dep, coef[k], xa, xb, ya, yb, cover)

    def _draw_clipped(self, tex_id: int, tex: U8, Ht: F64, corners_c: F64, dep: F32 | None,
                      coef: F64 | None) -> None:
        """Draw a quad that crosses the near plane: warp into its clipped polygon only."""
        K, W, H = self.K, self.W, self.H
        cp = _clip_near(corners_c, NEAR)
        if cp.shape[0] < 3:
            return
        pu = K[0, 0] * cp[:, 0] / cp[:, 2] + K[0, 2]
        pv = K[1, 1] * cp[:, 1] / cp[:, 2] + K[1, 2]
        xa = int(np.clip(np.floor(pu.min()), 0, W))
        xb = int(np.clip(np.ceil(pu.max()) + 1, 0, W))
        ya = int(np.clip(np.floor(pv.min()), 0, H))
        yb = int(np.clip(np.ceil(pv.max()) + 1, 0, H))
        rw, rh = xb - xa, yb - ya
        if rw <= 0 or rh <= 0:
            return
        Mi = np.linalg.inv(Ht) @ np.array([[1.0, 0.0, xa], [0.0, 1.0, ya], [0.0, 0.0, 1.0]])
        warped = cv2.warpPerspective(tex, Mi, (rw, rh), flags=_WARP,
                                     borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        pm = np.zeros((rh, rw), np.uint8)
        pts = np.round((np.column_stack([pu, pv]) - [xa, ya]) * 16).astype(np.int32)
        cv2.fillConvexPoly(pm, pts, 255, shift=4)
        # The clipped polygon is exactly the visible part of the quad.
        if self.scene.texture_alpha[tex_id]:
            ch = cv2.split(warped)
            gray, cover = ch[0], cv2.bitwise_and(cv2.compare(ch[1], 127, cv2.CMP_GT), pm)
        else:
            gray, cover = warped, pm
        cv2.copyTo(gray, cover, self._img[ya:yb, xa:xb])
        if dep is not None and coef is not None:
            self._write_depth(dep, coef, xa, xb, ya, yb, cover)

    def _write_depth(self, dep: F32, coef: F64, xa: int, xb: int, ya: int, yb: int,
                     cover: U8) -> None:
        """Depth of a plane over a screen box where coverage ≥ 50 % (1/z affine in pixels)."""
        if not np.isfinite(coef).all():
            return
        inv_z = coef[0] * self._uu[ya:yb, xa:xb] + coef[1] * self._vv[ya:yb, xa:xb] + coef[2]
        with np.errstate(divide="ignore"):
            zq = (1.0 / inv_z).astype(np.float32)
        np.copyto(dep[ya:yb, xa:xb], zq, where=(cover >= 128) & (zq > 0))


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
            mid = j == len(poses) // 2
            want_depth = (depth or lit) and mid
            img, dep = view.render(pose, want_depth)
            if want_depth and dep is not None:
                depth_img = dep.copy() if depth else None
                light_depth = dep.copy() if lit else None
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
        if lit:
            assert self.lighting is not None
            P = poses[len(poses) // 2]
            pose = P if side == 0 else P @ self._T_lr
            gain, trans, add = self.lighting.maps(pose, light_depth, time)
            # Scene light, then haze toward the airlight, then the lens's glare veil; the
            # auto-exposure gain multiplies the whole (it is the sensor's gain).
            air = np.float32(self.lighting.params.airlight)
            acc = (acc * gain - air) * trans + (air + add)
            acc *= np.float32(self.lighting.exposure(index))
        if motion_px is not None:
            acc = _line_blur(acc, motion_px)
        return self._sensor(acc, index, side), depth_img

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

    def _sensor(self, img: F32, index: int, side: int) -> U8:
        s = self.sensor
        g = self.gain(index) * (s.right_gain if side else 1.0)
        out = cv2.multiply(img, self._vignette, scale=g)
        if s.noise > 0:
            rng = np.random.default_rng([s.seed, int(index), side])
            bank = self._noise_bank[int(rng.integers(len(self._noise_bank)))]
            m = bank.shape[0] - img.shape[0]
            dy, dx = (int(v) for v in rng.integers(0, m, 2))
            out = cv2.add(out, bank[dy:dy + img.shape[0], dx:dx + img.shape[1]])
        return cv2.convertScaleAbs(cv2.max(out, 0.0))
