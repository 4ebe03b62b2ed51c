"""Frames (vslam.slam.frontend.frame): the pyramid's scale table worked out by hand, a frame's
match bookkeeping on hand-set ids, the freeze detector's thresholds on both sides (mean
absolute difference of the strided samples, texture), and the front end on a fronto-parallel
plane whose true disparity (hence depth = bf / d) is known.
(Identical/noisy/flat pairs and real still cameras are in test_frozen_camera.py.)"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from vslam.camera import StereoCamera, StereoFrame
from vslam.slam.frontend.features import OrbExtractor, OrbParams
from vslam.slam.frontend.frame import Frame, FreezeDetector, FrontEnd, Pyramid
from vslam.slam.settings import Settings

CAM = StereoCamera(fx=450.0, fy=450.0, cx=320.0, cy=240.0, baseline=0.3, width=640, height=480)


def _textured(shape: tuple[int, int], seed: int) -> np.ndarray:
    """Noise at several scales (2-32 px), stretched to 0..255: corners at every level."""
    rng = np.random.default_rng(seed)
    h, w = shape
    acc = np.zeros(shape)
    for cell in (2, 4, 8, 16, 32):
        small = rng.standard_normal((h // cell + 2, w // cell + 2))
        acc += cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC) * math.sqrt(cell)
    acc = (acc - acc.mean()) / acc.std()
    return np.clip(128 + 40 * acc, 0, 255).astype(np.uint8)


def _shifted(img: np.ndarray, d: float) -> np.ndarray:
    """The right view of a fronto-parallel plane at disparity d: right(x) = left(x + d)."""
    m = np.array([[1.0, 0.0, d], [0.0, 1.0, 0.0]])
    return cv2.warpAffine(
        img, m, (img.shape[1], img.shape[0]),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REFLECT_101,
    )


# --- Pyramid --------------------------------------------------------------------------------


def test_pyramid_scales_and_variances_are_powers_of_the_factor() -> None:
    """scaleFactor 1.5, 4 levels: s = 1, 1.5, 2.25, 3.375 and σ² = s² (hand-computed)."""
    p = Pyramid.from_settings(Settings(scale_factor=1.5, n_levels=4))
    assert p.n_levels == 4 and p.scale_factor == 1.5
    np.testing.assert_allclose(p.scale_factors, [1.0, 1.5, 2.25, 3.375], rtol=1e-15)
    np.testing.assert_allclose(p.level_sigma2, [1.0, 2.25, 5.0625, 11.390625], rtol=1e-15)
    np.testing.assert_allclose(p.inv_level_sigma2 * p.level_sigma2, 1.0, rtol=1e-15)
    assert p.log_scale == pytest.approx(math.log(1.5), rel=1e-15)
    # ORB-SLAM3's defaults: 8 levels at 1.2, the last 1.2**7 = 3.5831808
    d = Pyramid.from_settings(Settings())
    assert d.scale_factors.shape == (8,)
    assert d.scale_factors[-1] == pytest.approx(3.5831808, rel=1e-12)


# --- Frame bookkeeping ----------------------------------------------------------------------


def _frame(depth: list[float]) -> Frame:
    n = len(depth)
    return Frame(
        timestamp=1.5, index=3, xy=np.zeros((n, 2)), octave=np.zeros(n, np.int32),
        angle=np.zeros(n, np.float32), descriptors=np.zeros((n, 32), np.uint8),
        u_right=np.full(n, -1.0), depth=np.array(depth),
    )


def test_new_frame_has_no_matches_and_depth_means_positive() -> None:
    """Fresh frame: every id -1, no outliers, zero positions; has_depth is depth > 0."""
    f = _frame([2.0, -1.0, 0.0, 7.5, 1e-6])
    assert f.n == 5
    assert f.point_ids.tolist() == [-1] * 5 and f.point_ids.dtype == np.int64
    assert not f.outlier.any() and f.point_xyz.shape == (5, 3) and not f.point_xyz.any()
    assert f.has_depth.tolist() == [True, False, False, True, True]
    assert f.T_cw is None and not f.frozen


def test_matched_inliers_and_dropping_outliers() -> None:
    """Ids -1 (none), -2 (visual-odometry point), >= 0 (map point); outliers unmatched."""
    f = _frame([1.0] * 6)
    f.point_ids[:] = [-1, -2, 3, 4, 5, -1]
    f.outlier[[1, 4]] = True
    assert f.matched().tolist() == [False, True, True, True, True, False]
    # map inliers: a real map point (>= 0) not flagged
    assert f.map_inliers().tolist() == [False, False, True, True, False, False]
    f.drop_outliers()
    assert f.point_ids.tolist() == [-1, -1, 3, 4, -1, -1]
    assert not f.outlier.any()
    assert f.map_inliers().tolist() == [False, False, True, True, False, False]
    f.outlier[2] = True
    f.clear_matches()
    assert f.point_ids.tolist() == [-1] * 6 and not f.outlier.any()


# --- FreezeDetector thresholds --------------------------------------------------------------


def test_mad_bound_is_inclusive_on_the_strided_samples() -> None:
    """64×64 at stride 4 = 256 samples: +1 on k sampled pixels is a MAD of k/256, so 64
    changed samples (MAD 0.25) is frozen at max_mad 0.25 and 65 (0.2539) is live."""
    left, right = _textured((64, 64), 1), _textured((64, 64), 2)
    rows, cols = np.meshgrid(np.arange(0, 64, 4), np.arange(0, 64, 4), indexing="ij")
    ok = left[rows, cols] < 255
    rr, cc = rows[ok], cols[ok]
    assert rr.size >= 65
    for k, frozen in ((64, True), (65, False)):
        det = FreezeDetector(max_mad=0.25, stride=4)
        det.update(left, right)
        moved = left.copy()
        moved[rr[:k], cc[:k]] += 1
        assert det.update(moved, right.copy()) is frozen
        assert det.last_mad == (pytest.approx(k / 256), 0.0)


def test_pixels_between_samples_are_not_compared() -> None:
    """Stride 4 reads every 4th row and column only: changing every other pixel off that
    grid leaves the MAD at exactly 0 (no averaging), changing one grid pixel by > 64 grey
    levels (MAD > 64/256 = 0.25) does not."""
    left, right = _textured((64, 64), 3), _textured((64, 64), 4)
    det = FreezeDetector(stride=4)
    det.update(left, right)
    off = left.copy()
    off[1::2, :] = 255 - off[1::2, :]  # odd rows: never sampled
    off[:, 1::2] = 0  # odd columns: never sampled
    assert det.update(off, right)
    assert det.last_mad == (0.0, 0.0)
    on = off.copy()
    on[8, 8] = 0 if on[8, 8] >= 128 else 255
    jump = abs(int(on[8, 8]) - int(off[8, 8]))
    assert jump > 64
    assert not det.update(on, right)
    assert det.last_mad[0] == pytest.approx(jump / 256)


def test_texture_bound_is_inclusive() -> None:
    """Stride 1, left half 100 and right half 104: the sample std is exactly 2 (frozen at
    min_std 2); halves 100 and 103 give 1.5 (flat: not frozen)."""
    right = _textured((16, 16), 5)
    for hi, frozen in ((104, True), (103, False)):
        img = np.full((16, 16), 100, np.uint8)
        img[:, 8:] = hi
        det = FreezeDetector(stride=1, min_std=2.0)
        det.update(img, right)
        assert det.update(img.copy(), right.copy()) is frozen
    det.reset()
    assert not det.update(right, right)  # after reset: nothing to compare with
    assert all(math.isnan(m) for m in det.last_mad)


@pytest.mark.parametrize(
    "kwargs", [{"max_mad": -0.1}, {"stride": 0}, {"min_std": -1.0}, {"max_mad": float("nan")}]
)
def test_detector_refuses_bad_thresholds(kwargs: dict[str, float]) -> None:
    """Negative or NaN bounds and a stride below 1 are refused."""
    with pytest.raises(ValueError, match="FreezeDetector"):
        FreezeDetector(**kwargs)  # type: ignore[arg-type]


# --- FrontEnd on a plane of known disparity --------------------------------------------------


@pytest.fixture(scope="module")
def plane_pair() -> tuple[np.ndarray, np.ndarray]:
    """Left image and the right view of a fronto-parallel plane at disparity 20 px."""
    left = _textured((480, 640), 11)
    return left, _shifted(left, 20.0)


def test_front_end_depth_is_bf_over_the_true_disparity(
    plane_pair: tuple[np.ndarray, np.ndarray],
) -> None:
    """Plane at disparity 20 px: matched features have u_left - u_right = 20 (to the ~0.2 px
    of SAD + parabola refinement) and depth bf / (u_left - u_right), near 450·0.3 / 20 = 6.75 m;
    unmatched ones have u_right = depth = -1."""
    left, right = plane_pair
    fe = FrontEnd(Settings(n_features=1000), CAM)
    try:
        f, timings = fe.process(StereoFrame(0.5, left, right, index=7))
    finally:
        fe.close()
    assert f.timestamp == 0.5 and f.index == 7 and not f.frozen
    assert set(timings) == {"extract", "stereo"}
    ok = f.depth > 0
    assert ok.sum() > 0.5 * f.n
    disp = f.xy[ok, 0] - f.u_right[ok]
    assert np.median(np.abs(disp - 20.0)) < 0.3
    assert np.mean(np.abs(disp - 20.0) < 1.0) > 0.9
    assert abs(np.median(disp) - 20.0) < 0.1  # unbiased
    np.testing.assert_allclose(f.depth[ok], CAM.bf / disp, rtol=1e-5)  # float32 coordinates
    assert np.median(np.abs(f.depth[ok] - 6.75)) < 0.1
    assert np.all(f.u_right[~ok] == -1.0) and np.all(f.depth[~ok] == -1.0)


def test_front_end_moves_level_coordinates_to_pixel_centres(
    plane_pair: tuple[np.ndarray, np.ndarray],
) -> None:
    """A level-k corner at xk is reported by the extractor at xk·s^k; its level-0 pixel
    centre is (xk + 0.5)·s^k - 0.5, i.e. +0.5·(1.2^k - 1) on both u and v."""
    left, right = plane_pair
    settings = Settings(n_features=1000)
    fe = FrontEnd(settings, CAM)
    try:
        f, _ = fe.process(StereoFrame(0.0, left, right))
    finally:
        fe.close()
    raw = OrbExtractor(OrbParams(n_features=1000), left.shape).extract(left)
    np.testing.assert_array_equal(f.octave, raw.octave)
    shift = 0.5 * (1.2 ** raw.octave.astype(np.float64) - 1.0)
    np.testing.assert_allclose(f.xy, raw.xy + shift[:, None], atol=1e-4)
    assert f.octave.max() >= 3  # coarse levels (shift >= 0.36 px) are exercised


def test_front_end_repeated_pair_is_frozen_with_the_previous_features(
    plane_pair: tuple[np.ndarray, np.ndarray],
) -> None:
    """The same pair again is frozen: the previous features (copies), no stereo work; a new
    pair is live again, and a pair of another size gets a new extractor."""
    left, right = plane_pair
    fe = FrontEnd(Settings(n_features=500), CAM)
    try:
        f0, _ = fe.process(StereoFrame(0.0, left, right, index=0))
        f0.point_ids[:] = 9  # tracking's edits of the first frame must not leak into the copy
        f1, t1 = fe.process(StereoFrame(0.05, left.copy(), right.copy(), index=1))
        assert f1.frozen and t1["stereo"] == 0.0
        assert (f1.timestamp, f1.index) == (0.05, 1)
        for name in ("xy", "octave", "angle", "descriptors", "u_right", "depth"):
            np.testing.assert_array_equal(getattr(f1, name), getattr(f0, name))
            assert not np.shares_memory(getattr(f1, name), getattr(f0, name))
        assert np.all(f1.point_ids == -1)
        other = _textured((480, 640), 12)
        f2, _ = fe.process(StereoFrame(0.1, other, _shifted(other, 10.0), index=2))
        assert not f2.frozen
        assert not np.array_equal(f2.descriptors[:50], f0.descriptors[:50])
        small = np.ascontiguousarray(other[:240, :320])
        f3, _ = fe.process(StereoFrame(0.15, small, _shifted(small, 10.0), index=3))
        assert not f3.frozen and f3.n > 0
        assert f3.xy[:, 0].max() < 320 and f3.xy[:, 1].max() < 240
    finally:
        fe.close()
