"""Scene data of the synthetic world: the ground's texture levels, the sky plane, placed objects
and the quads (as arrays) every render reads, plus the textures' mip storage format.

Split from ``world`` (which generates scenes): this module holds what a built scene *is*.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import cv2
import numpy as np
from numpy.typing import NDArray

from vslam.arrays import F64, U8

if TYPE_CHECKING:
    from vslam.io.synthetic.world import WorldParams

__all__ = ["GroundLevel", "Scene", "SceneObject", "SkyPlane", "pyramid"]


@dataclass(frozen=True, eq=False)
class GroundLevel:
    """One texture level of the ground: texel size ``res`` (m), corner ``(x0, y0)``, image.

    Texel ``(row i, col j)`` is centred at world ``(x0 + (j+.5)·res, y0 + (i+.5)·res, 0)``.
    """

    res: float
    x0: float
    y0: float
    image: U8 = field(repr=False)

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) in metres."""
        h, w = self.image.shape
        return self.x0, self.y0, self.x0 + w * self.res, self.y0 + h * self.res


@dataclass(frozen=True, eq=False)
class SkyPlane:
    """Cloud layer: a horizontal textured plane at ``height`` m (same texel convention)."""

    height: float
    level: GroundLevel


@dataclass(frozen=True)
class SceneObject:
    """One placed object (for tests and tools): kind, ground position, yaw, size, quad range."""

    kind: str
    x: float
    y: float
    yaw: float
    size: tuple[float, float, float]
    first_quad: int
    n_quads: int


@dataclass(eq=False)
class Scene:
    """All geometry and textures of a world; built once, read by every render.

    Quads (M of them) are stored as arrays: ``origin`` (M,3) is the texture's top-left corner,
    ``edge_u``/``edge_v`` (M,3) span its width/height, ``normal`` (M,3) faces the viewer side,
    ``two_sided`` (M,), ``texture`` (M,) indexes ``textures`` (each a mip list, storage format
    in ``pyramid``; ``texture_alpha`` marks the padded gray+alpha ones), ``obj`` (M,) indexes
    ``objects``.
    """

    params: WorldParams
    ground: list[GroundLevel]
    sky: SkyPlane
    textures: list[list[U8]]
    texture_alpha: list[bool]
    objects: list[SceneObject]
    origin: F64
    edge_u: F64
    edge_v: F64
    normal: F64
    two_sided: NDArray[np.bool_]
    texture: NDArray[np.int64]
    obj: NDArray[np.int64]
    center: F64 = field(init=False)
    obj_center: F64 = field(init=False)

    def __post_init__(self) -> None:
        self.center = self.origin + 0.5 * (self.edge_u + self.edge_v)
        oc = np.array([[o.x, o.y, 0.5 * o.size[2]] for o in self.objects]).reshape(-1, 3)
        self.obj_center = oc

    @property
    def n_quads(self) -> int:
        """Number of textured quads."""
        return int(self.origin.shape[0])

    def corners(self) -> F64:
        """(M,4,3) quad corners in texture order: top-left, top-right, bottom-right, bottom-left."""
        o, u, v = self.origin, self.edge_u, self.edge_v
        return np.stack([o, o + u, o + u + v, o + v], axis=1)

    def add_quad(
        self, origin: F64, edge_u: F64, edge_v: F64, tex: U8, two_sided: bool = True,
        kind: str = "marker",
    ) -> int:
        """Append one textured quad (e.g. a test marker) as its own object; returns its index.

        Mutates the scene: use it on a scene from :func:`build_scene`, not :func:`cached_scene`.
        """
        levels, has_alpha = pyramid(tex)
        self.textures.append(levels)
        self.texture_alpha.append(has_alpha)
        o, u, v = (np.asarray(a, dtype=np.float64) for a in (origin, edge_u, edge_v))
        n = np.cross(v, u)
        n /= np.linalg.norm(n)
        c = o + 0.5 * (u + v)
        self.objects.append(SceneObject(kind, float(c[0]), float(c[1]), 0.0,
                                        (0.0, 0.0, 2.0 * float(c[2])), self.n_quads, 1))
        self.origin = np.vstack([self.origin, o])
        self.edge_u = np.vstack([self.edge_u, u])
        self.edge_v = np.vstack([self.edge_v, v])
        self.normal = np.vstack([self.normal, n])
        self.two_sided = np.append(self.two_sided, two_sided)
        self.texture = np.append(self.texture, len(self.textures) - 1)
        self.obj = np.append(self.obj, len(self.objects) - 1)
        self.__post_init__()
        return self.n_quads - 1


def pyramid(tex: U8) -> tuple[list[U8], bool]:
    """Mip chain of a texture down to a few texels, in the renderer's storage format.

    Input is (h, w) gray or (h, w, 2) gray+alpha. Returns the levels and whether the texture
    has transparency. Opaque textures are stored as (h, w) gray. Transparent ones as
    (h+2, w+2, 4): gray (colour bled into transparent texels so bilinear filtering never
    darkens edges), alpha, two unused channels (4-channel warps are OpenCV's fast path;
    2-channel ones are several times slower), padded by one transparent texel all round.
    """
    tex = np.asarray(tex, dtype=np.uint8)
    if tex.ndim == 3 and tex.shape[2] == 1:
        tex = tex[:, :, 0]
    if tex.ndim == 2 or bool((tex[:, :, 1] >= 250).all()):
        out = [np.ascontiguousarray(tex if tex.ndim == 2 else tex[:, :, 0])]
        while min(out[-1].shape[:2]) >= 8:
            out.append(_half(out[-1]))
        return out, False
    a = tex[:, :, 1].astype(np.float32) / 255.0
    pm = tex[:, :, 0].astype(np.float32) * a
    levels: list[U8] = []
    while True:
        levels.append(_pack_alpha(pm, a))
        if min(a.shape) < 8:
            return levels, True
        pm, a = _half(pm), _half(a)


def _half(img: NDArray[np.generic]) -> NDArray[np.generic]:
    """Half-size level by area averaging, edges mapped to edges (``cv2.pyrDown`` centres its
    samples on even texels, which would shift every level by half a texel)."""
    h, w = img.shape[:2]
    return cv2.resize(img, ((w + 1) // 2, (h + 1) // 2), interpolation=cv2.INTER_AREA)


def _pack_alpha(pm: NDArray[np.float32], a: NDArray[np.float32]) -> U8:
    """(h+2, w+2, 4) texture from premultiplied gray and alpha (see ``pyramid``)."""
    mean = float(pm.sum() / max(a.sum(), 1e-6))
    col = pm / np.maximum(a, 1e-3)
    sig = max(1.0, 0.02 * max(a.shape))
    bp = cv2.GaussianBlur(pm, (0, 0), sig)
    ba = cv2.GaussianBlur(a, (0, 0), sig)
    bled = np.where(ba > 1e-3, bp / np.maximum(ba, 1e-3), mean)
    g = np.where(a > 0.05, col, bled)
    g = cv2.copyMakeBorder(g, 1, 1, 1, 1, cv2.BORDER_REPLICATE)
    al = cv2.copyMakeBorder(a * 255.0, 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=0)
    z = np.zeros_like(g)
    return np.ascontiguousarray(np.clip(np.dstack([g, al, z, z]) + 0.5, 0, 255).astype(np.uint8))
