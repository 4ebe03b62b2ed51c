"""Procedural grayscale textures: world-anchored lattice noise (ground), local noise (objects).

The ground is one infinite procedural field sampled at several texel sizes (a mip chain built
by evaluation, not by filtering), so every level agrees with the others and any region can be
generated on demand; object textures are small images from a seeded ``numpy`` generator.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from numpy.typing import NDArray

from vslam.arrays import F32, U8

__all__ = [
    "GroundStyle",
    "backdrop_panorama",
    "building_texture",
    "bush_texture",
    "concrete_texture",
    "container_texture",
    "crate_texture",
    "fbm",
    "ground_texture",
    "lattice_field",
    "pole_texture",
    "rock_texture",
    "smoothstep",
    "to_u8",
]


_C1 = np.uint64(0x9E3779B97F4A7C15)
_C2 = np.uint64(0xC2B2AE3D27D4EB4F)
_C3 = np.uint64(0x165667B19E3779F9)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)


def _hash_uniform(ix: NDArray[np.int64], iy: NDArray[np.int64], key: int) -> F32:
    """Deterministic uniform values in [-1, 1] for integer lattice nodes (splitmix64 finaliser)."""
    with np.errstate(over="ignore"):
        h = (ix.astype(np.uint64) * _C1) ^ (iy.astype(np.uint64) * _C2)
        h ^= np.uint64(key & 0xFFFFFFFFFFFF) * _C3
        h ^= h >> np.uint64(30)
        h *= _M1
        h ^= h >> np.uint64(27)
        h *= _M2
        h ^= h >> np.uint64(31)
    return ((h >> np.uint64(40)).astype(np.float32) * np.float32(2.0 / (1 << 24))) - 1.0


def lattice_field(
    x0: float, y0: float, res: float, nx: int, ny: int, wavelength: float, key: int
) -> F32:
    """Value noise of lattice spacing ``wavelength`` (m) sampled on a texel grid.

    Texel ``(i, j)`` is centred at world ``(x0 + (j + .5)·res, y0 + (i + .5)·res)``. The same
    ``key`` gives the same field at every resolution and region (bicubic interpolation of
    hashed lattice values), which is what keeps the ground's mip levels consistent.
    """
    factor = wavelength / res
    if factor > 8.0:
        # Evaluate on a coarser aligned grid, then resize: OpenCV's warpAffine quantises source
        # coordinates to 1/32 px, which would staircase a field magnified thousands of times.
        nxc = max(2, math.ceil(nx * res / (wavelength / 6.0)))
        nyc = max(2, math.ceil(ny * res / (wavelength / 6.0)))
        resc_x = nx * res / nxc
        resc_y = ny * res / nyc
        coarse = _lattice_direct(x0, y0, resc_x, resc_y, nxc, nyc, wavelength, key)
        return cv2.resize(coarse, (nx, ny), interpolation=cv2.INTER_CUBIC)
    return _lattice_direct(x0, y0, res, res, nx, ny, wavelength, key)


def _lattice_direct(
    x0: float, y0: float, rx: float, ry: float, nx: int, ny: int, wavelength: float, key: int
) -> F32:
    """Bicubic lattice noise on an axis-aligned texel grid (texel sizes rx, ry)."""
    cx0 = x0 + 0.5 * rx
    cy0 = y0 + 0.5 * ry
    ix0 = math.floor(cx0 / wavelength) - 2
    iy0 = math.floor(cy0 / wavelength) - 2
    ix1 = math.floor((cx0 + (nx - 1) * rx) / wavelength) + 3
    iy1 = math.floor((cy0 + (ny - 1) * ry) / wavelength) + 3
    gx = np.arange(ix0, ix1 + 1, dtype=np.int64)
    gy = np.arange(iy0, iy1 + 1, dtype=np.int64)
    grid = _hash_uniform(gx[None, :], gy[:, None], key)
    m = np.array([[rx / wavelength, 0.0, cx0 / wavelength - ix0],
                  [0.0, ry / wavelength, cy0 / wavelength - iy0]])
    # Bicubic hides the lattice when a cell spans many texels; bilinear is enough below 4.
    interp = cv2.INTER_CUBIC if wavelength > 4.0 * min(rx, ry) else cv2.INTER_LINEAR
    return cv2.warpAffine(grid, m, (nx, ny), flags=interp | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_REFLECT)


def smoothstep(x: F32, width: float) -> F32:
    """0→1 linear ramp of half-width ``width`` around 0 (cheap soft threshold), float32."""
    t = x * np.float32(0.5 / width)
    t += np.float32(0.5)
    np.clip(t, 0.0, 1.0, out=t)
    return t


def to_u8(img: F32) -> U8:
    """Round and saturate a float image to uint8."""
    return np.clip(img + 0.5, 0, 255).astype(np.uint8)


class GroundStyle:
    """Fixed material recipe of the work-site ground: soil, gravel, asphalt, optional pavers.

    ``contrast`` scales every texture amplitude (feature density of the ground);
    thresholds ``t_soil``/``t_gravel``/``t_paver`` (noise units) are chosen by the world from
    quantiles so the material fractions match its parameters.
    """

    def __init__(
        self, seed: int, contrast: float, t_soil: float, t_gravel: float, t_paver: float | None
    ) -> None:
        self.seed = int(seed)
        self.contrast = float(contrast)
        self.t_soil = float(t_soil)
        self.t_gravel = float(t_gravel)
        self.t_paver = t_paver

    def key(self, k: int) -> int:
        """Noise key of layer ``k`` for this world."""
        return (self.seed * 1009 + k) & 0xFFFFFFFFFFFF

    def selectors(
        self, x0: float, y0: float, res: float, nx: int, ny: int
    ) -> tuple[F32, F32, F32]:
        """Low-frequency material selector fields (soil, gravel-vs-asphalt, pavers)."""
        s1 = 0.7 * lattice_field(x0, y0, res, nx, ny, 14.0, self.key(1))
        s1 += 0.3 * lattice_field(x0, y0, res, nx, ny, 5.0, self.key(2))
        s2 = 0.7 * lattice_field(x0, y0, res, nx, ny, 11.0, self.key(3))
        s2 += 0.3 * lattice_field(x0, y0, res, nx, ny, 4.0, self.key(4))
        s3 = lattice_field(x0, y0, res, nx, ny, 9.0, self.key(5))
        return s1, s2, s3


class _Layers:
    """Noise layers of one ground level's texel grid, faded out below the texel scale."""

    def __init__(self, style: GroundStyle, x0: float, y0: float, res: float, nx: int,
                 ny: int) -> None:
        self.style, self.x0, self.y0, self.res, self.nx, self.ny = style, x0, y0, res, nx, ny
        self.c = style.contrast

    def fade(self, lam: float) -> float:
        """Weight of a layer of wavelength ``lam``: 0 below 1.5 texels, 1 above 3."""
        return float(np.clip((lam / self.res - 1.5) / 1.5, 0.0, 1.0))

    def layer(self, lam: float, k: int) -> F32 | None:
        """Lattice noise of wavelength ``lam`` and key ``k`` (None when faded out)."""
        if self.fade(lam) <= 0.0:
            return None
        return lattice_field(self.x0, self.y0, self.res, self.nx, self.ny, lam,
                             self.style.key(k))

    def add_noise(self, acc: F32, lam: float, k: int, amp: float) -> None:
        """Add smooth noise of amplitude ``amp`` (scaled by contrast and fade) in place."""
        f = self.layer(lam, k)
        if f is not None:
            acc += np.float32(amp * self.c * self.fade(lam)) * f

    def add_blobs(self, acc: F32, lam: float, k: int, amp: float, thr: float = 0.0) -> None:
        """Sharp-edged blobs (thresholded noise): the corners FAST finds at scale ``lam``."""
        mean = 0.5 * amp * self.c
        f = self.layer(lam, k)
        if f is None:
            acc += np.float32(mean)
            return
        w = max(0.04, 2.5 * self.res / lam)
        fd = self.fade(lam)
        acc += np.float32(amp * self.c * fd) * smoothstep(f - np.float32(thr), w)
        acc += np.float32(mean * (1.0 - fd))

    def material(self, base: float, recipe: tuple[tuple[str, float, int, float, float], ...]
                 ) -> F32:
        """A material: constant ``base`` plus noise ("n") and blob ("b") layers in order."""
        acc = np.full((self.ny, self.nx), base, np.float32)
        for kind, lam, k, amp, thr in recipe:
            if kind == "n":
                self.add_noise(acc, lam, k, amp)
            else:
                self.add_blobs(acc, lam, k, amp, thr)
        return acc


#: Layers (kind, wavelength m, key, amplitude, blob threshold) of the ground materials.
_SOIL = (("n", 3.0, 10, 16, 0), ("n", 1.0, 11, 10, 0), ("b", 0.35, 12, 40, 0.1),
         ("b", 0.12, 13, -48, 0.2), ("b", 0.05, 14, 44, 0.25), ("b", 0.025, 15, -26, 0.35),
         ("n", 0.02, 16, 12, 0))
_GRAVEL = (("n", 2.0, 20, 10, 0), ("b", 0.5, 21, 26, 0.0), ("b", 0.14, 22, 40, 0.1),
           ("b", 0.05, 23, 64, 0.15), ("b", 0.025, 24, -40, 0.3), ("n", 0.02, 25, 10, 0))
_ASPHALT = (("n", 4.0, 30, 8, 0), ("b", 1.3, 31, 22, 0.25), ("b", 0.3, 32, -16, 0.35),
            ("b", 0.1, 38, 30, 0.4), ("b", 0.04, 33, 44, 0.35), ("b", 0.022, 34, -40, 0.3),
            ("n", 0.02, 36, 10, 0))


def ground_texture(style: GroundStyle, x0: float, y0: float, res: float, nx: int, ny: int) -> U8:
    """Ground gray levels on a texel grid of size ``res`` (m) with origin corner ``(x0, y0)``.

    Layers whose wavelength is below 1.5 texels are replaced by their mean (fading in between
    1.5 and 3 texels), so a coarse level looks like a filtered fine level.
    """
    L = _Layers(style, x0, y0, res, nx, ny)
    c = style.contrast
    s1, s2, s3 = style.selectors(x0, y0, res, nx, ny)
    rough = L.layer(0.6, 6)
    if rough is not None:
        s1 += np.float32(0.06 * L.fade(0.6)) * rough
        s2 += np.float32(0.06 * L.fade(0.6)) * rough
    bw = max(0.015, 1.5 * res / 3.0)
    w_soil = smoothstep(s1 - np.float32(style.t_soil), bw)
    w_grav = smoothstep(s2 - np.float32(style.t_gravel), bw)
    soil = L.material(96.0, _SOIL)
    grav = L.material(112.0, _GRAVEL)
    asph = _cracked(L, L.material(84.0, _ASPHALT))
    # Blend: soil over (gravel over asphalt).
    hard = asph + w_grav * (grav - asph)
    out = hard + w_soil * (soil - hard)
    if style.t_paver is not None:
        w_pav = smoothstep(s3 - np.float32(style.t_paver), bw)
        out += w_pav * (_pavers(x0, y0, res, nx, ny, c) - out)
    # Large-scale stains and damp patches shared by all materials.
    stain = L.layer(7.0, 40)
    if stain is not None:
        out *= np.float32(1.0) + np.float32(0.08 * c) * stain
    L.add_blobs(out, 2.5, 41, -14, 0.35)
    _add_grain(L, out)
    return to_u8(out)


def _cracked(L: _Layers, asph: F32) -> F32:
    """Asphalt with dark crack lines where it is broken (in place; returned for chaining)."""
    crack = L.layer(0.9, 35)
    broken = L.layer(0.35, 37)
    if crack is not None and broken is not None:
        cw = max(0.012, 1.0 * L.res / 0.9)
        line = 1.0 - smoothstep(np.abs(crack) - np.float32(cw), cw * 0.5)
        line *= smoothstep(broken - np.float32(0.15), 0.1)
        asph -= np.float32(40 * L.c * L.fade(0.9)) * line
    return asph


def _add_grain(L: _Layers, out: F32) -> None:
    """Texel-scale grain (statistically consistent across levels: amplitude halves per level)."""
    grain_amp = 9.0 * L.c * min(1.0, 0.01 / L.res)
    if grain_amp > 0.5:
        ix = np.floor((L.x0 + (np.arange(L.nx) + 0.5) * L.res) / L.res).astype(np.int64)
        iy = np.floor((L.y0 + (np.arange(L.ny) + 0.5) * L.res) / L.res).astype(np.int64)
        out += np.float32(grain_amp) * _hash_uniform(ix[None, :], iy[:, None], L.style.key(50))


def _pavers(x0: float, y0: float, res: float, nx: int, ny: int, c: float) -> F32:
    """Running-bond concrete pavers 0.4 × 0.2 m with a 4 × 4 repeating shade pattern."""
    xs = (x0 + (np.arange(nx, dtype=np.float64) + 0.5) * res)[None, :]
    ys = (y0 + (np.arange(ny, dtype=np.float64) + 0.5) * res)[:, None]
    row = np.floor(ys / 0.2)
    xb = xs / 0.4 + 0.5 * (row % 2)
    col = np.floor(xb)
    shade = (((col % 4) * 7 + (row % 4) * 5) % 9).astype(np.float32)
    out = (np.float32(120.0) + np.float32(6.0 * c) * shade).astype(np.float32)
    if res < 0.05:
        gx = np.abs(xb - col - 0.5) * 0.4
        gy = np.abs(ys / 0.2 - row - 0.5) * 0.2
        edge = np.minimum(0.2 - gx, 0.1 - gy).astype(np.float32)
        grout = 1.0 - smoothstep(edge - np.float32(0.008), max(0.004, res))
        out = out - np.float32(55.0 * c) * grout
    return np.ascontiguousarray(np.broadcast_to(out, (ny, nx)), dtype=np.float32)


# --------------------------------------------------------------------------- object textures
def fbm(rng: np.random.Generator, h: int, w: int, scales: list[float], amps: list[float]) -> F32:
    """Sum of bicubic value-noise octaves with the given cell sizes (px) and amplitudes."""
    out = np.zeros((h, w), np.float32)
    for s, a in zip(scales, amps, strict=True):
        s = max(1.0, float(s))
        gh, gw = int(h / s) + 4, int(w / s) + 4
        grid = rng.uniform(-1.0, 1.0, (gh, gw)).astype(np.float32)
        m = np.array([[1.0 / s, 0.0, 1.5], [0.0, 1.0 / s, 1.5]])
        out += np.float32(a) * cv2.warpAffine(
            grid, m, (w, h), flags=cv2.INTER_CUBIC | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_REFLECT,
        )
    return out


def _blobs(rng: np.random.Generator, h: int, w: int, cell: float, thr: float = 0.0) -> F32:
    """Sharp-edged 0/1 blobs of size ~``cell`` px (thresholded noise, softened by 1 px)."""
    f = fbm(rng, h, w, [cell], [1.0])
    return smoothstep(f - np.float32(thr), max(0.05, 1.5 / cell))


def _rgba(gray: F32, alpha: F32 | None = None) -> U8:
    """Stack gray and alpha (0..1 float, default opaque) into an (h, w, 2) uint8 texture."""
    a = np.full(gray.shape, 255, np.uint8) if alpha is None else to_u8(alpha * 255.0)
    return np.ascontiguousarray(np.dstack([to_u8(gray), a]))


def rock_texture(rng: np.random.Generator, w: int, h: int, shade: float) -> U8:
    """Weathered rock: blobby silhouette with a flat base, cracks, lichen spots, top-lit."""
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    cx, cy = (w - 1) / 2.0, float(h - 1)
    ang = np.arctan2(yy - cy, xx - cx)
    rr = np.hypot((xx - cx) / (w / 2.0), (yy - cy) / float(h))
    wob = np.zeros_like(ang)
    for k in range(2, 7):
        wob += np.float32(rng.uniform(0.03, 0.10) / k * 2) * np.cos(k * ang + rng.uniform(0, 6.3))
    alpha = smoothstep(np.float32(0.92) + wob - rr, 0.03)
    base = rng.uniform(95, 150)
    g = np.full((h, w), base, np.float32)
    g += fbm(rng, h, w, [w / 3, w / 8, 6, 2.5], [25, 18, 12, 8])
    g += 35 * _blobs(rng, h, w, max(3.0, w / 12), 0.35)
    g -= 40 * _blobs(rng, h, w, max(2.0, w / 25), 0.4)
    cr = fbm(rng, h, w, [max(4.0, w / 5)], [1.0])
    g -= 45 * (1.0 - smoothstep(np.abs(cr) - np.float32(0.03), 0.015))
    g *= np.float32(shade) * (1.15 - 0.35 * yy / max(1, h - 1))
    return _rgba(g, alpha)


def crate_texture(rng: np.random.Generator, w: int, h: int, shade: float) -> U8:
    """Wooden crate face: planks with grain, dark gaps, frame boards and nail heads."""
    plank = max(6, int(h / rng.integers(4, 8)))
    yy, xx = np.mgrid[0:h, 0:w]
    idx = yy // plank
    tone = (rng.uniform(-18, 18, idx.max() + 1)[idx]).astype(np.float32)
    g = np.float32(rng.uniform(120, 165)) + tone
    grain = fbm(rng, h, w, [40, 3], [1.0, 0.3])
    g += 14 * np.sin(xx.astype(np.float32) * 0.15 + 6 * grain).astype(np.float32)
    g -= 60 * ((yy % plank) < 2)
    fw = max(3, w // 12)
    frame = (xx < fw) | (xx >= w - fw) | (yy < fw) | (yy >= h - fw)
    g = np.where(frame, g - 25, g).astype(np.float32)
    g -= 70 * ((np.abs(xx - fw) < 1) | (np.abs(xx - (w - fw)) < 1))
    nails = (((xx - fw // 2) % max(8, plank)) < 2) & ((yy % plank) > plank // 2 - 2) & (
        (yy % plank) < plank // 2 + 1) & frame
    g = np.where(nails, 40, g).astype(np.float32)
    g += fbm(rng, h, w, [w / 4, 5], [10, 6])
    return _rgba(g * np.float32(shade))


def container_texture(rng: np.random.Generator, w: int, h: int, shade: float, px_m: float) -> U8:
    """Corrugated steel container wall: ribs, rust patches, labels, dents, dirt at the bottom."""
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    rib = 0.28 / px_m
    ribs = np.sign(np.sin(2 * np.pi * xx / rib)).astype(np.float32)
    g = np.float32(rng.uniform(80, 170)) + 22 * ribs
    g = cv2.GaussianBlur(g, (0, 0), max(0.6, rib * 0.08))
    g += fbm(rng, h, w, [w / 5, h / 4, 8], [14, 10, 5])
    rust = _blobs(rng, h, w, max(4.0, 0.5 / px_m), 0.45)
    g -= 45 * rust * _blobs(rng, h, w, max(3.0, 0.12 / px_m), -0.2)
    for _ in range(int(rng.integers(1, 4))):
        lw, lh = int(rng.uniform(0.4, 1.4) / px_m), int(rng.uniform(0.1, 0.5) / px_m)
        lx, ly = int(rng.uniform(0.05, 0.9) * w), int(rng.uniform(0.05, 0.6) * h)
        val = float(rng.choice([25.0, 235.0]))
        cv2.rectangle(g, (lx, ly), (lx + lw, ly + lh), val, -1)
        for k in range(int(rng.integers(2, 7))):
            cx = lx + int((k + 0.5) * lw / 7)
            cv2.rectangle(g, (cx, ly + lh // 4), (cx + max(1, lw // 14), ly + 3 * lh // 4),
                          255.0 - val, -1)
    g -= 30 * np.clip(1.0 - (h - yy) / (0.4 / px_m), 0, 1)
    g -= 50 * ((yy < 0.06 / px_m) | (yy > h - 0.06 / px_m))
    return _rgba(g * np.float32(shade))


def concrete_texture(rng: np.random.Generator, w: int, h: int, shade: float) -> U8:
    """Cast concrete block: pitted surface, stains, chipped dark edges."""
    g = np.float32(rng.uniform(135, 185)) + fbm(rng, h, w, [w / 3, 12, 4, 1.5], [18, 10, 7, 5])
    g -= 38 * _blobs(rng, h, w, 3.0, 0.55) + 22 * _blobs(rng, h, w, max(4.0, w / 6), 0.3)
    yy, xx = np.mgrid[0:h, 0:w]
    edge = np.minimum(np.minimum(xx, w - 1 - xx), np.minimum(yy, h - 1 - yy)).astype(np.float32)
    g -= 35 * np.clip(1.0 - edge / 4.0, 0, 1)
    return _rgba(g * np.float32(shade))


def pole_texture(rng: np.random.Generator, w: int, h: int, shade: float, px_m: float,
                 bark: bool = False) -> U8:
    """Marker pole (black/white bands on weathered paint), wooden pole, or tree bark."""
    yy = np.mgrid[0:h, 0:w][0].astype(np.float32)
    if not bark and rng.random() < 0.5:
        band = 0.4 / px_m
        g = np.where((yy // band) % 2 == 0, 185.0, 60.0).astype(np.float32)
    else:
        g = np.float32(rng.uniform(80, 120)) + fbm(rng, h, w, [max(2.0, w / 2), 30], [20, 12])
        g -= 40 * _blobs(rng, h, w, 4.0, 0.5)
    g += fbm(rng, h, w, [8, 2], [10, 6])
    return _rgba(g * np.float32(shade))


def bush_texture(rng: np.random.Generator, w: int, h: int, shade: float, tree: bool) -> U8:
    """Vegetation billboard: leafy speckle with holes inside a ragged (crown or bush) envelope."""
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    cx = (w - 1) / 2.0
    if tree:
        cy = (h - 1) / 2.0
        rr = np.hypot((xx - cx) / (w / 2.0), (yy - cy) / (h / 2.0))
    else:
        cy = float(h - 1)
        rr = np.hypot((xx - cx) / (w / 2.0), (yy - cy) / float(h))
    rag = fbm(rng, h, w, [max(4.0, w / 6), max(2.0, w / 18)], [1.0, 0.5])
    env = np.float32(0.9) + 0.18 * rag - rr
    leaf_cell = max(2.0, w / rng.uniform(25, 45))
    holes = _blobs(rng, h, w, leaf_cell * 1.6, -0.35)
    alpha = smoothstep(env, 0.03) * holes
    g = np.float32(rng.uniform(85, 120)) + 45 * _blobs(rng, h, w, leaf_cell, 0.1)
    g += 30 * _blobs(rng, h, w, leaf_cell * 0.5, 0.3) + fbm(rng, h, w, [w / 3], [18])
    g *= np.float32(shade) * (1.2 - 0.4 * yy / max(1, h - 1))
    return _rgba(g, alpha)


def building_texture(rng: np.random.Generator, w: int, h: int, shade: float, px_m: float) -> U8:
    """Industrial building wall: cladding panels, a window grid, doors, grime streaks."""
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    g = np.float32(rng.uniform(110, 190)) + fbm(rng, h, w, [w / 4, 20, 3], [14, 8, 5])
    panel = rng.uniform(0.8, 1.6) / px_m
    g -= 30 * ((xx % panel) < max(1.0, 0.04 / px_m))
    g -= 25 * np.clip(fbm(rng, h, w, [max(3.0, w / 40)], [1.0]), 0, 1) * (1 - yy / h)
    floors = max(1, int(h * px_m / 3.5))
    win_w, win_h = 1.4 / px_m, 1.2 / px_m
    pitch = rng.uniform(2.4, 4.0) / px_m
    for f in range(floors):
        y0 = int((f + 0.35) * h / floors)
        if rng.random() < 0.15:
            continue
        for x in np.arange(pitch * 0.5, w - win_w, pitch):
            lit = rng.random() >= 0.85
            val = float(rng.uniform(180, 230)) if lit else float(rng.uniform(20, 70))
            cv2.rectangle(g, (int(x), y0), (int(x + win_w), int(y0 + win_h)), val, -1)
            cv2.rectangle(g, (int(x), y0), (int(x + win_w), int(y0 + win_h)), 200.0, 1)
    dw = int(3.5 / px_m)
    dx = int(rng.uniform(0.1, 0.8) * w)
    cv2.rectangle(g, (dx, int(h - 4.0 / px_m)), (dx + dw, h), float(rng.uniform(40, 90)), -1)
    return _rgba(g * np.float32(shade))


def backdrop_panorama(rng: np.random.Generator, w: int, h: int, px_m: float) -> U8:
    """Far horizon band (tree lines, hills, sheds, cranes) with an opaque foot and sky cut-out.

    Rows run top (sky) to bottom (ground line); the lowest fifth is always opaque so the ring
    hides the ground beyond it.
    """
    hills = 0.35 + 0.25 * fbm(rng, 1, w, [w / 6, w / 25], [1.0, 0.4])[0]
    crowns = fbm(rng, 1, w, [max(2.0, 3.0 / px_m), max(1.5, 0.8 / px_m)], [1.0, 0.6])[0]
    trees = hills + 0.10 * crowns
    top = np.clip(trees, 0.12, 0.9) * h
    g = np.zeros((h, w), np.float32)
    yy = np.arange(h, dtype=np.float32)[:, None]
    alpha = (yy >= (h - top)[None, :]).astype(np.float32)
    g += np.float32(rng.uniform(95, 125)) + 35 * _blobs(rng, h, w, max(2.0, 1.2 / px_m), 0.1)
    g += 25 * _blobs(rng, h, w, max(1.5, 0.4 / px_m), 0.2) + fbm(rng, h, w, [w / 30], [15])
    # Sheds and buildings standing in front of the tree line.
    for _ in range(int(w * px_m / 60)):
        bw = int(rng.uniform(8, 35) / px_m)
        bh = int(rng.uniform(0.25, 0.75) * h)
        bx = int(rng.uniform(0, w - bw))
        tone = float(rng.uniform(110, 200))
        sub = g[h - bh:, bx:bx + bw]
        sub[:] = tone + fbm(rng, bh, bw, [max(2.0, bw / 5)], [12])
        for wy in np.arange(h - bh + 0.2 * bh, h - 0.15 * bh, max(3.0, 3.2 / px_m)):
            for wx in np.arange(bx + 0.8 / px_m, bx + bw - 1.5 / px_m, max(3.0, 2.5 / px_m)):
                cv2.rectangle(g, (int(wx), int(wy)), (int(wx + 1.2 / px_m), int(wy + 1.0 / px_m)),
                              tone - 80.0, -1)
        alpha[h - bh:, bx:bx + bw] = 1.0
    alpha[int(h * 0.8):, :] = 1.0
    haze = np.clip((h - yy) / h, 0, 1)
    g = g * (1 - 0.35 * haze) + 0.35 * haze * 170
    return _rgba(g, alpha)
