"""The bundle-adjustment solver (local_ba.bundle_adjust on a BAProblem): error decreases, a
perturbed keyframe returns to truth, outliers go, bad problems are refused."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
from gtsam.symbol_shorthand import L, X
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from vslam.camera import StereoCamera
from vslam.slam.backend.ba_problem import (
    BAProblem,
    BAResult,
    BundleAdjustmentError,
    LocalBAParams,
)
from vslam.slam.backend.local_ba import _keys, bundle_adjust, invert_poses

CAM = StereoCamera(fx=450.0, fy=450.0, cx=376.0, cy=240.0, baseline=0.32, width=752, height=480)
SIGMA2 = 1.2 ** (2 * np.arange(8))  # ORB-SLAM level sigma^2 for scaleFactor 1.2


@dataclass(frozen=True)
class Scene:
    """A synthetic BA problem with known truth."""

    T_wc: NDArray[np.float64]
    points: NDArray[np.float64]
    kf: NDArray[np.int64]
    pt: NDArray[np.int64]
    uvr: NDArray[np.float64]
    octave: NDArray[np.int64]


def make_scene(
    seed: int = 0, n_kf: int = 6, n_pts: int = 400, noise_px: float = 0.5, mono_frac: float = 0.2
) -> Scene:
    """Cameras along a slightly curved path looking +z at random points, noisy observations."""
    rng = np.random.default_rng(seed)
    T_wc = np.tile(np.eye(4), (n_kf, 1, 1))
    T_wc[:, 0, 3] = np.arange(n_kf) * 0.4
    T_wc[:, 2, 3] = 0.1 * np.arange(n_kf) ** 1.5
    T_wc[:, :3, :3] = Rotation.from_euler(
        "y", np.linspace(-5, 5, n_kf)[:, None], degrees=True
    ).as_matrix()
    pts = np.column_stack(
        [rng.uniform(-5, 7, n_pts), rng.uniform(-3, 3, n_pts), rng.uniform(4, 14, n_pts)]
    )
    T_cw = invert_poses(T_wc)
    kf = np.repeat(np.arange(n_kf), n_pts)
    pt = np.tile(np.arange(n_pts), n_kf)
    pc = np.einsum("mij,mj->mi", T_cw[kf, :3, :3], pts[pt]) + T_cw[kf, :3, 3]
    uvr = CAM.project(pc)
    vis = (
        (pc[:, 2] > 0.5)
        & (uvr[:, 0] > 0)
        & (uvr[:, 0] < CAM.width)
        & (uvr[:, 1] > 0)
        & (uvr[:, 1] < CAM.height)
        & (uvr[:, 2] > 0)
    )
    kf, pt, uvr = kf[vis], pt[vis], uvr[vis]
    octave = rng.integers(0, 3, len(kf))
    uvr = uvr + rng.normal(0.0, noise_px, uvr.shape) * np.sqrt(SIGMA2[octave])[:, None]
    mono = rng.random(len(kf)) < mono_frac
    uvr[mono, 2] = -1.0
    return Scene(T_wc, pts, kf, pt, uvr, octave)


def perturb(T_wc: NDArray[np.float64], i: int, dt: float, deg: float) -> NDArray[np.float64]:
    """Move keyframe i by dt metres along a fixed direction and rotate it by deg degrees."""
    out = T_wc.copy()
    d = np.array([1.0, -0.6, 0.5])
    out[i, :3, 3] += dt * d / np.linalg.norm(d)
    axis = np.array([0.3, 1.0, -0.2])
    out[i, :3, :3] = (
        Rotation.from_rotvec(np.radians(deg) * axis / np.linalg.norm(axis)).as_matrix()
        @ out[i, :3, :3]
    )
    return out


def problem(
    scene: Scene,
    T_wc0: NDArray[np.float64],
    pts0: NDArray[np.float64],
    fixed: NDArray[np.bool_],
    uvr: NDArray[np.float64] | None = None,
    params: LocalBAParams | None = None,
) -> BAProblem:
    """The scene as a bundle-adjustment problem from initial poses/points."""
    return BAProblem(
        kf_poses_cw=invert_poses(T_wc0),
        kf_fixed=fixed,
        points_w=pts0,
        obs_kf=scene.kf,
        obs_pt=scene.pt,
        obs_uvr=scene.uvr if uvr is None else uvr,
        obs_octave=scene.octave,
        inv_level_sigma2=1.0 / SIGMA2,
        params=params or LocalBAParams(),
    )


def run(*args: Any, **kwargs: Any) -> BAResult:
    """Solve ``problem(*args, **kwargs)``."""
    return bundle_adjust(CAM, problem(*args, **kwargs))


def rot_err_deg(A: NDArray[np.float64], B: NDArray[np.float64]) -> float:
    return float(np.degrees(Rotation.from_matrix(A[:3, :3].T @ B[:3, :3]).magnitude()))


def test_symbol_keys_match_gtsam_shorthand() -> None:
    assert _keys(ord("x") << 56, np.array([0, 7, 123456])) == [X(0), X(7), X(123456)]
    assert _keys(ord("l") << 56, np.array([3, 99999])) == [L(3), L(99999)]


def test_perturbed_keyframe_returns_to_truth_and_error_drops() -> None:
    scene = make_scene(seed=1)
    rng = np.random.default_rng(11)
    T0 = perturb(scene.T_wc, 4, dt=0.05, deg=1.0)
    pts0 = scene.points + rng.normal(0.0, 0.03, scene.points.shape)
    fixed = np.array([True, True, False, False, False, False])
    before_t = np.linalg.norm(T0[4, :3, 3] - scene.T_wc[4, :3, 3])
    assert before_t == pytest.approx(0.05)
    res = run(scene, T0, pts0, fixed)
    T_wc = invert_poses(res.kf_poses_cw)
    assert res.final_error < 0.1 * res.initial_error
    assert res.final_rms_px < res.initial_rms_px
    # Noise is 0.5 px (times the octave scale): the optimum sits at about the noise level.
    assert res.final_rms_px < 1.0
    for i in range(2, 6):
        assert np.linalg.norm(T_wc[i, :3, 3] - scene.T_wc[i, :3, 3]) < 0.01
        assert rot_err_deg(T_wc[i], scene.T_wc[i]) < 0.1
    # Fixed keyframes are returned exactly as given.
    np.testing.assert_array_equal(res.kf_poses_cw[:2], invert_poses(T0)[:2])
    # Points stay at the accuracy the pixel noise allows (stereo depth noise is ~5 % at 10 m
    # with bf = 144 px, so this is a sanity bound, not the optimum).
    seen = np.unique(scene.pt)
    assert np.median(np.linalg.norm(res.points_w[seen] - scene.points[seen], axis=1)) < 0.1


def test_outliers_are_flagged() -> None:
    scene = make_scene(seed=2)
    rng = np.random.default_rng(3)
    # Corrupt 5 % of the observations of points seen by >= 3 keyframes (a point seen once
    # absorbs any measurement, as in ORB-SLAM, so it cannot reveal an outlier).
    seen_by = np.bincount(scene.pt)[scene.pt]
    bad = (rng.random(len(scene.kf)) < 0.05) & (seen_by >= 3)
    assert bad.sum() > 50
    uvr = scene.uvr.copy()
    uvr[bad, :2] += rng.choice([-1.0, 1.0], (bad.sum(), 2)) * rng.uniform(15, 40, (bad.sum(), 2))
    fixed = np.array([True, False, False, False, False, False])
    T0 = perturb(scene.T_wc, 3, dt=0.03, deg=0.5)
    res = run(scene, T0, scene.points, fixed, uvr=uvr)
    assert res.inlier_mask.shape == (len(scene.kf),)
    assert not res.inlier_mask[bad].any()
    # The 95 % chi-square test drops about 5 % of genuine observations, not many more.
    assert (~res.inlier_mask[~bad]).mean() < 0.10
    T_wc = invert_poses(res.kf_poses_cw)
    assert np.linalg.norm(T_wc[3, :3, 3] - scene.T_wc[3, :3, 3]) < 0.01


def test_should_stop_skips_the_second_pass() -> None:
    """ORB-SLAM's abort flag: polled after the first pass; True skips the optimise-again
    (ORB-SLAM2's two-pass scheme; ORB-SLAM3's default has no second pass)."""
    scene = make_scene(seed=2)
    rng = np.random.default_rng(3)
    uvr = scene.uvr.copy()
    bad = rng.random(len(scene.kf)) < 0.05
    uvr[bad, :2] += 30.0  # outliers, so the second pass has something to do
    fixed = np.array([True, False, False, False, False, False])
    T0 = perturb(scene.T_wc, 3, dt=0.03, deg=0.5)
    calls: list[int] = []
    two = problem(scene, T0, scene.points, fixed, uvr, LocalBAParams(second_pass_iterations=10))
    full = bundle_adjust(CAM, two, should_stop=lambda: calls.append(1) is not None)
    stopped = bundle_adjust(CAM, two, should_stop=lambda: True)
    first_only = bundle_adjust(CAM, problem(scene, T0, scene.points, fixed, uvr))  # one pass
    assert LocalBAParams().second_pass_iterations == 0
    assert calls == [1]  # polled once, between the passes
    assert stopped.iterations == first_only.iterations < full.iterations
    np.testing.assert_allclose(stopped.kf_poses_cw, first_only.kf_poses_cw, atol=1e-12)


def test_point_behind_camera_is_flagged() -> None:
    scene = make_scene(seed=4, n_pts=200)
    pts = scene.points.copy()
    j = int(scene.pt[0])
    pts[j] = np.array([0.0, 0.0, -5.0])  # behind every camera
    fixed = np.ones(6, dtype=bool)
    fixed[3:] = False
    res = run(scene, scene.T_wc, pts, fixed)
    obs_j = scene.pt == j
    assert obs_j.sum() >= 2
    assert not res.inlier_mask[obs_j].any()
    # Everything else still fits.
    assert res.inlier_mask[~obs_j].mean() > 0.9


def test_mono_only_observations_use_projection_factors() -> None:
    scene = make_scene(seed=5, mono_frac=1.0)
    assert (scene.uvr[:, 2] < 0).all()
    T0 = perturb(scene.T_wc, 5, dt=0.04, deg=0.8)
    fixed = np.array([True, True, False, False, False, False])
    res = run(scene, T0, scene.points, fixed)
    T_wc = invert_poses(res.kf_poses_cw)
    assert res.final_error < res.initial_error
    assert np.linalg.norm(T_wc[5, :3, 3] - scene.T_wc[5, :3, 3]) < 0.02


def test_no_fixed_keyframe_holds_the_first() -> None:
    scene = make_scene(seed=6)
    T0 = perturb(scene.T_wc, 2, dt=0.05, deg=1.0)
    res = run(scene, T0, scene.points, np.zeros(6, dtype=bool))
    np.testing.assert_array_equal(res.kf_poses_cw[0], invert_poses(T0)[0])
    assert np.linalg.norm(invert_poses(res.kf_poses_cw)[2, :3, 3] - scene.T_wc[2, :3, 3]) < 0.01


def test_under_constrained_point_is_left_unchanged() -> None:
    scene = make_scene(seed=7, n_pts=150)
    # Append a point seen once, mono: it cannot be determined and must not move.
    p_new = np.array([[0.5, 0.2, 8.0]])
    pts = np.vstack([scene.points, p_new])
    uv = CAM.project(p_new)[0]
    kf = np.append(scene.kf, 0)
    pt = np.append(scene.pt, len(pts) - 1)
    uvr = np.vstack([scene.uvr, [uv[0] + 2.0, uv[1], -1.0]])
    octave = np.append(scene.octave, 0)
    res = bundle_adjust(CAM, BAProblem(
        kf_poses_cw=invert_poses(scene.T_wc),
        kf_fixed=np.array([True] + [False] * 5),
        points_w=pts,
        obs_kf=kf,
        obs_pt=pt,
        obs_uvr=uvr,
        obs_octave=octave,
        inv_level_sigma2=1.0 / SIGMA2,
    ))
    np.testing.assert_array_equal(res.points_w[-1], p_new[0])


@pytest.mark.parametrize(
    ("field", "value", "needle"),
    [
        ("kf_poses_cw", np.zeros((2, 3, 4)), "kf_poses_cw"),
        ("obs_kf", None, "obs_kf"),
        ("obs_uvr", None, "obs_uvr"),
        ("obs_octave", None, "obs_octave"),
        ("points_w", None, "points_w"),
        ("obs_row", np.arange(3), "obs_"),
        ("kf_ids", np.arange(5), "kf_ids"),
    ],
)
def test_bad_inputs_raise_one_line_errors(field: str, value: object, needle: str) -> None:
    scene = make_scene(seed=8, n_kf=3, n_pts=50)
    args = {
        "kf_poses_cw": invert_poses(scene.T_wc),
        "kf_fixed": np.array([True, False, False]),
        "points_w": scene.points,
        "obs_kf": scene.kf,
        "obs_pt": scene.pt,
        "obs_uvr": scene.uvr,
        "obs_octave": scene.octave,
        "inv_level_sigma2": 1.0 / SIGMA2,
    }
    bad = {
        "obs_kf": scene.kf + 10,
        "obs_uvr": np.full_like(scene.uvr, np.nan),
        "obs_octave": scene.octave + 20,
        "points_w": scene.points[:, :2],
    }
    assert BAProblem(**args).n_obs == len(scene.kf)  # type: ignore[arg-type]  # valid as given
    args[field] = value if value is not None else bad[field]
    with pytest.raises(BundleAdjustmentError, match=needle) as info:
        BAProblem(**args)  # type: ignore[arg-type]
    assert "\n" not in str(info.value)
    assert isinstance(info.value, ValueError)
