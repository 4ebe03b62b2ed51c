"""One pinhole view of the synthetic world: every surface is a plane, so every draw is one warp.

Per view: sky (cloud-plane homography) → ground (horizontal bands, each warped from the texture
level that matches its footprint, 2× vertical supersampling) → quads back to front (one
``cv2.warpPerspective`` of a gray+alpha texture into the quad's screen box, alpha-blended).
Depth, when asked, is not written per quad: each draw leaves its plane's id in an id buffer and
the depth image is evaluated once at the end (1/z is affine in pixels on a plane), so depth
costs one pass over the image, not one per overdrawn quad.
"""

from __future__ import annotations

import itertools
from typing import NamedTuple

import cv2
import numpy as np
from numpy.typing import NDArray

from vslam.arrays import F32, F64, U8
from vslam.camera import StereoCamera
from vslam.errors import SequenceError
from vslam.io.synthetic.scene import GroundLevel, Scene

__all__ = ["GROUND_FAR", "NEAR", "ViewRenderer"]

IDS = NDArray[np.uint8] | NDArray[np.uint16]

_WARP = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
#: Nearest distance (m) at which quads are drawn; closer parts are clipped.
NEAR = 0.05
#: Ground farther than this (camera depth, m) is left to the horizon ring.
GROUND_FAR = 400.0
#: Ids in the depth id buffer: sky (depth ∞), ground plane; quad k of a frame is FIRST_QUAD + k.
SKY_ID, GROUND_ID, FIRST_QUAD = 0, 1, 2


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


def _mark(ids: IDS, cover: U8, qid: int) -> None:
    """Set ``ids`` to ``qid`` where ``cover`` (0/255) is set. Ids grow in painter's order, so
    overwriting is a maximum: one OpenCV pass for 8-bit ids."""
    if ids.dtype == np.uint8:
        cv2.max(ids, cv2.bitwise_and(cover, qid), dst=ids)
    else:
        ids[cover > 0] = qid


class _Visible(NamedTuple):
    """Quads that survive culling, in painter's order, with what drawing them needs."""

    idx: NDArray[np.int64]  # scene quad indices
    corners: F64  # (k,4,3) camera-frame corners
    u: F64  # (k,4) projected corner columns
    v: F64  # (k,4) projected corner rows
    area: F64  # (k,) screen area (px²)
    clipped: NDArray[np.bool_]  # crosses the near plane


class _Warps(NamedTuple):
    """Per-quad texture choice and warps of the visible quads."""

    tid: NDArray[np.int64]  # texture index
    level: NDArray[np.int64]  # mip level
    Ht: F64  # (k,3,3) texel → pixel
    Mi: F64  # (k,3,3) screen-box pixel → texel
    boxes: NDArray[np.int64]  # (k,4) x0, x1, y0, y1 screen boxes
    good: NDArray[np.bool_]  # non-degenerate homography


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
        # Plane ids of the depth pass: 8 bits (cv2.LUT lookups) unless a view has > 254 quads.
        self._ids8 = np.zeros((self.H, self.W), np.uint8)
        self._ids16 = np.zeros((self.H, self.W), np.uint16)
        uu, vv = np.meshgrid(np.arange(self.W, dtype=np.float32),
                             np.arange(self.H, dtype=np.float32))
        self._uu, self._vv = uu, vv
        # Pixel coordinates about the principal point: keeps float32 1/z sums well conditioned.
        self._uc, self._vc = uu - np.float32(camera.cx), vv - np.float32(camera.cy)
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
        vis = self._visible(R, t, p_c) if self.scene.n_quads else None
        ids: IDS | None = None
        if depth:
            n_ids = FIRST_QUAD + (0 if vis is None else len(vis.idx))
            ids = self._ids8 if n_ids <= 256 else self._ids16
            ids.fill(SKY_ID)
        self._img.fill(128)
        # Linear function f(u,v) = world-z component of the ray K⁻¹(u,v,1) (unit camera depth).
        g = R_wc[2, :] @ self.Kinv
        self._draw_sky(R, t, g, p_c)
        if p_c[2] > 1e-3:
            self._draw_ground(R, t, g, p_c, ids)
        coef = self._draw_quads(vis, R, t, ids) if vis is not None else np.zeros((0, 3))
        if ids is None:
            return self._img, None
        ground = -g / p_c[2] if p_c[2] > 1e-3 else np.full(3, np.nan)
        return self._img, self._depth_from_ids(ids, ground, coef)

    def _depth_from_ids(self, ids: IDS, ground: F64, coef: F64) -> F32:
        """Depth image from the id buffer: per pixel 1/z = a·u + b·v + c of the plane drawn
        there (sky and non-positive 1/z → ∞)."""
        n = 256 if ids.dtype == np.uint8 else FIRST_QUAD + coef.shape[0]
        table = np.zeros((n, 3), np.float64)
        table[GROUND_ID] = ground
        table[FIRST_QUAD:FIRST_QUAD + coef.shape[0]] = coef
        # Re-centre on the principal point: c' = c + a·cx + b·cy.
        table[:, 2] += table[:, 0] * self.camera.cx + table[:, 1] * self.camera.cy
        t32 = np.nan_to_num(table, nan=0.0).astype(np.float32)

        def look(col: int) -> F32:
            """Per-pixel coefficient ``col`` of the plane drawn there."""
            if ids.dtype == np.uint8:
                return cv2.LUT(ids, t32[:, col])
            return np.take(t32[:, col], ids)

        inv_z = cv2.multiply(look(0), self._uc)
        inv_z += cv2.multiply(look(1), self._vc)
        inv_z += look(2)
        dep = self._depth
        dep.fill(np.inf)
        np.divide(np.float32(1.0), inv_z, out=dep, where=inv_z > 0)
        return dep

    def _rows(self, g: F64) -> tuple[F64, F64]:
        """Per-row min and max over columns of f(u,v) = g·(u,v,1)."""
        v = np.arange(self.H, dtype=np.float64)
        f0 = g[1] * v + g[2]
        f1 = f0 + g[0] * (self.W - 1)
        return np.minimum(f0, f1), np.maximum(f0, f1)

    def _draw_sky(self, R: F64, t: F64, g: F64, p_c: F64) -> None:
        """Cloud plane over the rows that reach above the ground's far limit."""
        sky = self.scene.sky
        thr = -p_c[2] / GROUND_FAR if p_c[2] > 0 else 0.0
        _fmin, fmax = self._rows(g)
        rows = np.nonzero(fmax > thr)[0]
        if rows.size == 0:
            return
        v1 = int(rows.max()) + 1
        Hs = _homography_plane(self.K, R, t, sky.level, sky.height)
        # The cloud layer is smooth: warp at 1/4 resolution and upsample.
        f = 4
        A = np.array([[f, 0.0, 0.5 * f - 0.5], [0.0, f, 0.5 * f - 0.5], [0.0, 0.0, 1.0]])
        wq, hq = -(-self.W // f), -(-v1 // f)
        M = np.linalg.inv(Hs) @ A
        small = cv2.warpPerspective(sky.level.image, M, (wq, hq),
                                    flags=_WARP, borderMode=cv2.BORDER_REPLICATE)
        # Quarter pixels at or past the horizon (w ≤ 0: the plane behind the camera), or so
        # near it that the texel coordinates overflow OpenCV's fixed point (it returns garbage,
        # e.g. 255), take the nearest valid quarter pixel of their column, so the upsample does
        # not blend them into the rows above the horizon. Validity is linear constraints on
        # (x, y): a row valid at both ends is valid throughout, and each column's valid pixels
        # are one run [lo, hi].
        yq = np.arange(hq, dtype=np.float64)[:, None]

        def valid(x: F64, y: F64) -> NDArray[np.bool_]:
            X, Y, w = (M[k, 0] * x + M[k, 1] * y + M[k, 2] for k in range(3))
            return w > 1e-6 * np.maximum(np.abs(X), np.abs(Y))  # in front, |texel| < 1e6

        part = np.nonzero(~valid(np.array([0.0, wq - 1.0]), yq).all(axis=1))[0]
        if part.size:
            ok = np.ones((hq, wq), dtype=bool)
            ok[part] = valid(np.arange(wq, dtype=np.float64), yq[part])
            lo, hi = np.argmax(ok, axis=0), hq - 1 - np.argmax(ok[::-1], axis=0)
            src = np.where(ok.any(axis=0), np.clip(part[:, None], lo, hi), part[:, None])
            small[part] = small[src, np.arange(wq)]
        big = cv2.resize(small, (wq * f, hq * f), interpolation=cv2.INTER_LINEAR)
        self._img[:v1] = big[:v1, :self.W]

    def _ground_bands(self, R: F64, t: F64, g: F64, va: int, vb: int, thr: float
                      ) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """Texture level and vertical supersampling of every 8th row in [va, vb): the level
        whose texel matches the footprint there and that covers the visible ground."""
        base = GroundLevel(1.0, -0.5, -0.5, self.scene.ground[0].image[:1, :1])
        # Homography image → ground metres (level-independent), for footprints and extents.
        Hm = np.linalg.inv(_homography_plane(self.K, R, t, base, 0.0))
        samp_v = np.arange(va, vb, 8, dtype=np.float64)
        cols = np.array([0.0, 0.25, 0.5, 0.75, 1.0]) * (self.W - 1)
        U, V = np.meshgrid(cols, samp_v)
        valid = g[0] * U + g[1] * V + g[2] < thr
        P = np.stack([U, V, np.ones_like(U)], axis=-1) @ Hm.T
        w = P[..., 2]
        w = np.where(np.abs(w) < 1e-12, 1e-12, w)
        X, Y = P[..., 0] / w, P[..., 1] / w
        su = np.hypot((Hm[0, 0] - X * Hm[2, 0]) / w, (Hm[1, 0] - Y * Hm[2, 0]) / w)
        sv_raw = np.hypot((Hm[0, 1] - X * Hm[2, 1]) / w, (Hm[1, 1] - Y * Hm[2, 1]) / w)
        # Rows seen at a grazing angle (range footprint ≫ lateral) get 2× vertical supersampling.
        aniso = np.where(valid, sv_raw / np.maximum(su, 1e-12), 0.0).max(axis=1)
        row_ss = np.where(aniso > 2.2, self.ss, 1)
        want = np.sqrt(su * np.maximum(su, sv_raw / row_ss[:, None]))
        lvl = np.floor(np.log2(np.maximum(want, 1e-9) / self._level_res[0]) + 0.25)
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
        return np.maximum(row_lvl, need), row_ss

    def _draw_ground(self, R: F64, t: F64, g: F64, p_c: F64, ids: IDS | None) -> None:
        """Ground plane in bands of constant texture level below the horizon."""
        thr = -p_c[2] / GROUND_FAR
        fmin, fmax = self._rows(g)
        ground_rows = np.nonzero(fmin < thr)[0]
        if ground_rows.size == 0:
            return
        va = int(ground_rows.min())
        vb = int(ground_rows.max()) + 1
        row_lvl, row_ss = self._ground_bands(R, t, g, va, vb, thr)
        # Group sample rows into bands of constant level.
        key = row_lvl * 8 + row_ss
        starts = [0, *np.nonzero(np.diff(key))[0] + 1, key.shape[0]]
        for a, b in itertools.pairwise(starts):
            r0 = va + a * 8
            r1 = min(vb, va + b * 8)
            if r1 > r0:
                self._draw_band(R, t, g, thr, self.scene.ground[row_lvl[a]], int(row_ss[a]),
                                r0, r1, bool(fmax[r0:r1].max() < thr), ids)

    def _draw_band(self, R: F64, t: F64, g: F64, thr: float, level: GroundLevel, ss: int,
                   r0: int, r1: int, full: bool, ids: IDS | None) -> None:
        """Rows [r0, r1) of ground from one texture level (``full``: no horizon in them)."""
        Mi = np.linalg.inv(_homography_plane(self.K, R, t, level, 0.0))
        A = np.array([[1.0, 0.0, 0.0], [0.0, 1.0 / ss, r0 + 0.5 / ss - 0.5], [0, 0, 1.0]])
        n = r1 - r0
        dst = self._img[r0:r1] if full else np.empty((n, self.W), np.uint8)
        if ss > 1:
            band = cv2.warpPerspective(level.image, Mi @ A, (self.W, n * ss), flags=_WARP,
                                       borderMode=cv2.BORDER_REPLICATE)
            # Box-average the two sub-rows (strided views; much cheaper than resize).
            cv2.addWeighted(band[0::2], 0.5, band[1::2], 0.5, 0.0, dst=dst)
        else:
            cv2.warpPerspective(level.image, Mi @ A, (self.W, n), dst=dst, flags=_WARP,
                                borderMode=cv2.BORDER_REPLICATE)
        if full:
            if ids is not None:
                ids[r0:r1] = GROUND_ID
            return
        mask = g[0] * self._uu[r0:r1] + g[1] * self._vv[r0:r1] + g[2] < thr
        np.copyto(self._img[r0:r1], dst, where=mask)
        if ids is not None:
            ids[r0:r1][mask] = GROUND_ID

    def _visible(self, R: F64, t: F64, p_c: F64) -> _Visible | None:
        """Cull quads (behind, back-facing, off screen, sub-pixel) and sort far to near."""
        s = self.scene
        C = self._corners @ R.T + t  # (M,4,3) camera coordinates
        front = C[..., 2].max(axis=1) > NEAR
        facing = s.two_sided | (np.einsum("ij,ij->i", s.normal, p_c[None, :] - s.center) > 0)
        cand = np.nonzero(front & facing)[0]
        if cand.size == 0:
            return None
        Cc = C[cand]
        zc = Cc[..., 2]
        clipped = zc.min(axis=1) <= NEAR
        K = self.K
        zs = np.where(zc > NEAR, zc, NEAR)
        u = K[0, 0] * Cc[..., 0] / zs + K[0, 2]
        v = K[1, 1] * Cc[..., 1] / zs + K[1, 2]
        on = clipped | ((u.max(axis=1) >= -1) & (u.min(axis=1) <= self.W)
                        & (v.max(axis=1) >= -1) & (v.min(axis=1) <= self.H))
        # Screen area (shoelace) for mip selection and culling of sub-pixel quads.
        area = 0.5 * np.abs(
            (u * np.roll(v, -1, axis=1) - np.roll(u, -1, axis=1) * v).sum(axis=1))
        on &= clipped | (area > 10.0)
        sel = np.nonzero(on)[0]
        if sel.size == 0:
            return None
        idx = cand[sel]
        # Painter's order: objects far to near, then quads far to near within an object.
        obj_key = np.linalg.norm(s.obj_center[s.obj[idx]] - p_c, axis=1)
        obj_key = np.where(self._is_backdrop[idx], 1e9, obj_key)
        quad_key = np.linalg.norm(s.center[idx] - p_c, axis=1)
        order = sel[np.lexsort((-quad_key, -obj_key))]
        return _Visible(cand[order], Cc[order], u[order], v[order], area[order], clipped[order])

    def _warps(self, vis: _Visible, R: F64, t: F64) -> _Warps:
        """Mip level (texels per pixel ≈ 1), texel → pixel homography and screen box per quad."""
        s, K, W, H = self.scene, self.K, self.W, self.H
        idx = vis.idx
        tid = s.texture[idx]
        wh0 = self._tex_wh[tid, 0]
        ratio = np.sqrt(wh0[:, 0] * wh0[:, 1] / np.maximum(vis.area, 1.0))
        level = np.clip(np.floor(np.log2(np.maximum(ratio, 1.0)) + 0.3), 0,
                        self._tex_levels[tid] - 1).astype(np.int64)
        wh = self._tex_wh[tid, level]
        eu = (s.edge_u[idx] @ R.T) / wh[:, 0:1]
        ev = (s.edge_v[idx] @ R.T) / wh[:, 1:2]
        # Texel centre (c, r) ↦ quad (c+½)/w, (r+½)/h; padded textures start one texel early.
        off = np.where(self._tex_alpha[tid], -0.5, 0.5)[:, None]
        ro = s.origin[idx] @ R.T + t + off * (eu + ev)
        Ht = K[None] @ np.stack([eu, ev, ro], axis=2)  # texel → pixel, (k,3,3)
        x0 = np.clip(np.floor(vis.u.min(axis=1)), 0, W).astype(np.int64)
        x1 = np.clip(np.ceil(vis.u.max(axis=1)) + 1, 0, W).astype(np.int64)
        y0 = np.clip(np.floor(vis.v.min(axis=1)), 0, H).astype(np.int64)
        y1 = np.clip(np.ceil(vis.v.max(axis=1)) + 1, 0, H).astype(np.int64)
        det = np.linalg.det(Ht)
        good = np.abs(det) > 1e-12 * np.abs(Ht).max(axis=(1, 2)) ** 3
        Ht[~good] = np.eye(3)
        Mi = np.linalg.inv(Ht)
        # Shift so the warp's destination is the quad's screen box.
        Mi[:, :, 2] += Mi[:, :, 0] * x0[:, None] + Mi[:, :, 1] * y0[:, None]
        return _Warps(tid, level, Ht, Mi, np.column_stack([x0, x1, y0, y1]), good)

    def _plane_coefs(self, vis: _Visible, R: F64, t: F64) -> F64:
        """(k,3) per quad: 1/z = a·u + b·v + c over its plane (NaN rows for planes through
        the camera centre)."""
        s = self.scene
        n_c = s.normal[vis.idx] @ R.T
        d_c = np.einsum("ij,ij->i", n_c, s.origin[vis.idx] @ R.T + t)
        return (n_c @ self.Kinv) / np.where(np.abs(d_c) > 1e-12, d_c, np.nan)[:, None]

    def _draw_quads(self, vis: _Visible, R: F64, t: F64, ids: IDS | None) -> F64:
        """Quads far to near; with ``ids``, each leaves FIRST_QUAD + its draw index where it
        covers ≥ 50 %. Returns the draw order's plane coefficients (:meth:`_plane_coefs`)."""
        wp = self._warps(vis, R, t)
        coef = self._plane_coefs(vis, R, t) if ids is not None else np.zeros((0, 3))
        depth_ok = np.isfinite(coef).all(axis=1).tolist() if ids is not None else []
        textures = self.scene.textures
        alpha_tex = self._tex_alpha[wp.tid].tolist()
        tids, lvls = wp.tid.tolist(), wp.level.tolist()
        boxes = wp.boxes.tolist()
        clip_l, good_l = vis.clipped.tolist(), wp.good.tolist()
        # Corner polygons for the id buffer, 1/16 px fixed point (all quads in one go).
        polys = (np.round(np.stack([vis.u, vis.v], axis=-1) * 16).astype(np.int32)
                 if ids is not None else None)
        for k in range(len(tids)):
            if not good_l[k]:
                continue
            tex = textures[tids[k]][lvls[k]]
            qid = FIRST_QUAD + k if ids is not None and depth_ok[k] else None
            if clip_l[k]:
                self._draw_clipped(alpha_tex[k], tex, wp.Ht[k], vis.corners[k], ids, qid)
                continue
            xa, xb, ya, yb = boxes[k]
            if xb <= xa or yb <= ya:
                continue
            if alpha_tex[k]:
                self._blit_alpha(tex, wp.Mi[k], xa, xb, ya, yb, ids, qid)
                continue
            cv2.warpPerspective(tex, wp.Mi[k], (xb - xa, yb - ya), dst=self._img[ya:yb, xa:xb],
                                flags=_WARP, borderMode=cv2.BORDER_TRANSPARENT)
            if polys is not None and qid is not None:
                cv2.fillConvexPoly(ids, polys[k], qid, shift=4)
        return coef

    def _blit_alpha(self, tex: U8, Mi: F64, xa: int, xb: int, ya: int, yb: int,
                    ids: IDS | None, qid: int | None) -> None:
        """Warp a gray+alpha texture into a screen box; copy where alpha > ½."""
        ch = cv2.split(cv2.warpPerspective(tex, Mi, (xb - xa, yb - ya), flags=_WARP,
                                           borderMode=cv2.BORDER_CONSTANT, borderValue=0))
        cover = cv2.compare(ch[1], 127, cv2.CMP_GT)
        cv2.copyTo(ch[0], cover, self._img[ya:yb, xa:xb])
        if ids is not None and qid is not None:
            _mark(ids[ya:yb, xa:xb], cover, qid)

    def _draw_clipped(self, alpha: bool, tex: U8, Ht: F64, corners_c: F64, ids: IDS | None,
                      qid: int | None) -> None:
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
        if alpha:
            ch = cv2.split(warped)
            gray, cover = ch[0], cv2.bitwise_and(cv2.compare(ch[1], 127, cv2.CMP_GT), pm)
        else:
            gray, cover = warped, pm
        cv2.copyTo(gray, cover, self._img[ya:yb, xa:xb])
        if ids is not None and qid is not None:
            _mark(ids[ya:yb, xa:xb], cover, qid)
