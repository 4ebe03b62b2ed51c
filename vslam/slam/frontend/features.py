"""ORB-SLAM3-style ORB extraction: scale pyramid, gridded FAST, quadtree spreading, rBRIEF.

Behaviour follows the ORB-SLAM papers and ORB-SLAM3's documented extractor (implemented here from
those facts, not from its GPLv3 code) so that ``nFeatures``, ``scaleFactor``, ``nLevels``,
``iniThFAST`` and ``minThFAST`` mean what they mean there:

* pyramid: level ``l`` is level ``l-1`` resized (bilinear) to ``round(W / s^l) × round(H / s^l)``;
  keypoints are searched only ``EDGE_THRESHOLD`` (19) px or more from a level's border (ORB-SLAM
  pads every level by 19 px and searches from 16 px inside the padding with FAST's 3 px margin);
* FAST on a grid of ~35 px cells: a cell keeps its corners that reach ``iniThFAST``; only a cell
  with none is searched again at ``minThFAST``. Implemented as one non-max-suppressed FAST pass
  at ``iniThFAST`` over the level and a per-cell count in numpy; the few empty cells are then
  searched on their own ORB-SLAM cell windows (or, when there are many, by one ``minThFAST``
  pass whose corners in those cells are kept: OpenCV's FAST score is the largest threshold at
  which the pixel is still a corner, so the passes agree on every corner they share). The one
  known difference: ORB-SLAM suppresses non-maxima inside each cell window, a global pass also
  across cell borders, so a corner on a cell's outermost row/column next to a stronger corner of
  the neighbouring cell is kept by ORB-SLAM and dropped here (a few % of the candidates);
* per-level budgets as a geometric series in ``1/scaleFactor`` (remainder to the last level) and
  a quadtree that splits nodes until there are as many as the level's budget, then keeps the
  strongest corner of each node;
* orientation by the intensity centroid over the radius-15 circular patch (segment sums from one
  integral image per level, no per-feature loop);
* rBRIEF descriptors with OpenCV's ORB ``compute`` on each level image with our keypoints and
  angles: OpenCV blurs the level with a 7×7, σ = 2 Gaussian (BORDER_REFLECT_101) and evaluates the
  same learned 256-pair pattern ORB-SLAM uses, so the bits are the ones ORB-SLAM computes.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from operator import attrgetter

import cv2
import numpy as np
from numpy.typing import NDArray

from vslam.errors import SettingsError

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
    "distribute_quadtree",
    "distribute_quadtree_levels",
    "features_per_level",
    "flat_pyramid",
    "intensity_centroid_angles",
    "pyramid_shapes",
]

EDGE_THRESHOLD = 19
"""Pixels kept free at every level border (ORB-SLAM's padding; the rBRIEF pattern fits inside)."""
PATCH_SIZE = 31
"""Side of the orientation / descriptor patch at a keypoint's level."""
HALF_PATCH_SIZE = 15
"""Radius of the circular intensity-centroid patch."""
CELL_SIZE = 35
"""Nominal side of the FAST grid cells (ORB-SLAM's ``W``)."""
_FAST_BORDER = 3  # FAST needs a 3 px ring around a candidate
_RESPONSE = attrgetter("response")
_PER_CELL_LIMIT = 24  # empty cells searched one by one up to max(24, 2/3 of the cells)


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

    m10 = Σ u·I and m01 = Σ v·I over the patch. The patch is symmetric under transposition, so
    m01 is a weighted sum of its row segments and m10 of its column segments; each segment sum
    is 4 lookups in one integral image (``cv2.integral``), 8·(2r+1) lookups per keypoint.
    """
    if np.shape(x)[0] == 0:
        return np.zeros(0, dtype=np.float32)
    r = umax.shape[0] - 1
    ii = cv2.integral(image)  # (h+1, w+1) int32; ii[r, c] = sum of image[:r, :c]
    w1 = ii.shape[1]
    flat = ii.ravel()
    offs = np.arange(-r, r + 1, dtype=np.int64)
    weights = offs.astype(np.float64)
    half = umax[np.abs(offs)]
    xi = np.asarray(x, dtype=np.int64)[:, None]
    yi = np.asarray(y, dtype=np.int64)[:, None]
    # row y+v, columns [x - half(v), x + half(v)]
    top = (yi + offs) * w1
    lo = xi - half
    hi = xi + half + 1
    row_sum = (flat[top + w1 + hi] - flat[top + hi]) - (flat[top + w1 + lo] - flat[top + lo])
    m01 = row_sum.astype(np.float64) @ weights
    # column x+u, rows [y - half(u), y + half(u)]
    col = xi + offs
    lo = (yi - half) * w1 + col
    hi = (yi + half + 1) * w1 + col
    col_sum = (flat[hi + 1] - flat[hi]) - (flat[lo + 1] - flat[lo])
    m10 = col_sum.astype(np.float64) @ weights
    ang = np.degrees(np.arctan2(m01, m10))
    ang = np.where(ang < 0.0, ang + 360.0, ang)
    return ang.astype(np.float32)


def distribute_quadtree(
    x: NDArray[np.integer],
    y: NDArray[np.integer],
    response: NDArray[np.floating],
    width: int,
    height: int,
    n_target: int,
) -> NDArray[np.int64]:
    """Indices of the keypoints ORB-SLAM's quadtree keeps: the best response of each leaf node.

    ``x``, ``y`` are integer coordinates inside the ``width × height`` search rectangle. The root
    is ``round(width / height)`` side-by-side nodes; every round splits each node holding > 1
    keypoint into 4 (children with none are dropped). When a full round could overshoot
    (nodes + 3·splittable > n_target) nodes are split largest-first and the splitting stops as
    soon as there are ``n_target`` nodes (among nodes with equal counts, top-left first).
    Splitting also stops when a round adds no node.
    """
    level = np.zeros(np.shape(x)[0], dtype=np.int64)
    return distribute_quadtree_levels(
        x, y, response, level, np.array([width]), np.array([height]), np.array([n_target])
    )


def distribute_quadtree_levels(
    x: NDArray[np.integer],
    y: NDArray[np.integer],
    response: NDArray[np.floating],
    level: NDArray[np.integer],
    widths: NDArray[np.integer],
    heights: NDArray[np.integer],
    n_targets: NDArray[np.integer],
) -> NDArray[np.int64]:
    """``distribute_quadtree`` run on every pyramid level at once (one numpy pass per round).

    Each level ``l`` has its own tree over ``widths[l] × heights[l]`` with budget
    ``n_targets[l]``; keypoint ``i`` belongs to level ``level[i]``. Returns the sorted indices
    of the kept keypoints. Solving all levels together divides the numpy call overhead by the
    number of levels; the trees do not interact.
    """
    n = int(np.shape(x)[0])
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    kx = np.asarray(x, dtype=np.int32)
    ky = np.asarray(y, dtype=np.int32)
    klev = np.asarray(level, dtype=np.int64)
    widths = np.asarray(widths, dtype=np.int64)
    heights = np.asarray(heights, dtype=np.int64)
    targets = np.asarray(n_targets, dtype=np.int64)
    n_lev = widths.shape[0]
    # root nodes: round(w / h) side-by-side columns per level (ORB-SLAM's initial nodes)
    n_ini = np.maximum(1, np.floor(widths / np.maximum(heights, 1) + 0.5)).astype(np.int64)
    h_x = widths / n_ini
    first = np.concatenate([[0], np.cumsum(n_ini)[:-1]])
    node_level = np.repeat(np.arange(n_lev), n_ini)
    col = np.arange(node_level.shape[0]) - first[node_level]
    x0 = (col * h_x[node_level]).astype(np.int64)
    x1 = ((col + 1) * h_x[node_level]).astype(np.int64)
    y0 = np.zeros_like(x0)
    y1 = heights[node_level].copy()
    kp_node = first[klev] + np.minimum((kx / h_x[klev]).astype(np.int64), n_ini[klev] - 1)
    counts = np.bincount(kp_node, minlength=x0.shape[0])
    keep = counts > 0
    new_id = np.cumsum(keep) - 1
    kp_node = new_id[kp_node].astype(np.int32)
    x0, x1, y0, y1, node_level, counts = (a[keep] for a in (x0, x1, y0, y1, node_level, counts))
    active = (targets > 0) & (np.bincount(klev, minlength=n_lev) > 0)
    q_first = np.array([True, False, False, False])
    first_round = True
    while True:
        n_nodes = x0.shape[0]
        nodes_per_level = np.bincount(node_level, minlength=n_lev)
        split = (counts > 1) & active[node_level]
        split_per_level = np.bincount(node_level[split], minlength=n_lev)
        active &= split_per_level > 0
        if not active.any():
            break
        mid_x = x0 + (x1 - x0 + 1) // 2  # ORB-SLAM: half = ceil(extent / 2)
        mid_y = y0 + (y1 - y0 + 1) // 2
        mx = mid_x.astype(np.int32)
        my = mid_y.astype(np.int32)
        child_key = kp_node * np.int32(4)
        child_key += kx >= mx[kp_node]
        child_key += (ky >= my[kp_node]) * np.int32(2)
        child_count = np.bincount(child_key, minlength=4 * n_nodes).reshape(n_nodes, 4)
        nonempty = child_count > 0
        chosen = split
        if not first_round:
            partial = active & (nodes_per_level + 3 * split_per_level > targets)
            if partial.any():
                cand = np.nonzero(split & partial[node_level])[0]
                # per level: most keypoints first (ORB-SLAM sorts by count; its tie order is
                # by memory address, here top-to-bottom then left-to-right)
                order = cand[np.lexsort((x0[cand], y0[cand], -counts[cand], node_level[cand]))]
                gained = nonempty[order].sum(axis=1) - 1
                lv = node_level[order]
                cum = np.cumsum(gained)
                start = np.searchsorted(lv, lv, side="left")
                before = cum - gained - (cum[start] - gained[start])
                chosen = split.copy()
                chosen[order] = nodes_per_level[lv] + before < targets[lv]
        first_round = False
        # new node table: a chosen node becomes its non-empty children, the others stay
        valid = np.where(chosen[:, None], nonempty, q_first[None, :])
        slot_valid = valid.ravel()
        slot_id = (np.cumsum(slot_valid) - 1).astype(np.int32).reshape(n_nodes, 4)
        # an unsplit node maps all 4 quadrant slots to its own new id
        slot_id = np.where(chosen[:, None], slot_id, slot_id[:, :1])
        kp_node = slot_id.ravel()[child_key]
        q = np.tile(np.arange(4), n_nodes)
        parent = np.repeat(np.arange(n_nodes), 4)
        ch = chosen[parent]
        right = ch & (q % 2 == 1)
        below = ch & (q >= 2)
        left_half = ch & (q % 2 == 0)
        upper_half = ch & (q < 2)
        nx0 = np.where(right, mid_x[parent], x0[parent])
        nx1 = np.where(left_half, mid_x[parent], x1[parent])
        ny0 = np.where(below, mid_y[parent], y0[parent])
        ny1 = np.where(upper_half, mid_y[parent], y1[parent])
        ncount = np.where(ch, child_count.ravel(), counts[parent])
        x0, x1, y0, y1 = nx0[slot_valid], nx1[slot_valid], ny0[slot_valid], ny1[slot_valid]
        counts = ncount[slot_valid]
        node_level = node_level[parent[slot_valid]]
        new_per_level = np.bincount(node_level, minlength=n_lev)
        active &= (new_per_level < targets) & (new_per_level != nodes_per_level)
        if not active.any():
            break
    # best response per node, the first in input order among equal responses: maximise
    # rank = response rank * n - index, one unbuffered scatter-max instead of a sort
    resp = np.asarray(response, dtype=np.float64)
    if np.all(resp == np.floor(resp)) and float(np.ptp(resp)) < 2.0**31:
        rank = (resp - resp.min()).astype(np.int64)  # FAST scores are integers
    else:
        rank = np.unique(resp, return_inverse=True)[1].astype(np.int64).ravel()
    key = rank * n - np.arange(n, dtype=np.int64)
    best = np.full(x0.shape[0], np.iinfo(np.int64).min, dtype=np.int64)
    np.maximum.at(best, kp_node, key)
    return np.flatnonzero(key == best[kp_node])


def _keypoint_arrays(
    kps: Sequence[cv2.KeyPoint], x0: int, y0: int
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float32]]:
    """Integer positions (offset by x0, y0) and scores of FAST keypoints."""
    if not kps:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty.copy(), np.zeros(0, dtype=np.float32)
    pts = cv2.KeyPoint_convert(kps)  # (n, 2) float32 holding integers
    resp = np.fromiter(map(_RESPONSE, kps), dtype=np.float32, count=len(kps))
    return pts[:, 0].astype(np.int64) + x0, pts[:, 1].astype(np.int64) + y0, resp


@dataclass
class _LevelGeometry:
    """Static per-level search geometry (computed once per image size)."""

    rows: int
    cols: int
    n_cell_cols: int
    n_cell_rows: int
    cell_w: int
    cell_h: int


class _Workspace:
    """Per-thread scratch state: the FAST detector and the ORB descriptor engine."""

    def __init__(self, params: OrbParams) -> None:
        self.lock = threading.Lock()
        self.fast_ini = cv2.FastFeatureDetector_create(
            threshold=int(params.ini_th_fast), nonmaxSuppression=True
        )
        self.fast_min = cv2.FastFeatureDetector_create(
            threshold=int(params.min_th_fast), nonmaxSuppression=True
        )
        self.orb = cv2.ORB_create(
            nfeatures=max(params.n_features, 1),
            scaleFactor=float(params.scale_factor),
            nlevels=1,
            edgeThreshold=EDGE_THRESHOLD,
            firstLevel=0,
            WTA_K=2,
            patchSize=PATCH_SIZE,
        )


class OrbExtractor:
    """ORB-SLAM3-faithful ORB extractor for images of one fixed size.

    Construct once per camera: the level geometry, FAST grid, budgets and two per-thread
    workspaces (FAST detectors, descriptor engine) are set up here. Each extraction writes its
    pyramid into one fresh flat buffer (a single allocation): the returned ``Features`` own
    those level images, so buffers are not recycled between frames (a recycled buffer would
    silently change the pixels of frames still held by the tracker). ``extract_pair`` runs
    the two images on two threads; concurrent ``extract`` calls are serialised per workspace.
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
        self._levels: list[_LevelGeometry] = []
        min_side = 2 * (EDGE_THRESHOLD - _FAST_BORDER) + CELL_SIZE
        for level, (rows, cols) in enumerate(pyramid_shapes(self.image_shape, s, n_levels)):
            if rows < min_side or cols < min_side:
                raise SettingsError(
                    f"image {self.image_shape[1]}x{self.image_shape[0]} is too small for "
                    f"ORBextractor.nLevels={n_levels} at scaleFactor={s}: level {level} is "
                    f"{cols}x{rows}, each level needs >= {min_side} px per side"
                )
            width = cols - 2 * (EDGE_THRESHOLD - _FAST_BORDER)
            height = rows - 2 * (EDGE_THRESHOLD - _FAST_BORDER)
            n_cc = width // CELL_SIZE
            n_cr = height // CELL_SIZE
            self._levels.append(
                _LevelGeometry(
                    rows=rows,
                    cols=cols,
                    n_cell_cols=n_cc,
                    n_cell_rows=n_cr,
                    cell_w=math.ceil(width / n_cc),
                    cell_h=math.ceil(height / n_cr),
                )
            )
        b = 2 * (EDGE_THRESHOLD - _FAST_BORDER)
        self._search_w = np.array([g.cols - b for g in self._levels], dtype=np.int64)
        self._search_h = np.array([g.rows - b for g in self._levels], dtype=np.int64)
        self._workspaces = (_Workspace(params), _Workspace(params))
        self._pool: ThreadPoolExecutor | None = None
        self._pool_lock = threading.Lock()

    @property
    def n_levels(self) -> int:
        """Number of pyramid levels."""
        return self.params.n_levels

    def _check_image(self, image: NDArray[np.uint8], name: str) -> NDArray[np.uint8]:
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
        img = self._check_image(image, "input")
        return self._extract(img, self._workspaces[0])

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
        fut_r = pool.submit(self._extract, ri, self._workspaces[1])
        feat_l = self._extract(li, self._workspaces[0])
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

    # -- internals ---------------------------------------------------------------------------

    def _fast_candidates(
        self, level_img: NDArray[np.uint8], geo: _LevelGeometry, ws: _Workspace
    ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float32]]:
        """Gridded FAST on one level: corners (search-rectangle coordinates) and FAST scores.

        One non-max-suppressed FAST pass at iniThFAST over the whole search rectangle; cells
        left without a corner are searched again at minThFAST: cell by cell on ORB-SLAM's cell
        windows (35 px + 3 px margins) when there are few of them, else by one minThFAST pass
        whose corners in those cells are kept (OpenCV's FAST score is the largest threshold
        at which a pixel is a corner, so both passes agree on every corner they share).
        """
        b = EDGE_THRESHOLD - _FAST_BORDER
        roi = level_img[b : geo.rows - b, b : geo.cols - b]
        qx, qy, resp = _keypoint_arrays(ws.fast_ini.detect(roi), 0, 0)
        n_cells = geo.n_cell_cols * geo.n_cell_rows
        cell = self._cell_of(qx, qy, geo)
        weak = np.flatnonzero(np.bincount(cell, minlength=n_cells) == 0)
        if weak.size == 0 or self.params.min_th_fast == self.params.ini_th_fast:
            return qx, qy, resp
        parts = [(qx, qy, resp)]
        if weak.size <= max(_PER_CELL_LIMIT, (2 * n_cells) // 3):
            roi_h, roi_w = roi.shape
            found: list[cv2.KeyPoint] = []
            offsets: list[tuple[int, int, int]] = []
            detect = ws.fast_min.detect
            for c in weak.tolist():  # textureless cells (a loop over cells, not features)
                i, j = divmod(c, geo.n_cell_cols)
                y0, x0 = i * geo.cell_h, j * geo.cell_w
                if y0 >= roi_h - _FAST_BORDER or x0 >= roi_w - 2 * _FAST_BORDER:
                    continue
                y1 = min(y0 + geo.cell_h + 2 * _FAST_BORDER, roi_h)
                x1 = min(x0 + geo.cell_w + 2 * _FAST_BORDER, roi_w)
                kps = detect(roi[y0:y1, x0:x1])
                if kps:
                    found.extend(kps)
                    offsets.append((x0, y0, len(kps)))
            if found:
                cx, cy, cresp = _keypoint_arrays(found, 0, 0)
                off = np.array(offsets, dtype=np.int64)
                # a cell whose best corner reaches iniThFAST here was only emptied by the global
                # pass (suppressed by a stronger corner across its border); ORB-SLAM's iniThFAST
                # search of that cell finds it, so such a cell keeps its iniThFAST corners only
                group = np.repeat(np.arange(off.shape[0]), off[:, 2])
                cell_best = np.maximum.reduceat(cresp, np.cumsum(off[:, 2]) - off[:, 2])
                ini = self.params.ini_th_fast
                keep = (cresp >= ini) | (cell_best[group] < ini)
                parts.append(
                    (
                        (cx + np.repeat(off[:, 0], off[:, 2]))[keep],
                        (cy + np.repeat(off[:, 1], off[:, 2]))[keep],
                        cresp[keep],
                    )
                )
        else:
            mx, my, mresp = _keypoint_arrays(ws.fast_min.detect(roi), 0, 0)
            in_weak = np.zeros(n_cells, dtype=bool)
            in_weak[weak] = True
            sel = in_weak[self._cell_of(mx, my, geo)]
            parts.append((mx[sel], my[sel], mresp[sel]))
        return (
            np.concatenate([p[0] for p in parts]),
            np.concatenate([p[1] for p in parts]),
            np.concatenate([p[2] for p in parts]),
        )

    @staticmethod
    def _cell_of(qx: NDArray[np.int64], qy: NDArray[np.int64], geo: _LevelGeometry) -> NDArray:
        """ORB-SLAM grid cell index of search-rectangle coordinates (detection at >= 3 px)."""
        cj = np.minimum((qx - _FAST_BORDER) // geo.cell_w, geo.n_cell_cols - 1)
        ci = np.minimum((qy - _FAST_BORDER) // geo.cell_h, geo.n_cell_rows - 1)
        return ci * geo.n_cell_cols + cj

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
        with self._workspaces[0].lock:
            qx, qy, score = self._fast_candidates(img, geo, self._workspaces[0])
        b = EDGE_THRESHOLD - _FAST_BORDER
        return qx + b, qy + b, score

    def _extract(self, img: NDArray[np.uint8], ws: _Workspace) -> Features:
        with ws.lock:
            pyramid = build_pyramid(img, self.params.scale_factor, self.params.n_levels)
            cand = [
                self._fast_candidates(pyramid[level], geo, ws)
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
            b = EDGE_THRESHOLD - _FAST_BORDER
            lx = qx[sel] + b
            ly = qy[sel] + b
            resp = resp[sel]
            octave = lev[sel]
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
                desc[s0:s1] = self._describe(
                    pyramid[level], lx[s0:s1], ly[s0:s1], angle[s0:s1], resp[s0:s1], ws
                )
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

    @staticmethod
    def _describe(
        level_img: NDArray[np.uint8],
        lx: NDArray[np.int64],
        ly: NDArray[np.int64],
        ang: NDArray[np.float32],
        resp: NDArray[np.float32],
        ws: _Workspace,
    ) -> NDArray[np.uint8]:
        """rBRIEF bits via OpenCV ORB ``compute`` on the level image (it blurs 7×7, σ=2 first)."""
        kps = [
            cv2.KeyPoint(x, y, PATCH_SIZE, a, r, 0)
            for x, y, a, r in zip(
                lx.tolist(), ly.tolist(), ang.tolist(), resp.tolist(), strict=True
            )
        ]
        out_kps, desc = ws.orb.compute(level_img, kps)
        if desc is None or len(out_kps) != len(kps):
            raise RuntimeError(  # our keypoints are >= EDGE_THRESHOLD from every border
                f"ORB descriptor step dropped keypoints ({len(kps)} in, {len(out_kps)} out)"
            )
        return desc
