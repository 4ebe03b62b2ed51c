"""SE(3) from matched 3-D points: the Horn/Umeyama fit against an independent closed-form
Umeyama (numpy SVD of the cross-covariance, Umeyama 1991 eq. 39-41), and RANSAC against the
known transform, inlier set and residuals, in the metric and the two-way reprojection mode.

(``test_loop_verify.py`` checks an exact fit and a 40 %-outlier recovery through
``loop_verify``'s re-exports; here: noisy and reflected fits, the refit-on-inliers result, the
rmse, the ``min_inliers`` boundary, degenerate inputs, argument errors and the reprojection
test's definition and accuracy.)"""

from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from vslam.camera import StereoCamera
from vslam.slam.places.se3_ransac import LoopVerifyError, estimate_se3_ransac, umeyama_se3

CAM = StereoCamera(450.0, 450.0, 376.0, 240.0, 0.32, 752, 480)


def ref_umeyama(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """Umeyama (1991) without scale, written independently: Σ = (1/n) Σ (a−μa)(b−μb)ᵀ,
    Σ = U D Vᵀ, S = diag(1, 1, det U det V), R = U S Vᵀ, t = μa − R μb."""
    ma, mb = a.mean(0), b.mean(0)
    sigma = (a - ma).T @ (b - mb) / len(a)
    U, _, Vt = np.linalg.svd(sigma)
    S = np.diag([1.0, 1.0, np.sign(np.linalg.det(U) * np.linalg.det(Vt))])
    T = np.eye(4)
    T[:3, :3] = U @ S @ Vt
    T[:3, 3] = ma - T[:3, :3] @ mb
    return T


def rigid(deg: tuple[float, float, float], t: tuple[float, float, float]) -> NDArray[np.float64]:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", deg, degrees=True).as_matrix()
    T[:3, 3] = t
    return T


def apply(T: NDArray[np.float64], p: NDArray[np.float64]) -> NDArray[np.float64]:
    return p @ T[:3, :3].T + T[:3, 3]


def rot_err_deg(A: NDArray[np.float64], B: NDArray[np.float64]) -> float:
    return float(np.degrees(Rotation.from_matrix(A[:3, :3].T @ B[:3, :3]).magnitude()))


def test_umeyama_on_noisy_points_equals_the_closed_form() -> None:
    """With 2 cm noise the least-squares fit is not the truth; it must equal the independent
    closed form to 1e-10 and be no worse than the truth in summed squared error."""
    rng = np.random.default_rng(0)
    T = rigid((10.0, -25.0, 40.0), (1.0, -0.5, 2.0))
    b = rng.normal(size=(40, 3)) * 3.0
    a = apply(T, b) + rng.normal(0.0, 0.02, (40, 3))
    got = umeyama_se3(a, b)
    np.testing.assert_allclose(got, ref_umeyama(a, b), atol=1e-10)
    assert np.linalg.det(got[:3, :3]) == pytest.approx(1.0)
    sse = ((a - apply(got, b)) ** 2).sum()
    assert sse <= ((a - apply(T, b)) ** 2).sum()
    assert 0 < rot_err_deg(got, T) < 0.5


def test_umeyama_of_a_mirror_image_returns_a_rotation_not_a_reflection() -> None:
    """a = mirror(b): the unconstrained SVD solution is a reflection (det −1); the fit must be
    the best proper rotation, the closed form with Umeyama's sign correction."""
    rng = np.random.default_rng(1)
    b = rng.normal(size=(30, 3)) * np.array([3.0, 2.0, 1.0])
    a = b * np.array([1.0, 1.0, -1.0]) + np.array([0.5, 0.0, 1.0])
    got = umeyama_se3(a, b)
    assert np.linalg.det(got[:3, :3]) == pytest.approx(1.0)
    np.testing.assert_allclose(got, ref_umeyama(a, b), atol=1e-10)
    U, _, Vt = np.linalg.svd((a - a.mean(0)).T @ (b - b.mean(0)))
    assert np.linalg.det(U @ Vt) < 0  # the case really needed the correction


def test_umeyama_rejects_bad_shapes() -> None:
    """Mismatched shapes, non-(N,3) arrays and fewer than three points are a LoopVerifyError."""
    z = np.zeros((5, 3))
    for a, b in ((z, np.zeros((4, 3))), (np.zeros((5, 2)), np.zeros((5, 2))),
                 (np.zeros((2, 3)), np.zeros((2, 3)))):
        with pytest.raises(LoopVerifyError, match="umeyama_se3"):
            umeyama_se3(a, b)


def _metric_scene(seed: int, n: int = 120, frac_bad: float = 0.3) -> tuple[NDArray, ...]:
    """Points under a known T with 5 mm noise; a fraction moved by 0.5–3 m (outliers)."""
    rng = np.random.default_rng(seed)
    T = rigid((5.0, 30.0, -8.0), (2.0, 0.3, -1.0))
    b = np.column_stack([rng.uniform(-8, 8, n), rng.uniform(-3, 3, n), rng.uniform(4, 16, n)])
    a = apply(T, b) + rng.normal(0.0, 0.005, (n, 3))
    bad = rng.random(n) < frac_bad
    d = rng.normal(size=(int(bad.sum()), 3))
    a[bad] += d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(0.5, 3.0, (len(d), 1))
    return T, a, b, bad


def test_ransac_result_is_the_least_squares_fit_of_exactly_the_true_inliers() -> None:
    """The returned transform is the closed-form fit of the true inliers (its final refit),
    the inlier mask is exactly the true one, n_inliers its count and rmse the root mean
    squared 3-D residual over it, computed here by hand."""
    T, a, b, bad = _metric_scene(2)
    res = estimate_se3_ransac(a, b, iterations=300, inlier_threshold_m=0.05, seed=4)
    assert res.success
    np.testing.assert_array_equal(res.inliers, ~bad)
    assert res.n_inliers == int((~bad).sum())
    np.testing.assert_allclose(res.T_ab, ref_umeyama(a[~bad], b[~bad]), atol=1e-9)
    np.testing.assert_allclose(res.T_ab[:3, 3], T[:3, 3], atol=0.01)
    assert rot_err_deg(res.T_ab, T) < 0.05
    r = a[~bad] - apply(res.T_ab, b[~bad])
    assert res.rmse == pytest.approx(np.sqrt((r**2).sum(1).mean()), rel=1e-12)


def test_success_is_n_inliers_at_least_min_inliers() -> None:
    """20 true inliers among 40 points: success with min_inliers = 20, not with 21."""
    rng = np.random.default_rng(3)
    _, a, b, _ = _metric_scene(3, n=40, frac_bad=0.0)
    bad = np.zeros(40, bool)
    bad[rng.choice(40, 20, replace=False)] = True
    a[bad] += np.array([0.0, 0.0, 2.0]) + rng.normal(0.0, 0.5, (20, 3))
    ok = estimate_se3_ransac(a, b, inlier_threshold_m=0.05, min_inliers=20, seed=0)
    short = estimate_se3_ransac(a, b, inlier_threshold_m=0.05, min_inliers=21, seed=0)
    assert ok.n_inliers == short.n_inliers == 20
    np.testing.assert_array_equal(ok.inliers, ~bad)
    assert ok.success and not short.success


def test_too_few_or_collinear_points_fail_with_identity() -> None:
    """Under three points, or all of b on a line (every 3-point sample degenerate): no
    hypothesis, so identity, no inliers, rmse nan, not a success."""
    line = np.outer(np.arange(10.0), [1.0, 2.0, 0.5])
    for a, b in ((np.ones((2, 3)), np.ones((2, 3))), (line + 1.0, line)):
        res = estimate_se3_ransac(a, b, min_inliers=1)
        assert not res.success and res.n_inliers == 0
        np.testing.assert_array_equal(res.T_ab, np.eye(4))
        assert not res.inliers.any() and res.inliers.shape == (len(a),)
        assert np.isnan(res.rmse)


def test_ransac_argument_errors() -> None:
    """Unequal point arrays, and the reprojection test without all its keypoint arrays."""
    z = np.zeros((6, 3))
    with pytest.raises(LoopVerifyError, match="equal"):
        estimate_se3_ransac(z, np.zeros((5, 3)))
    with pytest.raises(LoopVerifyError, match="uv_a, uv_b"):
        estimate_se3_ransac(z, z, camera=CAM, uv_a=np.zeros((6, 2)), uv_b=np.zeros((6, 2)),
                            sigma2_a=np.ones(6))
    with pytest.raises(LoopVerifyError, match="length 6"):
        estimate_se3_ransac(z, z, camera=CAM, uv_a=np.zeros((6, 2)), uv_b=np.zeros((5, 2)),
                            sigma2_a=np.ones(6), sigma2_b=np.ones(6))


def _stereo_scene(seed: int) -> tuple[NDArray, ...]:
    """Two stereo views of 150 points 3–20 m ahead: keypoints with 0.3 px noise, 3-D points
    triangulated from them (depth error growing with z²); 25 % of a's points (with their
    keypoints) swapped among themselves (wrong matches)."""
    rng = np.random.default_rng(seed)
    n = 150
    T = rigid((0.0, 6.0, 0.0), (0.4, 0.05, -0.3))
    pb = np.column_stack([rng.uniform(-6, 6, n), rng.uniform(-2, 2, n), rng.uniform(3, 20, n)])

    def observe(p: NDArray) -> tuple[NDArray, NDArray]:
        uvr = CAM.project(p) + rng.normal(0.0, 0.3, (len(p), 3))
        return CAM.backproject(uvr[:, :2], CAM.bf / (uvr[:, 0] - uvr[:, 2])), uvr[:, :2]

    a, uv_a = observe(apply(T, pb))
    b, uv_b = observe(pb)
    bad = rng.random(n) < 0.25
    swap = rng.permutation(np.flatnonzero(bad))
    a[bad], uv_a[bad] = a[swap], uv_a[swap]
    return T, a, b, uv_a, uv_b, bad


def test_reprojection_mode_inliers_follow_the_two_way_test_and_beat_a_3d_fit() -> None:
    """Inliers are exactly the points whose b point mapped into a and a point mapped into b
    both reproject within chi2·σ² px² of their keypoints (ORB-SLAM's Sim3Solver test,
    recomputed here at the returned pose); the wrong matches are (nearly) all out; the
    image-space refinement is several times closer to the truth than the closed-form 3-D fit
    of the true inliers, whose far points carry metres of stereo depth error."""
    T, a, b, uv_a, uv_b, bad = _stereo_scene(0)
    s2 = np.full(len(a), 1.44)
    chi2 = 9.21
    res = estimate_se3_ransac(a, b, camera=CAM, uv_a=uv_a, uv_b=uv_b, sigma2_a=s2,
                              sigma2_b=s2, chi2=chi2, seed=1)
    assert res.success
    R, t = res.T_ab[:3, :3], res.T_ab[:3, 3]
    ok = np.ones(len(a), bool)
    for p, uv in ((b @ R.T + t, uv_a), ((a - t) @ R, uv_b)):
        proj = CAM.project(p)[:, :2]
        ok &= (p[:, 2] > 1e-6) & (((proj - uv) ** 2).sum(1) < chi2 * s2)
    np.testing.assert_array_equal(res.inliers, ok)
    assert res.inliers[bad].sum() <= 2 and res.inliers[~bad].mean() > 0.95
    err = np.linalg.norm(t - T[:3, 3])
    assert err < 0.02 and rot_err_deg(res.T_ab, T) < 0.1
    fit3d = ref_umeyama(a[~bad], b[~bad])
    assert np.linalg.norm(fit3d[:3, 3] - T[:3, 3]) > 3 * err
