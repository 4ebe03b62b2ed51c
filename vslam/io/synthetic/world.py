"""Procedural outdoor work site built from a seed: textured ground, objects, far structures, sky.

Everything is a textured plane so the renderer only warps: the ground is one plane with a
chain of texture levels (0.8 cm texels near the path, coarser farther out); objects are planar
quads (box faces, crossed billboards for rocks and vegetation); a ring of quads carries the far
horizon; a high cloud plane is the sky. Layout keeps a corridor around the path clear.
"""

from __future__ import annotations

import hashlib
import math
from collections import OrderedDict
from dataclasses import dataclass, fields

import cv2
import numpy as np

from vslam.arrays import F64, U8
from vslam.errors import SequenceError
from vslam.io.synthetic import texture as tx
from vslam.io.synthetic.scene import GroundLevel, Scene, SceneObject, SkyPlane, pyramid

__all__ = [
    "PRESETS",
    "GroundLevel",
    "Scene",
    "SceneObject",
    "SkyPlane",
    "WorldParams",
    "build_scene",
    "cached_scene",
    "preset",
]

#: Soft ground shadow ellipse (cx, cy, a, b, angle), metres and radians.
Shadow = tuple[float, float, float, float, float]


@dataclass(frozen=True)
class WorldParams:
    """Knobs of the procedural world (all have defaults; presets override some).

    ``density`` scales object counts, ``ground_contrast`` the ground texture amplitude,
    ``min_distance``/``max_distance`` bound object distance from the path (m), ``repetition``
    (0..1) makes objects share textures and adds periodic paving, ``soil``/``gravel``/``asphalt``
    are ground material fractions, ``far_structures`` counts buildings beyond ``max_distance``.
    """

    seed: int = 0
    density: float = 1.0
    ground_contrast: float = 1.0
    min_distance: float = 2.0
    max_distance: float = 40.0
    repetition: float = 0.0
    soil: float = 0.45
    gravel: float = 0.35
    asphalt: float = 0.20
    far_structures: int = 12
    backdrop_radius: float = 180.0
    ground_texel: float = 0.008
    sky_contrast: float = 1.0

    def __post_init__(self) -> None:
        checks = [
            ("density", self.density >= 0),
            ("ground_contrast", 0 <= self.ground_contrast <= 3),
            ("min_distance", self.min_distance >= 0.5),
            ("max_distance", self.max_distance > self.min_distance),
            ("repetition", 0 <= self.repetition <= 1),
            ("soil", self.soil >= 0), ("gravel", self.gravel >= 0), ("asphalt", self.asphalt >= 0),
            ("soil+gravel+asphalt", self.soil + self.gravel + self.asphalt > 0),
            ("far_structures", self.far_structures >= 0),
            ("backdrop_radius", self.backdrop_radius >= self.max_distance + 40),
            ("ground_texel", 0.002 <= self.ground_texel <= 0.1),
            ("sky_contrast", 0 <= self.sky_contrast <= 3),
        ]
        for name, ok in checks:
            if not ok:
                raise SequenceError(f"world parameter {name} out of range: {self}")

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        """Names of all parameters (the keys a preset file may set)."""
        return tuple(f.name for f in fields(cls))


#: Built-in presets; ``datasets/presets/<name>.yaml`` mirror these (a test keeps them equal).
PRESETS: dict[str, dict[str, float | int]] = {
    "default": {},
    "sparse": {
        "density": 0.25, "ground_contrast": 0.45, "soil": 0.1, "gravel": 0.15, "asphalt": 0.75,
        "far_structures": 4, "sky_contrast": 0.5,
    },
    "repetitive": {
        "repetition": 1.0, "soil": 0.25, "gravel": 0.25, "asphalt": 0.5, "density": 1.2,
    },
    # Its terrain, calibration and light keys are in sequence.PRESET_SITE.
    "rough-site": {"soil": 0.55, "gravel": 0.35, "asphalt": 0.10},
}


def preset(name: str, **overrides: float | int) -> WorldParams:
    """World parameters of a named preset with overrides applied."""
    if name not in PRESETS:
        raise SequenceError(f"unknown world preset {name!r}: expected one of "
                            f"{', '.join(sorted(PRESETS))}")
    return WorldParams(**{**PRESETS[name], **overrides})  # type: ignore[arg-type]


# --------------------------------------------------------------------------- layout helpers
def _dist_to_path(pts: F64, path_xy: F64) -> F64:
    """Distance (m) from (K,2) points to the polyline ``path_xy`` (vectorised over both)."""
    a = path_xy[:-1]
    b = path_xy[1:]
    ab = b - a
    denom = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12)
    out = np.full(pts.shape[0], np.inf)
    for lo in range(0, pts.shape[0], 256):
        p = pts[lo:lo + 256, None, :]
        t = np.clip(np.einsum("kij,ij->ki", p - a[None], ab) / denom, 0.0, 1.0)
        d = np.linalg.norm(p - (a[None] + t[..., None] * ab[None]), axis=2)
        out[lo:lo + 256] = d.min(axis=1)
    return out


def _thin_path(path_xy: F64, step: float = 0.5) -> F64:
    """Subsample a dense path to about one point per ``step`` metres (keeps the ends)."""
    if path_xy.shape[0] < 2:
        return np.vstack([path_xy, path_xy + 1e-3])
    seg = np.linalg.norm(np.diff(path_xy, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(2, int(cum[-1] / step) + 1)
    idx = np.searchsorted(cum, np.linspace(0.0, cum[-1], n)).clip(0, path_xy.shape[0] - 1)
    return path_xy[np.unique(idx)]


class _Builder:
    """Accumulates quads and textures while the layout is generated."""

    def __init__(self, params: WorldParams, sun: F64) -> None:
        self.params = params
        self.sun = sun
        self.textures: list[list[U8]] = []
        self.texture_alpha: list[bool] = []
        self.objects: list[SceneObject] = []
        self.quads: list[tuple[F64, F64, F64, F64, bool, int, int]] = []
        self.pool: dict[str, list[int]] = {}

    def shade(self, n: F64) -> float:
        """Lambert-plus-ambient brightness of a face with outward normal ``n``."""
        return 0.62 + 0.38 * max(0.0, float(n @ self.sun))

    def texture(self, tex: U8) -> int:
        levels, has_alpha = pyramid(tex)
        self.textures.append(levels)
        self.texture_alpha.append(has_alpha)
        return len(self.textures) - 1

    def quad(self, o: F64, u: F64, v: F64, n: F64, two: bool, tex: int) -> None:
        self.quads.append((o, u, v, n, two, tex, len(self.objects)))

    def finish_object(self, kind: str, x: float, y: float, yaw: float,
                      size: tuple[float, float, float], first: int) -> None:
        self.objects.append(SceneObject(kind, x, y, yaw, size, first, len(self.quads) - first))

    def reuse(self, kind: str, rng: np.random.Generator) -> list[int] | None:
        """With probability ``repetition``, textures of an earlier object of this kind."""
        prior = self.pool.get(kind)
        if prior and rng.random() < self.params.repetition:
            return prior
        return None

    # -------------------------------------------------------------- object kinds
    def box(self, rng: np.random.Generator, kind: str, x: float, y: float, yaw: float,
            size: tuple[float, float, float], z0: float = 0.0) -> None:
        """Axis-aligned (in its yaw) box: four textured walls and a roof, one-sided."""
        length, width, height = size
        first = len(self.quads)
        c, s = math.cos(yaw), math.sin(yaw)
        ax = np.array([c, s, 0.0])
        ay = np.array([-s, c, 0.0])
        up = np.array([0.0, 0.0, 1.0])
        ctr = np.array([x, y, z0])
        hl, hw = 0.5 * length, 0.5 * width
        # Walls: (outward normal, half-extent along normal, wall width vector direction, width)
        walls = [(ax, hl, ay, width), (ay, hw, -ax, length), (-ax, hl, -ay, width),
                 (-ay, hw, ax, length)]
        reuse = self.reuse(kind, rng)
        tex_ids: list[int] = []
        for k, (n, half, along, wlen) in enumerate(walls):
            if reuse is not None:
                tid = reuse[k % len(reuse)]
            else:
                tid = self.texture(self.face_texture(rng, kind, wlen, height, self.shade(n)))
            tex_ids.append(tid)
            o = ctr + n * half - along * (0.5 * wlen) + up * height
            self.quad(o, along * wlen, -up * height, n, False, tid)
        if kind in ("pole", "trunk"):
            if kind not in self.pool:
                self.pool[kind] = tex_ids
            self.finish_object(kind, x, y, yaw, size, first)
            return
        if reuse is not None and len(reuse) > 4:
            tid = reuse[4]
        else:
            tid = self.texture(self.face_texture(rng, kind + "-top", width, length, self.shade(up)))
        tex_ids.append(tid)
        o = ctr + up * height - ax * hl + ay * hw
        self.quad(o, -ay * width, ax * length, up, False, tid)
        if kind not in self.pool:
            self.pool[kind] = tex_ids
        self.finish_object(kind, x, y, yaw, size, first)

    def face_texture(self, rng: np.random.Generator, kind: str, w_m: float, h_m: float,
                     shade: float) -> U8:
        """Texture image for one box face of a given kind and metric size."""
        px = {"container": 0.02, "building": 0.05}.get(kind.split("-")[0], 0.01)
        w = int(np.clip(w_m / px, 4, 1024))
        h = int(np.clip(h_m / px, 4, 1024))
        base = kind.split("-")[0]
        if base == "container":
            return tx.container_texture(rng, w, h, shade, w_m / w)
        if base == "building":
            return tx.building_texture(rng, w, h, shade, w_m / w)
        if base in ("pole", "trunk"):
            return tx.pole_texture(rng, w, h, shade, h_m / h, bark=base == "trunk")
        if base == "crate":
            return tx.crate_texture(rng, w, h, shade)
        if base == "rock":
            # Boulders are drawn as opaque blocks: the rock surface without its silhouette.
            return np.ascontiguousarray(tx.rock_texture(rng, w, h, shade)[:, :, 0])
        return tx.concrete_texture(rng, w, h, shade)

    def billboard(self, rng: np.random.Generator, kind: str, x: float, y: float, yaw: float,
                  width: float, height: float, z0: float = 0.0) -> None:
        """Crossed billboard as four fins radiating from a vertical axis (two-sided, alpha)."""
        first = len(self.quads)
        px = 0.01 if width < 3.0 else 0.02
        w = int(np.clip(width / px, 8, 768))
        h = int(np.clip(height / px, 8, 768))
        reuse = self.reuse(kind, rng)
        tex_ids: list[int] = []
        for pair in range(2):
            if reuse is not None:
                ids = reuse[2 * pair:2 * pair + 2]
            else:
                if kind == "rock":
                    full = tx.rock_texture(rng, w, h, 0.9)
                else:
                    full = tx.bush_texture(rng, w, h, 0.95, tree=kind == "tree-crown")
                ids = [self.texture(np.ascontiguousarray(full[:, : w // 2])),
                       self.texture(np.ascontiguousarray(full[:, w // 2:]))]
            tex_ids.extend(ids)
            ang = yaw + pair * 0.5 * math.pi
            d = np.array([math.cos(ang), math.sin(ang), 0.0])
            n = np.array([-d[1], d[0], 0.0])
            axis_top = np.array([x, y, z0 + height])
            for side, tid in enumerate(ids):
                # Left half spans -d·width/2 → axis, right half axis → +d·width/2.
                o = axis_top - d * (0.5 * width) if side == 0 else axis_top.copy()
                self.quad(o, d * (0.5 * width), np.array([0.0, 0.0, -height]), n, True, tid)
        if kind not in self.pool:
            self.pool[kind] = tex_ids
        self.finish_object(kind, x, y, yaw, (width, width, height + z0), first)

    def backdrop(self, rng: np.random.Generator, cx: float, cy: float, radius: float) -> None:
        """Ring of inward-facing quads carrying the far horizon panorama."""
        k = 24
        height = 45.0
        px = 0.2
        seg = 2 * radius * math.sin(math.pi / k)
        w = int(seg * k / px)
        h = int((height + 3.0) / px)
        pano = tx.backdrop_panorama(rng, w, h, px)
        first = len(self.quads)
        sw = w // k
        for i in range(k):
            a0 = 2 * math.pi * i / k
            a1 = 2 * math.pi * (i + 1) / k
            p0 = np.array([cx + radius * math.cos(a0), cy + radius * math.sin(a0), height])
            p1 = np.array([cx + radius * math.cos(a1), cy + radius * math.sin(a1), height])
            u = p1 - p0
            n = np.array([cx, cy, height]) - 0.5 * (p0 + p1)
            n[2] = 0.0
            n /= np.linalg.norm(n)
            # Seen from inside the ring, a0 → a1 runs right-to-left, so flip the slice.
            sl = pano[:, i * sw:(i + 1) * sw][:, ::-1]
            tid = self.texture(np.ascontiguousarray(sl))
            self.quad(p1, -u, np.array([0.0, 0.0, -(height + 3.0)]), n, False, tid)
        self.finish_object("backdrop", cx, cy, 0.0, (2 * radius, 2 * radius, height), first)


def _ground_levels(
    style: tx.GroundStyle, bbox: tuple[float, float, float, float], base_res: float,
    outer: float, shadows: list[Shadow],
) -> list[GroundLevel]:
    """Texture levels at base_res·2^k, each covering the path box plus a growing margin."""
    levels: list[GroundLevel] = []
    xmin, ymin, xmax, ymax = bbox
    margin = 4.0
    res = base_res
    while True:
        m = margin
        x0 = math.floor((xmin - m) / res) * res
        y0 = math.floor((ymin - m) / res) * res
        nx = math.ceil((xmax + m - x0) / res)
        ny = math.ceil((ymax + m - y0) / res)
        img = tx.ground_texture(style, x0, y0, res, nx, ny)
        _bake_shadows(img, x0, y0, res, shadows)
        levels.append(GroundLevel(res, x0, y0, img))
        if m >= outer:
            break
        margin *= 2.0
        res *= 2.0
    return levels


def _bake_shadows(img: U8, x0: float, y0: float, res: float,
                  shadows: list[Shadow]) -> None:
    """Darken soft elliptical shadows (cx, cy, a, b, angle) into a ground level in place."""
    h, w = img.shape
    mask = np.zeros((h, w), np.float32)
    for cx, cy, a, b, ang in shadows:
        u, v = (cx - x0) / res - 0.5, (cy - y0) / res - 0.5
        ra, rb = a / res, b / res
        if u + ra < 0 or v + ra < 0 or u - ra > w or v - ra > h or rb < 0.5:
            continue
        cv2.ellipse(mask, ((float(u), float(v)), (float(2 * ra), float(2 * rb)),
                           math.degrees(ang)), 1.0, -1)
    if not mask.any():
        return
    sig = max(1.0, 0.12 / res)
    mask = cv2.GaussianBlur(mask, (0, 0), sig)
    img[:] = tx.to_u8(img.astype(np.float32) * (1.0 - 0.3 * np.clip(mask, 0, 1)))


def _sky(rng: np.random.Generator, cx: float, cy: float, contrast: float) -> SkyPlane:
    """Soft cloud layer at 600 m, brighter towards the horizon (radial haze)."""
    res = 12.0
    n = 800
    x0, y0 = cx - 0.5 * n * res, cy - 0.5 * n * res
    g = tx.fbm(rng, n, n, [90.0, 30.0, 10.0, 4.0], [1.0, 0.5, 0.3, 0.15])
    clouds = tx.smoothstep(g - np.float32(0.1), 0.35)
    yy, xx = np.mgrid[0:n, 0:n].astype(np.float32)
    r = np.hypot(xx - n / 2, yy - n / 2) * res
    haze = np.clip(r / 4000.0, 0, 1)
    img = 165 + 35 * haze + contrast * (40 * clouds - 15) * (1 - 0.6 * haze)
    return SkyPlane(600.0, GroundLevel(res, x0, y0, tx.to_u8(img)))


def build_scene(params: WorldParams, path_xy: F64 | None = None) -> Scene:
    """Generate the whole world for ``params`` around ``path_xy`` ((K,2) metres, kept clear).

    Without a path, one lap of the paper's lemniscate is used (the same world as the
    ``synthetic:lemniscate`` sequences). Deterministic: same parameters and path → same scene.
    """
    if path_xy is None:
        path_xy = _default_path()
    path_xy = np.asarray(path_xy, dtype=np.float64).reshape(-1, 2)
    if not np.isfinite(path_xy).all() or path_xy.shape[0] == 0:
        raise SequenceError("build_scene: path must be a non-empty (K,2) array of finite metres")
    p = params
    rng = np.random.default_rng([p.seed, 7717])
    thin = _thin_path(path_xy)
    bbox = (float(path_xy[:, 0].min()), float(path_xy[:, 1].min()),
            float(path_xy[:, 0].max()), float(path_xy[:, 1].max()))
    cx, cy = 0.5 * (bbox[0] + bbox[2]), 0.5 * (bbox[1] + bbox[3])
    b = _Builder(p, _sun_direction(rng))
    shadows: list[Shadow] = []
    placed: list[tuple[float, float, float]] = []
    _place_near_objects(b, rng, thin, bbox, placed, shadows)
    _place_far_structures(b, rng, thin, (cx, cy), placed, shadows)
    b.backdrop(rng, cx, cy, p.backdrop_radius)
    outer = p.backdrop_radius + 0.5 * max(bbox[2] - bbox[0], bbox[3] - bbox[1]) + 20.0
    ground = _ground_levels(_ground_style(p, bbox), bbox, p.ground_texel, outer, shadows)
    sky = _sky(rng, cx, cy, p.sky_contrast)
    return _scene_from(b, ground, sky)


def _sun_direction(rng: np.random.Generator) -> F64:
    """Unit vector toward the sun that shades the faces and casts the baked shadows."""
    sun_az = rng.uniform(0, 2 * math.pi)
    sun_el = math.radians(rng.uniform(30, 55))
    return np.array([math.cos(sun_el) * math.cos(sun_az), math.cos(sun_el) * math.sin(sun_az),
                     math.sin(sun_el)])


def _place_near_objects(b: _Builder, rng: np.random.Generator, thin: F64,
                        bbox: tuple[float, float, float, float],
                        placed: list[tuple[float, float, float]], shadows: list[Shadow]) -> None:
    """Rejection-sample objects in the band [min_distance, max_distance] of the path."""
    p = b.params
    span_x = bbox[2] - bbox[0] + 2 * p.max_distance
    span_y = bbox[3] - bbox[1] + 2 * p.max_distance
    area = span_x * span_y
    scale = p.density * area / 9000.0
    kinds = [("rock", 32), ("crate", 16), ("concrete", 12), ("container", 7), ("pole", 20),
             ("bush", 36), ("tree", 18)]
    for kind, base_count in kinds:
        count = round(base_count * scale)
        tries = 0
        made = 0
        while made < count and tries < count * 40:
            tries += 1
            x = rng.uniform(bbox[0] - p.max_distance, bbox[2] + p.max_distance)
            y = rng.uniform(bbox[1] - p.max_distance, bbox[3] + p.max_distance)
            size = _object_size(rng, kind)
            radius = 0.5 * math.hypot(size[0], size[1])
            d = float(_dist_to_path(np.array([[x, y]]), thin)[0])
            if d - radius < p.min_distance or d > p.max_distance:
                continue
            # Denser near the path: stereo-triangulable points for the SLAM.
            if rng.random() > (1.0 if d < 15.0 else 0.35):
                continue
            if _overlaps(placed, x, y, radius, 0.3):
                continue
            placed.append((x, y, radius))
            yaw = rng.uniform(0, 2 * math.pi)
            _place(b, rng, kind, x, y, yaw, size)
            shadows.append(_shadow(b.sun, x, y, size, yaw, kind))
            made += 1


def _place_far_structures(b: _Builder, rng: np.random.Generator, thin: F64,
                          centre: tuple[float, float], placed: list[tuple[float, float, float]],
                          shadows: list[Shadow]) -> None:
    """Buildings and container stacks on a ring beyond ``max_distance`` from the path."""
    p = b.params
    cx, cy = centre
    r_lo, r_hi = p.max_distance + 15.0, min(p.backdrop_radius - 20.0, 130.0)
    for _ in range(p.far_structures if r_hi > r_lo else 0):
        for _try in range(50):
            ang = rng.uniform(0, 2 * math.pi)
            r = rng.uniform(r_lo, r_hi)
            x, y = cx + r * math.cos(ang), cy + r * math.sin(ang)
            size = (rng.uniform(10, 40), rng.uniform(8, 20), rng.uniform(5, 16))
            radius = 0.5 * math.hypot(size[0], size[1])
            d = float(_dist_to_path(np.array([[x, y]]), thin)[0])
            if d - radius < p.max_distance:
                continue
            if _overlaps(placed, x, y, radius, 2.0):
                continue
            placed.append((x, y, radius))
            yaw = ang + math.pi / 2 + rng.uniform(-0.3, 0.3)
            b.box(rng, "building", x, y, yaw, size)
            shadows.append(_shadow(b.sun, x, y, size, yaw, "building"))
            break


def _overlaps(placed: list[tuple[float, float, float]], x: float, y: float, radius: float,
              gap: float) -> bool:
    """Whether a disc at (x, y) comes closer than ``gap`` m to any placed object's disc."""
    return any(math.hypot(x - qx, y - qy) < radius + qr + gap for qx, qy, qr in placed)


def _ground_style(p: WorldParams, bbox: tuple[float, float, float, float]) -> tx.GroundStyle:
    """Ground material thresholds that give the asked soil/gravel/asphalt area fractions."""
    fr = np.array([p.soil, p.gravel, p.asphalt], dtype=np.float64)
    fr = fr / fr.sum()
    probe = tx.GroundStyle(p.seed, p.ground_contrast, 0.0, 0.0, None)
    s1, s2, s3 = probe.selectors(bbox[0] - 20, bbox[1] - 20, 0.25,
                                 int((bbox[2] - bbox[0] + 40) / 0.25) + 1,
                                 int((bbox[3] - bbox[1] + 40) / 0.25) + 1)
    t_soil = float(np.quantile(s1, 1.0 - fr[0])) if fr[0] > 0 else 9.0
    hard = fr[1] + fr[2]
    t_grav = float(np.quantile(s2, 1.0 - fr[1] / hard)) if hard > 0 else 0.0
    if fr[1] == 0:
        t_grav = 9.0
    t_pav = float(np.quantile(s3, 1.0 - 0.4 * p.repetition)) if p.repetition > 0 else None
    return tx.GroundStyle(p.seed, p.ground_contrast, t_soil, t_grav, t_pav)


def _scene_from(b: _Builder, ground: list[GroundLevel], sky: SkyPlane) -> Scene:
    """The :class:`Scene` of the builder's quads (stacked into arrays), ground and sky."""
    q = b.quads
    if q:
        arr = [np.array([qq[i] for qq in q], dtype=np.float64) for i in range(4)]
        two = np.array([qq[4] for qq in q], dtype=bool)
        tex = np.array([qq[5] for qq in q], dtype=np.int64)
        obj = np.array([qq[6] for qq in q], dtype=np.int64)
    else:
        arr = [np.zeros((0, 3)) for _ in range(4)]
        two, tex, obj = np.zeros(0, bool), np.zeros(0, np.int64), np.zeros(0, np.int64)
    return Scene(b.params, ground, sky, b.textures, b.texture_alpha, b.objects, arr[0], arr[1],
                 arr[2], arr[3], two, tex, obj)


def _default_path() -> F64:
    """One lap of the paper's lemniscate (what ``synthetic:lemniscate`` is built around)."""
    from vslam.io.synthetic.paths import Lemniscate, site_xy

    return site_xy(Lemniscate())


def _object_size(rng: np.random.Generator, kind: str) -> tuple[float, float, float]:
    """(length, width, height) in metres of a new object of ``kind``."""
    if kind == "rock":
        w = rng.uniform(0.5, 1.8)
        return (w, w * rng.uniform(0.6, 1.0), w * rng.uniform(0.4, 0.75))
    if kind == "crate":
        return (rng.uniform(0.6, 1.4), rng.uniform(0.6, 1.2), rng.uniform(0.5, 1.2))
    if kind == "concrete":
        return (rng.uniform(1.0, 2.4), rng.uniform(0.5, 0.9), rng.uniform(0.5, 1.0))
    if kind == "container":
        return (6.06, 2.44, 2.59)
    if kind == "pole":
        w = rng.uniform(0.1, 0.25)
        return (w, w, rng.uniform(2.5, 7.0))
    if kind == "bush":
        w = rng.uniform(0.6, 2.5)
        return (w, w, w * rng.uniform(0.5, 0.9))
    w = rng.uniform(2.5, 5.5)
    return (w, w, rng.uniform(5.0, 10.0))


def _place(b: _Builder, rng: np.random.Generator, kind: str, x: float, y: float, yaw: float,
           size: tuple[float, float, float]) -> None:
    """Add one object of ``kind`` to the builder."""
    if kind == "bush":
        b.billboard(rng, kind, x, y, yaw, size[0], size[2])
    elif kind == "tree":
        trunk_h = 0.35 * size[2]
        tw = 0.12 + 0.03 * size[0]
        b.box(rng, "trunk", x, y, yaw, (tw, tw, trunk_h + 0.5))
        b.billboard(rng, "tree-crown", x, y, yaw, size[0], size[2] - trunk_h, z0=trunk_h)
    else:
        b.box(rng, kind, x, y, yaw, size)


def _shadow(sun: F64, x: float, y: float, size: tuple[float, float, float], yaw: float,
            kind: str) -> tuple[float, float, float, float, float]:
    """Soft ground shadow ellipse (cx, cy, a, b, angle) cast away from the sun."""
    horiz = sun[:2] / max(1e-9, float(np.linalg.norm(sun[:2])))
    cot = float(np.linalg.norm(sun[:2]) / sun[2])
    h = size[2] * (0.6 if kind in ("bush", "tree", "rock") else 1.0)
    length = h * cot
    foot = 0.5 * max(size[0], size[1])
    cx, cy = x - horiz[0] * 0.5 * length, y - horiz[1] * 0.5 * length
    width = 0.5 * min(size[0], size[1]) if kind != "tree" else 0.3 * size[0]
    return (cx, cy, foot + 0.5 * length, max(0.05, width),
            math.atan2(-horiz[1], -horiz[0]))


_CACHE: OrderedDict[tuple[WorldParams, str], Scene] = OrderedDict()
_CACHE_SIZE = 2


def cached_scene(params: WorldParams, path_xy: F64 | None = None) -> Scene:
    """:func:`build_scene` memoised for the last two (params, path) pairs in this process.

    Worlds take seconds to build and are immutable in normal use, so sequences re-opened with
    the same options share one. Do not ``add_quad`` to a cached scene; build your own instead.
    """
    arr = np.ascontiguousarray(_default_path() if path_xy is None else path_xy,
                               dtype=np.float64)
    key = (params, hashlib.sha1(arr.tobytes()).hexdigest())
    if key in _CACHE:
        _CACHE.move_to_end(key)
        return _CACHE[key]
    scene = build_scene(params, arr)
    _CACHE[key] = scene
    while len(_CACHE) > _CACHE_SIZE:
        _CACHE.popitem(last=False)
    return scene
