"""Frames for tracking: ORB features of a stereo pair with their stereo depth and map matches.

``FrontEnd`` turns a ``StereoFrame`` into a :class:`Frame` (left/right extraction in parallel,
then row-band stereo matching). It uses the project's ORB-SLAM-style extractor and stereo
matcher (``vslam.slam.frontend.features`` / ``vslam.slam.frontend.stereo``) when present;
otherwise a small OpenCV-ORB stand-in with the same matching rules, so the tracker never
depends on which is installed. The seam is ``FrontEnd.process(frame) -> (Frame, timings)``.

``FreezeDetector`` flags a stereo pair that repeats the previous one (a frozen camera driver
re-sending its last buffer with advancing timestamps); such a frame is marked ``frozen`` and
carries the previous pair's features, and the tracker holds its pose instead of tracking it.
"""

from __future__ import annotations

import logging
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from vslam.camera import StereoCamera, StereoFrame
from vslam.slam.frontend.descriptors import hamming_pairs
from vslam.slam.settings import Settings

__all__ = ["Frame", "FreezeDetector", "FrontEnd", "Pyramid"]

log = logging.getLogger(__name__)

#: ORB-SLAM's stereo descriptor threshold: (TH_HIGH + TH_LOW) / 2.
STEREO_TH_ORB = 75


@dataclass(frozen=True, slots=True)
class Pyramid:
    """Per-level scale factors and ORB-SLAM's per-level measurement variances (σ² = s²)."""

    scale_factor: float
    n_levels: int
    scale_factors: NDArray[np.float64] = field(repr=False)
    level_sigma2: NDArray[np.float64] = field(repr=False)
    inv_level_sigma2: NDArray[np.float64] = field(repr=False)

    @classmethod
    def from_settings(cls, settings: Settings) -> Pyramid:
        """Pyramid of ``nLevels`` levels at ``scaleFactor``."""
        s = settings.scale_factor ** np.arange(settings.n_levels, dtype=np.float64)
        return cls(settings.scale_factor, settings.n_levels, s, s**2, 1.0 / s**2)

    @property
    def log_scale(self) -> float:
        """log(scaleFactor), used to predict the level of a point from its distance."""
        return float(np.log(self.scale_factor))


@dataclass(eq=False)
class Frame:
    """One stereo frame's left features and their map associations (mutable during tracking).

    ``u_right``/``depth`` are ``-1`` where stereo matching found nothing. ``point_ids`` holds
    a map-point id per feature (``-1`` none, ``-2`` a temporary visual-odometry point),
    ``point_xyz`` the matched point's world position, ``outlier`` the pose optimiser's verdict.
    """

    timestamp: float
    index: int
    xy: NDArray[np.float64] = field(repr=False)
    octave: NDArray[np.int32] = field(repr=False)
    angle: NDArray[np.float32] = field(repr=False)
    descriptors: NDArray[np.uint8] = field(repr=False)
    u_right: NDArray[np.float64] = field(repr=False)
    depth: NDArray[np.float64] = field(repr=False)
    T_cw: NDArray[np.float64] | None = field(default=None, repr=False)
    #: The stereo pair repeats the previous one (see :class:`FreezeDetector`): not tracked.
    frozen: bool = False
    point_ids: NDArray[np.int64] = field(init=False, repr=False)
    point_xyz: NDArray[np.float64] = field(init=False, repr=False)
    outlier: NDArray[np.bool_] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        n = self.n
        self.point_ids = np.full(n, -1, dtype=np.int64)
        self.point_xyz = np.zeros((n, 3))
        self.outlier = np.zeros(n, dtype=bool)

    @property
    def n(self) -> int:
        """Number of features."""
        return int(self.xy.shape[0])

    @property
    def has_depth(self) -> NDArray[np.bool_]:
        """Features with a stereo match."""
        return self.depth > 0

    def clear_matches(self) -> None:
        """Forget all map associations (before re-matching)."""
        self.point_ids[:] = -1
        self.outlier[:] = False

    def matched(self) -> NDArray[np.bool_]:
        """Features associated with a map or temporary point."""
        return self.point_ids != -1

    def map_inliers(self) -> NDArray[np.bool_]:
        """Features matched to a real map point and not flagged as outliers."""
        return (self.point_ids >= 0) & ~self.outlier


# ----------------------------------------------------------------------------- frozen camera
class FreezeDetector:
    """Detects a stereo pair that repeats the previous one: a frozen camera, not a still one.

    Both images are sampled every ``stride`` pixels (no averaging: averaging would smooth away
    the sensor noise that tells a live camera from a frozen one) and compared with the previous
    pair's samples. The pair is frozen when the mean absolute difference of the left and of the
    right samples is at most ``max_mad`` grey levels and the image has texture (sample standard
    deviation at least ``min_std``). A live camera never repeats its noise: the standing-still
    EuRoC V1_01 span differs by 1.2-3.1 grey levels between consecutive frames, 5x the default
    bound. Flat images (lens cap, darkness, saturation) are equal by clipping, not by a frozen
    driver, and are left to the tracker's blank-frame handling.
    """

    def __init__(self, max_mad: float = 0.25, stride: int = 4, min_std: float = 2.0) -> None:
        if not (max_mad >= 0.0 and stride >= 1 and min_std >= 0.0):
            raise ValueError("FreezeDetector: max_mad >= 0, stride >= 1 and min_std >= 0")
        self.max_mad = float(max_mad)
        self.stride = int(stride)
        self.min_std = float(min_std)
        self._prev: tuple[NDArray[np.int16], NDArray[np.int16]] | None = None
        #: Mean absolute differences (left, right) of the last comparison; NaN when none.
        self.last_mad: tuple[float, float] = (float("nan"), float("nan"))

    def reset(self) -> None:
        """Forget the previous pair (the next one is never frozen)."""
        self._prev = None
        self.last_mad = (float("nan"), float("nan"))

    def _sample(self, img: NDArray[Any]) -> NDArray[np.int16]:
        s = self.stride
        return np.asarray(img)[::s, ::s].astype(np.int16)

    def update(self, left: NDArray[Any], right: NDArray[Any]) -> bool:
        """Compare a pair with the previous one (then remember it): True when it repeats it."""
        cur = (self._sample(left), self._sample(right))
        prev, self._prev = self._prev, cur
        if prev is None or prev[0].shape != cur[0].shape or prev[1].shape != cur[1].shape:
            self.last_mad = (float("nan"), float("nan"))
            return False
        mad_l = float(np.abs(cur[0] - prev[0]).mean())
        mad_r = float(np.abs(cur[1] - prev[1]).mean())
        self.last_mad = (mad_l, mad_r)
        if mad_l > self.max_mad or mad_r > self.max_mad:
            return False
        return float(cur[0].std()) >= self.min_std and float(cur[1].std()) >= self.min_std


# ----------------------------------------------------------------------------- stand-ins
class _CvOrbExtractor:
    """Stand-in extractor: OpenCV ORB with the ORB-SLAM pyramid and FAST threshold."""

    def __init__(self, settings: Settings) -> None:
        self._orb = cv2.ORB_create(
            nfeatures=settings.n_features,
            scaleFactor=settings.scale_factor,
            nlevels=settings.n_levels,
            edgeThreshold=19,
            patchSize=31,
            fastThreshold=settings.ini_th_fast,
        )

    def extract(self, img: NDArray[np.uint8]) -> tuple[Any, ...]:
        """(xy, octave, angle, descriptors) of one image."""
        kps, desc = self._orb.detectAndCompute(img, None)
        if desc is None or not kps:
            return (
                np.zeros((0, 2)),
                np.zeros(0, np.int32),
                np.zeros(0, np.float32),
                np.zeros((0, 32), np.uint8),
            )
        xy = np.array([k.pt for k in kps], dtype=np.float64)
        octave = np.array([k.octave for k in kps], dtype=np.int32)
        angle = np.array([k.angle for k in kps], dtype=np.float32)
        return xy, octave, angle, desc


def _stereo_match_fallback(
    xy_l: NDArray[np.float64],
    oct_l: NDArray[np.int32],
    desc_l: NDArray[np.uint8],
    xy_r: NDArray[np.float64],
    oct_r: NDArray[np.int32],
    desc_r: NDArray[np.uint8],
    left_img: NDArray[np.uint8],
    right_img: NDArray[np.uint8],
    camera: StereoCamera,
    pyr: Pyramid,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """ORB-SLAM's stereo rules: row band ±2·s^octave, octave ±1, disparity in [0, fx),
    Hamming < 75, 11×11 SAD sub-pixel refinement with a parabola, SAD > 2.1×median rejected."""
    n = xy_l.shape[0]
    u_right = np.full(n, -1.0)
    depth = np.full(n, -1.0)
    if n == 0 or xy_r.shape[0] == 0:
        return u_right, depth
    band = 2.0 * pyr.scale_factors[oct_l]
    dv = np.abs(xy_l[:, None, 1] - xy_r[None, :, 1])
    disp = xy_l[:, None, 0] - xy_r[None, :, 0]
    ok = (dv <= band[:, None]) & (disp >= 0) & (disp < camera.fx)
    ok &= np.abs(oct_l[:, None] - oct_r[None, :]) <= 1
    li, rj = np.nonzero(ok)
    if li.size == 0:
        return u_right, depth
    hd = hamming_pairs(desc_l[li], desc_r[rj])
    order = np.lexsort((hd, li))
    li, rj, hd = li[order], rj[order], hd[order]
    first = np.ones(li.size, bool)
    first[1:] = li[1:] != li[:-1]
    li, rj, hd = li[first], rj[first], hd[first]
    good = hd < STEREO_TH_ORB
    li, rj = li[good], rj[good]
    if li.size == 0:
        return u_right, depth
    # sub-pixel refinement at full resolution: SAD of an 11×11 window over ±5 px shifts
    w, L = 5, 5
    h_img, w_img = left_img.shape
    ul = np.round(xy_l[li, 0]).astype(int)
    vl = np.round(xy_l[li, 1]).astype(int)
    ur0 = np.round(xy_r[rj, 0]).astype(int)
    inside = (
        (vl - w >= 0)
        & (vl + w < h_img)
        & (ul - w >= 0)
        & (ul + w < w_img)
        & (ur0 - w - L >= 0)
        & (ur0 + w + L < w_img)
    )
    li, rj, ul, vl, ur0 = li[inside], rj[inside], ul[inside], vl[inside], ur0[inside]
    if li.size == 0:
        return u_right, depth
    off = np.arange(-w, w + 1)
    rows = vl[:, None, None] + off[None, :, None]
    cols_l = ul[:, None, None] + off[None, None, :]
    patch_l = left_img[rows, cols_l].astype(np.float32)
    patch_l -= patch_l[:, w : w + 1, w : w + 1]
    shifts = np.arange(-L, L + 1)
    cols_r = ur0[:, None, None, None] + shifts[None, :, None, None] + off[None, None, None, :]
    patch_r = right_img[rows[:, None, :, :], cols_r].astype(np.float32)
    patch_r -= patch_r[:, :, w : w + 1, w : w + 1]
    sad = np.abs(patch_r - patch_l[:, None]).sum(axis=(2, 3))
    best = np.argmin(sad, axis=1)
    interior = (best > 0) & (best < 2 * L)
    idx = np.arange(best.size)
    b = np.clip(best, 1, 2 * L - 1)
    d1, d2, d3 = sad[idx, b - 1], sad[idx, b], sad[idx, b + 1]
    denom = 2.0 * (d1 + d3 - 2.0 * d2)
    delta = np.where(np.abs(denom) > 1e-9, (d1 - d3) / np.where(denom == 0, 1, denom), 0.0)
    interior &= np.abs(delta) <= 1.0
    best_sad = sad[idx, best]
    ur = ur0 + (best - L) + delta
    disparity = xy_l[li, 0] - ur
    valid = interior & (disparity > 0) & (disparity < camera.fx)
    if valid.any():
        valid &= best_sad <= 2.1 * np.median(best_sad[valid])
    li, ur, disparity = li[valid], ur[valid], disparity[valid]
    u_right[li] = ur
    depth[li] = camera.bf / np.maximum(disparity, 0.01)
    return u_right, depth


# ----------------------------------------------------------------------------- front end
class FrontEnd:
    """Extraction + stereo matching for one camera/settings; reuses one thread pool."""

    def __init__(
        self, settings: Settings, camera: StereoCamera, freeze: FreezeDetector | None = None
    ) -> None:
        """``freeze`` decides which pairs repeat the previous one (default thresholds)."""
        self.settings = settings
        self.camera = camera
        self.pyramid = Pyramid.from_settings(settings)
        self._pool = ThreadPoolExecutor(max_workers=2, thread_name_prefix="orb")
        self._ext_l: Any = None
        self._ext_r: Any = None
        self._shape: tuple[int, int] | None = None
        self._match_stereo: Any = None
        self.backend = "unset"
        self.pixel_centre_fix = True
        self.freeze = freeze if freeze is not None else FreezeDetector()
        self._last: Frame | None = None

    def _make_extractors(self, shape: tuple[int, int]) -> None:
        """Build the extractor for one image size (project extractor when installed)."""
        self._shape = shape
        s = self.settings
        try:
            from vslam.slam.frontend.features import OrbExtractor, OrbParams

            params = OrbParams(
                n_features=s.n_features,
                scale_factor=s.scale_factor,
                n_levels=s.n_levels,
                ini_th_fast=s.ini_th_fast,
                min_th_fast=s.min_th_fast,
            )
            self._ext_l = OrbExtractor(params, shape)
            self._ext_r = None
            self.backend = "vslam"
        except ImportError:
            self._ext_l = _CvOrbExtractor(s)
            self._ext_r = _CvOrbExtractor(s)
            self.backend = "opencv"
        try:
            from vslam.slam.frontend.stereo import match_stereo

            self._match_stereo = match_stereo
        except ImportError:
            self._match_stereo = None
        log.info(
            "feature front end: %s extractor, %s stereo matcher",
            self.backend,
            "vslam" if self._match_stereo is not None else "fallback",
        )

    def close(self) -> None:
        """Stop the worker threads."""
        self._pool.shutdown(wait=False)
        closer = getattr(self._ext_l, "close", None)
        if closer is not None:
            closer()

    def process(self, frame: StereoFrame) -> tuple[Frame, dict[str, float]]:
        """Features, stereo depth and per-stage timings (ms) of one stereo pair."""
        shape = (int(frame.left.shape[0]), int(frame.left.shape[1]))
        if self._shape != shape:
            self._make_extractors(shape)
        t0 = time.perf_counter()
        last = self._last
        if self.freeze.update(frame.left, frame.right) and last is not None:
            # a repeated pair has the previous pair's features: no extraction, tracking holds
            out = Frame(
                timestamp=float(frame.timestamp),
                index=int(frame.index),
                xy=last.xy.copy(),
                octave=last.octave.copy(),
                angle=last.angle.copy(),
                descriptors=last.descriptors.copy(),
                u_right=last.u_right.copy(),
                depth=last.depth.copy(),
                frozen=True,
            )
            return out, {"extract": (time.perf_counter() - t0) * 1e3, "stereo": 0.0}
        fl: Any = None
        fr: Any = None
        if self.backend == "vslam":
            fl, fr = self._ext_l.extract_pair(frame.left, frame.right)
            xy = np.asarray(fl.xy, dtype=np.float64)
            octave = np.asarray(fl.octave, dtype=np.int32)
            angle = np.asarray(fl.angle, dtype=np.float32)
            desc = np.ascontiguousarray(fl.descriptors, dtype=np.uint8)
            right = (
                np.asarray(fr.xy, np.float64),
                np.asarray(fr.octave, np.int32),
                np.asarray(fr.angle, np.float32),
                np.ascontiguousarray(fr.descriptors),
            )
        else:
            fut_r = self._pool.submit(self._ext_r.extract, frame.right)
            xy, octave, angle, desc = self._ext_l.extract(frame.left)
            right = fut_r.result()
        t1 = time.perf_counter()
        if self._match_stereo is not None and fl is not None:
            sm = self._match_stereo(
                fl, fr, frame.left, frame.right, self.camera, self._ext_l.scale_factors
            )
            u_right = np.asarray(sm.u_right, dtype=np.float64)
            depth = np.asarray(sm.depth, dtype=np.float64)
        else:
            u_right, depth = _stereo_match_fallback(
                xy,
                octave,
                desc,
                right[0],
                right[1],
                right[3],
                frame.left,
                frame.right,
                self.camera,
                self.pyramid,
            )
        depth = np.where(np.isfinite(depth) & (depth > 0), depth, -1.0)
        if self.backend == "vslam" and self.pixel_centre_fix:
            # level-k coordinates scaled by s^k refer to pixel corners; bilinear pyramids map
            # pixel centres, x0 = (xk + 0.5)·s^k − 0.5: shift both u_left and u_right
            shift = 0.5 * (self.pyramid.scale_factors[octave] - 1.0)
            xy = xy + shift[:, None]
            u_right = u_right + shift
        u_right = np.where(depth > 0, u_right, -1.0)
        t2 = time.perf_counter()
        out = Frame(
            timestamp=float(frame.timestamp),
            index=int(frame.index),
            xy=xy,
            octave=octave,
            angle=angle,
            descriptors=desc,
            u_right=u_right,
            depth=depth,
        )
        self._last = out
        return out, {"extract": (t1 - t0) * 1e3, "stereo": (t2 - t1) * 1e3}
