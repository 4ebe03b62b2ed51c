"""ORB-SLAM3-style ORB extraction: scale pyramid, gridded FAST, quadtree spreading, rBRIEF.

Behaviour follows the ORB-SLAM papers and ORB-SLAM3's documented extractor (implemented here from
those facts, not from its GPLv3 code) so that ``nFeatures``, ``scaleFactor``, ``nLevels``,
``iniThFAST`` and ``minThFAST`` mean what they mean there:

* pyramid: level ``l`` is level ``l-1`` resized (bilinear) to ``round(W / s^l) × round(H / s^l)``;
  keypoints are searched only ``EDGE_THRESHOLD`` (19) px or more from a level's border (ORB-SLAM
  pads every level by 19 px and searches from 16 px inside the padding with FAST's 3 px margin);
* FAST on a grid of ~35 px cells (``fast_grid``): a cell keeps its corners that reach
  ``iniThFAST``; only a cell with none is searched again at ``minThFAST``;
* per-level budgets as a geometric series in ``1/scaleFactor`` (remainder to the last level) and
  a quadtree (``quadtree``) that splits nodes until there are as many as the level's budget,
  then keeps the strongest corner of each node;
* orientation by the intensity centroid over the radius-15 circular patch;
* rBRIEF descriptors: the level smoothed by a 7×7, σ = 2 Gaussian and the same learned 256-pair
  pattern ORB-SLAM and OpenCV use, steered by the keypoint angle; bit for bit OpenCV's
  ``ORB.compute`` on our keypoints.

The moments and the BRIEF tests are compiled loops (``orb_kernels``, numba) where OpenCV's
``ORB.compute`` wants one Python ``KeyPoint`` per feature; FAST, the pyramid and the smoothing
stay OpenCV calls (SIMD ``cv2.FAST``, ``cv2.resize``, ``cv2.GaussianBlur``), the rest is numpy.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import NDArray

from vslam.errors import SettingsError
from vslam.slam.frontend.fast_grid import CELL_SIZE, FAST_BORDER, LevelGrid
from vslam.slam.frontend.quadtree import distribute_quadtree_levels

__all__ = [
    "CELL_SIZE",
    "EDGE_THRESHOLD",
    "HALF_PATCH_SIZE",
    "PATCH_SIZE",
    "Features",
    "OrbExtractor",
    "OrbParams",
    "build_pyramid",
    "circular_patch_umax",
    "features_per_level",
    "flat_pyramid",
    "intensity_centroid_angles",
    "pyramid_shapes",
    "rbrief_descriptors",
    "start_kernel_warmup",
]

EDGE_THRESHOLD = 19
"""Pixels kept free at every level border (ORB-SLAM's padding; the rBRIEF pattern fits inside)."""
PATCH_SIZE = 31
"""Side of the orientation / descriptor patch at a keypoint's level."""
HALF_PATCH_SIZE = 15
"""Radius of the circular intensity-centroid patch."""
_SEARCH_BORDER = EDGE_THRESHOLD - FAST_BORDER  # FAST runs this far inside each level
_GAUSS_7 = cv2.getGaussianKernel(7, 2.0, cv2.CV_32F)  # the 7×7, σ = 2 smoothing before rBRIEF


@dataclass(frozen=True)
class OrbParams:
    """ORB extractor settings under their ORB-SLAM3 names (``ORBextractor.*``)."""

    n_features: int = 1000
    scale_factor: float = 1.2
    n_levels: int = 8
    ini_th_fast: int = 20
    min_th_fast: int = 7

    def __post_init__(self) -> None:
        if isinstance(self.n_features, bool) or not isinstance(self.n_features, int | np.integer):
            raise SettingsError(
                f"ORBextractor.nFeatures must be an integer, got {self.n_features!r}"
            )
        if self.n_features < 1:
            raise SettingsError(f"ORBextractor.nFeatures must be >= 1, got {self.n_features}")
        try:
            sf = float(self.scale_factor)
        except (TypeError, ValueError):
            sf = float("nan")
        if not (math.isfinite(sf) and 1.0 < sf <= 4.0):
            raise SettingsError(
                f"ORBextractor.scaleFactor must be in (1, 4], got {self.scale_factor!r}"
            )
        if isinstance(self.n_levels, bool) or not isinstance(self.n_levels, int | np.integer):
            raise SettingsError(f"ORBextractor.nLevels must be an integer, got {self.n_levels!r}")
        if not 1 <= self.n_levels <= 32:
            raise SettingsError(f"ORBextractor.nLevels must be in [1, 32], got {self.n_levels}")
        for name, val in (("iniThFAST", self.ini_th_fast), ("minThFAST", self.min_th_fast)):
            if (
                isinstance(val, bool)
                or not isinstance(val, int | np.integer)
                or not 1 <= val <= 254
            ):
                raise SettingsError(
                    f"ORBextractor.{name} must be an integer in [1, 254], got {val!r}"
                )
        if self.min_th_fast > self.ini_th_fast:
            raise SettingsError(
                f"ORBextractor.minThFAST ({self.min_th_fast}) must be <= "
                f"ORBextractor.iniThFAST ({self.ini_th_fast})"
            )


@dataclass(frozen=True)
class Features:
    """Keypoints and descriptors of one image; every array is aligned by keypoint index.

    ``xy`` is in level-0 pixels, ``octave`` the pyramid level it was found at, ``angle`` the
    intensity-centroid orientation in degrees [0, 360), ``response`` the FAST score, ``size`` the
    patch diameter at level 0 (31·s^octave). ``pyramid`` holds the (unblurred) level images the
    keypoints were found in; the stereo matcher's SAD refinement reads them.
    """

    xy: NDArray[np.float32]
    octave: NDArray[np.int8]
    angle: NDArray[np.float32]
    response: NDArray[np.float32]
    size: NDArray[np.float32]
    descriptors: NDArray[np.uint8]
    pyramid: tuple[NDArray[np.uint8], ...] = field(default=(), repr=False, compare=False)

    def __len__(self) -> int:
        return int(self.xy.shape[0])

    def without_pyramid(self) -> Features:
        """The same features without the level images (to keep in long-lived map structures)."""
        return Features(
            self.xy, self.octave, self.angle, self.response, self.size, self.descriptors, ()
        )

    def subset(self, index: NDArray[np.integer] | NDArray[np.bool_]) -> Features:
        """Features selected by an index or boolean mask (pyramid shared, not copied)."""
        return Features(
            self.xy[index],
            self.octave[index],
            self.angle[index],
            self.response[index],
            self.size[index],
            self.descriptors[index],
            self.pyramid,
        )


def features_per_level(n_features: int, scale_factor: float, n_levels: int) -> NDArray[np.int64]:
    """Per-level keypoint budgets: ORB-SLAM's geometric series, remainder to the last level."""
    factor = 1.0 / scale_factor
    if n_levels == 1:
        return np.array([n_features], dtype=np.int64)
    desired = n_features * (1.0 - factor) / (1.0 - factor**n_levels)
    out = np.zeros(n_levels, dtype=np.int64)
    total = 0
    for level in range(n_levels - 1):  # n_levels <= 32 scalars, not a hot path
        out[level] = int(np.rint(desired))
        total += int(out[level])
        desired *= factor
    out[-1] = max(n_features - total, 0)
    return out


def pyramid_shapes(
    image_shape: tuple[int, int], scale_factor: float, n_levels: int
) -> list[tuple[int, int]]:
    """(rows, cols) of every pyramid level: ``round(H / s^l)``, ``round(W / s^l)``."""
    h, w = image_shape
    scales = scale_factor ** np.arange(n_levels, dtype=np.float64)
    return [(round(h / s), round(w / s)) for s in scales]


def build_pyramid(
    image: NDArray[np.uint8], scale_factor: float, n_levels: int
) -> tuple[NDArray[np.uint8], ...]:
    """The ORB-SLAM scale pyramid: each level is the previous one bilinearly resized.

    All levels are C-contiguous views into one flat buffer (level after level), so consumers
    such as the stereo SAD search can gather from every level with one index array.
    """
    shapes = pyramid_shapes(image.shape, scale_factor, n_levels)
    sizes = [r * c for r, c in shapes]
    buf = np.empty(sum(sizes), dtype=np.uint8)
    starts = np.cumsum([0, *sizes])
    levels = [buf[starts[k] : starts[k + 1]].reshape(shapes[k]) for k in range(n_levels)]
    levels[0][...] = image
    for k in range(1, n_levels):
        rows, cols = shapes[k]
        cv2.resize(levels[k - 1], (cols, rows), dst=levels[k], interpolation=cv2.INTER_LINEAR)
    return tuple(levels)


def flat_pyramid(
    levels: Sequence[NDArray[np.uint8]],
) -> tuple[NDArray[np.uint8], NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """(flat buffer, start offset, rows, cols) of every level: a view when the levels come from
    ``build_pyramid``, else a concatenated copy."""
    rows = np.array([lv.shape[0] for lv in levels], dtype=np.int64)
    cols = np.array([lv.shape[1] for lv in levels], dtype=np.int64)
    base = levels[0].base
    if (
        isinstance(base, np.ndarray)
        and base.ndim == 1
        and base.dtype == np.uint8
        and all(lv.base is base and lv.flags.c_contiguous for lv in levels)
    ):
        ptr0 = base.__array_interface__["data"][0]
        starts = np.array(
            [lv.__array_interface__["data"][0] - ptr0 for lv in levels], dtype=np.int64
        )
        return base, starts, rows, cols
    flat = np.concatenate([np.ascontiguousarray(lv, dtype=np.uint8).ravel() for lv in levels])
    starts = np.concatenate([[0], np.cumsum(rows * cols)[:-1]]).astype(np.int64)
    return flat, starts, rows, cols


def circular_patch_umax(half_patch: int = HALF_PATCH_SIZE) -> NDArray[np.int64]:
    """Half-widths ``umax[v]`` of the circular patch rows, made symmetric under transposition.

    Same construction as OpenCV's ORB (and the ORB paper's circular patch): rows near the centre
    from the circle equation, rows near the top copied from the column extents so that the set of
    pixels is symmetric in x and y (the moment m10 can then be summed by columns, m01 by rows).
    """
    umax = np.zeros(half_patch + 2, dtype=np.int64)
    vmax = math.floor(half_patch * math.sqrt(2.0) / 2 + 1)
    vmin = math.ceil(half_patch * math.sqrt(2.0) / 2)
    hp2 = half_patch * half_patch
    for v in range(vmax + 1):  # 12 scalars, once per extractor
        umax[v] = round(math.sqrt(hp2 - v * v))
    v0 = 0
    for v in range(half_patch, vmin - 1, -1):
        while umax[v0] == umax[v0 + 1]:
            v0 += 1
        umax[v] = v0
        v0 += 1
    return umax[: half_patch + 1]


def intensity_centroid_angles(
    image: NDArray[np.uint8],
    x: NDArray[np.integer],
    y: NDArray[np.integer],
    umax: NDArray[np.int64],
) -> NDArray[np.float32]:
    """Orientation (degrees, [0, 360)) of the intensity centroid of the circular patch at (x, y).

    m10 = Σ u·I and m01 = Σ v·I over the patch, summed exactly in integers by a compiled loop
    over the keypoints (``orb_kernels.centroid_moments``), then ``atan2`` as ORB does.
    """
    if np.shape(x)[0] == 0:
        return np.zeros(0, dtype=np.float32)
    from vslam.slam.frontend.orb_kernels import centroid_moments  # numba loads on first use

    m01, m10 = centroid_moments(
        image, np.asarray(x, dtype=np.int64), np.asarray(y, dtype=np.int64), umax
    )
    m01 = m01.astype(np.float64)
    m10 = m10.astype(np.float64)
    ang = np.degrees(np.arctan2(m01, m10))
    ang = np.where(ang < 0.0, ang + 360.0, ang)
    return ang.astype(np.float32)


def _warm_kernels() -> None:
    """Run every compiled kernel once on tiny inputs (loads them from numba's disk cache):
    the extractor's first, then stereo matching's (the first frame needs both), then
    tracking's (the second frame does)."""
    img = np.zeros((2 * EDGE_THRESHOLD + 40, 2 * EDGE_THRESHOLD + 40), dtype=np.uint8)
    c = np.array([EDGE_THRESHOLD + 5], dtype=np.int64)
    intensity_centroid_angles(img, c, c, circular_patch_umax(HALF_PATCH_SIZE))
    rbrief_descriptors(img, c, c, np.zeros(1, dtype=np.float32))
    distribute_quadtree_levels(c, c, np.ones(1), np.zeros(1, np.int64), c, c, c)
    from vslam.slam.frontend import track_kernels  # a leaf module: safe to import off-thread

    track_kernels.warm()


_WARMUP_LOCK = threading.Lock()
_WARMUP: list[threading.Thread] = []


def start_kernel_warmup() -> threading.Thread:
    """Load the compiled kernels on a background thread, once per process.

    The first use of each numba kernel loads its machine code and initialises LLVM (about a
    second on a loaded machine); started when an extractor is built (``vslam run`` starts it
    as soon as its arguments are parsed), this overlaps with the rest of start-up (imports,
    sequence, vocabulary) instead of delaying the first frame, and the tracking kernels load
    while the first frame is extracted. A kernel called meanwhile waits for its own load
    (numba's dispatcher lock), so nothing races.
    """
    with _WARMUP_LOCK:
        if not _WARMUP:
            t = threading.Thread(target=_warm_kernels, name="orb-warmup", daemon=True)
            t.start()
            _WARMUP.append(t)
        return _WARMUP[0]


def rbrief_descriptors(
    level_img: NDArray[np.uint8],
    x: NDArray[np.integer],
    y: NDArray[np.integer],
    angle: NDArray[np.float32],
) -> NDArray[np.uint8]:
    """rBRIEF bits of keypoints at integer (x, y) of one level, steered by ``angle`` (degrees).

    The level is smoothed by a 7×7, σ = 2 Gaussian (BORDER_REFLECT_101, in float then rounded,
    which is what ``cv2.ORB.compute`` evaluates) and the learned 256-pair pattern is rotated by
    the keypoint's angle with OpenCV's float32 rounding, so the bits equal ``cv2.ORB.compute``'s
    on the same keypoints (and ORB-SLAM's, which uses the same pattern and smoothing).
    """
    if np.shape(x)[0] == 0:
        return np.zeros((0, 32), dtype=np.uint8)
    # separable float filter straight from uint8: the values of cv2.GaussianBlur on the float
    # image (equal after rounding on every test image), 10x less CPU
    blurred = cv2.sepFilter2D(
        level_img, cv2.CV_32F, _GAUSS_7, _GAUSS_7, borderType=cv2.BORDER_REFLECT_101
    )
    np.rint(blurred, out=blurred)
    from vslam.slam.frontend.orb_kernels import BRIEF_PATTERN_F32, rbrief_bits

    # OpenCV: the angle in radians as float32, its cosine and sine in double cast to float32
    rad = (np.asarray(angle, dtype=np.float32) * np.float32(math.pi / 180.0)).astype(np.float64)
    return rbrief_bits(
        blurred.astype(np.uint8),
        np.asarray(x, dtype=np.int64),
        np.asarray(y, dtype=np.int64),
        np.cos(rad).astype(np.float32),
        np.sin(rad).astype(np.float32),
        BRIEF_PATTERN_F32,
    )


class OrbExtractor:
    """ORB-SLAM3-faithful ORB extractor for images of one fixed size.

    Construct once per camera: the level geometry, FAST grids and budgets are set up here.
    Each extraction writes its pyramid into one fresh flat buffer (a single allocation): the
    returned ``Features`` own those level images, so buffers are not recycled between frames
    (a recycled buffer would silently change the pixels of frames still held by the tracker).
    Extraction keeps no state between calls, so it is safe from any thread; ``extract_pair``
    runs the two images on two threads (the compiled kernels release the GIL).
    """

    def __init__(self, params: OrbParams, image_shape: tuple[int, int]) -> None:
        if not isinstance(params, OrbParams):
            raise SettingsError(f"params must be an OrbParams, got {type(params).__name__}")
        if len(image_shape) != 2 or min(int(image_shape[0]), int(image_shape[1])) <= 0:
            raise SettingsError(f"image_shape must be (rows, cols) > 0, got {image_shape!r}")
        self.params = params
        self.image_shape = (int(image_shape[0]), int(image_shape[1]))
        n_levels = params.n_levels
        s = float(params.scale_factor)
        self.scale_factors: NDArray[np.float64] = s ** np.arange(n_levels, dtype=np.float64)
        self.inv_scale_factors: NDArray[np.float64] = 1.0 / self.scale_factors
        self.level_sigma2: NDArray[np.float64] = self.scale_factors**2
        self.inv_level_sigma2: NDArray[np.float64] = 1.0 / self.level_sigma2
        self.features_per_level = features_per_level(params.n_features, s, n_levels)
        self.umax = circular_patch_umax(HALF_PATCH_SIZE)
        self._levels = self._level_grids(self.image_shape, s, n_levels)
        b = 2 * _SEARCH_BORDER
        self._search_w = np.array([g.cols - b for g in self._levels], dtype=np.int64)
        self._search_h = np.array([g.rows - b for g in self._levels], dtype=np.int64)
        self._pool: ThreadPoolExecutor | None = None
        self._pool_lock = threading.Lock()
        start_kernel_warmup()

    @staticmethod
    def _level_grids(shape: tuple[int, int], s: float, n_levels: int) -> list[LevelGrid]:
        """The FAST grid of every level; refuses an image too small for the pyramid."""
        min_side = 2 * _SEARCH_BORDER + CELL_SIZE
        grids = []
        for level, (rows, cols) in enumerate(pyramid_shapes(shape, s, n_levels)):
            if rows < min_side or cols < min_side:
                raise SettingsError(
                    f"image {shape[1]}x{shape[0]} is too small for "
                    f"ORBextractor.nLevels={n_levels} at scaleFactor={s}: level {level} is "
                    f"{cols}x{rows}, each level needs >= {min_side} px per side"
                )
            grids.append(LevelGrid.for_level(rows, cols, _SEARCH_BORDER))
        return grids

    @property
    def n_levels(self) -> int:
        """Number of pyramid levels."""
        return self.params.n_levels

    def _check_image(self, image: NDArray[np.uint8], name: str) -> NDArray[np.uint8]:
        """The image as an array, refused unless it is 2-D uint8 of the extractor's size."""
        img = np.asarray(image)
        if img.dtype != np.uint8 or img.ndim != 2:
            raise SettingsError(
                f"{name} image must be a 2-D uint8 array, got {img.dtype} with shape {img.shape}"
            )
        if img.shape != self.image_shape:
            raise SettingsError(
                f"{name} image has shape {img.shape}, extractor was built for {self.image_shape}"
            )
        return img

    def extract(self, image: NDArray[np.uint8]) -> Features:
        """Keypoints (level-0 pixels), orientations and rBRIEF descriptors of one image."""
        return self._extract(self._check_image(image, "input"))

    def extract_pair(
        self, left: NDArray[np.uint8], right: NDArray[np.uint8]
    ) -> tuple[Features, Features]:
        """Extract left and right concurrently: right on a worker thread, left on the caller's."""
        li = self._check_image(left, "left")
        ri = self._check_image(right, "right")
        with self._pool_lock:
            if self._pool is None:
                self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="orb")
            pool = self._pool
        fut_r = pool.submit(self._extract, ri)
        feat_l = self._extract(li)
        return feat_l, fut_r.result()

    def close(self) -> None:
        """Stop the worker thread of ``extract_pair`` (also done at garbage collection)."""
        with self._pool_lock:
            pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=True)

    def __enter__(self) -> OrbExtractor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        pool = getattr(self, "_pool", None)
        if pool is not None:
            pool.shutdown(wait=False)

    def fast_candidates(
        self, level_image: NDArray[np.uint8], level: int
    ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float32]]:
        """Corners of one pyramid level that enter the quadtree: (x, y) level pixels, score.

        Diagnostic view of the gridded FAST step (what ``iniThFAST``/``minThFAST`` select).
        """
        if not 0 <= level < self.n_levels:
            raise SettingsError(f"level must be in [0, {self.n_levels}), got {level}")
        geo = self._levels[level]
        img = np.asarray(level_image)
        if img.dtype != np.uint8 or img.shape != (geo.rows, geo.cols):
            raise SettingsError(
                f"level {level} image must be uint8 {geo.rows}x{geo.cols}, "
                f"got {img.dtype} {img.shape}"
            )
        qx, qy, score = self._fast_candidates(img, geo)
        return qx + _SEARCH_BORDER, qy + _SEARCH_BORDER, score

    # -- internals ---------------------------------------------------------------------------

    def _fast_candidates(
        self, level_img: NDArray[np.uint8], geo: LevelGrid
    ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float32]]:
        """Gridded FAST on one level: corners (search-rectangle coordinates) and FAST scores."""
        return geo.candidates(
            level_img, _SEARCH_BORDER, self.params.ini_th_fast, self.params.min_th_fast
        )

    def _select(
        self, pyramid: tuple[NDArray[np.uint8], ...]
    ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float32], NDArray[np.int64]]:
        """Gridded FAST on every level, then the quadtree: level (x, y), score, octave."""
        cand = [
            self._fast_candidates(pyramid[level], geo)
            for level, geo in enumerate(self._levels)  # per level, not per feature
        ]
        lens = np.array([c[0].shape[0] for c in cand], dtype=np.int64)
        qx = np.concatenate([c[0] for c in cand])
        qy = np.concatenate([c[1] for c in cand])
        resp = np.concatenate([c[2] for c in cand])
        lev = np.repeat(np.arange(self.n_levels, dtype=np.int64), lens)
        sel = distribute_quadtree_levels(
            qx, qy, resp, lev, self._search_w, self._search_h, self.features_per_level
        )
        return qx[sel] + _SEARCH_BORDER, qy[sel] + _SEARCH_BORDER, resp[sel], lev[sel]

    def _extract(self, img: NDArray[np.uint8]) -> Features:
        """The whole extraction of one checked image (pure: safe to run on two threads)."""
        pyramid = build_pyramid(img, self.params.scale_factor, self.params.n_levels)
        lx, ly, resp, octave = self._select(pyramid)
        bounds = np.searchsorted(octave, np.arange(self.n_levels + 1))
        angle = np.zeros(lx.shape[0], dtype=np.float32)
        desc = np.zeros((lx.shape[0], 32), dtype=np.uint8)
        for level in range(self.n_levels):  # per level, not per feature
            s0, s1 = int(bounds[level]), int(bounds[level + 1])
            if s1 == s0:
                continue
            angle[s0:s1] = intensity_centroid_angles(
                pyramid[level], lx[s0:s1], ly[s0:s1], self.umax
            )
            desc[s0:s1] = rbrief_descriptors(pyramid[level], lx[s0:s1], ly[s0:s1], angle[s0:s1])
        xy = np.column_stack([lx, ly]).astype(np.float64) * self.scale_factors[octave, None]
        return Features(
            xy=xy.astype(np.float32),
            octave=octave.astype(np.int8),
            angle=angle,
            response=resp.astype(np.float32),
            size=(PATCH_SIZE * self.scale_factors[octave]).astype(np.float32),
            descriptors=desc,
            pyramid=pyramid,
        )
