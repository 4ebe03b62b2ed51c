"""ORB-SLAM-style stereo matching of rectified left/right ORB features, and the close/far cutoff.

Behaviour of ORB-SLAM's ``ComputeStereoMatches`` (implemented from its description, not its
GPLv3 code): every right keypoint is a candidate for the image rows within ±2·s^octave px of
its own row; a left keypoint looks at the candidates of its (integer) row whose octave is within
±1 of its own and whose column gives a disparity in [0, bf/minZ] with minZ = baseline (so
disparities up to fx); the smallest Hamming distance wins (first right index among equals) if it
is below (TH_HIGH + TH_LOW)/2 = 75. The match is refined by an 11×11 SAD window (each window
minus its centre pixel) on the left keypoint's pyramid level over ±5 px, then a parabola through
the best SAD and its neighbours (rejected if the minimum is at the search edge or the vertex
moves > 1 px). Finally matches whose SAD exceeds 2.1 × the median SAD are dropped (ORB-SLAM:
1.5·1.4·median). Depth = bf / disparity.

Everything is vectorised: candidate pairs come from a row-bucket table of the right keypoints,
Hamming distances from XOR + popcount on 4×uint64 words, the SAD search from one gather per
pyramid level over all matches of that level.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from vslam.camera import StereoCamera
from vslam.errors import SettingsError
from vslam.slam.frontend.descriptors import hamming_pairs
from vslam.slam.frontend.features import Features, build_pyramid, flat_pyramid

__all__ = [
    "TH_HIGH",
    "TH_LOW",
    "StereoMatches",
    "StereoParams",
    "close_mask",
    "hamming_distance",
    "match_stereo",
    "th_depth_metres",
]

TH_HIGH = 100
"""ORB-SLAM's loose Hamming threshold (initial best distance)."""
TH_LOW = 50
"""ORB-SLAM's strict Hamming threshold; stereo uses the mean of the two."""


@dataclass(frozen=True)
class StereoParams:
    """Stereo matching thresholds; the defaults are ORB-SLAM's."""

    max_hamming: int = (TH_HIGH + TH_LOW) // 2
    band_factor: float = 2.0
    sad_half_window: int = 5
    sad_search: int = 5
    sad_median_factor: float = 2.1

    def __post_init__(self) -> None:
        if not 0 < self.max_hamming <= 256:
            raise SettingsError(f"stereo max_hamming must be in (0, 256], got {self.max_hamming}")
        if not self.band_factor > 0:
            raise SettingsError(f"stereo band_factor must be > 0, got {self.band_factor}")
        if self.sad_half_window < 1 or self.sad_search < 2:
            raise SettingsError(
                f"stereo SAD window/search must be >= 1/2 px, got "
                f"{self.sad_half_window}/{self.sad_search}"
            )
        if not self.sad_median_factor > 0:
            raise SettingsError(
                f"stereo sad_median_factor must be > 0, got {self.sad_median_factor}"
            )


@dataclass(frozen=True)
class StereoMatches:
    """Per left keypoint: right-image column and depth (both −1 where unmatched).

    ``right_index`` is the matched right keypoint (−1 where none), ``hamming`` its descriptor
    distance and ``sad`` the best SAD of the refinement (−1 where none).
    """

    u_right: NDArray[np.float32]
    depth: NDArray[np.float32]
    right_index: NDArray[np.int64]
    hamming: NDArray[np.int32]
    sad: NDArray[np.int32]

    @property
    def matched(self) -> NDArray[np.bool_]:
        """Mask of left keypoints with a stereo depth."""
        return self.depth > 0

    @property
    def n_matched(self) -> int:
        """Number of left keypoints with a stereo depth."""
        return int(np.count_nonzero(self.depth > 0))


def th_depth_metres(th_depth: float, baseline: float) -> float:
    """ORB-SLAM's close/far cutoff in metres: ``Stereo.ThDepth`` (in baselines) × baseline."""
    if not (np.isfinite(th_depth) and th_depth > 0):
        raise SettingsError(f"Stereo.ThDepth must be a positive number, got {th_depth!r}")
    if not (np.isfinite(baseline) and baseline > 0):
        raise SettingsError(f"stereo baseline must be > 0 m, got {baseline!r}")
    return float(th_depth) * float(baseline)


def close_mask(depth: NDArray[np.floating], th_depth_m: float) -> NDArray[np.bool_]:
    """Close points: a valid stereo depth below the cutoff (trusted from one stereo pair)."""
    d = np.asarray(depth)
    return (d > 0) & (d < th_depth_m)


def hamming_distance(a: NDArray[np.uint8], b: NDArray[np.uint8]) -> NDArray[np.int32]:
    """Row-wise Hamming distance of two (N, 32) uint8 descriptor arrays."""
    return hamming_pairs(a, b)


def _as_pyramid(
    image: NDArray[np.uint8] | Sequence[NDArray[np.uint8]] | None,
    feats: Features,
    scale_factors: NDArray[np.floating],
    name: str,
) -> Sequence[NDArray[np.uint8]]:
    n_levels = len(scale_factors)
    if image is None:
        if len(feats.pyramid) < n_levels:
            raise SettingsError(
                f"{name}: no image given and the features carry {len(feats.pyramid)} pyramid "
                f"levels, need {n_levels}"
            )
        return feats.pyramid
    if isinstance(image, np.ndarray) and image.ndim == 2:
        if image.dtype != np.uint8:
            raise SettingsError(f"{name} image must be uint8, got {image.dtype}")
        if (
            len(feats.pyramid) >= n_levels
            and feats.pyramid[0].shape == image.shape
            and np.array_equal(feats.pyramid[0], image)
        ):
            return feats.pyramid  # the extractor's own levels of this very image
        ratio = float(scale_factors[1] / scale_factors[0]) if n_levels > 1 else 1.2
        return build_pyramid(image, ratio, n_levels)
    levels = list(image)
    if len(levels) < n_levels:
        raise SettingsError(f"{name} pyramid has {len(levels)} levels, need {n_levels}")
    return levels


def _no_matches(n: int) -> StereoMatches:
    return StereoMatches(
        u_right=np.full(n, -1.0, dtype=np.float32),
        depth=np.full(n, -1.0, dtype=np.float32),
        right_index=np.full(n, -1, dtype=np.int64),
        hamming=np.full(n, -1, dtype=np.int32),
        sad=np.full(n, -1, dtype=np.int32),
    )


def _band_slices(
    left: Features,
    right: Features,
    n_rows: int,
    scale_factors: NDArray[np.float64],
    band_factor: float,
    min_d: float,
    max_d: float,
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """The right keypoints passing ORB-SLAM's row band, octave (±1) and disparity tests for
    each left keypoint ``i`` and octave offset ``o``: ``entry_right[first[3i+o]:last[3i+o]]``.

    Each right keypoint is entered in every row of its band ±band_factor·s^octave; the entries
    are sorted by (octave, row, u) so that, for a left keypoint, the right keypoints of one
    octave on its row with u in [uL − max_d, uL − min_d] are one contiguous slice found by
    binary search. Pairs come out grouped by left index (ascending).
    """
    n_r = right.xy.shape[0]
    n_lev = int(scale_factors.shape[0])
    y_r = right.xy[:, 1].astype(np.float64)
    oct_r = right.octave.astype(np.int64)
    r = band_factor * scale_factors[oct_r]
    lo = np.clip(np.floor(y_r - r), 0, n_rows - 1).astype(np.int64)
    hi = np.clip(np.ceil(y_r + r), 0, n_rows - 1).astype(np.int64)
    span = hi - lo + 1
    entry_right = np.repeat(np.arange(n_r, dtype=np.int64), span)
    starts = np.cumsum(span) - span
    entry_row = lo[entry_right] + (np.arange(entry_right.shape[0]) - starts[entry_right])
    u_r = right.xy[:, 0].astype(np.float64)
    u_span = float(max(np.max(u_r), np.max(left.xy[:, 0]))) + max_d + 2.0
    bucket = (oct_r[entry_right] * n_rows + entry_row).astype(np.float64)
    key = bucket * u_span + (u_r[entry_right] + max_d + 1.0)
    order = np.argsort(key, kind="stable")
    key = key[order]
    entry_right = entry_right[order]
    # left side: for each left keypoint and each octave o-1..o+1 a [first, last) slice
    oct_l = left.octave.astype(np.int64)
    row_l = np.clip(left.xy[:, 1].astype(np.int64), 0, n_rows - 1)
    u_l = left.xy[:, 0].astype(np.float64)
    q_oct = oct_l[:, None] + np.array([-1, 0, 1])[None, :]
    valid = (q_oct >= 0) & (q_oct < n_lev)
    q_bucket = (q_oct * n_rows + row_l[:, None]).astype(np.float64) * u_span
    q_lo = q_bucket + (u_l[:, None] - max_d + max_d + 1.0)
    q_hi = q_bucket + (u_l[:, None] - min_d + max_d + 1.0)
    first = np.searchsorted(key, q_lo.ravel(), side="left")
    last = np.searchsorted(key, q_hi.ravel(), side="right")
    return first, np.where(valid.ravel(), last, first), entry_right


def _band_candidates(
    left: Features,
    right: Features,
    n_rows: int,
    scale_factors: NDArray[np.float64],
    band_factor: float,
    min_d: float,
    max_d: float,
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """All (left, right) pairs passing ORB-SLAM's row band, octave (±1) and disparity tests,
    grouped by left index (ascending): the pairs :func:`_band_slices` delimits, listed."""
    first, last, entry_right = _band_slices(
        left, right, n_rows, scale_factors, band_factor, min_d, max_d
    )
    cnt = last - first
    pair_slot = np.repeat(np.arange(cnt.shape[0], dtype=np.int64), cnt)
    pstart = np.cumsum(cnt) - cnt
    pos = first[pair_slot] + (np.arange(pair_slot.shape[0]) - pstart[pair_slot])
    return pair_slot // 3, entry_right[pos]


def _best_in_slices(
    left: Features,
    right: Features,
    first: NDArray[np.int64],
    last: NDArray[np.int64],
    entry_right: NDArray[np.int64],
    max_hamming: int,
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """(left index, distance, right index) of each left keypoint's best candidate below the
    threshold among the pairs of :func:`_band_slices` (smallest Hamming distance, the smallest
    right index among equals), without listing the pairs: one compiled loop
    (:func:`.track_kernels.stereo_best_hamming`, GIL released)."""
    from vslam.slam.frontend import track_kernels  # numba loads on first use

    dist, best = track_kernels.stereo_best_hamming(
        np.ascontiguousarray(first, dtype=np.int64),
        np.ascontiguousarray(last, dtype=np.int64),
        np.ascontiguousarray(entry_right, dtype=np.int64),
        np.ascontiguousarray(left.descriptors, dtype=np.uint8).view(np.uint64),
        np.ascontiguousarray(right.descriptors, dtype=np.uint8).view(np.uint64),
    )
    good = (best >= 0) & (dist < min(max_hamming, TH_HIGH))
    idx = np.flatnonzero(good)
    return idx.astype(np.int64), dist[good], best[good]


def _sad_curves(
    pyr_l: Sequence[NDArray[np.uint8]],
    pyr_r: Sequence[NDArray[np.uint8]],
    lev: NDArray[np.int64],
    su_l: NDArray[np.int64],
    sv_l: NDArray[np.int64],
    su_r0: NDArray[np.int64],
    w: int,
    big_l: int,
) -> NDArray[np.int64]:
    """SAD of the (2w+1)² windows (each minus its centre pixel) at every shift −L..L: (k, 2L+1).

    The pyramids as flat buffers; one compiled loop over the matches
    (:func:`.track_kernels.sad_curves`, GIL released): the numpy form's gathers and
    (k, 2w+1, 2w+1) temporaries per shift cost ~half of the whole stereo match.
    """
    from vslam.slam.frontend import track_kernels  # numba loads on first use

    flat_l, start_l, _, cols_l = flat_pyramid(pyr_l)
    flat_r, start_r, _, cols_r = flat_pyramid(pyr_r)
    c_l = np.ascontiguousarray(cols_l[lev])
    c_r = np.ascontiguousarray(cols_r[lev])
    at_l = np.ascontiguousarray(start_l[lev] + sv_l * c_l + su_l, dtype=np.int64)
    at_r = np.ascontiguousarray(start_r[lev] + sv_l * c_r + su_r0, dtype=np.int64)
    return track_kernels.sad_curves(
        np.ascontiguousarray(flat_l), np.ascontiguousarray(flat_r), at_l, at_r, c_l, c_r,
        int(w), int(big_l),
    )


def _parabola_fit(
    sad: NDArray[np.int64], big_l: int
) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.bool_]]:
    """Best shift, sub-pixel offset of the parabola through it and its neighbours, and whether
    the fit is accepted (minimum not at the search edge, vertex within 1 px)."""
    n_shift = sad.shape[1]
    inc = np.argmin(sad, axis=1)
    rk = np.arange(sad.shape[0])
    inc_c = np.clip(inc, 1, n_shift - 2)
    d1 = sad[rk, inc_c - 1].astype(np.float64)
    d2 = sad[rk, inc_c].astype(np.float64)
    d3 = sad[rk, inc_c + 1].astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        delta = (d1 - d3) / (2.0 * (d1 + d3 - 2.0 * d2))
    fit_ok = (inc > 0) & (inc < n_shift - 1) & np.isfinite(delta) & (np.abs(delta) <= 1.0)
    return inc, delta, fit_ok


def _refine_sad(
    left: Features,
    right: Features,
    pyr_l: Sequence[NDArray[np.uint8]],
    pyr_r: Sequence[NDArray[np.uint8]],
    cand_left: NDArray[np.int64],
    best_right: NDArray[np.int64],
    sf: NDArray[np.float64],
    p: StereoParams,
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Sub-pixel right column and best SAD of every candidate (NaN / −1 where refused).

    The SAD search runs on the left keypoint's level; windows that leave the image are refused.
    """
    w = p.sad_half_window
    big_l = p.sad_search
    lev = left.octave.astype(np.int64)[cand_left]
    inv = 1.0 / sf[lev]
    su_l = np.rint(left.xy[cand_left, 0].astype(np.float64) * inv).astype(np.int64)
    sv_l = np.rint(left.xy[cand_left, 1].astype(np.float64) * inv).astype(np.int64)
    su_r0 = np.rint(right.xy[best_right, 0].astype(np.float64) * inv).astype(np.int64)
    rows_l = np.array([lv.shape[0] for lv in pyr_l], dtype=np.int64)[lev]
    c_l = np.array([lv.shape[1] for lv in pyr_l], dtype=np.int64)[lev]
    c_r = np.array([lv.shape[1] for lv in pyr_r], dtype=np.int64)[lev]
    inside = (
        (su_r0 - big_l - w >= 0)
        & (su_r0 + big_l + w + 1 < c_r)
        & (sv_l - w >= 0)
        & (sv_l + w < rows_l)
        & (su_l - w >= 0)
        & (su_l + w < c_l)
    )
    u_best = np.full(cand_left.shape[0], np.nan)
    sad_best = np.full(cand_left.shape[0], -1, dtype=np.int64)
    idx = np.flatnonzero(inside)
    if idx.shape[0] == 0:
        return u_best, sad_best
    lev, su_r0 = lev[idx], su_r0[idx]
    sad = _sad_curves(pyr_l, pyr_r, lev, su_l[idx], sv_l[idx], su_r0, w, big_l)
    inc, delta, fit_ok = _parabola_fit(sad, big_l)
    u_sub = sf[lev] * (su_r0 + (inc - big_l) + delta)
    u_best[idx[fit_ok]] = u_sub[fit_ok]
    sad_best[idx[fit_ok]] = sad[np.arange(idx.shape[0]), inc][fit_ok]
    return u_best, sad_best


def match_stereo(
    left: Features,
    right: Features,
    left_img: NDArray[np.uint8] | Sequence[NDArray[np.uint8]] | None,
    right_img: NDArray[np.uint8] | Sequence[NDArray[np.uint8]] | None,
    camera: StereoCamera,
    scale_factors: NDArray[np.floating],
    params: StereoParams | None = None,
) -> StereoMatches:
    """Match left features to right features along rectified rows (ORB-SLAM's stereo search).

    ``left_img``/``right_img`` give the pixels for the SAD refinement: a 2-D uint8 image (its
    pyramid is rebuilt), a sequence of level images, or None to use ``Features.pyramid``
    (cheapest: the extractor already built it). ``scale_factors`` are the extractor's.
    """
    p = params if params is not None else StereoParams()
    sf = np.asarray(scale_factors, dtype=np.float64)
    n_l = len(left)
    if n_l == 0 or len(right) == 0:
        return _no_matches(n_l)
    pyr_l = _as_pyramid(left_img, left, sf, "left")
    pyr_r = _as_pyramid(right_img, right, sf, "right")
    if pyr_l[0].shape != pyr_r[0].shape:
        raise SettingsError(
            f"left and right images differ in size: {pyr_l[0].shape} vs {pyr_r[0].shape}"
        )
    n_lev = int(sf.shape[0])
    bf = float(camera.bf)
    max_d = bf / float(camera.baseline)  # minZ = baseline: disparities up to fx
    min_d = 0.0
    # 1. candidates in the row band, octave within ±1, disparity in [min_d, max_d]; 2. the
    # best Hamming distance per left keypoint (one compiled scan over those slices)
    slices = _band_slices(left, right, int(pyr_l[0].shape[0]), sf, p.band_factor, min_d, max_d)
    cand_left, best_dist, best_right = _best_in_slices(left, right, *slices, p.max_hamming)
    if cand_left.shape[0] == 0:
        return _no_matches(n_l)
    # 3. SAD refinement on the left keypoint's level
    u_best, sad_best = _refine_sad(
        left, right, pyr_l[:n_lev], pyr_r[:n_lev], cand_left, best_right, sf, p
    )
    # 4. disparity range, depth, median-SAD outlier rejection
    u_left_c = left.xy[cand_left, 0].astype(np.float64)
    disp = u_left_c - u_best
    acc = np.isfinite(disp) & (disp >= min_d) & (disp < max_d)
    tiny = acc & (disp <= 0)
    disp = np.where(tiny, 0.01, disp)
    u_best = np.where(tiny, u_left_c - 0.01, u_best)
    if np.any(acc):
        sads = np.sort(sad_best[acc])
        acc &= sad_best <= p.sad_median_factor * float(sads[sads.shape[0] // 2])
    out = _no_matches(n_l)
    sel = cand_left[acc]
    out.u_right[sel] = u_best[acc].astype(np.float32)
    out.depth[sel] = (bf / disp[acc]).astype(np.float32)
    out.right_index[sel] = best_right[acc]
    out.hamming[sel] = best_dist[acc].astype(np.int32)
    out.sad[sel] = sad_best[acc].astype(np.int32)
    return out
