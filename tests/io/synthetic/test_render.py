"""Renderer geometry and realism: landmarks land where projected, stereo disparity matches the
known ground depth, depth output is exact, ORB finds features at all levels, deterministic."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from vslam.camera import StereoCamera
from vslam.io.synthetic.paths import straight
from vslam.io.synthetic.render import SensorModel, SyntheticWorld, default_camera
from vslam.io.synthetic.rig import CameraMount, camera_pose_from_robot
from vslam.io.synthetic.sequence import open_synthetic
from vslam.io.synthetic.world import WorldParams, build_scene


def _disk_texture(n: int = 400, radius: float = 40.0) -> np.ndarray:
    yy, xx = np.mgrid[0:n, 0:n]
    c = (n - 1) / 2.0
    inside = np.hypot(xx - c, yy - c) <= radius
    return np.where(inside, 230, 20).astype(np.uint8)


def _facing_quad(center: np.ndarray, yaw: float, size: float) -> tuple[np.ndarray, ...]:
    """Vertical square centred at ``center`` whose front faces direction (−cos yaw, −sin yaw)."""
    right = np.array([math.sin(yaw), -math.cos(yaw), 0.0])  # image right seen from the front
    up = np.array([0.0, 0.0, 1.0])
    origin = center - right * size / 2 + up * size / 2
    return origin, right * size, -up * size


@pytest.fixture(scope="module")
def bare_world() -> SyntheticWorld:
    """Ground, sky and horizon only (no objects), with three marker boards added."""
    p = straight(distance=4.0)
    scene = build_scene(WorldParams(seed=5, density=0.0, far_structures=0), p.xy)
    w = SyntheticWorld(WorldParams(seed=5), scene=scene, sensor=SensorModel(noise=0.0))
    return w


MARKERS = [  # (centre, yaw of the board normal away from the camera, size)
    (np.array([8.0, 0.5, 1.5]), 0.0, 1.0),
    (np.array([12.0, -3.0, 0.8]), 0.0, 1.2),
    (np.array([6.0, 2.5, 2.2]), math.radians(30.0), 1.0),
]


def test_projected_landmarks_land_where_drawn() -> None:
    scene = build_scene(WorldParams(seed=5, density=0.0, far_structures=0),
                        straight(distance=4.0).xy)
    for c, yaw, size in MARKERS:
        scene.add_quad(*_facing_quad(c, yaw, size), _disk_texture(), two_sided=False)
    world = SyntheticWorld(WorldParams(seed=5), scene=scene, sensor=SensorModel(noise=0.0))
    cam: StereoCamera = world.camera
    T = camera_pose_from_robot(0.0, 0.0, 0.0, world.mount)
    left, right, depth = world.render(T, clean=True, depth=True)
    T_cw = np.linalg.inv(T)
    for c, _yaw, _size in MARKERS:
        pc = (T_cw @ np.append(c, 1.0))[:3]
        u, v, ur = cam.project(pc[None, :])[0]
        r = 0.1 * cam.fx / pc[2] + 3  # disk radius (0.1 m) in px plus margin
        for img, uu in ((left, u), (right, ur)):
            x0, x1 = int(uu - r), int(uu + r) + 2
            y0, y1 = int(v - r), int(v + r) + 2
            roi = img[y0:y1, x0:x1].astype(np.float64)
            wgt = np.clip(roi - 20.0, 0, None)
            yy, xx = np.mgrid[y0:y1, x0:x1]
            cu, cv = (wgt * xx).sum() / wgt.sum(), (wgt * yy).sum() / wgt.sum()
            assert abs(cu - uu) < 0.15 and abs(cv - v) < 0.15, (c, cu - uu, cv - v)
        # The depth image at the centre is the board's depth there.
        assert depth[round(v), round(u)] == pytest.approx(pc[2], rel=2e-3)


def _ground_depth(cam: StereoCamera, T: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Camera depth of the ground plane z=0 seen at pixels ``uv`` (ray–plane intersection)."""
    rays_c = cam.backproject(uv, np.ones(len(uv)))  # points at depth 1
    d_w = rays_c @ T[:3, :3].T
    lam = -T[2, 3] / d_w[:, 2]  # camera centre + lam·d hits z = 0; lam is the depth
    return np.where(lam > 0, lam, np.inf)


def test_ground_depth_and_disparity(bare_world: SyntheticWorld) -> None:
    w = bare_world
    cam = w.camera
    T = camera_pose_from_robot(0.5, 0.0, 0.3, w.mount)
    left, right, depth = w.render(T, clean=True, depth=True)
    H, W = left.shape
    vv, uu = np.mgrid[0:H, 0:W]
    uv = np.column_stack([uu.ravel(), vv.ravel()]).astype(np.float64)
    z = _ground_depth(cam, T, uv).reshape(H, W)
    ground = np.isfinite(z) & (z < 40.0)
    # Renderer depth equals the analytic ground depth.
    np.testing.assert_allclose(depth[ground], z[ground], rtol=1e-4)
    # Right image = left image shifted by the disparity fx·b/z (ground pixels, near field).
    disp = (cam.bf / np.where(ground, z, np.inf)).astype(np.float32)
    mask = ground & (z < 15.0) & (uu > 60) & (uu < W - 4) & (vv > 0)
    mapx = (uu - disp).astype(np.float32)
    mapy = vv.astype(np.float32)
    warped = cv2.remap(right, mapx, mapy, cv2.INTER_LINEAR)
    err = np.abs(warped.astype(np.float64) - left)[mask]
    # A one-pixel disparity error must be much worse than the true disparity.
    wrong = cv2.remap(right, mapx + 1.0, mapy, cv2.INTER_LINEAR)
    err_wrong = np.abs(wrong.astype(np.float64) - left)[mask]
    assert np.median(err) < 2.0
    assert np.median(err_wrong) > 2.5 * np.median(err)
    # Block matching (NCC, 11×11, ¼ px steps) recovers the analytic disparity.
    rng = np.random.default_rng(0)
    ys, xs = np.nonzero(mask & (vv > 260) & (vv < H - 8) & (uu > 80) & (uu < W - 8))
    pick = rng.choice(len(ys), 150, replace=False)
    errs = []
    lf, rf = left.astype(np.float32), right.astype(np.float32)
    for y, x in zip(ys[pick], xs[pick], strict=True):
        d0 = disp[y, x]
        patch = lf[y - 5:y + 6, x - 5:x + 6]
        cands = np.arange(d0 - 3.0, d0 + 3.01, 0.25)
        best, best_d = -2.0, 0.0
        for d in cands:
            m = np.float32([[1, 0, -(x - 5 - d)], [0, 1, -(y - 5)]])
            q = cv2.warpAffine(rf, m, (11, 11), flags=cv2.INTER_LINEAR)
            a, b = patch - patch.mean(), q - q.mean()
            ncc = float((a * b).sum() / (np.sqrt((a * a).sum() * (b * b).sum()) + 1e-9))
            if ncc > best:
                best, best_d = ncc, d
        errs.append(best_d - d0)
    assert np.median(np.abs(errs)) <= 0.25


@pytest.fixture(scope="module")
def site() -> tuple[SyntheticWorld, np.ndarray]:
    """The default lemniscate world (shared through the scene cache with other tests)."""
    seq = open_synthetic("lemniscate", {})
    return seq.world, seq.ground_truth.matrices()


def test_orb_finds_features_over_image_and_levels(site: tuple[SyntheticWorld, np.ndarray]
                                                  ) -> None:
    w, mats = site
    orb = cv2.ORB_create(2000)
    fast7 = cv2.FastFeatureDetector_create(7)  # ORB-SLAM's minThFAST
    for i in (0, 1500, 3000, 4500, 6000):
        left, _ = w.render(mats[i], index=i)
        kps = orb.detect(left, None)
        assert len(kps) >= 1800
        levels = np.bincount([k.octave for k in kps], minlength=8)
        assert levels.shape[0] == 8 and (levels >= 50).all(), levels
        pts = np.array([k.pt for k in kps])
        grid = np.histogram2d(pts[:, 1], pts[:, 0], bins=[4, 6],
                              range=[[0, 480], [0, 752]])[0]
        assert (grid > 0).sum() >= 14, grid
        # Below the horizon every 80×125 px cell has FAST corners at ORB-SLAM's low threshold.
        for r0 in range(240, 480, 80):
            for c0 in range(0, 750, 125):
                n = len(fast7.detect(left[r0:r0 + 80, c0:c0 + 125], None))
                assert n >= 10, (i, r0, c0, n)


def test_no_large_textureless_areas(site: tuple[SyntheticWorld, np.ndarray]) -> None:
    w, mats = site
    for i in (700, 2500):
        left, _, depth = w.render(mats[i], index=i, clean=True, depth=True)
        blocks = left[:480 // 32 * 32, :752 // 32 * 32].reshape(15, 32, 23, 32)
        std = blocks.astype(np.float32).std(axis=(1, 3))
        dblk = depth[:480, :736].reshape(15, 32, 23, 32)
        solid = np.isfinite(dblk).all(axis=(1, 3))  # blocks with no sky
        assert (std[solid] < 3.0).mean() < 0.02
        # Depth range: near ground at ~2.6 m, objects and far structures beyond 40 m.
        d = depth[np.isfinite(depth)]
        assert d.min() < 4.0 and d.max() > 60.0


def test_deterministic_per_seed() -> None:
    p = straight(distance=3.0)
    small = {"density": 1.0, "max_distance": 12.0, "backdrop_radius": 60.0,
             "far_structures": 2, "ground_texel": 0.02}
    a = SyntheticWorld(WorldParams(seed=9, **small), path_xy=p.xy)
    b = SyntheticWorld(WorldParams(seed=9, **small), path_xy=p.xy)
    c = SyntheticWorld(WorldParams(seed=10, **small), path_xy=p.xy)
    T = camera_pose_from_robot(1.0, 0.2, 0.1, a.mount)
    la, ra = a.render(T, index=7)
    lb, rb = b.render(T, index=7)
    np.testing.assert_array_equal(la, lb)
    np.testing.assert_array_equal(ra, rb)
    lc, _ = c.render(T, index=7)
    assert np.abs(lc.astype(int) - la).mean() > 5
    # Sensor noise depends on the frame index, not on call order.
    l8, _ = a.render(T, index=8)
    l7, _ = a.render(T, index=7)
    np.testing.assert_array_equal(l7, la)
    assert 0.5 < np.abs(l8.astype(int) - la).mean() < 6


def test_sensor_noise_level(bare_world: SyntheticWorld) -> None:
    scene = bare_world.scene
    w = SyntheticWorld(WorldParams(seed=5), scene=scene,
                       sensor=SensorModel(noise=3.0, exposure=0.0, vignetting=0.0,
                                          right_gain=1.0))
    T = camera_pose_from_robot(0.0, 0.0, 0.0, w.mount)
    clean, _ = w.render(T, clean=True)
    noisy, _ = w.render(T, index=3)
    diff = noisy.astype(float) - clean
    ok = (clean > 10) & (clean < 245)
    assert diff[ok].std() == pytest.approx(3.0, rel=0.08)


def test_any_pose_including_clipped_and_rolled() -> None:
    """Arbitrary poses (rolled, pitched, next to a board crossing the camera plane) render."""
    scene = build_scene(WorldParams(seed=2, density=0.5, max_distance=12.0, backdrop_radius=60.0,
                                    ground_texel=0.02), straight(distance=3.0).xy)
    o, u, v = _facing_quad(np.array([0.0, 0.0, 1.5]), math.pi / 2, 3.0)  # board along x
    scene.add_quad(o, u, v, _disk_texture(64, 10), two_sided=True)
    w = SyntheticWorld(WorldParams(seed=2), scene=scene,
                       camera=default_camera(320, 240), mount=CameraMount())
    T = np.eye(4)
    # Camera at the board's plane-side, looking along +x, 0.4 m from the board (y = -0.4).
    R_wc = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    T[:3, :3], T[:3, 3] = R_wc, [0.0, -0.4, 1.5]
    left, _, depth = w.render(T, clean=True, depth=True)
    assert left.shape == (240, 320) and left.std() > 5
    # Board pixels: plane y = 0 hit at positive depth; check the depth there analytically.
    vv, uu = np.mgrid[0:240, 0:320]
    rays = w.camera.backproject(np.column_stack([uu.ravel(), vv.ravel()]).astype(float),
                                np.ones(uu.size)) @ R_wc.T
    with np.errstate(divide="ignore"):
        lam = 0.4 / rays[:, 1]  # camera at y = -0.4 → plane y = 0 (lam = depth)
    # Inside the 3 m board (x ∈ ±1.5, z ∈ 1.5 ± 1.5), with a margin against edge pixels.
    hit = (lam > 0) & (np.abs(rays[:, 0] * lam) < 1.4) & (np.abs(rays[:, 2] * lam) < 1.4)
    zb = lam.reshape(240, 320)
    board = hit.reshape(240, 320) & np.isfinite(depth) & (np.abs(depth - zb) < 1e-3 * zb)
    assert board.sum() > 1000
    rot = np.array([[math.cos(0.2), -math.sin(0.2), 0], [math.sin(0.2), math.cos(0.2), 0],
                    [0, 0, 1.0]])
    T2 = camera_pose_from_robot(1.0, -0.5, 2.0, w.mount)
    T2[:3, :3] = T2[:3, :3] @ rot
    l2, _ = w.render(T2)
    assert l2.std() > 5


def test_depth_exact_with_more_quads_than_8bit_ids() -> None:
    """A wall of 320 small boards (plus the 24 horizon quads: more than an 8-bit id buffer
    holds) still gets the analytic depth of its plane everywhere inside it."""
    scene = build_scene(WorldParams(seed=5, density=0.0, far_structures=0),
                        straight(distance=4.0).xy)
    tex = np.full((8, 8), 180, np.uint8)
    for iy in range(20):
        for iz in range(16):
            c = np.array([10.0, -2.5 + 0.25 * (iy + 0.5), 0.25 * (iz + 0.5)])
            scene.add_quad(*_facing_quad(c, 0.0, 0.25), tex, two_sided=True)
    world = SyntheticWorld(WorldParams(seed=5), scene=scene, sensor=SensorModel(noise=0.0))
    T = camera_pose_from_robot(0.0, 0.0, 0.0, world.mount)
    left, _, depth = world.render(T, clean=True, depth=True)
    H, W = left.shape
    vv, uu = np.mgrid[0:H, 0:W]
    rays = world.camera.backproject(np.column_stack([uu.ravel(), vv.ravel()]).astype(float),
                                    np.ones(uu.size)) @ T[:3, :3].T
    lam = (10.0 - T[0, 3]) / rays[:, 0]  # depth where the ray meets the wall plane x = 10
    hit = T[:3, 3] + lam[:, None] * rays
    inside = ((np.abs(hit[:, 1]) < 2.4) & (hit[:, 2] > 0.1) & (hit[:, 2] < 3.9)).reshape(H, W)
    assert inside.sum() > 5000
    np.testing.assert_allclose(depth[inside], lam.reshape(H, W)[inside], rtol=1e-4)
    assert (left[inside] > 150).mean() > 0.99  # the boards are drawn there, not the ground
