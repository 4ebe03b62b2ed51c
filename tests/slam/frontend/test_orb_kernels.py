"""The compiled ORB kernels (vslam.slam.frontend.orb_kernels) called directly: the rBRIEF
pattern against OpenCV's source table, the centroid moments against ``cv2.moments`` and an
analytic ramp, and the steered-BRIEF bits against their definition re-computed in numpy and
against ``cv2.ORB.compute``. (The extractor-level wrappers are tested in test_features.py.)"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from vslam.slam.frontend.features import EDGE_THRESHOLD, circular_patch_umax
from vslam.slam.frontend.orb_kernels import (
    BRIEF_PATTERN,
    BRIEF_PATTERN_F32,
    centroid_moments,
    rbrief_bits,
)

#: The first 10 rows of ``bit_pattern_31_`` in OpenCV's modules/features2d/src/orb.cpp
#: (x1, y1, x2, y2), copied from that source file, not from this module.
OPENCV_FIRST_ROWS = [
    (8, -3, 9, 5),
    (4, 2, 7, -12),
    (-11, 9, -8, 2),
    (7, -12, 12, -13),
    (2, -13, 2, 12),
    (1, -7, 1, 6),
    (-2, -10, -2, -4),
    (-13, -13, -11, -8),
    (-13, -3, -12, -9),
    (10, 4, 11, 9),
]


def _image(shape: tuple[int, int], seed: int) -> np.ndarray:
    """Smoothed noise stretched to the full grey range (many distinct intensities)."""
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.uniform(0, 255, shape).astype(np.float32), (0, 0), 1.5)
    img = (img - img.min()) / (img.max() - img.min()) * 255.0
    return np.ascontiguousarray(img.astype(np.uint8))


def _points(shape: tuple[int, int], n: int, margin: int, seed: int) -> tuple[np.ndarray, ...]:
    """``n`` integer keypoints at least ``margin`` px inside the image."""
    rng = np.random.default_rng(seed)
    x = rng.integers(margin, shape[1] - margin, n).astype(np.int64)
    y = rng.integers(margin, shape[0] - margin, n).astype(np.int64)
    return x, y


# --- the pattern ----------------------------------------------------------------------------


def test_pattern_is_opencvs_table() -> None:
    """256 pairs, the first rows equal OpenCV's source, all within the extractor's border."""
    assert BRIEF_PATTERN.shape == (256, 4) and BRIEF_PATTERN.dtype == np.int8
    assert [tuple(int(v) for v in r) for r in BRIEF_PATTERN[:10]] == OPENCV_FIRST_ROWS
    # OpenCV's table spans -13..12: a rotated point stays within hypot(13, 13) = 18.4 px of the
    # keypoint, inside the 19-px EDGE_THRESHOLD border every level keeps
    assert BRIEF_PATTERN.min() == -13 and BRIEF_PATTERN.max() == 12
    radius = np.hypot(BRIEF_PATTERN[:, 0::2], BRIEF_PATTERN[:, 1::2].astype(float))
    assert radius.max() == pytest.approx(math.hypot(13, 13))
    assert round(radius.max()) < EDGE_THRESHOLD
    np.testing.assert_array_equal(BRIEF_PATTERN_F32, BRIEF_PATTERN.astype(np.float32))
    assert BRIEF_PATTERN_F32.dtype == np.float32


# --- centroid moments -----------------------------------------------------------------------


def _disc_mask(umax: np.ndarray) -> np.ndarray:
    """(2r+1)² mask of the patch rows |u| <= umax[|v|]."""
    r = umax.shape[0] - 1
    u = np.arange(-r, r + 1)
    return np.abs(u)[None, :] <= umax[np.abs(u)][:, None]


@pytest.mark.parametrize("umax", [circular_patch_umax(), np.array([3, 3, 2, 1], dtype=np.int64)])
def test_centroid_moments_equal_opencv_moments_of_the_masked_patch(umax: np.ndarray) -> None:
    """m10 = Σ u·I, m01 = Σ v·I over the patch: cv2.moments of the masked patch, re-centred."""
    img = _image((120, 160), seed=1)
    r = umax.shape[0] - 1
    x, y = _points(img.shape, 300, r, seed=2)
    m01, m10 = centroid_moments(img, x, y, umax)
    mask = _disc_mask(umax)
    for i in range(x.size):
        patch = img[y[i] - r : y[i] + r + 1, x[i] - r : x[i] + r + 1].astype(np.float64) * mask
        mo = cv2.moments(patch)  # m10 = Σ col·I, m01 = Σ row·I, m00 = Σ I (exact: integers)
        assert m10[i] == round(mo["m10"] - r * mo["m00"])
        assert m01[i] == round(mo["m01"] - r * mo["m00"])


def test_centroid_moments_of_a_linear_ramp_are_analytic() -> None:
    """I = 2x + y + 5: over a symmetric patch, m10 = 2·Σu² and m01 = 1·Σv² (cross terms 0)."""
    yy, xx = np.mgrid[0:40, 0:40]
    img = np.ascontiguousarray((2 * xx + yy + 5).astype(np.uint8))  # a=2, b=1, c=5; max 122
    umax = circular_patch_umax()
    mask = _disc_mask(umax)
    u = np.arange(-15, 16)
    sum_u2 = int((mask * (u[None, :] ** 2)).sum())
    sum_v2 = int((mask * (u[:, None] ** 2)).sum())
    assert sum_u2 == sum_v2  # the patch is symmetric under transposition
    pts = np.array([15, 20, 24], dtype=np.int64)
    m01, m10 = centroid_moments(img, pts, pts[::-1].copy(), umax)
    assert m10.tolist() == [2 * sum_u2] * 3
    assert m01.tolist() == [1 * sum_v2] * 3


# --- steered BRIEF --------------------------------------------------------------------------


def _numpy_rbrief(
    blurred: np.ndarray, x: np.ndarray, y: np.ndarray, cos_a: np.ndarray, sin_a: np.ndarray
) -> np.ndarray:
    """The definition in numpy: rotate the pattern in float32, round half to even, compare
    I(p1) < I(p2), pack bit k into byte k // 8 at position k % 8 (little-endian bit order)."""
    p = BRIEF_PATTERN_F32
    a, b = cos_a[:, None], sin_a[:, None]
    x1 = np.rint(p[None, :, 0] * a - p[None, :, 1] * b).astype(np.int64)
    y1 = np.rint(p[None, :, 0] * b + p[None, :, 1] * a).astype(np.int64)
    x2 = np.rint(p[None, :, 2] * a - p[None, :, 3] * b).astype(np.int64)
    y2 = np.rint(p[None, :, 2] * b + p[None, :, 3] * a).astype(np.int64)
    v1 = blurred[y[:, None] + y1, x[:, None] + x1]
    v2 = blurred[y[:, None] + y2, x[:, None] + x2]
    return np.packbits(v1 < v2, axis=1, bitorder="little")


def test_unrotated_bits_read_the_pattern_offsets() -> None:
    """Angle 0 (cos 1, sin 0): bit k is I(x+x1, y+y1) < I(x+x2, y+y2) with integer offsets."""
    img = _image((100, 120), seed=3)
    x, y = _points(img.shape, 200, 16, seed=4)
    ones, zeros = np.ones(x.size, np.float32), np.zeros(x.size, np.float32)
    got = rbrief_bits(img, x, y, ones, zeros, BRIEF_PATTERN_F32)
    p = BRIEF_PATTERN.astype(np.int64)
    for i in range(0, x.size, 20):
        for k in range(256):
            bit = img[y[i] + p[k, 1], x[i] + p[k, 0]] < img[y[i] + p[k, 3], x[i] + p[k, 2]]
            assert bool((got[i, k // 8] >> (k % 8)) & 1) == bool(bit), (i, k)


def test_quarter_turn_bits_read_the_rotated_offsets() -> None:
    """Angle 90° (cos 0, sin 1): (x, y) offsets become (-y, x) exactly (no rounding)."""
    img = _image((100, 120), seed=5)
    x, y = _points(img.shape, 100, 16, seed=6)
    zeros, ones = np.zeros(x.size, np.float32), np.ones(x.size, np.float32)
    got = rbrief_bits(img, x, y, zeros, ones, BRIEF_PATTERN_F32)
    p = BRIEF_PATTERN.astype(np.int64)
    v1 = img[y[:, None] + p[None, :, 0], x[:, None] - p[None, :, 1]]
    v2 = img[y[:, None] + p[None, :, 2], x[:, None] - p[None, :, 3]]
    np.testing.assert_array_equal(got, np.packbits(v1 < v2, axis=1, bitorder="little"))


def test_rotated_bits_equal_the_numpy_definition() -> None:
    """Random angles (and multiples of 45°, where rotated offsets land on .5 ties)."""
    img = _image((140, 180), seed=7)
    x, y = _points(img.shape, 2000, EDGE_THRESHOLD, seed=8)  # rotated offsets reach 18.4 px
    rng = np.random.default_rng(9)
    deg = rng.uniform(0, 360, x.size)
    deg[:400] = rng.integers(0, 8, 400) * 45.0
    rad = np.radians(deg)
    cos_a, sin_a = np.cos(rad).astype(np.float32), np.sin(rad).astype(np.float32)
    got = rbrief_bits(img, x, y, cos_a, sin_a, BRIEF_PATTERN_F32)
    np.testing.assert_array_equal(got, _numpy_rbrief(img, x, y, cos_a, sin_a))


def test_bits_on_opencvs_blur_equal_cv2_orb_compute() -> None:
    """The kernel on the image blurred as ORB.compute evaluates it (7×7, σ 2, reflect-101, in
    float then rounded: OpenCV 5's uint8 blur differs in ~1 % of bits) with OpenCV's float32
    angle gives OpenCV's own descriptors."""
    img = _image((160, 200), seed=10)
    x, y = _points(img.shape, 500, EDGE_THRESHOLD, seed=11)
    angle = np.random.default_rng(12).uniform(0, 360, x.size).astype(np.float32)
    kps = [
        cv2.KeyPoint(float(a), float(b), 31, float(t), 1.0, 0)
        for a, b, t in zip(x, y, angle, strict=True)
    ]
    orb = cv2.ORB_create(nfeatures=10, nlevels=1, edgeThreshold=EDGE_THRESHOLD, patchSize=31)
    out, ref = orb.compute(img, kps)
    assert len(out) == x.size
    blurred = cv2.GaussianBlur(
        img.astype(np.float32), (7, 7), 2, 2, borderType=cv2.BORDER_REFLECT_101
    )
    blurred = np.rint(blurred).astype(np.uint8)
    rad = (angle * np.float32(math.pi / 180.0)).astype(np.float64)  # as orb.cpp computes it
    got = rbrief_bits(
        np.ascontiguousarray(blurred), x, y,
        np.cos(rad).astype(np.float32), np.sin(rad).astype(np.float32), BRIEF_PATTERN_F32,
    )
    np.testing.assert_array_equal(got, ref)
