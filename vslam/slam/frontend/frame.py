"""Frames for tracking: ORB features of a stereo pair with their stereo depth and map matches.

``FrontEnd`` turns a ``StereoFrame`` into a :class:`Frame` (left/right extraction in parallel,
then row-band stereo matching) with the project's ORB-SLAM-style extractor and stereo matcher
(:mod:`vslam.slam.frontend.features` / :mod:`vslam.slam.frontend.stereo`). The seam is
``FrontEnd.process(frame) -> (Frame, timings)``.

``FreezeDetector`` flags a stereo pair that repeats the previous one (a frozen camera driver
re-sending its last buffer with advancing timestamps); such a frame is marked ``frozen`` and
carries the previous pair's features, and the tracker holds its pose instead of tracking it.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vslam.camera import StereoCamera, StereoFrame
from vslam.slam.frontend.features import OrbExtractor, OrbParams
from vslam.slam.frontend.stereo import match_stereo
from vslam.slam.settings import Settings

__all__ = ["Frame", "FreezeDetector", "FrontEnd", "Pyramid"]

log = logging.getLogger(__name__)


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

    def drop_outliers(self) -> None:
        """Unmatch the features the pose optimiser flagged as outliers."""
        self.point_ids[self.outlier] = -1
        self.outlier[:] = False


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


# ----------------------------------------------------------------------------- front end
class FrontEnd:
    """Extraction + stereo matching for one camera/settings (one extractor per image size)."""

    def __init__(
        self, settings: Settings, camera: StereoCamera, freeze: FreezeDetector | None = None
    ) -> None:
        """``freeze`` decides which pairs repeat the previous one (default thresholds)."""
        self.settings = settings
        self.camera = camera
        self.pyramid = Pyramid.from_settings(settings)
        self._ext: OrbExtractor | None = None
        self._shape: tuple[int, int] | None = None
        #: The feature front end's name, as run.json records it.
        self.backend = "vslam"
        self.pixel_centre_fix = True
        self.freeze = freeze if freeze is not None else FreezeDetector()
        self._last: Frame | None = None

    def _make_extractor(self, shape: tuple[int, int]) -> OrbExtractor:
        """The extractor for one image size (a new size replaces the previous one)."""
        self.close()
        self._shape = shape
        s = self.settings
        params = OrbParams(
            n_features=s.n_features,
            scale_factor=s.scale_factor,
            n_levels=s.n_levels,
            ini_th_fast=s.ini_th_fast,
            min_th_fast=s.min_th_fast,
        )
        self._ext = OrbExtractor(params, shape)
        log.info("feature front end: vslam extractor, vslam stereo matcher")
        return self._ext

    def close(self) -> None:
        """Stop the extractor's worker threads."""
        if self._ext is not None:
            self._ext.close()

    def process(self, frame: StereoFrame) -> tuple[Frame, dict[str, float]]:
        """Features, stereo depth and per-stage timings (ms) of one stereo pair."""
        shape = (int(frame.left.shape[0]), int(frame.left.shape[1]))
        ext = (
            self._ext
            if self._shape == shape and self._ext is not None
            else (self._make_extractor(shape))
        )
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
        fl, fr = ext.extract_pair(frame.left, frame.right)
        xy = np.asarray(fl.xy, dtype=np.float64)
        octave = np.asarray(fl.octave, dtype=np.int32)
        angle = np.asarray(fl.angle, dtype=np.float32)
        desc = np.ascontiguousarray(fl.descriptors, dtype=np.uint8)
        t1 = time.perf_counter()
        sm = match_stereo(fl, fr, frame.left, frame.right, self.camera, ext.scale_factors)
        u_right = np.asarray(sm.u_right, dtype=np.float64)
        depth = np.asarray(sm.depth, dtype=np.float64)
        depth = np.where(np.isfinite(depth) & (depth > 0), depth, -1.0)
        if self.pixel_centre_fix:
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
